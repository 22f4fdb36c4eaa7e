//! [`TestFleet`]: a coordinator and N simulated agents in one test process, on a private
//! zenoh network, with an HTTP client ([`Api`]) and WebSocket watchers ([`WsClient`]).
//!
//! ```text
//! let fleet = TestFleet::start(4).await?;
//! let status = fleet.api.post_goal("r0", json!({"x_m": 1.0, "y_m": 1.0, "heading_rad": 0.0})).await?;
//! fleet.wait_goal_terminal("r0", Duration::from_secs(10)).await?;
//! ```

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use drive::Pose2;
use futures::{SinkExt, StreamExt};
use proto::{
    FleetEvent, GoalState, GoalStatus, Pose, RobotConfig, RobotId, RobotStatus, RobotTopic,
    RobotView,
};
use serde_json::Value;
use sim_agent::{SharedWorld, WorldConfig};
use tokio_util::sync::CancellationToken;

use crate::robots::{RobotHandle, RobotSession, SimRobotOptions, spawn_sim_robot_with};
use crate::wait::{POLL_INTERVAL, wait_until, within};
use crate::{TestNet, Watch};

/// The test field: the VEX field, 3.66 m square.
pub const FIELD_M: f64 = 3.66;

/// Longest time for one HTTP request.
pub const HTTP_TIMEOUT: Duration = Duration::from_secs(5);

/// A coordinator (router session, HTTP on a free port) and its simulated robots.
pub struct TestFleet {
    /// The zenoh network (the router is the coordinator's session).
    pub net: TestNet,
    /// HTTP client of the coordinator.
    pub api: Api,
    /// The coordinator's bound HTTP address.
    pub http_addr: SocketAddr,
    robots: BTreeMap<String, RobotHandle>,
    truths: BTreeMap<String, Watch<Pose>>,
    statuses: BTreeMap<String, Watch<RobotStatus>>,
    observer: zenoh::Session,
    shutdown: CancellationToken,
    coordinator: Option<coordinator::RunningCoordinator>,
    world: SharedWorld,
    world_stop: CancellationToken,
    world_task: Option<tokio::task::JoinHandle<()>>,
    clock_offsets_ms: BTreeMap<String, i64>,
    /// The client session every robot shares, when [`FleetOptions::shared_robot_session`].
    robot_session: Option<zenoh::Session>,
    site: std::sync::Arc<sim_agent::Site>,
    history_per_robot: usize,
}

/// Options of a test fleet.
#[derive(Debug, Clone, Default)]
pub struct FleetOptions {
    /// API token of the coordinator.
    pub api_token: Option<String>,
    /// Configurations of particular robots (by id); the others get the default robot.
    pub robots: BTreeMap<String, RobotConfig>,
    /// How far particular robots' wall clocks are from the host's, ms (robots on machines
    /// whose clocks are off); the others' are right.
    pub clock_offsets_ms: BTreeMap<String, i64>,
    /// Side of the square field, m; `None` is [`FIELD_M`] (unless a `site` is given).
    pub field_m: Option<f64>,
    /// The site the coordinator and the robots' world share; `None` is the empty square
    /// field of `field_m`. Robots start in its free space.
    pub site: Option<std::sync::Arc<sim_agent::Site>>,
    /// Every robot on one client session (as `fleet sim` runs them) instead of one each:
    /// many robots cost fewer sessions.
    pub shared_robot_session: bool,
    /// How many truths and statuses the harness keeps per robot; `None` is
    /// [`crate::watch::DEFAULT_HISTORY`]. A memory measurement keeps few: at 100 robots the
    /// default statuses alone take about 28 MiB, filled over some 5 minutes (2–3 a second).
    pub history_per_robot: Option<usize>,
    /// The coordinator's HTTP limits; `None` is the default.
    pub http_limits: Option<coordinator::http::HttpLimits>,
    /// The coordinator's state directory; `None` keeps the state in memory.
    pub state_dir: Option<std::path::PathBuf>,
    /// The cap of its state file, pages ([`coordinator::CoordinatorConfig::state_max_pages`]).
    pub state_max_pages: Option<u64>,
    /// Turns the coordinator's per-client write rate limit off (a benchmark's load).
    pub no_rate_limit: bool,
}

impl TestFleet {
    /// A coordinator and `n` robots `r0 … r{n−1}` at the default start poses, all online.
    pub async fn start(n: usize) -> anyhow::Result<TestFleet> {
        Self::start_with(n, FleetOptions::default()).await
    }

