//! The robot service end to end over real zenoh on loopback: one simulated robot (or a few)
//! running `robot::run`, observed only through what it publishes.
//!
//! Every test has its own router on a free port, so they run concurrently; every wait has a
//! timeout. Each assertion is chosen to fail if the feature it names broke (see the comment
//! on each test).

use std::f64::consts::FRAC_PI_2;
use std::time::{Duration, Instant};

use drive::Pose2;
use proto::{
    Pose, RobotConfig, RobotId, RobotStatus, RobotTopic, VelocityGoal, WatchdogState,
    parse_robot_key, robot_key, robot_wildcard,
};
use tests::{
    EstopTarget, GOAL_PERIOD, GoalStream, RobotSession, SimRobotOptions, TestNet, Watch,
    floor_goal, live_tokens, motors_off, robot_goal, send_estop, send_raw, spawn_sim_robot,
    spawn_sim_robot_with, speed_m_per_s, wait_for_subscribers, wait_until,
};
use zenoh::query::ConsolidationMode;
use zenoh::sample::SampleKind;

/// Generous bound for "this should happen within a few loops" waits.
const SHORT: Duration = Duration::from_secs(2);
/// Bound for "the robot should be moving by now" waits (ramp + motor lag ≈ 0.15 s).
const MOVING: Duration = Duration::from_secs(3);
/// A robot counts as moving above this floor-frame speed, m/s (goals ask for 0.3).
const MOVING_M_PER_S: f64 = 0.2;
/// A robot counts as stopped below this floor-frame speed, m/s.
const STOPPED_M_PER_S: f64 = 0.005;

fn id(name: &str) -> RobotId {
    RobotId::new(name).expect("valid robot id")
}

fn distance_m(a: &Pose, b: &Pose) -> f64 {
    (a.x_m - b.x_m).hypot(a.y_m - b.y_m)
}

/// Pose and ground truth are published every 25 ms loop: 40 Hz ± 5 %, counted over 2 s of
/// steady state, with `seq` rising by one per loop. Fails if the loop period, the pacing or
/// the per-loop publication breaks.
#[tokio::test(flavor = "multi_thread")]
async fn pose_and_truth_are_published_at_40_hz() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let robot =
        spawn_sim_robot(&net, "r1", Pose2::new(1.0, 1.0, 0.0), RobotConfig::default()).await?;
    let client = net.client().await?;
    let poses = Watch::<Pose>::subscribe(&client, robot.key(RobotTopic::Pose)).await?;
    let truths = Watch::<Pose>::subscribe(&client, robot.key(RobotTopic::Truth)).await?;
    wait_until(SHORT, "the first poses arrive", || poses.count() > 0 && truths.count() > 0).await?;
    tokio::time::sleep(Duration::from_millis(500)).await; // warm-up

    let window = Duration::from_secs(2);
    let (started, poses_0, truths_0) = (Instant::now(), poses.count(), truths.count());
    let seq_0 = poses.latest().map(|pose| pose.seq);
    tokio::time::sleep(window).await;
    let elapsed_s = started.elapsed().as_secs_f64();
    let pose_hz = (poses.count() - poses_0) as f64 / elapsed_s;
    let truth_hz = (truths.count() - truths_0) as f64 / elapsed_s;
    let seq_hz = match (seq_0, poses.latest().map(|pose| pose.seq)) {
        (Some(first), Some(last)) => (last - first) as f64 / elapsed_s,
        _ => 0.0,
    };
    eprintln!(
        "pose {pose_hz:.2} Hz, truth {truth_hz:.2} Hz, pose seq {seq_hz:.2} Hz over {elapsed_s:.2} s"
    );
    for (what, hz) in
        [("pose arrivals", pose_hz), ("truth arrivals", truth_hz), ("pose seq", seq_hz)]
    {
        assert!((38.0..=42.0).contains(&hz), "{what}: {hz:.2} Hz, expected 40 Hz ± 5 %");
    }
    assert_eq!(poses.decode_errors().0, 0, "every pose decodes: {:?}", poses.decode_errors());
    let history = poses.history();
    let gaps = history.windows(2).filter(|pair| pair[1].value.seq != pair[0].value.seq + 1).count();
    assert!(gaps <= 2, "pose seq must rise by one per message; {gaps} gaps");

    robot.stop().await?;
    net.close().await
}

