//! `fleet`: the one command line of the X-drive fleet service.
//!
//! Each subcommand is a thin shell: it parses arguments, sets up logging and calls a library.
//! Nothing here may die, abort or wedge because stdout or stderr is a closed or stalled pipe:
//! logs go through [`logging`], and the few lines printed for people through
//! [`logging::print_line`].

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};

/// `println!` that never panics (a closed stdout loses the line): see
/// [`logging::print_line`].
macro_rules! say {
    ($($arg:tt)*) => {
        $crate::logging::print_line(&format!($($arg)*))
    };
}

mod calibrate_cmd;
mod coordinator_cmd;
mod logging;
mod net;
mod replay;
mod runtime;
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

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // Before anything starts a thread: see `runtime`.
    let zenoh_layout =
        matches!(cli.command, Command::Robot(_)).then(runtime::prefer_single_thread_zenoh);
    logging::init();
    if let Some(layout) = zenoh_layout {
        tracing::debug!(?layout, "zenoh runtime layout");
    }
    let code = match run(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            // Through the log queue, whatever RUST_LOG says: returning the error from `main`
            // would have std write it to stderr directly, which blocks on a stalled pipe.
            logging::print_error(&format!("Error: {error:#}"));
            std::process::ExitCode::FAILURE
        }
    };
    logging::flush(std::time::Duration::from_millis(500));
    code
}

fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Replay(args) => run_replay(args),
        Command::Calibrate(args) => calibrate_cmd::run(args),
        Command::Demo(args) => runtime::run_async(coordinator_cmd::run_demo(args)),
        Command::Coordinator(args) => runtime::run_async(coordinator_cmd::run_coordinator(args)),
        // One robot, one thread: the loop shares zenoh's only runtime (see `runtime`).
        Command::Robot(args) => runtime::run_on_zenoh_runtime(sim_cmd::run_robot(args)),
        Command::Sim(args) => runtime::run_async(sim_cmd::run_sim(args)),
    }
}

fn run_replay(args: ReplayArgs) -> anyhow::Result<()> {
    let config = args.drive.drive_config()?;
    let file = std::fs::File::open(&args.ticks)
        .with_context(|| format!("opening {}", args.ticks.display()))?;
    let stdout = std::io::BufWriter::new(std::io::stdout().lock());
    match replay::replay(std::io::BufReader::new(file), stdout, config, args.integrator.into()) {
        // The reader has gone (`fleet replay … | head`): what it read was written; stop quietly.
        Err(replay::ReplayError::Io(error)) if error.kind() == std::io::ErrorKind::BrokenPipe => {
            Ok(())
        }
        result => result.map(drop).with_context(|| format!("replaying {}", args.ticks.display())),
    }
}
