//! # coordinator: the fleet's brain
//!
//! Aggregates the fleet's poses from zenoh, serves the REST and WebSocket API (axum), and
//! drives robots to goal poses by running the `drive` P-controller and sending velocity goals.
//!
//! # Layout
//! - [`fleet`]: the pure core ([`fleet::Fleet`]): presence, goal lifecycles, the P-controller
//!   per robot, per-robot e-stops. No I/O, no clock. [`incarnation`]: duplicate robot ids.
//! - [`mission`]: the pure mission core (waypoints, pass-through speed, rounds) that
//!   [`fleet`] drives robots with; [`fleet`] owns the missions' life cycles and dispatch.
//! - [`event_loop`]: the one task that owns the `Fleet`; zenoh in, effects out.
//! - [`api`]: REST routes, auth, body limits, OpenAPI. [`rate_limit`]: the per-client limit
//!   of write routes. [`ws`]: the WebSocket. [`error`]: `ApiError`.
//! - [`metrics`]: Prometheus text. [`assets`]: the embedded dashboard.
//! - [`store`]: the durable fleet state (SQLite), written by the event loop before it
//!   answers; [`fleet::durable`] says what is stored and how a fleet is restored.
//! - [`postgres`]: the shared store of a leader and its standby, and the lease;
//!   [`leadership`]: who leads, the epochs, `GET /api/coordinator`.
//!
//! [`start`] binds and spawns everything and returns the bound address; [`run`] waits too.

use std::net::SocketAddr;
use std::sync::Arc;

use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use zenoh::Session;

pub mod api;
pub mod assets;
pub mod avoidance;
pub mod error;
pub mod event_loop;
pub mod fleet;
pub mod http;
pub mod inbox;
pub mod incarnation;
pub mod leadership;
pub mod metrics;
pub mod mission;
pub mod mission_api;
pub mod postgres;
pub mod rate_limit;
pub mod route;
pub mod store;
pub mod stream;
pub mod ws;

/// What the coordinator needs. Its `Debug` never shows the API token.
#[derive(Clone)]
pub struct CoordinatorConfig {
    /// HTTP listen address (port 0 picks a free one).
    pub http_addr: SocketAddr,
    /// The site robots drive on (`--site`): its bounds, obstacles and zones.
    pub site: Arc<site::Site>,
    /// Bearer token for write routes and the WebSocket; `None` leaves the API open.
    pub api_token: Option<String>,
    /// Origins besides the coordinator's own whose browser pages may write and open the
    /// WebSocket, e.g. `https://ops.example:8443` (see [`api::normalize_origin`]).
    pub allowed_origins: Vec<String>,
    /// The robots' loop period, s.
    pub loop_period_s: f64,
    /// Where each write request to the API and its response go, if anywhere (the recorder of
    /// `fleet coordinator --record`).
    pub api_observer: Option<ApiObserver>,
    /// Per-client limit of write requests (429 past it); `None` turns it off.
    pub write_rate_limit: Option<rate_limit::WriteRateLimit>,
    /// How long an offline robot stays in the fleet view after it was last seen, ms
    /// ([`fleet::FleetConfig::offline_expiry_ms`]); `None` keeps it until it is removed.
    pub offline_expiry_ms: Option<u64>,
    /// Idle robots park where they stand and make way ([`fleet::FleetConfig::park_idle_robots`]).
    pub park_idle_robots: bool,
    /// HTTP connection limits ([`http::HttpLimits`]).
    pub http_limits: http::HttpLimits,
    /// Where the fleet state is kept across restarts.
    pub state: StateConfig,
    /// Caps the state file at this many 4 KiB pages (SQLite's `max_page_count`): past it,
    /// writes fail as on a full disk. `None`: no cap but the disk's.
    pub state_max_pages: Option<u64>,
    /// The lease's timing on a shared store ([`StateConfig::Url`]).
    pub lease: postgres::LeaseTiming,
}

/// Where the coordinator keeps the fleet's durable state ([`store`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StateConfig {
    /// In memory only: a restart forgets every goal and mission, and a shutdown ends them
    /// (`aborted`, reason `shutdown`).
    Memory,
    /// An SQLite file in this state directory ([`store::SqliteStore`]), created if needed.
    Dir(std::path::PathBuf),
    /// A PostgreSQL database shared with a standby (failover, [`postgres::PostgresStore`]):
    /// the coordinator leads while it holds the database's lease, and stands by otherwise.
    Url(String),
}

