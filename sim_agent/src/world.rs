//! [`World`]: every simulated robot of one process on one site, where footprints collide
//! with each other, the site's wall and its obstacles.
//!
//! Each robot is a [`SimRobot`] (motors, wheels, chassis) with a circular footprint. The
//! world steps them together in the robots' sub-steps; between the two halves of every
//! sub-step ([`SimRobot::drive_substep`], [`SimRobot::finish_substep`]) it resolves contacts
//! between footprints, between footprints and the site's perimeter wall, and between
//! footprints and the site's solid obstacles ([`WorldConfig::site`]: its obstacle polygons
//! and the occupied or unknown cells of its occupancy grid; keepout zones are not solid),
//! with impulses:
//!
//! - **Normal impulses** (sequential impulses, accumulated and clamped at ≥ 0) keep the
//!   closing speed of every pair at most `gap / h`: a pair still apart may close its gap in
//!   this sub-step but not more (a speculative contact, so nothing tunnels), and a pair that
//!   overlaps by more than [`WorldConfig::slop_m`] is pushed apart at a fraction of the
//!   overlap per sub-step. Collisions faster than [`WorldConfig::bounce_speed_m_per_s`]
//!   bounce with [`WorldConfig::restitution`].
//! - **Friction impulses** at the contact point (Coulomb, `|λ_t| ≤ μ·λ_n`) oppose sliding
//!   of the two rims; they also turn the bodies.
//! - Impulses change only the chassis' velocity. The wheels keep turning as they were, so in
//!   the next sub-step traction fights the change, and a push harder than traction makes
//!   the wheels slip. That is how a contact shows in the pushed robot's odometry, as it would
//!   on a real robot.
//!
//! An obstacle is a static body like the wall: a footprint meets it at the points of the
//! obstacle nearest to its centre, one per polygon edge (or grid cell) within reach, so a
//! body pushed into a shelf's corner, or into the inner corner of an L-shaped obstacle or a
//! map's room, is held as by two walls. Speculative contacts keep it from tunnelling into or
//! through an obstacle however thin.
//!
//! **Contacts are events.** A pair *touches* when its gap is at most
//! [`WorldConfig::touch_gap_m`] and stops touching when the gap opens beyond
//! [`WorldConfig::release_gap_m`] (hysteresis, so resting contact is one event). A body and
//! an obstacle are one pair ([`Touched::Obstacle`]; the whole occupancy grid is one,
//! [`Touched::Grid`]), whichever of its edges or cells the body presses on. Each new touch
//! is one [`robot::Contact`] for each robot involved (what it touched, where, the closing
//! speed), counted per robot and kept in a world log ([`World::take_events`]).
//!
//! **Neighbour search** is a uniform grid rebuilt every sub-step (a counting sort of the
//! bodies into cells at least one footprint diameter wide), so a step costs O(n), not O(n²).
//! Obstacles are looked up per body: the site's clearance field rules out, in one read, a
//! body far from every obstacle; near one, polygons are culled by their bounding boxes.
//!
//! With no other body near and no wall or obstacle within reach, a robot's sub-step is
//! exactly [`SimRobot::step`]'s: the world adds nothing. The world is pure and
//! deterministic: bodies are visited in the order they were added, obstacles in the site's
//! order.

use std::sync::Arc;

use nalgebra::Vector2;
use proto::RobotId;
use robot::Contact;
use site::geometry::{distance_m as distance, nearest_on_segment};
use site::{BlockedBy, OccupancyGrid, Penetration, Site};

use crate::physics::{PendingSubstep, SimRobot};

/// The name a contact with the site's occupancy grid gives as its obstacle
/// ([`robot::Contact::obstacle`]).
pub const GRID_OBSTACLE: &str = "grid";

/// Settings of a [`World`].
#[derive(Debug, Clone)]
pub struct WorldConfig {
    /// The site: its bounds are where the walls stand (x = 0 and x = width, y = 0 and
    /// y = height), its obstacle polygons and occupancy grid are solid (its keepout and speed
    /// zones are not).
    pub site: Arc<Site>,
    /// Whether the perimeter wall exists (the VEX field is walled). Default true.
    pub walls: bool,
    /// Longest sub-step, s; every [`World::step`] is split into equal sub-steps no longer
    /// than this (the robots' own default). Default 0.001.
    pub substep_s: f64,
    /// Coefficient of restitution of a collision faster than `bounce_speed_m_per_s`
    /// (0 = no bounce). Default 0.2.
    pub restitution: f64,
    /// Closing speed above which a collision bounces, m/s. Default 0.1.
    pub bounce_speed_m_per_s: f64,
    /// Coulomb friction between two footprints' rims, or a rim and the wall. Default 0.3.
    pub contact_friction_mu: f64,
    /// Overlap tolerated without correction, m. Default 0.0005.
    pub slop_m: f64,
    /// Share of the overlap beyond `slop_m` removed per sub-step. Default 0.2.
    pub overlap_correction: f64,
    /// A pair whose gap is at most this touches (a contact event), m. Default 0.001.
    pub touch_gap_m: f64,
    /// A touching pair whose gap opens beyond this no longer touches, m. Default 0.005.
    pub release_gap_m: f64,
    /// Sequential-impulse iterations per sub-step. Default 8.
    pub solver_iterations: usize,
}

