//! A site's geometry in one place.
//!
//! [`Site`] holds the bounds (its wall), the static obstacles (polygons, and an occupancy
//! grid from a ROS `map_server`/Nav2 map), the keepout zones and the speed-limit zones, and
//! answers the questions everyone asks of them:
//! - does a footprint fit here ([`Site::fits`], naming what it overlaps);
//! - the clearance to the nearest obstacle ([`Site::clearance_m`]);
//! - is a segment free for a footprint ([`Site::segment_free`]);
//! - the nearest point where a footprint fits ([`Site::nearest_free`]);
//! - the outlines for ORCA ([`Site::outlines`]);
//! - the speed limit here and the cap ahead of a zone ([`Site::speed_limit_m_per_s`],
//!   [`Site::speed_cap_m_per_s`]);
//! - what a footprint is pressed into, for the simulator's contacts ([`Site::penetrations`]);
//! - the route round obstacles and keepout zones ([`Planner::plan`]).
//!
//! The coordinator (validation, routes, avoidance), the simulator (contacts), the recorder
//! and, through `GET /api/site` ([`Site::view`]), the dashboard all use it. The plain walled
//! rectangle is one site among others ([`Site::rectangle`], [`Site::vex_field`]).
//!
//! Files: [`load`] reads a site file (YAML polygons, optionally over a grid map) or a Nav2
//! map YAML as it is.
//!
//! Pure except for [`load`]: no clock; everything is in the floor frame, m.

pub mod field;
pub mod geometry;
pub mod load;
pub mod plan;
mod site;

pub use field::ClearanceField;
pub use geometry::{Point, Polygon, PolygonError};
pub use load::{MAX_GRID_CELLS, SiteError, load};
pub use plan::{PlanError, Planner, Route};
pub use site::{
    Blocked, BlockedBy, FIELD_CELL_M, MAX_FIELD_CELLS, Named, OccupancyGrid, Outline, Penetration,
    Site, SpeedZone, VEX_FIELD_M,
};
