//! Angle helpers.

use std::f64::consts::{PI, TAU};

/// Wraps an angle into (−π, π].
///
/// Non-finite input is returned unchanged (callers validate their inputs).
pub fn wrap_angle_rad(angle_rad: f64) -> f64 {
    if !angle_rad.is_finite() {
        return angle_rad;
    }
    let mut wrapped = angle_rad.rem_euclid(TAU); // [0, 2π)
    if wrapped > PI {
        wrapped -= TAU;
    }
    wrapped
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_into_half_open_interval() {
        let cases = [
            (0.0, 0.0),
            (PI, PI),
            (-PI, PI),
            (3.0 * PI, PI),
            (TAU + 0.5, 0.5),
            (-0.5, -0.5),
            (-TAU - 0.5, -0.5),
            (1.5 * PI, -0.5 * PI),
        ];
        for (input, expected) in cases {
            let got = wrap_angle_rad(input);
            assert!((got - expected).abs() < 1e-12, "wrap({input}) = {got}, want {expected}");
        }
    }
}
