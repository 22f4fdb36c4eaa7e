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
//! - [`dashboard_shows_footprints_contacts_and_avoidance`] (issue 11), with one robot larger
//!   than the others: every robot is drawn as its footprint to scale, at two zoom levels
//!   (measured in the map canvas's pixels against the coordinator's `footprint_radius_m`);
//!   keyboard teleop straight at a parked robot is held back by collision avoidance and the
//!   page says so on the map (an orange ring, measured in pixels), in the table, in the side
//!   panel and beside the teleop keys, then clears; a robot pushed into another by a
//!   `cmd_vel` published straight over zenoh (bypassing the coordinator) makes a contact
//!   that flashes on the map (pixels of the flash colour around the contact, gone again
//!   after the flash) and is counted in the table as the coordinator counts it; goals the
//!   coordinator refuses (the footprint across the wall: 409 `target_in_wall`; a target on another goal's
//!   target: 409) show its message in a toast; a crashed robot removed with
//!   `DELETE /api/robots/{id}` leaves the store, the table and the map.
//! - [`dashboard_runs_missions_and_sets_poses`] (issue 14): two shift-clicks on the field
//!   start a mission for the selected robot and append a waypoint (the coordinator's mission
//!   has both, update id 1, and no goal came from them); the map draws the numbered path
//!   (the canvas's `data-mission-*` and the waypoint discs' pixels); *Pause* pauses it and
//!   the robot's ground truth holds still (< 1 cm over 1 s), *Resume* resumes it, the
//!   missions panel lists it with its robot, state and `waypoint k of 2 · round 1`; the
//!   set-pose form is refused while the mission drives (the 409's message in a toast);
//!   *Cancel mission* cancels it (`canceled` in the fleet, the panel and the map); then the
//!   form sets the pose: `GET /api/robots/r0` reports it within 1 mm while the ground truth
//!   stays.
//!
//! - [`dashboard_fits_a_laptop_screen_with_60_robots`]: 60 robots (on the smallest field
//!   their start grid fits) in a 1400 × 900 window. The map's legend and scale bar do not
//!   overlap (their elements' boxes), and the scale bar is to scale; the robot table fits
//!   its panel with no sideways scroll and no header or cell clipped (`scrollWidth` against
//!   `clientWidth`, with an offline robot and a canceled goal among the rows) and every
//!   header has a tooltip. The robot labels the map drew (its `labelLayout()`: the boxes
//!   of the label bitmaps, as drawn) never overlap one another, the legend (its element),
//!   the scale bar or the axis origin marks, and the selected robot's always are drawn: at
//!   the fitted view (every robot's id drawn), zoomed out until they cannot all fit (some
//!   are left out), and with the selected robot's pose reset to near (0, 0), on the origin.
//!   It saves screenshots to `tests/artifacts/dashboard-60-robots*.png`.
//!
//! - [`dashboard_draws_the_site_routes_and_obstacle_contacts`] (issue 26): a fleet on the
//!   warehouse site. The page takes the site from `GET /api/site` and fits its 30 × 20 m; a
//!   screenshot (decoded in the page, so both map canvases count, as composited) has every
//!   obstacle's colour at its centre, the floor's in the aisles, a keepout zone's red and a
//!   speed zone's amber where the site says, and the legend lists the three; the cursor over
//!   a shelf names it. A goal behind two shelves, clicked on the map, is drawn along the
//!   coordinator's planned route: goal-coloured pixels on every leg of the route the page
//!   holds (the coordinator's, ending at the target), none on the straight line through the
//!   shelf. A robot pushed into a shelf straight over zenoh flashes at the contact, and its
//!   row's tooltip and the side panel name the shelf. It saves screenshots to
//!   `tests/artifacts/dashboard-warehouse*.png`.
//!
//! Without Chromium the tests print one `SKIPPED` line and pass, except when `CI` is set
//! (see [`tests::browser::browser_available`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use drive::Pose2;
use proto::{GoalState, GoalStatus, Pose, RobotConfig, RobotId};
use serde_json::{Value, json};
use tests::browser::{Browser, LogEntry, Viewport, browser_available, save_png};
use tests::fleet::{FleetOptions, TestFleet};
use tests::{GOAL_PERIOD, GoalStream, floor_goal, motors_off, speed_m_per_s, wait_until};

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

/// The larger robot of the footprint test, and its footprint radius, m (the others have
/// the default robot's, 0.23 m).
const LARGE_ROBOT: &str = "r3";
const LARGE_FOOTPRINT_M: f64 = 0.30;

#[tokio::test(flavor = "multi_thread")]
async fn dashboard_controls_the_fleet() -> anyhow::Result<()> {
    let Some(mut dashboard) =
        Dashboard::open("dashboard_controls_the_fleet", FleetOptions::default()).await?
    else {
        return Ok(());
    };
    let outcome = controls(&mut dashboard).await;
    dashboard.finish(outcome).await
}

#[tokio::test(flavor = "multi_thread")]
async fn dashboard_reconnects_after_a_coordinator_restart() -> anyhow::Result<()> {
    let Some(mut dashboard) = Dashboard::open(
        "dashboard_reconnects_after_a_coordinator_restart",
        FleetOptions::default(),
    )
    .await?
    else {
        return Ok(());
    };
    let outcome = reconnects(&mut dashboard).await;
    dashboard.finish(outcome).await
}

#[tokio::test(flavor = "multi_thread")]
async fn dashboard_shows_footprints_contacts_and_avoidance() -> anyhow::Result<()> {
    let large = RobotConfig { footprint_radius_m: LARGE_FOOTPRINT_M, ..RobotConfig::default() };
    let options = FleetOptions {
        robots: BTreeMap::from([(LARGE_ROBOT.to_owned(), large)]),
        ..FleetOptions::default()
    };
    let Some(mut dashboard) =
        Dashboard::open("dashboard_shows_footprints_contacts_and_avoidance", options).await?
    else {
        return Ok(());
    };
    let outcome = coordination(&mut dashboard).await;
    dashboard.finish(outcome).await
}

#[tokio::test(flavor = "multi_thread")]
async fn dashboard_runs_missions_and_sets_poses() -> anyhow::Result<()> {
    // r0 drives its mission slowly, so that it is still running when the test (slowed by a
    // loaded machine) pauses, resumes and cancels it.
    let slow = RobotConfig { max_speed_m_per_s: Some(0.25), ..RobotConfig::default() };
    let options = FleetOptions {
        robots: BTreeMap::from([("r0".to_owned(), slow)]),
        ..FleetOptions::default()
    };
    let Some(mut dashboard) =
        Dashboard::open("dashboard_runs_missions_and_sets_poses", options).await?
    else {
        return Ok(());
    };
    let outcome = missions(&mut dashboard).await;
    dashboard.finish(outcome).await
}

#[tokio::test(flavor = "multi_thread")]
async fn dashboard_draws_the_site_routes_and_obstacle_contacts() -> anyhow::Result<()> {
    let warehouse = Arc::new(site::load(&example_site("warehouse.yaml"))?);
    let options = FleetOptions { site: Some(warehouse), ..FleetOptions::default() };
    // The robots are spawned where the test needs them (see site_map).
    let Some(mut dashboard) = Dashboard::open_with(
        "dashboard_draws_the_site_routes_and_obstacle_contacts",
        0,
        VIEWPORT,
        options,
    )
    .await?
    else {
        return Ok(());
    };
    let outcome = site_map(&mut dashboard).await;
    dashboard.finish(outcome).await
}

/// The window of the layout test: the 1400 × 900 laptop screen of the issue's screenshots.
const LAPTOP: Viewport = Viewport { width_px: 1400, height_px: 900 };
/// Robots of the layout test.
const CROWD: usize = 60;

#[tokio::test(flavor = "multi_thread")]
async fn dashboard_fits_a_laptop_screen_with_60_robots() -> anyhow::Result<()> {
    // The smallest field the start grid fits (4.86 m: 8 × 8 places 0.6 m apart), so that
    // the robots stand as close as a fleet's start grid puts them; one client session for
    // all of them, as `fleet sim` runs them.
    let footprint_m = RobotConfig::default().footprint_radius_m;
    let options = FleetOptions {
        field_m: Some(sim_agent::start::fitting_field_m(CROWD, footprint_m)),
        shared_robot_session: true,
        ..FleetOptions::default()
    };
    let Some(mut dashboard) = Dashboard::open_with(
        "dashboard_fits_a_laptop_screen_with_60_robots",
        CROWD,
        LAPTOP,
        options,
    )
    .await?
    else {
        return Ok(());
    };
    let outcome = crowd(&mut dashboard).await;
    dashboard.finish(outcome).await
}

