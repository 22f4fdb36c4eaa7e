//! `fleet record`, `fleet play`, `fleet replay --mcap`, and the recorder inside
//! `fleet coordinator --record FILE`: thin shells over the `recorder` library.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use coordinator::{ApiObserver, CoordinatorConfig};
use proto::{FleetEvent, RobotId};
use recorder::play::PlayConfig;
use recorder::record::{DEFAULT_KEYS, RecordConfig, RecordReport};
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;
use transport::SessionOptions;
use zenoh::Session;

use crate::net::{DEFAULT_ROUTER_ENDPOINT, SessionArgs, shutdown_on_signal};

/// API exchanges queued for the coordinator's recorder.
const API_QUEUE_CAPACITY: usize = 1024;

/// `fleet record`.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// The MCAP file to write (created, or truncated).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Stop after this many seconds; by default at Ctrl-C or SIGTERM (the file is finished
    /// either way).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    duration_s: Option<f64>,
    /// Zenoh key expression to record (repeatable).
    #[arg(long = "keys", value_name = "EXPR", default_value = DEFAULT_KEYS)]
    keys: Vec<String>,
    /// Close a chunk (and hand it to the OS) this often, s: what a killed recorder can lose.
    #[arg(long, value_name = "S", default_value_t = 1.0, allow_negative_numbers = true)]
    flush_interval_s: f64,
    /// The site drawn in the recording's Foxglove scene (`/foxglove/site`, a
    /// `foxglove.SceneUpdate`: its wall, obstacles and zones) and grid (`/foxglove/map`, a
    /// `foxglove.Grid`).
    #[command(flatten)]
    site: crate::site_args::SiteArgs,
    #[command(flatten)]
    session: SessionArgs,
}

/// `fleet play`.
#[derive(Debug, clap::Args)]
pub struct PlayArgs {
    /// The MCAP recording.
    #[arg(value_name = "FILE")]
    file: PathBuf,
    /// Playback speed: 1 is the recorded pace, 2 twice as fast.
    #[arg(long, default_value_t = 1.0, allow_negative_numbers = true)]
    speed: f64,
    /// Start again at the end, until Ctrl-C.
    #[arg(long = "loop")]
    looped: bool,
    /// Play robot `r0` as `PREFIXr0`, e.g. beside the live fleet (a live robot's id is never
    /// played).
    #[arg(long, value_name = "PREFIX")]
    id_prefix: Option<String>,
    #[command(flatten)]
    session: SessionArgs,
}

fn seconds(what: &str, value: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(value)
        .ok()
        .filter(|duration| !duration.is_zero())
        .with_context(|| format!("{what} must be a positive number of seconds, got {value}"))
}

fn default_client() -> SessionOptions {
    SessionOptions::client(DEFAULT_ROUTER_ENDPOINT)
}

async fn close(session: Session) -> anyhow::Result<()> {
    session.close().await.map_err(|error| anyhow::anyhow!("closing zenoh session: {error}"))
}

/// A recording that lost messages is an error for `fleet record` (the file holds what it
/// says, but not everything).
fn check_report(path: &Path, report: &RecordReport) -> anyhow::Result<()> {
    let file = report.file;
    if file.write_errors > 0 {
        anyhow::bail!(
            "{}: recording incomplete: {} write error(s), {} message(s) lost after them",
            path.display(),
            file.write_errors,
            file.lost
        );
    }
    Ok(())
}

pub async fn run_record(args: RecordArgs) -> anyhow::Result<()> {
    let config = RecordConfig {
        keys: args.keys,
        duration: args.duration_s.map(|s| seconds("--duration-s", s)).transpose()?,
        flush_interval: seconds("--flush-interval-s", args.flush_interval_s)?,
        site: args.site.load()?,
        ..RecordConfig::new(&args.out)
    };
    let options = args.session.options(default_client())?;
    // A recorder only reads: an observer's or the coordinator's credentials.
    args.session
        .check_credentials(&options, &[secure::Role::Observer, secure::Role::Coordinator])?;
    // A file that cannot be written is said now, not after waiting for the router.
    std::fs::File::create(&args.out)
        .with_context(|| format!("cannot record into {}", args.out.display()))?;
    let shutdown = shutdown_on_signal();
    let Some(session) = args.session.open(&options, &shutdown).await? else { return Ok(()) };
    let result = recorder::record::run(config, session.clone(), shutdown).await;
    close(session).await?;
    let report = result?;
    check_report(&args.out, &report)
}

