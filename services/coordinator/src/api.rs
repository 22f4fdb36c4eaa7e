//! The REST API (axum) and its generated OpenAPI 3.1 document.
//!
//! Bodies are read as bytes (size-limited) and decoded with `proto::decode`, so every bad
//! input — broken JSON, strings for numbers, missing fields, `1e400`, NaN — becomes a JSON
//! [`ApiError`] with a 4xx status and is counted in the metrics; nothing reaches the fleet.

use std::sync::Arc;

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::{HeaderMap, Method, StatusCode, Uri, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use proto::{
    ApiErrorBody, DriveGoal, EstopRequest, EstopView, FleetSnapshot, GoalStatus, RobotId,
    RobotView, TeleopReply, TeleopRequest,
};
use serde::de::DeserializeOwned;
use subtle::ConstantTimeEq;
use utoipa::OpenApi;

use crate::error::ApiError;
use crate::event_loop::{ApiRequest, FleetHandle};

/// Largest accepted request body, bytes.
pub const MAX_BODY_BYTES: usize = 16 * 1024;

/// Shared state of the HTTP handlers.
#[derive(Debug, Clone)]
pub struct AppState {
    /// The fleet loop.
    pub fleet: FleetHandle,
    /// Bearer token for write routes (and the WebSocket), if configured.
    pub api_token: Option<Arc<str>>,
    /// Cancelled at shutdown; WebSocket sessions (which axum's graceful shutdown does not
    /// track) close on it.
    pub shutdown: tokio_util::sync::CancellationToken,
}

/// The whole HTTP surface: API, WebSocket, metrics, health, dashboard.
pub fn router(state: AppState) -> Router {
    // Missions, dispatch and the pose reset (crate::mission_api).
    let (mission_read, mission_write) = crate::mission_api::routes();
    let write = Router::new()
        .merge(mission_write)
        .route("/api/robots/{id}/goal", post(post_goal).delete(delete_goal))
        .route("/api/robots/{id}/velocity", post(post_velocity))
        .route("/api/robots/{id}", axum::routing::delete(delete_robot))
        .route("/api/estop", post(post_estop).delete(delete_estop))
        .route_layer(middleware::from_fn_with_state(state.clone(), require_token));
    let read = Router::new()
        .merge(mission_read)
        .route("/api/robots", get(get_robots))
        .route("/api/robots/{id}", get(get_robot))
        .route("/api/robots/{id}/goal", get(get_goal))
        .route("/api/fleet", get(get_fleet))
        .route("/api/ws", get(crate::ws::ws_handler))
        .route("/api/openapi.json", get(openapi_json))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics));
    read.merge(write)
        .fallback(fallback)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .with_state(state)
}

/// The generated OpenAPI document.
#[derive(OpenApi)]
#[openapi(
    info(title = "xdrive fleet coordinator", description = "REST and WebSocket API of the X-drive fleet. Units are in field names; frames follow KINEMATICS.md."),
    paths(get_robots, get_robot, delete_robot, post_goal, get_goal, delete_goal, post_velocity, post_estop, delete_estop, get_fleet, crate::ws::ws_doc, openapi_json, healthz, metrics,
        crate::mission_api::post_mission, crate::mission_api::get_mission, crate::mission_api::delete_mission,
        crate::mission_api::pause_mission, crate::mission_api::resume_mission, crate::mission_api::append_waypoints,
        crate::mission_api::put_pose, crate::mission_api::post_fleet_mission, crate::mission_api::get_missions,
        crate::mission_api::delete_fleet_mission),
    components(schemas(proto::FleetEvent, proto::ClientMessage)),
    modifiers(&BearerAuth)
)]
pub struct ApiDoc;

struct BearerAuth;

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
    }
}

pub(crate) fn robot_id(raw: &str, state: &AppState) -> Result<RobotId, ApiError> {
    RobotId::new(raw).map_err(|error| {
        state.fleet.metrics.reject("http", "invalid_robot_id");
        ApiError::new(StatusCode::NOT_FOUND, "unknown_robot", error.to_string())
    })
}

/// Decodes a body, turning every failure into a counted 4xx.
pub(crate) fn decode_body<T: DeserializeOwned + proto::Validate>(
    state: &AppState,
    body: Result<Bytes, BytesRejection>,
) -> Result<T, ApiError> {
    let bytes = body.map_err(|rejection| {
        let status = rejection.status();
        let kind = if status == StatusCode::PAYLOAD_TOO_LARGE {
            "body_too_large"
        } else {
            "unreadable_body"
        };
        state.fleet.metrics.reject("http", kind);
        ApiError::new(status, kind, format!("{rejection} (limit {MAX_BODY_BYTES} bytes)"))
    })?;
    proto::decode::<T>(&bytes).map_err(|error| {
        state.fleet.metrics.reject("http", error.kind());
        ApiError::from_decode(&bytes, error)
    })
}

