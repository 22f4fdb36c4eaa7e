//! [`Browser`]: headless Chromium driven over WebDriver, to test the dashboard the way a
//! person uses it.
//!
//! [`Browser::launch`] starts chromedriver on a free loopback port, waits until it answers
//! `/status`, and opens a session on a fresh Chromium profile with the browser log on. The
//! methods are the few WebDriver commands a test needs: navigate, read text, click an element,
//! move and click the mouse at an offset from an element's centre, turn the mouse wheel there,
//! hold keys down and release them, run a script, take a screenshot, read the console, and
//! send a DevTools command (for benchmarks' metrics).
//! Each is bounded by [`COMMAND_TIMEOUT`].
//!
//! [`browser_available`] is the skip policy: without the binaries a test prints one
//! `SKIPPED` line and passes, except when `CI` is set, where it fails.
//!
//! **Invariant:** when a [`Browser`] is dropped (closed or not, on success or on a failed
//! assertion), chromedriver and every Chromium process it started are killed and the
//! temporary profile is removed.

use std::fmt;
use std::future::Future;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::Duration;

use anyhow::Context;
use fantoccini::actions::{
    InputSource, KeyAction, KeyActions, MOUSE_BUTTON_LEFT, MouseActions, PointerAction,
    WheelAction, WheelActions,
};
use fantoccini::{Client, ClientBuilder, Locator};
use hyper_util::client::legacy::connect::HttpConnector;
use serde::Deserialize;
use serde_json::{Value, json};

use crate::wait::within;

/// The Chromium binary (Debian package `chromium`).
pub const CHROMIUM: &str = "/usr/bin/chromium";
/// The chromedriver binary (Debian package `chromium-driver`).
pub const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
/// Longest time for one WebDriver command (a page load included).
pub const COMMAND_TIMEOUT: Duration = Duration::from_secs(20);
/// Longest time for chromedriver to answer `/status`, and again for Chromium to start.
pub const STARTUP_TIMEOUT: Duration = Duration::from_secs(20);
/// How often the `wait_*` methods re-check the page.
pub const PAGE_POLL_INTERVAL: Duration = Duration::from_millis(50);

/// Whether the browser binaries are installed. `Ok(false)` means skip: the line
/// `SKIPPED {test_name}: … not found …` has been printed. When `CI` is set, missing
/// binaries are an `Err` instead, so CI cannot pass without having run the test.
pub fn browser_available(test_name: &str) -> anyhow::Result<bool> {
    let missing: Vec<&str> =
        [CHROMIUM, CHROMEDRIVER].into_iter().filter(|path| !Path::new(path).exists()).collect();
    if missing.is_empty() {
        return Ok(true);
    }
    let why = format!(
        "{} not found (apt-get install -y chromium chromium-driver)",
        missing.join(" and ")
    );
    if std::env::var_os("CI").is_some_and(|value| !value.is_empty()) {
        anyhow::bail!("{test_name}: {why}; CI is set, so a missing browser fails the test");
    }
    println!("SKIPPED {test_name}: {why}");
    Ok(false)
}

/// Writes `png` to each of `paths`, creating their directories.
pub fn save_png(png: &[u8], paths: &[&Path]) -> anyhow::Result<()> {
    for path in paths {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// Size of the browser's window, CSS px (the device pixel ratio is forced to 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Viewport {
    /// Width, px.
    pub width_px: u32,
    /// Height, px.
    pub height_px: u32,
}

/// One entry of the browser's log (console messages, uncaught exceptions, failed loads).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct LogEntry {
    /// `SEVERE`, `WARNING`, `INFO` or `DEBUG`.
    pub level: String,
    /// The text, prefixed by Chrome with the source URL and position.
    pub message: String,
    /// `console-api`, `javascript`, `network`, … when Chrome says.
    #[serde(default)]
    pub source: Option<String>,
    /// Browser wall clock, ms since the Unix epoch.
    #[serde(default)]
    pub timestamp: f64,
}

