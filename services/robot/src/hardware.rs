//! The hardware boundary: what the robot loop needs from motors and encoders.
//!
//! Real hardware (a VEX Cortex bridge, a motor controller over serial) plugs in here; the
//! simulator (`sim_agent::SimHardware`) is the implementation shipped now.

use drive::{WheelPowers, WheelTicks};

/// Motors and encoders of one X-drive, wheel order as in `KINEMATICS.md`.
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

    /// Applies motor powers in `−max_power ..= max_power` (positive drives along `e_i`).
    fn write_motor_powers(&mut self, powers: WheelPowers);
}
