//! `fleet record`, `fleet replay --mcap` and `fleet coordinator --record` as processes, over
//! real zenoh on loopback, with simulated robots in the test process.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::RobotId;
use serde_json::{Value, json};
use tests::fleet::Api;
use tests::{
    GOAL_PERIOD, GoalStream, RobotHandle, SimRobotOptions, TestNet, floor_goal,
    spawn_sim_robot_with, wait_until,
};

/// Kills the child if the test fails before it ends.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn temp_file(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("fleet-record-process-{}-{name}.mcap", std::process::id()))
}

async fn spawn_robot(net: &TestNet, id: &str) -> anyhow::Result<RobotHandle> {
    let options = SimRobotOptions { publish_ticks: true, ..SimRobotOptions::new(id)? };
    spawn_sim_robot_with(net, options).await
}

/// Waits for the child to exit (after a signal) for at most `timeout`.
async fn wait_exit(
    child: &mut Child,
    timeout: Duration,
) -> anyhow::Result<std::process::ExitStatus> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(status);
        }
        anyhow::ensure!(Instant::now() < deadline, "the process did not exit in {timeout:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// `line` without terminal colour sequences (`ESC [ … m`), as the log may have them.
fn without_ansi(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Reads a file from the start with the `mcap` crate's linear reader, as far as it goes:
/// the topic of every message, and the error that ended it, if any.
fn read_linear(path: &Path) -> anyhow::Result<(Vec<String>, Option<String>)> {
    let file = BufReader::new(std::fs::File::open(path)?);
    let mut messages = Vec::new();
    for message in mcap::io::MessageReader::new(file) {
        match message {
            Ok(message) => messages.push(message.channel.topic.clone()),
            Err(error) => return Ok((messages, Some(error.to_string()))),
        }
    }
    Ok((messages, None))
}

/// `fleet record` killed with SIGKILL mid-recording leaves a file from which every message
/// of every complete chunk reads back with the `mcap` crate (at least as many as the recorder
/// reported flushed before the kill), and `fleet replay --mcap` on that file reproduces the
/// live odometry poses to 1e-9. Fails if chunks are lost or unreadable after a kill, or if the
/// replayed odometry differs from the robot's.
#[tokio::test(flavor = "multi_thread")]
async fn a_killed_recorder_leaves_readable_chunks_that_replay_exactly() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let robot = spawn_robot(&net, "r0").await?;
    let driver = net.client().await?;
    let goals =
        GoalStream::start(driver, RobotId::new("r0")?, floor_goal(0.2, 0.1, 0.7), GOAL_PERIOD);
    let path = temp_file("killed");
    let child = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(["record", "--out"])
        .arg(&path)
        .args(["--mode", "client", "--connect", net.endpoint(), "--flush-interval-s", "0.5"])
        .env("RUST_LOG", "warn,recorder=debug")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()?;
    let mut child = KillOnDrop(child);
    let flushed = Arc::new(Mutex::new(0_u64));
    if let Some(stderr) = child.0.stderr.take() {
        let flushed = flushed.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let line = without_ansi(&line);
                let count = line
                    .split("messages_flushed=")
                    .nth(1)
                    .and_then(|rest| rest.split_whitespace().next())
                    .and_then(|n| n.parse::<u64>().ok());
                if let Some(count) = count {
                    *flushed.lock().unwrap_or_else(|p| p.into_inner()) = count;
                }
            }
        });
    }
    let flushed_now = || *flushed.lock().unwrap_or_else(|p| p.into_inner());
    wait_until(Duration::from_secs(30), "the recorder's first flushed chunk", || flushed_now() > 0)
        .await?;
    tokio::time::sleep(Duration::from_millis(2_700)).await;
    let flushed_before_kill = flushed_now();
    child.0.kill()?;
    child.0.wait()?;
    goals.stop().await?;
    robot.stop().await?;

    let (messages, end) = read_linear(&path)?;
    assert!(end.is_some(), "a killed recorder's file has no summary or footer to end it");
    assert!(
        messages.len() as u64 >= flushed_before_kill && flushed_before_kill >= 200,
        "{} messages read back, {flushed_before_kill} flushed before the kill",
        messages.len()
    );
    let ticks = messages.iter().filter(|topic| *topic == "fleet/v1/robots/r0/ticks").count();
    assert!(ticks >= 80, "{ticks} ticks read back");

    let output = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(["replay", "--mcap"])
        .arg(&path)
        .args(["--robot", "r0"])
        .output()?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    let stdout = String::from_utf8(output.stdout)?;
    let mut rows = stdout.lines();
    assert_eq!(
        rows.next(),
        Some("seq,x_m,y_m,heading_rad,slip_residual_m,live_x_m,live_y_m,live_heading_rad")
    );
    let mut compared = 0;
    for row in rows {
        let fields: Vec<&str> = row.split(',').collect();
        let number = |idx: usize| fields[idx].parse::<f64>();
        let (Ok(live_x), Ok(live_y), Ok(live_heading)) = (number(5), number(6), number(7)) else {
            continue;
        };
        let (x, y, heading) = (number(1)?, number(2)?, number(3)?);
        assert!((x - live_x).abs() <= 1e-9 && (y - live_y).abs() <= 1e-9, "{row}");
        assert!((heading - live_heading).abs() <= 1e-9, "{row}");
        compared += 1;
    }
    assert!(compared >= 80, "{compared} replayed poses compared\n{stderr}");
    assert!(stderr.contains("cut short"), "the summary says the file is cut short: {stderr}");
    let _ = std::fs::remove_file(&path);
    net.close().await
}

