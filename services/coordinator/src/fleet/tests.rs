use super::*;
use proto::{DriveGoal, EstopState, Frame, RobotState, RobotStatus, TeleopRequest, WatchdogState};

const LOOP_MS: u64 = 25;

fn id(name: &str) -> RobotId {
    RobotId::new(name).expect("valid id")
}

fn fleet() -> Fleet {
    Fleet::new(FleetConfig::new(std::sync::Arc::new(site::Site::vex_field()), "coord-test".into()))
}

pub(super) fn pose(robot: &str, x_m: f64, y_m: f64, heading_rad: f64) -> Pose {
    Pose {
        robot_id: id(robot),
        seq: 0,
        stamp_ms: 0,
        x_m,
        y_m,
        heading_rad,
        vx_m_per_s: 0.0,
        vy_m_per_s: 0.0,
        omega_rad_per_s: 0.0,
        vx_robot_m_per_s: 0.0,
        vy_robot_m_per_s: 0.0,
        slip_residual_m: 0.0,
        incarnation: 0,
    }
}

pub(super) fn goal(x_m: f64, y_m: f64, heading_rad: f64) -> DriveGoal {
    DriveGoal { x_m, y_m, heading_rad, tolerance_m: None, tolerance_rad: None, timeout_s: None }
}

fn states(effects: &[Effect]) -> Vec<(RobotId, RobotState)> {
    effects
        .iter()
        .filter_map(|e| match e {
            Effect::Broadcast(FleetEvent::RobotState { robot_id, state, .. }) => {
                Some((robot_id.clone(), *state))
            }
            _ => None,
        })
        .collect()
}

fn goal_states(effects: &[Effect]) -> Vec<GoalState> {
    effects
        .iter()
        .filter_map(|e| match e {
            Effect::Broadcast(FleetEvent::Goal { goal }) => Some(goal.state),
            _ => None,
        })
        .collect()
}

fn velocities(effects: &[Effect]) -> Vec<VelocityGoal> {
    effects
        .iter()
        .filter_map(|e| match e {
            Effect::SendVelocity(_, goal) => Some(goal.clone()),
            _ => None,
        })
        .collect()
}

/// A robot that joined at t = 0 and posed once.
fn joined(fleet: &mut Fleet, robot: &str) {
    fleet.on_alive(id(robot), true, 0);
    fleet.on_pose(pose(robot, 1.0, 1.0, 0.0), 0);
}

#[test]
fn presence_goes_online_stale_offline_and_back_and_never_vanishes() {
    let mut fleet = fleet();
    joined(&mut fleet, "r1");
    assert_eq!(fleet.robot(&id("r1")).map(|r| r.state), Some(RobotState::Online));
    // 3 loop periods without a pose: stale.
    assert!(states(&fleet.tick(75, 0.025)).is_empty());
    assert_eq!(states(&fleet.tick(100, 0.025)), vec![(id("r1"), RobotState::Stale)]);
    // 1 s without a pose: offline, and still listed.
    assert_eq!(states(&fleet.tick(1_001, 0.025)), vec![(id("r1"), RobotState::Offline)]);
    assert_eq!(fleet.robots().len(), 1);
    assert_eq!(fleet.robot(&id("r1")).and_then(|r| r.last_seen_ms), Some(0));
    // It returns.
    assert_eq!(
        states(&fleet.on_pose(pose("r1", 1.0, 1.0, 0.0), 1_100)),
        vec![(id("r1"), RobotState::Online)]
    );
    // Its token goes: stale at once, offline after the grace.
    assert_eq!(
        states(&fleet.on_alive(id("r1"), false, 1_110)),
        vec![(id("r1"), RobotState::Stale)]
    );
    assert!(states(&fleet.tick(1_360, 0.025)).is_empty(), "stale through the grace");
    assert_eq!(states(&fleet.tick(1_361, 0.025)), vec![(id("r1"), RobotState::Offline)]);
    // A pose that was still on its way does not bring it back; its token does.
    assert!(states(&fleet.on_pose(pose("r1", 1.0, 1.0, 0.0), 1_370)).is_empty());
    assert_eq!(
        states(&fleet.on_alive(id("r1"), true, 1_380)),
        vec![(id("r1"), RobotState::Online)]
    );
}

