//! The shared store for failover: PostgreSQL (`--state-url postgres://…`).
//!
//! Two coordinators on one database are a leader and its standby ([`crate::leadership`]).
//! [`PostgresStore`] keeps the same rows as the SQLite store (`fleet_meta`, `fleet_missions`,
//! `fleet_robots`, JSON bodies) and refuses a commit unless this coordinator holds the live
//! lease with the epoch its event loop leads with (the epoch of the state it writes, not the
//! lease keeper's latest: a loop that resumes after a pause never writes its old state
//! under a lease taken again since): the check and the write are one transaction, and a
//! takeover (which updates the lease row) waits for it, so a deposed leader's write never
//! lands after its successor has loaded the state. [`LeaseKeeper`] holds the lease on a
//! connection and a thread of its own, so a slow commit never delays a renewal.
//!
//! The lease row (`fleet_leader`, one row): `holder`, `epoch`, `expires_at` (the database's
//! clock), `api`. Taking it: only when it has expired, and the epoch goes up by one. Renewing
//! it: only by its holder at its epoch, before it expires. A clean shutdown expires it at
//! once, so the standby takes over without waiting.
//!
//! The schema is versioned in `fleet_schema` and migrated forward under an advisory lock
//! (two coordinators starting together migrate once); a newer version is refused.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ::postgres::types::ToSql;
use ::postgres::{Client, NoTls};
use tokio::sync::watch;

use crate::fleet::durable::{Changes, FleetImage};
use proto::LeaderNotice;

use crate::leadership::LeaseState;
use crate::store::{
    RowWrite, Store, StoreError, StoreInfo, image_from_rows, row_key as key, row_writes,
};

/// Schema migrations, in order: version `n` is `MIGRATIONS[..n]` applied.
const MIGRATIONS: &[&str] = &["
    CREATE TABLE fleet_meta (id integer PRIMARY KEY CHECK (id = 1), body text NOT NULL);
    CREATE TABLE fleet_missions (mission_id bigint PRIMARY KEY, body text NOT NULL);
    CREATE TABLE fleet_robots (robot_id text PRIMARY KEY, body text NOT NULL);
    CREATE TABLE fleet_leader (
        id integer PRIMARY KEY CHECK (id = 1),
        holder text NOT NULL,
        epoch bigint NOT NULL,
        expires_at timestamptz NOT NULL,
        api text
    );
"];

/// The schema version this build writes.
pub const SCHEMA_VERSION: usize = MIGRATIONS.len();

/// Any number; the advisory lock that serializes migrations.
const MIGRATION_LOCK: i64 = 0x666c_6565_7431;

/// How the lease is kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LeaseTiming {
    /// How long a taken or renewed lease lasts, by the database's clock.
    pub ttl: Duration,
    /// How often the leader renews it.
    pub renew_every: Duration,
    /// How often a standby tries to take it.
    pub try_every: Duration,
}

impl Default for LeaseTiming {
    /// 1 s leases renewed every 200 ms, tried for every 200 ms: a standby leads within
    /// about 1.2 s of its leader's death, and a leader that misses four renewals in a row
    /// stops leading.
    fn default() -> Self {
        Self {
            ttl: Duration::from_millis(1000),
            renew_every: Duration::from_millis(200),
            try_every: Duration::from_millis(200),
        }
    }
}

impl LeaseTiming {
    /// How long the holder believes in a lease after it sent the renewal: the ttl less a
    /// tenth, for the two clocks' rates.
    fn belief(&self) -> Duration {
        self.ttl - self.ttl / 10
    }
}

/// The URL without its password, for logs, errors and `GET /api/coordinator`.
pub fn describe_url(url: &str) -> String {
    let Ok(config) = url.parse::<::postgres::Config>() else {
        return "postgres://(unparsable URL)".into();
    };
    let host = match config.get_hosts().first() {
        Some(::postgres::config::Host::Tcp(host)) => host.clone(),
        Some(::postgres::config::Host::Unix(path)) => path.display().to_string(),
        None => "localhost".into(),
    };
    let port = config.get_ports().first().copied().unwrap_or(5432);
    let user = config.get_user().map(|user| format!("{user}@")).unwrap_or_default();
    let dbname = config.get_dbname().unwrap_or("");
    format!("postgres://{user}{host}:{port}/{dbname}")
}

