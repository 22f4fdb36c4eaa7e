//! The one motion path of the fleet: preferred velocities (the P-controller for goals, the
//! operator's for teleop), then the avoidance step, then `cmd_vel`. Goals and teleop (and
//! anything else that moves a robot) go through [`Fleet::drive`], so nothing reaches a robot
//! without passing the avoidance step.

use drive::envelope::{max_speed_along, omega_headroom_rad_per_s};
use drive::{GoalPhase, Observation, Pose2};
use proto::{
    FleetEvent, Frame, GoalState, MissionState, Pose, RobotId, RobotState, TeleopRequest,
    VelocityGoal,
};

use super::missions::MissionDrive;
use super::parking::AT_REST_M_PER_S;
use super::{Effect, Fleet, Parked, RobotLimits};
use crate::avoidance::{MOVING_M_PER_S, PlanAgent, Role};
use crate::mission::Finish;
use crate::route::{self, Standing};

/// What [`Fleet::drive`] sent to the one robot it was asked about.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Planned {
    /// The velocity goal sent (floor frame, after avoidance).
    pub(super) sent: VelocityGoal,
    /// Whether avoidance limited it (it differs from what was asked for).
    pub(super) limited: bool,
}

/// A goal whose tracker reached its end in this step.
struct Ended {
    robot_id: RobotId,
    state: GoalState,
    reason: Option<String>,
}

