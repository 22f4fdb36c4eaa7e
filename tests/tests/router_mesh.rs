//! Scale-out over a router mesh (issue 15): two `fleet router` processes, B connected to A
//! with `--connect`; a `fleet sim` whose robots are clients of router A, and a `fleet
//! coordinator` that is a client of router B, so every pose, status, liveliness token and
//! goal crosses the link between the two routers. End to end over real processes: the
//! fleet view, a goal per robot over HTTP, pose batches on the WebSocket. It also prints
//! what the extra hop costs a pose: the test's own client sessions of router A and of
//! router B receive the same poses, and each arrival is compared with the pose's `stamp_ms`
//! (same host, same wall clock) and with the same pose's arrival at the other router.
//! Timing is printed, never asserted (a shared, noisy machine); delivery is asserted.
//!
//! Build the binary first: `cargo build --workspace --bins`, then
//! `cargo test --workspace --test router_mesh -- --nocapture`.

use std::collections::BTreeMap;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use proto::{FleetEvent, GoalState, Pose, RobotTopic, robot_wildcard};
use serde_json::json;
use tests::fleet::{Api, WsClient};
use tests::process::{FleetProcess, START_TIMEOUT, client_of, free_http_addr, wait_view};
use tests::{Received, Watch};

/// Robots of the `fleet sim` behind router A (ids `r0 … r2`).
const ROBOTS: usize = 3;
/// How far each goal sends its robot, straight away from the fleet's centre, m.
const GOAL_DISTANCE_M: f64 = 0.5;
/// Goal tolerance, m.
const GOAL_TOLERANCE_M: f64 = 0.02;
/// Longest a goal may take.
const GOAL_TIMEOUT: Duration = Duration::from_secs(20);
/// Poses are measured over at least this long, from when the fleet is first seen online.
const MEASURE_WINDOW: Duration = Duration::from_secs(10);
/// Poses each watch keeps: 3 robots at 40 Hz for 100 s.
const POSE_HISTORY: usize = 12_000;
/// Share of the poses router A's client received that router B's must receive too.
const MIN_DELIVERED_ACROSS: f64 = 0.95;
/// Poses per robot and second each client must receive at least (the robots publish at
/// 40 Hz): a robot whose poses stop crossing the mesh fails this.
const MIN_POSE_RATE_HZ: f64 = 20.0;

fn ms(duration: Duration) -> f64 {
    duration.as_secs_f64() * 1e3
}

/// Converts arrival `Instant`s to wall-clock ms since the Unix epoch, from one pair of
/// readings taken together (the test is far too short for the two clocks to drift apart).
struct WallClock {
    instant: Instant,
    wall_ms: f64,
}

impl WallClock {
    fn now() -> anyhow::Result<WallClock> {
        let instant = Instant::now();
        let wall_ms = ms(SystemTime::now().duration_since(UNIX_EPOCH)?);
        Ok(WallClock { instant, wall_ms })
    }

    fn wall_ms(&self, at: Instant) -> f64 {
        if at >= self.instant {
            self.wall_ms + ms(at - self.instant)
        } else {
            self.wall_ms - ms(self.instant - at)
        }
    }
}

