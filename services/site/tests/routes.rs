//! Routes round obstacles: every leg is free by the exact geometry, and the route is at most
//! 1.05× the shortest any-angle path, which a visibility graph gives independently.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use site::geometry::{Point, distance_m, segments_intersect};
use site::{Named, Planner, Polygon, Site};

const RADIUS_M: f64 = 0.245;
/// A gap must leave a footprint this much to spare to be routed through, m: the clearance
/// field is conservative by half a cell's diagonal, and its cells' centres lie up to half a
/// cell off a gap's middle (at 5 cm cells, 6 cm in all).
const SQUEEZE_M: f64 = 0.061;

/// Rectangles `[x0, y0, x1, y1]` as a site.
fn site_of(width_m: f64, height_m: f64, rects: &[[f64; 4]]) -> Site {
    let obstacles = rects
        .iter()
        .enumerate()
        .map(|(k, r)| Named {
            name: format!("box-{k}"),
            polygon: Polygon::rectangle(r[0], r[1], r[2], r[3]).expect("rectangle"),
        })
        .collect();
    Site::build("test".into(), Some([width_m, height_m]), None, obstacles, vec![], vec![])
        .expect("site")
}

/// The shortest path outside every rectangle grown by `radius_m` (mitered corners, a subset
/// of the free space) and `radius_m` inside the wall: Dijkstra on the visibility graph of the
/// grown corners. `None` when the target cannot be reached.
fn visibility_shortest_m(
    width_m: f64,
    height_m: f64,
    rects: &[[f64; 4]],
    radius_m: f64,
    from: Point,
    to: Point,
) -> Option<f64> {
    let grow = radius_m + 1e-6;
    let grown: Vec<[f64; 4]> =
        rects.iter().map(|r| [r[0] - grow, r[1] - grow, r[2] + grow, r[3] + grow]).collect();
    let inside_wall = |p: Point| {
        p[0] >= radius_m
            && p[1] >= radius_m
            && p[0] <= width_m - radius_m
            && p[1] <= height_m - radius_m
    };
    let mut nodes = vec![from, to];
    for r in &grown {
        for corner in [[r[0], r[1]], [r[2], r[1]], [r[2], r[3]], [r[0], r[3]]] {
            let strictly_outside = grown.iter().all(|g| {
                !(corner[0] > g[0] + 1e-9
                    && corner[0] < g[2] - 1e-9
                    && corner[1] > g[1] + 1e-9
                    && corner[1] < g[3] - 1e-9)
            });
            if inside_wall(corner) && strictly_outside {
                nodes.push(corner);
            }
        }
    }
    // A segment is visible when it does not pass through a grown rectangle's interior
    // (the rectangle shrunk by a hair: grazing a corner or running along a side is fine).
    let visible = |a: Point, b: Point| {
        grown.iter().all(|g| {
            let s = [g[0] + 1e-7, g[1] + 1e-7, g[2] - 1e-7, g[3] - 1e-7];
            let inside = |p: Point| p[0] > s[0] && p[0] < s[2] && p[1] > s[1] && p[1] < s[3];
            let corners = [[s[0], s[1]], [s[2], s[1]], [s[2], s[3]], [s[0], s[3]]];
            !(inside(a)
                || inside(b)
                || (0..4).any(|k| segments_intersect(a, b, corners[k], corners[(k + 1) % 4])))
        })
    };
    let n = nodes.len();
    let mut best = vec![f64::INFINITY; n];
    let mut done = vec![false; n];
    best[0] = 0.0;
    for _ in 0..n {
        let (u, _) = (0..n)
            .filter(|i| !done[*i])
            .map(|i| (i, best[i]))
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        if !best[u].is_finite() {
            return None;
        }
        if u == 1 {
            return Some(best[1]);
        }
        done[u] = true;
        for v in 0..n {
            if !done[v] && visible(nodes[u], nodes[v]) {
                let d = best[u] + distance_m(nodes[u], nodes[v]);
                if d < best[v] {
                    best[v] = d;
                }
            }
        }
    }
    None
}

fn check_route(site: &Site, route: &site::Route, from: Point, to: Point) {
    assert_eq!(route.points.first(), Some(&from));
    assert_eq!(route.points.last(), Some(&to));
    for pair in route.points.windows(2) {
        assert!(
            site.segment_free(pair[0], pair[1], RADIUS_M),
            "leg {pair:?} of {:?}",
            route.points
        );
    }
}

