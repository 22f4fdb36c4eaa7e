//! [`SiteView`]: a site's geometry as `GET /api/site` serves it, for any client (the dashboard,
//! a script, a Foxglove or ROS bridge). The coordinator's `site` crate owns the geometry and
//! answers its questions; this is only its description on the wire.
//!
//! Everything is in the floor frame F, m: the site spans `x_m ∈ [0, width_m]`,
//! `y_m ∈ [0, height_m]`, and its bounds are walls.

use serde::{Deserialize, Serialize};

/// A named polygon: a static obstacle or a keepout zone.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SitePolygon {
    /// Its name in the site file (unique per site), as errors and contacts name it.
    pub name: String,
    /// Its vertices `[x_m, y_m]`, floor frame, counter-clockwise, not closed (the last
    /// vertex joins the first).
    pub polygon: Vec<[f64; 2]>,
}

/// A speed-limit zone: a robot's centre inside it never goes faster than the limit.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SpeedZoneView {
    /// Its name in the site file.
    pub name: String,
    /// Its vertices `[x_m, y_m]`, floor frame, counter-clockwise.
    pub polygon: Vec<[f64; 2]>,
    /// The speed limit inside it, m/s.
    pub max_speed_m_per_s: f64,
}

/// A site's occupancy grid (from a ROS `map_server`/Nav2 map), in `nav_msgs/OccupancyGrid`'s
/// values: `0` free, `100` occupied, `-1` unknown. Row 0 is the lowest y; cell `(col, row)`
/// covers `x_m ∈ [origin_x + col·resolution, …+resolution)`, likewise for y.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GridView {
    /// Cell side, m.
    pub resolution_m: f64,
    /// Cells along floor X.
    pub width: u32,
    /// Cells along floor Y.
    pub height: u32,
    /// Floor-frame position of the lower-left corner of cell (0, 0), m.
    pub origin_m: [f64; 2],
    /// The cells, row by row from row 0, run-length encoded: `[value, count]` pairs whose
    /// counts sum to `width · height`.
    pub runs: Vec<[i32; 2]>,
}

/// The site: bounds, static obstacles, keepout and speed zones, and the grid if it has one.
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SiteView {
    /// The site's name (its file's `name`, else the file's stem).
    pub name: String,
    /// Extent along floor X, m.
    pub width_m: f64,
    /// Extent along floor Y, m.
    pub height_m: f64,
    /// Static obstacles: solid to the simulator, routed round and kept clear of.
    pub obstacles: Vec<SitePolygon>,
    /// Keepout zones: never entered by a robot's footprint, not solid.
    pub keepout: Vec<SitePolygon>,
    /// Speed-limit zones.
    pub speed_zones: Vec<SpeedZoneView>,
    /// The occupancy grid, when the site has one.
    pub grid: Option<GridView>,
    /// Where the floor frame's origin is in the map's own frame (a Nav2 map's `origin`):
    /// `map → odom` is this translation. `[0, 0]` for a site without a map.
    pub map_origin_m: [f64; 2],
}

impl GridView {
    /// Decodes [`GridView::runs`] into one value per cell, row by row; `None` when the
    /// counts do not add up to `width · height`.
    pub fn cells(&self) -> Option<Vec<i8>> {
        let total = self.width as usize * self.height as usize;
        let mut cells = Vec::with_capacity(total);
        for [value, count] in &self.runs {
            let value = i8::try_from(*value).ok()?;
            let count = usize::try_from(*count).ok()?;
            if cells.len() + count > total {
                return None;
            }
            cells.extend(std::iter::repeat_n(value, count));
        }
        (cells.len() == total).then_some(cells)
    }

    /// Run-length encodes `cells` (row by row).
    pub fn encode(cells: &[i8]) -> Vec<[i32; 2]> {
        let mut runs: Vec<[i32; 2]> = Vec::new();
        for &cell in cells {
            match runs.last_mut() {
                Some([value, count]) if *value == i32::from(cell) => *count += 1,
                _ => runs.push([i32::from(cell), 1]),
            }
        }
        runs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_round_trip_and_bad_counts_are_refused() {
        let cells = [0i8, 0, 100, 100, 100, -1, 0];
        let grid = GridView {
            resolution_m: 0.05,
            width: 7,
            height: 1,
            origin_m: [0.0, 0.0],
            runs: GridView::encode(&cells),
        };
        assert_eq!(grid.runs, vec![[0, 2], [100, 3], [-1, 1], [0, 1]]);
        assert_eq!(grid.cells().as_deref(), Some(&cells[..]));
        let short = GridView { runs: vec![[0, 2]], ..grid.clone() };
        assert_eq!(short.cells(), None);
        let long = GridView { runs: vec![[0, 8]], ..grid };
        assert_eq!(long.cells(), None);
    }
}
