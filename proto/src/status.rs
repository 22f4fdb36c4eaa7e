//! [`RobotStatus`]: a robot's health report, with its watchdog and e-stop state.
//!
//! Published by each robot on `fleet/v1/robots/{id}/status`, a few times per second, so
//! the fleet and the dashboard can show what the robot is doing and why it rejects goals.
//! Counters are cumulative since the robot process started.

use serde::{Deserialize, Serialize};

use crate::config::RobotConfig;
use crate::decode::{Validate, check_finite, check_range, check_reason};
use crate::error::ProtoError;
use crate::robot_id::RobotId;

/// State of the robot's command watchdog. Serialized lowercase: `"ok"` or `"idle"`.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WatchdogState {
    /// A fresh goal (younger than its `ttl_ms` and the robot's `cmd_timeout_ms`) is being applied.
    Ok,
    /// No goal yet, or the last one timed out: motor powers are driven to 0.
    Idle,
}

/// The robot's latched emergency-stop flags. Motors are held at 0 while either is set.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct EstopState {
    /// Latched by an engaged command on `fleet/v1/estop`; cleared by a released one there.
    pub fleet: bool,
    /// Latched by an engaged command on `fleet/v1/robots/{id}/estop`; cleared by a released one there.
    pub robot: bool,
}

impl EstopState {
    /// `true` if either stop is latched.
    pub fn engaged(&self) -> bool {
        self.fleet || self.robot
    }
}

/// A robot's health report.
///
/// Valid (see [`Validate`]) when `config` is valid, every number is finite, every motor
/// power is within `±config.max_power` and `last_reject_reason` is at most
/// [`crate::MAX_REASON_CHARS`] characters.
///
/// Example ([`RobotStatus::EXAMPLE_JSON`]):
#[doc = concat!("```json\n", wire_example!("robot_status.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotStatus {
    /// The robot reporting.
    pub robot_id: RobotId,
    /// Sequence number, +1 per published status.
    pub seq: u64,
    /// Sender's wall clock, in ms since the Unix epoch.
    pub stamp_ms: u64,
    /// Motor powers applied in the last loop, wheel order 0..=3 as in ARCHITECTURE.md
    /// ("Conventions" → "Wheels": front-right, front-left, back-left, back-right), each in
    /// `-max_power..=max_power`.
    pub motor_powers: [f64; 4],
    /// Command watchdog state.
    pub watchdog: WatchdogState,
    /// Latched emergency-stop flags.
    pub estop: EstopState,
    /// Slip residual of the last loop, `ρ = Δs_0 − Δs_1 + Δs_2 − Δs_3`, in m.
    pub slip_residual_m: f64,
    /// `true` while the slip residual stays beyond its quantization threshold.
    pub slip_detected: bool,
    /// Loops that started later than their deadline.
    pub late_ticks: u64,
    /// Velocity goals rejected (decode, validation or limit errors).
    pub rejected_goals: u64,
    /// Velocity goals accepted and applied.
    pub applied_goals: u64,
    /// Control loops run.
    pub loops: u64,
    /// Contacts (collisions with another robot or the field wall) the hardware reported
    /// since the robot started; each is also an event on `fleet/v1/robots/{id}/contacts`.
    /// The simulator detects them; hardware without bumpers reports 0.
    #[serde(default)]
    pub contacts: u64,
    /// The message of the last rejected goal, at most 256 characters; `None` if none yet.
    #[serde(default)]
    pub last_reject_reason: Option<String>,
    /// The configuration the robot runs with.
    pub config: RobotConfig,
    /// `true` when this status was republished from a recording by `fleet play`, not sent by
    /// a running robot. The coordinator refuses goals and teleop to a robot whose latest
    /// status says so. Robots always send `false`; absent means `false`.
    #[serde(default)]
    pub replay: bool,
    /// The robot service's run, as in [`crate::Pose::incarnation`] (0 when not set), below 2^53.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(maximum = 9_007_199_254_740_991_u64))]
    pub incarnation: u64,
    /// The newest coordinator epoch the robot has seen ([`crate::leader`]); 0 when none.
    #[serde(default)]
    pub coordinator_epoch: u64,
    /// Commands refused because their epoch was older than [`RobotStatus::coordinator_epoch`]
    /// (a deposed coordinator's), since the robot started.
    #[serde(default)]
    pub stale_epoch_commands: u64,
    /// The hardware fault that keeps the motors off, at most 256 characters: a motor
    /// controller silent for its 100 ms watchdog, a link down, an e-stop input. `None` while
    /// the hardware is fine. The coordinator refuses goals and teleop to a robot whose latest
    /// status names one (409 `hardware_fault`).
    #[serde(default)]
    pub hardware_fault: Option<String>,
    /// The motor-controller link, for a robot on real hardware; `None` for a simulated one.
    #[serde(default)]
    pub hardware: Option<Box<crate::HardwareStatus>>,
}

