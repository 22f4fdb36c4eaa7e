//! The service edge between the wire configuration (`proto::RobotConfig`, TOML/JSON) and the
//! validated drive math configuration (`drive::DriveConfig`).

use drive::{DriveConfig, DriveParams};
use proto::RobotConfig;

/// Why a robot configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RobotConfigError {
    /// The wire form failed its own checks (or TOML parsing).
    #[error(transparent)]
    Proto(#[from] proto::ProtoError),
    /// The drive math rejected a value.
    #[error(transparent)]
    Drive(#[from] drive::ConfigError),
}

/// Converts the wire configuration into drive parameters, field by field.
pub fn drive_params(config: &RobotConfig) -> DriveParams {
    DriveParams {
        wheel_diameter_m: config.wheel_diameter_m,
        ticks_per_rev: config.ticks_per_rev,
        center_to_wheel_m: config.center_to_wheel_m,
        heading_gain_per_m: config.heading_gain_per_m,
        wheel_scale: config.wheel_scale,
        max_power: config.max_power,
        wheel_free_speed_m_per_s: config.wheel_free_speed_m_per_s,
        slew_power_per_s: config.slew_power_per_s,
        loop_period_s: config.loop_period_s,
        motor_time_constant_s: config.motor_time_constant_s,
    }
}

/// Validates the wire configuration and builds the drive configuration.
pub fn drive_config(config: &RobotConfig) -> Result<DriveConfig, RobotConfigError> {
    proto::Validate::validate(config)?;
    Ok(DriveConfig::new(drive_params(config))?)
}

/// Reads a robot configuration from TOML text (an empty text is the default robot).
pub fn load_toml(text: &str) -> Result<(RobotConfig, DriveConfig), RobotConfigError> {
    let config = RobotConfig::from_toml_str(text)?;
    let drive = drive_config(&config)?;
    Ok((config, drive))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_wire_config_is_the_default_drive_config() {
        let (wire, drive) = load_toml("").expect("defaults are valid");
        assert_eq!(wire, RobotConfig::default());
        let reference = DriveConfig::default();
        assert_eq!(drive.heading_gain_per_m(), reference.heading_gain_per_m());
        assert_eq!(drive.wheel_m_per_tick(), reference.wheel_m_per_tick());
        assert_eq!(drive.slew_power_per_s(), reference.slew_power_per_s());
        assert!(
            (drive.wheel_free_speed_m_per_s() - reference.wheel_free_speed_m_per_s()).abs() < 1e-3
        );
    }

    #[test]
    fn bad_values_are_errors() {
        assert!(load_toml("center_to_wheel_m = 0.0").is_err());
        assert!(load_toml("heading_gain_per_m = -1.0").is_err());
        assert!(load_toml("center_to_wheel_m = \"wide\"").is_err());
    }
}
