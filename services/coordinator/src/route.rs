//! Routes around robots that stand still: the global half of collision avoidance.
//!
//! ORCA ([`crate::avoidance`]) only looks a second or two ahead, so a robot whose straight
//! line to its target runs into a standing robot (idle, e-stopped, stale, offline or given
//! up) slows to a stop in front of it and ends `blocked`: a local minimum. Before the
//! avoidance step, every goal-driven robot whose straight line is obstructed by such a robot
//! therefore gets a route: the shortest path on an occupancy grid of the field (A*,
//! 8-connected), shortened to the farthest point on it that the robot can see in a straight
//! line. The preferred velocity is turned toward that point, keeping the P-controller's
//! speed; ORCA then keeps it clear of the robots that move.
//!
//! - **Clearance.** A standing robot blocks every point closer than the two footprints plus
//!   the avoidance margin; the site (its wall, obstacles and keepout zones, through its
//!   clearance field) blocks points closer than the robot's own footprint.
//! - **Static obstacles** are the site planner's ([`site::Planner`]): a goal's route goes
//!   round them from the start; this router only goes round the robots standing on it.
//! - **No route, or an occupied target:** the robot keeps its straight line, and the goal
//!   ends `blocked` if nothing moves (as the issue of a target held by a parked robot asks).
//! - **Cost.** The grid has at most [`MAX_CELLS_PER_SIDE`] cells a side (5 cm on the VEX
//!   field); a route is searched only for robots whose line is obstructed.
//!
//! Pure: no clock, no I/O, deterministic.

use std::collections::BinaryHeap;

use site::Site;
use site::plan::Open;

/// The finest grid cell, m.
const MIN_CELL_M: f64 = 0.05;
/// The most cells on one side of the grid.
pub const MAX_CELLS_PER_SIDE: usize = 160;

/// A standing robot as the router sees it: a disc no other centre may enter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Standing {
    /// Its centre, m, floor frame.
    pub center_m: [f64; 2],
    /// How close another robot's centre may come: both footprints plus the margin, m.
    pub reach_m: f64,
}

/// Whether the segment `from → to` stays clear of every disc of `standing`.
pub fn line_is_clear(from_m: [f64; 2], to_m: [f64; 2], standing: &[Standing]) -> bool {
    standing.iter().all(|disc| segment_distance_m(from_m, to_m, disc.center_m) >= disc.reach_m)
}

/// The A* search, with buffers reused from one route to the next.
#[derive(Debug, Clone, Default)]
pub struct Router {
    blocked: Vec<bool>,
    cost: Vec<f32>,
    parent: Vec<u32>,
    open: BinaryHeap<Open>,
}

/// A grid over the field.
#[derive(Debug, Clone, Copy)]
struct Grid {
    nx: usize,
    ny: usize,
    cell_m: f64,
}

impl Grid {
    fn over(field: proto::FieldInfo) -> Self {
        let side_m = field.width_m.max(field.height_m);
        let cell_m = MIN_CELL_M.max(side_m / MAX_CELLS_PER_SIDE as f64);
        let cells =
            |length_m: f64| ((length_m / cell_m).ceil() as usize).clamp(1, MAX_CELLS_PER_SIDE);
        Self { nx: cells(field.width_m), ny: cells(field.height_m), cell_m }
    }

    fn index_of(&self, point_m: [f64; 2]) -> usize {
        let clamp = |value: f64, n: usize| {
            if value.is_finite() && value > 0.0 {
                ((value / self.cell_m) as usize).min(n - 1)
            } else {
                0
            }
        };
        clamp(point_m[1], self.ny) * self.nx + clamp(point_m[0], self.nx)
    }

    fn center_m(&self, index: usize) -> [f64; 2] {
        let (x, y) = (index % self.nx, index / self.nx);
        [(x as f64 + 0.5) * self.cell_m, (y as f64 + 0.5) * self.cell_m]
    }
}

impl Router {
    /// Where a robot of `radius_m` at `from_m` should head for next on its way to `to_m`,
    /// going round `standing`: `None` when the straight line is clear, when the target is
    /// itself held, or when no route exists (the robot then keeps its straight line).
    pub fn waypoint(
        &mut self,
        from_m: [f64; 2],
        to_m: [f64; 2],
        radius_m: f64,
        standing: &[Standing],
        site: &Site,
    ) -> Option<[f64; 2]> {
        if line_is_clear(from_m, to_m, standing)
            || standing.iter().any(|disc| distance_m(to_m, disc.center_m) < disc.reach_m)
        {
            return None;
        }
        let grid = Grid::over(site.field_info());
        let cells = grid.nx * grid.ny;
        let field = site.field();
        self.blocked.clear();
        self.blocked
            .extend((0..cells).map(|index| field.lower_bound_m(grid.center_m(index)) < radius_m));
        // Each disc marks the cells of its bounding box it covers: O(its area), not O(grid).
        for disc in standing {
            let span = |center: f64, n: usize| {
                let low = ((center - disc.reach_m) / grid.cell_m).floor().max(0.0) as usize;
                let high = ((center + disc.reach_m) / grid.cell_m).ceil().max(0.0) as usize;
                (low.min(n), high.min(n))
            };
            let (x0, x1) = span(disc.center_m[0], grid.nx);
            let (y0, y1) = span(disc.center_m[1], grid.ny);
            for y in y0..y1 {
                for x in x0..x1 {
                    let index = y * grid.nx + x;
                    if distance_m(grid.center_m(index), disc.center_m) < disc.reach_m {
                        self.blocked[index] = true;
                    }
                }
            }
        }
        let (start, goal) = (grid.index_of(from_m), grid.index_of(to_m));
        self.blocked[start] = false;
        self.blocked[goal] = false;
        let path_end = self.search(&grid, start, goal)?;
        // The farthest cell of the path (from the target back) that is in plain sight.
        let mut cell = path_end;
        let mut farthest_visible = None;
        loop {
            let point = if cell == goal { to_m } else { grid.center_m(cell) };
            if farthest_visible.is_none()
                && line_is_clear(from_m, point, standing)
                && site.segment_free(from_m, point, radius_m)
            {
                farthest_visible = Some(point);
            }
            if cell == start {
                break;
            }
            cell = self.parent[cell] as usize;
        }
        // Nothing of the path in plain sight (the robot stands pressed against the disc's
        // rim): head for the path's second cell.
        farthest_visible.or_else(|| {
            let mut cell = path_end;
            while self.parent[cell] as usize != start && cell != start {
                cell = self.parent[cell] as usize;
            }
            Some(grid.center_m(cell))
        })
    }

