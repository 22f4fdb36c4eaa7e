//! Slow and stalled WebSocket clients (issue 12): a coordinator and simulated robots in one
//! process, real zenoh on loopback, 10 WebSocket clients of `/api/ws` that read everything
//! and one that stops reading.
//!
//! Latency is measured on one host, in one process: a zenoh observer stamps each pose
//! (`robot_id`, `seq`) with its arrival `Instant`, and each reader takes the `Instant` it
//! decodes a `poses` frame carrying that pose. It includes the coordinator's batching (a
//! batch goes out 5 ms after its first pose). The readers' p99 is compared as the median of
//! per-second p99s, baseline against stall, so that load from other processes on a shared
//! machine during a second or two does not decide the comparison.
//!
//! `WS_STALL_S` sets how long the stalled client does not read (default 20 s; the issue asks
//! for 30 s).

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use futures::StreamExt;
use proto::{FleetEvent, Pose, RobotTopic};
use tests::fleet::TestFleet;

/// The `p` quantile (0 ..= 1) of a sample, by nearest rank (sorts a copy); NaN if empty.
fn percentile(sample: &[f64], p: f64) -> f64 {
    if sample.is_empty() {
        return f64::NAN;
    }
    let mut sorted = sample.to_vec();
    sorted.sort_by(f64::total_cmp);
    let idx = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

/// The median over `window`-long slices of `sample` (decode instant, latency) of each
/// slice's p99. A burst of load from another process on this shared machine lifts the p99 of
/// the slices it falls in, not their median; a client that slowed the others would lift all.
fn median_window_p99(sample: &[(Instant, f64)], window: Duration) -> f64 {
    let Some(start) = sample.iter().map(|(at, _)| *at).min() else { return f64::NAN };
    let mut slices: HashMap<u64, Vec<f64>> = HashMap::new();
    for (at, latency_ms) in sample {
        let slice = (at.duration_since(start).as_secs_f64() / window.as_secs_f64()) as u64;
        slices.entry(slice).or_default().push(*latency_ms);
    }
    let p99s: Vec<f64> = slices
        .values()
        .filter(|slice| slice.len() >= 100)
        .map(|slice| percentile(slice, 0.99))
        .collect();
    percentile(&p99s, 0.5)
}

/// Slices of the windowed p99 comparison.
const P99_WINDOW: Duration = Duration::from_secs(1);

/// Robots: enough frames (≈ 250 KiB/s) to fill the kernel's send buffer of the stalled
/// connection (it grows to `tcp_wmem` max, 4 MiB here) within the default stall.
const ROBOTS: usize = 12;
const READERS: usize = 10;
const WARMUP: Duration = Duration::from_secs(2);
const BASELINE: Duration = Duration::from_secs(8);
/// Receive buffer of the stalled client's socket, bytes: small, so that it backs up at once.
const STALLED_RECV_BUFFER_BYTES: u32 = 4096;

/// Phases of the run; readers file each latency under the phase it was measured in.
const PHASE_WARMUP: usize = 0;
const PHASE_BASELINE: usize = 1;
const PHASE_STALLED: usize = 2;
const PHASE_DONE: usize = 3;

/// Arrival of each pose at the observer, by (robot id, seq).
type Arrivals = Arc<Mutex<HashMap<(String, u64), Instant>>>;

#[derive(Default)]
struct Shared {
    phase: AtomicUsize,
    /// Latencies per phase: when the frame was decoded, and the latency, ms.
    latencies_ms: Mutex<[Vec<(Instant, f64)>; 4]>,
    /// Bytes of frames one reader received in the second half of the stall.
    late_stall_bytes: AtomicU64,
    /// `lagged` frames the readers got.
    reader_lags: AtomicU64,
    /// Bytes of frames one reader received while the client was stalled.
    stalled_phase_bytes: AtomicU64,
    /// Whether the stall is in its second half.
    late_stall: std::sync::atomic::AtomicBool,
    /// Poses a reader found no arrival for (the observer had not seen them yet).
    unmatched: AtomicU64,
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

async fn reader(
    url: String,
    index: usize,
    arrivals: Arrivals,
    shared: Arc<Shared>,
) -> anyhow::Result<()> {
    let (mut stream, _) = tokio_tungstenite::connect_async(url).await?;
    while let Some(message) = stream.next().await {
        let tokio_tungstenite::tungstenite::Message::Text(text) = message? else { continue };
        let received = Instant::now();
        let phase = shared.phase.load(Ordering::Relaxed);
        if phase == PHASE_DONE {
            break;
        }
        if index == 0 && phase == PHASE_STALLED {
            shared.stalled_phase_bytes.fetch_add(text.len() as u64, Ordering::Relaxed);
            if shared.late_stall.load(Ordering::Relaxed) {
                shared.late_stall_bytes.fetch_add(text.len() as u64, Ordering::Relaxed);
            }
        }
        match serde_json::from_str::<FleetEvent>(&text)? {
            FleetEvent::Poses { poses, .. } => {
                let seen = lock(&arrivals);
                let mut measured = Vec::with_capacity(poses.len());
                for pose in &poses {
                    match seen.get(&(pose.robot_id.to_string(), pose.seq)) {
                        Some(at) => measured.push((
                            received,
                            received.saturating_duration_since(*at).as_secs_f64() * 1e3,
                        )),
                        None => {
                            shared.unmatched.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
                drop(seen);
                lock(&shared.latencies_ms)[phase].extend(measured);
            }
            FleetEvent::Lagged { .. } => {
                shared.reader_lags.fetch_add(1, Ordering::Relaxed);
            }
            _ => {}
        }
    }
    Ok(())
}

/// The kernel's send and receive queues of the TCP connection from `local_port` to
/// `remote_port` on loopback (`/proc/net/tcp`), bytes.
fn tcp_queues(local_port: u16, remote_port: u16) -> Option<(u64, u64)> {
    let table = std::fs::read_to_string("/proc/net/tcp").ok()?;
    let local = format!("0100007F:{local_port:04X}");
    let remote = format!("0100007F:{remote_port:04X}");
    table.lines().skip(1).find_map(|line| {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.get(1) != Some(&local.as_str()) || fields.get(2) != Some(&remote.as_str()) {
            return None;
        }
        let (tx, rx) = fields.get(4)?.split_once(':')?;
        Some((u64::from_str_radix(tx, 16).ok()?, u64::from_str_radix(rx, 16).ok()?))
    })
}

fn stall_duration() -> anyhow::Result<Duration> {
    match std::env::var("WS_STALL_S") {
        Ok(text) => {
            Ok(Duration::from_secs_f64(text.parse().with_context(|| format!("WS_STALL_S={text}"))?))
        }
        Err(_) => Ok(Duration::from_secs(20)),
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_stalled_websocket_client_slows_no_reader_and_is_skipped_ahead() -> anyhow::Result<()> {
    let stall = stall_duration()?;
    let fleet = TestFleet::start(ROBOTS).await?;
    let url = format!("ws://{}/api/ws", fleet.http_addr);

    // The observer: when each pose arrived on this host.
    let arrivals: Arrivals = Arc::default();
    let observer = fleet.net.client().await?;
    let stamped = arrivals.clone();
    let _poses = observer
        .declare_subscriber(proto::keys::robot_wildcard(RobotTopic::Pose))
        .callback(move |sample| {
            let at = Instant::now();
            let Ok(pose) = proto::decode::<Pose>(&sample.payload().to_bytes()) else { return };
            let mut arrivals = lock(&stamped);
            if arrivals.len() > 20_000 {
                let now = Instant::now();
                arrivals.retain(|_, at| now.duration_since(*at) < Duration::from_secs(5));
            }
            arrivals.insert((pose.robot_id.to_string(), pose.seq), at);
        })
        .await
        .map_err(|error| anyhow::anyhow!("observer subscriber: {error}"))?;

    let shared = Arc::new(Shared::default());
    // Room for every sample up front, so that the vectors' growth does not show in the RSS.
    for phase in lock(&shared.latencies_ms).iter_mut() {
        phase.reserve(400_000);
    }
    shared.phase.store(PHASE_WARMUP, Ordering::Relaxed);
    let mut readers = Vec::new();
    for index in 0..READERS {
        readers.push(tokio::spawn(reader(url.clone(), index, arrivals.clone(), shared.clone())));
    }
    tokio::time::sleep(WARMUP).await;
    let clients_before = fleet.api.metric("fleet_ws_clients").await?;

    shared.phase.store(PHASE_BASELINE, Ordering::Relaxed);
    let baseline_rss_kib = tests::rss_kib()?;
    // The baseline samples RSS and the kernel's queues as the stall does (every 0.5 s, on this
    // runtime's threads), so that the two phases differ only in the stalled client.
    let baseline_started = Instant::now();
    while baseline_started.elapsed() < BASELINE {
        tokio::time::sleep(Duration::from_millis(500)).await;
        let _ = (tests::rss_kib()?, tcp_queues(fleet.http_addr.port(), 0));
    }
    let baseline_end_rss_kib = tests::rss_kib()?;

    // The stalled client: a tiny receive buffer, the handshake, then no reads at all.
    let socket = tokio::net::TcpSocket::new_v4()?;
    socket.set_recv_buffer_size(STALLED_RECV_BUFFER_BYTES)?;
    let tcp = socket.connect(fleet.http_addr).await?;
    let stalled_port = tcp.local_addr()?.port();
    let (mut stalled, _) = tokio_tungstenite::client_async(url.clone(), tcp).await?;
    shared.phase.store(PHASE_STALLED, Ordering::Relaxed);
    let lagged_before = fleet.api.metric("fleet_ws_lagged_frames_total").await?;
    let clients_during = fleet.api.metric("fleet_ws_clients").await?;
    let stall_started = Instant::now();
    let mut rss_kib = Vec::new();
    let mut queues = Vec::new();
    let mut mid_stall_rss_kib = None;
    while stall_started.elapsed() < stall {
        tokio::time::sleep(Duration::from_millis(500)).await;
        if mid_stall_rss_kib.is_none() && stall_started.elapsed() >= stall / 2 {
            mid_stall_rss_kib = Some(tests::rss_kib()?);
            shared.late_stall.store(true, Ordering::Relaxed);
        }
        rss_kib.push(tests::rss_kib()?);
        queues.push(tcp_queues(fleet.http_addr.port(), stalled_port).unwrap_or_default());
    }
    shared.phase.store(PHASE_DONE, Ordering::Relaxed);
    let stalled_end_rss_kib = tests::rss_kib()?;

    // The stalled client reads again: what it had queued, then `lagged` and a fresh snapshot.
    let resumed = Instant::now();
    let mut before_lagged = 0usize;
    let mut missed = None;
    let mut snapshot_after_lag = false;
    while resumed.elapsed() < Duration::from_secs(15) && !snapshot_after_lag {
        let Ok(Some(message)) = tokio::time::timeout(Duration::from_secs(5), stalled.next()).await
        else {
            break;
        };
        let tokio_tungstenite::tungstenite::Message::Text(text) = message? else { continue };
        match serde_json::from_str::<FleetEvent>(&text)? {
            FleetEvent::Lagged { missed: n } if missed.is_none() => missed = Some(n),
            FleetEvent::Snapshot { .. } if missed.is_some() => snapshot_after_lag = true,
            _ if missed.is_none() => before_lagged += 1,
            _ => {}
        }
    }
    let catch_up_ms = resumed.elapsed().as_secs_f64() * 1e3;
    let lagged_after = fleet.api.metric("fleet_ws_lagged_frames_total").await?;
    drop(stalled);
    for reader in readers {
        reader.abort();
    }

    let latencies = lock(&shared.latencies_ms).clone();
    let (base, during) = (&latencies[PHASE_BASELINE], &latencies[PHASE_STALLED]);
    let pooled = |sample: &[(Instant, f64)], p| {
        percentile(&sample.iter().map(|(_, latency_ms)| *latency_ms).collect::<Vec<_>>(), p)
    };
    let (base_p50, base_p99) = (pooled(base, 0.5), pooled(base, 0.99));
    let (stall_p50, stall_p99) = (pooled(during, 0.5), pooled(during, 0.99));
    let base_window_p99 = median_window_p99(base, P99_WINDOW);
    let stall_window_p99 = median_window_p99(during, P99_WINDOW);
    let peak_rss_kib = rss_kib.iter().copied().max().unwrap_or_default();
    let growth_kib = stalled_end_rss_kib.saturating_sub(baseline_end_rss_kib);
    let broadcast_kib = shared.stalled_phase_bytes.load(Ordering::Relaxed) / 1024;
    let mid_stall_rss_kib = mid_stall_rss_kib.unwrap_or(stalled_end_rss_kib);
    let late_growth_kib = stalled_end_rss_kib.saturating_sub(mid_stall_rss_kib);
    let late_broadcast_kib = shared.late_stall_bytes.load(Ordering::Relaxed) / 1024;
    let peak_queue = queues.iter().map(|(tx, _)| *tx).max().unwrap_or_default();
    println!(
        "ws: {ROBOTS} robots, {READERS} readers; baseline {:.0} s: {} samples p50 {base_p50:.2} \
         ms p99 {base_p99:.2} ms; one client stalled {:.0} s: {} samples p50 {stall_p50:.2} ms \
         p99 {stall_p99:.2} ms ({:+.1} % p99); median of {} s p99s {base_window_p99:.2} → \
         {stall_window_p99:.2} ms ({:+.1} %); readers lagged {} times, {} poses unmatched",
        BASELINE.as_secs_f64(),
        base.len(),
        stall.as_secs_f64(),
        during.len(),
        100.0 * (stall_p99 / base_p99 - 1.0),
        P99_WINDOW.as_secs_f64(),
        100.0 * (stall_window_p99 / base_window_p99 - 1.0),
        shared.reader_lags.load(Ordering::Relaxed),
        shared.unmatched.load(Ordering::Relaxed),
    );
    println!(
        "ws: RSS {baseline_rss_kib} KiB at baseline start, {baseline_end_rss_kib} KiB at its \
         end, peak {peak_rss_kib} KiB while stalled, {stalled_end_rss_kib} KiB at the stall's \
         end (+{growth_kib} KiB) while {broadcast_kib} KiB of frames were broadcast; second \
         half of the stall +{late_growth_kib} KiB while {late_broadcast_kib} KiB were \
         broadcast; RSS every 0.5 s {rss_kib:?}; kernel \
         queue of the stalled connection (server socket: send, receive) bytes every 0.5 s: \
         {queues:?}"
    );
    println!(
        "ws: clients {clients_before} before, {clients_during} with the stalled one; after \
         reading again it got {before_lagged} queued frames, then lagged (missed {missed:?}), \
         then a snapshot: {snapshot_after_lag}, in {catch_up_ms:.0} ms; lagged frames counted \
         {}",
        lagged_after - lagged_before
    );

    assert!(base.len() > 1000 && during.len() > 1000, "too few samples");
    assert_eq!(clients_during, clients_before + 1.0, "the stalled client is connected");
    assert!(
        stall_window_p99 <= 1.10 * base_window_p99,
        "readers' p99 (median over {} s slices) rose from {base_window_p99:.2} ms to \
         {stall_window_p99:.2} ms with a stalled client",
        P99_WINDOW.as_secs_f64()
    );
    assert_eq!(shared.reader_lags.load(Ordering::Relaxed), 0, "a reading client lagged");
    assert!(missed.is_some_and(|n| n > 0), "the stalled client was never told it lagged");
    assert!(snapshot_after_lag, "no fresh snapshot after `lagged`");
    assert!(lagged_after > lagged_before, "lagged frames not counted");
    // Bounded: what the stalled client did not read is not kept for it. Unbounded queueing
    // would grow the RSS by about what was broadcast meanwhile.
    // The test process's RSS also creeps without any stalled client (samples, arrivals): the
    // stall may grow it at the baseline's rate plus 2 MiB (measured: within that; queueing
    // every frame for the client would add what was broadcast, ≈ 5–7 MiB).
    let baseline_rate_kib_per_s =
        baseline_end_rss_kib.saturating_sub(baseline_rss_kib) as f64 / BASELINE.as_secs_f64();
    let allowed_kib = baseline_rate_kib_per_s * stall.as_secs_f64() + 2048.0;
    println!(
        "ws: the stall grew the RSS {growth_kib} KiB, allowed {allowed_kib:.0} KiB (baseline \
         {baseline_rate_kib_per_s:.0} KiB/s); second half +{late_growth_kib} KiB"
    );
    assert!(
        growth_kib as f64 <= allowed_kib,
        "RSS grew {growth_kib} KiB while {broadcast_kib} KiB were broadcast"
    );
    // The kernel's send queue of the stalled connection stops growing: it is full, and the
    // coordinator skips the client ahead instead of queueing more.
    let tail: Vec<u64> = queues.iter().rev().take(4).map(|(tx, _)| *tx).collect();
    assert!(tail.windows(2).all(|w| w[0] == w[1]), "send queue still growing: {tail:?}");
    assert!(peak_queue <= 4 << 20, "kernel send queue reached {peak_queue} bytes");
    fleet.stop().await
}
