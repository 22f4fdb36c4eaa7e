//! The emulated device through real pseudo-terminals, from a host's side.

use std::fs::File;
use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use proto::{Pose, RobotConfig, RobotId, RobotTopic, robot_key};
use transport::SessionOptions;
use xdrive_link::frame::state;
use xdrive_link::{HandshakeError, HostConfig, HostLink, Inputs, MAX_FRAME_LEN, Name, WATCHDOG_MS};

use super::*;

/// Powers the test host sends, in the robot configuration's units (of ±127).
const POWER: f64 = 60.0;
/// How often the test host sends powers (the robot loop's period).
const HOST_PERIOD: Duration = Duration::from_millis(25);

fn id() -> RobotId {
    RobotId::new("r0").expect("id")
}

fn start(config: DeviceConfig) -> EmulatedDevice {
    EmulatedDevice::start(config).expect("device starts")
}

/// A host at the other end of the pty: the port, the host side of the protocol, and the raw
/// bytes it has read.
struct Host {
    port: File,
    link: HostLink,
    received_bytes: usize,
}

impl Host {
    fn open(path: &Path, baud: u32) -> Host {
        let port = pty::open_serial(path, baud).expect("open the pty slave");
        let counts_per_rev = device_info(&RobotConfig::default()).counts_per_rev;
        let link = HostLink::new(HostConfig { host_name: Name::new("test host"), counts_per_rev });
        Host { port, link, received_bytes: 0 }
    }

    fn send(&mut self, bytes: &[u8]) {
        let deadline = Instant::now() + Duration::from_secs(1);
        let mut rest = bytes;
        while !rest.is_empty() {
            match self.port.write(rest) {
                Ok(n) => rest = &rest[n..],
                Err(error) if error.kind() == ErrorKind::WouldBlock => {
                    assert!(Instant::now() < deadline, "the pty takes no bytes");
                    std::thread::sleep(Duration::from_millis(1));
                }
                Err(error) => panic!("writing the pty: {error}"),
            }
        }
    }

    fn send_hello(&mut self) {
        let mut out = [0u8; MAX_FRAME_LEN];
        let frame = self.link.hello_frame(&mut out).expect("hello").to_vec();
        self.send(&frame);
    }

    fn send_powers(&mut self, powers: [f64; 4]) {
        let mut out = [0u8; MAX_FRAME_LEN];
        let max_power = RobotConfig::default().max_power;
        let frame = self.link.powers_frame(powers, max_power, &mut out).expect("session").to_vec();
        self.send(&frame);
    }

    /// Reads everything there is now; returns the valid frames it completed.
    fn pump(&mut self) -> usize {
        let mut buf = [0u8; 512];
        let mut frames = 0;
        loop {
            match self.port.read(&mut buf) {
                Ok(0) => return frames,
                Ok(n) => {
                    self.received_bytes += n;
                    frames += self.link.push_bytes(&buf[..n]);
                }
                Err(error) if error.kind() == ErrorKind::WouldBlock => return frames,
                Err(error) => panic!("reading the pty: {error}"),
            }
        }
    }

    /// Reads for `duration`.
    fn pump_for(&mut self, duration: Duration) -> usize {
        let end = Instant::now() + duration;
        let mut frames = 0;
        while Instant::now() < end {
            frames += self.pump();
            std::thread::sleep(Duration::from_millis(1));
        }
        frames
    }

