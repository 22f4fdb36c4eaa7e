//! Point-to-point goals: [`DriveGoal`] (where to go), [`GoalState`] and [`GoalStatus`]
//! (how it is going).
//!
//! A drive goal is executed by the point-to-point P-controller (ARCHITECTURE.md,
//! "Conventions" → "Point-to-point P-controller"), which turns it into a stream of
//! [`crate::VelocityGoal`]s. The goal is in the floor frame F; the field spans `x_m` in
//! `[0, width]` and `y_m` in `[0, height]`.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

use crate::decode::{
    Validate, check_finite, check_positive, check_positive_at_most, check_range, check_reason,
};
use crate::error::ProtoError;
use crate::robot_id::RobotId;

/// Largest position tolerance of a [`DriveGoal`] (and a waypoint), in m.
pub const MAX_TOLERANCE_M: f64 = 1.0;
/// Smallest position tolerance of a [`DriveGoal`] (and a waypoint), in m: finer than what a
/// robot's odometry and motors settle to within a goal's stall window, a goal would end
/// `stalled` instead of `succeeded` (one encoder tick of the default robot is 0.5 mm, and the
/// P-controller's speed at 5 mm is 3 cm/s).
pub const MIN_TOLERANCE_M: f64 = 0.005;
/// Largest heading tolerance of a [`DriveGoal`] (and a waypoint), in rad.
pub const MAX_TOLERANCE_RAD: f64 = PI;
/// Smallest heading tolerance of a [`DriveGoal`] (and a waypoint), in rad (0.29°), for the
/// same reason as [`MIN_TOLERANCE_M`].
pub const MIN_TOLERANCE_RAD: f64 = 0.005;
/// Largest magnitude of a heading the API takes (goals, waypoints, pose resets), in rad
/// (about 1,600 turns). Headings count whole turns, and beyond this an `f64` heading loses
/// the precision a loop's turn of a milliradian needs long before it stops being finite:
/// `1e300` would never change again.
pub const MAX_HEADING_RAD: f64 = 10_000.0;
/// Largest timeout of a [`DriveGoal`], in s (one hour).
pub const MAX_GOAL_TIMEOUT_S: f64 = 3600.0;

/// `|heading_rad| <= MAX_HEADING_RAD`, finite.
pub(crate) fn check_heading(field: &'static str, heading_rad: f64) -> Result<(), ProtoError> {
    check_range(field, heading_rad, -MAX_HEADING_RAD, MAX_HEADING_RAD)
}

/// Optional tolerances within `[MIN, MAX]` (a zero or negative one is `not_positive`).
pub(crate) fn check_tolerances(
    tolerance_m: Option<f64>,
    tolerance_rad: Option<f64>,
) -> Result<(), ProtoError> {
    for (field, value, min, max) in [
        ("tolerance_m", tolerance_m, MIN_TOLERANCE_M, MAX_TOLERANCE_M),
        ("tolerance_rad", tolerance_rad, MIN_TOLERANCE_RAD, MAX_TOLERANCE_RAD),
    ] {
        if let Some(value) = value {
            check_positive_at_most(field, value, max)?;
            check_range(field, value, min, max)?;
        }
    }
    Ok(())
}

/// Drive to the pose `(x_m, y_m, heading_rad)` of the floor frame F.
///
/// `None` tolerances and timeout mean "the service's default". Valid (see [`Validate`])
/// when every number is finite, `|heading_rad| <= 10 000`, `0.005 <= tolerance_m <= 1`,
/// `0.005 <= tolerance_rad <= π` and `0 < timeout_s <= 3600`. Whether the target lies on the field is checked separately by
/// [`DriveGoal::validate_in_field`], because only the service knows the field size (the
/// coordinator's OpenAPI document states its field as the bounds of `x_m` and `y_m`).
/// A command: unknown fields are refused ([`ProtoError::UnknownField`]).
///
/// Example ([`DriveGoal::EXAMPLE_JSON`]):
#[doc = concat!("```json\n", wire_example!("drive_goal.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveGoal {
    /// Target position along F's X axis, in m.
    pub x_m: f64,
    /// Target position along F's Y axis, in m.
    pub y_m: f64,
    /// Target heading (angle from F to R, counter-clockwise), in rad; `|heading_rad| <=
    /// 10 000` ([`MAX_HEADING_RAD`]), the controller wraps the error into (−π, π].
    // The coordinator's OpenAPI document states these bounds from the constants here.
    pub heading_rad: f64,
    /// Success when the position error is at most this, in m (0.005 <= t <= 1).
    #[serde(default)]
    pub tolerance_m: Option<f64>,
    /// Success when the wrapped heading error is at most this, in rad (0.005 <= t <= π).
    #[serde(default)]
    pub tolerance_rad: Option<f64>,
    /// Abort when not succeeded this long after acceptance, in s (0 < t <= 3600).
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0.0, maximum = 3600.0))]
    pub timeout_s: Option<f64>,
}

