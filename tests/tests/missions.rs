//! Missions end to end: a coordinator and simulated robots in one shared world, real zenoh on
//! loopback, real HTTP and a real WebSocket client.

use std::time::{Duration, Instant};

use proto::{FleetEvent, MissionState, MissionStatus, Pose};
use serde_json::{Value, json};
use tests::fleet::{FIELD_M, TestFleet, WsClient};

/// Keeps a coordinate where a footprint (0.23 m) and some slack fit.
fn inside(value: f64) -> f64 {
    value.clamp(0.4, FIELD_M - 0.4)
}

fn moved_m(a: &Pose, b: &Pose) -> f64 {
    (a.x_m - b.x_m).hypot(a.y_m - b.y_m)
}

/// Three waypoints in an L toward the field's centre from `start`, 0.6 m legs.
fn l_path(start: &Pose) -> Vec<(f64, f64)> {
    let dx = if start.x_m < FIELD_M / 2.0 { 0.6 } else { -0.6 };
    let dy = if start.y_m < FIELD_M / 2.0 { 0.6 } else { -0.6 };
    let (x0, y0) = (inside(start.x_m), inside(start.y_m));
    vec![(inside(x0 + dx), y0), (inside(x0 + dx), inside(y0 + dy)), (x0, inside(y0 + dy))]
}

fn waypoints(points: &[(f64, f64)]) -> Value {
    Value::Array(points.iter().map(|(x, y)| json!({"x_m": x, "y_m": y})).collect())
}

async fn mission(fleet: &TestFleet, id: &str) -> anyhow::Result<MissionStatus> {
    let reply = fleet.api.get(&format!("/api/robots/{id}/mission")).await?;
    anyhow::ensure!(reply.status == 200, "mission of {id}: {} {}", reply.status, reply.body);
    Ok(serde_json::from_value(reply.body)?)
}

