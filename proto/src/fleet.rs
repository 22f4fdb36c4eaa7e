//! The coordinator's fleet view and the events it streams to WebSocket clients
//! (`GET /api/ws`), plus the REST request bodies that are not zenoh payloads.
//!
//! These types cross the coordinator ↔ browser/HTTP-client boundary. The REST API:
//!
//! | route | body | reply |
//! |---|---|---|
//! | `GET /api/robots` | – | `[RobotView]`, sorted by id |
//! | `GET /api/robots/{id}` | – | [`RobotView`] |
//! | `POST /api/robots/{id}/goal` | [`DriveGoal`](crate::DriveGoal) | 202 [`GoalStatus`](crate::GoalStatus) |
//! | `GET /api/robots/{id}/goal` | – | the current or last [`GoalStatus`](crate::GoalStatus) |
//! | `DELETE /api/robots/{id}/goal` | – | the canceled [`GoalStatus`](crate::GoalStatus) |
//! | `DELETE /api/robots/{id}` | – | 204: an offline robot leaves the fleet view |
//! | `POST /api/robots/{id}/velocity` | [`TeleopRequest`] | 202 [`TeleopReply`] |
//! | `POST /api/estop`, `DELETE /api/estop` | optional [`EstopRequest`] | [`EstopView`] |
//! | `POST /api/robots/{id}/estop`, `DELETE /api/robots/{id}/estop` | optional [`EstopRequest`] | [`EstopView`] of that robot |
//! | `GET /api/fleet` | – | [`FleetSnapshot`] |
//! | `POST`/`GET`/`DELETE /api/robots/{id}/mission` | [`MissionRequest`](crate::MissionRequest) | [`MissionStatus`] |
//! | `POST /api/robots/{id}/mission/pause`, `…/resume` | – | [`MissionStatus`] |
//! | `POST /api/robots/{id}/mission/waypoints` | [`MissionAppend`](crate::MissionAppend) | [`MissionStatus`] |
//! | `PUT /api/robots/{id}/pose` | [`PoseReset`](crate::PoseReset) | 202 [`SetPose`](crate::SetPose) |
//! | `POST /api/missions`, `GET /api/missions`, `DELETE /api/missions/{mission_id}` | [`MissionRequest`](crate::MissionRequest) | [`MissionStatus`] (or a list) |
//!
//! Errors are [`ApiErrorBody`] with a 4xx status. Write routes take `Authorization: Bearer
//! TOKEN` when the coordinator has a token; the WebSocket takes `?token=TOKEN`.
//!
//! Request bodies and WebSocket client messages are commands: they must be JSON objects and
//! refuse unknown fields, naming the field ([`ProtoError::UnknownField`]).

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::contact::ContactEvent;
use crate::decode::Validate;
use crate::error::ProtoError;
use crate::goal::GoalStatus;
use crate::mission::MissionStatus;
use crate::pose::Pose;
use crate::robot_id::RobotId;
use crate::status::RobotStatus;
use crate::velocity::{Frame, MAX_TTL_MS, MIN_TTL_MS, VelocityGoal};

/// A robot's presence as the coordinator sees it.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RobotState {
    /// Poses arrive on time.
    Online,
    /// No pose for 3 loop periods, or the liveliness token went less than 250 ms ago (a link
    /// through a router may be flapping: the goal is kept).
    Stale,
    /// Liveliness token gone for 250 ms, or no pose for 1 s. Still listed.
    Offline,
}