impl Fleet {
    /// Plans and commands every robot the coordinator drives (or only `only`), `dt_s` after
    /// the previous tick, and returns what was sent to `only`, if it was planned.
    ///
    /// Every robot with a pose takes part: driven robots get a command, the others are
    /// obstacles (see [`crate::avoidance`]). With `only`, the other goals' controllers are not
    /// stepped; the robots keep their last commanded velocities in the plan.
    pub(super) fn drive(
        &mut self,
        now_ms: u64,
        dt_s: f64,
        only: Option<&RobotId>,
        effects: &mut Vec<Effect>,
    ) -> Option<Planned> {
        let expired: Vec<RobotId> = self
            .robots
            .iter()
            .filter(|(id, entry)| {
                only.is_none_or(|only| only == *id)
                    && entry.teleop.is_some_and(|teleop| teleop.until_ms <= now_ms)
            })
            .map(|(id, _)| id.clone())
            .collect();
        for robot_id in &expired {
            self.stop_teleop(robot_id, now_ms, effects);
        }

        let mut ids = Vec::with_capacity(self.robots.len());
        let mut agents = Vec::with_capacity(self.robots.len());
        let mut wanted = Vec::with_capacity(self.robots.len());
        let mut ended = Vec::new();
        let mut ended_missions = Vec::new();
        // Where each planned goal-driven robot is headed, for the router.
        let mut targets: Vec<Option<[f64; 2]>> = Vec::with_capacity(self.robots.len());
        let controller = self.config.controller;
        self.update_parking();
        // Robots parked by their last goal that may make way (online, commandable, idle), in
        // the order of `self.robots`.
        let may_make_way: Vec<bool> = self
            .robots
            .iter()
            .map(|(id, entry)| {
                self.config.avoidance.make_way
                    && matches!(entry.parked, Parked::At(_))
                    // A pose may still be in the frame from before a reset.
                    && entry.reset_pending.is_none()
                    && entry.teleop.is_none()
                    && entry.goal.as_ref().is_none_or(|record| record.tracker.is_none())
                    && entry
                        .mission
                        .and_then(|id| self.missions.get(&id))
                        .is_none_or(|record| record.status.state.is_terminal())
                    && entry.state == RobotState::Online
                    && self.commandable(id).is_ok()
            })
            .collect();
        for ((robot_id, entry), may_make_way) in self.robots.iter_mut().zip(may_make_way) {
            let Some(pose) = entry.pose.as_ref() else { continue };
            let limits = entry.limits(&controller);
            let here = only.is_none_or(|only| only == robot_id);
            let held_back = entry.held_back;
            let mut horizon_s = self.config.avoidance.time_horizon_s;
            let mut target = None;
            let observation = Observation {
                pose: Pose2::new(pose.x_m, pose.y_m, pose.heading_rad),
                speed_m_per_s: Some(pose.vx_m_per_s.hypot(pose.vy_m_per_s)),
                held_back,
                in_moving_traffic: entry.in_moving_traffic,
            };
            let mission = if here {
                Fleet::step_mission(
                    &mut self.missions,
                    entry.mission,
                    &observation,
                    dt_s,
                    now_ms,
                    effects,
                )
            } else {
                None
            };
            let mission_running =
                entry.mission.and_then(|id| self.missions.get(&id)).is_some_and(|record| {
                    matches!(record.status.state, MissionState::Accepted | MissionState::Active)
                });
            let (role, preferred, direct, omega) =
                if let Some(MissionDrive { command, distance_m, target_m, finished }) = mission {
                    if let Some(finish) = finished {
                        if let Some(mission_id) = entry.mission {
                            ended_missions.push((mission_id, finish));
                        }
                        continue;
                    }
                    let speed = command.vx_m_per_s.hypot(command.vy_m_per_s);
                    if speed > 0.0 {
                        horizon_s = horizon_s.min(MIN_GOAL_HORIZON_S.max(distance_m / speed));
                    }
                    let preferred = [command.vx_m_per_s, command.vy_m_per_s];
                    target = target_m;
                    (Role::Goal, preferred, preferred, command.omega_rad_per_s)
                } else if mission_running {
                    // Another robot's step (`only`): it keeps its last command in the plan.
                    (Role::Goal, [0.0, 0.0], [0.0, 0.0], 0.0)
                } else if let Some(record) = entry.goal.as_mut()
                    && let Some(tracker) = record.tracker.as_mut()
                {
                    if here {
                        let output = tracker.observe(&observation, dt_s);
                        record.status.distance_m = Some(output.distance_m);
                        record.status.heading_error_rad = Some(output.heading_error_rad);
                        match output.phase {
                            GoalPhase::Active => {
                                if record.status.state != GoalState::Active {
                                    record.status.state = GoalState::Active;
                                    record.status.updated_ms = now_ms;
                                    effects.push(Effect::Broadcast(FleetEvent::Goal {
                                        goal: record.status.clone(),
                                    }));
                                }
                            }
                            GoalPhase::Succeeded => {
                                ended.push(Ended {
                                    robot_id: robot_id.clone(),
                                    state: GoalState::Succeeded,
                                    reason: None,
                                });
                                continue;
                            }
                            GoalPhase::Aborted(reason) => {
                                ended.push(Ended {
                                    robot_id: robot_id.clone(),
                                    state: GoalState::Aborted,
                                    reason: Some(reason.to_string()),
                                });
                                continue;
                            }
                        }
                        let direct = output.command_floor;
                        let command = direct;
                        let speed = command.vx_m_per_s.hypot(command.vy_m_per_s);
                        // It will be at its target in about `distance / speed` (plus braking).
                        if speed > 0.0 {
                            horizon_s =
                                horizon_s.min(MIN_GOAL_HORIZON_S.max(output.distance_m / speed));
                        }
                        let preferred = [command.vx_m_per_s, command.vy_m_per_s];
                        target = Some([record.status.goal.x_m, record.status.goal.y_m]);
                        (
                            Role::Goal,
                            preferred,
                            [direct.vx_m_per_s, direct.vy_m_per_s],
                            command.omega_rad_per_s,
                        )
                    } else {
                        (Role::Goal, [0.0, 0.0], [0.0, 0.0], 0.0)
                    }
                } else if let Some(teleop) = entry.teleop {
                    let request = teleop.request;
                    let asked = floor_velocity(&request, pose);
                    (Role::Teleop, asked, asked, request.omega_rad_per_s)
                } else if here
                    && may_make_way
                    && let Parked::At(spot_m) = entry.parked
                {
                    let back = return_velocity(spot_m, [pose.x_m, pose.y_m]);
                    (Role::Parked, back, back, 0.0)
                } else {
                    (Role::Obstacle, [0.0, 0.0], [0.0, 0.0], 0.0)
                };
            let velocity_m_per_s = match (role, entry.commanded_m_per_s) {
                (Role::Obstacle, _) | (_, None) => [pose.vx_m_per_s, pose.vy_m_per_s],
                (_, Some(commanded)) => commanded,
            };
            agents.push(PlanAgent {
                position_m: [pose.x_m, pose.y_m],
                velocity_m_per_s,
                radius_m: limits.footprint_radius_m,
                max_speed_m_per_s: speed_cap(&limits, preferred, pose.heading_rad),
                preferred_m_per_s: preferred,
                role,
                priority: match (role, entry.mission.filter(|_| mission_running)) {
                    (Role::Goal, Some(mission_id)) => mission_id,
                    (Role::Goal, None) => {
                        entry.goal.as_ref().map_or(u64::MAX, |record| record.status.goal_id)
                    }
                    _ => u64::MAX,
                },
                horizon_s,
                giving_way: false,
            });
            ids.push(robot_id.clone());
            targets.push(target);
            wanted.push((limits, omega, pose.heading_rad, direct));
        }
        for Ended { robot_id, state, reason } in ended {
            self.end_goal(&robot_id, state, reason, now_ms, effects);
        }
        for (mission_id, finish) in ended_missions {
            let (state, reason) = match finish {
                Finish::Succeeded => (MissionState::Succeeded, None),
                Finish::Aborted(reason) => (MissionState::Aborted, Some(reason)),
            };
            self.end_mission(mission_id, state, reason, now_ms, effects);
        }

        if self.config.avoidance.enabled {
            self.route_round_standing(&ids, &mut agents, &targets);
            self.make_room(&ids, &mut agents, &targets);
        }
        self.rest_parked_out_of_reach(&ids, &mut agents);

        let only_idx = match only {
            Some(only) => Some(ids.iter().position(|id| id == only)?),
            None => None,
        };
        let mut planned = Vec::new();
        let plan_dt_s = dt_s.max(self.config.loop_period_s);
        self.avoidance.plan(&agents, self.config.field, plan_dt_s, only_idx, &mut planned);

        let mut outcome = None;
        for (idx, avoided) in planned.iter().enumerate() {
            let Some(avoided) = avoided else { continue };
            let robot_id = &ids[idx];
            let (limits, omega, heading_rad, direct) = wanted[idx];
            let (velocity, omega) = feasible(&limits, avoided.velocity_m_per_s, omega, heading_rad);
            if agents[idx].role == Role::Parked {
                self.make_way(robot_id, velocity, agents[idx].velocity_m_per_s, now_ms, effects);
                continue;
            }
            // Held back: the robot is sent something else than its goal or teleop asks for
            // (avoidance changed it, or the traffic schedule makes it wait or go round).
            let (asked, _) = feasible(&limits, direct, 0.0, heading_rad);
            let held_back = (velocity[0] - asked[0]).hypot(velocity[1] - asked[1])
                > self.config.avoidance.held_back_m_per_s;
            let ttl_ms = self.config.command_ttl_ms;
            let goal =
                self.velocity_goal(Frame::Floor, velocity[0], velocity[1], omega, ttl_ms, now_ms);
            if let Some(entry) = self.robots.get_mut(robot_id) {
                entry.commanded_m_per_s = Some(velocity);
                entry.in_moving_traffic = avoided.in_moving_traffic;
                if entry.held_back != held_back {
                    entry.held_back = held_back;
                    effects.push(Effect::Broadcast(FleetEvent::HeldBack {
                        robot_id: robot_id.clone(),
                        held_back,
                    }));
                }
            }
            if Some(idx) == only_idx {
                outcome = Some(Planned { sent: goal.clone(), limited: held_back });
            }
            effects.push(Effect::SendVelocity(robot_id.clone(), goal));
        }
        outcome
    }
}