impl WorldConfig {
    /// The walled `site` with the default contact model.
    pub fn new(site: Arc<Site>) -> Self {
        Self {
            site,
            walls: true,
            substep_s: 0.001,
            restitution: 0.2,
            bounce_speed_m_per_s: 0.1,
            contact_friction_mu: 0.3,
            slop_m: 0.0005,
            overlap_correction: 0.2,
            touch_gap_m: 0.001,
            release_gap_m: 0.005,
            solver_iterations: 8,
        }
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), WorldError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        let checks: [(&'static str, f64, bool); 8] = [
            ("substep_s", self.substep_s, positive(self.substep_s)),
            ("restitution", self.restitution, (0.0..=1.0).contains(&self.restitution)),
            (
                "bounce_speed_m_per_s",
                self.bounce_speed_m_per_s,
                non_negative(self.bounce_speed_m_per_s),
            ),
            (
                "contact_friction_mu",
                self.contact_friction_mu,
                non_negative(self.contact_friction_mu),
            ),
            ("slop_m", self.slop_m, non_negative(self.slop_m)),
            (
                "overlap_correction",
                self.overlap_correction,
                (0.0..=1.0).contains(&self.overlap_correction),
            ),
            ("touch_gap_m", self.touch_gap_m, non_negative(self.touch_gap_m)),
            (
                "release_gap_m",
                self.release_gap_m,
                non_negative(self.release_gap_m) && self.release_gap_m >= self.touch_gap_m,
            ),
        ];
        for (field, value, ok) in checks {
            if !ok {
                return Err(WorldError::Config { field, value });
            }
        }
        if self.solver_iterations == 0 {
            return Err(WorldError::Config { field: "solver_iterations", value: 0.0 });
        }
        Ok(())
    }
}

/// Why a world or a body could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// A [`WorldConfig`] field is out of range.
    #[error("world config: `{field}` = {value} is out of range")]
    Config {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// Another body already has this id.
    #[error("robot id `{0}` is already in the world")]
    DuplicateId(RobotId),
    /// The footprint radius is not a finite positive number.
    #[error("robot `{robot_id}`: footprint radius {radius_m} m must be finite and > 0")]
    Footprint {
        /// The robot.
        robot_id: RobotId,
        /// The radius given.
        radius_m: f64,
    },
    /// The robot would start overlapping another body, the wall or an obstacle.
    #[error("robot `{robot_id}` would start overlapping {what}")]
    Overlap {
        /// The robot.
        robot_id: RobotId,
        /// What it would overlap (`robot r3`, `the wall`, ``obstacle `shelf-A1` ``,
        /// `an occupied cell of the map`).
        what: String,
    },
}

/// What a footprint touched, in a [`WorldContact`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Touched {
    /// The body with this index.
    Body(usize),
    /// The wall on this side.
    Wall(WallSide),
    /// The site's obstacle with this index in [`Site::obstacles`].
    Obstacle(usize),
    /// The site's occupancy grid (its occupied and unknown cells).
    Grid,
}

/// One side of the field's perimeter wall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum WallSide {
    /// x = 0.
    Left,
    /// x = width.
    Right,
    /// y = 0.
    Bottom,
    /// y = height.
    Top,
}

/// A contact as the world logged it: body `body` touched `other` at `point_floor_m`.
/// A robot-robot contact is logged once, with `body` the lower index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldContact {
    /// World time when it began, s.
    pub time_s: f64,
    /// The body (index in the world).
    pub body: usize,
    /// What it touched.
    pub other: Touched,
    /// Where, floor frame, m.
    pub point_floor_m: [f64; 2],
    /// Closing speed along the contact normal, m/s.
    pub relative_speed_m_per_s: f64,
}

/// One robot in the world.
#[derive(Debug, Clone)]
struct Body {
    id: RobotId,
    robot: SimRobot,
    radius_m: f64,
    /// Contacts not yet taken by the robot's loop.
    contacts: Vec<Contact>,
    contacts_total: u64,
}

/// A candidate contact of one sub-step.
#[derive(Debug, Clone, Copy)]
struct Constraint {
    a: usize,
    other: Touched,
    /// Unit normal from `a` toward the other body (or from `a` toward the wall or the
    /// obstacle's nearest point: `a` may not move along it faster than the gap allows).
    normal: Vector2<f64>,
    /// Distance between the rims at the sub-step's start, m (negative: overlap).
    gap_m: f64,
    /// Closing speed the normal impulse must not exceed, m/s (negative: must separate).
    max_closing_m_per_s: f64,
    normal_mass_kg: f64,
    tangent_mass_kg: f64,
    normal_impulse_n_s: f64,
    tangent_impulse_n_s: f64,
}

