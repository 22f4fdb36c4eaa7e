//! Sites with obstacles, keepout and speed zones, network-free: the coordinator's core, the
//! robots' loops and the shared world stepped together in virtual time ([`VirtualFleet`]),
//! seeded.
//!
//! - 16 robots in the warehouse take rounds of random goals and missions, for several seeds:
//!   no contact of any kind, at least 98 % of goals succeed, and no robot's true footprint
//!   ever reaches into a keepout zone.
//! - A goal behind a shelf row is reached by a route round the row's end.
//! - The speed-limited aisle is never driven faster than its limit.
//! - Every example site runs: robots placed in its free space reach random goals on it.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use proto::{DriveGoal, GoalState, MissionRequest, Waypoint};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use site::Site;
use tests::virtual_fleet::{VirtualFleet, VirtualFleetConfig};

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/sites").join(name)
}

fn load(name: &str) -> anyhow::Result<Arc<Site>> {
    Ok(Arc::new(site::load(&example(name))?))
}

fn goal(x_m: f64, y_m: f64) -> DriveGoal {
    DriveGoal {
        x_m,
        y_m,
        heading_rad: 0.0,
        tolerance_m: None,
        tolerance_rad: None,
        timeout_s: Some(120.0),
    }
}

/// The default footprint, and the room a target needs from the site and from other targets.
const RADIUS_M: f64 = 0.23;
const TARGET_CLEARANCE_M: f64 = 0.1;
const TARGET_SPACING_M: f64 = 2.0 * RADIUS_M + 0.2;

/// A random point on `site` where a footprint fits with room, clear of `taken`.
fn free_point(rng: &mut ChaCha8Rng, site: &Site, taken: &[[f64; 2]]) -> [f64; 2] {
    loop {
        let point = [rng.random_range(0.0..site.width_m()), rng.random_range(0.0..site.height_m())];
        let apart = taken
            .iter()
            .all(|other| (other[0] - point[0]).hypot(other[1] - point[1]) >= TARGET_SPACING_M);
        if apart && site.fits(point, RADIUS_M + TARGET_CLEARANCE_M).is_ok() {
            return point;
        }
    }
}

/// The smallest gap between a robot's true footprint and a keepout zone, m (negative: it
/// reaches into one).
fn keepout_gap_m(fleet: &VirtualFleet, site: &Site) -> f64 {
    let mut gap_m = f64::INFINITY;
    for id in fleet.robot_ids() {
        let truth = fleet.truth(&id);
        for zone in site.keepout() {
            gap_m = gap_m.min(zone.polygon.distance_m([truth.x_m, truth.y_m]) - RADIUS_M);
        }
    }
    gap_m
}

#[test]
fn sixteen_robots_in_the_warehouse_never_touch_and_never_enter_a_keepout_zone() -> anyhow::Result<()>
{
    let seeds: Vec<u64> = match std::env::var("SITE_SEEDS") {
        Ok(list) => list.split(',').map(|seed| seed.trim().parse()).collect::<Result<_, _>>()?,
        Err(_) => vec![1, 2, 3],
    };
    std::thread::scope(|scope| {
        let runs: Vec<_> =
            seeds.iter().map(|seed| scope.spawn(move || warehouse_rounds(*seed))).collect();
        runs.into_iter().try_for_each(|run| run.join().expect("a seed's run panicked"))
    })
}

