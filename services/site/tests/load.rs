//! Site files and Nav2 maps: the example sites load, a Nav2 map matches the polygons it was
//! drawn from, and bad files are refused with errors that name the file and the problem.

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use site::{BlockedBy, MAX_GRID_CELLS, PolygonError, Site, SiteError, load};

/// A robot's footprint, m (the fleet's default).
const RADIUS_M: f64 = 0.23;

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/sites")
}

/// Every example site, by file: its size, m.
const EXAMPLES: [(&str, f64, f64); 5] = [
    ("lab.yaml", 12.0, 8.0),
    ("lab_map.yaml", 12.0, 8.0),
    ("lab_on_map.yaml", 12.0, 8.0),
    ("vex_field.yaml", 3.66, 3.66),
    ("warehouse.yaml", 30.0, 20.0),
];

#[test]
fn every_example_site_loads_with_its_size_and_room_for_a_robot() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(examples())
        .expect("examples/sites")
        .map(|entry| entry.expect("entry").path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "yaml"))
        .collect();
    files.sort();
    let names: Vec<String> = files
        .iter()
        .map(|f| f.file_name().expect("a name").to_string_lossy().into_owned())
        .collect();
    let expected: Vec<&str> = EXAMPLES.iter().map(|(name, _, _)| *name).collect();
    assert_eq!(names, expected, "a new example site needs its size in EXAMPLES");
    for (file, (name, width_m, height_m)) in files.iter().zip(EXAMPLES) {
        let site = load(file).unwrap_or_else(|error| panic!("{name}: {error}"));
        assert!(
            (site.width_m() - width_m).abs() < 1e-9 && (site.height_m() - height_m).abs() < 1e-9,
            "{name}: {} × {} m",
            site.width_m(),
            site.height_m()
        );
        let middle = [0.5 * width_m, 0.5 * height_m];
        let free = site.nearest_free(middle, RADIUS_M).unwrap_or_else(|| {
            panic!("{name}: a footprint of {RADIUS_M} m fits nowhere");
        });
        assert!(site.fits(free, RADIUS_M).is_ok(), "{name}: {free:?}");
        assert!(site.has_obstacles(), "{name}");
    }
}

#[test]
fn the_example_sites_hold_what_their_files_say() {
    let warehouse = load(&examples().join("warehouse.yaml")).expect("warehouse");
    assert_eq!(warehouse.name(), "warehouse");
    assert_eq!((warehouse.obstacles().len(), warehouse.keepout().len()), (14, 2));
    assert_eq!(warehouse.speed_limit_m_per_s([8.0, 4.8]), Some(0.3), "aisle A1");
    let blocked = warehouse.fits([8.0, 3.5], RADIUS_M).expect_err("in a shelf");
    assert_eq!(blocked.by, BlockedBy::Obstacle("shelf-A1".into()));
    let blocked = warehouse.fits([1.0, 19.0], RADIUS_M).expect_err("in the office");
    assert_eq!(blocked.by, BlockedBy::Keepout("office".into()));
    let vex = load(&examples().join("vex_field.yaml")).expect("vex field");
    assert_eq!(vex.name(), "vex-field");
    let blocked = vex.fits([1.83, 1.83], RADIUS_M).expect_err("under the ladder");
    assert_eq!(blocked.by, BlockedBy::Obstacle("ladder".into()));
    let lab = load(&examples().join("lab.yaml")).expect("lab");
    assert_eq!(lab.map_origin_m(), [0.0, 0.0]);
    assert!(lab.grid().is_none());
}

/// lab.yaml's obstacles alone (the map has no keepout zones).
fn lab_obstacles() -> Site {
    let lab = load(&examples().join("lab.yaml")).expect("lab");
    Site::build(
        "lab-obstacles".into(),
        Some([lab.width_m(), lab.height_m()]),
        None,
        lab.obstacles().to_vec(),
        vec![],
        vec![],
    )
    .expect("lab's obstacles")
}

