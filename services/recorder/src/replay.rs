//! Offline odometry from a recording: re-runs one robot's odometry from its recorded
//! [`Ticks`] with `drive`'s [`Odometry`], with the recorded configuration or another one
//! (to re-calibrate K and the wheel scale from a real run).
//!
//! The robot's pose with `seq = n` is its odometry after the deltas `1 ..= n` from its start
//! pose, which is not on the wire; so the replay starts from a recorded pose instead: the
//! first pose `p` whose next loop's ticks (`seq = p.seq + 1`) were recorded, and applies the
//! ticks from there with the loop time each recorded. With the robot's own parameters and
//! integrator (the robot service runs the exact one) every replayed pose is the live one
//! (to rounding: the file holds the JSON numbers, which round-trip `f64` exactly). A missing
//! tick (a dropped sample) cannot be replayed: the replay starts again from the recorded pose
//! just before the next tick, and counts the gap.

use std::collections::BTreeMap;
use std::path::Path;

use drive::{Integrator, Odometry, OdometryStep, Pose2};
use proto::{Pose, RobotConfig, RobotId, RobotStatus, RobotTopic, Ticks, robot_key};

use crate::file::{FileError, ReadEnd, read_messages};

/// Why a replay could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The file could not be read.
    #[error(transparent)]
    File(#[from] FileError),
    /// Nothing to replay.
    #[error("{0}")]
    NoData(String),
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] robot::RobotConfigError),
}

/// One robot's recorded odometry inputs and outputs.
#[derive(Debug, Clone, Default)]
pub struct RecordedRun {
    /// Ticks by loop number.
    pub ticks: BTreeMap<u64, Ticks>,
    /// Live odometry poses by loop number.
    pub poses: BTreeMap<u64, Pose>,
    /// Ground-truth poses by loop number (simulated robots).
    pub truths: BTreeMap<u64, Pose>,
    /// The configuration of the robot's first recorded status.
    pub config: Option<RobotConfig>,
    /// Recorded messages of the robot that did not decode.
    pub undecodable: u64,
    /// Where a damaged or unfinished file stopped being readable.
    pub damaged: Option<String>,
}

/// Reads robot `id`'s ticks, poses, truths and configuration from `path`.
pub fn load_run(path: &Path, id: &RobotId) -> Result<RecordedRun, ReplayError> {
    let [ticks_key, pose_key, truth_key, status_key] =
        [RobotTopic::Ticks, RobotTopic::Pose, RobotTopic::Truth, RobotTopic::Status]
            .map(|topic| robot_key(id, topic));
    let mut run = RecordedRun::default();
    let end = read_messages(path, |message| {
        let data = &message.data;
        let ok = if message.topic == ticks_key {
            proto::decode::<Ticks>(data).map(|ticks| run.ticks.insert(ticks.seq, ticks)).is_ok()
        } else if message.topic == pose_key {
            proto::decode::<Pose>(data).map(|pose| run.poses.insert(pose.seq, pose)).is_ok()
        } else if message.topic == truth_key {
            proto::decode::<Pose>(data).map(|pose| run.truths.insert(pose.seq, pose)).is_ok()
        } else if message.topic == status_key {
            proto::decode::<RobotStatus>(data)
                .map(|status| {
                    run.config.get_or_insert(status.config);
                })
                .is_ok()
        } else {
            true
        };
        run.undecodable += u64::from(!ok);
        true
    })?;
    if let ReadEnd::Damaged(reason) = end {
        run.damaged = Some(reason);
    }
    Ok(run)
}

/// One replayed loop.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayedStep {
    /// Loop number.
    pub seq: u64,
    /// The replayed odometry step.
    pub step: OdometryStep,
    /// The live odometry pose of the same loop, if recorded.
    pub live: Option<Pose>,
    /// The ground truth of the same loop, if recorded.
    pub truth: Option<Pose>,
}

/// A replay's result.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Replay {
    /// Every replayed loop, in order.
    pub steps: Vec<ReplayedStep>,
    /// The loop whose recorded pose the replay started from.
    pub anchor_seq: u64,
    /// Missing ticks the replay had to start again after.
    pub gaps: u64,
    /// Largest position difference from the live odometry, m.
    pub max_position_diff_m: f64,
    /// Largest heading difference from the live odometry, rad.
    pub max_heading_diff_rad: f64,
    /// Largest velocity difference from the live odometry (any component, floor and robot
    /// frames), m/s or rad/s.
    pub max_velocity_diff: f64,
    /// Loops compared with a live pose.
    pub compared: u64,
}

impl Replay {
    /// Position and heading error of the last replayed loop against the ground truth of the
    /// same loop, if it was recorded: `(m, rad)`.
    pub fn final_truth_error(&self) -> Option<(f64, f64)> {
        let last = self.steps.iter().rev().find(|step| step.truth.is_some())?;
        let truth = last.truth.as_ref()?;
        let pose = last.step.pose;
        Some((
            (pose.x_m - truth.x_m).hypot(pose.y_m - truth.y_m),
            pose.heading_rad - truth.heading_rad,
        ))
    }
}

