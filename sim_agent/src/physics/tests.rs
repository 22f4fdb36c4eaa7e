//! Network-free, seeded simulations of [`SimRobot`]: rolling, quantization, the loaded motor
//! response, traction-limited slip, load asymmetry in the slip residual, diameter mismatch,
//! determinism and frame conventions.

use super::*;
use drive::{Mixer, Odometry, SlewLimiter, SlipDetector, SlipDetectorConfig};

const LOOP_S: f64 = 0.025;

fn robot_with(sim: SimConfig) -> SimRobot {
    SimRobot::new(DriveConfig::default(), sim, Pose2::default()).expect("valid sim config")
}

fn mixer() -> Mixer {
    Mixer::new(&DriveConfig::default())
}

/// Full-power straight ahead (+Y): the desaturated mix of a too-fast forward twist,
/// `(127, −127, −127, 127)`.
fn full_forward_powers() -> WheelPowers {
    mixer().mix(Twist::new(0.0, 10.0, 0.0))
}

fn position_error_m(a: Pose2, b: Pose2) -> f64 {
    (a.position_m() - b.position_m()).norm()
}

fn rho_ticks(ticks: WheelTicks) -> i64 {
    i64::from(ticks[0]) - i64::from(ticks[1]) + i64::from(ticks[2]) - i64::from(ticks[3])
}

/// Asserts that no wheel's contact force exceeded its traction in the last sub-step.
fn assert_within_traction(robot: &SimRobot) {
    let forces = robot.wheel_contact_forces_n();
    let limits = robot.wheel_friction_limits_n();
    for wheel_idx in 0..4 {
        assert!(
            forces[wheel_idx].abs() <= limits[wheel_idx] * (1.0 + 1e-12),
            "t = {} s, wheel {wheel_idx}: |{}| N > {} N",
            robot.elapsed_s(),
            forces[wheel_idx],
            limits[wheel_idx]
        );
    }
}

/// What a run at 1 ms sub-steps with encoder reads every 25 ms saw.
#[derive(Debug)]
struct StepRun {
    robot: SimRobot,
    odometry: Odometry,
    /// Whether any wheel slipped in any sub-step.
    slipped: bool,
    /// Whether the robot's slip detector flagged in any loop.
    detector_fired: bool,
    /// Largest |Σρ| in ticks over any window of up to 8 loops (the detector's window).
    max_window_rho_ticks: i64,
    /// Largest contact force magnitude seen on any wheel, as a share of its traction.
    max_traction_share: f64,
}

/// Runs `target(t_s)` through an optional slew limiter for `duration_s`, reading the encoders
/// into odometry and the default slip detector every loop, the way the robot service does.
fn run_loop(
    sim: SimConfig,
    mut slew: Option<SlewLimiter>,
    duration_s: f64,
    target: impl Fn(f64) -> WheelPowers,
) -> StepRun {
    let drive = DriveConfig::default();
    let mut robot = SimRobot::new(drive, sim, Pose2::default()).expect("valid sim config");
    let mut odometry = Odometry::new(drive, Integrator::Exact, Pose2::default());
    let mut detector = SlipDetector::new(SlipDetectorConfig::default());
    let window_loops = SlipDetectorConfig::default().window_loops;
    let mut rho_history = Vec::new();
    let mut run = StepRun {
        robot: robot.clone(),
        odometry: odometry.clone(),
        slipped: false,
        detector_fired: false,
        max_window_rho_ticks: 0,
        max_traction_share: 0.0,
    };
    let limits = robot.wheel_friction_limits_n();
    let n_loops = (duration_s / LOOP_S).round() as usize;
    for loop_idx in 0..n_loops {
        let wanted = target(loop_idx as f64 * LOOP_S);
        let powers = match slew.as_mut() {
            Some(limiter) => limiter.step(wanted, LOOP_S),
            None => wanted,
        };
        robot.set_motor_powers(powers);
        for _ in 0..25 {
            robot.step(0.001);
            assert_within_traction(&robot);
            run.slipped |= robot.is_slipping();
            let forces = robot.wheel_contact_forces_n();
            for wheel_idx in 0..4 {
                run.max_traction_share =
                    run.max_traction_share.max(forces[wheel_idx].abs() / limits[wheel_idx]);
            }
        }
        let ticks = robot.read_encoder_deltas();
        run.detector_fired |= detector.update(rho_ticks(ticks));
        rho_history.push(rho_ticks(ticks));
        let mut window_sum = 0;
        for rho in rho_history.iter().rev().take(window_loops) {
            window_sum += rho;
            run.max_window_rho_ticks = run.max_window_rho_ticks.max(window_sum.abs());
        }
        odometry.update(ticks, LOOP_S);
    }
    run.robot = robot;
    run.odometry = odometry;
    run
}

