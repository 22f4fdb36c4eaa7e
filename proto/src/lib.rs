//! Wire protocol of the fleet service: the versioned zenoh key space and the JSON messages
//! that travel on it.
//!
//! This crate is the fleet's one serializable boundary. Every key is built and parsed in
//! [`keys`]; every payload is a type of this crate, decoded with [`decode()`] (which also
//! validates it) and encoded with [`encode`]. Units and frames are in the field names
//! (`x_m`, `omega_rad_per_s`, `ttl_ms`) and follow ARCHITECTURE.md ("Conventions"): floor
//! frame F, robot frame R (+Y forward, +X right), heading = angle from F to R,
//! counter-clockwise.
//! Every message is a JSON object (arrays and scalars are refused, so serde's positional form
//! of a struct never decodes) and every required field must be there. Unknown fields:
//! - **commands refuse them**, naming the field ([`ProtoError::UnknownField`]): a misspelt
//!   `tolerance` for `tolerance_m` must not be dropped without a word. Commands are
//!   [`VelocityGoal`] (`cmd_vel`), [`EstopCommand`] (`estop`), [`SetPose`] (`set_pose`), and
//!   the coordinator's request bodies and WebSocket client messages ([`DriveGoal`],
//!   [`TeleopRequest`], [`EstopRequest`], [`ClientMessage`], [`MissionRequest`],
//!   [`MissionAppend`], [`PoseReset`]);
//! - **reports and configurations ignore them**, for forward compatibility (an older fleet
//!   reads a newer robot): [`Pose`], [`RobotStatus`], [`RobotConfig`] (as JSON; its TOML file
//!   refuses unknown keys, see [`config`]), [`ContactEvent`], [`GoalStatus`],
//!   [`MissionStatus`], [`LeaderNotice`] and the coordinator's views and events.
//!
//! # Key space
//!
//! `{id}` is a [`RobotId`]; per-robot keys are built with [`robot_key`], matched with
//! [`robot_wildcard`] and parsed with [`parse_robot_key`].
//!
//! | key | payload | direction |
//! |---|---|---|
//! | `fleet/v1/robots/{id}/pose` | [`Pose`] JSON (odometry) | robot → fleet, every loop |
//! | `fleet/v1/robots/{id}/truth` | [`Pose`] JSON (ground truth) | simulator → fleet |
//! | `fleet/v1/robots/{id}/status` | [`RobotStatus`] JSON | robot → fleet, a few Hz |
//! | `fleet/v1/robots/{id}/alive` | liveliness token, no payload | robot → fleet (presence) |
//! | `fleet/v1/robots/{id}/cmd_vel` | [`VelocityGoal`] JSON | coordinator / operator → robot |
//! | `fleet/v1/robots/{id}/estop` | [`EstopCommand`] JSON | operator / coordinator → one robot |
//! | `fleet/v1/robots/{id}/config` | queryable, replies [`RobotConfig`] JSON | fleet asks (`get`), robot answers |
//! | `fleet/v1/robots/{id}/contacts` | [`ContactEvent`] JSON | robot → fleet, at each new contact |
//! | `fleet/v1/robots/{id}/ticks` | [`Ticks`] JSON (raw encoder deltas) | robot → fleet, every loop, only with `--publish-ticks` |
//! | `fleet/v1/robots/{id}/set_pose` | [`SetPose`] JSON | coordinator → robot (odometry pose reset) |
//! | [`FLEET_ESTOP_KEY`] `fleet/v1/estop` | [`EstopCommand`] JSON | operator / coordinator → every robot |
//! | [`COORDINATOR_LEADER_KEY`] `fleet/v1/coordinator/leader` | [`LeaderNotice`] JSON | leading coordinator → every robot, at takeover and every 0.5 s (failover only) |
//!
//! [`DriveGoal`] and [`GoalStatus`] are the coordinator's goal API types; they are not
//! published on a zenoh key of their own. [`ApiExchange`] (a write request to the
//! coordinator's API and its response) is not on zenoh either: the coordinator hands it to an
//! in-process observer, the recorder of `fleet coordinator --record`.
//!
//! A status with [`RobotStatus::replay`] set comes from `fleet play` republishing a
//! recording, not from a robot: the coordinator refuses goals and teleop to that id.
//!
//! # Layout
//!
//! - [`keys`]: the key space. [`robot_id`]: [`RobotId`] and the name rules.
//! - [`pose`], [`velocity`], [`estop`], [`status`], [`config`], [`goal`], [`contact`],
//!   [`ticks`], [`api_exchange`], [`leader`]: one wire type each
//!   (with its enums). Each type has an `EXAMPLE_JSON` constant, shown in its docs and
//!   checked by its tests (the files in `proto/wire_examples/`).
//! - [`hardware`]: [`HardwareStatus`], a serial robot's motor-controller link, inside its
//!   status ([`RobotStatus::hardware`]; `None` for a simulated robot).
//! - [`mission`]: missions (waypoints, updates, progress) and the pose reset.
//! - [`fleet`]: the coordinator's fleet view, WebSocket events and REST bodies.
//! - [`decode`](mod@decode): [`Validate`], [`decode()`], [`encode`]. [`error`]: [`ProtoError`].

