//! Missions in the fleet: their life cycles, the fleet queue and dispatch, and the pose reset.
//!
//! A mission is `queued` (fleet dispatch, no idle robot), then `accepted` by a robot, `active`
//! while the robot drives it ([`crate::mission::MissionCore`] gives the preferred velocity
//! on the one motion path, [`Fleet::drive`]), `paused` and back, and ends in exactly one of
//! `succeeded`, `aborted`, `canceled`, `preempted`. Every change is a
//! [`FleetEvent::Mission`].
//!
//! - A goal, a teleop command or a new mission for the robot preempts its mission.
//! - The fleet e-stop pauses active missions (reason `estop`); a robot going offline pauses
//!   its mission (reason `robot_offline`). They resume only when asked (`resume`), once the
//!   e-stop is released and the robot is back.
//! - A paused robot is not driven: it gets one zero velocity and is an obstacle to the others.
//! - Dispatch (each tick and on submission): the queue's first mission (highest priority,
//!   FIFO among equals) goes to the idle robot with the shortest estimated time to its first
//!   waypoint (the length of its route round the site over the robot's speed; routes are
//!   planned for the [`DISPATCH_ROUTED`] idle robots nearest in a straight line). Idle: online, with a pose, no active goal,
//!   teleop or mission, its own e-stop released, and the fleet e-stop released.
//! - Ended missions are kept for `GET /api/missions`, at most [`MAX_KEPT_ENDED_MISSIONS`].

use drive::ControllerConfig;
use proto::{
    FleetEvent, GoalState, MAX_MISSION_WAYPOINTS, MAX_QUEUED_MISSIONS, MissionAppend,
    MissionRequest, MissionState, MissionStatus, Pose, PoseReset, ProtoError, RobotId, RobotState,
    SetPose, Waypoint,
};

use super::parking::{
    Against, Parked, PendingReset, RESET_PENDING_POSES, check_footprint_fits, spot_inside,
};
use super::{Effect, Fleet, FleetConfig, FleetError, RobotEntry, RobotLimits};
use crate::mission::{Finish, MissionCore};

/// Ended missions kept for listing; the oldest go first.
pub const MAX_KEPT_ENDED_MISSIONS: usize = 256;
/// Fastest a robot may move for its pose to be reset, m/s.
pub const POSE_RESET_MAX_SPEED_M_PER_S: f64 = 0.02;
/// Fastest a robot may turn for its pose to be reset, rad/s.
pub const POSE_RESET_MAX_OMEGA_RAD_PER_S: f64 = 0.05;

/// Pause reason given by `POST …/mission/pause`.
pub const PAUSE_REQUESTED: &str = "requested";
/// Pause reason of the fleet e-stop.
pub const PAUSE_ESTOP: &str = "estop";
/// Pause reason of a robot that went offline.
pub const PAUSE_OFFLINE: &str = "robot_offline";
/// Pause reason of a robot whose status names a hardware fault (a silent or disconnected
/// motor controller, its e-stop input).
pub const PAUSE_HARDWARE: &str = "hardware_fault";

/// A mission request the fleet refuses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MissionError {
    /// A refusal shared with goals (unknown robot, offline, e-stop, outside the field).
    #[error(transparent)]
    Fleet(#[from] FleetError),
    /// The robot never had a mission.
    #[error("robot `{0}` has no mission")]
    NoMission(RobotId),
    /// No mission with this id.
    #[error("no mission {0}")]
    UnknownMission(u64),
    /// The update id is not above the mission's.
    #[error("mission_update_id {given} is stale; the mission is at {current}")]
    StaleUpdate {
        /// The id given.
        given: u64,
        /// The mission's.
        current: u64,
    },
    /// The mission is not in a state that allows this.
    #[error("mission {mission_id} is {}; cannot {action}", state.as_str())]
    WrongState {
        /// The mission.
        mission_id: u64,
        /// Its state.
        state: MissionState,
        /// What was asked.
        action: &'static str,
    },
    /// The fleet queue is full.
    #[error("the mission queue is full ({MAX_QUEUED_MISSIONS} missions)")]
    QueueFull,
    /// An append would exceed the waypoint cap.
    #[error("a mission holds at most {MAX_MISSION_WAYPOINTS} waypoints; this would make {0}")]
    TooManyWaypoints(usize),
    /// The robot moves too fast for a pose reset.
    #[error(
        "robot `{robot_id}` moves at {speed_m_per_s:.3} m/s, {omega_rad_per_s:.3} rad/s; a pose reset needs it still"
    )]
    Moving {
        /// The robot.
        robot_id: RobotId,
        /// Its speed.
        speed_m_per_s: f64,
        /// Its turn rate.
        omega_rad_per_s: f64,
    },
    /// The robot is busy (active goal, teleop or mission).
    #[error("robot `{0}` is driving a goal, a mission or teleop")]
    Busy(RobotId),
}

