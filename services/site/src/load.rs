//! Site files and ROS `map_server` / Nav2 maps, read into a [`Site`].
//!
//! `--site FILE` takes either, told apart by their keys: a Nav2 map YAML has `image` and
//! `resolution`; a site file has `bounds`, `map` or polygons.
//!
//! **A Nav2 map** loads as it is: `image` (PGM or PNG, relative to the YAML's directory),
//! `resolution` (m per pixel), `origin` (`[x, y, yaw]` of the lower-left pixel in the map
//! frame; yaw must be 0), `occupied_thresh`, `free_thresh`, `negate`, and `mode` (`trinary`,
//! the default, or `scale`/`raw`, read as trinary). As `map_server` does, a pixel's
//! occupancy is `p = (255 − v) / 255` (`v / 255` with `negate: 1`); above `occupied_thresh`
//! it is occupied, below `free_thresh` free, else unknown. Colour images are averaged to
//! grey; alpha is ignored. The floor frame's origin is the map's lower-left corner, so the
//! map frame is the floor frame moved by `origin` ([`Site::map_origin_m`]).
//!
//! **A site file**:
//! ```yaml
//! name: warehouse            # optional; else the file's stem
//! bounds: { width_m: 24, height_m: 16 }   # optional with a map: its extent
//! map: warehouse_map.yaml    # optional: a Nav2 map YAML, relative to this file
//! obstacles:
//!   - { name: shelf-1, rect: [2.0, 2.0, 10.0, 2.8] }     # x0, y0, x1, y1
//!   - { name: pillar, polygon: [[12, 7], [12.4, 7], [12.4, 7.4], [12, 7.4]] }
//! keepout:
//!   - { name: charger, rect: [22, 0, 24, 2] }
//! speed_zones:
//!   - { name: aisle-2, max_speed_m_per_s: 0.3, rect: [2, 2.8, 10, 4.0] }
//! ```
//! Coordinates are in the floor frame, m. Names are unique within a site.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::geometry::{Point, Polygon, PolygonError};
use crate::site::{Named, OccupancyGrid, Site, SpeedZone};

/// The largest grid a map image may give, in cells (pixels): 4096 × 4096.
pub const MAX_GRID_CELLS: u64 = 4096 * 4096;
/// The largest site side, m.
pub const MAX_SITE_SIDE_M: f64 = 500.0;
/// The most polygons (obstacles and zones together) in one site.
pub const MAX_POLYGONS: usize = 10_000;