/// Rounds of random goals (and, for a quarter of the robots, three-waypoint missions) for 16
/// robots in the warehouse.
fn warehouse_rounds(seed: u64) -> anyhow::Result<()> {
    const ROUNDS: usize = 4;
    let site = load("warehouse.yaml")?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::on_site(Arc::clone(&site), 16, seed)?)?;
    let ids = fleet.robot_ids();
    let (mut total, mut succeeded, mut missions_done) = (0usize, 0usize, 0usize);
    let mut keepout_gap: f64 = f64::INFINITY;
    for round in 0..ROUNDS {
        let mut taken = Vec::new();
        let mut on_mission = Vec::new();
        for (k, id) in ids.iter().enumerate() {
            if k % 4 == round % 4 {
                let waypoints: Vec<Waypoint> = (0..3)
                    .map(|_| {
                        let [x_m, y_m] = free_point(&mut rng, &site, &taken);
                        taken.push([x_m, y_m]);
                        Waypoint {
                            x_m,
                            y_m,
                            heading_rad: None,
                            tolerance_m: Some(0.05),
                            tolerance_rad: None,
                            stop: None,
                            dwell_s: None,
                        }
                    })
                    .collect();
                let request =
                    MissionRequest { waypoints, repeat: proto::Repeat::default(), priority: 0 };
                fleet.start_mission(id, request)?;
                on_mission.push(id.clone());
            } else {
                let [x_m, y_m] = free_point(&mut rng, &site, &taken);
                taken.push([x_m, y_m]);
                fleet.set_goal(id, goal(x_m, y_m))?;
                total += 1;
            }
        }
        let mut round_gap = f64::INFINITY;
        let ended = fleet.run_until(240.0, |fleet| {
            round_gap = round_gap.min(keepout_gap_m(fleet, &site));
            ids.iter().all(|id| {
                if on_mission.contains(id) {
                    fleet.mission(id).is_some_and(|mission| mission.state.is_terminal())
                } else {
                    fleet.goal(id).is_some_and(|goal| goal.state.is_terminal())
                }
            })
        });
        keepout_gap = keepout_gap.min(round_gap);
        assert!(ended, "seed {seed}, round {round}: a goal or mission is stuck");
        for id in &ids {
            if on_mission.contains(id) {
                let mission = fleet.mission(id).expect("mission");
                if mission.state == proto::MissionState::Succeeded {
                    missions_done += 1;
                } else {
                    println!(
                        "seed {seed}, round {round}, {id}: mission {:?} ({:?})",
                        mission.state, mission.reason
                    );
                }
            } else if fleet.goal(id).is_some_and(|goal| goal.state == GoalState::Succeeded) {
                succeeded += 1;
            } else {
                println!("seed {seed}, round {round}, {id}: {:?}", fleet.goal(id));
            }
        }
        assert_eq!(fleet.contacts().len(), 0, "seed {seed}, round {round}: {:?}", fleet.contacts());
    }
    let share = succeeded as f64 / total as f64;
    println!(
        "seed {seed}: 16 robots in the warehouse, {ROUNDS} rounds: {succeeded}/{total} goals \
         succeeded ({:.1} %), {missions_done}/{} missions; 0 contacts; closest a footprint \
         came to a keepout zone {keepout_gap:.3} m",
        100.0 * share,
        ROUNDS * 4,
    );
    assert!(share >= 0.98, "seed {seed}: only {:.1} % of goals succeeded", 100.0 * share);
    assert!(
        keepout_gap >= 0.0,
        "seed {seed}: a footprint reached {:.3} m into a keepout zone",
        -keepout_gap
    );
    Ok(())
}

#[test]
fn a_goal_behind_a_shelf_row_is_reached_by_a_route_round_it() -> anyhow::Result<()> {
    let site = load("warehouse.yaml")?;
    // In the aisle between shelf rows A1 and A2, to the aisle between A2 and A3: A2 is in
    // the way, 10 m long; the straight line is 2.6 m.
    let (from, to) = ([8.0, 4.8], [8.0, 7.4]);
    let mut config = VirtualFleetConfig::on_site(Arc::clone(&site), 1, 7)?;
    config.robots[0].start = drive::Pose2::new(from[0], from[1], 0.0);
    let mut fleet = VirtualFleet::new(config)?;
    let id = fleet.robot_ids()[0].clone();
    fleet.set_goal(&id, goal(to[0], to[1]))?;
    let route = fleet.fleet().robot(&id).map(|view| view.route).unwrap_or_default();
    assert!(route.len() >= 2, "a route round the shelf: {route:?}");
    let mut travelled_m = 0.0;
    let mut last = from;
    let mut deepest_m = f64::NEG_INFINITY;
    let ended = fleet.run_until(120.0, |fleet| {
        let truth = fleet.truth(&id);
        travelled_m += (truth.x_m - last[0]).hypot(truth.y_m - last[1]);
        last = [truth.x_m, truth.y_m];
        for shelf in site.obstacles() {
            deepest_m = deepest_m.max(RADIUS_M - shelf.polygon.distance_m(last));
        }
        fleet.goal(&id).is_some_and(|goal| goal.state.is_terminal())
    });
    assert!(ended, "the goal ended");
    let status = fleet.goal(&id).expect("goal");
    assert_eq!(status.state, GoalState::Succeeded, "{status:?}");
    println!(
        "behind shelf A2: straight line 2.60 m, driven {travelled_m:.2} m round the row's end in \
         {:.1} s; closest rim to a shelf {:.3} m",
        fleet.now_s(),
        -deepest_m
    );
    assert!(travelled_m > 5.0, "it went round the row: {travelled_m:.2} m");
    assert!(deepest_m < 0.0, "its footprint never touched a shelf ({deepest_m:.3} m)");
    assert_eq!(fleet.contacts().len(), 0, "{:?}", fleet.contacts());
    Ok(())
}

