//! Default start poses for a fleet of simulated robots: a centred grid on the field that
//! leaves clearance between footprints and from the wall.
//!
//! The field spans `x_m ∈ [0, field_width_m]` and `y_m ∈ [0, field_height_m]` (as in
//! `proto`'s goal validation). Robots are placed on a square grid centred on the field, their
//! footprints at least [`START_WALL_CLEARANCE_M`] from the wall, [`START_SPACING_M`] apart
//! (centre to centre) while that many fit; a larger fleet gets the largest spacing its grid
//! allows, down to footprints [`MIN_START_CLEARANCE_M`] apart. A fleet that does not fit even
//! then is an error that names the field it would need ([`fitting_field_m`]).
//! All headings are 0.
//!
//! [`spread_poses`] is the demo's layout instead: one robot in the middle of each cell of a
//! grid laid over the whole field, cells at least [`SPREAD_CELL_M`] a side, so that every
//! robot has room round it and robots can drive between any two ([`spread_field_m`] names
//! the field that gives a fleet such cells).

use drive::Pose2;

/// Smallest cell of [`spread_poses`], metres: two default footprints (0.46 m each) with the
/// avoidance margins pass between two robots in neighbouring cells with room to spare.
pub const SPREAD_CELL_M: f64 = 1.2;

/// Distance between neighbouring start positions while the fleet fits, metres.
pub const START_SPACING_M: f64 = 0.6;
/// Clearance between a start footprint and the wall, metres.
pub const START_WALL_CLEARANCE_M: f64 = 0.1;
/// Smallest clearance between two start footprints, metres.
pub const MIN_START_CLEARANCE_M: f64 = 0.04;

/// The fleet does not fit on the field with clearance.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "{n} robots with {footprint_radius_m} m footprints do not fit on a {width_m} m × {height_m} m \
     field with clearance; a square field of {needed_m:.2} m fits them"
)]
pub struct StartError {
    /// Robots asked for.
    pub n: usize,
    /// Their footprint radius, m.
    pub footprint_radius_m: f64,
    /// Field width, m.
    pub width_m: f64,
    /// Field height, m.
    pub height_m: f64,
    /// Side of a square field that fits them at [`START_SPACING_M`], m.
    pub needed_m: f64,
}

impl StartError {
    /// `n` robots of `footprint_radius_m` on a `width_m` × `height_m` field, the field they
    /// need still to be named.
    fn of(n: usize, footprint_radius_m: f64, width_m: f64, height_m: f64) -> Self {
        Self { n, footprint_radius_m, width_m, height_m, needed_m: f64::NAN }
    }
}

/// `n` start poses on the field, row by row from the lower left, heading 0, for robots whose
/// footprints have radius `footprint_radius_m`; see the module docs.
pub fn start_poses(
    n: usize,
    field_width_m: f64,
    field_height_m: f64,
    footprint_radius_m: f64,
) -> Result<Vec<Pose2>, StartError> {
    if n == 0 {
        return Ok(Vec::new());
    }
    let spacing_m = nominal_spacing_m(footprint_radius_m);
    let margin_m = footprint_radius_m + START_WALL_CLEARANCE_M;
    let usable_width_m = field_width_m - 2.0 * margin_m;
    let usable_height_m = field_height_m - 2.0 * margin_m;
    let error = || StartError {
        needed_m: fitting_field_m(n, footprint_radius_m),
        ..StartError::of(n, footprint_radius_m, field_width_m, field_height_m)
    };
    if !(usable_width_m.is_finite() && usable_height_m.is_finite())
        || usable_width_m < 0.0
        || usable_height_m < 0.0
    {
        return Err(error());
    }
    let grid = choose_grid(n, usable_width_m, usable_height_m, spacing_m)
        .filter(|grid| grid.spacing_m >= 2.0 * footprint_radius_m + MIN_START_CLEARANCE_M)
        .ok_or_else(error)?;
    let center_x_m = field_width_m / 2.0;
    let center_y_m = field_height_m / 2.0;
    Ok((0..n)
        .map(|robot_idx| {
            let col = (robot_idx % grid.cols) as f64;
            let row = (robot_idx / grid.cols) as f64;
            Pose2::new(
                center_x_m + (col - (grid.cols - 1) as f64 / 2.0) * grid.spacing_m,
                center_y_m + (row - (grid.rows - 1) as f64 / 2.0) * grid.spacing_m,
                0.0,
            )
        })
        .collect())
}

