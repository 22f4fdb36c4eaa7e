//! The API contract, against a real coordinator and simulated robots on real zenoh: bodies
//! are JSON objects, commands refuse unknown fields, ids are validated, per-robot e-stops,
//! duplicate ids, the WebSocket's size limit, rate and body limits, CORS, and the OpenAPI
//! document stating what the server enforces.

use std::time::{Duration, Instant};

use anyhow::Context;
use futures::{SinkExt, StreamExt};
use proto::{FleetEvent, Pose, RobotId, RobotTopic, robot_key};
use serde_json::{Value, json};
use tests::fleet::{FleetOptions, TestFleet, WsClient};
use tests::{EstopTarget, send_estop, wait_until};
use tokio_tungstenite::tungstenite::Message;

/// The error frames a WebSocket client has received, as `(status, error kind, detail)`.
fn ws_errors(ws: &WsClient) -> Vec<(u16, String, String)> {
    ws.events()
        .into_iter()
        .filter_map(|event| match event {
            FleetEvent::Error { status, error } => {
                Some((status, error.error, error.detail.as_str().unwrap_or_default().to_owned()))
            }
            _ => None,
        })
        .collect()
}

/// Polls `GET /api/robots/{id}` until `condition` holds (at most 3 s).
async fn view_until(
    fleet: &TestFleet,
    id: &str,
    what: &str,
    condition: impl Fn(&proto::RobotView) -> bool,
) -> anyhow::Result<proto::RobotView> {
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        let view = fleet.api.robot(id).await?;
        if condition(&view) {
            return Ok(view);
        }
        anyhow::ensure!(Instant::now() < deadline, "timed out waiting for {what}: {view:?}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A goal 20 cm ahead of where `id` is now (inside the field).
fn near_goal(fleet: &TestFleet, id: &str) -> Value {
    let truth = fleet.truth(id).expect("truth");
    json!({"x_m": truth.x_m, "y_m": (truth.y_m + 0.2).min(3.4), "heading_rad": 0.0})
}

/// A body a route refuses: (what, path, body, status, `error`, a part of `detail`).
type RejectCase = (&'static str, &'static str, &'static [u8], u16, &'static str, &'static str);

#[tokio::test(flavor = "multi_thread")]
async fn bodies_are_objects_and_commands_refuse_unknown_fields() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let goal = near_goal(&fleet, "r0");
    let post = |path: &'static str, body: &'static [u8]| {
        fleet.api.send(reqwest::Method::POST, path, Some(body.to_vec()))
    };
    #[rustfmt::skip]
    let cases: Vec<RejectCase> = vec![
        ("goal as array (serde's positional form)", "/api/robots/r0/goal", b"[1,2,3]", 422, "invalid_body", "JSON object, got array"),
        ("goal as number", "/api/robots/r0/goal", b"42", 422, "invalid_body", "got number"),
        ("goal as string", "/api/robots/r0/goal", b"\"go\"", 422, "invalid_body", "got string"),
        ("goal as null", "/api/robots/r0/goal", b"null", 422, "invalid_body", "got null"),
        ("misspelt tolerance", "/api/robots/r0/goal", br#"{"x_m":1,"y_m":1,"heading_rad":0,"tolerance":0.01}"#, 422, "invalid_body", "unknown field `tolerance`"),
        ("teleop as array", "/api/robots/r0/velocity", b"[\"robot\",0.1,0,0,100]", 422, "invalid_body", "got array"),
        ("teleop unknown field", "/api/robots/r0/velocity", br#"{"frame":"robot","vx_m_per_s":0.1,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":100,"boost":true}"#, 422, "invalid_body", "unknown field `boost`"),
        ("e-stop unknown field", "/api/estop", br#"{"reason":"x","force":true}"#, 422, "invalid_body", "unknown field `force`"),
        ("e-stop as array", "/api/estop", b"[]", 422, "invalid_body", "got array"),
        ("e-stop reason as object", "/api/estop", br#"{"reason":{}}"#, 422, "invalid_body", "invalid type"),
        ("e-stop null body", "/api/estop", b"null", 422, "invalid_body", "got null"),
        ("robot e-stop unknown field", "/api/robots/r0/estop", br#"{"why":"x"}"#, 422, "invalid_body", "unknown field `why`"),
        ("robot e-stop whitespace body (not an empty one)", "/api/robots/r0/estop", b"\r", 400, "malformed_json", "EOF"),
        ("e-stop whitespace body (not an empty one)", "/api/estop", b" \n", 400, "malformed_json", "EOF"),
    ];
    for (name, path, body, status, kind, detail) in cases {
        let reply = post(path, body).await?;
        assert_eq!(reply.status, status, "{name}: {}", reply.body);
        assert_eq!(reply.body["error"], kind, "{name}: {}", reply.body);
        let text = reply.body["detail"].as_str().unwrap_or_default();
        assert!(text.contains(detail), "{name}: {text:?} should name {detail:?}");
    }
    // None of that engaged the e-stop or moved r0; an empty e-stop body is still fine.
    assert_eq!(fleet.api.get("/api/fleet").await?.body["estop_engaged"], false);
    let empty = fleet.api.send(reqwest::Method::DELETE, "/api/estop", Some(Vec::new())).await?;
    assert_eq!(empty.status, 200, "{}", empty.body);
    fleet.api.post_goal("r0", goal).await?;

    let ws = WsClient::connect(fleet.http_addr, None).await?;
    for bad in [
        r#"["resync"]"#,
        r#"{"type":"resync","now":true}"#,
        r#"{"type":"velocity","robot_id":"r0","frame":"robot","vx_m_per_s":0,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":100,"turbo":1}"#,
    ] {
        ws.send(bad)?;
    }
    wait_until(Duration::from_secs(3), "three error frames", || ws_errors(&ws).len() == 3).await?;
    let errors = ws_errors(&ws);
    assert!(
        errors.iter().all(|(status, kind, _)| *status == 422 && kind == "invalid_body"),
        "{errors:?}"
    );
    assert!(errors[0].2.contains("got array"), "{errors:?}");
    assert!(errors[1].2.contains("unknown field `now`"), "{errors:?}");
    assert!(errors[2].2.contains("unknown field `turbo`"), "{errors:?}");
    assert!(ws.is_open());
    drop(ws);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread")]
async fn ids_tokens_and_reject_labels_are_consistent() -> anyhow::Result<()> {
    let fleet = TestFleet::start_with(
        1,
        FleetOptions { api_token: Some("s3cret".into()), ..FleetOptions::default() },
    )
    .await?;
    let goal = near_goal(&fleet, "r0");
    // A malformed id is a 400 "invalid_robot_id" on every per-robot route, not an unknown robot.
    for (method, path) in [
        (reqwest::Method::GET, "/api/robots/a%20b"),
        (reqwest::Method::GET, "/api/robots/a%20b/goal"),
        (reqwest::Method::POST, "/api/robots/a%20b/goal"),
        (reqwest::Method::DELETE, "/api/robots/r%2F1/goal"),
        (reqwest::Method::POST, "/api/robots/%C3%A9/velocity"),
        (reqwest::Method::POST, "/api/robots/a%20b/estop"),
        (reqwest::Method::GET, "/api/robots/a%20b/mission"),
        (reqwest::Method::POST, "/api/robots/a%20b/mission/pause"),
        (reqwest::Method::PUT, "/api/robots/a%20b/pose"),
    ] {
        let body =
            (method == reqwest::Method::POST).then(|| serde_json::to_vec(&goal)).transpose()?;
        let reply = fleet.api.send(method.clone(), path, body).await?;
        assert_eq!(
            (reply.status, reply.body["error"].as_str()),
            (400, Some("invalid_robot_id")),
            "{method} {path}: {}",
            reply.body
        );
    }
    assert_eq!(fleet.api.get("/api/robots/ghost").await?.body["error"], "unknown_robot");

    // The bearer scheme is case-insensitive (RFC 9110).
    let client = reqwest::Client::new();
    for scheme in ["Bearer", "bearer", "BEARER"] {
        let reply = client
            .delete(format!("http://{}/api/estop", fleet.http_addr))
            .header("authorization", format!("{scheme} s3cret"))
            .send()
            .await?;
        assert_eq!(reply.status(), 200, "scheme {scheme:?}");
    }

    // One label for one error, over HTTP and the WebSocket.
    let ws = WsClient::connect(fleet.http_addr, Some("s3cret")).await?;
    ws.wait_for(Duration::from_secs(3), "a snapshot", |e| matches!(e, FleetEvent::Snapshot { .. }))
        .await?;
    let http_before = fleet
        .api
        .metric(r#"fleet_rejected_inputs_total{source="http",kind="malformed_json"}"#)
        .await?;
    let ws_before = fleet
        .api
        .metric(r#"fleet_rejected_inputs_total{source="ws",kind="malformed_json"}"#)
        .await?;
    let broken = fleet
        .api
        .send(reqwest::Method::POST, "/api/robots/r0/goal", Some(b"{\"x_m\": 1,".to_vec()))
        .await?;
    assert_eq!((broken.status, broken.body["error"].as_str()), (400, Some("malformed_json")));
    ws.send("{\"type\": ")?;
    wait_until(Duration::from_secs(3), "the error frame", || !ws_errors(&ws).is_empty()).await?;
    assert_eq!(ws_errors(&ws)[0].1, "malformed_json");
    let http_after = fleet
        .api
        .metric(r#"fleet_rejected_inputs_total{source="http",kind="malformed_json"}"#)
        .await?;
    let ws_after = fleet
        .api
        .metric(r#"fleet_rejected_inputs_total{source="ws",kind="malformed_json"}"#)
        .await?;
    assert_eq!((http_after - http_before, ws_after - ws_before), (1.0, 1.0));
    drop(ws);
    fleet.stop().await
}

/// A robot e-stop over REST latches the robot and refuses goals until released; one engaged
/// over Zenoh by someone else is released over REST too.
#[tokio::test(flavor = "multi_thread")]
async fn a_robot_estop_is_engaged_and_released_over_rest() -> anyhow::Result<()> {
    let fleet = TestFleet::start(2).await?;
    let goal = near_goal(&fleet, "r0");
    let accepted = fleet.api.post_goal("r0", goal.clone()).await?;
    let reply = fleet.api.post("/api/robots/r0/estop", &json!({"reason": "test"})).await?;
    assert_eq!(
        (reply.status, reply.body["engaged"].as_bool()),
        (200, Some(true)),
        "{}",
        reply.body
    );
    wait_until(Duration::from_secs(2), "r0 latched at zero power", || {
        fleet.status("r0").is_some_and(|s| s.estop.robot && tests::motors_off(&s))
    })
    .await?;
    let ended = fleet.api.goal("r0").await?;
    assert_eq!((ended.goal_id, ended.state), (accepted.goal_id, proto::GoalState::Aborted));
    assert!(fleet.api.robot("r0").await?.estop_engaged);
    let refused = fleet.api.post("/api/robots/r0/goal", &goal).await?;
    assert_eq!(
        (refused.status, refused.body["error"].as_str()),
        (409, Some("robot_estopped")),
        "{}",
        refused.body
    );
    let teleop =
        json!({"frame":"robot","vx_m_per_s":0.1,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":100});
    assert_eq!(fleet.api.post("/api/robots/r0/velocity", &teleop).await?.status, 409);
    // r1 is not affected.
    assert!(fleet.status("r1").is_some_and(|s| !s.estop.robot));
    fleet.api.post_goal("r1", near_goal(&fleet, "r1")).await?;

    let released = fleet.api.delete("/api/robots/r0/estop").await?;
    assert_eq!((released.status, released.body["engaged"].as_bool()), (200, Some(false)));
    view_until(&fleet, "r0", "the coordinator seeing r0 released", |view| {
        view.status.as_ref().is_some_and(|s| !s.estop.robot) && !view.estop_engaged
    })
    .await?;
    fleet.api.post_goal("r0", goal.clone()).await?;

    // Engaged over Zenoh, not by the coordinator: its status says so, goals get 409 …
    let operator = fleet.net.client().await?;
    send_estop(&operator, &EstopTarget::Robot(RobotId::new("r0")?), true).await?;
    wait_until(Duration::from_secs(2), "r0 latched by the operator", || {
        fleet.status("r0").is_some_and(|s| s.estop.robot)
    })
    .await?;
    view_until(&fleet, "r0", "the coordinator seeing r0 latched", |view| {
        view.status.as_ref().is_some_and(|s| s.estop.robot) && !view.estop_engaged
    })
    .await?;
    let refused = fleet.api.post("/api/robots/r0/goal", &goal).await?;
    assert_eq!(
        (refused.status, refused.body["error"].as_str()),
        (409, Some("robot_estopped")),
        "{}",
        refused.body
    );
    // … and DELETE over REST releases it.
    assert_eq!(fleet.api.delete("/api/robots/r0/estop").await?.status, 200);
    view_until(&fleet, "r0", "the coordinator seeing r0 released", |view| {
        view.status.as_ref().is_some_and(|s| !s.estop.robot)
    })
    .await?;
    fleet.api.post_goal("r0", goal).await?;
    assert_eq!(fleet.api.post("/api/robots/ghost/estop", &json!({})).await?.status, 404);
    operator.close().await.map_err(|error| anyhow::anyhow!("{error}"))?;
    fleet.stop().await
}

/// A second process publishing as `r0` (poses of another incarnation interleaving with the
/// real robot's) is flagged in the view and the metrics, goals to r0 get 409, and the flag
/// clears once it stops. No clock of either publisher is looked at.
#[tokio::test(flavor = "multi_thread")]
async fn an_id_published_by_two_processes_is_flagged_and_refused() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let goal = near_goal(&fleet, "r0");
    let impostor = fleet.net.client().await?;
    let real = fleet.truth("r0").expect("truth");
    let key = robot_key(&RobotId::new("r0")?, RobotTopic::Pose);
    let stop = tokio_util::sync::CancellationToken::new();
    let publishing = {
        let (impostor, stop) = (impostor.clone(), stop.clone());
        tokio::spawn(async move {
            let mut seq = 0;
            while !stop.is_cancelled() {
                seq += 1;
                // Another robot under the same id, 0.5 m away, with a stamp from the past.
                let pose = Pose {
                    seq,
                    stamp_ms: 1,
                    x_m: real.x_m + 0.5,
                    incarnation: 0x5eed,
                    ..real.clone()
                };
                let _ = impostor.put(&key, proto::encode(&pose).unwrap_or_default()).await;
                tokio::time::sleep(Duration::from_millis(25)).await;
            }
        })
    };
    let view =
        view_until(&fleet, "r0", "r0 flagged as a duplicate", |view| view.duplicate_id).await?;
    assert!(view.duplicate_id);
    assert_eq!(fleet.api.metric("fleet_duplicate_robot_ids").await?, 1.0);
    let refused = fleet.api.post("/api/robots/r0/goal", &goal).await?;
    assert_eq!(
        (refused.status, refused.body["error"].as_str()),
        (409, Some("duplicate_robot_id")),
        "{}",
        refused.body
    );
    stop.cancel();
    publishing.await?;
    let cleared = Instant::now();
    let deadline = cleared
        + Duration::from_millis(coordinator::incarnation::DUPLICATE_WINDOW_MS)
        + Duration::from_secs(2);
    while fleet.api.robot("r0").await?.duplicate_id {
        anyhow::ensure!(Instant::now() < deadline, "the flag never cleared");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(fleet.api.metric("fleet_duplicate_robot_ids").await?, 0.0);
    fleet.api.post_goal("r0", goal).await?;
    impostor.close().await.map_err(|error| anyhow::anyhow!("{error}"))?;
    fleet.stop().await
}

/// A robot service refuses to start under an id whose liveliness token already exists.
#[tokio::test(flavor = "multi_thread")]
async fn a_robot_refuses_to_start_under_a_live_id() -> anyhow::Result<()> {
    let net = tests::TestNet::start().await?;
    let first = tests::spawn_sim_robot(
        &net,
        "twin",
        drive::Pose2::default(),
        proto::RobotConfig::default(),
    )
    .await?;
    let started = Instant::now();
    // The harness reports ready once the id's token is live, which the first one's is: watch
    // the second one's task instead.
    let second = tests::spawn_sim_robot(
        &net,
        "twin",
        drive::Pose2::default(),
        proto::RobotConfig::default(),
    )
    .await?;
    wait_until(Duration::from_secs(3), "the second robot to give up", || !second.is_running())
        .await?;
    let refused = started.elapsed();
    let error = match second.stop().await {
        Ok(report) => anyhow::bail!("a second robot ran as `twin`: {report:?}"),
        Err(error) => format!("{error:#}"),
    };
    assert!(error.contains("already in use"), "{error}");
    println!("a second `twin` refused to start after {refused:.2?}");
    assert!(first.is_running(), "the first robot is untouched");
    // Once the first has stopped, the id is free again.
    first.stop().await?;
    let again = tests::spawn_sim_robot(
        &net,
        "twin",
        drive::Pose2::default(),
        proto::RobotConfig::default(),
    )
    .await?;
    again.stop().await?;
    net.close().await
}

/// A client message over 4 096 bytes gets an error frame and the socket stays open; one
/// over the wire limit (64 KiB) closes it with 1009 "message too big".
#[tokio::test(flavor = "multi_thread")]
async fn oversized_websocket_messages_get_an_error_frame_and_the_socket_stays_open()
-> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let url = format!("ws://{}/api/ws", fleet.http_addr);
    let (mut socket, _) = tokio_tungstenite::connect_async(url.as_str()).await?;
    let padded = format!(r#"{{"type":"resync","pad":"{}"}}"#, "x".repeat(5000));
    socket.send(Message::Text(padded.into())).await?;
    socket.send(Message::Text(r#"{"type":"resync"}"#.into())).await?;
    let mut saw_error = false;
    let mut snapshots = 0;
    let deadline = Instant::now() + Duration::from_secs(5);
    while snapshots < 2 || !saw_error {
        anyhow::ensure!(Instant::now() < deadline, "error {saw_error}, snapshots {snapshots}");
        let Some(message) = tokio::time::timeout(Duration::from_secs(5), socket.next()).await?
        else {
            anyhow::bail!("the socket closed after an oversized message");
        };
        if let Message::Text(text) = message? {
            match serde_json::from_str::<FleetEvent>(&text)? {
                FleetEvent::Error { status, error } => {
                    assert_eq!(
                        (status, error.error.as_str()),
                        (413, "message_too_large"),
                        "{error:?}"
                    );
                    saw_error = true;
                }
                FleetEvent::Snapshot { .. } => snapshots += 1,
                _ => {}
            }
        }
    }
    socket.send(Message::Text("y".repeat(70 * 1024).into())).await?;
    let mut close_code = None;
    while let Ok(Some(message)) = tokio::time::timeout(Duration::from_secs(5), socket.next()).await
    {
        match message {
            Ok(Message::Close(frame)) => {
                close_code = frame.map(|frame| u16::from(frame.code));
                break;
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    assert_eq!(close_code, Some(1009), "closed with 1009 past the wire limit");
    assert!(
        fleet
            .api
            .metric(r#"fleet_rejected_inputs_total{source="ws",kind="message_too_large"}"#)
            .await?
            >= 2.0
    );
    fleet.stop().await
}

/// The largest mission the schema allows (100 waypoints, every field, long numbers) fits
/// under the body limit: it is judged by its content, never refused as too large.
#[tokio::test(flavor = "multi_thread")]
async fn the_largest_valid_mission_fits_the_body_limit() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let base = format!("http://{}", fleet.http_addr);
    let client = reqwest::Client::new();
    let waypoint = serde_json::json!({
        "x_m": 1.2345678901234567, "y_m": 1.2345678901234567,
        "heading_rad": -1.2345678901234567e-300, "tolerance_m": 0.012345678901234567,
        "tolerance_rad": 0.012345678901234567, "stop": false, "dwell_s": 123.45678901234567,
    });
    let largest = serde_json::json!({ "waypoints": vec![waypoint; 100], "repeat": 10000 });
    let reply = client.post(format!("{base}/api/missions")).json(&largest).send().await?;
    assert_eq!(reply.status(), 202, "{}", reply.text().await?);
    let reply = client.delete(format!("{base}/api/robots/r0/mission")).send().await?;
    assert_eq!(reply.status(), 200, "{}", reply.text().await?);

    fleet.stop().await
}

/// Write routes are rate-limited per client (429 + Retry-After), reads are not; every route
/// refuses an oversized body; no CORS header is ever sent.
#[tokio::test(flavor = "multi_thread")]
async fn writes_are_rate_limited_bodies_are_bounded_and_cors_is_off() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let base = format!("http://{}", fleet.http_addr);
    let client = reqwest::Client::new();
    let mut limited = None;
    let started = Instant::now();
    for n in 0..400 {
        let reply = client.delete(format!("{base}/api/robots/ghost/goal")).send().await?;
        match reply.status().as_u16() {
            404 => {}
            429 => {
                let retry_after = reply
                    .headers()
                    .get("retry-after")
                    .and_then(|v| v.to_str().ok())
                    .map(str::to_owned);
                let body: Value = reply.json().await?;
                limited = Some((n, retry_after, body));
                break;
            }
            other => anyhow::bail!("write {n}: status {other}"),
        }
    }
    let (n, retry_after, body) = limited
        .ok_or_else(|| anyhow::anyhow!("400 writes in {:?}, never limited", started.elapsed()))?;
    assert!(
        n >= coordinator::rate_limit::DEFAULT_WRITE_BURST as usize,
        "limited after only {n} writes"
    );
    assert_eq!(body["error"], "rate_limited", "{body}");
    assert!(
        retry_after.as_deref().and_then(|v| v.parse::<u64>().ok()).is_some_and(|s| s >= 1),
        "{retry_after:?}"
    );
    // Reads are not limited, and the bucket refills.
    for _ in 0..50 {
        assert_eq!(client.get(format!("{base}/api/robots")).send().await?.status(), 200);
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(client.delete(format!("{base}/api/robots/ghost/goal")).send().await?.status(), 404);
    assert!(
        fleet
            .api
            .metric(r#"fleet_rejected_inputs_total{source="http",kind="rate_limited"}"#)
            .await?
            >= 1.0
    );

    // Every route refuses a body over the limit, reads included.
    let big = vec![b' '; coordinator::api::MAX_BODY_BYTES + 4 * 1024];
    for (method, path) in [
        ("GET", "/api/robots"),
        ("GET", "/healthz"),
        ("GET", "/api/openapi.json"),
        ("DELETE", "/api/robots/r0/goal"),
    ] {
        let method = reqwest::Method::from_bytes(method.as_bytes())?;
        let reply = client
            .request(method.clone(), format!("{base}{path}"))
            .body(big.clone())
            .send()
            .await?;
        assert_eq!(reply.status(), 413, "{method} {path}");
        assert_eq!(reply.json::<Value>().await?["error"], "body_too_large", "{method} {path}");
    }
    // A client that writes a whole refused body before it reads gets the 413: the server reads
    // the body first. The client here pauses half-way, long enough for a server that answered
    // at once and closed with the body unread to have reset the connection under it.
    {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let body_bytes = 512 * 1024;
        let mut tcp = tokio::net::TcpStream::connect(fleet.http_addr).await?;
        let head = format!(
            "POST /api/robots/r0/goal HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\n\
             Content-Length: {body_bytes}\r\nConnection: close\r\n\r\n",
            fleet.http_addr
        );
        tcp.write_all(head.as_bytes()).await?;
        let half = vec![b' '; body_bytes / 2];
        tcp.write_all(&half).await.context("writing the first half of the body")?;
        tokio::time::sleep(Duration::from_millis(300)).await;
        tcp.write_all(&half).await.context("writing the second half of the body")?;
        let mut answer = Vec::new();
        tcp.read_to_end(&mut answer).await.context("reading the answer")?;
        let answer = String::from_utf8_lossy(&answer);
        assert!(answer.starts_with("HTTP/1.1 413"), "{answer}");
        assert!(answer.contains("body_too_large"), "{answer}");
    }
    // Past the drained size the body is cut off, and the server goes on serving.
    let huge = vec![b' '; coordinator::api::DRAINED_BODY_BYTES as usize * 4];
    let cut = client.post(format!("{base}/api/estop")).body(huge).send().await;
    if let Ok(reply) = cut {
        assert_eq!(reply.status(), 413, "a huge body");
    }
    assert_eq!(reqwest::Client::new().get(format!("{base}/healthz")).send().await?.status(), 200);

    // CORS is off: a cross-origin page gets no Access-Control-Allow-* header, preflight or not.
    let preflight = client
        .request(reqwest::Method::OPTIONS, format!("{base}/api/robots/r0/goal"))
        .header("origin", "http://evil.example")
        .header("access-control-request-method", "POST")
        .send()
        .await?;
    let simple = client
        .get(format!("{base}/api/robots"))
        .header("origin", "http://evil.example")
        .send()
        .await?;
    for reply in [&preflight, &simple] {
        let cors: Vec<_> = reply
            .headers()
            .keys()
            .filter(|name| name.as_str().starts_with("access-control-"))
            .collect();
        assert!(cors.is_empty(), "CORS headers sent: {cors:?}");
    }
    // Methods a route does not have are 405 with an Allow header.
    let patch = client.patch(format!("{base}/api/estop")).send().await?;
    assert_eq!(patch.status(), 405);
    let allow =
        patch.headers().get("allow").and_then(|v| v.to_str().ok()).unwrap_or_default().to_owned();
    assert!(allow.contains("POST") && allow.contains("DELETE"), "Allow: {allow:?}");
    fleet.stop().await
}

/// The document states the bounds the server enforces and the statuses each route returns.
#[tokio::test(flavor = "multi_thread")]
async fn the_openapi_document_states_the_bounds_and_statuses() -> anyhow::Result<()> {
    let fleet = TestFleet::start(1).await?;
    let doc = fleet.api.get("/api/openapi.json").await?.body;
    let schemas = &doc["components"]["schemas"];
    let goal = &schemas["DriveGoal"]["properties"];
    assert_eq!(goal["x_m"]["maximum"].as_f64(), Some(3.66));
    assert_eq!(goal["y_m"]["minimum"].as_f64(), Some(0.0));
    assert_eq!(goal["tolerance_m"]["minimum"].as_f64(), Some(proto::goal::MIN_TOLERANCE_M));
    assert_eq!(goal["tolerance_m"]["maximum"].as_f64(), Some(1.0));
    assert_eq!(goal["heading_rad"]["maximum"].as_f64(), Some(proto::goal::MAX_HEADING_RAD));
    assert_eq!(goal["timeout_s"]["maximum"].as_f64(), Some(3600.0));
    assert_eq!(schemas["DriveGoal"]["additionalProperties"], false, "unknown fields are refused");
    let teleop = &schemas["TeleopRequest"]["properties"];
    assert_eq!(
        (teleop["ttl_ms"]["minimum"].as_u64(), teleop["ttl_ms"]["maximum"].as_u64()),
        (Some(1), Some(10_000))
    );
    assert_eq!(schemas["EstopRequest"]["properties"]["reason"]["maxLength"].as_u64(), Some(256));
    assert_eq!(schemas["RobotId"]["pattern"].as_str(), Some(proto::NAME_PATTERN));
    // Missions and pose resets: the same kind of bounds, the field included.
    let waypoint = &schemas["Waypoint"]["properties"];
    assert_eq!(waypoint["x_m"]["maximum"].as_f64(), Some(3.66));
    assert_eq!(waypoint["y_m"]["minimum"].as_f64(), Some(0.0));
    assert_eq!(waypoint["tolerance_m"]["minimum"].as_f64(), Some(proto::goal::MIN_TOLERANCE_M));
    assert_eq!(waypoint["heading_rad"]["minimum"].as_f64(), Some(-proto::goal::MAX_HEADING_RAD));
    assert_eq!(waypoint["tolerance_rad"]["maximum"].as_f64(), Some(std::f64::consts::PI));
    assert_eq!(waypoint["dwell_s"]["maximum"].as_f64(), Some(proto::MAX_DWELL_S));
    for body in ["MissionRequest", "MissionAppend"] {
        let waypoints = &schemas[body]["properties"]["waypoints"];
        assert_eq!(
            (waypoints["minItems"].as_u64(), waypoints["maxItems"].as_u64()),
            (Some(1), Some(proto::MAX_MISSION_WAYPOINTS as u64)),
            "{body}"
        );
    }
    let count = schemas["Repeat"]["oneOf"]
        .as_array()
        .and_then(|variants| variants.iter().find(|variant| variant["type"] == "integer"))
        .cloned()
        .unwrap_or_default();
    assert_eq!(
        (count["minimum"].as_u64(), count["maximum"].as_u64()),
        (Some(1), Some(u64::from(proto::MAX_MISSION_ROUNDS)))
    );
    assert_eq!(schemas["PoseReset"]["properties"]["x_m"]["maximum"].as_f64(), Some(3.66));
    for body in ["Waypoint", "MissionRequest", "MissionAppend", "PoseReset"] {
        assert_eq!(schemas[body]["additionalProperties"], false, "{body} refuses unknown fields");
    }
    let routes = [
        ("get", "/api/robots/{id}", &["200", "400", "404", "413", "503"][..]),
        (
            "post",
            "/api/robots/{id}/goal",
            &["202", "400", "401", "404", "409", "413", "422", "429", "503"],
        ),
        (
            "post",
            "/api/robots/{id}/velocity",
            &["202", "400", "401", "404", "409", "413", "422", "429", "503"],
        ),
        (
            "post",
            "/api/robots/{id}/estop",
            &["200", "400", "401", "404", "413", "422", "429", "503"],
        ),
        (
            "delete",
            "/api/robots/{id}/estop",
            &["200", "400", "401", "404", "413", "422", "429", "503"],
        ),
        ("post", "/api/estop", &["200", "400", "401", "413", "422", "429", "503"]),
        ("delete", "/api/estop", &["200", "400", "401", "413", "422", "429", "503"]),
        ("get", "/api/ws", &["101", "400", "401", "403", "413", "426"]),
        (
            "post",
            "/api/robots/{id}/mission",
            &["202", "400", "401", "403", "404", "409", "413", "415", "422", "429", "503"],
        ),
        ("get", "/api/robots/{id}/mission", &["200", "400", "404", "413", "503"]),
        ("delete", "/api/robots/{id}/mission", &["200", "400", "401", "404", "429", "503"]),
        ("post", "/api/robots/{id}/mission/pause", &["200", "400", "401", "404", "409", "429"]),
        ("post", "/api/robots/{id}/mission/resume", &["200", "400", "401", "404", "409", "429"]),
        (
            "post",
            "/api/robots/{id}/mission/waypoints",
            &["200", "400", "401", "404", "409", "413", "422", "429", "503"],
        ),
        (
            "put",
            "/api/robots/{id}/pose",
            &["202", "400", "401", "403", "404", "409", "413", "415", "422", "429", "503"],
        ),
        ("post", "/api/missions", &["202", "400", "401", "409", "413", "422", "429", "503"]),
        ("get", "/api/missions", &["200", "413", "503"]),
        ("delete", "/api/missions/{mission_id}", &["200", "401", "404", "429", "503"]),
    ];
    for (method, path, statuses) in routes {
        let operation = &doc["paths"][path][method];
        for status in statuses {
            assert!(operation["responses"][status].is_object(), "{method} {path}: no {status}");
        }
        let tags = operation["tags"].as_array().cloned().unwrap_or_default();
        assert!(
            tags.iter().all(|tag| tag.as_str().is_some_and(|t| !t.contains("::"))),
            "{method} {path}: {tags:?}"
        );
        if let Some(parameter) = operation["parameters"]
            .as_array()
            .and_then(|p| p.first())
            .filter(|p| p["in"] == "path" && p["name"] == "id")
        {
            assert_eq!(
                parameter["schema"]["pattern"].as_str(),
                Some(proto::NAME_PATTERN),
                "{method} {path}"
            );
        }
    }
    fleet.stop().await
}
