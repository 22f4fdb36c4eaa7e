//! Network-free multi-robot simulations: the coordinator's fleet core, the robots' loops and
//! the shared world stepped together in virtual time ([`VirtualFleet`]), seeded.
//!
//! Robots driven to crossing goals never touch (0 contacts), every goal ends (succeeded, or
//! aborted `blocked`, never stuck), symmetric swaps do not freeze, teleop cannot drive into
//! a robot, a fleet with a slower and a larger robot works, and with avoidance turned off
//! the same swaps collide, counted, which shows that the contact detector sees them.
//!
//! Parked robots make way for goal-driven ones, and move their spots off new targets; over
//! 100 rounds of random goals at least 99 % succeed, for each of three seeds (printed by the
//! test).

use std::f64::consts::PI;

use coordinator::avoidance::AvoidanceConfig;
use drive::Pose2;
use proto::{DriveGoal, Frame, GoalState, RobotConfig, RobotId, TeleopRequest};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_agent::WorldContact;
use sim_agent::world::Touched;
use tests::virtual_fleet::{VirtualFleet, VirtualFleetConfig, VirtualRobotSpec};

const FIELD_M: f64 = 3.66;
const CENTER_M: f64 = FIELD_M / 2.0;
/// Time given to parked robots that made way to come back to their spots, s.
const SETTLE_S: f64 = 3.0;

fn goal(x_m: f64, y_m: f64, heading_rad: f64) -> DriveGoal {
    DriveGoal { x_m, y_m, heading_rad, tolerance_m: None, tolerance_rad: None, timeout_s: None }
}

/// `n` robots evenly on a circle of `radius_m` around the field's centre, each facing a
/// direction of its own.
fn circle(n: usize, radius_m: f64, seed: u64) -> anyhow::Result<Vec<VirtualRobotSpec>> {
    (0..n)
        .map(|idx| {
            let angle = 2.0 * PI * idx as f64 / n as f64;
            let start = Pose2::new(
                CENTER_M + radius_m * angle.cos(),
                CENTER_M + radius_m * angle.sin(),
                0.7 * idx as f64,
            );
            VirtualRobotSpec::new(idx, start, seed)
        })
        .collect()
}

fn robot_contacts(contacts: &[WorldContact]) -> usize {
    contacts.iter().filter(|contact| matches!(contact.other, Touched::Body(_))).count()
}

/// What an antipodal swap did.
struct Swap {
    fleet: VirtualFleet,
    ended: bool,
    elapsed_s: f64,
}

/// Every robot of a circle drives to the point opposite it, keeping its heading.
fn antipodal_swap(n: usize, radius_m: f64, avoidance: AvoidanceConfig) -> anyhow::Result<Swap> {
    let mut config = VirtualFleetConfig::with_robots(circle(n, radius_m, n as u64)?);
    config.avoidance = avoidance;
    let mut fleet = VirtualFleet::new(config)?;
    for id in fleet.robot_ids() {
        let start = fleet.truth(&id);
        let target =
            goal(2.0 * CENTER_M - start.x_m, 2.0 * CENTER_M - start.y_m, start.heading_rad);
        fleet.set_goal(&id, target)?;
    }
    let ids = fleet.robot_ids();
    let started_s = fleet.now_s();
    let ended = fleet.run_until(90.0, |fleet| {
        ids.iter().all(|id| fleet.goal(id).is_some_and(|goal| goal.state.is_terminal()))
    });
    let elapsed_s = fleet.now_s() - started_s;
    // Robots that arrived early made way for the last ones: they come back to their spots.
    fleet.run_until(SETTLE_S, |_| false);
    Ok(Swap { fleet, ended, elapsed_s })
}

