//! The coordinator's pure core: the fleet view, presence, and goal lifecycles.
//!
//! [`Fleet`] is a state machine with no I/O and no clock. The event loop feeds it what zenoh
//! delivered and what the API asked for, with the wall clock `now_ms`, and calls
//! [`Fleet::tick`] once per loop period. It answers with [`Effect`]s: velocity goals and
//! e-stop commands to publish, and [`FleetEvent`]s for WebSocket clients.
//!
//! Presence: `online` while poses arrive; `stale` after 3 loop periods without one, or at once
//! when its liveliness token goes; `offline` 250 ms after the token went (unless it came back:
//! a link that flaps through a router keeps its goals) or after 1 s without a pose. A robot is
//! listed (in views, snapshots and events) from its first pose on: one that never came up is
//! never listed. An offline robot leaves the view [`FleetConfig::offline_expiry_ms`] after it
//! was last seen (unless a paused mission holds it), or at once on
//! [`Fleet::remove_robot`]; until then it stays an obstacle.
//!
//! Goals: `accepted → active → succeeded | aborted(reason) | canceled | preempted`; every goal
//! reaches exactly one terminal state.
//!
//! Motion has one path ([`motion`]): each tick, the `drive` P-controller gives every robot
//! with an active goal its preferred velocity, teleop commands give theirs, the avoidance
//! step ([`crate::avoidance`]) turns them into velocities that keep every footprint clear of
//! every other robot and of the wall, and those go out as floor-frame velocity goals with a
//! short ttl and a rising seq. Each robot's own limits and footprint come from the
//! configuration in its status.

use std::collections::BTreeMap;

use crate::incarnation::Incarnations;
use drive::{ControllerConfig, GoalPose, GoalTracker};
use proto::{
    ContactEvent, ContactWith, DriveGoal, FieldInfo, FleetEvent, FleetSnapshot, Frame, GoalState,
    GoalStatus, MissionState, Pose, RobotId, RobotState, RobotStatus, RobotView, SetPose,
    TeleopReply, TeleopRequest, VelocityGoal,
};

use crate::avoidance::{Avoidance, AvoidanceConfig};
use crate::route::{Router, Standing};

pub mod durable;
mod missions;
mod motion;
mod parking;
mod robot_map;

use robot_map::RobotMap;

pub use missions::{
    MAX_KEPT_ENDED_MISSIONS, MissionError, PAUSE_ESTOP, PAUSE_HARDWARE, PAUSE_OFFLINE,
    PAUSE_REQUESTED, POSE_RESET_MAX_OMEGA_RAD_PER_S, POSE_RESET_MAX_SPEED_M_PER_S,
};

/// Reason of every goal and mission ended because the coordinator shuts down
/// ([`Fleet::shutdown`]).
pub const SHUTDOWN_REASON: &str = "shutdown";

/// Footprint radius assumed for a robot whose status has not arrived yet, m (the default
/// robot's).
pub const DEFAULT_FOOTPRINT_RADIUS_M: f64 = 0.23;

/// Default of [`FleetConfig::offline_expiry_ms`]: a minute.
pub const DEFAULT_OFFLINE_EXPIRY_MS: u64 = 60_000;

/// Reason of a mission aborted because its robot left the fleet view.
pub const ROBOT_REMOVED_REASON: &str = "robot removed";

/// Settings of the fleet core.
#[derive(Debug, Clone)]
pub struct FleetConfig {
    /// The field goals must lie in.
    pub field: FieldInfo,
    /// The robots' loop period, s (the tick period and the staleness unit).
    pub loop_period_s: f64,
    /// Loop periods without a pose before a robot is `stale`. Default 3.
    pub stale_after_loops: f64,
    /// Time without a pose before a robot is `offline`, ms. Default 1000.
    pub offline_after_ms: u64,
    /// Time a robot whose liveliness token went stays `stale` before it is `offline` (its
    /// goal aborted, its mission paused), unless the token comes back, ms. Default 250.
    pub token_grace_ms: u64,
    /// Time after which an offline robot leaves the fleet view (and is no longer an
    /// obstacle), counted from when it was last seen, ms; `None` keeps it until an operator
    /// removes it. A robot whose paused mission holds it stays. Default 60 000.
    pub offline_expiry_ms: Option<u64>,
    /// ttl of the velocity goals the controller sends, ms. Default 150.
    pub command_ttl_ms: u32,
    /// Sender name on velocity goals; unique per coordinator incarnation so that a restarted
    /// coordinator's seq is never "stale" to the robots.
    pub sender: String,
    /// Controller defaults (a goal's own tolerances and timeout override them); its
    /// `v_max` and `ω_max` are capped further by each robot's own limits.
    pub controller: ControllerConfig,
    /// The avoidance step between the P-controller and `cmd_vel`.
    pub avoidance: AvoidanceConfig,
    /// Idle robots the coordinator never drove park where they stand once online and at
    /// rest, and so make way for others like robots whose goal ended there (see
    /// [`parking`]). Off: they stay where they are, obstacles that a goal or waypoint on them
    /// is refused for. Default on.
    pub park_idle_robots: bool,
    /// After a restore from a store ([`Fleet::restore`]), how long a robot has to come back
    /// (its first pose) before its goal ends and its mission pauses as an offline robot's,
    /// ms. Default 10 000: a zenoh client reconnects within a few seconds.
    pub recovery_grace_ms: u64,
}

/// Default of [`FleetConfig::recovery_grace_ms`].
pub const DEFAULT_RECOVERY_GRACE_MS: u64 = 10_000;

/// Reason of a goal ended because its robot did not come back after a restore.
pub const NOT_BACK_REASON: &str = "robot went offline (not back after the coordinator restarted)";

impl FleetConfig {
    /// Defaults on `field`, with `sender`.
    pub fn new(field: FieldInfo, sender: String) -> Self {
        Self {
            field,
            loop_period_s: 0.025,
            stale_after_loops: 3.0,
            offline_after_ms: 1_000,
            token_grace_ms: 250,
            offline_expiry_ms: Some(DEFAULT_OFFLINE_EXPIRY_MS),
            command_ttl_ms: 150,
            sender,
            controller: ControllerConfig { timeout_s: 30.0, ..ControllerConfig::default() },
            avoidance: AvoidanceConfig::default(),
            park_idle_robots: true,
            recovery_grace_ms: DEFAULT_RECOVERY_GRACE_MS,
        }
    }
}

/// What the event loop must do after a call into the core.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    /// Publish a velocity goal on the robot's `cmd_vel`.
    SendVelocity(RobotId, VelocityGoal),
    /// Publish the fleet-wide e-stop state.
    SendEstop(bool),
    /// Publish one robot's e-stop state on its `…/estop` key.
    SendRobotEstop(RobotId, bool),
    /// Broadcast to WebSocket clients.
    Broadcast(FleetEvent),
    /// Publish an odometry pose reset on the robot's `set_pose`.
    SendSetPose(RobotId, SetPose),
}

