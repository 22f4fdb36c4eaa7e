//! The task that owns the fleet state: a closed event loop around [`Fleet`].
//!
//! Zenoh callbacks decode and push into a bounded [`Inbox`] (never blocking zenoh's RX
//! thread; a full inbox drops and counts), which wakes the loop once per batch, not per
//! sample. API handlers send [`ApiRequest`]s with a oneshot
//! for the reply. The loop, biased toward API requests and its own tick: handles the request
//! or event, runs [`Fleet::tick`] each loop period, and carries out the [`Effect`]s: velocity
//! goals and e-stop commands to zenoh, [`FleetEvent`]s as [`Frame`]s into a broadcast
//! channel that every WebSocket client reads at its own pace (each frame is encoded once per
//! encoding, by the first client that needs it).
//!
//! On a shared store ([`crate::leadership`]) the loop drives only while its lease is live:
//! while it follows, it ticks nothing, sends no command, writes nothing, refuses writes
//! ([`FleetError::NotLeader`]) and reloads the leader's stored state every
//! [`FOLLOW_EVERY`]; when it takes the lead it loads the state once more and goes on from it.
//!
//! Poses and truths are batched, but not by the tick: the loop handles the inbox
//! [`POSE_FLUSH_DEADLINE`] after the first sample came in, all of it in arrival order, and
//! sends the batch; a robot's second pose in one batch sends the batch so far first. So no
//! pose waits a loop period and none is lost.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use proto::{
    ALL_ROBOT_TOPICS_WILDCARD, ContactEvent, DriveGoal, EstopCommand, FLEET_ESTOP_KEY, FleetEvent,
    FleetSnapshot, GoalStatus, Pose, RobotId, RobotStatus, RobotTopic, RobotView, SetPose,
    TeleopReply, TeleopRequest, VelocityGoal, robot_key, robot_wildcard,
};
use tokio::sync::{broadcast, mpsc, oneshot};
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::bytes::Encoding;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::SampleKind;

use crate::fleet::durable::FleetImage;
use crate::fleet::{Effect, Fleet, FleetCounters, FleetError};
use crate::inbox::Inbox;
use crate::leadership::{CoordinatorInfo, Leadership, LeaseState, Role, leader_address};
use crate::metrics::{Metrics, Stage};
use crate::store::{StoreError, StoreHandle};
use crate::stream::Frame;

/// Capacity of the zenoh inbox, samples.
pub const INGRESS_CAPACITY: usize = 16_384;
/// Capacity of each WebSocket client's queue, frames (≈ 6 s of 40 Hz pose batches).
pub const BROADCAST_CAPACITY: usize = 256;
/// How often a latched fleet e-stop is re-announced, for robots that (re)start.
pub const ESTOP_REANNOUNCE: Duration = Duration::from_millis(500);
/// How long a pose waits for its batch at most: the batch goes out this long after its
/// first pose. Short against the 25 ms loop; long enough that a fleet's poses make a few
/// frames per loop, not one per pose (2 ms cost 16 % more coordinator CPU at 100 robots
/// for no lower p99: `fleet_scale`).
pub const POSE_FLUSH_DEADLINE: Duration = Duration::from_millis(5);
/// How often a standby reloads the leader's stored state.
pub const FOLLOW_EVERY: Duration = Duration::from_millis(500);
/// How often the leader announces itself ([`proto::LeaderNotice`]).
pub const LEADER_NOTICE_EVERY: Duration = Duration::from_millis(500);

type Reply<T> = oneshot::Sender<T>;

/// A request from the API to the event loop.
#[derive(Debug)]
pub enum ApiRequest {
    /// The whole fleet.
    Snapshot(Reply<FleetSnapshot>),
    /// One robot.
    Robot(RobotId, Reply<Option<RobotView>>),
    /// Set a goal.
    SetGoal(RobotId, DriveGoal, Reply<Result<GoalStatus, FleetError>>),
    /// Current or last goal.
    GetGoal(RobotId, Reply<Result<GoalStatus, FleetError>>),
    /// Cancel the goal.
    CancelGoal(RobotId, Reply<Result<GoalStatus, FleetError>>),
    /// Teleop velocity.
    Teleop(RobotId, TeleopRequest, Reply<Result<TeleopReply, FleetError>>),
    /// Remove an offline robot from the fleet view.
    RemoveRobot(RobotId, Reply<Result<(), FleetError>>),
    /// Engage or release the fleet e-stop; replies with the new state.
    Estop(bool, Reply<Result<bool, FleetError>>),
    /// Engage or release one robot's e-stop; replies with its new state.
    RobotEstop(RobotId, bool, Reply<Result<bool, FleetError>>),
    /// Counters for metrics.
    Counters(Reply<FleetMetrics>),
    /// Who this coordinator is and whether it leads.
    Coordinator(Reply<CoordinatorInfo>),
    /// Anything else (missions, pose reset): run on the fleet with the wall clock `now_ms`;
    /// it sends its own reply and returns the effects to carry out.
    With(FleetJob),
}

