//! Where the fleet's durable state lives ([`crate::fleet::durable`]): one interface,
//! [`Store`], with two implementations: the embedded [`SqliteStore`], a single SQLite file in
//! a state directory, and [`crate::postgres::PostgresStore`], a PostgreSQL database shared by
//! a leader and its standby (failover). Both keep the same rows.
//!
//! Why SQLite: it is the embedded store whose crash safety is best understood (atomic
//! commits through its write-ahead log, tested against power loss), it compiles into the
//! binary (`rusqlite`'s `bundled`: nothing to install), its file is readable with the
//! `sqlite3` shell, and a corrupt or truncated file is detected rather than half-read.
//!
//! The file: `fleet-state.sqlite3`, WAL journal, `synchronous = FULL` (a commit is on disk
//! before the API answers: it survives a SIGKILL and a power cut), held with an exclusive
//! lock (a second coordinator on the same directory is refused). Its schema is versioned by
//! `PRAGMA user_version` and migrated forward in one transaction at start-up; a file from a
//! newer version is refused. Rows hold JSON bodies:
//!
//! | table      | key                  | body                                   |
//! |------------|----------------------|----------------------------------------|
//! | `meta`     | `id = 1`             | [`FleetMeta`]: fleet e-stop, next ids, queue order |
//! | `missions` | `mission_id`         | `MissionStatus`, as the API shows it    |
//! | `robots`   | `robot_id`           | [`RobotRecord`]: goal, parking, e-stop, mission |
//!
//! The event loop commits a [`Changes`] batch through a [`StoreHandle`] (a thread of its
//! own: the loop's runtime never waits on the disk in a worker) before it answers the API
//! or lets the change out.

use std::path::{Path, PathBuf};

use rusqlite::{Connection, OpenFlags, TransactionBehavior, params};
use tokio::sync::oneshot;

use crate::fleet::durable::{Changes, FleetImage, FleetMeta, RobotRecord};

/// The state file's name inside the state directory.
pub const STATE_FILE: &str = "fleet-state.sqlite3";

/// Schema migrations, in order: version `n` is `MIGRATIONS[..n]` applied.
const MIGRATIONS: &[&str] = &["
    CREATE TABLE meta (id INTEGER PRIMARY KEY CHECK (id = 1), body TEXT NOT NULL);
    CREATE TABLE missions (mission_id INTEGER PRIMARY KEY, body TEXT NOT NULL);
    CREATE TABLE robots (robot_id TEXT PRIMARY KEY, body TEXT NOT NULL);
"];

/// The schema version this build writes.
pub const SCHEMA_VERSION: usize = MIGRATIONS.len();

/// What went wrong with the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The state directory or file could not be created or opened.
    #[error("cannot open the state file {path}: {source}")]
    Open {
        /// The file (or directory).
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// Another coordinator holds the state file.
    #[error("the state file {path} is in use by another coordinator")]
    Locked {
        /// The file.
        path: PathBuf,
    },
    /// The file is not a readable state file (truncated, corrupt, not SQLite).
    #[error("the state file {path} is corrupt: {detail}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What was found.
        detail: String,
    },
    /// The database cannot be reached or refused a statement (PostgreSQL).
    #[error("the state database {location}: {source}")]
    Database {
        /// The database, without its password.
        location: String,
        /// Why.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// This coordinator does not hold the shared store's lease (any longer): its change was
    /// not written (failover: the store fences a deposed leader's writes).
    #[error("not written to {location}: this coordinator does not lead (the lease is {holder})")]
    NotLeader {
        /// The database.
        location: String,
        /// Who holds the lease, or `expired`.
        holder: String,
    },
    /// The file was written by a newer version.
    #[error(
        "the state file {path} has schema version {found}, newer than this coordinator's {supported}; run a newer coordinator"
    )]
    NewerSchema {
        /// The file.
        path: PathBuf,
        /// Its version.
        found: i64,
        /// This build's.
        supported: usize,
    },
    /// A write failed (disk full, I/O error): the change is not stored.
    #[error("writing the state file {path} failed: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: rusqlite::Error,
    },
    /// The store's thread is gone.
    #[error("the store has stopped")]
    Stopped,
}

