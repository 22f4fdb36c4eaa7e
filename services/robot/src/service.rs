//! The robot service's shell: the paced 25 ms loop around [`RobotCore`], on Zenoh.
//!
//! Zenoh callbacks only decode, stamp the receipt time and push into a small bounded inbox
//! (they never block zenoh's RX thread); the loop drains the inbox at each tick. Each tick:
//! advance the hardware (simulated physics), read the encoder deltas, [`RobotCore::tick`],
//! write the motor powers, then publish: the ground truth (where the hardware knows it) and the
//! status (at `status_period_s`, or at once when it changed) are queued first, then the raw
//! encoder deltas when ticks publishing is on, and the pose last, whose express flush usually
//! sends them all in one batch.
//!
//! Presence is the liveliness token `…/alive`; the configuration answers queries on
//! `…/config`. A robot refuses to start when its id's token already exists (another process
//! runs under that id: [`ServiceError::DuplicateId`]). Every pose and status carries the
//! run's random `incarnation`, so the coordinator can tell two processes under one id apart
//! without comparing clocks.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use drive::{Integrator, Pose2};
use proto::{
    EstopCommand, FLEET_ESTOP_KEY, Pose, RobotConfig, RobotId, RobotStatus, RobotTopic,
    VelocityGoal, robot_key,
};
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::qos::{CongestionControl, Priority};

use crate::core::{CoreConfig, EstopScope, RobotCore};
use crate::hardware::{Contact, Hardware, MotorsOffOnDrop, tick_with};
use crate::messages::{
    contact_event, odometry_pose, published_config, status_message, ticks_message, truth_pose,
};
use crate::pacer::{Pacer, Pacing};

/// Messages kept between ticks; beyond it the oldest are dropped (and counted as rejected).
pub const INBOX_CAPACITY: usize = 64;

/// How long the start-up check waits for the network to list its id's liveliness tokens.
pub const ID_CHECK_TIMEOUT: Duration = Duration::from_millis(500);

/// Pause before the start-up check asks again: a process under the same id that has just
/// stopped may still be withdrawing its token. Only a token seen both times refuses the start.
pub const ID_CHECK_RETRY: Duration = Duration::from_millis(300);

/// What a robot service needs to run.
#[derive(Debug, Clone)]
pub struct RobotServiceConfig {
    /// The robot's id (its key space).
    pub robot_id: RobotId,
    /// Its configuration (validated again here).
    pub robot: RobotConfig,
    /// Initial pose of the odometry.
    pub start_pose: Pose2,
    /// Odometry integrator.
    pub integrator: Integrator,
    /// Status period, s (≥ 2 Hz: 0.5 s by default).
    pub status_period_s: f64,
    /// Publish the pose as a zenoh `express` message (default): each goes out at once,
    /// the lowest latency. A process hosting hundreds of robots on one session turns it off
    /// so zenoh batches their samples instead of waking its TX thread per message.
    pub express: bool,
    /// What wakes the loop: the runtime's timer wheel (default, for many robots per
    /// process) or a kernel timer of its own (one robot per process).
    pub pacing: Pacing,
    /// Publish each loop's raw encoder deltas on `…/ticks` (for recording and offline
    /// odometry); off by default. When off, the loop does not even build the message.
    pub publish_ticks: bool,
    /// How far this robot's wall clock is from the host's, ms: the `stamp_ms` of what it
    /// publishes is shifted by it. 0 for a real robot; a simulated one sets it to stand for a
    /// robot on another machine whose clock is off (nothing compares the two clocks).
    pub wall_clock_offset_ms: i64,
    /// Whether `run` checks that no other process runs under the id before it declares
    /// anything ([`IdCheck::AtStart`], the default). A process hosting many robots checks
    /// every id first ([`ids_in_use`]), so that none is declared when one is taken, and runs
    /// them with [`IdCheck::Done`].
    pub id_check: IdCheck,
}

/// Who checks that a robot's id is free on the network (see [`RobotServiceConfig::id_check`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IdCheck {
    /// `run` checks it before it declares anything.
    #[default]
    AtStart,
    /// The caller checked it already ([`ids_in_use`]).
    Done,
}

