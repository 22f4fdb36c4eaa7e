//! The scale benchmark (issue 15): how the coordinator streams a large fleet to a WebSocket
//! client, on real `fleet` processes over real zenoh and HTTP on loopback.
//!
//! For every fleet size N (`SCALE_ROBOTS`, default 100, 1000, 2000) and every number of
//! simulator processes (`SCALE_PROCS`, default 1 and 4; the robots `r0…r{N-1}` split evenly
//! with `--ids`), the bench starts `fleet coordinator` as the zenoh router (router mode,
//! listening on a free loopback port) and the `fleet sim` processes as its clients, waits until
//! every robot streams (a fleet that does not come up within 30 s + 30 ms per robot is
//! measured as far as it came, and says so), warms up (`SCALE_WARMUP_S`, default 3 s) and
//! measures two windows (`SCALE_SECONDS` each, default 10 s). In the first, the WebSocket
//! client is the only subscriber: the targets are read off it. In the second, a raw zenoh
//! subscriber runs beside it, and both streams are measured over the same seconds:
//!
//! - **ingest:** poses per second the coordinator took in (`fleet_poses_ingested_total`,
//!   delta over the window; 40 Hz × N expected);
//! - **the WebSocket:** one client on `/api/ws` records, per pose of every `poses` batch, the
//!   latency `receive wall time − stamp_ms` (same host, so the clocks agree; `stamp_ms` is
//!   whole ms, truncated, so every latency reads 0..1 ms high, 0.5 ms on average), and seq
//!   gaps per robot (loss = missing seqs / expected seqs);
//! - **the baseline** (second window): a raw zenoh subscriber, a client of the coordinator's
//!   router, on `fleet/v1/robots/*/pose`, measuring the same latency and loss, and the ratio
//!   of the WebSocket's figures to it in that window (`SCALE_BASELINE=off` leaves the window
//!   out). It runs in a window of its own because on two cores its own process and the
//!   routing of every pose to it load the machine the first window measures;
//! - **the coordinator process:** CPU as a fraction of one core (`utime + stime` of
//!   `/proc/PID/stat` over the window), split by thread name (zenoh's `rx`, `tx`, `net`,
//!   `acc` and `app` threads against the tokio workers that run the event loop and the
//!   WebSocket tasks), RSS (`VmRSS`), WebSocket bytes per second;
//! - **the latency breakdown**, when the coordinator exports the histogram
//!   `fleet_stream_stage_seconds{stage="queue"|"batch"|"encode"|"send"}`: p50, p99 and mean
//!   per stage over the window, and the zenoh transport's share as the WebSocket's p50 minus
//!   the sum of the stages' p50s (approximate: medians do not add up exactly).
//!
//! Then one run per WebSocket encoding (`SCALE_ENCODINGS`, default json, cbor, msgpack, at
//! `SCALE_ENCODING_ROBOTS`, default 1000 robots, one sim process): `?encoding=cbor|msgpack`
//! asks for binary frames. A coordinator that does not know the parameter sends JSON text
//! frames anyway, and the bench says "not supported". And one run per size of `SCALE_MESH`
//! (default 100, 1000; `off` for none) over a router mesh: the sims are clients of one
//! `fleet router`, the coordinator a client of a second one connected to the first, and the
//! bench prints the latency the extra hop adds against the direct run of the same size.
//!
//! At the end: the p99 targets (≤ 10 ms at 100 robots, ≤ 15 ms at 1,000), the largest N
//! whose WebSocket p99 is ≤ 25 ms, and whether 1,000 robots keep the coordinator ≤ 0.35 core
//! and ≤ 64 MB RSS.
//!
//! Build the binary first: `cargo build --release --workspace --bins` (found next to this
//! bench in the target directory, or at `$FLEET_BIN`). Then
//! `cargo bench -p benches --bench fleet_scale`; a short run:
//! `SCALE_ROBOTS=100,1000 SCALE_PROCS=1 SCALE_ENCODINGS=json cargo bench -p benches --bench fleet_scale`.
//! Every process is killed when its run ends, also on error or panic
//! ([`FleetProcess`] kills on drop).

use std::collections::HashMap;
use std::fmt::Write as _;
use std::process::ExitCode;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use benches::prometheus::{self, Histogram, Sample};
use benches::{percentile, procfs};
use futures::StreamExt;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use tests::fleet::Api;
use tests::process::{FleetProcess, fleet_binary, free_http_addr};
use tokio_tungstenite::tungstenite::Message;
use transport::SessionOptions;

/// The robots' loop rate, Hz.
const LOOP_HZ: f64 = 40.0;
/// Fleet sizes tried by default.
const DEFAULT_ROBOTS: [usize; 3] = [100, 1000, 2000];
/// Simulator process counts tried by default.
const DEFAULT_PROCS: [usize; 2] = [1, 4];
/// Fleet sizes also run over a router mesh by default.
const DEFAULT_MESH: [usize; 2] = [100, 1000];
/// Reported: the largest N whose publish → WebSocket p99 is within this, ms.
const LATENCY_TARGET_MS: f64 = 25.0;
/// Targets: publish → WebSocket p99 at a fleet size, (robots, ms).
const P99_TARGETS_MS: [(usize, f64); 2] = [(100, 10.0), (1000, 15.0)];
/// The fleet size of the CPU and memory targets.
const TARGET_ROBOTS: usize = 1000;
/// Target: coordinator CPU at [`TARGET_ROBOTS`], fraction of one core.
const CPU_TARGET_CORE: f64 = 0.35;
/// Target: coordinator RSS at [`TARGET_ROBOTS`], MB (MiB, as the other benches count).
const RSS_TARGET_MB: f64 = 64.0;
/// The coordinator's latency breakdown histogram and its stages, in stream order.
const STAGE_METRIC: &str = "fleet_stream_stage_seconds";
const STAGES: [&str; 4] = ["queue", "batch", "encode", "send"];
/// How long the baseline subscriber runs before its window, once it sees every robot.
const BASELINE_SETTLE: Duration = Duration::from_secs(1);

fn main() -> ExitCode {
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(runtime) => runtime,
        Err(error) => {
            eprintln!("fleet_scale: starting tokio: {error}");
            return ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run()) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(error) => {
            eprintln!("fleet_scale failed: {error:#}");
            ExitCode::FAILURE
        }
    }
}

