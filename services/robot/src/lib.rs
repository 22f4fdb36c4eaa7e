//! # robot: the per-robot service
//!
//! - [`core`]: the loop's pure state machine ([`RobotCore`]): odometry, goal acceptance,
//!   watchdog, e-stop latch, mix → desaturate → slew. No I/O, no clock.
//! - [`hardware`]: the [`Hardware`] trait, the boundary to motors and encoders.
//! - [`config`]: wire configuration → drive configuration.
//! - [`messages`]: the wire messages the robot publishes, built from the loop's state.
//! - [`service`]: the zenoh shell, [`run`]`(config, session, hardware, shutdown)`.
//! - [`pacer`]: what wakes the loop each period ([`Pacing`]).
//! - [`serial`]: a motor controller on a serial port ([`SerialHardware`], the `xdrive-link`
//!   protocol), with its own I/O threads.

pub mod config;
pub mod core;
pub mod hardware;
pub mod messages;
pub mod pacer;
#[cfg(target_os = "linux")]
pub mod serial;
pub mod service;

pub use config::{RobotConfigError, drive_config, drive_params, load_toml};
pub use core::{CoreConfig, EstopScope, GoalRejection, RobotCore, TickOutput};
pub use hardware::{
    Contact, EncoderReading, FaultKind, GroundTruth, Hardware, HardwareFault, tick_with,
};
pub use pacer::Pacing;
#[cfg(target_os = "linux")]
pub use serial::{SerialConfig, SerialError, SerialHardware};
pub use service::{
    IdCheck, RobotServiceConfig, RunReport, ServiceError, id_in_use, ids_in_use, run, wall_clock_ms,
};
