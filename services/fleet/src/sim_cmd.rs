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

/// `fleet robot`: one robot service.
#[derive(Debug, clap::Args)]
pub struct RobotArgs {
    /// The robot's id (its key space `fleet/v1/robots/{id}/…`).
    #[arg(long, default_value = "r0")]
    id: String,
    /// Hardware behind the loop. Only the simulator ships today; a real driver implements
    /// `robot::Hardware`.
    #[arg(long, value_enum, default_value = "sim")]
    hardware: HardwareArg,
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
    seed: u64,
    /// Publish each loop's raw encoder deltas on `…/ticks` (for `fleet record` and
    /// `fleet replay --mcap`).
    #[arg(long)]
    publish_ticks: bool,
    #[command(flatten)]
    drive: DriveArgs,
    #[command(flatten)]
    session: SessionArgs,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum HardwareArg {
    /// The simulated agent (motors, traction-limited slip, quantized encoders).
    Sim,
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
    /// Field width (floor X), m.
    #[arg(long, default_value_t = sim_agent::fleet::VEX_FIELD_M, allow_negative_numbers = true)]
    field_width_m: f64,
    /// Field height (floor Y), m.
    #[arg(long, default_value_t = sim_agent::fleet::VEX_FIELD_M, allow_negative_numbers = true)]
    field_height_m: f64,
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
    let HardwareArg::Sim = args.hardware;
    let robot_id = RobotId::new(args.id.clone()).context("--id")?;
    let robot_config = args.drive.robot_config()?;
    let start = drive::Pose2::new(args.x_m, args.y_m, args.heading_rad);
    let sim = sim_agent::SimConfig { seed: args.seed, ..Default::default() };
    let hardware = sim_hardware(&robot_config, sim, start)?;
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
    let config = SimFleetConfig {
        robot_ids,
        robot: args.drive.robot_config()?,
        sim: sim_agent::SimConfig {
            seed: args.seed,
            encoder_noise_ticks: args.encoder_noise_ticks,
            ..Default::default()
        },
        field_width_m: args.field_width_m,
        field_height_m: args.field_height_m,
        express: args.express,
        publish_ticks: args.publish_ticks,
        placement: sim_agent::fleet::Placement::Packed,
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
    crate::coordinator_cmd::field(config.field_width_m, config.field_height_m)?;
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
