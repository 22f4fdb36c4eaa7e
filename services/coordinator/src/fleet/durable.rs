//! The fleet's durable state: what a restart must not forget, as records a store keeps
//! ([`crate::store`]), and how a fleet is rebuilt from them.
//!
//! [`FleetImage`] is the whole durable state: the fleet e-stop, the next goal and mission ids
//! (never reused), the queue's order, every mission kept (queued, running, paused and the
//! ended history the API lists) and, per robot, its current or last goal, its parking, its
//! held e-stop and its mission. [`Fleet::changes_since`] compares the fleet with the image a
//! store holds and returns only the rows that differ ([`Changes`]); a store writes them in one
//! transaction and the image takes them ([`FleetImage::apply`]). What changes every tick (a
//! goal's or mission's distance to go) is not durable, so a fleet driving along writes
//! nothing until something happens: a goal accepted or ended, a waypoint reached, a pause.
//!
//! [`Fleet::restore`] is the rule after a restart:
//! - queued missions stay queued, in their order; paused ones stay paused;
//! - running missions continue toward their current waypoint and round from wherever the
//!   robot is; a dwell under way starts over;
//! - active goals continue toward their target, with their timeout counted afresh;
//! - parked robots keep their spots; held robot e-stops and the fleet e-stop stay latched;
//! - a robot that does not come back within [`FleetConfig::recovery_grace_ms`] of the
//!   restart is offline as any other: its goal ends `aborted` ("robot went offline") and its
//!   mission is paused (`robot_offline`).
//!
//! Every robot restored is unlisted until its first pose, as at any start.

use std::collections::BTreeMap;

use drive::{GoalPose, GoalTracker};
use proto::{FleetEvent, GoalStatus, MissionState, MissionStatus, RobotId};
use serde::{Deserialize, Serialize};

use super::goals::{GoalRecord, goal_controller};
use super::missions::{MissionRecord, mission_controller};
use super::parking::Parked;
use super::{Effect, Fleet, FleetConfig, RobotEntry};
use crate::mission::MissionCore;

/// The fleet-wide part of the durable state.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FleetMeta {
    /// The fleet e-stop is engaged.
    pub estop_engaged: bool,
    /// The id the next goal gets.
    pub next_goal_id: u64,
    /// The id the next mission gets.
    pub next_mission_id: u64,
    /// Queued missions' ids, in the queue's order.
    pub queue: Vec<u64>,
}

/// Where a robot parks, as stored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ParkedRecord {
    /// Held where it stands until its next goal.
    Held,
    /// Parks where it comes to rest.
    WhenAtRest,
    /// Parked on this spot (floor frame).
    At {
        /// Spot x, m.
        x_m: f64,
        /// Spot y, m.
        y_m: f64,
    },
}

/// One robot's durable state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotRecord {
    /// Its current or last goal, without the distances of the moment.
    pub goal: Option<GoalStatus>,
    /// Its parking, if it is parked or held.
    pub parked: Option<ParkedRecord>,
    /// The coordinator holds its own e-stop engaged.
    pub estop_engaged: bool,
    /// Its current or last mission.
    pub mission: Option<u64>,
}

/// The whole durable state, as a store holds it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FleetImage {
    /// Fleet-wide state.
    pub meta: FleetMeta,
    /// Every mission kept, by id, without the distances of the moment.
    pub missions: BTreeMap<u64, MissionStatus>,
    /// Robots with anything durable, by id.
    pub robots: BTreeMap<RobotId, RobotRecord>,
}

/// The rows of the durable state that changed: one transaction's worth.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Changes {
    /// The fleet-wide state, when it changed.
    pub meta: Option<FleetMeta>,
    /// Missions new or changed.
    pub missions: Vec<MissionStatus>,
    /// Missions no longer kept (pruned history).
    pub missions_removed: Vec<u64>,
    /// Robots new or changed.
    pub robots: Vec<(RobotId, RobotRecord)>,
    /// Robots with nothing durable any more (removed, expired, or idle and unparked).
    pub robots_removed: Vec<RobotId>,
}

