//! What the robot remembers of each goal sender: the last `seq` it accepted (replays and
//! reordering are refused) and how late that sender's goals arrive.
//!
//! Lateness never compares the sender's clock with the robot's. For each sender the robot
//! keeps the smallest `receipt − stamp_ms` it has seen (its *floor*): the offset between the
//! two clocks plus the fastest transit, whatever the offset is. A goal that arrives more than
//! its `ttl_ms` above the floor was delayed in transit (a network stall, a buffered burst)
//! and is refused. Receipt times are the robot's loop clock (monotonic), so the robot's own
//! wall clock can be off or step without effect.
//! - The first stamped goal from a sender sets its floor: nothing is known yet of how late it
//!   is, so it is judged by receipt alone, like an unstamped one (and its `seq`).
//! - The floor follows slow clock drift (it creeps toward what accepted goals show) and drops
//!   at once to a faster delivery.
//! - A sender's clock that steps back makes every goal look late: after
//!   [`LATE_GOALS_BEFORE_RELEARN`] late goals in a row the floor is learnt again from them.

use std::collections::BTreeMap;

/// Largest number of distinct senders remembered; the one accepted longest ago is forgotten
/// beyond it (bounded memory however many senders appear).
pub const MAX_TRACKED_SENDERS: usize = 256;

/// Late goals in a row from one sender after which its clock is taken to have stepped back
/// and its floor is learnt again (at the coordinator's 40 Hz, 0.2 s of refused goals).
pub const LATE_GOALS_BEFORE_RELEARN: u32 = 8;

/// How fast the floor follows what accepted goals show, per goal (drift of the two clocks).
const FLOOR_DRIFT_GAIN: f64 = 1e-3;

