//! `fleet calibrate --sim`: the seed's experimental calibration, automated in simulation.
//!
//! 1. **Straight run:** drive forward a known distance, stop; the wheel scale is the ratio of
//!    the true distance to what the ticks say ([`drive::calibration::wheel_scale_from_straight`]).
//! 2. **Spin run:** with that scale, spin a known number of turns, stop; `K` is the true angle
//!    over the summed wheel distance ([`drive::calibration::heading_gain_from_spin`]).
//!
//! The "tape measure" and "protractor" are the simulator's ground truth. A real robot runs
//! the same two functions on its logged ticks and a measured distance and angle.

use drive::calibration::{CalibrationError, heading_gain_from_spin, wheel_scale_from_straight};
use drive::{DriveConfig, Pose2, WheelTicks};
use proto::{Frame, VelocityGoal};
use robot::CoreConfig;

use crate::config::{SimConfig, SimConfigError};
use crate::offline::OfflineRobot;

/// How long and how fast the calibration runs drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationPlan {
    /// Straight run length, m. Default 2.
    pub distance_m: f64,
    /// Straight run speed, m/s. Default 0.3.
    pub speed_m_per_s: f64,
    /// Spin run, whole turns. Default 5.
    pub turns: f64,
    /// Spin rate, rad/s. Default 1.5.
    pub omega_rad_per_s: f64,
    /// Loop period, s. Default 0.025.
    pub dt_s: f64,
}

impl Default for CalibrationPlan {
    fn default() -> Self {
        Self { distance_m: 2.0, speed_m_per_s: 0.3, turns: 5.0, omega_rad_per_s: 1.5, dt_s: 0.025 }
    }
}

/// One calibration run: what the encoders counted and what was measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunRecord {
    /// Summed tick deltas of wheels 0–3.
    pub total_ticks: [i64; 4],
    /// The measured reference: metres (straight) or radians (spin).
    pub reference: f64,
}

/// The outcome: configured against calibrated values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationReport {
    /// `K` the robot was configured with, rad/m.
    pub configured_heading_gain_per_m: f64,
    /// `K` found by the spin run, rad/m.
    pub calibrated_heading_gain_per_m: f64,
    /// Wheel scale the robot was configured with.
    pub configured_wheel_scale: f64,
    /// Wheel scale found by the straight run.
    pub calibrated_wheel_scale: f64,
    /// The straight run.
    pub straight: RunRecord,
    /// The spin run.
    pub spin: RunRecord,
}

