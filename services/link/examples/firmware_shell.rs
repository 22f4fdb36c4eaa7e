//! The shell of a firmware port (`docs/porting.md`): a [`Firmware`] over a board, and the main
//! loop that calls [`Device::poll`]. Here the board is simulated on `std` (a `Instant` clock,
//! motors whose encoders integrate their power); a port replaces the three marked parts with
//! its hardware and keeps the rest.
//!
//! - `cargo run -p xdrive-link --example firmware_shell`: a self-check, the shell against the
//!   crate's host over an in-memory link (handshake, driving, the watchdog);
//! - `cargo run -p xdrive-link --example firmware_shell -- --stdio`: the shell as a device
//!   process, frames on stdin and stdout, until stdin closes.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::process::ExitCode;
use std::rc::Rc;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use xdrive_link::frame::{capability, state};
use xdrive_link::{
    Device, DeviceInfo, Firmware, HostConfig, HostLink, Inputs, MAX_FRAME_LEN, Name,
};

/// What the device says about itself. `counts_per_rev` must be the robot configuration's
/// `ticks_per_rev` (a V5 motor with the green cartridge counts 900 per revolution).
fn info() -> DeviceInfo {
    DeviceInfo {
        firmware_name: Name::new("shell 0.1"),
        counts_per_rev: 900,
        power_max: 127,
        sample_period_us: 10_000,
        capabilities: capability::ESTOP_INPUT,
        // A port takes a random number at power-up (docs/porting.md, "boot_id").
        boot_id: std::process::id() | 1,
    }
}

// --- Port part 1 of 3: the byte link (a UART, USB CDC). ------------------------------------

/// A byte link that never blocks.
pub trait Link {
    /// Copies what arrived into `buf`, without waiting; how many bytes (0: none now).
    fn read(&mut self, buf: &mut [u8]) -> usize;
    /// Queues `bytes` for sending.
    fn write(&mut self, bytes: &[u8]);
}

/// One end of an in-memory link.
#[derive(Default, Clone)]
pub struct Loopback {
    rx: Rc<RefCell<VecDeque<u8>>>,
    tx: Rc<RefCell<VecDeque<u8>>>,
}

impl Loopback {
    /// Two connected ends.
    pub fn pair() -> (Self, Self) {
        let a = Self::default();
        let b = Self { rx: a.tx.clone(), tx: a.rx.clone() };
        (a, b)
    }

    /// Everything that arrived.
    pub fn take(&mut self) -> Vec<u8> {
        self.rx.borrow_mut().drain(..).collect()
    }
}

impl Link for Loopback {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        let mut rx = self.rx.borrow_mut();
        let n = buf.len().min(rx.len());
        for (slot, byte) in buf.iter_mut().zip(rx.drain(..n)) {
            *slot = byte;
        }
        n
    }

    fn write(&mut self, bytes: &[u8]) {
        self.tx.borrow_mut().extend(bytes);
    }
}

/// stdin and stdout: a thread reads stdin (which blocks), `read` takes what it has.
pub struct Stdio {
    rx: mpsc::Receiver<Vec<u8>>,
    pending: VecDeque<u8>,
    closed: bool,
}

impl Stdio {
    /// Starts reading stdin.
    pub fn spawn() -> Self {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut stdin = std::io::stdin().lock();
            let mut buf = [0u8; 256];
            while let Ok(n @ 1..) = stdin.read(&mut buf) {
                if tx.send(buf[..n].to_vec()).is_err() {
                    break;
                }
            }
        });
        Self { rx, pending: VecDeque::new(), closed: false }
    }
}

impl Link for Stdio {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        loop {
            match self.rx.try_recv() {
                Ok(bytes) => self.pending.extend(bytes),
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => {
                    self.closed = true;
                    break;
                }
            }
        }
        let n = buf.len().min(self.pending.len());
        for (slot, byte) in buf.iter_mut().zip(self.pending.drain(..n)) {
            *slot = byte;
        }
        n
    }

    fn write(&mut self, bytes: &[u8]) {
        let mut out = std::io::stdout().lock();
        // Nobody listening: the link may drop bytes.
        let _ = out.write_all(bytes).and_then(|()| out.flush());
    }
}

// --- Port part 2 of 3: the motors and their encoders. --------------------------------------

/// Four motors whose encoders count `counts_per_rev` per second at full power.
pub struct Motors {
    powers: [i16; 4],
    position: [f64; 4],
    at_us: u32,
}

impl Motors {
    fn update(&mut self, now_us: u32) {
        let dt_s = f64::from(now_us.wrapping_sub(self.at_us)) / 1e6;
        self.at_us = now_us;
        let info = info();
        for (position, power) in self.position.iter_mut().zip(self.powers) {
            *position += f64::from(power) / f64::from(info.power_max)
                * f64::from(info.counts_per_rev)
                * dt_s;
        }
    }
}

// --- Port part 3 of 3: the clock. ----------------------------------------------------------

/// A free-running microsecond clock, wrapping at 2^32 (on a board: its µs timer).
pub struct Clock(Instant);

