//! Real `fleet` processes: [`FleetProcess`] spawns the built binary ([`fleet_binary`]) with
//! its session flags, and ends it the ways a deployment sees: SIGTERM ([`FleetProcess::terminate`])
//! or SIGKILL ([`FleetProcess::kill`]). A process still running when its handle is dropped is
//! killed, so a failing test leaves nothing behind.
//!
//! ```text
//! let router = FleetProcess::spawn("router", &["router", "--listen", &endpoint])?;
//! let coordinator = FleetProcess::spawn("coordinator", &["coordinator", "--mode", "client", "--connect", &endpoint])?;
//! coordinator.kill()?;
//! ```

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;

/// Where the `fleet` binary is: `$FLEET_BIN`, or the `fleet` the same `cargo` build put next
/// to this test binary (`<target>/<profile>/deps/faults-… → <target>/<profile>/fleet`; build it
/// with `cargo build --workspace --bins`).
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
    candidates.iter().find(|path| path.is_file()).cloned().with_context(|| {
        format!(
            "no `fleet` binary (build it first: `cargo build --workspace --bins`); looked at {candidates:?}"
        )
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

/// A loopback HTTP address with a port the OS just handed out (bound, then released).
pub fn free_http_addr() -> anyhow::Result<std::net::SocketAddr> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?)
}
