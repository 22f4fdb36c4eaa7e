use super::*;
use crate::geometry::{Pose2, Twist};
use crate::mixer::{Mixer, robot_twist_from_floor};
use crate::odometry::{BodyDelta, Integrator, integrate};
use crate::slew::SlewLimiter;
use crate::{DriveConfig, wrap_angle_rad};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A network-free kinematic robot: the controller's floor-frame command is converted with the
/// true heading, mixed, desaturated, slew-limited, and the wheels' twist moves the pose.
struct KinematicRobot {
    pose: Pose2,
    mixer: Mixer,
    slew: SlewLimiter,
}

impl KinematicRobot {
    fn new(pose: Pose2) -> Self {
        let config = DriveConfig::default();
        Self { pose, mixer: Mixer::new(&config), slew: SlewLimiter::new(config.slew_power_per_s()) }
    }

    fn step(&mut self, command_floor: Twist, dt_s: f64) {
        let robot = robot_twist_from_floor(command_floor, self.pose.heading_rad);
        let powers = self.slew.step(self.mixer.mix(robot), dt_s);
        let twist = self.mixer.twist_for_wheel_speeds(self.mixer.wheel_speeds_for_powers(powers));
        let delta = BodyDelta {
            dx_robot_m: twist.vx_m_per_s * dt_s,
            dy_robot_m: twist.vy_m_per_s * dt_s,
            dheading_rad: twist.omega_rad_per_s * dt_s,
        };
        self.pose = integrate(self.pose, delta, Integrator::Exact);
    }
}

fn run_to_end(
    tracker: &mut GoalTracker,
    robot: &mut KinematicRobot,
    dt_s: f64,
    max_s: f64,
) -> (GoalPhase, f64) {
    let mut t_s = 0.0;
    while t_s < max_s {
        let out = tracker.step(&robot.pose, dt_s);
        if out.phase.is_terminal() {
            return (out.phase, t_s);
        }
        robot.step(out.command_floor, dt_s);
        t_s += dt_s;
    }
    (tracker.phase(), t_s)
}

#[test]
fn thousand_random_starts_all_succeed_within_tolerance_and_time() {
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let config = ControllerConfig::default();
    let dt_s = 0.025;
    for case in 0..1_000 {
        let start = Pose2::new(
            rng.random_range(0.0..3.66),
            rng.random_range(0.0..3.66),
            rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
        );
        let goal = GoalPose {
            x_m: rng.random_range(0.0..3.66),
            y_m: rng.random_range(0.0..3.66),
            heading_rad: rng.random_range(-10.0..10.0),
        };
        let distance_m = (goal.x_m - start.x_m).hypot(goal.y_m - start.y_m);
        let turn_rad = wrap_angle_rad(goal.heading_rad - start.heading_rad).abs();
        // Bound: the slower of the two motions at the wheels' slowest direction (0.532 m/s on a
        // diagonal), plus ramps and the settle time, with a 2× allowance.
        let bound_s = 2.0 * (distance_m / 0.532 + turn_rad / config.omega_max_rad_per_s + 0.5)
            + config.settle_s;
        let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
        let mut robot = KinematicRobot::new(start);
        let (phase, t_s) = run_to_end(&mut tracker, &mut robot, dt_s, 120.0);
        assert_eq!(phase, GoalPhase::Succeeded, "case {case}: {start:?} → {goal:?}");
        assert!(t_s <= bound_s, "case {case}: took {t_s:.2} s, bound {bound_s:.2} s");
        let end = robot.pose;
        assert!(
            (end.x_m - goal.x_m).hypot(end.y_m - goal.y_m) <= config.tolerance_m + 1e-9,
            "case {case}"
        );
        assert!(
            wrap_angle_rad(goal.heading_rad - end.heading_rad).abs() <= config.tolerance_rad + 1e-9
        );
    }
}

