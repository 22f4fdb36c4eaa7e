//! Network-free, seeded simulations of [`SimRobot`]: rolling, quantization, traction-limited
//! slip, motor lag, diameter mismatch, determinism and frame conventions.

use super::*;
use drive::{Odometry, SlewLimiter};

const LOOP_S: f64 = 0.025;

fn robot_with(sim: SimConfig) -> SimRobot {
    SimRobot::new(DriveConfig::default(), sim, Pose2::default())
}

fn mixer() -> Mixer {
    Mixer::new(&DriveConfig::default())
}

/// Full-power straight ahead (+Y): the desaturated mix of a too-fast forward twist.
fn full_forward_powers() -> WheelPowers {
    mixer().mix(Twist::new(0.0, 10.0, 0.0))
}

fn position_error_m(a: Pose2, b: Pose2) -> f64 {
    (a.position_m() - b.position_m()).norm()
}

/// Outcome of a run through the robot's loop: odometry from encoder reads every 25 ms.
struct LoopRun {
    odometry: Odometry,
    robot: SimRobot,
    slipped: bool,
}

/// Runs `target(t_s)` through an optional slew limiter for `duration_s`, reading the encoders
/// into odometry every loop, the way the robot service does.
fn run_loop(
    sim: SimConfig,
    mut slew: Option<SlewLimiter>,
    duration_s: f64,
    target: impl Fn(f64, &SimRobot) -> WheelPowers,
) -> LoopRun {
    let drive = DriveConfig::default();
    let mut robot = SimRobot::new(drive, sim, Pose2::default());
    let mut odometry = Odometry::new(drive, Integrator::Exact, Pose2::default());
    let mut slipped = false;
    let n_loops = (duration_s / LOOP_S).round() as usize;
    for loop_idx in 0..n_loops {
        let wanted = target(loop_idx as f64 * LOOP_S, &robot);
        let powers = match slew.as_mut() {
            Some(limiter) => limiter.step(wanted, LOOP_S),
            None => wanted,
        };
        robot.set_motor_powers(powers);
        for _ in 0..25 {
            robot.step(0.001);
            slipped |= robot.is_slipping();
        }
        odometry.update(robot.read_encoder_deltas(), LOOP_S);
    }
    LoopRun { odometry, robot, slipped }
}

#[test]
fn rolling_within_traction_keeps_odometry_on_truth() {
    let powers = mixer().mix(Twist::new(0.05, 0.2, 0.1));
    let drive = DriveConfig::default();
    let mut robot = robot_with(SimConfig::default());
    let mut odometry = Odometry::new(drive, Integrator::Exact, Pose2::default());
    robot.set_motor_powers(powers);
    let mut travelled_m = 0.0;
    let mut worst_error_m: f64 = 0.0;
    while travelled_m < 2.0 {
        let before = robot.truth_pose();
        robot.step(LOOP_S);
        assert!(!robot.is_slipping(), "slipped at t = {} s", robot.elapsed_s());
        travelled_m += position_error_m(before, robot.truth_pose());
        let estimate = odometry.update(robot.read_encoder_deltas(), LOOP_S).pose;
        worst_error_m = worst_error_m.max(position_error_m(estimate, robot.truth_pose()));
    }
    let truth = robot.truth_pose();
    let estimate = odometry.pose();
    eprintln!("rolling 2 m: worst odometry error {:.3} mm", worst_error_m * 1e3);
    assert!(truth.heading_rad > 0.5, "the run should curve: {truth:?}");
    assert!(worst_error_m < 0.004, "odometry {estimate:?} vs truth {truth:?}");
    assert!((estimate.heading_rad - truth.heading_rad).abs() < 0.005);
    assert!(robot.slip_distance_m() < 1e-9, "{}", robot.slip_distance_m());
}

