//! The host side: the checks of the device's hello and their messages, the differencing of
//! the cumulative counts and the device clock, sessions, and the powers' scaling and
//! sequence.

mod common;

use common::{COUNTS_PER_REV, frame, host_config};
use xdrive_link::frame::{HelloResult, state};
use xdrive_link::{
    DeviceHello, DeviceMessage, HandshakeError, HostConfig, HostLink, HostMessage, MAX_FRAME_LEN,
    Name, Powers, Reading, Sample, codec,
};

fn device_hello() -> DeviceHello {
    DeviceHello {
        protocol_version: xdrive_link::PROTOCOL_VERSION,
        firmware_name: Name::new("test-fw 1.0"),
        wheel_count: 4,
        counts_per_rev: COUNTS_PER_REV,
        power_max: 127,
        sample_period_us: 10_000,
        capabilities: 0,
        boot_id: 0,
        result: HelloResult::Accepted as u8,
    }
}

fn sample(time_us: u32, counts: [i32; 4]) -> Sample {
    Sample {
        time_us,
        counts,
        applied_seq: 0,
        state: state::ARMED,
        fault_code: 0,
        supply_mv: 0,
        bad_frames: 0,
        watchdog_trips: 0,
    }
}

fn push(host: &mut HostLink, message: DeviceMessage) -> usize {
    host.push_bytes(&frame(&message))
}

fn linked() -> HostLink {
    let mut host = HostLink::new(host_config());
    assert_eq!(push(&mut host, DeviceMessage::Hello(device_hello())), 1);
    assert!(host.device().is_some());
    host
}

fn powers_of(host: &mut HostLink, powers: [f64; 4], max_power: f64) -> Powers {
    let mut out = [0; MAX_FRAME_LEN];
    let frame = host.powers_frame(powers, max_power, &mut out).expect("a session");
    let mut body = frame.to_vec();
    match codec::decode::<HostMessage>(&mut body) {
        Ok(HostMessage::Powers(powers)) => powers,
        other => panic!("not a powers frame: {other:?}"),
    }
}

#[test]
fn the_host_hello_says_what_the_host_expects() {
    let host =
        HostLink::new(HostConfig { host_name: Name::new("fleet 0.1.0"), counts_per_rev: 627 });
    let mut out = [0; MAX_FRAME_LEN];
    let mut body = host.hello_frame(&mut out).expect("fits").to_vec();
    let Ok(HostMessage::Hello(hello)) = codec::decode::<HostMessage>(&mut body) else {
        panic!("a hello")
    };
    assert_eq!(hello.protocol_version, 1);
    assert_eq!(hello.host_name.as_str(), "fleet 0.1.0");
    assert_eq!(hello.wheel_count, 4);
    assert_eq!(hello.counts_per_rev, 627);
}

