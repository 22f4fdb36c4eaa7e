//! # drive: the pure X-drive math
//!
//! Odometry, mixing, desaturation, slew limiting, calibration and the point-to-point
//! P-controller for a robot with four omni wheels at 45° in the corners ("X-drive"),
//! following the frames, wheel order, signs and equations fixed in ARCHITECTURE.md,
//! "Conventions".
//!
//! **Invariant:** this crate does no I/O, reads no clock and knows nothing of zenoh,
//! tokio or serde. Every function that depends on time takes `dt_s` as an argument.
//! The robot service, the simulator and the coordinator all call into it.
//!
//! # Layout
//! - [`config`]: [`DriveConfig`], the validated robot geometry and limits.
//! - [`geometry`]: wheel order, drive directions and frame rotations.
//! - [`odometry`]: per-loop encoder deltas to pose, with the `seed` and `exact` integrators.
//! - [`slip`]: the slip residual detector.
//! - [`mixer`]: body twist to motor powers, desaturation, field-centric conversion.
//! - [`slew`]: the per-second slew-rate limiter.
//! - [`lag`]: motor lag feedforward, so the wheels follow the slew-limited ramp.
//! - [`controller`]: the point-to-point P-controller and its goal status.
//! - [`envelope`]: which body velocities the four wheels can do together (for planners).
//! - [`calibration`]: `K` and wheel scale from logged runs.
//!
//! Conventions (ARCHITECTURE.md, "Conventions"): floor frame F, robot frame R with +Y to the
//! front, heading θ counter-clockwise from F to R, wheels numbered counter-clockwise from
//! front-right, positive wheel distance moves the contact point along `e_i`.

pub mod angle;
pub mod calibration;
pub mod config;
pub mod controller;
pub mod envelope;
pub mod geometry;
pub mod lag;
pub mod mixer;
pub mod odometry;
pub mod reference;
pub mod slew;
pub mod slip;

pub use angle::wrap_angle_rad;
pub use config::{ConfigError, DriveConfig, DriveParams};
pub use controller::{
    AbortReason, ControllerConfig, ControllerOutput, GoalPhase, GoalPose, GoalTracker, Observation,
    p_control,
};
pub use geometry::{Pose2, Twist, WheelDistances, WheelPowers, WheelTicks};
pub use lag::LagFeedforward;
pub use mixer::{Mixer, VelocityFrame};
pub use odometry::{BodyDelta, Integrator, Odometry, OdometryStep};
pub use slew::SlewLimiter;
pub use slip::{SlipDetector, SlipDetectorConfig};
