//! Telling two robot processes under one id apart, without comparing any clocks.
//!
//! Each robot-service run draws a random `incarnation` and puts it on every pose and status
//! it publishes. The coordinator notes, on its own clock, when it first and last heard each
//! incarnation of an id. A restart is one incarnation that stops before the next one starts.
//! Two processes under one id show as two incarnations that interleave: the older one is
//! still heard after the newer one first appeared. The flag stays up while both have been
//! heard within [`DUPLICATE_WINDOW_MS`], and clears once one of them has been silent that long.
//! Only receipt times taken by this one host are compared; the robots' `stamp_ms` never are.

/// How long an incarnation is remembered after it was last heard, ms (coordinator clock).
pub const DUPLICATE_WINDOW_MS: u64 = 2_000;

/// Incarnations tracked per id at most (the most recently heard are kept).
const MAX_TRACKED: usize = 8;

/// One incarnation of a robot id: when it was first and last heard, ms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Heard {
    incarnation: u64,
    first_ms: u64,
    last_ms: u64,
}

/// The incarnations recently heard under one robot id.
#[derive(Debug, Clone, Default)]
pub struct Incarnations {
    heard: Vec<Heard>,
    duplicate: bool,
}

impl Incarnations {
    /// Notes a pose or status of `incarnation` received at `now_ms` (this host's clock).
    /// Incarnation 0 (a sender that does not set one) is ignored. Returns whether the
    /// duplicate flag changed.
    pub fn observe(&mut self, incarnation: u64, now_ms: u64) -> bool {
        if incarnation == 0 {
            return false;
        }
        match self.heard.iter_mut().find(|heard| heard.incarnation == incarnation) {
            Some(heard) => heard.last_ms = heard.last_ms.max(now_ms),
            None => self.heard.push(Heard { incarnation, first_ms: now_ms, last_ms: now_ms }),
        }
        self.heard.retain(|heard| now_ms.saturating_sub(heard.last_ms) <= DUPLICATE_WINDOW_MS);
        if self.heard.len() > MAX_TRACKED {
            self.heard.sort_by_key(|heard| std::cmp::Reverse(heard.last_ms));
            self.heard.truncate(MAX_TRACKED);
        }
        let duplicate = self.heard.iter().any(|older| {
            self.heard.iter().any(|newer| {
                newer.incarnation != older.incarnation
                    && older.first_ms <= newer.first_ms
                    && older.last_ms > newer.first_ms
            })
        });
        let changed = duplicate != self.duplicate;
        self.duplicate = duplicate;
        changed
    }

    /// `true` while two processes are publishing under the id.
    pub fn duplicate(&self) -> bool {
        self.duplicate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_process_and_its_restarts_are_not_duplicates() {
        let mut incarnations = Incarnations::default();
        for at_ms in (0..1000).step_by(25) {
            assert!(!incarnations.observe(41, at_ms));
        }
        // Restart: the old run is never heard again.
        for at_ms in (1200..4000).step_by(25) {
            assert!(!incarnations.observe(42, at_ms));
        }
        assert!(!incarnations.duplicate());
    }

    #[test]
    fn interleaving_incarnations_are_flagged_then_cleared() {
        let mut incarnations = Incarnations::default();
        assert!(!incarnations.observe(1, 0));
        assert!(!incarnations.observe(2, 10), "a second one alone looks like a restart");
        assert!(incarnations.observe(1, 20), "the first one is still talking");
        assert!(incarnations.duplicate());
        let mut at_ms = 20;
        while at_ms + 25 <= 20 + DUPLICATE_WINDOW_MS {
            at_ms += 25;
            incarnations.observe(2, at_ms);
            assert!(incarnations.duplicate(), "cleared early, at {at_ms} ms");
        }
        incarnations.observe(2, at_ms + 25);
        assert!(!incarnations.duplicate(), "1 has been silent for the window");
    }

    #[test]
    fn unset_incarnations_are_ignored() {
        let mut incarnations = Incarnations::default();
        for at_ms in 0..10 {
            incarnations.observe(0, at_ms);
            incarnations.observe(5, at_ms);
        }
        assert!(!incarnations.duplicate());
    }

    #[test]
    fn many_incarnations_stay_bounded() {
        let mut incarnations = Incarnations::default();
        for n in 1..1000 {
            incarnations.observe(n, n);
        }
        assert!(incarnations.heard.len() <= MAX_TRACKED);
        assert!(!incarnations.duplicate(), "each heard once, never after a newer one");
    }
}
