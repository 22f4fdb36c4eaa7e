//! Playback: [`run`]`(config, session, shutdown)` republishes a recording's fleet keys onto
//! zenoh with the recorded timing, so a coordinator and its dashboard show the recorded fleet
//! as if it were live.
//!
//! What goes out, and what never does:
//! - only what robots publish (`pose`, `truth`, `status`, `contacts`, `ticks`); commands
//!   (`cmd_vel`, e-stops), the coordinator's channels and the Foxglove channels are never
//!   republished, so playing a recording can never drive a robot;
//! - every status with `replay: true` (the rest of it as recorded), so the coordinator
//!   refuses goals and teleop to played-back robots (409 `robot_is_replay`);
//! - a robot's samples only from its first recorded status on (earlier ones are held back
//!   and counted), so the fleet never sees a played-back robot before it is marked replay;
//! - a liveliness token `fleet/v1/robots/{id}/alive` per played-back robot, from that first
//!   status (and following the recorded presence), so the coordinator shows it online;
//! - never under the id of a robot that is live: before playback starts, the file is read
//!   once for the robots it would play (those with a status) and the live tokens are looked
//!   up; when every one of them is live, nothing can play and [`run`] fails at once
//!   ([`PlayError::AllLive`], naming the ids) instead of pacing through the whole recording;
//!   the others are refused from the start (reported, their samples skipped). An id that
//!   becomes live later is refused at its robot's first status, when its token is looked up
//!   again. With [`PlayConfig::id_prefix`] the recording plays under other ids (`replay_r0`),
//!   beside the live fleet. While played, the token is held, so a robot starting with the
//!   same id finds it taken.
//!
//! Samples go out at `speed` × the recorded pace (by `log_time`); a damaged or unfinished file
//! (a killed recorder's) plays up to its last complete chunk.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use proto::{RobotId, RobotTopic, parse_robot_key, robot_key};
use serde_json::Value;
use tokio_util::sync::CancellationToken;
use zenoh::Session;
use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::liveliness::LivelinessToken;

use crate::channels::Presence;
use crate::file::{FileError, ReadEnd, read_messages};

/// How long to look for a live robot's token before playing its id.
pub const LIVE_CHECK_TIMEOUT: Duration = Duration::from_millis(500);

/// What to play and how.
#[derive(Debug, Clone)]
pub struct PlayConfig {
    /// The recording.
    pub file: PathBuf,
    /// Playback speed: 1 is the recorded pace, 2 twice as fast.
    pub speed: f64,
    /// Start again from the beginning at the end, until shutdown.
    pub looped: bool,
    /// Play robot `r0` as `{prefix}r0` (keys and payloads), e.g. beside a live fleet.
    pub id_prefix: Option<String>,
}

impl PlayConfig {
    /// Plays `file` once at the recorded pace, under the recorded ids.
    pub fn new(file: impl Into<PathBuf>) -> Self {
        Self { file: file.into(), speed: 1.0, looped: false, id_prefix: None }
    }

    /// A speed that is a finite number > 0, and an id prefix that makes robot ids
    /// ([`PlayError::Config`]); [`run`] checks it too.
    pub fn validate(&self) -> Result<(), PlayError> {
        if !(self.speed.is_finite() && self.speed > 0.0) {
            return Err(PlayError::Config(format!(
                "the playback speed must be a number greater than 0, got {}",
                self.speed
            )));
        }
        if let Some(prefix) = &self.id_prefix {
            RobotId::new(format!("{prefix}r")).map_err(|error| {
                PlayError::Config(format!("id prefix {prefix:?} does not make robot ids: {error}"))
            })?;
        }
        Ok(())
    }
}

/// Why playback could not run.
#[derive(Debug, thiserror::Error)]
pub enum PlayError {
    /// The file could not be opened.
    #[error(transparent)]
    File(#[from] FileError),
    /// The configuration is invalid.
    #[error("{0}")]
    Config(String),
    /// The playback thread could not start or died.
    #[error("playback thread: {0}")]
    Thread(String),
    /// Every robot the recording would play is live on the network: nothing can play.
    #[error(
        "every robot of the recording is live on the network ({}): nothing to play under \
         their ids",
        ids.iter().map(RobotId::as_str).collect::<Vec<_>>().join(", ")
    )]
    AllLive {
        /// The ids they would have been played as, in order.
        ids: Vec<RobotId>,
    },
}

