//! The secure deployment, end to end on loopback: a router opened from the `router.json5`
//! that `fleet secure init` writes (`secure::init`), and sessions opened from the other
//! roles' files. Each test proves one thing the router must refuse, then that the same
//! action with the right credentials works (so a refusal is not an artifact of the setup).
//!
//! The HTTP half checks the coordinator's cross-site defences: `Content-Type` on writes and
//! `Origin` on writes and on the WebSocket.

use std::net::SocketAddr;

use anyhow::Context as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use drive::Pose2;
use proto::{
    FLEET_ESTOP_KEY, FleetEvent, Pose, RobotConfig, RobotId, RobotStatus, RobotTopic, robot_key,
};
use secure::Role;
use serde_json::{Value, json};
use tests::fleet::{Api, WsClient};
use tests::net::SecureNet;
use tests::robots::RobotSession;
use tests::{
    EstopTarget, GOAL_PERIOD, GoalStream, RobotHandle, SimRobotOptions, TestNet, Watch, floor_goal,
    send_estop, send_raw, spawn_sim_robot_with, wait_for_subscribers, wait_until,
};

fn id(id: &str) -> RobotId {
    RobotId::new(id).expect("a valid id")
}

/// Spawns robot `name` at `start` on a session opened with its own profile file.
async fn spawn_secure_robot(
    net: &SecureNet,
    name: &str,
    start: Pose2,
) -> anyhow::Result<RobotHandle> {
    let session = net.open(&Role::Robot(id(name))).await?;
    let options = SimRobotOptions {
        start_pose: start,
        session: RobotSession::Shared(session),
        ..SimRobotOptions::new(name)?
    };
    spawn_sim_robot_with(net.net(), options).await
}

