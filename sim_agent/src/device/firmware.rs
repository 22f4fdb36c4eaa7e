//! [`SimFirmware`]: `xdrive_link::Firmware` over a simulated [`Body`] and a [`Pty`].

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use xdrive_link::codec::{self, FrameDecoder, MAX_FRAME_LEN};
use xdrive_link::frame::HelloResult;
use xdrive_link::{DeviceMessage, Firmware, HostMessage, Inputs, PROTOCOL_VERSION};

use crate::device::log::{DeviceLog, LineState, LoggedSample, PowerChange};
use crate::device::pty::{self, Pty};
use crate::device::uart;
use crate::hardware::ground_truth;
use crate::physics::SimRobot;
use crate::shared::WorldHardware;

/// What an emulated controller's motors move and its encoders count.
#[derive(Debug)]
pub enum Body {
    /// A robot of its own, in an empty world: the device's thread steps its physics.
    Own(Box<SimRobot>),
    /// A body in a [`crate::SharedWorld`] (walls, other robots, contacts), stepped by the
    /// world's task: `fleet demo --hardware serial-sim`.
    World {
        /// Its slot in the world.
        hardware: WorldHardware,
        /// The power range of its motors, `±max_power`.
        max_power: f64,
    },
}

impl Body {
    /// Moves its own physics on by `dt_s` (a world's body is moved by the world).
    pub fn step(&mut self, dt_s: f64) {
        if let Body::Own(sim) = self {
            sim.step(dt_s);
        }
    }

    fn read_encoder_deltas(&mut self) -> drive::WheelTicks {
        match self {
            Body::Own(sim) => sim.read_encoder_deltas(),
            Body::World { hardware, .. } => {
                robot::Hardware::read_encoders(hardware).map_or([0; 4], |reading| reading.ticks)
            }
        }
    }

    fn set_motor_powers(&mut self, powers: drive::WheelPowers) {
        match self {
            Body::Own(sim) => sim.set_motor_powers(powers),
            Body::World { hardware, .. } => {
                // A world's slot always takes them.
                let _ = robot::Hardware::write_motor_powers(hardware, powers);
            }
        }
    }

    fn max_power(&self) -> f64 {
        match self {
            Body::Own(sim) => sim.drive_config().max_power(),
            Body::World { max_power, .. } => *max_power,
        }
    }

    /// The true pose and velocities.
    pub fn truth(&self) -> robot::GroundTruth {
        match self {
            Body::Own(sim) => ground_truth(sim),
            Body::World { hardware, .. } => {
                robot::Hardware::ground_truth(hardware).unwrap_or_default()
            }
        }
    }
}

/// Supply voltage an emulated device reports until told otherwise, mV (a charged VEX V5
/// battery).
pub const DEFAULT_SUPPLY_MV: u16 = 12_600;

/// The firmware of an emulated motor controller: the simulator's motors and encoders, a
/// pty master as its UART.
///
/// - `now_us`: microseconds since the firmware was made (monotonic, wrapping at 2^32).
/// - `read_counts`: the simulator's encoder deltas summed into wrapping cumulative counts.
/// - `write_powers`: device units (`±power_max`) scaled to the simulator's `±max_power`.
/// - `read_bytes`/`write_bytes`: the pty master, never waiting; bytes the line does not take
///   are dropped and counted, as a UART's nobody listens to.
/// - The baud rate: when the host's configured speed ([`Pty::line_speed`], read by
///   [`SimFirmware::refresh_line`]) differs from the device's, every byte both ways goes
///   through [`uart::resample`], as a real UART at the wrong rate would garble it.
/// - `inputs`: the e-stop input, fault code and supply voltage of a shared handle
///   ([`SimFirmware::inputs_handle`]), for tests.
///
/// With a protocol-version override (tests of a host against a newer device), the hellos it
/// sends carry that version and refuse the host's (`VersionMismatch`), as a device of that
/// version would; the session the protocol layer opened anyway stays hidden: none of its
/// samples are sent and none of its powers reach the motors.
#[derive(Debug)]
pub struct SimFirmware {
    body: Body,
    pty: Pty,
    max_power: f64,
    power_max: u16,
    epoch: Instant,
    counts: [i32; 4],
    line: LineState,
    /// Bytes received (already garbled, on a mismatch) and not yet handed to the device.
    rx_pending: VecDeque<u8>,
    /// A second decoder over what the device reads, to time the host's valid frames.
    host_frames: FrameDecoder,
    protocol_version: Option<u16>,
    /// The powers on the motors, device units.
    powers: [i16; 4],
    inputs: Arc<Mutex<Inputs>>,
    log: Arc<Mutex<DeviceLog>>,
}

impl SimFirmware {
    /// The firmware of `body` on the line `pty`, at `device_baud`, powers in
    /// `-power_max ..= power_max`.
    pub fn new(body: Body, pty: Pty, device_baud: u32, power_max: u16) -> Self {
        let max_power = body.max_power();
        let line = LineState { device_baud, host_baud: pty.line_speed().unwrap_or(device_baud) };
        let log = DeviceLog { line, ..DeviceLog::default() };
        Self {
            body,
            pty,
            max_power,
            power_max: power_max.max(1),
            epoch: Instant::now(),
            counts: [0; 4],
            line,
            rx_pending: VecDeque::new(),
            host_frames: FrameDecoder::new(),
            protocol_version: None,
            powers: [0; 4],
            inputs: Arc::new(Mutex::new(Inputs {
                supply_mv: DEFAULT_SUPPLY_MV,
                ..Inputs::default()
            })),
            log: Arc::new(Mutex::new(log)),
        }
    }

