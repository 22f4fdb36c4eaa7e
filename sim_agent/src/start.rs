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

use drive::Pose2;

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
        n,
        footprint_radius_m,
        width_m: field_width_m,
        height_m: field_height_m,
        needed_m: fitting_field_m(n, footprint_radius_m),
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
    fn large_footprints_get_more_room() {
        let poses = start_poses(4, 3.66, 3.66, 0.4).expect("fits");
        assert!(min_pairwise_distance_m(&poses) >= 0.8 + 2.0 * MIN_START_CLEARANCE_M - 1e-9);
    }
}