/// What the store is, for `GET /api/coordinator` and logs.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, utoipa::ToSchema)]
pub struct StoreInfo {
    /// `sqlite` or `postgres`.
    pub kind: &'static str,
    /// Where: the file, or the database's URL without its password.
    pub location: String,
    /// The schema version.
    pub schema_version: usize,
}

/// The one interface of the fleet's stores.
pub trait Store: Send + 'static {
    /// Everything stored (an empty image for a new store).
    fn load(&mut self) -> Result<FleetImage, StoreError>;
    /// Writes `changes` in one transaction: all of them or none. `epoch`: the epoch the
    /// writer leads with on a shared store, which refuses the write unless that is its live
    /// lease's ([`crate::leadership`]); `None` for a store of one coordinator.
    fn commit(&mut self, changes: &Changes, epoch: Option<u64>) -> Result<(), StoreError>;
    /// What and where the store is.
    fn info(&self) -> StoreInfo;
}

/// The embedded store: one SQLite file in a state directory.
#[derive(Debug)]
pub struct SqliteStore {
    connection: Connection,
    path: PathBuf,
}

impl SqliteStore {
    /// Opens (creating them if needed) the state directory `dir` and its state file, takes
    /// the file's lock, checks it and migrates its schema.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir)
            .map_err(|source| StoreError::Open { path: dir.to_owned(), source })?;
        if !dir.is_dir() {
            let source = std::io::Error::new(std::io::ErrorKind::NotADirectory, "not a directory");
            return Err(StoreError::Open { path: dir.to_owned(), source });
        }
        let path = dir.join(STATE_FILE);
        let flags = OpenFlags::SQLITE_OPEN_READ_WRITE
            | OpenFlags::SQLITE_OPEN_CREATE
            | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let connection = Connection::open_with_flags(&path, flags)
            .map_err(|error| classify(&path, error, Phase::Open))?;
        let mut store = SqliteStore { connection, path };
        store.prepare()?;
        Ok(store)
    }

    /// The state file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Caps the file at `pages` pages (SQLite's `max_page_count`): writes past it fail as on
    /// a full disk. For tests of that fault.
    pub fn limit_pages(&self, pages: u64) -> Result<(), StoreError> {
        self.connection
            .pragma_update(None, "max_page_count", pages)
            .map_err(|error| classify(&self.path, error, Phase::Write))
    }

    fn prepare(&mut self) -> Result<(), StoreError> {
        let path = self.path.clone();
        let connection = &mut self.connection;
        let check = |error| classify(&path, error, Phase::Open);
        connection.busy_timeout(std::time::Duration::from_millis(500)).map_err(check)?;
        connection.pragma_update(None, "locking_mode", "EXCLUSIVE").map_err(check)?;
        // The first read tells a file that is not a database; WAL then needs the lock.
        let mode: String =
            connection.pragma_query_value(None, "journal_mode", |row| row.get(0)).map_err(check)?;
        if mode != "wal" {
            connection
                .pragma_update_and_check(None, "journal_mode", "WAL", |_| Ok(()))
                .map_err(check)?;
        }
        connection.pragma_update(None, "synchronous", "FULL").map_err(check)?;
        let verdict: String =
            connection.pragma_query_value(None, "quick_check", |row| row.get(0)).map_err(check)?;
        if verdict != "ok" {
            return Err(StoreError::Corrupt { path: path.clone(), detail: verdict });
        }
        let transaction =
            connection.transaction_with_behavior(TransactionBehavior::Exclusive).map_err(check)?;
        let version: i64 = transaction
            .pragma_query_value(None, "user_version", |row| row.get(0))
            .map_err(check)?;
        let known = usize::try_from(version).ok().filter(|v| *v <= SCHEMA_VERSION);
        let Some(known) = known else {
            return Err(StoreError::NewerSchema {
                path: path.clone(),
                found: version,
                supported: SCHEMA_VERSION,
            });
        };
        for migration in &MIGRATIONS[known..] {
            transaction.execute_batch(migration).map_err(check)?;
        }
        if known < SCHEMA_VERSION {
            transaction.pragma_update(None, "user_version", SCHEMA_VERSION).map_err(check)?;
        }
        transaction.commit().map_err(check)
    }
}

/// Where an SQLite error came from, for its classification.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Open,
    Write,
}

