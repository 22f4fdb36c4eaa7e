//! Real `fleet` processes whose stdout and stderr are pipes that are closed, or that nobody
//! reads: a process must never die, abort or wedge because its output can't be written.
//!
//! Before the fix, the first log line written to a closed stderr made tracing-subscriber
//! report the failure with `eprintln!`, which panics on that same stderr: `fleet sim` aborted
//! (exit 134), `fleet robot` died at its first warning, and SIGTERM was ignored.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use proto::{Pose, RobotId, RobotTopic, robot_key};
use tests::{GOAL_PERIOD, GoalStream, TestNet, Watch, floor_goal, send_raw, wait_until};

/// Kills the child if the test fails before it stopped.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl KillOnDrop {
    fn pid(&self) -> u32 {
        self.0.id()
    }

    /// `None` while the process runs.
    fn exited(&mut self) -> anyhow::Result<Option<ExitStatus>> {
        Ok(self.0.try_wait()?)
    }

    /// Sends SIGTERM and waits at most `within` for the exit.
    async fn terminate(&mut self, within: Duration) -> anyhow::Result<(ExitStatus, Duration)> {
        let sent = Instant::now();
        let term = Command::new("kill").args(["-TERM", &self.pid().to_string()]).status()?;
        anyhow::ensure!(term.success(), "kill -TERM failed");
        loop {
            if let Some(status) = self.0.try_wait()? {
                return Ok((status, sent.elapsed()));
            }
            anyhow::ensure!(sent.elapsed() < within, "still running {within:?} after SIGTERM");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

/// What the child's stdout and stderr are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Output {
    /// Pipes whose read ends this test closes at once: every write fails with EPIPE.
    Closed,
    /// Pipes this test holds open and never reads: writes block once the buffer is full.
    Stalled,
}

/// Spawns `fleet args…` with `RUST_LOG=log` and its output as `output` says. For
/// [`Output::Stalled`] the returned pipes must be kept alive (and not read).
fn spawn(
    args: &[&str],
    log: &str,
    output: Output,
) -> anyhow::Result<(KillOnDrop, Option<(std::process::ChildStdout, std::process::ChildStderr)>)> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(args)
        .env("RUST_LOG", log)
        .env_remove("ZENOH_RUNTIME")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let stdout = child.stdout.take();
    let stderr = child.stderr.take();
    let pipes = match output {
        Output::Closed => None,
        Output::Stalled => stdout.zip(stderr),
    };
    Ok((KillOnDrop(child), pipes))
}

/// A robot process logging at debug into closed pipes keeps its 40 Hz loop, takes goals
/// (after a burst of rejected ones, each a WARN line), and exits 0 on SIGTERM within 2 s.
async fn a_robot_keeps_driving(output: Output, log: &str) -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let observer = net.client().await?;
    let id = RobotId::new(format!(
        "pipe-{}",
        if output == Output::Closed { "closed" } else { "stalled" }
    ))?;
    let poses: Watch<Pose> = Watch::subscribe(&observer, robot_key(&id, RobotTopic::Pose)).await?;
    let truth: Watch<Pose> = Watch::subscribe(&observer, robot_key(&id, RobotTopic::Truth)).await?;
    let args = ["robot", "--id", id.as_str(), "--mode", "client", "--connect", net.endpoint()];
    let (mut child, _pipes) = spawn(&args, log, output)?;
    wait_until(Duration::from_secs(20), "the robot's first pose", || poses.count() > 0).await?;
    // Rejected goals: each one a WARN line (rate-limited to one a second by the robot).
    for _ in 0..20 {
        send_raw(&observer, &robot_key(&id, RobotTopic::CmdVel), b"{not json".to_vec()).await?;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let since = Instant::now();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let rate_hz = poses.since(since).len() as f64 / since.elapsed().as_secs_f64();
    assert!(rate_hz > 36.0, "{output:?}: pose rate {rate_hz:.1} Hz with its logs going nowhere");
    assert!(child.exited()?.is_none(), "{output:?}: the robot died");
    let start_x_m = truth.latest().map_or(f64::NAN, |pose| pose.x_m);
    let goals =
        GoalStream::start(observer.clone(), id.clone(), floor_goal(0.3, 0.0, 0.0), GOAL_PERIOD);
    tokio::time::sleep(Duration::from_secs(1)).await;
    goals.stop().await?;
    let moved_x_m = truth.latest().map_or(f64::NAN, |pose| pose.x_m) - start_x_m;
    assert!(moved_x_m > 0.1, "{output:?}: moved {moved_x_m:.3} m in 1 s of 0.3 m/s goals");
    let (status, took) = child.terminate(Duration::from_secs(2)).await?;
    assert!(status.success(), "{output:?}: exit {status} after SIGTERM");
    println!(
        "robot, output {output:?}, RUST_LOG={log}: {rate_hz:.1} Hz, exit 0 {took:.2?} after SIGTERM"
    );
    net.close().await
}

