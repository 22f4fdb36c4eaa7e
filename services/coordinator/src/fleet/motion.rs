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

use super::{Effect, Fleet, Parked, RobotLimits};
use crate::avoidance::{PlanAgent, Role};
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
        for entry in self.robots.values_mut() {
            if entry.parked == Parked::WhenAtRest
                && let Some(pose) = entry.pose.as_ref()
                && pose.vx_m_per_s.hypot(pose.vy_m_per_s) < AT_REST_M_PER_S
            {
                entry.parked = Parked::At([pose.x_m, pose.y_m]);
            }
        }
        // Robots parked by their last goal that may make way (online, commandable, idle), in
        // the order of `self.robots`.
        let may_make_way: Vec<bool> = self
            .robots
            .iter()
            .map(|(id, entry)| {
                self.config.avoidance.make_way
                    && matches!(entry.parked, Parked::At(_))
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
                if let Some((command, distance_m, finish)) = mission {
                    if let Some(finish) = finish {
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
                    let back = return_velocity(spot_m, pose);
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
        }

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
        let standing: Vec<usize> =
            (0..agents.len()).filter(|idx| agents[*idx].role == Role::Obstacle).collect();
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
            self.standing.extend(standing.iter().map(|other| Standing {
                center_m: agents[*other].position_m,
                reach_m: me.radius_m + agents[*other].radius_m + 2.0 * margin_m + ROUTE_ALLOWANCE_M,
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

/// Slower than this, a robot is at rest, m/s.
const AT_REST_M_PER_S: f64 = 0.01;
/// How fast a parked robot that made way comes back to its spot: proportional to the
/// distance (1/s), at most [`RETURN_MAX_M_PER_S`].
const RETURN_GAIN_PER_S: f64 = 2.0;
const RETURN_MAX_M_PER_S: f64 = 0.3;

/// The velocity that brings a parked robot at `pose` back to `spot_m`.
fn return_velocity(spot_m: [f64; 2], pose: &Pose) -> [f64; 2] {
    let back = [spot_m[0] - pose.x_m, spot_m[1] - pose.y_m];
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