#[test]
fn antipodal_swaps_of_2_4_8_and_16_robots_end_without_a_contact() -> anyhow::Result<()> {
    // (robots, circle radius, how many must succeed)
    for (n, radius_m, must_succeed) in [(2, 1.2, 2), (4, 1.3, 4), (8, 1.4, 8), (16, 1.45, 16)] {
        let swap = antipodal_swap(n, radius_m, AvoidanceConfig::default())?;
        let fleet = &swap.fleet;
        assert!(swap.ended, "{n} robots: not every goal ended within 90 s");
        let mut succeeded = 0;
        for id in fleet.robot_ids() {
            let goal = fleet.goal(&id).expect("goal");
            match (goal.state, goal.reason.as_deref()) {
                (GoalState::Succeeded, _) => {
                    succeeded += 1;
                    let truth = fleet.truth(&id);
                    let error_m = (truth.x_m - goal.goal.x_m).hypot(truth.y_m - goal.goal.y_m);
                    assert!(
                        error_m < 0.04,
                        "{n} robots, {id}: truth {error_m:.3} m from its target"
                    );
                }
                (GoalState::Aborted, Some("blocked")) => {}
                other => panic!("{n} robots, {id}: ended {other:?}"),
            }
        }
        assert_eq!(fleet.contacts().len(), 0, "{n} robots: {:?}", fleet.contacts());
        println!(
            "{n:2} robots: {succeeded}/{n} swapped in {:.1} s, the rest blocked; closest rims {:.3} m",
            swap.elapsed_s,
            fleet.min_gap_m()
        );
        assert!(fleet.min_gap_m() > 0.0);
        assert!(succeeded >= must_succeed, "{n} robots: only {succeeded} succeeded");
    }
    Ok(())
}

#[test]
fn without_avoidance_the_same_swaps_collide_and_every_contact_is_counted() -> anyhow::Result<()> {
    let off = AvoidanceConfig { enabled: false, ..AvoidanceConfig::default() };
    for (n, radius_m) in [(2, 1.2), (4, 1.3)] {
        let swap = antipodal_swap(n, radius_m, off)?;
        let fleet = &swap.fleet;
        let touches = robot_contacts(fleet.contacts());
        assert!(touches > 0, "{n} robots drove through the centre without a contact");
        // The coordinator heard of each from both robots of the pair.
        let counters = fleet.fleet().counters();
        assert_eq!(counters.contacts_robot, 2 * touches as u64, "{n} robots");
        let per_robot: u64 = fleet.fleet().robots().iter().map(|view| view.contacts).sum();
        assert_eq!(
            per_robot,
            counters.contacts_robot + counters.contacts_wall + counters.contacts_obstacle
        );
        assert!(fleet.world().max_overlap_m() < 0.003, "{}", fleet.world().max_overlap_m());
        println!("{n} robots without avoidance: {touches} robot-robot contacts");
    }
    Ok(())
}

/// A random target for robot `idx` that keeps its footprint (and the avoidance margin) off
/// the wall and away from the other targets of the round.
fn random_target(rng: &mut ChaCha8Rng, taken: &[(f64, f64)]) -> (f64, f64) {
    let inset = 0.23 + 0.06;
    loop {
        let candidate =
            (rng.random_range(inset..FIELD_M - inset), rng.random_range(inset..FIELD_M - inset));
        if taken.iter().all(|(x, y)| (x - candidate.0).hypot(y - candidate.1) >= 0.6) {
            return candidate;
        }
    }
}

/// Seeds of the random-goal rounds; `FLEET_AVOIDANCE_SEEDS=1,2,3` runs others.
const RANDOM_GOAL_SEEDS: [u64; 3] = [1611, 3, 42];

#[test]
fn sixteen_robots_through_a_hundred_rounds_of_random_goals_never_touch() -> anyhow::Result<()> {
    let seeds: Vec<u64> = match std::env::var("FLEET_AVOIDANCE_SEEDS") {
        Ok(list) => list.split(',').map(|seed| seed.trim().parse()).collect::<Result<_, _>>()?,
        Err(_) => RANDOM_GOAL_SEEDS.to_vec(),
    };
    // One thread per seed: each run is independent and deterministic.
    std::thread::scope(|scope| {
        let runs: Vec<_> =
            seeds.iter().map(|seed| scope.spawn(move || random_goal_rounds(*seed))).collect();
        runs.into_iter().try_for_each(|run| run.join().expect("a seed's run panicked"))
    })
}