#[test]
fn encoder_counts_are_the_floor_of_the_true_count() {
    let drive = DriveConfig::default();
    let mut robot = robot_with(SimConfig::default());
    let mut summed = [0_i64; 4];
    for loop_idx in 0..4000 {
        // Slowly varying powers through both signs, so counts rise and fall.
        let t_s = loop_idx as f64 * LOOP_S;
        let powers: WheelPowers =
            std::array::from_fn(|i| 60.0 * (0.3 * t_s + i as f64).sin() + 5.0 * i as f64);
        robot.set_motor_powers(powers);
        robot.step(LOOP_S);
        let deltas = robot.read_encoder_deltas();
        let real = robot.encoder_counts_real_ticks();
        for wheel_idx in 0..4 {
            summed[wheel_idx] += i64::from(deltas[wheel_idx]);
            assert_eq!(summed[wheel_idx], real[wheel_idx].floor() as i64, "wheel {wheel_idx}");
            let gap = real[wheel_idx] - summed[wheel_idx] as f64;
            assert!((0.0..1.0).contains(&gap), "wheel {wheel_idx}: {gap}");
        }
    }
    // The run did move the wheels a long way in ticks.
    let real = robot.encoder_counts_real_ticks();
    assert!(real.iter().any(|c| c.abs() > 1000.0), "{real:?}");
    // Ticks per metre as the drive config says (no diameter error).
    let w0_m = real[0] / drive.params().ticks_per_rev * PI * drive.params().wheel_diameter_m;
    assert!((real[0] * drive.wheel_m_per_tick() - w0_m).abs() < 1e-9);
}

#[test]
fn full_power_step_without_slew_is_traction_limited_and_overcounts() {
    let sim = SimConfig::default();
    let max_accel = sim.max_linear_accel_m_per_s2();
    let max_alpha = sim.max_angular_accel_rad_per_s2(DriveConfig::default().center_to_wheel_m());
    let drive = DriveConfig::default();
    let mut robot = robot_with(sim);
    let mut odometry = Odometry::new(drive, Integrator::Exact, Pose2::default());
    robot.set_motor_powers(full_forward_powers());
    let mut slipped = false;
    let mut peak_accel: f64 = 0.0;
    let mut previous = robot.truth_twist_floor();
    for ms in 1..=1000 {
        robot.step(0.001);
        let twist = robot.truth_twist_floor();
        let accel = (twist.linear_m_per_s() - previous.linear_m_per_s()).norm() / 0.001;
        let alpha = (twist.omega_rad_per_s - previous.omega_rad_per_s).abs() / 0.001;
        assert!(accel <= max_accel * (1.0 + 1e-9), "t = {ms} ms: {accel} m/s²");
        assert!(alpha <= max_alpha * (1.0 + 1e-9), "t = {ms} ms: {alpha} rad/s²");
        peak_accel = peak_accel.max(accel);
        slipped |= robot.is_slipping();
        previous = twist;
        if ms % 25 == 0 {
            odometry.update(robot.read_encoder_deltas(), LOOP_S);
        }
    }
    assert!(slipped, "a full-power step should break traction");
    assert!(!robot.is_slipping(), "after 1 s the chassis has caught up and rolls");
    assert!(peak_accel > 0.999 * max_accel, "the traction limit was never reached: {peak_accel}");
    let true_m = robot.truth_pose().y_m;
    let encoder_m = odometry.pose().y_m;
    eprintln!(
        "full-power step, no slew: true {true_m:.4} m, encoders {encoder_m:.4} m, \
         overcount {:.1} mm, slip distance {:.1} mm (4 wheels)",
        (encoder_m - true_m) * 1e3,
        robot.slip_distance_m() * 1e3
    );
    assert!(encoder_m > true_m + 0.002, "encoders {encoder_m} vs truth {true_m}");
}

#[test]
fn slew_limiting_prevents_the_slip_on_a_three_metre_run() {
    // An L at full power: 1.5 m ahead (+Y), then 1.5 m right (+X), then stop and settle.
    // (A straight start-and-stop alone would hide the slip: the start overcounts and the
    // stop undercounts by the same amount in this model.)
    let target = |_t_s: f64, robot: &SimRobot| {
        let pose = robot.truth_pose();
        if pose.y_m < 1.5 && pose.x_m < 0.01 {
            full_forward_powers()
        } else if pose.x_m < 1.5 {
            mixer().mix(Twist::new(10.0, 0.0, 0.0))
        } else {
            [0.0; 4]
        }
    };
    let slew_rate = DriveConfig::default().slew_power_per_s();
    let without = run_loop(SimConfig::default(), None, 7.0, target);
    let with = run_loop(SimConfig::default(), Some(SlewLimiter::new(slew_rate)), 7.0, target);
    let error_without_m = position_error_m(without.odometry.pose(), without.robot.truth_pose());
    let error_with_m = position_error_m(with.odometry.pose(), with.robot.truth_pose());
    eprintln!(
        "3 m L run: odometry error {:.1} mm without slew (slip {:.1} mm), {:.1} mm with {slew_rate}/s slew (slip {:.3} mm); \
         truth {:?} / {:?}",
        error_without_m * 1e3,
        without.robot.slip_distance_m() * 1e3,
        error_with_m * 1e3,
        with.robot.slip_distance_m() * 1e3,
        without.robot.truth_pose(),
        with.robot.truth_pose(),
    );
    assert!(without.slipped && !with.slipped);
    for run in [&without, &with] {
        let pose = run.robot.truth_pose();
        assert!(pose.x_m > 1.5 && pose.y_m > 1.5, "{pose:?}");
    }
    assert!(error_with_m < 0.005, "{error_with_m}");
    assert!(error_without_m > 2.0 * error_with_m, "{error_without_m}");
}

