//! The X-drive's speed envelope: which body velocities the four wheels can do together.
//!
//! Wheel `i` must turn at `w_i = e_i · v_R + R_m · ω` (surface speed along its drive
//! direction `e_i`, robot frame), and no wheel goes faster than its free speed `w_max`. A
//! planner that asks for more gets it scaled down by the robot's desaturation, direction
//! kept but slower than planned; these functions let it ask only for what the wheels can do.
//! The bound used is `max_i |e_i · v_R| + R_m·|ω| ≤ w_max`, exact for the worst wheel.

use crate::geometry::WHEEL_DRIVE_DIRECTIONS;

/// The largest `max_i |e_i · u|` of the four wheels for a robot-frame direction `u` (not
/// necessarily unit): the wheel that turns fastest per unit of translation.
fn worst_wheel_share(u: [f64; 2]) -> f64 {
    WHEEL_DRIVE_DIRECTIONS.iter().map(|[ex, ey]| (ex * u[0] + ey * u[1]).abs()).fold(0.0, f64::max)
}

/// The fastest translation along the robot-frame direction `direction_robot` (any length,
/// only its direction counts) with no rotation, m/s: `w_max / max_i |e_i · û|`. From `w_max`
/// on the diagonals to `√2 · w_max` along the robot's axes; `w_max` for a zero direction.
pub fn max_speed_along(direction_robot: [f64; 2], wheel_free_speed_m_per_s: f64) -> f64 {
    let length = direction_robot[0].hypot(direction_robot[1]);
    if !(length.is_finite() && length > 0.0) {
        return wheel_free_speed_m_per_s;
    }
    let unit = [direction_robot[0] / length, direction_robot[1] / length];
    wheel_free_speed_m_per_s / worst_wheel_share(unit)
}

/// The fastest rotation left while translating at `velocity_robot`, rad/s (≥ 0):
/// `(w_max − max_i |e_i · v_R|) / R_m`.
pub fn omega_headroom_rad_per_s(
    velocity_robot: [f64; 2],
    wheel_free_speed_m_per_s: f64,
    center_to_wheel_m: f64,
) -> f64 {
    ((wheel_free_speed_m_per_s - worst_wheel_share(velocity_robot)) / center_to_wheel_m).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mixer::Mixer;
    use crate::{DriveConfig, Twist};

    #[test]
    fn axes_are_fastest_and_diagonals_slowest() {
        let w_max = 0.532;
        assert!(
            (max_speed_along([0.0, 1.0], w_max) - std::f64::consts::SQRT_2 * w_max).abs() < 1e-12
        );
        assert!(
            (max_speed_along([-3.0, 0.0], w_max) - std::f64::consts::SQRT_2 * w_max).abs() < 1e-12
        );
        assert!((max_speed_along([1.0, 1.0], w_max) - w_max).abs() < 1e-12);
        assert_eq!(max_speed_along([0.0, 0.0], w_max), w_max);
    }

    #[test]
    fn a_twist_inside_the_envelope_is_not_desaturated() {
        let config = DriveConfig::default();
        let mixer = Mixer::new(&config);
        let w_max = config.wheel_free_speed_m_per_s();
        let r_m = config.center_to_wheel_m();
        for step in 0..36 {
            let angle = f64::from(step) * 10f64.to_radians();
            let direction = [angle.cos(), angle.sin()];
            let speed = 0.8 * max_speed_along(direction, w_max);
            let velocity = [direction[0] * speed, direction[1] * speed];
            let omega = omega_headroom_rad_per_s(velocity, w_max, r_m);
            assert!(omega > 0.0);
            let twist = Twist::new(velocity[0], velocity[1], omega);
            let powers = mixer.mix(twist);
            let back = mixer.twist_for_wheel_speeds(mixer.wheel_speeds_for_powers(powers));
            assert!((back.vx_m_per_s - twist.vx_m_per_s).abs() < 1e-9, "{angle}: {back:?}");
            assert!((back.omega_rad_per_s - omega).abs() < 1e-9, "{angle}: {back:?}");
            // A little more rotation would not fit.
            let more = mixer.mix(Twist::new(velocity[0], velocity[1], omega * 1.05));
            let back = mixer.twist_for_wheel_speeds(mixer.wheel_speeds_for_powers(more));
            assert!(back.omega_rad_per_s < omega * 1.05 - 1e-6, "{angle}: {back:?}");
        }
    }
}