    /// As [`TestFleet::start`] with options.
    pub async fn start_with(n: usize, options: FleetOptions) -> anyhow::Result<TestFleet> {
        let net = TestNet::start().await?;
        let shutdown = CancellationToken::new();
        let site = match &options.site {
            Some(site) => std::sync::Arc::clone(site),
            None => {
                let field_m = options.field_m.unwrap_or(FIELD_M);
                std::sync::Arc::new(
                    sim_agent::Site::rectangle("field", field_m, field_m)
                        .map_err(anyhow::Error::msg)?,
                )
            }
        };
        let config = coordinator::CoordinatorConfig {
            api_token: options.api_token.clone(),
            site: std::sync::Arc::clone(&site),
            http_limits: options.http_limits.unwrap_or_default(),
            state: options
                .state_dir
                .clone()
                .map_or(coordinator::StateConfig::Memory, coordinator::StateConfig::Dir),
            state_max_pages: options.state_max_pages,
            write_rate_limit: if options.no_rate_limit {
                None
            } else {
                coordinator::CoordinatorConfig::new(SocketAddr::from(([127, 0, 0, 1], 0)))
                    .write_rate_limit
            },
            ..coordinator::CoordinatorConfig::new(SocketAddr::from(([127, 0, 0, 1], 0)))
        };
        let running = coordinator::start(config, net.router().clone(), shutdown.clone()).await?;
        let http_addr = running.http_addr;
        let observer = net.client().await?;
        let world = SharedWorld::new(WorldConfig::new(std::sync::Arc::clone(&site)))?;
        let robot_session =
            if options.shared_robot_session { Some(net.client().await?) } else { None };
        let world_stop = CancellationToken::new();
        let world_task = tokio::spawn(
            world.clone().run(sim_agent::shared::DEFAULT_STEP_PERIOD, world_stop.clone()),
        );
        let mut fleet = TestFleet {
            api: Api::new(http_addr, options.api_token),
            http_addr,
            robots: BTreeMap::new(),
            truths: BTreeMap::new(),
            statuses: BTreeMap::new(),
            observer,
            shutdown,
            coordinator: Some(running),
            net,
            world,
            world_stop,
            world_task: Some(world_task),
            clock_offsets_ms: options.clock_offsets_ms,
            robot_session,
            site: std::sync::Arc::clone(&site),
            history_per_robot: options.history_per_robot.unwrap_or(crate::watch::DEFAULT_HISTORY),
        };
        let configs: Vec<RobotConfig> = (0..n)
            .map(|idx| options.robots.get(&format!("r{idx}")).cloned().unwrap_or_default())
            .collect();
        let largest_m = configs.iter().map(|c| c.footprint_radius_m).fold(0.0, f64::max);
        let starts = sim_agent::start::site_start_poses(n, &site, largest_m)?;
        for (robot_idx, (start, robot)) in starts.into_iter().zip(configs).enumerate() {
            fleet.spawn_with(&format!("r{robot_idx}"), start, robot).await?;
        }
        for robot_idx in 0..n {
            fleet.wait_state(&format!("r{robot_idx}"), "online", Duration::from_secs(10)).await?;
        }
        Ok(fleet)
    }

    /// Spawns robot `id` at `start` in the fleet's world (or respawns it on its body, where
    /// it is now) and watches its truth and status.
    pub async fn spawn(&mut self, id: &str, start: Pose2) -> anyhow::Result<()> {
        self.spawn_with(id, start, RobotConfig::default()).await
    }

    /// As [`TestFleet::spawn`] with a configuration of its own.
    pub async fn spawn_with(
        &mut self,
        id: &str,
        start: Pose2,
        robot: RobotConfig,
    ) -> anyhow::Result<()> {
        let options = SimRobotOptions {
            start_pose: start,
            robot,
            world: Some(self.world.clone()),
            wall_clock_offset_ms: self.clock_offsets_ms.get(id).copied().unwrap_or(0),
            session: match &self.robot_session {
                Some(session) => RobotSession::Shared(session.clone()),
                None => RobotSession::Own,
            },
            ..SimRobotOptions::new(id)?
        };
        let handle = spawn_sim_robot_with(&self.net, options).await?;
        let history = self.history_per_robot;
        let truth =
            Watch::with_history(&self.observer, handle.key(RobotTopic::Truth), history).await?;
        let status =
            Watch::with_history(&self.observer, handle.key(RobotTopic::Status), history).await?;
        wait_until(Duration::from_secs(5), format!("{id}'s first truth and status"), || {
            truth.latest().is_some() && status.latest().is_some()
        })
        .await?;
        self.truths.insert(id.to_owned(), truth);
        self.statuses.insert(id.to_owned(), status);
        self.robots.insert(id.to_owned(), handle);
        Ok(())
    }