impl Changes {
    /// Nothing changed.
    pub fn is_empty(&self) -> bool {
        self.meta.is_none()
            && self.missions.is_empty()
            && self.missions_removed.is_empty()
            && self.robots.is_empty()
            && self.robots_removed.is_empty()
    }

    /// Rows written or deleted.
    pub fn rows(&self) -> usize {
        usize::from(self.meta.is_some())
            + self.missions.len()
            + self.missions_removed.len()
            + self.robots.len()
            + self.robots_removed.len()
    }
}

impl FleetImage {
    /// Takes the changes a store has just written.
    pub fn apply(&mut self, changes: &Changes) {
        if let Some(meta) = &changes.meta {
            self.meta = meta.clone();
        }
        for mission in &changes.missions {
            self.missions.insert(mission.mission_id, mission.clone());
        }
        for mission_id in &changes.missions_removed {
            self.missions.remove(mission_id);
        }
        for (robot_id, record) in &changes.robots {
            self.robots.insert(robot_id.clone(), record.clone());
        }
        for robot_id in &changes.robots_removed {
            self.robots.remove(robot_id);
        }
    }
}

/// A mission as stored: its status without the distance of the moment.
fn stored_mission(status: &MissionStatus) -> MissionStatus {
    MissionStatus { distance_m: None, ..status.clone() }
}

/// A goal as stored: its status without the distances of the moment.
fn stored_goal(status: &GoalStatus) -> GoalStatus {
    GoalStatus { distance_m: None, heading_error_rad: None, ..status.clone() }
}

/// Whether `status` is stored as `stored`, the distances of the moment aside (compared
/// without cloning: the walk runs every tick).
fn same_mission(status: &MissionStatus, stored: &MissionStatus) -> bool {
    let MissionStatus {
        mission_id,
        robot_id,
        state,
        reason,
        waypoints,
        repeat,
        priority,
        current_waypoint,
        round,
        reached,
        mission_update_id,
        distance_m: _,
        accepted_ms,
        updated_ms,
    } = status;
    *mission_id == stored.mission_id
        && *robot_id == stored.robot_id
        && *state == stored.state
        && *reason == stored.reason
        && *waypoints == stored.waypoints
        && *repeat == stored.repeat
        && *priority == stored.priority
        && *current_waypoint == stored.current_waypoint
        && *round == stored.round
        && *reached == stored.reached
        && *mission_update_id == stored.mission_update_id
        && *accepted_ms == stored.accepted_ms
        && *updated_ms == stored.updated_ms
}

/// Whether `status` is stored as `stored`, the distances of the moment aside.
fn same_goal(status: &GoalStatus, stored: &GoalStatus) -> bool {
    let GoalStatus {
        goal_id,
        robot_id,
        goal,
        state,
        reason,
        accepted_ms,
        updated_ms,
        distance_m: _,
        heading_error_rad: _,
    } = status;
    *goal_id == stored.goal_id
        && *robot_id == stored.robot_id
        && *goal == stored.goal
        && *state == stored.state
        && *reason == stored.reason
        && *accepted_ms == stored.accepted_ms
        && *updated_ms == stored.updated_ms
}

fn parked_record(parked: Parked) -> Option<ParkedRecord> {
    match parked {
        Parked::No => None,
        Parked::Held => Some(ParkedRecord::Held),
        Parked::WhenAtRest => Some(ParkedRecord::WhenAtRest),
        Parked::At([x_m, y_m]) => Some(ParkedRecord::At { x_m, y_m }),
    }
}

fn parked_from(record: Option<ParkedRecord>) -> Parked {
    match record {
        None => Parked::No,
        Some(ParkedRecord::Held) => Parked::Held,
        Some(ParkedRecord::WhenAtRest) => Parked::WhenAtRest,
        Some(ParkedRecord::At { x_m, y_m }) => Parked::At([x_m, y_m]),
    }
}

/// Whether the robot has anything durable.
fn is_durable(entry: &RobotEntry) -> bool {
    entry.goal.is_some()
        || entry.parking.parked != Parked::No
        || entry.estop_engaged
        || entry.mission.is_some()
}

