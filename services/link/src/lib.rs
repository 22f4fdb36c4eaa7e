//! # xdrive-link: the serial link between the robot service and its motor controller
//!
//! One crate for both ends of the wire, `#![no_std]` and without allocation, so that a
//! firmware (vexide on a V5, embassy on an RP2040, an Arduino-class board) and the robot
//! service share every frame definition:
//!
//! - [`frame`]: the messages, with the protocol version and the flag bits;
//! - [`codec`]: framing, `COBS(postcard(message) ‖ CRC-32) ‖ 0x00`;
//! - [`device`]: the device side around a firmware's [`device::Firmware`];
//! - [`host`]: the host side (handshake, encoder differencing, powers' sequence).
//!
//! Neither side does I/O or reads a clock of its own: the device reads its firmware's
//! microsecond clock, the host is handed bytes. The byte-by-byte protocol is in
//! `docs/serial-link.md`, the porting guide in `docs/porting.md`.

#![no_std]

pub mod codec;
pub mod device;
pub mod frame;
pub mod host;

pub use codec::{FrameDecoder, FrameError, MAX_FRAME_LEN};
pub use device::{Device, DeviceInfo, Firmware, Inputs};
pub use frame::{
    DEFAULT_BAUD, DeviceHello, DeviceMessage, HostHello, HostMessage, Name, PROTOCOL_VERSION,
    Powers, Sample, WATCHDOG_MS, WHEEL_COUNT,
};
pub use host::{HandshakeError, HostConfig, HostLink, Reading};
