//! Point-to-point P-controller to a goal pose in the floor frame (ARCHITECTURE.md,
//! "Conventions" → "Point-to-point P-controller"), and the goal's status.
//!
//! Each step:
//! 1. `e_F = goal − position`, `v_F = Kp · e_F`, scaled down to `v_max` keeping its direction
//!    (and, when `decel_m_per_s2` is set, to `√(2 · a · |e_F|)` so the robot can brake in time:
//!    far from the goal this is a trapezoidal profile, near it the P law rules);
//! 2. `e_θ = wrap(θ_g − θ)`, `ω = clamp(Kθ · e_θ, ±ω_max)`;
//! 3. the output is a floor-frame velocity goal; the robot converts it with its own, fresher
//!    heading and mixes it (desaturation keeps the direction).
//!
//! The goal succeeds when both errors stay inside tolerance for `settle_s`. It aborts on
//! `timeout_s`, or on a stall: no progress of `stall_min_progress_m` within `stall_window_s`.
//! A [`GoalTracker`] reaches exactly one terminal phase and then only ever outputs zero.

use crate::angle::wrap_angle_rad;
use crate::config::ConfigError;
use crate::geometry::{Pose2, Twist};

/// Controller gains, limits and the goal's end conditions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    /// Position gain `Kp`, 1/s. Default 6.
    pub kp_per_s: f64,
    /// Heading gain `Kθ`, 1/s. Default 4.
    pub k_heading_per_s: f64,
    /// Largest commanded translation speed, m/s. Default 0.74 (just under the default robot's
    /// 0.752 m/s; desaturation scales it down in slower directions).
    pub v_max_m_per_s: f64,
    /// Largest commanded rotation rate, rad/s. Default 2.5.
    pub omega_max_rad_per_s: f64,
    /// Braking deceleration the speed profile assumes, m/s²; `None` is the plain P law.
    /// Default 3.8 (the default slew limit allows ≈ 4.7).
    pub decel_m_per_s2: Option<f64>,
    /// Position tolerance, m. Default 0.015.
    pub tolerance_m: f64,
    /// Heading tolerance, rad. Default 0.02 (≈ 1.1°).
    pub tolerance_rad: f64,
    /// Time both errors must stay in tolerance to succeed, s. Default 0.1.
    pub settle_s: f64,
    /// Time after which the goal aborts, s. Default 60.
    pub timeout_s: f64,
    /// Window over which some progress is required, s. Default 1.5.
    pub stall_window_s: f64,
    /// Progress required per window, m of `|e_F| + R_m·|e_θ|`. Default 0.005.
    pub stall_min_progress_m: f64,
    /// Lever arm that turns heading error into distance for the progress measure, m.
    /// Default 0.2 (the default `center_to_wheel_m`).
    pub heading_lever_m: f64,
    /// Time without `blocked_min_progress_m` of progress after which a robot that was held
    /// back meanwhile gives up, s (reason `blocked`). Default 8.
    pub blocked_after_s: f64,
    /// Progress that restarts the blocked clock, m of `|e_F| + R_m·|e_θ|`. Default 0.05.
    pub blocked_min_progress_m: f64,
    /// Largest speed at which the robot counts as settled in tolerance, m/s (when the caller
    /// reports the speed). Default 0.05.
    pub settle_max_speed_m_per_s: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            kp_per_s: 6.0,
            k_heading_per_s: 4.0,
            v_max_m_per_s: 0.74,
            omega_max_rad_per_s: 2.5,
            decel_m_per_s2: Some(3.8),
            tolerance_m: 0.015,
            tolerance_rad: 0.02,
            settle_s: 0.1,
            timeout_s: 60.0,
            stall_window_s: 1.5,
            stall_min_progress_m: 0.005,
            heading_lever_m: 0.2,
            blocked_after_s: 8.0,
            blocked_min_progress_m: 0.05,
            settle_max_speed_m_per_s: 0.05,
        }
    }
}