/// A profile file as JSON (the files are JSON after their `//` comment lines).
fn read_config(path: &Path) -> anyhow::Result<Value> {
    let text = std::fs::read_to_string(path)?;
    let json: String = text
        .lines()
        .filter(|line| !line.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n");
    Ok(serde_json::from_str(&json)?)
}

/// Writes `config` next to the profile as `name` and returns its path.
fn write_config(net: &SecureNet, name: &str, config: &Value) -> anyhow::Result<PathBuf> {
    let path = net.profile.dir.join(name);
    std::fs::write(&path, serde_json::to_string_pretty(config)?)?;
    Ok(path)
}

/// A session with no credentials, a wrong password, plain TCP, no client certificate, or a
/// certificate from another CA does not open; the profile's own file does.
#[tokio::test(flavor = "multi_thread")]
async fn sessions_without_valid_credentials_are_refused() -> anyhow::Result<()> {
    let net = SecureNet::start(&["r0"]).await?;
    let coordinator = read_config(&net.profile.coordinator)?;

    let mut no_credentials = coordinator.clone();
    no_credentials["transport"]["auth"] = json!({});
    let mut wrong_password = coordinator.clone();
    wrong_password["transport"]["auth"]["usrpwd"]["password"] = json!("not-the-password");
    let mut no_certificate = coordinator.clone();
    let tls = &mut no_certificate["transport"]["link"]["tls"];
    tls["enable_mtls"] = json!(false);
    if let Some(tls) = tls.as_object_mut() {
        tls.remove("connect_certificate");
        tls.remove("connect_private_key");
    }
    // A certificate and key from another CA, with the right user and password.
    let other_dir = tempfile::tempdir()?;
    let other = secure::init(
        &secure::ProfileSpec::new(other_dir.path(), vec![id("r0")]),
        secure::OffsetDateTime::now_utc(),
    )?;
    let mut foreign_ca = coordinator.clone();
    let foreign = read_config(&other.coordinator)?;
    for key in ["connect_certificate", "connect_private_key"] {
        foreign_ca["transport"]["link"]["tls"][key] =
            foreign["transport"]["link"]["tls"][key].clone();
    }

    for (name, config) in [
        ("no-credentials.json5", no_credentials),
        ("wrong-password.json5", wrong_password),
        ("no-certificate.json5", no_certificate),
        ("foreign-ca.json5", foreign_ca),
    ] {
        let path = write_config(&net, name, &config)?;
        let opened = net.open_file(&path).await?;
        assert!(opened.is_err(), "{name} opened a session against the secure router");
    }
    // Plain TCP to the TLS-only listener.
    let tcp = net.profile.connect_endpoint.replacen("tls/", "tcp/", 1);
    let opened = net.open_options(transport::SessionOptions::client(tcp.clone())).await?;
    assert!(opened.is_err(), "plain {tcp} opened a session against the TLS listener");

    // The unmodified file opens, and the router sees the session.
    let session = net.open(&Role::Coordinator).await?;
    let routers: Vec<_> = session.info().routers_zid().await.collect();
    assert_eq!(routers, vec![net.net().router().zid()]);
    net.close().await
}

/// The observer reads the robot (poses, status, its config) but 1,000 `cmd_vel` puts move
/// nothing and reach nothing, and its e-stop releases leave the coordinator's e-stop latched.
/// The coordinator's credentials then release it and drive the robot.
#[tokio::test(flavor = "multi_thread")]
async fn an_observer_reads_but_cannot_drive_or_release_a_robot() -> anyhow::Result<()> {
    let net = SecureNet::start(&["r0"]).await?;
    let r0 = spawn_secure_robot(&net, "r0", Pose2::new(1.0, 1.0, 0.0)).await?;
    let observer = net.open(&Role::Observer).await?;
    let truth: Watch<Pose> = Watch::subscribe(&observer, r0.key(RobotTopic::Truth)).await?;
    let status: Watch<RobotStatus> =
        Watch::subscribe(&observer, r0.key(RobotTopic::Status)).await?;
    wait_until(Duration::from_secs(5), "the observer sees r0's truth and status", || {
        truth.latest().is_some() && status.latest().is_some()
    })
    .await?;
    let replies = observer
        .get(r0.key(RobotTopic::Config))
        .timeout(Duration::from_secs(2))
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))?;
    let reply = replies.recv_async().await.map_err(|error| anyhow::anyhow!("no reply: {error}"))?;
    let sample = reply.result().map_err(|error| anyhow::anyhow!("error reply: {error:?}"))?;
    let config: RobotConfig = proto::decode(&sample.payload().to_bytes())?;
    assert_eq!(config, proto::decode::<RobotConfig>(&proto::encode(&config)?)?);

    let start = truth.latest().map(|pose| (pose.x_m, pose.y_m)).unwrap_or_default();
    let goal = floor_goal(0.3, 0.0, 0.0);
    let key = r0.key(RobotTopic::CmdVel);
    for seq in 1..=1000 {
        send_raw(&observer, &key, proto::encode(&proto::VelocityGoal { seq, ..goal.clone() })?)
            .await?;
        if seq % 10 == 0 {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
    let after = Instant::now();
    let fresh =
        status.wait_for(Duration::from_secs(3), "a status after the puts", |_| true).await?;
    tokio::time::sleep(Duration::from_millis(600)).await;
    let latest = status.latest().expect("a status");
    assert!(latest.seq > fresh.value.seq || fresh.at >= after, "a status after the puts");
    assert_eq!(latest.applied_goals, 0, "the observer's goals were applied: {latest:?}");
    assert_eq!(latest.rejected_goals, 0, "the observer's goals reached the robot: {latest:?}");
    let end = truth.latest().expect("truth");
    let moved_m = (end.x_m - start.0).hypot(end.y_m - start.1);
    assert!(moved_m < 0.005, "r0 moved {moved_m:.4} m on the observer's goals");

    // The coordinator engages the fleet e-stop; the observer's releases do not clear it.
    let coordinator = net.open(&Role::Coordinator).await?;
    wait_for_subscribers(&coordinator, FLEET_ESTOP_KEY, Duration::from_secs(5)).await?;
    send_estop(&coordinator, &EstopTarget::Fleet, true).await?;
    status.wait_for(Duration::from_secs(3), "the fleet e-stop latched", |s| s.estop.fleet).await?;
    for target in [EstopTarget::Fleet, EstopTarget::Robot(r0.id().clone())] {
        send_estop(&observer, &target, false).await?;
    }
    let released_at = Instant::now();
    tokio::time::sleep(Duration::from_millis(600)).await;
    let after_release: Vec<_> = status.since(released_at);
    assert!(!after_release.is_empty(), "no status after the observer's releases");
    assert!(
        after_release.iter().all(|s| s.value.estop.fleet),
        "the observer released the e-stop: {:?}",
        after_release.last()
    );

    // With the coordinator's credentials the same commands work.
    send_estop(&coordinator, &EstopTarget::Fleet, false).await?;
    status.wait_for(Duration::from_secs(3), "the e-stop released", |s| !s.estop.fleet).await?;
    let goals = GoalStream::start(coordinator.clone(), r0.id().clone(), goal, GOAL_PERIOD);
    truth
        .wait_for(Duration::from_secs(5), "r0 moving on the coordinator's goals", |pose| {
            pose.x_m > start.0 + 0.05
        })
        .await?;
    goals.stop().await?;
    status
        .wait_for(Duration::from_secs(3), "applied goals counted", |s| s.applied_goals > 0)
        .await?;
    r0.stop().await?;
    net.close().await
}

/// A valid pose far from anywhere r0 has been, with a seq r0 never reaches, for spoofing.
fn spoofed_pose(robot: &str, seq: u64) -> anyhow::Result<Pose> {
    let example: Pose = proto::decode(Pose::EXAMPLE_JSON.as_bytes())?;
    Ok(Pose {
        robot_id: id(robot),
        seq,
        stamp_ms: robot::wall_clock_ms(),
        x_m: 3.5,
        y_m: 3.5,
        ..example
    })
}

/// A coordinator with default settings on `session`, its HTTP on a free loopback port.
async fn start_coordinator(
    session: &zenoh::Session,
) -> anyhow::Result<(coordinator::RunningCoordinator, tokio_util::sync::CancellationToken, Api)> {
    let shutdown = tokio_util::sync::CancellationToken::new();
    let config = coordinator::CoordinatorConfig::new(SocketAddr::from(([127, 0, 0, 1], 0)));
    let running = coordinator::start(config, session.clone(), shutdown.clone()).await?;
    let api = Api::new(running.http_addr, None);
    Ok((running, shutdown, api))
}

/// Robot r1's credentials publishing r0's pose, announcing r9 (a robot that does not run),
/// serving r0's config or holding r0's token never reach the coordinator's fleet view; r1's
/// own pose does.
#[tokio::test(flavor = "multi_thread")]
async fn a_robot_cannot_speak_for_another() -> anyhow::Result<()> {
    let net = SecureNet::start(&["r0", "r1"]).await?;
    let coordinator_session = net.open(&Role::Coordinator).await?;
    let (running, shutdown, api) = start_coordinator(&coordinator_session).await?;
    let r0 = spawn_secure_robot(&net, "r0", Pose2::new(1.0, 1.0, 0.0)).await?;
    let r1 = spawn_secure_robot(&net, "r1", Pose2::new(2.0, 1.0, 0.0)).await?;
    let poses: Watch<Pose> =
        Watch::subscribe(&coordinator_session, r0.key(RobotTopic::Pose)).await?;
    wait_until(Duration::from_secs(5), "r0's poses at the coordinator", || poses.count() > 0)
        .await?;

    // An impostor with r1's credentials (r1's robot keeps running on its own session).
    let impostor = net.open(&Role::Robot(id("r1"))).await?;
    let r9 = id("r9");
    let _token = impostor
        .liveliness()
        .declare_token(robot_key(&r9, RobotTopic::Alive))
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))?;
    let _queryable = impostor
        .declare_queryable(r0.key(RobotTopic::Config))
        .callback(|query| {
            let _ = zenoh::Wait::wait(query.reply(query.key_expr().clone(), "{\"spoofed\": true}"));
        })
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))?;
    let since = Instant::now();
    for seq in 0..200 {
        for robot in ["r0", "r9"] {
            let key = robot_key(&id(robot), RobotTopic::Pose);
            send_raw(&impostor, &key, proto::encode(&spoofed_pose(robot, 1_000_000 + seq)?)?)
                .await?;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let received = poses.since(since);
    assert!(received.len() > 20, "r0's own poses kept arriving: {}", received.len());
    assert!(
        received.iter().all(|pose| pose.value.seq < 1_000_000 && pose.value.x_m < 3.0),
        "a spoofed pose reached the coordinator"
    );
    let view = api.robot("r0").await?;
    let pose = view.pose.expect("r0 has a pose");
    assert!((pose.x_m - 1.0).abs() < 0.05 && pose.seq < 1_000_000, "the view shows {pose:?}");
    let ids: Vec<String> =
        api.robots().await?.into_iter().map(|robot| robot.robot_id.to_string()).collect();
    assert_eq!(ids, ["r0", "r1"], "the fleet view knows only the robots that run");
    let r1_view = api.robot("r1").await?;
    assert!(r1_view.pose.is_some_and(|pose| (pose.x_m - 2.0).abs() < 0.05), "r1's own pose");

    // r0's config comes from r0 alone.
    let replies = coordinator_session
        .get(r0.key(RobotTopic::Config))
        .timeout(Duration::from_secs(2))
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))?;
    let mut answers = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            answers.push(String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned());
        }
    }
    assert_eq!(answers.len(), 1, "one config answer, r0's: {answers:?}");
    proto::decode::<RobotConfig>(answers[0].as_bytes())?;

    shutdown.cancel();
    running.wait().await;
    r0.stop().await?;
    r1.stop().await?;
    net.close().await
}