/// 100 rounds of random goals for 16 robots: 0 contacts, no goal stuck, at least 99 %
/// succeed, the rest end `blocked` (or, at most 1 %, `timeout`).
fn random_goal_rounds(seed: u64) -> anyhow::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::grid(16, seed)?)?;
    let ids = fleet.robot_ids();
    let (mut succeeded, mut blocked, mut timed_out, mut total) = (0, 0, 0, 0);
    for round in 0..100 {
        let mut taken = Vec::new();
        for id in &ids {
            let (x_m, y_m) = random_target(&mut rng, &taken);
            taken.push((x_m, y_m));
            fleet.set_goal(id, goal(x_m, y_m, rng.random_range(-PI..PI)))?;
        }
        let ended = fleet.run_until(45.0, |fleet| {
            ids.iter().all(|id| fleet.goal(id).is_some_and(|goal| goal.state.is_terminal()))
        });
        assert!(ended, "seed {seed}, round {round}: a goal is stuck");
        for id in &ids {
            let status = fleet.goal(id).expect("goal");
            total += 1;
            match (status.state, status.reason.as_deref()) {
                (GoalState::Succeeded, _) => succeeded += 1,
                (GoalState::Aborted, Some("blocked")) => blocked += 1,
                // Slow progress through a crowd (never 8 s without 5 cm): it ends, not stuck.
                (GoalState::Aborted, Some("timeout")) => timed_out += 1,
                other => panic!("seed {seed}, round {round}, {id}: ended {other:?}"),
            }
        }
        assert_eq!(fleet.contacts().len(), 0, "seed {seed}, round {round}: {:?}", fleet.contacts());
    }
    let share = f64::from(succeeded) / f64::from(total);
    println!(
        "seed {seed}: 16 robots, 100 rounds: {succeeded}/{total} succeeded ({:.1} %), \
         {blocked} blocked, {timed_out} timed out, closest rims {:.3} m",
        100.0 * share,
        fleet.min_gap_m()
    );
    assert!(share >= 0.99, "seed {seed}: only {:.1} % succeeded", 100.0 * share);
    assert!(timed_out * 100 <= total, "seed {seed}: {timed_out} of {total} goals timed out");
    Ok(())
}

#[test]
fn teleop_straight_at_a_robot_that_stays_put_stops_short_of_it() -> anyhow::Result<()> {
    let robots = vec![
        VirtualRobotSpec::new(0, Pose2::new(1.0, CENTER_M, 0.0), 7)?,
        VirtualRobotSpec::new(1, Pose2::new(2.2, CENTER_M, 0.0), 7)?,
    ];
    // r1 stays where it is (idle robots stay: it does not make way), so the teleoperated
    // robot's guard alone keeps them apart.
    let config =
        VirtualFleetConfig { park_idle_robots: false, ..VirtualFleetConfig::with_robots(robots) };
    let mut fleet = VirtualFleet::new(config)?;
    let driver = RobotId::new("r0")?;
    // An operator holding the stick: a request every 100 ms, each good for 300 ms, straight
    // at r1 (the robot's +X is the floor's +X at heading 0).
    let request = TeleopRequest {
        frame: Frame::Robot,
        vx_m_per_s: 0.6,
        vy_m_per_s: 0.0,
        omega_rad_per_s: 0.0,
        ttl_ms: 300,
    };
    let mut limited = 0;
    for _ in 0..50 {
        let reply = fleet.teleop(&driver, request)?;
        limited += usize::from(reply.limited);
        fleet.run_until(0.1, |_| false);
    }
    let gap_m = fleet.truth(&RobotId::new("r1")?).x_m - fleet.truth(&driver).x_m - 0.46;
    println!("teleop: stopped {gap_m:.3} m short, {limited} of 50 requests limited");
    assert_eq!(fleet.contacts().len(), 0, "{:?}", fleet.contacts());
    assert!(gap_m > 0.0 && gap_m < 0.3, "it drove up to the other robot: gap {gap_m:.3} m");
    assert!(limited > 0, "the replies say the command was limited");
    // The robot standing there was never pushed.
    assert!((fleet.truth(&RobotId::new("r1")?).x_m - 2.2).abs() < 1e-6);
    Ok(())
}

