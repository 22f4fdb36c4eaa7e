//! The Rust host against `tests/python/doc_device.py`, a device written from
//! `docs/serial-link.md` alone: the document's vectors, a handshake (refused, then
//! accepted), powers moving the counts the commanded way across the wraps of the counts and
//! the clock, the watchdog trip and the recovery, over pipes and over a pseudo-terminal.
//! Skipped, with a notice, when `python3` is not on PATH.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use xdrive_link::frame::state;
use xdrive_link::{HandshakeError, HostConfig, HostLink, MAX_FRAME_LEN, Name};

fn script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/python/doc_device.py")
}

fn doc() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/serial-link.md")
}

/// `python3`, or `None` (with a notice) when it is not on PATH.
fn python() -> Option<Command> {
    match Command::new("python3").arg("--version").output() {
        Ok(out) if out.status.success() => Some(Command::new("python3")),
        _ => {
            eprintln!(
                "NOTICE: python3 is not on PATH: skipping the doc_device.py interoperability test"
            );
            None
        }
    }
}

/// Reads `reader` on a thread, chunk by chunk, until it ends or fails.
fn spawn_reader(mut reader: impl Read + Send + 'static) -> Receiver<Vec<u8>> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        loop {
            match reader.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    if tx.send(buf[..n].to_vec()).is_err() {
                        break;
                    }
                }
            }
        }
    });
    rx
}

fn config(counts_per_rev: u32) -> HostConfig {
    HostConfig { host_name: Name::new("rust-test"), counts_per_rev }
}

/// The Rust host on one end of a byte stream to the Python device.
struct Host {
    link: HostLink,
    rx: Receiver<Vec<u8>>,
    tx: Box<dyn Write>,
    last_rx: Instant,
}

impl Host {
    fn send(&mut self, frame: &[u8]) {
        self.tx.write_all(frame).expect("write to the device");
        self.tx.flush().expect("flush");
    }

