//! Robot-service figures, measured on separate `fleet` processes over real zenoh:
//!
//! 1. one `fleet robot` (40 Hz loop, simulated hardware): CPU as % of one core (the
//!    scheduler's run time of all its threads, `/proc/<pid>/task/*/schedstat`, over 10 s; the
//!    tick-sampled `utime + stime` is printed beside it), context switches per loop and RSS
//!    (`VmRSS`), idle and driven by goals at 25 Hz, in three alternating pairs of windows;
//!    the CPU figure is the median per phase. Targets: ≤ 1 % of a core, ≤ 20 MB. Beside it,
//!    in the same windows, a reference loop (`reference`) shows what this host charges for
//!    the bare 40 Hz wakeups and loopback writes, and the robot's CPU is also printed as a
//!    ratio to it, a figure that a slow spell of the shared machine moves much less.
//! 2. `fleet sim --robots N` (one process, one shared session) for growing N: pose rate per
//!    robot, late ticks (from the robots' own `status.late_ticks`) and CPU, to find the
//!    largest N that keeps 40 Hz with no late ticks (< 0.1 % of ticks tolerated). Target
//!    ≥ 1,000.
//!
//! The bench opens the zenoh router itself (in-process, on a free loopback port) and
//! subscribes to every pose and status, as a coordinator would; the router's own CPU is
//! printed too, because it shares the machine with what it measures.
//!
//! Build the binary first: `cargo build --release -p fleet` (found next to this bench in the
//! target directory, or via `$FLEET_BIN`). Then `cargo bench -p benches --bench robot_service`.
//! `ROBOT_BENCH_SIZES=250,500` and `ROBOT_BENCH_WINDOW_S=5` shorten a run. Every child process
//! is killed when the bench ends, also on error or panic (`ChildGuard`).

mod probe;
mod process;
mod reference;

use std::path::Path;
use std::process::{Command, ExitCode};
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{Frame, RobotId, RobotTopic, VelocityGoal, robot_key};
use transport::SessionOptions;
use zenoh::Session;

use crate::probe::{FleetProbe, WindowFigures, phase_histogram};
use crate::process::{ChildGuard, CpuMeter, MachineMeter, locate_fleet_binary, memory_kib};
use crate::reference::{Poker, REFERENCE_ARG, ReferenceLoop};

/// Robot loop rate, Hz.
const LOOP_HZ: f64 = 40.0;
/// Allowed shortfall of the pose rate.
const RATE_TOLERANCE: f64 = 0.05;
/// Late ticks tolerated, as a fraction of all ticks.
const LATE_TOLERANCE: f64 = 0.001;
/// CPU target of one robot process, % of one core.
const ROBOT_CPU_TARGET_PERCENT: f64 = 1.0;
/// Memory target of one robot process, MB.
const ROBOT_RSS_TARGET_MB: f64 = 20.0;
/// Capacity target of one `fleet sim` process, robots.
const SIM_CAPACITY_TARGET: usize = 1000;
/// Fleet sizes tried by default.
const DEFAULT_SIZES: [usize; 6] = [250, 500, 750, 1000, 1250, 1500];
/// Idle + driven window pairs measured on the one robot process.
const ROBOT_ROUNDS: usize = 3;
/// The whole bench stops starting new fleet sizes after this long.
const BUDGET: Duration = Duration::from_secs(240);

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some(REFERENCE_ARG) {
        return match reference::run_child(&args[2..]) {
            Ok(()) => ExitCode::SUCCESS,
            Err(error) => {
                eprintln!("reference loop: {error:#}");
                ExitCode::FAILURE
            }
        };
    }
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(runtime) => runtime,
        Err(error) => {
            eprintln!("robot_service bench: starting tokio: {error}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("robot_service bench failed: {error:#}");
            ExitCode::FAILURE
        }
    }
}

struct Settings {
    window: Duration,
    sizes: Vec<usize>,
}

impl Settings {
    fn from_env() -> anyhow::Result<Settings> {
        let window_s: f64 = match std::env::var("ROBOT_BENCH_WINDOW_S") {
            Ok(text) => text.parse().context("ROBOT_BENCH_WINDOW_S")?,
            Err(_) => 10.0,
        };
        let sizes = match std::env::var("ROBOT_BENCH_SIZES") {
            Ok(text) => text
                .split(',')
                .map(|n| n.trim().parse::<usize>())
                .collect::<Result<Vec<_>, _>>()
                .context("ROBOT_BENCH_SIZES")?,
            Err(_) => DEFAULT_SIZES.to_vec(),
        };
        Ok(Settings { window: Duration::from_secs_f64(window_s.clamp(1.0, 60.0)), sizes })
    }
}

