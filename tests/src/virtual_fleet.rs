//! [`VirtualFleet`]: the coordinator's fleet core, every robot's loop and the shared
//! simulated world, stepped together in virtual time with no network and no clock.
//!
//! Each loop of `loop_period_s`:
//! 1. the velocity goals the coordinator sent `command_delay_loops` loops ago reach the
//!    robots (standing in for zenoh's latency);
//! 2. the world steps (motors, wheels, chassis, contacts);
//! 3. every robot runs its loop (`robot::RobotCore::tick` on its encoder deltas) and writes
//!    its powers; its pose, truth, contacts and (at 2 Hz, or on a change) status reach the
//!    coordinator as the real robot service would publish them (`robot::messages`);
//! 4. the coordinator ticks (presence, controllers, avoidance, commands).
//!
//! The same seed gives the same run, bit for bit. Tests and benchmarks drive it through the
//! same calls the API makes (`set_goal`, `teleop`, `cancel_goal`).

use std::collections::VecDeque;
use std::sync::Arc;

use anyhow::Context;
use coordinator::avoidance::AvoidanceConfig;
use coordinator::fleet::{Effect, Fleet, FleetConfig, FleetError};
use drive::Pose2;
use proto::{
    DriveGoal, FleetEvent, GoalStatus, RobotConfig, RobotId, TeleopReply, TeleopRequest,
    VelocityGoal,
};
use robot::messages::{contact_event, odometry_pose, published_config, status_message, truth_pose};
use robot::{Contact, CoreConfig, EstopScope, RobotCore};
use sim_agent::hardware::ground_truth;
use sim_agent::{SimConfig, SimRobot, Site, World, WorldConfig, WorldContact};

/// The virtual wall clock at loop 0, ms since the Unix epoch.
pub const EPOCH_MS: u64 = 1_700_000_000_000;

/// One robot of a virtual fleet.
#[derive(Debug, Clone)]
pub struct VirtualRobotSpec {
    /// Its id.
    pub id: RobotId,
    /// Where it starts (truth and odometry).
    pub start: Pose2,
    /// Its configuration (footprint, limits).
    pub robot: RobotConfig,
    /// Its physics.
    pub sim: SimConfig,
}

/// A virtual fleet's settings.
#[derive(Debug, Clone)]
pub struct VirtualFleetConfig {
    /// The site (its wall, obstacles and zones), shared by the coordinator and the world.
    pub site: Arc<Site>,
    /// The robots.
    pub robots: Vec<VirtualRobotSpec>,
    /// The coordinator's avoidance step.
    pub avoidance: AvoidanceConfig,
    /// Loop period of the robots and the coordinator, s.
    pub loop_period_s: f64,
    /// Loops between a command leaving the coordinator and reaching its robot. Default 1.
    pub command_delay_loops: usize,
    /// The coordinator's controller defaults.
    pub controller: drive::ControllerConfig,
    /// Idle robots park and make way (the coordinator's default); off, they stay put.
    pub park_idle_robots: bool,
}

impl VirtualFleetConfig {
    /// Default robots `r0 … r{n−1}` at the default start poses on the VEX field, robot `i`
    /// seeded `seed + i`.
    pub fn grid(n: usize, seed: u64) -> anyhow::Result<Self> {
        let robot = RobotConfig::default();
        let starts = sim_agent::start_poses(n, 3.66, 3.66, robot.footprint_radius_m)?;
        let robots = starts
            .into_iter()
            .enumerate()
            .map(|(idx, start)| VirtualRobotSpec::new(idx, start, seed))
            .collect::<anyhow::Result<_>>()?;
        Ok(Self::with_robots(robots))
    }

