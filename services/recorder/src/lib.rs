//! # recorder: fleet sessions as MCAP
//!
//! Records what the fleet says on zenoh into an [MCAP](https://mcap.dev) file that Foxglove
//! opens as it is, plays a recording back onto zenoh, and re-runs a robot's odometry from its
//! recorded encoder ticks.
//!
//! - [`record`]: [`record::run`]`(config, session, shutdown)`, the recorder of `fleet record`
//!   and `fleet coordinator --record` (there with the API's exchanges and goal events too).
//! - [`play`]: [`play::run`]`(config, session, shutdown)`, `fleet play`: republishes what the
//!   robots published, marked as replay, with the recorded timing.
//! - [`replay`]: `fleet replay --mcap`: offline odometry from recorded ticks.
//! - [`channels`]: the channels of a file (topics, schemas, times); [`schemas`]: their JSON
//!   Schemas; [`foxglove`]: the Foxglove-native messages derived from the fleet's (pure);
//!   [`file`]: writing and reading the file, complete or cut short.
//!
//! **Invariant:** recording never slows the fleet: zenoh callbacks only copy and `try_send`
//! into a bounded queue (a full queue drops and counts); decoding, compression and writes run
//! on the recorder's own thread; a write error is reported once and counted, never retried.
//! **Invariant:** playback never publishes a command (`cmd_vel`, e-stops) and never plays
//! under the id of a live robot; every status it publishes says `replay: true`.

pub mod channels;
pub mod file;
pub mod foxglove;
pub mod play;
pub mod record;
pub mod replay;
pub mod schemas;

/// Runs `work` on a thread of its own named `name`, handing it a stop flag; its result comes
/// on the returned receiver (which errors if `work` panicked). The recorder's writer and the
/// player run this way, off the async runtime, and end when the flag is set.
pub(crate) fn spawn_worker<T: Send + 'static>(
    name: &str,
    work: impl FnOnce(&std::sync::atomic::AtomicBool) -> T + Send + 'static,
) -> std::io::Result<(
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    tokio::sync::oneshot::Receiver<T>,
)> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let thread_stop = stop.clone();
    let (done_tx, done_rx) = tokio::sync::oneshot::channel();
    std::thread::Builder::new().name(name.into()).spawn(move || {
        let _ = done_tx.send(work(&thread_stop));
    })?;
    Ok((stop, done_rx))
}