async fn run() -> anyhow::Result<()> {
    let started = Instant::now();
    let settings = Settings::from_env()?;
    let fleet = locate_fleet_binary()?;
    print_preamble(&fleet);
    let endpoint = transport::free_loopback_endpoint()?;
    let router = SessionOptions::router(endpoint.clone())
        .open()
        .await
        .context("opening the bench's router")?;
    let robot_result = one_robot_process(&fleet, &router, &endpoint, &settings).await;
    let sim_result = sim_capacity(&fleet, &router, &endpoint, &settings, started).await;
    router.close().await.map_err(|error| anyhow::anyhow!("closing the router: {error}"))?;
    robot_result.context("one robot process")?;
    sim_result.context("fleet sim capacity")?;
    println!("\ntotal bench time {:.0} s", started.elapsed().as_secs_f64());
    Ok(())
}

fn print_preamble(fleet: &Path) {
    println!("robot service benchmarks");
    benches::print_binary_and_machine(fleet);
}

/// `fleet <subcommand…> --mode client --connect <endpoint>`, logging warnings only.
fn fleet_command(fleet: &Path, subcommand: &[&str], endpoint: &str) -> Command {
    let mut command = Command::new(fleet);
    command.env("RUST_LOG", "warn").args(subcommand);
    command.args(["--mode", "client", "--connect", endpoint]);
    command
}

