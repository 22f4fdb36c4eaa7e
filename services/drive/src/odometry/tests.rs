use super::*;
use crate::geometry::wheel_distances_for_body_motion;
use crate::mixer::Mixer;
use crate::{DriveParams, reference};
use proptest::prelude::*;
use std::f64::consts::FRAC_1_SQRT_2;

fn config_r02() -> DriveConfig {
    DriveConfig::new(DriveParams { center_to_wheel_m: 0.2, ..DriveParams::default() })
        .expect("valid")
}

/// One row of the test-vector table (ARCHITECTURE.md, "Conventions" → "Test vectors").
struct Row {
    name: &'static str,
    ds: [f64; 4],
    dx_r: f64,
    dy_r: f64,
    dtheta: f64,
    rho: f64,
}

fn check_row(row: &Row) {
    let k = config_r02().heading_gain_per_m();
    assert!((k - 1.25).abs() < 1e-12);
    for (form, delta) in [
        ("closed form", BodyDelta::from_wheel_distances(&row.ds, k)),
        ("seed corner vectors", BodyDelta::from_seed_corner_vectors(&row.ds, k)),
    ] {
        let tol = 1e-5;
        assert!(
            (delta.dx_robot_m - row.dx_r).abs() < tol,
            "{}: {form} Δx_R = {}",
            row.name,
            delta.dx_robot_m
        );
        assert!(
            (delta.dy_robot_m - row.dy_r).abs() < tol,
            "{}: {form} Δy_R = {}",
            row.name,
            delta.dy_robot_m
        );
        assert!(
            (delta.dheading_rad - row.dtheta).abs() < tol,
            "{}: {form} Δθ = {}",
            row.name,
            delta.dheading_rad
        );
    }
    assert!((slip_residual(&row.ds) - row.rho).abs() < 1e-5, "{}: ρ", row.name);
}

#[test]
// The table's own rounded value, not 1/√2: the vectors are checked exactly as published.
#[allow(clippy::approx_constant)]
fn kinematics_test_vectors() {
    let s = 0.70711;
    let rows = [
        Row {
            name: "forward 1 m",
            ds: [s, -s, -s, s],
            dx_r: 0.0,
            dy_r: 1.0,
            dtheta: 0.0,
            rho: 0.0,
        },
        Row { name: "right 1 m", ds: [-s, -s, s, s], dx_r: 1.0, dy_r: 0.0, dtheta: 0.0, rho: 0.0 },
        Row { name: "spin", ds: [0.1; 4], dx_r: 0.0, dy_r: 0.0, dtheta: 0.5, rho: 0.0 },
        Row {
            name: "one wheel slips",
            ds: [0.1, 0.0, 0.0, 0.0],
            dx_r: -0.03536,
            dy_r: 0.03536,
            dtheta: 0.125,
            rho: 0.1,
        },
    ];
    for row in &rows {
        check_row(row);
    }
}

#[test]
fn forward_at_heading_zero_moves_along_floor_y_and_ticks_convert() {
    let config = config_r02();
    // 1000 ticks on each wheel in the "forward" pattern.
    let mut odometry = Odometry::new(config, Integrator::Exact, Pose2::default());
    let step = odometry.update([1000, -1000, -1000, 1000], 0.025);
    let per_wheel_m = 1000.0 * config.wheel_m_per_tick();
    assert!((step.pose.y_m - per_wheel_m / FRAC_1_SQRT_2).abs() < 1e-12);
    assert!(step.pose.x_m.abs() < 1e-12 && step.pose.heading_rad.abs() < 1e-12);
    assert!((step.velocity_robot.vy_m_per_s - step.pose.y_m / 0.025).abs() < 1e-9);
    assert!((step.velocity_floor.vy_m_per_s - step.pose.y_m / 0.025).abs() < 1e-9);
}

#[test]
fn kinematics_accuracy_figure() {
    let seed_error_m = reference::kinematics_accuracy_course_error_m(Integrator::Seed);
    let exact_error_m = reference::kinematics_accuracy_course_error_m(Integrator::Exact);
    // ARCHITECTURE.md, "Conventions" → "The accuracy course": ≈ 200 mm with `seed`,
    // ≈ 1.7 mm with `exact` (must stay ≤ 2 mm).
    assert!((0.15..0.25).contains(&seed_error_m), "seed error {seed_error_m} m");
    assert!(exact_error_m <= 0.002, "exact error {exact_error_m} m");
    assert!(seed_error_m / exact_error_m > 50.0);
}

