//! Foxglove-native messages derived from the fleet's own: a pure state machine, no I/O.
//!
//! For each robot: a `foxglove.FrameTransform` floor → robot from every odometry pose (yaw as
//! a quaternion about +z), a `foxglove.PoseInFrame` for its odometry and its truth, and a
//! `foxglove.SceneUpdate` with its footprint (a disc of the status's `footprint_radius_m`,
//! [`DEFAULT_FOOTPRINT_RADIUS_M`] until a status says otherwise), a heading arrow along the
//! robot's front (its +Y), its id, and its active goal (from the coordinator's goal events).
//! The robot's entity lives in the robot's own frame (`frame_locked`), so it moves with the
//! transforms and is sent again only when the footprint or the goal changes. Foxglove's 3D
//! panel shows the fleet moving on the site with no setup: fixed frame `floor`.
//!
//! The site, once at the start ([`site_messages`]): a `foxglove.SceneUpdate` of its wall,
//! obstacles, keepout and speed zones, and its occupancy grid as a `foxglove.Grid`.

use std::collections::BTreeMap;
use std::f64::consts::FRAC_PI_2;

use proto::{GoalStatus, Pose, RobotId, RobotStatus};
use serde::Serialize;

use crate::channels::{FLOOR_FRAME, TF_TOPIC, odometry_topic, scene_topic, truth_topic};
use crate::schemas::SchemaId;

mod site;

pub use site::{
    GRID_CELL_STRIDE, GRID_FIELDS, OBSTACLE_HEIGHT_M, grid_cell_colour, site_messages, triangulate,
};

/// Footprint radius drawn before a robot's status arrives (or when it has none), in m: the
/// default chassis's (see `proto::RobotConfig::footprint_radius_m`).
pub const DEFAULT_FOOTPRINT_RADIUS_M: f64 = 0.23;

/// Height of the drawn footprint disc, in m.
const FOOTPRINT_HEIGHT_M: f64 = 0.05;

/// One derived message: its topic, schema and JSON payload.
#[derive(Debug, Clone, PartialEq)]
pub struct Derived {
    /// Channel topic.
    pub topic: String,
    /// Its Foxglove schema.
    pub schema: SchemaId,
    /// JSON.
    pub payload: Vec<u8>,
}

/// `foxglove` `time`: seconds and nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: u64,
    /// Nanoseconds, `0..1e9`.
    pub nsec: u32,
}

impl Time {
    /// From nanoseconds since the Unix epoch.
    pub fn from_ns(ns: u64) -> Self {
        Time { sec: ns / 1_000_000_000, nsec: (ns % 1_000_000_000) as u32 }
    }
}

/// `foxglove.Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Vector3 {
    /// x, m.
    pub x: f64,
    /// y, m.
    pub y: f64,
    /// z, m.
    pub z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// The rotation by `yaw_rad` about +z (counter-clockwise seen from above).
pub fn yaw_quaternion(yaw_rad: f64) -> Quaternion {
    let (sin, cos) = (yaw_rad / 2.0).sin_cos();
    Quaternion { x: 0.0, y: 0.0, z: sin, w: cos }
}

/// `foxglove.Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct FoxPose {
    position: Vector3,
    orientation: Quaternion,
}

impl FoxPose {
    fn planar(x_m: f64, y_m: f64, z_m: f64, yaw_rad: f64) -> Self {
        FoxPose {
            position: Vector3 { x: x_m, y: y_m, z: z_m },
            orientation: yaw_quaternion(yaw_rad),
        }
    }
}

/// `foxglove.Color`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

const ROBOT_COLOR: Color = Color { r: 0.16, g: 0.47, b: 0.87, a: 0.6 };
const HEADING_COLOR: Color = Color { r: 1.0, g: 0.55, b: 0.0, a: 1.0 };
const GOAL_COLOR: Color = Color { r: 0.18, g: 0.75, b: 0.3, a: 0.5 };
const LABEL_COLOR: Color = Color { r: 1.0, g: 1.0, b: 1.0, a: 1.0 };

/// `foxglove.FrameTransform`.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct FrameTransform {
    timestamp: Time,
    parent_frame_id: String,
    child_frame_id: String,
    translation: Vector3,
    rotation: Quaternion,
}

/// `foxglove.PoseInFrame`.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct PoseInFrame {
    timestamp: Time,
    frame_id: String,
    pose: FoxPose,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
