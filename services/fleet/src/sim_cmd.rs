//! `fleet robot` and `fleet sim`: robot services over simulated hardware.

use anyhow::Context;
use proto::RobotId;
use sim_agent::fleet::{Sessions, SimFleetConfig};
use transport::SessionOptions;

use crate::DriveArgs;
use crate::coordinator_cmd::ended_by_itself;
use crate::net::{
    CloseFirst, DEFAULT_ROUTER_ENDPOINT, SessionArgs, close_sessions, shutdown_on_signal,
    shutdown_on_signal_after, wind_down,
};

/// Most simulated robots one process runs (`--robots` of `fleet sim` and `fleet demo`).
pub const MAX_ROBOTS: usize = 10_000;

/// `--robots`: a count in `1..=MAX_ROBOTS`, with a clear error otherwise.
pub fn parse_robot_count(text: &str) -> Result<usize, String> {
    let count: u64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a whole number of robots (1 to {MAX_ROBOTS})"))?;
    match usize::try_from(count) {
        Ok(count) if (1..=MAX_ROBOTS).contains(&count) => Ok(count),
        _ => Err(format!("{count} robots: one process runs 1 to {MAX_ROBOTS}")),
    }
}

/// Where one simulated robot starts, and its seed (`fleet robot`, `fleet device-sim`).
#[derive(Debug, Clone, clap::Args)]
pub struct StartArgs {
    /// Start pose X, m.
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    x_m: f64,
    /// Start pose Y, m.
    #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
    y_m: f64,
    /// Start heading, rad.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    heading_rad: f64,
    /// Simulator seed.
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub seed: u64,
}

impl StartArgs {
    /// The start pose.
    pub fn pose(&self) -> drive::Pose2 {
        drive::Pose2::new(self.x_m, self.y_m, self.heading_rad)
    }
}

/// `fleet robot`: one robot service.
#[derive(Debug, clap::Args)]
pub struct RobotArgs {
    /// The robot's id (its key space `fleet/v1/robots/{id}/…`).
    #[arg(long, default_value = "r0")]
    id: String,
    /// Hardware behind the loop: `sim` (the simulated agent), or `serial:PATH`, a motor
    /// controller speaking the xdrive link (docs/serial-link.md) on a serial port, e.g.
    /// `serial:/dev/ttyACM0`.
    #[arg(long, default_value = "sim", value_parser = parse_hardware)]
    hardware: HardwareArg,
    /// (with --hardware serial:…) Baud rate, 8N1.
    #[arg(long, default_value_t = robot::serial::DEFAULT_BAUD)]
    baud: u32,
    /// (with --hardware serial:…) How long to wait for the controller's hello at start, ms.
    #[arg(long, default_value_t = 2000)]
    handshake_timeout_ms: u64,
    #[command(flatten)]
    start: StartArgs,
    /// Publish each loop's raw encoder deltas on `…/ticks` (for `fleet record` and
    /// `fleet replay --mcap`).
    #[arg(long)]
    publish_ticks: bool,
    #[command(flatten)]
    drive: DriveArgs,
    #[command(flatten)]
    session: SessionArgs,
}

#[derive(Debug, Clone, PartialEq)]
enum HardwareArg {
    /// The simulated agent (motors, traction-limited slip, quantized encoders).
    Sim,
    /// A motor controller on a serial port.
    Serial(std::path::PathBuf),
}

/// `--hardware`: `sim` or `serial:PATH`.
fn parse_hardware(text: &str) -> Result<HardwareArg, String> {
    match text.split_once(':') {
        None if text == "sim" => Ok(HardwareArg::Sim),
        Some(("serial", path)) if !path.is_empty() => Ok(HardwareArg::Serial(path.into())),
        Some(("serial", _)) => Err("serial needs the port: `serial:/dev/ttyACM0`".into()),
        _ => Err(format!("`{text}`: use `sim` or `serial:PATH` (e.g. `serial:/dev/ttyACM0`)")),
    }
}

/// `--hardware` of `fleet sim` and `fleet demo`: what stands between each simulated robot's
/// loop and its body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum SimLinkArg {
    /// The loop drives its simulated body directly.
    #[default]
    Sim,
    /// Through the serial stack, as a real robot: each robot's emulated motor controller
    /// sits behind a pseudo-terminal (as `fleet device-sim`), and its loop speaks the xdrive
    /// link to it (as `fleet robot --hardware serial:PATH`).
    SerialSim,
}

