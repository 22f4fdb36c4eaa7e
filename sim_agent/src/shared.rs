//! [`SharedWorld`]: one [`World`] stepped in real time by a task of its own, and a
//! [`WorldHardware`] per robot through which each robot's loop (`robot::run`) drives its body.
//!
//! Real motors keep turning between control loops, so the world does not wait for them: its
//! task steps every `step_period` (5 ms by default) with the time that passed, and the robots'
//! loops meet it through one small slot each (the powers to apply; the encoder ticks, ground
//! truth and contacts since the robot last looked). A robot's tick locks only its own slot,
//! never the world, so a step of a thousand robots never stalls a robot's loop.
//!
//! A robot whose loop stops (killed, or its process restarted) stays on the field with its
//! motors off, as a real one would; [`SharedWorld::attach`] gives a restarted loop the same
//! body back.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use drive::{Pose2, WheelPowers, WheelTicks};
use proto::RobotId;
use robot::{Contact, GroundTruth, Hardware};
use tokio_util::sync::CancellationToken;

use crate::hardware::ground_truth;
use crate::physics::SimRobot;
use crate::world::{World, WorldConfig, WorldContact, WorldError};

/// Default period of the world's own steps.
pub const DEFAULT_STEP_PERIOD: Duration = Duration::from_millis(5);
/// Longest stretch of time one step simulates; a stalled process catches up no further, so
/// it never spends seconds simulating a pause.
pub const MAX_STEP_S: f64 = 0.25;
/// Contacts a slot keeps for a robot that does not take them (its loop stopped).
const MAX_SLOT_CONTACTS: usize = 64;
/// World contact events kept for [`SharedWorld::take_events`] (oldest dropped beyond it).
const MAX_LOGGED_EVENTS: usize = 4096;

/// What a robot's loop and the world exchange.
#[derive(Debug, Default)]
struct Slot {
    powers: WheelPowers,
    ticks: WheelTicks,
    truth: GroundTruth,
    contacts: Vec<Contact>,
}

#[derive(Debug)]
struct State {
    world: World,
    slots: Vec<Arc<Mutex<Slot>>>,
    events: Vec<WorldContact>,
}

/// A [`World`] shared by the robot loops of one process. Cheap to clone.
#[derive(Debug, Clone)]
pub struct SharedWorld {
    state: Arc<Mutex<State>>,
}

impl SharedWorld {
    /// An empty world, or the error naming the bad field of `config`.
    pub fn new(config: WorldConfig) -> Result<Self, WorldError> {
        let state = State { world: World::new(config)?, slots: Vec::new(), events: Vec::new() };
        Ok(Self { state: Arc::new(Mutex::new(state)) })
    }

    /// Puts robot `id` into the world at its truth pose (see [`World::add`] for what is
    /// refused) and returns the hardware its loop drives.
    pub fn add_robot(
        &self,
        id: RobotId,
        robot: SimRobot,
        footprint_radius_m: f64,
    ) -> Result<WorldHardware, WorldError> {
        let mut state = self.lock();
        let truth = ground_truth(&robot);
        let idx = state.world.add(id, robot, footprint_radius_m)?;
        let slot = Arc::new(Mutex::new(Slot { truth, ..Slot::default() }));
        debug_assert_eq!(idx, state.slots.len());
        state.slots.push(slot.clone());
        Ok(WorldHardware { slot })
    }

    /// Hardware for robot `id`'s existing body, for a restarted loop, with where the body is
    /// now: its encoders count from zero again, its pending contacts are dropped, its motors
    /// are off until the new loop writes. `None` if no body has that id.
    pub fn attach(&self, id: &RobotId) -> Option<(WorldHardware, Pose2)> {
        let state = self.lock();
        let idx = state.world.index_of(id)?;
        let slot = state.slots[idx].clone();
        let truth = {
            let mut slot = lock(&slot);
            *slot = Slot { truth: slot.truth, ..Slot::default() };
            slot.truth.pose
        };
        Some((WorldHardware { slot }, truth))
    }

    /// One step of `dt_s`: the robots' latest powers go in, the world steps, their ticks,
    /// truths and contacts come out.
    pub fn step(&self, dt_s: f64) {
        let mut state = self.lock();
        let State { world, slots, events } = &mut *state;
        for (idx, slot) in slots.iter().enumerate() {
            let powers = lock(slot).powers;
            world.robot_mut(idx).set_motor_powers(powers);
        }
        world.step(dt_s.min(MAX_STEP_S));
        for (idx, slot) in slots.iter().enumerate() {
            let deltas = world.robot_mut(idx).read_encoder_deltas();
            let truth = ground_truth(world.robot(idx));
            let mut slot = lock(slot);
            for (sum, delta) in slot.ticks.iter_mut().zip(deltas) {
                *sum = sum.saturating_add(delta);
            }
            slot.truth = truth;
            world.take_contacts(idx, &mut slot.contacts);
            let excess = slot.contacts.len().saturating_sub(MAX_SLOT_CONTACTS);
            slot.contacts.drain(..excess);
        }
        events.extend(world.take_events());
        let excess = events.len().saturating_sub(MAX_LOGGED_EVENTS);
        events.drain(..excess);
    }