impl Fleet {
    /// Parked robots resting on their spots with nothing to do (no preferred velocity, no
    /// command of the coordinator's in force) and no goal-driven or teleoperated robot within
    /// reach of them stand still for this plan: they take part as obstacles, without an
    /// avoidance solve of their own. An idle fleet (every robot parked where it stands) then
    /// costs what it cost before idle robots parked; the ones near traffic are planned.
    fn rest_parked_out_of_reach(&self, ids: &[RobotId], agents: &mut [PlanAgent]) {
        let driven: Vec<([f64; 2], f64, f64)> = agents
            .iter()
            .filter(|agent| matches!(agent.role, Role::Goal | Role::Teleop))
            .map(|agent| (agent.position_m, agent.radius_m, agent.max_speed_m_per_s))
            .collect();
        let margin_m = self.config.avoidance.safety_margin_m;
        let horizon_s = self.config.avoidance.time_horizon_s;
        for (idx, agent) in agents.iter_mut().enumerate() {
            let resting = agent.role == Role::Parked
                && agent.preferred_m_per_s == [0.0, 0.0]
                && self
                    .robots
                    .get(&ids[idx])
                    .is_some_and(|entry| entry.commanded_m_per_s.is_none());
            if !resting {
                continue;
            }
            // As far as the two could close in on each other within the horizon, rim to rim.
            let in_reach = driven.iter().any(|(position_m, radius_m, max_speed_m_per_s)| {
                let reach_m = agent.radius_m
                    + radius_m
                    + 2.0 * margin_m
                    + (agent.max_speed_m_per_s + max_speed_m_per_s) * horizon_s;
                (position_m[0] - agent.position_m[0]).hypot(position_m[1] - agent.position_m[1])
                    < reach_m
            });
            if !in_reach {
                agent.role = Role::Obstacle;
            }
        }
    }

