//! [`RobotConfig`]: the serde mirror of one robot's drive configuration.
//!
//! The robot loads it from a TOML file ([`RobotConfig::from_toml_str`]), reports it inside
//! every [`crate::RobotStatus`] and answers `get` queries on `fleet/v1/robots/{id}/config`
//! with it as JSON. Every field has a default (the seed hardware of KINEMATICS.md), so an
//! empty TOML file is the default configuration.
//!
//! **Unknown keys:** the TOML path rejects them ([`ProtoError::UnknownConfigKey`]), because
//! a misspelt key in a hand-written file would silently keep the default. The JSON path
//! stays lenient and ignores them, like every report (only commands refuse unknown fields),
//! so that an older fleet can read a newer robot's configuration.

use serde::{Deserialize, Serialize};

use crate::decode::{Validate, check_positive, check_positive_at_most};
use crate::error::ProtoError;

/// Drive configuration of one robot (wheel geometry, motor model, loop timing, limits).
///
/// Valid (see [`Validate`]) when every number is finite and strictly positive; the error
/// names the field.
///
/// Example ([`RobotConfig::EXAMPLE_JSON`]; absent fields take their defaults):
#[doc = concat!("```json\n", wire_example!("robot_config.json"), "```")]
///
/// The same as TOML ([`RobotConfig::EXAMPLE_TOML`], a partial override):
#[doc = concat!("```toml\n", wire_example!("robot_config.toml"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RobotConfig {
    /// Wheel diameter, in m. Default 0.1016 (4 in omni wheel).
    pub wheel_diameter_m: f64,
    /// Encoder ticks per wheel revolution. Default 627.2 (VEX 393, torque gearing).
    pub ticks_per_rev: f64,
    /// Distance `R_m` from the chassis centre to each wheel's floor contact, in m. Default 0.2.
    pub center_to_wheel_m: f64,
    /// Heading gain `K` of `Δθ = K · Σ Δs_i`, in rad per m of summed wheel distance.
    /// `None` (the default) means the ideal `1 / (4 · center_to_wheel_m)`;
    /// see [`RobotConfig::effective_heading_gain_per_m`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub heading_gain_per_m: Option<f64>,
    /// Calibration factor applied to every wheel's distance (dimensionless). Default 1.0.
    pub wheel_scale: f64,
    /// Largest motor power command; powers are in `-max_power..=max_power`. Default 127.
    pub max_power: f64,
    /// Wheel surface speed at `max_power`, in m/s. Default 0.532
    /// (100 rpm · π · 0.1016 m / 60 s).
    pub wheel_free_speed_m_per_s: f64,
    /// Largest change of applied motor power, in power units per s. Default 800.
    pub slew_power_per_s: f64,
    /// Control loop period, in s. Default 0.025.
    pub loop_period_s: f64,
    /// Loaded wheel-speed time constant of the motors, in s, for the loop's lag
    /// feedforward (the powers lead the slew-limited ramp by `τ · rate`, so the wheels follow
    /// it). 0 turns the feedforward off. Default 0.060 (VEX 393, torque gearing).
    pub motor_time_constant_s: f64,
    /// Watchdog timeout: motors stop when no valid goal arrived for this long, in ms.
    /// Default 100.
    pub cmd_timeout_ms: u32,
    /// Largest accepted translation speed `hypot(vx, vy)`, in m/s.
    /// `None` (the default): derived by the service from the wheel model.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_speed_m_per_s: Option<f64>,
    /// Largest accepted `|omega|`, in rad/s.
    /// `None` (the default): derived by the service from the wheel model.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_omega_rad_per_s: Option<f64>,
    /// Radius of the robot's footprint, a circle around the chassis centre that covers the
    /// chassis and its wheels, in m (0 < r <= [`MAX_FOOTPRINT_RADIUS_M`]). The simulator
    /// collides footprints; the coordinator keeps them apart. Default 0.23: the default
    /// chassis puts its wheel contacts 0.2 m from the centre, and a 4 in wheel standing
    /// tangentially there reaches `hypot(0.2, 0.0508) + 15 mm` ≈ 0.222 m.
    pub footprint_radius_m: f64,
}

/// Largest accepted [`RobotConfig::footprint_radius_m`], in m.
pub const MAX_FOOTPRINT_RADIUS_M: f64 = 2.0;

impl RobotConfig {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("robot_config.json");

    /// The documented TOML example (a partial override), also checked by the unit tests.
    pub const EXAMPLE_TOML: &'static str = wire_example!("robot_config.toml");