/// Under the secure profile the coordinator's HTTP goals drive robots to their targets and
/// poses reach the WebSocket.
#[tokio::test(flavor = "multi_thread")]
async fn the_coordinator_drives_robots_through_the_secure_router() -> anyhow::Result<()> {
    let net = SecureNet::start(&["r0", "r1"]).await?;
    let session = net.open(&Role::Coordinator).await?;
    let (running, shutdown, api) = start_coordinator(&session).await?;
    let r0 = spawn_secure_robot(&net, "r0", Pose2::new(1.0, 1.0, 0.0)).await?;
    let r1 = spawn_secure_robot(&net, "r1", Pose2::new(2.5, 2.5, 0.0)).await?;
    let ws = WsClient::connect(running.http_addr, None).await?;
    ws.wait_for_poses_of(Duration::from_secs(5), &["r0", "r1"]).await?;
    for (robot, x_m, y_m) in [("r0", 1.6, 1.4), ("r1", 2.0, 2.9)] {
        let goal = json!({"x_m": x_m, "y_m": y_m, "heading_rad": 0.5});
        api.post_goal(robot, goal).await?;
    }
    for robot in ["r0", "r1"] {
        let deadline = Duration::from_secs(20);
        let goal = poll_goal(&api, robot, deadline).await?;
        assert_eq!(
            serde_json::to_value(goal.state)?,
            json!("succeeded"),
            "{robot}'s goal: {goal:?}"
        );
    }
    shutdown.cancel();
    running.wait().await;
    r0.stop().await?;
    r1.stop().await?;
    net.close().await
}