impl From<SimLinkArg> for sim_agent::fleet::RobotLink {
    fn from(arg: SimLinkArg) -> Self {
        match arg {
            SimLinkArg::Sim => sim_agent::fleet::RobotLink::Direct,
            SimLinkArg::SerialSim => sim_agent::fleet::RobotLink::EmulatedSerial,
        }
    }
}

/// `fleet sim`: N simulated robots in one process.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Number of robots (ids r0, r1, …), 1 to 10 000, unless `--ids` is given.
    #[arg(long, default_value = "4", value_parser = parse_robot_count, allow_negative_numbers = true)]
    robots: usize,
    /// Comma-separated robot ids (overrides `--robots`).
    #[arg(long, value_delimiter = ',')]
    ids: Vec<String>,
    /// One zenoh session per robot instead of one shared session.
    #[arg(long)]
    session_per_robot: bool,
    /// Where the robots drive (`--site FILE`, or an empty `--field-width-m` ×
    /// `--field-height-m` field; the VEX field by default): its wall and obstacles are solid,
    /// and the robots start in its free space.
    #[command(flatten)]
    site: crate::site_args::SiteArgs,
    /// Simulator seed (robot i uses seed + i).
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    seed: u64,
    /// Encoder noise, ticks (Gaussian sigma per read).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    encoder_noise_ticks: f64,
    /// Publish every pose as a zenoh express message (lowest latency, one TX wakeup per
    /// message); by default the fleet's samples are batched.
    #[arg(long)]
    express: bool,
    /// Every robot publishes its raw encoder deltas on `…/ticks` (for `fleet record`).
    #[arg(long)]
    publish_ticks: bool,
    /// `sim`, or `serial-sim`: every robot through an emulated motor controller on a
    /// pseudo-terminal and the real serial stack.
    #[arg(long, value_enum, default_value = "sim")]
    hardware: SimLinkArg,
    #[command(flatten)]
    drive: DriveArgs,
    #[command(flatten)]
    session: SessionArgs,
}

fn default_client() -> SessionOptions {
    SessionOptions::client(DEFAULT_ROUTER_ENDPOINT)
}

/// A simulated robot's hardware: `robot` (validated) over `sim`, starting at `start`.
fn sim_hardware(
    robot: &proto::RobotConfig,
    sim: sim_agent::SimConfig,
    start: drive::Pose2,
) -> anyhow::Result<sim_agent::SimHardware> {
    let drive = robot::drive_config(robot).context("invalid robot configuration")?;
    Ok(sim_agent::SimHardware::new(drive, sim, start)?)
}

pub async fn run_robot(args: RobotArgs) -> anyhow::Result<()> {
    let robot_id = RobotId::new(args.id.clone()).context("--id")?;
    let robot_config = args.drive.robot_config()?;
    let start = args.start.pose();
    match &args.hardware {
        HardwareArg::Sim => {
            let sim = sim_agent::SimConfig { seed: args.start.seed, ..Default::default() };
            let hardware = sim_hardware(&robot_config, sim, start)?;
            run_robot_on(args, robot_id, robot_config, hardware).await
        }
        HardwareArg::Serial(path) => {
            robot::drive_config(&robot_config).context("invalid robot configuration")?;
            let serial = robot::SerialConfig {
                baud: args.baud,
                handshake_timeout: std::time::Duration::from_millis(args.handshake_timeout_ms),
                ..robot::SerialConfig::new(path, &robot_config)
            };
            // The port is opened and the handshake waited for on a blocking thread; from
            // then on the link's own threads do its I/O.
            let hardware = tokio::task::spawn_blocking(move || robot::SerialHardware::open(serial))
                .await
                .context("the serial start-up task panicked")??;
            run_robot_on(args, robot_id, robot_config, hardware).await
        }
    }
}

