//! `fleet coordinator` (its own process, beside a router or as one) and `fleet demo` (the
//! embedded default: coordinator + simulated fleet in one process, nothing to install).

use std::net::SocketAddr;

use anyhow::Context;
use coordinator::CoordinatorConfig;
use proto::FieldInfo;
use sim_agent::fleet::{Sessions, SimFleetConfig};
use transport::SessionOptions;

use crate::net::{DEFAULT_ROUTER_ENDPOINT, SessionArgs, shutdown_on_signal};

/// `fleet coordinator`.
#[derive(Debug, clap::Args)]
pub struct CoordinatorArgs {
    /// HTTP listen address for the API, WebSocket and dashboard.
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// Bearer token required on write routes and the WebSocket.
    #[arg(long, env = "FLEET_API_TOKEN", hide_env_values = true)]
    api_token: Option<String>,
    /// Field width (floor X), m.
    #[arg(long, default_value_t = sim_agent::fleet::VEX_FIELD_M)]
    field_width_m: f64,
    /// Field height (floor Y), m.
    #[arg(long, default_value_t = sim_agent::fleet::VEX_FIELD_M)]
    field_height_m: f64,
    /// Record the fleet, the API's write requests and responses, and the goal events into
    /// this MCAP file (finished at Ctrl-C or SIGTERM).
    #[arg(long, value_name = "FILE")]
    record: Option<std::path::PathBuf>,
    #[command(flatten)]
    session: SessionArgs,
}

/// `fleet demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Number of simulated robots.
    #[arg(long, default_value_t = 4)]
    robots: usize,
    /// HTTP listen address of the dashboard and API.
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// Bearer token required on write routes and the WebSocket.
    #[arg(long, env = "FLEET_API_TOKEN", hide_env_values = true)]
    api_token: Option<String>,
    /// Encoder noise of the simulated robots, ticks.
    #[arg(long, default_value_t = 0.0)]
    encoder_noise_ticks: f64,
    /// Zenoh endpoint the embedded router listens on, for outside Zenoh clients (Python,
    /// zenohd); by default a loopback port the OS picks.
    #[arg(long, value_name = "ENDPOINT")]
    zenoh_listen: Option<String>,
    /// The simulated robots publish their raw encoder deltas on `…/ticks` (for `fleet record`).
    #[arg(long)]
    publish_ticks: bool,
}

fn field(width_m: f64, height_m: f64) -> anyhow::Result<FieldInfo> {
    if !(width_m.is_finite() && width_m > 0.0 && height_m.is_finite() && height_m > 0.0) {
        anyhow::bail!("the field must have finite positive extents, got {width_m} × {height_m} m");
    }
    Ok(FieldInfo { width_m, height_m })
}

pub async fn run_coordinator(args: CoordinatorArgs) -> anyhow::Result<()> {
    let options = args.session.options(SessionOptions::router(DEFAULT_ROUTER_ENDPOINT));
    let session = options.open().await?;
    let shutdown = shutdown_on_signal();
    let config = CoordinatorConfig {
        field: field(args.field_width_m, args.field_height_m)?,
        api_token: args.api_token,
        ..CoordinatorConfig::new(args.http)
    };
    let result = match args.record {
        Some(out) => {
            crate::record_cmd::run_recorded_coordinator(config, out, session.clone(), shutdown)
                .await
        }
        None => coordinator::run(config, session.clone(), shutdown).await.map_err(Into::into),
    };
    session.close().await.map_err(|error| anyhow::anyhow!("closing zenoh session: {error}"))?;
    result
}

pub async fn run_demo(args: DemoArgs) -> anyhow::Result<()> {
    // The coordinator's session is the router, on a loopback port the OS picks; the robots
    // are its clients. Nothing else to install or start.
    let endpoint = match args.zenoh_listen {
        Some(endpoint) => endpoint,
        None => transport::free_loopback_endpoint()?,
    };
    let router = SessionOptions::router(endpoint.clone())
        .open()
        .await
        .context("starting the embedded router")?;
    let robots = SessionOptions::client(endpoint.clone())
        .open()
        .await
        .context("connecting the simulated robots")?;
    let shutdown = shutdown_on_signal();
    let config =
        CoordinatorConfig { api_token: args.api_token, ..CoordinatorConfig::new(args.http) };
    let running = coordinator::start(config, router.clone(), shutdown.clone())
        .await
        .with_context(|| format!("starting the coordinator on {}", args.http))?;
    let fleet = SimFleetConfig {
        sim: sim_agent::SimConfig {
            encoder_noise_ticks: args.encoder_noise_ticks,
            ..Default::default()
        },
        publish_ticks: args.publish_ticks,
        ..SimFleetConfig::new(args.robots)
    };
    println!("fleet demo: {} simulated robots, zenoh router on {endpoint}", args.robots);
    println!("dashboard: http://{}/", running.http_addr);
    println!("API:       http://{}/api/robots   (OpenAPI: /api/openapi.json)", running.http_addr);
    println!("Ctrl-C to stop.");
    let sim =
        sim_agent::fleet::run(fleet, Sessions::Shared(robots.clone()), shutdown.clone()).await;
    shutdown.cancel();
    running.wait().await;
    for session in [robots, router] {
        session.close().await.map_err(|error| anyhow::anyhow!("closing zenoh session: {error}"))?;
    }
    sim?;
    Ok(())
}