#[test]
fn each_wrong_device_hello_is_refused_with_its_reason() {
    let cases: Vec<(DeviceHello, HandshakeError, &[&str])> = vec![
        (
            DeviceHello {
                protocol_version: 2,
                result: HelloResult::VersionMismatch as u8,
                ..device_hello()
            },
            HandshakeError::Version { device: 2 },
            &["link protocol v2", "this host speaks v1"],
        ),
        (
            // The version wins over an "accepted" result.
            DeviceHello { protocol_version: 7, ..device_hello() },
            HandshakeError::Version { device: 7 },
            &["v7"],
        ),
        (
            DeviceHello { result: HelloResult::VersionMismatch as u8, ..device_hello() },
            HandshakeError::Refused { code: 1 },
            &["code 1", "another protocol version"],
        ),
        (
            DeviceHello { result: HelloResult::WheelCountMismatch as u8, ..device_hello() },
            HandshakeError::Refused { code: 2 },
            &["code 2", "another number of wheels"],
        ),
        (
            DeviceHello { result: HelloResult::CountsPerRevMismatch as u8, ..device_hello() },
            HandshakeError::Refused { code: 3 },
            &["code 3", "ticks_per_rev"],
        ),
        (
            DeviceHello { result: 200, ..device_hello() },
            HandshakeError::Refused { code: 200 },
            &["code 200", "does not know"],
        ),
        (
            DeviceHello { wheel_count: 3, ..device_hello() },
            HandshakeError::WheelCount { device: 3 },
            &["drives 3 wheels", "has 4"],
        ),
        (
            DeviceHello { counts_per_rev: 360, ..device_hello() },
            HandshakeError::CountsPerRev { device: 360, host: COUNTS_PER_REV },
            &["counts 360 encoder counts", "ticks_per_rev = 900"],
        ),
        (
            DeviceHello { power_max: 0, ..device_hello() },
            HandshakeError::PowerRange { device: 0 },
            &["±0", "1 ..= 32767"],
        ),
        (
            DeviceHello { power_max: 32_768, ..device_hello() },
            HandshakeError::PowerRange { device: 32_768 },
            &["±32768"],
        ),
        (
            DeviceHello { sample_period_us: 0, ..device_hello() },
            HandshakeError::SamplePeriod { device_us: 0 },
            &["every 0 µs", "100 ms"],
        ),
        (
            DeviceHello { sample_period_us: 100_001, ..device_hello() },
            HandshakeError::SamplePeriod { device_us: 100_001 },
            &["every 100001 µs"],
        ),
    ];
    for (hello, error, words) in cases {
        // Refused from scratch, and after a session (which the refusal ends).
        for after_session in [false, true] {
            let mut host = if after_session { linked() } else { HostLink::new(host_config()) };
            push(&mut host, DeviceMessage::Hello(hello));
            assert_eq!(host.refused(), Some(error), "{hello:?}");
            assert!(host.device().is_none());
            let text = error.to_string();
            for word in words {
                assert!(text.contains(word), "{text:?} lacks {word:?}");
            }
            let mut out = [0; MAX_FRAME_LEN];
            assert!(
                host.powers_frame([1.0; 4], 1.0, &mut out).is_none(),
                "no powers after a refusal"
            );
            push(&mut host, DeviceMessage::Sample(sample(10, [1; 4])));
            assert!(host.newest().is_none(), "samples outside a session are ignored");
            assert!(host.take_reading().is_none());
        }
    }
}

#[test]
fn the_limits_of_the_checks_are_accepted() {
    for hello in [
        DeviceHello { power_max: 1, ..device_hello() },
        DeviceHello { power_max: 32_767, ..device_hello() },
        DeviceHello { sample_period_us: 1, ..device_hello() },
        DeviceHello { sample_period_us: 100_000, ..device_hello() },
    ] {
        let mut host = HostLink::new(host_config());
        push(&mut host, DeviceMessage::Hello(hello));
        assert_eq!(host.device(), Some(&hello));
        assert_eq!(host.refused(), None);
    }
    // An accepted hello after a refused one clears the refusal.
    let mut host = HostLink::new(host_config());
    push(&mut host, DeviceMessage::Hello(DeviceHello { wheel_count: 2, ..device_hello() }));
    assert!(host.refused().is_some());
    push(&mut host, DeviceMessage::Hello(device_hello()));
    assert_eq!(host.refused(), None);
    assert!(host.device().is_some());
}

#[test]
fn samples_before_a_hello_are_ignored() {
    let mut host = HostLink::new(host_config());
    assert_eq!(push(&mut host, DeviceMessage::Sample(sample(1, [5; 4]))), 1);
    assert!(host.newest().is_none());
    let mut out = [0; MAX_FRAME_LEN];
    assert!(host.powers_frame([0.0; 4], 1.0, &mut out).is_none());
}

#[test]
fn deltas_are_right_across_the_wraps_of_counts_and_clock() {
    let mut host = linked();
    let start = [i32::MAX - 10, i32::MIN + 10, -3, 3];
    push(&mut host, DeviceMessage::Sample(sample(u32::MAX - 3_999, start)));
    assert_eq!(host.take_reading(), None, "the first sample is the baseline");
    let next = [
        start[0].wrapping_add(25),
        start[1].wrapping_sub(25),
        start[2].wrapping_add(1000),
        start[3].wrapping_sub(7),
    ];
    push(&mut host, DeviceMessage::Sample(sample(6_000, next)));
    assert_eq!(
        host.take_reading(),
        Some(Reading { deltas: [25, -25, 1000, -7], dt_us: 10_000, time_us: 6_000 })
    );
    assert_eq!(host.take_reading(), None, "nothing new");
}

