//! The coordinator's pure core: the fleet view, presence, and goal lifecycles.
//!
//! [`Fleet`] is a state machine with no I/O and no clock. The event loop feeds it what zenoh
//! delivered and what the API asked for, with the wall clock `now_ms`, and calls
//! [`Fleet::tick`] once per loop period. It answers with [`Effect`]s: velocity goals and
//! e-stop commands to publish, and [`FleetEvent`]s for WebSocket clients.
//!
//! Presence: `online` while poses arrive; `stale` after 3 loop periods without one; `offline`
//! when the liveliness token is gone or after 1 s without a pose. A robot is never removed.
//!
//! Goals: `accepted → active → succeeded | aborted(reason) | canceled | preempted`; every goal
//! reaches exactly one terminal state. While active, the `drive` P-controller runs each tick on
//! the robot's latest pose and its output goes out as a floor-frame velocity goal with a short
//! ttl and a rising seq.

use std::collections::BTreeMap;

use crate::incarnation::Incarnations;
use drive::{ControllerConfig, GoalPhase, GoalPose, GoalTracker, Pose2};
use proto::{
    DriveGoal, FieldInfo, FleetEvent, FleetSnapshot, Frame, GoalState, GoalStatus, Pose, RobotId,
    RobotState, RobotStatus, RobotView, TeleopRequest, VelocityGoal,
};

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
    /// ttl of the velocity goals the controller sends, ms. Default 150.
    pub command_ttl_ms: u32,
    /// Sender name on velocity goals; unique per coordinator incarnation so that a restarted
    /// coordinator's seq is never "stale" to the robots.
    pub sender: String,
    /// Controller defaults (a goal's own tolerances and timeout override them).
    pub controller: ControllerConfig,
}

