//! The robot loop's pure core: a state machine with no I/O and no clock.
//!
//! The shell (`service`) feeds it what arrived (velocity goals with their receipt time,
//! e-stop commands, undecodable payloads) and calls [`RobotCore::tick`] once per loop with the
//! encoder deltas and the loop time. Each tick, in order:
//! 1. odometry update from the deltas;
//! 2. pick the goal: the latest valid one, if still live (e-stop and the watchdog override);
//! 3. mix (a `floor` goal is converted with the heading just estimated), desaturate,
//!    slew-limit, lead by the motor lag feedforward — or stop at once, bypassing the slew
//!    limiter, when there is no live goal;
//! 4. return the powers to write and the pose to publish.
//!
//! Motion safety:
//! - a goal is live from its receipt for `min(ttl_ms, cmd_timeout)`; with no live goal the
//!   powers are 0 on the next tick and stay 0 until a fresh goal arrives (the watchdog);
//! - a goal with a `seq` not newer than the last one accepted from its sender is rejected, and
//!   so is one that arrived later than its `ttl_ms` beyond the fastest delivery seen from that
//!   sender (judged without comparing the two hosts' clocks: see [`senders`]); so is anything
//!   non-finite or beyond the configured limits;
//! - an e-stop (fleet-wide or this robot's) latches the powers at 0 and drops the current goal
//!   until that scope is explicitly released;
//! - a command (goal, pose reset, e-stop release) carrying a coordinator epoch older than the
//!   newest the robot has seen, from a command or a [`proto::LeaderNotice`], is refused: a
//!   deposed coordinator never drives the robot ([`proto::leader`]). Engaging an e-stop is
//!   never refused;
//! - a hardware fault (a serial controller silent for 100 ms, a link down, an e-stop input)
//!   writes zero powers at once (a controller out of reach stops by its own watchdog),
//!   drops the goal, and refuses goals until a read succeeds.

use std::collections::BTreeMap;

use drive::{
    DriveConfig, Integrator, LagFeedforward, Mixer, Odometry, OdometryStep, Pose2, SlewLimiter,
    Twist, VelocityFrame, WheelPowers, WheelTicks,
};
use proto::{EstopState, Frame, ProtoError, VelocityGoal, WatchdogState};

use crate::hardware::{EncoderReading, HardwareFault};

pub mod senders;

pub use senders::{LATE_GOALS_BEFORE_RELEARN, MAX_TRACKED_SENDERS};
use senders::{Senders, Timing};

/// Settings of the core, derived from the robot's configuration.
#[derive(Debug, Clone, Copy)]
pub struct CoreConfig {
    /// Drive geometry and limits.
    pub drive: DriveConfig,
    /// Odometry integrator.
    pub integrator: Integrator,
    /// No valid goal for this long → motors 0 (WPILib MotorSafety's 100 ms by default).
    pub cmd_timeout_s: f64,
    /// Goals faster than this are rejected, m/s.
    pub max_speed_m_per_s: f64,
    /// Goals turning faster than this are rejected, rad/s.
    pub max_omega_rad_per_s: f64,
}

impl CoreConfig {
    /// From the wire configuration and its validated drive configuration; the speed limits
    /// default to what the wheels can do.
    pub fn from_robot_config(config: &proto::RobotConfig, drive: DriveConfig) -> Self {
        Self {
            drive,
            integrator: Integrator::Exact,
            cmd_timeout_s: f64::from(config.cmd_timeout_ms) / 1000.0,
            max_speed_m_per_s: config.max_speed_m_per_s.unwrap_or(drive.max_translation_m_per_s()),
            max_omega_rad_per_s: config
                .max_omega_rad_per_s
                .unwrap_or(drive.max_rotation_rad_per_s()),
        }
    }
}

/// Which e-stop a command addresses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EstopScope {
    /// `fleet/v1/estop`.
    Fleet,
    /// This robot's own `…/estop` key.
    Robot,
}

