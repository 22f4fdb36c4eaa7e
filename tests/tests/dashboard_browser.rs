//! The dashboard in a real browser: headless Chromium under chromedriver, against a
//! coordinator and four simulated robots in this process (real zenoh, real HTTP, the page
//! served by the coordinator itself).
//!
//! Each test does what a person would, and checks the outcome where it matters: in the
//! fleet (REST API, the simulator's ground truth, the robots' own status), not only in the
//! page. The page must load and run without a single error in the browser console.
//!
//! - [`dashboard_controls_the_fleet`]: rows and connection state; a click on a robot's row
//!   and then on the field sends that robot a goal and it drives toward the clicked point;
//!   *Cancel goal* cancels it and the robot stops; *E-STOP* and *Release* latch and clear
//!   the fleet e-stop. It saves a screenshot of the running dashboard to
//!   `tests/artifacts/dashboard.png` and `dashboard/screenshot.png`.
//! - [`dashboard_reconnects_after_a_coordinator_restart`]: the page says `disconnected`
//!   when the coordinator goes away and reconnects by itself when it is back.
//!
//! Without Chromium the tests print one `SKIPPED` line and pass, except when `CI` is set
//! (see [`tests::browser::browser_available`]).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use proto::{GoalState, GoalStatus, Pose};
use serde_json::{Value, json};
use tests::browser::{Browser, LogEntry, Viewport, browser_available, save_png};
use tests::fleet::TestFleet;
use tests::{speed_m_per_s, wait_until};

/// The browser window: a laptop screen.
const VIEWPORT: Viewport = Viewport { width_px: 1440, height_px: 900 };
const N_ROBOTS: usize = 4;
const ROWS: &str = "#robot-table tbody tr[data-robot-id]";
/// Where the first click sends r0: near the lower-left corner, clear of every robot (they
/// start on a 0.5 m grid around the field's centre, r0 at (1.58, 1.58) m), and 1.7 m away,
/// so that the goal is still active when the test cancels it.
const FIRST_TARGET_M: (f64, f64) = (0.35, 0.35);
/// How much closer to the clicked point r0 must get, m.
const PROGRESS_M: f64 = 0.2;

#[tokio::test(flavor = "multi_thread")]
async fn dashboard_controls_the_fleet() -> anyhow::Result<()> {
    let Some(mut dashboard) = Dashboard::open("dashboard_controls_the_fleet").await? else {
        return Ok(());
    };
    let outcome = controls(&mut dashboard).await;
    dashboard.finish(outcome).await
}

#[tokio::test(flavor = "multi_thread")]
async fn dashboard_reconnects_after_a_coordinator_restart() -> anyhow::Result<()> {
    let Some(mut dashboard) =
        Dashboard::open("dashboard_reconnects_after_a_coordinator_restart").await?
    else {
        return Ok(());
    };
    let outcome = reconnects(&mut dashboard).await;
    dashboard.finish(outcome).await
}

