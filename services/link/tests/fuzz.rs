//! Seeded fuzzing of the decoders: random bytes and mutated valid frames into
//! `FrameDecoder`, `codec::decode`, `HostLink::push_bytes` and `Device::poll`. Nothing panics,
//! and no frame that fails its CRC ever decodes (checked against an independent COBS decoder
//! and CRC-32 written here from `docs/serial-link.md`).

mod common;

use common::{FakeFirmware, frame, hello_frame, host_config, host_hello, info, powers_frame};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use xdrive_link::frame::state;
use xdrive_link::{
    Device, DeviceHello, DeviceMessage, FrameDecoder, FrameError, HostLink, HostMessage, Name,
    Powers, Sample, codec,
};

/// COBS decoding as `docs/serial-link.md` ("Framing") writes it.
fn unstuff(f: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < f.len() {
        let code = f[i] as usize;
        if code == 0 || i + code > f.len() {
            return None;
        }
        out.extend_from_slice(&f[i + 1..i + code]);
        i += code;
        if i < f.len() && code != 0xFF {
            out.push(0);
        }
    }
    Some(out)
}

/// CRC-32/ISO-HDLC, bit by bit ("Frame check").
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = (crc >> 1) ^ if crc & 1 != 0 { 0xEDB8_8320 } else { 0 };
        }
    }
    !crc
}

/// Whether the bytes of one frame (before its sentinel) pass COBS and the CRC.
fn passes_check(body: &[u8]) -> bool {
    match unstuff(body) {
        Some(bytes) if bytes.len() >= 4 => {
            let (payload, check) = bytes.split_at(bytes.len() - 4);
            crc32(payload).to_le_bytes() == check
        }
        _ => false,
    }
}

fn random_host_message(rng: &mut ChaCha8Rng) -> HostMessage {
    if rng.random_bool(0.3) {
        HostMessage::Hello(xdrive_link::HostHello {
            protocol_version: rng.random_range(0..3),
            host_name: Name::new(["", "fleet", "a-sixteen-byte-n", "é€"][rng.random_range(0..4)]),
            wheel_count: rng.random(),
            counts_per_rev: rng.random(),
        })
    } else {
        HostMessage::Powers(Powers { seq: rng.random(), powers: rng.random() })
    }
}

fn random_device_message(rng: &mut ChaCha8Rng) -> DeviceMessage {
    if rng.random_bool(0.3) {
        DeviceMessage::Hello(DeviceHello {
            protocol_version: rng.random(),
            firmware_name: Name::new("fw"),
            wheel_count: rng.random(),
            counts_per_rev: rng.random(),
            power_max: rng.random(),
            sample_period_us: rng.random(),
            capabilities: rng.random(),
            boot_id: rng.random(),
            result: rng.random(),
        })
    } else {
        DeviceMessage::Sample(Sample {
            time_us: rng.random(),
            counts: rng.random(),
            applied_seq: rng.random(),
            state: rng.random(),
            fault_code: rng.random(),
            supply_mv: rng.random(),
            bad_frames: rng.random(),
            watchdog_trips: rng.random(),
        })
    }
}

/// One to four random edits of a frame (its sentinel excluded): a bit flipped, a byte
/// replaced, inserted or deleted, the frame cut short, or two frames spliced.
fn mutate(rng: &mut ChaCha8Rng, frame: &[u8], other: &[u8]) -> Vec<u8> {
    let mut bytes = frame[..frame.len() - 1].to_vec();
    for _ in 0..rng.random_range(1..=4) {
        if bytes.is_empty() {
            bytes.push(rng.random());
            continue;
        }
        let i = rng.random_range(0..bytes.len());
        match rng.random_range(0..6) {
            0 => bytes[i] ^= 1 << rng.random_range(0..8),
            1 => bytes[i] = rng.random(),
            2 => bytes.insert(i, rng.random()),
            3 => {
                bytes.remove(i);
            }
            4 => bytes.truncate(i),
            _ => {
                let j = rng.random_range(0..other.len());
                bytes.truncate(i);
                bytes.extend_from_slice(&other[j..other.len() - 1]);
            }
        }
    }
    bytes
}