impl RobotServiceConfig {
    /// Defaults for `robot_id`: default robot, at the origin, exact integrator, 2 Hz status.
    pub fn new(robot_id: RobotId) -> Self {
        Self {
            robot_id,
            robot: RobotConfig::default(),
            start_pose: Pose2::default(),
            integrator: Integrator::Exact,
            status_period_s: 0.5,
            express: true,
            pacing: Pacing::Runtime,
            publish_ticks: false,
            wall_clock_offset_ms: 0,
            id_check: IdCheck::AtStart,
        }
    }
}

/// Why the service stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] crate::config::RobotConfigError),
    /// A zenoh declaration or publication failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// A payload could not be encoded.
    #[error(transparent)]
    Encode(#[from] proto::ProtoError),
    /// The loop's clock could not be started or read.
    #[error("loop clock: {0}")]
    Clock(#[source] std::io::Error),
    /// Another robot process already runs under this id (its liveliness token exists).
    #[error(
        "robot id `{0}` is already in use: its liveliness token exists on the network; stop the other process or pick another --id"
    )]
    DuplicateId(RobotId),
}

fn zenoh_error(error: impl std::fmt::Display) -> ServiceError {
    ServiceError::Zenoh(error.to_string())
}

/// What a finished run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunReport {
    /// Counters at the end.
    pub counters: crate::core::Counters,
}

/// Something that arrived between ticks.
enum Inbound {
    Goal { payload: Result<VelocityGoal, proto::ProtoError>, received: Instant },
    Estop { scope: EstopScope, payload: Result<EstopCommand, proto::ProtoError> },
    SetPose { payload: Result<proto::SetPose, proto::ProtoError> },
    Leader { payload: Result<proto::LeaderNotice, proto::ProtoError> },
}

#[derive(Default)]
struct Inbox {
    messages: VecDeque<Inbound>,
    dropped: u64,
}

type SharedInbox = Arc<Mutex<Inbox>>;

fn push(inbox: &SharedInbox, message: Inbound) {
    // A poisoned lock only means another callback panicked mid-push; the queue is still usable.
    let mut inbox = inbox.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if inbox.messages.len() >= INBOX_CAPACITY {
        inbox.messages.pop_front();
        inbox.dropped += 1;
    }
    inbox.messages.push_back(message);
}

