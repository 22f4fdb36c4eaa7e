//! The mission core: drives one robot through a waypoint sequence, round after round.
//!
//! Pure (no I/O, no clock): [`MissionCore::step`] takes what the fleet knows of the robot
//! and the time since the previous step, and answers with a floor-frame velocity that
//! [`crate::fleet::Fleet`] puts through its one motion path (avoidance, envelope, `cmd_vel`)
//! like a goal's P-controller output. Pausing, resuming, canceling and the life cycle's
//! states are the fleet's; this core only knows which waypoint is next and how to get there.
//!
//! - **Stop waypoints** (`stop: true`, a `dwell_s`, or the last one) are driven by a
//!   [`GoalTracker`], exactly like a plain goal: reached when position and heading settle
//!   within tolerance; then the robot dwells `dwell_s` holding still.
//! - **Pass-through waypoints** are reached when the robot's odometry passes within their
//!   `tolerance_m` (default [`proto::DEFAULT_WAYPOINT_TOLERANCE_M`]), so a corner is cut by at
//!   most that. The speed toward a pass-through waypoint is the P term toward it, capped by
//!   `v_max` and by a braking profile down to the speed the robot may keep through it: the
//!   corner speed `√(tolerance · a / sin(φ/2))` for a turn of `φ` (the drift of a velocity
//!   change at deceleration `a`), and never more than lets it brake to zero at the next stop
//!   waypoint. Within `LOOKAHEAD_TOLERANCES` tolerances of the waypoint a feed-forward along
//!   the next leg (at most half the corner speed) starts the turn early; the P term keeps
//!   aiming at the waypoint, so the distance to it still shrinks every step and the robot
//!   passes inside its tolerance.
//! - A pass-through waypoint's tracker is used for its abort conditions only (timeout per
//!   waypoint, stall, blocked).

use drive::{ControllerConfig, GoalPhase, GoalPose, GoalTracker, Observation, Twist};
use proto::{DEFAULT_WAYPOINT_TOLERANCE_M, Waypoint};

/// A pass-through waypoint's feed-forward starts this many tolerances before it.
const LOOKAHEAD_TOLERANCES: f64 = 3.0;
/// Share of the corner speed the feed-forward along the next leg adds, at most.
const FEED_FORWARD_SHARE: f64 = 0.5;
/// Smallest `sin(φ/2)` the corner speed is computed with (a nearly straight pass).
const MIN_TURN_SINE: f64 = 0.05;
/// Deceleration the profiles assume when the controller has none, m/s².
const DEFAULT_DECEL_M_PER_S2: f64 = 3.8;

/// What one step produced.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionStep {
    /// Floor-frame velocity (m/s, rad/s); zero while dwelling and once finished.
    pub command_floor: Twist,
    /// Distance from the robot to the current waypoint, m.
    pub distance_m: f64,
    /// Waypoints reached in this step.
    pub reached: u32,
    /// Set on the one step where the mission finished.
    pub finished: Option<Finish>,
}

/// How a mission's driving ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Finish {
    /// Every round done.
    Succeeded,
    /// Gave up at the current waypoint (`timeout`, `stalled`, `blocked`).
    Aborted(String),
}

/// The waypoints still to drive, the position in them, and the current waypoint's tracker.
#[derive(Debug, Clone)]
pub struct MissionCore {
    waypoints: Vec<Waypoint>,
    rounds: Option<u32>,
    current: usize,
    round: u32,
    reached: u64,
    controller: ControllerConfig,
    tracker: Option<GoalTracker>,
    dwell_left_s: Option<f64>,
    finished: bool,
}

impl MissionCore {
    /// A mission through `waypoints` (at least one, validated by `proto`) for `rounds`
    /// rounds (`None`: forever), driven with `controller` (the robot's limits in force; its
    /// tolerances are the defaults of waypoints without their own heading tolerance).
    pub fn new(
        waypoints: Vec<Waypoint>,
        rounds: Option<u32>,
        controller: ControllerConfig,
    ) -> Self {
        Self {
            finished: waypoints.is_empty(),
            waypoints,
            rounds,
            current: 0,
            round: 1,
            reached: 0,
            controller,
            tracker: None,
            dwell_left_s: None,
        }
    }

    /// A mission resumed at waypoint `current` of round `round`, `reached` waypoints reached
    /// so far (a restart: [`crate::fleet::Fleet::restore`]); out-of-range positions are
    /// clamped to the last waypoint.
    pub fn resume(
        waypoints: Vec<Waypoint>,
        rounds: Option<u32>,
        controller: ControllerConfig,
        current: usize,
        round: u32,
        reached: u64,
    ) -> Self {
        let current = current.min(waypoints.len().saturating_sub(1));
        Self { current, round: round.max(1), reached, ..Self::new(waypoints, rounds, controller) }
    }

