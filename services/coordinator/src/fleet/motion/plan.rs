//! Phase 2 of the motion path ([`Fleet::drive`]): the plan. It takes every robot's intent
//! ([`Intent`]) and gives the velocity each planned robot may drive at: goal-driven robots
//! follow their routes round the site's obstacles and keepout zones
//! ([`Fleet::follow_site_routes`]), every robot's speed is capped ahead of the site's speed
//! zones ([`Fleet::cap_zone_speeds`]), goal-driven robots'
//! preferred velocities are turned round standing robots ([`Fleet::route_round_standing`]),
//! parked robots in their way step aside ([`Fleet::make_room`]), parked robots with nothing in
//! reach rest as obstacles ([`Fleet::rest_parked_out_of_reach`]), and the avoidance step
//! ([`crate::avoidance`]) makes every velocity safe against every robot with a pose and the
//! site (its wall, obstacles and keepout zones). It sends nothing: the commands are phase
//! 3's.

use proto::RobotId;

use super::super::Fleet;
use super::super::parking::{AT_REST_M_PER_S, Parked};
use super::{Intent, ROUTE_MARGIN_SHARE, speed_cap};
use crate::avoidance::{Avoided, MOVING_M_PER_S, PlanAgent, Role};
use crate::route::{self, Standing};
use drive::controller::approach_speed_m_per_s;

impl Fleet {
    /// The plan of `intents` (in their order), `dt_s` after the previous tick: routes round
    /// standing robots and room made by parked ones (with avoidance on), parked robots out of
    /// reach at rest, then the avoidance step over all of them for a loop of at least the loop
    /// period. The velocity of each robot planned (every driven robot, or only `only`), `None`
    /// for the others; `None` as a whole when `only` has no intent (no pose, or its goal or
    /// mission ended in this step).
    pub(super) fn plan(
        &mut self,
        intents: &mut [Intent],
        dt_s: f64,
        only: Option<&RobotId>,
    ) -> Option<Vec<Option<Avoided>>> {
        self.follow_site_routes(intents);
        self.cap_zone_speeds(intents);
        if self.config.avoidance.enabled {
            self.route_round_standing(intents);
            self.make_room(intents);
        }
        self.rest_parked_out_of_reach(intents);

        let only_idx = match only {
            Some(only) => Some(intents.iter().position(|intent| intent.robot_id == *only)?),
            None => None,
        };
        let agents: Vec<PlanAgent> = intents.iter().map(|intent| intent.agent).collect();
        let mut planned = Vec::new();
        let plan_dt_s = dt_s.max(self.config.loop_period_s);
        let site = std::sync::Arc::clone(&self.config.site);
        self.avoidance.plan(&agents, &site, plan_dt_s, only_idx, &mut planned);
        Some(planned)
    }