#[test]
fn a_token_that_comes_back_within_the_grace_keeps_the_goal() {
    let mut fleet = fleet();
    joined(&mut fleet, "r1");
    let (accepted, _) = fleet.set_goal(&id("r1"), goal(2.0, 2.0, 0.0), 0).expect("accepted");
    // The link flaps (a router restarting, a meshed router taking over).
    assert_eq!(states(&fleet.on_alive(id("r1"), false, 10)), vec![(id("r1"), RobotState::Stale)]);
    assert!(goal_states(&fleet.tick(100, 0.025)).is_empty(), "the goal waits out the grace");
    fleet.on_alive(id("r1"), true, 200);
    assert_eq!(
        states(&fleet.on_pose(pose("r1", 1.0, 1.0, 0.0), 210)),
        vec![(id("r1"), RobotState::Online)]
    );
    assert!(goal_states(&fleet.tick(600, 0.025)).is_empty());
    let status = fleet.goal(&id("r1")).expect("goal");
    assert_eq!((status.goal_id, status.state.is_terminal()), (accepted.goal_id, false));
}

#[test]
fn snapshots_are_sorted_by_id() {
    let mut fleet = fleet();
    for robot in ["r10", "r2", "a", "r1"] {
        joined(&mut fleet, robot);
    }
    let ids: Vec<String> =
        fleet.snapshot(0).robots.iter().map(|r| r.robot_id.to_string()).collect();
    assert_eq!(ids, ["a", "r1", "r2", "r10"], "natural order");
}

/// Moves the robot's pose by the commanded floor velocity each tick (a perfect robot).
fn drive_to_end(
    fleet: &mut Fleet,
    robot: &str,
    start: (f64, f64, f64),
    max_ticks: u64,
) -> Vec<GoalState> {
    let (mut x, mut y, mut heading) = start;
    let mut seen = Vec::new();
    let mut command = VelocityGoal { ..velocity_zero() };
    for tick in 1..=max_ticks {
        let now_ms = tick * LOOP_MS;
        x += command.vx_m_per_s * 0.025;
        y += command.vy_m_per_s * 0.025;
        heading += command.omega_rad_per_s * 0.025;
        fleet.on_pose(pose(robot, x, y, heading), now_ms);
        let effects = fleet.tick(now_ms, 0.025);
        seen.extend(goal_states(&effects));
        if let Some(last) = velocities(&effects).pop() {
            command = last;
        }
        if seen.last().is_some_and(GoalState::is_terminal) {
            break;
        }
    }
    seen
}

fn velocity_zero() -> VelocityGoal {
    VelocityGoal {
        frame: Frame::Floor,
        vx_m_per_s: 0.0,
        vy_m_per_s: 0.0,
        omega_rad_per_s: 0.0,
        ttl_ms: 150,
        seq: 0,
        sender: "x".into(),
        stamp_ms: None,
        epoch: None,
    }
}

#[test]
fn a_goal_goes_accepted_active_succeeded_with_rising_seq() {
    let mut fleet = fleet();
    joined(&mut fleet, "r1");
    let (status, effects) = fleet.set_goal(&id("r1"), goal(2.0, 1.5, 1.0), 0).expect("accepted");
    assert_eq!(status.state, GoalState::Accepted);
    assert_eq!(goal_states(&effects), vec![GoalState::Accepted, GoalState::Active]);
    let first = velocities(&effects);
    assert_eq!(first.len(), 1, "the first command goes out at once");
    assert!(first[0].vx_m_per_s > 0.0 && first[0].frame == Frame::Floor);
    assert_eq!(first[0].sender, "coord-test");
    let states = drive_to_end(&mut fleet, "r1", (1.0, 1.0, 0.0), 400);
    assert_eq!(states, vec![GoalState::Succeeded]);
    let end = fleet.goal(&id("r1")).expect("goal");
    assert_eq!(end.state, GoalState::Succeeded);
    assert!(end.distance_m.is_some_and(|d| d <= 0.015));
    assert_eq!(fleet.counters().goals_succeeded, 1);
}

