//! The mission core on a point robot with bounded acceleration (no network, no clock).

use drive::{ControllerConfig, Observation, Pose2, Twist};
use proto::Waypoint;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{Finish, MissionCore};

const DT_S: f64 = 0.025;
/// The plant's acceleration limit, m/s² (the default robot's slew allows ≈ 4.7).
const ACCEL_M_PER_S2: f64 = 4.7;
const FIELD_M: f64 = 3.66;

/// A point robot whose velocity follows the command within an acceleration limit.
struct Plant {
    pose: Pose2,
    velocity: [f64; 2],
}

impl Plant {
    fn new(x_m: f64, y_m: f64) -> Self {
        Self { pose: Pose2::new(x_m, y_m, 0.0), velocity: [0.0, 0.0] }
    }

    fn apply(&mut self, command: Twist) {
        let dv = [command.vx_m_per_s - self.velocity[0], command.vy_m_per_s - self.velocity[1]];
        let norm = dv[0].hypot(dv[1]);
        let max_dv = ACCEL_M_PER_S2 * DT_S;
        let scale = if norm > max_dv { max_dv / norm } else { 1.0 };
        self.velocity[0] += dv[0] * scale;
        self.velocity[1] += dv[1] * scale;
        self.pose.x_m += self.velocity[0] * DT_S;
        self.pose.y_m += self.velocity[1] * DT_S;
        self.pose.heading_rad += command.omega_rad_per_s * DT_S;
    }

    fn observation(&self) -> Observation {
        Observation {
            pose: self.pose,
            speed_m_per_s: Some(self.velocity[0].hypot(self.velocity[1])),
            held_back: false,
            in_moving_traffic: false,
            remaining_m: None,
        }
    }

    fn speed(&self) -> f64 {
        self.velocity[0].hypot(self.velocity[1])
    }
}

/// What a run saw.
struct Run {
    finish: Option<Finish>,
    /// Terminal outcomes reported (must be exactly one).
    finishes: usize,
    elapsed_s: f64,
    /// For each waypoint reached: its index and the robot's distance to it and speed then.
    reached: Vec<(usize, f64, f64)>,
    left_field: bool,
}

fn run(core: &mut MissionCore, plant: &mut Plant, limit_s: f64) -> Run {
    let mut run =
        Run { finish: None, finishes: 0, elapsed_s: 0.0, reached: Vec::new(), left_field: false };
    while run.elapsed_s < limit_s {
        let idx = core.current();
        let step = core.step(&plant.observation(), DT_S);
        assert!(step.reached <= 1, "one waypoint per step");
        if step.reached > 0 {
            let waypoint = core.waypoints()[idx];
            let distance = (waypoint.x_m - plant.pose.x_m).hypot(waypoint.y_m - plant.pose.y_m);
            run.reached.push((idx, distance, plant.speed()));
        }
        if let Some(finish) = step.finished {
            run.finishes += 1;
            run.finish = Some(finish);
        }
        plant.apply(step.command_floor);
        let p = plant.pose;
        run.left_field |= !(0.0..=FIELD_M).contains(&p.x_m) || !(0.0..=FIELD_M).contains(&p.y_m);
        run.elapsed_s += DT_S;
        if core.is_finished() && plant.speed() < 1e-3 {
            break;
        }
    }
    // Nothing more is ever reported after the end.
    for _ in 0..10 {
        if !core.is_finished() {
            break;
        }
        let step = core.step(&plant.observation(), DT_S);
        run.finishes += usize::from(step.finished.is_some());
        assert_eq!(step.command_floor, Twist::default());
    }
    run
}

fn controller() -> ControllerConfig {
    ControllerConfig { timeout_s: 30.0, ..ControllerConfig::default() }
}

fn square(stop_at_corners: bool) -> Vec<Waypoint> {
    [(1.5, 1.0), (2.5, 1.0), (2.5, 2.0), (1.5, 2.0), (1.5, 1.0)]
        .into_iter()
        .map(|(x, y)| Waypoint { stop: Some(stop_at_corners), ..Waypoint::at(x, y) })
        .collect()
}

