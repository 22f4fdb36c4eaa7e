//! [`SimHardware`]: the simulator behind the robot service's hardware boundary
//! (`robot::Hardware`), with the ground truth still reachable for tests and telemetry.

use drive::{DriveConfig, Pose2, WheelPowers};

use crate::config::{SimConfig, SimConfigError};
use crate::physics::SimRobot;

/// A [`SimRobot`] as `robot::Hardware`: `advance` steps the physics, `read_encoder_deltas`
/// reads and clears the encoders, `write_motor_powers` sets the powers for the next step.
#[derive(Debug, Clone)]
pub struct SimHardware {
    sim: SimRobot,
}

impl SimHardware {
    /// Simulated hardware at rest at `start`, or the error naming the invalid field of `sim`.
    pub fn new(drive: DriveConfig, sim: SimConfig, start: Pose2) -> Result<Self, SimConfigError> {
        SimRobot::new(drive, sim, start).map(|sim| Self { sim })
    }

    /// The simulated robot, for ground truth.
    pub fn sim(&self) -> &SimRobot {
        &self.sim
    }

    /// The simulated robot, mutably (e.g. to step it outside the robot loop).
    pub fn sim_mut(&mut self) -> &mut SimRobot {
        &mut self.sim
    }

    /// The simulated robot, consuming the wrapper.
    pub fn into_inner(self) -> SimRobot {
        self.sim
    }
}

impl From<SimRobot> for SimHardware {
    fn from(sim: SimRobot) -> Self {
        Self { sim }
    }
}

impl robot::Hardware for SimHardware {
    fn advance(&mut self, dt_s: f64) {
        self.sim.step(dt_s);
    }

    fn read_encoders(&mut self) -> Result<robot::EncoderReading, robot::HardwareFault> {
        Ok(robot::EncoderReading::ticks(self.sim.read_encoder_deltas()))
    }

    fn write_motor_powers(&mut self, powers: WheelPowers) -> Result<(), robot::HardwareFault> {
        self.sim.set_motor_powers(powers);
        Ok(())
    }

    fn ground_truth(&self) -> Option<robot::GroundTruth> {
        Some(ground_truth(&self.sim))
    }
}

/// The true pose and velocities of `sim`.
pub fn ground_truth(sim: &SimRobot) -> robot::GroundTruth {
    robot::GroundTruth {
        pose: sim.truth_pose(),
        velocity_floor: sim.truth_twist_floor(),
        velocity_robot: sim.truth_twist_robot(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use robot::Hardware;

    #[test]
    fn hardware_trait_drives_the_inner_robot() {
        let drive = DriveConfig::default();
        let mut hardware =
            SimHardware::new(drive, SimConfig::default(), Pose2::default()).expect("valid");
        hardware.write_motor_powers([40.0; 4]).expect("simulated motors");
        for _ in 0..40 {
            hardware.advance(0.025);
        }
        let ticks = hardware.read_encoders().expect("simulated encoders").ticks;
        assert!(ticks.iter().all(|t| *t > 100), "{ticks:?}");
        assert!(hardware.sim().truth_pose().heading_rad > 0.1);
        assert_eq!(hardware.read_encoders().expect("encoders").ticks, [0; 4], "read clears");
        assert!((hardware.sim().elapsed_s() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn new_reports_the_bad_field() {
        let sim = SimConfig { substep_s: -1.0, ..SimConfig::default() };
        let error = SimHardware::new(DriveConfig::default(), sim, Pose2::default())
            .expect_err("negative sub-step");
        assert!(error.to_string().contains("substep_s"), "{error}");
    }
}