fn add(sums: &mut [i64; 4], dt_sum: &mut u64, reading: Option<Reading>) {
    if let Some(reading) = reading {
        for (sum, delta) in sums.iter_mut().zip(reading.deltas) {
            *sum += i64::from(delta);
        }
        *dt_sum += u64::from(reading.dt_us);
    }
}

#[test]
fn a_lost_sample_loses_no_ticks() {
    let mut host = linked();
    let mut counts = [0i32; 4];
    let mut time = u32::MAX - 50_000;
    let first = (time, counts);
    let mut sums = [0i64; 4];
    let mut dt_sum = 0u64;
    push(&mut host, DeviceMessage::Sample(sample(time, counts)));
    for i in 0..200u32 {
        time = time.wrapping_add(10_000);
        for (w, c) in counts.iter_mut().enumerate() {
            *c = c.wrapping_add(((i as i32 * 7 + w as i32 * 13) % 50) - 20);
        }
        // Every third sample is lost, every fifth read late.
        if i % 3 == 1 {
            continue;
        }
        push(&mut host, DeviceMessage::Sample(sample(time, counts)));
        if i % 5 != 0 {
            add(&mut sums, &mut dt_sum, host.take_reading());
        }
    }
    add(&mut sums, &mut dt_sum, host.take_reading());
    let newest = *host.newest().expect("samples");
    let expected: Vec<i64> =
        newest.counts.iter().zip(first.1).map(|(n, f)| i64::from(n.wrapping_sub(f))).collect();
    assert_eq!(sums.to_vec(), expected);
    assert_eq!(dt_sum, u64::from(newest.time_us.wrapping_sub(first.0)));
}

#[test]
fn duplicate_and_older_samples_are_ignored() {
    let mut host = linked();
    push(&mut host, DeviceMessage::Sample(sample(1000, [0; 4])));
    push(&mut host, DeviceMessage::Sample(sample(11_000, [10; 4])));
    push(&mut host, DeviceMessage::Sample(sample(11_000, [99; 4]))); // same time: duplicate
    push(&mut host, DeviceMessage::Sample(sample(5_000, [99; 4]))); // older
    assert_eq!(host.counters().stale_samples, 2);
    assert_eq!(host.newest().map(|s| s.counts), Some([10; 4]));
    assert_eq!(host.take_reading().map(|r| r.deltas), Some([10; 4]));
    push(&mut host, DeviceMessage::Sample(sample(11_000, [10; 4])));
    assert_eq!(host.take_reading(), None);
}

#[test]
fn a_new_hello_resets_the_baseline_so_a_device_reset_gives_no_jump() {
    let mut host = linked();
    push(&mut host, DeviceMessage::Sample(sample(1_000_000, [5000, -5000, 5000, -5000])));
    push(&mut host, DeviceMessage::Sample(sample(1_010_000, [5100, -5100, 5100, -5100])));
    assert_eq!(host.take_reading().map(|r| r.deltas), Some([100, -100, 100, -100]));
    // The device restarted: its clock and counts begin again.
    push(&mut host, DeviceMessage::Hello(device_hello()));
    assert!(host.newest().is_none());
    push(&mut host, DeviceMessage::Sample(sample(2_000, [0; 4])));
    assert_eq!(host.take_reading(), None, "the new session's first sample is its baseline");
    push(&mut host, DeviceMessage::Sample(sample(12_000, [3, 3, 3, 3])));
    assert_eq!(
        host.take_reading(),
        Some(Reading { deltas: [3; 4], dt_us: 10_000, time_us: 12_000 })
    );
}

#[test]
fn restart_forgets_the_session() {
    let mut host = linked();
    push(&mut host, DeviceMessage::Sample(sample(1_000, [1; 4])));
    // Half a frame is pending when the host restarts: it does not spoil the next one.
    let pending = frame(&DeviceMessage::Sample(sample(2_000, [2; 4])));
    host.push_bytes(&pending[..10]);
    host.restart();
    assert!(host.device().is_none() && host.newest().is_none() && host.refused().is_none());
    assert_eq!(push(&mut host, DeviceMessage::Hello(device_hello())), 1);
    assert_eq!(host.counters().bad_frames, 0);
}

