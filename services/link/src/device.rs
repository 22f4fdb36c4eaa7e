//! The device side: a motor controller speaking the link, with no I/O of its own.
//!
//! A firmware implements [`Firmware`] (read the counts, write the powers, read a microsecond
//! clock, move bytes) and calls [`Device::poll`] from its main loop, as often as it can (at
//! least every millisecond or two). `poll` does everything the protocol asks of a device:
//! answers hellos, applies powers in sequence, stops the motors when the host falls silent
//! for [`WATCHDOG_MS`], holds them at zero on an e-stop input or a fault, and sends a
//! [`Sample`] every `sample_period_us`. `docs/porting.md` walks through a port.

use crate::codec::{self, FrameDecoder, MAX_FRAME_LEN};
use crate::frame::{
    DeviceHello, DeviceMessage, HelloResult, HostHello, HostMessage, Name, PROTOCOL_VERSION,
    Powers, Sample, WATCHDOG_MS, WHEEL_COUNT, state,
};

/// What a firmware provides. Every method must return promptly: `poll` is called in a loop.
pub trait Firmware {
    /// A free-running microsecond clock (wrapping at 2^32).
    fn now_us(&mut self) -> u32;
    /// The four cumulative encoder counts, wheel order front-right, front-left, back-left,
    /// back-right, positive along each wheel's drive direction (wrapping).
    fn read_counts(&mut self) -> [i32; 4];
    /// Sets the four motor powers, each in `-power_max ..= power_max`.
    fn write_powers(&mut self, powers: [i16; 4]);
    /// Copies received bytes into `buf` without waiting; returns how many (0: none now).
    fn read_bytes(&mut self, buf: &mut [u8]) -> usize;
    /// Queues bytes for sending. A link with nobody listening may drop them.
    fn write_bytes(&mut self, bytes: &[u8]);
    /// The e-stop input, a fault code and the supply voltage, where the hardware has them.
    /// The default has none of them.
    fn inputs(&mut self) -> Inputs {
        Inputs::default()
    }
}

/// Inputs a firmware may report ([`Firmware::inputs`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Inputs {
    /// The e-stop input is active.
    pub estop: bool,
    /// A fault code ([`crate::frame::fault`]), 0 when none.
    pub fault_code: u16,
    /// Supply voltage, mV; 0 when not measured.
    pub supply_mv: u16,
}

/// What a device says about itself in its hello.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceInfo {
    /// The firmware's name, at most 16 bytes.
    pub firmware_name: Name,
    /// Encoder counts per wheel revolution.
    pub counts_per_rev: u32,
    /// Powers run over `-power_max ..= power_max`, 1 to 32 767.
    pub power_max: u16,
    /// How often a [`Sample`] is sent, µs (10 000 is a good choice for a 25 ms host loop).
    pub sample_period_us: u32,
    /// [`crate::frame::capability`] bits.
    pub capabilities: u32,
    /// Differs between power-ups ([`DeviceHello::boot_id`]); 0 when the firmware has nothing
    /// that does.
    pub boot_id: u32,
}

/// Counters of a device, for its own diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DeviceCounters {
    /// Frames from the host that failed their check.
    pub bad_frames: u64,
    /// Powers frames applied.
    pub applied: u64,
    /// Powers frames ignored (not newer than the last applied, or no session).
    pub ignored: u64,
    /// Times the watchdog stopped the motors.
    pub watchdog_trips: u64,
    /// Samples sent.
    pub samples: u64,
}

/// The protocol state of one device around its firmware.
pub struct Device<F: Firmware> {
    firmware: F,
    info: DeviceInfo,
    decoder: FrameDecoder,
    /// A hello was accepted: samples are streamed.
    session: bool,
    /// Powers are applied (a session, and no watchdog trip since its hello).
    armed: bool,
    watchdog_tripped: bool,
    last_valid_rx_us: u32,
    last_sample_us: u32,
    applied_seq: Option<u32>,
    /// The powers last written to the motors.
    powers: [i16; 4],
    counters: DeviceCounters,
}

impl<F: Firmware> Device<F> {
    /// A device with its motors stopped, waiting for a host's hello.
    pub fn new(mut firmware: F, info: DeviceInfo) -> Self {
        firmware.write_powers([0; 4]);
        let now = firmware.now_us();
        Self {
            firmware,
            info,
            decoder: FrameDecoder::new(),
            session: false,
            armed: false,
            watchdog_tripped: false,
            last_valid_rx_us: now,
            last_sample_us: now,
            applied_seq: None,
            powers: [0; 4],
            counters: DeviceCounters::default(),
        }
    }