    /// Every field (= TOML key) name, in declaration order.
    pub const FIELD_NAMES: &'static [&'static str] = &[
        "wheel_diameter_m",
        "ticks_per_rev",
        "center_to_wheel_m",
        "heading_gain_per_m",
        "wheel_scale",
        "max_power",
        "wheel_free_speed_m_per_s",
        "slew_power_per_s",
        "loop_period_s",
        "motor_time_constant_s",
        "cmd_timeout_ms",
        "max_speed_m_per_s",
        "max_omega_rad_per_s",
        "footprint_radius_m",
    ];

    /// Parses and validates a TOML configuration; missing keys take their defaults.
    ///
    /// Errors with [`ProtoError::Toml`] for invalid TOML or a wrongly typed value,
    /// [`ProtoError::UnknownConfigKey`] for a key not in [`RobotConfig::FIELD_NAMES`],
    /// then with the [`Validate`] error.
    pub fn from_toml_str(text: &str) -> Result<RobotConfig, ProtoError> {
        let table: toml::Table = toml::from_str(text).map_err(toml_error)?;
        if let Some(key) = table.keys().find(|key| !Self::FIELD_NAMES.contains(&key.as_str())) {
            return Err(ProtoError::UnknownConfigKey { key: key.clone() });
        }
        // Parse the text again (not the table) so that type errors keep their line numbers.
        let config: RobotConfig = toml::from_str(text).map_err(toml_error)?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML; `None` fields are left out (TOML has no null).
    ///
    /// Errors with [`ProtoError::Encode`] only if the toml crate fails, which it does not
    /// for this flat struct of numbers.
    pub fn to_toml_string(&self) -> Result<String, ProtoError> {
        toml::to_string(self).map_err(|error| ProtoError::Encode { message: error.to_string() })
    }

    /// The heading gain in use, in rad per m of summed wheel distance:
    /// `heading_gain_per_m`, or the ideal `1 / (4 · center_to_wheel_m)` when it is `None`.
    pub fn effective_heading_gain_per_m(&self) -> f64 {
        self.heading_gain_per_m.unwrap_or(1.0 / (4.0 * self.center_to_wheel_m))
    }
}

impl Default for RobotConfig {
    /// The seed hardware of KINEMATICS.md: 4 in omni wheels on VEX 393 motors (torque
    /// gearing, 627.2 ticks/rev), 0.2 m centre-to-wheel, 25 ms loop.
    fn default() -> Self {
        RobotConfig {
            wheel_diameter_m: 0.1016,
            ticks_per_rev: 627.2,
            center_to_wheel_m: 0.2,
            heading_gain_per_m: None,
            wheel_scale: 1.0,
            max_power: 127.0,
            wheel_free_speed_m_per_s: 0.532,
            slew_power_per_s: 800.0,
            loop_period_s: 0.025,
            motor_time_constant_s: 0.060,
            cmd_timeout_ms: 100,
            max_speed_m_per_s: None,
            max_omega_rad_per_s: None,
            footprint_radius_m: 0.23,
        }
    }
}

impl Validate for RobotConfig {
    fn validate(&self) -> Result<(), ProtoError> {
        check_positive("wheel_diameter_m", self.wheel_diameter_m)?;
        check_positive("ticks_per_rev", self.ticks_per_rev)?;
        check_positive("center_to_wheel_m", self.center_to_wheel_m)?;
        if let Some(gain) = self.heading_gain_per_m {
            check_positive("heading_gain_per_m", gain)?;
        }
        check_positive("wheel_scale", self.wheel_scale)?;
        check_positive("max_power", self.max_power)?;
        check_positive("wheel_free_speed_m_per_s", self.wheel_free_speed_m_per_s)?;
        check_positive("slew_power_per_s", self.slew_power_per_s)?;
        check_positive("loop_period_s", self.loop_period_s)?;
        if !(self.motor_time_constant_s.is_finite()
            && (0.0..=1.0).contains(&self.motor_time_constant_s))
        {
            return Err(ProtoError::OutOfRange {
                field: "motor_time_constant_s",
                value: self.motor_time_constant_s,
                min: 0.0,
                max: 1.0,
            });
        }
        check_positive("cmd_timeout_ms", f64::from(self.cmd_timeout_ms))?;
        if let Some(max_speed) = self.max_speed_m_per_s {
            check_positive("max_speed_m_per_s", max_speed)?;
        }
        if let Some(max_omega) = self.max_omega_rad_per_s {
            check_positive("max_omega_rad_per_s", max_omega)?;
        }
        check_positive_at_most(
            "footprint_radius_m",
            self.footprint_radius_m,
            MAX_FOOTPRINT_RADIUS_M,
        )
    }
}