    /// Says hello every 100 ms until the device answers (accepted or refused) or `timeout`.
    fn handshake(&mut self, timeout: Duration) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            self.send_hello();
            let answer_by = Instant::now() + Duration::from_millis(100);
            while Instant::now() < answer_by {
                self.pump();
                if self.link.device().is_some() || self.link.refused().is_some() {
                    return true;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        false
    }

    /// Sends `powers` every [`HOST_PERIOD`] for `duration`, reading as it goes; returns the
    /// encoder deltas summed.
    fn drive(&mut self, powers: [f64; 4], duration: Duration) -> [i64; 4] {
        let end = Instant::now() + duration;
        let mut sum = [0i64; 4];
        while Instant::now() < end {
            self.send_powers(powers);
            let next = Instant::now() + HOST_PERIOD;
            while Instant::now() < next {
                self.pump();
                while let Some(reading) = self.link.take_reading() {
                    for (total, delta) in sum.iter_mut().zip(reading.deltas) {
                        *total += i64::from(delta);
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        sum
    }
}

#[test]
fn a_host_sees_its_own_line_speed_on_the_master() {
    let pty = pty::Pty::open(DEFAULT_BAUD).expect("pty");
    assert_eq!(pty.line_speed().expect("speed"), DEFAULT_BAUD);
    let port = pty::open_serial(pty.path(), 9_600).expect("open the slave");
    assert_eq!(pty.line_speed().expect("speed"), 9_600, "the slave's termios, read on the master");
    drop(port);
    // The slave held by the pair keeps the master readable: no EIO with no host.
    let mut buf = [0u8; 16];
    assert_eq!(pty::read_now(pty.master(), &mut buf).expect("no EIO"), 0);
}

#[test]
fn device_info_rounds_the_ticks_per_rev() {
    let info = device_info(&RobotConfig::default());
    assert_eq!(info.counts_per_rev, 627, "627.2 ticks per rev");
    assert_eq!(info.firmware_name.as_str(), FIRMWARE_NAME);
    assert_eq!((info.power_max, info.sample_period_us), (POWER_MAX, SAMPLE_PERIOD_US));
    assert_ne!(info.boot_id, 0, "a power-up the host can recognise");
    assert_ne!(info.boot_id, device_info(&RobotConfig::default()).boot_id, "a new power-up");
}

/// A host says hello, drives the motors: the counts move by about the wheels' travel, the
/// truth moves, samples come every 10 ms, and stopping the device stops its motors.
#[test]
fn device_handshake_powers_move_counts_and_truth() {
    let device = start(DeviceConfig::new(id()));
    let mut host = Host::open(device.pty_path(), DEFAULT_BAUD);
    assert!(host.handshake(Duration::from_secs(2)), "no answer to the hello");
    let hello = *host.link.device().expect("accepted");
    assert_eq!(hello.firmware_name.as_str(), FIRMWARE_NAME);
    assert_eq!((hello.power_max, hello.counts_per_rev), (POWER_MAX, 627));
    let before = device.truth().pose;
    let started = Instant::now();
    let sum = host.drive([POWER; 4], Duration::from_millis(800));
    let elapsed_s = started.elapsed().as_secs_f64();
    // All four forward: the robot spins counter-clockwise on the spot.
    assert!(sum.iter().all(|ticks| *ticks > 200), "{sum:?}");
    let after = device.truth().pose;
    assert!(after.heading_rad - before.heading_rad > 0.3, "{before:?} → {after:?}");
    assert!((after.x_m - before.x_m).hypot(after.y_m - before.y_m) < 0.05, "spins in place");
    let log = device.log_snapshot();
    let device_power = (POWER * f64::from(POWER_MAX) / RobotConfig::default().max_power) as i16;
    assert!(log.power_changes().iter().any(|change| change.powers == [device_power; 4]));
    let samples = log.samples().len() as f64;
    assert!(samples > 0.7 * elapsed_s * 100.0, "{samples} samples in {elapsed_s} s");
    assert!(log.samples().iter().all(|sample| sample.state & state::ARMED != 0));
    assert_eq!(log.line(), LineState { device_baud: DEFAULT_BAUD, host_baud: DEFAULT_BAUD });
    assert!(log.counters().applied > 20, "{:?}", log.counters());
    let last = device.stop();
    assert_eq!(last.powers(), [0; 4], "stopped with its motors off");
}

/// A host that falls silent: the motors are at zero within the watchdog period and a few
/// ms of the last valid frame, and the host sees the trip.
#[test]
fn device_watchdog_stops_the_motors_of_a_silent_host() {
    let device = start(DeviceConfig::new(id()));
    let mut host = Host::open(device.pty_path(), DEFAULT_BAUD);
    assert!(host.handshake(Duration::from_secs(2)));
    host.drive([POWER; 4], Duration::from_millis(300));
    host.pump_for(Duration::from_millis(300));
    let log = device.log_snapshot();
    let last_frame = log.last_host_frame().expect("frames from the host");
    let stopped = log.stopped_after(last_frame).expect("the motors stopped");
    let silent = stopped - last_frame;
    eprintln!("motors at zero {silent:?} after the host's last frame");
    let watchdog = Duration::from_millis(u64::from(WATCHDOG_MS));
    assert!(silent >= watchdog - Duration::from_millis(1), "stopped after {silent:?}");
    assert!(silent <= watchdog + Duration::from_millis(10), "stopped after {silent:?}");
    assert_eq!(log.counters().watchdog_trips, 1);
    assert!(host.link.disarmed(), "the samples say the device is no longer armed");
    let newest = host.link.newest().expect("samples");
    assert_ne!(newest.state & state::WATCHDOG_TRIPPED, 0);
}

/// A host at 9600 baud on a 115 200 baud device: its hellos arrive as garbage (zeros) and
/// go unanswered. At the right speed the handshake works; switching back, the device's samples
/// reach the host as garbage.
#[test]
fn device_at_the_wrong_baud_gives_no_valid_frames() {
    let device = start(DeviceConfig::new(id()));
    let mut host = Host::open(device.pty_path(), 9_600);
    assert!(!host.handshake(Duration::from_millis(500)), "answered at the wrong speed");
    assert_eq!(host.link.counters().frames, 0);
    let log = device.log_snapshot();
    assert!(log.line().mismatch(), "{:?}", log.line());
    // Every one of the host's bits lasts twelve of the device's: each low bit reads as a
    // zero character (a framing error), so the device sees only empty frames.
    assert_eq!((log.host_frames(), log.hellos_sent()), (0, 0));
    assert_eq!(log.counters().applied + log.counters().ignored, 0);

    pty::set_speed(&host.port, DEFAULT_BAUD).expect("speed");
    assert!(host.handshake(Duration::from_secs(2)), "no handshake at the right speed");
    host.pump_for(Duration::from_millis(100));
    assert!(host.link.newest().is_some());
    pty::set_speed(&host.port, 9_600).expect("speed");
    // What was already on its way (the line discipline's queue) may still arrive intact.
    host.pump_for(Duration::from_millis(50));
    let (frames, bytes) = (host.link.counters().frames, host.received_bytes);
    host.pump_for(Duration::from_millis(400));
    assert_eq!(host.link.counters().frames, frames, "a valid frame at the wrong speed");
    assert!(host.received_bytes > bytes, "the samples still arrive, garbled");
}

/// A device told to speak v2: its hello says so and refuses the host's, and no samples
/// follow.
#[test]
fn device_version_override_speaks_another_version() {
    let config = DeviceConfig { protocol_version: Some(2), ..DeviceConfig::new(id()) };
    let device = start(config);
    let mut host = Host::open(device.pty_path(), DEFAULT_BAUD);
    assert!(host.handshake(Duration::from_secs(2)));
    assert_eq!(host.link.refused(), Some(HandshakeError::Version { device: 2 }));
    host.pump_for(Duration::from_millis(100));
    assert!(host.link.newest().is_none());
    let log = device.stop();
    assert!(log.samples().is_empty());
    assert_eq!(log.hellos_sent(), 1);
}

/// The e-stop input holds the motors at zero and shows in the samples, with the supply
/// voltage.
#[test]
fn device_estop_input_holds_the_motors() {
    let device = start(DeviceConfig::new(id()));
    let mut host = Host::open(device.pty_path(), DEFAULT_BAUD);
    assert!(host.handshake(Duration::from_secs(2)));
    host.drive([POWER; 4], Duration::from_millis(100));
    assert_ne!(device.log(DeviceLog::powers), [0; 4]);
    device.set_inputs(Inputs { estop: true, fault_code: 0, supply_mv: 11_900 });
    host.drive([POWER; 4], Duration::from_millis(100));
    assert_eq!(device.log(DeviceLog::powers), [0; 4]);
    let newest = host.link.newest().expect("samples");
    assert_ne!(newest.state & state::ESTOP_INPUT, 0);
    assert_eq!(newest.supply_mv, 11_900);
}

/// The ground truth on `…/truth` at 40 Hz, as JSON.
#[tokio::test(flavor = "multi_thread")]
async fn device_publishes_the_truth() {
    let endpoint = transport::free_loopback_endpoint().expect("endpoint");
    let router = SessionOptions::router(endpoint.clone()).open().await.expect("router");
    let client = SessionOptions::client(endpoint).open().await.expect("client");
    let (sender, receiver) = std::sync::mpsc::channel();
    let _subscriber = router
        .declare_subscriber(robot_key(&id(), RobotTopic::Truth))
        .callback(move |sample| {
            let _ = sender.send((
                sample.encoding().clone(),
                proto::decode::<Pose>(&sample.payload().to_bytes()),
            ));
        })
        .await
        .expect("subscriber");
    let device = start(DeviceConfig { session: Some(client.clone()), ..DeviceConfig::new(id()) });
    // The first one may take a moment (the client's routes); then count a second's worth.
    let (encoding, first) = receiver.recv_timeout(Duration::from_secs(5)).expect("a truth");
    assert_eq!(encoding, Encoding::APPLICATION_JSON);
    let first = first.expect("a pose");
    assert_eq!(first.robot_id, id());
    assert!((first.x_m - 0.5).abs() < 1e-9 && (first.y_m - 0.5).abs() < 1e-9, "{first:?}");
    while receiver.try_recv().is_ok() {}
    tokio::time::sleep(Duration::from_secs(1)).await;
    let count = receiver.try_iter().count();
    assert!((30..=50).contains(&count), "{count} truths in 1 s");
    device.stop();
    client.close().await.expect("close");
    router.close().await.expect("close");
}
