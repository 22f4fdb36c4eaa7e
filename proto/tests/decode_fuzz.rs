//! Property tests: [`proto::decode`] never panics on hostile input, valid values survive an
//! encode/decode round trip, and robot ids follow their documented rules.

use proptest::prelude::*;
use proto::{
    DriveGoal, EstopCommand, Frame, GoalStatus, Pose, ProtoError, RobotConfig, RobotId,
    RobotStatus, RobotTopic, VelocityGoal, decode, encode, parse_robot_key, robot_key,
};

/// Decodes `bytes` as every wire type. A panic fails the property; errors are expected.
/// Returns how many types accepted the bytes, so the work cannot be optimised away.
fn decode_as_every_type(bytes: &[u8]) -> usize {
    [
        decode::<Pose>(bytes).is_ok(),
        decode::<VelocityGoal>(bytes).is_ok(),
        decode::<EstopCommand>(bytes).is_ok(),
        decode::<RobotConfig>(bytes).is_ok(),
        decode::<RobotStatus>(bytes).is_ok(),
        decode::<DriveGoal>(bytes).is_ok(),
        decode::<GoalStatus>(bytes).is_ok(),
    ]
    .into_iter()
    .filter(|accepted| *accepted)
    .count()
}

const EXAMPLES: [&str; 7] = [
    Pose::EXAMPLE_JSON,
    VelocityGoal::EXAMPLE_JSON,
    EstopCommand::EXAMPLE_JSON,
    RobotConfig::EXAMPLE_JSON,
    RobotStatus::EXAMPLE_JSON,
    DriveGoal::EXAMPLE_JSON,
    GoalStatus::EXAMPLE_JSON,
];

/// A float with a short, exact decimal form (k/64), so JSON round trips are bit-exact.
fn exact_float(range: std::ops::Range<i32>) -> impl Strategy<Value = f64> {
    range.prop_map(|k| f64::from(k) / 64.0)
}

#[test]
fn every_example_is_accepted() {
    for example in EXAMPLES {
        assert!(decode_as_every_type(example.as_bytes()) >= 1, "{example}");
    }
}

proptest! {
    #[test]
    fn decode_never_panics_on_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        // Random bytes are essentially never a valid message; the point is not panicking.
        prop_assert!(decode_as_every_type(&bytes) <= 7);
    }

    #[test]
    fn decode_never_panics_on_strings(text in any::<String>()) {
        prop_assert!(decode_as_every_type(text.as_bytes()) <= 7);
    }

    #[test]
    fn decode_never_panics_on_json_like_strings(text in r#"[{}\[\]":,0-9eE.+\-a-z_ ]{0,200}"#) {
        prop_assert!(decode_as_every_type(text.as_bytes()) <= 7);
    }

    #[test]
    fn decode_never_panics_on_mutated_examples(
        example_idx in 0..EXAMPLES.len(),
        cut in any::<prop::sample::Index>(),
        flip_at in any::<prop::sample::Index>(),
        new_byte in any::<u8>(),
    ) {
        // The example files end with a newline: trimmed, every strict prefix ends inside the
        // object. (Untrimmed, the cut before the last byte leaves a complete document.)
        let example = EXAMPLES[example_idx].trim_end().as_bytes();
        let mut flipped = example.to_vec();
        flipped[flip_at.index(example.len())] = new_byte;
        // A flipped byte may still leave a valid message (a flip inside a string); the point
        // is not panicking.
        prop_assert!(decode_as_every_type(&flipped) <= 7);
        // A strict prefix of a JSON object is never a complete document.
        let prefix = &example[..cut.index(example.len())];
        prop_assert_eq!(decode_as_every_type(prefix), 0);
    }

    #[test]
    fn valid_velocity_goals_round_trip(
        robot_frame in any::<bool>(),
        vx_m_per_s in exact_float(-128..128),
        vy_m_per_s in exact_float(-128..128),
        omega_rad_per_s in exact_float(-256..256),
        ttl_ms in 1u32..=10_000,
        seq in any::<u64>(),
        sender in "[A-Za-z0-9_-]{1,64}",
        stamp_ms in proptest::option::of(any::<u64>()),
    ) {
        let goal = VelocityGoal {
            frame: if robot_frame { Frame::Robot } else { Frame::Floor },
            vx_m_per_s,
            vy_m_per_s,
            omega_rad_per_s,
            ttl_ms,
            seq,
            sender,
            stamp_ms,
            epoch: None,
        };
        let bytes = encode(&goal)?;
        let decoded: VelocityGoal = decode(&bytes)?;
        prop_assert_eq!(&decoded, &goal);
        // 2 m/s and 4 rad/s are the largest values generated.
        prop_assert_eq!(decoded.validate_limits(2.0 * std::f64::consts::SQRT_2, 4.0), Ok(()));
    }

    #[test]
    fn valid_ids_are_accepted_and_round_trip_through_keys(id in "[A-Za-z0-9_-]{1,64}") {
        let robot_id = RobotId::new(id.clone())?;
        prop_assert_eq!(robot_id.as_str(), id.as_str());
        for topic in RobotTopic::ALL {
            prop_assert_eq!(parse_robot_key(&robot_key(&robot_id, topic))?, (robot_id.clone(), topic));
        }
    }

    #[test]
    fn ids_with_a_foreign_character_are_rejected(
        prefix in "[A-Za-z0-9_-]{0,30}",
        bad in any::<char>().prop_filter("outside the id charset", |c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-')),
        suffix in "[A-Za-z0-9_-]{0,30}",
    ) {
        let id = format!("{prefix}{bad}{suffix}");
        let result = RobotId::new(id);
        prop_assert!(
            matches!(result, Err(ProtoError::InvalidRobotId { .. })),
            "{:?}",
            result
        );
    }
}
