//! The serial link (issue 25), in one run:
//! - latency from the controller's encoder sample to the pose on zenoh, through a real pty:
//!   an emulated controller (`sim_agent::device`) → `robot::SerialHardware` → `robot::run`
//!   → a subscriber, p50 and p99 (all in this process, so one clock times both ends);
//! - `fleet robot` CPU with a serial link (to a `fleet device-sim` process) against `fleet
//!   robot` with the simulator, over the same window: the ratio;
//! - through the fault proxy at 1 % byte corruption both ways: the share of the
//!   controller's samples that reach the host intact, and the ticks lost (0).
//!
//! `cargo bench -p benches --bench serial_link` (window: `SERIAL_BENCH_WINDOW_S`, default 20).

use std::io::BufRead;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use benches::percentile;
use drive::Pose2;
use proto::{Pose, RobotTopic, Ticks, robot_key};
use tests::net::TestNet;
use tests::process::fleet_binary;
use tests::serial::{SerialLoop, audit_ticks, emulated_device, open_serial, spawn_serial_robot};
use tests::serial_proxy::{FaultConfig, SerialProxy};
use tests::watch::Watch;

fn window() -> anyhow::Result<Duration> {
    let seconds: f64 = match std::env::var("SERIAL_BENCH_WINDOW_S") {
        Ok(text) => text.parse().context("SERIAL_BENCH_WINDOW_S")?,
        Err(_) => 20.0,
    };
    Ok(Duration::from_secs_f64(seconds))
}

/// Robot-frame velocity goals at 40 Hz on the robot's `cmd_vel`, so that it drives.
async fn drive(session: &zenoh::Session, id: &str, for_: Duration) -> anyhow::Result<()> {
    let id = proto::RobotId::new(id)?;
    let started = Instant::now();
    let mut seq = 0;
    while started.elapsed() < for_ {
        seq += 1;
        let turning = (started.elapsed().as_secs_f64() * 0.5).sin();
        let goal = proto::VelocityGoal { seq, ..tests::robot_goal(0.2, 0.0, 0.8 * turning) };
        tests::send_goal(session, &id, &goal).await?;
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    Ok(())
}

async fn latency(window: Duration) -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let start = Pose2::new(1.8, 1.8, 0.0);
    let device = emulated_device("b0", start)?;
    let path = device.pty_path().to_path_buf();
    let hardware = tokio::task::spawn_blocking(move || open_serial(&path)).await??;
    let robot = spawn_serial_robot(&net, "b0", start, hardware).await?;
    let observer = net.client().await?;
    let id = proto::RobotId::new("b0")?;
    let history = (window.as_secs_f64() * 45.0) as usize;
    let poses =
        Watch::<Pose>::with_history(&observer, robot_key(&id, RobotTopic::Pose), history).await?;
    let ticks =
        Watch::<Ticks>::with_history(&observer, robot_key(&id, RobotTopic::Ticks), history).await?;
    drive(&observer, "b0", window).await?;
    robot.stop().await?;
    let log = device.stop();
    let sampled_at: std::collections::HashMap<u32, Instant> =
        log.samples().iter().map(|sample| (sample.time_us, sample.at)).collect();
    let device_time_by_seq: std::collections::HashMap<u64, u32> = ticks
        .history()
        .iter()
        .filter_map(|tick| Some((tick.value.seq, tick.value.device_time_us?)))
        .collect();
    let mut latencies_ms: Vec<f64> = poses
        .history()
        .iter()
        .filter_map(|pose| {
            let time_us = device_time_by_seq.get(&pose.value.seq)?;
            let sampled = sampled_at.get(time_us)?;
            Some(pose.at.checked_duration_since(*sampled)?.as_secs_f64() * 1e3)
        })
        .collect();
    latencies_ms.sort_by(f64::total_cmp);
    anyhow::ensure!(latencies_ms.len() > 100, "only {} poses matched a sample", latencies_ms.len());
    println!(
        "encoder sample on the controller → pose on zenoh, through the pty ({} poses):",
        latencies_ms.len()
    );
    println!(
        "  p50 {:.1} ms   p99 {:.1} ms   max {:.1} ms   (the controller samples every 10 ms, the loop runs every 25 ms)",
        percentile(&latencies_ms, 0.50),
        percentile(&latencies_ms, 0.99),
        latencies_ms.last().copied().unwrap_or_default()
    );
    observer.close().await.map_err(|error| anyhow::anyhow!("close: {error}"))?;
    net.close().await
}

/// A child killed and reaped on drop.
struct Child(std::process::Child);

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(args: &[&str], stdout: Stdio) -> anyhow::Result<Child> {
    let child = Command::new(fleet_binary()?)
        .args(args)
        .env("RUST_LOG", "warn")
        .env_remove("ZENOH_RUNTIME")
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(Stdio::inherit())
        .spawn()?;
    Ok(Child(child))
}

