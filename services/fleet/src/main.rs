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
mod device_sim_cmd;
mod logging;
mod net;
mod record_cmd;
mod replay;
mod router_cmd;
mod runtime;
mod secure_cmd;
mod sim_cmd;
mod site_args;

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
    /// One robot service on zenoh: simulated hardware, or a motor controller on a serial port.
    Robot(sim_cmd::RobotArgs),
    /// N simulated robots in one process, each running the robot-service loop.
    Sim(sim_cmd::SimArgs),
    /// An emulated motor controller behind a pseudo-terminal: the simulator's physics on the
    /// far side of a serial link.
    DeviceSim(device_sim_cmd::DeviceSimArgs),
    /// A plain zenoh router (zenohd without plugins).
    Router(router_cmd::RouterArgs),
    /// Secure deployments: certificates, passwords, per-role zenoh configs.
    Secure(secure_cmd::SecureArgs),
    /// Calibrate K and the wheel scale: in simulation, or from logged ticks.
    Calibrate(calibrate_cmd::CalibrateArgs),
    /// Offline odometry from logged per-loop encoder deltas (CSV `d0,d1,d2,d3`, or a
    /// robot's recorded ticks in an MCAP recording).
    Replay(ReplayArgs),
    /// Record the fleet's keys into an MCAP file (opens in Foxglove).
    Record(record_cmd::RecordArgs),
    /// Play an MCAP recording back onto zenoh (played-back robots are marked as replay).
    Play(record_cmd::PlayArgs),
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
    /// Wheel distance calibration factor (from `fleet calibrate`).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    wheel_scale: Option<f64>,
}

impl DriveArgs {
    /// The wire configuration: the file (or defaults), then the flags.
    fn robot_config(&self) -> anyhow::Result<proto::RobotConfig> {
        self.robot_config_over(proto::RobotConfig::default())
    }

    /// The wire configuration: the file (or else `base`), then the flags.
    fn robot_config_over(&self, base: proto::RobotConfig) -> anyhow::Result<proto::RobotConfig> {
        let mut config = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading robot config {}", path.display()))?;
                proto::RobotConfig::from_toml_str(&text)
                    .with_context(|| format!("parsing robot config {}", path.display()))?
            }
            None => base,
        };
        if let Some(v) = self.wheel_scale {
            config.wheel_scale = v;
        }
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
    #[arg(long, value_name = "FILE", required_unless_present = "mcap", conflicts_with = "mcap")]
    ticks: Option<PathBuf>,
    /// An MCAP recording holding the robot's ticks (the robot ran with `--publish-ticks`);
    /// its recorded configuration is the default, the flags below override it.
    #[arg(long, value_name = "FILE", requires = "robot")]
    mcap: Option<PathBuf>,
    /// (with --mcap) The robot whose odometry is replayed.
    #[arg(long, value_name = "ID", requires = "mcap")]
    robot: Option<String>,
    /// (with --mcap) Also write the robot's recorded ticks as CSV `d0,d1,d2,d3`, for
    /// `fleet calibrate --straight-ticks/--spin-ticks`.
    #[arg(long, value_name = "FILE", requires = "mcap")]
    ticks_out: Option<PathBuf>,
    /// Odometry integrator (the robot service runs `exact`).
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
            logging::print_error(&format!("Error: {}", said_once(&error)));
            std::process::ExitCode::FAILURE
        }
    };
    logging::flush(std::time::Duration::from_millis(500));
    code
}

/// `error` and its causes, `outer: inner: …` as anyhow's `{:#}` prints them, without a cause
/// its outer error already said: many errors (zenoh's, other crates') put their source in
/// their own message *and* return it as `source()`, and `{:#}` then says it twice
/// ("Address already in use (os error 98): Address already in use (os error 98)").
fn said_once(error: &anyhow::Error) -> String {
    let mut out = String::new();
    let mut outer: Option<String> = None;
    for cause in error.chain() {
        let text = cause.to_string();
        let said = outer.as_deref().is_some_and(|outer| outer.contains(text.as_str()));
        if !said && !text.is_empty() {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
        outer = Some(text);
    }
    out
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
        Command::DeviceSim(args) => runtime::run_async(device_sim_cmd::run(args)),
        Command::Router(args) => runtime::run_async(router_cmd::run_router(args)),
        Command::Secure(args) => secure_cmd::run(args),
        Command::Record(args) => runtime::run_async(record_cmd::run_record(args)),
        Command::Play(args) => runtime::run_async(record_cmd::run_play(args)),
    }
}