#[test]
fn a_robot_that_cannot_move_stalls() {
    let mut tracker = GoalTracker::new(
        GoalPose { x_m: 1.0, y_m: 0.0, heading_rad: 0.0 },
        ControllerConfig::default(),
    )
    .expect("valid goal");
    let stuck = Pose2::default();
    let mut phase = GoalPhase::Active;
    let mut t_s = 0.0;
    while !phase.is_terminal() && t_s < 10.0 {
        phase = tracker.step(&stuck, 0.025).phase;
        t_s += 0.025;
    }
    assert_eq!(phase, GoalPhase::Aborted(AbortReason::Stalled));
    assert!((1.5..1.6).contains(&t_s), "stalled after {t_s} s");
}

/// Steps a tracker at a standstill, `held(t_s)` saying whether avoidance holds the robot
/// back, until it ends or `max_s` passes; returns the phase and when.
fn standstill(
    tracker: &mut GoalTracker,
    held: impl Fn(f64) -> bool,
    max_s: f64,
) -> (GoalPhase, f64) {
    let stuck = Pose2::default();
    let mut t_s = 0.0;
    while t_s < max_s {
        let observation = Observation {
            pose: stuck,
            speed_m_per_s: None,
            held_back: held(t_s),
            in_moving_traffic: false,
            remaining_m: None,
        };
        let phase = tracker.observe(&observation, 0.025).phase;
        t_s += 0.025;
        if phase.is_terminal() {
            return (phase, t_s);
        }
    }
    (tracker.phase(), t_s)
}

#[test]
fn a_held_back_robot_waits_then_ends_blocked_not_stalled() {
    let goal = GoalPose { x_m: 1.0, y_m: 0.0, heading_rad: 0.0 };
    let config = ControllerConfig::default();
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    let (phase, t_s) = standstill(&mut tracker, |_| true, 20.0);
    assert_eq!(phase, GoalPhase::Aborted(AbortReason::Blocked));
    assert!((config.blocked_after_s..config.blocked_after_s + 0.1).contains(&t_s), "{t_s} s");
    assert_eq!(AbortReason::Blocked.to_string(), "blocked");
    // Held back only once, early: still waiting, not stalled, since no progress came after.
    // (The blocked clock started at the first step, so it ends at the same time.)
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    let (phase, t_s) = standstill(&mut tracker, |t_s| t_s < 0.1, 20.0);
    assert_eq!(phase, GoalPhase::Aborted(AbortReason::Blocked), "{t_s} s");
    // Never held back: the plain stall window.
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    let (phase, t_s) = standstill(&mut tracker, |_| false, 20.0);
    assert_eq!(phase, GoalPhase::Aborted(AbortReason::Stalled));
    assert!(t_s < 1.6, "{t_s} s");
}

#[test]
fn creeping_while_held_back_still_ends_blocked() {
    // 3 mm of progress per second: more than the stall step, less than the blocked step.
    let goal = GoalPose { x_m: 1.0, y_m: 0.0, heading_rad: 0.0 };
    let config = ControllerConfig::default();
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    let mut t_s = 0.0;
    let phase = loop {
        let pose = Pose2::new(0.003 * t_s, 0.0, 0.0);
        let observation = Observation {
            pose,
            speed_m_per_s: Some(0.003),
            held_back: true,
            in_moving_traffic: false,
            remaining_m: None,
        };
        let phase = tracker.observe(&observation, 0.025).phase;
        t_s += 0.025;
        if phase.is_terminal() || t_s > 30.0 {
            break phase;
        }
    };
    assert_eq!(phase, GoalPhase::Aborted(AbortReason::Blocked), "{t_s} s");
}

