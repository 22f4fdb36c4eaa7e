//! [`Watch`]: subscribe to a key and keep what arrived, decoded and time-stamped.
//!
//! The zenoh callback decodes the payload with `proto::decode` (so a `Watch<Pose>` only
//! ever holds valid poses), stamps the arrival `Instant` and stores it under a
//! `std::sync::Mutex` held for a few instructions: it never blocks zenoh's RX thread. A test
//! reads the latest value, the number received, or the short history (to find *when*
//! something first became true).

use std::collections::VecDeque;
use std::fmt::Debug;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::Validate;
use serde::de::DeserializeOwned;
use zenoh::Session;
use zenoh::pubsub::Subscriber;

use crate::wait::POLL_INTERVAL;

/// Values kept by [`Watch::subscribe`]: 20 s of 40 Hz poses.
pub const DEFAULT_HISTORY: usize = 800;

/// One received value and when it arrived.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<T> {
    /// The decoded, validated value.
    pub value: T,
    /// Arrival time at the subscriber.
    pub at: Instant,
}

/// The latest value of a key (decoded as `T`), a count, and the last few values.
///
/// The subscription lives as long as the `Watch`.
pub struct Watch<T> {
    key: String,
    state: Arc<Mutex<WatchState<T>>>,
    _subscriber: Subscriber<()>,
}

struct WatchState<T> {
    history: VecDeque<Received<T>>,
    capacity: usize,
    count: u64,
    decode_errors: u64,
    last_decode_error: Option<String>,
}

impl<T> WatchState<T> {
    fn push(&mut self, value: T, at: Instant) {
        if self.history.len() >= self.capacity {
            self.history.pop_front();
        }
        self.history.push_back(Received { value, at });
        self.count += 1;
    }
}

impl<T> Watch<T>
where
    T: DeserializeOwned + Validate + Clone + Debug + Send + 'static,
{
    /// Subscribes `session` to `key` (a key or a key expression such as
    /// `proto::robot_wildcard(..)`), keeping [`DEFAULT_HISTORY`] values.
    pub async fn subscribe(session: &Session, key: impl Into<String>) -> anyhow::Result<Watch<T>> {
        Self::with_history(session, key, DEFAULT_HISTORY).await
    }

    /// As [`Watch::subscribe`], keeping the last `capacity` values (at least 1).
    pub async fn with_history(
        session: &Session,
        key: impl Into<String>,
        capacity: usize,
    ) -> anyhow::Result<Watch<T>> {
        let key = key.into();
        let capacity = capacity.max(1);
        let state = Arc::new(Mutex::new(WatchState {
            history: VecDeque::with_capacity(capacity),
            capacity,
            count: 0,
            decode_errors: 0,
            last_decode_error: None,
        }));
        let sink = state.clone();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let at = Instant::now();
                let decoded = proto::decode::<T>(&sample.payload().to_bytes());
                let mut state = sink.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
                match decoded {
                    Ok(value) => state.push(value, at),
                    Err(error) => {
                        state.decode_errors += 1;
                        state.last_decode_error = Some(error.to_string());
                    }
                }
            })
            .await
            .map_err(|error| anyhow::anyhow!("{error}"))
            .with_context(|| format!("subscribing to {key}"))?;
        Ok(Watch { key, state, _subscriber: subscriber })
    }

    /// The key expression watched.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// The most recent value, if any arrived.
    pub fn latest(&self) -> Option<T> {
        self.lock().history.back().map(|received| received.value.clone())
    }

    /// Values received (decoded) so far.
    pub fn count(&self) -> u64 {
        self.lock().count
    }

    /// Payloads that did not decode as `T`, and the last such error.
    pub fn decode_errors(&self) -> (u64, Option<String>) {
        let state = self.lock();
        (state.decode_errors, state.last_decode_error.clone())
    }

    /// The kept values, oldest first.
    pub fn history(&self) -> Vec<Received<T>> {
        self.lock().history.iter().cloned().collect()
    }

    /// The kept values that arrived at or after `since`, oldest first.
    pub fn since(&self, since: Instant) -> Vec<Received<T>> {
        self.lock().history.iter().filter(|received| received.at >= since).cloned().collect()
    }

    /// Waits until a value satisfying `condition` is the latest one or arrives, for at most
    /// `timeout`, and returns it with its arrival time (the first such value received after
    /// the call, or the latest if it already satisfied `condition`).
    ///
    /// The timeout error names `what` and shows the latest value seen.
    pub async fn wait_for(
        &self,
        timeout: Duration,
        what: impl std::fmt::Display,
        condition: impl Fn(&T) -> bool,
    ) -> anyhow::Result<Received<T>> {
        let started = Instant::now();
        let poll = async {
            loop {
                if let Some(found) = self.find(started, &condition) {
                    return found;
                }
                tokio::time::sleep(POLL_INTERVAL).await;
            }
        };
        match tokio::time::timeout(timeout, poll).await {
            Ok(found) => Ok(found),
            Err(_) => {
                let (count, latest) = {
                    let state = self.lock();
                    (state.count, state.history.back().map(|received| received.value.clone()))
                };
                Err(anyhow::anyhow!(
                    "timed out after {:.2} s waiting until {what} (on {}: {count} received, latest {latest:?})",
                    timeout.as_secs_f64(),
                    self.key,
                ))
            }
        }
    }

    fn find(&self, started: Instant, condition: &impl Fn(&T) -> bool) -> Option<Received<T>> {
        let state = self.lock();
        if let Some(latest) = state.history.back()
            && latest.at < started
            && condition(&latest.value)
        {
            return Some(latest.clone());
        }
        state
            .history
            .iter()
            .filter(|received| received.at >= started)
            .find(|received| condition(&received.value))
            .cloned()
    }

    fn lock(&self) -> MutexGuard<'_, WatchState<T>> {
        // A poisoned lock only means a test thread panicked while reading; the data is intact.
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

/// Live liveliness tokens matching `key` (a key or a wildcard), from a liveliness query
/// answered within 1 s.
pub async fn live_tokens(session: &Session, key: &str) -> anyhow::Result<usize> {
    let replies = session
        .liveliness()
        .get(key)
        .timeout(Duration::from_secs(1))
        .await
        .map_err(|error| anyhow::anyhow!("{error}"))
        .with_context(|| format!("querying live tokens on {key}"))?;
    let mut live = 0;
    while let Ok(reply) = replies.recv_async().await {
        live += usize::from(reply.result().is_ok());
    }
    Ok(live)
}
