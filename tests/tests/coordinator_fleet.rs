//! Multi-agent scenarios: a coordinator and simulated agents in one process, real zenoh on
//! loopback, real HTTP and a real WebSocket client.

use std::time::{Duration, Instant};

use proto::{FleetEvent, GoalState, Pose, RobotState};
use serde_json::json;
use tests::fleet::{FIELD_M, FleetOptions, TestFleet, WsClient};
use tests::speed_m_per_s;

/// Worst-direction wheel-limited speed of the default robot (a diagonal: one wheel pair at
/// free speed), m/s.
const SLOWEST_DIRECTION_M_PER_S: f64 = 0.532;

fn wrap(angle: f64) -> f64 {
    drive::wrap_angle_rad(angle)
}

/// Bound on a move: twice the wheel-limited time of the translation and the turn, plus 3 s
/// for ramps, settling and the network.
fn time_bound(distance_m: f64, turn_rad: f64) -> Duration {
    Duration::from_secs_f64(2.0 * (distance_m / SLOWEST_DIRECTION_M_PER_S + turn_rad / 2.5) + 3.0)
}

async fn every_robot_reaches_its_goal(n: usize) -> anyhow::Result<()> {
    let fleet = TestFleet::start(n).await?;
    let ws = WsClient::connect(fleet.http_addr, None).await?;
    ws.wait_for(
        Duration::from_secs(5),
        "the snapshot",
        |e| matches!(e, FleetEvent::Snapshot { fleet } if fleet.robots.len() == n),
    )
    .await?;
    let mut targets = Vec::new();
    let mut bound = Duration::ZERO;
    let starts: Vec<Pose> =
        fleet.robot_ids().iter().map(|id| fleet.truth(id).expect("truth")).collect();
    // The whole formation moves 0.5 m in one direction that keeps every target inside the field,
    // each robot turning by its own angle: targets stay as far apart as the starts, so the
    // coordinator accepts them all and the robots share the field without meeting.
    let (shift_x_m, shift_y_m) = (0..18)
        .map(|turn| {
            let angle = 0.4 + f64::from(turn) * 0.35;
            (0.5 * angle.cos(), 0.5 * angle.sin())
        })
        .find(|(dx, dy)| {
            starts.iter().all(|p| {
                (0.3..=FIELD_M - 0.3).contains(&(p.x_m + dx))
                    && (0.3..=FIELD_M - 0.3).contains(&(p.y_m + dy))
            })
        })
        .expect("a shift that keeps the formation on the field");
    for (robot_idx, (id, start)) in fleet.robot_ids().iter().zip(&starts).enumerate() {
        let (x_m, y_m) = (start.x_m + shift_x_m, start.y_m + shift_y_m);
        let heading_rad = wrap(start.heading_rad + 1.2 - 0.3 * robot_idx as f64);
        let distance = (x_m - start.x_m).hypot(y_m - start.y_m);
        bound = bound.max(time_bound(distance, wrap(heading_rad - start.heading_rad).abs()));
        fleet
            .api
            .post_goal(id, json!({"x_m": x_m, "y_m": y_m, "heading_rad": heading_rad}))
            .await?;
        targets.push((id.clone(), x_m, y_m, heading_rad));
    }
    let started = Instant::now();
    for (id, x_m, y_m, heading_rad) in &targets {
        let remaining = bound.saturating_sub(started.elapsed());
        let goal = fleet.wait_goal_terminal(id, remaining).await?;
        assert_eq!(goal.state, GoalState::Succeeded, "{id}: {goal:?}");
        let truth = fleet.truth(id).expect("truth");
        let error_m = (truth.x_m - x_m).hypot(truth.y_m - y_m);
        let error_rad = wrap(truth.heading_rad - heading_rad).abs();
        assert!(error_m <= 0.03, "{id}: truth {error_m:.4} m from its goal");
        assert!(error_rad <= 2f64.to_radians(), "{id}: truth {:.2}° off", error_rad.to_degrees());
    }
    println!(
        "{n} robots: all goals succeeded in {:.2} s (bound {:.2} s)",
        started.elapsed().as_secs_f64(),
        bound.as_secs_f64()
    );
    // The WebSocket client watched it all: pose batches and every goal ending succeeded. Its
    // events may trail the REST answers by a frame, so wait (bounded) for each last one.
    for (id, ..) in &targets {
        let robot_id = proto::RobotId::new(id.as_str())?;
        ws.wait_for(Duration::from_secs(2), &format!("{id}'s goal succeeded on the WebSocket"), |e| {
            matches!(e, FleetEvent::Goal { goal } if goal.robot_id == robot_id && goal.state == GoalState::Succeeded)
        })
        .await?;
    }
    let history = ws.goal_history();
    for (id, ..) in &targets {
        let states: Vec<GoalState> = history
            .get(&proto::RobotId::new(id.as_str())?)
            .into_iter()
            .flatten()
            .map(|(_, s)| *s)
            .collect();
        assert_eq!(states.first(), Some(&GoalState::Accepted), "{id}: {states:?}");
        assert_eq!(states.last(), Some(&GoalState::Succeeded), "{id}: {states:?}");
    }
    assert!(ws.events().iter().filter(|e| matches!(e, FleetEvent::Poses { .. })).count() > 20);
    assert_eq!(fleet.api.metric("fleet_goals_total{outcome=\"succeeded\"}").await?, n as f64);
    // The robots share one world: none touched another or the wall on the way.
    let contacts = fleet.world().take_events();
    assert!(contacts.is_empty(), "{contacts:?}");
    assert_eq!(fleet.api.metric("fleet_contacts_total").await?, 0.0);
    drop(ws);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn four_robots_reach_http_goals() -> anyhow::Result<()> {
    every_robot_reaches_its_goal(4).await
}

#[tokio::test(flavor = "multi_thread")]
async fn sixteen_robots_reach_http_goals() -> anyhow::Result<()> {
    every_robot_reaches_its_goal(16).await
}

async fn moving_fast(fleet: &TestFleet, id: &str) -> anyhow::Result<Pose> {
    fleet
        .wait_truth(id, Duration::from_secs(5), "moving at > 0.3 m/s", |p| speed_m_per_s(p) > 0.3)
        .await
}

#[tokio::test(flavor = "multi_thread")]
async fn cancel_stops_the_robot_within_300_ms() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let start = fleet.truth("r0").expect("truth");
    fleet
        .api
        .post_goal(
            "r0",
            json!({"x_m": start.x_m + 1.5, "y_m": start.y_m + 1.2, "heading_rad": 0.0}),
        )
        .await?;
    moving_fast(&fleet, "r0").await?;
    let canceled_at = Instant::now();
    let reply = fleet.api.delete("/api/robots/r0/goal").await?;
    assert_eq!(reply.status, 200, "{}", reply.body);
    assert_eq!(reply.body["state"], "canceled");
    fleet
        .wait_truth("r0", Duration::from_millis(300), "truth speed below 1 cm/s", |p| {
            speed_m_per_s(p) < 0.01
        })
        .await?;
    println!(
        "cancel: truth below 1 cm/s {:.0} ms after DELETE",
        canceled_at.elapsed().as_secs_f64() * 1e3
    );
    // And it stays stopped: nothing more is sent.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(speed_m_per_s(&fleet.truth("r0").expect("truth")) < 0.01);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn a_new_goal_preempts_and_the_robot_reaches_it() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let start = fleet.truth("r0").expect("truth");
    let first = fleet
        .api
        .post_goal("r0", json!({"x_m": start.x_m + 1.5, "y_m": start.y_m, "heading_rad": 0.0}))
        .await?;
    moving_fast(&fleet, "r0").await?;
    let (x_m, y_m) = (start.x_m - 0.2, start.y_m + 0.6);
    let second =
        fleet.api.post_goal("r0", json!({"x_m": x_m, "y_m": y_m, "heading_rad": 0.5})).await?;
    assert!(second.goal_id > first.goal_id);
    let ended = fleet.wait_goal_terminal("r0", Duration::from_secs(15)).await?;
    assert_eq!(ended.goal_id, second.goal_id);
    assert_eq!(ended.state, GoalState::Succeeded);
    let truth = fleet.truth("r0").expect("truth");
    assert!((truth.x_m - x_m).hypot(truth.y_m - y_m) <= 0.03);
    // The first goal ended preempted (the WebSocket was not connected: check the metrics).
    assert_eq!(fleet.api.metric("fleet_goals_total{outcome=\"preempted\"}").await?, 1.0);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn a_killed_agent_goes_offline_aborts_its_goal_and_comes_back() -> anyhow::Result<()> {
    let mut fleet = TestFleet::start(2).await?;
    let start = fleet.truth("r1").expect("truth");
    fleet
        .api
        .post_goal("r1", json!({"x_m": start.x_m - 1.0, "y_m": start.y_m, "heading_rad": 0.0}))
        .await?;
    moving_fast(&fleet, "r1").await?;
    let last_truth = fleet.truth("r1").expect("truth");
    let killed_at = Instant::now();
    fleet.kill("r1").await?;
    let view = fleet.wait_state("r1", "offline", Duration::from_millis(1500)).await?;
    println!("kill: offline after {:.0} ms", killed_at.elapsed().as_secs_f64() * 1e3);
    let goal = view.goal.expect("goal kept");
    assert_eq!(goal.state, GoalState::Aborted);
    assert!(goal.reason.as_deref().is_some_and(|r| r.contains("offline")), "{goal:?}");
    assert_eq!(
        fleet.api.metric_series("fleet_goal_aborts_total").await?,
        vec![("{reason=\"robot went offline\"}".to_owned(), 1.0)],
        "aborts are counted by reason"
    );
    let robots = fleet.api.robots().await?;
    assert_eq!(robots.len(), 2, "an offline robot is still listed");
    assert!(robots.iter().any(|r| r.robot_id.as_str() == "r1"
        && r.state == RobotState::Offline
        && r.last_seen_ms.is_some()));
    // r0 was untouched.
    assert_eq!(fleet.api.robot("r0").await?.state, RobotState::Online);
    fleet
        .spawn("r1", drive::Pose2::new(last_truth.x_m, last_truth.y_m, last_truth.heading_rad))
        .await?;
    fleet.wait_state("r1", "online", Duration::from_secs(3)).await?;
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn estop_zeroes_every_robot_within_150_ms_and_release_restores_goals() -> anyhow::Result<()> {
    let fleet = TestFleet::start(4).await?;
    for id in fleet.robot_ids() {
        let start = fleet.truth(&id).expect("truth");
        let x_m = if start.x_m < 1.8 { start.x_m + 1.2 } else { start.x_m - 1.2 };
        fleet.api.post_goal(&id, json!({"x_m": x_m, "y_m": start.y_m, "heading_rad": 0.0})).await?;
    }
    for id in fleet.robot_ids() {
        moving_fast(&fleet, &id).await?;
    }
    let engaged_at = Instant::now();
    let reply = fleet.api.post("/api/estop", &json!({"reason": "test"})).await?;
    assert_eq!((reply.status, reply.body["engaged"].as_bool()), (200, Some(true)));
    for id in fleet.robot_ids() {
        tests::wait_until(
            Duration::from_millis(150).saturating_sub(engaged_at.elapsed()),
            format!("{id} at 0 power"),
            || {
                fleet
                    .status(&id)
                    .is_some_and(|s| s.estop.fleet && s.motor_powers.iter().all(|p| *p == 0.0))
            },
        )
        .await?;
    }
    println!(
        "e-stop: every robot at 0 power {:.0} ms after POST",
        engaged_at.elapsed().as_secs_f64() * 1e3
    );
    for id in fleet.robot_ids() {
        assert_eq!(fleet.api.goal(&id).await?.state, GoalState::Aborted);
    }
    // Goals are refused while latched.
    let refused = fleet
        .api
        .post("/api/robots/r0/goal", &json!({"x_m": 1.0, "y_m": 1.0, "heading_rad": 0.0}))
        .await?;
    assert_eq!(refused.status, 409, "{}", refused.body);
    let reply = fleet.api.delete("/api/estop").await?;
    assert_eq!(reply.body["engaged"].as_bool(), Some(false));
    // The coordinator refuses goals until it has seen the robot release it.
    fleet
        .wait_view("r0", "the e-stop released", Duration::from_secs(2), |view| {
            view.status.as_ref().is_some_and(|s| !s.estop.fleet)
        })
        .await?;
    // The other robots stay parked where the e-stop left them: send r0 0.4 m along the axis
    // direction with the most room around it.
    let now = fleet.truth("r0").expect("truth");
    let others: Vec<Pose> = fleet
        .robot_ids()
        .iter()
        .filter(|id| *id != "r0")
        .filter_map(|id| fleet.truth(id))
        .collect();
    let (x_m, y_m) = [(0.4, 0.0), (-0.4, 0.0), (0.0, 0.4), (0.0, -0.4)]
        .iter()
        .map(|(dx, dy)| (now.x_m + dx, now.y_m + dy))
        .filter(|(x, y)| (0.3..=FIELD_M - 0.3).contains(x) && (0.3..=FIELD_M - 0.3).contains(y))
        .max_by(|a, b| {
            let room = |(x, y): &(f64, f64)| {
                others.iter().map(|p| (p.x_m - x).hypot(p.y_m - y)).fold(f64::INFINITY, f64::min)
            };
            room(a).total_cmp(&room(b))
        })
        .expect("a target on the field");
    fleet.api.post_goal("r0", json!({"x_m": x_m, "y_m": y_m, "heading_rad": 0.0})).await?;
    assert_eq!(
        fleet.wait_goal_terminal("r0", Duration::from_secs(10)).await?.state,
        GoalState::Succeeded
    );
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_input_over_http_and_websocket_moves_nothing_and_crashes_nothing() -> anyhow::Result<()>
{
    let fleet = TestFleet::start(1).await?;
    let before = fleet.truth("r0").expect("truth");
    let oversized = format!(
        "{{\"x_m\": 1.0, \"y_m\": 1.0, \"heading_rad\": 0.0, \"pad\": \"{}\"}}",
        "x".repeat(64 * 1024)
    );
    let cases: Vec<(&str, &str, Vec<u8>, u16)> = vec![
        ("NaN", "/api/robots/r0/goal", br#"{"x_m": NaN, "y_m": 1.0, "heading_rad": 0.0}"#.to_vec(), 400),
        ("1e400", "/api/robots/r0/goal", br#"{"x_m": 1e400, "y_m": 1.0, "heading_rad": 0.0}"#.to_vec(), 422),
        ("string for a number", "/api/robots/r0/goal", br#"{"x_m": "1.0", "y_m": 1.0, "heading_rad": 0.0}"#.to_vec(), 422),
        ("missing field", "/api/robots/r0/goal", br#"{"x_m": 1.0, "heading_rad": 0.0}"#.to_vec(), 422),
        ("outside the field", "/api/robots/r0/goal", br#"{"x_m": 9.0, "y_m": 1.0, "heading_rad": 0.0}"#.to_vec(), 422),
        ("unknown robot", "/api/robots/ghost/goal", br#"{"x_m": 1.0, "y_m": 1.0, "heading_rad": 0.0}"#.to_vec(), 404),
        ("invalid robot id", "/api/robots/r%20zero/goal", br#"{"x_m": 1.0, "y_m": 1.0, "heading_rad": 0.0}"#.to_vec(), 400),
        ("oversized body", "/api/robots/r0/goal", oversized.into_bytes(), 413),
        ("broken JSON", "/api/robots/r0/goal", br#"{"x_m": 1.0,"#.to_vec(), 400),
        ("teleop NaN", "/api/robots/r0/velocity", br#"{"frame":"robot","vx_m_per_s":NaN,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":100}"#.to_vec(), 400),
        ("teleop bad frame", "/api/robots/r0/velocity", br#"{"frame":"world","vx_m_per_s":0.1,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":100}"#.to_vec(), 422),
        ("teleop ttl 0", "/api/robots/r0/velocity", br#"{"frame":"robot","vx_m_per_s":0.1,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":0}"#.to_vec(), 422),
    ];
    let rejected_before = fleet.api.metric("fleet_rejected_inputs_total").await?;
    for (name, path, body, status) in &cases {
        let reply = fleet.api.send(reqwest::Method::POST, path, Some(body.clone())).await?;
        assert_eq!(reply.status, *status, "{name}: {}", reply.body);
        assert!(
            reply.body["error"].is_string() && !reply.body["detail"].is_null(),
            "{name}: not a JSON error: {}",
            reply.body
        );
    }
    let rejected_after = fleet.api.metric("fleet_rejected_inputs_total").await?;
    assert!(
        rejected_after - rejected_before >= cases.len() as f64,
        "every bad input counted: {rejected_before} → {rejected_after}"
    );
    // Unknown routes and methods are JSON errors too.
    assert_eq!(fleet.api.get("/api/nothing").await?.body["error"], "not_found");
    assert_eq!(fleet.api.send(reqwest::Method::PUT, "/api/estop", None).await?.status, 405);

    let ws = WsClient::connect(fleet.http_addr, None).await?;
    for bad in [
        "{not json",
        r#"{"type":"velocity","robot_id":"r0","frame":"robot","vx_m_per_s":"fast","vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":100}"#,
        r#"{"type":"velocity","robot_id":"r0","frame":"robot","vx_m_per_s":1e400,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":100}"#,
        r#"{"type":"velocity","robot_id":"ghost","frame":"robot","vx_m_per_s":0.1,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":100}"#,
        r#"{"type":"launch_missiles"}"#,
    ] {
        ws.send(bad)?;
    }
    ws.wait_for(Duration::from_secs(3), "five error frames", |_| true).await?;
    tests::wait_until(Duration::from_secs(3), "five 4xx error frames", || {
        ws.events()
            .iter()
            .filter(
                |e| matches!(e, FleetEvent::Error { status, .. } if (400..500).contains(status)),
            )
            .count()
            == 5
    })
    .await?;
    ws.send(r#"{"type":"resync"}"#)?;
    tests::wait_until(Duration::from_secs(3), "a second snapshot after resync", || {
        ws.events().iter().filter(|e| matches!(e, FleetEvent::Snapshot { .. })).count() >= 2
    })
    .await?;
    assert!(ws.is_open(), "bad messages do not close the socket");

    // Nothing moved, nothing crashed.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let after = fleet.truth("r0").expect("truth");
    assert!((after.x_m - before.x_m).hypot(after.y_m - before.y_m) < 1e-3, "the robot moved");
    assert!(fleet.api.goal("r0").await.is_err(), "no goal was accepted");
    assert_eq!(fleet.api.get("/healthz").await?.status, 200);
    assert_eq!(fleet.api.robot("r0").await?.state, RobotState::Online);
    drop(ws);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn openapi_covers_every_route_and_the_token_guards_writes() -> anyhow::Result<()> {
    let fleet = TestFleet::start_with(
        1,
        FleetOptions { api_token: Some("s3cret".into()), ..FleetOptions::default() },
    )
    .await?;
    let spec = fleet.api.get("/api/openapi.json").await?.body;
    assert!(spec["openapi"].as_str().is_some_and(|v| v.starts_with("3.1")), "{}", spec["openapi"]);
    let routes = [
        ("get", "/api/robots"),
        ("get", "/api/robots/{id}"),
        ("post", "/api/robots/{id}/goal"),
        ("get", "/api/robots/{id}/goal"),
        ("delete", "/api/robots/{id}/goal"),
        ("post", "/api/robots/{id}/velocity"),
        ("post", "/api/estop"),
        ("delete", "/api/estop"),
        ("get", "/api/fleet"),
        ("get", "/api/ws"),
        ("get", "/api/openapi.json"),
        ("get", "/healthz"),
        ("get", "/metrics"),
        ("post", "/api/robots/{id}/mission"),
        ("get", "/api/robots/{id}/mission"),
        ("delete", "/api/robots/{id}/mission"),
        ("post", "/api/robots/{id}/mission/pause"),
        ("post", "/api/robots/{id}/mission/resume"),
        ("post", "/api/robots/{id}/mission/waypoints"),
        ("put", "/api/robots/{id}/pose"),
        ("post", "/api/missions"),
        ("get", "/api/missions"),
        ("delete", "/api/missions/{mission_id}"),
    ];
    for (method, path) in routes {
        assert!(
            spec["paths"][path][method].is_object(),
            "{method} {path} missing from the OpenAPI document"
        );
    }
    let open = fleet.api.without_token();
    // Reads stay open; writes need the token.
    assert_eq!(open.get("/api/robots").await?.status, 200);
    let start = fleet.truth("r0").expect("truth");
    let goal = json!({"x_m": start.x_m, "y_m": start.y_m + 0.2, "heading_rad": 0.0});
    let refused = open.post("/api/robots/r0/goal", &goal).await?;
    assert_eq!((refused.status, refused.body["error"].as_str()), (401, Some("unauthorized")));
    assert_eq!(open.post("/api/estop", &json!({})).await?.status, 401);
    let mission = json!({"waypoints": [{"x_m": start.x_m, "y_m": start.y_m + 0.2}]});
    assert_eq!(open.post("/api/robots/r0/mission", &mission).await?.status, 401);
    assert_eq!(open.post("/api/missions", &mission).await?.status, 401);
    assert_eq!(open.delete("/api/missions/1").await?.status, 401);
    assert_eq!(open.get("/api/missions").await?.status, 200);
    let wrong = tests::fleet::Api::new(fleet.http_addr, Some("guess".into()));
    assert_eq!(wrong.post("/api/robots/r0/goal", &goal).await?.status, 401);
    fleet.api.post_goal("r0", goal).await?;
    // The WebSocket needs the token too.
    assert!(WsClient::connect(fleet.http_addr, None).await.is_err());
    assert_eq!(open.get("/api/ws").await?.status, 401);
    let ws = WsClient::connect(fleet.http_addr, Some("s3cret")).await?;
    ws.wait_for(Duration::from_secs(3), "a snapshot", |e| matches!(e, FleetEvent::Snapshot { .. }))
        .await?;
    drop(ws);
    fleet.stop().await
}

/// Robots whose wall clocks are 2 s behind and 2 s ahead of the coordinator's (robots on
/// other machines) follow its goals: nothing compares two hosts' clocks.
#[tokio::test(flavor = "multi_thread")]
async fn robots_with_clocks_two_seconds_off_either_way_follow_goals() -> anyhow::Result<()> {
    let options = FleetOptions {
        clock_offsets_ms: [("r0".to_owned(), -2_000), ("r1".to_owned(), 2_000)].into(),
        ..FleetOptions::default()
    };
    let fleet = TestFleet::start_with(2, options).await?;
    for id in ["r0", "r1"] {
        let start = fleet.truth(id).expect("truth");
        // Both the same way, so their targets stay as far apart as their starts.
        let y_m = start.y_m + 0.5;
        fleet.api.post_goal(id, json!({"x_m": start.x_m, "y_m": y_m, "heading_rad": 0.3})).await?;
    }
    for id in ["r0", "r1"] {
        let goal = fleet.wait_goal_terminal(id, Duration::from_secs(10)).await?;
        assert_eq!(goal.state, GoalState::Succeeded, "{id}: {goal:?}");
        let status = fleet.status(id).expect("status");
        assert_eq!(status.rejected_goals, 0, "{id}: {status:?}");
    }
    fleet.stop().await
}