    /// Aborts robot `id`'s task, as a crash would (its liveliness token goes away).
    pub async fn kill(&mut self, id: &str) -> anyhow::Result<()> {
        let handle = self.robots.remove(id).with_context(|| format!("no robot {id}"))?;
        handle.kill().await
    }

    /// Side of the square field along X, m (the site's width).
    pub fn field_m(&self) -> f64 {
        self.site.width_m()
    }

    /// The site the fleet drives on.
    pub fn site(&self) -> &std::sync::Arc<sim_agent::Site> {
        &self.site
    }

    /// The world the fleet's robots share (contacts, overlaps).
    pub fn world(&self) -> &SharedWorld {
        &self.world
    }

    /// Ids of the robots spawned, sorted.
    pub fn robot_ids(&self) -> Vec<String> {
        self.robots.keys().cloned().collect()
    }

    /// The latest ground truth of `id`.
    pub fn truth(&self, id: &str) -> Option<Pose> {
        self.truths.get(id).and_then(Watch::latest)
    }

    /// The latest status of `id`.
    pub fn status(&self, id: &str) -> Option<RobotStatus> {
        self.statuses.get(id).and_then(Watch::latest)
    }

    /// The watch of `id`'s status messages (with arrival times).
    pub fn status_watch(&self, id: &str) -> Option<&Watch<RobotStatus>> {
        self.statuses.get(id)
    }

    /// Waits until the coordinator reports `id` in `state` ("online", "stale", "offline").
    pub async fn wait_state(
        &self,
        id: &str,
        state: &str,
        timeout: Duration,
    ) -> anyhow::Result<RobotView> {
        poll_api(timeout, format!("{id} to be {state}"), || async {
            let Ok(view) = self.api.robot(id).await else { return Ok(None) };
            let matches = serde_json::to_value(view.state)?.as_str() == Some(state);
            Ok(matches.then_some(view))
        })
        .await
    }

    /// Waits until the coordinator's view of `id` meets `condition` (what the coordinator
    /// acts on, which lags what this harness sees on zenoh by up to a pose batch).
    pub async fn wait_view(
        &self,
        id: &str,
        what: &str,
        timeout: Duration,
        condition: impl Fn(&RobotView) -> bool,
    ) -> anyhow::Result<RobotView> {
        let condition = &condition;
        poll_api(timeout, format!("{id}: {what}"), || async move {
            let Ok(view) = self.api.robot(id).await else { return Ok(None) };
            Ok(condition(&view).then_some(view))
        })
        .await
    }

    /// Waits until `id`'s current goal is terminal and returns it.
    pub async fn wait_goal_terminal(
        &self,
        id: &str,
        timeout: Duration,
    ) -> anyhow::Result<GoalStatus> {
        poll_api(timeout, format!("{id}'s goal to end"), || async {
            let goal = self.api.goal(id).await?;
            Ok(goal.state.is_terminal().then_some(goal))
        })
        .await
    }

    /// Waits until `condition` holds for `id`'s truth.
    pub async fn wait_truth(
        &self,
        id: &str,
        timeout: Duration,
        what: &str,
        condition: impl Fn(&Pose) -> bool,
    ) -> anyhow::Result<Pose> {
        let watch = self.truths.get(id).with_context(|| format!("no truth watch for {id}"))?;
        wait_until(timeout, format!("{id}: {what}"), || {
            watch.latest().is_some_and(|pose| condition(&pose))
        })
        .await?;
        watch.latest().context("truth vanished")
    }

    /// Stops the coordinator alone (its HTTP server, WebSockets and fleet loop), as an outage
    /// would; the robots and the zenoh router session stay up. See
    /// [`TestFleet::restart_coordinator`].
    pub async fn stop_coordinator(&mut self) -> anyhow::Result<()> {
        let running = self.coordinator.take().context("the coordinator is not running")?;
        self.shutdown.cancel();
        within(Duration::from_secs(10), "stopping the coordinator", running.wait()).await
    }

