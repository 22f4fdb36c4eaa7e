//! [`SerialHardware`]: a motor controller on a serial port, speaking the `xdrive-link`
//! protocol (`docs/serial-link.md`), as [`Hardware`].
//!
//! The port is served by two threads of its own, so that nothing the link does can block
//! the robot loop or zenoh's runtime:
//! - the **reader** waits for bytes (10 ms timeouts), feeds them to the protocol's host side
//!   ([`HostLink`]), says hello until the controller answers, judges the controller silent
//!   after [`WATCHDOG_MS`] without a valid frame, and reopens a port that vanished (a
//!   re-plugged USB cable), handshaking again;
//! - the **writer** writes the frames handed to it through a small queue.
//!
//! The loop's [`Hardware`] calls only take a lock for a moment: [`Hardware::read_encoders`]
//! differences the newest sample against the last one used (a lost sample loses no ticks;
//! the interval is the controller's clock), and [`Hardware::write_motor_powers`] queues a
//! powers frame without waiting. A fault (silent, disconnected, not through the handshake,
//! an e-stop input or a fault code) is returned by both, and the loop stops the motors.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use drive::WheelPowers;
use serialport::TTYPort;
use xdrive_link::frame::{capability, state};
use xdrive_link::{HandshakeError, HostConfig, HostLink, MAX_FRAME_LEN, Name, WATCHDOG_MS};

use crate::hardware::{EncoderReading, FaultKind, Hardware, HardwareFault};

/// The default baud rate, 8N1 (the protocol's).
pub const DEFAULT_BAUD: u32 = xdrive_link::DEFAULT_BAUD;

/// How long [`SerialHardware::open`] waits for the controller's hello by default.
pub const DEFAULT_HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(2);

/// How often the host says hello until the controller answers.
pub const HELLO_INTERVAL: Duration = Duration::from_millis(100);

/// How often a port that vanished is tried again.
pub const REOPEN_INTERVAL: Duration = Duration::from_millis(250);

/// The reader's wait for bytes: how late a silence can be noticed beyond the watchdog.
const READ_TIMEOUT: Duration = Duration::from_millis(10);

/// Frames queued for the writer; beyond it a powers frame is dropped (the next tick sends
/// the next one), never waited for.
const WRITE_QUEUE: usize = 8;

/// How a serial motor controller is reached.
#[derive(Debug, Clone, PartialEq)]
pub struct SerialConfig {
    /// The port, e.g. `/dev/ttyACM0`.
    pub path: PathBuf,
    /// Baud rate (8N1).
    pub baud: u32,
    /// How long [`SerialHardware::open`] waits for the first handshake.
    pub handshake_timeout: Duration,
    /// Encoder counts per revolution the robot's configuration expects (`ticks_per_rev`).
    pub counts_per_rev: u32,
    /// The loop's power range, `-max_power ..= max_power`, scaled to the controller's.
    pub max_power: f64,
}

impl SerialConfig {
    /// The port at `path` for a robot configured with `robot`, at [`DEFAULT_BAUD`].
    pub fn new(path: impl Into<PathBuf>, robot: &proto::RobotConfig) -> Self {
        Self {
            path: path.into(),
            baud: DEFAULT_BAUD,
            handshake_timeout: DEFAULT_HANDSHAKE_TIMEOUT,
            counts_per_rev: counts_per_rev(robot),
            max_power: robot.max_power,
        }
    }
}

/// The encoder counts per revolution a controller of `robot` must report: its
/// `ticks_per_rev`, rounded to a whole number (the link counts whole counts).
pub fn counts_per_rev(robot: &proto::RobotConfig) -> u32 {
    robot.ticks_per_rev.round().clamp(0.0, f64::from(u32::MAX)) as u32
}