    /// `n` default robots spread over the square field `fleet demo` gives them (a cell of at
    /// least `sim_agent::SPREAD_CELL_M` each, on the VEX field or larger), robot `i` seeded
    /// `seed + i`.
    pub fn spread(n: usize, seed: u64) -> anyhow::Result<Self> {
        let robot = RobotConfig::default();
        let side_m = 3.66_f64.max(sim_agent::spread_field_m(n, robot.footprint_radius_m));
        let starts = sim_agent::spread_poses(n, side_m, side_m, robot.footprint_radius_m)?;
        let robots = starts
            .into_iter()
            .enumerate()
            .map(|(idx, start)| VirtualRobotSpec::new(idx, start, seed))
            .collect::<anyhow::Result<_>>()?;
        let site = Site::rectangle("field", side_m, side_m).map_err(anyhow::Error::msg)?;
        Ok(Self { site: Arc::new(site), ..Self::with_robots(robots) })
    }

    /// `n` default robots placed in the free space of `site` as `fleet demo` places them
    /// (`sim_agent::start::site_spread_poses`), robot `i` seeded `seed + i`.
    pub fn on_site(site: Arc<Site>, n: usize, seed: u64) -> anyhow::Result<Self> {
        let robot = RobotConfig::default();
        let starts = sim_agent::start::site_spread_poses(n, &site, robot.footprint_radius_m)?;
        let robots = starts
            .into_iter()
            .enumerate()
            .map(|(idx, start)| VirtualRobotSpec::new(idx, start, seed))
            .collect::<anyhow::Result<_>>()?;
        Ok(Self { site, ..Self::with_robots(robots) })
    }

    /// `robots` on the VEX field with the default settings.
    pub fn with_robots(robots: Vec<VirtualRobotSpec>) -> Self {
        Self {
            site: Arc::new(Site::vex_field()),
            robots,
            avoidance: AvoidanceConfig::default(),
            loop_period_s: 0.025,
            command_delay_loops: 1,
            controller: FleetConfig::new(Arc::new(Site::vex_field()), String::new()).controller,
            park_idle_robots: true,
        }
    }
}

impl VirtualRobotSpec {
    /// Robot `r{idx}`: default configuration at `start`, physics seeded `seed + idx`.
    pub fn new(idx: usize, start: Pose2, seed: u64) -> anyhow::Result<Self> {
        Ok(Self {
            id: RobotId::new(format!("r{idx}"))?,
            start,
            robot: RobotConfig::default(),
            sim: SimConfig { seed: seed.wrapping_add(idx as u64), ..SimConfig::default() },
        })
    }
}

#[derive(Debug)]
struct VirtualRobot {
    id: RobotId,
    core: RobotCore,
    /// What it publishes as its configuration.
    config: RobotConfig,
    contacts_total: u64,
    contacts: Vec<Contact>,
    last_status_loop: Option<u64>,
    /// The last velocity goal the coordinator sent it, and the loop it was sent in.
    last_sent: Option<(u64, VelocityGoal)>,
}

/// Loops between two periodic statuses (the robot service's 2 Hz).
const STATUS_EVERY_LOOPS: u64 = 20;

/// A coordinator, its robots and their world, in virtual time. See the module docs.
#[derive(Debug)]
pub struct VirtualFleet {
    fleet: Fleet,
    world: World,
    robots: Vec<VirtualRobot>,
    /// Commands sent, oldest first, one batch per loop.
    in_flight: VecDeque<Vec<(usize, VelocityGoal)>>,
    outgoing: Vec<(usize, VelocityGoal)>,
    loop_period_s: f64,
    command_delay_loops: usize,
    loops: u64,
    goal_events: Vec<GoalStatus>,
    mission_events: Vec<proto::MissionStatus>,
    contacts: Vec<WorldContact>,
    min_gap_m: f64,
}

