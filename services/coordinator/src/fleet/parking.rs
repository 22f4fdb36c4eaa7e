//! Idle robots and their spots: which robots the coordinator parks (and so moves on its own,
//! to make way for others and back), which stay where they are whatever a goal needs, and the
//! checks that keep targets, waypoints and pose resets off the robots that will not move.
//!
//! - A robot whose goal or mission ended parks where it came to rest; with
//!   [`super::FleetConfig::park_idle_robots`] (the default) so does an idle robot the
//!   coordinator never drove, once it is online and at rest. A parked robot's spot is always
//!   inside the walls (its footprint and the avoidance margin), so coming back to it never
//!   drives a robot into a wall.
//! - A parked robot that moves while the coordinator is not driving it (someone else drove or
//!   pushed it) parks again where it comes to rest; it is never driven back.
//! - Teleop, and `DELETE /api/robots/{id}/parking` ([`Fleet::release_parking`]), hold a robot
//!   where it stands until its next goal or mission: it is never moved on the coordinator's
//!   own initiative.
//! - A target, a waypoint or a pose reset whose footprint (with both margins) reaches a robot
//!   that will not move ([`Fleet::stays_put`]: offline, e-stopped, paused, held, a recording,
//!   or never driven with idle parking off) is refused at once, naming it.
//! - Until a pose reset shows in a robot's poses (or is given up on, [`PendingReset`]), a
//!   pose may still be in the old odometry frame: the robot is neither parked nor moved by
//!   its poses.

use proto::{MissionState, ParkedView, Pose, RobotId, RobotState, RobotView};

use site::Site;

use super::safety::refuse_replay;
use super::{Effect, Fleet, FleetError, RobotEntry};
use crate::avoidance::MOVING_M_PER_S;

/// A robot's parking: where its last goal or mission left it, and a pose reset on its way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Parking {
    /// Where the robot's last goal left it: it makes way for robots driven past it and
    /// comes back there.
    pub(super) parked: Parked,
    /// A pose reset sent to the robot and not yet seen in its poses: until then a pose may
    /// still be in the old odometry frame, so the robot is not parked or moved by its poses.
    pub(super) reset_pending: Option<PendingReset>,
}

impl Parking {
    /// A robot the coordinator never drove, with no pose reset on its way.
    pub(super) fn new() -> Self {
        Self { parked: Parked::No, reset_pending: None }
    }
}

/// Whether a robot is parked where its last goal left it (and so makes way for others).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Parked {
    /// Never driven by this coordinator: it parks where it stands once idle, online and at
    /// rest ([`super::FleetConfig::park_idle_robots`]), or else stays an obstacle, never moved.
    No,
    /// Teleoperated, or released (`DELETE …/parking`), since its last goal: it stays where
    /// it is, never moved on the coordinator's own initiative, until its next goal.
    Held,
    /// Its goal ended on the way: it parks where it comes to rest.
    WhenAtRest,
    /// Parked on this spot, m (floor frame).
    At([f64; 2]),
}

/// A pose reset on its way to the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PendingReset {
    /// The pose it sets: x, y (m), heading (rad).
    pub(super) pose: [f64; 3],
    /// Poses still accepted as in flight before the reset counts as lost (or overtaken).
    pub(super) poses_left: u32,
}

/// Poses (at 40 Hz, 1 s) after which a pose reset not seen in a robot's poses is given up on.
pub(super) const RESET_PENDING_POSES: u32 = 40;
/// A pose this close to a reset's pose shows the reset applied, m and rad.
const RESET_SEEN_M: f64 = 0.002;
const RESET_SEEN_RAD: f64 = 0.005;

