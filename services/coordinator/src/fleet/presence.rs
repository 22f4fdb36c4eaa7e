//! Presence: what each robot publishes (poses, ground truths, statuses, contact events, its
//! liveliness token) and when it was last heard; its state (`online`, `stale`, `offline`, as
//! the docs of [`super`] say) and what a change of it ends; the pose batches WebSocket clients
//! get; and robots leaving the fleet view (removed, expired, not back after a restore).

use proto::{
    ContactEvent, ContactWith, FleetEvent, GoalState, MissionState, Pose, RobotId, RobotState,
    RobotStatus,
};

use super::{
    Effect, Fleet, FleetConfig, FleetError, NOT_BACK_REASON, PAUSE_OFFLINE, ROBOT_REMOVED_REASON,
    RobotEntry,
};
use crate::incarnation::Incarnations;

/// What the fleet hears from one robot, and its presence state.
#[derive(Debug, Clone)]
pub(super) struct Presence {
    /// Its latest pose; a robot is listed from its first one on.
    pub(super) pose: Option<Pose>,
    /// Its latest ground-truth pose (simulated robots).
    pub(super) truth: Option<Pose>,
    /// The pose batch ([`Fleet::batch`]) that holds this robot's pose, and the one that holds
    /// its truth: a second one in the same batch sends the batch first.
    pub(super) pose_batch: Option<u64>,
    pub(super) truth_batch: Option<u64>,
    /// Its latest status (its configuration, limits, e-stop and faults).
    pub(super) status: Option<RobotStatus>,
    pub(super) last_pose_ms: Option<u64>,
    pub(super) last_seen_ms: Option<u64>,
    /// Whether its liveliness token is there.
    pub(super) alive: bool,
    /// When the liveliness token went (cleared when it comes back).
    pub(super) token_lost_ms: Option<u64>,
    pub(super) state: RobotState,
    /// Contact events received from the robot.
    pub(super) contacts: u64,
    /// The robot-service runs heard under this id (duplicate detection).
    pub(super) incarnations: Incarnations,
    /// Restored from a store and its status not heard since: its goal's and mission's
    /// controllers are rebuilt with its own limits when it is ([`Fleet::rebuild_controllers`]).
    pub(super) recovering: bool,
}

impl Presence {
    /// A robot never heard from.
    pub(super) fn new() -> Self {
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
            state: RobotState::Offline,
            contacts: 0,
            incarnations: Incarnations::default(),
            recovering: false,
        }
    }

    /// The presence state the pose times and liveliness token give at `now_ms`.
    fn state_at(&self, config: &FleetConfig, now_ms: u64) -> RobotState {
        let stale_ms = (config.stale_after_loops * config.loop_period_s * 1000.0) as u64;
        let since_pose_ms = self.last_pose_ms.map(|at| now_ms.saturating_sub(at));
        let token_gone_ms = self.token_lost_ms.map(|at| now_ms.saturating_sub(at));
        match since_pose_ms {
            Some(ms) if ms > config.offline_after_ms => RobotState::Offline,
            _ if !self.alive => match token_gone_ms {
                Some(ms) if ms <= config.token_grace_ms && self.state != RobotState::Offline => {
                    RobotState::Stale
                }
                _ => RobotState::Offline,
            },
            None => RobotState::Stale,
            Some(ms) if ms > stale_ms => RobotState::Stale,
            Some(_) => RobotState::Online,
        }
    }
}

/// Marks a robot's sample as joining the pending batch `batch`, whose number `mark` keeps.
/// True when the robot already has a sample of that kind in it: the caller then sends the
/// batch first (which numbers the next one `batch + 1`), so the sample goes into that one.
fn join_batch(mark: &mut Option<u64>, batch: u64) -> bool {
    let second = *mark == Some(batch);
    *mark = Some(batch + u64::from(second));
    second
}