impl RobotStatus {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("robot_status.json");
}

impl Validate for RobotStatus {
    fn validate(&self) -> Result<(), ProtoError> {
        self.config.validate()?;
        let max_power = self.config.max_power;
        for power in self.motor_powers {
            check_range("motor_powers", power, -max_power, max_power)?;
        }
        check_finite("slip_residual_m", self.slip_residual_m)?;
        check_reason("last_reject_reason", self.last_reject_reason.as_deref())?;
        check_reason("hardware_fault", self.hardware_fault.as_deref())?;
        if let Some(supply_v) = self.hardware.as_ref().and_then(|hardware| hardware.supply_v) {
            check_finite("hardware.supply_v", supply_v)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn example_parses_and_round_trips() -> Result<(), ProtoError> {
        let status: RobotStatus = decode(RobotStatus::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(status.robot_id.as_str(), "r1");
        assert_eq!(status.motor_powers, [63.82, 0.64, 63.82, 127.0]);
        assert_eq!(status.watchdog, WatchdogState::Ok);
        assert_eq!(status.estop, EstopState::default());
        assert!(!status.estop.engaged());
        assert_eq!(status.applied_goals, 1180);
        assert_eq!(status.contacts, 1);
        assert_eq!(status.config, RobotConfig::default());
        assert!(!status.replay);
        let again: RobotStatus = decode(&encode(&status)?)?;
        assert_eq!(again, status);
        Ok(())
    }

    #[test]
    fn replay_defaults_to_false_and_round_trips() -> Result<(), ProtoError> {
        let without = RobotStatus::EXAMPLE_JSON.replace("\"replay\": false,", "");
        assert_ne!(without, RobotStatus::EXAMPLE_JSON, "the example names the field");
        assert!(!decode::<RobotStatus>(without.as_bytes())?.replay);
        let played = RobotStatus::EXAMPLE_JSON.replace("\"replay\": false", "\"replay\": true");
        let status: RobotStatus = decode(played.as_bytes())?;
        assert!(status.replay);
        assert!(decode::<RobotStatus>(&encode(&status)?)?.replay);
        Ok(())
    }

    #[test]
    fn enums_serialize_lowercase() -> Result<(), serde_json::Error> {
        assert_eq!(serde_json::to_string(&WatchdogState::Ok)?, "\"ok\"");
        assert_eq!(serde_json::to_string(&WatchdogState::Idle)?, "\"idle\"");
        let estop = EstopState { fleet: true, robot: false };
        assert!(estop.engaged());
        assert_eq!(serde_json::to_string(&estop)?, r#"{"fleet":true,"robot":false}"#);
        Ok(())
    }

    #[test]
    fn rejects_bad_values() -> Result<(), ProtoError> {
        let status: RobotStatus = decode(RobotStatus::EXAMPLE_JSON.as_bytes())?;

        let mut too_much_power = status.clone();
        too_much_power.motor_powers[2] = 127.5;
        assert_eq!(
            too_much_power.validate(),
            Err(ProtoError::OutOfRange {
                field: "motor_powers",
                value: 127.5,
                min: -127.0,
                max: 127.0
            })
        );

        let mut nan_power = status.clone();
        nan_power.motor_powers[0] = f64::NAN;
        assert_eq!(nan_power.validate(), Err(ProtoError::NonFinite { field: "motor_powers" }));

        let mut bad_config = status.clone();
        bad_config.config.loop_period_s = 0.0;
        assert_eq!(bad_config.validate().map_err(|error| error.kind()), Err("not_positive"));

        let mut long_reason = status;
        long_reason.last_reject_reason = Some("x".repeat(300));
        assert_eq!(long_reason.validate().map_err(|error| error.kind()), Err("too_long"));
        Ok(())
    }
}