#[test]
fn preempt_cancel_offline_and_estop_each_end_a_goal_once() {
    let mut fleet = fleet();
    joined(&mut fleet, "r1");
    let (first, _) = fleet.set_goal(&id("r1"), goal(2.0, 2.0, 0.0), 0).expect("accepted");
    let (second, effects) = fleet.set_goal(&id("r1"), goal(0.5, 0.5, 0.0), 10).expect("accepted");
    assert_eq!(
        goal_states(&effects),
        vec![GoalState::Preempted, GoalState::Accepted, GoalState::Active]
    );
    assert!(second.goal_id > first.goal_id);

    let (canceled, effects) = fleet.cancel_goal(&id("r1"), 20).expect("cancel");
    assert_eq!(canceled.state, GoalState::Canceled);
    let stop = velocities(&effects);
    assert_eq!(stop.len(), 1);
    assert_eq!((stop[0].vx_m_per_s, stop[0].vy_m_per_s, stop[0].omega_rad_per_s), (0.0, 0.0, 0.0));
    // Nothing more is sent for a canceled goal, and cancel again changes nothing.
    assert!(velocities(&fleet.tick(45, 0.025)).is_empty());
    let (again, effects) = fleet.cancel_goal(&id("r1"), 50).expect("cancel");
    assert_eq!(again.state, GoalState::Canceled);
    assert!(effects.is_empty());

    fleet.on_pose(pose("r1", 1.0, 1.0, 0.0), 60);
    fleet.set_goal(&id("r1"), goal(2.0, 2.0, 0.0), 60).expect("accepted");
    assert!(goal_states(&fleet.on_alive(id("r1"), false, 70)).is_empty(), "stale first");
    let effects = fleet.tick(70 + 251, 0.025);
    assert_eq!(goal_states(&effects), vec![GoalState::Aborted]);
    assert_eq!(fleet.goal(&id("r1")).expect("goal").reason.as_deref(), Some("robot went offline"));
    assert!(matches!(
        fleet.set_goal(&id("r1"), goal(1.0, 1.0, 0.0), 330),
        Err(FleetError::Unavailable { .. })
    ));

    fleet.on_alive(id("r1"), true, 340);
    fleet.on_pose(pose("r1", 1.0, 1.0, 0.0), 340);
    fleet.set_goal(&id("r1"), goal(2.0, 2.0, 0.0), 340).expect("accepted");
    let effects = fleet.set_estop(true, 400);
    assert!(effects.contains(&Effect::SendEstop(true)));
    assert_eq!(goal_states(&effects), vec![GoalState::Aborted]);
    assert_eq!(
        fleet.set_goal(&id("r1"), goal(1.0, 1.0, 0.0), 410).map(|_| ()),
        Err(FleetError::Estopped)
    );
    fleet.set_estop(false, 420);
    fleet.set_goal(&id("r1"), goal(1.0, 1.0, 0.0), 430).expect("goals work after release");
    let c = fleet.counters();
    assert_eq!(
        (c.goals_accepted, c.goals_preempted, c.goals_canceled, c.goals_aborted),
        (5, 1, 1, 2)
    );
}

#[test]
fn shutdown_aborts_every_goal_with_its_reason_and_stops_each_driven_robot_once() {
    let mut fleet = fleet();
    joined(&mut fleet, "r1");
    fleet.on_alive(id("r2"), true, 0);
    fleet.on_pose(pose("r2", 2.5, 2.5, 0.0), 0);
    joined(&mut fleet, "r3");
    fleet.set_goal(&id("r1"), goal(2.0, 1.0, 0.0), 0).expect("accepted");
    fleet.set_goal(&id("r2"), goal(3.0, 2.5, 0.0), 0).expect("accepted");
    let effects = fleet.shutdown(40);
    assert_eq!(goal_states(&effects), vec![GoalState::Aborted, GoalState::Aborted]);
    for robot in ["r1", "r2"] {
        let ended = fleet.goal(&id(robot)).expect("goal");
        assert_eq!(ended.reason.as_deref(), Some(SHUTDOWN_REASON), "{robot}");
    }
    let stops: Vec<&RobotId> = effects
        .iter()
        .filter_map(|effect| match effect {
            Effect::SendVelocity(robot_id, goal) if goal.vx_m_per_s == 0.0 => Some(robot_id),
            _ => None,
        })
        .collect();
    assert_eq!(stops, vec![&id("r1"), &id("r2")], "one stop each, none for idle r3");
    assert!(fleet.shutdown(50).is_empty(), "nothing is left to end");
}

