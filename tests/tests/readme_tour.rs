//! README's tour, run as written against a real `fleet demo`: every shell command of the
//! "A tour" and "Missions, dispatch and pose reset" sections, in order, with `curl` and `jq`
//! as a reader would run them (only the host and port are the demo's own). Each HTTP
//! request must succeed (2xx), and what the tour shows must hold: the goal is taken, the
//! teleop velocity is not cut by a neighbour and moves the robot, the mission runs and
//! pauses. Then the same goal and mission, left to run, must reach their ends the way the
//! tour promises. The commands run [`READING_PAUSE`] apart, as a reader types them.
//!
//! `curl` is put on the commands' `PATH` as a shim that adds `--write-out` to stderr
//! (`TOUR <method> <status> <url>`), so the test sees every request's status while the
//! command's own output (and its `jq`) is exactly the README's. `websocat` lines are skipped:
//! the WebSocket has tests of its own (`ws_stream`).

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use anyhow::Context;
use proto::{GoalState, MissionState};
use tests::fleet::{Api, poll_api};
use tests::process::{FleetProcess, free_http_addr, wait_view};

/// Time between two of the tour's commands, as a reader running them by hand leaves.
const READING_PAUSE: Duration = Duration::from_millis(700);

/// The README, read at build time.
const README: &str = include_str!("../../README.md");

/// The ```sh blocks under the `## <heading>` section of `markdown`, as commands: a line
/// ending in `\` goes on on the next one, and so does a line inside an open quote (a JSON
/// body over several lines); comments and blank lines are dropped.
fn section_commands(markdown: &str, heading: &str) -> Vec<String> {
    let mut commands = Vec::new();
    let mut in_section = false;
    let mut in_block = false;
    let mut pending = String::new();
    for line in markdown.lines() {
        if let Some(title) = line.strip_prefix("## ") {
            in_section = title.trim() == heading;
            continue;
        }
        if !in_section {
            continue;
        }
        if line.trim_start().starts_with("```") {
            in_block = !in_block && line.trim() == "```sh";
            continue;
        }
        if !in_block {
            continue;
        }
        if pending.is_empty() && line.trim_start().starts_with('#') {
            continue;
        }
        let text = if pending.is_empty() { line.trim_end() } else { line.trim() };
        if let Some(head) = text.strip_suffix('\\') {
            pending.push_str(head.trim_end());
            pending.push(' ');
            continue;
        }
        pending.push_str(text);
        if pending.matches('\'').count() % 2 == 1 {
            pending.push(' ');
            continue;
        }
        let command = std::mem::take(&mut pending);
        let command = command.trim();
        if !command.is_empty() && !command.starts_with('#') {
            commands.push(command.to_owned());
        }
    }
    commands
}

/// One request the tour made.
#[derive(Debug)]
struct Request {
    method: String,
    status: u16,
    url: String,
}

/// Runs one README command with the `curl` shim first on `PATH`; returns its stdout and the
/// requests it made.
fn run_command(command: &str, shim_dir: &Path) -> anyhow::Result<(String, Vec<Request>)> {
    let path = format!("{}:{}", shim_dir.display(), std::env::var("PATH").unwrap_or_default());
    let output = Command::new("bash")
        .args(["-o", "pipefail", "-c", command])
        .env("PATH", path)
        .output()
        .with_context(|| format!("running {command:?}"))?;
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&output.stderr);
    anyhow::ensure!(
        output.status.success(),
        "{command:?} exited with {}: {stderr}{stdout}",
        output.status
    );
    let requests = stderr
        .lines()
        .filter_map(|line| {
            let mut words = line.strip_prefix("TOUR ")?.split_whitespace();
            Some(Request {
                method: words.next()?.to_owned(),
                status: words.next()?.parse().ok()?,
                url: words.next()?.to_owned(),
            })
        })
        .collect();
    Ok((stdout, requests))
}

/// A directory with a `curl` that reports each request's status on stderr; `None` (the test
/// says it is skipped) when `curl` or `jq` is missing, except under `CI=true`, where that
/// fails, as the browser tests do without Chromium.
fn curl_shim() -> anyhow::Result<Option<tempfile::TempDir>> {
    let real = ["/usr/bin/curl", "/bin/curl", "/usr/local/bin/curl"]
        .into_iter()
        .find(|path| Path::new(path).is_file());
    let jq_found = std::env::var_os("PATH")
        .map(|path| std::env::split_paths(&path).any(|dir| dir.join("jq").is_file()))
        .unwrap_or(false);
    let (Some(real), true) = (real, jq_found) else {
        let missing = "README's tour needs curl and jq (apt-get install -y curl jq)";
        anyhow::ensure!(std::env::var("CI").as_deref() != Ok("true"), "{missing}");
        println!("skipped: {missing}");
        return Ok(None);
    };
    let dir = tempfile::tempdir()?;
    let shim = dir.path().join("curl");
    std::fs::write(
        &shim,
        format!(
            "#!/bin/sh\nexec {real} \"$@\" --write-out '%{{stderr}}TOUR %{{method}} %{{http_code}} %{{url_effective}}\\n'\n"
        ),
    )?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&shim, std::fs::Permissions::from_mode(0o755))?;
    Ok(Some(dir))
}

