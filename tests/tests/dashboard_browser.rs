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
//!   `tests/artifacts/dashboard.png` (and, with `FLEET_UPDATE_SCREENSHOT=1`, the committed
//!   `tests/screenshots/dashboard.png` that README shows).
//! - [`dashboard_reconnects_after_a_coordinator_restart`]: the page says `disconnected`
//!   when the coordinator goes away and reconnects by itself when it is back.
//!
//! Without Chromium the tests print one `SKIPPED` line and pass, except when `CI` is set
//! (see [`tests::browser::browser_available`]).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{GoalState, GoalStatus, Pose};
use serde_json::{Value, json};
use tests::browser::{Browser, LogEntry, Viewport, browser_available, save_png};
use tests::fleet::TestFleet;
use tests::{motors_off, speed_m_per_s, wait_until};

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
    check_eq("#estop-state", browser.text("#estop-state").await?, Some("released".into()))?;
    check_eq("#selected-robot", browser.text("#selected-robot").await?, Some("none".into()))?;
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
    check_eq("the highlighted rows", selected, json!(["r0"]))?;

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
    anyhow::ensure!(
        (readout_x_m - aim.x_m).abs() <= 0.011 && (readout_y_m - aim.y_m).abs() <= 0.011,
        "the page puts the pointer at ({readout_x_m}, {readout_y_m}) m, the test aimed at \
         ({:.3}, {:.3}) m",
        aim.x_m,
        aim.y_m
    );

    // Click: a goal for r0 at the clicked point, and r0 drives toward it.
    let start = fleet.truth("r0").context("r0 has no truth")?;
    let start_distance_m = distance_m(&start, aim.x_m, aim.y_m);
    browser.click_at("#map", aim.dx_px, aim.dy_px).await?;
    let goal = wait_goal(fleet, "r0", Duration::from_secs(5), "a goal from the click", |goal| {
        !goal.state.is_terminal()
    })
    .await?;
    let pixel_m = 1.0 / aim.px_per_m;
    anyhow::ensure!(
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
    step(
        started,
        &format!(
            "goal by click: r0 {start_distance_m:.2} → {:.2} m from the clicked point",
            distance_m(&moved, aim.x_m, aim.y_m)
        ),
    );

    // Cancel from the page: the goal ends canceled and the robot stops.
    browser.click("#cancel-goal").await?;
    let canceled = wait_goal(fleet, "r0", Duration::from_secs(3), "the goal canceled", |goal| {
        goal.state.is_terminal()
    })
    .await?;
    check_eq(
        "r0's goal after the cancel",
        (canceled.goal_id, canceled.state),
        (goal_id, GoalState::Canceled),
    )?;
    browser
        .wait_text_where(
            &cell("r0", "goal"),
            Duration::from_secs(2),
            "starts with canceled",
            |text| text.starts_with("canceled"),
        )
        .await?;
    let stopped = fleet
        .wait_truth("r0", Duration::from_secs(3), "r0 stopped", |pose| speed_m_per_s(pose) < 0.01)
        .await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let later = fleet.truth("r0").context("r0 has no truth")?;
    let drift_m = distance_m(&later, stopped.x_m, stopped.y_m);
    anyhow::ensure!(drift_m < 0.01, "r0 still moves after the cancel: {drift_m:.3} m in 0.3 s");
    step(started, "cancel: goal canceled, r0 stopped");

    // The fleet e-stop, on and off.
    for (button, engaged, state_text, cell_text) in
        [("#estop", true, "engaged", "fleet"), ("#estop-release", false, "released", "off")]
    {
        browser.click(button).await?;
        browser.wait_text("#estop-state", state_text, Duration::from_secs(3)).await?;
        let reply = fleet.api.get("/api/fleet").await?;
        check_eq(
            &format!("GET /api/fleet after {button}"),
            (reply.status, &reply.body["estop_engaged"]),
            (200, &json!(engaged)),
        )?;
        let ids = fleet.robot_ids();
        wait_until(
            Duration::from_secs(3),
            format!("every robot reports fleet e-stop {engaged} (and motors off if engaged)"),
            || {
                ids.iter().all(|id| {
                    fleet.status(id).is_some_and(|status| {
                        status.estop.fleet == engaged && (!engaged || motors_off(&status))
                    })
                })
            },
        )
        .await?;
        for id in &ids {
            browser.wait_text(&cell(id, "estop"), cell_text, Duration::from_secs(3)).await?;
        }
        let banner = browser
            .script("return document.body.classList.contains('estop-engaged');", Vec::new())
            .await?;
        check_eq(&format!("the e-stop banner after {button}"), banner, json!(engaged))?;
    }
    step(started, "e-stop: engaged and released from the page, seen by every robot");

    // The picture for the README: every robot on its way, r0's goal from a click.
    let starts: Vec<(String, Pose)> = fleet
        .robot_ids()
        .into_iter()
        .map(|id| {
            let pose = fleet.truth(&id).with_context(|| format!("{id} has no truth"))?;
            Ok((id, pose))
        })
        .collect::<anyhow::Result<_>>()?;
    let aim = aim_at(browser, 0.7, 2.9).await?;
    browser.click_at("#map", aim.dx_px, aim.dy_px).await?;
    for (id, x_m, y_m, heading_rad) in
        [("r1", 3.1, 0.6, -0.8), ("r2", 2.0, 3.2, 1.6), ("r3", 3.2, 2.7, 3.0)]
    {
        fleet
            .api
            .post_goal(id, json!({"x_m": x_m, "y_m": y_m, "heading_rad": heading_rad}))
            .await?;
    }
    for (id, start) in &starts {
        fleet
            .wait_truth(id, Duration::from_secs(6), "well on its way", |pose| {
                distance_m(pose, start.x_m, start.y_m) >= 0.45
            })
            .await?;
    }
    // Only the toast of this goal in the picture (the cancel's expires 3 s after it came).
    browser
        .wait_script(
            Duration::from_secs(4),
            "the earlier toasts are gone",
            "return [...document.querySelectorAll('#messages .toast')]
                 .every((toast) => toast.dataset.text.startsWith('Goal sent to r0'));",
        )
        .await?;
    // Trails are redrawn every 100 ms: let the last stretch land on the canvas.
    tokio::time::sleep(Duration::from_millis(250)).await;
    let png = browser.screenshot().await?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let artifact = root.join("artifacts/dashboard.png");
    // The copy README shows is refreshed on request only (it is committed).
    let mut targets = vec![artifact.clone()];
    if std::env::var_os("FLEET_UPDATE_SCREENSHOT").is_some() {
        targets.push(root.join("screenshots/dashboard.png"));
    }
    let targets: Vec<&Path> = targets.iter().map(PathBuf::as_path).collect();
    save_png(&png, &targets)?;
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
    check_eq("rows while disconnected", browser.count(ROWS).await?, N_ROBOTS)?;
    let banner =
        browser.script("return document.body.classList.contains('ws-down');", Vec::new()).await?;
    check_eq("the connection-lost banner", banner, json!(true))?;
    // Down for a few of the page's reconnect attempts (250 ms, doubling).
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let state = browser.text("#connection").await?;
    anyhow::ensure!(
        state.as_deref() != Some("connected"),
        "no coordinator, yet the page says connected"
    );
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
    step(
        started,
        &format!(
            "coordinator restarted: page connected after {reconnect_s:.2} s, 4 rows online, \
         e-stop round trip through the new coordinator"
        ),
    );

    // While the coordinator was down, each reconnect attempt made Chrome log
    // "WebSocket connection to 'ws://…/api/ws' failed: … ERR_CONNECTION_REFUSED" as SEVERE.
    // A page cannot prevent that (Chrome logs it whatever the page's handlers do), and
    // retrying is the behaviour under test. The log was clean up to the outage (checked
    // above), so exactly those entries, for this URL, are expected; anything else fails.
    let failed_socket = format!("WebSocket connection to 'ws://{}/api/ws' failed", fleet.http_addr);
    let (expected, others): (Vec<LogEntry>, Vec<LogEntry>) =
        browser.log().await?.into_iter().partition(|entry| entry.message.contains(&failed_socket));
    assert_clean_log(others, "after the reconnect")?;
    if let Some(first) = expected.first() {
        println!("  {} expected entries while down, e.g. {first}", expected.len());
    }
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
                    Err(stop_error) => {
                        error.context(format!("then stopping the fleet failed: {stop_error:#}"))
                    }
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
        check_eq("the rows' robot ids", ids, json!(["r0", "r1", "r2", "r3"]))?;
        check_eq(
            "elements with data-robot-id",
            self.browser.count("[data-robot-id]").await?,
            N_ROBOTS,
        )?;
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
    let script = format!(
        "const rows = document.querySelectorAll('{ROWS}');
         return rows.length === {N_ROBOTS}
             && [...rows].every((tr) => tr.querySelector('.c-state').textContent === 'online');"
    );
    let what = format!("{N_ROBOTS} robot rows, all online");
    browser.wait_script(Duration::from_secs(5), &what, &script).await.map(drop)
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

/// Fails unless `seen == expected`; the error names `what` and shows both.
fn check_eq<T: PartialEq + std::fmt::Debug>(
    what: &str,
    seen: T,
    expected: T,
) -> anyhow::Result<()> {
    anyhow::ensure!(seen == expected, "{what}: {seen:?}, expected {expected:?}");
    Ok(())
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