struct Arrow {
    pose: FoxPose,
    shaft_length: f64,
    shaft_diameter: f64,
    head_length: f64,
    head_diameter: f64,
    color: Color,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
struct Cylinder {
    pose: FoxPose,
    size: Vector3,
    bottom_scale: f64,
    top_scale: f64,
    color: Color,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
struct Text {
    pose: FoxPose,
    billboard: bool,
    font_size: f64,
    scale_invariant: bool,
    color: Color,
    text: String,
}

/// `foxglove.TriangleListPrimitive`: every three `indices` (into `points`) are a triangle.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct Triangles {
    pose: FoxPose,
    points: Vec<Vector3>,
    color: Color,
    colors: Vec<Color>,
    indices: Vec<u32>,
}

/// `foxglove.KeyValuePair`.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct KeyValue {
    key: String,
    value: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
struct Line {
    #[serde(rename = "type")]
    line_type: u8,
    pose: FoxPose,
    thickness: f64,
    scale_invariant: bool,
    points: Vec<Vector3>,
    color: Color,
    colors: Vec<Color>,
    indices: Vec<u32>,
}

/// `foxglove.SceneEntity`, with every primitive list present (empty when unused).
#[derive(Debug, Clone, PartialEq, Serialize)]
struct Entity {
    timestamp: Time,
    frame_id: String,
    id: String,
    lifetime: Time,
    frame_locked: bool,
    metadata: Vec<KeyValue>,
    arrows: Vec<Arrow>,
    cubes: Vec<serde_json::Value>,
    spheres: Vec<serde_json::Value>,
    cylinders: Vec<Cylinder>,
    lines: Vec<Line>,
    triangles: Vec<Triangles>,
    texts: Vec<Text>,
    models: Vec<serde_json::Value>,
}

impl Entity {
    fn new(timestamp: Time, frame_id: &str, id: String, frame_locked: bool) -> Self {
        Entity {
            timestamp,
            frame_id: frame_id.to_owned(),
            id,
            lifetime: Time { sec: 0, nsec: 0 },
            frame_locked,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres: Vec::new(),
            cylinders: Vec::new(),
            lines: Vec::new(),
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }
    }
}

/// `foxglove.SceneEntityDeletion` of one id (`type` 0, `MATCHING_ID`).
#[derive(Debug, Clone, PartialEq, Serialize)]
struct Deletion {
    timestamp: Time,
    #[serde(rename = "type")]
    deletion_type: u8,
    id: String,
}

/// `foxglove.SceneUpdate`.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct SceneUpdate {
    deletions: Vec<Deletion>,
    entities: Vec<Entity>,
}

/// What the scene shows of one robot.
#[derive(Debug, Clone, PartialEq)]
struct RobotScene {
    footprint_radius_m: f64,
    goal: Option<proto::DriveGoal>,
}

/// The derivation state: what each robot's scene shows now.
#[derive(Debug, Clone, Default)]
pub struct Deriver {
    robots: BTreeMap<RobotId, RobotScene>,
}

impl Deriver {
    /// A deriver that has seen no robot yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// An odometry pose arrived at `log_time_ns`: its transform and `PoseInFrame`, and the
    /// robot's scene the first time it is seen.
    pub fn on_pose(&mut self, pose: &Pose, log_time_ns: u64, out: &mut Vec<Derived>) {
        let timestamp = Time::from_ns(log_time_ns);
        let transform = FrameTransform {
            timestamp,
            parent_frame_id: FLOOR_FRAME.to_owned(),
            child_frame_id: pose.robot_id.to_string(),
            translation: Vector3 { x: pose.x_m, y: pose.y_m, z: 0.0 },
            rotation: yaw_quaternion(pose.heading_rad),
        };
        push(out, TF_TOPIC.to_owned(), SchemaId::FrameTransform, &transform);
        push(
            out,
            odometry_topic(&pose.robot_id),
            SchemaId::PoseInFrame,
            &pose_in_floor(pose, timestamp),
        );
        if !self.robots.contains_key(&pose.robot_id) {
            let robot = RobotScene { footprint_radius_m: DEFAULT_FOOTPRINT_RADIUS_M, goal: None };
            self.robots.insert(pose.robot_id.clone(), robot);
            self.push_scene(&pose.robot_id, timestamp, out);
        }
    }

