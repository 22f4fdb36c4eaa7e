//! Route planning on a large site (issue 26), network-free:
//! - a 50 × 50 m warehouse as polygons: four banks of shelf rows (10 m long, 1 m deep, 1.6 m
//!   aisles) with 2 m cross-aisles between the banks and pillars in them, its clearance field
//!   at 5 cm cells built once (the precomputation, timed);
//! - the same shelves as a Nav2-style occupancy grid (1000 × 1000 cells of 5 cm, built in
//!   memory, `Site::build` with an `OccupancyGrid`), so grid sites are measured too;
//! - on each, 500 seeded random start/target pairs where a footprint of radius 0.245 m fits:
//!   plan time p50/p99/max (target p99 ≤ 20 ms per plan), the cells the search expanded, and
//!   for information the mean ratio of the route's length to the straight line.
//!
//! Every route is checked leg by leg (`Site::segment_free`) outside the timing.
//!
//! `cargo bench -p benches --bench site_planning`

use std::time::Instant;

use benches::percentile;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use site::{Named, OccupancyGrid, Planner, Polygon, Site};

const SIDE_M: f64 = 50.0;
const CELL_M: f64 = 0.05;
const RADIUS_M: f64 = 0.245;
const PAIRS: usize = 500;
const TARGET_P99_MS: f64 = 20.0;

/// The warehouse's solids `[x0, y0, x1, y1]`, m: shelf rows, then pillars.
fn warehouse_rects() -> Vec<(String, [f64; 4])> {
    let mut rects = Vec::new();
    for (bank, x0) in [2.0, 14.0, 26.0, 38.0].into_iter().enumerate() {
        // Rows 1 m deep on a 2.6 m pitch: 1.6 m aisles.
        let mut row = 0;
        while 2.0 + 2.6 * f64::from(row) + 1.0 < SIDE_M - 2.0 {
            let y0 = 2.0 + 2.6 * f64::from(row);
            rects.push((format!("shelf-{bank}-{row}"), [x0, y0, x0 + 10.0, y0 + 1.0]));
            row += 1;
        }
    }
    // Pillars in the middle of the cross-aisles (0.8 m either side).
    for x in [12.8, 24.8, 36.8] {
        for y in [12.5, 37.5] {
            rects.push((format!("pillar-{x}-{y}"), [x, y, x + 0.4, y + 0.4]));
        }
    }
    rects
}

