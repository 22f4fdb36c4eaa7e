//! Child processes for the bench: [`ChildGuard`] (killed on drop, even on panic) and the
//! `/proc` readings ([`cpu_time_ns`], [`cpu_ticks`], [`context_switches`], [`memory_kib`]) that
//! measure them (the `stat` and `status` readers are `benches::procfs`'s, shared with
//! `fleet_scale`).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
pub use benches::procfs::{clock_ticks_per_s, cpu_ticks, memory_kib};

/// A spawned child process, stderr logged to a file (removed after a clean stop). Dropping
/// the guard kills the child (SIGKILL) and reaps it, so a failing or panicking bench leaves
/// no process behind.
pub struct ChildGuard {
    name: String,
    child: Option<Child>,
    log_path: PathBuf,
}

impl ChildGuard {
    /// Spawns `command` (stdin and stdout null, stderr to a log file in the temp dir).
    pub fn spawn(name: &str, command: &mut Command) -> anyhow::Result<ChildGuard> {
        let log_path = std::env::temp_dir()
            .join(format!("robot_service_bench-{}-{name}.log", std::process::id()));
        let log =
            File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
        let child = command
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .with_context(|| format!("spawning {name}: {command:?}"))?;
        Ok(ChildGuard { name: name.to_owned(), child: Some(child), log_path })
    }

    /// The child's process id.
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// An error (with the end of its log) if the child has already exited.
    pub fn ensure_running(&mut self) -> anyhow::Result<()> {
        let Some(child) = self.child.as_mut() else {
            anyhow::bail!("{} was already stopped", self.name);
        };
        if let Some(status) = child.try_wait()? {
            anyhow::bail!(
                "{} exited early with {status}; log tail:\n{}",
                self.name,
                self.log_tail()
            );
        }
        Ok(())
    }

    /// Graceful stop: SIGTERM, then up to `timeout` for the child to exit, then SIGKILL.
    pub fn stop(mut self, timeout: Duration) -> anyhow::Result<ExitStatus> {
        let mut child = self.child.take().context("already stopped")?;
        let pid = child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(status) = child.try_wait()? {
                // A clean stop needs no log; failures keep theirs for the error message.
                let _ = std::fs::remove_file(&self.log_path);
                return Ok(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        child.kill()?;
        let status = child.wait()?;
        anyhow::bail!("{} ignored SIGTERM for {timeout:?}; killed ({status})", self.name)
    }

    /// The last lines of the child's stderr log.
    pub fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log_path).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(20)..].join("\n")
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Sums `read(text)` over the file `name` of every live thread of `pid`
/// (`/proc/<pid>/task/*/<name>`). A thread that exits between two sums takes its share with
/// it, so this is for long-lived processes (every process this bench measures keeps its
/// threads for its whole life).
fn sum_over_threads(
    pid: u32,
    name: &str,
    read: impl Fn(&str) -> anyhow::Result<u64>,
) -> anyhow::Result<u64> {
    let dir = format!("/proc/{pid}/task");
    let mut total = 0;
    for task in std::fs::read_dir(&dir).with_context(|| format!("reading {dir}"))? {
        let path = task?.path().join(name);
        // The thread may have exited since the directory was read.
        let Ok(text) = std::fs::read_to_string(&path) else { continue };
        total += read(&text).with_context(|| format!("parsing {}", path.display()))?;
    }
    Ok(total)
}

/// Time on a CPU of every live thread of `pid`, ns: the first field of `schedstat` (the
/// scheduler's exact run time, not tick-sampled).
pub fn cpu_time_ns(pid: u32) -> anyhow::Result<u64> {
    sum_over_threads(pid, "schedstat", |text| {
        Ok(text.split_whitespace().next().context("empty schedstat")?.parse()?)
    })
}

/// Context switches of every live thread of `pid` so far (voluntary + involuntary, from
/// `status`): each is a thread going to sleep or being preempted, so the count per loop
/// measures the wakeups a design costs, whatever the machine's speed.
pub fn context_switches(pid: u32) -> anyhow::Result<u64> {
    sum_over_threads(pid, "status", |text| {
        let mut switches = 0;
        for line in text.lines() {
            if let Some(value) = line
                .strip_prefix("voluntary_ctxt_switches:")
                .or_else(|| line.strip_prefix("nonvoluntary_ctxt_switches:"))
            {
                switches += value.trim().parse::<u64>()?;
            }
        }
        Ok(switches)
    })
}

/// CPU use of `pid` over a window, as % of one core: exact (scheduler run time) and, as a
/// cross-check, from the tick-sampled `utime + stime`; and its context switches.
pub struct CpuMeter {
    pid: u32,
    started: Instant,
    run_ns: u64,
    ticks: u64,
    ticks_per_s: f64,
    switches: u64,
}

/// What a [`CpuMeter`] read: CPU in % of one core, and context switches.
#[derive(Debug, Clone, Copy)]
pub struct CpuReading {
    /// From the scheduler's run time (`schedstat`): what the figures report.
    pub percent: f64,
    /// From `utime + stime`, sampled at the clock tick (10 ms at `CLK_TCK` 100): 0.1 % steps
    /// over a 10 s window, and biased high for a process that wakes on the tick.
    pub tick_percent: f64,
    /// Context switches of all its threads in the window.
    pub switches: u64,
}

impl CpuMeter {
    /// Starts measuring `pid` now.
    pub fn start(pid: u32) -> anyhow::Result<CpuMeter> {
        Ok(CpuMeter {
            pid,
            started: Instant::now(),
            run_ns: cpu_time_ns(pid)?,
            ticks: cpu_ticks(pid)?,
            ticks_per_s: clock_ticks_per_s(),
            switches: context_switches(pid)?,
        })
    }