#[test]
fn a_slower_and_a_larger_robot_swap_with_the_rest() -> anyhow::Result<()> {
    let mut robots = circle(6, 1.35, 42)?;
    robots[0].robot = RobotConfig { max_speed_m_per_s: Some(0.3), ..RobotConfig::default() };
    robots[1].robot = RobotConfig { footprint_radius_m: 0.32, ..RobotConfig::default() };
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::with_robots(robots))?;
    let ids = fleet.robot_ids();
    for id in &ids {
        let start = fleet.truth(id);
        fleet.set_goal(id, goal(2.0 * CENTER_M - start.x_m, 2.0 * CENTER_M - start.y_m, 0.0))?;
    }
    let ended = fleet.run_until(90.0, |fleet| {
        ids.iter().all(|id| fleet.goal(id).is_some_and(|goal| goal.state.is_terminal()))
    });
    assert!(ended);
    for id in &ids {
        assert_eq!(fleet.goal(id).map(|goal| goal.state), Some(GoalState::Succeeded), "{id}");
        // Each robot accepted every command: the coordinator kept to its own limits.
        assert_eq!(fleet.core(id).counters().rejected_goals, 0, "{id}");
    }
    let views = fleet.fleet().robots();
    assert_eq!(views[1].footprint_radius_m, 0.32, "the larger footprint came from its status");
    assert_eq!(fleet.contacts().len(), 0, "{:?}", fleet.contacts());
    println!("mixed fleet: closest rims {:.3} m", fleet.min_gap_m());
    Ok(())
}

/// A goal onto an idle robot the coordinator never drove: the robot parks where it stands, so
/// it makes room and the goal succeeds; with idle robots staying put, the goal is refused at
/// once, naming the robot (it used to be accepted and end `blocked` after 8 s).
#[test]
fn a_target_on_an_idle_robot_is_cleared_or_else_refused_at_once() -> anyhow::Result<()> {
    for park_idle_robots in [true, false] {
        let robots = vec![
            VirtualRobotSpec::new(0, Pose2::new(1.0, CENTER_M, 0.0), 3)?,
            VirtualRobotSpec::new(1, Pose2::new(2.5, CENTER_M, 0.0), 3)?,
        ];
        let config =
            VirtualFleetConfig { park_idle_robots, ..VirtualFleetConfig::with_robots(robots) };
        let mut fleet = VirtualFleet::new(config)?;
        let r0 = RobotId::new("r0")?;
        match fleet.set_goal(&r0, goal(2.5, CENTER_M, 0.0)) {
            Ok(_) => assert!(park_idle_robots, "accepted onto a robot that stays put"),
            Err(coordinator::fleet::FleetError::TargetOccupied { other, .. }) => {
                assert!(!park_idle_robots, "refused though r1 makes room");
                assert_eq!(other.as_str(), "r1");
                continue;
            }
            Err(error) => anyhow::bail!("{error}"),
        }
        let ended =
            fleet.run_until(30.0, |fleet| fleet.goal(&r0).is_some_and(|g| g.state.is_terminal()));
        assert!(ended);
        let status = fleet.goal(&r0).expect("goal");
        assert_eq!(status.state, GoalState::Succeeded, "{:?}", status.reason);
        let r1 = fleet.truth(&RobotId::new("r1")?);
        let apart_m = (r1.x_m - 2.5).hypot(r1.y_m - CENTER_M);
        println!("a goal onto an idle robot: {:?}; it made room, {apart_m:.3} m off", status.state);
        assert!(apart_m >= 0.51, "r1 stays {apart_m:.3} m from the target");
        assert_eq!(fleet.contacts().len(), 0, "{:?}", fleet.contacts());
    }
    Ok(())
}

