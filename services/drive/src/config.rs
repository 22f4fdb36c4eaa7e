//! Robot geometry and limits: [`DriveParams`] (plain, all fields public, defaults from the
//! seed's hardware table) validated into [`DriveConfig`] ("parse, don't validate").
//!
//! TOML loading lives at the service edge (`proto::RobotConfig`), because this crate knows
//! no serde; it converts into [`DriveParams`] field by field.

use std::f64::consts::PI;

/// Unvalidated drive parameters. Every field has a unit suffix; defaults are the seed's
/// hardware: VEX 393 motors in torque gearing, 4 in omni wheels, a 25 ms loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveParams {
    /// Nominal wheel diameter. Default 0.1016 m (4 in omni wheel).
    pub wheel_diameter_m: f64,
    /// Encoder ticks per wheel revolution. Default 627.2 (393 integrated encoder, torque gearing).
    pub ticks_per_rev: f64,
    /// Distance from the chassis centre to each wheel's floor contact, `R_m`. Default 0.2 m.
    pub center_to_wheel_m: f64,
    /// Heading calibration `K` in rad per metre of summed wheel distance (formula 2).
    /// `None` means the ideal `1 / (4 · center_to_wheel_m)`.
    pub heading_gain_per_m: Option<f64>,
    /// Multiplier on every wheel's distance per tick, found by a straight calibration run.
    /// Default 1.0.
    pub wheel_scale: f64,
    /// Largest motor power magnitude `u`. Default 127.
    pub max_power: f64,
    /// Wheel surface speed at `max_power` (free speed). Default 0.532 m/s (100 rpm, 4 in wheel).
    pub wheel_free_speed_m_per_s: f64,
    /// Largest change of applied motor power per second. Default 800 /s (0 → 127 in ≈ 0.16 s; a body acceleration of ≈ 4.7 m/s², inside traction).
    pub slew_power_per_s: f64,
    /// Control loop period. Default 0.025 s.
    pub loop_period_s: f64,
    /// Loaded wheel-speed time constant of the motors, for the lag feedforward
    /// ([`crate::lag::LagFeedforward`]); 0 disables it. Default 0.060 s.
    pub motor_time_constant_s: f64,
}

impl Default for DriveParams {
    fn default() -> Self {
        Self {
            wheel_diameter_m: 0.1016,
            ticks_per_rev: 627.2,
            center_to_wheel_m: 0.2,
            heading_gain_per_m: None,
            wheel_scale: 1.0,
            max_power: 127.0,
            wheel_free_speed_m_per_s: 100.0 / 60.0 * PI * 0.1016,
            slew_power_per_s: 800.0,
            loop_period_s: 0.025,
            motor_time_constant_s: 0.060,
        }
    }
}

/// A rejected configuration value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// A value that must be a finite number greater than zero was not.
    #[error("drive config: `{field}` must be a finite number > 0, got {value}")]
    NotPositiveFinite {
        /// Field name, as in [`DriveParams`].
        field: &'static str,
        /// The rejected value.
        value: f64,
    },
}

/// Validated drive configuration: every value finite and positive.
///
/// Construct with [`DriveConfig::new`]; read with the accessors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveConfig {
    params: DriveParams,
    heading_gain_per_m: f64,
    wheel_m_per_tick: f64,
}

impl DriveConfig {
    /// Validates `params`. Non-finite or non-positive values are errors naming the field.
    pub fn new(params: DriveParams) -> Result<Self, ConfigError> {
        let checks = [
            ("wheel_diameter_m", params.wheel_diameter_m),
            ("ticks_per_rev", params.ticks_per_rev),
            ("center_to_wheel_m", params.center_to_wheel_m),
            ("wheel_scale", params.wheel_scale),
            ("max_power", params.max_power),
            ("wheel_free_speed_m_per_s", params.wheel_free_speed_m_per_s),
            ("slew_power_per_s", params.slew_power_per_s),
            ("loop_period_s", params.loop_period_s),
        ];
        for (field, value) in checks {
            positive_finite(field, value)?;
        }
        if !(params.motor_time_constant_s.is_finite() && params.motor_time_constant_s >= 0.0) {
            return Err(ConfigError::NotPositiveFinite {
                field: "motor_time_constant_s",
                value: params.motor_time_constant_s,
            });
        }
        let heading_gain_per_m = match params.heading_gain_per_m {
            Some(k) => positive_finite("heading_gain_per_m", k)?,
            None => 1.0 / (4.0 * params.center_to_wheel_m),
        };
        let wheel_m_per_tick =
            PI * params.wheel_diameter_m * params.wheel_scale / params.ticks_per_rev;
        Ok(Self { params, heading_gain_per_m, wheel_m_per_tick })
    }

