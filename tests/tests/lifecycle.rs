//! Randomized lifecycle sequences (issue 12), network-free: the coordinator's fleet core, the
//! robot loops and the shared world stepped together in virtual time ([`VirtualFleet`]),
//! seeded with `rand_chacha`.
//!
//! Each sequence takes 2–4 robots through a few simulated seconds of random goals (some
//! preempting the one before), cancels, teleop velocities, fleet and per-robot e-stops and
//! their releases, then releases everything and lets the fleet come to rest. It holds:
//! - every goal accepted ends in exactly one terminal state, the one its ending asked for
//!   (cancel → `canceled`, a newer goal or teleop → `preempted`, an e-stop → `aborted`), and
//!   no later than its timeout;
//! - a request to an e-stopped robot is refused, and while a robot's e-stop (or the fleet's)
//!   is engaged the coordinator sends it no non-zero velocity;
//! - while a robot has an e-stop latched its motors get zero power, and once it has braked
//!   it does not move;
//! - nothing is stuck: after the last action every goal ends, every teleop runs out, every
//!   robot comes to rest and the coordinator stops commanding it.
//!
//! `LIFECYCLE_SEED=N` runs sequence N alone (a failure prints its seed);
//! `LIFECYCLE_SEQUENCES=N` runs sequences `0..N` (default 1 000); `LIFECYCLE_TRACE=1` prints
//! every command sent after the last action.

use std::collections::BTreeMap;
use std::time::Instant;

use coordinator::fleet::FleetError;
use proto::{DriveGoal, Frame, GoalState, RobotId, TeleopRequest};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tests::env_u64;
use tests::fleet::FIELD_M;
use tests::virtual_fleet::{VirtualFleet, VirtualFleetConfig};

/// Simulated time of random actions per sequence, s.
const ACTION_S: f64 = 4.0;
/// Longest a sequence may take to come to rest after its last action, s (goal timeouts are
/// at most 4 s, teleop ttls at most 1.5 s; a parked robot that made way may take ≈ 10 s to
/// creep back to its spot, seed 487).
const SETTLE_MAX_S: f64 = 15.0;
/// Time a robot may take to brake after its e-stop latched, s (≈ 0.2 s from full speed).
const BRAKE_S: f64 = 0.4;
/// Slower than this, a robot is at rest, m/s.
const AT_REST_M_PER_S: f64 = 0.01;
/// Loops without a non-zero command before a robot counts as no longer commanded.
const QUIET_LOOPS: u64 = 8;
/// A goal may end this much after its timeout (one loop, rounding), ms.
const TIMEOUT_SLACK_MS: u64 = 60;

/// What one sequence did, for the summary.
#[derive(Debug, Default)]
struct Figures {
    goals: usize,
    ends: BTreeMap<String, usize>,
    refused: BTreeMap<&'static str, usize>,
    teleops: usize,
    fleet_estops: usize,
    robot_estops: usize,
    /// Fastest a robot moved after braking while latched, m/s.
    worst_latched_speed_m_per_s: f64,
    /// Longest a sequence took to come to rest after its last action, s.
    settle_s: f64,
    sim_s: f64,
    /// At rest, but a robot was still sent a non-zero (creeping) velocity in the last loops.
    creeping: bool,
}

impl Figures {
    fn add(&mut self, other: Figures) {
        self.goals += other.goals;
        for (key, n) in other.ends {
            *self.ends.entry(key).or_default() += n;
        }
        for (key, n) in other.refused {
            *self.refused.entry(key).or_default() += n;
        }
        self.teleops += other.teleops;
        self.fleet_estops += other.fleet_estops;
        self.robot_estops += other.robot_estops;
        self.worst_latched_speed_m_per_s =
            self.worst_latched_speed_m_per_s.max(other.worst_latched_speed_m_per_s);
        self.settle_s = self.settle_s.max(other.settle_s);
        self.sim_s += other.sim_s;
    }
}

/// One accepted goal, as the sequence expects it to end.
#[derive(Debug)]
struct Accepted {
    robot: usize,
    timeout_s: f64,
    /// The terminal state the action that ended it asked for (none: it ended by itself).
    expected: Option<GoalState>,
}