fn toml_error(error: toml::de::Error) -> ProtoError {
    ProtoError::Toml { message: error.to_string() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn example_json_parses_and_round_trips() -> Result<(), ProtoError> {
        let config: RobotConfig = decode(RobotConfig::EXAMPLE_JSON.as_bytes())?;
        let expected = RobotConfig {
            heading_gain_per_m: Some(1.262),
            max_speed_m_per_s: Some(0.4),
            max_omega_rad_per_s: Some(1.5),
            ..RobotConfig::default()
        };
        assert_eq!(config, expected);
        let again: RobotConfig = decode(&encode(&config)?)?;
        assert_eq!(again, config);
        Ok(())
    }

    #[test]
    fn example_toml_parses() -> Result<(), ProtoError> {
        let config = RobotConfig::from_toml_str(RobotConfig::EXAMPLE_TOML)?;
        let expected = RobotConfig {
            wheel_diameter_m: 0.104,
            heading_gain_per_m: Some(1.262),
            max_speed_m_per_s: Some(0.4),
            ..RobotConfig::default()
        };
        assert_eq!(config, expected);
        Ok(())
    }

    #[test]
    fn empty_inputs_are_the_default() -> Result<(), ProtoError> {
        assert_eq!(RobotConfig::from_toml_str("")?, RobotConfig::default());
        assert_eq!(decode::<RobotConfig>(b"{}")?, RobotConfig::default());
        assert_eq!(RobotConfig::default().validate(), Ok(()));
        Ok(())
    }

    #[test]
    fn defaults_match_the_seed_hardware() {
        let config = RobotConfig::default();
        let free_speed = 100.0 * std::f64::consts::PI * 0.1016 / 60.0;
        assert!((config.wheel_free_speed_m_per_s - free_speed).abs() < 1e-3);
        assert_eq!(config.effective_heading_gain_per_m(), 1.25);
        let calibrated = RobotConfig { heading_gain_per_m: Some(1.3), ..config };
        assert_eq!(calibrated.effective_heading_gain_per_m(), 1.3);
    }

    #[test]
    fn toml_round_trips() -> Result<(), ProtoError> {
        for config in
            [RobotConfig::default(), decode::<RobotConfig>(RobotConfig::EXAMPLE_JSON.as_bytes())?]
        {
            let text = config.to_toml_string()?;
            assert_eq!(RobotConfig::from_toml_str(&text)?, config, "{text}");
        }
        Ok(())
    }

    #[test]
    fn field_names_match_the_struct() -> Result<(), ProtoError> {
        let all_set: RobotConfig = decode(RobotConfig::EXAMPLE_JSON.as_bytes())?;
        let value = serde_json::to_value(&all_set).map_err(|error| ProtoError::json(&error))?;
        let mut keys: Vec<&str> = value
            .as_object()
            .map(|object| object.keys().map(String::as_str).collect())
            .unwrap_or_default();
        keys.sort_unstable();
        let mut expected = RobotConfig::FIELD_NAMES.to_vec();
        expected.sort_unstable();
        assert_eq!(keys, expected);
        Ok(())
    }

    #[test]
    fn json_ignores_unknown_fields() -> Result<(), ProtoError> {
        let config: RobotConfig = decode(br#"{"max_power": 100, "future_field": [1, 2]}"#)?;
        assert_eq!(config.max_power, 100.0);
        Ok(())
    }

    #[test]
    fn bad_toml_is_rejected() {
        #[rustfmt::skip]
        let cases: &[(&str, &str, Option<&str>)] = &[
            ("wheel_diameter_m = -0.1", "not_positive", Some("wheel_diameter_m")),
            ("ticks_per_rev = 0.0", "not_positive", Some("ticks_per_rev")),
            ("center_to_wheel_m = 0", "not_positive", Some("center_to_wheel_m")),
            ("heading_gain_per_m = -1.25", "not_positive", Some("heading_gain_per_m")),
            ("wheel_scale = nan", "non_finite", Some("wheel_scale")),
            ("max_power = inf", "non_finite", Some("max_power")),
            ("slew_power_per_s = -400", "not_positive", Some("slew_power_per_s")),
            ("loop_period_s = 0.0", "not_positive", Some("loop_period_s")),
            ("cmd_timeout_ms = 0", "not_positive", Some("cmd_timeout_ms")),
            ("cmd_timeout_ms = -5", "toml", None),
            ("cmd_timeout_ms = 2.5", "toml", None),
            ("max_speed_m_per_s = 0", "not_positive", Some("max_speed_m_per_s")),
            ("max_omega_rad_per_s = -1", "not_positive", Some("max_omega_rad_per_s")),
            ("footprint_radius_m = 0", "not_positive", Some("footprint_radius_m")),
            ("footprint_radius_m = 2.5", "out_of_range", Some("footprint_radius_m")),
            ("wheel_diamter_m = 0.1", "unknown_config_key", Some("wheel_diamter_m")),
            ("[drive]\nwheel_diameter_m = 0.1", "unknown_config_key", Some("drive")),
            ("max_power = \"127\"", "toml", None),
            ("max_power = ", "toml", None),
            ("max_power = 1\nmax_power = 2", "toml", None),
        ];
        for (text, kind, field) in cases {
            match RobotConfig::from_toml_str(text) {
                Err(error) => {
                    assert_eq!(error.kind(), *kind, "{text:?}: {error}");
                    assert_eq!(error.field(), *field, "{text:?}: {error}");
                    if let Some(field) = field {
                        assert!(error.to_string().contains(field), "{text:?}: {error}");
                    }
                }
                Ok(config) => panic!("{text:?} was accepted as {config:?}"),
            }
        }
    }

    #[test]
    fn integers_are_accepted_for_floats() -> Result<(), ProtoError> {
        let config = RobotConfig::from_toml_str("max_power = 100\nslew_power_per_s = 250")?;
        assert_eq!(config.max_power, 100.0);
        assert_eq!(config.slew_power_per_s, 250.0);
        Ok(())
    }
}
