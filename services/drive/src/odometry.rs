//! Odometry: per-loop encoder tick deltas to a pose in the floor frame.
//!
//! One loop (ARCHITECTURE.md, "Conventions" → "Odometry, one loop"):
//! 1. ticks → wheel distances `Δs_i = ticks_i · wheel_m_per_tick`;
//! 2. heading by formula (2): `Δθ = K · Σ Δs_i`;
//! 3. translation in the robot frame, the mean of the seed's four corner vectors
//!    (formulas 3–11; [`BodyDelta::from_seed_corner_vectors`]) in closed form
//!    ([`BodyDelta::from_wheel_distances`]);
//! 4. into the floor frame with the chosen [`Integrator`].
//!
//! The slip residual `ρ = Δs_0 − Δs_1 + Δs_2 − Δs_3` is 0 for rigid rolling; [`SlipDetector`]
//! watches it.

use nalgebra::{Rotation2, Vector2};
use std::f64::consts::SQRT_2;

use crate::config::DriveConfig;
use crate::geometry::{
    Pose2, Twist, WHEEL_FRAME_ROTATION_DEG, WheelDistances, WheelTicks, floor_from_robot,
};
use crate::slip::{SlipDetector, SlipDetectorConfig};

/// How a loop's robot-frame motion is integrated into the floor frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Integrator {
    /// The seed document's Euler step: θ ← θ + Δθ, then move by `floor_from_robot(θ) · Δ_R`.
    /// Its error grows with ω·T.
    Seed,
    /// Constant twist over the loop (a circular arc, the SE(2) exponential). Exact on
    /// constant-twist paths. The default.
    #[default]
    Exact,
}

/// One loop's chassis motion in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodyDelta {
    /// Translation along the robot's X (right), metres.
    pub dx_robot_m: f64,
    /// Translation along the robot's Y (front), metres.
    pub dy_robot_m: f64,
    /// Heading change, radians, counter-clockwise positive.
    pub dheading_rad: f64,
}

impl BodyDelta {
    /// Closed form of the seed's corner-vector mean, with heading by formula (2).
    pub fn from_wheel_distances(ds: &WheelDistances, heading_gain_per_m: f64) -> Self {
        let [s0, s1, s2, s3] = *ds;
        Self {
            dx_robot_m: (-s0 - s1 + s2 + s3) / (2.0 * SQRT_2),
            dy_robot_m: (s0 - s1 - s2 + s3) / (2.0 * SQRT_2),
            dheading_rad: heading_gain_per_m * (s0 + s1 + s2 + s3),
        }
    }

    /// The seed's own construction (formulas 3–11): each wheel's motion in its frame RW_i is
    /// `[−Δs_i, (Δs_{i−1} − Δs_{i+1}) / 2]`, rotated by `φ_i` into R; the chassis translation
    /// is the mean of the four. Kept as the reference the closed form is tested against.
    pub fn from_seed_corner_vectors(ds: &WheelDistances, heading_gain_per_m: f64) -> Self {
        let mut sum = Vector2::zeros();
        for i in 0..4 {
            let previous = ds[(i + 3) % 4];
            let next = ds[(i + 1) % 4];
            let in_wheel_frame = Vector2::new(-ds[i], (previous - next) / 2.0);
            let robot_from_wheel = Rotation2::new(WHEEL_FRAME_ROTATION_DEG[i].to_radians());
            sum += robot_from_wheel * in_wheel_frame;
        }
        let mean = sum / 4.0;
        Self {
            dx_robot_m: mean.x,
            dy_robot_m: mean.y,
            dheading_rad: heading_gain_per_m * ds.iter().sum::<f64>(),
        }
    }
}

/// Slip residual `ρ = Δs_0 − Δs_1 + Δs_2 − Δs_3`, in the units of `ds`.
pub fn slip_residual(ds: &WheelDistances) -> f64 {
    ds[0] - ds[1] + ds[2] - ds[3]
}

/// Applies one loop's robot-frame motion to `pose`.
pub fn integrate(pose: Pose2, delta: BodyDelta, integrator: Integrator) -> Pose2 {
    let local = Vector2::new(delta.dx_robot_m, delta.dy_robot_m);
    let (heading_for_rotation, local_move) = match integrator {
        Integrator::Seed => (pose.heading_rad + delta.dheading_rad, local),
        Integrator::Exact => {
            let (a, b) = arc_coefficients(delta.dheading_rad);
            let arc = Vector2::new(a * local.x - b * local.y, b * local.x + a * local.y);
            (pose.heading_rad, arc)
        }
    };
    let floor_move = floor_from_robot(heading_for_rotation) * local_move;
    Pose2 {
        x_m: pose.x_m + floor_move.x,
        y_m: pose.y_m + floor_move.y,
        heading_rad: pose.heading_rad + delta.dheading_rad,
    }
}

