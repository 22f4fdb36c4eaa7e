//! The versioned zenoh key space: the only place where fleet keys are built or parsed.
//!
//! Every key lives under [`KEY_PREFIX`] (`fleet/v1`); a change that breaks the wire format
//! bumps the version chunk. Per-robot keys are `fleet/v1/robots/{robot_id}/{topic}`, where
//! `{robot_id}` is a [`RobotId`] (always one wildcard-free chunk) and `{topic}` the
//! [`RobotTopic::suffix`]. Payloads are JSON, encoded with [`crate::encode`] and decoded with
//! [`crate::decode()`]. The table in the crate documentation lists every key with its direction.

use std::fmt;

use crate::error::{ProtoError, echo};
use crate::robot_id::RobotId;

/// Version prefix of every fleet key.
pub const KEY_PREFIX: &str = "fleet/v1";

/// Fleet-wide emergency stop. Payload: [`crate::EstopCommand`] JSON.
///
/// Every robot subscribes to it; an engaged command latches the robot's fleet e-stop flag
/// ([`crate::EstopState::fleet`]) and a released one clears it.
pub const FLEET_ESTOP_KEY: &str = "fleet/v1/estop";

/// The leading coordinator's notice. Payload: [`crate::LeaderNotice`] JSON.
///
/// Published by a coordinator that leads through a shared store's lease; every robot
/// subscribes to it and refuses commands from an older epoch ([`crate::leader`]).
pub const COORDINATOR_LEADER_KEY: &str = "fleet/v1/coordinator/leader";

/// Key expression matching every topic of every robot: `fleet/v1/robots/*/*`.
pub const ALL_ROBOT_TOPICS_WILDCARD: &str = "fleet/v1/robots/*/*";

/// Prefix of every per-robot key, with the trailing `/`.
const ROBOTS_PREFIX: &str = "fleet/v1/robots/";

/// One per-robot topic: the last chunk of `fleet/v1/robots/{robot_id}/{topic}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RobotTopic {
    /// `…/pose`: the robot's odometry estimate, [`crate::Pose`] JSON, robot → fleet,
    /// published every control loop.
    Pose,
    /// `…/cmd_vel`: a velocity goal for the robot, [`crate::VelocityGoal`] JSON,
    /// coordinator or operator → robot.
    CmdVel,
    /// `…/status`: the robot's health and counters, [`crate::RobotStatus`] JSON, robot → fleet.
    Status,
    /// `…/truth`: simulator ground truth of the robot's pose, [`crate::Pose`] JSON with
    /// `slip_residual_m = 0`, simulator → fleet (never published by real hardware).
    Truth,
    /// `…/alive`: the robot's zenoh liveliness token, no payload. Its presence means the
    /// robot process is up; it is not the motion-safety watchdog.
    Alive,
    /// `…/estop`: emergency stop of this robot only, [`crate::EstopCommand`] JSON,
    /// operator or coordinator → robot. Latches [`crate::EstopState::robot`].
    Estop,
    /// `…/config`: a queryable served by the robot; a `get` on it is answered with the
    /// robot's [`crate::RobotConfig`] JSON.
    Config,
    /// `…/contacts`: a new contact of the robot's footprint with another robot or the wall,
    /// [`crate::ContactEvent`] JSON, robot → fleet, when it happens.
    Contacts,
    /// `…/ticks`: the loop's raw encoder deltas, [`crate::Ticks`] JSON, robot → fleet, every
    /// loop, only when the robot runs with ticks publishing on (off by default).
    Ticks,
    /// `…/set_pose`: reset the robot's odometry pose, [`crate::SetPose`] JSON, coordinator →
    /// robot. Applied between two loops; the simulator's ground truth does not move.
    SetPose,
}

impl RobotTopic {
    /// Every topic, in declaration order.
    pub const ALL: [RobotTopic; 10] = [
        RobotTopic::Pose,
        RobotTopic::CmdVel,
        RobotTopic::Status,
        RobotTopic::Truth,
        RobotTopic::Alive,
        RobotTopic::Estop,
        RobotTopic::Config,
        RobotTopic::Contacts,
        RobotTopic::Ticks,
        RobotTopic::SetPose,
    ];

