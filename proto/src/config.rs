//! [`RobotConfig`]: the serde mirror of one robot's drive configuration.
//!
//! The robot loads it from a TOML file ([`RobotConfig::from_toml_str`]), reports it inside
//! every [`crate::RobotStatus`] and answers `get` queries on `fleet/v1/robots/{id}/config`
//! with it as JSON. Every field has a default (the seed's hardware: ARCHITECTURE.md,
//! "Conventions" → "Default hardware"), so an empty TOML file is the default configuration.
//!
//! **Unknown keys:** the TOML path rejects them ([`ProtoError::UnknownConfigKey`]), because
//! a misspelt key in a hand-written file would silently keep the default. The JSON path
//! stays lenient and ignores them, like every report (only commands refuse unknown fields),
//! so that an older fleet can read a newer robot's configuration.

use serde::{Deserialize, Serialize};

use crate::decode::{Validate, check_positive, check_positive_at_most, check_range};
use crate::error::ProtoError;

/// Drive configuration of one robot (wheel geometry, motor model, loop timing, limits).
///
/// Valid (see [`Validate`]) when every number is finite and strictly positive, the loop
/// period and the footprint are within their bounds, and every quantity the robot derives
/// from two or more fields is finite and positive too (metres per tick, encoder ticks per
/// loop, the heading gain, the fastest translation and rotation, the mixer's scales): a
/// `wheel_diameter_m` of `1e308` over `ticks_per_rev = 1e-308` makes every pose NaN. The
/// error names the field, or the derived quantity with its formula.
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
    /// Control loop period, in s (0.001 to 1). Default 0.025.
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
///
/// The robots of this fleet are VEX-scale X-drives (0.23 m by default). A 1 m radius is a
/// robot 2 m across, more than half the default 3.66 m field; a wider one leaves the
/// coordinator almost no pose to plan on that field and the simulator no start grid, and is
/// far likelier a misplaced decimal point (1.9 for 0.19) than a robot. (The field itself is
/// the coordinator's and the simulator's setting, so the bound is not the field's size.)
pub const MAX_FOOTPRINT_RADIUS_M: f64 = 1.0;

/// Shortest accepted [`RobotConfig::loop_period_s`], in s: the simulator's physics sub-step.
pub(crate) const MIN_LOOP_PERIOD_S: f64 = 0.001;

/// Longest accepted [`RobotConfig::loop_period_s`], in s: the loop's period becomes a timer
/// (a zero one panics, a huge one overflows), and a loop slower than this cannot keep the
/// 100 ms watchdog.
pub(crate) const MAX_LOOP_PERIOD_S: f64 = 1.0;

/// Most encoder ticks one wheel may turn in one loop at free speed: a loop's tick deltas are
/// `i32` on the wire ([`crate::Ticks`]).
pub(crate) const MAX_TICKS_PER_LOOP: f64 = i32::MAX as f64;