/// What a playback did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PlayReport {
    /// Samples published.
    pub published: u64,
    /// Times through the file.
    pub passes: u64,
    /// Robots played, under the ids they were played as.
    pub robots: Vec<RobotId>,
    /// Recorded robots not played because a live robot holds the id.
    pub refused_live: Vec<RobotId>,
    /// Samples held back because they came before their robot's first status.
    pub held_before_status: u64,
    /// Samples skipped because they did not parse as JSON objects.
    pub undecodable: u64,
    /// Where the file stopped being readable, for a damaged or unfinished file.
    pub damaged: Option<String>,
}

/// Plays the recording until its end (or forever with `looped`) or until `shutdown`.
/// The caller owns (and closes) `session`.
pub async fn run(
    config: PlayConfig,
    session: Session,
    shutdown: CancellationToken,
) -> Result<PlayReport, PlayError> {
    config.validate()?;
    // Fail on an unreadable file, or one that is not MCAP, now, not in the thread.
    crate::file::open_mcap(&config.file)?;
    let (stop, done_rx) = crate::spawn_worker("player", move |stop| {
        let mut player = Player::new(&config, &session, stop);
        player.refuse_live(&config)?;
        player.play(&config)
    })
    .map_err(|error| PlayError::Thread(error.to_string()))?;
    // The thread sees shutdown through `stop`, between two samples.
    let watcher = tokio::spawn(async move {
        shutdown.cancelled().await;
        stop.store(true, Ordering::Release);
    });
    let done = done_rx.await;
    watcher.abort();
    let report = done.map_err(|_| PlayError::Thread("the player panicked".into()))??;
    tracing::info!(?report, "playback finished");
    Ok(report)
}

/// One recorded robot during playback.
struct PlayedRobot {
    /// The id it is played as.
    id: Option<RobotId>,
    /// Its first status went out.
    started: bool,
    /// Not played: the id is live, or the prefix makes it invalid.
    refused: bool,
    token: Option<LivelinessToken>,
}

struct Player<'a> {
    session: &'a Session,
    stop: &'a AtomicBool,
    speed: f64,
    prefix: Option<String>,
    robots: BTreeMap<RobotId, PlayedRobot>,
    report: PlayReport,
}

impl<'a> Player<'a> {
    fn new(config: &PlayConfig, session: &'a Session, stop: &'a AtomicBool) -> Self {
        Self {
            session,
            stop,
            speed: config.speed,
            prefix: config.id_prefix.clone(),
            robots: BTreeMap::new(),
            report: PlayReport::default(),
        }
    }

    /// The robot the recording's `recorded_id` is played as (an entry made on first use).
    fn robot(&mut self, recorded_id: &RobotId) -> &mut PlayedRobot {
        let prefix = self.prefix.as_deref().unwrap_or("");
        self.robots.entry(recorded_id.clone()).or_insert_with(|| PlayedRobot {
            id: RobotId::new(format!("{prefix}{recorded_id}")).ok(),
            started: false,
            refused: false,
            token: None,
        })
    }

    /// Before playing: refuses every robot of the recording (one with a status) whose id is
    /// live now, and fails when that is all of them.
    fn refuse_live(&mut self, config: &PlayConfig) -> Result<(), PlayError> {
        let mut recorded = BTreeMap::new();
        read_messages(&config.file, |message| {
            if let Ok((id, RobotTopic::Status)) = parse_robot_key(&message.topic) {
                recorded.insert(id, ());
            }
            !self.stop.load(Ordering::Acquire)
        })?;
        let played: Vec<(RobotId, RobotId)> = recorded
            .into_keys()
            .filter_map(|recorded_id| {
                let id = self.robot(&recorded_id).id.clone()?;
                Some((recorded_id, id))
            })
            .collect();
        if played.is_empty() {
            return Ok(());
        }
        let live = self.live_ids();
        let taken: Vec<&(RobotId, RobotId)> =
            played.iter().filter(|(_, id)| live.contains(id)).collect();
        if taken.len() == played.len() {
            return Err(PlayError::AllLive { ids: played.into_iter().map(|(_, id)| id).collect() });
        }
        for (recorded_id, id) in taken {
            self.robot(recorded_id).refused = true;
            tracing::warn!(
                robot = %id,
                "a live robot holds this id: not played (play under other ids with an id prefix)"
            );
            self.report.refused_live.push(id.clone());
        }
        Ok(())
    }

