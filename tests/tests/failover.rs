//! Failover (issue 27): two `fleet coordinator` processes on one real PostgreSQL
//! (`--state-url`, a throw-away server from [`tests::postgres`]) are a leader and its standby,
//! with `fleet sim` robots behind a `fleet router` that outlives them both.
//!
//! - A SIGKILL of the leader mid-patrol: the standby leads within 2 s and the patrol goes
//!   on to its end, ending once.
//! - A SIGSTOP of the leader, the standby takes over, then a SIGCONT: the old leader knows it
//!   is deposed, and none of its commands is applied (the robots' counters show it).
//! - A SIGTERM of the leader: it hands over at once (its lease released).
//! - The database goes away: the leader stops leading, its robots stop by their watchdogs,
//!   writes are refused; it comes back and the fleet goes on.
//! - A schema from a newer version is refused.
//!
//! Needs PostgreSQL's server binaries (`apt-get install -y postgresql`; `.ci/run` installs
//! them). Build the binary first: `cargo build --workspace --bins`, then
//! `cargo test --workspace --test failover -- --nocapture`.

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{FleetEvent, MissionState, MissionStatus, RobotStatus};
use serde_json::{Value, json};
use tests::fleet::{Api, WsClient, poll_api};
use tests::postgres::TestPostgres;
use tests::process::{
    FleetProcess, client_of, coordinator_process, free_http_addr, sim_client, sim_ids as ids,
    wait_view,
};

/// `fleet coordinator` on the shared store `url`, a client of the router at `endpoint`.
fn coordinator(
    name: &str,
    endpoint: &str,
    http: SocketAddr,
    url: &str,
) -> anyhow::Result<FleetProcess> {
    coordinator_process(
        name,
        http,
        &["--state-url", url, "--mode", "client", "--connect", endpoint],
    )
}

/// Polls `probe` until it gives a value (a failed request is a `None`: a coordinator may be
/// down or taking over), at most `timeout`.
async fn until<T, F, Fut>(timeout: Duration, what: String, mut probe: F) -> anyhow::Result<T>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    poll_api(timeout, what, || {
        let probe = probe();
        async move { Ok(probe.await) }
    })
    .await
}

/// `GET /api/coordinator`.
async fn coordinator_info(api: &Api) -> anyhow::Result<Value> {
    let reply = api.get("/api/coordinator").await?;
    anyhow::ensure!(reply.status == 200, "GET /api/coordinator: {} {}", reply.status, reply.body);
    Ok(reply.body)
}

