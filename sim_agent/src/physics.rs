//! [`SimRobot`]: the deterministic physical model of one X-drive robot.
//!
//! Each sub-step of length `h` (≈ `substep_s`):
//! 1. **Motors.** Wheel `i`'s surface speed `w_i` follows a first-order lag toward the
//!    commanded speed `p_i / u · w_free · (1 + ε_i)` (the motor's free rpm is fixed, so a
//!    wheel `ε_i` larger in diameter is `ε_i` faster at its surface). The lag is discretized
//!    exactly: `w ← w + (w_cmd − w)(1 − e^{−h/τ})`.
//! 2. **Rolling twist.** The least-squares body twist of the four `w_i`
//!    (`drive::Mixer::twist_for_wheel_speeds`): what the chassis would do if it rolled.
//! 3. **Traction.** The chassis twist moves toward the rolling twist, but its floor-frame
//!    acceleration is at most `μ·g` (the change of the floor velocity vector is scaled down,
//!    keeping its direction; the centripetal part of a turning robot counts too) and its
//!    angular acceleration at most `μ·g / R_m`. Within both limits the chassis rolls
//!    (twist = fit); otherwise it accelerates at the limit.
//! 4. **Truth.** The pose moves by the chassis twist over `h` with the exact constant-twist
//!    integrator (`drive::odometry::integrate`, `Integrator::Exact`).
//! 5. **Slip.** Each wheel's ground contact speed along its drive direction is
//!    `R_m·ω + e_i · v`; the difference to `w_i` is that wheel's slip speed. It is non-zero
//!    during traction-limited transients and whenever the four `w_i` are inconsistent
//!    (diameter mismatch: the chassis follows the fit, the residual scrubs).
//! 6. **Encoders** count *wheel rotation*, `w_i·h / (π·D·(1 + ε_i)) · ticks_per_rev`, not
//!    ground motion: slip shows up as odometry error ([`crate::encoder`]).
//!
//! The geometry is the drive configuration's nominal hardware: `wheel_diameter_m` (not
//! multiplied by `wheel_scale`, which is the estimator's calibration), `ticks_per_rev`,
//! `center_to_wheel_m`, `max_power` and `wheel_free_speed_m_per_s`. `heading_gain_per_m`
//! plays no part in the physics.

use std::f64::consts::PI;

use drive::odometry::integrate;
use drive::{BodyDelta, DriveConfig, Integrator, Mixer, Pose2, Twist, WheelPowers, WheelTicks};

use crate::config::{SimConfig, SimConfigError};
use crate::encoder::Encoders;

/// A wheel whose surface speed differs from its ground contact speed by more than this,
/// m/s, counts as slipping in [`SimRobot::is_slipping`].
pub const SLIP_THRESHOLD_M_PER_S: f64 = 1e-3;

/// One simulated X-drive: motors, chassis, true pose and encoders.
#[derive(Debug, Clone)]
pub struct SimRobot {
    drive: DriveConfig,
    sim: SimConfig,
    mixer: Mixer,
    /// Applied powers after clamping, in `−max_power ..= max_power`.
    powers: WheelPowers,
    /// Wheel surface speeds, m/s (true diameter).
    wheel_speeds_m_per_s: [f64; 4],
    /// Chassis twist in the robot frame.
    twist_robot: Twist,
    pose: Pose2,
    /// Surface speed minus ground contact speed per wheel in the last sub-step, m/s.
    slip_speeds_m_per_s: [f64; 4],
    slip_distance_m: f64,
    elapsed_s: f64,
    /// Encoder ticks per metre of surface travel, per wheel (true diameter).
    ticks_per_m: [f64; 4],
    encoders: Encoders,
}

impl SimRobot {
    /// A robot at rest at `start` with zero power.
    ///
    /// # Panics
    /// If `sim.validate()` fails: a simulator built from an unchecked configuration is a
    /// programming error. Use [`SimRobot::try_new`] for configurations from outside.
    pub fn new(drive: DriveConfig, sim: SimConfig, start: Pose2) -> Self {
        match Self::try_new(drive, sim, start) {
            Ok(robot) => robot,
            Err(error) => panic!("SimRobot::new with an invalid SimConfig: {error}"),
        }
    }

