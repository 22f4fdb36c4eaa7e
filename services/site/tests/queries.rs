//! A site's questions against hand-computed answers: what a footprint overlaps, clearance,
//! free segments, the nearest free point, speed limits and caps, penetrations, ORCA
//! outlines and the API's view.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use site::geometry::{Point, distance_m};
use site::{BlockedBy, Named, OccupancyGrid, Penetration, Polygon, Site, SpeedZone};

const RADIUS_M: f64 = 0.23;

fn close(actual: f64, expected: f64) -> bool {
    (actual - expected).abs() < 1e-9
}

fn assert_close(actual: f64, expected: f64, what: &str) {
    assert!(close(actual, expected), "{what}: {actual} ≠ {expected}");
}

fn rect(name: &str, x0: f64, y0: f64, x1: f64, y1: f64) -> Named {
    Named { name: name.to_owned(), polygon: Polygon::rectangle(x0, y0, x1, y1).expect("rect") }
}

fn zone(name: &str, limit: f64, x0: f64, y0: f64, x1: f64, y1: f64) -> SpeedZone {
    SpeedZone { area: rect(name, x0, y0, x1, y1), max_speed_m_per_s: limit }
}

/// 10 × 6 m: a box, a wedge (given clockwise), a dock robots keep out of, two speed zones
/// that overlap.
fn test_site() -> Site {
    let wedge = Named {
        name: "wedge".into(),
        polygon: Polygon::new(vec![[6.0, 1.0], [7.0, 2.5], [8.0, 1.0]]).expect("wedge"),
    };
    Site::build(
        "queries".into(),
        Some([10.0, 6.0]),
        None,
        vec![rect("box", 2.0, 2.0, 4.0, 3.0), wedge],
        vec![rect("dock", 8.5, 4.5, 10.0, 6.0)],
        vec![zone("slow", 0.3, 0.0, 4.0, 3.0, 6.0), zone("slower", 0.2, 2.0, 4.0, 5.0, 6.0)],
    )
    .expect("site")
}

/// A site that is all grid, `cols × rows` cells of `res` m: `blocked` lists the occupied
/// cells `(col, row)`.
fn grid_site(cols: usize, rows: usize, res: f64, blocked: &[(usize, usize)]) -> Site {
    let mut cells = vec![0i8; cols * rows];
    for &(col, row) in blocked {
        cells[row * cols + col] = 100;
    }
    let grid = OccupancyGrid { resolution_m: res, width: cols, height: rows, cells };
    Site::build("grid".into(), None, Some((grid, [0.0, 0.0])), vec![], vec![], vec![])
        .expect("grid site")
}

#[test]
fn fits_names_what_a_footprint_overlaps() {
    let site = test_site();
    assert_eq!(site.fits([5.0, 1.0], RADIUS_M), Ok(()));
    let cases: [(Point, BlockedBy, f64, &str); 6] = [
        ([3.0, 1.85], BlockedBy::Obstacle("box".into()), 0.15, "obstacle `box`"),
        ([3.0, 2.5], BlockedBy::Obstacle("box".into()), 0.0, "obstacle `box`"),
        ([7.0, 0.9], BlockedBy::Obstacle("wedge".into()), 0.1, "obstacle `wedge`"),
        ([9.5, 4.4], BlockedBy::Keepout("dock".into()), 0.1, "keepout zone `dock`"),
        ([0.1, 1.0], BlockedBy::Wall, 0.1, "the wall"),
        ([-0.5, 1.0], BlockedBy::Wall, 0.0, "the wall"),
    ];
    for (point, by, distance, named) in cases {
        let blocked = site.fits(point, RADIUS_M).expect_err("blocked");
        assert_eq!(blocked.by, by, "at {point:?}");
        assert!(close(blocked.distance_m, distance), "at {point:?}: {blocked:?}");
        assert_eq!([blocked.x_m, blocked.y_m, blocked.radius_m], [point[0], point[1], RADIUS_M]);
        let message = blocked.to_string();
        assert!(message.contains(named), "{message}");
        assert!(message.contains("0.230 m"), "{message}");
    }
    // Of two things overlapped, the nearer is named: the box 0.1 m away, the wall 1.9 m.
    let blocked = site.fits([1.9, 2.5], 2.0).expect_err("blocked");
    assert_eq!(blocked.by, BlockedBy::Obstacle("box".into()));
    // A footprint just touching is not blocked; a hair more is.
    assert_eq!(site.fits([3.0, 1.75], 0.25 - 1e-9), Ok(()));
    assert!(site.fits([3.0, 1.75], 0.25 + 1e-9).is_err());
    // Speed zones do not block.
    assert_eq!(site.fits([1.0, 5.0], RADIUS_M), Ok(()));
}