#[test]
fn bad_goals_and_unknown_robots_are_refused() {
    let mut fleet = fleet();
    joined(&mut fleet, "r1");
    let cases = [
        goal(f64::NAN, 1.0, 0.0),
        goal(1.0, f64::INFINITY, 0.0),
        goal(-0.1, 1.0, 0.0),
        goal(1.0, 3.7, 0.0),
        DriveGoal { tolerance_m: Some(-1.0), ..goal(1.0, 1.0, 0.0) },
        DriveGoal { timeout_s: Some(0.0), ..goal(1.0, 1.0, 0.0) },
    ];
    for bad in cases {
        assert!(
            matches!(fleet.set_goal(&id("r1"), bad.clone(), 0), Err(FleetError::InvalidGoal(_))),
            "{bad:?}"
        );
    }
    assert!(fleet.goal(&id("r1")).is_err(), "nothing was accepted");
    assert!(matches!(
        fleet.set_goal(&id("ghost"), goal(1.0, 1.0, 0.0), 0),
        Err(FleetError::UnknownRobot(_))
    ));
    let teleop = TeleopRequest {
        frame: Frame::Robot,
        vx_m_per_s: f64::NAN,
        vy_m_per_s: 0.0,
        omega_rad_per_s: 0.0,
        ttl_ms: 100,
    };
    assert!(matches!(fleet.teleop(&id("r1"), teleop, 0), Err(FleetError::InvalidGoal(_))));
}

#[test]
fn status_and_truth_are_kept_for_the_view() {
    let mut fleet = fleet();
    joined(&mut fleet, "r1");
    fleet.on_truth(pose("r1", 1.01, 1.0, 0.0));
    let status = RobotStatus {
        robot_id: id("r1"),
        seq: 1,
        stamp_ms: 0,
        motor_powers: [0.0; 4],
        watchdog: WatchdogState::Idle,
        estop: EstopState::default(),
        slip_residual_m: 0.0,
        slip_detected: false,
        late_ticks: 0,
        rejected_goals: 0,
        applied_goals: 0,
        loops: 1,
        contacts: 0,
        last_reject_reason: None,
        config: proto::RobotConfig::default(),
        replay: false,
        incarnation: 0,
        coordinator_epoch: 0,
        stale_epoch_commands: 0,
        hardware_fault: None,
        hardware: None,
    };
    fleet.on_status(status, 5);
    let view = fleet.robot(&id("r1")).expect("listed");
    assert!(view.truth.is_some() && view.status.is_some());
    assert!(fleet.has_pending_poses());
    let batch = fleet.take_pose_batch();
    assert!(
        matches!(&batch, Some(FleetEvent::Poses { poses, truths }) if poses.len() == 1 && truths.len() == 1),
        "poses and truths go out in one batch: {batch:?}"
    );
    assert!(fleet.take_pose_batch().is_none(), "nothing new, nothing sent");
    // A robot's second pose before the batch went out sends the batch first: none is lost.
    assert!(fleet.on_pose(pose("r1", 1.0, 1.0, 0.0), 30).is_empty());
    let effects = fleet.on_pose(pose("r1", 1.1, 1.0, 0.0), 55);
    let flushed: Vec<f64> = effects
        .iter()
        .filter_map(|effect| match effect {
            Effect::Broadcast(FleetEvent::Poses { poses, .. }) => Some(poses[0].x_m),
            _ => None,
        })
        .collect();
    assert_eq!(flushed, vec![1.0], "the first pose went out before the second was batched");
    assert!(
        matches!(fleet.take_pose_batch(), Some(FleetEvent::Poses { poses, .. }) if poses[0].x_m == 1.1)
    );
    assert!(!fleet.has_pending_poses());
    // After a batch went out, each robot starts afresh; another robot's pose stays batched.
    assert!(fleet.on_pose(pose("r2", 2.0, 1.0, 0.0), 60).is_empty());
    assert!(fleet.on_pose(pose("r1", 1.2, 1.0, 0.0), 80).is_empty());
    let effects = fleet.on_pose(pose("r1", 1.3, 1.0, 0.0), 105);
    let flushed: Vec<Vec<f64>> = effects
        .iter()
        .filter_map(|effect| match effect {
            Effect::Broadcast(FleetEvent::Poses { poses, .. }) => {
                Some(poses.iter().map(|pose| pose.x_m).collect())
            }
            _ => None,
        })
        .collect();
    assert_eq!(flushed, vec![vec![2.0, 1.2]], "both robots' poses, in arrival order");
}

