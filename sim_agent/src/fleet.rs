//! `fleet sim`: N simulated robots in one process, each running the real robot-service loop
//! (`robot::run`) over its own body in one [`SharedWorld`]: they share one site and collide
//! with each other, its wall and its obstacles. They start in the site's free space.
//!
//! By default all robots share one zenoh session (cheap: one connection to the router); one
//! session per robot is available for realism, and saturates a 2-core machine near 1,000
//! robots.

use std::collections::BTreeMap;
use std::sync::Arc;

use drive::Pose2;
use proto::{RobotConfig, RobotId};
use robot::{IdCheck, RobotServiceConfig, RunReport};
use site::Site;
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;
use transport::SessionOptions;
use zenoh::Session;

use crate::config::{SimConfig, SimConfigError};
use crate::physics::SimRobot;
use crate::shared::{DEFAULT_STEP_PERIOD, SharedWorld};
use crate::start::{PlacementError, site_spread_poses, site_start_poses};
use crate::world::{WorldConfig, WorldError};

/// The default field: the VEX field, 3.66 m square ([`Site::vex_field`]).
pub const VEX_FIELD_M: f64 = site::VEX_FIELD_M;

/// A simulated fleet.
#[derive(Debug, Clone)]
pub struct SimFleetConfig {
    /// One id per robot.
    pub robot_ids: Vec<RobotId>,
    /// Every robot's configuration.
    pub robot: RobotConfig,
    /// The physics; robot `i` gets seed `sim.seed + i`.
    pub sim: SimConfig,
    /// The site the robots share: its wall and obstacles are solid, and the robots start in
    /// its free space. Default [`Site::vex_field`].
    pub site: Arc<Site>,
    /// Express publishing of poses and truths (see `robot::RobotServiceConfig::express`).
    /// Off by default here: hundreds of robots on one session are cheaper batched.
    pub express: bool,
    /// Every robot publishes its raw encoder deltas on `…/ticks`
    /// (see `robot::RobotServiceConfig::publish_ticks`). Off by default.
    pub publish_ticks: bool,
    /// Where the robots start.
    pub placement: Placement,
    /// What stands between each robot's loop and its body.
    pub link: RobotLink,
}

/// What stands between a simulated robot's loop and its body.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum RobotLink {
    /// The loop drives its body in the world directly (`SimHardware`'s slot).
    #[default]
    Direct,
    /// Through the serial stack, as a real robot: an emulated motor controller
    /// ([`crate::device::EmulatedDevice`]) moves the body in the world and speaks the link
    /// protocol on a pseudo-terminal, and the loop drives it with `robot::SerialHardware`
    /// (`--hardware serial-sim`). The controller publishes the ground truth.
    EmulatedSerial,
}

/// Where a simulated fleet's robots start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Placement {
    /// A centred grid, 0.6 m apart while they fit ([`crate::start_poses`]; on a site with
    /// obstacles [`crate::start::site_start_poses`]; `fleet sim`).
    #[default]
    Packed,
    /// One robot in the middle of each cell of a grid over the whole field, so that every
    /// robot has room round it ([`crate::spread_poses`]; on a site with obstacles
    /// [`crate::start::site_spread_poses`]; `fleet demo`).
    Spread,
}

impl SimFleetConfig {
    /// `n` default robots `r0 … r{n−1}` on the VEX field.
    pub fn new(n: usize) -> Self {
        Self {
            robot_ids: default_robot_ids(n),
            robot: RobotConfig::default(),
            sim: SimConfig::default(),
            site: Arc::new(Site::vex_field()),
            express: false,
            publish_ticks: false,
            placement: Placement::Packed,
            link: RobotLink::Direct,
        }
    }

    /// Each robot's start pose, footprints clear of each other, of the wall and of the
    /// site's obstacles and keepout zones; or the error naming the field the fleet would
    /// need (a site with nothing but its wall) or the site and how many robots fit on it.
    pub fn start_poses(&self) -> Result<Vec<Pose2>, PlacementError> {
        let place = match self.placement {
            Placement::Packed => site_start_poses,
            Placement::Spread => site_spread_poses,
        };
        place(self.robot_ids.len(), &self.site, self.robot.footprint_radius_m)
    }

    /// The shared world of the fleet: its site, walled.
    pub fn world(&self) -> WorldConfig {
        WorldConfig::new(Arc::clone(&self.site))
    }
}

/// `r0 … r{n−1}`.
pub fn default_robot_ids(n: usize) -> Vec<RobotId> {
    (0..n).filter_map(|idx| RobotId::new(format!("r{idx}")).ok()).collect()
}

