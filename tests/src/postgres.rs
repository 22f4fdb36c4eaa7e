//! [`TestPostgres`]: a real, throw-away PostgreSQL server for integration tests (the
//! coordinator's store, failover when the database goes away).
//!
//! [`TestPostgres::start`] finds the server binaries of Debian's `postgresql` package
//! (`/usr/lib/postgresql/<major>/bin`, the highest major; else `pg_config --bindir`; else
//! `PATH`), runs `initdb` on a fresh temporary directory (trust authentication, superuser
//! `postgres`, UTF-8, no fsync) and starts the server with `pg_ctl` on a free loopback port,
//! its Unix socket inside the same directory. [`TestPostgres::stop`] and
//! [`TestPostgres::restart`] take it away and bring it back on the same port and data, for
//! tests of an unreachable database.
//!
//! `initdb` and `postgres` refuse to run as root, and CI runs as root: then every server
//! command runs as the unprivileged `postgres` user the Debian package creates
//! (`runuser -u postgres -- …`), and the temporary directory is handed to that user.
//! Otherwise they run as the current user.
//!
//! ```text
//! let pg = TestPostgres::start()?;
//! let url = pg.create_database("fleet_failover")?; // postgres://postgres@127.0.0.1:PORT/…
//! pg.stop()?;    // connections now fail
//! pg.restart()?; // same port, same data
//! ```
//!
//! **Invariant:** when a [`TestPostgres`] is dropped (on success or on a failed assertion),
//! its server is stopped at once (`pg_ctl stop -m immediate`) and its directory is removed.
//! Only a test process killed outright (SIGKILL) leaves a server behind, since `pg_ctl`
//! detaches it.

use std::fs::Permissions;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::Context;

/// How to install the server binaries (Debian), quoted by every "not installed" error.
pub const INSTALL_HINT: &str = "apt-get install -y postgresql";
/// The database superuser, and the system user the server runs as when the tests run as root.
pub const SUPERUSER: &str = "postgres";
/// Longest time `pg_ctl` waits for the server to accept connections, s.
pub const START_TIMEOUT_S: u32 = 30;
/// `max_connections` of the server (enough for a pool per coordinator in a test).
pub const MAX_CONNECTIONS: u32 = 50;
/// Where Debian installs one directory per major version, each with a `bin` inside.
const DEBIAN_ROOT: &str = "/usr/lib/postgresql";
/// How many lines of the server log an error quotes.
const LOG_TAIL_LINES: usize = 40;
/// How many free ports [`TestPostgres::start`] tries when another process takes one first.
const PORT_ATTEMPTS: usize = 3;
/// The longest temporary-directory path kept before falling back to `/tmp`: the socket path
/// inside it (`…/socket/.s.PGSQL.NNNNN`) must fit the 107 bytes of a Unix socket address.
const MAX_BASE_DIR_LEN: usize = 64;

/// A PostgreSQL server on a temporary directory and a free loopback port, stopped
/// (immediately) and deleted on drop.
#[derive(Debug)]
pub struct TestPostgres {
    /// The directory holding `initdb`, `pg_ctl`, `psql`.
    bin_dir: PathBuf,
    /// `true` when the tests run as root, so server commands run as [`SUPERUSER`].
    as_server_user: bool,
    /// The loopback TCP port the server listens on.
    port: u16,
    /// The cluster's data directory (inside `dir`).
    data_dir: PathBuf,
    /// The directory of the server's Unix socket (inside `dir`).
    socket_dir: PathBuf,
    /// The server log `pg_ctl -l` appends to (inside `dir`).
    log_file: PathBuf,
    /// Whether the server was started and not stopped since.
    running: bool,
    /// Declared last: removed after `Drop` has stopped the server.
    dir: tempfile::TempDir,
}

impl TestPostgres {
    /// Starts one: `initdb` on a fresh temporary directory, then `pg_ctl start` on a free
    /// loopback port (retried on another port if that one was taken meanwhile). Errors say
    /// what is missing (the binaries, the `postgres` user, `runuser`) or quote the output of
    /// the command that failed and the tail of the server log.
    pub fn start() -> anyhow::Result<TestPostgres> {
        let bin_dir = find_bin_dir()?;
        let as_server_user = running_as_root();
        if as_server_user {
            check_server_user()?;
        }
        let dir = make_temp_dir(as_server_user)?;
        let socket_dir = dir.path().join("socket");
        std::fs::create_dir(&socket_dir)
            .with_context(|| format!("creating {}", socket_dir.display()))?;
        if as_server_user {
            let mut chown = Command::new("chown");
            chown.args(["-R", &format!("{SUPERUSER}:{SUPERUSER}")]).arg(dir.path());
            run(chown, "handing the temporary directory to the postgres user")?;
        }
        let mut pg = TestPostgres {
            bin_dir,
            as_server_user,
            port: 0,
            data_dir: dir.path().join("data"),
            socket_dir,
            log_file: dir.path().join("postgres.log"),
            running: false,
            dir,
        };
        pg.initdb()?;
        let mut attempt = 1;
        loop {
            pg.port = free_loopback_port()?;
            // A fresh log per attempt: the retry below reads only this attempt's lines.
            let _ = std::fs::remove_file(&pg.log_file);
            match pg.pg_ctl_start() {
                Ok(()) => return Ok(pg),
                // "could not bind IPv4 address …: Address already in use"
                Err(_) if attempt < PORT_ATTEMPTS && pg.log_tail().contains("in use") => {
                    attempt += 1;
                }
                Err(error) => return Err(error),
            }
        }
    }