#[test]
fn disarmed_follows_the_armed_bit() {
    let mut host = linked();
    assert!(!host.disarmed(), "no sample yet");
    push(&mut host, DeviceMessage::Sample(sample(1_000, [0; 4])));
    assert!(!host.disarmed());
    push(
        &mut host,
        DeviceMessage::Sample(Sample {
            state: state::ARMED | state::ESTOP_INPUT,
            ..sample(2_000, [0; 4])
        }),
    );
    assert!(!host.disarmed(), "an e-stop does not disarm");
    push(
        &mut host,
        DeviceMessage::Sample(Sample { state: state::WATCHDOG_TRIPPED, ..sample(3_000, [0; 4]) }),
    );
    assert!(host.disarmed());
    push(&mut host, DeviceMessage::Hello(device_hello()));
    assert!(!host.disarmed());
}

#[test]
fn powers_are_scaled_and_rounded_half_away_from_zero() {
    let mut host = HostLink::new(host_config());
    push(&mut host, DeviceMessage::Hello(DeviceHello { power_max: 100, ..device_hello() }));
    // Host range ±100 onto ±100: the scale is 1, so the rounding shows.
    let cases: [([f64; 4], [i16; 4]); 6] = [
        ([0.5, -0.5, 0.49, -0.49], [1, -1, 0, 0]),
        ([1.5, 2.5, -2.5, -1.5], [2, 3, -3, -2]),
        ([99.4, 99.5, -99.5, 0.0], [99, 100, -100, 0]),
        ([200.0, -1e9, f64::INFINITY, f64::NEG_INFINITY], [100, -100, 100, -100]),
        ([f64::NAN, -0.0, 1e-300, -1e-300], [0, 0, 0, 0]),
        ([100.0, -100.0, 50.0, -50.0], [100, -100, 50, -50]),
    ];
    for (input, expected) in cases {
        assert_eq!(powers_of(&mut host, input, 100.0).powers, expected, "{input:?}");
    }
    // Host ±127 onto the device's ±1000.
    let mut host = HostLink::new(host_config());
    push(&mut host, DeviceMessage::Hello(DeviceHello { power_max: 1000, ..device_hello() }));
    assert_eq!(
        powers_of(&mut host, [127.0, -127.0, 63.5, 12.7], 127.0).powers,
        [1000, -1000, 500, 100]
    );
    // Host ±1 onto ±127.
    let mut host = linked();
    assert_eq!(powers_of(&mut host, [1.0, -1.0, 0.5, 0.25], 1.0).powers, [127, -127, 64, 32]);
    // No host range: nothing moves.
    for max in [0.0, -1.0, f64::NAN] {
        assert_eq!(powers_of(&mut host, [1.0, -1.0, 0.5, 1e9], max).powers, [0; 4], "max {max}");
    }
}

#[test]
fn the_sequence_starts_at_1_and_keeps_increasing_across_sessions() {
    let mut host = linked();
    let seqs: Vec<u32> = (0..5).map(|_| powers_of(&mut host, [0.0; 4], 1.0).seq).collect();
    assert_eq!(seqs, [1, 2, 3, 4, 5]);
    // A new session goes on counting (the device takes any seq as a session's first): a
    // retried hello answered twice cannot put the host's numbers behind the device's.
    push(&mut host, DeviceMessage::Hello(device_hello()));
    assert_eq!(powers_of(&mut host, [0.0; 4], 1.0).seq, 6);
    host.restart();
    push(&mut host, DeviceMessage::Hello(device_hello()));
    assert_eq!(powers_of(&mut host, [0.0; 4], 1.0).seq, 7);
}