#[test]
fn fits_on_a_grid_names_the_map() {
    let site = grid_site(20, 20, 0.1, &[(10, 10)]);
    let blocked = site.fits([1.05, 0.9], RADIUS_M).expect_err("blocked");
    assert_eq!(blocked.by, BlockedBy::Grid);
    assert_close(blocked.distance_m, 0.1, "below the cell");
    assert!(blocked.to_string().contains("an occupied cell of the map"), "{blocked}");
    assert_eq!(site.fits([1.05, 0.7], RADIUS_M), Ok(()));
    // Unknown cells block as occupied ones do.
    let mut grid = site.grid().expect("grid").clone();
    grid.cells[10 * 20 + 10] = -1;
    let unknown = Site::build("u".into(), None, Some((grid, [0.0, 0.0])), vec![], vec![], vec![])
        .expect("site");
    assert_eq!(unknown.fits([1.05, 0.9], RADIUS_M).map_err(|b| b.by), Err(BlockedBy::Grid));
}

#[test]
fn clearance_matches_hand_computed_values() {
    let site = test_site();
    let cases: [(Point, f64, &str); 9] = [
        ([1.0, 1.0], 1.0, "the wall at x = 0 and y = 0 (the box is √2 m off)"),
        ([3.0, 1.5], 0.5, "below the box"),
        ([4.5, 3.5], 0.5f64.sqrt(), "off the box's corner"),
        ([3.0, 2.5], 0.0, "inside the box"),
        ([-0.5, 3.0], -0.5, "outside the wall"),
        ([9.0, 4.0], 0.5, "below the dock"),
        ([7.0, 0.7], 0.3, "below the wedge's base"),
        ([7.0, 3.0], 0.5, "above the wedge's apex (7, 2.5)"),
        // Off its side from (6, 1) to (7, 2.5): |(1, 1.5) × (0, 1)| / |(1, 1.5)|.
        ([6.0, 2.0], 1.0 / 3.25f64.sqrt(), "off the wedge's slanted side"),
    ];
    for (point, expected, what) in cases {
        assert_close(site.clearance_m(point), expected, what);
    }
    // The grid: the distance to the nearest blocked cell's edge.
    let grid = grid_site(40, 40, 0.1, &[(10, 10)]);
    assert_close(grid.clearance_m([1.05, 0.6]), 0.4, "below the cell");
    assert_close(grid.clearance_m([1.5, 1.5]), 0.4f64.hypot(0.4), "off its corner");
    assert_close(grid.clearance_m([1.05, 1.05]), 0.0, "inside it");
}

