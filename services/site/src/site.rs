//! [`Site`]: the one owner of a site's geometry, and the answers to the questions everyone
//! asks of it.

use std::fmt;

use proto::{FieldInfo, GridView, SitePolygon, SiteView, SpeedZoneView};

use crate::field::ClearanceField;
use crate::geometry::{Point, Polygon, distance_m, nearest_on_segment, segment_distance_m};

/// The finest cell of the clearance field, m.
pub const FIELD_CELL_M: f64 = 0.05;
/// The most cells the clearance field holds (it coarsens beyond): 2048 × 2048.
pub const MAX_FIELD_CELLS: usize = 2048 * 2048;
/// The longest name of an obstacle or zone, characters.
pub const MAX_NAME_CHARS: usize = 64;

/// A named polygon: an obstacle or a zone.
#[derive(Debug, Clone, PartialEq)]
pub struct Named {
    /// Its name, unique in the site.
    pub name: String,
    /// Its outline.
    pub polygon: Polygon,
}

/// A speed-limit zone.
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedZone {
    /// Its name and outline.
    pub area: Named,
    /// The limit inside it, m/s.
    pub max_speed_m_per_s: f64,
}

/// An occupancy grid in the floor frame: cell `(col, row)` covers
/// `[col·res, (col+1)·res) × [row·res, (row+1)·res)`. Values as `nav_msgs/OccupancyGrid`'s:
/// 0 free, 100 occupied, −1 unknown (unknown blocks, as occupied does).
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    /// Cell side, m.
    pub resolution_m: f64,
    /// Cells along X.
    pub width: usize,
    /// Cells along Y.
    pub height: usize,
    /// The cells, row by row from y = 0.
    pub cells: Vec<i8>,
}

impl OccupancyGrid {
    fn blocks(&self, col: usize, row: usize) -> bool {
        self.cells[row * self.width + col] != 0
    }

    /// The distance from `point` to the nearest blocking cell, capped at `limit_m`.
    fn distance_within_m(&self, point: Point, limit_m: f64) -> f64 {
        self.nearest_within(point, limit_m)
            .map_or(limit_m, |nearest| distance_m(nearest, point).min(limit_m))
    }

    /// The point of the nearest blocking cell to `point` within `limit_m`, if any.
    fn nearest_within(&self, point: Point, limit_m: f64) -> Option<Point> {
        let res = self.resolution_m;
        let span = |value: f64, n: usize| {
            let low = ((value - limit_m) / res).floor().max(0.0) as usize;
            let high = (((value + limit_m) / res).floor() as i64 + 1).clamp(0, n as i64) as usize;
            (low.min(n), high)
        };
        let (x0, x1) = span(point[0], self.width);
        let (y0, y1) = span(point[1], self.height);
        let mut best: Option<(f64, Point)> = None;
        for row in y0..y1 {
            for col in x0..x1 {
                if self.blocks(col, row) {
                    let nearest = [
                        point[0].clamp(col as f64 * res, (col + 1) as f64 * res),
                        point[1].clamp(row as f64 * res, (row + 1) as f64 * res),
                    ];
                    let d = distance_m(point, nearest);
                    if d <= limit_m && best.is_none_or(|(b, _)| d < b) {
                        best = Some((d, nearest));
                    }
                }
            }
        }
        best.map(|(_, p)| p)
    }
}

/// What keeps a footprint from a point.
#[derive(Debug, Clone, PartialEq)]
pub enum BlockedBy {
    /// The site's bounds (its wall).
    Wall,
    /// A static obstacle, by name.
    Obstacle(String),
    /// A keepout zone, by name.
    Keepout(String),
    /// An occupied or unknown cell of the site's occupancy grid.
    Grid,
}

impl fmt::Display for BlockedBy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BlockedBy::Wall => write!(f, "the wall"),
            BlockedBy::Obstacle(name) => write!(f, "obstacle `{name}`"),
            BlockedBy::Keepout(name) => write!(f, "keepout zone `{name}`"),
            BlockedBy::Grid => write!(f, "an occupied cell of the map"),
        }
    }
}