/// Whether the robot's durable state is stored as `stored`.
fn same_robot(entry: &RobotEntry, stored: &RobotRecord) -> bool {
    entry.estop_engaged == stored.estop_engaged
        && entry.mission == stored.mission
        && parked_record(entry.parking.parked) == stored.parked
        && match (&entry.goal, &stored.goal) {
            (None, None) => true,
            (Some(record), Some(stored)) => same_goal(&record.status, stored),
            _ => false,
        }
}

fn robot_record(entry: &RobotEntry) -> RobotRecord {
    RobotRecord {
        goal: entry.goal.as_ref().map(|record| stored_goal(&record.status)),
        parked: parked_record(entry.parking.parked),
        estop_engaged: entry.estop_engaged,
        mission: entry.mission,
    }
}

impl Fleet {
    /// The fleet-wide durable state now.
    fn meta(&self) -> FleetMeta {
        FleetMeta {
            estop_engaged: self.estop_engaged,
            next_goal_id: self.next_goal_id,
            next_mission_id: self.next_mission_id,
            queue: self.queue.clone(),
        }
    }

    /// What differs between the fleet's durable state and `image` (what a store holds).
    pub fn changes_since(&self, image: &FleetImage) -> Changes {
        let mut changes = Changes::default();
        let meta_same = image.meta.estop_engaged == self.estop_engaged
            && image.meta.next_goal_id == self.next_goal_id
            && image.meta.next_mission_id == self.next_mission_id
            && image.meta.queue == self.queue;
        if !meta_same {
            changes.meta = Some(self.meta());
        }
        for (mission_id, record) in &self.missions {
            let same =
                image.missions.get(mission_id).is_some_and(|s| same_mission(&record.status, s));
            if !same {
                changes.missions.push(stored_mission(&record.status));
            }
        }
        changes.missions_removed =
            image.missions.keys().filter(|id| !self.missions.contains_key(id)).copied().collect();
        for (robot_id, entry) in &self.robots {
            if !is_durable(entry) {
                continue;
            }
            if !image.robots.get(robot_id).is_some_and(|stored| same_robot(entry, stored)) {
                changes.robots.push((robot_id.clone(), robot_record(entry)));
            }
        }
        changes.robots_removed = image
            .robots
            .keys()
            .filter(|id| !self.robots.get(id).is_some_and(is_durable))
            .cloned()
            .collect();
        changes
    }

    /// The whole durable state (what [`Fleet::changes_since`] an empty image returns).
    pub fn image(&self) -> FleetImage {
        let mut image = FleetImage::default();
        image.apply(&self.changes_since(&FleetImage::default()));
        image.meta = self.meta();
        image
    }

    /// A fleet rebuilt from a store's `image` at `now_ms` (see the module's rules).
    pub fn restore(config: FleetConfig, image: &FleetImage, now_ms: u64) -> Fleet {
        let mut fleet = Fleet::new(config);
        let highest_mission = image.missions.keys().next_back().copied().unwrap_or(0);
        let highest_goal =
            image.robots.values().filter_map(|r| r.goal.as_ref()).map(|g| g.goal_id).max();
        fleet.estop_engaged = image.meta.estop_engaged;
        fleet.next_mission_id = image.meta.next_mission_id.max(highest_mission + 1);
        fleet.next_goal_id = image.meta.next_goal_id.max(highest_goal.unwrap_or(0) + 1);
        fleet.queue = image
            .meta
            .queue
            .iter()
            .copied()
            .filter(|id| image.missions.get(id).is_some_and(|m| m.state == MissionState::Queued))
            .collect();
        for status in image.missions.values() {
            fleet
                .missions
                .insert(status.mission_id, MissionRecord { status: status.clone(), core: None });
        }
        for (robot_id, stored) in &image.robots {
            let mut entry = RobotEntry::new();
            entry.estop_engaged = stored.estop_engaged;
            entry.parking.parked = parked_from(stored.parked);
            entry.mission = stored.mission;
            entry.goal = stored.goal.clone().map(|status| GoalRecord { status, tracker: None });
            // Counted from the restart: expiry, and the grace to come back.
            entry.presence.last_seen_ms = Some(now_ms);
            entry.presence.recovering = true;
            fleet.robots.get_or_insert_with(robot_id, || entry);
        }
        let ids: Vec<RobotId> = fleet.robots.keys().cloned().collect();
        for robot_id in &ids {
            fleet.rebuild_controllers(robot_id);
        }
        fleet.recovery_until_ms = Some(now_ms + fleet.config.recovery_grace_ms);
        fleet
    }

