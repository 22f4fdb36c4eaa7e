//! Routes round a site's static obstacles and keepout zones: any-angle shortest paths on the
//! clearance field ([`crate::field`]), by Lazy Theta* (Nash, Koenig and Tovey, 2010).
//!
//! Theta* is A* on the grid's 8-connected cells, except that a cell's parent may be any cell
//! it can see: a path bends only where it must, at the corners of what it goes round, so it
//! is any-angle rather than made of 45° steps. The lazy variant checks a cell's line of
//! sight once, when the cell is expanded, not once per neighbour. The search is exact on the
//! field; its paths are within a few per cent of the true shortest any-angle path (the
//! field's bound is conservative by a cell or so at obstacles' corners), which the tests
//! check against a visibility graph.
//!
//! - **The fast path:** a target in plain sight (the exact swept check of
//!   [`Site::segment_free`]) is one straight segment, with no search.
//! - **Start and target** off the field's free cells (a robot pressed against a shelf, a
//!   target a centimetre from one, both fine by the exact geometry) join the search at the
//!   nearest free cell.
//! - **Buffers** are kept from one search to the next and reset by a generation count, so a
//!   search costs what it expands, not the size of the site.
//!
//! Pure: no clock, no I/O, deterministic.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::field::ClearanceField;
use crate::geometry::{Point, distance_m};
use crate::site::Site;

/// A route: the robot's position, the corners it goes round, the target.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Its points, from the start to the target (two when the target is in plain sight).
    pub points: Vec<Point>,
}

impl Route {
    /// Its length, m.
    pub fn length_m(&self) -> f64 {
        self.points.windows(2).map(|pair| distance_m(pair[0], pair[1])).sum()
    }
}

/// Why there is no route.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Nothing connects the start to the target for this footprint.
    #[error(
        "no route for a footprint of radius {radius_m:.3} m from ({from:?}) to ({to:?}): \
         obstacles or keepout zones close every way"
    )]
    NoRoute {
        /// The start, m.
        from: Point,
        /// The target, m.
        to: Point,
        /// The footprint's radius, m.
        radius_m: f64,
    },
}

/// The searches' buffers, reused from one route to the next.
#[derive(Debug, Clone, Default)]
pub struct Planner {
    cost: Vec<f32>,
    parent: Vec<u32>,
    /// The generation in which a cell's cost was set (older: unvisited).
    seen: Vec<u32>,
    /// The generation in which a cell was expanded.
    closed: Vec<u32>,
    generation: u32,
    open: BinaryHeap<Open>,
    /// Cells expanded by the last search (for benchmarks).
    expanded: usize,
}

/// A cell on a grid search's open list: its estimated total cost and its index. A
/// `BinaryHeap<Open>` pops the cheapest first (ties: the lower index), as the planner here and
/// the coordinator's routes round standing robots use it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Open {
    /// Cost so far plus the heuristic to the goal.
    pub estimate: f32,
    /// The cell's index.
    pub index: u32,
}

impl Eq for Open {}

impl Ord for Open {
    fn cmp(&self, other: &Self) -> Ordering {
        other.estimate.total_cmp(&self.estimate).then_with(|| other.index.cmp(&self.index))
    }
}

impl PartialOrd for Open {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// The farthest a start or target may be from the field's nearest free cell, m.
const JOIN_REACH_M: f64 = 1.0;

impl Planner {
    /// Cells the last search expanded.
    pub fn expanded(&self) -> usize {
        self.expanded
    }

    /// The shortest route for a footprint of `radius_m` from `from` to `to` on `site`.
    pub fn plan(
        &mut self,
        site: &Site,
        from: Point,
        to: Point,
        radius_m: f64,
    ) -> Result<Route, PlanError> {
        self.expanded = 0;
        if site.segment_free(from, to, radius_m) {
            return Ok(Route { points: vec![from, to] });
        }
        let no_route = PlanError::NoRoute { from, to, radius_m };
        // First on nodes a few cells apart (a sixteenth of the cells to search), then, when
        // that finds nothing (a gap narrower than the nodes' spacing), on every cell.
        for stride in [site.field().block, 1] {
            if let Some(points) = self.search(site, from, to, radius_m, stride) {
                let points = shortcut(site, points, radius_m);
                return Ok(Route {
                    points: shortcut(site, tighten(site, points, radius_m), radius_m),
                });
            }
        }
        Err(no_route)
    }