    /// A ground-truth pose arrived: its `PoseInFrame`.
    pub fn on_truth(&mut self, truth: &Pose, log_time_ns: u64, out: &mut Vec<Derived>) {
        let timestamp = Time::from_ns(log_time_ns);
        push(
            out,
            truth_topic(&truth.robot_id),
            SchemaId::PoseInFrame,
            &pose_in_floor(truth, timestamp),
        );
    }

    /// A status arrived: the scene again when the footprint changed.
    pub fn on_status(&mut self, status: &RobotStatus, log_time_ns: u64, out: &mut Vec<Derived>) {
        let radius = status.config.footprint_radius_m;
        let robot = self
            .robots
            .entry(status.robot_id.clone())
            .or_insert(RobotScene { footprint_radius_m: f64::NAN, goal: None });
        if robot.footprint_radius_m != radius {
            robot.footprint_radius_m = radius;
            self.push_scene(&status.robot_id, Time::from_ns(log_time_ns), out);
        }
    }

    /// A goal changed state (a coordinator event): the scene shows it while it is live.
    pub fn on_goal(&mut self, goal: &GoalStatus, log_time_ns: u64, out: &mut Vec<Derived>) {
        let live = (!goal.state.is_terminal()).then(|| goal.goal.clone());
        let robot = self
            .robots
            .entry(goal.robot_id.clone())
            .or_insert(RobotScene { footprint_radius_m: DEFAULT_FOOTPRINT_RADIUS_M, goal: None });
        if robot.goal != live {
            robot.goal = live;
            self.push_scene(&goal.robot_id, Time::from_ns(log_time_ns), out);
        }
    }

    /// The robot's whole scene: its entity, and its goal's entity or that entity's deletion
    /// (so the last message of the topic alone is the full picture, as Foxglove needs when it
    /// seeks).
    fn push_scene(&self, id: &RobotId, timestamp: Time, out: &mut Vec<Derived>) {
        let Some(robot) = self.robots.get(id) else { return };
        let radius = robot.footprint_radius_m;
        let mut body = Entity::new(timestamp, id.as_str(), id.to_string(), true);
        body.cylinders.push(Cylinder {
            pose: FoxPose::planar(0.0, 0.0, FOOTPRINT_HEIGHT_M / 2.0, 0.0),
            size: Vector3 { x: 2.0 * radius, y: 2.0 * radius, z: FOOTPRINT_HEIGHT_M },
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: ROBOT_COLOR,
        });
        // The robot's front is its +Y; a Foxglove arrow points along its pose's +X.
        body.arrows
            .push(heading_arrow(FoxPose::planar(0.0, 0.0, FOOTPRINT_HEIGHT_M, FRAC_PI_2), radius));
        body.texts.push(Text {
            pose: FoxPose::planar(0.0, 0.0, 3.0 * FOOTPRINT_HEIGHT_M, 0.0),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: LABEL_COLOR,
            text: id.to_string(),
        });
        let goal_id = format!("{id}/goal");
        let mut update = SceneUpdate { deletions: Vec::new(), entities: vec![body] };
        match &robot.goal {
            Some(goal) => {
                let mut marker = Entity::new(timestamp, FLOOR_FRAME, goal_id, false);
                marker.cylinders.push(Cylinder {
                    pose: FoxPose::planar(goal.x_m, goal.y_m, 0.005, 0.0),
                    size: Vector3 { x: 2.0 * radius, y: 2.0 * radius, z: 0.01 },
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: GOAL_COLOR,
                });
                let pose = FoxPose::planar(goal.x_m, goal.y_m, 0.01, goal.heading_rad + FRAC_PI_2);
                marker.arrows.push(Arrow { color: GOAL_COLOR, ..heading_arrow(pose, radius) });
                update.entities.push(marker);
            }
            None => update.deletions.push(Deletion { timestamp, deletion_type: 0, id: goal_id }),
        }
        push(out, scene_topic(id), SchemaId::SceneUpdate, &update);
    }
}

fn heading_arrow(pose: FoxPose, radius_m: f64) -> Arrow {
    Arrow {
        pose,
        shaft_length: 0.7 * radius_m,
        shaft_diameter: 0.2 * radius_m,
        head_length: 0.4 * radius_m,
        head_diameter: 0.4 * radius_m,
        color: HEADING_COLOR,
    }
}