/// Per-body velocities while the solver iterates.
#[derive(Debug, Clone, Copy, Default)]
struct SolverBody {
    velocity_m_per_s: Vector2<f64>,
    omega_rad_per_s: f64,
    inv_mass_per_kg: f64,
    inv_inertia_per_kg_m2: f64,
    radius_m: f64,
}

/// A point of a solid obstacle within reach of a footprint.
#[derive(Debug, Clone, Copy)]
struct SolidPoint {
    other: Touched,
    /// Unit normal from the footprint's centre toward the point.
    normal: Vector2<f64>,
    /// The footprint's rim to the point, m (negative: overlap).
    gap_m: f64,
}

/// Margin on the clearance field's bound before a body is taken to be clear of every
/// obstacle, m (the bound is stored as `f32`).
const FIELD_CULL_MARGIN_M: f64 = 0.001;
/// Largest number of cells along one axis of the neighbour grid.
const MAX_GRID_CELLS_PER_AXIS: usize = 256;
/// Contacts kept per robot before its loop takes them; beyond it the oldest are dropped
/// (a robot whose loop stopped must not grow memory). The counts stay exact.
const MAX_PENDING_CONTACTS: usize = 64;

/// Every robot of one process on one field. See the module docs.
#[derive(Debug, Clone)]
pub struct World {
    config: WorldConfig,
    bodies: Vec<Body>,
    time_s: f64,
    /// Pairs touching after the last sub-step, sorted.
    touching: Vec<(usize, Touched)>,
    events: Vec<WorldContact>,
    max_overlap_m: f64,
    /// Whether the site has anything solid besides its wall.
    solid: bool,
    scratch: Scratch,
}

/// Buffers reused every sub-step (no allocation once warm).
#[derive(Debug, Clone, Default)]
struct Scratch {
    pending: Vec<PendingSubstep>,
    solver: Vec<SolverBody>,
    constraints: Vec<Constraint>,
    solid_points: Vec<SolidPoint>,
    touching: Vec<(usize, Touched)>,
    cell_of_body: Vec<usize>,
    cell_start: Vec<usize>,
    cell_bodies: Vec<usize>,
    cell_fill: Vec<usize>,
}

impl World {
    /// An empty world, or the error naming the bad field of `config`.
    pub fn new(config: WorldConfig) -> Result<Self, WorldError> {
        config.validate()?;
        let solid = !config.site.obstacles().is_empty() || config.site.grid().is_some();
        Ok(Self {
            config,
            bodies: Vec::new(),
            time_s: 0.0,
            touching: Vec::new(),
            events: Vec::new(),
            max_overlap_m: 0.0,
            solid,
            scratch: Scratch::default(),
        })
    }

    /// Adds robot `id` with a footprint of `footprint_radius_m` around its chassis centre, at
    /// the robot's current truth pose, and returns its index. Refuses a duplicate id, a bad
    /// radius, and a start overlapping another body, the wall or an obstacle (the error
    /// names the deepest one).
    pub fn add(
        &mut self,
        id: RobotId,
        robot: SimRobot,
        footprint_radius_m: f64,
    ) -> Result<usize, WorldError> {
        if self.bodies.iter().any(|body| body.id == id) {
            return Err(WorldError::DuplicateId(id));
        }
        if !(footprint_radius_m.is_finite() && footprint_radius_m > 0.0) {
            return Err(WorldError::Footprint { robot_id: id, radius_m: footprint_radius_m });
        }
        let position = position_of(&robot);
        if self.config.walls
            && wall_gaps(&self.config, position, footprint_radius_m)
                .iter()
                .any(|(_, g, _)| *g < 0.0)
        {
            return Err(WorldError::Overlap { robot_id: id, what: "the wall".into() });
        }
        if self.solid {
            let mut overlaps: Vec<Penetration> = Vec::new();
            self.config.site.penetrations(
                [position.x, position.y],
                footprint_radius_m,
                &mut overlaps,
            );
            if let Some(deepest) =
                overlaps.into_iter().max_by(|a, b| a.depth_m.total_cmp(&b.depth_m))
            {
                let by = match deepest.obstacle {
                    Some(name) => BlockedBy::Obstacle(name),
                    None => BlockedBy::Grid,
                };
                return Err(WorldError::Overlap { robot_id: id, what: by.to_string() });
            }
        }
        for other in &self.bodies {
            let gap =
                (position_of(&other.robot) - position).norm() - other.radius_m - footprint_radius_m;
            if gap < 0.0 {
                return Err(WorldError::Overlap {
                    robot_id: id,
                    what: format!("robot {}", other.id),
                });
            }
        }
        self.bodies.push(Body {
            id,
            robot,
            radius_m: footprint_radius_m,
            contacts: Vec::new(),
            contacts_total: 0,
        });
        Ok(self.bodies.len() - 1)
    }

