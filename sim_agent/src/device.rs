//! An emulated motor controller behind a real pseudo-terminal: the simulator's physics on
//! the far side of a serial link (`fleet device-sim`).
//!
//! [`EmulatedDevice::start`] creates a pty ([`pty::Pty`]), and runs a thread that steps a
//! [`SimRobot`] in real time, 1 ms at a time, and after each step polls an
//! `xdrive_link::Device` over [`SimFirmware`]: the host (the robot service's serial driver,
//! or a test) opens [`EmulatedDevice::pty_path`] as it would a USB serial adapter, and
//! speaks the link protocol to a device that answers hellos, applies powers, samples its
//! encoders every 10 ms and stops its motors when the host falls silent. With a zenoh
//! session, the thread also publishes the ground truth at 40 Hz on the robot's `…/truth`
//! key, as `fleet robot` does for its simulated hardware.
//!
//! Unlike the rest of this crate, this module does I/O and reads the clock: it is a process
//! shell around the pure model (and the sans-IO protocol).
//!
//! # Layout
//! - [`pty`]: the pseudo-terminal, and [`pty::open_serial`], opening a port as a host does.
//! - [`uart`]: what a UART at the wrong baud rate receives (a pure model).
//! - [`SimFirmware`]: `xdrive_link::Firmware` over the simulator and the pty.
//! - [`DeviceLog`]: what the device sent and applied, for tests and benchmarks.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use drive::Pose2;
use proto::{RobotConfig, RobotId, RobotTopic, robot_key};
use xdrive_link::frame::capability;
use xdrive_link::{Device, DeviceInfo, Firmware, Inputs, Name};
use zenoh::Session;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

use crate::config::{SimConfig, SimConfigError};
use crate::physics::SimRobot;

mod firmware;
pub mod log;
pub mod pty;
pub mod uart;

#[cfg(test)]
mod tests;

use firmware::lock;
pub use firmware::{Body, DEFAULT_SUPPLY_MV, SimFirmware};
pub use log::{DeviceLog, LOG_CAPACITY, LineState, LoggedSample, PowerChange};

/// The line speed of a device unless told otherwise, bits per second.
pub const DEFAULT_BAUD: u32 = xdrive_link::DEFAULT_BAUD;

/// The firmware name in an emulated device's hello.
pub const FIRMWARE_NAME: &str = "fleet device-sim";

/// An emulated device's power range, `-127 ..= 127` (a VEX V5's).
pub const POWER_MAX: u16 = 127;

/// How often an emulated device samples its encoders, µs.
pub const SAMPLE_PERIOD_US: u32 = 10_000;

/// One physics step of the device's thread (the device is polled after each).
pub const STEP: Duration = Duration::from_millis(1);

/// Steps the thread runs back to back to catch up with the clock after a stall; beyond
/// that the time is skipped (counted in [`DeviceLog::lagged_steps`]), so a long stall does
/// not come out as a burst of physics and polls.
pub const MAX_CATCH_UP_STEPS: u64 = 4;

/// How often the ground truth is published (40 Hz, as `fleet robot` does).
pub const TRUTH_PERIOD: Duration = Duration::from_millis(25);

/// What an emulated device of `robot` says about itself: [`FIRMWARE_NAME`], counts per
/// revolution from the configuration's `ticks_per_rev` (rounded to a whole number: the
/// simulator counts the exact, possibly fractional, value), [`POWER_MAX`],
/// [`SAMPLE_PERIOD_US`], a measured supply voltage and an e-stop input, and a fresh random
/// `boot_id` (each call is a new power-up; a host reconnecting to the same running device
/// sees the same one, and knows its counts went on).
pub fn device_info(robot: &RobotConfig) -> DeviceInfo {
    DeviceInfo {
        firmware_name: Name::new(FIRMWARE_NAME),
        counts_per_rev: robot::serial::counts_per_rev(robot),
        power_max: POWER_MAX,
        sample_period_us: SAMPLE_PERIOD_US,
        capabilities: capability::SUPPLY_VOLTAGE | capability::ESTOP_INPUT,
        // A fresh one per emulated power-up (never 0, which means "none").
        boot_id: rand::random::<u32>().max(1),
    }
}