/// A footprint that does not fit: what it overlaps, and by how much.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "a footprint of radius {radius_m:.3} m at ({x_m:.3}, {y_m:.3}) overlaps {by}: its centre is \
     {distance_m:.3} m from it"
)]
pub struct Blocked {
    /// What it overlaps.
    pub by: BlockedBy,
    /// The footprint's centre, m.
    pub x_m: f64,
    /// The footprint's centre, m.
    pub y_m: f64,
    /// The footprint's radius, m.
    pub radius_m: f64,
    /// The distance from the centre to it, m (0 inside it).
    pub distance_m: f64,
}

/// A footprint pressed into something solid (the simulator's obstacle contacts).
#[derive(Debug, Clone, PartialEq)]
pub struct Penetration {
    /// The obstacle's name; `None` for the occupancy grid.
    pub obstacle: Option<String>,
    /// The point of the obstacle nearest to the footprint's centre, m.
    pub point_m: Point,
    /// Unit normal from that point toward the centre (out of the obstacle).
    pub normal: Point,
    /// How far the footprint reaches into it, m (> 0).
    pub depth_m: f64,
}

/// One outline for ORCA: a polygon (closed, counter-clockwise so that robots stay out) or an
/// open polyline (the edges of an occupancy grid's blocked cells).
#[derive(Debug, Clone, PartialEq)]
pub struct Outline {
    /// Its vertices.
    pub vertices: Vec<Point>,
    /// Closed (a polygon) or open (a polyline).
    pub closed: bool,
    /// Its bounding box: lowest corner.
    pub min: Point,
    /// Its bounding box: highest corner.
    pub max: Point,
}

impl Outline {
    fn new(vertices: Vec<Point>, closed: bool) -> Self {
        let (min, max) = crate::geometry::bounding_box(&vertices);
        Self { vertices, closed, min, max }
    }

    /// Whether its bounding box comes within `reach_m` of `point`.
    pub fn near(&self, point: Point, reach_m: f64) -> bool {
        point[0] >= self.min[0] - reach_m
            && point[0] <= self.max[0] + reach_m
            && point[1] >= self.min[1] - reach_m
            && point[1] <= self.max[1] + reach_m
    }
}

/// A site: its bounds (walls), static obstacles, keepout and speed zones, and an occupancy
/// grid, with the precomputed clearance field routes are planned on. Immutable once built;
/// share it (`Arc<Site>`).
#[derive(Debug, Clone)]
pub struct Site {
    name: String,
    width_m: f64,
    height_m: f64,
    obstacles: Vec<Named>,
    keepout: Vec<Named>,
    speed_zones: Vec<SpeedZone>,
    grid: Option<OccupancyGrid>,
    map_origin_m: Point,
    field: ClearanceField,
    outlines: Vec<Outline>,
}

impl Site {
    /// The plain walled rectangle `[0, width_m] × [0, height_m]`: no obstacles, no zones.
    pub fn rectangle(name: &str, width_m: f64, height_m: f64) -> Result<Self, String> {
        Self::build(
            name.to_owned(),
            Some([width_m, height_m]),
            None,
            Vec::new(),
            Vec::new(),
            Vec::new(),
        )
    }

    /// The VEX field: 3.66 m square, empty (the robots' default site).
    pub fn vex_field() -> Self {
        // 3.66 m square is a valid rectangle; `build` cannot refuse it.
        match Self::rectangle("vex-field", VEX_FIELD_M, VEX_FIELD_M) {
            Ok(site) => site,
            Err(problem) => unreachable!("the VEX field is a valid site: {problem}"),
        }
    }