    /// Every goal-driven robot with a target follows its route round the site
    /// ([`super::SiteRoute`]): its preferred velocity points at the route's next corner, at
    /// the P law's speed for the way still to go (not the straight line), slowed on the
    /// braking curve to the speed the corner's turn allows. Corners it can see past are
    /// dropped; a route whose next leg is blocked (the robot was pushed off it) or whose
    /// target changed is planned again, at most [`SITE_ROUTES_PER_TICK`] per tick. A robot
    /// whose target is in plain sight drives straight at it, as the P-controller asks.
    fn follow_site_routes(&mut self, intents: &mut [Intent]) {
        let site = std::sync::Arc::clone(&self.config.site);
        let margin_m = self.config.avoidance.safety_margin_m;
        let controller = self.config.controller;
        let decel_m_per_s2 = controller.decel_m_per_s2.unwrap_or(CORNER_DECEL_M_PER_S2);
        // Routes of robots no longer headed there go.
        let mut gone = Vec::new();
        self.site_routes.retain(|robot_id, route| {
            let keep = intents.iter().any(|intent| {
                intent.robot_id == *robot_id
                    && intent.agent.role == Role::Goal
                    && intent.target_m.is_none_or(|target_m| target_m == route.target_m)
            });
            if !keep {
                gone.push(robot_id.clone());
            }
            keep
        });
        self.routes_changed.extend(gone);
        if !site.has_obstacles() {
            return;
        }
        let mut budget = SITE_ROUTES_PER_TICK;
        for intent in intents.iter_mut() {
            let Some(target_m) = intent.target_m else { continue };
            let preferred = intent.agent.preferred_m_per_s;
            if intent.agent.role != Role::Goal || preferred[0].hypot(preferred[1]) <= 0.0 {
                continue;
            }
            let position_m = intent.agent.position_m;
            // Corners are dropped with the route's own clearance; a leg counts as blocked only
            // when the footprint itself would touch something on it.
            let radius_m = intent.agent.radius_m + ROUTE_MARGIN_SHARE * margin_m;
            let footprint_m = intent.agent.radius_m;
            let field = site.field();
            let clear = |a: [f64; 2], b: [f64; 2]| {
                field.segment_clear(a, b, footprint_m) || site.segment_free(a, b, footprint_m)
            };
            let robot_id = intent.robot_id.clone();
            let mut changed = false;
            let valid = match self.site_routes.get_mut(&robot_id) {
                Some(route) if route.target_m == target_m => {
                    while route.points.len() > 1
                        && ((route.points[0][0] - position_m[0])
                            .hypot(route.points[0][1] - position_m[1])
                            < CORNER_REACHED_M
                            || field.segment_clear(position_m, route.points[1], radius_m))
                    {
                        route.points.remove(0);
                        changed = true;
                    }
                    clear(position_m, route.points[0])
                }
                _ => false,
            };
            if !valid && budget > 0 {
                budget -= 1;
                match self.plan_site_route(position_m, target_m, footprint_m) {
                    Ok(route) => self.site_routes.insert(robot_id.clone(), route),
                    Err(_) => self.site_routes.remove(&robot_id),
                };
                changed = true;
            }
            if changed {
                self.routes_changed.push(robot_id.clone());
            }
            let Some(route) = self.site_routes.get(&robot_id) else { continue };
            if route.points.len() <= 1 {
                continue;
            }
            let aim_m = route.points[0];
            let toward = [aim_m[0] - position_m[0], aim_m[1] - position_m[1]];
            let to_aim_m = toward[0].hypot(toward[1]);
            if to_aim_m <= 1e-9 {
                continue;
            }
            let direction = [toward[0] / to_aim_m, toward[1] / to_aim_m];
            let cap = speed_cap(&intent.limits, direction, intent.heading_rad);
            // The speed for the way still to go, and the corner's: straight on at full speed,
            // a right angle at half, a turn back to a stop.
            let next = route.points[1];
            let after = [next[0] - aim_m[0], next[1] - aim_m[1]];
            let after_m = after[0].hypot(after[1]).max(1e-9);
            let turn_cos = (direction[0] * after[0] + direction[1] * after[1]) / after_m;
            let corner_m_per_s = cap * 0.5 * (1.0 + turn_cos);
            let speed = approach_speed_m_per_s(route.length_m(position_m), &controller)
                .min(cap)
                .min((corner_m_per_s.powi(2) + 2.0 * decel_m_per_s2 * to_aim_m).sqrt());
            let preferred = [direction[0] * speed, direction[1] * speed];
            intent.agent.preferred_m_per_s = preferred;
            intent.agent.max_speed_m_per_s = cap;
            intent.asked_m_per_s = preferred;
            intent.aim_m = Some(aim_m);
        }
    }

    /// Every robot's speed is capped ahead of the site's speed zones: on the braking curve
    /// ([`site::Site::speed_cap_m_per_s`] at [`ZONE_DECEL_M_PER_S2`]), so that it is within
    /// a zone's limit by the time its centre enters it, and at the limit inside.
    fn cap_zone_speeds(&self, intents: &mut [Intent]) {
        let site = &self.config.site;
        if site.speed_zones().is_empty() {
            return;
        }
        for intent in intents.iter_mut() {
            let position_m = intent.agent.position_m;
            // Also where it will be a moment from now: the robot's response lags its command.
            let preferred = intent.agent.preferred_m_per_s;
            let speed = preferred[0].hypot(preferred[1]);
            let ahead_m = if speed > 0.0 {
                let lead_m = ZONE_LEAD_M / speed;
                [position_m[0] + preferred[0] * lead_m, position_m[1] + preferred[1] * lead_m]
            } else {
                position_m
            };
            let cap = |point_m| site.speed_cap_m_per_s(point_m, ZONE_DECEL_M_PER_S2);
            if let Some(cap) = cap(position_m).into_iter().chain(cap(ahead_m)).reduce(f64::min) {
                intent.agent.max_speed_m_per_s =
                    intent.agent.max_speed_m_per_s.min(ZONE_SPEED_SHARE * cap);
            }
        }
    }

