//! Shared helpers of the integration tests: a firmware whose clock, encoders and bytes the
//! test controls, and frame helpers.

#![allow(dead_code)]

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;

use xdrive_link::frame::capability;
use xdrive_link::{
    DeviceInfo, DeviceMessage, Firmware, FrameDecoder, HostConfig, HostHello, HostMessage, Inputs,
    MAX_FRAME_LEN, Name, PROTOCOL_VERSION, Powers, WHEEL_COUNT, codec,
};

/// Counts per revolution of the tests' device and host.
pub const COUNTS_PER_REV: u32 = 900;

/// What a [`FakeFirmware`] shares with its test.
#[derive(Debug, Default)]
pub struct FwState {
    /// The clock, µs (wraps).
    pub now_us: u32,
    /// What `read_counts` returns.
    pub counts: [i32; 4],
    /// Bytes the device will read.
    pub rx: VecDeque<u8>,
    /// Bytes the device wrote.
    pub tx: Vec<u8>,
    /// Every `write_powers`, in order.
    pub written: Vec<[i16; 4]>,
    /// What `inputs` returns.
    pub inputs: Inputs,
    /// At most this many bytes per `read_bytes` (0: as many as fit).
    pub read_chunk: usize,
}

/// A firmware over shared state: clone it to keep a handle on what the device sees.
#[derive(Debug, Clone, Default)]
pub struct FakeFirmware(pub Rc<RefCell<FwState>>);

impl FakeFirmware {
    pub fn new(now_us: u32) -> Self {
        let firmware = Self::default();
        firmware.0.borrow_mut().now_us = now_us;
        firmware
    }

    pub fn state(&self) -> std::cell::RefMut<'_, FwState> {
        self.0.borrow_mut()
    }

    pub fn now(&self) -> u32 {
        self.0.borrow().now_us
    }

    pub fn advance_us(&self, us: u32) {
        let mut state = self.0.borrow_mut();
        state.now_us = state.now_us.wrapping_add(us);
    }

    pub fn receive(&self, bytes: &[u8]) {
        self.0.borrow_mut().rx.extend(bytes);
    }

    /// Takes what the device wrote, decoded (panics on a frame that does not decode).
    pub fn sent(&self) -> Vec<DeviceMessage> {
        let bytes = std::mem::take(&mut self.0.borrow_mut().tx);
        let mut decoder = FrameDecoder::new();
        bytes
            .iter()
            .filter_map(|b| decoder.push::<DeviceMessage>(*b))
            .map(|r| r.expect("the device sends valid frames"))
            .collect()
    }

    pub fn written(&self) -> Vec<[i16; 4]> {
        self.0.borrow().written.clone()
    }
}

impl Firmware for FakeFirmware {
    fn now_us(&mut self) -> u32 {
        self.0.borrow().now_us
    }

    fn read_counts(&mut self) -> [i32; 4] {
        self.0.borrow().counts
    }

    fn write_powers(&mut self, powers: [i16; 4]) {
        self.0.borrow_mut().written.push(powers);
    }

    fn read_bytes(&mut self, buf: &mut [u8]) -> usize {
        let mut state = self.0.borrow_mut();
        let mut n = buf.len().min(state.rx.len());
        if state.read_chunk > 0 {
            n = n.min(state.read_chunk);
        }
        for (slot, byte) in buf.iter_mut().zip(state.rx.drain(..n)) {
            *slot = byte;
        }
        n
    }

    fn write_bytes(&mut self, bytes: &[u8]) {
        self.0.borrow_mut().tx.extend_from_slice(bytes);
    }

    fn inputs(&mut self) -> Inputs {
        self.0.borrow().inputs
    }
}

/// The tests' device: 900 counts per revolution, ±127, a sample every 10 ms.
pub fn info() -> DeviceInfo {
    DeviceInfo {
        firmware_name: Name::new("test-fw 1.0"),
        counts_per_rev: COUNTS_PER_REV,
        power_max: 127,
        sample_period_us: 10_000,
        capabilities: capability::SUPPLY_VOLTAGE | capability::ESTOP_INPUT,
        boot_id: 0xB007_0001,
    }
}

pub fn host_config() -> HostConfig {
    HostConfig { host_name: Name::new("test-host"), counts_per_rev: COUNTS_PER_REV }
}

/// A host hello the tests' device accepts.
pub fn host_hello() -> HostHello {
    HostHello {
        protocol_version: PROTOCOL_VERSION,
        host_name: Name::new("test-host"),
        wheel_count: WHEEL_COUNT,
        counts_per_rev: COUNTS_PER_REV,
    }
}

pub fn frame<T: serde::Serialize>(message: &T) -> Vec<u8> {
    let mut out = [0; MAX_FRAME_LEN];
    codec::encode(message, &mut out).expect("every message fits").to_vec()
}

pub fn hello_frame(hello: HostHello) -> Vec<u8> {
    frame(&HostMessage::Hello(hello))
}

pub fn powers_frame(seq: u32, powers: [i16; 4]) -> Vec<u8> {
    frame(&HostMessage::Powers(Powers { seq, powers }))
}
