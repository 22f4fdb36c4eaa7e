//! Simulator tuning: [`SimConfig`], the physical constants of the simulated X-drive that the
//! drive configuration (`drive::DriveConfig`) does not already fix.
//!
//! The geometry (wheel diameter, `R_m`, ticks per revolution, free speed, `max_power`) comes
//! from the drive configuration, so the simulated robot and the odometry agree on the
//! nominal hardware; the fields here are what the real hardware adds on top: mass and
//! inertia, where the weight sits, motor strength, finite traction, encoder noise and wheels
//! that are not quite the nominal size.
//!
//! Some checks need the geometry (the load shift depends on `R_m`): [`SimConfig::validate`]
//! checks what the fields alone can say, [`SimConfig::validate_for_drive`] adds the rest and
//! is what the simulator's constructors call.

use drive::DriveConfig;

/// Physical constants of the simulated hardware. All fields are public with documented
/// defaults; call [`SimConfig::validate_for_drive`] (the simulator's constructors do) before
/// use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Mass of the whole robot `m`, kg, finite and `> 0`. Default 6.0 kg.
    pub robot_mass_kg: f64,
    /// Radius of gyration `k` about the vertical axis through the chassis centre, m: the yaw
    /// inertia is `I = m·k²`. `Some(k)` must be finite and `> 0`; `None` means
    /// `0.8 · center_to_wheel_m` (motors and wheels in the corners). Default `None`.
    pub yaw_radius_of_gyration_m: Option<f64>,
    /// Rotor, gearbox and wheel inertia reflected to each wheel's surface `m_w`, kg, finite
    /// and `> 0`: what a wheel's motor must accelerate even when the wheel spins free.
    /// Default 0.5 kg.
    pub wheel_effective_mass_kg: f64,
    /// Distance of the centre of mass ahead of the chassis centre along robot +Y, m, finite
    /// (negative = behind). It shifts load onto the front wheels 0 and 1:
    /// `N_i = m·g/4 · (1 ± δ)` with `δ = com_forward_m / (center_to_wheel_m / √2)`, `+` for
    /// wheels 0, 1 and `−` for 2, 3; `|δ| < 1` is required (every wheel on the floor).
    /// Only the loads see it: the chassis dynamics act at the chassis centre. Default 0.02 m
    /// (δ ≈ 0.14 with the default geometry).
    pub com_forward_m: f64,
    /// Coulomb friction coefficient between wheels and floor `μ`, `> 0`: wheel `i` carries at
    /// most `μ·N_i` along its drive direction (static and kinetic alike). `f64::INFINITY`
    /// means unlimited traction (the wheels never slip). Default 1.0.
    pub traction_mu: f64,
    /// Time constant of a wheel's *loaded* speed response when the robot drives straight
    /// (each wheel then accelerates `m/2 + m_w`), seconds, finite and `> 0`. It fixes the
    /// motors' stall force: `F_stall = (m/2 + m_w) · w_max / τ`. Default 0.060 s.
    pub motor_time_constant_s: f64,
    /// Gravitational acceleration `g`, m/s², finite and `> 0`. Default 9.81 m/s².
    pub gravity_m_per_s2: f64,
    /// Standard deviation of the Gaussian error of each wheel's *cumulative* count at each
    /// read, ticks, finite and `≥ 0`. The error is redrawn (and rounded to whole ticks) at
    /// every read, so it never accumulates; a per-read delta sees the difference of two
    /// draws (σ·√2). Default 0.0 (ideal encoders, floor quantization only).
    pub encoder_noise_ticks: f64,
    /// Fractional mismatch of each wheel's true diameter from the nominal
    /// `wheel_diameter_m`, per wheel (0.02 = 2 % larger), finite and in `(-1, 1)`. Motors
    /// turn at a fixed free rpm, so a larger wheel has a proportionally larger free surface
    /// speed, and its encoder counts fewer ticks per metre. Default `[0.0; 4]`.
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
            robot_mass_kg: 6.0,
            yaw_radius_of_gyration_m: None,
            wheel_effective_mass_kg: 0.5,
            com_forward_m: 0.02,
            traction_mu: 1.0,
            motor_time_constant_s: 0.060,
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

