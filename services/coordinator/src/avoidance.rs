//! Reciprocal collision avoidance between the P-controller and `cmd_vel`: for every robot
//! the coordinator drives, the velocity closest to its preferred one that keeps its footprint
//! clear of every other robot, the site's wall and its static obstacles and keepout zones
//! for a short time horizon.
//!
//! The method is ORCA (optimal reciprocal collision avoidance, van den Berg et al.), through
//! [`dodgy_2d`], a maintained Rust port of RVO2: each pair of cooperating robots takes half
//! of the avoidance, so neither has to know the other's plan. A holonomic X-drive can take
//! any direction the solver picks, which is why ORCA fits it directly.
//!
//! - **Who counts.** Every robot with a known pose is in the plan: robots driven to a goal
//!   cooperate (they share the avoidance); teleoperated robots are, to the others, obstacles
//!   moving at their velocity; idle, e-stopped, stale and offline robots are obstacles at
//!   their last pose.
//! - **Right of way.** Of two goal-driven robots, the one with the older goal takes the
//!   smaller share of their avoidance ([`AvoidanceConfig::yield_share`] goes to the other):
//!   in a crowd, someone always goes first, which loosens jams that an even split holds.
//! - **Horizon.** A robot near its target looks ahead only as long as it still moves (down to
//!   half a second): a robot that is about to stop need not avoid what would happen after.
//! - **Teleop is slowed, never steered.** An operator expects the robot to go where the
//!   stick points, or to stop: a teleoperated robot keeps its direction and gets the largest
//!   share of its speed that keeps it clear of every robot and the wall for
//!   [`AvoidanceConfig::teleop_horizon_s`]. Driven straight at a robot, it slows as the gap
//!   closes and stops short of it.
//! - **Footprints** are the robots' own radii plus [`AvoidanceConfig::safety_margin_m`], the
//!   allowance for what ORCA's model leaves out: the loop's latency, the slew-limited ramps
//!   and odometry error.
//! - **The site** ([`site::Site`]): the wall is a closed obstacle around its bounds
//!   (clockwise, so it keeps robots in); its obstacles and keepout zones are closed
//!   obstacles (counter-clockwise, so they keep robots out) and an occupancy grid's blocked
//!   cells are open edges. Each robot is given only the outlines within its reach, so robots
//!   keep their margin from obstacles as they do from walls.
//! - **Neighbour search** is a uniform grid whose cells are as wide as the farthest a robot
//!   can reach within the horizon, so a plan costs O(n · neighbours), not O(n²); each robot
//!   considers at most [`AvoidanceConfig::max_neighbours`] nearest robots in reach.
//! - **Symmetry.** Perfectly symmetric encounters (two robots swapping head-on) give ORCA no
//!   reason to pick a side, and they can stall facing each other. A robot that ORCA all but
//!   stops while another robot is ahead of it therefore keeps right: its preferred velocity,
//!   and the current velocity ORCA builds its constraints from, are turned clockwise by
//!   [`AvoidanceConfig::keep_right_rad`]. ORCA picks the side of each pairwise constraint
//!   from the relative velocity, so both agree on the right-hand side and slide past each
//!   other. (Keeping right all the time turns a crowd into a slow vortex; only the stuck
//!   ones lean.)
//!
//! Pure: no clock, no I/O; deterministic for the same input (dodgy only draws a random
//! direction for two footprints whose centres coincide, which valid poses never give).

use std::borrow::Cow;

use dodgy_2d::{Agent, AvoidanceOptions, Obstacle, Vec2};
use site::Site;

/// A robot commanded faster than this is on the move, m/s.
pub(crate) const MOVING_M_PER_S: f64 = 0.05;

/// Below this share of its preferred speed, a robot counts as stuck (and keeps right).
const STUCK_SHARE: f32 = 0.3;
/// A robot asked for less than this is not stuck, just arriving, m/s.
const STUCK_MIN_SPEED_M_PER_S: f32 = 0.05;

/// Tuning of the avoidance step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidanceConfig {
    /// Off: every robot gets its preferred velocity (tests use it to show contacts happen).
    /// Default on.
    pub enabled: bool,
    /// How far ahead collisions with other robots are avoided, s. Default 1.5.
    pub time_horizon_s: f64,
    /// How far ahead collisions with the wall are avoided, s. Default 0.4.
    pub wall_time_horizon_s: f64,
    /// Added to every footprint radius, m. Default 0.03.
    pub safety_margin_m: f64,
    /// Most robots one robot avoids at once (the nearest in reach). Default 10.
    pub max_neighbours: usize,
    /// A robot whose chosen velocity differs from its preferred one by more than this is
    /// reported as held back by avoidance, m/s. Default 0.05.
    pub held_back_m_per_s: f64,
    /// The "pass on the right" turn of a stuck robot's preferred velocity while another robot
    /// is ahead within reach, rad. Default 0.25 (≈ 14°).
    pub keep_right_rad: f64,
    /// How far ahead a teleoperated robot must stay clear at the speed it is given, s: it
    /// closes a gap at most at `gap / teleop_horizon_s`. Default 1.0.
    pub teleop_horizon_s: f64,
    /// Keep right only when the plain answer all but stops the robot (below 30 % of its
    /// preferred speed); false: whenever another robot is ahead. Default true.
    pub keep_right_only_when_stuck: bool,
    /// Two robots inside each other's safety margin part over this long, s. Default 0.25.
    pub margin_recovery_s: f64,
    /// Share of a pair's avoidance that the robot without the right of way takes, in
    /// `[0.5, 0.99]` (0.5: both alike). Default 0.7.
    pub yield_share: f64,
    /// Robots parked where their last goal left them make way for goal-driven robots (and
    /// come back); off: they are obstacles like a robot never driven. Default true.
    pub make_way: bool,
    /// A goal-driven robot moving within this gap (rim to rim) of a held-back one makes the
    /// latter wait instead of counting toward `blocked`, m. Default 0.24.
    pub traffic_gap_m: f64,
}