/// Part 1: one `fleet robot`, idle then driven, beside the machine's floor.
async fn one_robot_process(
    fleet: &Path,
    router: &Session,
    endpoint: &str,
    settings: &Settings,
) -> anyhow::Result<()> {
    let window_s = settings.window.as_secs_f64();
    println!(
        "\n1. one `fleet robot` process, client of the bench's router, {window_s:.0} s windows"
    );
    let probe = FleetProbe::start(router).await?;
    let robot_id = RobotId::new("bench0")?;
    let mut command = fleet_command(fleet, &["robot", "--id", robot_id.as_str()], endpoint);
    let mut child = ChildGuard::spawn("fleet-robot", &mut command)?;
    let bench_binary = std::env::current_exe().context("locating this bench's binary")?;
    let pose_bytes =
        proto::encode(&proto::decode::<proto::Pose>(proto::Pose::EXAMPLE_JSON.as_bytes())?)?.len();
    let mut reference = ReferenceLoop::start(&bench_binary, 2 * pose_bytes).await?;
    wait_for_robots(&probe, &mut child, 1, Duration::from_secs(20)).await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    println!(
        "  (beside it, in the same windows, the reference loop: one thread that wakes at the same\n   40 Hz and writes one {}-byte batch, the robot's pose and truth, to a loopback socket, and\n   that also receives the 25 Hz goal-sized messages of the driven windows; it is the floor\n   of what this host charges for the wakeups and writes alone)",
        2 * pose_bytes
    );

    println!(
        "  {:<8} {:>10} {:>11} {:>16} {:>17} {:>15} {:>9} {:>10} {:>15} {:>8}",
        "phase",
        "pose rate",
        "late ticks",
        "CPU (% of core)",
        "tick-sampled CPU",
        "switches/loop",
        "RSS (MB)",
        "peak (MB)",
        "reference CPU",
        "ratio"
    );
    // Idle and driven windows alternate, so that a slow spell of the shared machine lands on
    // both; the figures are the median per phase (the minimum is printed beside it).
    let mut by_phase: [PhaseSamples; 2] = Default::default();
    let mut worst_rss_mb: f64 = 0.0;
    for _round in 0..ROBOT_ROUNDS {
        for (phase_idx, phase) in ["idle", "driven"].into_iter().enumerate() {
            let goals = (phase == "driven")
                .then(|| spawn_goal_stream(router.clone(), robot_id.clone(), reference.poker()));
            if goals.is_some() {
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
            let before = probe.snapshot();
            let cpu = CpuMeter::start(child.pid())?;
            let reference_cpu = CpuMeter::start(reference.pid())?;
            tokio::time::sleep(settings.window).await;
            let cpu_reading = cpu.read()?;
            let reference_percent = reference_cpu.percent_of_core()?;
            let (rss_kib, peak_kib) = memory_kib(child.pid())?;
            let figures = WindowFigures::between(&before, &probe.snapshot(), window_s, 1);
            if let Some(goals) = goals {
                goals.abort();
            }
            child.ensure_running()?;
            reference.ensure_running()?;
            let (rss_mb, peak_mb) = (rss_kib as f64 / 1024.0, peak_kib as f64 / 1024.0);
            let ratio = cpu_reading.percent / reference_percent.max(1e-6);
            by_phase[phase_idx].push(cpu_reading.percent, reference_percent, ratio);
            worst_rss_mb = worst_rss_mb.max(rss_mb);
            println!(
                "  {phase:<8} {:>7.2} Hz {:>11} {:>14.2} % {:>15.2} % {:>15.2} {:>9.1} {:>10.1} {:>13.2} % {:>7.2}×",
                figures.mean_pose_hz,
                figures.late_ticks,
                cpu_reading.percent,
                cpu_reading.tick_percent,
                cpu_reading.switches as f64 / figures.loops.max(1) as f64,
                rss_mb,
                peak_mb,
                reference_percent,
                ratio
            );
        }
    }
    let mut worst_median_cpu: f64 = 0.0;
    for (phase, samples) in ["idle", "driven"].iter().zip(&mut by_phase) {
        let (cpu, minimum) = median_and_min(&mut samples.cpu);
        let (reference_cpu, _) = median_and_min(&mut samples.reference);
        let (ratio, _) = median_and_min(&mut samples.ratio);
        worst_median_cpu = worst_median_cpu.max(cpu);
        println!(
            "  {phase}: CPU median {cpu:.2} %, minimum {minimum:.2} % of a core over {} windows; reference median {reference_cpu:.2} %; robot / reference median {ratio:.2}×",
            samples.cpu.len()
        );
    }
    let cpu_met = verdict(worst_median_cpu <= ROBOT_CPU_TARGET_PERCENT);
    let rss_met = verdict(worst_rss_mb <= ROBOT_RSS_TARGET_MB);
    println!(
        "  CPU {worst_median_cpu:.2} % of a core, the higher median (target ≤ {ROBOT_CPU_TARGET_PERCENT} %): {cpu_met}"
    );
    println!(
        "  (CPU is the scheduler's run time of every thread, /proc/<pid>/task/*/schedstat; the\n   tick-sampled utime + stime is shown as a cross-check: 10 ms steps, biased high for a\n   loop woken by the timer tick. Switches per loop, from /proc/<pid>/task/*/status, count\n   the thread wakeups the design costs and do not depend on how busy the machine is;\n   neither does the ratio to the reference loop, much.)"
    );
    println!("  RSS {worst_rss_mb:.1} MB (target ≤ {ROBOT_RSS_TARGET_MB} MB): {rss_met}");
    child.stop(Duration::from_secs(10))?;
    reference.stop().await?;
    Ok(())
}

/// One phase's readings, one per window.
#[derive(Default)]
struct PhaseSamples {
    /// The robot's CPU, % of a core.
    cpu: Vec<f64>,
    /// The reference loop's CPU, % of a core.
    reference: Vec<f64>,
    /// Robot / reference, per window.
    ratio: Vec<f64>,
}

impl PhaseSamples {
    fn push(&mut self, cpu: f64, reference: f64, ratio: f64) {
        self.cpu.push(cpu);
        self.reference.push(reference);
        self.ratio.push(ratio);
    }
}

/// The median and the minimum of a non-empty sample (sorted in place).
fn median_and_min(samples: &mut [f64]) -> (f64, f64) {
    samples.sort_by(f64::total_cmp);
    (samples[samples.len() / 2], samples[0])
}

/// Goals at 25 Hz (40 ms), a slow spin in place so the robot stays on the field; each is
/// also written to the reference loop.
fn spawn_goal_stream(
    session: Session,
    robot_id: RobotId,
    reference: Poker,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let key = robot_key(&robot_id, RobotTopic::CmdVel);
        let mut interval = tokio::time::interval(Duration::from_millis(40));
        for seq in 1.. {
            interval.tick().await;
            let goal = VelocityGoal {
                frame: Frame::Robot,
                vx_m_per_s: 0.0,
                vy_m_per_s: 0.0,
                omega_rad_per_s: 1.0,
                ttl_ms: 200,
                seq,
                sender: "bench".to_owned(),
                stamp_ms: None,
                epoch: None,
            };
            if let Ok(payload) = proto::encode(&goal) {
                reference.poke(&payload).await;
                let _ = session.put(&key, payload).await;
            }
        }
    })
}

/// One fleet size's figures.
struct SimRow {
    n_robots: usize,
    figures: WindowFigures,
    /// Robots per 5 ms bin of their loop phase.
    phases: [usize; 5],
    cpu_percent: f64,
    rss_mb: f64,
    router_cpu_percent: f64,
    /// The whole machine (every process), % of one core.
    machine_cpu_percent: f64,
    window_s: f64,
}

impl SimRow {
    fn keeps_up(&self) -> bool {
        self.figures.robots_reporting == self.n_robots
            && self.figures.mean_pose_hz >= LOOP_HZ * (1.0 - RATE_TOLERANCE)
            && self.figures.late_fraction() < LATE_TOLERANCE
    }
}

