//! Simulated robots in the test process: the real robot service (`robot::run`) over
//! `sim_agent::SimHardware`, in a tokio task, on its own client session or a shared one.
//!
//! [`spawn_sim_robot`] returns once the robot is ready, i.e. its liveliness token (declared
//! after its publishers, subscribers and queryable) is visible at the router, so goals sent
//! from then on reach it. [`RobotHandle::stop`] is the graceful path (cancel and join);
//! [`RobotHandle::kill`] aborts the task, as a crash would.

use std::time::Duration;

use anyhow::Context;
use drive::Pose2;
use proto::{RobotConfig, RobotId, RobotTopic, robot_key};
use robot::{RobotServiceConfig, RunReport, ServiceError};
use sim_agent::{SharedWorld, SimConfig, SimHardware, SimRobot};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use zenoh::Session;

use crate::net::{SESSION_TIMEOUT, TestNet};
use crate::wait::within;

/// Longest wait for a spawned robot to become ready.
pub const READY_TIMEOUT: Duration = Duration::from_secs(10);

/// Longest wait for a stopped robot's task to finish.
pub const STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// How a spawned robot reaches zenoh.
#[derive(Debug, Clone, Default)]
pub enum RobotSession {
    /// A client session of its own, closed when the robot stops (the default; like one
    /// robot process).
    #[default]
    Own,
    /// This session, shared with others (like `fleet sim`); the robot does not close it.
    Shared(Session),
}

/// Everything a simulated robot is spawned with.
#[derive(Debug, Clone)]
pub struct SimRobotOptions {
    /// Its id.
    pub id: RobotId,
    /// True and estimated start pose.
    pub start_pose: Pose2,
    /// Its configuration (also what the `config` queryable answers).
    pub robot: RobotConfig,
    /// The simulated physics.
    pub sim: SimConfig,
    /// Status period, s (the service clamps it to 0.05 ..= 0.5).
    pub status_period_s: f64,
    /// Own or shared session.
    pub session: RobotSession,
    /// The world the robot lives in, shared with other robots: `None` (the default) gives it
    /// a world of its own with no walls (`SimHardware`). A robot whose id already has a body
    /// in the world gets that body back, where it is now (a restart).
    pub world: Option<SharedWorld>,
    /// Publish the raw encoder deltas on `…/ticks` (off by default, as in the service).
    pub publish_ticks: bool,
    /// How far the robot's wall clock is from the host's, ms (a robot on another machine).
    pub wall_clock_offset_ms: i64,
}

impl SimRobotOptions {
    /// A default robot `id` at the origin, heading 0, default physics, 2 Hz status, own
    /// session. Errors if `id` is not a valid robot id.
    pub fn new(id: &str) -> anyhow::Result<SimRobotOptions> {
        Ok(SimRobotOptions {
            id: RobotId::new(id)?,
            start_pose: Pose2::default(),
            robot: RobotConfig::default(),
            sim: SimConfig::default(),
            status_period_s: 0.5,
            session: RobotSession::Own,
            world: None,
            publish_ticks: false,
            wall_clock_offset_ms: 0,
        })
    }
}

/// Spawns robot `id` at `start` with configuration `robot` on its own client session of
/// `net`, and waits until it is ready.
pub async fn spawn_sim_robot(
    net: &TestNet,
    id: &str,
    start: Pose2,
    robot: RobotConfig,
) -> anyhow::Result<RobotHandle> {
    let options = SimRobotOptions { start_pose: start, robot, ..SimRobotOptions::new(id)? };
    spawn_sim_robot_with(net, options).await
}

/// Spawns a robot as `options` say and waits until it is ready. A robot whose service
/// fails at start (an invalid configuration) is an error naming the service's error.
pub async fn spawn_sim_robot_with(
    net: &TestNet,
    options: SimRobotOptions,
) -> anyhow::Result<RobotHandle> {
    let drive = robot::drive_config(&options.robot).context("the robot configuration")?;
    let (session, owns_session) = match options.session {
        RobotSession::Own => (net.client().await?, true),
        RobotSession::Shared(session) => (session, false),
    };
    let mut service = RobotServiceConfig {
        robot: options.robot.clone(),
        start_pose: options.start_pose,
        status_period_s: options.status_period_s,
        publish_ticks: options.publish_ticks,
        wall_clock_offset_ms: options.wall_clock_offset_ms,
        ..RobotServiceConfig::new(options.id.clone())
    };
    let shutdown = CancellationToken::new();
    let task = match &options.world {
        None => {
            let hardware = SimHardware::new(drive, options.sim, options.start_pose)?;
            tokio::spawn(robot::run(service, session.clone(), hardware, shutdown.clone()))
        }
        Some(world) => {
            let hardware = match world.attach(&options.id) {
                Some((hardware, here)) => {
                    service.start_pose = here;
                    hardware
                }
                None => {
                    let body = SimRobot::new(drive, options.sim, options.start_pose)?;
                    world.add_robot(options.id.clone(), body, options.robot.footprint_radius_m)?
                }
            };
            tokio::spawn(robot::run(service, session.clone(), hardware, shutdown.clone()))
        }
    };
    let mut handle =
        RobotHandle { id: options.id, shutdown, task: Some(task), session, owns_session };
    handle.wait_ready(net.router()).await?;
    Ok(handle)
}

