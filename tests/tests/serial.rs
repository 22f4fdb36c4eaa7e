//! Robots on a serial link, over real pseudo-terminals: the robot service's serial driver
//! (`robot::SerialHardware`) against an emulated motor controller (`sim_agent::device`),
//! directly or through a fault proxy (`tests::serial_proxy`), in the test process and as
//! `fleet robot --hardware serial:…`.

use std::io::Write;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use drive::Pose2;
use proto::{Pose, RobotStatus, RobotTopic, Ticks, robot_key};
use robot::{FaultKind, SerialConfig, SerialError, SerialHardware};
use serde_json::json;
use sim_agent::device::{DeviceConfig, EmulatedDevice, pty::Pty};
use tests::fleet::TestFleet;
use tests::process::{FleetProcess, fleet_binary};
use tests::serial::{SerialLoop, audit_ticks, emulated_device, open_serial, spawn_serial_robot};
use tests::serial_proxy::{FaultConfig, SerialProxy};
use tests::watch::Watch;

/// Forward along the robot's front while turning: every wheel and the heading change.
const DRIVE: [f64; 3] = [0.25, 0.1, 0.6];

fn robot_id(id: &str) -> proto::RobotId {
    proto::RobotId::new(id).expect("id")
}

fn moved_m(from: Pose2, to: Pose2) -> f64 {
    (to.x_m - from.x_m).hypot(to.y_m - from.y_m)
}

fn heading_error_rad(a: f64, b: f64) -> f64 {
    drive::wrap_angle_rad(a - b).abs()
}

#[test]
fn no_tick_is_lost_through_a_line_that_drops_corrupts_duplicates_delays_and_is_cut() {
    let start = Pose2::new(1.8, 1.8, 0.0);
    let device = emulated_device("r0", start).expect("device");
    let proxy = SerialProxy::start(device.pty_path(), FaultConfig::none()).expect("proxy");
    let mut robot =
        SerialLoop::new(open_serial(proxy.host_path()).expect("handshake"), start).expect("loop");
    proxy.set_faults(FaultConfig {
        seed: 25,
        drop_probability: 0.001,
        corrupt_probability: 0.005,
        duplicate_probability: 0.001,
        delay: Duration::from_millis(3),
    });
    robot.run(80, Some(DRIVE));

    // Cut for 2 s: within 100 ms (plus the reader's 10 ms wait) the host calls the device
    // silent and holds the motors at zero; the device stops by its own watchdog.
    let cut_at = Instant::now();
    proxy.cut(true);
    robot.run(80, Some(DRIVE));
    let faulted_at = robot
        .faults
        .iter()
        .find(|(at, fault)| *at >= cut_at && fault.is_some())
        .map(|(at, _)| *at)
        .expect("the cut line became a fault");
    assert!(
        faulted_at - cut_at < Duration::from_millis(160),
        "silent after {:?}",
        faulted_at - cut_at
    );
    let fault = robot.core.hardware_fault().cloned().expect("still faulted");
    assert_eq!(fault.kind, FaultKind::Silent, "{fault}");
    assert!(fault.message.contains(&proxy.host_path().display().to_string()), "{fault}");
    let stopped = device.log(|log| log.stopped_after(cut_at)).expect("the device stopped");
    assert!(
        stopped - cut_at < Duration::from_millis(130),
        "the device stopped {:?} after the cut",
        stopped - cut_at
    );

    // Mended: back within 1 s of the line returning, and driving again.
    proxy.cut(false);
    let back = robot
        .run_until(Duration::from_secs(3), Some(DRIVE), |core| core.hardware_fault().is_none())
        .expect("back online");
    assert!(back < Duration::from_secs(1), "back after {back:?}");
    println!(
        "cut: a fault after {:?}, the device stopped after {:?}; mended: back after {back:?}",
        faulted_at - cut_at,
        stopped - cut_at
    );
    robot.run(80, Some(DRIVE));
    robot.run(40, None);
    // A line this bad trips the device's watchdog now and then (four powers frames in a row
    // lost); end on a live link.
    robot
        .run_until(Duration::from_secs(3), None, |core| core.hardware_fault().is_none())
        .expect("up");
    robot.run(4, None);

    let host_pose = robot.core.pose();
    let link = robot.link();
    let outputs = std::mem::take(&mut robot.outputs);
    let counters = proxy.counters();
    drop(robot);
    let log = device.stop();
    assert!(counters.to_host.corrupted > 0 && counters.to_device.corrupted > 0, "{counters:?}");
    assert!(link.frames_corrupt > 0, "the host counted corrupt frames: {link:?}");
    assert!(log.counters().bad_frames > 0, "the device counted corrupt frames");
    assert!(link.connected && link.reconnects >= 1, "{link:?}");
    assert!(link.device_watchdog_trips >= 1, "the device reported its watchdog trip: {link:?}");
    assert!(moved_m(start, host_pose) > 0.3, "it drove: {host_pose:?}");

    // Every reading ends at a sample the device sent, its deltas are that sample's counts
    // minus the previous reading's (across the cut too: the same power-up of the device),
    // and the pose is the odometry of exactly those counts.
    let audit = audit_ticks(&outputs, &log, start, host_pose);
    assert!(audit.readings > 150, "{audit:?}");
    assert_eq!((audit.unknown_samples, audit.wrong_deltas), (0, 0), "{audit:?}");
    assert_eq!(audit.host_ticks, audit.device_ticks, "no tick lost: {audit:?}");
    assert!(audit.odometry_error < 1e-9, "{audit:?}");

    // Nothing was applied from a frame that failed its check: every power the device ever
    // set is one the host sent (its rounding of a tick's powers), or zero.
    let sent: Vec<[i16; 4]> =
        outputs.iter().map(|out| out.powers.map(|power| power.round() as i16)).collect();
    for change in log.power_changes() {
        assert!(
            change.powers == [0; 4] || sent.contains(&change.powers),
            "the device applied {:?}, which the host never sent",
            change.powers
        );
    }
}