fn database_error(
    location: &str,
    error: impl std::error::Error + Send + Sync + 'static,
) -> StoreError {
    StoreError::Database { location: location.to_owned(), source: Box::new(error) }
}

/// Connects to `url`, with short timeouts: a database that does not answer is an error
/// within seconds, never a hang.
fn connect(url: &str, location: &str) -> Result<Client, StoreError> {
    let mut config =
        url.parse::<::postgres::Config>().map_err(|error| database_error(location, error))?;
    config
        .connect_timeout(Duration::from_secs(2))
        .tcp_user_timeout(Duration::from_secs(2))
        .keepalives_idle(Duration::from_secs(2))
        .application_name("xdrive-fleet-coordinator");
    config.connect(NoTls).map_err(|error| database_error(location, error))
}

/// The fleet state in a PostgreSQL database, written only by the lease's live holder.
pub struct PostgresStore {
    client: Client,
    url: String,
    location: String,
    holder: String,
}

impl std::fmt::Debug for PostgresStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PostgresStore").field("location", &self.location).finish_non_exhaustive()
    }
}

impl PostgresStore {
    /// Connects, migrates the schema (refusing a newer one) and returns the store of
    /// `holder` (this coordinator's name), which commits only at its live lease's epoch.
    pub fn open(url: &str, holder: &str) -> Result<Self, StoreError> {
        let location = describe_url(url);
        let mut client = connect(url, &location)?;
        migrate(&mut client, &location)?;
        Ok(Self { client, url: url.to_owned(), location, holder: holder.to_owned() })
    }

    /// The connection, made again when the last one broke (the server restarted, the
    /// network dropped it).
    fn connected(&mut self) -> Result<&mut Client, StoreError> {
        if self.client.is_closed() {
            self.client = connect(&self.url, &self.location)?;
        }
        Ok(&mut self.client)
    }
}

