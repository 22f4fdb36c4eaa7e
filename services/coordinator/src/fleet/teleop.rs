//! Teleop: an operator's velocity for one robot, in force for its ttl. It preempts the
//! robot's goal and mission, holds the robot where the operator leaves it (it does not park
//! and come back), and goes through the avoidance step every tick like any other command
//! ([`Fleet::drive`]), so an operator cannot drive a robot into another one.

use proto::{Frame, GoalState, MissionState, Pose, RobotId, TeleopReply, TeleopRequest};

use super::parking::Parked;
use super::{Effect, Fleet, FleetError};

/// A teleop velocity in force until `until_ms`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TeleopCommand {
    pub(super) request: TeleopRequest,
    pub(super) until_ms: u64,
}

impl Fleet {
    /// A teleop velocity: preempts any active goal and stays in force for its `ttl_ms`. Like
    /// a goal's P-controller output, it goes through the avoidance step every tick, so an
    /// operator cannot drive the robot into another one; the outcome says whether this first
    /// command was limited.
    ///
    /// Refused: a velocity beyond the robot's own published limits (409), an unknown robot
    /// (404), an offline robot, one without a pose, or the fleet e-stop (409).
    pub fn teleop(
        &mut self,
        robot_id: &RobotId,
        request: TeleopRequest,
        now_ms: u64,
    ) -> Result<(TeleopReply, Vec<Effect>), FleetError> {
        proto::Validate::validate(&request)?;
        let entry =
            self.robots.get(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        let limits = entry.limits(&self.config.controller);
        let speed_m_per_s = request.vx_m_per_s.hypot(request.vy_m_per_s);
        let accepted_speed = limits.published_speed_m_per_s.unwrap_or(f64::INFINITY);
        let accepted_omega = limits.published_omega_rad_per_s.unwrap_or(f64::INFINITY);
        if speed_m_per_s > accepted_speed {
            return Err(FleetError::BeyondLimits(proto::ProtoError::OutOfRange {
                field: "speed_m_per_s",
                value: speed_m_per_s,
                min: 0.0,
                max: accepted_speed,
            }));
        }
        if request.omega_rad_per_s.abs() > accepted_omega {
            return Err(FleetError::BeyondLimits(proto::ProtoError::OutOfRange {
                field: "omega_rad_per_s",
                value: request.omega_rad_per_s,
                min: -accepted_omega,
                max: accepted_omega,
            }));
        }
        self.commandable(robot_id)?;
        let mut effects = Vec::new();
        self.end_goal(robot_id, GoalState::Preempted, Some("teleop".into()), now_ms, &mut effects);
        self.end_robot_mission(robot_id, MissionState::Preempted, "teleop", now_ms, &mut effects);
        let until_ms = now_ms.saturating_add(u64::from(request.ttl_ms));
        if let Some(entry) = self.robots.get_mut(robot_id) {
            entry.teleop = Some(TeleopCommand { request, until_ms });
            // Where the operator leaves it is no spot the coordinator chose: it stays put.
            entry.parking.parked = Parked::Held;
        }
        let planned = self.drive(now_ms, 0.0, Some(robot_id), &mut effects).ok_or_else(|| {
            FleetError::Unavailable { robot_id: robot_id.clone(), reason: "no pose yet" }
        })?;
        let reply = TeleopReply { sent: planned.sent, limited: planned.limited, until_ms };
        Ok((reply, effects))
    }

    /// Ends the robot's teleop command (if any) with one zero velocity.
    pub(super) fn stop_teleop(
        &mut self,
        robot_id: &RobotId,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        let had_teleop =
            self.robots.get_mut(robot_id).is_some_and(|entry| entry.teleop.take().is_some());
        if had_teleop {
            self.send_stop(robot_id, now_ms, effects);
        }
    }

    /// Ends (with one zero velocity) the teleop commands whose time is up at `now_ms`, of
    /// every robot or only `only`: before each plan.
    pub(super) fn expire_teleop(
        &mut self,
        now_ms: u64,
        only: Option<&RobotId>,
        effects: &mut Vec<Effect>,
    ) {
        let expired: Vec<RobotId> = self
            .robots
            .iter()
            .filter(|(id, entry)| {
                only.is_none_or(|only| only == *id)
                    && entry.teleop.is_some_and(|teleop| teleop.until_ms <= now_ms)
            })
            .map(|(id, _)| id.clone())
            .collect();
        for robot_id in &expired {
            self.stop_teleop(robot_id, now_ms, effects);
        }
    }
}

/// A teleop request's translation in the floor frame: a robot-frame request is turned with
/// the robot's latest heading (`v_F = floor_from_robot(θ) · v_R`).
pub(super) fn floor_velocity(request: &TeleopRequest, pose: &Pose) -> [f64; 2] {
    match request.frame {
        Frame::Floor => [request.vx_m_per_s, request.vy_m_per_s],
        Frame::Robot => {
            let (sin, cos) = pose.heading_rad.sin_cos();
            [
                cos * request.vx_m_per_s - sin * request.vy_m_per_s,
                sin * request.vx_m_per_s + cos * request.vy_m_per_s,
            ]
        }
    }
}
