//! The clearance field: the site rasterized once at start-up, each cell holding a lower bound
//! of the clearance (to the wall, every obstacle and keepout zone, and every occupied or
//! unknown grid cell) of *any point inside it*. Routes are planned on it: a cell is free for
//! a robot of radius `r` when its bound is at least `r`, so inflating the site for a robot is
//! one comparison per cell, and two robots of different sizes share one field.
//!
//! Near what blocks (within a metre), a cell's bound is the exact clearance of its centre
//! less half the cell's diagonal: conservative by at most 3.5 cm at 5 cm cells. Farther out,
//! it comes from a distance transform of the site rasterized onto the cells (every cell a
//! polygon reaches into is marked), conservative by up to √2 cells, which matters nowhere a
//! metre from everything.
//! Exact answers (does a footprint fit, is a segment free) come from [`crate::Site`]'s
//! polygon geometry; the field is for search.

use crate::geometry::Point;

/// The clearance field of a site.
#[derive(Debug, Clone)]
pub struct ClearanceField {
    /// Cells along floor X.
    pub(crate) nx: usize,
    /// Cells along floor Y.
    pub(crate) ny: usize,
    /// Cell side, m.
    pub(crate) cell_m: f64,
    /// Lower bound of the clearance of every point in each cell, m (row by row from y = 0;
    /// negative in and next to what blocks).
    pub(crate) bound_m: Vec<f32>,
    /// For each block of `block` × `block` cells (row by row), its cell with the largest
    /// bound: the coarse search's node in that block, which finds a narrow gap's middle.
    pub(crate) block_best: Vec<(u32, u32)>,
    /// For each block, the smallest bound of its cells: a line of sight through blocks that
    /// are all clear needs no look at their cells.
    pub(crate) block_min: Vec<f32>,
    /// The side of a block, cells: [`BLOCK`], or [`LARGE_BLOCK`] on a field of more than
    /// [`LARGE_FIELD_CELLS`] cells (routes there are long, and their nodes may be sparser).
    pub(crate) block: usize,
}

/// The side of a coarse search block on most sites, cells (20 cm at 5 cm cells).
pub(crate) const BLOCK: usize = 4;
/// The side of a coarse search block on a large site, cells (40 cm at 5 cm cells).
pub(crate) const LARGE_BLOCK: usize = 8;
/// A field of more cells than this is large (a 25 × 25 m site at 5 cm).
pub(crate) const LARGE_FIELD_CELLS: usize = 250_000;

impl ClearanceField {
    /// Builds the field over `[0, width_m] × [0, height_m]` from `blocked` (one flag per cell,
    /// row by row: the cell holds part of an obstacle, a keepout zone or a non-free grid
    /// cell), with the wall at the bounds.
    pub(crate) fn build(nx: usize, ny: usize, cell_m: f64, blocked: &[bool]) -> Self {
        let squared = squared_distance_transform(nx, ny, blocked);
        let half_m = 0.5 * cell_m;
        let diagonal_m = std::f64::consts::SQRT_2 * cell_m;
        let (width_m, height_m) = (nx as f64 * cell_m, ny as f64 * cell_m);
        let bound_m = (0..nx * ny)
            .map(|index| {
                let (x, y) = (index % nx, index / nx);
                let (cx, cy) = ((x as f64 + 0.5) * cell_m, (y as f64 + 0.5) * cell_m);
                let wall_m = cx.min(cy).min(width_m - cx).min(height_m - cy) - half_m;
                let squared_cells = squared[index];
                let blocks_m = if squared_cells.is_finite() {
                    if blocked[index] {
                        -half_m
                    } else {
                        f64::from(squared_cells).sqrt() * cell_m - diagonal_m
                    }
                } else {
                    f64::INFINITY
                };
                wall_m.min(blocks_m) as f32
            })
            .collect();
        let mut field = Self {
            nx,
            ny,
            cell_m,
            bound_m,
            block_best: Vec::new(),
            block_min: Vec::new(),
            block: if nx * ny > LARGE_FIELD_CELLS { LARGE_BLOCK } else { BLOCK },
        };
        field.find_block_best();
        field
    }

    /// Fills [`ClearanceField::block_best`] (after the bounds change).
    pub(crate) fn find_block_best(&mut self) {
        let block = self.block;
        let (bx, by) = (self.nx.div_ceil(block), self.ny.div_ceil(block));
        self.block_best.clear();
        self.block_min.clear();
        for block_y in 0..by {
            for block_x in 0..bx {
                let mut best = (f32::NEG_INFINITY, (block_x * block, block_y * block));
                let mut least = f32::INFINITY;
                // Ties go to the cell nearest the block's middle.
                for y in block_y * block..((block_y + 1) * block).min(self.ny) {
                    for x in block_x * block..((block_x + 1) * block).min(self.nx) {
                        let bound = self.bound_m[y * self.nx + x];
                        least = least.min(bound);
                        if bound > best.0 {
                            best = (bound, (x, y));
                        }
                    }
                }
                self.block_best.push((best.1.0 as u32, best.1.1 as u32));
                self.block_min.push(least);
            }
        }
    }

    /// Cells along X and Y.
    pub fn size(&self) -> (usize, usize) {
        (self.nx, self.ny)
    }