impl FleetConfig {
    /// Defaults on `field`, with `sender`.
    pub fn new(field: FieldInfo, sender: String) -> Self {
        Self {
            field,
            loop_period_s: 0.025,
            stale_after_loops: 3.0,
            offline_after_ms: 1_000,
            command_ttl_ms: 150,
            sender,
            controller: ControllerConfig { timeout_s: 30.0, ..ControllerConfig::default() },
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
}

#[derive(Debug, Clone)]
struct GoalRecord {
    status: GoalStatus,
    /// Present while the goal is active.
    tracker: Option<GoalTracker>,
}

#[derive(Debug, Clone)]
struct RobotEntry {
    pose: Option<Pose>,
    truth: Option<Pose>,
    status: Option<RobotStatus>,
    last_pose_ms: Option<u64>,
    last_seen_ms: Option<u64>,
    alive: bool,
    state: RobotState,
    goal: Option<GoalRecord>,
    /// The robot-service runs heard under this id (duplicate detection).
    incarnations: Incarnations,
    /// The coordinator holds this robot's own e-stop engaged.
    estop_engaged: bool,
}

impl RobotEntry {
    fn new() -> Self {
        Self {
            pose: None,
            truth: None,
            status: None,
            last_pose_ms: None,
            last_seen_ms: None,
            alive: false,
            state: RobotState::Offline,
            goal: None,
            incarnations: Incarnations::default(),
            estop_engaged: false,
        }
    }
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
    /// Robots flagged now as published by two processes (a gauge, filled by
    /// [`Fleet::counters`]).
    pub duplicate_id_robots: u64,
}

/// The fleet's state.
#[derive(Debug, Clone)]
pub struct Fleet {
    config: FleetConfig,
    robots: BTreeMap<RobotId, RobotEntry>,
    estop_engaged: bool,
    next_goal_id: u64,
    next_seq: u64,
    pending_poses: BTreeMap<RobotId, Pose>,
    pending_truths: BTreeMap<RobotId, Pose>,
    counters: FleetCounters,
}

impl Fleet {
    /// An empty fleet.
    pub fn new(config: FleetConfig) -> Self {
        Self {
            config,
            robots: BTreeMap::new(),
            estop_engaged: false,
            next_goal_id: 1,
            next_seq: 1,
            pending_poses: BTreeMap::new(),
            pending_truths: BTreeMap::new(),
            counters: FleetCounters::default(),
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
    /// Number of robots ever seen.
    pub fn robot_count(&self) -> usize {
        self.robots.len()
    }

    /// An odometry pose arrived.
    pub fn on_pose(&mut self, pose: Pose, now_ms: u64) -> Vec<Effect> {
        self.counters.poses += 1;
        let entry = self.robots.entry(pose.robot_id.clone()).or_insert_with(RobotEntry::new);
        entry.last_pose_ms = Some(now_ms);
        entry.last_seen_ms = Some(now_ms);
        entry.incarnations.observe(pose.incarnation, now_ms);
        entry.pose = Some(pose.clone());
        self.pending_poses.insert(pose.robot_id.clone(), pose.clone());
        let mut effects = Vec::new();
        self.update_presence(&pose.robot_id, now_ms, &mut effects);
        effects
    }

    /// A ground-truth pose arrived (simulated robots).
    pub fn on_truth(&mut self, truth: Pose) {
        let entry = self.robots.entry(truth.robot_id.clone()).or_insert_with(RobotEntry::new);
        entry.truth = Some(truth.clone());
        self.pending_truths.insert(truth.robot_id.clone(), truth);
    }

    /// A status arrived.
    pub fn on_status(&mut self, status: RobotStatus, now_ms: u64) -> Vec<Effect> {
        let entry = self.robots.entry(status.robot_id.clone()).or_insert_with(RobotEntry::new);
        entry.last_seen_ms = Some(now_ms);
        entry.incarnations.observe(status.incarnation, now_ms);
        entry.status = Some(status.clone());
        vec![Effect::Broadcast(FleetEvent::Status { status })]
    }

    /// A liveliness token appeared (`alive`) or disappeared.
    pub fn on_alive(&mut self, robot_id: RobotId, alive: bool, now_ms: u64) -> Vec<Effect> {
        let entry = self.robots.entry(robot_id.clone()).or_insert_with(RobotEntry::new);
        entry.alive = alive;
        if alive {
            entry.last_seen_ms.get_or_insert(now_ms);
        }
        let mut effects = Vec::new();
        self.update_presence(&robot_id, now_ms, &mut effects);
        effects
    }

    /// Accepts a goal for `robot_id`, preempting any active one, and runs the first control
    /// step at once (no waiting for the next tick).
    pub fn set_goal(
        &mut self,
        robot_id: &RobotId,
        goal: DriveGoal,
        now_ms: u64,
    ) -> Result<(GoalStatus, Vec<Effect>), FleetError> {
        goal.validate_in_field(self.config.field.width_m, self.config.field.height_m)?;
        if self.estop_engaged {
            return Err(FleetError::Estopped);
        }
        let entry =
            self.robots.get(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        if entry.state == RobotState::Offline {
            return Err(FleetError::Unavailable {
                robot_id: robot_id.clone(),
                reason: "it is offline",
            });
        }
        if entry.pose.is_none() {
            return Err(FleetError::Unavailable {
                robot_id: robot_id.clone(),
                reason: "no pose yet",
            });
        }
        if let Some(refusal) = self.robot_refusal(robot_id) {
            return Err(refusal);
        }
        let controller = ControllerConfig {
            tolerance_m: goal.tolerance_m.unwrap_or(self.config.controller.tolerance_m),
            tolerance_rad: goal.tolerance_rad.unwrap_or(self.config.controller.tolerance_rad),
            timeout_s: goal.timeout_s.unwrap_or(self.config.controller.timeout_s),
            ..self.config.controller
        };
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
            entry.goal = Some(GoalRecord { status: status.clone(), tracker: Some(tracker) });
        }
        self.step_goal(robot_id, 0.0, now_ms, &mut effects);
        Ok((status, effects))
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

    /// A direct teleop velocity: preempts any active goal and is forwarded with its ttl.
    pub fn teleop(
        &mut self,
        robot_id: &RobotId,
        request: TeleopRequest,
        now_ms: u64,
    ) -> Result<(VelocityGoal, Vec<Effect>), FleetError> {
        proto::Validate::validate(&request)?;
        if self.estop_engaged {
            return Err(FleetError::Estopped);
        }
        if !self.robots.contains_key(robot_id) {
            return Err(FleetError::UnknownRobot(robot_id.clone()));
        }
        if let Some(refusal) = self.robot_refusal(robot_id) {
            return Err(refusal);
        }
        let mut effects = Vec::new();
        self.end_goal(robot_id, GoalState::Preempted, Some("teleop".into()), now_ms, &mut effects);
        let goal = self.velocity_goal(
            request.frame,
            request.vx_m_per_s,
            request.vy_m_per_s,
            request.omega_rad_per_s,
            request.ttl_ms,
            now_ms,
        );
        effects.push(Effect::SendVelocity(robot_id.clone(), goal.clone()));
        Ok((goal, effects))
    }

    /// Engages or releases the fleet e-stop. Engaging aborts every active goal.
    pub fn set_estop(&mut self, engaged: bool, now_ms: u64) -> Vec<Effect> {
        let mut effects = vec![Effect::SendEstop(engaged)];
        if engaged != self.estop_engaged {
            self.estop_engaged = engaged;
            effects.push(Effect::Broadcast(FleetEvent::Estop { engaged }));
        }
        if engaged {
            let ids: Vec<RobotId> = self.robots.keys().cloned().collect();
            for robot_id in ids {
                self.end_goal(
                    &robot_id,
                    GoalState::Aborted,
                    Some("fleet e-stop".into()),
                    now_ms,
                    &mut effects,
                );
            }
        }
        effects
    }

    /// One loop period: presence, controller steps, the batched poses.
    pub fn tick(&mut self, now_ms: u64, dt_s: f64) -> Vec<Effect> {
        let mut effects = Vec::new();
        let ids: Vec<RobotId> = self.robots.keys().cloned().collect();
        for robot_id in &ids {
            self.update_presence(robot_id, now_ms, &mut effects);
            self.step_goal(robot_id, dt_s, now_ms, &mut effects);
        }
        if !self.pending_poses.is_empty() || !self.pending_truths.is_empty() {
            let poses = std::mem::take(&mut self.pending_poses).into_values().collect();
            let truths = std::mem::take(&mut self.pending_truths).into_values().collect();
            effects.push(Effect::Broadcast(FleetEvent::Poses { poses, truths }));
        }
        effects
    }

    /// One robot's view.
    pub fn robot(&self, robot_id: &RobotId) -> Option<RobotView> {
        self.robots.get(robot_id).map(|entry| view(robot_id, entry))
    }

    /// Every robot, sorted by id.
    pub fn robots(&self) -> Vec<RobotView> {
        self.robots.iter().map(|(id, entry)| view(id, entry)).collect()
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
        }
    }

    fn update_presence(&mut self, robot_id: &RobotId, now_ms: u64, effects: &mut Vec<Effect>) {
        let stale_ms = (self.config.stale_after_loops * self.config.loop_period_s * 1000.0) as u64;
        let offline_after_ms = self.config.offline_after_ms;
        let Some(entry) = self.robots.get_mut(robot_id) else { return };
        let since_pose_ms = entry.last_pose_ms.map(|at| now_ms.saturating_sub(at));
        let state = match since_pose_ms {
            _ if !entry.alive => RobotState::Offline,
            None => RobotState::Stale,
            Some(ms) if ms > offline_after_ms => RobotState::Offline,
            Some(ms) if ms > stale_ms => RobotState::Stale,
            Some(_) => RobotState::Online,
        };
        if state == entry.state {
            return;
        }
        entry.state = state;
        effects.push(Effect::Broadcast(FleetEvent::RobotState {
            robot_id: robot_id.clone(),
            state,
            last_seen_ms: entry.last_seen_ms,
        }));
        if state == RobotState::Offline {
            self.end_goal(
                robot_id,
                GoalState::Aborted,
                Some("robot went offline".into()),
                now_ms,
                effects,
            );
        }
    }

    fn step_goal(&mut self, robot_id: &RobotId, dt_s: f64, now_ms: u64, effects: &mut Vec<Effect>) {
        let Some(entry) = self.robots.get_mut(robot_id) else { return };
        let (Some(pose), Some(record)) = (entry.pose.as_ref(), entry.goal.as_mut()) else { return };
        let Some(tracker) = record.tracker.as_mut() else { return };
        let estimate = Pose2::new(pose.x_m, pose.y_m, pose.heading_rad);
        let output = tracker.step(&estimate, dt_s);
        record.status.distance_m = Some(output.distance_m);
        record.status.heading_error_rad = Some(output.heading_error_rad);
        let (state, reason) = match output.phase {
            GoalPhase::Active => (GoalState::Active, None),
            GoalPhase::Succeeded => (GoalState::Succeeded, None),
            GoalPhase::Aborted(reason) => (GoalState::Aborted, Some(reason.to_string())),
        };
        let changed = record.status.state != state;
        if state.is_terminal() {
            self.end_goal(robot_id, state, reason, now_ms, effects);
            return;
        }
        if changed {
            record.status.state = state;
            record.status.updated_ms = now_ms;
            effects.push(Effect::Broadcast(FleetEvent::Goal { goal: record.status.clone() }));
        }
        let command = output.command_floor;
        let ttl_ms = self.config.command_ttl_ms;
        let goal = self.velocity_goal(
            Frame::Floor,
            command.vx_m_per_s,
            command.vy_m_per_s,
            command.omega_rad_per_s,
            ttl_ms,
            now_ms,
        );
        effects.push(Effect::SendVelocity(robot_id.clone(), goal));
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
        record.status.state = state;
        record.status.reason = reason;
        record.status.updated_ms = now_ms;
        let status = record.status.clone();
        match state {
            GoalState::Succeeded => self.counters.goals_succeeded += 1,
            GoalState::Aborted => self.counters.goals_aborted += 1,
            GoalState::Canceled => self.counters.goals_canceled += 1,
            GoalState::Preempted => self.counters.goals_preempted += 1,
            GoalState::Accepted | GoalState::Active => {}
        }
        effects.push(Effect::Broadcast(FleetEvent::Goal { goal: status }));
        if state != GoalState::Preempted {
            let stop =
                self.velocity_goal(Frame::Floor, 0.0, 0.0, 0.0, self.config.command_ttl_ms, now_ms);
            effects.push(Effect::SendVelocity(robot_id.clone(), stop));
        }
    }
}

fn view(robot_id: &RobotId, entry: &RobotEntry) -> RobotView {
    RobotView {
        robot_id: robot_id.clone(),
        state: entry.state,
        last_seen_ms: entry.last_seen_ms,
        pose: entry.pose.clone(),
        truth: entry.truth.clone(),
        status: entry.status.clone(),
        goal: entry.goal.as_ref().map(|record| record.status.clone()),
        estop_engaged: entry.estop_engaged,
        duplicate_id: entry.incarnations.duplicate(),
    }
}

mod safety;

#[cfg(test)]
mod tests;
