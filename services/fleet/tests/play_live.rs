//! `fleet play` against a network where the recorded robots are live: when every one is,
//! it fails at once naming them, instead of pacing through the whole recording first; when
//! some are, it plays the others and names the refused ones.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use proto::{RobotId, RobotStatus, RobotTopic, robot_key};
use recorder::channels::ChannelSpec;
use recorder::file::McapSink;
use recorder::schemas::SchemaId;
use tests::{TestNet, Watch, wait_until};

/// Writes a recording in which each of `ids` publishes a status at 0 s and again at
/// `length_s`, so that playing it through takes `length_s`.
fn write_recording(path: &Path, ids: &[&str], length_s: u64) -> anyhow::Result<()> {
    let mut sink = McapSink::create(path)?;
    let spec = ChannelSpec::json(SchemaId::RobotStatus);
    let start_ns = 1_700_000_000_000_000_000_u64;
    for at_s in [0, length_s] {
        for id in ids {
            let mut status: serde_json::Value = serde_json::from_str(RobotStatus::EXAMPLE_JSON)?;
            status["robot_id"] = (*id).into();
            let key = robot_key(&RobotId::new(*id)?, RobotTopic::Status);
            let at_ns = start_ns + at_s * 1_000_000_000;
            sink.write(&key, &spec, at_ns, at_ns, &serde_json::to_vec(&status)?);
        }
    }
    let stats = sink.finish();
    anyhow::ensure!(stats.write_errors == 0, "{stats:?}");
    Ok(())
}

/// Runs `fleet play FILE` against `net` to its end: exit code, stderr, how long it took.
fn play(net: &TestNet, file: &Path) -> anyhow::Result<(Option<i32>, String, Duration)> {
    let started = Instant::now();
    let output = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .arg("play")
        .arg(file)
        .args(["--connect", net.endpoint()])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()?;
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    Ok((output.status.code(), stderr, started.elapsed()))
}

/// Every recorded robot live: `fleet play` of a 15 s recording fails within 5 s with an error
/// naming both ids. Fails if it waits out the recording (what it did), exits 0, or does not
/// name the ids.
#[tokio::test(flavor = "multi_thread")]
async fn play_fails_at_once_when_every_recorded_robot_is_live() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let tmp = tempfile::tempdir()?;
    let file = tmp.path().join("fleet.mcap");
    write_recording(&file, &["r0", "r1"], 15)?;
    let live = net.client().await?;
    let mut tokens = Vec::new();
    for id in ["r0", "r1"] {
        let key = robot_key(&RobotId::new(id)?, RobotTopic::Alive);
        tokens.push(live.liveliness().declare_token(key).await.map_err(anyhow::Error::msg)?);
    }
    let (code, stderr, took) = play(&net, &file)?;
    assert_eq!(code, Some(1), "{stderr}");
    assert!(took < Duration::from_secs(5), "took {took:?} for a 15 s recording");
    let error = stderr.lines().find(|line| line.starts_with("Error: ")).unwrap_or_default();
    assert_eq!(
        error,
        format!(
            "Error: every robot of {} is live on the network (r0, r1): nothing to play; play \
             them beside the live fleet under other ids with --id-prefix",
            file.display()
        ),
        "{stderr}"
    );
    drop(tokens);
    net.close().await
}

/// One of two recorded robots live: the other plays (its status arrives marked replay) and
/// `fleet play` then fails naming the live one. Fails if the live id is played, the other is
/// not, or the refusal is not an error.
#[tokio::test(flavor = "multi_thread")]
async fn play_plays_the_robots_that_are_not_live_and_names_the_others() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let tmp = tempfile::tempdir()?;
    let file = tmp.path().join("fleet.mcap");
    write_recording(&file, &["r0", "r1"], 1)?;
    let live = net.client().await?;
    let r0 = RobotId::new("r0")?;
    let token = live
        .liveliness()
        .declare_token(robot_key(&r0, RobotTopic::Alive))
        .await
        .map_err(anyhow::Error::msg)?;
    let statuses: Vec<Watch<RobotStatus>> = vec![
        Watch::subscribe(&live, robot_key(&r0, RobotTopic::Status)).await?,
        Watch::subscribe(&live, robot_key(&RobotId::new("r1")?, RobotTopic::Status)).await?,
    ];
    let (code, stderr, _) = play(&net, &file)?;
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr
            .contains("Error: not played because live robots hold their ids: r0 (use --id-prefix)"),
        "{stderr}"
    );
    wait_until(Duration::from_secs(2), "r1's played statuses", || statuses[1].count() == 2).await?;
    assert!(statuses[1].latest().is_some_and(|status| status.replay), "marked replay");
    assert_eq!(statuses[0].count(), 0, "the live r0 was played");
    drop(token);
    net.close().await
}
