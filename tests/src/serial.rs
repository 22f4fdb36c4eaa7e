//! Robots on a serial link in the test process: the robot loop's core over
//! `robot::SerialHardware`, against an emulated motor controller
//! (`sim_agent::device::EmulatedDevice`) behind a real pseudo-terminal, optionally through a
//! [`crate::serial_proxy::SerialProxy`].
//!
//! [`SerialLoop`] steps the loop itself at 25 ms on the calling thread (no zenoh), and keeps
//! every [`robot::TickOutput`], so a test can compare what the host integrated with what the
//! device sent. [`spawn_serial_robot`] runs the real robot service (`robot::run`) instead.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use drive::{Odometry, Pose2};
use proto::{RobotConfig, RobotId};
use robot::{
    CoreConfig, Hardware, HardwareFault, RobotCore, RobotServiceConfig, SerialConfig,
    SerialHardware, TickOutput, tick_with,
};
use sim_agent::device::{DeviceConfig, DeviceLog, EmulatedDevice};
use tokio_util::sync::CancellationToken;

use crate::net::TestNet;
use crate::robots::RobotHandle;

/// The robot loop's period.
pub const LOOP_PERIOD: Duration = Duration::from_millis(25);

/// An emulated controller for robot `id` at `start` (default robot, default physics).
pub fn emulated_device(id: &str, start: Pose2) -> anyhow::Result<EmulatedDevice> {
    Ok(EmulatedDevice::start(DeviceConfig { start, ..DeviceConfig::new(RobotId::new(id)?) })?)
}

/// The serial driver on `port` for the default robot.
pub fn open_serial(port: &Path) -> anyhow::Result<SerialHardware> {
    let config = SerialConfig::new(port, &RobotConfig::default());
    SerialHardware::open(config).with_context(|| format!("opening {}", port.display()))
}

/// The robot loop's core over a serial driver, stepped by the test in real time.
pub struct SerialLoop {
    /// The driver.
    pub hardware: SerialHardware,
    /// The loop's core.
    pub core: RobotCore,
    /// Every tick's output, in order.
    pub outputs: Vec<TickOutput>,
    /// Every tick's read result: `Err` while the hardware reported a fault.
    pub faults: Vec<(Instant, Option<HardwareFault>)>,
    began: Instant,
    next: Instant,
    seq: u64,
}

impl SerialLoop {
    /// The core at `start` over `hardware`.
    pub fn new(hardware: SerialHardware, start: Pose2) -> anyhow::Result<SerialLoop> {
        let wire = RobotConfig::default();
        let drive = robot::drive_config(&wire)?;
        let core = RobotCore::new(CoreConfig::from_robot_config(&wire, drive), start);
        let now = Instant::now();
        Ok(SerialLoop {
            hardware,
            core,
            outputs: Vec::new(),
            faults: Vec::new(),
            began: now,
            next: now,
            seq: 0,
        })
    }

    /// One loop, paced to [`LOOP_PERIOD`]: offers a robot-frame velocity goal (when given),
    /// reads, ticks, writes.
    pub fn step(&mut self, goal: Option<[f64; 3]>) -> TickOutput {
        let now = Instant::now();
        if self.next > now {
            std::thread::sleep(self.next - now);
        }
        self.next += LOOP_PERIOD;
        let now_s = self.began.elapsed().as_secs_f64();
        if let Some([vx, vy, omega]) = goal {
            self.seq += 1;
            let goal = proto::VelocityGoal { seq: self.seq, ..crate::robot_goal(vx, vy, omega) };
            // Refused while the hardware is faulted: the loop then holds the motors at zero.
            let _ = self.core.offer_goal(&goal, now_s);
        }
        let out = tick_with(&mut self.core, &mut self.hardware, now_s, LOOP_PERIOD.as_secs_f64());
        self.outputs.push(out);
        self.faults.push((Instant::now(), self.core.hardware_fault().cloned()));
        out
    }

    /// Runs `n` loops with `goal`.
    pub fn run(&mut self, n: usize, goal: Option<[f64; 3]>) {
        for _ in 0..n {
            self.step(goal);
        }
    }

    /// Steps with `goal` until `done` holds for the core, at most `timeout`; how long it took.
    pub fn run_until(
        &mut self,
        timeout: Duration,
        goal: Option<[f64; 3]>,
        mut done: impl FnMut(&RobotCore) -> bool,
    ) -> anyhow::Result<Duration> {
        let started = Instant::now();
        while !done(&self.core) {
            anyhow::ensure!(started.elapsed() < timeout, "not within {timeout:?}");
            self.step(goal);
        }
        Ok(started.elapsed())
    }