#[test]
fn passing_through_the_target_fast_is_not_settling() {
    let goal = GoalPose { x_m: 1.0, y_m: 0.0, heading_rad: 0.0 };
    let config = ControllerConfig::default();
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    // Inside tolerance for 0.2 s (twice the settle time), but at 0.2 m/s.
    for _ in 0..8 {
        let observation = Observation {
            pose: Pose2::new(1.0, 0.0, 0.0),
            speed_m_per_s: Some(0.2),
            held_back: true,
            in_moving_traffic: false,
            remaining_m: None,
        };
        assert_eq!(tracker.observe(&observation, 0.025).phase, GoalPhase::Active);
    }
    let slow = Observation {
        pose: Pose2::new(1.0, 0.0, 0.0),
        speed_m_per_s: Some(0.01),
        held_back: false,
        in_moving_traffic: false,
        remaining_m: None,
    };
    let phases: Vec<_> = (0..5).map(|_| tracker.observe(&slow, 0.025).phase).collect();
    assert_eq!(phases.last(), Some(&GoalPhase::Succeeded), "{phases:?}");
}

#[test]
fn timeout_aborts_and_terminal_phase_is_final() {
    let config = ControllerConfig { timeout_s: 0.5, ..ControllerConfig::default() };
    let goal = GoalPose { x_m: 100.0, y_m: 0.0, heading_rad: 0.0 };
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    let mut x_m = 0.0;
    let mut terminal_steps = Vec::new();
    for _ in 0..100 {
        // Always progressing, so only the timeout can end it.
        x_m += 0.01;
        let out = tracker.step(&Pose2::new(x_m, 0.0, 0.0), 0.025);
        if out.phase.is_terminal() {
            terminal_steps.push(out.phase);
            assert_eq!(out.command_floor, Twist::default());
        }
    }
    assert!(terminal_steps.iter().all(|p| *p == GoalPhase::Aborted(AbortReason::Timeout)));
    assert_eq!(terminal_steps.len(), 100 - 19, "aborted at 0.5 s (20th step) and stayed aborted");
}

#[test]
fn p_law_follows_kinematics_md() {
    let config = ControllerConfig { decel_m_per_s2: None, ..ControllerConfig::default() };
    // Small error: pure P, v_F = Kp · e_F.
    let cmd =
        p_control(&GoalPose { x_m: 0.1, y_m: -0.05, heading_rad: 0.1 }, &Pose2::default(), &config);
    assert!((cmd.vx_m_per_s - 0.6).abs() < 1e-12 && (cmd.vy_m_per_s + 0.3).abs() < 1e-12);
    assert!((cmd.omega_rad_per_s - 0.4).abs() < 1e-12);
    // Large error: scaled to v_max keeping direction; ω clamped; heading error wrapped.
    let cmd = p_control(
        &GoalPose { x_m: 3.0, y_m: 4.0, heading_rad: 3.0 * std::f64::consts::PI - 0.1 },
        &Pose2::default(),
        &config,
    );
    assert!((cmd.vx_m_per_s.hypot(cmd.vy_m_per_s) - config.v_max_m_per_s).abs() < 1e-12);
    assert!((cmd.vy_m_per_s / cmd.vx_m_per_s - 4.0 / 3.0).abs() < 1e-12);
    assert_eq!(cmd.omega_rad_per_s, config.omega_max_rad_per_s);
    // Non-finite goals and configs are errors, not panics.
    assert!(
        GoalTracker::new(GoalPose { x_m: f64::NAN, y_m: 0.0, heading_rad: 0.0 }, config).is_err()
    );
    let bad = ControllerConfig { kp_per_s: -1.0, ..config };
    assert!(GoalTracker::new(GoalPose { x_m: 0.0, y_m: 0.0, heading_rad: 0.0 }, bad).is_err());
}

