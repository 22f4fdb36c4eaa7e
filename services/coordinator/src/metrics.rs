//! Prometheus counters of the coordinator, rendered as text at `GET /metrics`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::event_loop::FleetMetrics;

/// Counters shared by the API, the WebSocket tasks and the event loop.
#[derive(Debug, Default)]
pub struct Metrics {
    rejected: Mutex<BTreeMap<(&'static str, &'static str), u64>>,
    /// WebSocket clients connected now.
    pub ws_clients: AtomicU64,
    /// Frames skipped by lagging WebSocket clients.
    pub ws_lagged_frames: AtomicU64,
    /// Zenoh samples dropped because the event loop's inbox was full.
    pub ingress_dropped: AtomicU64,
    /// Where a pose's time goes between zenoh and the WebSocket.
    pub stream_stages: [Histogram; Stage::ALL.len()],
    /// Bytes sent to WebSocket clients, by encoding (json, cbor, msgpack).
    pub ws_bytes: [AtomicU64; 3],
    /// Commits to the durable store ([`crate::store`]).
    pub store_commits: AtomicU64,
    /// Rows those commits wrote or deleted.
    pub store_rows: AtomicU64,
    /// Commits that failed (the change refused with 503, or retried at the next tick).
    pub store_failures: AtomicU64,
}

/// A stage of the live stream, from zenoh's callback to the WebSocket write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Zenoh's callback → the event loop handles the pose: the inbox wait, which is the flush
    /// deadline at most when the loop keeps up.
    Queue,
    /// The loop handles the batch's first pose → the batch goes out (handling the rest).
    Batch,
    /// Encoding one frame (once per encoding, however many clients).
    Encode,
    /// The batch went out → a client's socket took the frame (per client).
    Send,
}

impl Stage {
    /// Every stage, in stream order.
    pub const ALL: [Stage; 4] = [Stage::Queue, Stage::Batch, Stage::Encode, Stage::Send];

    fn label(self) -> &'static str {
        match self {
            Stage::Queue => "queue",
            Stage::Batch => "batch",
            Stage::Encode => "encode",
            Stage::Send => "send",
        }
    }
}

/// `text` as a Prometheus label value: backslash, double quote and line feed escaped.
fn label_value(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for ch in text.chars() {
        match ch {
            '\\' => out.push_str("\\\\"),
            '"' => out.push_str("\\\""),
            '\n' => out.push_str("\\n"),
            other => out.push(other),
        }
    }
    out
}

/// Upper bounds of the stage histograms' buckets, s.
const BUCKETS_S: [f64; 16] = [
    0.000_05, 0.000_1, 0.000_25, 0.000_5, 0.001, 0.002, 0.003, 0.005, 0.007_5, 0.01, 0.015, 0.025,
    0.05, 0.1, 0.25, 1.0,
];

/// A Prometheus histogram of durations with fixed buckets ([`BUCKETS_S`]), lock-free.
#[derive(Debug, Default)]
pub struct Histogram {
    /// Observations per bucket (not cumulative; the last one is +Inf).
    buckets: [AtomicU64; BUCKETS_S.len() + 1],
    sum_ns: AtomicU64,
}

impl Histogram {
    /// Counts one duration.
    pub fn observe(&self, duration: std::time::Duration) {
        let seconds = duration.as_secs_f64();
        let index = BUCKETS_S.iter().position(|&le| seconds <= le).unwrap_or(BUCKETS_S.len());
        self.buckets[index].fetch_add(1, Ordering::Relaxed);
        let nanos = u64::try_from(duration.as_nanos()).unwrap_or(u64::MAX);
        self.sum_ns.fetch_add(nanos, Ordering::Relaxed);
    }
}

impl Metrics {
    /// Counts one duration of `stage`.
    pub fn observe(&self, stage: Stage, duration: std::time::Duration) {
        self.stream_stages[stage as usize].observe(duration);
    }

    fn render_stages(&self, out: &mut String) {
        let name = "fleet_stream_stage_seconds";
        let _ = writeln!(
            out,
            "# HELP {name} Where a pose's time goes between zenoh and the WebSocket, by stage.\n# TYPE {name} histogram"
        );
        for stage in Stage::ALL {
            let histogram = &self.stream_stages[stage as usize];
            let label = stage.label();
            let mut cumulative = 0;
            for (index, bucket) in histogram.buckets.iter().enumerate() {
                cumulative += bucket.load(Ordering::Relaxed);
                let le = BUCKETS_S.get(index).map_or_else(|| "+Inf".to_owned(), f64::to_string);
                let _ =
                    writeln!(out, "{name}_bucket{{stage=\"{label}\",le=\"{le}\"}} {cumulative}");
            }
            let sum_s = histogram.sum_ns.load(Ordering::Relaxed) as f64 * 1e-9;
            let _ = writeln!(out, "{name}_sum{{stage=\"{label}\"}} {sum_s}");
            let _ = writeln!(out, "{name}_count{{stage=\"{label}\"}} {cumulative}");
        }
    }
}

impl Metrics {
    /// Counts one rejected input from `source` ("http", "ws", "zenoh") of `kind`. For HTTP
    /// and the WebSocket, `kind` is the `error` of the reply (`malformed_json`,
    /// `invalid_body`, `unknown_robot`, …), so one error has one label on both.
    pub fn reject(&self, source: &'static str, kind: &'static str) {
        let mut rejected = self.rejected.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        *rejected.entry((source, kind)).or_default() += 1;
    }