impl DriveGoal {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("drive_goal.json");

    /// Validates the goal ([`Validate::validate`]) and checks that its target lies on a
    /// field spanning `x_m` in `[0, field_width_m]` and `y_m` in `[0, field_height_m]`.
    ///
    /// Errors with [`ProtoError::OutOfRange`] naming `"x_m"` or `"y_m"`; a non-finite or
    /// non-positive field size is an error naming `"field_width_m"` or `"field_height_m"`.
    pub fn validate_in_field(
        &self,
        field_width_m: f64,
        field_height_m: f64,
    ) -> Result<(), ProtoError> {
        self.validate()?;
        check_positive("field_width_m", field_width_m)?;
        check_positive("field_height_m", field_height_m)?;
        check_range("x_m", self.x_m, 0.0, field_width_m)?;
        check_range("y_m", self.y_m, 0.0, field_height_m)
    }
}

impl Validate for DriveGoal {
    fn validate(&self) -> Result<(), ProtoError> {
        check_finite("x_m", self.x_m)?;
        check_finite("y_m", self.y_m)?;
        check_heading("heading_rad", self.heading_rad)?;
        check_tolerances(self.tolerance_m, self.tolerance_rad)?;
        if let Some(timeout_s) = self.timeout_s {
            check_positive_at_most("timeout_s", timeout_s, MAX_GOAL_TIMEOUT_S)?;
        }
        Ok(())
    }
}

/// Life cycle of a drive goal. Serialized lowercase.
///
/// `accepted → active → succeeded | aborted | canceled | preempted`; the last four are
/// terminal ([`GoalState::is_terminal`]).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GoalState {
    /// Validated and queued, not yet driving.
    Accepted,
    /// Being driven to.
    Active,
    /// Reached within tolerance for the settle time.
    Succeeded,
    /// Given up: timeout, stall, e-stop, robot lost or the coordinator shutting down (see
    /// `reason`).
    Aborted,
    /// Canceled by a client.
    Canceled,
    /// Replaced by a newer goal for the same robot.
    Preempted,
}

impl GoalState {
    /// `true` for the final states: succeeded, aborted, canceled, preempted.
    pub fn is_terminal(&self) -> bool {
        match self {
            GoalState::Accepted | GoalState::Active => false,
            GoalState::Succeeded
            | GoalState::Aborted
            | GoalState::Canceled
            | GoalState::Preempted => true,
        }
    }
}

/// Progress of one drive goal of one robot.
///
/// Valid (see [`Validate`]) when `goal` is valid, `reason` is at most
/// [`crate::MAX_REASON_CHARS`] characters, `distance_m` (if any) is finite and >= 0 and
/// `heading_error_rad` (if any) is finite.
///
/// Example ([`GoalStatus::EXAMPLE_JSON`]):
#[doc = concat!("```json\n", wire_example!("goal_status.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GoalStatus {
    /// Id given by the coordinator when it accepted the goal, unique per coordinator run.
    pub goal_id: u64,
    /// The robot driving to the goal.
    pub robot_id: RobotId,
    /// The goal as accepted.
    pub goal: DriveGoal,
    /// Where the goal is in its life cycle.
    pub state: GoalState,
    /// Why the goal ended, for aborted/canceled/preempted goals; at most 256 characters.
    /// A free text, not an enum; an aborted goal says `timeout`, `stalled`, `blocked`,
    /// `fleet e-stop`, `robot e-stop`, `robot went offline`, or `shutdown` (the coordinator
    /// stopped: SIGTERM or Ctrl-C).
    #[serde(default)]
    pub reason: Option<String>,
    /// Coordinator's wall clock at acceptance, in ms since the Unix epoch.
    pub accepted_ms: u64,
    /// Coordinator's wall clock at the last update, in ms since the Unix epoch.
    pub updated_ms: u64,
    /// Latest distance from the robot's odometry position to the target, in m, if known.
    #[serde(default)]
    pub distance_m: Option<f64>,
    /// Latest wrapped heading error `target − current`, in rad, if known.
    #[serde(default)]
    pub heading_error_rad: Option<f64>,
}

impl GoalStatus {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("goal_status.json");
}

