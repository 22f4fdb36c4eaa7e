//! The hardware boundary: what the robot loop needs from motors and encoders.
//!
//! Real hardware (a VEX Cortex bridge, a motor controller over serial) plugs in here; the
//! simulator (`sim_agent::SimHardware`) is the implementation shipped now.

use drive::{Pose2, Twist, WheelPowers, WheelTicks};
use proto::RobotId;

/// Motors and encoders of one X-drive, wheel order as in ARCHITECTURE.md ("Conventions" →
/// "Wheels").
pub trait Hardware: Send {
    /// Moves simulated physics forward by `dt_s` of loop time. Real hardware, where time
    /// passes by itself, ignores it (the default). Called once per tick, before
    /// [`Hardware::read_encoder_deltas`].
    fn advance(&mut self, dt_s: f64) {
        let _ = dt_s;
    }

    /// Encoder ticks counted by each wheel since the previous call (the seed's "read and
    /// clear"), positive along the wheel's drive direction `e_i`.
    fn read_encoder_deltas(&mut self) -> WheelTicks;

    /// The true pose and velocity, where something knows them (the simulator, a motion-capture
    /// system). The loop publishes it on `…/truth`. Real hardware returns `None` (the default).
    fn ground_truth(&self) -> Option<GroundTruth> {
        None
    }

    /// Applies motor powers in `−max_power ..= max_power` (positive drives along `e_i`).
    fn write_motor_powers(&mut self, powers: WheelPowers);

    /// Appends the contacts that began since the previous call to `out` (read and clear).
    /// The simulator's shared world reports footprint collisions; a robot with bumpers could
    /// report those. The default reports none. Called once per tick, after the powers are
    /// written; `out` is reused, so the call need not allocate.
    fn take_contacts(&mut self, out: &mut Vec<Contact>) {
        let _ = out;
    }
}

/// A contact of the robot's footprint that the hardware detected.
#[derive(Debug, Clone, PartialEq)]
pub struct Contact {
    /// The other robot, or `None` for the field's wall.
    pub other_robot_id: Option<RobotId>,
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
        self.0.write_motor_powers([0.0; 4]);
    }
}

/// One loop against `hardware`: advance it by `dt_s`, read the encoder deltas, run
/// [`RobotCore::tick`](crate::RobotCore::tick) at loop time `now_s`, write the powers.
/// The zenoh service and the network-free simulations both step through here.
pub fn tick_with<H: Hardware + ?Sized>(
    core: &mut crate::RobotCore,
    hardware: &mut H,
    now_s: f64,
    dt_s: f64,
) -> crate::TickOutput {
    hardware.advance(dt_s);
    let ticks = hardware.read_encoder_deltas();
    let out = core.tick(ticks, now_s, dt_s);
    hardware.write_motor_powers(out.powers);
    out
}