    /// Prometheus text exposition.
    pub fn render(&self, metrics: &FleetMetrics) -> String {
        let fleet = &metrics.counters;
        let robots = metrics.robots;
        let mut out = String::new();
        let mut metric = |name: &str, kind: &str, help: &str, samples: &[(String, u64)]| {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
            for (labels, value) in samples {
                let _ = writeln!(out, "{name}{labels} {value}");
            }
        };
        metric(
            "fleet_poses_ingested_total",
            "counter",
            "Odometry poses received from robots.",
            &[(String::new(), fleet.poses)],
        );
        metric(
            "fleet_robots",
            "gauge",
            "Robots in the fleet view (offline ones stay until removed).",
            &[(String::new(), robots as u64)],
        );
        metric(
            "fleet_contacts_total",
            "counter",
            "Contact events robots reported, by what they touched (each robot of a pair reports one).",
            &[
                ("{with=\"robot\"}".to_owned(), fleet.contacts_robot),
                ("{with=\"wall\"}".to_owned(), fleet.contacts_wall),
                ("{with=\"obstacle\"}".to_owned(), fleet.contacts_obstacle),
            ],
        );
        let per_robot: Vec<(String, u64)> = metrics
            .contacts_by_robot
            .iter()
            .map(|(robot_id, n)| (format!("{{robot_id=\"{robot_id}\"}}"), *n))
            .collect();
        metric("fleet_robot_contacts_total", "counter", "Contact events per robot.", &per_robot);
        metric(
            "fleet_avoidance_held_back",
            "gauge",
            "Robots held back by collision avoidance in the last plan.",
            &[(String::new(), metrics.held_back as u64)],
        );
        let goals = [
            ("accepted", fleet.goals_accepted),
            ("succeeded", fleet.goals_succeeded),
            ("aborted", fleet.goals_aborted),
            ("canceled", fleet.goals_canceled),
            ("preempted", fleet.goals_preempted),
        ]
        .map(|(outcome, n)| (format!("{{outcome=\"{outcome}\"}}"), n));
        metric("fleet_goals_total", "counter", "Goals by outcome.", &goals);
        let aborts: Vec<(String, u64)> = metrics
            .aborts_by_reason
            .iter()
            .map(|(reason, n)| (format!("{{reason=\"{}\"}}", label_value(reason)), *n))
            .collect();
        metric("fleet_goal_aborts_total", "counter", "Aborted goals by reason.", &aborts);
        metric(
            "fleet_duplicate_robot_ids",
            "gauge",
            "Robot ids published by two robot processes now (goals to them are refused).",
            &[(String::new(), fleet.duplicate_id_robots)],
        );
        let missions = [
            ("accepted", fleet.missions_accepted),
            ("succeeded", fleet.missions_succeeded),
            ("aborted", fleet.missions_aborted),
            ("canceled", fleet.missions_canceled),
            ("preempted", fleet.missions_preempted),
        ]
        .map(|(outcome, n)| (format!("{{outcome=\"{outcome}\"}}"), n));
        metric("fleet_missions_total", "counter", "Missions by outcome.", &missions);
        let rejected: Vec<(String, u64)> = self
            .rejected
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .iter()
            .map(|((source, kind), n)| (format!("{{source=\"{source}\",kind=\"{kind}\"}}"), *n))
            .collect();
        metric(
            "fleet_rejected_inputs_total",
            "counter",
            "Rejected inputs by source and kind.",
            &rejected,
        );
        metric(
            "fleet_ws_clients",
            "gauge",
            "WebSocket clients connected.",
            &[(String::new(), self.ws_clients.load(Ordering::Relaxed))],
        );
        metric(
            "fleet_ws_lagged_frames_total",
            "counter",
            "Frames skipped by slow WebSocket clients.",
            &[(String::new(), self.ws_lagged_frames.load(Ordering::Relaxed))],
        );
        metric(
            "fleet_tick_duration_microseconds",
            "gauge",
            "Duration of the last fleet tick: presence, controllers, avoidance, commands.",
            &[(String::new(), (metrics.last_tick_s * 1e6).round() as u64)],
        );
        metric(
            "fleet_ingress_dropped_total",
            "counter",
            "Zenoh samples dropped at a full inbox.",
            &[(String::new(), self.ingress_dropped.load(Ordering::Relaxed))],
        );
        for (name, help, counter) in [
            (
                "fleet_store_commits_total",
                "Commits to the durable fleet state.",
                &self.store_commits,
            ),
            (
                "fleet_store_rows_total",
                "Rows written or deleted by those commits.",
                &self.store_rows,
            ),
            (
                "fleet_store_failures_total",
                "Commits to the durable fleet state that failed (nothing acknowledged).",
                &self.store_failures,
            ),
        ] {
            metric(name, "counter", help, &[(String::new(), counter.load(Ordering::Relaxed))]);
        }
        let bytes: Vec<(String, u64)> = ["json", "cbor", "msgpack"]
            .iter()
            .zip(&self.ws_bytes)
            .map(|(encoding, n)| {
                (format!("{{encoding=\"{encoding}\"}}"), n.load(Ordering::Relaxed))
            })
            .collect();
        metric(
            "fleet_ws_sent_bytes_total",
            "counter",
            "Bytes of frames sent to WebSocket clients, by encoding.",
            &bytes,
        );
        self.render_stages(&mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::label_value;

    #[test]
    fn label_values_escape_what_the_text_format_reserves() {
        assert_eq!(label_value("blocked"), "blocked");
        assert_eq!(label_value("a \"b\"\\c\nd"), "a \\\"b\\\"\\\\c\\nd");
    }
}