#[test]
fn poses_from_before_a_pose_reset_do_not_drive_a_parked_robot() {
    let mut fleet = fleet();
    joined(&mut fleet, "r1");
    fleet.set_goal(&id("r1"), goal(2.0, 2.0, 0.0), 0).expect("accepted");
    fleet.cancel_goal(&id("r1"), 10).expect("canceled");
    fleet.tick(25, 0.025); // at rest: parked at (1, 1)
    let reset = proto::PoseReset { x_m: 1.5, y_m: 1.0, heading_rad: 0.0 };
    fleet.reset_pose(&id("r1"), reset).expect("reset sent");
    // A pose published before the robot applied the reset, still in the old frame: the
    // spot (moved to 1.5, 1) looks 0.5 m away, yet the robot is not driven toward it.
    fleet.on_pose(pose("r1", 1.0, 1.0, 0.0), 30);
    let moving = |effects: &[Effect]| {
        velocities(effects).iter().any(|v| v.vx_m_per_s != 0.0 || v.vy_m_per_s != 0.0)
    };
    assert!(!moving(&fleet.tick(50, 0.025)), "driven by a pose from the old frame");
    // The reset shows in its poses: it is at its spot, and stays.
    fleet.on_pose(pose("r1", 1.5, 1.0, 0.0), 60);
    assert!(!moving(&fleet.tick(75, 0.025)));
    // Later it is pushed off its spot: it comes back, as a parked robot does.
    fleet.on_pose(pose("r1", 1.6, 1.0, 0.0), 90);
    assert!(moving(&fleet.tick(100, 0.025)), "back to its spot");
}

/// A 6 × 6 m site with a shelf row across its middle (open at both ends), a keepout zone and
/// a slow zone.
fn shelf_site() -> std::sync::Arc<site::Site> {
    let named = |name: &str, rect: [f64; 4]| site::Named {
        name: name.into(),
        polygon: site::Polygon::rectangle(rect[0], rect[1], rect[2], rect[3]).expect("rectangle"),
    };
    let slow =
        site::SpeedZone { area: named("slow", [0.0, 0.0, 6.0, 1.0]), max_speed_m_per_s: 0.2 };
    std::sync::Arc::new(
        site::Site::build(
            "shelves".into(),
            Some([6.0, 6.0]),
            None,
            vec![named("shelf", [1.0, 2.8, 5.0, 3.2])],
            vec![named("charger", [5.0, 5.0, 6.0, 6.0])],
            vec![slow],
        )
        .expect("site"),
    )
}

fn site_fleet() -> Fleet {
    Fleet::new(FleetConfig::new(shelf_site(), "coord-test".into()))
}