/// A job run on the fleet inside the loop (see [`ApiRequest::With`]), and what to do with
/// its change when the store fails.
pub struct FleetJob(pub Box<JobFn>, pub OnStoreFailure);

/// What a change does when it cannot be stored. Either way the caller hears
/// [`FleetError::NotStored`] (503): a success is never answered for what was not stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnStoreFailure {
    /// Undone: the fleet is put back as it was and nothing goes out (what starts motion or
    /// queues work: goals, missions, releases).
    Undo,
    /// Carried out anyway (what stops motion: e-stops, cancels, pauses). A disk must never
    /// keep a robot moving.
    Keep,
    /// Not a change: a read, which stores nothing and which a standby serves too.
    Read,
}

/// What a [`FleetJob`] runs: the fleet and the wall clock in (or why it may not run: a
/// standby refuses writes); out, the effects and the answer, which the loop gives once the
/// change is stored (or could not be).
pub type JobFn = dyn FnOnce(Result<(&mut Fleet, u64), FleetError>) -> (Answer, Vec<Effect>) + Send;

/// A job's answer, given the outcome of storing its change.
pub type Answer = Box<dyn FnOnce(Result<(), FleetError>) + Send>;

impl std::fmt::Debug for FleetJob {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FleetJob")
    }
}

impl FleetHandle {
    /// Runs `job` on the fleet (with the wall clock) and waits for its answer, given once its
    /// change is stored (else [`FleetError::NotStored`], and the change is undone); the
    /// effects it returns are carried out first.
    pub async fn run<T: Send + 'static>(
        &self,
        on_failure: OnStoreFailure,
        job: impl FnOnce(&mut Fleet, u64) -> (T, Vec<Effect>) + Send + 'static,
    ) -> Result<Result<T, FleetError>, LoopGone> {
        self.ask(|reply| {
            ApiRequest::With(FleetJob(
                Box::new(move |access| {
                    // A dropped receiver means the HTTP client went away.
                    let (fleet, now_ms) = match access {
                        Ok(access) => access,
                        Err(refusal) => {
                            let answer: Answer = Box::new(move |_| {
                                let _ = reply.send(Err(refusal));
                            });
                            return (answer, Vec::new());
                        }
                    };
                    let (value, effects) = job(fleet, now_ms);
                    let answer: Answer = Box::new(move |stored| {
                        let _ = reply.send(stored.map(|()| value));
                    });
                    (answer, effects)
                }),
                on_failure,
            ))
        })
        .await
    }
}

/// What `/metrics` reads from the fleet loop.
#[derive(Debug, Clone, Default)]
pub struct FleetMetrics {
    /// Goal and input counters.
    pub counters: FleetCounters,
    /// Robots in the fleet view.
    pub robots: usize,
    /// Robots held back by collision avoidance in the last plan.
    pub held_back: usize,
    /// Contact events per robot.
    pub contacts_by_robot: Vec<(RobotId, u64)>,
    /// Aborted goals by reason.
    pub aborts_by_reason: Vec<(String, u64)>,
    /// How long the last tick took (presence, controllers, avoidance, commands), s.
    pub last_tick_s: f64,
}

/// Something zenoh delivered.
#[derive(Debug)]
enum Ingress {
    /// A pose, and when zenoh's callback handed it over.
    Pose(Pose, Instant),
    Truth(Pose),
    Status(Box<RobotStatus>),
    Contact(Box<ContactEvent>),
    Alive(RobotId, bool),
}

/// The loop is gone (shutting down).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the fleet loop has stopped")]
pub struct LoopGone;

/// How the API and WebSocket tasks reach the loop.
#[derive(Debug, Clone)]
pub struct FleetHandle {
    requests: mpsc::Sender<ApiRequest>,
    events: broadcast::Sender<Arc<Frame>>,
    /// Shared counters.
    pub metrics: Arc<Metrics>,
}

