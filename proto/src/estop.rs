//! [`EstopCommand`]: engage or release an emergency stop.
//!
//! Travels on [`crate::FLEET_ESTOP_KEY`] (`fleet/v1/estop`, every robot) and on
//! `fleet/v1/robots/{id}/estop` (one robot). Robots latch each kind separately
//! ([`crate::EstopState`]): an engaged stop holds the motors at 0 until a command with
//! `engaged: false` arrives on the same key.

use serde::{Deserialize, Serialize};

use crate::decode::{Validate, check_reason};
use crate::error::ProtoError;
use crate::robot_id::{default_sender, validate_sender};

/// Engage (`true`) or release (`false`) an emergency stop.
///
/// Valid when `sender` follows the robot-id rules and `reason` is at most
/// [`crate::MAX_REASON_CHARS`] characters. `sender` defaults to `"anonymous"`, `reason`
/// to `None`. A command: unknown fields are refused ([`ProtoError::UnknownField`]).
///
/// Example ([`EstopCommand::EXAMPLE_JSON`]):
#[doc = concat!("```json\n", wire_example!("estop_command.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstopCommand {
    /// `true` engages (latches) the stop, `false` releases it.
    pub engaged: bool,
    /// Who sent the command: 1..=64 characters of `[A-Za-z0-9_-]`, default `"anonymous"`.
    #[serde(default = "default_sender")]
    #[cfg_attr(
        feature = "openapi",
        schema(pattern = "^[A-Za-z0-9_-]{1,64}$", min_length = 1, max_length = 64)
    )]
    pub sender: String,
    /// Free-text reason for logs and the dashboard, at most 256 characters.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(max_length = 256))]
    pub reason: Option<String>,
    /// The leading coordinator's epoch ([`crate::leader`]), when it leads through a shared
    /// store: a robot refuses a command whose epoch is older than the newest it has seen.
    /// Absent for operators and tools: not fenced.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epoch: Option<u64>,
}

impl EstopCommand {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("estop_command.json");
}

impl Validate for EstopCommand {
    fn validate(&self) -> Result<(), ProtoError> {
        validate_sender(&self.sender)?;
        check_reason("reason", self.reason.as_deref())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn example_parses_and_round_trips() -> Result<(), ProtoError> {
        let command: EstopCommand = decode(EstopCommand::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(
            command,
            EstopCommand {
                engaged: true,
                sender: "operator".into(),
                reason: Some("person on the field".into()),
                epoch: None,
            }
        );
        let again: EstopCommand = decode(&encode(&command)?)?;
        assert_eq!(again, command);
        Ok(())
    }

    #[test]
    fn minimal_command_uses_defaults() -> Result<(), ProtoError> {
        let command: EstopCommand = decode(br#"{"engaged":false}"#)?;
        assert!(!command.engaged);
        assert_eq!(command.sender, "anonymous");
        assert_eq!(command.reason, None);
        Ok(())
    }

    #[test]
    fn rejects_long_reason_and_bad_sender() {
        let long = format!(r#"{{"engaged":true,"reason":"{}"}}"#, "x".repeat(257));
        assert_eq!(
            decode::<EstopCommand>(long.as_bytes()),
            Err(ProtoError::TooLong { field: "reason", len: 257, max: 256 })
        );
        let bad_sender = decode::<EstopCommand>(br#"{"engaged":true,"sender":"a/b"}"#);
        assert_eq!(bad_sender.map_err(|error| error.kind()), Err("invalid_name"));
        assert_eq!(
            decode::<EstopCommand>(br#"{"sender":"x"}"#).map_err(|error| error.kind()),
            Err("json")
        );
    }
}