/// Everything the coordinator knows about one robot.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotView {
    /// The robot.
    pub robot_id: RobotId,
    /// Presence.
    pub state: RobotState,
    /// Coordinator wall clock of the last pose or status, ms since the Unix epoch.
    pub last_seen_ms: Option<u64>,
    /// Latest odometry pose.
    pub pose: Option<Pose>,
    /// Latest simulator ground truth (simulated robots only).
    pub truth: Option<Pose>,
    /// Latest status.
    pub status: Option<RobotStatus>,
    /// Current or last goal.
    pub goal: Option<GoalStatus>,
    /// Footprint radius the coordinator keeps clear, m: the robot's own (from its status),
    /// or the default robot's until its status arrives.
    pub footprint_radius_m: f64,
    /// True while collision avoidance holds the robot back (its command differs from what
    /// its goal or teleop asked for).
    #[serde(default)]
    pub held_back: bool,
    /// Contact events the robot reported since the coordinator started.
    #[serde(default)]
    pub contacts: u64,
    /// The coordinator holds this robot's own e-stop engaged
    /// (`POST /api/robots/{id}/estop`, until `DELETE`). What the robot reports is in
    /// `status.estop`; goals are refused while either says engaged.
    #[serde(default)]
    pub estop_engaged: bool,
    /// Two robot processes are publishing under this id (poses or statuses from two
    /// incarnations interleave); goals are refused until only one is left.
    #[serde(default)]
    pub duplicate_id: bool,
    /// The spot the coordinator keeps this idle robot on, when it does: the robot makes way
    /// for others and comes back there, driven by the coordinator on its own
    /// (`DELETE /api/robots/{id}/parking` stops that). Absent for a robot that is driving a
    /// goal, teleop or mission, or that stays where it is.
    #[serde(default)]
    pub parked: Option<ParkedView>,
    /// The route round the site's obstacles the robot follows to its goal's target or its
    /// mission's waypoint: the points still ahead of it, the target last, floor frame, m.
    /// Empty while it drives straight (nothing in the way) or is not driven.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub route: Vec<[f64; 2]>,
}

/// An idle robot's parking spot ([`RobotView::parked`]).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ParkedView {
    /// The spot along floor X, m.
    pub x_m: f64,
    /// The spot along floor Y, m.
    pub y_m: f64,
    /// True while the coordinator drives the robot on its own: making way, making room, or
    /// coming back to the spot.
    pub moving: bool,
}

/// The field robots drive on: x in `[0, width_m]`, y in `[0, height_m]`, floor frame.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FieldInfo {
    /// Extent along floor X, m.
    pub width_m: f64,
    /// Extent along floor Y, m.
    pub height_m: f64,
}

/// An e-stop's state after a request: the fleet-wide one (`/api/estop`) or one robot's
/// (`/api/robots/{id}/estop`).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstopView {
    /// True while the e-stop is latched.
    pub engaged: bool,
}

/// Optional body of the e-stop routes (`/api/estop`, `/api/robots/{id}/estop`): an empty
/// body or a JSON object.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstopRequest {
    /// Free text for the log, ≤ 256 chars.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(max_length = 256))]
    pub reason: Option<String>,
}

/// The whole fleet at one instant.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetSnapshot {
    /// Every robot ever seen, sorted by id.
    pub robots: Vec<RobotView>,
    /// Field extent.
    pub field: FieldInfo,
    /// Fleet-wide e-stop.
    pub estop_engaged: bool,
    /// The robots' loop period, s (for clients that pace themselves).
    pub loop_period_s: f64,
    /// Coordinator wall clock, ms since the Unix epoch.
    pub server_time_ms: u64,
}

/// A message from the coordinator to a WebSocket client, tagged by `type`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum FleetEvent {
    /// Sent first on connect and after the client lagged: replace all state.
    Snapshot {
        /// The fleet.
        fleet: FleetSnapshot,
    },
    /// Poses (and truths) that arrived within a few ms, batched: a batch goes out 5 ms after
    /// its first sample, and a robot's second pose goes into the next batch, so a client that
    /// keeps up gets every pose (a subscription's `rate_hz` thins them).
    Poses {
        /// Odometry poses, at most one per robot, in arrival order.
        poses: Vec<Pose>,
        /// Ground truths, at most one per robot, in arrival order.
        truths: Vec<Pose>,
    },
    /// A robot's status changed (or its periodic status arrived).
    Status {
        /// The status.
        status: Box<RobotStatus>,
    },
    /// A robot's presence changed.
    RobotState {
        /// The robot.
        robot_id: RobotId,
        /// New state.
        state: RobotState,
        /// Last time it was heard from, ms since the Unix epoch.
        last_seen_ms: Option<u64>,
    },
    /// A goal changed state.
    Goal {
        /// The goal.
        goal: GoalStatus,
    },
    /// A mission changed state (accepted, active, paused, a waypoint reached, an append,
    /// or its one terminal state).
    Mission {
        /// The mission.
        mission: MissionStatus,
    },
    /// The fleet-wide e-stop changed.
    Estop {
        /// New state.
        engaged: bool,
    },
    /// A robot reported a new contact (with another robot or the wall).
    Contact {
        /// The contact.
        contact: ContactEvent,
    },
    /// Collision avoidance started or stopped holding a robot back.
    HeldBack {
        /// The robot.
        robot_id: RobotId,
        /// Whether its command now differs from what its goal or teleop asked for.
        held_back: bool,
    },
    /// A robot's route round the site's obstacles was planned (or replanned, or ended):
    /// the points ahead of it, its target last; empty when it drives straight again.
    Route {
        /// The robot.
        robot_id: RobotId,
        /// The route's points ([`RobotView::route`]).
        route: Vec<[f64; 2]>,
    },
    /// An offline robot was removed from the fleet view (`DELETE /api/robots/{id}`).
    RobotRemoved {
        /// The robot.
        robot_id: RobotId,
    },
    /// This client fell behind and skipped `missed` events; a snapshot follows.
    Lagged {
        /// Events skipped.
        missed: u64,
    },
    /// A message the client sent was rejected (the WebSocket stays open).
    Error {
        /// HTTP-like status, 4xx.
        status: u16,
        /// What went wrong.
        error: ApiErrorBody,
    },
}

