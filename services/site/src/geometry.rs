//! Plane geometry of the floor frame: points, segments and simple polygons.
//!
//! Every length is in metres, floor frame F. Pure; no allocation outside [`Polygon::new`].

/// A point `[x_m, y_m]`, floor frame.
pub type Point = [f64; 2];

/// The distance between two points, m.
pub fn distance_m(a: Point, b: Point) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// The point of the segment `a → b` nearest to `point`.
pub fn nearest_on_segment(point: Point, a: Point, b: Point) -> Point {
    let along = [b[0] - a[0], b[1] - a[1]];
    let length_sq = along[0] * along[0] + along[1] * along[1];
    let share = if length_sq > 0.0 {
        (((point[0] - a[0]) * along[0] + (point[1] - a[1]) * along[1]) / length_sq).clamp(0.0, 1.0)
    } else {
        0.0
    };
    [a[0] + share * along[0], a[1] + share * along[1]]
}

/// The distance from `point` to the segment `a → b`, m.
pub fn segment_distance_m(point: Point, a: Point, b: Point) -> f64 {
    distance_m(point, nearest_on_segment(point, a, b))
}

/// The lowest and the highest corner of the axis-aligned box round `points`.
pub fn bounding_box(points: &[Point]) -> (Point, Point) {
    let mut min = [f64::INFINITY; 2];
    let mut max = [f64::NEG_INFINITY; 2];
    for point in points {
        for axis in 0..2 {
            min[axis] = min[axis].min(point[axis]);
            max[axis] = max[axis].max(point[axis]);
        }
    }
    (min, max)
}

/// Twice the signed area of the triangle `a, b, c` (positive when counter-clockwise).
fn cross(a: Point, b: Point, c: Point) -> f64 {
    (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
}

/// Whether the closed segments `a → b` and `c → d` share a point.
pub fn segments_intersect(a: Point, b: Point, c: Point, d: Point) -> bool {
    let (d1, d2) = (cross(c, d, a), cross(c, d, b));
    let (d3, d4) = (cross(a, b, c), cross(a, b, d));
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0))
        && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0))
    {
        return true;
    }
    let on = |p: Point, q: Point, r: Point, side: f64| {
        side == 0.0
            && r[0] >= p[0].min(q[0])
            && r[0] <= p[0].max(q[0])
            && r[1] >= p[1].min(q[1])
            && r[1] <= p[1].max(q[1])
    };
    on(c, d, a, d1) || on(c, d, b, d2) || on(a, b, c, d3) || on(a, b, d, d4)
}

/// The distance between the segments `a → b` and `c → d`, m (0 when they cross).
pub fn segment_segment_distance_m(a: Point, b: Point, c: Point, d: Point) -> f64 {
    if segments_intersect(a, b, c, d) {
        return 0.0;
    }
    segment_distance_m(a, c, d)
        .min(segment_distance_m(b, c, d))
        .min(segment_distance_m(c, a, b))
        .min(segment_distance_m(d, a, b))
}

/// Why a list of vertices is not a simple polygon.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PolygonError {
    /// Fewer than three vertices.
    #[error("a polygon needs at least 3 vertices, this one has {0}")]
    TooFewVertices(usize),
    /// More vertices than [`MAX_POLYGON_VERTICES`].
    #[error("a polygon may have at most {max} vertices, this one has {count}", max = MAX_POLYGON_VERTICES)]
    TooManyVertices {
        /// How many it has.
        count: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("vertex {index} is not a finite point")]
    NotFinite {
        /// The vertex, from 0.
        index: usize,
    },
    /// Its area is zero (every vertex on one line, or repeated).
    #[error("the polygon has no area (its vertices are on one line)")]
    NoArea,
    /// Two of its edges that do not follow each other cross or touch.
    #[error("the polygon intersects itself: edge {first} ({a:?} → {b:?}) crosses edge {second}")]
    SelfIntersecting {
        /// The first edge, from 0 (edge i joins vertex i to vertex i + 1).
        first: usize,
        /// The second edge.
        second: usize,
        /// The first edge's start.
        a: Point,
        /// The first edge's end.
        b: Point,
    },
}

