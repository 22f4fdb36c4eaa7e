//! [`LeaderNotice`]: which coordinator leads the fleet, and its epoch.
//!
//! Published on [`crate::COORDINATOR_LEADER_KEY`] (`fleet/v1/coordinator/leader`) by the
//! coordinator that holds the lease of a shared store (failover: two coordinators on one
//! PostgreSQL), when it takes the lead and then every half second. Every command that
//! coordinator sends (`cmd_vel`, `set_pose`, an e-stop release) carries the same `epoch`.
//! A robot keeps the newest epoch it has seen, from a notice or a command, and refuses a
//! command with an older one: a coordinator that was deposed while it was paused (SIGSTOP,
//! a partition) can never drive a robot again. Commands without an epoch (operators,
//! tools, a coordinator without a shared store) are not fenced.

use serde::{Deserialize, Serialize};

use crate::decode::Validate;
use crate::error::ProtoError;
use crate::robot_id::validate_sender;

/// The leading coordinator and its epoch.
///
/// Valid when `leader` follows the robot-id rules. A report: unknown fields are ignored.
///
/// Example ([`LeaderNotice::EXAMPLE_JSON`]):
#[doc = concat!("```json\n", wire_example!("leader_notice.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LeaderNotice {
    /// The leader's sender name, as in its commands' `sender`.
    pub leader: String,
    /// Its epoch: +1 at every change of leader, never reused (the store counts them).
    pub epoch: u64,
    /// Its HTTP API address, as it was told to listen, if it has one.
    #[serde(default)]
    pub api: Option<String>,
}

impl LeaderNotice {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("leader_notice.json");
}

impl Validate for LeaderNotice {
    fn validate(&self) -> Result<(), ProtoError> {
        validate_sender(&self.leader)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn example_parses_and_round_trips() -> Result<(), ProtoError> {
        let notice: LeaderNotice = decode(LeaderNotice::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(notice.epoch, 7);
        let again: LeaderNotice = decode(&encode(&notice)?)?;
        assert_eq!(again, notice);
        Ok(())
    }

    #[test]
    fn a_bad_leader_name_is_refused() {
        let bad = decode::<LeaderNotice>(br#"{"leader":"a/b","epoch":1}"#);
        assert_eq!(bad.map_err(|error| error.kind()), Err("invalid_name"));
    }
}