    /// Advances every robot by `dt_s` with the powers last written to each, in equal
    /// sub-steps no longer than [`WorldConfig::substep_s`]. A non-finite or non-positive
    /// `dt_s` does nothing.
    pub fn step(&mut self, dt_s: f64) {
        if !dt_s.is_finite() || dt_s <= 0.0 || self.bodies.is_empty() {
            return;
        }
        // The small allowance keeps 0.025 / 0.001 at 25 sub-steps, as `SimRobot::step` does.
        let n_substeps = (dt_s / self.config.substep_s - 1e-9).ceil().max(1.0) as u64;
        let substep_s = dt_s / n_substeps as f64;
        for _ in 0..n_substeps {
            self.substep(substep_s);
        }
    }

    /// Number of robots.
    pub fn len(&self) -> usize {
        self.bodies.len()
    }

    /// Whether the world has no robot.
    pub fn is_empty(&self) -> bool {
        self.bodies.is_empty()
    }

    /// The configuration.
    pub fn config(&self) -> &WorldConfig {
        &self.config
    }

    /// World time, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Index of the robot with `id`.
    pub fn index_of(&self, id: &RobotId) -> Option<usize> {
        self.bodies.iter().position(|body| &body.id == id)
    }

    /// Id of body `idx`. Panics if `idx` is out of range (a caller bug).
    pub fn id(&self, idx: usize) -> &RobotId {
        &self.bodies[idx].id
    }

    /// Footprint radius of body `idx`, m. Panics if `idx` is out of range.
    pub fn footprint_radius_m(&self, idx: usize) -> f64 {
        self.bodies[idx].radius_m
    }

    /// The simulated robot `idx` (truth, encoders). Panics if `idx` is out of range.
    pub fn robot(&self, idx: usize) -> &SimRobot {
        &self.bodies[idx].robot
    }

    /// The simulated robot `idx`, mutably (powers, encoder reads). Panics if out of range.
    pub fn robot_mut(&mut self, idx: usize) -> &mut SimRobot {
        &mut self.bodies[idx].robot
    }

    /// Moves robot `idx`'s contacts since the last call into `out` (read and clear).
    pub fn take_contacts(&mut self, idx: usize, out: &mut Vec<Contact>) {
        out.append(&mut self.bodies[idx].contacts);
    }

    /// Contacts of robot `idx` since it was added.
    pub fn contacts_total(&self, idx: usize) -> u64 {
        self.bodies[idx].contacts_total
    }

    /// The name of the obstacle `touched` is (its name in the site, [`GRID_OBSTACLE`] for
    /// the grid), or `None` for a body or the wall.
    pub fn obstacle_name(&self, touched: Touched) -> Option<&str> {
        match touched {
            Touched::Obstacle(index) => {
                self.config.site.obstacles().get(index).map(|area| area.name.as_str())
            }
            Touched::Grid => Some(GRID_OBSTACLE),
            Touched::Body(_) | Touched::Wall(_) => None,
        }
    }

    /// The world's contact log since the last call (read and clear).
    pub fn take_events(&mut self) -> Vec<WorldContact> {
        std::mem::take(&mut self.events)
    }

    /// The deepest overlap of two footprints (or a footprint and the wall or an obstacle)
    /// seen at the start of any sub-step so far, m (0 if none).
    pub fn max_overlap_m(&self) -> f64 {
        self.max_overlap_m
    }

    fn substep(&mut self, h_s: f64) {
        let mut scratch = std::mem::take(&mut self.scratch);
        scratch.pending.clear();
        for body in &mut self.bodies {
            scratch.pending.push(body.robot.drive_substep(h_s));
        }
        self.collect_constraints(h_s, &mut scratch);
        self.detect_touches(&mut scratch);
        if !scratch.constraints.is_empty() {
            self.solve(&mut scratch);
        }
        for (body, pending) in self.bodies.iter_mut().zip(scratch.pending.drain(..)) {
            body.robot.finish_substep(pending, h_s);
        }
        self.time_s += h_s;
        self.scratch = scratch;
    }

