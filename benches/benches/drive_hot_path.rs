#![allow(missing_docs)] // criterion_group! declares an undocumented public function.
//! One odometry update plus one mix: the robot loop's math. Target ≤ 200 ns, no heap.

use std::hint::black_box;

use benches::CountingAllocator;
use criterion::{Criterion, criterion_group};
use drive::{DriveConfig, Integrator, Mixer, Odometry, Pose2, SlewLimiter, Twist, VelocityFrame};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

struct HotPath {
    odometry: Odometry,
    mixer: Mixer,
    slew: SlewLimiter,
    loop_idx: i32,
}

impl HotPath {
    fn new() -> Self {
        let config = DriveConfig::default();
        Self {
            odometry: Odometry::new(config, Integrator::Exact, Pose2::default()),
            mixer: Mixer::new(&config),
            slew: SlewLimiter::new(config.slew_power_per_s()),
            loop_idx: 0,
        }
    }

    /// Odometry update, then a floor-frame goal mixed, desaturated and slew-limited.
    fn run_once(&mut self) -> [f64; 4] {
        self.loop_idx = self.loop_idx.wrapping_add(1);
        let wobble = self.loop_idx & 3;
        let step = self.odometry.update(black_box([20 + wobble, -19, -21 + wobble, 20]), 0.025);
        let goal = black_box(Twist::new(0.3, 0.4, 1.0));
        let powers = self.mixer.mix_in_frame(goal, VelocityFrame::Floor, step.pose.heading_rad);
        self.slew.step(powers, 0.025)
    }
}

fn hot_path(c: &mut Criterion) {
    let mut path = HotPath::new();
    // Allocation check before timing: 100k loops must not touch the heap.
    let before = CountingAllocator::allocations();
    for _ in 0..100_000 {
        black_box(path.run_once());
    }
    let allocations = CountingAllocator::allocations() - before;
    println!("drive hot path: heap allocations over 100000 loops = {allocations} (target 0)");

    c.bench_function("odometry_update_plus_mix", |b| b.iter(|| black_box(path.run_once())));
}

criterion_group!(benches, hot_path);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
}
