//! Logs that can never stop, abort or wedge a process, whatever stderr is.
//!
//! stderr may be a closed pipe (`fleet robot 2>&1 | head -3`), a pipe nobody reads, a
//! journal that restarts or a full disk. With tracing-subscriber's stock stderr writer, a
//! failed write made it report the failure with `eprintln!`, which panics on that same
//! broken stderr: a robot task, zenoh's threads, or the signal task died at their next log
//! line (the signal task's "shutting down" line is why SIGTERM was then ignored), and a panic
//! inside a destructor during the unwind aborted the process (exit 134), skipping the
//! motors-off guard. A stalled reader would block the logging thread outright.
//!
//! So no thread ever writes stderr but one: every log line is queued ([`LossyStderr`], never
//! blocking) to a dedicated writer thread. A full queue drops the line, a failed write drops
//! it too, and both are counted ([`dropped_lines`], [`failed_writes`]); neither is ever an
//! error to the caller. [`flush`] gives the writer a bounded time at exit.
//!
//! Written here rather than taken from `tracing-appender`: its non-blocking writer is the
//! same idea, but its guard `println!`s when the queue is full at exit (which blocks on a
//! stalled stdout, or panics on a closed one) and waits up to 1.1 s.

use std::io::Write;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::time::Duration;

/// Log lines queued for the writer thread at most; more are dropped (and counted).
pub const QUEUE_LINES: usize = 1024;

static DROPPED: AtomicU64 = AtomicU64::new(0);
static FAILED: AtomicU64 = AtomicU64::new(0);
static QUEUE: OnceLock<SyncSender<Entry>> = OnceLock::new();

enum Entry {
    Line(Vec<u8>),
    /// Answered once every line queued before it has been written (or dropped).
    Flush(SyncSender<()>),
}

/// Log lines dropped because the queue was full (stderr blocked or slower than the logs).
pub fn dropped_lines() -> u64 {
    DROPPED.load(Ordering::Relaxed)
}

/// Log lines whose write to stderr failed (a closed pipe, a full disk).
pub fn failed_writes() -> u64 {
    FAILED.load(Ordering::Relaxed)
}

/// Writes queued lines to `out` until every sender is gone; a failed write is counted and
/// the line dropped.
fn write_lines(entries: Receiver<Entry>, mut out: impl Write) {
    for entry in entries {
        match entry {
            Entry::Line(line) => {
                if out.write_all(&line).and_then(|()| out.flush()).is_err() {
                    FAILED.fetch_add(1, Ordering::Relaxed);
                }
            }
            Entry::Flush(done) => {
                let _ = done.try_send(());
            }
        }
    }
}

/// A queue of `capacity` lines to a new writer thread over `out`.
fn spawn_writer(capacity: usize, out: impl Write + Send + 'static) -> SyncSender<Entry> {
    let (sender, entries) = mpsc::sync_channel(capacity);
    let spawned = std::thread::Builder::new()
        .name("log-writer".into())
        .spawn(move || write_lines(entries, out));
    if spawned.is_err() {
        // No thread, no logs: the receiver is gone, so every line counts as dropped.
        FAILED.fetch_add(1, Ordering::Relaxed);
    }
    sender
}

/// The tracing writer: each event's formatted line goes into the queue, or is dropped.
/// `write` always succeeds, so tracing-subscriber never reports an error.
#[derive(Debug, Clone, Copy, Default)]
pub struct LossyStderr;

impl LossyStderr {
    fn queue(&self) -> &'static SyncSender<Entry> {
        QUEUE.get_or_init(|| spawn_writer(QUEUE_LINES, std::io::stderr()))
    }
}

impl Write for LossyStderr {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self.queue().try_send(Entry::Line(buf.to_vec())) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                DROPPED.fetch_add(1, Ordering::Relaxed);
            }
        }
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for LossyStderr {
    type Writer = LossyStderr;

    fn make_writer(&'a self) -> Self::Writer {
        *self
    }
}

/// Queues `text` and a newline for stderr, like a log line but whatever the log filter.
pub fn print_error(text: &str) {
    let _ = LossyStderr.write(format!("{text}\n").as_bytes());
}

