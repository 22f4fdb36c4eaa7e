//! The one motion path of the fleet: preferred velocities (the P-controller for goals, the
//! mission core for missions, the operator's for teleop, the way back to its spot for a
//! parked robot), then the avoidance step, then `cmd_vel`. Goals and teleop (and anything
//! else that moves a robot) go through [`Fleet::drive`], so nothing reaches a robot without
//! passing the avoidance step.
//!
//! [`Fleet::drive`] runs in three phases, each a function of its own:
//! 1. the intents ([`Fleet::intents`]): each robot's [`Intent`], its role, preferred velocity,
//!    rotation, target and avoidance horizon, from its mission step, its goal tracker, its
//!    teleop command or its parking spot;
//! 2. the plan ([`Fleet::plan`], in [`plan`]): the intents in, the planned velocities out
//!    (routes round standing robots, room made by parked robots, the avoidance step);
//! 3. the commands ([`Fleet::command`]): each planned velocity made feasible within the
//!    robot's wheel envelope, held-back bookkeeping, and [`Effect::SendVelocity`].

use drive::envelope::{max_speed_along, omega_headroom_rad_per_s};
use drive::{ControllerConfig, Observation, Pose2, Twist};
use proto::{FleetEvent, Frame, GoalState, MissionState, Pose, RobotId, VelocityGoal};

use super::goals::{GoalStep, step_goal};
use super::missions::MissionDrive;
use super::parking::{AT_REST_M_PER_S, Parked};
use super::teleop::floor_velocity;
use super::{Effect, Fleet, RobotEntry, RobotLimits};
use crate::avoidance::{Avoided, PlanAgent, Role};
use crate::mission::Finish;

mod plan;

use plan::return_velocity;

/// What [`Fleet::drive`] sent to the one robot it was asked about.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Planned {
    /// The velocity goal sent (floor frame, after avoidance).
    pub(super) sent: VelocityGoal,
    /// Whether avoidance limited it (it differs from what was asked for).
    pub(super) limited: bool,
}

/// What the coordinator last commanded a robot, and how the last plan saw it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct MotionState {
    /// The floor-frame velocity last commanded, while the coordinator drives the robot.
    pub(super) commanded_m_per_s: Option<[f64; 2]>,
    /// Whether avoidance held the robot back in the last plan.
    pub(super) held_back: bool,
    /// Whether avoidance saw goal-driven traffic moving close by in the last plan (a robot
    /// held back then waits; it is not blocked).
    pub(super) in_moving_traffic: bool,
}

/// One robot's intent for this plan (phase 1 of [`Fleet::drive`]): what the plan takes, and
/// what the commands need beside the planned velocity.
#[derive(Debug, Clone)]
struct Intent {
    /// The robot.
    robot_id: RobotId,
    /// The robot as the avoidance step sees it: where it is, its velocity, footprint, speed
    /// cap, role, right of way, horizon and preferred velocity. The plan may turn the
    /// preferred velocity (routes, making room) and rest a parked robot as an obstacle.
    agent: PlanAgent,
    /// Where a goal-driven robot is headed (its goal's target, or its mission's current
    /// waypoint), for routes and making room.
    target_m: Option<[f64; 2]>,
    /// The point it drives straight at: the next corner of its route round the site
    /// ([`SiteRoute`]), else its target.
    aim_m: Option<[f64; 2]>,
    /// The velocity its goal, mission, teleop command or spot asks for, before the plan
    /// turns it (floor frame): held back is judged against it.
    asked_m_per_s: [f64; 2],
    /// The rotation it asks for, rad/s.
    omega_rad_per_s: f64,
    /// Its heading (the envelope is in the robot frame), rad.
    heading_rad: f64,
    /// Its limits and footprint.
    limits: RobotLimits,
}

/// What a robot's mission step, goal tracker, teleop command or parking spot asks of the
/// plan.
#[derive(Debug, Clone, Copy)]
struct Ask {
    role: Role,
    /// Floor frame, m/s.
    preferred_m_per_s: [f64; 2],
    omega_rad_per_s: f64,
    /// Where it is headed (goal-driven robots), m.
    target_m: Option<[f64; 2]>,
    /// How far ahead it avoids the others, s.
    horizon_s: f64,
}

impl Ask {
    /// Nothing asked: an obstacle, or a driven robot whose controller is not stepped in
    /// this call (it keeps its last command in the plan).
    fn still(role: Role, horizon_s: f64) -> Self {
        Self {
            role,
            preferred_m_per_s: [0.0, 0.0],
            omega_rad_per_s: 0.0,
            target_m: None,
            horizon_s,
        }
    }

