//! # sim_agent: simulated X-drive hardware
//!
//! A deterministic physical model of one four-omni-wheel X-drive robot, standing in for the
//! motors and encoders behind the robot service's `robot::Hardware` boundary, with the
//! ground truth (true pose, twist, slip) that real hardware cannot give.
//!
//! **Invariant:** the model (every module but [`fleet`], [`shared`] and [`device`]) is pure: no I/O, no clock, no zenoh or tokio. Time advances only
//! through `step(dt_s)`, split into sub-steps of about `substep_s` (1 ms), and the only
//! randomness is encoder noise from a `ChaCha8Rng` seeded by [`SimConfig::seed`]: the same
//! configuration and the same calls give the same run, bit for bit.
//!
//! # The model
//! - **Motors:** DC motors reflected to the wheel surface: force
//!   `F_stall · (p_i / max_power − w_i / W_i)`, with `W_i` the wheel's free surface speed
//!   (diameter error included) and the stall force set so that a wheel's *loaded* speed
//!   response, driving straight, has the time constant `motor_time_constant_s`. Each wheel
//!   has its own speed state and effective mass (`wheel_effective_mass_kg`).
//! - **Contacts:** each omni wheel pushes the chassis only along its drive direction; the
//!   contact forces are solved each sub-step so that the wheels roll, up to the Coulomb limit
//!   `μ·N_i`. The normal loads `N_i` differ front to back (`com_forward_m`), so in a hard
//!   start or reversal the least-loaded wheels break traction first and spin up faster than
//!   the others: the encoders' slip residual `ρ` sees it, and the robot's slip detector fires.
//! - **Chassis:** a rigid body of mass `robot_mass_kg` and yaw inertia `m·k²` driven by the
//!   four contact forces, its velocity kept in the floor frame.
//! - **Truth:** the pose integrates the chassis twist exactly (constant twist per sub-step).
//! - **Encoders** count wheel *rotation*, quantized to whole ticks with the remainder
//!   carried, plus optional Gaussian read noise that does not accumulate. Slip therefore
//!   becomes odometry error, which is what the seed's slew limiter exists to prevent.
//!
//! Conventions are those of ARCHITECTURE.md ("Conventions"): floor frame F, robot frame R
//! with +Y to the front, wheels counter-clockwise from front-right, positive power drives
//! along `e_i`.
//!
//! # Layout
//! - [`config`]: [`SimConfig`], the simulator's physical constants, and their validation.
//! - [`physics`]: [`SimRobot`], the stepped model and its ground truth.
//! - [`encoder`]: quantized, noisy, read-and-clear encoders.
//! - [`hardware`]: [`SimHardware`], a `SimRobot` as `robot::Hardware`.
//! - [`start`]: [`start_poses`], default start positions for a fleet, and
//!   [`site_start_poses`], in the free space of a site with obstacles.
//! - [`shared`]: [`SharedWorld`], a world stepped in real time by its own task, and
//!   [`WorldHardware`], one robot's body in it as `robot::Hardware` (no I/O, but a clock).
//! - [`world`]: [`World`], every robot of one process on one site, where footprints collide
//!   with each other, the wall and the site's obstacles (impulses with friction) and every
//!   contact is an event.
//! - [`offline`]: [`OfflineRobot`], a robot loop and its simulated hardware stepped together
//!   with an explicit `dt_s` (network-free simulations).
//! - [`fleet`]: N simulated robots, each running `robot::run`, on zenoh.
//! - [`calibrate`]: the seed's K and wheel-scale calibration, automated in simulation.

pub mod calibrate;
pub mod config;
/// An emulated motor controller behind a pseudo-terminal (I/O: a pty, a thread, zenoh).
pub mod device;
pub mod encoder;
pub mod hardware;
pub mod offline;
pub mod physics;
pub mod shared;
pub mod start;
pub mod world;

/// The multi-robot `fleet sim` runner over zenoh (the only module here that does I/O).
pub mod fleet;

pub use config::{SimConfig, SimConfigError};
pub use encoder::Encoders;
pub use hardware::SimHardware;
pub use offline::OfflineRobot;
pub use physics::{SLIP_THRESHOLD_M_PER_S, SimRobot};
pub use shared::{SharedWorld, WorldHardware};
/// The site crate, whose [`Site`] a world and a simulated fleet take.
pub use site;
pub use site::Site;
pub use start::{
    MIN_START_CLEARANCE_M, PlacementError, SPREAD_CELL_M, START_OBSTACLE_CLEARANCE_M,
    START_SPACING_M, START_WALL_CLEARANCE_M, StartError, fitting_field_m, site_spread_poses,
    site_start_poses, spread_field_m, spread_poses, start_poses,
};
pub use world::{GRID_OBSTACLE, Touched, World, WorldConfig, WorldContact, WorldError};