async fn wait_mission(
    fleet: &TestFleet,
    id: &str,
    timeout: Duration,
    what: &str,
    condition: impl Fn(&MissionStatus) -> bool,
) -> anyhow::Result<MissionStatus> {
    let deadline = Instant::now() + timeout;
    loop {
        let status = mission(fleet, id).await?;
        if condition(&status) {
            return Ok(status);
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "timed out waiting for {id}: {what}: {status:?}"
        );
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
}

/// The states the WebSocket saw for `mission_id`, in order.
fn mission_states(ws: &WsClient, mission_id: u64) -> Vec<MissionState> {
    ws.events()
        .into_iter()
        .filter_map(|event| match event {
            FleetEvent::Mission { mission } if mission.mission_id == mission_id => {
                Some(mission.state)
            }
            _ => None,
        })
        .collect()
}

fn assert_one_terminal(states: &[MissionState], last: MissionState) {
    let terminal: Vec<&MissionState> = states.iter().filter(|s| s.is_terminal()).collect();
    assert_eq!(terminal, vec![&last], "{states:?}");
    assert_eq!(states.last(), Some(&last), "{states:?}");
}

/// Holds still: the truth moves less than 1 cm over `window` once the robot has braked.
async fn holds_still(fleet: &TestFleet, id: &str, window: Duration) -> anyhow::Result<f64> {
    // Braking from full speed takes ≈ 0.2 s (≈ 6 cm); the hold is measured after it.
    tokio::time::sleep(Duration::from_millis(400)).await;
    let before = fleet.truth(id).expect("truth");
    tokio::time::sleep(window).await;
    let after = fleet.truth(id).expect("truth");
    Ok(moved_m(&before, &after))
}

#[tokio::test(flavor = "multi_thread")]
async fn a_mission_pauses_resumes_takes_an_append_and_ends_once() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let ws = WsClient::connect(fleet.http_addr, None).await?;
    let start = fleet.truth("r0").expect("truth");
    let path = l_path(&start);
    let reply =
        fleet.api.post("/api/robots/r0/mission", &json!({"waypoints": waypoints(&path)})).await?;
    assert_eq!(reply.status, 202, "{}", reply.body);
    let accepted: MissionStatus = serde_json::from_value(reply.body)?;
    assert_eq!(accepted.waypoints.len(), 3);
    fleet
        .wait_truth("r0", Duration::from_secs(5), "moving", |truth| moved_m(truth, &start) > 0.2)
        .await?;

    let reply = fleet.api.post("/api/robots/r0/mission/pause", &json!({})).await?;
    assert_eq!(reply.status, 200, "{}", reply.body);
    let paused: MissionStatus = serde_json::from_value(reply.body)?;
    assert_eq!(paused.state, MissionState::Paused);
    assert_eq!(paused.reason.as_deref(), Some("requested"));
    let drift_m = holds_still(&fleet, "r0", Duration::from_secs(1)).await?;
    println!("paused: truth moved {:.4} m in 1 s", drift_m);
    assert!(drift_m < 0.01, "moved {drift_m} m while paused");
    assert_eq!(mission(&fleet, "r0").await?.state, MissionState::Paused);

    let reply = fleet.api.post("/api/robots/r0/mission/resume", &json!({})).await?;
    assert_eq!(reply.status, 200, "{}", reply.body);
    assert_eq!(serde_json::from_value::<MissionStatus>(reply.body)?.state, MissionState::Active);

    // Append a fourth waypoint (back to the start); a stale update id is refused.
    let back = (inside(start.x_m), inside(start.y_m));
    let append = json!({"mission_update_id": 1, "waypoints": waypoints(&[back])});
    let reply = fleet.api.post("/api/robots/r0/mission/waypoints", &append).await?;
    assert_eq!(reply.status, 200, "{}", reply.body);
    let appended: MissionStatus = serde_json::from_value(reply.body)?;
    assert_eq!((appended.waypoints.len(), appended.mission_update_id), (4, 1));
    let reply = fleet.api.post("/api/robots/r0/mission/waypoints", &append).await?;
    assert_eq!(reply.status, 409, "{}", reply.body);
    assert_eq!(reply.body["error"], "stale_update");

    let done =
        wait_mission(&fleet, "r0", Duration::from_secs(20), "the end", |m| m.state.is_terminal())
            .await?;
    assert_eq!(done.state, MissionState::Succeeded, "{done:?}");
    assert_eq!(done.reached, 4);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let truth = fleet.truth("r0").expect("truth");
    let error_m = (truth.x_m - back.0).hypot(truth.y_m - back.1);
    println!("mission end: truth {error_m:.4} m from the last waypoint");
    assert!(error_m <= 0.05, "truth {error_m} m from the last waypoint");
    ws.wait_for(Duration::from_secs(2), "the mission's end on the WebSocket", |event| {
        matches!(event, FleetEvent::Mission { mission } if mission.state == MissionState::Succeeded)
    })
    .await?;
    let states = mission_states(&ws, accepted.mission_id);
    assert_one_terminal(&states, MissionState::Succeeded);
    assert!(states.contains(&MissionState::Paused), "{states:?}");
    // Appends and cancels on an ended mission change nothing.
    let reply = fleet
        .api
        .post(
            "/api/robots/r0/mission/waypoints",
            &json!({"mission_update_id": 2, "waypoints": waypoints(&[back])}),
        )
        .await?;
    assert_eq!(reply.status, 409, "{}", reply.body);
    let reply = fleet.api.delete("/api/robots/r0/mission").await?;
    assert_eq!(reply.body["state"], "succeeded");
    drop(ws);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn estop_and_going_offline_pause_a_patrol_until_asked() -> anyhow::Result<()> {
    let mut fleet = TestFleet::start(1).await?;
    let ws = WsClient::connect(fleet.http_addr, None).await?;
    let start = fleet.truth("r0").expect("truth");
    let body = json!({"waypoints": waypoints(&l_path(&start)), "repeat": "forever"});
    let reply = fleet.api.post("/api/robots/r0/mission", &body).await?;
    assert_eq!(reply.status, 202, "{}", reply.body);
    let mission_id = reply.body["mission_id"].as_u64().expect("id");
    fleet
        .wait_truth("r0", Duration::from_secs(5), "moving", |truth| moved_m(truth, &start) > 0.2)
        .await?;

    assert_eq!(fleet.api.post("/api/estop", &json!({})).await?.status, 200);
    let paused = mission(&fleet, "r0").await?;
    assert_eq!((paused.state, paused.reason.as_deref()), (MissionState::Paused, Some("estop")));
    assert_eq!(fleet.api.post("/api/robots/r0/mission/resume", &json!({})).await?.status, 409);
    assert_eq!(fleet.api.delete("/api/estop").await?.status, 200);
    let drift_m = holds_still(&fleet, "r0", Duration::from_secs(1)).await?;
    assert!(drift_m < 0.01, "moved {drift_m} m after the release without a resume");
    assert_eq!(mission(&fleet, "r0").await?.state, MissionState::Paused);
    let reply = fleet.api.post("/api/robots/r0/mission/resume", &json!({})).await?;
    assert_eq!(reply.status, 200, "{}", reply.body);
    let moving_from = fleet.truth("r0").expect("truth");
    fleet
        .wait_truth("r0", Duration::from_secs(5), "moving again", |truth| {
            moved_m(truth, &moving_from) > 0.1
        })
        .await?;

    // The robot goes away: its mission pauses; back again, it resumes when asked.
    let where_killed = fleet.truth("r0").expect("truth");
    fleet.kill("r0").await?;
    fleet.wait_state("r0", "offline", Duration::from_secs(3)).await?;
    let paused = mission(&fleet, "r0").await?;
    assert_eq!(
        (paused.state, paused.reason.as_deref()),
        (MissionState::Paused, Some("robot_offline"))
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    fleet
        .spawn(
            "r0",
            drive::Pose2::new(where_killed.x_m, where_killed.y_m, where_killed.heading_rad),
        )
        .await?;
    fleet.wait_state("r0", "online", Duration::from_secs(5)).await?;
    assert_eq!(mission(&fleet, "r0").await?.state, MissionState::Paused);
    let reply = fleet.api.post("/api/robots/r0/mission/resume", &json!({})).await?;
    assert_eq!(reply.status, 200, "{}", reply.body);

    let reply = fleet.api.delete("/api/robots/r0/mission").await?;
    assert_eq!(reply.body["state"], "canceled", "{}", reply.body);
    ws.wait_for(Duration::from_secs(2), "the cancel on the WebSocket", |event| {
        matches!(event, FleetEvent::Mission { mission } if mission.state == MissionState::Canceled)
    })
    .await?;
    let states = mission_states(&ws, mission_id);
    assert_one_terminal(&states, MissionState::Canceled);
    let pauses = states.iter().filter(|s| **s == MissionState::Paused).count();
    assert_eq!(pauses, 2, "{states:?}");
    drop(ws);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn pose_reset_moves_the_odometry_and_not_the_truth() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let truth_before = fleet.truth("r0").expect("truth");
    let (x_m, y_m) = (inside(truth_before.x_m + 0.3), inside(truth_before.y_m - 0.2));
    let heading_rad = drive::wrap_angle_rad(truth_before.heading_rad + 0.5);
    let reply = fleet
        .api
        .send(
            reqwest::Method::PUT,
            "/api/robots/r0/pose",
            Some(serde_json::to_vec(&json!({"x_m": x_m, "y_m": y_m, "heading_rad": heading_rad}))?),
        )
        .await?;
    assert_eq!(reply.status, 202, "{}", reply.body);
    let deadline = Instant::now() + Duration::from_secs(2);
    let pose = loop {
        let pose = fleet.api.robot("r0").await?.pose.expect("pose");
        let jumped = (pose.x_m - x_m).hypot(pose.y_m - y_m) <= 0.001
            && drive::wrap_angle_rad(pose.heading_rad - heading_rad).abs() <= 0.001;
        if jumped {
            break pose;
        }
        anyhow::ensure!(Instant::now() < deadline, "the pose never jumped: {pose:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let truth_after = fleet.truth("r0").expect("truth");
    println!(
        "pose reset: odometry {:.4} m from the asked pose, truth moved {:.5} m",
        (pose.x_m - x_m).hypot(pose.y_m - y_m),
        moved_m(&truth_before, &truth_after)
    );
    assert!(moved_m(&truth_before, &truth_after) < 0.001, "the truth moved");

    // Refused: off the field, non-finite, unknown robot, and while a mission runs.
    for (body, status) in [
        (json!({"x_m": -1.0, "y_m": 1.0, "heading_rad": 0.0}), 422),
        (json!({"x_m": 1.0, "y_m": 1.0}), 422),
    ] {
        let reply = fleet
            .api
            .send(reqwest::Method::PUT, "/api/robots/r0/pose", Some(serde_json::to_vec(&body)?))
            .await?;
        assert_eq!(reply.status, status, "{body}: {}", reply.body);
    }
    let nan = br#"{"x_m": 1e400, "y_m": 1.0, "heading_rad": 0.0}"#.to_vec();
    let reply = fleet.api.send(reqwest::Method::PUT, "/api/robots/r0/pose", Some(nan)).await?;
    assert!((400..500).contains(&reply.status), "{}", reply.body);
    let ok = serde_json::to_vec(&json!({"x_m": 1.0, "y_m": 1.0, "heading_rad": 0.0}))?;
    let reply =
        fleet.api.send(reqwest::Method::PUT, "/api/robots/nobody/pose", Some(ok.clone())).await?;
    assert_eq!(reply.status, 404);
    let target = (inside(x_m + 0.5), y_m);
    let reply = fleet
        .api
        .post("/api/robots/r0/mission", &json!({"waypoints": waypoints(&[target])}))
        .await?;
    assert_eq!(reply.status, 202, "{}", reply.body);
    let reply = fleet.api.send(reqwest::Method::PUT, "/api/robots/r0/pose", Some(ok)).await?;
    assert_eq!(reply.status, 409, "{}", reply.body);
    assert_eq!(reply.body["error"], "robot_busy");
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn dispatch_picks_the_nearest_idle_robot_and_queues_the_rest() -> anyhow::Result<()> {
    let fleet = TestFleet::start(2).await?;
    let r1 = fleet.truth("r1").expect("truth");
    // Near r1: r1 takes it.
    let near_r1 = (inside(r1.x_m + 0.1), inside(r1.y_m + 0.1));
    let first =
        fleet.api.post("/api/missions", &json!({"waypoints": waypoints(&[near_r1])})).await?;
    assert_eq!(first.status, 202, "{}", first.body);
    assert_eq!(first.body["robot_id"], "r1", "{}", first.body);
    // A long patrol for r0 (the only idle one), then one more: queued.
    let r0 = fleet.truth("r0").expect("truth");
    let patrol = json!({"waypoints": waypoints(&l_path(&r0)), "repeat": "forever"});
    let second = fleet.api.post("/api/missions", &patrol).await?;
    assert_eq!(second.body["robot_id"], "r0", "{}", second.body);
    let third = fleet
        .api
        .post("/api/missions", &json!({"waypoints": waypoints(&[near_r1]), "priority": 1}))
        .await?;
    assert_eq!(third.status, 202, "{}", third.body);
    assert_eq!(third.body["state"], "queued", "{}", third.body);
    let listed: Vec<MissionStatus> =
        serde_json::from_value(fleet.api.get("/api/missions").await?.body)?;
    assert_eq!(listed.len(), 3);
    // r1 finishes its short mission, becomes idle, and takes the queued one.
    let third_id = third.body["mission_id"].as_u64().expect("id");
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let listed: Vec<MissionStatus> =
            serde_json::from_value(fleet.api.get("/api/missions").await?.body)?;
        let third = listed.iter().find(|m| m.mission_id == third_id).expect("listed");
        if third.robot_id.as_ref().is_some_and(|id| id.as_str() == "r1") {
            break;
        }
        anyhow::ensure!(Instant::now() < deadline, "never dispatched: {third:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // Cancel by mission id: the patrol ends canceled; a queued one can be canceled too.
    let second_id = second.body["mission_id"].as_u64().expect("id");
    let reply = fleet.api.delete(&format!("/api/missions/{second_id}")).await?;
    assert_eq!(reply.body["state"], "canceled", "{}", reply.body);
    assert_eq!(fleet.api.delete("/api/missions/999").await?.status, 404);
    assert_eq!(fleet.api.delete("/api/missions/x").await?.status, 404);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_mission_input_is_refused_and_nothing_moves() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let before = fleet.truth("r0").expect("truth");
    let many: Vec<(f64, f64)> = (0..101).map(|i| (1.0 + 0.01 * f64::from(i), 1.0)).collect();
    let cases: Vec<(&str, Vec<u8>, u16)> = vec![
        ("empty", br#"{"waypoints": []}"#.to_vec(), 422),
        ("outside", br#"{"waypoints": [{"x_m": 5.0, "y_m": 1.0}]}"#.to_vec(), 422),
        // On the field, but the robot's footprint would cross the wall: a conflict with the
        // robot (its published footprint), as for goals.
        ("in the wall", br#"{"waypoints": [{"x_m": 0.1, "y_m": 1.0}]}"#.to_vec(), 409),
        ("nan", br#"{"waypoints": [{"x_m": 1e400, "y_m": 1.0}]}"#.to_vec(), 422),
        ("malformed", br#"{"waypoints": [{"x_m": 1.0,"#.to_vec(), 400),
        ("repeat 0", br#"{"waypoints": [{"x_m": 1.0, "y_m": 1.0}], "repeat": 0}"#.to_vec(), 422),
        (
            "bad tolerance",
            br#"{"waypoints": [{"x_m": 1.0, "y_m": 1.0, "tolerance_m": -1}]}"#.to_vec(),
            422,
        ),
        ("huge list", serde_json::to_vec(&json!({"waypoints": waypoints(&many)}))?, 422),
    ];
    for (what, body, status) in &cases {
        for path in ["/api/robots/r0/mission", "/api/missions"] {
            let reply = fleet.api.send(reqwest::Method::POST, path, Some(body.clone())).await?;
            assert_eq!(reply.status, *status, "{what} on {path}: {}", reply.body);
            assert!(reply.body["error"].is_string(), "{what}: {}", reply.body);
        }
    }
    let ok = json!({"waypoints": [{"x_m": 1.0, "y_m": 1.0}]});
    assert_eq!(fleet.api.post("/api/robots/nobody/mission", &ok).await?.status, 404);
    assert_eq!(fleet.api.get("/api/robots/r0/mission").await?.status, 404);
    assert_eq!(fleet.api.post("/api/robots/r0/mission/pause", &json!({})).await?.status, 404);
    let listed = fleet.api.get("/api/missions").await?;
    assert_eq!(listed.body, json!([]));
    tokio::time::sleep(Duration::from_millis(300)).await;
    let after = fleet.truth("r0").expect("truth");
    assert!(moved_m(&before, &after) < 0.001, "the robot moved");
    assert!(fleet.api.metric("fleet_rejected_inputs_total").await? >= cases.len() as f64);
    // The OpenAPI document lists every mission route.
    let doc = fleet.api.get("/api/openapi.json").await?.body;
    for path in [
        "/api/robots/{id}/mission",
        "/api/robots/{id}/mission/pause",
        "/api/robots/{id}/mission/resume",
        "/api/robots/{id}/mission/waypoints",
        "/api/robots/{id}/pose",
        "/api/missions",
        "/api/missions/{mission_id}",
    ] {
        assert!(doc["paths"][path].is_object(), "{path} missing from OpenAPI");
    }
    fleet.stop().await
}

/// Many seeded rounds, network-free: 16 robots of a virtual fleet (the coordinator core, the
/// robot loops, the shared world) on the default 3.66 m field, each on a random
/// 3–6-waypoint mission, with random pauses (at most 3 s), resumes, appends, cancels and
/// e-stops. Every mission ends in exactly one terminal state, the truth reaches each stop
/// waypoint within its tolerance (+1 cm for the braking of the step it settled in), paused
/// robots move less than 1 cm, nothing is stuck, no robot touches the wall.
///
/// The scenario is kept feasible: any two robots' stop waypoints of a round (the last one, the
/// ones asked to stop, the appended one) are ≥ 0.6 m apart, and pass-through waypoints keep
/// 0.6 m from other robots' stop waypoints where they can; a stop that would not fit is made
/// pass-through, an append that would not fit is not sent. Missions that end `aborted`
/// (`blocked`, `timeout`) are counted and printed. What is reached (release, 200 rounds):
/// 87.6 % of the missions not canceled succeed, 7.5 % end `blocked`, 4.8 % `timeout` (robots
/// on a mission never make way, so crossing traffic of 16 of them jams); asserted: ≥ 80 %.
/// Contacts, robot-robot and wall: none, asserted (before the avoidance's last guard, robots
/// squeezed together against the wall touched at ≈ 0.1 m/s in 1–2 rounds of 200).
///
/// Rounds: 200 in release (≈ 65 s), 100 in debug (`cargo test` in CI, ≈ 50 s), one fresh
/// fleet per seed; `MISSIONS_SEED=N` runs seed N alone.
#[test]
fn random_missions_on_a_virtual_fleet_end_once() -> anyhow::Result<()> {
    use std::collections::BTreeMap;

    use proto::{MissionAppend, MissionRequest, Repeat, RobotId, Waypoint};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use sim_agent::world::{Touched, WorldContact};
    use tests::virtual_fleet::{VirtualFleet, VirtualFleetConfig};

    const ROBOTS: usize = 16;
    const STOP_SPACING_M: f64 = 0.6;
    const LONGEST_PAUSE_S: f64 = 3.0;
    let rounds: u64 = if cfg!(debug_assertions) { 100 } else { 200 };
    let started = Instant::now();
    let mut worst_stop_miss_m: f64 = 0.0;
    let mut worst_pause_drift_m: f64 = 0.0;
    let mut outcomes: BTreeMap<String, usize> = BTreeMap::new();
    let mut contact_rounds = 0;
    let seeds: Vec<u64> = match tests::env_u64("MISSIONS_SEED")? {
        Some(seed) => vec![seed],
        None => (0..rounds).collect(),
    };
    for &seed in &seeds {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut fleet = VirtualFleet::new(VirtualFleetConfig::grid(ROBOTS, seed)?)?;
        let ids: Vec<RobotId> = fleet.robot_ids();
        // Every robot's stop waypoints of this round, by robot index.
        let mut stops: Vec<(usize, f64, f64)> = Vec::new();
        let random_point = |rng: &mut ChaCha8Rng| {
            (rng.random_range(0.4..FIELD_M - 0.4), rng.random_range(0.4..FIELD_M - 0.4))
        };
        // A point ≥ STOP_SPACING_M from other robots' stops, if one is found.
        let spaced_point = |rng: &mut ChaCha8Rng, robot: usize, stops: &[(usize, f64, f64)]| {
            (0..200).map(|_| random_point(rng)).find(|(x, y)| {
                stops.iter().all(|(other, sx, sy)| {
                    *other == robot || (sx - x).hypot(sy - y) >= STOP_SPACING_M
                })
            })
        };
        // The last waypoints first (every robot needs one), then the others.
        // (Random placement can jam; then it starts over.)
        let mut plans: Vec<Vec<Waypoint>> = Vec::new();
        for attempt in 0.. {
            anyhow::ensure!(attempt < 100, "seed {seed}: no room for the last waypoints");
            stops.clear();
            for robot in 0..ids.len() {
                let Some((x, y)) = spaced_point(&mut rng, robot, &stops) else { break };
                stops.push((robot, x, y));
            }
            if stops.len() == ids.len() {
                plans = stops.iter().map(|(_, x, y)| vec![Waypoint::at(*x, *y)]).collect();
                break;
            }
        }
        for (robot, plan) in plans.iter_mut().enumerate() {
            let n = rng.random_range(3..=6);
            let mut before = Vec::new();
            for _ in 1..n {
                let wants_stop = rng.random_bool(0.2);
                let waypoint =
                    if wants_stop && let Some((x, y)) = spaced_point(&mut rng, robot, &stops) {
                        stops.push((robot, x, y));
                        Waypoint { stop: Some(true), ..Waypoint::at(x, y) }
                    } else {
                        let (x, y) = spaced_point(&mut rng, robot, &stops)
                            .unwrap_or_else(|| random_point(&mut rng));
                        Waypoint { stop: Some(false), ..Waypoint::at(x, y) }
                    };
                before.push(waypoint);
            }
            before.append(plan);
            *plan = before;
        }
        for (id, waypoints) in ids.iter().zip(plans) {
            let request = MissionRequest { waypoints, repeat: Repeat::Count(1), priority: 0 };
            fleet.start_mission(id, request).map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        // Where each paused robot stood once it had braked, and since when it is paused.
        let mut paused_at: BTreeMap<RobotId, (f64, Option<drive::Pose2>)> = BTreeMap::new();
        let mut last_progress: BTreeMap<RobotId, (usize, u64)> = BTreeMap::new();
        let mut estop_until: Option<f64> = None;
        let started_s = fleet.now_s();
        while fleet.now_s() - started_s < 180.0 {
            fleet.step();
            let now_s = fleet.now_s();
            let acting = now_s - started_s < 60.0;
            for id in &ids {
                let Some(mission) = fleet.mission(id) else { continue };
                let truth = fleet.truth(id);
                // A stop waypoint reached: the truth is there.
                let progress = (mission.current_waypoint, mission.reached);
                if let Some((previous, reached)) = last_progress.insert(id.clone(), progress)
                    && mission.reached > reached
                {
                    let waypoint = mission.waypoints[previous];
                    let is_stop =
                        waypoint.stop == Some(true) || previous + 1 == mission.waypoints.len();
                    if is_stop {
                        let miss = (truth.x_m - waypoint.x_m).hypot(truth.y_m - waypoint.y_m);
                        worst_stop_miss_m = worst_stop_miss_m.max(miss);
                        assert!(
                            miss <= 0.05 + 0.01,
                            "seed {seed} {id}: stop waypoint missed by {miss}"
                        );
                    }
                }
                if mission.state == MissionState::Paused {
                    let entry = paused_at.entry(id.clone()).or_insert((now_s, None));
                    if entry.1.is_none() && now_s - entry.0 >= 0.4 {
                        entry.1 = Some(truth);
                    }
                    if let Some(held) = entry.1 {
                        let drift = (truth.x_m - held.x_m).hypot(truth.y_m - held.y_m);
                        worst_pause_drift_m = worst_pause_drift_m.max(drift);
                        assert!(drift < 0.01, "seed {seed} {id}: moved {drift} m while paused");
                    }
                } else {
                    paused_at.remove(id);
                }
            }
            if let Some(until) = estop_until
                && now_s >= until
            {
                fleet.set_estop(false);
                estop_until = None;
            }
            if fleet.loops() % 20 != 0 {
                continue;
            }
            // A paused robot never makes way: pauses (and e-stops) last at most
            // `LONGEST_PAUSE_S`, then it is resumed.
            if estop_until.is_none() {
                for (id, (since_s, _)) in &paused_at {
                    if now_s - since_s >= LONGEST_PAUSE_S {
                        let _ = fleet.with_fleet(|f, now| f.resume_robot_mission(id, now));
                    }
                }
            }
            let id = ids[rng.random_range(0..ids.len())].clone();
            let Some(mission) = fleet.mission(&id) else { continue };
            let roll: f64 = rng.random();
            let result = if !acting || estop_until.is_some() {
                // Resume whatever is paused so that everything can end.
                if mission.state == MissionState::Paused {
                    fleet.with_fleet(|f, now| f.resume_robot_mission(&id, now)).map(|_| ())
                } else {
                    Ok(())
                }
            } else if roll < 0.08 {
                fleet.with_fleet(|f, now| f.pause_robot_mission(&id, now)).map(|_| ())
            } else if roll < 0.3 && mission.state == MissionState::Paused {
                fleet.with_fleet(|f, now| f.resume_robot_mission(&id, now)).map(|_| ())
            } else if roll < 0.34 {
                let robot = ids.iter().position(|other| *other == id).expect("robot");
                match spaced_point(&mut rng, robot, &stops) {
                    Some((x, y)) if !mission.state.is_terminal() => {
                        stops.push((robot, x, y));
                        let append = MissionAppend {
                            mission_update_id: mission.mission_update_id + 1,
                            waypoints: vec![Waypoint::at(x, y)],
                        };
                        fleet
                            .with_fleet(|f, now| f.append_robot_mission(&id, append, now))
                            .map(|_| ())
                    }
                    _ => Ok(()),
                }
            } else if roll < 0.36 {
                fleet.with_fleet(|f, now| f.cancel_robot_mission(&id, now)).map(|_| ())
            } else if roll < 0.37 {
                fleet.set_estop(true);
                estop_until = Some(now_s + 0.5);
                Ok(())
            } else {
                Ok(())
            };
            // Refusals (pausing an ended mission, appending to one) are part of the game.
            let _ = result;
            let all_ended =
                ids.iter().all(|id| fleet.mission(id).is_some_and(|m| m.state.is_terminal()));
            if all_ended {
                break;
            }
        }
        let mut ends: BTreeMap<u64, Vec<MissionState>> = BTreeMap::new();
        for event in fleet.mission_events() {
            if event.state.is_terminal() {
                ends.entry(event.mission_id).or_default().push(event.state);
            }
        }
        for id in &ids {
            let mission = fleet.mission(id).expect("mission");
            assert!(mission.state.is_terminal(), "seed {seed} {id}: stuck {mission:?}");
            let terminal = ends.get(&mission.mission_id).cloned().unwrap_or_default();
            assert_eq!(terminal, vec![mission.state], "seed {seed} {id}");
            let reason = mission.reason.clone().unwrap_or_default();
            *outcomes.entry(format!("{:?} {reason}", mission.state)).or_default() += 1;
        }
        let (robot_contacts, wall_contacts): (Vec<&WorldContact>, Vec<&WorldContact>) =
            fleet.contacts().iter().partition(|contact| matches!(contact.other, Touched::Body(_)));
        assert!(wall_contacts.is_empty(), "seed {seed}: {wall_contacts:?}");
        if !robot_contacts.is_empty() {
            println!("seed {seed}: robot-robot contacts {robot_contacts:?}");
            contact_rounds += 1;
        }
    }
    let count = |key: &str| outcomes.get(key).copied().unwrap_or(0);
    let total: usize = outcomes.values().sum();
    let canceled: usize =
        outcomes.iter().filter(|(k, _)| k.starts_with("Canceled")).map(|(_, n)| n).sum();
    let succeeded: usize =
        outcomes.iter().filter(|(k, _)| k.starts_with("Succeeded")).map(|(_, n)| n).sum();
    let blocked = count("Aborted blocked");
    let share = succeeded as f64 / (total - canceled).max(1) as f64;
    println!(
        "virtual missions: {ROBOTS} robots x {} rounds in {:.1} s: {succeeded}/{} not \
         canceled succeeded ({:.1} %), {blocked} blocked, outcomes {outcomes:?}, worst \
         stop-waypoint miss {worst_stop_miss_m:.4} m, worst drift while paused \
         {worst_pause_drift_m:.4} m, {contact_rounds} round(s) with a robot-robot contact, 0 \
         wall contacts",
        seeds.len(),
        started.elapsed().as_secs_f64(),
        total - canceled,
        100.0 * share
    );
    // The success share is a figure of the whole run; one seed alone (a rerun) may be lower.
    if seeds.len() > 1 {
        assert!(share >= 0.8, "only {:.1} % of the missions not canceled succeeded", 100.0 * share);
    }
    assert_eq!(
        contact_rounds,
        0,
        "robot-robot contacts in {contact_rounds} of {} rounds",
        seeds.len()
    );
    Ok(())
}
