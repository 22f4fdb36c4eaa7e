//! [`HardwareStatus`]: the link between a robot service and its motor controller, as the
//! robot reports it in its status ([`crate::RobotStatus::hardware`]).
//!
//! Simulated robots report none. A robot on a serial link (`fleet robot --hardware
//! serial:PATH`, the `xdrive-link` protocol of `docs/serial-link.md`) reports the port, the
//! controller's firmware, whether the link is up, and what the controller says of itself.

use serde::{Deserialize, Serialize};

/// A robot's motor-controller link.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct HardwareStatus {
    /// How the hardware is reached: `"serial"`.
    pub kind: String,
    /// The port, e.g. `/dev/ttyACM0`.
    pub port: String,
    /// The controller's firmware, from its hello; `None` before the first handshake.
    #[serde(default)]
    pub firmware: Option<String>,
    /// The link is up: handshake done, and the controller heard within its 100 ms watchdog
    /// (its e-stop input or a fault code may still hold the motors).
    pub connected: bool,
    /// The kind of the fault that holds the motors, if any: `device_silent`, `link_down`,
    /// `handshake`, `estop_input` or `device_fault` (the robot's `hardware_fault` says it in
    /// words).
    #[serde(default)]
    pub fault_kind: Option<String>,
    /// What the controller says it can report: `supply_voltage`, `estop_input`,
    /// `fault_codes`.
    #[serde(default)]
    pub capabilities: Vec<String>,
    /// The controller's e-stop input is active (it holds its motors at zero).
    #[serde(default)]
    pub estop_input: bool,
    /// The controller's fault code, 0 when none (`docs/serial-link.md`, "Fault codes").
    #[serde(default)]
    pub fault_code: u16,
    /// The controller's supply voltage, V, where it measures it (`supply_voltage` among its
    /// capabilities).
    #[serde(default)]
    pub supply_v: Option<f64>,
    /// Times the controller's own watchdog stopped the motors (it reports each when the host
    /// returns), since the robot service started.
    #[serde(default)]
    pub device_watchdog_trips: u64,
    /// Valid frames received from the controller.
    #[serde(default)]
    pub frames_received: u64,
    /// Frames dropped for failing their check (corrupt, truncated, garbage).
    #[serde(default)]
    pub frames_corrupt: u64,
    /// Handshakes completed after the first (the controller was reset, re-plugged, or the
    /// line came back).
    #[serde(default)]
    pub reconnects: u64,
}
