//! `fleet calibrate`: the seed's K and wheel-scale calibration, in simulation (`--sim`) or
//! from a real robot's logged ticks with a measured distance and angle.

use std::path::PathBuf;

use anyhow::Context;
use drive::calibration::{heading_gain_from_spin, wheel_scale_from_straight};
use sim_agent::calibrate::{CalibrationPlan, calibrate_in_sim};

use crate::DriveArgs;

/// `fleet calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Calibrate a simulated robot whose true wheels differ from the configuration.
    #[arg(long, conflicts_with_all = ["straight_ticks", "spin_ticks"])]
    sim: bool,
    /// (sim) True wheel diameter error of the simulated robot, fraction (0.03 = 3 % larger).
    #[arg(long, default_value_t = 0.03, allow_negative_numbers = true)]
    sim_wheel_diameter_error: f64,
    /// (sim) Straight run length, m.
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    distance_m: f64,
    /// (sim) Spin run, turns.
    #[arg(long, default_value_t = 5.0, allow_negative_numbers = true)]
    turns: f64,
    /// Logged straight run: CSV `d0,d1,d2,d3` of per-loop tick deltas.
    #[arg(long, value_name = "FILE", requires = "straight_distance_m")]
    straight_ticks: Option<PathBuf>,
    /// Measured length of the logged straight run, m.
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    straight_distance_m: Option<f64>,
    /// Logged spin run: CSV `d0,d1,d2,d3` of per-loop tick deltas.
    #[arg(long, value_name = "FILE", requires = "spin_angle_rad")]
    spin_ticks: Option<PathBuf>,
    /// Measured total angle of the logged spin, rad (counter-clockwise positive).
    #[arg(long, value_name = "RAD", allow_negative_numbers = true)]
    spin_angle_rad: Option<f64>,
    #[command(flatten)]
    drive: DriveArgs,
}

/// `value` of `flag` is a finite number > 0 (`what` says what it measures).
fn positive(flag: &str, what: &str, value: f64) -> anyhow::Result<()> {
    anyhow::ensure!(
        value.is_finite() && value > 0.0,
        "{flag} is {what}: a number greater than 0, got {value}"
    );
    Ok(())
}

pub fn run(args: CalibrateArgs) -> anyhow::Result<()> {
    if args.sim {
        positive("--distance-m", "the straight run's length in m", args.distance_m)?;
        positive("--turns", "how many turns the spin run makes", args.turns)?;
    }
    if let Some(distance_m) = args.straight_distance_m {
        positive(
            "--straight-distance-m",
            "the measured length of the straight run in m (forward or backward alike)",
            distance_m,
        )?;
    }
    let wire = args.drive.robot_config()?;
    let configured = robot::drive_config(&wire).context("invalid robot configuration")?;
    if args.sim {
        let core = robot::CoreConfig::from_robot_config(&wire, configured);
        // The true robot has the configured geometry, the ideal K, and wheels off by the error.
        let true_drive = drive::DriveConfig::new(drive::DriveParams {
            heading_gain_per_m: None,
            wheel_scale: 1.0,
            ..*configured.params()
        })?;
        let sim = sim_agent::SimConfig {
            wheel_diameter_error: [args.sim_wheel_diameter_error; 4],
            ..Default::default()
        };
        let plan = CalibrationPlan {
            distance_m: args.distance_m,
            turns: args.turns,
            ..Default::default()
        };
        let report = calibrate_in_sim(core, true_drive, sim, plan)?;
        say!(
            "calibration in simulation (true wheels {:+.1} %):",
            args.sim_wheel_diameter_error * 100.0
        );
        say!(
            "  straight run: {:.3} m measured, ticks {:?}",
            report.straight.reference,
            report.straight.total_ticks
        );
        say!(
            "  spin run:     {:.3} rad measured, ticks {:?}",
            report.spin.reference,
            report.spin.total_ticks
        );
        say!("  {:<22} {:>12} {:>12} {:>12}", "", "configured", "calibrated", "true");
        say!(
            "  {:<22} {:>12.5} {:>12.5} {:>12.5}",
            "heading_gain_per_m (K)",
            report.configured_heading_gain_per_m,
            report.calibrated_heading_gain_per_m,
            true_drive.heading_gain_per_m()
        );
        say!(
            "  {:<22} {:>12.5} {:>12.5} {:>12.5}",
            "wheel_scale",
            report.configured_wheel_scale,
            report.calibrated_wheel_scale,
            1.0 + args.sim_wheel_diameter_error
        );
        print_toml(report.calibrated_heading_gain_per_m, report.calibrated_wheel_scale);
        return Ok(());
    }
    let mut scale = configured.params().wheel_scale;
    let mut k = configured.heading_gain_per_m();
    if let (Some(path), Some(distance_m)) = (&args.straight_ticks, args.straight_distance_m) {
        let ticks = sum_ticks(path)?;
        scale = wheel_scale_from_straight(ticks, distance_m, &configured)?;
        say!("straight run {}: ticks {ticks:?} over {distance_m} m", path.display());
    }
    if let (Some(path), Some(angle_rad)) = (&args.spin_ticks, args.spin_angle_rad) {
        let ticks = sum_ticks(path)?;
        let rescaled = configured.with_calibration(k, scale)?;
        k = heading_gain_from_spin(ticks, angle_rad, &rescaled)?;
        say!("spin run {}: ticks {ticks:?} over {angle_rad} rad", path.display());
    }
    if args.straight_ticks.is_none() && args.spin_ticks.is_none() {
        anyhow::bail!(
            "nothing to calibrate: pass --sim, or --straight-ticks/--spin-ticks with their measurements"
        );
    }
    say!(
        "heading_gain_per_m: configured {:.5}, calibrated {k:.5}",
        configured.heading_gain_per_m()
    );
    say!(
        "wheel_scale:        configured {:.5}, calibrated {scale:.5}",
        configured.params().wheel_scale
    );
    print_toml(k, scale);
    Ok(())
}

fn print_toml(k: f64, scale: f64) {
    say!("\n# add to robot.toml:\nheading_gain_per_m = {k:.6}\nwheel_scale = {scale:.6}");
}

fn sum_ticks(path: &PathBuf) -> anyhow::Result<[i64; 4]> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut total = [0_i64; 4];
    crate::replay::for_each_row(std::io::BufReader::new(file), |ticks| {
        for (sum, delta) in total.iter_mut().zip(ticks) {
            *sum += i64::from(delta);
        }
    })
    .with_context(|| format!("reading {}", path.display()))?;
    Ok(total)
}
