//! The host side of the link, sans-IO: the handshake, the encoder differencing and the
//! powers' sequence. The robot service's serial driver feeds it bytes and asks it for frames.
//!
//! The device sends cumulative counts stamped with its own clock; the host differences the
//! newest sample it has against the last one it used. A lost or corrupt sample therefore
//! loses no ticks (the next one carries them), and the interval comes from the device's
//! clock. A new session with a device of another power-up (a first hello, or one after a
//! reset) starts from its first sample, so the odometry continues from the new counts
//! without a jump; a session with the same power-up (the same non-zero `boot_id`, after a
//! link outage or a watchdog trip) differences across the gap, so no tick is lost.

use crate::codec::{self, FrameDecoder, FrameError};
use crate::frame::{
    DeviceHello, DeviceMessage, HelloResult, HostHello, HostMessage, Name, PROTOCOL_VERSION,
    Powers, Sample, WATCHDOG_MS, WHEEL_COUNT, state,
};

/// What the host expects of the device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HostConfig {
    /// The host software's name, sent in its hello.
    pub host_name: Name,
    /// Encoder counts per wheel revolution of the robot's configuration.
    pub counts_per_rev: u32,
}

/// Why a handshake failed. Nothing is sent to the motors after one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HandshakeError {
    /// The device speaks another protocol version.
    Version {
        /// The device's.
        device: u16,
    },
    /// The device refused the host's hello.
    Refused {
        /// Its [`HelloResult`] code.
        code: u8,
    },
    /// The device drives another number of wheels.
    WheelCount {
        /// The device's.
        device: u8,
    },
    /// The device counts another number of encoder counts per revolution.
    CountsPerRev {
        /// The device's.
        device: u32,
        /// The host's configuration's.
        host: u32,
    },
    /// The device's power range is empty or beyond an `i16`.
    PowerRange {
        /// The device's `power_max`.
        device: u16,
    },
    /// The device samples less often than its watchdog period, or never.
    SamplePeriod {
        /// The device's, µs.
        device_us: u32,
    },
}

impl core::fmt::Display for HandshakeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            HandshakeError::Version { device } => write!(
                f,
                "the device speaks link protocol v{device}, this host speaks v{PROTOCOL_VERSION}: update the firmware or the fleet so that both speak the same version"
            ),
            HandshakeError::Refused { code } => {
                let why = match HelloResult::from_code(code) {
                    Some(HelloResult::VersionMismatch) => "it speaks another protocol version",
                    Some(HelloResult::WheelCountMismatch) => "it drives another number of wheels",
                    Some(HelloResult::CountsPerRevMismatch) => {
                        "its encoder counts per revolution differ from the robot configuration's ticks_per_rev"
                    }
                    Some(HelloResult::Accepted) | None => "for a reason this host does not know",
                };
                write!(f, "the device refused the hello (code {code}): {why}")
            }
            HandshakeError::WheelCount { device } => {
                write!(f, "the device drives {device} wheels; an X-drive has {WHEEL_COUNT}")
            }
            HandshakeError::CountsPerRev { device, host } => write!(
                f,
                "the device counts {device} encoder counts per revolution, the robot configuration says ticks_per_rev = {host}"
            ),
            HandshakeError::PowerRange { device } => {
                write!(f, "the device's power range ±{device} is not within 1 ..= 32767")
            }
            HandshakeError::SamplePeriod { device_us } => write!(
                f,
                "the device samples every {device_us} µs; the link needs a sample at least every {WATCHDOG_MS} ms"
            ),
        }
    }
}

impl core::error::Error for HandshakeError {}

/// Encoder deltas between two samples the host used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reading {
    /// Counts per wheel since the previous reading.
    pub deltas: [i32; 4],
    /// The device-clock interval they cover, µs.
    pub dt_us: u32,
    /// The device's clock at the newer sample, µs.
    pub time_us: u32,
}

