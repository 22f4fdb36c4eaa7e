//! Recording: [`run`]`(config, session, shutdown)` subscribes to the fleet's keys and writes
//! them, with the Foxglove channels derived from them, into an MCAP file.
//!
//! Zenoh callbacks only stamp the receipt time, copy the sample and `try_send` it into a
//! bounded channel ([`RecordConfig::queue_capacity`]); a full channel drops the sample and
//! counts it ([`RecordReport::dropped`]). One thread of its own (`recorder`) decodes, derives,
//! compresses and writes, so recording never delays the zenoh threads the fleet shares, and
//! closes a chunk every [`RecordConfig::flush_interval`]. When `shutdown` is cancelled (or
//! the duration is up) the subscribers go first, the queue is drained, and the file is
//! finished with its summary.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use proto::{
    ApiExchange, ContactEvent, EstopCommand, FleetEvent, Pose, RobotStatus, RobotTopic, Ticks,
    VelocityGoal, parse_robot_key, robot_wildcard,
};
use serde::de::DeserializeOwned;
use site::Site;
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::sample::SampleKind;

use crate::channels::{self, API_TOPIC, ChannelSpec, EVENTS_TOPIC, Presence};
use crate::file::{FileError, McapSink, SinkStats};
use crate::foxglove::{Derived, Deriver};
use crate::schemas::SchemaId;

/// The key expression recorded by default: everything of the fleet.
pub const DEFAULT_KEYS: &str = "fleet/v1/**";

/// Messages queued between the zenoh callbacks and the writer, by default (≈ 10 s of a
/// 16-robot fleet with truth and ticks).
pub const DEFAULT_QUEUE_CAPACITY: usize = 32_768;

/// What to record and where.
#[derive(Debug)]
pub struct RecordConfig {
    /// The MCAP file to write (created or truncated).
    pub out: PathBuf,
    /// Key expressions to subscribe to; [`DEFAULT_KEYS`] by default.
    pub keys: Vec<String>,
    /// Stop by itself after this long; `None` runs until `shutdown`.
    pub duration: Option<Duration>,
    /// Capacity of the queue between the callbacks and the writer.
    pub queue_capacity: usize,
    /// How often the chunk being built is closed and handed to the OS (what a killed recorder
    /// can lose at most).
    pub flush_interval: Duration,
    /// The site, written once at the start as Foxglove's scene and grid
    /// ([`crate::foxglove::site_messages`]).
    pub site: Arc<Site>,
    /// The coordinator's API exchanges, when recording inside the coordinator.
    pub api: Option<tokio::sync::mpsc::Receiver<ApiExchange>>,
    /// The coordinator's event stream (serialized [`FleetEvent`]s), when recording inside the
    /// coordinator: its goal events are kept on [`EVENTS_TOPIC`].
    pub events: Option<tokio::sync::broadcast::Receiver<Arc<str>>>,
}

impl RecordConfig {
    /// Records [`DEFAULT_KEYS`] into `out` until shutdown, on the VEX field
    /// ([`Site::vex_field`]).
    pub fn new(out: impl Into<PathBuf>) -> Self {
        Self {
            out: out.into(),
            keys: vec![DEFAULT_KEYS.to_owned()],
            duration: None,
            queue_capacity: DEFAULT_QUEUE_CAPACITY,
            flush_interval: Duration::from_secs(1),
            site: Arc::new(Site::vex_field()),
            api: None,
            events: None,
        }
    }
}

/// Why recording could not start. Each message says its cause, which is not also returned
/// as `source()` (a chain would say it twice).
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The output file could not be created.
    #[error("cannot record: {0}")]
    File(FileError),
    /// A zenoh declaration failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The writer thread could not be started or died.
    #[error("recorder thread: {0}")]
    Thread(String),
}

impl From<FileError> for RecordError {
    fn from(error: FileError) -> Self {
        RecordError::File(error)
    }
}

/// What a finished recording holds, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RecordReport {
    /// Messages received from zenoh and the coordinator.
    pub received: u64,
    /// Messages dropped because the queue was full.
    pub dropped: u64,
    /// Fleet messages that did not decode (kept as received, but nothing derived from them).
    pub undecodable: u64,
    /// What the file got (every message written, derived ones included).
    pub file: SinkStats,
}

/// Something to record, with its receipt time (ns since the Unix epoch).
enum Input {
    Sample { key: String, encoding: String, payload: Vec<u8>, log_time_ns: u64 },
    Presence { key: String, alive: bool, log_time_ns: u64 },
    Api { exchange: ApiExchange, log_time_ns: u64 },
    Event { frame: Arc<str>, log_time_ns: u64 },
}

