//! Mission figures, network-free (through [`VirtualFleet`]: the coordinator's core, the robot
//! loops and the simulated world's physics, in virtual time): a 1 m square patrol with
//! pass-through corners against the same square stopping at every corner. Target: the
//! pass-through square takes ≤ 0.8× the time of the stopping one, cuts no corner by more than
//! its tolerance (5 cm) and never leaves the field.
//!
//! Printed per run: time (virtual s), the largest distance by which the truth missed a
//! corner, and whether any footprint touched the wall.

use drive::Pose2;
use proto::{MissionRequest, MissionState, Repeat, RobotId, Waypoint};
use tests::virtual_fleet::{VirtualFleet, VirtualFleetConfig, VirtualRobotSpec};

const CORNERS: [(f64, f64); 4] = [(1.3, 1.3), (2.3, 1.3), (2.3, 2.3), (1.3, 2.3)];

struct Run {
    seconds: f64,
    worst_corner_miss_m: f64,
    wall_contacts: usize,
    state: MissionState,
}

fn square(stop: bool, rounds: u32) -> anyhow::Result<Run> {
    let start = Pose2::new(CORNERS[0].0, CORNERS[0].1, 0.0);
    let mut fleet =
        VirtualFleet::new(VirtualFleetConfig::with_robots(vec![VirtualRobotSpec::new(
            0, start, 7,
        )?]))?;
    let id = RobotId::new("r0")?;
    fleet.run_until(1.0, |_| false);
    // The square after the start: corners 1, 2, 3 and back to 0.
    let waypoints = [1, 2, 3, 0]
        .into_iter()
        .map(|i| Waypoint { stop: Some(stop), ..Waypoint::at(CORNERS[i].0, CORNERS[i].1) })
        .collect();
    let request = MissionRequest { waypoints, repeat: Repeat::Count(rounds), priority: 0 };
    fleet.start_mission(&id, request).map_err(|e| anyhow::anyhow!("{e}"))?;
    let started_s = fleet.now_s();
    let mut closest = [f64::INFINITY; 4];
    let done = fleet.run_until(120.0, |fleet| {
        let truth = fleet.truth(&id);
        for (c, (x, y)) in closest.iter_mut().zip(CORNERS) {
            *c = c.min((truth.x_m - x).hypot(truth.y_m - y));
        }
        fleet.mission(&id).is_some_and(|m| m.state.is_terminal())
    });
    anyhow::ensure!(done, "the square never ended");
    let state = fleet.mission(&id).map_or(MissionState::Aborted, |m| m.state);
    Ok(Run {
        seconds: fleet.now_s() - started_s,
        worst_corner_miss_m: closest.into_iter().fold(0.0, f64::max),
        wall_contacts: fleet.contacts().len(),
        state,
    })
}

fn main() -> anyhow::Result<()> {
    println!("mission_patrol: 1 m square, default robot, virtual time");
    for rounds in [1, 3] {
        let pass = square(false, rounds)?;
        let stop = square(true, rounds)?;
        for (name, run) in [("pass-through", &pass), ("stop at corners", &stop)] {
            println!(
                "  {rounds} round(s), {name:>15}: {:6.2} s, {:?}, worst corner miss {:.3} m, contacts {}",
                run.seconds, run.state, run.worst_corner_miss_m, run.wall_contacts
            );
        }
        println!(
            "  {rounds} round(s): time ratio pass-through / stops = {:.2}",
            pass.seconds / stop.seconds
        );
    }
    Ok(())
}
