//! `GET /api/ws`: the live fleet for browsers.
//!
//! On connect the client gets a snapshot, then the event stream (pose batches per loop, state
//! changes, goal changes). Every client reads the shared broadcast channel at its own pace
//! through its own bounded queue: a client that falls behind skips ahead, is told how much it
//! missed (`lagged`), and gets a fresh snapshot. It never slows other clients or the loop.
//!
//! What a client gets is its subscription ([`StreamSubscription`]): the robots, a per-robot
//! rate (latest wins), truths, statuses; set in the query string and changed live with a
//! `subscribe` message. `?encoding=cbor` or `msgpack` sends binary frames of the same events
//! (see [`crate::stream`]); each frame is encoded once per encoding for every client.
//!
//! Clients may send `velocity` (teleop), `resync` and `subscribe`; a bad message gets an `error` frame with
//! a 4xx status and the socket stays open. That includes a message over
//! [`MAX_CLIENT_MESSAGE_BYTES`] (413, `message_too_large`): the socket reads messages up to
//! [`MAX_WIRE_MESSAGE_BYTES`] so that it can answer them, and only a message beyond that
//! closes it, with close code 1009 ("message too big"). A browser's handshake (one with an
//! `Origin`) must come from the coordinator's own origin or a listed one, with or without a
//! token (so no other site's page can watch or drive the fleet); when a token is configured
//! the socket also needs `?token=`.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::Ordering;

use axum::Extension;
use axum::extract::rejection::QueryRejection;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code};
use axum::extract::{ConnectInfo, Query, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use proto::{ClientMessage, FleetEvent, StreamEncoding, StreamSubscription};
use serde::Deserialize;
use tokio::sync::broadcast;
use tokio::sync::broadcast::error::{RecvError, TryRecvError};
use tokio::time::{Interval, MissedTickBehavior};
use tokio_util::sync::CancellationToken;

use crate::api::{AppState, check_origin, check_token};
use crate::error::ApiError;
use crate::event_loop::{ApiRequest, FleetHandle};
use crate::metrics::Stage;
use crate::rate_limit::ClientLimiter;
use crate::stream::{Frame, Pass, StreamFilter, encode, encoding_index, pattern_list};

/// Largest accepted client message, bytes; a longer one gets an `error` frame (413).
pub const MAX_CLIENT_MESSAGE_BYTES: usize = 4 * 1024;

/// Largest message the socket reads at all, bytes: beyond it the socket closes with 1009.
pub const MAX_WIRE_MESSAGE_BYTES: usize = 64 * 1024;

/// Most queued frames written to a client's socket in one go: a pose batch and the statuses
/// that came with it cost one write (one syscall, one wake-up of the client), not one each.
const COALESCED_FRAMES: usize = 64;

/// Query parameters of the WebSocket.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WsQuery {
    /// Bearer token, when the coordinator has one.
    token: Option<String>,
    /// Frame encoding.
    #[serde(default)]
    encoding: StreamEncoding,
    /// Robot patterns, comma-separated.
    robots: Option<String>,
    /// Per-robot rate, Hz.
    rate_hz: Option<f64>,
    /// Robot patterns at full rate, comma-separated.
    full_rate_robots: Option<String>,
    /// Whether truths are sent.
    truths: Option<bool>,
    /// Whether statuses are sent.
    statuses: Option<bool>,
}

impl WsQuery {
    /// The subscription the query string asks for.
    fn subscription(&self) -> StreamSubscription {
        let defaults = StreamSubscription::default();
        StreamSubscription {
            robots: self.robots.as_deref().map(pattern_list),
            rate_hz: self.rate_hz,
            full_rate_robots: self
                .full_rate_robots
                .as_deref()
                .map(pattern_list)
                .unwrap_or_default(),
            truths: self.truths.unwrap_or(defaults.truths),
            statuses: self.statuses.unwrap_or(defaults.statuses),
        }
    }
}

