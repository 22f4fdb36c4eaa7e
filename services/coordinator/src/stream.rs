//! The live stream's frames and each WebSocket client's subscription.
//!
//! The event loop broadcasts every [`FleetEvent`] once, as a [`Frame`]. A frame is encoded
//! at most once per encoding (JSON, CBOR, MessagePack), by whichever client needs it first,
//! and the others send the same bytes. A client with a narrower [`StreamSubscription`] runs
//! its frames through its own [`StreamFilter`]: what passes whole is sent as the shared
//! bytes; a pose batch it thins out becomes a smaller event of its own, encoded for it.
//!
//! The filter is plain state with no clock and no I/O: the client task calls
//! [`StreamFilter::take_held`] on its own timer, every `1 / rate_hz`.

use std::collections::BTreeMap;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use axum::extract::ws::Message;
use glob::Pattern;
use proto::{FleetEvent, FleetSnapshot, Pose, RobotId, StreamEncoding, StreamSubscription};

use crate::metrics::{Metrics, Stage};

/// One broadcast event, with its encodings made on first use.
#[derive(Debug)]
pub struct Frame {
    event: FleetEvent,
    /// When the loop broadcast it (the start of the [`Stage::Send`] stage).
    pub broadcast_at: Instant,
    encoded: [OnceLock<Option<Message>>; 3],
}

impl Frame {
    /// A frame of `event`, broadcast at `broadcast_at`.
    pub fn new(event: FleetEvent, broadcast_at: Instant) -> Self {
        Self { event, broadcast_at, encoded: Default::default() }
    }

    /// The event.
    pub fn event(&self) -> &FleetEvent {
        &self.event
    }

    /// The event as a WebSocket message in `encoding`, encoded the first time it is asked
    /// for (timed as [`Stage::Encode`]); `None` if it cannot be encoded (logged).
    pub fn message(&self, encoding: StreamEncoding, metrics: &Metrics) -> Option<Message> {
        self.encoded[encoding_index(encoding)]
            .get_or_init(|| {
                let started = Instant::now();
                let message = encode(&self.event, encoding);
                metrics.observe(Stage::Encode, started.elapsed());
                message
            })
            .clone()
    }
}

impl Frame {
    /// The event as JSON text (the shared encoding).
    pub fn json(&self, metrics: &Metrics) -> Option<std::sync::Arc<str>> {
        match self.message(StreamEncoding::Json, metrics)? {
            Message::Text(text) => Some(std::sync::Arc::from(text.as_str())),
            _ => None,
        }
    }
}

/// Index of `encoding` in per-encoding arrays (frames' encodings, bytes sent).
pub fn encoding_index(encoding: StreamEncoding) -> usize {
    match encoding {
        StreamEncoding::Json => 0,
        StreamEncoding::Cbor => 1,
        StreamEncoding::Msgpack => 2,
    }
}

/// `event` as a WebSocket message: a JSON text frame, or a CBOR or MessagePack (with field
/// names) binary frame. `None` if it cannot be encoded, which is logged.
pub fn encode(event: &FleetEvent, encoding: StreamEncoding) -> Option<Message> {
    let encoded = match encoding {
        StreamEncoding::Json => serde_json::to_string(event)
            .map(|text| Message::Text(text.into()))
            .map_err(|e| e.to_string()),
        StreamEncoding::Cbor => {
            let mut bytes = Vec::with_capacity(256);
            ciborium::into_writer(event, &mut bytes)
                .map(|()| Message::Binary(bytes.into()))
                .map_err(|e| e.to_string())
        }
        StreamEncoding::Msgpack => rmp_serde::to_vec_named(event)
            .map(|bytes| Message::Binary(bytes.into()))
            .map_err(|e| e.to_string()),
    };
    match encoded {
        Ok(message) => Some(message),
        Err(error) => {
            tracing::error!(%error, ?encoding, "encoding a fleet event");
            None
        }
    }
}

/// What a client sends of one frame.
#[derive(Debug, PartialEq)]
pub enum Pass {
    /// The frame as it is (the shared encoding).
    Whole,
    /// Part of it: a thinner pose batch or snapshot of the subscribed robots.
    Part(Box<FleetEvent>),
    /// Nothing.
    Nothing,
}

