//! Prints the hex test vectors of `docs/serial-link.md` ("Test vectors"), computed by the
//! crate itself: `cargo run -p xdrive-link --example print_vectors`.
//!
//! Each vector is one fenced block of `key: value` lines; `tests/doc_vectors.rs` parses the
//! document's blocks back and checks every one against the crate.

use xdrive_link::codec::{self, CRC};
use xdrive_link::frame::{HelloResult, capability, fault, state};
use xdrive_link::{
    DeviceHello, DeviceMessage, FrameError, HostHello, HostMessage, MAX_FRAME_LEN, Name,
    PROTOCOL_VERSION, Powers, Sample, WHEEL_COUNT,
};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect::<Vec<_>>().join(" ")
}

/// The bytes of a frame before COBS: the message, then its CRC-32 little-endian.
fn payload_and_crc(frame: &[u8]) -> (Vec<u8>, u32) {
    let mut bytes = frame[..frame.len() - 1].to_vec();
    let len = cobs::decode_in_place(&mut bytes).expect("encode makes valid COBS");
    let (payload, check) = bytes[..len].split_at(len - 4);
    let crc = u32::from_le_bytes(check.try_into().expect("four bytes"));
    assert_eq!(crc, CRC.checksum(payload));
    (payload.to_vec(), crc)
}

fn block(name: &str, message: &str, fields: &[(&str, String)], frame: &[u8]) {
    let (payload, crc) = payload_and_crc(frame);
    println!("```text");
    println!("vector: {name}");
    println!("message: {message}");
    for (key, value) in fields {
        println!("{key}: {value}");
    }
    println!("payload: {}", hex(&payload));
    println!("crc: 0x{crc:08x}");
    println!("crc_bytes: {}", hex(&crc.to_le_bytes()));
    println!("frame: {}", hex(frame));
    println!("```");
    println!();
}

fn host(name: &str, message: &HostMessage) -> Vec<u8> {
    let mut out = [0; MAX_FRAME_LEN];
    let frame = codec::encode(message, &mut out).expect("fits").to_vec();
    let fields: Vec<(&str, String)> = match message {
        HostMessage::Hello(h) => vec![
            ("protocol_version", h.protocol_version.to_string()),
            ("host_name", format!("{:?}", h.host_name.as_str())),
            ("wheel_count", h.wheel_count.to_string()),
            ("counts_per_rev", h.counts_per_rev.to_string()),
        ],
        HostMessage::Powers(p) => {
            vec![("seq", p.seq.to_string()), ("powers", format!("{:?}", p.powers))]
        }
    };
    let kind = match message {
        HostMessage::Hello(_) => "HostHello",
        HostMessage::Powers(_) => "Powers",
    };
    block(name, kind, &fields, &frame);
    frame
}

fn device(name: &str, message: &DeviceMessage) {
    let mut out = [0; MAX_FRAME_LEN];
    let frame = codec::encode(message, &mut out).expect("fits").to_vec();
    let (kind, fields): (&str, Vec<(&str, String)>) = match message {
        DeviceMessage::Hello(h) => (
            "DeviceHello",
            vec![
                ("protocol_version", h.protocol_version.to_string()),
                ("firmware_name", format!("{:?}", h.firmware_name.as_str())),
                ("wheel_count", h.wheel_count.to_string()),
                ("counts_per_rev", h.counts_per_rev.to_string()),
                ("power_max", h.power_max.to_string()),
                ("sample_period_us", h.sample_period_us.to_string()),
                ("capabilities", format!("0x{:08x}", h.capabilities)),
                ("boot_id", format!("0x{:08x}", h.boot_id)),
                ("result", h.result.to_string()),
            ],
        ),
        DeviceMessage::Sample(s) => (
            "Sample",
            vec![
                ("time_us", s.time_us.to_string()),
                ("counts", format!("{:?}", s.counts)),
                ("applied_seq", s.applied_seq.to_string()),
                ("state", format!("0x{:02x}", s.state)),
                ("fault_code", s.fault_code.to_string()),
                ("supply_mv", s.supply_mv.to_string()),
                ("bad_frames", s.bad_frames.to_string()),
                ("watchdog_trips", s.watchdog_trips.to_string()),
            ],
        ),
    };
    block(name, kind, &fields, &frame);
}

fn main() {
    host(
        "host-hello",
        &HostMessage::Hello(HostHello {
            protocol_version: PROTOCOL_VERSION,
            host_name: Name::new("fleet 0.1.0"),
            wheel_count: WHEEL_COUNT,
            counts_per_rev: 900,
        }),
    );
    let powers =
        host("powers", &HostMessage::Powers(Powers { seq: 300, powers: [127, -127, 64, -1] }));
    let hello = DeviceHello {
        protocol_version: PROTOCOL_VERSION,
        firmware_name: Name::new("xdrive-v5 1.2"),
        wheel_count: WHEEL_COUNT,
        counts_per_rev: 900,
        power_max: 127,
        sample_period_us: 10_000,
        capabilities: capability::SUPPLY_VOLTAGE | capability::ESTOP_INPUT,
        boot_id: 0x5eed_b007,
        result: HelloResult::Accepted as u8,
    };
    device("device-hello-accepted", &DeviceMessage::Hello(hello));
    device(
        "device-hello-refused",
        &DeviceMessage::Hello(DeviceHello {
            result: HelloResult::CountsPerRevMismatch as u8,
            ..hello
        }),
    );
    device(
        "sample-armed",
        &DeviceMessage::Sample(Sample {
            time_us: 123_456_789,
            counts: [1000, -1000, i32::MAX, i32::MIN],
            applied_seq: 300,
            state: state::ARMED,
            fault_code: fault::NONE,
            supply_mv: 12_600,
            bad_frames: 2,
            watchdog_trips: 0,
        }),
    );
    device(
        "sample-tripped",
        &DeviceMessage::Sample(Sample {
            time_us: 4_294_967_000,
            counts: [-5, 70_000, 0, 256],
            applied_seq: 301,
            state: state::WATCHDOG_TRIPPED | state::ESTOP_INPUT | state::FAULT,
            fault_code: fault::MOTOR_OVERCURRENT,
            supply_mv: 0,
            bad_frames: 65_535,
            watchdog_trips: 3,
        }),
    );
    // The powers frame with one bit of one data byte flipped: still valid COBS, so the
    // receiver gets as far as the CRC, which fails.
    let (index, corrupt) = (1..powers.len() - 1)
        .find_map(|i| {
            let mut frame = powers.clone();
            frame[i] ^= 0x01;
            let mut body = frame[..frame.len() - 1].to_vec();
            (codec::decode::<HostMessage>(&mut body) == Err(FrameError::Crc)).then_some((i, frame))
        })
        .expect("some single-bit flip fails the CRC only");
    println!("```text");
    println!("vector: corrupt-powers");
    println!("message: corrupt");
    println!("based_on: powers");
    println!("flipped_index: {index}");
    println!("flipped: 0x{:02x} -> 0x{:02x}", powers[index], corrupt[index]);
    println!("frame: {}", hex(&corrupt));
    println!("error: Crc");
    println!("```");
}