/// A WebSocket encoding, `?encoding=…`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Json,
    Cbor,
    Msgpack,
}

impl Encoding {
    fn parse(text: &str) -> anyhow::Result<Encoding> {
        match text.trim() {
            "json" => Ok(Encoding::Json),
            "cbor" => Ok(Encoding::Cbor),
            "msgpack" => Ok(Encoding::Msgpack),
            other => anyhow::bail!("unknown encoding `{other}` (json, cbor, msgpack)"),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Encoding::Json => "json",
            Encoding::Cbor => "cbor",
            Encoding::Msgpack => "msgpack",
        }
    }

    /// The query string: JSON is the default and asks for nothing.
    fn query(self) -> String {
        match self {
            Encoding::Json => String::new(),
            other => format!("?encoding={}", other.name()),
        }
    }

    /// Decodes one frame's payload: text frames as JSON, binary ones as this encoding.
    fn decode<T: DeserializeOwned>(self, binary: bool, bytes: &[u8]) -> Result<T, String> {
        if !binary {
            return serde_json::from_slice(bytes).map_err(|error| format!("json: {error}"));
        }
        match self {
            Encoding::Cbor | Encoding::Json => {
                ciborium::from_reader(bytes).map_err(|error| format!("cbor: {error}"))
            }
            Encoding::Msgpack => {
                rmp_serde::from_slice(bytes).map_err(|error| format!("msgpack: {error}"))
            }
        }
    }
}

struct Settings {
    robots: Vec<usize>,
    procs: Vec<usize>,
    window: Duration,
    warmup: Duration,
    encodings: Vec<Encoding>,
    encoding_robots: usize,
    baseline: bool,
    /// Fleet sizes also run over a router mesh (one sim process).
    mesh: Vec<usize>,
}

fn env_list<T>(
    name: &str,
    default: &[T],
    parse: impl Fn(&str) -> anyhow::Result<T>,
) -> anyhow::Result<Vec<T>>
where
    T: Clone,
{
    match std::env::var(name) {
        Ok(text) if !text.trim().is_empty() => text
            .split(',')
            .map(|item| parse(item.trim()).with_context(|| format!("{name}={text}")))
            .collect(),
        _ => Ok(default.to_vec()),
    }
}

fn env_f64(name: &str, default: f64) -> anyhow::Result<f64> {
    match std::env::var(name) {
        Ok(text) => text.trim().parse().with_context(|| format!("{name}={text}")),
        Err(_) => Ok(default),
    }
}

impl Settings {
    fn from_env() -> anyhow::Result<Settings> {
        let count = |text: &str| -> anyhow::Result<usize> {
            let n: usize = text.parse()?;
            anyhow::ensure!(n >= 1, "at least 1");
            Ok(n)
        };
        let robots = env_list("SCALE_ROBOTS", &DEFAULT_ROBOTS, count)?;
        let procs = env_list("SCALE_PROCS", &DEFAULT_PROCS, count)?;
        let encodings = env_list(
            "SCALE_ENCODINGS",
            &[Encoding::Json, Encoding::Cbor, Encoding::Msgpack],
            Encoding::parse,
        )?;
        let off = |name: &str| {
            matches!(
                std::env::var(name).as_deref().map(str::trim),
                Ok("0" | "off" | "false" | "no")
            )
        };
        let baseline = !off("SCALE_BASELINE");
        let mesh = if off("SCALE_MESH") {
            Vec::new()
        } else {
            env_list("SCALE_MESH", &DEFAULT_MESH, count)?
        };
        Ok(Settings {
            robots,
            procs,
            window: Duration::from_secs_f64(env_f64("SCALE_SECONDS", 10.0)?.clamp(1.0, 600.0)),
            warmup: Duration::from_secs_f64(env_f64("SCALE_WARMUP_S", 3.0)?.clamp(0.0, 120.0)),
            encodings,
            encoding_robots: env_f64("SCALE_ENCODING_ROBOTS", TARGET_ROBOTS as f64)? as usize,
            baseline,
            mesh,
        })
    }

    /// The runs: every size × process count in JSON, then one run per other encoding (with
    /// the JSON run of the same size beside it, added when the sizes did not include it).
    fn runs(&self) -> Vec<RunSpec> {
        let mut runs = Vec::new();
        for &robots in &self.robots {
            for &procs in &self.procs {
                let procs = procs.min(robots);
                runs.push(RunSpec { robots, procs, encoding: Encoding::Json, mesh: false });
            }
        }
        let others: Vec<Encoding> =
            self.encodings.iter().copied().filter(|e| *e != Encoding::Json).collect();
        if !others.is_empty() {
            let json = RunSpec::direct(self.encoding_robots, Encoding::Json);
            if !runs.contains(&json) {
                runs.push(json);
            }
            for encoding in others {
                runs.push(RunSpec { encoding, ..json });
            }
        }
        // Each mesh run beside the direct run it is compared with.
        for &robots in &self.mesh {
            let direct = RunSpec::direct(robots, Encoding::Json);
            if !runs.contains(&direct) {
                runs.push(direct);
            }
            runs.push(RunSpec { mesh: true, ..direct });
        }
        runs.dedup();
        runs
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct RunSpec {
    robots: usize,
    procs: usize,
    encoding: Encoding,
    /// The sims are clients of router A, the coordinator of router B, B connected to A;
    /// otherwise the coordinator is the sims' router.
    mesh: bool,
}

impl RunSpec {
    /// One sim process, the coordinator as the router.
    fn direct(robots: usize, encoding: Encoding) -> RunSpec {
        RunSpec { robots, procs: 1, encoding, mesh: false }
    }
}

impl std::fmt::Display for RunSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let plural = if self.procs == 1 { "" } else { "es" };
        write!(
            f,
            "N={}, {} sim process{plural}, {}",
            self.robots,
            self.procs,
            self.encoding.name()
        )?;
        if self.mesh {
            write!(f, ", over a router mesh (sims → router A → router B → coordinator)")?;
        }
        Ok(())
    }
}

/// Wall clock, ms since the Unix epoch, with sub-ms resolution.
fn wall_ms() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64() * 1e3)
}

/// What the bench reads of a pose: enough for latency and gaps, the rest skipped.
#[derive(Deserialize)]
struct PoseStamp {
    robot_id: String,
    seq: u64,
    stamp_ms: u64,
}