#[test]
fn a_parked_robot_makes_way_and_comes_back_to_its_spot() -> anyhow::Result<()> {
    let robots = vec![
        VirtualRobotSpec::new(0, Pose2::new(1.5, 1.2, 0.0), 5)?,
        VirtualRobotSpec::new(1, Pose2::new(0.5, CENTER_M, 0.0), 5)?,
    ];
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::with_robots(robots))?;
    let (r0, r1) = (RobotId::new("r0")?, RobotId::new("r1")?);
    // r0 is driven to the centre and parks there.
    fleet.set_goal(&r0, goal(CENTER_M, CENTER_M, 0.0))?;
    let ended =
        fleet.run_until(20.0, |fleet| fleet.goal(&r0).is_some_and(|g| g.state.is_terminal()));
    assert!(ended);
    assert_eq!(fleet.goal(&r0).map(|g| g.state), Some(GoalState::Succeeded));
    let spot = fleet.truth(&r0);
    // r1 crosses the field straight through r0's spot.
    fleet.set_goal(&r1, goal(FIELD_M - 0.5, CENTER_M, 0.0))?;
    let (mut farthest_m, mut pushed_along_m): (f64, f64) = (0.0, 0.0);
    let ended = fleet.run_until(30.0, |fleet| {
        let now = fleet.truth(&r0);
        farthest_m = farthest_m.max((now.x_m - spot.x_m).hypot(now.y_m - spot.y_m));
        pushed_along_m = pushed_along_m.max((now.x_m - spot.x_m).abs());
        fleet.goal(&r1).is_some_and(|g| g.state.is_terminal())
    });
    assert!(ended);
    assert_eq!(fleet.goal(&r1).map(|g| g.state), Some(GoalState::Succeeded));
    fleet.run_until(SETTLE_S, |_| false);
    let back = fleet.truth(&r0);
    let off_m = (back.x_m - spot.x_m).hypot(back.y_m - spot.y_m);
    println!(
        "make way: r0 moved up to {farthest_m:.3} m aside ({pushed_along_m:.3} m along r1's \
         line) and came back to {off_m:.3} m"
    );
    assert!(farthest_m > 0.05, "r0 did not make way ({farthest_m:.3} m)");
    // It steps out of r1's lane; it is not pushed along ahead of r1.
    assert!(pushed_along_m < 0.5 * farthest_m, "r0 was pushed {pushed_along_m:.3} m along");
    assert!(off_m < 0.02, "r0 did not come back to its spot: {off_m:.3} m off");
    assert_eq!(fleet.contacts().len(), 0, "{:?}", fleet.contacts());
    Ok(())
}

#[test]
fn a_robot_that_made_way_parks_beside_its_spot_when_another_robot_stopped_on_it()
-> anyhow::Result<()> {
    let robots = vec![
        VirtualRobotSpec::new(0, Pose2::new(0.5, CENTER_M, 0.0), 9)?,
        VirtualRobotSpec::new(1, Pose2::new(1.5, 1.2, 0.0), 9)?,
    ];
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::with_robots(robots))?;
    let (r0, r1) = (RobotId::new("r0")?, RobotId::new("r1")?);
    // r1 parks at the centre; r0 is sent across the field through that spot.
    fleet.set_goal(&r1, goal(CENTER_M, CENTER_M, 0.0))?;
    let ended =
        fleet.run_until(20.0, |fleet| fleet.goal(&r1).is_some_and(|g| g.state.is_terminal()));
    assert!(ended && fleet.goal(&r1).is_some_and(|g| g.state == GoalState::Succeeded));
    let spot = fleet.truth(&r1);
    fleet.set_goal(&r0, goal(FIELD_M - 0.5, CENTER_M, 0.0))?;
    // r1 makes way; r0's goal is canceled as r0 crosses the spot (within 0.1 m), so r0 stops
    // on it.
    let mut closest_m = f64::INFINITY;
    let over = fleet.run_until(20.0, |fleet| {
        let now = fleet.truth(&r0);
        closest_m = closest_m.min((now.x_m - spot.x_m).hypot(now.y_m - spot.y_m));
        closest_m < 0.1
    });
    assert!(
        over,
        "r0 never crossed r1's spot: {closest_m:.3} m at the closest, {:?}",
        fleet.goal(&r0)
    );
    fleet.cancel_goal(&r0)?;
    fleet.run_until(10.0, |_| false);
    // Both come to rest apart: r1 parks beside its old spot rather than pushing r0 off it
    // for ever.
    let (a, b) = (fleet.truth(&r0), fleet.truth(&r1));
    let gap_m = (a.x_m - b.x_m).hypot(a.y_m - b.y_m) - 2.0 * 0.23;
    let speeds = (fleet.truth_speed_m_per_s(&r0), fleet.truth_speed_m_per_s(&r1));
    let last_sent = fleet.last_sent(&r1).map_or(0, |(loop_index, _)| *loop_index);
    println!(
        "spot taken: r0 rests {:.3} m from r1's old spot, r1 {:.3} m from it, rims {gap_m:.3} m \
         apart; speeds {speeds:?}; r1 last commanded {} loops ago",
        (a.x_m - spot.x_m).hypot(a.y_m - spot.y_m),
        (b.x_m - spot.x_m).hypot(b.y_m - spot.y_m),
        fleet.loops() - last_sent
    );
    assert!(speeds.0 < 0.01 && speeds.1 < 0.01, "still moving: {speeds:?}");
    assert!(fleet.loops() - last_sent > 80, "r1 is still being commanded");
    assert!(gap_m > 0.0, "rims {gap_m:.3} m apart");
    assert_eq!(fleet.contacts().len(), 0, "{:?}", fleet.contacts());
    Ok(())
}

