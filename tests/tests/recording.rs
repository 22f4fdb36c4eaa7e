//! Recording fleet sessions as MCAP, reading them back with the `mcap` crate, re-running the
//! odometry from the recorded ticks, and playing them into a coordinator: the real recorder
//! and player over real zenoh on loopback, with simulated robots running the robot service.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use base64::Engine;

use drive::Pose2;
use proto::{Pose, RobotTopic, robot_key};
use recorder::play::PlayConfig;
use recorder::record::{RecordConfig, RecordReport};
use serde_json::{Value, json};
use tests::fleet::TestFleet;
use tests::{
    GOAL_PERIOD, GoalStream, RobotHandle, SimRobotOptions, TestNet, Watch, floor_goal,
    spawn_sim_robot_with, wait_until, within,
};
use tokio_util::sync::CancellationToken;

/// A file of this test run in the temp dir.
fn temp_file(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("fleet-recording-{}-{name}.mcap", std::process::id()))
}

/// Robots `r0 … r{n-1}` publishing their ticks, at distinct start poses.
async fn spawn_robots(net: &TestNet, n: usize) -> anyhow::Result<Vec<RobotHandle>> {
    let mut robots = Vec::new();
    let footprint_radius_m = proto::RobotConfig::default().footprint_radius_m;
    let starts = sim_agent::start_poses(n, 3.66, 3.66, footprint_radius_m)?;
    for (robot_idx, start) in starts.into_iter().enumerate() {
        let options = SimRobotOptions {
            start_pose: start,
            publish_ticks: true,
            ..SimRobotOptions::new(&format!("r{robot_idx}"))?
        };
        robots.push(spawn_sim_robot_with(net, options).await?);
    }
    Ok(robots)
}

/// Records `config` on a client of `net` for `duration`, and returns the report.
async fn record_for(
    net: &TestNet,
    config: RecordConfig,
    duration: Duration,
) -> anyhow::Result<RecordReport> {
    let session = net.client().await?;
    let shutdown = CancellationToken::new();
    let recording = tokio::spawn(recorder::record::run(config, session, shutdown.clone()));
    tokio::time::sleep(duration).await;
    shutdown.cancel();
    Ok(within(Duration::from_secs(20), "the recorder finishing", recording).await???)
}

/// One message read back by the `mcap` crate.
#[derive(Debug, Clone)]
struct Message {
    topic: String,
    schema_name: String,
    schema_encoding: String,
    schema_data: Vec<u8>,
    message_encoding: String,
    log_time: u64,
    publish_time: u64,
    json: Value,
}

/// Every message of a complete file, and its summary, through the `mcap` crate alone.
fn read_back(path: &Path) -> anyhow::Result<(Vec<Message>, mcap::Summary)> {
    let bytes = std::fs::read(path)?;
    let summary = mcap::Summary::read(&bytes)?.ok_or_else(|| anyhow::anyhow!("no summary"))?;
    let mut messages = Vec::new();
    for message in mcap::MessageStream::new(&bytes)? {
        let message = message?;
        let schema = message.channel.schema.clone();
        messages.push(Message {
            topic: message.channel.topic.clone(),
            schema_name: schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
            schema_encoding: schema.as_ref().map(|s| s.encoding.clone()).unwrap_or_default(),
            schema_data: schema.as_ref().map(|s| s.data.to_vec()).unwrap_or_default(),
            message_encoding: message.channel.message_encoding.clone(),
            log_time: message.log_time,
            publish_time: message.publish_time,
            json: serde_json::from_slice(&message.data)?,
        });
    }
    Ok((messages, summary))
}

