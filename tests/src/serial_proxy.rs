//! [`SerialProxy`]: a faulty serial line between a host and a device, on real ptys.
//!
//! The proxy opens the device's port (`upstream`, e.g. an emulated device's pty slave) as a
//! host would, makes a pty of its own whose slave ([`SerialProxy::host_path`]) the host opens
//! instead, and forwards bytes both ways on two threads. On the way each byte may be
//! dropped, corrupted (one random bit flipped) or duplicated, each with its own
//! probability, and held for a delay; [`SerialProxy::cut`] discards everything both ways
//! while it is on (a pulled cable). The faults are drawn from a `ChaCha8Rng` per direction,
//! seeded by [`FaultConfig::seed`] and drawn the same way for every byte whatever the
//! probabilities, so that the same bytes through the same faults fail the same way.
//!
//! The host's line speed is passed on: when the host configures its end (the proxy's pty
//! slave) for another speed, the proxy sets the upstream port to it, so that a device that
//! emulates a baud mismatch still sees one.

use std::collections::VecDeque;
use std::fs::File;
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sim_agent::device::pty::{self, Pty};

/// How long a forwarding thread sleeps when it has nothing to do.
const IDLE: Duration = Duration::from_micros(500);

/// The line speed the proxy opens both ends at, until the host sets its own.
pub const PROXY_BAUD: u32 = sim_agent::device::DEFAULT_BAUD;

/// The faults of a [`SerialProxy`], per byte, the same both ways.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultConfig {
    /// Seed of the fault draws (direction host → device uses stream 0, the other stream 1).
    pub seed: u64,
    /// Chance that a byte is dropped, 0 to 1.
    pub drop_probability: f64,
    /// Chance that a byte that is not dropped has one random bit flipped, 0 to 1.
    pub corrupt_probability: f64,
    /// Chance that a byte that is not dropped is sent twice, 0 to 1.
    pub duplicate_probability: f64,
    /// How long every byte is held before it is sent on.
    pub delay: Duration,
}

impl FaultConfig {
    /// No faults: every byte passes at once, unchanged.
    pub fn none() -> Self {
        Self {
            seed: 0,
            drop_probability: 0.0,
            corrupt_probability: 0.0,
            duplicate_probability: 0.0,
            delay: Duration::ZERO,
        }
    }
}

impl Default for FaultConfig {
    fn default() -> Self {
        Self::none()
    }
}

/// What one direction of the proxy did, bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DirectionCounters {
    /// Read from the sending end.
    pub received: u64,
    /// Written to the receiving end (duplicates included).
    pub forwarded: u64,
    /// Dropped by the drop fault.
    pub dropped: u64,
    /// Sent on with a bit flipped.
    pub corrupted: u64,
    /// Sent on twice.
    pub duplicated: u64,
    /// Discarded while the line was cut (read then, or held in the delay when it was cut).
    pub cut: u64,
}

/// What the proxy did, per direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ProxyCounters {
    /// From the host to the device.
    pub to_device: DirectionCounters,
    /// From the device to the host.
    pub to_host: DirectionCounters,
}

/// The faults in force and their random draws.
#[derive(Debug)]
struct Faults {
    config: FaultConfig,
    /// Per direction: [host → device, device → host].
    rngs: [ChaCha8Rng; 2],
}

impl Faults {
    fn new(config: FaultConfig) -> Self {
        let rng = |stream| {
            let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
            rng.set_stream(stream);
            rng
        };
        Self { config, rngs: [rng(0), rng(1)] }
    }
}

#[derive(Debug)]
struct Shared {
    stop: AtomicBool,
    cut: AtomicBool,
    faults: Mutex<Faults>,
    counters: Mutex<ProxyCounters>,
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Which way bytes go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Direction {
    ToDevice,
    ToHost,
}

impl Direction {
    fn index(self) -> usize {
        match self {
            Direction::ToDevice => 0,
            Direction::ToHost => 1,
        }
    }