#[test]
fn a_controller_that_is_reset_and_replugged_is_reconnected_with_no_jump_in_the_pose() {
    // The host opens a stable name (as /dev/serial/by-id/… would be), which points at the
    // controller's port; unplugging removes the port, re-plugging makes a new one.
    let dir = tempfile::tempdir().expect("dir");
    let link = dir.path().join("ttyROBOT");
    let start = Pose2::new(1.0, 1.0, 0.0);
    let first = emulated_device("r0", start).expect("device");
    std::os::unix::fs::symlink(first.pty_path(), &link).expect("symlink");
    let mut robot = SerialLoop::new(open_serial(&link).expect("handshake"), start).expect("loop");
    robot.run(60, Some(DRIVE));
    robot.run(30, None);
    let before = robot.core.pose();
    let truth = first.truth().pose;

    // Unplugged: the port goes away, and the host says so.
    drop(first);
    std::fs::remove_file(&link).expect("unlink");
    robot
        .run_until(Duration::from_secs(2), None, |core| core.hardware_fault().is_some())
        .expect("fault");
    robot.run(20, None);
    let fault = robot.core.hardware_fault().cloned().expect("faulted");
    assert!(matches!(fault.kind, FaultKind::Disconnected | FaultKind::Silent), "{fault}");

    // Re-plugged, reset: a new controller, counting from zero, where the robot stands.
    let second = emulated_device("r0", truth).expect("device");
    std::os::unix::fs::symlink(second.pty_path(), &link).expect("symlink");
    let back = robot
        .run_until(Duration::from_secs(3), None, |core| core.hardware_fault().is_none())
        .expect("reconnected by itself");
    robot.run(10, None);
    let after = robot.core.pose();
    assert!(back < Duration::from_secs(2), "reconnected after {back:?}");
    assert!(
        moved_m(before, after) < 1e-9
            && heading_error_rad(before.heading_rad, after.heading_rad) < 1e-9,
        "no jump: {before:?} → {after:?}"
    );
    // And it drives on from there, its odometry following the new controller's body.
    robot.run(60, Some(DRIVE));
    robot.run(30, None);
    let (estimate, moved_truth) = (robot.core.pose(), second.truth().pose);
    let driven = moved_m(truth, moved_truth);
    assert!(driven > 0.2, "it drove on: {moved_truth:?}");
    let (from_truth, from_estimate) = (moved_m(truth, moved_truth), moved_m(after, estimate));
    assert!((from_truth - from_estimate).abs() < 0.02, "{from_truth} vs {from_estimate}");
    assert!(robot.link().reconnects >= 1);
}

