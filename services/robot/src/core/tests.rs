use super::*;
use proto::RobotConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DT_S: f64 = 0.025;

fn core() -> RobotCore {
    let wire = RobotConfig::default();
    let drive = crate::drive_config(&wire).expect("valid");
    RobotCore::new(CoreConfig::from_robot_config(&wire, drive), Pose2::default())
}

fn goal(seq: u64, vy_m_per_s: f64) -> VelocityGoal {
    VelocityGoal {
        frame: Frame::Robot,
        vx_m_per_s: 0.0,
        vy_m_per_s,
        omega_rad_per_s: 0.0,
        ttl_ms: 500,
        seq,
        sender: "test".into(),
        stamp_ms: None,
        epoch: None,
    }
}

fn is_zero(powers: WheelPowers) -> bool {
    powers.iter().all(|p| *p == 0.0)
}

#[test]
fn a_goal_drives_and_the_watchdog_stops_it() {
    let mut core = core();
    assert!(is_zero(core.tick([0; 4], 0.0, DT_S).powers));
    core.offer_goal(&goal(1, 0.3), 0.01).expect("accepted");
    let out = core.tick([0; 4], 0.025, DT_S);
    assert_eq!(out.watchdog, WatchdogState::Ok);
    // Forward: wheels 0 and 3 positive, 1 and 2 negative, ramping under the slew limit.
    let p = out.powers;
    assert!(p[0] > 0.0 && p[3] > 0.0 && p[1] < 0.0 && p[2] < 0.0, "{p:?}");
    // The slew limiter allows 800/s · 25 ms = 20 power units; the lag feedforward leads that
    // step by τ/dt (0.06 / 0.025) so the motors follow the ramp.
    let slew_step = 800.0 * DT_S;
    assert!((p[0] - slew_step * (1.0 + 0.06 / DT_S)).abs() < 1e-9, "{p:?}");
    // cmd_timeout 100 ms after receipt (ttl 500 ms is longer): 0.11 s is the deadline.
    assert!(!is_zero(core.tick([0; 4], 0.1, DT_S).powers));
    let out = core.tick([0; 4], 0.125, DT_S);
    assert!(is_zero(out.powers));
    assert_eq!(out.watchdog, WatchdogState::Idle);
    assert!(out.status_changed);
}

#[test]
fn floor_goals_are_converted_with_the_current_heading() {
    let wire = RobotConfig::default();
    let drive = crate::drive_config(&wire).expect("valid");
    let start = Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2);
    let mut core = RobotCore::new(CoreConfig::from_robot_config(&wire, drive), start);
    // Floor +X at heading 90° is robot −Y: backwards, wheels 1 and 2 positive.
    let floor_x =
        VelocityGoal { frame: Frame::Floor, vx_m_per_s: 0.3, vy_m_per_s: 0.0, ..goal(1, 0.0) };
    core.offer_goal(&floor_x, 0.0).expect("accepted");
    let p = core.tick([0; 4], 0.01, DT_S).powers;
    assert!(p[1] > 0.0 && p[2] > 0.0 && p[0] < 0.0 && p[3] < 0.0, "{p:?}");
}

#[test]
fn stale_replayed_and_invalid_goals_are_never_applied() {
    let cases: Vec<(&str, VelocityGoal)> = vec![
        ("nan", VelocityGoal { vx_m_per_s: f64::NAN, ..goal(10, 0.3) }),
        ("infinite", VelocityGoal { omega_rad_per_s: f64::INFINITY, ..goal(10, 0.0) }),
        ("over speed limit", goal(10, 5.0)),
        ("over turn limit", VelocityGoal { omega_rad_per_s: 50.0, ..goal(10, 0.0) }),
        ("ttl 0", VelocityGoal { ttl_ms: 0, ..goal(10, 0.3) }),
        ("replayed seq", goal(5, 0.3)),
        ("older seq", goal(4, 0.3)),
        ("bad sender", VelocityGoal { sender: "no spaces".into(), ..goal(10, 0.3) }),
    ];
    for (name, bad) in cases {
        let mut core = core();
        // Seq 5 from "test" was accepted and has expired.
        core.offer_goal(&goal(5, 0.0), 0.0).expect("first goal");
        core.tick([0; 4], 0.2, DT_S);
        let rejected_before = core.counters().rejected_goals;
        assert!(core.offer_goal(&bad, 0.2).is_err(), "{name} accepted");
        assert_eq!(core.counters().rejected_goals, rejected_before + 1, "{name} not counted");
        for loop_idx in 0..10 {
            let out = core.tick([0; 4], 0.2 + loop_idx as f64 * DT_S, DT_S);
            assert!(is_zero(out.powers), "{name} moved the motors");
        }
        assert!(core.last_reject_reason().is_some());
    }
    // Another sender's seq space is independent.
    let mut core = core();
    core.offer_goal(&goal(5, 0.3), 0.0).expect("accepted");
    let other = VelocityGoal { sender: "other".into(), ..goal(1, 0.3) };
    core.offer_goal(&other, 0.0).expect("independent seq");
}