impl VirtualFleet {
    /// The fleet, with every robot online and its first pose and status delivered.
    pub fn new(config: VirtualFleetConfig) -> anyhow::Result<Self> {
        let world_config = WorldConfig::new(Arc::clone(&config.site));
        let mut world = World::new(world_config)?;
        let fleet_config = FleetConfig {
            avoidance: config.avoidance,
            loop_period_s: config.loop_period_s,
            controller: config.controller,
            park_idle_robots: config.park_idle_robots,
            ..FleetConfig::new(Arc::clone(&config.site), "coordinator-virtual".into())
        };
        let mut fleet = Fleet::new(fleet_config);
        let mut robots = Vec::with_capacity(config.robots.len());
        for spec in config.robots {
            let drive = robot::drive_config(&spec.robot)
                .with_context(|| format!("robot {} configuration", spec.id))?;
            let body = SimRobot::new(drive, spec.sim, spec.start)?;
            world.add(spec.id.clone(), body, spec.robot.footprint_radius_m)?;
            let core_config = CoreConfig::from_robot_config(&spec.robot, drive);
            fleet.on_alive(spec.id.clone(), true, EPOCH_MS);
            robots.push(VirtualRobot {
                id: spec.id,
                core: RobotCore::new(core_config, spec.start),
                config: published_config(&spec.robot, &core_config),
                contacts_total: 0,
                contacts: Vec::new(),
                last_status_loop: None,
                last_sent: None,
            });
        }
        let mut virtual_fleet = Self {
            fleet,
            world,
            robots,
            in_flight: VecDeque::new(),
            outgoing: Vec::new(),
            loop_period_s: config.loop_period_s,
            command_delay_loops: config.command_delay_loops,
            loops: 0,
            goal_events: Vec::new(),
            mission_events: Vec::new(),
            contacts: Vec::new(),
            min_gap_m: f64::INFINITY,
        };
        virtual_fleet.step();
        Ok(virtual_fleet)
    }

    /// The virtual wall clock, ms since the Unix epoch.
    pub fn now_ms(&self) -> u64 {
        EPOCH_MS + (self.loops as f64 * self.loop_period_s * 1000.0).round() as u64
    }

    /// Virtual time since the start, s.
    pub fn now_s(&self) -> f64 {
        self.loops as f64 * self.loop_period_s
    }

    /// One loop (see the module docs).
    pub fn step(&mut self) {
        let dt_s = self.loop_period_s;
        let received_s = self.now_s();
        self.in_flight.push_back(std::mem::take(&mut self.outgoing));
        while self.in_flight.len() > self.command_delay_loops {
            for (idx, goal) in self.in_flight.pop_front().unwrap_or_default() {
                // A rejected goal is counted by the robot itself, as on the real one.
                let _ = self.robots[idx].core.offer_goal(&goal, received_s);
            }
        }
        self.world.step(dt_s);
        self.contacts.extend(self.world.take_events());
        self.loops += 1;
        let now_s = self.now_s();
        let now_ms = self.now_ms();
        for idx in 0..self.robots.len() {
            let ticks = self.world.robot_mut(idx).read_encoder_deltas();
            let robot = &mut self.robots[idx];
            let out = robot.core.tick(ticks, now_s, dt_s);
            self.world.robot_mut(idx).set_motor_powers(out.powers);
            self.world.take_contacts(idx, &mut robot.contacts);
            let seq = self.loops;
            let pose = odometry_pose(&robot.id, seq, now_ms, &out.odometry);
            let truth = truth_pose(&robot.id, seq, now_ms, &ground_truth(self.world.robot(idx)));
            let new_contacts = !robot.contacts.is_empty();
            let contacts: Vec<_> = robot
                .contacts
                .drain(..)
                .map(|contact| {
                    robot.contacts_total += 1;
                    let total = robot.contacts_total;
                    contact_event(&robot.id, total, now_ms, &contact, total)
                })
                .collect();
            let status_due =
                robot.last_status_loop.is_none_or(|at| self.loops - at >= STATUS_EVERY_LOOPS);
            let status = (out.status_changed || status_due || new_contacts).then(|| {
                robot.last_status_loop = Some(self.loops);
                status_message(
                    &robot.id,
                    seq,
                    now_ms,
                    &robot.core,
                    &robot.config,
                    robot.contacts_total,
                )
            });
            let mut effects = self.fleet.on_pose(pose, now_ms);
            self.fleet.on_truth(truth);
            for contact in contacts {
                effects.extend(self.fleet.on_contact(contact));
            }
            if let Some(status) = status {
                effects.extend(self.fleet.on_status(status, now_ms));
            }
            self.apply(effects);
        }
        let effects = self.fleet.tick(now_ms, dt_s);
        self.apply(effects);
        self.track_clearance();
    }