/// Feeds `body` and a sentinel to a fresh decoder; checks the verdict against the reference.
fn check_decoder<T>(body: &[u8]) -> Option<Result<T, FrameError>>
where
    T: serde::de::DeserializeOwned + std::fmt::Debug,
{
    let mut decoder = FrameDecoder::new();
    let mut result = None;
    for &b in body.iter().chain([0u8].iter()) {
        if let Some(r) = decoder.push::<T>(b) {
            result = Some(r);
        }
    }
    // Only the bytes after the last zero inside `body` form the final frame.
    let last = body.rsplit(|b| *b == 0).next().unwrap_or(&[]);
    if let Some(Ok(message)) = &result {
        assert!(
            passes_check(last),
            "decoded {message:?} from a frame failing its check: {last:02x?}"
        );
    }
    if !last.is_empty() && last.len() <= 64 && !passes_check(last) {
        assert!(
            matches!(result, Some(Err(FrameError::Crc | FrameError::Cobs))),
            "a frame failing its check gave {result:?}: {last:02x?}"
        );
    }
    // `decode` agrees with the stream decoder on the same bytes.
    if !last.is_empty() && last.len() <= 64 {
        let direct = codec::decode::<T>(&mut last.to_vec());
        assert_eq!(format!("{direct:?}"), format!("{:?}", result.as_ref().expect("a frame")));
    }
    result
}

#[test]
fn random_bytes_never_decode_and_never_panic() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut errors = 0;
    for _ in 0..20_000 {
        let len = rng.random_range(0..80);
        let mut body: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        if rng.random_bool(0.5) {
            body.retain(|b| *b != 0);
        }
        let host = check_decoder::<HostMessage>(&body);
        let device = check_decoder::<DeviceMessage>(&body);
        assert!(!matches!(host, Some(Ok(_))) && !matches!(device, Some(Ok(_))), "{body:02x?}");
        errors += usize::from(matches!(host, Some(Err(_))));
        // `decode` on arbitrary buffers, zeros included.
        let _ = codec::decode::<HostMessage>(&mut body.clone());
        let _ = codec::decode::<DeviceMessage>(&mut body);
    }
    assert!(errors > 10_000);
}

#[test]
fn mutated_frames_decode_only_when_they_pass_the_check() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (mut decoded, mut dropped) = (0, 0);
    for _ in 0..20_000 {
        let (original, other, host) = if rng.random_bool(0.5) {
            (frame(&random_host_message(&mut rng)), frame(&random_device_message(&mut rng)), true)
        } else {
            (frame(&random_device_message(&mut rng)), frame(&random_host_message(&mut rng)), false)
        };
        let body = mutate(&mut rng, &original, &other);
        let unchanged = body == original[..original.len() - 1];
        let ok = if host {
            matches!(check_decoder::<HostMessage>(&body), Some(Ok(_)))
        } else {
            matches!(check_decoder::<DeviceMessage>(&body), Some(Ok(_)))
        };
        if ok {
            decoded += 1;
        } else {
            dropped += 1;
        }
        if unchanged {
            assert!(ok, "an unchanged frame decodes");
        }
    }
    assert!(dropped > 18_000, "{decoded} decoded, {dropped} dropped");
}

#[test]
fn a_single_bit_flip_of_any_frame_is_always_dropped() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..300 {
        let original = frame(&random_device_message(&mut rng));
        for i in 0..original.len() - 1 {
            for bit in 0..8 {
                let mut body = original[..original.len() - 1].to_vec();
                body[i] ^= 1 << bit;
                let mut decoder = FrameDecoder::new();
                let results: Vec<_> = body
                    .iter()
                    .chain([0u8].iter())
                    .filter_map(|b| decoder.push::<DeviceMessage>(*b))
                    .collect();
                assert!(results.iter().all(|r| r.is_err()), "byte {i} bit {bit}: {results:?}");
            }
        }
    }
}