#[test]
fn the_controllers_estop_input_and_fault_codes_hold_the_motors_and_fault_the_host() {
    let start = Pose2::new(1.0, 1.0, 0.0);
    let device = emulated_device("r0", start).expect("device");
    let mut robot =
        SerialLoop::new(open_serial(device.pty_path()).expect("handshake"), start).expect("loop");
    robot.run(20, Some(DRIVE));
    assert_ne!(device.log(|log| log.powers()), [0; 4], "driving");
    for (inputs, kind) in [
        (xdrive_link::Inputs { estop: true, ..Default::default() }, FaultKind::EstopInput),
        (xdrive_link::Inputs { fault_code: 3, ..Default::default() }, FaultKind::Device),
    ] {
        device.set_inputs(inputs);
        robot
            .run_until(Duration::from_secs(1), Some(DRIVE), |core| core.hardware_fault().is_some())
            .expect("the host heard of it");
        assert_eq!(robot.core.hardware_fault().map(|f| f.kind), Some(kind));
        assert_eq!(device.log(|log| log.powers()), [0; 4], "held at zero");
        assert!(robot.core.powers().iter().all(|p| *p == 0.0), "the loop holds zero too");
        device.set_inputs(xdrive_link::Inputs {
            supply_mv: sim_agent::device::DEFAULT_SUPPLY_MV,
            ..Default::default()
        });
        robot
            .run_until(Duration::from_secs(1), Some(DRIVE), |core| core.hardware_fault().is_none())
            .expect("cleared");
        robot.run(10, Some(DRIVE));
        assert_ne!(device.log(|log| log.powers()), [0; 4], "driving again");
    }
    assert_eq!(robot.link().supply_v, Some(sim_agent::device::DEFAULT_SUPPLY_MV as f64 / 1000.0));
    // Held for a second: the host keeps the controller's watchdog fed (zero powers), so the
    // link neither trips nor reconnects.
    device.set_inputs(xdrive_link::Inputs { estop: true, ..Default::default() });
    robot.run(40, Some(DRIVE));
    let link = robot.link();
    assert_eq!(link.fault_kind.as_deref(), Some("estop_input"), "{link:?}");
    assert!(link.connected && link.estop_input, "{link:?}");
    assert_eq!((link.reconnects, link.device_watchdog_trips), (0, 0), "{link:?}");
    assert!(link.capabilities.contains(&"estop_input".to_owned()), "{link:?}");
    drop(robot);

    // A robot started with its controller's e-stop pressed starts held, not refused.
    let device = emulated_device("r1", start).expect("device");
    device.set_inputs(xdrive_link::Inputs { estop: true, ..Default::default() });
    let mut robot =
        SerialLoop::new(open_serial(device.pty_path()).expect("starts held"), start).expect("loop");
    robot.run(10, Some(DRIVE));
    assert_eq!(robot.core.hardware_fault().map(|f| f.kind), Some(FaultKind::EstopInput));
    assert_eq!(device.log(|log| log.powers()), [0; 4]);
}

#[test]
fn a_mismatched_controller_is_refused_in_the_handshake_and_nothing_moves() {
    // Encoder counts per revolution that differ from the robot configuration's.
    let device = emulated_device("r0", Pose2::new(1.0, 1.0, 0.0)).expect("device");
    let config = SerialConfig {
        counts_per_rev: 1000,
        ..SerialConfig::new(device.pty_path(), &proto::RobotConfig::default())
    };
    let error = SerialHardware::open(config).expect_err("refused");
    assert!(matches!(error, SerialError::Handshake { .. }), "{error}");
    assert!(error.to_string().contains("ticks_per_rev"), "{error}");
    let log = device.stop();
    assert!(log.power_changes().iter().all(|change| change.powers == [0; 4]), "nothing moved");
}