/// What the robot service computes from two or more fields of a [`RobotConfig`]
/// ([`RobotConfig::derived`]); valid configurations have every one finite and positive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct DerivedQuantities {
    /// Wheel distance per encoder tick, `π · wheel_diameter_m · wheel_scale / ticks_per_rev`,
    /// in m (`drive::DriveConfig::wheel_m_per_tick`).
    pub wheel_m_per_tick: f64,
    /// Encoder ticks one wheel turns per loop at free speed,
    /// `wheel_free_speed_m_per_s · loop_period_s / wheel_m_per_tick`.
    pub ticks_per_loop_at_free_speed: f64,
    /// The heading gain in use, rad per m ([`RobotConfig::effective_heading_gain_per_m`]).
    pub heading_gain_per_m: f64,
    /// Fastest translation the wheels allow, `√2 · wheel_free_speed_m_per_s`, in m/s (the
    /// default `max_speed_m_per_s`).
    pub max_translation_m_per_s: f64,
    /// Fastest rotation the wheels allow, `wheel_free_speed_m_per_s / center_to_wheel_m`, in
    /// rad/s (the default `max_omega_rad_per_s`).
    pub max_rotation_rad_per_s: f64,
    /// The mixer's power per m/s of wheel speed, `max_power / wheel_free_speed_m_per_s`.
    pub power_per_m_per_s: f64,
    /// Wheel speed per unit of power, `wheel_free_speed_m_per_s / max_power`, in m/s (the
    /// mixer's inverse, the simulated motors).
    pub m_per_s_per_power: f64,
}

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

    /// The quantities the robot derives from two or more fields (not validated: see
    /// [`Validate`], which checks each of them).
    pub(crate) fn derived(&self) -> DerivedQuantities {
        let wheel_m_per_tick =
            std::f64::consts::PI * self.wheel_diameter_m * self.wheel_scale / self.ticks_per_rev;
        let free_speed = self.wheel_free_speed_m_per_s;
        DerivedQuantities {
            wheel_m_per_tick,
            ticks_per_loop_at_free_speed: free_speed * self.loop_period_s / wheel_m_per_tick,
            heading_gain_per_m: self.effective_heading_gain_per_m(),
            max_translation_m_per_s: std::f64::consts::SQRT_2 * free_speed,
            max_rotation_rad_per_s: free_speed / self.center_to_wheel_m,
            power_per_m_per_s: self.max_power / free_speed,
            m_per_s_per_power: free_speed / self.max_power,
        }
    }

    /// Each derived quantity finite and positive, and the ticks of a loop within
    /// [`MAX_TICKS_PER_LOOP`]; the error names the quantity with its formula.
    fn validate_derived(&self) -> Result<(), ProtoError> {
        let derived = self.derived();
        let positive = [
            (
                "wheel_m_per_tick = π · wheel_diameter_m · wheel_scale / ticks_per_rev",
                derived.wheel_m_per_tick,
            ),
            (
                "encoder ticks per loop at free speed = wheel_free_speed_m_per_s · \
                 loop_period_s / wheel_m_per_tick",
                derived.ticks_per_loop_at_free_speed,
            ),
            (
                "heading_gain_per_m (by default 1 / (4 · center_to_wheel_m))",
                derived.heading_gain_per_m,
            ),
            (
                "max translation speed = √2 · wheel_free_speed_m_per_s",
                derived.max_translation_m_per_s,
            ),
            (
                "max rotation speed = wheel_free_speed_m_per_s / center_to_wheel_m",
                derived.max_rotation_rad_per_s,
            ),
            ("max_power / wheel_free_speed_m_per_s", derived.power_per_m_per_s),
            ("wheel_free_speed_m_per_s / max_power", derived.m_per_s_per_power),
        ];
        for (quantity, value) in positive {
            check_positive(quantity, value)?;
        }
        check_positive_at_most(
            "encoder ticks per loop at free speed = wheel_free_speed_m_per_s · loop_period_s \
             / wheel_m_per_tick",
            derived.ticks_per_loop_at_free_speed,
            MAX_TICKS_PER_LOOP,
        )
    }
}

