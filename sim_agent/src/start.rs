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
//!
//! On a [`Site`] with obstacles or keepout zones, [`site_start_poses`] and
//! [`site_spread_poses`] place the robots in its free space: the same grids laid over the
//! site, every spot where a footprint (with [`START_OBSTACLE_CLEARANCE_M`] round it) does
//! not fit moved to the nearest spot where it does ([`Site::nearest_free`]), or skipped when
//! that spot is taken, robots kept [`MIN_START_CLEARANCE_M`] apart; a site that does not
//! hold the fleet is an error naming it and how many robots fit. On a site with nothing but
//! its wall they are [`start_poses`] and [`spread_poses`] over its bounds.

use std::collections::HashMap;

use drive::Pose2;
use site::Site;

/// Smallest cell of [`spread_poses`], metres: two default footprints (0.46 m each) with the
/// avoidance margins pass between two robots in neighbouring cells with room to spare.
pub const SPREAD_CELL_M: f64 = 1.2;

/// Distance between neighbouring start positions while the fleet fits, metres.
pub const START_SPACING_M: f64 = 0.6;
/// Clearance between a start footprint and the wall, metres.
pub const START_WALL_CLEARANCE_M: f64 = 0.1;
/// Smallest clearance between two start footprints, metres.
pub const MIN_START_CLEARANCE_M: f64 = 0.04;
/// Clearance between a start footprint and the site's wall, obstacles and keepout zones,
/// metres ([`site_start_poses`], [`site_spread_poses`]).
pub const START_OBSTACLE_CLEARANCE_M: f64 = START_WALL_CLEARANCE_M;

/// Why a fleet could not be placed on its site.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlacementError {
    /// The fleet does not fit on a site with nothing but its wall.
    #[error(transparent)]
    Field(#[from] StartError),
    /// The fleet does not fit in the free space of a site with obstacles or keepout zones.
    #[error(
        "{n} robots with {footprint_radius_m} m footprints cannot be placed on site `{site}`: \
         only {fit} fit in its free space ({clearance_m} m clear of the wall, every obstacle \
         and keepout zone, and {MIN_START_CLEARANCE_M} m from each other)"
    )]
    Site {
        /// The site's name.
        site: String,
        /// Robots asked for.
        n: usize,
        /// How many fit.
        fit: usize,
        /// Their footprint radius, m.
        footprint_radius_m: f64,
        /// The clearance each start keeps from the wall, obstacles and keepout zones, m.
        clearance_m: f64,
    },
}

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

/// `n` start poses in the free space of `site` for robots of footprint radius
/// `footprint_radius_m`: a grid centred on the site, [`START_SPACING_M`] apart (or, when
/// too few fit so, footprints [`MIN_START_CLEARANCE_M`] apart), the spots nearest the
/// middle first, each clear of the wall, obstacles and keepout zones by
/// [`START_OBSTACLE_CLEARANCE_M`] (moved to the nearest free spot if need be); row by row
/// from the lower left, heading 0. On a site with nothing but its wall, [`start_poses`].
pub fn site_start_poses(
    n: usize,
    site: &Site,
    footprint_radius_m: f64,
) -> Result<Vec<Pose2>, PlacementError> {
    if !site.has_obstacles() {
        return Ok(start_poses(n, site.width_m(), site.height_m(), footprint_radius_m)?);
    }
    if n == 0 {
        return Ok(Vec::new());
    }
    let nominal_m = nominal_spacing_m(footprint_radius_m);
    let tightest_m = 2.0 * footprint_radius_m + MIN_START_CLEARANCE_M;
    let margin_m = footprint_radius_m + START_OBSTACLE_CLEARANCE_M;
    let mut most = 0;
    for spacing_m in [nominal_m, tightest_m] {
        // The lattice through the site's middle, inside the wall's margin.
        let (cx, cy) = (site.width_m() / 2.0, site.height_m() / 2.0);
        let steps = |half_m: f64| ((half_m - margin_m) / spacing_m + 1e-9).floor().max(-1.0) as i64;
        let (ix, iy) = (steps(cx), steps(cy));
        let mut spots: Vec<(i64, i64)> =
            (-iy..=iy).flat_map(|j| (-ix..=ix).map(move |i| (i, j))).collect();
        spots.sort_by_key(|&(i, j)| (i * i + j * j, j, i));
        let mut placed = Placer::new(site, footprint_radius_m);
        for (i, j) in spots {
            if placed.len() == n {
                break;
            }
            let spot = [cx + i as f64 * spacing_m, cy + j as f64 * spacing_m];
            placed.try_place(spot, (j, i));
        }
        if placed.len() == n {
            let mut poses = placed.into_spots();
            poses.sort_by_key(|(order, _)| *order);
            return Ok(poses.into_iter().map(|(_, p)| Pose2::new(p[0], p[1], 0.0)).collect());
        }
        most = most.max(placed.len());
        if tightest_m >= nominal_m {
            break;
        }
    }
    Err(site_error(site, n, most, footprint_radius_m))
}

