//! # coordinator: the fleet's brain
//!
//! Aggregates the fleet's poses from zenoh, serves the REST and WebSocket API (axum), and
//! drives robots to goal poses by running the `drive` P-controller and sending velocity goals.
//!
//! # Layout
//! - [`fleet`]: the pure core ([`fleet::Fleet`]): presence, goal lifecycles, the P-controller
//!   per robot. No I/O, no clock.
//! - [`mission`]: the pure mission core (waypoints, pass-through speed, rounds) that
//!   [`fleet`] drives robots with; [`fleet`] owns the missions' life cycles and dispatch.
//! - [`event_loop`]: the one task that owns the `Fleet`; zenoh in, effects out.
//! - [`api`]: REST routes, auth, OpenAPI. [`ws`]: the WebSocket. [`error`]: `ApiError`.
//! - [`metrics`]: Prometheus text. [`assets`]: the embedded dashboard.
//!
//! [`start`] binds and spawns everything and returns the bound address; [`run`] waits too.

use std::net::SocketAddr;
use std::sync::Arc;

use proto::FieldInfo;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use zenoh::Session;

pub mod api;
pub mod assets;
pub mod avoidance;
pub mod error;
pub mod event_loop;
pub mod fleet;
pub mod metrics;
pub mod mission;
pub mod mission_api;
pub mod ws;

/// What the coordinator needs.
#[derive(Debug, Clone)]
pub struct CoordinatorConfig {
    /// HTTP listen address (port 0 picks a free one).
    pub http_addr: SocketAddr,
    /// The field goals must lie in.
    pub field: FieldInfo,
    /// Bearer token for write routes and the WebSocket; `None` leaves the API open.
    pub api_token: Option<String>,
    /// The robots' loop period, s.
    pub loop_period_s: f64,
}

impl CoordinatorConfig {
    /// Defaults: the VEX field, 25 ms loops, no token.
    pub fn new(http_addr: SocketAddr) -> Self {
        Self {
            http_addr,
            field: FieldInfo { width_m: 3.66, height_m: 3.66 },
            api_token: None,
            loop_period_s: 0.025,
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
    let mut fleet_config = fleet::FleetConfig::new(config.field, sender);
    fleet_config.loop_period_s = config.loop_period_s;
    let metrics = Arc::new(metrics::Metrics::default());
    let (handle, loop_task) =
        event_loop::start(fleet::Fleet::new(fleet_config), session, metrics, shutdown.clone())
            .await?;
    let listener = tokio::net::TcpListener::bind(config.http_addr).await?;
    let http_addr = listener.local_addr()?;
    let state = api::AppState {
        fleet: handle.clone(),
        api_token: config.api_token.map(Arc::from),
        shutdown: shutdown.clone(),
    };
    let app = api::router(state);
    let tasks = TaskTracker::new();
    tasks.spawn(async move {
        if let Err(error) = loop_task.await {
            tracing::error!(%error, "fleet loop task failed");
        }
    });
    let serve_shutdown = shutdown.clone();
    tasks.spawn(async move {
        let served = axum::serve(listener, app)
            .with_graceful_shutdown(serve_shutdown.cancelled_owned())
            .await;
        if let Err(error) = served {
            tracing::error!(%error, "http server failed");
        }
    });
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