    /// Builds a site; the message says what is wrong (duplicate or bad names, a polygon
    /// outside the bounds, bounds out of range).
    pub fn build(
        name: String,
        bounds: Option<[f64; 2]>,
        map: Option<(OccupancyGrid, Point)>,
        obstacles: Vec<Named>,
        keepout: Vec<Named>,
        speed_zones: Vec<SpeedZone>,
    ) -> Result<Self, String> {
        let (grid, map_origin_m) = match map {
            Some((grid, origin)) => (Some(grid), origin),
            None => (None, [0.0, 0.0]),
        };
        let [width_m, height_m] = match (bounds, &grid) {
            (Some(bounds), _) => bounds,
            (None, Some(grid)) => {
                [grid.width as f64 * grid.resolution_m, grid.height as f64 * grid.resolution_m]
            }
            (None, None) => return Err("a site needs bounds or a map".to_owned()),
        };
        if !(width_m.is_finite() && height_m.is_finite() && width_m > 0.0 && height_m > 0.0) {
            return Err(format!("the bounds must be positive, not {width_m} × {height_m} m"));
        }
        let mut names = std::collections::BTreeSet::new();
        let areas = obstacles.iter().chain(&keepout).chain(speed_zones.iter().map(|z| &z.area));
        for area in areas {
            if area.name.is_empty() || area.name.chars().count() > MAX_NAME_CHARS {
                return Err(format!(
                    "the name `{}` must have 1 to {MAX_NAME_CHARS} characters",
                    area.name
                ));
            }
            if !names.insert(area.name.clone()) {
                return Err(format!("the name `{}` is used twice", area.name));
            }
            let (min, max) = area.polygon.bounds();
            if max[0] <= 0.0 || max[1] <= 0.0 || min[0] >= width_m || min[1] >= height_m {
                return Err(format!(
                    "`{}` lies outside the site's bounds [0, {width_m}] × [0, {height_m}] m",
                    area.name
                ));
            }
        }
        let field = build_field(width_m, height_m, &obstacles, &keepout, grid.as_ref());
        let mut outlines: Vec<Outline> = obstacles
            .iter()
            .chain(&keepout)
            .map(|area| Outline::new(area.polygon.vertices().to_vec(), true))
            .collect();
        if let Some(grid) = &grid {
            outlines.extend(
                grid_edges(grid).into_iter().map(|edge| Outline::new(edge.to_vec(), false)),
            );
        }
        Ok(Self {
            name,
            width_m,
            height_m,
            obstacles,
            keepout,
            speed_zones,
            grid,
            map_origin_m,
            field,
            outlines,
        })
    }

    /// Its name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Its bounds as the API's [`FieldInfo`].
    pub fn field_info(&self) -> FieldInfo {
        FieldInfo { width_m: self.width_m, height_m: self.height_m }
    }

    /// Extent along X, m.
    pub fn width_m(&self) -> f64 {
        self.width_m
    }

    /// Extent along Y, m.
    pub fn height_m(&self) -> f64 {
        self.height_m
    }

    /// Its static obstacles.
    pub fn obstacles(&self) -> &[Named] {
        &self.obstacles
    }

    /// Its keepout zones.
    pub fn keepout(&self) -> &[Named] {
        &self.keepout
    }

    /// Its speed zones.
    pub fn speed_zones(&self) -> &[SpeedZone] {
        &self.speed_zones
    }

    /// Its occupancy grid, if it has one.
    pub fn grid(&self) -> Option<&OccupancyGrid> {
        self.grid.as_ref()
    }

    /// Where the floor frame's origin is in the map's frame (`map → odom`), m.
    pub fn map_origin_m(&self) -> Point {
        self.map_origin_m
    }

    /// The clearance field routes are planned on.
    pub fn field(&self) -> &ClearanceField {
        &self.field
    }

    /// Whether it has anything but its wall.
    pub fn has_obstacles(&self) -> bool {
        !self.obstacles.is_empty() || !self.keepout.is_empty() || self.grid.is_some()
    }

    /// The outlines ORCA keeps robots clear of (obstacles, keepout zones, the grid's
    /// blocked cells); the wall is not among them.
    pub fn outlines(&self) -> &[Outline] {
        &self.outlines
    }

