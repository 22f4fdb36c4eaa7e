//! Network-free, seeded simulations of the shared [`World`]: a lone robot is untouched by it,
//! footprints collide with each other and the wall without interpenetrating, a push moves the
//! other robot and shows in its odometry, every contact is one event, and runs repeat.

use super::*;
use drive::{DriveConfig, Integrator, Mixer, Odometry, Pose2, SlewLimiter, Twist, WheelPowers};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::SimConfig;

const LOOP_S: f64 = 0.025;
const FIELD_M: f64 = 3.66;
const RADIUS_M: f64 = 0.23;
/// The overlap the solver may leave: one sub-step of closing at the robots' top speeds.
const OVERLAP_TOLERANCE_M: f64 = 0.003;

fn sim_robot(x_m: f64, y_m: f64, heading_rad: f64, seed: u64) -> SimRobot {
    let sim = SimConfig { seed, ..SimConfig::default() };
    SimRobot::new(DriveConfig::default(), sim, Pose2::new(x_m, y_m, heading_rad)).expect("valid")
}

fn world_of(starts: &[(f64, f64, f64)]) -> World {
    let mut world = World::new(WorldConfig::new(FIELD_M, FIELD_M)).expect("valid config");
    for (idx, (x_m, y_m, heading_rad)) in starts.iter().enumerate() {
        let id = RobotId::new(format!("r{idx}")).expect("id");
        world.add(id, sim_robot(*x_m, *y_m, *heading_rad, idx as u64), RADIUS_M).expect("added");
    }
    world
}

/// The powers that drive a robot at `twist` (its own frame), desaturated.
fn powers_for(twist: Twist) -> WheelPowers {
    Mixer::new(&DriveConfig::default()).mix(twist)
}

/// What an open-loop run of a world saw.
struct Run {
    world: World,
    odometry: Vec<Odometry>,
    events: Vec<WorldContact>,
    min_center_distance_m: f64,
}

/// Drives every robot open loop through its own slew limiter: `target(robot_idx, t_s)` is
/// the robot-frame twist it is asked for. Encoders feed one odometry per robot every loop.
fn run_world(mut world: World, duration_s: f64, target: impl Fn(usize, f64) -> Twist) -> Run {
    let drive = DriveConfig::default();
    let n = world.len();
    let mut slews: Vec<SlewLimiter> =
        (0..n).map(|_| SlewLimiter::new(drive.slew_power_per_s())).collect();
    let mut odometry: Vec<Odometry> = (0..n)
        .map(|idx| Odometry::new(drive, Integrator::Exact, world.robot(idx).truth_pose()))
        .collect();
    let mut events = Vec::new();
    let mut min_center_distance_m = f64::INFINITY;
    let n_loops = (duration_s / LOOP_S).round() as usize;
    for loop_idx in 0..n_loops {
        let t_s = loop_idx as f64 * LOOP_S;
        for (idx, slew) in slews.iter_mut().enumerate() {
            let powers = slew.step(powers_for(target(idx, t_s)), LOOP_S);
            world.robot_mut(idx).set_motor_powers(powers);
        }
        world.step(LOOP_S);
        for (idx, estimate) in odometry.iter_mut().enumerate() {
            estimate.update(world.robot_mut(idx).read_encoder_deltas(), LOOP_S);
        }
        events.extend(world.take_events());
        for a in 0..n {
            for b in a + 1..n {
                let pa = world.robot(a).truth_pose().position_m();
                let pb = world.robot(b).truth_pose().position_m();
                min_center_distance_m = min_center_distance_m.min((pa - pb).norm());
            }
        }
    }
    Run { world, odometry, events, min_center_distance_m }
}

fn odometry_error_m(run: &Run, idx: usize) -> f64 {
    let estimate = run.odometry[idx].pose();
    let truth = run.world.robot(idx).truth_pose();
    (estimate.position_m() - truth.position_m()).norm()
}

#[test]
fn a_lone_robot_steps_exactly_as_it_does_on_its_own() {
    // A turning drive in the middle of the field; a second robot parked 1.5 m away.
    let twist = |t_s: f64| Twist::new(0.15 * (t_s * 2.0).sin(), 0.3, 0.8);
    let run = run_world(world_of(&[(1.5, 1.5, 0.3), (3.2, 3.2, 0.0)]), 2.0, |idx, t_s| {
        if idx == 0 { twist(t_s) } else { Twist::default() }
    });
    let drive = DriveConfig::default();
    let mut alone = sim_robot(1.5, 1.5, 0.3, 0);
    let mut slew = SlewLimiter::new(drive.slew_power_per_s());
    let mut odometry = Odometry::new(drive, Integrator::Exact, alone.truth_pose());
    for loop_idx in 0..80 {
        alone.set_motor_powers(slew.step(powers_for(twist(loop_idx as f64 * LOOP_S)), LOOP_S));
        alone.step(LOOP_S);
        odometry.update(alone.read_encoder_deltas(), LOOP_S);
    }
    assert!(run.events.is_empty(), "{:?}", run.events);
    assert_eq!(run.world.robot(0).truth_pose(), alone.truth_pose(), "bit for bit");
    assert_eq!(run.odometry[0].pose(), odometry.pose());
    assert_eq!(run.world.robot(0).slip_distance_m(), alone.slip_distance_m());
}