    /// Commands a parked robot making way (or coming back to its spot) at `velocity`; a robot
    /// at rest on its spot with nothing to make way for is sent nothing.
    fn make_way(
        &mut self,
        robot_id: &RobotId,
        velocity: [f64; 2],
        previous: [f64; 2],
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let at_rest = |v: [f64; 2]| v[0].hypot(v[1]) < AT_REST_M_PER_S;
        let command = !(at_rest(velocity) && at_rest(previous));
        if let Some(entry) = self.robots.get_mut(robot_id) {
            entry.commanded_m_per_s = command.then_some(velocity);
        }
        if command {
            let ttl_ms = self.config.command_ttl_ms;
            let goal =
                self.velocity_goal(Frame::Floor, velocity[0], velocity[1], 0.0, ttl_ms, now_ms);
            effects.push(Effect::SendVelocity(robot_id.clone(), goal));
        }
    }

    /// Turns the preferred velocity of every goal-driven robot whose straight line to its
    /// `targets` entry runs into a standing robot toward the next point of a route round
    /// them (see [`crate::route`]), keeping its speed. At most [`ROUTES_PER_TICK`] routes are
    /// searched per tick (in turn); a robot keeps heading for its last route's point while
    /// that is in plain sight.
    fn route_round_standing(
        &mut self,
        ids: &[RobotId],
        agents: &mut [PlanAgent],
        targets: &[Option<[f64; 2]>],
    ) {
        let margin_m = self.config.avoidance.safety_margin_m;
        let field = self.config.field;
        // Obstacles, and goal-driven robots that have all but arrived: those stay where they
        // are, so a robot whose line runs through one goes round it rather than waiting
        // for it to leave (it will not).
        let settled = |idx: usize| {
            let agent = &agents[idx];
            agent.role == Role::Goal
                && agent.velocity_m_per_s[0].hypot(agent.velocity_m_per_s[1]) < MOVING_M_PER_S
                && targets[idx].is_some_and(|target_m| {
                    (target_m[0] - agent.position_m[0]).hypot(target_m[1] - agent.position_m[1])
                        < SETTLED_M
                })
        };
        let standing: Vec<usize> = (0..agents.len())
            .filter(|idx| agents[*idx].role == Role::Obstacle || settled(*idx))
            .collect();
        if standing.is_empty() {
            self.routes.clear();
            return;
        }
        let mut budget = ROUTES_PER_TICK;
        let count = agents.len();
        self.route_turn = (self.route_turn + 1) % count.max(1);
        for turn in 0..count {
            let idx = (self.route_turn + turn) % count;
            let Some(target_m) = targets[idx] else { continue };
            let me = agents[idx];
            let speed = me.preferred_m_per_s[0].hypot(me.preferred_m_per_s[1]);
            if me.role != Role::Goal || speed <= 0.0 {
                continue;
            }
            self.standing.clear();
            self.standing.extend(standing.iter().filter(|other| **other != idx).map(|other| {
                Standing {
                    center_m: agents[*other].position_m,
                    reach_m: me.radius_m
                        + agents[*other].radius_m
                        + 2.0 * margin_m
                        + ROUTE_ALLOWANCE_M,
                }
            }));
            if route::line_is_clear(me.position_m, target_m, &self.standing) {
                self.routes.remove(&ids[idx]);
                continue;
            }
            let cached = self.routes.get(&ids[idx]).copied().filter(|point| {
                let left_m = (point[0] - me.position_m[0]).hypot(point[1] - me.position_m[1]);
                left_m > ROUTE_POINT_REACHED_M
                    && route::line_is_clear(me.position_m, *point, &self.standing)
            });
            let waypoint = match cached {
                Some(point) => Some(point),
                None if budget > 0 => {
                    budget -= 1;
                    let clearance_m = me.radius_m + 0.5 * margin_m;
                    let found = self.router.waypoint(
                        me.position_m,
                        target_m,
                        clearance_m,
                        &self.standing,
                        field,
                    );
                    match found {
                        Some(point) => self.routes.insert(ids[idx].clone(), point),
                        None => self.routes.remove(&ids[idx]),
                    };
                    found
                }
                None => None,
            };
            let Some(waypoint) = waypoint else { continue };
            let toward = [waypoint[0] - me.position_m[0], waypoint[1] - me.position_m[1]];
            let length = toward[0].hypot(toward[1]);
            if length > 0.0 {
                agents[idx].preferred_m_per_s =
                    [toward[0] * speed / length, toward[1] * speed / length];
            }
        }
    }
}

