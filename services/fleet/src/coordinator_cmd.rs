//! `fleet coordinator` (its own process, beside a router or as one) and `fleet demo` (the
//! embedded default: coordinator + simulated fleet in one process, nothing to install).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use coordinator::rate_limit::{DEFAULT_WRITE_BURST, DEFAULT_WRITES_PER_S, WriteRateLimit};
use coordinator::{CoordinatorConfig, StateConfig};
use sim_agent::fleet::{Placement, Sessions, SimFleetConfig};
use tokio_util::sync::CancellationToken;
use transport::{Mode, Overrides, SessionOptions, ZenohConfigFile};

use crate::net::{
    CloseFirst, DEFAULT_ROUTER_ENDPOINT, SessionArgs, close_sessions, load_zenoh_config,
    parse_http_addr, shutdown_on_signal, shutdown_on_signal_after, unless_shut_down, wind_down,
};
use crate::sim_cmd::parse_robot_count;

/// `--allow-origin`: an origin, checked and normalized.
fn origin_arg(origin: &str) -> Result<String, String> {
    coordinator::api::normalize_origin(origin)
}

/// `--rate-limit-per-s`, `--rate-burst`: the per-client limit of write requests.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct RateLimitArgs {
    /// Write requests (goals, velocities, e-stops, missions, pose resets, parking releases,
    /// and WebSocket `velocity` messages) each client address may send per second,
    /// sustained; more get 429 with Retry-After. 0 turns the limit off.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_WRITES_PER_S, allow_negative_numbers = true)]
    rate_limit_per_s: u32,
    /// Write requests each client may send at once after a pause.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_WRITE_BURST, allow_negative_numbers = true)]
    rate_burst: u32,
}

impl RateLimitArgs {
    fn limit(self) -> Option<WriteRateLimit> {
        WriteRateLimit::new(self.rate_limit_per_s, self.rate_burst)
    }
}

/// What the coordinator does with idle and offline robots, and its HTTP limits
/// (`fleet coordinator`, `fleet demo`).
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct FleetPolicyArgs {
    /// Seconds an offline robot stays in the fleet view (an obstacle to the others) after it
    /// was last seen; then it leaves the view, unless a paused mission holds it.
    /// `DELETE /api/robots/{id}` removes one at once; 0 keeps offline robots until then.
    #[arg(long, value_name = "S", default_value_t = 60)]
    offline_expiry_s: u64,
    /// Idle robots the coordinator never drove stay where they are: they never make way,
    /// and a goal or waypoint on one is refused (409 `target_occupied`). By default they park
    /// where they stand and make way like robots whose goal ended.
    #[arg(long)]
    idle_robots_stay: bool,
    /// Seconds an HTTP client may take to send a request's headers before its connection is
    /// closed.
    #[arg(long, value_name = "S", default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=3600))]
    header_read_timeout_s: u64,
    /// Most HTTP connections (WebSockets included) open at once from one client address;
    /// more are closed at once.
    #[arg(long, value_name = "N", default_value_t = 256, value_parser = clap::value_parser!(u64).range(1..=65_536))]
    max_connections_per_client: u64,
}

impl FleetPolicyArgs {
    /// `config` with these settings.
    fn apply(self, config: CoordinatorConfig) -> CoordinatorConfig {
        CoordinatorConfig {
            offline_expiry_ms: (self.offline_expiry_s > 0)
                .then(|| self.offline_expiry_s.saturating_mul(1000)),
            park_idle_robots: !self.idle_robots_stay,
            http_limits: coordinator::http::HttpLimits {
                header_read_timeout: std::time::Duration::from_secs(self.header_read_timeout_s),
                max_connections_per_client: usize::try_from(self.max_connections_per_client)
                    .unwrap_or(usize::MAX),
            },
            ..config
        }
    }
}