#[test]
fn motor_speed_follows_a_first_order_lag() {
    let sim = SimConfig { traction_mu: f64::INFINITY, ..SimConfig::default() };
    let tau_s = sim.motor_time_constant_s;
    let mut robot = robot_with(sim);
    let powers = [127.0, 63.5, -127.0, 20.0];
    robot.set_motor_powers(powers);
    let free_m_per_s = DriveConfig::default().wheel_free_speed_m_per_s();
    let commanded = powers.map(|p| p / 127.0 * free_m_per_s);
    for (elapsed_taus, expected_fraction) in
        [(1.0, 1.0 - (-1.0_f64).exp()), (4.0, 1.0 - (-5.0_f64).exp())]
    {
        robot.step(elapsed_taus * tau_s);
        let speeds = robot.wheel_surface_speeds_m_per_s();
        for wheel_idx in 0..4 {
            let fraction = speeds[wheel_idx] / commanded[wheel_idx];
            assert!((fraction - expected_fraction).abs() < 0.01, "wheel {wheel_idx}: {fraction}");
        }
    }
}

#[test]
fn a_larger_wheel_leaves_a_slip_residual_with_the_predicted_sign() {
    // Driving straight ahead, wheel i 2 % larger. Forward wheel signs are (+, −, −, +), and
    // ρ = w0 − w1 + w2 − w3, so the extra speed shows in ρ with sign (+, +, −, −). The
    // larger wheel pushes its side ahead: right-side wheels (0, 3) turn the robot
    // counter-clockwise, left-side wheels (1, 2) clockwise.
    let cases = [(0, 1.0, 1.0), (1, 1.0, -1.0), (2, -1.0, -1.0), (3, -1.0, 1.0)];
    let forward = mixer().mix(Twist::new(0.0, 0.3, 0.0));
    let nominal_m_per_s = mixer().wheel_speeds_for_powers(forward);
    for (wheel_idx, rho_sign, turn_sign) in cases {
        let mut wheel_diameter_error = [0.0; 4];
        wheel_diameter_error[wheel_idx] = 0.02;
        let sim = SimConfig { wheel_diameter_error, ..SimConfig::default() };
        let run = run_loop(sim, None, 3.0, |_, _| forward);
        let robot = &run.robot;
        let rho = robot.surface_slip_residual_m_per_s();
        let expected_rho = rho_sign * 0.02 * nominal_m_per_s[wheel_idx].abs();
        assert!((rho - expected_rho).abs() < 1e-9, "wheel {wheel_idx}: ρ = {rho}");
        // The residual splits evenly over the wheels as a (1, −1, 1, −1) scrub.
        let slip = robot.wheel_slip_speeds_m_per_s();
        for (i, pattern) in [1.0, -1.0, 1.0, -1.0].into_iter().enumerate() {
            assert!((slip[i] - pattern * rho / 4.0).abs() < 1e-9, "wheel {wheel_idx}: {slip:?}");
        }
        assert!(robot.is_slipping(), "a 2 % mismatch scrubs ≈ 1.06 mm/s per wheel");
        let heading_rad = robot.truth_pose().heading_rad;
        assert!(heading_rad * turn_sign > 0.01, "wheel {wheel_idx}: heading {heading_rad}");
        // Encoders count rotation from stiff motors: the encoder ρ stays at quantization
        // level and odometry does not see the turn.
        let ticks_rho = robot.encoder_counts_real_ticks();
        let encoder_rho = ticks_rho[0] - ticks_rho[1] + ticks_rho[2] - ticks_rho[3];
        assert!(encoder_rho.abs() < 1e-6, "wheel {wheel_idx}: {encoder_rho}");
        assert!(run.odometry.pose().heading_rad.abs() < 0.005);
    }
}

