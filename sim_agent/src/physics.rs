//! [`SimRobot`]: the deterministic physical model of one X-drive robot, with per-wheel
//! contact forces.
//!
//! # State
//! Four wheel surface speeds `w_i` (m/s along the wheel's drive direction `e_i`, true
//! diameter), the chassis velocity `v_F` in the **floor** frame (so the equations carry no
//! Coriolis terms; `v_R = robot_from_floor(θ) · v_F`), the yaw rate `ω` and the pose.
//!
//! # Forces
//! - **Motors** (DC motors reflected to the wheel surface):
//!   `F_motor_i = F_stall · (p_i / max_power − w_i / W_i)`, with `W_i = w_max · (1 + ε_i)` the
//!   wheel's free surface speed and `F_stall = (m/2 + m_w) · w_max / τ`
//!   ([`SimConfig::stall_force_n`]): driving straight, each wheel accelerates `m/2` of the
//!   chassis through its 45° drive direction plus its own `m_w`, so its speed responds with
//!   time constant `τ` (`motor_time_constant_s`) while it keeps traction.
//! - **Contacts.** Omni wheels carry force only along `e_i` (the rollers are passive). `F_i`
//!   is the force wheel `i`'s contact puts on the chassis along `e_i`; the wheel feels `−F_i`.
//!   The ground moves under wheel `i` at `g_i = R_m·ω + e_i · v_R`.
//! - **Dynamics:** `m_w · dw_i/dt = F_motor_i − F_i`, `m · dv_F/dt = floor_from_robot(θ) · Σ F_i e_i`,
//!   `I · dω/dt = Σ R_m·F_i` (`I = m·k²`, forces act at the chassis centre; the centre of
//!   mass offset only shifts the normal loads `N_i`, [`SimConfig::normal_loads_n`]).
//! - **Friction:** `|F_i| ≤ μ·N_i`. The front wheels carry more load (`com_forward_m`), so
//!   in a hard start the back wheels break traction first and, unloaded, spin up faster than
//!   the front ones: the encoders' slip residual `ρ` sees it, as on a real robot.
//!
//! # One sub-step of length `h` (θ held fixed)
//! 1. Motor damping is implicit: with `c_i = F_stall / W_i` and `m̃_i = m_w + h·c_i`, a wheel
//!    ends the step at `w_i' = ŵ_i − (h / m̃_i)·F_i` with
//!    `ŵ_i = (m_w·w_i + h·F_stall·p_i / max_power) / m̃_i` (stable for any `h`).
//! 2. The contact forces that make every rolling wheel roll at the *end* of the step
//!    (`w_i' = g_i'`) solve `A·F = b`, `A_ij = δ_ij·h/m̃_i + h·(R_m²/I + e_i·e_j/m)`,
//!    `b_i = ŵ_i − g_i` (`A` is symmetric positive definite).
//! 3. Friction: a wheel whose force would exceed `μ·N_i` slides at `±μ·N_i`, with the sign of
//!    the force it would need (kinetic friction opposing its slip at the end of the step);
//!    the rest are re-solved with those forces known. A sliding wheel whose end-of-step slip
//!    would oppose its friction force is released back to rolling (it regrips). This is the
//!    exact solution of the box-constrained problem when it converges (it does in a few
//!    rounds); after `MAX_FRICTION_ROUNDS` rounds the forces are clamped to the limits anyway.
//! 4. Apply the forces: update `w_i`, `v_F`, `ω`; the truth pose moves by the body twist
//!    `(v_R', ω')` with the exact constant-twist integrator (`Integrator::Exact`).
//! 5. Slip speed `w_i' − g_i'`; a wheel slips when that exceeds [`SLIP_THRESHOLD_M_PER_S`]
//!    or it slides at its friction limit with any slip at all.
//! 6. **Encoders** count *wheel rotation*, `w_i'·h / (π·D·(1 + ε_i)) · ticks_per_rev`, not
//!    ground motion: slip shows up as odometry error and in `ρ` ([`crate::encoder`]).
//!
//! No heap allocation: a sub-step is a few hundred floating-point operations. The linear
//! algebra (the 4×4 solve, rotations) is nalgebra's.
//!
//! The geometry is the drive configuration's nominal hardware: `wheel_diameter_m` (not
//! multiplied by `wheel_scale`, which is the estimator's calibration), `ticks_per_rev`,
//! `center_to_wheel_m`, `max_power` and `wheel_free_speed_m_per_s`. `heading_gain_per_m`
//! plays no part in the physics.