/// A running simulated robot. Dropping it cancels the robot (without waiting).
pub struct RobotHandle {
    id: RobotId,
    shutdown: CancellationToken,
    task: Option<JoinHandle<Result<RunReport, ServiceError>>>,
    session: Session,
    owns_session: bool,
}

impl RobotHandle {
    /// A robot service already spawned as `task` on its own `session` (closed when the
    /// robot stops), once it is ready. Used for robots on other hardware than the
    /// simulator's (e.g. [`crate::serial::spawn_serial_robot`]).
    pub async fn ready(
        net: &TestNet,
        id: &str,
        session: Session,
        shutdown: CancellationToken,
        task: JoinHandle<Result<RunReport, ServiceError>>,
    ) -> anyhow::Result<RobotHandle> {
        let mut handle = RobotHandle {
            id: RobotId::new(id)?,
            shutdown,
            task: Some(task),
            session,
            owns_session: true,
        };
        handle.wait_ready(net.router()).await?;
        Ok(handle)
    }

    /// The robot's id.
    pub fn id(&self) -> &RobotId {
        &self.id
    }

    /// The robot's key for `topic`, e.g. `fleet/v1/robots/r1/pose`.
    pub fn key(&self, topic: RobotTopic) -> String {
        robot_key(&self.id, topic)
    }

    /// The session the robot runs on.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// `true` while the robot's task has not finished.
    pub fn is_running(&self) -> bool {
        self.task.as_ref().is_some_and(|task| !task.is_finished())
    }

    /// Graceful stop: cancels the robot, waits for `robot::run` to return (motors written 0,
    /// entities undeclared), closes its own session, and returns its report.
    pub async fn stop(mut self) -> anyhow::Result<RunReport> {
        self.shutdown.cancel();
        let task = self.task.take().context("the robot task was already joined")?;
        let joined = within(STOP_TIMEOUT, format!("robot {} stopping", self.id), task).await?;
        let report = joined
            .with_context(|| format!("robot {} task", self.id))?
            .with_context(|| format!("robot {} service", self.id))?;
        self.close_own_session().await?;
        Ok(report)
    }

    /// Crash: aborts the robot's task mid-loop (no final motor write, no report; its zenoh
    /// entities go when the dropped future drops them), then closes its own session.
    pub async fn kill(mut self) -> anyhow::Result<()> {
        let task = self.task.take().context("the robot task was already joined")?;
        task.abort();
        match within(STOP_TIMEOUT, format!("robot {} aborting", self.id), task).await? {
            Err(error) if error.is_cancelled() => {}
            Err(error) => return Err(anyhow::anyhow!("robot {} task: {error}", self.id)),
            Ok(result) => {
                result.with_context(|| format!("robot {} ended before it was killed", self.id))?;
            }
        }
        self.close_own_session().await
    }

    async fn wait_ready(&mut self, router: &Session) -> anyhow::Result<()> {
        let alive_key = self.key(RobotTopic::Alive);
        let what = format!("robot {} becoming ready", self.id);
        let ready = async {
            loop {
                if self.task.as_ref().is_some_and(JoinHandle::is_finished) {
                    return self.early_exit().await;
                }
                let replies = router
                    .liveliness()
                    .get(&alive_key)
                    .timeout(Duration::from_millis(500))
                    .await
                    .map_err(|error| anyhow::anyhow!("liveliness get {alive_key}: {error}"))?;
                while let Ok(reply) = replies.recv_async().await {
                    if reply.result().is_ok() {
                        return Ok(());
                    }
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        };
        within(READY_TIMEOUT, what, ready).await?
    }

    async fn early_exit(&mut self) -> anyhow::Result<()> {
        let task = self.task.take().context("the robot task was already joined")?;
        let outcome = task.await.with_context(|| format!("robot {} task", self.id))?;
        match outcome {
            Ok(report) => {
                Err(anyhow::anyhow!("robot {} stopped before ready: {report:?}", self.id))
            }
            Err(error) => {
                Err(anyhow::Error::new(error).context(format!("robot {} failed to start", self.id)))
            }
        }
    }

    async fn close_own_session(&self) -> anyhow::Result<()> {
        if !self.owns_session || self.session.is_closed() {
            return Ok(());
        }
        within(
            SESSION_TIMEOUT,
            format!("closing robot {}'s session", self.id),
            self.session.close(),
        )
        .await?
        .map_err(|error| anyhow::anyhow!("closing robot {}'s session: {error}", self.id))
    }
}

impl Drop for RobotHandle {
    fn drop(&mut self) {
        self.shutdown.cancel();
    }
}
