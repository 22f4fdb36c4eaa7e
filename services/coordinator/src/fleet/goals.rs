//! Goals: one drive goal per robot at a time, `accepted → active → succeeded |
//! aborted(reason) | canceled | preempted`, each reaching exactly one terminal state; the
//! checks a target passes before it is accepted; and the goal tracker's step, which gives a
//! goal-driven robot its preferred velocity on the one motion path ([`Fleet::drive`]).

use drive::{ControllerConfig, GoalPhase, GoalPose, GoalTracker, Observation, Twist};
use proto::{DriveGoal, FleetEvent, GoalState, GoalStatus, MissionState, RobotId};

use super::missions::{mission_controller, site_timeout_s};
use super::parking::{Against, Parked, check_footprint_fits};
use super::{Effect, Fleet, FleetConfig, FleetError, RobotEntry, RobotLimits};

/// A robot's current or last goal.
#[derive(Debug, Clone)]
pub(super) struct GoalRecord {
    pub(super) status: GoalStatus,
    /// Present while the goal is active.
    pub(super) tracker: Option<GoalTracker>,
}

impl RobotEntry {
    /// The robot's goal, while it is active.
    pub(super) fn active_goal(&self) -> Option<&GoalRecord> {
        self.goal.as_ref().filter(|record| record.tracker.is_some())
    }
}

impl Fleet {
    /// Accepts a goal for `robot_id`, preempting any active goal or teleop, and runs the first
    /// control step at once (no waiting for the next tick).
    ///
    /// Refused: an invalid goal (422); an unknown robot (404); a robot that may not take
    /// commands now ([`Fleet::commandable`]), a target whose footprint would cross the
    /// site's wall or overlap one of its obstacles or keepout zones (naming it), that no route
    /// round them reaches, that reaches a robot that will not move out of the way, or that
    /// overlaps another active goal's target (409). A target where a parked or driven robot stands is
    /// accepted: a parked one makes room, a driven one may be about to leave (as in a swap).
    pub fn set_goal(
        &mut self,
        robot_id: &RobotId,
        goal: DriveGoal,
        now_ms: u64,
    ) -> Result<(GoalStatus, Vec<Effect>), FleetError> {
        let field = self.config.site.field_info();
        goal.validate_in_field(field.width_m, field.height_m)?;
        let entry = self.commandable(robot_id)?;
        let limits = entry.limits(&self.config.controller);
        let from_m = entry.presence.pose.as_ref().map(|pose| [pose.x_m, pose.y_m]);
        self.check_target(robot_id, &goal, limits.footprint_radius_m)?;
        let route = match from_m {
            Some(from_m) => Some(
                self.plan_site_route(from_m, [goal.x_m, goal.y_m], limits.footprint_radius_m)
                    .map_err(FleetError::NoRoute)?,
            ),
            None => None,
        };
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
        if let Some(route) = route {
            self.set_site_route(robot_id, route, &mut effects);
        }
        if let Some(entry) = self.robots.get_mut(robot_id) {
            entry.teleop = None;
            entry.goal = Some(GoalRecord { status: status.clone(), tracker: Some(tracker) });
        }
        self.drive(now_ms, 0.0, Some(robot_id), &mut effects);
        Ok((status, effects))
    }

    /// The target must keep the robot's footprint on the site (inside its wall, clear of its
    /// obstacles and keepout zones), clear of every robot that
    /// will not move out of the way ([`Fleet::stays_put`]) and of every other active goal's
    /// target footprint (with the avoidance margins, which is what the two robots need to
    /// stand there at once).
    fn check_target(
        &self,
        robot_id: &RobotId,
        goal: &DriveGoal,
        radius_m: f64,
    ) -> Result<(), FleetError> {
        check_footprint_fits(goal.x_m, goal.y_m, radius_m, &self.config.site)?;
        self.check_clear_of_standing(
            Some(robot_id),
            [goal.x_m, goal.y_m],
            radius_m,
            Against::StayingPut,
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

    /// Ends the robot's active goal (if any) in `state`; a goal that had been driving the
    /// robot gets one zero velocity so it stops now rather than at its watchdog.
    pub(super) fn end_goal(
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
            entry.parking.parked = match state {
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
}

/// The controller of a goal on a robot with `limits`: the goal's own tolerances and timeout
/// over the fleet's defaults, the speeds capped by the robot's.
pub(super) fn goal_controller(
    config: &FleetConfig,
    limits: &RobotLimits,
    goal: &DriveGoal,
) -> ControllerConfig {
    ControllerConfig {
        tolerance_m: goal.tolerance_m.unwrap_or(config.controller.tolerance_m),
        tolerance_rad: goal.tolerance_rad.unwrap_or(config.controller.tolerance_rad),
        timeout_s: goal.timeout_s.unwrap_or_else(|| site_timeout_s(config, limits)),
        ..mission_controller(config, limits)
    }
}

/// What one step of a robot's active goal asks for ([`step_goal`]).
pub(super) enum GoalStep {
    /// Drive on.
    Drive {
        /// The controller's floor-frame command.
        command: Twist,
        /// Distance to the target, m.
        distance_m: f64,
        /// The target's position (floor frame, m).
        target_m: [f64; 2],
    },
    /// The goal reached its end in this step: it ends in `state`.
    Ended {
        /// `succeeded` or `aborted`.
        state: GoalState,
        /// Why it was aborted.
        reason: Option<String>,
    },
}

/// One step of the active goal `status` and its `tracker`, inside [`Fleet::drive`]: records
/// the distances and the goal turning `active` (broadcast), and gives the command, or the end
/// the tracker reached.
pub(super) fn step_goal(
    status: &mut GoalStatus,
    tracker: &mut GoalTracker,
    observation: &Observation,
    dt_s: f64,
    now_ms: u64,
    effects: &mut Vec<Effect>,
) -> GoalStep {
    let output = tracker.observe(observation, dt_s);
    status.distance_m = Some(output.distance_m);
    status.heading_error_rad = Some(output.heading_error_rad);
    match output.phase {
        GoalPhase::Active => {
            if status.state != GoalState::Active {
                status.state = GoalState::Active;
                status.updated_ms = now_ms;
                effects.push(Effect::Broadcast(FleetEvent::Goal { goal: status.clone() }));
            }
        }
        GoalPhase::Succeeded => {
            return GoalStep::Ended { state: GoalState::Succeeded, reason: None };
        }
        GoalPhase::Aborted(reason) => {
            return GoalStep::Ended { state: GoalState::Aborted, reason: Some(reason.to_string()) };
        }
    }
    GoalStep::Drive {
        command: output.command_floor,
        distance_m: output.distance_m,
        target_m: [status.goal.x_m, status.goal.y_m],
    }
}