#[test]
fn waiting_in_moving_traffic_is_not_blocked_until_the_traffic_stops() {
    let goal = GoalPose { x_m: 1.0, y_m: 0.0, heading_rad: 0.0 };
    let config = ControllerConfig::default();
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    let mut t_s = 0.0;
    // Held back for 20 s, with traffic moving by for the first 12 s.
    let phase = loop {
        let observation = Observation {
            pose: Pose2::default(),
            speed_m_per_s: Some(0.0),
            held_back: true,
            in_moving_traffic: t_s < 12.0,
            remaining_m: None,
        };
        let phase = tracker.observe(&observation, 0.025).phase;
        t_s += 0.025;
        if phase.is_terminal() || t_s > 40.0 {
            break phase;
        }
    };
    assert_eq!(phase, GoalPhase::Aborted(AbortReason::Blocked));
    let blocked_at_s = 12.0 + config.blocked_after_s;
    assert!((blocked_at_s - 0.1..blocked_at_s + 0.1).contains(&t_s), "blocked at {t_s} s");
    // Traffic that never stops: the goal's timeout still ends it.
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    let waiting = Observation {
        pose: Pose2::default(),
        speed_m_per_s: Some(0.0),
        held_back: true,
        in_moving_traffic: true,
        remaining_m: None,
    };
    let phases: Vec<_> = (0..2500).map(|_| tracker.observe(&waiting, 0.025).phase).collect();
    assert_eq!(phases.last(), Some(&GoalPhase::Aborted(AbortReason::Timeout)));
}

#[test]
fn a_robot_driven_back_after_making_way_is_not_stalled() {
    let goal = GoalPose { x_m: 1.0, y_m: 0.0, heading_rad: 0.0 };
    let config = ControllerConfig::default();
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    let observe = |tracker: &mut GoalTracker, x_m: f64, held_back: bool| {
        let observation = Observation {
            pose: Pose2::new(x_m, 0.0, 0.0),
            speed_m_per_s: Some(0.4),
            held_back,
            in_moving_traffic: false,
            remaining_m: None,
        };
        tracker.observe(&observation, 0.025).phase
    };
    // Up to 2 cm of the target, then held back and taken 0.9 m away over 3 s, then free and
    // driving back at 0.4 m/s: active all the way.
    for step in 0..40 {
        assert_eq!(observe(&mut tracker, 0.98 * f64::from(step) / 39.0, false), GoalPhase::Active);
    }
    for step in 0..120 {
        let x_m = 0.98 - 0.9 * f64::from(step) / 119.0;
        assert_eq!(observe(&mut tracker, x_m, true), GoalPhase::Active, "held, step {step}");
    }
    for step in 0..80 {
        let x_m = 0.08 + 0.01 * f64::from(step);
        assert_eq!(observe(&mut tracker, x_m, false), GoalPhase::Active, "back, step {step}");
    }
}

#[test]
fn progress_along_a_route_is_progress_even_when_the_straight_line_grows() {
    // The target is 1 m away behind an obstacle: the robot drives away from it (the straight
    // line grows from 1 m to 2 m) on a 6 m way round, which shrinks at 0.5 m/s.
    let goal = GoalPose { x_m: 0.0, y_m: 1.0, heading_rad: 0.0 };
    let config = ControllerConfig::default();
    let mut tracker = GoalTracker::new(goal, config).expect("valid goal");
    let mut along = GoalTracker::new(goal, config).expect("valid goal");
    // The route comes a step after the goal (as a mission's leg's does): the straight
    // line's 1 m does not stand as the best progress.
    let first = Observation {
        pose: Pose2::default(),
        speed_m_per_s: Some(0.0),
        held_back: false,
        in_moving_traffic: false,
        remaining_m: None,
    };
    assert_eq!(along.observe(&first, 0.025).phase, GoalPhase::Active);
    let (mut t_s, dt_s) = (0.0, 0.025);
    while t_s < 2.0 * config.stall_window_s {
        let pose = Pose2::new(0.0, -0.5 * t_s / (2.0 * config.stall_window_s) * 2.0, 0.0);
        let observation = |remaining_m| Observation {
            pose,
            speed_m_per_s: Some(0.5),
            held_back: false,
            in_moving_traffic: false,
            remaining_m,
        };
        let straight = tracker.observe(&observation(None), dt_s).phase;
        let routed = along.observe(&observation(Some(6.0 - 0.5 * t_s)), dt_s).phase;
        assert_eq!(routed, GoalPhase::Active, "at {t_s:.2} s");
        if t_s > 1.1 * config.stall_window_s {
            assert_eq!(straight, GoalPhase::Aborted(AbortReason::Stalled), "at {t_s:.2} s");
        }
        t_s += dt_s;
    }
}