/// A request the core refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FleetError {
    /// No robot with this id has ever been seen.
    #[error("unknown robot `{0}`")]
    UnknownRobot(RobotId),
    /// The robot is offline or has not published a pose yet.
    #[error("robot `{robot_id}` cannot take goals: {reason}")]
    Unavailable {
        /// The robot.
        robot_id: RobotId,
        /// Why.
        reason: &'static str,
    },
    /// The goal failed validation (non-finite, outside the field, bad tolerances).
    #[error(transparent)]
    InvalidGoal(#[from] proto::ProtoError),
    /// The robot has no goal at all.
    #[error("robot `{0}` has no goal")]
    NoGoal(RobotId),
    /// The fleet-wide e-stop is engaged.
    #[error("the fleet e-stop is engaged; release it first")]
    Estopped,
    /// The goal's target footprint overlaps the target of another robot's active goal.
    #[error(
        "the target is {distance_m:.3} m from the target of robot `{other}`'s active goal \
         {other_goal_id}; their footprints need {needed_m:.3} m"
    )]
    TargetConflict {
        /// The robot whose goal holds the target.
        other: RobotId,
        /// Its goal.
        other_goal_id: u64,
        /// Distance between the two targets, m.
        distance_m: f64,
        /// Distance their footprints (with the avoidance margin) need, m.
        needed_m: f64,
    },
    /// The target (or waypoint) reaches a robot that will not move out of the way.
    #[error(
        "the target is {distance_m:.3} m from robot `{other}`, which will not move out of the \
         way ({reason}); their footprints need {needed_m:.3} m"
    )]
    TargetOccupied {
        /// The robot standing there.
        other: RobotId,
        /// Why it will not move.
        reason: &'static str,
        /// Distance from the target to it, m.
        distance_m: f64,
        /// Distance their footprints (with both avoidance margins) need, m.
        needed_m: f64,
    },
    /// A pose reset would put the robot's footprint onto another robot's.
    #[error(
        "the reset pose is {distance_m:.3} m from robot `{other}`; their footprints need \
         {needed_m:.3} m"
    )]
    PoseOverlaps {
        /// The robot there.
        other: RobotId,
        /// Distance from the reset pose to it, m.
        distance_m: f64,
        /// Distance their footprints (with both avoidance margins) need, m.
        needed_m: f64,
    },
    /// The robot is not parked: the coordinator does not drive it on its own.
    #[error("robot `{0}` is not parked; the coordinator does not move it on its own")]
    NotParked(RobotId),
    /// A target on the field where this robot's footprint would cross the wall (it depends
    /// on the robot's published footprint, so it is a conflict with the robot, not a bad body).
    #[error("this robot's footprint does not fit there: {0}")]
    TargetInWall(proto::ProtoError),
    /// A teleop velocity beyond the robot's own published limits.
    #[error(transparent)]
    BeyondLimits(proto::ProtoError),
    /// Only an offline robot can be removed from the field.
    #[error("robot `{0}` is not offline; only offline robots can be removed")]
    NotOffline(RobotId),
    /// The robot's latest status says it is played back from a recording (`fleet play`).
    #[error("robot `{0}` is a recording played back, not a robot; it takes no commands")]
    Replay(RobotId),
    /// The robot's latest status names a hardware fault (a silent motor controller, a link
    /// down, an e-stop input): its motors are off until the hardware recovers.
    #[error("robot `{robot_id}` has a hardware fault: {fault}")]
    HardwareFault {
        /// The robot.
        robot_id: RobotId,
        /// The fault, as the robot reports it.
        fault: String,
    },
    /// The robot's own e-stop is engaged, or the robot reports a latched e-stop.
    #[error("robot `{robot_id}` is e-stopped ({by}); release it first")]
    RobotEstopped {
        /// The robot.
        robot_id: RobotId,
        /// Who holds it: the coordinator, or the robot's report of its fleet or robot latch.
        by: &'static str,
    },
    /// Two robot processes publish under this id.
    #[error(
        "two robot processes are publishing as `{0}`; goals are refused until only one is left"
    )]
    DuplicateId(RobotId),
    /// The change could not be stored (the store's fault: a full disk, an I/O error), so
    /// it was not made. Set by the event loop, never by the core.
    #[error("the change was not made: the fleet state could not be stored ({0})")]
    NotStored(String),
    /// This coordinator is a standby (failover): writes go to the leader, named here (its
    /// API address, else its name; `unknown` while none leads). Set by the event loop.
    #[error("this coordinator is a standby; send writes to the leader: {0}")]
    NotLeader(String),
}

#[derive(Debug, Clone)]
struct GoalRecord {
    status: GoalStatus,
    /// Present while the goal is active.
    tracker: Option<GoalTracker>,
}

/// A teleop velocity in force until `until_ms`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TeleopCommand {
    request: TeleopRequest,
    until_ms: u64,
}

#[derive(Debug, Clone)]
struct RobotEntry {
    pose: Option<Pose>,
    truth: Option<Pose>,
    /// The pose batch ([`Fleet::batch`]) that holds this robot's pose, and the one that holds
    /// its truth: a second one in the same batch sends the batch first.
    pose_batch: Option<u64>,
    truth_batch: Option<u64>,
    status: Option<RobotStatus>,
    last_pose_ms: Option<u64>,
    last_seen_ms: Option<u64>,
    alive: bool,
    /// When the liveliness token went (cleared when it comes back).
    token_lost_ms: Option<u64>,
    /// A pose reset sent to the robot and not yet seen in its poses: until then a pose may
    /// still be in the old odometry frame, so the robot is not parked or moved by its poses.
    reset_pending: Option<PendingReset>,
    state: RobotState,
    goal: Option<GoalRecord>,
    teleop: Option<TeleopCommand>,
    /// The floor-frame velocity last commanded, while the coordinator drives the robot.
    commanded_m_per_s: Option<[f64; 2]>,
    /// Whether avoidance held the robot back in the last plan.
    held_back: bool,
    /// Contact events received from the robot.
    contacts: u64,
    /// The robot-service runs heard under this id (duplicate detection).
    incarnations: Incarnations,
    /// The coordinator holds this robot's own e-stop engaged.
    estop_engaged: bool,
    /// Where the robot's last goal left it: it makes way for robots driven past it and
    /// comes back there.
    parked: Parked,
    /// Whether avoidance saw goal-driven traffic moving close by in the last plan (a robot
    /// held back then waits; it is not blocked).
    in_moving_traffic: bool,
    /// The robot's current or last mission.
    mission: Option<u64>,
    /// Restored from a store and its status not heard since: its goal's and mission's
    /// controllers are rebuilt with its own limits when it is ([`Fleet::rebuild_controllers`]).
    recovering: bool,
}