    /// A goal or mission drives the robot at `command`, `distance_m` from where it is headed
    /// (`target_m`): its horizon is no longer than the time it takes to get there.
    fn toward(command: Twist, distance_m: f64, target_m: Option<[f64; 2]>, horizon_s: f64) -> Self {
        let speed = command.vx_m_per_s.hypot(command.vy_m_per_s);
        // It will be at its target in about `distance / speed` (plus braking).
        let horizon_s = if speed > 0.0 {
            horizon_s.min(MIN_GOAL_HORIZON_S.max(distance_m / speed))
        } else {
            horizon_s
        };
        Self {
            role: Role::Goal,
            preferred_m_per_s: [command.vx_m_per_s, command.vy_m_per_s],
            omega_rad_per_s: command.omega_rad_per_s,
            target_m,
            horizon_s,
        }
    }
}

/// A robot's route round the site's obstacles and keepout zones to where it is headed.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct SiteRoute {
    /// Where it leads: the goal's target or the mission's waypoint it was planned for.
    pub(super) target_m: [f64; 2],
    /// The points still ahead: the corners, then the target (only the target when the
    /// straight line is clear).
    pub(super) points: Vec<[f64; 2]>,
}

impl SiteRoute {
    /// The way still to go from `from_m`, m.
    pub(super) fn length_m(&self, from_m: [f64; 2]) -> f64 {
        let mut length_m = 0.0;
        let mut at = from_m;
        for point in &self.points {
            length_m += (point[0] - at[0]).hypot(point[1] - at[1]);
            at = *point;
        }
        length_m
    }
}

impl Fleet {
    /// The route for a robot of `footprint_radius_m` from `from_m` to `to_m` round the site,
    /// keeping [`ROUTE_MARGIN_SHARE`] of the avoidance margin beyond its footprint (ORCA keeps
    /// the rest). On a site with nothing but its wall, and for a robot off the site (outside
    /// its wall), the route is the straight line: there is nothing to go round, or no route
    /// to refuse it.
    pub(super) fn plan_site_route(
        &mut self,
        from_m: [f64; 2],
        to_m: [f64; 2],
        footprint_radius_m: f64,
    ) -> Result<SiteRoute, site::PlanError> {
        let radius_m =
            footprint_radius_m + ROUTE_MARGIN_SHARE * self.config.avoidance.safety_margin_m;
        let site = std::sync::Arc::clone(&self.config.site);
        // Nothing but the wall: the straight line, as the P-controller drives it (ORCA keeps
        // the wall).
        if !site.has_obstacles() {
            return Ok(SiteRoute { target_m: to_m, points: vec![to_m] });
        }
        match self.planner.plan(&site, from_m, to_m, radius_m) {
            Ok(route) => Ok(SiteRoute { target_m: to_m, points: route.points[1..].to_vec() }),
            Err(_) if site.wall_distance_m(from_m) < 0.0 => {
                Ok(SiteRoute { target_m: to_m, points: vec![to_m] })
            }
            Err(error) => Err(error),
        }
    }

    /// Makes `route` the one `robot_id` follows, telling clients when it changed.
    pub(super) fn set_site_route(
        &mut self,
        robot_id: &RobotId,
        route: SiteRoute,
        effects: &mut Vec<Effect>,
    ) {
        let changed = self.site_routes.get(robot_id) != Some(&route);
        self.site_routes.insert(robot_id.clone(), route);
        if changed {
            let route = self.route_view(robot_id);
            effects
                .push(Effect::Broadcast(FleetEvent::Route { robot_id: robot_id.clone(), route }));
        }
    }

    /// The route `robot_id` follows, as [`proto::RobotView::route`]: empty when it drives
    /// straight.
    pub(super) fn route_view(&self, robot_id: &RobotId) -> Vec<[f64; 2]> {
        self.site_routes
            .get(robot_id)
            .filter(|route| route.points.len() > 1)
            .map(|route| route.points.clone())
            .unwrap_or_default()
    }
}