impl Default for AvoidanceConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            time_horizon_s: 1.5,
            wall_time_horizon_s: 0.4,
            safety_margin_m: 0.03,
            max_neighbours: 10,
            held_back_m_per_s: 0.05,
            keep_right_rad: 0.25,
            teleop_horizon_s: 1.0,
            keep_right_only_when_stuck: true,
            margin_recovery_s: 0.25,
            yield_share: 0.7,
            make_way: true,
            traffic_gap_m: 0.24,
        }
    }
}

/// What a robot is to the plan this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Not driven by the coordinator: an obstacle at its pose, moving at its velocity.
    Obstacle,
    /// Driven to a goal: cooperates with the other goal-driven robots.
    Goal,
    /// Teleoperated: avoids every other robot fully, and is an obstacle to them.
    Teleop,
    /// Parked after a goal: makes way for goal-driven robots (taking all of the avoidance)
    /// and returns to its spot; an obstacle to teleoperated robots.
    Parked,
}

/// One robot as the planner sees it. Floor frame, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanAgent {
    /// Chassis centre, m.
    pub position_m: [f64; 2],
    /// Current velocity, m/s: the last commanded one for robots the coordinator drives, the
    /// measured one for the others.
    pub velocity_m_per_s: [f64; 2],
    /// Footprint radius, m (the margin is added by the planner).
    pub radius_m: f64,
    /// Top translation speed, m/s.
    pub max_speed_m_per_s: f64,
    /// Where it wants to go, m/s (ignored for obstacles).
    pub preferred_m_per_s: [f64; 2],
    /// How it takes part.
    pub role: Role,
    /// Right of way among goal-driven robots: lower goes first (the coordinator uses the goal
    /// id, so older goals go first).
    pub priority: u64,
    /// How far ahead this robot avoids the others, s: at most
    /// [`AvoidanceConfig::time_horizon_s`]; less for a robot that will have stopped sooner
    /// (it is close to its target), since a collision after that is none.
    pub horizon_s: f64,
    /// A parked robot stepping out of a goal-driven robot's way: goal-driven robots then take
    /// all of the pair's avoidance (they slow or swerve), so that it is not pushed along
    /// ahead of them instead.
    pub giving_way: bool,
}

/// The planner's answer for one driven robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Avoided {
    /// The velocity to command, m/s, floor frame.
    pub velocity_m_per_s: [f64; 2],
    /// Whether it differs from the preferred velocity by more than
    /// [`AvoidanceConfig::held_back_m_per_s`].
    pub held_back: bool,
    /// Whether another goal-driven robot within [`AvoidanceConfig::traffic_gap_m`] (rim to
    /// rim) is on the move: a robot held back then waits for traffic, it is not jammed.
    pub in_moving_traffic: bool,
}

/// The avoidance step, with buffers reused from tick to tick.
#[derive(Debug, Clone, Default)]
pub struct Avoidance {
    config: AvoidanceConfig,
    cells: Vec<Vec<usize>>,
    candidates: Vec<(f32, usize)>,
    /// The site as ORCA's obstacles ([`site_obstacles`]), built once per site.
    site_obstacles: Vec<Obstacle>,
    /// Which site they were built for (its address and outline count).
    site_key: Option<(usize, usize)>,
}

impl Avoidance {
    /// A planner with `config`.
    pub fn new(config: AvoidanceConfig) -> Self {
        Self {
            config,
            cells: Vec::new(),
            candidates: Vec::new(),
            site_obstacles: Vec::new(),
            site_key: None,
        }
    }

    /// Builds [`Avoidance::site_obstacles`] unless they are `site`'s already.
    fn load_site(&mut self, site: &Site) {
        let key = (std::ptr::from_ref(site) as usize, site.outlines().len());
        if self.site_key != Some(key) {
            self.site_obstacles = site_obstacles(site);
            self.site_key = Some(key);
        }
    }

    /// The configuration.
    pub fn config(&self) -> &AvoidanceConfig {
        &self.config
    }

