//! The durable store's cost (issue 27), in one run against the same coordinator without it:
//! - `POST /api/robots/{id}/goal` and `POST /api/missions` (each mission then `DELETE`d, so
//!   the queue never fills), paced at 100 writes/s, HTTP request → answer, p50 and p99, with
//!   the SQLite store (`--state-dir`) and in memory; target p99 ≤ 5 ms with the store;
//! - missions per second end to end (POST + DELETE as fast as 4 clients go), both ways;
//! - commits per second the store alone sustains (one mission row each, `synchronous = FULL`).
//!
//! `cargo bench -p benches --bench store_writes`

use std::time::{Duration, Instant};

use benches::percentile;
use coordinator::fleet::durable::Changes;
use coordinator::store::{SqliteStore, Store};
use serde_json::json;
use tests::fleet::{FleetOptions, TestFleet};

const PACED_WRITES: usize = 1_000;
const PACE: Duration = Duration::from_millis(10);
const BURST_MISSIONS: usize = 400;

struct Figures {
    goal_ms: Vec<f64>,
    mission_ms: Vec<f64>,
    missions_per_s: f64,
}

fn ms(elapsed: Duration) -> f64 {
    elapsed.as_secs_f64() * 1e3
}

async fn measure(state_dir: Option<&std::path::Path>) -> anyhow::Result<Figures> {
    let options = FleetOptions {
        state_dir: state_dir.map(std::path::Path::to_owned),
        no_rate_limit: true,
        ..FleetOptions::default()
    };
    let fleet = TestFleet::start_with(4, options).await?;
    let api = fleet.api.clone();
    let mut goal_ms = Vec::new();
    let mut mission_ms = Vec::new();
    // Each robot's goals step 3 cm either side of where it started, so robots never close
    // on each other (a drift would end in target conflicts).
    let mut starts = std::collections::BTreeMap::new();
    for robot in fleet.robot_ids() {
        let truth = fleet.truth(&robot).ok_or_else(|| anyhow::anyhow!("no truth of {robot}"))?;
        starts.insert(robot, truth);
    }
    let mut next = tokio::time::Instant::now();
    for write in 0..PACED_WRITES {
        next += PACE;
        tokio::time::sleep_until(next).await;
        let robot = format!("r{}", write % 4);
        if write % 2 == 0 {
            // A small move (each goal preempts the last).
            let start = &starts[&robot];
            let side = if (write / 8) % 2 == 0 { 0.03 } else { -0.03 };
            let body = json!({
                "x_m": start.x_m + side, "y_m": start.y_m, "heading_rad": start.heading_rad,
            });
            let posted = Instant::now();
            let reply = api.post(&format!("/api/robots/{robot}/goal"), &body).await?;
            goal_ms.push(ms(posted.elapsed()));
            anyhow::ensure!(reply.status == 202, "goal: {} {}", reply.status, reply.body);
        } else {
            let body = json!({"waypoints": [{"x_m": 0.5, "y_m": 3.2}], "repeat": 1});
            let posted = Instant::now();
            let reply = api.post("/api/missions", &body).await?;
            mission_ms.push(ms(posted.elapsed()));
            anyhow::ensure!(reply.status == 202, "mission: {} {}", reply.status, reply.body);
            let id = reply.body["mission_id"].as_u64().unwrap_or_default();
            api.delete(&format!("/api/missions/{id}")).await?;
        }
    }
    for robot in fleet.robot_ids() {
        api.delete(&format!("/api/robots/{robot}/goal")).await?;
    }
    // Missions as fast as 4 clients go: POST then DELETE.
    let started = Instant::now();
    let clients: Vec<_> = (0..4)
        .map(|_| {
            let api = api.clone();
            tokio::spawn(async move {
                for _ in 0..BURST_MISSIONS / 4 {
                    let body = json!({"waypoints": [{"x_m": 3.2, "y_m": 0.5}], "repeat": 1});
                    let reply = api.post("/api/missions", &body).await?;
                    anyhow::ensure!(reply.status == 202, "{} {}", reply.status, reply.body);
                    let id = reply.body["mission_id"].as_u64().unwrap_or_default();
                    api.delete(&format!("/api/missions/{id}")).await?;
                }
                anyhow::Ok(())
            })
        })
        .collect();
    for client in clients {
        client.await??;
    }
    let missions_per_s = BURST_MISSIONS as f64 / started.elapsed().as_secs_f64();
    fleet.stop().await?;
    goal_ms.sort_by(f64::total_cmp);
    mission_ms.sort_by(f64::total_cmp);
    Ok(Figures { goal_ms, mission_ms, missions_per_s })
}

/// Commits of one mission row each, straight into a store.
fn store_commits_per_s(dir: &std::path::Path) -> anyhow::Result<f64> {
    let mut store = SqliteStore::open(dir)?;
    let mut mission: proto::MissionStatus = serde_json::from_value(json!({
        "mission_id": 1, "robot_id": null, "state": "queued", "reason": null,
        "waypoints": [{"x_m": 1.0, "y_m": 2.0}, {"x_m": 2.0, "y_m": 2.0}],
        "repeat": 1, "priority": 0, "current_waypoint": 0, "round": 1, "reached": 0,
        "mission_update_id": 0, "distance_m": null, "accepted_ms": 0, "updated_ms": 0,
    }))?;
    let commits = 500;
    let started = Instant::now();
    for id in 0..commits {
        mission.mission_id = 1_000_000 + id;
        store.commit(&Changes { missions: vec![mission.clone()], ..Changes::default() }, None)?;
    }
    Ok(commits as f64 / started.elapsed().as_secs_f64())
}

fn main() -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let dir = tempfile::tempdir()?;
    runtime.block_on(async {
        let memory = measure(None).await?;
        let stored = measure(Some(&dir.path().join("fleet"))).await?;
        println!(
            "write latency, HTTP request → answer, paced at {:.0} writes/s ({} goals, {} missions each way):",
            1.0 / PACE.as_secs_f64(),
            memory.goal_ms.len(),
            memory.mission_ms.len()
        );
        for (what, with, without) in [
            ("POST …/goal    ", &stored.goal_ms, &memory.goal_ms),
            ("POST /missions ", &stored.mission_ms, &memory.mission_ms),
        ] {
            println!(
                "  {what} store: p50 {:5.2} ms  p99 {:5.2} ms   in memory: p50 {:5.2} ms  p99 {:5.2} ms   p99 ratio {:.2}x (target p99 <= 5 ms)",
                percentile(with, 0.5),
                percentile(with, 0.99),
                percentile(without, 0.5),
                percentile(without, 0.99),
                percentile(with, 0.99) / percentile(without, 0.99)
            );
        }
        println!(
            "missions end to end (POST + DELETE, 4 clients): store {:.0}/s, in memory {:.0}/s, ratio {:.2}x",
            stored.missions_per_s,
            memory.missions_per_s,
            stored.missions_per_s / memory.missions_per_s
        );
        anyhow::Ok(())
    })?;
    let commits = store_commits_per_s(&dir.path().join("raw"))?;
    println!("the store alone: {commits:.0} commits/s (one mission row each, synchronous = FULL)");
    Ok(())
}
