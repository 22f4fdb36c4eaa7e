//! `GET /api/ws`: the live fleet for browsers.
//!
//! On connect the client gets a snapshot, then the event stream (pose batches per loop, state
//! changes, goal changes). Every client reads the shared broadcast channel at its own pace
//! through its own bounded queue: a client that falls behind skips ahead, is told how much it
//! missed (`lagged`), and gets a fresh snapshot. It never slows other clients or the loop.
//!
//! Clients may send `velocity` (teleop) and `resync`; a bad message gets an `error` frame with
//! a 4xx status and the socket stays open. That includes a message over
//! [`MAX_CLIENT_MESSAGE_BYTES`] (413, `message_too_large`): the socket reads messages up to
//! [`MAX_WIRE_MESSAGE_BYTES`] so that it can answer them, and only a message beyond that
//! closes it, with close code 1009 ("message too big"). A browser's handshake (one with an
//! `Origin`) must come from the coordinator's own origin or a listed one, with or without a
//! token (so no other site's page can watch or drive the fleet); when a token is configured
//! the socket also needs `?token=`.

use std::sync::atomic::Ordering;

use axum::extract::rejection::QueryRejection;
use axum::extract::ws::rejection::WebSocketUpgradeRejection;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code};
use axum::extract::{Query, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use proto::{ClientMessage, FleetEvent};
use serde::Deserialize;
use tokio::sync::broadcast::error::RecvError;
use tokio_util::sync::CancellationToken;

use crate::api::{AppState, check_origin, check_token};
use crate::error::ApiError;
use crate::event_loop::{ApiRequest, FleetHandle};

/// Largest accepted client message, bytes; a longer one gets an `error` frame (413).
pub const MAX_CLIENT_MESSAGE_BYTES: usize = 4 * 1024;

/// Largest message the socket reads at all, bytes: beyond it the socket closes with 1009.
pub const MAX_WIRE_MESSAGE_BYTES: usize = 64 * 1024;

/// Query parameters of the WebSocket.
#[derive(Debug, Deserialize)]
pub struct WsQuery {
    /// Bearer token, when the coordinator has one.
    token: Option<String>,
}

/// The WebSocket: a snapshot, then `FleetEvent`s; accepts `ClientMessage`s (at most
/// 4 096 bytes each: a longer one gets an `error` frame and the socket stays open).
#[utoipa::path(get, path = "/api/ws", tag = "live", params(("token" = Option<String>, Query, description = "API token, when configured")),
    responses((status = 101, description = "Switching to the WebSocket protocol; frames are FleetEvent JSON", body = proto::FleetEvent),
        (status = 400, description = "Unreadable query string (`invalid_query`).", body = proto::ApiErrorBody),
        (status = 401, description = "A valid token is required (`unauthorized`); only when the coordinator has one.", body = proto::ApiErrorBody),
        (status = 403, description = "The Origin does not match the Host (`bad_origin`); only when the coordinator has a token.", body = proto::ApiErrorBody),
        (status = 426, description = "Not a WebSocket handshake (`websocket_required`).", body = proto::ApiErrorBody)))]
pub fn ws_doc() {}

/// Upgrades to the fleet WebSocket after the token and origin checks.
pub async fn ws_handler(
    State(state): State<AppState>,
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
    let fleet = state.fleet.clone();
    let shutdown = state.shutdown.clone();
    upgrade
        .max_message_size(MAX_WIRE_MESSAGE_BYTES)
        .max_frame_size(MAX_WIRE_MESSAGE_BYTES)
        .on_upgrade(move |socket| client(socket, fleet, shutdown))
}

async fn send_event(socket: &mut WebSocket, event: &FleetEvent) -> bool {
    match serde_json::to_string(event) {
        Ok(text) => socket.send(Message::Text(text.into())).await.is_ok(),
        Err(_) => true,
    }
}

async fn send_snapshot(socket: &mut WebSocket, fleet: &FleetHandle) -> bool {
    match fleet.ask(ApiRequest::Snapshot).await {
        Ok(snapshot) => send_event(socket, &FleetEvent::Snapshot { fleet: snapshot }).await,
        Err(_) => false,
    }
}

async fn client(mut socket: WebSocket, fleet: FleetHandle, shutdown: CancellationToken) {
    fleet.metrics.ws_clients.fetch_add(1, Ordering::Relaxed);
    // Subscribe before the snapshot so nothing between the two is lost.
    let mut events = fleet.subscribe();
    let mut open = send_snapshot(&mut socket, &fleet).await;
    while open {
        tokio::select! {
            _ = shutdown.cancelled() => {
                // What the loop said last (the goals it ended at shutdown) goes out first.
                while let Ok(frame) = events.try_recv() {
                    if socket.send(Message::Text(frame.as_ref().into())).await.is_err() {
                        break;
                    }
                }
                // 1001 "going away": the browser reconnects to the next coordinator.
                let close = CloseFrame { code: close_code::AWAY, reason: "coordinator shutting down".into() };
                let _ = socket.send(Message::Close(Some(close))).await;
                open = false;
            }
            received = events.recv() => match received {
                Ok(frame) => open = socket.send(Message::Text(frame.as_ref().into())).await.is_ok(),
                Err(RecvError::Lagged(missed)) => {
                    fleet.metrics.ws_lagged_frames.fetch_add(missed, Ordering::Relaxed);
                    open = send_event(&mut socket, &FleetEvent::Lagged { missed }).await
                        && send_snapshot(&mut socket, &fleet).await;
                }
                Err(RecvError::Closed) => open = false,
            },
            message = socket.recv() => match message {
                Some(Ok(Message::Text(text))) => open = on_client_message(&mut socket, &fleet, text.as_bytes()).await,
                Some(Ok(Message::Binary(bytes))) => open = on_client_message(&mut socket, &fleet, &bytes).await,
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

async fn on_client_message(socket: &mut WebSocket, fleet: &FleetHandle, bytes: &[u8]) -> bool {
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
        return send_event(socket, &FleetEvent::Error { status: 413, error: error.body() }).await;
    }
    let error = match proto::decode::<ClientMessage>(bytes) {
        Ok(ClientMessage::Resync) => return send_snapshot(socket, fleet).await,
        Ok(ClientMessage::Velocity { robot_id, velocity }) => {
            match fleet.ask(|reply| ApiRequest::Teleop(robot_id, velocity, reply)).await {
                Ok(Ok(_)) => return true,
                Ok(Err(error)) => ApiError::from(error),
                Err(gone) => ApiError::from(gone),
            }
        }
        Err(error) => ApiError::from_decode(bytes, error),
    };
    if error.status.is_client_error() {
        fleet.metrics.reject("ws", error.kind);
    }
    send_event(socket, &FleetEvent::Error { status: error.status.as_u16(), error: error.body() })
        .await
}
