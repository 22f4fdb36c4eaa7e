//! The live stream's subscriptions and encodings (issue 15), end to end: a coordinator and
//! four simulated robots on one client session, real zenoh on loopback, WebSocket clients of
//! `/api/ws` with query strings and `subscribe` messages, and `GET /api/robots` filters.
//!
//! - a client that asks for nothing gets every pose of every robot (contiguous `seq`s);
//! - `robots`, `truths=false` and `statuses=false` narrow the stream and its snapshot;
//! - `rate_hz` caps each robot's poses (latest wins) while `full_rate_robots` keep all;
//! - a `subscribe` message changes the subscription live, with a fresh snapshot;
//! - `encoding=cbor` and `encoding=msgpack` send binary frames of the same events;
//! - bad parameters are refused (HTTP 400 before the upgrade, an `error` frame after it).

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use proto::{FleetEvent, Pose};
use tests::fleet::{FleetOptions, TestFleet, WsClient};

const ROBOTS: usize = 4;
/// How long each client records.
const WINDOW: Duration = Duration::from_secs(3);
/// The robots' loop rate, Hz.
const LOOP_HZ: f64 = 40.0;

async fn fleet() -> anyhow::Result<TestFleet> {
    let options = FleetOptions { shared_robot_session: true, ..FleetOptions::default() };
    TestFleet::start_with(ROBOTS, options).await
}

/// The poses (or truths) of every `poses` event, per robot, in arrival order.
fn samples(events: &[FleetEvent], truths: bool) -> BTreeMap<String, Vec<Pose>> {
    let mut by_robot: BTreeMap<String, Vec<Pose>> = BTreeMap::new();
    for event in events {
        if let FleetEvent::Poses { poses, truths: truth_samples } = event {
            for pose in if truths { truth_samples } else { poses } {
                by_robot.entry(pose.robot_id.to_string()).or_default().push(pose.clone());
            }
        }
    }
    by_robot
}

/// The robots of the first snapshot.
fn snapshot_robots(events: &[FleetEvent]) -> Option<BTreeSet<String>> {
    events.iter().find_map(|event| match event {
        FleetEvent::Snapshot { fleet } => {
            Some(fleet.robots.iter().map(|view| view.robot_id.to_string()).collect())
        }
        _ => None,
    })
}

fn lagged(events: &[FleetEvent]) -> bool {
    events.iter().any(|event| matches!(event, FleetEvent::Lagged { .. }))
}

/// Seqs missing between consecutive poses of each robot.
fn gaps(by_robot: &BTreeMap<String, Vec<Pose>>) -> BTreeMap<String, u64> {
    by_robot
        .iter()
        .map(|(robot, poses)| {
            let missing = poses
                .windows(2)
                .map(|pair| pair[1].seq.saturating_sub(pair[0].seq).saturating_sub(1))
                .sum();
            (robot.clone(), missing)
        })
        .collect()
}