fn classify(path: &Path, error: rusqlite::Error, phase: Phase) -> StoreError {
    use rusqlite::ErrorCode;
    let path = path.to_owned();
    match error.sqlite_error_code() {
        Some(ErrorCode::DatabaseBusy | ErrorCode::DatabaseLocked) => StoreError::Locked { path },
        Some(ErrorCode::NotADatabase | ErrorCode::DatabaseCorrupt) => {
            StoreError::Corrupt { path, detail: error.to_string() }
        }
        Some(ErrorCode::CannotOpen | ErrorCode::ReadOnly | ErrorCode::PermissionDenied)
            if phase == Phase::Open =>
        {
            let source = std::io::Error::new(std::io::ErrorKind::PermissionDenied, error);
            StoreError::Open { path, source }
        }
        _ if phase == Phase::Open => {
            let source = std::io::Error::other(error);
            StoreError::Open { path, source }
        }
        _ => StoreError::Write { path, source: error },
    }
}

fn corrupt(path: &Path, what: &str, error: impl std::fmt::Display) -> StoreError {
    StoreError::Corrupt { path: path.to_owned(), detail: format!("{what}: {error}") }
}

/// The image a store's rows hold (both stores keep the same rows): the meta row's body, if
/// any, and each mission's and robot's key and body. `path` names the store in errors.
pub(crate) fn image_from_rows(
    path: &Path,
    meta: Option<String>,
    missions: Vec<(i64, String)>,
    robots: Vec<(String, String)>,
) -> Result<FleetImage, StoreError> {
    let meta = match meta {
        Some(body) => serde_json::from_str::<FleetMeta>(&body)
            .map_err(|error| corrupt(path, "meta", error))?,
        None => FleetMeta { next_goal_id: 1, next_mission_id: 1, ..FleetMeta::default() },
    };
    let mut image = FleetImage { meta, ..FleetImage::default() };
    for (mission_id, body) in missions {
        let status: proto::MissionStatus = serde_json::from_str(&body)
            .map_err(|error| corrupt(path, &format!("mission {mission_id}"), error))?;
        if i64::try_from(status.mission_id).ok() != Some(mission_id) {
            return Err(corrupt(path, &format!("mission {mission_id}"), "id differs from its key"));
        }
        image.missions.insert(status.mission_id, status);
    }
    for (robot_id, body) in robots {
        let id = proto::RobotId::new(&robot_id)
            .map_err(|error| corrupt(path, &format!("robot {robot_id:?}"), error))?;
        let record: RobotRecord = serde_json::from_str(&body)
            .map_err(|error| corrupt(path, &format!("robot {robot_id}"), error))?;
        image.robots.insert(id, record);
    }
    Ok(image)
}

impl Store for SqliteStore {
    fn load(&mut self) -> Result<FleetImage, StoreError> {
        let path = self.path.clone();
        let read = |error| classify(&path, error, Phase::Open);
        let meta: Option<String> = self
            .connection
            .query_row("SELECT body FROM meta WHERE id = 1", [], |row| row.get(0))
            .map(Some)
            .or_else(|error| match error {
                rusqlite::Error::QueryReturnedNoRows => Ok(None),
                error => Err(error),
            })
            .map_err(read)?;
        let mut missions = self
            .connection
            .prepare("SELECT mission_id, body FROM missions ORDER BY mission_id")
            .map_err(read)?;
        let missions = missions
            .query_map([], |row| Ok((row.get::<_, i64>(0)?, row.get::<_, String>(1)?)))
            .map_err(read)?
            .collect::<Result<Vec<_>, _>>()
            .map_err(read)?;
        let mut robots =
            self.connection.prepare("SELECT robot_id, body FROM robots").map_err(read)?;
        let robots = robots
            .query_map([], |row| Ok((row.get::<_, String>(0)?, row.get::<_, String>(1)?)))
            .map_err(read)?
            .collect::<Result<Vec<_>, _>>()
            .map_err(read)?;
        image_from_rows(&path, meta, missions, robots)
    }

