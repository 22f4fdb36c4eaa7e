//! Missions: waypoint sequences a robot drives through ([`MissionRequest`], [`Waypoint`]),
//! their updates ([`MissionAppend`]) and their progress ([`MissionStatus`]), and the pose
//! reset ([`PoseReset`] over REST, [`SetPose`] on `fleet/v1/robots/{id}/set_pose`).
//!
//! Waypoints are in the floor frame F. Intermediate waypoints are pass-through unless
//! `stop: true`; the last one always stops. A mission runs `repeat` rounds (a count, or
//! `"forever"` for a patrol).
//!
//! Caps: at most [`MAX_MISSION_WAYPOINTS`] waypoints per mission (appends included), at most
//! [`MAX_MISSION_ROUNDS`] counted rounds, `dwell_s` at most [`MAX_DWELL_S`].

use serde::{Deserialize, Serialize};

use crate::decode::{Validate, check_finite, check_range};
use crate::error::ProtoError;
use crate::goal::{check_heading, check_tolerances};
use crate::robot_id::{RobotId, default_sender, validate_sender};

/// Most waypoints one mission holds, appends included.
pub const MAX_MISSION_WAYPOINTS: usize = 100;
/// Most rounds of a counted mission (`"forever"` has no count).
pub const MAX_MISSION_ROUNDS: u32 = 10_000;
/// Longest dwell at a stop waypoint, s.
pub const MAX_DWELL_S: f64 = 600.0;
/// Most missions waiting in the fleet queue (`POST /api/missions` with no idle robot).
pub const MAX_QUEUED_MISSIONS: usize = 64;
/// Default position tolerance of a waypoint, m: a pass-through waypoint is reached when the
/// robot passes within it, so corners are cut by at most this.
pub const DEFAULT_WAYPOINT_TOLERANCE_M: f64 = 0.05;

/// One waypoint of a mission, in the floor frame F.
///
/// Valid when every number is finite, `|heading_rad| <= 10 000`, `0.005 <= tolerance_m <= 1`,
/// `0.005 <= tolerance_rad <= π` and `0 <= dwell_s <= 600`. Whether it lies on the field is checked by the coordinator.
/// Part of a command: unknown fields are refused ([`ProtoError::UnknownField`]).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    /// Position along F's X axis, m.
    pub x_m: f64,
    /// Position along F's Y axis, m.
    pub y_m: f64,
    /// Heading to turn to, rad; `None` keeps the heading the robot has when the waypoint
    /// becomes current. Pass-through waypoints steer toward it but do not wait for it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub heading_rad: Option<f64>,
    /// Reached within this distance, m (default 0.05; 0 < t <= 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance_m: Option<f64>,
    /// Heading tolerance at a stop waypoint, rad (default the controller's; 0 < t <= π).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tolerance_rad: Option<f64>,
    /// Stop (settle) at this waypoint; default `false` except for the last one, which always
    /// stops.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop: Option<bool>,
    /// Time to wait at a stop waypoint once reached, s (0..=600; makes the waypoint a stop).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dwell_s: Option<f64>,
}

impl Waypoint {
    /// A pass-through waypoint at `(x_m, y_m)` with every default.
    pub fn at(x_m: f64, y_m: f64) -> Self {
        Self {
            x_m,
            y_m,
            heading_rad: None,
            tolerance_m: None,
            tolerance_rad: None,
            stop: None,
            dwell_s: None,
        }
    }
}

impl Validate for Waypoint {
    fn validate(&self) -> Result<(), ProtoError> {
        check_finite("x_m", self.x_m)?;
        check_finite("y_m", self.y_m)?;
        if let Some(heading_rad) = self.heading_rad {
            check_heading("heading_rad", heading_rad)?;
        }
        check_tolerances(self.tolerance_m, self.tolerance_rad)?;
        if let Some(dwell_s) = self.dwell_s {
            check_range("dwell_s", dwell_s, 0.0, MAX_DWELL_S)?;
        }
        Ok(())
    }
}

/// The word `"forever"`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Forever {
    /// Repeat until canceled.
    Forever,
}

/// How many rounds a mission runs: a count (1 = once, the default), or `"forever"`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Repeat {
    /// This many rounds, 1..=10000.
    Count(#[serde(deserialize_with = "crate::decode::whole_number")] u32),
    /// A patrol: rounds until canceled.
    Forever(Forever),
}

impl Repeat {
    /// The number of rounds, `None` for forever.
    pub fn rounds(self) -> Option<u32> {
        match self {
            Repeat::Count(count) => Some(count),
            Repeat::Forever(_) => None,
        }
    }
}