/// A pose reset on its way to the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PendingReset {
    /// The pose it sets: x, y (m), heading (rad).
    pose: [f64; 3],
    /// Poses still accepted as in flight before the reset counts as lost (or overtaken).
    poses_left: u32,
}

/// Poses (at 40 Hz, 1 s) after which a pose reset not seen in a robot's poses is given up on.
const RESET_PENDING_POSES: u32 = 40;
/// A pose this close to a reset's pose shows the reset applied, m and rad.
const RESET_SEEN_M: f64 = 0.002;
const RESET_SEEN_RAD: f64 = 0.005;

impl PendingReset {
    /// Whether `pose` shows the reset applied; counts down the poses that do not.
    fn seen_in(&mut self, pose: &Pose) -> bool {
        let [x_m, y_m, heading_rad] = self.pose;
        let turned = drive::wrap_angle_rad(pose.heading_rad - heading_rad);
        if (pose.x_m - x_m).hypot(pose.y_m - y_m) <= RESET_SEEN_M && turned.abs() <= RESET_SEEN_RAD
        {
            return true;
        }
        self.poses_left = self.poses_left.saturating_sub(1);
        self.poses_left == 0
    }
}

/// Whether a robot is parked where its last goal left it (and so makes way for others).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Parked {
    /// Never driven by this coordinator: it parks where it stands once idle, online and at
    /// rest ([`FleetConfig::park_idle_robots`]), or else stays an obstacle, never moved.
    No,
    /// Teleoperated, or released (`DELETE …/parking`), since its last goal: it stays where
    /// it is, never moved on the coordinator's own initiative, until its next goal.
    Held,
    /// Its goal ended on the way: it parks where it comes to rest.
    WhenAtRest,
    /// Parked on this spot, m (floor frame).
    At([f64; 2]),
}

impl RobotEntry {
    fn new() -> Self {
        Self {
            pose: None,
            truth: None,
            pose_batch: None,
            truth_batch: None,
            status: None,
            last_pose_ms: None,
            last_seen_ms: None,
            alive: false,
            token_lost_ms: None,
            reset_pending: None,
            state: RobotState::Offline,
            goal: None,
            teleop: None,
            commanded_m_per_s: None,
            held_back: false,
            contacts: 0,
            incarnations: Incarnations::default(),
            estop_engaged: false,
            parked: Parked::No,
            in_moving_traffic: false,
            mission: None,
            recovering: false,
        }
    }

    /// The robot's limits and footprint, from its published configuration.
    fn limits(&self, controller: &ControllerConfig) -> RobotLimits {
        let config = self.status.as_ref().map(|status| &status.config);
        let published_speed = config.and_then(|c| c.max_speed_m_per_s);
        let published_omega = config.and_then(|c| c.max_omega_rad_per_s);
        let defaults = proto::RobotConfig::default();
        RobotLimits {
            footprint_radius_m: config.map_or(DEFAULT_FOOTPRINT_RADIUS_M, |c| c.footprint_radius_m),
            wheel_free_speed_m_per_s: config
                .map_or(defaults.wheel_free_speed_m_per_s, |c| c.wheel_free_speed_m_per_s),
            center_to_wheel_m: config.map_or(defaults.center_to_wheel_m, |c| c.center_to_wheel_m),
            max_speed_m_per_s: published_speed
                .map_or(controller.v_max_m_per_s, |v| v.min(controller.v_max_m_per_s)),
            max_omega_rad_per_s: published_omega
                .map_or(controller.omega_max_rad_per_s, |w| w.min(controller.omega_max_rad_per_s)),
            published_speed_m_per_s: published_speed,
            published_omega_rad_per_s: published_omega,
        }
    }

    fn active_goal(&self) -> Option<&GoalRecord> {
        self.goal.as_ref().filter(|record| record.tracker.is_some())
    }
}

/// What the coordinator assumes of one robot's motion.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RobotLimits {
    footprint_radius_m: f64,
    /// Wheel surface speed at full power, m/s (the envelope's `w_max`).
    wheel_free_speed_m_per_s: f64,
    /// Chassis centre to wheel contact, m.
    center_to_wheel_m: f64,
    /// The speed the coordinator commands at most: the robot's limit, within the controller's.
    max_speed_m_per_s: f64,
    max_omega_rad_per_s: f64,
    /// What the robot itself accepts (from its status), if known.
    published_speed_m_per_s: Option<f64>,
    published_omega_rad_per_s: Option<f64>,
}

/// Counts of goal outcomes and ingested inputs, for metrics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FleetCounters {
    /// Poses ingested.
    pub poses: u64,
    /// Goals accepted.
    pub goals_accepted: u64,
    /// Goals succeeded.
    pub goals_succeeded: u64,
    /// Goals aborted.
    pub goals_aborted: u64,
    /// Goals canceled.
    pub goals_canceled: u64,
    /// Goals preempted.
    pub goals_preempted: u64,
    /// Contact events robots reported with another robot (each robot of a pair reports one).
    pub contacts_robot: u64,
    /// Contact events robots reported with the wall.
    pub contacts_wall: u64,
    /// Robots flagged now as published by two processes (a gauge, filled by
    /// [`Fleet::counters`]).
    pub duplicate_id_robots: u64,
    /// Missions given to a robot.
    pub missions_accepted: u64,
    /// Missions succeeded.
    pub missions_succeeded: u64,
    /// Missions aborted.
    pub missions_aborted: u64,
    /// Missions canceled.
    pub missions_canceled: u64,
    /// Missions preempted.
    pub missions_preempted: u64,
}

/// Marks a robot's sample as joining the pending batch `batch`, whose number `mark` keeps.
/// True when the robot already has a sample of that kind in it: the caller then sends the
/// batch first (which numbers the next one `batch + 1`), so the sample goes into that one.
fn join_batch(mark: &mut Option<u64>, batch: u64) -> bool {
    let second = *mark == Some(batch);
    *mark = Some(batch + u64::from(second));
    second
}