    fn commit(&mut self, changes: &Changes, _epoch: Option<u64>) -> Result<(), StoreError> {
        let path = self.path.clone();
        let write = |error| classify(&path, error, Phase::Write);
        let rows = row_writes(changes).map_err(|error| StoreError::Write {
            path: path.clone(),
            source: rusqlite::Error::ToSqlConversionFailure(Box::new(error)),
        })?;
        let transaction = self.connection.transaction().map_err(write)?;
        for row in &rows {
            let (sql, key, body) = match row {
                RowWrite::Meta(body) => (
                    "INSERT INTO meta (id, body) VALUES (?1, ?2)
                     ON CONFLICT (id) DO UPDATE SET body = excluded.body",
                    RowKey::Id(1),
                    Some(body),
                ),
                RowWrite::Mission(id, body) => (
                    "INSERT INTO missions (mission_id, body) VALUES (?1, ?2)
                     ON CONFLICT (mission_id) DO UPDATE SET body = excluded.body",
                    RowKey::Id(*id),
                    Some(body),
                ),
                RowWrite::MissionGone(id) => {
                    ("DELETE FROM missions WHERE mission_id = ?1", RowKey::Id(*id), None)
                }
                RowWrite::Robot(id, body) => (
                    "INSERT INTO robots (robot_id, body) VALUES (?1, ?2)
                     ON CONFLICT (robot_id) DO UPDATE SET body = excluded.body",
                    RowKey::Name(id),
                    Some(body),
                ),
                RowWrite::RobotGone(id) => {
                    ("DELETE FROM robots WHERE robot_id = ?1", RowKey::Name(id), None)
                }
            };
            let mut statement = transaction.prepare_cached(sql).map_err(write)?;
            let key: &dyn rusqlite::ToSql = match &key {
                RowKey::Id(id) => id,
                RowKey::Name(name) => name,
            };
            match body {
                Some(body) => statement.execute(params![key, body]),
                None => statement.execute(params![key]),
            }
            .map_err(write)?;
        }
        transaction.commit().map_err(write)
    }

    fn info(&self) -> StoreInfo {
        StoreInfo {
            kind: "sqlite",
            location: self.path.display().to_string(),
            schema_version: SCHEMA_VERSION,
        }
    }
}

/// One row of a [`Changes`] to write (its JSON body encoded) or delete: what both stores do
/// with it, each in its own SQL.
pub(crate) enum RowWrite {
    /// The meta row.
    Meta(String),
    /// A mission's row, by its id.
    Mission(i64, String),
    /// A mission's row to delete.
    MissionGone(i64),
    /// A robot's row, by its id.
    Robot(String, String),
    /// A robot's row to delete.
    RobotGone(String),
}

/// A row's key.
enum RowKey<'a> {
    Id(i64),
    Name(&'a str),
}

/// A mission id as a row key (SQL integers are signed).
pub(crate) fn row_key(id: u64) -> i64 {
    i64::try_from(id).unwrap_or(i64::MAX)
}

/// The rows `changes` writes, in its order: meta, missions, then robots.
pub(crate) fn row_writes(changes: &Changes) -> Result<Vec<RowWrite>, serde_json::Error> {
    let mut rows = Vec::with_capacity(changes.rows());
    if let Some(meta) = &changes.meta {
        rows.push(RowWrite::Meta(serde_json::to_string(meta)?));
    }
    for mission in &changes.missions {
        rows.push(RowWrite::Mission(row_key(mission.mission_id), serde_json::to_string(mission)?));
    }
    rows.extend(changes.missions_removed.iter().map(|id| RowWrite::MissionGone(row_key(*id))));
    for (robot_id, record) in &changes.robots {
        rows.push(RowWrite::Robot(robot_id.as_str().to_owned(), serde_json::to_string(record)?));
    }
    rows.extend(
        changes.robots_removed.iter().map(|id| RowWrite::RobotGone(id.as_str().to_owned())),
    );
    Ok(rows)
}

/// What the store's thread is asked to do.
enum Request {
    Commit(Changes, Option<u64>, oneshot::Sender<(Changes, Result<(), StoreError>)>),
    Load(oneshot::Sender<Result<FleetImage, StoreError>>),
}

/// A store on a thread of its own, for the async event loop.
#[derive(Debug, Clone)]
pub struct StoreHandle {
    requests: std::sync::mpsc::Sender<Request>,
    info: StoreInfo,
}