async fn poll_goal(api: &Api, robot: &str, timeout: Duration) -> anyhow::Result<proto::GoalStatus> {
    let deadline = Instant::now() + timeout;
    loop {
        let goal = api.goal(robot).await?;
        if goal.state.is_terminal() {
            return Ok(goal);
        }
        anyhow::ensure!(Instant::now() < deadline, "{robot}'s goal did not end: {goal:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The origin a listed operator page is served from, in the HTTP tests.
const LISTED_ORIGIN: &str = "https://ops.example:8443";

/// A coordinator on an open test network, with `token` and [`LISTED_ORIGIN`] allowed, and
/// robot r1 at (1, 1) watched from a separate session.
struct HttpFleet {
    net: TestNet,
    addr: SocketAddr,
    shutdown: tokio_util::sync::CancellationToken,
    running: coordinator::RunningCoordinator,
    r1: RobotHandle,
    truth: Watch<Pose>,
    client: reqwest::Client,
}

impl HttpFleet {
    async fn start(token: Option<&str>) -> anyhow::Result<HttpFleet> {
        let net = TestNet::start().await?;
        let shutdown = tokio_util::sync::CancellationToken::new();
        let config = coordinator::CoordinatorConfig {
            api_token: token.map(str::to_owned),
            allowed_origins: vec![LISTED_ORIGIN.to_owned()],
            ..coordinator::CoordinatorConfig::new(SocketAddr::from(([127, 0, 0, 1], 0)))
        };
        let running = coordinator::start(config, net.router().clone(), shutdown.clone()).await?;
        let options = SimRobotOptions {
            start_pose: Pose2::new(1.0, 1.0, 0.0),
            ..SimRobotOptions::new("r1")?
        };
        let r1 = spawn_sim_robot_with(&net, options).await?;
        let observer = net.client().await?;
        let truth = Watch::subscribe(&observer, r1.key(RobotTopic::Truth)).await?;
        wait_until(Duration::from_secs(5), "r1's truth", || truth.latest().is_some()).await?;
        let api = Api::new(running.http_addr, None);
        wait_until_online(&api, "r1").await?;
        let client = reqwest::Client::builder().timeout(Duration::from_secs(5)).build()?;
        Ok(HttpFleet { net, addr: running.http_addr, shutdown, running, r1, truth, client })
    }

    /// The coordinator's own origin, as a browser on its dashboard sends it.
    fn own_origin(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// `method path` with these headers and body; returns the status and the JSON body.
    async fn send(
        &self,
        method: reqwest::Method,
        path: &str,
        headers: &[(&str, &str)],
        body: Option<&str>,
    ) -> anyhow::Result<(u16, Value)> {
        let mut request = self.client.request(method, format!("http://{}{path}", self.addr));
        for (name, value) in headers {
            request = request.header(*name, *value);
        }
        if let Some(body) = body {
            request = request.body(body.to_owned());
        }
        let response = request.send().await?;
        let status = response.status().as_u16();
        let body = serde_json::from_slice(&response.bytes().await?).unwrap_or(Value::Null);
        Ok((status, body))
    }

    async fn metric(&self, series: &str) -> anyhow::Result<f64> {
        Api::new(self.addr, None).metric(series).await
    }

    /// r1's distance from its start, m.
    fn r1_moved_m(&self) -> f64 {
        self.truth.latest().map_or(f64::NAN, |pose| (pose.x_m - 1.0).hypot(pose.y_m - 1.0))
    }

    async fn stop(self) -> anyhow::Result<()> {
        self.shutdown.cancel();
        self.running.wait().await;
        self.r1.stop().await?;
        self.net.close().await
    }
}

async fn wait_until_online(api: &Api, robot: &str) -> anyhow::Result<()> {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        if let Ok(view) = api.robot(robot).await
            && serde_json::to_value(view.state)? == json!("online")
        {
            return Ok(());
        }
        anyhow::ensure!(Instant::now() < deadline, "{robot} never came online");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Opens `/api/ws{query}` with `origin`: `Ok(first event)` after the handshake, or
/// `Err(status)` when the handshake is refused.
async fn open_ws(
    addr: SocketAddr,
    query: &str,
    origin: Option<&str>,
) -> anyhow::Result<Result<FleetEvent, u16>> {
    use futures::StreamExt;
    use tokio_tungstenite::tungstenite::{self, client::IntoClientRequest, http::HeaderValue};
    let mut request = format!("ws://{addr}/api/ws{query}").into_client_request()?;
    if let Some(origin) = origin {
        request.headers_mut().insert("origin", HeaderValue::from_str(origin)?);
    }
    let connected = tests::within(
        Duration::from_secs(5),
        "the WebSocket handshake",
        tokio_tungstenite::connect_async(request),
    )
    .await?;
    let (mut stream, _) = match connected {
        Ok(connected) => connected,
        Err(tungstenite::Error::Http(response)) => return Ok(Err(response.status().as_u16())),
        Err(error) => return Err(error.into()),
    };
    let first = tests::within(Duration::from_secs(5), "the first WebSocket frame", stream.next())
        .await?
        .context("the socket closed at once")??;
    let event = serde_json::from_str(first.to_text()?)?;
    Ok(Ok(event))
}

const TELEOP: &str =
    r#"{"frame":"robot","vx_m_per_s":0,"vy_m_per_s":0.3,"omega_rad_per_s":0,"ttl_ms":300}"#;

/// Without a token (the default): the cross-site requests of issue 13 (another site's
/// `Origin`, a `text/plain` or form body, a body with no type) are refused with 403 or 415,
/// counted, and move nothing; same-origin, listed-origin and Origin-less JSON writes work;
/// body-less writes need no Content-Type; the WebSocket refuses other sites' pages.
#[tokio::test(flavor = "multi_thread")]
async fn cross_site_requests_are_refused_without_a_token() -> anyhow::Result<()> {
    use reqwest::Method;
    let fleet = HttpFleet::start(None).await?;
    let velocity = "/api/robots/r1/velocity";
    let json_type = ("content-type", "application/json");
    let refused = [
        (
            vec![("origin", "http://evil.example"), ("content-type", "text/plain")],
            403,
            "bad_origin",
        ),
        (vec![("origin", "http://evil.example"), json_type], 403, "bad_origin"),
        (vec![("origin", "null"), json_type], 403, "bad_origin"),
        (vec![("origin", "http://127.0.0.1.evil.example"), json_type], 403, "bad_origin"),
        (vec![("content-type", "text/plain")], 415, "unsupported_media_type"),
        (
            vec![("content-type", "application/x-www-form-urlencoded")],
            415,
            "unsupported_media_type",
        ),
        (vec![], 415, "unsupported_media_type"),
    ];
    for (headers, status, kind) in &refused {
        let (got, body) = fleet.send(Method::POST, velocity, headers, Some(TELEOP)).await?;
        assert_eq!((got, body["error"].as_str()), (*status, Some(*kind)), "{headers:?}: {body}");
    }
    let (got, body) =
        fleet.send(Method::POST, "/api/estop", &[("origin", "http://evil.example")], None).await?;
    assert_eq!(got, 403, "a cross-site e-stop: {body}");
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert!(fleet.r1_moved_m() < 0.002, "r1 moved {:.4} m", fleet.r1_moved_m());
    let counted =
        |kind: &str| format!("fleet_rejected_inputs_total{{source=\"http\",kind=\"{kind}\"}}");
    assert_eq!(fleet.metric(&counted("bad_origin")).await?, 5.0);
    assert_eq!(fleet.metric(&counted("unsupported_media_type")).await?, 3.0);

    // The ways a legitimate client writes.
    let own = fleet.own_origin();
    for headers in [
        vec![("origin", own.as_str()), json_type],
        vec![("origin", LISTED_ORIGIN), ("content-type", "application/json; charset=utf-8")],
        vec![json_type],
    ] {
        let (got, body) = fleet.send(Method::POST, velocity, &headers, Some(TELEOP)).await?;
        assert_eq!(got, 202, "{headers:?}: {body}");
    }
    wait_until(Duration::from_secs(3), "r1 moving on the accepted teleop", || {
        fleet.r1_moved_m() > 0.02
    })
    .await?;
    let (got, body) = fleet
        .send(Method::DELETE, "/api/robots/r1/goal", &[("origin", own.as_str())], None)
        .await?;
    assert!(got == 200 || got == 404, "a same-origin cancel without a body: {got} {body}");
    for method in [Method::POST, Method::DELETE] {
        let (got, body) = fleet.send(method.clone(), "/api/estop", &[], None).await?;
        assert_eq!(got, 200, "{method} /api/estop with no body: {body}");
    }

    // The WebSocket: another site's page is refused before the upgrade.
    assert_eq!(open_ws(fleet.addr, "", Some("http://evil.example")).await?, Err(403));
    for origin in [Some(own.as_str()), Some(LISTED_ORIGIN), None] {
        let first = open_ws(fleet.addr, "", origin).await?;
        assert!(matches!(first, Ok(FleetEvent::Snapshot { .. })), "{origin:?}: {first:?}");
    }
    let ws_bad = "fleet_rejected_inputs_total{source=\"ws\",kind=\"bad_origin\"}";
    assert_eq!(fleet.metric(ws_bad).await?, 1.0);
    fleet.stop().await
}

/// With a token the origin is still checked: a valid token from another site's page is
/// refused (403) on writes and on the WebSocket; the coordinator's own page with the token
/// works, and without it gets 401.
#[tokio::test(flavor = "multi_thread")]
async fn a_token_does_not_let_other_sites_in() -> anyhow::Result<()> {
    use reqwest::Method;
    let token = "s3cret-token";
    let fleet = HttpFleet::start(Some(token)).await?;
    let velocity = "/api/robots/r1/velocity";
    let bearer = format!("Bearer {token}");
    let own = fleet.own_origin();
    let cases = [
        (vec![("origin", "http://evil.example"), ("authorization", bearer.as_str())], 403),
        (vec![("origin", own.as_str())], 401),
        (vec![("origin", own.as_str()), ("authorization", bearer.as_str())], 202),
    ];
    for (mut headers, status) in cases {
        headers.push(("content-type", "application/json"));
        let (got, body) = fleet.send(Method::POST, velocity, &headers, Some(TELEOP)).await?;
        assert_eq!(got, status, "{headers:?}: {body}");
    }
    let query = format!("?token={token}");
    assert_eq!(open_ws(fleet.addr, &query, Some("http://evil.example")).await?, Err(403));
    assert_eq!(open_ws(fleet.addr, "", Some(own.as_str())).await?, Err(401));
    let first = open_ws(fleet.addr, &query, Some(own.as_str())).await?;
    assert!(matches!(first, Ok(FleetEvent::Snapshot { .. })), "{first:?}");
    fleet.stop().await
}

/// Opens a session from the zenoh config at `path`, within 10 s.
async fn open_from(
    path: &Path,
) -> anyhow::Result<Result<zenoh::Session, transport::TransportError>> {
    let options = transport::SessionOptions::default()
        .with_zenoh_config(Some(transport::ZenohConfigFile::load(path)?));
    tests::within(Duration::from_secs(10), "opening a session", options.open()).await
}

/// A profile rotated with the old CA (`fleet secure init --ca OLD`: new certificates and
/// passwords) serves every role through its router, and a client still on the old profile
/// is refused by it (its password is gone).
#[tokio::test(flavor = "multi_thread")]
async fn a_rotated_profile_works_and_shuts_out_the_old_one() -> anyhow::Result<()> {
    let tmp = tempfile::tempdir()?;
    let port = tests::net::free_loopback_port()?;
    let spec = |name: &str, existing_ca: Option<PathBuf>| secure::ProfileSpec {
        router_hosts: vec!["127.0.0.1".to_owned()],
        port,
        listen: Some(secure::tls_endpoint("127.0.0.1", port)),
        existing_ca,
        ..secure::ProfileSpec::new(tmp.path().join(name), vec![id("r0")])
    };
    let now = secure::OffsetDateTime::now_utc();
    let old = secure::init(&spec("old", None), now)?;
    let new = secure::init(&spec("new", Some(old.dir.clone())), now)?;
    let router = open_from(&new.router).await??;
    let net = TestNet::with_router(new.connect_endpoint.clone(), router);
    for path in [&new.coordinator, &new.observer, &new.robots[0].1] {
        let session = open_from(path).await?;
        let session = session.with_context(|| format!("{} did not open", path.display()))?;
        net.adopt(session);
    }
    let stale = open_from(&old.coordinator).await?;
    assert!(stale.is_err(), "the old profile's coordinator opened a session");
    net.close().await
}