/// Why a goal was not accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GoalRejection {
    /// The payload did not decode or failed validation (NaN, ranges, limits, wrong types).
    #[error("invalid goal: {0}")]
    Invalid(#[from] ProtoError),
    /// `seq` is not newer than the last accepted from the same sender (replay or reorder).
    #[error("stale seq {seq} from `{sender}` (last accepted {last})")]
    StaleSeq {
        /// Sender.
        sender: String,
        /// Offered seq.
        seq: u64,
        /// Last accepted seq.
        last: u64,
    },
    /// Arrived more than its ttl later than the fastest delivery seen from its sender.
    #[error(
        "expired on arrival: {late_ms} ms later than `{sender}`'s fastest delivery, ttl {ttl_ms} ms"
    )]
    Expired {
        /// Sender.
        sender: String,
        /// How much later than the sender's fastest delivery, ms.
        late_ms: u64,
        /// Its ttl, ms.
        ttl_ms: u32,
    },
    /// An e-stop is latched; goals are dropped until it is released.
    #[error("e-stop engaged")]
    Estopped,
    /// The hardware reports a fault (a silent or disconnected motor controller): goals are
    /// dropped until it recovers.
    #[error("hardware fault: {0}")]
    HardwareFault(String),
    /// Sent by a coordinator whose epoch is older than the newest seen (a deposed leader).
    #[error("stale coordinator epoch {epoch} (newest seen {newest})")]
    StaleEpoch {
        /// The command's epoch.
        epoch: u64,
        /// The newest epoch seen.
        newest: u64,
    },
}

impl GoalRejection {
    /// Short tag for logs and counters.
    pub fn kind(&self) -> &'static str {
        match self {
            GoalRejection::Invalid(error) => error.kind(),
            GoalRejection::StaleSeq { .. } => "stale_seq",
            GoalRejection::Expired { .. } => "expired",
            GoalRejection::Estopped => "estopped",
            GoalRejection::StaleEpoch { .. } => "stale_epoch",
            GoalRejection::HardwareFault(_) => "hardware_fault",
        }
    }
}

/// The goal being applied.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LiveGoal {
    frame: VelocityFrame,
    twist: Twist,
    /// Loop time after which it is no longer applied, s.
    expires_s: f64,
}

/// What one tick decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// The encoder deltas this tick consumed.
    pub ticks: WheelTicks,
    /// The interval the odometry integrated them over, s: the hardware's own clock where
    /// it stamps its samples, else the loop's period.
    pub sample_dt_s: f64,
    /// The hardware's clock at the sample, µs, where it has one.
    pub device_time_us: Option<u32>,
    /// Powers to write to the motors.
    pub powers: WheelPowers,
    /// The odometry step (pose, velocities, slip).
    pub odometry: OdometryStep,
    /// Watchdog state after the tick.
    pub watchdog: WatchdogState,
    /// True when a discrete part of the status changed (watchdog, e-stop, slip flag,
    /// counters), so the shell publishes status now rather than at its next period.
    pub status_changed: bool,
}

/// Counters reported in the robot's status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Loops run.
    pub loops: u64,
    /// Loop ticks that fired late or were skipped.
    pub late_ticks: u64,
    /// Goals (and undecodable payloads) rejected.
    pub rejected_goals: u64,
    /// Goals accepted.
    pub applied_goals: u64,
    /// Commands refused for a stale coordinator epoch (also counted in `rejected_goals`
    /// when they were goals).
    pub stale_epoch_commands: u64,
}

/// The robot loop's state.
#[derive(Debug, Clone)]
pub struct RobotCore {
    config: CoreConfig,
    odometry: Odometry,
    mixer: Mixer,
    slew: SlewLimiter,
    lag: LagFeedforward,
    applied: WheelPowers,
    goal: Option<LiveGoal>,
    senders: Senders,
    /// Last pose-reset `seq` per sender (its own sequence, like `cmd_vel`'s).
    last_pose_seq_by_sender: BTreeMap<String, u64>,
    estop: EstopState,
    /// The newest coordinator epoch seen (0: none).
    newest_epoch: u64,
    watchdog: WatchdogState,
    counters: Counters,
    last_reject_reason: Option<String>,
    status_dirty: bool,
    last_slip_detected: bool,
    /// The hardware's fault, while it lasts.
    hardware_fault: Option<HardwareFault>,
}