    /// A standby's view of what the leader stored: the durable state becomes `image`, while
    /// presence (poses, statuses, what the standby saw itself) stays. The standby drives
    /// nothing; [`Fleet::take_over`] makes it the leader from the image it last followed.
    /// Returns the events of what changed (missions, goals, the fleet e-stop), for the
    /// standby's WebSocket clients.
    pub fn follow(&mut self, image: &FleetImage, now_ms: u64) -> Vec<Effect> {
        let mut events = Vec::new();
        for (mission_id, status) in &image.missions {
            let same =
                self.missions.get(mission_id).is_some_and(|m| same_mission(&m.status, status));
            if !same {
                events.push(FleetEvent::Mission { mission: status.clone() });
            }
        }
        for (robot_id, stored) in &image.robots {
            let Some(goal) = &stored.goal else { continue };
            let known = self.robots.get(robot_id).and_then(|entry| entry.goal.as_ref());
            if !known.is_some_and(|record| same_goal(&record.status, goal)) {
                events.push(FleetEvent::Goal { goal: goal.clone() });
            }
        }
        if image.meta.estop_engaged != self.estop_engaged {
            events.push(FleetEvent::Estop { engaged: image.meta.estop_engaged });
        }
        let mut restored = Fleet::restore(self.config.clone(), image, now_ms);
        self.estop_engaged = restored.estop_engaged;
        self.next_goal_id = restored.next_goal_id;
        self.next_mission_id = restored.next_mission_id;
        self.queue = std::mem::take(&mut restored.queue);
        self.missions = std::mem::take(&mut restored.missions);
        let mut stored: BTreeMap<RobotId, RobotEntry> =
            std::mem::take(&mut restored.robots).into_entries().collect();
        for (robot_id, entry) in self.robots.iter_mut() {
            match stored.remove(robot_id) {
                Some(stored) => {
                    entry.goal = stored.goal;
                    entry.parking.parked = stored.parking.parked;
                    entry.estop_engaged = stored.estop_engaged;
                    entry.mission = stored.mission;
                }
                None => {
                    entry.goal = None;
                    entry.parking.parked = Parked::No;
                    entry.estop_engaged = false;
                    entry.mission = None;
                }
            }
        }
        // Robots stored but not seen by the standby: as after a restart.
        for (robot_id, entry) in stored {
            self.robots.get_or_insert_with(&robot_id, || entry);
        }
        events.into_iter().map(Effect::Broadcast).collect()
    }

    /// The standby takes the lead at `now_ms` from the image it follows: as after a restart
    /// ([`Fleet::restore`]), robots not back within the grace end their goals and pause.
    pub fn take_over(&mut self, image: &FleetImage, now_ms: u64) -> Vec<Effect> {
        let effects = self.follow(image, now_ms);
        // Built at the restore with default limits; now with each robot's as the standby
        // knows them (a follower drives nothing, so it needs none before).
        let ids: Vec<RobotId> = self.robots.keys().cloned().collect();
        for robot_id in &ids {
            self.rebuild_controllers(robot_id);
        }
        self.recovery_until_ms = Some(now_ms + self.config.recovery_grace_ms);
        effects
    }

    /// (Re)builds the restored robot's goal tracker and mission core with its limits as the
    /// fleet knows them now: at the restore (defaults), and again at its first status.
    pub(super) fn rebuild_controllers(&mut self, robot_id: &RobotId) {
        let Some(entry) = self.robots.get_mut(robot_id) else { return };
        let limits = entry.limits(&self.config.controller);
        if let Some(record) = entry.goal.as_mut()
            && !record.status.state.is_terminal()
        {
            let goal = &record.status.goal;
            let controller = goal_controller(&self.config, &limits, goal);
            let target = GoalPose { x_m: goal.x_m, y_m: goal.y_m, heading_rad: goal.heading_rad };
            // A goal the controller refuses now was accepted by it before: it cannot fail,
            // but if it did, the goal would stay without a tracker and end at the grace.
            record.tracker = GoalTracker::new(target, controller).ok();
        }
        let controller = mission_controller(&self.config, &limits);
        if let Some(record) = entry.mission.and_then(|id| self.missions.get_mut(&id))
            && !record.status.state.is_terminal()
            && record.status.state != MissionState::Queued
        {
            let status = &record.status;
            record.core = Some(MissionCore::resume(
                status.waypoints.clone(),
                status.repeat.rounds(),
                controller,
                status.current_waypoint,
                status.round,
                status.reached,
            ));
        }
    }
}

