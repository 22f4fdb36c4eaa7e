//! Mixing: a body twist to four motor powers (formulas 23–26), desaturation and
//! field-centric conversion.
//!
//! Physical form: wheel surface speed `w_i = R_m·ω + e_i · v_R`, power `p_i = u · w_i / w_max`.
//! Seed form, in power units: `p_i = ω + e_i · v` ([`mix_seed`]).
//! Desaturation scales all four powers together, so the direction of travel and the ratio of
//! rotation to translation survive; clamping each wheel alone would bend the path.

use nalgebra::Vector2;

use crate::config::DriveConfig;
use crate::geometry::{
    Twist, WHEEL_DRIVE_DIRECTIONS, WheelPowers, drive_direction, robot_from_floor,
};

/// The frame a velocity command is expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VelocityFrame {
    /// Robot frame R: +Y is the robot's front.
    Robot,
    /// Floor frame F ("field-centric"): converted with the current heading before mixing.
    Floor,
}

/// The seed's mixer in power units: `p_i = ω + e_i · v`. Not desaturated.
pub fn mix_seed(omega_power: f64, v_power: [f64; 2]) -> WheelPowers {
    let v = Vector2::new(v_power[0], v_power[1]);
    std::array::from_fn(|i| omega_power + drive_direction(i).dot(&v))
}

/// Desaturation by proportional scaling: if `h = max |p_i| > max_power`, every power is scaled
/// by `max_power / h`. Any non-finite power makes the whole set zero: a bad number never
/// reaches a motor.
pub fn desaturate(powers: WheelPowers, max_power: f64) -> WheelPowers {
    if powers.iter().any(|p| !p.is_finite()) || !max_power.is_finite() {
        return [0.0; 4];
    }
    let largest = powers.iter().fold(0.0_f64, |acc, p| acc.max(p.abs()));
    if largest > max_power {
        let scale = max_power / largest;
        powers.map(|p| p * scale)
    } else {
        powers
    }
}

/// Field-centric conversion: a floor-frame twist to the robot frame at `heading_rad`
/// (`v_R = robot_from_floor(θ) · v_F`; ω is the same in both frames).
pub fn robot_twist_from_floor(twist_floor: Twist, heading_rad: f64) -> Twist {
    let v_robot = robot_from_floor(heading_rad) * twist_floor.linear_m_per_s();
    Twist::new(v_robot.x, v_robot.y, twist_floor.omega_rad_per_s)
}

/// Physical mixer for one robot's geometry.
#[derive(Debug, Clone, Copy)]
pub struct Mixer {
    center_to_wheel_m: f64,
    max_power: f64,
    power_per_m_per_s: f64,
}

impl Mixer {
    /// A mixer for `config`.
    pub fn new(config: &DriveConfig) -> Self {
        Self {
            center_to_wheel_m: config.center_to_wheel_m(),
            max_power: config.max_power(),
            power_per_m_per_s: config.max_power() / config.wheel_free_speed_m_per_s(),
        }
    }

    /// Wheel surface speeds for a robot-frame twist: `w_i = R_m·ω + e_i · v`.
    pub fn wheel_speeds_m_per_s(&self, twist_robot: Twist) -> [f64; 4] {
        let v = twist_robot.linear_m_per_s();
        std::array::from_fn(|i| {
            self.center_to_wheel_m * twist_robot.omega_rad_per_s + drive_direction(i).dot(&v)
        })
    }

    /// Powers for a robot-frame twist before desaturation (may exceed `max_power`).
    pub fn powers_for_twist(&self, twist_robot: Twist) -> WheelPowers {
        self.wheel_speeds_m_per_s(twist_robot).map(|w| w * self.power_per_m_per_s)
    }

    /// Powers for a robot-frame twist, desaturated.
    pub fn mix(&self, twist_robot: Twist) -> WheelPowers {
        desaturate(self.powers_for_twist(twist_robot), self.max_power)
    }

    /// Powers for a twist in `frame`, desaturated; `heading_rad` converts floor-frame twists.
    pub fn mix_in_frame(
        &self,
        twist: Twist,
        frame: VelocityFrame,
        heading_rad: f64,
    ) -> WheelPowers {
        let twist_robot = match frame {
            VelocityFrame::Robot => twist,
            VelocityFrame::Floor => robot_twist_from_floor(twist, heading_rad),
        };
        self.mix(twist_robot)
    }