/// Runs `fleet robot --hardware serial:PORT` with `args`, expecting it to fail: its stderr.
fn fleet_robot_fails(port: &str, args: &[&str], prefix: &[&str]) -> String {
    let binary = fleet_binary().expect("fleet binary");
    let mut command = match prefix.split_first() {
        Some((program, rest)) => {
            let mut command = Command::new(program);
            command.args(rest).arg(&binary);
            command
        }
        None => Command::new(&binary),
    };
    let hardware = format!("serial:{port}");
    let started = Instant::now();
    let output: Output = command
        .args(["robot", "--hardware", &hardware, "--handshake-timeout-ms", "800"])
        .args(args)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .expect("ran");
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert!(!output.status.success(), "{port}: expected a failure, got {stderr}");
    assert!(started.elapsed() < Duration::from_secs(10), "{port}: a bounded wait");
    stderr
}

#[test]
fn bad_links_get_clear_errors_and_nothing_moves() {
    // Nothing there.
    let stderr = fleet_robot_fails("/dev/ttyNOSUCH9", &[], &[]);
    assert!(stderr.contains("no serial port at /dev/ttyNOSUCH9"), "{stderr}");
    // Not a tty: a plain file, and a character device that is not a terminal.
    let mut file = tempfile::NamedTempFile::new().expect("file");
    file.write_all(b"not a port").expect("write");
    let path = file.path().display().to_string();
    let stderr = fleet_robot_fails(&path, &[], &[]);
    assert!(stderr.contains("is not a serial port (not a tty)"), "{stderr}");
    let stderr = fleet_robot_fails("/dev/null", &[], &[]);
    assert!(stderr.contains("is not a serial port"), "{stderr}");

    // A port nobody answers on: a bounded wait, then what to check.
    let silent = Pty::open(115_200).expect("pty");
    let port = silent.path().display().to_string();
    let stderr = fleet_robot_fails(&port, &[], &[]);
    assert!(
        stderr.contains("no hello from the motor controller") && stderr.contains("powered"),
        "{stderr}"
    );

    // A garbage stream (seeded noise on the line, no zero-delimited valid frame).
    let noise = Pty::open(115_200).expect("pty");
    let port = noise.path().display().to_string();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let noisy = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            use rand::{RngCore, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
            let mut buf = [0u8; 64];
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                rng.fill_bytes(&mut buf);
                let _ = sim_agent::device::pty::write_now(noise.master(), &buf);
                std::thread::sleep(Duration::from_millis(2));
            }
        })
    };
    let stderr = fleet_robot_fails(&port, &[], &[]);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    noisy.join().expect("noise");
    assert!(stderr.contains("bytes arrive but no valid frame"), "{stderr}");

    // The wrong baud rate: the emulated UART garbles both ways; nothing moves.
    let device = emulated_device("r0", Pose2::new(1.0, 1.0, 0.0)).expect("device");
    let port = device.pty_path().display().to_string();
    let stderr = fleet_robot_fails(&port, &["--baud", "9600"], &[]);
    assert!(stderr.contains("at 9600 baud") && stderr.contains("baud rate (--baud)"), "{stderr}");
    let log = device.stop();
    assert!(log.power_changes().iter().all(|change| change.powers == [0; 4]));

    // Another protocol version: refused by name; nothing moves.
    let device = EmulatedDevice::start(DeviceConfig {
        protocol_version: Some(2),
        start: Pose2::new(1.0, 1.0, 0.0),
        ..DeviceConfig::new(robot_id("r0"))
    })
    .expect("device");
    let port = device.pty_path().display().to_string();
    let stderr = fleet_robot_fails(&port, &[], &[]);
    assert!(stderr.contains("speaks link protocol v2, this host speaks v1"), "{stderr}");
    let log = device.stop();
    assert!(log.power_changes().iter().all(|change| change.powers == [0; 4]));

    // A port in use: held by a driver in this process.
    let device = emulated_device("r0", Pose2::new(1.0, 1.0, 0.0)).expect("device");
    let held = open_serial(device.pty_path()).expect("the first opener");
    let port = device.pty_path().display().to_string();
    let stderr = fleet_robot_fails(&port, &[], &[]);
    assert!(stderr.contains("is in use by another process"), "{stderr}");
    drop(held);

    // No permission: a port the user may not open (root without its override of file
    // permissions, as an ordinary user outside the `dialout` group).
    let setpriv = std::path::Path::new("/usr/bin/setpriv");
    if setpriv.exists() && rustix::process::geteuid().is_root() {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(device.pty_path(), std::fs::Permissions::from_mode(0o000))
            .expect("chmod");
        let stderr = fleet_robot_fails(
            &port,
            &[],
            &["/usr/bin/setpriv", "--bounding-set=-dac_override,-dac_read_search", "--"],
        );
        assert!(stderr.contains("permission denied") && stderr.contains("dialout"), "{stderr}");
    } else {
        eprintln!("skipped the permission case: needs root and setpriv");
    }
}

