//! Processes started before their router wait for it: `fleet robot`, `fleet sim`, `fleet
//! coordinator --mode client`, `fleet record` and `fleet play` keep trying to open their
//! client session, say once that they wait and once that they connected, and exit 0 at a
//! signal while they wait. `--no-wait-for-router` exits at once with one clean line.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::{Pose, RobotId, RobotTopic, robot_key};
use tests::{Watch, live_tokens, wait_until};
use transport::SessionOptions;

/// How long a process must keep waiting for the test to count it as waiting.
const STILL_WAITING_AFTER: Duration = Duration::from_millis(1500);

/// A `fleet` child whose stderr lines are collected; killed if the test fails first.
struct Fleet {
    child: Child,
    stderr: Arc<Mutex<Vec<String>>>,
}

impl Fleet {
    /// Starts `fleet args…` with the default log filter (no `RUST_LOG`).
    fn spawn(args: &[&str]) -> anyhow::Result<Fleet> {
        let mut child = Command::new(env!("CARGO_BIN_EXE_fleet"))
            .args(args)
            .env_remove("RUST_LOG")
            .env_remove("ZENOH_RUNTIME")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()?;
        let stderr = Arc::new(Mutex::new(Vec::new()));
        if let Some(pipe) = child.stderr.take() {
            let lines = stderr.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                    lines.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).push(line);
                }
            });
        }
        Ok(Fleet { child, stderr })
    }

    fn lines(&self) -> Vec<String> {
        self.stderr.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).clone()
    }

    /// How many stderr lines contain `text`.
    fn count(&self, text: &str) -> usize {
        self.lines().iter().filter(|line| line.contains(text)).count()
    }

    fn running(&mut self) -> anyhow::Result<bool> {
        Ok(self.child.try_wait()?.is_none())
    }

    /// SIGTERM, then the exit status within 10 s.
    async fn terminate(&mut self) -> anyhow::Result<ExitStatus> {
        let pid = self.child.id().to_string();
        anyhow::ensure!(Command::new("kill").args(["-TERM", &pid]).status()?.success());
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status);
            }
            anyhow::ensure!(Instant::now() < deadline, "fleet ignored SIGTERM for 10 s");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn waiting_line(endpoint: &str) -> String {
    format!("waiting for the zenoh router at {endpoint} (Connection refused")
}

/// `fleet robot` started with no router up is still running 1.5 s later, has said once that
/// it waits (and nothing with a source path), comes up once a router listens on its endpoint
/// (its liveliness token and poses appear), says once that it connected, and exits 0 at
/// SIGTERM. Fails if the robot exits without its router (what it did), waits silently or
/// says it more than once, or does not come up when the router does.
#[tokio::test(flavor = "multi_thread")]
async fn a_robot_started_before_its_router_waits_for_it() -> anyhow::Result<()> {
    let endpoint = transport::free_loopback_endpoint()?;
    let mut robot = Fleet::spawn(&["robot", "--id", "r5", "--connect", &endpoint])?;
    tokio::time::sleep(STILL_WAITING_AFTER).await;
    assert!(robot.running()?, "fleet robot exited without its router: {:?}", robot.lines());
    assert_eq!(robot.count(&waiting_line(&endpoint)), 1, "{:?}", robot.lines());
    assert_eq!(robot.count(".rs:"), 0, "zenoh's source paths: {:?}", robot.lines());

    let router = SessionOptions::router(endpoint.clone()).open().await?;
    let id = RobotId::new("r5")?;
    let poses: Watch<Pose> = Watch::subscribe(&router, robot_key(&id, RobotTopic::Pose)).await?;
    wait_until(Duration::from_secs(10), "r5's poses", || poses.count() > 5).await?;
    assert_eq!(live_tokens(&router, &robot_key(&id, RobotTopic::Alive)).await?, 1);
    let connected = format!("connected to the zenoh router at {endpoint} after ");
    assert_eq!(robot.count(&connected), 1, "{:?}", robot.lines());
    assert_eq!(robot.count("waiting for the zenoh router"), 1, "{:?}", robot.lines());

    let status = robot.terminate().await?;
    assert!(status.success(), "exit status {status}, {:?}", robot.lines());
    router.close().await.map_err(|error| anyhow::anyhow!("{error}"))?;
    Ok(())
}