impl Fleet {
    /// Parked robots that are in a goal-driven robot's way step aside, through the same
    /// avoidance step as every other move:
    /// - a parked robot whose spot is on a goal-driven robot's target (its footprint and both
    ///   margins) moves its spot to the nearest clear point round that target, within the
    ///   field, and parks there;
    /// - a parked robot that made way does not come back onto a spot another parked robot
    ///   has come to rest on meanwhile: its spot moves clear of that one the same way;
    /// - a parked robot pushed (while making way) onto a target that its robot is still
    ///   coming to first leaves for the nearest clear point round that target;
    /// - a parked robot in the lane a goal-driven robot sweeps to where it stops (both
    ///   footprints and margins wide, within [`LANE_AHEAD_M`] ahead of it), or one that a
    ///   goal-driven robot is held back against (rims within [`PRESSED_GAP_M`], heading into
    ///   it), steps sideways out of that lane, and comes back to its spot once it is free to.
    ///
    /// While a parked robot steps aside or leaves a target, goal-driven robots take all of
    /// their avoidance of it ([`PlanAgent::giving_way`]). ORCA alone does none of this: it
    /// reacts to velocities, and a robot held back against a parked one has none; and a
    /// parked robot that a goal-driven one comes at flees down its lane (the smallest change
    /// of velocity), pushed along ahead of it, often into a corner, where it then blocks
    /// another target with no room to leave.
    fn make_room(
        &mut self,
        ids: &[RobotId],
        agents: &mut [PlanAgent],
        targets: &[Option<[f64; 2]>],
    ) {
        let margin_m = self.config.avoidance.safety_margin_m;
        let field = self.config.field;
        let driven: Vec<usize> = (0..agents.len())
            .filter(|idx| {
                let agent = &agents[*idx];
                agent.role == Role::Goal
                    && agent.preferred_m_per_s[0].hypot(agent.preferred_m_per_s[1]) > 0.0
            })
            .collect();
        // Parked robots, with their spots, and whether they are at rest on them.
        let parked: Vec<(usize, [f64; 2], bool)> = (0..agents.len())
            .filter(|idx| agents[*idx].role == Role::Parked)
            .filter_map(|idx| {
                let Parked::At(spot_m) = self.robots.get(&ids[idx])?.parked else { return None };
                let agent = &agents[idx];
                let off_m =
                    (spot_m[0] - agent.position_m[0]).hypot(spot_m[1] - agent.position_m[1]);
                let speed = agent.velocity_m_per_s[0].hypot(agent.velocity_m_per_s[1]);
                Some((idx, spot_m, off_m < ON_SPOT_M && speed < AT_REST_M_PER_S))
            })
            .collect();
        if driven.is_empty() && parked.iter().all(|(_, _, resting)| *resting) {
            return;
        }
        // Where the goal-driven robots are headed, with their footprints.
        let aims: Vec<([f64; 2], f64, [f64; 2])> = driven
            .iter()
            .filter_map(|idx| {
                targets[*idx].map(|target_m| {
                    (target_m, agents[*idx].radius_m, agents[*idx].preferred_m_per_s)
                })
            })
            .collect();
        // A robot that made way does not come back onto a spot another parked robot rests on
        // (it parked there meanwhile): those count as targets too. Only robots off their
        // spots look at these.
        let taken: Vec<([f64; 2], f64, [f64; 2])> = if parked.iter().all(|p| p.2) {
            Vec::new()
        } else {
            let resting = parked.iter().filter(|(_, _, resting)| *resting);
            aims.iter()
                .copied()
                .chain(resting.map(|(idx, spot_m, _)| (*spot_m, agents[*idx].radius_m, [0.0, 0.0])))
                .collect()
        };
        for &(idx, spot_m, resting) in &parked {
            let me = agents[idx];
            let Some(entry) = self.robots.get_mut(&ids[idx]) else { continue };
            let avoid = if resting { &aims } else { &taken };
            let spot_m = clear_spot(spot_m, me.radius_m, margin_m, avoid, field);
            entry.parked = Parked::At(spot_m);
            // Pushed (while making way) onto a target that its robot is still coming to, it
            // first leaves for the nearest clear point round that target.
            let clear_m = clear_spot(me.position_m, me.radius_m, margin_m, &aims, field);
            let mut preferred = if clear_m == me.position_m {
                return_velocity(spot_m, me.position_m)
            } else {
                agents[idx].giving_way = true;
                let away = return_velocity(clear_m, me.position_m);
                let speed = away[0].hypot(away[1]);
                if speed > 0.0 {
                    [away[0] * RETURN_MAX_M_PER_S / speed, away[1] * RETURN_MAX_M_PER_S / speed]
                } else {
                    away
                }
            };
            for &other in &driven {
                let pusher = &agents[other];
                let offset = [
                    me.position_m[0] - pusher.position_m[0],
                    me.position_m[1] - pusher.position_m[1],
                ];
                let gap_m = offset[0].hypot(offset[1]) - me.radius_m - pusher.radius_m;
                let wanted = pusher.preferred_m_per_s;
                let wanted_speed = wanted[0].hypot(wanted[1]);
                let moving = pusher.velocity_m_per_s[0].hypot(pusher.velocity_m_per_s[1]);
                let into = (offset[0] * wanted[0] + offset[1] * wanted[1])
                    / (wanted_speed * offset[0].hypot(offset[1]).max(1e-9));
                let pressed = gap_m <= PRESSED_GAP_M
                    && into >= PRESSED_COS
                    && moving <= HELD_SHARE * wanted_speed;
                let unit = [wanted[0] / wanted_speed, wanted[1] / wanted_speed];
                let along = offset[0] * unit[0] + offset[1] * unit[1];
                let lateral = [offset[0] - along * unit[0], offset[1] - along * unit[1]];
                let lateral_m = lateral[0].hypot(lateral[1]);
                // In the lane the pusher sweeps on its way to where it stops (its footprint,
                // mine and both margins wide, round at the end), close ahead of it: pushed
                // ahead, ORCA would have me flee along the lane; I step out of it instead.
                let lane_m = me.radius_m + pusher.radius_m + 2.0 * margin_m;
                let stops_m = targets[other].map_or(f64::INFINITY, |target_m| {
                    let to =
                        [target_m[0] - pusher.position_m[0], target_m[1] - pusher.position_m[1]];
                    to[0] * unit[0] + to[1] * unit[1]
                });
                let beyond_m = (along - stops_m).max(0.0);
                let in_lane =
                    along > 0.0 && gap_m <= LANE_AHEAD_M && lateral_m.hypot(beyond_m) < lane_m;
                if !pressed && !in_lane {
                    continue;
                }
                let side = if lateral_m > 1e-3 {
                    [lateral[0] / lateral_m, lateral[1] / lateral_m]
                } else {
                    left_of(wanted)
                };
                // The side with room to step to, within the field.
                let inset_m = me.radius_m + margin_m;
                let has_room = |side: [f64; 2]| {
                    let to = [
                        me.position_m[0] + side[0] * STEP_ASIDE_M,
                        me.position_m[1] + side[1] * STEP_ASIDE_M,
                    ];
                    (inset_m..=field.width_m - inset_m).contains(&to[0])
                        && (inset_m..=field.height_m - inset_m).contains(&to[1])
                };
                let Some(side) =
                    [side, [-side[0], -side[1]]].into_iter().find(|side| has_room(*side))
                else {
                    continue;
                };
                preferred = [side[0] * RETURN_MAX_M_PER_S, side[1] * RETURN_MAX_M_PER_S];
                agents[idx].giving_way = true;
            }
            agents[idx].preferred_m_per_s = preferred;
        }
    }
}