    fn counters(self, counters: &mut ProxyCounters) -> &mut DirectionCounters {
        match self {
            Direction::ToDevice => &mut counters.to_device,
            Direction::ToHost => &mut counters.to_host,
        }
    }
}

/// A running proxy; [`SerialProxy::stop`] (or dropping it) ends its threads and closes both
/// ends.
#[derive(Debug)]
pub struct SerialProxy {
    host_path: PathBuf,
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl SerialProxy {
    /// Opens `upstream` (raw, at [`PROXY_BAUD`]), makes the host's pty and starts forwarding
    /// with `faults`.
    pub fn start(upstream: &Path, faults: FaultConfig) -> anyhow::Result<SerialProxy> {
        let upstream = Arc::new(
            pty::open_serial(upstream, PROXY_BAUD)
                .with_context(|| format!("opening {}", upstream.display()))?,
        );
        let host_side = Arc::new(Pty::open(PROXY_BAUD).context("creating the proxy's pty")?);
        let host_path = host_side.path().to_path_buf();
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            cut: AtomicBool::new(false),
            faults: Mutex::new(Faults::new(faults)),
            counters: Mutex::new(ProxyCounters::default()),
        });
        // Dropped on an error, the proxy stops the threads already started.
        let mut proxy = SerialProxy { host_path, shared, threads: Vec::with_capacity(2) };
        let to_device = {
            let (host_side, upstream) = (host_side.clone(), upstream.clone());
            let shared = proxy.shared.clone();
            std::thread::Builder::new().name("proxy-to-device".into()).spawn(move || {
                let mut speed = PROXY_BAUD;
                forward(host_side.master(), upstream.as_fd(), Direction::ToDevice, &shared, || {
                    mirror_speed(&host_side, &upstream, &mut speed)
                })
            })
        };
        proxy.threads.push(to_device.context("starting the proxy's thread")?);
        let shared = proxy.shared.clone();
        let to_host = std::thread::Builder::new().name("proxy-to-host".into()).spawn(move || {
            forward(upstream.as_fd(), host_side.master(), Direction::ToHost, &shared, || {})
        });
        proxy.threads.push(to_host.context("starting the proxy's thread")?);
        Ok(proxy)
    }

    /// The pty slave the host opens instead of the device's port.
    pub fn host_path(&self) -> &Path {
        &self.host_path
    }

    /// Puts `faults` in force from the next byte on. The fault draws go on where they were,
    /// unless the seed changes (then both directions start over from the new seed).
    pub fn set_faults(&self, faults: FaultConfig) {
        let mut current = lock(&self.shared.faults);
        if faults.seed == current.config.seed {
            current.config = faults;
        } else {
            *current = Faults::new(faults);
        }
    }

    /// The faults in force.
    pub fn faults(&self) -> FaultConfig {
        lock(&self.shared.faults).config
    }

    /// Cuts the line (`true`: everything both ways is discarded, including bytes held in a
    /// delay) or mends it.
    pub fn cut(&self, cut: bool) {
        self.shared.cut.store(cut, Ordering::SeqCst);
    }

    /// What the proxy did so far.
    pub fn counters(&self) -> ProxyCounters {
        *lock(&self.shared.counters)
    }

    /// Ends the threads and closes both ends; returns the final counters.
    pub fn stop(mut self) -> ProxyCounters {
        self.shut_down();
        self.counters()
    }

