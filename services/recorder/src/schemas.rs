//! The schema of every recorded channel, by name: JSON Schemas for MCAP's `jsonschema`
//! schema encoding.
//!
//! The fleet's own types are generated from their `utoipa` schemas (the ones the
//! coordinator's OpenAPI 3.1 document uses, which are JSON Schema 2020-12): the types a schema
//! refers to go under `$defs`, and its references point there, so each schema stands alone.
//! Foxglove's message types are Foxglove's published JSON Schemas, kept as data in
//! `schemas/foxglove/` (the schema names, `foxglove.FrameTransform`, `foxglove.PoseInFrame`,
//! `foxglove.SceneUpdate` and `foxglove.Grid`, are what Foxglove recognises them by).

use serde_json::{Map, Value};
use utoipa::ToSchema;

/// MCAP schema encoding of every schema here.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// MCAP message encoding of every channel with a schema.
pub const MESSAGE_ENCODING: &str = "json";

/// A recorded message type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SchemaId {
    /// [`proto::Pose`]: `…/pose` and `…/truth`.
    Pose,
    /// [`proto::RobotStatus`]: `…/status`.
    RobotStatus,
    /// [`proto::VelocityGoal`]: `…/cmd_vel`.
    VelocityGoal,
    /// [`proto::EstopCommand`]: `…/estop` and `fleet/v1/estop`.
    EstopCommand,
    /// [`proto::ContactEvent`]: `…/contacts`.
    ContactEvent,
    /// [`proto::Ticks`]: `…/ticks`.
    Ticks,
    /// [`crate::channels::Presence`]: a robot's liveliness token appearing or going.
    Presence,
    /// [`proto::ApiExchange`]: the coordinator's write API, request and response.
    ApiExchange,
    /// [`proto::FleetEvent`]: the coordinator's goal (and later mission) events.
    FleetEvent,
    /// `foxglove.FrameTransform`.
    FrameTransform,
    /// `foxglove.PoseInFrame`.
    PoseInFrame,
    /// `foxglove.SceneUpdate`.
    SceneUpdate,
    /// `foxglove.Grid`.
    Grid,
}

impl SchemaId {
    /// Every schema.
    pub const ALL: [SchemaId; 13] = [
        SchemaId::Pose,
        SchemaId::RobotStatus,
        SchemaId::VelocityGoal,
        SchemaId::EstopCommand,
        SchemaId::ContactEvent,
        SchemaId::Ticks,
        SchemaId::Presence,
        SchemaId::ApiExchange,
        SchemaId::FleetEvent,
        SchemaId::FrameTransform,
        SchemaId::PoseInFrame,
        SchemaId::SceneUpdate,
        SchemaId::Grid,
    ];

    /// The schema's name in the file: `fleet.Pose`, …, `foxglove.SceneUpdate`.
    pub fn name(self) -> &'static str {
        match self {
            SchemaId::Pose => "fleet.Pose",
            SchemaId::RobotStatus => "fleet.RobotStatus",
            SchemaId::VelocityGoal => "fleet.VelocityGoal",
            SchemaId::EstopCommand => "fleet.EstopCommand",
            SchemaId::ContactEvent => "fleet.ContactEvent",
            SchemaId::Ticks => "fleet.Ticks",
            SchemaId::Presence => "fleet.Presence",
            SchemaId::ApiExchange => "fleet.ApiExchange",
            SchemaId::FleetEvent => "fleet.FleetEvent",
            SchemaId::FrameTransform => "foxglove.FrameTransform",
            SchemaId::PoseInFrame => "foxglove.PoseInFrame",
            SchemaId::SceneUpdate => "foxglove.SceneUpdate",
            SchemaId::Grid => "foxglove.Grid",
        }
    }

    /// The JSON Schema text.
    pub fn data(self) -> String {
        match self {
            SchemaId::Pose => json_schema::<proto::Pose>(self),
            SchemaId::RobotStatus => json_schema::<proto::RobotStatus>(self),
            SchemaId::VelocityGoal => json_schema::<proto::VelocityGoal>(self),
            SchemaId::EstopCommand => json_schema::<proto::EstopCommand>(self),
            SchemaId::ContactEvent => json_schema::<proto::ContactEvent>(self),
            SchemaId::Ticks => json_schema::<proto::Ticks>(self),
            SchemaId::Presence => json_schema::<crate::channels::Presence>(self),
            SchemaId::ApiExchange => json_schema::<proto::ApiExchange>(self),
            SchemaId::FleetEvent => json_schema::<proto::FleetEvent>(self),
            SchemaId::FrameTransform => FRAME_TRANSFORM.to_owned(),
            SchemaId::PoseInFrame => POSE_IN_FRAME.to_owned(),
            SchemaId::SceneUpdate => SCENE_UPDATE.to_owned(),
            SchemaId::Grid => GRID.to_owned(),
        }
    }
}