/// Wall clock in ms since the Unix epoch (0 if the clock is before 1970).
pub fn wall_clock_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// Runs one robot until `shutdown` is cancelled, then stops the motors and undeclares its
/// zenoh entities. The caller owns (and closes) `session`; many robots may share one.
///
/// The motors are also stopped on every other way out: an error, a panic that unwinds, or
/// the caller dropping this future.
pub async fn run<H: Hardware>(
    config: RobotServiceConfig,
    session: Session,
    hardware: H,
    shutdown: CancellationToken,
) -> Result<RunReport, ServiceError> {
    // From here on, every way out of this function (including a dropped future) stops the motors.
    let mut hardware = MotorsOffOnDrop(hardware);
    let drive = crate::config::drive_config(&config.robot)?;
    let core_config = CoreConfig {
        integrator: config.integrator,
        ..CoreConfig::from_robot_config(&config.robot, drive)
    };
    let mut core = RobotCore::new(core_config, config.start_pose);
    let id = &config.robot_id;
    // Start-up honours the shutdown too: a robot asked to stop before it has declared
    // anything (thousands of robots starting in one process) stops at once.
    if config.id_check == IdCheck::AtStart {
        tokio::select! {
            biased;
            _ = shutdown.cancelled() => return Ok(RunReport { counters: core.counters() }),
            live = id_in_use(&session, id) => if live? {
                return Err(ServiceError::DuplicateId(id.clone()));
            },
        }
    }
    // This run, on every pose and status: lets the fleet spot a second process under `id`.
    let incarnation = proto::new_incarnation(rand::random::<u64>());
    let inbox: SharedInbox = Arc::default();

    let publisher = |topic: RobotTopic, priority: Priority, express: bool| {
        session
            .declare_publisher(robot_key(id, topic))
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Drop)
            .priority(priority)
            .express(express)
    };
    let pose_pub = publisher(RobotTopic::Pose, Priority::DataHigh, config.express)
        .await
        .map_err(zenoh_error)?;
    // Truth and status are for observers, not control, so they are never express. They share
    // the pose's priority (zenoh batches per priority) so that the pose's express flush
    // carries them: usually one write per tick instead of one each plus a batching-timer
    // wakeup.
    let truth_pub =
        publisher(RobotTopic::Truth, Priority::DataHigh, false).await.map_err(zenoh_error)?;
    let status_pub =
        publisher(RobotTopic::Status, Priority::DataHigh, false).await.map_err(zenoh_error)?;
    let contacts_pub =
        publisher(RobotTopic::Contacts, Priority::DataHigh, false).await.map_err(zenoh_error)?;
    // Declared only when asked for: with it off, nothing in the loop changes.
    let ticks_pub = if config.publish_ticks {
        Some(publisher(RobotTopic::Ticks, Priority::DataHigh, false).await.map_err(zenoh_error)?)
    } else {
        None
    };
    // What the robot publishes as its configuration: the file's, with the limits in force.
    let robot_config = published_config(&config.robot, &core_config);

    let goal_inbox = inbox.clone();
    let _goal_sub = session
        .declare_subscriber(robot_key(id, RobotTopic::CmdVel))
        .callback(move |sample| {
            let received = Instant::now();
            let payload = proto::decode::<VelocityGoal>(&sample.payload().to_bytes());
            push(&goal_inbox, Inbound::Goal { payload, received });
        })
        .await
        .map_err(zenoh_error)?;
    let pose_inbox = inbox.clone();
    let _set_pose_sub = session
        .declare_subscriber(robot_key(id, RobotTopic::SetPose))
        .callback(move |sample| {
            let payload = proto::decode::<proto::SetPose>(&sample.payload().to_bytes());
            push(&pose_inbox, Inbound::SetPose { payload });
        })
        .await
        .map_err(zenoh_error)?;
    let estop_sub = |key: String, scope: EstopScope| {
        let estop_inbox = inbox.clone();
        session.declare_subscriber(key).callback(move |sample| {
            let payload = proto::decode::<EstopCommand>(&sample.payload().to_bytes());
            push(&estop_inbox, Inbound::Estop { scope, payload });
        })
    };
    let _fleet_estop_sub =
        estop_sub(FLEET_ESTOP_KEY.to_owned(), EstopScope::Fleet).await.map_err(zenoh_error)?;
    let _robot_estop_sub = estop_sub(robot_key(id, RobotTopic::Estop), EstopScope::Robot)
        .await
        .map_err(zenoh_error)?;
    let leader_inbox = inbox.clone();
    let _leader_sub = session
        .declare_subscriber(proto::COORDINATOR_LEADER_KEY)
        .callback(move |sample| {
            let payload = proto::decode::<proto::LeaderNotice>(&sample.payload().to_bytes());
            push(&leader_inbox, Inbound::Leader { payload });
        })
        .await
        .map_err(zenoh_error)?;

    let config_json = proto::encode(&robot_config)?;
    // Reply on the robot's own key, not the query's: a wildcard query then gets one
    // distinguishable answer per robot.
    let config_key = robot_key(id, RobotTopic::Config);
    let reply_key = config_key.clone();
    let _config_queryable = session
        .declare_queryable(config_key)
        .callback(move |query| {
            let reply = query
                .reply(reply_key.clone(), config_json.clone())
                .encoding(Encoding::APPLICATION_JSON)
                .wait();
            if let Err(error) = reply {
                tracing::debug!(%error, "config query reply failed");
            }
        })
        .await
        .map_err(zenoh_error)?;
    let _alive = session
        .liveliness()
        .declare_token(robot_key(id, RobotTopic::Alive))
        .await
        .map_err(zenoh_error)?;

    let period = Duration::from_secs_f64(drive.loop_period_s());
    let mut pacer = Pacer::start(config.pacing, period).map_err(ServiceError::Clock)?;
    let epoch = Instant::now();
    let mut last_tick = epoch;
    let mut last_status: Option<Instant> = None;
    let mut reject_log = RateLimitedLog::new(Duration::from_secs(1));
    let status_period = Duration::from_secs_f64(config.status_period_s.clamp(0.05, 0.5));
    let mut contacts: Vec<Contact> = Vec::new();
    let mut contacts_total: u64 = 0;
    let mut last_status_contacts: u64 = 0;
    tracing::info!(robot = %id, "robot service running");

    let mut stopped_by: Option<ServiceError> = None;
    loop {
        let tick = tokio::select! {
            _ = shutdown.cancelled() => break,
            tick = pacer.tick() => tick,
        };
        if let Err(error) = tick {
            stopped_by = Some(ServiceError::Clock(error));
            break;
        }
        let now = Instant::now();
        let dt_s = now.duration_since(last_tick).as_secs_f64();
        last_tick = now;
        core.note_late_ticks(late_ticks(dt_s, period.as_secs_f64()));
        let now_s = now.duration_since(epoch).as_secs_f64();
        drain_inbox(&inbox, &mut core, epoch, &mut reject_log, id);

        let out = tick_with(&mut core, &mut *hardware, now_s, dt_s);
        hardware.take_contacts(&mut contacts);

        let seq = core.counters().loops;
        let stamp_ms = wall_clock_ms().saturating_add_signed(config.wall_clock_offset_ms);
        // Contacts are rare: each goes out at once, as its own event.
        for contact in contacts.drain(..) {
            contacts_total += 1;
            let event = contact_event(id, contacts_total, stamp_ms, &contact, contacts_total);
            if let Err(error) = contacts_pub.put(proto::encode(&event)?).await {
                tracing::debug!(%error, "contact publish failed");
            }
        }
        let new_contacts = contacts_total > last_status_contacts;
        // Everything is encoded before the first put, then the observers' samples (truth,
        // status) are queued first and the express pose last: the pose's flush carries them
        // in the same batch, usually one write per tick.
        let pose = proto::encode(&Pose {
            incarnation,
            ..odometry_pose(id, seq, stamp_ms, &out.odometry)
        })?;
        let truth = match hardware.ground_truth() {
            Some(truth) => Some(proto::encode(&truth_pose(id, seq, stamp_ms, &truth))?),
            None => None,
        };
        // The deltas and the loop time exactly as the odometry used them.
        let ticks = match ticks_pub {
            Some(_) => Some(proto::encode(&ticks_message(id, seq, stamp_ms, &out))?),
            None => None,
        };
        let status_due = last_status.is_none_or(|at| now.duration_since(at) >= status_period);
        let status = if out.status_changed || status_due || new_contacts {
            last_status = Some(now);
            last_status_contacts = contacts_total;
            let status = status_message(id, seq, stamp_ms, &core, &robot_config, contacts_total);
            let hardware = hardware.link_status().map(Box::new);
            Some(proto::encode(&RobotStatus { incarnation, hardware, ..status })?)
        } else {
            None
        };
        // Congestion control is Drop: a failed put is a dropped sample, not an error to stop for.
        for (publisher, payload, what) in [
            (Some(&truth_pub), truth, "truth"),
            (Some(&status_pub), status, "status"),
            (ticks_pub.as_ref(), ticks, "ticks"),
            (Some(&pose_pub), Some(pose), "pose"),
        ] {
            let (Some(publisher), Some(payload)) = (publisher, payload) else { continue };
            if let Err(error) = publisher.put(payload).await {
                tracing::debug!(%error, "{what} publish failed");
            }
        }
    }

    if stopped_by.is_none() {
        // A graceful stop: the motors go to zero and one last status says so, before the
        // liveliness token goes (the entities drop when this function returns).
        // A controller that cannot take it stops by its own watchdog.
        let _ = hardware.write_motor_powers(core.stop());
        let stamp_ms = wall_clock_ms().saturating_add_signed(config.wall_clock_offset_ms);
        let seq = core.counters().loops;
        let status = status_message(id, seq, stamp_ms, &core, &robot_config, contacts_total);
        let hardware = hardware.link_status().map(Box::new);
        if let Err(error) =
            status_pub.put(proto::encode(&RobotStatus { incarnation, hardware, ..status })?).await
        {
            tracing::debug!(%error, "final status publish failed");
        }
    }
    drop(hardware);
    if let Some(error) = stopped_by {
        tracing::error!(robot = %id, %error, "robot service stopped, motors off");
        return Err(error);
    }
    tracing::info!(robot = %id, "robot service stopped");
    Ok(RunReport { counters: core.counters() })
}

