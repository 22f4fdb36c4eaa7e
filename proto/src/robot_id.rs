//! [`RobotId`], the validated name of one robot, and the shared rules for wire names.
//!
//! A robot id is 1 to 64 characters of `[A-Za-z0-9_-]`. That makes it exactly one zenoh key
//! chunk with no wildcard (`*`), separator (`/`) or reserved character (`$`, `#`, `?`), so
//! [`crate::keys`] can put it into a key without escaping. The same rules apply to the
//! `sender` fields of commands (see [`validate_sender`]).

use std::cmp::Ordering;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{ProtoError, echo};

/// Longest robot id or sender name, in characters.
pub const MAX_NAME_CHARS: usize = 64;

/// The robot-id rules as a regular expression, for schemas (OpenAPI `pattern`).
pub const NAME_PATTERN: &str = "^[A-Za-z0-9_-]{1,64}$";

/// `sender` of a command that does not name one.
pub const DEFAULT_SENDER: &str = "anonymous";

/// The name of one robot: 1..=64 characters of `[A-Za-z0-9_-]`.
///
/// **Invariant:** a `RobotId` value is always valid, whether built with [`RobotId::new`],
/// parsed with [`str::parse`] or deserialized (an invalid id is a deserialization error).
/// It serializes as a plain JSON string, e.g. `"r1"`.
///
/// Ids sort in natural order ([`Ord`]): runs of digits compare by their numeric value, so
/// `r2` comes before `r10`, and every `BTreeMap` and sort of the fleet lists `r0, r1, r2, …,
/// r10`. Ids equal as numbers (`r01`, `r1`) are then ordered by their text, so two ids
/// compare equal only when they are the same id.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[cfg_attr(feature = "openapi", schema(value_type = String, pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0"))]
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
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

impl Ord for RobotId {
    fn cmp(&self, other: &Self) -> Ordering {
        natural_cmp(&self.0, &other.0).then_with(|| self.0.cmp(&other.0))
    }
}

impl PartialOrd for RobotId {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Natural order of two ASCII names: runs of digits compare by numeric value (leading zeros
/// ignored), every other byte by its value. A run of digits sorts where a digit byte would
/// in ASCII: after `-`, before `A`, `_` and `a`.
///
/// Hand-written rather than taken from a crate: the common natural-sort crates treat `r01`
/// and `r1` as equal, which an `Ord` consistent with `Eq` must not (a `BTreeMap` would merge
/// two robots); the caller breaks those ties by the text.
///
/// The text up to the first byte where the two differ is the same in both, so it compares
/// equal; the order is decided there. When neither side has a digit at that byte, the bytes
/// (or the shorter text) decide, as they would in the full walk; otherwise the walk starts at
/// the digit run the difference falls in, skipping the common prefix (ids like `r17` and
/// `r42` always take that walk, over their digits only).
fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    let common = a.iter().zip(b).take_while(|(x, y)| x == y).count();
    let (next_a, next_b) = (a.get(common), b.get(common));
    if !next_a.is_some_and(u8::is_ascii_digit) && !next_b.is_some_and(u8::is_ascii_digit) {
        // `None` (the end) sorts first, as in the walk.
        return next_a.cmp(&next_b);
    }
    let run_start = common - a[..common].iter().rev().take_while(|c| c.is_ascii_digit()).count();
    natural_walk(&a[run_start..], &b[run_start..])
}

/// [`natural_cmp`] byte by byte from the start of both texts.
fn natural_walk(mut a: &[u8], mut b: &[u8]) -> Ordering {
    loop {
        match (a.first(), b.first()) {
            (None, None) => return Ordering::Equal,
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(x), Some(y)) if x.is_ascii_digit() && y.is_ascii_digit() => {
                let (digits_a, rest_a) =
                    a.split_at(a.iter().take_while(|c| c.is_ascii_digit()).count());
                let (digits_b, rest_b) =
                    b.split_at(b.iter().take_while(|c| c.is_ascii_digit()).count());
                let value_a = trim_zeros(digits_a);
                let value_b = trim_zeros(digits_b);
                // Without leading zeros, the longer run is the larger number.
                let order = value_a.len().cmp(&value_b.len()).then_with(|| value_a.cmp(value_b));
                if order != Ordering::Equal {
                    return order;
                }
                (a, b) = (rest_a, rest_b);
            }
            (Some(x), Some(y)) => {
                if x != y {
                    return x.cmp(y);
                }
                (a, b) = (&a[1..], &b[1..]);
            }
        }
    }
}

/// `digits` without its leading zeros.
fn trim_zeros(digits: &[u8]) -> &[u8] {
    let zeros = digits.iter().take_while(|c| **c == b'0').count();
    &digits[zeros..]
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

    fn sorted(names: &[&str]) -> Vec<String> {
        let mut ids: Vec<RobotId> =
            names.iter().map(|name| RobotId::new(*name)).collect::<Result<_, _>>().expect("ids");
        ids.sort();
        ids.into_iter().map(String::from).collect()
    }

    #[test]
    fn ordering_is_natural() {
        assert_eq!(
            sorted(&["r10", "r2", "r1", "a", "r0", "r11", "r9", "r100"]),
            ["a", "r0", "r1", "r2", "r9", "r10", "r11", "r100"]
        );
        // Numbers anywhere in the id, and longer than any integer type.
        assert_eq!(sorted(&["b2-x10", "b2-x9", "b10-x1"]), ["b2-x9", "b2-x10", "b10-x1"]);
        let huge = format!("r{}", "9".repeat(40));
        let huger = format!("r1{}", "0".repeat(40));
        assert_eq!(sorted(&[&huger, &huge]), [huge.clone(), huger.clone()]);
        // Equal numbers: the text decides, so distinct ids never compare equal.
        assert_eq!(sorted(&["r1", "r01", "r001"]), ["r001", "r01", "r1"]);
        let (r1, r01) = (RobotId::new("r1").expect("id"), RobotId::new("r01").expect("id"));
        assert_ne!(r1.cmp(&r01), Ordering::Equal);
        // A digit run sorts where a digit would in ASCII: after '-', before 'A', '_', 'a'.
        assert_eq!(sorted(&["r_", "ra", "r5", "r-", "rA"]), ["r-", "r5", "rA", "r_", "ra"]);
        assert_eq!(sorted(&["r", "r0"]), ["r", "r0"]);
    }

    proptest::proptest! {
        /// The shortcut from the first difference orders like the walk from the start, for
        /// ids made of digits and a few other characters (so that digit runs meet).
        #[test]
        fn the_shortcut_orders_like_the_full_walk(
            a in "[0-9a_-]{0,12}", b in "[0-9a_-]{0,12}", prefix in "[0-9r]{0,6}"
        ) {
            let (a, b) = (format!("{prefix}{a}"), format!("{prefix}{b}"));
            proptest::prop_assert_eq!(
                natural_cmp(&a, &b),
                natural_walk(a.as_bytes(), b.as_bytes()),
                "{} vs {}", a, b
            );
        }
    }

    #[test]
    fn a_btree_map_lists_robots_in_natural_order() {
        let map: std::collections::BTreeMap<RobotId, usize> =
            (0..12).map(|idx| (RobotId::new(format!("r{idx}")).expect("id"), idx)).collect();
        let order: Vec<usize> = map.into_values().collect();
        assert_eq!(order, (0..12).collect::<Vec<_>>());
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
