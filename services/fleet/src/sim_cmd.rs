//! `fleet robot` and `fleet sim`: robot services over simulated hardware.

use anyhow::Context;
use proto::RobotId;
use sim_agent::fleet::{Sessions, SimFleetConfig};
use transport::SessionOptions;

use crate::DriveArgs;
use crate::net::{DEFAULT_ROUTER_ENDPOINT, SessionArgs, shutdown_on_signal};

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
    #[arg(long, default_value_t = 0)]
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
    /// Number of robots (ids r0, r1, …) unless `--ids` is given.
    #[arg(long, default_value_t = 4)]
    robots: usize,
    /// Comma-separated robot ids (overrides `--robots`).
    #[arg(long, value_delimiter = ',')]
    ids: Vec<String>,
    /// One zenoh session per robot instead of one shared session.
    #[arg(long)]
    session_per_robot: bool,
    /// Field width (floor X), m.
    #[arg(long, default_value_t = sim_agent::fleet::VEX_FIELD_M)]
    field_width_m: f64,
    /// Field height (floor Y), m.
    #[arg(long, default_value_t = sim_agent::fleet::VEX_FIELD_M)]
    field_height_m: f64,
    /// Simulator seed (robot i uses seed + i).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Encoder noise, ticks (Gaussian sigma per read).
    #[arg(long, default_value_t = 0.0)]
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
    let session = options.open().await?;
    let shutdown = shutdown_on_signal();
    // One robot per process: a kernel timer of its own wakes the loop exactly once a tick.
    let service = robot::RobotServiceConfig {
        robot: robot_config,
        start_pose: start,
        pacing: robot::Pacing::KernelTimer,
        publish_ticks: args.publish_ticks,
        ..robot::RobotServiceConfig::new(robot_id)
    };
    let result = robot::run(service, session.clone(), hardware, shutdown).await;
    session.close().await.map_err(|error| anyhow::anyhow!("closing zenoh session: {error}"))?;
    let report = result?;
    tracing::info!(?report, "robot stopped");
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
    };
    let options = args.session.options(default_client())?;
    let shutdown = shutdown_on_signal();
    tracing::info!(
        robots = config.robot_ids.len(),
        per_robot = args.session_per_robot,
        "simulated fleet starting"
    );
    if args.session_per_robot {
        sim_agent::fleet::run(config, Sessions::PerRobot(options), shutdown).await?;
    } else {
        let session = options.open().await?;
        let result =
            sim_agent::fleet::run(config, Sessions::Shared(session.clone()), shutdown).await;
        session.close().await.map_err(|error| anyhow::anyhow!("closing zenoh session: {error}"))?;
        result?;
    }
    Ok(())
}
