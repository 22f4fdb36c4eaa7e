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
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use drive::WheelPowers;
use serialport::TTYPort;
use xdrive_link::frame::state;
use xdrive_link::{HandshakeError, HostConfig, HostLink, MAX_FRAME_LEN, Name, WATCHDOG_MS};

use crate::hardware::{EncoderReading, FaultKind, Hardware, HardwareFault};

/// The default baud rate, 8N1.
pub const DEFAULT_BAUD: u32 = 115_200;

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
            counts_per_rev: robot.ticks_per_rev.round().clamp(0.0, f64::from(u32::MAX)) as u32,
            max_power: robot.max_power,
        }
    }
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

/// What the reader, the writer and the loop share.
#[derive(Debug)]
struct Shared {
    link: HostLink,
    /// The link as the loop sees it: `None` while it is up.
    fault: Option<HardwareFault>,
    /// The last handshake's mismatch, while it lasts.
    refused: Option<HandshakeError>,
    bytes: u64,
    firmware: Option<String>,
    /// Handshakes completed.
    handshakes: u64,
    /// Device watchdog trips reported, since this host started.
    watchdog_trips: u64,
    /// The controller's own count of them in its newest sample.
    device_trips: Option<u16>,
}

/// What the writer is handed.
enum Outgoing {
    Frame(Vec<u8>),
    /// The reader reopened the port: write to this one from now on.
    Port(TTYPort),
}