#[test]
fn a_pose_reset_moves_a_parked_robots_spot_with_it() -> anyhow::Result<()> {
    // The dashboard's "set pose" on a robot parked by its last goal: the reset shifts and
    // turns its odometry frame, and the robot must stay where it stands (its spot moves with
    // the frame), not drive back to where the old estimate put the spot.
    pose_reset_while_parked("goal succeeded", |fleet, r0| {
        fleet.set_goal(r0, goal(1.4, 1.2, 0.3))?;
        let ended =
            fleet.run_until(20.0, |fleet| fleet.goal(r0).is_some_and(|g| g.state.is_terminal()));
        anyhow::ensure!(ended && fleet.goal(r0).map(|g| g.state) == Some(GoalState::Succeeded));
        Ok(())
    })?;
    // As the dashboard's test does it: a mission canceled on the way, the robot at rest
    // where it braked, then a reset to an absolute heading.
    pose_reset_while_parked("mission canceled", |fleet, r0| {
        let request = proto::MissionRequest {
            waypoints: vec![proto::Waypoint::at(2.0, 1.0), proto::Waypoint::at(2.0, 2.5)],
            repeat: proto::Repeat::Count(1),
            priority: 0,
        };
        let mission = fleet.start_mission(r0, request).map_err(|e| anyhow::anyhow!("{e}"))?;
        fleet.run_until(2.5, |_| false);
        fleet
            .with_fleet(|fleet, now_ms| fleet.cancel_mission(mission.mission_id, now_ms))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(())
    })
}

/// Parks `r0` with `park`, lets it come to rest, resets its pose 0.3 m and 0.2 m off its
/// estimate at a heading of 30°, and checks that it stays where it stands.
fn pose_reset_while_parked(
    case: &str,
    park: impl FnOnce(&mut VirtualFleet, &RobotId) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let robots = vec![VirtualRobotSpec::new(0, Pose2::new(1.0, 1.0, 0.0), 11)?];
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::with_robots(robots))?;
    let r0 = RobotId::new("r0")?;
    park(&mut fleet, &r0)?;
    fleet.run_until(2.0, |_| false);
    let before = fleet.truth(&r0);
    let odometry = fleet.core(&r0).pose();
    let reset = proto::PoseReset {
        x_m: odometry.x_m + 0.3,
        y_m: odometry.y_m + 0.2,
        heading_rad: 30f64.to_radians(),
    };
    fleet
        .with_fleet(|fleet, _| fleet.reset_pose(&r0, reset))
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut farthest_m: f64 = 0.0;
    fleet.run_until(SETTLE_S, |fleet| {
        let now = fleet.truth(&r0);
        farthest_m = farthest_m.max((now.x_m - before.x_m).hypot(now.y_m - before.y_m));
        false
    });
    let odometry = fleet.core(&r0).pose();
    let off_m = (odometry.x_m - reset.x_m).hypot(odometry.y_m - reset.y_m);
    println!(
        "pose reset while parked ({case}): moved {farthest_m:.4} m; odometry {off_m:.4} m off \
         the reset"
    );
    anyhow::ensure!(farthest_m < 0.001, "{case}: r0 drove {farthest_m:.4} m after its reset");
    anyhow::ensure!(off_m < 0.001, "{case}: r0's odometry is {off_m:.4} m off the reset pose");
    Ok(())
}

