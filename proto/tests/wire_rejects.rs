//! Table-driven rejection tests: every bad input goes through the one helper [`check`],
//! which asserts the error kind, the field it names and (optionally) a message fragment.

use proto::{
    ClientMessage, DriveGoal, EstopCommand, EstopRequest, GoalStatus, Pose, ProtoError,
    RobotConfig, RobotStatus, TeleopRequest, Validate, VelocityGoal, decode,
};
use serde::de::DeserializeOwned;
use serde_json::Value;

/// Speed limit used by the `cmd_vel` cases, in m/s.
const MAX_SPEED_M_PER_S: f64 = 1.0;
/// Rotation limit used by the `cmd_vel` cases, in rad/s.
const MAX_OMEGA_RAD_PER_S: f64 = 2.0;

/// How a case's bytes are decoded.
type Decoder = fn(&[u8]) -> Result<(), ProtoError>;

/// Plain [`decode`] into `T`.
fn decode_as<T: DeserializeOwned + Validate>(bytes: &[u8]) -> Result<(), ProtoError> {
    decode::<T>(bytes).map(drop)
}

/// What a robot does with `cmd_vel`: decode, then check against its limits.
fn cmd_vel_for_robot(bytes: &[u8]) -> Result<(), ProtoError> {
    decode::<VelocityGoal>(bytes)?.validate_limits(MAX_SPEED_M_PER_S, MAX_OMEGA_RAD_PER_S)
}

/// One bad input and the error it must produce.
struct Case {
    name: &'static str,
    decoder: Decoder,
    bytes: Vec<u8>,
    kind: &'static str,
    field: Option<&'static str>,
    message_contains: Option<&'static str>,
}