    fn shut_down(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

impl Drop for SerialProxy {
    fn drop(&mut self) {
        self.shut_down();
    }
}

/// Sets the upstream port to the host's line speed when it changed.
fn mirror_speed(host_side: &Pty, upstream: &File, speed: &mut u32) {
    if let Ok(host_speed) = host_side.line_speed()
        && host_speed != *speed
        && pty::set_speed(upstream, host_speed).is_ok()
    {
        *speed = host_speed;
    }
}

/// One direction, until the proxy stops: read, fault, hold, write. `each_round` runs once
/// per round (the speed mirror).
fn forward(
    from: impl AsFd,
    to: impl AsFd,
    direction: Direction,
    shared: &Shared,
    mut each_round: impl FnMut(),
) {
    let mut held: VecDeque<(Instant, u8)> = VecDeque::new();
    let mut out: Vec<u8> = Vec::new();
    let mut buf = [0u8; 1024];
    while !shared.stop.load(Ordering::Relaxed) {
        each_round();
        let n = pty::read_now(&from, &mut buf).unwrap_or(0);
        let now = Instant::now();
        let cut = shared.cut.load(Ordering::SeqCst);
        let mut counts = DirectionCounters { received: n as u64, ..DirectionCounters::default() };
        if cut {
            counts.cut += (n + held.len() + out.len()) as u64;
            held.clear();
            out.clear();
        } else if n > 0 {
            let mut faults = lock(&shared.faults);
            let config = faults.config;
            let rng = &mut faults.rngs[direction.index()];
            for &byte in &buf[..n] {
                // The same draws for every byte, whatever the probabilities.
                let (drop, corrupt, duplicate): (f64, f64, f64) =
                    (rng.random(), rng.random(), rng.random());
                let bit: u8 = rng.random_range(0..8);
                if drop < config.drop_probability {
                    counts.dropped += 1;
                    continue;
                }
                let byte = if corrupt < config.corrupt_probability {
                    counts.corrupted += 1;
                    byte ^ (1 << bit)
                } else {
                    byte
                };
                held.push_back((now + config.delay, byte));
                if duplicate < config.duplicate_probability {
                    counts.duplicated += 1;
                    held.push_back((now + config.delay, byte));
                }
            }
        }
        // Counted before the bytes go on: whoever reads the counters after a byte arrived
        // finds it counted.
        if counts != DirectionCounters::default() {
            let mut counters = lock(&shared.counters);
            let total = direction.counters(&mut counters);
            total.received += counts.received;
            total.dropped += counts.dropped;
            total.corrupted += counts.corrupted;
            total.duplicated += counts.duplicated;
            total.cut += counts.cut;
        }
        while held.front().is_some_and(|(release, _)| *release <= now) {
            if let Some((_, byte)) = held.pop_front() {
                out.push(byte);
            }
        }
        if !out.is_empty() {
            let written = pty::write_now(&to, &out).unwrap_or(0);
            out.drain(..written);
            if written > 0 {
                direction.counters(&mut lock(&shared.counters)).forwarded += written as u64;
            }
        }
        if n == 0 && out.is_empty() {
            std::thread::sleep(IDLE);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::io::{ErrorKind, Read, Write};

    use super::*;

    /// A device end (a pty whose slave the proxy opens), a proxy, and a host end.
    struct Line {
        device: Pty,
        proxy: SerialProxy,
        host: File,
    }

    impl Line {
        fn new(faults: FaultConfig) -> Line {
            let device = Pty::open(PROXY_BAUD).expect("device pty");
            let proxy = SerialProxy::start(device.path(), faults).expect("proxy");
            let host = pty::open_serial(proxy.host_path(), PROXY_BAUD).expect("host end");
            Line { device, proxy, host }
        }

        fn host_sends(&mut self, bytes: &[u8]) {
            self.host.write_all(bytes).expect("host writes");
        }

        fn device_sends(&self, bytes: &[u8]) {
            let written = pty::write_now(self.device.master(), bytes).expect("device writes");
            assert_eq!(written, bytes.len());
        }

        /// What the device receives within `timeout`, stopping early at `expected` bytes.
        fn device_receives(&self, expected: usize, timeout: Duration) -> Vec<u8> {
            let device = self.device.master();
            receive(|buf| pty::read_now(device, buf).expect("device reads"), expected, timeout)
        }

        fn host_receives(&mut self, expected: usize, timeout: Duration) -> Vec<u8> {
            let host = &mut self.host;
            receive(
                |buf| match host.read(buf) {
                    Ok(n) => n,
                    Err(error) if error.kind() == ErrorKind::WouldBlock => 0,
                    Err(error) => panic!("host reads: {error}"),
                },
                expected,
                timeout,
            )
        }
    }

    fn receive(
        mut read: impl FnMut(&mut [u8]) -> usize,
        expected: usize,
        timeout: Duration,
    ) -> Vec<u8> {
        let end = Instant::now() + timeout;
        let mut got = Vec::new();
        let mut buf = [0u8; 1024];
        while got.len() < expected && Instant::now() < end {
            let n = read(&mut buf);
            got.extend_from_slice(&buf[..n]);
            if n == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        got
    }

    fn pattern(len: usize) -> Vec<u8> {
        (0..len).map(|i| (i * 7 + i / 256) as u8).collect()
    }

    const WAIT: Duration = Duration::from_secs(2);

    #[test]
    fn serial_proxy_passes_bytes_unchanged_without_faults() {
        let mut line = Line::new(FaultConfig::none());
        let bytes = pattern(2000);
        line.host_sends(&bytes);
        assert_eq!(line.device_receives(bytes.len(), WAIT), bytes);
        line.device_sends(&bytes);
        assert_eq!(line.host_receives(bytes.len(), WAIT), bytes);
        let counters = line.proxy.stop();
        for counts in [counters.to_device, counters.to_host] {
            assert_eq!((counts.received, counts.forwarded), (2000, 2000), "{counters:?}");
        }
    }

    #[test]
    fn serial_proxy_corrupts_every_byte_at_full_probability() {
        let faults = FaultConfig { corrupt_probability: 1.0, seed: 7, ..FaultConfig::none() };
        let mut line = Line::new(faults);
        let bytes = pattern(1000);
        line.host_sends(&bytes);
        let got = line.device_receives(bytes.len(), WAIT);
        assert_eq!(got.len(), bytes.len());
        for (sent, received) in bytes.iter().zip(&got) {
            assert_eq!((sent ^ received).count_ones(), 1, "one bit flipped: {sent} → {received}");
        }
        line.device_sends(&bytes);
        let got = line.host_receives(bytes.len(), WAIT);
        assert!(bytes.iter().zip(&got).all(|(sent, received)| sent != received));
        assert_eq!(line.proxy.counters().to_device.corrupted, 1000);
    }

    #[test]
    fn serial_proxy_cut_blocks_both_ways_until_mended() {
        let mut line = Line::new(FaultConfig::none());
        line.proxy.cut(true);
        line.host_sends(b"hello device");
        line.device_sends(b"hello host");
        assert!(line.device_receives(1, Duration::from_millis(150)).is_empty());
        assert!(line.host_receives(1, Duration::from_millis(150)).is_empty());
        let counters = line.proxy.counters();
        assert_eq!((counters.to_device.cut, counters.to_host.cut), (12, 10));
        line.proxy.cut(false);
        line.host_sends(b"again");
        assert_eq!(line.device_receives(5, WAIT), b"again");
    }

    /// The same seed drops the same bytes; duplicates come in pairs; a delay holds bytes.
    #[test]
    fn serial_proxy_faults_are_seeded_and_settable() {
        let lossy = FaultConfig { drop_probability: 0.3, seed: 42, ..FaultConfig::none() };
        let bytes = pattern(1000);
        let mut runs = Vec::new();
        for _ in 0..2 {
            let mut line = Line::new(lossy);
            line.host_sends(&bytes);
            let got = line.device_receives(bytes.len(), Duration::from_millis(300));
            let dropped = line.proxy.counters().to_device.dropped as usize;
            assert_eq!(got.len() + dropped, bytes.len());
            assert!((200..400).contains(&dropped), "{dropped} of 1000 dropped");
            runs.push(got);
        }
        assert_eq!(runs[0], runs[1], "the same seed, the same losses");

        let mut line = Line::new(FaultConfig::none());
        line.proxy.set_faults(FaultConfig { duplicate_probability: 1.0, ..FaultConfig::none() });
        line.host_sends(b"abc");
        assert_eq!(line.device_receives(6, WAIT), b"aabbcc");
        let delay = Duration::from_millis(80);
        line.proxy.set_faults(FaultConfig { delay, ..FaultConfig::none() });
        let sent = Instant::now();
        line.device_sends(b"late");
        assert_eq!(line.host_receives(4, WAIT), b"late");
        assert!(sent.elapsed() >= delay, "arrived after {:?}", sent.elapsed());
    }

    /// The host's line speed reaches the device's port.
    #[test]
    fn serial_proxy_passes_the_line_speed_on() {
        let line = Line::new(FaultConfig::none());
        assert_eq!(line.device.line_speed().expect("speed"), PROXY_BAUD);
        pty::set_speed(&line.host, 9_600).expect("host speed");
        let end = Instant::now() + WAIT;
        while line.device.line_speed().expect("speed") != 9_600 {
            assert!(Instant::now() < end, "the device's port stays at its speed");
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Reads the host's end into `link` for `duration`; returns the valid frames.
    fn pump(host: &mut File, link: &mut xdrive_link::HostLink, duration: Duration) -> usize {
        let end = Instant::now() + duration;
        let mut buf = [0u8; 256];
        let mut frames = 0;
        while Instant::now() < end {
            match host.read(&mut buf) {
                Ok(n) => frames += link.push_bytes(&buf[..n]),
                Err(error) if error.kind() == ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(1))
                }
                Err(error) => panic!("host reads: {error}"),
            }
        }
        frames
    }

    /// An emulated device through the proxy: the handshake and the samples pass; a cut line
    /// starves the host.
    #[test]
    fn serial_proxy_carries_the_link_to_an_emulated_device() {
        use sim_agent::device::{DeviceConfig, EmulatedDevice, device_info};
        use xdrive_link::{HostConfig, HostLink, MAX_FRAME_LEN, Name};

        let id = proto::RobotId::new("r0").expect("id");
        let device = EmulatedDevice::start(DeviceConfig::new(id)).expect("device");
        let proxy = SerialProxy::start(device.pty_path(), FaultConfig::none()).expect("proxy");
        let mut host = pty::open_serial(proxy.host_path(), PROXY_BAUD).expect("host end");
        let counts_per_rev = device_info(&proto::RobotConfig::default()).counts_per_rev;
        let mut link = HostLink::new(HostConfig { host_name: Name::new("test"), counts_per_rev });
        let mut out = [0u8; MAX_FRAME_LEN];
        host.write_all(link.hello_frame(&mut out).expect("hello")).expect("hello sent");
        assert!(pump(&mut host, &mut link, Duration::from_millis(300)) > 10, "hello and samples");
        assert!(link.device().is_some() && link.newest().is_some());
        proxy.cut(true);
        // What was already past the proxy still arrives; then nothing.
        pump(&mut host, &mut link, Duration::from_millis(50));
        let frames = pump(&mut host, &mut link, Duration::from_millis(200));
        assert_eq!(frames, 0, "frames through a cut line");
        let counters = proxy.stop();
        assert!(counters.to_host.cut > 0, "{counters:?}");
        assert!(device.log(|log| log.samples().len()) > 20);
    }
}
