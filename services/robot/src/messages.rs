//! The robot's outgoing wire messages, built from the loop's state: pure functions shared by
//! the zenoh shell ([`crate::run`]) and the network-free simulations, so both publish exactly
//! the same thing.

use drive::{OdometryStep, Pose2, Twist};
use proto::{ContactEvent, ContactWith, Pose, RobotConfig, RobotId, RobotStatus, Ticks};

use crate::core::{CoreConfig, RobotCore, TickOutput};
use crate::hardware::{Contact, GroundTruth};

/// The robot's odometry estimate of one loop as a `Pose` message.
pub fn odometry_pose(id: &RobotId, seq: u64, stamp_ms: u64, step: &OdometryStep) -> Pose {
    pose_message(
        id,
        seq,
        stamp_ms,
        step.pose,
        step.velocity_floor,
        step.velocity_robot,
        step.slip_residual_m,
    )
}

/// The ground truth as a `Pose` message (slip residual 0).
pub fn truth_pose(id: &RobotId, seq: u64, stamp_ms: u64, truth: &GroundTruth) -> Pose {
    pose_message(id, seq, stamp_ms, truth.pose, truth.velocity_floor, truth.velocity_robot, 0.0)
}

fn pose_message(
    id: &RobotId,
    seq: u64,
    stamp_ms: u64,
    pose: Pose2,
    velocity_floor: Twist,
    velocity_robot: Twist,
    slip_residual_m: f64,
) -> Pose {
    Pose {
        robot_id: id.clone(),
        seq,
        stamp_ms,
        x_m: pose.x_m,
        y_m: pose.y_m,
        heading_rad: pose.heading_rad,
        vx_m_per_s: velocity_floor.vx_m_per_s,
        vy_m_per_s: velocity_floor.vy_m_per_s,
        omega_rad_per_s: velocity_floor.omega_rad_per_s,
        vx_robot_m_per_s: velocity_robot.vx_m_per_s,
        vy_robot_m_per_s: velocity_robot.vy_m_per_s,
        slip_residual_m,
        incarnation: 0,
    }
}

/// One loop's encoder deltas as a `Ticks` message: `seq` is the loop number (the same as
/// the loop's pose), `dt_s` the interval the odometry integrated them over (the motor
/// controller's, stamped `device_time_us`, on a serial link).
pub fn ticks_message(id: &RobotId, seq: u64, stamp_ms: u64, out: &TickOutput) -> Ticks {
    let [d0, d1, d2, d3] = out.ticks;
    Ticks {
        robot_id: id.clone(),
        seq,
        stamp_ms,
        dt_s: out.sample_dt_s,
        d0,
        d1,
        d2,
        d3,
        device_time_us: out.device_time_us,
    }
}

/// The robot's status after its last tick. `contacts` is the count of contacts taken from
/// the hardware so far.
pub fn status_message(
    id: &RobotId,
    seq: u64,
    stamp_ms: u64,
    core: &RobotCore,
    config: &RobotConfig,
    contacts: u64,
) -> RobotStatus {
    let counters = core.counters();
    let step = core.last_step();
    RobotStatus {
        robot_id: id.clone(),
        seq,
        stamp_ms,
        motor_powers: core.powers(),
        watchdog: core.watchdog(),
        estop: core.estop(),
        slip_residual_m: step.slip_residual_m,
        slip_detected: step.slip_detected,
        late_ticks: counters.late_ticks,
        rejected_goals: counters.rejected_goals,
        applied_goals: counters.applied_goals,
        loops: counters.loops,
        contacts,
        last_reject_reason: core.last_reject_reason().map(truncate_reason),
        config: config.clone(),
        replay: false,
        incarnation: 0,
        coordinator_epoch: core.newest_epoch(),
        stale_epoch_commands: counters.stale_epoch_commands,
        hardware_fault: core.hardware_fault().map(|fault| truncate_reason(&fault.message)),
        hardware: None,
    }
}