    /// Plans every driven robot of `agents` (or only `agents[only]`), on `site`, for a
    /// loop of `dt_s`. `out[i]` is `Some` for each planned robot and `None` for the rest.
    pub fn plan(
        &mut self,
        agents: &[PlanAgent],
        site: &Site,
        dt_s: f64,
        only: Option<usize>,
        out: &mut Vec<Option<Avoided>>,
    ) {
        out.clear();
        out.resize(agents.len(), None);
        let planned =
            |idx: usize| agents[idx].role != Role::Obstacle && only.is_none_or(|o| o == idx);
        if !self.config.enabled {
            for idx in (0..agents.len()).filter(|idx| planned(*idx)) {
                let agent = &agents[idx];
                let velocity = clamp_speed(agent.preferred_m_per_s, agent.max_speed_m_per_s);
                out[idx] = Some(Avoided {
                    velocity_m_per_s: velocity,
                    held_back: false,
                    in_moving_traffic: false,
                });
            }
            return;
        }
        let margin_m = self.config.safety_margin_m;
        let fastest_m_per_s = agents.iter().map(|a| a.max_speed_m_per_s).fold(0.0, f64::max);
        let largest_m = agents.iter().map(|a| a.radius_m).fold(0.0, f64::max) + margin_m;
        // Farthest two robots can close in on each other within the horizon, rim to rim.
        let reach_m = 2.0 * largest_m + 2.0 * fastest_m_per_s * self.config.time_horizon_s;
        let grid = self.build_grid(agents, site, reach_m);
        self.load_site(site);
        // Taken out for the plan (the candidates' search borrows `self`), put back after.
        let owned_obstacles = std::mem::take(&mut self.site_obstacles);
        let site_obstacles = &owned_obstacles;
        // The outlines one robot may reach within the obstacles' horizon, with the wall.
        let wall_horizon_s = self.config.wall_time_horizon_s;
        let nearby = |agent: &PlanAgent| -> Vec<Cow<'_, Obstacle>> {
            let reach_m = agent.radius_m
                + margin_m
                + agent.max_speed_m_per_s * wall_horizon_s
                + OUTLINE_REACH_SLACK_M;
            let mut near = Vec::with_capacity(4);
            near.push(Cow::Borrowed(&site_obstacles[0]));
            near.extend(
                site.outlines()
                    .iter()
                    .zip(&site_obstacles[1..])
                    .filter(|(outline, _)| outline.near(agent.position_m, reach_m))
                    .map(|(_, obstacle)| Cow::Borrowed(obstacle)),
            );
            near
        };
        // Inside each other's margins (not touching yet), robots part over this long rather
        // than in one loop: the margin is an allowance, not a wall.
        let time_step = dt_s.max(self.config.margin_recovery_s).max(1e-3) as f32;
        let mut neighbours: Vec<Cow<'_, Agent>> = Vec::with_capacity(self.config.max_neighbours);
        for idx in (0..agents.len()).filter(|idx| planned(*idx)) {
            let agent = &agents[idx];
            self.gather_candidates(agents, &grid, idx, reach_m);
            if agent.role == Role::Teleop {
                out[idx] = Some(self.slow_down(agents, idx, site));
                continue;
            }
            let wall = nearby(agent);
            neighbours.clear();
            let mut someone_ahead = false;
            let mut in_moving_traffic = false;
            let traffic_reach_m = |me: &PlanAgent, other: &PlanAgent| {
                (me.radius_m + other.radius_m + self.config.traffic_gap_m) as f32
            };
            let preferred = vec2(agent.preferred_m_per_s);
            for &(_, other_idx) in &self.candidates {
                let other = &agents[other_idx];
                // Goal-driven robots share the avoidance, the one with the right of way taking
                // the smaller part; the solver takes it all from the rest. My share is
                // 1 / (1 + theirs).
                let yielding = self.config.yield_share.clamp(0.5, 0.99);
                let responsibility = match (agent.role, other.role) {
                    (Role::Goal, Role::Goal) if other.priority < agent.priority => {
                        ((1.0 - yielding) / yielding) as f32
                    }
                    (Role::Goal, Role::Goal) if other.priority > agent.priority => {
                        (yielding / (1.0 - yielding)) as f32
                    }
                    (Role::Goal, Role::Goal) => 1.0,
                    // A parked robot makes way: it yields to a goal-driven one as to a robot
                    // with the right of way, unless the wall behind it leaves it no room to
                    // (then it is an obstacle to the goal-driven robot).
                    (Role::Goal, Role::Parked)
                        if other.giving_way || pinned(agent, other, margin_m, site) =>
                    {
                        0.0
                    }
                    (Role::Goal, Role::Parked) => (yielding / (1.0 - yielding)) as f32,
                    (Role::Parked, Role::Goal) => ((1.0 - yielding) / yielding) as f32,
                    (Role::Parked, Role::Parked) => 1.0,
                    _ => 0.0,
                };
                let offset = vec2(other.position_m) - vec2(agent.position_m);
                someone_ahead |= offset.dot(preferred) > 0.0;
                neighbours.push(Cow::Owned(orca_agent(other, margin_m, responsibility)));
                if agent.role == Role::Goal
                    && other.role == Role::Goal
                    && offset.length() <= traffic_reach_m(agent, other)
                    && vec2(other.velocity_m_per_s).length_squared()
                        > (MOVING_M_PER_S * MOVING_M_PER_S) as f32
                {
                    in_moving_traffic = true;
                }
            }
            let options = AvoidanceOptions {
                obstacle_margin: (agent.radius_m + margin_m) as f32,
                time_horizon: agent.horizon_s.clamp(0.1, self.config.time_horizon_s) as f32,
                obstacle_time_horizon: self.config.wall_time_horizon_s as f32,
            };
            let max_speed = agent.max_speed_m_per_s as f32;
            let me = orca_agent(agent, margin_m, 1.0);
            let mut chosen = me.compute_avoiding_velocity(
                &neighbours,
                &wall,
                preferred,
                max_speed,
                time_step,
                &options,
            );
            // Keep right when the plain answer all but stops the robot: both what it wants and
            // where ORCA takes it to be heading lean right, so that the side of every pairwise
            // constraint is the right-hand one.
            let stuck = chosen.length() < STUCK_SHARE * preferred.length().min(max_speed)
                && preferred.length() > STUCK_MIN_SPEED_M_PER_S;
            if someone_ahead && (stuck || !self.config.keep_right_only_when_stuck) {
                let keep_right = Vec2::from_angle(-self.config.keep_right_rad as f32);
                let leaning = Agent { velocity: keep_right.rotate(me.velocity), ..me.clone() };
                chosen = leaning.compute_avoiding_velocity(
                    &neighbours,
                    &wall,
                    keep_right.rotate(preferred),
                    max_speed,
                    time_step,
                    &options,
                );
            }
            let velocity = if chosen.is_finite() {
                clamp_speed([f64::from(chosen.x), f64::from(chosen.y)], agent.max_speed_m_per_s)
            } else {
                [0.0, 0.0]
            };
            let velocity = self.never_closer(agents, idx, velocity);
            let velocity = self.never_closer_to_site(agent, velocity, site);
            let wanted = clamp_speed(agent.preferred_m_per_s, agent.max_speed_m_per_s);
            let difference = (velocity[0] - wanted[0]).hypot(velocity[1] - wanted[1]);
            out[idx] = Some(Avoided {
                velocity_m_per_s: velocity,
                held_back: difference > self.config.held_back_m_per_s,
                in_moving_traffic,
            });
        }
        self.site_obstacles = owned_obstacles;
    }

    /// The last guard for the site, after ORCA: inside the safety margin of an obstacle or a
    /// keepout zone (ORCA alone keeps the wall, as before sites had obstacles), `velocity` closes on it at most at
    /// [`CLOSING_SHARE_PER_S`] of the gap left per second (the closing rate measured on the
    /// site's clearance a short step ahead), as [`Avoidance::never_closer`] does for robots.
    fn never_closer_to_site(&self, agent: &PlanAgent, velocity: [f64; 2], site: &Site) -> [f64; 2] {
        let limit_m = agent.radius_m + self.config.safety_margin_m;
        let here_m = site.obstacle_clearance_within_m(agent.position_m, limit_m);
        let gap_m = here_m - agent.radius_m;
        if here_m >= limit_m {
            return velocity;
        }
        const PROBE_S: f64 = 0.02;
        let ahead = [
            agent.position_m[0] + velocity[0] * PROBE_S,
            agent.position_m[1] + velocity[1] * PROBE_S,
        ];
        let closing = (here_m - site.obstacle_clearance_within_m(ahead, limit_m)) / PROBE_S;
        let allowed = (gap_m - GUARD_GAP_M).max(0.0) * CLOSING_SHARE_PER_S;
        if closing > allowed && closing > 0.0 {
            let share = (allowed / closing).clamp(0.0, 1.0);
            [velocity[0] * share, velocity[1] * share]
        } else {
            velocity
        }
    }

    /// The last guard, after ORCA: inside the safety margin of another robot, `velocity`
    /// closes on it at most at [`CLOSING_SHARE_PER_S`] of the gap left (rim to rim, less
    /// [`GUARD_GAP_M`] for odometry error) per second, so that two robots doing the same
    /// never touch. ORCA keeps the margin whenever its constraints can all be met; when
    /// they cannot (robots squeezed together against the wall), it gives the answer that
    /// breaks them least, which can still close on a robot until they touch.
    fn never_closer(&self, agents: &[PlanAgent], idx: usize, velocity: [f64; 2]) -> [f64; 2] {
        let agent = &agents[idx];
        let mut velocity = velocity;
        for &(_, other_idx) in &self.candidates {
            let other = &agents[other_idx];
            let offset = [
                other.position_m[0] - agent.position_m[0],
                other.position_m[1] - agent.position_m[1],
            ];
            let distance_sq = offset[0] * offset[0] + offset[1] * offset[1];
            let reach_m = agent.radius_m + other.radius_m + self.config.safety_margin_m;
            if distance_sq >= reach_m * reach_m || distance_sq <= 1e-18 {
                continue;
            }
            let distance_m = distance_sq.sqrt();
            let gap_m = distance_m - agent.radius_m - other.radius_m;
            let toward = [offset[0] / distance_m, offset[1] / distance_m];
            let closing = velocity[0] * toward[0] + velocity[1] * toward[1];
            let allowed = (gap_m - GUARD_GAP_M).max(0.0) * CLOSING_SHARE_PER_S;
            if closing > allowed {
                let cut = closing - allowed;
                velocity = [velocity[0] - cut * toward[0], velocity[1] - cut * toward[1]];
            }
        }
        velocity
    }

    /// The teleop guard: `agents[idx]`'s preferred velocity scaled down to the largest share
    /// (in steps of 5 %) that keeps it clear of the candidates and the wall for the teleop
    /// horizon, each candidate moving at its own velocity.
    fn slow_down(&self, agents: &[PlanAgent], idx: usize, site: &Site) -> Avoided {
        let agent = &agents[idx];
        let margin_m = self.config.safety_margin_m;
        let horizon_s = self.config.teleop_horizon_s;
        let wanted = clamp_speed(agent.preferred_m_per_s, agent.max_speed_m_per_s);
        let clear = |share: f64| {
            let velocity = [wanted[0] * share, wanted[1] * share];
            // The footprint and margin swept over the horizon stay clear of the site; inside
            // the margin already, a move that opens the clearance is fine.
            let from = agent.position_m;
            let to = [from[0] + velocity[0] * horizon_s, from[1] + velocity[1] * horizon_s];
            let site_clear = share == 0.0
                || site.segment_free(from, to, agent.radius_m + margin_m)
                || site.clearance_m(to) > site.clearance_m(from).max(agent.radius_m);
            site_clear
                && self.candidates.iter().all(|&(_, other_idx)| {
                    let other = &agents[other_idx];
                    let reach_m = agent.radius_m + other.radius_m + 2.0 * margin_m;
                    let offset = [
                        other.position_m[0] - agent.position_m[0],
                        other.position_m[1] - agent.position_m[1],
                    ];
                    let closing = [
                        other.velocity_m_per_s[0] - velocity[0],
                        other.velocity_m_per_s[1] - velocity[1],
                    ];
                    !collides_within(offset, closing, reach_m, horizon_s)
                })
        };
        let share = (0..=20).rev().map(|step| f64::from(step) / 20.0).find(|share| clear(*share));
        let share = share.unwrap_or(0.0);
        let velocity = [wanted[0] * share, wanted[1] * share];
        let difference = (1.0 - share) * wanted[0].hypot(wanted[1]);
        Avoided {
            velocity_m_per_s: velocity,
            held_back: difference > self.config.held_back_m_per_s,
            in_moving_traffic: false,
        }
    }

    /// The other robots within reach of `agents[idx]`, nearest first, at most
    /// `max_neighbours`, into `self.candidates`.
    fn gather_candidates(&mut self, agents: &[PlanAgent], grid: &Grid, idx: usize, reach_m: f64) {
        self.candidates.clear();
        let position = vec2(agents[idx].position_m);
        let (cx, cy) = grid.cell_of(agents[idx].position_m);
        let reach_sq = (reach_m * reach_m) as f32;
        for ny in cy.saturating_sub(1)..=(cy + 1).min(grid.ny - 1) {
            for nx in cx.saturating_sub(1)..=(cx + 1).min(grid.nx - 1) {
                for &other_idx in &self.cells[ny * grid.nx + nx] {
                    if other_idx == idx {
                        continue;
                    }
                    let distance_sq =
                        (vec2(agents[other_idx].position_m) - position).length_squared();
                    if distance_sq <= reach_sq {
                        self.candidates.push((distance_sq, other_idx));
                    }
                }
            }
        }
        let keep = self.config.max_neighbours;
        if self.candidates.len() > keep {
            self.candidates.select_nth_unstable_by(keep, |a, b| a.0.total_cmp(&b.0));
            self.candidates.truncate(keep);
        }
        // Deterministic order whatever the selection did.
        self.candidates.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    }

    fn build_grid(&mut self, agents: &[PlanAgent], site: &Site, cell_m: f64) -> Grid {
        let field = site.field_info();
        let cell_m = cell_m.max(0.1);
        let nx = ((field.width_m / cell_m).ceil() as usize).clamp(1, 128);
        let ny = ((field.height_m / cell_m).ceil() as usize).clamp(1, 128);
        let grid = Grid {
            nx,
            ny,
            cell_x_m: field.width_m / nx as f64,
            cell_y_m: field.height_m / ny as f64,
        };
        self.cells.resize_with(nx * ny, Vec::new);
        self.cells.truncate(nx * ny);
        for cell in &mut self.cells {
            cell.clear();
        }
        for (idx, agent) in agents.iter().enumerate() {
            let (cx, cy) = grid.cell_of(agent.position_m);
            self.cells[cy * nx + cx].push(idx);
        }
        grid
    }
}

