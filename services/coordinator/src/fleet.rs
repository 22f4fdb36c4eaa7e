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
//!
//! The core is split by concern, one module each, over the one [`Fleet`] and its robots'
//! entries (one part of an entry per concern): `presence` (what robots publish, their state,
//! the pose batches, leaving the view), `goals` (goal life cycles, the checks a target
//! passes, the goal tracker's step), `teleop`, `missions`, `parking` (idle robots and their
//! spots), `safety` (the fleet and robot e-stops, hardware faults, who may take commands),
//! `motion` (the motion path: intents, plan, commands) and [`durable`] (what a restart
//! keeps). This module holds the types, the configuration, the errors, the effects, the
//! top-level [`Fleet::tick`] and the views.

use std::collections::BTreeMap;
use std::sync::Arc;

use drive::ControllerConfig;
use proto::{
    FleetEvent, FleetSnapshot, GoalState, MissionState, Pose, RobotId, RobotView, SetPose,
    VelocityGoal,
};

use crate::avoidance::{Avoidance, AvoidanceConfig};
use crate::route::{Router, Standing};
use site::Site;

pub mod durable;
mod goals;
mod missions;
mod motion;
mod parking;
mod presence;
mod robot_map;
mod safety;
mod teleop;

use goals::GoalRecord;
use motion::MotionState;
use parking::Parking;
use presence::Presence;
use robot_map::RobotMap;
use teleop::TeleopCommand;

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
    /// The site robots drive on: goals and waypoints must fit on it, routes go round its
    /// obstacles and keepout zones, avoidance keeps clear of them, its zones cap speeds.
    pub site: Arc<Site>,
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
    /// Defaults on `site`, with `sender`.
    pub fn new(site: Arc<Site>, sender: String) -> Self {
        Self {
            site,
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
    /// A target (or waypoint, or reset pose) where this robot's footprint would cross the
    /// wall or overlap an obstacle or a keepout zone, which it names (it depends on the
    /// robot's published footprint, so it is a conflict with the robot, not a bad body).
    #[error("this robot's footprint does not fit there: {0}")]
    TargetBlocked(site::Blocked),
    /// No route round the site's obstacles and keepout zones reaches the target.
    #[error(transparent)]
    NoRoute(site::PlanError),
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

/// One robot as the core knows it, one part per concern (each owned by its module).
#[derive(Debug, Clone)]
struct RobotEntry {
    /// What the robot publishes, when it was heard, and its presence state ([`presence`]).
    presence: Presence,
    /// Its current or last goal ([`goals`]).
    goal: Option<GoalRecord>,
    /// The teleop command in force ([`teleop`]).
    teleop: Option<TeleopCommand>,
    /// The robot's current or last mission ([`missions`]).
    mission: Option<u64>,
    /// Where its last goal or mission left it, and a pose reset on its way ([`parking`]).
    parking: Parking,
    /// What the coordinator last commanded it, and how the last plan saw it ([`motion`]).
    motion: MotionState,
    /// The coordinator holds this robot's own e-stop engaged ([`safety`]).
    estop_engaged: bool,
}

impl RobotEntry {
    fn new() -> Self {
        Self {
            presence: Presence::new(),
            goal: None,
            teleop: None,
            mission: None,
            parking: Parking::new(),
            motion: MotionState::default(),
            estop_engaged: false,
        }
    }

    /// The robot's limits and footprint, from its published configuration.
    fn limits(&self, controller: &ControllerConfig) -> RobotLimits {
        let config = self.presence.status.as_ref().map(|status| &status.config);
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
    /// Contact events robots reported with one of the site's static obstacles.
    pub contacts_obstacle: u64,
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
    /// Routes round the site's obstacles and keepout zones (their search buffers).
    planner: site::Planner,
    /// The route each robot heading somewhere follows round the site
    /// ([`motion::SiteRoute`]).
    site_routes: BTreeMap<RobotId, motion::SiteRoute>,
    /// Robots whose route changed in the plan, told to clients with the commands.
    routes_changed: Vec<RobotId>,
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
            planner: site::Planner::default(),
            site_routes: BTreeMap::new(),
            routes_changed: Vec::new(),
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
        self.robots.values().filter(|entry| entry.presence.pose.is_some()).count()
    }

    /// Number of robots that avoidance held back in the last plan.
    pub fn held_back_count(&self) -> usize {
        self.robots.values().filter(|entry| entry.motion.held_back).count()
    }

    /// Aborted goals by reason, in reason order.
    pub fn aborts_by_reason(&self) -> Vec<(String, u64)> {
        self.aborts_by_reason.iter().map(|(reason, n)| (reason.clone(), *n)).collect()
    }

    /// Contact events per robot, in id order.
    pub fn contacts_by_robot(&self) -> Vec<(RobotId, u64)> {
        self.robots.iter().map(|(id, entry)| (id.clone(), entry.presence.contacts)).collect()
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
            let driven = self
                .robots
                .get(robot_id)
                .is_some_and(|entry| entry.motion.commanded_m_per_s.is_some());
            if driven {
                self.send_stop(robot_id, now_ms, &mut effects);
            }
        }
        effects
    }

    /// The coordinator stops and its state is durable: robots it drives get one zero
    /// velocity and teleop commands end, but goals and missions are kept as they are, for
    /// the next start to continue ([`Fleet::restore`]).
    pub fn stop_keeping_state(&mut self, now_ms: u64) -> Vec<Effect> {
        let mut effects = Vec::new();
        let ids: Vec<RobotId> = self.robots.keys().cloned().collect();
        for robot_id in &ids {
            self.stop_teleop(robot_id, now_ms, &mut effects);
            let driven = self
                .robots
                .get(robot_id)
                .is_some_and(|entry| entry.motion.commanded_m_per_s.is_some());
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
        self.update_presences(now_ms, &mut effects);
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
            .filter(|entry| entry.presence.pose.is_some())
            .map(|entry| self.view(robot_id, entry))
    }

    /// Every listed robot (one that has sent a pose), sorted by id.
    pub fn robots(&self) -> Vec<RobotView> {
        self.robots
            .iter()
            .filter(|(_, entry)| entry.presence.pose.is_some())
            .map(|(id, entry)| self.view(id, entry))
            .collect()
    }

    /// The whole fleet.
    pub fn snapshot(&self, now_ms: u64) -> FleetSnapshot {
        FleetSnapshot {
            robots: self.robots(),
            field: self.config.site.field_info(),
            estop_engaged: self.estop_engaged,
            loop_period_s: self.config.loop_period_s,
            server_time_ms: now_ms,
        }
    }
}

impl Fleet {
    fn view(&self, robot_id: &RobotId, entry: &RobotEntry) -> RobotView {
        RobotView {
            parked: self.parked_view(entry),
            route: self.route_view(robot_id),
            ..view(robot_id, entry, &self.config.controller)
        }
    }
}

fn view(robot_id: &RobotId, entry: &RobotEntry, controller: &ControllerConfig) -> RobotView {
    let presence = &entry.presence;
    RobotView {
        robot_id: robot_id.clone(),
        state: presence.state,
        last_seen_ms: presence.last_seen_ms,
        pose: presence.pose.clone(),
        truth: presence.truth.clone(),
        status: presence.status.clone(),
        goal: entry.goal.as_ref().map(|record| record.status.clone()),
        footprint_radius_m: entry.limits(controller).footprint_radius_m,
        held_back: entry.motion.held_back,
        contacts: presence.contacts,
        estop_engaged: entry.estop_engaged,
        duplicate_id: presence.incarnations.duplicate(),
        parked: None,
        route: Vec::new(),
    }
}

#[cfg(test)]
mod tests;
