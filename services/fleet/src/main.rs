//! `fleet`: the one command line of the X-drive fleet service.
//!
//! Each subcommand is a thin shell: it parses arguments, sets up logging and calls a library.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};

mod calibrate_cmd;
mod coordinator_cmd;
mod net;
mod replay;
mod router_cmd;
mod runtime;
mod secure_cmd;
mod sim_cmd;

/// Fleet service for holonomic X-drive robots over Zenoh.
#[derive(Debug, Parser)]
#[command(name = "fleet", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The demo: coordinator, dashboard and a simulated fleet in one process.
    Demo(coordinator_cmd::DemoArgs),
    /// The coordinator: fleet view, REST/WebSocket API, point-to-point goals.
    Coordinator(coordinator_cmd::CoordinatorArgs),
    /// One robot service (simulated hardware) on zenoh.
    Robot(sim_cmd::RobotArgs),
    /// N simulated robots in one process, each running the robot-service loop.
    Sim(sim_cmd::SimArgs),
    /// A plain zenoh router (zenohd without plugins).
    Router(router_cmd::RouterArgs),
    /// Secure deployments: certificates, passwords, per-role zenoh configs.
    Secure(secure_cmd::SecureArgs),
    /// Calibrate K and the wheel scale: in simulation, or from logged ticks.
    Calibrate(calibrate_cmd::CalibrateArgs),
    /// Offline odometry from logged per-loop encoder deltas (CSV `d0,d1,d2,d3`).
    Replay(ReplayArgs),
}

/// Odometry integrator choice on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum IntegratorArg {
    /// The seed document's Euler step.
    Seed,
    /// Constant-twist arc (pose exponential), the default.
    Exact,
}

impl From<IntegratorArg> for drive::Integrator {
    fn from(arg: IntegratorArg) -> Self {
        match arg {
            IntegratorArg::Seed => drive::Integrator::Seed,
            IntegratorArg::Exact => drive::Integrator::Exact,
        }
    }
}

/// Robot geometry overrides shared by the subcommands that build a drive configuration.
#[derive(Debug, clap::Args)]
struct DriveArgs {
    /// Robot configuration TOML (proto::RobotConfig); flags below override it.
    #[arg(long, value_name = "robot.toml")]
    config: Option<PathBuf>,
    /// Encoder ticks per wheel revolution.
    #[arg(long, value_name = "N", allow_negative_numbers = true)]
    ticks_per_rev: Option<f64>,
    /// Wheel diameter, metres.
    #[arg(long, value_name = "D", allow_negative_numbers = true)]
    wheel_diameter_m: Option<f64>,
    /// Chassis centre to wheel contact, metres.
    #[arg(long, value_name = "R", allow_negative_numbers = true)]
    center_to_wheel_m: Option<f64>,
    /// Heading calibration K, rad per metre of summed wheel distance.
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    k: Option<f64>,
}

impl DriveArgs {
    /// The wire configuration: the file (or defaults), then the flags.
    fn robot_config(&self) -> anyhow::Result<proto::RobotConfig> {
        let mut config = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading robot config {}", path.display()))?;
                proto::RobotConfig::from_toml_str(&text)
                    .with_context(|| format!("parsing robot config {}", path.display()))?
            }
            None => proto::RobotConfig::default(),
        };
        if let Some(v) = self.ticks_per_rev {
            config.ticks_per_rev = v;
        }
        if let Some(v) = self.wheel_diameter_m {
            config.wheel_diameter_m = v;
        }
        if let Some(v) = self.center_to_wheel_m {
            config.center_to_wheel_m = v;
        }
        if let Some(v) = self.k {
            config.heading_gain_per_m = Some(v);
        }
        Ok(config)
    }

    fn drive_config(&self) -> anyhow::Result<drive::DriveConfig> {
        let config = self.robot_config()?;
        robot::drive_config(&config).context("invalid robot configuration")
    }
}

#[derive(Debug, clap::Args)]
struct ReplayArgs {
    /// CSV of per-loop tick deltas with header `d0,d1,d2,d3`.
    #[arg(long, value_name = "FILE")]
    ticks: PathBuf,
    /// Odometry integrator.
    #[arg(long, value_enum, default_value = "exact")]
    integrator: IntegratorArg,
    #[command(flatten)]
    drive: DriveArgs,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // Before anything starts a thread: see `runtime`.
    let zenoh_layout =
        matches!(cli.command, Command::Robot(_)).then(runtime::prefer_single_thread_zenoh);
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    if let Some(layout) = zenoh_layout {
        tracing::debug!(?layout, "zenoh runtime layout");
    }
    match cli.command {
        Command::Replay(args) => run_replay(args),
        Command::Calibrate(args) => calibrate_cmd::run(args),
        Command::Demo(args) => runtime::run_async(coordinator_cmd::run_demo(args)),
        Command::Coordinator(args) => runtime::run_async(coordinator_cmd::run_coordinator(args)),
        // One robot, one thread: the loop shares zenoh's only runtime (see `runtime`).
        Command::Robot(args) => runtime::run_on_zenoh_runtime(sim_cmd::run_robot(args)),
        Command::Sim(args) => runtime::run_async(sim_cmd::run_sim(args)),
        Command::Router(args) => runtime::run_async(router_cmd::run_router(args)),
        Command::Secure(args) => secure_cmd::run(args),
    }
}

fn run_replay(args: ReplayArgs) -> anyhow::Result<()> {
    let config = args.drive.drive_config()?;
    let file = std::fs::File::open(&args.ticks)
        .with_context(|| format!("opening {}", args.ticks.display()))?;
    let stdout = std::io::BufWriter::new(std::io::stdout().lock());
    replay::replay(std::io::BufReader::new(file), stdout, config, args.integrator.into())
        .with_context(|| format!("replaying {}", args.ticks.display()))?;
    Ok(())
}