    /// As [`TestPostgres::start`], but without PostgreSQL installed it prints a line saying
    /// `test` is skipped and returns `None`, as the browser tests do without Chromium; under
    /// `CI=true` a missing server is an error.
    pub fn start_or_skip(test: &str) -> anyhow::Result<Option<TestPostgres>> {
        if let Err(error) = find_bin_dir() {
            anyhow::ensure!(std::env::var("CI").as_deref() != Ok("true"), "{error:#}");
            eprintln!("skipping {test}: {error:#}");
            return Ok(None);
        }
        TestPostgres::start().map(Some)
    }

    /// A connection URL for the `postgres` superuser on database `postgres`,
    /// `postgres://postgres@127.0.0.1:PORT/postgres` (no password: trust authentication).
    pub fn url(&self) -> String {
        self.database_url("postgres")
    }

    /// The connection URL of database `name` on this server (whether or not it exists).
    pub fn database_url(&self, name: &str) -> String {
        format!("postgres://{SUPERUSER}@127.0.0.1:{}/{name}", self.port)
    }

    /// Creates a new empty database `name` (`[a-z0-9_]`, at most 63 bytes) and returns its
    /// URL. Fails if it exists already or the server is stopped.
    pub fn create_database(&self, name: &str) -> anyhow::Result<String> {
        let valid = !name.is_empty()
            && name.len() <= 63
            && name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_');
        if !valid {
            anyhow::bail!(
                "database name {name:?}: use 1 to 63 characters of [a-z0-9_] (it is quoted as is)"
            );
        }
        self.psql("postgres", &format!("CREATE DATABASE \"{name}\""))
            .with_context(|| format!("creating database {name}"))?;
        Ok(self.database_url(name))
    }

    /// Runs `sql` with `psql` as the superuser on `database` (stopping at the first error)
    /// and returns its output, unaligned and without headers (`SELECT 1` gives `1`).
    pub fn psql(&self, database: &str, sql: &str) -> anyhow::Result<String> {
        let mut psql = self.tool_command("psql");
        psql.args(["-X", "-w", "-q", "-A", "-t", "-h", "127.0.0.1"])
            .args(["-p", &self.port.to_string(), "-U", SUPERUSER, "-d", database])
            .args(["-v", "ON_ERROR_STOP=1", "-c", sql]);
        run(psql, &format!("psql on port {}: {sql}", self.port))
    }

    /// Stops the server at once (`pg_ctl stop -m immediate`: no checkpoint, connections
    /// cut), for tests of "the database is unreachable". Stopping a stopped server is a no-op.
    pub fn stop(&mut self) -> anyhow::Result<()> {
        if !self.server_may_be_running() {
            return Ok(());
        }
        self.pg_ctl_stop()
    }

    /// Starts it again after [`stop`](Self::stop), on the same port and data directory (the
    /// server replays its WAL first, as after a crash). Restarting a running server is a
    /// no-op. Fails if another process took the port meanwhile.
    pub fn restart(&mut self) -> anyhow::Result<()> {
        if self.running {
            return Ok(());
        }
        self.pg_ctl_start()
    }

    /// The loopback TCP port the server listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// Whether the server is meant to be up (started, and not stopped since).
    pub fn is_running(&self) -> bool {
        self.running
    }

    /// The server log file (for a test that wants to show it).
    pub fn log_file(&self) -> &Path {
        &self.log_file
    }

    /// `initdb` with a C.UTF-8 locale, or the plain C locale where C.UTF-8 is missing.
    fn initdb(&self) -> anyhow::Result<()> {
        let mut failures = Vec::new();
        for locale in ["C.UTF-8", "C"] {
            let mut initdb = self.tool_command("initdb");
            initdb
                .arg("-D")
                .arg(&self.data_dir)
                .args(["-A", "trust", "-U", SUPERUSER, "--no-sync", "-E", "UTF8"])
                .arg(format!("--locale={locale}"));
            match run(initdb, &format!("initdb (locale {locale})")) {
                Ok(_) => return Ok(()),
                Err(error) => {
                    failures.push(format!("{error:#}"));
                    // initdb removes a data directory it created on failure; make sure.
                    let _ = std::fs::remove_dir_all(&self.data_dir);
                }
            }
        }
        anyhow::bail!("initdb failed:\n{}", failures.join("\n"))
    }