/// Robot patterns compiled for matching.
#[derive(Debug, Clone)]
struct Patterns(Vec<Pattern>);

impl Patterns {
    fn new(patterns: &[String]) -> Result<Self, glob::PatternError> {
        patterns.iter().map(|p| Pattern::new(p)).collect::<Result<_, _>>().map(Patterns)
    }

    fn matches(&self, robot_id: &RobotId) -> bool {
        self.0.iter().any(|pattern| pattern.matches(robot_id.as_str()))
    }
}

/// A comma-separated list of robot patterns (`r1,r2*`), as the query strings take them.
/// Taken as written: an empty item or a space makes an invalid pattern, refused by
/// validation, as the OpenAPI document's pattern for the parameter says.
pub fn pattern_list(text: &str) -> Vec<String> {
    text.split(',').map(String::from).collect()
}

/// One client's subscription, applied to the frames it reads.
#[derive(Debug)]
pub struct StreamFilter {
    robots: Option<Patterns>,
    full_rate: Patterns,
    period: Option<Duration>,
    truths: bool,
    statuses: bool,
    /// Poses and truths waiting for the next rate tick (latest per robot wins).
    held_poses: BTreeMap<RobotId, Pose>,
    held_truths: BTreeMap<RobotId, Pose>,
}

impl StreamFilter {
    /// The filter of a validated subscription; fails on a pattern glob cannot compile
    /// (such as `r**`).
    pub fn new(subscription: &StreamSubscription) -> Result<Self, glob::PatternError> {
        Ok(Self {
            robots: subscription.robots.as_deref().map(Patterns::new).transpose()?,
            full_rate: Patterns::new(&subscription.full_rate_robots)?,
            period: subscription.rate_hz.map(|hz| Duration::from_secs_f64(1.0 / hz)),
            truths: subscription.truths,
            statuses: subscription.statuses,
            held_poses: BTreeMap::new(),
            held_truths: BTreeMap::new(),
        })
    }

    /// The filter of a subscription that is not validated yet: what is wrong with it, for
    /// people, if anything.
    pub fn from_subscription(subscription: &StreamSubscription) -> Result<Self, String> {
        use proto::Validate as _;
        subscription.validate().map_err(|error| error.to_string())?;
        Self::new(subscription).map_err(|error| format!("robot pattern: {error}"))
    }

    /// How often [`StreamFilter::take_held`] is due, when a rate is set.
    pub fn period(&self) -> Option<Duration> {
        self.period
    }

    fn wants(&self, robot_id: &RobotId) -> bool {
        self.robots.as_ref().is_none_or(|patterns| patterns.matches(robot_id))
    }

    /// Keeps the wanted ones of `samples`, holding back those the rate limits; returns what
    /// is sent now and whether that is all of `samples`.
    fn thin(&mut self, samples: &[Pose], send: bool, truths: bool) -> (Vec<Pose>, bool) {
        let mut now = Vec::new();
        for sample in samples {
            if !send || !self.wants(&sample.robot_id) {
                continue;
            }
            if self.period.is_some() && !self.full_rate.matches(&sample.robot_id) {
                let held = if truths { &mut self.held_truths } else { &mut self.held_poses };
                held.insert(sample.robot_id.clone(), sample.clone());
            } else {
                now.push(sample.clone());
            }
        }
        let whole = now.len() == samples.len();
        (now, whole)
    }