/// The callbacks' side of the queue: never blocks, counts what it drops.
#[derive(Clone)]
struct Queue {
    sender: SyncSender<Input>,
    received: Arc<AtomicU64>,
    dropped: Arc<AtomicU64>,
}

impl Queue {
    fn offer(&self, input: Input) {
        self.received.fetch_add(1, Ordering::Relaxed);
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
            self.sender.try_send(input)
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Receipt time: the recorder's wall clock in ns since the Unix epoch.
pub fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Records until `shutdown` is cancelled or `config.duration` has passed, then finishes the
/// file. The caller owns (and closes) `session`. Errors only when the file cannot be created
/// or zenoh refuses a subscription; a write error during the recording is logged once and
/// counted in the report, and the recording goes on counting what it loses.
pub async fn run(
    config: RecordConfig,
    session: Session,
    shutdown: CancellationToken,
) -> Result<RecordReport, RecordError> {
    let RecordConfig { out, keys, duration, queue_capacity, flush_interval, site, api, events } =
        config;
    let sink = McapSink::create(&out)?;
    let (sender, receiver) = std::sync::mpsc::sync_channel(queue_capacity.max(1));
    let queue = Queue { sender, received: Arc::default(), dropped: Arc::default() };
    let (stop, done_rx) = crate::spawn_worker("recorder", move |stop| {
        write_loop(sink, receiver, &site, flush_interval, stop)
    })
    .map_err(|error| RecordError::Thread(error.to_string()))?;

    let zenoh_error = |error: zenoh::Error| RecordError::Zenoh(error.to_string());
    let mut subscribers = Vec::new();
    for key in &keys {
        let queue = queue.clone();
        let subscriber = session
            .declare_subscriber(key.as_str())
            .callback(move |sample| {
                let log_time_ns = now_ns();
                queue.offer(Input::Sample {
                    key: sample.key_expr().as_str().to_owned(),
                    encoding: sample.encoding().to_string(),
                    payload: sample.payload().to_bytes().into_owned(),
                    log_time_ns,
                });
            })
            .await
            .map_err(zenoh_error)?;
        subscribers.push(subscriber);
    }
    let presence_queue = queue.clone();
    let presence = session
        .liveliness()
        .declare_subscriber(robot_wildcard(RobotTopic::Alive))
        .history(true)
        .callback(move |sample| {
            presence_queue.offer(Input::Presence {
                key: sample.key_expr().as_str().to_owned(),
                alive: sample.kind() == SampleKind::Put,
                log_time_ns: now_ns(),
            });
        })
        .await
        .map_err(zenoh_error)?;
    let forwarders = CancellationToken::new();
    if let Some(api) = api {
        tokio::spawn(forward_api(api, queue.clone(), forwarders.clone()));
    }
    if let Some(events) = events {
        tokio::spawn(forward_events(events, queue.clone(), forwarders.clone()));
    }
    tracing::info!(path = %out.display(), ?keys, "recording");

    let elapsed = async {
        match duration {
            Some(duration) => tokio::time::sleep(duration).await,
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = shutdown.cancelled() => {}
        _ = elapsed => {}
    }

    // Inputs first, then the writer drains what is queued and finishes the file.
    forwarders.cancel();
    for subscriber in subscribers {
        if let Err(error) = subscriber.undeclare().await {
            tracing::debug!(%error, "undeclaring a recorder subscriber");
        }
    }
    if let Err(error) = presence.undeclare().await {
        tracing::debug!(%error, "undeclaring the recorder's liveliness subscriber");
    }
    stop.store(true, Ordering::Release);
    let (undecodable, file) =
        done_rx.await.map_err(|_| RecordError::Thread("the writer thread panicked".into()))?;
    let report = RecordReport {
        received: queue.received.load(Ordering::Relaxed),
        dropped: queue.dropped.load(Ordering::Relaxed),
        undecodable,
        file,
    };
    tracing::info!(path = %out.display(), ?report, "recording finished");
    Ok(report)
}

async fn forward_api(
    mut api: tokio::sync::mpsc::Receiver<ApiExchange>,
    queue: Queue,
    stop: CancellationToken,
) {
    loop {
        tokio::select! {
            _ = stop.cancelled() => return,
            exchange = api.recv() => match exchange {
                Some(exchange) => queue.offer(Input::Api { exchange, log_time_ns: now_ns() }),
                None => return,
            },
        }
    }
}

async fn forward_events(
    mut events: tokio::sync::broadcast::Receiver<Arc<str>>,
    queue: Queue,
    stop: CancellationToken,
) {
    use tokio::sync::broadcast::error::RecvError;
    loop {
        tokio::select! {
            _ = stop.cancelled() => return,
            event = events.recv() => match event {
                Ok(frame) => {
                    if is_recorded_event(&frame) {
                        queue.offer(Input::Event { frame, log_time_ns: now_ns() });
                    }
                }
                Err(RecvError::Lagged(skipped)) => {
                    queue.dropped.fetch_add(skipped, Ordering::Relaxed);
                }
                Err(RecvError::Closed) => return,
            },
        }
    }
}

/// The coordinator's events that are not copies of zenoh samples (poses, statuses) or of the
/// whole fleet (snapshots): goal events, and whatever new kinds come later.
fn is_recorded_event(frame: &str) -> bool {
    #[derive(serde::Deserialize)]
    struct Tag<'a> {
        #[serde(rename = "type", borrow)]
        kind: &'a str,
    }
    match serde_json::from_str::<Tag<'_>>(frame) {
        Ok(tag) => !matches!(tag.kind, "poses" | "status" | "snapshot" | "robot_state"),
        Err(_) => false,
    }
}

/// The writer thread: writes the site first; then until `stop`, takes inputs, writes them and
/// what derives from them, and closes a chunk every `flush_interval`; then drains the queue
/// and finishes the file. Returns the undecodable count and the file's counters.
fn write_loop(
    mut sink: McapSink,
    inputs: Receiver<Input>,
    site: &Site,
    flush_interval: Duration,
    stop: &AtomicBool,
) -> (u64, SinkStats) {
    let mut writer = Writer { deriver: Deriver::new(), derived: Vec::new(), undecodable: 0 };
    let start_ns = now_ns();
    writer.derived.extend(crate::foxglove::site_messages(&site.view(), start_ns));
    writer.write_derived(&mut sink, start_ns);
    let mut next_flush = Instant::now() + flush_interval;
    let tick = flush_interval.min(Duration::from_millis(50));
    loop {
        match inputs.recv_timeout(tick) {
            Ok(input) => writer.write(&mut sink, input),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if Instant::now() >= next_flush {
            sink.flush();
            next_flush = Instant::now() + flush_interval;
        }
        if stop.load(Ordering::Acquire) {
            while let Ok(input) = inputs.try_recv() {
                writer.write(&mut sink, input);
            }
            break;
        }
    }
    (writer.undecodable, sink.finish())
}

/// The writer thread's state.
struct Writer {
    deriver: Deriver,
    derived: Vec<Derived>,
    undecodable: u64,
}

impl Writer {
    fn write(&mut self, sink: &mut McapSink, input: Input) {
        let log_time_ns = match &input {
            Input::Sample { log_time_ns, .. }
            | Input::Presence { log_time_ns, .. }
            | Input::Api { log_time_ns, .. }
            | Input::Event { log_time_ns, .. } => *log_time_ns,
        };
        match input {
            Input::Sample { key, encoding, payload, log_time_ns } => {
                let publish_time_ns = self.decode_and_derive(&key, &payload, log_time_ns);
                let spec = channels::sample_channel(&key, &encoding);
                sink.write(&key, &spec, log_time_ns, publish_time_ns, &payload);
            }
            Input::Presence { key, alive, log_time_ns } => {
                let Ok((robot_id, _)) = parse_robot_key(&key) else {
                    self.undecodable += 1;
                    return;
                };
                let Ok(payload) = serde_json::to_vec(&Presence { robot_id, alive }) else { return };
                let spec = ChannelSpec::json(SchemaId::Presence);
                sink.write(&key, &spec, log_time_ns, log_time_ns, &payload);
            }
            Input::Api { exchange, log_time_ns } => {
                let Ok(payload) = proto::encode(&exchange) else { return };
                let publish_time_ns = exchange.stamp_ms.saturating_mul(1_000_000);
                let spec = ChannelSpec::json(SchemaId::ApiExchange);
                sink.write(API_TOPIC, &spec, log_time_ns, publish_time_ns, &payload);
            }
            Input::Event { frame, log_time_ns } => {
                if let Ok(FleetEvent::Goal { goal }) = serde_json::from_str::<FleetEvent>(&frame) {
                    self.deriver.on_goal(&goal, log_time_ns, &mut self.derived);
                }
                let spec = ChannelSpec::json(SchemaId::FleetEvent);
                sink.write(EVENTS_TOPIC, &spec, log_time_ns, log_time_ns, frame.as_bytes());
            }
        }
        self.write_derived(sink, log_time_ns);
    }

    /// Writes the derived messages queued, stamped with their source's receipt time.
    fn write_derived(&mut self, sink: &mut McapSink, log_time_ns: u64) {
        for derived in self.derived.drain(..) {
            let spec = ChannelSpec::json(derived.schema);
            sink.write(&derived.topic, &spec, log_time_ns, log_time_ns, &derived.payload);
        }
    }

    /// Decodes a fleet sample (counting what does not decode), queues what derives from it,
    /// and returns its publish time: its own `stamp_ms` where it has one, else the receipt.
    fn decode_and_derive(&mut self, key: &str, payload: &[u8], log_time_ns: u64) -> u64 {
        let Some(schema) = channels::fleet_schema(key) else { return log_time_ns };
        let topic = parse_robot_key(key).ok().map(|(_, topic)| topic);
        let stamp_ms = match schema {
            SchemaId::Pose => self.decoded::<Pose>(payload).map(|pose| {
                match topic {
                    Some(RobotTopic::Truth) => {
                        self.deriver.on_truth(&pose, log_time_ns, &mut self.derived)
                    }
                    _ => self.deriver.on_pose(&pose, log_time_ns, &mut self.derived),
                }
                Some(pose.stamp_ms)
            }),
            SchemaId::RobotStatus => self.decoded::<RobotStatus>(payload).map(|status| {
                self.deriver.on_status(&status, log_time_ns, &mut self.derived);
                Some(status.stamp_ms)
            }),
            SchemaId::VelocityGoal => {
                self.decoded::<VelocityGoal>(payload).map(|goal| goal.stamp_ms)
            }
            SchemaId::ContactEvent => {
                self.decoded::<ContactEvent>(payload).map(|event| Some(event.stamp_ms))
            }
            SchemaId::Ticks => self.decoded::<Ticks>(payload).map(|ticks| Some(ticks.stamp_ms)),
            SchemaId::EstopCommand => self.decoded::<EstopCommand>(payload).map(|_| None),
            _ => None,
        };
        stamp_ms.flatten().map_or(log_time_ns, |ms| ms.saturating_mul(1_000_000))
    }

    fn decoded<T: DeserializeOwned + proto::Validate>(&mut self, payload: &[u8]) -> Option<T> {
        match proto::decode::<T>(payload) {
            Ok(value) => Some(value),
            Err(_) => {
                self.undecodable += 1;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use base64::Engine;
    use std::path::Path;

    /// The repository's example sites.
    fn example(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/sites").join(name)
    }

    /// A Nav2 map in `dir`: a 40 × 30 PGM at 5 cm, origin (−1, −2) m, free but for an occupied
    /// block and an unknown one near its top-left corner.
    fn nav2_map(dir: &Path) -> PathBuf {
        let (width, height) = (40, 30);
        let mut pgm = format!("P5\n{width} {height}\n255\n").into_bytes();
        for row in 0..height {
            for col in 0..width {
                pgm.push(match (col, row) {
                    (2..=9, 2..=5) => 0,      // occupied
                    (20..=24, 3..=12) => 205, // unknown
                    _ => 254,                 // free
                });
            }
        }
        std::fs::write(dir.join("map.pgm"), pgm).expect("the map image");
        let yaml = "image: map.pgm\nresolution: 0.05\norigin: [-1.0, -2.0, 0.0]\n\
                    occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n";
        std::fs::write(dir.join("map.yaml"), yaml).expect("the map YAML");
        dir.join("map.yaml")
    }

    /// A recording of `site` with nothing else in it: what its messages are, by topic, with
    /// their schema names and JSON.
    fn record_site(path: &Path, site: &Site) -> Vec<(String, String, serde_json::Value)> {
        let sink = McapSink::create(path).expect("the file");
        let (sender, receiver) = std::sync::mpsc::sync_channel(1);
        drop(sender);
        let stats =
            write_loop(sink, receiver, site, Duration::from_secs(1), &AtomicBool::new(true)).1;
        assert_eq!(stats.write_errors, 0, "{stats:?}");
        let mut messages = Vec::new();
        let end = crate::file::read_messages(path, |message| {
            let json = serde_json::from_slice(&message.data).expect("JSON");
            messages.push((message.topic, message.schema_name, json));
            true
        });
        assert_eq!(end.ok(), Some(crate::file::ReadEnd::Complete));
        messages
    }

    /// A recording of the warehouse starts with its scene: the wall, every obstacle by name
    /// (filled and outlined), both keepout zones and the speed zone; no grid, no map frame.
    #[test]
    fn a_recording_of_the_warehouse_carries_every_obstacle_and_zone() {
        let dir = tempfile::tempdir().expect("temp dir");
        let warehouse = site::load(&example("warehouse.yaml")).expect("the warehouse");
        let messages = record_site(&dir.path().join("warehouse.mcap"), &warehouse);
        let topics: Vec<&str> = messages.iter().map(|(topic, _, _)| topic.as_str()).collect();
        assert_eq!(topics, [channels::SITE_TOPIC]);
        let (_, schema, scene) = &messages[0];
        assert_eq!(schema, "foxglove.SceneUpdate");
        let entities = scene["entities"].as_array().cloned().unwrap_or_default();
        let entity = |id: String| entities.iter().find(|e| e["id"] == id.as_str()).cloned();
        assert!(entity("wall".into()).is_some(), "the wall");
        assert_eq!(warehouse.obstacles().len(), 14);
        for obstacle in warehouse.obstacles() {
            let id = format!("obstacle/{}", obstacle.name);
            let drawn = entity(id.clone()).unwrap_or_else(|| panic!("no {id}"));
            assert_eq!(drawn["metadata"][1]["value"], obstacle.name.as_str());
            assert!(!drawn["triangles"][0]["indices"].as_array().is_none_or(Vec::is_empty));
            let outline = drawn["lines"][0]["points"].as_array().map(Vec::len);
            assert_eq!(outline, Some(obstacle.polygon.vertices().len()), "{id}");
        }
        for zone in ["keepout/charging-bay", "keepout/office", "speed_zone/aisle-A1"] {
            assert!(entity(zone.into()).is_some(), "{zone}");
        }
        assert_eq!(entities.len(), 1 + 14 + 2 + 1);
    }

    /// A recording of a Nav2 map site carries its grid as a `foxglove.Grid` whose decoded
    /// cells are the site's, and the map → floor transform of the map's origin.
    #[test]
    fn a_recording_of_a_nav2_map_carries_its_grid() {
        let dir = tempfile::tempdir().expect("temp dir");
        let map = site::load(&nav2_map(dir.path())).expect("the map");
        let expected = map.view().grid.and_then(|grid| grid.cells()).expect("a grid");
        assert!(expected.contains(&100) && expected.contains(&-1) && expected.contains(&0));
        let messages = record_site(&dir.path().join("map.mcap"), &map);
        let topics: Vec<&str> = messages.iter().map(|(topic, _, _)| topic.as_str()).collect();
        assert_eq!(topics, [channels::SITE_TOPIC, channels::MAP_TOPIC, channels::TF_TOPIC]);
        let (_, schema, grid) = &messages[1];
        assert_eq!(schema, "foxglove.Grid");
        assert_eq!(
            (grid["column_count"].as_u64(), grid["frame_id"].as_str()),
            (Some(40), Some("floor"))
        );
        assert_eq!(grid["cell_size"]["x"], 0.05);
        let stride = grid["cell_stride"].as_u64().unwrap_or(0) as usize;
        let data = base64::engine::general_purpose::STANDARD
            .decode(grid["data"].as_str().unwrap_or_default())
            .expect("base64");
        let cells: Vec<i8> = data.chunks(stride).map(|cell| cell[0] as i8).collect();
        assert_eq!(cells, expected);
        let (_, _, tf) = &messages[2];
        assert_eq!(tf["child_frame_id"], "floor");
        assert_eq!(
            (tf["translation"]["x"].as_f64(), tf["translation"]["y"].as_f64()),
            (Some(-1.0), Some(-2.0))
        );
    }

    /// A recording error says its cause once: no `source()` in the chain is already in the
    /// message above it. Fails for a message that says its source and also returns it
    /// (`fleet record` into a missing directory said the reason three times).
    #[test]
    fn a_recording_error_says_its_cause_once() {
        let missing = std::path::Path::new("/nonexistent-fleet-dir/out.mcap");
        let error = RecordError::from(McapSink::create(missing).err().expect("no such directory"));
        assert_eq!(
            error.to_string(),
            "cannot record: /nonexistent-fleet-dir/out.mcap: No such file or directory (os error 2)"
        );
        let mut outer: &dyn std::error::Error = &error;
        while let Some(cause) = outer.source() {
            assert!(!outer.to_string().contains(&cause.to_string()), "{outer} repeats {cause}");
            outer = cause;
        }
    }
}