    /// Every pair (and body-wall pair) close enough that this sub-step's motion could close
    /// its gap, with the closing speed it may have.
    fn collect_constraints(&mut self, h_s: f64, scratch: &mut Scratch) {
        scratch.constraints.clear();
        scratch.solver.clear();
        for body in &self.bodies {
            scratch.solver.push(SolverBody {
                velocity_m_per_s: body.robot.velocity_floor(),
                omega_rad_per_s: body.robot.truth_twist_floor().omega_rad_per_s,
                inv_mass_per_kg: 1.0 / body.robot.mass_kg(),
                inv_inertia_per_kg_m2: 1.0 / body.robot.yaw_inertia_kg_m2(),
                radius_m: body.radius_m,
            });
        }
        let reach_m = |speed_m_per_s: f64| speed_m_per_s * h_s * 2.0 + self.config.release_gap_m;
        // Body-wall pairs.
        if self.config.walls {
            for (idx, body) in self.bodies.iter().enumerate() {
                let speed = scratch.solver[idx].velocity_m_per_s.norm();
                let position = position_of(&body.robot);
                for (side, gap_m, normal) in wall_gaps(&self.config, position, body.radius_m) {
                    if gap_m <= reach_m(speed) {
                        let constraint =
                            self.constraint(scratch, idx, Touched::Wall(side), normal, gap_m, h_s);
                        scratch.constraints.push(constraint);
                    }
                }
            }
        }
        // Body-obstacle pairs: every obstacle point within reach, an obstacle's together.
        if self.solid {
            let site = Arc::clone(&self.config.site);
            for (idx, body) in self.bodies.iter().enumerate() {
                let speed = scratch.solver[idx].velocity_m_per_s.norm();
                let position = position_of(&body.robot);
                let center = [position.x, position.y];
                let reach = reach_m(speed);
                let limit_m = body.radius_m + reach;
                if site.field().lower_bound_m(center) > limit_m + FIELD_CULL_MARGIN_M {
                    continue;
                }
                solid_points(&site, center, body.radius_m, reach, &mut scratch.solid_points);
                for point_idx in 0..scratch.solid_points.len() {
                    let SolidPoint { other, normal, gap_m } = scratch.solid_points[point_idx];
                    let constraint = self.constraint(scratch, idx, other, normal, gap_m, h_s);
                    scratch.constraints.push(constraint);
                }
            }
        }
        // Body-body pairs, through the grid.
        let Some(grid) = self.build_grid(scratch) else { return };
        for idx in 0..self.bodies.len() {
            let position = position_of(&self.bodies[idx].robot);
            let cell = scratch.cell_of_body[idx];
            let (cx, cy) = (cell % grid.nx, cell / grid.nx);
            for ny in cy.saturating_sub(1)..=(cy + 1).min(grid.ny - 1) {
                for nx in cx.saturating_sub(1)..=(cx + 1).min(grid.nx - 1) {
                    let neighbour_cell = ny * grid.nx + nx;
                    let members =
                        scratch.cell_start[neighbour_cell]..scratch.cell_start[neighbour_cell + 1];
                    for member in members {
                        let other = scratch.cell_bodies[member];
                        if other <= idx {
                            continue;
                        }
                        let offset = position_of(&self.bodies[other].robot) - position;
                        let distance_m = offset.norm();
                        let gap_m =
                            distance_m - self.bodies[idx].radius_m - self.bodies[other].radius_m;
                        let closing = scratch.solver[idx].velocity_m_per_s.norm()
                            + scratch.solver[other].velocity_m_per_s.norm();
                        if gap_m > reach_m(closing) {
                            continue;
                        }
                        // Coincident centres (never from a valid start): any fixed normal.
                        let normal = if distance_m > 1e-12 {
                            offset / distance_m
                        } else {
                            Vector2::new(1.0, 0.0)
                        };
                        let constraint =
                            self.constraint(scratch, idx, Touched::Body(other), normal, gap_m, h_s);
                        scratch.constraints.push(constraint);
                    }
                }
            }
        }
    }

    fn constraint(
        &self,
        scratch: &Scratch,
        a: usize,
        other: Touched,
        normal: Vector2<f64>,
        gap_m: f64,
        h_s: f64,
    ) -> Constraint {
        let body_a = &scratch.solver[a];
        let (inv_mass_b, inv_inertia_b, radius_b, velocity_b) = match other {
            Touched::Body(b) => {
                let body_b = &scratch.solver[b];
                (
                    body_b.inv_mass_per_kg,
                    body_b.inv_inertia_per_kg_m2,
                    body_b.radius_m,
                    body_b.velocity_m_per_s,
                )
            }
            Touched::Wall(_) | Touched::Obstacle(_) | Touched::Grid => {
                (0.0, 0.0, 0.0, Vector2::zeros())
            }
        };
        let inv_normal = body_a.inv_mass_per_kg + inv_mass_b;
        let inv_tangent = inv_normal
            + body_a.radius_m * body_a.radius_m * body_a.inv_inertia_per_kg_m2
            + radius_b * radius_b * inv_inertia_b;
        let closing_m_per_s = (body_a.velocity_m_per_s - velocity_b).dot(&normal);
        let max_closing_m_per_s = if gap_m > 0.0 {
            gap_m / h_s
        } else {
            let overlap_m = (-gap_m - self.config.slop_m).max(0.0);
            -self.config.overlap_correction * overlap_m / h_s
        };
        let bounce =
            gap_m <= self.config.touch_gap_m && closing_m_per_s > self.config.bounce_speed_m_per_s;
        let max_closing_m_per_s = if bounce {
            max_closing_m_per_s.min(-self.config.restitution * closing_m_per_s)
        } else {
            max_closing_m_per_s
        };
        Constraint {
            a,
            other,
            normal,
            gap_m,
            max_closing_m_per_s,
            normal_mass_kg: 1.0 / inv_normal,
            tangent_mass_kg: 1.0 / inv_tangent,
            normal_impulse_n_s: 0.0,
            tangent_impulse_n_s: 0.0,
        }
    }

