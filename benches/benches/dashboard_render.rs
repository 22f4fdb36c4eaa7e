//! The dashboard against the real coordinator: 100 simulated robots at 40 Hz, every one
//! driving to point-to-point goals, shown in headless Chromium.
//!
//! Prints, per window of the page's life:
//! - the frame rate, from a `requestAnimationFrame` probe running beside the page's own loop,
//!   with the frame interval's p50, p99 and maximum, and the frames that took longer than
//!   1.5 of the blank page's median interval (dropped frames);
//! - the renderer's main-thread busy time (DevTools `Performance.getMetrics` `TaskDuration`),
//!   the share of each second the page's scripts, style, layout and paint took;
//! - the JS heap after a forced garbage collection (`Runtime.getHeapUsage`), the DOM node
//!   count after it, and the map's cached bitmaps, whose trends show whether memory stays
//!   flat;
//! - what the page was fed: WebSocket messages and kB per second.
//!
//! Issue 5's targets: 60 fps with 100 robots at 40 Hz, and memory flat over a session.
//! Headless Chromium paints in software here, and the host is shared, so the frame rate is
//! judged as a ratio in one run: the dashboard's median window against a blank page's
//! frame rate in the same browser, measured first. Memory is flat when the median heap of
//! the last third of the windows is within 10 % (or 0.5 MB) of the first third's, and the
//! DOM does not grow. The WebSocket feed (messages and kB per second) and the map's bitmap
//! caches are printed beside them, to tell a busier host or feed from a slower page.
//!
//! `DASHBOARD_BENCH_S` sets the measured time (default 60 s; 600 for the 10-minute session),
//! `DASHBOARD_BENCH_ROBOTS` the fleet size (default 100). `DASHBOARD_BENCH_PROFILE=1` adds a
//! DevTools CPU profile of one more window and prints the functions with the most self
//! time. `DASHBOARD_BENCH_HEAP_SITES=1` samples allocations over the measured windows and
//! prints where the memory still live at the end was allocated (a leak shows up there).
//! `DASHBOARD_BENCH_LAYERS_OFF=goals,ghosts` turns those map layers off (`trails`,
//! `goals`, `ghosts`, `robots`, `labels`), to tell what each costs. Without Chromium it prints `SKIPPED` and exits 0.

use std::time::{Duration, Instant};

use anyhow::Context;
use benches::percentile;
use proto::{FieldInfo, FleetSnapshot};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};
use tests::browser::{Browser, Viewport, browser_available};
use tests::fleet::{Api, TestFleet};

/// Measured windows last this long.
const WINDOW: Duration = Duration::from_secs(10);
/// The blank page's frame rate is measured over this.
const REFERENCE_WINDOW: Duration = Duration::from_secs(5);
/// The page runs this long after it shows every robot, before the first window.
const WARM_UP: Duration = Duration::from_secs(5);
/// Each robot gets a new goal this often (preempting the last), so that all keep moving.
const GOAL_PERIOD: Duration = Duration::from_secs(3);
/// A laptop-sized window.
const VIEWPORT: Viewport = Viewport { width_px: 1366, height_px: 768 };
/// Goals stay this far inside the coordinator's field, m.
const FIELD_MARGIN_M: f64 = 0.4;
/// A frame interval beyond this many blank-page median intervals is a dropped frame.
const DROPPED_FACTOR: f64 = 1.5;
/// Frame-rate verdict: the dashboard keeps at least this share of the blank page's rate.
const FPS_RATIO_TARGET: f64 = 0.95;
/// Memory verdict: the heap may grow by this share, or by [`HEAP_SLACK_MB`].
const HEAP_GROWTH_TARGET: f64 = 0.10;
const HEAP_SLACK_MB: f64 = 0.5;