#[derive(Debug, Clone, Copy)]
struct Grid {
    nx: usize,
    ny: usize,
    cell_x_m: f64,
    cell_y_m: f64,
}

impl Grid {
    fn cell_of(&self, position_m: [f64; 2]) -> (usize, usize) {
        let index = |value: f64, cell: f64, n: usize| {
            if value.is_finite() && value > 0.0 { ((value / cell) as usize).min(n - 1) } else { 0 }
        };
        (index(position_m[0], self.cell_x_m, self.nx), index(position_m[1], self.cell_y_m, self.ny))
    }
}

/// Whether a circle of radius `reach_m` around `offset` (relative position), moving at
/// `velocity` relative to the origin, comes within reach of the origin in `[0, horizon_s]`;
/// already within reach, whether it is getting closer.
fn collides_within(offset: [f64; 2], velocity: [f64; 2], reach_m: f64, horizon_s: f64) -> bool {
    let a = velocity[0] * velocity[0] + velocity[1] * velocity[1];
    let b = 2.0 * (offset[0] * velocity[0] + offset[1] * velocity[1]);
    let c = offset[0] * offset[0] + offset[1] * offset[1] - reach_m * reach_m;
    if c <= 0.0 {
        return b < 0.0;
    }
    let discriminant = b * b - 4.0 * a * c;
    if a <= f64::EPSILON || discriminant < 0.0 {
        return false;
    }
    let first_contact_s = (-b - discriminant.sqrt()) / (2.0 * a);
    (0.0..=horizon_s).contains(&first_contact_s)
}

