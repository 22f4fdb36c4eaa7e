//! The site in Foxglove's terms, once at the start of a recording ([`site_messages`]):
//!
//! - on [`SITE_TOPIC`], a `foxglove.SceneUpdate` in the floor frame: the wall (entity
//!   `wall`, a line loop round the bounds); each obstacle (`obstacle/{name}`) as a solid
//!   prism [`OBSTACLE_HEIGHT_M`] tall (its outline ear-clipped into triangles for the top,
//!   two triangles per edge for the sides) with its outline on top; each keepout zone
//!   (`keepout/{name}`) as a translucent red fill with a red outline; each speed zone
//!   (`speed_zone/{name}`) as a translucent amber fill with an amber outline and its limit as
//!   a text label. Every entity names its kind and name in its metadata (`kind`, `name`, and
//!   `max_speed_m_per_s` for a speed zone), which Foxglove shows when one is picked.
//! - on [`MAP_TOPIC`], for a site with an occupancy grid, a `foxglove.Grid` in the floor frame
//!   (cell (0, 0) at the grid's `origin_m`, rows from the lowest y). Each cell is
//!   [`GRID_CELL_STRIDE`] bytes ([`GRID_FIELDS`]): its `nav_msgs/OccupancyGrid` value (`0`
//!   free, `100` occupied, `-1` unknown) as an INT8 `occupancy`, then its colour
//!   ([`grid_cell_colour`]) as UINT8 `red`, `green`, `blue`, `alpha`, which Foxglove's 3D
//!   panel picks up by itself (its "RGBA (separate fields)" colour mode). `data` is base64,
//!   as Foxglove's JSON encoding of `bytes` is.
//! - on [`TF_TOPIC`], for a site with a grid, the transform map → floor: the floor frame's
//!   origin in the map's own frame ([`SiteView::map_origin_m`]), so that data in a Nav2
//!   map's frame lines up.

use base64::Engine;
use proto::{GridView, SiteView};
use serde::Serialize;

use super::{
    Color, Derived, Entity, FoxPose, FrameTransform, KeyValue, Line, SceneUpdate, Text, Time,
    Triangles, Vector3, push, yaw_quaternion,
};
use crate::channels::{FLOOR_FRAME, MAP_FRAME, MAP_TOPIC, SITE_TOPIC, TF_TOPIC};
use crate::schemas::SchemaId;

/// Height of the drawn obstacles, m.
pub const OBSTACLE_HEIGHT_M: f64 = 0.3;
/// Keepout zones are drawn just above the floor (and the grid), m.
const KEEPOUT_Z_M: f64 = 0.004;
/// Speed zones just under the keepout zones, m.
const SPEED_ZONE_Z_M: f64 = 0.002;
/// Thickness of every outline, m.
const OUTLINE_M: f64 = 0.02;

const WALL_COLOR: Color = Color { r: 0.8, g: 0.8, b: 0.8, a: 1.0 };
const OBSTACLE_COLOR: Color = Color { r: 0.42, g: 0.47, b: 0.55, a: 0.95 };
const OBSTACLE_EDGE_COLOR: Color = Color { r: 0.78, g: 0.82, b: 0.88, a: 1.0 };
const KEEPOUT_COLOR: Color = Color { r: 0.95, g: 0.2, b: 0.2, a: 0.35 };
const KEEPOUT_EDGE_COLOR: Color = Color { r: 0.95, g: 0.25, b: 0.25, a: 0.9 };
const SPEED_ZONE_COLOR: Color = Color { r: 1.0, g: 0.7, b: 0.1, a: 0.3 };
const SPEED_ZONE_EDGE_COLOR: Color = Color { r: 1.0, g: 0.72, b: 0.15, a: 0.9 };
const SPEED_ZONE_TEXT_COLOR: Color = Color { r: 1.0, g: 0.8, b: 0.3, a: 1.0 };

/// `foxglove.NumericType` `UINT8`.
const UINT8: u8 = 1;
/// `foxglove.NumericType` `INT8`.
const INT8: u8 = 2;

/// The fields of a cell of the grid: name, byte offset, `foxglove.NumericType`.
pub const GRID_FIELDS: [(&str, u32, u8); 5] = [
    ("occupancy", 0, INT8),
    ("red", 1, UINT8),
    ("green", 2, UINT8),
    ("blue", 3, UINT8),
    ("alpha", 4, UINT8),
];
/// Bytes per cell of the grid.
pub const GRID_CELL_STRIDE: u32 = 5;