#[cfg(test)]
mod tests {
    use proto::{GoalState, MissionRequest, Pose, Repeat, RobotId, Waypoint};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    use super::super::tests::{goal, pose};
    use super::super::{Effect, Fleet, FleetConfig, NOT_BACK_REASON, PAUSE_OFFLINE};
    use super::*;

    const DT_MS: u64 = 25;
    const FIELD_M: f64 = 3.66;

    fn id(name: &str) -> RobotId {
        RobotId::new(name).expect("valid id")
    }

    fn config() -> FleetConfig {
        FleetConfig::new(
            std::sync::Arc::new(site::Site::rectangle("durable", FIELD_M, FIELD_M).expect("site")),
            "durable-test".into(),
        )
    }

    /// Point robots that follow their commanded floor velocity exactly, posing each step.
    struct Plant {
        poses: BTreeMap<RobotId, Pose>,
        velocities: BTreeMap<RobotId, [f64; 2]>,
    }

    impl Plant {
        fn new(fleet: &mut Fleet, at: &[(&str, f64, f64)]) -> Self {
            let mut poses = BTreeMap::new();
            for (name, x_m, y_m) in at {
                fleet.on_alive(id(name), true, 0);
                let pose = pose(name, *x_m, *y_m, 0.0);
                fleet.on_pose(pose.clone(), 0);
                poses.insert(id(name), pose);
            }
            Self { poses, velocities: BTreeMap::new() }
        }

        fn take(&mut self, effects: &[Effect]) {
            for effect in effects {
                if let Effect::SendVelocity(robot_id, goal) = effect {
                    self.velocities.insert(robot_id.clone(), [goal.vx_m_per_s, goal.vy_m_per_s]);
                }
            }
        }

        /// One step: the robots move, pose, and the fleet ticks.
        fn step(&mut self, fleet: &mut Fleet, now_ms: u64) {
            let dt_s = DT_MS as f64 / 1000.0;
            for (robot_id, pose) in &mut self.poses {
                let [vx, vy] = self.velocities.get(robot_id).copied().unwrap_or_default();
                pose.x_m = (pose.x_m + vx * dt_s).clamp(0.25, FIELD_M - 0.25);
                pose.y_m = (pose.y_m + vy * dt_s).clamp(0.25, FIELD_M - 0.25);
                pose.vx_m_per_s = vx;
                pose.vy_m_per_s = vy;
                pose.stamp_ms = now_ms;
                fleet.on_pose(pose.clone(), now_ms);
            }
            let effects = fleet.tick(now_ms, dt_s);
            self.take(&effects);
        }
    }