    /// A* from `start` to `goal`; `Some(goal)` when found, with the path in `parent`.
    fn search(&mut self, grid: &Grid, start: usize, goal: usize) -> Option<usize> {
        let cells = grid.nx * grid.ny;
        self.cost.clear();
        self.cost.resize(cells, f32::INFINITY);
        self.parent.clear();
        self.parent.resize(cells, u32::MAX);
        self.open.clear();
        let (gx, gy) = ((goal % grid.nx) as i64, (goal / grid.nx) as i64);
        let heuristic = |index: usize| {
            let dx = ((index % grid.nx) as i64 - gx).unsigned_abs() as f32;
            let dy = ((index / grid.nx) as i64 - gy).unsigned_abs() as f32;
            dx.max(dy) + (std::f32::consts::SQRT_2 - 1.0) * dx.min(dy)
        };
        self.cost[start] = 0.0;
        self.parent[start] = start as u32;
        self.open.push(Open { estimate: heuristic(start), index: start as u32 });
        while let Some(Open { estimate, index }) = self.open.pop() {
            let index = index as usize;
            if index == goal {
                return Some(goal);
            }
            let here = self.cost[index];
            if estimate > here + heuristic(index) + 1e-3 {
                continue; // a stale entry
            }
            let (x, y) = ((index % grid.nx) as i64, (index / grid.nx) as i64);
            for (dx, dy) in NEIGHBOURS {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= grid.nx as i64 || ny >= grid.ny as i64 {
                    continue;
                }
                let next = ny as usize * grid.nx + nx as usize;
                if self.blocked[next] {
                    continue;
                }
                let step = if dx != 0 && dy != 0 { std::f32::consts::SQRT_2 } else { 1.0 };
                let cost = here + step;
                if cost < self.cost[next] {
                    self.cost[next] = cost;
                    self.parent[next] = index as u32;
                    self.open.push(Open { estimate: cost + heuristic(next), index: next as u32 });
                }
            }
        }
        None
    }
}

const NEIGHBOURS: [(i64, i64); 8] =
    [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)];

fn distance_m(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The distance from `point` to the segment `from → to`, m.
fn segment_distance_m(from: [f64; 2], to: [f64; 2], point: [f64; 2]) -> f64 {
    let along = [to[0] - from[0], to[1] - from[1]];
    let length_sq = along[0] * along[0] + along[1] * along[1];
    let share = if length_sq > 0.0 {
        (((point[0] - from[0]) * along[0] + (point[1] - from[1]) * along[1]) / length_sq)
            .clamp(0.0, 1.0)
    } else {
        0.0
    };
    distance_m(point, [from[0] + share * along[0], from[1] + share * along[1]])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field() -> Site {
        Site::vex_field()
    }

    fn standing(x: f64, y: f64) -> Standing {
        Standing { center_m: [x, y], reach_m: 0.51 }
    }

    #[test]
    fn a_clear_line_needs_no_route() {
        let mut router = Router::default();
        let obstacles = [standing(1.8, 3.0)];
        assert_eq!(router.waypoint([0.5, 1.8], [3.0, 1.8], 0.23, &obstacles, &field()), None);
    }

    #[test]
    fn a_robot_in_the_way_is_gone_round_with_its_clearance() {
        let mut router = Router::default();
        let obstacles = [standing(1.8, 1.8)];
        let from = [0.6, 1.8];
        let waypoint =
            router.waypoint(from, [3.0, 1.8], 0.23, &obstacles, &field()).expect("route");
        assert!(line_is_clear(from, waypoint, &obstacles), "{waypoint:?}");
        assert!((waypoint[1] - 1.8).abs() > 0.3, "it heads to one side: {waypoint:?}");
    }

    #[test]
    fn a_wall_of_standing_robots_is_gone_round_at_its_open_end() {
        let mut router = Router::default();
        // A wall of robots across most of the field, open at the top.
        let obstacles: Vec<_> = (0..5).map(|k| standing(1.8, 0.3 + 0.55 * k as f64)).collect();
        let from = [0.6, 1.0];
        let waypoint =
            router.waypoint(from, [3.0, 1.0], 0.23, &obstacles, &field()).expect("route");
        assert!(waypoint[1] > 2.5, "round the open end: {waypoint:?}");
    }

    #[test]
    fn a_held_target_or_a_closed_wall_gives_no_route() {
        let mut router = Router::default();
        assert_eq!(
            router.waypoint([0.6, 1.8], [1.8, 1.8], 0.23, &[standing(1.8, 1.9)], &field()),
            None
        );
        let wall: Vec<_> = (0..8).map(|k| standing(1.8, 0.1 + 0.5 * k as f64)).collect();
        assert_eq!(router.waypoint([0.6, 1.0], [3.0, 1.0], 0.23, &wall, &field()), None);
    }
}