/// Why a serial controller could not be used. Each message names the port and what to do.
#[derive(Debug, thiserror::Error)]
pub enum SerialError {
    /// Nothing at the path.
    #[error(
        "no serial port at {path}: check the cable and the device name (`ls /dev/ttyACM* /dev/ttyUSB*`)"
    )]
    NotFound {
        /// The port.
        path: PathBuf,
    },
    /// The path exists but is not a terminal device.
    #[error("{path} is not a serial port (not a tty)")]
    NotATty {
        /// The port.
        path: PathBuf,
    },
    /// The user may not open the port.
    #[error(
        "permission denied opening {path}: add the user to the `dialout` group (`sudo usermod -aG dialout $USER`, then log in again)"
    )]
    PermissionDenied {
        /// The port.
        path: PathBuf,
    },
    /// Another process holds the port.
    #[error(
        "{path} is in use by another process (another `fleet robot`, a serial monitor, ModemManager): `fuser -v {path}` shows which"
    )]
    Busy {
        /// The port.
        path: PathBuf,
    },
    /// Opening or configuring the port failed otherwise.
    #[error("cannot open {path}: {source}")]
    Open {
        /// The port.
        path: PathBuf,
        /// What serialport said.
        #[source]
        source: serialport::Error,
    },
    /// The controller never answered the hello.
    #[error(
        "no hello from the motor controller at {path} within {timeout_ms} ms at {baud} baud ({bytes} bytes received, {bad_frames} frames failed their check): {hint}"
    )]
    HandshakeTimeout {
        /// The port.
        path: PathBuf,
        /// The baud rate tried.
        baud: u32,
        /// How long it waited, ms.
        timeout_ms: u128,
        /// Bytes that arrived meanwhile.
        bytes: u64,
        /// Frames that failed their check.
        bad_frames: u64,
        /// What to check.
        hint: &'static str,
    },
    /// The controller answered, and the handshake found a mismatch: nothing moves.
    #[error("motor controller at {path}: {source}")]
    Handshake {
        /// The port.
        path: PathBuf,
        /// The mismatch.
        #[source]
        source: HandshakeError,
    },
    /// The I/O threads could not be started.
    #[error("starting the serial threads: {0}")]
    Thread(#[source] std::io::Error),
}

/// What the reader, the writer and the loop share. Frames are queued for the writer while
/// this lock is held (the queue never blocks), so that no powers frame built for one
/// session can follow the next session's hello onto the line.
#[derive(Debug)]
struct Shared {
    link: HostLink,
    /// The link as the loop sees it: `None` while it is up and the controller is fine.
    fault: Option<HardwareFault>,
    writer: SyncSender<Outgoing>,
    bytes: u64,
    firmware: Option<String>,
    /// Handshakes completed.
    handshakes: u64,
    /// Device watchdog trips reported, since this host started.
    watchdog_trips: u64,
    /// The controller's own count of them in its newest sample.
    device_trips: Option<u16>,
    /// When the last valid frame arrived.
    last_valid: Option<Instant>,
    /// When the last powers frame was queued (the loop's, or a keep-alive).
    last_powers: Option<Instant>,
}

impl Shared {
    fn queue(&self, outgoing: Outgoing) {
        // Full: dropped (the next tick sends the next frame); gone: the driver is stopping.
        let _ = self.writer.try_send(outgoing);
    }

    /// Queues a powers frame (zero while a fault holds the motors) once a session is open.
    fn queue_powers(&mut self, powers: WheelPowers, max_power: f64) {
        let powers = if self.fault.is_some() { [0.0; 4] } else { powers };
        let mut out = [0u8; MAX_FRAME_LEN];
        if let Some(frame) = self.link.powers_frame(powers, max_power, &mut out) {
            let frame = frame.to_vec();
            self.queue(Outgoing::Frame(frame));
            self.last_powers = Some(Instant::now());
        }
    }

    fn queue_hello(&self) {
        let mut out = [0u8; MAX_FRAME_LEN];
        if let Ok(frame) = self.link.hello_frame(&mut out) {
            self.queue(Outgoing::Frame(frame.to_vec()));
        }
    }

    /// A session is open and its first sample has arrived.
    fn up(&self) -> bool {
        self.link.device().is_some() && self.link.newest().is_some()
    }

    /// Up, and the controller is heard (its e-stop input or a fault code may hold it).
    fn connected(&self) -> bool {
        self.up()
            && !self.fault.as_ref().is_some_and(|fault| {
                matches!(
                    fault.kind,
                    FaultKind::Silent | FaultKind::Disconnected | FaultKind::Handshake
                )
            })
    }

    fn silent(&self, now: Instant) -> bool {
        self.last_valid.is_none_or(|at| now.duration_since(at) > SILENCE)
    }
}

/// The controller's watchdog period: silent this long, it is a fault.
const SILENCE: Duration = Duration::from_millis(WATCHDOG_MS as u64);

/// A session with no powers from the loop for this long gets zero powers from the reader,
/// so that the controller's watchdog never trips while the loop is not (yet) running.
const KEEP_ALIVE: Duration = Duration::from_millis(50);