    /// Speaks `version` in its hellos instead of [`PROTOCOL_VERSION`] (see the type's doc);
    /// `None` or the crate's own version changes nothing.
    pub fn with_protocol_version(mut self, version: Option<u16>) -> Self {
        self.protocol_version = version.filter(|version| *version != PROTOCOL_VERSION);
        self
    }

    /// The simulated body.
    pub fn body(&self) -> &Body {
        &self.body
    }

    /// The simulated body, mutably (to step it).
    pub fn body_mut(&mut self) -> &mut Body {
        &mut self.body
    }

    /// The line.
    pub fn pty(&self) -> &Pty {
        &self.pty
    }

    /// Reads the host's configured speed again; call it once a step.
    pub fn refresh_line(&mut self) {
        if let Ok(host_baud) = self.pty.line_speed()
            && host_baud != self.line.host_baud
        {
            self.line.host_baud = host_baud;
            tracing::debug!(
                device_baud = self.line.device_baud,
                host_baud,
                "the host changed the line speed"
            );
            lock(&self.log).line = self.line;
        }
    }

    /// The line's rates.
    pub fn line(&self) -> LineState {
        self.line
    }

    /// The e-stop input, fault code and supply voltage the firmware reports.
    pub fn inputs_handle(&self) -> &Arc<Mutex<Inputs>> {
        &self.inputs
    }

    /// The log it writes.
    pub fn log(&self) -> &Arc<Mutex<DeviceLog>> {
        &self.log
    }

    /// Sends `frame` (one whole frame, sentinel included), after the version override.
    fn send_frame(&mut self, frame: &[u8]) {
        let mut body = [0u8; MAX_FRAME_LEN];
        let len = frame.len().saturating_sub(1).min(body.len());
        body[..len].copy_from_slice(&frame[..len]);
        let mut rewritten = [0u8; MAX_FRAME_LEN];
        let mut bytes = frame;
        match codec::decode::<DeviceMessage>(&mut body[..len]) {
            Ok(DeviceMessage::Hello(mut hello)) => {
                lock(&self.log).hellos_sent += 1;
                if let Some(version) = self.protocol_version {
                    hello.protocol_version = version;
                    hello.result = HelloResult::VersionMismatch as u8;
                    match codec::encode(&DeviceMessage::Hello(hello), &mut rewritten) {
                        Ok(frame) => bytes = frame,
                        Err(error) => tracing::warn!(%error, "re-encoding a hello"),
                    }
                }
            }
            Ok(DeviceMessage::Sample(sample)) => {
                if self.protocol_version.is_some() {
                    return;
                }
                lock(&self.log).push_sample(LoggedSample {
                    at: Instant::now(),
                    time_us: sample.time_us,
                    counts: sample.counts,
                    state: sample.state,
                    applied_seq: sample.applied_seq,
                });
            }
            Err(error) => tracing::warn!(%error, "the device sent a frame it cannot read back"),
        }
        let garbled;
        if self.line.mismatch() {
            garbled = uart::resample(bytes, self.line.device_baud, self.line.host_baud);
            bytes = &garbled;
        }
        let written = match pty::write_now(self.pty.master(), bytes) {
            Ok(written) => written,
            Err(error) => {
                tracing::debug!(%error, "writing to the pty");
                0
            }
        };
        if written < bytes.len() {
            lock(&self.log).dropped_tx_bytes += (bytes.len() - written) as u64;
        }
    }
}

impl Firmware for SimFirmware {
    fn now_us(&mut self) -> u32 {
        self.epoch.elapsed().as_micros() as u32
    }

    fn read_counts(&mut self) -> [i32; 4] {
        let deltas = self.body.read_encoder_deltas();
        for (count, delta) in self.counts.iter_mut().zip(deltas) {
            *count = count.wrapping_add(delta);
        }
        self.counts
    }

    fn write_powers(&mut self, powers: [i16; 4]) {
        // A device that refused the host's hello never drives.
        let powers = if self.protocol_version.is_some() { [0; 4] } else { powers };
        let scale = self.max_power / f64::from(self.power_max);
        self.body.set_motor_powers(powers.map(|power| f64::from(power) * scale));
        let mut log = lock(&self.log);
        if powers != self.powers || log.power_changes.is_empty() {
            self.powers = powers;
            log.push_powers(PowerChange { at: Instant::now(), powers });
        }
    }

    fn read_bytes(&mut self, buf: &mut [u8]) -> usize {
        if self.rx_pending.len() < buf.len() {
            let mut raw = [0u8; 256];
            let n = match pty::read_now(self.pty.master(), &mut raw) {
                Ok(n) => n,
                Err(error) => {
                    tracing::debug!(%error, "reading the pty");
                    0
                }
            };
            if self.line.mismatch() {
                let garbled = uart::resample(&raw[..n], self.line.host_baud, self.line.device_baud);
                self.rx_pending.extend(garbled);
            } else {
                self.rx_pending.extend(&raw[..n]);
            }
        }
        let n = buf.len().min(self.rx_pending.len());
        for (slot, byte) in buf.iter_mut().zip(self.rx_pending.drain(..n)) {
            *slot = byte;
        }
        let mut frames = 0;
        for &byte in &buf[..n] {
            if let Some(Ok(_)) = self.host_frames.push::<HostMessage>(byte) {
                frames += 1;
            }
        }
        if frames > 0 {
            let mut log = lock(&self.log);
            log.host_frames += frames;
            log.last_host_frame = Some(Instant::now());
        }
        n
    }

    fn write_bytes(&mut self, bytes: &[u8]) {
        // `Device` hands over one whole frame per call.
        self.send_frame(bytes);
    }

    fn inputs(&mut self) -> Inputs {
        *lock(&self.inputs)
    }
}

/// The lock, whether or not another thread panicked holding it (the data stays usable).
pub(crate) fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}