/// Share of the default radius of gyration in `R_m` (mass concentrated toward the corners).
const DEFAULT_GYRATION_PER_CENTER_TO_WHEEL: f64 = 0.8;

impl SimConfig {
    /// Checks every field against the part of its documented range that does not depend on
    /// the geometry; the error names the first bad field. See also
    /// [`SimConfig::validate_for_drive`].
    pub fn validate(&self) -> Result<(), SimConfigError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        check("robot_mass_kg", self.robot_mass_kg, "a finite number > 0", positive)?;
        if let Some(radius_m) = self.yaw_radius_of_gyration_m {
            check("yaw_radius_of_gyration_m", radius_m, "a finite number > 0", positive)?;
        }
        check(
            "wheel_effective_mass_kg",
            self.wheel_effective_mass_kg,
            "a finite number > 0",
            positive,
        )?;
        check("com_forward_m", self.com_forward_m, "a finite number", f64::is_finite)?;
        check("traction_mu", self.traction_mu, "a number > 0 (infinity allowed)", |v| v > 0.0)?;
        check(
            "motor_time_constant_s",
            self.motor_time_constant_s,
            "a finite number > 0",
            positive,
        )?;
        check("gravity_m_per_s2", self.gravity_m_per_s2, "a finite number > 0", positive)?;
        check("encoder_noise_ticks", self.encoder_noise_ticks, "a finite number >= 0", |v| {
            v.is_finite() && v >= 0.0
        })?;
        for (field, error) in WHEEL_DIAMETER_ERROR_FIELDS.iter().zip(self.wheel_diameter_error) {
            check(field, error, "a finite number in (-1, 1)", |v| v.is_finite() && v.abs() < 1.0)?;
        }
        check("substep_s", self.substep_s, "a finite number > 0", positive)
    }

    /// [`SimConfig::validate`], then the checks that need the robot's geometry: the load
    /// shift `δ` of `com_forward_m` must leave every wheel loaded (`|δ| < 1`).
    pub fn validate_for_drive(&self, drive: &DriveConfig) -> Result<(), SimConfigError> {
        self.validate()?;
        let shift = self.load_shift_fraction(drive.center_to_wheel_m());
        check(
            "com_forward_m",
            self.com_forward_m,
            "less than center_to_wheel_m / sqrt(2) in magnitude (every wheel loaded)",
            |_| shift.abs() < 1.0,
        )
    }

    /// Yaw inertia about the chassis centre `I = m·k²`, kg·m², for a robot whose wheel
    /// contacts are `center_to_wheel_m` from its centre.
    pub fn yaw_inertia_kg_m2(&self, center_to_wheel_m: f64) -> f64 {
        let radius_m = self
            .yaw_radius_of_gyration_m
            .unwrap_or(DEFAULT_GYRATION_PER_CENTER_TO_WHEEL * center_to_wheel_m);
        self.robot_mass_kg * radius_m * radius_m
    }

    /// The load shift `δ = com_forward_m / (center_to_wheel_m / √2)` onto the front wheels.
    pub fn load_shift_fraction(&self, center_to_wheel_m: f64) -> f64 {
        self.com_forward_m / (center_to_wheel_m * std::f64::consts::FRAC_1_SQRT_2)
    }

    /// Normal load per wheel `N_i = m·g/4 · (1 ± δ)`, N (`+` front wheels 0, 1; `−` back 2, 3).
    pub fn normal_loads_n(&self, center_to_wheel_m: f64) -> [f64; 4] {
        let quarter_weight_n = self.robot_mass_kg * self.gravity_m_per_s2 / 4.0;
        let shift = self.load_shift_fraction(center_to_wheel_m);
        [1.0 + shift, 1.0 + shift, 1.0 - shift, 1.0 - shift].map(|share| quarter_weight_n * share)
    }

    /// Each motor's stall force at the wheel surface `F_stall = (m/2 + m_w) · w_max / τ`, N,
    /// for a free wheel surface speed of `wheel_free_speed_m_per_s` (`w_max`).
    pub fn stall_force_n(&self, wheel_free_speed_m_per_s: f64) -> f64 {
        (self.robot_mass_kg / 2.0 + self.wheel_effective_mass_kg) * wheel_free_speed_m_per_s
            / self.motor_time_constant_s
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
        let drive = DriveConfig::default();
        assert_eq!(config.validate_for_drive(&drive), Ok(()));
        assert_eq!(config.motor_time_constant_s, 0.060);
        assert_eq!(config.substep_s, 0.001);
        // I = 6 kg · (0.8 · 0.2 m)².
        assert!((config.yaw_inertia_kg_m2(0.2) - 0.1536).abs() < 1e-12);
        // δ = 0.02 / (0.2 / √2) ≈ 0.1414; 6 · 9.81 / 4 = 14.715 N per wheel on average.
        let loads = config.normal_loads_n(0.2);
        let shift = 0.02 / (0.2 / 2.0_f64.sqrt());
        assert!((loads[0] - 14.715 * (1.0 + shift)).abs() < 1e-9, "{loads:?}");
        assert!((loads[3] - 14.715 * (1.0 - shift)).abs() < 1e-9, "{loads:?}");
        assert!((loads.iter().sum::<f64>() - 58.86).abs() < 1e-9);
        // (3 + 0.5) kg · 0.532 m/s / 0.06 s ≈ 31 N.
        let stall_n = config.stall_force_n(drive.wheel_free_speed_m_per_s());
        assert!((stall_n - 3.5 * drive.wheel_free_speed_m_per_s() / 0.06).abs() < 1e-9);
        let explicit = SimConfig { yaw_radius_of_gyration_m: Some(0.1), ..config };
        assert!((explicit.yaw_inertia_kg_m2(0.2) - 0.06).abs() < 1e-12);
    }

    #[test]
    fn rejects_bad_values_naming_the_field() {
        type Mutate = fn(&mut SimConfig);
        let cases: [(&str, Mutate); 14] = [
            ("robot_mass_kg", |c| c.robot_mass_kg = 0.0),
            ("yaw_radius_of_gyration_m", |c| c.yaw_radius_of_gyration_m = Some(-0.1)),
            ("wheel_effective_mass_kg", |c| c.wheel_effective_mass_kg = f64::NAN),
            ("com_forward_m", |c| c.com_forward_m = f64::INFINITY),
            // |δ| = 0.15 / 0.1414 > 1: the back wheels would lift.
            ("com_forward_m", |c| c.com_forward_m = -0.15),
            ("motor_time_constant_s", |c| c.motor_time_constant_s = 0.0),
            ("traction_mu", |c| c.traction_mu = 0.0),
            ("traction_mu", |c| c.traction_mu = f64::NAN),
            ("gravity_m_per_s2", |c| c.gravity_m_per_s2 = f64::INFINITY),
            ("encoder_noise_ticks", |c| c.encoder_noise_ticks = -1.0),
            ("wheel_diameter_error[2]", |c| c.wheel_diameter_error[2] = -1.0),
            ("wheel_diameter_error[0]", |c| c.wheel_diameter_error[0] = f64::NAN),
            ("substep_s", |c| c.substep_s = 0.0),
            ("robot_mass_kg", |c| c.robot_mass_kg = -6.0),
        ];
        let drive = DriveConfig::default();
        for (field, mutate) in cases {
            let mut config = SimConfig::default();
            mutate(&mut config);
            let error = config.validate_for_drive(&drive).expect_err(field);
            assert!(matches!(error, SimConfigError::OutOfRange { field: f, .. } if f == field));
            assert!(error.to_string().contains(field), "{error}");
        }
        let unlimited = SimConfig { traction_mu: f64::INFINITY, ..SimConfig::default() };
        assert_eq!(unlimited.validate_for_drive(&drive), Ok(()));
        // The geometry-free check alone cannot see the load shift.
        let far_back = SimConfig { com_forward_m: -0.15, ..SimConfig::default() };
        assert_eq!(far_back.validate(), Ok(()));
    }
}