async fn controls(dashboard: &mut Dashboard) -> anyhow::Result<()> {
    dashboard.load().await?;
    let Dashboard { fleet, browser, started } = dashboard;
    assert_eq!(browser.text("#estop-state").await?.as_deref(), Some("released"));
    assert_eq!(browser.text("#selected-robot").await?.as_deref(), Some("none"));
    assert_clean_log(browser.log().await?, "after the page loaded")?;
    step(started, "page loaded: connected, 4 rows online, e-stop released, console clean");

    // Select r0 from the table.
    browser.click(&row("r0")).await?;
    browser.wait_text("#selected-robot", "r0", Duration::from_secs(2)).await?;
    let selected = browser
        .script(
            "return [...document.querySelectorAll('#robot-table tr.selected')]
                 .map((tr) => tr.getAttribute('data-robot-id'));",
            Vec::new(),
        )
        .await?;
    assert_eq!(selected, json!(["r0"]), "exactly r0's row is highlighted");

    // Point at the target: the page's own cursor readout confirms the transform.
    let (x_m, y_m) = FIRST_TARGET_M;
    let aim = aim_at(browser, x_m, y_m).await?;
    browser.move_mouse("#map", aim.dx_px, aim.dy_px).await?;
    let readout = browser
        .wait_script(
            Duration::from_secs(2),
            "the map's cursor readout shows a position",
            "return document.getElementById('cursor-readout').textContent;",
        )
        .await?;
    let (readout_x_m, readout_y_m) = parse_readout(readout.as_str().unwrap_or_default())?;
    assert!(
        (readout_x_m - aim.x_m).abs() <= 0.011 && (readout_y_m - aim.y_m).abs() <= 0.011,
        "the page puts the pointer at ({readout_x_m}, {readout_y_m}) m, the test aimed at \
         ({:.3}, {:.3}) m",
        aim.x_m,
        aim.y_m
    );

    // Click: a goal for r0 at the clicked point, and r0 drives toward it.
    let start = fleet.truth("r0").expect("r0 has a truth");
    let start_distance_m = distance_m(&start, aim.x_m, aim.y_m);
    browser.click_at("#map", aim.dx_px, aim.dy_px).await?;
    let goal = wait_goal(fleet, "r0", Duration::from_secs(5), "a goal from the click", |goal| {
        !goal.state.is_terminal()
    })
    .await?;
    let pixel_m = 1.0 / aim.px_per_m;
    assert!(
        (goal.goal.x_m - aim.x_m).abs() <= 2.0 * pixel_m
            && (goal.goal.y_m - aim.y_m).abs() <= 2.0 * pixel_m,
        "goal at ({}, {}) m, clicked at ({:.3}, {:.3}) m (1 px = {:.4} m)",
        goal.goal.x_m,
        goal.goal.y_m,
        aim.x_m,
        aim.y_m,
        pixel_m
    );
    let goal_id = goal.goal_id;
    browser.wait_text(&cell("r0", "goal"), "active", Duration::from_secs(2)).await?;
    let moved = fleet
        .wait_truth("r0", Duration::from_secs(6), "r0 drives toward the clicked point", |pose| {
            distance_m(pose, aim.x_m, aim.y_m) <= start_distance_m - PROGRESS_M
        })
        .await?;
    step(started, &format!(
        "goal by click: r0 {start_distance_m:.2} → {:.2} m from the clicked point",
        distance_m(&moved, aim.x_m, aim.y_m)
    ));

    // Cancel from the page: the goal ends canceled and the robot stops.
    browser.click("#cancel-goal").await?;
    let canceled =
        wait_goal(fleet, "r0", Duration::from_secs(3), "the goal canceled", |goal| {
            goal.state.is_terminal()
        })
        .await?;
    assert_eq!((canceled.goal_id, canceled.state), (goal_id, GoalState::Canceled), "{canceled:?}");
    browser.wait_text(&cell("r0", "goal"), "canceled", Duration::from_secs(2)).await?;
    let stopped = fleet
        .wait_truth("r0", Duration::from_secs(3), "r0 stopped", |pose| {
            speed_m_per_s(pose) < 0.01
        })
        .await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let later = fleet.truth("r0").expect("r0 has a truth");
    let drift_m = distance_m(&later, stopped.x_m, stopped.y_m);
    assert!(drift_m < 0.01, "r0 still moves after the cancel: {drift_m:.3} m in 0.3 s");
    step(started, "cancel: goal canceled, r0 stopped");

    // The fleet e-stop, on and off.
    for (button, engaged, state_text, cell_text) in
        [("#estop", true, "engaged", "fleet"), ("#estop-release", false, "released", "off")]
    {
        browser.click(button).await?;
        browser.wait_text("#estop-state", state_text, Duration::from_secs(3)).await?;
        let reply = fleet.api.get("/api/fleet").await?;
        assert_eq!(reply.status, 200, "{}", reply.body);
        assert_eq!(reply.body["estop_engaged"], json!(engaged), "after {button}");
        let ids = fleet.robot_ids();
        wait_until(Duration::from_secs(3), format!("every robot reports fleet e-stop {engaged}"), || {
            ids.iter().all(|id| fleet.status(id).is_some_and(|status| status.estop.fleet == engaged))
        })
        .await?;
        for id in &ids {
            browser.wait_text(&cell(id, "estop"), cell_text, Duration::from_secs(3)).await?;
        }
        let banner = browser
            .script("return document.body.classList.contains('estop-engaged');", Vec::new())
            .await?;
        assert_eq!(banner, json!(engaged), "the e-stop banner after {button}");
    }
    step(started, "e-stop: engaged and released from the page, seen by every robot");

    // The picture for the README: every robot on its way, r0's goal from a click.
    let starts: Vec<(String, Pose)> = fleet
        .robot_ids()
        .into_iter()
        .map(|id| {
            let pose = fleet.truth(&id).expect("truth");
            (id, pose)
        })
        .collect();
    let aim = aim_at(browser, 0.7, 2.9).await?;
    browser.click_at("#map", aim.dx_px, aim.dy_px).await?;
    for (id, x_m, y_m, heading_rad) in [("r1", 3.1, 0.6, -0.8), ("r2", 2.0, 3.2, 1.6), ("r3", 3.2, 2.7, 3.0)] {
        fleet.api.post_goal(id, json!({"x_m": x_m, "y_m": y_m, "heading_rad": heading_rad})).await?;
    }
    for (id, start) in &starts {
        fleet
            .wait_truth(id, Duration::from_secs(6), "well on its way", |pose| {
                distance_m(pose, start.x_m, start.y_m) >= 0.45
            })
            .await?;
    }
    // Trails are redrawn every 100 ms: let the last stretch land on the canvas.
    tokio::time::sleep(Duration::from_millis(250)).await;
    let png = browser.screenshot().await?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let artifact = root.join("artifacts/dashboard.png");
    let committed = root.join("../dashboard/screenshot.png");
    save_png(&png, &[&artifact, &committed])?;
    step(started, &format!("screenshot: {} ({} kB)", artifact.display(), png.len() / 1024));

    assert_clean_log(browser.log().await?, "at the end")?;
    Ok(())
}

