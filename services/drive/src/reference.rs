//! Reference courses with analytic ground truth, for tests and benchmarks.
//!
//! Each course yields the *ideal* per-loop wheel distances (no quantization, no slip) of a
//! motion whose true pose is known in closed form, so integrators can be scored exactly.

use crate::geometry::{Pose2, WheelDistances, wheel_distances_for_body_motion};

/// The accuracy course (ARCHITECTURE.md, "Conventions" → "The accuracy course"): straight
/// across the floor along +X at `speed_m_per_s` while spinning at `omega_rad_per_s`, from the
/// origin at heading 0, for `distance_m`, sampled every `loop_period_s`. Returns the per-loop
/// wheel distances and the true end pose.
pub fn translate_while_spinning(
    distance_m: f64,
    speed_m_per_s: f64,
    omega_rad_per_s: f64,
    loop_period_s: f64,
    center_to_wheel_m: f64,
) -> (Vec<WheelDistances>, Pose2) {
    let n_loops = (distance_m / speed_m_per_s / loop_period_s).round() as usize;
    let w = omega_rad_per_s;
    let loops = (0..n_loops)
        .map(|loop_idx| {
            let t0 = loop_idx as f64 * loop_period_s;
            let t1 = t0 + loop_period_s;
            // Robot-frame velocity is robot_from_floor(ωt)·(v, 0) = (v cos ωt, −v sin ωt);
            // its integral over the loop is the robot-frame "distance" each wheel projects.
            let (ix, iy) = if w == 0.0 {
                (speed_m_per_s * loop_period_s, 0.0)
            } else {
                (
                    speed_m_per_s * ((w * t1).sin() - (w * t0).sin()) / w,
                    speed_m_per_s * ((w * t1).cos() - (w * t0).cos()) / w,
                )
            };
            wheel_distances_for_body_motion(ix, iy, w * loop_period_s, center_to_wheel_m)
        })
        .collect();
    let duration_s = n_loops as f64 * loop_period_s;
    let truth = Pose2::new(speed_m_per_s * duration_s, 0.0, w * duration_s);
    (loops, truth)
}

/// Final position error of `integrator` on the accuracy course (ARCHITECTURE.md,
/// "Conventions" → "The accuracy course": R_m = 0.2, T = 25 ms, 8 m at 0.8 m/s spinning at
/// 2 rad/s, ideal encoders), metres.
pub fn kinematics_accuracy_course_error_m(integrator: crate::Integrator) -> f64 {
    let params =
        crate::DriveParams { center_to_wheel_m: 0.2, loop_period_s: 0.025, ..Default::default() };
    let config = match crate::DriveConfig::new(params) {
        Ok(config) => config,
        Err(error) => unreachable!("reference params are valid: {error}"),
    };
    let (loops, truth) = translate_while_spinning(8.0, 0.8, 2.0, 0.025, 0.2);
    let mut odometry = crate::Odometry::new(config, integrator, Pose2::default());
    for ds in &loops {
        odometry.update_distances(*ds, 0.025);
    }
    let end = odometry.pose();
    (end.x_m - truth.x_m).hypot(end.y_m - truth.y_m)
}