impl Default for Repeat {
    fn default() -> Self {
        Repeat::Count(1)
    }
}

fn check_waypoints(waypoints: &[Waypoint], min: usize) -> Result<(), ProtoError> {
    if waypoints.len() < min || waypoints.len() > MAX_MISSION_WAYPOINTS {
        return Err(ProtoError::OutOfRange {
            field: "waypoints",
            value: waypoints.len() as f64,
            min: min as f64,
            max: MAX_MISSION_WAYPOINTS as f64,
        });
    }
    waypoints.iter().try_for_each(Validate::validate)
}

/// Body of `POST /api/robots/{id}/mission` and `POST /api/missions`.
///
/// Valid when it has 1..=[`MAX_MISSION_WAYPOINTS`] valid waypoints and `repeat` is
/// `"forever"` or 1..=[`MAX_MISSION_ROUNDS`]. A command: unknown fields are refused
/// ([`ProtoError::UnknownField`]).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionRequest {
    /// The waypoints, in order.
    pub waypoints: Vec<Waypoint>,
    /// Rounds: a count (default 1) or `"forever"`.
    #[serde(default)]
    pub repeat: Repeat,
    /// Queue priority for `POST /api/missions` (higher first, FIFO among equals; default 0).
    /// Ignored when the mission names its robot.
    #[serde(default, deserialize_with = "crate::decode::whole_number")]
    pub priority: i32,
}

impl Validate for MissionRequest {
    fn validate(&self) -> Result<(), ProtoError> {
        check_waypoints(&self.waypoints, 1)?;
        if let Repeat::Count(count) = self.repeat {
            check_range("repeat", f64::from(count), 1.0, f64::from(MAX_MISSION_ROUNDS))?;
        }
        Ok(())
    }
}

/// Body of `POST /api/robots/{id}/mission/waypoints`: waypoints appended to the robot's
/// mission, like a VDA 5050 order update.
///
/// `mission_update_id` must be greater than the mission's current one (else 409); waypoints
/// already reached are never changed. Valid with 1..=[`MAX_MISSION_WAYPOINTS`] valid
/// waypoints (and the total stays within the cap). A command: unknown fields are refused
/// ([`ProtoError::UnknownField`]).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionAppend {
    /// The update's id; each accepted update raises the mission's.
    #[serde(deserialize_with = "crate::decode::whole_number")]
    pub mission_update_id: u64,
    /// Waypoints to append.
    pub waypoints: Vec<Waypoint>,
}

impl Validate for MissionAppend {
    fn validate(&self) -> Result<(), ProtoError> {
        // The OpenAPI document gives it as an int64: above that, clients that read it as
        // one (and JSON tools) would not agree on the value.
        if self.mission_update_id > i64::MAX as u64 {
            return Err(ProtoError::OutOfRange {
                field: "mission_update_id",
                value: self.mission_update_id as f64,
                min: 0.0,
                max: i64::MAX as f64,
            });
        }
        check_waypoints(&self.waypoints, 1)
    }
}

/// Life cycle of a mission. Serialized lowercase.
///
/// `queued → accepted → active ⇄ paused → succeeded | aborted | canceled | preempted`;
/// the last four are terminal, and every mission reaches exactly one of them.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MissionState {
    /// Waiting in the fleet queue for an idle robot.
    Queued,
    /// Given to a robot, not yet driving.
    Accepted,
    /// Driving toward waypoint `current_waypoint`.
    Active,
    /// Holding still (see `reason`: `requested`, `estop`, `robot_offline`, `hardware_fault`).
    Paused,
    /// Every round done.
    Succeeded,
    /// Given up (see `reason`; `shutdown` when the coordinator stopped).
    Aborted,
    /// Canceled by a client.
    Canceled,
    /// Replaced by a newer goal, mission or teleop for the robot.
    Preempted,
}

impl MissionState {
    /// The state as the API spells it (`queued`, `aborted`, …).
    pub fn as_str(self) -> &'static str {
        match self {
            MissionState::Queued => "queued",
            MissionState::Accepted => "accepted",
            MissionState::Active => "active",
            MissionState::Paused => "paused",
            MissionState::Succeeded => "succeeded",
            MissionState::Aborted => "aborted",
            MissionState::Canceled => "canceled",
            MissionState::Preempted => "preempted",
        }
    }

    /// `true` for succeeded, aborted, canceled, preempted.
    pub fn is_terminal(self) -> bool {
        matches!(
            self,
            MissionState::Succeeded
                | MissionState::Aborted
                | MissionState::Canceled
                | MissionState::Preempted
        )
    }
}

