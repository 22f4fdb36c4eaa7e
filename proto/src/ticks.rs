//! [`Ticks`]: one control loop's raw encoder deltas, for recording and offline odometry.
//!
//! Published by a robot on `fleet/v1/robots/{id}/ticks` once per loop, only when its service
//! runs with ticks publishing on (`fleet robot --publish-ticks`; off by default). A recorder
//! keeps them, so that `fleet replay --mcap` can re-run the odometry of a real run with other
//! parameters (K, the wheel scale) and calibrate them, as the seed does by hand from logs.
//!
//! `seq` is the loop number, the same as the [`crate::Pose`] published in the same loop: the
//! pose with `seq = n` is the odometry after the deltas with `seq = 1 ..= n`, integrated
//! from the robot's start pose. `dt_s` is the loop time the deltas cover, exactly as the
//! robot's odometry used it (it scales the reported velocities only).

use serde::{Deserialize, Serialize};

use crate::decode::{Validate, check_range};
use crate::error::ProtoError;
use crate::robot_id::RobotId;

/// Largest `dt_s` of a [`Ticks`] message, in s: a loop stalled for longer is still reported,
/// but a larger value is a corrupt message.
pub const MAX_TICKS_DT_S: f64 = 3600.0;

/// The encoder deltas one control loop read, wheel order as in the crate conventions
/// (0 front-right, 1 front-left, 2 back-left, 3 back-right), positive along each wheel's
/// drive direction.
///
/// Valid (see [`Validate`]) when `dt_s` is finite and in `[0, 3600]`.
///
/// Example ([`Ticks::EXAMPLE_JSON`]), driving forward:
#[doc = concat!("```json\n", wire_example!("ticks.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ticks {
    /// The robot reporting.
    pub robot_id: RobotId,
    /// Loop number, +1 per loop: the `seq` of the pose published in the same loop.
    pub seq: u64,
    /// Sender's wall clock when the loop ended, in ms since the Unix epoch.
    pub stamp_ms: u64,
    /// Loop time the deltas cover, in s (the loop's measured period).
    pub dt_s: f64,
    /// Ticks of wheel 0 (front-right) counted during the loop.
    pub d0: i32,
    /// Ticks of wheel 1 (front-left).
    pub d1: i32,
    /// Ticks of wheel 2 (back-left).
    pub d2: i32,
    /// Ticks of wheel 3 (back-right).
    pub d3: i32,
    /// The motor controller's clock at the sample the deltas end at, µs (wrapping), for a
    /// robot on a serial link; `dt_s` is then that controller's interval. `None` for a
    /// simulated robot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device_time_us: Option<u32>,
}

impl Ticks {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("ticks.json");

    /// The four deltas in wheel order.
    pub fn deltas(&self) -> [i32; 4] {
        [self.d0, self.d1, self.d2, self.d3]
    }
}

impl Validate for Ticks {
    fn validate(&self) -> Result<(), ProtoError> {
        check_range("dt_s", self.dt_s, 0.0, MAX_TICKS_DT_S)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn example_parses_and_round_trips() -> Result<(), ProtoError> {
        let ticks: Ticks = decode(Ticks::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(ticks.robot_id.as_str(), "r1");
        assert_eq!(ticks.seq, 1200);
        assert_eq!(ticks.dt_s, 0.02502);
        assert_eq!(ticks.deltas(), [12, -11, -12, 13]);
        let again: Ticks = decode(&encode(&ticks)?)?;
        assert_eq!(again, ticks);
        Ok(())
    }

    #[test]
    fn rejects_bad_periods_and_counts() -> Result<(), ProtoError> {
        let ticks: Ticks = decode(Ticks::EXAMPLE_JSON.as_bytes())?;
        let negative = Ticks { dt_s: -0.01, ..ticks.clone() };
        assert_eq!(negative.validate().map_err(|e| e.kind()), Err("out_of_range"));
        let nan = Ticks { dt_s: f64::NAN, ..ticks };
        assert_eq!(nan.validate(), Err(ProtoError::NonFinite { field: "dt_s" }));
        let overflow = Ticks::EXAMPLE_JSON.replace("\"d0\": 12", "\"d0\": 2147483648");
        assert_eq!(decode::<Ticks>(overflow.as_bytes()).map_err(|e| e.kind()), Err("json"));
        Ok(())
    }
}