#[test]
fn with_idle_robots_staying_a_row_of_them_is_gone_round_and_none_of_them_moves()
-> anyhow::Result<()> {
    // Five robots the coordinator never drove stand across most of the field, open at the top.
    let mut robots: Vec<_> = (0..5)
        .map(|k| VirtualRobotSpec::new(k, Pose2::new(CENTER_M, 0.35 + 0.55 * k as f64, 0.0), 9))
        .collect::<anyhow::Result<_>>()?;
    robots.push(VirtualRobotSpec::new(5, Pose2::new(0.6, 1.2, 0.0), 9)?);
    // With idle parking off (`--idle-robots-stay`): they are obstacles, never moved.
    let config =
        VirtualFleetConfig { park_idle_robots: false, ..VirtualFleetConfig::with_robots(robots) };
    let mut fleet = VirtualFleet::new(config)?;
    let row: Vec<(RobotId, Pose2)> = (0..5)
        .map(|k| {
            let id = RobotId::new(format!("r{k}"))?;
            let start = fleet.truth(&id);
            Ok((id, start))
        })
        .collect::<anyhow::Result<_>>()?;
    let driver = RobotId::new("r5")?;
    fleet.set_goal(&driver, goal(3.0, 1.2, 0.0))?;
    let ended =
        fleet.run_until(40.0, |fleet| fleet.goal(&driver).is_some_and(|g| g.state.is_terminal()));
    assert!(ended);
    let status = fleet.goal(&driver).expect("goal");
    assert_eq!(status.state, GoalState::Succeeded, "{:?}", status.reason);
    for (id, start) in &row {
        let now = fleet.truth(id);
        assert!((now.x_m - start.x_m).hypot(now.y_m - start.y_m) < 1e-3, "{id} was moved");
    }
    assert_eq!(fleet.contacts().len(), 0, "{:?}", fleet.contacts());
    Ok(())
}

/// Drives `r1` to `spot` (it parks there), then gives `r0` the target `target`, whose
/// footprint overlaps `r1`'s spot: `r1` moves its spot off the target, and `r0` gets there.
fn parked_robot_clears_a_target(spot: (f64, f64), target: (f64, f64)) -> anyhow::Result<()> {
    let robots = vec![
        VirtualRobotSpec::new(0, Pose2::new(0.8, CENTER_M, 0.0), 3)?,
        VirtualRobotSpec::new(1, Pose2::new(2.0, 1.0, 0.0), 3)?,
    ];
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::with_robots(robots))?;
    let (r0, r1) = (RobotId::new("r0")?, RobotId::new("r1")?);
    fleet.set_goal(&r1, goal(spot.0, spot.1, 0.0))?;
    fleet.run_until(20.0, |fleet| fleet.goal(&r1).is_some_and(|g| g.state.is_terminal()));
    assert_eq!(fleet.goal(&r1).map(|g| g.state), Some(GoalState::Succeeded));
    fleet.set_goal(&r0, goal(target.0, target.1, 0.0))?;
    let ended =
        fleet.run_until(30.0, |fleet| fleet.goal(&r0).is_some_and(|g| g.state.is_terminal()));
    assert!(ended);
    let status = fleet.goal(&r0).expect("goal");
    fleet.run_until(SETTLE_S, |_| false);
    let parked = fleet.truth(&r1);
    let apart_m = (parked.x_m - target.0).hypot(parked.y_m - target.1);
    let moved_m = (parked.x_m - spot.0).hypot(parked.y_m - spot.1);
    println!(
        "target {target:?} next to a parked robot at {spot:?}: {:?}; the parked robot moved \
         {moved_m:.3} m, to {apart_m:.3} m from the target",
        status.state
    );
    assert_eq!(status.state, GoalState::Succeeded, "{:?}", status.reason);
    // Clear of the target (two footprints and both margins), and not sent far.
    assert!(apart_m >= 0.51, "the parked robot stays {apart_m:.3} m from the target");
    assert!(moved_m < 0.6, "the parked robot was sent {moved_m:.3} m away");
    assert_eq!(fleet.contacts().len(), 0, "{:?}", fleet.contacts());
    Ok(())
}