impl ControllerConfig {
    /// Checks every value is finite and positive.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let checks = [
            ("kp_per_s", self.kp_per_s),
            ("k_heading_per_s", self.k_heading_per_s),
            ("v_max_m_per_s", self.v_max_m_per_s),
            ("omega_max_rad_per_s", self.omega_max_rad_per_s),
            ("decel_m_per_s2", self.decel_m_per_s2.unwrap_or(1.0)),
            ("tolerance_m", self.tolerance_m),
            ("tolerance_rad", self.tolerance_rad),
            ("settle_s", self.settle_s),
            ("timeout_s", self.timeout_s),
            ("stall_window_s", self.stall_window_s),
            ("stall_min_progress_m", self.stall_min_progress_m),
            ("heading_lever_m", self.heading_lever_m),
            ("blocked_after_s", self.blocked_after_s),
            ("blocked_min_progress_m", self.blocked_min_progress_m),
            ("settle_max_speed_m_per_s", self.settle_max_speed_m_per_s),
        ];
        for (field, value) in checks {
            if !(value.is_finite() && value > 0.0) {
                return Err(ConfigError::NotPositiveFinite { field, value });
            }
        }
        Ok(())
    }
}

/// A goal pose in the floor frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalPose {
    /// Target X, m.
    pub x_m: f64,
    /// Target Y, m.
    pub y_m: f64,
    /// Target heading, rad (any value; the error is wrapped).
    pub heading_rad: f64,
}

/// Why a goal aborted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AbortReason {
    /// `timeout_s` passed.
    Timeout,
    /// No progress within `stall_window_s`.
    Stalled,
    /// No progress within `blocked_after_s` while held back (other robots in the way).
    Blocked,
}

impl std::fmt::Display for AbortReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            AbortReason::Timeout => "timeout",
            AbortReason::Stalled => "stalled",
            AbortReason::Blocked => "blocked",
        })
    }
}

/// Where a goal is in its life. `Succeeded` and `Aborted` are terminal.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GoalPhase {
    /// Being driven to.
    Active,
    /// Reached and held for the settle time.
    Succeeded,
    /// Given up.
    Aborted(AbortReason),
}

impl GoalPhase {
    /// True for `Succeeded` and `Aborted`.
    pub fn is_terminal(&self) -> bool {
        !matches!(self, GoalPhase::Active)
    }
}

/// One controller step's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerOutput {
    /// Velocity goal in the floor frame (m/s, rad/s); zero once terminal.
    pub command_floor: Twist,
    /// The goal's phase after this step.
    pub phase: GoalPhase,
    /// `|e_F|`, m.
    pub distance_m: f64,
    /// `e_θ`, wrapped, rad.
    pub heading_error_rad: f64,
}

/// A route longer than the last one by more than this is a new route (see
/// [`Observation::remaining_m`]), m.
const ROUTE_GREW_M: f64 = 0.05;

/// The P law's speed `distance_m` from the target: `Kp·d`, at most `v_max`, and on the
/// braking curve `√(2·a·d)` when the configuration has a deceleration. A route round
/// obstacles gives it the length of the way still to go.
pub fn approach_speed_m_per_s(distance_m: f64, config: &ControllerConfig) -> f64 {
    let mut speed = (config.kp_per_s * distance_m).min(config.v_max_m_per_s);
    if let Some(decel) = config.decel_m_per_s2 {
        speed = speed.min((2.0 * decel * distance_m).sqrt());
    }
    speed
}

/// The P law alone: a floor-frame velocity toward `goal` from `pose`.
pub fn p_control(goal: &GoalPose, pose: &Pose2, config: &ControllerConfig) -> Twist {
    let ex = goal.x_m - pose.x_m;
    let ey = goal.y_m - pose.y_m;
    let distance_m = ex.hypot(ey);
    let speed = approach_speed_m_per_s(distance_m, config);
    let (vx, vy) = if distance_m > 0.0 {
        (ex / distance_m * speed, ey / distance_m * speed)
    } else {
        (0.0, 0.0)
    };
    let heading_error = wrap_angle_rad(goal.heading_rad - pose.heading_rad);
    let omega = (config.k_heading_per_s * heading_error)
        .clamp(-config.omega_max_rad_per_s, config.omega_max_rad_per_s);
    Twist::new(vx, vy, omega)
}