/// What the bench reads of a WebSocket event (any `FleetEvent`; only `poses` and `lagged`
/// matter here, every other field is skipped).
#[derive(Deserialize)]
struct EventFrame {
    #[serde(rename = "type")]
    kind: String,
    #[serde(default)]
    poses: Vec<PoseStamp>,
    #[serde(default)]
    missed: u64,
}

/// One stream's figures over the measured window.
#[derive(Debug, Default)]
struct Window {
    latencies_ms: Vec<f64>,
    /// Seqs the robots advanced by, summed (each pose after a robot's previous one).
    expected: u64,
    /// Seqs skipped.
    missing: u64,
    /// Poses not newer than their robot's last (duplicates or out of order).
    stale: u64,
    frames: u64,
    bytes: u64,
    lagged_events: u64,
    lagged_missed: u64,
    undecodable: u64,
}

/// The state of one stream (the WebSocket or the baseline), shared with its reader.
#[derive(Debug, Default)]
struct Recorder {
    measuring: bool,
    last_seq: HashMap<String, u64>,
    window: Window,
    /// The first data frame was binary (WebSocket only).
    binary_frames: Option<bool>,
    /// The first `snapshot` and `poses` frames decoded as `proto::FleetEvent`, or why not.
    structure: Vec<(String, Result<(), String>)>,
    first_error: Option<String>,
    closed: Option<String>,
}

impl Recorder {
    fn pose(&mut self, robot_id: &str, seq: u64, stamp_ms: u64, received_ms: f64) {
        let previous = match self.last_seq.get_mut(robot_id) {
            Some(last) => {
                let previous = *last;
                *last = previous.max(seq);
                Some(previous)
            }
            None => {
                self.last_seq.insert(robot_id.to_owned(), seq);
                None
            }
        };
        if !self.measuring {
            return;
        }
        let window = &mut self.window;
        window.latencies_ms.push(received_ms - stamp_ms as f64);
        match previous {
            Some(previous) if seq > previous => {
                window.expected += seq - previous;
                window.missing += seq - previous - 1;
            }
            Some(_) => window.stale += 1,
            None => {}
        }
    }

    fn error(&mut self, error: String) {
        if self.measuring {
            self.window.undecodable += 1;
        }
        self.first_error.get_or_insert(error);
    }
}

type Shared = Arc<Mutex<Recorder>>;

fn lock(recorder: &Shared) -> MutexGuard<'_, Recorder> {
    recorder.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn start_window(recorder: &Shared) {
    let mut recorder = lock(recorder);
    recorder.window = Window::default();
    recorder.measuring = true;
}

fn end_window(recorder: &Shared) -> Window {
    let mut recorder = lock(recorder);
    recorder.measuring = false;
    std::mem::take(&mut recorder.window)
}

/// Latency quantiles of a window, ms.
#[derive(Debug, Clone, Copy)]
struct Latency {
    p50: f64,
    p99: f64,
    max: f64,
    mean: f64,
}

/// A stream's window, summed up.
#[derive(Debug, Clone, Copy)]
struct StreamFigures {
    poses_per_s: f64,
    latency: Option<Latency>,
    loss: f64,
    missing: u64,
    expected: u64,
    stale: u64,
    bytes_per_s: f64,
    frames_per_s: f64,
    lagged_events: u64,
    lagged_missed: u64,
    undecodable: u64,
}

impl StreamFigures {
    fn from_window(mut window: Window, seconds: f64) -> StreamFigures {
        window.latencies_ms.sort_by(f64::total_cmp);
        let samples = &window.latencies_ms;
        let latency = (!samples.is_empty()).then(|| Latency {
            p50: percentile(samples, 0.50),
            p99: percentile(samples, 0.99),
            max: samples[samples.len() - 1],
            mean: samples.iter().sum::<f64>() / samples.len() as f64,
        });
        StreamFigures {
            poses_per_s: samples.len() as f64 / seconds,
            latency,
            loss: if window.expected == 0 {
                0.0
            } else {
                window.missing as f64 / window.expected as f64
            },
            missing: window.missing,
            expected: window.expected,
            stale: window.stale,
            bytes_per_s: window.bytes as f64 / seconds,
            frames_per_s: window.frames as f64 / seconds,
            lagged_events: window.lagged_events,
            lagged_missed: window.lagged_missed,
            undecodable: window.undecodable,
        }
    }
}

/// One stage of the coordinator's latency breakdown over the window, ms.
struct Stage {
    name: String,
    count: f64,
    p50: Option<f64>,
    p99: Option<f64>,
    mean: Option<f64>,
}

/// The stages of [`STAGE_METRIC`] observed between the two scrapes; `None` when the
/// coordinator has no such histogram.
fn stage_breakdown(before: &[Sample], after: &[Sample]) -> Option<Vec<Stage>> {
    let mut names = label_values_in_order(after);
    if names.is_empty() {
        return None;
    }
    names.sort_by_key(|name| STAGES.iter().position(|s| s == name).unwrap_or(STAGES.len()));
    let stages = names
        .into_iter()
        .filter_map(|name| {
            let labels = [("stage", name.as_str())];
            let now = Histogram::from_samples(after, STAGE_METRIC, &labels)?;
            let window = match Histogram::from_samples(before, STAGE_METRIC, &labels) {
                Some(then) => now.since(&then),
                None => now,
            };
            Some(Stage {
                count: window.count,
                p50: window.quantile(0.5).map(|s| s * 1e3),
                p99: window.quantile(0.99).map(|s| s * 1e3),
                mean: window.mean().map(|s| s * 1e3),
                name,
            })
        })
        .collect();
    Some(stages)
}

fn label_values_in_order(samples: &[Sample]) -> Vec<String> {
    prometheus::label_values(samples, &format!("{STAGE_METRIC}_bucket"), "stage")
}

/// One measured window of a run.
struct Phase {
    seconds: f64,
    ingested_per_s: Option<f64>,
    ingress_dropped: Option<f64>,
    coordinator_lagged_frames: Option<f64>,
    ws: StreamFigures,
    /// The raw zenoh subscriber's figures, in the window it ran in.
    baseline: Option<StreamFigures>,
    coordinator_core: f64,
    /// The coordinator's CPU by thread name, cores, largest first.
    coordinator_threads: Vec<(String, f64)>,
    sims_core: f64,
    /// The mesh's two `fleet router`s (0 without a mesh).
    routers_core: f64,
    bench_core: f64,
    stages: Option<Vec<Stage>>,
}

