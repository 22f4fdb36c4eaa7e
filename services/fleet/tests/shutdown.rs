//! SIGTERM at every stage, with real `fleet` processes: while thousands of simulated robots
//! start up, a signal ends the process within 2 s (it used to take about 55 s at 5 000
//! robots, and 100 000 ignored two of them); and no secret reaches a log line.

use std::io::Read;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Kills the child if the test fails before it stopped.
struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Sends SIGTERM to `child` and waits at most `within` for its exit.
fn terminate(child: &mut Child, within: Duration) -> anyhow::Result<(ExitStatus, Duration)> {
    let sent = Instant::now();
    let term = Command::new("kill").args(["-TERM", &child.id().to_string()]).status()?;
    anyhow::ensure!(term.success(), "kill -TERM failed");
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok((status, sent.elapsed()));
        }
        anyhow::ensure!(sent.elapsed() < within, "still running {within:?} after SIGTERM");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn fleet(args: &[&str]) -> anyhow::Result<KillOnDrop> {
    let child = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args(args)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    Ok(KillOnDrop(child))
}

/// SIGTERM 1.5 s into starting 5 000 robots: exit 0 within 2 s.
#[test]
fn sigterm_while_thousands_of_robots_start_ends_the_demo_within_2_s() -> anyhow::Result<()> {
    for (what, args) in [
        ("demo", vec!["demo", "--robots", "5000", "--http", "127.0.0.1:0"]),
        // 5 000 robots need a field of about 43 m square to start clear of each other.
        (
            "sim",
            vec![
                "sim",
                "--robots",
                "5000",
                "--mode",
                "peer",
                "--field-width-m",
                "50",
                "--field-height-m",
                "50",
            ],
        ),
    ] {
        let mut child = fleet(&args)?;
        std::thread::sleep(Duration::from_millis(1500));
        assert!(child.0.try_wait()?.is_none(), "{what} ended before the signal");
        let (status, took) = terminate(&mut child.0, Duration::from_secs(2))?;
        assert!(status.success(), "{what}: exit {status}");
        println!("{what} --robots 5000: SIGTERM at 1.5 s, exit 0 after {took:.2?}");
    }
    Ok(())
}

/// A coordinator logging at trace with a token: the token, right or wrong, in a header or in
/// the WebSocket's `?token=`, never appears on its stderr.
#[tokio::test(flavor = "multi_thread")]
async fn the_api_token_never_reaches_a_log_line() -> anyhow::Result<()> {
    const SECRET: &str = "s3cret-token-4f9a";
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let http = format!("127.0.0.1:{port}");
    let zenoh = transport::free_loopback_endpoint()?;
    let log_path = std::env::temp_dir().join(format!("fleet-secret-{}.log", std::process::id()));
    let log = std::fs::File::create(&log_path)?;
    let child = Command::new(env!("CARGO_BIN_EXE_fleet"))
        .args([
            "coordinator",
            "--no-state",
            "--http",
            &http,
            "--listen",
            &zenoh,
            "--api-token",
            SECRET,
        ])
        .env("RUST_LOG", "trace")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .spawn()?;
    let mut child = KillOnDrop(child);
    let client = reqwest::Client::builder().timeout(Duration::from_secs(2)).build()?;
    let base = format!("http://{http}");
    let deadline = Instant::now() + Duration::from_secs(20);
    while !client.get(format!("{base}/healthz")).send().await.is_ok_and(|r| r.status().is_success())
    {
        anyhow::ensure!(Instant::now() < deadline, "the coordinator never answered");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let estop = |token: &str| {
        client
            .post(format!("{base}/api/estop"))
            .header("authorization", format!("Bearer {token}"))
            .send()
    };
    assert_eq!(estop(SECRET).await?.status(), 200);
    assert_eq!(estop(&format!("{SECRET}x")).await?.status(), 401);
    let ws = tokio_tungstenite::connect_async(format!("ws://{http}/api/ws?token={SECRET}")).await;
    assert!(ws.is_ok(), "the WebSocket with the token");
    drop(ws);
    let plain = client.get(format!("{base}/api/ws?token={SECRET}")).send().await?;
    assert_eq!(plain.status(), 426, "a plain GET of the WebSocket");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (status, _) = terminate(&mut child.0, Duration::from_secs(5))?;
    assert!(status.success(), "exit {status}");
    let mut text = String::new();
    std::fs::File::open(&log_path)?.read_to_string(&mut text)?;
    let _ = std::fs::remove_file(&log_path);
    assert!(text.lines().count() > 100, "trace logging wrote {} lines", text.lines().count());
    let leaks: Vec<&str> = text.lines().filter(|line| line.contains(SECRET)).collect();
    assert!(
        leaks.is_empty(),
        "the token is in {} log lines, e.g. {:?}",
        leaks.len(),
        leaks.first()
    );
    Ok(())
}
