//! Faults across real processes (issue 12): the `fleet` binary as router, coordinator and
//! robots, each killed or stopped the way a deployment sees it, and the figures the issue
//! asks for measured on this host's clock only (arrival times at the test's own zenoh
//! session, or the in-process simulator where the network is down).
//!
//! Build the binary first: `cargo build --workspace --bins`, then
//! `cargo test --workspace --test faults -- --nocapture`.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use drive::Pose2;
use proto::{
    GoalState, Pose, RobotId, RobotState, RobotStatus, RobotTopic, VelocityGoal, robot_key,
};
use rand::{Rng, SeedableRng};
use serde_json::json;
use sim_agent::{SharedWorld, WorldConfig};
use tests::fleet::{Api, WsClient};
use tests::process::{
    FleetProcess, START_TIMEOUT, client_of, free_http_addr, state_name, view, view_problem,
    wait_view,
};
use tests::robots::RobotSession;
use tests::{
    GOAL_PERIOD, GoalStream, SimRobotOptions, TestNet, Watch, floor_goal, live_tokens, motors_off,
    spawn_sim_robot_with, speed_m_per_s, wait_until,
};
use zenoh::Session;
use zenoh::sample::SampleKind;

/// The field of the process scenarios, m: room for long straight goals.
const FIELD_M: f64 = 6.0;
/// Ground truth below this is standing still, m/s.
const STILL_M_PER_S: f64 = 0.01;
/// … over a window this long.
const STILL_WINDOW: Duration = Duration::from_millis(100);
/// The robots' watchdog (`cmd_timeout_ms`) plus one 25 ms loop: the motors are 0 by then.
const WATCHDOG_AND_LOOP: Duration = Duration::from_millis(125);
/// What the arrival times of two samples on loopback may add to a figure measured between
/// them (zenoh's delivery to the robot and, back, of its status to the test).
const LOOPBACK_SLACK: Duration = Duration::from_millis(15);

fn ms(duration: Duration) -> f64 {
    duration.as_secs_f64() * 1e3
}

/// Milliseconds from `from` to `to` (negative when `to` came first).
fn ms_between(from: Instant, to: Instant) -> f64 {
    if to >= from { ms(to - from) } else { -ms(from - to) }
}

fn router(endpoint: &str) -> anyhow::Result<FleetProcess> {
    FleetProcess::spawn("router", &["router", "--listen", endpoint])
}

fn coordinator(endpoint: &str, http: SocketAddr) -> anyhow::Result<FleetProcess> {
    let http = http.to_string();
    let field = FIELD_M.to_string();
    FleetProcess::spawn(
        "coordinator",
        &[
            "coordinator",
            // The kill scenarios test the robots' watchdogs and a fresh start.
            "--no-state",
            "--mode",
            "client",
            "--connect",
            endpoint,
            "--http",
            &http,
            "--field-width-m",
            &field,
            "--field-height-m",
            &field,
            "--rate-limit-per-s",
            "0",
        ],
    )
}

fn sim(endpoint: &str, ids: &[&str]) -> anyhow::Result<FleetProcess> {
    let ids = ids.join(",");
    let field = FIELD_M.to_string();
    FleetProcess::spawn(
        "fleet sim",
        &[
            "sim",
            "--ids",
            &ids,
            "--connect",
            endpoint,
            "--field-width-m",
            &field,
            "--field-height-m",
            &field,
        ],
    )
}

fn robot_process(endpoint: &str, id: &str, start: Pose2) -> anyhow::Result<FleetProcess> {
    let (x, y) = (start.x_m.to_string(), start.y_m.to_string());
    FleetProcess::spawn(
        format!("fleet robot {id}"),
        &["robot", "--id", id, "--connect", endpoint, "--x-m", &x, "--y-m", &y],
    )
}