    /// A standby follows the leader's image while it sees the robots itself (presence kept,
    /// nothing driven), then takes over from the last image the leader stored: the mission
    /// goes on toward its waypoint and ends exactly once.
    #[test]
    fn a_standby_follows_the_stored_state_and_takes_over_from_it() {
        let mut leader = Fleet::new(config());
        let mut plant = Plant::new(&mut leader, &[("r0", 0.5, 0.5), ("r1", 3.0, 3.0)]);
        let mut standby = Fleet::new(config());
        for (robot_id, pose) in &plant.poses {
            standby.on_alive(robot_id.clone(), true, 0);
            standby.on_pose(pose.clone(), 0);
        }
        let request = MissionRequest {
            waypoints: vec![Waypoint::at(1.5, 0.5), Waypoint::at(1.5, 2.5)],
            repeat: Repeat::Count(2),
            priority: 0,
        };
        let (status, effects) = leader.start_mission(&id("r0"), request, 0).expect("accepted");
        plant.take(&effects);
        let (_, effects) = leader.set_robot_estop(&id("r1"), true, 0).expect("held");
        plant.take(&effects);
        let mut now_ms = 0;
        let mut followed_events = 0;
        while leader.mission(status.mission_id).expect("kept").current_waypoint < 1 {
            now_ms += DT_MS;
            plant.step(&mut leader, now_ms);
            for pose in plant.poses.values() {
                standby.on_pose(pose.clone(), now_ms);
            }
            if now_ms % 500 == 0 {
                let told = standby.follow(&leader.image(), now_ms);
                followed_events += told.len();
                let seen = standby.mission(status.mission_id).expect("followed");
                assert_eq!(seen.state, MissionState::Active);
            }
            assert!(now_ms < 20_000, "waypoint 0 reached");
        }
        // What the standby shows: the robots as it saw them, the leader's durable state.
        let view = standby.robot(&id("r0")).expect("listed");
        assert!(view.pose.is_some(), "presence is the standby's own");
        assert!(standby.robot(&id("r1")).expect("listed").estop_engaged, "the held e-stop");
        let following = standby.mission(status.mission_id).expect("followed").current_waypoint;
        assert!(following <= 1);
        // Its WebSocket clients heard of the mission (accepted) and of each stored change.
        assert!(followed_events >= 1, "the standby told its clients");
        assert!(standby.follow(&standby.image(), now_ms).is_empty(), "nothing new, nothing told");

        // The leader dies; the standby takes over from the last stored image.
        let _ = standby.take_over(&leader.image(), now_ms);
        plant.velocities.clear();
        let mut ends = 0;
        for _ in 0..4_000 {
            now_ms += DT_MS;
            plant.step(&mut standby, now_ms);
            if standby.mission(status.mission_id).expect("kept").state.is_terminal() {
                ends += 1;
                break;
            }
        }
        let mission = standby.mission(status.mission_id).expect("kept");
        assert_eq!((ends, mission.state, mission.round), (1, MissionState::Succeeded, 2));
        assert_eq!(mission.reached, 4);
        assert!(standby.robot(&id("r1")).expect("listed").estop_engaged, "still held");
        let held = plant.velocities.get(&id("r1"));
        assert!(held.is_none_or(|v| *v == [0.0, 0.0]), "the held robot was never driven: {held:?}");
    }

    fn random_point(rng: &mut StdRng) -> (f64, f64) {
        (rng.random_range(0.4..FIELD_M - 0.4), rng.random_range(0.4..FIELD_M - 0.4))
    }

    fn random_mission(rng: &mut StdRng) -> MissionRequest {
        let waypoints = (0..rng.random_range(1..4))
            .map(|_| {
                let (x_m, y_m) = random_point(rng);
                Waypoint::at(x_m, y_m)
            })
            .collect();
        let repeat = if rng.random_bool(0.3) {
            Repeat::Forever(proto::Forever::Forever)
        } else {
            Repeat::Count(rng.random_range(1..3))
        };
        MissionRequest { waypoints, repeat, priority: rng.random_range(0..3) }
    }

    /// One random operation of the API on the fleet (refusals are fine: they change nothing).
    fn random_op(fleet: &mut Fleet, plant: &mut Plant, rng: &mut StdRng, now_ms: u64) {
        let robot = id(&format!("r{}", rng.random_range(0..4)));
        let effects = match rng.random_range(0..10) {
            0 | 1 => {
                let (x_m, y_m) = random_point(rng);
                fleet
                    .set_goal(&robot, goal(x_m, y_m, 0.0), now_ms)
                    .map(|(_, e)| e)
                    .unwrap_or_default()
            }
            2 | 3 => fleet
                .submit_mission(random_mission(rng), now_ms)
                .map(|(_, e)| e)
                .unwrap_or_default(),
            4 => fleet
                .start_mission(&robot, random_mission(rng), now_ms)
                .map(|(_, e)| e)
                .unwrap_or_default(),
            5 => fleet.set_estop(!fleet.estop_engaged(), now_ms),
            6 => {
                let engaged = !fleet.robot_estops().contains(&robot);
                fleet.set_robot_estop(&robot, engaged, now_ms).map(|(_, e)| e).unwrap_or_default()
            }
            7 => fleet.pause_robot_mission(&robot, now_ms).map(|(_, e)| e).unwrap_or_default(),
            8 => fleet.resume_robot_mission(&robot, now_ms).map(|(_, e)| e).unwrap_or_default(),
            _ => {
                let ids: Vec<u64> = fleet.missions().iter().map(|m| m.mission_id).collect();
                match ids.get(rng.random_range(0..ids.len().max(1))) {
                    Some(mission_id) => fleet
                        .cancel_mission(*mission_id, now_ms)
                        .map(|(_, e)| e)
                        .unwrap_or_default(),
                    None => fleet.cancel_goal(&robot, now_ms).map(|(_, e)| e).unwrap_or_default(),
                }
            }
        };
        plant.take(&effects);
    }

