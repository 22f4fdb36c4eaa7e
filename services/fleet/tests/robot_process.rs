//! `fleet robot` as a process, over real zenoh on loopback: the one path that runs the robot
//! service on zenoh's own single-thread runtime (see `src/runtime.rs`).

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use proto::{Pose, RobotId, RobotTopic, robot_key};
use tests::{GOAL_PERIOD, GoalStream, TestNet, Watch, floor_goal, live_tokens, wait_until};

/// Kills the child if the test fails before stopping it.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Names of the process's threads, from `/proc/<pid>/task/*/comm`.
fn thread_names(pid: u32) -> anyhow::Result<Vec<String>> {
    let mut names = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))? {
        names.push(std::fs::read_to_string(task?.path().join("comm"))?.trim().to_owned());
    }
    Ok(names)
}

/// How many `timerfd`s the process holds, from `/proc/<pid>/fd`.
fn open_timerfds(pid: u32) -> anyhow::Result<usize> {
    let mut count = 0;
    for fd in std::fs::read_dir(format!("/proc/{pid}/fd"))? {
        let target = std::fs::read_link(fd?.path()).unwrap_or_default();
        count += usize::from(target.to_string_lossy() == "anon_inode:[timerfd]");
    }
    Ok(count)
}

/// The process declares its token, publishes poses at 40 Hz from zenoh's one runtime (no
/// `tx`/`rx`/`net`/`acc` threads) paced by a kernel timer, drives toward a floor `+x` goal,
/// and on SIGTERM exits 0 and takes its token with it. Fails if the single-thread layout or
/// the kernel timer is lost, the loop does not keep its rate, or the process does not shut
/// down cleanly.
#[tokio::test(flavor = "multi_thread")]
async fn fleet_robot_runs_on_one_zenoh_thread_and_stops_on_sigterm() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let observer = net.client().await?;
    let id = RobotId::new("proc0")?;
    let alive_key = robot_key(&id, RobotTopic::Alive);
    let poses: Watch<Pose> = Watch::subscribe(&observer, robot_key(&id, RobotTopic::Pose)).await?;
    let truth: Watch<Pose> = Watch::subscribe(&observer, robot_key(&id, RobotTopic::Truth)).await?;

    let child = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(["robot", "--id", id.as_str(), "--mode", "client", "--connect", net.endpoint()])
        .args(["--x-m", "1.0", "--y-m", "1.0"])
        .env("RUST_LOG", "warn")
        .env_remove("ZENOH_RUNTIME")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()?;
    let mut child = KillOnDrop(child);
    let pid = child.0.id();
    wait_until(Duration::from_secs(20), "the robot's first pose", || poses.count() > 0).await?;
    assert_eq!(live_tokens(&observer, &alive_key).await?, 1, "one live token while it runs");

    let names = thread_names(pid)?;
    let zenoh_elsewhere: Vec<&String> = names
        .iter()
        .filter(|name| ["tx-", "rx-", "net-", "acc-"].iter().any(|p| name.starts_with(p)))
        .collect();
    assert!(zenoh_elsewhere.is_empty(), "zenoh runtimes not handed over: {names:?}");
    assert!(names.iter().any(|name| name.starts_with("app-")), "no zenoh app thread: {names:?}");
    assert!(open_timerfds(pid)? == 1, "the loop is not paced by its own kernel timer");

    let since = Instant::now();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let window_s = since.elapsed().as_secs_f64();
    let rate_hz = poses.since(since).len() as f64 / window_s;
    assert!((rate_hz - 40.0).abs() <= 0.05 * 40.0, "pose rate {rate_hz:.2} Hz");

    let start_x_m = truth.latest().map(|pose| pose.x_m).unwrap_or(f64::NAN);
    let goals =
        GoalStream::start(observer.clone(), id.clone(), floor_goal(0.3, 0.0, 0.0), GOAL_PERIOD);
    tokio::time::sleep(Duration::from_secs(1)).await;
    let report = goals.stop().await?;
    assert!(report.sent >= 20 && report.failed == 0, "{report:?}");
    let moved_x_m = truth.latest().map(|pose| pose.x_m).unwrap_or(f64::NAN) - start_x_m;
    assert!(moved_x_m > 0.1, "truth moved {moved_x_m:.3} m along +x in 1 s of +0.3 m/s goals");

    let term = Command::new("kill").args(["-TERM", &pid.to_string()]).status()?;
    assert!(term.success());
    let deadline = Instant::now() + Duration::from_secs(10);
    let status = loop {
        if let Some(status) = child.0.try_wait()? {
            break status;
        }
        anyhow::ensure!(Instant::now() < deadline, "fleet robot ignored SIGTERM for 10 s");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(status.success(), "exit status {status}");
    let mut gone = false;
    for _ in 0..50 {
        if live_tokens(&observer, &alive_key).await? == 0 {
            gone = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(gone, "the liveliness token outlived the process");
    net.close().await
}