#[test]
fn the_nav2_lab_map_matches_the_polygons_it_was_drawn_from() {
    let map = load(&examples().join("lab_map.yaml")).expect("lab map");
    assert_eq!(map.name(), "lab_map");
    assert_eq!(map.map_origin_m(), [-2.0, -1.0]);
    let grid = map.grid().expect("a grid");
    assert_eq!((grid.width, grid.height, grid.resolution_m), (240, 160, 0.05));
    assert!(map.obstacles().is_empty() && map.keepout().is_empty());
    // Only free and occupied pixels: the obstacles' 2662 cells (their areas over 5 cm²).
    let polygons = lab_obstacles();
    let area_m2: f64 = polygons.obstacles().iter().map(|a| a.polygon.area_m2()).sum();
    let occupied = grid.cells.iter().filter(|&&c| c == 100).count();
    assert_eq!(occupied, (area_m2 / 0.05f64.powi(2)).round() as usize);
    assert_eq!(occupied, 2662);
    assert!(grid.cells.iter().all(|&c| c == 0 || c == 100));
    // `fits` agrees at random points, but within a cell of an obstacle's edge.
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let (mut compared, mut near_edges, mut blocked) = (0, 0, 0);
    for _ in 0..5_000 {
        let point = [rng.random_range(-0.2..12.2), rng.random_range(-0.2..8.2)];
        let by_map = map.fits(point, RADIUS_M);
        let by_polygons = polygons.fits(point, RADIUS_M);
        compared += 1;
        if let Err(b) = &by_map {
            blocked += 1;
            assert!(matches!(b.by, BlockedBy::Grid | BlockedBy::Wall), "{b:?}");
        }
        if by_map.is_ok() != by_polygons.is_ok() {
            let off_by_m = (polygons.clearance_m(point) - RADIUS_M).abs();
            assert!(
                off_by_m <= 0.05,
                "at {point:?}: map {by_map:?}, polygons {by_polygons:?} ({off_by_m} m off)"
            );
            near_edges += 1;
        }
    }
    println!("{compared} points, {blocked} blocked, {near_edges} disagree within a cell");
    assert!(blocked > 500 && blocked < 4_500, "{blocked}");
    // The same for free segments, well clear of the edges.
    for _ in 0..300 {
        let a = [rng.random_range(0.0..12.0), rng.random_range(0.0..8.0)];
        let b = [rng.random_range(0.0..12.0), rng.random_range(0.0..8.0)];
        let tight = polygons.segment_free(a, b, RADIUS_M + 0.06);
        let loose = polygons.segment_free(a, b, RADIUS_M - 0.06);
        let by_map = map.segment_free(a, b, RADIUS_M);
        assert!(!tight || by_map, "{a:?} → {b:?}: free by 6 cm but not by the map");
        assert!(loose || !by_map, "{a:?} → {b:?}: blocked by 6 cm but free by the map");
    }
}

#[test]
fn a_site_file_lays_its_polygons_over_the_map() {
    let site = load(&examples().join("lab_on_map.yaml")).expect("lab on the map");
    assert_eq!(site.name(), "lab-on-map");
    assert_eq!((site.width_m(), site.height_m()), (12.0, 8.0), "the map's extent");
    assert_eq!(site.map_origin_m(), [-2.0, -1.0]);
    assert!(site.grid().is_some());
    assert_eq!(site.obstacles()[0].name, "cart");
    assert_eq!(site.keepout()[0].name, "laser-cell");
    let by = |point| site.fits(point, RADIUS_M).map_err(|blocked| blocked.by);
    assert_eq!(by([1.75, 1.4]), Err(BlockedBy::Grid), "table-1, in the map");
    assert_eq!(by([3.4, 6.8]), Err(BlockedBy::Obstacle("cart".into())));
    assert_eq!(by([11.2, 0.7]), Err(BlockedBy::Keepout("laser-cell".into())));
    assert_eq!(by([3.0, 5.0]), Ok(()));
    assert_eq!(site.speed_limit_m_per_s([6.0, 3.5]), Some(0.3), "the doorway");
    let view = site.view();
    assert_eq!(view.map_origin_m, [-2.0, -1.0]);
    assert_eq!(view.grid.expect("grid").cells().as_ref(), Some(&site.grid().expect("grid").cells));
    // The outlines: the cart and the laser cell closed, the map's cell edges open.
    let closed = site.outlines().iter().filter(|o| o.closed).count();
    assert_eq!(closed, 2);
    assert!(site.outlines().len() > closed, "the map's edges");
}

/// A binary (P5) PGM; `rows` from the top.
fn write_pgm(path: &Path, width: usize, rows: &[&[u8]]) {
    let mut bytes = format!("P5\n{width} {}\n255\n", rows.len()).into_bytes();
    for row in rows {
        assert_eq!(row.len(), width);
        bytes.extend_from_slice(row);
    }
    std::fs::write(path, bytes).expect("write pgm");
}

