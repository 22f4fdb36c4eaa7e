//! [`ContactEvent`]: a robot's footprint touched another robot's, the site's wall, or one of
//! the site's static obstacles.
//!
//! Published by the robot on `fleet/v1/robots/{id}/contacts` when its hardware reports a new
//! contact (the simulator's shared world does; so could bumpers). A contact between two
//! robots is reported by both, each on its own key. The same count is in the robot's status
//! ([`crate::RobotStatus::contacts`]) and in the coordinator's `/metrics`.

use serde::{Deserialize, Serialize};

use crate::decode::{Validate, check_finite, check_range};
use crate::error::ProtoError;
use crate::robot_id::RobotId;

/// What a robot's footprint touched. Serialized lowercase.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ContactWith {
    /// Another robot's footprint ([`ContactEvent::other_robot_id`] names it).
    Robot,
    /// The site's perimeter wall.
    Wall,
    /// One of the site's static obstacles ([`ContactEvent::obstacle`] names it).
    Obstacle,
}

/// One new contact: where it happened and how fast the bodies closed.
///
/// Valid (see [`Validate`]) when the position is finite, `relative_speed_m_per_s` is finite
/// and `>= 0`, `other_robot_id` is present exactly when `with` is `robot`, and `obstacle`
/// exactly when `with` is `obstacle`.
///
/// Example ([`ContactEvent::EXAMPLE_JSON`]):
#[doc = concat!("```json\n", wire_example!("contact_event.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContactEvent {
    /// The robot reporting the contact.
    pub robot_id: RobotId,
    /// Sequence number, +1 per contact event of this robot.
    pub seq: u64,
    /// Sender's wall clock when the contact began, in ms since the Unix epoch.
    pub stamp_ms: u64,
    /// What the footprint touched.
    pub with: ContactWith,
    /// The other robot, for a robot-robot contact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub other_robot_id: Option<RobotId>,
    /// The obstacle's name in the site, for a contact with an obstacle (an occupancy grid's
    /// cells are named `grid`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle: Option<String>,
    /// Contact point along the floor frame's X axis, in m.
    pub x_m: f64,
    /// Contact point along the floor frame's Y axis, in m.
    pub y_m: f64,
    /// Closing speed of the two bodies along the contact normal when they met, in m/s (>= 0).
    pub relative_speed_m_per_s: f64,
    /// This robot's contacts since it started, this one included.
    pub contacts_total: u64,
}

impl ContactWith {
    /// Its name on the wire (`robot`, `wall`, `obstacle`).
    pub fn name(self) -> &'static str {
        match self {
            ContactWith::Robot => "robot",
            ContactWith::Wall => "wall",
            ContactWith::Obstacle => "obstacle",
        }
    }
}

impl ContactEvent {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("contact_event.json");
}

impl Validate for ContactEvent {
    fn validate(&self) -> Result<(), ProtoError> {
        check_finite("x_m", self.x_m)?;
        check_finite("y_m", self.y_m)?;
        check_range("relative_speed_m_per_s", self.relative_speed_m_per_s, 0.0, f64::MAX)?;
        let named = |present: bool, field: &str, wanted: bool| match (present, wanted) {
            (true, false) => Err(ProtoError::Json {
                message: format!(
                    "`{field}` must be absent when `with` is \"{}\"",
                    self.with.name()
                ),
            }),
            (false, true) => Err(ProtoError::Json {
                message: format!("`{field}` is required when `with` is \"{}\"", self.with.name()),
            }),
            _ => Ok(()),
        };
        named(self.other_robot_id.is_some(), "other_robot_id", self.with == ContactWith::Robot)?;
        named(self.obstacle.is_some(), "obstacle", self.with == ContactWith::Obstacle)?;
        if let Some(name) = &self.obstacle {
            crate::decode::check_reason("obstacle", Some(name))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn example_parses_and_round_trips() -> Result<(), ProtoError> {
        let event: ContactEvent = decode(ContactEvent::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(event.with, ContactWith::Robot);
        assert_eq!(event.other_robot_id.as_ref().map(RobotId::as_str), Some("r1"));
        assert_eq!(event.contacts_total, 3);
        let again: ContactEvent = decode(&encode(&event)?)?;
        assert_eq!(again, event);
        Ok(())
    }

    #[test]
    fn rejects_inconsistent_or_bad_events() -> Result<(), ProtoError> {
        let event: ContactEvent = decode(ContactEvent::EXAMPLE_JSON.as_bytes())?;
        let wall_with_robot = ContactEvent { with: ContactWith::Wall, ..event.clone() };
        assert_eq!(wall_with_robot.validate().map_err(|e| e.kind()), Err("json"));
        let robot_without_id = ContactEvent { other_robot_id: None, ..event.clone() };
        assert_eq!(robot_without_id.validate().map_err(|e| e.kind()), Err("json"));
        let wall = ContactEvent { with: ContactWith::Wall, other_robot_id: None, ..event.clone() };
        assert_eq!(wall.validate(), Ok(()));
        let shelf = ContactEvent {
            with: ContactWith::Obstacle,
            obstacle: Some("shelf-A1".into()),
            ..wall.clone()
        };
        assert_eq!(shelf.validate(), Ok(()));
        let json = String::from_utf8(encode(&shelf)?)
            .map_err(|e| ProtoError::Json { message: e.to_string() })?;
        assert!(json.contains(r#""with":"obstacle","obstacle":"shelf-A1""#), "{json}");
        assert_eq!(decode::<ContactEvent>(json.as_bytes())?, shelf);
        let unnamed = ContactEvent { obstacle: None, ..shelf.clone() };
        assert_eq!(unnamed.validate().map_err(|e| e.kind()), Err("json"));
        let wall_with_obstacle = ContactEvent { with: ContactWith::Wall, ..shelf.clone() };
        assert_eq!(wall_with_obstacle.validate().map_err(|e| e.kind()), Err("json"));
        let both = ContactEvent { other_robot_id: event.other_robot_id.clone(), ..shelf };
        assert_eq!(both.validate().map_err(|e| e.kind()), Err("json"));
        let negative = ContactEvent { relative_speed_m_per_s: -0.1, ..event.clone() };
        assert_eq!(negative.validate().map_err(|e| e.kind()), Err("out_of_range"));
        let nan = ContactEvent { x_m: f64::NAN, ..event };
        assert_eq!(nan.validate(), Err(ProtoError::NonFinite { field: "x_m" }));
        Ok(())
    }
}