    /// New touches become contact events; touches whose gap opened end. An obstacle's
    /// points within reach of a body (its constraints follow each other) are one pair, at
    /// the nearest of them.
    fn detect_touches(&mut self, scratch: &mut Scratch) {
        scratch.touching.clear();
        let mut next = 0;
        while next < scratch.constraints.len() {
            let first = scratch.constraints[next];
            let key = (first.a, first.other);
            let mut constraint = first;
            next += 1;
            while let Some(more) = scratch.constraints.get(next)
                && (more.a, more.other) == key
            {
                if more.gap_m < constraint.gap_m {
                    constraint = *more;
                }
                next += 1;
            }
            self.max_overlap_m = self.max_overlap_m.max(-constraint.gap_m);
            let was_touching = self.touching.binary_search(&key).is_ok();
            let touches = constraint.gap_m <= self.config.touch_gap_m
                || (was_touching && constraint.gap_m <= self.config.release_gap_m);
            if !touches {
                continue;
            }
            scratch.touching.push(key);
            if !was_touching {
                self.record_contact(&scratch.solver, &constraint);
            }
        }
        scratch.touching.sort_unstable();
        std::mem::swap(&mut self.touching, &mut scratch.touching);
    }

    fn record_contact(&mut self, solver: &[SolverBody], constraint: &Constraint) {
        let a = constraint.a;
        let position = position_of(&self.bodies[a].robot);
        let point = position + constraint.normal * self.bodies[a].radius_m;
        let velocity_b = match constraint.other {
            Touched::Body(b) => solver[b].velocity_m_per_s,
            Touched::Wall(_) | Touched::Obstacle(_) | Touched::Grid => Vector2::zeros(),
        };
        let closing = (solver[a].velocity_m_per_s - velocity_b).dot(&constraint.normal);
        let relative_speed_m_per_s = closing.max(0.0);
        let point_floor_m = [point.x, point.y];
        self.events.push(WorldContact {
            time_s: self.time_s,
            body: a,
            other: constraint.other,
            point_floor_m,
            relative_speed_m_per_s,
        });
        let other_id = match constraint.other {
            Touched::Body(b) => Some(self.bodies[b].id.clone()),
            Touched::Wall(_) | Touched::Obstacle(_) | Touched::Grid => None,
        };
        let obstacle = self.obstacle_name(constraint.other).map(str::to_owned);
        let a_id = self.bodies[a].id.clone();
        self.push_contact(
            a,
            Contact { other_robot_id: other_id, obstacle, point_floor_m, relative_speed_m_per_s },
        );
        if let Touched::Body(b) = constraint.other {
            self.push_contact(
                b,
                Contact {
                    other_robot_id: Some(a_id),
                    obstacle: None,
                    point_floor_m,
                    relative_speed_m_per_s,
                },
            );
        }
    }

    fn push_contact(&mut self, idx: usize, contact: Contact) {
        let body = &mut self.bodies[idx];
        body.contacts_total += 1;
        if body.contacts.len() >= MAX_PENDING_CONTACTS {
            body.contacts.remove(0);
        }
        body.contacts.push(contact);
    }

    /// Sequential impulses over the sub-step's constraints, then the net impulse of each body
    /// goes to its robot.
    fn solve(&mut self, scratch: &mut Scratch) {
        let mu = self.config.contact_friction_mu;
        for _ in 0..self.config.solver_iterations {
            for constraint in &mut scratch.constraints {
                let (a, other) = (constraint.a, constraint.other);
                let normal = constraint.normal;
                let tangent = Vector2::new(-normal.y, normal.x);
                let (velocity_b, omega_b, radius_b) = match other {
                    Touched::Body(b) => {
                        let body_b = &scratch.solver[b];
                        (body_b.velocity_m_per_s, body_b.omega_rad_per_s, body_b.radius_m)
                    }
                    Touched::Wall(_) | Touched::Obstacle(_) | Touched::Grid => {
                        (Vector2::zeros(), 0.0, 0.0)
                    }
                };
                let body_a = scratch.solver[a];
                // Normal: closing speed at most `max_closing`.
                let closing = (body_a.velocity_m_per_s - velocity_b).dot(&normal);
                let old_normal = constraint.normal_impulse_n_s;
                let wanted = constraint.normal_mass_kg * (closing - constraint.max_closing_m_per_s);
                constraint.normal_impulse_n_s = (old_normal + wanted).max(0.0);
                let normal_step = constraint.normal_impulse_n_s - old_normal;
                // Friction: the rims' sliding speed at the contact point, within μ·λ_n.
                // Rim speed along the tangent: v·t + ω·r for `a` (its rim is at +r·n), and
                // v·t − ω·r for the other body (its rim is at −r·n).
                let rim_a = body_a.velocity_m_per_s.dot(&tangent)
                    + body_a.omega_rad_per_s * body_a.radius_m;
                let rim_b = velocity_b.dot(&tangent) - omega_b * radius_b;
                let sliding = rim_a - rim_b;
                let old_tangent = constraint.tangent_impulse_n_s;
                let limit = mu * constraint.normal_impulse_n_s;
                constraint.tangent_impulse_n_s =
                    (old_tangent + constraint.tangent_mass_kg * sliding).clamp(-limit, limit);
                let tangent_step = constraint.tangent_impulse_n_s - old_tangent;
                // The impulse on `a` is −(λ_n·n + λ_t·t); on the other body +(λ_n·n + λ_t·t).
                let impulse = normal * normal_step + tangent * tangent_step;
                let body_a = &mut scratch.solver[a];
                body_a.velocity_m_per_s -= impulse * body_a.inv_mass_per_kg;
                body_a.omega_rad_per_s -=
                    tangent_step * body_a.radius_m * body_a.inv_inertia_per_kg_m2;
                if let Touched::Body(b) = other {
                    let body_b = &mut scratch.solver[b];
                    body_b.velocity_m_per_s += impulse * body_b.inv_mass_per_kg;
                    body_b.omega_rad_per_s -=
                        tangent_step * body_b.radius_m * body_b.inv_inertia_per_kg_m2;
                }
            }
        }
        for (idx, body) in self.bodies.iter_mut().enumerate() {
            let solved = &scratch.solver[idx];
            let start_velocity = body.robot.velocity_floor();
            let start_omega = body.robot.truth_twist_floor().omega_rad_per_s;
            let dv = solved.velocity_m_per_s - start_velocity;
            let d_omega = solved.omega_rad_per_s - start_omega;
            if dv == Vector2::zeros() && d_omega == 0.0 {
                continue;
            }
            let impulse = dv * body.robot.mass_kg();
            let angular = d_omega * body.robot.yaw_inertia_kg_m2();
            body.robot.apply_impulse(&mut scratch.pending[idx], impulse, angular);
        }
    }

