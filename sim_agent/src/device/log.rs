//! [`DeviceLog`]: what an emulated device did, for tests and benchmarks.

use std::collections::VecDeque;
use std::time::Instant;

use xdrive_link::device::DeviceCounters;

/// Entries each list of a [`DeviceLog`] keeps: beyond it the oldest are dropped (and
/// counted in [`DeviceLog::evicted`]). At 100 samples a second that is over a quarter of an
/// hour of samples, some 4 MB in all.
pub const LOG_CAPACITY: usize = 100_000;

/// One sample the device sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoggedSample {
    /// When it was written to the line.
    pub at: Instant,
    /// The device's clock in the sample, µs.
    pub time_us: u32,
    /// The cumulative counts in the sample.
    pub counts: [i32; 4],
    /// Its `state` bits (`xdrive_link::frame::state`).
    pub state: u8,
    /// The `seq` of the last powers applied.
    pub applied_seq: u32,
}

/// One change of the motor powers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PowerChange {
    /// When the motors got them.
    pub at: Instant,
    /// The powers, in the device's units (`-power_max ..= power_max`).
    pub powers: [i16; 4],
}

/// The line as the device sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LineState {
    /// The device's baud rate.
    pub device_baud: u32,
    /// The rate the host configured (the pty slave's termios).
    pub host_baud: u32,
}

impl LineState {
    /// The two ends disagree: every byte is garbled both ways.
    pub fn mismatch(&self) -> bool {
        self.device_baud != self.host_baud
    }
}

/// Everything an emulated device sent and applied, bounded by [`LOG_CAPACITY`] per list.
#[derive(Debug, Clone, Default)]
pub struct DeviceLog {
    pub(crate) samples: VecDeque<LoggedSample>,
    pub(crate) power_changes: VecDeque<PowerChange>,
    pub(crate) counters: DeviceCounters,
    pub(crate) last_host_frame: Option<Instant>,
    pub(crate) host_frames: u64,
    pub(crate) hellos_sent: u64,
    pub(crate) dropped_tx_bytes: u64,
    pub(crate) evicted: u64,
    pub(crate) lagged_steps: u64,
    pub(crate) line: LineState,
}

impl DeviceLog {
    /// Every sample sent (the newest [`LOG_CAPACITY`]), oldest first.
    pub fn samples(&self) -> &VecDeque<LoggedSample> {
        &self.samples
    }

    /// Every change of the motor powers (the newest [`LOG_CAPACITY`]), oldest first; the
    /// first is the device's start with its motors stopped.
    pub fn power_changes(&self) -> &VecDeque<PowerChange> {
        &self.power_changes
    }

    /// The powers the motors have now.
    pub fn powers(&self) -> [i16; 4] {
        self.power_changes.back().map_or([0; 4], |change| change.powers)
    }

    /// The first change to all-zero powers at or after `after`: when the motors stopped.
    pub fn stopped_after(&self, after: Instant) -> Option<Instant> {
        self.power_changes
            .iter()
            .find(|change| change.at >= after && change.powers == [0; 4])
            .map(|change| change.at)
    }

    /// The device's protocol counters, as of its last poll.
    pub fn counters(&self) -> DeviceCounters {
        self.counters
    }

    /// When the device last read the end of a valid frame from the host.
    pub fn last_host_frame(&self) -> Option<Instant> {
        self.last_host_frame
    }

    /// Valid frames read from the host.
    pub fn host_frames(&self) -> u64 {
        self.host_frames
    }

    /// Hellos the device answered with.
    pub fn hellos_sent(&self) -> u64 {
        self.hellos_sent
    }

    /// Bytes the device wrote that the line did not take (nobody reading, the slave's queue
    /// full): dropped, as a UART's nobody listens to.
    pub fn dropped_tx_bytes(&self) -> u64 {
        self.dropped_tx_bytes
    }

    /// Entries dropped from the front of the lists to keep them within [`LOG_CAPACITY`].
    pub fn evicted(&self) -> u64 {
        self.evicted
    }

    /// Physics steps skipped because the device's thread fell behind the clock by more than
    /// it catches up with.
    pub fn lagged_steps(&self) -> u64 {
        self.lagged_steps
    }

    /// The line's rates as of the last step.
    pub fn line(&self) -> LineState {
        self.line
    }

    pub(crate) fn push_sample(&mut self, sample: LoggedSample) {
        if push_bounded(&mut self.samples, sample) {
            self.evicted += 1;
        }
    }

    pub(crate) fn push_powers(&mut self, change: PowerChange) {
        if push_bounded(&mut self.power_changes, change) {
            self.evicted += 1;
        }
    }
}

/// Appends `entry`; `true` when the oldest had to go.
fn push_bounded<T>(list: &mut VecDeque<T>, entry: T) -> bool {
    let full = list.len() >= LOG_CAPACITY;
    if full {
        list.pop_front();
    }
    list.push_back(entry);
    full
}