/// The first arrival `t ≥ from` after which the truth stays below [`STILL_M_PER_S`] for a
/// whole [`STILL_WINDOW`] (samples reaching at least that far).
fn standstill_at(truth: &[tests::Received<Pose>], from: Instant) -> Option<Instant> {
    let samples: Vec<&tests::Received<Pose>> =
        truth.iter().filter(|sample| sample.at >= from).collect();
    (0..samples.len()).find_map(|start| {
        let t0 = samples[start].at;
        let mut reached = false;
        for sample in &samples[start..] {
            if speed_m_per_s(&sample.value) >= STILL_M_PER_S {
                return None;
            }
            if sample.at >= t0 + STILL_WINDOW {
                reached = true;
                break;
            }
        }
        reached.then_some(t0)
    })
}

/// What the test watches of one robot over zenoh.
struct RobotWatch {
    truth: Watch<Pose>,
    status: Watch<RobotStatus>,
    cmd_vel: Watch<VelocityGoal>,
}

impl RobotWatch {
    async fn subscribe(session: &Session, id: &str) -> anyhow::Result<RobotWatch> {
        let id = RobotId::new(id)?;
        Ok(RobotWatch {
            truth: Watch::with_history(session, robot_key(&id, RobotTopic::Truth), 4_000).await?,
            status: Watch::with_history(session, robot_key(&id, RobotTopic::Status), 400).await?,
            cmd_vel: Watch::with_history(session, robot_key(&id, RobotTopic::CmdVel), 4_000)
                .await?,
        })
    }

    /// When the last goal arrived (at the test's session, as at the robot's: loopback).
    fn last_goal_at(&self) -> Option<Instant> {
        self.cmd_vel.history().last().map(|goal| goal.at)
    }

    /// When the first zero velocity at or after `from` arrived.
    fn first_stop_since(&self, from: Instant) -> Option<Instant> {
        let zero = |goal: &VelocityGoal| goal.vx_m_per_s == 0.0 && goal.vy_m_per_s == 0.0;
        self.cmd_vel.since(from).into_iter().find(|goal| zero(&goal.value)).map(|goal| goal.at)
    }

    /// The first status at or after `from` that shows every motor at 0.
    fn motors_off_at(&self, from: Instant) -> Option<Instant> {
        self.status.since(from).into_iter().find(|status| motors_off(&status.value)).map(|s| s.at)
    }

    fn top_speed_since(&self, from: Instant) -> f64 {
        self.truth.since(from).iter().map(|s| speed_m_per_s(&s.value)).fold(0.0, f64::max)
    }
}

/// Goals that send every robot of a 2 × 2 start grid outward along floor Y (the fast axis),
/// far enough that it still cruises a second later.
fn outward_goals(starts: &[(String, Pose2)]) -> Vec<(String, serde_json::Value)> {
    starts
        .iter()
        .map(|(id, start)| {
            let y_m = if start.y_m < FIELD_M / 2.0 { 0.6 } else { FIELD_M - 0.6 };
            (id.clone(), json!({"x_m": start.x_m, "y_m": y_m, "heading_rad": 0.0}))
        })
        .collect()
}

/// The router, the coordinator (a client of it), a `fleet sim` with `ids`, an observer and
/// an API client: the multi-process layout.
struct Layout {
    endpoint: String,
    http: SocketAddr,
    router: Option<FleetProcess>,
    coordinator: Option<FleetProcess>,
    sim: Option<FleetProcess>,
    observer: Session,
    api: Api,
}

impl Layout {
    async fn start(ids: &[&str]) -> anyhow::Result<Layout> {
        let endpoint = transport::free_loopback_endpoint()?;
        let http = free_http_addr()?;
        let router = router(&endpoint)?;
        let observer = client_of(&endpoint).await?;
        let coordinator = coordinator(&endpoint, http)?;
        let sim = if ids.is_empty() { None } else { Some(sim(&endpoint, ids)?) };
        let api = Api::new(http, None);
        Ok(Layout {
            endpoint,
            http,
            router: Some(router),
            coordinator: Some(coordinator),
            sim,
            observer,
            api,
        })
    }

    async fn close(mut self) -> anyhow::Result<()> {
        for process in [self.sim.take(), self.coordinator.take()].into_iter().flatten() {
            let _ = process.terminate(Duration::from_secs(5)).await;
        }
        let _ = self.observer.close().await;
        if let Some(router) = self.router.take() {
            router.kill()?;
        }
        Ok(())
    }
}

