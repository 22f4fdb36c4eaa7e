//! [`Pose`]: where a robot is and how fast it moves, as estimated by odometry or as known
//! by the simulator.
//!
//! The same type travels on two keys: `fleet/v1/robots/{id}/pose` (the robot's odometry)
//! and `fleet/v1/robots/{id}/truth` (simulator ground truth, `slip_residual_m = 0`).
//! Frames as in ARCHITECTURE.md ("Conventions" → "Frames"): floor frame F fixed to the field,
//! robot frame R with +Y toward the front and +X to the right, heading = angle from F to R,
//! counter-clockwise.

use serde::{Deserialize, Serialize};

use crate::decode::{Validate, check_finite};
use crate::error::ProtoError;
use crate::robot_id::RobotId;

/// The pose and velocity of robot frame R in floor frame F at the end of one control loop.
///
/// Velocities are those of the last loop (distance over the loop period). The floor-frame
/// and robot-frame velocities are the same motion: `v_F = floor_from_robot(heading_rad) · v_R`.
/// `heading_rad` is not wrapped: it accumulates turns, so any finite value is valid.
///
/// Example ([`Pose::EXAMPLE_JSON`]), driving forward while facing F's +Y:
#[doc = concat!("```json\n", wire_example!("pose.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// The robot this pose belongs to.
    pub robot_id: RobotId,
    /// Sequence number, +1 per published pose; lets receivers spot gaps and reordering.
    pub seq: u64,
    /// Sender's wall clock when the loop ended, in ms since the Unix epoch.
    pub stamp_ms: u64,
    /// Position of R's origin (chassis centre) along F's X axis, in m.
    pub x_m: f64,
    /// Position of R's origin along F's Y axis, in m.
    pub y_m: f64,
    /// Heading θ: angle from F to R, counter-clockwise positive, in rad (unwrapped).
    pub heading_rad: f64,
    /// Velocity along F's X axis over the last loop, in m/s (floor frame).
    pub vx_m_per_s: f64,
    /// Velocity along F's Y axis over the last loop, in m/s (floor frame).
    pub vy_m_per_s: f64,
    /// Rotation rate over the last loop, counter-clockwise positive, in rad/s.
    pub omega_rad_per_s: f64,
    /// The same velocity along R's X axis (to the robot's right), in m/s (robot frame).
    pub vx_robot_m_per_s: f64,
    /// The same velocity along R's Y axis (the robot's front), in m/s (robot frame).
    pub vy_robot_m_per_s: f64,
    /// Slip residual of the last loop, `ρ = Δs_0 − Δs_1 + Δs_2 − Δs_3`, in m.
    /// Zero for rigid rolling and always 0 in ground truth.
    pub slip_residual_m: f64,
    /// Random number the robot service draws when it starts, the same on every pose and
    /// status of that run; 0 when the sender does not set it. Two incarnations interleaving
    /// under one `robot_id` mean two processes use the id (the coordinator flags it).
    /// Below 2^53 ([`MAX_INCARNATION`]), so that every JSON reader (JavaScript's numbers, an
    /// `int64`) holds it exactly.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(maximum = 9_007_199_254_740_991_u64))]
    pub incarnation: u64,
}

/// The largest `incarnation` ([`Pose::incarnation`]): 2^53 − 1, JavaScript's largest exact
/// integer.
pub const MAX_INCARNATION: u64 = (1 << 53) - 1;

/// A run's incarnation from a random number: its low 53 bits, odd (so never 0, which means
/// "not set").
pub fn new_incarnation(random: u64) -> u64 {
    (random & MAX_INCARNATION) | 1
}

impl Pose {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("pose.json");
}

impl Validate for Pose {
    /// Every number must be finite.
    fn validate(&self) -> Result<(), ProtoError> {
        check_finite("x_m", self.x_m)?;
        check_finite("y_m", self.y_m)?;
        check_finite("heading_rad", self.heading_rad)?;
        check_finite("vx_m_per_s", self.vx_m_per_s)?;
        check_finite("vy_m_per_s", self.vy_m_per_s)?;
        check_finite("omega_rad_per_s", self.omega_rad_per_s)?;
        check_finite("vx_robot_m_per_s", self.vx_robot_m_per_s)?;
        check_finite("vy_robot_m_per_s", self.vy_robot_m_per_s)?;
        check_finite("slip_residual_m", self.slip_residual_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn incarnations_are_odd_and_exact_in_javascript() {
        for random in [0, 1, u64::MAX, 12_445_982_395_482_936_255, 1 << 53, (1 << 53) - 2] {
            let incarnation = new_incarnation(random);
            assert!(incarnation <= MAX_INCARNATION, "{random} gave {incarnation}");
            assert_eq!(incarnation % 2, 1, "{random} gave {incarnation}");
            // As an f64 (JavaScript's number), it is the same integer.
            assert_eq!(incarnation as f64 as u64, incarnation);
        }
    }

    #[test]
    fn example_parses_and_round_trips() -> Result<(), ProtoError> {
        let pose: Pose = decode(Pose::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(pose.robot_id.as_str(), "r1");
        assert_eq!(pose.seq, 42);
        assert_eq!(pose.stamp_ms, 1_700_000_000_025);
        assert_eq!(pose.x_m, 1.5);
        assert_eq!(pose.vy_robot_m_per_s, 0.5);
        assert_eq!(pose.slip_residual_m, 0.0001);
        let again: Pose = decode(&encode(&pose)?)?;
        assert_eq!(again, pose);
        Ok(())
    }

    #[test]
    fn example_velocities_agree_with_kinematics() -> Result<(), ProtoError> {
        // v_F = floor_from_robot(θ) · v_R (ARCHITECTURE.md, "Conventions" → "Frames").
        let pose: Pose = decode(Pose::EXAMPLE_JSON.as_bytes())?;
        let (sin, cos) = pose.heading_rad.sin_cos();
        let vx_floor = cos * pose.vx_robot_m_per_s - sin * pose.vy_robot_m_per_s;
        let vy_floor = sin * pose.vx_robot_m_per_s + cos * pose.vy_robot_m_per_s;
        assert!((vx_floor - pose.vx_m_per_s).abs() < 1e-12);
        assert!((vy_floor - pose.vy_m_per_s).abs() < 1e-12);
        Ok(())
    }

    #[test]
    fn non_finite_fields_are_rejected() -> Result<(), ProtoError> {
        let pose: Pose = decode(Pose::EXAMPLE_JSON.as_bytes())?;
        let mut bad = pose.clone();
        bad.omega_rad_per_s = f64::NAN;
        assert_eq!(bad.validate(), Err(ProtoError::NonFinite { field: "omega_rad_per_s" }));
        let mut bad = pose;
        bad.heading_rad = f64::NEG_INFINITY;
        assert_eq!(bad.validate(), Err(ProtoError::NonFinite { field: "heading_rad" }));
        Ok(())
    }
}
