//! Talking to robots: one-shot goals, e-stops and raw payloads, and [`GoalStream`], a
//! background task that keeps a robot's watchdog fed like a teleop client would.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{EstopCommand, FLEET_ESTOP_KEY, Frame, RobotId, RobotTopic, VelocityGoal, robot_key};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::bytes::ZBytes;

use crate::wait::{POLL_INTERVAL, within};

/// `sender` of every goal and e-stop the harness sends.
pub const TEST_SENDER: &str = "test";

/// Goal period of a [`GoalStream`] in the scenarios: 40 ms, between the 25 ms robot loop and
/// the 100 ms default watchdog timeout, like a 25 Hz teleop client.
pub const GOAL_PERIOD: Duration = Duration::from_millis(40);

/// Longest wait for a [`GoalStream`] task to finish once stopped.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// A floor-frame goal from [`TEST_SENDER`]: ttl 200 ms, seq 1, no stamp.
pub fn floor_goal(vx_m_per_s: f64, vy_m_per_s: f64, omega_rad_per_s: f64) -> VelocityGoal {
    VelocityGoal {
        frame: Frame::Floor,
        vx_m_per_s,
        vy_m_per_s,
        omega_rad_per_s,
        ttl_ms: 200,
        seq: 1,
        sender: TEST_SENDER.to_owned(),
        stamp_ms: None,
        epoch: None,
    }
}

/// A robot-frame goal (`+y` = the robot's front) from [`TEST_SENDER`]: ttl 200 ms, seq 1.
pub fn robot_goal(vx_m_per_s: f64, vy_m_per_s: f64, omega_rad_per_s: f64) -> VelocityGoal {
    VelocityGoal { frame: Frame::Robot, ..floor_goal(vx_m_per_s, vy_m_per_s, omega_rad_per_s) }
}

/// Publishes `payload` on `key` as is (well-formed or not).
pub async fn send_raw(
    session: &Session,
    key: &str,
    payload: impl Into<ZBytes>,
) -> anyhow::Result<()> {
    session
        .put(key, payload)
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))
        .with_context(|| format!("publishing on {key}"))
}

/// Publishes one velocity goal on robot `id`'s `cmd_vel`.
pub async fn send_goal(session: &Session, id: &RobotId, goal: &VelocityGoal) -> anyhow::Result<()> {
    send_raw(session, &robot_key(id, RobotTopic::CmdVel), proto::encode(goal)?).await
}

/// Which e-stop a command goes to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum EstopTarget {
    /// Every robot: [`FLEET_ESTOP_KEY`].
    Fleet,
    /// One robot: its `…/estop` key.
    Robot(RobotId),
}

impl EstopTarget {
    /// The key the command is published on.
    pub fn key(&self) -> String {
        match self {
            EstopTarget::Fleet => FLEET_ESTOP_KEY.to_owned(),
            EstopTarget::Robot(id) => robot_key(id, RobotTopic::Estop),
        }
    }
}

/// Engages (`true`) or releases (`false`) the e-stop of `target`, from [`TEST_SENDER`].
pub async fn send_estop(
    session: &Session,
    target: &EstopTarget,
    engaged: bool,
) -> anyhow::Result<()> {
    let command = EstopCommand {
        engaged,
        sender: TEST_SENDER.to_owned(),
        reason: Some(if engaged { "test engages" } else { "test releases" }.to_owned()),
        epoch: None,
    };
    send_raw(session, &target.key(), proto::encode(&command)?).await
}

/// Waits until a publication of `session` on `key` would reach at least one subscriber
/// (zenoh's matching status), for at most `timeout`. Call it before a one-shot
/// [`send_raw`] that must not be lost to a declaration still in flight.
pub async fn wait_for_subscribers(
    session: &Session,
    key: &str,
    timeout: Duration,
) -> anyhow::Result<()> {
    let publisher = session
        .declare_publisher(key.to_owned())
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))
        .with_context(|| format!("declaring a publisher on {key}"))?;
    let matched = async {
        loop {
            match publisher.matching_status().await {
                Ok(status) if status.matching() => return Ok(()),
                Ok(_) => tokio::time::sleep(POLL_INTERVAL).await,
                Err(error) => return Err(anyhow::anyhow!("matching status of {key}: {error}")),
            }
        }
    };
    within(timeout, format!("no subscriber matched {key}"), matched).await?
}

/// What a stopped [`GoalStream`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GoalStreamReport {
    /// Goals published.
    pub sent: u64,
    /// Publications that failed.
    pub failed: u64,
    /// The seq a follow-up stream from the same sender must start at (one past the last).
    pub next_seq: u64,
    /// When the last goal was published, if any.
    pub last_sent_at: Option<Instant>,
    /// The wall clock (ms since the Unix epoch, as `robot::wall_clock_ms`) of the last goal.
    pub last_sent_wall_ms: Option<u64>,
}

/// A background task publishing a goal every `period` with a rising `seq`, until stopped
/// (or dropped, which cancels it).
pub struct GoalStream {
    shutdown: CancellationToken,
    task: Option<JoinHandle<()>>,
    progress: Arc<Mutex<GoalStreamReport>>,
}

impl GoalStream {
    /// Starts publishing `goal` to robot `id` now and every `period`; the first goal carries
    /// `goal.seq`, each next one seq + 1. Must be called inside a tokio runtime.
    pub fn start(
        session: Session,
        id: RobotId,
        goal: VelocityGoal,
        period: Duration,
    ) -> GoalStream {
        let shutdown = CancellationToken::new();
        let progress = Arc::new(Mutex::new(GoalStreamReport {
            sent: 0,
            failed: 0,
            next_seq: goal.seq,
            last_sent_at: None,
            last_sent_wall_ms: None,
        }));
        let task = tokio::spawn(stream_goals(
            session,
            id,
            goal,
            period,
            shutdown.clone(),
            progress.clone(),
        ));
        GoalStream { shutdown, task: Some(task), progress }
    }

    /// What the stream has done so far.
    pub fn progress(&self) -> GoalStreamReport {
        *self.progress.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Stops publishing and waits for the task; no goal is sent after this returns.
    pub async fn stop(mut self) -> anyhow::Result<GoalStreamReport> {
        self.shutdown.cancel();
        if let Some(task) = self.task.take() {
            within(STOP_TIMEOUT, "stopping a goal stream", task)
                .await?
                .context("the goal stream task failed")?;
        }
        Ok(self.progress())
    }
}

impl Drop for GoalStream {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}

async fn stream_goals(
    session: Session,
    id: RobotId,
    mut goal: VelocityGoal,
    period: Duration,
    shutdown: CancellationToken,
    progress: Arc<Mutex<GoalStreamReport>>,
) {
    let key = robot_key(&id, RobotTopic::CmdVel);
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => return,
            _ = interval.tick() => {}
        }
        // Stamped before the put: a robot cannot receive the goal before these times.
        let sent_at = Instant::now();
        let sent_wall_ms = robot::wall_clock_ms();
        let sent = match proto::encode(&goal) {
            Ok(payload) => session.put(&key, payload).await.is_ok(),
            Err(_) => false,
        };
        let mut report = progress.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if sent {
            report.sent += 1;
            report.last_sent_at = Some(sent_at);
            report.last_sent_wall_ms = Some(sent_wall_ms);
        } else {
            report.failed += 1;
        }
        goal.seq += 1;
        report.next_seq = goal.seq;
    }
}