/// Where the coordinator keeps the fleet's durable state (`fleet coordinator`, `fleet demo`).
#[derive(Debug, Clone, clap::Args)]
pub struct StateArgs {
    /// Directory of the durable fleet state (one SQLite file, created if needed): queued,
    /// running and ended missions, goals, parked spots and e-stops survive a restart or a
    /// crash. `fleet coordinator` defaults to `$STATE_DIRECTORY`, else
    /// `$XDG_STATE_HOME/xdrive-fleet`, else `~/.local/state/xdrive-fleet`; `fleet demo` to a
    /// temporary directory.
    #[arg(long, value_name = "DIR", env = "FLEET_STATE_DIR")]
    state_dir: Option<PathBuf>,
    /// Keep the fleet state in memory only: a restart forgets every goal and mission, and a
    /// shutdown ends them (`aborted`, reason `shutdown`).
    #[arg(long, conflicts_with = "state_dir")]
    no_state: bool,
    /// A PostgreSQL database shared with a standby, `postgres://user@host:port/db` (failover):
    /// coordinators on the same URL are a leader and its standby. This one leads while it
    /// holds the database's lease; a standby serves reads, refuses writes (503 `not_leader`)
    /// and takes over within about 1.2 s of the leader's death.
    #[arg(long, value_name = "URL", env = "FLEET_STATE_URL", conflicts_with_all = ["state_dir", "no_state"])]
    state_url: Option<String>,
}