#[test]
fn a_goal_on_an_obstacle_or_a_keepout_zone_is_refused_naming_it() {
    let mut fleet = site_fleet();
    joined(&mut fleet, "r1");
    for (x_m, y_m, kind, name) in [
        (3.0, 3.0, "obstacle", "shelf"),
        (3.0, 2.7, "obstacle", "shelf"),
        (5.5, 5.5, "keepout", "charger"),
    ] {
        let error = fleet.set_goal(&id("r1"), goal(x_m, y_m, 0.0), 0).expect_err("refused");
        let FleetError::TargetBlocked(blocked) = &error else { panic!("{error:?}") };
        match (&blocked.by, kind) {
            (site::BlockedBy::Obstacle(n), "obstacle")
            | (site::BlockedBy::Keepout(n), "keepout") => {
                assert_eq!(n, name);
            }
            other => panic!("({x_m}, {y_m}): {other:?}"),
        }
        assert!(error.to_string().contains(name), "{error}");
    }
}

#[test]
fn a_goal_behind_the_shelf_gets_a_route_round_it_and_the_robot_heads_for_its_corner() {
    let mut fleet = site_fleet();
    fleet.on_alive(id("r1"), true, 0);
    fleet.on_pose(pose("r1", 3.0, 1.8, 0.0), 0);
    let (_, effects) = fleet.set_goal(&id("r1"), goal(3.0, 4.2, 0.0), 0).expect("accepted");
    let route = fleet.robot(&id("r1")).map(|view| view.route).unwrap_or_default();
    assert!(route.len() >= 2, "a route round the shelf: {route:?}");
    assert_eq!(route.last(), Some(&[3.0, 4.2]));
    let corner = route[0];
    assert!(corner[0] < 1.0 || corner[0] > 5.0, "round an end of the shelf: {corner:?}");
    assert!(
        effects.iter().any(
            |e| matches!(e, Effect::Broadcast(FleetEvent::Route { route, .. }) if !route.is_empty())
        ),
        "the route is told to clients"
    );
    // The first command heads for the corner, not straight through the shelf.
    let sent = velocities(&effects).pop().expect("a command");
    let toward = [corner[0] - 3.0, corner[1] - 1.8];
    let cos = (sent.vx_m_per_s * toward[0] + sent.vy_m_per_s * toward[1])
        / (sent.vx_m_per_s.hypot(sent.vy_m_per_s) * toward[0].hypot(toward[1]));
    assert!(cos > 0.95, "heads for the corner: {sent:?} vs {toward:?}");
}

#[test]
fn a_target_no_route_reaches_is_refused() {
    // A closed room: a ring of walls round the middle of the site.
    let named = |name: &str, rect: [f64; 4]| site::Named {
        name: name.into(),
        polygon: site::Polygon::rectangle(rect[0], rect[1], rect[2], rect[3]).expect("rectangle"),
    };
    let site = site::Site::build(
        "room".into(),
        Some([6.0, 6.0]),
        None,
        vec![
            named("south", [2.0, 2.0, 4.0, 2.1]),
            named("north", [2.0, 3.9, 4.0, 4.0]),
            named("west", [2.0, 2.0, 2.1, 4.0]),
            named("east", [3.9, 2.0, 4.0, 4.0]),
        ],
        vec![],
        vec![],
    )
    .expect("site");
    let mut fleet = Fleet::new(FleetConfig::new(std::sync::Arc::new(site), "coord-test".into()));
    joined(&mut fleet, "r1");
    let error = fleet.set_goal(&id("r1"), goal(3.0, 3.0, 0.0), 0).expect_err("no route");
    assert!(matches!(error, FleetError::NoRoute(_)), "{error:?}");
}

#[test]
fn a_speed_zone_caps_the_commanded_speed() {
    let mut fleet = site_fleet();
    fleet.on_alive(id("r1"), true, 0);
    fleet.on_pose(pose("r1", 0.5, 0.5, 0.0), 0);
    let (_, effects) = fleet.set_goal(&id("r1"), goal(5.5, 0.5, 0.0), 0).expect("accepted");
    let sent = velocities(&effects).pop().expect("a command");
    let speed = sent.vx_m_per_s.hypot(sent.vy_m_per_s);
    assert!(speed <= 0.2 + 1e-9, "{speed} m/s inside the 0.2 m/s zone");
    assert!(speed > 0.1, "{speed} m/s: it still drives");
}