impl LogEntry {
    /// Errors: `console.error`, uncaught exceptions, failed resource loads.
    pub fn is_severe(&self) -> bool {
        self.level == "SEVERE"
    }
}

impl fmt::Display for LogEntry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let source = self.source.as_deref().unwrap_or("?");
        write!(f, "[{} {source}] {}", self.level, self.message)
    }
}

/// A Chromium session under its own chromedriver.
pub struct Browser {
    client: Client,
    /// Every log entry read so far (chromedriver hands each out once).
    log: Mutex<Vec<LogEntry>>,
    /// chromedriver's URL, for the one command fantoccini has no method for.
    driver_url: String,
    /// Plain HTTP client of chromedriver.
    driver_http: reqwest::Client,
    /// Declared last: dropped after the client, it kills whatever is left.
    driver: DriverProcess,
}

impl Browser {
    /// Starts chromedriver and a headless Chromium with a window of `viewport`.
    pub async fn launch(viewport: Viewport) -> anyhow::Result<Browser> {
        let port = free_loopback_port()?;
        let profile_dir =
            std::env::temp_dir().join(format!("fleet-browser-test-{}-{port}", std::process::id()));
        // A leftover of a killed run would carry its state (and lock files) over.
        let _ = std::fs::remove_dir_all(&profile_dir);
        std::fs::create_dir_all(&profile_dir)
            .with_context(|| format!("creating {}", profile_dir.display()))?;
        let child = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            // Its own process group, which Chromium inherits: Drop signals the whole group.
            .process_group(0)
            .spawn()
            .with_context(|| format!("starting {CHROMEDRIVER}"))?;
        let mut driver = DriverProcess { child, profile_dir };
        let url = format!("http://127.0.0.1:{port}");
        let driver_http = reqwest::Client::builder().timeout(COMMAND_TIMEOUT).build()?;
        driver.wait_ready(&driver_http, &url).await?;

        let capabilities = json!({
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": CHROMIUM,
                "args": [
                    "--headless",
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-dev-shm-usage",
                    "--disable-background-networking",
                    "--disable-component-update",
                    "--disable-sync",
                    "--disable-quic",
                    "--no-first-run",
                    "--no-default-browser-check",
                    "--hide-scrollbars",
                    "--force-device-scale-factor=1",
                    format!("--window-size={},{}", viewport.width_px, viewport.height_px),
                    format!("--user-data-dir={}", driver.profile_dir.display()),
                ],
            },
            "goog:loggingPrefs": { "browser": "ALL" },
        });
        let Value::Object(capabilities) = capabilities else {
            anyhow::bail!("capabilities must be a JSON object");
        };
        let client = within(
            STARTUP_TIMEOUT,
            "starting Chromium through chromedriver",
            ClientBuilder::new(HttpConnector::new()).capabilities(capabilities).connect(&url),
        )
        .await?
        .context("opening a WebDriver session")?;
        let browser =
            Browser { client, log: Mutex::new(Vec::new()), driver_url: url, driver_http, driver };
        browser.fit_viewport(viewport).await?;
        Ok(browser)
    }

    /// Loads `url` and waits for its `load` event.
    pub async fn goto(&self, url: &str) -> anyhow::Result<()> {
        self.run(&format!("opening {url}"), self.client.goto(url)).await
    }

    /// Runs `script` as a function body (`arguments` holds `args`) and returns its result.
    pub async fn script(&self, script: &str, args: Vec<Value>) -> anyhow::Result<Value> {
        self.run("running a script", self.client.execute(script, args)).await
    }

    /// The trimmed `textContent` of the first element matching `css`, `None` if none does.
    pub async fn text(&self, css: &str) -> anyhow::Result<Option<String>> {
        let value = self
            .script(
                "const el = document.querySelector(arguments[0]);
                 return el ? el.textContent.trim() : null;",
                vec![json!(css)],
            )
            .await?;
        Ok(value.as_str().map(str::to_owned))
    }

    /// How many elements match `css`.
    pub async fn count(&self, css: &str) -> anyhow::Result<usize> {
        let value = self
            .script("return document.querySelectorAll(arguments[0]).length;", vec![json!(css)])
            .await?;
        value.as_u64().map(|n| n as usize).context("querySelectorAll returned no count")
    }

    /// Clicks the element matching `css` at its centre, as a person would (WebDriver
    /// scrolls it into view and fails if something else is on top of it).
    pub async fn click(&self, css: &str) -> anyhow::Result<()> {
        let what = format!("clicking {css}");
        let element = self.run(&what, self.client.find(Locator::Css(css))).await?;
        self.run(&what, element.click()).await
    }

    /// Moves the mouse to (`dx_px`, `dy_px`) from the centre of the element matching `css`.
    pub async fn move_mouse(&self, css: &str, dx_px: f64, dy_px: f64) -> anyhow::Result<()> {
        self.mouse(css, dx_px, dy_px, false).await
    }

    /// Moves the mouse to (`dx_px`, `dy_px`) from the centre of the element matching `css`
    /// and clicks the left button there (pointer down, pointer up).
    pub async fn click_at(&self, css: &str, dx_px: f64, dy_px: f64) -> anyhow::Result<()> {
        self.mouse(css, dx_px, dy_px, true).await
    }

    /// Turns the mouse wheel by `delta_y_px` (negative: away from the user, which zooms in
    /// on a map) with the pointer at (`dx_px`, `dy_px`) from the centre of the element
    /// matching `css`.
    pub async fn wheel(
        &self,
        css: &str,
        dx_px: f64,
        dy_px: f64,
        delta_y_px: i64,
    ) -> anyhow::Result<()> {
        let centre = self
            .script(
                "const r = document.querySelector(arguments[0]).getBoundingClientRect();
                 return [r.left + r.width / 2, r.top + r.height / 2];",
                vec![json!(css)],
            )
            .await?;
        let (Some(x), Some(y)) = (centre[0].as_f64(), centre[1].as_f64()) else {
            anyhow::bail!("no centre for {css}: {centre}");
        };
        let what =
            format!("wheel {delta_y_px} px at ({dx_px}, {dy_px}) px from the centre of {css}");
        let mut wheel = WheelActions::new("wheel".to_owned());
        wheel.push(WheelAction::Scroll {
            duration: None,
            x: (x + dx_px).round() as i64,
            y: (y + dy_px).round() as i64,
            delta_x: 0,
            delta_y: delta_y_px,
        });
        self.run(&what, self.client.perform_actions(wheel)).await
    }

    /// Presses `key` (a character, or a WebDriver key code such as `'\u{E00C}'` for Escape)
    /// and keeps it down until [`Browser::release_keys`].
    pub async fn key_down(&self, key: char) -> anyhow::Result<()> {
        let keys = KeyActions::new("keyboard".to_owned()).then(KeyAction::Down { value: key });
        self.run(&format!("pressing {key:?}"), self.client.perform_actions(keys)).await
    }

    /// Releases every key and button held (the page gets their `keyup`).
    pub async fn release_keys(&self) -> anyhow::Result<()> {
        self.run("releasing the keys", self.client.release_actions()).await
    }

    /// Presses and releases `key`.
    pub async fn press_key(&self, key: char) -> anyhow::Result<()> {
        self.key_down(key).await?;
        self.release_keys().await
    }

    /// Waits until the text of `css` is `expected`; the error shows the last text seen.
    pub async fn wait_text(
        &self,
        css: &str,
        expected: &str,
        timeout: Duration,
    ) -> anyhow::Result<()> {
        self.wait_text_where(css, timeout, &format!("says {expected:?}"), |text| text == expected)
            .await
            .map(drop)
    }

    /// Waits until the text of `css` satisfies `condition` (`what` describes it for the
    /// error, which also shows the last text seen) and returns the text.
    pub async fn wait_text_where(
        &self,
        css: &str,
        timeout: Duration,
        what: &str,
        condition: impl Fn(&str) -> bool,
    ) -> anyhow::Result<String> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let seen = self.text(css).await?;
            if let Some(text) = &seen
                && condition(text)
            {
                return Ok(text.clone());
            }
            if tokio::time::Instant::now() >= deadline {
                anyhow::bail!(
                    "timed out after {:.2} s waiting until {css} {what}; it says {seen:?}",
                    timeout.as_secs_f64()
                );
            }
            tokio::time::sleep(PAGE_POLL_INTERVAL).await;
        }
    }

    /// Waits until `script` (a function body) returns something other than `null`, `false`,
    /// `0` or `""`, and returns that; the error names `what` and the last value.
    pub async fn wait_script(
        &self,
        timeout: Duration,
        what: &str,
        script: &str,
    ) -> anyhow::Result<Value> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let value = self.script(script, Vec::new()).await?;
            let truthy = match &value {
                Value::Null => false,
                Value::Bool(flag) => *flag,
                Value::Number(number) => number.as_f64().is_some_and(|n| n != 0.0),
                Value::String(text) => !text.is_empty(),
                Value::Array(_) | Value::Object(_) => true,
            };
            if truthy {
                return Ok(value);
            }
            if tokio::time::Instant::now() >= deadline {
                anyhow::bail!(
                    "timed out after {:.2} s waiting until {what} (last value {value})",
                    timeout.as_secs_f64()
                );
            }
            tokio::time::sleep(PAGE_POLL_INTERVAL).await;
        }
    }

    /// A PNG of the viewport.
    pub async fn screenshot(&self) -> anyhow::Result<Vec<u8>> {
        self.run("taking a screenshot", self.client.screenshot()).await
    }

    /// Every browser log entry since the launch, oldest first.
    ///
    /// W3C WebDriver has no log command; chromedriver keeps the legacy
    /// `POST /session/{id}/se/log {"type": "browser"}`, which hands out each entry once.
    pub async fn log(&self) -> anyhow::Result<Vec<LogEntry>> {
        let reply = self
            .driver_post("reading the browser log", "se/log", json!({ "type": "browser" }))
            .await?;
        let fresh: Vec<LogEntry> = serde_json::from_value(reply.clone())
            .with_context(|| format!("decoding the browser log: {reply}"))?;
        let mut log = self.log.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        log.extend(fresh);
        Ok(log.clone())
    }

    /// Runs the Chrome DevTools Protocol command `command` (e.g. `Performance.getMetrics`)
    /// with `params` on the page, through chromedriver's
    /// `POST /session/{id}/goog/cdp/execute`, and returns its result.
    pub async fn cdp(&self, command: &str, params: Value) -> anyhow::Result<Value> {
        let body = json!({ "cmd": command, "params": params });
        self.driver_post(&format!("DevTools {command}"), "goog/cdp/execute", body).await
    }

    /// `POST /session/{id}/{path}` to chromedriver, for the commands fantoccini has no
    /// method for; returns the reply's `value`.
    async fn driver_post(&self, what: &str, path: &str, body: Value) -> anyhow::Result<Value> {
        let session = self
            .run("reading the session id", self.client.session_id())
            .await?
            .context("no WebDriver session")?;
        let mut reply: Value = self
            .driver_http
            .post(format!("{}/session/{session}/{path}", self.driver_url))
            .json(&body)
            .send()
            .await
            .with_context(|| what.to_owned())?
            .error_for_status()
            .with_context(|| what.to_owned())?
            .json()
            .await
            .with_context(|| what.to_owned())?;
        Ok(reply["value"].take())
    }

    /// Ends the session (Chromium quits), then chromedriver.
    pub async fn close(self) -> anyhow::Result<()> {
        let Browser { client, driver, .. } = self;
        let closed = within(COMMAND_TIMEOUT, "closing the browser", client.close()).await;
        drop(driver);
        closed?.context("closing the WebDriver session")
    }

    /// Grows the window by its decorations, so that the page itself gets `viewport`
    /// (`--window-size` sets the outer size).
    async fn fit_viewport(&self, viewport: Viewport) -> anyhow::Result<()> {
        let inner =
            self.script("return [window.innerWidth, window.innerHeight];", Vec::new()).await?;
        let (Some(width_px), Some(height_px)) = (inner[0].as_u64(), inner[1].as_u64()) else {
            anyhow::bail!("no window size: {inner}");
        };
        let grow = |want: u32, have: u64| (2 * u64::from(want)).saturating_sub(have);
        let (outer_width_px, outer_height_px) =
            (grow(viewport.width_px, width_px), grow(viewport.height_px, height_px));
        let outer_width_px = u32::try_from(outer_width_px).context("window width")?;
        let outer_height_px = u32::try_from(outer_height_px).context("window height")?;
        self.run(
            "resizing the window",
            self.client.set_window_size(outer_width_px, outer_height_px),
        )
        .await
    }

    async fn mouse(&self, css: &str, dx_px: f64, dy_px: f64, click: bool) -> anyhow::Result<()> {
        let what = format!("mouse at ({dx_px}, {dy_px}) px from the centre of {css}");
        let element = self.run(&what, self.client.find(Locator::Css(css))).await?;
        let mut mouse = MouseActions::new("mouse".to_owned()).then(PointerAction::MoveToElement {
            element,
            duration: Some(Duration::from_millis(50)),
            x: dx_px,
            y: dy_px,
        });
        if click {
            mouse = mouse
                .then(PointerAction::Down { button: MOUSE_BUTTON_LEFT })
                .then(PointerAction::Up { button: MOUSE_BUTTON_LEFT });
        }
        self.run(&what, self.client.perform_actions(mouse)).await?;
        self.run(&what, self.client.release_actions()).await
    }

    async fn run<T>(
        &self,
        what: &str,
        command: impl Future<Output = Result<T, fantoccini::error::CmdError>>,
    ) -> anyhow::Result<T> {
        within(COMMAND_TIMEOUT, format!("WebDriver: {what}"), command)
            .await?
            .with_context(|| format!("WebDriver: {what}"))
    }
}

