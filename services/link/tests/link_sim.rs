//! A device and a host wired together in memory through a seeded, faulty byte channel in
//! each direction (bytes dropped, bit-flipped, duplicated, garbage inserted, whole writes
//! duplicated), 1 ms steps, many seeds. The host plays the robot service's loop: hello
//! retries every 150 ms, powers every 25 ms, a new hello when the device disarms, a restart
//! after 100 ms of silence. The device may reboot. Whatever happens:
//!
//! - nothing panics;
//! - every power the device writes is zero or one the host put in a frame (nothing is applied
//!   from a frame that failed its check);
//! - every sample the host accepts is one the device sent;
//! - per host session, the ticks the host differenced sum exactly to the last accepted
//!   sample's counts minus the session's first (no tick lost), and so do the intervals; a
//!   session of the same power-up (`boot_id`) after an outage continues its predecessor's
//!   count, one of another power-up (or `boot_id` 0) starts afresh.

mod common;

use std::collections::{HashMap, HashSet, VecDeque};

use common::{FakeFirmware, host_config, info};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use xdrive_link::DeviceInfo;
use xdrive_link::{
    Device, DeviceMessage, FrameDecoder, HostLink, HostMessage, MAX_FRAME_LEN, Sample, codec,
};

#[derive(Debug, Clone, Copy, Default)]
struct Faults {
    /// Per byte.
    drop: f64,
    flip: f64,
    dup: f64,
    /// Per byte: 1–8 random bytes (zeros included) inserted before it.
    garbage: f64,
    /// Per write: the whole write sent twice.
    write_dup: f64,
}

impl Faults {
    fn random(rng: &mut ChaCha8Rng, scale: f64) -> Self {
        Self {
            drop: rng.random_range(0.0..0.003) * scale,
            flip: rng.random_range(0.0..0.003) * scale,
            dup: rng.random_range(0.0..0.002) * scale,
            garbage: rng.random_range(0.0..0.002) * scale,
            write_dup: rng.random_range(0.0..0.05) * scale.min(10.0),
        }
    }
}

struct Channel {
    queue: VecDeque<u8>,
    faults: Faults,
    rng: ChaCha8Rng,
}