    fn without_distances(missions: Vec<MissionStatus>) -> Vec<MissionStatus> {
        missions.iter().map(stored_mission).collect()
    }

    #[test]
    fn a_restored_fleet_holds_exactly_the_state_it_was_stored_with() {
        // Missions restored in each state, over every seed: the cases must all come up.
        let mut restored_states: BTreeMap<&'static str, usize> = BTreeMap::new();
        for seed in 0..40 {
            let mut rng = StdRng::seed_from_u64(seed);
            let mut fleet = Fleet::new(config());
            let at = [("r0", 0.6, 0.6), ("r1", 3.0, 0.6), ("r2", 0.6, 3.0), ("r3", 3.0, 3.0)];
            let mut plant = Plant::new(&mut fleet, &at);
            // The store's copy, kept up to date as the event loop keeps it.
            let mut image = FleetImage::default();
            let steps = rng.random_range(20..400);
            for step in 1..=steps {
                let now_ms = step * DT_MS;
                if rng.random_bool(0.15) {
                    random_op(&mut fleet, &mut plant, &mut rng, now_ms);
                }
                plant.step(&mut fleet, now_ms);
                let changes = fleet.changes_since(&image);
                image.apply(&changes);
                assert!(fleet.changes_since(&image).is_empty(), "seed {seed}: applied changes");
            }
            assert_eq!(image, fleet.image(), "seed {seed}: incremental image = whole image");
            let now_ms = (steps + 1) * DT_MS;
            let restored = Fleet::restore(config(), &image, now_ms);
            assert_eq!(restored.image(), image, "seed {seed}: restore round trip");
            assert_eq!(
                without_distances(restored.missions()),
                without_distances(fleet.missions()),
                "seed {seed}: missions"
            );
            for mission in restored.missions() {
                *restored_states.entry(mission.state.as_str()).or_default() += 1;
            }
            assert_eq!(restored.estop_engaged(), fleet.estop_engaged(), "seed {seed}");
            assert_eq!(restored.robot_estops(), fleet.robot_estops(), "seed {seed}");
            for (name, ..) in at {
                let (before, after) = (fleet.goal(&id(name)), restored.goal(&id(name)));
                assert_eq!(
                    after.map(|g| stored_goal(&g)),
                    before.map(|g| stored_goal(&g)),
                    "seed {seed}: goal of {name}"
                );
                // Unlisted until its first pose, as at any start.
                assert!(restored.robot(&id(name)).is_none());
            }
        }
        for state in ["queued", "active", "paused", "succeeded", "canceled", "preempted"] {
            assert!(
                restored_states.get(state).is_some_and(|n| *n > 0),
                "{state}: {restored_states:?}"
            );
        }
    }