use std::f64::consts::PI;

use drive::geometry::WHEEL_DRIVE_DIRECTIONS;
use drive::odometry::integrate;
use drive::{BodyDelta, DriveConfig, Integrator, Pose2, Twist, WheelPowers, WheelTicks};
use nalgebra::{Matrix4, Rotation2, Vector2, Vector4};

use crate::config::{SimConfig, SimConfigError};
use crate::encoder::Encoders;

/// A wheel whose surface speed differs from its ground contact speed by more than this,
/// m/s, counts as slipping in [`SimRobot::is_slipping`] (as does any wheel sliding at its
/// friction limit).
pub const SLIP_THRESHOLD_M_PER_S: f64 = 1e-3;

/// Most active-set rounds of the friction solve per sub-step. Four wheels settle in one
/// (all rolling) to three rounds in practice.
const MAX_FRICTION_ROUNDS: usize = 8;

/// One simulated X-drive: motors, wheels, chassis, true pose and encoders.
#[derive(Debug, Clone)]
pub struct SimRobot {
    drive: DriveConfig,
    sim: SimConfig,
    plant: Plant,
    /// Applied powers after clamping, in `−max_power ..= max_power`.
    powers: WheelPowers,
    /// Wheel surface speeds, m/s along `e_i` (true diameter).
    wheel_speeds_m_per_s: [f64; 4],
    /// Chassis velocity in the floor frame, m/s.
    velocity_floor_m_per_s: [f64; 2],
    /// Yaw rate, rad/s.
    omega_rad_per_s: f64,
    pose: Pose2,
    /// Contact force of each wheel on the chassis along `e_i` in the last sub-step, N.
    contact_forces_n: [f64; 4],
    /// Per wheel, surface speed minus ground contact speed at the end of the last sub-step, m/s.
    slip_speeds_m_per_s: [f64; 4],
    /// Whether each wheel slipped in the last sub-step.
    slipping: [bool; 4],
    slip_distance_m: f64,
    elapsed_s: f64,
    /// Encoder ticks per metre of surface travel, per wheel (true diameter).
    ticks_per_m: [f64; 4],
    encoders: Encoders,
}

/// The constants of the equations of motion, derived once from the configuration.
#[derive(Debug, Clone, Copy)]
struct Plant {
    center_to_wheel_m: f64,
    mass_kg: f64,
    yaw_inertia_kg_m2: f64,
    wheel_mass_kg: f64,
    max_power: f64,
    stall_force_n: f64,
    /// `c_i = F_stall / W_i`, the motor's back-EMF damping, N per m/s.
    motor_damping_n_s_per_m: [f64; 4],
    /// `μ·N_i`, N (infinite for unlimited traction).
    friction_limit_n: [f64; 4],
    /// `R_m²/I + e_i·e_j/m`: change of wheel `i`'s ground speed per unit impulse of wheel
    /// `j`'s contact force, (m/s) / (N·s).
    mobility: [[f64; 4]; 4],
}

/// A wheel's contact in the friction solve.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Grip {
    /// Static friction: the wheel rolls at the end of the step, its force is solved for.
    Rolling,
    /// Kinetic friction: the force is `sign · μ·N_i`.
    Sliding {
        /// `+1.0` (wheel ahead of the ground, pushing the chassis along `e_i`) or `−1.0`.
        sign: f64,
    },
}