    /// Lazy Theta* over the field's cells `stride` apart; the route's points, start first.
    fn search(
        &mut self,
        site: &Site,
        from: Point,
        to: Point,
        radius_m: f64,
        stride: usize,
    ) -> Option<Vec<Point>> {
        let field = site.field();
        let (fx, fy) = field.size();
        let (nx, ny) = (fx.div_ceil(stride), fy.div_ceil(stride));
        let cells = nx * ny;
        if self.cost.len() < cells {
            self.cost = vec![f32::INFINITY; cells];
            self.parent = vec![0; cells];
            self.seen = vec![0; cells];
            self.closed = vec![0; cells];
            self.generation = 0;
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.seen.fill(0);
            self.closed.fill(0);
            self.generation = 1;
        }
        let generation = self.generation;
        // Node (x, y) stands on the field's cell (x, y), or on its block's roomiest cell.
        let cell_of_node = |x: usize, y: usize| {
            if stride == 1 {
                (x, y)
            } else {
                let (cx, cy) = field.block_best[y * nx + x];
                (cx as usize, cy as usize)
            }
        };
        let free = |x: usize, y: usize| {
            let (cx, cy) = cell_of_node(x, y);
            field.bound_at(cx, cy) >= radius_m
        };
        let node_near = |point: Point| -> Option<(usize, usize)> {
            let (cx, cy) = field.cell_of(point);
            let home = (cx / stride, cy / stride);
            // The node of the point's block, else the nearest free one it can see.
            let mut best: Option<(f64, (usize, usize))> = None;
            let reach = (JOIN_REACH_M / (field.cell_m() * stride as f64)).ceil() as usize + 1;
            for y in home.1.saturating_sub(reach)..=(home.1 + reach).min(ny - 1) {
                for x in home.0.saturating_sub(reach)..=(home.0 + reach).min(nx - 1) {
                    if !free(x, y) {
                        continue;
                    }
                    let (gx, gy) = cell_of_node(x, y);
                    let center = field.center_m(gx, gy);
                    let d = distance_m(center, point);
                    if best.is_none_or(|(b, _)| d < b)
                        && (stride == 1
                            || line_of_sight(field, point, center, radius_m)
                            || d <= field.cell_m() * stride as f64)
                    {
                        best = Some((d, (x, y)));
                    }
                }
            }
            best.map(|(_, node)| node)
        };
        let start = node_near(from)?;
        let goal = node_near(to)?;
        let index = |(x, y): (usize, usize)| y * nx + x;
        let (s, g) = (index(start), index(goal));
        // A node's point: its cell's centre, but the start and target themselves where they
        // can see their nodes' neighbourhoods (so the first and last legs are not bent).
        let start_point = if stride == 1 && start == field.cell_of(from) {
            from
        } else {
            let (cx, cy) = cell_of_node(start.0, start.1);
            field.center_m(cx, cy)
        };
        let goal_point = if stride == 1 && goal == field.cell_of(to) {
            to
        } else {
            let (cx, cy) = cell_of_node(goal.0, goal.1);
            field.center_m(cx, cy)
        };
        let point_of = |i: usize| {
            if i == s {
                start_point
            } else if i == g {
                goal_point
            } else {
                let (cx, cy) = cell_of_node(i % nx, i / nx);
                field.center_m(cx, cy)
            }
        };
        let heuristic = |p: Point| distance_m(p, goal_point) as f32;
        self.open.clear();
        self.cost[s] = 0.0;
        self.seen[s] = generation;
        self.parent[s] = s as u32;
        self.open.push(Open { estimate: heuristic(start_point), index: s as u32 });
        let mut found = false;
        while let Some(Open { index: i, .. }) = self.open.pop() {
            let i = i as usize;
            if self.closed[i] == generation {
                continue;
            }
            self.closed[i] = generation;
            self.expanded += 1;
            let (x, y) = (i % nx, i / nx);
            let here = point_of(i);
            // Lazy Theta*: the parent was assumed in sight; if it is not, take the best
            // expanded neighbour instead.
            let parent = self.parent[i] as usize;
            if parent != i && !line_of_sight(field, point_of(parent), here, radius_m) {
                let mut best = (f32::INFINITY, parent);
                for (dx, dy) in NEIGHBOURS {
                    let Some((mx, my)) = step(x, y, dx, dy, nx, ny) else { continue };
                    let m = my * nx + mx;
                    if self.closed[m] == generation
                        && (stride == 1 || line_of_sight(field, point_of(m), here, radius_m))
                    {
                        let cost = self.cost[m] + distance_m(point_of(m), here) as f32;
                        if cost < best.0 {
                            best = (cost, m);
                        }
                    }
                }
                if !best.0.is_finite() {
                    continue;
                }
                self.cost[i] = best.0;
                self.parent[i] = best.1 as u32;
            }
            if i == g {
                found = true;
                break;
            }
            let parent = self.parent[i] as usize;
            let parent_point = point_of(parent);
            for (dx, dy) in NEIGHBOURS {
                let Some((mx, my)) = step(x, y, dx, dy, nx, ny) else { continue };
                let m = my * nx + mx;
                if self.closed[m] == generation || !free(mx, my) {
                    continue;
                }
                // A diagonal step may not cut a blocked corner; nodes cells apart need sight.
                if stride == 1 && dx != 0 && dy != 0 && !(free(mx, y) && free(x, my)) {
                    continue;
                }
                let there = point_of(m);
                if stride > 1 && !line_of_sight(field, here, there, radius_m) {
                    continue;
                }
                if self.seen[m] != generation {
                    self.seen[m] = generation;
                    self.cost[m] = f32::INFINITY;
                }
                let cost = self.cost[parent] + distance_m(parent_point, there) as f32;
                if cost < self.cost[m] {
                    self.cost[m] = cost;
                    self.parent[m] = parent as u32;
                    self.open.push(Open { estimate: cost + heuristic(there), index: m as u32 });
                }
            }
        }
        if !found {
            return None;
        }
        let mut points = vec![to];
        if goal_point != to {
            points.push(goal_point);
        }
        let mut cell = self.parent[g] as usize;
        if g != s {
            loop {
                points.push(point_of(cell));
                if cell == s {
                    break;
                }
                cell = self.parent[cell] as usize;
            }
        }
        if start_point != from {
            points.push(from);
        }
        points.reverse();
        points.dedup();
        Some(points)
    }
}

/// Drops every corner the exact geometry shows can be cut (the field is conservative).
fn shortcut(site: &Site, points: Vec<Point>, radius_m: f64) -> Vec<Point> {
    if points.len() <= 2 {
        return points;
    }
    let mut kept = vec![points[0]];
    let mut i = 0;
    while i + 1 < points.len() {
        let mut j = points.len() - 1;
        while j > i + 1 && !site.segment_free(points[i], points[j], radius_m) {
            j -= 1;
        }
        kept.push(points[j]);
        i = j;
    }
    kept
}

/// Pulls every corner toward the straight line between its neighbours as far as the exact
/// geometry lets both legs stay free (a few passes of bisection): a corner found on the
/// field's cells comes to within a centimetre of the obstacle's own corner.
fn tighten(site: &Site, mut points: Vec<Point>, radius_m: f64) -> Vec<Point> {
    for _ in 0..TIGHTEN_PASSES {
        for i in 1..points.len().saturating_sub(1) {
            let (a, b, c) = (points[i - 1], points[i], points[i + 1]);
            let toward = crate::geometry::nearest_on_segment(b, a, c);
            let at = |t: f64| [b[0] + t * (toward[0] - b[0]), b[1] + t * (toward[1] - b[1])];
            let (mut free, mut blocked) = (0.0, 1.0);
            for _ in 0..TIGHTEN_STEPS {
                let t = 0.5 * (free + blocked);
                let p = at(t);
                if site.segment_free(a, p, radius_m) && site.segment_free(p, c, radius_m) {
                    free = t;
                } else {
                    blocked = t;
                }
            }
            points[i] = at(free);
        }
    }
    points
}

/// Passes and bisection steps of [`tighten`].
const TIGHTEN_PASSES: usize = 3;
const TIGHTEN_STEPS: usize = 8;

const NEIGHBOURS: [(i64, i64); 8] =
    [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)];