    /// `pg_ctl start`, waiting until the server accepts connections; an error quotes the
    /// tail of the server log.
    fn pg_ctl_start(&mut self) -> anyhow::Result<()> {
        let options = format!(
            "-p {} -k {} -c listen_addresses=127.0.0.1 -c fsync=off \
             -c max_connections={MAX_CONNECTIONS}",
            self.port,
            shell_quote(&self.socket_dir.to_string_lossy()),
        );
        let mut pg_ctl = self.tool_command("pg_ctl");
        let timeout_s = START_TIMEOUT_S.to_string();
        pg_ctl.arg("-D").arg(&self.data_dir).arg("-l").arg(&self.log_file);
        pg_ctl.args(["-w", "-t", &timeout_s, "-o", &options, "start"]);
        match run(pg_ctl, &format!("starting PostgreSQL on 127.0.0.1:{}", self.port)) {
            Ok(_) => {
                self.running = true;
                Ok(())
            }
            Err(error) => Err(anyhow::anyhow!(
                "{error:#}\nserver log {} (last {LOG_TAIL_LINES} lines):\n{}",
                self.log_file.display(),
                self.log_tail()
            )),
        }
    }

    /// `pg_ctl stop -m immediate`, waiting until the server is gone.
    fn pg_ctl_stop(&mut self) -> anyhow::Result<()> {
        let mut pg_ctl = self.tool_command("pg_ctl");
        pg_ctl.arg("-D").arg(&self.data_dir).args(["-m", "immediate", "stop"]);
        run(pg_ctl, &format!("stopping PostgreSQL on 127.0.0.1:{}", self.port))?;
        self.running = false;
        Ok(())
    }

    /// Started, or a server may be up anyway (a start that timed out leaves it starting).
    fn server_may_be_running(&self) -> bool {
        self.running || self.data_dir.join("postmaster.pid").exists()
    }

    /// A command running `program` of the bin directory as the right user, in the
    /// temporary directory (the server user may not enter the test's working directory).
    fn tool_command(&self, program: &str) -> Command {
        let binary = self.bin_dir.join(program);
        // psql needs no privileges and runs as the current user; the rest as the server user.
        let mut command = if self.as_server_user && program != "psql" {
            let mut command = Command::new(runuser());
            command.args(["-u", SUPERUSER, "--"]).arg(binary);
            command
        } else {
            Command::new(binary)
        };
        command.current_dir(self.dir.path());
        // PGHOST, PGPORT, PGDATA, PGOPTIONS … of the caller would override the flags.
        for (key, _) in std::env::vars_os() {
            if key.to_string_lossy().starts_with("PG") {
                command.env_remove(key);
            }
        }
        command
    }

    /// The last [`LOG_TAIL_LINES`] lines of the server log, or why there are none.
    fn log_tail(&self) -> String {
        match std::fs::read(&self.log_file) {
            Ok(bytes) => {
                let text = String::from_utf8_lossy(&bytes);
                let lines: Vec<&str> = text.lines().collect();
                lines[lines.len().saturating_sub(LOG_TAIL_LINES)..].join("\n")
            }
            Err(error) => format!("(no log: {error})"),
        }
    }
}

impl Drop for TestPostgres {
    fn drop(&mut self) {
        // Errors are moot here (the server may be gone already); the directory goes next.
        if self.server_may_be_running() {
            let _ = self.pg_ctl_stop();
        }
    }
}

/// The directory with `initdb`, `pg_ctl` and `psql`: the highest major version under
/// `/usr/lib/postgresql`, else `pg_config --bindir`, else the first `PATH` entry with `initdb`.
fn find_bin_dir() -> anyhow::Result<PathBuf> {
    let mut debian: Vec<(u32, PathBuf)> = std::fs::read_dir(DEBIAN_ROOT)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|entry| {
            let major = entry.file_name().to_str()?.parse::<u32>().ok()?;
            Some((major, entry.path().join("bin")))
        })
        .filter(|(_, bin)| has_initdb(bin.as_path()))
        .collect();
    debian.sort();
    if let Some((_, bin)) = debian.pop() {
        return Ok(bin);
    }
    let pg_config = Command::new("pg_config").arg("--bindir").stdin(Stdio::null()).output();
    let from_pg_config = pg_config
        .ok()
        .filter(|output| output.status.success())
        .map(|output| PathBuf::from(String::from_utf8_lossy(&output.stdout).trim()))
        .filter(|bin| has_initdb(bin.as_path()));
    if let Some(bin) = from_pg_config {
        return Ok(bin);
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    if let Some(bin) = std::env::split_paths(&path).find(|dir| has_initdb(dir.as_path())) {
        return Ok(bin);
    }
    anyhow::bail!(
        "PostgreSQL is not installed (no initdb in {DEBIAN_ROOT}/*/bin, in `pg_config --bindir` \
         or on PATH): {INSTALL_HINT}"
    )
}