    /// Takes what arrived within `wait`.
    fn pump(&mut self, wait: Duration) {
        let deadline = Instant::now() + wait;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.rx.recv_timeout(left) {
                Ok(bytes) => {
                    if self.link.push_bytes(&bytes) > 0 {
                        self.last_rx = Instant::now();
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => break,
                Err(mpsc::RecvTimeoutError::Disconnected) => panic!("the device closed its output"),
            }
        }
    }

    /// A hello every 150 ms until it is answered (5 s at most).
    fn handshake(&mut self) -> Result<(), HandshakeError> {
        self.link.restart();
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(5) {
            let mut out = [0; MAX_FRAME_LEN];
            let frame = self.link.hello_frame(&mut out).expect("fits").to_vec();
            self.send(&frame);
            let sent = Instant::now();
            while sent.elapsed() < Duration::from_millis(150) {
                self.pump(Duration::from_millis(5));
                if let Some(error) = self.link.refused() {
                    return Err(error);
                }
                if self.link.device().is_some() && self.link.newest().is_some() {
                    return Ok(());
                }
            }
        }
        panic!("the device never answered a hello");
    }

    /// Powers every 25 ms for `duration`, like the robot's loop (a new hello when the device
    /// disarms or falls silent); returns the ticks differenced per wheel.
    fn drive(&mut self, powers: [f64; 4], duration: Duration) -> [i64; 4] {
        let mut sums = [0i64; 4];
        let start = Instant::now();
        while start.elapsed() < duration {
            if self.link.disarmed() || self.last_rx.elapsed() > Duration::from_millis(100) {
                eprintln!("the device disarmed or fell silent (a loaded machine?): hello again");
                self.handshake().expect("accepted again");
            }
            let mut out = [0; MAX_FRAME_LEN];
            let frame = self.link.powers_frame(powers, 1.0, &mut out).expect("a session").to_vec();
            self.send(&frame);
            self.pump(Duration::from_millis(25));
            if let Some(reading) = self.link.take_reading() {
                for (sum, delta) in sums.iter_mut().zip(reading.deltas) {
                    *sum += i64::from(delta);
                }
            }
        }
        sums
    }

    /// Refused with a wrong counts_per_rev, accepted with the right one; then the counts
    /// follow the commanded powers, the watchdog trips in silence, and a hello recovers.
    fn exercise(&mut self) {
        let link = std::mem::replace(&mut self.link, HostLink::new(config(360)));
        // The host names both values (it checks what the device says of itself first).
        assert_eq!(self.handshake(), Err(HandshakeError::CountsPerRev { device: 900, host: 360 }));
        self.link = link;
        self.handshake().expect("accepted");
        let device = *self.link.device().expect("a device");
        assert_eq!(device.firmware_name.as_str(), "doc_device.py 1");
        assert_eq!(
            (device.counts_per_rev, device.power_max, device.sample_period_us),
            (900, 127, 10_000)
        );
        let first = *self.link.newest().expect("the first sample");
        assert_eq!(first.state, state::ARMED);
        assert_eq!(first.applied_seq, 0);

        // Forward on 0 and 2, backward on 1 and 3, at full and half power: the wheels
        // (900 counts per revolution per second at full power) count accordingly.
        let sums = self.drive([1.0, -1.0, 0.5, -0.5], Duration::from_millis(1500));
        eprintln!("ticks in 1.5 s: {sums:?}");
        assert!(sums[0] > 600 && sums[1] < -600, "{sums:?}");
        assert!(sums[2] > 300 && sums[3] < -300, "{sums:?}");
        assert!(sums[0] > sums[2] && sums[1] < sums[3], "full power turns faster: {sums:?}");
        let newest = *self.link.newest().expect("samples");
        assert!(newest.applied_seq > 20, "{newest:?}");
        assert_eq!(newest.bad_frames, 0, "the device dropped none of the host's frames");
        let counters = self.link.counters();
        assert_eq!(counters.bad_frames, 0, "the host dropped none of the device's frames");
        assert!(counters.frames > 100, "{counters:?}");

        // Silence: the device trips, stops and says so.
        self.pump(Duration::from_millis(300));
        assert!(self.link.disarmed());
        let tripped = *self.link.newest().expect("samples");
        assert_eq!(tripped.state, state::WATCHDOG_TRIPPED, "{tripped:?}");
        assert!(tripped.watchdog_trips >= 1);
        self.link.take_reading();
        self.pump(Duration::from_millis(100));
        let still = self.link.take_reading().expect("samples keep coming");
        assert_eq!(still.deltas, [0; 4], "stopped after the trip");

        // A new hello: a new session, armed again, the trip no longer flagged.
        self.handshake().expect("accepted again");
        let sample = *self.link.newest().expect("the first sample");
        assert_eq!(sample.state, state::ARMED);
        let sums = self.drive([-1.0, 1.0, 0.0, 0.0], Duration::from_millis(500));
        assert!(sums[0] < -200 && sums[1] > 200 && sums[2] == 0 && sums[3] == 0, "{sums:?}");
        assert_eq!(self.link.counters().bad_frames, 0);
    }
}

fn wait_or_kill(child: &mut Child, within: Duration) -> bool {
    let start = Instant::now();
    while start.elapsed() < within {
        if let Ok(Some(_)) = child.try_wait() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
    false
}

#[test]
fn the_python_device_passes_the_document_vectors() {
    let Some(mut python) = python() else { return };
    let out = python.arg(script()).arg("--self-test").arg(doc()).output().expect("run python3");
    assert!(
        out.status.success(),
        "doc_device.py --self-test failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_rust_host_drives_the_python_device_over_pipes() {
    let Some(mut python) = python() else { return };
    let mut child = python
        .arg(script())
        .arg("--stdio")
        // The clock wraps about 1 s in, the counts of the forward wheels soon after.
        .args(["--clock-start-us", "4294000000", "--counts-start", "2147483300"])
        .args(["--duration", "60"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn python3");
    let stdout = child.stdout.take().expect("stdout");
    let stdin = child.stdin.take().expect("stdin");
    let mut host = Host {
        link: HostLink::new(config(900)),
        rx: spawn_reader(stdout),
        tx: Box::new(stdin),
        last_rx: Instant::now(),
    };
    host.exercise();
    let newest = *host.link.newest().expect("samples");
    assert!(newest.counts[0] < 0, "the counts wrapped: {newest:?}");
    assert!(newest.time_us < 4_294_000_000, "the clock wrapped: {newest:?}");
    // Closing its input ends the device.
    drop(host);
    assert!(wait_or_kill(&mut child, Duration::from_secs(5)), "doc_device.py exits at EOF");
}

#[cfg(target_os = "linux")]
#[test]
fn the_rust_host_drives_the_python_device_over_a_pty() {
    use std::os::unix::fs::OpenOptionsExt;

    /// Opening the terminal must not make it the test's controlling terminal.
    const O_NOCTTY: i32 = 0o400;

    let Some(mut python) = python() else { return };
    let mut child = python
        .arg(script())
        .arg("--pty")
        .args(["--duration", "60"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn python3");
    let mut line = String::new();
    BufReader::new(child.stdout.take().expect("stdout")).read_line(&mut line).expect("a line");
    let path =
        line.trim().strip_prefix("pty: ").unwrap_or_else(|| panic!("not a pty line: {line:?}"));
    assert!(path.starts_with("/dev/"), "{path}");
    let port = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(O_NOCTTY)
        .open(path)
        .unwrap_or_else(|e| panic!("open {path}: {e}"));
    let mut host = Host {
        link: HostLink::new(config(900)),
        rx: spawn_reader(port.try_clone().expect("clone the port")),
        tx: Box::new(port),
        last_rx: Instant::now(),
    };
    host.exercise();
    drop(host);
    let _ = child.kill();
    let _ = child.wait();
}