#[test]
fn robots_driving_head_on_collide_once_and_never_interpenetrate() {
    let run = run_world(world_of(&[(1.0, 1.83, 0.0), (2.66, 1.83, 0.0)]), 4.0, |idx, _| {
        // At heading 0 the robot's +X is the floor's +X.
        Twist::new(if idx == 0 { 0.4 } else { -0.4 }, 0.0, 0.0)
    });
    let robot_contacts: Vec<_> =
        run.events.iter().filter(|event| event.other == Touched::Body(1)).collect();
    assert_eq!(robot_contacts.len(), 1, "{:?}", run.events);
    let contact = robot_contacts[0];
    assert_eq!(contact.body, 0);
    assert!(
        (0.6..=0.85).contains(&contact.relative_speed_m_per_s),
        "closing speed {}",
        contact.relative_speed_m_per_s
    );
    assert!((contact.point_floor_m[1] - 1.83).abs() < 0.01, "{contact:?}");
    assert!((contact.point_floor_m[0] - 1.83).abs() < 0.05, "{contact:?}");
    assert!(run.world.max_overlap_m() <= OVERLAP_TOLERANCE_M, "{}", run.world.max_overlap_m());
    assert!(run.min_center_distance_m >= 2.0 * RADIUS_M - OVERLAP_TOLERANCE_M);
    // Each robot was told, naming the other.
    let mut world = run.world;
    for (idx, other) in [(0, "r1"), (1, "r0")] {
        let mut contacts = Vec::new();
        world.take_contacts(idx, &mut contacts);
        assert_eq!(contacts.len(), 1, "robot {idx}: {contacts:?}");
        assert_eq!(contacts[0].other_robot_id.as_ref().map(RobotId::as_str), Some(other));
        assert_eq!(world.contacts_total(idx), 1);
    }
}

#[test]
fn a_push_moves_the_other_robot_and_shows_in_its_odometry() {
    // r0 drives into a parked r1 (motors off) and keeps pushing.
    let run = run_world(world_of(&[(1.0, 1.83, 0.0), (1.6, 1.83, 0.0)]), 3.0, |idx, _| {
        if idx == 0 { Twist::new(0.6, 0.0, 0.0) } else { Twist::default() }
    });
    let pushed = run.world.robot(1);
    let moved_m = pushed.truth_pose().x_m - 1.6;
    assert!(moved_m > 0.3, "the parked robot moved {moved_m} m");
    println!(
        "pushed {moved_m:.3} m, slipped {:.4} m, odometry off {:.4} m",
        pushed.slip_distance_m(),
        odometry_error_m(&run, 1)
    );
    assert!(pushed.slip_distance_m() > 0.02, "its wheels slipped {} m", pushed.slip_distance_m());
    let error_m = odometry_error_m(&run, 1);
    assert!(error_m > 0.01, "the push shows in the pushed robot's odometry: {error_m} m");
    assert!(run.world.max_overlap_m() <= OVERLAP_TOLERANCE_M, "{}", run.world.max_overlap_m());
    assert_eq!(run.world.contacts_total(1), 1, "one resting contact, not a chatter of them");
}

#[test]
fn the_wall_stops_a_robot_and_is_one_contact() {
    let run = run_world(world_of(&[(1.0, 1.83, 0.0)]), 4.0, |_, _| Twist::new(-0.5, 0.0, 0.0));
    let pose = run.world.robot(0).truth_pose();
    assert!(pose.x_m >= RADIUS_M - OVERLAP_TOLERANCE_M, "{pose:?}");
    assert!(pose.x_m <= RADIUS_M + 0.01, "it stays against the wall: {pose:?}");
    assert_eq!(run.events.len(), 1, "{:?}", run.events);
    assert_eq!(run.events[0].other, Touched::Wall(WallSide::Left));
    assert!(run.events[0].point_floor_m[0].abs() < 0.005, "{:?}", run.events[0]);
    let mut world = run.world;
    let mut contacts = Vec::new();
    world.take_contacts(0, &mut contacts);
    assert_eq!(contacts.len(), 1);
    assert_eq!(contacts[0].other_robot_id, None, "the wall");
}