/// A Nav2 map YAML `name` naming `image`, with `extra` lines.
fn write_map(dir: &Path, name: &str, image: &str, extra: &str) -> PathBuf {
    let path = dir.join(name);
    let text = format!(
        "image: {image}\nresolution: 0.1\norigin: [1.5, -3, 0]\noccupied_thresh: 0.65\n{extra}"
    );
    std::fs::write(&path, text).expect("write map yaml");
    path
}

fn cells_of(path: &Path) -> Vec<i8> {
    let site = load(path).unwrap_or_else(|error| panic!("{}: {error}", path.display()));
    site.grid().expect("grid").cells.clone()
}

#[test]
fn negate_flips_the_pixels_meaning() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Top row: black, white, mid-grey, black; bottom row: white, black, black, black.
    write_pgm(&dir.path().join("m.pgm"), 4, &[&[0, 255, 128, 0], &[255, 0, 0, 0]]);
    let plain = write_map(dir.path(), "plain.yaml", "m.pgm", "free_thresh: 0.25\nnegate: 0\n");
    let negated = write_map(dir.path(), "neg.yaml", "m.pgm", "free_thresh: 0.25\nnegate: 1\n");
    // Row 0 is the bottom of the image. Black is occupied, white free; negated, the reverse.
    // Mid-grey is unknown either way.
    assert_eq!(cells_of(&plain), [0, 100, 100, 100, 100, 0, -1, 100]);
    assert_eq!(cells_of(&negated), [100, 0, 0, 0, 0, 100, -1, 0]);
    let site = load(&plain).expect("plain");
    assert_eq!(site.map_origin_m(), [1.5, -3.0], "integers in `origin` are fine");
    assert!((site.width_m() - 0.4).abs() < 1e-12 && (site.height_m() - 0.2).abs() < 1e-12);
}

#[test]
fn unknown_pixels_read_as_map_server_reads_them() {
    // map_saver writes unknown as 205: an occupancy of 50/255 ≈ 0.196. Below a free_thresh
    // of 0.25 (Nav2's default) map_server reads it as free; with ROS 1's 0.196 as unknown.
    let dir = tempfile::tempdir().expect("tempdir");
    write_pgm(&dir.path().join("u.pgm"), 3, &[&[254, 205, 0]]);
    let nav2 = write_map(dir.path(), "nav2.yaml", "u.pgm", "free_thresh: 0.25\n");
    let ros1 = write_map(dir.path(), "ros1.yaml", "u.pgm", "free_thresh: 0.196\n");
    let default = write_map(dir.path(), "default.yaml", "u.pgm", "");
    assert_eq!(cells_of(&nav2), [0, 0, 100]);
    assert_eq!(cells_of(&ros1), [0, -1, 100]);
    assert_eq!(cells_of(&default), [0, -1, 100], "free_thresh defaults to 0.196");
    // Unknown blocks.
    let site = load(&ros1).expect("ros1");
    let blocked = site.fits([0.15, 0.05], 0.01).expect_err("unknown");
    assert_eq!(blocked.by, BlockedBy::Grid);
}

#[test]
fn a_png_map_loads_like_the_pgm() {
    let dir = tempfile::tempdir().expect("tempdir");
    // The lab map again, as a grey PNG.
    let pgm = image::open(examples().join("lab_map.pgm")).expect("decode lab_map.pgm");
    pgm.save(dir.path().join("lab.png")).expect("write png");
    let yaml = std::fs::read_to_string(examples().join("lab_map.yaml")).expect("lab_map.yaml");
    std::fs::write(dir.path().join("lab.yaml"), yaml.replace("lab_map.pgm", "lab.png"))
        .expect("write yaml");
    let png = load(&dir.path().join("lab.yaml")).expect("png map");
    let original = load(&examples().join("lab_map.yaml")).expect("pgm map");
    assert_eq!(png.grid(), original.grid());
    assert_eq!(png.map_origin_m(), [-2.0, -1.0]);
    // A colour PNG with alpha: each pixel's red, green and blue are averaged (as map_server
    // does), and alpha is ignored. Pure green averages to 85: an occupancy of 0.67.
    let mut rgba = image::RgbaImage::new(4, 1);
    for (x, pixel) in [[0, 255, 0, 255], [255, 255, 255, 0], [250, 250, 250, 255], [120, 0, 0, 255]]
        .into_iter()
        .enumerate()
    {
        rgba.put_pixel(x as u32, 0, image::Rgba(pixel));
    }
    rgba.save(dir.path().join("colour.png")).expect("write png");
    let colour = write_map(dir.path(), "colour.yaml", "colour.png", "free_thresh: 0.25\n");
    assert_eq!(cells_of(&colour), [100, 0, 0, 100]);
}