    /// CPU use since [`CpuMeter::start`].
    pub fn read(&self) -> anyhow::Result<CpuReading> {
        let elapsed_s = self.started.elapsed().as_secs_f64();
        let run_s = cpu_time_ns(self.pid)?.saturating_sub(self.run_ns) as f64 * 1e-9;
        let tick_s = cpu_ticks(self.pid)?.saturating_sub(self.ticks) as f64 / self.ticks_per_s;
        Ok(CpuReading {
            percent: 100.0 * run_s / elapsed_s,
            tick_percent: 100.0 * tick_s / elapsed_s,
            switches: context_switches(self.pid)?.saturating_sub(self.switches),
        })
    }

    /// % of one core used since [`CpuMeter::start`] (exact run time).
    pub fn percent_of_core(&self) -> anyhow::Result<f64> {
        Ok(self.read()?.percent)
    }
}

/// CPU time used by the whole machine (every process, all cores; `/proc/stat` minus idle and
/// iowait), in clock ticks.
pub fn machine_busy_ticks() -> anyhow::Result<u64> {
    let text = std::fs::read_to_string("/proc/stat").context("reading /proc/stat")?;
    let line = text.lines().next().context("empty /proc/stat")?;
    let values: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .map(str::parse)
        .collect::<Result<_, _>>()
        .context("cpu line")?;
    // user nice system idle iowait irq softirq steal (guest time is already in user).
    let total: u64 = values.iter().take(8).sum();
    let idle = values.get(3).copied().unwrap_or(0) + values.get(4).copied().unwrap_or(0);
    Ok(total - idle)
}

/// CPU use of the whole machine over a window, as % of one core (200 % = two busy cores).
pub struct MachineMeter {
    started: Instant,
    ticks: u64,
    ticks_per_s: f64,
}

impl MachineMeter {
    /// Starts measuring now.
    pub fn start() -> anyhow::Result<MachineMeter> {
        Ok(MachineMeter {
            started: Instant::now(),
            ticks: machine_busy_ticks()?,
            ticks_per_s: clock_ticks_per_s(),
        })
    }

    /// % of one core used by everything since [`MachineMeter::start`].
    pub fn percent_of_core(&self) -> anyhow::Result<f64> {
        let used_s = (machine_busy_ticks()? - self.ticks) as f64 / self.ticks_per_s;
        Ok(100.0 * used_s / self.started.elapsed().as_secs_f64())
    }
}

/// Where the `fleet` binary is: `$FLEET_BIN`, next to this bench's own target directory
/// (`<target>/release/deps/robot_service-… → <target>/release/fleet`),
/// `$CARGO_TARGET_DIR/release/fleet`, or `/root/.cache/fleet-target/release/fleet`.
pub fn locate_fleet_binary() -> anyhow::Result<PathBuf> {
    let mut candidates = Vec::new();
    if let Some(path) = std::env::var_os("FLEET_BIN") {
        candidates.push(PathBuf::from(path));
    }
    if let Ok(exe) = std::env::current_exe()
        && let Some(profile_dir) = exe.parent().and_then(Path::parent)
    {
        candidates.push(profile_dir.join("fleet"));
    }
    if let Some(target) = std::env::var_os("CARGO_TARGET_DIR") {
        candidates.push(PathBuf::from(target).join("release").join("fleet"));
    }
    candidates.push(PathBuf::from("/root/.cache/fleet-target/release/fleet"));
    candidates.iter().find(|path| path.is_file()).cloned().with_context(|| {
        format!("no `fleet` binary (build it with `cargo build --release -p fleet`); looked at {candidates:?}")
    })
}