#[test]
fn segment_free_checks_the_whole_sweep() {
    let site = test_site();
    assert!(site.segment_free([1.0, 1.5], [5.0, 1.5], RADIUS_M), "0.5 m under the box");
    assert!(!site.segment_free([1.0, 1.8], [5.0, 1.8], RADIUS_M), "0.2 m under it");
    assert!(site.segment_free([1.0, 1.8], [5.0, 1.8], 0.19), "a smaller footprint passes");
    assert!(!site.segment_free([1.0, 2.5], [5.0, 2.5], 0.01), "through the box");
    assert!(!site.segment_free([0.1, 1.0], [1.0, 1.0], RADIUS_M), "starts at the wall");
    assert!(!site.segment_free([1.0, 1.0], [1.0, 5.9], RADIUS_M), "ends at the wall");
    assert!(!site.segment_free([7.0, 4.3], [9.7, 4.3], RADIUS_M), "0.2 m under the dock");
    assert!(site.segment_free([7.0, 4.2], [8.2, 4.2], RADIUS_M), "short of the dock");
    // Diagonally past the box's corner (4, 3): the line x + y = 7.5 passes √2 / 4 m off.
    assert!(site.segment_free([3.5, 4.0], [5.5, 2.0], 0.35));
    assert!(!site.segment_free([3.5, 4.0], [5.5, 2.0], 0.36));
    // A zero-length segment is a fit.
    assert!(site.segment_free([5.0, 1.0], [5.0, 1.0], RADIUS_M));
    // Speed zones do not block.
    assert!(site.segment_free([0.5, 5.0], [4.5, 5.0], RADIUS_M));
    // On a grid, within the sampling's reach of a cell's edge.
    let grid = grid_site(40, 20, 0.1, &[(20, 10)]);
    assert!(grid.segment_free([0.5, 0.7], [3.5, 0.7], RADIUS_M), "0.3 m under the cell");
    assert!(!grid.segment_free([0.5, 0.9], [3.5, 0.9], RADIUS_M), "0.1 m under it");
    assert!(!grid.segment_free([2.05, 0.5], [2.05, 1.5], 0.01), "through it");
}

#[test]
fn nearest_free_returns_a_fitting_point_near_the_asked_one() {
    let site = test_site();
    assert_eq!(site.nearest_free([5.0, 1.0], RADIUS_M), Some([5.0, 1.0]), "already fits");
    // Inside the box, near its bottom edge: the nearest fit is 0.23 m below it, 0.43 m away.
    let asked = [3.0, 2.2];
    let found = site.nearest_free(asked, RADIUS_M).expect("a free point");
    assert!(site.fits(found, RADIUS_M).is_ok(), "{found:?}");
    assert!(found[1] < 2.0, "below the box: {found:?}");
    assert!(distance_m(found, asked) <= 0.43 + 0.1, "{found:?}");
    // Outside the wall.
    let asked = [-1.0, 1.0];
    let found = site.nearest_free(asked, RADIUS_M).expect("a free point");
    assert!(site.fits(found, RADIUS_M).is_ok(), "{found:?}");
    assert!(distance_m(found, [RADIUS_M, 1.0]) <= 0.1, "{found:?}");
    // Nowhere fits.
    let tiny = Site::rectangle("tiny", 1.0, 1.0).expect("site");
    assert_eq!(tiny.nearest_free([0.5, 0.5], 0.6), None);
}

/// Wherever it is asked from, and on sites whose sides are not whole cells, the point
/// `nearest_free` gives fits.
#[test]
fn nearest_free_always_fits_on_sites_of_any_size() {
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let sites = [
        Site::vex_field(),
        Site::build(
            "odd".into(),
            Some([7.03, 4.98]),
            None,
            vec![rect("a", 1.0, 1.0, 2.02, 3.97), rect("b", 3.01, 0.0, 3.5, 2.5)],
            vec![rect("k", 5.0, 3.0, 7.03, 4.98)],
            vec![],
        )
        .expect("site"),
        test_site(),
    ];
    for site in &sites {
        let (w, h) = (site.width_m(), site.height_m());
        for _ in 0..400 {
            let asked = [rng.random_range(-0.5..w + 0.5), rng.random_range(-0.5..h + 0.5)];
            let radius = rng.random_range(0.05..0.45);
            let Some(found) = site.nearest_free(asked, radius) else {
                panic!("{}: nothing fits {radius} near {asked:?}", site.name());
            };
            assert!(
                site.fits(found, radius).is_ok(),
                "{}: nearest_free({asked:?}, {radius}) = {found:?}: {:?}",
                site.name(),
                site.fits(found, radius)
            );
            if site.fits(asked, radius).is_ok() {
                assert_eq!(found, asked);
            }
        }
    }
}