/// The fleet's state.
#[derive(Debug, Clone)]
pub struct Fleet {
    config: FleetConfig,
    robots: RobotMap<RobotEntry>,
    estop_engaged: bool,
    next_goal_id: u64,
    next_seq: u64,
    /// Poses and truths of the pending batch, in arrival order, at most one per robot each.
    pending_poses: Vec<Pose>,
    pending_truths: Vec<Pose>,
    /// Number of the pending batch.
    batch: u64,
    counters: FleetCounters,
    /// Aborted goals by reason (the reasons are the coordinator's own, a handful).
    aborts_by_reason: BTreeMap<String, u64>,
    avoidance: Avoidance,
    /// Routes round standing robots (the global half of avoidance).
    router: Router,
    /// Standing robots as the router sees them (a buffer reused every tick).
    standing: Vec<Standing>,
    /// The point each routed robot heads for, from its last route search.
    routes: BTreeMap<RobotId, [f64; 2]>,
    /// Where the route searches of the next tick start (they take turns).
    route_turn: usize,
    missions: BTreeMap<u64, missions::MissionRecord>,
    /// Queued missions' ids (fleet dispatch), in arrival order.
    queue: Vec<u64>,
    next_mission_id: u64,
    /// The second of the last offline-expiry check ([`Fleet::tick`]).
    last_expiry_check_s: u64,
    /// Until when robots restored from a store may come back ([`Fleet::restore`]).
    recovery_until_ms: Option<u64>,
}

