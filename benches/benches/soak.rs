//! Soak (issue 12): a coordinator and `SOAK_ROBOTS` simulated robots (default 100) in one
//! process, real zenoh on loopback ([`TestFleet`], the robots on one shared client session as
//! `fleet sim` runs them), real HTTP and WebSocket clients, for `SOAK_MINUTES` (default 1).
//! Random goals go out all along (`POST …/goal`, one every `SOAK_GOAL_PERIOD_MS`, default
//! 100 ms, to a robot whose last goal ended), two WebSocket clients read every frame.
//!
//! Every `SOAK_REPORT_S` (default 10 s) it prints this process's RSS (split into anonymous
//! pages, where a leak would show, and file-backed ones, the binary's code), the tokio runtime's
//! alive tasks (`RuntimeMetrics::num_alive_tasks`; zenoh's own runtimes are not in it), the
//! coordinator's WebSocket clients, and the goals by state. At the end: RSS growth after the
//! warm-up (the first 30 s or a third of the run, whichever is longer; target ≤ 5 %), and
//! whether any goal is stuck (still open 10 s past its timeout, by this process's monotonic
//! clock), and the aborted goals by reason. Exits non-zero when either target is missed.
//!
//! The harness keeps only [`SOAK_HISTORY_PER_ROBOT`] truths and statuses per robot: with its
//! default history (800 each) the statuses alone grew this process by about 28 MiB over the
//! first five minutes, which the soak once reported as the fleet's growth.
//!
//! `SOAK_MINUTES=10 SOAK_ROBOTS=100 cargo bench --workspace --bench soak`

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use futures::StreamExt;
use proto::{GoalState, GoalStatus};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use tests::fleet::{FleetOptions, TestFleet};

/// Goal timeout the soak asks for, s.
const GOAL_TIMEOUT_S: f64 = 20.0;
/// A goal still open this long past its timeout is stuck.
const STUCK_AFTER: Duration = Duration::from_secs(10);
/// Target: RSS growth after the warm-up, %.
const RSS_GROWTH_TARGET_PCT: f64 = 5.0;
/// Truths and statuses the harness keeps per robot (the soak reads only the latest).
const SOAK_HISTORY_PER_ROBOT: usize = 4;
/// WebSocket clients that read every frame.
const WS_READERS: usize = 2;

fn env_f64(name: &str, default: f64) -> anyhow::Result<f64> {
    match std::env::var(name) {
        Ok(text) => text.parse().with_context(|| format!("{name}={text}")),
        Err(_) => Ok(default),
    }
}

fn mib(kib: u64) -> f64 {
    kib as f64 / 1024.0
}

/// A WebSocket client that reads and counts every frame, nothing kept.
fn spawn_ws_reader(url: String, frames: Arc<AtomicU64>) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let Ok((mut stream, _)) = tokio_tungstenite::connect_async(url).await else { return };
        while let Some(Ok(_)) = stream.next().await {
            frames.fetch_add(1, Ordering::Relaxed);
        }
    })
}

/// A goal the soak had accepted: when (this process's monotonic clock).
struct Sent {
    at: Instant,
}

#[derive(Default)]
struct Tally {
    sent: u64,
    refused: BTreeMap<String, u64>,
}

/// Goals by the state of each robot's current or last goal, and the goals stuck open.
async fn goal_states(
    fleet: &TestFleet,
    open: &BTreeMap<u64, Sent>,
) -> anyhow::Result<(BTreeMap<String, usize>, Vec<GoalStatus>)> {
    let mut states = BTreeMap::new();
    let mut stuck = Vec::new();
    for view in fleet.api.robots().await? {
        let Some(goal) = view.goal else { continue };
        let state = serde_json::to_value(goal.state)?.as_str().unwrap_or("?").to_owned();
        *states.entry(state).or_default() += 1;
        let timeout = Duration::from_secs_f64(goal.goal.timeout_s.unwrap_or(GOAL_TIMEOUT_S));
        if !goal.state.is_terminal()
            && open.get(&goal.goal_id).is_some_and(|sent| sent.at.elapsed() > timeout + STUCK_AFTER)
        {
            stuck.push(goal);
        }
    }
    Ok((states, stuck))
}