/// Drives one goal to its single terminal phase.
#[derive(Debug, Clone)]
pub struct GoalTracker {
    goal: GoalPose,
    config: ControllerConfig,
    phase: GoalPhase,
    elapsed_s: f64,
    in_tolerance_s: f64,
    /// Best `|e_F| + R_m·|e_θ|` so far, and the time since it improved by the stall step.
    best_progress_metric_m: f64,
    since_progress_s: f64,
    /// The same with the blocked step.
    best_blocked_metric_m: f64,
    since_blocked_progress_s: f64,
    /// Time since the caller last reported the robot held back, s.
    since_held_s: f64,
    /// The last way still to go the caller reported ([`Observation::remaining_m`]).
    last_remaining_m: Option<f64>,
}

/// What the caller knows of the robot at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The latest pose estimate.
    pub pose: Pose2,
    /// Its translation speed, m/s, if known.
    pub speed_m_per_s: Option<f64>,
    /// Whether collision avoidance held it back since the previous step (its command
    /// differed from the P law's).
    pub held_back: bool,
    /// Whether the robot is held back by traffic that moves (other robots close by are on
    /// their way): lack of progress is then a wait, not a jam, and counts toward neither
    /// `blocked_after_s` nor the stall window (the goal's timeout still runs).
    pub in_moving_traffic: bool,
    /// The length of the way still to go, m, when the robot follows a route round obstacles
    /// (longer than the straight line, which may even grow on the way round): progress is
    /// measured on it, and a new or longer route restarts the measures. `None`: the straight
    /// line.
    pub remaining_m: Option<f64>,
}