async fn controls(dashboard: &mut Dashboard) -> anyhow::Result<()> {
    dashboard.load().await?;
    let Dashboard { fleet, browser, started, .. } = dashboard;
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
    let Dashboard { fleet, browser, started, .. } = dashboard;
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
    wait_rows_online(browser, N_ROBOTS).await?;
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

/// Installs `window.__mapProbe`, the test's reader of the map's foreground canvas (the page
/// itself has no such code): each reading runs after the page's next animation frame, so
/// that what it reads is what the page drew from the state it reads beside it. The colours
/// come from the page's own `map.js`.
const MAP_PROBE: &str = r"
    return import('/map.js').then((mapModule) => {
        const hex = (c) => [1, 3, 5].map((i) => parseInt(c.slice(i, i + 2), 16));
        const dash = window.fleetDashboard;
        const map = dash.map;
        const colors = { flash: hex(mapModule.FLASH_COLOR), held: hex(mapModule.HELD_COLOR),
                         mission: hex(mapModule.MISSION_COLOR), current: hex(mapModule.MISSION_CURRENT_COLOR),
                         goal: hex(mapModule.GOAL_COLOR) };
        const device = (x, y) => [Math.round((map.ox + x * map.scale) * map.dpr),
                                  Math.round((map.oy - y * map.scale) * map.dpr)];
        const square = (x, y, halfM) => {
            const [cx, cy] = device(x, y);
            const half = Math.ceil(halfM * map.scale * map.dpr);
            const size = 2 * half + 1;
            return { cx, cy, half, size, data: map.ctx.getImageData(cx - half, cy - half, size, size).data };
        };
        window.__mapProbe = {
            afterFrame(read) {
                return new Promise((resolve) => requestAnimationFrame(() => requestAnimationFrame(() => resolve(read()))));
            },
            pose(id) {
                const r = dash.store.robots.get(id);
                return r && r.pose ? { x: r.pose.x_m, y: r.pose.y_m } : null;
            },
            // How far the drawing around robot `id` reaches left and right of its centre
            // along the row through it, device px (a run of 4 blank pixels ends it).
            drawnRadius(id) {
                const p = this.pose(id);
                if (!p) return null;
                const { half, size, data } = square(p.x, p.y, 0.6);
                const row = half * size;
                const reach = (dir) => {
                    let last = 0;
                    let blank = 0;
                    for (let k = 0; k <= half; k++) {
                        if (data[(row + half + dir * k) * 4 + 3] > 8) { last = k; blank = 0; }
                        else if (++blank >= 4) break;
                    }
                    return last;
                };
                return { left: reach(-1), right: reach(1), px_per_m: map.scale * map.dpr };
            },
            // Pixels of colour `name` (within 24 per channel, alpha >= 64) in the square of
            // half side `halfM` around the floor point.
            colour(name, x, y, halfM) {
                const [r, g, b] = colors[name];
                const { data } = square(x, y, halfM);
                let n = 0;
                for (let i = 0; i < data.length; i += 4) {
                    if (data[i + 3] >= 64 && Math.abs(data[i] - r) <= 24 && Math.abs(data[i + 1] - g) <= 24
                        && Math.abs(data[i + 2] - b) <= 24) n++;
                }
                return n;
            },
            // Robot `id`'s route as the page holds it, and for each leg between two of its
            // points, its middle and the goal-coloured pixels around it (square of half side
            // `halfM`), read from the same frame.
            routeInk(id, halfM) {
                const r = dash.store.robots.get(id);
                const route = r && r.route ? Array.from(r.route) : [];
                const legs = [];
                for (let i = 2; i + 1 < route.length; i += 2) {
                    const x = (route[i - 2] + route[i]) / 2;
                    const y = (route[i - 1] + route[i + 1]) / 2;
                    if (Math.hypot(route[i] - route[i - 2], route[i + 1] - route[i - 1]) < 0.4) continue;
                    legs.push({ x, y, ink: this.colour('goal', x, y, halfM) });
                }
                const points = [];
                for (let i = 0; i + 1 < route.length; i += 2) points.push([route[i], route[i + 1]]);
                return { route: points, legs };
            },
            // Pixels with anything drawn (alpha > 8) within `radiusM` of the floor point.
            inked(x, y, radiusM) {
                const { half, size, data } = square(x, y, radiusM);
                const rad = radiusM * map.scale * map.dpr;
                let n = 0;
                for (let j = 0; j < size; j++) {
                    for (let i = 0; i < size; i++) {
                        if ((i - half) ** 2 + (j - half) ** 2 <= rad * rad && data[(j * size + i) * 4 + 3] > 8) n++;
                    }
                }
                return n;
            },
        };
        return true;
    });
";

/// Runs `reading` (a call on the probe, e.g. `drawnRadius(arguments[0])`) after the page's
/// next frame.
async fn probe(browser: &Browser, reading: &str, args: Vec<Value>) -> anyhow::Result<Value> {
    let script = format!("const p = window.__mapProbe; return p.afterFrame(() => p.{reading});");
    browser.script(&script, args).await
}

/// Pixels of the probe's colour `name` around the floor point, after the next frame.
async fn colour_pixels(
    browser: &Browser,
    name: &str,
    (x_m, y_m): (f64, f64),
    half_m: f64,
) -> anyhow::Result<u64> {
    let value = probe(
        browser,
        "colour(arguments[0], arguments[1], arguments[2], arguments[3])",
        vec![json!(name), json!(x_m), json!(y_m), json!(half_m)],
    )
    .await?;
    value.as_u64().with_context(|| format!("colour count: {value}"))
}

/// Drawn pixels within `radius_m` of the floor point, after the next frame.
async fn inked_pixels(
    browser: &Browser,
    (x_m, y_m): (f64, f64),
    radius_m: f64,
) -> anyhow::Result<u64> {
    let value = probe(
        browser,
        "inked(arguments[0], arguments[1], arguments[2])",
        vec![json!(x_m), json!(y_m), json!(radius_m)],
    )
    .await?;
    value.as_u64().with_context(|| format!("inked count: {value}"))
}

/// Polls `read` every 50 ms until `condition` holds for its value, for at most `timeout`.
async fn wait_pixels<F, Fut>(
    timeout: Duration,
    what: &str,
    mut read: F,
    condition: impl Fn(u64) -> bool,
) -> anyhow::Result<u64>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<u64>>,
{
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let seen = read().await?;
        if condition(seen) {
            return Ok(seen);
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!(
                "timed out after {:.2} s waiting until {what}; last count {seen} px",
                timeout.as_secs_f64()
            );
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Measures robot `id`'s drawn radius against its footprint (the coordinator's
/// `footprint_radius_m`): the outline's outer edge lies half a stroke (0.75 px) outside the
/// footprint circle, plus anti-aliasing; anything else is not to scale. Returns the drawn
/// radius, device px.
async fn check_drawn_to_scale(
    browser: &Browser,
    id: &str,
    footprint_m: f64,
) -> anyhow::Result<f64> {
    let seen = probe(browser, "drawnRadius(arguments[0])", vec![json!(id)]).await?;
    let number = |key: &str| seen[key].as_f64().with_context(|| format!("{key} of {id}: {seen}"));
    let (left, right, px_per_m) = (number("left")?, number("right")?, number("px_per_m")?);
    // A pixel k px from the centre pixel reaches k + 0.5 px from the centre.
    let drawn_px = (left + right) / 2.0 + 0.5;
    let expected_px = footprint_m * px_per_m;
    anyhow::ensure!(
        (-1.0..=2.5).contains(&(drawn_px - expected_px)),
        "{id} is drawn {drawn_px:.1} px in radius ({left} px left, {right} px right of its centre); \
         its {footprint_m} m footprint at {px_per_m:.1} px/m is {expected_px:.1} px"
    );
    Ok(drawn_px)
}

/// A robot's position in the page's store (what the map draws).
async fn page_pose(browser: &Browser, id: &str) -> anyhow::Result<(f64, f64)> {
    let pose =
        browser.script("return window.__mapProbe.pose(arguments[0]);", vec![json!(id)]).await?;
    match (pose["x"].as_f64(), pose["y"].as_f64()) {
        (Some(x_m), Some(y_m)) => Ok((x_m, y_m)),
        _ => anyhow::bail!("the page has no pose for {id}: {pose}"),
    }
}

/// The table's `column` text for every robot, by id.
async fn column(browser: &Browser, column: &str) -> anyhow::Result<Value> {
    browser
        .script(
            "const out = {};
             for (const tr of document.querySelectorAll('#robot-table tbody tr[data-robot-id]')) {
                 out[tr.getAttribute('data-robot-id')] = tr.querySelector('td.c-' + arguments[0]).textContent;
             }
             return out;",
            vec![json!(column)],
        )
        .await
}

/// The page's avoidance indicators for robot `id`: its table cell, the side panel, the
/// teleop indicator.
async fn avoidance_texts(browser: &Browser, id: &str) -> anyhow::Result<Value> {
    browser
        .script(
            "const row = document.querySelector(`#robot-table tbody tr[data-robot-id=\"${arguments[0]}\"]`);
             return [row.querySelector('td.c-avoid').textContent,
                     document.getElementById('sel-avoid').textContent,
                     document.getElementById('teleop-state').textContent];",
            vec![json!(id)],
        )
        .await
}

async fn wait_avoidance_texts(
    browser: &Browser,
    id: &str,
    expected: [&str; 3],
    timeout: Duration,
) -> anyhow::Result<()> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let seen = avoidance_texts(browser, id).await?;
        if seen == json!(expected) {
            return Ok(());
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!(
                "timed out after {:.2} s waiting until {id}'s avoidance cell, side panel and \
                 teleop indicator say {expected:?}; they say {seen}",
                timeout.as_secs_f64()
            );
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Waits for a toast whose text contains every one of `parts`, and returns its text.
async fn wait_toast(
    browser: &Browser,
    parts: &[&str],
    timeout: Duration,
) -> anyhow::Result<String> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let texts = browser
            .script(
                "return [...document.querySelectorAll('#messages .toast')].map((t) => t.dataset.text);",
                Vec::new(),
            )
            .await?;
        let found = texts
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .find(|text| parts.iter().all(|part| text.contains(part)));
        if let Some(text) = found {
            return Ok(text.to_owned());
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!(
                "timed out after {:.2} s waiting for a toast with {parts:?}; toasts {texts}",
                timeout.as_secs_f64()
            );
        }
        tokio::time::sleep(PAGE_POLL).await;
    }
}

const PAGE_POLL: Duration = Duration::from_millis(50);
/// The WebDriver key code of Escape.
const ESCAPE: char = '\u{E00C}';

async fn coordination(dashboard: &mut Dashboard) -> anyhow::Result<()> {
    dashboard.load().await?;
    let Dashboard { fleet, browser, started, .. } = dashboard;
    let browser: &Browser = browser;
    assert_clean_log(browser.log().await?, "after the page loaded")?;
    check_eq("the probe", browser.script(MAP_PROBE, Vec::new()).await?, json!(true))?;
    let ids = fleet.robot_ids();
    let zero: BTreeMap<&str, &str> = ids.iter().map(|id| (id.as_str(), "0")).collect();
    check_eq("the contacts column", column(browser, "contacts").await?, json!(zero))?;
    let clear: BTreeMap<&str, &str> = ids.iter().map(|id| (id.as_str(), "clear")).collect();
    check_eq("the avoidance column", column(browser, "avoid").await?, json!(clear))?;

    // ---- footprints to scale, at the fitted zoom and twice as close ----------------------
    let mut footprints = BTreeMap::new();
    for id in &ids {
        footprints.insert(id.clone(), fleet.api.robot(id).await?.footprint_radius_m);
    }
    check_eq("r3's footprint in the fleet view", footprints[LARGE_ROBOT], LARGE_FOOTPRINT_M)?;
    let mut report = Vec::new();
    for zoom in ["fitted", "zoomed in"] {
        if zoom == "zoomed in" {
            let before =
                browser.script("return window.fleetDashboard.map.scale;", Vec::new()).await?;
            let aim = aim_at(browser, FIELD_CENTRE_M, FIELD_CENTRE_M).await?;
            // exp(462 · 0.0015) ≈ 2: twice as close, around the fleet's centre.
            browser.wheel("#map", aim.dx_px, aim.dy_px, -462).await?;
            let script = format!(
                "return window.fleetDashboard.map.scale >= 1.4 * {}",
                before.as_f64().unwrap_or(f64::INFINITY)
            );
            browser.wait_script(Duration::from_secs(3), "the map zoomed in", &script).await?;
        }
        for id in [ids[0].as_str(), LARGE_ROBOT] {
            let drawn_px = check_drawn_to_scale(browser, id, footprints[id]).await?;
            report.push(format!("{id} {:.2} m → {drawn_px:.1} px ({zoom})", footprints[id]));
        }
    }
    browser.click("#fit-view").await?;
    step(started, &format!("footprints to scale: {}", report.join(", ")));

    // ---- teleop straight at a robot that stays put: held back by avoidance -----------------
    // r0 and r2 start 0.68 m apart on the same x, r2 in front of r0 (+Y, heading 0). r2 is
    // held where it stands (idle robots otherwise make way), so r0 drives up to it.
    let (driven, parked) = ("r0", "r2");
    let released = fleet.api.delete(&format!("/api/robots/{parked}/parking")).await?;
    check_eq("holding r2 where it stands", released.status, 200)?;
    let driven_at = page_pose(browser, driven).await?;
    check_eq(
        "the held-back ring before teleop",
        colour_pixels(browser, "held", driven_at, 0.45).await?,
        0,
    )?;
    browser.click(&row(driven)).await?;
    browser.wait_text("#selected-robot", driven, Duration::from_secs(2)).await?;
    browser.key_down('w').await?;
    let held = wait_avoidance_texts(
        browser,
        driven,
        ["held back", "held back by avoidance", "limited by avoidance"],
        Duration::from_secs(6),
    )
    .await;
    let ring = match held {
        Ok(()) => {
            let at = page_pose(browser, driven).await?;
            wait_pixels(
                Duration::from_secs(2),
                "the map draws the held-back ring",
                || colour_pixels(browser, "held", at, 0.45),
                |n| n >= 300,
            )
            .await
        }
        Err(error) => Err(error),
    };
    let view = fleet.api.robot(driven).await;
    let released = browser.release_keys().await;
    let ring = ring?;
    released?;
    anyhow::ensure!(view?.held_back, "the page shows {driven} held back, the coordinator does not");
    wait_avoidance_texts(browser, driven, ["clear", "clear", "idle"], Duration::from_secs(3))
        .await?;
    let at = page_pose(browser, driven).await?;
    wait_pixels(
        Duration::from_secs(2),
        "the held-back ring is gone",
        || colour_pixels(browser, "held", at, 0.45),
        |n| n == 0,
    )
    .await?;
    for id in [driven, parked] {
        check_eq(
            &format!("{id}'s contacts after the teleop"),
            fleet.api.robot(id).await?.contacts,
            0,
        )?;
    }
    browser.press_key(ESCAPE).await?;
    browser.wait_text("#selected-robot", "none", Duration::from_secs(2)).await?;
    step(
        started,
        &format!(
            "teleop {driven} at {parked}: held back (table, panel, 'limited by avoidance', a {ring} px ring), \
             cleared on release, 0 contacts"
        ),
    );

    // ---- a contact flashes: r1 pushed into r0 straight over zenoh ---------------------------
    // r1 is held where it stands first (DELETE …/parking), as an operator who drives a robot
    // past the coordinator does: else the coordinator would drive the parked r1 back to its
    // spot against the push (r0 is held since its teleop).
    let (pusher, pushed) = ("r1", "r0");
    let released = fleet.api.delete(&format!("/api/robots/{pusher}/parking")).await?;
    check_eq("holding r1 where it stands", released.status, 200)?;
    let from = fleet.truth(pusher).context("r1 has no truth")?;
    let to = fleet.truth(pushed).context("r0 has no truth")?;
    let middle = ((from.x_m + to.x_m) / 2.0, (from.y_m + to.y_m) / 2.0);
    check_eq(
        "flash pixels before the contact",
        colour_pixels(browser, "flash", middle, 0.7).await?,
        0,
    )?;
    let (dx, dy) = (to.x_m - from.x_m, to.y_m - from.y_m);
    let norm = dx.hypot(dy);
    let push = floor_goal(0.25 * dx / norm, 0.25 * dy / norm, 0.0);
    let session = fleet.net.client().await?;
    let stream = GoalStream::start(session, RobotId::new(pusher)?, push, GOAL_PERIOD);
    let flash = wait_pixels(
        Duration::from_secs(8),
        "a contact flash on the map",
        || colour_pixels(browser, "flash", middle, 0.7),
        |n| n >= 40,
    )
    .await;
    let flashed_at = Instant::now();
    let stopped = stream.stop().await;
    let flash = flash?;
    stopped?;
    let mut counts = BTreeMap::new();
    for id in [pusher, pushed] {
        let contacts = fleet.api.robot(id).await?.contacts;
        anyhow::ensure!(
            contacts >= 1,
            "the map flashed, but the coordinator counts {contacts} contacts of {id}"
        );
        counts.insert(id, contacts);
    }
    // The table counts as the coordinator does (the robots settle: read both until they agree).
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    loop {
        let table = column(browser, "contacts").await?;
        let mut api = BTreeMap::new();
        for id in &ids {
            api.insert(id.clone(), fleet.api.robot(id).await?.contacts.to_string());
        }
        if table == json!(api) {
            break;
        }
        anyhow::ensure!(
            tokio::time::Instant::now() < deadline,
            "the contacts column says {table}, the coordinator {api:?}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let gone = wait_pixels(
        Duration::from_secs(4),
        "the flash is over",
        || colour_pixels(browser, "flash", middle, 0.7),
        |n| n == 0,
    )
    .await?;
    check_eq("flash pixels at the end", gone, 0)?;
    step(
        started,
        &format!(
            "contact {pusher} → {pushed}: a {flash} px flash, gone {:.2} s later; contacts {counts:?} in the table as in the fleet view",
            flashed_at.elapsed().as_secs_f64()
        ),
    );

    // ---- goals the coordinator refuses: the server's message in a toast ---------------------
    browser.click(&row("r0")).await?;
    browser.wait_text("#selected-robot", "r0", Duration::from_secs(2)).await?;
    let wall = aim_at(browser, 0.12, 1.0).await?;
    browser.click_at("#map", wall.dx_px, wall.dy_px).await?;
    let toast = wait_toast(
        browser,
        &["Goal for r0 refused (409 target_in_wall)", "overlaps the wall", "would cross the wall"],
        Duration::from_secs(3),
    )
    .await?;
    step(started, &format!("goal across the wall: toast {toast:?}"));
    fleet.api.post_goal("r1", json!({"x_m": 0.6, "y_m": 3.0, "heading_rad": 0.0})).await?;
    let taken = aim_at(browser, 0.75, 3.0).await?;
    browser.click_at("#map", taken.dx_px, taken.dy_px).await?;
    let toast = wait_toast(
        browser,
        &["Goal for r0 refused (409 target_conflict)", "`r1`"],
        Duration::from_secs(3),
    )
    .await?;
    let canceled = fleet.api.delete("/api/robots/r1/goal").await?;
    check_eq("canceling r1's goal", canceled.status, 200)?;
    let r0_goal = fleet.api.get("/api/robots/r0/goal").await?;
    check_eq("r0's goal after the refusals", r0_goal.status, 404)?;
    browser.press_key(ESCAPE).await?;
    step(started, &format!("goal on r1's target: toast {toast:?}"));

    // ---- a crashed robot, removed from the fleet, leaves the page ---------------------------
    let removed = LARGE_ROBOT;
    let last_at = page_pose(browser, removed).await?;
    fleet.kill(removed).await?;
    browser
        .wait_text_where(
            &cell(removed, "state"),
            Duration::from_secs(5),
            "starts with offline",
            |t| t.starts_with("offline"),
        )
        .await?;
    let before = inked_pixels(browser, last_at, LARGE_FOOTPRINT_M).await?;
    anyhow::ensure!(before > 500, "offline {removed} is not drawn: {before} px at its pose");
    let reply = fleet.api.delete(&format!("/api/robots/{removed}")).await?;
    check_eq(&format!("DELETE /api/robots/{removed}"), reply.status, 204)?;
    let script = format!(
        "return document.querySelectorAll('[data-robot-id]').length === {}
             && !window.fleetDashboard.store.robots.has('{removed}');",
        N_ROBOTS - 1
    );
    browser
        .wait_script(
            Duration::from_secs(3),
            "the removed robot leaves the table and the store",
            &script,
        )
        .await?;
    let after = inked_pixels(browser, last_at, LARGE_FOOTPRINT_M).await?;
    check_eq(&format!("pixels drawn where {removed} was"), after, 0)?;
    let counts = browser.text("#fleet-counts").await?.unwrap_or_default();
    anyhow::ensure!(counts.starts_with("3 robots"), "the header says {counts:?}");
    step(
        started,
        &format!("{removed} removed: gone from the table, the store and the map ({before} → 0 px)"),
    );

    // The refused goals are 4xx replies, which Chrome logs as failed loads (SEVERE): exactly
    // those, for r0's goal, are expected; anything else fails.
    let (expected, others): (Vec<LogEntry>, Vec<LogEntry>) =
        browser.log().await?.into_iter().partition(|entry| {
            entry.message.contains("/api/robots/r0/goal")
                && (entry.message.contains("409") || entry.message.contains("422"))
        });
    assert_clean_log(others, "at the end")?;
    if let Some(first) = expected.first() {
        println!("  {} expected entries for the refused goals, e.g. {first}", expected.len());
    }
    Ok(())
}

/// The waypoints r0's mission gets by shift-clicks: far from where it starts (1.58, 1.58) m,
/// so that it is still on its way to the first when the test pauses it, and clear of the
/// other robots and (with its 0.23 m footprint) of the wall.
const MISSION_WAYPOINTS_M: [(f64, f64); 2] = [(0.4, 0.4), (0.4, 3.2)];
/// The WebDriver key code of Shift.
const SHIFT: char = '\u{E008}';

/// The canvas's record of the mission it drew (`data-mission-*` on `#map`).
async fn drawn_mission(browser: &Browser) -> anyhow::Result<Value> {
    let script = "return window.__mapProbe.afterFrame(() => {
        const d = document.getElementById('map').dataset;
        return { id: d.mission ?? null, state: d.missionState ?? null,
                 points: d.missionPoints ?? null, current: d.missionCurrent ?? null };
    });";
    browser.script(script, Vec::new()).await
}

/// Polls `GET /api/robots/{id}/mission` until `condition` holds for its body.
async fn wait_mission(
    fleet: &TestFleet,
    id: &str,
    timeout: Duration,
    what: &str,
    condition: impl Fn(&Value) -> bool,
) -> anyhow::Result<Value> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        let reply = fleet.api.get(&format!("/api/robots/{id}/mission")).await?;
        if reply.status == 200 && condition(&reply.body) {
            return Ok(reply.body);
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!(
                "timed out after {:.2} s waiting for {id}'s mission: {what}; last {} {}",
                timeout.as_secs_f64(),
                reply.status,
                reply.body
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The missions panel's row of mission `mission_id`, or `None`.
async fn mission_row(browser: &Browser, mission_id: u64) -> anyhow::Result<Value> {
    browser
        .script(
            "const tr = document.querySelector(`#mission-table tr[data-mission-id=\"${arguments[0]}\"]`);
             return tr ? { robot: tr.querySelector('.m-robot').textContent,
                           state: tr.querySelector('.m-state').textContent,
                           progress: tr.querySelector('.m-progress').textContent } : null;",
            vec![json!(mission_id)],
        )
        .await
}

async fn wait_mission_row(
    browser: &Browser,
    mission_id: u64,
    what: &str,
    condition: impl Fn(&Value) -> bool,
) -> anyhow::Result<Value> {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    loop {
        let row = mission_row(browser, mission_id).await?;
        if condition(&row) {
            return Ok(row);
        }
        if tokio::time::Instant::now() >= deadline {
            anyhow::bail!("the missions panel never showed mission {mission_id} {what}: {row}");
        }
        tokio::time::sleep(PAGE_POLL).await;
    }
}

async fn missions(dashboard: &mut Dashboard) -> anyhow::Result<()> {
    dashboard.load().await?;
    let Dashboard { fleet, browser, started, .. } = dashboard;
    check_eq("the probe", browser.script(MAP_PROBE, Vec::new()).await?, json!(true))?;
    browser.click(&row("r0")).await?;
    browser.wait_text("#selected-robot", "r0", Duration::from_secs(2)).await?;
    check_eq(
        "the drawn mission before any",
        drawn_mission(browser).await?["id"].clone(),
        Value::Null,
    )?;
    for button in ["#mission-pause", "#mission-resume", "#mission-cancel"] {
        let disabled = browser
            .script("return document.querySelector(arguments[0]).disabled;", vec![json!(button)])
            .await?;
        check_eq(&format!("{button} without a mission"), disabled, json!(true))?;
    }

    // Two shift-clicks: the first starts a mission, the second appends to it.
    let mut aims = Vec::new();
    for (x_m, y_m) in MISSION_WAYPOINTS_M {
        let aim = aim_at(browser, x_m, y_m).await?;
        browser.key_down(SHIFT).await?;
        browser.click_at("#map", aim.dx_px, aim.dy_px).await?;
        browser.release_keys().await?;
        aims.push(aim);
        let n = aims.len();
        wait_mission(fleet, "r0", Duration::from_secs(3), &format!("{n} waypoints"), |m| {
            m["waypoints"].as_array().is_some_and(|w| w.len() == n)
        })
        .await?;
    }
    let mission =
        wait_mission(fleet, "r0", Duration::from_secs(2), "active", |m| m["state"] == "active")
            .await?;
    let mission_id = mission["mission_id"].as_u64().context("no mission_id")?;
    let pixel_m = 1.0 / aims[0].px_per_m;
    for (i, aim) in aims.iter().enumerate() {
        let wp = &mission["waypoints"][i];
        let (x, y) =
            (wp["x_m"].as_f64().unwrap_or(f64::NAN), wp["y_m"].as_f64().unwrap_or(f64::NAN));
        anyhow::ensure!(
            (x - aim.x_m).abs() <= 2.0 * pixel_m && (y - aim.y_m).abs() <= 2.0 * pixel_m,
            "waypoint {} at ({x}, {y}) m, shift-clicked at ({:.3}, {:.3}) m",
            i + 1,
            aim.x_m,
            aim.y_m
        );
    }
    check_eq(
        "r0's mission after the second shift-click (update id)",
        mission["mission_update_id"].clone(),
        json!(1),
    )?;
    // No goal came from the shift-clicks.
    anyhow::ensure!(fleet.api.goal("r0").await.is_err(), "a shift-click sent r0 a goal");
    step(started, &format!("mission #{mission_id} by two shift-clicks, active"));

    // The numbered path on the map: the canvas says what it drew, and its pixels agree
    // (the current waypoint highlighted, the next one in the path's colour).
    let expected =
        json!({"id": mission_id.to_string(), "state": "active", "points": "2", "current": "1"});
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    loop {
        let drawn = drawn_mission(browser).await?;
        if drawn == expected {
            break;
        }
        anyhow::ensure!(
            tokio::time::Instant::now() < deadline,
            "the map drew {drawn}, expected {expected}"
        );
        tokio::time::sleep(PAGE_POLL).await;
    }
    let [(x1, y1), (x2, y2)] = [(aims[0].x_m, aims[0].y_m), (aims[1].x_m, aims[1].y_m)];
    let current = colour_pixels(browser, "current", (x1, y1), 0.06).await?;
    let next = colour_pixels(browser, "mission", (x2, y2), 0.06).await?;
    anyhow::ensure!(
        current >= 50 && next >= 50,
        "waypoint discs on the map: {current} px of the current colour at 1, {next} px of the \
         path colour at 2"
    );
    step(
        started,
        &format!("map: path of 2 numbered waypoints, current 1 ({current} px, {next} px)"),
    );

    // Pause: the mission pauses and the robot holds still.
    browser
        .wait_script(
            Duration::from_secs(2),
            "Pause enabled",
            "return !document.getElementById('mission-pause').disabled;",
        )
        .await?;
    browser.click("#mission-pause").await?;
    wait_mission(fleet, "r0", Duration::from_secs(2), "paused", |m| m["state"] == "paused").await?;
    fleet
        .wait_truth("r0", Duration::from_secs(3), "r0 stopped", |pose| speed_m_per_s(pose) < 0.01)
        .await?;
    let held = fleet.truth("r0").context("r0 has no truth")?;
    tokio::time::sleep(Duration::from_millis(1000)).await;
    let later = fleet.truth("r0").context("r0 has no truth")?;
    let drift_m = distance_m(&later, held.x_m, held.y_m);
    anyhow::ensure!(drift_m < 0.01, "r0 moves while its mission is paused: {drift_m:.4} m in 1 s");
    wait_mission_row(browser, mission_id, "paused", |row| {
        row["state"].as_str().is_some_and(|state| state.starts_with("paused"))
    })
    .await?;
    browser
        .wait_script(
            Duration::from_secs(2),
            "Resume enabled, Pause disabled",
            "return !document.getElementById('mission-resume').disabled
             && document.getElementById('mission-pause').disabled;",
        )
        .await?;
    step(started, &format!("pause: r0 holds still ({:.1} mm in 1 s)", drift_m * 1000.0));

    // Resume: active again, and r0 drives on.
    browser.click("#mission-resume").await?;
    wait_mission(fleet, "r0", Duration::from_secs(2), "active again", |m| m["state"] == "active")
        .await?;
    fleet
        .wait_truth("r0", Duration::from_secs(3), "r0 drives on", |pose| {
            distance_m(pose, held.x_m, held.y_m) >= 0.05
        })
        .await?;
    let row =
        wait_mission_row(browser, mission_id, "active", |row| row["state"] == "active").await?;
    check_eq("the mission row's robot", row["robot"].clone(), json!("r0"))?;
    let progress = row["progress"].as_str().unwrap_or_default();
    anyhow::ensure!(
        progress.starts_with("waypoint ") && progress.contains(" of 2 · round 1"),
        "the mission row's progress: {progress:?}"
    );
    step(started, &format!("resume: active again, panel says {progress:?}"));

    // The pose form is refused while the mission drives r0, with the API's message.
    browser.click("#pose-submit").await?;
    let toast =
        wait_toast(browser, &["Set pose of r0 failed (409"], Duration::from_secs(3)).await?;
    step(started, &format!("set pose while driving: {toast:?}"));

    // Cancel: canceled in the fleet, in the panel, on the map.
    browser.click("#mission-cancel").await?;
    wait_mission(fleet, "r0", Duration::from_secs(2), "canceled", |m| m["state"] == "canceled")
        .await?;
    wait_mission_row(browser, mission_id, "canceled", |row| {
        row["state"].as_str().is_some_and(|state| state.starts_with("canceled"))
    })
    .await?;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
    while drawn_mission(browser).await?["state"] != "canceled" {
        anyhow::ensure!(
            tokio::time::Instant::now() < deadline,
            "the map never drew the mission canceled"
        );
        tokio::time::sleep(PAGE_POLL).await;
    }
    browser
        .wait_script(
            Duration::from_secs(2),
            "the mission buttons disabled",
            "return ['mission-pause', 'mission-resume', 'mission-cancel']
             .every((id) => document.getElementById(id).disabled);",
        )
        .await?;
    step(started, "cancel: canceled in the fleet, the panel and the map");

    // Set pose from the form: the odometry pose jumps there, the ground truth stays.
    let still = fleet
        .wait_truth("r0", Duration::from_secs(3), "r0 stopped", |pose| speed_m_per_s(pose) < 0.005)
        .await?;
    wait_until(Duration::from_secs(3), "r0's odometry says it stands still", || {
        fleet.status("r0").is_some_and(|status| motors_off(&status))
    })
    .await?;
    // A pose a little off, clear of every other robot (a reset onto one is refused) and of
    // the wall.
    let others: Vec<[f64; 2]> = fleet
        .api
        .robots()
        .await?
        .into_iter()
        .filter(|view| view.robot_id.as_str() != "r0")
        .filter_map(|view| view.pose.map(|pose| [pose.x_m, pose.y_m]))
        .collect();
    let field_m = fleet.field_m();
    let (target_x, target_y) =
        [(0.3, 0.2), (-0.3, 0.2), (0.3, -0.2), (-0.3, -0.2), (0.2, 0.3), (-0.2, -0.3)]
            .into_iter()
            .map(|(dx, dy)| (still.x_m + dx, still.y_m + dy))
            .find(|&(x, y)| {
                (0.3..field_m - 0.3).contains(&x)
                    && (0.3..field_m - 0.3).contains(&y)
                    && others.iter().all(|other| (other[0] - x).hypot(other[1] - y) >= 0.6)
            })
            .context("a pose near r0 clear of the others")?;
    let target_deg = 30.0_f64;
    browser
        .script(
            "const [x, y, h] = arguments;
             document.getElementById('pose-x').value = String(x);
             document.getElementById('pose-y').value = String(y);
             document.getElementById('pose-heading').value = String(h);
             return true;",
            vec![
                json!((target_x * 1000.0).round() / 1000.0),
                json!((target_y * 1000.0).round() / 1000.0),
                json!(target_deg),
            ],
        )
        .await?;
    let (target_x, target_y) =
        ((target_x * 1000.0).round() / 1000.0, (target_y * 1000.0).round() / 1000.0);
    browser.click("#pose-submit").await?;
    let set_toast = wait_toast(browser, &["Pose of r0 set to"], Duration::from_secs(3)).await?;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    let view = loop {
        let view = fleet.api.robot("r0").await?;
        if let Some(pose) = &view.pose
            && distance_m(pose, target_x, target_y) <= 0.001
        {
            break view;
        }
        anyhow::ensure!(
            tokio::time::Instant::now() < deadline,
            "GET /api/robots/r0 pose never reached ({target_x}, {target_y}) m (the page said \
             {set_toast:?}): {:?}; r0's status {:?}",
            view.pose,
            fleet.status("r0")
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let pose = view.pose.context("no pose")?;
    let heading_err = (pose.heading_rad - target_deg.to_radians()).abs();
    anyhow::ensure!(heading_err < 0.01, "pose heading {} rad, set {target_deg}°", pose.heading_rad);
    let truth = fleet.truth("r0").context("r0 has no truth")?;
    let truth_moved_m = distance_m(&truth, still.x_m, still.y_m);
    anyhow::ensure!(
        truth_moved_m < 0.005,
        "the ground truth moved {truth_moved_m:.4} m with the pose reset"
    );
    step(
        started,
        &format!(
            "set pose: r0's pose at ({:.3}, {:.3}) m, truth moved {:.1} mm",
            pose.x_m,
            pose.y_m,
            truth_moved_m * 1000.0
        ),
    );

    // The refused pose reset is a 409, which Chrome logs as a failed load (SEVERE): that
    // one is expected; anything else fails.
    let (expected, others): (Vec<LogEntry>, Vec<LogEntry>) =
        browser.log().await?.into_iter().partition(|entry| {
            entry.message.contains("/api/robots/r0/pose") && entry.message.contains("409")
        });
    assert_clean_log(others, "at the end")?;
    check_eq("failed loads logged for the refused pose reset", expected.len(), 1)?;
    Ok(())
}

/// The robot of the crowd whose labels the test follows at the fitted and the zoomed-out
/// view: on the second row of the start grid, with neighbours on every side.
const CROWD_SELECTED: &str = "r12";
/// Where the layout test resets r0's pose: as near the axis origin marks (and the legend) as a
/// pose reset may put it, its footprint (0.23 m) just inside the walls.
const NEAR_ORIGIN_M: (f64, f64) = (0.235, 0.235);
/// Half the side of the square around the floor origin's pixel that no label may cover, px.
const ORIGIN_CLEAR_PX: f64 = 8.0;

async fn crowd(dashboard: &mut Dashboard) -> anyhow::Result<()> {
    dashboard.load().await?;
    let Dashboard { fleet, browser, started, .. } = dashboard;
    let browser: &Browser = browser;
    assert_clean_log(browser.log().await?, "after the page loaded")?;
    let window =
        browser.script("return [window.innerWidth, window.innerHeight];", Vec::new()).await?;
    check_eq("the window's inner size", window, json!([LAPTOP.width_px, LAPTOP.height_px]))?;
    let footer = check_footer(browser, "at the fitted view").await?;
    step(started, &format!("map footer at the fitted view: {footer}"));

    // ---- the robot table: no sideways scroll, no header or cell clipped ----------------
    // Among the rows, the longest texts the fleet can give: an offline robot ("offline
    // 3s") and a canceled goal.
    let (offline, canceled) = ("r59", "r58");
    fleet.kill(offline).await?;
    let at = fleet.truth(canceled).context("r58 has no truth")?;
    fleet
        .api
        .post_goal(canceled, json!({"x_m": at.x_m, "y_m": at.y_m - 0.05, "heading_rad": 0.0}))
        .await?;
    let reply = fleet.api.delete(&format!("/api/robots/{canceled}/goal")).await?;
    check_eq(&format!("canceling {canceled}'s goal"), reply.status, 200)?;
    browser
        .wait_text_where(&cell(offline, "state"), Duration::from_secs(8), "says offline", |t| {
            t.starts_with("offline ")
        })
        .await?;
    browser
        .wait_text_where(&cell(canceled, "goal"), Duration::from_secs(3), "says canceled", |t| {
            t.starts_with("canceled")
        })
        .await?;
    // Every row filled in (the rows out of view are refreshed in turn).
    browser
        .wait_script(
            Duration::from_secs(5),
            "every cell of the robot table filled in",
            "return [...document.querySelectorAll('#robot-table tbody td')]
                 .every((td) => td.textContent !== '');",
        )
        .await?;
    let table = browser
        .script(
            "const table = document.getElementById('robot-table');
             const wrap = table.parentElement;
             const cells = [...table.querySelectorAll('th, td')];
             const where = (c) => `${c.closest('tr').getAttribute('data-robot-id') ?? 'header'} ${c.className}`;
             return {
                 scroll_width: wrap.scrollWidth,
                 client_width: wrap.clientWidth,
                 table_width: table.getBoundingClientRect().width,
                 cells: cells.length,
                 clipped: cells.filter((c) => c.scrollWidth > c.clientWidth)
                     .map((c) => `${where(c)} ${JSON.stringify(c.textContent)}: ${c.scrollWidth} > ${c.clientWidth} px`),
                 untitled: [...table.tHead.rows[0].cells].filter((th) => !th.title).map((th) => th.textContent),
             };",
            Vec::new(),
        )
        .await?;
    let number = |key: &str| table[key].as_f64().with_context(|| format!("{key}: {table}"));
    let (scroll_width, client_width) = (number("scroll_width")?, number("client_width")?);
    anyhow::ensure!(
        scroll_width <= client_width,
        "the robot table scrolls sideways at {}×{}: {scroll_width} px of content in a \
         {client_width} px panel (table {} px)",
        LAPTOP.width_px,
        LAPTOP.height_px,
        number("table_width")?
    );
    check_eq(
        "header and body cells of the robot table",
        number("cells")?,
        13.0 * (CROWD + 1) as f64,
    )?;
    check_eq("clipped cells of the robot table", table["clipped"].clone(), json!([]))?;
    check_eq("table headers without a tooltip", table["untitled"].clone(), json!([]))?;
    step(
        started,
        &format!(
            "robot table: {scroll_width} px in {client_width} px, none of {} cells clipped \
             ({offline} offline, {canceled}'s goal canceled)",
            number("cells")?
        ),
    );

    // ---- robot labels at the fitted view: all drawn, none on another --------------------
    click_row(browser, CROWD_SELECTED).await?;
    browser.wait_text("#selected-robot", CROWD_SELECTED, Duration::from_secs(2)).await?;
    let fitted = check_labels(browser, "at the fitted view", CROWD_SELECTED).await?;
    check_eq("robots with an id label at the fitted view", fitted.ids, CROWD)?;
    step(started, &format!("labels at the fitted view: {fitted}"));
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let shot = root.join("artifacts/dashboard-60-robots.png");
    save_png(&browser.screenshot().await?, &[&shot])?;

    // ---- zoomed out until the labels cannot all fit: thinned, never piled up ------------
    let before = browser.script("return window.fleetDashboard.map.scale;", Vec::new()).await?;
    let before = before.as_f64().context("no map scale")?;
    let centre_m = fleet.field_m() / 2.0;
    let aim = aim_at(browser, centre_m, centre_m).await?;
    // exp(−1000 · 0.0015) ≈ 0.22: the robots' 0.6 m spacing shrinks below a label's width.
    browser.wheel("#map", aim.dx_px, aim.dy_px, 1000).await?;
    let script = format!("return window.fleetDashboard.map.scale <= 0.3 * {before};");
    browser.wait_script(Duration::from_secs(3), "the map zoomed out", &script).await?;
    let far = check_labels(browser, "zoomed out", CROWD_SELECTED).await?;
    anyhow::ensure!(
        far.ids < CROWD && far.ids > 0,
        "zoomed out ({:.1} px/m, robots {:.0} px apart), {} of {CROWD} robots have an id label: \
         expected the labels that do not fit left out, and some drawn",
        far.px_per_m,
        0.6 * far.px_per_m,
        far.ids
    );
    let footer = check_footer(browser, "zoomed out").await?;
    step(started, &format!("labels zoomed out: {far}; footer {footer}"));

    // ---- a pose near (0, 0): its labels keep off the origin marks and the legend ---------
    browser.click("#fit-view").await?;
    let script = format!("return Math.abs(window.fleetDashboard.map.scale - {before}) < 1e-6;");
    browser.wait_script(Duration::from_secs(3), "the fitted view back", &script).await?;
    click_row(browser, "r0").await?;
    browser.wait_text("#selected-robot", "r0", Duration::from_secs(2)).await?;
    let (x_m, y_m) = NEAR_ORIGIN_M;
    let body = serde_json::to_vec(&json!({"x_m": x_m, "y_m": y_m, "heading_rad": 0.0}))?;
    let reply = fleet.api.send(reqwest::Method::PUT, "/api/robots/r0/pose", Some(body)).await?;
    anyhow::ensure!(reply.status < 300, "PUT /api/robots/r0/pose: {} {}", reply.status, reply.body);
    let script = format!(
        "const p = window.fleetDashboard.store.robots.get('r0').pose;
         return !!p && Math.hypot(p.x_m - {x_m}, p.y_m - {y_m}) < 0.005;"
    );
    browser.wait_script(Duration::from_secs(3), "the page has r0 near (0, 0)", &script).await?;
    let origin = check_labels(browser, "with r0 near (0, 0)", "r0").await?;
    step(started, &format!("labels with r0 at ({x_m}, {y_m}) m: {origin}"));
    let shot_origin = root.join("artifacts/dashboard-60-robots-origin.png");
    save_png(&browser.screenshot().await?, &[&shot_origin])?;
    step(started, &format!("screenshots: {} and {}", shot.display(), shot_origin.display()));

    assert_clean_log(browser.log().await?, "at the end")?;
    Ok(())
}

/// The repository's example site `name`.
fn example_site(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/sites").join(name)
}

/// The site test's robots: r0 under shelf-A1 (3–13 × 3–4 m), slow so that its route is
/// still ahead of it while the test reads it; r1 under shelf-B1 (16–26 × 3–4 m), 0.57 m
/// from it, to be pushed into it. Both face +Y, toward the shelves.
const SITE_ROBOTS: [(&str, (f64, f64)); 2] = [("r0", (8.0, 2.0)), ("r1", (21.0, 2.2))];
/// r0's goal: the aisle between shelf-A2 and shelf-A3, straight behind two shelves.
const BEHIND_SHELVES_M: (f64, f64) = (8.0, 7.4);
/// A point of the straight line from r0 to its goal, inside shelf-A1.
const THROUGH_SHELF_M: (f64, f64) = (8.0, 3.5);

/// The colours (RGB, 0–255) a screenshot shows at floor points, each the mean of the 3 × 3
/// device pixels around it, and the page's own colours (`map.js`'s exports) by name. The PNG
/// is decoded in the page (an `Image` from a data URL), so what is read is what is on screen:
/// both map canvases and everything over them, as composited.
async fn screen_colours(
    browser: &Browser,
    points: &[(f64, f64)],
) -> anyhow::Result<(Vec<[f64; 3]>, BTreeMap<String, [f64; 3]>)> {
    use base64::Engine;
    let png = browser.screenshot().await?;
    let png = base64::engine::general_purpose::STANDARD.encode(png);
    let points: Vec<[f64; 2]> = points.iter().map(|&(x, y)| [x, y]).collect();
    let seen = browser
        .script(
            "const [png, points] = arguments;
             const img = new Image();
             img.src = 'data:image/png;base64,' + png;
             return Promise.all([img.decode(), import('/map.js')]).then(([, m]) => {
                 const canvas = document.createElement('canvas');
                 canvas.width = img.width;
                 canvas.height = img.height;
                 const ctx = canvas.getContext('2d', { willReadFrequently: true });
                 ctx.drawImage(img, 0, 0);
                 const map = window.fleetDashboard.map;
                 const rect = map.canvas.getBoundingClientRect();
                 const k = img.width / window.innerWidth;
                 const colours = points.map(([x, y]) => {
                     const [sx, sy] = map.toScreen(x, y);
                     const px = Math.round((rect.left + sx) * k);
                     const py = Math.round((rect.top + sy) * k);
                     const d = ctx.getImageData(px - 1, py - 1, 3, 3).data;
                     const sum = [0, 0, 0];
                     for (let i = 0; i < d.length; i += 4) for (let c = 0; c < 3; c++) sum[c] += d[i + c];
                     return sum.map((v) => v / 9);
                 });
                 const hex = (c) => [1, 3, 5].map((i) => parseInt(c.slice(i, i + 2), 16));
                 const named = { floor: hex(m.FIELD_FILL), obstacle: hex(m.OBSTACLE_COLOR),
                                 keepout: hex(m.KEEPOUT_COLOR), speed: hex(m.SPEED_ZONE_COLOR) };
                 return { colours, named };
             });",
            vec![json!(png), json!(points)],
        )
        .await?;
    let colours: Vec<[f64; 3]> = serde_json::from_value(seen["colours"].clone())
        .with_context(|| format!("screen colours: {seen}"))?;
    let named: BTreeMap<String, [f64; 3]> = serde_json::from_value(seen["named"].clone())
        .with_context(|| format!("the page's colours: {seen}"))?;
    Ok((colours, named))
}

/// The largest difference of one channel between two colours.
fn colour_distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|c| (a[c] - b[c]).abs()).fold(0.0, f64::max)
}

/// The centre of a polygon's bounding box (every area of the warehouse is a rectangle).
fn box_centre(polygon: &Value) -> anyhow::Result<(f64, f64)> {
    let points: Vec<[f64; 2]> = serde_json::from_value(polygon.clone())?;
    anyhow::ensure!(points.len() >= 3, "not a polygon: {polygon}");
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &points {
        for axis in 0..2 {
            lo[axis] = lo[axis].min(p[axis]);
            hi[axis] = hi[axis].max(p[axis]);
        }
    }
    Ok(((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0))
}

async fn site_map(dashboard: &mut Dashboard) -> anyhow::Result<()> {
    let slow = RobotConfig { max_speed_m_per_s: Some(0.3), ..RobotConfig::default() };
    for (id, (x_m, y_m)) in SITE_ROBOTS {
        let robot = if id == "r0" { slow.clone() } else { RobotConfig::default() };
        dashboard.fleet.spawn_with(id, Pose2::new(x_m, y_m, 0.0), robot).await?;
    }
    for (id, _) in SITE_ROBOTS {
        dashboard.fleet.wait_state(id, "online", Duration::from_secs(10)).await?;
    }
    dashboard.n_robots = SITE_ROBOTS.len();
    dashboard.load().await?;
    let Dashboard { fleet, browser, started, .. } = dashboard;
    let browser: &Browser = browser;
    assert_clean_log(browser.log().await?, "after the page loaded")?;
    check_eq("the probe", browser.script(MAP_PROBE, Vec::new()).await?, json!(true))?;

    // ---- the site, from GET /api/site, fitted --------------------------------------------
    let reply = fleet.api.get("/api/site").await?;
    check_eq("GET /api/site", reply.status, 200)?;
    let site = reply.body;
    let obstacles = site["obstacles"].as_array().cloned().unwrap_or_default();
    let keepout = site["keepout"].as_array().cloned().unwrap_or_default();
    let speed_zones = site["speed_zones"].as_array().cloned().unwrap_or_default();
    check_eq("the warehouse's obstacles", obstacles.len(), 14)?;
    let script = format!(
        "const s = window.fleetDashboard.store.site;
         return !!s && s.obstacles.length === {} && s.keepout.length === {} && s.speedZones.length === {};",
        obstacles.len(),
        keepout.len(),
        speed_zones.len()
    );
    browser.wait_script(Duration::from_secs(5), "the page has the site", &script).await?;
    let field = browser.script("return window.fleetDashboard.store.field;", Vec::new()).await?;
    check_eq(
        "the page's field",
        (field["width_m"].as_f64(), field["height_m"].as_f64()),
        (Some(30.0), Some(20.0)),
    )?;
    // The fitted view holds the whole site (aim_at fails for a point off the map).
    let low = aim_at(browser, 0.0, 0.0).await?;
    aim_at(browser, 30.0, 20.0).await?;
    for what in [".lg-obstacle", ".lg-keepout", ".lg-speed"] {
        let shown = browser
            .script(
                "return getComputedStyle(document.querySelector(arguments[0])).display !== 'none';",
                vec![json!(what)],
            )
            .await?;
        check_eq(&format!("the legend's {what}"), shown, json!(true))?;
    }
    step(
        started,
        &format!("site {} fitted at {:.1} px/m, legend with its areas", site["name"], low.px_per_m),
    );

    // ---- its areas on screen, where the site says ------------------------------------------
    let mut points = Vec::new();
    let mut expected = Vec::new();
    for obstacle in &obstacles {
        points.push(box_centre(&obstacle["polygon"])?);
        expected.push(("obstacle", obstacle["name"].as_str().unwrap_or_default().to_owned()));
    }
    // Aisles: between shelf-A2 and shelf-A3, between shelf-B4 and shelf-B5, the cross-aisle
    // between the pillars (off the floor grid's lines).
    for (i, at) in [(8.25, 7.4), (21.25, 12.6), (14.55, 10.05)].into_iter().enumerate() {
        points.push(at);
        expected.push(("floor", format!("aisle {i}")));
    }
    for zone in &keepout {
        points.push(box_centre(&zone["polygon"])?);
        expected.push(("keepout", zone["name"].as_str().unwrap_or_default().to_owned()));
    }
    // aisle-A1 (3–13 × 4–5.6 m), away from its label in the middle.
    points.push((5.0, 4.4));
    expected.push(("speed", "aisle-A1".to_owned()));
    let (colours, named) = screen_colours(browser, &points).await?;
    let mut faults = Vec::new();
    for ((&(x, y), (kind, name)), colour) in points.iter().zip(&expected).zip(&colours) {
        let [r, g, b] = *colour;
        let fine = match *kind {
            "obstacle" => colour_distance(*colour, named["obstacle"]) <= 12.0,
            "floor" => colour_distance(*colour, named["floor"]) <= 16.0,
            // Translucent red (and its hatching) over the floor.
            "keepout" => r - g.max(b) >= 30.0,
            // Translucent amber over the floor.
            _ => r - b >= 20.0 && g - b >= 10.0,
        };
        if !fine {
            faults.push(format!("{kind} {name} at ({x}, {y}): rgb {colour:?}"));
        }
    }
    anyhow::ensure!(
        faults.is_empty(),
        "the screen is not what the site says (page colours {named:?}):\n{}",
        faults.join("\n")
    );
    let shot = Path::new(env!("CARGO_MANIFEST_DIR")).join("artifacts/dashboard-warehouse.png");
    save_png(&browser.screenshot().await?, &[&shot])?;
    step(
        started,
        &format!(
            "on screen: {} obstacles in their colour, 3 aisles of floor, {} keepout zones red, the speed zone amber",
            obstacles.len(),
            keepout.len()
        ),
    );

    // ---- the cursor over a shelf names it ---------------------------------------------------
    let over = aim_at(browser, THROUGH_SHELF_M.0, THROUGH_SHELF_M.1).await?;
    browser.move_mouse("#map", over.dx_px, over.dy_px).await?;
    browser.wait_text("#cursor-site", "obstacle shelf-A1", Duration::from_secs(2)).await?;

    // ---- a goal behind two shelves: drawn along the planned route ------------------------
    browser.click(&row("r0")).await?;
    browser.wait_text("#selected-robot", "r0", Duration::from_secs(2)).await?;
    let target = aim_at(browser, BEHIND_SHELVES_M.0, BEHIND_SHELVES_M.1).await?;
    browser.click_at("#map", target.dx_px, target.dy_px).await?;
    wait_goal(fleet, "r0", Duration::from_secs(5), "active", |goal| {
        goal.state == GoalState::Active
    })
    .await?;
    browser
        .wait_script(
            Duration::from_secs(10),
            "the map draws r0's route",
            "return Number(document.getElementById('map').dataset.routePoints || 0) >= 2;",
        )
        .await?;
    let view = fleet.api.get("/api/robots/r0").await?.body;
    let route: Vec<[f64; 2]> = serde_json::from_value(view["route"].clone())
        .with_context(|| format!("r0's route in GET /api/robots/r0: {view}"))?;
    let last = route.last().copied().context("the coordinator has no route for r0")?;
    anyhow::ensure!(
        (last[0] - target.x_m).hypot(last[1] - target.y_m) <= 0.05,
        "r0's route ends at {last:?}, not at its target ({:.3}, {:.3})",
        target.x_m,
        target.y_m
    );
    let drawn = probe(browser, "routeInk('r0', 0.3)", Vec::new()).await?;
    let legs = drawn["legs"].as_array().cloned().unwrap_or_default();
    let page_route = drawn["route"].as_array().map(Vec::len).unwrap_or(0);
    anyhow::ensure!(page_route >= 2 && !legs.is_empty(), "the page's route of r0: {drawn}");
    let bare: Vec<&Value> = legs.iter().filter(|leg| leg["ink"].as_u64() == Some(0)).collect();
    anyhow::ensure!(
        bare.is_empty(),
        "legs of r0's route drawn without goal-coloured pixels: {bare:?} (route {drawn})"
    );
    let straight = colour_pixels(browser, "goal", THROUGH_SHELF_M, 0.3).await?;
    check_eq("goal-coloured pixels on the straight line through shelf-A1", straight, 0)?;
    let shot_route =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("artifacts/dashboard-warehouse-route.png");
    save_png(&browser.screenshot().await?, &[&shot_route])?;
    step(
        started,
        &format!(
            "goal behind two shelves: the coordinator's route of {} points, {} legs drawn in the goal colour, none through the shelf",
            route.len(),
            legs.len()
        ),
    );
    browser.click("#cancel-goal").await?;
    wait_goal(fleet, "r0", Duration::from_secs(5), "canceled", |goal| goal.state.is_terminal())
        .await?;
    browser.press_key(ESCAPE).await?;

    // ---- a contact with a shelf: flashed, and named ----------------------------------------
    // r1 is held where it stands (as in the contact test above), then pushed +Y into shelf-B1
    // straight over zenoh.
    let released = fleet.api.delete("/api/robots/r1/parking").await?;
    check_eq("holding r1 where it stands", released.status, 200)?;
    let r1 = fleet.truth("r1").context("r1 has no truth")?;
    let contact_at = (r1.x_m, 3.0);
    check_eq(
        "flash pixels before the contact",
        colour_pixels(browser, "flash", contact_at, 0.7).await?,
        0,
    )?;
    let session = fleet.net.client().await?;
    let stream =
        GoalStream::start(session, RobotId::new("r1")?, floor_goal(0.0, 0.25, 0.0), GOAL_PERIOD);
    let flash = wait_pixels(
        Duration::from_secs(8),
        "a contact flash at shelf-B1",
        || colour_pixels(browser, "flash", contact_at, 0.7),
        |n| n >= 40,
    )
    .await;
    let stopped = stream.stop().await;
    let flash = flash?;
    stopped?;
    let contacts = fleet.api.robot("r1").await?.contacts;
    anyhow::ensure!(
        contacts >= 1,
        "the map flashed, but the coordinator counts {contacts} contacts of r1"
    );
    let tooltip = browser
        .wait_script(
            Duration::from_secs(3),
            "r1's hits cell names shelf-B1",
            &format!(
                "const td = document.querySelector('{}');
                 return td && td.title.includes('obstacle shelf-B1') ? td.title : false;",
                cell("r1", "contacts")
            ),
        )
        .await?;
    browser.click(&row("r1")).await?;
    browser.wait_text("#selected-robot", "r1", Duration::from_secs(2)).await?;
    let panel = browser
        .wait_text_where("#sel-contacts", Duration::from_secs(2), "names shelf-B1", |text| {
            text.contains("last with obstacle shelf-B1")
        })
        .await?;
    step(
        started,
        &format!("r1 pushed into shelf-B1: a {flash} px flash; table {tooltip}; panel {panel:?}"),
    );
    assert_clean_log(browser.log().await?, "at the end")?;
    Ok(())
}

/// Clicks robot `id`'s row of a long table: scrolled to the middle of the table's panel
/// first (WebDriver would scroll it to the top, under the table's sticky header).
async fn click_row(browser: &Browser, id: &str) -> anyhow::Result<()> {
    browser
        .script(
            "document.querySelector(arguments[0]).scrollIntoView({ block: 'center' }); return true;",
            vec![json!(row(id))],
        )
        .await?;
    browser.click(&row(id)).await
}

/// A box in the map canvas's CSS pixels, with what it is.
#[derive(Debug, Clone, PartialEq)]
struct Bbox {
    what: String,
    x: f64,
    y: f64,
    w: f64,
    h: f64,
}

impl Bbox {
    fn from_json(value: &Value, what: String) -> anyhow::Result<Bbox> {
        let number =
            |key: &str| value[key].as_f64().with_context(|| format!("no {key} in the box {value}"));
        Ok(Bbox { what, x: number("x")?, y: number("y")?, w: number("w")?, h: number("h")? })
    }

    /// Whether the two boxes share some area (touching edges do not).
    fn overlaps(&self, other: &Bbox) -> bool {
        self.x < other.x + other.w
            && other.x < self.x + self.w
            && self.y < other.y + other.h
            && other.y < self.y + self.h
    }

    fn is_empty(&self) -> bool {
        !(self.w > 0.0 && self.h > 0.0)
    }
}

impl std::fmt::Display for Bbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} [{:.1}, {:.1} {:.1}×{:.1}]", self.what, self.x, self.y, self.w, self.h)
    }
}

/// The legend and the scale bar (their elements, in the map panel), after the next frame:
/// both shown, inside the panel, not overlapping, and the bar to scale (the centres of
/// its end ticks `data-metres` × the map's px/m apart). Returns a summary.
async fn check_footer(browser: &Browser, when: &str) -> anyhow::Result<String> {
    let seen = browser
        .script(
            "return new Promise((resolve) => requestAnimationFrame(() => requestAnimationFrame(() => {
                 const panel = document.querySelector('.map-panel').getBoundingClientRect();
                 const rel = (el) => { const r = el.getBoundingClientRect();
                     return { x: r.left - panel.left, y: r.top - panel.top, w: r.width, h: r.height }; };
                 const scale = document.getElementById('map-scale');
                 resolve({ legend: rel(document.getElementById('map-legend')), scale: rel(scale),
                           bar: scale.querySelector('.map-scale-bar').getBoundingClientRect().width,
                           metres: Number(scale.dataset.metres), label: scale.textContent,
                           px_per_m: window.fleetDashboard.map.scale,
                           panel: { x: 0, y: 0, w: panel.width, h: panel.height } });
             })));",
            Vec::new(),
        )
        .await?;
    let legend = Bbox::from_json(&seen["legend"], "legend".into())?;
    let scale = Bbox::from_json(&seen["scale"], "scale bar".into())?;
    let panel = Bbox::from_json(&seen["panel"], "map panel".into())?;
    for part in [&legend, &scale] {
        anyhow::ensure!(!part.is_empty(), "{when}: the {} is not shown: {part}", part.what);
        anyhow::ensure!(
            part.x >= panel.x
                && part.y >= panel.y
                && part.x + part.w <= panel.x + panel.w
                && part.y + part.h <= panel.y + panel.h,
            "{when}: the {} sticks out of the map panel: {part} in {panel}",
            part.what
        );
    }
    anyhow::ensure!(
        !legend.overlaps(&scale),
        "{when}: the legend {legend} covers the scale bar {scale}"
    );
    let number = |key: &str| seen[key].as_f64().with_context(|| format!("{key}: {seen}"));
    let (bar_px, metres, px_per_m) = (number("bar")?, number("metres")?, number("px_per_m")?);
    // The bar's two 2 px end ticks are its borders: their centres are 2 px less apart.
    let drawn_px = bar_px - 2.0;
    anyhow::ensure!(
        (drawn_px - metres * px_per_m).abs() <= 1.0,
        "{when}: the scale bar says {metres} m ({:?}) over {drawn_px} px; at {px_per_m:.2} px/m \
         that is {:.1} px",
        seen["label"],
        metres * px_per_m
    );
    Ok(format!("{legend}, {scale} ({metres} m = {drawn_px} px)"))
}