fn main() -> anyhow::Result<()> {
    let minutes = env_f64("SOAK_MINUTES", 1.0)?;
    let robots = env_f64("SOAK_ROBOTS", 100.0)? as usize;
    let goal_period = Duration::from_secs_f64(env_f64("SOAK_GOAL_PERIOD_MS", 100.0)? / 1e3);
    let report_every = Duration::from_secs_f64(env_f64("SOAK_REPORT_S", 10.0)?);
    let duration = Duration::from_secs_f64(minutes * 60.0);
    let warmup = Duration::from_secs(30).max(duration / 3);
    // Room to move: 1.6 times the side the start grid needs, at least the VEX field.
    let footprint_m = proto::RobotConfig::default().footprint_radius_m;
    let field_m = (1.6 * sim_agent::start::fitting_field_m(robots, footprint_m)).max(3.66);

    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let failed = runtime.block_on(async {
        let started = Instant::now();
        let options = FleetOptions {
            field_m: Some(field_m),
            shared_robot_session: true,
            // The harness's own per-robot history would fill for minutes and show as growth.
            history_per_robot: Some(SOAK_HISTORY_PER_ROBOT),
            ..FleetOptions::default()
        };
        let fleet = TestFleet::start_with(robots, options).await?;
        let ids = fleet.robot_ids();
        println!(
            "soak: {robots} robots on a {field_m:.2} m field, up in {:.1} s; {minutes} min, \
             warm-up {:.0} s, a goal every {} ms",
            started.elapsed().as_secs_f64(),
            warmup.as_secs_f64(),
            goal_period.as_millis()
        );
        let frames = Arc::new(AtomicU64::new(0));
        let url = format!("ws://{}/api/ws", fleet.http_addr);
        let readers: Vec<_> =
            (0..WS_READERS).map(|_| spawn_ws_reader(url.clone(), frames.clone())).collect();

        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let mut open: BTreeMap<u64, Sent> = BTreeMap::new();
        let mut tally = Tally::default();
        let soak_started = Instant::now();
        let mut next_report = soak_started + report_every;
        let mut warm_rss_kib = None;
        let mut worst_stuck = Vec::new();
        let margin_m = footprint_m + 0.1;
        let mut goal_tick = tokio::time::interval(goal_period);
        goal_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        while soak_started.elapsed() < duration {
            goal_tick.tick().await;
            let id = &ids[rng.random_range(0..ids.len())];
            let reply = fleet.api.get(&format!("/api/robots/{id}/goal")).await?;
            let busy = reply.status == 200
                && serde_json::from_value::<GoalStatus>(reply.body)
                    .is_ok_and(|goal| !goal.state.is_terminal());
            if !busy {
                let goal = json!({
                    "x_m": rng.random_range(margin_m..field_m - margin_m),
                    "y_m": rng.random_range(margin_m..field_m - margin_m),
                    "heading_rad": rng.random_range(-3.1..3.1),
                    "timeout_s": GOAL_TIMEOUT_S,
                });
                let reply = fleet.api.post(&format!("/api/robots/{id}/goal"), &goal).await?;
                tally.sent += 1;
                if reply.status == 202 {
                    let status: GoalStatus = serde_json::from_value(reply.body)?;
                    open.insert(status.goal_id, Sent { at: Instant::now() });
                } else {
                    let kind = reply.body["error"].as_str().unwrap_or("?").to_owned();
                    *tally.refused.entry(format!("{} {kind}", reply.status)).or_default() += 1;
                }
            }
            if Instant::now() < next_report {
                continue;
            }
            next_report += report_every;
            let (states, stuck) = goal_states(&fleet, &open).await?;
            // Forget goals that ended (their robot's current goal is another or terminal).
            let current: BTreeMap<u64, GoalState> = fleet
                .api
                .robots()
                .await?
                .into_iter()
                .filter_map(|view| view.goal.map(|goal| (goal.goal_id, goal.state)))
                .collect();
            open.retain(|goal_id, _| {
                current.get(goal_id).is_some_and(|state| !state.is_terminal())
            });
            let memory = benches::procfs::resident_kib(std::process::id())?;
            let elapsed = soak_started.elapsed();
            if elapsed >= warmup && warm_rss_kib.is_none() {
                warm_rss_kib = Some(memory);
            }
            let tasks = tokio::runtime::Handle::current().metrics().num_alive_tasks();
            let ws_clients = fleet.api.metric("fleet_ws_clients").await?;
            let mut totals = Vec::new();
            for outcome in ["succeeded", "aborted", "canceled", "preempted"] {
                let series = format!("fleet_goals_total{{outcome=\"{outcome}\"}}");
                totals.push(format!("{outcome} {}", fleet.api.metric(&series).await?));
            }
            let (mut late_ticks, mut applied, mut rejected, mut reject_reason) = (0, 0, 0, None);
            for id in &ids {
                let Some(status) = fleet.status(id) else { continue };
                late_ticks += status.late_ticks;
                applied += status.applied_goals;
                rejected += status.rejected_goals;
                reject_reason = status.last_reject_reason.or(reject_reason);
            }
            println!(
                "soak t={:5.0} s: robots' late loops {late_ticks}, velocity goals applied \
                 {applied}, rejected {rejected} (last: {reject_reason:?})",
                soak_started.elapsed().as_secs_f64()
            );
            println!(
                "soak t={:5.0} s: RSS {:7.1} MiB (anon {:.1}, file {:.1}), tokio tasks {tasks}, ws clients {ws_clients}, \
                 ws frames read {}, goals now {states:?}, ended totals [{}], sent {} refused \
                 {:?}, open {}, stuck {}",
                elapsed.as_secs_f64(),
                mib(memory.rss_kib),
                mib(memory.anon_kib),
                mib(memory.file_kib),
                frames.load(Ordering::Relaxed),
                totals.join(", "),
                tally.sent,
                tally.refused,
                open.len(),
                stuck.len()
            );
            if stuck.len() > worst_stuck.len() {
                worst_stuck = stuck;
            }
        }
        let (_, stuck) = goal_states(&fleet, &open).await?;
        if stuck.len() > worst_stuck.len() {
            worst_stuck = stuck;
        }
        let end = benches::procfs::resident_kib(std::process::id())?;
        let warm = warm_rss_kib.unwrap_or(end);
        let growth_pct = |warm_kib: u64, end_kib: u64| {
            100.0 * (end_kib as f64 / warm_kib.max(1) as f64 - 1.0)
        };
        let rss_growth_pct = growth_pct(warm.rss_kib, end.rss_kib);
        println!(
            "soak result: RSS {:.1} MiB after warm-up, {:.1} MiB at the end: {rss_growth_pct:+.2} % \
             (target <= {RSS_GROWTH_TARGET_PCT} %); anonymous {:.1} -> {:.1} MiB ({:+.2} %), \
             file-backed {:.1} -> {:.1} MiB ({:+.2} %); stuck goals: {} (open > timeout + {} s); \
             goals sent {}, refused {:?}",
            mib(warm.rss_kib),
            mib(end.rss_kib),
            mib(warm.anon_kib),
            mib(end.anon_kib),
            growth_pct(warm.anon_kib, end.anon_kib),
            mib(warm.file_kib),
            mib(end.file_kib),
            growth_pct(warm.file_kib, end.file_kib),
            worst_stuck.len(),
            STUCK_AFTER.as_secs(),
            tally.sent,
            tally.refused
        );
        let aborts = fleet.api.metric_series("fleet_goal_aborts_total").await?;
        let aborts: Vec<String> =
            aborts.iter().map(|(labels, n)| format!("{labels} {n}")).collect();
        println!("soak aborted goals by reason: {}", aborts.join(", "));
        for goal in &worst_stuck {
            println!("  stuck: {goal:?}");
        }
        for reader in readers {
            reader.abort();
        }
        fleet.stop().await?;
        anyhow::Ok(rss_growth_pct > RSS_GROWTH_TARGET_PCT || !worst_stuck.is_empty())
    })?;
    if failed {
        anyhow::bail!("soak targets missed");
    }
    Ok(())
}