    /// Whether a footprint of `radius_m` at `point` fits: inside the wall, clear of every
    /// obstacle, keepout zone and blocked grid cell. The error names the nearest thing it
    /// overlaps.
    pub fn fits(&self, point: Point, radius_m: f64) -> Result<(), Blocked> {
        let blocked =
            |by, distance_m| Blocked { by, x_m: point[0], y_m: point[1], radius_m, distance_m };
        let mut worst: Option<Blocked> = None;
        let mut consider = |by, distance_m: f64| {
            if distance_m < radius_m && worst.as_ref().is_none_or(|w| distance_m < w.distance_m) {
                worst = Some(blocked(by, distance_m.max(0.0)));
            }
        };
        consider(BlockedBy::Wall, self.wall_distance_m(point));
        for area in &self.obstacles {
            if area.polygon.bounds_distance_m(point) < radius_m {
                consider(BlockedBy::Obstacle(area.name.clone()), area.polygon.distance_m(point));
            }
        }
        for area in &self.keepout {
            if area.polygon.bounds_distance_m(point) < radius_m {
                consider(BlockedBy::Keepout(area.name.clone()), area.polygon.distance_m(point));
            }
        }
        if let Some(grid) = &self.grid {
            consider(BlockedBy::Grid, grid.distance_within_m(point, radius_m));
        }
        worst.map_or(Ok(()), Err)
    }

    /// The distance from `point` to the wall, m (negative outside the bounds).
    pub fn wall_distance_m(&self, point: Point) -> f64 {
        point[0].min(point[1]).min(self.width_m - point[0]).min(self.height_m - point[1])
    }

    /// The clearance at `point`: the distance to the nearest wall, obstacle, keepout zone or
    /// blocked grid cell, m (0 inside one; negative outside the wall).
    pub fn clearance_m(&self, point: Point) -> f64 {
        exact_clearance_m(
            point,
            self.width_m,
            self.height_m,
            &self.obstacles,
            &self.keepout,
            self.grid.as_ref(),
            f64::INFINITY,
        )
    }

    /// The distance from `point` to the nearest obstacle, keepout zone or blocked grid cell
    /// (not the wall), capped at `limit_m`.
    pub fn obstacle_clearance_within_m(&self, point: Point, limit_m: f64) -> f64 {
        exact_clearance_m(
            point,
            f64::INFINITY,
            f64::INFINITY,
            &self.obstacles,
            &self.keepout,
            self.grid.as_ref(),
            limit_m,
        )
    }

    /// Whether a footprint of `radius_m` swept along `a → b` stays inside the wall and clear
    /// of every obstacle, keepout zone and blocked grid cell.
    pub fn segment_free(&self, a: Point, b: Point, radius_m: f64) -> bool {
        if self.wall_distance_m(a) < radius_m || self.wall_distance_m(b) < radius_m {
            return false;
        }
        let (lo, hi) = ([a[0].min(b[0]), a[1].min(b[1])], [a[0].max(b[0]), a[1].max(b[1])]);
        let clear = |area: &Named| {
            let (min, max) = area.polygon.bounds();
            min[0] > hi[0] + radius_m
                || max[0] < lo[0] - radius_m
                || min[1] > hi[1] + radius_m
                || max[1] < lo[1] - radius_m
                || area.polygon.segment_distance_m(a, b) >= radius_m
        };
        if !self.obstacles.iter().chain(&self.keepout).all(clear) {
            return false;
        }
        if let Some(grid) = &self.grid {
            // Samples a quarter cell apart: a miss between two is at most an eighth of a cell.
            let step_m = 0.25 * grid.resolution_m;
            let steps = (distance_m(a, b) / step_m).ceil().max(1.0) as usize;
            for k in 0..=steps {
                let t = k as f64 / steps as f64;
                let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                // The field's bound settles most samples; only those near the grid's blocked
                // cells need the exact look.
                if self.field.lower_bound_m(p) < radius_m
                    && grid.distance_within_m(p, radius_m) < radius_m
                {
                    return false;
                }
            }
        }
        true
    }