/// An emulated device to start.
#[derive(Debug, Clone)]
pub struct DeviceConfig {
    /// The robot it drives (the key of its truth).
    pub robot_id: RobotId,
    /// The robot's geometry.
    pub robot: RobotConfig,
    /// The physics.
    pub sim: SimConfig,
    /// Where the robot starts.
    pub start: Pose2,
    /// The device's line speed, bits per second; a host configured for another speed gets
    /// garbage ([`uart`]).
    pub baud: u32,
    /// What it says in its hello; `None`: [`device_info`] of `robot`.
    pub info: Option<DeviceInfo>,
    /// Speak this protocol version instead of the crate's (tests; see [`SimFirmware`]).
    pub protocol_version: Option<u16>,
    /// Where to publish the ground truth; `None`: nowhere.
    pub session: Option<Session>,
    /// The world the robot's body joins (walls, other robots, contacts), whose task steps
    /// it; `None`: a body of its own in an empty world, stepped by the device's thread.
    pub world: Option<crate::SharedWorld>,
}

impl DeviceConfig {
    /// The default robot at (0.5 m, 0.5 m, 0) at [`DEFAULT_BAUD`], no truth published.
    pub fn new(robot_id: RobotId) -> Self {
        Self {
            robot_id,
            robot: RobotConfig::default(),
            sim: SimConfig::default(),
            start: Pose2::new(0.5, 0.5, 0.0),
            baud: DEFAULT_BAUD,
            info: None,
            protocol_version: None,
            session: None,
            world: None,
        }
    }
}