    /// What to send of `event`.
    pub fn pass(&mut self, event: &FleetEvent) -> Pass {
        let robot = match event {
            FleetEvent::Poses { poses, truths } => {
                let (poses_now, all_poses) = self.thin(poses, true, false);
                let send_truths = self.truths;
                let (truths_now, all_truths) = self.thin(truths, send_truths, true);
                return if all_poses && all_truths {
                    Pass::Whole
                } else if poses_now.is_empty() && truths_now.is_empty() {
                    Pass::Nothing
                } else {
                    Pass::Part(Box::new(FleetEvent::Poses { poses: poses_now, truths: truths_now }))
                };
            }
            FleetEvent::Snapshot { fleet } => {
                return match self.snapshot(fleet) {
                    Some(thinner) => Pass::Part(Box::new(FleetEvent::Snapshot { fleet: thinner })),
                    None => Pass::Whole,
                };
            }
            FleetEvent::Status { .. } if !self.statuses => return Pass::Nothing,
            FleetEvent::Status { status } => Some(&status.robot_id),
            FleetEvent::RobotState { robot_id, .. }
            | FleetEvent::HeldBack { robot_id, .. }
            | FleetEvent::Route { robot_id, .. }
            | FleetEvent::RobotRemoved { robot_id } => Some(robot_id),
            FleetEvent::Goal { goal } => Some(&goal.robot_id),
            FleetEvent::Mission { mission } => mission.robot_id.as_ref(),
            FleetEvent::Contact { contact } => Some(&contact.robot_id),
            FleetEvent::Estop { .. } | FleetEvent::Lagged { .. } | FleetEvent::Error { .. } => None,
        };
        match robot {
            Some(robot_id) if !self.wants(robot_id) => Pass::Nothing,
            _ => Pass::Whole,
        }
    }

    /// The subscribed robots' part of `fleet`, or `None` when that is all of it.
    pub fn snapshot(&self, fleet: &FleetSnapshot) -> Option<FleetSnapshot> {
        if fleet.robots.iter().all(|view| self.wants(&view.robot_id)) {
            return None;
        }
        let mut thinner = fleet.clone();
        thinner.robots.retain(|view| self.wants(&view.robot_id));
        Some(thinner)
    }