async fn cpu(window: Duration) -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let endpoint = net.endpoint().to_owned();
    let zenoh = ["--mode", "client", "--connect", endpoint.as_str()];
    let mut device_sim =
        spawn(&[&["device-sim", "--id", "serial0"][..], &zenoh].concat(), Stdio::piped())?;
    let stdout = device_sim.0.stdout.take().context("device-sim stdout")?;
    let mut first = String::new();
    std::io::BufReader::new(stdout).read_line(&mut first)?;
    let pty = first.trim().strip_prefix("pty: ").context("device-sim's first line")?.to_owned();
    let hardware = format!("serial:{pty}");
    let serial = spawn(
        &[&["robot", "--id", "serial0", "--hardware", &hardware][..], &zenoh].concat(),
        Stdio::null(),
    )?;
    let sim = spawn(
        &[&["robot", "--id", "sim0", "--hardware", "sim"][..], &zenoh].concat(),
        Stdio::null(),
    )?;
    let observer = net.client().await?;
    // Both start and connect; then both drive over the same window.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let ticks = |child: &Child| benches::procfs::cpu_ticks(child.0.id());
    let (serial_before, sim_before) = (ticks(&serial)?, ticks(&sim)?);
    let started = Instant::now();
    let (a, b) =
        tokio::join!(drive(&observer, "serial0", window), drive(&observer, "sim0", window));
    a?;
    b?;
    let elapsed_s = started.elapsed().as_secs_f64();
    let (serial_after, sim_after) = (ticks(&serial)?, ticks(&sim)?);
    let per_s = benches::procfs::clock_ticks_per_s();
    let percent = |before: u64, after: u64| (after - before) as f64 / per_s / elapsed_s * 100.0;
    let (serial_pct, sim_pct) =
        (percent(serial_before, serial_after), percent(sim_before, sim_after));
    println!("fleet robot CPU over the same {elapsed_s:.0} s, both driving:");
    println!(
        "  serial link {serial_pct:.2} % of a core   simulator {sim_pct:.2} %   ratio {:.2}x",
        serial_pct / sim_pct.max(1e-9)
    );
    drop((serial, sim, device_sim));
    observer.close().await.map_err(|error| anyhow::anyhow!("close: {error}"))?;
    net.close().await
}

fn corruption(window: Duration) -> anyhow::Result<()> {
    let start = Pose2::new(1.8, 1.8, 0.0);
    let device = emulated_device("c0", start)?;
    let proxy = SerialProxy::start(device.pty_path(), FaultConfig::none())?;
    let mut robot = SerialLoop::new(open_serial(proxy.host_path())?, start)?;
    proxy.set_faults(FaultConfig { seed: 1, corrupt_probability: 0.01, ..FaultConfig::none() });
    let loops = (window.as_secs_f64() / 0.025) as usize;
    robot.run(loops, Some([0.2, 0.0, 0.5]));
    proxy.set_faults(FaultConfig::none());
    robot.run_until(Duration::from_secs(5), None, |core| core.hardware_fault().is_none())?;
    robot.run(8, None);
    let host_pose = robot.core.pose();
    let link = robot.link();
    let outputs = std::mem::take(&mut robot.outputs);
    let faulted = robot.faults.iter().filter(|(_, fault)| fault.is_some()).count();
    drop(robot);
    let log = device.stop();
    let audit = audit_ticks(&outputs, &log, start, host_pose);
    let sent = log.counters().samples;
    let lost: i64 = audit
        .device_ticks
        .iter()
        .zip(audit.host_ticks)
        .map(|(device, host)| (device - host).abs())
        .sum();
    println!(
        "through the fault proxy, 1 % of bytes corrupted both ways, {:.0} s:",
        window.as_secs_f64()
    );
    println!(
        "  samples reaching the host intact {:.1} % ({} of {sent}; {} frames dropped for their check)",
        link.frames_received as f64 / sent as f64 * 100.0,
        link.frames_received,
        link.frames_corrupt
    );
    println!(
        "  loops run on a fresh sample {:.1} %   loops held by a fault {faulted}   device watchdog trips {}",
        audit.readings as f64 / outputs.len() as f64 * 100.0,
        link.device_watchdog_trips
    );
    println!(
        "  ticks lost {lost} (host {:?} vs controller {:?}); readings not the controller's counts: {}",
        audit.host_ticks, audit.device_ticks, audit.wrong_deltas
    );
    anyhow::ensure!(lost == 0 && audit.wrong_deltas == 0, "ticks were lost: {audit:?}");
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let window = window()?;
    if let Ok(fleet) = fleet_binary() {
        benches::print_binary_and_machine(&fleet);
    }
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(latency(window))?;
    runtime.block_on(cpu(window))?;
    corruption(window)
}