/// Nearest-rank percentile `p` (0–100) of `values`, which must not be empty.
fn percentile(values: &[f64], p: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// One pose's identity: robot, run and sequence number.
type PoseKey = (String, u64, u64);

fn pose_key(pose: &Pose) -> PoseKey {
    (pose.robot_id.as_str().to_owned(), pose.incarnation, pose.seq)
}

/// What one client received: each pose's arrival, by [`PoseKey`].
struct Arrivals {
    by_pose: BTreeMap<PoseKey, Received<Pose>>,
}

impl Arrivals {
    fn of(watch: &Watch<Pose>, from: Instant, to: Instant) -> Arrivals {
        let by_pose = watch
            .since(from)
            .into_iter()
            .filter(|sample| sample.at <= to)
            .map(|sample| (pose_key(&sample.value), sample))
            .collect();
        Arrivals { by_pose }
    }

    /// Poses received per robot.
    fn per_robot(&self) -> BTreeMap<String, usize> {
        let mut counts = BTreeMap::new();
        for (robot, _, _) in self.by_pose.keys() {
            *counts.entry(robot.clone()).or_insert(0) += 1;
        }
        counts
    }

    /// Each pose's latency: its arrival on the wall clock minus its `stamp_ms`, ms.
    fn latencies_ms(&self, clock: &WallClock) -> Vec<f64> {
        self.by_pose
            .values()
            .map(|sample| clock.wall_ms(sample.at) - sample.value.stamp_ms as f64)
            .collect()
    }
}

/// Goals that send each robot [`GOAL_DISTANCE_M`] straight away from the fleet's centre
/// (the `fleet sim` start poses on its default field), so no two paths or targets meet.
fn goals_away_from_the_centre() -> anyhow::Result<Vec<(String, (f64, f64))>> {
    let radius_m = proto::RobotConfig::default().footprint_radius_m;
    let field_m = sim_agent::fleet::VEX_FIELD_M;
    let starts = sim_agent::start_poses(ROBOTS, field_m, field_m, radius_m)?;
    let n = starts.len() as f64;
    let centre_x = starts.iter().map(|start| start.x_m).sum::<f64>() / n;
    let centre_y = starts.iter().map(|start| start.y_m).sum::<f64>() / n;
    Ok(starts
        .iter()
        .enumerate()
        .map(|(idx, start)| {
            let (dx, dy) = (start.x_m - centre_x, start.y_m - centre_y);
            let norm = dx.hypot(dy).max(1e-9);
            let target =
                (start.x_m + GOAL_DISTANCE_M * dx / norm, start.y_m + GOAL_DISTANCE_M * dy / norm);
            (format!("r{idx}"), target)
        })
        .collect())
}

/// Waits until the goal of `id` has ended; its final state and reason.
async fn wait_goal_end(api: &Api, id: &str) -> anyhow::Result<(GoalState, Option<String>)> {
    let deadline = Instant::now() + GOAL_TIMEOUT;
    loop {
        let goal = api.goal(id).await?;
        if goal.state.is_terminal() {
            return Ok((goal.state, goal.reason));
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "{id}'s goal still {:?} after {:.0} s ({:?} m to go)",
            goal.state,
            GOAL_TIMEOUT.as_secs_f64(),
            goal.distance_m
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Robots in `fleet sim` behind router A, the coordinator behind router B (B `--connect`s
/// to A): all online in the view, each reaches a goal sent over HTTP (`succeeded`), the
/// WebSocket's pose batches carry every robot, to its target; router B's client receives
/// at least 95 % of the poses router A's does, and the latency of each is printed.
#[tokio::test(flavor = "multi_thread")]
async fn a_coordinator_behind_a_second_router_drives_the_robots_of_the_first() -> anyhow::Result<()>
{
    let endpoint_a = transport::free_loopback_endpoint()?;
    let endpoint_b = transport::free_loopback_endpoint()?;
    let http = free_http_addr()?;
    let router_a = FleetProcess::spawn("router A", &["router", "--listen", &endpoint_a])?;
    let observer_a = client_of(&endpoint_a).await?;
    let router_b = FleetProcess::spawn(
        "router B",
        &["router", "--listen", &endpoint_b, "--connect", &endpoint_a],
    )?;
    let observer_b = client_of(&endpoint_b).await?;
    let clock = WallClock::now()?;
    let poses_key = robot_wildcard(RobotTopic::Pose);
    let poses_a: Watch<Pose> = Watch::with_history(&observer_a, &poses_key, POSE_HISTORY).await?;
    let poses_b: Watch<Pose> = Watch::with_history(&observer_b, &poses_key, POSE_HISTORY).await?;

    let robots = ROBOTS.to_string();
    let sim = FleetProcess::spawn(
        "fleet sim",
        &["sim", "--robots", &robots, "--mode", "client", "--connect", &endpoint_a],
    )?;
    let http_text = http.to_string();
    let coordinator = FleetProcess::spawn(
        "coordinator",
        &[
            "coordinator",
            "--no-state",
            "--mode",
            "client",
            "--connect",
            &endpoint_b,
            "--http",
            &http_text,
            "--rate-limit-per-s",
            "0",
        ],
    )?;
    let api = Api::new(http, None);
    let ids: Vec<String> = (0..ROBOTS).map(|idx| format!("r{idx}")).collect();
    let online = wait_view(&api, &ids, START_TIMEOUT).await?;
    let window_start = Instant::now();
    println!(
        "router mesh: {ROBOTS} robots (clients of router A) online in the view of the \
         coordinator (a client of router B) {:.2} s after the wait began",
        online.as_secs_f64()
    );
    let ws = WsClient::connect(http, None).await?;

    // A goal per robot over HTTP; each must succeed.
    let goals = goals_away_from_the_centre()?;
    let sent_at = Instant::now();
    for (id, (x_m, y_m)) in &goals {
        let goal =
            json!({"x_m": x_m, "y_m": y_m, "heading_rad": 0.0, "tolerance_m": GOAL_TOLERANCE_M});
        api.post_goal(id, goal).await?;
    }
    for (id, (x_m, y_m)) in &goals {
        let (state, reason) = wait_goal_end(&api, id).await?;
        println!(
            "  {id}: goal ({x_m:.2}, {y_m:.2}) {state:?} {:.2} s after it was sent",
            sent_at.elapsed().as_secs_f64()
        );
        anyhow::ensure!(
            state == GoalState::Succeeded,
            "{id}'s goal ended {state:?} ({})",
            reason.as_deref().unwrap_or("no reason")
        );
    }

    // Let the measurement window fill, then check the WebSocket's pose batches.
    if let Some(rest) = MEASURE_WINDOW.checked_sub(window_start.elapsed()) {
        tokio::time::sleep(rest).await;
    }
    let window_end = Instant::now();
    let mut batches = 0usize;
    let mut in_batches: BTreeMap<String, usize> = BTreeMap::new();
    let mut last_ws_pose: BTreeMap<String, Pose> = BTreeMap::new();
    for event in ws.events() {
        if let FleetEvent::Poses { poses, .. } = event {
            batches += 1;
            for pose in poses {
                *in_batches.entry(pose.robot_id.as_str().to_owned()).or_insert(0) += 1;
                last_ws_pose.insert(pose.robot_id.as_str().to_owned(), pose);
            }
        }
    }
    println!("WebSocket: {batches} pose batches, poses per robot {in_batches:?}");
    anyhow::ensure!(ws.is_open(), "the WebSocket closed");
    for (id, (x_m, y_m)) in &goals {
        let pose =
            last_ws_pose.get(id).with_context(|| format!("no pose of {id} on the WebSocket"))?;
        let off_m = (pose.x_m - x_m).hypot(pose.y_m - y_m);
        anyhow::ensure!(
            off_m <= 2.0 * GOAL_TOLERANCE_M,
            "{id}'s last pose on the WebSocket is {off_m:.3} m from its target"
        );
    }

    // Delivery across the mesh, and the latency at each router's client.
    let window_s = (window_end - window_start).as_secs_f64();
    let at_a = Arrivals::of(&poses_a, window_start, window_end);
    let at_b = Arrivals::of(&poses_b, window_start, window_end);
    for (name, arrivals) in [("A", &at_a), ("B", &at_b)] {
        let counts = arrivals.per_robot();
        println!("router {name}'s client: poses per robot over {window_s:.1} s: {counts:?}");
        for id in &ids {
            let count = counts.get(id).copied().unwrap_or(0);
            anyhow::ensure!(
                count as f64 >= MIN_POSE_RATE_HZ * window_s,
                "router {name}'s client got {count} poses of {id} in {window_s:.1} s"
            );
        }
    }
    let mut hops_ms = Vec::new();
    for (key, sample_a) in &at_a.by_pose {
        if let Some(sample_b) = at_b.by_pose.get(key) {
            let hop = if sample_b.at >= sample_a.at {
                ms(sample_b.at - sample_a.at)
            } else {
                -ms(sample_a.at - sample_b.at)
            };
            hops_ms.push(hop);
        }
    }
    let delivered = hops_ms.len() as f64 / at_a.by_pose.len().max(1) as f64;
    println!(
        "across the mesh: {} of the {} poses router A's client received reached router B's \
         ({:.1} %)",
        hops_ms.len(),
        at_a.by_pose.len(),
        100.0 * delivered
    );
    anyhow::ensure!(
        delivered >= MIN_DELIVERED_ACROSS,
        "only {:.1} % of the poses crossed to router B",
        100.0 * delivered
    );
    let latency_a = at_a.latencies_ms(&clock);
    let latency_b = at_b.latencies_ms(&clock);
    let (a50, a99) = (percentile(&latency_a, 50.0), percentile(&latency_a, 99.0));
    let (b50, b99) = (percentile(&latency_b, 50.0), percentile(&latency_b, 99.0));
    println!(
        "pose latency (arrival − stamp_ms, wall clock; stamp_ms is whole ms): client of router A \
         p50 {a50:.2} ms, p99 {a99:.2} ms; client of router B p50 {b50:.2} ms, p99 {b99:.2} ms"
    );
    println!(
        "added by the hop A → B: p50 {:+.2} ms, p99 {:+.2} ms (differences of the percentiles); \
         per pose (arrival at B − arrival at A, monotonic clock): p50 {:.2} ms, p99 {:.2} ms, \
         max {:.2} ms",
        b50 - a50,
        b99 - a99,
        percentile(&hops_ms, 50.0),
        percentile(&hops_ms, 99.0),
        percentile(&hops_ms, 100.0)
    );

    drop(ws);
    for process in [coordinator, sim] {
        let _ = process.terminate(Duration::from_secs(5)).await;
    }
    let _ = observer_b.close().await;
    let _ = observer_a.close().await;
    router_b.kill()?;
    router_a.kill()?;
    Ok(())
}