    /// The point nearest to `point` where a footprint of `radius_m` fits, if there is one
    /// (the nearest on the way to the nearest fitting cell of the clearance field, to a
    /// millimetre).
    pub fn nearest_free(&self, point: Point, radius_m: f64) -> Option<Point> {
        if self.fits(point, radius_m).is_ok() {
            return Some(point);
        }
        // Pushed out of what it overlaps, the deepest first (a corner takes two pushes):
        // the nearest point when that ends where the footprint fits near by.
        let mut pushed = point;
        for _ in 0..PUSH_OUT_STEPS {
            let Some((normal, depth_m)) = self.deepest_overlap(pushed, radius_m) else { break };
            pushed = [
                pushed[0] + normal[0] * (depth_m + PUSH_OUT_SLACK_M),
                pushed[1] + normal[1] * (depth_m + PUSH_OUT_SLACK_M),
            ];
        }
        if self.fits(pushed, radius_m).is_ok() && distance_m(pushed, point) <= radius_m * 2.0 {
            return Some(pushed);
        }
        let field = &self.field;
        let (cx, cy) = field.cell_of(point);
        let (nx, ny) = field.size();
        let mut best: Option<(f64, Point)> = None;
        for ring in 0..nx.max(ny) {
            // Once a candidate is found, rings farther than it cannot hold a nearer one.
            if let Some((d, _)) = best
                && (ring as f64 - 1.0) * field.cell_m() > d
            {
                break;
            }
            let (x0, x1) = (cx.saturating_sub(ring), (cx + ring).min(nx - 1));
            let (y0, y1) = (cy.saturating_sub(ring), (cy + ring).min(ny - 1));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let on_ring = x == x0 || x == x1 || y == y0 || y == y1;
                    if !on_ring || field.bound_at(x, y) < radius_m {
                        continue;
                    }
                    let candidate = field.center_m(x, y);
                    let d = distance_m(candidate, point);
                    if best.is_none_or(|(b, _)| d < b) {
                        best = Some((d, candidate));
                    }
                }
            }
        }
        // The cell's centre fits; the nearest point on the way to it that fits is nearer
        // (bisection, to a millimetre).
        best.map(|(_, candidate)| {
            let at = |t: f64| {
                [point[0] + t * (candidate[0] - point[0]), point[1] + t * (candidate[1] - point[1])]
            };
            let (mut blocked, mut free) = (0.0, 1.0);
            let length_m = distance_m(point, candidate);
            while (free - blocked) * length_m > 1e-3 {
                let t = 0.5 * (blocked + free);
                if self.fits(at(t), radius_m).is_ok() {
                    free = t;
                } else {
                    blocked = t;
                }
            }
            at(free)
        })
    }

    /// The lowest speed limit of the zones holding `point`, m/s.
    pub fn speed_limit_m_per_s(&self, point: Point) -> Option<f64> {
        self.speed_zones
            .iter()
            .filter(|zone| zone.area.polygon.contains(point))
            .map(|zone| zone.max_speed_m_per_s)
            .reduce(f64::min)
    }

    /// The highest speed at `point` from which a robot braking at `decel_m_per_s2` is within
    /// every zone's limit by the time its centre enters it: `√(limit² + 2·a·d)` for a zone
    /// `d` away; `None` without zones.
    pub fn speed_cap_m_per_s(&self, point: Point, decel_m_per_s2: f64) -> Option<f64> {
        self.speed_zones
            .iter()
            .map(|zone| {
                let d = zone.area.polygon.distance_m(point);
                (zone.max_speed_m_per_s.powi(2) + 2.0 * decel_m_per_s2.max(0.0) * d).sqrt()
            })
            .reduce(f64::min)
    }

    /// Every solid thing (obstacle or blocked grid cell; not the wall, not keepout zones) a
    /// footprint of `radius_m` at `center` reaches into.
    pub fn penetrations(&self, center: Point, radius_m: f64, out: &mut Vec<Penetration>) {
        out.clear();
        for area in &self.obstacles {
            if let Some((point_m, normal, depth_m)) =
                polygon_penetration(&area.polygon, center, radius_m)
            {
                out.push(Penetration {
                    obstacle: Some(area.name.clone()),
                    point_m,
                    normal,
                    depth_m,
                });
            }
        }
        if let Some((point_m, normal, depth_m)) = self.grid_penetration(center, radius_m) {
            out.push(Penetration { obstacle: None, point_m, normal, depth_m });
        }
    }

    /// The nearest blocked grid cell a footprint reaches into: its nearest point, the normal
    /// out of it toward the centre, and the depth.
    fn grid_penetration(&self, center: Point, radius_m: f64) -> Option<(Point, Point, f64)> {
        let grid = self.grid.as_ref()?;
        let nearest = grid.nearest_within(center, radius_m)?;
        let d = distance_m(nearest, center);
        if d >= radius_m {
            return None;
        }
        let normal = if d > 1e-12 {
            [(center[0] - nearest[0]) / d, (center[1] - nearest[1]) / d]
        } else {
            [1.0, 0.0]
        };
        Some((nearest, normal, radius_m - d))
    }

    /// The deepest overlap of a footprint at `center` with anything that blocks it (the
    /// wall, an obstacle, a keepout zone, the grid): the normal to push it out along, and how
    /// far.
    fn deepest_overlap(&self, center: Point, radius_m: f64) -> Option<(Point, f64)> {
        let mut deepest: Option<(Point, f64)> = None;
        let mut consider = |normal: Point, depth_m: f64| {
            if depth_m > 0.0 && deepest.is_none_or(|(_, d)| depth_m > d) {
                deepest = Some((normal, depth_m));
            }
        };
        let [x, y] = center;
        consider([1.0, 0.0], radius_m - x);
        consider([-1.0, 0.0], radius_m - (self.width_m - x));
        consider([0.0, 1.0], radius_m - y);
        consider([0.0, -1.0], radius_m - (self.height_m - y));
        for area in self.obstacles.iter().chain(&self.keepout) {
            if let Some((_, normal, depth_m)) = polygon_penetration(&area.polygon, center, radius_m)
            {
                consider(normal, depth_m);
            }
        }
        if let Some((_, normal, depth_m)) = self.grid_penetration(center, radius_m) {
            consider(normal, depth_m);
        }
        deepest
    }

    /// The site as `GET /api/site` serves it.
    pub fn view(&self) -> SiteView {
        let polygon = |area: &Named| SitePolygon {
            name: area.name.clone(),
            polygon: area.polygon.vertices().to_vec(),
        };
        SiteView {
            name: self.name.clone(),
            width_m: self.width_m,
            height_m: self.height_m,
            obstacles: self.obstacles.iter().map(polygon).collect(),
            keepout: self.keepout.iter().map(polygon).collect(),
            speed_zones: self
                .speed_zones
                .iter()
                .map(|zone| SpeedZoneView {
                    name: zone.area.name.clone(),
                    polygon: zone.area.polygon.vertices().to_vec(),
                    max_speed_m_per_s: zone.max_speed_m_per_s,
                })
                .collect(),
            grid: self.grid.as_ref().map(|grid| GridView {
                resolution_m: grid.resolution_m,
                width: grid.width as u32,
                height: grid.height as u32,
                origin_m: [0.0, 0.0],
                runs: GridView::encode(&grid.cells),
            }),
            map_origin_m: self.map_origin_m,
        }
    }

    /// Which obstacle or zone `name` is, for messages: "obstacle", "keepout zone", …
    pub fn kind_of(&self, name: &str) -> Option<&'static str> {
        if self.obstacles.iter().any(|a| a.name == name) {
            Some("obstacle")
        } else if self.keepout.iter().any(|a| a.name == name) {
            Some("keepout zone")
        } else if self.speed_zones.iter().any(|z| z.area.name == name) {
            Some("speed zone")
        } else {
            None
        }
    }

    /// The distance from `point` to the segment `a → b`, m (a helper for callers' messages).
    pub fn segment_distance_m(point: Point, a: Point, b: Point) -> f64 {
        segment_distance_m(point, a, b)
    }
}