/// `spot_m` itself when a parked robot of `radius_m` there keeps clear (footprints and both
/// margins) of every `aims` entry (target, its robot's radius, that robot's preferred
/// velocity); else the nearest point round the first target it is on, tried in steps of 30°
/// from straight away from it, that is within the field and clear of every target (or, if
/// none is, the one straight away).
fn clear_spot(
    spot_m: [f64; 2],
    radius_m: f64,
    margin_m: f64,
    aims: &[([f64; 2], f64, [f64; 2])],
    field: proto::FieldInfo,
) -> [f64; 2] {
    let clear_of = |other_radius_m: f64| radius_m + other_radius_m + 2.0 * margin_m;
    let is_clear = |point: [f64; 2]| {
        aims.iter().all(|(target_m, other_radius_m, _)| {
            (point[0] - target_m[0]).hypot(point[1] - target_m[1]) >= clear_of(*other_radius_m)
        })
    };
    if is_clear(spot_m) {
        return spot_m;
    }
    let Some((target_m, other_radius_m, wish)) =
        aims.iter().copied().find(|(target_m, other_radius_m, _)| {
            (spot_m[0] - target_m[0]).hypot(spot_m[1] - target_m[1]) < clear_of(*other_radius_m)
        })
    else {
        return spot_m;
    };
    let away = [spot_m[0] - target_m[0], spot_m[1] - target_m[1]];
    let away_m = away[0].hypot(away[1]);
    let base = if away_m > 1e-6 { [away[0] / away_m, away[1] / away_m] } else { left_of(wish) };
    let distance_m = clear_of(other_radius_m) + ROUTE_ALLOWANCE_M;
    let inset_m = radius_m + margin_m;
    let within = |value: f64, extent: f64| value.clamp(inset_m, (extent - inset_m).max(inset_m));
    let candidate = |step: i32| {
        let (sin, cos) = (f64::from(step) * SPOT_STEP_RAD).sin_cos();
        let direction = [cos * base[0] - sin * base[1], sin * base[0] + cos * base[1]];
        [
            within(target_m[0] + direction[0] * distance_m, field.width_m),
            within(target_m[1] + direction[1] * distance_m, field.height_m),
        ]
    };
    [0, 1, -1, 2, -2, 3, -3, 4, -4, 5, -5, 6]
        .into_iter()
        .map(candidate)
        .find(|point| is_clear(*point))
        .unwrap_or_else(|| candidate(0))
}