/// Goals move the ground truth the way KINEMATICS.md says: at θ = 0 a floor `+x` goal drives
/// floor +x; at θ = π/2 a floor `+x` goal still drives floor +x (the robot converts with its
/// heading), while a robot `+x` goal (the robot's right) drives floor +y. Three robots on one
/// shared session. Fails if the frame conversion, the mixer signs or goal routing break.
#[tokio::test(flavor = "multi_thread")]
async fn velocity_goals_move_the_ground_truth_in_the_right_frame() -> anyhow::Result<()> {
    struct Case {
        name: &'static str,
        heading_rad: f64,
        goal: VelocityGoal,
        /// Expected floor-frame direction of travel (unit vector).
        direction: (f64, f64),
    }
    let cases = [
        Case {
            name: "floor_x_at_0",
            heading_rad: 0.0,
            goal: floor_goal(0.3, 0.0, 0.0),
            direction: (1.0, 0.0),
        },
        Case {
            name: "floor_x_at_90",
            heading_rad: FRAC_PI_2,
            goal: floor_goal(0.3, 0.0, 0.0),
            direction: (1.0, 0.0),
        },
        Case {
            name: "robot_x_at_90",
            heading_rad: FRAC_PI_2,
            goal: robot_goal(0.3, 0.0, 0.0),
            direction: (0.0, 1.0),
        },
    ];
    let net = TestNet::start().await?;
    let shared = net.client().await?;
    let client = net.client().await?;
    let mut runs = Vec::new();
    for (case_idx, case) in cases.iter().enumerate() {
        let options = SimRobotOptions {
            start_pose: Pose2::new(1.0, 1.0 + case_idx as f64, case.heading_rad),
            session: RobotSession::Shared(shared.clone()),
            ..SimRobotOptions::new(case.name)?
        };
        let robot = spawn_sim_robot_with(&net, options).await?;
        let truth = Watch::<Pose>::subscribe(&client, robot.key(RobotTopic::Truth)).await?;
        let odometry = Watch::<Pose>::subscribe(&client, robot.key(RobotTopic::Pose)).await?;
        truth.wait_for(SHORT, format!("{} publishes truth", case.name), |_| true).await?;
        runs.push((robot, truth, odometry));
    }
    let start_truths: Vec<Pose> = runs.iter().filter_map(|(_, truth, _)| truth.latest()).collect();
    assert_eq!(start_truths.len(), cases.len());
    let streams: Vec<GoalStream> = cases
        .iter()
        .zip(&runs)
        .map(|(case, (robot, _, _))| {
            GoalStream::start(client.clone(), robot.id().clone(), case.goal.clone(), GOAL_PERIOD)
        })
        .collect();
    let drive_time = Duration::from_millis(1500);
    tokio::time::sleep(drive_time).await;
    for stream in streams {
        stream.stop().await?;
    }

    for ((case, (_, truth, odometry)), start) in cases.iter().zip(&runs).zip(&start_truths) {
        let now = truth.latest().expect("truth keeps arriving");
        let (dx, dy) = (now.x_m - start.x_m, now.y_m - start.y_m);
        let along = dx * case.direction.0 + dy * case.direction.1;
        let across = -dx * case.direction.1 + dy * case.direction.0;
        let nominal = 0.3 * drive_time.as_secs_f64();
        assert!(
            along > 0.75 * nominal && along < 1.25 * nominal,
            "{}: moved {along:.3} m along {:?}, expected ≈ {nominal:.2} m (dx {dx:.3}, dy {dy:.3})",
            case.name,
            case.direction
        );
        assert!(across.abs() < 0.03, "{}: drifted {across:.3} m sideways", case.name);
        assert!(
            (now.heading_rad - case.heading_rad).abs() < 0.05,
            "{}: heading changed to {:.3} rad",
            case.name,
            now.heading_rad
        );
        let estimate = odometry.latest().expect("odometry keeps arriving");
        assert!(
            distance_m(&estimate, &now) < 0.03,
            "{}: odometry {estimate:?} vs truth {now:?}",
            case.name
        );
    }
    for (robot, _, _) in runs {
        robot.stop().await?;
    }
    net.close().await
}