#[test]
fn a_target_behind_a_shelf_row_is_reached_round_its_end() {
    // A shelf row across most of the site; the target right behind it.
    let rects = [[1.0, 4.0, 9.0, 5.0]];
    let site = site_of(10.0, 10.0, &rects);
    let (from, to) = ([5.0, 2.0], [5.0, 7.0]);
    let route = Planner::default().plan(&site, from, to, RADIUS_M).expect("route");
    check_route(&site, &route, from, to);
    assert!(route.points.len() >= 3, "it bends: {:?}", route.points);
    let corner = route.points[1];
    assert!(corner[0] < 1.0 || corner[0] > 9.0, "round an end of the row: {corner:?}");
    let shortest =
        visibility_shortest_m(10.0, 10.0, &rects, RADIUS_M, from, to).expect("reference");
    let ratio = route.length_m() / shortest;
    println!(
        "behind the shelf: route {:.3} m, shortest {shortest:.3} m, ratio {ratio:.4}",
        route.length_m()
    );
    assert!(ratio <= 1.05, "ratio {ratio}");
}

#[test]
fn random_sites_get_free_routes_within_five_per_cent_of_the_shortest() {
    check_random_sites(0..60, 6.0..14.0, 3..12, 150);
}

/// Sites over 25 × 25 m search on sparser nodes first (see `site::field`): the same bound.
#[test]
fn large_random_sites_get_free_routes_within_five_per_cent_of_the_shortest() {
    check_random_sites(100..112, 26.0..34.0, 20..40, 30);
}

fn check_random_sites(
    seeds: std::ops::Range<u64>,
    side_m: std::ops::Range<f64>,
    boxes: std::ops::Range<usize>,
    at_least: usize,
) {
    let mut worst: f64 = 0.0;
    let mut planned = 0;
    let mut squeezed = 0;
    let mut planner = Planner::default();
    for seed in seeds {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (w, h): (f64, f64) =
            (rng.random_range(side_m.clone()), rng.random_range(side_m.clone()));
        let rects: Vec<[f64; 4]> = (0..rng.random_range(boxes.clone()))
            .map(|_| {
                let (x, y): (f64, f64) =
                    (rng.random_range(0.5..w - 1.0), rng.random_range(0.5..h - 1.0));
                let (dx, dy): (f64, f64) = (rng.random_range(0.2..3.0), rng.random_range(0.2..3.0));
                [x, y, (x + dx).min(w - 0.1), (y + dy).min(h - 0.1)]
            })
            .collect();
        let site = site_of(w, h, &rects);
        for _ in 0..5 {
            let pick = |rng: &mut ChaCha8Rng| loop {
                let p = [rng.random_range(0.0..w), rng.random_range(0.0..h)];
                if site.fits(p, RADIUS_M + 0.02).is_ok() {
                    return p;
                }
            };
            let (from, to) = (pick(&mut rng), pick(&mut rng));
            let reference = visibility_shortest_m(w, h, &rects, RADIUS_M, from, to);
            // The field is conservative (see SQUEEZE_M): a gap that leaves
            // the footprint less spare than that may be missed. Such a case must have a
            // roomier shortest path (the footprint grown by that much) the route matches.
            let roomier = || visibility_shortest_m(w, h, &rects, RADIUS_M + SQUEEZE_M, from, to);
            match (planner.plan(&site, from, to, RADIUS_M), reference) {
                (Ok(route), Some(shortest)) => {
                    check_route(&site, &route, from, to);
                    let mut ratio = route.length_m() / shortest.max(1e-9);
                    if ratio > 1.05 {
                        squeezed += 1;
                        let roomy = roomier().unwrap_or(f64::INFINITY);
                        assert!(
                            route.length_m() <= 1.05 * roomy,
                            "seed {seed}: {ratio} ({:?} vs {shortest}, {roomy} with room)",
                            route.points
                        );
                        ratio = route.length_m() / roomy;
                    }
                    worst = worst.max(ratio);
                    planned += 1;
                }
                (Ok(route), None) => check_route(&site, &route, from, to),
                (Err(_), Some(shortest)) => {
                    squeezed += 1;
                    assert!(
                        roomier().is_none(),
                        "seed {seed}: no route, but {shortest} m exists with room"
                    );
                }
                (Err(_), None) => {}
            }
        }
    }
    println!(
        "{planned} routes; worst ratio to the visibility graph's shortest: {worst:.4}; \
         {squeezed} through gaps within {SQUEEZE_M} m of the footprint"
    );
    assert!(squeezed * 20 < planned, "{squeezed} of {planned}");
    assert!(planned > at_least, "{planned}");
}