    /// The least-squares body twist for four wheel surface speeds (the mixer's inverse:
    /// `v = ½ Σ e_i w_i`, `ω = Σ w_i / (4 R_m)`).
    pub fn twist_for_wheel_speeds(&self, wheel_speeds_m_per_s: [f64; 4]) -> Twist {
        let mut v = Vector2::zeros();
        for (i, w) in wheel_speeds_m_per_s.iter().enumerate() {
            let [ex, ey] = WHEEL_DRIVE_DIRECTIONS[i];
            v += Vector2::new(ex, ey) * *w;
        }
        let omega = wheel_speeds_m_per_s.iter().sum::<f64>() / (4.0 * self.center_to_wheel_m);
        Twist::new(v.x / 2.0, v.y / 2.0, omega)
    }

    /// Wheel surface speeds the powers ask for (`w_i = p_i · w_max / u`).
    pub fn wheel_speeds_for_powers(&self, powers: WheelPowers) -> [f64; 4] {
        powers.map(|p| p / self.power_per_m_per_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn seed_mixer_example() {
        // ω = 100, v = (70, 70): before scaling (100, 1.005, 100, 198.995).
        let raw = mix_seed(100.0, [70.0, 70.0]);
        let expected_raw = [100.0, 1.005, 100.0, 198.995];
        for i in 0..4 {
            assert!((raw[i] - expected_raw[i]).abs() < 5e-4, "p{i} = {}", raw[i]);
        }
        // After scaling to u = 127: (63.82, 0.64, 63.82, 127.00).
        let scaled = desaturate(raw, 127.0);
        let expected_scaled = [63.82, 0.64, 63.82, 127.00];
        for i in 0..4 {
            assert!((scaled[i] - expected_scaled[i]).abs() < 5e-3, "m{i} = {}", scaled[i]);
        }
    }

    #[test]
    fn desaturation_rejects_non_finite() {
        assert_eq!(desaturate([f64::NAN, 1.0, 2.0, 3.0], 127.0), [0.0; 4]);
        assert_eq!(desaturate([f64::INFINITY, 1.0, 2.0, 3.0], 127.0), [0.0; 4]);
        assert_eq!(desaturate([10.0, -20.0, 30.0, -40.0], 127.0), [10.0, -20.0, 30.0, -40.0]);
    }

    #[test]
    fn all_positive_spins_counter_clockwise_and_forward_is_plus_y() {
        let mixer = Mixer::new(&DriveConfig::default());
        let spin = mixer.mix(Twist::new(0.0, 0.0, 1.0));
        assert!(spin.iter().all(|p| *p > 0.0));
        let forward = mixer.mix(Twist::new(0.0, 0.3, 0.0));
        // e_0 and e_3 have +y, e_1 and e_2 have −y.
        assert!(forward[0] > 0.0 && forward[3] > 0.0 && forward[1] < 0.0 && forward[2] < 0.0);
    }

    #[test]
    fn field_centric_at_quarter_turn() {
        // At heading 90° the robot's front (+Y) points along floor −X, so floor +X is robot −Y.
        let robot = robot_twist_from_floor(Twist::new(1.0, 0.0, 0.5), std::f64::consts::FRAC_PI_2);
        assert!((robot.vx_m_per_s - 0.0).abs() < 1e-12);
        assert!((robot.vy_m_per_s + 1.0).abs() < 1e-12);
        assert_eq!(robot.omega_rad_per_s, 0.5);
    }

    proptest! {
        #[test]
        fn desaturation_keeps_direction_and_ratio(
            omega in -3.0..3.0_f64, vx in -2.0..2.0_f64, vy in -2.0..2.0_f64,
        ) {
            let mixer = Mixer::new(&DriveConfig::default());
            let twist = Twist::new(vx, vy, omega);
            let raw = mixer.powers_for_twist(twist);
            let scaled = mixer.mix(twist);
            let largest = scaled.iter().fold(0.0_f64, |a, p| a.max(p.abs()));
            prop_assert!(largest <= 127.0 + 1e-9);
            // Same direction in power space: one common positive factor.
            let raw_norm = raw.iter().map(|p| p * p).sum::<f64>().sqrt();
            if raw_norm > 1e-9 {
                let factor = scaled.iter().zip(&raw).map(|(s, r)| s * r).sum::<f64>() / (raw_norm * raw_norm);
                prop_assert!(factor > 0.0 && factor <= 1.0 + 1e-12);
                for i in 0..4 {
                    prop_assert!((scaled[i] - factor * raw[i]).abs() < 1e-9);
                }
                // The twist the scaled powers ask for is the commanded one, scaled: same
                // direction and the same ratio of rotation to translation.
                let back = mixer.twist_for_wheel_speeds(mixer.wheel_speeds_for_powers(scaled));
                prop_assert!((back.vx_m_per_s - factor * vx).abs() < 1e-9);
                prop_assert!((back.vy_m_per_s - factor * vy).abs() < 1e-9);
                prop_assert!((back.omega_rad_per_s - factor * omega).abs() < 1e-9);
            }
        }
    }
}