/// Counters of the host side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HostCounters {
    /// Frames that passed their check.
    pub frames: u64,
    /// Frames dropped: failed COBS or the CRC, too long, or of an unknown type.
    pub bad_frames: u64,
    /// Samples that were not newer than the newest one (duplicates).
    pub stale_samples: u64,
}

/// The host's state of one link.
#[derive(Debug, Clone)]
pub struct HostLink {
    config: HostConfig,
    decoder: FrameDecoder,
    device: Option<DeviceHello>,
    refused: Option<HandshakeError>,
    used: Option<Sample>,
    newest: Option<Sample>,
    next_seq: u32,
    counters: HostCounters,
    /// The `boot_id` of the last accepted device hello.
    last_boot_id: Option<u32>,
}

impl HostLink {
    /// A link waiting for its handshake.
    pub fn new(config: HostConfig) -> Self {
        Self {
            config,
            decoder: FrameDecoder::new(),
            device: None,
            refused: None,
            used: None,
            newest: None,
            next_seq: 1,
            counters: HostCounters::default(),
            last_boot_id: None,
        }
    }

    /// The host's hello, as a frame into `out`.
    pub fn hello_frame<'a>(&self, out: &'a mut [u8]) -> Result<&'a [u8], FrameError> {
        codec::encode(
            &HostMessage::Hello(HostHello {
                protocol_version: PROTOCOL_VERSION,
                host_name: self.config.host_name,
                wheel_count: WHEEL_COUNT,
                counts_per_rev: self.config.counts_per_rev,
            }),
            out,
        )
    }

    /// Forgets the session: the next accepted hello starts a new one (continuing the
    /// differencing only if it comes from the same power-up of the device).
    pub fn restart(&mut self) {
        self.device = None;
        self.refused = None;
        self.newest = None;
        self.decoder = FrameDecoder::new();
    }

    /// Takes received bytes; returns how many valid frames they completed.
    pub fn push_bytes(&mut self, bytes: &[u8]) -> usize {
        let mut valid = 0;
        for &byte in bytes {
            match self.decoder.push::<DeviceMessage>(byte) {
                Some(Ok(message)) => {
                    valid += 1;
                    self.counters.frames += 1;
                    self.handle(message);
                }
                Some(Err(_)) => self.counters.bad_frames += 1,
                None => {}
            }
        }
        valid
    }

    fn handle(&mut self, message: DeviceMessage) {
        match message {
            DeviceMessage::Hello(hello) => {
                // The same power-up of the device counted on while the link was down: the
                // next sample is differenced against the last one used, across the gap.
                let same_boot = hello.boot_id != 0 && self.last_boot_id == Some(hello.boot_id);
                if !same_boot {
                    self.used = None;
                }
                self.newest = None;
                match check(&self.config, &hello) {
                    Ok(()) => {
                        self.device = Some(hello);
                        self.refused = None;
                        self.last_boot_id = Some(hello.boot_id);
                    }
                    Err(error) => {
                        self.device = None;
                        self.refused = Some(error);
                    }
                }
            }
            // Samples count only within a session the host accepted.
            DeviceMessage::Sample(sample) if self.device.is_some() => {
                let newer = self
                    .newest
                    .is_none_or(|newest| (sample.time_us.wrapping_sub(newest.time_us) as i32) > 0);
                if !newer {
                    self.counters.stale_samples += 1;
                    return;
                }
                self.newest = Some(sample);
                // The baseline stays the last sample used only while this one is newer than
                // it on the device clock. After a gap of over 2^31 µs (a same-boot session
                // after 36 min away) it is not, `take_reading` would wait for the clock to
                // wrap (up to 36 more minutes), so the session starts afresh from this sample.
                let after_used = self
                    .used
                    .is_some_and(|used| (sample.time_us.wrapping_sub(used.time_us) as i32) > 0);
                if !after_used {
                    self.used = Some(sample);
                }
            }
            DeviceMessage::Sample(_) => {}
        }
    }

    /// The device's hello, once a handshake succeeded.
    pub fn device(&self) -> Option<&DeviceHello> {
        self.device.as_ref()
    }

    /// Why the last handshake failed, if it did.
    pub fn refused(&self) -> Option<HandshakeError> {
        self.refused
    }

    /// The newest sample of this session.
    pub fn newest(&self) -> Option<&Sample> {
        self.newest.as_ref()
    }

    /// The session is open but the device no longer applies powers (its watchdog tripped):
    /// the host must say hello again.
    pub fn disarmed(&self) -> bool {
        self.device.is_some() && self.newest.is_some_and(|sample| sample.state & state::ARMED == 0)
    }

    /// The deltas since the last reading, when a newer sample has arrived.
    pub fn take_reading(&mut self) -> Option<Reading> {
        let (used, newest) = (self.used?, self.newest?);
        let dt_us = newest.time_us.wrapping_sub(used.time_us);
        if dt_us as i32 <= 0 {
            return None;
        }
        self.used = Some(newest);
        let mut deltas = [0; 4];
        for (delta, (new, old)) in deltas.iter_mut().zip(newest.counts.iter().zip(used.counts)) {
            *delta = new.wrapping_sub(old);
        }
        Some(Reading { deltas, dt_us, time_us: newest.time_us })
    }

    /// A powers frame for `powers` in the host's units (`-max_power ..= max_power`), scaled
    /// to the device's range, into `out`; `None` before a handshake succeeded.
    pub fn powers_frame<'a>(
        &mut self,
        powers: [f64; 4],
        max_power: f64,
        out: &'a mut [u8],
    ) -> Option<&'a [u8]> {
        let device_max = f64::from(self.device?.power_max);
        let scale = if max_power > 0.0 { device_max / max_power } else { 0.0 };
        let powers = powers.map(|power| {
            let scaled = power * scale;
            // NaN (never produced by the mixer) reads as 0; the clamp keeps the device's range.
            let scaled = if scaled.is_nan() { 0.0 } else { scaled.clamp(-device_max, device_max) };
            round(scaled) as i16
        });
        let seq = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1).max(1);
        codec::encode(&HostMessage::Powers(Powers { seq, powers }), out).ok()
    }

    /// Counters since the link was made.
    pub fn counters(&self) -> HostCounters {
        self.counters
    }
}