/// Installs (or restarts) the frame probe: a `requestAnimationFrame` loop recording each
/// frame's timestamp, and a long-task observer.
const PROBE_INSTALL: &str = r#"
    const probe = window.__frameProbe
        || (window.__frameProbe = { frames: [], longTasks: [], messages: {} });
    if (!probe.running) {
        probe.running = true;
        const frame = (t) => { probe.frames.push(t); requestAnimationFrame(frame); };
        requestAnimationFrame(frame);
        try {
            new PerformanceObserver((list) => {
                for (const entry of list.getEntries()) probe.longTasks.push(entry.duration);
            }).observe({ type: 'longtask' });
        } catch (_) { /* no long-task timing: the count stays 0 */ }
    }
    // What the page is fed: WebSocket messages and bytes, by type, on the page's socket.
    const ws = window.fleetDashboard?.socket?.ws;
    if (ws && probe.ws !== ws) {
        probe.ws = ws;
        ws.addEventListener('message', (ev) => {
            const text = typeof ev.data === 'string' ? ev.data : '';
            const type = (text.match(/"type"\s*:\s*"([^"]*)"/) || [])[1] || '?';
            const seen = probe.messages[type] || (probe.messages[type] = { n: 0, bytes: 0 });
            seen.n += 1;
            seen.bytes += text.length;
        });
    }
    probe.frames = [];
    probe.longTasks = [];
    probe.messages = {};
    return true;
"#;

/// The map's bitmap caches, sprites and labels: bounded caches that fill as robots turn
/// and their labels change, so that heap growth can be told from a leak.
const CACHED_BITMAPS: &str = r"
    const map = window.fleetDashboard.map;
    return [map.sprites.size, map.labels.size];
";

/// Hands over what the probe recorded since the last call, and clears it.
const PROBE_TAKE: &str = r"
    const probe = window.__frameProbe;
    const taken = { frames: probe.frames, longTasks: probe.longTasks, messages: probe.messages };
    probe.frames = [];
    probe.longTasks = [];
    probe.messages = {};
    return taken;
";

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> anyhow::Result<T> {
    match std::env::var(name) {
        Ok(text) => {
            text.trim().parse().map_err(|_| anyhow::anyhow!("{name}={text:?}: not a number"))
        }
        Err(_) => Ok(default),
    }
}

/// Frame statistics of one window, from the probe's timestamps (ms).
#[derive(Debug, Clone, Copy)]
struct Frames {
    fps: f64,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    dropped: usize,
    long_tasks: usize,
    /// WebSocket messages received in the window, and their characters.
    messages: u64,
    message_chars: u64,
}

fn frames_of(taken: &Value, dropped_over_ms: f64) -> anyhow::Result<Frames> {
    let stamps: Vec<f64> = taken["frames"]
        .as_array()
        .context("probe frames")?
        .iter()
        .filter_map(Value::as_f64)
        .collect();
    anyhow::ensure!(stamps.len() >= 3, "only {} frames in a window", stamps.len());
    let mut intervals: Vec<f64> = stamps.windows(2).map(|pair| pair[1] - pair[0]).collect();
    let span_ms = stamps[stamps.len() - 1] - stamps[0];
    intervals.sort_by(f64::total_cmp);
    Ok(Frames {
        fps: intervals.len() as f64 / span_ms * 1e3,
        p50_ms: percentile(&intervals, 0.5),
        p99_ms: percentile(&intervals, 0.99),
        max_ms: intervals[intervals.len() - 1],
        dropped: intervals.iter().filter(|ms| **ms > dropped_over_ms).count(),
        long_tasks: taken["longTasks"].as_array().map_or(0, Vec::len),
        messages: taken["messages"]
            .as_object()
            .map_or(0, |by_type| by_type.values().filter_map(|seen| seen["n"].as_u64()).sum()),
        message_chars: taken["messages"]
            .as_object()
            .map_or(0, |by_type| by_type.values().filter_map(|seen| seen["bytes"].as_u64()).sum()),
    })
}