/// The API's hook for observers: every write request and its response, as
/// [`proto::ApiExchange`]s, into a bounded channel. Offered with `try_send`: a full channel
/// drops the exchange and counts it ([`ApiObserver::dropped`]); the API never waits.
#[derive(Debug, Clone)]
pub struct ApiObserver {
    sender: tokio::sync::mpsc::Sender<proto::ApiExchange>,
    dropped: Arc<std::sync::atomic::AtomicU64>,
}

impl ApiObserver {
    /// An observer and the receiving end of its channel of `capacity` exchanges.
    pub fn channel(
        capacity: usize,
    ) -> (ApiObserver, tokio::sync::mpsc::Receiver<proto::ApiExchange>) {
        let (sender, receiver) = tokio::sync::mpsc::channel(capacity.max(1));
        (ApiObserver { sender, dropped: Arc::default() }, receiver)
    }

    /// Offers one exchange without waiting; counts it as dropped when the channel is full or
    /// its receiver is gone.
    pub fn offer(&self, exchange: proto::ApiExchange) {
        if self.sender.try_send(exchange).is_err() {
            self.dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    }

    /// Exchanges dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(std::sync::atomic::Ordering::Relaxed)
    }
}

impl std::fmt::Debug for CoordinatorConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CoordinatorConfig")
            .field("http_addr", &self.http_addr)
            .field("site", &self.site.name())
            .field("api_token", &self.api_token.as_ref().map(|_| "<redacted>"))
            .field("loop_period_s", &self.loop_period_s)
            .field("write_rate_limit", &self.write_rate_limit)
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

impl CoordinatorConfig {
    /// Defaults: the VEX field, 25 ms loops, no token, no other origins, the default write
    /// rate limit, no API observer, the state in memory.
    pub fn new(http_addr: SocketAddr) -> Self {
        Self {
            http_addr,
            site: Arc::new(site::Site::vex_field()),
            api_token: None,
            allowed_origins: Vec::new(),
            loop_period_s: 0.025,
            api_observer: None,
            write_rate_limit: Some(rate_limit::WriteRateLimit::default()),
            offline_expiry_ms: Some(fleet::DEFAULT_OFFLINE_EXPIRY_MS),
            park_idle_robots: true,
            http_limits: http::HttpLimits::default(),
            state: StateConfig::Memory,
            state_max_pages: None,
            lease: postgres::LeaseTiming::default(),
        }
    }
}

