//! Slip detection from the redundant fourth wheel.
//!
//! For rigid rolling `ρ = Δs_0 − Δs_1 + Δs_2 − Δs_3 = 0`. Encoders count whole ticks and
//! carry the remainder, so over any window each wheel's count is off by less than one tick,
//! and the window's summed ρ is off by less than 4 ticks. Since that sum is an integer,
//! rigid rolling gives `|Σρ| ≤ 3` ticks over *every* window, of any length.
//!
//! The detector therefore flags when the summed ρ of any window ending now (1 to
//! `window_loops` loops long) reaches `threshold_ticks` (default 4): tick rounding alone never
//! trips it, and a slip of `q` ticks per loop is caught within `⌈(threshold + 3) / q⌉`
//! loops at worst. A wheel at free speed counts ≈ 26 ticks per loop with the defaults, so a
//! 10 % slip (≈ 2.6 ticks per loop) is flagged within 3 loops. The flag clears
//! `window_loops` loops after the slip stops.

/// Largest supported window, loops (the history is a fixed array: no heap on the hot path).
pub const MAX_WINDOW_LOOPS: usize = 32;

/// Slip detector tuning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlipDetectorConfig {
    /// Longest window whose summed ρ is checked, loops, in `1..=MAX_WINDOW_LOOPS`. Default 8.
    pub window_loops: usize,
    /// Summed |ρ| in ticks that flags slip. Default 4, the smallest value tick rounding
    /// cannot reach; raise it for encoders with noise.
    pub threshold_ticks: i64,
}

impl Default for SlipDetectorConfig {
    fn default() -> Self {
        Self { window_loops: 8, threshold_ticks: 4 }
    }
}

/// Windowed slip detector over per-loop ρ in ticks.
#[derive(Debug, Clone)]
pub struct SlipDetector {
    window_loops: usize,
    threshold_ticks: i64,
    history: [i64; MAX_WINDOW_LOOPS],
    next: usize,
    filled: usize,
    detected: bool,
}

impl SlipDetector {
    /// A detector with `config`; the window is clamped into `1..=MAX_WINDOW_LOOPS` and the
    /// threshold to at least 1 tick.
    pub fn new(config: SlipDetectorConfig) -> Self {
        Self {
            window_loops: config.window_loops.clamp(1, MAX_WINDOW_LOOPS),
            threshold_ticks: config.threshold_ticks.max(1),
            history: [0; MAX_WINDOW_LOOPS],
            next: 0,
            filled: 0,
            detected: false,
        }
    }

    /// Adds one loop's ρ (ticks) and returns whether slip is flagged now.
    pub fn update(&mut self, rho_ticks: i64) -> bool {
        self.history[self.next] = rho_ticks;
        self.next = (self.next + 1) % self.window_loops;
        self.filled = (self.filled + 1).min(self.window_loops);
        let mut sum = 0_i64;
        let mut detected = false;
        for back in 1..=self.filled {
            let idx = (self.next + self.window_loops - back) % self.window_loops;
            sum += self.history[idx];
            if sum.abs() >= self.threshold_ticks {
                detected = true;
                break;
            }
        }
        self.detected = detected;
        detected
    }

    /// Whether the last update flagged slip.
    pub fn detected(&self) -> bool {
        self.detected
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Cumulative encoder counts with carried remainders: floor(true + phase).
    fn quantized_deltas(
        true_ticks_per_loop: [f64; 4],
        phase: [f64; 4],
        loops: usize,
    ) -> Vec<[i64; 4]> {
        let mut previous = phase.map(|p| p.floor() as i64);
        (1..=loops)
            .map(|n| {
                let now: [i64; 4] = std::array::from_fn(|i| {
                    (true_ticks_per_loop[i] * n as f64 + phase[i]).floor() as i64
                });
                let delta = std::array::from_fn(|i| now[i] - previous[i]);
                previous = now;
                delta
            })
            .collect()
    }

    fn rho(d: &[i64; 4]) -> i64 {
        d[0] - d[1] + d[2] - d[3]
    }

    #[test]
    fn tick_rounding_never_flags() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2_000 {
            // Any rigid motion: s_i = R·dθ + e_i·v, in ticks (ρ of the true values is 0).
            let spin: f64 = rng.random_range(-30.0..30.0);
            let a: f64 = rng.random_range(-30.0..30.0);
            let b: f64 = rng.random_range(-30.0..30.0);
            let per_loop = [spin + a, spin + b, spin - a, spin - b];
            let phase = std::array::from_fn(|_| rng.random_range(0.0..1.0));
            let mut detector = SlipDetector::new(SlipDetectorConfig::default());
            for d in quantized_deltas(per_loop, phase, 200) {
                assert!(!detector.update(rho(&d)), "false alarm on rigid motion {per_loop:?}");
            }
        }
    }

    #[test]
    fn ten_percent_slip_of_one_wheel_is_flagged_within_three_loops() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let free_speed_ticks_per_loop = 0.532 * 0.025 / (std::f64::consts::PI * 0.1016 / 627.2);
        for case in 0..2_000 {
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let w = free_speed_ticks_per_loop * sign;
            // Straight ahead at full wheel speed: wheels (+w, −w, −w, +w).
            let mut per_loop = [w, -w, -w, w];
            let slipping_wheel = rng.random_range(0..4);
            let spin_factor = if rng.random_bool(0.5) { 1.1 } else { 0.9 };
            per_loop[slipping_wheel] *= spin_factor;
            let phase = std::array::from_fn(|_| rng.random_range(0.0..1.0));
            let mut detector = SlipDetector::new(SlipDetectorConfig::default());
            let detected_at =
                quantized_deltas(per_loop, phase, 3).iter().position(|d| detector.update(rho(d)));
            assert!(
                detected_at.is_some(),
                "case {case}: slip of wheel {slipping_wheel} not flagged in 3 loops"
            );
        }
    }

    #[test]
    fn flag_clears_after_the_window() {
        let mut detector = SlipDetector::new(SlipDetectorConfig::default());
        assert!(detector.update(10));
        for _ in 0..7 {
            assert!(detector.update(0));
        }
        assert!(!detector.update(0));
    }
}