#[test]
fn rolling_at_modest_powers_keeps_odometry_on_truth() {
    let powers = mixer().mix(Twist::new(0.05, 0.2, 0.1));
    let drive = DriveConfig::default();
    let mut robot = robot_with(SimConfig::default());
    let mut odometry = Odometry::new(drive, Integrator::Exact, Pose2::default());
    robot.set_motor_powers(powers);
    let mut travelled_m = 0.0;
    let mut worst_error_m: f64 = 0.0;
    while travelled_m < 2.0 {
        let before = robot.truth_pose();
        for _ in 0..25 {
            robot.step(0.001);
            assert!(!robot.is_slipping(), "slipped at t = {} s", robot.elapsed_s());
            assert_within_traction(&robot);
        }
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
    // Steady state: the motors' load droop leaves the chassis a little below the command.
    let commanded = mixer().twist_for_wheel_speeds(mixer().wheel_speeds_for_powers(powers));
    let body = robot.truth_twist_robot();
    assert!(
        (body.vy_m_per_s - commanded.vy_m_per_s).abs() < 0.01 * commanded.vy_m_per_s,
        "{body:?}"
    );
}

#[test]
fn encoder_counts_are_the_floor_of_the_phase_plus_true_count() {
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
        let phase = robot.encoder_phase_ticks();
        for wheel_idx in 0..4 {
            summed[wheel_idx] += i64::from(deltas[wheel_idx]);
            let edges = phase[wheel_idx] + real[wheel_idx];
            assert_eq!(summed[wheel_idx], edges.floor() as i64, "wheel {wheel_idx}");
            let gap = edges - summed[wheel_idx] as f64;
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
fn loaded_straight_step_response_has_the_motor_time_constant() {
    // Unlimited traction: the wheels roll and each accelerates m/2 + m_w.
    let sim = SimConfig { traction_mu: f64::INFINITY, ..SimConfig::default() };
    let tau_s = sim.motor_time_constant_s;
    let free_m_per_s = DriveConfig::default().wheel_free_speed_m_per_s();
    let expected_sign = [1.0, -1.0, -1.0, 1.0];
    let mut robot = robot_with(sim);
    robot.set_motor_powers(full_forward_powers());
    let mut elapsed_ms = 0;
    for (elapsed_taus, expected_fraction) in [
        (0.5, 1.0 - (-0.5_f64).exp()),
        (1.0, 1.0 - (-1.0_f64).exp()),
        (5.0, 1.0 - (-5.0_f64).exp()),
    ] {
        let until_ms = (elapsed_taus * tau_s * 1000.0).round() as i32;
        while elapsed_ms < until_ms {
            robot.step(0.001);
            elapsed_ms += 1;
            assert!(!robot.is_slipping());
        }
        let speeds = robot.wheel_surface_speeds_m_per_s();
        for wheel_idx in 0..4 {
            let fraction = speeds[wheel_idx] * expected_sign[wheel_idx] / free_m_per_s;
            assert!(
                (fraction - expected_fraction).abs() < 0.1 * expected_fraction,
                "{elapsed_taus} τ, wheel {wheel_idx}: {fraction} of free speed, expected {expected_fraction}"
            );
        }
        let forward_fraction =
            robot.truth_twist_robot().vy_m_per_s / DriveConfig::default().max_translation_m_per_s();
        assert!((forward_fraction - expected_fraction).abs() < 0.1 * expected_fraction);
    }
    // A heavier robot with the same τ responds just as fast (the stall force scales).
    let heavy = SimConfig { robot_mass_kg: 12.0, ..sim };
    let mut heavy_robot = robot_with(heavy);
    heavy_robot.set_motor_powers(full_forward_powers());
    heavy_robot.step(tau_s);
    let fraction = heavy_robot.wheel_surface_speeds_m_per_s()[0] / free_m_per_s;
    assert!((fraction - (1.0 - (-1.0_f64).exp())).abs() < 0.06, "{fraction}");
}

#[test]
fn full_power_step_without_slew_slips_within_traction_and_overcounts() {
    let run = run_loop(SimConfig::default(), None, 1.0, |_| full_forward_powers());
    let true_m = run.robot.truth_pose().y_m;
    let encoder_m = run.odometry.pose().y_m;
    eprintln!(
        "full-power step, no slew: true {true_m:.4} m, encoders {encoder_m:.4} m, overcount {:.1} mm, \
         slip distance {:.1} mm (4 wheels), stall force {:.1} N, traction {:?} N",
        (encoder_m - true_m) * 1e3,
        run.robot.slip_distance_m() * 1e3,
        run.robot.stall_force_n(),
        run.robot.wheel_friction_limits_n(),
    );
    assert!(run.slipped, "a full-power step should break traction");
    assert!(
        run.max_traction_share > 0.999,
        "traction was never the limit: {}",
        run.max_traction_share
    );
    assert!(!run.robot.is_slipping(), "after 1 s the chassis has caught up and rolls");
    assert!(encoder_m > true_m + 0.002, "encoders {encoder_m} vs truth {true_m}");
    assert!(true_m > 0.4, "{true_m}");
}

#[test]
fn slew_limited_start_and_stop_keeps_traction() {
    // Full power ahead for 1.5 s, then zero power: with the default slew rate the wheels never
    // break traction, without it both the start and the stop slip.
    let target = |t_s: f64| if t_s < 1.5 { full_forward_powers() } else { [0.0; 4] };
    let slew_rate = DriveConfig::default().slew_power_per_s();
    let with = run_loop(SimConfig::default(), Some(SlewLimiter::new(slew_rate)), 3.0, target);
    let without = run_loop(SimConfig::default(), None, 3.0, target);
    eprintln!(
        "start and stop: peak force {:.0} % of traction with slew, {:.0} % without; \
         odometry error {:.2} mm with, {:.2} mm without",
        with.max_traction_share * 100.0,
        without.max_traction_share * 100.0,
        position_error_m(with.odometry.pose(), with.robot.truth_pose()) * 1e3,
        position_error_m(without.odometry.pose(), without.robot.truth_pose()) * 1e3,
    );
    assert!(!with.slipped && !with.detector_fired);
    assert!(with.max_traction_share < 0.95, "{}", with.max_traction_share);
    assert!(without.slipped);
    assert!(with.robot.truth_pose().y_m > 0.8);
    assert!(position_error_m(with.odometry.pose(), with.robot.truth_pose()) < 0.003);
}

#[test]
fn the_least_loaded_wheels_slip_first_and_show_in_the_slip_residual() {
    // Equal loads: all four wheels slip alike and ρ stays at rounding level.
    let level = SimConfig { com_forward_m: 0.0, ..SimConfig::default() };
    let even = run_loop(level, None, 1.0, |_| full_forward_powers());
    let counts = even.robot.encoder_counts_real_ticks();
    let even_rho = counts[0] - counts[1] + counts[2] - counts[3];
    assert!(even.slipped, "equal loads still slip at full power");
    assert!(even_rho.abs() < 1e-6, "ρ = {even_rho} ticks");
    assert!(even.max_window_rho_ticks <= 3 && !even.detector_fired);

    // Centre of mass 2 cm ahead: the back wheels (2, 3) carry less, break traction first and
    // spin ahead of the front ones, so the encoders' ρ = Δs0 − Δs1 + Δs2 − Δs3 goes negative.
    let front_heavy = run_loop(SimConfig::default(), None, 1.0, |_| full_forward_powers());
    let counts = front_heavy.robot.encoder_counts_real_ticks();
    let rho = counts[0] - counts[1] + counts[2] - counts[3];
    eprintln!(
        "full-power step: ρ {even_rho:.2e} ticks with level loads; {rho:.1} ticks and largest \
         windowed |Σρ| {} ticks with com_forward_m = 0.02",
        front_heavy.max_window_rho_ticks
    );
    assert!(rho < -4.0, "ρ = {rho} ticks");
    assert!(counts[3] > counts[0] && -counts[2] > -counts[1], "{counts:?}");
    let threshold = SlipDetectorConfig::default().threshold_ticks;
    assert!(front_heavy.max_window_rho_ticks > threshold, "{}", front_heavy.max_window_rho_ticks);
    assert!(front_heavy.detector_fired);
    // On a fast ramp (full power in 50 ms) the back wheels break traction first.
    let mut robot = robot_with(SimConfig::default());
    let mut first_slip_ms = [None; 4];
    for ms in 1..=300_u32 {
        let share = (f64::from(ms) / 50.0).min(1.0);
        robot.set_motor_powers(full_forward_powers().map(|p| p * share));
        robot.step(0.001);
        for (wheel_idx, slipping) in robot.wheels_slipping().into_iter().enumerate() {
            if slipping && first_slip_ms[wheel_idx].is_none() {
                first_slip_ms[wheel_idx] = Some(ms);
            }
        }
    }
    eprintln!("50 ms ramp: first slip per wheel at {first_slip_ms:?} ms");
    let back_ms = first_slip_ms[2].zip(first_slip_ms[3]).expect("the back wheels slip");
    assert_eq!(back_ms.0, back_ms.1);
    for front_ms in [first_slip_ms[0], first_slip_ms[1]] {
        assert!(front_ms.is_none_or(|ms| ms > back_ms.0), "{first_slip_ms:?}");
    }
}

#[test]
fn a_larger_wheel_turns_the_robot_and_counts_fewer_ticks() {
    // Driving straight ahead, wheel i 2 % larger: its motor's free surface speed is 2 % higher
    // and the wheels fight, but within traction they all roll. Forward wheel signs are
    // (+, −, −, +); the larger wheel pushes its side ahead: right-side wheels (0, 3) turn the
    // robot counter-clockwise, left-side wheels (1, 2) clockwise.
    let turn_signs = [1.0, -1.0, -1.0, 1.0];
    let rho_signs = [1.0, -1.0, 1.0, -1.0];
    let forward = mixer().mix(Twist::new(0.0, 0.3, 0.0));
    for wheel_idx in 0..4 {
        let mut wheel_diameter_error = [0.0; 4];
        wheel_diameter_error[wheel_idx] = 0.02;
        let sim = SimConfig { wheel_diameter_error, ..SimConfig::default() };
        let run = run_loop(sim, None, 3.0, |_| forward);
        let robot = &run.robot;
        assert!(!run.slipped, "wheel {wheel_idx}");
        assert!(robot.surface_slip_residual_m_per_s().abs() < 1e-9);
        let heading_rad = robot.truth_pose().heading_rad;
        assert!(
            heading_rad * turn_signs[wheel_idx] > 0.01,
            "wheel {wheel_idx}: heading {heading_rad}"
        );
        // The larger wheel counts 1/1.02 of the ticks per metre, so the encoders' ρ is
        // −σ_i · s_i · ε / (1 + ε) in ticks, σ = (+, −, +, −).
        let counts = robot.encoder_counts_real_ticks();
        let encoder_rho = counts[0] - counts[1] + counts[2] - counts[3];
        let expected = -rho_signs[wheel_idx] * counts[wheel_idx] * 0.02;
        assert!(
            (encoder_rho - expected).abs() < 1e-6 * expected.abs(),
            "wheel {wheel_idx}: {encoder_rho} vs {expected}"
        );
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
        (ticks, robot.truth_pose(), robot.slip_distance_m())
    };
    let (first, first_pose, first_slip) = stream(42);
    let (again, again_pose, again_slip) = stream(42);
    let (other, other_pose, other_slip) = stream(43);
    assert_eq!(first, again);
    assert_eq!((first_pose, first_slip), (again_pose, again_slip));
    assert_ne!(first, other);
    // Noise is on the encoders only: the physics is the same.
    assert_eq!((first_pose, first_slip), (other_pose, other_slip));
    assert!(first_slip > 0.0, "the unbalanced start slips");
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
    assert!(spinner.truth_twist_floor().omega_rad_per_s > 0.5);
}

#[test]
fn turning_frames_agree() {
    // At heading 90° the robot's +Y (front) points along floor −X.
    let start = Pose2::new(1.0, 1.0, std::f64::consts::FRAC_PI_2);
    let mut robot = SimRobot::new(DriveConfig::default(), SimConfig::default(), start)
        .expect("valid sim config");
    robot.set_motor_powers(mixer().mix(Twist::new(0.0, 0.3, 0.0)));
    robot.step(1.0);
    let floor = robot.truth_twist_floor();
    let body = robot.truth_twist_robot();
    assert!((body.vy_m_per_s - 0.3).abs() < 0.01, "{body:?}");
    assert!((floor.vx_m_per_s + 0.3).abs() < 0.01 && floor.vy_m_per_s.abs() < 1e-9, "{floor:?}");
    assert!(robot.truth_pose().x_m < 0.8);
}

#[test]
fn rejects_a_centre_of_mass_beyond_the_wheels() {
    let sim = SimConfig { com_forward_m: 0.2, ..SimConfig::default() };
    let error = SimRobot::new(DriveConfig::default(), sim, Pose2::default()).expect_err("δ > 1");
    assert!(error.to_string().contains("com_forward_m"), "{error}");
}

#[test]
fn contact_solve_matches_a_direct_solution_and_respects_limits() {
    // A symmetric positive definite system: rolling everywhere solves it exactly.
    let system =
        [[2.0, 0.3, 0.1, 0.3], [0.3, 2.0, 0.3, 0.1], [0.1, 0.3, 2.0, 0.3], [0.3, 0.1, 0.3, 2.0]];
    let gap = [1.0, -2.0, 0.5, 0.0];
    let (forces, grips) = solve_contacts(&system, &gap, &[f64::INFINITY; 4]);
    assert_eq!(grips, [Grip::Rolling; 4]);
    for row in 0..4 {
        let lhs: f64 = (0..4).map(|col| system[row][col] * forces[col]).sum();
        assert!((lhs - gap[row]).abs() < 1e-12, "row {row}: {lhs}");
    }
    // With a limit below wheel 1's need it slides at the limit, the rest still roll.
    let limits = [10.0, 0.2, 10.0, 10.0];
    let (forces, grips) = solve_contacts(&system, &gap, &limits);
    assert_eq!(grips[1], Grip::Sliding { sign: -1.0 });
    assert_eq!(forces[1], -0.2);
    for row in [0, 2, 3] {
        assert_eq!(grips[row], Grip::Rolling);
        let lhs: f64 = (0..4).map(|col| system[row][col] * forces[col]).sum();
        assert!((lhs - gap[row]).abs() < 1e-12, "row {row}: {lhs}");
    }
    // Its end-of-step slip has the sign of its friction force (Coulomb).
    let residual: f64 = gap[1] - (0..4).map(|col| system[1][col] * forces[col]).sum::<f64>();
    assert!(residual < 0.0, "{residual}");
}