    /// Sorts the bodies into grid cells; `None` when there is at most one body.
    fn build_grid(&self, scratch: &mut Scratch) -> Option<Grid> {
        if self.bodies.len() < 2 {
            return None;
        }
        let max_radius_m = self.bodies.iter().map(|body| body.radius_m).fold(0.0, f64::max);
        let width = self.config.site.width_m();
        let height = self.config.site.height_m();
        let min_cell_m = 2.0 * max_radius_m + 2.0 * self.config.release_gap_m + 0.05;
        let cell_m = min_cell_m
            .max(width / MAX_GRID_CELLS_PER_AXIS as f64)
            .max(height / MAX_GRID_CELLS_PER_AXIS as f64);
        let nx = ((width / cell_m).ceil() as usize).clamp(1, MAX_GRID_CELLS_PER_AXIS);
        let ny = ((height / cell_m).ceil() as usize).clamp(1, MAX_GRID_CELLS_PER_AXIS);
        let cell_index = |value_m: f64, n: usize| -> usize {
            if value_m.is_finite() && value_m > 0.0 {
                ((value_m / cell_m) as usize).min(n - 1)
            } else {
                0
            }
        };
        scratch.cell_of_body.clear();
        scratch.cell_start.clear();
        scratch.cell_start.resize(nx * ny + 1, 0);
        for body in &self.bodies {
            let position = position_of(&body.robot);
            let cell = cell_index(position.y, ny) * nx + cell_index(position.x, nx);
            scratch.cell_of_body.push(cell);
            scratch.cell_start[cell + 1] += 1;
        }
        for cell in 0..nx * ny {
            scratch.cell_start[cell + 1] += scratch.cell_start[cell];
        }
        scratch.cell_bodies.clear();
        scratch.cell_bodies.resize(self.bodies.len(), 0);
        scratch.cell_fill.clear();
        scratch.cell_fill.extend_from_slice(&scratch.cell_start[..nx * ny]);
        for (idx, cell) in scratch.cell_of_body.iter().enumerate() {
            scratch.cell_bodies[scratch.cell_fill[*cell]] = idx;
            scratch.cell_fill[*cell] += 1;
        }
        Some(Grid { nx, ny })
    }
}

#[derive(Debug, Clone, Copy)]
struct Grid {
    nx: usize,
    ny: usize,
}

fn position_of(robot: &SimRobot) -> Vector2<f64> {
    let pose = robot.truth_pose();
    Vector2::new(pose.x_m, pose.y_m)
}

/// The gap between a footprint at `position` and each wall, with the normal from the body
/// toward the wall.
fn wall_gaps(
    config: &WorldConfig,
    position: Vector2<f64>,
    radius_m: f64,
) -> [(WallSide, f64, Vector2<f64>); 4] {
    [
        (WallSide::Left, position.x - radius_m, Vector2::new(-1.0, 0.0)),
        (WallSide::Right, config.site.width_m() - position.x - radius_m, Vector2::new(1.0, 0.0)),
        (WallSide::Bottom, position.y - radius_m, Vector2::new(0.0, -1.0)),
        (WallSide::Top, config.site.height_m() - position.y - radius_m, Vector2::new(0.0, 1.0)),
    ]
}

