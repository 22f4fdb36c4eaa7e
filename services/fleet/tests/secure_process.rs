//! The secure deployment as processes: `fleet secure init` writes the profile, `fleet router
//! --zenoh-config router.json5` serves it, `fleet robot --zenoh-config robot-r0.json5` joins
//! it, and a session opened from `observer.json5` sees the robot.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use proto::{Pose, RobotId, RobotTopic, robot_key};
use tests::{Watch, wait_until};
use transport::{SessionOptions, ZenohConfigFile};

/// Kills the child if the test fails before stopping it.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn fleet() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_fleet"));
    command.env("RUST_LOG", "warn").stdin(Stdio::null());
    command
}

fn spawn(args: &[&str]) -> anyhow::Result<KillOnDrop> {
    Ok(KillOnDrop(fleet().args(args).stdout(Stdio::null()).spawn()?))
}

/// SIGTERM, then the exit status within 10 s.
fn terminate(child: &mut KillOnDrop) -> anyhow::Result<std::process::ExitStatus> {
    let pid = child.0.id().to_string();
    anyhow::ensure!(Command::new("kill").args(["-TERM", &pid]).status()?.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Some(status) = child.0.try_wait()? {
            return Ok(status);
        }
        anyhow::ensure!(Instant::now() < deadline, "process {pid} ignored SIGTERM for 10 s");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[cfg(unix)]
fn mode(path: &Path) -> anyhow::Result<u32> {
    use std::os::unix::fs::PermissionsExt as _;
    Ok(std::fs::metadata(path)?.permissions().mode() & 0o777)
}

/// Fails if `secure init`, `router`, or `--zenoh-config` on `robot` breaks, if keys are
/// readable by others, or if the router accepts a client's config.
#[tokio::test(flavor = "multi_thread")]
async fn secure_init_router_and_robot_processes_work_together() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path().join("profile");
    let port = transport::free_loopback_endpoint()?
        .rsplit(':')
        .next()
        .and_then(|port| port.parse::<u16>().ok())
        .ok_or_else(|| anyhow::anyhow!("no free port"))?;
    let listen = format!("tls/127.0.0.1:{port}");
    let output = fleet()
        .args(["secure", "init", "--robots", "r0", "--router-host", "127.0.0.1"])
        .args(["--port", &port.to_string(), "--listen", &listen, "--dir"])
        .arg(&dir)
        .output()?;
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("fleet router --zenoh-config"), "{stdout}");
    #[cfg(unix)]
    for key in ["ca-key.pem", "router-key.pem", "robot-r0-key.pem", "passwords.txt"] {
        assert_eq!(mode(&dir.join(key))?, 0o600, "{key}");
    }
    let again = fleet().args(["secure", "init", "--robots", "r0", "--dir"]).arg(&dir).output()?;
    assert!(!again.status.success(), "a second init must not overwrite the profile");

    let config = |name: &str| dir.join(name).to_string_lossy().into_owned();
    let refused = fleet().args(["router", "--zenoh-config", &config("robot-r0.json5")]).output()?;
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("mode"), "{refused:?}");

    let mut router = spawn(&["router", "--zenoh-config", &config("router.json5")])?;
    let observer_options = SessionOptions::default()
        .with_zenoh_config(Some(ZenohConfigFile::load(dir.join("observer.json5"))?));
    let deadline = Instant::now() + Duration::from_secs(20);
    let observer = loop {
        match observer_options.open().await {
            Ok(session) => break session,
            Err(error) if Instant::now() >= deadline => anyhow::bail!("no router: {error}"),
            Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
        }
    };
    let id = RobotId::new("r0")?;
    let poses: Watch<Pose> = Watch::subscribe(&observer, robot_key(&id, RobotTopic::Pose)).await?;
    let mut robot = spawn(&["robot", "--id", "r0", "--zenoh-config", &config("robot-r0.json5")])?;
    wait_until(Duration::from_secs(20), "r0's poses at the observer", || poses.count() > 10)
        .await?;

    assert!(terminate(&mut robot)?.success(), "fleet robot's exit status");
    observer.close().await.map_err(|error| anyhow::anyhow!("{error}"))?;
    assert!(terminate(&mut router)?.success(), "fleet router's exit status");
    Ok(())
}
