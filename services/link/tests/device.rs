//! The device side, over a firmware whose clock the test controls: the handshake and its
//! mismatches, the powers' sequence and range, the watchdog, the e-stop and faults, the
//! sample period.

mod common;

use common::{FakeFirmware, hello_frame, host_hello, info, powers_frame};
use xdrive_link::frame::{HelloResult, fault, state};
use xdrive_link::{Device, DeviceInfo, DeviceMessage, HostHello, Inputs, Sample, WATCHDOG_MS};

const T0: u32 = 5_000_000;

fn device_with(info: DeviceInfo, now_us: u32) -> (Device<FakeFirmware>, FakeFirmware) {
    let firmware = FakeFirmware::new(now_us);
    (Device::new(firmware.clone(), info), firmware)
}

fn device() -> (Device<FakeFirmware>, FakeFirmware) {
    device_with(info(), T0)
}

/// A device that accepted a hello; what it sent is taken.
fn session() -> (Device<FakeFirmware>, FakeFirmware) {
    let (mut device, fw) = device();
    fw.receive(&hello_frame(host_hello()));
    device.poll();
    assert!(device.armed());
    fw.sent();
    (device, fw)
}

fn samples(messages: &[DeviceMessage]) -> Vec<Sample> {
    messages
        .iter()
        .filter_map(|m| match m {
            DeviceMessage::Sample(s) => Some(*s),
            DeviceMessage::Hello(_) => None,
        })
        .collect()
}

/// Polls every `step_us` for `total_us`.
fn run(device: &mut Device<FakeFirmware>, fw: &FakeFirmware, total_us: u32, step_us: u32) {
    let mut elapsed = 0;
    while elapsed < total_us {
        fw.advance_us(step_us);
        elapsed += step_us;
        device.poll();
    }
}

fn send_powers(device: &mut Device<FakeFirmware>, fw: &FakeFirmware, seq: u32, powers: [i16; 4]) {
    fw.receive(&powers_frame(seq, powers));
    device.poll();
}

#[test]
fn a_new_device_stops_its_motors_and_sends_nothing_before_a_hello() {
    let (mut device, fw) = device();
    assert_eq!(fw.written(), [[0; 4]]);
    send_powers(&mut device, &fw, 1, [50; 4]);
    run(&mut device, &fw, 500_000, 1000);
    assert!(fw.sent().is_empty(), "no samples without a session");
    assert_eq!(device.powers(), [0; 4]);
    assert_eq!(fw.written(), [[0; 4]]);
    assert!(!device.armed());
    assert_eq!(device.counters().ignored, 1);
}

#[test]
fn an_accepted_hello_is_answered_then_followed_at_once_by_a_sample() {
    let (mut device, fw) = device();
    fw.state().counts = [1, -2, 3, -4];
    fw.state().inputs = Inputs { estop: false, fault_code: 0, supply_mv: 12_345 };
    fw.receive(&hello_frame(host_hello()));
    device.poll();
    let sent = fw.sent();
    let DeviceMessage::Hello(hello) = sent[0] else { panic!("a hello first: {sent:?}") };
    let info = info();
    assert_eq!(hello.result, HelloResult::Accepted as u8);
    assert_eq!(hello.protocol_version, xdrive_link::PROTOCOL_VERSION);
    assert_eq!(hello.firmware_name, info.firmware_name);
    assert_eq!(hello.wheel_count, 4);
    assert_eq!(hello.counts_per_rev, info.counts_per_rev);
    assert_eq!(hello.power_max, info.power_max);
    assert_eq!(hello.sample_period_us, info.sample_period_us);
    assert_eq!(hello.capabilities, info.capabilities);
    assert_eq!(
        sent[1..],
        [DeviceMessage::Sample(Sample {
            time_us: T0,
            counts: [1, -2, 3, -4],
            applied_seq: 0,
            state: state::ARMED,
            fault_code: 0,
            supply_mv: 12_345,
            bad_frames: 0,
            watchdog_trips: 0,
        })]
    );
    assert!(device.armed());
}