fn refusal_kind(error: &FleetError) -> &'static str {
    match error {
        FleetError::Estopped => "estopped",
        FleetError::RobotEstopped { .. } => "robot_estopped",
        FleetError::TargetConflict { .. } => "target_conflict",
        FleetError::TargetBlocked(_) => "target_blocked",
        FleetError::NoRoute(_) => "no_route",
        FleetError::TargetOccupied { .. } => "target_occupied",
        FleetError::PoseOverlaps { .. } => "pose_overlaps_robot",
        FleetError::NotParked(_) => "not_parked",
        FleetError::NoGoal(_) => "no_goal",
        FleetError::Unavailable { .. } => "unavailable",
        FleetError::BeyondLimits(_) => "beyond_limits",
        FleetError::InvalidGoal(_) => "invalid_goal",
        FleetError::UnknownRobot(_) => "unknown_robot",
        FleetError::NotOffline(_) => "not_offline",
        FleetError::Replay(_) => "replay",
        FleetError::HardwareFault { .. } => "hardware_fault",
        FleetError::DuplicateId(_) => "duplicate_id",
        FleetError::NotStored(_) => "not_stored",
        FleetError::NotLeader(_) => "not_leader",
    }
}

/// The sequence's model of the e-stops it engaged.
#[derive(Debug, Default)]
struct Estops {
    /// Loop from which the fleet e-stop is held (commands of later loops must be zero).
    fleet_since: Option<u64>,
    /// The same for each robot's own e-stop.
    robot_since: Vec<Option<u64>>,
}

impl Estops {
    /// The loop from which robot `robot` is held by an e-stop the sequence engaged.
    fn held_since(&self, robot: usize) -> Option<u64> {
        match (self.fleet_since, self.robot_since[robot]) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        }
    }
}

/// The current goal of `robot` if it is still open (not terminal).
fn open_goal(fleet: &VirtualFleet, id: &RobotId) -> Option<u64> {
    fleet.goal(id).filter(|goal| !goal.state.is_terminal()).map(|goal| goal.goal_id)
}

/// Checks the e-stop invariants after a step (`stepped`) or an action (the robots' powers
/// and motion change only in a step).
fn check_estops(
    stepped: bool,
    fleet: &VirtualFleet,
    ids: &[RobotId],
    estops: &Estops,
    latched_since_s: &mut [Option<f64>],
    figures: &mut Figures,
) -> anyhow::Result<()> {
    let now_s = fleet.now_s();
    for (robot, id) in ids.iter().enumerate() {
        if let Some(since) = estops.held_since(robot)
            && let Some((sent_loop, goal)) = fleet.last_sent(id)
            && *sent_loop > since
        {
            let moving =
                goal.vx_m_per_s != 0.0 || goal.vy_m_per_s != 0.0 || goal.omega_rad_per_s != 0.0;
            anyhow::ensure!(
                !moving,
                "t={now_s:.3} s {id}: e-stop held since loop {since}, yet loop {sent_loop} sent \
                 {goal:?}"
            );
        }
        let core = fleet.core(id);
        if !stepped {
            continue;
        }
        if core.estop().engaged() {
            anyhow::ensure!(
                core.powers() == [0.0; 4],
                "t={now_s:.3} s {id}: e-stop latched, powers {:?}",
                core.powers()
            );
            let since_s = *latched_since_s[robot].get_or_insert(now_s);
            if now_s - since_s >= BRAKE_S {
                let speed = fleet.truth_speed_m_per_s(id);
                figures.worst_latched_speed_m_per_s =
                    figures.worst_latched_speed_m_per_s.max(speed);
                anyhow::ensure!(
                    speed < AT_REST_M_PER_S,
                    "t={now_s:.3} s {id}: latched since {since_s:.3} s, moving at {speed:.4} m/s"
                );
            }
        } else {
            latched_since_s[robot] = None;
        }
    }
    Ok(())
}

fn random_goal(rng: &mut ChaCha8Rng) -> DriveGoal {
    DriveGoal {
        x_m: rng.random_range(0.4..FIELD_M - 0.4),
        y_m: rng.random_range(0.4..FIELD_M - 0.4),
        heading_rad: rng.random_range(-3.0..3.0),
        tolerance_m: None,
        tolerance_rad: None,
        timeout_s: Some(rng.random_range(1.0..4.0)),
    }
}

