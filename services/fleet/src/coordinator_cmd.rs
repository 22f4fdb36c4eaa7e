//! `fleet coordinator` (its own process, beside a router or as one) and `fleet demo` (the
//! embedded default: coordinator + simulated fleet in one process, nothing to install).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use coordinator::CoordinatorConfig;
use proto::FieldInfo;
use sim_agent::fleet::{Sessions, SimFleetConfig};
use transport::{Mode, Overrides, SessionOptions, ZenohConfigFile};

use crate::net::{DEFAULT_ROUTER_ENDPOINT, SessionArgs, load_zenoh_config, shutdown_on_signal};

/// `--allow-origin`: an origin, checked and normalized.
fn origin_arg(origin: &str) -> Result<String, String> {
    coordinator::api::normalize_origin(origin)
}

/// `fleet coordinator`.
#[derive(Debug, clap::Args)]
pub struct CoordinatorArgs {
    /// HTTP listen address for the API, WebSocket and dashboard.
    #[arg(long, default_value = "127.0.0.1:8080")]
    http: SocketAddr,
    /// Bearer token required on write routes and the WebSocket.
    #[arg(long, env = "FLEET_API_TOKEN", hide_env_values = true)]
    api_token: Option<String>,
    /// Another origin whose pages may write and open the WebSocket, e.g.
    /// `https://ops.example:8443` (repeatable); the coordinator's own origin always may.
    #[arg(long = "allow-origin", value_name = "ORIGIN", value_parser = origin_arg)]
    allowed_origins: Vec<String>,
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
    /// Another origin whose pages may write and open the WebSocket (repeatable).
    #[arg(long = "allow-origin", value_name = "ORIGIN", value_parser = origin_arg)]
    allowed_origins: Vec<String>,
    /// Encoder noise of the simulated robots, ticks.
    #[arg(long, default_value_t = 0.0)]
    encoder_noise_ticks: f64,
    /// Zenoh endpoint the embedded router listens on, for outside Zenoh clients (Python,
    /// zenohd); by default a loopback port the OS picks.
    #[arg(long, value_name = "ENDPOINT")]
    zenoh_listen: Option<String>,
    /// A standard zenoh JSON5 configuration for the demo's zenoh session (the embedded
    /// router, which the simulated robots then share); `--zenoh-listen` overrides its
    /// listen endpoints.
    #[arg(long, value_name = "FILE", conflicts_with = "secure")]
    zenoh_config: Option<PathBuf>,
    /// Run the secure profile (`fleet secure init`, written to a temporary directory): a TLS
    /// router with client certificates, passwords and access control, the coordinator and
    /// each robot on its own credentials.
    #[arg(long, conflicts_with = "zenoh_listen")]
    secure: bool,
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
    let options = args.session.options(SessionOptions::router(DEFAULT_ROUTER_ENDPOINT))?;
    let session = options.open().await?;
    let shutdown = shutdown_on_signal();
    let config = CoordinatorConfig {
        field: field(args.field_width_m, args.field_height_m)?,
        api_token: args.api_token,
        allowed_origins: args.allowed_origins,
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

/// The demo's square field: the VEX field, or a larger one when the robots would not fit on
/// it with clearance between their footprints.
fn demo_field_m(args: &DemoArgs) -> f64 {
    let footprint_radius_m = proto::RobotConfig::default().footprint_radius_m;
    sim_agent::fleet::VEX_FIELD_M.max(sim_agent::fitting_field_m(args.robots, footprint_radius_m))
}

fn demo_fleet(args: &DemoArgs) -> SimFleetConfig {
    let side_m = demo_field_m(args);
    SimFleetConfig {
        sim: sim_agent::SimConfig {
            encoder_noise_ticks: args.encoder_noise_ticks,
            ..Default::default()
        },
        field_width_m: side_m,
        field_height_m: side_m,
        publish_ticks: args.publish_ticks,
        ..SimFleetConfig::new(args.robots)
    }
}

fn demo_coordinator(args: &DemoArgs) -> CoordinatorConfig {
    let side_m = demo_field_m(args);
    CoordinatorConfig {
        api_token: args.api_token.clone(),
        allowed_origins: args.allowed_origins.clone(),
        field: FieldInfo { width_m: side_m, height_m: side_m },
        ..CoordinatorConfig::new(args.http)
    }
}

fn print_field(args: &DemoArgs) {
    let side_m = demo_field_m(args);
    if side_m > sim_agent::fleet::VEX_FIELD_M {
        println!("field:     {side_m:.2} m square, to fit {} robots with clearance", args.robots);
    }
}

fn print_urls(http_addr: SocketAddr) {
    println!("dashboard: http://{http_addr}/");
    println!("API:       http://{http_addr}/api/robots   (OpenAPI: /api/openapi.json)");
    println!("Ctrl-C to stop.");
}

async fn close_all(sessions: impl IntoIterator<Item = zenoh::Session>) -> anyhow::Result<()> {
    for session in sessions {
        session.close().await.map_err(|error| anyhow::anyhow!("closing zenoh session: {error}"))?;
    }
    Ok(())
}

pub async fn run_demo(args: DemoArgs) -> anyhow::Result<()> {
    if args.secure {
        return run_secure_demo(args).await;
    }
    if let Some(file) = load_zenoh_config(args.zenoh_config.as_deref())? {
        return run_demo_with_file(args, file).await;
    }
    // The coordinator's session is the router, on a loopback port the OS picks; the robots
    // are its clients. Nothing else to install or start.
    let endpoint = match &args.zenoh_listen {
        Some(endpoint) => endpoint.clone(),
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
    let banner =
        format!("fleet demo: {} simulated robots, zenoh router on {endpoint}", args.robots);
    let served = serve_demo(&args, &router, &robots, &banner).await;
    close_all([robots, router]).await?;
    served
}

/// The coordinator on `coordinator` and the simulated fleet on `robots`, until Ctrl-C.
async fn serve_demo(
    args: &DemoArgs,
    coordinator: &zenoh::Session,
    robots: &zenoh::Session,
    banner: &str,
) -> anyhow::Result<()> {
    let shutdown = shutdown_on_signal();
    let running = coordinator::start(demo_coordinator(args), coordinator.clone(), shutdown.clone())
        .await
        .with_context(|| format!("starting the coordinator on {}", args.http))?;
    println!("{banner}");
    print_field(args);
    print_urls(running.http_addr);
    let sim =
        sim_agent::fleet::run(demo_fleet(args), Sessions::Shared(robots.clone()), shutdown.clone())
            .await;
    shutdown.cancel();
    running.wait().await;
    sim?;
    Ok(())
}

/// `fleet demo --zenoh-config FILE`: the file configures the demo's one session, a router
/// (the mode is forced), listening where `--zenoh-listen`, else the file, else a free
/// loopback port says; the coordinator and the simulated robots share it.
async fn run_demo_with_file(args: DemoArgs, file: ZenohConfigFile) -> anyhow::Result<()> {
    let path = file.path().display().to_string();
    let options = SessionOptions {
        overrides: Overrides {
            mode: Some(Mode::Router),
            listen: args.zenoh_listen.clone().map(|endpoint| vec![endpoint]),
            ..Overrides::default()
        },
        ..SessionOptions::router(transport::free_loopback_endpoint()?).with_zenoh_config(Some(file))
    };
    let listen = options.to_config()?.get_json("listen/endpoints").unwrap_or_default();
    let router = options
        .open()
        .await
        .with_context(|| format!("starting the embedded router from {path}"))?;
    let banner =
        format!("fleet demo: {} simulated robots, zenoh router on {listen} ({path})", args.robots);
    let served = serve_demo(&args, &router, &router, &banner).await;
    close_all([router]).await?;
    served
}

/// `fleet demo --secure`: `fleet secure init` into a temporary directory, then the router,
/// the coordinator and every robot each on its own session with its own files, as separate
/// machines would run them.
async fn run_secure_demo(args: DemoArgs) -> anyhow::Result<()> {
    let dir = tempfile::Builder::new().prefix("fleet-demo-secure-").tempdir()?;
    let port = transport::free_loopback_endpoint()?
        .rsplit(':')
        .next()
        .and_then(|port| port.parse::<u16>().ok())
        .context("a free loopback port")?;
    let fleet = demo_fleet(&args);
    let spec = secure::ProfileSpec {
        router_hosts: vec!["127.0.0.1".to_owned()],
        port,
        listen: Some(secure::tls_endpoint("127.0.0.1", port)),
        ..secure::ProfileSpec::new(dir.path(), fleet.robot_ids.clone())
    };
    let profile = secure::init(&spec, secure::OffsetDateTime::now_utc())
        .context("writing the secure profile")?;
    let open = |path: PathBuf, what: String| async move {
        let file = ZenohConfigFile::load(&path)?;
        SessionOptions::default()
            .with_zenoh_config(Some(file))
            .open()
            .await
            .with_context(|| format!("opening {what}'s session from {}", path.display()))
    };
    let router = open(profile.router.clone(), "the router".into()).await?;
    let coordinator_session = open(profile.coordinator.clone(), "the coordinator".into()).await?;
    let shutdown = shutdown_on_signal();
    let running =
        coordinator::start(demo_coordinator(&args), coordinator_session.clone(), shutdown.clone())
            .await
            .with_context(|| format!("starting the coordinator on {}", args.http))?;
    // Every robot its own session from its own file, as separate machines would; their
    // bodies still share one simulated world.
    let mut robot_sessions = std::collections::BTreeMap::new();
    for (robot_id, path) in &profile.robots {
        let file = ZenohConfigFile::load(path)
            .with_context(|| format!("robot {robot_id}'s config {}", path.display()))?;
        robot_sessions
            .insert(robot_id.clone(), SessionOptions::default().with_zenoh_config(Some(file)));
    }
    println!(
        "fleet demo --secure: {} simulated robots, TLS router on {} (profile in {})",
        args.robots,
        profile.listen_endpoint,
        profile.dir.display()
    );
    println!("observer (read-only) config: {} (deleted on exit)", profile.observer.display());
    print_field(&args);
    print_urls(running.http_addr);
    let sim = sim_agent::fleet::run(
        fleet,
        Sessions::Individual(std::sync::Arc::new(robot_sessions)),
        shutdown.clone(),
    )
    .await;
    shutdown.cancel();
    running.wait().await;
    close_all([coordinator_session, router]).await?;
    drop(dir);
    sim?;
    Ok(())
}