/// The probe's frames over `window`.
async fn measure_frames(
    browser: &Browser,
    window: Duration,
    dropped_over_ms: f64,
) -> anyhow::Result<Frames> {
    browser.script(PROBE_INSTALL, Vec::new()).await?;
    tokio::time::sleep(window).await;
    let taken = browser.script(PROBE_TAKE, Vec::new()).await?;
    frames_of(&taken, dropped_over_ms)
}

/// The DevTools performance metrics this bench reads: the renderer main thread's cumulative
/// busy time (all tasks, and its script, style and layout parts), s, and the DOM size.
#[derive(Debug, Clone, Copy, Default)]
struct Metrics {
    task_s: f64,
    script_s: f64,
    style_s: f64,
    layout_s: f64,
    nodes: f64,
}

async fn metrics(browser: &Browser) -> anyhow::Result<Metrics> {
    let reply = browser.cdp("Performance.getMetrics", json!({})).await?;
    let all = reply["metrics"].as_array().with_context(|| format!("no metrics in {reply}"))?;
    let metric = |name: &str| {
        all.iter()
            .find(|m| m["name"] == name)
            .and_then(|m| m["value"].as_f64())
            .with_context(|| format!("no metric {name} in {reply}"))
    };
    Ok(Metrics {
        task_s: metric("TaskDuration")?,
        script_s: metric("ScriptDuration")?,
        style_s: metric("RecalcStyleDuration")?,
        layout_s: metric("LayoutDuration")?,
        nodes: metric("Nodes")?,
    })
}

/// The JS heap in use after a full garbage collection, MB.
async fn heap_after_gc_mb(browser: &Browser) -> anyhow::Result<f64> {
    browser.cdp("HeapProfiler.collectGarbage", json!({})).await?;
    let usage = browser.cdp("Runtime.getHeapUsage", json!({})).await?;
    let used_bytes = usage["usedSize"].as_f64().with_context(|| format!("heap usage: {usage}"))?;
    Ok(used_bytes / 1e6)
}

/// Every `GOAL_PERIOD`, a fresh random goal for every robot, until cancelled. A target the
/// coordinator refuses because it overlaps another active goal's target footprint (409
/// `target_conflict`) is skipped: that robot keeps its last goal until the next round.
async fn drive_goals(
    api: Api,
    ids: Vec<String>,
    field: FieldInfo,
    mut rng: ChaCha8Rng,
) -> anyhow::Result<()> {
    let mut ticker = tokio::time::interval(GOAL_PERIOD);
    loop {
        ticker.tick().await;
        for id in &ids {
            let goal = json!({
                "x_m": rng.random_range(FIELD_MARGIN_M..field.width_m - FIELD_MARGIN_M),
                "y_m": rng.random_range(FIELD_MARGIN_M..field.height_m - FIELD_MARGIN_M),
                "heading_rad": rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
            });
            let reply = api.post(&format!("/api/robots/{id}/goal"), &goal).await?;
            let conflict = reply.status == 409 && reply.body["error"] == "target_conflict";
            anyhow::ensure!(
                reply.status == 202 || conflict,
                "goal for {id} refused: {} {}",
                reply.status,
                reply.body
            );
        }
    }
}

/// A DevTools profile node's function, as `name file:line` (just `name` for native code).
fn frame_name(node: &Value) -> String {
    let frame = &node["callFrame"];
    let function =
        frame["functionName"].as_str().filter(|f| !f.is_empty()).unwrap_or("(anonymous)");
    let url = frame["url"].as_str().unwrap_or("");
    let file = url.rsplit('/').next().unwrap_or(url);
    if file.is_empty() {
        function.to_owned()
    } else {
        format!("{function} {file}:{}", frame["lineNumber"].as_i64().unwrap_or(0) + 1)
    }
}