fn goal_to(x_m: f64, y_m: f64, heading_rad: f64) -> serde_json::Value {
    json!({"x_m": x_m, "y_m": y_m, "heading_rad": heading_rad})
}

#[tokio::test(flavor = "multi_thread")]
async fn goals_drive_a_serial_robot_as_accurately_as_a_simulated_one_and_a_silent_one_is_refused() {
    let fleet = TestFleet::start(0).await.expect("coordinator");
    let start = Pose2::new(1.0, 1.0, 0.0);
    let truth_session = fleet.net.client().await.expect("session");
    let device = EmulatedDevice::start(DeviceConfig {
        start,
        session: Some(truth_session.clone()),
        ..DeviceConfig::new(robot_id("s0"))
    })
    .expect("device");
    let proxy = SerialProxy::start(device.pty_path(), FaultConfig::none()).expect("proxy");
    let port = proxy.host_path().to_path_buf();
    let hardware = tokio::task::spawn_blocking(move || open_serial(&port)).await.expect("join");
    let robot = spawn_serial_robot(&fleet.net, "s0", start, hardware.expect("handshake"))
        .await
        .expect("robot");
    let observer = fleet.net.client().await.expect("session");
    let id = robot_id("s0");
    let poses =
        Watch::<Pose>::subscribe(&observer, robot_key(&id, RobotTopic::Pose)).await.expect("poses");
    let truths = Watch::<Pose>::subscribe(&observer, robot_key(&id, RobotTopic::Truth))
        .await
        .expect("truth");
    let statuses = Watch::<RobotStatus>::subscribe(&observer, robot_key(&id, RobotTopic::Status))
        .await
        .expect("status");
    let ticks = Watch::<Ticks>::subscribe(&observer, robot_key(&id, RobotTopic::Ticks))
        .await
        .expect("ticks");
    fleet.wait_state("s0", "online", Duration::from_secs(10)).await.expect("online");

    for (x_m, y_m, heading_rad) in [(2.3, 1.4, 1.2), (1.4, 2.5, -2.0), (1.0, 1.0, 0.0)] {
        let accepted =
            fleet.api.post_goal("s0", goal_to(x_m, y_m, heading_rad)).await.expect("goal");
        assert_eq!(accepted.robot_id, id);
        let ended = fleet.wait_goal_terminal("s0", Duration::from_secs(20)).await.expect("ended");
        assert_eq!(serde_json::to_value(ended.state).expect("state"), "succeeded", "{ended:?}");
        tokio::time::sleep(Duration::from_millis(300)).await;
        let truth = device.truth().pose;
        let estimate = poses.latest().expect("a pose");
        let error_m = (truth.x_m - estimate.x_m).hypot(truth.y_m - estimate.y_m);
        let error_rad = heading_error_rad(truth.heading_rad, estimate.heading_rad);
        assert!(
            error_m < 0.01 && error_rad < 1f64.to_radians(),
            "odometry {estimate:?} vs truth {truth:?}"
        );
        println!(
            "goal ({x_m}, {y_m}): odometry vs truth {:.1} mm, {:.2}°",
            error_m * 1e3,
            error_rad.to_degrees()
        );
        let reached_m = (truth.x_m - x_m).hypot(truth.y_m - y_m);
        assert!(reached_m < 0.05 + 0.01, "truth {truth:?} vs goal ({x_m}, {y_m})");
    }
    // The controller's truth reaches zenoh, and the ticks over serial carry its clock.
    let truth = truths.latest().expect("truth on zenoh");
    assert!(
        moved_m(device.truth().pose, Pose2::new(truth.x_m, truth.y_m, truth.heading_rad)) < 0.01
    );
    let tick = ticks.latest().expect("ticks over serial");
    assert!(tick.device_time_us.is_some() && tick.dt_s > 0.005 && tick.dt_s < 0.06, "{tick:?}");
    let status = statuses.latest().expect("status");
    let hardware = status.hardware.expect("the link in the status");
    assert_eq!((hardware.kind.as_str(), hardware.connected), ("serial", true));
    assert_eq!(hardware.firmware.as_deref(), Some(sim_agent::device::FIRMWARE_NAME));

    // The line is cut: the status names the fault, and the coordinator refuses goals with a
    // 409 that names the robot.
    proxy.cut(true);
    statuses
        .wait_for(Duration::from_secs(2), "a status naming the fault", |s| {
            s.hardware_fault.is_some()
        })
        .await
        .expect("fault in status");
    let refused =
        tests::fleet::poll_api(Duration::from_secs(3), "the goal refused".into(), || async {
            let reply = fleet.api.post("/api/robots/s0/goal", &goal_to(2.0, 2.0, 0.0)).await?;
            Ok((reply.status == 409).then_some(reply))
        })
        .await
        .expect("409");
    assert_eq!(refused.body["error"], "hardware_fault", "{:?}", refused.body);
    let detail = refused.body["detail"].as_str().unwrap_or_default();
    assert!(
        detail.contains("`s0`") && detail.contains("sent nothing valid for 100 ms"),
        "{detail}"
    );
    proxy.cut(false);
    statuses
        .wait_for(Duration::from_secs(2), "the fault cleared", |s| {
            s.hardware_fault.is_none()
                && s.hardware.as_ref().is_some_and(|h| h.connected && h.reconnects >= 1)
        })
        .await
        .expect("cleared");
    tests::fleet::poll_api(Duration::from_secs(3), "a goal accepted again".into(), || async {
        let reply = fleet.api.post("/api/robots/s0/goal", &goal_to(1.5, 1.5, 0.0)).await?;
        Ok((reply.status == 202).then_some(()))
    })
    .await
    .expect("accepted again");

    robot.stop().await.expect("stopped");
    drop(proxy);
    let _ = device.stop();
    truth_session.close().await.expect("close");
    observer.close().await.expect("close");
    fleet.stop().await.expect("fleet stopped");
}

