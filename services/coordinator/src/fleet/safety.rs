//! Who may not take commands, and the stops that end what robots do: the fleet e-stop
//! ([`Fleet::set_estop`]); one robot's own e-stop (held by the coordinator, or reported
//! latched by the robot); a hardware fault the robot reports (which also ends its motion,
//! [`Fleet::on_hardware_fault`]); ids published by two robot processes; recordings played
//! back.
//!
//! Kept apart from the goal, teleop and mission paths of [`Fleet`]: they make one check,
//! [`Fleet::commandable`] (which asks [`Fleet::robot_refusal`]), before they accept anything.

use proto::{FleetEvent, GoalState, RobotId, RobotState};

use super::{Effect, Fleet, FleetError, PAUSE_ESTOP, RobotEntry};

impl Fleet {
    /// Engages or releases the fleet e-stop. Engaging aborts every active goal and pauses
    /// every running mission (reason `estop`; releasing does not resume them).
    pub fn set_estop(&mut self, engaged: bool, now_ms: u64) -> Vec<Effect> {
        let mut effects = vec![Effect::SendEstop(engaged)];
        if engaged != self.estop_engaged {
            self.estop_engaged = engaged;
            effects.push(Effect::Broadcast(FleetEvent::Estop { engaged }));
        }
        if engaged {
            let ids: Vec<RobotId> = self.robots.keys().cloned().collect();
            for robot_id in ids {
                self.stop_teleop(&robot_id, now_ms, &mut effects);
                self.end_goal(
                    &robot_id,
                    GoalState::Aborted,
                    Some("fleet e-stop".into()),
                    now_ms,
                    &mut effects,
                );
            }
            self.pause_missions(None, PAUSE_ESTOP, now_ms, &mut effects);
        }
        effects
    }

    /// Engages or releases robot `robot_id`'s own e-stop (its `…/estop` key). Engaging ends
    /// its teleop command, aborts its active goal and pauses its running mission (reason
    /// `estop`, resumed only when
    /// asked); the coordinator then holds the stop (re-announced by the event loop,
    /// see [`Fleet::robot_estops`]) until it is released here. Releasing also clears a stop
    /// engaged by someone else over zenoh. Replies with the new state.
    ///
    /// Refused only for a robot never seen ([`FleetError::UnknownRobot`]); an offline robot
    /// can be e-stopped, and gets the stop when it comes back.
    pub fn set_robot_estop(
        &mut self,
        robot_id: &RobotId,
        engaged: bool,
        now_ms: u64,
    ) -> Result<(bool, Vec<Effect>), FleetError> {
        let entry = self
            .robots
            .get_mut(robot_id)
            .ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        entry.estop_engaged = engaged;
        let mut effects = vec![Effect::SendRobotEstop(robot_id.clone(), engaged)];
        if engaged {
            // As the fleet e-stop does: a teleop command must not resume on release.
            self.stop_teleop(robot_id, now_ms, &mut effects);
            self.end_goal(
                robot_id,
                GoalState::Aborted,
                Some("robot e-stop".into()),
                now_ms,
                &mut effects,
            );
            self.pause_missions(Some(robot_id), PAUSE_ESTOP, now_ms, &mut effects);
        }
        Ok((engaged, effects))
    }

    /// Robot `robot_id`'s status newly names a hardware `fault`: its teleop command ends,
    /// its active goal is aborted (reason `hardware fault: …`) and its running mission
    /// paused (reason `hardware_fault`), as for its own e-stop, so that nothing drives it by
    /// itself when the hardware recovers; new commands are refused while the fault lasts
    /// ([`Fleet::robot_refusal`]).
    pub(super) fn on_hardware_fault(
        &mut self,
        robot_id: &RobotId,
        fault: &str,
        now_ms: u64,
        effects: &mut Vec<Effect>,
    ) {
        self.stop_teleop(robot_id, now_ms, effects);
        let reason = format!("hardware fault: {fault}");
        self.end_goal(robot_id, GoalState::Aborted, Some(reason), now_ms, effects);
        self.pause_missions(Some(robot_id), super::PAUSE_HARDWARE, now_ms, effects);
    }

    /// The robots whose own e-stop the coordinator holds engaged, in id order.
    pub fn robot_estops(&self) -> Vec<RobotId> {
        self.robots
            .iter()
            .filter(|(_, entry)| entry.estop_engaged)
            .map(|(robot_id, _)| robot_id.clone())
            .collect()
    }

    /// Robots flagged now as published by two processes.
    pub fn duplicate_id_count(&self) -> u64 {
        self.robots.values().filter(|entry| entry.presence.incarnations.duplicate()).count() as u64
    }