impl RobotCore {
    /// A robot at rest at `start`, with no goal.
    pub fn new(config: CoreConfig, start: Pose2) -> Self {
        Self::with_slew(config, start, SlewLimiter::new(config.drive.slew_power_per_s()))
    }

    /// As [`RobotCore::new`] with a custom slew limiter (experiments without slew limiting).
    pub fn with_slew(config: CoreConfig, start: Pose2, slew: SlewLimiter) -> Self {
        Self {
            config,
            odometry: Odometry::new(config.drive, config.integrator, start),
            mixer: Mixer::new(&config.drive),
            slew,
            lag: LagFeedforward::new(
                config.drive.motor_time_constant_s(),
                config.drive.max_power(),
            ),
            applied: [0.0; 4],
            goal: None,
            senders: Senders::default(),
            last_pose_seq_by_sender: BTreeMap::new(),
            estop: EstopState::default(),
            newest_epoch: 0,
            watchdog: WatchdogState::Idle,
            counters: Counters::default(),
            last_reject_reason: None,
            status_dirty: true,
            last_slip_detected: false,
            hardware_fault: None,
        }
    }

    /// Offers a decoded goal that arrived at loop time `received_s` (the loop's monotonic
    /// clock: also what a stamped goal's lateness is judged by).
    pub fn offer_goal(
        &mut self,
        goal: &VelocityGoal,
        received_s: f64,
    ) -> Result<(), GoalRejection> {
        let result = self.check_goal(goal, received_s);
        match result {
            Ok(()) => {
                self.senders.accept(&goal.sender, goal.seq);
                let live_s = (f64::from(goal.ttl_ms) / 1000.0).min(self.config.cmd_timeout_s);
                self.goal = Some(LiveGoal {
                    frame: match goal.frame {
                        Frame::Robot => VelocityFrame::Robot,
                        Frame::Floor => VelocityFrame::Floor,
                    },
                    twist: Twist::new(goal.vx_m_per_s, goal.vy_m_per_s, goal.omega_rad_per_s),
                    expires_s: received_s + live_s,
                });
                self.counters.applied_goals += 1;
                Ok(())
            }
            Err(rejection) => {
                self.record_rejection(&rejection);
                Err(rejection)
            }
        }
    }

    /// Applies a pose reset (`fleet/v1/robots/{id}/set_pose`): the odometry estimate jumps to
    /// the given pose before the next tick. A `seq` not newer than the last pose reset from
    /// the same sender is refused (replay or reorder); so is an invalid one.
    pub fn set_pose(&mut self, command: &proto::SetPose) -> Result<(), GoalRejection> {
        let checked = proto::Validate::validate(command)
            .map_err(GoalRejection::Invalid)
            .and_then(|()| self.fence(command.epoch))
            .and_then(|()| match self.last_pose_seq_by_sender.get(&command.sender) {
                Some(last) if command.seq <= *last => Err(GoalRejection::StaleSeq {
                    sender: command.sender.clone(),
                    seq: command.seq,
                    last: *last,
                }),
                _ => Ok(()),
            });
        if let Err(rejection) = checked {
            self.record_rejection(&rejection);
            return Err(rejection);
        }
        if self.last_pose_seq_by_sender.len() >= MAX_TRACKED_SENDERS
            && !self.last_pose_seq_by_sender.contains_key(&command.sender)
        {
            self.last_pose_seq_by_sender.clear();
        }
        self.last_pose_seq_by_sender.insert(command.sender.clone(), command.seq);
        self.odometry.reset(Pose2::new(command.x_m, command.y_m, command.heading_rad));
        self.status_dirty = true;
        Ok(())
    }

    /// Counts a payload that never became a goal (malformed JSON, wrong types).
    pub fn reject_payload(&mut self, error: ProtoError) -> GoalRejection {
        let rejection = GoalRejection::Invalid(error);
        self.record_rejection(&rejection);
        rejection
    }

