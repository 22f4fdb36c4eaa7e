//! Network-free simulations of the whole robot loop: `robot::tick_with` stepping the robot
//! core (odometry, slip detector, mixer, slew limiter, watchdog) against the simulated
//! hardware (`sim_agent::OfflineRobot`), with an explicit `dt_s` and seeded randomized
//! cases. No zenoh, no clock: each test runs in well under a second of wall time.
//!
//! They check the seed's claim end to end: slew limiting prevents wheel slip, and preventing
//! slip is what keeps odometry accurate. Run with `--nocapture` to see the figures.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

use drive::{Pose2, SlewLimiter};
use proto::{Frame, VelocityGoal};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot::CoreConfig;
use sim_agent::{OfflineRobot, SimConfig};

/// Loop period, s.
const DT_S: f64 = 0.025;
/// Course length, m.
const COURSE_M: f64 = 3.0;
/// Seeded randomized cases per test.
const N_CASES: usize = 24;
/// Reversal course: full forward for this long, then full reverse for [`REVERSE_S`]: a
/// reversal every 0.4 s on average, with net progress along the course.
const FORWARD_S: f64 = 0.5;
/// See [`FORWARD_S`].
const REVERSE_S: f64 = 0.3;
/// No case may take longer than this (simulated), s.
const TIME_LIMIT_S: f64 = 60.0;

/// Translation directions in the robot frame: ±X, ±Y and the four diagonals (unit vectors).
const DIRECTIONS: [[f64; 2]; 8] = [
    [1.0, 0.0],
    [-1.0, 0.0],
    [0.0, 1.0],
    [0.0, -1.0],
    [FRAC_1_SQRT_2, FRAC_1_SQRT_2],
    [-FRAC_1_SQRT_2, FRAC_1_SQRT_2],
    [-FRAC_1_SQRT_2, -FRAC_1_SQRT_2],
    [FRAC_1_SQRT_2, -FRAC_1_SQRT_2],
];

/// Directions the slip residual can see slip in: ahead/back and the diagonals (see
/// [`strafing_slip_is_invisible_to_the_slip_residual`] for why pure strafing is not among them).
const RESIDUAL_VISIBLE_DIRECTIONS: [[f64; 2]; 6] =
    [DIRECTIONS[2], DIRECTIONS[3], DIRECTIONS[4], DIRECTIONS[5], DIRECTIONS[6], DIRECTIONS[7]];
/// Pure strafing, robot ±X.
const STRAFE_DIRECTIONS: [[f64; 2]; 2] = [DIRECTIONS[0], DIRECTIONS[1]];

/// One randomized case.
#[derive(Debug, Clone, Copy)]
struct Case {
    start: Pose2,
    /// Unit direction of travel, robot frame.
    direction: [f64; 2],
    sim: SimConfig,
}