#[test]
fn undecodable_payloads_are_counted() {
    let mut core = core();
    let error = proto::decode::<VelocityGoal>(b"{not json").expect_err("malformed");
    core.reject_payload(error);
    assert_eq!(core.counters().rejected_goals, 1);
    assert!(core.last_reject_reason().is_some_and(|r| r.contains("invalid goal")));
}

#[test]
fn estop_latches_until_released_and_a_fresh_goal_arrives() {
    let mut core = core();
    core.offer_goal(&goal(1, 0.3), 0.0).expect("accepted");
    for loop_idx in 0..3 {
        core.tick([0; 4], loop_idx as f64 * 0.02, 0.02);
    }
    assert!(!is_zero(core.powers()));
    assert!(core.set_estop(EstopScope::Fleet, true));
    assert!(is_zero(core.tick([0; 4], 0.07, DT_S).powers), "zero within one loop");
    assert_eq!(core.offer_goal(&goal(2, 0.3), 0.07), Err(GoalRejection::Estopped));
    assert!(core.set_estop(EstopScope::Robot, true));
    // Releasing the fleet scope leaves the robot scope latched.
    core.set_estop(EstopScope::Fleet, false);
    assert!(core.offer_goal(&goal(3, 0.3), 0.08).is_err());
    core.set_estop(EstopScope::Robot, false);
    // Released: the goal from before the e-stop does not resume.
    assert!(is_zero(core.tick([0; 4], 0.09, DT_S).powers));
    core.offer_goal(&goal(4, 0.3), 0.09).expect("fresh goal after release");
    assert!(!is_zero(core.tick([0; 4], 0.1, DT_S).powers));
}

/// 1,000 randomized goal streams that stop at random times: at every tick at or after the
/// deadline of the last accepted goal, the powers are zero.
#[test]
fn watchdog_never_misses_a_deadline() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut violations = 0_u32;
    let mut deadlines_checked = 0_u32;
    for _stream in 0..1_000 {
        let mut core = core();
        let period_s = rng.random_range(0.005..0.09);
        let stop_s = rng.random_range(0.0..3.0);
        let ttl_ms: u32 = rng.random_range(20..400);
        let loop_offset_s = rng.random_range(0.0..DT_S);
        let mut next_goal_s = rng.random_range(0.0..period_s);
        let mut seq = 0;
        let mut deadline_s = f64::NEG_INFINITY;
        let mut now_s = loop_offset_s;
        while now_s < stop_s + 1.0 {
            while next_goal_s <= now_s && next_goal_s < stop_s {
                seq += 1;
                let g = VelocityGoal {
                    ttl_ms,
                    vx_m_per_s: rng.random_range(-0.5..0.5),
                    omega_rad_per_s: rng.random_range(-1.0..1.0),
                    ..goal(seq, rng.random_range(-0.5..0.5))
                };
                core.offer_goal(&g, next_goal_s).expect("valid goal");
                deadline_s = next_goal_s + (f64::from(ttl_ms) / 1000.0).min(0.1);
                next_goal_s += period_s * rng.random_range(0.5..1.5);
            }
            let out = core.tick([0; 4], now_s, DT_S);
            if now_s >= deadline_s {
                deadlines_checked += 1;
                if !is_zero(out.powers) {
                    violations += 1;
                }
            }
            now_s += DT_S;
        }
    }
    assert_eq!(violations, 0);
    assert!(deadlines_checked > 10_000, "{deadlines_checked} ticks past a deadline checked");
}

#[test]
fn sender_memory_is_bounded() {
    let mut core = core();
    for sender_idx in 0..(MAX_TRACKED_SENDERS + 10) {
        let g = VelocityGoal { sender: format!("s{sender_idx}"), ..goal(1, 0.0) };
        core.offer_goal(&g, 0.0).expect("accepted");
    }
    assert_eq!(core.senders.len(), MAX_TRACKED_SENDERS);
}