    /// Takes an e-stop command for one scope ([`RobotCore::set_estop`]): engaging always
    /// holds; a release from a stale coordinator epoch is refused. Returns whether the state
    /// changed.
    pub fn command_estop(
        &mut self,
        scope: EstopScope,
        command: &proto::EstopCommand,
    ) -> Result<bool, GoalRejection> {
        if command.engaged {
            // Obeyed from any epoch; a newer one is news of a leader as well.
            if let Some(epoch) = command.epoch {
                self.note_leader_epoch(epoch);
            }
        } else if let Err(rejection) = self.fence(command.epoch) {
            self.last_reject_reason = Some(rejection.to_string());
            self.status_dirty = true;
            return Err(rejection);
        }
        Ok(self.set_estop(scope, command.engaged))
    }

    /// A coordinator leads with `epoch` ([`proto::LeaderNotice`]): commands from older
    /// epochs are refused from now on.
    pub fn note_leader_epoch(&mut self, epoch: u64) {
        if epoch > self.newest_epoch {
            self.newest_epoch = epoch;
            self.status_dirty = true;
        }
    }

    /// The newest coordinator epoch seen (0: none).
    pub fn newest_epoch(&self) -> u64 {
        self.newest_epoch
    }

    /// Checks a command's coordinator epoch against the newest seen, and raises that.
    fn fence(&mut self, epoch: Option<u64>) -> Result<(), GoalRejection> {
        let Some(epoch) = epoch else { return Ok(()) };
        if epoch < self.newest_epoch {
            self.counters.stale_epoch_commands += 1;
            return Err(GoalRejection::StaleEpoch { epoch, newest: self.newest_epoch });
        }
        self.note_leader_epoch(epoch);
        Ok(())
    }

    /// Engages or releases one e-stop scope. Engaging drops the current goal. Returns
    /// whether the state changed.
    pub fn set_estop(&mut self, scope: EstopScope, engaged: bool) -> bool {
        let flag = match scope {
            EstopScope::Fleet => &mut self.estop.fleet,
            EstopScope::Robot => &mut self.estop.robot,
        };
        let changed = *flag != engaged;
        *flag = engaged;
        if engaged {
            self.goal = None;
        }
        self.status_dirty |= changed;
        changed
    }

    /// Counts `n` late or skipped loop ticks (the shell measures them).
    pub fn note_late_ticks(&mut self, n: u64) {
        if n > 0 {
            self.counters.late_ticks += n;
            self.status_dirty = true;
        }
    }

    /// One loop at loop time `now_s`, `dt_s` after the previous one, with ticks counted over
    /// that same period (simulated hardware).
    pub fn tick(&mut self, ticks: WheelTicks, now_s: f64, dt_s: f64) -> TickOutput {
        self.tick_reading(Ok(EncoderReading::ticks(ticks)), now_s, dt_s)
    }

    /// One loop with what the hardware read: the odometry integrates the ticks over the
    /// hardware's own sample interval where it has one. A fault stops the motors at once
    /// (bypassing the slew limiter), drops the goal and refuses goals until a read succeeds.
    pub fn tick_reading(
        &mut self,
        reading: Result<EncoderReading, HardwareFault>,
        now_s: f64,
        dt_s: f64,
    ) -> TickOutput {
        let reading = match reading {
            Ok(reading) => {
                if self.hardware_fault.take().is_some() {
                    self.status_dirty = true;
                }
                reading
            }
            Err(fault) => {
                self.note_fault(fault);
                EncoderReading::default()
            }
        };
        let sample_dt_s =
            reading.sample_dt_s.filter(|dt| dt.is_finite() && *dt > 0.0).unwrap_or(dt_s);
        let odometry = if reading == EncoderReading::NO_NEW_SAMPLE {
            // No new sample this tick: the pose and velocities hold until it comes (its
            // ticks are not lost: the next reading carries them).
            *self.odometry.last_step()
        } else {
            self.odometry.update(reading.ticks, sample_dt_s)
        };
        self.counters.loops += 1;
        if self.hardware_fault.is_some() {
            self.goal = None;
        }
        let live_goal = self.goal.filter(|goal| now_s < goal.expires_s);
        if live_goal.is_none() {
            self.goal = None;
        }
        let (powers, watchdog) = match live_goal {
            Some(goal) if !self.estop.engaged() => {
                let target =
                    self.mixer.mix_in_frame(goal.twist, goal.frame, odometry.pose.heading_rad);
                let ramped = self.slew.step(target, dt_s);
                (self.lag.apply(ramped, dt_s), WatchdogState::Ok)
            }
            _ => {
                self.lag.reset();
                (self.slew.stop(), WatchdogState::Idle)
            }
        };
        self.applied = powers;
        self.status_dirty |= watchdog != self.watchdog;
        self.status_dirty |= odometry.slip_detected != self.last_slip_detected;
        self.watchdog = watchdog;
        self.last_slip_detected = odometry.slip_detected;
        let status_changed = std::mem::take(&mut self.status_dirty);
        TickOutput {
            ticks: reading.ticks,
            sample_dt_s,
            device_time_us: reading.device_time_us,
            powers,
            odometry,
            watchdog,
            status_changed,
        }
    }

