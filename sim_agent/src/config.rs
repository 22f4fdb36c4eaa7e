//! Simulator tuning: [`SimConfig`], the physical constants of the simulated X-drive that the
//! drive configuration (`drive::DriveConfig`) does not already fix.
//!
//! The geometry (wheel diameter, `R_m`, ticks per revolution, free speed, `max_power`) comes
//! from the drive configuration, so the simulated robot and the odometry agree on the
//! nominal hardware; the fields here are what the real hardware adds on top: motor lag,
//! finite traction, encoder noise and wheels that are not quite the nominal size.

/// Physical constants of the simulated hardware. All fields are public with documented
/// defaults; call [`SimConfig::validate`] (the simulator's constructors do) before use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Time constant of each motor's first-order speed response, seconds, `≥ 0`
    /// (0 = the wheel reaches the commanded speed within one sub-step). Default 0.060 s.
    pub motor_time_constant_s: f64,
    /// Coulomb friction coefficient between wheels and floor, `> 0`. It bounds the chassis
    /// acceleration to `μ·g` (linear) and `μ·g / R_m` (angular). `f64::INFINITY` means
    /// unlimited traction (the wheels never slip from acceleration). Default 0.8.
    pub traction_mu: f64,
    /// Gravitational acceleration, m/s², finite and `> 0`. Default 9.81 m/s².
    pub gravity_m_per_s2: f64,
    /// Standard deviation of the Gaussian error of each wheel's *cumulative* count at each
    /// read, ticks, finite and `≥ 0`. The error is redrawn (and rounded to whole ticks) at
    /// every read, so it never accumulates; a per-read delta sees the difference of two
    /// draws (σ·√2). Default 0.0 (ideal encoders, floor quantization only).
    pub encoder_noise_ticks: f64,
    /// Fractional mismatch of each wheel's true diameter from the nominal
    /// `wheel_diameter_m`, per wheel (0.02 = 2 % larger), finite and in `(-1, 1)`. Motors
    /// turn at a fixed rpm, so a larger wheel has a proportionally larger surface speed.
    /// Default `[0.0; 4]`.
    pub wheel_diameter_error: [f64; 4],
    /// Longest physics sub-step, seconds, finite and `> 0`. Each `step(dt_s)` is split into
    /// `⌈dt_s / substep_s⌉` equal sub-steps. Default 0.001 s.
    pub substep_s: f64,
    /// Seed of the encoder-noise generator (`ChaCha8Rng`). Same seed, same run. Default 0.
    pub seed: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            motor_time_constant_s: 0.060,
            traction_mu: 0.8,
            gravity_m_per_s2: 9.81,
            encoder_noise_ticks: 0.0,
            wheel_diameter_error: [0.0; 4],
            substep_s: 0.001,
            seed: 0,
        }
    }
}

/// A rejected [`SimConfig`] value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimConfigError {
    /// A field was outside its documented range.
    #[error("sim config: `{field}` must be {requirement}, got {value}")]
    OutOfRange {
        /// Field name as in [`SimConfig`], with the wheel index for per-wheel fields
        /// (`"wheel_diameter_error[2]"`).
        field: &'static str,
        /// What the field must be, in words.
        requirement: &'static str,
        /// The rejected value.
        value: f64,
    },
}

const WHEEL_DIAMETER_ERROR_FIELDS: [&str; 4] = [
    "wheel_diameter_error[0]",
    "wheel_diameter_error[1]",
    "wheel_diameter_error[2]",
    "wheel_diameter_error[3]",
];

impl SimConfig {
    /// Checks every field against its documented range; the error names the first bad field.
    pub fn validate(&self) -> Result<(), SimConfigError> {
        check("motor_time_constant_s", self.motor_time_constant_s, "a finite number >= 0", |v| {
            v.is_finite() && v >= 0.0
        })?;
        check("traction_mu", self.traction_mu, "a number > 0 (infinity allowed)", |v| v > 0.0)?;
        check("gravity_m_per_s2", self.gravity_m_per_s2, "a finite number > 0", |v| {
            v.is_finite() && v > 0.0
        })?;
        check("encoder_noise_ticks", self.encoder_noise_ticks, "a finite number >= 0", |v| {
            v.is_finite() && v >= 0.0
        })?;
        for (field, error) in WHEEL_DIAMETER_ERROR_FIELDS.iter().zip(self.wheel_diameter_error) {
            check(field, error, "a finite number in (-1, 1)", |v| v.is_finite() && v.abs() < 1.0)?;
        }
        check("substep_s", self.substep_s, "a finite number > 0", |v| v.is_finite() && v > 0.0)
    }

    /// Largest linear chassis acceleration traction allows, `μ·g`, m/s².
    pub fn max_linear_accel_m_per_s2(&self) -> f64 {
        self.traction_mu * self.gravity_m_per_s2
    }

    /// Largest angular chassis acceleration traction allows, `μ·g / R_m`, rad/s², for a
    /// robot whose wheel contacts are `center_to_wheel_m` from its centre.
    pub fn max_angular_accel_rad_per_s2(&self, center_to_wheel_m: f64) -> f64 {
        self.max_linear_accel_m_per_s2() / center_to_wheel_m
    }
}

fn check(
    field: &'static str,
    value: f64,
    requirement: &'static str,
    ok: impl Fn(f64) -> bool,
) -> Result<(), SimConfigError> {
    if ok(value) { Ok(()) } else { Err(SimConfigError::OutOfRange { field, requirement, value }) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_documented_values() {
        let config = SimConfig::default();
        assert_eq!(config.validate(), Ok(()));
        assert_eq!(config.motor_time_constant_s, 0.060);
        assert_eq!(config.substep_s, 0.001);
        assert!((config.max_linear_accel_m_per_s2() - 7.848).abs() < 1e-12);
        assert!((config.max_angular_accel_rad_per_s2(0.2) - 39.24).abs() < 1e-9);
    }

    #[test]
    fn rejects_bad_values_naming_the_field() {
        type Mutate = fn(&mut SimConfig);
        let cases: [(&str, Mutate); 8] = [
            ("motor_time_constant_s", |c| c.motor_time_constant_s = -0.01),
            ("traction_mu", |c| c.traction_mu = 0.0),
            ("traction_mu", |c| c.traction_mu = f64::NAN),
            ("gravity_m_per_s2", |c| c.gravity_m_per_s2 = f64::INFINITY),
            ("encoder_noise_ticks", |c| c.encoder_noise_ticks = -1.0),
            ("wheel_diameter_error[2]", |c| c.wheel_diameter_error[2] = -1.0),
            ("wheel_diameter_error[0]", |c| c.wheel_diameter_error[0] = f64::NAN),
            ("substep_s", |c| c.substep_s = 0.0),
        ];
        for (field, mutate) in cases {
            let mut config = SimConfig::default();
            mutate(&mut config);
            let error = config.validate().expect_err(field);
            assert!(matches!(error, SimConfigError::OutOfRange { field: f, .. } if f == field));
            assert!(error.to_string().contains(field), "{error}");
        }
        let unlimited = SimConfig { traction_mu: f64::INFINITY, ..SimConfig::default() };
        assert_eq!(unlimited.validate(), Ok(()));
    }
}