/// Progress of one mission.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionStatus {
    /// Id given by the coordinator, unique per coordinator run.
    pub mission_id: u64,
    /// The robot running it (`None` while queued).
    pub robot_id: Option<RobotId>,
    /// Where it is in its life cycle.
    pub state: MissionState,
    /// Why it is paused or why it ended.
    #[serde(default)]
    pub reason: Option<String>,
    /// The waypoints (appends included).
    pub waypoints: Vec<Waypoint>,
    /// Rounds asked for.
    pub repeat: Repeat,
    /// Queue priority.
    pub priority: i32,
    /// Index (0-based) of the waypoint being driven to, `k` of `waypoints.len()`.
    pub current_waypoint: usize,
    /// The round being run, 1-based.
    pub round: u32,
    /// Waypoints reached so far, over every round.
    pub reached: u64,
    /// Raised by each accepted append; starts at 0.
    pub mission_update_id: u64,
    /// Latest distance from the robot's odometry to the current waypoint, m.
    #[serde(default)]
    pub distance_m: Option<f64>,
    /// Coordinator wall clock at acceptance, ms since the Unix epoch.
    pub accepted_ms: u64,
    /// Coordinator wall clock at the last state change, ms since the Unix epoch.
    pub updated_ms: u64,
}

impl Validate for MissionStatus {
    fn validate(&self) -> Result<(), ProtoError> {
        check_waypoints(&self.waypoints, 1)
    }
}

/// Body of `PUT /api/robots/{id}/pose`: the robot's new odometry pose (re-localization).
/// A command: unknown fields are refused ([`ProtoError::UnknownField`]).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseReset {
    /// X in F, m (on the field).
    pub x_m: f64,
    /// Y in F, m (on the field).
    pub y_m: f64,
    /// Heading, rad (`|heading_rad| <= 10 000`, [`crate::goal::MAX_HEADING_RAD`]).
    pub heading_rad: f64,
}

impl Validate for PoseReset {
    fn validate(&self) -> Result<(), ProtoError> {
        check_finite("x_m", self.x_m)?;
        check_finite("y_m", self.y_m)?;
        check_heading("heading_rad", self.heading_rad)
    }
}

/// Payload of `fleet/v1/robots/{id}/set_pose`: set the robot's odometry pose, coordinator →
/// robot. The robot applies it between two loops, so its next published pose is this one;
/// the simulator's ground truth does not move. Like a [`crate::VelocityGoal`], `seq` rises
/// per `sender` and a stale or repeated one is dropped.
///
/// Valid when every number is finite, `|heading_rad| <= 10 000`
/// ([`crate::goal::MAX_HEADING_RAD`]) and `sender` follows the robot-id rules: a robot never
/// takes a heading its odometry could not turn from. A command: unknown fields are refused
/// ([`ProtoError::UnknownField`]).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SetPose {
    /// X in F, m.
    pub x_m: f64,
    /// Y in F, m.
    pub y_m: f64,
    /// Heading, rad.
    pub heading_rad: f64,
    /// Sender's sequence number.
    pub seq: u64,
    /// Who sent it (robot-id rules), default `"anonymous"`.
    #[serde(default = "default_sender")]
    pub sender: String,
    /// The leading coordinator's epoch ([`crate::leader`]), when it leads through a shared
    /// store: a robot refuses a command whose epoch is older than the newest it has seen.
    /// Absent for operators and tools: not fenced.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epoch: Option<u64>,
}

