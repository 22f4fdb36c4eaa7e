//! Network-free, seeded simulations of the shared [`World`]: a lone robot is untouched by it,
//! footprints collide with each other, the wall and the site's obstacles without
//! interpenetrating, a push moves the other robot and shows in its odometry, every contact is
//! one event, and runs repeat.

use super::*;
use drive::{DriveConfig, Integrator, Mixer, Odometry, Pose2, SlewLimiter, Twist, WheelPowers};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use site::Site;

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

fn vex_field() -> WorldConfig {
    WorldConfig::new(Arc::new(Site::rectangle("field", FIELD_M, FIELD_M).expect("site")))
}

fn world_of(starts: &[(f64, f64, f64)]) -> World {
    world_on(vex_field(), starts)
}

fn world_on(config: WorldConfig, starts: &[(f64, f64, f64)]) -> World {
    let mut world = World::new(config).expect("valid config");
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
fn run_world(world: World, duration_s: f64, target: impl Fn(usize, f64) -> Twist) -> Run {
    run_watching(world, duration_s, target, |_| {})
}

/// [`run_world`], with `watch` shown the world after every loop.
fn run_watching(
    mut world: World,
    duration_s: f64,
    target: impl Fn(usize, f64) -> Twist,
    mut watch: impl FnMut(&World),
) -> Run {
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
        watch(&world);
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
    let bad = WorldConfig { restitution: 1.5, ..vex_field() };
    assert!(matches!(World::new(bad), Err(WorldError::Config { field: "restitution", .. })));
}

// Obstacles.

/// How far robots pushing each other may press one into an obstacle, m: the slop and a
/// little (a lone robot stays within the slop).
const CROWD_OBSTACLE_TOLERANCE_M: f64 = 0.001;

/// Faster than the robot can drive: the mixer desaturates it to full speed.
const FULL_SPEED_M_PER_S: f64 = 2.0;

fn named(name: &str, x0_m: f64, y0_m: f64, x1_m: f64, y1_m: f64) -> site::Named {
    site::Named {
        name: name.to_owned(),
        polygon: site::Polygon::rectangle(x0_m, y0_m, x1_m, y1_m).expect("rectangle"),
    }
}

/// A walled site of `FIELD_M` square with `obstacles` (and `keepout`).
fn site_with(obstacles: Vec<site::Named>, keepout: Vec<site::Named>) -> WorldConfig {
    let site = Site::build(
        "test-site".to_owned(),
        Some([FIELD_M, FIELD_M]),
        None,
        obstacles,
        keepout,
        Vec::new(),
    )
    .expect("site");
    WorldConfig::new(Arc::new(site))
}

/// A walled site of `FIELD_M` square over an occupancy grid of `cell_m` cells, those for
/// which `occupied(col, row)` holds occupied.
fn grid_site(cell_m: f64, occupied: impl Fn(usize, usize) -> bool) -> WorldConfig {
    let n = (FIELD_M / cell_m).round() as usize;
    let cells =
        (0..n * n).map(|index| if occupied(index % n, index / n) { 100 } else { 0 }).collect();
    let grid = site::OccupancyGrid { resolution_m: cell_m, width: n, height: n, cells };
    let site = Site::build(
        "grid-site".to_owned(),
        Some([FIELD_M, FIELD_M]),
        Some((grid, [0.0, 0.0])),
        Vec::new(),
        Vec::new(),
        Vec::new(),
    )
    .expect("site");
    WorldConfig::new(Arc::new(site))
}

/// The deepest any body reaches into any obstacle (polygon or grid cell), m: from the site's
/// own geometry, not the world's.
fn deepest_in_obstacles_m(world: &World) -> f64 {
    let mut deepest: f64 = 0.0;
    let mut found = Vec::new();
    for idx in 0..world.len() {
        let pose = world.robot(idx).truth_pose();
        world.config().site.penetrations([pose.x_m, pose.y_m], RADIUS_M, &mut found);
        for penetration in &found {
            deepest = deepest.max(penetration.depth_m);
        }
    }
    deepest
}

fn obstacle_events(run: &Run) -> Vec<&WorldContact> {
    run.events
        .iter()
        .filter(|event| matches!(event.other, Touched::Obstacle(_) | Touched::Grid))
        .collect()
}

fn take_all_contacts(world: &mut World, idx: usize) -> Vec<Contact> {
    let mut contacts = Vec::new();
    world.take_contacts(idx, &mut contacts);
    contacts
}

#[test]
fn a_shelf_stops_a_robot_at_full_speed_and_is_one_contact_naming_it() {
    // A shelf 1 m deep across the middle of the field; r0 drives into its face along +X.
    let config = site_with(vec![named("shelf", 2.0, 0.8, 3.0, 2.8)], Vec::new());
    let slop_m = config.slop_m;
    let mut furthest_x_m = f64::NEG_INFINITY;
    let mut deepest_m: f64 = 0.0;
    let run = run_watching(
        world_on(config, &[(0.8, 1.83, 0.0)]),
        4.0,
        |_, _| Twist::new(FULL_SPEED_M_PER_S, 0.0, 0.0),
        |world| {
            furthest_x_m = furthest_x_m.max(world.robot(0).truth_pose().x_m);
            deepest_m = deepest_m.max(deepest_in_obstacles_m(world));
        },
    );
    let pose = run.world.robot(0).truth_pose();
    println!("against the shelf at x = {:.5} m, deepest {deepest_m:.6} m", pose.x_m);
    assert!(run.world.max_overlap_m() <= slop_m, "overlap {} m", run.world.max_overlap_m());
    assert!(deepest_m <= slop_m, "deepest {deepest_m} m");
    assert!(furthest_x_m <= 2.0 - RADIUS_M + slop_m, "it never passed the face: {furthest_x_m}");
    assert!(pose.x_m >= 2.0 - RADIUS_M - 0.005, "it stays against the shelf: {pose:?}");
    let obstacle_contacts = obstacle_events(&run);
    assert_eq!(obstacle_contacts.len(), 1, "{:?}", run.events);
    assert_eq!(run.events.len(), 1, "nothing else was touched: {:?}", run.events);
    let event = obstacle_contacts[0];
    assert_eq!(event.other, Touched::Obstacle(0));
    assert_eq!(run.world.obstacle_name(event.other), Some("shelf"));
    assert!((event.point_floor_m[0] - 2.0).abs() < 0.005, "{event:?}");
    assert!(event.relative_speed_m_per_s > 0.5, "it hit at full speed: {event:?}");
    let mut world = run.world;
    let contacts = take_all_contacts(&mut world, 0);
    assert_eq!(contacts.len(), 1);
    assert_eq!(contacts[0].obstacle.as_deref(), Some("shelf"));
    assert_eq!(contacts[0].other_robot_id, None);
}

#[test]
fn a_shelf_corner_holds_like_a_wall() {
    // r0 drives diagonally at full speed onto the lower-left corner of a shelf.
    let corner = [2.0, 2.0];
    let config = site_with(vec![named("shelf", 2.0, 2.0, 3.0, 3.0)], Vec::new());
    let slop_m = config.slop_m;
    let mut nearest_m = f64::INFINITY;
    let start = (corner[0] - 0.9, corner[1] - 0.9, 0.0);
    let run = run_watching(
        world_on(config, &[start]),
        3.0,
        |_, _| Twist::new(FULL_SPEED_M_PER_S, FULL_SPEED_M_PER_S, 0.0),
        |world| {
            let pose = world.robot(0).truth_pose();
            nearest_m = nearest_m.min((pose.x_m - corner[0]).hypot(pose.y_m - corner[1]));
        },
    );
    let pose = run.world.robot(0).truth_pose();
    println!("at the corner: {pose:?}, nearest {nearest_m:.5} m");
    assert!(run.world.max_overlap_m() <= slop_m, "overlap {} m", run.world.max_overlap_m());
    assert!(nearest_m >= RADIUS_M - slop_m, "the corner never entered the footprint: {nearest_m}");
    assert!(!(pose.x_m > 2.0 && pose.y_m > 2.0), "it is not inside the shelf: {pose:?}");
    assert_eq!(obstacle_events(&run).len(), 1, "{:?}", run.events);
    assert_eq!(run.events[0].other, Touched::Obstacle(0));
}

#[test]
fn an_inner_corner_holds_a_robot_pressed_into_it() {
    // An L-shaped obstacle; r0 drives diagonally into the corner between its two arms.
    let l_shape = site::Polygon::new(vec![
        [2.0, 2.0],
        [3.2, 2.0],
        [3.2, 2.2],
        [2.2, 2.2],
        [2.2, 3.2],
        [2.0, 3.2],
    ])
    .expect("L");
    let config =
        site_with(vec![site::Named { name: "l-bench".into(), polygon: l_shape }], Vec::new());
    let slop_m = config.slop_m;
    let mut deepest_m: f64 = 0.0;
    let run = run_watching(
        world_on(config, &[(2.9, 2.9, 0.0)]),
        3.0,
        |_, _| Twist::new(-FULL_SPEED_M_PER_S, -FULL_SPEED_M_PER_S, 0.0),
        |world| deepest_m = deepest_m.max(deepest_in_obstacles_m(world)),
    );
    let pose = run.world.robot(0).truth_pose();
    println!("in the corner: {pose:?}, deepest {deepest_m:.6} m");
    assert!(deepest_m <= slop_m, "deepest {deepest_m} m");
    assert!(run.world.max_overlap_m() <= slop_m, "overlap {} m", run.world.max_overlap_m());
    let held = 2.2 + RADIUS_M;
    assert!((pose.x_m - held).abs() < 0.005 && (pose.y_m - held).abs() < 0.005, "{pose:?}");
    assert_eq!(obstacle_events(&run).len(), 1, "one obstacle, one contact: {:?}", run.events);
}

#[test]
fn a_thin_obstacle_is_never_passed_through() {
    // A 5 cm partition across most of the field; r0 drives at it at full speed, straight
    // and at an angle, and keeps pushing.
    for (vy, heading_rad) in [(0.0, 0.0), (0.4, 0.0), (0.0, 0.7)] {
        let config = site_with(vec![named("partition", 2.0, 0.3, 2.05, 3.36)], Vec::new());
        let slop_m = config.slop_m;
        let mut furthest_x_m = f64::NEG_INFINITY;
        let run = run_watching(
            world_on(config, &[(1.2, 1.2, heading_rad)]),
            4.0,
            |_, _| {
                // The floor-frame push along +X (and +Y), in the robot's frame.
                let (sin, cos) = heading_rad.sin_cos();
                let (vx, vy) = (FULL_SPEED_M_PER_S, vy * FULL_SPEED_M_PER_S);
                Twist::new(cos * vx + sin * vy, -sin * vx + cos * vy, 0.0)
            },
            |world| furthest_x_m = furthest_x_m.max(world.robot(0).truth_pose().x_m),
        );
        println!("vy {vy}, heading {heading_rad}: furthest x {furthest_x_m:.5} m");
        assert!(furthest_x_m <= 2.0 - RADIUS_M + slop_m, "vy {vy}: {furthest_x_m}");
        assert!(run.world.max_overlap_m() <= slop_m, "overlap {} m", run.world.max_overlap_m());
        let names: Vec<_> =
            obstacle_events(&run).iter().map(|e| run.world.obstacle_name(e.other)).collect();
        assert_eq!(names, vec![Some("partition")], "vy {vy}: {:?}", run.events);
    }
}

#[test]
fn a_robot_driven_along_a_shelf_slides_along_it_as_along_the_wall() {
    // r0 presses into the shelf's face (−X) while driving along it (+Y); the same drive
    // 1.5 m to the left presses it into the field's wall instead.
    let config = site_with(vec![named("shelf", 0.5, 0.5, 1.5, 3.2)], Vec::new());
    let slop_m = config.slop_m;
    let (start_x_m, start_y_m) = (0.4, 0.8);
    let drive = |_: usize, _: f64| Twist::new(-0.25, 0.45, 0.0);
    let run = run_world(world_on(config, &[(1.5 + start_x_m, start_y_m, 0.0)]), 2.0, drive);
    let walled = run_world(world_of(&[(start_x_m, start_y_m, 0.0)]), 2.0, drive);
    let (pose, wall_pose) = (run.world.robot(0).truth_pose(), walled.world.robot(0).truth_pose());
    println!("slid along the shelf to {pose:?}, along the wall to {wall_pose:?}");
    assert!((pose.x_m - (1.5 + RADIUS_M)).abs() < 0.005, "against the face: {pose:?}");
    assert!(pose.y_m - start_y_m > 0.5, "it slid along the shelf: {pose:?}");
    assert!((pose.x_m - 1.5 - wall_pose.x_m).abs() < 1e-6, "{pose:?} vs {wall_pose:?}");
    assert!((pose.y_m - wall_pose.y_m).abs() < 1e-6, "{pose:?} vs {wall_pose:?}");
    assert!((pose.heading_rad - wall_pose.heading_rad).abs() < 1e-6);
    assert!(run.world.max_overlap_m() <= slop_m, "overlap {} m", run.world.max_overlap_m());
    assert_eq!(obstacle_events(&run).len(), 1, "sliding is one contact: {:?}", run.events);
    assert_eq!(walled.events.len(), 1, "{:?}", walled.events);
}

#[test]
fn the_occupancy_grid_is_solid_too() {
    // Occupied cells: a wall of cells at x ∈ [2.5, 2.6) with a room corner (cells at
    // y ∈ [2.5, 2.6) left of it). r0 drives into the corner diagonally.
    let config = grid_site(0.05, |col, row| {
        (col == 50 || col == 51) && row <= 52 || (row == 50 || row == 51) && col <= 51
    });
    let slop_m = config.slop_m;
    let mut deepest_m: f64 = 0.0;
    let run = run_watching(
        world_on(config, &[(1.5, 1.5, 0.0)]),
        4.0,
        |_, _| Twist::new(FULL_SPEED_M_PER_S, FULL_SPEED_M_PER_S, 0.0),
        |world| deepest_m = deepest_m.max(deepest_in_obstacles_m(world)),
    );
    let pose = run.world.robot(0).truth_pose();
    println!("in the grid's corner: {pose:?}, deepest {deepest_m:.6} m");
    assert!(deepest_m <= slop_m, "deepest {deepest_m} m");
    assert!(run.world.max_overlap_m() <= slop_m, "overlap {} m", run.world.max_overlap_m());
    let held = 2.5 - RADIUS_M;
    assert!((pose.x_m - held).abs() < 0.005 && (pose.y_m - held).abs() < 0.005, "{pose:?}");
    let events = obstacle_events(&run);
    assert_eq!(events.len(), 1, "{:?}", run.events);
    assert_eq!(events[0].other, Touched::Grid);
    let mut world = run.world;
    let contacts = take_all_contacts(&mut world, 0);
    assert_eq!(contacts[0].obstacle.as_deref(), Some(GRID_OBSTACLE));
}

#[test]
fn keepout_zones_are_not_solid() {
    let config = site_with(Vec::new(), vec![named("keepout", 1.5, 0.5, 2.5, 3.0)]);
    let run =
        run_world(world_on(config, &[(1.0, 1.83, 0.0)]), 2.0, |_, _| Twist::new(0.6, 0.0, 0.0));
    assert!(run.events.is_empty(), "{:?}", run.events);
    assert!(run.world.robot(0).truth_pose().x_m > 1.8, "it drove into the zone");
}

#[test]
fn obstacles_out_of_reach_change_nothing() {
    // The same scenario on the bare field and on a site with obstacles the robots never
    // reach: bit for bit the same.
    let scenario = |config: WorldConfig| {
        run_world(world_on(config, &[(0.8, 1.0, 0.0), (2.4, 1.1, 0.0)]), 3.0, |idx, t_s| {
            let toward = [Twist::new(0.5, 0.0, 0.3), Twist::new(-0.5, 0.0, -0.2)];
            if t_s < 2.0 { toward[idx] } else { Twist::default() }
        })
    };
    let bare = scenario(vex_field());
    let far = scenario(site_with(
        vec![named("far-shelf", 0.5, 2.8, 3.1, 3.3)],
        vec![named("zone", 1.0, 0.4, 2.0, 1.6)],
    ));
    assert!(!bare.events.is_empty(), "the robots meet");
    assert_eq!(bare.events, far.events);
    for idx in 0..2 {
        assert_eq!(bare.world.robot(idx).truth_pose(), far.world.robot(idx).truth_pose());
    }
}

#[test]
fn random_crowds_never_enter_obstacles() {
    let config = || {
        site_with(
            vec![
                named("shelf-a", 0.8, 0.8, 1.4, 2.8),
                named("shelf-b", 2.2, 0.8, 2.8, 2.8),
                named("thin", 1.75, 1.6, 1.8, 2.1),
            ],
            Vec::new(),
        )
    };
    let mut worst_m: f64 = 0.0;
    for seed in 0..20_u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = rng.random_range(2..=6);
        let site = Arc::clone(&config().site);
        let mut starts: Vec<(f64, f64, f64)> = Vec::new();
        while starts.len() < n {
            let candidate = (
                rng.random_range(0.3..FIELD_M - 0.3),
                rng.random_range(0.3..FIELD_M - 0.3),
                rng.random_range(-3.0..3.0),
            );
            let clear = starts
                .iter()
                .all(|(x, y, _)| (x - candidate.0).hypot(y - candidate.1) > 2.0 * RADIUS_M + 0.02)
                && site.fits([candidate.0, candidate.1], RADIUS_M + 0.01).is_ok();
            if clear {
                starts.push(candidate);
            }
        }
        let twists: Vec<Twist> = (0..n)
            .map(|_| {
                Twist::new(
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-1.5..1.5),
                )
            })
            .collect();
        let mut deepest_m: f64 = 0.0;
        let run = run_watching(
            world_on(config(), &starts),
            5.0,
            |idx, _| twists[idx],
            |world| deepest_m = deepest_m.max(deepest_in_obstacles_m(world)),
        );
        worst_m = worst_m.max(deepest_m);
        assert!(deepest_m <= CROWD_OBSTACLE_TOLERANCE_M, "seed {seed}: {deepest_m} m into one");
        assert!(
            run.world.max_overlap_m() <= OVERLAP_TOLERANCE_M,
            "seed {seed}: overlap {} m",
            run.world.max_overlap_m()
        );
        let logged = run.events.len() as u64;
        let counted: u64 = (0..n).map(|idx| run.world.contacts_total(idx)).sum();
        let robot_pairs =
            run.events.iter().filter(|event| matches!(event.other, Touched::Body(_))).count()
                as u64;
        assert_eq!(counted, logged + robot_pairs, "seed {seed}: each robot counts its own");
        let again = run_world(world_on(config(), &starts), 5.0, |idx, _| twists[idx]);
        assert_eq!(run.events, again.events, "seed {seed}: the same run");
    }
    println!("crowds: {worst_m:.6} m into an obstacle at most");
}