/// Pushes [`Site::nearest_free`] tries before it searches the clearance field.
const PUSH_OUT_STEPS: usize = 6;
/// How far past an overlap a push goes, m.
const PUSH_OUT_SLACK_M: f64 = 1e-6;

/// The VEX field's side, m (12 ft).
pub const VEX_FIELD_M: f64 = 3.66;

/// How far a footprint of `radius_m` at `center` reaches into `polygon`: the polygon's
/// nearest point, the unit normal out of it toward the centre, and the depth (> 0).
fn polygon_penetration(
    polygon: &Polygon,
    center: Point,
    radius_m: f64,
) -> Option<(Point, Point, f64)> {
    if polygon.bounds_distance_m(center) >= radius_m {
        return None;
    }
    let inside = polygon.contains(center);
    let (nearest, a, b) = polygon
        .edges()
        .map(|(a, b)| (nearest_on_segment(center, a, b), a, b))
        .min_by(|p, q| distance_m(p.0, center).total_cmp(&distance_m(q.0, center)))?;
    let d = distance_m(nearest, center);
    if !inside && d >= radius_m {
        return None;
    }
    let normal = if d > 1e-12 {
        let toward = [(center[0] - nearest[0]) / d, (center[1] - nearest[1]) / d];
        if inside { [-toward[0], -toward[1]] } else { toward }
    } else {
        // The centre is on the edge `a → b`: out through it (the polygon is
        // counter-clockwise, so its outside is on the edge's right).
        let length = distance_m(a, b);
        [(b[1] - a[1]) / length, (a[0] - b[0]) / length]
    };
    let depth_m = if inside { radius_m + d } else { radius_m - d };
    Some((nearest, normal, depth_m))
}