/// A DevTools CPU profile of the page over one window: the functions with the most self
/// time, and what share of the sampled time went to idle, GC and the rest of the engine.
async fn print_profile(browser: &Browser) -> anyhow::Result<()> {
    browser.cdp("Profiler.enable", json!({})).await?;
    browser.cdp("Profiler.setSamplingInterval", json!({ "interval": 200 })).await?;
    browser.cdp("Profiler.start", json!({})).await?;
    tokio::time::sleep(WINDOW).await;
    let profile = browser.cdp("Profiler.stop", json!({})).await?;
    let profile = &profile["profile"];
    let nodes = profile["nodes"].as_array().context("profile nodes")?;
    let names: std::collections::HashMap<i64, String> =
        nodes.iter().filter_map(|node| Some((node["id"].as_i64()?, frame_name(node)))).collect();
    let samples = profile["samples"].as_array().context("profile samples")?;
    let deltas = profile["timeDeltas"].as_array().context("profile time deltas")?;
    let mut self_us: std::collections::HashMap<&str, f64> = std::collections::HashMap::new();
    // A sample's delta is the time since the previous sample: it belongs to the previous one.
    for (sample, delta) in samples.iter().zip(deltas.iter().skip(1)) {
        let name = sample.as_i64().and_then(|id| names.get(&id)).map_or("?", String::as_str);
        *self_us.entry(name).or_default() += delta.as_f64().unwrap_or(0.0);
    }
    let total_us: f64 = self_us.values().sum();
    let mut ranked: Vec<(&str, f64)> = self_us.into_iter().collect();
    ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
    println!("  CPU profile of one more window ({:.1} s sampled), self time:", total_us / 1e6);
    for (name, us) in ranked.iter().take(20) {
        println!("    {:>5.1} %  {name}", us / total_us * 100.0);
    }
    browser.cdp("Profiler.disable", json!({})).await?;
    Ok(())
}

/// Where the sampled memory that is still live was allocated: the sampling heap profile's
/// sites with the most retained bytes (their own frame and its caller).
async fn print_heap_sites(browser: &Browser) -> anyhow::Result<()> {
    browser.cdp("HeapProfiler.collectGarbage", json!({})).await?;
    let reply = browser.cdp("HeapProfiler.getSamplingProfile", json!({})).await?;
    browser.cdp("HeapProfiler.stopSampling", json!({})).await?;
    fn walk(node: &Value, caller: &str, sites: &mut Vec<(f64, String)>) {
        let name = frame_name(node);
        let self_bytes = node["selfSize"].as_f64().unwrap_or(0.0);
        if self_bytes > 0.0 {
            sites.push((self_bytes, format!("{name}  ← {caller}")));
        }
        for child in node["children"].as_array().into_iter().flatten() {
            walk(child, &name, sites);
        }
    }
    let mut sites = Vec::new();
    walk(&reply["profile"]["head"], "", &mut sites);
    sites.sort_by(|a, b| b.0.total_cmp(&a.0));
    let total: f64 = sites.iter().map(|site| site.0).sum();
    println!(
        "  live memory allocated during the windows (sampled, after GC): {:.1} kB; top sites:",
        total / 1e3
    );
    for (bytes, site) in sites.iter().take(15) {
        println!("    {:>8.1} kB  {site}", bytes / 1e3);
    }
    Ok(())
}

struct Window {
    frames: Frames,
    heap_mb: f64,
    nodes: f64,
}

async fn run(measured: Duration, n_robots: usize) -> anyhow::Result<()> {
    let started = Instant::now();
    let fleet = TestFleet::start(n_robots).await?;
    let browser = Browser::launch(VIEWPORT).await?;
    let outcome = measure(&fleet, &browser, measured, n_robots).await;
    let closed = browser.close().await;
    let stopped = fleet.stop().await;
    println!("\ntotal bench time {:.0} s", started.elapsed().as_secs_f64());
    outcome.and(closed).and(stopped)
}