#[test]
fn speed_limits_and_the_braking_curve() {
    let site = test_site();
    assert_eq!(site.speed_limit_m_per_s([1.0, 5.0]), Some(0.3));
    assert_eq!(site.speed_limit_m_per_s([2.5, 5.0]), Some(0.2), "the lower of two");
    assert_eq!(site.speed_limit_m_per_s([4.0, 5.0]), Some(0.2));
    assert_eq!(site.speed_limit_m_per_s([3.0, 4.0]), Some(0.2), "the boundary is inside");
    assert_eq!(site.speed_limit_m_per_s([1.0, 1.0]), None);
    // √(limit² + 2·a·d), the lowest over the zones.
    let a = 0.5;
    let cap = site.speed_cap_m_per_s([7.0, 5.0], a).expect("zones");
    let slower = (0.2f64.powi(2) + 2.0 * a * 2.0).sqrt();
    let slow = (0.3f64.powi(2) + 2.0 * a * 4.0).sqrt();
    assert_close(cap, slower.min(slow), "2 m from `slower`, 4 m from `slow`");
    // Diagonally off a zone's corner: `slower` (5, 4) is 5 m from (8, 0).
    let cap = site.speed_cap_m_per_s([8.0, 0.0], 0.8).expect("zones");
    assert_close(cap, (0.04f64 + 2.0 * 0.8 * 5.0).sqrt(), "off the corner");
    // Inside a zone the cap is at most its limit.
    assert_close(site.speed_cap_m_per_s([1.0, 5.0], a).expect("zones"), 0.3, "inside `slow`");
    // Without braking (or a negative deceleration) the cap is the lowest limit anywhere.
    assert_close(site.speed_cap_m_per_s([9.0, 1.0], 0.0).expect("zones"), 0.2, "no braking");
    assert_close(site.speed_cap_m_per_s([9.0, 1.0], -1.0).expect("zones"), 0.2, "negative");
    let plain = Site::rectangle("plain", 5.0, 5.0).expect("site");
    assert_eq!(plain.speed_cap_m_per_s([1.0, 1.0], a), None);
    assert_eq!(plain.speed_limit_m_per_s([1.0, 1.0]), None);
}

fn only(out: &[Penetration]) -> &Penetration {
    assert_eq!(out.len(), 1, "{out:?}");
    &out[0]
}

fn assert_penetration(p: &Penetration, point: Point, normal: Point, depth: f64) {
    assert_eq!(p.obstacle.as_deref(), Some("box"), "{p:?}");
    assert!(distance_m(p.point_m, point) < 1e-9, "point: {p:?}");
    assert!(distance_m(p.normal, normal) < 1e-9, "normal: {p:?}");
    assert_close(p.depth_m, depth, &format!("depth of {p:?}"));
}