/// The start poses `fleet sim` gives `ids` on the scenario field.
fn sim_starts(ids: &[&str]) -> anyhow::Result<Vec<(String, Pose2)>> {
    let radius_m = proto::RobotConfig::default().footprint_radius_m;
    let poses = sim_agent::start_poses(ids.len(), FIELD_M, FIELD_M, radius_m)?;
    Ok(ids.iter().map(|id| (*id).to_owned()).zip(poses).collect())
}

async fn post_goals(api: &Api, goals: &[(String, serde_json::Value)]) -> anyhow::Result<()> {
    for (id, goal) in goals {
        api.post_goal(id, goal.clone()).await?;
    }
    Ok(())
}

/// Coordinator SIGKILL mid-goal: every robot's motors are 0 within 100 ms + one loop of the
/// last goal it received; its standstill (truth < 1 cm/s over 100 ms) is within 150 ms of
/// the robots' mean standstill after a cancel earlier in the same run, both measured from the
/// last goal received; a restarted coordinator lists exactly the fleet, all online, within 3 s.
#[tokio::test(flavor = "multi_thread")]
async fn a_killed_coordinator_leaves_the_robots_stopped_and_a_new_one_rebuilds_the_view()
-> anyhow::Result<()> {
    let ids = ["r0", "r1", "r2", "r3"];
    let all: Vec<String> = ids.iter().map(|id| (*id).to_owned()).collect();
    let mut layout = Layout::start(&ids).await?;
    let mut watches = BTreeMap::new();
    for id in ids {
        watches.insert(id, RobotWatch::subscribe(&layout.observer, id).await?);
    }
    wait_view(&layout.api, &all, START_TIMEOUT).await?;
    let goals = outward_goals(&sim_starts(&ids)?);

    // A cancel at cruise: from the stop it sends to the standstill.
    post_goals(&layout.api, &goals).await?;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let canceled_at = Instant::now();
    for id in ids {
        layout.api.delete(&format!("/api/robots/{id}/goal")).await?;
    }
    tokio::time::sleep(Duration::from_millis(1200)).await;
    // Each robot's stop after the cancel, unless the coordinator drove it again before it
    // stood still (a parked robot driven back to its spot: not the cancel's stop).
    let mut cancel_stops = Vec::new();
    for (id, watch) in &watches {
        // The cancel's stop: the first zero velocity after it.
        let stop_at = watch.first_stop_since(canceled_at).context("no stop after the cancel")?;
        let cruise_m_per_s = watch.top_speed_since(canceled_at - Duration::from_millis(300));
        let still = standstill_at(&watch.truth.history(), stop_at);
        let driven_again = watch.cmd_vel.since(stop_at).iter().any(|goal| {
            still.is_none_or(|still| goal.at < still)
                && (goal.value.vx_m_per_s != 0.0 || goal.value.vy_m_per_s != 0.0)
        });
        // The speed when the stop arrived: a stop seen only once the robot had stopped (the
        // cancel's own zero dropped on the way, congestion control `Drop`) measures nothing.
        let speed_at_stop = watch
            .truth
            .history()
            .iter()
            .rev()
            .find(|sample| sample.at <= stop_at)
            .map_or(0.0, |sample| speed_m_per_s(&sample.value));
        match still {
            _ if speed_at_stop < 0.3 => {
                println!(
                    "cancel: {id} at {speed_at_stop:.2} m/s when its stop arrived; not counted"
                )
            }
            Some(still) if !driven_again => {
                cancel_stops.push(still - stop_at);
                println!(
                    "cancel: {id} at {cruise_m_per_s:.2} m/s, still {:.0} ms after its stop goal",
                    ms(still - stop_at)
                );
            }
            _ => println!("cancel: {id} was driven again after its stop (parked); not counted"),
        }
    }
    anyhow::ensure!(cancel_stops.len() >= 2, "fewer than two clean cancels");
    let cancel_stop_ms =
        cancel_stops.iter().map(|stop| ms(*stop)).sum::<f64>() / cancel_stops.len() as f64;
    println!("cancel: mean stop {cancel_stop_ms:.0} ms over {} robots", cancel_stops.len());

    // The same goals again (the robots are part way), then SIGKILL at cruise.
    post_goals(&layout.api, &goals).await?;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let killed_at = Instant::now();
    layout.coordinator.take().context("coordinator")?.kill()?;
    tokio::time::sleep(Duration::from_millis(1200)).await;
    for (id, watch) in &watches {
        let last_goal_at = watch.last_goal_at().context("no goal seen")?;
        anyhow::ensure!(
            last_goal_at > killed_at - Duration::from_millis(100),
            "{id}: no goal right before the kill"
        );
        let cruise_m_per_s = watch.top_speed_since(killed_at - Duration::from_millis(300));
        let off_at = watch.motors_off_at(last_goal_at).context("motors never 0")?;
        let still = standstill_at(&watch.truth.history(), last_goal_at).context("never still")?;
        let (off, stop) = (off_at - last_goal_at, still - last_goal_at);
        let versus_cancel_ms = ms(stop) - cancel_stop_ms;
        println!(
            "coordinator SIGKILL: {id} at {cruise_m_per_s:.2} m/s: motors 0 {:.0} ms after its last goal \
             (target {:.0} ms), still after {:.0} ms ({versus_cancel_ms:+.0} ms against the cancels' mean, target +150 ms)",
            ms(off),
            ms(WATCHDOG_AND_LOOP),
            ms(stop),
        );
        anyhow::ensure!(cruise_m_per_s > 0.3, "{id} was not cruising: {cruise_m_per_s:.2} m/s");
        anyhow::ensure!(
            off <= WATCHDOG_AND_LOOP + LOOPBACK_SLACK,
            "{id}: motors 0 only {:.0} ms after the last goal",
            ms(off)
        );
        anyhow::ensure!(
            versus_cancel_ms <= 150.0,
            "{id}: still {versus_cancel_ms:.0} ms later than after a cancel"
        );
    }

    // A new coordinator on the same address rebuilds the view: exactly the four, online.
    let restarted = coordinator(&layout.endpoint, layout.http)?;
    let restarted_at = restarted.started();
    layout.coordinator = Some(restarted);
    let rebuilt = wait_view(&layout.api, &all, Duration::from_secs(10)).await?;
    let rebuilt_s = (Instant::now() - restarted_at).as_secs_f64();
    println!(
        "restarted coordinator: the view is exactly {} robots, all online, {rebuilt_s:.2} s after \
         the process started (target 3 s)",
        all.len()
    );
    anyhow::ensure!(rebuilt <= Duration::from_secs(3) && rebuilt_s <= 3.0, "{rebuilt_s:.2} s");
    for (id, robot) in view(&layout.api).await.context("no view")? {
        anyhow::ensure!(robot.goal.is_none(), "{id} has a goal in a fresh coordinator");
    }
    layout.close().await
}

