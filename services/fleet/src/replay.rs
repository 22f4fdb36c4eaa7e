//! `fleet replay`: offline odometry from logged per-loop encoder deltas.
//!
//! Input: CSV with header `d0,d1,d2,d3`, one loop per row, integer tick deltas of wheels 0–3
//! (32-bit: ±2 147 483 647), UTF-8 with or without a byte-order mark.
//! Output: CSV `loop,x_m,y_m,heading_rad,slip_residual_m`, one row per input row, six
//! decimals, never `-0.000000`.

use std::io::{BufRead, Write};

use drive::{DriveConfig, Integrator, Odometry, Pose2};

/// A replay failure; bad rows name their line number (1 = the header).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The header is not `d0,d1,d2,d3`.
    #[error("line 1: expected header `d0,d1,d2,d3`, got `{found}`")]
    BadHeader {
        /// What was there.
        found: String,
    },
    /// A row that is not four integer tick deltas.
    #[error("line {line}: {reason}")]
    BadRow {
        /// 1-based line number in the file.
        line: u64,
        /// What is wrong with it.
        reason: String,
    },
    /// Reading or writing failed (said in the message, so not also the `source()`).
    #[error("i/o: {0}")]
    Io(std::io::Error),
}

impl From<std::io::Error> for ReplayError {
    fn from(error: std::io::Error) -> Self {
        ReplayError::Io(error)
    }
}

/// Calls `on_row` with the tick deltas of every row of a `d0,d1,d2,d3` CSV (blank lines
/// skipped). Returns the number of rows; stops at the first bad row.
pub fn for_each_row(
    input: impl BufRead,
    mut on_row: impl FnMut([i32; 4]),
) -> Result<u64, ReplayError> {
    let mut lines = input.lines();
    let header = lines.next().transpose()?.unwrap_or_default();
    // Spreadsheets often save UTF-8 with a byte-order mark.
    let header = header.strip_prefix('\u{feff}').map(str::to_owned).unwrap_or(header);
    let header_fields: Vec<&str> = header.split(',').map(str::trim).collect();
    if header_fields != ["d0", "d1", "d2", "d3"] {
        return Err(ReplayError::BadHeader { found: header });
    }
    let mut rows = 0_u64;
    for (line_idx, line) in lines.enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let line_number = line_idx as u64 + 2;
        let ticks =
            parse_row(&line).map_err(|reason| ReplayError::BadRow { line: line_number, reason })?;
        on_row(ticks);
        rows += 1;
    }
    Ok(rows)
}

/// Replays `input` through odometry with `config` and `integrator`, writing one output row per
/// loop to `output`. Returns the number of loops; stops at the first bad row.
pub fn replay(
    input: impl BufRead,
    mut output: impl Write,
    config: DriveConfig,
    integrator: Integrator,
) -> Result<u64, ReplayError> {
    writeln!(output, "loop,x_m,y_m,heading_rad,slip_residual_m")?;
    let mut odometry = Odometry::new(config, integrator, Pose2::default());
    let mut write_result = Ok(());
    let mut loop_idx = 0_u64;
    for_each_row(input, |ticks| {
        let step = odometry.update(ticks, config.loop_period_s());
        if write_result.is_ok() {
            write_result = writeln!(
                output,
                "{loop_idx},{},{},{},{}",
                fixed6(step.pose.x_m),
                fixed6(step.pose.y_m),
                fixed6(step.pose.heading_rad),
                fixed6(step.slip_residual_m)
            );
        }
        loop_idx += 1;
    })?;
    write_result?;
    output.flush()?;
    Ok(loop_idx)
}

/// `value` with six decimals; a value that rounds to zero prints `0.000000`, whatever its
/// sign (`{:.6}` writes `-0.000000` for −1e-9).
fn fixed6(value: f64) -> String {
    let text = format!("{value:.6}");
    match text.strip_prefix('-') {
        Some(magnitude) if magnitude.bytes().all(|b| b == b'0' || b == b'.') => {
            magnitude.to_owned()
        }
        _ => text,
    }
}