/// Re-runs `run`'s odometry with `config` and `integrator`.
pub fn replay(
    run: &RecordedRun,
    config: &RobotConfig,
    integrator: Integrator,
) -> Result<Replay, ReplayError> {
    let drive = robot::drive_config(config)?;
    let anchor = |seq: u64| {
        run.poses
            .get(&seq.checked_sub(1)?)
            .map(|pose| Pose2::new(pose.x_m, pose.y_m, pose.heading_rad))
    };
    let first = run.ticks.keys().copied().find(|seq| anchor(*seq).is_some()).ok_or_else(|| {
        ReplayError::NoData(format!(
            "no recorded tick follows a recorded pose ({} ticks, {} poses): was the robot \
                 run with --publish-ticks while recording?",
            run.ticks.len(),
            run.poses.len()
        ))
    })?;
    let mut odometry = Odometry::new(drive, integrator, anchor(first).unwrap_or_default());
    let mut result = Replay { anchor_seq: first - 1, ..Replay::default() };
    let mut previous = first - 1;
    for (seq, ticks) in run.ticks.range(first..) {
        if *seq != previous + 1 {
            let Some(pose) = anchor(*seq) else { continue };
            result.gaps += 1;
            odometry.reset(pose);
        }
        previous = *seq;
        let step = odometry.update(ticks.deltas(), ticks.dt_s);
        let live = run.poses.get(seq).cloned();
        if let Some(live) = &live {
            result.compared += 1;
            let position = (step.pose.x_m - live.x_m).hypot(step.pose.y_m - live.y_m);
            let heading = (step.pose.heading_rad - live.heading_rad).abs();
            let velocity = [
                step.velocity_floor.vx_m_per_s - live.vx_m_per_s,
                step.velocity_floor.vy_m_per_s - live.vy_m_per_s,
                step.velocity_floor.omega_rad_per_s - live.omega_rad_per_s,
                step.velocity_robot.vx_m_per_s - live.vx_robot_m_per_s,
                step.velocity_robot.vy_m_per_s - live.vy_robot_m_per_s,
            ]
            .into_iter()
            .fold(0.0_f64, |max, diff| max.max(diff.abs()));
            result.max_position_diff_m = result.max_position_diff_m.max(position);
            result.max_heading_diff_rad = result.max_heading_diff_rad.max(heading);
            result.max_velocity_diff = result.max_velocity_diff.max(velocity);
        }
        result.steps.push(ReplayedStep {
            seq: *seq,
            step,
            live,
            truth: run.truths.get(seq).cloned(),
        });
    }
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ticks(seq: u64, d: [i32; 4]) -> Ticks {
        let id = RobotId::new("r0").expect("id");
        Ticks {
            robot_id: id,
            seq,
            stamp_ms: 0,
            dt_s: 0.025,
            d0: d[0],
            d1: d[1],
            d2: d[2],
            d3: d[3],
            device_time_us: None,
        }
    }

    fn pose_at(seq: u64, pose: Pose2) -> Pose {
        let mut message: Pose = proto::decode(Pose::EXAMPLE_JSON.as_bytes()).expect("example");
        message.seq = seq;
        (message.x_m, message.y_m, message.heading_rad) = (pose.x_m, pose.y_m, pose.heading_rad);
        message
    }

    #[test]
    fn the_replay_starts_at_a_recorded_pose_and_restarts_after_a_gap() {
        let config = RobotConfig::default();
        let drive = robot::drive_config(&config).expect("valid");
        let mut live = Odometry::new(drive, Integrator::Exact, Pose2::new(1.0, 1.0, 0.3));
        let mut run = RecordedRun::default();
        for seq in 1..=20_u64 {
            let d = [10, -9, -10, 11].map(|t| t + seq as i32 % 3);
            let step = live.update(d, 0.025);
            run.poses.insert(seq, pose_at(seq, step.pose));
            if seq != 12 {
                run.ticks.insert(seq, ticks(seq, d));
            }
        }
        let replayed = replay(&run, &config, Integrator::Exact).expect("replays");
        assert_eq!(replayed.anchor_seq, 1, "seq 1's ticks have no earlier pose to start from");
        assert_eq!(replayed.gaps, 1);
        assert_eq!(replayed.steps.len(), 18);
        assert_eq!(replayed.compared, 18);
        assert!(replayed.max_position_diff_m < 1e-12, "{replayed:?}");
        assert!(replayed.max_heading_diff_rad < 1e-12, "{replayed:?}");

        let other_k = RobotConfig { heading_gain_per_m: Some(1.5), ..config };
        let recalibrated = replay(&run, &other_k, Integrator::Exact).expect("replays");
        assert!(recalibrated.max_heading_diff_rad > 1e-6, "another K changes the headings");
    }

    #[test]
    fn no_ticks_is_a_clear_error() {
        let run = RecordedRun::default();
        match replay(&run, &RobotConfig::default(), Integrator::Exact) {
            Err(ReplayError::NoData(message)) => assert!(message.contains("--publish-ticks")),
            other => panic!("expected no data, got {other:?}"),
        }
    }
}
