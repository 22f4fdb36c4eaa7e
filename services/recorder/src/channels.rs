//! The channels of a recording: their topics, schemas and message encodings.
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `fleet/v1/robots/{id}/pose`, `…/truth` | `fleet.Pose` | the samples as received |
//! | `fleet/v1/robots/{id}/status` | `fleet.RobotStatus` | as received |
//! | `fleet/v1/robots/{id}/cmd_vel` | `fleet.VelocityGoal` | as received |
//! | `fleet/v1/robots/{id}/estop`, `fleet/v1/estop` | `fleet.EstopCommand` | as received |
//! | `fleet/v1/robots/{id}/contacts` | `fleet.ContactEvent` | as received |
//! | `fleet/v1/robots/{id}/ticks` | `fleet.Ticks` | as received (robots with `--publish-ticks`) |
//! | `fleet/v1/robots/{id}/alive` | `fleet.Presence` | the liveliness token appearing or going |
//! | any other key of the recorded expression | none | as received; `json` when zenoh said JSON |
//! | [`API_TOPIC`] `coordinator/api` | `fleet.ApiExchange` | write requests and responses (`fleet coordinator --record`) |
//! | [`EVENTS_TOPIC`] `coordinator/events` | `fleet.FleetEvent` | goal events (`fleet coordinator --record`) |
//! | [`TF_TOPIC`] `/foxglove/tf` | `foxglove.FrameTransform` | floor → each robot, from its odometry; map → floor once at the start, for a site on a map |
//! | `/foxglove/{id}/odometry`, `/foxglove/{id}/truth` | `foxglove.PoseInFrame` | odometry and ground truth in the floor frame |
//! | `/foxglove/{id}/scene` | `foxglove.SceneUpdate` | footprint, heading arrow, label, active goal |
//! | [`SITE_TOPIC`] `/foxglove/site` | `foxglove.SceneUpdate` | the site once at the start: its wall, obstacles (solid, outlined), keepout zones (translucent red), speed zones (translucent amber, with their limit) |
//! | [`MAP_TOPIC`] `/foxglove/map` | `foxglove.Grid` | the site's occupancy grid once at the start, for a site with one |
//!
//! Message times: `log_time` is when the recorder received the message (its own clock);
//! `publish_time` is the message's own `stamp_ms` (the sender's clock) where it has one, else
//! the receipt time. The two clocks are never compared: a sender whose clock runs ahead gives
//! `publish_time > log_time`, recorded as it came. Derived Foxglove messages are stamped with
//! the receipt time of the message they come from, so one clock rules the 3D view.

use proto::{FLEET_ESTOP_KEY, RobotId, RobotTopic, parse_robot_key};
use serde::{Deserialize, Serialize};

use crate::schemas::{MESSAGE_ENCODING, SchemaId};

/// The coordinator's write requests and their responses.
pub const API_TOPIC: &str = "coordinator/api";
/// The coordinator's goal events (its WebSocket's `goal` events, and any other event that is
/// not a copy of a zenoh sample).
pub const EVENTS_TOPIC: &str = "coordinator/events";
/// Foxglove frame transforms: floor → each robot.
pub const TF_TOPIC: &str = "/foxglove/tf";
/// The site's geometry (wall, obstacles, zones), once at the start.
pub const SITE_TOPIC: &str = "/foxglove/site";
/// The site's occupancy grid, once at the start (only for a site with one).
pub const MAP_TOPIC: &str = "/foxglove/map";
/// Foxglove frame id of the floor frame F.
pub const FLOOR_FRAME: &str = "floor";
/// Foxglove frame id of a site's map frame (a Nav2 map's own frame; the floor frame is it
/// moved by the site's `map_origin_m`).
pub const MAP_FRAME: &str = "map";

/// The `foxglove.PoseInFrame` topic of robot `id`'s odometry.
pub fn odometry_topic(id: &RobotId) -> String {
    format!("/foxglove/{id}/odometry")
}

/// The `foxglove.PoseInFrame` topic of robot `id`'s ground truth.
pub fn truth_topic(id: &RobotId) -> String {
    format!("/foxglove/{id}/truth")
}

/// The `foxglove.SceneUpdate` topic of robot `id`.
pub fn scene_topic(id: &RobotId) -> String {
    format!("/foxglove/{id}/scene")
}

/// The payload of a `fleet/v1/robots/{id}/alive` channel: the robot's liveliness token
/// appeared (`alive`) or went away.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Presence {
    /// The robot.
    pub robot_id: RobotId,
    /// `true` when the token appeared, `false` when it went away.
    pub alive: bool,
}

/// How one topic is written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelSpec {
    /// Its schema, if any.
    pub schema: Option<SchemaId>,
    /// MCAP message encoding: `json`, or the zenoh encoding of a schemaless key.
    pub message_encoding: String,
}

impl ChannelSpec {
    /// A JSON channel with `schema`.
    pub fn json(schema: SchemaId) -> Self {
        Self { schema: Some(schema), message_encoding: MESSAGE_ENCODING.to_owned() }
    }
}

/// What a fleet key carries: its schema (`None` for keys outside the fleet's key space or
/// without a payload of their own).
pub fn fleet_schema(key: &str) -> Option<SchemaId> {
    if key == FLEET_ESTOP_KEY {
        return Some(SchemaId::EstopCommand);
    }
    let (_, topic) = parse_robot_key(key).ok()?;
    match topic {
        RobotTopic::Pose | RobotTopic::Truth => Some(SchemaId::Pose),
        RobotTopic::Status => Some(SchemaId::RobotStatus),
        RobotTopic::CmdVel => Some(SchemaId::VelocityGoal),
        RobotTopic::Estop => Some(SchemaId::EstopCommand),
        RobotTopic::Contacts => Some(SchemaId::ContactEvent),
        RobotTopic::Ticks => Some(SchemaId::Ticks),
        RobotTopic::Alive => Some(SchemaId::Presence),
        // Pose resets are recorded as schemaless JSON (no JSON Schema for them yet).
        RobotTopic::Config | RobotTopic::SetPose => None,
    }
}

/// The channel of a zenoh sample on `key` whose zenoh encoding is `encoding`.
pub fn sample_channel(key: &str, encoding: &str) -> ChannelSpec {
    match fleet_schema(key) {
        Some(schema) => ChannelSpec::json(schema),
        None if encoding.starts_with("application/json") => {
            ChannelSpec { schema: None, message_encoding: MESSAGE_ENCODING.to_owned() }
        }
        None => ChannelSpec { schema: None, message_encoding: encoding.to_owned() },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fleet_keys_have_their_schemas_and_others_none() {
        let cases = [
            ("fleet/v1/robots/r0/pose", Some(SchemaId::Pose)),
            ("fleet/v1/robots/r0/truth", Some(SchemaId::Pose)),
            ("fleet/v1/robots/r0/status", Some(SchemaId::RobotStatus)),
            ("fleet/v1/robots/r0/ticks", Some(SchemaId::Ticks)),
            ("fleet/v1/robots/r0/contacts", Some(SchemaId::ContactEvent)),
            ("fleet/v1/estop", Some(SchemaId::EstopCommand)),
            ("fleet/v1/robots/r0/config", None),
            ("fleet/v1/robots/r0/set_pose", None),
            ("fleet/v1/missions/m1", None),
        ];
        for (key, schema) in cases {
            assert_eq!(fleet_schema(key), schema, "{key}");
        }
        assert_eq!(sample_channel("fleet/v1/other", "application/json").message_encoding, "json");
        assert_eq!(sample_channel("fleet/v1/other", "zenoh/bytes").message_encoding, "zenoh/bytes");
    }
}
