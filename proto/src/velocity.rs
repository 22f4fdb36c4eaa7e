//! [`VelocityGoal`]: the velocity command a robot executes, and the [`Frame`] it is given in.
//!
//! Published on `fleet/v1/robots/{id}/cmd_vel` by the coordinator or an operator. A goal is
//! valid for `ttl_ms` after the robot receives it; without a fresh goal the robot's own
//! watchdog stops the motors ([`crate::WatchdogState::Idle`]). Speed limits are the robot's
//! configuration, so they are checked with [`VelocityGoal::validate_limits`], not by
//! [`crate::decode()`].

use serde::{Deserialize, Serialize};

use crate::decode::{Validate, check_finite, check_range};
use crate::error::ProtoError;
use crate::robot_id::{default_sender, validate_sender};

/// Shortest allowed [`VelocityGoal::ttl_ms`], in ms.
pub const MIN_TTL_MS: u32 = 1;
/// Longest allowed [`VelocityGoal::ttl_ms`], in ms.
pub const MAX_TTL_MS: u32 = 10_000;

/// The frame a velocity command is expressed in (ARCHITECTURE.md, "Conventions" → "Frames").
///
/// Serialized lowercase: `"robot"` or `"floor"`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Frame {
    /// Robot frame R: +X to the robot's right, +Y toward its front.
    Robot,
    /// Floor frame F ("field-centric"): the robot converts with its odometry heading,
    /// `v_R = robot_from_floor(heading_rad) · v_F`.
    Floor,
}

/// A velocity command: translate at `(vx, vy)` in `frame` while turning at `omega`.
///
/// Valid (see [`Validate`]) when every number is finite, `ttl_ms` is in
/// [`MIN_TTL_MS`]`..=`[`MAX_TTL_MS`] and `sender` follows the robot-id rules.
/// `sender` defaults to `"anonymous"` and `stamp_ms` to `None` when absent. A command:
/// unknown fields are refused ([`ProtoError::UnknownField`]).
///
/// Example ([`VelocityGoal::EXAMPLE_JSON`]):
#[doc = concat!("```json\n", wire_example!("velocity_goal.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VelocityGoal {
    /// Frame of `vx_m_per_s` and `vy_m_per_s`.
    pub frame: Frame,
    /// Translation velocity along the frame's X axis, in m/s.
    pub vx_m_per_s: f64,
    /// Translation velocity along the frame's Y axis, in m/s.
    pub vy_m_per_s: f64,
    /// Rotation rate, counter-clockwise positive, in rad/s (the same in both frames).
    pub omega_rad_per_s: f64,
    /// How long the goal stays valid after it is received, in ms (1..=10 000).
    #[cfg_attr(feature = "openapi", schema(minimum = 1, maximum = 10000))]
    pub ttl_ms: u32,
    /// Sender's sequence number; lets the robot drop stale or reordered goals per sender.
    pub seq: u64,
    /// Who sent the goal: 1..=64 characters of `[A-Za-z0-9_-]`, default `"anonymous"`.
    #[serde(default = "default_sender")]
    #[cfg_attr(
        feature = "openapi",
        schema(pattern = "^[A-Za-z0-9_-]{1,64}$", min_length = 1, max_length = 64)
    )]
    pub sender: String,
    /// Sender's wall clock when the goal was sent, in ms since the Unix epoch, if known. The
    /// robot never compares it with its own clock: it refuses a goal that arrives more than
    /// `ttl_ms` later than the fastest delivery it has seen from the same `sender` (delayed in
    /// transit); the first stamped goal from a sender sets that and is judged by receipt.
    #[serde(default)]
    pub stamp_ms: Option<u64>,
    /// The leading coordinator's epoch ([`crate::leader`]), when it leads through a shared
    /// store: a robot refuses a command whose epoch is older than the newest it has seen.
    /// Absent for operators and tools: not fenced.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epoch: Option<u64>,
}

impl VelocityGoal {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("velocity_goal.json");

    /// Translation speed `hypot(vx, vy)`, in m/s.
    pub fn speed_m_per_s(&self) -> f64 {
        self.vx_m_per_s.hypot(self.vy_m_per_s)
    }