/// What [`check_labels`] found.
#[derive(Debug, Clone, Copy)]
struct LabelCounts {
    /// Robots with their id drawn.
    ids: usize,
    /// Robots with their odometry error (Δ) drawn.
    errs: usize,
    /// The map's zoom, px per m.
    px_per_m: f64,
}

impl std::fmt::Display for LabelCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ids and {} Δ drawn at {:.1} px/m, none overlapping",
            self.ids, self.errs, self.px_per_m
        )
    }
}

/// Reads the labels the map drew in its last frame (after the next two), and fails if any
/// two overlap, if one covers the legend or the scale bar (their elements' boxes, read here),
/// an axis origin mark (the map's boxes of the arrows and the origin's tick label) or the
/// square of ±[`ORIGIN_CLEAR_PX`] around the floor origin's pixel, or sticks out of the
/// canvas, or if robot `selected` has no id label or (it has a ground truth) no Δ label.
async fn check_labels(
    browser: &Browser,
    when: &str,
    selected: &str,
) -> anyhow::Result<LabelCounts> {
    let seen = browser
        .script(
            "return new Promise((resolve) => requestAnimationFrame(() => requestAnimationFrame(() => {
                 const map = window.fleetDashboard.map;
                 const c = map.canvas.getBoundingClientRect();
                 const rel = (el) => { const r = el.getBoundingClientRect();
                     return { x: r.left - c.left, y: r.top - c.top, w: r.width, h: r.height }; };
                 const [ox, oy] = map.toScreen(0, 0);
                 resolve({ ...map.labelLayout(), legend: rel(document.getElementById('map-legend')),
                           scale: rel(document.getElementById('map-scale')), origin: [ox, oy],
                           canvas: { x: 0, y: 0, w: c.width, h: c.height }, px_per_m: map.scale });
             })));",
            Vec::new(),
        )
        .await?;
    let mut labels = Vec::new();
    for label in seen["labels"].as_array().with_context(|| format!("no labels: {seen}"))? {
        let what = format!(
            "{} {}",
            label["id"].as_str().unwrap_or("?"),
            if label["kind"] == "err" { "Δ" } else { "id" }
        );
        labels.push(Bbox::from_json(label, what)?);
    }
    let mut clear = vec![
        Bbox::from_json(&seen["legend"], "the legend".into())?,
        Bbox::from_json(&seen["scale"], "the scale bar".into())?,
    ];
    let (ox, oy) = (
        seen["origin"][0].as_f64().context("no origin")?,
        seen["origin"][1].as_f64().context("no origin")?,
    );
    clear.push(Bbox {
        what: "the floor origin".into(),
        x: ox - ORIGIN_CLEAR_PX,
        y: oy - ORIGIN_CLEAR_PX,
        w: 2.0 * ORIGIN_CLEAR_PX,
        h: 2.0 * ORIGIN_CLEAR_PX,
    });
    let mut origin_marks = 0;
    for mark in seen["keepClear"].as_array().context("no keepClear")? {
        let what = mark["what"].as_str().unwrap_or_default();
        if what.starts_with("origin") {
            origin_marks += 1;
            clear.push(Bbox::from_json(mark, format!("the axis mark {what}"))?);
        }
    }
    // The origin marks are on screen at every view the test takes (the field fits).
    check_eq(&format!("{when}: origin marks the map keeps clear"), origin_marks, 3)?;
    let canvas = Bbox::from_json(&seen["canvas"], "the canvas".into())?;

    let mut faults = Vec::new();
    for (i, a) in labels.iter().enumerate() {
        for b in &labels[i + 1..] {
            if a.overlaps(b) {
                faults.push(format!("{a} overlaps {b}"));
            }
        }
        for b in &clear {
            if a.overlaps(b) {
                faults.push(format!("{a} covers {b}"));
            }
        }
        if a.x < 0.0 || a.y < 0.0 || a.x + a.w > canvas.w || a.y + a.h > canvas.h {
            faults.push(format!("{a} sticks out of the canvas {canvas}"));
        }
    }
    let shown = faults.len().min(12);
    anyhow::ensure!(
        faults.is_empty(),
        "{when}: {} faults among {} labels, e.g.\n{}",
        faults.len(),
        labels.len(),
        faults[..shown].join("\n")
    );
    let count = |kind: &str| labels.iter().filter(|l| l.what.ends_with(kind)).count();
    let has = |what: String| labels.iter().any(|l| l.what == what);
    anyhow::ensure!(
        has(format!("{selected} id")),
        "{when}: the selected robot {selected} has no id label"
    );
    let truth = browser
        .script(
            "return !!window.fleetDashboard.store.robots.get(arguments[0])?.truth;",
            vec![json!(selected)],
        )
        .await?;
    if truth == json!(true) {
        anyhow::ensure!(
            has(format!("{selected} Δ")),
            "{when}: the selected robot {selected} has no Δ label"
        );
    }
    Ok(LabelCounts {
        ids: count(" id"),
        errs: count(" Δ"),
        px_per_m: seen["px_per_m"].as_f64().unwrap_or(f64::NAN),
    })
}