    /// The hardware reports `fault`: goals are dropped and refused, and the motors held at
    /// zero, until a read succeeds again.
    pub fn note_fault(&mut self, fault: HardwareFault) {
        if self.hardware_fault.as_ref() != Some(&fault) {
            self.status_dirty = true;
            self.hardware_fault = Some(fault);
        }
        self.goal = None;
    }

    /// The hardware's fault, while it lasts.
    pub fn hardware_fault(&self) -> Option<&HardwareFault> {
        self.hardware_fault.as_ref()
    }

    /// Stops the motors at once, bypassing the slew limiter, and drops the goal, as the
    /// watchdog does: the run is ending. Returns the powers to write (all zero).
    pub fn stop(&mut self) -> WheelPowers {
        self.goal = None;
        self.lag.reset();
        self.applied = self.slew.stop();
        self.status_dirty |= self.watchdog != WatchdogState::Idle;
        self.watchdog = WatchdogState::Idle;
        self.applied
    }

    /// Current pose estimate.
    pub fn pose(&self) -> Pose2 {
        self.odometry.pose()
    }
    /// The last odometry step.
    pub fn last_step(&self) -> &OdometryStep {
        self.odometry.last_step()
    }
    /// Powers applied by the last tick.
    pub fn powers(&self) -> WheelPowers {
        self.applied
    }
    /// Latched e-stop flags.
    pub fn estop(&self) -> EstopState {
        self.estop
    }
    /// Watchdog state after the last tick.
    pub fn watchdog(&self) -> WatchdogState {
        self.watchdog
    }
    /// Counters.
    pub fn counters(&self) -> Counters {
        self.counters
    }
    /// The last rejection, for status.
    pub fn last_reject_reason(&self) -> Option<&str> {
        self.last_reject_reason.as_deref()
    }
    /// The configuration.
    pub fn config(&self) -> &CoreConfig {
        &self.config
    }

    fn check_goal(&mut self, goal: &VelocityGoal, received_s: f64) -> Result<(), GoalRejection> {
        goal.validate_limits(self.config.max_speed_m_per_s, self.config.max_omega_rad_per_s)?;
        self.fence(goal.epoch)?;
        if self.estop.engaged() {
            return Err(GoalRejection::Estopped);
        }
        if let Some(fault) = &self.hardware_fault {
            return Err(GoalRejection::HardwareFault(fault.message.clone()));
        }
        if let Some(last) = self.senders.last_seq(&goal.sender)
            && goal.seq <= last
        {
            return Err(GoalRejection::StaleSeq {
                sender: goal.sender.clone(),
                seq: goal.seq,
                last,
            });
        }
        let Some(stamp_ms) = goal.stamp_ms else { return Ok(()) };
        match self.senders.judge(&goal.sender, stamp_ms, received_s, goal.ttl_ms) {
            // A sender's first stamped goal only sets its floor, and is judged by receipt.
            Timing::OnTime | Timing::Calibrating => Ok(()),
            Timing::Late { late_ms } => Err(GoalRejection::Expired {
                sender: goal.sender.clone(),
                late_ms: late_ms as u64,
                ttl_ms: goal.ttl_ms,
            }),
        }
    }

    fn record_rejection(&mut self, rejection: &GoalRejection) {
        self.counters.rejected_goals += 1;
        self.last_reject_reason = Some(rejection.to_string());
        self.status_dirty = true;
    }
}

#[cfg(test)]
mod tests;