/// A message from a WebSocket client to the coordinator, tagged by `type`.
///
/// A command: unknown fields are refused. It is decoded through a JSON object
/// ([`ClientMessage::try_from`]) rather than by serde's derive, because serde's
/// `deny_unknown_fields` neither sees through `#[serde(flatten)]` nor applies to the unit
/// variants of an internally tagged enum (`{"type":"resync","x":1}` would pass).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", try_from = "Map<String, Value>")]
pub enum ClientMessage {
    /// Teleop: a short-ttl velocity goal for one robot (as `POST .../velocity`).
    Velocity {
        /// Target robot.
        robot_id: RobotId,
        /// The velocity.
        #[serde(flatten)]
        velocity: TeleopRequest,
    },
    /// Ask for a fresh snapshot.
    Resync,
    /// Replace the stream subscription (what the query string set); a fresh snapshot of the
    /// subscribed robots follows.
    Subscribe {
        /// The new subscription: absent fields take their defaults.
        #[serde(flatten)]
        subscription: StreamSubscription,
    },
}

impl TryFrom<Map<String, Value>> for ClientMessage {
    type Error = serde_json::Error;

    fn try_from(mut object: Map<String, Value>) -> Result<Self, Self::Error> {
        use serde::de::Error as _;
        let kind = match object.remove("type") {
            Some(Value::String(kind)) => kind,
            Some(other) => {
                return Err(serde_json::Error::custom(format!(
                    "invalid type: `type` must be a string, got {other}"
                )));
            }
            None => return Err(serde_json::Error::missing_field("type")),
        };
        match kind.as_str() {
            "velocity" => {
                let robot_id = object
                    .remove("robot_id")
                    .ok_or_else(|| serde_json::Error::missing_field("robot_id"))?;
                Ok(ClientMessage::Velocity {
                    robot_id: serde_json::from_value(robot_id)?,
                    velocity: serde_json::from_value(Value::Object(object))?,
                })
            }
            "resync" => match object.keys().next() {
                None => Ok(ClientMessage::Resync),
                Some(field) => Err(serde_json::Error::unknown_field(field, &["type"])),
            },
            "subscribe" => Ok(ClientMessage::Subscribe {
                subscription: serde_json::from_value(Value::Object(object))?,
            }),
            other => {
                Err(serde_json::Error::unknown_variant(other, &["velocity", "resync", "subscribe"]))
            }
        }
    }
}

/// Most robot patterns in a [`StreamSubscription`] list.
pub const MAX_ROBOT_PATTERNS: usize = 256;
/// Highest per-robot rate a [`StreamSubscription`] may ask for, Hz (above every loop rate).
pub const MAX_STREAM_RATE_HZ: f64 = 1000.0;

