//! # robot: the per-robot service
//!
//! placeholder while the loop is written.

pub mod config;
pub mod hardware;

pub use config::{RobotConfigError, drive_config, drive_params, load_toml};
pub use hardware::Hardware;