/// Waits until the coordinator's role is `role`; its info and how long it took.
async fn wait_role(api: &Api, role: &str, timeout: Duration) -> anyhow::Result<(Value, Duration)> {
    let started = Instant::now();
    let mut last = Value::Null;
    while started.elapsed() < timeout {
        if let Ok(info) = coordinator_info(api).await {
            if info["role"] == role {
                return Ok((info, started.elapsed()));
            }
            last = info;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    anyhow::bail!("not {role} within {:.1} s: {last}", timeout.as_secs_f64())
}

async fn mission(api: &Api, mission_id: u64) -> anyhow::Result<MissionStatus> {
    let reply = api.get(&format!("/api/missions/{mission_id}")).await?;
    anyhow::ensure!(reply.status == 200, "mission {mission_id}: {} {}", reply.status, reply.body);
    Ok(serde_json::from_value(reply.body)?)
}

async fn status(api: &Api, id: &str) -> anyhow::Result<RobotStatus> {
    api.robot(id).await?.status.with_context(|| format!("{id} has no status"))
}

/// A leader, its standby and `n` robots, on a fresh database.
struct Site {
    endpoint: String,
    _router: FleetProcess,
    _sim: FleetProcess,
    leader: Option<FleetProcess>,
    leader_api: Api,
    leader_http: SocketAddr,
    _standby: FleetProcess,
    standby_api: Api,
    standby_http: SocketAddr,
    /// Last: dropped after the coordinators, so none of them sees it go away.
    pg: TestPostgres,
}

impl Site {
    /// `None` (the test is skipped) without PostgreSQL, except under `CI=true`.
    async fn start(test: &str, robots: usize) -> anyhow::Result<Option<Site>> {
        let Some(pg) = TestPostgres::start_or_skip(test)? else { return Ok(None) };
        let url = pg.create_database("fleet_failover")?;
        let endpoint = transport::free_loopback_endpoint()?;
        let router = FleetProcess::spawn("router", &["router", "--listen", &endpoint])?;
        let sim = sim_client(&endpoint, robots)?;
        let (leader_http, standby_http) = (free_http_addr()?, free_http_addr()?);
        let leader = coordinator("coordinator A", &endpoint, leader_http, &url)?;
        let leader_api = Api::new(leader_http, None);
        let (info, took) = wait_role(&leader_api, "leader", Duration::from_secs(30)).await?;
        println!("A leads (epoch {}) {:.2} s after its start", info["epoch"], took.as_secs_f64());
        let standby = coordinator("coordinator B", &endpoint, standby_http, &url)?;
        let standby_api = Api::new(standby_http, None);
        let info = until(Duration::from_secs(30), "B stands by, naming A".into(), || async {
            let info = coordinator_info(&standby_api).await.ok()?;
            (info["role"] == "standby" && info["leader"]["api"] == leader_http.to_string())
                .then_some(info)
        })
        .await?;
        assert_eq!(info["store"]["kind"], "postgres", "{info}");
        wait_view(&leader_api, &ids(robots), Duration::from_secs(30)).await?;
        Ok(Some(Site {
            pg,
            endpoint,
            _router: router,
            _sim: sim,
            leader: Some(leader),
            leader_api,
            leader_http,
            _standby: standby,
            standby_api,
            standby_http,
        }))
    }

    fn leader(&self) -> anyhow::Result<&FleetProcess> {
        self.leader.as_ref().context("the leader is gone")
    }
}

fn patrol(rounds: u32) -> Value {
    json!({
        "waypoints": [{"x_m": 1.0, "y_m": 1.0}, {"x_m": 2.6, "y_m": 1.0}],
        "repeat": rounds,
    })
}

/// Starts a patrol on r0 through the leader and waits until it has reached a waypoint.
async fn patrol_under_way(api: &Api, rounds: u32) -> anyhow::Result<u64> {
    let reply = api.post("/api/robots/r0/mission", &patrol(rounds)).await?;
    anyhow::ensure!(reply.status == 202, "patrol: {} {}", reply.status, reply.body);
    let mission_id = reply.body["mission_id"].as_u64().context("mission_id")?;
    until(Duration::from_secs(30), format!("mission {mission_id} under way"), || async {
        let now = mission(api, mission_id).await.ok()?;
        (now.reached >= 1 && now.state == MissionState::Active).then_some(())
    })
    .await?;
    Ok(mission_id)
}

/// How many terminal events of `mission_id` the WebSocket delivered (distinct updates).
fn ends_seen(ws: &WsClient, mission_id: u64) -> usize {
    let mut seen = BTreeSet::new();
    for event in ws.events() {
        if let FleetEvent::Mission { mission } = event
            && mission.mission_id == mission_id
            && mission.state.is_terminal()
        {
            seen.insert(mission.updated_ms);
        }
    }
    seen.len()
}

/// The first failover case: SIGKILL of the leader mid-patrol. The standby served
/// reads all along, refused writes naming the leader, leads within 2 s of the kill, and the
/// patrol goes on to its end and ends once.
#[tokio::test(flavor = "multi_thread")]
async fn a_standby_leads_within_2_s_of_a_sigkill_and_the_patrol_goes_on_to_its_end()
-> anyhow::Result<()> {
    let Some(mut site) = Site::start("failover (SIGKILL)", 2).await? else { return Ok(()) };
    let mission_id = patrol_under_way(&site.leader_api, 3).await?;

    // The standby serves reads at once: the fleet and the leader's stored missions.
    wait_view(&site.standby_api, &ids(2), Duration::from_secs(10)).await?;
    let seen = until(Duration::from_secs(5), "the standby lists the patrol".into(), || async {
        mission(&site.standby_api, mission_id).await.ok()
    })
    .await?;
    assert_eq!(seen.state, MissionState::Active);
    // It refuses writes, naming the leader.
    let refused = site
        .standby_api
        .post("/api/robots/r1/goal", &json!({"x_m": 1.0, "y_m": 2.5, "heading_rad": 0.0}))
        .await?;
    assert_eq!(refused.status, 503, "{}", refused.body);
    assert_eq!(refused.body["error"], "not_leader", "{}", refused.body);
    let leader_http = site.leader_http.to_string();
    let message = refused.body["detail"].as_str().unwrap_or_default();
    assert!(message.contains(&leader_http), "the refusal names {leader_http}: {message}");

    let ws = WsClient::connect(site.standby_http, None).await?;
    let before = mission(&site.leader_api, mission_id).await?;
    let killed = Instant::now();
    site.leader.take().context("leader")?.kill()?;
    let (info, took) = wait_role(&site.standby_api, "leader", Duration::from_secs(5)).await?;
    let takeover_s = killed.elapsed().as_secs_f64();
    println!(
        "SIGKILL of A at waypoint {} round {}: B leads (epoch {}) {takeover_s:.2} s later",
        before.current_waypoint, before.round, info["epoch"]
    );
    assert!(takeover_s <= 2.0, "the standby led {takeover_s:.2} s after the kill (target 2 s)");
    let _ = took;

    let ended = until(Duration::from_secs(90), format!("mission {mission_id} ends"), || async {
        let now = mission(&site.standby_api, mission_id).await.ok()?;
        now.state.is_terminal().then_some(now)
    })
    .await?;
    assert_eq!(ended.state, MissionState::Succeeded, "{ended:?}");
    assert_eq!((ended.round, ended.reached), (3, 6), "every waypoint of every round: {ended:?}");
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(ends_seen(&ws, mission_id), 1, "the patrol ended exactly once");
    let epoch = info["epoch"].as_u64().context("epoch")?;
    for id in ids(2) {
        assert_eq!(status(&site.standby_api, &id).await?.coordinator_epoch, epoch, "{id}");
    }
    Ok(())
}

/// The second failover case: SIGSTOP of the leader (a long pause, a partition), the
/// standby takes over, then SIGCONT. The old leader knows it is deposed and commands
/// nothing; every command of its epoch that reaches a robot is refused and counted, and
/// none is applied; its writes are refused with 503 naming the new leader.
#[tokio::test(flavor = "multi_thread")]
async fn a_paused_leader_that_comes_back_after_a_takeover_drives_nothing() -> anyhow::Result<()> {
    let Some(site) = Site::start("failover (SIGSTOP)", 2).await? else { return Ok(()) };
    let old = coordinator_info(&site.leader_api).await?;
    let old_epoch = old["epoch"].as_u64().context("epoch")?;
    let old_name = old["name"].as_str().context("name")?.to_owned();
    let mission_id = patrol_under_way(&site.leader_api, 1000).await?;

    // Every cmd_vel on the wire, from here on.
    let session = client_of(&site.endpoint).await?;
    let commands = std::sync::Arc::new(std::sync::Mutex::new(Vec::<proto::VelocityGoal>::new()));
    let heard = commands.clone();
    let _cmd_sub = session
        .declare_subscriber(proto::robot_wildcard(proto::RobotTopic::CmdVel))
        .callback(move |sample| {
            if let Ok(goal) = proto::decode::<proto::VelocityGoal>(&sample.payload().to_bytes()) {
                heard.lock().unwrap_or_else(|p| p.into_inner()).push(goal);
            }
        })
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))?;

    site.leader()?.signal("STOP")?;
    let stopped = Instant::now();
    let (info, _) = wait_role(&site.standby_api, "leader", Duration::from_secs(5)).await?;
    let takeover_s = stopped.elapsed().as_secs_f64();
    let new_epoch = info["epoch"].as_u64().context("epoch")?;
    println!(
        "SIGSTOP of A (epoch {old_epoch}): B leads with epoch {new_epoch} {takeover_s:.2} s later"
    );
    assert!(takeover_s <= 2.0, "the standby led {takeover_s:.2} s after the stop");
    assert!(new_epoch > old_epoch);
    for id in ids(2) {
        let id = id.clone();
        until(Duration::from_secs(5), format!("{id} has seen epoch {new_epoch}"), || async {
            (status(&site.standby_api, &id).await.ok()?.coordinator_epoch == new_epoch)
                .then_some(())
        })
        .await?;
    }
    let stale_before: u64 = {
        let mut total = 0;
        for id in ids(2) {
            total += status(&site.standby_api, &id).await?.stale_epoch_commands;
        }
        total
    };
    let resumed = Instant::now();
    let heard_before = commands.lock().unwrap_or_else(|p| p.into_inner()).len();
    site.leader()?.signal("CONT")?;

    // The old leader finds itself deposed, and says so.
    let (_, took) = wait_role(&site.leader_api, "standby", Duration::from_secs(5)).await?;
    let info = until(Duration::from_secs(5), "A names B as the leader".into(), || async {
        let info = coordinator_info(&site.leader_api).await.ok()?;
        (info["role"] == "standby" && info["leader"]["epoch"] == new_epoch).then_some(info)
    })
    .await?;
    println!(
        "A after SIGCONT: a standby {:.2} s later, naming {} {:.2} s later",
        took.as_secs_f64(),
        info["leader"],
        resumed.elapsed().as_secs_f64()
    );
    let refused = site
        .leader_api
        .post("/api/robots/r1/goal", &json!({"x_m": 1.0, "y_m": 2.5, "heading_rad": 0.0}))
        .await?;
    assert_eq!(refused.status, 503, "{}", refused.body);
    assert_eq!(refused.body["error"], "not_leader", "{}", refused.body);
    let new_http = site.standby_http.to_string();
    assert!(
        refused.body["detail"].as_str().unwrap_or_default().contains(&new_http),
        "A's refusal names B: {}",
        refused.body
    );

    // What a deposed leader would send, as it would send it: its name, a fresh seq, its
    // epoch. The robot refuses it and counts it.
    let forged = proto::VelocityGoal {
        frame: proto::Frame::Robot,
        vx_m_per_s: 0.0,
        vy_m_per_s: 0.3,
        omega_rad_per_s: 0.0,
        ttl_ms: 500,
        seq: u64::MAX / 2,
        sender: old_name.clone(),
        stamp_ms: None,
        epoch: Some(old_epoch),
    };
    let r1_before = status(&site.standby_api, "r1").await?;
    session
        .put(
            proto::robot_key(&proto::RobotId::new("r1")?, proto::RobotTopic::CmdVel),
            proto::encode(&forged)?,
        )
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))?;
    tokio::time::sleep(Duration::from_secs(2)).await;

    let old_on_wire: Vec<proto::VelocityGoal> = commands.lock().unwrap_or_else(|p| p.into_inner())
        [heard_before..]
        .iter()
        .filter(|goal| goal.epoch == Some(old_epoch))
        .cloned()
        .collect();
    let mut stale_after = 0;
    for id in ids(2) {
        stale_after += status(&site.standby_api, &id).await?.stale_epoch_commands;
    }
    let r1_after = status(&site.standby_api, "r1").await?;
    println!(
        "after SIGCONT ({:.1} s): {} commands of epoch {old_epoch} on the wire (1 forged), {} refused by the robots",
        resumed.elapsed().as_secs_f64(),
        old_on_wire.len(),
        stale_after - stale_before
    );
    // Every old-epoch command that reached a robot was refused: none was applied.
    assert_eq!(stale_after - stale_before, old_on_wire.len() as u64, "{old_on_wire:?}");
    assert!(old_on_wire.iter().all(|goal| goal.sender == old_name));
    assert_eq!(
        r1_after.applied_goals, r1_before.applied_goals,
        "r1 (idle, not driven by the new leader) applied nothing"
    );
    // The patrol goes on under the new leader.
    let reached = mission(&site.standby_api, mission_id).await?.reached;
    until(Duration::from_secs(20), "the patrol goes on under B".into(), || async {
        (mission(&site.standby_api, mission_id).await.ok()?.reached > reached).then_some(())
    })
    .await?;
    session.close().await.map_err(|error| anyhow::anyhow!("{error}"))?;
    Ok(())
}