impl Validate for SetPose {
    fn validate(&self) -> Result<(), ProtoError> {
        check_finite("x_m", self.x_m)?;
        check_finite("y_m", self.y_m)?;
        check_heading("heading_rad", self.heading_rad)?;
        validate_sender(&self.sender)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn mission_states_are_spelled_as_serialized() -> Result<(), ProtoError> {
        use MissionState::*;
        for state in [Queued, Accepted, Active, Paused, Succeeded, Aborted, Canceled, Preempted] {
            assert_eq!(encode(&state)?, format!("\"{}\"", state.as_str()).into_bytes());
        }
        Ok(())
    }

    #[test]
    fn mission_requests_parse_with_defaults() -> Result<(), ProtoError> {
        let request: MissionRequest =
            decode(br#"{"waypoints":[{"x_m":1,"y_m":1},{"x_m":2,"y_m":1,"stop":true}]}"#)?;
        assert_eq!(request.repeat, Repeat::Count(1));
        assert_eq!(request.priority, 0);
        assert_eq!(request.waypoints[0], Waypoint::at(1.0, 1.0));
        let forever: MissionRequest =
            decode(br#"{"waypoints":[{"x_m":1,"y_m":1}],"repeat":"forever"}"#)?;
        assert_eq!(forever.repeat.rounds(), None);
        let again: MissionRequest = decode(&encode(&forever)?)?;
        assert_eq!(again, forever);
        let three: MissionRequest = decode(br#"{"waypoints":[{"x_m":1,"y_m":1}],"repeat":3}"#)?;
        assert_eq!(three.repeat.rounds(), Some(3));
        Ok(())
    }

    #[test]
    fn rejects_bad_missions() {
        let many = format!(
            r#"{{"waypoints":[{}]}}"#,
            vec![r#"{"x_m":1,"y_m":1}"#; MAX_MISSION_WAYPOINTS + 1].join(",")
        );
        let cases: Vec<(String, &str)> = vec![
            (r#"{"waypoints":[]}"#.into(), "out_of_range"),
            (many, "out_of_range"),
            (r#"{"waypoints":[{"x_m":1,"y_m":1}],"repeat":0}"#.into(), "out_of_range"),
            (r#"{"waypoints":[{"x_m":1,"y_m":1}],"repeat":"always"}"#.into(), "json"),
            (r#"{"waypoints":[{"x_m":1,"y_m":1,"tolerance_m":0}]}"#.into(), "not_positive"),
            (r#"{"waypoints":[{"x_m":1,"y_m":1,"dwell_s":-1}]}"#.into(), "out_of_range"),
            (r#"{"waypoints":[{"x_m":1e400,"y_m":1}]}"#.into(), "json"),
            (r#"{"waypoints":[{"x_m":"a","y_m":1}]}"#.into(), "json"),
        ];
        for (json, kind) in cases {
            let result = decode::<MissionRequest>(json.as_bytes());
            assert_eq!(result.as_ref().map_err(ProtoError::kind).err(), Some(kind), "{json}");
        }
        assert!(decode::<MissionAppend>(br#"{"mission_update_id":1,"waypoints":[]}"#).is_err());
        // Commands refuse unknown fields, the waypoints' too.
        for (json, field) in [
            (r#"{"waypoints":[{"x_m":1,"y_m":1}],"repeats":2}"#, "repeats"),
            (r#"{"waypoints":[{"x_m":1,"y_m":1,"tolerance":0.1}]}"#, "tolerance"),
        ] {
            let error = decode::<MissionRequest>(json.as_bytes()).err();
            assert_eq!(error.as_ref().and_then(ProtoError::field), Some(field), "{json}");
        }
        let too_big =
            br#"{"mission_update_id":9223372036854775808,"waypoints":[{"x_m":1,"y_m":1}]}"#;
        assert_eq!(decode::<MissionAppend>(too_big).map_err(|e| e.kind()), Err("out_of_range"));
        let append = br#"{"mission_update_id":1,"waypoints":[{"x_m":1,"y_m":1}],"x":1}"#;
        assert_eq!(decode::<MissionAppend>(append).map_err(|e| e.kind()), Err("unknown_field"));
        let reset = br#"{"x_m":1,"y_m":1,"heading_rad":0,"frame":"floor"}"#;
        assert_eq!(decode::<PoseReset>(reset).map_err(|e| e.kind()), Err("unknown_field"));
        // Whole numbers may be written as floats (JSON Schema's integers).
        let counted: Result<MissionRequest, ProtoError> =
            decode(br#"{"waypoints":[{"x_m":1,"y_m":1}],"repeat":3.0,"priority":-1e0}"#);
        assert_eq!(counted.map(|r| (r.repeat, r.priority)), Ok((Repeat::Count(3), -1)));
        assert!(decode::<SetPose>(br#"{"x_m":1,"y_m":1,"heading_rad":0,"seq":1}"#).is_ok());
        assert!(
            decode::<SetPose>(br#"{"x_m":1,"y_m":1,"heading_rad":0,"seq":1,"sender":"a b"}"#)
                .is_err()
        );
    }

    #[test]
    fn terminal_states() {
        let terminal: Vec<MissionState> = [
            MissionState::Queued,
            MissionState::Accepted,
            MissionState::Active,
            MissionState::Paused,
            MissionState::Succeeded,
            MissionState::Aborted,
            MissionState::Canceled,
            MissionState::Preempted,
        ]
        .into_iter()
        .filter(|state| state.is_terminal())
        .collect();
        assert_eq!(terminal.len(), 4);
        assert!(!terminal.contains(&MissionState::Paused));
    }
}