impl PendingReset {
    /// Whether `pose` shows the reset applied; counts down the poses that do not.
    pub(super) fn seen_in(&mut self, pose: &Pose) -> bool {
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

/// Faster than this while the coordinator is not driving it, a parked robot is being moved by
/// someone else, m/s: its spot follows it.
const MOVED_BY_OTHERS_M_PER_S: f64 = 2.0 * MOVING_M_PER_S;
/// Slower than this, a robot is at rest, m/s.
pub(super) const AT_REST_M_PER_S: f64 = 0.01;

/// Why a robot will stay where it is whatever a goal needs ([`Fleet::stays_put`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum StaysPut {
    /// It is offline.
    Offline,
    /// Its own e-stop is engaged or reported latched.
    Estopped,
    /// It is a recording played back.
    Replay,
    /// Its mission is paused.
    Paused,
    /// Teleop or `DELETE …/parking` holds it where it is until its next goal.
    Held,
    /// Idle parking is off and the coordinator never drove it.
    NeverDriven,
}

impl StaysPut {
    /// The words of the refusal.
    pub(super) fn reason(self) -> &'static str {
        match self {
            StaysPut::Offline => "it is offline",
            StaysPut::Estopped => "it is e-stopped",
            StaysPut::Replay => "it is a recording played back",
            StaysPut::Paused => "its mission is paused",
            StaysPut::Held => {
                "it is held where it stands (teleop or DELETE /api/robots/{id}/parking) until its \
                 next goal or mission"
            }
            StaysPut::NeverDriven => "it is idle and the coordinator does not move idle robots",
        }
    }

    /// Whether the robot could still be the one a fleet mission is dispatched to (it is
    /// idle and may take commands), so that a fleet mission's waypoint on it may clear.
    fn dispatchable(self) -> bool {
        matches!(self, StaysPut::Held | StaysPut::NeverDriven)
    }
}

/// `spot_m` itself when a footprint of `radius_m` there keeps `margin_m` from the wall and
/// every obstacle and keepout zone of `site`; else the nearest point where it does (the
/// middle of the site where none does).
pub(super) fn spot_inside(spot_m: [f64; 2], radius_m: f64, margin_m: f64, site: &Site) -> [f64; 2] {
    let inset_m = radius_m + margin_m;
    site.nearest_free(spot_m, inset_m).unwrap_or([0.5 * site.width_m(), 0.5 * site.height_m()])
}

/// A footprint of `radius_m` at `(x_m, y_m)` fits on `site` (inside its wall, clear of its
/// obstacles and keepout zones), or [`FleetError::TargetBlocked`] naming what it overlaps.
pub(super) fn check_footprint_fits(
    x_m: f64,
    y_m: f64,
    radius_m: f64,
    site: &Site,
) -> Result<(), FleetError> {
    site.fits([x_m, y_m], radius_m).map_err(FleetError::TargetBlocked)
}

/// Which robots a point is checked against ([`Fleet::check_clear_of_standing`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Against {
    /// Every robot that will not move: a goal or a robot's mission.
    StayingPut,
    /// Only those a fleet mission could not be dispatched to (it may go to an idle one).
    StayingPutUndispatchable,
}

/// A robot a footprint reaches ([`Fleet::first_reached`]).
struct Reached<T> {
    other: RobotId,
    /// What the selection said of it.
    found: T,
    distance_m: f64,
    needed_m: f64,
}

impl Fleet {
    /// Why the robot of `entry` will stay where it is, whatever a goal needs; `None` when it
    /// moves (a goal, teleop or running mission) or makes way (parked).
    pub(super) fn stays_put(&self, robot_id: &RobotId, entry: &RobotEntry) -> Option<StaysPut> {
        if entry.presence.state == RobotState::Offline {
            return Some(StaysPut::Offline);
        }
        if refuse_replay(robot_id, entry).is_err() {
            return Some(StaysPut::Replay);
        }
        if matches!(self.robot_refusal(robot_id), Some(FleetError::RobotEstopped { .. })) {
            return Some(StaysPut::Estopped);
        }
        let mission = entry.mission.and_then(|id| self.missions.get(&id));
        if mission.is_some_and(|record| record.status.state == MissionState::Paused) {
            return Some(StaysPut::Paused);
        }
        let running = mission.is_some_and(|record| !record.status.state.is_terminal());
        if entry.active_goal().is_some() || entry.teleop.is_some() || running {
            return None;
        }
        match entry.parking.parked {
            Parked::Held => Some(StaysPut::Held),
            Parked::No if !self.config.park_idle_robots => Some(StaysPut::NeverDriven),
            Parked::No | Parked::WhenAtRest | Parked::At(_) => None,
        }
    }

