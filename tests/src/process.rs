//! Real `fleet` processes: [`FleetProcess`] spawns the built binary ([`fleet_binary`]) with
//! its session flags, and ends it the ways a deployment sees: SIGTERM ([`FleetProcess::terminate`])
//! or SIGKILL ([`FleetProcess::kill`]). A process still running when its handle is dropped is
//! killed, so a failing test leaves nothing behind. [`client_of`] opens the test's own
//! session on such a router; [`wait_view`] waits until a coordinator's view is exactly the
//! fleet, all online.
//!
//! ```text
//! let router = FleetProcess::spawn("router", &["router", "--listen", &endpoint])?;
//! let coordinator = FleetProcess::spawn("coordinator", &["coordinator", "--mode", "client", "--connect", &endpoint])?;
//! coordinator.kill()?;
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{RobotState, RobotView};
use transport::SessionOptions;
use zenoh::Session;

use crate::fleet::Api;

/// Time a process gets to start and be seen.
pub const START_TIMEOUT: Duration = Duration::from_secs(30);

/// Where the `fleet` binary is: `$FLEET_BIN`, or the `fleet` the same `cargo` build put next
/// to this test binary (`<target>/<profile>/deps/faults-… → <target>/<profile>/fleet`; build it
/// with `cargo build --workspace --bins`, and with `--release` for the benches).
pub fn fleet_binary() -> anyhow::Result<PathBuf> {
    let mut candidates = Vec::new();
    if let Some(path) = std::env::var_os("FLEET_BIN") {
        candidates.push(PathBuf::from(path));
    }
    if let Ok(exe) = std::env::current_exe()
        && let Some(profile_dir) = exe.parent().and_then(Path::parent)
    {
        candidates.push(profile_dir.join("fleet"));
    }
    // Benches run from `<target>/release`: they need the release build.
    let release = std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent()?.parent()?.file_name().map(|name| name == "release"))
        .unwrap_or(false);
    let build = if release {
        "cargo build --release --workspace --bins"
    } else {
        "cargo build --workspace --bins"
    };
    candidates.iter().find(|path| path.is_file()).cloned().with_context(|| {
        format!("no `fleet` binary (build it first: `{build}`); looked at {candidates:?}")
    })
}

/// One running `fleet` process.
pub struct FleetProcess {
    name: String,
    child: Child,
    started: Instant,
}

impl FleetProcess {
    /// Spawns `fleet ARGS…`, logging warnings and errors to this test's stderr; `name` names
    /// it in errors.
    pub fn spawn(name: impl Into<String>, args: &[&str]) -> anyhow::Result<FleetProcess> {
        let name = name.into();
        let binary = fleet_binary()?;
        let child = Command::new(&binary)
            .args(args)
            .env("RUST_LOG", std::env::var("FLEET_TEST_LOG").unwrap_or_else(|_| "warn".into()))
            .env_remove("ZENOH_RUNTIME")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("spawning {name}: {} {args:?}", binary.display()))?;
        Ok(FleetProcess { name, child, started: Instant::now() })
    }

    /// The name it was spawned with.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// When it was spawned.
    pub fn started(&self) -> Instant {
        self.started
    }

    /// Its exit status if it has exited.
    pub fn try_wait(&mut self) -> anyhow::Result<Option<ExitStatus>> {
        self.child.try_wait().with_context(|| format!("waiting for {}", self.name))
    }

    /// `true` while it runs.
    pub fn is_running(&mut self) -> bool {
        matches!(self.try_wait(), Ok(None))
    }

    /// SIGKILL (a crash, a power cut) and reaps it.
    pub fn kill(mut self) -> anyhow::Result<()> {
        self.child.kill().with_context(|| format!("killing {}", self.name))?;
        self.child.wait().with_context(|| format!("reaping {}", self.name))?;
        Ok(())
    }

    /// Sends `signal` (`STOP`, `CONT`, …) with `kill -SIGNAL`: SIGSTOP freezes it as a long
    /// GC pause or a partition would, SIGCONT lets it go on.
    pub fn signal(&self, signal: &str) -> anyhow::Result<()> {
        let pid = self.pid().to_string();
        let sent = Command::new("kill").args([&format!("-{signal}"), &pid]).status()?;
        anyhow::ensure!(sent.success(), "kill -{signal} {pid} ({}) failed", self.name);
        Ok(())
    }

    /// SIGTERM, then waits at most `timeout` for the exit: its status and how long it took.
    pub async fn terminate(mut self, timeout: Duration) -> anyhow::Result<(ExitStatus, Duration)> {
        let pid = self.pid().to_string();
        let sent = Instant::now();
        let term = Command::new("kill").args(["-TERM", &pid]).status()?;
        anyhow::ensure!(term.success(), "kill -TERM {pid} ({}) failed", self.name);
        loop {
            if let Some(status) = self.try_wait()? {
                return Ok((status, sent.elapsed()));
            }
            anyhow::ensure!(
                sent.elapsed() < timeout,
                "{} still running {:.2} s after SIGTERM",
                self.name,
                timeout.as_secs_f64()
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }
}

impl Drop for FleetProcess {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The field of the process tests' fleets as a flag value, m: the VEX field.
fn field_arg() -> String {
    sim_agent::fleet::VEX_FIELD_M.to_string()
}

/// `fleet coordinator` on `http` and the VEX field, with no write rate limit (a
/// test's own load), plus `args`: its store and zenoh flags.
pub fn coordinator_process(
    name: &str,
    http: std::net::SocketAddr,
    args: &[&str],
) -> anyhow::Result<FleetProcess> {
    let http = http.to_string();
    let mut all = vec!["coordinator", "--http", &http, "--rate-limit-per-s", "0"];
    let field = field_arg();
    all.extend(["--field-width-m", &field, "--field-height-m", &field]);
    all.extend(args);
    FleetProcess::spawn(name, &all)
}

/// `fleet sim --robots n` on the VEX field, a client of the router at `endpoint`;
/// its robots are [`sim_ids`]`(n)`.
pub fn sim_client(endpoint: &str, robots: usize) -> anyhow::Result<FleetProcess> {
    let (robots, field) = (robots.to_string(), field_arg());
    FleetProcess::spawn(
        "fleet sim",
        &[
            "sim",
            "--robots",
            &robots,
            "--mode",
            "client",
            "--connect",
            endpoint,
            "--field-width-m",
            &field,
            "--field-height-m",
            &field,
        ],
    )
}

/// The ids `fleet sim --robots n` gives its robots: `r0` … `r{n-1}`.
pub fn sim_ids(n: usize) -> Vec<String> {
    (0..n).map(|idx| format!("r{idx}")).collect()
}

/// A loopback HTTP address with a port the OS just handed out (bound, then released).
pub fn free_http_addr() -> anyhow::Result<std::net::SocketAddr> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?)
}