async fn run_robot_on<H: robot::Hardware + 'static>(
    args: RobotArgs,
    robot_id: RobotId,
    robot_config: proto::RobotConfig,
    hardware: H,
) -> anyhow::Result<()> {
    let start = args.start.pose();
    let options = args.session.options(default_client())?;
    args.session.check_credentials(&options, &[secure::Role::Robot(robot_id.clone())])?;
    // Signals are honoured from here on, while the session opens (or waits for its router).
    let shutdown = shutdown_on_signal();
    let Some(session) = args.session.open(&options, &shutdown).await? else { return Ok(()) };
    // One robot per process: a kernel timer of its own wakes the loop exactly once a tick.
    let service = robot::RobotServiceConfig {
        robot: robot_config,
        start_pose: start,
        pacing: robot::Pacing::KernelTimer,
        publish_ticks: args.publish_ticks,
        ..robot::RobotServiceConfig::new(robot_id)
    };
    // `robot::run` stops at the shutdown token; dropped after the grace (still starting up),
    // its guard stops the motors all the same.
    let result =
        wind_down(&shutdown, robot::run(service, session.clone(), hardware, shutdown.clone()))
            .await;
    close_sessions([session]).await;
    if let Some(result) = result {
        let report = result?;
        tracing::info!(?report, "robot stopped");
    }
    Ok(())
}

pub async fn run_sim(args: SimArgs) -> anyhow::Result<()> {
    let robot_ids = if args.ids.is_empty() {
        sim_agent::fleet::default_robot_ids(args.robots)
    } else {
        args.ids
            .iter()
            .map(|id| RobotId::new(id.clone()))
            .collect::<Result<_, _>>()
            .context("--ids")?
    };
    let site = args.site.load()?;
    let config = SimFleetConfig {
        robot_ids,
        robot: args.drive.robot_config()?,
        sim: sim_agent::SimConfig {
            seed: args.seed,
            encoder_noise_ticks: args.encoder_noise_ticks,
            ..Default::default()
        },
        site,
        express: args.express,
        publish_ticks: args.publish_ticks,
        placement: sim_agent::fleet::Placement::Packed,
        link: args.hardware.into(),
    };
    anyhow::ensure!(
        config.robot_ids.len() <= MAX_ROBOTS,
        "{} robots: one process runs 1 to {MAX_ROBOTS}",
        config.robot_ids.len()
    );
    if let Some(id) = sim_agent::fleet::first_duplicate(&config.robot_ids) {
        anyhow::bail!("--ids: robot id `{id}` is given twice; every robot needs its own id");
    }
    // Everything the arguments decide is checked before the session opens (or waits).
    robot::drive_config(&config.robot).context("invalid robot configuration")?;
    config.sim.validate().context("--encoder-noise-ticks")?;
    config.start_poses()?;
    let options = args.session.options(default_client())?;
    if let Some(credentials) = args.session.credentials(&options)? {
        for id in &config.robot_ids {
            credentials.check(&[secure::Role::Robot(id.clone())])?;
        }
    }
    // Signals are honoured from here on: while the session opens, and while thousands of
    // robots declare themselves (those still starting are dropped, which stops their
    // motors). A robot failing stops the fleet through `shutdown`, a child token:
    // `close_first` alone says whether a signal came.
    // A shared session is closed at a signal before the robots hear of it.
    let close_first = CloseFirst::default();
    let signal = shutdown_on_signal_after(close_first.clone());
    let shutdown = signal.child_token();
    tracing::info!(
        robots = config.robot_ids.len(),
        per_robot = args.session_per_robot,
        "simulated fleet starting"
    );
    if args.session_per_robot {
        // Every robot opens its own session, once: wait here until the router answers.
        let Some(first) = args.session.open(&options, &shutdown).await? else { return Ok(()) };
        close_sessions([first]).await;
        let run = sim_agent::fleet::run(config, Sessions::PerRobot(options), shutdown.clone());
        let result = wind_down(&shutdown, run).await;
        return ended_by_itself(result, close_first.signalled());
    }
    let Some(session) = args.session.open(&options, &shutdown).await? else { return Ok(()) };
    close_first.add(session.clone());
    let run = sim_agent::fleet::run(config, Sessions::Shared(session.clone()), shutdown.clone());
    let result = wind_down(&shutdown, run).await;
    close_sessions([session]).await;
    ended_by_itself(result, close_first.signalled())
}