impl StoreHandle {
    /// Opens a store with `open` on a thread of its own, loads it there, and keeps it there:
    /// the async runtime never waits on the disk or the network (and PostgreSQL's
    /// synchronous client, which runs a runtime of its own, never runs inside it). Returns
    /// the handle and what the store held.
    pub async fn open<S: Store>(
        open: impl FnOnce() -> Result<S, StoreError> + Send + 'static,
    ) -> Result<(StoreHandle, FleetImage), StoreError> {
        let (opened_tx, opened) = oneshot::channel();
        let (requests, incoming) = std::sync::mpsc::channel::<Request>();
        std::thread::Builder::new()
            .name("fleet-store".into())
            .spawn(move || {
                let started = open().and_then(|mut store| {
                    let image = store.load()?;
                    Ok((store, image))
                });
                let mut store = match started {
                    Ok((store, image)) => {
                        let _ = opened_tx.send(Ok((store.info(), image)));
                        store
                    }
                    Err(error) => {
                        let _ = opened_tx.send(Err(error));
                        return;
                    }
                };
                // A dropped receiver: the loop stopped waiting (shutting down).
                for request in incoming {
                    match request {
                        Request::Commit(changes, epoch, reply) => {
                            let result = store.commit(&changes, epoch);
                            let _ = reply.send((changes, result));
                        }
                        Request::Load(reply) => {
                            let _ = reply.send(store.load());
                        }
                    }
                }
            })
            .map_err(|source| StoreError::Open { path: "fleet-store".into(), source })?;
        let (info, image) = opened.await.map_err(|_| StoreError::Stopped)??;
        Ok((StoreHandle { requests, info }, image))
    }

    /// Commits `changes`, as the leader of `epoch` on a shared store ([`Store::commit`]);
    /// returns them with the outcome.
    pub async fn commit(
        &self,
        changes: Changes,
        epoch: Option<u64>,
    ) -> (Changes, Result<(), StoreError>) {
        let (reply, answer) = oneshot::channel();
        if let Err(std::sync::mpsc::SendError(request)) =
            self.requests.send(Request::Commit(changes, epoch, reply))
        {
            let changes = match request {
                Request::Commit(changes, _, _) => changes,
                Request::Load(_) => Changes::default(),
            };
            return (changes, Err(StoreError::Stopped));
        }
        match answer.await {
            Ok(outcome) => outcome,
            Err(_) => (Changes::default(), Err(StoreError::Stopped)),
        }
    }

    /// Everything stored now (a standby follows its leader with it).
    pub async fn load(&self) -> Result<FleetImage, StoreError> {
        let (reply, answer) = oneshot::channel();
        self.requests.send(Request::Load(reply)).map_err(|_| StoreError::Stopped)?;
        answer.await.map_err(|_| StoreError::Stopped)?
    }

    /// What and where the store is.
    pub fn info(&self) -> &StoreInfo {
        &self.info
    }
}

#[cfg(test)]
mod tests {
    use proto::{MissionState, MissionStatus, Repeat, RobotId, Waypoint};

    use super::*;
    use crate::fleet::durable::ParkedRecord;

    fn mission(mission_id: u64, state: MissionState) -> MissionStatus {
        MissionStatus {
            mission_id,
            robot_id: None,
            state,
            reason: None,
            waypoints: vec![Waypoint::at(1.0, 2.0)],
            repeat: Repeat::Count(2),
            priority: 1,
            current_waypoint: 0,
            round: 1,
            reached: 0,
            mission_update_id: 0,
            distance_m: None,
            accepted_ms: 1_000,
            updated_ms: 1_000,
        }
    }

    fn some_changes() -> Changes {
        let robot = RobotRecord {
            goal: None,
            parked: Some(ParkedRecord::At { x_m: 1.25, y_m: 0.5 }),
            estop_engaged: true,
            mission: Some(2),
        };
        Changes {
            meta: Some(FleetMeta {
                estop_engaged: true,
                next_goal_id: 7,
                next_mission_id: 4,
                queue: vec![3, 1],
            }),
            missions: vec![
                mission(1, MissionState::Queued),
                mission(2, MissionState::Paused),
                mission(3, MissionState::Queued),
            ],
            missions_removed: Vec::new(),
            robots: vec![(RobotId::new("r0").expect("id"), robot)],
            robots_removed: Vec::new(),
        }
    }