#[tokio::test(flavor = "multi_thread")]
async fn sigkill_of_fleet_robot_stops_the_controllers_motors_within_its_watchdog() {
    let net = tests::net::TestNet::start().await.expect("router");
    let device = emulated_device("k0", Pose2::new(1.0, 1.0, 0.0)).expect("device");
    let hardware = format!("serial:{}", device.pty_path().display());
    let process = FleetProcess::spawn(
        "fleet robot",
        &[
            "robot",
            "--id",
            "k0",
            "--hardware",
            &hardware,
            "--mode",
            "client",
            "--connect",
            net.endpoint(),
        ],
    )
    .expect("spawned");
    let sender = net.client().await.expect("session");
    let goals = tests::GoalStream::start(
        sender.clone(),
        robot_id("k0"),
        tests::robot_goal(0.0, 0.3, 0.0),
        tests::GOAL_PERIOD,
    );
    let driving_since = Instant::now();
    while device.log(|log| log.powers()) == [0; 4] {
        assert!(driving_since.elapsed() < Duration::from_secs(20), "the robot never drove");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // Driving a little longer, then killed mid-drive.
    tokio::time::sleep(Duration::from_millis(250)).await;
    assert_ne!(device.log(|log| log.powers()), [0; 4], "driving when killed");
    let killed_at = Instant::now();
    process.kill().expect("SIGKILL");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (stopped, last_frame) =
        device.log(|log| (log.stopped_after(killed_at), log.last_host_frame()));
    let stopped = stopped.expect("the controller stopped its motors");
    let after = stopped - killed_at;
    // Its watchdog: 100 ms after the last frame, which came at most one 25 ms frame before
    // the kill.
    assert!(after <= Duration::from_millis(100 + 25), "stopped {after:?} after the kill");
    println!("SIGKILL of fleet robot: the controller's motors at zero {after:?} after it");
    let last_frame = last_frame.expect("frames");
    assert!(stopped - last_frame >= Duration::from_millis(100), "not before its watchdog");
    goals.stop().await.expect("goals");
    sender.close().await.expect("close");
    net.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn fleet_robot_drives_fleet_device_sim_through_its_pty_and_both_stop_at_sigterm() {
    let net = tests::net::TestNet::start().await.expect("router");
    let zenoh = ["--mode", "client", "--connect", net.endpoint()];
    let mut device_sim = Command::new(fleet_binary().expect("fleet"))
        .args([&["device-sim", "--id", "d0", "--x-m", "1.0", "--y-m", "1.0"][..], &zenoh].concat())
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .spawn()
        .expect("device-sim");
    let stdout = device_sim.stdout.take().expect("stdout");
    let mut first = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(stdout), &mut first).expect("line");
    let pty = first.trim().strip_prefix("pty: ").unwrap_or_else(|| panic!("first line: {first:?}"));
    assert!(pty.starts_with("/dev/pts/"), "{first}");
    let hardware = format!("serial:{pty}");
    let robot = FleetProcess::spawn(
        "fleet robot",
        &[
            &["robot", "--id", "d0", "--x-m", "1.0", "--y-m", "1.0", "--hardware", &hardware][..],
            &zenoh,
        ]
        .concat(),
    )
    .expect("robot");
    let observer = net.client().await.expect("session");
    let id = robot_id("d0");
    let truths = Watch::<Pose>::subscribe(&observer, robot_key(&id, RobotTopic::Truth))
        .await
        .expect("truth");
    let poses =
        Watch::<Pose>::subscribe(&observer, robot_key(&id, RobotTopic::Pose)).await.expect("pose");
    let goals = tests::GoalStream::start(
        observer.clone(),
        id.clone(),
        tests::floor_goal(0.0, 0.3, 0.0),
        tests::GOAL_PERIOD,
    );
    truths
        .wait_for(Duration::from_secs(15), "the emulated body moving along +y", |truth| {
            truth.y_m > 1.4
        })
        .await
        .expect("driven through the pty");
    goals.stop().await.expect("goals");
    tokio::time::sleep(Duration::from_millis(400)).await;
    let (truth, pose) = (truths.latest().expect("truth"), poses.latest().expect("pose"));
    assert!((truth.x_m - pose.x_m).hypot(truth.y_m - pose.y_m) < 0.01, "{pose:?} vs {truth:?}");
    let (status, _) = robot.terminate(Duration::from_secs(5)).await.expect("robot stopped");
    assert!(status.success(), "fleet robot: {status}");
    let pid = device_sim.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().expect("kill").success());
    let status = device_sim.wait().expect("device-sim");
    assert!(status.success(), "fleet device-sim: {status}");
    observer.close().await.expect("close");
    net.close().await.expect("close");
}