/// The most vertices one polygon may have.
pub const MAX_POLYGON_VERTICES: usize = 4096;

/// A simple polygon (no two edges cross), stored counter-clockwise.
#[derive(Debug, Clone, PartialEq)]
pub struct Polygon {
    vertices: Vec<Point>,
    min: Point,
    max: Point,
}

impl Polygon {
    /// The polygon with `vertices` (in either orientation; the last joins the first).
    pub fn new(mut vertices: Vec<Point>) -> Result<Self, PolygonError> {
        if vertices.len() < 3 {
            return Err(PolygonError::TooFewVertices(vertices.len()));
        }
        if vertices.len() > MAX_POLYGON_VERTICES {
            return Err(PolygonError::TooManyVertices { count: vertices.len() });
        }
        if let Some(index) = vertices.iter().position(|v| !(v[0].is_finite() && v[1].is_finite())) {
            return Err(PolygonError::NotFinite { index });
        }
        let n = vertices.len();
        for first in 0..n {
            for second in first + 1..n {
                let adjacent = second == first + 1 || (first == 0 && second == n - 1);
                let (a, b) = (vertices[first], vertices[(first + 1) % n]);
                let (c, d) = (vertices[second], vertices[(second + 1) % n]);
                let crossing = if adjacent {
                    // Neighbours share a vertex; they may not fold back over each other.
                    let shared = if second == first + 1 { b } else { a };
                    let (p, q) = if second == first + 1 { (a, d) } else { (b, c) };
                    cross(p, shared, q) == 0.0
                        && (q[0] - shared[0]) * (p[0] - shared[0])
                            + (q[1] - shared[1]) * (p[1] - shared[1])
                            > 0.0
                } else {
                    segments_intersect(a, b, c, d)
                };
                if crossing {
                    return Err(PolygonError::SelfIntersecting { first, second, a, b });
                }
            }
        }
        let area2: f64 = (0..n)
            .map(|i| {
                let (a, b) = (vertices[i], vertices[(i + 1) % n]);
                a[0] * b[1] - b[0] * a[1]
            })
            .sum();
        if area2.abs() < 1e-12 {
            return Err(PolygonError::NoArea);
        }
        if area2 < 0.0 {
            vertices.reverse();
        }
        let (min, max) = bounding_box(&vertices);
        Ok(Self { vertices, min, max })
    }

    /// The axis-aligned rectangle `[x0, x1] × [y0, y1]`.
    pub fn rectangle(x0_m: f64, y0_m: f64, x1_m: f64, y1_m: f64) -> Result<Self, PolygonError> {
        Self::new(vec![[x0_m, y0_m], [x1_m, y0_m], [x1_m, y1_m], [x0_m, y1_m]])
    }

    /// Its vertices, counter-clockwise.
    pub fn vertices(&self) -> &[Point] {
        &self.vertices
    }

    /// Its bounding box: lowest corner, highest corner.
    pub fn bounds(&self) -> (Point, Point) {
        (self.min, self.max)
    }