/// A sender whose clock is far off either way drives the robot; a goal of its held up in
/// transit longer than its ttl is never applied, and neither is a replay.
#[test]
fn goals_are_judged_by_receipt_and_seq_whatever_the_senders_clock() {
    for clock_offset_ms in [-2_000_i64, 0, 2_000, 1_700_000_000_000] {
        let mut core = core();
        let stamped = |seq: u64, sent_s: f64| VelocityGoal {
            stamp_ms: Some(((sent_s * 1000.0) as i64 + clock_offset_ms) as u64),
            epoch: None,
            ttl_ms: 100,
            ..goal(seq, 0.3)
        };
        let mut now_s = 10.0;
        let mut moved = 0;
        for seq in 1..=40 {
            let offered = core.offer_goal(&stamped(seq, now_s - 0.003), now_s);
            assert!(offered.is_ok(), "offset {clock_offset_ms} seq {seq}: {offered:?}");
            if core.tick([0; 4], now_s, DT_S).powers.iter().any(|p| *p != 0.0) {
                moved += 1;
            }
            now_s += DT_S;
        }
        assert!(moved > 30, "offset {clock_offset_ms}: moved on {moved} loops");
        // Sent 0.5 s ago and delivered only now: refused, and the motors stop.
        let delayed = core.offer_goal(&stamped(41, now_s - 0.5), now_s);
        assert!(matches!(delayed, Err(GoalRejection::Expired { .. })), "{delayed:?}");
        let replayed = core.offer_goal(&stamped(40, now_s), now_s);
        assert!(matches!(replayed, Err(GoalRejection::StaleSeq { .. })), "{replayed:?}");
        for _ in 0..6 {
            core.tick([0; 4], now_s, DT_S);
            now_s += DT_S;
        }
        assert!(is_zero(core.tick([0; 4], now_s, DT_S).powers), "offset {clock_offset_ms}");
    }
}

#[test]
fn set_pose_jumps_the_odometry_and_refuses_stale_or_invalid_resets() {
    let mut core = core();
    let reset = |x_m: f64, seq: u64| proto::SetPose {
        x_m,
        y_m: 0.5,
        heading_rad: 1.0,
        seq,
        sender: "coordinator-a".into(),
        epoch: None,
    };
    assert_eq!(core.set_pose(&reset(1.5, 2)), Ok(()));
    assert_eq!(core.pose(), Pose2::new(1.5, 0.5, 1.0));
    // The next tick of a robot at rest publishes that pose.
    let out = core.tick([0; 4], 0.025, 0.025);
    assert_eq!(out.odometry.pose, Pose2::new(1.5, 0.5, 1.0));
    assert_eq!(core.set_pose(&reset(2.0, 2)).map_err(|r| r.kind()), Err("stale_seq"));
    assert_eq!(core.set_pose(&reset(f64::NAN, 3)).map_err(|r| r.kind()), Err("non_finite"));
    assert_eq!(core.pose(), Pose2::new(1.5, 0.5, 1.0));
    assert_eq!(core.set_pose(&reset(2.0, 3)), Ok(()));
    assert_eq!(core.pose().x_m, 2.0);
}

#[test]
fn a_deposed_coordinators_commands_are_refused_and_counted() {
    let mut core = core();
    let from = |sender: &str, seq: u64, epoch: Option<u64>| VelocityGoal {
        sender: sender.into(),
        epoch,
        ..goal(seq, 0.3)
    };
    // The first leader, epoch 3, drives.
    core.offer_goal(&from("coordinator-a", 1, Some(3)), 0.0).expect("epoch 3 leads");
    assert_eq!(core.newest_epoch(), 3);
    // A standby took over with epoch 4 and announced it; the old leader's next goal (a
    // newer seq of its own, so only the epoch tells) is refused and moves nothing.
    core.note_leader_epoch(4);
    core.tick([0; 4], 0.2, DT_S);
    assert!(is_zero(core.powers()), "the old goal has expired");
    let stale = core.offer_goal(&from("coordinator-a", 2, Some(3)), 0.21);
    assert_eq!(stale.map_err(|r| r.kind()), Err("stale_epoch"));
    assert!(is_zero(core.tick([0; 4], 0.225, DT_S).powers));
    // Its pose reset and its e-stop release are refused too; its e-stop is obeyed.
    let reset = proto::SetPose {
        x_m: 1.0,
        y_m: 1.0,
        heading_rad: 0.0,
        seq: 1,
        sender: "coordinator-a".into(),
        epoch: Some(3),
    };
    assert_eq!(core.set_pose(&reset).map_err(|r| r.kind()), Err("stale_epoch"));
    assert_eq!(core.pose(), Pose2::default());
    let estop = |engaged: bool, epoch: u64| proto::EstopCommand {
        engaged,
        sender: "coordinator-a".into(),
        reason: None,
        epoch: Some(epoch),
    };
    assert_eq!(core.command_estop(EstopScope::Fleet, &estop(true, 3)), Ok(true));
    let release = core.command_estop(EstopScope::Fleet, &estop(false, 3));
    assert_eq!(release.map_err(|r| r.kind()), Err("stale_epoch"));
    assert!(core.estop().fleet, "the stale release did not release");
    assert_eq!(core.counters().stale_epoch_commands, 3);
    // The new leader releases and drives; operators without an epoch are not fenced.
    assert_eq!(core.command_estop(EstopScope::Fleet, &estop(false, 4)), Ok(true));
    core.offer_goal(&from("coordinator-b", 1, Some(4)), 0.25).expect("epoch 4 leads");
    core.offer_goal(&from("operator", 1, None), 0.26).expect("no epoch: not fenced");
    assert!(!is_zero(core.tick([0; 4], 0.275, DT_S).powers));
    // An announcement never lowers the epoch.
    core.note_leader_epoch(2);
    assert_eq!(core.newest_epoch(), 4);
}