/// Every subcommand that opens a client session waits for its router the same way, and a
/// SIGTERM while it waits is a clean exit (0). Fails if any of them exits without its
/// router, does not say once that it waits, or exits non-zero at the signal.
#[tokio::test(flavor = "multi_thread")]
async fn every_client_waits_for_its_router_and_stops_at_a_signal() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let recording = tmp.path().join("out.mcap").to_string_lossy().into_owned();
    let endpoint = transport::free_loopback_endpoint()?;
    let connect = ["--connect", endpoint.as_str()];
    #[rustfmt::skip]
    let commands: Vec<Vec<&str>> = vec![
        vec!["robot", "--id", "r5"],
        vec!["sim", "--robots", "2"],
        vec!["sim", "--robots", "2", "--session-per-robot"],
        vec!["coordinator", "--no-state", "--mode", "client", "--http", "127.0.0.1:0"],
        vec!["record", "--out", &recording],
    ];
    let mut processes = Vec::new();
    for command in &commands {
        let args: Vec<&str> = command.iter().chain(&connect).copied().collect();
        processes.push((command, Fleet::spawn(&args)?));
    }
    tokio::time::sleep(STILL_WAITING_AFTER).await;
    for (command, process) in &mut processes {
        assert!(process.running()?, "{command:?} exited without its router: {:?}", process.lines());
        let waiting = process.count(&waiting_line(&endpoint));
        assert_eq!(waiting, 1, "{command:?}: {:?}", process.lines());
    }
    for (command, process) in &mut processes {
        let started = Instant::now();
        let status = process.terminate().await?;
        assert!(status.success(), "{command:?}: exit status {status}, {:?}", process.lines());
        assert!(started.elapsed() < Duration::from_secs(3), "{command:?}: {:?}", started.elapsed());
    }
    Ok(())
}

/// With `--no-wait-for-router` a client with no router exits 1 at once, and all it says
/// besides info lines is one line naming the endpoint (no zenoh source paths, no repeated
/// cause). Fails if it waits, exits 0, or warns or errs in any other words.
#[tokio::test(flavor = "multi_thread")]
async fn no_wait_for_router_fails_at_once_in_one_line() -> anyhow::Result<()> {
    let endpoint = transport::free_loopback_endpoint()?;
    for command in [&["robot", "--id", "r5"][..], &["sim", "--robots", "1"], &["record", "--out"]] {
        let tmp = tempfile::tempdir()?;
        let recording = tmp.path().join("out.mcap").to_string_lossy().into_owned();
        let mut args: Vec<&str> = command.to_vec();
        if command[0] == "record" {
            args.push(&recording);
        }
        args.extend(["--connect", &endpoint, "--no-wait-for-router"]);
        let started = Instant::now();
        let mut process = Fleet::spawn(&args)?;
        let status = loop {
            if let Some(status) = process.child.try_wait()? {
                break status;
            }
            anyhow::ensure!(started.elapsed() < Duration::from_secs(10), "{args:?} waited");
            tokio::time::sleep(Duration::from_millis(10)).await;
        };
        assert_eq!(status.code(), Some(1), "{args:?}: {:?}", process.lines());
        assert!(started.elapsed() < Duration::from_secs(5), "{args:?}: {:?}", started.elapsed());
        // The reader thread may still be copying the last line.
        wait_until(Duration::from_secs(2), "the error line", || !process.lines().is_empty())
            .await?;
        let expected = format!(
            "Error: no zenoh router answers at {endpoint}: Connection refused (os error 111)"
        );
        // Besides the info lines of what started (`fleet sim` says it is starting).
        let said: Vec<String> =
            process.lines().into_iter().filter(|line| !line.contains(" INFO ")).collect();
        assert_eq!(said, [expected], "{args:?}: {:?}", process.lines());
    }
    Ok(())
}