#[tokio::test(flavor = "multi_thread")]
async fn fleet_demo_runs_its_robots_through_emulated_serial_links() {
    let http = tests::process::free_http_addr().expect("addr");
    let http_text = http.to_string();
    let _demo = FleetProcess::spawn(
        "demo",
        &["demo", "--hardware", "serial-sim", "--robots", "2", "--http", &http_text],
    )
    .expect("demo");
    let api = tests::fleet::Api::new(http, None);
    let views = tests::fleet::poll_api(
        Duration::from_secs(30),
        "both robots online over serial".into(),
        || async {
            let Ok(views) = api.robots().await else { return Ok(None) };
            let serial = |view: &proto::RobotView| {
                view.status
                    .as_ref()
                    .and_then(|status| status.hardware.as_ref())
                    .is_some_and(|h| h.kind == "serial" && h.connected)
            };
            Ok((views.len() == 2 && views.iter().all(serial)).then_some(views))
        },
    )
    .await
    .expect("online");
    let start = views[0].pose.clone().expect("pose");
    api.post_goal("r0", goal_to(start.x_m + 0.5, start.y_m, 0.0)).await.expect("goal");
    let ended =
        tests::fleet::poll_api(Duration::from_secs(20), "r0's goal to end".into(), || async {
            let goal = api.goal("r0").await?;
            Ok(goal.state.is_terminal().then_some(goal))
        })
        .await
        .expect("ended");
    assert_eq!(serde_json::to_value(ended.state).expect("state"), "succeeded", "{ended:?}");
}
