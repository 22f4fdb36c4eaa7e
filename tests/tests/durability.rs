//! Durable fleet state (issue 27, and issue 24's planned shutdown): the `fleet` binary as
//! coordinator, killed with SIGKILL or stopped with SIGTERM and started again on the same
//! `--state-dir`, with `fleet sim` robots that stay up across it; and the store's faults in
//! process (a full disk).
//!
//! Build the binary first: `cargo build --workspace --bins`, then
//! `cargo test --workspace --test durability -- --nocapture`.

use std::collections::{BTreeMap, BTreeSet};
use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use proto::{FleetEvent, MissionState, MissionStatus};
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};
use tests::fleet::{Api, FleetOptions, TestFleet, WsClient, poll_api};
use tests::process::{
    FleetProcess, coordinator_process, free_http_addr, sim_client as sim, sim_ids as ids, wait_view,
};

/// `fleet coordinator` on `state_dir`: its own router on `listen`, or a client of `connect`.
fn coordinator(
    zenoh: (&str, &str),
    http: SocketAddr,
    state_dir: &Path,
) -> anyhow::Result<FleetProcess> {
    let (flag, endpoint) = zenoh;
    let dir = state_dir.display().to_string();
    let mut args = vec!["--state-dir", &dir];
    match flag {
        "--listen" => args.extend(["--listen", endpoint]),
        _ => args.extend(["--mode", "client", "--connect", endpoint]),
    }
    coordinator_process("coordinator", http, &args)
}

async fn missions(api: &Api) -> anyhow::Result<Vec<MissionStatus>> {
    let reply = api.get("/api/missions").await?;
    anyhow::ensure!(reply.status == 200, "GET /api/missions: {} {}", reply.status, reply.body);
    Ok(serde_json::from_value(reply.body)?)
}

/// What of a mission must survive: all but its distance to go and its update time (which a
/// tick between the listing and the kill may move on).
fn durable(mission: &MissionStatus) -> Value {
    json!({
        "mission_id": mission.mission_id,
        "robot_id": mission.robot_id,
        "state": mission.state.as_str(),
        "reason": mission.reason,
        "waypoints": mission.waypoints.len(),
        "priority": mission.priority,
        "accepted_ms": mission.accepted_ms,
    })
}

fn patrol() -> Value {
    json!({
        "waypoints": [{"x_m": 1.0, "y_m": 1.0}, {"x_m": 2.6, "y_m": 1.0}],
        "repeat": "forever",
    })
}

fn errand(rng: &mut impl Rng) -> Value {
    let mut point = || (rng.random_range(0.5..3.1_f64) * 100.0).round() / 100.0;
    json!({
        "waypoints": [{"x_m": point(), "y_m": point()}],
        "repeat": 1,
        "priority": 0,
    })
}