/// The watchdog: goals every 40 ms (ttl 200 ms, cmd_timeout 100 ms) keep the robot going;
/// once they stop, the robot's status shows watchdog `idle` and motors 0 within
/// cmd_timeout + 2 loops of the last goal (robot clock), and the true speed decays to 0.
/// Fails if the watchdog used the ttl instead of `min(ttl, cmd_timeout)`, stopped early,
/// ramped down through the slew limiter, or did not stop at all.
#[tokio::test(flavor = "multi_thread")]
async fn watchdog_stops_the_robot_when_goals_stop() -> anyhow::Result<()> {
    let config = RobotConfig::default();
    let net = TestNet::start().await?;
    let robot = spawn_sim_robot(&net, "r1", Pose2::new(1.0, 1.0, 0.0), config.clone()).await?;
    let client = net.client().await?;
    let status = Watch::<RobotStatus>::subscribe(&client, robot.key(RobotTopic::Status)).await?;
    let truth = Watch::<Pose>::subscribe(&client, robot.key(RobotTopic::Truth)).await?;

    let stream = GoalStream::start(
        client.clone(),
        robot.id().clone(),
        floor_goal(0.3, 0.0, 0.0),
        GOAL_PERIOD,
    );
    truth.wait_for(MOVING, "the robot moves", |pose| speed_m_per_s(pose) > MOVING_M_PER_S).await?;
    let ok = status.wait_for(SHORT, "watchdog ok", |s| s.watchdog == WatchdogState::Ok).await?;
    tokio::time::sleep(Duration::from_millis(600)).await;
    let report = stream.stop().await?;
    let last_goal_at = report.last_sent_at.expect("goals were sent");
    let last_goal_wall_ms = report.last_sent_wall_ms.expect("goals were sent");

    let idle = status
        .wait_for(SHORT, "watchdog idle after the last goal", |s| s.watchdog == WatchdogState::Idle)
        .await?;
    let tripped_early: Vec<_> = status
        .since(ok.at)
        .into_iter()
        .filter(|s| s.at < last_goal_at && s.value.watchdog == WatchdogState::Idle)
        .collect();
    assert!(tripped_early.is_empty(), "watchdog tripped while goals flowed: {tripped_early:?}");
    assert!(motors_off(&idle.value), "watchdog idle but motors {:?}", idle.value.motor_powers);
    let loop_ms = config.loop_period_s * 1e3;
    let bound_ms = f64::from(config.cmd_timeout_ms) + 2.0 * loop_ms;
    let stop_ms = idle.value.stamp_ms.saturating_sub(last_goal_wall_ms) as f64;
    eprintln!("watchdog idle {stop_ms} ms after the last goal (bound {bound_ms} ms)");
    assert!(
        stop_ms <= bound_ms,
        "watchdog stopped {stop_ms} ms after the last goal; expected ≤ cmd_timeout + 2 loops = {bound_ms} ms"
    );
    assert!(
        stop_ms >= f64::from(config.cmd_timeout_ms) - loop_ms,
        "watchdog stopped only {stop_ms} ms after the last goal, before cmd_timeout"
    );

    let stopped = truth
        .wait_for(SHORT, "the robot stops", |pose| speed_m_per_s(pose) < STOPPED_M_PER_S)
        .await?;
    assert!(
        stopped.at.duration_since(last_goal_at) < Duration::from_millis(600),
        "true speed took {:?} to decay",
        stopped.at.duration_since(last_goal_at)
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    let later = truth.latest().expect("truth keeps arriving");
    assert!(
        distance_m(&stopped.value, &later) < 0.002,
        "the robot crept on: {stopped:?} → {later:?}"
    );
    let latest = status.latest().expect("status keeps arriving");
    assert!(motors_off(&latest) && latest.watchdog == WatchdogState::Idle, "{latest:?}");

    robot.stop().await?;
    net.close().await
}

/// One e-stop scenario on two robots: `target` (e-stopped by `scope`) and `bystander`.
///
/// 1. Goals stream to both; both move.
/// 2. Engage: the target's status shows its e-stop flag and motors 0 although goals keep
///    coming, and it stops; a fleet stop stops the bystander too, a robot stop does not.
/// 3. Stop the goals and release at once: the flag clears, yet motors stay 0 and the robot
///    stays put. Goals live 1 s here (ttl and cmd_timeout 1000 ms), so a robot that kept a
///    goal received while stopped would visibly drive off after the release.
/// 4. Fresh goals: moving again.
async fn estop_latches_until_released_and_fresh_goals(fleet_scope: bool) -> anyhow::Result<()> {
    let config = RobotConfig { cmd_timeout_ms: 1000, ..RobotConfig::default() };
    let goal = VelocityGoal { ttl_ms: 1000, ..robot_goal(0.0, 0.3, 0.0) };
    let net = TestNet::start().await?;
    let target_robot =
        spawn_sim_robot(&net, "target", Pose2::new(1.0, 1.0, 0.0), config.clone()).await?;
    let bystander_robot =
        spawn_sim_robot(&net, "bystander", Pose2::new(2.0, 1.0, 0.0), config).await?;
    let client = net.client().await?;
    let estop = if fleet_scope {
        EstopTarget::Fleet
    } else {
        EstopTarget::Robot(target_robot.id().clone())
    };
    let flag = move |status: &RobotStatus| {
        if fleet_scope { status.estop.fleet } else { status.estop.robot }
    };
    let status =
        Watch::<RobotStatus>::subscribe(&client, target_robot.key(RobotTopic::Status)).await?;
    let truth = Watch::<Pose>::subscribe(&client, target_robot.key(RobotTopic::Truth)).await?;
    let bystander_status =
        Watch::<RobotStatus>::subscribe(&client, bystander_robot.key(RobotTopic::Status)).await?;
    let bystander_truth =
        Watch::<Pose>::subscribe(&client, bystander_robot.key(RobotTopic::Truth)).await?;
    wait_for_subscribers(&client, &estop.key(), SHORT).await?;

    // 1. Both move.
    let target_goals =
        GoalStream::start(client.clone(), target_robot.id().clone(), goal.clone(), GOAL_PERIOD);
    let bystander_goals =
        GoalStream::start(client.clone(), bystander_robot.id().clone(), goal.clone(), GOAL_PERIOD);
    truth.wait_for(MOVING, "the target moves", |pose| speed_m_per_s(pose) > MOVING_M_PER_S).await?;
    bystander_truth
        .wait_for(MOVING, "the bystander moves", |pose| speed_m_per_s(pose) > MOVING_M_PER_S)
        .await?;

    // 2. Engage while goals keep coming.
    send_estop(&client, &estop, true).await?;
    let engaged = status.wait_for(SHORT, "the e-stop flag is reported", |s| flag(s)).await?;
    assert!(
        motors_off(&engaged.value),
        "e-stop engaged but motors {:?}",
        engaged.value.motor_powers
    );
    truth.wait_for(SHORT, "the target stops", |pose| speed_m_per_s(pose) < STOPPED_M_PER_S).await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let held = status.since(engaged.at);
    assert!(
        held.len() >= 3,
        "goals rejected while stopped update the status: {} statuses",
        held.len()
    );
    assert!(
        held.iter().all(|s| motors_off(&s.value) && flag(&s.value)),
        "motors moved while e-stopped: {held:?}"
    );
    let latest = status.latest().expect("status");
    assert!(
        latest.rejected_goals > engaged.value.rejected_goals,
        "goals sent while stopped are rejected"
    );
    assert!(
        latest.last_reject_reason.as_deref().is_some_and(|r| r.contains("e-stop")),
        "{latest:?}"
    );
    let bystander = bystander_status.latest().expect("bystander status");
    let bystander_speed = bystander_truth.latest().map_or(0.0, |pose| speed_m_per_s(&pose));
    if fleet_scope {
        assert!(
            bystander.estop.fleet && motors_off(&bystander),
            "a fleet stop stops everyone: {bystander:?}"
        );
        assert!(bystander_speed < STOPPED_M_PER_S, "bystander still at {bystander_speed} m/s");
    } else {
        assert!(
            !bystander.estop.engaged() && !motors_off(&bystander),
            "a robot stop is one robot's: {bystander:?}"
        );
        assert!(bystander_speed > MOVING_M_PER_S, "bystander slowed to {bystander_speed} m/s");
    }

    // 3. Release with no fresh goal: still 0.
    let report = target_goals.stop().await?;
    let bystander_report = bystander_goals.stop().await?;
    send_estop(&client, &estop, false).await?;
    let released = status.wait_for(SHORT, "the e-stop flag clears", |s| !flag(s)).await?;
    let parked = truth.latest().expect("truth");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let after_release = status.since(released.at);
    assert!(
        after_release
            .iter()
            .all(|s| motors_off(&s.value) && s.value.watchdog == WatchdogState::Idle),
        "released without a fresh goal, motors must stay 0: {after_release:?}"
    );
    let still = truth.latest().expect("truth");
    assert!(
        distance_m(&parked, &still) < 0.002,
        "the robot moved after release: {parked:?} → {still:?}"
    );

    // 4. Fresh goals: moving again.
    let fresh = VelocityGoal { seq: report.next_seq, ..goal.clone() };
    let target_goals =
        GoalStream::start(client.clone(), target_robot.id().clone(), fresh, GOAL_PERIOD);
    let fresh = VelocityGoal { seq: bystander_report.next_seq, ..goal };
    let bystander_goals =
        GoalStream::start(client.clone(), bystander_robot.id().clone(), fresh, GOAL_PERIOD);
    truth
        .wait_for(MOVING, "the target moves again", |pose| speed_m_per_s(pose) > MOVING_M_PER_S)
        .await?;
    status
        .wait_for(SHORT, "status shows it driving", |s| {
            s.watchdog == WatchdogState::Ok && !motors_off(s)
        })
        .await?;
    bystander_truth
        .wait_for(MOVING, "the bystander moves", |pose| speed_m_per_s(pose) > MOVING_M_PER_S)
        .await?;
    target_goals.stop().await?;
    bystander_goals.stop().await?;

    target_robot.stop().await?;
    bystander_robot.stop().await?;
    net.close().await
}

/// `fleet/v1/estop` latches every robot until released, and a release needs fresh goals.
#[tokio::test(flavor = "multi_thread")]
async fn fleet_estop_latches_until_released_and_fresh_goals() -> anyhow::Result<()> {
    estop_latches_until_released_and_fresh_goals(true).await
}

/// `…/{id}/estop` latches that robot only, until released; a release needs fresh goals.
#[tokio::test(flavor = "multi_thread")]
async fn robot_estop_latches_until_released_and_fresh_goals() -> anyhow::Result<()> {
    estop_latches_until_released_and_fresh_goals(false).await
}

/// Presence: `…/{id}/alive` is a live token while the robot runs, and goes when it stops
/// (gracefully, on a shared session that stays open: `run` must undeclare it) or is killed
/// (own session). Fails if the token is never declared, or outlives the robot.
#[tokio::test(flavor = "multi_thread")]
async fn liveliness_token_lives_as_long_as_the_robot() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let client = net.client().await?;
    let events = std::sync::Arc::new(std::sync::Mutex::new(Vec::<(String, SampleKind)>::new()));
    let sink = events.clone();
    let _presence = client
        .liveliness()
        .declare_subscriber(robot_wildcard(RobotTopic::Alive))
        .history(true)
        .callback(move |sample| {
            let event = (sample.key_expr().as_str().to_owned(), sample.kind());
            sink.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).push(event);
        })
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))?;
    let saw = |key: &str, kind: SampleKind| {
        events
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .iter()
            .any(|(k, v)| k == key && *v == kind)
    };
    let shared = net.client().await?;
    let graceful = spawn_sim_robot_with(
        &net,
        SimRobotOptions {
            session: RobotSession::Shared(shared.clone()),
            ..SimRobotOptions::new("graceful")?
        },
    )
    .await?;
    let crashing =
        spawn_sim_robot(&net, "crashing", Pose2::new(1.0, 1.0, 0.0), RobotConfig::default())
            .await?;
    let graceful_key = graceful.key(RobotTopic::Alive);
    let crashing_key = crashing.key(RobotTopic::Alive);
    wait_until(SHORT, "both tokens appear", || {
        saw(&graceful_key, SampleKind::Put) && saw(&crashing_key, SampleKind::Put)
    })
    .await?;
    assert_eq!(live_tokens(&client, &graceful_key).await?, 1, "a running robot has one token");
    assert_eq!(live_tokens(&client, &robot_wildcard(RobotTopic::Alive)).await?, 2);

    graceful.stop().await?;
    wait_until(SHORT, "the stopped robot's token goes", || saw(&graceful_key, SampleKind::Delete))
        .await?;
    assert!(!shared.is_closed(), "the shared session outlives the robot");
    assert_eq!(live_tokens(&client, &graceful_key).await?, 0, "no token after stop");

    crashing.kill().await?;
    wait_until(SHORT, "the killed robot's token goes", || saw(&crashing_key, SampleKind::Delete))
        .await?;
    assert_eq!(
        live_tokens(&client, &robot_wildcard(RobotTopic::Alive)).await?,
        0,
        "no token after the crash"
    );
    net.close().await
}