    /// The key chunk of the topic: `pose`, `cmd_vel`, `status`, `truth`, `alive`, `estop`,
    /// `config`, `contacts`, `ticks` or `set_pose`.
    pub fn suffix(self) -> &'static str {
        match self {
            RobotTopic::Pose => "pose",
            RobotTopic::CmdVel => "cmd_vel",
            RobotTopic::Status => "status",
            RobotTopic::Truth => "truth",
            RobotTopic::Alive => "alive",
            RobotTopic::Estop => "estop",
            RobotTopic::Config => "config",
            RobotTopic::Contacts => "contacts",
            RobotTopic::Ticks => "ticks",
            RobotTopic::SetPose => "set_pose",
        }
    }

    /// `true` for the topics the robot itself puts samples on (`pose`, `truth`, `status`,
    /// `contacts`, `ticks`); `false` for commands to the robot (`cmd_vel`, `estop`,
    /// `set_pose`), its liveliness token (`alive`) and its queryable (`config`).
    pub fn published_by_robot(self) -> bool {
        match self {
            RobotTopic::Pose
            | RobotTopic::Truth
            | RobotTopic::Status
            | RobotTopic::Contacts
            | RobotTopic::Ticks => true,
            RobotTopic::CmdVel
            | RobotTopic::Estop
            | RobotTopic::Alive
            | RobotTopic::Config
            | RobotTopic::SetPose => false,
        }
    }

    /// The topic whose key chunk is `suffix`, if any.
    pub fn from_suffix(suffix: &str) -> Option<RobotTopic> {
        RobotTopic::ALL.into_iter().find(|topic| topic.suffix() == suffix)
    }
}

impl fmt::Display for RobotTopic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.suffix())
    }
}

/// The key of `topic` for robot `id`: `fleet/v1/robots/{id}/{topic}`,
/// e.g. `fleet/v1/robots/r1/cmd_vel`. See [`RobotTopic`] for each key's payload.
pub fn robot_key(id: &RobotId, topic: RobotTopic) -> String {
    format!("{ROBOTS_PREFIX}{id}/{}", topic.suffix())
}

/// The key expression matching `topic` of every robot: `fleet/v1/robots/*/{topic}`,
/// e.g. `fleet/v1/robots/*/pose`.
pub fn robot_wildcard(topic: RobotTopic) -> String {
    format!("{ROBOTS_PREFIX}*/{}", topic.suffix())
}

/// The topic of a per-robot key (`pose` of `fleet/v1/robots/r1/pose`), without checking the
/// rest of the key: a cheap dispatch for a subscriber on [`ALL_ROBOT_TOPICS_WILDCARD`], whose keys
/// zenoh has already matched. `None` for an unknown topic.
pub fn robot_key_topic(key: &str) -> Option<RobotTopic> {
    key.rsplit_once('/').and_then(|(_, suffix)| RobotTopic::from_suffix(suffix))
}