fn counted<T>(
    state: &AppState,
    result: Result<T, crate::fleet::FleetError>,
) -> Result<T, ApiError> {
    result.map_err(|error| {
        let error = ApiError::from(error);
        if error.status.is_client_error() {
            state.fleet.metrics.reject("http", error.kind);
        }
        error
    })
}

async fn require_token(
    State(state): State<AppState>,
    headers: HeaderMap,
    request: Request,
    next: Next,
) -> Response {
    match check_token(&state, &headers, None) {
        Ok(()) => next.run(request).await,
        Err(error) => error.into_response(),
    }
}

/// Checks `Authorization: Bearer TOKEN` (or `query_token`) against the configured token in
/// constant time. Open when no token is configured.
pub fn check_token(
    state: &AppState,
    headers: &HeaderMap,
    query_token: Option<&str>,
) -> Result<(), ApiError> {
    let Some(expected) = state.api_token.as_deref() else { return Ok(()) };
    let presented = headers
        .get(header::AUTHORIZATION)
        .and_then(|value| value.to_str().ok())
        .and_then(|value| value.strip_prefix("Bearer "))
        .or(query_token);
    let ok = presented.is_some_and(|token| bool::from(token.as_bytes().ct_eq(expected.as_bytes())));
    if ok {
        Ok(())
    } else {
        state.fleet.metrics.reject("http", "unauthorized");
        Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "a valid bearer token is required",
        ))
    }
}

/// Every robot ever seen, sorted by id.
#[utoipa::path(get, path = "/api/robots", responses((status = 200, body = [RobotView])))]
async fn get_robots(State(state): State<AppState>) -> Result<Json<Vec<RobotView>>, ApiError> {
    let snapshot = state.fleet.ask(ApiRequest::Snapshot).await?;
    Ok(Json(snapshot.robots))
}

/// One robot: pose, velocity, state, last seen, status, goal (and truth when simulated).
#[utoipa::path(get, path = "/api/robots/{id}", params(("id" = String, Path)),
    responses((status = 200, body = RobotView), (status = 404, body = ApiErrorBody)))]
async fn get_robot(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<RobotView>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let view = state.fleet.ask(|reply| ApiRequest::Robot(robot_id.clone(), reply)).await?;
    counted(&state, view.ok_or(crate::fleet::FleetError::UnknownRobot(robot_id))).map(Json)
}