/// Foxglove's `foxglove.FrameTransform` JSON Schema.
const FRAME_TRANSFORM: &str = include_str!("../schemas/foxglove/FrameTransform.json");
/// Foxglove's `foxglove.PoseInFrame` JSON Schema.
const POSE_IN_FRAME: &str = include_str!("../schemas/foxglove/PoseInFrame.json");
/// Foxglove's `foxglove.SceneUpdate` JSON Schema.
const SCENE_UPDATE: &str = include_str!("../schemas/foxglove/SceneUpdate.json");
/// Foxglove's `foxglove.Grid` JSON Schema.
const GRID: &str = include_str!("../schemas/foxglove/Grid.json");

/// Prefix of utoipa's references, which point into an OpenAPI document's components.
const OPENAPI_REF_PREFIX: &str = "#/components/schemas/";

/// `T`'s schema as a standalone JSON Schema 2020-12 document titled `id`'s name.
fn json_schema<T: ToSchema>(id: SchemaId) -> String {
    let mut referenced = Vec::new();
    T::schemas(&mut referenced);
    let mut defs = Map::new();
    for (name, schema) in referenced {
        defs.insert(name, serde_json::to_value(schema).unwrap_or(Value::Bool(true)));
    }
    let mut root = serde_json::to_value(T::schema()).unwrap_or(Value::Bool(true));
    if let Value::Object(object) = &mut root {
        object.insert(
            "$schema".into(),
            Value::String("https://json-schema.org/draft/2020-12/schema".into()),
        );
        object.insert("title".into(), Value::String(id.name().into()));
        if !defs.is_empty() {
            object.insert("$defs".into(), Value::Object(defs));
        }
    }
    point_refs_at_defs(&mut root);
    root.to_string()
}

/// Rewrites every `$ref` into the OpenAPI components as a reference into `$defs`.
fn point_refs_at_defs(value: &mut Value) {
    match value {
        Value::Object(object) => {
            for (key, child) in object.iter_mut() {
                if key == "$ref"
                    && let Value::String(reference) = child
                    && let Some(name) = reference.strip_prefix(OPENAPI_REF_PREFIX)
                {
                    *reference = format!("#/$defs/{name}");
                } else {
                    point_refs_at_defs(child);
                }
            }
        }
        Value::Array(items) => items.iter_mut().for_each(point_refs_at_defs),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every `$ref` in `value`.
    fn refs(value: &Value, out: &mut Vec<String>) {
        match value {
            Value::Object(object) => {
                for (key, child) in object {
                    match (key.as_str(), child) {
                        ("$ref", Value::String(reference)) => out.push(reference.clone()),
                        _ => refs(child, out),
                    }
                }
            }
            Value::Array(items) => items.iter().for_each(|item| refs(item, out)),
            _ => {}
        }
    }

    #[test]
    fn every_schema_is_a_standalone_json_schema_with_its_name() {
        for id in SchemaId::ALL {
            let schema: Value = serde_json::from_str(&id.data()).expect("schema is JSON");
            let title = schema["title"].as_str().unwrap_or_default();
            assert!(title == id.name(), "{id:?}: title {title:?}");
            let mut found = Vec::new();
            refs(&schema, &mut found);
            for reference in found {
                let name = reference.strip_prefix("#/$defs/");
                let resolved = name.and_then(|name| schema["$defs"].get(name));
                assert!(resolved.is_some(), "{id:?}: unresolved {reference}");
            }
        }
    }

    #[test]
    fn the_fleet_schemas_name_the_wire_fields() {
        let status: Value = serde_json::from_str(&SchemaId::RobotStatus.data()).expect("json");
        for field in ["robot_id", "motor_powers", "config", "replay"] {
            assert!(status["properties"].get(field).is_some(), "status lacks {field}");
        }
        let config = &status["$defs"]["RobotConfig"]["properties"];
        assert!(config.get("footprint_radius_m").is_some(), "{config}");
        let ticks: Value = serde_json::from_str(&SchemaId::Ticks.data()).expect("json");
        for field in ["seq", "dt_s", "d0", "d3"] {
            assert!(ticks["properties"].get(field).is_some(), "ticks lack {field}");
        }
    }
}