/// How a goal's timing was judged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Timing {
    /// No `stamp_ms`, or on time: judge by receipt.
    OnTime,
    /// The sender's first stamped goal: it sets the floor (judged by receipt alone).
    Calibrating,
    /// Arrived `late_ms` above the sender's floor.
    Late {
        /// How much later than the sender's fastest delivery, ms.
        late_ms: f64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Sender {
    last_seq: Option<u64>,
    /// When it was last accepted (a counter), to forget the oldest first.
    accepted_order: u64,
    /// Smallest `receipt − stamp` seen, ms.
    floor_ms: Option<f64>,
    late_in_row: u32,
}

/// Every sender's last `seq` and delivery floor.
#[derive(Debug, Clone, Default)]
pub struct Senders {
    by_name: BTreeMap<String, Sender>,
    accept_order: u64,
}

impl Senders {
    /// The last `seq` accepted from `sender`.
    pub fn last_seq(&self, sender: &str) -> Option<u64> {
        self.by_name.get(sender).and_then(|entry| entry.last_seq)
    }

    /// Senders remembered.
    pub fn len(&self) -> usize {
        self.by_name.len()
    }

    /// Whether none is remembered.
    pub fn is_empty(&self) -> bool {
        self.by_name.is_empty()
    }

    /// Judges a goal stamped `stamp_ms` by `sender` received at loop time `received_s`, and
    /// learns from it: the floor drops to a faster delivery, the first goal sets it, and
    /// enough late goals in a row set it again.
    pub fn judge(&mut self, sender: &str, stamp_ms: u64, received_s: f64, ttl_ms: u32) -> Timing {
        let offset_ms = received_s * 1000.0 - stamp_ms as f64;
        let entry = self.entry(sender);
        let Some(floor_ms) = entry.floor_ms else {
            entry.floor_ms = Some(offset_ms);
            return Timing::Calibrating;
        };
        let late_ms = offset_ms - floor_ms;
        if late_ms <= f64::from(ttl_ms) {
            entry.late_in_row = 0;
            entry.floor_ms =
                Some(if late_ms < 0.0 { offset_ms } else { floor_ms + FLOOR_DRIFT_GAIN * late_ms });
            return Timing::OnTime;
        }
        entry.late_in_row += 1;
        if entry.late_in_row >= LATE_GOALS_BEFORE_RELEARN {
            entry.floor_ms = Some(offset_ms);
            entry.late_in_row = 0;
        }
        Timing::Late { late_ms }
    }

    /// Remembers `seq` as the last accepted from `sender`.
    pub fn accept(&mut self, sender: &str, seq: u64) {
        self.accept_order += 1;
        let order = self.accept_order;
        let entry = self.entry(sender);
        entry.last_seq = Some(seq);
        entry.accepted_order = order;
    }

    fn entry(&mut self, sender: &str) -> &mut Sender {
        if !self.by_name.contains_key(sender) && self.by_name.len() >= MAX_TRACKED_SENDERS {
            let oldest = self
                .by_name
                .iter()
                .min_by_key(|(_, entry)| entry.accepted_order)
                .map(|(name, _)| name.clone());
            if let Some(oldest) = oldest {
                self.by_name.remove(&oldest);
            }
        }
        self.by_name.entry(sender.to_owned()).or_insert(Sender {
            last_seq: None,
            accepted_order: 0,
            floor_ms: None,
            late_in_row: 0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sender whose clock is `offset_ms` away from the robot's loop clock sends a goal
    /// every 25 ms with a transit of 2–6 ms; goals delayed by more than their ttl are refused.
    #[test]
    fn lateness_is_judged_against_the_senders_own_floor_whatever_its_offset() {
        for offset_ms in [-2_000_000.0, -2_000.0, 0.0, 2_000.0, 5_000_000.0] {
            let mut senders = Senders::default();
            let mut rng = 12_345_u64;
            let mut accepted = 0;
            for goal_idx in 0..400_u64 {
                rng = rng.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
                let transit_ms = 2.0 + (rng >> 33) as f64 / f64::from(u32::MAX) * 8.0;
                let sent_ms = 10_000_000.0 + goal_idx as f64 * 25.0;
                let stamp_ms = (sent_ms - offset_ms) as u64;
                let received_s = (sent_ms + transit_ms) / 1000.0;
                match senders.judge("coordinator", stamp_ms, received_s, 150) {
                    Timing::OnTime => accepted += 1,
                    Timing::Calibrating => assert_eq!(goal_idx, 0),
                    Timing::Late { late_ms } => panic!("offset {offset_ms}: late by {late_ms}"),
                }
            }
            assert_eq!(accepted, 399, "offset {offset_ms}");
            // A goal held up 400 ms in transit is refused, and so is a burst of them.
            let sent_ms = 10_000_000.0 + 400.0 * 25.0;
            for burst_idx in 0..3 {
                let stamp_ms = (sent_ms + f64::from(burst_idx) - offset_ms) as u64;
                let received_s = (sent_ms + 400.0) / 1000.0;
                let timing = senders.judge("coordinator", stamp_ms, received_s, 150);
                assert!(
                    matches!(timing, Timing::Late { late_ms } if late_ms > 380.0),
                    "{timing:?}"
                );
            }
        }
    }

    #[test]
    fn a_sender_clock_stepping_back_is_relearnt_after_a_few_late_goals() {
        let mut senders = Senders::default();
        assert_eq!(senders.judge("c", 100_000, 100.0, 150), Timing::Calibrating);
        assert_eq!(senders.judge("c", 100_025, 100.025, 150), Timing::OnTime);
        // The sender's clock steps back 2 s: every goal now looks 2 s late.
        let mut refused = 0;
        let mut goal_idx = 0;
        loop {
            goal_idx += 1;
            let received_s = 100.025 + f64::from(goal_idx) * 0.025;
            let stamp_ms = (received_s * 1000.0) as u64 - 2_000;
            match senders.judge("c", stamp_ms, received_s, 150) {
                Timing::Late { .. } => refused += 1,
                Timing::OnTime => break,
                Timing::Calibrating => panic!("calibrating again"),
            }
        }
        assert_eq!(refused, LATE_GOALS_BEFORE_RELEARN);
    }

    #[test]
    fn memory_is_bounded_and_the_oldest_sender_is_forgotten() {
        let mut senders = Senders::default();
        for sender_idx in 0..(MAX_TRACKED_SENDERS + 10) {
            senders.accept(&format!("s{sender_idx}"), 1);
        }
        assert_eq!(senders.len(), MAX_TRACKED_SENDERS);
        assert_eq!(senders.last_seq("s0"), None);
        assert_eq!(senders.last_seq(&format!("s{}", MAX_TRACKED_SENDERS + 9)), Some(1));
    }
}
