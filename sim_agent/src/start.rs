//! Default start poses for a fleet of simulated robots: a centred grid on the field.
//!
//! The field spans `x_m ∈ [0, field_width_m]` and `y_m ∈ [0, field_height_m]` (as in
//! `proto`'s goal validation). Robots are placed on a square grid centred on the field, at
//! least [`START_MARGIN_M`] from every edge, [`START_SPACING_M`] apart while that many fit;
//! a larger fleet gets the largest spacing its grid allows inside the margin (still distinct).
//! All headings are 0.

use drive::Pose2;

/// Distance between neighbouring start positions while the fleet fits, metres.
pub const START_SPACING_M: f64 = 0.5;
/// Smallest distance from a start position to the field's edge, metres.
pub const START_MARGIN_M: f64 = 0.3;

/// `n` distinct start poses, row by row from the lower left, heading 0.
///
/// Field sizes in metres; a non-finite or negative size counts as 0. If the field leaves no
/// room inside the margin in either direction, the robots line up along x through the
/// field's centre at [`START_SPACING_M`] (then not all inside the field: it has no room).
pub fn start_poses(n: usize, field_width_m: f64, field_height_m: f64) -> Vec<Pose2> {
    if n == 0 {
        return Vec::new();
    }
    let width_m = non_negative(field_width_m);
    let height_m = non_negative(field_height_m);
    let usable_width_m = (width_m - 2.0 * START_MARGIN_M).max(0.0);
    let usable_height_m = (height_m - 2.0 * START_MARGIN_M).max(0.0);
    let grid = choose_grid(n, usable_width_m, usable_height_m);

    let center_x_m = width_m / 2.0;
    let center_y_m = height_m / 2.0;
    (0..n)
        .map(|robot_idx| {
            let col = (robot_idx % grid.cols) as f64;
            let row = (robot_idx / grid.cols) as f64;
            Pose2::new(
                center_x_m + (col - (grid.cols - 1) as f64 / 2.0) * grid.spacing_m,
                center_y_m + (row - (grid.rows - 1) as f64 / 2.0) * grid.spacing_m,
                0.0,
            )
        })
        .collect()
}

#[derive(Debug, Clone, Copy)]
struct Grid {
    cols: usize,
    rows: usize,
    spacing_m: f64,
}

fn choose_grid(n: usize, usable_width_m: f64, usable_height_m: f64) -> Grid {
    let cols_fit = (usable_width_m / START_SPACING_M + 1e-9).floor() as usize + 1;
    let rows_fit = (usable_height_m / START_SPACING_M + 1e-9).floor() as usize + 1;
    if cols_fit.saturating_mul(rows_fit) >= n {
        // Nominal spacing: as square as the field allows.
        let mut cols = ((n as f64).sqrt().ceil() as usize).clamp(1, cols_fit);
        let mut rows = n.div_ceil(cols);
        if rows > rows_fit {
            rows = rows_fit;
            cols = n.div_ceil(rows);
        }
        return Grid { cols, rows, spacing_m: START_SPACING_M };
    }
    if usable_width_m <= 0.0 && usable_height_m <= 0.0 {
        return Grid { cols: n, rows: 1, spacing_m: START_SPACING_M };
    }
    // Shrunk spacing: a grid with the field's aspect ratio spread over the usable area.
    let cols = if usable_height_m <= 0.0 {
        n
    } else {
        ((n as f64 * usable_width_m / usable_height_m).sqrt().ceil() as usize).clamp(1, n)
    };
    let rows = n.div_ceil(cols);
    let spacing_for = |extent_m: f64, count: usize| {
        if count > 1 { extent_m / (count - 1) as f64 } else { f64::INFINITY }
    };
    let spacing_m = spacing_for(usable_width_m, cols).min(spacing_for(usable_height_m, rows));
    Grid { cols, rows, spacing_m }
}

fn non_negative(value: f64) -> f64 {
    if value.is_finite() && value > 0.0 { value } else { 0.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn min_pairwise_distance_m(poses: &[Pose2]) -> f64 {
        let mut smallest = f64::INFINITY;
        for (i, a) in poses.iter().enumerate() {
            for b in &poses[i + 1..] {
                smallest = smallest.min((a.position_m() - b.position_m()).norm());
            }
        }
        smallest
    }

    fn assert_inside(poses: &[Pose2], width_m: f64, height_m: f64) {
        for pose in poses {
            assert!(
                pose.x_m >= START_MARGIN_M - 1e-9 && pose.x_m <= width_m - START_MARGIN_M + 1e-9,
                "{pose:?}"
            );
            assert!(
                pose.y_m >= START_MARGIN_M - 1e-9 && pose.y_m <= height_m - START_MARGIN_M + 1e-9,
                "{pose:?}"
            );
            assert_eq!(pose.heading_rad, 0.0);
        }
    }

    #[test]
    fn small_fleets_are_half_a_metre_apart_inside_the_field() {
        for n in 1..=16 {
            let poses = start_poses(n, 3.66, 3.66);
            assert_eq!(poses.len(), n);
            assert_inside(&poses, 3.66, 3.66);
            if n > 1 {
                let spacing = min_pairwise_distance_m(&poses);
                assert!(spacing >= START_SPACING_M - 1e-9, "n = {n}: {spacing}");
            }
        }
    }

    #[test]
    fn a_thousand_robots_shrink_the_grid_but_stay_distinct() {
        let poses = start_poses(1000, 3.66, 3.66);
        assert_eq!(poses.len(), 1000);
        assert_inside(&poses, 3.66, 3.66);
        let spacing = min_pairwise_distance_m(&poses);
        assert!(spacing > 0.05 && spacing < START_SPACING_M, "{spacing}");
    }

    #[test]
    fn narrow_and_degenerate_fields() {
        // 0.6 m wide leaves a single column of room.
        let poses = start_poses(5, 0.6, 3.66);
        assert_inside(&poses, 0.6, 3.66);
        assert!(min_pairwise_distance_m(&poses) >= START_SPACING_M - 1e-9);
        let poses = start_poses(20, 0.6, 3.66);
        assert_inside(&poses, 0.6, 3.66);
        assert!(min_pairwise_distance_m(&poses) > 0.1);
        let poses = start_poses(3, f64::NAN, 0.0);
        assert!(min_pairwise_distance_m(&poses) >= START_SPACING_M - 1e-9);
        assert!(start_poses(0, 3.66, 3.66).is_empty());
    }
}