/// What part of the live stream a WebSocket client wants: set in `/api/ws`'s query string
/// (`?robots=r1,r2&rate_hz=10&full_rate_robots=r2&truths=false&statuses=false`) and changed
/// live with the `subscribe` message. The default is everything, at every pose.
///
/// Robot patterns are robot ids where `*` stands for any run of characters and `?` for one
/// (`r1*` is r1, r10, r11, …). With `rate_hz`, each robot's poses and truths come at most that
/// often, and the latest wins: the ones in between are conflated, not queued. Robots in
/// `full_rate_robots` keep every pose (the dashboard's selected robot). Snapshots and the
/// events about one robot (state, goal, mission, contact, hold-back, removal) follow
/// `robots`; fleet-wide events always come.
///
/// A command: unknown fields are refused.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamSubscription {
    /// Robots to stream, as patterns; absent means every robot.
    #[serde(default)]
    pub robots: Option<Vec<String>>,
    /// Most poses (and truths) per robot per second, Hz in (0, 1000]; absent means every pose.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0.0, maximum = 1000.0))]
    pub rate_hz: Option<f64>,
    /// Robots (patterns) whose every pose is sent whatever `rate_hz`.
    #[serde(default)]
    pub full_rate_robots: Vec<String>,
    /// Whether ground truths are sent (default true).
    #[serde(default = "yes")]
    pub truths: bool,
    /// Whether robot statuses are sent (default true).
    #[serde(default = "yes")]
    pub statuses: bool,
}

fn yes() -> bool {
    true
}

impl Default for StreamSubscription {
    fn default() -> Self {
        Self {
            robots: None,
            rate_hz: None,
            full_rate_robots: Vec::new(),
            truths: true,
            statuses: true,
        }
    }
}

/// Whether `pattern` is a valid robot pattern: 1–64 of robot-id characters, `*` and `?`.
pub fn valid_robot_pattern(pattern: &str) -> bool {
    (1..=crate::MAX_NAME_CHARS).contains(&pattern.chars().count())
        && pattern.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '*' | '?'))
}

impl Validate for StreamSubscription {
    fn validate(&self) -> Result<(), ProtoError> {
        let robots = self.robots.as_deref().unwrap_or(&[]);
        for (field, patterns) in [("robots", robots), ("full_rate_robots", &self.full_rate_robots)]
        {
            if patterns.len() > MAX_ROBOT_PATTERNS {
                return Err(ProtoError::OutOfRange {
                    field,
                    value: patterns.len() as f64,
                    min: 0.0,
                    max: MAX_ROBOT_PATTERNS as f64,
                });
            }
            if let Some(bad) = patterns.iter().find(|p| !valid_robot_pattern(p)) {
                return Err(ProtoError::InvalidName {
                    field,
                    value: bad.chars().take(80).collect(),
                    reason: "a robot pattern is 1–64 of A–Z a–z 0–9 _ - * ?",
                });
            }
        }
        if let Some(rate_hz) = self.rate_hz {
            if !rate_hz.is_finite() {
                return Err(ProtoError::NonFinite { field: "rate_hz" });
            }
            if rate_hz <= 0.0 {
                return Err(ProtoError::NotPositive { field: "rate_hz", value: rate_hz });
            }
            if rate_hz > MAX_STREAM_RATE_HZ {
                return Err(ProtoError::OutOfRange {
                    field: "rate_hz",
                    value: rate_hz,
                    min: 0.0,
                    max: MAX_STREAM_RATE_HZ,
                });
            }
        }
        Ok(())
    }
}

/// How `/api/ws` encodes what it sends (`?encoding=`): JSON text frames (the default), or the
/// same structure as CBOR (RFC 8949) or MessagePack in binary frames, which are smaller and
/// cheaper to produce. Client messages are JSON whatever the encoding.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StreamEncoding {
    /// JSON text frames.
    #[default]
    Json,
    /// CBOR binary frames.
    Cbor,
    /// MessagePack binary frames (maps with field names).
    Msgpack,
}