/// One mission: its public status and, once it runs on a robot, its core.
#[derive(Debug, Clone)]
pub(super) struct MissionRecord {
    pub(super) status: MissionStatus,
    pub(super) core: Option<MissionCore>,
}

/// Dispatch plans routes for at most this many idle robots, the nearest in a straight line
/// (a route is never shorter than the straight line, so the search stops early when the next
/// robot's straight line is longer than the best route).
pub const DISPATCH_ROUTED: usize = 8;

/// An idle robot dispatch considers for a mission.
struct Candidate {
    /// The time in a straight line to the first waypoint, s.
    straight_s: f64,
    speed_m_per_s: f64,
    from_m: [f64; 2],
    radius_m: f64,
    robot_id: RobotId,
}

impl Fleet {
    /// Validates a mission's waypoints and checks that each lies on the field (`x_m` in
    /// `[0, width]`, `y_m` in `[0, height]`, the bounds the OpenAPI document states): a bad
    /// body, 422, whatever the robot.
    fn check_on_field(&self, waypoints: &[Waypoint]) -> Result<(), FleetError> {
        let field = self.config.site.field_info();
        for waypoint in waypoints {
            proto::Validate::validate(waypoint)?;
            check_point_on_field(waypoint.x_m, waypoint.y_m, field)?;
        }
        Ok(())
    }

    /// Every waypoint keeps a footprint of `radius_m` on the site (inside its wall, clear of
    /// its obstacles and keepout zones) and clear of every robot (but `robot_id`, the
    /// mission's own) that will not move out of the way. It depends on the robot's published
    /// footprint and the fleet, so a refusal is a conflict (409 `target_in_wall`,
    /// `target_in_obstacle`, `target_in_keepout` or `target_occupied`, as for goals), not a
    /// bad body.
    fn check_waypoints_clear(
        &self,
        robot_id: Option<&RobotId>,
        waypoints: &[Waypoint],
        radius_m: f64,
    ) -> Result<(), FleetError> {
        let against = match robot_id {
            Some(_) => Against::StayingPut,
            None => Against::StayingPutUndispatchable,
        };
        for waypoint in waypoints {
            check_footprint_fits(waypoint.x_m, waypoint.y_m, radius_m, &self.config.site)?;
            self.check_clear_of_standing(
                robot_id,
                [waypoint.x_m, waypoint.y_m],
                radius_m,
                against,
            )?;
        }
        Ok(())
    }

    fn new_mission(&mut self, request: MissionRequest, now_ms: u64) -> u64 {
        let mission_id = self.next_mission_id;
        self.next_mission_id += 1;
        let status = MissionStatus {
            mission_id,
            robot_id: None,
            state: MissionState::Queued,
            reason: None,
            waypoints: request.waypoints,
            repeat: request.repeat,
            priority: request.priority,
            current_waypoint: 0,
            round: 1,
            reached: 0,
            mission_update_id: 0,
            distance_m: None,
            accepted_ms: now_ms,
            updated_ms: now_ms,
        };
        self.missions.insert(mission_id, MissionRecord { status, core: None });
        self.prune_missions();
        mission_id
    }

    fn prune_missions(&mut self) {
        let ended: Vec<u64> = self
            .missions
            .iter()
            .filter(|(_, record)| record.status.state.is_terminal())
            .map(|(id, _)| *id)
            .collect();
        let excess = ended.len().saturating_sub(MAX_KEPT_ENDED_MISSIONS);
        for id in ended.into_iter().take(excess) {
            self.missions.remove(&id);
        }
    }