    #[test]
    fn a_running_mission_continues_toward_its_waypoint_from_where_the_robot_is() {
        let mut fleet = Fleet::new(config());
        let mut plant = Plant::new(&mut fleet, &[("r0", 0.5, 0.5)]);
        let request = MissionRequest {
            waypoints: vec![Waypoint::at(1.5, 0.5), Waypoint::at(1.5, 2.5), Waypoint::at(0.5, 2.5)],
            repeat: Repeat::Count(2),
            priority: 0,
        };
        let (status, effects) = fleet.start_mission(&id("r0"), request, 0).expect("accepted");
        plant.take(&effects);
        let mut now_ms = 0;
        while fleet.mission(status.mission_id).expect("kept").current_waypoint < 1 {
            now_ms += DT_MS;
            plant.step(&mut fleet, now_ms);
            assert!(now_ms < 20_000, "waypoint 0 reached");
        }
        let image = fleet.image();
        let mut restored = Fleet::restore(config(), &image, now_ms);
        // The robot comes back where it is now and drives on toward waypoint 1, not 0.
        plant.velocities.clear();
        for _ in 0..4 {
            now_ms += DT_MS;
            plant.step(&mut restored, now_ms);
        }
        let mission = restored.mission(status.mission_id).expect("restored");
        assert_eq!(
            (mission.state, mission.current_waypoint, mission.round),
            (MissionState::Active, 1, 1)
        );
        let [vx, vy] = plant.velocities[&id("r0")];
        assert!(vy > 0.1 && vx.abs() < vy, "heading for (1.5, 2.5): v = ({vx:.3}, {vy:.3})");
        // And ends exactly once, succeeded, after both rounds.
        let mut ends = 0;
        for _ in 0..4_000 {
            now_ms += DT_MS;
            plant.step(&mut restored, now_ms);
            if restored.mission(status.mission_id).expect("kept").state.is_terminal() {
                ends += 1;
                break;
            }
        }
        let mission = restored.mission(status.mission_id).expect("kept");
        assert_eq!((ends, mission.state, mission.round), (1, MissionState::Succeeded, 2));
        assert_eq!(mission.reached, 6);
    }

    #[test]
    fn a_robot_that_does_not_come_back_within_the_grace_is_offline_as_any_other() {
        let mut fleet = Fleet::new(config());
        let mut plant =
            Plant::new(&mut fleet, &[("r0", 0.5, 0.5), ("r1", 3.0, 3.0), ("r2", 0.5, 3.0)]);
        let (_, effects) = fleet.set_goal(&id("r0"), goal(2.5, 0.5, 0.0), 0).expect("accepted");
        plant.take(&effects);
        let request = MissionRequest {
            waypoints: vec![Waypoint::at(3.0, 1.5)],
            repeat: Repeat::Forever(proto::Forever::Forever),
            priority: 0,
        };
        let (mission, effects) =
            fleet.start_mission(&id("r1"), request.clone(), 0).expect("accepted");
        plant.take(&effects);
        let (lost, effects) = fleet.start_mission(&id("r2"), request, 0).expect("accepted");
        plant.take(&effects);
        plant.step(&mut fleet, DT_MS);
        let image = fleet.image();
        let restart_ms = 1_000;
        let mut restored = Fleet::restore(config(), &image, restart_ms);
        // r1 comes back; r0 and r2 never do.
        plant.poses.remove(&id("r0"));
        plant.poses.remove(&id("r2"));
        restored.on_alive(id("r1"), true, restart_ms);
        let grace_ms = config().recovery_grace_ms;
        let mut now_ms = restart_ms;
        while now_ms < restart_ms + grace_ms - DT_MS {
            now_ms += DT_MS;
            plant.step(&mut restored, now_ms);
            assert_eq!(restored.goal(&id("r0")).expect("kept").state, GoalState::Active);
        }
        for _ in 0..2 {
            now_ms += DT_MS;
            plant.step(&mut restored, now_ms);
        }
        let goal = restored.goal(&id("r0")).expect("kept");
        assert_eq!(
            (goal.state, goal.reason.as_deref()),
            (GoalState::Aborted, Some(NOT_BACK_REASON))
        );
        let mission = restored.mission(mission.mission_id).expect("kept");
        assert_eq!(mission.state, MissionState::Active, "r1 came back: its patrol goes on");
        let lost = restored.mission(lost.mission_id).expect("kept");
        assert_eq!(
            (lost.state, lost.reason.as_deref()),
            (MissionState::Paused, Some(PAUSE_OFFLINE))
        );
        // The fleet ids go on from where they were: none is reused.
        let (next, _) = restored
            .submit_mission(
                MissionRequest {
                    waypoints: vec![Waypoint::at(1.0, 1.0)],
                    repeat: Repeat::Count(1),
                    priority: 0,
                },
                now_ms,
            )
            .expect("queued");
        assert_eq!(next.mission_id, lost.mission_id + 1);
    }
}
