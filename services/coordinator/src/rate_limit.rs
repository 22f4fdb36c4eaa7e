//! The per-client rate limit of the write routes: a GCRA token bucket per client address
//! (the `governor` crate), answered with `429 Too Many Requests` and `Retry-After`.
//!
//! Only writes are limited (goals, velocities, e-stops): they move robots, and a runaway
//! script must not flood the fleet loop. Reads, the WebSocket and the dashboard's assets are
//! not. Clients are told apart by their IP address, so every process on one host shares a
//! bucket. The default allows a teleop script at 40 Hz with room to spare.

use std::net::IpAddr;
use std::num::NonZeroU32;
use std::time::Duration;

use governor::clock::{Clock, DefaultClock};
use governor::{DefaultKeyedRateLimiter, Quota, RateLimiter};

/// Default sustained rate of write requests per client, per s.
pub const DEFAULT_WRITES_PER_S: u32 = 50;
/// Default burst of write requests per client (requests allowed at once after a pause).
pub const DEFAULT_WRITE_BURST: u32 = 100;

/// Clients whose buckets are kept before the full ones (back at their burst) are forgotten.
const FORGET_ABOVE_CLIENTS: usize = 4_096;

/// How many write requests one client may send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteRateLimit {
    /// Sustained requests per second.
    pub per_s: NonZeroU32,
    /// Requests allowed at once.
    pub burst: NonZeroU32,
}

impl WriteRateLimit {
    /// `per_s` sustained with a burst of `burst`; `None` when either is 0 (no limit).
    pub fn new(per_s: u32, burst: u32) -> Option<Self> {
        Some(Self { per_s: NonZeroU32::new(per_s)?, burst: NonZeroU32::new(burst)? })
    }
}

impl Default for WriteRateLimit {
    /// [`DEFAULT_WRITES_PER_S`] with a burst of [`DEFAULT_WRITE_BURST`].
    fn default() -> Self {
        Self {
            per_s: NonZeroU32::new(DEFAULT_WRITES_PER_S).unwrap_or(NonZeroU32::MIN),
            burst: NonZeroU32::new(DEFAULT_WRITE_BURST).unwrap_or(NonZeroU32::MIN),
        }
    }
}

/// One bucket per client address.
pub struct ClientLimiter {
    limit: WriteRateLimit,
    buckets: DefaultKeyedRateLimiter<IpAddr>,
}

impl std::fmt::Debug for ClientLimiter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClientLimiter")
            .field("limit", &self.limit)
            .field("clients", &self.buckets.len())
            .finish()
    }
}

impl ClientLimiter {
    /// Buckets of `limit`.
    pub fn new(limit: WriteRateLimit) -> Self {
        let quota = Quota::per_second(limit.per_s).allow_burst(limit.burst);
        Self { limit, buckets: RateLimiter::keyed(quota) }
    }

    /// The limit.
    pub fn limit(&self) -> WriteRateLimit {
        self.limit
    }

    /// Takes one request from `client`'s bucket: `Ok`, or how long until the next one fits.
    pub fn check(&self, client: IpAddr) -> Result<(), Duration> {
        if self.buckets.len() > FORGET_ABOVE_CLIENTS {
            self.buckets.retain_recent();
        }
        self.buckets
            .check_key(&client)
            .map_err(|not_until| not_until.wait_time_from(DefaultClock::default().now()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_client_gets_its_burst_then_waits_and_others_are_not_affected() {
        let limiter = ClientLimiter::new(WriteRateLimit::new(10, 5).expect("limit"));
        let greedy = IpAddr::from([10, 0, 0, 1]);
        for n in 0..5 {
            assert_eq!(limiter.check(greedy), Ok(()), "request {n} of the burst");
        }
        let wait = limiter.check(greedy).expect_err("over the burst");
        assert!(wait > Duration::ZERO && wait <= Duration::from_millis(100), "{wait:?}");
        assert_eq!(limiter.check(IpAddr::from([10, 0, 0, 2])), Ok(()), "another client");
        std::thread::sleep(Duration::from_millis(120));
        assert_eq!(limiter.check(greedy), Ok(()), "refilled at 10/s");
    }

    #[test]
    fn zero_means_no_limit() {
        assert_eq!(WriteRateLimit::new(0, 10), None);
        assert_eq!(WriteRateLimit::new(10, 0), None);
        assert_eq!(WriteRateLimit::default().per_s.get(), DEFAULT_WRITES_PER_S);
    }
}
