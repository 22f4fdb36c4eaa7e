//! Collision avoidance figures, network-free:
//! - **cost of the avoidance step per tick** at 100 and 1,000 robots with goals (the ORCA
//!   plan alone, and the whole coordinator tick around it: presence, controllers, avoidance,
//!   commands), on a field sized for the fleet, with the robots moving as commanded; target
//!   ≤ 2 ms for the step at 1,000 robots;
//! - **cost of an idle fleet's tick** at 1,000 robots, idle robots parked (the default: they
//!   would make way) against staying put, in the same run: parked robots resting far from
//!   any traffic stand still without an avoidance solve, so the two should cost alike;
//! - **time-to-goal overhead** of avoidance in crowded scenes (antipodal swaps of 4, 8 and 16
//!   robots, and 16 robots on random goals, through [`VirtualFleet`]: the shared world's
//!   physics and the robots' loops), against each robot's solo time for the same move.
//!
//! Figures are medians over the run; compare ratios, the machines are shared.

use std::f64::consts::PI;
use std::time::Instant;

use benches::percentile;
use coordinator::avoidance::{Avoidance, AvoidanceConfig, PlanAgent, Role};
use coordinator::fleet::{Effect, Fleet, FleetConfig};
use drive::Pose2;
use proto::{DriveGoal, GoalState, Pose, RobotId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tests::virtual_fleet::{VirtualFleet, VirtualFleetConfig, VirtualRobotSpec};

const TICKS: usize = 200;
const LOOP_S: f64 = 0.025;

fn goal(x_m: f64, y_m: f64, heading_rad: f64) -> DriveGoal {
    DriveGoal { x_m, y_m, heading_rad, tolerance_m: None, tolerance_rad: None, timeout_s: None }
}

fn pose(id: &RobotId, state: &[f64; 5]) -> Pose {
    Pose {
        robot_id: id.clone(),
        seq: 0,
        stamp_ms: 0,
        x_m: state[0],
        y_m: state[1],
        heading_rad: 0.0,
        vx_m_per_s: state[2],
        vy_m_per_s: state[3],
        omega_rad_per_s: state[4],
        vx_robot_m_per_s: state[2],
        vy_robot_m_per_s: state[3],
        slip_residual_m: 0.0,
        incarnation: 0,
    }
}

/// `n` robots on a grid of a field sized for them, each with a random goal, moving exactly
/// as commanded; returns the per-tick times of the plan alone and of the whole tick, s.
fn step_cost(n: usize, seed: u64) -> anyhow::Result<(Vec<f64>, Vec<f64>)> {
    let side_m = sim_agent::fitting_field_m(n, 0.23).max(3.66);
    let site = std::sync::Arc::new(
        site::Site::rectangle("bench", side_m, side_m).map_err(anyhow::Error::msg)?,
    );
    let mut fleet = Fleet::new(FleetConfig::new(site, "bench".into()));
    let starts = sim_agent::start_poses(n, side_m, side_m, 0.23)?;
    let ids: Vec<RobotId> =
        (0..n).map(|i| RobotId::new(format!("r{i}"))).collect::<Result<_, _>>()?;
    let mut states: Vec<[f64; 5]> = starts.iter().map(|p| [p.x_m, p.y_m, 0.0, 0.0, 0.0]).collect();
    let mut now_ms = 1_000;
    for (id, state) in ids.iter().zip(&states) {
        fleet.on_alive(id.clone(), true, now_ms);
        fleet.on_pose(pose(id, state), now_ms);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for id in &ids {
        // Random targets; a refused one (overlapping another's target) is simply skipped.
        let target =
            goal(rng.random_range(0.3..side_m - 0.3), rng.random_range(0.3..side_m - 0.3), 0.0);
        let _ = fleet.set_goal(id, target, now_ms);
    }
    let mut planner = Avoidance::new(AvoidanceConfig::default());
    let (mut plan_s, mut tick_s) = (Vec::with_capacity(TICKS), Vec::with_capacity(TICKS));
    let mut out = Vec::new();
    for _ in 0..TICKS {
        now_ms += 25;
        for (id, state) in ids.iter().zip(states.iter_mut()) {
            state[0] += state[2] * LOOP_S;
            state[1] += state[3] * LOOP_S;
            fleet.on_pose(pose(id, state), now_ms);
        }
        // The plan alone, on the same agents the tick will plan.
        let agents: Vec<PlanAgent> = states
            .iter()
            .map(|state| PlanAgent {
                position_m: [state[0], state[1]],
                velocity_m_per_s: [state[2], state[3]],
                radius_m: 0.23,
                max_speed_m_per_s: 0.64,
                preferred_m_per_s: [0.5, 0.2],
                role: Role::Goal,
                priority: 0,
                horizon_s: 1.5,
                giving_way: false,
            })
            .collect();
        let started = Instant::now();
        planner.plan(&agents, fleet.config().site.as_ref(), LOOP_S, None, &mut out);
        plan_s.push(started.elapsed().as_secs_f64());
        let started = Instant::now();
        let effects = fleet.tick(now_ms, LOOP_S);
        tick_s.push(started.elapsed().as_secs_f64());
        for effect in effects {
            if let Effect::SendVelocity(id, velocity) = effect
                && let Some(idx) = ids.iter().position(|known| *known == id)
            {
                states[idx][2] = velocity.vx_m_per_s;
                states[idx][3] = velocity.vy_m_per_s;
            }
        }
    }
    plan_s.sort_by(f64::total_cmp);
    tick_s.sort_by(f64::total_cmp);
    Ok((plan_s, tick_s))
}

/// `n` idle robots at rest on a grid of a field sized for them; returns the per-tick times of
/// the whole coordinator tick, s, with idle robots parked (`park_idle_robots`) or staying.
fn idle_tick_cost(n: usize, park_idle_robots: bool) -> anyhow::Result<Vec<f64>> {
    let side_m = sim_agent::fitting_field_m(n, 0.23).max(3.66);
    let site = std::sync::Arc::new(
        site::Site::rectangle("bench", side_m, side_m).map_err(anyhow::Error::msg)?,
    );
    let config = FleetConfig { park_idle_robots, ..FleetConfig::new(site, "bench".into()) };
    let mut fleet = Fleet::new(config);
    let starts = sim_agent::start_poses(n, side_m, side_m, 0.23)?;
    let ids: Vec<RobotId> =
        (0..n).map(|i| RobotId::new(format!("r{i}"))).collect::<Result<_, _>>()?;
    let mut now_ms = 1_000;
    for id in &ids {
        fleet.on_alive(id.clone(), true, now_ms);
    }
    let mut tick_s = Vec::with_capacity(TICKS);
    for _ in 0..TICKS {
        now_ms += 25;
        for (id, start) in ids.iter().zip(&starts) {
            fleet.on_pose(pose(id, &[start.x_m, start.y_m, 0.0, 0.0, 0.0]), now_ms);
        }
        let started = Instant::now();
        fleet.tick(now_ms, LOOP_S);
        tick_s.push(started.elapsed().as_secs_f64());
    }
    tick_s.sort_by(f64::total_cmp);
    Ok(tick_s)
}

/// Runs `fleet` until every goal in `ids` ended; returns each robot's time to `succeeded`
/// (None when it ended otherwise).
fn times_to_goal(fleet: &mut VirtualFleet, ids: &[RobotId], max_s: f64) -> Vec<Option<f64>> {
    let started = fleet.now_s();
    let mut times = vec![None; ids.len()];
    let mut ended = vec![false; ids.len()];
    let until = started + max_s;
    while fleet.now_s() < until && ended.iter().any(|e| !e) {
        fleet.step();
        for (idx, id) in ids.iter().enumerate() {
            if ended[idx] {
                continue;
            }
            if let Some(status) = fleet.goal(id).filter(|g| g.state.is_terminal()) {
                ended[idx] = true;
                if status.state == GoalState::Succeeded {
                    times[idx] = Some(fleet.now_s() - started);
                }
            }
        }
    }
    times
}

/// The same move alone on the field.
fn solo_time(start: Pose2, target: &DriveGoal) -> anyhow::Result<f64> {
    let spec = VirtualRobotSpec::new(0, start, 1)?;
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::with_robots(vec![spec]))?;
    let id = RobotId::new("r0")?;
    fleet.set_goal(&id, target.clone())?;
    Ok(times_to_goal(&mut fleet, &[id], 60.0)[0].unwrap_or(f64::NAN))
}

/// A crowded scene: each robot's time against its solo time, and how many ended otherwise.
fn overhead(
    label: &str,
    specs: Vec<VirtualRobotSpec>,
    targets: &[DriveGoal],
) -> anyhow::Result<()> {
    let starts: Vec<Pose2> = specs.iter().map(|spec| spec.start).collect();
    let mut fleet = VirtualFleet::new(VirtualFleetConfig::with_robots(specs))?;
    let ids = fleet.robot_ids();
    for (id, target) in ids.iter().zip(targets) {
        fleet.set_goal(id, target.clone())?;
    }
    let crowd = times_to_goal(&mut fleet, &ids, 90.0);
    let mut ratios = Vec::new();
    for ((time, start), target) in crowd.iter().zip(&starts).zip(targets) {
        if let Some(time) = time {
            ratios.push(time / solo_time(*start, target)?);
        }
    }
    ratios.sort_by(f64::total_cmp);
    let failed = crowd.iter().filter(|t| t.is_none()).count();
    println!(
        "  {label:<28} {}/{} succeeded; time vs solo: median {:.2}x  p90 {:.2}x  max {:.2}x; contacts {}",
        ids.len() - failed,
        ids.len(),
        percentile(&ratios, 0.5),
        percentile(&ratios, 0.9),
        ratios.last().copied().unwrap_or(f64::NAN),
        fleet.contacts().len()
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    println!("avoidance step per tick (robots with goals, moving as commanded; {TICKS} ticks):");
    for n in [100, 1000] {
        let (plan_s, tick_s) = step_cost(n, n as u64)?;
        println!(
            "  {n:5} robots: ORCA plan p50 {:.2} ms  p99 {:.2} ms (target <= 2 ms at 1,000);  whole tick p50 {:.2} ms  p99 {:.2} ms",
            percentile(&plan_s, 0.5) * 1e3,
            percentile(&plan_s, 0.99) * 1e3,
            percentile(&tick_s, 0.5) * 1e3,
            percentile(&tick_s, 0.99) * 1e3,
        );
    }
    println!("an idle fleet's tick ({TICKS} ticks, robots at rest):");
    for n in [1000] {
        // Alternating, so that a spell of a busy machine falls on both.
        let (mut parked, mut staying) = (Vec::new(), Vec::new());
        for _ in 0..3 {
            parked.extend(idle_tick_cost(n, true)?);
            staying.extend(idle_tick_cost(n, false)?);
        }
        parked.sort_by(f64::total_cmp);
        staying.sort_by(f64::total_cmp);
        let (parked_ms, staying_ms) =
            (percentile(&parked, 0.5) * 1e3, percentile(&staying, 0.5) * 1e3);
        println!(
            "  {n:5} robots: idle robots parked p50 {parked_ms:.2} ms  p99 {:.2} ms;  staying p50 \
             {staying_ms:.2} ms  p99 {:.2} ms;  ratio {:.2}",
            percentile(&parked, 0.99) * 1e3,
            percentile(&staying, 0.99) * 1e3,
            parked_ms / staying_ms.max(1e-9)
        );
    }
    println!("time-to-goal overhead of avoidance (shared world, robots' loops, virtual time):");
    let center = 1.83;
    for (n, radius_m) in [(4, 1.3), (8, 1.4), (16, 1.45)] {
        let specs: Vec<VirtualRobotSpec> = (0..n)
            .map(|idx| {
                let angle = 2.0 * PI * idx as f64 / n as f64;
                let start = Pose2::new(
                    center + radius_m * angle.cos(),
                    center + radius_m * angle.sin(),
                    0.0,
                );
                VirtualRobotSpec::new(idx, start, 7)
            })
            .collect::<anyhow::Result<_>>()?;
        let targets: Vec<DriveGoal> = specs
            .iter()
            .map(|spec| goal(2.0 * center - spec.start.x_m, 2.0 * center - spec.start.y_m, 0.0))
            .collect();
        overhead(&format!("antipodal swap of {n}"), specs, &targets)?;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let config = VirtualFleetConfig::grid(16, 16)?;
    let mut targets: Vec<DriveGoal> = Vec::new();
    while targets.len() < 16 {
        let candidate = goal(rng.random_range(0.3..3.36), rng.random_range(0.3..3.36), 0.0);
        if targets.iter().all(|t| (t.x_m - candidate.x_m).hypot(t.y_m - candidate.y_m) >= 0.6) {
            targets.push(candidate);
        }
    }
    overhead("16 robots, random goals", config.robots, &targets)?;
    Ok(())
}
