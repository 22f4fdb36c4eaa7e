//! # tests: the scenario harness for real-zenoh end-to-end tests
//!
//! Integration tests (in `tests/tests/`) read like scenarios: start a private zenoh network
//! on loopback, spawn simulated robots running the real robot service (`robot::run` over
//! `sim_agent::SimHardware`), watch what they publish, send them goals and e-stops, and
//! wait (always with a timeout) until something holds.
//!
//! ```no_run
//! # use std::time::Duration;
//! # use drive::Pose2;
//! # use proto::{Pose, RobotConfig, RobotTopic};
//! # use tests::*;
//! # async fn scenario() -> anyhow::Result<()> {
//! let net = TestNet::start().await?;
//! let robot = spawn_sim_robot(&net, "r1", Pose2::default(), RobotConfig::default()).await?;
//! let client = net.client().await?;
//! let truth = Watch::<Pose>::subscribe(&client, robot.key(RobotTopic::Truth)).await?;
//! let goal = floor_goal(0.3, 0.0, 0.0);
//! let goals = GoalStream::start(client.clone(), robot.id().clone(), goal, GOAL_PERIOD);
//! truth.wait_for(Duration::from_secs(2), "moving along +x", |pose| pose.vx_m_per_s > 0.2).await?;
//! goals.stop().await?;
//! robot.stop().await?;
//! net.close().await
//! # }
//! ```
//!
//! # Layout
//! - [`net`]: [`TestNet`], a router on a free loopback port and the client sessions of a test.
//! - [`robots`]: [`spawn_sim_robot`] and [`RobotHandle`] (stop, or kill to simulate a crash).
//! - [`watch`]: [`Watch`], the latest decoded value of a key, a count and a short history.
//! - [`commands`]: [`send_goal`], [`send_estop`], [`send_raw`], [`GoalStream`].
//! - [`fleet`]: [`TestFleet`](fleet::TestFleet), a coordinator and N agents, with HTTP
//!   ([`Api`](fleet::Api)) and WebSocket ([`WsClient`](fleet::WsClient)) clients.
//! - [`process`]: [`FleetProcess`](process::FleetProcess), the real `fleet` binary as a child
//!   process (router, coordinator, robots), ended by SIGTERM or SIGKILL.
//! - [`postgres`]: [`TestPostgres`](postgres::TestPostgres), a throw-away PostgreSQL server
//!   (initdb and pg_ctl on a temporary directory and a free loopback port), stoppable and
//!   restartable for failover tests.
//! - [`wait`]: [`wait_until`] and [`within`], polling and deadlines with clear errors.
//! - [`virtual_fleet`]: [`VirtualFleet`](virtual_fleet::VirtualFleet), the coordinator's
//!   fleet core, the robots' loops and the shared world stepped together in virtual time
//!   (network-free multi-robot simulations).
//! - [`serial`]: robots on a serial link: [`SerialLoop`](serial::SerialLoop), the loop's core
//!   over `robot::SerialHardware` stepped by the test, [`audit_ticks`](serial::audit_ticks)
//!   (what the host integrated against what the emulated controller sent), and
//!   [`spawn_serial_robot`](serial::spawn_serial_robot) (the real robot service over serial).
//! - [`serial_proxy`]: [`SerialProxy`](serial_proxy::SerialProxy), a pty pair in the middle of
//!   a serial link that drops, corrupts, duplicates and delays bytes, and cuts the line.
//! - [`browser`]: [`Browser`](browser::Browser), headless Chromium under chromedriver over
//!   WebDriver, for the dashboard's real-browser test.
//!
//! **Invariant:** every wait in the harness has a timeout, and every subscriber it declares
//! uses a non-blocking callback, so a stuck robot fails a test instead of hanging it.
//!
//! The harness is test support: its functions return `anyhow::Result` with context, so a
//! failing scenario says which step failed and what was last seen.

pub mod browser;
pub mod commands;
pub mod fleet;
pub mod net;
pub mod postgres;
pub mod process;
pub mod robots;
pub mod serial;
pub mod serial_proxy;
pub mod virtual_fleet;
pub mod wait;
pub mod watch;

pub use commands::{
    EstopTarget, GOAL_PERIOD, GoalStream, GoalStreamReport, TEST_SENDER, floor_goal, robot_goal,
    send_estop, send_goal, send_raw, wait_for_subscribers,
};
pub use net::TestNet;
pub use robots::{
    RobotHandle, RobotSession, SimRobotOptions, spawn_sim_robot, spawn_sim_robot_with,
};
pub use wait::{POLL_INTERVAL, wait_until, within};

/// The integer in environment variable `name`, if it is set (a test's seed or count); an
/// error names the variable when it is not an integer.
pub fn env_u64(name: &str) -> anyhow::Result<Option<u64>> {
    match std::env::var(name) {
        Ok(text) => Ok(Some(text.parse().map_err(|e| anyhow::anyhow!("{name}={text}: {e}"))?)),
        Err(_) => Ok(None),
    }
}
pub use watch::{Received, Watch, live_tokens};

/// Floor-frame speed `hypot(vx, vy)` of a pose message, m/s.
pub fn speed_m_per_s(pose: &proto::Pose) -> f64 {
    pose.vx_m_per_s.hypot(pose.vy_m_per_s)
}

/// `true` when every motor power of `status` is exactly 0 (a stopped or e-stopped robot:
/// the stop path bypasses the slew limiter, so there is no ramp to wait for).
pub fn motors_off(status: &proto::RobotStatus) -> bool {
    status.motor_powers.iter().all(|power| *power == 0.0)
}

/// This process's resident set size now (`VmRSS` of `/proc/self/status`), KiB.
pub fn rss_kib() -> anyhow::Result<u64> {
    let status = std::fs::read_to_string("/proc/self/status")?;
    status
        .lines()
        .find_map(|line| line.strip_prefix("VmRSS:"))
        .and_then(|rest| rest.trim().trim_end_matches("kB").trim().parse().ok())
        .ok_or_else(|| anyhow::anyhow!("no VmRSS in /proc/self/status"))
}