    /// The parameters this configuration was built from (with `heading_gain_per_m` as given).
    pub fn params(&self) -> &DriveParams {
        &self.params
    }
    /// Heading gain `K` in use, rad per metre of summed wheel distance.
    pub fn heading_gain_per_m(&self) -> f64 {
        self.heading_gain_per_m
    }
    /// Wheel surface distance per encoder tick, including `wheel_scale`.
    pub fn wheel_m_per_tick(&self) -> f64 {
        self.wheel_m_per_tick
    }
    /// `R_m`.
    pub fn center_to_wheel_m(&self) -> f64 {
        self.params.center_to_wheel_m
    }
    /// `u`, the largest power magnitude.
    pub fn max_power(&self) -> f64 {
        self.params.max_power
    }
    /// Free wheel surface speed at `max_power`.
    pub fn wheel_free_speed_m_per_s(&self) -> f64 {
        self.params.wheel_free_speed_m_per_s
    }
    /// Slew limit, power per second.
    pub fn slew_power_per_s(&self) -> f64 {
        self.params.slew_power_per_s
    }
    /// Loop period.
    pub fn loop_period_s(&self) -> f64 {
        self.params.loop_period_s
    }
    /// Motor time constant for the lag feedforward, s (0 = off).
    pub fn motor_time_constant_s(&self) -> f64 {
        self.params.motor_time_constant_s
    }
    /// Fastest pure translation the wheels allow: with all four wheels at free speed,
    /// `|v| = √2 · w_max` along a robot axis (|e_i · v| = |v|/√2 per wheel).
    pub fn max_translation_m_per_s(&self) -> f64 {
        std::f64::consts::SQRT_2 * self.params.wheel_free_speed_m_per_s
    }
    /// Fastest pure rotation the wheels allow: `w_max / R_m`.
    pub fn max_rotation_rad_per_s(&self) -> f64 {
        self.params.wheel_free_speed_m_per_s / self.params.center_to_wheel_m
    }
    /// Returns a copy with a different heading gain `K` and wheel scale (after calibration).
    pub fn with_calibration(
        &self,
        heading_gain_per_m: f64,
        wheel_scale: f64,
    ) -> Result<Self, ConfigError> {
        Self::new(DriveParams {
            heading_gain_per_m: Some(heading_gain_per_m),
            wheel_scale,
            ..self.params
        })
    }
}

impl Default for DriveConfig {
    fn default() -> Self {
        // The defaults are positive and finite by construction; this cannot fail.
        match Self::new(DriveParams::default()) {
            Ok(config) => config,
            Err(error) => unreachable!("default drive params are valid: {error}"),
        }
    }
}

fn positive_finite(field: &'static str, value: f64) -> Result<f64, ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ConfigError::NotPositiveFinite { field, value })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_follow_the_hardware_table() {
        let config = DriveConfig::default();
        assert!((config.heading_gain_per_m() - 1.25).abs() < 1e-12);
        assert!((config.wheel_m_per_tick() - PI * 0.1016 / 627.2).abs() < 1e-15);
        assert!((config.wheel_free_speed_m_per_s() - 0.53198).abs() < 1e-4);
        assert_eq!(config.max_power(), 127.0);
        assert_eq!(config.loop_period_s(), 0.025);
    }

    #[test]
    fn rejects_bad_values_naming_the_field() {
        type Mutate = fn(&mut DriveParams);
        let cases: [(&str, Mutate); 7] = [
            ("wheel_diameter_m", |p| p.wheel_diameter_m = 0.0),
            ("ticks_per_rev", |p| p.ticks_per_rev = -1.0),
            ("center_to_wheel_m", |p| p.center_to_wheel_m = f64::NAN),
            ("heading_gain_per_m", |p| p.heading_gain_per_m = Some(f64::INFINITY)),
            ("max_power", |p| p.max_power = f64::NEG_INFINITY),
            ("slew_power_per_s", |p| p.slew_power_per_s = 0.0),
            ("loop_period_s", |p| p.loop_period_s = -0.025),
        ];
        for (field, mutate) in cases {
            let mut params = DriveParams::default();
            mutate(&mut params);
            let error = DriveConfig::new(params).expect_err(field);
            assert!(matches!(error, ConfigError::NotPositiveFinite { field: f, .. } if f == field));
            assert!(error.to_string().contains(field), "{error}");
        }
    }
}