impl FleetHandle {
    /// Sends a request built around a fresh reply channel and waits for the answer.
    pub async fn ask<T>(&self, make: impl FnOnce(Reply<T>) -> ApiRequest) -> Result<T, LoopGone> {
        let (reply, answer) = oneshot::channel();
        self.requests.send(make(reply)).await.map_err(|_| LoopGone)?;
        answer.await.map_err(|_| LoopGone)
    }

    /// A receiver of every event from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Frame>> {
        self.events.subscribe()
    }
}

/// Why the loop could not start.
#[derive(Debug, thiserror::Error)]
#[error("zenoh: {0}")]
pub struct LoopError(String);

fn zenoh_error(error: impl std::fmt::Display) -> LoopError {
    LoopError(error.to_string())
}

/// Declares the subscriptions and spawns the loop; returns the handle and the loop task.
pub async fn start(
    fleet: Fleet,
    durable: Option<Durable>,
    leadership: Option<Leadership>,
    session: Session,
    metrics: Arc<Metrics>,
    shutdown: CancellationToken,
) -> Result<(FleetHandle, tokio::task::JoinHandle<()>), LoopError> {
    let inbox = Arc::new(Inbox::new(INGRESS_CAPACITY));
    let (request_tx, request_rx) = mpsc::channel(256);
    let (events, _) = broadcast::channel(BROADCAST_CAPACITY);
    let handle =
        FleetHandle { requests: request_tx, events: events.clone(), metrics: metrics.clone() };

    // One subscriber for the robots' data: a zenoh session matches every sample's key
    // against each of its subscribers, so one on `fleet/v1/robots/*/*` costs a quarter of
    // four (one per topic). Topics the loop does not take (the coordinator's own `cmd_vel`,
    // `estop` and `set_pose`, ticks) are dropped on their key, unread.
    let data_metrics = metrics.clone();
    let data_inbox = inbox.clone();
    let data_sub = session
        .declare_subscriber(ALL_ROBOT_TOPICS_WILDCARD)
        .callback(move |sample| {
            let topic = match proto::robot_key_topic(sample.key_expr().as_str()) {
                Some(
                    topic @ (RobotTopic::Pose
                    | RobotTopic::Truth
                    | RobotTopic::Status
                    | RobotTopic::Contacts),
                ) => topic,
                _ => return,
            };
            let bytes = sample.payload().to_bytes();
            let decoded = match topic {
                RobotTopic::Pose => {
                    proto::decode::<Pose>(&bytes).map(|pose| Ingress::Pose(pose, Instant::now()))
                }
                RobotTopic::Truth => proto::decode::<Pose>(&bytes).map(Ingress::Truth),
                RobotTopic::Status => {
                    proto::decode::<RobotStatus>(&bytes).map(|s| Ingress::Status(Box::new(s)))
                }
                _ => proto::decode::<ContactEvent>(&bytes).map(|c| Ingress::Contact(Box::new(c))),
            };
            match decoded {
                Ok(ingress) => {
                    if data_inbox.push(ingress).is_err() {
                        data_metrics.ingress_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Err(error) => data_metrics.reject("zenoh", error.kind()),
            }
        })
        .await
        .map_err(zenoh_error)?;
    // Presence changes are rare and must never be lost: an unbounded channel of their own.
    let (presence_tx, presence_rx) = mpsc::unbounded_channel();
    let alive_metrics = metrics.clone();
    let alive_sub = session
        .liveliness()
        .declare_subscriber(robot_wildcard(RobotTopic::Alive))
        .history(true)
        .callback(move |sample| {
            let alive = sample.kind() == SampleKind::Put;
            match proto::parse_robot_key(sample.key_expr().as_str()) {
                Ok((robot_id, RobotTopic::Alive)) => {
                    // Fails only when the loop has stopped.
                    let _ = presence_tx.send(Ingress::Alive(robot_id, alive));
                }
                _ => alive_metrics.reject("zenoh", "invalid_key"),
            }
        })
        .await
        .map_err(zenoh_error)?;
    let estop_publisher = session
        .declare_publisher(FLEET_ESTOP_KEY)
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .priority(Priority::RealTime)
        .await
        .map_err(zenoh_error)?;

    let leader_publisher = match &leadership {
        Some(_) => Some(
            session
                .declare_publisher(proto::COORDINATOR_LEADER_KEY)
                .encoding(Encoding::APPLICATION_JSON)
                .congestion_control(CongestionControl::Block)
                .priority(Priority::RealTime)
                .await
                .map_err(zenoh_error)?,
        ),
        None => None,
    };
    let mode = if leadership.is_some() { Mode::Following } else { Mode::Leading };
    let event_loop = EventLoop {
        fleet,
        durable,
        leadership,
        mode,
        epoch: None,
        leader_publisher,
        last_notice: None,
        last_follow: None,
        session,
        events,
        estop_publisher,
        cmd_publishers: HashMap::new(),
        last_estop_announce: None,
        last_tick_s: 0.0,
        batch_opened: None,
        inbox_opened: None,
        metrics,
    };
    let task = tokio::spawn(async move {
        // The subscribers live as long as the loop.
        let _subscribers = (data_sub, alive_sub);
        event_loop.run(&inbox, presence_rx, request_rx, shutdown).await;
    });
    Ok((handle, task))
}

/// The durable store the loop writes the fleet's state to, and what it holds.
#[derive(Debug)]
pub struct Durable {
    store: StoreHandle,
    image: FleetImage,
    /// When a failed background commit was last logged (one line per few seconds).
    warned: Option<Instant>,
}

impl Durable {
    /// The store and the image it holds (what the fleet was restored from).
    pub fn new(store: StoreHandle, image: FleetImage) -> Self {
        Self { store, image, warned: None }
    }
}

/// How often a failing store is logged while the loop retries it.
const STORE_WARN_EVERY: Duration = Duration::from_secs(5);

/// Whether the loop drives the fleet now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// It drives: solo, or holding the shared store's lease.
    Leading,
    /// It follows the leader's stored state (a standby).
    Following,
}

struct EventLoop {
    fleet: Fleet,
    durable: Option<Durable>,
    /// The lease, on a shared store; `None`: solo.
    leadership: Option<Leadership>,
    mode: Mode,
    /// The epoch it leads with (shared store only); stamped on every command.
    epoch: Option<u64>,
    leader_publisher: Option<Publisher<'static>>,
    last_notice: Option<Instant>,
    last_follow: Option<Instant>,
    session: Session,
    events: broadcast::Sender<Arc<Frame>>,
    estop_publisher: Publisher<'static>,
    cmd_publishers: HashMap<RobotId, Publisher<'static>>,
    last_estop_announce: Option<Instant>,
    last_tick_s: f64,
    /// When the loop handled the pending pose batch's first pose.
    batch_opened: Option<Instant>,
    /// When the loop saw the inbox fill (the flush deadline runs from here).
    inbox_opened: Option<Instant>,
    metrics: Arc<Metrics>,
}

impl EventLoop {
    async fn run(
        mut self,
        inbox: &Inbox<Ingress>,
        mut presence: mpsc::UnboundedReceiver<Ingress>,
        mut requests: mpsc::Receiver<ApiRequest>,
        shutdown: CancellationToken,
    ) {
        let period = Duration::from_secs_f64(self.fleet.config().loop_period_s);
        let mut ticker = tokio::time::interval(period);
        ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut last_tick = Instant::now();
        let mut arrived = Vec::new();
        loop {
            let flush_at = self.inbox_opened.map(|opened| opened + POSE_FLUSH_DEADLINE);
            tokio::select! {
                biased;
                _ = shutdown.cancelled() => {
                    // Goals and missions end `aborted` (reason `shutdown`) and the robots
                    // driven get their stop before the loop goes; the events are queued for
                    // the WebSocket clients, which close only after the loop has ended.
                    // With a store, goals and missions are kept for the next start instead.
                    let effects = if self.durable.is_some() {
                        self.fleet.stop_keeping_state(now_ms())
                    } else {
                        self.fleet.shutdown(now_ms())
                    };
                    self.settle(effects).await;
                    break;
                }
                Some(request) = requests.recv() => self.on_request(request).await,
                _ = ticker.tick() => {
                    let now = Instant::now();
                    let dt_s = now.duration_since(last_tick).as_secs_f64();
                    last_tick = now;
                    if !self.lead_or_follow().await {
                        continue;
                    }
                    let effects = self.fleet.tick(now_ms(), dt_s);
                    self.last_tick_s = now.elapsed().as_secs_f64();
                    self.settle(effects).await;
                    self.reannounce_estop().await;
                }
                () = sleep_until(flush_at), if flush_at.is_some() => {
                    self.inbox_opened = None;
                    inbox.drain(&mut arrived);
                    for event in arrived.drain(..) {
                        self.on_ingress(event).await;
                    }
                    if let Some(batch) = self.fleet.take_pose_batch() {
                        self.broadcast(batch);
                    }
                }
                Some(event) = presence.recv() => self.on_ingress(event).await,
                () = inbox.filled(), if flush_at.is_none() => {
                    if !inbox.is_empty() {
                        self.inbox_opened = Some(Instant::now());
                    }
                }
            }
        }
    }

    async fn on_ingress(&mut self, event: Ingress) {
        let now_ms = now_ms();
        let effects = match event {
            Ingress::Pose(pose, received) => {
                self.metrics.observe(Stage::Queue, received.elapsed());
                self.fleet.on_pose(pose, now_ms)
            }
            Ingress::Truth(truth) => self.fleet.on_truth(truth),
            Ingress::Status(status) => self.fleet.on_status(*status, now_ms),
            Ingress::Contact(contact) => self.fleet.on_contact(*contact),
            Ingress::Alive(robot_id, alive) => {
                // Presence may end a goal or pause a mission: stored before it is told.
                let effects = self.fleet.on_alive(robot_id, alive, now_ms);
                self.settle(effects).await;
                return;
            }
        };
        self.apply(effects).await;
        if self.batch_opened.is_none() && self.fleet.has_pending_poses() {
            self.batch_opened = Some(Instant::now());
        }
    }

    async fn on_request(&mut self, request: ApiRequest) {
        let now_ms = now_ms();
        // A dropped reply receiver means the HTTP client went away; nothing to do.
        match request {
            ApiRequest::Snapshot(reply) => {
                let _ = reply.send(self.fleet.snapshot(now_ms));
            }
            ApiRequest::Robot(robot_id, reply) => {
                let _ = reply.send(self.fleet.robot(&robot_id));
            }
            ApiRequest::GetGoal(robot_id, reply) => {
                let _ = reply.send(self.fleet.goal(&robot_id));
            }
            ApiRequest::SetGoal(robot_id, goal, reply) => {
                let result = self
                    .write(OnStoreFailure::Undo, |fleet| fleet.set_goal(&robot_id, goal, now_ms))
                    .await;
                let _ = reply.send(result);
            }
            ApiRequest::CancelGoal(robot_id, reply) => {
                let result = self
                    .write(OnStoreFailure::Keep, |fleet| fleet.cancel_goal(&robot_id, now_ms))
                    .await;
                let _ = reply.send(result);
            }
            ApiRequest::Teleop(robot_id, request, reply) => {
                let result = self
                    .write(OnStoreFailure::Undo, |fleet| fleet.teleop(&robot_id, request, now_ms))
                    .await;
                let _ = reply.send(result);
            }
            ApiRequest::Estop(engaged, reply) => {
                let on_failure = if engaged { OnStoreFailure::Keep } else { OnStoreFailure::Undo };
                let result = self
                    .write(on_failure, |fleet| {
                        let effects = fleet.set_estop(engaged, now_ms);
                        Ok((fleet.estop_engaged(), effects))
                    })
                    .await;
                self.last_estop_announce = Some(Instant::now());
                let _ = reply.send(result);
            }
            ApiRequest::RemoveRobot(robot_id, reply) => {
                let result = self
                    .write(OnStoreFailure::Undo, |fleet| {
                        fleet.remove_robot(&robot_id).map(|effects| ((), effects))
                    })
                    .await;
                if result.is_ok() {
                    self.cmd_publishers.remove(&robot_id);
                }
                let _ = reply.send(result);
            }
            ApiRequest::RobotEstop(robot_id, engaged, reply) => {
                let on_failure = if engaged { OnStoreFailure::Keep } else { OnStoreFailure::Undo };
                let result = self
                    .write(on_failure, |fleet| fleet.set_robot_estop(&robot_id, engaged, now_ms))
                    .await;
                let _ = reply.send(result);
            }
            ApiRequest::With(FleetJob(job, on_failure)) => {
                if on_failure != OnStoreFailure::Read
                    && let Some(leader) = self.not_leading()
                {
                    let (answer, _) = job(Err(FleetError::NotLeader(leader)));
                    answer(Ok(()));
                    return;
                }
                let mut answer = None;
                let stored = self
                    .write(on_failure, |fleet| {
                        let (given, effects) = job(Ok((fleet, now_ms)));
                        answer = Some(given);
                        Ok::<_, FleetError>(((), effects))
                    })
                    .await;
                if let Some(answer) = answer {
                    answer(stored);
                }
            }
            ApiRequest::Coordinator(reply) => {
                let _ = reply.send(self.coordinator_info());
            }
            ApiRequest::Counters(reply) => {
                let _ = reply.send(FleetMetrics {
                    counters: self.fleet.counters(),
                    robots: self.fleet.robot_count(),
                    held_back: self.fleet.held_back_count(),
                    contacts_by_robot: self.fleet.contacts_by_robot(),
                    aborts_by_reason: self.fleet.aborts_by_reason(),
                    last_tick_s: self.last_tick_s,
                });
            }
        }
    }

    /// Makes one change asked for by the API: runs `change` on the fleet, stores what it
    /// changed, and only then carries out its effects and returns its value. When the store
    /// fails, the caller hears [`FleetError::NotStored`] (503), so an answer never
    /// acknowledges what was not stored, and the change is undone or kept by `on_failure`.
    async fn write<T, E: From<FleetError>>(
        &mut self,
        on_failure: OnStoreFailure,
        change: impl FnOnce(&mut Fleet) -> Result<(T, Vec<Effect>), E>,
    ) -> Result<T, E> {
        if on_failure == OnStoreFailure::Read {
            let (value, effects) = change(&mut self.fleet)?;
            self.apply(effects).await;
            return Ok(value);
        }
        if let Some(leader) = self.not_leading() {
            return Err(FleetError::NotLeader(leader).into());
        }
        let undo = on_failure == OnStoreFailure::Undo;
        let before = (undo && self.durable.is_some()).then(|| self.fleet.clone());
        let (value, effects) = change(&mut self.fleet)?;
        if let Err(error) = self.persist().await {
            tracing::error!(%error, "a change was not stored");
            match before {
                Some(before) => self.fleet = before,
                None => self.apply(effects).await,
            }
            return Err(FleetError::NotStored(error.to_string()).into());
        }
        self.apply(effects).await;
        Ok(value)
    }

    /// Stores what changed (the loop's own changes: a tick, presence), then carries out the
    /// effects. A failed commit is logged and retried with the next change; the effects go
    /// out anyway (the robots are already moving).
    async fn settle(&mut self, effects: Vec<Effect>) {
        if let Err(error) = self.persist().await
            && let Some(durable) = self.durable.as_mut()
            && durable.warned.is_none_or(|at| at.elapsed() >= STORE_WARN_EVERY)
        {
            durable.warned = Some(Instant::now());
            tracing::error!(%error, "storing the fleet state failed; retrying with the next change");
        }
        self.apply(effects).await;
    }

    /// Commits what differs between the fleet and the store's image.
    async fn persist(&mut self) -> Result<(), StoreError> {
        // A standby never writes: the leader's state is the stored one.
        if self.mode == Mode::Following {
            return Ok(());
        }
        let Some(durable) = self.durable.as_mut() else { return Ok(()) };
        let changes = self.fleet.changes_since(&durable.image);
        if changes.is_empty() {
            return Ok(());
        }
        let rows = changes.rows() as u64;
        let (changes, result) = durable.store.commit(changes, self.epoch).await;
        match result {
            Ok(()) => {
                durable.image.apply(&changes);
                self.metrics.store_commits.fetch_add(1, Ordering::Relaxed);
                self.metrics.store_rows.fetch_add(rows, Ordering::Relaxed);
                Ok(())
            }
            Err(error) => {
                self.metrics.store_failures.fetch_add(1, Ordering::Relaxed);
                Err(error)
            }
        }
    }

    async fn apply(&mut self, effects: Vec<Effect>) {
        // A standby tells its WebSocket clients what it sees, and commands nothing; nor does
        // a leader whose lease lapsed since its last tick (it follows from the next one).
        // Judged once per batch, and only for a batch that commands (poses come through here).
        let mut commanding = None;
        for effect in effects {
            if !matches!(effect, Effect::Broadcast(_))
                && !*commanding.get_or_insert_with(|| {
                    self.mode == Mode::Leading && self.not_leading().is_none()
                })
            {
                continue;
            }
            match effect {
                Effect::SendVelocity(robot_id, mut goal) => {
                    goal.epoch = self.epoch;
                    self.send_velocity(robot_id, &goal).await;
                }
                Effect::SendEstop(engaged) => self.send_estop(engaged).await,
                Effect::SendRobotEstop(robot_id, engaged) => {
                    self.send_robot_estop(&robot_id, engaged).await;
                }
                Effect::Broadcast(event) => self.broadcast(event),
                Effect::SendSetPose(robot_id, mut command) => {
                    command.epoch = self.epoch;
                    self.send_set_pose(robot_id, &command).await;
                }
            }
        }
    }

    async fn send_velocity(&mut self, robot_id: RobotId, goal: &VelocityGoal) {
        let Ok(payload) = proto::encode(goal) else { return };
        if !self.cmd_publishers.contains_key(&robot_id) {
            let declared = self
                .session
                .declare_publisher(robot_key(&robot_id, RobotTopic::CmdVel))
                .encoding(Encoding::APPLICATION_JSON)
                .congestion_control(CongestionControl::Drop)
                .priority(Priority::InteractiveHigh)
                .express(true)
                .await;
            match declared {
                Ok(publisher) => {
                    self.cmd_publishers.insert(robot_id.clone(), publisher);
                }
                Err(error) => {
                    tracing::warn!(robot = %robot_id, %error, "declaring cmd_vel publisher");
                    return;
                }
            }
        }
        if let Some(publisher) = self.cmd_publishers.get(&robot_id)
            && let Err(error) = publisher.put(payload).await
        {
            tracing::debug!(robot = %robot_id, %error, "cmd_vel publish failed");
        }
    }

    async fn send_set_pose(&mut self, robot_id: RobotId, command: &SetPose) {
        let Ok(payload) = proto::encode(command) else { return };
        let put = self
            .session
            .put(robot_key(&robot_id, RobotTopic::SetPose), payload)
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .priority(Priority::InteractiveHigh)
            .await;
        if let Err(error) = put {
            tracing::warn!(robot = %robot_id, %error, "set_pose publish failed");
        }
    }

    async fn send_estop(&mut self, engaged: bool) {
        let command = EstopCommand {
            engaged,
            sender: self.fleet.config().sender.clone(),
            reason: None,
            epoch: self.epoch,
        };
        let Ok(payload) = proto::encode(&command) else { return };
        if let Err(error) = self.estop_publisher.put(payload).await {
            tracing::error!(%error, engaged, "publishing the fleet e-stop failed");
        }
    }

    /// One robot's e-stop, on its own key (rare: a plain `put`, no declared publisher).
    async fn send_robot_estop(&self, robot_id: &RobotId, engaged: bool) {
        let command = EstopCommand {
            engaged,
            sender: self.fleet.config().sender.clone(),
            reason: None,
            epoch: self.epoch,
        };
        let Ok(payload) = proto::encode(&command) else { return };
        let put = self
            .session
            .put(robot_key(robot_id, RobotTopic::Estop), payload)
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Block)
            .priority(Priority::RealTime)
            .await;
        if let Err(error) = put {
            tracing::error!(robot = %robot_id, %error, engaged, "publishing a robot e-stop failed");
        }
    }

    /// Re-announces the latched e-stops (the fleet's and each held robot one) for robots
    /// that (re)start, every [`ESTOP_REANNOUNCE`].
    async fn reannounce_estop(&mut self) {
        let robot_estops = self.fleet.robot_estops();
        if !self.fleet.estop_engaged() && robot_estops.is_empty() {
            return;
        }
        let due = self.last_estop_announce.is_none_or(|at| at.elapsed() >= ESTOP_REANNOUNCE);
        if due {
            self.last_estop_announce = Some(Instant::now());
            if self.fleet.estop_engaged() {
                self.send_estop(true).await;
            }
            for robot_id in robot_estops {
                self.send_robot_estop(&robot_id, true).await;
            }
        }
    }

    /// On a shared store: takes the lead, keeps it, loses it or follows, by the lease as
    /// it stands now. Returns whether the loop leads (and so ticks the fleet).
    async fn lead_or_follow(&mut self) -> bool {
        let Some(leadership) = &self.leadership else { return true };
        let leading = leadership.state.borrow().leading_epoch(Instant::now());
        match (self.mode, leading) {
            (Mode::Leading, Some(epoch)) if self.epoch == Some(epoch) => {
                self.announce_leader(false).await;
                true
            }
            // Led before with another epoch: the lease lapsed and was taken again, perhaps
            // after another leader; as a takeover.
            (_, Some(epoch)) => self.take_over(epoch).await,
            (Mode::Leading, None) => {
                tracing::error!(epoch = ?self.epoch, "lost the lead: following the stored state");
                self.mode = Mode::Following;
                self.epoch = None;
                self.last_follow = None;
                false
            }
            (Mode::Following, None) => {
                self.follow().await;
                false
            }
        }
    }

    /// Reloads the leader's stored state, every [`FOLLOW_EVERY`].
    async fn follow(&mut self) {
        if self.last_follow.is_some_and(|at| at.elapsed() < FOLLOW_EVERY) {
            return;
        }
        self.last_follow = Some(Instant::now());
        let Some(durable) = self.durable.as_mut() else { return };
        match durable.store.load().await {
            Ok(image) => {
                let events = self.fleet.follow(&image, now_ms());
                durable.image = image;
                self.apply(events).await;
            }
            Err(error) => {
                if durable.warned.is_none_or(|at| at.elapsed() >= STORE_WARN_EVERY) {
                    durable.warned = Some(Instant::now());
                    tracing::warn!(%error, "a standby could not reload the stored state");
                }
            }
        }
    }

    /// Leads with `epoch` from the state stored now (the old leader's last write is in it:
    /// its commits are fenced by the lease). Returns whether it leads.
    async fn take_over(&mut self, epoch: u64) -> bool {
        let Some(durable) = self.durable.as_mut() else { return false };
        let image = match durable.store.load().await {
            Ok(image) => image,
            Err(error) => {
                tracing::error!(%error, epoch, "cannot take the lead: the stored state did not load");
                return false;
            }
        };
        let events = self.fleet.take_over(&image, now_ms());
        tracing::info!(
            epoch,
            missions = image.missions.len(),
            queued = image.meta.queue.len(),
            robots = image.robots.len(),
            "leading the fleet from the stored state"
        );
        durable.image = image;
        self.mode = Mode::Leading;
        self.epoch = Some(epoch);
        self.apply(events).await;
        self.announce_leader(true).await;
        // Latched e-stops are re-announced with the new epoch at once.
        self.last_estop_announce = None;
        true
    }

    /// Publishes the [`proto::LeaderNotice`] (now, or when it is due).
    async fn announce_leader(&mut self, now: bool) {
        let (Some(leadership), Some(publisher), Some(epoch)) =
            (&self.leadership, &self.leader_publisher, self.epoch)
        else {
            return;
        };
        if !now && self.last_notice.is_some_and(|at| at.elapsed() < LEADER_NOTICE_EVERY) {
            return;
        }
        self.last_notice = Some(Instant::now());
        let notice = proto::LeaderNotice { epoch, ..leadership.me.clone() };
        let Ok(payload) = proto::encode(&notice) else { return };
        if let Err(error) = publisher.put(payload).await {
            tracing::warn!(%error, "publishing the leader notice failed");
        }
    }

    /// `None` when this loop may write now; else who leads, for the refusal.
    fn not_leading(&self) -> Option<String> {
        let leadership = self.leadership.as_ref()?;
        let state = leadership.state.borrow();
        if self.mode == Mode::Leading && state.leading_epoch(Instant::now()) == self.epoch {
            return None;
        }
        Some(match &*state {
            LeaseState::Following { leader: Some(leader) } => leader_address(leader),
            _ => "unknown: no coordinator holds the lease now; retry shortly".into(),
        })
    }

    fn coordinator_info(&self) -> CoordinatorInfo {
        let name = self.fleet.config().sender.clone();
        let store = self.durable.as_ref().map(|durable| durable.store.info().clone());
        let Some(leadership) = &self.leadership else {
            return CoordinatorInfo { name, role: Role::Solo, epoch: None, leader: None, store };
        };
        if self.not_leading().is_none() {
            let epoch = self.epoch.unwrap_or(0);
            let me = proto::LeaderNotice { epoch, ..leadership.me.clone() };
            return CoordinatorInfo {
                name,
                role: Role::Leader,
                epoch: Some(epoch),
                leader: Some(me),
                store,
            };
        }
        let leader = match &*leadership.state.borrow() {
            LeaseState::Following { leader } => leader.clone(),
            LeaseState::Leading { .. } => None,
        };
        CoordinatorInfo { name, role: Role::Standby, epoch: None, leader, store }
    }

    fn broadcast(&mut self, event: FleetEvent) {
        let now = Instant::now();
        if matches!(event, FleetEvent::Poses { .. })
            && let Some(opened) = self.batch_opened.take()
        {
            self.metrics.observe(Stage::Batch, now.duration_since(opened));
        }
        // No receivers is fine: nobody is watching.
        let _ = self.events.send(Arc::new(Frame::new(event, now)));
    }
}

/// Sleeps until `at`; never wakes when there is no `at`.
async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at.into()).await,
        None => std::future::pending().await,
    }
}

/// Wall clock, ms since the Unix epoch.
pub fn now_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}