/// Everything one run measured.
struct RunFigures {
    spec: RunSpec,
    startup_s: f64,
    /// Robots seen on the WebSocket before the window (N unless the fleet never fully came).
    streaming: usize,
    /// The fleet alone: the WebSocket client and nothing else subscribed. The targets'
    /// figures.
    alone: Phase,
    /// Then, with the raw zenoh subscriber beside the WebSocket (the ratio's window).
    beside_baseline: Option<Phase>,
    /// The first data frame was binary.
    ws_binary: Option<bool>,
    ws_structure: Vec<(String, Result<(), String>)>,
    ws_first_error: Option<String>,
    rss_kib: u64,
    peak_kib: u64,
}

impl RunFigures {
    /// How the frames came, against what was asked for.
    fn encoding_seen(&self) -> String {
        match (self.spec.encoding, self.ws_binary) {
            (_, None) => "no data frame".to_owned(),
            (Encoding::Json, Some(false)) => "json (text frames)".to_owned(),
            (Encoding::Json, Some(true)) => "json asked, binary frames came".to_owned(),
            (other, Some(true)) => format!("{} (binary frames)", other.name()),
            (other, Some(false)) => {
                format!("{}: not supported (the coordinator sent JSON text frames)", other.name())
            }
        }
    }

    fn encoding_supported(&self) -> bool {
        self.ws_binary == Some(self.spec.encoding != Encoding::Json)
    }

    /// The WebSocket's and the baseline's latency in the same window, when measured.
    fn against_baseline(&self) -> Option<(Latency, Latency)> {
        let phase = self.beside_baseline.as_ref()?;
        Some((phase.ws.latency?, phase.baseline?.latency?))
    }
}

async fn run() -> anyhow::Result<bool> {
    let started = Instant::now();
    let settings = Settings::from_env()?;
    let fleet = fleet_binary().context(
        "the scale bench runs the release `fleet` binary: build it with \
         `cargo build --release --workspace --bins` (or point $FLEET_BIN at one)",
    )?;
    print_preamble(&fleet, &settings);
    let mut results = Vec::new();
    let mut failures = Vec::new();
    for spec in settings.runs() {
        match run_one(spec, &settings).await {
            Ok(figures) => {
                print_run(&figures);
                results.push(figures);
            }
            Err(error) => {
                println!("\n{spec}: FAILED: {error:#}");
                failures.push(spec);
            }
        }
    }
    print_summary(&results, &settings);
    println!("\ntotal bench time {:.0} s", started.elapsed().as_secs_f64());
    if !failures.is_empty() {
        let list: Vec<String> = failures.iter().map(ToString::to_string).collect();
        println!("runs that failed: {}", list.join("; "));
    }
    Ok(failures.is_empty())
}

fn print_preamble(fleet: &std::path::Path, settings: &Settings) {
    println!("fleet scale benchmark");
    benches::print_binary_and_machine(fleet);
    println!(
        "  window {:.0} s after {:.0} s warm-up per run; robots stand still (no goals), poses at \
         {LOOP_HZ:.0} Hz; baseline subscriber {}",
        settings.window.as_secs_f64(),
        settings.warmup.as_secs_f64(),
        if settings.baseline { "on" } else { "off (SCALE_BASELINE)" }
    );
    println!(
        "  latency = client receive wall time − pose stamp_ms, same host; stamp_ms is whole ms \
         (truncated), so every latency reads +0..1 ms high (+0.5 ms on average)"
    );
}

/// The robot ids of each sim process: `r0…r{n-1}` in `procs` contiguous chunks.
fn id_chunks(robots: usize, procs: usize) -> Vec<(usize, Vec<String>)> {
    let mut chunks = Vec::new();
    let mut next = 0;
    for k in 0..procs {
        let size = robots / procs + usize::from(k < robots % procs);
        chunks.push((next, (next..next + size).map(|i| format!("r{i}")).collect()));
        next += size;
    }
    chunks
}