/// `text` cut to [`proto::MAX_REASON_CHARS`] characters, as a status's reasons must be.
fn truncate_reason(text: &str) -> String {
    text.chars().take(proto::MAX_REASON_CHARS).collect()
}

/// One contact the hardware reported, as the robot's `contacts` event number `seq`;
/// `contacts_total` counts this one.
pub fn contact_event(
    id: &RobotId,
    seq: u64,
    stamp_ms: u64,
    contact: &Contact,
    contacts_total: u64,
) -> ContactEvent {
    // A contact names at most one of the two; a robot, should both be given.
    let (with, obstacle) = match (&contact.other_robot_id, &contact.obstacle) {
        (Some(_), _) => (ContactWith::Robot, None),
        (None, Some(name)) => (ContactWith::Obstacle, Some(truncate_reason(name))),
        (None, None) => (ContactWith::Wall, None),
    };
    ContactEvent {
        robot_id: id.clone(),
        seq,
        stamp_ms,
        with,
        other_robot_id: contact.other_robot_id.clone(),
        obstacle,
        x_m: contact.point_floor_m[0],
        y_m: contact.point_floor_m[1],
        relative_speed_m_per_s: contact.relative_speed_m_per_s.max(0.0),
        contacts_total,
    }
}

/// The configuration as the robot publishes it (in its status and on its `config`
/// queryable): `config` with the speed limits it runs with filled in, so that the fleet reads
/// the effective top speed and turn rate rather than "derived from the wheel model".
pub fn published_config(config: &RobotConfig, core: &CoreConfig) -> RobotConfig {
    RobotConfig {
        max_speed_m_per_s: Some(core.max_speed_m_per_s),
        max_omega_rad_per_s: Some(core.max_omega_rad_per_s),
        ..config.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_published_config_names_the_limits_in_force() {
        let config = RobotConfig::default();
        let drive = crate::drive_config(&config).expect("valid");
        let core = CoreConfig::from_robot_config(&config, drive);
        let published = published_config(&config, &core);
        assert_eq!(published.max_speed_m_per_s, Some(drive.max_translation_m_per_s()));
        assert_eq!(published.max_omega_rad_per_s, Some(drive.max_rotation_rad_per_s()));
        assert_eq!(published.footprint_radius_m, config.footprint_radius_m);
        let capped = RobotConfig { max_speed_m_per_s: Some(0.3), ..config };
        let core = CoreConfig::from_robot_config(&capped, drive);
        assert_eq!(published_config(&capped, &core).max_speed_m_per_s, Some(0.3));
    }

    #[test]
    fn contact_events_say_what_was_touched() {
        let id = RobotId::new("r0").expect("id");
        let wall = Contact {
            other_robot_id: None,
            obstacle: None,
            point_floor_m: [0.0, 1.0],
            relative_speed_m_per_s: 0.2,
        };
        let event = contact_event(&id, 1, 5, &wall, 1);
        assert_eq!(event.with, ContactWith::Wall);
        assert_eq!(proto::Validate::validate(&event), Ok(()));
        let robot =
            Contact { other_robot_id: Some(RobotId::new("r1").expect("id")), ..wall.clone() };
        let event = contact_event(&id, 2, 6, &robot, 2);
        assert_eq!(event.with, ContactWith::Robot);
        assert_eq!(event.obstacle, None);
        assert_eq!(proto::Validate::validate(&event), Ok(()));
        let shelf = Contact { obstacle: Some("shelf-A1".into()), ..wall };
        let event = contact_event(&id, 3, 7, &shelf, 3);
        assert_eq!(event.with, ContactWith::Obstacle);
        assert_eq!(event.obstacle.as_deref(), Some("shelf-A1"));
        assert_eq!(event.other_robot_id, None);
        assert_eq!(proto::Validate::validate(&event), Ok(()));
        let json = proto::encode(&event).expect("encode");
        let back: ContactEvent = proto::decode(&json).expect("decode");
        assert_eq!(back, event);
    }
}