/// Rounds half away from zero without `std` (`f64::round` needs it).
fn round(value: f64) -> f64 {
    let truncated = value as i64 as f64;
    let rest = value - truncated;
    if rest >= 0.5 {
        truncated + 1.0
    } else if rest <= -0.5 {
        truncated - 1.0
    } else {
        truncated
    }
}

fn check(config: &HostConfig, hello: &DeviceHello) -> Result<(), HandshakeError> {
    if hello.protocol_version != PROTOCOL_VERSION {
        return Err(HandshakeError::Version { device: hello.protocol_version });
    }
    // What the device's hello says of itself is checked before its verdict, so that a
    // mismatch names both values rather than only the device's refusal code.
    if hello.wheel_count != WHEEL_COUNT {
        return Err(HandshakeError::WheelCount { device: hello.wheel_count });
    }
    if hello.counts_per_rev != config.counts_per_rev {
        return Err(HandshakeError::CountsPerRev {
            device: hello.counts_per_rev,
            host: config.counts_per_rev,
        });
    }
    if hello.power_max == 0 || hello.power_max > i16::MAX as u16 {
        return Err(HandshakeError::PowerRange { device: hello.power_max });
    }
    if hello.sample_period_us == 0 || hello.sample_period_us > WATCHDOG_MS * 1000 {
        return Err(HandshakeError::SamplePeriod { device_us: hello.sample_period_us });
    }
    if hello.result != HelloResult::Accepted as u8 {
        return Err(HandshakeError::Refused { code: hello.result });
    }
    Ok(())
}