/// Whether `other` is against the wall or an obstacle on the far side from `agent`: pushed
/// by `agent`, it could not give way (its footprint and margin would not fit
/// [`PINNED_GAP_M`] further on).
fn pinned(agent: &PlanAgent, other: &PlanAgent, margin_m: f64, site: &Site) -> bool {
    let away =
        [other.position_m[0] - agent.position_m[0], other.position_m[1] - agent.position_m[1]];
    let length = away[0].hypot(away[1]);
    if length <= 1e-9 {
        return false;
    }
    let pushed = [
        other.position_m[0] + away[0] / length * PINNED_GAP_M,
        other.position_m[1] + away[1] / length * PINNED_GAP_M,
    ];
    site.fits(pushed, other.radius_m + margin_m).is_err()
}

/// Inside the margin, a robot closes on another at most at this share of the gap per
/// second (1/s): two robots doing so close the gap by half of it in about 0.35 s, never to 0.
const CLOSING_SHARE_PER_S: f64 = 2.0;
/// The part of a gap the last guard does not let a robot close, m: what odometry may be off
/// between two robots.
const GUARD_GAP_M: f64 = 0.005;

/// A robot this close to the wall or an obstacle (rim and margin to it, m) has no room to
/// give way toward it.
const PINNED_GAP_M: f64 = 0.05;