/// Part 2: the largest `fleet sim` that keeps 40 Hz.
async fn sim_capacity(
    fleet: &Path,
    router: &Session,
    endpoint: &str,
    settings: &Settings,
    started: Instant,
) -> anyhow::Result<()> {
    let window_s = settings.window.as_secs_f64();
    println!(
        "\n2. `fleet sim --robots N`: one process, one shared session, {window_s:.0} s window after 3 s warm-up"
    );
    println!(
        "  {:>5} {:>22} {:>18} {:>13} {:>9} {:>7} {:>12} {:>11}  verdict",
        "N",
        "pose Hz/robot mean/min",
        "late/robot-second",
        "late % ticks",
        "sim CPU%",
        "sim MB",
        "router CPU%",
        "machine CPU%"
    );
    println!(
        "  (CPU in % of one core: 200 % = both cores of a 2-CPU machine; router = this bench,"
    );
    println!("   which routes and counts every pose; machine = every process, tick-sampled");
    println!("   from /proc/stat: approximate, it can read below sim + router)");
    let mut best: Option<usize> = None;
    for &n_robots in &settings.sizes {
        if started.elapsed() > BUDGET {
            println!("  (time budget reached; N = {n_robots} and larger not tried)");
            break;
        }
        let row = measure_sim(fleet, router, endpoint, n_robots, settings.window).await?;
        let keeps_up = row.keeps_up();
        println!(
            "  {:>5} {:>12.2} / {:>7.2} {:>18.4} {:>12.3}% {:>9.1} {:>7.1} {:>12.1} {:>11.1}  {}",
            row.n_robots,
            row.figures.mean_pose_hz,
            row.figures.min_pose_hz,
            row.figures.late_ticks as f64 / (row.n_robots as f64 * row.window_s),
            100.0 * row.figures.late_fraction(),
            row.cpu_percent,
            row.rss_mb,
            row.router_cpu_percent,
            row.machine_cpu_percent,
            if keeps_up { "keeps 40 Hz" } else { "falls behind" }
        );
        println!("        loop phases, robots per 5 ms of the 25 ms period: {:?}", row.phases);
        if !keeps_up {
            break;
        }
        best = Some(n_robots);
    }
    match best {
        Some(n) => println!(
            "  largest N tried that keeps 40 Hz with < {:.1} % late ticks: {n} (target ≥ {SIM_CAPACITY_TARGET}): {}",
            100.0 * LATE_TOLERANCE,
            verdict(n >= SIM_CAPACITY_TARGET)
        ),
        None => {
            println!("  no fleet size tried keeps 40 Hz (target ≥ {SIM_CAPACITY_TARGET}): MISSED")
        }
    }
    Ok(())
}

async fn measure_sim(
    fleet: &Path,
    router: &Session,
    endpoint: &str,
    n_robots: usize,
    window: Duration,
) -> anyhow::Result<SimRow> {
    let probe = FleetProbe::start(router).await?;
    let n_text = n_robots.to_string();
    let mut command = fleet_command(fleet, &["sim", "--robots", &n_text], endpoint);
    let mut child = ChildGuard::spawn(&format!("fleet-sim-{n_robots}"), &mut command)?;
    wait_for_robots(&probe, &mut child, n_robots, Duration::from_secs(30)).await?;
    tokio::time::sleep(Duration::from_secs(3)).await;

    let before = probe.snapshot();
    let cpu = CpuMeter::start(child.pid())?;
    let router_cpu = CpuMeter::start(std::process::id())?;
    let machine_cpu = MachineMeter::start()?;
    tokio::time::sleep(window).await;
    let cpu_percent = cpu.percent_of_core()?;
    let router_cpu_percent = router_cpu.percent_of_core()?;
    let machine_cpu_percent = machine_cpu.percent_of_core()?;
    let (rss_kib, _) = memory_kib(child.pid())?;
    let after = probe.snapshot();
    child.ensure_running()?;
    let window_s = window.as_secs_f64();
    let figures = WindowFigures::between(&before, &after, window_s, n_robots);
    if let Err(error) = child.stop(Duration::from_secs(15)) {
        eprintln!("  warning: {error}");
    }
    drop(probe);
    Ok(SimRow {
        n_robots,
        figures,
        phases: phase_histogram(&after),
        cpu_percent,
        rss_mb: rss_kib as f64 / 1024.0,
        router_cpu_percent,
        machine_cpu_percent,
        window_s,
    })
}

/// Waits until `n_robots` robots have reported a status (or the child dies, or `timeout`).
async fn wait_for_robots(
    probe: &FleetProbe,
    child: &mut ChildGuard,
    n_robots: usize,
    timeout: Duration,
) -> anyhow::Result<()> {
    let deadline = Instant::now() + timeout;
    while probe.robots_reporting() < n_robots {
        child.ensure_running()?;
        if Instant::now() > deadline {
            anyhow::bail!(
                "only {} of {n_robots} robots reported within {timeout:?}; log tail:\n{}",
                probe.robots_reporting(),
                child.log_tail()
            );
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Ok(())
}

fn verdict(met: bool) -> &'static str {
    if met { "met" } else { "MISSED" }
}