impl Validate for GoalStatus {
    fn validate(&self) -> Result<(), ProtoError> {
        self.goal.validate()?;
        check_reason("reason", self.reason.as_deref())?;
        if let Some(distance_m) = self.distance_m {
            check_range("distance_m", distance_m, 0.0, f64::MAX)?;
        }
        if let Some(heading_error_rad) = self.heading_error_rad {
            check_finite("heading_error_rad", heading_error_rad)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn drive_goal_example_parses_and_round_trips() -> Result<(), ProtoError> {
        let goal: DriveGoal = decode(DriveGoal::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(
            goal,
            DriveGoal {
                x_m: 2.0,
                y_m: 1.0,
                heading_rad: std::f64::consts::FRAC_PI_2,
                tolerance_m: Some(0.02),
                tolerance_rad: Some(0.05),
                timeout_s: Some(30.0),
            }
        );
        let again: DriveGoal = decode(&encode(&goal)?)?;
        assert_eq!(again, goal);
        Ok(())
    }

    #[test]
    fn goal_status_example_parses_and_round_trips() -> Result<(), ProtoError> {
        let status: GoalStatus = decode(GoalStatus::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(status.goal_id, 17);
        assert_eq!(status.state, GoalState::Active);
        assert_eq!(status.goal.tolerance_m, None);
        assert_eq!(status.distance_m, Some(0.42));
        let again: GoalStatus = decode(&encode(&status)?)?;
        assert_eq!(again, status);
        Ok(())
    }

    #[test]
    fn terminal_states() -> Result<(), serde_json::Error> {
        let cases = [
            (GoalState::Accepted, "accepted", false),
            (GoalState::Active, "active", false),
            (GoalState::Succeeded, "succeeded", true),
            (GoalState::Aborted, "aborted", true),
            (GoalState::Canceled, "canceled", true),
            (GoalState::Preempted, "preempted", true),
        ];
        for (state, name, terminal) in cases {
            assert_eq!(state.is_terminal(), terminal, "{name}");
            assert_eq!(serde_json::to_string(&state)?, format!("\"{name}\""));
        }
        Ok(())
    }

    #[test]
    fn rejects_bad_goals() {
        let cases: &[(&str, &str, &str)] = &[
            (r#""tolerance_m":0"#, "not_positive", "tolerance_m"),
            (r#""tolerance_m":1.5"#, "out_of_range", "tolerance_m"),
            (r#""tolerance_rad":-0.1"#, "not_positive", "tolerance_rad"),
            (r#""tolerance_rad":3.2"#, "out_of_range", "tolerance_rad"),
            (r#""timeout_s":0"#, "not_positive", "timeout_s"),
            (r#""timeout_s":3600.5"#, "out_of_range", "timeout_s"),
        ];
        for (extra, kind, field) in cases {
            let json = format!(r#"{{"x_m":1,"y_m":1,"heading_rad":0,{extra}}}"#);
            let error = decode::<DriveGoal>(json.as_bytes());
            assert_eq!(
                error.as_ref().map_err(|error| (error.kind(), error.field())),
                Err((*kind, Some(*field))),
                "{json}: {error:?}"
            );
        }
    }

    #[test]
    fn field_bounds() -> Result<(), ProtoError> {
        let goal: DriveGoal = decode(DriveGoal::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(goal.validate_in_field(3.6, 3.6), Ok(()));
        assert_eq!(goal.validate_in_field(2.0, 1.0), Ok(()));
        let cases = [
            (1.9, 3.6, "x_m"),
            (3.6, 0.5, "y_m"),
            (0.0, 3.6, "field_width_m"),
            (3.6, f64::NAN, "field_height_m"),
        ];
        for (width, height, field) in cases {
            let result = goal.validate_in_field(width, height);
            assert_eq!(result.as_ref().map_err(ProtoError::field), Err(Some(field)), "{result:?}");
        }
        let behind_origin = DriveGoal { x_m: -0.01, ..goal };
        assert_eq!(
            behind_origin.validate_in_field(3.6, 3.6),
            Err(ProtoError::OutOfRange { field: "x_m", value: -0.01, min: 0.0, max: 3.6 })
        );
        Ok(())
    }

    #[test]
    fn goal_status_checks() -> Result<(), ProtoError> {
        let status: GoalStatus = decode(GoalStatus::EXAMPLE_JSON.as_bytes())?;
        let negative_distance = GoalStatus { distance_m: Some(-1.0), ..status.clone() };
        assert_eq!(negative_distance.validate().map_err(|error| error.kind()), Err("out_of_range"));
        let nan_heading = GoalStatus { heading_error_rad: Some(f64::NAN), ..status };
        assert_eq!(
            nan_heading.validate(),
            Err(ProtoError::NonFinite { field: "heading_error_rad" })
        );
        Ok(())
    }
}