    /// Why `robot_id` must not take a goal or a velocity now, if it must not: two processes
    /// under its id, its own e-stop held by the coordinator, an e-stop (fleet or robot
    /// scope) its latest status reports latched, or a hardware fault it reports.
    pub fn robot_refusal(&self, robot_id: &RobotId) -> Option<FleetError> {
        let entry = self.robots.get(robot_id)?;
        let estopped = |by| Some(FleetError::RobotEstopped { robot_id: robot_id.clone(), by });
        if entry.presence.incarnations.duplicate() {
            return Some(FleetError::DuplicateId(robot_id.clone()));
        }
        if entry.estop_engaged {
            return estopped("held by the coordinator: DELETE /api/robots/{id}/estop releases it");
        }
        let reported =
            entry.presence.status.as_ref().map(|status| status.estop).unwrap_or_default();
        if reported.robot {
            return estopped("the robot reports its own e-stop latched");
        }
        if reported.fleet {
            return estopped("the robot reports the fleet e-stop latched");
        }
        if let Some(fault) =
            entry.presence.status.as_ref().and_then(|status| status.hardware_fault.clone())
        {
            return Some(FleetError::HardwareFault { robot_id: robot_id.clone(), fault });
        }
        None
    }

    /// The entry of `robot_id` if it may take a goal or a velocity now: known, no fleet
    /// e-stop, not a recording played back, online or stale with a pose, and nothing
    /// [`Fleet::robot_refusal`] refuses. The one check goals and teleop make.
    pub(super) fn commandable(&self, robot_id: &RobotId) -> Result<&RobotEntry, FleetError> {
        let entry =
            self.robots.get(robot_id).ok_or_else(|| FleetError::UnknownRobot(robot_id.clone()))?;
        if self.estop_engaged {
            return Err(FleetError::Estopped);
        }
        refuse_replay(robot_id, entry)?;
        let unavailable = |reason| FleetError::Unavailable { robot_id: robot_id.clone(), reason };
        if entry.presence.state == RobotState::Offline {
            return Err(unavailable("it is offline"));
        }
        if entry.presence.pose.is_none() {
            return Err(unavailable("no pose yet"));
        }
        match self.robot_refusal(robot_id) {
            Some(refusal) => Err(refusal),
            None => Ok(entry),
        }
    }
}