#[test]
fn the_host_survives_any_bytes_and_accepts_only_what_was_sent() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..200 {
        let mut host = HostLink::new(host_config());
        // Random bytes: no session comes of them.
        let noise: Vec<u8> = (0..rng.random_range(0..2000)).map(|_| rng.random()).collect();
        host.push_bytes(&noise);
        assert!(host.device().is_none() && host.newest().is_none());
        // Then a real session, its frames interleaved with mutated ones.
        let hello = DeviceHello {
            protocol_version: 1,
            firmware_name: Name::new("fw"),
            wheel_count: 4,
            counts_per_rev: common::COUNTS_PER_REV,
            power_max: 127,
            sample_period_us: 10_000,
            capabilities: 0,
            boot_id: 7,
            result: 0,
        };
        let mut stream = vec![0];
        stream.extend(frame(&DeviceMessage::Hello(hello)));
        let mut sent = Vec::new();
        for i in 0..50u32 {
            let sample = Sample {
                time_us: i * 10_000,
                counts: rng.random(),
                applied_seq: i,
                state: state::ARMED,
                fault_code: 0,
                supply_mv: 0,
                bad_frames: 0,
                watchdog_trips: 0,
            };
            let valid = frame(&DeviceMessage::Sample(sample));
            if rng.random_bool(0.5) {
                let mutated = mutate(&mut rng, &valid, &valid);
                if !passes_check(&mutated) {
                    stream.extend(mutated);
                    stream.push(0);
                }
            }
            stream.extend(&valid);
            sent.push(sample);
        }
        let mut accepted = Vec::new();
        for byte in stream {
            let before = host.newest().copied();
            host.push_bytes(&[byte]);
            if let Some(now) = host.newest().copied().filter(|n| Some(*n) != before) {
                accepted.push(now);
            }
        }
        assert_eq!(host.device(), Some(&hello));
        assert_eq!(accepted, sent, "exactly the valid samples, in order");
    }
}

#[test]
fn the_device_survives_any_bytes_and_applies_only_what_was_sent() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..200 {
        let fw = FakeFirmware::new(rng.random());
        let mut device = Device::new(fw.clone(), info());
        fw.state().read_chunk = rng.random_range(0..70);
        // Random bytes: no answer, nothing moves.
        for _ in 0..20 {
            let noise: Vec<u8> = (0..rng.random_range(0..200)).map(|_| rng.random()).collect();
            fw.receive(&noise);
            fw.advance_us(1000);
            device.poll();
        }
        while !fw.state().rx.is_empty() {
            device.poll();
        }
        assert!(fw.sent().is_empty(), "no answer to noise");
        assert_eq!(fw.written(), [[0; 4]]);

        // A session, valid powers interleaved with mutated ones.
        let mut stream = vec![0];
        stream.extend(hello_frame(host_hello()));
        let mut sent = vec![[0i16; 4]];
        for seq in 1..=60u32 {
            let powers: [i16; 4] = core::array::from_fn(|_| rng.random_range(-127..=127));
            let valid = powers_frame(seq, powers);
            if rng.random_bool(0.5) {
                let other = powers_frame(seq + 1000, [127; 4]);
                let mutated = mutate(&mut rng, &valid, &other);
                // A mutation may happen to be a whole valid frame (a splice of `other`).
                if !passes_check(&mutated) {
                    stream.extend(mutated);
                    stream.push(0);
                }
            }
            stream.extend(&valid);
            sent.push(powers);
        }
        fw.receive(&stream);
        while !fw.state().rx.is_empty() {
            device.poll();
        }
        let written = fw.written();
        // Exactly the valid frames' powers, in order (repeats written once).
        let mut expected = sent.clone();
        expected.dedup();
        assert_eq!(written, expected);
        assert_eq!(device.counters().applied, 60);
    }
}