/// Whether `id`'s liveliness token is on the network now and still there [`ID_CHECK_RETRY`]
/// later (another robot process runs under it).
pub async fn id_in_use(session: &Session, id: &RobotId) -> Result<bool, ServiceError> {
    let key = robot_key(id, RobotTopic::Alive);
    for attempt in 0..2 {
        if attempt > 0 {
            tokio::time::sleep(ID_CHECK_RETRY).await;
        }
        let replies =
            session.liveliness().get(&key).timeout(ID_CHECK_TIMEOUT).await.map_err(zenoh_error)?;
        let mut live = false;
        while let Ok(reply) = replies.recv_async().await {
            live |= reply.result().is_ok();
        }
        if !live {
            return Ok(false);
        }
    }
    Ok(true)
}

/// The ids of `ids` that another process runs under ([`id_in_use`]), in the order given,
/// each checked through its own session (`ids` pairs each id with the session it will run
/// on); the checks run concurrently.
pub async fn ids_in_use(ids: &[(RobotId, Session)]) -> Result<Vec<RobotId>, ServiceError> {
    let checks = ids.iter().map(|(id, session)| async move {
        id_in_use(session, id).await.map(|live| live.then(|| id.clone()))
    });
    let found = futures::future::try_join_all(checks).await?;
    Ok(found.into_iter().flatten().collect())
}

