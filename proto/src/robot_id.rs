//! [`RobotId`], the validated name of one robot, and the shared rules for wire names.
//!
//! A robot id is 1 to 64 characters of `[A-Za-z0-9_-]`. That makes it exactly one zenoh key
//! chunk with no wildcard (`*`), separator (`/`) or reserved character (`$`, `#`, `?`), so
//! [`crate::keys`] can put it into a key without escaping. The same rules apply to the
//! `sender` fields of commands (see [`validate_sender`]).

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{ProtoError, echo};

/// Longest robot id or sender name, in characters.
pub const MAX_NAME_CHARS: usize = 64;

/// `sender` of a command that does not name one.
pub const DEFAULT_SENDER: &str = "anonymous";

/// The name of one robot: 1..=64 characters of `[A-Za-z0-9_-]`.
///
/// **Invariant:** a `RobotId` value is always valid, whether built with [`RobotId::new`],
/// parsed with [`str::parse`] or deserialized (an invalid id is a deserialization error).
/// It serializes as a plain JSON string, e.g. `"r1"`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct RobotId(String);

impl RobotId {
    /// Validates `id` and wraps it.
    ///
    /// Errors with [`ProtoError::InvalidRobotId`] if `id` is empty, longer than
    /// [`MAX_NAME_CHARS`] characters, or has a character outside `[A-Za-z0-9_-]`.
    pub fn new(id: impl Into<String>) -> Result<RobotId, ProtoError> {
        let id = id.into();
        match check_name(&id) {
            Ok(()) => Ok(RobotId(id)),
            Err(reason) => Err(ProtoError::InvalidRobotId { id: echo(&id), reason }),
        }
    }

    /// The id as a string slice (a single zenoh key chunk).
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// Checks a `sender` name against the robot-id rules (1..=64 characters of `[A-Za-z0-9_-]`).
///
/// Errors with [`ProtoError::InvalidName`] for the field `"sender"`.
pub fn validate_sender(sender: &str) -> Result<(), ProtoError> {
    check_name(sender).map_err(|reason| ProtoError::InvalidName {
        field: "sender",
        value: echo(sender),
        reason,
    })
}

/// The `sender` used when a command omits it (serde default).
pub(crate) fn default_sender() -> String {
    DEFAULT_SENDER.to_owned()
}

/// The robot-id rules, returning what is wrong.
fn check_name(name: &str) -> Result<(), &'static str> {
    if name.is_empty() {
        return Err("must not be empty");
    }
    if !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
        return Err("may only contain ASCII letters, digits, '_' and '-'");
    }
    // All characters are ASCII here, so bytes = characters.
    if name.len() > MAX_NAME_CHARS {
        return Err("must be at most 64 characters long");
    }
    Ok(())
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl FromStr for RobotId {
    type Err = ProtoError;

    fn from_str(id: &str) -> Result<Self, Self::Err> {
        RobotId::new(id)
    }
}

impl TryFrom<String> for RobotId {
    type Error = ProtoError;

    fn try_from(id: String) -> Result<Self, Self::Error> {
        RobotId::new(id)
    }
}

impl From<RobotId> for String {
    fn from(id: RobotId) -> String {
        id.0
    }
}

impl AsRef<str> for RobotId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_valid_ids() -> Result<(), ProtoError> {
        for id in ["r1", "R", "robot_07-b", "_", "-", &"a".repeat(64)] {
            let robot_id = RobotId::new(id)?;
            assert_eq!(robot_id.as_str(), id);
            assert_eq!(robot_id.to_string(), id);
            assert_eq!(id.parse::<RobotId>()?, robot_id);
        }
        Ok(())
    }

    #[test]
    fn rejects_invalid_ids() {
        let too_long = "a".repeat(65);
        let cases: &[(&str, &str)] = &[
            ("", "empty"),
            (&too_long, "64"),
            ("r/1", "letters"),
            ("r*", "letters"),
            ("r 1", "letters"),
            ("r1\n", "letters"),
            ("robot_é", "letters"),
            ("ロボット", "letters"),
            ("r$1", "letters"),
            ("r#1", "letters"),
            ("r?1", "letters"),
        ];
        for (id, reason_part) in cases {
            match RobotId::new(*id) {
                Err(ProtoError::InvalidRobotId { reason, .. }) => {
                    assert!(reason.contains(reason_part), "{id:?}: {reason}");
                }
                other => panic!("{id:?} gave {other:?}"),
            }
        }
    }

    #[test]
    fn serde_is_a_plain_string_and_validates() -> Result<(), serde_json::Error> {
        let robot_id: RobotId = serde_json::from_str("\"r1\"")?;
        assert_eq!(robot_id.as_str(), "r1");
        assert_eq!(serde_json::to_string(&robot_id)?, "\"r1\"");
        for bad in ["\"\"", "\"r/1\"", "\"*\"", "1", "null"] {
            assert!(serde_json::from_str::<RobotId>(bad).is_err(), "{bad}");
        }
        Ok(())
    }

    #[test]
    fn ordering_is_by_string() -> Result<(), ProtoError> {
        let mut ids = [RobotId::new("r2")?, RobotId::new("r10")?, RobotId::new("a")?];
        ids.sort();
        let names: Vec<&str> = ids.iter().map(RobotId::as_str).collect();
        assert_eq!(names, ["a", "r10", "r2"]);
        Ok(())
    }

    #[test]
    fn sender_rules_match_robot_ids() {
        assert!(validate_sender(DEFAULT_SENDER).is_ok());
        assert!(validate_sender("teleop-1").is_ok());
        for bad in ["", "a b", "x/y", "*"] {
            match validate_sender(bad) {
                Err(ProtoError::InvalidName { field, .. }) => assert_eq!(field, "sender"),
                other => panic!("{bad:?} gave {other:?}"),
            }
        }
    }
}