#[test]
fn each_mismatch_is_answered_with_its_code_and_nothing_moves() {
    let cases = [
        (HostHello { protocol_version: 2, ..host_hello() }, HelloResult::VersionMismatch),
        (HostHello { protocol_version: 0, ..host_hello() }, HelloResult::VersionMismatch),
        (HostHello { wheel_count: 3, ..host_hello() }, HelloResult::WheelCountMismatch),
        (HostHello { counts_per_rev: 360, ..host_hello() }, HelloResult::CountsPerRevMismatch),
        // Version is checked first, then the wheels, then the counts.
        (
            HostHello { protocol_version: 9, wheel_count: 6, counts_per_rev: 1, ..host_hello() },
            HelloResult::VersionMismatch,
        ),
        (
            HostHello { wheel_count: 6, counts_per_rev: 1, ..host_hello() },
            HelloResult::WheelCountMismatch,
        ),
    ];
    for (hello, code) in cases {
        for opened_first in [false, true] {
            let (mut device, fw) = device();
            if opened_first {
                // A refused hello also closes an open session.
                fw.receive(&hello_frame(host_hello()));
                device.poll();
                send_powers(&mut device, &fw, 1, [60; 4]);
                assert_eq!(device.powers(), [60; 4]);
                fw.sent();
            }
            fw.receive(&hello_frame(hello));
            device.poll();
            let sent = fw.sent();
            assert!(
                matches!(sent[..], [DeviceMessage::Hello(answer)] if answer.result == code as u8),
                "{hello:?}: {sent:?}"
            );
            for seq in 1..20 {
                send_powers(&mut device, &fw, seq, [100, -100, 100, -100]);
                run(&mut device, &fw, 25_000, 1000);
            }
            assert!(samples(&fw.sent()).is_empty(), "no samples after a refusal");
            assert_eq!(device.powers(), [0; 4]);
            assert_eq!(*fw.written().last().expect("written"), [0; 4]);
            assert!(fw.written().iter().all(|p| *p == [0; 4] || *p == [60; 4]));
            assert!(!device.armed());
        }
    }
}

#[test]
fn every_hello_is_answered_even_repeated() {
    let (mut device, fw) = device();
    for i in 0..5 {
        let hello =
            if i % 2 == 0 { host_hello() } else { HostHello { wheel_count: 2, ..host_hello() } };
        fw.receive(&hello_frame(hello));
        device.poll();
        let hellos = fw.sent().into_iter().filter(|m| matches!(m, DeviceMessage::Hello(_))).count();
        assert_eq!(hellos, 1);
    }
}

#[test]
fn powers_are_applied_only_when_newer() {
    let (mut device, fw) = session();
    send_powers(&mut device, &fw, 1, [10, 20, 30, 40]);
    assert_eq!(device.powers(), [10, 20, 30, 40]);
    send_powers(&mut device, &fw, 1, [99; 4]); // duplicate
    assert_eq!(device.powers(), [10, 20, 30, 40]);
    send_powers(&mut device, &fw, 3, [3; 4]);
    assert_eq!(device.powers(), [3; 4]);
    send_powers(&mut device, &fw, 2, [2; 4]); // late
    assert_eq!(device.powers(), [3; 4]);
    send_powers(&mut device, &fw, 3, [4; 4]);
    assert_eq!(device.powers(), [3; 4]);
    send_powers(&mut device, &fw, 3 + (1 << 31), [5; 4]); // half the range ahead: older
    assert_eq!(device.powers(), [3; 4]);
    send_powers(&mut device, &fw, 3 + (1 << 31) - 1, [6; 4]); // just under half: newer
    assert_eq!(device.powers(), [6; 4]);
    run(&mut device, &fw, 10_000, 1000);
    let last = *samples(&fw.sent()).last().expect("a sample");
    assert_eq!(last.applied_seq, 3 + (1 << 31) - 1);
    assert_eq!(device.counters().applied, 3);
    assert_eq!(device.counters().ignored, 4);
    assert_eq!(fw.written(), [[0; 4], [10, 20, 30, 40], [3; 4], [6; 4]]);
}

#[test]
fn the_sequence_wraps_at_u32_max() {
    let (mut device, fw) = session();
    // The first frame of a session is applied whatever its seq.
    send_powers(&mut device, &fw, u32::MAX - 1, [1; 4]);
    send_powers(&mut device, &fw, u32::MAX, [2; 4]);
    assert_eq!(device.powers(), [2; 4]);
    send_powers(&mut device, &fw, 1, [3; 4]); // the host skips 0
    assert_eq!(device.powers(), [3; 4]);
    send_powers(&mut device, &fw, u32::MAX, [4; 4]); // from before the wrap
    assert_eq!(device.powers(), [3; 4]);
    send_powers(&mut device, &fw, 0, [5; 4]);
    assert_eq!(device.powers(), [3; 4]);
    send_powers(&mut device, &fw, 2, [6; 4]);
    assert_eq!(device.powers(), [6; 4]);
}

