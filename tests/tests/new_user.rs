//! The new user's tour (issue "phantom robots, a pose reset that moves robots"), each case as
//! it was tried, over real zenoh and HTTP on loopback:
//! - a `fleet sim` that cannot start (its ids are taken) leaves no robot behind, and the fleet
//!   it collided with still drives where the phantoms would have stood;
//! - a pose reset onto another robot, or into the wall, is refused, and nothing moves;
//! - the coordinator's own motions of an idle robot show in its view and stop on request;
//! - headings far beyond a few turns and tolerances finer than a robot settles to are refused;
//! - an HTTP client that never finishes its headers is cut off, and one client cannot hold
//!   more connections than its share;
//! - WebSocket `velocity` messages share the write routes' rate limit;
//! - `GET /api/missions/{id}`, and `GET /api/missions` refusing unknown parameters.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use futures::{SinkExt, StreamExt};
use proto::GoalState;
use serde_json::{Value, json};
use tests::fleet::{Api, FleetOptions, TestFleet, poll_api};
use tests::process::{FleetProcess, fleet_binary, free_http_addr, wait_view};
use tokio_tungstenite::tungstenite::Message;

/// The robot ids the coordinator lists.
async fn listed(api: &Api) -> anyhow::Result<Vec<String>> {
    Ok(api.robots().await?.into_iter().map(|view| view.robot_id.as_str().to_owned()).collect())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_sim_that_cannot_start_leaves_no_phantom_robots_and_the_fleet_still_drives()
-> anyhow::Result<()> {
    let endpoint = transport::free_loopback_endpoint()?;
    let http = free_http_addr()?;
    let http_text = http.to_string();
    let _demo =
        FleetProcess::spawn("demo", &["demo", "--http", &http_text, "--zenoh-listen", &endpoint])?;
    let api = Api::new(http, None);
    let demo_ids: Vec<String> = (0..4).map(|idx| format!("r{idx}")).collect();
    wait_view(&api, &demo_ids, Duration::from_secs(30)).await?;

    let started = Instant::now();
    let output = Command::new(fleet_binary()?)
        .args(["sim", "--robots", "20", "--connect", &endpoint])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    println!("fleet sim exited {} after {:.2?}: {stderr}", output.status, started.elapsed());
    anyhow::ensure!(!output.status.success(), "the sim started on taken ids");
    let errors: Vec<&str> = stderr.lines().filter(|line| line.contains("already in use")).collect();
    anyhow::ensure!(errors.len() == 1, "the refusal, said once: {stderr}");
    for id in &demo_ids {
        anyhow::ensure!(errors[0].contains(id.as_str()), "{id} is not named: {}", errors[0]);
    }
    anyhow::ensure!(!errors[0].contains("r4"), "r4 was free: {}", errors[0]);

    // Not one of r4…r19 ever came up: the view stays the demo's four.
    for _ in 0..10 {
        anyhow::ensure!(listed(&api).await? == demo_ids, "listed: {:?}", listed(&api).await?);
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    // The goal that the phantoms had blocked.
    api.post_goal("r1", json!({"x_m": 0.6, "y_m": 3.0, "heading_rad": 0.0})).await?;
    let ended = poll_api(Duration::from_secs(30), "r1's goal to end".into(), || async {
        let goal = api.goal("r1").await?;
        Ok(goal.state.is_terminal().then_some(goal))
    })
    .await?;
    anyhow::ensure!(ended.state == GoalState::Succeeded, "r1's goal: {ended:?}");
    Ok(())
}

/// `id`'s truth now.
fn truth_m(fleet: &TestFleet, id: &str) -> anyhow::Result<[f64; 2]> {
    let truth = fleet.truth(id).with_context(|| format!("{id}'s truth"))?;
    Ok([truth.x_m, truth.y_m])
}

async fn drive_to(fleet: &TestFleet, id: &str, x_m: f64, y_m: f64) -> anyhow::Result<()> {
    fleet.api.post_goal(id, json!({"x_m": x_m, "y_m": y_m, "heading_rad": 0.0})).await?;
    let goal = fleet.wait_goal_terminal(id, Duration::from_secs(20)).await?;
    anyhow::ensure!(goal.state == GoalState::Succeeded, "{id}'s goal: {goal:?}");
    Ok(())
}

#[tokio::test(flavor = "multi_thread")]
async fn a_pose_reset_onto_a_robot_or_the_wall_is_refused_and_nothing_moves() -> anyhow::Result<()>
{
    let fleet = TestFleet::start(2).await?;
    drive_to(&fleet, "r0", 1.0, 1.0).await?;
    drive_to(&fleet, "r1", 2.6, 1.0).await?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = [truth_m(&fleet, "r0")?, truth_m(&fleet, "r1")?];
    for (body, expected) in [
        (json!({"x_m": 2.6, "y_m": 1.0, "heading_rad": 0.0}), "pose_overlaps_robot"),
        (json!({"x_m": 2.3, "y_m": 1.2, "heading_rad": 0.0}), "pose_overlaps_robot"),
        (json!({"x_m": 0.01, "y_m": 0.01, "heading_rad": 0.0}), "target_in_wall"),
    ] {
        let reply = fleet.api.put("/api/robots/r0/pose", &body).await?;
        anyhow::ensure!(
            reply.status == 409 && reply.body["error"] == expected,
            "{body}: {} {}",
            reply.status,
            reply.body
        );
        if expected == "pose_overlaps_robot" {
            let detail = reply.body["detail"].as_str().unwrap_or_default();
            anyhow::ensure!(detail.contains("`r1`"), "the robot is named: {detail}");
        }
    }
    // Nothing moved for 3 s: no goal, nothing to make way for.
    tokio::time::sleep(Duration::from_secs(3)).await;
    for (id, before) in ["r0", "r1"].into_iter().zip(before) {
        let now = truth_m(&fleet, id)?;
        let moved_m = (now[0] - before[0]).hypot(now[1] - before[1]);
        anyhow::ensure!(moved_m < 0.005, "{id} moved {moved_m:.3} m with no command");
    }
    // A reset clear of both is taken.
    let clear = json!({"x_m": 1.0, "y_m": 2.5, "heading_rad": 0.0});
    let reply = fleet.api.put("/api/robots/r0/pose", &clear).await?;
    anyhow::ensure!(reply.status == 202, "{} {}", reply.status, reply.body);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn an_idle_robots_own_motions_show_in_its_view_and_stop_on_request() -> anyhow::Result<()> {
    let fleet = TestFleet::start(2).await?;
    let parked = poll_api(Duration::from_secs(5), "r1 to be parked".into(), || async {
        Ok(fleet.api.robot("r1").await?.parked)
    })
    .await?;
    anyhow::ensure!(!parked.moving, "at rest on its spot: {parked:?}");
    // A goal onto r1's spot: r1 makes room, and its view says the coordinator moves it.
    let r1 = fleet.truth("r1").context("r1's truth")?;
    fleet.api.post_goal("r0", json!({"x_m": r1.x_m, "y_m": r1.y_m, "heading_rad": 0.0})).await?;
    poll_api(Duration::from_secs(5), "r1 to move on its own".into(), || async {
        let view = fleet.api.robot("r1").await?;
        Ok(view.parked.filter(|parked| parked.moving))
    })
    .await?;
    // Stopped from the API: held where it stands, not parked any more.
    let reply = fleet.api.delete("/api/robots/r1/parking").await?;
    anyhow::ensure!(reply.status == 200 && reply.body["parked"].is_null(), "{}", reply.body);
    let again = fleet.api.delete("/api/robots/r1/parking").await?;
    anyhow::ensure!(again.status == 404 && again.body["error"] == "not_parked", "{}", again.body);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let stopped = truth_m(&fleet, "r1")?;
    tokio::time::sleep(Duration::from_secs(1)).await;
    let now = truth_m(&fleet, "r1")?;
    let moved_m = (now[0] - stopped[0]).hypot(now[1] - stopped[1]);
    anyhow::ensure!(moved_m < 0.01, "r1 moved {moved_m:.3} m after its release");
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn huge_headings_and_tolerances_finer_than_a_robot_settles_to_are_refused()
-> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let goal = |extra: Value| {
        let mut body = json!({"x_m": 1.0, "y_m": 1.0, "heading_rad": 0.0});
        if let (Some(body), Some(extra)) = (body.as_object_mut(), extra.as_object()) {
            body.extend(extra.clone());
        }
        body
    };
    for (path, body) in [
        ("/api/robots/r0/goal", goal(json!({"heading_rad": 1e300}))),
        ("/api/robots/r0/goal", goal(json!({"tolerance_m": 1e-9}))),
        (
            "/api/robots/r0/mission",
            json!({"waypoints": [{"x_m": 1.0, "y_m": 1.0, "heading_rad": 1e300}]}),
        ),
        (
            "/api/robots/r0/mission",
            json!({"waypoints": [{"x_m": 1.0, "y_m": 1.0, "tolerance_m": 1e-9}]}),
        ),
    ] {
        let reply = fleet.api.post(path, &body).await?;
        anyhow::ensure!(reply.status == 422, "{path} {body}: {} {}", reply.status, reply.body);
    }
    let reset = json!({"x_m": 1.0, "y_m": 1.0, "heading_rad": 1e300});
    let reply = fleet.api.put("/api/robots/r0/pose", &reset).await?;
    anyhow::ensure!(reply.status == 422, "{} {}", reply.status, reply.body);
    // The robot never moved, and the finest tolerances are reached.
    let goal =
        goal(json!({"x_m": 1.3, "tolerance_m": 0.005, "tolerance_rad": 0.005, "heading_rad": 6.0}));
    fleet.api.post_goal("r0", goal).await?;
    let ended = fleet.wait_goal_terminal("r0", Duration::from_secs(20)).await?;
    anyhow::ensure!(ended.state == GoalState::Succeeded, "at the finest tolerances: {ended:?}");
    fleet.stop().await
}

/// Reads until EOF or `timeout`; `Ok(true)` on EOF (or a reset).
fn closed_within(stream: &mut TcpStream, timeout: Duration) -> anyhow::Result<bool> {
    stream.set_read_timeout(Some(timeout))?;
    let mut buf = [0u8; 1024];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return Ok(true),
            Ok(_) => continue,
            Err(error) if error.kind() == std::io::ErrorKind::ConnectionReset => return Ok(true),
            Err(error)
                if matches!(
                    error.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                return Ok(false);
            }
            Err(error) => return Err(error.into()),
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn slow_headers_are_cut_off_and_a_client_holds_at_most_its_share_of_connections()
-> anyhow::Result<()> {
    let limits = coordinator::http::HttpLimits {
        header_read_timeout: Duration::from_secs(1),
        max_connections_per_client: 6,
    };
    let fleet =
        TestFleet::start_with(1, FleetOptions { http_limits: Some(limits), ..Default::default() })
            .await?;
    let addr = fleet.http_addr;
    // A request whose headers never end.
    let mut slow = TcpStream::connect(addr)?;
    slow.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")?;
    let sent = Instant::now();
    anyhow::ensure!(closed_within(&mut slow, Duration::from_secs(4))?, "still open after 4 s");
    let closed_after = sent.elapsed();
    println!("a request with unfinished headers was closed after {closed_after:.2?}");
    anyhow::ensure!(closed_after >= Duration::from_millis(900), "closed early: {closed_after:?}");
    // Six idle connections are held; the seventh is closed at once.
    let mut held: Vec<TcpStream> =
        (0..6).map(|_| TcpStream::connect(addr)).collect::<Result<_, _>>()?;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut seventh = TcpStream::connect(addr)?;
    anyhow::ensure!(
        closed_within(&mut seventh, Duration::from_millis(500))?,
        "a seventh connection was kept"
    );
    for stream in &mut held {
        anyhow::ensure!(!closed_within(stream, Duration::from_millis(20))?, "a held one closed");
    }
    drop(held);
    // Once they are gone the client is served again, and the refusal was counted.
    let healthy = poll_api(Duration::from_secs(3), "a request to be served".into(), || async {
        Ok(fleet.api.get("/healthz").await.ok().filter(|reply| reply.status == 200))
    })
    .await?;
    anyhow::ensure!(healthy.status == 200);
    let refused = fleet
        .api
        .metric("fleet_rejected_inputs_total{source=\"http\",kind=\"too_many_connections\"}")
        .await?;
    anyhow::ensure!(refused >= 1.0, "refusals counted: {refused}");
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn websocket_velocities_share_the_write_rate_limit() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let url = format!("ws://{}/api/ws?statuses=false&truths=false", fleet.http_addr);
    let (mut socket, _) = tokio_tungstenite::connect_async(url.as_str()).await?;
    let velocity = json!({"type": "velocity", "robot_id": "r0", "frame": "robot",
        "vx_m_per_s": 0.0, "vy_m_per_s": 0.05, "omega_rad_per_s": 0.0, "ttl_ms": 100});
    for _ in 0..300 {
        socket.send(Message::Text(velocity.to_string().into())).await?;
    }
    let mut limited = 0;
    let deadline = Instant::now() + Duration::from_secs(5);
    while limited == 0 && Instant::now() < deadline {
        let Ok(Some(message)) = tokio::time::timeout(Duration::from_secs(1), socket.next()).await
        else {
            continue;
        };
        if let Message::Text(text) = message? {
            let event: Value = serde_json::from_str(&text)?;
            if event["type"] == "error" {
                anyhow::ensure!(
                    event["status"] == 429 && event["error"]["error"] == "rate_limited",
                    "{event}"
                );
                limited += 1;
            }
        }
    }
    anyhow::ensure!(limited > 0, "300 velocities at once were never limited");
    let counted = fleet
        .api
        .metric("fleet_rejected_inputs_total{source=\"ws\",kind=\"rate_limited\"}")
        .await?;
    anyhow::ensure!(counted >= 1.0, "counted: {counted}");
    println!("{counted} of 300 WebSocket velocities were over the limit");
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn one_mission_can_be_read_by_id_and_unknown_query_parameters_are_refused()
-> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let mission = json!({"waypoints": [{"x_m": 1.5, "y_m": 1.5}]});
    let reply = fleet.api.post("/api/missions", &mission).await?;
    anyhow::ensure!(reply.status == 202, "{} {}", reply.status, reply.body);
    let mission_id = reply.body["mission_id"].as_u64().context("mission_id")?;
    let one = fleet.api.get(&format!("/api/missions/{mission_id}")).await?;
    anyhow::ensure!(one.status == 200 && one.body["mission_id"] == mission_id, "{}", one.body);
    for missing in ["/api/missions/999999", "/api/missions/nope"] {
        let reply = fleet.api.get(missing).await?;
        anyhow::ensure!(
            reply.status == 404 && reply.body["error"] == "unknown_mission",
            "{missing}"
        );
    }
    let filtered = fleet.api.get("/api/missions?state=queued").await?;
    anyhow::ensure!(
        filtered.status == 400 && filtered.body["error"] == "invalid_query",
        "{} {}",
        filtered.status,
        filtered.body
    );
    fleet.stop().await
}