/// The colour (RGBA) a grid cell of `value` is drawn in: free cells faint, occupied ones
/// dark, unknown ones grey, readable on Foxglove's light and dark backgrounds alike.
pub fn grid_cell_colour(value: i8) -> [u8; 4] {
    match value {
        0 => [200, 205, 210, 70],
        ..0 => [120, 124, 130, 200],
        _ => [24, 26, 30, 255],
    }
}

/// `foxglove.Vector2`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
struct Vector2 {
    x: f64,
    y: f64,
}

/// `foxglove.PackedElementField`.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct PackedField {
    name: String,
    offset: u32,
    #[serde(rename = "type")]
    numeric_type: u8,
}

/// `foxglove.Grid`.
#[derive(Debug, Clone, PartialEq, Serialize)]
struct Grid {
    timestamp: Time,
    frame_id: String,
    pose: FoxPose,
    column_count: u32,
    cell_size: Vector2,
    row_stride: u32,
    cell_stride: u32,
    fields: Vec<PackedField>,
    data: String,
}

/// The site's messages for the start of a recording at `log_time_ns`: its scene, and its
/// grid and the map → floor transform when it has a grid (see the module's documentation).
pub fn site_messages(site: &SiteView, log_time_ns: u64) -> Vec<Derived> {
    let timestamp = Time::from_ns(log_time_ns);
    let mut out = Vec::new();
    let mut entities = vec![wall(site, timestamp)];
    for obstacle in &site.obstacles {
        let mut entity = area(timestamp, "obstacle", &obstacle.name, &obstacle.polygon);
        extrude(&mut entity, &obstacle.polygon, 0.0, OBSTACLE_HEIGHT_M, OBSTACLE_COLOR);
        entity.lines.push(outline(&obstacle.polygon, OBSTACLE_HEIGHT_M, OBSTACLE_EDGE_COLOR));
        entities.push(entity);
    }
    for zone in &site.keepout {
        let mut entity = area(timestamp, "keepout", &zone.name, &zone.polygon);
        extrude(&mut entity, &zone.polygon, KEEPOUT_Z_M, 0.0, KEEPOUT_COLOR);
        entity.lines.push(outline(&zone.polygon, KEEPOUT_Z_M, KEEPOUT_EDGE_COLOR));
        entities.push(entity);
    }
    for zone in &site.speed_zones {
        let mut entity = area(timestamp, "speed_zone", &zone.name, &zone.polygon);
        entity.metadata.push(KeyValue {
            key: "max_speed_m_per_s".into(),
            value: zone.max_speed_m_per_s.to_string(),
        });
        extrude(&mut entity, &zone.polygon, SPEED_ZONE_Z_M, 0.0, SPEED_ZONE_COLOR);
        entity.lines.push(outline(&zone.polygon, SPEED_ZONE_Z_M, SPEED_ZONE_EDGE_COLOR));
        let [x, y] = centroid(&zone.polygon);
        entity.texts.push(Text {
            pose: FoxPose::planar(x, y, SPEED_ZONE_Z_M + 0.05, 0.0),
            billboard: true,
            font_size: 13.0,
            scale_invariant: true,
            color: SPEED_ZONE_TEXT_COLOR,
            text: format!("{} ≤ {} m/s", zone.name, zone.max_speed_m_per_s),
        });
        entities.push(entity);
    }
    let update = SceneUpdate { deletions: Vec::new(), entities };
    push(&mut out, SITE_TOPIC.to_owned(), SchemaId::SceneUpdate, &update);
    if let Some(grid) = &site.grid {
        match grid_message(grid, timestamp) {
            Some(message) => push(&mut out, MAP_TOPIC.to_owned(), SchemaId::Grid, &message),
            None => tracing::warn!(
                site = %site.name,
                "the site's grid does not decode (its runs do not add up to its size): not recorded"
            ),
        }
        let [x, y] = site.map_origin_m;
        let transform = FrameTransform {
            timestamp,
            parent_frame_id: MAP_FRAME.to_owned(),
            child_frame_id: FLOOR_FRAME.to_owned(),
            translation: Vector3 { x, y, z: 0.0 },
            rotation: yaw_quaternion(0.0),
        };
        push(&mut out, TF_TOPIC.to_owned(), SchemaId::FrameTransform, &transform);
    }
    out
}