impl StateArgs {
    /// The state of `fleet coordinator`: `--state-dir`, else the user's state directory.
    fn coordinator_state(&self) -> anyhow::Result<StateConfig> {
        if self.no_state {
            return Ok(StateConfig::Memory);
        }
        if let Some(url) = &self.state_url {
            return Ok(StateConfig::Url(url.clone()));
        }
        if let Some(dir) = &self.state_dir {
            return Ok(StateConfig::Dir(dir.clone()));
        }
        let var = |name: &str| std::env::var_os(name).filter(|value| !value.is_empty());
        let dir = var("STATE_DIRECTORY")
            .map(PathBuf::from)
            .or_else(|| var("XDG_STATE_HOME").map(|dir| PathBuf::from(dir).join("xdrive-fleet")))
            .or_else(|| {
                var("HOME").map(|home| PathBuf::from(home).join(".local/state/xdrive-fleet"))
            })
            .context("no state directory: give --state-dir DIR (or --no-state)")?;
        Ok(StateConfig::Dir(dir))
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
    /// Another origin whose pages may write and open the WebSocket, e.g.
    /// `https://ops.example:8443` (repeatable); the coordinator's own origin always may.
    #[arg(long = "allow-origin", value_name = "ORIGIN", value_parser = origin_arg)]
    allowed_origins: Vec<String>,
    #[command(flatten)]
    rate: RateLimitArgs,
    #[command(flatten)]
    policy: FleetPolicyArgs,
    #[command(flatten)]
    state: StateArgs,
    #[command(flatten)]
    site: crate::site_args::SiteArgs,
    /// Record the fleet, the API's write requests and responses, and the goal events into
    /// this MCAP file (finished at Ctrl-C or SIGTERM).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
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
    /// Another origin whose pages may write and open the WebSocket (repeatable).
    #[arg(long = "allow-origin", value_name = "ORIGIN", value_parser = origin_arg)]
    allowed_origins: Vec<String>,
    #[command(flatten)]
    rate: RateLimitArgs,
    #[command(flatten)]
    policy: FleetPolicyArgs,
    #[command(flatten)]
    state: StateArgs,
    /// Encoder noise of the simulated robots, ticks.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    encoder_noise_ticks: f64,
    /// `sim`, or `serial-sim`: every robot through an emulated motor controller on a
    /// pseudo-terminal and the real serial stack (as a robot on real hardware).
    #[arg(long, value_enum, default_value = "sim")]
    hardware: crate::sim_cmd::SimLinkArg,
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
    /// Where the demo's robots drive: a site file or a Nav2 map YAML (`--site`), or an
    /// empty field (`--field-width-m`, `--field-height-m`); by default the VEX field, or a
    /// larger empty square when the robots need one.
    #[command(flatten)]
    site: crate::site_args::SiteArgs,
}

pub async fn run_coordinator(args: CoordinatorArgs) -> anyhow::Result<()> {
    let config = args.policy.apply(CoordinatorConfig {
        site: args.site.load()?,
        api_token: args.api_token,
        allowed_origins: args.allowed_origins,
        write_rate_limit: args.rate.limit(),
        state: args.state.coordinator_state()?,
        ..CoordinatorConfig::new(args.http)
    });
    match &config.state {
        StateConfig::Dir(dir) => {
            say!("fleet state: {}", dir.join(coordinator::store::STATE_FILE).display());
        }
        StateConfig::Url(url) => say!(
            "fleet state: {} (shared: leads while it holds the lease, else stands by)",
            coordinator::postgres::describe_url(url)
        ),
        StateConfig::Memory => {}
    }
    let options = args.session.options(SessionOptions::router(DEFAULT_ROUTER_ENDPOINT))?;
    args.session.check_credentials(&options, &[secure::Role::Coordinator])?;
    // Signals are honoured from here on, while the session opens (or, as a client, waits for
    // its router).
    let shutdown = shutdown_on_signal();
    let Some(session) = args.session.open(&options, &shutdown).await? else { return Ok(()) };
    let result = match args.record {
        Some(out) => {
            crate::record_cmd::run_recorded_coordinator(config, out, session.clone(), shutdown)
                .await
        }
        None => {
            let started = unless_shut_down(
                &shutdown,
                coordinator::start(config, session.clone(), shutdown.clone()),
            )
            .await;
            match started {
                Some(Ok(running)) => {
                    wind_down(&shutdown, running.wait()).await;
                    Ok(())
                }
                Some(Err(error)) => Err(anyhow::Error::from(error))
                    .with_context(|| format!("starting the coordinator on {}", args.http)),
                None => Ok(()),
            }
        }
    };
    close_sessions([session]).await;
    result
}

/// The demo's square field: the VEX field, or a larger one when the robots would not each
/// have a cell of `sim_agent::SPREAD_CELL_M` on it (they start spread out, one in the middle of
/// each cell, so that goals between them have room).
fn demo_field_m(args: &DemoArgs) -> f64 {
    let footprint_radius_m = proto::RobotConfig::default().footprint_radius_m;
    sim_agent::fleet::VEX_FIELD_M.max(sim_agent::spread_field_m(args.robots, footprint_radius_m))
}

/// The demo's site: `--site`, else the square of [`demo_field_m`].
fn demo_site(args: &DemoArgs) -> anyhow::Result<Arc<site::Site>> {
    args.site.load_or(|| {
        let side_m = demo_field_m(args);
        crate::site_args::rectangle(side_m, side_m)
    })
}

fn demo_fleet(args: &DemoArgs, site: &Arc<site::Site>) -> SimFleetConfig {
    SimFleetConfig {
        sim: sim_agent::SimConfig {
            encoder_noise_ticks: args.encoder_noise_ticks,
            ..Default::default()
        },
        site: Arc::clone(site),
        publish_ticks: args.publish_ticks,
        placement: Placement::Spread,
        link: args.hardware.into(),
        ..SimFleetConfig::new(args.robots)
    }
}

fn demo_coordinator(args: &DemoArgs, site: &Arc<site::Site>) -> CoordinatorConfig {
    args.policy.apply(CoordinatorConfig {
        api_token: args.api_token.clone(),
        allowed_origins: args.allowed_origins.clone(),
        write_rate_limit: args.rate.limit(),
        site: Arc::clone(site),
        ..CoordinatorConfig::new(args.http)
    })
}

pub async fn run_demo(args: DemoArgs) -> anyhow::Result<()> {
    // Everything the arguments decide is checked before anything starts or is printed.
    let site = demo_site(&args)?;
    let fleet = demo_fleet(&args, &site);
    fleet.sim.validate().context("--encoder-noise-ticks")?;
    fleet.start_poses().with_context(|| format!("placing {} robots on the site", args.robots))?;
    if args.secure {
        return run_secure_demo(args, fleet).await;
    }
    if let Some(file) = load_zenoh_config(args.zenoh_config.as_deref())? {
        return run_demo_with_file(args, fleet, file).await;
    }
    // The coordinator's session is the router, on a loopback port the OS picks; the robots
    // are its clients. Nothing else to install or start.
    let endpoint = match &args.zenoh_listen {
        Some(endpoint) => endpoint.clone(),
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
    let banner =
        format!("fleet demo: {} simulated robots, zenoh router on {endpoint}", args.robots);
    let demo = Demo { args: &args, shutdown: &shutdown, close_first: &close_first };
    let served = demo.serve(&router, fleet, Sessions::Shared(robots.clone()), &banner).await;
    close_sessions([robots, router]).await;
    served
}

/// One run of the demo: its arguments and how it stops.
struct Demo<'a> {
    args: &'a DemoArgs,
    shutdown: &'a CancellationToken,
    close_first: &'a CloseFirst,
}

impl Demo<'_> {
    /// The coordinator on `coordinator` and the simulated `fleet` on `robots`, until a signal.
    async fn serve(
        &self,
        coordinator: &zenoh::Session,
        fleet: SimFleetConfig,
        robots: Sessions,
        banner: &str,
    ) -> anyhow::Result<()> {
        let (args, shutdown) = (self.args, self.shutdown);
        // Without `--state-dir`, a temporary state directory, gone when the demo stops.
        let shared = args.state.state_url.is_some();
        let temporary = match (&args.state.state_dir, args.state.no_state || shared) {
            (None, false) => Some(tempfile::Builder::new().prefix("fleet-demo-state-").tempdir()?),
            _ => None,
        };
        let state = match (&temporary, &args.state.state_dir, &args.state.state_url) {
            (Some(dir), _, _) => StateConfig::Dir(dir.path().to_owned()),
            (None, Some(dir), _) => StateConfig::Dir(dir.clone()),
            (None, None, Some(url)) => StateConfig::Url(url.clone()),
            (None, None, None) => StateConfig::Memory,
        };
        let config =
            CoordinatorConfig { state: state.clone(), ..demo_coordinator(args, &fleet.site) };
        let started = unless_shut_down(
            shutdown,
            coordinator::start(config, coordinator.clone(), shutdown.clone()),
        )
        .await;
        let running = match started {
            Some(Ok(running)) => running,
            Some(Err(error)) => {
                return Err(error)
                    .with_context(|| format!("starting the coordinator on {}", args.http));
            }
            None => return Ok(()),
        };
        say!("{banner}");
        if args.hardware == crate::sim_cmd::SimLinkArg::SerialSim {
            say!(
                "hardware:  serial-sim: each robot drives an emulated motor controller on a pseudo-terminal (the xdrive link)"
            );
        }
        let site = &fleet.site;
        if args.site.given() {
            say!(
                "site:      {} ({:.2} × {:.2} m; obstacles: {}, keepout zones: {}, speed zones: {}{})",
                site.name(),
                site.width_m(),
                site.height_m(),
                site.obstacles().len(),
                site.keepout().len(),
                site.speed_zones().len(),
                if site.grid().is_some() { "; a map" } else { "" }
            );
        } else if site.width_m() > sim_agent::fleet::VEX_FIELD_M {
            say!(
                "field:     {:.2} m square, to fit {} robots with clearance",
                site.width_m(),
                args.robots
            );
        }
        match (&state, &temporary) {
            (StateConfig::Dir(dir), Some(_)) => say!(
                "state:     {} (temporary, deleted at exit; --state-dir DIR keeps it)",
                dir.display()
            ),
            (StateConfig::Dir(dir), None) => say!("state:     {}", dir.display()),
            (StateConfig::Url(url), _) => {
                say!("state:     {} (shared)", coordinator::postgres::describe_url(url));
            }
            (StateConfig::Memory, _) => say!("state:     in memory (--no-state)"),
        }
        say!("dashboard: http://{}/", running.http_addr);
        say!("API:       http://{}/api/robots   (OpenAPI: /api/openapi.json)", running.http_addr);
        say!("Ctrl-C to stop.");
        // Robots still running or starting at a signal get the grace, then are dropped (which
        // stops their motors).
        let sim = wind_down(shutdown, sim_agent::fleet::run(fleet, robots, shutdown.clone())).await;
        let signalled = self.close_first.signalled();
        shutdown.cancel();
        wind_down(shutdown, running.wait()).await;
        ended_by_itself(sim, signalled)
    }
}