/// The database goes away: the leader stops leading when it cannot renew its lease (its
/// robots stop by their own watchdogs), writes get 503; the database comes back, a
/// coordinator leads again and the patrol goes on.
#[tokio::test(flavor = "multi_thread")]
async fn an_unreachable_database_stops_the_leader_and_its_robots() -> anyhow::Result<()> {
    let Some(mut site) = Site::start("failover (database away)", 1).await? else {
        return Ok(());
    };
    let mission_id = patrol_under_way(&site.leader_api, 1000).await?;
    site.pg.stop()?;
    let stopped = Instant::now();
    let (_, took) = wait_role(&site.leader_api, "standby", Duration::from_secs(5)).await?;
    println!("database stopped: A stops leading {:.2} s later", took.as_secs_f64());
    let refused = site
        .leader_api
        .post("/api/robots/r0/goal", &json!({"x_m": 1.0, "y_m": 2.5, "heading_rad": 0.0}))
        .await?;
    assert_eq!(refused.status, 503, "{}", refused.body);
    // Nothing commands r0 any more: its watchdog stops it.
    until(Duration::from_secs(3), "r0 stops".into(), || async {
        let robot = site.leader_api.robot("r0").await.ok()?;
        let status = robot.status?;
        let at_rest = status.motor_powers.iter().all(|p| *p == 0.0);
        (at_rest && status.watchdog == proto::WatchdogState::Idle).then_some(())
    })
    .await?;
    println!("r0 at rest {:.2} s after the database stopped", stopped.elapsed().as_secs_f64());

    site.pg.restart()?;
    let restarted = Instant::now();
    let led = until(Duration::from_secs(15), "a coordinator leads again".into(), || async {
        for (api, http) in
            [(&site.leader_api, site.leader_http), (&site.standby_api, site.standby_http)]
        {
            if coordinator_info(api).await.ok()?["role"] == "leader" {
                return Some(http);
            }
        }
        None
    })
    .await?;
    println!("database back: {led} leads {:.2} s later", restarted.elapsed().as_secs_f64());
    let api = Api::new(led, None);
    let reached = mission(&api, mission_id).await?.reached;
    until(Duration::from_secs(20), "the patrol goes on".into(), || async {
        (mission(&api, mission_id).await.ok()?.reached > reached).then_some(())
    })
    .await?;
    Ok(())
}