    /// A robot at rest at `start` with zero power, or the error naming the first invalid
    /// field of `sim`.
    pub fn try_new(
        drive: DriveConfig,
        sim: SimConfig,
        start: Pose2,
    ) -> Result<Self, SimConfigError> {
        sim.validate()?;
        let params = drive.params();
        let ticks_per_m = sim
            .wheel_diameter_error
            .map(|error| params.ticks_per_rev / (PI * params.wheel_diameter_m * (1.0 + error)));
        Ok(Self {
            drive,
            sim,
            mixer: Mixer::new(&drive),
            powers: [0.0; 4],
            wheel_speeds_m_per_s: [0.0; 4],
            twist_robot: Twist::default(),
            pose: start,
            slip_speeds_m_per_s: [0.0; 4],
            slip_distance_m: 0.0,
            elapsed_s: 0.0,
            ticks_per_m,
            encoders: Encoders::new(sim.encoder_noise_ticks, sim.seed),
        })
    }

    /// Advances the physics by `dt_s` seconds with the last written powers, in
    /// `⌈dt_s / substep_s⌉` equal sub-steps. A non-finite or non-positive `dt_s` does nothing.
    pub fn step(&mut self, dt_s: f64) {
        if !dt_s.is_finite() || dt_s <= 0.0 {
            return;
        }
        // The small allowance keeps 0.025 / 0.001 (= 25.000000000000004) at 25 sub-steps.
        let n_substeps = (dt_s / self.sim.substep_s - 1e-9).ceil().max(1.0) as u64;
        let substep_s = dt_s / n_substeps as f64;
        for _ in 0..n_substeps {
            self.substep(substep_s);
        }
    }

    /// Sets the motor powers used from the next step on. Each is clamped to
    /// `±max_power`; a non-finite power is treated as 0.
    pub fn set_motor_powers(&mut self, powers: WheelPowers) {
        let max_power = self.drive.max_power();
        self.powers =
            powers.map(|p| if p.is_finite() { p.clamp(-max_power, max_power) } else { 0.0 });
    }

    /// Whole encoder ticks per wheel since the previous call (read and clear); see
    /// [`crate::encoder`] for quantization and noise.
    pub fn read_encoder_deltas(&mut self) -> WheelTicks {
        self.encoders.read_deltas()
    }

    /// True pose of the robot frame in the floor frame.
    pub fn truth_pose(&self) -> Pose2 {
        self.pose
    }

    /// True chassis twist in the robot frame (m/s along robot X and Y, rad/s).
    pub fn truth_twist_robot(&self) -> Twist {
        self.twist_robot
    }

    /// True chassis twist in the floor frame (m/s along floor x and y, rad/s).
    pub fn truth_twist_floor(&self) -> Twist {
        let (vx, vy) =
            rotate(self.pose.heading_rad, self.twist_robot.vx_m_per_s, self.twist_robot.vy_m_per_s);
        Twist::new(vx, vy, self.twist_robot.omega_rad_per_s)
    }

    /// Wheel surface speeds, m/s, positive along each wheel's drive direction `e_i`.
    pub fn wheel_surface_speeds_m_per_s(&self) -> [f64; 4] {
        self.wheel_speeds_m_per_s
    }

    /// Per wheel, surface speed minus ground contact speed along `e_i` in the last sub-step,
    /// m/s. Positive: the wheel spins ahead of the ground.
    pub fn wheel_slip_speeds_m_per_s(&self) -> [f64; 4] {
        self.slip_speeds_m_per_s
    }

    /// The slip residual `ρ = w_0 − w_1 + w_2 − w_3` of the true wheel surface speeds, m/s:
    /// how inconsistent the four wheels are (0 when a rigid twist can roll all four).
    pub fn surface_slip_residual_m_per_s(&self) -> f64 {
        let [w0, w1, w2, w3] = self.wheel_speeds_m_per_s;
        w0 - w1 + w2 - w3
    }

    /// Whether any wheel's slip speed exceeded [`SLIP_THRESHOLD_M_PER_S`] in the last sub-step.
    pub fn is_slipping(&self) -> bool {
        self.slip_speeds_m_per_s.iter().any(|s| s.abs() > SLIP_THRESHOLD_M_PER_S)
    }

    /// Cumulative slip distance since construction, summed over the four wheels, metres
    /// (`Σ_i ∫ |surface speed − ground contact speed| dt`).
    pub fn slip_distance_m(&self) -> f64 {
        self.slip_distance_m
    }

    /// True real-valued cumulative encoder counts per wheel, ticks.
    pub fn encoder_counts_real_ticks(&self) -> [f64; 4] {
        self.encoders.counts_real_ticks()
    }