/// Why a site could not be loaded. Each names the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum SiteError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The YAML is malformed, or a key has the wrong type.
    #[error("{path} is not a valid {what}: {message}")]
    Yaml {
        /// The file.
        path: PathBuf,
        /// "site file" or "Nav2 map YAML".
        what: &'static str,
        /// The parser's message (with the line and column).
        message: String,
    },
    /// The file is neither a site file nor a Nav2 map.
    #[error(
        "{path} is neither a site file (with `bounds`, `map`, `obstacles`, `keepout` or \
         `speed_zones`) nor a Nav2 map YAML (with `image` and `resolution`)"
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The map's image is missing or cannot be decoded.
    #[error("the map image {image} (named by {path}) cannot be read: {message}")]
    Image {
        /// The map YAML.
        path: PathBuf,
        /// The image file.
        image: PathBuf,
        /// Why.
        message: String,
    },
    /// The map's image holds more cells than [`MAX_GRID_CELLS`].
    #[error(
        "the map image {image} is {width} × {height} pixels; at most {max} cells are held \
         (for example 4096 × 4096): crop the map or lower its resolution",
        max = MAX_GRID_CELLS
    )]
    ImageTooLarge {
        /// The image file.
        image: PathBuf,
        /// Its width, pixels.
        width: u32,
        /// Its height, pixels.
        height: u32,
    },
    /// A value is out of range (a resolution ≤ 0, a threshold outside [0, 1], bounds ≤ 0 …).
    #[error("{path}: `{field}` {problem}")]
    Value {
        /// The file.
        path: PathBuf,
        /// The key.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A polygon is not a simple polygon (it intersects itself, has no area …).
    #[error("{path}: {kind} `{name}`: {source}")]
    Polygon {
        /// The file.
        path: PathBuf,
        /// "obstacle", "keepout zone" or "speed zone".
        kind: &'static str,
        /// Its name.
        name: String,
        /// What is wrong.
        source: PolygonError,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SiteFile {
    name: Option<String>,
    bounds: Option<BoundsFile>,
    map: Option<PathBuf>,
    #[serde(default)]
    obstacles: Vec<ShapeFile>,
    #[serde(default)]
    keepout: Vec<ShapeFile>,
    #[serde(default)]
    speed_zones: Vec<SpeedZoneFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BoundsFile {
    width_m: f64,
    height_m: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ShapeFile {
    name: String,
    polygon: Option<Vec<Point>>,
    rect: Option<[f64; 4]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SpeedZoneFile {
    name: String,
    max_speed_m_per_s: f64,
    polygon: Option<Vec<Point>>,
    rect: Option<[f64; 4]>,
}

/// A Nav2 / `map_server` map YAML.
#[derive(Debug, Deserialize)]
struct MapFile {
    image: PathBuf,
    resolution: f64,
    origin: Vec<f64>,
    #[serde(default = "default_occupied")]
    occupied_thresh: f64,
    #[serde(default = "default_free")]
    free_thresh: f64,
    #[serde(default)]
    negate: i64,
    #[serde(default)]
    #[allow(dead_code)]
    mode: Option<String>,
}

fn default_occupied() -> f64 {
    0.65
}

fn default_free() -> f64 {
    0.196
}

/// Reads a site file or a Nav2 map YAML.
pub fn load(path: &Path) -> Result<Site, SiteError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| SiteError::Read { path: path.to_owned(), source })?;
    let keys: std::collections::BTreeMap<String, serde::de::IgnoredAny> =
        parse(path, &text, "site file")?;
    let has = |key: &str| keys.contains_key(key);
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("site").to_owned();
    if has("image") && has("resolution") {
        let (grid, origin) = load_map(path, &text)?;
        Site::build(stem, None, Some((grid, origin)), Vec::new(), Vec::new(), Vec::new())
            .map_err(|problem| value_error(path, "map", problem))
    } else if ["bounds", "map", "obstacles", "keepout", "speed_zones"].into_iter().any(has) {
        let file: SiteFile = parse(path, &text, "site file")?;
        from_site_file(path, file, stem)
    } else {
        Err(SiteError::UnknownFormat { path: path.to_owned() })
    }
}

fn parse<T: serde::de::DeserializeOwned>(
    path: &Path,
    text: &str,
    what: &'static str,
) -> Result<T, SiteError> {
    serde_saphyr::from_str(text).map_err(|error| SiteError::Yaml {
        path: path.to_owned(),
        what,
        message: error.to_string(),
    })
}

fn value_error(path: &Path, field: &str, problem: String) -> SiteError {
    SiteError::Value { path: path.to_owned(), field: field.to_owned(), problem }
}

fn from_site_file(path: &Path, file: SiteFile, stem: String) -> Result<Site, SiteError> {
    let map = match &file.map {
        Some(map) => {
            let map_path = path.parent().unwrap_or(Path::new(".")).join(map);
            let text = std::fs::read_to_string(&map_path)
                .map_err(|source| SiteError::Read { path: map_path.clone(), source })?;
            Some(load_map(&map_path, &text)?)
        }
        None => None,
    };
    let bounds = match &file.bounds {
        Some(bounds) => {
            for (field, value) in
                [("bounds.width_m", bounds.width_m), ("bounds.height_m", bounds.height_m)]
            {
                if !(value.is_finite() && value > 0.0 && value <= MAX_SITE_SIDE_M) {
                    return Err(value_error(
                        path,
                        field,
                        format!("must be above 0 and at most {MAX_SITE_SIDE_M} m, not {value}"),
                    ));
                }
            }
            Some([bounds.width_m, bounds.height_m])
        }
        None if map.is_some() => None,
        None => {
            return Err(value_error(path, "bounds", "is required without a `map`".to_owned()));
        }
    };
    let total = file.obstacles.len() + file.keepout.len() + file.speed_zones.len();
    if total > MAX_POLYGONS {
        return Err(value_error(
            path,
            "obstacles",
            format!("the site has {total} polygons; at most {MAX_POLYGONS} are held"),
        ));
    }
    let shapes = |shapes: &[ShapeFile], kind: &'static str| -> Result<Vec<Named>, SiteError> {
        shapes
            .iter()
            .map(|shape| {
                let polygon = polygon_of(path, kind, &shape.name, &shape.polygon, &shape.rect)?;
                Ok(Named { name: shape.name.clone(), polygon })
            })
            .collect()
    };
    let obstacles = shapes(&file.obstacles, "obstacle")?;
    let keepout = shapes(&file.keepout, "keepout zone")?;
    let speed_zones = file
        .speed_zones
        .iter()
        .map(|zone| {
            let polygon = polygon_of(path, "speed zone", &zone.name, &zone.polygon, &zone.rect)?;
            if !(zone.max_speed_m_per_s.is_finite() && zone.max_speed_m_per_s > 0.0) {
                return Err(value_error(
                    path,
                    &format!("speed_zones.{}.max_speed_m_per_s", zone.name),
                    format!("must be above 0, not {}", zone.max_speed_m_per_s),
                ));
            }
            Ok(SpeedZone {
                area: Named { name: zone.name.clone(), polygon },
                max_speed_m_per_s: zone.max_speed_m_per_s,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    // `Site::build` checks these too, but cannot say which list an entry is in.
    let extent = bounds.or_else(|| {
        map.as_ref().map(|(grid, _)| {
            [grid.width as f64 * grid.resolution_m, grid.height as f64 * grid.resolution_m]
        })
    });
    let mut seen: std::collections::BTreeMap<&str, &str> = std::collections::BTreeMap::new();
    let areas = (obstacles.iter().map(|area| ("obstacles", area)))
        .chain(keepout.iter().map(|area| ("keepout", area)))
        .chain(speed_zones.iter().map(|zone| ("speed_zones", &zone.area)));
    for (key, area) in areas {
        let field = format!("{key}.{}", area.name);
        if let Some(first) = seen.insert(&area.name, key) {
            return Err(value_error(
                path,
                &field,
                format!("reuses a name already in `{first}`: names are unique within a site"),
            ));
        }
        let (min, max) = area.polygon.bounds();
        if let Some([width_m, height_m]) = extent
            && (max[0] <= 0.0 || max[1] <= 0.0 || min[0] >= width_m || min[1] >= height_m)
        {
            return Err(value_error(
                path,
                &field,
                format!("lies outside the site's bounds [0, {width_m}] × [0, {height_m}] m"),
            ));
        }
    }
    let name = file.name.unwrap_or(stem);
    Site::build(name, bounds, map, obstacles, keepout, speed_zones)
        .map_err(|problem| value_error(path, "obstacles", problem))
}

fn polygon_of(
    path: &Path,
    kind: &'static str,
    name: &str,
    polygon: &Option<Vec<Point>>,
    rect: &Option<[f64; 4]>,
) -> Result<Polygon, SiteError> {
    let error =
        |source| SiteError::Polygon { path: path.to_owned(), kind, name: name.to_owned(), source };
    match (polygon, rect) {
        (Some(vertices), None) => Polygon::new(vertices.clone()).map_err(error),
        (None, Some([x0, y0, x1, y1])) => {
            Polygon::rectangle(x0.min(*x1), y0.min(*y1), x0.max(*x1), y0.max(*y1)).map_err(error)
        }
        _ => Err(value_error(
            path,
            &format!("{kind} `{name}`"),
            "needs exactly one of `polygon` and `rect`".to_owned(),
        )),
    }
}

/// Reads a Nav2 map: its grid, and the floor origin's place in the map frame.
fn load_map(path: &Path, text: &str) -> Result<(OccupancyGrid, [f64; 2]), SiteError> {
    let map: MapFile = parse(path, text, "Nav2 map YAML")?;
    if !(map.resolution.is_finite() && map.resolution > 0.0) {
        return Err(value_error(
            path,
            "resolution",
            format!("must be above 0 m per pixel, not {}", map.resolution),
        ));
    }
    for (field, value) in
        [("occupied_thresh", map.occupied_thresh), ("free_thresh", map.free_thresh)]
    {
        if !(0.0..=1.0).contains(&value) {
            return Err(value_error(path, field, format!("must be in [0, 1], not {value}")));
        }
    }
    if map.free_thresh > map.occupied_thresh {
        return Err(value_error(
            path,
            "free_thresh",
            format!(
                "({}) must not be above occupied_thresh ({})",
                map.free_thresh, map.occupied_thresh
            ),
        ));
    }
    let origin = match map.origin.as_slice() {
        [x, y, yaw] if x.is_finite() && y.is_finite() && *yaw == 0.0 => [*x, *y],
        [_, _, yaw] if *yaw != 0.0 => {
            return Err(value_error(
                path,
                "origin",
                format!("has a yaw of {yaw} rad; only maps with yaw 0 are supported"),
            ));
        }
        _ => {
            return Err(value_error(
                path,
                "origin",
                "must be three finite numbers [x, y, yaw]".to_owned(),
            ));
        }
    };
    let image_path = path.parent().unwrap_or(Path::new(".")).join(&map.image);
    let image_error = |message: String| SiteError::Image {
        path: path.to_owned(),
        image: image_path.clone(),
        message,
    };
    let reader = image::ImageReader::open(&image_path)
        .map_err(|error| image_error(error.to_string()))?
        .with_guessed_format()
        .map_err(|error| image_error(error.to_string()))?;
    let (width, height) =
        reader.into_dimensions().map_err(|error| image_error(error.to_string()))?;
    if u64::from(width) * u64::from(height) > MAX_GRID_CELLS {
        return Err(SiteError::ImageTooLarge { image: image_path, width, height });
    }
    let side_m = f64::from(width.max(height)) * map.resolution;
    if side_m > MAX_SITE_SIDE_M {
        return Err(value_error(
            path,
            "resolution",
            format!("makes the map {side_m:.1} m across; at most {MAX_SITE_SIDE_M} m is held"),
        ));
    }
    let mut reader = image::ImageReader::open(&image_path)
        .map_err(|error| image_error(error.to_string()))?
        .with_guessed_format()
        .map_err(|error| image_error(error.to_string()))?;
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(width);
    limits.max_image_height = Some(height);
    reader.limits(limits);
    let image = reader.decode().map_err(|error| image_error(error.to_string()))?;
    let (w, h) = (image.width() as usize, image.height() as usize);
    let mut cells = vec![0i8; w * h];
    let mut set = |col: u32, row: u32, value: f64| {
        let occupancy = if map.negate != 0 { value / 255.0 } else { (255.0 - value) / 255.0 };
        let cell = if occupancy > map.occupied_thresh {
            100
        } else if occupancy < map.free_thresh {
            0
        } else {
            -1
        };
        // Image row 0 is the top of the map: the highest y.
        cells[(h - 1 - row as usize) * w + col as usize] = cell;
    };
    if image.color().has_color() {
        // As map_server does, a colour pixel's value is the plain average of its red, green
        // and blue (not a luminance, which weighs green far above red and blue).
        for (col, row, pixel) in image.to_rgb8().enumerate_pixels() {
            let [r, g, b] = pixel.0;
            set(col, row, (f64::from(r) + f64::from(g) + f64::from(b)) / 3.0);
        }
    } else {
        for (col, row, pixel) in image.to_luma8().enumerate_pixels() {
            set(col, row, f64::from(pixel.0[0]));
        }
    }
    Ok((OccupancyGrid { resolution_m: map.resolution, width: w, height: h, cells }, origin))
}