async fn reconnects(dashboard: &mut Dashboard) -> anyhow::Result<()> {
    dashboard.load().await?;
    let Dashboard { fleet, browser, started } = dashboard;
    assert_clean_log(browser.log().await?, "after the page loaded")?;
    step(started, "page loaded: connected, 4 rows online, console clean");

    // Coordinator gone: the page says so and keeps the last known state on screen.
    fleet.stop_coordinator().await?;
    let down_at = Instant::now();
    browser.wait_text("#connection", "disconnected", Duration::from_secs(6)).await?;
    let noticed_s = down_at.elapsed().as_secs_f64();
    assert_eq!(browser.count(ROWS).await?, N_ROBOTS, "the rows stay while disconnected");
    let banner = browser
        .script("return document.body.classList.contains('ws-down');", Vec::new())
        .await?;
    assert_eq!(banner, json!(true), "the connection-lost banner is shown");
    // Down for a few of the page's reconnect attempts (250 ms, doubling).
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let state = browser.text("#connection").await?;
    assert_ne!(state.as_deref(), Some("connected"), "no coordinator, yet the page says connected");
    step(started, &format!("coordinator stopped: page disconnected after {noticed_s:.2} s"));

    // Back on the same address: the page reconnects by itself, with a fresh snapshot.
    fleet.restart_coordinator().await?;
    let up_at = Instant::now();
    browser.wait_text("#connection", "connected", Duration::from_secs(10)).await?;
    let reconnect_s = up_at.elapsed().as_secs_f64();
    wait_rows_online(browser).await?;
    // The page drives the new coordinator: an e-stop round trip from its buttons.
    browser.click("#estop").await?;
    wait_until_estop(fleet, true).await?;
    browser.wait_text("#estop-state", "engaged", Duration::from_secs(3)).await?;
    browser.click("#estop-release").await?;
    wait_until_estop(fleet, false).await?;
    browser.wait_text("#estop-state", "released", Duration::from_secs(3)).await?;
    step(started, &format!(
        "coordinator restarted: page connected after {reconnect_s:.2} s, 4 rows online, \
         e-stop round trip through the new coordinator"
    ));

    // While the coordinator was down, each reconnect attempt made Chrome log
    // "WebSocket connection to 'ws://…/api/ws' failed" as SEVERE: a page cannot silence
    // that (the socket's error event carries no details and Chrome logs regardless). Those
    // entries, for this exact URL and only after the outage began, are expected; anything
    // else fails the test.
    let failed_socket = format!("WebSocket connection to 'ws://{}/api/ws' failed", fleet.http_addr);
    let entries = browser.log().await?;
    let expected = entries.iter().filter(|entry| entry.is_severe() && entry.message.contains(&failed_socket)).count();
    let others: Vec<LogEntry> =
        entries.into_iter().filter(|entry| !entry.message.contains(&failed_socket)).collect();
    assert_clean_log(others, "after the reconnect")?;
    println!("  ({expected} expected WebSocket-failed entries during the outage)");
    Ok(())
}