/// `n` start poses spread over the field: robot `i` in the middle of cell `i` (row by row from
/// the lower left) of a grid of about square cells laid over the whole field, heading 0.
/// An error names the square field that gives `n` robots cells of [`SPREAD_CELL_M`] when a
/// cell would be too small for a footprint of `footprint_radius_m` with the minimum clearance.
pub fn spread_poses(
    n: usize,
    field_width_m: f64,
    field_height_m: f64,
    footprint_radius_m: f64,
) -> Result<Vec<Pose2>, StartError> {
    if n == 0 {
        return Ok(Vec::new());
    }
    let error = || StartError {
        needed_m: spread_field_m(n, footprint_radius_m),
        ..StartError::of(n, footprint_radius_m, field_width_m, field_height_m)
    };
    let positive = |extent_m: f64| extent_m > 0.0 && extent_m.is_finite();
    if !(positive(field_width_m) && positive(field_height_m)) {
        return Err(error());
    }
    let cols = ((n as f64 * field_width_m / field_height_m).sqrt().ceil() as usize).clamp(1, n);
    let rows = n.div_ceil(cols);
    let cell_width_m = field_width_m / cols as f64;
    let cell_height_m = field_height_m / rows as f64;
    if cell_width_m.min(cell_height_m) < 2.0 * (footprint_radius_m + MIN_START_CLEARANCE_M) {
        return Err(error());
    }
    Ok((0..n)
        .map(|robot_idx| {
            let col = (robot_idx % cols) as f64;
            let row = (robot_idx / cols) as f64;
            Pose2::new((col + 0.5) * cell_width_m, (row + 0.5) * cell_height_m, 0.0)
        })
        .collect())
}

/// The side of the smallest square field on which [`spread_poses`] gives `n` robots of
/// footprint radius `footprint_radius_m` cells of [`SPREAD_CELL_M`] (or more, for robots too
/// large for it), m.
pub fn spread_field_m(n: usize, footprint_radius_m: f64) -> f64 {
    let cols = (n.max(1) as f64).sqrt().ceil();
    cols * SPREAD_CELL_M.max(4.0 * footprint_radius_m)
}

/// The side of the smallest square field on which [`start_poses`] places `n` robots of
/// footprint radius `footprint_radius_m` at the nominal spacing, m.
pub fn fitting_field_m(n: usize, footprint_radius_m: f64) -> f64 {
    let cols = (n.max(1) as f64).sqrt().ceil();
    (cols - 1.0) * nominal_spacing_m(footprint_radius_m)
        + 2.0 * (footprint_radius_m + START_WALL_CLEARANCE_M)
}

/// Centre-to-centre spacing while the fleet fits: [`START_SPACING_M`], or more for robots
/// too large for it.
fn nominal_spacing_m(footprint_radius_m: f64) -> f64 {
    START_SPACING_M.max(2.0 * footprint_radius_m + 2.0 * MIN_START_CLEARANCE_M)
}

#[derive(Debug, Clone, Copy)]
struct Grid {
    cols: usize,
    rows: usize,
    spacing_m: f64,
}

fn choose_grid(
    n: usize,
    usable_width_m: f64,
    usable_height_m: f64,
    spacing_m: f64,
) -> Option<Grid> {
    let cols_fit = (usable_width_m / spacing_m + 1e-9).floor() as usize + 1;
    let rows_fit = (usable_height_m / spacing_m + 1e-9).floor() as usize + 1;
    if cols_fit.saturating_mul(rows_fit) >= n {
        // Nominal spacing: as square as the field allows.
        let mut cols = ((n as f64).sqrt().ceil() as usize).clamp(1, cols_fit);
        let mut rows = n.div_ceil(cols);
        if rows > rows_fit {
            rows = rows_fit;
            cols = n.div_ceil(rows);
        }
        return Some(Grid { cols, rows, spacing_m });
    }
    if usable_width_m <= 0.0 || usable_height_m <= 0.0 {
        return None;
    }
    // Shrunk spacing: a grid with the field's aspect ratio spread over the usable area.
    let cols = ((n as f64 * usable_width_m / usable_height_m).sqrt().ceil() as usize).clamp(1, n);
    let rows = n.div_ceil(cols);
    let spacing_for = |extent_m: f64, count: usize| {
        if count > 1 { extent_m / (count - 1) as f64 } else { f64::INFINITY }
    };
    let spacing_m = spacing_for(usable_width_m, cols).min(spacing_for(usable_height_m, rows));
    Some(Grid { cols, rows, spacing_m })
}