/// The angle between the spots [`clear_spot`] tries, rad (30°).
const SPOT_STEP_RAD: f64 = std::f64::consts::PI / 6.0;

/// The unit vector a quarter turn left of `v` (zero for zero).
fn left_of(v: [f64; 2]) -> [f64; 2] {
    let norm = v[0].hypot(v[1]);
    if norm > 0.0 { [-v[1] / norm, v[0] / norm] } else { [0.0, 0.0] }
}

/// A goal-driven robot this close to a parked one (rim to rim, m), heading into it
/// (the cosine of the angle between its wish and the line to the parked robot is at least
/// [`PRESSED_COS`]) and moving at most [`HELD_SHARE`] of what it wishes, is held back against
/// it: the parked robot steps aside.
const PRESSED_GAP_M: f64 = 0.12;
const PRESSED_COS: f64 = 0.5;
const HELD_SHARE: f64 = 0.5;
/// A parked robot in a goal-driven robot's lane (see [`Fleet::make_room`]) within this gap
/// (rim to rim, m) ahead of it steps out of the lane.
const LANE_AHEAD_M: f64 = 0.5;
/// How far a parked robot must be able to step aside within the field, m.
const STEP_ASIDE_M: f64 = 0.15;

/// A goal-driven robot this close to its target (m), slower than [`MOVING_M_PER_S`], has
/// all but arrived: others route round it as round a standing robot.
const SETTLED_M: f64 = 0.15;

/// A parked robot this close to its spot (m), and at rest, rests on it.
const ON_SPOT_M: f64 = 0.05;

/// How fast a parked robot that made way comes back to its spot: proportional to the
/// distance (1/s), at most [`RETURN_MAX_M_PER_S`].
const RETURN_GAIN_PER_S: f64 = 2.0;
const RETURN_MAX_M_PER_S: f64 = 0.3;

/// The velocity that brings a parked robot at `position_m` back to `spot_m`.
fn return_velocity(spot_m: [f64; 2], position_m: [f64; 2]) -> [f64; 2] {
    let back = [spot_m[0] - position_m[0], spot_m[1] - position_m[1]];
    let distance_m = back[0].hypot(back[1]);
    if distance_m <= AT_REST_M_PER_S / RETURN_GAIN_PER_S {
        return [0.0, 0.0];
    }
    let speed = (RETURN_GAIN_PER_S * distance_m).min(RETURN_MAX_M_PER_S);
    [back[0] * speed / distance_m, back[1] * speed / distance_m]
}

/// The most routes searched per tick (the rest keep their last route's point, or wait).
const ROUTES_PER_TICK: usize = 4;
/// A route's point this close is reached (the next search finds the next one), m.
const ROUTE_POINT_REACHED_M: f64 = 0.05;

/// How much wider than ORCA's spacing (both footprints and both margins) a route passes a
/// standing robot, m: a route ORCA can follow without being pushed off it.
const ROUTE_ALLOWANCE_M: f64 = 0.01;

/// The shortest avoidance horizon of a robot close to its target, s.
const MIN_GOAL_HORIZON_S: f64 = 0.5;

/// Share of the wheels' speed that translation is planned with; the rest stays free for
/// turning, so the robot does what was planned instead of desaturating it.
const TRANSLATION_SHARE: f64 = 0.85;