#[test]
fn bad_frames_are_counted_and_not_handled() {
    let mut host = HostLink::new(host_config());
    let mut bad = frame(&DeviceMessage::Hello(device_hello()));
    bad[10] ^= 0x04;
    assert_eq!(host.push_bytes(&bad), 0);
    assert!(host.device().is_none() && host.refused().is_none());
    assert_eq!(host.push_bytes(&[0x42; 100]), 0);
    assert_eq!(host.push_bytes(&[0]), 0);
    assert_eq!(host.counters().bad_frames, 2);
    // One zero after the garbage and the next frame is received.
    let mut good = frame(&DeviceMessage::Hello(device_hello()));
    good.extend(frame(&DeviceMessage::Sample(sample(1, [0; 4]))));
    assert_eq!(host.push_bytes(&good), 2);
    assert_eq!(host.counters().frames, 2);
}

#[test]
fn the_same_boot_id_continues_the_differencing_across_an_outage() {
    let hello = DeviceHello { boot_id: 42, ..device_hello() };
    let mut host = HostLink::new(host_config());
    push(&mut host, DeviceMessage::Hello(hello));
    push(&mut host, DeviceMessage::Sample(sample(1_000, [100; 4])));
    push(&mut host, DeviceMessage::Sample(sample(11_000, [110; 4])));
    assert_eq!(host.take_reading().map(|r| r.deltas), Some([10; 4]));
    // Not yet read when the link goes down: its ticks are not lost either.
    push(&mut host, DeviceMessage::Sample(sample(21_000, [120; 4])));
    host.restart();
    // 2 s later the same power-up answers; the wheels turned meanwhile.
    push(&mut host, DeviceMessage::Hello(hello));
    push(&mut host, DeviceMessage::Sample(sample(2_021_000, [500, 90, 110, -7])));
    assert_eq!(
        host.take_reading(),
        Some(Reading { deltas: [390, -20, 0, -117], dt_us: 2_010_000, time_us: 2_021_000 })
    );
    // A watchdog re-hello of the same power-up continues too.
    push(&mut host, DeviceMessage::Hello(hello));
    push(&mut host, DeviceMessage::Sample(sample(2_031_000, [501, 90, 110, -7])));
    assert_eq!(host.take_reading().map(|r| r.deltas), Some([1, 0, 0, 0]));
}

#[test]
fn another_or_no_boot_id_starts_afresh() {
    for (first, second) in [(42, 43), (0, 0), (42, 0), (0, 42)] {
        let mut host = HostLink::new(host_config());
        push(&mut host, DeviceMessage::Hello(DeviceHello { boot_id: first, ..device_hello() }));
        push(&mut host, DeviceMessage::Sample(sample(1_000, [100; 4])));
        push(&mut host, DeviceMessage::Sample(sample(11_000, [110; 4])));
        assert!(host.take_reading().is_some());
        host.restart();
        push(&mut host, DeviceMessage::Hello(DeviceHello { boot_id: second, ..device_hello() }));
        push(&mut host, DeviceMessage::Sample(sample(5_000, [0; 4])));
        assert_eq!(host.take_reading(), None, "{first} then {second}: a new baseline");
        push(&mut host, DeviceMessage::Sample(sample(15_000, [4; 4])));
        assert_eq!(host.take_reading().map(|r| r.deltas), Some([4; 4]), "{first} then {second}");
    }
}

#[test]
fn a_same_boot_gap_beyond_2_31_us_starts_afresh_instead_of_stalling() {
    let hello = DeviceHello { boot_id: 9, ..device_hello() };
    let mut host = HostLink::new(host_config());
    push(&mut host, DeviceMessage::Hello(hello));
    push(&mut host, DeviceMessage::Sample(sample(1_000, [100; 4])));
    host.restart();
    // 40 minutes later: the clock's difference reads as negative.
    let later = 1_000 + 40 * 60 * 1_000_000;
    push(&mut host, DeviceMessage::Hello(hello));
    push(&mut host, DeviceMessage::Sample(sample(later, [300; 4])));
    assert_eq!(host.take_reading(), None, "a new baseline");
    push(&mut host, DeviceMessage::Sample(sample(later + 10_000, [305; 4])));
    assert_eq!(
        host.take_reading(),
        Some(Reading { deltas: [5; 4], dt_us: 10_000, time_us: later + 10_000 }),
        "readings go on at once"
    );
}