/// Outlines this much farther than a robot can reach within the obstacles' horizon are
/// still given to ORCA, m (its next plans come before it could reach them).
const OUTLINE_REACH_SLACK_M: f64 = 0.3;

/// The site as ORCA's obstacles: the wall first, then one per [`Site::outlines`] entry.
fn site_obstacles(site: &Site) -> Vec<Obstacle> {
    let (width, height) = (site.width_m() as f32, site.height_m() as f32);
    let mut obstacles = vec![Obstacle::Closed {
        vertices: vec![
            Vec2::new(0.0, 0.0),
            Vec2::new(0.0, height),
            Vec2::new(width, height),
            Vec2::new(width, 0.0),
        ],
    }];
    obstacles.extend(site.outlines().iter().map(|outline| {
        let vertices = outline.vertices.iter().map(|v| vec2(*v)).collect();
        if outline.closed { Obstacle::Closed { vertices } } else { Obstacle::Open { vertices } }
    }));
    obstacles
}

fn orca_agent(agent: &PlanAgent, margin_m: f64, responsibility: f32) -> Agent {
    Agent {
        position: vec2(agent.position_m),
        velocity: vec2(agent.velocity_m_per_s),
        radius: (agent.radius_m + margin_m) as f32,
        avoidance_responsibility: responsibility,
    }
}

fn vec2(value: [f64; 2]) -> Vec2 {
    Vec2::new(value[0] as f32, value[1] as f32)
}