    /// The waypoints.
    pub fn waypoints(&self) -> &[Waypoint] {
        &self.waypoints
    }
    /// Index of the waypoint being driven to.
    pub fn current(&self) -> usize {
        self.current
    }
    /// The round, 1-based.
    pub fn round(&self) -> u32 {
        self.round
    }
    /// Waypoints reached so far, over every round.
    pub fn reached(&self) -> u64 {
        self.reached
    }
    /// Whether it finished (then it only ever outputs zero).
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// Whether waypoint `idx` stops: asked to, has a dwell, or is the last one.
    pub fn is_stop(&self, idx: usize) -> bool {
        let waypoint = &self.waypoints[idx];
        idx + 1 == self.waypoints.len()
            || waypoint.stop.unwrap_or(false)
            || waypoint.dwell_s.is_some_and(|dwell_s| dwell_s > 0.0)
    }

    /// Appends waypoints (the ones reached are untouched; the old last one becomes
    /// pass-through unless it asked to stop, or is being settled at now).
    pub fn append(&mut self, waypoints: &[Waypoint]) {
        let settling_last = self.current + 1 == self.waypoints.len()
            && (self.dwell_left_s.is_some() || self.tracker.is_some());
        if settling_last && let Some(last) = self.waypoints.last_mut() {
            // It is already being stopped at: keep it a stop.
            last.stop = Some(true);
        }
        self.waypoints.extend_from_slice(waypoints);
        self.finished = false;
    }

    /// Pausing: the current waypoint's clocks (timeout, stall) restart on resume, from
    /// where the robot is then. A dwell keeps what is left of it.
    pub fn pause(&mut self) {
        self.tracker = None;
    }

    /// One step from `observation`, `dt_s` after the previous one.
    pub fn step(&mut self, observation: &Observation, dt_s: f64) -> MissionStep {
        let mut out = MissionStep {
            command_floor: Twist::default(),
            distance_m: 0.0,
            reached: 0,
            finished: None,
        };
        if self.finished {
            return out;
        }
        if let Some(left_s) = self.dwell_left_s.as_mut() {
            *left_s -= dt_s.max(0.0);
            if *left_s > 0.0 {
                return out;
            }
            self.dwell_left_s = None;
            // Counted reached when it settled, before the dwell.
            self.advance(&mut out, false);
            if self.finished {
                return out;
            }
        }
        // A pass-through waypoint reached, then the command toward the next one in the same
        // step (a corner must not cost a zero step).
        for pass in 0..2 {
            let idx = self.current;
            let waypoint = self.waypoints[idx];
            let stop = self.is_stop(idx);
            let pose = observation.pose;
            let controller = self.waypoint_controller(&waypoint);
            if self.tracker.is_none() {
                let target = GoalPose {
                    x_m: waypoint.x_m,
                    y_m: waypoint.y_m,
                    heading_rad: waypoint.heading_rad.unwrap_or(pose.heading_rad),
                };
                match GoalTracker::new(target, controller) {
                    Ok(tracker) => self.tracker = Some(tracker),
                    Err(error) => {
                        self.finished = true;
                        out.finished = Some(Finish::Aborted(error.to_string()));
                        return out;
                    }
                }
            }
            let Some(tracker) = self.tracker.as_mut() else { return out };
            let step_dt_s = if pass == 0 { dt_s } else { 0.0 };
            let output = tracker.observe(observation, step_dt_s);
            let heading_target = tracker.goal().heading_rad;
            out.distance_m = output.distance_m;
            // At most one waypoint is reached per step (the second pass only aims).
            if pass == 0 && !stop && output.distance_m <= controller.tolerance_m {
                self.advance(&mut out, true);
                if self.finished {
                    return out;
                }
                continue;
            }
            match output.phase {
                GoalPhase::Succeeded => {
                    match waypoint.dwell_s.filter(|dwell_s| *dwell_s > 0.0) {
                        Some(dwell_s) => {
                            self.reached += 1;
                            out.reached += 1;
                            self.tracker = None;
                            self.dwell_left_s = Some(dwell_s);
                        }
                        None => self.advance(&mut out, true),
                    }
                    return out;
                }
                GoalPhase::Aborted(reason) => {
                    self.finished = true;
                    self.tracker = None;
                    out.finished = Some(Finish::Aborted(reason.to_string()));
                    return out;
                }
                GoalPhase::Active => {}
            }
            out.command_floor = if stop {
                output.command_floor
            } else {
                let omega = (controller.k_heading_per_s
                    * drive::wrap_angle_rad(heading_target - pose.heading_rad))
                .clamp(-controller.omega_max_rad_per_s, controller.omega_max_rad_per_s);
                let [vx, vy] = self.pass_through_velocity([pose.x_m, pose.y_m], &controller);
                Twist::new(vx, vy, omega)
            };
            return out;
        }
        out
    }

