//! The messages of the link, one definition for both sides.
//!
//! Every integer is fixed-width little-endian on the wire (postcard's `fixint`), so a frame
//! has one length per message type and maps onto a packed C struct. The byte-by-byte layout
//! and hex vectors are in `docs/serial-link.md`; `tests` checks every vector there.

use serde::{Deserialize, Serialize};

/// The link protocol's version. A hello from either side with another version is refused.
pub const PROTOCOL_VERSION: u16 = 1;

/// The line speed both ends use unless configured otherwise, bits per second (8N1).
pub const DEFAULT_BAUD: u32 = 115_200;

/// Wheels of an X-drive, in the order front-right, front-left, back-left, back-right.
pub const WHEEL_COUNT: u8 = 4;

/// The device stops its motors when it has heard no valid frame from the host for this long;
/// the host calls a device silent for this long a fault.
pub const WATCHDOG_MS: u32 = 100;

/// Length of the name fields, bytes: UTF-8, padded with zero bytes.
pub const NAME_LEN: usize = 16;

/// A name of at most [`NAME_LEN`] bytes of UTF-8, zero-padded on the wire.
#[derive(Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Name([u8; NAME_LEN]);

impl Name {
    /// `text`, cut at [`NAME_LEN`] bytes (on a character boundary).
    pub fn new(text: &str) -> Self {
        let mut end = text.len().min(NAME_LEN);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0; NAME_LEN];
        bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
        Self(bytes)
    }

    /// The name up to its first zero byte; invalid UTF-8 reads as `"?"`.
    pub fn as_str(&self) -> &str {
        let end = self.0.iter().position(|b| *b == 0).unwrap_or(NAME_LEN);
        core::str::from_utf8(&self.0[..end]).unwrap_or("?")
    }
}

impl core::fmt::Debug for Name {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        core::fmt::Debug::fmt(self.as_str(), f)
    }
}

/// What the host sends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum HostMessage {
    /// Type 0x00: opens a session (and re-opens one after a watchdog trip or a reset).
    Hello(HostHello),
    /// Type 0x01: motor powers, sent once per control loop.
    Powers(Powers),
}

/// What the device sends.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum DeviceMessage {
    /// Type 0x00: the answer to every [`HostHello`].
    Hello(DeviceHello),
    /// Type 0x01: the encoders and the device's state, every `sample_period_us`.
    Sample(Sample),
}

/// The host's half of the handshake: who it is and what it expects of the device.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HostHello {
    /// [`PROTOCOL_VERSION`] of the host.
    #[serde(with = "postcard::fixint::le")]
    pub protocol_version: u16,
    /// The host software, e.g. `fleet 0.1.0`.
    pub host_name: Name,
    /// Wheels the host drives ([`WHEEL_COUNT`]).
    pub wheel_count: u8,
    /// Encoder counts per wheel revolution the host's configuration expects.
    #[serde(with = "postcard::fixint::le")]
    pub counts_per_rev: u32,
}

/// The device's half of the handshake: who it is, what it has, and its verdict on the host's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DeviceHello {
    /// [`PROTOCOL_VERSION`] of the device.
    #[serde(with = "postcard::fixint::le")]
    pub protocol_version: u16,
    /// The firmware, e.g. `xdrive-v5 1.2`.
    pub firmware_name: Name,
    /// Wheels the device drives.
    pub wheel_count: u8,
    /// Encoder counts per wheel revolution.
    #[serde(with = "postcard::fixint::le")]
    pub counts_per_rev: u32,
    /// Powers run over `-power_max ..= power_max` (e.g. 127 on a VEX V5, 1000 for permille PWM).
    #[serde(with = "postcard::fixint::le")]
    pub power_max: u16,
    /// How often the device sends a [`Sample`], µs.
    #[serde(with = "postcard::fixint::le")]
    pub sample_period_us: u32,
    /// What the device can report: [`capability`] bits.
    #[serde(with = "postcard::fixint::le")]
    pub capabilities: u32,
    /// Differs between power-ups of the device (a hardware random number, or a counter kept
    /// in non-volatile memory; not a clock that starts at reset); 0 when it has none. A host hearing the
    /// same non-zero `boot_id` again knows the counts went on counting while the link was
    /// down and differences across the gap (no tick lost); otherwise it starts afresh from the
    /// new session's first sample.
    #[serde(with = "postcard::fixint::le")]
    pub boot_id: u32,
    /// The device's verdict on the host's hello: a [`HelloResult`] code.
    pub result: u8,
}

/// Motor powers, in the device's units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Powers {
    /// +1 per frame from 1 when the host starts, across sessions (wraps, skipping 0). The
    /// device applies the first frame after a hello whatever its `seq`, then only frames
    /// newer than the last one it applied, and reports that one.
    #[serde(with = "postcard::fixint::le")]
    pub seq: u32,
    /// Wheel powers in `-power_max ..= power_max`, positive along each wheel's drive direction.
    #[serde(with = "wheels_le")]
    pub powers: [i16; 4],
}