impl Clock {
    fn now_us(&self) -> u32 {
        // Truncation is the wrap the protocol expects.
        self.0.elapsed().as_micros() as u32
    }
}

// --- The firmware: the same in every port. -------------------------------------------------

/// The shell's firmware: the board's parts behind [`Firmware`].
pub struct Shell<L: Link> {
    clock: Clock,
    motors: Motors,
    link: L,
    /// The e-stop input (a button on a board).
    pub estop: bool,
}

impl<L: Link> Shell<L> {
    /// A board on `link`, motors at rest.
    pub fn new(link: L) -> Self {
        Self {
            clock: Clock(Instant::now()),
            motors: Motors { powers: [0; 4], position: [0.0; 4], at_us: 0 },
            link,
            estop: false,
        }
    }
}

impl<L: Link> Firmware for Shell<L> {
    fn now_us(&mut self) -> u32 {
        self.clock.now_us()
    }

    fn read_counts(&mut self) -> [i32; 4] {
        let now = self.clock.now_us();
        self.motors.update(now);
        // Cumulative counts, wrapping like a 32-bit hardware counter.
        self.motors.position.map(|p| p as i64 as i32)
    }

    fn write_powers(&mut self, powers: [i16; 4]) {
        let now = self.clock.now_us();
        self.motors.update(now);
        self.motors.powers = powers;
    }

    fn read_bytes(&mut self, buf: &mut [u8]) -> usize {
        self.link.read(buf)
    }

    fn write_bytes(&mut self, bytes: &[u8]) {
        self.link.write(bytes);
    }

    fn inputs(&mut self) -> Inputs {
        Inputs { estop: self.estop, ..Inputs::default() }
    }
}

/// The main loop of a device on stdin/stdout, until stdin closes.
fn serve_stdio() {
    let mut device = Device::new(Shell::new(Stdio::spawn()), info());
    while !device.firmware().link.closed {
        device.poll();
        // A board would do its other work here, keeping each pass short (≤ 1–2 ms).
        std::thread::sleep(Duration::from_micros(500));
    }
}

/// The shell against the crate's host over an in-memory link: the handshake, 0.5 s of
/// driving (the counts follow the powers), then silence (the watchdog trips).
pub fn self_check() -> Result<(), String> {
    let (device_end, mut host_end) = Loopback::pair();
    let mut device = Device::new(Shell::new(device_end), info());
    let mut host =
        HostLink::new(HostConfig { host_name: Name::new("self-check"), counts_per_rev: 900 });
    let start = Instant::now();
    let mut next_send = start;
    let mut driving_since = None;
    let mut sums = [0i64; 4];
    let mut out = [0u8; MAX_FRAME_LEN];
    while start.elapsed() < Duration::from_secs(3) {
        device.poll();
        host.push_bytes(&host_end.take());
        if let Some(reading) = host.take_reading() {
            for (sum, delta) in sums.iter_mut().zip(reading.deltas) {
                *sum += i64::from(delta);
            }
        }
        let now = Instant::now();
        let driving = driving_since.map(|since: Instant| now - since);
        // Powers follow the handshake at once: the device's watchdog runs from its hello.
        let linked_now = host.device().is_some() && driving_since.is_none();
        if (now >= next_send || linked_now)
            && driving.is_none_or(|d| d < Duration::from_millis(500))
        {
            if host.device().is_none() {
                let frame = host.hello_frame(&mut out).map_err(|e| e.to_string())?;
                host_end.write(frame);
                next_send = now + Duration::from_millis(150);
            } else {
                driving_since.get_or_insert(now);
                let frame = host
                    .powers_frame([1.0, -1.0, 0.5, -0.5], 1.0, &mut out)
                    .ok_or("no powers frame in a session")?;
                host_end.write(frame);
                next_send = now + Duration::from_millis(25);
            }
        }
        if driving.is_some_and(|d| d > Duration::from_millis(800)) {
            break;
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    let device_hello = host.device().ok_or("no handshake")?;
    if host.refused().is_some() {
        return Err(format!("refused: {:?}", host.refused()));
    }
    let newest = host.newest().ok_or("no samples")?;
    println!(
        "firmware_shell: linked to {:?}; ticks while driving {sums:?}",
        device_hello.firmware_name
    );
    if !(sums[0] > 200 && sums[1] < -200 && sums[2] > 100 && sums[3] < -100) {
        return Err(format!("the counts do not follow the powers: {sums:?}"));
    }
    if newest.state != state::WATCHDOG_TRIPPED || !host.disarmed() || device.powers() != [0; 4] {
        return Err(format!("no watchdog trip after 300 ms of silence: {newest:?}"));
    }
    if host.counters().bad_frames != 0 || device.counters().bad_frames != 0 {
        return Err("bad frames on a perfect link".into());
    }
    println!("firmware_shell: self-check passed (handshake, driving, watchdog)");
    Ok(())
}

fn main() -> ExitCode {
    if std::env::args().any(|arg| arg == "--stdio") {
        serve_stdio();
        return ExitCode::SUCCESS;
    }
    match self_check() {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("firmware_shell: self-check FAILED: {error}");
            ExitCode::FAILURE
        }
    }
}
