//! Motor lag feedforward.
//!
//! The seed assumes applied power ∝ wheel speed, but a motor reaches a new speed only after
//! its time constant τ (≈ 60 ms loaded for a VEX 393). After a slew-limited ramp the wheels
//! still trail it by `τ · rate` — at 800 power/s that is ≈ 0.3 m/s left to decay when a stop
//! ramp "ends". Leading the ramp by its own derivative, `p + τ · dp/dt`, makes a first-order
//! motor follow it: the wheel speed, not just the command, is then slew-limited, and a stop
//! ends when its ramp does. The lead is only as large as `τ · rate` (≈ 48 power units with the
//! defaults) and vanishes when the powers hold still. The result is desaturated again.

use crate::geometry::WheelPowers;
use crate::mixer::desaturate;

/// Leads slew-limited powers by `τ · dp/dt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LagFeedforward {
    time_constant_s: f64,
    max_power: f64,
    previous: WheelPowers,
}

impl LagFeedforward {
    /// A feedforward for motors with time constant `time_constant_s` (0 or non-finite
    /// disables it), powers limited to `max_power`.
    pub fn new(time_constant_s: f64, max_power: f64) -> Self {
        let time_constant_s = if time_constant_s.is_finite() && time_constant_s > 0.0 {
            time_constant_s
        } else {
            0.0
        };
        Self { time_constant_s, max_power, previous: [0.0; 4] }
    }

    /// The powers to apply for slew-limited `powers`, `dt_s` after the previous call.
    pub fn apply(&mut self, powers: WheelPowers, dt_s: f64) -> WheelPowers {
        let previous = std::mem::replace(&mut self.previous, powers);
        if self.time_constant_s == 0.0 || !(dt_s.is_finite() && dt_s > 0.0) {
            return powers;
        }
        let gain = self.time_constant_s / dt_s;
        let led: WheelPowers =
            std::array::from_fn(|i| powers[i] + gain * (powers[i] - previous[i]));
        desaturate(led, self.max_power)
    }

    /// Forgets the previous powers (after a safety stop set them to zero).
    pub fn reset(&mut self) {
        self.previous = [0.0; 4];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A first-order motor: dw/dt = (p − w) / τ, stepped finely.
    fn motor_after(commands: &[WheelPowers], tau_s: f64, dt_s: f64) -> f64 {
        let mut w = 0.0;
        for command in commands {
            for _ in 0..100 {
                w += (command[0] - w) / tau_s * (dt_s / 100.0);
            }
        }
        w
    }

    #[test]
    fn a_first_order_motor_follows_the_ramp() {
        let dt_s = 0.025;
        let ramp: Vec<WheelPowers> = (1..=6).map(|k| [20.0 * k as f64; 4]).collect();
        let mut feedforward = LagFeedforward::new(0.06, 127.0);
        let led: Vec<WheelPowers> = ramp.iter().map(|p| feedforward.apply(*p, dt_s)).collect();
        let lagging = motor_after(&ramp, 0.06, dt_s);
        let following = motor_after(&led, 0.06, dt_s);
        // Without the lead the motor trails the ramp's end (120) by ≈ τ·rate = 48; with it,
        // the error is a small fraction of that.
        assert!(120.0 - lagging > 35.0, "lagging {lagging}");
        assert!((120.0 - following).abs() < 12.0, "following {following}");
    }

    #[test]
    fn holds_still_when_powers_do_and_stays_in_range() {
        let mut feedforward = LagFeedforward::new(0.06, 127.0);
        feedforward.apply([100.0; 4], 0.025);
        assert_eq!(feedforward.apply([100.0; 4], 0.025), [100.0; 4]);
        let big = feedforward.apply([127.0, -127.0, 127.0, -127.0], 0.025);
        assert!(big.iter().all(|p| p.abs() <= 127.0 + 1e-9));
        assert_eq!(LagFeedforward::new(0.0, 127.0).apply([5.0; 4], 0.025), [5.0; 4]);
    }
}