/// The WebSocket: a snapshot, then `FleetEvent`s; accepts `ClientMessage`s (at most
/// 4 096 bytes each: a longer one gets an `error` frame and the socket stays open).
#[utoipa::path(get, path = "/api/ws", tag = "live", params(
        ("token" = Option<String>, Query, description = "API token, when configured"),
        ("encoding" = Option<StreamEncoding>, Query, description = "`json` (text frames, the default), `cbor` or `msgpack` (binary frames of the same events)"),
        ("robots" = Option<String>, Query, description = "Robots to stream: comma-separated ids or patterns (`*` any run, `?` one character); default every robot", example = "r1,r2*"),
        ("rate_hz" = Option<f64>, Query, description = "Most poses per robot per second, in (0, 1000]; the latest wins. Default: every pose"),
        ("full_rate_robots" = Option<String>, Query, description = "Robots (comma-separated patterns) that keep every pose whatever `rate_hz`"),
        ("truths" = Option<bool>, Query, description = "Whether simulator ground truths are sent (default true)"),
        ("statuses" = Option<bool>, Query, description = "Whether robot statuses are sent (default true)")),
    responses((status = 101, description = "Switching to the WebSocket protocol; frames are FleetEvents in the chosen encoding", body = proto::FleetEvent),
        (status = 400, description = "Unreadable query string or subscription (`invalid_query`).", body = proto::ApiErrorBody),
        (status = 401, description = "A valid token is required (`unauthorized`); only when the coordinator has one.", body = proto::ApiErrorBody),
        (status = 403, description = "The Origin does not match the Host (`bad_origin`); only when the coordinator has a token.", body = proto::ApiErrorBody),
        (status = 426, description = "Not a WebSocket handshake (`websocket_required`).", body = proto::ApiErrorBody)))]
pub fn ws_doc() {}

/// Upgrades to the fleet WebSocket after the token, origin and subscription checks.
pub async fn ws_handler(
    State(state): State<AppState>,
    connect_info: Option<Extension<ConnectInfo<SocketAddr>>>,
    query: Result<Query<WsQuery>, QueryRejection>,
    headers: HeaderMap,
    upgrade: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Response {
    let query = match query {
        Ok(Query(query)) => query,
        Err(rejection) => {
            state.fleet.metrics.reject("ws", "invalid_query");
            return ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", rejection.body_text())
                .into_response();
        }
    };
    if let Err(error) = check_origin(&state, &headers, "ws")
        .and_then(|()| check_token(&state, &headers, query.token.as_deref()))
    {
        return error.into_response();
    }
    let filter = match StreamFilter::from_subscription(&query.subscription()) {
        Ok(filter) => filter,
        Err(detail) => {
            state.fleet.metrics.reject("ws", "invalid_query");
            return ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", detail).into_response();
        }
    };
    // The checks come before the upgrade, so a plain GET learns whether it is accepted.
    let upgrade = match upgrade {
        Ok(upgrade) => upgrade,
        Err(rejection) => {
            state.fleet.metrics.reject("ws", "websocket_required");
            return ApiError::new(
                StatusCode::UPGRADE_REQUIRED,
                "websocket_required",
                rejection.to_string(),
            )
            .into_response();
        }
    };
    let client = Client {
        fleet: state.fleet.clone(),
        filter,
        encoding: query.encoding,
        limiter: state.limiter.clone(),
        ip: connect_info
            .map_or(IpAddr::V4(Ipv4Addr::UNSPECIFIED), |Extension(ConnectInfo(addr))| addr.ip()),
    };
    let shutdown = state.shutdown.clone();
    upgrade
        .max_message_size(MAX_WIRE_MESSAGE_BYTES)
        .max_frame_size(MAX_WIRE_MESSAGE_BYTES)
        .on_upgrade(move |socket| client.run(socket, shutdown))
}

/// The filter of a validated subscription; a pattern glob refuses (`r**`) is a 422.
fn filter_of(subscription: &StreamSubscription) -> Result<StreamFilter, ApiError> {
    StreamFilter::new(subscription).map_err(|error| {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_body",
            format!("robot pattern: {error}"),
        )
    })
}

/// The rate timer of `filter`, when it has a rate.
fn rate_timer(filter: &StreamFilter) -> Option<Interval> {
    filter.period().map(|period| {
        let mut timer = tokio::time::interval(period);
        timer.set_missed_tick_behavior(MissedTickBehavior::Skip);
        timer
    })
}

/// Waits for the next rate tick; never, without a rate.
async fn next_tick(timer: &mut Option<Interval>) {
    match timer {
        Some(timer) => {
            timer.tick().await;
        }
        None => std::future::pending().await,
    }
}

/// One connected client: its subscription and encoding, and the write rate limit its
/// `velocity` messages count against (the same per-address budget as the REST write routes).
struct Client {
    fleet: FleetHandle,
    filter: StreamFilter,
    encoding: StreamEncoding,
    limiter: Option<Arc<ClientLimiter>>,
    ip: IpAddr,
}