/// Splits a concrete per-robot key (as built by [`robot_key`]) into robot id and topic.
///
/// Errors with [`ProtoError::InvalidKey`] for a key outside `fleet/v1/robots/`, a key with
/// the wrong number of chunks, an invalid robot id chunk (wildcards included) or an
/// unknown topic. [`FLEET_ESTOP_KEY`] is not a per-robot key and is rejected too.
pub fn parse_robot_key(key: &str) -> Result<(RobotId, RobotTopic), ProtoError> {
    let invalid = |reason| ProtoError::InvalidKey { key: echo(key), reason };
    let rest =
        key.strip_prefix(ROBOTS_PREFIX).ok_or_else(|| invalid("not under fleet/v1/robots/"))?;
    let (id_chunk, topic_chunk) = rest
        .split_once('/')
        .ok_or_else(|| invalid("expected fleet/v1/robots/{robot_id}/{topic}"))?;
    let topic = RobotTopic::from_suffix(topic_chunk).ok_or_else(|| {
        if topic_chunk.contains('/') {
            invalid("expected fleet/v1/robots/{robot_id}/{topic}")
        } else {
            invalid("unknown robot topic")
        }
    })?;
    let robot_id =
        RobotId::new(id_chunk).map_err(|_| invalid("robot id chunk is not a valid robot id"))?;
    Ok((robot_id, topic))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_for_every_topic() -> Result<(), ProtoError> {
        for id in ["r1", "robot_07-b", &"z".repeat(64)] {
            let robot_id = RobotId::new(id)?;
            for topic in RobotTopic::ALL {
                let key = robot_key(&robot_id, topic);
                assert_eq!(key, format!("fleet/v1/robots/{id}/{}", topic.suffix()));
                assert_eq!(parse_robot_key(&key)?, (robot_id.clone(), topic));
            }
        }
        Ok(())
    }

    #[test]
    fn documented_keys() -> Result<(), ProtoError> {
        let r1 = RobotId::new("r1")?;
        let expected = [
            (RobotTopic::Pose, "fleet/v1/robots/r1/pose"),
            (RobotTopic::CmdVel, "fleet/v1/robots/r1/cmd_vel"),
            (RobotTopic::Status, "fleet/v1/robots/r1/status"),
            (RobotTopic::Truth, "fleet/v1/robots/r1/truth"),
            (RobotTopic::Alive, "fleet/v1/robots/r1/alive"),
            (RobotTopic::Estop, "fleet/v1/robots/r1/estop"),
            (RobotTopic::Config, "fleet/v1/robots/r1/config"),
            (RobotTopic::Contacts, "fleet/v1/robots/r1/contacts"),
            (RobotTopic::Ticks, "fleet/v1/robots/r1/ticks"),
            (RobotTopic::SetPose, "fleet/v1/robots/r1/set_pose"),
        ];
        for (topic, key) in expected {
            assert_eq!(robot_key(&r1, topic), key);
        }
        assert_eq!(robot_wildcard(RobotTopic::Pose), "fleet/v1/robots/*/pose");
        assert_eq!(robot_wildcard(RobotTopic::CmdVel), "fleet/v1/robots/*/cmd_vel");
        Ok(())
    }

    #[test]
    fn constants_share_the_prefix() {
        assert_eq!(FLEET_ESTOP_KEY, format!("{KEY_PREFIX}/estop"));
        assert_eq!(ROBOTS_PREFIX, format!("{KEY_PREFIX}/robots/"));
        assert_eq!(ALL_ROBOT_TOPICS_WILDCARD, format!("{KEY_PREFIX}/robots/*/*"));
    }

    #[test]
    fn the_topic_of_a_key_is_its_last_chunk() {
        let id = RobotId::new("r7").expect("valid id");
        for topic in RobotTopic::ALL {
            assert_eq!(robot_key_topic(&robot_key(&id, topic)), Some(topic));
        }
        assert_eq!(robot_key_topic("fleet/v1/robots/r7/nope"), None);
        assert_eq!(robot_key_topic("pose"), None);
    }

    #[test]
    fn suffixes_are_unique_and_parse_back() {
        for topic in RobotTopic::ALL {
            assert_eq!(RobotTopic::from_suffix(topic.suffix()), Some(topic));
            assert_eq!(topic.to_string(), topic.suffix());
        }
        assert_eq!(RobotTopic::from_suffix("Pose"), None);
    }

    #[test]
    fn robot_publications_are_not_commands() {
        let published: Vec<&str> = RobotTopic::ALL
            .into_iter()
            .filter(|topic| topic.published_by_robot())
            .map(RobotTopic::suffix)
            .collect();
        assert_eq!(published, ["pose", "status", "truth", "contacts", "ticks"]);
    }

    #[test]
    fn rejects_bad_keys() {
        let long_id = format!("fleet/v1/robots/{}/pose", "a".repeat(65));
        let cases: &[(&str, &str)] = &[
            ("", "not under"),
            ("fleet/v1/estop", "not under"),
            ("fleet/v2/robots/r1/pose", "not under"),
            ("fleet/v1/robot/r1/pose", "not under"),
            ("/fleet/v1/robots/r1/pose", "not under"),
            ("fleet/v1/robots/r1", "expected"),
            ("fleet/v1/robots/r1/", "unknown robot topic"),
            ("fleet/v1/robots/r1/pose/extra", "expected"),
            ("fleet/v1/robots/r1/velocity", "unknown robot topic"),
            ("fleet/v1/robots/r1/POSE", "unknown robot topic"),
            ("fleet/v1/robots//pose", "robot id"),
            ("fleet/v1/robots/*/pose", "robot id"),
            ("fleet/v1/robots/**/pose", "robot id"),
            ("fleet/v1/robots/r 1/pose", "robot id"),
            ("fleet/v1/robots/r$1/pose", "robot id"),
            (&long_id, "robot id"),
        ];
        for (key, reason_part) in cases {
            match parse_robot_key(key) {
                Err(ProtoError::InvalidKey { reason, .. }) => {
                    assert!(reason.contains(reason_part), "{key:?}: {reason}");
                }
                other => panic!("{key:?} gave {other:?}"),
            }
        }
    }
}