/// `fleet demo --zenoh-config FILE`: the file configures the demo's one session, a router
/// (the mode is forced), listening where `--zenoh-listen`, else the file, else a free
/// loopback port says; the coordinator and the simulated robots share it.
async fn run_demo_with_file(
    args: DemoArgs,
    fleet: SimFleetConfig,
    file: ZenohConfigFile,
) -> anyhow::Result<()> {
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
    let close_first = CloseFirst::default();
    let shutdown = shutdown_on_signal_after(close_first.clone()).child_token();
    let Some(router) = unless_shut_down(&shutdown, options.open()).await else { return Ok(()) };
    let router = router.with_context(|| format!("starting the embedded router from {path}"))?;
    let banner =
        format!("fleet demo: {} simulated robots, zenoh router on {listen} ({path})", args.robots);
    let demo = Demo { args: &args, shutdown: &shutdown, close_first: &close_first };
    let served = demo.serve(&router, fleet, Sessions::Shared(router.clone()), &banner).await;
    close_sessions([router]).await;
    served
}

/// `fleet demo --secure`: `fleet secure init` into a temporary directory, then the router,
/// the coordinator and every robot each on its own session with its own files, as separate
/// machines would run them (their bodies still share one simulated world).
async fn run_secure_demo(args: DemoArgs, fleet: SimFleetConfig) -> anyhow::Result<()> {
    let dir = tempfile::Builder::new().prefix("fleet-demo-secure-").tempdir()?;
    let port = transport::free_loopback_endpoint()?
        .rsplit(':')
        .next()
        .and_then(|port| port.parse::<u16>().ok())
        .context("a free loopback port")?;
    let spec = secure::ProfileSpec {
        router_hosts: vec!["127.0.0.1".to_owned()],
        port,
        listen: Some(secure::tls_endpoint("127.0.0.1", port)),
        ..secure::ProfileSpec::new(dir.path(), fleet.robot_ids.clone())
    };
    let profile = secure::init(&spec, secure::OffsetDateTime::now_utc())
        .context("writing the secure profile")?;
    let load = |path: &PathBuf, what: &str| {
        ZenohConfigFile::load(path)
            .map(|file| SessionOptions::default().with_zenoh_config(Some(file)))
            .with_context(|| format!("{what}'s config {}", path.display()))
    };
    let mut robot_sessions = std::collections::BTreeMap::new();
    for (robot_id, path) in &profile.robots {
        robot_sessions.insert(robot_id.clone(), load(path, &format!("robot {robot_id}"))?);
    }
    let router_options = load(&profile.router, "the router")?;
    let coordinator_options = load(&profile.coordinator, "the coordinator")?;
    let close_first = CloseFirst::default();
    let shutdown = shutdown_on_signal_after(close_first.clone()).child_token();
    let opened = unless_shut_down(&shutdown, async {
        let router = router_options.open().await.context("opening the router's session")?;
        let coordinator =
            coordinator_options.open().await.context("opening the coordinator's session")?;
        anyhow::Ok((router, coordinator))
    });
    let Some(sessions) = opened.await else { return Ok(()) };
    let (router, coordinator) = sessions?;
    let banner = format!(
        "fleet demo --secure: {} simulated robots, TLS router on {} (profile in {})\n\
         observer (read-only) config: {} (deleted on exit)",
        args.robots,
        profile.listen_endpoint,
        profile.dir.display(),
        profile.observer.display()
    );
    let demo = Demo { args: &args, shutdown: &shutdown, close_first: &close_first };
    let robots = Sessions::Individual(std::sync::Arc::new(robot_sessions));
    let served = demo.serve(&coordinator, fleet, robots, &banner).await;
    close_sessions([coordinator, router]).await;
    drop(dir);
    served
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