/// The clearance at `point` (see [`Site::clearance_m`]), capped at `limit_m`.
fn exact_clearance_m(
    point: Point,
    width_m: f64,
    height_m: f64,
    obstacles: &[Named],
    keepout: &[Named],
    grid: Option<&OccupancyGrid>,
    limit_m: f64,
) -> f64 {
    let wall_m = if width_m.is_finite() {
        point[0].min(point[1]).min(width_m - point[0]).min(height_m - point[1])
    } else {
        f64::INFINITY
    };
    let mut clearance = wall_m.min(limit_m);
    for area in obstacles.iter().chain(keepout) {
        if area.polygon.bounds_distance_m(point) < clearance {
            clearance = clearance.min(area.polygon.distance_m(point));
        }
    }
    if let Some(grid) = grid {
        clearance = clearance.min(grid.distance_within_m(point, clearance.max(0.0)));
    }
    clearance
}

/// Near what blocks, the field's cells take the exact clearance of their centre (less half
/// a diagonal) rather than the transform's coarser bound: within this distance, m.
const EXACT_BAND_M: f64 = 1.0;

fn build_field(
    width_m: f64,
    height_m: f64,
    obstacles: &[Named],
    keepout: &[Named],
    grid: Option<&OccupancyGrid>,
) -> ClearanceField {
    // The field's cell: the grid's (a whole multiple of it, at least 5 cm), and coarser if
    // the site would need more than MAX_FIELD_CELLS.
    let base_m = grid.map_or(FIELD_CELL_M, |grid| grid.resolution_m);
    let mut multiple = (FIELD_CELL_M / base_m).ceil().max(1.0);
    while (width_m / (base_m * multiple)).ceil() * (height_m / (base_m * multiple)).ceil()
        > MAX_FIELD_CELLS as f64
    {
        multiple += 1.0;
    }
    let cell_m = base_m * multiple;
    let nx = ((width_m / cell_m).ceil() as usize).max(1);
    let ny = ((height_m / cell_m).ceil() as usize).max(1);
    let mut blocked = vec![false; nx * ny];
    let reach_m = std::f64::consts::FRAC_1_SQRT_2 * cell_m;
    for area in obstacles.iter().chain(keepout) {
        let (min, max) = area.polygon.bounds();
        let span = |low: f64, high: f64, n: usize| {
            let a = ((low - reach_m) / cell_m).floor().max(0.0) as usize;
            let b = (((high + reach_m) / cell_m).ceil().max(0.0) as usize).min(n);
            (a.min(n), b)
        };
        let (x0, x1) = span(min[0], max[0], nx);
        let (y0, y1) = span(min[1], max[1], ny);
        for y in y0..y1 {
            for x in x0..x1 {
                let center = [(x as f64 + 0.5) * cell_m, (y as f64 + 0.5) * cell_m];
                if area.polygon.distance_m(center) <= reach_m {
                    blocked[y * nx + x] = true;
                }
            }
        }
    }
    // The grid's blocked cells alone, for the exact refinement below (which looks at the
    // polygons and the wall exactly, and takes the grid's part from its own transform).
    let mut grid_blocked = vec![false; if grid.is_some() { nx * ny } else { 0 }];
    if let Some(grid) = grid {
        let k = multiple as usize;
        for row in 0..grid.height {
            for col in 0..grid.width {
                if grid.blocks(col, row) {
                    let (x, y) = (col / k, row / k);
                    if x < nx && y < ny {
                        blocked[y * nx + x] = true;
                        grid_blocked[y * nx + x] = true;
                    }
                }
            }
        }
    }
    let mut field = ClearanceField::build(nx, ny, cell_m, &blocked);
    // `build` puts the wall at the field's edge, past the bounds when a side is not a whole
    // number of cells: bound every cell by the true wall (no point of a cell is nearer to it
    // than the cell's centre less half a cell).
    let half_cell_m = 0.5 * cell_m;
    for y in 0..ny {
        for x in 0..nx {
            let [cx, cy] = field.center_m(x, y);
            let wall_m = cx.min(cy).min(width_m - cx).min(height_m - cy) - half_cell_m;
            if wall_m < field.bound_at(x, y) {
                field.set_bound(x, y, wall_m);
            }
        }
    }
    if obstacles.is_empty() && keepout.is_empty() {
        field.find_block_best();
        return field;
    }
    let grid_field = grid.map(|_| ClearanceField::build(nx, ny, cell_m, &grid_blocked));
    let half_diagonal_m = std::f64::consts::FRAC_1_SQRT_2 * cell_m;
    for y in 0..ny {
        for x in 0..nx {
            let coarse = field.bound_at(x, y);
            if coarse < EXACT_BAND_M {
                let center = field.center_m(x, y);
                let exact = exact_clearance_m(
                    center,
                    width_m,
                    height_m,
                    obstacles,
                    keepout,
                    None,
                    EXACT_BAND_M + half_diagonal_m,
                ) - half_diagonal_m;
                let exact = grid_field.as_ref().map_or(exact, |g| exact.min(g.bound_at(x, y)));
                field.set_bound(x, y, coarse.max(exact));
            }
        }
    }
    field.find_block_best();
    field
}