fn step(x: usize, y: usize, dx: i64, dy: i64, nx: usize, ny: usize) -> Option<(usize, usize)> {
    let (mx, my) = (x as i64 + dx, y as i64 + dy);
    (mx >= 0 && my >= 0 && mx < nx as i64 && my < ny as i64).then_some((mx as usize, my as usize))
}

impl ClearanceField {
    /// Whether a footprint of `radius_m` along `a → b` is clear by the field alone: every
    /// cell the segment passes through has a bound of at least `radius_m`. Conservative
    /// (see [`crate::field`]) and cheap: one lookup per cell, for checks made every loop.
    pub fn segment_clear(&self, a: Point, b: Point, radius_m: f64) -> bool {
        line_of_sight(self, a, b, radius_m)
    }
}

/// Whether every cell the segment `a → b` passes through is free for `radius_m` (a cell
/// corner it passes exactly through counts both cells beside it).
fn line_of_sight(field: &ClearanceField, a: Point, b: Point, radius_m: f64) -> bool {
    let (nx, ny) = field.size();
    let cell_m = field.cell_m();
    // Block by block first (a fraction of the steps): through blocks that are all clear, no
    // cell needs a look.
    let block = field.block;
    let (bx, by) = (nx.div_ceil(block), ny.div_ceil(block));
    let block_clear =
        |x: usize, y: usize, _: f64, _: f64| f64::from(field.block_min[y * bx + x]) >= radius_m;
    traverse(a, b, cell_m * block as f64, bx, by, block_clear)
        || traverse(a, b, cell_m, nx, ny, |x, y, _, _| field.bound_at(x, y) >= radius_m)
}