/// A client session of the router at `endpoint`, retried while the router starts (at most
/// [`START_TIMEOUT`]).
pub async fn client_of(endpoint: &str) -> anyhow::Result<Session> {
    let deadline = Instant::now() + START_TIMEOUT;
    loop {
        match SessionOptions::client(endpoint).open().await {
            Ok(session) => return Ok(session),
            Err(error) if Instant::now() > deadline => {
                return Err(error).with_context(|| format!("no router on {endpoint}"));
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
        }
    }
}

/// `online`, `stale` or `offline`.
pub fn state_name(state: RobotState) -> &'static str {
    match state {
        RobotState::Online => "online",
        RobotState::Stale => "stale",
        RobotState::Offline => "offline",
    }
}

/// The robots of the view, by id, when the coordinator answers.
pub async fn view(api: &Api) -> Option<BTreeMap<String, RobotView>> {
    let robots = api.robots().await.ok()?;
    Some(robots.into_iter().map(|robot| (robot.robot_id.as_str().to_owned(), robot)).collect())
}

/// Why the view is not exactly `ids`, every one online with a pose and no duplicate id:
/// `None` when it is.
pub fn view_problem(view: &BTreeMap<String, RobotView>, ids: &[String]) -> Option<String> {
    let ghosts: Vec<&String> = view.keys().filter(|id| !ids.contains(id)).collect();
    let missing: Vec<&String> = ids.iter().filter(|id| !view.contains_key(*id)).collect();
    if !ghosts.is_empty() || !missing.is_empty() {
        return Some(format!("ghosts {ghosts:?}, missing {missing:?}"));
    }
    for (id, robot) in view {
        if robot.state != RobotState::Online || robot.pose.is_none() {
            return Some(format!("{id} is {}", state_name(robot.state)));
        }
        if robot.duplicate_id {
            return Some(format!("{id} is flagged as a duplicate id"));
        }
    }
    None
}

/// Waits until the view is exactly `ids`, all online ([`view_problem`]); how long it took.
pub async fn wait_view(api: &Api, ids: &[String], timeout: Duration) -> anyhow::Result<Duration> {
    let started = Instant::now();
    let mut last = String::from("no answer");
    while started.elapsed() < timeout {
        if let Some(view) = view(api).await {
            match view_problem(&view, ids) {
                None => return Ok(started.elapsed()),
                Some(problem) => last = problem,
            }
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    anyhow::bail!("the fleet view was not right within {:.1} s: {last}", timeout.as_secs_f64())
}