#[cfg(test)]
mod tests {
    use super::*;

    const RADIUS_M: f64 = 0.23;

    fn min_pairwise_distance_m(poses: &[Pose2]) -> f64 {
        let mut smallest = f64::INFINITY;
        for (i, a) in poses.iter().enumerate() {
            for b in &poses[i + 1..] {
                smallest = smallest.min((a.position_m() - b.position_m()).norm());
            }
        }
        smallest
    }

    fn assert_clear_of_the_wall(poses: &[Pose2], width_m: f64, height_m: f64) {
        let margin = RADIUS_M + START_WALL_CLEARANCE_M - 1e-9;
        for pose in poses {
            assert!(pose.x_m >= margin && pose.x_m <= width_m - margin, "{pose:?}");
            assert!(pose.y_m >= margin && pose.y_m <= height_m - margin, "{pose:?}");
            assert_eq!(pose.heading_rad, 0.0);
        }
    }

    #[test]
    fn small_fleets_are_spaced_with_clearance_inside_the_field() {
        for n in 1..=36 {
            let poses = start_poses(n, 3.66, 3.66, RADIUS_M).expect("fits");
            assert_eq!(poses.len(), n);
            assert_clear_of_the_wall(&poses, 3.66, 3.66);
            if n > 1 {
                let spacing = min_pairwise_distance_m(&poses);
                assert!(spacing >= START_SPACING_M - 1e-9, "n = {n}: {spacing}");
            }
        }
    }

    #[test]
    fn crowded_fleets_shrink_the_grid_down_to_the_minimum_clearance() {
        let poses = start_poses(40, 3.66, 3.66, RADIUS_M).expect("fits, shrunk");
        assert_clear_of_the_wall(&poses, 3.66, 3.66);
        let spacing = min_pairwise_distance_m(&poses);
        assert!(spacing >= 2.0 * RADIUS_M + MIN_START_CLEARANCE_M - 1e-9, "{spacing}");
        assert!(spacing < START_SPACING_M, "{spacing}");
    }

    #[test]
    fn a_fleet_that_does_not_fit_names_the_field_it_needs() {
        let error = start_poses(1000, 3.66, 3.66, RADIUS_M).expect_err("too many");
        assert!(error.to_string().contains("1000 robots"), "{error}");
        let side = error.needed_m;
        let poses = start_poses(1000, side, side, RADIUS_M).expect("fits on the named field");
        assert_clear_of_the_wall(&poses, side, side);
        assert!(min_pairwise_distance_m(&poses) >= START_SPACING_M - 1e-9);
        assert!(start_poses(1, 0.3, 3.66, RADIUS_M).is_err(), "narrower than one footprint");
        assert!(start_poses(2, f64::NAN, 3.66, RADIUS_M).is_err());
        assert_eq!(start_poses(0, 3.66, 3.66, RADIUS_M), Ok(Vec::new()));
    }

    #[test]
    fn spread_fleets_have_a_cell_each_on_the_field_they_name() {
        for n in [1, 2, 3, 4, 5, 9, 10, 60, 100, 1000] {
            let side_m = 3.66_f64.max(spread_field_m(n, RADIUS_M));
            let poses = spread_poses(n, side_m, side_m, RADIUS_M).expect("fits");
            assert_eq!(poses.len(), n);
            assert_clear_of_the_wall(&poses, side_m, side_m);
            if n > 1 {
                let spacing = min_pairwise_distance_m(&poses);
                assert!(spacing >= SPREAD_CELL_M - 1e-9, "n = {n}: {spacing}");
            }
        }
        // Four robots on the VEX field: one in each quarter, the middle free.
        let poses = spread_poses(4, 3.66, 3.66, RADIUS_M).expect("fits");
        for pose in &poses {
            assert!((pose.x_m - 1.83).abs() > 0.9 && (pose.y_m - 1.83).abs() > 0.9, "{pose:?}");
        }
        let error = spread_poses(60, 3.66, 3.66, RADIUS_M).expect_err("too small");
        assert!((error.needed_m - 9.6).abs() < 1e-9, "{error}");
        assert!(spread_poses(2, f64::NAN, 3.66, RADIUS_M).is_err());
    }

    #[test]
    fn large_footprints_get_more_room() {
        let poses = start_poses(4, 3.66, 3.66, 0.4).expect("fits");
        assert!(min_pairwise_distance_m(&poses) >= 0.8 + 2.0 * MIN_START_CLEARANCE_M - 1e-9);
    }
}