#[test]
fn a_start_overlapping_an_obstacle_is_refused_naming_it() {
    let mut world = world_on(site_with(vec![named("shelf", 2.0, 2.0, 3.0, 3.0)], Vec::new()), &[]);
    let refused = world.add(RobotId::new("r0").expect("id"), sim_robot(1.9, 2.5, 0.0, 0), RADIUS_M);
    match refused {
        Err(WorldError::Overlap { what, .. }) => assert_eq!(what, "obstacle `shelf`"),
        other => panic!("{other:?}"),
    }
    let inside = world.add(RobotId::new("r0").expect("id"), sim_robot(2.5, 2.5, 0.0, 0), RADIUS_M);
    assert!(matches!(inside, Err(WorldError::Overlap { .. })), "{inside:?}");
    world
        .add(RobotId::new("r0").expect("id"), sim_robot(1.7, 2.5, 0.0, 0), RADIUS_M)
        .expect("clear of it");
    let mut gridded = world_on(grid_site(0.05, |col, _| col >= 40), &[]);
    let refused =
        gridded.add(RobotId::new("r0").expect("id"), sim_robot(1.9, 1.0, 0.0, 0), RADIUS_M);
    match refused {
        Err(WorldError::Overlap { what, .. }) => assert_eq!(what, "an occupied cell of the map"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_robot_pushed_into_a_shelf_stops_at_it() {
    // r0 drives a parked r1 (motors off) into a shelf and keeps pushing.
    let config = site_with(vec![named("shelf", 2.4, 0.8, 3.2, 2.8)], Vec::new());
    let mut deepest_m: f64 = 0.0;
    let run = run_watching(
        world_on(config, &[(0.8, 1.83, 0.0), (1.4, 1.83, 0.0)]),
        4.0,
        |idx, _| if idx == 0 { Twist::new(FULL_SPEED_M_PER_S, 0.0, 0.0) } else { Twist::default() },
        |world| deepest_m = deepest_m.max(deepest_in_obstacles_m(world)),
    );
    let pushed = run.world.robot(1).truth_pose();
    println!("pushed to {pushed:?}, deepest {deepest_m:.6} m");
    assert!(deepest_m <= OVERLAP_TOLERANCE_M, "deepest {deepest_m} m");
    assert!(run.world.max_overlap_m() <= OVERLAP_TOLERANCE_M, "{}", run.world.max_overlap_m());
    assert!(pushed.x_m > 2.4 - RADIUS_M - 0.01, "it was pushed up to the shelf: {pushed:?}");
    let shelf: Vec<_> = obstacle_events(&run).iter().map(|event| event.body).collect();
    assert_eq!(shelf, vec![1], "r1 touched the shelf, once: {:?}", run.events);
}