#[test]
fn random_missions_end_once_and_reach_every_waypoint_within_tolerance() {
    for seed in 0..200u64 {
        let mut rng = StdRng::seed_from_u64(seed);
        let n = rng.random_range(3..=6);
        let waypoints: Vec<Waypoint> = (0..n)
            .map(|_| Waypoint {
                stop: Some(rng.random_bool(0.3)),
                tolerance_m: rng.random_bool(0.3).then(|| rng.random_range(0.02..0.1)),
                heading_rad: rng.random_bool(0.3).then(|| rng.random_range(-3.0..3.0)),
                dwell_s: rng.random_bool(0.1).then(|| rng.random_range(0.0..0.3)),
                ..Waypoint::at(
                    rng.random_range(0.3..FIELD_M - 0.3),
                    rng.random_range(0.3..FIELD_M - 0.3),
                )
            })
            .collect();
        let rounds = rng.random_range(1..=2);
        let mut core = MissionCore::new(waypoints.clone(), Some(rounds), controller());
        let mut plant = Plant::new(rng.random_range(0.3..3.3), rng.random_range(0.3..3.3));
        let run = run(&mut core, &mut plant, 120.0);
        assert_eq!(run.finishes, 1, "seed {seed}: {:?}", run.finish);
        assert_eq!(run.finish, Some(Finish::Succeeded), "seed {seed}");
        assert_eq!(run.reached.len(), n * rounds as usize, "seed {seed}");
        assert_eq!(core.reached(), (n * rounds as usize) as u64, "seed {seed}");
        assert!(!run.left_field, "seed {seed}");
        for (idx, distance_m, speed) in &run.reached {
            let tolerance = waypoints[*idx].tolerance_m.unwrap_or(0.05);
            assert!(*distance_m <= tolerance + 1e-9, "seed {seed}: waypoint {idx} at {distance_m}");
            if core.is_stop(*idx) {
                assert!(*speed <= 0.05, "seed {seed}: stop waypoint {idx} passed at {speed} m/s");
            }
        }
        // The robot ends at the last waypoint, within tolerance.
        let last = waypoints[n - 1];
        let distance = (last.x_m - plant.pose.x_m).hypot(last.y_m - plant.pose.y_m);
        assert!(distance <= last.tolerance_m.unwrap_or(0.05), "seed {seed}: ends {distance} m off");
    }
}

#[test]
fn pass_through_corners_keep_speed() {
    let mut pass = MissionCore::new(square(false), Some(1), controller());
    let pass_run = run(&mut pass, &mut Plant::new(1.5, 1.0), 60.0);
    let mut stop = MissionCore::new(square(true), Some(1), controller());
    let stop_run = run(&mut stop, &mut Plant::new(1.5, 1.0), 60.0);
    assert_eq!(pass_run.finish, Some(Finish::Succeeded));
    assert_eq!(stop_run.finish, Some(Finish::Succeeded));
    // The corners (not the start, not the end) are passed fast.
    for (idx, _, speed) in &pass_run.reached[1..4] {
        assert!(*speed > 0.2, "corner {idx} passed at {speed} m/s");
    }
    let ratio = pass_run.elapsed_s / stop_run.elapsed_s;
    println!(
        "square: pass-through {:.2} s, stops {:.2} s, ratio {ratio:.2}",
        pass_run.elapsed_s, stop_run.elapsed_s
    );
    // On this point robot (4.7 m/s², no lag) stopping costs little; the simulated robots'
    // figure is in the benchmark.
    assert!(ratio <= 0.85, "ratio {ratio}");
}

#[test]
fn rounds_repeat_and_forever_keeps_going() {
    let mut core = MissionCore::new(square(false), None, controller());
    let run = run(&mut core, &mut Plant::new(1.5, 1.0), 30.0);
    assert_eq!(run.finishes, 0);
    assert!(core.round() >= 3, "round {}", core.round());
}

#[test]
fn pause_keeps_the_waypoint_and_append_extends() {
    let waypoints = vec![Waypoint::at(2.0, 1.0), Waypoint::at(2.0, 2.0)];
    let mut core = MissionCore::new(waypoints, Some(1), controller());
    let mut plant = Plant::new(1.0, 1.0);
    for _ in 0..20 {
        let step = core.step(&plant.observation(), DT_S);
        plant.apply(step.command_floor);
    }
    core.pause();
    assert_eq!(core.current(), 0);
    core.append(&[Waypoint::at(1.0, 2.0)]);
    assert!(!core.is_stop(1), "the old last waypoint became pass-through");
    let run = run(&mut core, &mut plant, 30.0);
    assert_eq!(run.finish, Some(Finish::Succeeded));
    assert_eq!(core.reached(), 3);
    assert!((plant.pose.x_m - 1.0).hypot(plant.pose.y_m - 2.0) <= 0.05);
}

#[test]
fn a_stuck_robot_aborts_once() {
    let mut core = MissionCore::new(vec![Waypoint::at(2.0, 1.0)], Some(1), controller());
    let observation = Plant::new(1.0, 1.0).observation();
    let mut finishes = Vec::new();
    for _ in 0..400 {
        if let Some(finish) = core.step(&observation, DT_S).finished {
            finishes.push(finish);
        }
    }
    assert_eq!(finishes, vec![Finish::Aborted("stalled".into())]);
}