/// The fleet, the browser, and a clock for the step log.
struct Dashboard {
    fleet: TestFleet,
    browser: Browser,
    started: Instant,
}

impl Dashboard {
    /// Starts the fleet and the browser; `None` when the browser is missing (skip).
    async fn open(test_name: &str) -> anyhow::Result<Option<Dashboard>> {
        if !browser_available(test_name)? {
            return Ok(None);
        }
        let started = Instant::now();
        let fleet = TestFleet::start(N_ROBOTS).await?;
        let browser = match Browser::launch(VIEWPORT).await {
            Ok(browser) => browser,
            Err(error) => {
                return Err(match fleet.stop().await {
                    Ok(()) => error,
                    Err(stop_error) => error.context(format!("then stopping the fleet failed: {stop_error:#}")),
                });
            }
        };
        step(&started, &format!("fleet of {N_ROBOTS} and Chromium started"));
        Ok(Some(Dashboard { fleet, browser, started }))
    }

    /// Opens the page and waits until it is connected and shows every robot online.
    async fn load(&self) -> anyhow::Result<()> {
        let url = format!("http://{}/", self.fleet.http_addr);
        self.browser.goto(&url).await?;
        self.browser.wait_text("#connection", "connected", Duration::from_secs(10)).await?;
        wait_rows_online(&self.browser).await?;
        let ids = self
            .browser
            .script(
                "return [...document.querySelectorAll(arguments[0])]
                     .map((tr) => tr.getAttribute('data-robot-id'));",
                vec![json!(ROWS)],
            )
            .await?;
        assert_eq!(ids, json!(["r0", "r1", "r2", "r3"]), "one row per robot, in order");
        assert_eq!(self.browser.count("[data-robot-id]").await?, N_ROBOTS, "no other element has data-robot-id");
        Ok(())
    }

    /// Closes the browser and stops the fleet whatever happened; on a failure, first saves
    /// a screenshot and prints the browser log for the diagnosis. The first error wins.
    async fn finish(self, outcome: anyhow::Result<()>) -> anyhow::Result<()> {
        if outcome.is_err() {
            let artifacts = Path::new(env!("CARGO_MANIFEST_DIR")).join("artifacts");
            let shot = failure_screenshot_path(&artifacts);
            match self.browser.screenshot().await.and_then(|png| save_png(&png, &[&shot])) {
                Ok(()) => println!("failure screenshot: {}", shot.display()),
                Err(error) => println!("no failure screenshot: {error:#}"),
            }
            if let Ok(entries) = self.browser.log().await {
                for entry in entries {
                    println!("browser log: {entry}");
                }
            }
        }
        let closed = self.browser.close().await;
        let stopped = self.fleet.stop().await;
        outcome.and(closed).and(stopped)
    }
}

/// Prints a step with the time since the test started.
fn step(started: &Instant, what: &str) {
    println!("[{:6.2} s] {what}", started.elapsed().as_secs_f64());
}

fn failure_screenshot_path(artifacts: &Path) -> PathBuf {
    let thread = std::thread::current();
    let name = thread.name().unwrap_or("dashboard").replace("::", "-");
    artifacts.join(format!("{name}-failure.png"))
}

/// Where to put the mouse for a floor point: offset from `#map`'s centre, whole pixels.
#[derive(Debug, Clone, Copy)]
struct Aim {
    dx_px: f64,
    dy_px: f64,
    /// The floor point under that pixel (the target moved by the rounding), m.
    x_m: f64,
    y_m: f64,
    px_per_m: f64,
}