    /// Gives `robot_id` a mission, preempting its goal, teleop or mission, and runs the first
    /// control step at once.
    ///
    /// Refused: invalid waypoints or ones off the field (422); an unknown robot (404); a robot
    /// that may not take commands now ([`Fleet::commandable`]: the fleet or its own e-stop,
    /// offline, no pose, a recording played back, two processes under its id), or waypoints
    /// where its footprint would cross the wall (409 `target_in_wall`).
    pub fn start_mission(
        &mut self,
        robot_id: &RobotId,
        request: MissionRequest,
        now_ms: u64,
    ) -> Result<(MissionStatus, Vec<Effect>), MissionError> {
        proto::Validate::validate(&request).map_err(FleetError::InvalidGoal)?;
        self.check_on_field(&request.waypoints)?;
        let entry = self.commandable(robot_id)?;
        let radius_m = entry.limits(&self.config.controller).footprint_radius_m;
        self.check_waypoints_clear(Some(robot_id), &request.waypoints, radius_m)?;
        let mut effects = Vec::new();
        self.preempt_for(robot_id, "a new mission arrived", now_ms, &mut effects);
        let mission_id = self.new_mission(request, now_ms);
        self.assign(mission_id, robot_id, now_ms, &mut effects);
        self.drive(now_ms, 0.0, Some(robot_id), &mut effects);
        Ok((self.mission_status(mission_id)?, effects))
    }

    /// Ends what the robot was doing (goal, teleop, mission) because something new arrived.
    pub(super) fn preempt_for(
        &mut self,
        robot_id: &RobotId,
        reason: &str,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        self.end_goal(robot_id, GoalState::Preempted, Some(reason.into()), now_ms, effects);
        if let Some(entry) = self.robots.get_mut(robot_id) {
            entry.teleop = None;
        }
        self.end_robot_mission(robot_id, MissionState::Preempted, reason, now_ms, effects);
    }

    fn assign(
        &mut self,
        mission_id: u64,
        robot_id: &RobotId,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let Some(entry) = self.robots.get_mut(robot_id) else { return };
        let controller = mission_controller(&self.config, &entry.limits(&self.config.controller));
        entry.mission = Some(mission_id);
        let Some(record) = self.missions.get_mut(&mission_id) else { return };
        record.core = Some(MissionCore::new(
            record.status.waypoints.clone(),
            record.status.repeat.rounds(),
            controller,
        ));
        record.status.robot_id = Some(robot_id.clone());
        record.status.state = MissionState::Accepted;
        record.status.updated_ms = now_ms;
        self.queue.retain(|id| *id != mission_id);
        self.counters.missions_accepted += 1;
        effects.push(Effect::Broadcast(FleetEvent::Mission { mission: record.status.clone() }));
    }

    /// One mission kept (queued, running, recent).
    pub fn mission(&self, mission_id: u64) -> Result<MissionStatus, MissionError> {
        self.mission_status(mission_id)
    }

    fn mission_status(&self, mission_id: u64) -> Result<MissionStatus, MissionError> {
        self.missions
            .get(&mission_id)
            .map(|record| record.status.clone())
            .ok_or(MissionError::UnknownMission(mission_id))
    }

