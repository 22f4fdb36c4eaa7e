//! `fleet device-sim`: an emulated motor controller behind a pseudo-terminal, the
//! simulator's physics on the far side of a serial link (`sim_agent::device`).
//!
//! It prints `pty: /dev/pts/N` as its first line on stdout; a robot service (or any host
//! speaking the `xdrive-link` protocol) opens that path as its serial port. The ground truth
//! goes to zenoh on `fleet/v1/robots/{id}/truth`, as `fleet robot` publishes it.

use anyhow::Context;
use proto::RobotId;
use sim_agent::device::{DEFAULT_BAUD, DeviceConfig, EmulatedDevice};
use transport::SessionOptions;

use crate::DriveArgs;
use crate::net::{DEFAULT_ROUTER_ENDPOINT, SessionArgs, close_sessions, shutdown_on_signal};

/// `fleet device-sim`.
#[derive(Debug, clap::Args)]
pub struct DeviceSimArgs {
    /// The robot's id (the key of its truth, `fleet/v1/robots/{id}/truth`).
    #[arg(long, default_value = "r0")]
    id: String,
    /// The device's line speed, bits per second; a host set to another speed reads garbage,
    /// as from a real UART.
    #[arg(long, default_value_t = DEFAULT_BAUD)]
    baud: u32,
    #[command(flatten)]
    start: crate::sim_cmd::StartArgs,
    /// Speak this link protocol version instead of the build's (tests of a version mismatch).
    #[arg(long, hide = true)]
    protocol_version: Option<u16>,
    #[command(flatten)]
    drive: DriveArgs,
    #[command(flatten)]
    session: SessionArgs,
}

/// Serves until SIGINT or SIGTERM, then stops the motors and closes the session.
pub async fn run(args: DeviceSimArgs) -> anyhow::Result<()> {
    let robot_id = RobotId::new(args.id.clone()).context("--id")?;
    anyhow::ensure!(args.baud > 0, "--baud must be a speed in bits per second, got 0");
    let robot = args.drive.robot_config()?;
    robot::drive_config(&robot).context("invalid robot configuration")?;
    let options = args.session.options(SessionOptions::client(DEFAULT_ROUTER_ENDPOINT))?;
    args.session.check_credentials(&options, &[secure::Role::Robot(robot_id.clone())])?;
    // Signals are honoured from here on, while the session opens (or waits for its router).
    let shutdown = shutdown_on_signal();
    let Some(session) = args.session.open(&options, &shutdown).await? else { return Ok(()) };
    let config = DeviceConfig {
        robot,
        sim: sim_agent::SimConfig { seed: args.start.seed, ..Default::default() },
        start: args.start.pose(),
        baud: args.baud,
        protocol_version: args.protocol_version,
        session: Some(session.clone()),
        ..DeviceConfig::new(robot_id.clone())
    };
    let device = match EmulatedDevice::start(config) {
        Ok(device) => device,
        Err(error) => {
            close_sessions([session]).await;
            return Err(error).context("starting the emulated device");
        }
    };
    say!("pty: {}", device.pty_path().display());
    tracing::info!(
        robot = %robot_id,
        pty = %device.pty_path().display(),
        baud = args.baud,
        "emulated motor controller serving"
    );
    shutdown.cancelled().await;
    // Joining the device's thread takes at most a step; off the runtime's workers all the same.
    let log = tokio::task::spawn_blocking(move || device.stop()).await;
    close_sessions([session]).await;
    match log {
        Ok(log) => tracing::info!(
            counters = ?log.counters(),
            samples = log.samples().len(),
            dropped_tx_bytes = log.dropped_tx_bytes(),
            "emulated device stopped, motors off"
        ),
        Err(error) => tracing::warn!(%error, "stopping the emulated device"),
    }
    Ok(())
}
