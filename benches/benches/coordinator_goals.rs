//! Coordinator figures, in-process over real zenoh and HTTP on loopback:
//! - goal latency: HTTP `POST …/goal` to the robot's first applied velocity goal (its status
//!   turning `watchdog: ok`, which it publishes on the tick that applies it), p50/p99;
//!   target p99 ≤ 30 ms;
//! - time to goal for 0.5, 1 and 2 m moves (POST to `succeeded`, settle time included)
//!   against the physical minimum: an acceleration-limited trapezoid at the wheels' speed;
//!   target ≤ 1.3×.

use std::time::{Duration, Instant};

use benches::percentile;
use proto::{GoalState, WatchdogState};
use serde_json::json;
use tests::fleet::TestFleet;

const LATENCY_SAMPLES: usize = 100;

async fn goal_latency(fleet: &TestFleet) -> anyhow::Result<Vec<f64>> {
    let status = fleet.status_watch("r0").ok_or_else(|| anyhow::anyhow!("no status watch"))?;
    let mut latencies_ms = Vec::with_capacity(LATENCY_SAMPLES);
    for sample in 0..LATENCY_SAMPLES {
        // Idle first: cancel, then wait for the watchdog to drop the last command.
        let _ = fleet.api.delete("/api/robots/r0/goal").await?;
        tests::wait_until(Duration::from_secs(2), "r0 idle", || {
            status.latest().is_some_and(|s| s.watchdog == WatchdogState::Idle)
        })
        .await?;
        tokio::time::sleep(Duration::from_millis(20 + (sample as u64 * 7) % 25)).await;
        let truth = fleet.truth("r0").ok_or_else(|| anyhow::anyhow!("no truth"))?;
        let target = json!({"x_m": truth.x_m + 0.05, "y_m": truth.y_m, "heading_rad": 0.0});
        let posted = Instant::now();
        fleet.api.post_goal("r0", target).await?;
        let applied = status
            .wait_for(Duration::from_secs(1), "r0 applying the goal", |s| {
                s.watchdog == WatchdogState::Ok
            })
            .await?;
        latencies_ms.push(applied.at.saturating_duration_since(posted).as_secs_f64() * 1e3);
    }
    let _ = fleet.api.delete("/api/robots/r0/goal").await?;
    latencies_ms.sort_by(f64::total_cmp);
    Ok(latencies_ms)
}

/// Minimum time for a rest-to-rest move of `distance_m` with speed `v` and acceleration `a`.
fn trapezoid_s(distance_m: f64, v: f64, a: f64) -> f64 {
    if distance_m >= v * v / a { distance_m / v + v / a } else { 2.0 * (distance_m / a).sqrt() }
}

async fn time_to_goal(fleet: &TestFleet, distance_m: f64) -> anyhow::Result<f64> {
    let start = fleet.truth("r0").ok_or_else(|| anyhow::anyhow!("no truth"))?;
    // Along the robot's front (+Y at heading 0): every wheel at free speed, √2 · w_max.
    let y_m =
        if start.y_m + distance_m < 3.5 { start.y_m + distance_m } else { start.y_m - distance_m };
    let posted = Instant::now();
    fleet
        .api
        .post_goal("r0", json!({"x_m": start.x_m, "y_m": y_m, "heading_rad": start.heading_rad}))
        .await?;
    let goal = fleet.wait_goal_terminal("r0", Duration::from_secs(20)).await?;
    anyhow::ensure!(goal.state == GoalState::Succeeded, "goal ended {:?}", goal.state);
    Ok(posted.elapsed().as_secs_f64())
}

fn main() -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        let fleet = TestFleet::start(1).await?;
        let latencies = goal_latency(&fleet).await?;
        let (p50, p99) = (percentile(&latencies, 0.5), percentile(&latencies, 0.99));
        println!("goal latency (HTTP POST → first applied velocity goal), {LATENCY_SAMPLES} samples:");
        println!("  p50 {p50:6.1} ms   p99 {p99:6.1} ms   max {:6.1} ms   (target p99 <= 30 ms)", latencies[latencies.len() - 1]);

        let config = robot::drive_config(&proto::RobotConfig::default())?;
        let v = config.max_translation_m_per_s();
        let sim = sim_agent::SimConfig::default();
        // The slew limit bounds wheel acceleration; traction bounds it too (the lesser rules).
        let slew_accel = config.slew_power_per_s() / config.max_power() * v;
        let traction_accel = std::f64::consts::FRAC_1_SQRT_2 * sim.traction_mu * sim.gravity_m_per_s2;
        let a = slew_accel.min(traction_accel);
        println!("time to goal along the robot's front (v = {v:.3} m/s, a = {a:.2} m/s², settle time included):");
        for distance_m in [0.5, 1.0, 2.0] {
            let took_s = time_to_goal(&fleet, distance_m).await?;
            let minimum_s = trapezoid_s(distance_m, v, a);
            println!(
                "  {distance_m:.1} m: {took_s:5.2} s vs physical minimum {minimum_s:5.2} s: ratio {:.2}x (target <= 1.3x)",
                took_s / minimum_s
            );
        }
        fleet.stop().await
    })
}