/// The boundary between blocked and free cells of `grid`, as segments merged along rows and
/// columns, each directed so that the blocked side is on its left (ORCA's open obstacles).
fn grid_edges(grid: &OccupancyGrid) -> Vec<[Point; 2]> {
    let res = grid.resolution_m;
    let blocked = |col: i64, row: i64| {
        col >= 0
            && row >= 0
            && (col as usize) < grid.width
            && (row as usize) < grid.height
            && grid.blocks(col as usize, row as usize)
    };
    let mut edges = Vec::new();
    // Which side is blocked along one boundary line, per unit step: 1 (the far side: above
    // or east), -1 (the near side: below or west), 0 (no edge).
    let mut run = |side_of: &dyn Fn(i64) -> i8, length: i64, at: &dyn Fn(i64) -> Point| {
        let mut start: Option<(i64, i8)> = None;
        for k in 0..=length {
            let side = if k < length { side_of(k) } else { 0 };
            if let Some((s, open_side)) = start
                && side != open_side
            {
                let (a, b) = (at(s), at(k));
                edges.push(if open_side > 0 { [a, b] } else { [b, a] });
                start = None;
            }
            if side != 0 && start.is_none() {
                start = Some((k, side));
            }
        }
    };
    for row in 0..=grid.height as i64 {
        // Travelling +x, the left is above: blocked above keeps the direction.
        let side_of = |col: i64| match (blocked(col, row - 1), blocked(col, row)) {
            (false, true) => 1,
            (true, false) => -1,
            _ => 0,
        };
        run(&side_of, grid.width as i64, &|col| [col as f64 * res, row as f64 * res]);
    }
    for col in 0..=grid.width as i64 {
        // Travelling +y, the left is west: blocked west keeps the direction.
        let side_of = |row: i64| match (blocked(col - 1, row), blocked(col, row)) {
            (true, false) => 1,
            (false, true) => -1,
            _ => 0,
        };
        run(&side_of, grid.height as i64, &|row| [col as f64 * res, row as f64 * res]);
    }
    edges
}