    fn waypoint_controller(&self, waypoint: &Waypoint) -> ControllerConfig {
        ControllerConfig {
            tolerance_m: waypoint.tolerance_m.unwrap_or(DEFAULT_WAYPOINT_TOLERANCE_M),
            tolerance_rad: waypoint.tolerance_rad.unwrap_or(if waypoint.heading_rad.is_some() {
                self.controller.tolerance_rad
            } else {
                // No heading asked for: the target heading is the robot's own; any small
                // drift of it is not worth waiting for.
                self.controller.tolerance_rad.max(0.05)
            }),
            ..self.controller
        }
    }

    /// Counts the current waypoint reached and moves to the next (next round, or finished).
    fn advance(&mut self, out: &mut MissionStep, count: bool) {
        if count {
            self.reached += 1;
            out.reached += 1;
        }
        self.tracker = None;
        self.current += 1;
        if self.current == self.waypoints.len() {
            if self.rounds.is_some_and(|rounds| self.round >= rounds) {
                self.current -= 1;
                self.finished = true;
                out.finished = Some(Finish::Succeeded);
                return;
            }
            self.round = self.round.saturating_add(1);
            self.current = 0;
        }
    }

    /// The speed the robot may keep through waypoint `idx`, coming from `from`: zero at a
    /// stop, else the corner speed, within what lets it brake for the next stop.
    fn pass_speed(&self, idx: usize, from: [f64; 2], a: f64, v_max: f64) -> f64 {
        // Walk forward to the next stop, then fold the braking limits back.
        let mut limits = Vec::new();
        let mut previous = from;
        let mut j = idx;
        while !self.is_stop(j) {
            let here = [self.waypoints[j].x_m, self.waypoints[j].y_m];
            let next = [self.waypoints[j + 1].x_m, self.waypoints[j + 1].y_m];
            let incoming = unit([here[0] - previous[0], here[1] - previous[1]]);
            let outgoing = unit([next[0] - here[0], next[1] - here[1]]);
            let cos = (incoming[0] * outgoing[0] + incoming[1] * outgoing[1]).clamp(-1.0, 1.0);
            let half_sine = ((1.0 - cos) / 2.0).sqrt().max(MIN_TURN_SINE);
            let tolerance_m = self.waypoints[j].tolerance_m.unwrap_or(DEFAULT_WAYPOINT_TOLERANCE_M);
            let corner = (tolerance_m * a / half_sine).sqrt().min(v_max);
            limits.push((corner, (next[0] - here[0]).hypot(next[1] - here[1])));
            previous = here;
            j += 1;
        }
        limits.iter().rev().fold(0.0, |after, (corner, leg_m)| {
            corner.min((after * after + 2.0 * a * leg_m).sqrt())
        })
    }

    fn pass_through_velocity(&self, position: [f64; 2], controller: &ControllerConfig) -> [f64; 2] {
        let idx = self.current;
        let waypoint = self.waypoints[idx];
        let a = controller.decel_m_per_s2.unwrap_or(DEFAULT_DECEL_M_PER_S2);
        let v_max = controller.v_max_m_per_s;
        let to = [waypoint.x_m - position[0], waypoint.y_m - position[1]];
        let distance_m = to[0].hypot(to[1]);
        let keep = self.pass_speed(idx, position, a, v_max);
        let speed = v_max
            .min((keep * keep + 2.0 * a * distance_m).sqrt())
            .min(controller.kp_per_s * distance_m + keep);
        let toward = unit(to);
        let next = self.waypoints[idx + 1];
        let along = unit([next.x_m - waypoint.x_m, next.y_m - waypoint.y_m]);
        let lookahead_m = LOOKAHEAD_TOLERANCES * controller.tolerance_m;
        let weight = (1.0 - distance_m / lookahead_m).clamp(0.0, 1.0);
        let feed_forward = FEED_FORWARD_SHARE * weight * keep;
        [toward[0] * speed + along[0] * feed_forward, toward[1] * speed + along[1] * feed_forward]
    }
}

fn unit(v: [f64; 2]) -> [f64; 2] {
    let norm = v[0].hypot(v[1]);
    if norm > 0.0 { [v[0] / norm, v[1] / norm] } else { [0.0, 0.0] }
}

#[cfg(test)]
mod tests;
