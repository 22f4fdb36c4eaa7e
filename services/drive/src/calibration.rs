//! Calibration from logged runs, as pure functions (the seed: "determine a calibration
//! constant K experimentally").
//!
//! Run the straight calibration first: `K` depends on the wheel scale through the metres per
//! tick.
//! - [`wheel_scale_from_straight`]: drive a known distance in a straight line; the new scale
//!   is `scale · known / measured`.
//! - [`heading_gain_from_spin`]: spin a known total angle in place; `K = angle / Σ s_i`.

use crate::config::DriveConfig;
use crate::odometry::BodyDelta;

/// Why a calibration run cannot give a value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// The known angle or distance is not a finite non-zero number.
    #[error("calibration: the known {what} must be finite and non-zero, got {value}")]
    BadReference {
        /// "angle" or "distance".
        what: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// The wheels barely moved, so the ratio is meaningless.
    #[error(
        "calibration: the wheels recorded too little motion ({ticks} ticks summed); run longer"
    )]
    TooLittleMotion {
        /// Total absolute ticks recorded.
        ticks: i64,
    },
    /// The result came out negative: the reference's sign disagrees with the wheels.
    #[error("calibration: the run's direction disagrees with the reference (result {value})")]
    WrongSign {
        /// The computed value.
        value: f64,
    },
}

/// Smallest summed |ticks| a run must record (≈ 1 wheel revolution per wheel).
pub const MIN_CALIBRATION_TICKS: i64 = 1_000;

/// Heading gain `K` (rad per metre of summed wheel distance) from a spin in place of
/// `total_angle_rad` (counter-clockwise positive) that recorded `total_ticks`.
pub fn heading_gain_from_spin(
    total_ticks: [i64; 4],
    total_angle_rad: f64,
    config: &DriveConfig,
) -> Result<f64, CalibrationError> {
    if !total_angle_rad.is_finite() || total_angle_rad == 0.0 {
        return Err(CalibrationError::BadReference { what: "angle", value: total_angle_rad });
    }
    check_motion(&total_ticks)?;
    let summed_m = total_ticks.iter().sum::<i64>() as f64 * config.wheel_m_per_tick();
    let k = total_angle_rad / summed_m;
    if !(k.is_finite() && k > 0.0) {
        return Err(CalibrationError::WrongSign { value: k });
    }
    Ok(k)
}

/// Wheel scale factor from a straight run of `known_distance_m` (> 0) that recorded
/// `total_ticks`: `config.wheel_scale · known / measured`, with the measured distance from the
/// closed-form odometry translation of the summed ticks.
pub fn wheel_scale_from_straight(
    total_ticks: [i64; 4],
    known_distance_m: f64,
    config: &DriveConfig,
) -> Result<f64, CalibrationError> {
    if !known_distance_m.is_finite() || known_distance_m <= 0.0 {
        return Err(CalibrationError::BadReference { what: "distance", value: known_distance_m });
    }
    check_motion(&total_ticks)?;
    let distances_m = total_ticks.map(|t| t as f64 * config.wheel_m_per_tick());
    let translation = BodyDelta::from_wheel_distances(&distances_m, 0.0);
    let measured_m = translation.dx_robot_m.hypot(translation.dy_robot_m);
    let scale = config.params().wheel_scale * known_distance_m / measured_m;
    if !(scale.is_finite() && scale > 0.0) {
        return Err(CalibrationError::WrongSign { value: scale });
    }
    Ok(scale)
}

fn check_motion(total_ticks: &[i64; 4]) -> Result<(), CalibrationError> {
    let ticks = total_ticks.iter().map(|t| t.abs()).sum::<i64>();
    if ticks < MIN_CALIBRATION_TICKS {
        return Err(CalibrationError::TooLittleMotion { ticks });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DriveParams;
    use std::f64::consts::{SQRT_2, TAU};

    fn config_with(k: Option<f64>, scale: f64) -> DriveConfig {
        DriveConfig::new(DriveParams {
            heading_gain_per_m: k,
            wheel_scale: scale,
            ..DriveParams::default()
        })
        .expect("valid")
    }

    #[test]
    fn recovers_k_from_a_spin() {
        // True robot: R = 0.21 m (wheels further out than configured), so true K = 1/(4·0.21).
        let config = config_with(None, 1.0);
        let turns = 5.0;
        let per_wheel_m = 0.21 * turns * TAU;
        let ticks = (per_wheel_m / config.wheel_m_per_tick()).round() as i64;
        let k = heading_gain_from_spin([ticks; 4], turns * TAU, &config).expect("k");
        assert!((k - 1.0 / (4.0 * 0.21)).abs() / k < 1e-3, "k = {k}");
    }

    #[test]
    fn recovers_wheel_scale_from_a_straight_run() {
        // True wheels are 3 % larger than configured: ticks under-count the distance.
        let config = config_with(None, 1.0);
        let true_m_per_tick = config.wheel_m_per_tick() * 1.03;
        let distance_m = 3.0;
        // Straight ahead: each wheel rolls distance/√2.
        let per_wheel_ticks = (distance_m / SQRT_2 / true_m_per_tick).round() as i64;
        let ticks = [per_wheel_ticks, -per_wheel_ticks, -per_wheel_ticks, per_wheel_ticks];
        let scale = wheel_scale_from_straight(ticks, distance_m, &config).expect("scale");
        assert!((scale - 1.03).abs() < 1e-3, "scale = {scale}");
    }

    #[test]
    fn rejects_meaningless_runs() {
        let config = DriveConfig::default();
        assert!(matches!(
            heading_gain_from_spin([10; 4], TAU, &config),
            Err(CalibrationError::TooLittleMotion { .. })
        ));
        assert!(matches!(
            heading_gain_from_spin([5_000; 4], f64::NAN, &config),
            Err(CalibrationError::BadReference { .. })
        ));
        assert!(matches!(
            heading_gain_from_spin([5_000; 4], -TAU, &config),
            Err(CalibrationError::WrongSign { .. })
        ));
        assert!(matches!(
            wheel_scale_from_straight([5_000, -5_000, -5_000, 5_000], 0.0, &config),
            Err(CalibrationError::BadReference { .. })
        ));
    }
}