    /// Parked robots resting on their spots with nothing to do (no preferred velocity, no
    /// command of the coordinator's in force) and no goal-driven or teleoperated robot within
    /// reach of them stand still for this plan: they take part as obstacles, without an
    /// avoidance solve of their own. An idle fleet (every robot parked where it stands) then
    /// costs what it cost before idle robots parked; the ones near traffic are planned.
    fn rest_parked_out_of_reach(&self, intents: &mut [Intent]) {
        let driven: Vec<([f64; 2], f64, f64)> = intents
            .iter()
            .map(|intent| &intent.agent)
            .filter(|agent| matches!(agent.role, Role::Goal | Role::Teleop))
            .map(|agent| (agent.position_m, agent.radius_m, agent.max_speed_m_per_s))
            .collect();
        let margin_m = self.config.avoidance.safety_margin_m;
        let horizon_s = self.config.avoidance.time_horizon_s;
        for Intent { robot_id, agent, .. } in intents.iter_mut() {
            let resting = agent.role == Role::Parked
                && agent.preferred_m_per_s == [0.0, 0.0]
                && self
                    .robots
                    .get(robot_id)
                    .is_some_and(|entry| entry.motion.commanded_m_per_s.is_none());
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

    /// Turns the preferred velocity of every goal-driven robot whose straight line to its
    /// target ([`Intent::target_m`]) runs into a standing robot toward the next point of a route round
    /// them (see [`crate::route`]), keeping its speed. At most [`ROUTES_PER_TICK`] routes are
    /// searched per tick (in turn); a robot keeps heading for its last route's point while
    /// that is in plain sight.
    fn route_round_standing(&mut self, intents: &mut [Intent]) {
        let margin_m = self.config.avoidance.safety_margin_m;
        let site = std::sync::Arc::clone(&self.config.site);
        // Obstacles, and goal-driven robots that have all but arrived: those stay where they
        // are, so a robot whose line runs through one goes round it rather than waiting
        // for it to leave (it will not).
        let settled = |idx: usize| {
            let agent = &intents[idx].agent;
            agent.role == Role::Goal
                && agent.velocity_m_per_s[0].hypot(agent.velocity_m_per_s[1]) < MOVING_M_PER_S
                && intents[idx].target_m.is_some_and(|target_m| {
                    (target_m[0] - agent.position_m[0]).hypot(target_m[1] - agent.position_m[1])
                        < SETTLED_M
                })
        };
        let standing: Vec<usize> = (0..intents.len())
            .filter(|idx| intents[*idx].agent.role == Role::Obstacle || settled(*idx))
            .collect();
        if standing.is_empty() {
            self.routes.clear();
            return;
        }
        let mut budget = ROUTES_PER_TICK;
        let count = intents.len();
        self.route_turn = (self.route_turn + 1) % count.max(1);
        for turn in 0..count {
            let idx = (self.route_turn + turn) % count;
            let Some(target_m) = intents[idx].aim_m else { continue };
            let me = intents[idx].agent;
            let speed = me.preferred_m_per_s[0].hypot(me.preferred_m_per_s[1]);
            if me.role != Role::Goal || speed <= 0.0 {
                continue;
            }
            self.standing.clear();
            self.standing.extend(standing.iter().filter(|other| **other != idx).map(|other| {
                Standing {
                    center_m: intents[*other].agent.position_m,
                    reach_m: me.radius_m
                        + intents[*other].agent.radius_m
                        + 2.0 * margin_m
                        + ROUTE_ALLOWANCE_M,
                }
            }));
            if route::line_is_clear(me.position_m, target_m, &self.standing) {
                self.routes.remove(&intents[idx].robot_id);
                continue;
            }
            let cached = self.routes.get(&intents[idx].robot_id).copied().filter(|point| {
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
                        &site,
                    );
                    match found {
                        Some(point) => self.routes.insert(intents[idx].robot_id.clone(), point),
                        None => self.routes.remove(&intents[idx].robot_id),
                    };
                    found
                }
                None => None,
            };
            let Some(waypoint) = waypoint else { continue };
            let toward = [waypoint[0] - me.position_m[0], waypoint[1] - me.position_m[1]];
            let length = toward[0].hypot(toward[1]);
            if length > 0.0 {
                intents[idx].agent.preferred_m_per_s =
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
    fn make_room(&mut self, intents: &mut [Intent]) {
        let margin_m = self.config.avoidance.safety_margin_m;
        let site = std::sync::Arc::clone(&self.config.site);
        let driven: Vec<usize> = (0..intents.len())
            .filter(|idx| {
                let agent = &intents[*idx].agent;
                agent.role == Role::Goal
                    && agent.preferred_m_per_s[0].hypot(agent.preferred_m_per_s[1]) > 0.0
            })
            .collect();
        // Parked robots, with their spots, and whether they are at rest on them.
        let parked: Vec<(usize, [f64; 2], bool)> = (0..intents.len())
            .filter(|idx| intents[*idx].agent.role == Role::Parked)
            .filter_map(|idx| {
                let Parked::At(spot_m) = self.robots.get(&intents[idx].robot_id)?.parking.parked
                else {
                    return None;
                };
                let agent = &intents[idx].agent;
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
                intents[*idx].target_m.map(|target_m| {
                    (target_m, intents[*idx].agent.radius_m, intents[*idx].agent.preferred_m_per_s)
                })
            })
            .collect();
        // A robot that made way does not come back onto a spot another parked robot rests on
        // (it parked there meanwhile): those count as targets too. Only robots off their
        // spots look at these.
        let taken: Vec<([f64; 2], f64, [f64; 2])> =
            if parked.iter().all(|p| p.2) {
                Vec::new()
            } else {
                let resting = parked.iter().filter(|(_, _, resting)| *resting);
                aims.iter()
                    .copied()
                    .chain(resting.map(|(idx, spot_m, _)| {
                        (*spot_m, intents[*idx].agent.radius_m, [0.0, 0.0])
                    }))
                    .collect()
            };
        for &(idx, spot_m, resting) in &parked {
            let me = intents[idx].agent;
            let Some(entry) = self.robots.get_mut(&intents[idx].robot_id) else { continue };
            let avoid = if resting { &aims } else { &taken };
            let spot_m = clear_spot(spot_m, me.radius_m, margin_m, avoid, &site);
            entry.parking.parked = Parked::At(spot_m);
            // Pushed (while making way) onto a target that its robot is still coming to, it
            // first leaves for the nearest clear point round that target.
            let clear_m = clear_spot(me.position_m, me.radius_m, margin_m, &aims, &site);
            let mut preferred = if clear_m == me.position_m {
                return_velocity(spot_m, me.position_m)
            } else {
                intents[idx].agent.giving_way = true;
                let away = return_velocity(clear_m, me.position_m);
                let speed = away[0].hypot(away[1]);
                if speed > 0.0 {
                    [away[0] * RETURN_MAX_M_PER_S / speed, away[1] * RETURN_MAX_M_PER_S / speed]
                } else {
                    away
                }
            };
            for &other in &driven {
                let pusher = &intents[other].agent;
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
                let stops_m = intents[other].target_m.map_or(f64::INFINITY, |target_m| {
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
                // The side with room to step to, on the site.
                let inset_m = me.radius_m + margin_m;
                let has_room = |side: [f64; 2]| {
                    let to = [
                        me.position_m[0] + side[0] * STEP_ASIDE_M,
                        me.position_m[1] + side[1] * STEP_ASIDE_M,
                    ];
                    site.fits(to, inset_m).is_ok()
                };
                let Some(side) =
                    [side, [-side[0], -side[1]]].into_iter().find(|side| has_room(*side))
                else {
                    continue;
                };
                preferred = [side[0] * RETURN_MAX_M_PER_S, side[1] * RETURN_MAX_M_PER_S];
                intents[idx].agent.giving_way = true;
            }
            intents[idx].agent.preferred_m_per_s = preferred;
        }
    }
}

/// `spot_m` itself when a parked robot of `radius_m` there keeps clear (footprints and both
/// margins) of every `aims` entry (target, its robot's radius, that robot's preferred
/// velocity); else the nearest point round the first target it is on, tried in steps of 30°
/// from straight away from it, that fits on the site (its wall, obstacles and keepout
/// zones, with the margin) and is clear of every target (or, if none is, the one straight
/// away, moved onto the site).
fn clear_spot(
    spot_m: [f64; 2],
    radius_m: f64,
    margin_m: f64,
    aims: &[([f64; 2], f64, [f64; 2])],
    site: &site::Site,
) -> [f64; 2] {
    let field = site.field_info();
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
    let fits = |point: [f64; 2]| site.fits(point, inset_m).is_ok();
    [0, 1, -1, 2, -2, 3, -3, 4, -4, 5, -5, 6]
        .into_iter()
        .map(candidate)
        .find(|point| is_clear(*point) && fits(*point))
        .unwrap_or_else(|| {
            let straight = candidate(0);
            site.nearest_free(straight, inset_m).unwrap_or(straight)
        })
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
pub(super) fn return_velocity(spot_m: [f64; 2], position_m: [f64; 2]) -> [f64; 2] {
    let back = [spot_m[0] - position_m[0], spot_m[1] - position_m[1]];
    let distance_m = back[0].hypot(back[1]);
    if distance_m <= AT_REST_M_PER_S / RETURN_GAIN_PER_S {
        return [0.0, 0.0];
    }
    let speed = (RETURN_GAIN_PER_S * distance_m).min(RETURN_MAX_M_PER_S);
    [back[0] * speed / distance_m, back[1] * speed / distance_m]
}

/// The most routes round the site planned per tick (the rest keep their last route).
const SITE_ROUTES_PER_TICK: usize = 2;
/// A route's corner this close is passed, m.
const CORNER_REACHED_M: f64 = 0.05;
/// The braking a route's corner speed assumes when the controller names none, m/s².
const CORNER_DECEL_M_PER_S2: f64 = 3.8;
/// The braking the speed caps ahead of a speed zone assume, m/s²: well under the robots'
/// own (the commands' latency and slew limit come on top), so a robot is within the limit
/// when its centre enters the zone.
const ZONE_DECEL_M_PER_S2: f64 = 1.5;
/// How far ahead of a robot (along its preferred velocity) the speed caps are also
/// evaluated, m: what it covers in the command's latency and the motors' response.
const ZONE_LEAD_M: f64 = 0.15;
/// The share of a zone's limit (and of the cap ahead of it) commanded, so that the wheels'
/// response (slip, the slew limit's ramp) stays under the limit.
const ZONE_SPEED_SHARE: f64 = 0.97;

/// The most routes searched per tick (the rest keep their last route's point, or wait).
const ROUTES_PER_TICK: usize = 4;
/// A route's point this close is reached (the next search finds the next one), m.
const ROUTE_POINT_REACHED_M: f64 = 0.05;

/// How much wider than ORCA's spacing (both footprints and both margins) a route passes a
/// standing robot, m: a route ORCA can follow without being pushed off it.
const ROUTE_ALLOWANCE_M: f64 = 0.01;

#[cfg(test)]
mod tests {
    use super::*;

    fn field() -> site::Site {
        site::Site::vex_field()
    }

    fn gap_m(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    #[test]
    fn a_spot_clear_of_every_target_stays() {
        let aims = [([1.0, 1.0], 0.23, [0.3, 0.0])];
        assert_eq!(clear_spot([2.0, 1.0], 0.23, 0.03, &aims, &field()), [2.0, 1.0]);
        assert_eq!(clear_spot([2.0, 1.0], 0.23, 0.03, &[], &field()), [2.0, 1.0]);
    }

    #[test]
    fn a_spot_on_a_target_moves_straight_away_just_clear_of_it() {
        let aims = [([1.5, 1.5], 0.23, [0.3, 0.0])];
        let moved = clear_spot([1.8, 1.5], 0.23, 0.03, &aims, &field());
        assert!((gap_m(moved, [1.5, 1.5]) - (0.46 + 0.06 + ROUTE_ALLOWANCE_M)).abs() < 1e-9);
        assert!((moved[1] - 1.5).abs() < 1e-9 && moved[0] > 1.8, "{moved:?}");
        // Exactly on it: to the left of where that robot is headed.
        let moved = clear_spot([1.5, 1.5], 0.23, 0.03, &aims, &field());
        assert!(moved[1] > 1.9 && (moved[0] - 1.5).abs() < 1e-9, "{moved:?}");
    }

    #[test]
    fn in_a_corner_the_spot_goes_round_the_target_and_stays_on_the_field() {
        let target = [3.36, 3.06];
        let aims = [([3.36, 3.06], 0.23, [0.0, 0.3]), ([2.5, 3.3], 0.23, [0.3, 0.0])];
        let moved = clear_spot([3.36, 3.36], 0.23, 0.03, &aims, &field());
        assert!(gap_m(moved, target) >= 0.52, "{moved:?}");
        assert!(gap_m(moved, [2.5, 3.3]) >= 0.52, "{moved:?}");
        for value in moved {
            assert!((0.26..=3.40).contains(&value), "{moved:?} leaves the field");
        }
    }
}