/// A SIGTERM of the leader stores its last state and expires its lease on the way out: the
/// standby leads at once, without waiting out the lease, and goes on with the patrol.
#[tokio::test(flavor = "multi_thread")]
async fn a_planned_shutdown_of_the_leader_hands_over_at_once() -> anyhow::Result<()> {
    let Some(mut site) = Site::start("failover (SIGTERM)", 1).await? else { return Ok(()) };
    let mission_id = patrol_under_way(&site.leader_api, 1000).await?;
    let leader = site.leader.take().context("leader")?;
    let sent = Instant::now();
    let (status, exited) = leader.terminate(Duration::from_secs(10)).await?;
    assert!(status.success(), "the leader exits cleanly: {status}");
    let (info, _) = wait_role(&site.standby_api, "leader", Duration::from_secs(5)).await?;
    let handover_s = sent.elapsed().as_secs_f64();
    println!(
        "SIGTERM of A: exited in {:.2} s, B leads (epoch {}) {handover_s:.2} s after the signal",
        exited.as_secs_f64(),
        info["epoch"]
    );
    // The lease lasts 1 s; a released one is taken at the standby's next try (every 0.2 s).
    assert!(
        handover_s < exited.as_secs_f64() + 0.6,
        "B led {handover_s:.2} s after the signal: the lease was not released"
    );
    let resumed = mission(&site.standby_api, mission_id).await?;
    assert_eq!(resumed.state, MissionState::Active, "the patrol goes on: {resumed:?}");
    let reached = resumed.reached;
    until(Duration::from_secs(20), "the patrol goes on under B".into(), || async {
        (mission(&site.standby_api, mission_id).await.ok()?.reached > reached).then_some(())
    })
    .await?;
    Ok(())
}

/// A database whose schema a newer coordinator wrote is refused, with a clear error.
#[tokio::test(flavor = "multi_thread")]
async fn a_newer_schema_in_the_database_is_refused() -> anyhow::Result<()> {
    let Some(pg) = TestPostgres::start_or_skip("failover (newer schema)")? else {
        return Ok(());
    };
    let url = pg.create_database("fleet_newer")?;
    pg.psql("fleet_newer", "CREATE TABLE fleet_schema (version integer NOT NULL); INSERT INTO fleet_schema VALUES (99);")?;
    let output = std::process::Command::new(tests::process::fleet_binary()?)
        .args(["coordinator", "--http", "127.0.0.1:0", "--state-url", &url, "--listen"])
        .arg(transport::free_loopback_endpoint()?)
        .env_remove("ZENOH_RUNTIME")
        .output()?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "refused: {stderr}");
    assert!(stderr.contains("schema version 99"), "the error says why: {stderr}");
    Ok(())
}