fn pose_in_floor(pose: &Pose, timestamp: Time) -> PoseInFrame {
    PoseInFrame {
        timestamp,
        frame_id: FLOOR_FRAME.to_owned(),
        pose: FoxPose::planar(pose.x_m, pose.y_m, 0.0, pose.heading_rad),
    }
}

/// `message` serialized. These plain structs of numbers and strings always serialize.
fn derived(topic: String, schema: SchemaId, message: &impl Serialize) -> Option<Derived> {
    let payload = serde_json::to_vec(message).ok()?;
    Some(Derived { topic, schema, payload })
}

fn push(out: &mut Vec<Derived>, topic: String, schema: SchemaId, message: &impl Serialize) {
    out.extend(derived(topic, schema, message));
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    fn pose(id: &str, x: f64, y: f64, heading: f64) -> Pose {
        let mut pose: Pose = proto::decode(Pose::EXAMPLE_JSON.as_bytes()).expect("example");
        pose.robot_id = RobotId::new(id).expect("id");
        (pose.x_m, pose.y_m, pose.heading_rad) = (x, y, heading);
        pose
    }

    fn json(derived: &Derived) -> Value {
        serde_json::from_slice(&derived.payload).expect("json")
    }

    #[test]
    fn a_pose_gives_a_transform_a_pose_in_frame_and_the_first_scene() {
        let mut deriver = Deriver::new();
        let mut out = Vec::new();
        deriver.on_pose(&pose("r0", 1.0, 2.0, 2.5), 1_500_000_000, &mut out);
        let topics: Vec<&str> = out.iter().map(|d| d.topic.as_str()).collect();
        assert_eq!(topics, [TF_TOPIC, "/foxglove/r0/odometry", "/foxglove/r0/scene"]);
        let tf = json(&out[0]);
        assert_eq!(tf["child_frame_id"], "r0");
        assert_eq!(tf["timestamp"]["sec"], 1);
        assert_eq!(tf["timestamp"]["nsec"], 500_000_000);
        let (z, w) = (tf["rotation"]["z"].as_f64(), tf["rotation"]["w"].as_f64());
        let yaw = 2.0 * z.unwrap_or(f64::NAN).atan2(w.unwrap_or(f64::NAN));
        assert!((yaw - 2.5).abs() < 1e-12, "{yaw}");
        let scene = json(&out[2]);
        let cylinder = &scene["entities"][0]["cylinders"][0];
        assert_eq!(cylinder["size"]["x"], 2.0 * DEFAULT_FOOTPRINT_RADIUS_M);
        assert_eq!(scene["deletions"][0]["id"], "r0/goal");
        out.clear();
        deriver.on_pose(&pose("r0", 1.1, 2.0, 2.5), 1_525_000_000, &mut out);
        assert_eq!(out.len(), 2, "the scene is not sent again for a pose");
    }

    #[test]
    fn the_scene_follows_the_footprint_and_the_goal() {
        let mut deriver = Deriver::new();
        let mut out = Vec::new();
        deriver.on_pose(&pose("r0", 1.0, 2.0, 0.0), 0, &mut out);
        out.clear();
        let mut status: RobotStatus =
            proto::decode(RobotStatus::EXAMPLE_JSON.as_bytes()).expect("example");
        status.robot_id = RobotId::new("r0").expect("id");
        deriver.on_status(&status, 1, &mut out);
        assert!(out.is_empty(), "same footprint as the default: nothing new");
        status.config.footprint_radius_m = 0.3;
        deriver.on_status(&status, 2, &mut out);
        assert_eq!(json(&out[0])["entities"][0]["cylinders"][0]["size"]["y"], 0.6);
        out.clear();
        let mut goal: GoalStatus =
            proto::decode(GoalStatus::EXAMPLE_JSON.as_bytes()).expect("example");
        goal.robot_id = RobotId::new("r0").expect("id");
        goal.state = proto::GoalState::Active;
        deriver.on_goal(&goal, 3, &mut out);
        let scene = json(&out[0]);
        assert_eq!(scene["entities"][1]["id"], "r0/goal");
        assert_eq!(scene["entities"][1]["cylinders"][0]["pose"]["position"]["x"], goal.goal.x_m);
        out.clear();
        goal.state = proto::GoalState::Succeeded;
        deriver.on_goal(&goal, 4, &mut out);
        let scene = json(&out[0]);
        assert_eq!(scene["entities"].as_array().map(Vec::len), Some(1));
        assert_eq!(scene["deletions"][0]["id"], "r0/goal");
    }
}
