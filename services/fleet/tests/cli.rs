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

/// `fleet --help` lists only subcommands that exist (it used to list a `bench`).
#[test]
fn help_lists_only_subcommands_that_exist() {
    let output = fleet().arg("--help").output().expect("runs");
    let help = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(!help.contains("bench"), "{help}");
    let commands: Vec<&str> = help
        .lines()
        .skip_while(|line| !line.starts_with("Commands:"))
        .skip(1)
        .take_while(|line| line.starts_with("  "))
        .filter_map(|line| line.split_whitespace().next())
        .filter(|command| *command != "help")
        .collect();
    assert!(commands.len() >= 6, "{help}");
    for command in commands {
        let sub = fleet().args([command, "--help"]).output().expect("runs");
        assert!(
            sub.status.success(),
            "`fleet {command} --help` fails: it is listed but does not exist"
        );
    }
}

/// `--robots` is bounded with a clear error, before anything starts or is printed.
#[test]
fn robot_counts_are_bounded() {
    for command in ["demo", "sim"] {
        for count in ["0", "10001", "4294967296", "100000", "-1", "four"] {
            let output = fleet().args([command, "--robots", count]).output().expect("runs");
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert_eq!(output.status.code(), Some(2), "{command} --robots {count}: {stderr}");
            assert!(stderr.contains("1 to 10000"), "{command} --robots {count}: {stderr}");
            assert!(output.stdout.is_empty(), "{command} --robots {count} printed a banner");
        }
    }
}

/// An invalid argument is reported before the demo prints its banner (or starts anything).
#[test]
fn argument_errors_come_before_the_banner() {
    let output = fleet()
        .args(["demo", "--encoder-noise-ticks=-1", "--http", "127.0.0.1:0"])
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("encoder_noise_ticks"), "{stderr}");
    assert!(
        output.stdout.is_empty(),
        "banner printed: {}",
        String::from_utf8_lossy(&output.stdout)
    );
}

/// `--http localhost:PORT` is a valid address: the demo starts and serves on loopback.
#[test]
fn http_takes_a_host_name() {
    use std::io::BufRead;
    let mut child = fleet()
        .args(["demo", "--robots", "1", "--http", "localhost:0"])
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawns");
    let stdout = child.stdout.take().expect("stdout");
    let (lines, banner) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = lines.send(line);
        }
    });
    let mut dashboard = None;
    while let Ok(line) = banner.recv_timeout(std::time::Duration::from_secs(30)) {
        if let Some(url) = line.strip_prefix("dashboard: ") {
            dashboard = Some(url.to_owned());
            break;
        }
    }
    let _ = std::process::Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
    let status = child.wait().expect("waits");
    let url = dashboard.expect("the demo printed its dashboard URL");
    assert!(url.starts_with("http://127.0.0.1:") && !url.ends_with(":0/"), "{url}");
    assert!(status.success(), "{status}");
}