    /// The ids whose liveliness token is up now, by one query over every robot's.
    fn live_ids(&self) -> std::collections::BTreeSet<RobotId> {
        let mut live = std::collections::BTreeSet::new();
        let all = proto::robot_wildcard(RobotTopic::Alive);
        let Ok(replies) = self.session.liveliness().get(&all).timeout(LIVE_CHECK_TIMEOUT).wait()
        else {
            return live;
        };
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result()
                && let Ok((id, RobotTopic::Alive)) = parse_robot_key(sample.key_expr().as_str())
            {
                live.insert(id);
            }
        }
        live
    }

    fn play(mut self, config: &PlayConfig) -> Result<PlayReport, PlayError> {
        loop {
            let published_before = self.report.published;
            let pass_start = Instant::now();
            let mut first_log_ns: Option<u64> = None;
            let end = read_messages(&config.file, |message| {
                let first = *first_log_ns.get_or_insert(message.log_time_ns);
                let offset_s = message.log_time_ns.saturating_sub(first) as f64 / 1e9;
                self.on_message(&message.topic, &message.data, pass_start, offset_s)
            })?;
            self.report.passes += 1;
            if let ReadEnd::Damaged(reason) = end {
                self.report.damaged = Some(reason);
            }
            let stopped = self.stop.load(Ordering::Acquire);
            if !config.looped || stopped || self.report.published == published_before {
                break;
            }
        }
        for robot in self.robots.values_mut() {
            if let Some(token) = robot.token.take()
                && let Err(error) = token.undeclare().wait()
            {
                tracing::debug!(%error, "undeclaring a played robot's token");
            }
        }
        Ok(self.report)
    }

    /// Handles one recorded message; `false` stops the pass (shutdown).
    fn on_message(&mut self, topic: &str, data: &[u8], pass_start: Instant, offset_s: f64) -> bool {
        let Ok((recorded_id, robot_topic)) = parse_robot_key(topic) else { return true };
        if robot_topic != RobotTopic::Alive && !robot_topic.published_by_robot() {
            return true;
        }
        // A refused robot's samples are skipped without waiting for their time.
        if self.robot(&recorded_id).refused {
            return true;
        }
        let target = pass_start + Duration::from_secs_f64(offset_s / self.speed);
        if !self.wait_until(target) {
            return false;
        }
        let robot = self.robot(&recorded_id);
        let Some(id) = robot.id.clone() else {
            robot.refused = true;
            tracing::warn!(robot = %recorded_id, "the id prefix makes this id too long; not played");
            return true;
        };
        if robot_topic == RobotTopic::Alive {
            self.on_presence(&recorded_id, &id, data);
            return true;
        }
        if !robot.started {
            if robot_topic != RobotTopic::Status {
                self.report.held_before_status += 1;
                return true;
            }
            if !self.start(&recorded_id, &id) {
                return true;
            }
        }
        let Some(payload) = rewrite(robot_topic, data, &id, self.prefix.as_deref()) else {
            self.report.undecodable += 1;
            return true;
        };
        let put = self
            .session
            .put(robot_key(&id, robot_topic), payload)
            .encoding(Encoding::APPLICATION_JSON);
        match put.wait() {
            Ok(()) => self.report.published += 1,
            Err(error) => tracing::debug!(%error, robot = %id, "replay publish failed"),
        }
        true
    }

    /// Checks that no live robot holds `id`, then takes its token. `false` if refused.
    fn start(&mut self, recorded_id: &RobotId, id: &RobotId) -> bool {
        let live = self.is_live(id);
        let Some(robot) = self.robots.get_mut(recorded_id) else { return false };
        if live {
            robot.refused = true;
            tracing::warn!(
                robot = %id,
                "a live robot holds this id: not played (play under other ids with an id prefix)"
            );
            self.report.refused_live.push(id.clone());
            return false;
        }
        robot.started = true;
        robot.token = declare_token(self.session, id);
        self.report.robots.push(id.clone());
        true
    }

    /// A recorded presence change: the played robot's token follows it once it started.
    fn on_presence(&mut self, recorded_id: &RobotId, id: &RobotId, data: &[u8]) {
        let Ok(presence) = serde_json::from_slice::<Presence>(data) else {
            self.report.undecodable += 1;
            return;
        };
        let session = self.session;
        let Some(robot) = self.robots.get_mut(recorded_id) else { return };
        if !robot.started {
            return;
        }
        match (presence.alive, robot.token.take()) {
            (true, None) => robot.token = declare_token(session, id),
            (true, Some(token)) => robot.token = Some(token),
            (false, Some(token)) => {
                if let Err(error) = token.undeclare().wait() {
                    tracing::debug!(%error, "undeclaring a played robot's token");
                }
            }
            (false, None) => {}
        }
    }

    fn is_live(&self, id: &RobotId) -> bool {
        let key = robot_key(id, RobotTopic::Alive);
        let Ok(replies) = self.session.liveliness().get(&key).timeout(LIVE_CHECK_TIMEOUT).wait()
        else {
            return false;
        };
        let mut live = false;
        while let Ok(reply) = replies.recv() {
            live |= reply.result().is_ok();
        }
        live
    }

    /// Sleeps until `target`, in short steps so that shutdown is seen; `false` on shutdown.
    fn wait_until(&self, target: Instant) -> bool {
        loop {
            if self.stop.load(Ordering::Acquire) {
                return false;
            }
            let now = Instant::now();
            if now >= target {
                return true;
            }
            std::thread::sleep((target - now).min(Duration::from_millis(50)));
        }
    }
}