/// Body of `POST /api/robots/{id}/velocity` (and the WebSocket's `velocity` message): a
/// teleop velocity. The coordinator keeps it in force for `ttl_ms`, sending it every loop
/// through collision avoidance (like a goal's controller output); the robot's watchdog stops
/// the robot 100 ms after the last one. A newer request replaces it; a goal preempts it.
///
/// A command: unknown fields are refused ([`ProtoError::UnknownField`]).
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeleopRequest {
    /// Frame of the velocity.
    pub frame: Frame,
    /// Velocity along the frame's X, m/s.
    pub vx_m_per_s: f64,
    /// Velocity along the frame's Y, m/s.
    pub vy_m_per_s: f64,
    /// Rotation rate, rad/s, counter-clockwise positive.
    pub omega_rad_per_s: f64,
    /// How long the coordinator keeps applying this velocity, ms (1 ..= 10000).
    #[cfg_attr(feature = "openapi", schema(minimum = 1, maximum = 10000))]
    #[serde(deserialize_with = "crate::decode::whole_u32")]
    pub ttl_ms: u32,
}

/// Reply of `POST /api/robots/{id}/velocity`: what was sent to the robot at once.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeleopReply {
    /// The velocity goal sent now (floor frame, after collision avoidance).
    pub sent: VelocityGoal,
    /// True when collision avoidance limited the request (`sent` differs from it).
    pub limited: bool,
    /// Until when the coordinator keeps applying the request: its wall clock, ms since the
    /// Unix epoch.
    pub until_ms: u64,
}

impl Validate for TeleopRequest {
    fn validate(&self) -> Result<(), ProtoError> {
        for (field, value) in [
            ("vx_m_per_s", self.vx_m_per_s),
            ("vy_m_per_s", self.vy_m_per_s),
            ("omega_rad_per_s", self.omega_rad_per_s),
        ] {
            if !value.is_finite() {
                return Err(ProtoError::NonFinite { field });
            }
        }
        if !(MIN_TTL_MS..=MAX_TTL_MS).contains(&self.ttl_ms) {
            return Err(ProtoError::OutOfRange {
                field: "ttl_ms",
                value: f64::from(self.ttl_ms),
                min: f64::from(MIN_TTL_MS),
                max: f64::from(MAX_TTL_MS),
            });
        }
        Ok(())
    }
}

impl Validate for ClientMessage {
    fn validate(&self) -> Result<(), ProtoError> {
        match self {
            ClientMessage::Velocity { velocity, .. } => velocity.validate(),
            ClientMessage::Resync => Ok(()),
            ClientMessage::Subscribe { subscription } => subscription.validate(),
        }
    }
}

impl Validate for EstopRequest {
    fn validate(&self) -> Result<(), ProtoError> {
        match &self.reason {
            Some(reason) if reason.chars().count() > crate::MAX_REASON_CHARS => {
                Err(ProtoError::TooLong {
                    field: "reason",
                    len: reason.chars().count(),
                    max: crate::MAX_REASON_CHARS,
                })
            }
            _ => Ok(()),
        }
    }
}

/// The JSON body of every API error: `{"error": "...", "detail": ...}`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ApiErrorBody {
    /// Short machine-readable kind, e.g. `unknown_robot`, `invalid_body`, `unauthorized`.
    pub error: String,
    /// Human-readable detail (a string, or structured data).
    pub detail: serde_json::Value,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decode::decode;

    #[test]
    fn client_messages_parse_and_validate() {
        let ok = br#"{"type":"velocity","robot_id":"r0","frame":"robot","vx_m_per_s":0.1,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":200}"#;
        let msg: ClientMessage = decode(ok).expect("valid");
        assert!(matches!(msg, ClientMessage::Velocity { .. }));
        let bad_ttl = br#"{"type":"velocity","robot_id":"r0","frame":"robot","vx_m_per_s":0.1,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":0}"#;
        assert!(decode::<ClientMessage>(bad_ttl).is_err());
        assert!(decode::<ClientMessage>(br#"{"type":"launch"}"#).is_err());
        assert!(decode::<ClientMessage>(br#"{"type":"resync"}"#).is_ok());
    }

    #[test]
    fn events_are_tagged_by_type() {
        let event = FleetEvent::Lagged { missed: 3 };
        let json = serde_json::to_string(&event).expect("serializes");
        assert_eq!(json, r#"{"type":"lagged","missed":3}"#);
        let state = FleetEvent::RobotState {
            robot_id: RobotId::new("r1").expect("id"),
            state: RobotState::Offline,
            last_seen_ms: Some(5),
        };
        let json = serde_json::to_string(&state).expect("serializes");
        assert!(json.contains(r#""type":"robot_state""#) && json.contains(r#""state":"offline""#));
    }
}