/// A goal or controller configuration that cannot be tracked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GoalError {
    /// The controller configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The goal has a non-finite coordinate.
    #[error("goal `{field}` must be finite, got {value}")]
    NonFiniteGoal {
        /// Offending field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

impl GoalTracker {
    /// Starts tracking `goal`.
    pub fn new(goal: GoalPose, config: ControllerConfig) -> Result<Self, GoalError> {
        config.validate()?;
        for (field, value) in
            [("x_m", goal.x_m), ("y_m", goal.y_m), ("heading_rad", goal.heading_rad)]
        {
            if !value.is_finite() {
                return Err(GoalError::NonFiniteGoal { field, value });
            }
        }
        Ok(Self {
            goal,
            config,
            phase: GoalPhase::Active,
            elapsed_s: 0.0,
            in_tolerance_s: 0.0,
            best_progress_metric_m: f64::INFINITY,
            since_progress_s: 0.0,
            best_blocked_metric_m: f64::INFINITY,
            since_blocked_progress_s: 0.0,
            since_held_s: f64::INFINITY,
            last_remaining_m: None,
        })
    }

    /// One control step from the latest pose estimate, `dt_s` after the previous one.
    pub fn step(&mut self, pose: &Pose2, dt_s: f64) -> ControllerOutput {
        self.observe(
            &Observation {
                pose: *pose,
                speed_m_per_s: None,
                remaining_m: None,
                held_back: false,
                in_moving_traffic: false,
            },
            dt_s,
        )
    }

    /// As [`GoalTracker::step`] with more of what the caller knows: the robot's speed (it
    /// settles only below `settle_max_speed_m_per_s`) and whether avoidance held it back
    /// (lack of progress then counts toward `blocked_after_s` instead of the stall window).
    pub fn observe(&mut self, observation: &Observation, dt_s: f64) -> ControllerOutput {
        let pose = &observation.pose;
        let distance_m = (self.goal.x_m - pose.x_m).hypot(self.goal.y_m - pose.y_m);
        let heading_error_rad = wrap_angle_rad(self.goal.heading_rad - pose.heading_rad);
        let output = |command_floor, phase| ControllerOutput {
            command_floor,
            phase,
            distance_m,
            heading_error_rad,
        };
        if self.phase.is_terminal() {
            return output(Twist::default(), self.phase);
        }
        let dt_s = if dt_s.is_finite() && dt_s > 0.0 { dt_s } else { 0.0 };
        self.elapsed_s += dt_s;

        let in_tolerance = distance_m <= self.config.tolerance_m
            && heading_error_rad.abs() <= self.config.tolerance_rad;
        let slow = observation
            .speed_m_per_s
            .is_none_or(|speed| speed <= self.config.settle_max_speed_m_per_s);
        self.in_tolerance_s = if in_tolerance && slow { self.in_tolerance_s + dt_s } else { 0.0 };

        let way_m =
            observation.remaining_m.map_or(distance_m, |remaining_m| remaining_m.max(distance_m));
        // A new route, or a longer one (planned again round something), restarts the progress
        // measures from here: the way round is longer than the straight line was.
        if let Some(remaining_m) = observation.remaining_m
            && self.last_remaining_m.is_none_or(|last_m| remaining_m > last_m + ROUTE_GREW_M)
        {
            self.best_progress_metric_m = f64::INFINITY;
            self.best_blocked_metric_m = f64::INFINITY;
        }
        self.last_remaining_m = observation.remaining_m;
        let metric_m = way_m + self.config.heading_lever_m * heading_error_rad.abs();
        let waiting = observation.held_back && observation.in_moving_traffic;
        let progress = |best: &mut f64, since: &mut f64, step_m: f64| {
            if metric_m < *best - step_m || best.is_infinite() {
                *best = metric_m;
                *since = 0.0;
            } else if !in_tolerance && !waiting {
                *since += dt_s;
            }
        };
        // Avoidance took the robot farther from its target: progress counts from here (a
        // robot making way, then driving back, is not stalled).
        if observation.held_back && metric_m > self.best_progress_metric_m {
            self.best_progress_metric_m = metric_m;
            self.since_progress_s = 0.0;
        }
        progress(
            &mut self.best_progress_metric_m,
            &mut self.since_progress_s,
            self.config.stall_min_progress_m,
        );
        progress(
            &mut self.best_blocked_metric_m,
            &mut self.since_blocked_progress_s,
            self.config.blocked_min_progress_m,
        );
        self.since_held_s = if observation.held_back { 0.0 } else { self.since_held_s + dt_s };
        // Held back at some point since the progress clock last restarted, or not at all.
        let held_while_blocked = self.since_held_s < self.since_blocked_progress_s;
        let free_while_stalled = self.since_held_s >= self.since_progress_s;

        self.phase = if in_tolerance && self.in_tolerance_s >= self.config.settle_s {
            GoalPhase::Succeeded
        } else if self.elapsed_s >= self.config.timeout_s {
            GoalPhase::Aborted(AbortReason::Timeout)
        } else if held_while_blocked && self.since_blocked_progress_s >= self.config.blocked_after_s
        {
            GoalPhase::Aborted(AbortReason::Blocked)
        } else if free_while_stalled && self.since_progress_s >= self.config.stall_window_s {
            GoalPhase::Aborted(AbortReason::Stalled)
        } else {
            GoalPhase::Active
        };
        if self.phase.is_terminal() {
            return output(Twist::default(), self.phase);
        }
        output(p_control(&self.goal, pose, &self.config), self.phase)
    }

    /// The goal's phase.
    pub fn phase(&self) -> GoalPhase {
        self.phase
    }
    /// The controller configuration it runs with.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }
    /// The goal.
    pub fn goal(&self) -> &GoalPose {
        &self.goal
    }
    /// Time tracked so far, s.
    pub fn elapsed_s(&self) -> f64 {
        self.elapsed_s
    }
}

#[cfg(test)]
mod tests;
