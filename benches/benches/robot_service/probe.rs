//! The bench's eyes on the network: [`FleetProbe`] counts poses per robot and keeps each
//! robot's latest status counters, from non-blocking zenoh callbacks on the bench's router.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard};

use proto::{Pose, RobotStatus, RobotTopic, parse_robot_key, robot_wildcard};
use zenoh::Session;
use zenoh::pubsub::Subscriber;

/// The robot loop period, ms.
pub const LOOP_PERIOD_MS: u64 = 25;

/// One pose in this many is decoded to sample its robot's loop phase.
const PHASE_SAMPLE_EVERY: u64 = 40;

/// One robot's counters, as last reported in its status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StatusCounters {
    /// Loops run.
    pub loops: u64,
    /// Late or skipped loop ticks.
    pub late_ticks: u64,
}

/// Everything the probe has seen, by robot id.
#[derive(Debug, Clone, Default)]
pub struct ProbeSnapshot {
    /// Poses received per robot.
    pub poses: HashMap<String, u64>,
    /// Per robot, the phase of its loop within the 25 ms period: the last sampled pose's
    /// `stamp_ms` modulo 25 (one pose in 40 is decoded for it).
    pub loop_phase_ms: HashMap<String, u64>,
    /// Latest status counters per robot.
    pub status: HashMap<String, StatusCounters>,
    /// Status payloads that did not decode.
    pub bad_status: u64,
}

/// Subscribes to every robot's pose and status. Poses are only counted (no decode: the
/// probe shares the machine with what it measures); statuses are decoded for the counters.
pub struct FleetProbe {
    state: Arc<Mutex<ProbeSnapshot>>,
    _poses: Subscriber<()>,
    _status: Subscriber<()>,
}

impl FleetProbe {
    /// Declares the two subscribers on `session`.
    pub async fn start(session: &Session) -> anyhow::Result<FleetProbe> {
        let state = Arc::new(Mutex::new(ProbeSnapshot::default()));
        let pose_sink = state.clone();
        let poses = session
            .declare_subscriber(robot_wildcard(RobotTopic::Pose))
            .callback(move |sample| {
                let Ok((robot_id, _)) = parse_robot_key(sample.key_expr().as_str()) else { return };
                let mut state = lock(&pose_sink);
                let count = match state.poses.get_mut(robot_id.as_str()) {
                    Some(count) => {
                        *count += 1;
                        *count
                    }
                    None => {
                        state.poses.insert(robot_id.as_str().to_owned(), 1);
                        1
                    }
                };
                if count % PHASE_SAMPLE_EVERY == 1 {
                    drop(state);
                    let Ok(pose) = proto::decode::<Pose>(&sample.payload().to_bytes()) else {
                        return;
                    };
                    let phase_ms = pose.stamp_ms % LOOP_PERIOD_MS;
                    lock(&pose_sink).loop_phase_ms.insert(robot_id.as_str().to_owned(), phase_ms);
                }
            })
            .await
            .map_err(|error| anyhow::anyhow!("pose subscriber: {error}"))?;
        let status_sink = state.clone();
        let status = session
            .declare_subscriber(robot_wildcard(RobotTopic::Status))
            .callback(move |sample| {
                let decoded = proto::decode::<RobotStatus>(&sample.payload().to_bytes());
                let mut state = lock(&status_sink);
                match decoded {
                    Ok(status) => {
                        let counters =
                            StatusCounters { loops: status.loops, late_ticks: status.late_ticks };
                        state.status.insert(status.robot_id.as_str().to_owned(), counters);
                    }
                    Err(_) => state.bad_status += 1,
                }
            })
            .await
            .map_err(|error| anyhow::anyhow!("status subscriber: {error}"))?;
        Ok(FleetProbe { state, _poses: poses, _status: status })
    }

    /// A copy of what was seen so far.
    pub fn snapshot(&self) -> ProbeSnapshot {
        lock(&self.state).clone()
    }

    /// Robots that have reported a status.
    pub fn robots_reporting(&self) -> usize {
        lock(&self.state).status.len()
    }
}

fn lock(state: &Mutex<ProbeSnapshot>) -> MutexGuard<'_, ProbeSnapshot> {
    state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// What happened between two snapshots `before` → `after` over `window_s` seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowFigures {
    /// Robots that reported a status in both snapshots.
    pub robots_reporting: usize,
    /// Mean pose rate per robot, Hz (all robots that published in `after`).
    pub mean_pose_hz: f64,
    /// Slowest robot's pose rate, Hz.
    pub min_pose_hz: f64,
    /// Loop ticks run in the window (sum over robots, from status counters).
    pub loops: u64,
    /// Late ticks in the window (sum over robots).
    pub late_ticks: u64,
}

impl WindowFigures {
    /// Compares two snapshots taken `window_s` apart, for a fleet of `n_robots`.
    pub fn between(
        before: &ProbeSnapshot,
        after: &ProbeSnapshot,
        window_s: f64,
        n_robots: usize,
    ) -> Self {
        let mut total_poses = 0u64;
        let mut min_pose_hz = f64::INFINITY;
        for (robot, count) in &after.poses {
            let delta = count - before.poses.get(robot).copied().unwrap_or(0);
            total_poses += delta;
            min_pose_hz = min_pose_hz.min(delta as f64 / window_s);
        }
        if after.poses.len() < n_robots {
            min_pose_hz = 0.0; // a robot never heard from
        }
        let (mut loops, mut late_ticks, mut robots_reporting) = (0, 0, 0);
        for (robot, end) in &after.status {
            if let Some(start) = before.status.get(robot) {
                robots_reporting += 1;
                loops += end.loops.saturating_sub(start.loops);
                late_ticks += end.late_ticks.saturating_sub(start.late_ticks);
            }
        }
        WindowFigures {
            robots_reporting,
            mean_pose_hz: total_poses as f64 / window_s / n_robots.max(1) as f64,
            min_pose_hz: if min_pose_hz.is_finite() { min_pose_hz } else { 0.0 },
            loops,
            late_ticks,
        }
    }

    /// Late ticks as a fraction of the ticks due: those run plus those skipped (a late tick
    /// that skipped k periods counts k − 1, so ticks due ≈ loops + late ticks).
    pub fn late_fraction(&self) -> f64 {
        let due = self.loops + self.late_ticks;
        if due == 0 { 1.0 } else { self.late_ticks as f64 / due as f64 }
    }
}

/// How the robots' loop phases spread over the period: robot counts in five 5 ms bins of
/// `stamp_ms mod 25`. Even bins mean the loops interleave; one full bin means they all
/// tick at once and wait for each other.
pub fn phase_histogram(snapshot: &ProbeSnapshot) -> [usize; 5] {
    let mut bins = [0; 5];
    for phase_ms in snapshot.loop_phase_ms.values() {
        let bin = (*phase_ms * 5 / LOOP_PERIOD_MS).min(4) as usize;
        bins[bin] += 1;
    }
    bins
}