#[test]
fn the_same_seed_gives_the_same_world() {
    let scenario = || {
        run_world(
            world_of(&[(1.0, 1.8, 0.0), (2.6, 1.9, 0.5), (1.8, 1.0, 0.0)]),
            3.0,
            |idx, t_s| {
                let toward_centre = [
                    Twist::new(0.5, 0.0, 0.3),
                    Twist::new(-0.5, 0.0, -0.2),
                    Twist::new(0.0, 0.5, 0.0),
                ];
                if t_s < 2.0 { toward_centre[idx] } else { Twist::default() }
            },
        )
    };
    let (first, second) = (scenario(), scenario());
    assert!(!first.events.is_empty(), "the scenario has contacts");
    assert_eq!(first.events, second.events);
    for idx in 0..3 {
        assert_eq!(first.world.robot(idx).truth_pose(), second.world.robot(idx).truth_pose());
        assert_eq!(first.odometry[idx].pose(), second.odometry[idx].pose());
    }
}

#[test]
fn random_crowds_never_interpenetrate_or_leave_the_field() {
    for seed in 0..40_u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = rng.random_range(2..=7);
        let mut starts: Vec<(f64, f64, f64)> = Vec::new();
        while starts.len() < n {
            let candidate = (
                rng.random_range(0.3..FIELD_M - 0.3),
                rng.random_range(0.3..FIELD_M - 0.3),
                rng.random_range(-3.0..3.0),
            );
            let clear = starts
                .iter()
                .all(|(x, y, _)| (x - candidate.0).hypot(y - candidate.1) > 2.0 * RADIUS_M + 0.02);
            if clear {
                starts.push(candidate);
            }
        }
        let twists: Vec<Twist> = (0..n)
            .map(|_| {
                Twist::new(
                    rng.random_range(-0.6..0.6),
                    rng.random_range(-0.6..0.6),
                    rng.random_range(-1.5..1.5),
                )
            })
            .collect();
        let run = run_world(world_of(&starts), 5.0, |idx, _| twists[idx]);
        assert!(
            run.world.max_overlap_m() <= OVERLAP_TOLERANCE_M,
            "seed {seed}: overlap {} m",
            run.world.max_overlap_m()
        );
        for idx in 0..n {
            let pose = run.world.robot(idx).truth_pose();
            let inside = |v: f64| {
                (RADIUS_M - OVERLAP_TOLERANCE_M..=FIELD_M - RADIUS_M + OVERLAP_TOLERANCE_M)
                    .contains(&v)
            };
            assert!(inside(pose.x_m) && inside(pose.y_m), "seed {seed}, robot {idx}: {pose:?}");
        }
        let logged = run.events.len() as u64;
        let counted: u64 = (0..n).map(|idx| run.world.contacts_total(idx)).sum();
        let robot_pairs =
            run.events.iter().filter(|event| matches!(event.other, Touched::Body(_))).count()
                as u64;
        assert_eq!(counted, logged + robot_pairs, "seed {seed}: each robot counts its own");
    }
}

#[test]
fn bodies_are_refused_when_they_cannot_be_placed() {
    let mut world = world_of(&[(1.0, 1.0, 0.0)]);
    let duplicate =
        world.add(RobotId::new("r0").expect("id"), sim_robot(2.0, 2.0, 0.0, 1), RADIUS_M);
    assert!(matches!(duplicate, Err(WorldError::DuplicateId(_))), "{duplicate:?}");
    let overlapping =
        world.add(RobotId::new("r1").expect("id"), sim_robot(1.3, 1.0, 0.0, 1), RADIUS_M);
    assert!(matches!(overlapping, Err(WorldError::Overlap { .. })), "{overlapping:?}");
    let in_the_wall =
        world.add(RobotId::new("r2").expect("id"), sim_robot(0.1, 2.0, 0.0, 2), RADIUS_M);
    assert!(matches!(in_the_wall, Err(WorldError::Overlap { .. })), "{in_the_wall:?}");
    let no_footprint = world.add(RobotId::new("r3").expect("id"), sim_robot(2.0, 2.0, 0.0, 3), 0.0);
    assert!(matches!(no_footprint, Err(WorldError::Footprint { .. })), "{no_footprint:?}");
    assert_eq!(world.len(), 1);
    let bad = WorldConfig { restitution: 1.5, ..WorldConfig::new(FIELD_M, FIELD_M) };
    assert!(matches!(World::new(bad), Err(WorldError::Config { field: "restitution", .. })));
}