/// Why the coordinator could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum CoordinatorError {
    /// Binding or serving HTTP failed.
    #[error("http: {0}")]
    Http(#[from] std::io::Error),
    /// Zenoh declarations failed.
    #[error(transparent)]
    Zenoh(#[from] event_loop::LoopError),
    /// A task failed.
    #[error("task: {0}")]
    Task(String),
    /// The state store could not be opened or read.
    #[error(transparent)]
    Store(#[from] store::StoreError),
    /// The site's description for `GET /api/site` could not be encoded.
    #[error("the site cannot be described: {0}")]
    Site(String),
}

/// A started coordinator.
#[derive(Debug)]
pub struct RunningCoordinator {
    /// The bound HTTP address.
    pub http_addr: SocketAddr,
    /// The fleet loop, for in-process callers.
    pub fleet: event_loop::FleetHandle,
    tasks: TaskTracker,
}

impl RunningCoordinator {
    /// Waits until every task has stopped (after the shutdown token is cancelled).
    pub async fn wait(self) {
        self.tasks.close();
        self.tasks.wait().await;
    }
}

/// Binds HTTP, declares the zenoh entities, and spawns the fleet loop and the server.
pub async fn start(
    config: CoordinatorConfig,
    session: Session,
    shutdown: CancellationToken,
) -> Result<RunningCoordinator, CoordinatorError> {
    let sender = format!("coordinator-{}", session.zid());
    let fleet_config = fleet::FleetConfig {
        loop_period_s: config.loop_period_s,
        offline_expiry_ms: config.offline_expiry_ms,
        park_idle_robots: config.park_idle_robots,
        ..fleet::FleetConfig::new(config.site.clone(), sender.clone())
    };
    let metrics = Arc::new(metrics::Metrics::default());
    // Bound first: a standby names its API address in the lease.
    let listener = tokio::net::TcpListener::bind(config.http_addr).await?;
    let http_addr = listener.local_addr()?;
    let mut keeper = None;
    let mut leadership = None;
    let (fleet, durable) = match &config.state {
        StateConfig::Memory => (fleet::Fleet::new(fleet_config), None),
        StateConfig::Url(url) => {
            let me = proto::LeaderNotice {
                leader: sender.clone(),
                epoch: 0,
                api: Some(http_addr.to_string()),
            };
            let (name, shared_url) = (sender.clone(), url.clone());
            let (store, image) =
                store::StoreHandle::open(move || postgres::PostgresStore::open(&shared_url, &name))
                    .await?;
            // A standby until the lease is taken: it shows the stored state at once.
            let mut fleet = fleet::Fleet::new(fleet_config);
            // Nobody listens yet: what it would tell is in the WebSocket's snapshot.
            let _ = fleet.follow(&image, event_loop::now_ms());
            let (lease, state) = postgres::LeaseKeeper::start(url, me.clone(), config.lease)?;
            tracing::info!(store = %store.info().location, name = %sender, "sharing the fleet state: standing by until the lease is free");
            keeper = Some(lease);
            leadership = Some(leadership::Leadership { state, me });
            (fleet, Some(event_loop::Durable::new(store, image)))
        }
        StateConfig::Dir(dir) => {
            let (dir, max_pages) = (dir.clone(), config.state_max_pages);
            let (store, image) = store::StoreHandle::open(move || {
                let sqlite = store::SqliteStore::open(&dir)?;
                if let Some(pages) = max_pages {
                    sqlite.limit_pages(pages)?;
                }
                Ok(sqlite)
            })
            .await?;
            let fleet = fleet::Fleet::restore(fleet_config, &image, event_loop::now_ms());
            tracing::info!(
                file = %store.info().location,
                missions = image.missions.len(),
                queued = image.meta.queue.len(),
                robots = image.robots.len(),
                fleet_estop = image.meta.estop_engaged,
                "fleet state restored"
            );
            (fleet, Some(event_loop::Durable::new(store, image)))
        }
    };
    let (handle, loop_task) =
        event_loop::start(fleet, durable, leadership, session, metrics, shutdown.clone()).await?;
    // HTTP and the WebSockets stop only once the loop has ended, after a shutdown: the
    // goals it ends at shutdown reach the WebSocket clients before they are closed.
    let loop_done = CancellationToken::new();
    let http_shutdown = CancellationToken::new();
    let state = api::AppState {
        fleet: handle.clone(),
        api_token: config.api_token.map(Arc::from),
        allowed_origins: config
            .allowed_origins
            .iter()
            .map(|origin| api::normalize_origin(origin).unwrap_or_else(|_| origin.clone()))
            .collect(),
        shutdown: http_shutdown.clone(),
        api_observer: config.api_observer,
        site_json: serde_json::to_vec(&config.site.view())
            .map_err(|error| CoordinatorError::Site(error.to_string()))?
            .into(),
        site: config.site,
        limiter: config
            .write_rate_limit
            .map(|limit| Arc::new(rate_limit::ClientLimiter::new(limit))),
    };
    let app = api::router(state);
    let tasks = TaskTracker::new();
    let ended = loop_done.clone();
    tasks.spawn(async move {
        if let Err(error) = loop_task.await {
            tracing::error!(%error, "fleet loop task failed");
        }
        // The lease goes after the loop's last write, so the standby takes over at once.
        if let Some(keeper) = keeper
            && let Err(error) = tokio::task::spawn_blocking(move || keeper.stop()).await
        {
            tracing::error!(%error, "stopping the lease keeper failed");
        }
        ended.cancel();
    });
    let stop_http = http_shutdown.clone();
    tasks.spawn(async move {
        shutdown.cancelled().await;
        loop_done.cancelled().await;
        stop_http.cancel();
    });
    let metrics = handle.metrics.clone();
    let limits = config.http_limits;
    tasks.spawn(http::serve(listener, app, limits, metrics, http_shutdown));
    tracing::info!(%http_addr, "coordinator listening");
    Ok(RunningCoordinator { http_addr, fleet: handle, tasks })
}

/// Runs the coordinator until `shutdown` is cancelled.
pub async fn run(
    config: CoordinatorConfig,
    session: Session,
    shutdown: CancellationToken,
) -> Result<(), CoordinatorError> {
    let running = start(config, session, shutdown).await?;
    running.wait().await;
    Ok(())
}