async fn measure(
    fleet: &TestFleet,
    browser: &Browser,
    measured: Duration,
    n_robots: usize,
) -> anyhow::Result<()> {
    browser.goto("data:text/html,<title>blank</title><body></body>").await?;
    let blank = measure_frames(browser, REFERENCE_WINDOW, f64::INFINITY).await?;
    let dropped_over_ms = DROPPED_FACTOR * blank.p50_ms;
    println!(
        "  blank page, same browser: {:.1} fps, frame interval p50 {:.1} ms (a frame over {:.1} ms counts as dropped)",
        blank.fps, blank.p50_ms, dropped_over_ms
    );

    browser.goto(&format!("http://{}/", fleet.http_addr)).await?;
    browser.wait_text("#connection", "connected", Duration::from_secs(10)).await?;
    let all_rows =
        format!("return document.querySelectorAll('tr[data-robot-id]').length === {n_robots};");
    browser.wait_script(Duration::from_secs(10), "every robot in the table", &all_rows).await?;
    if let Ok(off) = std::env::var("DASHBOARD_BENCH_LAYERS_OFF") {
        let layers: Vec<&str> = off.split(',').map(str::trim).filter(|l| !l.is_empty()).collect();
        browser
            .script(
                "for (const layer of arguments[0]) window.fleetDashboard.map.layers[layer] = false; return true;",
                vec![json!(layers)],
            )
            .await?;
        println!("  map layers off: {layers:?}");
    }
    let snapshot = fleet.api.get("/api/fleet").await?;
    let snapshot: FleetSnapshot = serde_json::from_value(snapshot.body)
        .with_context(|| format!("GET /api/fleet answered {}", snapshot.status))?;
    let goals = tokio::spawn(drive_goals(
        fleet.api.clone(),
        fleet.robot_ids(),
        snapshot.field,
        ChaCha8Rng::seed_from_u64(5),
    ));
    browser.cdp("Performance.enable", json!({})).await?;
    tokio::time::sleep(WARM_UP).await;

    println!(
        "  dashboard, {n_robots} robots at 40 Hz, each given a new goal every {} s:",
        GOAL_PERIOD.as_secs()
    );
    println!(
        "  (main thread: the share of each window the renderer's main thread was busy, then the"
    );
    println!("   shares in script / style / layout; the rest is paint and compositing)");
    println!(
        "     window   fps  p50 ms  p99 ms  max ms  dropped  long tasks  main thread  script/style/layout  heap after GC (MB)  DOM nodes  cached bitmaps  WS msg/s  WS kB/s"
    );
    let heap_sites = std::env::var_os("DASHBOARD_BENCH_HEAP_SITES").is_some_and(|v| v == "1");
    if heap_sites {
        browser.cdp("HeapProfiler.enable", json!({})).await?;
        browser.cdp("HeapProfiler.startSampling", json!({ "samplingInterval": 4096 })).await?;
    }
    let n_windows = (measured.as_secs_f64() / WINDOW.as_secs_f64()).ceil().max(1.0) as usize;
    let mut windows: Vec<Window> = Vec::with_capacity(n_windows);
    for window_idx in 0..n_windows {
        let before = metrics(browser).await?;
        let frames = measure_frames(browser, WINDOW, dropped_over_ms).await?;
        let after = metrics(browser).await?;
        // Outside the frame window: a forced collection is itself a long task. The DOM node
        // count is read after it, so that detached nodes awaiting collection do not count.
        let heap_mb = heap_after_gc_mb(browser).await?;
        let nodes = metrics(browser).await?.nodes;
        let cached = browser.script(CACHED_BITMAPS, Vec::new()).await?;
        let share = |s: f64| s / WINDOW.as_secs_f64() * 100.0;
        println!(
            "    {:>7}  {:>4.1}  {:>6.1}  {:>6.1}  {:>6.1}  {:>7}  {:>10}  {:>9.1} %  {:>5.1} / {:>4.1} / {:>4.1} %  {:>18.2}  {:>9.0}  {:>14}  {:>8.0}  {:>7.0}",
            format!("{}–{} s", window_idx * 10, window_idx * 10 + 10),
            frames.fps,
            frames.p50_ms,
            frames.p99_ms,
            frames.max_ms,
            frames.dropped,
            frames.long_tasks,
            share(after.task_s - before.task_s),
            share(after.script_s - before.script_s),
            share(after.style_s - before.style_s),
            share(after.layout_s - before.layout_s),
            heap_mb,
            nodes,
            format!("{} + {}", cached[0], cached[1]),
            frames.messages as f64 / WINDOW.as_secs_f64(),
            frames.message_chars as f64 / WINDOW.as_secs_f64() / 1e3
        );
        let window = Window { frames, heap_mb, nodes };
        windows.push(window);
        if goals.is_finished() {
            break;
        }
    }
    if heap_sites {
        print_heap_sites(browser).await?;
    }
    if std::env::var_os("DASHBOARD_BENCH_PROFILE").is_some_and(|v| v == "1") {
        print_profile(browser).await?;
    }
    goals.abort();
    match goals.await {
        Ok(Err(error)) => return Err(error.context("sending goals")),
        Ok(Ok(())) => {}
        Err(join) if join.is_cancelled() => {}
        Err(join) => anyhow::bail!("goal driver: {join}"),
    }
    let log = browser.log().await?;
    let severe: Vec<_> = log.iter().filter(|entry| entry.is_severe()).collect();
    anyhow::ensure!(severe.is_empty(), "browser errors: {severe:?}");

    let mut fps: Vec<f64> = windows.iter().map(|w| w.frames.fps).collect();
    fps.sort_by(f64::total_cmp);
    let median_fps = percentile(&fps, 0.5);
    let ratio = median_fps / blank.fps;
    let verdict = |met: bool| if met { "met" } else { "MISSED" };
    println!(
        "  frame rate: median {median_fps:.1} fps, minimum {:.1} fps over {} windows; blank page {:.1} fps; ratio {ratio:.3} (target ≥ {FPS_RATIO_TARGET}, i.e. 60 fps where the browser paints 60): {}",
        fps[0],
        windows.len(),
        blank.fps,
        verdict(ratio >= FPS_RATIO_TARGET)
    );
    // Memory: the median of the last third of the windows against the first third's, so that
    // one window's in-flight messages neither pass nor fail the run.
    let third = windows.len().div_ceil(3);
    let median_of = |part: &[Window], value: fn(&Window) -> f64| {
        let mut values: Vec<f64> = part.iter().map(value).collect();
        values.sort_by(f64::total_cmp);
        percentile(&values, 0.5)
    };
    let (early, late) = (&windows[..third], &windows[windows.len() - third..]);
    let (heap_early_mb, heap_late_mb) =
        (median_of(early, |w| w.heap_mb), median_of(late, |w| w.heap_mb));
    let (nodes_early, nodes_late) = (median_of(early, |w| w.nodes), median_of(late, |w| w.nodes));
    let heap_bound_mb =
        (heap_early_mb * (1.0 + HEAP_GROWTH_TARGET)).max(heap_early_mb + HEAP_SLACK_MB);
    let heap_max_mb = windows.iter().map(|w| w.heap_mb).fold(f64::MIN, f64::max);
    println!(
        "  memory, medians of the first and the last {third} windows: heap after GC {heap_early_mb:.2} → {heap_late_mb:.2} MB (bound {heap_bound_mb:.2} MB; at most {heap_max_mb:.2} MB in any window); DOM nodes {nodes_early:.0} → {nodes_late:.0}: {}",
        verdict(heap_late_mb <= heap_bound_mb && nodes_late <= nodes_early * 1.05)
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    if !browser_available("dashboard_render")? {
        return Ok(());
    }
    let measured = Duration::from_secs(env_or("DASHBOARD_BENCH_S", 60)?);
    let n_robots = env_or("DASHBOARD_BENCH_ROBOTS", 100)?;
    println!("dashboard_render: the dashboard in headless Chromium against the real coordinator");
    println!(
        "  machine: {} CPUs; the fleet, the coordinator and Chromium share it",
        std::thread::available_parallelism().map_or(0, usize::from)
    );
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(run(measured, n_robots))
}