/// Whether `free` holds for every cell of an `nx` × `ny` grid of `cell_m` cells that the
/// segment `a → b` passes through (a cell corner it passes exactly through counts both cells
/// beside it): Amanatides and Woo's traversal. `free` is given the cell and the segment's
/// parameter (0 at `a`, 1 at `b`) where it enters and leaves it.
fn traverse(
    a: Point,
    b: Point,
    cell_m: f64,
    nx: usize,
    ny: usize,
    mut free: impl FnMut(usize, usize, f64, f64) -> bool,
) -> bool {
    let cell_of = |value: f64, n: usize| {
        if value.is_finite() && value > 0.0 { ((value / cell_m) as usize).min(n - 1) } else { 0 }
    };
    let (mut x, mut y) = (cell_of(a[0], nx), cell_of(a[1], ny));
    let target = (cell_of(b[0], nx), cell_of(b[1], ny));
    let direction = [b[0] - a[0], b[1] - a[1]];
    let sx: i64 = if direction[0] > 0.0 { 1 } else { -1 };
    let sy: i64 = if direction[1] > 0.0 { 1 } else { -1 };
    let boundary = |cell: usize, s: i64| (cell as f64 + if s > 0 { 1.0 } else { 0.0 }) * cell_m;
    let mut t_max_x =
        if direction[0] != 0.0 { (boundary(x, sx) - a[0]) / direction[0] } else { f64::INFINITY };
    let mut t_max_y =
        if direction[1] != 0.0 { (boundary(y, sy) - a[1]) / direction[1] } else { f64::INFINITY };
    let t_delta_x = if direction[0] != 0.0 { cell_m / direction[0].abs() } else { f64::INFINITY };
    let t_delta_y = if direction[1] != 0.0 { cell_m / direction[1].abs() } else { f64::INFINITY };
    let mut t_in = 0.0;
    for _ in 0..(nx + ny + 2) {
        let t_out = t_max_x.min(t_max_y).min(1.0);
        if !free(x, y, t_in, t_out) {
            return false;
        }
        if (x, y) == target {
            return true;
        }
        t_in = t_out;
        let next = |cell: usize, s: i64, n: usize| {
            let moved = cell as i64 + s;
            (moved >= 0 && moved < n as i64).then_some(moved as usize)
        };
        if (t_max_x - t_max_y).abs() < 1e-12 {
            // Through a corner: both cells beside it must be free.
            let (Some(mx), Some(my)) = (next(x, sx, nx), next(y, sy, ny)) else { return false };
            if !free(mx, y, t_in, t_in) || !free(x, my, t_in, t_in) {
                return false;
            }
            x = mx;
            y = my;
            t_max_x += t_delta_x;
            t_max_y += t_delta_y;
        } else if t_max_x < t_max_y {
            let Some(mx) = next(x, sx, nx) else { return false };
            x = mx;
            t_max_x += t_delta_x;
        } else {
            let Some(my) = next(y, sy, ny) else { return false };
            y = my;
            t_max_y += t_delta_y;
        }
    }
    false
}