/// True pose after `t_s` of a constant robot-frame twist from `start`.
fn constant_twist_pose(start: Pose2, vx: f64, vy: f64, omega: f64, t_s: f64) -> Pose2 {
    let dtheta = omega * t_s;
    let (a, b) = if dtheta.abs() < 1e-12 {
        (1.0, 0.0)
    } else {
        (dtheta.sin() / dtheta, (1.0 - dtheta.cos()) / dtheta)
    };
    let (lx, ly) = (a * vx * t_s - b * vy * t_s, b * vx * t_s + a * vy * t_s);
    let (sin, cos) = start.heading_rad.sin_cos();
    Pose2::new(
        start.x_m + cos * lx - sin * ly,
        start.y_m + sin * lx + cos * ly,
        start.heading_rad + dtheta,
    )
}

proptest! {
    #[test]
    fn exact_reproduces_constant_twist_arcs(
        vx in -1.0..1.0_f64, vy in -1.0..1.0_f64, omega in -4.0..4.0_f64,
        heading0 in -3.0..3.0_f64, n_loops in 1..400_usize,
    ) {
        let config = config_r02();
        let start = Pose2::new(0.5, -0.25, heading0);
        let mut odometry = Odometry::new(config, Integrator::Exact, start);
        let dt_s = 0.025;
        let ds = wheel_distances_for_body_motion(vx * dt_s, vy * dt_s, omega * dt_s, 0.2);
        for _ in 0..n_loops {
            odometry.update_distances(ds, dt_s);
        }
        let truth = constant_twist_pose(start, vx, vy, omega, n_loops as f64 * dt_s);
        let got = odometry.pose();
        prop_assert!((got.x_m - truth.x_m).hypot(got.y_m - truth.y_m) < 1e-9);
        prop_assert!((got.heading_rad - truth.heading_rad).abs() < 1e-9);
    }

    #[test]
    fn seed_and_exact_agree_without_rotation(
        deltas in proptest::collection::vec((-0.05..0.05_f64, -0.05..0.05_f64), 1..100),
        heading0 in -3.0..3.0_f64,
    ) {
        let config = config_r02();
        let start = Pose2::new(0.0, 0.0, heading0);
        let mut seed = Odometry::new(config, Integrator::Seed, start);
        let mut exact = Odometry::new(config, Integrator::Exact, start);
        for (dx, dy) in deltas {
            let ds = wheel_distances_for_body_motion(dx, dy, 0.0, 0.2);
            let a = seed.update_distances(ds, 0.025);
            let b = exact.update_distances(ds, 0.025);
            prop_assert!((a.pose.x_m - b.pose.x_m).abs() < 1e-12);
            prop_assert!((a.pose.y_m - b.pose.y_m).abs() < 1e-12);
            prop_assert!((a.pose.heading_rad - b.pose.heading_rad).abs() < 1e-12);
        }
    }

    #[test]
    fn mixing_then_odometry_recovers_the_twist(
        vx in -0.5..0.5_f64, vy in -0.5..0.5_f64, omega in -2.0..2.0_f64, dt_s in 0.001..0.1_f64,
    ) {
        let config = config_r02();
        let mixer = Mixer::new(&config);
        let twist = Twist::new(vx, vy, omega);
        let ds = mixer.wheel_speeds_m_per_s(twist).map(|w| w * dt_s);
        let mut odometry = Odometry::new(config, Integrator::Exact, Pose2::default());
        let step = odometry.update_distances(ds, dt_s);
        prop_assert!((step.velocity_robot.vx_m_per_s - vx).abs() < 1e-9);
        prop_assert!((step.velocity_robot.vy_m_per_s - vy).abs() < 1e-9);
        prop_assert!((step.velocity_robot.omega_rad_per_s - omega).abs() < 1e-9);
        prop_assert!(step.slip_residual_m.abs() < 1e-12);
        prop_assert!(!step.slip_detected);
    }

    #[test]
    fn closed_form_equals_seed_corner_vectors(ds in proptest::array::uniform4(-0.1..0.1_f64)) {
        let a = BodyDelta::from_wheel_distances(&ds, 1.25);
        let b = BodyDelta::from_seed_corner_vectors(&ds, 1.25);
        prop_assert!((a.dx_robot_m - b.dx_robot_m).abs() < 1e-15);
        prop_assert!((a.dy_robot_m - b.dy_robot_m).abs() < 1e-15);
        prop_assert!((a.dheading_rad - b.dheading_rad).abs() < 1e-15);
    }
}