    #[test]
    fn what_is_committed_is_loaded_again_after_a_reopen() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut image = FleetImage::default();
        {
            let mut store = SqliteStore::open(dir.path()).expect("opens");
            let loaded = store.load().expect("loads");
            assert_eq!((loaded.meta.next_mission_id, loaded.missions.len()), (1, 0));
            let changes = some_changes();
            store.commit(&changes, None).expect("commits");
            image.apply(&changes);
            let removal = Changes {
                missions_removed: vec![1],
                meta: Some(FleetMeta { queue: vec![3], ..some_changes().meta.expect("meta") }),
                ..Changes::default()
            };
            store.commit(&removal, None).expect("commits");
            image.apply(&removal);
        }
        let mut store = SqliteStore::open(dir.path()).expect("reopens");
        assert_eq!(store.load().expect("loads"), image);
        assert_eq!(store.info().schema_version, SCHEMA_VERSION);
    }

    #[test]
    fn a_second_coordinator_on_the_same_directory_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let _first = SqliteStore::open(dir.path()).expect("opens");
        let error = SqliteStore::open(dir.path()).expect_err("locked");
        assert!(matches!(error, StoreError::Locked { .. }), "{error}");
        assert!(error.to_string().contains(STATE_FILE), "{error}");
    }

    #[test]
    fn a_newer_schema_is_refused_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        drop(SqliteStore::open(dir.path()).expect("opens"));
        let connection = Connection::open(dir.path().join(STATE_FILE)).expect("opens");
        connection.pragma_update(None, "user_version", 99).expect("sets");
        drop(connection);
        let error = SqliteStore::open(dir.path()).expect_err("newer");
        assert!(matches!(error, StoreError::NewerSchema { found: 99, .. }), "{error}");
        assert!(error.to_string().contains(STATE_FILE), "{error}");
    }

    #[test]
    fn a_corrupt_or_truncated_file_is_a_clear_error_naming_the_file() {
        // Not a database at all.
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::write(dir.path().join(STATE_FILE), vec![0x5a; 8192]).expect("writes");
        let error = SqliteStore::open(dir.path()).expect_err("garbage");
        assert!(matches!(error, StoreError::Corrupt { .. }), "{error}");
        assert!(error.to_string().contains(STATE_FILE), "{error}");
        // A real state file cut in half.
        let dir = tempfile::tempdir().expect("tempdir");
        {
            let mut store = SqliteStore::open(dir.path()).expect("opens");
            let mut changes = some_changes();
            changes.missions = (1..400).map(|id| mission(id, MissionState::Succeeded)).collect();
            store.commit(&changes, None).expect("commits");
            // Everything into the main file, so that the cut hits the tables.
            store.connection.pragma_update(None, "wal_checkpoint", "TRUNCATE").expect("checkpoint");
        }
        let path = dir.path().join(STATE_FILE);
        let length = std::fs::metadata(&path).expect("exists").len();
        let file = std::fs::OpenOptions::new().write(true).open(&path).expect("opens");
        file.set_len(length / 2).expect("truncates");
        drop(file);
        let error = SqliteStore::open(dir.path())
            .and_then(|mut store| store.load())
            .expect_err("truncated");
        assert!(matches!(error, StoreError::Corrupt { .. }), "{error}");
        assert!(error.to_string().contains(STATE_FILE), "{error}");
    }

    #[test]
    fn a_full_disk_refuses_the_commit_and_keeps_what_was_stored() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut store = SqliteStore::open(dir.path()).expect("opens");
        store.commit(&some_changes(), None).expect("commits");
        let pages: u64 = store
            .connection
            .pragma_query_value(None, "page_count", |row| row.get(0))
            .expect("pages");
        store.limit_pages(pages).expect("limits");
        let big = Changes {
            missions: (10..2_000).map(|id| mission(id, MissionState::Succeeded)).collect(),
            ..Changes::default()
        };
        let error = store.commit(&big, None).expect_err("full");
        assert!(matches!(error, StoreError::Write { .. }), "{error}");
        assert!(error.to_string().contains("full"), "{error}");
        let mut expected = FleetImage::default();
        expected.apply(&some_changes());
        assert_eq!(store.load().expect("loads"), expected, "all or nothing");
    }

    #[test]
    fn a_state_directory_that_is_a_file_is_a_clear_error() {
        let dir = tempfile::tempdir().expect("tempdir");
        let file = dir.path().join("not-a-dir");
        std::fs::write(&file, b"x").expect("writes");
        let error = SqliteStore::open(&file).expect_err("not a directory");
        assert!(matches!(error, StoreError::Open { .. }), "{error}");
        assert!(error.to_string().contains("not-a-dir"), "{error}");
    }
}