/// Writes `text` as `name` in `dir` and loads it, expecting an error.
fn refused(dir: &Path, name: &str, text: &str) -> (PathBuf, SiteError) {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write");
    match load(&path) {
        Ok(site) => panic!("{name} loaded: {:?}", site.view()),
        Err(error) => (path, error),
    }
}

fn assert_names(error: &SiteError, parts: &[&str]) {
    let message = error.to_string();
    for part in parts {
        assert!(message.contains(part), "`{part}` not in: {message}");
    }
}

#[test]
fn bad_maps_are_refused_naming_the_file_and_the_problem() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    write_pgm(&d.join("ok.pgm"), 2, &[&[254, 0]]);

    let (path, error) = refused(d, "broken.yaml", "bounds: { width_m: 12, height_m: [\n");
    assert!(matches!(error, SiteError::Yaml { what: "site file", .. }), "{error:?}");
    assert_names(&error, &[&path.display().to_string(), "is not a valid site file"]);

    let (path, error) =
        refused(d, "typed.yaml", "image: ok.pgm\nresolution: fine\norigin: [0, 0, 0]\n");
    assert!(matches!(error, SiteError::Yaml { what: "Nav2 map YAML", .. }), "{error:?}");
    assert_names(&error, &[&path.display().to_string(), "Nav2 map YAML"]);

    let (path, error) =
        refused(d, "missing.yaml", "image: nowhere.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n");
    assert!(matches!(&error, SiteError::Image { image, .. } if image.ends_with("nowhere.pgm")));
    assert_names(&error, &[&path.display().to_string(), "nowhere.pgm", "cannot be read"]);

    for resolution in ["0", "-0.05", "0.0"] {
        let (path, error) = refused(
            d,
            "resolution.yaml",
            &format!("image: ok.pgm\nresolution: {resolution}\norigin: [0, 0, 0]\n"),
        );
        assert!(
            matches!(&error, SiteError::Value { field, .. } if field == "resolution"),
            "{error:?}"
        );
        let shown = format!("not {}", resolution.parse::<f64>().expect("a number"));
        assert_names(&error, &[&path.display().to_string(), "`resolution`", "above 0", &shown]);
    }

    // A header claiming 5000 × 5000 pixels, and no pixels: only the header is read.
    std::fs::write(d.join("huge.pgm"), "P5\n5000 5000\n255\n").expect("write");
    let (_, error) =
        refused(d, "huge.yaml", "image: huge.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n");
    assert!(
        matches!(&error, SiteError::ImageTooLarge { width: 5000, height: 5000, image }
            if image.ends_with("huge.pgm")),
        "{error:?}"
    );
    assert_names(
        &error,
        &[
            &d.join("huge.pgm").display().to_string(),
            "5000 × 5000",
            &format!("at most {MAX_GRID_CELLS} cells"),
            "4096 × 4096",
        ],
    );

    let (path, error) =
        refused(d, "yaw.yaml", "image: ok.pgm\nresolution: 0.05\norigin: [0, 0, 0.5]\n");
    assert!(matches!(&error, SiteError::Value { field, .. } if field == "origin"), "{error:?}");
    assert_names(&error, &[&path.display().to_string(), "yaw of 0.5"]);

    let (path, error) = refused(
        d,
        "thresholds.yaml",
        "image: ok.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nfree_thresh: 0.7\n",
    );
    assert!(matches!(&error, SiteError::Value { field, .. } if field == "free_thresh"));
    assert_names(&error, &[&path.display().to_string(), "occupied_thresh"]);

    // A site file naming a map that is not there.
    let (_, error) = refused(d, "on_nothing.yaml", "map: no_map.yaml\n");
    assert!(
        matches!(&error, SiteError::Read { path, .. } if path.ends_with("no_map.yaml")),
        "{error:?}"
    );
    assert_names(&error, &["no_map.yaml", "cannot read"]);
    let error = load(&d.join("absent.yaml")).expect_err("no file");
    assert!(matches!(error, SiteError::Read { .. }), "{error:?}");
    assert_names(&error, &["absent.yaml"]);
}

