//! The machine's floor: the least a 40 Hz networked loop can cost on this host.
//!
//! The reference loop is a child process (this bench's own binary, re-run with
//! [`REFERENCE_ARG`]) with one thread and no runtime: it sleeps to absolute 25 ms deadlines,
//! and at each one writes one batch the size of the robot's (pose and ground truth) to a
//! loopback TCP socket, as the robot writes its batch to the router. While it waits it also
//! reads that socket, where the bench writes one goal-sized message at 25 Hz in the driven
//! windows. It does no work beyond that, so its CPU is what the host charges for the
//! wakeups and loopback writes themselves, which on a shared VM swings about 2× from one
//! spell to the next. Measured in the same windows as the robot, the ratio of the two is a
//! figure of the robot's own overhead that a slow spell does not move.

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use tokio::io::AsyncWriteExt;
use tokio::net::TcpListener;
use tokio::net::tcp::OwnedWriteHalf;
use tokio::sync::Mutex;

use crate::process::ChildGuard;

/// First argument that makes this binary the reference loop instead of the bench.
pub const REFERENCE_ARG: &str = "--reference-loop";

/// The reference child's body: `args` are the arguments after [`REFERENCE_ARG`], the
/// bench's address then the batch size in bytes. Returns when the bench closes the socket.
pub fn run_child(args: &[String]) -> anyhow::Result<()> {
    let [address, batch_bytes] = args else {
        anyhow::bail!("usage: {REFERENCE_ARG} <address> <batch bytes>");
    };
    let batch = vec![b' '; batch_bytes.parse().context("batch bytes")?];
    let mut stream =
        TcpStream::connect(address).with_context(|| format!("connecting {address}"))?;
    stream.set_nodelay(true)?;
    let period = Duration::from_secs_f64(1.0 / crate::LOOP_HZ);
    let mut inbound = [0_u8; 4096];
    let mut deadline = Instant::now() + period;
    loop {
        let now = Instant::now();
        if now >= deadline {
            stream.write_all(&batch)?;
            // Late deadlines are skipped, not bunched, as the robot's loop does.
            while deadline <= now {
                deadline += period;
            }
            continue;
        }
        stream.set_read_timeout(Some(deadline - now))?;
        match stream.read(&mut inbound) {
            Ok(0) => return Ok(()),
            Ok(_) => {}
            Err(error) if matches!(error.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(error) => return Err(error.into()),
        }
    }
}

/// A running reference loop: the child, and the bench's end of its socket.
pub struct ReferenceLoop {
    child: ChildGuard,
    to_child: Arc<Mutex<OwnedWriteHalf>>,
    sink: tokio::task::JoinHandle<()>,
}

impl ReferenceLoop {
    /// Starts the child, writing `batch_bytes` per tick, and accepts its connection.
    pub async fn start(bench_binary: &Path, batch_bytes: usize) -> anyhow::Result<ReferenceLoop> {
        let listener = TcpListener::bind("127.0.0.1:0").await?;
        let address = listener.local_addr()?.to_string();
        let mut command = Command::new(bench_binary);
        command.args([REFERENCE_ARG, &address, &batch_bytes.to_string()]);
        let child = ChildGuard::spawn("reference-loop", &mut command)?;
        let (stream, _) = tokio::time::timeout(Duration::from_secs(10), listener.accept())
            .await
            .context("the reference loop did not connect within 10 s")??;
        stream.set_nodelay(true)?;
        let (mut from_child, to_child) = stream.into_split();
        let sink = tokio::spawn(async move {
            let _ = tokio::io::copy(&mut from_child, &mut tokio::io::sink()).await;
        });
        Ok(ReferenceLoop { child, to_child: Arc::new(Mutex::new(to_child)), sink })
    }

    /// The child's process id.
    pub fn pid(&self) -> u32 {
        self.child.pid()
    }

    /// A handle that writes one message to the child (its stand-in for a goal).
    pub fn poker(&self) -> Poker {
        Poker(self.to_child.clone())
    }

    /// An error if the child has exited.
    pub fn ensure_running(&mut self) -> anyhow::Result<()> {
        self.child.ensure_running()
    }

    /// Closes the socket, on which the child exits.
    pub async fn stop(self) -> anyhow::Result<()> {
        self.to_child.lock().await.shutdown().await?;
        self.child.stop(Duration::from_secs(5))?;
        self.sink.abort();
        Ok(())
    }
}

/// Writes goal-sized messages to the reference loop.
#[derive(Clone)]
pub struct Poker(Arc<Mutex<OwnedWriteHalf>>);

impl Poker {
    /// Writes `message`; a failure shows up as the child's exit, checked after each window.
    pub async fn poke(&self, message: &[u8]) {
        let _ = self.0.lock().await.write_all(message).await;
    }
}