    /// Steps until `done` holds (checked after every loop) or `max_s` of virtual time pass;
    /// returns whether `done` held.
    pub fn run_until(&mut self, max_s: f64, mut done: impl FnMut(&VirtualFleet) -> bool) -> bool {
        let until_s = self.now_s() + max_s;
        while self.now_s() < until_s {
            self.step();
            if done(self) {
                return true;
            }
        }
        false
    }

    /// `POST /api/robots/{id}/goal`, as the API does it.
    pub fn set_goal(&mut self, id: &RobotId, goal: DriveGoal) -> Result<GoalStatus, FleetError> {
        let (status, effects) = self.fleet.set_goal(id, goal, self.now_ms())?;
        self.apply(effects);
        Ok(status)
    }

    /// `DELETE /api/robots/{id}/goal`.
    pub fn cancel_goal(&mut self, id: &RobotId) -> Result<GoalStatus, FleetError> {
        let (status, effects) = self.fleet.cancel_goal(id, self.now_ms())?;
        self.apply(effects);
        Ok(status)
    }

    /// `POST /api/robots/{id}/velocity`.
    pub fn teleop(
        &mut self,
        id: &RobotId,
        request: TeleopRequest,
    ) -> Result<TeleopReply, FleetError> {
        let (reply, effects) = self.fleet.teleop(id, request, self.now_ms())?;
        self.apply(effects);
        Ok(reply)
    }

    /// `POST /api/robots/{id}/mission`.
    pub fn start_mission(
        &mut self,
        id: &RobotId,
        request: proto::MissionRequest,
    ) -> Result<proto::MissionStatus, coordinator::fleet::MissionError> {
        let (status, effects) = self.fleet.start_mission(id, request, self.now_ms())?;
        self.apply(effects);
        Ok(status)
    }

    /// Loops run so far.
    pub fn loops(&self) -> u64 {
        self.loops
    }

    /// Every mission event broadcast so far, oldest first.
    pub fn mission_events(&self) -> &[proto::MissionStatus] {
        &self.mission_events
    }

    /// Runs `call` on the coordinator's core (a mission route, with the virtual clock) and
    /// carries out its effects.
    pub fn with_fleet<T>(
        &mut self,
        call: impl FnOnce(&mut Fleet, u64) -> Result<(T, Vec<Effect>), coordinator::fleet::MissionError>,
    ) -> Result<T, coordinator::fleet::MissionError> {
        let now_ms = self.now_ms();
        let (value, effects) = call(&mut self.fleet, now_ms)?;
        self.apply(effects);
        Ok(value)
    }

    /// `GET /api/robots/{id}/mission`.
    pub fn mission(&self, id: &RobotId) -> Option<proto::MissionStatus> {
        self.fleet.robot_mission(id).ok()
    }

    /// `POST`/`DELETE /api/estop`.
    pub fn set_estop(&mut self, engaged: bool) {
        let effects = self.fleet.set_estop(engaged, self.now_ms());
        self.apply(effects);
    }

    /// `POST`/`DELETE /api/robots/{id}/estop`; the new state.
    pub fn set_robot_estop(&mut self, id: &RobotId, engaged: bool) -> Result<bool, FleetError> {
        let (engaged, effects) = self.fleet.set_robot_estop(id, engaged, self.now_ms())?;
        self.apply(effects);
        Ok(engaged)
    }