/// The single helper: decodes every case and checks its error.
fn check(cases: &[Case]) {
    let mut failures = Vec::new();
    for case in cases {
        match (case.decoder)(&case.bytes) {
            Ok(()) => failures.push(format!("{}: accepted", case.name)),
            Err(error) => {
                let message = error.to_string();
                let message_ok =
                    case.message_contains.is_none_or(|fragment| message.contains(fragment));
                if error.kind() != case.kind || error.field() != case.field || !message_ok {
                    failures.push(format!(
                        "{}: got kind {:?} field {:?} message {message:?}; expected kind {:?} field {:?} message containing {:?}",
                        case.name,
                        error.kind(),
                        error.field(),
                        case.kind,
                        case.field,
                        case.message_contains
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// `example` with `field` removed.
fn without(example: &str, field: &str) -> Vec<u8> {
    let mut value: Value = serde_json::from_str(example).unwrap_or(Value::Null);
    if let Some(object) = value.as_object_mut() {
        object.remove(field);
    }
    value.to_string().into_bytes()
}

/// `example` with `field` set to the raw JSON text `raw` (which may be invalid JSON).
fn with_raw(example: &str, field: &str, raw: &str) -> Vec<u8> {
    let rest = String::from_utf8(without(example, field)).unwrap_or_default();
    let rest = rest.strip_prefix('{').unwrap_or(&rest);
    let separator = if rest == "}" { "" } else { "," };
    format!("{{\"{field}\":{raw}{separator}{rest}").into_bytes()
}

fn case(
    name: &'static str,
    decoder: Decoder,
    bytes: Vec<u8>,
    kind: &'static str,
    field: Option<&'static str>,
) -> Case {
    Case { name, decoder, bytes, kind, field, message_contains: None }
}

fn json_case(name: &'static str, decoder: Decoder, bytes: Vec<u8>, fragment: &'static str) -> Case {
    Case { name, decoder, bytes, kind: "json", field: None, message_contains: Some(fragment) }
}

#[test]
fn helpers_edit_the_examples() -> Result<(), ProtoError> {
    // The helpers themselves: editing a valid field to a valid value keeps the goal valid.
    let edited = with_raw(VelocityGoal::EXAMPLE_JSON, "ttl_ms", "300");
    assert_eq!(decode::<VelocityGoal>(&edited)?.ttl_ms, 300);
    let stripped = without(VelocityGoal::EXAMPLE_JSON, "stamp_ms");
    assert_eq!(decode::<VelocityGoal>(&stripped)?.stamp_ms, None);
    assert_eq!(with_raw("{}", "a", "1"), br#"{"a":1}"#);
    Ok(())
}

#[test]
fn bad_velocity_goals_are_rejected() {
    let goal = VelocityGoal::EXAMPLE_JSON;
    let cmd: Decoder = cmd_vel_for_robot;
    let long_sender = format!("\"{}\"", "s".repeat(65));
    #[rustfmt::skip]
    let cases = vec![
        json_case("empty input", cmd, Vec::new(), "EOF"),
        json_case("broken JSON", cmd, br#"{"frame":"floor","#.to_vec(), "EOF"),
        case("empty array", cmd, b"[]".to_vec(), "not_an_object", None),
        case("positional array", cmd, br#"["floor",0.3,-0.1,0.5,200,7]"#.to_vec(), "not_an_object", None),
        case("string document", cmd, b"\"floor\"".to_vec(), "not_an_object", None),
        case("null document", cmd, b"null".to_vec(), "not_an_object", None),
        case("misspelt field", cmd, with_raw(goal, "ttl", "300"), "unknown_field", Some("ttl")),
        json_case("not UTF-8", cmd, vec![0xff, 0xfe, b'{'], "expected value"),
        json_case("trailing garbage", cmd, format!("{goal} x").into_bytes(), "trailing"),
        json_case("string for number", cmd, with_raw(goal, "vx_m_per_s", "\"0.3\""), "invalid type"),
        json_case("null for number", cmd, with_raw(goal, "omega_rad_per_s", "null"), "invalid type"),
        json_case("1e400 overflows", cmd, with_raw(goal, "vy_m_per_s", "1e400"), "out of range"),
        json_case("NaN token", cmd, with_raw(goal, "vx_m_per_s", "NaN"), "expected value"),
        json_case("Infinity token", cmd, with_raw(goal, "vx_m_per_s", "Infinity"), "expected value"),
        json_case("negative ttl", cmd, with_raw(goal, "ttl_ms", "-5"), "invalid value"),
        json_case("fractional ttl", cmd, with_raw(goal, "ttl_ms", "1.5"), "invalid type"),
        json_case("ttl overflows u32", cmd, with_raw(goal, "ttl_ms", "4294967296"), "invalid value"),
        json_case("negative seq", cmd, with_raw(goal, "seq", "-1"), "invalid value"),
        json_case("unknown frame", cmd, with_raw(goal, "frame", "\"world\""), "unknown variant"),
        json_case("capitalised frame", cmd, with_raw(goal, "frame", "\"Floor\""), "unknown variant"),
        json_case("missing frame", cmd, without(goal, "frame"), "missing field `frame`"),
        json_case("missing vx", cmd, without(goal, "vx_m_per_s"), "missing field `vx_m_per_s`"),
        json_case("missing vy", cmd, without(goal, "vy_m_per_s"), "missing field `vy_m_per_s`"),
        json_case("missing omega", cmd, without(goal, "omega_rad_per_s"), "missing field `omega_rad_per_s`"),
        json_case("missing ttl", cmd, without(goal, "ttl_ms"), "missing field `ttl_ms`"),
        json_case("missing seq", cmd, without(goal, "seq"), "missing field `seq`"),
        json_case("duplicate field", cmd, with_raw(goal, "seq", "1, \"seq\": 2"), "duplicate field"),
        case("ttl 0", cmd, with_raw(goal, "ttl_ms", "0"), "out_of_range", Some("ttl_ms")),
        case("ttl over 10 s", cmd, with_raw(goal, "ttl_ms", "10001"), "out_of_range", Some("ttl_ms")),
        case("huge ttl", cmd, with_raw(goal, "ttl_ms", "4294967295"), "out_of_range", Some("ttl_ms")),
        case("speed over limit", cmd, with_raw(goal, "vx_m_per_s", "0.9999"), "out_of_range", Some("speed_m_per_s")),
        case("omega over limit", cmd, with_raw(goal, "omega_rad_per_s", "-2.01"), "out_of_range", Some("omega_rad_per_s")),
        case("empty sender", cmd, with_raw(goal, "sender", "\"\""), "invalid_name", Some("sender")),
        case("sender with /", cmd, with_raw(goal, "sender", "\"ops/1\""), "invalid_name", Some("sender")),
        case("sender too long", cmd, with_raw(goal, "sender", &long_sender), "invalid_name", Some("sender")),
    ];
    check(&cases);
}

#[test]
fn bad_robot_ids_are_rejected() {
    let pose: Decoder = decode_as::<Pose>;
    let status: Decoder = decode_as::<RobotStatus>;
    let goal_status: Decoder = decode_as::<GoalStatus>;
    let example = Pose::EXAMPLE_JSON;
    let too_long = format!("\"{}\"", "r".repeat(65));
    let id_case = |name, bytes| json_case(name, pose, bytes, "invalid robot id");
    #[rustfmt::skip]
    let cases = vec![
        id_case("empty id", with_raw(example, "robot_id", "\"\"")),
        id_case("65 characters", with_raw(example, "robot_id", &too_long)),
        id_case("contains /", with_raw(example, "robot_id", "\"r/1\"")),
        id_case("contains *", with_raw(example, "robot_id", "\"r*\"")),
        id_case("only **", with_raw(example, "robot_id", "\"**\"")),
        id_case("contains space", with_raw(example, "robot_id", "\"r 1\"")),
        id_case("unicode", with_raw(example, "robot_id", "\"röbot\"")),
        id_case("escaped newline", with_raw(example, "robot_id", "\"r1\\n\"")),
        json_case("number id", pose, with_raw(example, "robot_id", "1"), "invalid type"),
        json_case("missing id", pose, without(example, "robot_id"), "missing field `robot_id`"),
        json_case(
            "status with bad id",
            status,
            with_raw(RobotStatus::EXAMPLE_JSON, "robot_id", "\"a b\""),
            "invalid robot id",
        ),
        json_case(
            "goal status with bad id",
            goal_status,
            with_raw(GoalStatus::EXAMPLE_JSON, "robot_id", "\"*\""),
            "invalid robot id",
        ),
    ];
    check(&cases);
}

#[test]
fn bad_poses_statuses_and_goals_are_rejected() {
    let pose: Decoder = decode_as::<Pose>;
    let status: Decoder = decode_as::<RobotStatus>;
    let drive_goal: Decoder = decode_as::<DriveGoal>;
    let goal_status: Decoder = decode_as::<GoalStatus>;
    let estop: Decoder = decode_as::<EstopCommand>;
    let config: Decoder = decode_as::<RobotConfig>;
    let long_reason = format!("\"{}\"", "x".repeat(257));
    #[rustfmt::skip]
    let cases = vec![
        json_case("pose missing heading", pose, without(Pose::EXAMPLE_JSON, "heading_rad"), "missing field `heading_rad`"),
        json_case("pose 1e400", pose, with_raw(Pose::EXAMPLE_JSON, "x_m", "-1e400"), "out of range"),
        json_case("pose string seq", pose, with_raw(Pose::EXAMPLE_JSON, "seq", "\"42\""), "invalid type"),
        json_case("status 3 powers", status, with_raw(RobotStatus::EXAMPLE_JSON, "motor_powers", "[1,2,3]"), "invalid length"),
        json_case("status unknown watchdog", status, with_raw(RobotStatus::EXAMPLE_JSON, "watchdog", "\"tripped\""), "unknown variant"),
        json_case("status missing config", status, without(RobotStatus::EXAMPLE_JSON, "config"), "missing field `config`"),
        json_case("status estop flag as number", status, with_raw(RobotStatus::EXAMPLE_JSON, "estop", r#"{"fleet":1,"robot":false}"#), "invalid type"),
        case("status power over max", status, with_raw(RobotStatus::EXAMPLE_JSON, "motor_powers", "[0,0,0,128]"), "out_of_range", Some("motor_powers")),
        case("status bad config", status, with_raw(RobotStatus::EXAMPLE_JSON, "config", r#"{"max_power":0}"#), "not_positive", Some("max_power")),
        case("status long reason", status, with_raw(RobotStatus::EXAMPLE_JSON, "last_reject_reason", &long_reason), "too_long", Some("last_reject_reason")),
        case("config negative wheel", config, br#"{"wheel_diameter_m":-0.1}"#.to_vec(), "not_positive", Some("wheel_diameter_m")),
        case("config zero timeout", config, br#"{"cmd_timeout_ms":0}"#.to_vec(), "not_positive", Some("cmd_timeout_ms")),
        json_case("config null number", config, br#"{"max_power":null}"#.to_vec(), "invalid type"),
        case("goal tolerance too big", drive_goal, with_raw(DriveGoal::EXAMPLE_JSON, "tolerance_m", "2"), "out_of_range", Some("tolerance_m")),
        case("goal heading 1e300", drive_goal, with_raw(DriveGoal::EXAMPLE_JSON, "heading_rad", "1e300"), "out_of_range", Some("heading_rad")),
        case("goal heading past the bound", drive_goal, with_raw(DriveGoal::EXAMPLE_JSON, "heading_rad", "-10000.5"), "out_of_range", Some("heading_rad")),
        case("goal tolerance below what a robot settles to", drive_goal, with_raw(DriveGoal::EXAMPLE_JSON, "tolerance_m", "1e-9"), "out_of_range", Some("tolerance_m")),
        case("goal heading tolerance below what a robot settles to", drive_goal, with_raw(DriveGoal::EXAMPLE_JSON, "tolerance_rad", "0.001"), "out_of_range", Some("tolerance_rad")),
        case("goal zero tolerance", drive_goal, with_raw(DriveGoal::EXAMPLE_JSON, "tolerance_m", "0"), "not_positive", Some("tolerance_m")),
        case("waypoint heading 1e300", decode_as::<proto::MissionRequest>, br#"{"waypoints":[{"x_m":1,"y_m":1,"heading_rad":1e300}]}"#.to_vec(), "out_of_range", Some("heading_rad")),
        case("waypoint tolerance 1e-9", decode_as::<proto::MissionRequest>, br#"{"waypoints":[{"x_m":1,"y_m":1,"tolerance_m":1e-9}]}"#.to_vec(), "out_of_range", Some("tolerance_m")),
        case("pose reset heading 1e300", decode_as::<proto::PoseReset>, br#"{"x_m":1,"y_m":1,"heading_rad":1e300}"#.to_vec(), "out_of_range", Some("heading_rad")),
        case("set_pose heading 1e300", decode_as::<proto::SetPose>, br#"{"x_m":1,"y_m":1,"heading_rad":1e300,"seq":1}"#.to_vec(), "out_of_range", Some("heading_rad")),
        case("goal zero timeout", drive_goal, with_raw(DriveGoal::EXAMPLE_JSON, "timeout_s", "0"), "not_positive", Some("timeout_s")),
        json_case("goal missing x", drive_goal, without(DriveGoal::EXAMPLE_JSON, "x_m"), "missing field `x_m`"),
        case("goal as array", drive_goal, b"[1,2,3]".to_vec(), "not_an_object", None),
        case("goal as number", drive_goal, b"1".to_vec(), "not_an_object", None),
        case("goal misspelt tolerance", drive_goal, with_raw(DriveGoal::EXAMPLE_JSON, "tolerance", "0.01"), "unknown_field", Some("tolerance")),
        json_case("goal state unknown", goal_status, with_raw(GoalStatus::EXAMPLE_JSON, "state", "\"done\""), "unknown variant"),
        case("goal status negative distance", goal_status, with_raw(GoalStatus::EXAMPLE_JSON, "distance_m", "-0.1"), "out_of_range", Some("distance_m")),
        json_case("estop missing engaged", estop, without(EstopCommand::EXAMPLE_JSON, "engaged"), "missing field `engaged`"),
        case("estop unknown field", estop, with_raw(EstopCommand::EXAMPLE_JSON, "force", "true"), "unknown_field", Some("force")),
        case("estop as array", estop, br#"[true]"#.to_vec(), "not_an_object", None),
        json_case("estop engaged as string", estop, with_raw(EstopCommand::EXAMPLE_JSON, "engaged", "\"yes\""), "invalid type"),
        case("estop long reason", estop, with_raw(EstopCommand::EXAMPLE_JSON, "reason", &long_reason), "too_long", Some("reason")),
        case("estop bad sender", estop, with_raw(EstopCommand::EXAMPLE_JSON, "sender", "\"a*\""), "invalid_name", Some("sender")),
    ];
    check(&cases);
}

/// Reports and configurations ignore unknown fields, so an older fleet reads a newer robot.
#[test]
fn reports_ignore_unknown_fields() -> Result<(), ProtoError> {
    let extra = r#"{"added_in_v1_1": true}"#;
    decode::<Pose>(&with_raw(Pose::EXAMPLE_JSON, "future", extra))?;
    decode::<RobotConfig>(&with_raw(RobotConfig::EXAMPLE_JSON, "future", extra))?;
    decode::<RobotStatus>(&with_raw(RobotStatus::EXAMPLE_JSON, "future", extra))?;
    decode::<GoalStatus>(&with_raw(GoalStatus::EXAMPLE_JSON, "future", extra))?;
    Ok(())
}

/// Commands refuse unknown fields and name them: a typo must not be dropped without a word.
#[test]
fn commands_refuse_unknown_fields() {
    let teleop =
        r#"{"frame":"robot","vx_m_per_s":0.1,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":200}"#;
    let ws_velocity = r#"{"type":"velocity","robot_id":"r0","frame":"robot","vx_m_per_s":0.1,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":200}"#;
    let unknown =
        |name, decoder, bytes| case(name, decoder, bytes, "unknown_field", Some("future"));
    #[rustfmt::skip]
    let cases = vec![
        unknown("cmd_vel", decode_as::<VelocityGoal> as Decoder, with_raw(VelocityGoal::EXAMPLE_JSON, "future", "1")),
        unknown("estop", decode_as::<EstopCommand>, with_raw(EstopCommand::EXAMPLE_JSON, "future", "1")),
        unknown("REST goal", decode_as::<DriveGoal>, with_raw(DriveGoal::EXAMPLE_JSON, "future", "1")),
        unknown("REST velocity", decode_as::<TeleopRequest>, with_raw(teleop, "future", "1")),
        unknown("REST e-stop body", decode_as::<EstopRequest>, with_raw("{}", "future", "1")),
        unknown("WebSocket velocity", decode_as::<ClientMessage>, with_raw(ws_velocity, "future", "1")),
        unknown("WebSocket resync", decode_as::<ClientMessage>, br#"{"type":"resync","future":1}"#.to_vec()),
        case("WebSocket array", decode_as::<ClientMessage>, br#"["resync"]"#.to_vec(), "not_an_object", None),
        json_case("WebSocket unknown type", decode_as::<ClientMessage>, br#"{"type":"launch"}"#.to_vec(), "unknown variant"),
        json_case("WebSocket type missing", decode_as::<ClientMessage>, br#"{"robot_id":"r0"}"#.to_vec(), "missing field `type`"),
        json_case("WebSocket type not a string", decode_as::<ClientMessage>, br#"{"type":1}"#.to_vec(), "must be a string"),
        json_case("WebSocket velocity without robot", decode_as::<ClientMessage>, without(ws_velocity, "robot_id"), "missing field `robot_id`"),
        json_case("WebSocket velocity bad robot", decode_as::<ClientMessage>, with_raw(ws_velocity, "robot_id", "\"a b\""), "invalid robot id"),
        unknown("WebSocket subscribe", decode_as::<ClientMessage>, br#"{"type":"subscribe","rate_hz":5,"future":1}"#.to_vec()),
        case("WebSocket subscribe zero rate", decode_as::<ClientMessage>, br#"{"type":"subscribe","rate_hz":0}"#.to_vec(), "not_positive", Some("rate_hz")),
        case("WebSocket subscribe rate too high", decode_as::<ClientMessage>, br#"{"type":"subscribe","rate_hz":1e6}"#.to_vec(), "out_of_range", Some("rate_hz")),
        case("WebSocket subscribe bad pattern", decode_as::<ClientMessage>, br#"{"type":"subscribe","robots":["r 1"]}"#.to_vec(), "invalid_name", Some("robots")),
        case("WebSocket subscribe empty pattern", decode_as::<ClientMessage>, br#"{"type":"subscribe","full_rate_robots":[""]}"#.to_vec(), "invalid_name", Some("full_rate_robots")),
    ];
    check(&cases);
    let ok: Result<ClientMessage, _> = decode(ws_velocity.as_bytes());
    assert!(matches!(ok, Ok(ClientMessage::Velocity { .. })), "{ok:?}");
    assert_eq!(decode::<ClientMessage>(br#"{"type":"resync"}"#), Ok(ClientMessage::Resync));
    let subscribe = decode::<ClientMessage>(
        br#"{"type":"subscribe","robots":["r1*","r2"],"rate_hz":10,"truths":false}"#,
    );
    let expected = proto::StreamSubscription {
        robots: Some(vec!["r1*".into(), "r2".into()]),
        rate_hz: Some(10.0),
        truths: false,
        ..Default::default()
    };
    assert_eq!(subscribe, Ok(ClientMessage::Subscribe { subscription: expected }));
}