fn random_teleop(rng: &mut ChaCha8Rng) -> TeleopRequest {
    TeleopRequest {
        frame: if rng.random_bool(0.5) { Frame::Robot } else { Frame::Floor },
        vx_m_per_s: rng.random_range(-0.4..0.4),
        vy_m_per_s: rng.random_range(-0.4..0.4),
        omega_rad_per_s: rng.random_range(-1.0..1.0),
        ttl_ms: rng.random_range(100..1500),
    }
}

/// Runs sequence `seed`; an error names what broke.
fn run_sequence(seed: u64, trace: bool) -> anyhow::Result<Figures> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let robots = rng.random_range(2..=4);
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::grid(robots, seed)?)?;
    let ids = fleet.robot_ids();
    let mut figures = Figures::default();
    let mut accepted: BTreeMap<u64, Accepted> = BTreeMap::new();
    let mut estops = Estops { fleet_since: None, robot_since: vec![None; robots] };
    let mut latched_since_s: Vec<Option<f64>> = vec![None; robots];
    let mut next_action_s = fleet.now_s();
    let started_s = fleet.now_s();

    // Ends the open goal of `robot` (if any) as `state` in the model, after the action that
    // should have ended it; checks the core agrees.
    let expect_end = |fleet: &VirtualFleet,
                      accepted: &mut BTreeMap<u64, Accepted>,
                      open: Option<u64>,
                      state: GoalState,
                      what: &str|
     -> anyhow::Result<()> {
        let Some(goal_id) = open else { return Ok(()) };
        if let Some(record) = accepted.get_mut(&goal_id) {
            record.expected = Some(state);
            let now = fleet.goal(&ids[record.robot]);
            let ended = fleet
                .goal_events()
                .iter()
                .rev()
                .find(|goal| goal.goal_id == goal_id)
                .map(|goal| goal.state);
            anyhow::ensure!(
                ended == Some(state),
                "{what}: goal {goal_id} should be {state:?}, last event {ended:?}, now {now:?}"
            );
        }
        Ok(())
    };

    while fleet.now_s() - started_s < ACTION_S {
        fleet.step();
        check_estops(true, &fleet, &ids, &estops, &mut latched_since_s, &mut figures)?;
        if fleet.now_s() < next_action_s {
            continue;
        }
        next_action_s = fleet.now_s() + rng.random_range(0.05..0.4);
        let robot = rng.random_range(0..robots);
        let id = ids[robot].clone();
        let open = open_goal(&fleet, &id);
        let held = estops.held_since(robot).is_some();
        let roll: f64 = rng.random();
        let at = format!("t={:.3} s", fleet.now_s());
        if roll < 0.35 {
            let goal = random_goal(&mut rng);
            let timeout_s = goal.timeout_s.unwrap_or_default();
            match fleet.set_goal(&id, goal) {
                Ok(status) => {
                    anyhow::ensure!(!held, "{at} {id}: goal accepted while e-stopped");
                    expect_end(&fleet, &mut accepted, open, GoalState::Preempted, &at)?;
                    figures.goals += 1;
                    accepted.insert(status.goal_id, Accepted { robot, timeout_s, expected: None });
                }
                Err(error) => {
                    *figures.refused.entry(refusal_kind(&error)).or_default() += 1;
                    if estops.fleet_since.is_some() {
                        anyhow::ensure!(
                            error == FleetError::Estopped,
                            "{at} {id}: fleet e-stop, goal refused with {error:?}"
                        );
                    }
                }
            }
        } else if roll < 0.47 {
            match fleet.cancel_goal(&id) {
                Ok(_) => expect_end(&fleet, &mut accepted, open, GoalState::Canceled, &at)?,
                Err(error) => {
                    anyhow::ensure!(
                        matches!(error, FleetError::NoGoal(_)),
                        "{at} {id}: cancel refused with {error:?}"
                    );
                    *figures.refused.entry(refusal_kind(&error)).or_default() += 1;
                }
            }
        } else if roll < 0.72 {
            match fleet.teleop(&id, random_teleop(&mut rng)) {
                Ok(_) => {
                    anyhow::ensure!(!held, "{at} {id}: teleop accepted while e-stopped");
                    expect_end(&fleet, &mut accepted, open, GoalState::Preempted, &at)?;
                    figures.teleops += 1;
                }
                Err(error) => {
                    *figures.refused.entry(refusal_kind(&error)).or_default() += 1;
                    anyhow::ensure!(
                        matches!(error, FleetError::Estopped | FleetError::RobotEstopped { .. }),
                        "{at} {id}: teleop refused with {error:?}"
                    );
                }
            }
        } else if roll < 0.79 {
            if estops.fleet_since.is_some() {
                fleet.set_estop(false);
                estops.fleet_since = None;
            } else {
                let open: Vec<Option<u64>> = ids.iter().map(|id| open_goal(&fleet, id)).collect();
                fleet.set_estop(true);
                estops.fleet_since = Some(fleet.loops());
                figures.fleet_estops += 1;
                for open in open {
                    expect_end(&fleet, &mut accepted, open, GoalState::Aborted, &at)?;
                }
            }
        } else if roll < 0.92 {
            if estops.robot_since[robot].is_some() {
                fleet.set_robot_estop(&id, false)?;
                estops.robot_since[robot] = None;
            } else {
                fleet.set_robot_estop(&id, true)?;
                estops.robot_since[robot] = Some(fleet.loops());
                figures.robot_estops += 1;
                expect_end(&fleet, &mut accepted, open, GoalState::Aborted, &at)?;
            }
        }
        check_estops(false, &fleet, &ids, &estops, &mut latched_since_s, &mut figures)?;
    }

    // Release everything, then everything must come to rest on its own.
    if estops.fleet_since.take().is_some() {
        fleet.set_estop(false);
    }
    for (robot, id) in ids.iter().enumerate() {
        if estops.robot_since[robot].take().is_some() {
            fleet.set_robot_estop(id, false)?;
        }
    }
    let released_s = fleet.now_s();
    let mut at_rest = false;
    while fleet.now_s() - released_s < SETTLE_MAX_S {
        fleet.step();
        check_estops(true, &fleet, &ids, &estops, &mut latched_since_s, &mut figures)?;
        let loops = fleet.loops();
        if trace {
            for id in &ids {
                if let Some((at, goal)) = fleet.last_sent(id).filter(|(at, _)| *at == loops) {
                    let truth = fleet.truth(id);
                    println!(
                        "t={:.3} s {id} at ({:.4}, {:.4}) {:.4} m/s: loop {at} sent ({:.5}, {:.5}, \
                         {:.5})",
                        fleet.now_s(),
                        truth.x_m,
                        truth.y_m,
                        fleet.truth_speed_m_per_s(id),
                        goal.vx_m_per_s,
                        goal.vy_m_per_s,
                        goal.omega_rad_per_s
                    );
                }
            }
        }
        // Quiet: no command of a speed that moves the robot lately. (A parked robot at rest
        // near its spot may still be sent creeping velocities below that: counted, below.)
        let recent = |id: &RobotId| fleet.last_sent(id).filter(|(at, _)| loops - at < QUIET_LOOPS);
        at_rest = ids.iter().all(|id| {
            let quiet = recent(id).is_none_or(|(_, goal)| {
                goal.vx_m_per_s.hypot(goal.vy_m_per_s) < AT_REST_M_PER_S
                    && goal.omega_rad_per_s == 0.0
            });
            open_goal(&fleet, id).is_none()
                && quiet
                && fleet.truth_speed_m_per_s(id) < AT_REST_M_PER_S
        });
        figures.creeping = at_rest
            && ids.iter().any(|id| {
                recent(id).is_some_and(|(_, goal)| goal.vx_m_per_s != 0.0 || goal.vy_m_per_s != 0.0)
            });
        if at_rest {
            break;
        }
    }
    figures.settle_s = fleet.now_s() - released_s;
    figures.sim_s = fleet.now_s();
    if !at_rest {
        let report: Vec<String> = ids
            .iter()
            .map(|id| {
                format!(
                    "{id}: goal {:?}, speed {:.4} m/s, last sent {:?}",
                    fleet.goal(id),
                    fleet.truth_speed_m_per_s(id),
                    fleet.last_sent(id)
                )
            })
            .collect();
        anyhow::bail!("stuck {SETTLE_MAX_S} s after the last action: {report:?}");
    }

    // Every goal: accepted first, exactly one terminal state, the one asked for, in time.
    let mut events: BTreeMap<u64, Vec<&proto::GoalStatus>> = BTreeMap::new();
    for event in fleet.goal_events() {
        events.entry(event.goal_id).or_default().push(event);
    }
    anyhow::ensure!(
        events.keys().all(|goal_id| accepted.contains_key(goal_id)),
        "events of goals never accepted: {:?}",
        events.keys().filter(|id| !accepted.contains_key(id)).collect::<Vec<_>>()
    );
    for (goal_id, record) in &accepted {
        let history = events.get(goal_id).cloned().unwrap_or_default();
        let states: Vec<GoalState> = history.iter().map(|goal| goal.state).collect();
        anyhow::ensure!(
            states.first() == Some(&GoalState::Accepted),
            "goal {goal_id} of {}: {states:?}",
            ids[record.robot]
        );
        let terminal: Vec<&&proto::GoalStatus> =
            history.iter().filter(|goal| goal.state.is_terminal()).collect();
        anyhow::ensure!(
            terminal.len() == 1 && states.last().is_some_and(GoalState::is_terminal),
            "goal {goal_id} of {}: not exactly one terminal state: {states:?}",
            ids[record.robot]
        );
        let end = terminal[0];
        if let Some(expected) = record.expected {
            anyhow::ensure!(
                end.state == expected,
                "goal {goal_id}: ended {:?} ({:?}), expected {expected:?}",
                end.state,
                end.reason
            );
        } else {
            anyhow::ensure!(
                matches!(end.state, GoalState::Succeeded | GoalState::Aborted),
                "goal {goal_id}: ended by itself as {:?}",
                end.state
            );
        }
        let lasted_ms = end.updated_ms - end.accepted_ms;
        anyhow::ensure!(
            lasted_ms <= (record.timeout_s * 1000.0) as u64 + TIMEOUT_SLACK_MS,
            "goal {goal_id}: open {lasted_ms} ms, timeout {} s",
            record.timeout_s
        );
        let reason = end.reason.clone().unwrap_or_default();
        *figures.ends.entry(format!("{:?} {reason}", end.state)).or_default() += 1;
    }
    Ok(figures)
}