fn run_replay(args: ReplayArgs) -> anyhow::Result<()> {
    if let (Some(mcap), Some(robot)) = (&args.mcap, &args.robot) {
        let config = |recorded: Option<proto::RobotConfig>| {
            if recorded.is_none() && args.drive.config.is_none() {
                tracing::warn!("no status of {robot} recorded: replaying with the default robot");
            }
            args.drive.robot_config_over(recorded.unwrap_or_default())
        };
        let integrator = args.integrator.into();
        return record_cmd::run_mcap_replay(
            mcap,
            robot,
            integrator,
            config,
            args.ticks_out.as_deref(),
        );
    }
    let ticks = args.ticks.context("--ticks FILE or --mcap FILE --robot ID is required")?;
    let config = args.drive.drive_config()?;
    let file =
        std::fs::File::open(&ticks).with_context(|| format!("opening {}", ticks.display()))?;
    let stdout = std::io::BufWriter::new(std::io::stdout().lock());
    match replay::replay(std::io::BufReader::new(file), stdout, config, args.integrator.into()) {
        // The reader has gone (`fleet replay … | head`): what it read was written; stop quietly.
        Err(replay::ReplayError::Io(error)) if error.kind() == std::io::ErrorKind::BrokenPipe => {
            Ok(())
        }
        result => result.map(drop).with_context(|| format!("replaying {}", ticks.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Cli, clap::Error> {
        Cli::try_parse_from(std::iter::once("fleet").chain(args.iter().copied()))
    }

    /// Every numeric argument takes a negative number as its value (clap read `-3` as a flag
    /// before), so that validation, not the parser, answers. Fails if any of them is
    /// refused by the parser as an unexpected argument.
    #[test]
    fn negative_numbers_are_values() {
        #[rustfmt::skip]
        let cases: &[&[&str]] = &[
            &["calibrate", "--straight-ticks", "s.csv", "--straight-distance-m", "-3"],
            &["calibrate", "--spin-ticks", "s.csv", "--spin-angle-rad", "-6.28"],
            &["calibrate", "--sim", "--distance-m", "-2", "--turns", "-5", "--sim-wheel-diameter-error", "-0.02"],
            &["replay", "--ticks", "t.csv", "--wheel-scale", "-1", "--k", "-1.25"],
            &["robot", "--x-m", "-1", "--y-m", "-1", "--heading-rad", "-3.14"],
            &["sim", "--field-width-m", "-3", "--field-height-m", "-3", "--encoder-noise-ticks", "-1"],
            &["coordinator", "--field-width-m", "-3", "--field-height-m", "-3"],
            &["demo", "--encoder-noise-ticks", "-1", "--robots", "-1"],
            &["record", "--out", "o.mcap", "--duration-s", "-1", "--flush-interval-s", "-1"],
            &["record", "--out", "o.mcap", "--field-width-m", "-1", "--field-height-m", "-1"],
            &["play", "o.mcap", "--speed", "-2"],
        ];
        for args in cases {
            match parse(args) {
                Ok(_) => {}
                // `--robots -1` reaches its own parser, which refuses it in its words.
                Err(error) if error.kind() == clap::error::ErrorKind::ValueValidation => {
                    assert!(error.to_string().contains("1 to 10000"), "{args:?}: {error}");
                }
                Err(error) => panic!("{args:?}: {error}"),
            }
        }
        // Whole numbers that cannot be negative are refused by their parser, naming the flag.
        for args in [
            &["robot", "--seed", "-1"][..],
            &["sim", "--seed", "-1"],
            &["coordinator", "--rate-limit-per-s", "-1"],
            &["coordinator", "--rate-burst", "-1"],
            &["secure", "init", "--dir", "d", "--robots", "r0", "--port", "-1"],
            &["secure", "init", "--dir", "d", "--robots", "r0", "--days", "-1"],
        ] {
            let error = parse(args).err().unwrap_or_else(|| panic!("{args:?} parsed"));
            assert_eq!(error.kind(), clap::error::ErrorKind::ValueValidation, "{args:?}: {error}");
            assert!(error.to_string().contains("'-1'"), "{args:?}: {error}");
        }
    }

    /// A negative length or turn count for calibration gets a message saying what the value
    /// is and that it must be positive (drive's own check said "must be finite and
    /// non-zero, got -3" of -3). Fails if any of them calibrates or says something else.
    #[test]
    fn calibration_lengths_and_turns_must_be_positive() {
        #[rustfmt::skip]
        let cases: &[(&[&str], &str)] = &[
            (&["calibrate", "--straight-ticks", "s.csv", "--straight-distance-m", "-3"],
             "--straight-distance-m is the measured length of the straight run in m (forward or backward alike): a number greater than 0, got -3"),
            (&["calibrate", "--straight-ticks", "s.csv", "--straight-distance-m=0"],
             "--straight-distance-m is the measured length of the straight run in m (forward or backward alike): a number greater than 0, got 0"),
            (&["calibrate", "--sim", "--distance-m", "-2"],
             "--distance-m is the straight run's length in m: a number greater than 0, got -2"),
            (&["calibrate", "--sim", "--turns", "-5"],
             "--turns is how many turns the spin run makes: a number greater than 0, got -5"),
        ];
        for (args, expected) in cases {
            let Cli { command: Command::Calibrate(calibrate) } = parse(args).expect("parses")
            else {
                panic!("{args:?} is not calibrate");
            };
            let error = calibrate_cmd::run(calibrate).expect_err("refused");
            assert_eq!(said_once(&error), *expected, "{args:?}");
        }
    }

    /// An error that says its source and also returns it, as `coordinator`'s `http: {0}` and
    /// many others do.
    #[derive(Debug, thiserror::Error)]
    #[error("http: {0}")]
    struct SaysItsSource(#[from] std::io::Error);

    #[test]
    fn a_cause_is_said_once() {
        let in_use = || std::io::Error::from(std::io::ErrorKind::AddrInUse);
        let repeated = anyhow::Error::from(SaysItsSource(in_use()));
        assert_eq!(format!("{repeated:#}"), "http: address in use: address in use", "the bug");
        assert_eq!(said_once(&repeated), "http: address in use");
        let context = repeated.context("starting the coordinator on 127.0.0.1:8080");
        assert_eq!(
            said_once(&context),
            "starting the coordinator on 127.0.0.1:8080: http: address in use"
        );
        // A plain chain keeps every link.
        let chain = anyhow::Error::from(in_use()).context("binding").context("starting");
        assert_eq!(said_once(&chain), "starting: binding: address in use");
    }
}
