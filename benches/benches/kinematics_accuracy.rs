//! The accuracy figure (ARCHITECTURE.md, "Conventions" → "The accuracy course"): 8 m straight
//! across the floor at 0.8 m/s while spinning at 2 rad/s, R_m = 0.2, 25 ms loops, ideal
//! encoders. `seed` ≈ 200 mm, `exact` ≤ 2 mm.

use drive::Integrator;
use drive::reference::kinematics_accuracy_course_error_m;

fn main() {
    let seed_m = kinematics_accuracy_course_error_m(Integrator::Seed);
    let exact_m = kinematics_accuracy_course_error_m(Integrator::Exact);
    println!("kinematics accuracy course (8 m at 0.8 m/s, 2 rad/s, T = 25 ms, R = 0.2 m):");
    println!("  seed  integrator final position error: {:8.2} mm", seed_m * 1e3);
    println!("  exact integrator final position error: {:8.2} mm (target <= 2 mm)", exact_m * 1e3);
    println!("  ratio seed / exact: {:.0}x", seed_m / exact_m);
    if exact_m > 0.002 {
        eprintln!("exact integrator error above 2 mm");
        std::process::exit(1);
    }
}