/// Ticks that a loop iteration `dt_s` after the previous one stands for beyond itself:
/// 0 on time, 1 for a tick more than half a period late, more when whole periods were skipped.
fn late_ticks(dt_s: f64, period_s: f64) -> u64 {
    if dt_s > 1.5 * period_s {
        ((dt_s / period_s).round() as u64).saturating_sub(1).max(1)
    } else {
        0
    }
}

fn drain_inbox(
    inbox: &SharedInbox,
    core: &mut RobotCore,
    epoch: Instant,
    reject_log: &mut RateLimitedLog,
    id: &RobotId,
) {
    let (messages, dropped) = {
        let mut inbox = inbox.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        (std::mem::take(&mut inbox.messages), std::mem::take(&mut inbox.dropped))
    };
    for _ in 0..dropped {
        let rejection = core.reject_payload(proto::ProtoError::Json {
            message: "inbox overflow: message dropped before the loop read it".into(),
        });
        reject_log.warn(id, &rejection);
    }
    for message in messages {
        match message {
            Inbound::Goal { payload: Ok(goal), received } => {
                let received_s = received.saturating_duration_since(epoch).as_secs_f64();
                if let Err(rejection) = core.offer_goal(&goal, received_s) {
                    reject_log.warn(id, &rejection);
                }
            }
            Inbound::Goal { payload: Err(error), .. } => {
                let rejection = core.reject_payload(error);
                reject_log.warn(id, &rejection);
            }
            Inbound::Estop { scope, payload: Ok(command) } => {
                match core.command_estop(scope, &command) {
                    Ok(true) => {
                        tracing::warn!(robot = %id, ?scope, engaged = command.engaged, sender = %command.sender, "e-stop");
                    }
                    Ok(false) => {}
                    Err(rejection) => reject_log.warn(id, &rejection),
                }
            }
            Inbound::Leader { payload: Ok(notice) } => core.note_leader_epoch(notice.epoch),
            Inbound::SetPose { payload: Ok(command) } => match core.set_pose(&command) {
                Ok(()) => {
                    tracing::info!(robot = %id, x_m = command.x_m, y_m = command.y_m, heading_rad = command.heading_rad, "odometry pose reset");
                }
                Err(rejection) => reject_log.warn(id, &rejection),
            },
            Inbound::SetPose { payload: Err(error) } => {
                let rejection = core.reject_payload(error);
                reject_log.warn(id, &rejection);
            }
            Inbound::Estop { payload: Err(error), .. }
            | Inbound::Leader { payload: Err(error) } => {
                let rejection = core.reject_payload(error);
                reject_log.warn(id, &rejection);
            }
        }
    }
}

/// Logs at most one warning per interval, with how many were suppressed in between.
struct RateLimitedLog {
    interval: Duration,
    last: Option<Instant>,
    suppressed: u64,
}

impl RateLimitedLog {
    fn new(interval: Duration) -> Self {
        Self { interval, last: None, suppressed: 0 }
    }