/// `n` start poses spread over the free space of `site`: [`spread_poses`]' grid over the
/// site, each cell's middle moved to the nearest free spot if a footprint (with
/// [`START_OBSTACLE_CLEARANCE_M`] round it) does not fit there, and skipped when that spot
/// is taken; a finer grid when too few are left, down to cells of two footprints with
/// [`MIN_START_CLEARANCE_M`]. Heading 0. On a site with nothing but its wall,
/// [`spread_poses`].
pub fn site_spread_poses(
    n: usize,
    site: &Site,
    footprint_radius_m: f64,
) -> Result<Vec<Pose2>, PlacementError> {
    let (width_m, height_m) = (site.width_m(), site.height_m());
    if !site.has_obstacles() {
        return Ok(spread_poses(n, width_m, height_m, footprint_radius_m)?);
    }
    if n == 0 {
        return Ok(Vec::new());
    }
    let smallest_cell_m = 2.0 * (footprint_radius_m + MIN_START_CLEARANCE_M);
    // The spots of a `cols` × `rows` grid over the site that a footprint takes, row by row.
    let attempt = |cols: usize, rows: usize| {
        let (cell_width_m, cell_height_m) = (width_m / cols as f64, height_m / rows as f64);
        let mut placed = Placer::new(site, footprint_radius_m);
        for row in 0..rows {
            for col in 0..cols {
                let spot = [(col as f64 + 0.5) * cell_width_m, (row as f64 + 0.5) * cell_height_m];
                placed.try_place(spot, (row as i64, col as i64));
            }
        }
        placed.into_spots()
    };
    // With spots to spare, every one of `found / n`.
    let pick = |spots: Vec<((i64, i64), [f64; 2])>| {
        let found = spots.len();
        (0..n).map(|k| spots[k * found / n].1).map(|p| Pose2::new(p[0], p[1], 0.0)).collect()
    };
    let mut most = 0;
    let mut cells = n;
    loop {
        let cols = ((cells as f64 * width_m / height_m).sqrt().ceil() as usize).clamp(1, cells);
        let rows = cells.div_ceil(cols);
        if (width_m / cols as f64).min(height_m / rows as f64) < smallest_cell_m {
            break;
        }
        let spots = attempt(cols, rows);
        if spots.len() >= n {
            return Ok(pick(spots));
        }
        most = most.max(spots.len());
        cells = (cells + 1).max((cells as f64 * 1.25).ceil() as usize);
    }
    // The finest grid whose cells are large enough.
    let cols = ((width_m / smallest_cell_m).floor() as usize).max(1);
    let rows = ((height_m / smallest_cell_m).floor() as usize).max(1);
    let spots = attempt(cols, rows);
    if spots.len() >= n {
        return Ok(pick(spots));
    }
    Err(site_error(site, n, most.max(spots.len()), footprint_radius_m))
}

fn site_error(site: &Site, n: usize, fit: usize, footprint_radius_m: f64) -> PlacementError {
    PlacementError::Site {
        site: site.name().to_owned(),
        n,
        fit,
        footprint_radius_m,
        clearance_m: START_OBSTACLE_CLEARANCE_M,
    }
}

/// Start spots taken so far on a site, found by a bucket grid (each spot is checked against
/// the few near it, not all).
struct Placer<'a> {
    site: &'a Site,
    /// The radius that must fit: the footprint with its clearance, m.
    fit_radius_m: f64,
    /// Smallest distance between two spots, m.
    apart_m: f64,
    spots: Vec<((i64, i64), [f64; 2])>,
    buckets: HashMap<(i64, i64), Vec<usize>>,
}

impl<'a> Placer<'a> {
    fn new(site: &'a Site, footprint_radius_m: f64) -> Self {
        Self {
            site,
            fit_radius_m: footprint_radius_m + START_OBSTACLE_CLEARANCE_M,
            apart_m: 2.0 * footprint_radius_m + MIN_START_CLEARANCE_M,
            spots: Vec::new(),
            buckets: HashMap::new(),
        }
    }

    fn len(&self) -> usize {
        self.spots.len()
    }

    fn bucket(&self, spot: [f64; 2]) -> (i64, i64) {
        ((spot[0] / self.apart_m).floor() as i64, (spot[1] / self.apart_m).floor() as i64)
    }