/// The share of the avoidance margin a route round the site keeps beyond the footprint (all
/// of it: odometry drifts on the way round, and ORCA keeps the same margin from obstacles).
pub(super) const ROUTE_MARGIN_SHARE: f64 = 1.0;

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
    ///
    /// Teleop commands whose time is up end and parking is brought up to date first; then
    /// the three phases run: [`Fleet::intents`], [`Fleet::plan`], [`Fleet::command`].
    pub(super) fn drive(
        &mut self,
        now_ms: u64,
        dt_s: f64,
        only: Option<&RobotId>,
        effects: &mut Vec<Effect>,
    ) -> Option<Planned> {
        self.expire_teleop(now_ms, only, effects);
        self.update_parking();
        let mut intents = self.intents(now_ms, dt_s, only, effects);
        let planned = self.plan(&mut intents, dt_s, only)?;
        self.command(&intents, &planned, only, now_ms, effects)
    }

    /// Phase 1: the intent of every robot with a pose, in the order of `self.robots`. The
    /// missions and goals of the robots planned (all, or only `only`) are stepped, `dt_s`
    /// after the previous tick; a goal or mission whose end came in this step ends (after the
    /// walk, goals first), and its robot sits this plan out.
    fn intents(
        &mut self,
        now_ms: u64,
        dt_s: f64,
        only: Option<&RobotId>,
        effects: &mut Vec<Effect>,
    ) -> Vec<Intent> {
        let mut intents = Vec::with_capacity(self.robots.len());
        let mut ended = Vec::new();
        let mut ended_missions = Vec::new();
        let controller = self.config.controller;
        let time_horizon_s = self.config.avoidance.time_horizon_s;
        // Robots parked by their last goal that may make way (online, commandable, idle), in
        // the order of `self.robots`.
        let may_make_way = self.may_make_way();
        for ((robot_id, entry), may_make_way) in self.robots.iter_mut().zip(may_make_way) {
            let Some(pose) = entry.presence.pose.as_ref() else { continue };
            let here = only.is_none_or(|only| only == robot_id);
            // Following a route round the site, progress is measured along it.
            let remaining_m = self
                .site_routes
                .get(robot_id)
                .filter(|route| route.points.len() > 1)
                .map(|route| route.length_m([pose.x_m, pose.y_m]));
            let observation = Observation {
                pose: Pose2::new(pose.x_m, pose.y_m, pose.heading_rad),
                speed_m_per_s: Some(pose.vx_m_per_s.hypot(pose.vy_m_per_s)),
                held_back: entry.motion.held_back,
                in_moving_traffic: entry.motion.in_moving_traffic,
                remaining_m,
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
            let ask =
                if let Some(MissionDrive { command, distance_m, target_m, finished }) = mission {
                    if let Some(finish) = finished {
                        if let Some(mission_id) = entry.mission {
                            ended_missions.push((mission_id, finish));
                        }
                        continue;
                    }
                    Ask::toward(command, distance_m, target_m, time_horizon_s)
                } else if mission_running {
                    // Another robot's step (`only`): it keeps its last command in the plan.
                    Ask::still(Role::Goal, time_horizon_s)
                } else if let Some(record) = entry.goal.as_mut()
                    && let Some(tracker) = record.tracker.as_mut()
                {
                    if here {
                        match step_goal(
                            &mut record.status,
                            tracker,
                            &observation,
                            dt_s,
                            now_ms,
                            effects,
                        ) {
                            GoalStep::Drive { command, distance_m, target_m } => {
                                Ask::toward(command, distance_m, Some(target_m), time_horizon_s)
                            }
                            GoalStep::Ended { state, reason } => {
                                ended.push(Ended { robot_id: robot_id.clone(), state, reason });
                                continue;
                            }
                        }
                    } else {
                        Ask::still(Role::Goal, time_horizon_s)
                    }
                } else if let Some(teleop) = entry.teleop {
                    let request = teleop.request;
                    Ask {
                        role: Role::Teleop,
                        preferred_m_per_s: floor_velocity(&request, pose),
                        omega_rad_per_s: request.omega_rad_per_s,
                        target_m: None,
                        horizon_s: time_horizon_s,
                    }
                } else if here
                    && may_make_way
                    && let Parked::At(spot_m) = entry.parking.parked
                {
                    Ask {
                        role: Role::Parked,
                        preferred_m_per_s: return_velocity(spot_m, [pose.x_m, pose.y_m]),
                        omega_rad_per_s: 0.0,
                        target_m: None,
                        horizon_s: time_horizon_s,
                    }
                } else {
                    Ask::still(Role::Obstacle, time_horizon_s)
                };
            intents.push(Intent::new(robot_id, entry, pose, ask, mission_running, &controller));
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
        intents
    }

    /// Phase 3: every robot `planned` (in the order of `intents`) gets its planned velocity,
    /// scaled into its wheel envelope with the rotation that fits beside it, as a floor-frame
    /// velocity goal; whether avoidance held it back is recorded (and broadcast when it
    /// changes). A parked robot is commanded only while it makes way ([`Fleet::make_way`]).
    /// Returns what was sent to `only`.
    fn command(
        &mut self,
        intents: &[Intent],
        planned: &[Option<Avoided>],
        only: Option<&RobotId>,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) -> Option<Planned> {
        for robot_id in std::mem::take(&mut self.routes_changed) {
            let route = self.route_view(&robot_id);
            effects.push(Effect::Broadcast(FleetEvent::Route { robot_id, route }));
        }
        let mut outcome = None;
        for (intent, avoided) in intents.iter().zip(planned) {
            let Some(avoided) = avoided else { continue };
            let robot_id = &intent.robot_id;
            let limits = &intent.limits;
            let (velocity, omega) = feasible(
                limits,
                avoided.velocity_m_per_s,
                intent.omega_rad_per_s,
                intent.heading_rad,
            );
            if intent.agent.role == Role::Parked {
                self.make_way(robot_id, velocity, intent.agent.velocity_m_per_s, now_ms, effects);
                continue;
            }
            // Held back: the robot is sent something else than its goal or teleop asks for
            // (avoidance changed it, or the traffic schedule makes it wait or go round).
            let (asked, _) = feasible(limits, intent.asked_m_per_s, 0.0, intent.heading_rad);
            let held_back = (velocity[0] - asked[0]).hypot(velocity[1] - asked[1])
                > self.config.avoidance.held_back_m_per_s;
            let ttl_ms = self.config.command_ttl_ms;
            let goal =
                self.velocity_goal(Frame::Floor, velocity[0], velocity[1], omega, ttl_ms, now_ms);
            if let Some(entry) = self.robots.get_mut(robot_id) {
                entry.motion.commanded_m_per_s = Some(velocity);
                entry.motion.in_moving_traffic = avoided.in_moving_traffic;
                if entry.motion.held_back != held_back {
                    entry.motion.held_back = held_back;
                    effects.push(Effect::Broadcast(FleetEvent::HeldBack {
                        robot_id: robot_id.clone(),
                        held_back,
                    }));
                }
            }
            if only == Some(robot_id) {
                outcome = Some(Planned { sent: goal.clone(), limited: held_back });
            }
            effects.push(Effect::SendVelocity(robot_id.clone(), goal));
        }
        outcome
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
            entry.motion.commanded_m_per_s = command.then_some(velocity);
        }
        if command {
            let ttl_ms = self.config.command_ttl_ms;
            let goal =
                self.velocity_goal(Frame::Floor, velocity[0], velocity[1], 0.0, ttl_ms, now_ms);
            effects.push(Effect::SendVelocity(robot_id.clone(), goal));
        }
    }

    /// A velocity goal from this coordinator, with the next seq, stamped `now_ms`.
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

    /// One zero velocity, so the robot stops now rather than at its watchdog; the robot is
    /// no longer driven.
    pub(super) fn send_stop(&mut self, robot_id: &RobotId, now_ms: u64, effects: &mut Vec<Effect>) {
        if let Some(entry) = self.robots.get_mut(robot_id) {
            let motion = &mut entry.motion;
            motion.commanded_m_per_s = None;
            motion.in_moving_traffic = false;
            if motion.held_back {
                motion.held_back = false;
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

impl Intent {
    /// The intent of `robot_id` at `pose` (its latest) from what it `ask`s: it takes part in
    /// the plan there, moving at its last commanded velocity while the coordinator drives it
    /// (else at its measured one), with the right of way of its running mission, else of its
    /// goal (older first).
    fn new(
        robot_id: &RobotId,
        entry: &RobotEntry,
        pose: &Pose,
        ask: Ask,
        mission_running: bool,
        controller: &ControllerConfig,
    ) -> Self {
        let limits = entry.limits(controller);
        let velocity_m_per_s = match (ask.role, entry.motion.commanded_m_per_s) {
            (Role::Obstacle, _) | (_, None) => [pose.vx_m_per_s, pose.vy_m_per_s],
            (_, Some(commanded)) => commanded,
        };
        let agent = PlanAgent {
            position_m: [pose.x_m, pose.y_m],
            velocity_m_per_s,
            radius_m: limits.footprint_radius_m,
            max_speed_m_per_s: speed_cap(&limits, ask.preferred_m_per_s, pose.heading_rad),
            preferred_m_per_s: ask.preferred_m_per_s,
            role: ask.role,
            priority: match (ask.role, entry.mission.filter(|_| mission_running)) {
                (Role::Goal, Some(mission_id)) => mission_id,
                (Role::Goal, None) => {
                    entry.goal.as_ref().map_or(u64::MAX, |record| record.status.goal_id)
                }
                _ => u64::MAX,
            },
            horizon_s: ask.horizon_s,
            giving_way: false,
        };
        Self {
            robot_id: robot_id.clone(),
            agent,
            target_m: ask.target_m,
            aim_m: ask.target_m,
            asked_m_per_s: ask.preferred_m_per_s,
            omega_rad_per_s: ask.omega_rad_per_s,
            heading_rad: pose.heading_rad,
            limits,
        }
    }
}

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