pub async fn run_play(args: PlayArgs) -> anyhow::Result<()> {
    let config = PlayConfig {
        speed: args.speed,
        looped: args.looped,
        id_prefix: args.id_prefix,
        ..PlayConfig::new(&args.file)
    };
    let options = args.session.options(default_client())?;
    // Bad arguments, or a file that is not a recording, are said now, not after waiting for
    // the router.
    config.validate()?;
    recorder::file::open_mcap(&args.file)?;
    let shutdown = shutdown_on_signal();
    let Some(session) = args.session.open(&options, &shutdown).await? else { return Ok(()) };
    let result = recorder::play::run(config, session.clone(), shutdown).await;
    close(session).await?;
    let report = match result {
        Err(recorder::play::PlayError::AllLive { ids }) => anyhow::bail!(
            "every robot of {} is live on the network ({}): nothing to play; play them beside \
             the live fleet under other ids with --id-prefix",
            args.file.display(),
            ids.iter().map(RobotId::as_str).collect::<Vec<_>>().join(", ")
        ),
        result => result?,
    };
    if let Some(reason) = &report.damaged {
        tracing::warn!(%reason, "the recording is cut short; played up to its last complete chunk");
    }
    if !report.refused_live.is_empty() {
        anyhow::bail!(
            "not played because live robots hold their ids: {} (use --id-prefix)",
            report.refused_live.iter().map(RobotId::as_str).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(())
}

/// `fleet coordinator --record FILE`: the coordinator with the recorder on its own session,
/// fed also with the API's write exchanges and the coordinator's goal events.
pub async fn run_recorded_coordinator(
    config: CoordinatorConfig,
    out: PathBuf,
    session: Session,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    // Refuse to start without a file to record into, rather than run unrecorded.
    std::fs::File::create(&out).with_context(|| format!("creating {}", out.display()))?;
    let (observer, api) = ApiObserver::channel(API_QUEUE_CAPACITY);
    // The coordinator's site, as the recording's.
    let site = Arc::clone(&config.site);
    let config = CoordinatorConfig { api_observer: Some(observer.clone()), ..config };
    let running = coordinator::start(config, session.clone(), shutdown.clone()).await?;
    let record = RecordConfig {
        site,
        api: Some(api),
        events: Some(recorded_events(&running.fleet)),
        ..RecordConfig::new(&out)
    };
    let recording = tokio::spawn(recorder::record::run(record, session, shutdown));
    running.wait().await;
    match recording.await {
        Ok(Ok(report)) => {
            tracing::info!(path = %out.display(), ?report, api_dropped = observer.dropped(), "recorded");
        }
        Ok(Err(error)) => tracing::error!(%error, "the coordinator's recorder failed"),
        Err(error) => tracing::error!(%error, "the coordinator's recorder task failed"),
    }
    Ok(())
}

/// The coordinator's events the recorder keeps, as JSON: not the copies of zenoh samples
/// (poses, statuses, presence) nor snapshots. A task forwards them while both ends live.
fn recorded_events(fleet: &coordinator::event_loop::FleetHandle) -> broadcast::Receiver<Arc<str>> {
    let (sender, receiver) = broadcast::channel(coordinator::event_loop::BROADCAST_CAPACITY);
    let mut frames = fleet.subscribe();
    let metrics = fleet.metrics.clone();
    tokio::spawn(async move {
        loop {
            let frame = match frames.recv().await {
                Ok(frame) => frame,
                Err(broadcast::error::RecvError::Lagged(missed)) => {
                    tracing::warn!(missed, "the recorder's event forwarder fell behind");
                    continue;
                }
                Err(broadcast::error::RecvError::Closed) => return,
            };
            let copy = matches!(
                frame.event(),
                FleetEvent::Poses { .. }
                    | FleetEvent::Status { .. }
                    | FleetEvent::Snapshot { .. }
                    | FleetEvent::RobotState { .. }
            );
            if copy {
                continue;
            }
            if let Some(json) = frame.json(&metrics)
                && sender.send(json).is_err()
            {
                return; // the recorder is gone
            }
        }
    });
    receiver
}

/// `fleet replay --mcap FILE --robot ID`: re-runs the robot's odometry from its recorded ticks
/// with the recorded configuration, or `base` (a `--config` file), and the flags' overrides.
/// Prints `seq,x_m,y_m,heading_rad,slip_residual_m,live_x_m,live_y_m,live_heading_rad` to
/// stdout, a summary to stderr; with `ticks_out`, also writes the ticks as a `d0,d1,d2,d3` CSV
/// for `fleet calibrate`.
pub fn run_mcap_replay(
    path: &Path,
    robot: &str,
    integrator: drive::Integrator,
    config: impl FnOnce(Option<proto::RobotConfig>) -> anyhow::Result<proto::RobotConfig>,
    ticks_out: Option<&Path>,
) -> anyhow::Result<()> {
    let id = RobotId::new(robot).context("--robot")?;
    // Its errors name the file.
    let run = recorder::replay::load_run(path, &id)?;
    let config = config(run.config.clone())?;
    let replay = recorder::replay::replay(&run, &config, integrator)
        .with_context(|| format!("replaying {id} from {}", path.display()))?;
    if let Some(ticks_out) = ticks_out {
        write_ticks_csv(ticks_out, &run)
            .with_context(|| format!("writing {}", ticks_out.display()))?;
    }
    let mut stdout = std::io::BufWriter::new(std::io::stdout().lock());
    let written = write_replay_csv(&mut stdout, &replay).and_then(|()| stdout.flush());
    match written {
        Err(error) if error.kind() != std::io::ErrorKind::BrokenPipe => return Err(error.into()),
        _ => {}
    }
    let mut summary = format!(
        "{id}: {} loops replayed from the recorded pose of loop {} ({} gap(s) restarted); vs the \
         live odometry over {} loops: max position {:.3e} m, heading {:.3e} rad, velocity {:.3e}",
        replay.steps.len(),
        replay.anchor_seq,
        replay.gaps,
        replay.compared,
        replay.max_position_diff_m,
        replay.max_heading_diff_rad,
        replay.max_velocity_diff,
    );
    if let Some((position_m, heading_rad)) = replay.final_truth_error() {
        summary.push_str(&format!(
            "; vs ground truth at the end: {position_m:.4} m, {heading_rad:+.4} rad"
        ));
    }
    if let Some(reason) = &run.damaged {
        summary.push_str(&format!("; the file is cut short ({reason})"));
    }
    let _ = writeln!(std::io::stderr(), "{summary}");
    Ok(())
}

fn write_replay_csv(
    out: &mut impl Write,
    replay: &recorder::replay::Replay,
) -> std::io::Result<()> {
    writeln!(out, "seq,x_m,y_m,heading_rad,slip_residual_m,live_x_m,live_y_m,live_heading_rad")?;
    for step in &replay.steps {
        let pose = step.step.pose;
        write!(
            out,
            "{},{},{},{},{}",
            step.seq, pose.x_m, pose.y_m, pose.heading_rad, step.step.slip_residual_m
        )?;
        match &step.live {
            Some(live) => writeln!(out, ",{},{},{}", live.x_m, live.y_m, live.heading_rad)?,
            None => writeln!(out, ",,,")?,
        }
    }
    Ok(())
}

fn write_ticks_csv(path: &Path, run: &recorder::replay::RecordedRun) -> std::io::Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(out, "d0,d1,d2,d3")?;
    for ticks in run.ticks.values() {
        writeln!(out, "{},{},{},{}", ticks.d0, ticks.d1, ticks.d2, ticks.d3)?;
    }
    out.flush()
}