    /// Starts a new coordinator after [`TestFleet::stop_coordinator`], on the same HTTP
    /// address (so clients reconnect to the URL they know), the same router session and the
    /// same token. It starts with a fresh fleet state (no goals, e-stop released) and
    /// rediscovers the robots through their liveliness tokens.
    pub async fn restart_coordinator(&mut self) -> anyhow::Result<()> {
        anyhow::ensure!(self.coordinator.is_none(), "the coordinator is still running");
        self.shutdown = CancellationToken::new();
        let config = coordinator::CoordinatorConfig {
            api_token: self.api.token.clone(),
            site: std::sync::Arc::clone(&self.site),
            ..coordinator::CoordinatorConfig::new(self.http_addr)
        };
        let running = coordinator::start(config, self.net.router().clone(), self.shutdown.clone())
            .await
            .with_context(|| format!("restarting the coordinator on {}", self.http_addr))?;
        self.coordinator = Some(running);
        Ok(())
    }

    /// Stops every robot and the coordinator, and closes every session.
    pub async fn stop(mut self) -> anyhow::Result<()> {
        for (_, robot) in std::mem::take(&mut self.robots) {
            robot.stop().await?;
        }
        self.shutdown.cancel();
        if let Some(running) = self.coordinator.take() {
            within(Duration::from_secs(10), "stopping the coordinator", running.wait()).await?;
        }
        self.world_stop.cancel();
        if let Some(task) = self.world_task.take() {
            within(Duration::from_secs(5), "stopping the world", task).await??;
        }
        self.truths.clear();
        self.statuses.clear();
        self.net.close().await
    }
}

/// Polls the API through `probe` every 20 ms until it yields a value, for at most `timeout`.
pub async fn poll_api<T, F, Fut>(timeout: Duration, what: String, mut probe: F) -> anyhow::Result<T>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<Option<T>>>,
{
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        if let Some(value) = probe().await? {
            return Ok(value);
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!("timed out after {:.2} s waiting for {what}", timeout.as_secs_f64());
        }
        tokio::time::sleep(POLL_INTERVAL * 4).await;
    }
}

/// A JSON HTTP client of one coordinator.
#[derive(Debug, Clone)]
pub struct Api {
    base: String,
    client: reqwest::Client,
    token: Option<String>,
}

/// A reply: status code and JSON body (`Value::Null` if not JSON).
#[derive(Debug, Clone)]
pub struct Reply {
    /// HTTP status.
    pub status: u16,
    /// Parsed body.
    pub body: Value,
}

impl Api {
    /// A client of `addr`, sending `token` as a bearer token when given.
    pub fn new(addr: SocketAddr, token: Option<String>) -> Api {
        let client = reqwest::Client::builder().timeout(HTTP_TIMEOUT).build().unwrap_or_default();
        Api { base: format!("http://{addr}"), client, token }
    }

    /// The same client without a token.
    pub fn without_token(&self) -> Api {
        Api { token: None, ..self.clone() }
    }

    /// `method path` with a raw body.
    pub async fn send(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<Vec<u8>>,
    ) -> anyhow::Result<Reply> {
        let mut request = self.client.request(method.clone(), format!("{}{path}", self.base));
        if let Some(token) = &self.token {
            request = request.bearer_auth(token);
        }
        if let Some(body) = body {
            request = request.header("content-type", "application/json").body(body);
        }
        let response = request.send().await.with_context(|| format!("{method} {path}"))?;
        let status = response.status().as_u16();
        let bytes = response.bytes().await?;
        let body = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
        Ok(Reply { status, body })
    }

    /// `GET path`.
    pub async fn get(&self, path: &str) -> anyhow::Result<Reply> {
        self.send(reqwest::Method::GET, path, None).await
    }

    /// `POST path` with JSON.
    pub async fn post(&self, path: &str, body: &Value) -> anyhow::Result<Reply> {
        self.send(reqwest::Method::POST, path, Some(serde_json::to_vec(body)?)).await
    }

    /// `PUT path` with JSON.
    pub async fn put(&self, path: &str, body: &Value) -> anyhow::Result<Reply> {
        self.send(reqwest::Method::PUT, path, Some(serde_json::to_vec(body)?)).await
    }

    /// `DELETE path`.
    pub async fn delete(&self, path: &str) -> anyhow::Result<Reply> {
        self.send(reqwest::Method::DELETE, path, None).await
    }