#[test]
fn random_lifecycle_sequences_end_once_and_never_move_estopped_robots() -> anyhow::Result<()> {
    let seeds: Vec<u64> = match env_u64("LIFECYCLE_SEED")? {
        Some(seed) => vec![seed],
        None => (0..env_u64("LIFECYCLE_SEQUENCES")?.unwrap_or(1_000)).collect(),
    };
    let started = Instant::now();
    let mut total = Figures::default();
    let mut failures = Vec::new();
    let mut creeping = Vec::new();
    for &seed in &seeds {
        match run_sequence(seed, std::env::var_os("LIFECYCLE_TRACE").is_some()) {
            Ok(figures) => {
                if figures.creeping {
                    creeping.push(seed);
                }
                total.add(figures);
            }
            Err(error) => {
                println!("lifecycle sequence failed, rerun with LIFECYCLE_SEED={seed}: {error:#}");
                failures.push(seed);
            }
        }
    }
    println!(
        "lifecycle: {} sequences ({:.0} s simulated) in {:.1} s: {} goals accepted, ends {:?}, \
         {} teleops, {} fleet and {} robot e-stops, refusals {:?}, fastest latched robot after \
         braking {:.5} m/s, longest settle after the last action {:.2} s; at rest but still \
         sent creeping velocities (< {AT_REST_M_PER_S} m/s): seeds {creeping:?}; failed seeds \
         {:?}",
        seeds.len(),
        total.sim_s,
        started.elapsed().as_secs_f64(),
        total.goals,
        total.ends,
        total.teleops,
        total.fleet_estops,
        total.robot_estops,
        total.refused,
        total.worst_latched_speed_m_per_s,
        total.settle_s,
        failures
    );
    assert!(failures.is_empty(), "failed sequences (LIFECYCLE_SEED=…): {failures:?}");
    // The sequences must exercise what they claim to.
    if seeds.len() >= 100 {
        assert!(total.goals >= seeds.len(), "only {} goals accepted", total.goals);
        for kind in ["Preempted", "Canceled", "Aborted", "Succeeded"] {
            let n: usize =
                total.ends.iter().filter(|(k, _)| k.starts_with(kind)).map(|(_, n)| n).sum();
            assert!(n > 0, "no goal ended {kind}: {:?}", total.ends);
        }
        assert!(total.fleet_estops > 0 && total.robot_estops > 0 && total.teleops > 0);
    }
    Ok(())
}
