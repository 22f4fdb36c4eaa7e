//! The hardware boundary: what the robot loop needs from motors and encoders.
//!
//! Two implementations ship: the simulator (`sim_agent::SimHardware`) and a motor controller
//! over a serial link ([`crate::serial::SerialHardware`], the `xdrive-link` protocol).

use drive::{Pose2, Twist, WheelPowers, WheelTicks};
use proto::RobotId;

/// Motors and encoders of one X-drive, wheel order as in ARCHITECTURE.md ("Conventions" →
/// "Wheels").
///
/// Every method returns promptly: real hardware does its I/O on threads of its own (see
/// [`crate::serial`]) and only hands over what it has.
pub trait Hardware: Send {
    /// Moves simulated physics forward by `dt_s` of loop time. Real hardware, where time
    /// passes by itself, ignores it (the default). Called once per tick, before
    /// [`Hardware::read_encoders`].
    fn advance(&mut self, dt_s: f64) {
        let _ = dt_s;
    }

    /// Encoder ticks counted by each wheel since the previous call (the seed's "read and
    /// clear"), positive along the wheel's drive direction `e_i`, or the fault that keeps the
    /// hardware from telling (the loop then stops the motors and drops its goal).
    fn read_encoders(&mut self) -> Result<EncoderReading, HardwareFault>;

    /// The true pose and velocity, where something knows them (the simulator, a motion-capture
    /// system). The loop publishes it on `…/truth`. Real hardware returns `None` (the default).
    fn ground_truth(&self) -> Option<GroundTruth> {
        None
    }

    /// Applies motor powers in `−max_power ..= max_power` (positive drives along `e_i`), or
    /// says why it could not.
    fn write_motor_powers(&mut self, powers: WheelPowers) -> Result<(), HardwareFault>;

    /// Appends the contacts that began since the previous call to `out` (read and clear).
    /// The simulator's shared world reports footprint collisions; a robot with bumpers could
    /// report those. The default reports none. Called once per tick, after the powers are
    /// written; `out` is reused, so the call need not allocate.
    fn take_contacts(&mut self, out: &mut Vec<Contact>) {
        let _ = out;
    }

    /// The link to the hardware, for the robot's status (`None`: nothing to report, as for
    /// the simulator).
    fn link_status(&self) -> Option<proto::HardwareStatus> {
        None
    }
}

/// What the encoders counted since the previous read.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EncoderReading {
    /// Ticks per wheel.
    pub ticks: WheelTicks,
    /// The interval the ticks cover by the hardware's own clock, s, where it has one (a
    /// motor controller stamps its samples); `None` to use the loop's measured period;
    /// `Some(0.0)` when no new sample has come since the previous read
    /// ([`EncoderReading::NO_NEW_SAMPLE`]): the odometry then holds its last step.
    pub sample_dt_s: Option<f64>,
    /// The hardware's clock at the newer sample, µs (wrapping), where it has one.
    pub device_time_us: Option<u32>,
}

impl EncoderReading {
    /// Nothing new since the previous read (a controller's sample is still on its way).
    pub const NO_NEW_SAMPLE: Self =
        Self { ticks: [0; 4], sample_dt_s: Some(0.0), device_time_us: None };

    /// Ticks over the loop's own period (simulated hardware).
    pub fn ticks(ticks: WheelTicks) -> Self {
        Self { ticks, sample_dt_s: None, device_time_us: None }
    }
}

/// Why the hardware cannot read its encoders or drive its motors now.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct HardwareFault {
    /// What kind of fault.
    pub kind: FaultKind,
    /// What happened, for people: names the device and what to check.
    pub message: String,
}

impl HardwareFault {
    /// A fault of `kind` described by `message`.
    pub fn new(kind: FaultKind, message: impl Into<String>) -> Self {
        Self { kind, message: message.into() }
    }
}

/// The kinds of [`HardwareFault`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultKind {
    /// The motor controller has sent nothing valid for its watchdog period.
    Silent,
    /// The link itself is gone (the port vanished or failed); the driver reopens it.
    Disconnected,
    /// Connected but not (yet again) through the handshake.
    Handshake,
    /// The controller's e-stop input is active.
    EstopInput,
    /// The controller reports a fault code.
    Device,
}

impl FaultKind {
    /// Short tag for logs, status and counters.
    pub fn as_str(self) -> &'static str {
        match self {
            FaultKind::Silent => "device_silent",
            FaultKind::Disconnected => "link_down",
            FaultKind::Handshake => "handshake",
            FaultKind::EstopInput => "estop_input",
            FaultKind::Device => "device_fault",
        }
    }
}

/// A contact of the robot's footprint that the hardware detected.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    /// The other robot, or `None` for the wall or an obstacle.
    pub other_robot_id: Option<RobotId>,
    /// The site's static obstacle, by name (`grid` for an occupied cell of the site's
    /// occupancy grid), or `None` for the wall or another robot.
    pub obstacle: Option<String>,
    /// Where it touched, floor frame `[x, y]`, m.
    pub point_floor_m: [f64; 2],
    /// Closing speed of the two bodies along the contact normal when they met, m/s.
    pub relative_speed_m_per_s: f64,
}

/// The true state of the chassis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GroundTruth {
    /// True pose in the floor frame.
    pub pose: Pose2,
    /// True velocity in the floor frame.
    pub velocity_floor: Twist,
    /// True velocity in the robot frame.
    pub velocity_robot: Twist,
}

/// Owns a run's hardware and writes zero powers when it is dropped, so that whatever ends
/// the run leaves the motors off: shutdown, an error, a panic that unwinds, or the caller
/// dropping the run's future (an aborted task, a lost `select!`).
pub(crate) struct MotorsOffOnDrop<H: Hardware>(pub(crate) H);

impl<H: Hardware> std::ops::Deref for MotorsOffOnDrop<H> {
    type Target = H;
    fn deref(&self) -> &H {
        &self.0
    }
}

impl<H: Hardware> std::ops::DerefMut for MotorsOffOnDrop<H> {
    fn deref_mut(&mut self) -> &mut H {
        &mut self.0
    }
}

impl<H: Hardware> Drop for MotorsOffOnDrop<H> {
    fn drop(&mut self) {
        // Hardware that cannot take the write has already stopped its motors (a serial
        // controller's own watchdog does within 100 ms).
        let _ = self.0.write_motor_powers([0.0; 4]);
    }
}

/// One loop against `hardware`: advance it by `dt_s`, read the encoders, run
/// [`RobotCore::tick_reading`](crate::RobotCore::tick_reading) at loop time `now_s`, write the
/// powers. The zenoh service and the network-free simulations both step through here.
pub fn tick_with<H: Hardware + ?Sized>(
    core: &mut crate::RobotCore,
    hardware: &mut H,
    now_s: f64,
    dt_s: f64,
) -> crate::TickOutput {
    hardware.advance(dt_s);
    let reading = hardware.read_encoders();
    let out = core.tick_reading(reading, now_s, dt_s);
    if let Err(fault) = hardware.write_motor_powers(out.powers) {
        core.note_fault(fault);
    }
    out
}