/// The issue's own sequence: a forever patrol, the fleet e-stop (the patrol pauses), three
/// fleet missions, `kill -9` of the coordinator and the same command again. Everything the
/// API answered 202 is there, as it was; ids go on; the patrol and the queue then run.
#[tokio::test(flavor = "multi_thread")]
async fn the_issues_sequence_survives_a_kill_9_of_the_coordinator() -> anyhow::Result<()> {
    let state = tempfile::tempdir()?;
    let endpoint = transport::free_loopback_endpoint()?;
    let http = free_http_addr()?;
    let api = Api::new(http, None);
    let first = coordinator(("--listen", &endpoint), http, state.path())?;
    let _sim = sim(&endpoint, 2)?;
    wait_view(&api, &ids(2), Duration::from_secs(20)).await?;

    let reply = api.post("/api/robots/r0/mission", &patrol()).await?;
    anyhow::ensure!(reply.status == 202, "patrol: {} {}", reply.status, reply.body);
    let reply = api.post("/api/estop", &json!({})).await?;
    anyhow::ensure!(reply.status == 200, "estop: {} {}", reply.status, reply.body);
    let mut queued = Vec::new();
    for x_m in [0.8, 1.8, 2.8] {
        let body = json!({"waypoints": [{"x_m": x_m, "y_m": 2.8}], "repeat": 1});
        let reply = api.post("/api/missions", &body).await?;
        anyhow::ensure!(reply.status == 202, "mission: {} {}", reply.status, reply.body);
        queued.push(reply.body["mission_id"].as_u64().context("mission_id")?);
    }
    let before = missions(&api).await?;
    first.kill()?;

    let _second = coordinator(("--listen", &endpoint), http, state.path())?;
    wait_view(&api, &ids(2), Duration::from_secs(30)).await?;
    let after = missions(&api).await?;
    assert_eq!(
        after.iter().map(durable).collect::<Vec<_>>(),
        before.iter().map(durable).collect::<Vec<_>>(),
        "every mission answered 202, as it was"
    );
    let patrol_now = api.get("/api/robots/r0/mission").await?;
    assert_eq!(patrol_now.status, 200, "{}", patrol_now.body);
    assert_eq!(
        (patrol_now.body["state"].as_str(), patrol_now.body["reason"].as_str()),
        (Some("paused"), Some("estop"))
    );
    assert_eq!(
        api.get("/api/fleet").await?.body["estop_engaged"],
        json!(true),
        "the e-stop stays latched"
    );
    let states: Vec<_> =
        after.iter().filter(|m| queued.contains(&m.mission_id)).map(|m| m.state).collect();
    assert_eq!(states, [MissionState::Queued; 3]);

    // Ids go on from where they were.
    let reply = api
        .post("/api/missions", &json!({"waypoints": [{"x_m": 0.5, "y_m": 3.2}], "repeat": 1}))
        .await?;
    anyhow::ensure!(reply.status == 202, "mission: {} {}", reply.status, reply.body);
    assert_eq!(reply.body["mission_id"].as_u64(), Some(queued[2] + 1));
    // Released, the queue runs on r1 and the patrol resumes where it was.
    assert_eq!(api.delete("/api/estop").await?.status, 200);
    let resumed = api.post("/api/robots/r0/mission/resume", &json!({})).await?;
    assert_eq!(resumed.status, 200, "{}", resumed.body);
    let first_queued = queued[0];
    poll_api(Duration::from_secs(60), format!("mission {first_queued} to succeed"), || async {
        let all = missions(&api).await?;
        Ok(all
            .iter()
            .find(|m| m.mission_id == first_queued)
            .filter(|m| m.state == MissionState::Succeeded)
            .map(|_| ()))
    })
    .await?;
    let patrol_now = api.get("/api/robots/r0/mission").await?;
    assert_eq!(patrol_now.body["state"].as_str(), Some("active"), "{}", patrol_now.body);
    Ok(())
}

/// What the test asked for and was answered 202, and what it saw end.
#[derive(Default)]
struct Ledger {
    /// Every mission acknowledged, with the robot it was given to (None: the fleet queue).
    acknowledged: BTreeMap<u64, Option<String>>,
    /// Terminal events seen per mission, over every coordinator run.
    ends_seen: BTreeMap<u64, usize>,
}

impl Ledger {
    fn count_ends(&mut self, ws: &WsClient, seen: &mut BTreeSet<(u64, String)>) {
        for event in ws.events() {
            if let FleetEvent::Mission { mission } = event
                && mission.state.is_terminal()
                && seen.insert((mission.mission_id, format!("{}", mission.updated_ms)))
            {
                *self.ends_seen.entry(mission.mission_id).or_default() += 1;
            }
        }
    }
}