/// Reads the map's floor → canvas transform from the page (`window.fleetDashboard.map`).
async fn aim_at(browser: &Browser, x_m: f64, y_m: f64) -> anyhow::Result<Aim> {
    let view = browser
        .script(
            "const [x_m, y_m] = arguments;
             const map = window.fleetDashboard.map;
             const rect = map.canvas.getBoundingClientRect();
             const [sx, sy] = map.toScreen(x_m, y_m);
             return { dx: sx - rect.width / 2, dy: sy - rect.height / 2, scale: map.scale,
                      width: rect.width, height: rect.height };",
            vec![json!(x_m), json!(y_m)],
        )
        .await?;
    let number = |key: &str| {
        view[key].as_f64().ok_or_else(|| anyhow::anyhow!("no {key} in the map's view: {view}"))
    };
    let (dx, dy, px_per_m) = (number("dx")?, number("dy")?, number("scale")?);
    anyhow::ensure!(
        dx.abs() < number("width")? / 2.0 && dy.abs() < number("height")? / 2.0,
        "({x_m}, {y_m}) m is off the map: {view}"
    );
    let (dx_px, dy_px) = (dx.round(), dy.round());
    Ok(Aim {
        dx_px,
        dy_px,
        x_m: x_m + (dx_px - dx) / px_per_m,
        y_m: y_m - (dy_px - dy) / px_per_m,
        px_per_m,
    })
}

/// `x 0.80  y 0.80 m` → (0.80, 0.80).
fn parse_readout(text: &str) -> anyhow::Result<(f64, f64)> {
    let words: Vec<&str> = text.split_whitespace().collect();
    match words.as_slice() {
        ["x", x, "y", y, "m"] => Ok((x.parse()?, y.parse()?)),
        _ => anyhow::bail!("unexpected cursor readout {text:?}"),
    }
}

async fn wait_rows_online(browser: &Browser) -> anyhow::Result<()> {
    browser
        .wait_script(
            Duration::from_secs(5),
            "4 robot rows, all online",
            "const rows = document.querySelectorAll('#robot-table tbody tr[data-robot-id]');
             return rows.length === 4
                 && [...rows].every((tr) => tr.querySelector('.c-state').textContent === 'online');",
        )
        .await
        .map(drop)
}

async fn wait_until_estop(fleet: &TestFleet, engaged: bool) -> anyhow::Result<()> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    loop {
        let reply = fleet.api.get("/api/fleet").await?;
        if reply.status == 200 && reply.body["estop_engaged"] == Value::Bool(engaged) {
            return Ok(());
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!("GET /api/fleet never showed estop_engaged {engaged}: {}", reply.body);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Polls `GET /api/robots/{id}/goal` until `condition` holds (a 404 counts as "not yet").
async fn wait_goal(
    fleet: &TestFleet,
    id: &str,
    timeout: Duration,
    what: &str,
    condition: impl Fn(&GoalStatus) -> bool,
) -> anyhow::Result<GoalStatus> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let seen = fleet.api.goal(id).await;
        if let Ok(goal) = &seen
            && condition(goal)
        {
            return Ok(goal.clone());
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!(
                "timed out after {:.2} s waiting for {id}: {what}; last {seen:?}",
                timeout.as_secs_f64()
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Fails listing every `SEVERE` entry of `entries`.
fn assert_clean_log(entries: Vec<LogEntry>, when: &str) -> anyhow::Result<()> {
    let severe: Vec<String> =
        entries.iter().filter(|entry| entry.is_severe()).map(ToString::to_string).collect();
    anyhow::ensure!(severe.is_empty(), "browser console errors {when}:\n{}", severe.join("\n"));
    Ok(())
}

fn row(id: &str) -> String {
    format!("#robot-table tbody tr[data-robot-id=\"{id}\"]")
}

fn cell(id: &str, column: &str) -> String {
    format!("{} td.c-{column}", row(id))
}

fn distance_m(pose: &Pose, x_m: f64, y_m: f64) -> f64 {
    (pose.x_m - x_m).hypot(pose.y_m - y_m)
}