#[test]
fn a_hardware_fault_stops_at_once_drops_and_refuses_goals_until_it_clears() {
    use crate::hardware::{EncoderReading, FaultKind, HardwareFault};
    let mut core = core();
    let mut now_s = 0.0;
    let mut seq = 0;
    let mut drive = |core: &mut RobotCore, now_s: f64| {
        seq += 1;
        core.offer_goal(&goal(seq, 0.3), now_s)
    };
    for _ in 0..10 {
        drive(&mut core, now_s).expect("accepted");
        now_s += DT_S;
        core.tick([0; 4], now_s, DT_S);
    }
    assert!(!is_zero(core.powers()), "driving before the fault");
    let fault = HardwareFault::new(FaultKind::Silent, "controller silent for 100 ms");
    let out = core.tick_reading(Err(fault.clone()), now_s + DT_S, DT_S);
    assert!(is_zero(out.powers), "zero at once, not ramped down: {:?}", out.powers);
    assert!(out.status_changed);
    assert_eq!(core.hardware_fault(), Some(&fault));
    let refused = drive(&mut core, now_s + DT_S).expect_err("refused while faulted");
    assert_eq!(refused.kind(), "hardware_fault");
    assert!(refused.to_string().contains("controller silent"), "{refused}");
    // Still faulted: still zero, and (once the rejection's status went out) no new status
    // for the same fault.
    core.tick_reading(Err(fault.clone()), now_s + 2.0 * DT_S, DT_S);
    let out = core.tick_reading(Err(fault), now_s + 2.0 * DT_S, DT_S);
    assert!(is_zero(out.powers) && !out.status_changed);
    // Recovered: the fault clears (a status says so), the old goal is gone, new ones drive.
    let out = core.tick_reading(Ok(EncoderReading::ticks([0; 4])), now_s + 3.0 * DT_S, DT_S);
    assert!(out.status_changed && core.hardware_fault().is_none());
    assert!(is_zero(out.powers), "the goal from before the fault is not resumed");
    drive(&mut core, now_s + 3.0 * DT_S).expect("accepted again");
    let out = core.tick([0; 4], now_s + 4.0 * DT_S, DT_S);
    assert!(!is_zero(out.powers));
}

#[test]
fn the_odometry_integrates_over_the_hardwares_own_sample_interval() {
    use crate::hardware::EncoderReading;
    let ticks = [100, -100, -100, 100];
    let mut by_loop = core();
    let mut by_device = core();
    let loop_step = by_loop.tick(ticks, 0.025, 0.025);
    let reading =
        EncoderReading { ticks, sample_dt_s: Some(0.050), device_time_us: Some(1_234_567) };
    let device_step = by_device.tick_reading(Ok(reading), 0.025, 0.025);
    // The same distance; the velocity over the controller's 50 ms, not the loop's 25 ms.
    assert_eq!(loop_step.odometry.pose, device_step.odometry.pose);
    let v = |out: &TickOutput| {
        out.odometry.velocity_robot.vx_m_per_s.hypot(out.odometry.velocity_robot.vy_m_per_s)
    };
    assert!((v(&loop_step) - 2.0 * v(&device_step)).abs() < 1e-9);
    assert_eq!((device_step.sample_dt_s, device_step.device_time_us), (0.050, Some(1_234_567)));
    // A stamp that is not a usable interval falls back to the loop's period.
    let bad = EncoderReading { ticks, sample_dt_s: Some(f64::NAN), device_time_us: None };
    assert_eq!(by_device.tick_reading(Ok(bad), 0.05, 0.025).sample_dt_s, 0.025);
}