    /// Its edges, each from one vertex to the next, counter-clockwise.
    pub fn edges(&self) -> impl Iterator<Item = (Point, Point)> + '_ {
        let n = self.vertices.len();
        (0..n).map(move |i| (self.vertices[i], self.vertices[(i + 1) % n]))
    }

    /// Its area, m².
    pub fn area_m2(&self) -> f64 {
        0.5 * self.edges().map(|(a, b)| a[0] * b[1] - b[0] * a[1]).sum::<f64>()
    }

    /// Whether `point` is inside (the boundary counts as inside).
    pub fn contains(&self, point: Point) -> bool {
        if point[0] < self.min[0]
            || point[0] > self.max[0]
            || point[1] < self.min[1]
            || point[1] > self.max[1]
        {
            return false;
        }
        let mut inside = false;
        for (a, b) in self.edges() {
            if segment_distance_m(point, a, b) == 0.0 {
                return true;
            }
            if (a[1] > point[1]) != (b[1] > point[1]) {
                let x = a[0] + (point[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
                if point[0] < x {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// The distance from `point` to the polygon, m: 0 inside.
    pub fn distance_m(&self, point: Point) -> f64 {
        if self.contains(point) {
            return 0.0;
        }
        self.boundary_distance_m(point)
    }

    /// The distance from `point` to the polygon's boundary, m (inside or out).
    pub fn boundary_distance_m(&self, point: Point) -> f64 {
        self.edges().map(|(a, b)| segment_distance_m(point, a, b)).fold(f64::INFINITY, f64::min)
    }

    /// A lower bound of [`Polygon::distance_m`] from its bounding box (cheap, for culling).
    pub fn bounds_distance_m(&self, point: Point) -> f64 {
        let dx = (self.min[0] - point[0]).max(point[0] - self.max[0]).max(0.0);
        let dy = (self.min[1] - point[1]).max(point[1] - self.max[1]).max(0.0);
        dx.hypot(dy)
    }

    /// The distance from the segment `a → b` to the polygon, m: 0 when it enters it.
    pub fn segment_distance_m(&self, a: Point, b: Point) -> f64 {
        if self.contains(a) || self.contains(b) {
            return 0.0;
        }
        self.edges()
            .map(|(c, d)| segment_segment_distance_m(a, b, c, d))
            .fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clockwise_square_is_stored_counter_clockwise_and_answers_distances() {
        let square =
            Polygon::new(vec![[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]).expect("square");
        assert!(square.area_m2() > 0.0);
        assert!((square.area_m2() - 1.0).abs() < 1e-12);
        assert!(square.contains([0.5, 0.5]));
        assert!(square.contains([1.0, 0.5]), "the boundary is inside");
        assert!(!square.contains([1.5, 0.5]));
        assert_eq!(square.distance_m([0.5, 0.5]), 0.0);
        assert!((square.distance_m([2.0, 0.5]) - 1.0).abs() < 1e-12);
        assert!((square.distance_m([2.0, 2.0]) - 2f64.sqrt()).abs() < 1e-12);
        assert!((square.segment_distance_m([-1.0, 2.0], [2.0, 2.0]) - 1.0).abs() < 1e-12);
        assert_eq!(square.segment_distance_m([-1.0, 0.5], [2.0, 0.5]), 0.0, "passes through");
    }

    #[test]
    fn bad_polygons_are_refused_with_the_reason() {
        assert_eq!(
            Polygon::new(vec![[0.0, 0.0], [1.0, 0.0]]),
            Err(PolygonError::TooFewVertices(2))
        );
        assert_eq!(
            Polygon::new(vec![[0.0, 0.0], [1e-7, 0.0], [0.0, 1e-7]]),
            Err(PolygonError::NoArea)
        );
        // Vertices on one line fold back over each other.
        let flat = Polygon::new(vec![[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]);
        assert!(matches!(flat, Err(PolygonError::SelfIntersecting { .. })), "{flat:?}");
        assert_eq!(
            Polygon::new(vec![[0.0, 0.0], [f64::NAN, 0.0], [1.0, 1.0]]),
            Err(PolygonError::NotFinite { index: 1 })
        );
        // A bow tie: edges 0 and 2 cross.
        let bow_tie = Polygon::new(vec![[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]);
        assert!(
            matches!(bow_tie, Err(PolygonError::SelfIntersecting { first: 0, second: 2, .. })),
            "{bow_tie:?}"
        );
        // A spike that folds back on its own edge.
        let folded = Polygon::new(vec![[0.0, 0.0], [2.0, 0.0], [1.0, 0.0], [1.0, 1.0]]);
        assert!(matches!(folded, Err(PolygonError::SelfIntersecting { .. })), "{folded:?}");
    }

    #[test]
    fn segments_touching_at_an_end_intersect() {
        assert!(segments_intersect([0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]));
        assert!(!segments_intersect([0.0, 0.0], [1.0, 0.0], [0.0, 0.1], [1.0, 0.1]));
        assert!(
            (segment_segment_distance_m([0.0, 0.0], [1.0, 0.0], [0.0, 0.1], [1.0, 0.1]) - 0.1)
                .abs()
                < 1e-12
        );
    }
}