fn polygon_site(rects: &[(String, [f64; 4])]) -> anyhow::Result<Site> {
    let obstacles = rects
        .iter()
        .map(|(name, [x0, y0, x1, y1])| {
            Ok(Named { name: name.clone(), polygon: Polygon::rectangle(*x0, *y0, *x1, *y1)? })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Site::build("warehouse".into(), Some([SIDE_M, SIDE_M]), None, obstacles, vec![], vec![])
        .map_err(anyhow::Error::msg)
}

/// The shelves rasterized onto 5 cm cells (every edge is a whole number of cells), as a
/// map_server map would give them.
fn occupancy_grid(rects: &[(String, [f64; 4])]) -> OccupancyGrid {
    let n = (SIDE_M / CELL_M).round() as usize;
    let mut cells = vec![0i8; n * n];
    let cell = |v: f64| ((v / CELL_M).round() as usize).min(n);
    for (_, [x0, y0, x1, y1]) in rects {
        for row in cell(*y0)..cell(*y1) {
            cells[row * n + cell(*x0)..row * n + cell(*x1)].fill(100);
        }
    }
    OccupancyGrid { resolution_m: CELL_M, width: n, height: n, cells }
}

fn grid_site(grid: OccupancyGrid) -> anyhow::Result<Site> {
    Site::build("warehouse-map".into(), None, Some((grid, [0.0, 0.0])), vec![], vec![], vec![])
        .map_err(anyhow::Error::msg)
}

struct Figures {
    plan_ms: Vec<f64>,
    expanded: Vec<f64>,
    ratios: Vec<f64>,
    straight: usize,
    failed: usize,
}

fn measure(site: &Site, seed: u64) -> anyhow::Result<Figures> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pick = || loop {
        let p = [rng.random_range(0.0..SIDE_M), rng.random_range(0.0..SIDE_M)];
        if site.fits(p, RADIUS_M).is_ok() {
            return p;
        }
    };
    let pairs: Vec<_> = (0..PAIRS).map(|_| (pick(), pick())).collect();
    let mut planner = Planner::default();
    let mut figures = Figures {
        plan_ms: Vec::with_capacity(PAIRS),
        expanded: Vec::with_capacity(PAIRS),
        ratios: Vec::with_capacity(PAIRS),
        straight: 0,
        failed: 0,
    };
    for (from, to) in pairs {
        let started = Instant::now();
        let planned = planner.plan(site, from, to, RADIUS_M);
        figures.plan_ms.push(started.elapsed().as_secs_f64() * 1e3);
        figures.expanded.push(planner.expanded() as f64);
        match planned {
            Ok(route) => {
                for leg in route.points.windows(2) {
                    anyhow::ensure!(
                        site.segment_free(leg[0], leg[1], RADIUS_M),
                        "{}: leg {leg:?} of {from:?} → {to:?} is not free",
                        site.name()
                    );
                }
                if route.points.len() == 2 {
                    figures.straight += 1;
                }
                let line_m = (to[0] - from[0]).hypot(to[1] - from[1]);
                if line_m > 1e-9 {
                    figures.ratios.push(route.length_m() / line_m);
                }
            }
            Err(error) => {
                figures.failed += 1;
                eprintln!("  {}: {error}", site.name());
            }
        }
    }
    figures.plan_ms.sort_by(f64::total_cmp);
    figures.expanded.sort_by(f64::total_cmp);
    Ok(figures)
}

fn report(what: &str, build_ms: f64, site: &Site, figures: &Figures) {
    let (nx, ny) = site.field().size();
    println!("{what}:");
    println!(
        "  build (the clearance field's precomputation): {build_ms:.0} ms; field {nx} × {ny} \
         cells of {:.0} mm",
        site.field().cell_m() * 1e3
    );
    let ms = &figures.plan_ms;
    println!(
        "  plan time: p50 {:.2} ms  p99 {:.2} ms  max {:.2} ms  (target p99 <= {TARGET_P99_MS:.0} \
         ms per plan: {})",
        percentile(ms, 0.5),
        percentile(ms, 0.99),
        percentile(ms, 1.0),
        if percentile(ms, 0.99) <= TARGET_P99_MS { "met" } else { "MISSED" }
    );
    let expanded = &figures.expanded;
    println!(
        "  cells expanded: p50 {:.0}  p99 {:.0}  max {:.0}",
        percentile(expanded, 0.5),
        percentile(expanded, 0.99),
        percentile(expanded, 1.0)
    );
    let mean_ratio = figures.ratios.iter().sum::<f64>() / figures.ratios.len().max(1) as f64;
    let worst_ratio = figures.ratios.iter().copied().fold(0.0, f64::max);
    println!(
        "  route length / straight line: mean {mean_ratio:.3}, max {worst_ratio:.2} \
         (for information); {} of {PAIRS} in plain sight (no search); {} without a route",
        figures.straight, figures.failed
    );
}

fn main() -> anyhow::Result<()> {
    let rects = warehouse_rects();
    println!(
        "site planning: {SIDE_M:.0} × {SIDE_M:.0} m warehouse, {} shelf rows and pillars, \
         {PAIRS} random pairs, footprint radius {RADIUS_M} m",
        rects.len()
    );
    let started = Instant::now();
    let polygons = polygon_site(&rects)?;
    let build_ms = started.elapsed().as_secs_f64() * 1e3;
    let figures = measure(&polygons, 26)?;
    report("polygons", build_ms, &polygons, &figures);

    let grid = occupancy_grid(&rects);
    let started = Instant::now();
    let map = grid_site(grid)?;
    let build_ms = started.elapsed().as_secs_f64() * 1e3;
    let figures = measure(&map, 26)?;
    report("occupancy grid (1000 × 1000 cells of 5 cm)", build_ms, &map, &figures);
    Ok(())
}