/// Polls `probe` every 100 ms until it returns `Some`, failing after `timeout` or as soon as
/// one of `processes` has exited.
async fn wait_for<T>(
    what: &str,
    timeout: Duration,
    processes: &mut [FleetProcess],
    mut probe: impl AsyncFnMut() -> Option<T>,
) -> anyhow::Result<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(value) = probe().await {
            return Ok(value);
        }
        ensure_running(processes)?;
        anyhow::ensure!(
            Instant::now() < deadline,
            "timed out after {:.0} s waiting for {what}",
            timeout.as_secs_f64()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn ensure_running(processes: &mut [FleetProcess]) -> anyhow::Result<()> {
    for process in processes.iter_mut() {
        if let Some(status) = process.try_wait()? {
            anyhow::bail!("{} exited early with {status} (its stderr is above)", process.name());
        }
    }
    Ok(())
}

/// Reads the WebSocket until it closes, into `recorder`.
async fn ws_reader(url: String, encoding: Encoding, recorder: Shared) {
    let (mut stream, _) = match tokio_tungstenite::connect_async(&url).await {
        Ok(connected) => connected,
        Err(error) => {
            lock(&recorder).closed = Some(format!("connecting {url}: {error}"));
            return;
        }
    };
    while let Some(message) = stream.next().await {
        let received_ms = wall_ms();
        let (binary, bytes): (bool, &[u8]) = match &message {
            Ok(Message::Text(text)) => (false, text.as_bytes()),
            Ok(Message::Binary(bytes)) => (true, bytes),
            Ok(_) => continue,
            Err(error) => {
                lock(&recorder).closed = Some(format!("read error: {error}"));
                return;
            }
        };
        let decoded = encoding.decode::<EventFrame>(binary, bytes);
        let mut recorder = lock(&recorder);
        recorder.binary_frames.get_or_insert(binary);
        if recorder.measuring {
            recorder.window.frames += 1;
            recorder.window.bytes += bytes.len() as u64;
        }
        let frame = match decoded {
            Ok(frame) => frame,
            Err(error) => {
                recorder.error(error);
                continue;
            }
        };
        // The first snapshot and the first pose batch are decoded whole, as the wire type.
        if matches!(frame.kind.as_str(), "snapshot" | "poses")
            && !recorder.structure.iter().any(|(kind, _)| *kind == frame.kind)
        {
            let check = encoding.decode::<proto::FleetEvent>(binary, bytes).map(|_| ());
            recorder.structure.push((frame.kind.clone(), check));
        }
        match frame.kind.as_str() {
            "poses" => {
                for pose in &frame.poses {
                    recorder.pose(&pose.robot_id, pose.seq, pose.stamp_ms, received_ms);
                }
            }
            "lagged" if recorder.measuring => {
                recorder.window.lagged_events += 1;
                recorder.window.lagged_missed += frame.missed;
            }
            _ => {}
        }
    }
    lock(&recorder).closed = Some("closed by the coordinator".to_owned());
}

/// Sums `cpu_ticks` over `pids`.
fn cpu_ticks(pids: &[u32]) -> anyhow::Result<u64> {
    pids.iter().map(|pid| procfs::cpu_ticks(*pid)).sum()
}

async fn scrape(api: &Api) -> anyhow::Result<Vec<Sample>> {
    Ok(prometheus::parse(&api.metrics_text().await?))
}

/// The processes a window's CPU figures are read of.
struct Pids {
    coordinator: u32,
    sims: Vec<u32>,
    routers: Vec<u32>,
}

/// CPU ticks of everything a window reports, at one instant.
struct CpuReading {
    coordinator: u64,
    threads: Vec<(String, u64)>,
    sims: u64,
    routers: u64,
    bench: u64,
}

impl Pids {
    fn read(&self) -> anyhow::Result<CpuReading> {
        Ok(CpuReading {
            coordinator: procfs::cpu_ticks(self.coordinator)?,
            threads: procfs::thread_cpu_ticks(self.coordinator)?,
            sims: cpu_ticks(&self.sims)?,
            routers: cpu_ticks(&self.routers)?,
            bench: procfs::cpu_ticks(std::process::id())?,
        })
    }
}

/// Measures one window of `window`: the WebSocket, the baseline when given, the CPU of
/// every process and the coordinator's counters and stage histogram.
async fn measure(
    api: &Api,
    pids: &Pids,
    ws: &Shared,
    baseline: Option<&Shared>,
    window: Duration,
) -> anyhow::Result<Phase> {
    let before = scrape(api).await?;
    let cpu_before = pids.read()?;
    start_window(ws);
    if let Some(baseline) = baseline {
        start_window(baseline);
    }
    let window_started = Instant::now();
    tokio::time::sleep(window).await;
    let ws_window = end_window(ws);
    let baseline_window = baseline.map(end_window);
    let cpu_after = pids.read()?;
    let seconds = window_started.elapsed().as_secs_f64();
    let after = scrape(api).await?;

    let ticks_per_s = procfs::clock_ticks_per_s();
    let core =
        |before: u64, after: u64| after.saturating_sub(before) as f64 / ticks_per_s / seconds;
    let delta = |name: &str| {
        Some(prometheus::value(&after, name, &[])? - prometheus::value(&before, name, &[])?)
    };
    let mut coordinator_threads: Vec<(String, f64)> = cpu_after
        .threads
        .iter()
        .map(|(name, after)| {
            let before = cpu_before.threads.iter().find(|(known, _)| known == name);
            (name.clone(), core(before.map_or(0, |(_, ticks)| *ticks), *after))
        })
        .collect();
    coordinator_threads.sort_by(|a, b| b.1.total_cmp(&a.1));
    Ok(Phase {
        seconds,
        ingested_per_s: delta("fleet_poses_ingested_total").map(|n| n / seconds),
        ingress_dropped: delta("fleet_ingress_dropped_total"),
        coordinator_lagged_frames: delta("fleet_ws_lagged_frames_total"),
        ws: StreamFigures::from_window(ws_window, seconds),
        baseline: baseline_window.map(|window| StreamFigures::from_window(window, seconds)),
        coordinator_core: core(cpu_before.coordinator, cpu_after.coordinator),
        coordinator_threads,
        sims_core: core(cpu_before.sims, cpu_after.sims),
        routers_core: core(cpu_before.routers, cpu_after.routers),
        bench_core: core(cpu_before.bench, cpu_after.bench),
        stages: stage_breakdown(&before, &after),
    })
}

/// A raw zenoh subscriber on every robot's pose key, a client of `endpoint`, recording into
/// `recorder` as the WebSocket reader does.
async fn baseline_subscriber(
    endpoint: &str,
    recorder: &Shared,
) -> anyhow::Result<(zenoh::Session, zenoh::pubsub::Subscriber<()>)> {
    let session = SessionOptions::client(endpoint.to_owned())
        .open()
        .await
        .context("opening the baseline's zenoh session")?;
    let sink = recorder.clone();
    let subscriber = session
        .declare_subscriber(proto::robot_wildcard(proto::RobotTopic::Pose))
        .callback(move |sample| {
            let received_ms = wall_ms();
            let bytes = sample.payload().to_bytes();
            let mut recorder = lock(&sink);
            if recorder.measuring {
                recorder.window.frames += 1;
                recorder.window.bytes += bytes.len() as u64;
            }
            match serde_json::from_slice::<PoseStamp>(&bytes) {
                Ok(pose) => recorder.pose(&pose.robot_id, pose.seq, pose.stamp_ms, received_ms),
                Err(error) => recorder.error(format!("pose: {error}")),
            }
        })
        .await
        .map_err(|error| anyhow::anyhow!("declaring the baseline subscriber: {error}"))?;
    Ok((session, subscriber))
}

async fn run_one(spec: RunSpec, settings: &Settings) -> anyhow::Result<RunFigures> {
    let started = Instant::now();
    let http = free_http_addr()?;
    // Where the sims connect, and where the coordinator and the baseline are: the same
    // router unless over a mesh.
    let robots_endpoint = transport::free_loopback_endpoint()?;
    let footprint_m = proto::RobotConfig::default().footprint_radius_m;
    // The start grid's field, rounded up to the mm (at least the VEX field); every sim
    // process gets the same field, each its own world.
    let field_m = (sim_agent::start::fitting_field_m(spec.robots, footprint_m) * 1e3).ceil() / 1e3;
    let field = format!("{}", field_m.max(sim_agent::fleet::VEX_FIELD_M));
    let http_arg = http.to_string();
    let mut processes = Vec::new();
    let coordinator_endpoint = if spec.mesh {
        let endpoint_b = transport::free_loopback_endpoint()?;
        processes.push(FleetProcess::spawn("router A", &["router", "--listen", &robots_endpoint])?);
        processes.push(FleetProcess::spawn(
            "router B",
            &["router", "--listen", &endpoint_b, "--connect", &robots_endpoint],
        )?);
        endpoint_b
    } else {
        robots_endpoint.clone()
    };
    let coordinator_zenoh: [&str; 4] = if spec.mesh {
        ["--mode", "client", "--connect", &coordinator_endpoint]
    } else {
        ["--mode", "router", "--listen", &coordinator_endpoint]
    };
    let mut coordinator_args = vec!["coordinator", "--http", &http_arg];
    coordinator_args.extend(coordinator_zenoh);
    coordinator_args.extend(["--field-width-m", &field, "--field-height-m", &field]);
    let coordinator = FleetProcess::spawn("coordinator", &coordinator_args)?;
    let routers: Vec<u32> = processes.iter().map(FleetProcess::pid).collect();
    let coordinator_pid = coordinator.pid();
    processes.push(coordinator);
    let api = Api::new(http, None);
    wait_for("the coordinator's HTTP API", Duration::from_secs(20), &mut processes, async || {
        api.metrics_text().await.ok()
    })
    .await?;

    let ws = Shared::default();
    let url = format!("ws://{http}/api/ws{}", spec.encoding.query());
    let ws_task = tokio::spawn(ws_reader(url, spec.encoding, ws.clone()));
    // Aborted however this run ends.
    struct AbortOnDrop(tokio::task::JoinHandle<()>);
    impl Drop for AbortOnDrop {
        fn drop(&mut self) {
            self.0.abort();
        }
    }
    let _ws_task = AbortOnDrop(ws_task);

    let mut sims = Vec::new();
    for (first, ids) in id_chunks(spec.robots, spec.procs) {
        let ids = ids.join(",");
        let seed = first.to_string();
        let name = format!("sim {}", sims.len() + 1);
        let sim = FleetProcess::spawn(
            name,
            &[
                "sim",
                "--ids",
                &ids,
                "--seed",
                &seed,
                "--field-width-m",
                &field,
                "--field-height-m",
                &field,
                "--mode",
                "client",
                "--connect",
                &robots_endpoint,
            ],
        )?;
        sims.push(sim.pid());
        processes.push(sim);
    }
    let pids = Pids { coordinator: coordinator_pid, sims, routers };

    // Every robot on the WebSocket; a fleet too large for this machine to bring up in time
    // is measured as far as it came, and says so.
    let ready_timeout = Duration::from_secs(30) + Duration::from_millis(30) * spec.robots as u32;
    let what = format!("poses of all {} robots on the WebSocket", spec.robots);
    let everyone = wait_for(&what, ready_timeout, &mut processes, async || {
        (lock(&ws).last_seq.len() >= spec.robots).then_some(())
    })
    .await;
    let streaming = lock(&ws).last_seq.len();
    if let Err(error) = everyone {
        ensure_running(&mut processes)?;
        let closed = lock(&ws).closed.clone();
        anyhow::ensure!(
            streaming > 0 && closed.is_none(),
            "{error:#}; the WebSocket saw {streaming} robots ({})",
            closed.as_deref().unwrap_or("open")
        );
        println!(
            "\n{spec}: only {streaming} of {} robots streaming after {:.0} s; measuring those",
            spec.robots,
            ready_timeout.as_secs_f64()
        );
    }
    let startup_s = started.elapsed().as_secs_f64();
    tokio::time::sleep(settings.warmup).await;
    ensure_running(&mut processes)?;

    let alone = measure(&api, &pids, &ws, None, settings.window).await?;
    let (rss_kib, peak_kib) = procfs::memory_kib(coordinator_pid)?;
    ensure_running(&mut processes)?;

    // The baseline's window: a raw zenoh subscriber joins the coordinator's router, and
    // both streams are measured over the same seconds (JSON runs only: the other
    // encodings' runs compare bytes and CPU).
    let mut beside_baseline = None;
    if settings.baseline && spec.encoding == Encoding::Json {
        let baseline = Shared::default();
        let (session, subscriber) = baseline_subscriber(&coordinator_endpoint, &baseline).await?;
        let what = format!("the baseline to see the {streaming} robots streaming");
        let seen = wait_for(&what, Duration::from_secs(30), &mut processes, async || {
            (lock(&baseline).last_seq.len() >= streaming).then_some(())
        })
        .await;
        let phase = match seen {
            Ok(()) => {
                tokio::time::sleep(BASELINE_SETTLE).await;
                Some(measure(&api, &pids, &ws, Some(&baseline), settings.window).await?)
            }
            Err(error) => {
                println!("\n{spec}: no baseline window: {error:#}");
                None
            }
        };
        drop(subscriber);
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
        ensure_running(&mut processes)?;
        beside_baseline = phase;
    }

    let (ws_binary, ws_structure, ws_first_error) = {
        let ws = lock(&ws);
        (ws.binary_frames, ws.structure.clone(), ws.first_error.clone())
    };
    // Sims first (the coordinator would see them go offline otherwise, no matter: all are
    // killed), then the coordinator, then the routers.
    while let Some(process) = processes.pop() {
        process.kill()?;
    }
    Ok(RunFigures {
        spec,
        startup_s,
        streaming,
        alone,
        beside_baseline,
        ws_binary,
        ws_structure,
        ws_first_error,
        rss_kib,
        peak_kib,
    })
}

fn ms(value: Option<f64>) -> String {
    value.map_or_else(|| "–".to_owned(), |v| format!("{v:.2}"))
}

fn latency_line(latency: Option<Latency>) -> String {
    match latency {
        Some(l) => format!(
            "p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (mean {:.2} ms)",
            l.p50, l.p99, l.max, l.mean
        ),
        None => "no pose received".to_owned(),
    }
}

fn ratio(ws: f64, baseline: f64) -> String {
    if baseline > 0.0 { format!("×{:.2}", ws / baseline) } else { "–".to_owned() }
}

fn stream_line(figures: &StreamFigures) -> String {
    let mut line = format!(
        "{:.0} poses/s received, loss {:.3} % ({} missing of {} expected seqs",
        figures.poses_per_s,
        100.0 * figures.loss,
        figures.missing,
        figures.expected
    );
    if figures.stale > 0 {
        let _ = write!(line, ", {} out of order or repeated", figures.stale);
    }
    line.push(')');
    if figures.undecodable > 0 {
        let _ = write!(line, ", {} undecodable", figures.undecodable);
    }
    line
}

fn count(value: Option<f64>) -> String {
    value.map_or_else(|| "?".to_owned(), |v| format!("{v:.0}"))
}

fn print_run(run: &RunFigures) {
    let spec = run.spec;
    let expected = LOOP_HZ * run.streaming as f64;
    let phase = &run.alone;
    println!(
        "\n{spec}: {} robots streaming {:.1} s after start; window {:.1} s, the WebSocket client alone",
        run.streaming, run.startup_s, phase.seconds
    );
    println!(
        "  poses ingested   {} /s (fleet_poses_ingested_total; {LOOP_HZ:.0} Hz × {} = {expected:.0} /s \
         published); inbox drops {}",
        count(phase.ingested_per_s),
        run.streaming,
        count(phase.ingress_dropped)
    );
    println!("  WebSocket        {}: {}", run.encoding_seen(), stream_line(&phase.ws));
    println!("    publish→WS     {}", latency_line(phase.ws.latency));
    print_lagged(phase);
    for (kind, check) in &run.ws_structure {
        if let Err(error) = check {
            println!("    first `{kind}` frame is not a proto::FleetEvent: {error}");
        }
    }
    if let Some(error) = &run.ws_first_error {
        println!("    first undecodable frame: {error}");
    }
    println!(
        "  coordinator      CPU {:.3} core (utime+stime over the window), RSS {:.1} MiB (peak {:.1} MiB)",
        phase.coordinator_core,
        run.rss_kib as f64 / 1024.0,
        run.peak_kib as f64 / 1024.0
    );
    let threads: Vec<String> = phase
        .coordinator_threads
        .iter()
        .filter(|(_, core)| *core >= 0.005)
        .map(|(name, core)| format!("{name} {core:.3}"))
        .collect();
    println!(
        "    by thread      {} (cores; zenoh's threads: rx, tx, net, acc, app)",
        threads.join(", ")
    );
    let routers = if spec.mesh {
        format!(", the two routers {:.3} core", phase.routers_core)
    } else {
        String::new()
    };
    println!(
        "  beside it        sims {:.3} core{routers}, this bench's WS client {:.3} core",
        phase.sims_core, phase.bench_core
    );
    println!(
        "  WS bytes         {:.0} kB/s ({}), {:.1} frames/s, {:.1} kB per frame",
        phase.ws.bytes_per_s / 1e3,
        spec.encoding.name(),
        phase.ws.frames_per_s,
        if phase.ws.frames_per_s > 0.0 {
            phase.ws.bytes_per_s / phase.ws.frames_per_s / 1e3
        } else {
            0.0
        }
    );
    print_breakdown(phase);
    match &run.beside_baseline {
        Some(beside) => {
            println!(
                "  then {:.1} s with a raw zenoh subscriber on the coordinator's router beside the \
                 WebSocket (the coordinator also routes every pose to it: CPU {:.3} core)",
                beside.seconds, beside.coordinator_core
            );
            println!("    WebSocket      {}", stream_line(&beside.ws));
            println!("      publish→WS   {}", latency_line(beside.ws.latency));
            print_lagged(beside);
            if let Some(baseline) = &beside.baseline {
                println!("    baseline       {}", stream_line(baseline));
                println!("      publish→sub  {}", latency_line(baseline.latency));
            }
            if let Some((ws, base)) = run.against_baseline() {
                println!(
                    "    WS / baseline  p50 {}, p99 {}, max {} (same window)",
                    ratio(ws.p50, base.p50),
                    ratio(ws.p99, base.p99),
                    ratio(ws.max, base.max)
                );
            }
        }
        None => println!("  baseline (zenoh) not run"),
    }
}

fn print_lagged(phase: &Phase) {
    if phase.ws.lagged_events > 0 || phase.coordinator_lagged_frames.is_some_and(|n| n > 0.0) {
        println!(
            "    lagged         {} lagged events ({} frames skipped) seen; the coordinator counted {} skipped frames",
            phase.ws.lagged_events,
            phase.ws.lagged_missed,
            phase.coordinator_lagged_frames.unwrap_or(0.0)
        );
    }
}

fn print_breakdown(phase: &Phase) {
    let Some(stages) = &phase.stages else {
        println!("  breakdown        no breakdown (no {STAGE_METRIC} on /metrics)");
        return;
    };
    println!("  breakdown        {STAGE_METRIC}, over the window (ms; from histogram buckets):");
    let mut sum_p50 = 0.0;
    for stage in stages {
        println!(
            "    {:<8} p50 {:>7} p99 {:>7} mean {:>7}  ({:.0} observations)",
            stage.name,
            ms(stage.p50),
            ms(stage.p99),
            ms(stage.mean),
            stage.count
        );
        sum_p50 += stage.p50.unwrap_or(0.0);
    }
    if let Some(ws) = phase.ws.latency {
        println!(
            "    zenoh transport ≈ {:.2} ms (WS p50 {:.2} − stage p50s {:.2}; approximate: \
             medians do not add, and stamp_ms reads +0..1 ms high)",
            ws.p50 - sum_p50,
            ws.p50,
            sum_p50
        );
    }
}

fn verdict(met: bool) -> &'static str {
    if met { "met" } else { "NOT met" }
}