impl Client {
    async fn run(mut self, mut socket: WebSocket, shutdown: CancellationToken) {
        let fleet = self.fleet.clone();
        fleet.metrics.ws_clients.fetch_add(1, Ordering::Relaxed);
        // Subscribe before the snapshot so nothing between the two is lost.
        let mut events = fleet.subscribe();
        let mut timer = rate_timer(&self.filter);
        let mut open = self.send_snapshot(&mut socket).await;
        while open {
            tokio::select! {
                _ = shutdown.cancelled() => {
                    // What the loop said last (the goals it ended at shutdown) goes out first.
                    while let Ok(frame) = events.try_recv() {
                        if !self.send_frame(&mut socket, &frame, true).await {
                            break;
                        }
                    }
                    // 1001 "going away": the browser reconnects to the next coordinator.
                    let close = CloseFrame { code: close_code::AWAY, reason: "coordinator shutting down".into() };
                    let _ = socket.send(Message::Close(Some(close))).await;
                    open = false;
                }
                received = events.recv() => match received {
                    Ok(frame) => open = self.send_queued(&mut socket, &mut events, frame).await,
                    Err(RecvError::Lagged(missed)) => open = self.on_lagged(&mut socket, missed).await,
                    Err(RecvError::Closed) => open = false,
                },
                () = next_tick(&mut timer) => {
                    if let Some(held) = self.filter.take_held() {
                        open = self.send_event(&mut socket, &held).await;
                    }
                }
                message = socket.recv() => match message {
                    Some(Ok(Message::Text(text))) => open = self.on_message(&mut socket, &mut timer, text.as_bytes()).await,
                    Some(Ok(Message::Binary(bytes))) => open = self.on_message(&mut socket, &mut timer, &bytes).await,
                    Some(Err(error)) => {
                        close_after_read_error(&mut socket, &fleet, &error).await;
                        open = false;
                    }
                    Some(Ok(Message::Close(_))) | None => open = false,
                    Some(Ok(_)) => {}
                },
            }
        }
        fleet.metrics.ws_clients.fetch_sub(1, Ordering::Relaxed);
    }

    /// Writes `message` to the socket's buffer, and with `flush` out to the client, counting
    /// its bytes; false once the socket is gone.
    async fn write(&self, socket: &mut WebSocket, message: Message, flush: bool) -> bool {
        let bytes = match &message {
            Message::Text(text) => text.len(),
            Message::Binary(bytes) => bytes.len(),
            _ => 0,
        };
        let sent = if flush {
            socket.send(message).await.is_ok()
        } else {
            futures::SinkExt::feed(socket, message).await.is_ok()
        };
        if sent {
            self.fleet.metrics.ws_bytes[encoding_index(self.encoding)]
                .fetch_add(bytes as u64, Ordering::Relaxed);
        }
        sent
    }

    /// Sends an event of this client's own (encoded for it).
    async fn send_event(&self, socket: &mut WebSocket, event: &FleetEvent) -> bool {
        self.write_event(socket, event, true).await
    }

    async fn write_event(&self, socket: &mut WebSocket, event: &FleetEvent, flush: bool) -> bool {
        match encode(event, self.encoding) {
            Some(message) => self.write(socket, message, flush).await,
            None => true,
        }
    }

    /// Writes what the subscription passes of a broadcast frame (the shared encoding when it
    /// passes whole), and with `flush` sends it out.
    async fn send_frame(&mut self, socket: &mut WebSocket, frame: &Frame, flush: bool) -> bool {
        match self.filter.pass(frame.event()) {
            Pass::Whole => match frame.message(self.encoding, &self.fleet.metrics) {
                Some(message) => self.write(socket, message, flush).await,
                None => true,
            },
            Pass::Part(event) => self.write_event(socket, &event, flush).await,
            Pass::Nothing => true,
        }
    }