#[test]
fn penetrations_give_depth_and_normal_out_of_the_obstacle() {
    let site = test_site();
    let mut out = vec![Penetration {
        obstacle: Some("stale".into()),
        point_m: [0.0, 0.0],
        normal: [1.0, 0.0],
        depth_m: 1.0,
    }];
    // Pressed into the box's bottom from outside.
    site.penetrations([3.0, 1.9], RADIUS_M, &mut out);
    assert_penetration(only(&out), [3.0, 2.0], [0.0, -1.0], RADIUS_M - 0.1);
    // Its centre inside, 0.1 m above the bottom edge: out the bottom, 0.33 m deep.
    site.penetrations([3.0, 2.1], RADIUS_M, &mut out);
    assert_penetration(only(&out), [3.0, 2.0], [0.0, -1.0], RADIUS_M + 0.1);
    // Inside, nearer the right edge.
    site.penetrations([3.95, 2.5], RADIUS_M, &mut out);
    assert_penetration(only(&out), [4.0, 2.5], [1.0, 0.0], RADIUS_M + 0.05);
    // Off a corner: along the diagonal.
    site.penetrations([4.1, 3.1], RADIUS_M, &mut out);
    let s = std::f64::consts::FRAC_1_SQRT_2;
    assert_penetration(only(&out), [4.0, 3.0], [s, s], RADIUS_M - 0.1 * 2f64.sqrt());
    // Its centre exactly on an edge: out through that edge, a radius deep.
    site.penetrations([2.0, 2.5], RADIUS_M, &mut out);
    assert_penetration(only(&out), [2.0, 2.5], [-1.0, 0.0], RADIUS_M);
    site.penetrations([3.0, 3.0], RADIUS_M, &mut out);
    assert_penetration(only(&out), [3.0, 3.0], [0.0, 1.0], RADIUS_M);
    // Touching is not pressing; keepout zones and the wall are not solid.
    site.penetrations([3.0, 1.75], 0.25, &mut out);
    assert!(out.is_empty(), "{out:?}");
    site.penetrations([9.5, 5.5], RADIUS_M, &mut out);
    assert!(out.is_empty(), "keepout: {out:?}");
    site.penetrations([0.1, 0.1], RADIUS_M, &mut out);
    assert!(out.is_empty(), "wall: {out:?}");
    // A grid cell: no name, the cell's nearest point.
    let grid = grid_site(20, 20, 0.1, &[(10, 10)]);
    grid.penetrations([1.05, 0.9], RADIUS_M, &mut out);
    let p = only(&out);
    assert_eq!(p.obstacle, None);
    assert!(distance_m(p.point_m, [1.05, 1.0]) < 1e-9, "{p:?}");
    assert!(distance_m(p.normal, [0.0, -1.0]) < 1e-9, "{p:?}");
    assert_close(p.depth_m, RADIUS_M - 0.1, "grid depth");
}