impl SimRobot {
    /// A robot at rest at `start` with zero power, or the error naming the first invalid
    /// field of `sim` ([`SimConfig::validate_for_drive`]).
    pub fn new(drive: DriveConfig, sim: SimConfig, start: Pose2) -> Result<Self, SimConfigError> {
        sim.validate_for_drive(&drive)?;
        let params = drive.params();
        let ticks_per_m = sim
            .wheel_diameter_error
            .map(|error| params.ticks_per_rev / (PI * params.wheel_diameter_m * (1.0 + error)));
        Ok(Self {
            drive,
            sim,
            plant: Plant::new(&drive, &sim),
            powers: [0.0; 4],
            wheel_speeds_m_per_s: [0.0; 4],
            velocity_floor_m_per_s: [0.0; 2],
            omega_rad_per_s: 0.0,
            pose: start,
            contact_forces_n: [0.0; 4],
            slip_speeds_m_per_s: [0.0; 4],
            slipping: [false; 4],
            slip_distance_m: 0.0,
            elapsed_s: 0.0,
            ticks_per_m,
            encoders: Encoders::new(sim.encoder_noise_ticks, sim.seed),
        })
    }

    /// Advances the physics by `dt_s` seconds with the last written powers, in
    /// `⌈dt_s / substep_s⌉` equal sub-steps. A non-finite or non-positive `dt_s` does nothing.
    pub fn step(&mut self, dt_s: f64) {
        if !dt_s.is_finite() || dt_s <= 0.0 {
            return;
        }
        // The small allowance keeps 0.025 / 0.001 (= 25.000000000000004) at 25 sub-steps.
        let n_substeps = (dt_s / self.sim.substep_s - 1e-9).ceil().max(1.0) as u64;
        let substep_s = dt_s / n_substeps as f64;
        for _ in 0..n_substeps {
            self.substep(substep_s);
        }
    }

    /// Sets the motor powers used from the next step on. Each is clamped to
    /// `±max_power`; a non-finite power is treated as 0.
    pub fn set_motor_powers(&mut self, powers: WheelPowers) {
        let max_power = self.drive.max_power();
        self.powers =
            powers.map(|p| if p.is_finite() { p.clamp(-max_power, max_power) } else { 0.0 });
    }

    /// Whole encoder ticks per wheel since the previous call (read and clear); see
    /// [`crate::encoder`] for quantization and noise.
    pub fn read_encoder_deltas(&mut self) -> WheelTicks {
        self.encoders.read_deltas()
    }

    /// True pose of the robot frame in the floor frame.
    pub fn truth_pose(&self) -> Pose2 {
        self.pose
    }

    /// True chassis twist in the robot frame (m/s along robot X and Y, rad/s).
    pub fn truth_twist_robot(&self) -> Twist {
        let velocity_robot =
            Rotation2::new(self.pose.heading_rad).inverse_transform_vector(&self.velocity_floor());
        Twist::new(velocity_robot.x, velocity_robot.y, self.omega_rad_per_s)
    }

    /// True chassis twist in the floor frame (m/s along floor x and y, rad/s).
    pub fn truth_twist_floor(&self) -> Twist {
        let [vx, vy] = self.velocity_floor_m_per_s;
        Twist::new(vx, vy, self.omega_rad_per_s)
    }

    /// Wheel surface speeds, m/s, positive along each wheel's drive direction `e_i`.
    pub fn wheel_surface_speeds_m_per_s(&self) -> [f64; 4] {
        self.wheel_speeds_m_per_s
    }

    /// Per wheel, surface speed minus ground contact speed along `e_i` at the end of the last
    /// sub-step, m/s. Positive: the wheel spins ahead of the ground.
    pub fn wheel_slip_speeds_m_per_s(&self) -> [f64; 4] {
        self.slip_speeds_m_per_s
    }

    /// Per wheel, the contact force on the chassis along `e_i` in the last sub-step, N.
    /// Its magnitude never exceeds [`SimRobot::wheel_friction_limits_n`].
    pub fn wheel_contact_forces_n(&self) -> [f64; 4] {
        self.contact_forces_n
    }

    /// Per wheel, the normal load `N_i`, N ([`SimConfig::normal_loads_n`]).
    pub fn wheel_normal_loads_n(&self) -> [f64; 4] {
        self.sim.normal_loads_n(self.drive.center_to_wheel_m())
    }

    /// Per wheel, the most force traction can carry, `μ·N_i`, N (infinite for unlimited
    /// traction).
    pub fn wheel_friction_limits_n(&self) -> [f64; 4] {
        self.plant.friction_limit_n
    }