/// `velocity` scaled down to at most `max_speed_m_per_s` (a hair under it, so that the
/// robot's own limit check, which lets the limit itself pass, never sees more).
fn clamp_speed(velocity: [f64; 2], max_speed_m_per_s: f64) -> [f64; 2] {
    let speed = velocity[0].hypot(velocity[1]);
    let cap = max_speed_m_per_s * (1.0 - 1e-6);
    if speed > cap && speed > 0.0 {
        [velocity[0] * cap / speed, velocity[1] * cap / speed]
    } else {
        velocity
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field() -> Site {
        Site::vex_field()
    }

    fn agent(x: f64, y: f64, preferred: [f64; 2], role: Role) -> PlanAgent {
        PlanAgent {
            position_m: [x, y],
            velocity_m_per_s: if role == Role::Obstacle { [0.0, 0.0] } else { preferred },
            radius_m: 0.23,
            max_speed_m_per_s: 0.74,
            preferred_m_per_s: preferred,
            role,
            priority: 0,
            horizon_s: 1.5,
            giving_way: false,
        }
    }

    fn plan(agents: &[PlanAgent], config: AvoidanceConfig) -> Vec<Option<Avoided>> {
        let mut out = Vec::new();
        Avoidance::new(config).plan(agents, &field(), 0.025, None, &mut out);
        out
    }

    #[test]
    fn a_free_robot_keeps_its_preferred_velocity() {
        let out = plan(
            &[agent(1.0, 1.0, [0.5, 0.0], Role::Goal), agent(3.0, 3.0, [0.0, 0.0], Role::Obstacle)],
            AvoidanceConfig::default(),
        );
        let avoided = out[0].expect("planned");
        assert!((avoided.velocity_m_per_s[0] - 0.5).abs() < 1e-3, "{avoided:?}");
        assert!(!avoided.held_back);
        assert_eq!(out[1], None, "obstacles are not planned");
    }

    #[test]
    fn a_robot_heading_for_a_parked_one_slows_or_turns_away() {
        let out = plan(
            &[
                agent(1.0, 1.83, [0.7, 0.0], Role::Goal),
                agent(1.6, 1.83, [0.0, 0.0], Role::Obstacle),
            ],
            AvoidanceConfig::default(),
        );
        let avoided = out[0].expect("planned");
        assert!(avoided.held_back, "{avoided:?}");
        // Closing at 0.7 m/s with 0.04 m of clearance beyond the margins is not allowed.
        assert!(avoided.velocity_m_per_s[0] < 0.2, "{avoided:?}");
    }

    /// The speed at which a goal-driven robot at (1.0, y) wanting +x at 0.7 m/s is planned
    /// to close on a parked robot 0.6 m ahead of it.
    fn closing_on_parked(y_m: f64, giving_way: bool) -> f64 {
        let mut parked = agent(1.6, y_m, [0.0, 0.0], Role::Parked);
        parked.giving_way = giving_way;
        let out =
            plan(&[agent(1.0, y_m, [0.7, 0.0], Role::Goal), parked], AvoidanceConfig::default());
        out[0].expect("planned").velocity_m_per_s[0]
    }

    #[test]
    fn a_parked_robot_that_cannot_give_way_gets_all_of_the_avoidance() {
        // In the open, the parked robot takes 70 % of the pair's avoidance.
        let open = closing_on_parked(1.83, false);
        // Stepping aside, or against the wall beyond it (x = 3.66), it takes none: the
        // goal-driven robot slows more.
        let giving_way = closing_on_parked(1.83, true);
        let mut pinned_parked = agent(3.66 - 0.23 - 0.03 - 0.01, 1.83, [0.0, 0.0], Role::Parked);
        pinned_parked.velocity_m_per_s = [0.0, 0.0];
        let out = plan(
            &[agent(3.66 - 0.26 - 0.6, 1.83, [0.7, 0.0], Role::Goal), pinned_parked],
            AvoidanceConfig::default(),
        );
        let pinned = out[0].expect("planned").velocity_m_per_s[0];
        println!(
            "closing at {open:.3} m/s in the open, {giving_way:.3} giving way, {pinned:.3} pinned"
        );
        assert!(giving_way < open - 0.05, "{giving_way} vs {open}");
        assert!(pinned < open - 0.05, "{pinned} vs {open}");
    }

    #[test]
    fn a_robot_squeezed_between_two_never_closes_on_either_faster_than_the_guard_allows() {
        // r0 against the right wall, 1 cm (rim to rim) from r1 above and r2 below; r2 pushes
        // up at 0.3 m/s and r1 stands: no velocity keeps clear of both, so ORCA breaks a
        // constraint; the guard still keeps r0 from closing on either.
        let x = 3.66 - 0.26;
        let spacing = 0.46 + 0.01;
        let squeezed = agent(x, 1.8, [0.0, 0.3], Role::Goal);
        let standing = agent(x, 1.8 + spacing, [0.0, 0.0], Role::Obstacle);
        let mut pushing = agent(x, 1.8 - spacing, [0.0, 0.3], Role::Obstacle);
        pushing.velocity_m_per_s = [0.0, 0.3];
        let out = plan(&[squeezed, standing, pushing], AvoidanceConfig::default());
        let velocity = out[0].expect("planned").velocity_m_per_s;
        let allowed = (0.01 - GUARD_GAP_M) * CLOSING_SHARE_PER_S;
        assert!(velocity[1] <= allowed + 1e-9, "closes on r1 at {velocity:?}");
        assert!(-velocity[1] <= allowed + 1e-9, "closes on r2 at {velocity:?}");
    }

    #[test]
    fn head_on_robots_both_give_way_to_opposite_sides() {
        let out = plan(
            &[agent(1.2, 1.83, [0.7, 0.0], Role::Goal), agent(2.4, 1.83, [-0.7, 0.0], Role::Goal)],
            AvoidanceConfig::default(),
        );
        let (a, b) = (out[0].expect("a"), out[1].expect("b"));
        assert!(a.held_back && b.held_back);
        assert!(a.velocity_m_per_s[1] * b.velocity_m_per_s[1] < 0.0, "{a:?} {b:?}");
    }

    #[test]
    fn robots_stuck_face_to_face_keep_right() {
        // At rest, nose to nose, each wanting the other's place.
        let mut a = agent(1.5, 1.83, [0.7, 0.0], Role::Goal);
        let mut b = agent(2.07, 1.83, [-0.7, 0.0], Role::Goal);
        a.velocity_m_per_s = [0.0, 0.0];
        b.velocity_m_per_s = [0.0, 0.0];
        let out = plan(&[a, b], AvoidanceConfig::default());
        let (a, b) = (out[0].expect("a"), out[1].expect("b"));
        // Each leans to its own right: a (going +x) to −y, b (going −x) to +y.
        assert!(a.velocity_m_per_s[1] < 0.0 && b.velocity_m_per_s[1] > 0.0, "{a:?} {b:?}");
    }

    #[test]
    fn teleop_keeps_its_direction_and_slows_for_what_is_ahead() {
        let parked = agent(1.8, 1.83, [0.0, 0.0], Role::Obstacle);
        let far =
            plan(&[agent(0.5, 1.83, [0.6, 0.0], Role::Teleop), parked], AvoidanceConfig::default());
        let far = far[0].expect("planned");
        assert_eq!(far.velocity_m_per_s, [0.6, 0.0], "1.3 m away: no need to slow");
        assert!(!far.held_back);
        let near =
            plan(&[agent(1.2, 1.83, [0.6, 0.0], Role::Teleop), parked], AvoidanceConfig::default());
        let near = near[0].expect("planned");
        assert!(near.held_back, "{near:?}");
        // 0.08 m of gap beyond the footprints and margins, and a 1 s teleop horizon: at most
        // 0.08 m/s toward it, and never sideways.
        assert!(near.velocity_m_per_s[0] <= 0.08 + 1e-9, "{near:?}");
        assert_eq!(near.velocity_m_per_s[1], 0.0);
        let away = plan(
            &[agent(1.2, 1.83, [-0.6, 0.0], Role::Teleop), parked],
            AvoidanceConfig::default(),
        );
        assert_eq!(away[0].expect("planned").velocity_m_per_s, [-0.6, 0.0], "backing off is free");
    }

    #[test]
    fn the_wall_caps_the_speed_toward_it() {
        let config = AvoidanceConfig::default();
        let out = plan(&[agent(0.3, 1.83, [-0.7, 0.0], Role::Goal)], config);
        let avoided = out[0].expect("planned");
        // The gap to the wall beyond footprint and margin, closed over the wall's horizon.
        let gap_m = 0.3 - 0.23 - config.safety_margin_m;
        let fastest = gap_m / config.wall_time_horizon_s;
        assert!(avoided.velocity_m_per_s[0] >= -fastest - 1e-3, "{avoided:?}");
        assert!(avoided.velocity_m_per_s[0] > -0.7 / 2.0, "{avoided:?}");
    }

    #[test]
    fn disabled_avoidance_passes_the_preferred_velocity_through_capped() {
        let config = AvoidanceConfig { enabled: false, ..AvoidanceConfig::default() };
        let out = plan(
            &[
                agent(1.0, 1.83, [2.0, 0.0], Role::Goal),
                agent(1.3, 1.83, [0.0, 0.0], Role::Obstacle),
            ],
            config,
        );
        let avoided = out[0].expect("planned");
        assert!((avoided.velocity_m_per_s[0] - 0.74).abs() < 1e-5, "{avoided:?}");
        assert!(!avoided.held_back);
    }

    #[test]
    fn only_plans_the_one_asked_for() {
        let agents =
            [agent(1.0, 1.0, [0.5, 0.0], Role::Goal), agent(2.5, 2.5, [0.5, 0.0], Role::Goal)];
        let mut out = Vec::new();
        Avoidance::new(AvoidanceConfig::default()).plan(
            &agents,
            &field(),
            0.025,
            Some(1),
            &mut out,
        );
        assert_eq!(out[0], None);
        assert!(out[1].is_some());
    }

    #[test]
    fn a_crowd_plans_with_bounded_neighbours() {
        // 400 robots on a 20 m field: each considers at most 10 others.
        let field = Site::rectangle("test", 20.0, 20.0).expect("site");
        let agents: Vec<PlanAgent> = (0..400)
            .map(|i| {
                let (x, y) = (0.5 + (i % 20) as f64 * 0.95, 0.5 + (i / 20) as f64 * 0.95);
                agent(x, y, [0.3, 0.2], Role::Goal)
            })
            .collect();
        let mut out = Vec::new();
        let mut planner = Avoidance::new(AvoidanceConfig::default());
        planner.plan(&agents, &field, 0.025, None, &mut out);
        assert!(out.iter().all(Option::is_some));
        assert!(planner.candidates.len() <= 10);
    }
}