    fn warn(&mut self, id: &RobotId, rejection: &crate::core::GoalRejection) {
        let now = Instant::now();
        if self.last.is_some_and(|at| now.duration_since(at) < self.interval) {
            self.suppressed += 1;
            return;
        }
        let suppressed = std::mem::take(&mut self.suppressed);
        self.last = Some(now);
        tracing::warn!(robot = %id, kind = rejection.kind(), suppressed, "rejected goal: {rejection}");
    }
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};
    use std::time::Duration;

    use drive::WheelPowers;
    use proto::{Frame, RobotId, RobotTopic, VelocityGoal, robot_key};
    use tokio_util::sync::CancellationToken;
    use zenoh::bytes::Encoding;

    use super::{RobotServiceConfig, late_ticks, run, wall_clock_ms};
    use crate::hardware::{EncoderReading, Hardware, HardwareFault};

    /// Hardware that records every write and, if asked, panics at the first read after
    /// it has been driven.
    #[derive(Clone, Default)]
    struct Recorder {
        writes: Arc<Mutex<Vec<WheelPowers>>>,
        panic_once_driven: bool,
    }

    impl Recorder {
        fn driven(&self) -> bool {
            self.writes
                .lock()
                .expect("writes")
                .iter()
                .any(|powers| powers.iter().any(|p| *p != 0.0))
        }
        fn last_write(&self) -> Option<WheelPowers> {
            self.writes.lock().expect("writes").last().copied()
        }
    }

    impl Hardware for Recorder {
        fn read_encoders(&mut self) -> Result<EncoderReading, HardwareFault> {
            assert!(!(self.panic_once_driven && self.driven()), "encoder bus fault (test)");
            Ok(EncoderReading::ticks([0; 4]))
        }
        fn write_motor_powers(&mut self, powers: WheelPowers) -> Result<(), HardwareFault> {
            self.writes.lock().expect("writes").push(powers);
            Ok(())
        }
    }

    /// How a run is ended in [`the_motors_stop_however_the_run_ends`].
    #[derive(Debug, Clone, Copy)]
    enum Ending {
        /// The caller drops the future mid-loop (here: aborts its task).
        Dropped,
        /// The hardware panics mid-loop.
        Panic,
        /// The shutdown token, the graceful path.
        Shutdown,
    }

    /// Drives a robot on a lone peer session (goals are delivered locally) until its motors
    /// run, ends the run one way, and checks the last power written is zero. Fails if any
    /// way out leaves the motors at the last commanded powers.
    #[tokio::test(flavor = "multi_thread")]
    async fn the_motors_stop_however_the_run_ends() {
        for ending in [Ending::Dropped, Ending::Panic, Ending::Shutdown] {
            let session = transport::SessionOptions::default().open().await.expect("session");
            let id = RobotId::new("guard").expect("id");
            let hardware = Recorder {
                panic_once_driven: matches!(ending, Ending::Panic),
                ..Recorder::default()
            };
            let shutdown = CancellationToken::new();
            let task = tokio::spawn(run(
                RobotServiceConfig::new(id.clone()),
                session.clone(),
                hardware.clone(),
                shutdown.clone(),
            ));
            let key = robot_key(&id, RobotTopic::CmdVel);
            let mut seq = 0;
            while !hardware.driven() {
                seq += 1;
                assert!(seq < 200, "{ending:?}: the motors never ran");
                let goal = VelocityGoal {
                    frame: Frame::Robot,
                    vx_m_per_s: 0.3,
                    vy_m_per_s: 0.0,
                    omega_rad_per_s: 0.0,
                    ttl_ms: 500,
                    seq,
                    sender: "test".into(),
                    stamp_ms: Some(wall_clock_ms()),
                    epoch: None,
                };
                let payload = proto::encode(&goal).expect("encode");
                session.put(&key, payload).encoding(Encoding::APPLICATION_JSON).await.expect("put");
                tokio::time::sleep(Duration::from_millis(25)).await;
            }
            match ending {
                Ending::Dropped => {
                    task.abort();
                    assert!(task.await.expect_err("aborted").is_cancelled());
                }
                Ending::Panic => assert!(task.await.expect_err("panicked").is_panic()),
                Ending::Shutdown => {
                    shutdown.cancel();
                    task.await.expect("joined").expect("clean stop");
                }
            }
            assert_eq!(hardware.last_write(), Some([0.0; 4]), "{ending:?}");
            session.close().await.expect("close");
        }
    }

    #[test]
    fn late_ticks_are_counted_not_bunched() {
        assert_eq!(late_ticks(0.025, 0.025), 0);
        assert_eq!(late_ticks(0.037, 0.025), 0);
        assert_eq!(late_ticks(0.040, 0.025), 1);
        assert_eq!(late_ticks(0.100, 0.025), 3);
    }
}