/// Prints `text` and a newline on stdout, for people (the demo's banner, calibration
/// results). A closed or failing stdout loses the line; it never panics like `println!`.
pub fn print_line(text: &str) {
    let mut stdout = std::io::stdout().lock();
    let _ = writeln!(stdout, "{text}").and_then(|()| stdout.flush());
}

/// The log filter when `RUST_LOG` is not set: our `info`, zenoh's warnings, and none of
/// the warnings zenoh's orchestrator logs for each failed connect (with its source paths):
/// a client says in one line that it waits for its router, or why it could not open
/// (`transport`'s `open_waiting`). `RUST_LOG=info` shows them all again.
pub const DEFAULT_FILTER: &str = "info,zenoh=warn,zenoh::net::runtime::orchestrator=error";

/// Installs the global subscriber: `RUST_LOG` (default [`DEFAULT_FILTER`]) through
/// [`LossyStderr`], with colours only when stderr is a terminal.
pub fn init() {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_FILTER));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(LossyStderr)
        .log_internal_errors(false)
        .init();
}

/// Waits at most `timeout` for the lines logged so far to be written, then reports (on a
/// best-effort write) how many were lost. Never blocks longer than `timeout`.
pub fn flush(timeout: Duration) {
    let Some(queue) = QUEUE.get() else { return };
    let (done, written) = mpsc::sync_channel(1);
    let deadline = std::time::Instant::now() + timeout;
    // The queue may be full: retry until the deadline rather than block.
    let mut entry = Entry::Flush(done);
    loop {
        match queue.try_send(entry) {
            Ok(()) => break,
            Err(TrySendError::Full(back)) if std::time::Instant::now() < deadline => {
                entry = back;
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(_) => return,
        }
    }
    let _ = written.recv_timeout(deadline.saturating_duration_since(std::time::Instant::now()));
    let (dropped, failed) = (dropped_lines(), failed_writes());
    if dropped + failed > 0 {
        // Through the queue too: a direct write could block on a stalled stderr.
        let line =
            format!("fleet: {dropped} log lines dropped (queue full), {failed} failed writes\n");
        let _ = queue.try_send(Entry::Line(line.into_bytes()));
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;

    /// stderr as a pipe whose reader is gone: every write fails with EPIPE.
    struct ClosedPipe;

    impl Write for ClosedPipe {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            Err(std::io::Error::from(std::io::ErrorKind::BrokenPipe))
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Err(std::io::Error::from(std::io::ErrorKind::BrokenPipe))
        }
    }

    /// stderr as a pipe nobody reads: the first write blocks until the test lets it go.
    struct Stalled(Mutex<Receiver<()>>);

    impl Write for Stalled {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let _ = self.0.lock().map(|release| release.recv());
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_closed_stderr_counts_failed_writes_and_never_errors() {
        let queue = spawn_writer(8, ClosedPipe);
        let before = failed_writes();
        for _ in 0..5 {
            queue.send(Entry::Line(b"line\n".to_vec())).expect("queued");
        }
        let (done, written) = mpsc::sync_channel(1);
        queue.send(Entry::Flush(done)).expect("queued");
        written.recv_timeout(Duration::from_secs(5)).expect("the writer went on");
        assert!(failed_writes() >= before + 5);
    }

    #[test]
    fn a_stalled_stderr_never_blocks_the_logging_thread() {
        let (release, stalled) = mpsc::channel();
        let queue = spawn_writer(4, Stalled(Mutex::new(stalled)));
        let started = std::time::Instant::now();
        let mut dropped = 0;
        for _ in 0..100 {
            if queue.try_send(Entry::Line(b"line\n".to_vec())).is_err() {
                dropped += 1;
            }
        }
        assert!(started.elapsed() < Duration::from_secs(1), "logging blocked");
        assert!(dropped >= 100 - 4 - 1, "only the queue's lines were kept: {dropped} dropped");
        drop(release);
    }

    #[test]
    fn the_tracing_writer_always_succeeds() {
        let mut writer = LossyStderr;
        assert_eq!(writer.write(b"fleet logging test line\n").ok(), Some(24));
        assert!(writer.flush().is_ok());
        flush(Duration::from_millis(200));
    }
}
