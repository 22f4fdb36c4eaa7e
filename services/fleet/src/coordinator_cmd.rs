//! `fleet coordinator` (its own process, beside a router or as one) and `fleet demo` (the
//! embedded default: coordinator + simulated fleet in one process, nothing to install).

use std::net::SocketAddr;

use anyhow::Context;
use coordinator::CoordinatorConfig;
use coordinator::rate_limit::{DEFAULT_WRITE_BURST, DEFAULT_WRITES_PER_S, WriteRateLimit};
use proto::FieldInfo;
use sim_agent::fleet::{Sessions, SimFleetConfig};
use transport::SessionOptions;

use crate::net::{
    CloseFirst, DEFAULT_ROUTER_ENDPOINT, SessionArgs, close_sessions, parse_http_addr,
    shutdown_on_signal, shutdown_on_signal_after, unless_shut_down, wind_down,
};
use crate::sim_cmd::parse_robot_count;

/// `--rate-limit-per-s`, `--rate-burst`: the per-client limit of write requests.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct RateLimitArgs {
    /// Write requests (goals, velocities, e-stops) each client address may send per second,
    /// sustained; more get 429 with Retry-After. 0 turns the limit off.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_WRITES_PER_S)]
    rate_limit_per_s: u32,
    /// Write requests each client may send at once after a pause.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_WRITE_BURST)]
    rate_burst: u32,
}

impl RateLimitArgs {
    fn limit(self) -> Option<WriteRateLimit> {
        WriteRateLimit::new(self.rate_limit_per_s, self.rate_burst)
    }
}

/// `fleet coordinator`.
#[derive(Debug, clap::Args)]
pub struct CoordinatorArgs {
    /// HTTP listen address for the API, WebSocket and dashboard: `IP:PORT` or `HOST:PORT`
    /// (a name is resolved at start-up, to an IPv4 address when it has one).
    #[arg(long, default_value = "127.0.0.1:8080", value_parser = parse_http_addr)]
    http: SocketAddr,
    /// Bearer token required on write routes and the WebSocket.
    #[arg(long, env = "FLEET_API_TOKEN", hide_env_values = true)]
    api_token: Option<String>,
    #[command(flatten)]
    rate: RateLimitArgs,
    /// Field width (floor X), m.
    #[arg(long, default_value_t = sim_agent::fleet::VEX_FIELD_M)]
    field_width_m: f64,
    /// Field height (floor Y), m.
    #[arg(long, default_value_t = sim_agent::fleet::VEX_FIELD_M)]
    field_height_m: f64,
    #[command(flatten)]
    session: SessionArgs,
}

/// `fleet demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Number of simulated robots, 1 to 10 000.
    #[arg(long, default_value = "4", value_parser = parse_robot_count, allow_negative_numbers = true)]
    robots: usize,
    /// HTTP listen address of the dashboard and API: `IP:PORT` or `HOST:PORT` (a name is
    /// resolved at start-up, to an IPv4 address when it has one).
    #[arg(long, default_value = "127.0.0.1:8080", value_parser = parse_http_addr)]
    http: SocketAddr,
    /// Bearer token required on write routes and the WebSocket.
    #[arg(long, env = "FLEET_API_TOKEN", hide_env_values = true)]
    api_token: Option<String>,
    #[command(flatten)]
    rate: RateLimitArgs,
    /// Encoder noise of the simulated robots, ticks.
    #[arg(long, default_value_t = 0.0)]
    encoder_noise_ticks: f64,
    /// Zenoh endpoint the embedded router listens on, for outside Zenoh clients (Python,
    /// zenohd); by default a loopback port the OS picks.
    #[arg(long, value_name = "ENDPOINT")]
    zenoh_listen: Option<String>,
}

fn field(width_m: f64, height_m: f64) -> anyhow::Result<FieldInfo> {
    if !(width_m.is_finite() && width_m > 0.0 && height_m.is_finite() && height_m > 0.0) {
        anyhow::bail!("the field must have finite positive extents, got {width_m} × {height_m} m");
    }
    Ok(FieldInfo { width_m, height_m })
}