/// Commands never go to a robot whose latest status says it is a recording played back.
pub(super) fn refuse_replay(robot_id: &RobotId, entry: &RobotEntry) -> Result<(), FleetError> {
    match &entry.presence.status {
        Some(status) if status.replay => Err(FleetError::Replay(robot_id.clone())),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use proto::{
        DriveGoal, EstopState, Frame, Pose, RobotConfig, RobotStatus, TeleopRequest, WatchdogState,
    };

    use super::*;
    use crate::fleet::FleetConfig;

    fn id(name: &str) -> RobotId {
        RobotId::new(name).expect("id")
    }

    fn pose(robot: &str, incarnation: u64) -> Pose {
        Pose {
            robot_id: id(robot),
            seq: 0,
            stamp_ms: 0,
            x_m: 1.0,
            y_m: 1.0,
            heading_rad: 0.0,
            vx_m_per_s: 0.0,
            vy_m_per_s: 0.0,
            omega_rad_per_s: 0.0,
            vx_robot_m_per_s: 0.0,
            vy_robot_m_per_s: 0.0,
            slip_residual_m: 0.0,
            incarnation,
        }
    }

    fn status(robot: &str, estop: EstopState) -> RobotStatus {
        RobotStatus {
            robot_id: id(robot),
            seq: 0,
            stamp_ms: 0,
            motor_powers: [0.0; 4],
            watchdog: WatchdogState::Idle,
            estop,
            slip_residual_m: 0.0,
            slip_detected: false,
            late_ticks: 0,
            rejected_goals: 0,
            applied_goals: 0,
            loops: 0,
            contacts: 0,
            last_reject_reason: None,
            config: RobotConfig::default(),
            incarnation: 7,
            coordinator_epoch: 0,
            stale_epoch_commands: 0,
            replay: false,
            hardware_fault: None,
            hardware: None,
        }
    }

    #[test]
    fn a_hardware_fault_refuses_goals_and_teleop_naming_it_until_it_clears() {
        let mut fleet = fleet_with_r0();
        let fault = "the motor controller on /dev/ttyACM0 has sent nothing valid for 100 ms";
        let faulted = RobotStatus {
            hardware_fault: Some(fault.into()),
            ..status("r0", EstopState::default())
        };
        fleet.on_status(faulted, 10);
        let refused = fleet.set_goal(&id("r0"), goal(), 20).expect_err("refused");
        assert!(
            matches!(&refused, FleetError::HardwareFault { robot_id, fault: f } if *robot_id == id("r0") && f == fault),
            "{refused:?}"
        );
        assert!(refused.to_string().contains("r0") && refused.to_string().contains(fault));
        assert!(matches!(
            fleet.teleop(&id("r0"), teleop(), 20),
            Err(FleetError::HardwareFault { .. })
        ));
        fleet.on_status(status("r0", EstopState::default()), 30);
        fleet.set_goal(&id("r0"), goal(), 40).expect("the fault cleared");
    }

    /// A fleet with robot `r0` online at (1, 1).
    fn fleet_with_r0() -> Fleet {
        let field = std::sync::Arc::new(site::Site::vex_field());
        let mut fleet = Fleet::new(FleetConfig::new(field, "coord-test".into()));
        fleet.on_alive(id("r0"), true, 0);
        fleet.on_pose(pose("r0", 7), 0);
        fleet
    }

    fn goal() -> DriveGoal {
        DriveGoal {
            x_m: 2.0,
            y_m: 1.0,
            heading_rad: 0.0,
            tolerance_m: None,
            tolerance_rad: None,
            timeout_s: None,
        }
    }

    fn teleop() -> TeleopRequest {
        TeleopRequest {
            frame: Frame::Robot,
            vx_m_per_s: 0.1,
            vy_m_per_s: 0.0,
            omega_rad_per_s: 0.0,
            ttl_ms: 100,
        }
    }

    #[test]
    fn a_robot_estop_aborts_the_goal_refuses_commands_until_released() {
        let mut fleet = fleet_with_r0();
        let (accepted, _) = fleet.set_goal(&id("r0"), goal(), 10).expect("accepted");
        let (engaged, effects) = fleet.set_robot_estop(&id("r0"), true, 20).expect("known");
        assert!(engaged);
        assert_eq!(effects.first(), Some(&Effect::SendRobotEstop(id("r0"), true)));
        let goal_status = fleet.goal(&id("r0")).expect("kept");
        assert_eq!(
            (goal_status.goal_id, goal_status.state),
            (accepted.goal_id, GoalState::Aborted)
        );
        assert!(
            effects.iter().any(|e| matches!(e, Effect::SendVelocity(_, v) if v.vx_m_per_s == 0.0)),
            "the aborted goal sends one stop"
        );
        assert_eq!(fleet.robot_estops(), vec![id("r0")]);
        assert_eq!(fleet.aborts_by_reason(), vec![("robot e-stop".to_owned(), 1)]);
        assert!(fleet.robot(&id("r0")).expect("view").estop_engaged);
        assert!(matches!(
            fleet.set_goal(&id("r0"), goal(), 30),
            Err(FleetError::RobotEstopped { .. })
        ));
        assert!(matches!(
            fleet.teleop(&id("r0"), teleop(), 30),
            Err(FleetError::RobotEstopped { .. })
        ));
        let (engaged, effects) = fleet.set_robot_estop(&id("r0"), false, 40).expect("known");
        assert!(!engaged);
        assert_eq!(effects, vec![Effect::SendRobotEstop(id("r0"), false)]);
        assert!(fleet.robot_estops().is_empty());
        assert!(fleet.set_goal(&id("r0"), goal(), 50).is_ok());
        assert!(matches!(
            fleet.set_robot_estop(&id("ghost"), true, 60),
            Err(FleetError::UnknownRobot(_))
        ));
    }

    #[test]
    fn a_robot_estop_ends_teleop_so_that_it_never_resumes_on_release() {
        let mut fleet = fleet_with_r0();
        let long = TeleopRequest { ttl_ms: 5_000, ..teleop() };
        fleet.teleop(&id("r0"), long, 10).expect("teleop");
        let (_, effects) = fleet.set_robot_estop(&id("r0"), true, 20).expect("known");
        let stop = |effects: &[Effect]| {
            effects.iter().any(|e| matches!(e, Effect::SendVelocity(_, v) if v.vx_m_per_s == 0.0))
        };
        assert!(stop(&effects), "the teleop gets one stop: {effects:?}");
        let moving = |effects: &[Effect]| {
            effects.iter().any(|e| {
                matches!(e, Effect::SendVelocity(_, v)
                    if v.vx_m_per_s != 0.0 || v.vy_m_per_s != 0.0 || v.omega_rad_per_s != 0.0)
            })
        };
        let held = fleet.tick(45, 0.025);
        assert!(!moving(&held), "nothing drives an e-stopped robot: {held:?}");
        fleet.set_robot_estop(&id("r0"), false, 60).expect("known");
        let released = fleet.tick(85, 0.025);
        assert!(!moving(&released), "the teleop from before the e-stop resumed: {released:?}");
    }

    #[test]
    fn a_robot_estop_pauses_the_mission_and_refuses_missions_and_pose_resets() {
        use proto::{MissionRequest, MissionState, PoseReset, Repeat, Waypoint};

        use crate::fleet::{MissionError, PAUSE_ESTOP};

        let mut fleet = fleet_with_r0();
        let request = MissionRequest {
            waypoints: vec![Waypoint::at(2.0, 1.0), Waypoint::at(2.0, 2.0)],
            repeat: Repeat::Count(1),
            priority: 0,
        };
        let (started, _) = fleet.start_mission(&id("r0"), request.clone(), 10).expect("started");
        let (_, effects) = fleet.set_robot_estop(&id("r0"), true, 20).expect("known");
        let paused = fleet.robot_mission(&id("r0")).expect("kept");
        assert_eq!(
            (paused.mission_id, paused.state, paused.reason.as_deref()),
            (started.mission_id, MissionState::Paused, Some(PAUSE_ESTOP))
        );
        assert!(
            effects.iter().any(|e| matches!(e, Effect::SendVelocity(_, v) if v.vx_m_per_s == 0.0)),
            "the paused mission sends one stop"
        );
        let refused = |result: Result<_, MissionError>| {
            matches!(result, Err(MissionError::Fleet(FleetError::RobotEstopped { .. })))
        };
        assert!(refused(fleet.resume_robot_mission(&id("r0"), 30).map(|_| ())));
        assert!(refused(fleet.start_mission(&id("r0"), request, 30).map(|_| ())));
        let reset = PoseReset { x_m: 1.0, y_m: 1.0, heading_rad: 0.0 };
        assert!(refused(fleet.reset_pose(&id("r0"), reset).map(|_| ())));
        fleet.set_robot_estop(&id("r0"), false, 40).expect("known");
        let (resumed, _) = fleet.resume_robot_mission(&id("r0"), 50).expect("resumed");
        assert_eq!(resumed.state, MissionState::Active);
    }

    #[test]
    fn an_estop_the_robot_reports_refuses_goals() {
        for estop in
            [EstopState { fleet: false, robot: true }, EstopState { fleet: true, robot: false }]
        {
            let mut fleet = fleet_with_r0();
            fleet.on_status(status("r0", estop), 5);
            let refused = fleet.set_goal(&id("r0"), goal(), 10);
            assert!(
                matches!(refused, Err(FleetError::RobotEstopped { .. })),
                "{estop:?}: {refused:?}"
            );
            fleet.on_status(status("r0", EstopState::default()), 20);
            assert!(fleet.set_goal(&id("r0"), goal(), 30).is_ok(), "{estop:?}: released");
        }
    }

    #[test]
    fn an_id_from_two_processes_is_flagged_counted_and_refused() {
        let mut fleet = fleet_with_r0();
        // Two processes: incarnations 7 and 9 interleave.
        for (at_ms, incarnation) in [(25, 9), (30, 7), (50, 9), (55, 7)] {
            fleet.on_pose(pose("r0", incarnation), at_ms);
        }
        assert!(fleet.robot(&id("r0")).expect("view").duplicate_id);
        assert_eq!(fleet.counters().duplicate_id_robots, 1);
        assert!(matches!(fleet.set_goal(&id("r0"), goal(), 60), Err(FleetError::DuplicateId(_))));
        assert!(matches!(fleet.teleop(&id("r0"), teleop(), 60), Err(FleetError::DuplicateId(_))));
        // One of them stops: the flag clears once the window has passed without it.
        let mut at_ms = 55;
        while at_ms < 55 + crate::incarnation::DUPLICATE_WINDOW_MS + 100 {
            at_ms += 25;
            fleet.on_pose(pose("r0", 9), at_ms);
        }
        assert!(!fleet.robot(&id("r0")).expect("view").duplicate_id);
        assert_eq!(fleet.counters().duplicate_id_robots, 0);
        assert!(fleet.set_goal(&id("r0"), goal(), at_ms).is_ok());
    }

    #[test]
    fn a_restarted_robot_is_not_a_duplicate() {
        let mut fleet = fleet_with_r0();
        fleet.on_pose(pose("r0", 7), 25);
        // The process restarts with a new incarnation and the old one is never heard again.
        for at_ms in [400, 425, 450] {
            fleet.on_pose(pose("r0", 11), at_ms);
        }
        assert!(!fleet.robot(&id("r0")).expect("view").duplicate_id);
        assert!(fleet.set_goal(&id("r0"), goal(), 460).is_ok());
    }
}
