//! Which threads run what.
//!
//! Every command runs its main future as a task on a multi-thread tokio runtime (zenoh needs
//! one), except `fleet robot`: one robot is one paced loop and one TCP link, and by default
//! zenoh alone would start five runtimes (`app`, `acc`, `tx`, `rx` with two workers, `net`).
//! Each tick would then wake our worker, which wakes zenoh's `tx` thread to write the batch,
//! and each received goal would hop from `app` (the socket's reactor) to `rx`. In a 1 %-of-a-core
//! process those wakeups are most of the cost. So `fleet robot` hands every zenoh runtime over
//! to `app` with one worker, and spawns the robot's task on that same runtime: a tick wakes
//! one thread, which steps the loop, queues the samples and writes the batch itself.

use std::future::Future;

use anyhow::Context;

/// The environment variable zenoh reads its runtime layout from (RON), once, at first use.
pub const ZENOH_RUNTIME_ENV: &str = zenoh_runtime::ZENOH_RUNTIME_ENV;

/// Every zenoh runtime handed over to `app`, which has one worker thread.
pub const SINGLE_THREAD_ZENOH_RUNTIME: &str = "(app: (worker_threads: 1), acc: (handover: app), \
     tx: (handover: app), rx: (handover: app), net: (handover: app))";

/// How zenoh's runtimes are laid out in this process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ZenohLayout {
    /// [`SINGLE_THREAD_ZENOH_RUNTIME`], set by this process.
    SingleThread,
    /// `ZENOH_RUNTIME` was already set, and is left as the user gave it.
    FromEnvironment(String),
    /// zenoh's default: the environment could not be changed safely (another thread exists,
    /// or the thread count is unknown).
    Default,
}

/// Asks zenoh for [`SINGLE_THREAD_ZENOH_RUNTIME`] unless `ZENOH_RUNTIME` is already set.
///
/// Call it first in `main`: it changes the environment only while this process has a single
/// thread (read from `/proc/self/status`), the one case where `set_var` is sound.
pub fn prefer_single_thread_zenoh() -> ZenohLayout {
    if let Some(given) = std::env::var_os(ZENOH_RUNTIME_ENV) {
        return ZenohLayout::FromEnvironment(given.to_string_lossy().into_owned());
    }
    if process_threads() != Some(1) {
        return ZenohLayout::Default;
    }
    // SAFETY: `set_var` races only with another thread reading or writing the environment;
    // this process has exactly one thread (checked just above), the one running this code.
    #[allow(unsafe_code)]
    unsafe {
        std::env::set_var(ZENOH_RUNTIME_ENV, SINGLE_THREAD_ZENOH_RUNTIME);
    }
    ZenohLayout::SingleThread
}

/// This process's thread count, from `/proc/self/status` (`None` where that is unreadable).
fn process_threads() -> Option<usize> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find_map(|line| line.strip_prefix("Threads:"))
        .and_then(|n| n.trim().parse().ok())
}

/// Runs `main` as a task on zenoh's `app` runtime, the one that also runs zenoh's own tasks
/// after [`prefer_single_thread_zenoh`]. The calling thread only waits for the task.
pub fn run_on_zenoh_runtime<F>(main: F) -> anyhow::Result<()>
where
    F: Future<Output = anyhow::Result<()>> + Send + 'static,
{
    let zenoh: &tokio::runtime::Handle = &zenoh_runtime::ZRuntime::Application;
    zenoh.block_on(async { zenoh.spawn(main).await.context("main task panicked")? })
}

/// Runs `main` as a task on a new multi-thread tokio runtime, one worker per core. The task
/// is spawned rather than driven by `block_on`, so the main thread only waits for it.
pub fn run_async<F>(main: F) -> anyhow::Result<()>
where
    F: Future<Output = anyhow::Result<()>> + Send + 'static,
{
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting tokio")?;
    let result =
        runtime.block_on(async { tokio::spawn(main).await.context("main task panicked")? });
    // Tasks still running (a zenoh callback's, a blocking read) never hold up the exit.
    runtime.shutdown_timeout(EXIT_TIMEOUT);
    result
}

/// How long the runtime may take to stop its remaining tasks once `main` has returned.
pub const EXIT_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(300);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_thread_count_is_read() {
        assert!(process_threads().is_some_and(|n| n >= 1));
    }
}