fn signed_area(vertices: &[Point]) -> f64 {
    let n = vertices.len();
    0.5 * (0..n)
        .map(|i| {
            let (a, b) = (vertices[i], vertices[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
}

#[test]
fn outlines_are_counter_clockwise_polygons_and_open_grid_edges() {
    let site = test_site();
    let outlines = site.outlines();
    assert_eq!(outlines.len(), 3, "box, wedge, dock; no wall, no speed zone");
    for (outline, expected_area) in outlines.iter().zip([2.0, 1.5, 1.5 * 1.5]) {
        assert!(outline.closed);
        assert_close(signed_area(&outline.vertices), expected_area, "counter-clockwise area");
    }
    // The wedge was given clockwise.
    assert_eq!(outlines[1].vertices.len(), 3);
    assert_eq!((outlines[0].min, outlines[0].max), ([2.0, 2.0], [4.0, 3.0]));
    assert!(outlines[0].near([4.5, 2.5], 0.5) && !outlines[0].near([4.6, 2.5], 0.5));
    // A grid: a 2 × 1 block of cells gives its four sides, merged, open, each directed with
    // the blocked side on its left (round the block counter-clockwise).
    let grid = grid_site(6, 6, 0.5, &[(2, 3), (3, 3)]);
    let mut segments = grid_segments(&grid);
    segments.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
    assert_eq!(
        segments,
        vec![
            [[1.0, 1.5], [2.0, 1.5]],
            [[1.0, 2.0], [1.0, 1.5]],
            [[2.0, 1.5], [2.0, 2.0]],
            [[2.0, 2.0], [1.0, 2.0]],
        ]
    );
    // Random grids: every boundary between a blocked and a free cell is covered once, with
    // the blocked cell on the left.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..20 {
        let (cols, rows) = (rng.random_range(1..12), rng.random_range(1..12));
        let blocked: Vec<(usize, usize)> = (0..cols * rows)
            .filter(|_| rng.random_bool(0.3))
            .map(|i| (i % cols, i / cols))
            .collect();
        let site = grid_site(cols, rows, 0.5, &blocked);
        let is_blocked = |p: Point| {
            p[0] >= 0.0
                && p[1] >= 0.0
                && blocked.contains(&((p[0] / 0.5) as usize, (p[1] / 0.5) as usize))
                && p[0] < cols as f64 * 0.5
                && p[1] < rows as f64 * 0.5
        };
        let mut unit_edges = 0;
        for [a, b] in grid_segments(&site) {
            let length = distance_m(a, b);
            let along = [(b[0] - a[0]) / length, (b[1] - a[1]) / length];
            assert!(along[0] == 0.0 || along[1] == 0.0, "axis-aligned: {a:?} → {b:?}");
            let steps = (length / 0.5).round() as usize;
            for k in 0..steps {
                let t = (k as f64 + 0.5) * 0.5;
                let mid = [a[0] + t * along[0], a[1] + t * along[1]];
                let left = [mid[0] - 0.25 * along[1], mid[1] + 0.25 * along[0]];
                let right = [mid[0] + 0.25 * along[1], mid[1] - 0.25 * along[0]];
                assert!(is_blocked(left) && !is_blocked(right), "{a:?} → {b:?} at {mid:?}");
                unit_edges += 1;
            }
        }
        // Count the blocked/free boundaries directly (outside the grid is free).
        let mut expected = 0;
        for &(col, row) in &blocked {
            let center = [(col as f64 + 0.5) * 0.5, (row as f64 + 0.5) * 0.5];
            for step in [[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5]] {
                if !is_blocked([center[0] + step[0], center[1] + step[1]]) {
                    expected += 1;
                }
            }
        }
        assert_eq!(unit_edges, expected, "{cols} × {rows}: {blocked:?}");
    }
}

fn grid_segments(site: &Site) -> Vec<[Point; 2]> {
    site.outlines()
        .iter()
        .map(|outline| {
            assert!(!outline.closed, "{outline:?}");
            assert_eq!(outline.vertices.len(), 2, "{outline:?}");
            [outline.vertices[0], outline.vertices[1]]
        })
        .collect()
}

#[test]
fn the_view_round_trips_polygons_and_the_grid() {
    let site = test_site();
    let view = site.view();
    assert_eq!(view.name, "queries");
    assert_eq!((view.width_m, view.height_m), (10.0, 6.0));
    let names: Vec<&str> = view.obstacles.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["box", "wedge"]);
    for (shown, area) in view.obstacles.iter().zip(site.obstacles()) {
        assert_eq!(shown.polygon, area.polygon.vertices());
        assert!(signed_area(&shown.polygon) > 0.0, "counter-clockwise");
    }
    assert_eq!(view.keepout.len(), 1);
    assert_eq!(view.keepout[0].polygon, site.keepout()[0].polygon.vertices());
    let zones: Vec<(&str, f64)> =
        view.speed_zones.iter().map(|z| (z.name.as_str(), z.max_speed_m_per_s)).collect();
    assert_eq!(zones, [("slow", 0.3), ("slower", 0.2)]);
    assert_eq!(view.grid, None);
    assert_eq!(view.map_origin_m, [0.0, 0.0]);
    // A grid (with unknown cells) and a map origin.
    let mut cells = vec![0i8; 7 * 5];
    cells[3] = 100;
    cells[8..12].fill(-1);
    cells[34] = 100;
    let grid = OccupancyGrid { resolution_m: 0.25, width: 7, height: 5, cells };
    let site = Site::build(
        "map".into(),
        None,
        Some((grid.clone(), [-2.0, -1.0])),
        vec![rect("crate", 0.5, 0.5, 1.0, 1.0)],
        vec![],
        vec![],
    )
    .expect("site");
    let view = site.view();
    let shown = view.grid.as_ref().expect("grid");
    assert_eq!((shown.width, shown.height, shown.resolution_m), (7, 5, 0.25));
    assert_eq!(shown.origin_m, [0.0, 0.0]);
    assert_eq!(shown.cells(), Some(grid.cells));
    assert_eq!(view.map_origin_m, [-2.0, -1.0]);
    assert_eq!((view.width_m, view.height_m), (1.75, 1.25));
    assert_eq!(view.obstacles[0].polygon, site.obstacles()[0].polygon.vertices());
}
