//! Slew-rate limiter on the applied motor powers.
//!
//! The seed limits slew to prevent wheel slip, which is what keeps odometry accurate. The
//! rate is per second, so the ramp is the same at any loop period.
//!
//! All four powers move together: when the requested change exceeds the allowance, the whole
//! change vector is scaled so the largest wheel change equals `rate · dt`. Intermediate powers
//! are then points on the straight line from the current to the target set; every wheel
//! arrives at the same time and the body twist keeps its direction through the ramp (a
//! per-wheel limiter would bend the path while some wheels still ramp).
//!
//! Safety stops (watchdog, e-stop) bypass this limiter with [`SlewLimiter::stop`].

use crate::geometry::WheelPowers;

/// Per-second slew-rate limiter over four powers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlewLimiter {
    rate_power_per_s: f64,
    current: WheelPowers,
}

impl SlewLimiter {
    /// A limiter starting at rest. A non-finite or non-positive rate disables limiting.
    pub fn new(rate_power_per_s: f64) -> Self {
        let rate = if rate_power_per_s.is_finite() && rate_power_per_s > 0.0 {
            rate_power_per_s
        } else {
            f64::INFINITY
        };
        Self { rate_power_per_s: rate, current: [0.0; 4] }
    }

    /// A limiter that passes powers through unchanged (for experiments without slew limiting).
    pub fn disabled() -> Self {
        Self::new(f64::INFINITY)
    }

    /// Moves toward `target` by at most `rate · dt_s` on the wheel with the largest change,
    /// and returns the new applied powers. A non-finite target or `dt_s` leaves the powers
    /// where they are.
    pub fn step(&mut self, target: WheelPowers, dt_s: f64) -> WheelPowers {
        if target.iter().any(|p| !p.is_finite()) || !dt_s.is_finite() || dt_s < 0.0 {
            return self.current;
        }
        let allowance = self.rate_power_per_s * dt_s;
        let change: [f64; 4] = std::array::from_fn(|i| target[i] - self.current[i]);
        let largest = change.iter().fold(0.0_f64, |acc, c| acc.max(c.abs()));
        if largest <= allowance {
            self.current = target;
        } else {
            let scale = allowance / largest;
            self.current = std::array::from_fn(|i| self.current[i] + change[i] * scale);
        }
        self.current
    }

    /// Zero power at once, bypassing the rate (safety stops).
    pub fn stop(&mut self) -> WheelPowers {
        self.current = [0.0; 4];
        self.current
    }

    /// The powers last returned.
    pub fn current(&self) -> WheelPowers {
        self.current
    }

    /// The rate in power per second (infinite when disabled).
    pub fn rate_power_per_s(&self) -> f64 {
        self.rate_power_per_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn ramp_is_the_same_at_any_loop_period() {
        let target = [127.0, -127.0, 60.0, 0.0];
        let mut fast = SlewLimiter::new(400.0);
        let mut slow = SlewLimiter::new(400.0);
        for _ in 0..10 {
            fast.step(target, 0.01);
        }
        for _ in 0..4 {
            slow.step(target, 0.025);
        }
        // 0.1 s at 400/s = 40 on the leading wheel either way.
        for i in 0..4 {
            assert!((fast.current()[i] - slow.current()[i]).abs() < 1e-9);
        }
        assert!((fast.current()[0] - 40.0).abs() < 1e-9);
        assert!((fast.current()[2] - 40.0 * 60.0 / 127.0).abs() < 1e-9);
    }

    #[test]
    fn stop_bypasses_the_rate_and_bad_targets_are_ignored() {
        let mut limiter = SlewLimiter::new(100.0);
        limiter.step([100.0; 4], 2.0);
        assert_eq!(limiter.current(), [100.0; 4]);
        assert_eq!(limiter.step([f64::NAN, 0.0, 0.0, 0.0], 0.025), [100.0; 4]);
        assert_eq!(limiter.stop(), [0.0; 4]);
    }

    proptest! {
        #[test]
        fn never_exceeds_its_rate(
            rate in 1.0..2000.0_f64,
            steps in proptest::collection::vec((proptest::array::uniform4(-127.0..127.0_f64), 0.001..0.1_f64), 1..50),
        ) {
            let mut limiter = SlewLimiter::new(rate);
            let mut previous = limiter.current();
            for (target, dt_s) in steps {
                let now = limiter.step(target, dt_s);
                for i in 0..4 {
                    prop_assert!((now[i] - previous[i]).abs() <= rate * dt_s * (1.0 + 1e-12) + 1e-12);
                }
                previous = now;
            }
        }
    }
}
