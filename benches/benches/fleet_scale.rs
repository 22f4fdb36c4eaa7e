//! The scale benchmark (issue 15): how the coordinator streams a large fleet to a WebSocket
//! client, on real `fleet` processes over real zenoh and HTTP on loopback.
//!
//! For every fleet size N (`SCALE_ROBOTS`, default 100, 1000, 2000) and every number of
//! simulator processes (`SCALE_PROCS`, default 1 and 4; the robots `r0…r{N-1}` split evenly
//! with `--ids`), the bench starts `fleet coordinator` as the zenoh router (router mode,
//! listening on a free loopback port) and the `fleet sim` processes as its clients, waits until
//! every robot streams, warms up (`SCALE_WARMUP_S`, default 3 s) and measures one window
//! (`SCALE_SECONDS`, default 10 s):
//!
//! - **ingest:** poses per second the coordinator took in (`fleet_poses_ingested_total`,
//!   delta over the window; 40 Hz × N expected);
//! - **the WebSocket:** one client on `/api/ws` records, per pose of every `poses` batch, the
//!   latency `receive wall time − stamp_ms` (same host, so the clocks agree; `stamp_ms` is
//!   whole ms, truncated, so every latency reads 0..1 ms high, 0.5 ms on average), and seq
//!   gaps per robot (loss = missing seqs / expected seqs). A batch keeps one pose per robot,
//!   so two poses of a robot inside one coordinator loop count as one missing;
//! - **the baseline:** a raw zenoh subscriber (a client of the same router) on
//!   `fleet/v1/robots/*/pose` measuring the same latency and loss, and the ratio of the
//!   WebSocket's figures to it (`SCALE_BASELINE=off` leaves it out: the coordinator routes
//!   every pose to it too, which its CPU figure then includes);
//! - **the coordinator process:** CPU as a fraction of one core (`utime + stime` of
//!   `/proc/PID/stat` over the window), RSS (`VmRSS`), WebSocket bytes per second;
//! - **the latency breakdown**, when the coordinator exports the histogram
//!   `fleet_stream_stage_seconds{stage="queue"|"batch"|"encode"|"send"}`: p50, p99 and mean
//!   per stage over the window, and the zenoh transport's share as the WebSocket's p50 minus
//!   the sum of the stages' p50s (approximate: medians do not add up exactly).
//!
//! Then one run per WebSocket encoding (`SCALE_ENCODINGS`, default json, cbor, msgpack, at
//! `SCALE_ENCODING_ROBOTS`, default 1000 robots, one sim process): `?encoding=cbor|msgpack`
//! asks for binary frames. A coordinator that does not know the parameter sends JSON text
//! frames anyway, and the bench says "not supported".
//!
//! At the end: the largest N whose WebSocket p99 is ≤ 25 ms, and whether 1,000 robots keep
//! the coordinator ≤ 0.35 core and ≤ 64 MB RSS.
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
/// Target: publish → WebSocket p99, ms.
const LATENCY_TARGET_MS: f64 = 25.0;
/// The fleet size of the CPU and memory targets.
const TARGET_ROBOTS: usize = 1000;
/// Target: coordinator CPU at [`TARGET_ROBOTS`], fraction of one core.
const CPU_TARGET_CORE: f64 = 0.35;
/// Target: coordinator RSS at [`TARGET_ROBOTS`], MB (MiB, as the other benches count).
const RSS_TARGET_MB: f64 = 64.0;
/// The coordinator's latency breakdown histogram and its stages, in stream order.
const STAGE_METRIC: &str = "fleet_stream_stage_seconds";
const STAGES: [&str; 4] = ["queue", "batch", "encode", "send"];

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
        let baseline = !matches!(
            std::env::var("SCALE_BASELINE").as_deref().map(str::trim),
            Ok("0" | "off" | "false" | "no")
        );
        Ok(Settings {
            robots,
            procs,
            window: Duration::from_secs_f64(env_f64("SCALE_SECONDS", 10.0)?.clamp(1.0, 600.0)),
            warmup: Duration::from_secs_f64(env_f64("SCALE_WARMUP_S", 3.0)?.clamp(0.0, 120.0)),
            encodings,
            encoding_robots: env_f64("SCALE_ENCODING_ROBOTS", TARGET_ROBOTS as f64)? as usize,
            baseline,
        })
    }

    /// The runs: every size × process count in JSON, then one run per other encoding (with
    /// the JSON run of the same size beside it, added when the sizes did not include it).
    fn runs(&self) -> Vec<RunSpec> {
        let mut runs = Vec::new();
        for &robots in &self.robots {
            for &procs in &self.procs {
                runs.push(RunSpec { robots, procs: procs.min(robots), encoding: Encoding::Json });
            }
        }
        let others: Vec<Encoding> =
            self.encodings.iter().copied().filter(|e| *e != Encoding::Json).collect();
        if !others.is_empty() {
            let json = RunSpec { robots: self.encoding_robots, procs: 1, encoding: Encoding::Json };
            if !runs.contains(&json) {
                runs.push(json);
            }
            for encoding in others {
                runs.push(RunSpec { encoding, ..json });
            }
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
}

impl std::fmt::Display for RunSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let plural = if self.procs == 1 { "" } else { "es" };
        write!(f, "N={}, {} sim process{plural}, {}", self.robots, self.procs, self.encoding.name())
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

/// Everything one run measured.
struct RunFigures {
    spec: RunSpec,
    startup_s: f64,
    seconds: f64,
    ingested_per_s: Option<f64>,
    ingress_dropped: Option<f64>,
    coordinator_lagged_frames: Option<f64>,
    ws: StreamFigures,
    /// The first data frame was binary.
    ws_binary: Option<bool>,
    ws_structure: Vec<(String, Result<(), String>)>,
    ws_first_error: Option<String>,
    baseline: Option<StreamFigures>,
    coordinator_core: f64,
    rss_kib: u64,
    peak_kib: u64,
    sims_core: f64,
    bench_core: f64,
    stages: Option<Vec<Stage>>,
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
    for (index, process) in processes.iter_mut().enumerate() {
        if let Some(status) = process.try_wait()? {
            let name =
                if index == 0 { "the coordinator".to_owned() } else { format!("sim {index}") };
            anyhow::bail!("{name} exited early with {status} (its stderr is above)");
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

async fn run_one(spec: RunSpec, settings: &Settings) -> anyhow::Result<RunFigures> {
    let started = Instant::now();
    let http = free_http_addr()?;
    let endpoint = transport::free_loopback_endpoint()?;
    let footprint_m = proto::RobotConfig::default().footprint_radius_m;
    // The start grid's field, rounded up to the mm (at least the VEX field); every sim
    // process gets the same field, each its own world.
    let field_m = (sim_agent::start::fitting_field_m(spec.robots, footprint_m) * 1e3).ceil() / 1e3;
    let field = format!("{}", field_m.max(sim_agent::fleet::VEX_FIELD_M));
    let http_arg = http.to_string();
    let coordinator = FleetProcess::spawn(
        "coordinator",
        &[
            "coordinator",
            "--http",
            &http_arg,
            "--mode",
            "router",
            "--listen",
            &endpoint,
            "--field-width-m",
            &field,
            "--field-height-m",
            &field,
        ],
    )?;
    let coordinator_pid = coordinator.pid();
    let mut processes = vec![coordinator];
    let api = Api::new(http, None);
    wait_for("the coordinator's HTTP API", Duration::from_secs(20), &mut processes, async || {
        api.metrics_text().await.ok()
    })
    .await?;

    let baseline = Shared::default();
    let baseline_session = if settings.baseline {
        let session = SessionOptions::client(endpoint.clone())
            .open()
            .await
            .context("opening the baseline's zenoh session")?;
        let sink = baseline.clone();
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
        Some((session, subscriber))
    } else {
        None
    };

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

    for (first, ids) in id_chunks(spec.robots, spec.procs) {
        let ids = ids.join(",");
        let seed = first.to_string();
        let name = format!("sim {}", processes.len());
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
                &endpoint,
            ],
        )?;
        processes.push(sim);
    }
    let sim_pids: Vec<u32> = processes[1..].iter().map(FleetProcess::pid).collect();

    let ready_timeout = Duration::from_secs(30) + Duration::from_millis(30) * spec.robots as u32;
    let what = format!("poses of all {} robots on the WebSocket and the baseline", spec.robots);
    wait_for(&what, ready_timeout, &mut processes, async || {
        let ws_seen = lock(&ws).last_seq.len();
        let baseline_seen =
            if settings.baseline { lock(&baseline).last_seq.len() } else { spec.robots };
        (ws_seen >= spec.robots && baseline_seen >= spec.robots).then_some(())
    })
    .await
    .with_context(|| {
        let ws = lock(&ws);
        format!(
            "the WebSocket saw {} robots ({}), the baseline {}",
            ws.last_seq.len(),
            ws.closed.as_deref().unwrap_or("open"),
            lock(&baseline).last_seq.len()
        )
    })?;
    let startup_s = started.elapsed().as_secs_f64();
    tokio::time::sleep(settings.warmup).await;
    ensure_running(&mut processes)?;

    // The window.
    let before = scrape(&api).await?;
    let bench_pid = std::process::id();
    let cpu_before =
        (procfs::cpu_ticks(coordinator_pid)?, cpu_ticks(&sim_pids)?, procfs::cpu_ticks(bench_pid)?);
    start_window(&ws);
    start_window(&baseline);
    let window_started = Instant::now();
    tokio::time::sleep(settings.window).await;
    let ws_window = end_window(&ws);
    let baseline_window = end_window(&baseline);
    let cpu_after =
        (procfs::cpu_ticks(coordinator_pid)?, cpu_ticks(&sim_pids)?, procfs::cpu_ticks(bench_pid)?);
    let seconds = window_started.elapsed().as_secs_f64();
    let after = scrape(&api).await?;
    let (rss_kib, peak_kib) = procfs::memory_kib(coordinator_pid)?;
    ensure_running(&mut processes)?;

    let ticks_per_s = procfs::clock_ticks_per_s();
    let core =
        |before: u64, after: u64| after.saturating_sub(before) as f64 / ticks_per_s / seconds;
    let delta = |name: &str| {
        Some(prometheus::value(&after, name, &[])? - prometheus::value(&before, name, &[])?)
    };
    let (ws_binary, ws_structure, ws_first_error) = {
        let ws = lock(&ws);
        (ws.binary_frames, ws.structure.clone(), ws.first_error.clone())
    };
    let figures = RunFigures {
        spec,
        startup_s,
        seconds,
        ingested_per_s: delta("fleet_poses_ingested_total").map(|n| n / seconds),
        ingress_dropped: delta("fleet_ingress_dropped_total"),
        coordinator_lagged_frames: delta("fleet_ws_lagged_frames_total"),
        ws: StreamFigures::from_window(ws_window, seconds),
        ws_binary,
        ws_structure,
        ws_first_error,
        baseline: settings.baseline.then(|| StreamFigures::from_window(baseline_window, seconds)),
        coordinator_core: core(cpu_before.0, cpu_after.0),
        rss_kib,
        peak_kib,
        sims_core: core(cpu_before.1, cpu_after.1),
        bench_core: core(cpu_before.2, cpu_after.2),
        stages: stage_breakdown(&before, &after),
    };
    // Sims first (the coordinator would see them go offline otherwise, no matter: all are
    // killed), then the coordinator; the baseline session closes before its router goes.
    while processes.len() > 1 {
        if let Some(sim) = processes.pop() {
            sim.kill()?;
        }
    }
    if let Some((session, subscriber)) = baseline_session {
        drop(subscriber);
        let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
    }
    drop(processes);
    Ok(figures)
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

fn print_run(run: &RunFigures) {
    let spec = run.spec;
    let expected = LOOP_HZ * spec.robots as f64;
    println!(
        "\n{spec}: all robots streaming {:.1} s after start; window {:.1} s",
        run.startup_s, run.seconds
    );
    println!(
        "  poses ingested   {} /s (fleet_poses_ingested_total; {LOOP_HZ:.0} Hz × {} = {expected:.0} /s \
         published); inbox drops {}",
        run.ingested_per_s.map_or_else(|| "?".to_owned(), |v| format!("{v:.0}")),
        spec.robots,
        run.ingress_dropped.map_or_else(|| "?".to_owned(), |v| format!("{v:.0}"))
    );
    println!("  WebSocket        {}: {}", run.encoding_seen(), stream_line(&run.ws));
    println!("    publish→WS     {}", latency_line(run.ws.latency));
    if run.ws.lagged_events > 0 || run.coordinator_lagged_frames.is_some_and(|n| n > 0.0) {
        println!(
            "    lagged         {} lagged events ({} frames skipped) seen; the coordinator counted {} skipped frames",
            run.ws.lagged_events,
            run.ws.lagged_missed,
            run.coordinator_lagged_frames.unwrap_or(0.0)
        );
    }
    for (kind, check) in &run.ws_structure {
        if let Err(error) = check {
            println!("    first `{kind}` frame is not a proto::FleetEvent: {error}");
        }
    }
    if let Some(error) = &run.ws_first_error {
        println!("    first undecodable frame: {error}");
    }
    match &run.baseline {
        Some(baseline) => {
            println!("  baseline (zenoh) {}", stream_line(baseline));
            println!("    publish→sub    {}", latency_line(baseline.latency));
            if let (Some(ws), Some(base)) = (run.ws.latency, baseline.latency) {
                println!(
                    "    WS / baseline  p50 {}, p99 {}, max {}",
                    ratio(ws.p50, base.p50),
                    ratio(ws.p99, base.p99),
                    ratio(ws.max, base.max)
                );
            }
        }
        None => println!("  baseline (zenoh) off"),
    }
    println!(
        "  coordinator      CPU {:.3} core (utime+stime over the window), RSS {:.1} MiB (peak {:.1} MiB)",
        run.coordinator_core,
        run.rss_kib as f64 / 1024.0,
        run.peak_kib as f64 / 1024.0
    );
    println!(
        "  beside it        sims {:.3} core, this bench (WS client + baseline) {:.3} core",
        run.sims_core, run.bench_core
    );
    println!(
        "  WS bytes         {:.0} kB/s ({}), {:.1} frames/s, {:.1} kB per frame",
        run.ws.bytes_per_s / 1e3,
        spec.encoding.name(),
        run.ws.frames_per_s,
        if run.ws.frames_per_s > 0.0 {
            run.ws.bytes_per_s / run.ws.frames_per_s / 1e3
        } else {
            0.0
        }
    );
    match &run.stages {
        None => println!("  breakdown        no breakdown (no {STAGE_METRIC} on /metrics)"),
        Some(stages) => {
            println!(
                "  breakdown        {STAGE_METRIC}, over the window (ms; from histogram buckets):"
            );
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
            if let Some(ws) = run.ws.latency {
                println!(
                    "    zenoh transport ≈ {:.2} ms (WS p50 {:.2} − stage p50s {:.2}; approximate: \
                     medians do not add, and stamp_ms reads +0..1 ms high)",
                    ws.p50 - sum_p50,
                    ws.p50,
                    sum_p50
                );
            }
        }
    }
}

fn verdict(met: bool) -> &'static str {
    if met { "met" } else { "NOT met" }
}

fn print_summary(results: &[RunFigures], settings: &Settings) {
    if results.is_empty() {
        return;
    }
    println!("\nsummary (latency publish→WebSocket, ms; CPU in cores; RSS MiB)");
    println!(
        "  {:>6} {:>5} {:<8} {:>10} {:>7} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>6} {:>6} {:>8}",
        "robots",
        "procs",
        "encoding",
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
        let l = run.ws.latency;
        let base = run.baseline.and_then(|b| b.latency);
        println!(
            "  {:>6} {:>5} {:<8} {:>10} {:>7.3} {:>7} {:>7} {:>7} {:>8} {:>8} {:>8} {:>6.3} {:>6.1} {:>8.0}",
            run.spec.robots,
            run.spec.procs,
            run.spec.encoding.name(),
            run.ingested_per_s.map_or_else(|| "?".to_owned(), |v| format!("{v:.0}")),
            100.0 * run.ws.loss,
            ms(l.map(|l| l.p50)),
            ms(l.map(|l| l.p99)),
            ms(l.map(|l| l.max)),
            ms(base.map(|b| b.p50)),
            ms(base.map(|b| b.p99)),
            match (l, base) {
                (Some(l), Some(b)) => ratio(l.p99, b.p99),
                _ => "–".to_owned(),
            },
            run.coordinator_core,
            run.rss_kib as f64 / 1024.0,
            run.ws.bytes_per_s / 1e3
        );
    }

    println!("\ntargets");
    let mut procs: Vec<usize> = results.iter().map(|r| r.spec.procs).collect();
    procs.sort_unstable();
    procs.dedup();
    for procs in procs {
        let json: Vec<&RunFigures> = results
            .iter()
            .filter(|r| r.spec.procs == procs && r.spec.encoding == Encoding::Json)
            .collect();
        if json.is_empty() {
            continue;
        }
        let tried: Vec<String> = json.iter().map(|r| r.spec.robots.to_string()).collect();
        let largest = json
            .iter()
            .filter(|r| r.ws.latency.is_some_and(|l| l.p99 <= LATENCY_TARGET_MS))
            .map(|r| r.spec.robots)
            .max();
        let plural = if procs == 1 { "" } else { "es" };
        println!(
            "  largest N with WS p99 ≤ {LATENCY_TARGET_MS} ms, {procs} sim process{plural}: {} (tried {})",
            largest.map_or_else(|| "none".to_owned(), |n| n.to_string()),
            tried.join(", ")
        );
    }
    let at_target: Vec<&RunFigures> = results
        .iter()
        .filter(|r| r.spec.robots == TARGET_ROBOTS && r.spec.encoding == Encoding::Json)
        .collect();
    if at_target.is_empty() {
        println!("  {TARGET_ROBOTS} robots: not run (add it to SCALE_ROBOTS)");
    }
    for run in at_target {
        let rss_mb = run.rss_kib as f64 / 1024.0;
        println!(
            "  {TARGET_ROBOTS} robots, {} sim process(es): coordinator CPU {:.3} core (≤ {CPU_TARGET_CORE}: {}), \
             RSS {rss_mb:.1} MiB (≤ {RSS_TARGET_MB} MB: {})",
            run.spec.procs,
            run.coordinator_core,
            verdict(run.coordinator_core <= CPU_TARGET_CORE),
            verdict(rss_mb <= RSS_TARGET_MB)
        );
    }
    if settings.baseline {
        println!(
            "  (the coordinator's CPU includes routing every pose to the baseline subscriber; \
             SCALE_BASELINE=off leaves it out)"
        );
    }

    let encodings: Vec<&RunFigures> = results
        .iter()
        .filter(|r| r.spec.robots == settings.encoding_robots && r.spec.procs == 1)
        .filter(|r| settings.encodings.contains(&r.spec.encoding))
        .collect();
    if encodings.iter().any(|r| r.spec.encoding != Encoding::Json) {
        println!("\nencodings at N={}, one sim process", settings.encoding_robots);
        let json_bytes =
            encodings.iter().find(|r| r.spec.encoding == Encoding::Json).map(|r| r.ws.bytes_per_s);
        for run in encodings {
            let l = run.ws.latency;
            let size = match json_bytes {
                Some(json) if json > 0.0 && run.encoding_supported() => {
                    format!(", {:.2} of JSON's bytes", run.ws.bytes_per_s / json)
                }
                _ => String::new(),
            };
            println!(
                "  {:<8} {}: {:.0} kB/s{size}, coordinator CPU {:.3} core, WS p50 {} p99 {} ms",
                run.spec.encoding.name(),
                run.encoding_seen(),
                run.ws.bytes_per_s / 1e3,
                run.coordinator_core,
                ms(l.map(|l| l.p50)),
                ms(l.map(|l| l.p99)),
            );
        }
    }
}