#[tokio::test(flavor = "multi_thread")]
async fn the_readme_tour_works_as_written_on_a_fresh_demo() -> anyhow::Result<()> {
    let tour = section_commands(README, "A tour");
    let missions = section_commands(README, "Missions, dispatch and pose reset");
    anyhow::ensure!(
        tour.len() >= 8 && !missions.is_empty(),
        "the README's tour: {tour:?} {missions:?}"
    );
    let Some(shim) = curl_shim()? else { return Ok(()) };
    let http = free_http_addr()?;
    let http_text = http.to_string();
    let _demo = FleetProcess::spawn("demo", &["demo", "--http", &http_text])?;
    let api = Api::new(http, None);
    let ids: Vec<String> = (0..4).map(|idx| format!("r{idx}")).collect();
    wait_view(&api, &ids, Duration::from_secs(30)).await?;
    let start_r1 = api.robot("r1").await?.pose.context("r1's pose")?;

    let mut requests = Vec::new();
    let mut outputs = Vec::new();
    for command in tour.iter().chain(&missions) {
        if command.starts_with("websocat") {
            continue;
        }
        let command = command.replace("localhost:8080", &http_text);
        let (stdout, made) = run_command(&command, shim.path())?;
        anyhow::ensure!(!made.is_empty(), "{command:?} made no request");
        for request in &made {
            anyhow::ensure!(
                (200..300).contains(&request.status),
                "{command:?}: {} {} answered {}: {stdout}",
                request.method,
                request.url,
                request.status
            );
        }
        println!("{command}\n  -> {}", stdout.lines().next().unwrap_or(""));
        outputs.push((command, stdout));
        requests.extend(made);
        // A reader types the next command a moment later: the teleop command's 300 ms are
        // over before the e-stop that follows it.
        tokio::time::sleep(READING_PAUSE).await;
    }
    println!("{} requests, every one 2xx", requests.len());

    // The first command lists the four robots.
    let listed = outputs.first().map(|(_, out)| out.matches("\"robot_id\"").count());
    anyhow::ensure!(listed == Some(4), "the robot list showed {listed:?} robots");
    // The teleop velocity went out as asked (no neighbour in the way) and moved the robot.
    let (_, teleop) = outputs
        .iter()
        .find(|(command, _)| command.contains("/velocity"))
        .context("the tour's teleop command")?;
    let reply: serde_json::Value = serde_json::from_str(teleop.trim())?;
    anyhow::ensure!(reply["limited"] == false, "the teleop velocity was limited: {reply}");
    let moved_m = poll_api(Duration::from_secs(3), "r1 to move".into(), || async {
        let now = api.robot("r1").await?.pose.context("r1's pose")?;
        let moved_m = (now.x_m - start_r1.x_m).hypot(now.y_m - start_r1.y_m);
        Ok((moved_m >= 0.04).then_some(moved_m))
    })
    .await?;
    println!("teleop moved r1 {moved_m:.3} m");
    // The mission was taken and paused.
    let mission: proto::MissionStatus =
        serde_json::from_value(api.get("/api/robots/r0/mission").await?.body)?;
    anyhow::ensure!(mission.state == MissionState::Paused, "r0's mission: {mission:?}");

    // Left to run, the tour's goal succeeds and its mission goes round.
    api.delete("/api/robots/r0/mission").await?;
    let goal = serde_json::json!({"x_m": 2.0, "y_m": 1.5, "heading_rad": 1.57});
    api.post_goal("r0", goal).await?;
    let ended = poll_api(Duration::from_secs(20), "r0's goal to end".into(), || async {
        let goal = api.goal("r0").await?;
        Ok(goal.state.is_terminal().then_some(goal))
    })
    .await?;
    anyhow::ensure!(ended.state == GoalState::Succeeded, "r0's goal: {ended:?}");
    let (mission_command, _) = outputs
        .iter()
        .find(|(command, _)| command.contains("\"waypoints\""))
        .context("the tour's mission command")?;
    run_command(mission_command, shim.path())?;
    let round = poll_api(Duration::from_secs(30), "the patrol's second round".into(), || async {
        let mission: proto::MissionStatus =
            serde_json::from_value(api.get("/api/robots/r0/mission").await?.body)?;
        anyhow::ensure!(!mission.state.is_terminal(), "the patrol ended: {mission:?}");
        Ok((mission.round >= 2).then_some(mission.round))
    })
    .await?;
    println!("the tour's patrol reached round {round}");
    Ok(())
}

#[test]
fn commands_are_read_from_the_sections_sh_blocks() {
    let markdown = "## A tour\ntext\n```sh\ncurl -s a \\\n  -d '{}'\n# a comment\n\ncurl b -d '[\n  1,\n  2]'\n```\n```json\n{}\n```\n## Other\n```sh\ncurl c\n```\n";
    assert_eq!(section_commands(markdown, "A tour"), ["curl -s a -d '{}'", "curl b -d '[ 1, 2]'"]);
    assert_eq!(section_commands(markdown, "Other"), ["curl c"]);
    assert!(section_commands(markdown, "Missing").is_empty());
}