/// Expands to the text of `proto/wire_examples/{file}`, shared by a type's docs and tests.
macro_rules! wire_example {
    ($file:literal) => {
        include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/wire_examples/", $file))
    };
}

pub mod api_exchange;
pub mod config;
pub mod contact;
pub mod decode;
pub mod error;
pub mod estop;
pub mod fleet;
pub mod goal;
pub mod hardware;
pub mod keys;
pub mod leader;
pub mod mission;
pub mod pose;
pub mod robot_id;
pub mod site;
pub mod status;
pub mod ticks;
pub mod velocity;

pub use api_exchange::ApiExchange;
pub use config::{MAX_FOOTPRINT_RADIUS_M, RobotConfig};
pub use contact::{ContactEvent, ContactWith};
pub use decode::{MAX_REASON_CHARS, Validate, decode, encode};
pub use error::ProtoError;
pub use estop::EstopCommand;
pub use fleet::{
    ApiErrorBody, ClientMessage, EstopRequest, EstopView, FieldInfo, FleetEvent, FleetSnapshot,
    MAX_ROBOT_PATTERNS, MAX_STREAM_RATE_HZ, ParkedView, RobotState, RobotView, StreamEncoding,
    StreamSubscription, TeleopReply, TeleopRequest, valid_robot_pattern,
};
pub use goal::{DriveGoal, GoalState, GoalStatus};
pub use hardware::HardwareStatus;
pub use keys::{
    ALL_ROBOT_TOPICS_WILDCARD, COORDINATOR_LEADER_KEY, FLEET_ESTOP_KEY, KEY_PREFIX, RobotTopic,
    parse_robot_key, robot_key, robot_key_topic, robot_wildcard,
};
pub use leader::LeaderNotice;
pub use mission::{
    DEFAULT_WAYPOINT_TOLERANCE_M, Forever, MAX_DWELL_S, MAX_MISSION_ROUNDS, MAX_MISSION_WAYPOINTS,
    MAX_QUEUED_MISSIONS, MissionAppend, MissionRequest, MissionState, MissionStatus, PoseReset,
    Repeat, SetPose, Waypoint,
};
pub use pose::{MAX_INCARNATION, Pose, new_incarnation};
pub use robot_id::{DEFAULT_SENDER, MAX_NAME_CHARS, NAME_PATTERN, RobotId, validate_sender};
pub use site::{GridView, SitePolygon, SiteView, SpeedZoneView};
pub use status::{EstopState, RobotStatus, WatchdogState};
pub use ticks::Ticks;
pub use velocity::{Frame, MAX_TTL_MS, MIN_TTL_MS, VelocityGoal};