/// `(sin Δθ / Δθ, (1 − cos Δθ) / Δθ)`, by series near 0 where the quotients lose precision.
fn arc_coefficients(dheading_rad: f64) -> (f64, f64) {
    let t = dheading_rad;
    if t.abs() < 1e-4 {
        let t2 = t * t;
        (1.0 - t2 / 6.0 + t2 * t2 / 120.0, t / 2.0 - t * t2 / 24.0 + t * t2 * t2 / 720.0)
    } else {
        (t.sin() / t, (1.0 - t.cos()) / t)
    }
}

/// What one odometry update measured.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OdometryStep {
    /// The pose after this loop.
    pub pose: Pose2,
    /// This loop's chassis motion in the robot frame.
    pub delta: BodyDelta,
    /// This loop's wheel distances, metres.
    pub wheel_distances_m: WheelDistances,
    /// Mean velocity over the loop in the robot frame (m/s, rad/s).
    pub velocity_robot: Twist,
    /// Mean velocity over the loop in the floor frame (m/s, rad/s).
    pub velocity_floor: Twist,
    /// Slip residual ρ of this loop, metres.
    pub slip_residual_m: f64,
    /// Whether the slip detector flags sustained slip.
    pub slip_detected: bool,
}

/// Dead-reckoning state of one robot.
#[derive(Debug, Clone)]
pub struct Odometry {
    config: DriveConfig,
    integrator: Integrator,
    pose: Pose2,
    last: OdometryStep,
    slip: SlipDetector,
}

impl Odometry {
    /// Starts at `start` with the default slip detector.
    pub fn new(config: DriveConfig, integrator: Integrator, start: Pose2) -> Self {
        Self::with_slip_detector(config, integrator, start, SlipDetectorConfig::default())
    }

    /// Starts at `start` with a custom slip detector (e.g. a wider threshold for noisy encoders).
    pub fn with_slip_detector(
        config: DriveConfig,
        integrator: Integrator,
        start: Pose2,
        slip: SlipDetectorConfig,
    ) -> Self {
        Self {
            config,
            integrator,
            pose: start,
            last: OdometryStep { pose: start, ..OdometryStep::default() },
            slip: SlipDetector::new(slip),
        }
    }

    /// One loop from per-loop tick deltas. `dt_s` is the time the deltas cover; it only
    /// scales the reported velocities (a non-positive `dt_s` reports zero velocity).
    pub fn update(&mut self, ticks: WheelTicks, dt_s: f64) -> OdometryStep {
        let m_per_tick = self.config.wheel_m_per_tick();
        let ds = ticks.map(|t| f64::from(t) * m_per_tick);
        let rho_ticks =
            i64::from(ticks[0]) - i64::from(ticks[1]) + i64::from(ticks[2]) - i64::from(ticks[3]);
        let slip_detected = self.slip.update(rho_ticks);
        self.apply(ds, dt_s, slip_detected)
    }

    /// One loop from wheel distances in metres (ideal encoders, replayed logs in metres).
    /// The slip detector sees ρ rounded to whole ticks.
    pub fn update_distances(&mut self, ds: WheelDistances, dt_s: f64) -> OdometryStep {
        let rho_ticks = (slip_residual(&ds) / self.config.wheel_m_per_tick()).round();
        let rho_ticks = if rho_ticks.is_finite() { rho_ticks as i64 } else { i64::MAX / 2 };
        let slip_detected = self.slip.update(rho_ticks);
        self.apply(ds, dt_s, slip_detected)
    }

    fn apply(&mut self, ds: WheelDistances, dt_s: f64, slip_detected: bool) -> OdometryStep {
        let delta = BodyDelta::from_wheel_distances(&ds, self.config.heading_gain_per_m());
        let before = self.pose;
        let after = integrate(before, delta, self.integrator);
        let per_s = if dt_s.is_finite() && dt_s > 0.0 { 1.0 / dt_s } else { 0.0 };
        let omega_rad_per_s = delta.dheading_rad * per_s;
        self.pose = after;
        self.last = OdometryStep {
            pose: after,
            delta,
            wheel_distances_m: ds,
            velocity_robot: Twist::new(
                delta.dx_robot_m * per_s,
                delta.dy_robot_m * per_s,
                omega_rad_per_s,
            ),
            velocity_floor: Twist::new(
                (after.x_m - before.x_m) * per_s,
                (after.y_m - before.y_m) * per_s,
                omega_rad_per_s,
            ),
            slip_residual_m: slip_residual(&ds),
            slip_detected,
        };
        self.last
    }

    /// The current pose estimate.
    pub fn pose(&self) -> Pose2 {
        self.pose
    }
    /// The last loop's measurements.
    pub fn last_step(&self) -> &OdometryStep {
        &self.last
    }
    /// The integrator in use.
    pub fn integrator(&self) -> Integrator {
        self.integrator
    }
    /// The configuration in use.
    pub fn config(&self) -> &DriveConfig {
        &self.config
    }
    /// Moves the estimate to `pose` (e.g. after an external fix); clears the last step.
    pub fn reset(&mut self, pose: Pose2) {
        self.pose = pose;
        self.last = OdometryStep { pose, ..OdometryStep::default() };
    }
}

#[cfg(test)]
mod tests;