/// `fleet coordinator --record FILE`: a goal posted to its API is in the file's
/// `coordinator/api` channel (request and 202 response), its goal events in
/// `coordinator/events`, the goal marker in the robot's Foxglove scene, and the coordinator's
/// own `cmd_vel` on the robot's channel; SIGTERM finishes the file with its summary. Fails if
/// the hook, the event feed or the clean finish is lost.
#[tokio::test(flavor = "multi_thread")]
async fn the_coordinator_records_its_api_and_goal_events() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let robot = spawn_robot(&net, "r0").await?;
    let http: SocketAddr = {
        let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
        listener.local_addr()?
    };
    let path = temp_file("coordinator");
    let child = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(["coordinator", "--http", &http.to_string(), "--record"])
        .arg(&path)
        .args(["--mode", "client", "--connect", net.endpoint()])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()?;
    let mut child = KillOnDrop(child);
    let api = Api::new(http, None);
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let online = match api.robot("r0").await {
            Ok(view) => serde_json::to_value(view.state)?.as_str() == Some("online"),
            Err(_) => false,
        };
        if online {
            break;
        }
        anyhow::ensure!(Instant::now() < deadline, "r0 never online at the coordinator");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let goal = api.post_goal("r0", json!({"x_m": 0.8, "y_m": 0.5, "heading_rad": 0.5})).await?;
    tokio::time::sleep(Duration::from_millis(600)).await;
    let canceled = api.delete("/api/robots/r0/goal").await?;
    assert_eq!(canceled.status, 200, "{}", canceled.body);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let term = Command::new("kill").args(["-TERM", &child.0.id().to_string()]).status()?;
    assert!(term.success());
    let status = wait_exit(&mut child.0, Duration::from_secs(15)).await?;
    assert!(status.success(), "exit status {status}");
    robot.stop().await?;

    let bytes = std::fs::read(&path)?;
    assert!(mcap::Summary::read(&bytes)?.is_some(), "SIGTERM finishes the file with its summary");
    let mut by_topic: std::collections::BTreeMap<String, Vec<Value>> = Default::default();
    for message in mcap::MessageStream::new(&bytes)? {
        let message = message?;
        let json: Value = serde_json::from_slice(&message.data)?;
        by_topic.entry(message.channel.topic.clone()).or_default().push(json);
    }
    let exchanges = by_topic.get("coordinator/api").cloned().unwrap_or_default();
    let posted = exchanges
        .iter()
        .find(|e| e["method"] == "POST" && e["path"] == "/api/robots/r0/goal")
        .ok_or_else(|| anyhow::anyhow!("no recorded goal request in {exchanges:?}"))?;
    assert_eq!(posted["status"], 202);
    assert_eq!(posted["request"]["x_m"], 0.8);
    assert_eq!(posted["response"]["goal_id"], goal.goal_id);
    assert!(exchanges.iter().any(|e| e["method"] == "DELETE" && e["status"] == 200));
    let events = by_topic.get("coordinator/events").cloned().unwrap_or_default();
    let states: Vec<&str> = events
        .iter()
        .filter(|event| event["type"] == "goal")
        .filter_map(|event| event["goal"]["state"].as_str())
        .collect();
    assert!(states.contains(&"accepted") && states.contains(&"canceled"), "{states:?}");
    let scenes = by_topic.get("/foxglove/r0/scene").cloned().unwrap_or_default();
    assert!(
        scenes.iter().any(|scene| scene["entities"][1]["id"] == "r0/goal"),
        "the goal marker is drawn while the goal is live"
    );
    assert!(by_topic.get("fleet/v1/robots/r0/cmd_vel").is_some_and(|goals| !goals.is_empty()));
    let _ = std::fs::remove_file(&path);
    net.close().await
}