/// Every point of the site's solid obstacles within `reach_m` of the rim of a footprint of
/// `radius_m` at `center`, into `out` (cleared first): for each polygon the nearest point of
/// each edge within reach (or, with the centre inside it, of its nearest edge), for the grid
/// the nearest point of each blocking cell within reach that borders a free one. An
/// obstacle's points follow each other, in the site's order, the grid's last.
fn solid_points(
    site: &Site,
    center: [f64; 2],
    radius_m: f64,
    reach_m: f64,
    out: &mut Vec<SolidPoint>,
) {
    out.clear();
    let limit_m = radius_m + reach_m;
    let c = Vector2::new(center[0], center[1]);
    for (index, area) in site.obstacles().iter().enumerate() {
        let polygon = &area.polygon;
        if polygon.bounds_distance_m(center) >= limit_m {
            continue;
        }
        let other = Touched::Obstacle(index);
        if polygon.contains(center) {
            // Inside (never from a valid start): out through the nearest edge.
            let nearest = polygon
                .edges()
                .map(|(a, b)| (a, b, nearest_on_segment(center, a, b)))
                .min_by(|p, q| distance(p.2, center).total_cmp(&distance(q.2, center)));
            let Some((a, b, point)) = nearest else { continue };
            let depth_m = distance(point, center);
            let normal = if depth_m > 1e-12 {
                (c - Vector2::new(point[0], point[1])) / depth_m
            } else {
                // On the edge: its inward normal (the polygon is counter-clockwise).
                let along = Vector2::new(b[0] - a[0], b[1] - a[1]);
                Vector2::new(-along.y, along.x).try_normalize(0.0).unwrap_or(Vector2::x())
            };
            out.push(SolidPoint { other, normal, gap_m: -(radius_m + depth_m) });
            continue;
        }
        for (a, b) in polygon.edges() {
            let point = nearest_on_segment(center, a, b);
            let d = distance(point, center);
            // Outside, every edge is more than 0 away (the boundary counts as inside).
            if d < limit_m && d > 0.0 {
                let normal = (Vector2::new(point[0], point[1]) - c) / d;
                out.push(SolidPoint { other, normal, gap_m: d - radius_m });
            }
        }
    }
    if let Some(grid) = site.grid() {
        grid_points(grid, center, radius_m, limit_m, out);
    }
}

/// The grid's part of [`solid_points`].
fn grid_points(
    grid: &OccupancyGrid,
    center: [f64; 2],
    radius_m: f64,
    limit_m: f64,
    out: &mut Vec<SolidPoint>,
) {
    let res = grid.resolution_m;
    let (width, height) = (grid.width as i64, grid.height as i64);
    let blocks = |col: i64, row: i64| {
        col >= 0
            && row >= 0
            && col < width
            && row < height
            && grid.cells[row as usize * grid.width + col as usize] != 0
    };
    let span = |value: f64, n: i64| {
        let low = ((value - limit_m) / res).floor().max(0.0).min(n as f64) as i64;
        let high = (((value + limit_m) / res).floor() + 1.0).clamp(0.0, n as f64) as i64;
        (low, high)
    };
    let c = Vector2::new(center[0], center[1]);
    let (x0, x1) = span(center[0], width);
    let (y0, y1) = span(center[1], height);
    for row in y0..y1 {
        for col in x0..x1 {
            if !blocks(col, row) {
                continue;
            }
            let lo = [col as f64 * res, row as f64 * res];
            let hi = [(col + 1) as f64 * res, (row + 1) as f64 * res];
            let point = [center[0].clamp(lo[0], hi[0]), center[1].clamp(lo[1], hi[1])];
            let d = distance(point, center);
            if d >= limit_m {
                continue;
            }
            // Free neighbours: left, right, below, above.
            let faces = [
                (!blocks(col - 1, row), center[0] - lo[0], Vector2::new(1.0, 0.0)),
                (!blocks(col + 1, row), hi[0] - center[0], Vector2::new(-1.0, 0.0)),
                (!blocks(col, row - 1), center[1] - lo[1], Vector2::new(0.0, 1.0)),
                (!blocks(col, row + 1), hi[1] - center[1], Vector2::new(0.0, -1.0)),
            ];
            if d > 0.0 {
                // A cell with no free neighbour is behind the cells that have one.
                if faces.iter().any(|(free, _, _)| *free) {
                    let normal = (Vector2::new(point[0], point[1]) - c) / d;
                    out.push(SolidPoint { other: Touched::Grid, normal, gap_m: d - radius_m });
                }
                continue;
            }
            // The centre is in this cell (never from a valid start): out through its
            // nearest face toward a free cell, or its nearest face.
            let exit = faces
                .iter()
                .filter(|(free, _, _)| *free)
                .min_by(|p, q| p.1.total_cmp(&q.1))
                .or_else(|| faces.iter().min_by(|p, q| p.1.total_cmp(&q.1)));
            if let Some((_, depth_m, normal)) = exit {
                out.push(SolidPoint {
                    other: Touched::Grid,
                    normal: *normal,
                    gap_m: -(radius_m + depth_m),
                });
            }
        }
    }
}

#[cfg(test)]
mod tests;