/// Bad input is counted and ignored: each malformed `cmd_vel` (and e-stop) payload bumps
/// `status.rejected_goals` by exactly one, nothing is applied, motors stay 0 and the true
/// pose does not move; afterwards a valid goal still drives the robot. Fails if any payload
/// is accepted, silently dropped, or wedges the loop.
#[tokio::test(flavor = "multi_thread")]
async fn malformed_goals_are_counted_and_ignored() -> anyhow::Result<()> {
    // speed limit by default: √2 · 0.532 ≈ 0.75 m/s; rotation limit 0.532 / 0.2 ≈ 2.66 rad/s.
    let cases: &[(&str, RobotTopic, &str)] = &[
        ("broken JSON", RobotTopic::CmdVel, r#"{"frame":"floor","vx_m_per_s":0.3,"#),
        ("empty payload", RobotTopic::CmdVel, ""),
        ("not an object", RobotTopic::CmdVel, "[0.3, 0.0, 0.0]"),
        (
            "NaN as a string",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":"NaN","vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":200,"seq":1}"#,
        ),
        (
            "bare NaN token",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":NaN,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":200,"seq":2}"#,
        ),
        (
            "1e400",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":1e400,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":200,"seq":3}"#,
        ),
        (
            "string for a number",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":"0.3","vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":200,"seq":4}"#,
        ),
        (
            "string ttl",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":0.3,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":"200","seq":5}"#,
        ),
        (
            "speed over the limit",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":0.6,"vy_m_per_s":0.6,"omega_rad_per_s":0,"ttl_ms":200,"seq":6}"#,
        ),
        (
            "rotation over the limit",
            RobotTopic::CmdVel,
            r#"{"frame":"robot","vx_m_per_s":0,"vy_m_per_s":0,"omega_rad_per_s":-3.0,"ttl_ms":200,"seq":7}"#,
        ),
        (
            "ttl 0",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":0.3,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":0,"seq":8}"#,
        ),
        (
            "negative ttl",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":0.3,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":-5,"seq":9}"#,
        ),
        (
            "ttl over 10 s",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":0.3,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":10001,"seq":10}"#,
        ),
        (
            "missing ttl",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":0.3,"vy_m_per_s":0,"omega_rad_per_s":0,"seq":11}"#,
        ),
        (
            "unknown frame",
            RobotTopic::CmdVel,
            r#"{"frame":"world","vx_m_per_s":0.3,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":200,"seq":12}"#,
        ),
        (
            "bad sender",
            RobotTopic::CmdVel,
            r#"{"frame":"floor","vx_m_per_s":0.3,"vy_m_per_s":0,"omega_rad_per_s":0,"ttl_ms":200,"seq":13,"sender":"a/b"}"#,
        ),
        // A goal held up in transit is judged against its sender's earlier deliveries, not the
        // robot's clock (a first one cannot be late): see `robot::core::senders`' tests.
        ("e-stop with a string flag", RobotTopic::Estop, r#"{"engaged":"yes"}"#),
    ];
    let net = TestNet::start().await?;
    let robot =
        spawn_sim_robot(&net, "r1", Pose2::new(1.0, 1.0, 0.0), RobotConfig::default()).await?;
    let client = net.client().await?;
    let status = Watch::<RobotStatus>::subscribe(&client, robot.key(RobotTopic::Status)).await?;
    let truth = Watch::<Pose>::subscribe(&client, robot.key(RobotTopic::Truth)).await?;
    let start = truth.wait_for(SHORT, "truth arrives", |_| true).await?.value;
    let before = status.wait_for(SHORT, "status arrives", |_| true).await?.value;
    assert_eq!((before.rejected_goals, before.applied_goals), (0, 0));
    for topic in [RobotTopic::CmdVel, RobotTopic::Estop] {
        wait_for_subscribers(&client, &robot.key(topic), SHORT).await?;
    }

    for (case_idx, (name, topic, payload)) in cases.iter().enumerate() {
        send_raw(&client, &robot.key(*topic), payload.as_bytes().to_vec()).await?;
        let expected = case_idx as u64 + 1;
        let counted = status
            .wait_for(SHORT, format!("{name:?} is counted as rejected goal #{expected}"), |s| {
                s.rejected_goals >= expected
            })
            .await?
            .value;
        assert_eq!(counted.rejected_goals, expected, "{name:?} counted more than once");
        assert!(counted.last_reject_reason.is_some(), "{name:?}: no reject reason");
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let after = status.latest().expect("status");
    assert_eq!(after.applied_goals, 0, "nothing malformed is applied: {after:?}");
    assert!(
        motors_off(&after) && after.watchdog == WatchdogState::Idle && !after.estop.engaged(),
        "{after:?}"
    );
    assert!(status.history().iter().all(|s| motors_off(&s.value)), "motors stayed 0 throughout");
    let now = truth.latest().expect("truth");
    assert!(distance_m(&start, &now) < 1e-6, "the robot moved: {start:?} → {now:?}");

    // Still alive and obedient.
    let stream = GoalStream::start(
        client.clone(),
        robot.id().clone(),
        floor_goal(0.3, 0.0, 0.0),
        GOAL_PERIOD,
    );
    truth
        .wait_for(MOVING, "a valid goal still drives it", |pose| pose.vx_m_per_s > MOVING_M_PER_S)
        .await?;
    stream.stop().await?;
    robot.stop().await?;
    net.close().await
}