/// Why calibration failed.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The simulator configuration is invalid.
    #[error(transparent)]
    Sim(#[from] SimConfigError),
    /// A run gave no usable ratio.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// The calibrated configuration is invalid.
    #[error(transparent)]
    Config(#[from] drive::ConfigError),
    /// The robot did not finish a run in time.
    #[error("the {run} run did not finish within {limit_s} s")]
    Timeout {
        /// Which run.
        run: &'static str,
        /// Time allowed, s.
        limit_s: f64,
    },
}

/// Runs both calibration runs on a simulated robot whose true hardware is `true_drive` (+
/// `sim`, e.g. with a wheel diameter error) while its loop is configured as `configured`.
pub fn calibrate_in_sim(
    configured: CoreConfig,
    true_drive: DriveConfig,
    sim: SimConfig,
    plan: CalibrationPlan,
) -> Result<CalibrationReport, CalibrateError> {
    let straight = run_until(configured, true_drive, sim, plan, Motion::Straight)?;
    let calibrated_wheel_scale =
        wheel_scale_from_straight(straight.total_ticks, straight.reference, &configured.drive)?;
    let rescaled = configured
        .drive
        .with_calibration(configured.drive.heading_gain_per_m(), calibrated_wheel_scale)?;
    let spin = run_until(configured, true_drive, sim, plan, Motion::Spin)?;
    let calibrated_heading_gain_per_m =
        heading_gain_from_spin(spin.total_ticks, spin.reference, &rescaled)?;
    Ok(CalibrationReport {
        configured_heading_gain_per_m: configured.drive.heading_gain_per_m(),
        calibrated_heading_gain_per_m,
        configured_wheel_scale: configured.drive.params().wheel_scale,
        calibrated_wheel_scale,
        straight,
        spin,
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Motion {
    Straight,
    Spin,
}

fn run_until(
    configured: CoreConfig,
    true_drive: DriveConfig,
    sim: SimConfig,
    plan: CalibrationPlan,
    motion: Motion,
) -> Result<RunRecord, CalibrateError> {
    let mut robot = OfflineRobot::new(configured, true_drive, sim, Pose2::default())?;
    let (run, target, limit_s) = match motion {
        Motion::Straight => {
            ("straight", plan.distance_m, 5.0 * plan.distance_m / plan.speed_m_per_s + 5.0)
        }
        Motion::Spin => {
            let angle = plan.turns * std::f64::consts::TAU;
            ("spin", angle, 5.0 * angle / plan.omega_rad_per_s + 5.0)
        }
    };
    let mut total_ticks = [0_i64; 4];
    let mut seq = 0;
    let mut stopping = false;
    while robot.now_s() < limit_s {
        let truth = robot.sim().truth_pose();
        let progress = match motion {
            Motion::Straight => truth.x_m.hypot(truth.y_m),
            Motion::Spin => truth.heading_rad,
        };
        // Brake early enough to stop near the target; the reference is what truth says.
        stopping |= progress >= target;
        let twist = robot.sim().truth_twist_robot();
        let moving =
            twist.vx_m_per_s.hypot(twist.vy_m_per_s) > 1e-4 || twist.omega_rad_per_s.abs() > 1e-4;
        if stopping && !moving {
            return Ok(RunRecord { total_ticks, reference: progress });
        }
        seq += 1;
        let (vy, omega) = match (motion, stopping) {
            (_, true) => (0.0, 0.0),
            (Motion::Straight, false) => (plan.speed_m_per_s, 0.0),
            (Motion::Spin, false) => (0.0, plan.omega_rad_per_s),
        };
        let goal = VelocityGoal {
            frame: Frame::Robot,
            vx_m_per_s: 0.0,
            vy_m_per_s: vy,
            omega_rad_per_s: omega,
            ttl_ms: 200,
            seq,
            sender: "calibrate".into(),
            stamp_ms: None,
            epoch: None,
        };
        // The plan's speeds are within every robot's limits; a rejection would stop the run
        // (and time it out), which the caller sees.
        let _ = robot.offer(&goal);
        let out = robot.step(plan.dt_s);
        add_ticks(&mut total_ticks, out.ticks);
    }
    Err(CalibrateError::Timeout { run, limit_s })
}

fn add_ticks(total: &mut [i64; 4], ticks: WheelTicks) {
    for (sum, delta) in total.iter_mut().zip(ticks) {
        *sum += i64::from(delta);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drive::DriveParams;

    #[test]
    fn recovers_a_deliberately_wrong_k_and_wheel_scale() {
        let wire =
            proto::RobotConfig { heading_gain_per_m: Some(1.0), ..proto::RobotConfig::default() };
        let configured =
            CoreConfig::from_robot_config(&wire, robot::drive_config(&wire).expect("valid"));
        // The true robot: nominal geometry (true K = 1 / (4 · 0.2) = 1.25), wheels 3 % large.
        let true_drive = DriveConfig::new(DriveParams::default()).expect("valid");
        let sim = SimConfig { wheel_diameter_error: [0.03; 4], seed: 5, ..SimConfig::default() };
        let report = calibrate_in_sim(configured, true_drive, sim, CalibrationPlan::default())
            .expect("calibrates");
        let k_error = (report.calibrated_heading_gain_per_m - 1.25).abs() / 1.25;
        let scale_error = (report.calibrated_wheel_scale - 1.03).abs() / 1.03;
        println!(
            "calibration: K {:.4} -> {:.4} (true 1.25, error {:.3} %), wheel scale {:.4} -> {:.4} (true 1.03, error {:.3} %)",
            report.configured_heading_gain_per_m,
            report.calibrated_heading_gain_per_m,
            k_error * 100.0,
            report.configured_wheel_scale,
            report.calibrated_wheel_scale,
            scale_error * 100.0
        );
        assert!(k_error < 0.01, "K {}", report.calibrated_heading_gain_per_m);
        assert!(scale_error < 0.01, "scale {}", report.calibrated_wheel_scale);
        assert!((report.straight.reference - 2.0).abs() < 0.2);
        assert!(report.spin.reference >= 5.0 * std::f64::consts::TAU);
    }
}
