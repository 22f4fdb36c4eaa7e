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
        out
    }
}