    /// A footprint of `radius_m` at `point_m` for `robot_id` keeps clear (footprints and both
    /// avoidance margins) of every robot that will not move; else
    /// [`FleetError::TargetOccupied`] naming the first such robot.
    pub(super) fn check_clear_of_standing(
        &self,
        robot_id: Option<&RobotId>,
        point_m: [f64; 2],
        radius_m: f64,
        against: Against,
    ) -> Result<(), FleetError> {
        let reached = self.first_reached(robot_id, point_m, radius_m, |other_id, other| {
            self.stays_put(other_id, other)
                .filter(|stays| against == Against::StayingPut || !stays.dispatchable())
        });
        match reached {
            Some(Reached { other, found: stays, distance_m, needed_m }) => {
                Err(FleetError::TargetOccupied {
                    other,
                    reason: stays.reason(),
                    distance_m,
                    needed_m,
                })
            }
            None => Ok(()),
        }
    }

    /// A pose reset of `robot_id` to `point_m` keeps its footprint inside the walls and
    /// clear (footprints and both margins) of every other robot's pose: else the two
    /// estimates overlap and avoidance would push both robots apart with no command.
    pub(super) fn check_reset_clear(
        &self,
        robot_id: &RobotId,
        point_m: [f64; 2],
        radius_m: f64,
    ) -> Result<(), FleetError> {
        check_footprint_fits(point_m[0], point_m[1], radius_m, &self.config.site)?;
        match self.first_reached(Some(robot_id), point_m, radius_m, |_, _| Some(())) {
            Some(Reached { other, distance_m, needed_m, .. }) => {
                Err(FleetError::PoseOverlaps { other, distance_m, needed_m })
            }
            None => Ok(()),
        }
    }

    /// The first robot (in id order, but `robot_id`) with a pose that `select` picks and that
    /// a footprint of `radius_m` at `point_m` reaches, footprints and both margins.
    fn first_reached<T>(
        &self,
        robot_id: Option<&RobotId>,
        point_m: [f64; 2],
        radius_m: f64,
        select: impl Fn(&RobotId, &RobotEntry) -> Option<T>,
    ) -> Option<Reached<T>> {
        let margin_m = self.config.avoidance.safety_margin_m;
        self.robots.iter().find_map(|(other_id, other)| {
            if Some(other_id) == robot_id {
                return None;
            }
            let pose = other.presence.pose.as_ref()?;
            let found = select(other_id, other)?;
            let needed_m = radius_m
                + other.limits(&self.config.controller).footprint_radius_m
                + 2.0 * margin_m;
            let distance_m = (pose.x_m - point_m[0]).hypot(pose.y_m - point_m[1]);
            (distance_m < needed_m).then(|| Reached {
                other: other_id.clone(),
                found,
                distance_m,
                needed_m,
            })
        })
    }