fn migrate(client: &mut Client, location: &str) -> Result<(), StoreError> {
    let failed = |error| database_error(location, error);
    let mut transaction = client.transaction().map_err(failed)?;
    transaction.execute("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK]).map_err(failed)?;
    let exists: bool = transaction
        .query_one("SELECT to_regclass('fleet_schema') IS NOT NULL", &[])
        .map_err(failed)?
        .get(0);
    if !exists {
        transaction
            .batch_execute("CREATE TABLE fleet_schema (version integer NOT NULL)")
            .map_err(failed)?;
    }
    let row = transaction.query_opt("SELECT version FROM fleet_schema", &[]).map_err(failed)?;
    let version: i32 = match row {
        Some(row) => row.get(0),
        None => {
            transaction.execute("INSERT INTO fleet_schema VALUES (0)", &[]).map_err(failed)?;
            0
        }
    };
    let known = usize::try_from(version).ok().filter(|v| *v <= SCHEMA_VERSION);
    let Some(known) = known else {
        return Err(StoreError::NewerSchema {
            path: location.into(),
            found: i64::from(version),
            supported: SCHEMA_VERSION,
        });
    };
    for migration in &MIGRATIONS[known..] {
        transaction.batch_execute(migration).map_err(failed)?;
    }
    let current = i32::try_from(SCHEMA_VERSION).unwrap_or(i32::MAX);
    transaction.execute("UPDATE fleet_schema SET version = $1", &[&current]).map_err(failed)?;
    transaction.commit().map_err(failed)
}

impl Store for PostgresStore {
    fn load(&mut self) -> Result<FleetImage, StoreError> {
        let location = self.location.clone();
        let failed = |error| database_error(&location, error);
        // One snapshot: the three reads see the same committed state.
        let mut transaction = self
            .connected()?
            .build_transaction()
            .isolation_level(::postgres::IsolationLevel::RepeatableRead)
            .read_only(true)
            .start()
            .map_err(failed)?;
        let meta = transaction
            .query_opt("SELECT body FROM fleet_meta WHERE id = 1", &[])
            .map_err(failed)?
            .map(|row| row.get::<_, String>(0));
        let missions = transaction
            .query("SELECT mission_id, body FROM fleet_missions ORDER BY mission_id", &[])
            .map_err(failed)?
            .iter()
            .map(|row| (row.get::<_, i64>(0), row.get::<_, String>(1)))
            .collect();
        let robots = transaction
            .query("SELECT robot_id, body FROM fleet_robots", &[])
            .map_err(failed)?
            .iter()
            .map(|row| (row.get::<_, String>(0), row.get::<_, String>(1)))
            .collect();
        transaction.commit().map_err(failed)?;
        image_from_rows(std::path::Path::new(&location), meta, missions, robots)
    }

    fn commit(&mut self, changes: &Changes, epoch: Option<u64>) -> Result<(), StoreError> {
        let location = self.location.clone();
        let failed = |error| database_error(&location, error);
        let Some(epoch) = epoch else {
            return Err(StoreError::NotLeader { location, holder: "another coordinator".into() });
        };
        let holder = self.holder.clone();
        let mut transaction = self.connected()?.transaction().map_err(failed)?;
        // The fence: this coordinator's live lease, held (FOR SHARE) until the commit, so a
        // takeover waits for this write and then sees it.
        let leading = transaction
            .query_opt(
                "SELECT 1 FROM fleet_leader
                 WHERE id = 1 AND holder = $1 AND epoch = $2 AND expires_at > now()
                 FOR SHARE",
                &[&holder as &(dyn ToSql + Sync), &key(epoch)],
            )
            .map_err(failed)?;
        if leading.is_none() {
            let holder = transaction
                .query_opt(
                    "SELECT holder FROM fleet_leader WHERE id = 1 AND expires_at > now()",
                    &[],
                )
                .map_err(failed)?
                .map_or_else(|| "expired".to_owned(), |row| row.get::<_, String>(0));
            return Err(StoreError::NotLeader { location, holder });
        }
        for row in &row_writes(changes).map_err(|error| database_error(&location, error))? {
            match row {
                RowWrite::Meta(body) => transaction.execute(
                    "INSERT INTO fleet_meta (id, body) VALUES (1, $1)
                     ON CONFLICT (id) DO UPDATE SET body = EXCLUDED.body",
                    &[body as &(dyn ToSql + Sync)],
                ),
                RowWrite::Mission(id, body) => transaction.execute(
                    "INSERT INTO fleet_missions (mission_id, body) VALUES ($1, $2)
                     ON CONFLICT (mission_id) DO UPDATE SET body = EXCLUDED.body",
                    &[id as &(dyn ToSql + Sync), body as &(dyn ToSql + Sync)],
                ),
                RowWrite::MissionGone(id) => transaction.execute(
                    "DELETE FROM fleet_missions WHERE mission_id = $1",
                    &[id as &(dyn ToSql + Sync)],
                ),
                RowWrite::Robot(id, body) => transaction.execute(
                    "INSERT INTO fleet_robots (robot_id, body) VALUES ($1, $2)
                     ON CONFLICT (robot_id) DO UPDATE SET body = EXCLUDED.body",
                    &[id as &(dyn ToSql + Sync), body as &(dyn ToSql + Sync)],
                ),
                RowWrite::RobotGone(id) => transaction.execute(
                    "DELETE FROM fleet_robots WHERE robot_id = $1",
                    &[id as &(dyn ToSql + Sync)],
                ),
            }
            .map_err(failed)?;
        }
        transaction.commit().map_err(failed)
    }

    fn info(&self) -> StoreInfo {
        StoreInfo {
            kind: "postgres",
            location: self.location.clone(),
            schema_version: SCHEMA_VERSION,
        }
    }
}

/// Keeps this coordinator's lease on a thread of its own: takes it when it is free, renews
/// it while held, and publishes what it holds as a [`LeaseState`]. Stops (expiring a held
/// lease) when dropped.
#[derive(Debug)]
pub struct LeaseKeeper {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl LeaseKeeper {
    /// Starts keeping `me`'s lease on `url`. Returns the keeper and the state it publishes.
    pub fn start(
        url: &str,
        me: LeaderNotice,
        timing: LeaseTiming,
    ) -> Result<(LeaseKeeper, watch::Receiver<LeaseState>), StoreError> {
        let location = describe_url(url);
        let (state_tx, state) = watch::channel(LeaseState::Following { leader: None });
        let stop = Arc::new(AtomicBool::new(false));
        let mut lease = Lease { url: url.to_owned(), location, me, timing, client: None };
        let stopping = stop.clone();
        let thread = std::thread::Builder::new()
            .name("fleet-lease".into())
            .spawn(move || lease.keep(&state_tx, &stopping))
            .map_err(|source| StoreError::Open { path: "fleet-lease".into(), source })?;
        Ok((LeaseKeeper { stop, thread: Some(thread) }, state))
    }

    /// Stops keeping the lease, expiring it if held, and waits for the keeper's thread.
    pub fn stop(mut self) {
        self.stop_now();
    }

    fn stop_now(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(thread) = self.thread.take() {
            // A panicked keeper has nothing left to release.
            let _ = thread.join();
        }
    }
}

impl Drop for LeaseKeeper {
    fn drop(&mut self) {
        self.stop_now();
    }
}

struct Lease {
    url: String,
    location: String,
    me: LeaderNotice,
    timing: LeaseTiming,
    client: Option<Client>,
}

impl Lease {
    fn keep(&mut self, state: &watch::Sender<LeaseState>, stop: &AtomicBool) {
        let mut leading: Option<(u64, Instant)> = None;
        let mut warned: Option<Instant> = None;
        while !stop.load(Ordering::SeqCst) {
            let sent = Instant::now();
            let outcome = match leading {
                Some((epoch, _)) => self.renew(epoch).map(|held| held.then_some(epoch)),
                None => self.take(),
            };
            let next = match outcome {
                Ok(Some(epoch)) => {
                    if leading.is_none() {
                        tracing::info!(epoch, store = %self.location, "took the lead");
                    }
                    leading = Some((epoch, sent + self.timing.belief()));
                    LeaseState::Leading { epoch, valid_until: sent + self.timing.belief() }
                }
                Ok(None) => {
                    if let Some((epoch, _)) = leading.take() {
                        tracing::warn!(epoch, "deposed: another coordinator holds the lease");
                    }
                    LeaseState::Following { leader: self.leader().ok().flatten() }
                }
                Err(error) => {
                    self.client = None;
                    if warned.is_none_or(|at| at.elapsed() >= Duration::from_secs(5)) {
                        warned = Some(Instant::now());
                        tracing::error!(%error, "the lease cannot be kept");
                    }
                    match leading {
                        // Still believed until it lapses; retried meanwhile.
                        Some((epoch, valid_until)) if Instant::now() < valid_until => {
                            LeaseState::Leading { epoch, valid_until }
                        }
                        Some((epoch, _)) => {
                            tracing::error!(
                                epoch,
                                "stopped leading: the lease could not be renewed"
                            );
                            leading = None;
                            LeaseState::Following { leader: None }
                        }
                        None => LeaseState::Following { leader: None },
                    }
                }
            };
            state.send_if_modified(|current| {
                let changed = *current != next;
                *current = next;
                changed
            });
            let pause =
                if leading.is_some() { self.timing.renew_every } else { self.timing.try_every };
            sleep_unless_stopped(sent + pause, stop);
        }
        if let Some((epoch, _)) = leading {
            state.send_replace(LeaseState::Following { leader: None });
            match self.release(epoch) {
                Ok(()) => tracing::info!(epoch, "the lease is released"),
                Err(error) => tracing::warn!(%error, "releasing the lease failed; it expires"),
            }
        }
    }

    fn client(&mut self) -> Result<&mut Client, StoreError> {
        if self.client.is_none() {
            self.client = Some(connect(&self.url, &self.location)?);
        }
        self.client.as_mut().ok_or(StoreError::Stopped)
    }

    fn ttl_s(&self) -> f64 {
        self.timing.ttl.as_secs_f64()
    }

    /// Takes the lease if it is free (expired or never taken): the new epoch, else `None`.
    fn take(&mut self) -> Result<Option<u64>, StoreError> {
        let (name, api, ttl_s, location) =
            (self.me.leader.clone(), self.me.api.clone(), self.ttl_s(), self.location.clone());
        let row = self
            .client()?
            .query_opt(
                "INSERT INTO fleet_leader (id, holder, epoch, expires_at, api)
                 VALUES (1, $1, 1, now() + make_interval(secs => $2), $3)
                 ON CONFLICT (id) DO UPDATE
                     SET holder = EXCLUDED.holder, epoch = fleet_leader.epoch + 1,
                         expires_at = EXCLUDED.expires_at, api = EXCLUDED.api
                     WHERE fleet_leader.expires_at <= now()
                 RETURNING epoch",
                &[&name as &(dyn ToSql + Sync), &ttl_s, &api],
            )
            .map_err(|error| database_error(&location, error))?;
        Ok(row.map(|row| row.get::<_, i64>(0)).and_then(|epoch| u64::try_from(epoch).ok()))
    }

    /// Renews the lease held at `epoch`: whether it was still held.
    fn renew(&mut self, epoch: u64) -> Result<bool, StoreError> {
        let (name, ttl_s, location) = (self.me.leader.clone(), self.ttl_s(), self.location.clone());
        let renewed = self
            .client()?
            .execute(
                "UPDATE fleet_leader SET expires_at = now() + make_interval(secs => $3)
                 WHERE id = 1 AND holder = $1 AND epoch = $2 AND expires_at > now()",
                &[&name as &(dyn ToSql + Sync), &key(epoch), &ttl_s],
            )
            .map_err(|error| database_error(&location, error))?;
        Ok(renewed == 1)
    }

    /// Expires the lease held at `epoch` now (a clean shutdown: the standby need not wait).
    fn release(&mut self, epoch: u64) -> Result<(), StoreError> {
        let (name, location) = (self.me.leader.clone(), self.location.clone());
        self.client()?
            .execute(
                "UPDATE fleet_leader SET expires_at = now()
                 WHERE id = 1 AND holder = $1 AND epoch = $2",
                &[&name as &(dyn ToSql + Sync), &key(epoch)],
            )
            .map_err(|error| database_error(&location, error))?;
        Ok(())
    }

    /// Who holds a live lease, if anyone.
    fn leader(&mut self) -> Result<Option<LeaderNotice>, StoreError> {
        let location = self.location.clone();
        let row = self
            .client()?
            .query_opt(
                "SELECT holder, epoch, api FROM fleet_leader WHERE id = 1 AND expires_at > now()",
                &[],
            )
            .map_err(|error| database_error(&location, error))?;
        Ok(row.map(|row| LeaderNotice {
            leader: row.get(0),
            epoch: u64::try_from(row.get::<_, i64>(1)).unwrap_or(0),
            api: row.get(2),
        }))
    }
}

/// Sleeps until `until`, waking early when `stop` is set (checked every 20 ms).
fn sleep_unless_stopped(until: Instant, stop: &AtomicBool) {
    while !stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        if now >= until {
            return;
        }
        std::thread::sleep((until - now).min(Duration::from_millis(20)));
    }
}