    /// The poses and truths held back since the last call, as one batch (latest per robot).
    pub fn take_held(&mut self) -> Option<FleetEvent> {
        if self.held_poses.is_empty() && self.held_truths.is_empty() {
            return None;
        }
        Some(FleetEvent::Poses {
            poses: std::mem::take(&mut self.held_poses).into_values().collect(),
            truths: std::mem::take(&mut self.held_truths).into_values().collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(id: &str, seq: u64) -> Pose {
        let mut pose: Pose = serde_json::from_str(Pose::EXAMPLE_JSON).expect("example pose");
        pose.robot_id = RobotId::new(id).expect("id");
        pose.seq = seq;
        pose
    }

    fn batch(ids: &[&str], seq: u64) -> FleetEvent {
        FleetEvent::Poses {
            poses: ids.iter().map(|id| pose(id, seq)).collect(),
            truths: ids.iter().map(|id| pose(id, seq)).collect(),
        }
    }

    fn subscription(json: &str) -> StreamFilter {
        let subscription: StreamSubscription = serde_json::from_str(json).expect("subscription");
        StreamFilter::new(&subscription).expect("filter")
    }

    fn ids(event: &FleetEvent) -> (Vec<String>, Vec<String>) {
        match event {
            FleetEvent::Poses { poses, truths } => (
                poses.iter().map(|p| format!("{}#{}", p.robot_id, p.seq)).collect(),
                truths.iter().map(|p| format!("{}#{}", p.robot_id, p.seq)).collect(),
            ),
            other => panic!("not a batch: {other:?}"),
        }
    }

    #[test]
    fn the_default_subscription_passes_every_frame_whole() {
        let mut filter = subscription("{}");
        assert_eq!(filter.pass(&batch(&["r0", "r1"], 1)), Pass::Whole);
        assert_eq!(filter.pass(&FleetEvent::Estop { engaged: true }), Pass::Whole);
        assert!(filter.take_held().is_none());
    }

    #[test]
    fn robots_patterns_thin_batches_and_drop_other_robots_events() {
        let mut filter = subscription(r#"{"robots":["r1*","r2"]}"#);
        let Pass::Part(part) = filter.pass(&batch(&["r0", "r1", "r12", "r2", "r3"], 1)) else {
            panic!("a thinner batch");
        };
        let expected: Vec<String> = ["r1#1", "r12#1", "r2#1"].map(String::from).to_vec();
        assert_eq!(ids(&part), (expected.clone(), expected));
        assert_eq!(filter.pass(&batch(&["r0", "r3"], 2)), Pass::Nothing);
        let removed =
            |id: &str| FleetEvent::RobotRemoved { robot_id: RobotId::new(id).expect("id") };
        assert_eq!(filter.pass(&removed("r0")), Pass::Nothing);
        assert_eq!(filter.pass(&removed("r10")), Pass::Whole);
        assert_eq!(filter.pass(&FleetEvent::Lagged { missed: 3 }), Pass::Whole);
    }

    #[test]
    fn truths_and_statuses_can_be_left_out() {
        let mut filter = subscription(r#"{"truths":false}"#);
        let Pass::Part(part) = filter.pass(&batch(&["r0"], 1)) else { panic!("poses only") };
        assert_eq!(ids(&part), (vec!["r0#1".to_owned()], vec![]));
        let mut no_truths_at_all = subscription(r#"{"truths":false}"#);
        let poses_only = FleetEvent::Poses { poses: vec![pose("r0", 1)], truths: vec![] };
        assert_eq!(no_truths_at_all.pass(&poses_only), Pass::Whole);
    }

    #[test]
    fn a_rate_holds_the_latest_pose_per_robot_and_full_rate_robots_pass() {
        let mut filter = subscription(r#"{"rate_hz":10,"full_rate_robots":["r1"]}"#);
        assert_eq!(filter.period(), Some(Duration::from_millis(100)));
        for seq in 1..=4 {
            let Pass::Part(part) = filter.pass(&batch(&["r0", "r1", "r2"], seq)) else {
                panic!("the full-rate robot passes");
            };
            let now = vec![format!("r1#{seq}")];
            assert_eq!(ids(&part), (now.clone(), now));
        }
        let held = filter.take_held().expect("held poses");
        let latest: Vec<String> = ["r0#4", "r2#4"].map(String::from).to_vec();
        assert_eq!(ids(&held), (latest.clone(), latest), "latest wins");
        assert!(filter.take_held().is_none(), "held poses go out once");
    }

    #[test]
    fn snapshots_keep_the_subscribed_robots() {
        let everything = subscription("{}");
        let some = subscription(r#"{"robots":["r?"]}"#);
        let config = crate::fleet::FleetConfig::new(
            std::sync::Arc::new(site::Site::vex_field()),
            "coord-test".into(),
        );
        let mut fleet = crate::fleet::Fleet::new(config);
        for id in ["r1", "r10"] {
            let _ = fleet.on_pose(pose(id, 1), 0);
        }
        let fleet = fleet.snapshot(0);
        assert!(everything.snapshot(&fleet).is_none());
        let thinner = some.snapshot(&fleet).expect("thinner");
        assert_eq!(thinner.robots.len(), 1);
        assert_eq!(thinner.robots[0].robot_id.as_str(), "r1");
    }

    #[test]
    fn every_encoding_round_trips() {
        let event = batch(&["r0", "r1"], 7);
        let json = match encode(&event, StreamEncoding::Json) {
            Some(Message::Text(text)) => serde_json::from_str::<FleetEvent>(&text).expect("json"),
            other => panic!("json is text: {other:?}"),
        };
        let cbor = match encode(&event, StreamEncoding::Cbor) {
            Some(Message::Binary(bytes)) => {
                ciborium::from_reader::<FleetEvent, _>(bytes.as_ref()).expect("cbor")
            }
            other => panic!("cbor is binary: {other:?}"),
        };
        let msgpack = match encode(&event, StreamEncoding::Msgpack) {
            Some(Message::Binary(bytes)) => {
                rmp_serde::from_slice::<FleetEvent>(&bytes).expect("msgpack")
            }
            other => panic!("msgpack is binary: {other:?}"),
        };
        assert_eq!((&json, &cbor, &msgpack), (&event, &event, &event));
    }

    #[test]
    fn a_frame_is_encoded_once_per_encoding() {
        let metrics = Metrics::default();
        let frame = Frame::new(batch(&["r0"], 1), Instant::now());
        for _ in 0..5 {
            assert!(frame.message(StreamEncoding::Json, &metrics).is_some());
            assert!(frame.message(StreamEncoding::Cbor, &metrics).is_some());
        }
        let rendered = metrics.render(&Default::default());
        assert!(
            rendered.contains("fleet_stream_stage_seconds_count{stage=\"encode\"} 2"),
            "{rendered}"
        );
    }
}