#[test]
fn a_new_hello_restarts_the_sequence_and_stops_the_motors() {
    let (mut device, fw) = session();
    send_powers(&mut device, &fw, 500, [7; 4]);
    fw.receive(&hello_frame(host_hello()));
    device.poll();
    assert_eq!(device.powers(), [0; 4]);
    let sent = samples(&fw.sent());
    assert_eq!(sent[0].applied_seq, 0);
    send_powers(&mut device, &fw, 1, [8; 4]);
    assert_eq!(device.powers(), [8; 4], "seq 1 of the new session, below 500, is applied");
}

#[test]
fn powers_are_clamped_to_the_device_range() {
    let (mut device, fw) = device_with(DeviceInfo { power_max: 100, ..info() }, T0);
    fw.receive(&hello_frame(host_hello()));
    device.poll();
    send_powers(&mut device, &fw, 1, [i16::MAX, i16::MIN, 50, -101]);
    assert_eq!(device.powers(), [100, -100, 50, -100]);
    send_powers(&mut device, &fw, 2, [100, -100, 0, 101]);
    assert_eq!(device.powers(), [100, -100, 0, 100]);

    // A power_max beyond an i16 clamps to the i16 range, without panicking.
    let (mut device, fw) = device_with(DeviceInfo { power_max: u16::MAX, ..info() }, T0);
    fw.receive(&hello_frame(host_hello()));
    device.poll();
    send_powers(&mut device, &fw, 1, [i16::MAX, i16::MIN, 1, -1]);
    assert_eq!(device.powers(), [i16::MAX, -i16::MAX, 1, -1]);
}

#[test]
fn the_watchdog_trips_after_100_ms_of_silence_and_not_before() {
    for start in [T0, u32::MAX - 50_000] {
        let (mut device, fw) = device_with(info(), start);
        fw.receive(&hello_frame(host_hello()));
        device.poll();
        send_powers(&mut device, &fw, 1, [40; 4]);
        let heard = fw.now();
        fw.sent();
        // Exactly 100 ms of silence: still armed.
        while fw.now().wrapping_sub(heard) < WATCHDOG_MS * 1000 {
            fw.advance_us(1000);
            device.poll();
        }
        assert!(device.armed(), "still armed at exactly 100 ms");
        assert_eq!(device.powers(), [40; 4]);
        fw.advance_us(1);
        device.poll();
        assert!(!device.armed(), "tripped at 100 ms + 1 µs");
        assert_eq!(device.powers(), [0; 4]);
        assert_eq!(device.counters().watchdog_trips, 1);
        fw.sent();

        // It keeps streaming, with the trip latched, and applies nothing.
        for seq in 2..10 {
            send_powers(&mut device, &fw, seq, [90; 4]);
            run(&mut device, &fw, 20_000, 1000);
        }
        let after = samples(&fw.sent());
        assert!(after.len() >= 15, "samples continue: {}", after.len());
        assert!(after.iter().all(|s| s.state == state::WATCHDOG_TRIPPED), "{after:?}");
        assert!(after.iter().all(|s| s.watchdog_trips == 1 && s.applied_seq == 1));
        assert_eq!(device.powers(), [0; 4]);
        assert_eq!(fw.written(), [[0; 4], [40; 4], [0; 4]]);
        assert_eq!(device.counters().watchdog_trips, 1, "a trip is counted once");

        // A new hello clears the flag and arms again.
        fw.receive(&hello_frame(host_hello()));
        device.poll();
        let first = samples(&fw.sent())[0];
        assert_eq!(first.state, state::ARMED);
        assert_eq!(first.watchdog_trips, 1, "the trip count is not a session's");
        send_powers(&mut device, &fw, 1, [30; 4]);
        assert_eq!(device.powers(), [30; 4]);
    }
}

#[test]
fn any_valid_frame_feeds_the_watchdog() {
    let (mut device, fw) = session();
    send_powers(&mut device, &fw, 1, [40; 4]);
    // 2 s of frames every 25 ms, most of them duplicates the device ignores.
    for i in 0..80 {
        let seq = if i % 4 == 0 { 2 + i } else { 1 };
        send_powers(&mut device, &fw, seq, [40; 4]);
        run(&mut device, &fw, 25_000, 1000);
    }
    assert!(device.armed());
    assert_eq!(device.counters().watchdog_trips, 0);
    // Corrupt frames do not.
    let mut bad = powers_frame(500, [40; 4]);
    bad[3] ^= 0x10;
    for _ in 0..10 {
        fw.receive(&bad);
        run(&mut device, &fw, 25_000, 1000);
    }
    assert!(!device.armed());
    assert_eq!(device.counters().bad_frames, 10);
    let last = *samples(&fw.sent()).last().expect("samples");
    assert_eq!(last.bad_frames, 10);
}