/// `fleet sim --ids r0,r0` refuses at once.
#[test]
fn a_sim_refuses_duplicate_ids() {
    let started = std::time::Instant::now();
    let output = fleet().args(["sim", "--ids", "r0,r1,r0"]).output().expect("runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("`r0` is given twice"), "{stderr}");
    assert!(started.elapsed() < std::time::Duration::from_secs(5));
}

/// `replay` takes a UTF-8 byte-order mark, names an out-of-range delta as such, and never
/// prints `-0.000000`.
#[test]
fn replay_reads_spreadsheet_csv_and_prints_clean_numbers() {
    let dir = std::env::temp_dir().join(format!("fleet-cli-bom-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let bom = dir.join("bom.csv");
    std::fs::write(&bom, "\u{feff}d0,d1,d2,d3\n20,-20,-20,20\n").expect("write");
    let output = fleet().args(["replay", "--ticks"]).arg(&bom).output().expect("runs");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let big = dir.join("big.csv");
    std::fs::write(&big, "d0,d1,d2,d3\n2147483648,0,0,0\n").expect("write");
    let output = fleet().args(["replay", "--ticks"]).arg(&big).output().expect("runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("out of range") && !stderr.contains("not an integer"), "{stderr}");
    let square =
        fleet().args(["replay", "--ticks", &example("square_drive.csv")]).output().expect("runs");
    let stdout = String::from_utf8_lossy(&square.stdout);
    assert!(!stdout.contains("-0.000000"), "a signed zero in the output");
}

/// `fleet play` and `fleet replay --mcap` on a file that is not MCAP say so in one line and
/// exit 1, before any session opens (`--no-wait-for-router` would otherwise fail on the
/// missing router instead). Fails if either reads the file as a recording cut short (play
/// exited 0 saying "Bad magic number"; replay asked about `--publish-ticks`).
#[test]
fn play_and_replay_refuse_a_file_that_is_not_mcap() {
    let dir = tempfile::tempdir().expect("tmp");
    let passwd = dir.path().join("passwd");
    std::fs::write(&passwd, "root:x:0:0:root:/root:/bin/bash\n").expect("write");
    let path = passwd.to_string_lossy().into_owned();
    let connect = ["--connect", "tcp/127.0.0.1:1", "--no-wait-for-router"];
    for args in [
        vec!["play", path.as_str()].into_iter().chain(connect).collect::<Vec<_>>(),
        vec!["replay", "--mcap", path.as_str(), "--robot", "r0"],
    ] {
        let output = fleet().args(&args).env_remove("RUST_LOG").output().expect("runs");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{args:?}: {stderr}");
        assert_eq!(stderr, format!("Error: {path} is not an MCAP file\n"), "{args:?}");
    }
}

/// A configuration whose fields are each valid but whose metres per tick are not finite is
/// refused at start-up by `replay` and `robot`, naming the derived quantity. Fails if replay
/// prints NaN rows and exits 0, or the robot starts (what both did).
#[test]
fn a_configuration_with_a_non_finite_derived_quantity_is_refused_at_start_up() {
    let overrides = ["--wheel-diameter-m", "1e308", "--ticks-per-rev", "1e-308"];
    let connect = ["--connect", "tcp/127.0.0.1:1", "--no-wait-for-router"];
    let square = example("square_drive.csv");
    for args in [
        ["replay", "--ticks", square.as_str()].iter().chain(&overrides).copied().collect(),
        ["robot", "--id", "r0"]
            .iter()
            .chain(&overrides)
            .chain(&connect)
            .copied()
            .collect::<Vec<_>>(),
    ] {
        let output = fleet().args(&args).env_remove("RUST_LOG").output().expect("runs");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{args:?}: {stderr}");
        assert!(output.stdout.is_empty(), "{args:?} printed rows");
        assert_eq!(
            stderr.trim_end(),
            "Error: invalid robot configuration: `wheel_m_per_tick = π · wheel_diameter_m · \
             wheel_scale / ticks_per_rev` must be a finite number",
            "{args:?}"
        );
    }
}

/// Non-`INFO` stderr lines of `fleet args…` (default log filter) and its exit code.
fn errors_of(args: &[&str]) -> (Option<i32>, Vec<String>) {
    let output = fleet().args(args).env_remove("RUST_LOG").output().expect("runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    let lines = stderr.lines().filter(|line| !line.contains(" INFO ")).map(str::to_owned);
    (output.status.code(), lines.collect())
}

/// A taken HTTP port, a taken zenoh port and an unwritable recording each say their cause
/// once, in one line. Fails if a cause is repeated ("Address already in use (os error 98):
/// Address already in use (os error 98)", the record path's reason three times) or zenoh's
/// source paths show.
#[test]
fn errors_say_their_cause_once() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = taken.local_addr().expect("addr").port();
    let http = format!("127.0.0.1:{port}");
    let zenoh = format!("tcp/127.0.0.1:{port}");
    let dir = tempfile::tempdir().expect("tmp");
    let missing = dir.path().join("missing").join("out.mcap").to_string_lossy().into_owned();
    let cases = [
        (
            vec!["coordinator", "--http", &http, "--listen", "tcp/127.0.0.1:0"],
            format!(
                "Error: starting the coordinator on {http}: http: Address already in use (os error 98)"
            ),
        ),
        (
            vec!["router", "--listen", &zenoh],
            format!(
                "Error: starting the zenoh router on {zenoh}: Can not create a new TCP listener \
                 bound to {zenoh}: [127.0.0.1:{port}: Address already in use (os error 98)]"
            ),
        ),
        (
            vec!["record", "--out", &missing, "--no-wait-for-router"],
            format!("Error: cannot record into {missing}: No such file or directory (os error 2)"),
        ),
    ];
    for (args, expected) in cases {
        let (code, lines) = errors_of(&args);
        assert_eq!(code, Some(1), "{args:?}: {lines:?}");
        assert_eq!(lines, [expected], "{args:?}");
    }
    drop(taken);
}

/// Negative values reach validation, which answers before any session opens: each of these
/// exits 1 within 5 s with its one line although no router is up (a client would wait for
/// it). Fails if the parser takes `-3` for a flag, a value is accepted, or the check comes
/// only after waiting for the router.
#[test]
fn negative_values_are_refused_by_validation_before_waiting() {
    let dir = tempfile::tempdir().expect("tmp");
    let recording = dir.path().join("fleet.mcap");
    std::fs::write(&recording, b"\x89MCAP0\r\n").expect("write");
    let recording = recording.to_string_lossy().into_owned();
    let out = dir.path().join("out.mcap").to_string_lossy().into_owned();
    let nowhere = ["--connect", "tcp/127.0.0.1:1"];
    let cases: [(Vec<&str>, &str); 4] = [
        (
            vec!["play", &recording, "--speed", "-2"],
            "Error: the playback speed must be a number greater than 0, got -2",
        ),
        (
            vec!["sim", "--field-width-m", "-3"],
            "Error: the field must have finite positive extents, got -3 × 3.66 m",
        ),
        (
            vec!["record", "--out", &out, "--field-height-m", "-1"],
            "Error: the field must have finite positive extents, got 3.66 × -1 m",
        ),
        (
            vec!["record", "--out", &out, "--duration-s", "-1"],
            "Error: --duration-s must be a positive number of seconds, got -1",
        ),
    ];
    for (args, expected) in cases {
        let mut child = fleet()
            .args(&args)
            .args(nowhere)
            .env_remove("RUST_LOG")
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawns");
        let started = std::time::Instant::now();
        let status = loop {
            if let Some(status) = child.try_wait().expect("waits") {
                break status;
            }
            if started.elapsed() > std::time::Duration::from_secs(5) {
                let _ = child.kill();
                panic!("{args:?} waited instead of refusing its arguments");
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        };
        let mut stderr = String::new();
        std::io::Read::read_to_string(&mut child.stderr.take().expect("stderr"), &mut stderr)
            .expect("reads");
        let said: Vec<&str> = stderr.lines().filter(|line| !line.contains(" INFO ")).collect();
        assert_eq!(status.code(), Some(1), "{args:?}: {stderr}");
        assert_eq!(said, [expected], "{args:?}");
    }
}