/// The centre of the test field, m.
const FIELD_CENTRE_M: f64 = tests::fleet::FIELD_M / 2.0;

/// The fleet, the browser, and a clock for the step log.
struct Dashboard {
    fleet: TestFleet,
    browser: Browser,
    started: Instant,
    /// Robots in the fleet, `r0 … r{n−1}`.
    n_robots: usize,
}

impl Dashboard {
    /// Starts the fleet of [`N_ROBOTS`] and the browser at [`VIEWPORT`]; `None` when the
    /// browser is missing (skip).
    async fn open(test_name: &str, options: FleetOptions) -> anyhow::Result<Option<Dashboard>> {
        Self::open_with(test_name, N_ROBOTS, VIEWPORT, options).await
    }

    /// As [`Dashboard::open`] with `n_robots` robots and a window of `viewport`.
    async fn open_with(
        test_name: &str,
        n_robots: usize,
        viewport: Viewport,
        options: FleetOptions,
    ) -> anyhow::Result<Option<Dashboard>> {
        if !browser_available(test_name)? {
            return Ok(None);
        }
        let started = Instant::now();
        let fleet = TestFleet::start_with(n_robots, options).await?;
        let browser = match Browser::launch(viewport).await {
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
        step(&started, &format!("fleet of {n_robots} and Chromium started"));
        Ok(Some(Dashboard { fleet, browser, started, n_robots }))
    }

    /// Opens the page and waits until it is connected and shows every robot online.
    async fn load(&self) -> anyhow::Result<()> {
        let url = format!("http://{}/", self.fleet.http_addr);
        self.browser.goto(&url).await?;
        self.browser.wait_text("#connection", "connected", Duration::from_secs(10)).await?;
        wait_rows_online(&self.browser, self.n_robots).await?;
        let ids = self
            .browser
            .script(
                "return [...document.querySelectorAll(arguments[0])]
                     .map((tr) => tr.getAttribute('data-robot-id'));",
                vec![json!(ROWS)],
            )
            .await?;
        let expected: Vec<String> = (0..self.n_robots).map(|idx| format!("r{idx}")).collect();
        check_eq("the rows' robot ids", ids, json!(expected))?;
        check_eq(
            "elements with data-robot-id",
            self.browser.count("[data-robot-id]").await?,
            self.n_robots,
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

async fn wait_rows_online(browser: &Browser, n_robots: usize) -> anyhow::Result<()> {
    let script = format!(
        "const rows = document.querySelectorAll('{ROWS}');
         return rows.length === {n_robots}
             && [...rows].every((tr) => tr.querySelector('.c-state').textContent === 'online');"
    );
    let what = format!("{n_robots} robot rows, all online");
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
