//! A robot loop and its simulated hardware stepped together with an explicit `dt_s`, no
//! network and no clock: the same `robot::tick_with` the zenoh service runs, for tests,
//! calibration and benchmarks.

use drive::{DriveConfig, Pose2, SlewLimiter};
use proto::VelocityGoal;
use robot::{CoreConfig, GoalRejection, RobotCore, TickOutput, tick_with};

use crate::config::{SimConfig, SimConfigError};
use crate::hardware::SimHardware;
use crate::physics::SimRobot;

/// One robot loop over one simulated robot.
#[derive(Debug, Clone)]
pub struct OfflineRobot {
    /// The robot loop's core (its odometry is the estimate).
    pub core: RobotCore,
    /// The simulated hardware (its physics is the truth).
    pub hardware: SimHardware,
    now_s: f64,
}

impl OfflineRobot {
    /// A robot whose loop believes `configured` while the physics runs on `true_drive` and
    /// `sim` (they differ when studying calibration errors). Both start at `start`.
    pub fn new(
        core_config: CoreConfig,
        true_drive: DriveConfig,
        sim: SimConfig,
        start: Pose2,
    ) -> Result<Self, SimConfigError> {
        Ok(Self {
            core: RobotCore::new(core_config, start),
            hardware: SimHardware::new(true_drive, sim, start)?,
            now_s: 0.0,
        })
    }

    /// As [`OfflineRobot::new`] with a custom slew limiter (e.g. disabled).
    pub fn with_slew(mut self, slew: SlewLimiter) -> Self {
        self.core = RobotCore::with_slew(*self.core.config(), self.core.pose(), slew);
        self
    }

    /// Offers a goal as if it had just arrived.
    pub fn offer(&mut self, goal: &VelocityGoal) -> Result<(), GoalRejection> {
        self.core.offer_goal(goal, self.now_s)
    }

    /// One loop of `dt_s`.
    pub fn step(&mut self, dt_s: f64) -> TickOutput {
        self.now_s += dt_s;
        tick_with(&mut self.core, &mut self.hardware, self.now_s, dt_s)
    }

    /// The simulated robot (truth).
    pub fn sim(&self) -> &SimRobot {
        self.hardware.sim()
    }

    /// Loop time so far, s.
    pub fn now_s(&self) -> f64 {
        self.now_s
    }

    /// Distance between the odometry estimate and the truth, m.
    pub fn position_error_m(&self) -> f64 {
        let estimate = self.core.pose();
        let truth = self.sim().truth_pose();
        (estimate.x_m - truth.x_m).hypot(estimate.y_m - truth.y_m)
    }
}
