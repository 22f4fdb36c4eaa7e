//! Framing: `COBS(message ‖ CRC-32) ‖ 0x00`, on postcard's flavors.
//!
//! A message is serialized by postcard (fixed-width little-endian integers, see
//! [`crate::frame`]), its CRC-32 (ISO-HDLC, the zlib/Ethernet one) is appended little-endian,
//! and the whole is COBS-encoded and ended by one zero byte. A receiver reads bytes up to a
//! zero, undoes COBS, checks the CRC and only then decodes: a frame that fails any step is
//! dropped whole and nothing of it is applied. Resynchronizing after garbage takes one zero
//! byte.

use crc::{CRC_32_ISO_HDLC, Crc};
use postcard::ser_flavors::crc::CrcModifier;
use postcard::ser_flavors::{Cobs, Slice};
use serde::Serialize;
use serde::de::DeserializeOwned;

/// The frame check: CRC-32/ISO-HDLC (poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF).
pub const CRC: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// Longest encoded frame, sentinel included, bytes. Every message fits with room to spare;
/// a receiver drops anything longer between two zero bytes.
pub const MAX_FRAME_LEN: usize = 64;

/// Why a frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// More than [`MAX_FRAME_LEN`] bytes arrived without a zero byte.
    TooLong,
    /// The bytes are not valid COBS.
    Cobs,
    /// The CRC does not match: the frame was corrupted.
    Crc,
    /// The CRC matches but the content is not a known message of the right length.
    Malformed,
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            FrameError::TooLong => "frame longer than 64 bytes",
            FrameError::Cobs => "invalid COBS encoding",
            FrameError::Crc => "CRC mismatch",
            FrameError::Malformed => "unknown message type or wrong length",
        })
    }
}

impl core::error::Error for FrameError {}

/// Encodes `message` as one frame into `out`, returning the bytes to send (sentinel included).
/// Fails only when `out` is too short, which a [`MAX_FRAME_LEN`] buffer never is for the
/// link's messages.
pub fn encode<'a, T: Serialize>(message: &T, out: &'a mut [u8]) -> Result<&'a [u8], FrameError> {
    let flavor = Cobs::try_new(Slice::new(out)).map_err(|_| FrameError::TooLong)?;
    let frame = postcard::serialize_with_flavor(message, CrcModifier::new(flavor, CRC.digest()))
        .map_err(|_| FrameError::TooLong)?;
    Ok(frame)
}

/// Reassembles frames from a byte stream, one byte at a time, in a fixed buffer.
#[derive(Debug, Clone)]
pub struct FrameDecoder {
    buf: [u8; MAX_FRAME_LEN],
    len: usize,
    overflow: bool,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self { buf: [0; MAX_FRAME_LEN], len: 0, overflow: false }
    }
}

impl FrameDecoder {
    /// A decoder waiting for the start of a frame.
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes the next byte of the stream; at a frame's end, returns its message or why it
    /// was dropped. Empty frames (two zero bytes in a row) are skipped.
    pub fn push<T: DeserializeOwned>(&mut self, byte: u8) -> Option<Result<T, FrameError>> {
        if byte != 0 {
            if self.len < MAX_FRAME_LEN {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            return None;
        }
        let len = core::mem::take(&mut self.len);
        if core::mem::take(&mut self.overflow) {
            return Some(Err(FrameError::TooLong));
        }
        if len == 0 {
            return None;
        }
        Some(decode(&mut self.buf[..len]))
    }
}

/// Decodes one frame's bytes in place: the bytes between two sentinels, optionally with the
/// closing sentinel. A zero byte anywhere else is not COBS: the frame is dropped rather than
/// cut at that zero.
pub fn decode<T: DeserializeOwned>(frame: &mut [u8]) -> Result<T, FrameError> {
    let frame = match frame {
        [body @ .., 0] => body,
        _ => frame,
    };
    if frame.contains(&0) {
        return Err(FrameError::Cobs);
    }
    let len = cobs::decode_in_place(frame).map_err(|_| FrameError::Cobs)?;
    let bytes = &frame[..len];
    if bytes.len() < 4 {
        return Err(FrameError::Crc);
    }
    let (body, check) = bytes.split_at(bytes.len() - 4);
    let expected = u32::from_le_bytes([check[0], check[1], check[2], check[3]]);
    if CRC.checksum(body) != expected {
        return Err(FrameError::Crc);
    }
    match postcard::take_from_bytes::<T>(body) {
        Ok((message, [])) => Ok(message),
        _ => Err(FrameError::Malformed),
    }
}