    /// The motors' stall force at the wheel surface, N ([`SimConfig::stall_force_n`]).
    pub fn stall_force_n(&self) -> f64 {
        self.plant.stall_force_n
    }

    /// The slip residual `ρ = w_0 − w_1 + w_2 − w_3` of the true wheel surface speeds, m/s:
    /// how inconsistent the four wheels are (0 when a rigid twist can roll all four).
    pub fn surface_slip_residual_m_per_s(&self) -> f64 {
        let [w0, w1, w2, w3] = self.wheel_speeds_m_per_s;
        w0 - w1 + w2 - w3
    }

    /// Which wheels slipped in the last sub-step: slip speed beyond
    /// [`SLIP_THRESHOLD_M_PER_S`], or sliding at the friction limit with any slip at all.
    pub fn wheels_slipping(&self) -> [bool; 4] {
        self.slipping
    }

    /// Whether any wheel slipped in the last sub-step ([`SimRobot::wheels_slipping`]).
    pub fn is_slipping(&self) -> bool {
        self.slipping.iter().any(|s| *s)
    }

    /// Cumulative slip distance since construction, summed over the four wheels, metres
    /// (`Σ_i ∫ |surface speed − ground contact speed| dt`).
    pub fn slip_distance_m(&self) -> f64 {
        self.slip_distance_m
    }

    /// True real-valued cumulative encoder counts per wheel since the start, ticks.
    pub fn encoder_counts_real_ticks(&self) -> [f64; 4] {
        self.encoders.counts_real_ticks()
    }

    /// Each encoder's initial phase, ticks in `[0, 1)` (see [`crate::encoder`]).
    pub fn encoder_phase_ticks(&self) -> [f64; 4] {
        self.encoders.phase_ticks()
    }

    /// Cumulative counts reported so far per wheel (the sum of every delta read), ticks.
    pub fn encoder_counts_reported_ticks(&self) -> [i64; 4] {
        self.encoders.counts_reported_ticks()
    }

    /// The applied (clamped) motor powers.
    pub fn motor_powers(&self) -> WheelPowers {
        self.powers
    }

    /// Simulated time since construction, seconds.
    pub fn elapsed_s(&self) -> f64 {
        self.elapsed_s
    }

    /// The drive configuration (geometry) this robot was built with.
    pub fn drive_config(&self) -> &DriveConfig {
        &self.drive
    }

    /// The simulator constants this robot was built with.
    pub fn sim_config(&self) -> &SimConfig {
        &self.sim
    }

    fn substep(&mut self, h_s: f64) {
        let pending = self.drive_substep(h_s);
        self.finish_substep(pending, h_s);
    }