pub async fn run_coordinator(args: CoordinatorArgs) -> anyhow::Result<()> {
    let config = CoordinatorConfig {
        field: field(args.field_width_m, args.field_height_m)?,
        api_token: args.api_token,
        write_rate_limit: args.rate.limit(),
        ..CoordinatorConfig::new(args.http)
    };
    // Signals are honoured from here on, while the session opens too.
    let shutdown = shutdown_on_signal();
    let options = args.session.options(SessionOptions::router(DEFAULT_ROUTER_ENDPOINT));
    let Some(session) = unless_shut_down(&shutdown, options.open()).await else { return Ok(()) };
    let session = session?;
    let started =
        unless_shut_down(&shutdown, coordinator::start(config, session.clone(), shutdown.clone()))
            .await;
    let result = match started {
        Some(Ok(running)) => {
            wind_down(&shutdown, running.wait()).await;
            Ok(())
        }
        Some(Err(error)) => Err(error),
        None => Ok(()),
    };
    close_sessions([session]).await;
    Ok(result?)
}

pub async fn run_demo(args: DemoArgs) -> anyhow::Result<()> {
    // Everything the arguments decide is checked before anything starts or is printed.
    let fleet = SimFleetConfig {
        sim: sim_agent::SimConfig {
            encoder_noise_ticks: args.encoder_noise_ticks,
            ..Default::default()
        },
        ..SimFleetConfig::new(args.robots)
    };
    fleet.sim.validate().context("--encoder-noise-ticks")?;
    let config = CoordinatorConfig {
        api_token: args.api_token,
        write_rate_limit: args.rate.limit(),
        ..CoordinatorConfig::new(args.http)
    };
    // The coordinator's session is the router, on a loopback port the OS picks; the robots
    // are its clients. Nothing else to install or start.
    let endpoint = match args.zenoh_listen {
        Some(endpoint) => endpoint,
        None => transport::free_loopback_endpoint()?,
    };
    // Signals are honoured from here on: while the sessions open, and while thousands of
    // robots declare themselves. A robot failing stops the fleet through `shutdown`, a
    // child token: `close_first` alone says whether a signal came.
    // The robots' session is closed at a signal before the robots hear of it.
    let close_first = CloseFirst::default();
    let signal = shutdown_on_signal_after(close_first.clone());
    let shutdown = signal.child_token();
    let opened = unless_shut_down(&shutdown, async {
        let router = SessionOptions::router(endpoint.clone())
            .open()
            .await
            .context("starting the embedded router")?;
        let robots = SessionOptions::client(endpoint.clone())
            .open()
            .await
            .context("connecting the simulated robots")?;
        anyhow::Ok((router, robots))
    });
    let Some(sessions) = opened.await else { return Ok(()) };
    let (router, robots) = sessions?;
    close_first.add(robots.clone());
    let started =
        unless_shut_down(&shutdown, coordinator::start(config, router.clone(), shutdown.clone()))
            .await;
    let running = match started {
        Some(Ok(running)) => running,
        Some(Err(error)) => {
            close_sessions([robots, router]).await;
            return Err(error)
                .with_context(|| format!("starting the coordinator on {}", args.http));
        }
        None => {
            close_sessions([robots, router]).await;
            return Ok(());
        }
    };
    say!("fleet demo: {} simulated robots, zenoh router on {endpoint}", args.robots);
    say!("dashboard: http://{}/", running.http_addr);
    say!("API:       http://{}/api/robots   (OpenAPI: /api/openapi.json)", running.http_addr);
    say!("Ctrl-C to stop.");
    // Robots still running or starting at a signal get the grace, then are dropped (which
    // stops their motors).
    let sim = wind_down(
        &shutdown,
        sim_agent::fleet::run(fleet, Sessions::Shared(robots.clone()), shutdown.clone()),
    )
    .await;
    let signalled = close_first.signalled();
    shutdown.cancel();
    wind_down(&shutdown, running.wait()).await;
    close_sessions([robots, router]).await;
    ended_by_itself(sim, signalled)
}

/// The result of a simulated fleet's run: an error counts only when no signal came first
/// (robots cut off by the shutdown report closed sessions, which is not a failure).
pub fn ended_by_itself<T>(
    run: Option<Result<T, sim_agent::fleet::SimFleetError>>,
    signalled: bool,
) -> anyhow::Result<()> {
    match run {
        Some(Err(error)) if signalled => {
            tracing::debug!(%error, "a robot stopped by the shutdown");
            Ok(())
        }
        Some(result) => result.map(drop).map_err(Into::into),
        None => Ok(()),
    }
}