/// Kill -9 the coordinator at 20 seeded random moments while random goals, missions,
/// dispatch, pauses and e-stops run on a `fleet sim` of 4 robots (behind a `fleet router`),
/// starting it again each time: no mission answered 202 is lost or duplicated, none ends
/// twice, and the queue is never reordered.
#[tokio::test(flavor = "multi_thread")]
async fn kill_9_at_twenty_random_moments_loses_no_mission_and_ends_none_twice() -> anyhow::Result<()>
{
    let state = tempfile::tempdir()?;
    let endpoint = transport::free_loopback_endpoint()?;
    let http = free_http_addr()?;
    let api = Api::new(http, None);
    let _router = FleetProcess::spawn("router", &["router", "--listen", &endpoint])?;
    let _sim = sim(&endpoint, 4)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(27);
    let mut ledger = Ledger::default();
    let mut kills = Vec::new();
    for round in 0..20 {
        let process = coordinator(("--connect", &endpoint), http, state.path())?;
        wait_view(&api, &ids(4), Duration::from_secs(30))
            .await
            .with_context(|| format!("round {round}"))?;
        let ws = WsClient::connect(http, None).await?;
        let listed = missions(&api).await?;
        for mission_id in ledger.acknowledged.keys() {
            anyhow::ensure!(
                listed.iter().any(|m| m.mission_id == *mission_id),
                "round {round}: mission {mission_id} answered 202 is gone"
            );
        }
        let unique: BTreeSet<u64> = listed.iter().map(|m| m.mission_id).collect();
        anyhow::ensure!(unique.len() == listed.len(), "round {round}: a mission is listed twice");
        // The queue keeps its order: queued missions of one priority are a FIFO, so none
        // queued is ever behind a later one that was dispatched.
        let queued: Vec<u64> = listed
            .iter()
            .filter(|m| m.state == MissionState::Queued)
            .map(|m| m.mission_id)
            .collect();
        if let Some(oldest) = queued.first() {
            let overtaken = listed.iter().find(|m| {
                m.mission_id > *oldest
                    && m.robot_id.is_some()
                    && ledger.acknowledged.get(&m.mission_id) == Some(&None)
            });
            anyhow::ensure!(
                overtaken.is_none(),
                "round {round}: queued {oldest} overtaken by {overtaken:?}"
            );
        }
        let mut seen = BTreeSet::new();
        // A random stretch of random requests, then the kill at a random moment.
        let until =
            tokio::time::Instant::now() + Duration::from_millis(rng.random_range(200..1_500));
        while tokio::time::Instant::now() < until {
            let robot = format!("r{}", rng.random_range(0..4));
            let reply = match rng.random_range(0..9) {
                0 | 1 => Some(api.post("/api/missions", &errand(&mut rng)).await?),
                2 => Some(
                    api.post(&format!("/api/robots/{robot}/mission"), &errand(&mut rng)).await?,
                ),
                3 => {
                    let goal = json!({"x_m": rng.random_range(0.5..3.1), "y_m": rng.random_range(0.5..3.1), "heading_rad": 0.0});
                    api.post(&format!("/api/robots/{robot}/goal"), &goal).await?;
                    None
                }
                4 => {
                    api.post(&format!("/api/robots/{robot}/mission/pause"), &json!({})).await?;
                    None
                }
                5 => {
                    api.post(&format!("/api/robots/{robot}/mission/resume"), &json!({})).await?;
                    None
                }
                6 => {
                    if rng.random_bool(0.5) {
                        api.post("/api/estop", &json!({})).await?;
                    } else {
                        api.delete("/api/estop").await?;
                    }
                    None
                }
                _ => {
                    tokio::time::sleep(Duration::from_millis(rng.random_range(10..200))).await;
                    None
                }
            };
            if let Some(reply) = reply
                && reply.status == 202
            {
                let mission_id = reply.body["mission_id"].as_u64().context("mission_id")?;
                let given =
                    reply.body["robot_id"].as_str().filter(|_| reply.body["state"] != "queued");
                anyhow::ensure!(
                    ledger.acknowledged.insert(mission_id, given.map(str::to_owned)).is_none(),
                    "round {round}: mission id {mission_id} given twice"
                );
            }
        }
        ledger.count_ends(&ws, &mut seen);
        kills.push(ledger.acknowledged.len());
        process.kill()?;
    }
    // The last run: everything released and left to end.
    let _last = coordinator(("--connect", &endpoint), http, state.path())?;
    wait_view(&api, &ids(4), Duration::from_secs(30)).await?;
    let ws = WsClient::connect(http, None).await?;
    api.delete("/api/estop").await?;
    for robot in ids(4) {
        api.post(&format!("/api/robots/{robot}/mission/resume"), &json!({})).await?;
    }
    let mut seen = BTreeSet::new();
    let listed = poll_api(Duration::from_secs(120), "every mission to end".into(), || async {
        for robot in ids(4) {
            api.post(&format!("/api/robots/{robot}/mission/resume"), &json!({})).await?;
        }
        let listed = missions(&api).await?;
        Ok(listed.iter().all(|m| m.state.is_terminal()).then_some(listed))
    })
    .await?;
    ledger.count_ends(&ws, &mut seen);
    let listed_ids: BTreeSet<u64> = listed.iter().map(|m| m.mission_id).collect();
    let lost: Vec<&u64> =
        ledger.acknowledged.keys().filter(|id| !listed_ids.contains(id)).collect();
    let twice: Vec<(&u64, &usize)> = ledger.ends_seen.iter().filter(|(_, n)| **n > 1).collect();
    println!(
        "20 kills: {} missions answered 202 ({:?} by each kill), {} listed at the end, all ended; lost {}, ended twice {}",
        ledger.acknowledged.len(),
        kills,
        listed.len(),
        lost.len(),
        twice.len()
    );
    anyhow::ensure!(lost.is_empty(), "missions lost: {lost:?}");
    anyhow::ensure!(twice.is_empty(), "missions that ended twice: {twice:?}");
    anyhow::ensure!(listed_ids.len() == listed.len(), "a mission listed twice");
    Ok(())
}