    /// The first half of a sub-step of `h_s`: motors and wheel contact forces give the wheels'
    /// and the chassis' velocities at the end of the sub-step. The pose has not moved yet;
    /// a shared world may still change the chassis velocity ([`SimRobot::apply_impulse`])
    /// before [`SimRobot::finish_substep`] moves it.
    pub(crate) fn drive_substep(&mut self, h_s: f64) -> PendingSubstep {
        let plant = &self.plant;
        let r_m = plant.center_to_wheel_m;
        // θ is held fixed over the sub-step: one rotation, used both ways.
        let floor_from_robot = Rotation2::new(self.pose.heading_rad);
        let velocity_robot = floor_from_robot.inverse_transform_vector(&self.velocity_floor());
        let omega = self.omega_rad_per_s;

        // 1. Motors with implicit back-EMF damping; the wheels' speeds with no contact force.
        let mut unloaded_m_per_s = [0.0; 4];
        let mut compliance = [0.0; 4];
        let mut rolling_gap = [0.0; 4];
        for wheel_idx in 0..4 {
            let effective_mass_kg =
                plant.wheel_mass_kg + h_s * plant.motor_damping_n_s_per_m[wheel_idx];
            let drive_n = plant.stall_force_n * self.powers[wheel_idx] / plant.max_power;
            unloaded_m_per_s[wheel_idx] =
                (plant.wheel_mass_kg * self.wheel_speeds_m_per_s[wheel_idx] + h_s * drive_n)
                    / effective_mass_kg;
            compliance[wheel_idx] = h_s / effective_mass_kg;
            let ground_m_per_s = ground_speed_m_per_s(wheel_idx, r_m, &velocity_robot, omega);
            rolling_gap[wheel_idx] = unloaded_m_per_s[wheel_idx] - ground_m_per_s;
        }

        // 2–3. Contact forces: rolling where traction allows, sliding at μ·N elsewhere.
        let mut system = [[0.0; 4]; 4];
        for (row_idx, row) in system.iter_mut().enumerate() {
            for (col_idx, entry) in row.iter_mut().enumerate() {
                *entry = h_s * plant.mobility[row_idx][col_idx];
            }
            row[row_idx] += compliance[row_idx];
        }
        let (forces_n, grips) = solve_contacts(&system, &rolling_gap, &plant.friction_limit_n);

        // 4. Apply the forces to the wheels and the chassis.
        let mut force_robot_n = Vector2::zeros();
        for (wheel_idx, force_n) in forces_n.iter().enumerate() {
            force_robot_n += wheel_direction(wheel_idx) * *force_n;
            self.wheel_speeds_m_per_s[wheel_idx] =
                flush_tiny(unloaded_m_per_s[wheel_idx] - compliance[wheel_idx] * force_n);
        }
        let torque_n_m = r_m * forces_n.iter().sum::<f64>();
        let velocity_robot =
            (velocity_robot + force_robot_n * (h_s / plant.mass_kg)).map(flush_tiny);
        let omega = flush_tiny(omega + h_s * torque_n_m / plant.yaw_inertia_kg_m2);
        let velocity_floor = floor_from_robot * velocity_robot;
        self.velocity_floor_m_per_s = [velocity_floor.x, velocity_floor.y];
        self.omega_rad_per_s = omega;
        self.contact_forces_n = forces_n;
        PendingSubstep { floor_from_robot, velocity_robot, omega_rad_per_s: omega, grips }
    }

    /// Changes the chassis velocity by an impulse on its centre (`impulse_floor_n_s`, floor
    /// frame, N·s) and an angular impulse (`angular_impulse_n_m_s`, N·m·s) between the two
    /// halves of a sub-step: a contact with another body. The wheels' speeds do not jump, so
    /// the next sub-step's traction fights the change and the wheels slip if it is too much.
    pub(crate) fn apply_impulse(
        &mut self,
        pending: &mut PendingSubstep,
        impulse_floor_n_s: Vector2<f64>,
        angular_impulse_n_m_s: f64,
    ) {
        let dv_floor = impulse_floor_n_s / self.plant.mass_kg;
        let d_omega = angular_impulse_n_m_s / self.plant.yaw_inertia_kg_m2;
        pending.velocity_robot += pending.floor_from_robot.inverse_transform_vector(&dv_floor);
        pending.omega_rad_per_s += d_omega;
        self.velocity_floor_m_per_s[0] += dv_floor.x;
        self.velocity_floor_m_per_s[1] += dv_floor.y;
        self.omega_rad_per_s = pending.omega_rad_per_s;
    }

    /// The second half of a sub-step: the pose moves with the chassis velocity (exact
    /// constant-twist step), slip is measured against the ground under each wheel, and the
    /// encoders count the wheels' rotation.
    pub(crate) fn finish_substep(&mut self, pending: PendingSubstep, h_s: f64) {
        let r_m = self.plant.center_to_wheel_m;
        let PendingSubstep { velocity_robot, omega_rad_per_s: omega, grips, .. } = pending;
        let delta = BodyDelta {
            dx_robot_m: velocity_robot.x * h_s,
            dy_robot_m: velocity_robot.y * h_s,
            dheading_rad: omega * h_s,
        };
        self.pose = integrate(self.pose, delta, Integrator::Exact);

        // 5. Slip, against the ground speeds the solve made the rolling wheels meet.
        for (wheel_idx, grip) in grips.iter().enumerate() {
            let ground_m_per_s = ground_speed_m_per_s(wheel_idx, r_m, &velocity_robot, omega);
            let slip_m_per_s = self.wheel_speeds_m_per_s[wheel_idx] - ground_m_per_s;
            self.slip_speeds_m_per_s[wheel_idx] = slip_m_per_s;
            let sliding = matches!(grip, Grip::Sliding { .. }) && slip_m_per_s != 0.0;
            self.slipping[wheel_idx] = sliding || slip_m_per_s.abs() > SLIP_THRESHOLD_M_PER_S;
            self.slip_distance_m += slip_m_per_s.abs() * h_s;
        }

        // 6. Encoders count wheel rotation.
        let rotation_ticks: [f64; 4] =
            std::array::from_fn(|i| self.wheel_speeds_m_per_s[i] * h_s * self.ticks_per_m[i]);
        self.encoders.accumulate(rotation_ticks);
        self.elapsed_s += h_s;
    }

