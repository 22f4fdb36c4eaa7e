//! The event loop's inbox for what zenoh delivers: bounded, never blocking the pushing
//! thread, and waking its reader once per batch instead of once per sample.
//!
//! A zenoh callback [`Inbox::push`]es under a short lock; only the push that finds the inbox
//! empty wakes the reader. The reader then waits out the batch's deadline and
//! [`Inbox::drain`]s everything that came meanwhile in one go. At 1,000 robots × 40 Hz (poses
//! and truths) that is about 200 wake-ups a second instead of 80,000: a wake-up crosses
//! threads (futex, eventfd), and those were most of the coordinator's CPU at 100 robots.

use std::sync::Mutex;

use tokio::sync::Notify;

/// A bounded multi-producer, single-consumer inbox (see the module docs).
#[derive(Debug)]
pub struct Inbox<T> {
    items: Mutex<Vec<T>>,
    capacity: usize,
    filled: Notify,
}

/// The inbox was full; the item is handed back.
#[derive(Debug, PartialEq, Eq)]
pub struct Full<T>(pub T);

impl<T> Inbox<T> {
    /// An empty inbox holding at most `capacity` items.
    pub fn new(capacity: usize) -> Self {
        Self { items: Mutex::new(Vec::new()), capacity, filled: Notify::new() }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<T>> {
        // A panic while holding the lock cannot leave a Vec half-pushed.
        self.items.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Adds `item`, or hands it back when the inbox is full. Never blocks beyond the short
    /// lock; wakes the reader only when the inbox was empty.
    pub fn push(&self, item: T) -> Result<(), Full<T>> {
        let mut items = self.lock();
        if items.len() >= self.capacity {
            return Err(Full(item));
        }
        let was_empty = items.is_empty();
        items.push(item);
        drop(items);
        if was_empty {
            self.filled.notify_one();
        }
        Ok(())
    }

    /// Waits until the inbox has something (returns at once if it has; may rarely return
    /// for an inbox drained meanwhile, so check [`Inbox::is_empty`]).
    pub async fn filled(&self) {
        if !self.is_empty() {
            return;
        }
        self.filled.notified().await;
    }

    /// Whether the inbox is empty.
    pub fn is_empty(&self) -> bool {
        self.lock().is_empty()
    }

    /// Moves everything in the inbox, in push order, to the end of `into`.
    pub fn drain(&self, into: &mut Vec<T>) {
        let mut items = self.lock();
        if into.is_empty() {
            // Swap, so that both vectors keep their allocations.
            std::mem::swap(&mut *items, into);
        } else {
            into.append(&mut items);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::time::Duration;

    use super::*;

    #[test]
    fn a_full_inbox_hands_the_item_back_and_drains_in_push_order() {
        let inbox = Inbox::new(3);
        for n in 0..3 {
            assert_eq!(inbox.push(n), Ok(()));
        }
        assert_eq!(inbox.push(3), Err(Full(3)));
        let mut taken = vec![];
        inbox.drain(&mut taken);
        assert_eq!(taken, [0, 1, 2]);
        assert!(inbox.is_empty());
        inbox.push(4).expect("room again");
        inbox.drain(&mut taken);
        assert_eq!(taken, [0, 1, 2, 4]);
    }

    #[tokio::test(flavor = "multi_thread")]
    async fn the_reader_wakes_for_a_push_from_another_thread_and_finds_every_item() {
        let inbox = Arc::new(Inbox::new(10_000));
        let mut taken = Vec::new();
        for round in 0..50 {
            let pusher = inbox.clone();
            let thread = std::thread::spawn(move || {
                for n in 0..100 {
                    pusher.push(round * 100 + n).expect("room");
                }
            });
            tokio::time::timeout(Duration::from_secs(5), inbox.filled())
                .await
                .expect("woken for the round's first push");
            thread.join().expect("pusher");
            inbox.drain(&mut taken);
        }
        assert_eq!(taken, (0..5000).collect::<Vec<_>>());
        // Drained: a reader that waits before the next push is woken by it.
        let pusher = inbox.clone();
        let late = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            pusher.push(5000).expect("room");
        });
        loop {
            tokio::time::timeout(Duration::from_secs(5), inbox.filled()).await.expect("woken");
            if !inbox.is_empty() {
                break;
            }
        }
        late.join().expect("late pusher");
        inbox.drain(&mut taken);
        assert_eq!(taken.last(), Some(&5000));
    }
}