impl Channel {
    fn new(faults: Faults, seed: u64) -> Self {
        Self { queue: VecDeque::new(), faults, rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    fn send(&mut self, bytes: &[u8]) {
        let f = self.faults;
        let copies = if self.rng.random_bool(f.write_dup) { 2 } else { 1 };
        for _ in 0..copies {
            for &byte in bytes {
                if self.rng.random_bool(f.garbage) {
                    for _ in 0..self.rng.random_range(1..=8) {
                        let junk = if self.rng.random_bool(0.2) { 0 } else { self.rng.random() };
                        self.queue.push_back(junk);
                    }
                }
                if self.rng.random_bool(f.drop) {
                    continue;
                }
                let byte = if self.rng.random_bool(f.flip) {
                    byte ^ (1 << self.rng.random_range(0..8))
                } else {
                    byte
                };
                self.queue.push_back(byte);
                if self.rng.random_bool(f.dup) {
                    self.queue.push_back(byte);
                }
            }
        }
    }

    fn take_all(&mut self) -> Vec<u8> {
        self.queue.drain(..).collect()
    }
}

/// A sample's fields, hashable.
type SampleKey = (u32, [i32; 4], u32, u8, u16, u16, u16, u16);

fn key(s: &Sample) -> SampleKey {
    (
        s.time_us,
        s.counts,
        s.applied_seq,
        s.state,
        s.fault_code,
        s.supply_mv,
        s.bad_frames,
        s.watchdog_trips,
    )
}

/// The host's view of one session (or of a chain of sessions of one power-up of the
/// device), for the tick accounting.
#[derive(Debug, Default)]
struct Session {
    first: Option<Sample>,
    last: Option<Sample>,
    sums: [i64; 4],
    dt_us: u64,
    readings: u32,
}

#[derive(Debug, Default)]
struct Outcome {
    sessions_checked: u32,
    /// Sessions of the same power-up that continued the count after an outage or a trip.
    continued: u32,
    samples_accepted: u32,
    readings: u32,
    nonzero_writes: usize,
    powers_sent: usize,
    host_bad_frames: u64,
    device_bad_frames: u64,
    watchdog_trips: u64,
    hellos_sent: u32,
    applied: u64,
}

struct Sim {
    host: HostLink,
    session: Option<Session>,
    /// The `boot_id` of the last hello the host accepted.
    last_boot: Option<u32>,
    /// The device's true wheel positions, by the device clock at which they were read.
    truth: HashMap<u32, [i64; 4]>,
    outcome: Outcome,
}

impl Sim {
    fn read(&mut self) {
        if let Some(reading) = self.host.take_reading() {
            let session = self.session.as_mut().expect("readings only in a session");
            for (sum, delta) in session.sums.iter_mut().zip(reading.deltas) {
                *sum += i64::from(delta);
            }
            session.dt_us += u64::from(reading.dt_us);
            session.readings += 1;
        }
    }

    /// Every tick between the session's first sample and its last one was differenced,
    /// exactly (after reading what is pending).
    fn check(&mut self, seed: u64) {
        self.read();
        let Some(session) = self.session.as_ref() else { return };
        let (Some(first), Some(newest)) = (session.first, session.last) else { return };
        let (a, b) = (self.truth[&first.time_us], self.truth[&newest.time_us]);
        for w in 0..4 {
            assert_eq!(session.sums[w], b[w] - a[w], "seed {seed}: wheel {w} lost ticks");
        }
        assert_eq!(
            session.dt_us,
            u64::from(newest.time_us.wrapping_sub(first.time_us)),
            "seed {seed}: intervals"
        );
    }

    fn close(&mut self, seed: u64) {
        self.check(seed);
        if let Some(session) = self.session.take() {
            self.outcome.sessions_checked += u32::from(session.first.is_some());
            self.outcome.readings += session.readings;
        }
    }
}

/// The disturbances of one run.
#[derive(Debug, Clone, Copy, Default)]
struct Plan {
    to_device: Faults,
    to_host: Faults,
    /// The device restarts at this ms (new boot_id, counts from 0).
    reboot_at_ms: Option<u64>,
    /// The link carries nothing over these ms (a cable pulled out and put back).
    outage_ms: Option<(u64, u64)>,
}

fn run(seed: u64, plan: Plan, ms: u64) -> Outcome {
    let Plan { to_device: faults_to_device, to_host: faults_to_host, reboot_at_ms, outage_ms } =
        plan;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut to_device = Channel::new(faults_to_device, seed ^ 0xD);
    let mut to_host = Channel::new(faults_to_host, seed ^ 0x4);

    // Clock and counts start near their wraps, and pass them during the run.
    let start_us = u32::MAX - rng.random_range(0..(ms as u32 * 1000));
    let fw = FakeFirmware::new(start_us);
    let with_boot_id = seed % 4 != 1;
    let mut boot_id = if with_boot_id { rng.random::<u32>() | 1 } else { 0 };
    let mut device = Device::new(fw.clone(), DeviceInfo { boot_id, ..info() });
    let mut offset = [i64::from(i32::MAX) - rng.random_range(0..200_000); 4];
    offset[1] = i64::from(i32::MIN) + rng.random_range(0..200_000);
    let mut pos = [0i64; 4];

    let mut sim = Sim {
        host: HostLink::new(host_config()),
        session: None,
        last_boot: None,
        truth: HashMap::new(),
        outcome: Outcome::default(),
    };
    let mut parallel = FrameDecoder::new();
    let mut sent_powers: HashSet<[i16; 4]> = HashSet::new();
    let mut device_samples: HashSet<SampleKey> = HashSet::new();
    let mut device_decoder = FrameDecoder::new();
    let mut last_rx_ms: u64 = 0;
    let mut last_hello_ms: Option<u64> = None;
    let mut bad_before_reboot = 0;
    let mut trips_before_reboot = 0;
    let mut applied_before_reboot = 0;

    for t in 1..=ms {
        // The device: its wheels turn with the powers it wrote, then it polls.
        fw.advance_us(1000);
        let powers = device.powers();
        for w in 0..4 {
            pos[w] += i64::from(powers[w]) * 3;
        }
        fw.state().counts = core::array::from_fn(|w| (offset[w] + pos[w]) as i32);
        sim.truth.insert(fw.now(), pos);
        if reboot_at_ms == Some(t) {
            let counters = device.counters();
            bad_before_reboot += counters.bad_frames;
            trips_before_reboot += counters.watchdog_trips;
            applied_before_reboot += counters.applied;
            // Counts start again from 0, the UART's buffer is lost.
            offset = pos.map(|p| -p);
            fw.state().counts = [0; 4];
            fw.state().rx.clear();
            if with_boot_id {
                boot_id = boot_id.wrapping_add(2);
            }
            device = Device::new(fw.clone(), DeviceInfo { boot_id, ..info() });
            device_decoder = FrameDecoder::new();
        }
        let outage = outage_ms.is_some_and(|(from, to)| (from..to).contains(&t));
        if outage {
            to_device.take_all();
            to_host.take_all();
        }
        fw.receive(&to_device.take_all());
        device.poll();
        let tx = std::mem::take(&mut fw.state().tx);
        for &byte in &tx {
            if let Some(message) = device_decoder.push::<DeviceMessage>(byte) {
                if let Ok(DeviceMessage::Sample(sample)) = message.as_ref() {
                    device_samples.insert(key(sample));
                }
                message.expect("the device's own frames are valid");
            }
        }
        to_host.send(&tx);

        // The host: every byte as it arrives.
        for byte in to_host.take_all() {
            let parsed = parallel.push::<DeviceMessage>(byte);
            let hello = match parsed {
                Some(Ok(DeviceMessage::Hello(hello))) => Some(hello),
                _ => None,
            };
            if hello.is_some() {
                // The hello may reset the host's baseline: account for the session first.
                sim.check(seed);
            }
            let before = sim.host.newest().copied();
            let valid = sim.host.push_bytes(&[byte]);
            assert_eq!(
                valid == 1,
                matches!(parsed, Some(Ok(_))),
                "seed {seed}: the host's decoder"
            );
            if valid == 1 {
                last_rx_ms = t;
            }
            if let Some(hello) = hello.filter(|_| sim.host.device().is_some()) {
                let same_boot = hello.boot_id != 0 && sim.last_boot == Some(hello.boot_id);
                if !same_boot || sim.session.is_none() {
                    sim.close(seed);
                    sim.session = Some(Session::default());
                } else {
                    sim.outcome.continued += 1;
                }
                sim.last_boot = Some(hello.boot_id);
            }
            let after = sim.host.newest().copied();
            if let Some(sample) = after.filter(|_| after != before) {
                assert!(
                    device_samples.contains(&key(&sample)),
                    "seed {seed}: accepted a sample never sent: {sample:?}"
                );
                sim.outcome.samples_accepted += 1;
                let session = sim.session.as_mut().expect("samples only in a session");
                session.first.get_or_insert(sample);
                session.last = Some(sample);
                if rng.random_bool(0.5) {
                    sim.read();
                }
            }
        }

        // The host's loop.
        if sim.host.device().is_some() && t - last_rx_ms > 100 {
            // The session may go on after the outage, if the device stayed powered.
            sim.check(seed);
            sim.host.restart();
            parallel = FrameDecoder::new(); // as the host's own
        }
        if t % 25 == 0 {
            let mut out = [0; MAX_FRAME_LEN];
            if sim.host.device().is_some() && !sim.host.disarmed() {
                let powers: [f64; 4] = core::array::from_fn(|_| rng.random_range(-1.2..1.2));
                let frame =
                    sim.host.powers_frame(powers, 1.0, &mut out).expect("a session").to_vec();
                let mut body = frame.clone();
                let Ok(HostMessage::Powers(sent)) = codec::decode::<HostMessage>(&mut body) else {
                    panic!("seed {seed}: the host's own powers frame")
                };
                sent_powers.insert(sent.powers);
                sim.outcome.powers_sent += 1;
                to_device.send(&frame);
            }
        }
        let wants_hello = sim.host.device().is_none() || sim.host.disarmed();
        if wants_hello && last_hello_ms.is_none_or(|last| t - last >= 150) {
            let mut out = [0; MAX_FRAME_LEN];
            to_device.send(sim.host.hello_frame(&mut out).expect("fits"));
            last_hello_ms = Some(t);
            sim.outcome.hellos_sent += 1;
        }
    }
    sim.close(seed);

    // Nothing applied that the host did not send in a valid frame.
    for written in fw.written() {
        assert!(
            written == [0; 4] || sent_powers.contains(&written),
            "seed {seed}: wrote {written:?}, never sent"
        );
    }
    let counters = device.counters();
    sim.outcome.nonzero_writes = fw.written().iter().filter(|p| **p != [0; 4]).count();
    sim.outcome.host_bad_frames = sim.host.counters().bad_frames;
    sim.outcome.device_bad_frames = bad_before_reboot + counters.bad_frames;
    sim.outcome.watchdog_trips = trips_before_reboot + counters.watchdog_trips;
    sim.outcome.applied = applied_before_reboot + counters.applied;
    sim.outcome
}

#[test]
fn a_clean_link_loses_nothing() {
    for seed in 0..8 {
        let outcome = run(seed, Plan::default(), 3000);
        assert_eq!(outcome.host_bad_frames, 0, "seed {seed}");
        assert_eq!(outcome.device_bad_frames, 0, "seed {seed}");
        assert_eq!(outcome.watchdog_trips, 0, "seed {seed}");
        assert_eq!(outcome.hellos_sent, 1, "seed {seed}: answered at once");
        assert_eq!(outcome.sessions_checked, 1, "seed {seed}");
        // Every frame applied, but the last one, still on its way when the run ends.
        assert!(outcome.applied + 1 >= outcome.powers_sent as u64, "seed {seed}: {outcome:?}");
        assert!(outcome.applied <= outcome.powers_sent as u64, "seed {seed}: {outcome:?}");
        assert!(outcome.samples_accepted >= 299, "seed {seed}: {outcome:?}");
    }
}

#[test]
fn a_faulty_link_applies_only_what_was_sent_and_loses_no_tick() {
    let mut totals = Outcome::default();
    for seed in 100..300 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let heavy = seed % 5 == 0;
        let scale = if heavy { 10.0 } else { 1.0 };
        let to_device = Faults::random(&mut rng, scale);
        let to_host = Faults::random(&mut rng, scale);
        let reboot_at_ms = (seed % 3 == 0).then(|| rng.random_range(200..2800));
        let outage_ms = (seed % 2 == 0).then(|| {
            let from = rng.random_range(300..2000);
            (from, from + rng.random_range(50..600))
        });
        let plan = Plan { to_device, to_host, reboot_at_ms, outage_ms };
        let outcome = run(seed, plan, 3000);
        if !heavy {
            assert!(outcome.sessions_checked >= 1, "seed {seed}: {outcome:?}");
            assert!(outcome.samples_accepted >= 50, "seed {seed}: {outcome:?}");
            assert!(outcome.nonzero_writes >= 10, "seed {seed}: {outcome:?}");
        }
        totals.sessions_checked += outcome.sessions_checked;
        totals.continued += outcome.continued;
        totals.samples_accepted += outcome.samples_accepted;
        totals.readings += outcome.readings;
        totals.host_bad_frames += outcome.host_bad_frames;
        totals.device_bad_frames += outcome.device_bad_frames;
        totals.watchdog_trips += outcome.watchdog_trips;
    }
    // The faults did happen, and the recoveries with them.
    assert!(totals.host_bad_frames > 1000, "{totals:?}");
    assert!(totals.device_bad_frames > 1000, "{totals:?}");
    assert!(totals.watchdog_trips > 50, "{totals:?}");
    assert!(totals.sessions_checked > 150, "{totals:?}");
    assert!(totals.continued > 40, "{totals:?}");
    assert!(totals.readings > 15_000, "{totals:?}");
    eprintln!("faulty link, 200 runs: {totals:?}");
}