#[test]
fn bad_site_files_are_refused_naming_the_file_and_the_problem() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let bounds = "bounds: { width_m: 10, height_m: 5 }\n";

    let (path, error) = refused(
        d,
        "bow_tie.yaml",
        &format!(
            "{bounds}obstacles:\n  - {{ name: bow, polygon: [[1, 1], [2, 2], [2, 1], [1, 2]] }}\n"
        ),
    );
    assert!(
        matches!(&error, SiteError::Polygon {
            kind: "obstacle",
            name,
            source: PolygonError::SelfIntersecting { .. },
            ..
        } if name == "bow"),
        "{error:?}"
    );
    assert_names(&error, &[&path.display().to_string(), "obstacle `bow`", "intersects itself"]);

    let (path, error) = refused(d, "neither.yaml", "title: a floor\nsize: 3\n");
    assert!(matches!(error, SiteError::UnknownFormat { .. }), "{error:?}");
    assert_names(&error, &[&path.display().to_string(), "neither a site file", "Nav2 map"]);

    let (path, error) = refused(
        d,
        "outside.yaml",
        &format!("{bounds}obstacles:\n  - {{ name: far, rect: [11, 1, 12, 2] }}\n"),
    );
    assert!(
        matches!(&error, SiteError::Value { field, .. } if field == "obstacles.far"),
        "{error:?}"
    );
    assert_names(&error, &[&path.display().to_string(), "`obstacles.far`", "outside", "[0, 10]"]);
    let (_, error) = refused(
        d,
        "outside_keepout.yaml",
        &format!("{bounds}keepout:\n  - {{ name: below, rect: [1, -3, 2, -1] }}\n"),
    );
    assert_names(&error, &["`keepout.below`", "outside"]);
    // Partly outside is fine (a wall-mounted charger overhangs nothing).
    let path = d.join("overhang.yaml");
    std::fs::write(&path, format!("{bounds}obstacles:\n  - {{ name: o, rect: [9, 1, 11, 2] }}\n"))
        .expect("write");
    load(&path).expect("an obstacle partly outside loads");

    let (path, error) = refused(
        d,
        "duplicate.yaml",
        &format!(
            "{bounds}obstacles:\n  - {{ name: shelf, rect: [1, 1, 2, 2] }}\n\
             keepout:\n  - {{ name: shelf, rect: [3, 1, 4, 2] }}\n"
        ),
    );
    assert!(
        matches!(&error, SiteError::Value { field, .. } if field == "keepout.shelf"),
        "{error:?}"
    );
    assert_names(&error, &[&path.display().to_string(), "already in `obstacles`", "unique"]);

    let (path, error) = refused(
        d,
        "stopped.yaml",
        &format!(
            "{bounds}speed_zones:\n  - {{ name: stop, max_speed_m_per_s: 0, rect: [1, 1, 2, 2] }}\n"
        ),
    );
    assert!(
        matches!(&error, SiteError::Value { field, .. }
            if field == "speed_zones.stop.max_speed_m_per_s"),
        "{error:?}"
    );
    assert_names(&error, &[&path.display().to_string(), "must be above 0, not 0"]);

    let (path, error) = refused(
        d,
        "both.yaml",
        &format!(
            "{bounds}obstacles:\n  - {{ name: two, rect: [1, 1, 2, 2], \
             polygon: [[1, 1], [2, 1], [2, 2]] }}\n"
        ),
    );
    assert!(matches!(error, SiteError::Value { .. }), "{error:?}");
    assert_names(
        &error,
        &[&path.display().to_string(), "`two`", "exactly one of `polygon` and `rect`"],
    );
    let (_, error) =
        refused(d, "neither_shape.yaml", &format!("{bounds}obstacles:\n  - {{ name: none }}\n"));
    assert_names(&error, &["`none`", "exactly one of"]);

    let (path, error) = refused(d, "no_bounds.yaml", "obstacles: []\n");
    assert!(matches!(&error, SiteError::Value { field, .. } if field == "bounds"), "{error:?}");
    assert_names(&error, &[&path.display().to_string(), "required without a `map`"]);

    let (_, error) = refused(d, "flat.yaml", "bounds: { width_m: 0, height_m: 5 }\n");
    assert_names(&error, &["`bounds.width_m`", "must be above 0"]);

    let (_, error) = refused(d, "typo.yaml", &format!("{bounds}obstacle: []\n"));
    assert!(matches!(error, SiteError::Yaml { .. }), "unknown keys are refused: {error:?}");
    assert_names(&error, &["obstacle"]);
}