/// Four simulated robots (two of them driving in arcs) recorded for 5 s through the real
/// zenoh path, read back with the `mcap` crate: per-channel counts within 5 % of 40 Hz × 5 s
/// per robot, the schemas and their names, every FrameTransform's quaternion against the
/// recorded heading (1e-9), `publish_time ≤ log_time` (one machine, one clock), a summary with
/// chunk indexes; then the odometry re-run from the recorded ticks reproduces the live poses
/// and velocities to 1e-9. Fails if a channel, schema, derived message, time or tick is wrong
/// or lost.
#[tokio::test(flavor = "multi_thread")]
async fn four_robots_recorded_for_five_seconds_read_back_and_replay() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let robots = spawn_robots(&net, 4).await?;
    let driver = net.client().await?;
    let goals = [("r0", floor_goal(0.25, 0.1, 0.8)), ("r1", floor_goal(-0.1, 0.2, -0.6))].map(
        |(id, goal)| {
            let id = proto::RobotId::new(id).expect("id");
            GoalStream::start(driver.clone(), id, goal, GOAL_PERIOD)
        },
    );
    let path = temp_file("four");
    let config = RecordConfig { duration: None, ..RecordConfig::new(&path) };
    let report = record_for(&net, config, Duration::from_secs(5)).await;
    for stream in goals {
        stream.stop().await?;
    }
    for robot in robots {
        robot.stop().await?;
    }
    let report = report?;
    assert_eq!(report.dropped, 0, "{report:?}");
    assert_eq!(report.undecodable, 0, "{report:?}");
    assert_eq!(report.file.write_errors, 0, "{report:?}");

    let (messages, summary) = read_back(&path)?;
    assert!(!summary.chunk_indexes.is_empty(), "the summary indexes the chunks");
    let stats = summary.stats.as_ref().ok_or_else(|| anyhow::anyhow!("no statistics"))?;
    assert_eq!(stats.message_count, messages.len() as u64);

    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for message in &messages {
        let topic = match message.topic.as_str() {
            recorder::channels::TF_TOPIC => {
                format!("tf:{}", message.json["child_frame_id"].as_str().unwrap_or_default())
            }
            topic => topic.to_owned(),
        };
        *counts.entry(topic).or_default() += 1;
    }
    let expected = 40.0 * 5.0;
    for robot in ["r0", "r1", "r2", "r3"] {
        for topic in [
            format!("fleet/v1/robots/{robot}/pose"),
            format!("fleet/v1/robots/{robot}/truth"),
            format!("fleet/v1/robots/{robot}/ticks"),
            format!("/foxglove/{robot}/odometry"),
            format!("/foxglove/{robot}/truth"),
            format!("tf:{robot}"),
        ] {
            let count = counts.get(&topic).copied().unwrap_or(0) as f64;
            assert!(
                (count - expected).abs() <= 0.05 * expected,
                "{topic}: {count} messages in 5 s, expected {expected} ± 5 %"
            );
        }
        let statuses = counts.get(&format!("fleet/v1/robots/{robot}/status")).copied();
        assert!(statuses.unwrap_or(0) >= 9, "{robot}: 2 Hz of status, {statuses:?} in 5 s");
        assert!(counts.contains_key(&format!("/foxglove/{robot}/scene")), "{robot}: no scene");
        assert!(
            counts.contains_key(&format!("fleet/v1/robots/{robot}/alive")),
            "{robot}: presence"
        );
    }

    let schema_of = |topic: &str| {
        messages.iter().find(|message| message.topic == topic).map(|message| {
            let title = serde_json::from_slice::<Value>(&message.schema_data)
                .ok()
                .and_then(|schema| schema["title"].as_str().map(str::to_owned));
            (
                message.schema_name.as_str(),
                message.schema_encoding.as_str(),
                message.message_encoding.as_str(),
                title,
            )
        })
    };
    for (topic, name) in [
        ("fleet/v1/robots/r0/pose", "fleet.Pose"),
        ("fleet/v1/robots/r0/truth", "fleet.Pose"),
        ("fleet/v1/robots/r0/status", "fleet.RobotStatus"),
        ("fleet/v1/robots/r0/ticks", "fleet.Ticks"),
        ("fleet/v1/robots/r0/cmd_vel", "fleet.VelocityGoal"),
        ("fleet/v1/robots/r0/alive", "fleet.Presence"),
        ("/foxglove/tf", "foxglove.FrameTransform"),
        ("/foxglove/r0/odometry", "foxglove.PoseInFrame"),
        ("/foxglove/r0/scene", "foxglove.SceneUpdate"),
        ("/foxglove/site", "foxglove.SceneUpdate"),
    ] {
        let (schema_name, encoding, message_encoding, title) =
            schema_of(topic).ok_or_else(|| anyhow::anyhow!("no channel {topic}"))?;
        assert_eq!(schema_name, name, "{topic}");
        assert_eq!(encoding, "jsonschema", "{topic}");
        assert_eq!(message_encoding, "json", "{topic}");
        assert!(title.is_some(), "{topic}: the schema is a titled JSON Schema");
    }
    let scene = messages.iter().find(|m| m.topic == "/foxglove/r0/scene").map(|m| &m.json);
    let radius = scene.and_then(|scene| scene["entities"][0]["cylinders"][0]["size"]["x"].as_f64());
    assert_eq!(radius, Some(2.0 * 0.23), "the footprint comes from the status's config");

    // Every transform is derived from the pose received at the same instant.
    let poses: BTreeMap<(String, u64), Pose> = messages
        .iter()
        .filter(|m| m.schema_name == "fleet.Pose" && m.topic.ends_with("/pose"))
        .map(|m| {
            let pose: Pose = serde_json::from_value(m.json.clone()).expect("a recorded pose");
            ((pose.robot_id.to_string(), m.log_time), pose)
        })
        .collect();
    let mut transforms = 0;
    for message in messages.iter().filter(|m| m.topic == recorder::channels::TF_TOPIC) {
        let child = message.json["child_frame_id"].as_str().unwrap_or_default().to_owned();
        let pose = poses.get(&(child.clone(), message.log_time));
        let pose = pose.ok_or_else(|| anyhow::anyhow!("tf of {child} without its pose"))?;
        let rotation = &message.json["rotation"];
        let component = |name: &str| rotation[name].as_f64().unwrap_or(f64::NAN);
        let (sin, cos) = (pose.heading_rad / 2.0).sin_cos();
        for (name, expected) in [("x", 0.0), ("y", 0.0), ("z", sin), ("w", cos)] {
            assert!((component(name) - expected).abs() <= 1e-9, "{child}: q.{name}");
        }
        let yaw = 2.0 * component("z").atan2(component("w"));
        let wrapped = (yaw - pose.heading_rad).rem_euclid(std::f64::consts::TAU);
        assert!(wrapped.min(std::f64::consts::TAU - wrapped) <= 1e-9, "{child}: yaw {yaw}");
        assert_eq!(message.json["translation"]["x"].as_f64(), Some(pose.x_m));
        transforms += 1;
    }
    assert!(transforms >= 4 * 190, "{transforms} transforms");
    let turned = poses.values().filter(|pose| pose.robot_id.as_str() == "r0");
    assert!(turned.map(|pose| pose.heading_rad).fold(0.0_f64, f64::max) > 1.0, "r0 turned");

    for message in messages.iter().filter(|m| m.topic.starts_with("fleet/v1/")) {
        assert!(
            message.publish_time <= message.log_time,
            "{}: published at {} ns, received at {} ns",
            message.topic,
            message.publish_time,
            message.log_time
        );
        // A message with a stamp is published at its stamp; one without, when received.
        let stamp_ns = message.json["stamp_ms"].as_u64().map(|ms| ms * 1_000_000);
        let expected = stamp_ns.unwrap_or(message.log_time);
        assert_eq!(message.publish_time, expected, "{}: publish_time", message.topic);
    }

    for robot in ["r0", "r1"] {
        let id = proto::RobotId::new(robot)?;
        let run = recorder::replay::load_run(&path, &id)?;
        let config = run.config.clone().ok_or_else(|| anyhow::anyhow!("{robot}: no config"))?;
        let replay = recorder::replay::replay(&run, &config, drive::Integrator::Exact)?;
        assert!(replay.compared >= 190, "{robot}: {} loops compared", replay.compared);
        assert!(replay.max_position_diff_m <= 1e-9, "{robot}: {replay:?}");
        assert!(replay.max_heading_diff_rad <= 1e-9, "{robot}: {replay:?}");
        assert!(replay.max_velocity_diff <= 1e-9, "{robot}: {replay:?}");
        let seed = recorder::replay::replay(&run, &config, drive::Integrator::Seed)?;
        assert!(seed.max_position_diff_m > 1e-9, "{robot}: the integrator matters on arcs");
    }
    let _ = std::fs::remove_file(&path);
    net.close().await
}