/// `v_floor` in the robot frame at heading `heading_rad`.
fn robot_frame(v_floor: [f64; 2], heading_rad: f64) -> [f64; 2] {
    let (sin, cos) = heading_rad.sin_cos();
    [cos * v_floor[0] + sin * v_floor[1], -sin * v_floor[0] + cos * v_floor[1]]
}

/// The fastest the robot is asked to translate in the direction of `v_floor`: its own limit,
/// within its wheels' envelope in that direction (less the share kept for turning).
fn speed_cap(limits: &RobotLimits, v_floor: [f64; 2], heading_rad: f64) -> f64 {
    let along = max_speed_along(robot_frame(v_floor, heading_rad), limits.wheel_free_speed_m_per_s);
    limits.max_speed_m_per_s.min(TRANSLATION_SHARE * along)
}

/// `v_floor` scaled into the envelope, and the rotation that fits beside it: what the robot
/// will do exactly, with no desaturation.
fn feasible(
    limits: &RobotLimits,
    v_floor: [f64; 2],
    omega_rad_per_s: f64,
    heading_rad: f64,
) -> ([f64; 2], f64) {
    let cap = speed_cap(limits, v_floor, heading_rad);
    let speed = v_floor[0].hypot(v_floor[1]);
    let velocity =
        if speed > cap { [v_floor[0] * cap / speed, v_floor[1] * cap / speed] } else { v_floor };
    let headroom = omega_headroom_rad_per_s(
        robot_frame(velocity, heading_rad),
        limits.wheel_free_speed_m_per_s,
        limits.center_to_wheel_m,
    );
    let omega_cap = limits.max_omega_rad_per_s.min(headroom);
    (velocity, omega_rad_per_s.clamp(-omega_cap, omega_cap))
}

/// A teleop request's translation in the floor frame: a robot-frame request is turned with
/// the robot's latest heading (`v_F = floor_from_robot(θ) · v_R`).
fn floor_velocity(request: &TeleopRequest, pose: &Pose) -> [f64; 2] {
    match request.frame {
        Frame::Floor => [request.vx_m_per_s, request.vy_m_per_s],
        Frame::Robot => {
            let (sin, cos) = pose.heading_rad.sin_cos();
            [
                cos * request.vx_m_per_s - sin * request.vy_m_per_s,
                sin * request.vx_m_per_s + cos * request.vy_m_per_s,
            ]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FIELD: proto::FieldInfo = proto::FieldInfo { width_m: 3.66, height_m: 3.66 };

    fn gap_m(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    #[test]
    fn a_spot_clear_of_every_target_stays() {
        let aims = [([1.0, 1.0], 0.23, [0.3, 0.0])];
        assert_eq!(clear_spot([2.0, 1.0], 0.23, 0.03, &aims, FIELD), [2.0, 1.0]);
        assert_eq!(clear_spot([2.0, 1.0], 0.23, 0.03, &[], FIELD), [2.0, 1.0]);
    }

    #[test]
    fn a_spot_on_a_target_moves_straight_away_just_clear_of_it() {
        let aims = [([1.5, 1.5], 0.23, [0.3, 0.0])];
        let moved = clear_spot([1.8, 1.5], 0.23, 0.03, &aims, FIELD);
        assert!((gap_m(moved, [1.5, 1.5]) - (0.46 + 0.06 + ROUTE_ALLOWANCE_M)).abs() < 1e-9);
        assert!((moved[1] - 1.5).abs() < 1e-9 && moved[0] > 1.8, "{moved:?}");
        // Exactly on it: to the left of where that robot is headed.
        let moved = clear_spot([1.5, 1.5], 0.23, 0.03, &aims, FIELD);
        assert!(moved[1] > 1.9 && (moved[0] - 1.5).abs() < 1e-9, "{moved:?}");
    }

    #[test]
    fn in_a_corner_the_spot_goes_round_the_target_and_stays_on_the_field() {
        let target = [3.36, 3.06];
        let aims = [([3.36, 3.06], 0.23, [0.0, 0.3]), ([2.5, 3.3], 0.23, [0.3, 0.0])];
        let moved = clear_spot([3.36, 3.36], 0.23, 0.03, &aims, FIELD);
        assert!(gap_m(moved, target) >= 0.52, "{moved:?}");
        assert!(gap_m(moved, [2.5, 3.3]) >= 0.52, "{moved:?}");
        for value in moved {
            assert!((0.26..=3.40).contains(&value), "{moved:?} leaves the field");
        }
    }
}