    /// Steps the world every `step_period` with the time that passed, until `shutdown`.
    pub async fn run(self, step_period: Duration, shutdown: CancellationToken) {
        let mut ticker = tokio::time::interval(step_period);
        ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut last = Instant::now();
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = ticker.tick() => {}
            }
            let now = Instant::now();
            self.step(now.duration_since(last).as_secs_f64());
            last = now;
        }
    }

    /// The world's contact log since the last call (at most the latest 4 096).
    pub fn take_events(&self) -> Vec<WorldContact> {
        std::mem::take(&mut self.lock().events)
    }

    /// The deepest overlap of two footprints seen so far, m.
    pub fn max_overlap_m(&self) -> f64 {
        self.lock().world.max_overlap_m()
    }

    /// Contacts of robot `id` so far (`None` if it is not in the world).
    pub fn contacts_total(&self, id: &RobotId) -> Option<u64> {
        let state = self.lock();
        state.world.index_of(id).map(|idx| state.world.contacts_total(idx))
    }

    /// Robot `id`'s ground truth after the last step and the powers its loop wrote last
    /// (`None` if no body has that id): what a test reads where the network cannot carry it.
    pub fn body(&self, id: &RobotId) -> Option<(GroundTruth, WheelPowers)> {
        let state = self.lock();
        let idx = state.world.index_of(id)?;
        let slot = lock(&state.slots[idx]);
        Some((slot.truth, slot.powers))
    }

    /// Number of robots in the world.
    pub fn len(&self) -> usize {
        self.lock().world.len()
    }

    /// Whether the world has no robot.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A poisoned lock means a step panicked; the state is still consistent enough to
        // read and to keep stepping (the panic was reported where it happened).
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

fn lock(slot: &Mutex<Slot>) -> MutexGuard<'_, Slot> {
    slot.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// One robot's body in a [`SharedWorld`], as `robot::Hardware`. The world's task moves
/// time, so [`Hardware::advance`] does nothing here.
#[derive(Debug, Clone)]
pub struct WorldHardware {
    slot: Arc<Mutex<Slot>>,
}

impl Hardware for WorldHardware {
    fn read_encoders(&mut self) -> Result<robot::EncoderReading, robot::HardwareFault> {
        Ok(robot::EncoderReading::ticks(std::mem::take(&mut lock(&self.slot).ticks)))
    }

    fn write_motor_powers(&mut self, powers: WheelPowers) -> Result<(), robot::HardwareFault> {
        lock(&self.slot).powers = powers;
        Ok(())
    }

    fn ground_truth(&self) -> Option<GroundTruth> {
        Some(lock(&self.slot).truth)
    }

    fn take_contacts(&mut self, out: &mut Vec<Contact>) {
        out.append(&mut lock(&self.slot).contacts);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use drive::{DriveConfig, Mixer, Twist};

    use crate::config::SimConfig;

    fn robot_at(x_m: f64, y_m: f64) -> SimRobot {
        SimRobot::new(DriveConfig::default(), SimConfig::default(), Pose2::new(x_m, y_m, 0.0))
            .expect("valid")
    }

    #[test]
    fn robots_drive_their_bodies_through_their_slots_and_hear_of_contacts() {
        let world =
            SharedWorld::new(WorldConfig::new(std::sync::Arc::new(site::Site::vex_field())))
                .expect("world");
        let id = |name: &str| RobotId::new(name).expect("id");
        let mut left = world.add_robot(id("r0"), robot_at(1.2, 1.83), 0.23).expect("r0");
        let mut right = world.add_robot(id("r1"), robot_at(2.4, 1.83), 0.23).expect("r1");
        assert!(world.add_robot(id("r1"), robot_at(3.0, 3.0), 0.23).is_err(), "duplicate");
        let toward = |vx| Mixer::new(&DriveConfig::default()).mix(Twist::new(vx, 0.0, 0.0));
        let mut ticks = [0_i64; 4];
        let mut contacts = Vec::new();
        for _ in 0..400 {
            left.write_motor_powers(toward(0.4)).expect("r0's motors");
            right.write_motor_powers(toward(-0.4)).expect("r1's motors");
            world.step(0.005);
            for (sum, delta) in ticks.iter_mut().zip(left.read_encoders().expect("r0").ticks) {
                *sum += i64::from(delta);
            }
            left.take_contacts(&mut contacts);
        }
        assert!(ticks.iter().all(|t| t.abs() > 100), "the encoders counted: {ticks:?}");
        assert_eq!(contacts.len(), 1, "{contacts:?}");
        assert_eq!(contacts[0].other_robot_id, Some(id("r1")));
        assert_eq!(world.contacts_total(&id("r1")), Some(1));
        assert_eq!(world.take_events().len(), 1);
        let truth = left.ground_truth().expect("truth").pose;
        assert!(truth.x_m > 1.3 && truth.x_m < 1.83, "{truth:?}");
        // A restarted loop gets the same body, where it is now, with fresh encoders.
        let (mut again, pose) = world.attach(&id("r0")).expect("attached");
        assert_eq!(pose, truth);
        assert_eq!(again.read_encoders().expect("encoders").ticks, [0; 4]);
        assert!(world.attach(&id("r9")).is_none());
    }
}
