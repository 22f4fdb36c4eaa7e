//! Quantized, optionally noisy wheel encoders with read-and-clear semantics.
//!
//! Each wheel keeps a real-valued cumulative count `c_i` (ticks of *wheel rotation*, not of
//! ground motion). A read reports, per wheel, the cumulative value
//! `r_i = ⌊φ_i + c_i⌋ + n_i` (`φ_i` its initial phase, below), with `n_i` a fresh Gaussian
//! draw of standard deviation `encoder_noise_ticks` rounded to whole ticks (0 without
//! noise), and returns the delta
//! `r_i − r_i(previous read)`. So:
//! - the fractional remainder is carried: without noise the sum of all deltas is exactly
//!   `⌊φ_i + c_i⌋`, within one tick of the true count at every read;
//! - noise is a per-read measurement error, not a random walk: the summed deltas stay within
//!   `|n_i|` of `⌊φ_i + c_i⌋` however long the run (one delta sees `n_i − n_i(previous)`).
//!
//! A delta that does not fit an `i32` saturates; the unreported rest carries to later reads.
//!
//! Each wheel starts at a random phase `φ_i ∈ [0, 1)` tick (seeded), as a real encoder's disc
//! sits anywhere between two edges when the robot powers up. So the quantization error of a
//! reported distance, `⌊φ_i + c_i⌋ − c_i`, lies in `(−1, 1)` tick with mean 0. Starting every
//! wheel at phase 0 instead would read each wheel low by `frac(c_i)`, half a tick on average,
//! which sums into a heading bias `K · Σ Δs_i` of about 2 ticks (≈ 1.3 mrad with the default
//! drive).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The four encoders of one simulated robot.
#[derive(Debug, Clone)]
pub struct Encoders {
    /// True cumulative rotation per wheel since the start, ticks (real-valued).
    count_ticks: [f64; 4],
    /// Where each wheel's disc sat between two edges at the start, ticks in `[0, 1)`.
    phase_ticks: [f64; 4],
    /// Cumulative count reported so far per wheel, ticks (sum of all returned deltas).
    reported_ticks: [i64; 4],
    noise_sigma_ticks: f64,
    rng: ChaCha8Rng,
}

impl Encoders {
    /// Encoders at a random initial phase in `[0, 1)` tick each (reported count 0), with
    /// Gaussian read noise of `noise_sigma_ticks` (ticks, `≥ 0`; anything else is treated as
    /// 0). Phases and noise come from a `ChaCha8Rng` seeded with `seed`.
    pub fn new(noise_sigma_ticks: f64, seed: u64) -> Self {
        let noise_sigma_ticks = if noise_sigma_ticks.is_finite() && noise_sigma_ticks > 0.0 {
            noise_sigma_ticks
        } else {
            0.0
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let phase_ticks = std::array::from_fn(|_| rng.random_range(0.0..1.0));
        Self { count_ticks: [0.0; 4], phase_ticks, reported_ticks: [0; 4], noise_sigma_ticks, rng }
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
            let edges_ticks = self.phase_ticks[wheel_idx] + self.count_ticks[wheel_idx];
            let target_ticks = (edges_ticks.floor() as i64).saturating_add(noise_ticks);
            let wanted = target_ticks.saturating_sub(self.reported_ticks[wheel_idx]);
            let delta =
                i32::try_from(wanted).unwrap_or(if wanted > 0 { i32::MAX } else { i32::MIN });
            self.reported_ticks[wheel_idx] += i64::from(delta);
            *delta_out = delta;
        }
        deltas
    }

    /// True real-valued cumulative rotation per wheel since the start, ticks.
    pub fn counts_real_ticks(&self) -> [f64; 4] {
        self.count_ticks
    }

    /// Initial phase per wheel, ticks in `[0, 1)`: without noise the reported count is
    /// `⌊phase + real⌋`.
    pub fn phase_ticks(&self) -> [f64; 4] {
        self.phase_ticks
    }

    /// Cumulative count reported so far per wheel (the sum of every delta returned), ticks.
    pub fn counts_reported_ticks(&self) -> [i64; 4] {
        self.reported_ticks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Encoders whose discs start at exactly `phase_ticks`.
    fn at_phase(phase_ticks: [f64; 4]) -> Encoders {
        Encoders { phase_ticks, ..Encoders::new(0.0, 0) }
    }

    #[test]
    fn remainder_is_carried_and_negative_counts_floor_down() {
        let mut encoders = at_phase([0.0; 4]);
        encoders.accumulate([0.6, -0.6, 2.5, 0.0]);
        assert_eq!(encoders.read_deltas(), [0, -1, 2, 0]);
        encoders.accumulate([0.6, -0.6, 0.4, 0.0]);
        assert_eq!(encoders.read_deltas(), [1, -1, 0, 0]);
        assert_eq!(encoders.counts_reported_ticks(), [1, -2, 2, 0]);
    }

    #[test]
    fn initial_phases_are_seeded_fractions_and_report_nothing_at_rest() {
        let mut encoders = Encoders::new(0.0, 11);
        let phases = encoders.phase_ticks();
        assert!(phases.iter().all(|phase| (0.0..1.0).contains(phase)), "{phases:?}");
        assert_ne!(phases, Encoders::new(0.0, 12).phase_ticks(), "phases ignore the seed");
        assert_eq!(phases, Encoders::new(0.0, 11).phase_ticks(), "phases not reproducible");
        assert_eq!(encoders.read_deltas(), [0; 4]);
        // Half a tick forward: a wheel whose phase was past one half sees an edge.
        encoders.accumulate([0.5; 4]);
        let expected = phases.map(|phase| i32::from(phase >= 0.5));
        assert_eq!(encoders.read_deltas(), expected);
    }

    #[test]
    fn quantization_error_is_unbiased_over_random_phases() {
        // The same true rotation read by encoders at many seeded phases: the error of the
        // reported distance averages to 0 (it would average −frac(distance) from phase 0).
        let rotation_ticks = 1234.37;
        let n_seeds = 4000;
        let mut sum_error_ticks = 0.0;
        for seed in 0..n_seeds {
            let mut encoders = Encoders::new(0.0, seed);
            encoders.accumulate([rotation_ticks; 4]);
            encoders.read_deltas();
            for reported in encoders.counts_reported_ticks() {
                let error_ticks = reported as f64 - rotation_ticks;
                assert!(error_ticks.abs() < 1.0, "{error_ticks}");
                sum_error_ticks += error_ticks;
            }
        }
        let mean_error_ticks = sum_error_ticks / (4 * n_seeds) as f64;
        // Uniform error in (−1, 1) has σ ≈ 0.41 tick: the mean of 16,000 is within ±0.02.
        assert!(mean_error_ticks.abs() < 0.02, "mean quantization error {mean_error_ticks} ticks");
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
            let phase = encoders.phase_ticks();
            let reported = encoders.counts_reported_ticks();
            for wheel_idx in 0..4 {
                // |n| > 8σ has probability ≈ 1e-15 per draw.
                let error =
                    reported[wheel_idx] as f64 - (phase[wheel_idx] + real[wheel_idx]).floor();
                assert!(error.abs() <= 24.0, "wheel {wheel_idx}: {error}");
            }
        }
        assert!(any_noise, "noise of 3 ticks never showed on a still wheel");
    }
}