#[test]
fn a_parked_robot_on_a_new_target_moves_its_spot_off_it() -> anyhow::Result<()> {
    // In the open: straight away from the target.
    parked_robot_clears_a_target((2.0, CENTER_M), (1.7, CENTER_M))?;
    // In a corner, where straight away is the wall: round the target instead.
    parked_robot_clears_a_target((FIELD_M - 0.3, FIELD_M - 0.3), (FIELD_M - 0.3, FIELD_M - 0.6))
}

/// `fleet demo --robots 60`: the robots start spread out (a cell of at least 1.2 m each, a
/// 9.6 m field) and idle robots make way, so random goals across the field mostly succeed.
/// Before, the demo packed them 14 cm apart rim to rim on a 5 m field, robots never driven
/// never moved, and of 20 random goals 14 were accepted and all 14 ended `blocked`.
#[test]
fn random_goals_on_the_sixty_robot_demo_field_mostly_succeed() -> anyhow::Result<()> {
    let mut accepted_total = 0;
    let mut succeeded_total = 0;
    let mut asked_total = 0;
    for seed in [7_u64, 60] {
        let config = VirtualFleetConfig::spread(60, seed)?;
        let side_m = config.site.width_m();
        let mut fleet = VirtualFleet::new(config)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let ids = fleet.robot_ids();
        let mut driven = Vec::new();
        // 20 goals at once, to 20 different robots, anywhere on the field (clear of the wall).
        while driven.len() < 20 {
            let id = ids[rng.random_range(0..ids.len())].clone();
            if driven.contains(&id) {
                continue;
            }
            let inset_m = 0.26;
            let target = goal(
                rng.random_range(inset_m..side_m - inset_m),
                rng.random_range(inset_m..side_m - inset_m),
                rng.random_range(-PI..PI),
            );
            asked_total += 1;
            match fleet.set_goal(&id, target) {
                Ok(_) => driven.push(id),
                // Two of the random targets overlap: another is drawn.
                Err(coordinator::fleet::FleetError::TargetConflict { .. }) => {}
                Err(error) => anyhow::bail!("{id}: {error}"),
            }
        }
        let all_ended = fleet.run_until(60.0, |fleet| {
            driven.iter().all(|id| fleet.goal(id).is_some_and(|goal| goal.state.is_terminal()))
        });
        anyhow::ensure!(all_ended, "seed {seed}: not every goal ended within 60 s");
        let succeeded = driven
            .iter()
            .filter(|id| fleet.goal(id).is_some_and(|goal| goal.state == GoalState::Succeeded))
            .count();
        let failed: Vec<String> = driven
            .iter()
            .filter_map(|id| {
                let goal = fleet.goal(id)?;
                (goal.state != GoalState::Succeeded)
                    .then(|| format!("{id}: {:?} {:?}", goal.state, goal.reason))
            })
            .collect();
        println!(
            "60-robot demo field ({side_m:.1} m), seed {seed}: {succeeded}/20 random goals \
             succeeded in {:.1} s, closest rims {:.3} m; {failed:?}",
            fleet.now_s(),
            fleet.min_gap_m()
        );
        anyhow::ensure!(fleet.contacts().is_empty(), "seed {seed}: {:?}", fleet.contacts());
        accepted_total += driven.len();
        succeeded_total += succeeded;
    }
    println!("{succeeded_total}/{accepted_total} succeeded ({asked_total} asked)");
    anyhow::ensure!(
        succeeded_total * 10 >= accepted_total * 9,
        "only {succeeded_total} of {accepted_total} random goals succeeded"
    );
    Ok(())
}