/// One reading of the encoders, with the device's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sample {
    /// The device's microsecond clock when the counts were read (wraps after 2^32 µs).
    #[serde(with = "postcard::fixint::le")]
    pub time_us: u32,
    /// Cumulative encoder counts since the device started, wrapping two's-complement.
    #[serde(with = "wheels_le")]
    pub counts: [i32; 4],
    /// The `seq` of the last [`Powers`] applied this session (0: none yet).
    #[serde(with = "postcard::fixint::le")]
    pub applied_seq: u32,
    /// [`state`] bits.
    pub state: u8,
    /// The device's fault code, 0 when none ([`fault`] lists the common ones).
    #[serde(with = "postcard::fixint::le")]
    pub fault_code: u16,
    /// Supply voltage, mV; 0 when the device cannot measure it.
    #[serde(with = "postcard::fixint::le")]
    pub supply_mv: u16,
    /// Frames from the host that failed their check, since the device started (wraps).
    #[serde(with = "postcard::fixint::le")]
    pub bad_frames: u16,
    /// Times the watchdog stopped the motors since the device started (wraps): how a host
    /// that returns learns that the device stopped by itself while it was away.
    #[serde(with = "postcard::fixint::le")]
    pub watchdog_trips: u16,
}

/// Bits of [`DeviceHello::capabilities`].
pub mod capability {
    /// [`super::Sample::supply_mv`] is measured.
    pub const SUPPLY_VOLTAGE: u32 = 1 << 0;
    /// The device has an e-stop input ([`super::state::ESTOP_INPUT`]).
    pub const ESTOP_INPUT: u32 = 1 << 1;
    /// The device reports fault codes.
    pub const FAULT_CODES: u32 = 1 << 2;
}

/// Bits of [`Sample::state`].
pub mod state {
    /// The device applies the host's powers (a session is open and the watchdog has not
    /// tripped since).
    pub const ARMED: u8 = 1 << 0;
    /// The watchdog stopped the motors since the last hello (latched until the next one).
    pub const WATCHDOG_TRIPPED: u8 = 1 << 1;
    /// The e-stop input is active: the motors are held at zero.
    pub const ESTOP_INPUT: u8 = 1 << 2;
    /// `fault_code` is not zero: the motors are held at zero.
    pub const FAULT: u8 = 1 << 3;
}

/// Common values of [`Sample::fault_code`]; 0x8000 and above are the firmware's own.
pub mod fault {
    /// No fault.
    pub const NONE: u16 = 0;
    /// A motor's driver reports over-current.
    pub const MOTOR_OVERCURRENT: u16 = 1;
    /// A motor or its driver is too hot.
    pub const MOTOR_OVERTEMPERATURE: u16 = 2;
    /// An encoder is disconnected.
    pub const ENCODER_DISCONNECTED: u16 = 3;
    /// The supply voltage is too low to drive.
    pub const UNDERVOLTAGE: u16 = 4;
}

/// The device's verdict on a [`HostHello`] ([`DeviceHello::result`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum HelloResult {
    /// The session is open: powers will be applied.
    Accepted = 0,
    /// The host speaks another protocol version.
    VersionMismatch = 1,
    /// The host drives another number of wheels.
    WheelCountMismatch = 2,
    /// The host expects other encoder counts per revolution.
    CountsPerRevMismatch = 3,
}

impl HelloResult {
    /// The result of a code; `None` for an unknown one.
    pub fn from_code(code: u8) -> Option<Self> {
        [
            Self::Accepted,
            Self::VersionMismatch,
            Self::WheelCountMismatch,
            Self::CountsPerRevMismatch,
        ]
        .into_iter()
        .find(|result| *result as u8 == code)
    }
}

/// `[T; 4]` as four fixed-width little-endian integers (postcard's `fixint` for arrays).
mod wheels_le {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub trait Le: Copy {
        type Bytes: Serialize + for<'de> Deserialize<'de>;
        fn to_le(self) -> Self::Bytes;
        fn from_le(bytes: Self::Bytes) -> Self;
    }

    macro_rules! le {
        ($($int:ty),*) => {$(
            impl Le for $int {
                type Bytes = [u8; core::mem::size_of::<$int>()];
                fn to_le(self) -> Self::Bytes {
                    self.to_le_bytes()
                }
                fn from_le(bytes: Self::Bytes) -> Self {
                    <$int>::from_le_bytes(bytes)
                }
            }
        )*};
    }
    le!(i16, i32);

    pub fn serialize<S: Serializer, T: Le>(
        values: &[T; 4],
        serializer: S,
    ) -> Result<S::Ok, S::Error> {
        values.map(T::to_le).serialize(serializer)
    }

    pub fn deserialize<'de, D: Deserializer<'de>, T: Le>(
        deserializer: D,
    ) -> Result<[T; 4], D::Error> {
        <[T::Bytes; 4]>::deserialize(deserializer).map(|bytes| bytes.map(T::from_le))
    }
}