    /// The last velocity goal the coordinator sent robot `id`, and the loop it was sent in
    /// ([`VirtualFleet::loops`] at the time). Panics for an unknown id (a test bug).
    pub fn last_sent(&self, id: &RobotId) -> Option<&(u64, VelocityGoal)> {
        self.robots[self.index(id)].last_sent.as_ref()
    }

    /// The true speed of robot `id` over the floor, m/s. Panics for an unknown id.
    pub fn truth_speed_m_per_s(&self, id: &RobotId) -> f64 {
        let twist = self.world.robot(self.index(id)).truth_twist_floor();
        twist.vx_m_per_s.hypot(twist.vy_m_per_s)
    }

    /// The coordinator's fleet core.
    pub fn fleet(&self) -> &Fleet {
        &self.fleet
    }

    /// The simulated world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The robots' ids, in the order they were given.
    pub fn robot_ids(&self) -> Vec<RobotId> {
        self.robots.iter().map(|robot| robot.id.clone()).collect()
    }

    /// The true pose of robot `id`. Panics for an unknown id (a test bug).
    pub fn truth(&self, id: &RobotId) -> Pose2 {
        self.world.robot(self.index(id)).truth_pose()
    }

    /// Robot `id`'s loop core (its odometry, counters).
    pub fn core(&self, id: &RobotId) -> &RobotCore {
        &self.robots[self.index(id)].core
    }

    /// The coordinator's current or last goal of `id`.
    pub fn goal(&self, id: &RobotId) -> Option<GoalStatus> {
        self.fleet.goal(id).ok()
    }

    /// Every goal change the coordinator broadcast, in order.
    pub fn goal_events(&self) -> &[GoalStatus] {
        &self.goal_events
    }

    /// Every contact in the world so far.
    pub fn contacts(&self) -> &[WorldContact] {
        &self.contacts
    }

    /// The smallest gap between two footprints' rims seen at the end of any loop, m.
    pub fn min_gap_m(&self) -> f64 {
        self.min_gap_m
    }

    fn index(&self, id: &RobotId) -> usize {
        self.robots
            .iter()
            .position(|robot| &robot.id == id)
            .unwrap_or_else(|| panic!("no robot {id}"))
    }

    fn apply(&mut self, effects: Vec<Effect>) {
        for effect in effects {
            match effect {
                Effect::SendVelocity(robot_id, goal) => {
                    if let Some(idx) = self.robots.iter().position(|robot| robot.id == robot_id) {
                        self.robots[idx].last_sent = Some((self.loops, goal.clone()));
                        self.outgoing.push((idx, goal));
                    }
                }
                Effect::SendEstop(engaged) => {
                    for robot in &mut self.robots {
                        robot.core.set_estop(EstopScope::Fleet, engaged);
                    }
                }
                Effect::SendRobotEstop(robot_id, engaged) => {
                    if let Some(robot) = self.robots.iter_mut().find(|robot| robot.id == robot_id) {
                        robot.core.set_estop(EstopScope::Robot, engaged);
                    }
                }
                Effect::SendSetPose(robot_id, command) => {
                    if let Some(robot) = self.robots.iter_mut().find(|robot| robot.id == robot_id) {
                        // A rejected reset is counted by the robot core, as on the wire.
                        let _ = robot.core.set_pose(&command);
                    }
                }
                Effect::Broadcast(FleetEvent::Goal { goal }) => self.goal_events.push(goal),
                Effect::Broadcast(FleetEvent::Mission { mission }) => {
                    self.mission_events.push(mission);
                }
                Effect::Broadcast(_) => {}
            }
        }
    }

    fn track_clearance(&mut self) {
        for a in 0..self.world.len() {
            for b in a + 1..self.world.len() {
                let pa = self.world.robot(a).truth_pose().position_m();
                let pb = self.world.robot(b).truth_pose().position_m();
                let gap = (pa - pb).norm()
                    - self.world.footprint_radius_m(a)
                    - self.world.footprint_radius_m(b);
                self.min_gap_m = self.min_gap_m.min(gap);
            }
        }
    }
}
