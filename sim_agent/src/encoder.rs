//! Quantized, optionally noisy wheel encoders with read-and-clear semantics.
//!
//! Each wheel keeps a real-valued cumulative count `c_i` (ticks of *wheel rotation*, not of
//! ground motion). A read reports, per wheel, the cumulative value
//! `r_i = ⌊c_i⌋ + n_i`, with `n_i` a fresh Gaussian draw of standard deviation
//! `encoder_noise_ticks` rounded to whole ticks (0 without noise), and returns the delta
//! `r_i − r_i(previous read)`. So:
//! - the fractional remainder is carried: without noise the sum of all deltas is exactly
//!   `⌊c_i⌋`, within one tick of the true count at every read;
//! - noise is a per-read measurement error, not a random walk: the summed deltas stay within
//!   `|n_i|` of `⌊c_i⌋` however long the run (one delta sees `n_i − n_i(previous)`).
//!
//! A delta that does not fit an `i32` saturates; the unreported rest carries to later reads.
//!
//! Counts start at exactly 0 (no random initial phase), so floor quantization reads each
//! wheel low by `frac(c_i)`, half a tick on average. The translation estimate does not
//! notice (the four errors cancel on average), but the heading estimate `K · Σ Δs_i` sits
//! about 2 ticks low: ≈ −1.3 mrad with the default drive, ≈ 4 mm of sideways drift over 3 m.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The four encoders of one simulated robot.
#[derive(Debug, Clone)]
pub struct Encoders {
    /// True cumulative count per wheel, ticks (real-valued).
    count_ticks: [f64; 4],
    /// Cumulative count reported so far per wheel, ticks (sum of all returned deltas).
    reported_ticks: [i64; 4],
    noise_sigma_ticks: f64,
    rng: ChaCha8Rng,
}

impl Encoders {
    /// Encoders at count 0 with Gaussian read noise of `noise_sigma_ticks` (ticks, `≥ 0`;
    /// anything else is treated as 0) drawn from a `ChaCha8Rng` seeded with `seed`.
    pub fn new(noise_sigma_ticks: f64, seed: u64) -> Self {
        let noise_sigma_ticks = if noise_sigma_ticks.is_finite() && noise_sigma_ticks > 0.0 {
            noise_sigma_ticks
        } else {
            0.0
        };
        Self {
            count_ticks: [0.0; 4],
            reported_ticks: [0; 4],
            noise_sigma_ticks,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Adds each wheel's rotation since the last call, in ticks (may be negative).
    pub fn accumulate(&mut self, rotation_ticks: [f64; 4]) {
        for (count, delta) in self.count_ticks.iter_mut().zip(rotation_ticks) {
            *count += delta;
        }
    }

    /// Whole-tick counts since the previous read, per wheel (read and clear).
    pub fn read_deltas(&mut self) -> [i32; 4] {
        let mut deltas = [0_i32; 4];
        for (wheel_idx, delta_out) in deltas.iter_mut().enumerate() {
            let noise_ticks = if self.noise_sigma_ticks > 0.0 {
                let z: f64 = self.rng.sample(StandardNormal);
                (z * self.noise_sigma_ticks).round() as i64
            } else {
                0
            };
            // `as` saturates for out-of-range floats; counts that large are unreachable.
            let target_ticks =
                (self.count_ticks[wheel_idx].floor() as i64).saturating_add(noise_ticks);
            let wanted = target_ticks.saturating_sub(self.reported_ticks[wheel_idx]);
            let delta =
                i32::try_from(wanted).unwrap_or(if wanted > 0 { i32::MAX } else { i32::MIN });
            self.reported_ticks[wheel_idx] += i64::from(delta);
            *delta_out = delta;
        }
        deltas
    }

    /// True real-valued cumulative count per wheel, ticks.
    pub fn counts_real_ticks(&self) -> [f64; 4] {
        self.count_ticks
    }

    /// Cumulative count reported so far per wheel (the sum of every delta returned), ticks.
    pub fn counts_reported_ticks(&self) -> [i64; 4] {
        self.reported_ticks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remainder_is_carried_and_negative_counts_floor_down() {
        let mut encoders = Encoders::new(0.0, 0);
        encoders.accumulate([0.6, -0.6, 2.5, 0.0]);
        assert_eq!(encoders.read_deltas(), [0, -1, 2, 0]);
        encoders.accumulate([0.6, -0.6, 0.4, 0.0]);
        assert_eq!(encoders.read_deltas(), [1, -1, 0, 0]);
        assert_eq!(encoders.counts_reported_ticks(), [1, -2, 2, 0]);
    }

    #[test]
    fn noise_does_not_accumulate() {
        let mut encoders = Encoders::new(3.0, 7);
        let mut any_noise = false;
        for _ in 0..10_000 {
            encoders.accumulate([10.3, -7.7, 0.0, 1.1]);
            let deltas = encoders.read_deltas();
            any_noise |= deltas[2] != 0;
            let real = encoders.counts_real_ticks();
            let reported = encoders.counts_reported_ticks();
            for wheel_idx in 0..4 {
                // |n| > 8σ has probability ≈ 1e-15 per draw.
                let error = reported[wheel_idx] as f64 - real[wheel_idx].floor();
                assert!(error.abs() <= 24.0, "wheel {wheel_idx}: {error}");
            }
        }
        assert!(any_noise, "noise of 3 ticks never showed on a still wheel");
    }
}