impl fmt::Debug for Browser {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Browser").field("chromedriver_pid", &self.driver.child.id()).finish()
    }
}

/// The chromedriver child and the profile directory; Drop cleans both up.
struct DriverProcess {
    child: Child,
    profile_dir: PathBuf,
}

impl DriverProcess {
    /// Waits until chromedriver at `url` says it is ready, or fails if it exits.
    async fn wait_ready(&mut self, http: &reqwest::Client, url: &str) -> anyhow::Result<()> {
        let deadline = tokio::time::Instant::now() + STARTUP_TIMEOUT;
        loop {
            if let Some(status) = self.child.try_wait()? {
                anyhow::bail!("{CHROMEDRIVER} exited at start: {status}");
            }
            let probe = http.get(format!("{url}/status")).timeout(Duration::from_secs(1)).send();
            if let Ok(response) = probe.await
                && let Ok(status) = response.json::<Value>().await
                && status["value"]["ready"] == json!(true)
            {
                return Ok(());
            }
            if tokio::time::Instant::now() >= deadline {
                anyhow::bail!(
                    "timed out after {:.2} s waiting until chromedriver answers {url}/status",
                    STARTUP_TIMEOUT.as_secs_f64()
                );
            }
            tokio::time::sleep(PAGE_POLL_INTERVAL).await;
        }
    }
}

impl Drop for DriverProcess {
    fn drop(&mut self) {
        // Chromium runs in chromedriver's process group: one signal to the group ends every
        // process, even when the session was never closed (its crashpad handlers, in
        // sessions of their own, exit with it). Errors are moot here (the processes may be
        // gone already), so they are ignored.
        let group = format!("-{}", self.child.id());
        let _ = Command::new("kill")
            .args(["-KILL", "--", &group])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.profile_dir);
    }
}

/// A loopback port that was free a moment ago (bound, then released for chromedriver).
fn free_loopback_port() -> anyhow::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(listener.local_addr()?.port())
}