fn parse_row(line: &str) -> Result<[i32; 4], String> {
    let fields: Vec<&str> = line.split(',').map(str::trim).collect();
    if fields.len() != 4 {
        return Err(format!("expected 4 fields (d0,d1,d2,d3), got {}", fields.len()));
    }
    let mut ticks = [0_i32; 4];
    for (wheel_idx, field) in fields.iter().enumerate() {
        ticks[wheel_idx] = field.parse::<i32>().map_err(|error| match error.kind() {
            std::num::IntErrorKind::PosOverflow | std::num::IntErrorKind::NegOverflow => format!(
                "d{wheel_idx} = `{field}` is out of range: a tick delta is at most ±{} per loop",
                i32::MAX
            ),
            _ => format!("d{wheel_idx} = `{field}` is not an integer tick count"),
        })?;
    }
    Ok(ticks)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(input: &str) -> Result<(u64, String), ReplayError> {
        let mut out = Vec::new();
        let loops = replay(input.as_bytes(), &mut out, DriveConfig::default(), Integrator::Exact)?;
        Ok((loops, String::from_utf8(out).expect("utf8")))
    }

    #[test]
    fn forward_rows_move_along_floor_y() {
        let (loops, out) = run("d0,d1,d2,d3\n20,-20,-20,20\n20,-20,-20,20\n").expect("valid");
        assert_eq!(loops, 2);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines[0], "loop,x_m,y_m,heading_rad,slip_residual_m");
        let last: Vec<f64> = lines[2].split(',').map(|v| v.parse().expect("number")).collect();
        let expected_y =
            2.0 * 20.0 * DriveConfig::default().wheel_m_per_tick() * std::f64::consts::SQRT_2;
        assert_eq!(last[0], 1.0);
        assert!(
            last[1].abs() < 1e-6 && (last[2] - expected_y).abs() < 1e-6 && last[3].abs() < 1e-6
        );
    }

    #[test]
    fn bad_rows_name_their_line() {
        let cases = [
            ("d0,d1,d2,d3\n1,2,3,4\n1,2,x,4\n", 3, "d2"),
            ("d0,d1,d2,d3\n1,2,3\n", 2, "4 fields"),
            ("d0,d1,d2,d3\n1,2,3,4\n\n1.5,2,3,4\n", 4, "d0"),
            ("d0,d1,d2,d3\n99999999999,0,0,0\n", 2, "out of range"),
            ("d0,d1,d2,d3\n0,2147483648,0,0\n", 2, "d1 = `2147483648` is out of range"),
            ("d0,d1,d2,d3\n0,0,-2147483649,0\n", 2, "d2 = `-2147483649` is out of range"),
            ("d0,d1,d2,d3\n0,0,0,1e3\n", 2, "not an integer"),
        ];
        for (input, line, needle) in cases {
            match run(input) {
                Err(ReplayError::BadRow { line: got, reason }) => {
                    assert_eq!(got, line, "{input:?}: {reason}");
                    assert!(reason.contains(needle), "{reason}");
                }
                other => panic!("{input:?}: expected a bad row, got {other:?}"),
            }
        }
        assert!(matches!(run("a,b,c,d\n1,2,3,4\n"), Err(ReplayError::BadHeader { .. })));
    }

    #[test]
    fn a_byte_order_mark_is_accepted() {
        let (loops, _) =
            run("\u{feff}d0,d1,d2,d3\n20,-20,-20,20\n").expect("a BOM before the header");
        assert_eq!(loops, 1);
        assert_eq!(run("\u{feff}d0,d1,d2,d3\n1,2,3,4\n").map(|(loops, _)| loops).ok(), Some(1));
        assert!(run("d0,\u{feff}d1,d2,d3\n1,2,3,4\n").is_err(), "only a leading BOM");
    }

    #[test]
    fn values_that_round_to_zero_have_no_sign() {
        assert_eq!(fixed6(-1e-9), "0.000000");
        assert_eq!(fixed6(-0.0), "0.000000");
        assert_eq!(fixed6(-0.0000004), "0.000000");
        assert_eq!(fixed6(-0.000002), "-0.000002");
        assert_eq!(fixed6(-12.5), "-12.500000");
        assert_eq!(fixed6(3.0), "3.000000");
        // A square drive back to the start leaves tiny negative residues.
        let mut csv = String::from("d0,d1,d2,d3\n");
        for _ in 0..10 {
            csv.push_str("20,-20,-20,20\n");
        }
        for _ in 0..10 {
            csv.push_str("-20,20,20,-20\n");
        }
        let (_, out) = run(&csv).expect("valid");
        assert!(!out.contains("-0.000000"), "{out}");
    }
}