    /// `POST /api/robots/{id}/goal`, expecting 202.
    pub async fn post_goal(&self, id: &str, goal: Value) -> anyhow::Result<GoalStatus> {
        let reply = self.post(&format!("/api/robots/{id}/goal"), &goal).await?;
        anyhow::ensure!(
            reply.status == 202,
            "goal for {id} refused: {} {}",
            reply.status,
            reply.body
        );
        Ok(serde_json::from_value(reply.body)?)
    }

    /// `GET /api/robots/{id}/goal`.
    pub async fn goal(&self, id: &str) -> anyhow::Result<GoalStatus> {
        let reply = self.get(&format!("/api/robots/{id}/goal")).await?;
        anyhow::ensure!(reply.status == 200, "no goal for {id}: {} {}", reply.status, reply.body);
        Ok(serde_json::from_value(reply.body)?)
    }

    /// `GET /api/robots/{id}`.
    pub async fn robot(&self, id: &str) -> anyhow::Result<RobotView> {
        let reply = self.get(&format!("/api/robots/{id}")).await?;
        anyhow::ensure!(reply.status == 200, "robot {id}: {} {}", reply.status, reply.body);
        Ok(serde_json::from_value(reply.body)?)
    }

    /// `GET /api/robots`.
    pub async fn robots(&self) -> anyhow::Result<Vec<RobotView>> {
        let reply = self.get("/api/robots").await?;
        anyhow::ensure!(reply.status == 200, "robots: {} {}", reply.status, reply.body);
        Ok(serde_json::from_value(reply.body)?)
    }

    /// `GET /metrics`: the Prometheus text exposition.
    pub async fn metrics_text(&self) -> anyhow::Result<String> {
        let response = self.client.get(format!("{}/metrics", self.base)).send().await?;
        anyhow::ensure!(response.status().is_success(), "/metrics: {}", response.status());
        Ok(response.text().await?)
    }

    /// The value of a Prometheus sample line starting with `series` (e.g.
    /// `fleet_goals_total{outcome="succeeded"}`), summed over label sets when `series` is a
    /// bare name.
    pub async fn metric(&self, series: &str) -> anyhow::Result<f64> {
        Ok(self.metric_series(series).await?.iter().map(|(_, value)| value).sum())
    }

    /// Every sample line starting with `series` (as [`Api::metric`] matches them): its
    /// labels as written (`{reason="blocked"}`, or empty) and its value.
    pub async fn metric_series(&self, series: &str) -> anyhow::Result<Vec<(String, f64)>> {
        let text = self.metrics_text().await?;
        Ok(text
            .lines()
            .filter(|line| !line.starts_with('#'))
            .filter(|line| {
                line.starts_with(series)
                    && (series.contains('{') || line[series.len()..].starts_with(['{', ' ']))
            })
            .filter_map(|line| {
                let (name_and_labels, value) = line.rsplit_once(' ')?;
                let labels = name_and_labels[series.len()..].to_owned();
                Some((labels, value.parse::<f64>().ok()?))
            })
            .collect())
    }
}

/// Goal states seen per robot, in order, from a WebSocket stream.
pub type GoalHistory = BTreeMap<RobotId, Vec<(u64, GoalState)>>;

/// A WebSocket client of `/api/ws` that records every event.
pub struct WsClient {
    events: Arc<Mutex<Vec<FleetEvent>>>,
    undecodable: Arc<std::sync::atomic::AtomicU64>,
    outgoing: tokio::sync::mpsc::UnboundedSender<String>,
    task: tokio::task::JoinHandle<()>,
}

/// Decodes one frame of the stream: text frames are JSON, binary ones CBOR or MessagePack
/// (as `?encoding=` asked).
fn decode_frame(
    message: &tokio_tungstenite::tungstenite::Message,
    binary_is_cbor: bool,
) -> Option<Result<FleetEvent, String>> {
    use tokio_tungstenite::tungstenite::Message;
    match message {
        Message::Text(text) => Some(serde_json::from_str(text).map_err(|e| e.to_string())),
        Message::Binary(bytes) if binary_is_cbor => {
            Some(ciborium::from_reader(bytes.as_ref()).map_err(|e| e.to_string()))
        }
        Message::Binary(bytes) => Some(rmp_serde::from_slice(bytes).map_err(|e| e.to_string())),
        _ => None,
    }
}

impl WsClient {
    /// Connects (with `?token=` when given) and starts recording.
    pub async fn connect(addr: SocketAddr, token: Option<&str>) -> anyhow::Result<WsClient> {
        Self::connect_with(addr, token, "").await
    }