/// What the writer is handed.
enum Outgoing {
    Frame(Vec<u8>),
    /// The reader reopened the port: write to this one from now on.
    Port(TTYPort),
    /// The port failed: let it go (its exclusive lock with it), so that it can be reopened.
    Close,
    /// The driver is stopping.
    Stop,
}

/// A motor controller on a serial port. Dropping it sends zero powers and stops its threads.
pub struct SerialHardware {
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    port_name: String,
    max_power: f64,
}

impl std::fmt::Debug for SerialHardware {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialHardware").field("port", &self.port_name).finish_non_exhaustive()
    }
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A poisoned lock only means a thread panicked mid-update; the state is still readable.
    shared.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl SerialHardware {
    /// Opens the port, starts its threads and waits (blocking, up to the config's
    /// `handshake_timeout`) for the controller's hello and first sample. Every failure is a
    /// [`SerialError`] that says what to check; nothing is sent to the motors before a
    /// handshake succeeded. A controller whose e-stop input is active starts held (a fault
    /// the robot reports), not refused.
    pub fn open(config: SerialConfig) -> Result<Self, SerialError> {
        let port = open_port(&config.path, config.baud)?;
        let port_name = config.path.display().to_string();
        let link = HostLink::new(HostConfig {
            host_name: Name::new(concat!("fleet ", env!("CARGO_PKG_VERSION"))),
            counts_per_rev: config.counts_per_rev,
        });
        let (writer_tx, writer_rx) = mpsc::sync_channel(WRITE_QUEUE);
        let shared = Arc::new(Mutex::new(Shared {
            link,
            fault: Some(HardwareFault::new(
                FaultKind::Handshake,
                format!("waiting for the motor controller's hello on {port_name}"),
            )),
            writer: writer_tx,
            bytes: 0,
            firmware: None,
            handshakes: 0,
            watchdog_trips: 0,
            device_trips: None,
            last_valid: None,
            last_powers: None,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let write_port = port
            .try_clone_native()
            .map_err(|source| SerialError::Open { path: config.path.clone(), source })?;
        let writer = std::thread::Builder::new()
            .name(format!("serial-tx {port_name}"))
            .spawn(move || write_loop(Some(write_port), writer_rx))
            .map_err(SerialError::Thread)?;
        let mut hardware = Self {
            shared: shared.clone(),
            stop: stop.clone(),
            threads: vec![writer],
            port_name: port_name.clone(),
            max_power: config.max_power,
        };
        let reader =
            Reader { config: config.clone(), port: Some(port), shared, stop, name: port_name };
        let reader = std::thread::Builder::new()
            .name(format!("serial-rx {}", hardware.port_name))
            .spawn(move || reader.run())
            .map_err(SerialError::Thread)?;
        hardware.threads.push(reader);
        hardware.wait_for_handshake(&config)?;
        Ok(hardware)
    }

    fn wait_for_handshake(&self, config: &SerialConfig) -> Result<(), SerialError> {
        let started = Instant::now();
        loop {
            {
                let shared = lock(&self.shared);
                if let Some(source) = shared.link.refused() {
                    return Err(SerialError::Handshake { path: config.path.clone(), source });
                }
                if shared.up() {
                    return Ok(());
                }
                if started.elapsed() >= config.handshake_timeout {
                    let bad_frames = shared.link.counters().bad_frames;
                    let hint = if shared.bytes == 0 {
                        "is the controller powered, on this port, at this baud rate (--baud), and running a firmware that speaks the xdrive link?"
                    } else {
                        "bytes arrive but no valid frame: check that both ends use the same baud rate (--baud) and that the firmware speaks the xdrive link"
                    };
                    return Err(SerialError::HandshakeTimeout {
                        path: config.path.clone(),
                        baud: config.baud,
                        timeout_ms: config.handshake_timeout.as_millis(),
                        bytes: shared.bytes,
                        bad_frames,
                        hint,
                    });
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Hardware for SerialHardware {
    fn read_encoders(&mut self) -> Result<EncoderReading, HardwareFault> {
        let mut shared = lock(&self.shared);
        if let Some(fault) = &shared.fault {
            return Err(fault.clone());
        }
        // The reader judges silence; should it ever stall, the loop judges it too.
        if shared.silent(Instant::now()) {
            return Err(HardwareFault::new(
                FaultKind::Silent,
                format!(
                    "the motor controller on {} has sent nothing valid for {WATCHDOG_MS} ms",
                    self.port_name
                ),
            ));
        }
        Ok(match shared.link.take_reading() {
            Some(reading) => EncoderReading {
                ticks: reading.deltas,
                sample_dt_s: Some(f64::from(reading.dt_us) * 1e-6),
                device_time_us: Some(reading.time_us),
            },
            None => EncoderReading::NO_NEW_SAMPLE,
        })
    }

    fn write_motor_powers(&mut self, powers: WheelPowers) -> Result<(), HardwareFault> {
        let mut shared = lock(&self.shared);
        // Whatever the fault, an open session gets a frame (zeros while faulted): the
        // controller hears the host, and its watchdog trips only when the host is gone.
        shared.queue_powers(powers, self.max_power);
        match &shared.fault {
            Some(fault) => Err(fault.clone()),
            None => Ok(()),
        }
    }

    fn link_status(&self) -> Option<proto::HardwareStatus> {
        let shared = lock(&self.shared);
        let sample = shared.link.newest().copied();
        let capabilities = shared.link.device().map_or(0, |device| device.capabilities);
        let counters = shared.link.counters();
        Some(proto::HardwareStatus {
            kind: "serial".into(),
            port: self.port_name.clone(),
            firmware: shared.firmware.clone(),
            connected: shared.connected(),
            fault_kind: shared.fault.as_ref().map(|fault| fault.kind.as_str().to_owned()),
            capabilities: capability_names(capabilities),
            estop_input: sample.is_some_and(|s| s.state & state::ESTOP_INPUT != 0),
            fault_code: sample.map_or(0, |s| s.fault_code),
            supply_v: sample
                .filter(|_| capabilities & capability::SUPPLY_VOLTAGE != 0)
                .map(|s| f64::from(s.supply_mv) / 1000.0),
            device_watchdog_trips: shared.watchdog_trips,
            frames_received: counters.frames,
            frames_corrupt: counters.bad_frames,
            reconnects: shared.handshakes.saturating_sub(1),
        })
    }
}

/// The names of a controller's capability bits, as the status lists them.
fn capability_names(bits: u32) -> Vec<String> {
    [
        (capability::SUPPLY_VOLTAGE, "supply_voltage"),
        (capability::ESTOP_INPUT, "estop_input"),
        (capability::FAULT_CODES, "fault_codes"),
    ]
    .into_iter()
    .filter(|(bit, _)| bits & bit != 0)
    .map(|(_, name)| name.to_owned())
    .collect()
}

impl Drop for SerialHardware {
    fn drop(&mut self) {
        // Zero powers first, then the writer's stop behind them in its queue.
        let writer = {
            let mut shared = lock(&self.shared);
            shared.fault.get_or_insert_with(|| {
                HardwareFault::new(FaultKind::Disconnected, "the serial driver stopped")
            });
            shared.queue_powers([0.0; 4], self.max_power);
            shared.writer.clone()
        };
        self.stop.store(true, Ordering::Relaxed);
        // Blocking, but only behind a few frames the writer writes (or fails) at once.
        let _ = writer.send(Outgoing::Stop);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

/// Opens `path` as a serial port at `baud`, with errors that say what to check.
fn open_port(path: &Path, baud: u32) -> Result<TTYPort, SerialError> {
    let path_buf = path.to_path_buf();
    // The checks serialport's own errors would blur: nothing there, not a tty, no permission.
    match std::fs::OpenOptions::new().read(true).write(true).custom_flags_noctty().open(path) {
        Ok(file) => {
            if !rustix::termios::isatty(&file) {
                return Err(SerialError::NotATty { path: path_buf });
            }
        }
        Err(error) => {
            return Err(match error.kind() {
                std::io::ErrorKind::NotFound => SerialError::NotFound { path: path_buf },
                std::io::ErrorKind::PermissionDenied => {
                    SerialError::PermissionDenied { path: path_buf }
                }
                _ if error.raw_os_error() == Some(rustix::io::Errno::BUSY.raw_os_error()) => {
                    SerialError::Busy { path: path_buf }
                }
                _ => SerialError::Open { path: path_buf, source: error.into() },
            });
        }
    }
    // Exclusive (TIOCEXCL and an exclusive flock, serialport's default): a second opener,
    // root included, is told the port is busy.
    let port = serialport::new(path.to_string_lossy(), baud)
        .timeout(READ_TIMEOUT)
        .open_native()
        .map_err(|source| match source.kind() {
            serialport::ErrorKind::NoDevice => SerialError::Busy { path: path_buf.clone() },
            serialport::ErrorKind::Io(std::io::ErrorKind::PermissionDenied) => {
                SerialError::PermissionDenied { path: path_buf.clone() }
            }
            serialport::ErrorKind::Io(std::io::ErrorKind::NotFound) => {
                SerialError::NotFound { path: path_buf.clone() }
            }
            _ => SerialError::Open { path: path_buf.clone(), source },
        })?;
    // Bytes queued before we opened (a controller streaming to nobody) are stale.
    serialport::SerialPort::clear(&port, serialport::ClearBuffer::Input)
        .map_err(|source| SerialError::Open { path: path_buf.clone(), source })?;
    Ok(port)
}

/// `O_NOCTTY | O_NONBLOCK` for the pre-check's open: it must neither become the process's
/// controlling terminal nor wait for a modem's carrier.
trait NoCtty {
    fn custom_flags_noctty(&mut self) -> &mut Self;
}

impl NoCtty for std::fs::OpenOptions {
    fn custom_flags_noctty(&mut self) -> &mut Self {
        use std::os::unix::fs::OpenOptionsExt;
        let flags = rustix::fs::OFlags::NOCTTY | rustix::fs::OFlags::NONBLOCK;
        self.custom_flags(flags.bits() as i32)
    }
}

fn write_loop(mut port: Option<TTYPort>, frames: Receiver<Outgoing>) {
    while let Ok(outgoing) = frames.recv() {
        match outgoing {
            Outgoing::Frame(frame) => {
                // A full or vanished port drops the frame: the next tick sends the next one,
                // and the controller's watchdog covers a line that takes nothing.
                if let Some(port) = port.as_mut()
                    && let Err(error) = port.write_all(&frame)
                {
                    tracing::debug!(%error, "serial write failed");
                }
            }
            Outgoing::Port(new) => port = Some(new),
            Outgoing::Close => port = None,
            Outgoing::Stop => return,
        }
    }
}

/// What the reader has to say, logged once the lock is let go.
enum Event {
    Connected(String),
    Refused(HandshakeError),
    Tripped(u16),
    Rearming,
    Silent,
    PortFailed(std::io::Error),
    Reopened,
}

impl Event {
    fn log(&self, port: &str) {
        match self {
            Event::Connected(firmware) => {
                tracing::info!(port, firmware = firmware.as_str(), "motor controller connected");
            }
            Event::Refused(refused) => tracing::error!(port, "motor controller refused: {refused}"),
            Event::Tripped(times) => tracing::warn!(
                port,
                times,
                "the motor controller's watchdog stopped its motors while the host was silent"
            ),
            Event::Rearming => {
                tracing::warn!(port, "motor controller watchdog tripped: saying hello again");
            }
            Event::Silent => {
                tracing::warn!(port, "motor controller silent: motors off, reconnecting");
            }
            Event::PortFailed(error) => {
                tracing::warn!(port, %error, "serial port failed: reopening it")
            }
            Event::Reopened => tracing::info!(port, "serial port reopened"),
        }
    }
}

struct Reader {
    config: SerialConfig,
    port: Option<TTYPort>,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    name: String,
}

impl Reader {
    fn run(mut self) {
        let mut buf = [0u8; 256];
        let mut last_hello: Option<Instant> = None;
        let mut last_reopen = Instant::now();
        let mut events = Vec::new();
        while !self.stop.load(Ordering::Relaxed) {
            for event in events.drain(..) {
                Event::log(&event, &self.name);
            }
            let Some(port) = self.port.as_mut() else {
                if last_reopen.elapsed() >= REOPEN_INTERVAL {
                    last_reopen = Instant::now();
                    self.reopen(&mut events);
                } else {
                    std::thread::sleep(READ_TIMEOUT);
                }
                continue;
            };
            let read = port.read(&mut buf);
            let now = Instant::now();
            match read {
                Ok(0) => {}
                Ok(n) => {
                    let mut shared = lock(&self.shared);
                    shared.bytes += n as u64;
                    let was_up = shared.link.device().is_some();
                    if shared.link.push_bytes(&buf[..n]) > 0 {
                        shared.last_valid = Some(now);
                    }
                    self.after_frames(&mut shared, was_up, &mut events);
                }
                Err(error)
                    if matches!(
                        error.kind(),
                        std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                            | std::io::ErrorKind::WouldBlock
                    ) => {}
                Err(error) => {
                    // The port went away (unplugged, reset, the emulator ended): let both
                    // threads' handles go, then reopen it.
                    let writer = {
                        let mut shared = lock(&self.shared);
                        shared.link.restart();
                        shared.fault = Some(HardwareFault::new(
                            FaultKind::Disconnected,
                            format!("serial port {} failed ({error}); reopening it", self.name),
                        ));
                        shared.writer.clone()
                    };
                    let _ = writer.send(Outgoing::Close);
                    events.push(Event::PortFailed(error));
                    self.port = None;
                    last_hello = None;
                    last_reopen = Instant::now();
                    continue;
                }
            }
            let mut shared = lock(&self.shared);
            if shared.link.device().is_some() && shared.silent(now) {
                shared.link.restart();
                shared.fault = Some(HardwareFault::new(
                    FaultKind::Silent,
                    format!(
                        "the motor controller on {} has sent nothing valid for {WATCHDOG_MS} ms",
                        self.name
                    ),
                ));
                events.push(Event::Silent);
            }
            if shared.link.device().is_some() {
                if shared.last_powers.is_none_or(|at| now.duration_since(at) >= KEEP_ALIVE) {
                    shared.queue_powers([0.0; 4], self.config.max_power);
                }
            } else if last_hello.is_none_or(|at| now.duration_since(at) >= HELLO_INTERVAL) {
                // Also after a refusal: a controller whose firmware was fixed answers again.
                last_hello = Some(now);
                shared.queue_hello();
            }
        }
    }

    /// After bytes were taken: note a handshake's outcome, a device watchdog trip, an e-stop
    /// input or a fault code.
    fn after_frames(&self, shared: &mut Shared, was_up: bool, events: &mut Vec<Event>) {
        let name = &self.name;
        if let Some(refused) = shared.link.refused() {
            let fault = HardwareFault::new(
                FaultKind::Handshake,
                format!("motor controller on {name}: {refused}"),
            );
            // Every hello is refused again: said once.
            if shared.fault.as_ref() != Some(&fault) {
                events.push(Event::Refused(refused));
                shared.fault = Some(fault);
            }
            return;
        }
        let Some(device) = shared.link.device().copied() else { return };
        if !was_up {
            shared.handshakes += 1;
            shared.firmware = Some(device.firmware_name.as_str().to_owned());
            events.push(Event::Connected(device.firmware_name.as_str().to_owned()));
            // The first powers (zeros until the loop's) within the controller's watchdog.
            shared.queue_powers([0.0; 4], self.config.max_power);
        }
        let Some(sample) = shared.link.newest().copied() else { return };
        // The controller counts the times its watchdog stopped the motors: a rise is reported
        // (once) when the host hears of it, typically on its return.
        let before = shared.device_trips.replace(sample.watchdog_trips);
        let tripped = match before {
            // A reset controller counts from 0 again.
            Some(before) if sample.watchdog_trips >= before => sample.watchdog_trips - before,
            _ => sample.watchdog_trips.min(u16::from(before.is_some())),
        };
        if tripped > 0 {
            shared.watchdog_trips += u64::from(tripped);
            events.push(Event::Tripped(tripped));
        }
        if sample.state & state::WATCHDOG_TRIPPED != 0 || shared.link.disarmed() {
            // The controller stopped by itself (it heard nothing from us for its watchdog
            // period) and the host heard of it before saying hello again: a hello re-arms it.
            shared.link.restart();
            shared.fault = Some(HardwareFault::new(
                FaultKind::Handshake,
                format!(
                    "the motor controller on {name} reports its watchdog tripped; saying hello again"
                ),
            ));
            events.push(Event::Rearming);
            return;
        }
        shared.fault = if sample.state & state::ESTOP_INPUT != 0 {
            Some(HardwareFault::new(
                FaultKind::EstopInput,
                format!("the e-stop input of the motor controller on {name} is active"),
            ))
        } else if sample.fault_code != 0 {
            Some(HardwareFault::new(
                FaultKind::Device,
                format!("the motor controller on {name} reports fault code {}", sample.fault_code),
            ))
        } else {
            None
        };
    }

    fn reopen(&mut self, events: &mut Vec<Event>) {
        let Ok(port) = open_port(&self.config.path, self.config.baud) else { return };
        let Ok(write_port) = port.try_clone_native() else { return };
        let writer = lock(&self.shared).writer.clone();
        if writer.send(Outgoing::Port(write_port)).is_ok() {
            events.push(Event::Reopened);
            self.port = Some(port);
        }
    }
}