    /// Validates the goal ([`Validate::validate`]) and checks it against a robot's limits.
    ///
    /// `max_speed_m_per_s` bounds [`VelocityGoal::speed_m_per_s`] and `max_omega_rad_per_s`
    /// bounds `|omega_rad_per_s|`; a limit equal to the value passes. Errors with
    /// [`ProtoError::OutOfRange`] naming `"speed_m_per_s"` or `"omega_rad_per_s"`.
    /// A NaN limit rejects every goal (fail safe); an infinite limit means "no limit".
    pub fn validate_limits(
        &self,
        max_speed_m_per_s: f64,
        max_omega_rad_per_s: f64,
    ) -> Result<(), ProtoError> {
        self.validate()?;
        let speed_m_per_s = self.speed_m_per_s();
        if max_speed_m_per_s.is_nan() || speed_m_per_s > max_speed_m_per_s {
            return Err(ProtoError::OutOfRange {
                field: "speed_m_per_s",
                value: speed_m_per_s,
                min: 0.0,
                max: max_speed_m_per_s,
            });
        }
        if max_omega_rad_per_s.is_nan() || self.omega_rad_per_s.abs() > max_omega_rad_per_s {
            return Err(ProtoError::OutOfRange {
                field: "omega_rad_per_s",
                value: self.omega_rad_per_s,
                min: -max_omega_rad_per_s,
                max: max_omega_rad_per_s,
            });
        }
        Ok(())
    }
}

impl Validate for VelocityGoal {
    fn validate(&self) -> Result<(), ProtoError> {
        check_finite("vx_m_per_s", self.vx_m_per_s)?;
        check_finite("vy_m_per_s", self.vy_m_per_s)?;
        check_finite("omega_rad_per_s", self.omega_rad_per_s)?;
        check_range(
            "ttl_ms",
            f64::from(self.ttl_ms),
            f64::from(MIN_TTL_MS),
            f64::from(MAX_TTL_MS),
        )?;
        validate_sender(&self.sender)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn example_parses_and_round_trips() -> Result<(), ProtoError> {
        let goal: VelocityGoal = decode(VelocityGoal::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(
            goal,
            VelocityGoal {
                frame: Frame::Floor,
                vx_m_per_s: 0.3,
                vy_m_per_s: -0.1,
                omega_rad_per_s: 0.5,
                ttl_ms: 200,
                seq: 7,
                sender: "teleop".into(),
                stamp_ms: Some(1_700_000_000_000),
                epoch: None,
            }
        );
        let again: VelocityGoal = decode(&encode(&goal)?)?;
        assert_eq!(again, goal);
        Ok(())
    }

    #[test]
    fn optional_fields_default() -> Result<(), ProtoError> {
        let json = r#"{"frame":"robot","vx_m_per_s":0,"vy_m_per_s":1,"omega_rad_per_s":0,"ttl_ms":100,"seq":0}"#;
        let goal: VelocityGoal = decode(json.as_bytes())?;
        assert_eq!(goal.frame, Frame::Robot);
        assert_eq!(goal.sender, "anonymous");
        assert_eq!(goal.stamp_ms, None);
        Ok(())
    }

    #[test]
    fn frame_serializes_lowercase() -> Result<(), serde_json::Error> {
        assert_eq!(serde_json::to_string(&Frame::Robot)?, "\"robot\"");
        assert_eq!(serde_json::to_string(&Frame::Floor)?, "\"floor\"");
        assert!(serde_json::from_str::<Frame>("\"Floor\"").is_err());
        Ok(())
    }

    #[test]
    fn limits() -> Result<(), ProtoError> {
        let goal: VelocityGoal = decode(VelocityGoal::EXAMPLE_JSON.as_bytes())?;
        let speed = goal.speed_m_per_s();
        assert!((speed - 0.1f64.hypot(0.3)).abs() < 1e-15);
        assert_eq!(goal.validate_limits(speed, 0.5), Ok(()));
        assert_eq!(goal.validate_limits(f64::INFINITY, f64::INFINITY), Ok(()));
        let cases = [
            (0.3, 1.0, "speed_m_per_s"),
            (1.0, 0.4, "omega_rad_per_s"),
            (f64::NAN, 1.0, "speed_m_per_s"),
            (1.0, f64::NAN, "omega_rad_per_s"),
        ];
        for (max_speed, max_omega, field) in cases {
            let error = goal.validate_limits(max_speed, max_omega);
            assert_eq!(error.as_ref().map_err(ProtoError::field), Err(Some(field)), "{error:?}");
        }
        let mut negative_omega = goal;
        negative_omega.omega_rad_per_s = -0.6;
        assert_eq!(
            negative_omega.validate_limits(1.0, 0.5),
            Err(ProtoError::OutOfRange {
                field: "omega_rad_per_s",
                value: -0.6,
                min: -0.5,
                max: 0.5
            })
        );
        Ok(())
    }
}