#[test]
fn the_e_stop_input_and_a_fault_hold_the_motors_at_zero() {
    let holds = [
        (Inputs { estop: true, fault_code: 0, supply_mv: 0 }, state::ESTOP_INPUT),
        (Inputs { estop: false, fault_code: fault::MOTOR_OVERCURRENT, supply_mv: 0 }, state::FAULT),
        (Inputs { estop: false, fault_code: 0x8001, supply_mv: 0 }, state::FAULT),
        (
            Inputs { estop: true, fault_code: fault::UNDERVOLTAGE, supply_mv: 0 },
            state::ESTOP_INPUT | state::FAULT,
        ),
    ];
    for (inputs, bits) in holds {
        let (mut device, fw) = session();
        send_powers(&mut device, &fw, 1, [50; 4]);
        assert_eq!(device.powers(), [50; 4]);
        fw.state().inputs = inputs;
        device.poll();
        assert_eq!(device.powers(), [0; 4], "{inputs:?}");
        send_powers(&mut device, &fw, 2, [60; 4]);
        assert_eq!(device.powers(), [0; 4], "{inputs:?}: held while active");
        run(&mut device, &fw, 20_000, 1000);
        let last = *samples(&fw.sent()).last().expect("samples");
        assert_eq!(last.state, state::ARMED | bits);
        assert_eq!(last.fault_code, inputs.fault_code);
        assert_eq!(last.applied_seq, 2, "the frame is recorded as applied");
        fw.state().inputs = Inputs::default();
        device.poll();
        assert_eq!(device.powers(), [0; 4], "released: zero until the next frame");
        send_powers(&mut device, &fw, 3, [70; 4]);
        assert_eq!(device.powers(), [70; 4]);
        assert_eq!(fw.written(), [[0; 4], [50; 4], [0; 4], [70; 4]]);
    }
}

#[test]
fn the_e_stop_input_at_the_hello_holds_from_the_start() {
    let (mut device, fw) = device();
    fw.state().inputs.estop = true;
    fw.receive(&hello_frame(host_hello()));
    device.poll();
    let first = samples(&fw.sent())[0];
    assert_eq!(first.state, state::ARMED | state::ESTOP_INPUT);
    send_powers(&mut device, &fw, 1, [50; 4]);
    assert_eq!(device.powers(), [0; 4]);
}

#[test]
fn samples_follow_the_sample_period() {
    for (period, step) in
        [(10_000, 1000), (10_000, 3000), (25_000, 1000), (100_000, 7000), (1, 500)]
    {
        for start in [T0, u32::MAX - 200_000] {
            let (mut device, fw) =
                device_with(DeviceInfo { sample_period_us: period, ..info() }, start);
            fw.receive(&hello_frame(host_hello()));
            device.poll();
            let hello_time = fw.now();
            // Keep the watchdog fed: a duplicate frame every 25 ms.
            for _ in 0..40 {
                send_powers(&mut device, &fw, 1, [0; 4]);
                run(&mut device, &fw, 25_000, step);
            }
            let sent = samples(&fw.sent());
            assert_eq!(sent[0].time_us, hello_time, "the first sample at the hello");
            for pair in sent.windows(2) {
                let dt = pair[1].time_us.wrapping_sub(pair[0].time_us);
                assert!(dt >= period && dt < period + step, "period {period}, step {step}: {dt}");
            }
            let expected = 1_000_000 / period.max(step);
            let got = sent.len() as u32;
            assert!(
                got + 1 >= expected / 2 && got <= expected + 2,
                "{period}/{step}: {got} samples"
            );
        }
    }
}

#[test]
fn bytes_are_read_whatever_the_chunking() {
    for chunk in [1, 2, 7, 63, 64, 0] {
        let (mut device, fw) = device();
        fw.state().read_chunk = chunk;
        // Garbage, then a hello, then 50 powers frames, all in one burst.
        let mut burst = vec![0x55; 100];
        burst.push(0);
        burst.extend(hello_frame(host_hello()));
        for seq in 1..=50 {
            burst.extend(powers_frame(seq, [seq as i16; 4]));
        }
        fw.receive(&burst);
        // A short read means "nothing more now": the rest waits for the next poll.
        for _ in 0..burst.len() {
            device.poll();
        }
        assert!(fw.state().rx.is_empty());
        assert_eq!(device.powers(), [50; 4], "chunk {chunk}");
        assert_eq!(device.counters().bad_frames, 1, "chunk {chunk}: the garbage");
        assert_eq!(device.counters().applied, 50);
    }
}