    /// As [`WsClient::connect`] with more of the query string (`robots=r1&rate_hz=5`,
    /// `encoding=cbor`; the binary encodings are decoded too).
    pub async fn connect_with(
        addr: SocketAddr,
        token: Option<&str>,
        query: &str,
    ) -> anyhow::Result<WsClient> {
        let mut parameters: Vec<String> =
            token.map(|token| format!("token={token}")).into_iter().collect();
        if !query.is_empty() {
            parameters.push(query.to_owned());
        }
        let url = if parameters.is_empty() {
            format!("ws://{addr}/api/ws")
        } else {
            format!("ws://{addr}/api/ws?{}", parameters.join("&"))
        };
        let binary_is_cbor = !query.contains("encoding=msgpack");
        let (stream, _) = within(
            Duration::from_secs(5),
            "connecting the WebSocket",
            tokio_tungstenite::connect_async(url),
        )
        .await?
        .context("WebSocket handshake")?;
        let (mut sink, mut source) = stream.split();
        let events = Arc::new(Mutex::new(Vec::new()));
        let undecodable = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let recorded = events.clone();
        let failed = undecodable.clone();
        let (outgoing, mut outgoing_rx) = tokio::sync::mpsc::unbounded_channel::<String>();
        let task = tokio::spawn(async move {
            loop {
                tokio::select! {
                    message = source.next() => match message {
                        Some(Ok(message)) => match decode_frame(&message, binary_is_cbor) {
                            Some(Ok(event)) => {
                                recorded.lock().unwrap_or_else(|p| p.into_inner()).push(event);
                            }
                            Some(Err(_)) => {
                                failed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            }
                            None => {}
                        },
                        _ => break,
                    },
                    Some(text) = outgoing_rx.recv() => {
                        if sink.send(tokio_tungstenite::tungstenite::Message::Text(text.into())).await.is_err() {
                            break;
                        }
                    }
                }
            }
        });
        Ok(WsClient { events, undecodable, outgoing, task })
    }

    /// Frames that did not decode as a [`FleetEvent`].
    pub fn undecodable(&self) -> u64 {
        self.undecodable.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Sends a text frame.
    pub fn send(&self, text: impl Into<String>) -> anyhow::Result<()> {
        self.outgoing.send(text.into()).map_err(|_| anyhow::anyhow!("the WebSocket is closed"))
    }

    /// Every event so far.
    pub fn events(&self) -> Vec<FleetEvent> {
        self.events.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Whether the socket is still open.
    pub fn is_open(&self) -> bool {
        !self.task.is_finished()
    }

    /// Goal states seen per robot.
    pub fn goal_history(&self) -> GoalHistory {
        let mut history = GoalHistory::new();
        for event in self.events() {
            if let FleetEvent::Goal { goal } = event {
                history.entry(goal.robot_id.clone()).or_default().push((goal.goal_id, goal.state));
            }
        }
        history
    }

    /// Waits until poses of every robot in `robots` have arrived, in any batches: a batch holds
    /// the poses that reached the coordinator within a few ms of each other, so two robots whose
    /// loops run out of phase never share one.
    pub async fn wait_for_poses_of(
        &self,
        timeout: Duration,
        robots: &[&str],
    ) -> anyhow::Result<()> {
        let what = format!("poses of {robots:?} on the WebSocket");
        wait_until(timeout, &what, || {
            let events = self.events.lock().unwrap_or_else(|p| p.into_inner());
            let seen: std::collections::HashSet<&str> = events
                .iter()
                .filter_map(|event| match event {
                    FleetEvent::Poses { poses, .. } => {
                        Some(poses.iter().map(|p| p.robot_id.as_str()))
                    }
                    _ => None,
                })
                .flatten()
                .collect();
            robots.iter().all(|robot| seen.contains(robot))
        })
        .await
    }

    /// Waits until some recorded event satisfies `condition`.
    pub async fn wait_for(
        &self,
        timeout: Duration,
        what: &str,
        condition: impl Fn(&FleetEvent) -> bool,
    ) -> anyhow::Result<()> {
        wait_until(timeout, what, || {
            self.events.lock().unwrap_or_else(|p| p.into_inner()).iter().any(&condition)
        })
        .await
    }
}

impl Drop for WsClient {
    fn drop(&mut self) {
        self.task.abort();
    }
}