    /// Chassis velocity in the floor frame, m/s.
    pub(crate) fn velocity_floor(&self) -> Vector2<f64> {
        Vector2::new(self.velocity_floor_m_per_s[0], self.velocity_floor_m_per_s[1])
    }

    /// Mass of the whole robot, kg.
    pub fn mass_kg(&self) -> f64 {
        self.plant.mass_kg
    }

    /// Yaw inertia about the chassis centre, kg·m².
    pub fn yaw_inertia_kg_m2(&self) -> f64 {
        self.plant.yaw_inertia_kg_m2
    }
}

/// A sub-step between [`SimRobot::drive_substep`] and [`SimRobot::finish_substep`]: the
/// chassis velocity the pose will move with, in the robot frame of the sub-step's start.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PendingSubstep {
    floor_from_robot: Rotation2<f64>,
    velocity_robot: Vector2<f64>,
    omega_rad_per_s: f64,
    grips: [Grip; 4],
}

/// Wheel `wheel_idx`'s drive direction `e_i` in the robot frame.
fn wheel_direction(wheel_idx: usize) -> Vector2<f64> {
    let [ex, ey] = WHEEL_DRIVE_DIRECTIONS[wheel_idx];
    Vector2::new(ex, ey)
}

/// The speed of the ground under wheel `wheel_idx` along `e_i`, `g_i = R_m·ω + e_i · v_R`.
fn ground_speed_m_per_s(
    wheel_idx: usize,
    center_to_wheel_m: f64,
    velocity_robot: &Vector2<f64>,
    omega_rad_per_s: f64,
) -> f64 {
    center_to_wheel_m * omega_rad_per_s + wheel_direction(wheel_idx).dot(velocity_robot)
}

/// A speed whose magnitude has decayed below any physical meaning (1e-12 m/s or rad/s) is
/// exactly 0, so that a robot at rest publishes 0 rather than a tail of denormal numbers.
fn flush_tiny(value: f64) -> f64 {
    if value.abs() < 1e-12 { 0.0 } else { value }
}

impl Plant {
    fn new(drive: &DriveConfig, sim: &SimConfig) -> Self {
        let center_to_wheel_m = drive.center_to_wheel_m();
        let mass_kg = sim.robot_mass_kg;
        let yaw_inertia_kg_m2 = sim.yaw_inertia_kg_m2(center_to_wheel_m);
        let stall_force_n = sim.stall_force_n(drive.wheel_free_speed_m_per_s());
        let motor_damping_n_s_per_m = sim
            .wheel_diameter_error
            .map(|error| stall_force_n / (drive.wheel_free_speed_m_per_s() * (1.0 + error)));
        let friction_limit_n =
            sim.normal_loads_n(center_to_wheel_m).map(|load_n| sim.traction_mu * load_n);
        let spin_mobility = center_to_wheel_m * center_to_wheel_m / yaw_inertia_kg_m2;
        let mobility = std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                let [ex_i, ey_i] = WHEEL_DRIVE_DIRECTIONS[i];
                let [ex_j, ey_j] = WHEEL_DRIVE_DIRECTIONS[j];
                spin_mobility + (ex_i * ex_j + ey_i * ey_j) / mass_kg
            })
        });
        Self {
            center_to_wheel_m,
            mass_kg,
            yaw_inertia_kg_m2,
            wheel_mass_kg: sim.wheel_effective_mass_kg,
            max_power: drive.max_power(),
            stall_force_n,
            motor_damping_n_s_per_m,
            friction_limit_n,
            mobility,
        }
    }
}