    /// One pass: take what arrived, run the watchdog and the inputs, send a sample when due.
    pub fn poll(&mut self) {
        let mut buf = [0u8; MAX_FRAME_LEN];
        loop {
            let n = self.firmware.read_bytes(&mut buf).min(buf.len());
            for &byte in &buf[..n] {
                match self.decoder.push::<HostMessage>(byte) {
                    Some(Ok(message)) => self.handle(message),
                    Some(Err(_)) => self.counters.bad_frames += 1,
                    None => {}
                }
            }
            if n < buf.len() {
                break;
            }
        }
        let now = self.firmware.now_us();
        if self.armed && now.wrapping_sub(self.last_valid_rx_us) > WATCHDOG_MS * 1000 {
            self.armed = false;
            self.watchdog_tripped = true;
            self.counters.watchdog_trips += 1;
            self.set_powers([0; 4]);
        }
        let inputs = self.firmware.inputs();
        if inputs.estop || inputs.fault_code != 0 {
            self.set_powers([0; 4]);
        }
        if self.session && now.wrapping_sub(self.last_sample_us) >= self.info.sample_period_us {
            self.last_sample_us = now;
            self.send_sample(now, inputs);
        }
    }

    fn handle(&mut self, message: HostMessage) {
        self.last_valid_rx_us = self.firmware.now_us();
        match message {
            HostMessage::Hello(hello) => self.hello(&hello),
            HostMessage::Powers(powers) => self.apply(&powers),
        }
    }

    fn hello(&mut self, hello: &HostHello) {
        let result = if hello.protocol_version != PROTOCOL_VERSION {
            HelloResult::VersionMismatch
        } else if hello.wheel_count != WHEEL_COUNT {
            HelloResult::WheelCountMismatch
        } else if hello.counts_per_rev != self.info.counts_per_rev {
            HelloResult::CountsPerRevMismatch
        } else {
            HelloResult::Accepted
        };
        let accepted = result == HelloResult::Accepted;
        self.session = accepted;
        self.armed = accepted;
        self.watchdog_tripped = false;
        self.applied_seq = None;
        self.set_powers([0; 4]);
        self.send(&DeviceMessage::Hello(DeviceHello {
            protocol_version: PROTOCOL_VERSION,
            firmware_name: self.info.firmware_name,
            wheel_count: WHEEL_COUNT,
            counts_per_rev: self.info.counts_per_rev,
            power_max: self.info.power_max,
            sample_period_us: self.info.sample_period_us,
            capabilities: self.info.capabilities,
            boot_id: self.info.boot_id,
            result: result as u8,
        }));
        // The first sample follows the hello at once: the host's odometry starts from it.
        if accepted {
            let now = self.firmware.now_us();
            self.last_sample_us = now;
            let inputs = self.firmware.inputs();
            self.send_sample(now, inputs);
        }
    }

    fn apply(&mut self, powers: &Powers) {
        let newer = self.applied_seq.is_none_or(|last| (powers.seq.wrapping_sub(last) as i32) > 0);
        if !self.armed || !newer {
            self.counters.ignored += 1;
            return;
        }
        self.applied_seq = Some(powers.seq);
        self.counters.applied += 1;
        let max = i16::try_from(self.info.power_max).unwrap_or(i16::MAX);
        let inputs = self.firmware.inputs();
        let held = inputs.estop || inputs.fault_code != 0;
        self.set_powers(if held { [0; 4] } else { powers.powers.map(|p| p.clamp(-max, max)) });
    }

    fn set_powers(&mut self, powers: [i16; 4]) {
        if powers != self.powers {
            self.powers = powers;
            self.firmware.write_powers(powers);
        }
    }

    fn send_sample(&mut self, now: u32, inputs: Inputs) {
        let mut bits = 0;
        for (on, bit) in [
            (self.armed, state::ARMED),
            (self.watchdog_tripped, state::WATCHDOG_TRIPPED),
            (inputs.estop, state::ESTOP_INPUT),
            (inputs.fault_code != 0, state::FAULT),
        ] {
            if on {
                bits |= bit;
            }
        }
        let sample = Sample {
            time_us: now,
            counts: self.firmware.read_counts(),
            applied_seq: self.applied_seq.unwrap_or(0),
            state: bits,
            fault_code: inputs.fault_code,
            supply_mv: inputs.supply_mv,
            bad_frames: self.counters.bad_frames as u16,
            watchdog_trips: self.counters.watchdog_trips as u16,
        };
        self.counters.samples += 1;
        self.send(&DeviceMessage::Sample(sample));
    }

    fn send(&mut self, message: &DeviceMessage) {
        let mut out = [0u8; MAX_FRAME_LEN];
        if let Ok(frame) = codec::encode(message, &mut out) {
            self.firmware.write_bytes(frame);
        }
    }

    /// The firmware.
    pub fn firmware(&self) -> &F {
        &self.firmware
    }

    /// The firmware, mutably.
    pub fn firmware_mut(&mut self) -> &mut F {
        &mut self.firmware
    }

    /// The powers last written to the motors.
    pub fn powers(&self) -> [i16; 4] {
        self.powers
    }

    /// Whether the host's powers are applied now.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Counters since the device started.
    pub fn counters(&self) -> DeviceCounters {
        self.counters
    }
}