    /// Cell side, m.
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// The cell holding `point` (clamped onto the field).
    pub(crate) fn cell_of(&self, point: Point) -> (usize, usize) {
        let index = |value: f64, n: usize| {
            if value.is_finite() && value > 0.0 {
                ((value / self.cell_m) as usize).min(n - 1)
            } else {
                0
            }
        };
        (index(point[0], self.nx), index(point[1], self.ny))
    }

    /// The centre of cell `(x, y)`.
    pub(crate) fn center_m(&self, x: usize, y: usize) -> Point {
        [(x as f64 + 0.5) * self.cell_m, (y as f64 + 0.5) * self.cell_m]
    }

    /// The bound of cell `(x, y)`, m.
    pub(crate) fn bound_at(&self, x: usize, y: usize) -> f64 {
        f64::from(self.bound_m[y * self.nx + x])
    }

    /// Tightens the bound of cell `(x, y)` to `bound_m` (another lower bound).
    pub(crate) fn set_bound(&mut self, x: usize, y: usize, bound_m: f64) {
        self.bound_m[y * self.nx + x] = bound_m as f32;
    }

    /// A lower bound of the clearance at `point`, m.
    pub fn lower_bound_m(&self, point: Point) -> f64 {
        let (x, y) = self.cell_of(point);
        self.bound_at(x, y)
    }
}

/// The squared distance (in cells) from each cell's centre to the nearest blocked cell's
/// centre: Felzenszwalb and Huttenlocher's exact transform, one pass per axis. Infinite
/// everywhere when nothing is blocked.
fn squared_distance_transform(nx: usize, ny: usize, blocked: &[bool]) -> Vec<f32> {
    let mut grid: Vec<f32> = blocked.iter().map(|&b| if b { 0.0 } else { f32::INFINITY }).collect();
    let longest = nx.max(ny);
    let mut line = vec![0.0f32; longest];
    let mut out = vec![0.0f32; longest];
    let mut hull = vec![0usize; longest];
    let mut breaks = vec![0.0f32; longest + 1];
    for y in 0..ny {
        line[..nx].copy_from_slice(&grid[y * nx..(y + 1) * nx]);
        transform_line(&line[..nx], &mut out[..nx], &mut hull, &mut breaks);
        grid[y * nx..(y + 1) * nx].copy_from_slice(&out[..nx]);
    }
    for x in 0..nx {
        for y in 0..ny {
            line[y] = grid[y * nx + x];
        }
        transform_line(&line[..ny], &mut out[..ny], &mut hull, &mut breaks);
        for y in 0..ny {
            grid[y * nx + x] = out[y];
        }
    }
    grid
}

/// The 1-D squared distance transform of `f` into `d` (the lower envelope of parabolas).
fn transform_line(f: &[f32], d: &mut [f32], hull: &mut [usize], breaks: &mut [f32]) {
    let n = f.len();
    // Parabolas rooted at infinite samples do not take part.
    let mut k: isize = -1;
    for q in 0..n {
        if !f[q].is_finite() {
            continue;
        }
        loop {
            if k < 0 {
                k = 0;
                hull[0] = q;
                breaks[0] = f32::NEG_INFINITY;
                breaks[1] = f32::INFINITY;
                break;
            }
            let v = hull[k as usize];
            let s = ((f[q] + (q * q) as f32) - (f[v] + (v * v) as f32)) / (2.0 * (q - v) as f32);
            if s <= breaks[k as usize] {
                k -= 1;
                continue;
            }
            k += 1;
            hull[k as usize] = q;
            breaks[k as usize] = s;
            breaks[k as usize + 1] = f32::INFINITY;
            break;
        }
    }
    if k < 0 {
        d.fill(f32::INFINITY);
        return;
    }
    let mut j = 0usize;
    for (q, out) in d.iter_mut().enumerate() {
        while breaks[j + 1] < q as f32 {
            j += 1;
        }
        let v = hull[j];
        let offset = q as f32 - v as f32;
        *out = offset * offset + f[v];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_transform_matches_brute_force() {
        let (nx, ny) = (23, 17);
        let blocked: Vec<bool> = (0..nx * ny).map(|i| (i * 7919) % 29 == 0).collect();
        let fast = squared_distance_transform(nx, ny, &blocked);
        for (index, fast) in fast.iter().enumerate() {
            let (x, y) = ((index % nx) as i64, (index / nx) as i64);
            let slow = (0..nx * ny)
                .filter(|j| blocked[*j])
                .map(|j| {
                    let (bx, by) = ((j % nx) as i64, (j / nx) as i64);
                    ((x - bx).pow(2) + (y - by).pow(2)) as f32
                })
                .fold(f32::INFINITY, f32::min);
            assert_eq!(*fast, slow, "cell ({x}, {y})");
        }
    }

    #[test]
    fn an_empty_field_is_bounded_by_its_wall_alone() {
        let field = ClearanceField::build(10, 4, 0.1, &[false; 40]);
        // The cell at the middle of the left column: its centre is 0.05 m from the wall,
        // its far edge 0.1 m; the bound holds for the whole cell.
        assert!((field.bound_at(0, 2) - 0.0).abs() < 1e-6);
        assert!((field.bound_at(4, 1) - 0.1).abs() < 1e-6);
    }
}