fn set(ids: &[&str]) -> BTreeSet<String> {
    ids.iter().map(|id| (*id).to_owned()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_default_client_gets_every_pose_and_filters_narrow_the_stream() -> anyhow::Result<()> {
    let fleet = fleet().await?;
    let addr = fleet.http_addr;
    let all = WsClient::connect(addr, None).await?;
    let narrow =
        WsClient::connect_with(addr, None, "robots=r1,r2*&truths=false&statuses=false").await?;
    let limited = WsClient::connect_with(addr, None, "rate_hz=5&full_rate_robots=r0").await?;
    tokio::time::sleep(WINDOW).await;
    let (all_events, narrow_events, limited_events) =
        (all.events(), narrow.events(), limited.events());

    // Every pose of every robot, in order, none missing.
    let every = samples(&all_events, false);
    assert_eq!(every.len(), ROBOTS, "poses of every robot: {:?}", every.keys());
    assert!(!lagged(&all_events), "the client kept up, yet got `lagged`");
    let missing = gaps(&every);
    assert!(missing.values().all(|n| *n == 0), "seq gaps per robot: {missing:?}");
    for (robot, poses) in &every {
        let rate_hz = poses.len() as f64 / WINDOW.as_secs_f64();
        assert!(
            rate_hz > 0.7 * LOOP_HZ,
            "{robot}: {rate_hz:.1} poses/s, every pose is {LOOP_HZ} Hz"
        );
    }
    assert!(!samples(&all_events, true).is_empty(), "truths are sent by default");
    assert!(
        all_events.iter().any(|e| matches!(e, FleetEvent::Status { .. })),
        "statuses by default"
    );

    // `robots=r1,r2*`, no truths, no statuses.
    assert_eq!(snapshot_robots(&narrow_events), Some(set(&["r1", "r2"])));
    let narrowed = samples(&narrow_events, false);
    assert_eq!(narrowed.keys().cloned().collect::<BTreeSet<_>>(), set(&["r1", "r2"]));
    assert_eq!(
        gaps(&narrowed).values().sum::<u64>(),
        0,
        "the subscribed robots' poses are all sent"
    );
    assert!(samples(&narrow_events, true).is_empty(), "truths=false, yet truths came");
    assert!(
        !narrow_events.iter().any(|e| matches!(e, FleetEvent::Status { .. })),
        "statuses=false, yet statuses came"
    );

    // `rate_hz=5` caps r1…r3; `full_rate_robots=r0` keeps every pose of r0.
    let rated = samples(&limited_events, false);
    assert_eq!(gaps(&rated).get("r0"), Some(&0), "r0 is at full rate");
    for (robot, poses) in &rated {
        let rate_hz = poses.len() as f64 / WINDOW.as_secs_f64();
        if robot == "r0" {
            assert!(rate_hz > 0.7 * LOOP_HZ, "r0 at full rate: {rate_hz:.1} Hz");
        } else {
            assert!((3.0..=6.0).contains(&rate_hz), "{robot} at rate_hz=5: {rate_hz:.2} Hz");
            // Latest wins: what is sent is a recent pose, not the first one held.
            let newest = every.get(robot).and_then(|p| p.last()).map_or(0, |p| p.seq);
            let last_sent = poses.last().map_or(0, |p| p.seq);
            assert!(
                newest.saturating_sub(last_sent) <= 16,
                "{robot}: sent seq {last_sent}, newest {newest}"
            );
        }
    }
    for (robot, truths) in samples(&limited_events, true) {
        let rate_hz = truths.len() as f64 / WINDOW.as_secs_f64();
        assert!(robot == "r0" || rate_hz <= 6.0, "{robot}'s truths at rate_hz=5: {rate_hz:.2} Hz");
    }
    for client in [&all, &narrow, &limited] {
        assert_eq!(client.undecodable(), 0);
    }
    drop((all, narrow, limited));
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn subscribe_changes_the_stream_live_and_binary_encodings_carry_the_same_events()
-> anyhow::Result<()> {
    let fleet = fleet().await?;
    let addr = fleet.http_addr;

    // Live: start with everything, then narrow to r3 without truths.
    let client = WsClient::connect(addr, None).await?;
    client
        .wait_for(Duration::from_secs(5), "a first pose batch", |e| {
            matches!(e, FleetEvent::Poses { .. })
        })
        .await?;
    client.send(r#"{"type":"subscribe","robots":["r3"],"truths":false}"#)?;
    client
        .wait_for(
            Duration::from_secs(5),
            "the snapshot of the new subscription",
            |event| matches!(event, FleetEvent::Snapshot { fleet } if fleet.robots.len() == 1),
        )
        .await?;
    let switched = client.events().len();
    tokio::time::sleep(Duration::from_secs(1)).await;
    let after: Vec<FleetEvent> = client.events().split_off(switched);
    let robots = samples(&after, false);
    assert_eq!(
        robots.keys().cloned().collect::<BTreeSet<_>>(),
        set(&["r3"]),
        "only r3 after subscribe"
    );
    assert!(samples(&after, true).is_empty(), "truths=false after subscribe");

    // A bad subscription: an error frame, the socket stays open, the old one stays.
    client.send(r#"{"type":"subscribe","rate_hz":0}"#)?;
    client
        .wait_for(Duration::from_secs(5), "an error frame", |e| {
            matches!(e, FleetEvent::Error { .. })
        })
        .await?;
    let before_more = client.events().len();
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(client.is_open());
    let more = samples(&client.events().split_off(before_more), false);
    assert_eq!(
        more.keys().cloned().collect::<BTreeSet<_>>(),
        set(&["r3"]),
        "the old subscription holds"
    );

    // CBOR and MessagePack: binary frames, decoded as the same events, every pose.
    for encoding in ["cbor", "msgpack"] {
        let binary = WsClient::connect_with(addr, None, &format!("encoding={encoding}")).await?;
        tokio::time::sleep(Duration::from_secs(1)).await;
        let events = binary.events();
        assert_eq!(binary.undecodable(), 0, "{encoding}: undecodable frames");
        assert_eq!(
            snapshot_robots(&events).map(|r| r.len()),
            Some(ROBOTS),
            "{encoding}: the snapshot"
        );
        let poses = samples(&events, false);
        assert_eq!(poses.len(), ROBOTS, "{encoding}: poses of every robot");
        assert_eq!(gaps(&poses).values().sum::<u64>(), 0, "{encoding}: every pose");
    }
    drop(client);
    fleet.stop().await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn bad_stream_parameters_are_refused_and_get_robots_filters() -> anyhow::Result<()> {
    let fleet = fleet().await?;
    let addr = fleet.http_addr;
    for query in [
        "rate_hz=0",
        "rate_hz=NaN",
        "rate_hz=1e9",
        "robots=r%201",
        "encoding=xml",
        "truths=maybe",
        "robots=r[",
        "speed=1",
    ] {
        let url = format!("ws://{addr}/api/ws?{query}");
        let refused = tokio_tungstenite::connect_async(&url).await;
        match refused {
            Err(tokio_tungstenite::tungstenite::Error::Http(response)) => {
                assert_eq!(response.status(), 400, "{query}: {response:?}");
            }
            other => panic!("{query}: expected HTTP 400, got {:?}", other.map(|(_, r)| r.status())),
        }
    }

    let online = fleet.api.get("/api/robots?state=online").await?;
    assert_eq!(online.status, 200);
    let ids = |body: &serde_json::Value| -> BTreeSet<String> {
        body.as_array()
            .map(|robots| {
                robots.iter().filter_map(|r| r["robot_id"].as_str().map(String::from)).collect()
            })
            .unwrap_or_default()
    };
    assert_eq!(ids(&online.body), set(&["r0", "r1", "r2", "r3"]));
    let offline = fleet.api.get("/api/robots?state=offline").await?;
    assert_eq!(ids(&offline.body), BTreeSet::new());
    let some = fleet.api.get("/api/robots?robots=r1,r3*").await?;
    assert_eq!(ids(&some.body), set(&["r1", "r3"]));
    for query in ["state=flying", "robots=r%201", "robots=r["] {
        let reply = fleet.api.get(&format!("/api/robots?{query}")).await?;
        assert_eq!(reply.status, 400, "{query}: {:?}", reply.body);
        assert_eq!(reply.body["error"], "invalid_query", "{query}: {:?}", reply.body);
    }
    let rejected = fleet.api.metric("fleet_rejected_inputs_total").await?;
    assert!(rejected >= 3.0, "rejections are counted: {rejected}");
    fleet.stop().await
}