    /// Takes `spot`, or the nearest free spot to it, unless that is too near one taken;
    /// `order` sorts the spots taken.
    fn try_place(&mut self, spot: [f64; 2], order: (i64, i64)) {
        let free = match self.site.fits(spot, self.fit_radius_m) {
            Ok(()) => spot,
            Err(_) => match self.site.nearest_free(spot, self.fit_radius_m) {
                Some(free) if self.site.fits(free, self.fit_radius_m).is_ok() => free,
                _ => return,
            },
        };
        let (bx, by) = self.bucket(free);
        for nx in bx - 1..=bx + 1 {
            for ny in by - 1..=by + 1 {
                let near = self.buckets.get(&(nx, ny)).into_iter().flatten();
                for &other in near {
                    let taken = self.spots[other].1;
                    if (taken[0] - free[0]).hypot(taken[1] - free[1]) < self.apart_m {
                        return;
                    }
                }
            }
        }
        self.buckets.entry((bx, by)).or_default().push(self.spots.len());
        self.spots.push((order, free));
    }

    /// The spots taken, in the order they were taken.
    fn into_spots(self) -> Vec<((i64, i64), [f64; 2])> {
        self.spots
    }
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

    fn example_site(name: &str) -> Site {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../examples/sites")
            .join(format!("{name}.yaml"));
        site::load(&path).expect("example site")
    }

    fn assert_in_free_space(poses: &[Pose2], site: &Site) {
        for pose in poses {
            let fits = site.fits([pose.x_m, pose.y_m], RADIUS_M + START_OBSTACLE_CLEARANCE_M);
            assert_eq!(fits, Ok(()), "{pose:?} on {}", site.name());
            assert_eq!(pose.heading_rad, 0.0);
        }
        if poses.len() > 1 {
            let spacing = min_pairwise_distance_m(poses);
            assert!(spacing >= 2.0 * RADIUS_M + MIN_START_CLEARANCE_M - 1e-9, "{spacing}");
        }
    }

    #[test]
    fn fleets_start_in_the_free_space_of_sites_with_obstacles() {
        for name in ["vex_field", "warehouse", "lab"] {
            let site = example_site(name);
            assert!(site.has_obstacles());
            for n in [1, 2, 4, 9, 12] {
                let packed = site_start_poses(n, &site, RADIUS_M).expect("packed");
                assert_eq!(packed.len(), n, "{name}");
                assert_in_free_space(&packed, &site);
                let spread = site_spread_poses(n, &site, RADIUS_M).expect("spread");
                assert_eq!(spread.len(), n, "{name}");
                assert_in_free_space(&spread, &site);
            }
        }
        // The warehouse holds a large fleet in its aisles, either way.
        let warehouse = example_site("warehouse");
        for poses in [
            site_start_poses(300, &warehouse, RADIUS_M).expect("packed"),
            site_spread_poses(300, &warehouse, RADIUS_M).expect("spread"),
        ] {
            assert_eq!(poses.len(), 300);
            assert_in_free_space(&poses, &warehouse);
        }
    }

    #[test]
    fn a_site_too_small_for_the_fleet_says_how_many_fit() {
        let site = example_site("vex_field");
        for place in [site_start_poses, site_spread_poses] {
            let error = place(60, &site, RADIUS_M).expect_err("too many");
            let PlacementError::Site { ref site, n, fit, .. } = error else { panic!("{error:?}") };
            assert_eq!((site.as_str(), n), ("vex-field", 60));
            assert!(fit > 4 && fit < 60, "{fit}");
            let message = error.to_string();
            println!("{message}");
            assert!(
                message.contains("site `vex-field`")
                    && message.contains(&format!("only {fit} fit")),
                "{message}"
            );
            // As many as it says fit, fit.
            let poses = place(fit, &example_site("vex_field"), RADIUS_M);
            assert!(poses.is_ok(), "{fit}: {poses:?}");
        }
        assert_eq!(site_start_poses(0, &site, RADIUS_M), Ok(Vec::new()));
        // A site with nothing but its wall is the plain field, its errors too.
        let bare = Site::rectangle("bare", 3.66, 3.66).expect("site");
        assert_eq!(
            site_start_poses(9, &bare, RADIUS_M),
            Ok(start_poses(9, 3.66, 3.66, RADIUS_M).expect("fits"))
        );
        assert_eq!(
            site_spread_poses(9, &bare, RADIUS_M),
            Ok(spread_poses(9, 3.66, 3.66, RADIUS_M).expect("fits"))
        );
        let error = site_start_poses(1000, &bare, RADIUS_M).expect_err("too many");
        assert!(matches!(error, PlacementError::Field(StartError { n: 1000, .. })), "{error:?}");
    }

    #[test]
    fn large_footprints_get_more_room() {
        let poses = start_poses(4, 3.66, 3.66, 0.4).expect("fits");
        assert!(min_pairwise_distance_m(&poses) >= 0.8 + 2.0 * MIN_START_CLEARANCE_M - 1e-9);
    }
}