/// Issue 24's planned shutdown: with a store, a SIGTERM keeps queued and paused missions for
/// the next start (nothing ends `shutdown`), and mission ids are never reused.
#[tokio::test(flavor = "multi_thread")]
async fn a_planned_shutdown_keeps_queued_and_paused_missions_and_ids_go_on() -> anyhow::Result<()> {
    let state = tempfile::tempdir()?;
    let endpoint = transport::free_loopback_endpoint()?;
    let http = free_http_addr()?;
    let api = Api::new(http, None);
    let first = coordinator(("--listen", &endpoint), http, state.path())?;
    let _sim = sim(&endpoint, 1)?;
    wait_view(&api, &ids(1), Duration::from_secs(20)).await?;
    let reply = api.post("/api/robots/r0/mission", &patrol()).await?;
    anyhow::ensure!(reply.status == 202, "{}", reply.body);
    let paused = api.post("/api/robots/r0/mission/pause", &json!({})).await?;
    anyhow::ensure!(paused.status == 200, "{}", paused.body);
    let reply = api.post("/api/estop", &json!({})).await?;
    anyhow::ensure!(reply.status == 200, "{}", reply.body);
    let queued = api
        .post("/api/missions", &json!({"waypoints": [{"x_m": 3.0, "y_m": 3.0}], "repeat": 1}))
        .await?;
    anyhow::ensure!(queued.status == 202, "{}", queued.body);
    let queued_id = queued.body["mission_id"].as_u64().context("mission_id")?;
    let (status, _) = first.terminate(Duration::from_secs(10)).await?;
    assert!(status.success(), "SIGTERM exits 0: {status}");

    let _second = coordinator(("--listen", &endpoint), http, state.path())?;
    wait_view(&api, &ids(1), Duration::from_secs(30)).await?;
    let listed = missions(&api).await?;
    let by_id: BTreeMap<u64, &MissionStatus> = listed.iter().map(|m| (m.mission_id, m)).collect();
    let patrol_id = reply_id(&paused.body)?;
    assert_eq!(by_id[&patrol_id].state, MissionState::Paused, "{:?}", by_id[&patrol_id]);
    assert_eq!(by_id[&patrol_id].reason.as_deref(), Some("requested"));
    assert_eq!(by_id[&queued_id].state, MissionState::Queued);
    assert!(listed.iter().all(|m| m.reason.as_deref() != Some("shutdown")), "{listed:?}");
    let next = api
        .post("/api/missions", &json!({"waypoints": [{"x_m": 0.5, "y_m": 3.2}], "repeat": 1}))
        .await?;
    assert_eq!(next.body["mission_id"].as_u64(), Some(queued_id + 1), "{}", next.body);
    Ok(())
}

fn reply_id(body: &Value) -> anyhow::Result<u64> {
    body["mission_id"].as_u64().context("mission_id")
}