/// The contact forces of one sub-step: the solution of `system · F = gap` for the rolling
/// wheels, with `|F_i| ≤ limit_i` (an active-set solve of the box-constrained problem; see the
/// module docs). Returns the forces and each wheel's grip.
fn solve_contacts(
    system: &[[f64; 4]; 4],
    gap: &[f64; 4],
    limit_n: &[f64; 4],
) -> ([f64; 4], [Grip; 4]) {
    let mut grips = [Grip::Rolling; 4];
    let mut forces_n = [0.0; 4];
    for _ in 0..MAX_FRICTION_ROUNDS {
        forces_n = solve_with_grips(system, gap, limit_n, &grips);
        // Rolling wheels that need more than traction gives slide, all at once.
        let mut changed = false;
        for wheel_idx in 0..4 {
            let force_n = forces_n[wheel_idx];
            if grips[wheel_idx] == Grip::Rolling && force_n.abs() > limit_n[wheel_idx] {
                grips[wheel_idx] = Grip::Sliding { sign: force_n.signum() };
                changed = true;
            }
        }
        if changed {
            continue;
        }
        // A sliding wheel whose end-of-step slip opposes its friction would regrip: release
        // the worst one and solve again.
        let mut worst: Option<(usize, f64)> = None;
        for wheel_idx in 0..4 {
            if let Grip::Sliding { sign } = grips[wheel_idx] {
                let slip = gap[wheel_idx]
                    - (0..4).map(|col| system[wheel_idx][col] * forces_n[col]).sum::<f64>();
                let wrong_way = -slip * sign;
                if wrong_way > 0.0 && worst.is_none_or(|(_, w)| wrong_way > w) {
                    worst = Some((wheel_idx, wrong_way));
                }
            }
        }
        match worst {
            Some((wheel_idx, _)) => grips[wheel_idx] = Grip::Rolling,
            None => return (forces_n, grips),
        }
    }
    // Not settled (not seen in practice): still never exceed traction.
    for wheel_idx in 0..4 {
        let limit = limit_n[wheel_idx];
        if forces_n[wheel_idx].abs() > limit {
            forces_n[wheel_idx] = forces_n[wheel_idx].clamp(-limit, limit);
            grips[wheel_idx] = Grip::Sliding { sign: forces_n[wheel_idx].signum() };
        }
    }
    (forces_n, grips)
}

/// Solves for the rolling wheels' forces with the sliding wheels' forces fixed at their
/// limits: the sliding rows and columns become identity rows (the matrix stays symmetric
/// positive definite) and their known forces move to the right-hand side.
fn solve_with_grips(
    system: &[[f64; 4]; 4],
    gap: &[f64; 4],
    limit_n: &[f64; 4],
    grips: &[Grip; 4],
) -> [f64; 4] {
    let fixed: [Option<f64>; 4] = std::array::from_fn(|i| match grips[i] {
        Grip::Rolling => None,
        Grip::Sliding { sign } => Some(sign * limit_n[i]),
    });
    let mut matrix = Matrix4::zeros();
    let mut rhs = Vector4::zeros();
    for row_idx in 0..4 {
        if let Some(force_n) = fixed[row_idx] {
            matrix[(row_idx, row_idx)] = 1.0;
            rhs[row_idx] = force_n;
            continue;
        }
        rhs[row_idx] = gap[row_idx];
        for col_idx in 0..4 {
            match fixed[col_idx] {
                Some(force_n) => rhs[row_idx] -= system[row_idx][col_idx] * force_n,
                None => matrix[(row_idx, col_idx)] = system[row_idx][col_idx],
            }
        }
    }
    // The matrix is symmetric positive definite, so Cholesky succeeds; LU only guards against
    // round-off making it numerically indefinite.
    let solution = match matrix.cholesky() {
        Some(cholesky) => cholesky.solve(&rhs),
        None => matrix.lu().solve(&rhs).unwrap_or_else(Vector4::zeros),
    };
    [solution[0], solution[1], solution[2], solution[3]]
}

#[cfg(test)]
mod tests;
