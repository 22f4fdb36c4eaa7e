//! The loop's clock: what wakes the robot service once per period.
//!
//! Both kinds keep a fixed schedule (tick `n` is due at `start + n · period`) and skip the
//! ticks a late wakeup missed rather than bunching them; the loop counts those as late.

use std::time::Duration;

/// How the robot service's loop is paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Pacing {
    /// tokio's timer wheel (`tokio::time::interval`), shared by every task of the runtime:
    /// the choice for many robots in one process. The wheel's levels are 64 ms wide, so a
    /// deadline past the next 64 ms boundary costs one extra wakeup to move it down a level:
    /// at 25 ms, every 2.6 ticks or so. Re-arming the timer also wakes the runtime's reactor.
    #[default]
    Runtime,
    /// A periodic kernel timer per robot (Linux `timerfd`), read through the runtime's
    /// reactor: exactly one wakeup per tick and nothing to re-arm. The choice for one robot
    /// per process; it holds one file descriptor per robot. Elsewhere than Linux it is
    /// [`Pacing::Runtime`].
    KernelTimer,
}

/// A started clock of one kind.
pub(crate) enum Pacer {
    Runtime(tokio::time::Interval),
    #[cfg(target_os = "linux")]
    Kernel(kernel::KernelTimer),
}

impl Pacer {
    /// Starts a clock whose first tick is due at once (a runtime interval) or one period from
    /// now (a kernel timer). Must be called inside the tokio runtime that will await it.
    pub(crate) fn start(pacing: Pacing, period: Duration) -> std::io::Result<Pacer> {
        match pacing {
            #[cfg(target_os = "linux")]
            Pacing::KernelTimer => Ok(Pacer::Kernel(kernel::KernelTimer::start(period)?)),
            _ => {
                let mut interval = tokio::time::interval(period);
                interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                Ok(Pacer::Runtime(interval))
            }
        }
    }

    /// Waits for the next due tick.
    pub(crate) async fn tick(&mut self) -> std::io::Result<()> {
        match self {
            Pacer::Runtime(interval) => {
                interval.tick().await;
                Ok(())
            }
            #[cfg(target_os = "linux")]
            Pacer::Kernel(timer) => timer.tick().await,
        }
    }
}

#[cfg(target_os = "linux")]
mod kernel {
    use std::time::Duration;

    use rustix::fd::OwnedFd;
    use rustix::time::{
        Itimerspec, TimerfdClockId, TimerfdFlags, TimerfdTimerFlags, Timespec, timerfd_create,
        timerfd_settime,
    };
    use tokio::io::Interest;
    use tokio::io::unix::AsyncFd;

    /// A non-blocking periodic `timerfd` on the monotonic clock, registered with the reactor.
    pub(crate) struct KernelTimer(AsyncFd<OwnedFd>);

    fn timespec(duration: Duration) -> Timespec {
        Timespec {
            tv_sec: duration.as_secs().try_into().unwrap_or(i64::MAX),
            tv_nsec: duration.subsec_nanos().into(),
        }
    }

    impl KernelTimer {
        pub(crate) fn start(period: Duration) -> std::io::Result<KernelTimer> {
            // A zero interval would disarm the timer after its first expiry.
            let period = period.max(Duration::from_micros(1));
            let fd = timerfd_create(
                TimerfdClockId::Monotonic,
                TimerfdFlags::NONBLOCK | TimerfdFlags::CLOEXEC,
            )?;
            let spec = Itimerspec { it_interval: timespec(period), it_value: timespec(period) };
            timerfd_settime(&fd, TimerfdTimerFlags::empty(), &spec)?;
            // SAFETY: `register_with_interest` needs the descriptor to stay open and be the
            // same one for as long as the `AsyncFd` lives. An `OwnedFd` owns it, closes it
            // only when dropped (which the `AsyncFd` does last), and always returns it.
            #[allow(unsafe_code)]
            let registered = unsafe { AsyncFd::register_with_interest(fd, Interest::READABLE) };
            Ok(KernelTimer(registered.map_err(std::io::Error::from)?))
        }

        /// Waits until the timer has expired at least once since the last read, and reads
        /// (clears) its expiration count: however many periods passed, one tick.
        pub(crate) async fn tick(&mut self) -> std::io::Result<()> {
            loop {
                let mut ready = self.0.readable().await?;
                let mut expirations = [0_u8; 8];
                match ready.try_io(|fd| Ok(rustix::io::read(fd.get_ref(), &mut expirations)?)) {
                    Ok(read) => {
                        // The read took every expiration so far: the timer is not readable
                        // until the next one, which sets readiness anew. Clearing it now
                        // saves the next tick a read that would only say "not yet".
                        ready.clear_ready();
                        return read.map(drop);
                    }
                    Err(_would_block) => continue,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    use super::{Pacer, Pacing};

    const PERIOD: Duration = Duration::from_millis(10);

    /// Ticks keep the period on average (never faster), and a late wakeup skips the missed
    /// ticks: the tick after it is a full schedule slot away, not due at once.
    async fn keeps_schedule_and_skips(pacing: Pacing) {
        let mut pacer = Pacer::start(pacing, PERIOD).expect("clock");
        pacer.tick().await.expect("tick");
        let started = Instant::now();
        for _ in 0..20 {
            pacer.tick().await.expect("tick");
        }
        let elapsed = started.elapsed();
        assert!(elapsed >= PERIOD * 19, "{pacing:?}: 20 ticks in {elapsed:?}");
        assert!(elapsed < PERIOD * 60, "{pacing:?}: 20 ticks in {elapsed:?}");

        // Miss five ticks (a blocked thread), then tick: the missed ones are not replayed.
        std::thread::sleep(PERIOD * 5 + PERIOD / 2);
        pacer.tick().await.expect("late tick");
        let after_late = Instant::now();
        pacer.tick().await.expect("tick");
        pacer.tick().await.expect("tick");
        let two_more = after_late.elapsed();
        assert!(two_more >= PERIOD, "{pacing:?}: missed ticks replayed ({two_more:?} for two)");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn the_runtime_timer_keeps_schedule_and_skips() {
        keeps_schedule_and_skips(Pacing::Runtime).await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 1)]
    async fn the_kernel_timer_keeps_schedule_and_skips() {
        keeps_schedule_and_skips(Pacing::KernelTimer).await;
    }
}