#[tokio::test(flavor = "multi_thread")]
async fn a_robot_logging_into_a_closed_pipe_keeps_driving_and_stops_on_sigterm()
-> anyhow::Result<()> {
    a_robot_keeps_driving(Output::Closed, "debug").await
}

/// Zenoh's trace logging fills a 64 KiB pipe buffer within a second; nobody reads it.
#[tokio::test(flavor = "multi_thread")]
async fn a_robot_logging_into_a_stalled_pipe_keeps_driving_and_stops_on_sigterm()
-> anyhow::Result<()> {
    a_robot_keeps_driving(Output::Stalled, "trace").await
}

/// The coordinator with its logs into a closed pipe keeps answering (requests that log a
/// WARN included) and exits 0 on SIGTERM within 2 s.
#[tokio::test(flavor = "multi_thread")]
async fn a_coordinator_logging_into_a_closed_pipe_keeps_serving_and_stops_on_sigterm()
-> anyhow::Result<()> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let http = format!("127.0.0.1:{port}");
    let zenoh = transport::free_loopback_endpoint()?;
    let args = ["coordinator", "--http", &http, "--listen", &zenoh];
    let (mut child, _) = spawn(&args, "debug", Output::Closed)?;
    let client = reqwest::Client::builder().timeout(Duration::from_secs(2)).build()?;
    let health = format!("http://{http}/healthz");
    let deadline = Instant::now() + Duration::from_secs(20);
    while !client.get(&health).send().await.is_ok_and(|r| r.status().is_success()) {
        anyhow::ensure!(Instant::now() < deadline, "the coordinator never answered");
        anyhow::ensure!(child.exited()?.is_none(), "the coordinator died");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    for engaged in [true, false, true, false] {
        let method = if engaged { reqwest::Method::POST } else { reqwest::Method::DELETE };
        let reply = client.request(method, format!("http://{http}/api/estop")).send().await?;
        assert_eq!(reply.status(), 200, "the e-stop request (it logs a WARN)");
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(client.get(&health).send().await?.status().is_success(), "still serving");
    let (status, took) = child.terminate(Duration::from_secs(2)).await?;
    assert!(status.success(), "exit {status} after SIGTERM");
    println!("coordinator, closed pipes: exit 0 {took:.2?} after SIGTERM");
    Ok(())
}

/// `fleet sim --robots 1 --mode peer 2>&1 | head -2` aborted with exit 134.
#[tokio::test(flavor = "multi_thread")]
async fn a_sim_logging_into_a_closed_pipe_keeps_running_and_stops_on_sigterm() -> anyhow::Result<()>
{
    let (mut child, _) =
        spawn(&["sim", "--robots", "1", "--mode", "peer"], "debug", Output::Closed)?;
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert_eq!(child.exited()?, None, "the sim died with its logs going nowhere");
    let (status, took) = child.terminate(Duration::from_secs(2)).await?;
    assert!(status.success(), "exit {status} after SIGTERM");
    println!("sim, closed pipes: exit 0 {took:.2?} after SIGTERM");
    Ok(())
}

/// `fleet replay … | head -2`: the reader goes away; replay stops quietly with exit 0.
#[test]
fn replay_into_a_reader_that_goes_away_exits_quietly() -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("fleet-pipes-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let ticks = dir.join("long.csv");
    // Far more output than a pipe buffers, so the write after `head` left must fail.
    let mut csv = String::from("d0,d1,d2,d3\n");
    for _ in 0..200_000 {
        csv.push_str("20,-20,-20,20\n");
    }
    std::fs::write(&ticks, csv)?;
    let mut child = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(["replay", "--ticks"])
        .arg(&ticks)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let stdout = child.stdout.take().ok_or_else(|| anyhow::anyhow!("no stdout"))?;
    let mut lines = BufReader::new(stdout).lines();
    assert_eq!(
        lines.next().transpose()?.as_deref(),
        Some("loop,x_m,y_m,heading_rad,slip_residual_m")
    );
    assert!(lines.next().transpose()?.is_some_and(|row| row.starts_with("0,")));
    drop(lines);
    let output = child.wait_with_output()?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "exit {}: {stderr}", output.status);
    assert!(stderr.trim().is_empty(), "nothing to say about a reader that left: {stderr}");
    Ok(())
}