#[test]
fn the_speed_limited_aisle_is_never_driven_faster_than_its_limit() -> anyhow::Result<()> {
    let site = load("warehouse.yaml")?;
    let zone = site.speed_zones().first().expect("a speed zone").clone();
    let limit = zone.max_speed_m_per_s;
    // Into the zone from the cross-aisle at full speed, along it, and out at its far end.
    let (from, to) = ([14.5, 4.8], [1.5, 4.8]);
    let mut config = VirtualFleetConfig::on_site(Arc::clone(&site), 1, 11)?;
    config.robots[0].start = drive::Pose2::new(from[0], from[1], 0.0);
    let mut fleet = VirtualFleet::new(config)?;
    let id = fleet.robot_ids()[0].clone();
    fleet.set_goal(&id, goal(to[0], to[1]))?;
    let (mut fastest_inside, mut fastest_outside): (f64, f64) = (0.0, 0.0);
    let mut loops_inside = 0;
    let ended = fleet.run_until(120.0, |fleet| {
        let truth = fleet.truth(&id);
        let speed = fleet.truth_speed_m_per_s(&id);
        if zone.area.polygon.contains([truth.x_m, truth.y_m]) {
            fastest_inside = fastest_inside.max(speed);
            loops_inside += 1;
        } else {
            fastest_outside = fastest_outside.max(speed);
        }
        fleet.goal(&id).is_some_and(|goal| goal.state.is_terminal())
    });
    assert!(ended);
    assert_eq!(fleet.goal(&id).map(|goal| goal.state), Some(GoalState::Succeeded));
    println!(
        "aisle {} (limit {limit} m/s): fastest inside {fastest_inside:.3} m/s over {loops_inside} \
         loops, fastest outside {fastest_outside:.3} m/s",
        zone.area.name
    );
    assert!(loops_inside > 100, "it drove through the zone");
    assert!(fastest_outside > 2.0 * limit, "outside the zone it drove faster ({fastest_outside})");
    assert!(fastest_inside <= limit, "inside the zone: {fastest_inside} m/s over {limit}");
    Ok(())
}

#[test]
fn every_example_site_runs() -> anyhow::Result<()> {
    for name in ["vex_field.yaml", "warehouse.yaml", "lab.yaml", "lab_map.yaml", "lab_on_map.yaml"]
    {
        let site = load(name)?;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut fleet = VirtualFleet::new(VirtualFleetConfig::on_site(Arc::clone(&site), 4, 5)?)?;
        let ids = fleet.robot_ids();
        let mut taken = Vec::new();
        for id in &ids {
            let [x_m, y_m] = free_point(&mut rng, &site, &taken);
            taken.push([x_m, y_m]);
            fleet.set_goal(id, goal(x_m, y_m))?;
        }
        let ended = fleet.run_until(150.0, |fleet| {
            ids.iter().all(|id| fleet.goal(id).is_some_and(|goal| goal.state.is_terminal()))
        });
        assert!(ended, "{name}: a goal is stuck");
        let succeeded = ids
            .iter()
            .filter(|id| fleet.goal(id).is_some_and(|goal| goal.state == GoalState::Succeeded))
            .count();
        println!("{name}: {succeeded}/4 random goals succeeded in {:.1} s", fleet.now_s());
        assert_eq!(
            succeeded,
            4,
            "{name}: {:?}",
            ids.iter().map(|id| fleet.goal(id)).collect::<Vec<_>>()
        );
        assert_eq!(fleet.contacts().len(), 0, "{name}: {:?}", fleet.contacts());
    }
    Ok(())
}
