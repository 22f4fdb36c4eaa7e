//! `GET /api/ws`: the live fleet for browsers.
//!
//! On connect the client gets a snapshot, then the event stream (pose batches per loop, state
//! changes, goal changes). Every client reads the shared broadcast channel at its own pace
//! through its own bounded queue: a client that falls behind skips ahead, is told how much it
//! missed (`lagged`), and gets a fresh snapshot. It never slows other clients or the loop.
//!
//! Clients may send `velocity` (teleop) and `resync`; a bad message gets an `error` frame with
//! a 4xx status and the socket stays open. A browser's handshake (one with an `Origin`) must
//! come from the coordinator's own origin or a listed one, with or without a token (so no
//! other site's page can watch or drive the fleet); when a token is configured the socket
//! also needs `?token=`.

use std::sync::atomic::Ordering;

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

/// Largest accepted client message, bytes.
pub const MAX_CLIENT_MESSAGE_BYTES: usize = 4 * 1024;

/// Query parameters of the WebSocket.
#[derive(Debug, Deserialize)]
pub struct WsQuery {
    /// Bearer token, when the coordinator has one.
    token: Option<String>,
}

/// The WebSocket: a snapshot, then `FleetEvent`s; accepts `ClientMessage`s.
#[utoipa::path(get, path = "/api/ws", params(("token" = Option<String>, Query, description = "API token, when configured")),
    responses((status = 101, description = "Switching to the WebSocket protocol; frames are FleetEvent JSON", body = proto::FleetEvent),
        (status = 401, body = proto::ApiErrorBody), (status = 403, body = proto::ApiErrorBody)))]
pub fn ws_doc() {}

/// Upgrades to the fleet WebSocket after the token and origin checks.
pub async fn ws_handler(
    State(state): State<AppState>,
    Query(query): Query<WsQuery>,
    headers: HeaderMap,
    upgrade: Result<WebSocketUpgrade, WebSocketUpgradeRejection>,
) -> Response {
    if let Err(error) = check_origin(&state, &headers, "ws")
        .and_then(|()| check_token(&state, &headers, query.token.as_deref()))
    {
        return error.into_response();
    }
    // The checks come before the upgrade, so a plain GET learns whether it is accepted.
    let upgrade = match upgrade {
        Ok(upgrade) => upgrade,
        Err(rejection) => {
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
        .max_message_size(MAX_CLIENT_MESSAGE_BYTES)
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
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => open = false,
                Some(Ok(_)) => {}
            },
        }
    }
    fleet.metrics.ws_clients.fetch_sub(1, Ordering::Relaxed);
}

async fn on_client_message(socket: &mut WebSocket, fleet: &FleetHandle, bytes: &[u8]) -> bool {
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