impl Fleet {
    /// An empty fleet.
    pub fn new(config: FleetConfig) -> Self {
        Self {
            robots: RobotMap::default(),
            estop_engaged: false,
            next_goal_id: 1,
            next_seq: 1,
            pending_poses: Vec::new(),
            pending_truths: Vec::new(),
            batch: 0,
            counters: FleetCounters::default(),
            aborts_by_reason: BTreeMap::new(),
            avoidance: Avoidance::new(config.avoidance),
            router: Router::default(),
            standing: Vec::new(),
            routes: BTreeMap::new(),
            route_turn: 0,
            missions: BTreeMap::new(),
            queue: Vec::new(),
            next_mission_id: 1,
            last_expiry_check_s: 0,
            recovery_until_ms: None,
            config,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &FleetConfig {
        &self.config
    }
    /// Counters for metrics.
    pub fn counters(&self) -> FleetCounters {
        FleetCounters { duplicate_id_robots: self.duplicate_id_count(), ..self.counters }
    }
    /// Whether the fleet e-stop is engaged.
    pub fn estop_engaged(&self) -> bool {
        self.estop_engaged
    }
    /// Number of robots in the fleet view.
    pub fn robot_count(&self) -> usize {
        self.robots.values().filter(|entry| entry.pose.is_some()).count()
    }

    /// Number of robots that avoidance held back in the last plan.
    pub fn held_back_count(&self) -> usize {
        self.robots.values().filter(|entry| entry.held_back).count()
    }

    /// Aborted goals by reason, in reason order.
    pub fn aborts_by_reason(&self) -> Vec<(String, u64)> {
        self.aborts_by_reason.iter().map(|(reason, n)| (reason.clone(), *n)).collect()
    }

    /// Contact events per robot, in id order.
    pub fn contacts_by_robot(&self) -> Vec<(RobotId, u64)> {
        self.robots.iter().map(|(id, entry)| (id.clone(), entry.contacts)).collect()
    }

    /// An odometry pose arrived.
    pub fn on_pose(&mut self, pose: Pose, now_ms: u64) -> Vec<Effect> {
        // One lookup per sample, and the id cloned only for a new robot: this runs 40 times
        // a second per robot.
        let entry = self.robots.get_or_insert_with(&pose.robot_id, RobotEntry::new);
        self.counters.poses += 1;
        // A batch holds one pose per robot: a second one sends the batch first, so a client
        // that keeps up sees every pose.
        let second_in_batch = join_batch(&mut entry.pose_batch, self.batch);
        entry.last_pose_ms = Some(now_ms);
        entry.last_seen_ms = Some(now_ms);
        entry.incarnations.observe(pose.incarnation, now_ms);
        if entry.reset_pending.as_mut().is_some_and(|pending| pending.seen_in(&pose)) {
            entry.reset_pending = None;
        }
        // The first pose lists the robot: the status that came before it goes out now.
        let first_status = match entry.pose.replace(pose.clone()) {
            None => entry.status.clone(),
            Some(_) => None,
        };
        let mut effects = Vec::new();
        if second_in_batch {
            effects.extend(self.take_pose_batch().map(Effect::Broadcast));
        }
        effects.extend(
            first_status
                .map(|status| Effect::Broadcast(FleetEvent::Status { status: Box::new(status) })),
        );
        self.update_presence(&pose.robot_id, now_ms, &mut effects);
        self.pending_poses.push(pose);
        effects
    }

    /// A ground-truth pose arrived (simulated robots); batched like poses.
    pub fn on_truth(&mut self, truth: Pose) -> Vec<Effect> {
        let entry = self.robots.get_or_insert_with(&truth.robot_id, RobotEntry::new);
        let second_in_batch = join_batch(&mut entry.truth_batch, self.batch);
        entry.truth = Some(truth.clone());
        let mut effects = Vec::new();
        if second_in_batch {
            effects.extend(self.take_pose_batch().map(Effect::Broadcast));
        }
        self.pending_truths.push(truth);
        effects
    }

    /// Whether poses or truths wait for their batch.
    pub fn has_pending_poses(&self) -> bool {
        !self.pending_poses.is_empty() || !self.pending_truths.is_empty()
    }

    /// The poses and truths that arrived since the last batch, as one `poses` event (none
    /// when nothing arrived). The event loop calls it a short deadline after the batch's
    /// first pose ([`crate::event_loop::POSE_FLUSH_DEADLINE`]).
    pub fn take_pose_batch(&mut self) -> Option<FleetEvent> {
        if !self.has_pending_poses() {
            return None;
        }
        self.batch += 1;
        let poses = std::mem::take(&mut self.pending_poses);
        let truths = std::mem::take(&mut self.pending_truths);
        Some(FleetEvent::Poses { poses, truths })
    }

    /// A status arrived. One that newly names a hardware fault ends the robot's motion as
    /// its own e-stop does ([`Fleet::on_hardware_fault`]): nothing resumes by itself when
    /// the hardware recovers.
    pub fn on_status(&mut self, status: RobotStatus, now_ms: u64) -> Vec<Effect> {
        let entry = self.robots.get_or_insert_with(&status.robot_id, RobotEntry::new);
        entry.last_seen_ms = Some(now_ms);
        entry.incarnations.observe(status.incarnation, now_ms);
        let was_faulted = entry.status.as_ref().is_some_and(|old| old.hardware_fault.is_some());
        entry.status = Some(status.clone());
        let recovering = std::mem::take(&mut entry.recovering);
        if recovering {
            self.rebuild_controllers(&status.robot_id);
        }
        let mut effects = Vec::new();
        if let Some(fault) = status.hardware_fault.as_deref()
            && !was_faulted
        {
            self.on_hardware_fault(&status.robot_id, fault, now_ms, &mut effects);
        }
        let listed = self.robots.get(&status.robot_id).is_some_and(|entry| entry.pose.is_some());
        // A robot is listed from its first pose on (which sends this status then).
        if listed {
            effects.push(Effect::Broadcast(FleetEvent::Status { status: Box::new(status) }));
        }
        effects
    }

    /// A contact event arrived: counted for the robot and broadcast.
    pub fn on_contact(&mut self, contact: ContactEvent) -> Vec<Effect> {
        let entry = self.robots.get_or_insert_with(&contact.robot_id, RobotEntry::new);
        entry.contacts += 1;
        match contact.with {
            ContactWith::Robot => self.counters.contacts_robot += 1,
            ContactWith::Wall => self.counters.contacts_wall += 1,
        }
        vec![Effect::Broadcast(FleetEvent::Contact { contact })]
    }

    /// Removes an offline robot from the fleet view (an operator took it off the field): it
    /// is no longer an obstacle to the others. A robot that comes back is listed again.
    pub fn remove_robot(&mut self, robot_id: &RobotId) -> Result<Vec<Effect>, FleetError> {
        let entry =
            self.robots.get(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        if entry.state != RobotState::Offline {
            return Err(FleetError::NotOffline(robot_id.clone()));
        }
        let mut effects = Vec::new();
        self.forget_robot(robot_id, 0, &mut effects);
        Ok(effects)
    }

    /// Takes `robot_id` out of the fleet view: its mission ends (aborted,
    /// [`ROBOT_REMOVED_REASON`]), its pending poses go, and clients hear `robot_removed`
    /// (when it was listed). What it sends is dropped: the robot is gone.
    fn forget_robot(&mut self, robot_id: &RobotId, now_ms: u64, effects: &mut Vec<Effect>) {
        let listed = self.robots.get(robot_id).is_some_and(|entry| entry.pose.is_some());
        let kept = effects.len();
        self.end_robot_mission(
            robot_id,
            MissionState::Aborted,
            ROBOT_REMOVED_REASON,
            now_ms,
            effects,
        );
        self.robots.remove(robot_id);
        self.pending_poses.retain(|pose| pose.robot_id != *robot_id);
        self.pending_truths.retain(|truth| truth.robot_id != *robot_id);
        // What ending its mission would send the robot is dropped: it is gone.
        let added = effects.split_off(kept);
        effects.extend(added.into_iter().filter(|effect| matches!(effect, Effect::Broadcast(_))));
        if listed {
            effects
                .push(Effect::Broadcast(FleetEvent::RobotRemoved { robot_id: robot_id.clone() }));
        }
    }

    /// Offline robots whose time in the view is up ([`FleetConfig::offline_expiry_ms`]), in
    /// id order; a robot whose paused mission holds it is kept.
    fn expired_robots(&self, now_ms: u64) -> Vec<RobotId> {
        let Some(expiry_ms) = self.config.offline_expiry_ms else { return Vec::new() };
        self.robots
            .iter()
            .filter(|(_, entry)| {
                entry.state == RobotState::Offline
                    && !self.has_open_mission(entry)
                    // A held e-stop stays latched for the robot's return.
                    && !entry.estop_engaged
                    && entry
                        .last_seen_ms
                        .is_none_or(|seen_ms| now_ms.saturating_sub(seen_ms) >= expiry_ms)
            })
            .map(|(robot_id, _)| robot_id.clone())
            .collect()
    }

    /// A liveliness token appeared (`alive`) or disappeared.
    pub fn on_alive(&mut self, robot_id: RobotId, alive: bool, now_ms: u64) -> Vec<Effect> {
        let entry = self.robots.get_or_insert_with(&robot_id, RobotEntry::new);
        entry.token_lost_ms = match (entry.alive, alive) {
            (true, false) => Some(now_ms),
            (_, true) => None,
            (false, false) => entry.token_lost_ms,
        };
        entry.alive = alive;
        if alive {
            entry.last_seen_ms.get_or_insert(now_ms);
        }
        let mut effects = Vec::new();
        self.update_presence(&robot_id, now_ms, &mut effects);
        effects
    }

    /// Accepts a goal for `robot_id`, preempting any active goal or teleop, and runs the first
    /// control step at once (no waiting for the next tick).
    ///
    /// Refused: an invalid goal (422); an unknown robot (404); a robot that may not take
    /// commands now ([`Fleet::commandable`]), a target whose footprint would cross the
    /// field's wall, reaches a robot that will not move out of the way, or overlaps another
    /// active goal's target (409). A target where a parked or driven robot stands is
    /// accepted: a parked one makes room, a driven one may be about to leave (as in a swap).
    pub fn set_goal(
        &mut self,
        robot_id: &RobotId,
        goal: DriveGoal,
        now_ms: u64,
    ) -> Result<(GoalStatus, Vec<Effect>), FleetError> {
        goal.validate_in_field(self.config.field.width_m, self.config.field.height_m)?;
        let entry = self.commandable(robot_id)?;
        let limits = entry.limits(&self.config.controller);
        self.check_target(robot_id, &goal, limits.footprint_radius_m)?;
        let controller = goal_controller(&self.config, &limits, &goal);
        let target = GoalPose { x_m: goal.x_m, y_m: goal.y_m, heading_rad: goal.heading_rad };
        let tracker = GoalTracker::new(target, controller).map_err(|error| {
            proto::ProtoError::Json { message: format!("goal rejected by the controller: {error}") }
        })?;
        let mut effects = Vec::new();
        self.end_goal(
            robot_id,
            GoalState::Preempted,
            Some("a new goal arrived".into()),
            now_ms,
            &mut effects,
        );
        self.end_robot_mission(
            robot_id,
            MissionState::Preempted,
            "a new goal arrived",
            now_ms,
            &mut effects,
        );
        let goal_id = self.next_goal_id;
        self.next_goal_id += 1;
        let status = GoalStatus {
            goal_id,
            robot_id: robot_id.clone(),
            goal,
            state: GoalState::Accepted,
            reason: None,
            accepted_ms: now_ms,
            updated_ms: now_ms,
            distance_m: None,
            heading_error_rad: None,
        };
        self.counters.goals_accepted += 1;
        effects.push(Effect::Broadcast(FleetEvent::Goal { goal: status.clone() }));
        if let Some(entry) = self.robots.get_mut(robot_id) {
            entry.teleop = None;
            entry.goal = Some(GoalRecord { status: status.clone(), tracker: Some(tracker) });
        }
        self.drive(now_ms, 0.0, Some(robot_id), &mut effects);
        Ok((status, effects))
    }

    /// The target must keep the robot's footprint inside the walls, clear of every robot that
    /// will not move out of the way ([`Fleet::stays_put`]) and of every other active goal's
    /// target footprint (with the avoidance margins, which is what the two robots need to
    /// stand there at once).
    fn check_target(
        &self,
        robot_id: &RobotId,
        goal: &DriveGoal,
        radius_m: f64,
    ) -> Result<(), FleetError> {
        parking::check_footprint_in_field(goal.x_m, goal.y_m, radius_m, self.config.field)?;
        self.check_clear_of_standing(
            Some(robot_id),
            [goal.x_m, goal.y_m],
            radius_m,
            parking::Against::StayingPut,
        )?;
        let margin_m = self.config.avoidance.safety_margin_m;
        for (other_id, other) in &self.robots {
            if other_id == robot_id {
                continue;
            }
            let Some(record) = other.active_goal() else { continue };
            let other_radius_m = other.limits(&self.config.controller).footprint_radius_m;
            let needed_m = radius_m + other_radius_m + 2.0 * margin_m;
            let distance_m =
                (record.status.goal.x_m - goal.x_m).hypot(record.status.goal.y_m - goal.y_m);
            if distance_m < needed_m {
                return Err(FleetError::TargetConflict {
                    other: other_id.clone(),
                    other_goal_id: record.status.goal_id,
                    distance_m,
                    needed_m,
                });
            }
        }
        Ok(())
    }

    /// The robot's current or last goal.
    pub fn goal(&self, robot_id: &RobotId) -> Result<GoalStatus, FleetError> {
        let entry =
            self.robots.get(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        entry
            .goal
            .as_ref()
            .map(|record| record.status.clone())
            .ok_or_else(|| FleetError::NoGoal(robot_id.clone()))
    }

    /// Cancels the robot's active goal: one zero velocity goes out, then nothing. A goal that
    /// already ended is returned unchanged.
    pub fn cancel_goal(
        &mut self,
        robot_id: &RobotId,
        now_ms: u64,
    ) -> Result<(GoalStatus, Vec<Effect>), FleetError> {
        self.goal(robot_id)?;
        let mut effects = Vec::new();
        self.end_goal(
            robot_id,
            GoalState::Canceled,
            Some("canceled by request".into()),
            now_ms,
            &mut effects,
        );
        Ok((self.goal(robot_id)?, effects))
    }

    /// A teleop velocity: preempts any active goal and stays in force for its `ttl_ms`. Like
    /// a goal's P-controller output, it goes through the avoidance step every tick, so an
    /// operator cannot drive the robot into another one; the outcome says whether this first
    /// command was limited.
    ///
    /// Refused: a velocity beyond the robot's own published limits (409), an unknown robot
    /// (404), an offline robot, one without a pose, or the fleet e-stop (409).
    pub fn teleop(
        &mut self,
        robot_id: &RobotId,
        request: TeleopRequest,
        now_ms: u64,
    ) -> Result<(TeleopReply, Vec<Effect>), FleetError> {
        proto::Validate::validate(&request)?;
        let entry =
            self.robots.get(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        let limits = entry.limits(&self.config.controller);
        let speed_m_per_s = request.vx_m_per_s.hypot(request.vy_m_per_s);
        let accepted_speed = limits.published_speed_m_per_s.unwrap_or(f64::INFINITY);
        let accepted_omega = limits.published_omega_rad_per_s.unwrap_or(f64::INFINITY);
        if speed_m_per_s > accepted_speed {
            return Err(FleetError::BeyondLimits(proto::ProtoError::OutOfRange {
                field: "speed_m_per_s",
                value: speed_m_per_s,
                min: 0.0,
                max: accepted_speed,
            }));
        }
        if request.omega_rad_per_s.abs() > accepted_omega {
            return Err(FleetError::BeyondLimits(proto::ProtoError::OutOfRange {
                field: "omega_rad_per_s",
                value: request.omega_rad_per_s,
                min: -accepted_omega,
                max: accepted_omega,
            }));
        }
        self.commandable(robot_id)?;
        let mut effects = Vec::new();
        self.end_goal(robot_id, GoalState::Preempted, Some("teleop".into()), now_ms, &mut effects);
        self.end_robot_mission(robot_id, MissionState::Preempted, "teleop", now_ms, &mut effects);
        let until_ms = now_ms.saturating_add(u64::from(request.ttl_ms));
        if let Some(entry) = self.robots.get_mut(robot_id) {
            entry.teleop = Some(TeleopCommand { request, until_ms });
            // Where the operator leaves it is no spot the coordinator chose: it stays put.
            entry.parked = Parked::Held;
        }
        let planned = self.drive(now_ms, 0.0, Some(robot_id), &mut effects).ok_or_else(|| {
            FleetError::Unavailable { robot_id: robot_id.clone(), reason: "no pose yet" }
        })?;
        let reply = TeleopReply { sent: planned.sent, limited: planned.limited, until_ms };
        Ok((reply, effects))
    }

    /// Engages or releases the fleet e-stop. Engaging aborts every active goal and pauses
    /// every running mission (reason `estop`; releasing does not resume them).
    pub fn set_estop(&mut self, engaged: bool, now_ms: u64) -> Vec<Effect> {
        let mut effects = vec![Effect::SendEstop(engaged)];
        if engaged != self.estop_engaged {
            self.estop_engaged = engaged;
            effects.push(Effect::Broadcast(FleetEvent::Estop { engaged }));
        }
        if engaged {
            let ids: Vec<RobotId> = self.robots.keys().cloned().collect();
            for robot_id in ids {
                self.stop_teleop(&robot_id, now_ms, &mut effects);
                self.end_goal(
                    &robot_id,
                    GoalState::Aborted,
                    Some("fleet e-stop".into()),
                    now_ms,
                    &mut effects,
                );
            }
            self.pause_missions(None, PAUSE_ESTOP, now_ms, &mut effects);
        }
        effects
    }

    /// The coordinator is shutting down: every active goal and every mission not over yet
    /// ends `aborted` with reason [`SHUTDOWN_REASON`], teleop commands end, and every robot
    /// the coordinator was driving (a goal, a mission, teleop, making way) gets one zero
    /// velocity, so it stops now rather than at its watchdog.
    pub fn shutdown(&mut self, now_ms: u64) -> Vec<Effect> {
        let mut effects = Vec::new();
        let ids: Vec<RobotId> = self.robots.keys().cloned().collect();
        for robot_id in &ids {
            self.stop_teleop(robot_id, now_ms, &mut effects);
            self.end_goal(
                robot_id,
                GoalState::Aborted,
                Some(SHUTDOWN_REASON.into()),
                now_ms,
                &mut effects,
            );
        }
        let open: Vec<u64> = self
            .missions
            .iter()
            .filter(|(_, record)| !record.status.state.is_terminal())
            .map(|(mission_id, _)| *mission_id)
            .collect();
        for mission_id in open {
            self.end_mission(
                mission_id,
                MissionState::Aborted,
                Some(SHUTDOWN_REASON.into()),
                now_ms,
                &mut effects,
            );
        }
        for robot_id in &ids {
            let driven =
                self.robots.get(robot_id).is_some_and(|entry| entry.commanded_m_per_s.is_some());
            if driven {
                self.send_stop(robot_id, now_ms, &mut effects);
            }
        }
        effects
    }

    /// The grace after a restore is over: robots restored that have not come back (no
    /// pose) are offline as any other: their goals end, their running missions pause.
    fn end_recovery(&mut self, now_ms: u64, effects: &mut Vec<Effect>) {
        let missing: Vec<RobotId> = self
            .robots
            .iter()
            .filter(|(_, entry)| entry.pose.is_none())
            .map(|(robot_id, _)| robot_id.clone())
            .collect();
        for robot_id in &missing {
            self.end_goal(
                robot_id,
                GoalState::Aborted,
                Some(NOT_BACK_REASON.into()),
                now_ms,
                effects,
            );
            self.pause_missions(Some(robot_id), PAUSE_OFFLINE, now_ms, effects);
        }
    }

    /// The coordinator stops and its state is durable: robots it drives get one zero
    /// velocity and teleop commands end, but goals and missions are kept as they are, for
    /// the next start to continue ([`Fleet::restore`]).
    pub fn stop_keeping_state(&mut self, now_ms: u64) -> Vec<Effect> {
        let mut effects = Vec::new();
        let ids: Vec<RobotId> = self.robots.keys().cloned().collect();
        for robot_id in &ids {
            self.stop_teleop(robot_id, now_ms, &mut effects);
            let driven =
                self.robots.get(robot_id).is_some_and(|entry| entry.commanded_m_per_s.is_some());
            if driven {
                self.send_stop(robot_id, now_ms, &mut effects);
            }
        }
        effects
    }

    /// One loop period: presence, the motion path (controller, teleop, avoidance, commands).
    /// Pose batches are not tied to it ([`Fleet::take_pose_batch`]).
    pub fn tick(&mut self, now_ms: u64, dt_s: f64) -> Vec<Effect> {
        let mut effects = Vec::new();
        // Only the robots whose state changes are named (and their ids cloned): the walk
        // runs 40 times a second over the whole fleet.
        let changed: Vec<RobotId> = self
            .robots
            .iter()
            .filter(|(_, entry)| presence(&self.config, entry, now_ms) != entry.state)
            .map(|(robot_id, _)| robot_id.clone())
            .collect();
        for robot_id in &changed {
            self.update_presence(robot_id, now_ms, &mut effects);
        }
        if self.recovery_until_ms.is_some_and(|until_ms| now_ms >= until_ms) {
            self.recovery_until_ms = None;
            self.end_recovery(now_ms, &mut effects);
        }
        // Checked once a second: the walk over the whole fleet is not needed 40 times.
        if now_ms / 1000 != self.last_expiry_check_s {
            self.last_expiry_check_s = now_ms / 1000;
            for robot_id in self.expired_robots(now_ms) {
                tracing::info!(robot = %robot_id, "offline robot expired from the fleet view");
                self.forget_robot(&robot_id, now_ms, &mut effects);
            }
        }
        self.dispatch(now_ms, &mut effects);
        self.drive(now_ms, dt_s, None, &mut effects);
        effects
    }

    /// One robot's view; `None` for a robot never seen or not listed yet (no pose).
    pub fn robot(&self, robot_id: &RobotId) -> Option<RobotView> {
        self.robots
            .get(robot_id)
            .filter(|entry| entry.pose.is_some())
            .map(|entry| self.view(robot_id, entry))
    }

    /// Every listed robot (one that has sent a pose), sorted by id.
    pub fn robots(&self) -> Vec<RobotView> {
        self.robots
            .iter()
            .filter(|(_, entry)| entry.pose.is_some())
            .map(|(id, entry)| self.view(id, entry))
            .collect()
    }

    /// The whole fleet.
    pub fn snapshot(&self, now_ms: u64) -> FleetSnapshot {
        FleetSnapshot {
            robots: self.robots(),
            field: self.config.field,
            estop_engaged: self.estop_engaged,
            loop_period_s: self.config.loop_period_s,
            server_time_ms: now_ms,
        }
    }

    fn velocity_goal(
        &mut self,
        frame: Frame,
        vx_m_per_s: f64,
        vy_m_per_s: f64,
        omega_rad_per_s: f64,
        ttl_ms: u32,
        now_ms: u64,
    ) -> VelocityGoal {
        let seq = self.next_seq;
        self.next_seq += 1;
        VelocityGoal {
            frame,
            vx_m_per_s,
            vy_m_per_s,
            omega_rad_per_s,
            ttl_ms,
            seq,
            sender: self.config.sender.clone(),
            stamp_ms: Some(now_ms),
            // Stamped by the event loop when it leads through a shared store.
            epoch: None,
        }
    }

    fn update_presence(&mut self, robot_id: &RobotId, now_ms: u64, effects: &mut Vec<Effect>) {
        let Some(entry) = self.robots.get_mut(robot_id) else { return };
        let state = presence(&self.config, entry, now_ms);
        if state == entry.state {
            return;
        }
        entry.state = state;
        if entry.pose.is_some() {
            effects.push(Effect::Broadcast(FleetEvent::RobotState {
                robot_id: robot_id.clone(),
                state,
                last_seen_ms: entry.last_seen_ms,
            }));
        }
        if state == RobotState::Offline {
            self.stop_teleop(robot_id, now_ms, effects);
            self.end_goal(
                robot_id,
                GoalState::Aborted,
                Some("robot went offline".into()),
                now_ms,
                effects,
            );
            self.pause_missions(Some(robot_id), PAUSE_OFFLINE, now_ms, effects);
        }
    }

    /// Ends the robot's active goal (if any) in `state`; a goal that had been driving the
    /// robot gets one zero velocity so it stops now rather than at its watchdog.
    fn end_goal(
        &mut self,
        robot_id: &RobotId,
        state: GoalState,
        reason: Option<String>,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let Some(record) = self.robots.get_mut(robot_id).and_then(|entry| entry.goal.as_mut())
        else {
            return;
        };
        if record.tracker.take().is_none() {
            return;
        }
        let Some(record) = self.robots.get_mut(robot_id).and_then(|entry| entry.goal.as_mut())
        else {
            return;
        };
        record.status.state = state;
        record.status.reason = reason;
        record.status.updated_ms = now_ms;
        let status = record.status.clone();
        if let Some(entry) = self.robots.get_mut(robot_id) {
            // A robot that reached its target parks there; one stopped on the way (canceled,
            // aborted, preempted) parks where it comes to rest, so the stop comes first.
            entry.parked = match state {
                GoalState::Succeeded => Parked::At([status.goal.x_m, status.goal.y_m]),
                _ => Parked::WhenAtRest,
            };
        }
        match state {
            GoalState::Succeeded => self.counters.goals_succeeded += 1,
            GoalState::Aborted => {
                self.counters.goals_aborted += 1;
                let reason = status.reason.clone().unwrap_or_else(|| "unknown".to_owned());
                *self.aborts_by_reason.entry(reason).or_default() += 1;
            }
            GoalState::Canceled => self.counters.goals_canceled += 1,
            GoalState::Preempted => self.counters.goals_preempted += 1,
            GoalState::Accepted | GoalState::Active => {}
        }
        effects.push(Effect::Broadcast(FleetEvent::Goal { goal: status }));
        if state != GoalState::Preempted {
            self.send_stop(robot_id, now_ms, effects);
        }
    }

    /// Ends the robot's teleop command (if any) with one zero velocity.
    fn stop_teleop(&mut self, robot_id: &RobotId, now_ms: u64, effects: &mut Vec<Effect>) {
        let had_teleop =
            self.robots.get_mut(robot_id).is_some_and(|entry| entry.teleop.take().is_some());
        if had_teleop {
            self.send_stop(robot_id, now_ms, effects);
        }
    }

    /// One zero velocity, so the robot stops now rather than at its watchdog; the robot is
    /// no longer driven.
    fn send_stop(&mut self, robot_id: &RobotId, now_ms: u64, effects: &mut Vec<Effect>) {
        if let Some(entry) = self.robots.get_mut(robot_id) {
            entry.commanded_m_per_s = None;
            entry.in_moving_traffic = false;
            if entry.held_back {
                entry.held_back = false;
                effects.push(Effect::Broadcast(FleetEvent::HeldBack {
                    robot_id: robot_id.clone(),
                    held_back: false,
                }));
            }
        }
        let stop =
            self.velocity_goal(Frame::Floor, 0.0, 0.0, 0.0, self.config.command_ttl_ms, now_ms);
        effects.push(Effect::SendVelocity(robot_id.clone(), stop));
    }
}

impl Fleet {
    /// The entry of `robot_id` if it may take a goal or a velocity now: known, no fleet
    /// e-stop, not a recording played back, online or stale with a pose, and nothing
    /// [`Fleet::robot_refusal`] refuses. The one check goals and teleop make.
    fn commandable(&self, robot_id: &RobotId) -> Result<&RobotEntry, FleetError> {
        let entry =
            self.robots.get(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        if self.estop_engaged {
            return Err(FleetError::Estopped);
        }
        refuse_replay(robot_id, entry)?;
        let unavailable = |reason| FleetError::Unavailable { robot_id: robot_id.clone(), reason };
        if entry.state == RobotState::Offline {
            return Err(unavailable("it is offline"));
        }
        if entry.pose.is_none() {
            return Err(unavailable("no pose yet"));
        }
        match self.robot_refusal(robot_id) {
            Some(refusal) => Err(refusal),
            None => Ok(entry),
        }
    }
}

/// Commands never go to a robot whose latest status says it is a recording played back.
fn refuse_replay(robot_id: &RobotId, entry: &RobotEntry) -> Result<(), FleetError> {
    match &entry.status {
        Some(status) if status.replay => Err(FleetError::Replay(robot_id.clone())),
        _ => Ok(()),
    }
}

impl Fleet {
    fn view(&self, robot_id: &RobotId, entry: &RobotEntry) -> RobotView {
        RobotView {
            parked: self.parked_view(entry),
            ..view(robot_id, entry, &self.config.controller)
        }
    }
}

fn view(robot_id: &RobotId, entry: &RobotEntry, controller: &ControllerConfig) -> RobotView {
    RobotView {
        robot_id: robot_id.clone(),
        state: entry.state,
        last_seen_ms: entry.last_seen_ms,
        pose: entry.pose.clone(),
        truth: entry.truth.clone(),
        status: entry.status.clone(),
        goal: entry.goal.as_ref().map(|record| record.status.clone()),
        footprint_radius_m: entry.limits(controller).footprint_radius_m,
        held_back: entry.held_back,
        contacts: entry.contacts,
        estop_engaged: entry.estop_engaged,
        duplicate_id: entry.incarnations.duplicate(),
        parked: None,
    }
}

/// The presence state `entry`'s pose times and liveliness token give at `now_ms`.
/// The controller of a goal on a robot with `limits`: the goal's own tolerances and timeout
/// over the fleet's defaults, the speeds capped by the robot's.
fn goal_controller(
    config: &FleetConfig,
    limits: &RobotLimits,
    goal: &DriveGoal,
) -> ControllerConfig {
    ControllerConfig {
        tolerance_m: goal.tolerance_m.unwrap_or(config.controller.tolerance_m),
        tolerance_rad: goal.tolerance_rad.unwrap_or(config.controller.tolerance_rad),
        timeout_s: goal.timeout_s.unwrap_or(config.controller.timeout_s),
        ..mission_controller(config, limits)
    }
}

/// The controller of a mission on a robot with `limits`: the fleet's defaults, the speeds
/// capped by the robot's.
fn mission_controller(config: &FleetConfig, limits: &RobotLimits) -> ControllerConfig {
    ControllerConfig {
        v_max_m_per_s: limits.max_speed_m_per_s,
        omega_max_rad_per_s: limits.max_omega_rad_per_s,
        ..config.controller
    }
}

fn presence(config: &FleetConfig, entry: &RobotEntry, now_ms: u64) -> RobotState {
    let stale_ms = (config.stale_after_loops * config.loop_period_s * 1000.0) as u64;
    let since_pose_ms = entry.last_pose_ms.map(|at| now_ms.saturating_sub(at));
    let token_gone_ms = entry.token_lost_ms.map(|at| now_ms.saturating_sub(at));
    match since_pose_ms {
        Some(ms) if ms > config.offline_after_ms => RobotState::Offline,
        _ if !entry.alive => match token_gone_ms {
            Some(ms) if ms <= config.token_grace_ms && entry.state != RobotState::Offline => {
                RobotState::Stale
            }
            _ => RobotState::Offline,
        },
        None => RobotState::Stale,
        Some(ms) if ms > stale_ms => RobotState::Stale,
        Some(_) => RobotState::Online,
    }
}

mod safety;

#[cfg(test)]
mod tests;