fn print_summary(results: &[RunFigures], settings: &Settings) {
    if results.is_empty() {
        return;
    }
    println!(
        "\nsummary (the WebSocket client alone: latency publish→WebSocket, ms; CPU in cores; RSS \
         MiB; base = the raw zenoh subscriber and the WebSocket in the baseline's window)"
    );
    println!(
        "  {:>6} {:>5} {:<12} {:>7} {:>10} {:>7} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>6} {:>6} {:>8}",
        "robots",
        "procs",
        "encoding",
        "seen",
        "ingest/s",
        "loss %",
        "p50",
        "p99",
        "max",
        "base p50",
        "base p99",
        "p99 ×",
        "CPU",
        "RSS",
        "WS kB/s"
    );
    for run in results {
        let phase = &run.alone;
        let l = phase.ws.latency;
        let against = run.against_baseline();
        let base = against.map(|(_, base)| base);
        let kind = if run.spec.mesh {
            format!("{} mesh", run.spec.encoding.name())
        } else {
            run.spec.encoding.name().to_owned()
        };
        println!(
            "  {:>6} {:>5} {:<12} {:>7} {:>10} {:>7.3} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>6.3} {:>6.1} {:>8.0}",
            run.spec.robots,
            run.spec.procs,
            kind,
            run.streaming,
            count(phase.ingested_per_s),
            100.0 * phase.ws.loss,
            ms(l.map(|l| l.p50)),
            ms(l.map(|l| l.p99)),
            ms(l.map(|l| l.max)),
            ms(base.map(|b| b.p50)),
            ms(base.map(|b| b.p99)),
            against.map_or_else(|| "–".to_owned(), |(ws, base)| ratio(ws.p99, base.p99)),
            phase.coordinator_core,
            run.rss_kib as f64 / 1024.0,
            phase.ws.bytes_per_s / 1e3
        );
    }

    let direct_json: Vec<&RunFigures> =
        results.iter().filter(|r| r.spec.encoding == Encoding::Json && !r.spec.mesh).collect();
    println!("\ntargets (the WebSocket client alone)");
    for (robots, target_ms) in P99_TARGETS_MS {
        let runs: Vec<&&RunFigures> =
            direct_json.iter().filter(|r| r.spec.robots == robots).collect();
        if runs.is_empty() {
            println!("  p99 ≤ {target_ms} ms at {robots} robots: not run (add it to SCALE_ROBOTS)");
        }
        for run in runs {
            let p99 = run.alone.ws.latency.map(|l| l.p99);
            println!(
                "  p99 ≤ {target_ms} ms at {robots} robots, {} sim process(es): {} ms, {}",
                run.spec.procs,
                ms(p99),
                verdict(p99.is_some_and(|p99| p99 <= target_ms) && run.streaming == robots)
            );
        }
    }
    let mut procs: Vec<usize> = direct_json.iter().map(|r| r.spec.procs).collect();
    procs.sort_unstable();
    procs.dedup();
    for procs in procs {
        let json: Vec<&&RunFigures> =
            direct_json.iter().filter(|r| r.spec.procs == procs).collect();
        let tried: Vec<String> = json.iter().map(|r| r.spec.robots.to_string()).collect();
        let largest = json
            .iter()
            .filter(|r| r.streaming == r.spec.robots)
            .filter(|r| r.alone.ws.latency.is_some_and(|l| l.p99 <= LATENCY_TARGET_MS))
            .map(|r| r.spec.robots)
            .max();
        let plural = if procs == 1 { "" } else { "es" };
        println!(
            "  largest N with WS p99 ≤ {LATENCY_TARGET_MS} ms, {procs} sim process{plural}: {} (tried {})",
            largest.map_or_else(|| "none".to_owned(), |n| n.to_string()),
            tried.join(", ")
        );
    }
    let at_target: Vec<&&RunFigures> =
        direct_json.iter().filter(|r| r.spec.robots == TARGET_ROBOTS).collect();
    if at_target.is_empty() {
        println!("  {TARGET_ROBOTS} robots: not run (add it to SCALE_ROBOTS)");
    }
    for run in at_target {
        let rss_mb = run.rss_kib as f64 / 1024.0;
        println!(
            "  {TARGET_ROBOTS} robots, {} sim process(es): coordinator CPU {:.3} core (≤ {CPU_TARGET_CORE}: {}), \
             RSS {rss_mb:.1} MiB (≤ {RSS_TARGET_MB} MB: {})",
            run.spec.procs,
            run.alone.coordinator_core,
            verdict(run.alone.coordinator_core <= CPU_TARGET_CORE),
            verdict(rss_mb <= RSS_TARGET_MB)
        );
    }

    let meshes: Vec<&RunFigures> = results.iter().filter(|r| r.spec.mesh).collect();
    if !meshes.is_empty() {
        println!(
            "\nthe extra hop (sims → router A → router B → coordinator, against the coordinator as the sims' router)"
        );
    }
    for mesh in meshes {
        let direct = results.iter().find(|r| r.spec == RunSpec { mesh: false, ..mesh.spec });
        let (Some(direct), Some(hop), Some(base)) =
            (direct, mesh.alone.ws.latency, direct.and_then(|d| d.alone.ws.latency))
        else {
            println!("  N={}: no direct run or no latency to compare", mesh.spec.robots);
            continue;
        };
        println!(
            "  N={}: WS p50 {:.2} → {:.2} ms ({:+.2}), p99 {:.2} → {:.2} ms ({:+.2}); coordinator \
             {:.3} → {:.3} core, routers {:.3} core",
            mesh.spec.robots,
            base.p50,
            hop.p50,
            hop.p50 - base.p50,
            base.p99,
            hop.p99,
            hop.p99 - base.p99,
            direct.alone.coordinator_core,
            mesh.alone.coordinator_core,
            mesh.alone.routers_core
        );
    }

    let encodings: Vec<&RunFigures> = results
        .iter()
        .filter(|r| r.spec.robots == settings.encoding_robots && r.spec.procs == 1 && !r.spec.mesh)
        .filter(|r| settings.encodings.contains(&r.spec.encoding))
        .collect();
    if encodings.iter().any(|r| r.spec.encoding != Encoding::Json) {
        println!("\nencodings at N={}, one sim process", settings.encoding_robots);
        let json_bytes = encodings
            .iter()
            .find(|r| r.spec.encoding == Encoding::Json)
            .map(|r| r.alone.ws.bytes_per_s);
        for run in encodings {
            let l = run.alone.ws.latency;
            let size = match json_bytes {
                Some(json) if json > 0.0 && run.encoding_supported() => {
                    format!(", {:.2} of JSON's bytes", run.alone.ws.bytes_per_s / json)
                }
                _ => String::new(),
            };
            println!(
                "  {:<8} {}: {:.0} kB/s{size}, coordinator CPU {:.3} core, WS p50 {} p99 {} ms",
                run.spec.encoding.name(),
                run.encoding_seen(),
                run.alone.ws.bytes_per_s / 1e3,
                run.alone.coordinator_core,
                ms(l.map(|l| l.p50)),
                ms(l.map(|l| l.p99)),
            );
        }
    }
}