impl Fleet {
    /// An odometry pose arrived.
    pub fn on_pose(&mut self, pose: Pose, now_ms: u64) -> Vec<Effect> {
        // One lookup per sample, and the id cloned only for a new robot: this runs 40 times
        // a second per robot.
        let entry = self.robots.get_or_insert_with(&pose.robot_id, RobotEntry::new);
        self.counters.poses += 1;
        // A batch holds one pose per robot: a second one sends the batch first, so a client
        // that keeps up sees every pose.
        let second_in_batch = join_batch(&mut entry.presence.pose_batch, self.batch);
        entry.presence.last_pose_ms = Some(now_ms);
        entry.presence.last_seen_ms = Some(now_ms);
        entry.presence.incarnations.observe(pose.incarnation, now_ms);
        if entry.parking.reset_pending.as_mut().is_some_and(|pending| pending.seen_in(&pose)) {
            entry.parking.reset_pending = None;
        }
        // The first pose lists the robot: the status that came before it goes out now.
        let first_status = match entry.presence.pose.replace(pose.clone()) {
            None => entry.presence.status.clone(),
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
        let second_in_batch = join_batch(&mut entry.presence.truth_batch, self.batch);
        entry.presence.truth = Some(truth.clone());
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
        let presence = &mut entry.presence;
        presence.last_seen_ms = Some(now_ms);
        presence.incarnations.observe(status.incarnation, now_ms);
        let was_faulted = presence.status.as_ref().is_some_and(|old| old.hardware_fault.is_some());
        presence.status = Some(status.clone());
        let recovering = std::mem::take(&mut presence.recovering);
        if recovering {
            self.rebuild_controllers(&status.robot_id);
        }
        let mut effects = Vec::new();
        if let Some(fault) = status.hardware_fault.as_deref()
            && !was_faulted
        {
            self.on_hardware_fault(&status.robot_id, fault, now_ms, &mut effects);
        }
        let listed =
            self.robots.get(&status.robot_id).is_some_and(|entry| entry.presence.pose.is_some());
        // A robot is listed from its first pose on (which sends this status then).
        if listed {
            effects.push(Effect::Broadcast(FleetEvent::Status { status: Box::new(status) }));
        }
        effects
    }

    /// A contact event arrived: counted for the robot and broadcast.
    pub fn on_contact(&mut self, contact: ContactEvent) -> Vec<Effect> {
        let entry = self.robots.get_or_insert_with(&contact.robot_id, RobotEntry::new);
        entry.presence.contacts += 1;
        match contact.with {
            ContactWith::Robot => self.counters.contacts_robot += 1,
            ContactWith::Wall => self.counters.contacts_wall += 1,
            ContactWith::Obstacle => self.counters.contacts_obstacle += 1,
        }
        vec![Effect::Broadcast(FleetEvent::Contact { contact })]
    }

    /// A liveliness token appeared (`alive`) or disappeared.
    pub fn on_alive(&mut self, robot_id: RobotId, alive: bool, now_ms: u64) -> Vec<Effect> {
        let entry = self.robots.get_or_insert_with(&robot_id, RobotEntry::new);
        let presence = &mut entry.presence;
        presence.token_lost_ms = match (presence.alive, alive) {
            (true, false) => Some(now_ms),
            (_, true) => None,
            (false, false) => presence.token_lost_ms,
        };
        presence.alive = alive;
        if alive {
            presence.last_seen_ms.get_or_insert(now_ms);
        }
        let mut effects = Vec::new();
        self.update_presence(&robot_id, now_ms, &mut effects);
        effects
    }

    /// Removes an offline robot from the fleet view (an operator took it off the field): it
    /// is no longer an obstacle to the others. A robot that comes back is listed again.
    pub fn remove_robot(&mut self, robot_id: &RobotId) -> Result<Vec<Effect>, FleetError> {
        let entry =
            self.robots.get(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        if entry.presence.state != RobotState::Offline {
            return Err(FleetError::NotOffline(robot_id.clone()));
        }
        let mut effects = Vec::new();
        self.forget_robot(robot_id, 0, &mut effects);
        Ok(effects)
    }

    /// Takes `robot_id` out of the fleet view: its mission ends (aborted,
    /// [`ROBOT_REMOVED_REASON`]), its pending poses go, and clients hear `robot_removed`
    /// (when it was listed). What it sends is dropped: the robot is gone.
    pub(super) fn forget_robot(
        &mut self,
        robot_id: &RobotId,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let listed = self.robots.get(robot_id).is_some_and(|entry| entry.presence.pose.is_some());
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
    pub(super) fn expired_robots(&self, now_ms: u64) -> Vec<RobotId> {
        let Some(expiry_ms) = self.config.offline_expiry_ms else { return Vec::new() };
        self.robots
            .iter()
            .filter(|(_, entry)| {
                entry.presence.state == RobotState::Offline
                    && !self.has_open_mission(entry)
                    // A held e-stop stays latched for the robot's return.
                    && !entry.estop_engaged
                    && entry
                        .presence
                        .last_seen_ms
                        .is_none_or(|seen_ms| now_ms.saturating_sub(seen_ms) >= expiry_ms)
            })
            .map(|(robot_id, _)| robot_id.clone())
            .collect()
    }

    /// Every robot whose presence state changes at `now_ms` takes it ([`Fleet::update_presence`]).
    pub(super) fn update_presences(&mut self, now_ms: u64, effects: &mut Vec<Effect>) {
        // Only the robots whose state changes are named (and their ids cloned): the walk
        // runs 40 times a second over the whole fleet.
        let changed: Vec<RobotId> = self
            .robots
            .iter()
            .filter(|(_, entry)| {
                entry.presence.state_at(&self.config, now_ms) != entry.presence.state
            })
            .map(|(robot_id, _)| robot_id.clone())
            .collect();
        for robot_id in &changed {
            self.update_presence(robot_id, now_ms, effects);
        }
    }

    /// The robot takes the presence state of `now_ms`; a change is broadcast (for a listed
    /// robot), and going offline ends its teleop command and goal and pauses its mission.
    pub(super) fn update_presence(
        &mut self,
        robot_id: &RobotId,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let Some(entry) = self.robots.get_mut(robot_id) else { return };
        let presence = &mut entry.presence;
        let state = presence.state_at(&self.config, now_ms);
        if state == presence.state {
            return;
        }
        presence.state = state;
        if presence.pose.is_some() {
            effects.push(Effect::Broadcast(FleetEvent::RobotState {
                robot_id: robot_id.clone(),
                state,
                last_seen_ms: presence.last_seen_ms,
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

    /// The grace after a restore is over: robots restored that have not come back (no
    /// pose) are offline as any other: their goals end, their running missions pause.
    pub(super) fn end_recovery(&mut self, now_ms: u64, effects: &mut Vec<Effect>) {
        let missing: Vec<RobotId> = self
            .robots
            .iter()
            .filter(|(_, entry)| entry.presence.pose.is_none())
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
}
