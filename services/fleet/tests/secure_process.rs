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

/// `fleet robot --id r0` with robot r1's secure config refuses at start-up, in one line
/// naming both, before any session opens (no router is up); with its own config it gets past
/// the check (and fails only for want of a router). The coordinator and the recorder refuse a
/// robot's config too. Fails if a process starts on another role's credentials (the robot
/// said "running" while the router denied everything it published).
#[test]
fn a_process_refuses_another_roles_credentials_at_start_up() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let port = tests::net::free_loopback_port()?;
    let spec = secure::ProfileSpec {
        router_hosts: vec!["127.0.0.1".to_owned()],
        port,
        ..secure::ProfileSpec::new(
            tmp.path().join("profile"),
            vec![RobotId::new("r0")?, RobotId::new("r1")?],
        )
    };
    let profile = secure::init(&spec, secure::OffsetDateTime::now_utc())?;
    let r1 = profile.dir.join("robot-r1.json5").to_string_lossy().into_owned();
    let out = tmp.path().join("out.mcap").to_string_lossy().into_owned();
    let refused = |args: &[&str], expected: &str| -> anyhow::Result<()> {
        let started = Instant::now();
        let output =
            fleet().args(args).args(["--zenoh-config", &r1]).env_remove("RUST_LOG").output()?;
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(started.elapsed() < Duration::from_secs(5), "{args:?} waited");
        let error = format!(
            "Error: --zenoh-config {r1}: its user name is `robot-r1`, not `{expected}`: the \
             router's access control would deny everything this process publishes \
             (`{expected}.json5` of the profile holds {expected}'s credentials)\n"
        );
        assert_eq!(stderr, error, "{args:?}");
        Ok(())
    };
    refused(&["robot", "--id", "r0"], "robot-r0")?;
    refused(&["sim", "--ids", "r1,r0"], "robot-r0")?;
    refused(&["coordinator", "--http", "127.0.0.1:0"], "coordinator")?;
    refused(&["record", "--out", &out], "observer")?;

    let own = fleet()
        .args(["robot", "--id", "r1", "--zenoh-config", &r1, "--no-wait-for-router"])
        .env_remove("RUST_LOG")
        .output()?;
    let stderr = String::from_utf8_lossy(&own.stderr);
    assert_eq!(own.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.starts_with(&format!("Error: no zenoh router answers at tls/127.0.0.1:{port}: ")),
        "its own credentials pass the check: {stderr}"
    );
    Ok(())
}