    /// Sends `first` and the frames queued behind it (up to [`COALESCED_FRAMES`]) in one
    /// write; then tells the client if it lagged meanwhile.
    async fn send_queued(
        &mut self,
        socket: &mut WebSocket,
        events: &mut broadcast::Receiver<std::sync::Arc<Frame>>,
        first: std::sync::Arc<Frame>,
    ) -> bool {
        let mut next = Some(first);
        let mut written = 0;
        let mut pose_batches = Vec::new();
        let mut lagged = None;
        while let Some(frame) = next.take() {
            if !self.send_frame(socket, &frame, false).await {
                return false;
            }
            if matches!(frame.event(), FleetEvent::Poses { .. }) {
                pose_batches.push(frame.broadcast_at);
            }
            written += 1;
            if written < COALESCED_FRAMES {
                match events.try_recv() {
                    Ok(frame) => next = Some(frame),
                    Err(TryRecvError::Lagged(missed)) => lagged = Some(missed),
                    Err(TryRecvError::Empty | TryRecvError::Closed) => {}
                }
            }
        }
        if futures::SinkExt::flush(socket).await.is_err() {
            return false;
        }
        for broadcast_at in pose_batches {
            self.fleet.metrics.observe(Stage::Send, broadcast_at.elapsed());
        }
        match lagged {
            Some(missed) => self.on_lagged(socket, missed).await,
            None => true,
        }
    }

    /// The client missed `missed` frames: it is told so, and gets a fresh snapshot.
    async fn on_lagged(&self, socket: &mut WebSocket, missed: u64) -> bool {
        self.fleet.metrics.ws_lagged_frames.fetch_add(missed, Ordering::Relaxed);
        self.send_event(socket, &FleetEvent::Lagged { missed }).await
            && self.send_snapshot(socket).await
    }

    async fn send_snapshot(&self, socket: &mut WebSocket) -> bool {
        match self.fleet.ask(ApiRequest::Snapshot).await {
            Ok(fleet) => {
                let fleet = self.filter.snapshot(&fleet).unwrap_or(fleet);
                self.send_event(socket, &FleetEvent::Snapshot { fleet }).await
            }
            Err(_) => false,
        }
    }

    async fn on_message(
        &mut self,
        socket: &mut WebSocket,
        timer: &mut Option<Interval>,
        bytes: &[u8],
    ) -> bool {
        let fleet = &self.fleet;
        if bytes.len() > MAX_CLIENT_MESSAGE_BYTES {
            let error = ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                "message_too_large",
                format!(
                    "the message is {} bytes; at most {MAX_CLIENT_MESSAGE_BYTES} are accepted",
                    bytes.len()
                ),
            );
            fleet.metrics.reject("ws", error.kind);
            let event = FleetEvent::Error { status: 413, error: error.body() };
            return self.send_event(socket, &event).await;
        }
        let error = match proto::decode::<ClientMessage>(bytes) {
            Ok(ClientMessage::Resync) => return self.send_snapshot(socket).await,
            Ok(ClientMessage::Subscribe { subscription }) => match filter_of(&subscription) {
                Ok(filter) => {
                    self.filter = filter;
                    *timer = rate_timer(&self.filter);
                    return self.send_snapshot(socket).await;
                }
                Err(error) => error,
            },
            Ok(ClientMessage::Velocity { robot_id, velocity }) => {
                let limited = self.limiter.as_deref().and_then(|limiter| {
                    limiter.check(self.ip).err().map(|wait| crate::api::rate_limited(limiter, wait))
                });
                match limited {
                    Some(error) => error,
                    None => {
                        match fleet.ask(|reply| ApiRequest::Teleop(robot_id, velocity, reply)).await
                        {
                            Ok(Ok(_)) => return true,
                            Ok(Err(error)) => ApiError::from(error),
                            Err(gone) => ApiError::from(gone),
                        }
                    }
                }
            }
            Err(error) => ApiError::from_decode(bytes, error),
        };
        if error.status.is_client_error() {
            fleet.metrics.reject("ws", error.kind);
        }
        let event = FleetEvent::Error { status: error.status.as_u16(), error: error.body() };
        self.send_event(socket, &event).await
    }
}

/// A read failed: past [`MAX_WIRE_MESSAGE_BYTES`] (tungstenite's capacity error) the socket
/// closes with 1009 "message too big", on a protocol error with 1002; either is counted.
async fn close_after_read_error(socket: &mut WebSocket, fleet: &FleetHandle, error: &axum::Error) {
    let text = error.to_string();
    // tungstenite's `CapacityError`: "Space limit exceeded: Message too long: N > M".
    let (code, kind) = if text.contains("Space limit exceeded") || text.contains("too long") {
        (close_code::SIZE, "message_too_large")
    } else {
        (close_code::PROTOCOL, "protocol_error")
    };
    fleet.metrics.reject("ws", kind);
    let reason: String = text.chars().take(100).collect();
    let _ = socket.send(Message::Close(Some(CloseFrame { code, reason: reason.into() }))).await;
}