/// Whether `dir` holds an `initdb` binary.
fn has_initdb(dir: &Path) -> bool {
    dir.join("initdb").is_file()
}

/// Whether this process runs as root (the owner of `/proc/self`, else `id -u`).
fn running_as_root() -> bool {
    if let Ok(metadata) = std::fs::metadata("/proc/self") {
        return metadata.uid() == 0;
    }
    Command::new("id")
        .arg("-u")
        .stdin(Stdio::null())
        .output()
        .is_ok_and(|output| String::from_utf8_lossy(&output.stdout).trim() == "0")
}

/// As root: the `postgres` system user exists and `runuser` can be started.
fn check_server_user() -> anyhow::Result<()> {
    let user = Command::new("id")
        .arg("-u")
        .arg(SUPERUSER)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .context("running `id` to look up the postgres user")?;
    if !user.success() {
        anyhow::bail!(
            "running as root, and initdb/postgres refuse root, but there is no `{SUPERUSER}` \
             user to run the server as (the Debian package creates it: {INSTALL_HINT})"
        );
    }
    let runuser = runuser();
    let found = Command::new(&runuser)
        .arg("--version")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status();
    if found.is_err() {
        anyhow::bail!(
            "running as root, the server must run as `{SUPERUSER}` through {}, which is \
             missing (apt-get install -y util-linux)",
            runuser.display()
        );
    }
    Ok(())
}

/// `runuser` of util-linux: its Debian path, else whatever `PATH` finds.
fn runuser() -> PathBuf {
    ["/usr/sbin/runuser", "/sbin/runuser", "/usr/bin/runuser"]
        .into_iter()
        .map(PathBuf::from)
        .find(|path| path.is_file())
        .unwrap_or_else(|| PathBuf::from("runuser"))
}

/// A fresh temporary directory, mode 0755. As root it must be reachable by the server user,
/// so a private or long `TMPDIR` is swapped for `/tmp`.
fn make_temp_dir(as_server_user: bool) -> anyhow::Result<tempfile::TempDir> {
    let mut base = std::env::temp_dir();
    let too_long = base.as_os_str().len() > MAX_BASE_DIR_LEN;
    if too_long || (as_server_user && !traversable_by_others(&base)) {
        base = PathBuf::from("/tmp");
    }
    let dir = tempfile::Builder::new()
        .prefix("fleet-postgres-")
        .tempdir_in(&base)
        .with_context(|| format!("creating a temporary directory in {}", base.display()))?;
    std::fs::set_permissions(dir.path(), Permissions::from_mode(0o755))
        .with_context(|| format!("setting the mode of {}", dir.path().display()))?;
    Ok(dir)
}

/// Whether every directory from `/` to `dir` lets other users through (`o+x`).
fn traversable_by_others(dir: &Path) -> bool {
    let Ok(dir) = dir.canonicalize() else {
        return false;
    };
    dir.ancestors().all(|ancestor| {
        std::fs::metadata(ancestor).is_ok_and(|metadata| metadata.mode() & 0o001 != 0)
    })
}

/// A loopback port that was free a moment ago (bound, then released for the server).
fn free_loopback_port() -> anyhow::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(listener.local_addr()?.port())
}

/// `text` in single quotes for the shell `pg_ctl` hands `-o` to.
fn shell_quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

/// Runs `command` (stdin closed) and returns its trimmed stdout; a failure to start, or a
/// non-zero exit, is an error naming `what` with the command line and all it printed.
fn run(mut command: Command, what: &str) -> anyhow::Result<String> {
    command.stdin(Stdio::null());
    let output = match command.output() {
        Ok(output) => output,
        Err(error) => {
            let program = Path::new(command.get_program()).display().to_string();
            return Err(error).with_context(|| format!("{what}: could not run {program}"));
        }
    };
    let stdout = String::from_utf8_lossy(&output.stdout).trim().to_owned();
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        anyhow::bail!(
            "{what}: {command:?} failed ({}):\n{stdout}\n{}",
            output.status,
            stderr.trim()
        );
    }
    Ok(stdout)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shell_quote_survives_quotes() {
        assert_eq!(shell_quote("/tmp/a b"), "'/tmp/a b'");
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
    }

    #[test]
    fn root_is_always_traversable() {
        assert!(traversable_by_others(Path::new("/")));
    }
}
