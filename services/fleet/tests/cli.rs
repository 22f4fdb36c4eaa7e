//! The `fleet` binary end to end: `replay` on the shipped example and on bad input.

use std::process::Command;

fn fleet() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fleet"))
}

fn example(name: &str) -> String {
    format!("{}/../../examples/{name}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn replay_of_the_example_square_closes() {
    let output =
        fleet().args(["replay", "--ticks", &example("square_drive.csv")]).output().expect("runs");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8(output.stdout).expect("utf8");
    let rows: Vec<&str> = stdout.lines().collect();
    assert_eq!(rows[0], "loop,x_m,y_m,heading_rad,slip_residual_m");
    assert_eq!(rows.len(), 561, "one row per input row plus the header");
    let last: Vec<f64> = rows[560].split(',').map(|v| v.parse().expect("number")).collect();
    // A 1 m square with a quarter turn at each corner ends where it started, one turn later.
    assert!(last[1].hypot(last[2]) < 0.002, "end {:?}", &last[1..3]);
    assert!((last[3] - std::f64::consts::TAU).abs() < 0.01);
}

#[test]
fn replay_with_the_seed_integrator_and_overrides_differs() {
    let exact =
        fleet().args(["replay", "--ticks", &example("square_drive.csv")]).output().expect("runs");
    let seed = fleet()
        .args([
            "replay",
            "--ticks",
            &example("square_drive.csv"),
            "--integrator",
            "seed",
            "--k",
            "1.3",
        ])
        .output()
        .expect("runs");
    assert!(seed.status.success());
    assert_ne!(exact.stdout, seed.stdout);
}

#[test]
fn bad_input_fails_with_its_line_number() {
    let dir = std::env::temp_dir().join(format!("fleet-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "d0,d1,d2,d3\n1,2,3,4\n1,2,three,4\n").expect("write");
    let output = fleet().args(["replay", "--ticks"]).arg(&bad).output().expect("runs");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("line 3") && stderr.contains("d2"), "{stderr}");

    let output = fleet()
        .args(["replay", "--ticks", &example("square_drive.csv"), "--center-to-wheel-m", "-1"])
        .output()
        .expect("runs");
    assert!(!output.status.success());
    assert!(String::from_utf8_lossy(&output.stderr).contains("center_to_wheel_m"));
}

#[test]
fn every_subcommand_has_help() {
    for args in [
        vec!["--help"],
        vec!["demo", "--help"],
        vec!["coordinator", "--help"],
        vec!["sim", "--help"],
        vec!["robot", "--help"],
        vec!["calibrate", "--help"],
        vec!["replay", "--help"],
    ] {
        let output = fleet().args(&args).output().expect("runs");
        assert!(output.status.success(), "{args:?}");
        assert!(String::from_utf8_lossy(&output.stdout).contains("Usage"));
    }
}

#[test]
fn calibrate_in_simulation_recovers_the_wheel_error() {
    let output = fleet()
        .args(["calibrate", "--sim", "--sim-wheel-diameter-error", "0.02"])
        .output()
        .expect("runs");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let stdout = String::from_utf8(output.stdout).expect("utf8");
    let scale: f64 = stdout
        .lines()
        .find_map(|line| line.strip_prefix("wheel_scale = "))
        .and_then(|value| value.trim().parse().ok())
        .expect("a wheel_scale line");
    assert!((scale - 1.02).abs() < 0.01 * 1.02, "wheel_scale {scale}\n{stdout}");
}