#[test]
fn same_seed_same_stream_and_other_seeds_differ() {
    let stream = |seed: u64| {
        let sim = SimConfig { encoder_noise_ticks: 1.5, seed, ..SimConfig::default() };
        let mut robot = robot_with(sim);
        robot.set_motor_powers([90.0, -40.0, 10.0, 127.0]);
        let mut ticks = Vec::new();
        for _ in 0..200 {
            robot.step(LOOP_S);
            ticks.push(robot.read_encoder_deltas());
        }
        (ticks, robot.truth_pose())
    };
    let (first, first_pose) = stream(42);
    let (again, again_pose) = stream(42);
    let (other, other_pose) = stream(43);
    assert_eq!(first, again);
    assert_eq!(first_pose, again_pose);
    assert_ne!(first, other);
    // Noise is on the encoders only: the physics is the same.
    assert_eq!(first_pose, other_pose);
}

#[test]
fn one_long_step_equals_many_short_ones() {
    let mut long = robot_with(SimConfig::default());
    let mut short = robot_with(SimConfig::default());
    long.set_motor_powers(full_forward_powers());
    short.set_motor_powers(full_forward_powers());
    long.step(LOOP_S);
    for _ in 0..25 {
        short.step(0.001);
    }
    assert_eq!(long.truth_pose(), short.truth_pose());
    assert_eq!(long.wheel_surface_speeds_m_per_s(), short.wheel_surface_speeds_m_per_s());
    assert_eq!(long.read_encoder_deltas(), short.read_encoder_deltas());
    // Bad time steps do nothing.
    let pose = long.truth_pose();
    long.step(f64::NAN);
    long.step(-1.0);
    long.step(0.0);
    assert_eq!(long.truth_pose(), pose);
}

#[test]
fn powers_are_clamped_and_non_finite_powers_are_zero() {
    let mut robot = robot_with(SimConfig::default());
    robot.set_motor_powers([f64::NAN, 500.0, -500.0, f64::INFINITY]);
    assert_eq!(robot.motor_powers(), [0.0, 127.0, -127.0, 0.0]);
}

#[test]
fn robot_x_is_floor_x_at_heading_zero_and_positive_powers_turn_left() {
    let mut robot = robot_with(SimConfig::default());
    robot.set_motor_powers(mixer().mix(Twist::new(0.3, 0.0, 0.0)));
    robot.step(1.0);
    let pose = robot.truth_pose();
    assert!(pose.x_m > 0.2, "{pose:?}");
    assert!(pose.y_m.abs() < 1e-9 && pose.heading_rad.abs() < 1e-9, "{pose:?}");
    let floor = robot.truth_twist_floor();
    assert!((floor.vx_m_per_s - 0.3).abs() < 0.01, "{floor:?}");

    let mut spinner = robot_with(SimConfig::default());
    spinner.set_motor_powers([50.0; 4]);
    spinner.step(1.0);
    let pose = spinner.truth_pose();
    assert!(pose.heading_rad > 0.5, "{pose:?}");
    assert!(pose.position_m().norm() < 1e-9, "{pose:?}");
}

#[test]
fn turning_frames_agree() {
    // At heading 90° the robot's +Y (front) points along floor −X.
    let start = Pose2::new(1.0, 1.0, std::f64::consts::FRAC_PI_2);
    let mut robot = SimRobot::new(DriveConfig::default(), SimConfig::default(), start);
    robot.set_motor_powers(mixer().mix(Twist::new(0.0, 0.3, 0.0)));
    robot.step(1.0);
    let floor = robot.truth_twist_floor();
    let body = robot.truth_twist_robot();
    assert!((body.vy_m_per_s - 0.3).abs() < 0.01, "{body:?}");
    assert!((floor.vx_m_per_s + 0.3).abs() < 0.01 && floor.vy_m_per_s.abs() < 1e-9, "{floor:?}");
    assert!(robot.truth_pose().x_m < 0.8);
}