    /// Cumulative counts reported so far per wheel (the sum of every delta read), ticks.
    pub fn encoder_counts_reported_ticks(&self) -> [i64; 4] {
        self.encoders.counts_reported_ticks()
    }

    /// The applied (clamped) motor powers.
    pub fn motor_powers(&self) -> WheelPowers {
        self.powers
    }

    /// Simulated time since construction, seconds.
    pub fn elapsed_s(&self) -> f64 {
        self.elapsed_s
    }

    /// The drive configuration (geometry) this robot was built with.
    pub fn drive_config(&self) -> &DriveConfig {
        &self.drive
    }

    /// The simulator constants this robot was built with.
    pub fn sim_config(&self) -> &SimConfig {
        &self.sim
    }

    fn substep(&mut self, h_s: f64) {
        let max_power = self.drive.max_power();
        let free_speed_m_per_s = self.drive.wheel_free_speed_m_per_s();
        let tau_s = self.sim.motor_time_constant_s;
        let lag_fraction = if tau_s > 0.0 { 1.0 - (-h_s / tau_s).exp() } else { 1.0 };

        // 1. Motors.
        for wheel_idx in 0..4 {
            let command_m_per_s = self.powers[wheel_idx] / max_power
                * free_speed_m_per_s
                * (1.0 + self.sim.wheel_diameter_error[wheel_idx]);
            let speed = &mut self.wheel_speeds_m_per_s[wheel_idx];
            *speed += (command_m_per_s - *speed) * lag_fraction;
        }

        // 2. Rolling twist.
        let fit = self.mixer.twist_for_wheel_speeds(self.wheel_speeds_m_per_s);

        // 3. Traction-limited chassis.
        let center_to_wheel_m = self.drive.center_to_wheel_m();
        let max_domega = self.sim.max_angular_accel_rad_per_s2(center_to_wheel_m) * h_s;
        let omega_before = self.twist_robot.omega_rad_per_s;
        let omega_after =
            omega_before + (fit.omega_rad_per_s - omega_before).clamp(-max_domega, max_domega);

        let heading_before = self.pose.heading_rad;
        let heading_after = heading_before + omega_after * h_s;
        let (vx_floor, vy_floor) =
            rotate(heading_before, self.twist_robot.vx_m_per_s, self.twist_robot.vy_m_per_s);
        // Rolling means the robot-frame velocity equals the fit at the end of the sub-step,
        // i.e. this floor-frame velocity.
        let (target_vx_floor, target_vy_floor) =
            rotate(heading_after, fit.vx_m_per_s, fit.vy_m_per_s);
        let (dvx, dvy) = (target_vx_floor - vx_floor, target_vy_floor - vy_floor);
        let dv = dvx.hypot(dvy);
        let max_dv = self.sim.max_linear_accel_m_per_s2() * h_s;
        let (vx_robot, vy_robot) = if dv <= max_dv {
            (fit.vx_m_per_s, fit.vy_m_per_s)
        } else {
            let scale = max_dv / dv;
            rotate(-heading_after, vx_floor + dvx * scale, vy_floor + dvy * scale)
        };
        self.twist_robot = Twist::new(vx_robot, vy_robot, omega_after);

        // 4. Truth pose.
        let delta = BodyDelta {
            dx_robot_m: vx_robot * h_s,
            dy_robot_m: vy_robot * h_s,
            dheading_rad: omega_after * h_s,
        };
        self.pose = integrate(self.pose, delta, Integrator::Exact);

        // 5. Slip.
        let ground_m_per_s = self.mixer.wheel_speeds_m_per_s(self.twist_robot);
        for wheel_idx in 0..4 {
            let slip = self.wheel_speeds_m_per_s[wheel_idx] - ground_m_per_s[wheel_idx];
            self.slip_speeds_m_per_s[wheel_idx] = slip;
            self.slip_distance_m += slip.abs() * h_s;
        }

        // 6. Encoders count wheel rotation.
        let rotation_ticks: [f64; 4] =
            std::array::from_fn(|i| self.wheel_speeds_m_per_s[i] * h_s * self.ticks_per_m[i]);
        self.encoders.accumulate(rotation_ticks);
        self.elapsed_s += h_s;
    }
}

/// `floor_from_robot(θ) · (x, y)` on plain numbers (a negative angle gives `robot_from_floor`).
fn rotate(angle_rad: f64, x: f64, y: f64) -> (f64, f64) {
    let (sin, cos) = angle_rad.sin_cos();
    (cos * x - sin * y, sin * x + cos * y)
}

#[cfg(test)]
mod tests;