/// The repository's example site `name`.
fn example_site(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/sites").join(name)
}

/// A Nav2 map (`map_server` YAML and PGM) in `dir`: 60 × 40 cells of 5 cm, origin (2, −1) m,
/// free but for an occupied wall, an occupied block and an unknown patch.
fn write_nav2_map(dir: &Path) -> anyhow::Result<PathBuf> {
    let (width, height) = (60, 40);
    let mut pgm = format!("P5\n{width} {height}\n255\n").into_bytes();
    for row in 0..height {
        for col in 0..width {
            pgm.push(match (col, row) {
                (0, _) | (_, 0) => 0,      // occupied: the top and left edges
                (10..=19, 5..=9) => 0,     // an occupied block near the top
                (30..=44, 20..=34) => 205, // unknown
                _ => 254,                  // free
            });
        }
    }
    std::fs::write(dir.join("floor.pgm"), pgm)?;
    let yaml = "image: floor.pgm\nresolution: 0.05\norigin: [2.0, -1.0, 0.0]\n\
                occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\nmode: trinary\n";
    let path = dir.join("floor.yaml");
    std::fs::write(&path, yaml)?;
    Ok(path)
}

/// Twice the signed area of a polygon given as `[x, y]` points.
fn twice_area(points: &[[f64; 2]]) -> f64 {
    (0..points.len())
        .map(|i| {
            let (a, b) = (points[i], points[(i + 1) % points.len()]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum()
}

/// The site as a recording carries it: the warehouse recorded through the real recorder on
/// zenoh and read back with the `mcap` crate alone has one `foxglove.SceneUpdate` on
/// `/foxglove/site` with the wall, every obstacle by name (its top face's triangles, read
/// from the message's indices, cover exactly the obstacle's area; its outline has the
/// obstacle's vertices), both keepout zones and the speed zone with its limit, and no grid;
/// a Nav2 map site has a `foxglove.Grid` on `/foxglove/map` whose cells, decoded from the
/// base64 data by the message's own field layout, are the site's grid cell for cell, at
/// the grid's origin, and the transform map → floor of the map's origin. Fails if an
/// obstacle, a zone, a cell or the map frame is missing or wrong.
#[tokio::test(flavor = "multi_thread")]
async fn recordings_carry_the_site_scene_and_the_map_grid() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let warehouse = Arc::new(site::load(&example_site("warehouse.yaml"))?);
    let path = temp_file("warehouse");
    let config = RecordConfig { site: warehouse.clone(), ..RecordConfig::new(&path) };
    let report = record_for(&net, config, Duration::from_millis(500)).await?;
    assert_eq!(report.file.write_errors, 0, "{report:?}");
    let (messages, _) = read_back(&path)?;
    let scenes: Vec<&Message> = messages.iter().filter(|m| m.topic == "/foxglove/site").collect();
    assert_eq!(scenes.len(), 1, "one site scene");
    let scene = scenes[0];
    assert_eq!(
        (
            scene.schema_name.as_str(),
            scene.schema_encoding.as_str(),
            scene.message_encoding.as_str()
        ),
        ("foxglove.SceneUpdate", "jsonschema", "json")
    );
    assert!(!messages.iter().any(|m| m.topic == "/foxglove/map"), "the warehouse has no grid");
    let entities = scene.json["entities"].as_array().cloned().unwrap_or_default();
    let entity = |id: &str| entities.iter().find(|e| e["id"] == id);
    let view = warehouse.view();
    assert_eq!(view.obstacles.len(), 14);
    for obstacle in &view.obstacles {
        let id = format!("obstacle/{}", obstacle.name);
        let drawn = entity(&id).ok_or_else(|| anyhow::anyhow!("no {id} in the scene"))?;
        let metadata = drawn["metadata"].as_array().cloned().unwrap_or_default();
        assert!(
            metadata.iter().any(|kv| kv["key"] == "name" && kv["value"] == obstacle.name.as_str()),
            "{id}: {metadata:?}"
        );
        let outline: Vec<[f64; 2]> = drawn["lines"][0]["points"]
            .as_array()
            .map(|points| {
                points
                    .iter()
                    .map(|p| {
                        [p["x"].as_f64().unwrap_or(f64::NAN), p["y"].as_f64().unwrap_or(f64::NAN)]
                    })
                    .collect()
            })
            .unwrap_or_default();
        assert_eq!(outline, obstacle.polygon, "{id}: its outline");
        // The top face: the triangles whose three points are all at the top.
        let triangles = &drawn["triangles"][0];
        let points = triangles["points"].as_array().cloned().unwrap_or_default();
        let indices: Vec<usize> = triangles["indices"]
            .as_array()
            .map(|indices| indices.iter().filter_map(|i| i.as_u64()).map(|i| i as usize).collect())
            .unwrap_or_default();
        let top_z = points.iter().filter_map(|p| p["z"].as_f64()).fold(f64::NEG_INFINITY, f64::max);
        let mut top_area = 0.0;
        for triangle in indices.chunks(3) {
            let corners: Vec<&Value> = triangle.iter().filter_map(|&i| points.get(i)).collect();
            anyhow::ensure!(corners.len() == 3, "{id}: a triangle's index is out of range");
            if corners.iter().all(|p| p["z"].as_f64() == Some(top_z)) {
                let xy: Vec<[f64; 2]> = corners
                    .iter()
                    .map(|p| {
                        [p["x"].as_f64().unwrap_or(f64::NAN), p["y"].as_f64().unwrap_or(f64::NAN)]
                    })
                    .collect();
                let area = 0.5 * twice_area(&xy);
                assert!(area > 0.0, "{id}: a top triangle is not counter-clockwise");
                top_area += area;
            }
        }
        let expected = 0.5 * twice_area(&obstacle.polygon);
        assert!((top_area - expected).abs() < 1e-9, "{id}: filled {top_area} m², is {expected} m²");
    }
    for zone in &view.keepout {
        let id = format!("keepout/{}", zone.name);
        let drawn = entity(&id).ok_or_else(|| anyhow::anyhow!("no {id} in the scene"))?;
        let colour = &drawn["triangles"][0]["color"];
        assert!(
            colour["r"].as_f64() > Some(0.8) && colour["a"].as_f64() < Some(0.6),
            "{id}: {colour}"
        );
    }
    let zone = entity("speed_zone/aisle-A1").ok_or_else(|| anyhow::anyhow!("no speed zone"))?;
    assert_eq!(zone["texts"][0]["text"], "aisle-A1 ≤ 0.3 m/s");
    let wall = entity("wall").ok_or_else(|| anyhow::anyhow!("no wall"))?;
    assert_eq!(wall["lines"][0]["points"][2], json!({"x": 30.0, "y": 20.0, "z": 0.0}));
    assert_eq!(entities.len(), 1 + 14 + 2 + 1, "wall, obstacles and zones, nothing else");
    let _ = std::fs::remove_file(&path);

    let dir = tempfile::tempdir()?;
    let map_site = Arc::new(site::load(&write_nav2_map(dir.path())?)?);
    let grid_view = map_site.view().grid.ok_or_else(|| anyhow::anyhow!("the map has no grid"))?;
    let expected = grid_view.cells().ok_or_else(|| anyhow::anyhow!("the grid's runs"))?;
    for value in [0, 100, -1] {
        assert!(expected.contains(&value), "the test map has cells of {value}");
    }
    let path = temp_file("nav2");
    let config = RecordConfig { site: map_site.clone(), ..RecordConfig::new(&path) };
    record_for(&net, config, Duration::from_millis(500)).await?;
    let (messages, _) = read_back(&path)?;
    let grids: Vec<&Message> = messages.iter().filter(|m| m.topic == "/foxglove/map").collect();
    assert_eq!(grids.len(), 1, "one grid");
    let grid = grids[0];
    assert_eq!(
        (grid.schema_name.as_str(), grid.message_encoding.as_str()),
        ("foxglove.Grid", "json")
    );
    let schema: Value = serde_json::from_slice(&grid.schema_data)?;
    assert_eq!(schema["title"], "foxglove.Grid");
    assert_eq!(schema["properties"]["data"]["contentEncoding"], "base64");
    let message = &grid.json;
    assert_eq!(message["frame_id"], "floor");
    assert_eq!(message["column_count"].as_u64(), Some(u64::from(grid_view.width)));
    assert_eq!(message["cell_size"], json!({"x": 0.05, "y": 0.05}));
    let origin = &message["pose"]["position"];
    assert_eq!(
        (origin["x"].as_f64(), origin["y"].as_f64()),
        (Some(grid_view.origin_m[0]), Some(grid_view.origin_m[1]))
    );
    let occupancy = message["fields"]
        .as_array()
        .and_then(|fields| fields.iter().find(|f| f["name"] == "occupancy"))
        .ok_or_else(|| anyhow::anyhow!("no occupancy field: {}", message["fields"]))?;
    assert_eq!(occupancy["type"], 2, "INT8");
    let offset = occupancy["offset"].as_u64().unwrap_or(u64::MAX) as usize;
    let cell_stride = message["cell_stride"].as_u64().unwrap_or(0) as usize;
    let row_stride = message["row_stride"].as_u64().unwrap_or(0) as usize;
    let data = base64::engine::general_purpose::STANDARD
        .decode(message["data"].as_str().unwrap_or_default())?;
    assert_eq!(data.len(), row_stride * grid_view.height as usize, "rows × row stride");
    let mut cells = Vec::with_capacity(expected.len());
    for row in 0..grid_view.height as usize {
        for col in 0..grid_view.width as usize {
            cells.push(data[row * row_stride + col * cell_stride + offset] as i8);
        }
    }
    assert_eq!(cells, expected, "the recorded grid's cells are the site's");
    let map_tf = messages
        .iter()
        .find(|m| m.topic == recorder::channels::TF_TOPIC && m.json["child_frame_id"] == "floor")
        .ok_or_else(|| anyhow::anyhow!("no map → floor transform"))?;
    assert_eq!(map_tf.json["parent_frame_id"], "map");
    let [x, y] = map_site.map_origin_m();
    assert_eq!(map_tf.json["translation"], json!({"x": x, "y": y, "z": 0.0}));
    assert_eq!((x, y), (2.0, -1.0), "the map's origin");
    let _ = std::fs::remove_file(&path);
    net.close().await
}

/// A recording of two driven robots played into a coordinator: the REST poses equal the
/// recorded ones (same seq), statuses say `replay`, goals and teleop to a played-back robot
/// get 409 `robot_is_replay`, commands are never republished, and a robot id that is live is
/// not played (its live robot still takes goals). Fails if playback loses or alters samples,
/// marks nothing, or lets a command through.
#[tokio::test(flavor = "multi_thread")]
async fn a_recording_played_into_a_coordinator_is_shown_and_refuses_commands() -> anyhow::Result<()>
{
    let net = TestNet::start().await?;
    let robots = spawn_robots(&net, 2).await?;
    let driver = net.client().await?;
    let id0 = proto::RobotId::new("r0")?;
    let goals =
        GoalStream::start(driver.clone(), id0.clone(), floor_goal(0.2, 0.0, 0.5), GOAL_PERIOD);
    let path = temp_file("play");
    let report = record_for(&net, RecordConfig::new(&path), Duration::from_secs(3)).await;
    goals.stop().await?;
    for robot in robots {
        robot.stop().await?;
    }
    report?;
    net.close().await?;
    let (recorded, _) = read_back(&path)?;
    let recorded_poses: BTreeMap<u64, Pose> = recorded
        .iter()
        .filter(|m| m.topic == "fleet/v1/robots/r0/pose")
        .filter_map(|m| serde_json::from_value::<Pose>(m.json.clone()).ok())
        .map(|pose| (pose.seq, pose))
        .collect();
    assert!(recorded_poses.len() > 100);

    // A fleet where r1 is live: the recording's r1 must not be played.
    let mut fleet = TestFleet::start(0).await?;
    fleet.spawn("r1", Pose2::new(2.5, 2.5, 0.0)).await?;
    let observer = fleet.net.client().await?;
    let cmd_vel: Watch<proto::VelocityGoal> =
        Watch::subscribe(&observer, robot_key(&id0, RobotTopic::CmdVel)).await?;
    let player_session = fleet.net.client().await?;
    let shutdown = CancellationToken::new();
    let playing =
        tokio::spawn(recorder::play::run(PlayConfig::new(&path), player_session, shutdown.clone()));
    let view = fleet.wait_state("r0", "online", Duration::from_secs(10)).await?;
    assert!(view.status.as_ref().is_some_and(|status| status.replay), "{view:?}");
    let mut matched = 0;
    for _ in 0..5 {
        let view = fleet.api.robot("r0").await?;
        let pose = view.pose.ok_or_else(|| anyhow::anyhow!("r0 has no pose"))?;
        let recorded = recorded_poses.get(&pose.seq);
        let recorded = recorded.ok_or_else(|| anyhow::anyhow!("seq {} not recorded", pose.seq))?;
        assert_eq!(pose.robot_id, recorded.robot_id);
        for (name, got, want) in [
            ("x_m", pose.x_m, recorded.x_m),
            ("y_m", pose.y_m, recorded.y_m),
            ("heading_rad", pose.heading_rad, recorded.heading_rad),
            ("vx_m_per_s", pose.vx_m_per_s, recorded.vx_m_per_s),
            ("omega_rad_per_s", pose.omega_rad_per_s, recorded.omega_rad_per_s),
        ] {
            assert!((got - want).abs() <= 1e-12, "seq {}: {name} {got} vs {want}", pose.seq);
        }
        matched += 1;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(matched, 5);

    let goal = json!({"x_m": 1.0, "y_m": 1.0, "heading_rad": 0.0});
    let refused = fleet.api.post("/api/robots/r0/goal", &goal).await?;
    assert_eq!((refused.status, refused.body["error"].as_str()), (409, Some("robot_is_replay")));
    let teleop = json!({"frame": "robot", "vx_m_per_s": 0.1, "vy_m_per_s": 0.0, "omega_rad_per_s": 0.0, "ttl_ms": 200});
    let refused = fleet.api.post("/api/robots/r0/velocity", &teleop).await?;
    assert_eq!((refused.status, refused.body["error"].as_str()), (409, Some("robot_is_replay")));
    fleet.api.post_goal("r1", json!({"x_m": 2.0, "y_m": 2.5, "heading_rad": 0.0})).await?;
    let live_r1 = fleet.api.robot("r1").await?;
    assert!(live_r1.status.is_some_and(|status| !status.replay), "the live r1 stays live");

    let report = within(Duration::from_secs(15), "the playback ending", playing).await???;
    assert_eq!(report.robots.iter().map(|id| id.as_str()).collect::<Vec<_>>(), ["r0"]);
    assert_eq!(report.refused_live.iter().map(|id| id.as_str()).collect::<Vec<_>>(), ["r1"]);
    assert_eq!(report.damaged, None);
    assert_eq!(cmd_vel.count(), 0, "the recorded cmd_vel of r0 was republished");
    let _ = std::fs::remove_file(&path);
    drop(shutdown);
    fleet.stop().await
}

/// A recorder writing to a full disk (`/dev/full`) reports the error once and counts what it
/// loses, while the robot it records keeps publishing at its rate. Fails if the recorder
/// stops the fleet, blocks, or hides the error.
#[tokio::test(flavor = "multi_thread")]
async fn a_full_disk_is_reported_and_the_fleet_goes_on() -> anyhow::Result<()> {
    let net = TestNet::start().await?;
    let robots = spawn_robots(&net, 1).await?;
    let observer = net.client().await?;
    let poses: Watch<Pose> =
        Watch::subscribe(&observer, robot_key(robots[0].id(), RobotTopic::Pose)).await?;
    let config = RecordConfig {
        flush_interval: Duration::from_millis(200),
        ..RecordConfig::new("/dev/full")
    };
    let before = poses.count();
    let report = record_for(&net, config, Duration::from_secs(2)).await?;
    let after = poses.count();
    assert_eq!(report.file.write_errors, 1, "{report:?}");
    assert!(report.file.lost > 0, "{report:?}");
    assert!(after - before >= 76, "the robot published {} poses in 2 s", after - before);
    wait_until(Duration::from_secs(2), "poses after the recorder stopped", || {
        poses.count() > after
    })
    .await?;
    for robot in robots {
        robot.stop().await?;
    }
    net.close().await
}