/// The in-process robots of the router scenario: the real robot service on client
/// sessions of the router process, in a world the test reads directly (the network is
/// down while it matters).
struct LocalRobots {
    world: SharedWorld,
    world_stop: tokio_util::sync::CancellationToken,
    handles: Vec<tests::RobotHandle>,
    net: TestNet,
}

/// Router SIGKILL while robots drive: each robot's motors are 0 within its watchdog time of
/// the router's death (read from the simulator: no goal can arrive after it); the coordinator
/// shows them stale, then offline, and ends their goals with a reason; a new router on the
/// same port gets every session back by itself, the fleet online within 2 s of its start.
#[tokio::test(flavor = "multi_thread")]
async fn robots_stop_when_the_router_dies_and_the_fleet_comes_back_with_it() -> anyhow::Result<()> {
    let sim_ids = ["r0", "r1"];
    let mut layout = Layout::start(&sim_ids).await?;
    // Two more robots in this process, away from the sim's two.
    let site = sim_agent::Site::rectangle("field", FIELD_M, FIELD_M).map_err(anyhow::Error::msg)?;
    let world = SharedWorld::new(WorldConfig::new(std::sync::Arc::new(site)))?;
    let world_stop = tokio_util::sync::CancellationToken::new();
    tokio::spawn(world.clone().run(sim_agent::shared::DEFAULT_STEP_PERIOD, world_stop.clone()));
    let net = TestNet::with_router(layout.endpoint.clone(), layout.observer.clone());
    let mut local = LocalRobots { world, world_stop, handles: Vec::new(), net };
    let local_starts = [("p0", Pose2::new(1.0, 1.0, 0.0)), ("p1", Pose2::new(5.0, 1.0, 0.0))];
    for (id, start) in local_starts {
        let options = SimRobotOptions {
            start_pose: start,
            world: Some(local.world.clone()),
            session: RobotSession::Own,
            ..SimRobotOptions::new(id)?
        };
        local.handles.push(spawn_sim_robot_with(&local.net, options).await?);
    }
    let all: Vec<String> = ["p0", "p1", "r0", "r1"].iter().map(|id| (*id).to_owned()).collect();
    wait_view(&layout.api, &all, START_TIMEOUT).await?;
    let mut goals = outward_goals(&sim_starts(&sim_ids)?);
    goals.extend(local_starts.iter().map(|(id, start)| {
        ((*id).to_owned(), json!({"x_m": start.x_m, "y_m": FIELD_M - 0.6, "heading_rad": 0.0}))
    }));
    post_goals(&layout.api, &goals).await?;
    tokio::time::sleep(Duration::from_millis(1000)).await;

    let killed_at = Instant::now();
    layout.router.take().context("router")?.kill()?;
    // Each local robot's motors and truth, every 2 ms, straight from the simulator.
    let mut off_at: BTreeMap<&str, Instant> = BTreeMap::new();
    let mut still_from: BTreeMap<&str, Instant> = BTreeMap::new();
    let mut speed_at_kill: BTreeMap<&str, f64> = BTreeMap::new();
    // Each robot's states in the coordinator's view, in order, with when each was first seen.
    let mut seen: BTreeMap<String, Vec<(RobotState, Instant)>> = BTreeMap::new();
    let mut next_poll = Instant::now();
    while killed_at.elapsed() < Duration::from_millis(3300) {
        let now = Instant::now();
        for (id, _) in local_starts {
            let (truth, powers) = local.world.body(&RobotId::new(id)?).context("no body")?;
            let speed = truth.velocity_floor.vx_m_per_s.hypot(truth.velocity_floor.vy_m_per_s);
            speed_at_kill.entry(id).or_insert(speed);
            if powers.iter().all(|power| *power == 0.0) {
                off_at.entry(id).or_insert(now);
            } else {
                off_at.remove(id);
            }
            if speed < STILL_M_PER_S {
                still_from.entry(id).or_insert(now);
            } else {
                still_from.remove(id);
            }
        }
        if now >= next_poll {
            next_poll = now + Duration::from_millis(20);
            if let Some(view) = view(&layout.api).await {
                for (id, robot) in view {
                    let states = seen.entry(id).or_default();
                    if states.last().is_none_or(|(state, _)| *state != robot.state) {
                        states.push((robot.state, Instant::now()));
                    }
                }
            }
        }
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    for (id, _) in local_starts {
        let off = off_at.get(id).context("motors never 0")?.saturating_duration_since(killed_at);
        let still = still_from.get(id).context("never still")?.saturating_duration_since(killed_at);
        println!(
            "router SIGKILL: {id} at {:.2} m/s: motors 0 {:.0} ms after the router died \
             (target {:.0} ms), still after {:.0} ms",
            speed_at_kill[id],
            ms(off),
            ms(WATCHDOG_AND_LOOP),
            ms(still)
        );
        anyhow::ensure!(speed_at_kill[id] > 0.3, "{id} was not cruising");
        anyhow::ensure!(off <= WATCHDOG_AND_LOOP + LOOPBACK_SLACK, "{id}: {:.0} ms", ms(off));
    }
    let ended = view(&layout.api).await.context("the coordinator does not answer")?;
    for id in &all {
        let states = &seen[id];
        let path: Vec<String> = states
            .iter()
            .map(|(state, at)| {
                format!("{} at {:+.0} ms", state_name(*state), ms_between(killed_at, *at))
            })
            .collect();
        println!("coordinator's view of {id} with the router gone: {}", path.join(" → "));
        anyhow::ensure!(
            states.last().is_some_and(|(state, _)| *state == RobotState::Offline),
            "{id} is not offline with the router gone: {path:?}"
        );
        anyhow::ensure!(
            states.iter().rev().nth(1).is_some_and(|(state, _)| *state == RobotState::Stale),
            "{id} went offline without being stale first: {path:?}"
        );
        let goal = ended[id].goal.as_ref().context("no goal")?;
        println!(
            "  its goal: {:?} ({})",
            goal.state,
            goal.reason.as_deref().unwrap_or("no reason")
        );
        anyhow::ensure!(
            goal.state == GoalState::Aborted
                && goal.reason.as_deref().is_some_and(|r| !r.is_empty()),
            "{id}'s goal {goal:?}"
        );
    }

    let back = router(&layout.endpoint)?;
    let back_at = back.started();
    layout.router = Some(back);
    wait_view(&layout.api, &all, Duration::from_secs(10)).await?;
    let online_s = back_at.elapsed().as_secs_f64();
    println!(
        "router back: every session reconnected by itself, {} robots online {online_s:.2} s after \
         the new router started (target 2 s)",
        all.len()
    );
    anyhow::ensure!(online_s <= 2.0, "the fleet was back online only after {online_s:.2} s");

    for handle in local.handles.drain(..) {
        handle.stop().await?;
    }
    local.world_stop.cancel();
    local.net.close().await?;
    layout.close().await
}

/// Agent churn: 20 `fleet robot` processes, 100 SIGKILL/restart cycles of random ones (a
/// seeded RNG; `FAULTS_SEED` picks the seed), goals given to random robots meanwhile. At the
/// end the view is exactly the 20, online, no duplicate flagged, every goal ended.
#[tokio::test(flavor = "multi_thread")]
async fn agent_churn_leaves_an_exact_fleet_view() -> anyhow::Result<()> {
    const ROBOTS: usize = 20;
    const CYCLES: usize = 100;
    let seed: u64 = std::env::var("FAULTS_SEED")
        .ok()
        .and_then(|seed| seed.parse().ok())
        .unwrap_or_else(rand::random);
    println!("agent churn: seed {seed} (FAULTS_SEED={seed} repeats it)");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let layout = Layout::start(&[]).await?;
    let radius_m = proto::RobotConfig::default().footprint_radius_m;
    let starts = sim_agent::start_poses(ROBOTS, FIELD_M, FIELD_M, radius_m)?;
    let ids: Vec<String> = (0..ROBOTS).map(|idx| format!("r{idx}")).collect();
    let mut robots: Vec<Option<FleetProcess>> = Vec::new();
    for (id, start) in ids.iter().zip(&starts) {
        robots.push(Some(robot_process(&layout.endpoint, id, *start)?));
    }
    let started = wait_view(&layout.api, &ids, START_TIMEOUT).await?;
    println!("agent churn: {ROBOTS} robot processes online after {:.1} s", started.as_secs_f64());

    let churn_started = Instant::now();
    let (mut goals_sent, mut restarts_exited) = (0u32, 0u32);
    for _ in 0..CYCLES {
        let victim = rng.random_range(0..ROBOTS);
        if rng.random_bool(0.5) {
            // A short goal for some robot: the coordinator may take it or refuse it (offline).
            let idx = rng.random_range(0..ROBOTS);
            let start = starts[idx];
            let goal = json!({"x_m": start.x_m + 0.1, "y_m": start.y_m, "heading_rad": 0.0});
            if layout.api.post(&format!("/api/robots/{}/goal", ids[idx]), &goal).await?.status
                == 202
            {
                goals_sent += 1;
            }
        }
        if let Some(old) = robots[victim].take() {
            old.kill()?;
        }
        tokio::time::sleep(Duration::from_millis(rng.random_range(0..150))).await;
        robots[victim] = Some(robot_process(&layout.endpoint, &ids[victim], starts[victim])?);
        tokio::time::sleep(Duration::from_millis(rng.random_range(0..100))).await;
    }
    let churn_s = churn_started.elapsed().as_secs_f64();
    let settled = wait_view(&layout.api, &ids, Duration::from_secs(20)).await;
    for robot in robots.iter_mut().flatten() {
        restarts_exited += u32::from(!robot.is_running());
    }
    let settled = settled?;
    anyhow::ensure!(restarts_exited == 0, "{restarts_exited} restarted robots exited");
    // Still exactly right past the offline timeout (1 s) and the duplicate-id window (2 s):
    // a view right only because the coordinator had not yet noticed a kill fails here.
    tokio::time::sleep(Duration::from_millis(2500)).await;
    if let Some(problem) = view_problem(&view(&layout.api).await.context("no view")?, &ids) {
        anyhow::bail!("2.5 s after it was right, the view is wrong: {problem}");
    }
    println!(
        "agent churn: {CYCLES} kill/restart cycles in {churn_s:.1} s, {goals_sent} goals taken; \
         the view was exactly the {ROBOTS}, online, {:.2} s after the last restart (and 2.5 s \
         later)",
        settled.as_secs_f64()
    );
    // No goal stays open: every one ends (the taken ones are 0.1 m).
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let view = view(&layout.api).await.context("no view")?;
        let open: Vec<String> = view
            .iter()
            .filter(|(_, robot)| robot.goal.as_ref().is_some_and(|goal| !goal.state.is_terminal()))
            .map(|(id, _)| id.clone())
            .collect();
        if open.is_empty() {
            break;
        }
        anyhow::ensure!(Instant::now() < deadline, "goals still open on {open:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let live = live_tokens(&layout.observer, "fleet/v1/robots/*/alive").await?;
    println!("agent churn: {live} live tokens, every goal ended");
    anyhow::ensure!(live == ROBOTS, "{live} live tokens for {ROBOTS} robots");
    anyhow::ensure!(view_problem(&view(&layout.api).await.context("no view")?, &ids).is_none());
    for robot in robots.into_iter().flatten() {
        robot.kill()?;
    }
    layout.close().await
}

/// SIGTERM to the coordinator mid-goal: every goal ends `aborted` with reason `shutdown`
/// (seen on the WebSocket), every robot gets a zero velocity and stands still, and the
/// process exits 0 within 2 s.
#[tokio::test(flavor = "multi_thread")]
async fn sigterm_to_the_coordinator_aborts_the_goals_and_stops_the_robots() -> anyhow::Result<()> {
    let ids = ["r0", "r1", "r2", "r3"];
    let all: Vec<String> = ids.iter().map(|id| (*id).to_owned()).collect();
    let mut layout = Layout::start(&ids).await?;
    let mut watches = BTreeMap::new();
    for id in ids {
        watches.insert(id, RobotWatch::subscribe(&layout.observer, id).await?);
    }
    wait_view(&layout.api, &all, START_TIMEOUT).await?;
    let ws = WsClient::connect(layout.http, None).await?;
    post_goals(&layout.api, &outward_goals(&sim_starts(&ids)?)).await?;
    tokio::time::sleep(Duration::from_millis(1000)).await;

    let term_at = Instant::now();
    let (status, took) =
        layout.coordinator.take().context("coordinator")?.terminate(Duration::from_secs(5)).await?;
    println!("coordinator SIGTERM: exit {status} after {:.0} ms (target 2000 ms)", ms(took));
    anyhow::ensure!(status.success(), "exit status {status}");
    anyhow::ensure!(took <= Duration::from_secs(2), "exit after {:.0} ms", ms(took));
    tokio::time::sleep(Duration::from_millis(800)).await;
    let history = ws.goal_history();
    for (id, watch) in &watches {
        let states = history.get(&RobotId::new(*id)?).cloned().unwrap_or_default();
        let aborted = ws.events().into_iter().rev().find_map(|event| match event {
            proto::FleetEvent::Goal { goal } if goal.robot_id.as_str() == *id => Some(goal),
            _ => None,
        });
        let aborted = aborted.context("no goal event")?;
        let stop_at = watch.first_stop_since(term_at).context("no zero velocity after SIGTERM")?;
        let still = standstill_at(&watch.truth.history(), stop_at).context("never still")?;
        println!(
            "  {id}: goal {:?} ({}), zero velocity {:.0} ms after SIGTERM, still {:.0} ms after it",
            aborted.state,
            aborted.reason.as_deref().unwrap_or("-"),
            ms(stop_at - term_at),
            ms(still - stop_at)
        );
        anyhow::ensure!(
            aborted.state == GoalState::Aborted && aborted.reason.as_deref() == Some("shutdown"),
            "{id}: {states:?}, last {aborted:?}"
        );
        anyhow::ensure!(still - stop_at <= Duration::from_millis(500), "{id} slow to stop");
    }
    layout.close().await
}

/// SIGTERM to a driven `fleet robot`: its last status shows every motor at 0 and the
/// watchdog idle, its liveliness token goes, and it exits 0, all within 1 s.
#[tokio::test(flavor = "multi_thread")]
async fn sigterm_to_a_robot_zeroes_its_motors_and_drops_its_token() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let observer = net.client().await?;
    let id = RobotId::new("t0")?;
    let status: Watch<RobotStatus> =
        Watch::subscribe(&observer, robot_key(&id, RobotTopic::Status)).await?;
    let token_gone: Arc<Mutex<Option<Instant>>> = Arc::default();
    let gone = token_gone.clone();
    let _alive = observer
        .liveliness()
        .declare_subscriber(robot_key(&id, RobotTopic::Alive))
        .callback(move |sample| {
            if sample.kind() == SampleKind::Delete {
                gone.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert(Instant::now());
            }
        })
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))?;
    let robot = robot_process(net.endpoint(), id.as_str(), Pose2::new(1.0, 1.0, 0.0))?;
    wait_until(START_TIMEOUT, "the robot's first status", || status.count() > 0).await?;
    let goals =
        GoalStream::start(observer.clone(), id.clone(), floor_goal(0.3, 0.0, 0.0), GOAL_PERIOD);
    status.wait_for(Duration::from_secs(5), "motors driven", |s| !motors_off(s)).await?;

    let term_at = Instant::now();
    let (exit, took) = robot.terminate(Duration::from_secs(5)).await?;
    let last_status = status.history().last().cloned().context("no status")?;
    wait_until(Duration::from_secs(2), "the token goes", || {
        token_gone.lock().unwrap_or_else(|p| p.into_inner()).is_some()
    })
    .await?;
    goals.stop().await?;
    let token_gone_at = *token_gone.lock().unwrap_or_else(|p| p.into_inner());
    let token_gone_at = token_gone_at.context("the token never went")?;
    println!(
        "robot SIGTERM: last status {:.0} ms after the signal, motors {:?}, watchdog {:?}; token \
         gone after {:.0} ms; exit {exit} after {:.0} ms (target 1000 ms)",
        ms_between(term_at, last_status.at),
        last_status.value.motor_powers,
        last_status.value.watchdog,
        ms_between(term_at, token_gone_at),
        ms(took)
    );
    anyhow::ensure!(exit.success(), "exit {exit}");
    anyhow::ensure!(took <= Duration::from_secs(1), "exit after {:.0} ms", ms(took));
    anyhow::ensure!(last_status.at >= term_at, "no status after the signal");
    anyhow::ensure!(motors_off(&last_status.value), "the last status shows motors running");
    anyhow::ensure!(
        token_gone_at.saturating_duration_since(term_at) <= Duration::from_secs(1),
        "the token outlived the signal by {:.0} ms",
        ms_between(term_at, token_gone_at)
    );
    anyhow::ensure!(live_tokens(&observer, &robot_key(&id, RobotTopic::Alive)).await? == 0);
    net.close().await
}