    fn robot_mission_id(&self, robot_id: &RobotId) -> Result<u64, MissionError> {
        let entry =
            self.robots.get(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        entry
            .mission
            .filter(|id| self.missions.contains_key(id))
            .ok_or_else(|| MissionError::NoMission(robot_id.clone()))
    }

    /// The robot's current or last mission.
    pub fn robot_mission(&self, robot_id: &RobotId) -> Result<MissionStatus, MissionError> {
        self.mission_status(self.robot_mission_id(robot_id)?)
    }

    /// Whether the robot has a mission that is not over (accepted, active or paused).
    pub(super) fn has_open_mission(&self, entry: &RobotEntry) -> bool {
        entry
            .mission
            .and_then(|id| self.missions.get(&id))
            .is_some_and(|record| !record.status.state.is_terminal())
    }

    /// Ends the robot's open mission (if any) in `state`.
    pub(super) fn end_robot_mission(
        &mut self,
        robot_id: &RobotId,
        state: MissionState,
        reason: &str,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let Some(mission_id) = self.robots.get(robot_id).and_then(|entry| entry.mission) else {
            return;
        };
        self.end_mission(mission_id, state, Some(reason.into()), now_ms, effects);
    }

    /// Ends a mission that is not over yet in the terminal `state`; a robot it was driving
    /// gets one zero velocity (unless something else takes over: `preempted`).
    pub(super) fn end_mission(
        &mut self,
        mission_id: u64,
        state: MissionState,
        reason: Option<String>,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let Some(record) = self.missions.get_mut(&mission_id) else { return };
        if record.status.state.is_terminal() {
            return;
        }
        let was_driving =
            matches!(record.status.state, MissionState::Accepted | MissionState::Active);
        record.status.state = state;
        record.status.reason = reason;
        record.status.updated_ms = now_ms;
        record.core = None;
        let robot_id = record.status.robot_id.clone();
        effects.push(Effect::Broadcast(FleetEvent::Mission { mission: record.status.clone() }));
        self.queue.retain(|id| *id != mission_id);
        match state {
            MissionState::Succeeded => self.counters.missions_succeeded += 1,
            MissionState::Aborted => self.counters.missions_aborted += 1,
            MissionState::Canceled => self.counters.missions_canceled += 1,
            MissionState::Preempted => self.counters.missions_preempted += 1,
            _ => {}
        }
        if was_driving
            && state != MissionState::Preempted
            && let Some(robot_id) = robot_id
        {
            // Like a goal's end: it parks where it comes to rest, and may then make way.
            if let Some(entry) = self.robots.get_mut(&robot_id) {
                entry.parking.parked = Parked::WhenAtRest;
            }
            self.send_stop(&robot_id, now_ms, effects);
        }
        self.prune_missions();
    }

    /// Cancels the robot's mission. One that already ended is returned unchanged.
    pub fn cancel_robot_mission(
        &mut self,
        robot_id: &RobotId,
        now_ms: u64,
    ) -> Result<(MissionStatus, Vec<Effect>), MissionError> {
        let mission_id = self.robot_mission_id(robot_id)?;
        self.cancel_mission(mission_id, now_ms)
    }

    /// Cancels a queued or running mission. One that already ended is returned unchanged.
    pub fn cancel_mission(
        &mut self,
        mission_id: u64,
        now_ms: u64,
    ) -> Result<(MissionStatus, Vec<Effect>), MissionError> {
        self.mission_status(mission_id)?;
        let mut effects = Vec::new();
        let reason = Some("canceled by request".to_owned());
        self.end_mission(mission_id, MissionState::Canceled, reason, now_ms, &mut effects);
        Ok((self.mission_status(mission_id)?, effects))
    }

    /// Pauses the mission of a robot (reason `requested`): it gets one zero velocity and then
    /// holds still. Pausing a paused mission is a no-op; an ended one is refused (409).
    pub fn pause_robot_mission(
        &mut self,
        robot_id: &RobotId,
        now_ms: u64,
    ) -> Result<(MissionStatus, Vec<Effect>), MissionError> {
        let mission_id = self.robot_mission_id(robot_id)?;
        let status = self.mission_status(mission_id)?;
        if status.state.is_terminal() {
            return Err(MissionError::WrongState {
                mission_id,
                state: status.state,
                action: "pause",
            });
        }
        let mut effects = Vec::new();
        self.pause_mission(mission_id, PAUSE_REQUESTED, now_ms, &mut effects);
        Ok((self.mission_status(mission_id)?, effects))
    }

    /// Pauses a running mission (no-op for any other state).
    pub(super) fn pause_mission(
        &mut self,
        mission_id: u64,
        reason: &str,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let Some(record) = self.missions.get_mut(&mission_id) else { return };
        if !matches!(record.status.state, MissionState::Accepted | MissionState::Active) {
            return;
        }
        record.status.state = MissionState::Paused;
        record.status.reason = Some(reason.to_owned());
        record.status.updated_ms = now_ms;
        if let Some(core) = record.core.as_mut() {
            core.pause();
        }
        effects.push(Effect::Broadcast(FleetEvent::Mission { mission: record.status.clone() }));
        if let Some(robot_id) = record.status.robot_id.clone() {
            self.send_stop(&robot_id, now_ms, effects);
        }
    }

    /// Pauses every running mission of the fleet (the e-stop) or of one robot (offline).
    pub(super) fn pause_missions(
        &mut self,
        robot_id: Option<&RobotId>,
        reason: &str,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let ids: Vec<u64> = self
            .robots
            .iter()
            .filter(|(id, _)| robot_id.is_none_or(|only| only == *id))
            .filter_map(|(_, entry)| entry.mission)
            .collect();
        for mission_id in ids {
            self.pause_mission(mission_id, reason, now_ms, effects);
        }
    }

    /// Resumes a paused mission from where the robot is, toward its current waypoint.
    /// Refused (409) for a mission that is not paused, or a robot that may not take commands
    /// now ([`Fleet::commandable`]: an e-stop, offline, …).
    pub fn resume_robot_mission(
        &mut self,
        robot_id: &RobotId,
        now_ms: u64,
    ) -> Result<(MissionStatus, Vec<Effect>), MissionError> {
        let mission_id = self.robot_mission_id(robot_id)?;
        let status = self.mission_status(mission_id)?;
        if status.state != MissionState::Paused {
            return Err(MissionError::WrongState {
                mission_id,
                state: status.state,
                action: "resume",
            });
        }
        self.commandable(robot_id)?;
        let mut effects = Vec::new();
        self.end_goal(
            robot_id,
            GoalState::Preempted,
            Some("mission resumed".into()),
            now_ms,
            &mut effects,
        );
        if let Some(entry) = self.robots.get_mut(robot_id) {
            entry.teleop = None;
        }
        if let Some(record) = self.missions.get_mut(&mission_id) {
            record.status.state = MissionState::Active;
            record.status.reason = None;
            record.status.updated_ms = now_ms;
            effects.push(Effect::Broadcast(FleetEvent::Mission { mission: record.status.clone() }));
        }
        self.drive(now_ms, 0.0, Some(robot_id), &mut effects);
        Ok((self.mission_status(mission_id)?, effects))
    }

    /// Appends waypoints to the robot's open mission (a VDA 5050 order update): the update id
    /// must be above the mission's (else 409), the waypoints valid and on the field (422),
    /// clear of the wall for the robot's footprint (409 `target_in_wall`), the total within
    /// [`MAX_MISSION_WAYPOINTS`] (409: it depends on the mission, not on the body alone).
    /// Reached waypoints never change.
    pub fn append_robot_mission(
        &mut self,
        robot_id: &RobotId,
        append: MissionAppend,
        now_ms: u64,
    ) -> Result<(MissionStatus, Vec<Effect>), MissionError> {
        proto::Validate::validate(&append).map_err(FleetError::InvalidGoal)?;
        self.check_on_field(&append.waypoints)?;
        let mission_id = self.robot_mission_id(robot_id)?;
        let status = self.mission_status(mission_id)?;
        if status.state.is_terminal() {
            return Err(MissionError::WrongState {
                mission_id,
                state: status.state,
                action: "append",
            });
        }
        if append.mission_update_id <= status.mission_update_id {
            return Err(MissionError::StaleUpdate {
                given: append.mission_update_id,
                current: status.mission_update_id,
            });
        }
        let total = status.waypoints.len() + append.waypoints.len();
        if total > MAX_MISSION_WAYPOINTS {
            return Err(MissionError::TooManyWaypoints(total));
        }
        let radius_m =
            self.robots.get(robot_id).map_or(super::DEFAULT_FOOTPRINT_RADIUS_M, |entry| {
                entry.limits(&self.config.controller).footprint_radius_m
            });
        self.check_waypoints_clear(Some(robot_id), &append.waypoints, radius_m)?;
        let mut effects = Vec::new();
        if let Some(record) = self.missions.get_mut(&mission_id) {
            if let Some(core) = record.core.as_mut() {
                core.append(&append.waypoints);
                record.status.waypoints = core.waypoints().to_vec();
            } else {
                record.status.waypoints.extend_from_slice(&append.waypoints);
            }
            record.status.mission_update_id = append.mission_update_id;
            record.status.updated_ms = now_ms;
            effects.push(Effect::Broadcast(FleetEvent::Mission { mission: record.status.clone() }));
        }
        Ok((self.mission_status(mission_id)?, effects))
    }

    /// `POST /api/missions`: a mission for whichever robot is idle and closest in time to
    /// its first waypoint, now or when one is. Refused: invalid or off-field waypoints (422),
    /// waypoints where the default footprint would cross the wall (409 `target_in_wall`), a
    /// full queue (409).
    pub fn submit_mission(
        &mut self,
        request: MissionRequest,
        now_ms: u64,
    ) -> Result<(MissionStatus, Vec<Effect>), MissionError> {
        proto::Validate::validate(&request).map_err(FleetError::InvalidGoal)?;
        self.check_on_field(&request.waypoints)?;
        self.check_waypoints_clear(None, &request.waypoints, super::DEFAULT_FOOTPRINT_RADIUS_M)?;
        if self.queue.len() >= MAX_QUEUED_MISSIONS {
            return Err(MissionError::QueueFull);
        }
        let mission_id = self.new_mission(request, now_ms);
        let mut effects = Vec::new();
        if let Some(record) = self.missions.get(&mission_id) {
            effects.push(Effect::Broadcast(FleetEvent::Mission { mission: record.status.clone() }));
        }
        self.queue.push(mission_id);
        self.dispatch(now_ms, &mut effects);
        Ok((self.mission_status(mission_id)?, effects))
    }

    /// Every mission kept (queued, running, recent), by id.
    pub fn missions(&self) -> Vec<MissionStatus> {
        self.missions.values().map(|record| record.status.clone()).collect()
    }

    /// Whether the robot can be given a queued mission: it may take commands
    /// ([`Fleet::commandable`]), is online (not stale) and drives nothing.
    fn is_idle(&self, robot_id: &RobotId, entry: &RobotEntry) -> bool {
        self.commandable(robot_id).is_ok()
            && entry.presence.state == RobotState::Online
            && entry.active_goal().is_none()
            && entry.teleop.is_none()
            && !self.has_open_mission(entry)
    }

    /// Assigns queued missions to idle robots: the best queued mission first, each to the
    /// idle robot with the shortest estimated time to its first waypoint.
    pub(super) fn dispatch(&mut self, now_ms: u64, effects: &mut Vec<Effect>) {
        loop {
            let Some(mission_id) = self
                .queue
                .iter()
                .copied()
                .filter_map(|id| self.missions.get(&id).map(|record| (id, record.status.priority)))
                // Highest priority first; the lowest id (the oldest) among equals.
                .min_by_key(|(id, priority)| (std::cmp::Reverse(*priority), *id))
                .map(|(id, _)| id)
            else {
                return;
            };
            let Some(first) =
                self.missions.get(&mission_id).and_then(|r| r.status.waypoints.first().copied())
            else {
                self.queue.retain(|id| *id != mission_id);
                continue;
            };
            // The idle robots nearest in a straight line, then the time along each one's
            // route round the site (never shorter than the straight line).
            let mut candidates: Vec<Candidate> = self
                .robots
                .iter()
                .filter(|(id, entry)| self.is_idle(id, entry))
                .filter_map(|(id, entry)| {
                    let pose = entry.presence.pose.as_ref()?;
                    let limits = entry.limits(&self.config.controller);
                    let distance_m = (first.x_m - pose.x_m).hypot(first.y_m - pose.y_m);
                    let speed_m_per_s = limits.max_speed_m_per_s.max(1e-3);
                    Some(Candidate {
                        straight_s: distance_m / speed_m_per_s,
                        speed_m_per_s,
                        from_m: [pose.x_m, pose.y_m],
                        radius_m: limits.footprint_radius_m,
                        robot_id: id.clone(),
                    })
                })
                .collect();
            candidates.sort_by(|a, b| a.straight_s.total_cmp(&b.straight_s));
            let mut best: Option<(f64, RobotId)> = None;
            for candidate in candidates.into_iter().take(DISPATCH_ROUTED) {
                if best.as_ref().is_some_and(|(time_s, _)| candidate.straight_s >= *time_s) {
                    break;
                }
                let to_m = [first.x_m, first.y_m];
                let Ok(route) = self.plan_site_route(candidate.from_m, to_m, candidate.radius_m)
                else {
                    continue;
                };
                let time_s = route.length_m(candidate.from_m) / candidate.speed_m_per_s;
                if best.as_ref().is_none_or(|(best_s, _)| time_s < *best_s) {
                    best = Some((time_s, candidate.robot_id));
                }
            }
            let Some((_, robot_id)) = best else { return };
            self.assign(mission_id, &robot_id, now_ms, effects);
            self.drive(now_ms, 0.0, Some(&robot_id), effects);
        }
    }

    /// Resets the robot's odometry pose (re-localization): a [`SetPose`] goes to the robot,
    /// which applies it between two loops. Refused: off-field or non-finite (422), unknown
    /// robot (404); a robot that may not take commands now ([`Fleet::commandable`]: an
    /// e-stop, offline, no pose, …), one moving faster than [`POSE_RESET_MAX_SPEED_M_PER_S`]
    /// / [`POSE_RESET_MAX_OMEGA_RAD_PER_S`], or with an active goal, teleop or running
    /// mission (409).
    pub fn reset_pose(
        &mut self,
        robot_id: &RobotId,
        pose: PoseReset,
    ) -> Result<(SetPose, Vec<Effect>), MissionError> {
        proto::Validate::validate(&pose).map_err(FleetError::InvalidGoal)?;
        check_point_on_field(pose.x_m, pose.y_m, self.config.site.field_info())?;
        let entry = self.commandable(robot_id)?;
        let Some(current) = entry.presence.pose.as_ref() else {
            // `commandable` refuses a robot without a pose.
            return Err(FleetError::Unavailable {
                robot_id: robot_id.clone(),
                reason: "no pose yet",
            }
            .into());
        };
        let running = entry.mission.and_then(|id| self.missions.get(&id)).is_some_and(|record| {
            matches!(record.status.state, MissionState::Accepted | MissionState::Active)
        });
        if entry.active_goal().is_some() || entry.teleop.is_some() || running {
            return Err(MissionError::Busy(robot_id.clone()));
        }
        let radius_m = entry.limits(&self.config.controller).footprint_radius_m;
        let speed_m_per_s = current.vx_m_per_s.hypot(current.vy_m_per_s);
        let omega_rad_per_s = current.omega_rad_per_s;
        if speed_m_per_s > POSE_RESET_MAX_SPEED_M_PER_S
            || omega_rad_per_s.abs() > POSE_RESET_MAX_OMEGA_RAD_PER_S
        {
            return Err(MissionError::Moving {
                robot_id: robot_id.clone(),
                speed_m_per_s,
                omega_rad_per_s,
            });
        }
        // The reset moves the odometry frame under a robot at rest: a parked robot's spot
        // is in that frame, so it moves with it (else the robot would drive back to where
        // its old estimate put the spot).
        let moved_spot = match entry.parking.parked {
            Parked::At(spot_m) => Some(spot_inside(
                rigid_move(current, &pose, spot_m),
                radius_m,
                self.config.avoidance.safety_margin_m,
                &self.config.site,
            )),
            _ => None,
        };
        self.check_reset_clear(robot_id, [pose.x_m, pose.y_m], radius_m)?;
        if let Some(entry) = self.robots.get_mut(robot_id) {
            if let Some(spot_m) = moved_spot {
                entry.parking.parked = Parked::At(spot_m);
            }
            entry.parking.reset_pending = Some(PendingReset {
                pose: [pose.x_m, pose.y_m, pose.heading_rad],
                poses_left: RESET_PENDING_POSES,
            });
        }
        let seq = self.next_seq;
        self.next_seq += 1;
        let command = SetPose {
            x_m: pose.x_m,
            y_m: pose.y_m,
            heading_rad: pose.heading_rad,
            seq,
            sender: self.config.sender.clone(),
            epoch: None,
        };
        Ok((command.clone(), vec![Effect::SendSetPose(robot_id.clone(), command)]))
    }

    /// One mission step for the robot, inside [`Fleet::drive`]: the preferred velocity, or
    /// `None` when the robot has no running mission. Records progress and what ended.
    pub(super) fn step_mission(
        missions: &mut std::collections::BTreeMap<u64, MissionRecord>,
        mission_id: Option<u64>,
        observation: &drive::Observation,
        dt_s: f64,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) -> Option<MissionDrive> {
        let record = missions.get_mut(&mission_id?)?;
        if !matches!(record.status.state, MissionState::Accepted | MissionState::Active) {
            return None;
        }
        let core = record.core.as_mut()?;
        let step = core.step(observation, dt_s);
        record.status.distance_m = Some(step.distance_m);
        let mut changed = false;
        if record.status.state == MissionState::Accepted {
            record.status.state = MissionState::Active;
            changed = true;
        }
        if step.reached > 0 {
            record.status.reached = core.reached();
            record.status.current_waypoint = core.current();
            record.status.round = core.round();
            changed = true;
        }
        if changed && step.finished.is_none() {
            record.status.updated_ms = now_ms;
            effects.push(Effect::Broadcast(FleetEvent::Mission { mission: record.status.clone() }));
        }
        let target_m =
            core.waypoints().get(core.current()).map(|waypoint| [waypoint.x_m, waypoint.y_m]);
        Some(MissionDrive {
            command: step.command_floor,
            distance_m: step.distance_m,
            target_m,
            finished: step.finished,
        })
    }
}

/// What one step of a robot's running mission asks for.
pub(super) struct MissionDrive {
    /// Floor-frame velocity toward the current waypoint.
    pub(super) command: drive::Twist,
    /// Distance to the current waypoint, m.
    pub(super) distance_m: f64,
    /// The current waypoint's position (floor frame, m), where the robot is headed.
    pub(super) target_m: Option<[f64; 2]>,
    /// Set on the step where the mission's driving ended.
    pub(super) finished: Option<Finish>,
}

/// The controller of a mission on a robot with `limits`: the fleet's defaults, the speeds
/// capped by the robot's.
pub(super) fn mission_controller(config: &FleetConfig, limits: &RobotLimits) -> ControllerConfig {
    ControllerConfig {
        v_max_m_per_s: limits.max_speed_m_per_s,
        omega_max_rad_per_s: limits.max_omega_rad_per_s,
        timeout_s: site_timeout_s(config, limits),
        ..config.controller
    }
}

/// The default time a goal or a mission leg has: the configured one, or on a large site long
/// enough to go [`SITE_TIMEOUT_WAYS`] times round its bounds' half-perimeter at the robot's
/// top speed (a route round shelf rows is longer than the straight line).
pub(super) fn site_timeout_s(config: &FleetConfig, limits: &RobotLimits) -> f64 {
    let site = &config.site;
    let way_m = SITE_TIMEOUT_WAYS * (site.width_m() + site.height_m());
    config
        .controller
        .timeout_s
        .max(way_m / limits.max_speed_m_per_s.max(0.05))
        .min(MAX_SITE_TIMEOUT_S)
}

/// See [`site_timeout_s`].
const SITE_TIMEOUT_WAYS: f64 = 3.0;
/// The longest default time [`site_timeout_s`] gives, s (an hour, the goal's own maximum).
const MAX_SITE_TIMEOUT_S: f64 = 3600.0;

/// `x_m` in `[0, width]` and `y_m` in `[0, height]` (422 `invalid_goal` otherwise).
fn check_point_on_field(x_m: f64, y_m: f64, field: proto::FieldInfo) -> Result<(), FleetError> {
    for (name, value, extent) in [("x_m", x_m, field.width_m), ("y_m", y_m, field.height_m)] {
        if !(0.0..=extent).contains(&value) {
            return Err(FleetError::InvalidGoal(ProtoError::OutOfRange {
                field: name,
                value,
                min: 0.0,
                max: extent,
            }));
        }
    }
    Ok(())
}

/// Where the rigid motion of the floor frame that takes the pose `from` onto `to` puts the
/// point `point_m` (m).
fn rigid_move(from: &Pose, to: &PoseReset, point_m: [f64; 2]) -> [f64; 2] {
    let (sin, cos) = (to.heading_rad - from.heading_rad).sin_cos();
    let (dx, dy) = (point_m[0] - from.x_m, point_m[1] - from.y_m);
    [to.x_m + cos * dx - sin * dy, to.y_m + sin * dx + cos * dy]
}