/// Remove an offline robot from the fleet view (it was taken off the field): it stops being an
/// obstacle to the others. 409 while it is online or stale.
#[utoipa::path(delete, path = "/api/robots/{id}", params(("id" = String, Path)),
    responses((status = 204, description = "removed"), (status = 401, body = ApiErrorBody), (status = 404, body = ApiErrorBody),
        (status = 409, body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn delete_robot(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let result = state.fleet.ask(|reply| ApiRequest::RemoveRobot(robot_id, reply)).await?;
    counted(&state, result).map(|()| StatusCode::NO_CONTENT)
}

/// Drive the robot to a pose in the floor frame; preempts its current goal or teleop. The
/// target must keep the robot's footprint inside the walls (422), and must not overlap the
/// target of another robot's active goal (409).
#[utoipa::path(post, path = "/api/robots/{id}/goal", params(("id" = String, Path)), request_body = DriveGoal,
    responses((status = 202, body = GoalStatus), (status = 400, body = ApiErrorBody), (status = 401, body = ApiErrorBody),
        (status = 404, body = ApiErrorBody), (status = 409, body = ApiErrorBody), (status = 413, body = ApiErrorBody),
        (status = 422, body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn post_goal(
    State(state): State<AppState>,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<GoalStatus>), ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let goal: DriveGoal = decode_body(&state, body)?;
    let result = state.fleet.ask(|reply| ApiRequest::SetGoal(robot_id, goal, reply)).await?;
    counted(&state, result).map(|status| (StatusCode::ACCEPTED, Json(status)))
}

/// The robot's current or last goal.
#[utoipa::path(get, path = "/api/robots/{id}/goal", params(("id" = String, Path)),
    responses((status = 200, body = GoalStatus), (status = 404, body = ApiErrorBody)))]
async fn get_goal(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<GoalStatus>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let result = state.fleet.ask(|reply| ApiRequest::GetGoal(robot_id, reply)).await?;
    counted(&state, result).map(Json)
}

/// Cancel the robot's goal: it is sent zero velocity, then nothing.
#[utoipa::path(delete, path = "/api/robots/{id}/goal", params(("id" = String, Path)),
    responses((status = 200, body = GoalStatus), (status = 401, body = ApiErrorBody), (status = 404, body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn delete_goal(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<GoalStatus>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let result = state.fleet.ask(|reply| ApiRequest::CancelGoal(robot_id, reply)).await?;
    counted(&state, result).map(Json)
}

/// Teleop: a velocity the coordinator keeps applying for `ttl_ms`, through collision
/// avoidance like a goal's, so it cannot drive the robot into another; preempts the current
/// goal. The reply says what was sent and whether avoidance limited it. Refused (422) beyond
/// the robot's own published limits; 409 for an offline robot or under the fleet e-stop.
#[utoipa::path(post, path = "/api/robots/{id}/velocity", params(("id" = String, Path)), request_body = TeleopRequest,
    responses((status = 202, body = TeleopReply), (status = 400, body = ApiErrorBody), (status = 401, body = ApiErrorBody),
        (status = 404, body = ApiErrorBody), (status = 409, body = ApiErrorBody), (status = 422, body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn post_velocity(
    State(state): State<AppState>,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<TeleopReply>), ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let request: TeleopRequest = decode_body(&state, body)?;
    let result = state.fleet.ask(|reply| ApiRequest::Teleop(robot_id, request, reply)).await?;
    counted(&state, result).map(|goal| (StatusCode::ACCEPTED, Json(goal)))
}

async fn set_estop(
    state: &AppState,
    engaged: bool,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    let reason = match body {
        Ok(bytes) if bytes.is_empty() => None,
        body => decode_body::<EstopRequest>(state, body)?.reason,
    };
    tracing::warn!(engaged, reason = reason.as_deref().unwrap_or(""), "fleet e-stop via API");
    let engaged = state.fleet.ask(|reply| ApiRequest::Estop(engaged, reply)).await?;
    Ok(Json(EstopView { engaged }))
}

/// Engage the fleet-wide e-stop: every robot latches at zero power; active goals abort.
#[utoipa::path(post, path = "/api/estop", request_body(content = Option<EstopRequest>),
    responses((status = 200, body = EstopView), (status = 401, body = ApiErrorBody)), security((), ("bearer" = [])))]
async fn post_estop(
    State(state): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    set_estop(&state, true, body).await
}

/// Release the fleet-wide e-stop (robots stay at zero until they get fresh goals).
#[utoipa::path(delete, path = "/api/estop", request_body(content = Option<EstopRequest>), responses((status = 200, body = EstopView), (status = 401, body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn delete_estop(
    State(state): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    set_estop(&state, false, body).await
}

/// The whole fleet: robots, field, e-stop.
#[utoipa::path(get, path = "/api/fleet", responses((status = 200, body = FleetSnapshot)))]
async fn get_fleet(State(state): State<AppState>) -> Result<Json<FleetSnapshot>, ApiError> {
    Ok(Json(state.fleet.ask(ApiRequest::Snapshot).await?))
}

/// This document.
#[utoipa::path(get, path = "/api/openapi.json", responses((status = 200, description = "OpenAPI 3.1 document")))]
async fn openapi_json() -> Response {
    match ApiDoc::openapi().to_json() {
        Ok(json) => ([(header::CONTENT_TYPE, "application/json")], json).into_response(),
        Err(error) => {
            ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "openapi", error.to_string())
                .into_response()
        }
    }
}

/// Liveness: 200 while the fleet loop runs.
#[utoipa::path(get, path = "/healthz", responses((status = 200, description = "ok"), (status = 503, body = ApiErrorBody)))]
async fn healthz(State(state): State<AppState>) -> Result<&'static str, ApiError> {
    state.fleet.ask(ApiRequest::Counters).await?;
    Ok("ok")
}

/// Prometheus metrics: poses ingested, goals by outcome, rejected inputs, WebSocket clients,
/// lagged frames.
#[utoipa::path(get, path = "/metrics", responses((status = 200, description = "Prometheus text format")))]
async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let fleet = state.fleet.ask(ApiRequest::Counters).await?;
    let text = state.fleet.metrics.render(&fleet);
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text).into_response())
}

async fn fallback(State(state): State<AppState>, method: Method, uri: Uri) -> Response {
    if method == Method::GET
        && !uri.path().starts_with("/api/")
        && let Some(response) = crate::assets::asset(uri.path())
    {
        return response;
    }
    state.fleet.metrics.reject("http", "not_found");
    ApiError::new(StatusCode::NOT_FOUND, "not_found", format!("no route {method} {}", uri.path()))
        .into_response()
}

async fn method_not_allowed(method: Method, uri: Uri) -> Response {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("{method} is not allowed on {}", uri.path()),
    )
    .into_response()
}