/// The `…/config` queryable answers a `get` with the robot's own `RobotConfig` JSON (its file,
/// with the speed limits it derived filled in), on its own key; a wildcard `get` reaches every
/// robot, each answering with its own config.
#[tokio::test(flavor = "multi_thread")]
async fn config_queryable_answers_with_the_robot_config() -> anyhow::Result<()> {
    let configs = [
        (
            "r1",
            RobotConfig {
                wheel_diameter_m: 0.104,
                heading_gain_per_m: Some(1.3),
                cmd_timeout_ms: 150,
                max_speed_m_per_s: Some(0.5),
                ..RobotConfig::default()
            },
        ),
        (
            "r2",
            RobotConfig {
                slew_power_per_s: 400.0,
                max_omega_rad_per_s: Some(1.5),
                ..RobotConfig::default()
            },
        ),
    ];
    let net = TestNet::start().await?;
    let mut robots = Vec::new();
    for (name, config) in &configs {
        robots.push(spawn_sim_robot(&net, name, Pose2::new(1.0, 1.0, 0.0), config.clone()).await?);
    }
    // What each publishes: the limits it runs with, derived where the file left them out.
    let configs = configs.map(|(name, config)| {
        let drive = robot::drive_config(&config).expect("valid");
        let core = robot::CoreConfig::from_robot_config(&config, drive);
        (name, robot::messages::published_config(&config, &core))
    });
    assert_eq!(configs[0].1.max_speed_m_per_s, Some(0.5), "as given");
    assert!(configs[0].1.max_omega_rad_per_s.is_some(), "derived");
    let client = net.client().await?;
    let ask = |key: String, consolidation: ConsolidationMode| {
        let client = client.clone();
        async move {
            let replies = client
                .get(&key)
                .consolidation(consolidation)
                .timeout(Duration::from_secs(2))
                .await
                .map_err(|error| anyhow::anyhow!("get {key}: {error}"))?;
            let mut answers = Vec::new();
            while let Ok(reply) = replies.recv_async().await {
                let sample = reply
                    .result()
                    .map_err(|error| anyhow::anyhow!("error reply on {key}: {error:?}"))?;
                let config: RobotConfig = proto::decode(&sample.payload().to_bytes())?;
                answers.push((sample.key_expr().as_str().to_owned(), config));
            }
            answers.sort_by(|a, b| a.0.cmp(&b.0));
            anyhow::Ok(answers)
        }
    };

    for (name, config) in &configs {
        let key = robot_key(&id(name), RobotTopic::Config);
        let answers = ask(key.clone(), ConsolidationMode::Auto).await?;
        assert_eq!(answers, vec![(key.clone(), config.clone())], "{name} answers with its config");
        assert_eq!(parse_robot_key(&key)?, (id(name), RobotTopic::Config));
    }
    // A wildcard get: every robot answers on its own key, so default consolidation keeps all.
    let everyone = ask(robot_wildcard(RobotTopic::Config), ConsolidationMode::Auto).await?;
    let expected: Vec<(String, RobotConfig)> = configs
        .iter()
        .map(|(name, config)| (robot_key(&id(name), RobotTopic::Config), config.clone()))
        .collect();
    let mut expected = expected;
    expected.sort_by(|a, b| a.0.cmp(&b.0));
    assert_eq!(everyone, expected, "one answer per robot, on its own key");
    for robot in robots {
        robot.stop().await?;
    }
    net.close().await
}