/// How the robots reach zenoh.
#[derive(Debug, Clone)]
pub enum Sessions {
    /// All robots share this session.
    Shared(Session),
    /// Each robot opens its own session with these options (closed when it stops).
    PerRobot(SessionOptions),
    /// Each robot opens its own session with its own options, e.g. its own certificate and
    /// credentials (closed when it stops).
    Individual(Arc<BTreeMap<RobotId, SessionOptions>>),
}

/// Why the fleet stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum SimFleetError {
    /// The simulator configuration is invalid.
    #[error(transparent)]
    Sim(#[from] SimConfigError),
    /// The robot configuration is invalid.
    #[error(transparent)]
    Robot(#[from] robot::RobotConfigError),
    /// A robot service failed.
    #[error("robot {robot_id}: {source}")]
    Service {
        /// Which robot.
        robot_id: RobotId,
        /// What failed.
        source: robot::ServiceError,
    },
    /// A per-robot session did not open.
    #[error(transparent)]
    Transport(#[from] transport::TransportError),
    /// [`Sessions::Individual`] has no session options for this robot.
    #[error("no zenoh session options for robot {0}")]
    NoSession(RobotId),
    /// A robot task panicked.
    #[error("robot task failed: {0}")]
    Join(String),
    /// The fleet does not fit on the field, or in the site's free space.
    #[error(transparent)]
    Start(#[from] PlacementError),
    /// A robot could not be put into the world (a duplicate id, an overlap).
    #[error(transparent)]
    World(#[from] WorldError),
    /// The start-up check of the ids on the network failed.
    #[error("checking the robot ids on the network: {0}")]
    Check(#[source] robot::ServiceError),
    /// Other processes run under these ids (their liveliness tokens exist): no robot of
    /// the fleet was started.
    #[error(
        "robot ids already in use on the network: {}; no robot was started (stop the other \
         processes or pick other ids)",
        id_list(.0)
    )]
    IdsInUse(Vec<RobotId>),
    /// A robot's emulated motor controller did not start.
    #[error("robot {robot_id}'s emulated controller: {source}")]
    Device {
        /// Which robot.
        robot_id: RobotId,
        /// What failed.
        source: crate::device::DeviceError,
    },
    /// A robot's serial link to its emulated controller did not come up.
    #[error("robot {robot_id}: {source}")]
    Serial {
        /// Which robot.
        robot_id: RobotId,
        /// What failed.
        source: robot::SerialError,
    },
    /// Two robots of the fleet were given the same id.
    #[error("robot id `{0}` is given twice; every simulated robot needs its own id")]
    DuplicateId(RobotId),
}

/// `r0, r1, r2`.
fn id_list(ids: &[RobotId]) -> String {
    ids.iter().map(RobotId::as_str).collect::<Vec<_>>().join(", ")
}

/// The first id that appears twice in `ids`, if any.
pub fn first_duplicate(ids: &[RobotId]) -> Option<&RobotId> {
    let mut seen = std::collections::HashSet::with_capacity(ids.len());
    ids.iter().find(|id| !seen.insert(*id))
}

/// Runs every robot until `shutdown`; returns their reports in id order.
///
/// Refuses a fleet that gives one id to two robots ([`SimFleetError::DuplicateId`]). Before
/// any robot declares anything, every id is checked on the network through the session its
/// robot will use: when any is already live (another process runs under it), nothing is
/// declared and the error names every such id ([`SimFleetError::IdsInUse`]), so a fleet that
/// cannot start leaves no robots behind in anyone's view.
pub async fn run(
    config: SimFleetConfig,
    sessions: Sessions,
    shutdown: CancellationToken,
) -> Result<Vec<(RobotId, RunReport)>, SimFleetError> {
    if let Some(id) = first_duplicate(&config.robot_ids) {
        return Err(SimFleetError::DuplicateId(id.clone()));
    }
    let drive = robot::drive_config(&config.robot)?;
    config.sim.validate()?;
    let starts = config.start_poses()?;
    let world = SharedWorld::new(config.world())?;
    let Some(opened) = open_sessions(&config.robot_ids, &sessions, &shutdown).await? else {
        return Ok(Vec::new());
    };
    let checked = tokio::select! {
        biased;
        _ = shutdown.cancelled() => None,
        checked = robot::ids_in_use(&opened.sessions) => Some(checked),
    };
    let in_use = match checked {
        None => {
            opened.close().await;
            return Ok(Vec::new());
        }
        Some(Err(source)) => {
            opened.close().await;
            return Err(SimFleetError::Check(source));
        }
        Some(Ok(in_use)) => in_use,
    };
    if !in_use.is_empty() {
        opened.close().await;
        return Err(SimFleetError::IdsInUse(in_use));
    }
    let owned = opened.owned;
    let mut tasks = JoinSet::new();
    for (robot_idx, ((robot_id, session), start)) in
        opened.sessions.into_iter().zip(starts).enumerate()
    {
        let sim = SimConfig { seed: config.sim.seed.wrapping_add(robot_idx as u64), ..config.sim };
        let service = RobotServiceConfig {
            robot: config.robot.clone(),
            start_pose: start,
            express: config.express,
            publish_ticks: config.publish_ticks,
            id_check: IdCheck::Done,
            ..RobotServiceConfig::new(robot_id.clone())
        };
        let shutdown = shutdown.clone();
        match config.link {
            RobotLink::Direct => {
                let body = SimRobot::new(drive, sim, start)?;
                let hardware =
                    world.add_robot(robot_id.clone(), body, config.robot.footprint_radius_m)?;
                tasks.spawn(run_robot(service, session, owned, hardware, shutdown));
            }
            RobotLink::EmulatedSerial => {
                let device = crate::device::EmulatedDevice::start(crate::device::DeviceConfig {
                    robot: config.robot.clone(),
                    sim,
                    start,
                    session: Some(session.clone()),
                    world: Some(world.clone()),
                    ..crate::device::DeviceConfig::new(robot_id.clone())
                })
                .map_err(|source| SimFleetError::Device { robot_id: robot_id.clone(), source })?;
                let serial = robot::SerialConfig::new(device.pty_path(), &config.robot);
                tasks.spawn(async move {
                    let opened =
                        tokio::task::spawn_blocking(move || robot::SerialHardware::open(serial))
                            .await
                            .map_err(|error| SimFleetError::Join(error.to_string()))?;
                    let robot_id = service.robot_id.clone();
                    let hardware =
                        opened.map_err(|source| SimFleetError::Serial { robot_id, source })?;
                    let result = run_robot(service, session, owned, hardware, shutdown).await;
                    // The loop has stopped the motors; now the controller goes.
                    drop(device);
                    result
                });
            }
        }
    }
    // The world steps until the last robot has stopped (its motors written off).
    let world_stop = shutdown.child_token();
    let world_task = tokio::spawn(world.run(DEFAULT_STEP_PERIOD, world_stop.clone()));
    let mut reports = Vec::with_capacity(config.robot_ids.len());
    let mut first_error = None;
    while let Some(joined) = tasks.join_next().await {
        match joined {
            Ok(Ok(report)) => reports.push(report),
            Ok(Err(error)) => {
                // One robot failing (e.g. its session) stops the fleet: a partial sim misleads.
                shutdown.cancel();
                first_error.get_or_insert(error);
            }
            Err(error) => {
                shutdown.cancel();
                first_error.get_or_insert(SimFleetError::Join(error.to_string()));
            }
        }
    }
    world_stop.cancel();
    if let Err(error) = world_task.await {
        first_error.get_or_insert(SimFleetError::Join(error.to_string()));
    }
    if let Some(error) = first_error {
        return Err(error);
    }
    reports.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(reports)
}

/// One robot's loop over `hardware` until `shutdown`; closes its own session after.
async fn run_robot<H: robot::Hardware + 'static>(
    service: RobotServiceConfig,
    session: Session,
    owned: bool,
    hardware: H,
    shutdown: CancellationToken,
) -> Result<(RobotId, RunReport), SimFleetError> {
    let robot_id = service.robot_id.clone();
    let result = robot::run(service, session.clone(), hardware, shutdown).await;
    if owned && let Err(error) = session.close().await {
        tracing::debug!(%error, "closing a robot's session");
    }
    result
        .map(|report| (robot_id.clone(), report))
        .map_err(|source| SimFleetError::Service { robot_id, source })
}

/// Each robot's session, in the fleet's order.
struct OpenedSessions {
    sessions: Vec<(RobotId, Session)>,
    /// The sessions are the robots' own (closed when they stop), not one shared session.
    owned: bool,
}

impl OpenedSessions {
    /// Closes the robots' own sessions (a shared one is the caller's).
    async fn close(self) {
        if !self.owned {
            return;
        }
        for (_, session) in self.sessions {
            if let Err(error) = session.close().await {
                tracing::debug!(%error, "closing a robot's session");
            }
        }
    }
}

/// Opens (or shares) every robot's session, concurrently; `None` when `shutdown` came first.
async fn open_sessions(
    ids: &[RobotId],
    sessions: &Sessions,
    shutdown: &CancellationToken,
) -> Result<Option<OpenedSessions>, SimFleetError> {
    let options: Vec<SessionOptions> = match sessions {
        Sessions::Shared(shared) => {
            let sessions = ids.iter().map(|robot_id| (robot_id.clone(), shared.clone())).collect();
            return Ok(Some(OpenedSessions { sessions, owned: false }));
        }
        Sessions::PerRobot(options) => vec![options.clone(); ids.len()],
        Sessions::Individual(options) => ids
            .iter()
            .map(|robot_id| {
                options
                    .get(robot_id)
                    .cloned()
                    .ok_or_else(|| SimFleetError::NoSession(robot_id.clone()))
            })
            .collect::<Result<_, _>>()?,
    };
    let opening = options.iter().map(SessionOptions::open);
    let results = tokio::select! {
        biased;
        _ = shutdown.cancelled() => None,
        results = futures::future::join_all(opening) => Some(results),
    };
    let mut opened = OpenedSessions { sessions: Vec::with_capacity(ids.len()), owned: true };
    let mut first_error = None;
    for (robot_id, result) in ids.iter().zip(results.into_iter().flatten()) {
        match result {
            Ok(session) => opened.sessions.push((robot_id.clone(), session)),
            Err(error) => {
                first_error.get_or_insert(error);
            }
        }
    }
    if first_error.is_some() || opened.sessions.len() < ids.len() {
        opened.close().await;
        return first_error.map_or(Ok(None), |error| Err(error.into()));
    }
    Ok(Some(opened))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(names: &[&str]) -> Vec<RobotId> {
        names.iter().map(|name| RobotId::new(*name).expect("id")).collect()
    }

    #[test]
    fn duplicate_ids_are_found() {
        assert_eq!(first_duplicate(&ids(&["r0", "r1", "r2"])), None);
        assert_eq!(first_duplicate(&ids(&["r0", "r1", "r0"])).map(RobotId::as_str), Some("r0"));
        assert_eq!(first_duplicate(&default_robot_ids(500)), None);
    }

    /// The fleet refuses before it opens or declares anything: a session-per-robot fleet
    /// whose endpoint does not exist still fails on the ids, at once.
    #[tokio::test]
    async fn a_fleet_with_a_duplicate_id_does_not_start() {
        let config = SimFleetConfig { robot_ids: ids(&["r0", "r0"]), ..SimFleetConfig::new(0) };
        let sessions = Sessions::PerRobot(SessionOptions::client("tcp/127.0.0.1:1"));
        let result = run(config, sessions, CancellationToken::new()).await;
        assert!(matches!(result, Err(SimFleetError::DuplicateId(ref id)) if id.as_str() == "r0"));
    }

    fn shelf_site() -> Arc<Site> {
        let shelf = |name: &str, y0_m: f64| site::Named {
            name: name.to_owned(),
            polygon: site::Polygon::rectangle(0.5, y0_m, 3.5, y0_m + 0.6).expect("shelf"),
        };
        let site = Site::build(
            "shelves".to_owned(),
            Some([4.0, 4.0]),
            None,
            vec![shelf("shelf-1", 0.8), shelf("shelf-2", 2.6)],
            Vec::new(),
            Vec::new(),
        )
        .expect("site");
        Arc::new(site)
    }

    #[test]
    fn robots_start_in_the_free_space_of_the_fleets_site() {
        // On the default site, the plain grid as before.
        let config = SimFleetConfig::new(9);
        let radius_m = config.robot.footprint_radius_m;
        let expected = crate::start_poses(9, VEX_FIELD_M, VEX_FIELD_M, radius_m).expect("fits");
        assert_eq!(config.start_poses().expect("fits"), expected);
        // On a site with shelves, clear of every shelf, whichever placement; and the world
        // takes every robot there.
        for placement in [Placement::Packed, Placement::Spread] {
            let config =
                SimFleetConfig { site: shelf_site(), placement, ..SimFleetConfig::new(12) };
            let starts = config.start_poses().expect("fits");
            assert_eq!(starts.len(), 12);
            let mut world = crate::World::new(config.world()).expect("world");
            let drive = robot::drive_config(&config.robot).expect("drive");
            for (idx, start) in starts.iter().enumerate() {
                assert_eq!(config.site.fits([start.x_m, start.y_m], radius_m), Ok(()));
                let body = SimRobot::new(drive, config.sim, *start).expect("body");
                world.add(config.robot_ids[idx].clone(), body, radius_m).expect("placed");
            }
        }
    }

    /// A fleet its site cannot hold is refused before anything opens, naming the site.
    #[tokio::test]
    async fn a_fleet_its_site_cannot_hold_does_not_start() {
        let config = SimFleetConfig { site: shelf_site(), ..SimFleetConfig::new(200) };
        let sessions = Sessions::PerRobot(SessionOptions::client("tcp/127.0.0.1:1"));
        let error = run(config, sessions, CancellationToken::new()).await.expect_err("too many");
        let message = error.to_string();
        assert!(
            matches!(error, SimFleetError::Start(PlacementError::Site { n: 200, .. })),
            "{error:?}"
        );
        assert!(message.contains("site `shelves`"), "{message}");
    }
}