/// A state directory that cannot be used (here: a regular file) stops the coordinator at
/// start-up with an error naming it, and a non-zero exit.
#[tokio::test(flavor = "multi_thread")]
async fn an_unusable_state_directory_is_a_clear_error_at_start_up() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("state-is-a-file");
    std::fs::write(&file, b"not a directory")?;
    let output = std::process::Command::new(tests::process::fleet_binary()?)
        .args(["coordinator", "--http", "127.0.0.1:0", "--state-dir"])
        .arg(&file)
        .args(["--listen", &transport::free_loopback_endpoint()?])
        .env_remove("ZENOH_RUNTIME")
        .output()?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "exit: {}", output.status);
    assert!(stderr.contains("state-is-a-file"), "{stderr}");
    // Garbage where the state file should be: refused, naming the file, nothing overwritten.
    let state = tempfile::tempdir()?;
    let path = state.path().join(coordinator::store::STATE_FILE);
    std::fs::write(&path, vec![0x42; 10_000])?;
    let output = std::process::Command::new(tests::process::fleet_binary()?)
        .args(["coordinator", "--http", "127.0.0.1:0", "--state-dir"])
        .arg(state.path())
        .args(["--listen", &transport::free_loopback_endpoint()?])
        .env_remove("ZENOH_RUNTIME")
        .output()?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "exit: {}", output.status);
    assert!(
        stderr.contains("corrupt") && stderr.contains(coordinator::store::STATE_FILE),
        "{stderr}"
    );
    assert_eq!(std::fs::read(&path)?, vec![0x42; 10_000], "the file is left as it was");
    Ok(())
}

/// A full disk: writes the store cannot take get 503 `store_unavailable` and are not made
/// (a mission refused for a robot leaves it on its patrol), and the file holds exactly what
/// was answered 202.
#[tokio::test(flavor = "multi_thread")]
async fn a_full_disk_refuses_writes_with_503_and_never_acknowledges_what_was_not_stored()
-> anyhow::Result<()> {
    let state = tempfile::tempdir()?;
    let options = FleetOptions {
        state_dir: Some(state.path().to_owned()),
        state_max_pages: Some(16),
        ..FleetOptions::default()
    };
    let fleet = TestFleet::start_with(2, options).await?;
    let api = fleet.api.clone();
    // Both robots on patrols, so that fleet missions queue.
    let mut acknowledged = Vec::new();
    let mut patrols = BTreeMap::new();
    for (robot, y_m) in [("r0", 0.6), ("r1", 3.0)] {
        let body = json!({"waypoints": [{"x_m": 0.6, "y_m": y_m}, {"x_m": 3.0, "y_m": y_m}], "repeat": "forever"});
        let reply = api.post(&format!("/api/robots/{robot}/mission"), &body).await?;
        anyhow::ensure!(reply.status == 202, "patrol: {} {}", reply.status, reply.body);
        let mission_id = reply_id(&reply.body)?;
        acknowledged.push(mission_id);
        patrols.insert(robot, mission_id);
    }
    // Missions of 100 waypoints (some 12 KB each) fill 16 pages within a few.
    let waypoints: Vec<Value> =
        (0..100).map(|i| json!({"x_m": 0.5 + f64::from(i) * 0.02, "y_m": 1.8})).collect();
    let body = json!({"waypoints": waypoints, "repeat": 1});
    let mut refused = None;
    for _ in 0..40 {
        let reply = api.post("/api/missions", &body).await?;
        match reply.status {
            202 => acknowledged.push(reply_id(&reply.body)?),
            503 => {
                refused = Some(reply.body);
                break;
            }
            other => anyhow::bail!("unexpected {other}: {}", reply.body),
        }
    }
    let refused = refused.context("the store never filled")?;
    assert_eq!(refused["error"], "store_unavailable", "{refused}");
    let listed: Vec<u64> = missions(&api).await?.iter().map(|m| m.mission_id).collect();
    assert_eq!(listed, acknowledged, "the refused mission is not there");
    // A mission refused for r0 is undone: r0 stays on its patrol.
    let reply = api.post("/api/robots/r0/mission", &body).await?;
    assert_eq!(
        (reply.status, reply.body["error"].as_str()),
        (503, Some("store_unavailable")),
        "{}",
        reply.body
    );
    let current = api.get("/api/robots/r0/mission").await?;
    assert_eq!(current.body["mission_id"].as_u64(), Some(patrols["r0"]), "{}", current.body);
    assert_eq!(current.body["state"].as_str(), Some("active"), "{}", current.body);
    let failures = api.metric("fleet_store_failures_total").await?;
    assert!(failures >= 2.0, "{failures}");
    fleet.stop().await?;
    // The file holds exactly what was answered 202.
    let mut store = coordinator::store::SqliteStore::open(state.path())?;
    let image = coordinator::store::Store::load(&mut store)?;
    assert_eq!(image.missions.keys().copied().collect::<Vec<_>>(), acknowledged);
    Ok(())
}