/// The wall: a line loop round the bounds.
fn wall(site: &SiteView, timestamp: Time) -> Entity {
    let (w, h) = (site.width_m, site.height_m);
    let mut entity = Entity::new(timestamp, FLOOR_FRAME, "wall".into(), false);
    entity.metadata.push(KeyValue { key: "kind".into(), value: "wall".into() });
    entity.lines.push(outline(&[[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]], 0.0, WALL_COLOR));
    entity
}

/// An empty entity `{kind}/{name}` with its metadata.
fn area(timestamp: Time, kind: &str, name: &str, polygon: &[[f64; 2]]) -> Entity {
    let mut entity = Entity::new(timestamp, FLOOR_FRAME, format!("{kind}/{name}"), false);
    entity.metadata.push(KeyValue { key: "kind".into(), value: kind.into() });
    entity.metadata.push(KeyValue { key: "name".into(), value: name.into() });
    entity.metadata.push(KeyValue { key: "vertices".into(), value: polygon.len().to_string() });
    entity
}

/// A closed outline of `polygon` at height `z_m`.
fn outline(polygon: &[[f64; 2]], z_m: f64, color: Color) -> Line {
    Line {
        line_type: 1, // LINE_LOOP
        pose: FoxPose::planar(0.0, 0.0, 0.0, 0.0),
        thickness: OUTLINE_M,
        scale_invariant: false,
        points: polygon.iter().map(|&[x, y]| Vector3 { x, y, z: z_m }).collect(),
        color,
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

/// `polygon` filled at `z_m`, and with `height_m > 0` a prism up to `z_m + height_m` (its
/// top and its sides, facing out), as one triangle list.
fn extrude(entity: &mut Entity, polygon: &[[f64; 2]], z_m: f64, height_m: f64, color: Color) {
    let n = polygon.len();
    let top_z = z_m + height_m;
    let mut points: Vec<Vector3> =
        polygon.iter().map(|&[x, y]| Vector3 { x, y, z: top_z }).collect();
    let mut indices: Vec<u32> =
        triangulate(polygon).into_iter().flat_map(|triangle| triangle.map(|i| i as u32)).collect();
    if height_m > 0.0 {
        points.extend(polygon.iter().map(|&[x, y]| Vector3 { x, y, z: z_m }));
        // Counter-clockwise outlines: each edge's outside is on its right.
        for i in 0..n {
            let j = (i + 1) % n;
            let (top_i, top_j, low_i, low_j) = (i as u32, j as u32, (n + i) as u32, (n + j) as u32);
            indices.extend([low_i, low_j, top_j, low_i, top_j, top_i]);
        }
    }
    if indices.is_empty() {
        return;
    }
    entity.triangles.push(Triangles {
        pose: FoxPose::planar(0.0, 0.0, 0.0, 0.0),
        points,
        color,
        colors: Vec::new(),
        indices,
    });
}

/// The grid as a `foxglove.Grid`; `None` when its runs do not decode.
fn grid_message(grid: &GridView, timestamp: Time) -> Option<Grid> {
    let cells = grid.cells()?;
    let mut data = Vec::with_capacity(cells.len() * GRID_CELL_STRIDE as usize);
    for value in cells {
        data.push(value as u8);
        data.extend(grid_cell_colour(value));
    }
    let [x, y] = grid.origin_m;
    Some(Grid {
        timestamp,
        frame_id: FLOOR_FRAME.to_owned(),
        pose: FoxPose::planar(x, y, 0.0, 0.0),
        column_count: grid.width,
        cell_size: Vector2 { x: grid.resolution_m, y: grid.resolution_m },
        row_stride: grid.width.saturating_mul(GRID_CELL_STRIDE),
        cell_stride: GRID_CELL_STRIDE,
        fields: GRID_FIELDS
            .iter()
            .map(|&(name, offset, numeric_type)| PackedField {
                name: name.to_owned(),
                offset,
                numeric_type,
            })
            .collect(),
        data: base64::engine::general_purpose::STANDARD.encode(&data),
    })
}

/// Twice the signed area of the triangle `a, b, c` (positive when counter-clockwise).
fn cross(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Twice the signed area of `polygon` (positive when counter-clockwise).
fn twice_area(polygon: &[[f64; 2]]) -> f64 {
    let n = polygon.len();
    (0..n)
        .map(|i| {
            let (a, b) = (polygon[i], polygon[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum()
}

/// The area-weighted centroid of `polygon` (its vertices' mean if it has no area).
fn centroid(polygon: &[[f64; 2]]) -> [f64; 2] {
    let n = polygon.len();
    let area2 = twice_area(polygon);
    if n == 0 {
        return [0.0, 0.0];
    }
    if area2.abs() < 1e-12 {
        let sum = polygon.iter().fold([0.0, 0.0], |s, p| [s[0] + p[0], s[1] + p[1]]);
        return [sum[0] / n as f64, sum[1] / n as f64];
    }
    let mut c = [0.0, 0.0];
    for i in 0..n {
        let (a, b) = (polygon[i], polygon[(i + 1) % n]);
        let k = a[0] * b[1] - b[0] * a[1];
        c[0] += (a[0] + b[0]) * k;
        c[1] += (a[1] + b[1]) * k;
    }
    [c[0] / (3.0 * area2), c[1] / (3.0 * area2)]
}

/// The triangles (indices into `polygon`, each counter-clockwise) that cover a simple
/// polygon, by ear clipping: `n − 2` of them for `n` vertices, fewer where vertices are
/// collinear with their neighbours (they are dropped). Either orientation is taken. A vertex
/// list that is not a simple polygon (no ear is left to clip) has its rest fanned from one
/// vertex rather than refused.
///
/// An ear is a convex vertex whose triangle with its neighbours holds no other vertex; only
/// reflex vertices need checking (a triangle holding any vertex holds a reflex one). After a
/// clip the search goes back one vertex, whose ear may just have been made, so a convex
/// polygon is clipped in one pass.
pub fn triangulate(polygon: &[[f64; 2]]) -> Vec<[usize; 3]> {
    let n = polygon.len();
    if n < 3 {
        return Vec::new();
    }
    let mut ring: Vec<usize> = (0..n).collect();
    if twice_area(polygon) < 0.0 {
        ring.reverse();
    }
    let mut triangles = Vec::with_capacity(n - 2);
    let mut k = 0; // the position in `ring` of the next candidate tip
    let mut misses = 0; // candidates in a row that were no ear
    while ring.len() > 3 {
        let m = ring.len();
        k %= m;
        let (a, b, c) = (ring[(k + m - 1) % m], ring[k], ring[(k + 1) % m]);
        let (pa, pb, pc) = (polygon[a], polygon[b], polygon[c]);
        let turn = cross(pa, pb, pc);
        let span = (pb[0] - pa[0]).hypot(pb[1] - pa[1]) * (pc[0] - pb[0]).hypot(pc[1] - pb[1]);
        let collinear = turn.abs() <= 1e-12 * span;
        let ear = !collinear
            && turn > 0.0
            && !(0..m).any(|q| {
                let p = ring[q];
                if p == a || p == b || p == c {
                    return false;
                }
                let (prev, next) = (polygon[ring[(q + m - 1) % m]], polygon[ring[(q + 1) % m]]);
                let reflex = cross(prev, polygon[p], next) <= 0.0;
                let point = polygon[p];
                reflex
                    && cross(pa, pb, point) >= 0.0
                    && cross(pb, pc, point) >= 0.0
                    && cross(pc, pa, point) >= 0.0
            });
        if collinear || ear {
            if ear {
                triangles.push([a, b, c]);
            }
            ring.remove(k);
            misses = 0;
            k = (k + m - 2) % (m - 1); // back to the previous vertex
        } else {
            misses += 1;
            if misses > m {
                break;
            }
            k += 1;
        }
    }
    for pos in 1..ring.len().saturating_sub(1) {
        triangles.push([ring[0], ring[pos], ring[pos + 1]]);
    }
    triangles
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{SitePolygon, SpeedZoneView};
    use serde_json::Value;

    fn area_of(polygon: &[[f64; 2]], triangle: [usize; 3]) -> f64 {
        0.5 * cross(polygon[triangle[0]], polygon[triangle[1]], polygon[triangle[2]])
    }

    /// Whether `point` is strictly inside `polygon` (crossing number).
    fn inside(polygon: &[[f64; 2]], point: [f64; 2]) -> bool {
        let n = polygon.len();
        let mut inside = false;
        for i in 0..n {
            let (a, b) = (polygon[i], polygon[(i + 1) % n]);
            if (a[1] > point[1]) != (b[1] > point[1]) {
                let x = a[0] + (point[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
                if point[0] < x {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// The triangles cover the polygon exactly: every one counter-clockwise with area, its
    /// centroid inside the polygon, their areas summing to the polygon's.
    fn check_cover(polygon: &[[f64; 2]], expected_triangles: std::ops::RangeInclusive<usize>) {
        let triangles = triangulate(polygon);
        assert!(expected_triangles.contains(&triangles.len()), "{polygon:?}: {triangles:?}");
        let mut total = 0.0;
        for &triangle in &triangles {
            let area = area_of(polygon, triangle);
            assert!(area > 0.0, "{polygon:?}: {triangle:?} has area {area}");
            let [a, b, c] = triangle.map(|i| polygon[i]);
            let centre = [(a[0] + b[0] + c[0]) / 3.0, (a[1] + b[1] + c[1]) / 3.0];
            assert!(inside(polygon, centre), "{polygon:?}: {triangle:?} lies outside");
            total += area;
        }
        let expected = 0.5 * twice_area(polygon).abs();
        assert!((total - expected).abs() < 1e-9, "{polygon:?}: {total} vs {expected}");
    }

    #[test]
    fn ear_clipping_covers_convex_concave_and_collinear_polygons() {
        check_cover(&[[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]], 2..=2);
        // Clockwise input.
        check_cover(&[[0.0, 0.0], [0.0, 1.0], [2.0, 1.0], [2.0, 0.0]], 2..=2);
        // An L.
        check_cover(
            &[[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, 1.0], [1.0, 2.0], [0.0, 2.0]],
            4..=4,
        );
        // A comb: three teeth pointing up.
        let comb = [
            [0.0, 0.0],
            [5.0, 0.0],
            [5.0, 3.0],
            [4.0, 3.0],
            [4.0, 1.0],
            [3.0, 1.0],
            [3.0, 3.0],
            [2.0, 3.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 3.0],
            [0.0, 3.0],
        ];
        check_cover(&comb, 10..=10);
        // A rectangle with a vertex in the middle of each long side: no triangle without area.
        check_cover(
            &[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, 1.0], [0.0, 1.0]],
            2..=4,
        );
        // A star (every other vertex reflex).
        let star: Vec<[f64; 2]> = (0..10)
            .map(|i| {
                let angle = i as f64 * std::f64::consts::PI / 5.0;
                let radius = if i % 2 == 0 { 2.0 } else { 0.8 };
                [radius * angle.cos(), radius * angle.sin()]
            })
            .collect();
        check_cover(&star, 8..=8);
        // A many-sided circle.
        let circle: Vec<[f64; 2]> = (0..400)
            .map(|i| {
                let angle = i as f64 * std::f64::consts::TAU / 400.0;
                [angle.cos(), angle.sin()]
            })
            .collect();
        check_cover(&circle, 398..=398);
        assert!(triangulate(&[[0.0, 0.0], [1.0, 0.0]]).is_empty());
    }

    fn polygon(name: &str, rect: [f64; 4]) -> SitePolygon {
        let [x0, y0, x1, y1] = rect;
        SitePolygon { name: name.into(), polygon: vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]] }
    }

    fn json(derived: &Derived) -> Value {
        serde_json::from_slice(&derived.payload).expect("json")
    }

    #[test]
    fn the_site_scene_has_the_wall_every_obstacle_and_zone() {
        let site = SiteView {
            name: "test".into(),
            width_m: 10.0,
            height_m: 6.0,
            obstacles: vec![
                polygon("shelf", [1.0, 1.0, 4.0, 2.0]),
                SitePolygon {
                    name: "ell".into(),
                    polygon: vec![
                        [5.0, 1.0],
                        [7.0, 1.0],
                        [7.0, 2.0],
                        [6.0, 2.0],
                        [6.0, 3.0],
                        [5.0, 3.0],
                    ],
                },
            ],
            keepout: vec![polygon("charger", [8.0, 0.0, 10.0, 1.0])],
            speed_zones: vec![SpeedZoneView {
                name: "aisle".into(),
                polygon: polygon("", [1.0, 2.0, 4.0, 3.0]).polygon,
                max_speed_m_per_s: 0.3,
            }],
            grid: None,
            map_origin_m: [0.0, 0.0],
        };
        let out = site_messages(&site, 2_000_000_000);
        assert_eq!(out.len(), 1, "no grid, no map transform");
        assert_eq!((out[0].topic.as_str(), out[0].schema), (SITE_TOPIC, SchemaId::SceneUpdate));
        let scene = json(&out[0]);
        let entities = scene["entities"].as_array().cloned().unwrap_or_default();
        let ids: Vec<&str> = entities.iter().filter_map(|e| e["id"].as_str()).collect();
        assert_eq!(
            ids,
            ["wall", "obstacle/shelf", "obstacle/ell", "keepout/charger", "speed_zone/aisle"]
        );
        let wall = &entities[0]["lines"][0];
        assert_eq!((wall["type"].as_u64(), wall["points"][2]["x"].as_f64()), (Some(1), Some(10.0)));
        assert_eq!(wall["points"][2]["y"], 6.0);
        // The L: 4 top triangles, 2 per side for its 6 sides; 12 points (top and bottom).
        let ell = &entities[2];
        assert_eq!(ell["metadata"][1], serde_json::json!({"key": "name", "value": "ell"}));
        let triangles = &ell["triangles"][0];
        assert_eq!(triangles["indices"].as_array().map(Vec::len), Some(3 * (4 + 12)));
        assert_eq!(triangles["points"].as_array().map(Vec::len), Some(12));
        assert_eq!(triangles["points"][0]["z"], OBSTACLE_HEIGHT_M);
        assert_eq!(ell["lines"][0]["points"].as_array().map(Vec::len), Some(6));
        let keepout = &entities[3];
        assert_eq!(keepout["triangles"][0]["indices"].as_array().map(Vec::len), Some(6));
        assert!(keepout["triangles"][0]["color"]["r"].as_f64() > Some(0.9), "red");
        assert!(keepout["triangles"][0]["color"]["a"].as_f64() < Some(0.5), "translucent");
        let zone = &entities[4];
        assert_eq!(zone["texts"][0]["text"], "aisle ≤ 0.3 m/s");
        let label_x = zone["texts"][0]["pose"]["position"]["x"].as_f64().unwrap_or(f64::NAN);
        assert!((label_x - 2.5).abs() < 1e-9, "the label at the zone's centre: {label_x}");
        assert_eq!(zone["metadata"][3]["value"], "0.3");
    }

    #[test]
    fn a_grid_is_a_foxglove_grid_with_its_cells_and_colours() {
        let cells = [0i8, 0, 100, -1, 100, 0];
        let site = SiteView {
            name: "map".into(),
            width_m: 0.15,
            height_m: 0.1,
            obstacles: Vec::new(),
            keepout: Vec::new(),
            speed_zones: Vec::new(),
            grid: Some(GridView {
                resolution_m: 0.05,
                width: 3,
                height: 2,
                origin_m: [0.0, 0.0],
                runs: GridView::encode(&cells),
            }),
            map_origin_m: [-1.5, 2.0],
        };
        let out = site_messages(&site, 0);
        let topics: Vec<&str> = out.iter().map(|d| d.topic.as_str()).collect();
        assert_eq!(topics, [SITE_TOPIC, MAP_TOPIC, TF_TOPIC]);
        let grid = json(&out[1]);
        assert_eq!(grid["column_count"], 3);
        assert_eq!(grid["cell_stride"], GRID_CELL_STRIDE);
        assert_eq!(grid["row_stride"], 3 * GRID_CELL_STRIDE);
        assert_eq!(grid["cell_size"]["x"], 0.05);
        assert_eq!(
            grid["fields"][0],
            serde_json::json!({"name": "occupancy", "offset": 0, "type": 2})
        );
        let data = base64::engine::general_purpose::STANDARD
            .decode(grid["data"].as_str().unwrap_or_default())
            .expect("base64");
        assert_eq!(data.len(), cells.len() * GRID_CELL_STRIDE as usize);
        let decoded: Vec<i8> =
            data.chunks(GRID_CELL_STRIDE as usize).map(|cell| cell[0] as i8).collect();
        assert_eq!(decoded, cells);
        assert_eq!(&data[11..15], &grid_cell_colour(100), "cell 2's colour");
        let tf = json(&out[2]);
        assert_eq!(
            (tf["parent_frame_id"].as_str(), tf["child_frame_id"].as_str()),
            (Some("map"), Some("floor"))
        );
        assert_eq!(tf["translation"]["x"], -1.5);
    }
}