    /// Stops whatever the coordinator drives an idle parked robot to on its own (making way,
    /// making room, coming back to its spot) and holds the robot where it stands until its
    /// next goal or mission (`DELETE /api/robots/{id}/parking`). Refused for an unknown robot
    /// and for one that is not parked ([`FleetError::NotParked`]).
    pub fn release_parking(
        &mut self,
        robot_id: &RobotId,
        now_ms: u64,
    ) -> Result<(RobotView, Vec<Effect>), FleetError> {
        let entry = self
            .robots
            .get(robot_id)
            .filter(|entry| entry.presence.pose.is_some())
            .ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        if self.parked_view(entry).is_none() {
            return Err(FleetError::NotParked(robot_id.clone()));
        }
        let driven = entry.motion.commanded_m_per_s.is_some();
        let mut effects = Vec::new();
        if let Some(entry) = self.robots.get_mut(robot_id) {
            entry.parking.parked = Parked::Held;
        }
        if driven {
            self.send_stop(robot_id, now_ms, &mut effects);
        }
        let view =
            self.robot(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        Ok((view, effects))
    }

    /// The parking spot of an idle parked robot, for its view.
    pub(super) fn parked_view(&self, entry: &RobotEntry) -> Option<ParkedView> {
        let Parked::At([x_m, y_m]) = entry.parking.parked else { return None };
        let busy = entry.active_goal().is_some()
            || entry.teleop.is_some()
            || entry
                .mission
                .and_then(|id| self.missions.get(&id))
                .is_some_and(|record| !record.status.state.is_terminal());
        (!busy).then_some(ParkedView { x_m, y_m, moving: entry.motion.commanded_m_per_s.is_some() })
    }

    /// Before each plan: robots that came to rest after their goal park there, idle robots
    /// park where they stand (with idle parking on), and a parked robot someone else moves
    /// parks again once it is at rest. Every spot is inside the walls.
    pub(super) fn update_parking(&mut self) {
        let park_idle = self.config.park_idle_robots;
        let margin_m = self.config.avoidance.safety_margin_m;
        let site = std::sync::Arc::clone(&self.config.site);
        let controller = self.config.controller;
        let running: Vec<bool> = self
            .robots
            .values()
            .map(|entry| {
                entry
                    .mission
                    .and_then(|id| self.missions.get(&id))
                    .is_some_and(|record| !record.status.state.is_terminal())
            })
            .collect();
        for (entry, running) in self.robots.values_mut().zip(running) {
            let Some(pose) = entry.presence.pose.as_ref() else { continue };
            if entry.parking.reset_pending.is_some() {
                continue;
            }
            let speed_m_per_s = pose.vx_m_per_s.hypot(pose.vy_m_per_s);
            let idle = entry.active_goal().is_none() && entry.teleop.is_none() && !running;
            entry.parking.parked = match entry.parking.parked {
                Parked::At(_)
                    if idle
                        && entry.motion.commanded_m_per_s.is_none()
                        && speed_m_per_s > MOVED_BY_OTHERS_M_PER_S =>
                {
                    Parked::WhenAtRest
                }
                Parked::No
                    if !(park_idle && idle && entry.presence.state == RobotState::Online) =>
                {
                    Parked::No
                }
                Parked::WhenAtRest | Parked::No if speed_m_per_s < AT_REST_M_PER_S => {
                    let radius_m = entry.limits(&controller).footprint_radius_m;
                    Parked::At(spot_inside([pose.x_m, pose.y_m], radius_m, margin_m, &site))
                }
                parked => parked,
            };
        }
    }
    /// Which robots, in the order of `self.robots`, are parked by their last goal and may
    /// make way in the next plan: online, commandable and idle (no goal, teleop or running
    /// mission), with no pose reset on its way.
    pub(super) fn may_make_way(&self) -> Vec<bool> {
        self.robots
            .iter()
            .map(|(id, entry)| {
                self.config.avoidance.make_way
                    && matches!(entry.parking.parked, Parked::At(_))
                    // A pose may still be in the frame from before a reset.
                    && entry.parking.reset_pending.is_none()
                    && entry.teleop.is_none()
                    && entry.goal.as_ref().is_none_or(|record| record.tracker.is_none())
                    && entry
                        .mission
                        .and_then(|id| self.missions.get(&id))
                        .is_none_or(|record| record.status.state.is_terminal())
                    && entry.presence.state == RobotState::Online
                    && self.commandable(id).is_ok()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use proto::{DriveGoal, FleetEvent, MissionRequest, Pose, PoseReset, Waypoint};

    use super::super::{Fleet, FleetConfig, MissionError};
    use super::*;

    fn field() -> Site {
        Site::vex_field()
    }

    fn id(name: &str) -> RobotId {
        RobotId::new(name).expect("valid id")
    }

    fn pose_at(robot: &str, x_m: f64, y_m: f64, v_m_per_s: [f64; 2]) -> Pose {
        let [vx_m_per_s, vy_m_per_s] = v_m_per_s;
        Pose {
            vx_m_per_s,
            vy_m_per_s,
            vx_robot_m_per_s: vx_m_per_s,
            vy_robot_m_per_s: vy_m_per_s,
            ..super::super::tests::pose(robot, x_m, y_m, 0.0)
        }
    }

    /// A fleet with robots at rest where `at` says, online at t = 0.
    fn fleet_with(at: &[(&str, f64, f64)], park_idle_robots: bool) -> Fleet {
        let config = FleetConfig {
            park_idle_robots,
            ..FleetConfig::new(std::sync::Arc::new(field()), "coord-test".into())
        };
        let mut fleet = Fleet::new(config);
        for (robot, x_m, y_m) in at {
            fleet.on_alive(id(robot), true, 0);
            fleet.on_pose(pose_at(robot, *x_m, *y_m, [0.0, 0.0]), 0);
        }
        fleet.tick(0, 0.025);
        fleet
    }

    fn goal(x_m: f64, y_m: f64) -> DriveGoal {
        super::super::tests::goal(x_m, y_m, 0.0)
    }

    fn occupant(
        result: Result<impl std::fmt::Debug, FleetError>,
    ) -> Option<(String, &'static str)> {
        match result {
            Err(FleetError::TargetOccupied { other, reason, .. }) => {
                Some((other.as_str().to_owned(), reason))
            }
            _ => None,
        }
    }

    #[test]
    fn a_robot_is_listed_from_its_first_pose_on() {
        let mut fleet = fleet_with(&[], true);
        let mut status = None;
        // A robot's token and status, but never a pose (it never came up): not listed, and
        // nothing about it goes to clients.
        let mut effects = fleet.on_alive(id("r4"), true, 0);
        if let Ok(example) =
            proto::decode::<proto::RobotStatus>(proto::RobotStatus::EXAMPLE_JSON.as_bytes())
        {
            let example = proto::RobotStatus { robot_id: id("r4"), ..example };
            status = Some(example.clone());
            effects.extend(fleet.on_status(example, 10));
        }
        effects.extend(fleet.on_alive(id("r4"), false, 20));
        effects.extend(fleet.tick(2_000, 0.025));
        assert!(status.is_some(), "the status example decodes");
        assert!(fleet.robots().is_empty());
        assert!(fleet.robot(&id("r4")).is_none());
        assert_eq!(fleet.robot_count(), 0);
        assert!(
            !effects.iter().any(|effect| matches!(effect, Effect::Broadcast(_))),
            "{effects:?}"
        );
        // Its first pose lists it, with the status that came before.
        let effects = fleet.on_pose(pose_at("r4", 1.0, 1.0, [0.0, 0.0]), 2_010);
        assert_eq!(fleet.robots().len(), 1);
        assert!(
            effects
                .iter()
                .any(|effect| matches!(effect, Effect::Broadcast(FleetEvent::Status { .. })))
        );
    }

    #[test]
    fn an_offline_robot_leaves_the_view_after_the_expiry_unless_a_paused_mission_holds_it() {
        let mut fleet = fleet_with(&[("r0", 1.0, 1.0), ("r1", 2.5, 2.5)], true);
        let mission = MissionRequest {
            waypoints: vec![Waypoint::at(2.5, 1.0)],
            repeat: proto::Repeat::Count(1),
            priority: 0,
        };
        fleet.start_mission(&id("r1"), mission, 0).expect("mission");
        // Both go offline; r1's mission pauses.
        fleet.tick(1_100, 0.025);
        assert_eq!(fleet.robot(&id("r0")).map(|view| view.state), Some(RobotState::Offline));
        let expiry_ms = super::super::DEFAULT_OFFLINE_EXPIRY_MS;
        assert!(
            fleet.tick(expiry_ms - 1, 0.025).iter().all(|effect| !matches!(
                effect,
                Effect::Broadcast(FleetEvent::RobotRemoved { .. })
            ))
        );
        let effects = fleet.tick(expiry_ms + 1_000, 0.025);
        assert!(effects.iter().any(|effect| matches!(
            effect,
            Effect::Broadcast(FleetEvent::RobotRemoved { robot_id }) if robot_id.as_str() == "r0"
        )));
        let left: Vec<String> =
            fleet.robots().iter().map(|view| view.robot_id.as_str().to_owned()).collect();
        assert_eq!(left, ["r1"], "the paused mission keeps r1");
        // No expiry: kept until removed.
        let mut keep = Fleet::new(FleetConfig {
            offline_expiry_ms: None,
            ..FleetConfig::new(std::sync::Arc::new(field()), "coord-test".into())
        });
        keep.on_pose(pose_at("r0", 1.0, 1.0, [0.0, 0.0]), 0);
        keep.tick(10 * expiry_ms, 0.025);
        assert_eq!(keep.robots().len(), 1);
    }

    #[test]
    fn a_target_on_a_robot_that_will_not_move_is_refused_naming_it() {
        // Parked idle robots make room: a goal onto one is accepted.
        let mut fleet = fleet_with(&[("r0", 1.0, 1.0), ("r1", 2.0, 1.5)], true);
        assert!(fleet.robot(&id("r1")).and_then(|view| view.parked).is_some());
        assert!(fleet.set_goal(&id("r0"), goal(2.0, 1.6), 0).is_ok());
        // Without idle parking, a robot never driven stays where it is.
        let mut fleet = fleet_with(&[("r0", 1.0, 1.0), ("r1", 2.0, 1.5)], false);
        let refused = occupant(fleet.set_goal(&id("r0"), goal(2.0, 1.6), 0));
        assert_eq!(refused, Some(("r1".into(), StaysPut::NeverDriven.reason())));
        // Clear of it (both footprints and margins): accepted.
        assert!(fleet.set_goal(&id("r0"), goal(1.47, 1.5), 0).is_ok());
        // An e-stopped robot, a held one, an offline one.
        let mut fleet = fleet_with(&[("r0", 1.0, 1.0), ("r1", 2.0, 1.5), ("r2", 2.8, 2.8)], true);
        fleet.set_robot_estop(&id("r1"), true, 0).expect("estop");
        let refused = occupant(fleet.set_goal(&id("r0"), goal(2.0, 1.8), 0));
        assert_eq!(refused, Some(("r1".into(), StaysPut::Estopped.reason())));
        fleet.release_parking(&id("r2"), 0).expect("parked");
        let refused = occupant(fleet.set_goal(&id("r0"), goal(2.8, 2.5), 0));
        assert_eq!(refused, Some(("r2".into(), StaysPut::Held.reason())));
        // Missions: a waypoint on it is refused the same way, naming it.
        let mission = MissionRequest {
            waypoints: vec![Waypoint::at(1.5, 2.5), Waypoint::at(2.0, 1.7)],
            repeat: proto::Repeat::Count(1),
            priority: 0,
        };
        match fleet.start_mission(&id("r0"), mission.clone(), 0) {
            Err(MissionError::Fleet(FleetError::TargetOccupied { other, .. })) => {
                assert_eq!(other.as_str(), "r1");
            }
            other => panic!("{other:?}"),
        }
        // A fleet mission may go to the held robot itself, but not to the e-stopped one.
        assert!(matches!(
            fleet.submit_mission(mission, 0),
            Err(MissionError::Fleet(FleetError::TargetOccupied { .. }))
        ));
        fleet.on_pose(pose_at("r0", 1.0, 1.0, [0.0, 0.0]), 1_000);
        fleet.tick(1_100, 0.025);
        let refused = occupant(fleet.set_goal(&id("r0"), goal(2.0, 1.8), 1_100));
        assert_eq!(refused.map(|(other, _)| other), Some("r1".into()));
    }

    #[test]
    fn a_pose_reset_onto_another_robot_or_across_the_wall_is_refused() {
        let mut fleet = fleet_with(&[("r0", 1.0, 1.0), ("r1", 2.6, 1.0)], true);
        let reset = |x_m, y_m| PoseReset { x_m, y_m, heading_rad: 0.0 };
        match fleet.reset_pose(&id("r0"), reset(2.6, 1.0)) {
            Err(MissionError::Fleet(FleetError::PoseOverlaps { other, distance_m, needed_m })) => {
                assert_eq!(other.as_str(), "r1");
                assert!(distance_m < 1e-9 && (needed_m - 0.52).abs() < 1e-9, "{needed_m}");
            }
            other => panic!("{other:?}"),
        }
        for (x_m, y_m) in [(0.01, 0.01), (1.0, 3.5), (3.5, 2.0)] {
            assert!(
                matches!(
                    fleet.reset_pose(&id("r0"), reset(x_m, y_m)),
                    Err(MissionError::Fleet(FleetError::TargetBlocked(_)))
                ),
                "({x_m}, {y_m})"
            );
        }
        assert!(fleet.reset_pose(&id("r0"), reset(2.0, 2.0)).is_ok());
    }

    #[test]
    fn idle_robots_park_and_a_release_stops_them_and_holds_them_where_they_stand() {
        let mut fleet = fleet_with(&[("r0", 1.0, 1.0)], true);
        let parked = fleet.robot(&id("r0")).and_then(|view| view.parked);
        assert_eq!(parked, Some(ParkedView { x_m: 1.0, y_m: 1.0, moving: false }));
        // Driven off its spot (as if making way), the coordinator brings it back.
        fleet.on_pose(pose_at("r0", 1.2, 1.0, [0.0, 0.0]), 25);
        let effects = fleet.tick(50, 0.025);
        assert!(effects.iter().any(|effect| matches!(effect, Effect::SendVelocity(..))));
        assert_eq!(
            fleet.robot(&id("r0")).and_then(|view| view.parked).map(|p| p.moving),
            Some(true)
        );
        // Released: one zero velocity, then nothing, and no spot any more.
        let (view, effects) = fleet.release_parking(&id("r0"), 60).expect("released");
        assert!(view.parked.is_none());
        match effects.as_slice() {
            [Effect::SendVelocity(robot_id, stop)] => {
                assert_eq!(robot_id.as_str(), "r0");
                assert_eq!([stop.vx_m_per_s, stop.vy_m_per_s], [0.0, 0.0]);
            }
            other => panic!("{other:?}"),
        }
        for now_ms in [75, 100, 125] {
            assert!(
                !fleet.tick(now_ms, 0.025).iter().any(|e| matches!(e, Effect::SendVelocity(..)))
            );
        }
        assert!(matches!(fleet.release_parking(&id("r0"), 150), Err(FleetError::NotParked(_))));
        assert!(matches!(fleet.release_parking(&id("r9"), 150), Err(FleetError::UnknownRobot(_))));
    }

    #[test]
    fn a_parked_robot_someone_else_moves_parks_where_it_stops_and_spots_stay_inside_the_walls() {
        let mut fleet = fleet_with(&[("r0", 1.0, 1.0)], true);
        // Driven by someone else (no command from the coordinator): its spot follows it.
        fleet.on_pose(pose_at("r0", 1.5, 1.0, [0.3, 0.0]), 25);
        fleet.tick(50, 0.025);
        fleet.on_pose(pose_at("r0", 2.0, 1.0, [0.0, 0.0]), 75);
        let effects = fleet.tick(100, 0.025);
        assert!(!effects.iter().any(|effect| matches!(effect, Effect::SendVelocity(..))));
        let parked = fleet.robot(&id("r0")).and_then(|view| view.parked);
        assert_eq!(parked, Some(ParkedView { x_m: 2.0, y_m: 1.0, moving: false }));
        // Come to rest against the wall: its spot is inside, never in the wall.
        fleet.on_pose(pose_at("r0", 0.5, 0.15, [0.3, 0.0]), 125);
        fleet.tick(150, 0.025);
        fleet.on_pose(pose_at("r0", 0.5, 0.2, [0.0, 0.0]), 175);
        fleet.tick(200, 0.025);
        let parked = fleet.robot(&id("r0")).and_then(|view| view.parked).expect("parked");
        assert!((parked.y_m - 0.26).abs() < 2e-3 && (parked.x_m - 0.5).abs() < 2e-3, "{parked:?}");
    }

    #[test]
    fn spots_move_inside_the_walls_and_off_obstacles_by_the_least_amount() {
        let near = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]) < 2e-3;
        let field = field();
        assert_eq!(spot_inside([1.0, 2.0], 0.23, 0.03, &field), [1.0, 2.0]);
        let corner = spot_inside([0.01, 0.01], 0.23, 0.03, &field);
        assert!(near(corner, [0.26, 0.26]), "{corner:?}");
        let far = spot_inside([3.66, 1.0], 0.23, 0.03, &field);
        assert!(near(far, [3.40, 1.0]), "{far:?}");
        // Next to an obstacle: just clear of it.
        let shelf = site::Named {
            name: "shelf".into(),
            polygon: site::Polygon::rectangle(1.0, 1.0, 2.0, 1.5).expect("rectangle"),
        };
        let site = Site::build("t".into(), Some([3.66, 3.66]), None, vec![shelf], vec![], vec![])
            .expect("site");
        let off = spot_inside([1.5, 1.6], 0.23, 0.03, &site);
        assert!(near(off, [1.5, 1.76]), "{off:?}");
        // A site too narrow for the footprint: its middle.
        let narrow = Site::rectangle("narrow", 0.4, 3.66).expect("site");
        assert_eq!(spot_inside([0.0, 1.0], 0.23, 0.03, &narrow), [0.2, 1.83]);
    }

    #[test]
    fn a_footprint_across_the_wall_or_on_an_obstacle_names_it() {
        let field = field();
        assert!(check_footprint_fits(1.0, 1.0, 0.23, &field).is_ok());
        for (x_m, y_m) in [(0.1, 1.0), (1.0, 3.5), (3.6, 0.0)] {
            match check_footprint_fits(x_m, y_m, 0.23, &field) {
                Err(FleetError::TargetBlocked(blocked)) => {
                    assert_eq!(blocked.by, site::BlockedBy::Wall, "({x_m}, {y_m})");
                }
                other => panic!("({x_m}, {y_m}): {other:?}"),
            }
        }
    }
}