/// A motor controller on a serial port. Dropping it sends zero powers and stops its threads.
pub struct SerialHardware {
    shared: Arc<Mutex<Shared>>,
    writer: Option<SyncSender<Outgoing>>,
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
    /// `handshake_timeout`) for the controller's hello. Every failure is a [`SerialError`]
    /// that says what to check; nothing is sent to the motors before a handshake succeeded.
    pub fn open(config: SerialConfig) -> Result<Self, SerialError> {
        let port = open_port(&config.path, config.baud)?;
        let port_name = config.path.display().to_string();
        let link = HostLink::new(HostConfig {
            host_name: Name::new(concat!("fleet ", env!("CARGO_PKG_VERSION"))),
            counts_per_rev: config.counts_per_rev,
        });
        let shared = Arc::new(Mutex::new(Shared {
            link,
            fault: Some(HardwareFault::new(
                FaultKind::Handshake,
                format!("waiting for the motor controller's hello on {port_name}"),
            )),
            refused: None,
            bytes: 0,
            firmware: None,
            handshakes: 0,
            watchdog_trips: 0,
            device_trips: None,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (writer_tx, writer_rx) = mpsc::sync_channel(WRITE_QUEUE);
        let write_port = port
            .try_clone_native()
            .map_err(|source| SerialError::Open { path: config.path.clone(), source })?;
        let writer = std::thread::Builder::new()
            .name(format!("serial-tx {port_name}"))
            .spawn(move || write_loop(write_port, writer_rx))
            .map_err(SerialError::Thread)?;
        let reader = Reader {
            config: config.clone(),
            port: Some(port),
            shared: shared.clone(),
            writer: writer_tx.clone(),
            stop: stop.clone(),
        };
        let reader = std::thread::Builder::new()
            .name(format!("serial-rx {port_name}"))
            .spawn(move || reader.run())
            .map_err(SerialError::Thread)?;
        let hardware = Self {
            shared,
            writer: Some(writer_tx),
            stop,
            threads: vec![reader, writer],
            port_name,
            max_power: config.max_power,
        };
        hardware.wait_for_handshake(&config)?;
        Ok(hardware)
    }

    fn wait_for_handshake(&self, config: &SerialConfig) -> Result<(), SerialError> {
        let started = Instant::now();
        loop {
            {
                let shared = lock(&self.shared);
                if let Some(source) = shared.refused {
                    return Err(SerialError::Handshake { path: config.path.clone(), source });
                }
                if shared.link.device().is_some() && shared.fault.is_none() {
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

    fn send(&self, frame: &[u8]) {
        if let Some(writer) = &self.writer {
            match writer.try_send(Outgoing::Frame(frame.to_vec())) {
                Ok(()) | Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {}
            }
        }
    }
}

impl Hardware for SerialHardware {
    fn read_encoders(&mut self) -> Result<EncoderReading, HardwareFault> {
        let mut shared = lock(&self.shared);
        if let Some(fault) = &shared.fault {
            return Err(fault.clone());
        }
        Ok(match shared.link.take_reading() {
            Some(reading) => EncoderReading {
                ticks: reading.deltas,
                sample_dt_s: Some(f64::from(reading.dt_us) * 1e-6),
                device_time_us: Some(reading.time_us),
            },
            // No new sample since the last tick: nothing counted yet.
            None => EncoderReading::default(),
        })
    }

    fn write_motor_powers(&mut self, powers: WheelPowers) -> Result<(), HardwareFault> {
        let mut out = [0u8; MAX_FRAME_LEN];
        let frame = {
            let mut shared = lock(&self.shared);
            if let Some(fault) = &shared.fault {
                return Err(fault.clone());
            }
            shared.link.powers_frame(powers, self.max_power, &mut out).map(<[u8]>::to_vec)
        };
        if let Some(frame) = frame {
            self.send(&frame);
        }
        Ok(())
    }

    fn link_status(&self) -> Option<proto::HardwareStatus> {
        let shared = lock(&self.shared);
        let sample = shared.link.newest().copied();
        let counters = shared.link.counters();
        Some(proto::HardwareStatus {
            kind: "serial".into(),
            port: self.port_name.clone(),
            firmware: shared.firmware.clone(),
            connected: shared.fault.is_none(),
            estop_input: sample.is_some_and(|s| s.state & state::ESTOP_INPUT != 0),
            fault_code: sample.map_or(0, |s| s.fault_code),
            supply_v: sample.filter(|s| s.supply_mv > 0).map(|s| f64::from(s.supply_mv) / 1000.0),
            device_watchdog_trips: shared.watchdog_trips,
            frames_received: counters.frames,
            frames_corrupt: counters.bad_frames,
            reconnects: shared.handshakes.saturating_sub(1),
        })
    }
}

impl Drop for SerialHardware {
    fn drop(&mut self) {
        // Zero powers first (the writer drains its queue before it sees the channel close).
        let _ = self.write_motor_powers([0.0; 4]);
        self.stop.store(true, Ordering::Relaxed);
        self.writer = None;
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

fn write_loop(mut port: TTYPort, frames: Receiver<Outgoing>) {
    while let Ok(outgoing) = frames.recv() {
        match outgoing {
            Outgoing::Frame(frame) => {
                // A full or vanished port drops the frame: the next tick sends the next one,
                // and the controller's watchdog covers a line that takes nothing.
                if let Err(error) = port.write_all(&frame) {
                    tracing::debug!(%error, "serial write failed");
                }
            }
            Outgoing::Port(new) => port = new,
        }
    }
}

struct Reader {
    config: SerialConfig,
    port: Option<TTYPort>,
    shared: Arc<Mutex<Shared>>,
    writer: SyncSender<Outgoing>,
    stop: Arc<AtomicBool>,
}

impl Reader {
    fn run(mut self) {
        let mut buf = [0u8; 256];
        let mut last_valid: Option<Instant> = None;
        let mut last_hello: Option<Instant> = None;
        let mut last_reopen = Instant::now();
        let name = self.config.path.display().to_string();
        while !self.stop.load(Ordering::Relaxed) {
            let Some(port) = self.port.as_mut() else {
                if last_reopen.elapsed() >= REOPEN_INTERVAL {
                    last_reopen = Instant::now();
                    self.reopen();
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
                    let valid = shared.link.push_bytes(&buf[..n]);
                    if valid > 0 {
                        last_valid = Some(now);
                    }
                    self.after_frames(&mut shared, was_up, &name);
                }
                Err(error) if error.kind() == std::io::ErrorKind::TimedOut => {}
                Err(error) => {
                    // The port went away (unplugged, reset, the emulator ended): reopen it.
                    let mut shared = lock(&self.shared);
                    shared.link.restart();
                    shared.fault = Some(HardwareFault::new(
                        FaultKind::Disconnected,
                        format!("serial port {name} failed ({error}); reopening it"),
                    ));
                    drop(shared);
                    self.port = None;
                    last_valid = None;
                    last_hello = None;
                    continue;
                }
            }
            let mut shared = lock(&self.shared);
            let up = shared.link.device().is_some();
            let silent = last_valid.is_none_or(|at| {
                now.duration_since(at) > Duration::from_millis(u64::from(WATCHDOG_MS))
            });
            if up && silent {
                shared.link.restart();
                shared.fault = Some(HardwareFault::new(
                    FaultKind::Silent,
                    format!(
                        "the motor controller on {name} has sent nothing valid for {WATCHDOG_MS} ms"
                    ),
                ));
                tracing::warn!(port = %name, "motor controller silent: motors off, reconnecting");
            }
            let handshaking = shared.link.device().is_none() && shared.refused.is_none();
            drop(shared);
            if handshaking && last_hello.is_none_or(|at| now.duration_since(at) >= HELLO_INTERVAL) {
                last_hello = Some(now);
                self.hello();
            }
        }
    }

    /// After bytes were taken: note a handshake's outcome, a device watchdog trip, an e-stop
    /// input or a fault code.
    fn after_frames(&self, shared: &mut Shared, was_up: bool, name: &str) {
        if let Some(refused) = shared.link.refused() {
            if shared.refused.is_none() {
                tracing::error!(port = %name, "motor controller refused: {refused}");
            }
            shared.refused = Some(refused);
            shared.fault = Some(HardwareFault::new(
                FaultKind::Handshake,
                format!("motor controller on {name}: {refused}"),
            ));
            return;
        }
        shared.refused = None;
        let Some(device) = shared.link.device().copied() else { return };
        if !was_up {
            shared.handshakes += 1;
            shared.firmware = Some(device.firmware_name.as_str().to_owned());
            tracing::info!(port = %name, firmware = device.firmware_name.as_str(), "motor controller connected");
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
            tracing::warn!(port = %name, times = tripped, "the motor controller's watchdog stopped its motors while the host was silent");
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
            tracing::warn!(port = %name, "motor controller watchdog tripped: reconnecting");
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

    fn hello(&self) {
        let mut out = [0u8; MAX_FRAME_LEN];
        let frame = lock(&self.shared).link.hello_frame(&mut out).map(<[u8]>::to_vec);
        if let Ok(frame) = frame {
            let _ = self.writer.try_send(Outgoing::Frame(frame));
        }
    }

    fn reopen(&mut self) {
        let Ok(port) = open_port(&self.config.path, self.config.baud) else { return };
        let Ok(write_port) = port.try_clone_native() else { return };
        if self.writer.send(Outgoing::Port(write_port)).is_ok() {
            tracing::info!(port = %self.config.path.display(), "serial port reopened");
            self.port = Some(port);
        }
    }
}
