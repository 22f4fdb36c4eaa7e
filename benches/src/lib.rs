//! Benchmarks that print figures. Run with `cargo bench -p benches`.
//!
//! - `drive_hot_path`: one odometry update plus one mix (criterion), and the heap
//!   allocations counted on that path.
//! - `kinematics_accuracy`: the accuracy course (ARCHITECTURE.md, "Conventions" → "The
//!   accuracy course"), `seed` against `exact`.
//!
//! The library part holds what the benches share: [`CountingAllocator`], [`percentile`],
//! [`procfs`] (CPU time and memory of a child process) and [`prometheus`] (the coordinator's
//! `/metrics`, histograms included).

pub mod procfs;
pub mod prometheus;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

/// A global allocator that counts allocations, to show a path allocates nothing.
pub struct CountingAllocator;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

impl CountingAllocator {
    /// Allocations made so far by the process.
    pub fn allocations() -> u64 {
        ALLOCATIONS.load(Ordering::Relaxed)
    }
}

// Every call is forwarded to the system allocator.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's layout, as GlobalAlloc requires.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// The `p` quantile (0 ..= 1) of a sorted, non-empty sample, by nearest rank.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    let idx = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

/// Prints which `fleet` binary a bench runs (and how old it is) and the machine it runs on:
/// CPUs and the load average at start, since everything on the machine shares them.
pub fn print_binary_and_machine(fleet: &std::path::Path) {
    let age = std::fs::metadata(fleet)
        .and_then(|meta| meta.modified())
        .ok()
        .and_then(|modified| modified.elapsed().ok())
        .map_or_else(|| "?".to_owned(), |age| format!("{:.0} min", age.as_secs_f64() / 60.0));
    let cpus = std::thread::available_parallelism().map_or(0, usize::from);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let load: Vec<&str> = load.split_whitespace().take(3).collect();
    println!("  fleet binary: {} (built {age} ago)", fleet.display());
    println!(
        "  machine: {cpus} CPUs; load average {} at start (everything on the machine shares them)",
        load.join(" ")
    );
}
