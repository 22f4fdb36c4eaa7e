//! Waiting with a deadline: [`wait_until`] polls a condition, [`within`] bounds a future.
//!
//! Both fail with an error that names what was awaited and for how long, so a timed-out
//! scenario reads "timed out after 2.00 s waiting until r1 reports watchdog idle" rather
//! than hanging or panicking somewhere inside zenoh.

use std::future::IntoFuture;
use std::time::Duration;

/// How often [`wait_until`] re-checks its condition: well under one 25 ms robot loop.
pub const POLL_INTERVAL: Duration = Duration::from_millis(5);

/// Polls `condition` every [`POLL_INTERVAL`] until it returns `true`, for at most `timeout`.
///
/// `what` describes the condition for the error ("r1's status shows motors 0"). The
/// condition runs on the test's task: it must be quick and must not block (read a
/// [`crate::Watch`], compare numbers).
pub async fn wait_until(
    timeout: Duration,
    what: impl std::fmt::Display,
    mut condition: impl FnMut() -> bool,
) -> anyhow::Result<()> {
    let poll = async {
        loop {
            if condition() {
                return;
            }
            tokio::time::sleep(POLL_INTERVAL).await;
        }
    };
    tokio::time::timeout(timeout, poll).await.map_err(|_| {
        anyhow::anyhow!("timed out after {:.2} s waiting until {what}", timeout.as_secs_f64())
    })
}

/// Runs `future` (anything `.await`-able, such as a zenoh builder) for at most `timeout`;
/// the error names `what` did not finish.
pub async fn within<T>(
    timeout: Duration,
    what: impl std::fmt::Display,
    future: impl IntoFuture<Output = T>,
) -> anyhow::Result<T> {
    tokio::time::timeout(timeout, future.into_future())
        .await
        .map_err(|_| anyhow::anyhow!("timed out after {:.2} s: {what}", timeout.as_secs_f64()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_true_condition_returns_and_a_false_one_names_itself() {
        let mut calls = 0;
        let ready = wait_until(Duration::from_secs(1), "third call", || {
            calls += 1;
            calls >= 3
        })
        .await;
        assert!(ready.is_ok());
        assert_eq!(calls, 3);

        let error = wait_until(Duration::from_millis(30), "pigs fly", || false)
            .await
            .expect_err("never true");
        assert!(error.to_string().contains("waiting until pigs fly"), "{error}");

        let error = within(
            Duration::from_millis(10),
            "a long sleep",
            tokio::time::sleep(Duration::from_secs(5)),
        )
        .await
        .expect_err("too slow");
        assert!(error.to_string().contains("a long sleep"), "{error}");
        assert_eq!(within(Duration::from_secs(1), "ready", async { 7 }).await.ok(), Some(7));
    }
}