    /// The link's state as the robot's status would report it.
    pub fn link(&self) -> proto::HardwareStatus {
        self.hardware.link_status().unwrap_or_default()
    }
}

/// What the host's ticks say against what the device sent: each reading's deltas must be
/// the difference of the device's counts at the two samples it spans.
#[derive(Debug, Clone, PartialEq)]
pub struct TickAudit {
    /// Readings that ended at a sample the device sent.
    pub readings: usize,
    /// Readings whose end sample the device never sent (must be 0).
    pub unknown_samples: usize,
    /// Readings whose deltas differ from the device's counts (must be 0).
    pub wrong_deltas: usize,
    /// The ticks the host counted per wheel, summed.
    pub host_ticks: [i64; 4],
    /// The device's counts at the last reading's sample minus at the first reading's start.
    pub device_ticks: [i64; 4],
    /// The odometry of the device's counts at the samples the host used, from `start`,
    /// against the host's pose: the largest difference of x, y (m) and heading (rad).
    pub odometry_error: f64,
}

/// Audits `outputs` (a [`SerialLoop`]'s) against the device's `log`: every reading that
/// carries a device time must end at a sample the device sent, and its deltas must be the
/// difference of that sample's counts and the previous reading's.
pub fn audit_ticks(
    outputs: &[TickOutput],
    log: &DeviceLog,
    start: Pose2,
    host_pose: Pose2,
) -> TickAudit {
    let counts_at = |time_us: u32| {
        log.samples().iter().rev().find(|sample| sample.time_us == time_us).map(|s| s.counts)
    };
    let drive = robot::drive_config(&RobotConfig::default()).unwrap_or_default();
    let mut odometry = Odometry::new(drive, drive::Integrator::Exact, start);
    let mut audit = TickAudit {
        readings: 0,
        unknown_samples: 0,
        wrong_deltas: 0,
        host_ticks: [0; 4],
        device_ticks: [0; 4],
        odometry_error: 0.0,
    };
    let mut previous: Option<[i32; 4]> = None;
    let mut first: Option<[i32; 4]> = None;
    let mut last: Option<[i32; 4]> = None;
    for out in outputs {
        for (sum, delta) in audit.host_ticks.iter_mut().zip(out.ticks) {
            *sum += i64::from(delta);
        }
        let Some(time_us) = out.device_time_us else { continue };
        audit.readings += 1;
        let Some(counts) = counts_at(time_us) else {
            audit.unknown_samples += 1;
            continue;
        };
        // The first reading's start is its end minus its deltas.
        let before = previous.unwrap_or_else(|| {
            let mut before = counts;
            for (b, d) in before.iter_mut().zip(out.ticks) {
                *b = b.wrapping_sub(d);
            }
            before
        });
        first.get_or_insert(before);
        let expected: Vec<i32> =
            counts.iter().zip(before).map(|(now, then)| now.wrapping_sub(then)).collect();
        if expected != out.ticks {
            audit.wrong_deltas += 1;
        }
        let mut deltas = [0; 4];
        deltas.copy_from_slice(&expected);
        odometry.update(deltas, out.sample_dt_s);
        previous = Some(counts);
        last = Some(counts);
    }
    if let (Some(first), Some(last)) = (first, last) {
        for (wheel, ticks) in audit.device_ticks.iter_mut().enumerate() {
            *ticks = i64::from(last[wheel].wrapping_sub(first[wheel]));
        }
    }
    let pose = odometry.pose();
    audit.odometry_error = (pose.x_m - host_pose.x_m)
        .abs()
        .max((pose.y_m - host_pose.y_m).abs())
        .max(drive::wrap_angle_rad(pose.heading_rad - host_pose.heading_rad).abs());
    audit
}

/// The real robot service over `hardware` on a client session of `net`, in a task.
pub async fn spawn_serial_robot(
    net: &TestNet,
    id: &str,
    start: Pose2,
    hardware: SerialHardware,
) -> anyhow::Result<RobotHandle> {
    let session = net.client().await?;
    let config = RobotServiceConfig {
        start_pose: start,
        publish_ticks: true,
        ..RobotServiceConfig::new(RobotId::new(id)?)
    };
    let shutdown = CancellationToken::new();
    let task = tokio::spawn(robot::run(config, session.clone(), hardware, shutdown.clone()));
    RobotHandle::ready(net, id, session, shutdown, task).await
}