/// Why an emulated device did not start.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    /// The robot configuration is invalid.
    #[error("invalid robot configuration: {0}")]
    Robot(#[from] robot::RobotConfigError),
    /// The simulator configuration is invalid.
    #[error(transparent)]
    Sim(#[from] SimConfigError),
    /// The body could not join the world (a duplicate id, an overlap).
    #[error(transparent)]
    World(#[from] crate::world::WorldError),
    /// The baud rate is 0.
    #[error("baud rate 0: a line needs a speed")]
    Baud,
    /// The pseudo-terminal could not be made, or the thread started.
    #[error("{what}: {source}")]
    Io {
        /// What failed.
        what: &'static str,
        /// Why.
        #[source]
        source: std::io::Error,
    },
}

/// What the device's thread and its handle share.
#[derive(Debug)]
struct Shared {
    stop: AtomicBool,
    truth: Mutex<robot::GroundTruth>,
    inputs: Arc<Mutex<Inputs>>,
    log: Arc<Mutex<DeviceLog>>,
}

/// A running emulated device; [`EmulatedDevice::stop`] (or dropping it) stops its motors and
/// joins its thread.
#[derive(Debug)]
pub struct EmulatedDevice {
    path: PathBuf,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl EmulatedDevice {
    /// Creates the pty and starts the device's thread.
    pub fn start(config: DeviceConfig) -> Result<EmulatedDevice, DeviceError> {
        if config.baud == 0 {
            return Err(DeviceError::Baud);
        }
        let drive = robot::drive_config(&config.robot)?;
        let sim = SimRobot::new(drive, config.sim, config.start)?;
        let body = match &config.world {
            None => Body::Own(Box::new(sim)),
            Some(world) => Body::World {
                hardware: world.add_robot(
                    config.robot_id.clone(),
                    sim,
                    config.robot.footprint_radius_m,
                )?,
                max_power: drive.max_power(),
            },
        };
        let info = config.info.unwrap_or_else(|| device_info(&config.robot));
        let pty = pty::Pty::open(config.baud)
            .map_err(|source| DeviceError::Io { what: "creating a pseudo-terminal", source })?;
        let path = pty.path().to_path_buf();
        let firmware = SimFirmware::new(body, pty, config.baud, info.power_max)
            .with_protocol_version(config.protocol_version);
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            truth: Mutex::new(firmware.body().truth()),
            inputs: firmware.inputs_handle().clone(),
            log: firmware.log().clone(),
        });
        let device = Device::new(firmware, info);
        let truth = config.session.map(|session| TruthPublisher {
            key: robot_key(&config.robot_id, RobotTopic::Truth),
            robot_id: config.robot_id.clone(),
            session,
            seq: 0,
        });
        let thread_shared = shared.clone();
        let thread = std::thread::Builder::new()
            .name(format!("device-sim-{}", config.robot_id))
            .spawn(move || run(device, &thread_shared, truth))
            .map_err(|source| DeviceError::Io { what: "starting the device thread", source })?;
        Ok(EmulatedDevice { path, shared, thread: Some(thread) })
    }

    /// The pty slave the host opens, e.g. `/dev/pts/3`.
    pub fn pty_path(&self) -> &Path {
        &self.path
    }

    /// The ground truth as of the last step.
    pub fn truth(&self) -> robot::GroundTruth {
        *lock(&self.shared.truth)
    }

    /// Sets the e-stop input, the fault code and the supply voltage the device reports (a
    /// test's hook: the motors are held at zero while either of the first two is set).
    pub fn set_inputs(&self, inputs: Inputs) {
        *lock(&self.shared.inputs) = inputs;
    }

    /// Reads the log (under its lock: keep `read` short, the device's thread waits).
    pub fn log<R>(&self, read: impl FnOnce(&DeviceLog) -> R) -> R {
        read(&lock(&self.shared.log))
    }

    /// A copy of the whole log.
    pub fn log_snapshot(&self) -> DeviceLog {
        self.log(DeviceLog::clone)
    }

    /// Stops the motors and the thread, waits for it, and returns the final log.
    pub fn stop(mut self) -> DeviceLog {
        self.shut_down();
        self.log_snapshot()
    }

    fn shut_down(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take()
            && thread.join().is_err()
        {
            tracing::warn!("the emulated device's thread panicked");
        }
    }
}

impl Drop for EmulatedDevice {
    fn drop(&mut self) {
        self.shut_down();
    }
}

/// The ground truth on zenoh.
struct TruthPublisher {
    key: String,
    robot_id: RobotId,
    session: Session,
    seq: u64,
}

impl TruthPublisher {
    fn publish(&mut self, truth: &robot::GroundTruth) {
        let message =
            robot::messages::truth_pose(&self.robot_id, self.seq, robot::wall_clock_ms(), truth);
        self.seq += 1;
        let payload = match proto::encode(&message) {
            Ok(payload) => payload,
            Err(error) => {
                tracing::warn!(%error, "encoding the truth");
                return;
            }
        };
        let put = self
            .session
            .put(&self.key, payload)
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Drop)
            .wait();
        if let Err(error) = put {
            tracing::debug!(%error, "publishing the truth");
        }
    }
}

/// The device's thread: physics and polls in real time until `stop`, then motors off.
fn run(mut device: Device<SimFirmware>, shared: &Shared, mut truth: Option<TruthPublisher>) {
    let step_s = STEP.as_secs_f64();
    let start = Instant::now();
    let mut steps: u64 = 0;
    let mut next_truth = start;
    while !shared.stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        let due = (now.duration_since(start).as_nanos() / STEP.as_nanos()) as u64;
        if due > steps + MAX_CATCH_UP_STEPS {
            lock(&shared.log).lagged_steps += due - steps - MAX_CATCH_UP_STEPS;
            steps = due - MAX_CATCH_UP_STEPS;
        }
        let stepped = steps < due;
        while steps < due {
            let firmware = device.firmware_mut();
            firmware.body_mut().step(step_s);
            firmware.refresh_line();
            device.poll();
            steps += 1;
        }
        if stepped {
            let current = device.firmware().body().truth();
            *lock(&shared.truth) = current;
            lock(&shared.log).counters = device.counters();
            if let Some(publisher) = truth.as_mut()
                && now >= next_truth
            {
                publisher.publish(&current);
                next_truth += TRUTH_PERIOD;
                if next_truth < now {
                    next_truth = now + TRUTH_PERIOD;
                }
            }
        }
        let next_step = start + Duration::from_nanos(STEP.as_nanos() as u64 * (steps + 1));
        if let Some(wait) = next_step.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    device.firmware_mut().write_powers([0; 4]);
    lock(&shared.log).counters = device.counters();
}