/// `n_cases` cases from one seed: random start pose and heading, a direction from
/// `directions` (each appears at least once when `n_cases` allows, the rest are random),
/// random physics seed, ideal encoders (noise 0, so the slip detector's verdict is about slip
/// alone).
fn cases(seed: u64, n_cases: usize, directions: &[[f64; 2]]) -> Vec<Case> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n_cases)
        .map(|case_idx| {
            let start = Pose2::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-PI..PI),
            );
            let direction_idx = if case_idx < directions.len() {
                case_idx
            } else {
                rng.random_range(0..directions.len())
            };
            let sim =
                SimConfig { seed: rng.random(), encoder_noise_ticks: 0.0, ..SimConfig::default() };
            Case { start, direction: directions[direction_idx], sim }
        })
        .collect()
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Course {
    /// Full speed along the direction until the course is covered.
    Straight,
    /// Full forward [`FORWARD_S`], full reverse [`REVERSE_S`], repeated until it is covered.
    Reversals,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Slew {
    /// The robot's configured slew limit (`slew_power_per_s`, 800 /s).
    Default,
    /// `SlewLimiter::disabled()`.
    Disabled,
}

/// What one run ended with.
#[derive(Debug, Clone, Copy)]
struct Outcome {
    /// Odometry position error against the truth after the robot settled, m.
    error_m: f64,
    /// Loops in which the robot's slip detector flagged slip.
    slip_loops: usize,
    /// Progress along the course, m (true).
    covered_m: f64,
    /// The simulator's summed wheel slip distance (truth), m.
    slip_distance_m: f64,
    /// Simulated time, s.
    elapsed_s: f64,
}

fn core_config() -> CoreConfig {
    let wire = proto::RobotConfig::default();
    let drive = robot::drive_config(&wire).expect("the default robot config is valid");
    CoreConfig::from_robot_config(&wire, drive)
}

fn goal(seq: u64, velocity_robot_m_per_s: [f64; 2]) -> VelocityGoal {
    VelocityGoal {
        frame: Frame::Robot,
        vx_m_per_s: velocity_robot_m_per_s[0],
        vy_m_per_s: velocity_robot_m_per_s[1],
        omega_rad_per_s: 0.0,
        ttl_ms: 200,
        seq,
        sender: "test".into(),
        stamp_ms: None,
        epoch: None,
    }
}

/// Drives `case` over `course`, then sends zero goals until the truth is at rest, and
/// compares odometry with the truth.
fn run(case: Case, course: Course, slew: Slew) -> Outcome {
    let core_config = core_config();
    let true_drive = core_config.drive;
    let robot =
        OfflineRobot::new(core_config, true_drive, case.sim, case.start).expect("valid sim config");
    let mut robot = match slew {
        Slew::Default => robot,
        Slew::Disabled => robot.with_slew(SlewLimiter::disabled()),
    };
    // The fastest goal the robot accepts (the limit itself, less rounding in hypot).
    let speed_m_per_s = core_config.max_speed_m_per_s * (1.0 - 1e-9);
    let [dx, dy] = case.direction;
    let (sin, cos) = case.start.heading_rad.sin_cos();
    let direction_floor = [cos * dx - sin * dy, sin * dx + cos * dy];
    let progress_m = |robot: &OfflineRobot| {
        let pose = robot.sim().truth_pose();
        (pose.x_m - case.start.x_m) * direction_floor[0]
            + (pose.y_m - case.start.y_m) * direction_floor[1]
    };
    let mut seq = 0;
    let mut slip_loops = 0;
    let mut covered = false;
    let mut still_loops = 0;
    loop {
        assert!(robot.now_s() < TIME_LIMIT_S, "{case:?} {course:?} {slew:?}: did not finish");
        covered |= progress_m(&robot) >= COURSE_M;
        let sign = match course {
            _ if covered => 0.0,
            Course::Straight => 1.0,
            Course::Reversals if robot.now_s() % (FORWARD_S + REVERSE_S) < FORWARD_S => 1.0,
            Course::Reversals => -1.0,
        };
        seq += 1;
        let velocity = [sign * speed_m_per_s * dx, sign * speed_m_per_s * dy];
        robot.offer(&goal(seq, velocity)).expect("goal within the robot's limits");
        let out = robot.step(DT_S);
        slip_loops += usize::from(out.odometry.slip_detected);
        let twist = robot.sim().truth_twist_floor();
        let at_rest =
            twist.vx_m_per_s.hypot(twist.vy_m_per_s) < 1e-4 && twist.omega_rad_per_s.abs() < 1e-4;
        still_loops = if covered && at_rest { still_loops + 1 } else { 0 };
        if still_loops >= 8 {
            break;
        }
    }
    Outcome {
        error_m: robot.position_error_m(),
        slip_loops,
        covered_m: progress_m(&robot),
        slip_distance_m: robot.sim().slip_distance_m(),
        elapsed_s: robot.now_s(),
    }
}

struct Summary {
    mean_error_m: f64,
    max_error_m: f64,
    runs_with_slip: usize,
    slip_loops: usize,
    mean_slip_distance_m: f64,
    mean_elapsed_s: f64,
}

fn summarize(outcomes: &[Outcome]) -> Summary {
    Summary {
        mean_error_m: outcomes.iter().map(|o| o.error_m).sum::<f64>() / outcomes.len() as f64,
        max_error_m: outcomes.iter().fold(0.0, |acc, o| acc.max(o.error_m)),
        runs_with_slip: outcomes.iter().filter(|o| o.slip_loops > 0).count(),
        slip_loops: outcomes.iter().map(|o| o.slip_loops).sum(),
        mean_slip_distance_m: outcomes.iter().map(|o| o.slip_distance_m).sum::<f64>()
            / outcomes.len() as f64,
        mean_elapsed_s: outcomes.iter().map(|o| o.elapsed_s).sum::<f64>() / outcomes.len() as f64,
    }
}

fn print_summary(label: &str, outcomes: &[Outcome]) {
    let summary = summarize(outcomes);
    println!(
        "{label}: odometry error mean {:.2} mm, max {:.2} mm over {} runs; slip detector fired in \
         {} runs, {} loops in all; true wheel slip {:.1} mm per run; {:.1} s simulated per run",
        summary.mean_error_m * 1e3,
        summary.max_error_m * 1e3,
        outcomes.len(),
        summary.runs_with_slip,
        summary.slip_loops,
        summary.mean_slip_distance_m * 1e3,
        summary.mean_elapsed_s,
    );
}

#[test]
fn full_speed_straight_course_with_slew_limit_tracks_within_one_percent() {
    let cases = cases(2024, N_CASES, &DIRECTIONS);
    let outcomes: Vec<Outcome> =
        cases.iter().map(|case| run(*case, Course::Straight, Slew::Default)).collect();
    print_summary("3 m straight at full speed, default slew", &outcomes);
    // For comparison only: the same runs without slew limiting.
    let unslewed: Vec<Outcome> =
        cases.iter().map(|case| run(*case, Course::Straight, Slew::Disabled)).collect();
    print_summary("3 m straight at full speed, slew disabled", &unslewed);
    for (case, outcome) in cases.iter().zip(&outcomes) {
        assert!(outcome.covered_m >= COURSE_M, "{case:?}: {outcome:?}");
        assert!(outcome.error_m <= 0.01 * COURSE_M, "{case:?}: {outcome:?}");
        assert_eq!(outcome.slip_loops, 0, "{case:?}: the slew-limited robot should keep traction");
    }
}

#[test]
fn abrupt_reversals_without_slew_limit_slip_and_lose_track() {
    let cases = cases(7, N_CASES, &RESIDUAL_VISIBLE_DIRECTIONS);
    let without: Vec<Outcome> =
        cases.iter().map(|case| run(*case, Course::Reversals, Slew::Disabled)).collect();
    let with: Vec<Outcome> =
        cases.iter().map(|case| run(*case, Course::Reversals, Slew::Default)).collect();
    print_summary("3 m, full reversals every ~0.4 s, slew disabled", &without);
    print_summary("3 m, full reversals every ~0.4 s, default slew ", &with);
    let summary_without = summarize(&without);
    let summary_with = summarize(&with);
    println!(
        "slew limiting cuts the mean odometry error {:.1}× on the reversal course",
        summary_without.mean_error_m / summary_with.mean_error_m
    );
    for (case, outcome) in cases.iter().zip(&without) {
        assert!(outcome.covered_m >= COURSE_M, "{case:?}: {outcome:?}");
        assert!(outcome.slip_loops > 0, "{case:?}: abrupt reversals should trip the slip detector");
    }
    for (case, outcome) in cases.iter().zip(&with) {
        assert!(outcome.covered_m >= COURSE_M, "{case:?}: {outcome:?}");
        assert!(outcome.error_m <= 0.01 * COURSE_M, "{case:?}: {outcome:?}");
        assert_eq!(outcome.slip_loops, 0, "{case:?}: the slew-limited robot should keep traction");
    }
    // The truth agrees: slew limiting removes (nearly) all wheel slip.
    assert!(summary_with.mean_slip_distance_m < 0.01 * summary_without.mean_slip_distance_m);
    assert!(
        summary_without.mean_error_m >= 3.0 * summary_with.mean_error_m,
        "mean error {} m without slew vs {} m with",
        summary_without.mean_error_m,
        summary_with.mean_error_m
    );
}

/// Strafing, the loaded front pair (0, 1) grips better than the back pair (2, 3), so the
/// wheel distances slip in the pattern `(−a, −a, +b, +b)`. That is a rigid twist (a strafe
/// plus a rotation): `ρ = Δs0 − Δs1 + Δs2 − Δs3` stays near 0 and the slip detector cannot
/// see it, while the odometry takes the difference for a turn and drifts sideways. Only slew
/// limiting protects this direction.
#[test]
fn strafing_slip_is_invisible_to_the_slip_residual() {
    let cases = cases(11, 6, &STRAFE_DIRECTIONS);
    let without: Vec<Outcome> =
        cases.iter().map(|case| run(*case, Course::Reversals, Slew::Disabled)).collect();
    let with: Vec<Outcome> =
        cases.iter().map(|case| run(*case, Course::Reversals, Slew::Default)).collect();
    print_summary("3 m strafing, full reversals every ~0.4 s, slew disabled", &without);
    print_summary("3 m strafing, full reversals every ~0.4 s, default slew ", &with);
    for ((case, a), b) in cases.iter().zip(&without).zip(&with) {
        assert!(a.slip_distance_m > 0.05, "{case:?}: the wheels should slip: {a:?}");
        // Metres of slip, yet ρ stays at rounding level: at most a stray loop or two where
        // the encoders' random phases line the rounding up with the slip's small non-rigid
        // part (the forward reversal course flags hundreds of loops per run).
        assert!(a.slip_loops <= 2, "{case:?}: ρ should stay at rounding level: {a:?}");
        assert!(
            a.error_m > 0.01 * COURSE_M,
            "{case:?}: the slip should still cost accuracy: {a:?}"
        );
        assert!(b.error_m <= 0.01 * COURSE_M && b.slip_loops == 0, "{case:?}: {b:?}");
    }
}