impl Default for RobotConfig {
    /// The seed's hardware (ARCHITECTURE.md, "Conventions" → "Default hardware"): 4 in omni
    /// wheels on VEX 393 motors (torque gearing, 627.2 ticks/rev), 0.2 m centre-to-wheel,
    /// 25 ms loop.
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
        check_range("loop_period_s", self.loop_period_s, MIN_LOOP_PERIOD_S, MAX_LOOP_PERIOD_S)?;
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
        )?;
        self.validate_derived()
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
            ("footprint_radius_m = 1.9", "out_of_range", Some("footprint_radius_m")),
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

    /// Every field valid alone, a derived quantity not finite, zero or out of bounds: refused,
    /// naming the quantity. Fails if any of these configurations validates (the first one
    /// made `fleet replay` print NaN rows and `fleet robot` run with no pose).
    #[test]
    fn configurations_whose_derived_quantities_are_not_finite_are_refused() {
        #[rustfmt::skip]
        let cases: &[(&str, &str, &str)] = &[
            ("wheel_diameter_m = 1e308\nticks_per_rev = 1e-308", "non_finite", "wheel_m_per_tick ="),
            ("wheel_diameter_m = 1e-300\nticks_per_rev = 1e300", "not_positive", "wheel_m_per_tick ="),
            ("wheel_scale = 1e-322", "not_positive", "wheel_m_per_tick ="),
            ("ticks_per_rev = 1e12", "out_of_range", "encoder ticks per loop at free speed"),
            ("wheel_diameter_m = 1e300\nwheel_free_speed_m_per_s = 1e-300\nmax_power = 1e-300", "not_positive", "encoder ticks per loop"),
            ("center_to_wheel_m = 1e-310", "non_finite", "heading_gain_per_m (by default"),
            ("wheel_diameter_m = 1e300\nwheel_free_speed_m_per_s = 1.5e308", "non_finite", "max translation speed"),
            ("wheel_diameter_m = 1e300\nwheel_free_speed_m_per_s = 1e300\ncenter_to_wheel_m = 1e-10\nheading_gain_per_m = 1.25", "non_finite", "max rotation speed"),
            ("max_power = 1e300\nwheel_free_speed_m_per_s = 1e-10", "non_finite", "max_power / wheel_free_speed_m_per_s"),
            ("wheel_diameter_m = 1e10\nwheel_free_speed_m_per_s = 1e10\nmax_power = 1e-300", "non_finite", "wheel_free_speed_m_per_s / max_power"),
            ("loop_period_s = 1e308", "out_of_range", "loop_period_s"),
            ("loop_period_s = 1e-9", "out_of_range", "loop_period_s"),
            ("footprint_radius_m = 1.0000001", "out_of_range", "footprint_radius_m"),
        ];
        for (text, kind, quantity) in cases {
            match RobotConfig::from_toml_str(text) {
                Err(error) => {
                    assert_eq!(error.kind(), *kind, "{text:?}: {error}");
                    let field = error.field().unwrap_or_default();
                    assert!(field.starts_with(quantity), "{text:?}: {error}");
                    assert!(error.to_string().contains(quantity), "{text:?}: {error}");
                }
                Ok(config) => panic!("{text:?} was accepted: {:?}", config.derived()),
            }
        }
    }

    /// The bounds themselves are valid, and so are a real robot's derived quantities.
    #[test]
    fn the_bounds_and_a_real_robot_are_valid() -> Result<(), ProtoError> {
        for text in [
            "footprint_radius_m = 1.0",
            "loop_period_s = 0.001",
            "loop_period_s = 1.0",
            "ticks_per_rev = 100000",
            "wheel_diameter_m = 0.5\nwheel_free_speed_m_per_s = 5.0\ncenter_to_wheel_m = 0.6",
        ] {
            RobotConfig::from_toml_str(text).map_err(|error| ProtoError::Toml {
                message: format!("{text:?} refused: {error}"),
            })?;
        }
        let derived = RobotConfig::default().derived();
        assert!((derived.wheel_m_per_tick - std::f64::consts::PI * 0.1016 / 627.2).abs() < 1e-15);
        assert!((derived.ticks_per_loop_at_free_speed - 26.14).abs() < 0.01, "{derived:?}");
        assert!((derived.max_rotation_rad_per_s - 2.66).abs() < 1e-9, "{derived:?}");
        Ok(())
    }

    #[test]
    fn integers_are_accepted_for_floats() -> Result<(), ProtoError> {
        let config = RobotConfig::from_toml_str("max_power = 100\nslew_power_per_s = 250")?;
        assert_eq!(config.max_power, 100.0);
        assert_eq!(config.slew_power_per_s, 250.0);
        Ok(())
    }
}