fn declare_token(session: &Session, id: &RobotId) -> Option<LivelinessToken> {
    match session.liveliness().declare_token(robot_key(id, RobotTopic::Alive)).wait() {
        Ok(token) => Some(token),
        Err(error) => {
            tracing::warn!(%error, robot = %id, "declaring a played robot's token");
            None
        }
    }
}

/// The payload to republish: statuses marked `replay`, and with an id prefix the robot ids
/// (`robot_id`, and a contact's `other_robot_id`) renamed. Everything else as recorded.
/// `None` when a payload that must change is not a JSON object.
pub fn rewrite(
    topic: RobotTopic,
    data: &[u8],
    id: &RobotId,
    prefix: Option<&str>,
) -> Option<Vec<u8>> {
    if topic != RobotTopic::Status && prefix.is_none() {
        return Some(data.to_vec());
    }
    let mut value: Value = serde_json::from_slice(data).ok()?;
    let object = value.as_object_mut()?;
    if topic == RobotTopic::Status {
        object.insert("replay".into(), Value::Bool(true));
    }
    if let Some(prefix) = prefix {
        object.insert("robot_id".into(), Value::String(id.to_string()));
        if let Some(Value::String(other)) = object.get_mut("other_robot_id") {
            *other = format!("{prefix}{other}");
        }
    }
    serde_json::to_vec(&value).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{ContactEvent, Pose, RobotStatus};

    #[test]
    fn statuses_are_marked_and_other_samples_go_out_as_recorded() {
        let id = RobotId::new("r1").expect("id");
        let status = rewrite(RobotTopic::Status, RobotStatus::EXAMPLE_JSON.as_bytes(), &id, None)
            .expect("status");
        let status: RobotStatus = proto::decode(&status).expect("decodes");
        assert!(status.replay);
        let pose = rewrite(RobotTopic::Pose, Pose::EXAMPLE_JSON.as_bytes(), &id, None);
        assert_eq!(pose.as_deref(), Some(Pose::EXAMPLE_JSON.as_bytes()));
        assert_eq!(rewrite(RobotTopic::Status, b"[1]", &id, None), None);
    }

    #[test]
    fn a_prefix_renames_the_robot_and_the_robot_it_touched() {
        let id = RobotId::new("replay_r0").expect("id");
        let contact = rewrite(
            RobotTopic::Contacts,
            ContactEvent::EXAMPLE_JSON.as_bytes(),
            &id,
            Some("replay_"),
        )
        .expect("contact");
        let contact: ContactEvent = proto::decode(&contact).expect("decodes");
        assert_eq!(contact.robot_id.as_str(), "replay_r0");
        assert_eq!(contact.other_robot_id.as_ref().map(RobotId::as_str), Some("replay_r1"));
        let pose = rewrite(RobotTopic::Pose, Pose::EXAMPLE_JSON.as_bytes(), &id, Some("replay_"))
            .expect("pose");
        let renamed: Pose = proto::decode(&pose).expect("decodes");
        let recorded: Pose = proto::decode(Pose::EXAMPLE_JSON.as_bytes()).expect("decodes");
        assert_eq!(Pose { robot_id: recorded.robot_id.clone(), ..renamed }, recorded);
    }
}
