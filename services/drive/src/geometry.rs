//! Wheel geometry, frame rotations and the small value types shared by the crate.
//!
//! Wheels are numbered counter-clockwise from front-right (ARCHITECTURE.md, "Conventions" →
//! "Wheels").
//! Wheel `i` sits at `R_m · c_i` in the robot frame and drives along the unit vector `e_i`,
//! the counter-clockwise tangent at its corner.

use nalgebra::{Rotation2, Vector2};
use std::f64::consts::FRAC_1_SQRT_2;

/// Per-loop encoder tick deltas of wheels 0–3.
pub type WheelTicks = [i32; 4];
/// Wheel surface distances of wheels 0–3, metres.
pub type WheelDistances = [f64; 4];
/// Motor powers of wheels 0–3, in `−max_power ..= max_power`.
pub type WheelPowers = [f64; 4];

/// Drive direction `e_i` of each wheel in the robot frame (unit vectors).
pub const WHEEL_DRIVE_DIRECTIONS: [[f64; 2]; 4] = [
    [-FRAC_1_SQRT_2, FRAC_1_SQRT_2],
    [-FRAC_1_SQRT_2, -FRAC_1_SQRT_2],
    [FRAC_1_SQRT_2, -FRAC_1_SQRT_2],
    [FRAC_1_SQRT_2, FRAC_1_SQRT_2],
];

/// Unit direction from the chassis centre to each wheel's contact point, robot frame.
pub const WHEEL_CORNER_DIRECTIONS: [[f64; 2]; 4] = [
    [FRAC_1_SQRT_2, FRAC_1_SQRT_2],
    [-FRAC_1_SQRT_2, FRAC_1_SQRT_2],
    [-FRAC_1_SQRT_2, -FRAC_1_SQRT_2],
    [FRAC_1_SQRT_2, -FRAC_1_SQRT_2],
];

/// Rotation from each wheel frame RW_i into the robot frame, `φ_i` in degrees
/// (formulas 8–11 of the seed).
pub const WHEEL_FRAME_ROTATION_DEG: [f64; 4] = [-45.0, 45.0, 135.0, -135.0];

/// Drive direction `e_i` of wheel `wheel_idx` as a vector.
pub fn drive_direction(wheel_idx: usize) -> Vector2<f64> {
    let [x, y] = WHEEL_DRIVE_DIRECTIONS[wheel_idx % 4];
    Vector2::new(x, y)
}

/// `floor_from_robot(θ)`: maps robot-frame vectors into the floor frame (the seed's T_RF).
pub fn floor_from_robot(heading_rad: f64) -> Rotation2<f64> {
    Rotation2::new(heading_rad)
}

/// `robot_from_floor(θ)`: maps floor-frame vectors into the robot frame (the seed's T_FR).
pub fn robot_from_floor(heading_rad: f64) -> Rotation2<f64> {
    Rotation2::new(-heading_rad)
}

/// A pose of the robot frame in the floor frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    /// Position along the floor's X axis, metres.
    pub x_m: f64,
    /// Position along the floor's Y axis, metres.
    pub y_m: f64,
    /// Heading θ, radians, counter-clockwise from F to R. Not wrapped: it accumulates turns.
    pub heading_rad: f64,
}

impl Pose2 {
    /// A pose from its parts.
    pub fn new(x_m: f64, y_m: f64, heading_rad: f64) -> Self {
        Self { x_m, y_m, heading_rad }
    }
    /// The position as a floor-frame vector.
    pub fn position_m(&self) -> Vector2<f64> {
        Vector2::new(self.x_m, self.y_m)
    }
}

/// A body twist: translation and rotation rates. The frame is the caller's to state;
/// [`crate::Mixer`] takes robot-frame twists.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    /// Velocity along X, m/s.
    pub vx_m_per_s: f64,
    /// Velocity along Y, m/s.
    pub vy_m_per_s: f64,
    /// Rotation rate, rad/s, counter-clockwise positive.
    pub omega_rad_per_s: f64,
}

impl Twist {
    /// A twist from its parts.
    pub fn new(vx_m_per_s: f64, vy_m_per_s: f64, omega_rad_per_s: f64) -> Self {
        Self { vx_m_per_s, vy_m_per_s, omega_rad_per_s }
    }
    /// The translation part as a vector.
    pub fn linear_m_per_s(&self) -> Vector2<f64> {
        Vector2::new(self.vx_m_per_s, self.vy_m_per_s)
    }
    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.vx_m_per_s.is_finite()
            && self.vy_m_per_s.is_finite()
            && self.omega_rad_per_s.is_finite()
    }
}

/// The ideal wheel surface distances for a robot-frame body motion `(dx_r, dy_r, dθ)` over one
/// loop: `s_i = R_m · dθ + e_i · (dx_r, dy_r)`. This is the inverse of the odometry's body
/// delta for rigid rolling (used by the simulator's tests and the calibration checks).
pub fn wheel_distances_for_body_motion(
    dx_robot_m: f64,
    dy_robot_m: f64,
    dheading_rad: f64,
    center_to_wheel_m: f64,
) -> WheelDistances {
    let translation = Vector2::new(dx_robot_m, dy_robot_m);
    std::array::from_fn(|i| center_to_wheel_m * dheading_rad + drive_direction(i).dot(&translation))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drive_directions_are_ccw_tangents() {
        for (i, [cx, cy]) in WHEEL_CORNER_DIRECTIONS.iter().copied().enumerate() {
            // CCW tangent of corner c is (−c_y, c_x).
            let tangent = Vector2::new(-cy, cx);
            assert!((drive_direction(i) - tangent).norm() < 1e-15, "wheel {i}");
            // Opposite wheels drive in opposite directions.
            assert!((drive_direction(i) + drive_direction(i + 2)).norm() < 1e-15);
        }
    }

    #[test]
    fn frame_rotations_are_inverse() {
        let v = Vector2::new(0.3, -1.2);
        let back = robot_from_floor(0.7) * (floor_from_robot(0.7) * v);
        assert!((back - v).norm() < 1e-15);
        // θ = 90°: the robot's +Y (front) points along the floor's −X.
        let front_in_floor = floor_from_robot(std::f64::consts::FRAC_PI_2) * Vector2::new(0.0, 1.0);
        assert!((front_in_floor - Vector2::new(-1.0, 0.0)).norm() < 1e-15);
    }
}
