//! The REST API (axum) and its generated OpenAPI 3.1 document.
//!
//! Bodies are read as bytes (size-limited) and decoded with `proto::decode`, so every bad
//! input — broken JSON, strings for numbers, missing fields, `1e400`, NaN — becomes a JSON
//! [`ApiError`] with a 4xx status and is counted in the metrics; nothing reaches the fleet.
//!
//! Write routes are guarded against cross-site requests from the pages an operator's browser
//! opens, with or without a token: a request that carries an `Origin` must come from the
//! coordinator's own origin or one the operator listed ([`AppState::allowed_origins`]), or
//! it is refused with 403 (`bad_origin`); and a body must be `Content-Type: application/json`,
//! or it is refused with 415 (`unsupported_media_type`), so no form or `text/plain` request,
//! which a browser sends without a CORS preflight, is ever decoded. Requests with no
//! `Origin` (curl, scripts) are not browser requests and pass that check.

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
    /// Origins besides the coordinator's own allowed to write and to open the WebSocket,
    /// normalized by [`normalize_origin`].
    pub allowed_origins: Arc<[String]>,
    /// Cancelled at shutdown; WebSocket sessions (which axum's graceful shutdown does not
    /// track) close on it.
    pub shutdown: tokio_util::sync::CancellationToken,
    /// Receives every write request and its response ([`observe_writes`]), if set.
    pub api_observer: Option<crate::ApiObserver>,
}

/// The whole HTTP surface: API, WebSocket, metrics, health, dashboard.
pub fn router(state: AppState) -> Router {
    let write = Router::new()
        .route("/api/robots/{id}/goal", post(post_goal).delete(delete_goal))
        .route("/api/robots/{id}/velocity", post(post_velocity))
        .route("/api/robots/{id}", axum::routing::delete(delete_robot))
        .route("/api/estop", post(post_estop).delete(delete_estop))
        .route_layer(middleware::from_fn_with_state(state.clone(), guard_write))
        .route_layer(middleware::from_fn_with_state(state.clone(), observe_writes));
    let read = Router::new()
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
    paths(get_robots, get_robot, delete_robot, post_goal, get_goal, delete_goal, post_velocity, post_estop, delete_estop, get_fleet, crate::ws::ws_doc, openapi_json, healthz, metrics),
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

fn robot_id(raw: &str, state: &AppState) -> Result<RobotId, ApiError> {
    RobotId::new(raw).map_err(|error| {
        state.fleet.metrics.reject("http", "invalid_robot_id");
        ApiError::new(StatusCode::NOT_FOUND, "unknown_robot", error.to_string())
    })
}

/// Decodes a body, turning every failure into a counted 4xx.
fn decode_body<T: DeserializeOwned + proto::Validate>(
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

/// Every write: the origin, the body's media type, then the token.
async fn guard_write(
    State(state): State<AppState>,
    headers: HeaderMap,
    request: Request,
    next: Next,
) -> Response {
    let checked = check_origin(&state, &headers, "http")
        .and_then(|()| check_content_type(&state, &headers))
        .and_then(|()| check_token(&state, &headers, None));
    match checked {
        Ok(()) => next.run(request).await,
        Err(error) => error.into_response(),
    }
}

/// `origin` as browsers send it: lowercase `http(s)://host[:port]` without a default port
/// or trailing slash. Errors say what is wrong (a path, another scheme, no host).
pub fn normalize_origin(origin: &str) -> Result<String, String> {
    let lower = origin.trim().to_ascii_lowercase();
    let origin = lower.strip_suffix('/').unwrap_or(&lower);
    let (scheme, authority) = origin
        .split_once("://")
        .ok_or_else(|| format!("`{origin}` is not an origin: expected scheme://host[:port]"))?;
    if !matches!(scheme, "http" | "https") {
        return Err(format!("`{origin}`: an origin's scheme is http or https"));
    }
    if authority.is_empty() || authority.contains(['/', '?', '#', '@', ' ']) {
        return Err(format!("`{origin}`: an origin is scheme://host[:port], with no path"));
    }
    let default_port = if scheme == "http" { ":80" } else { ":443" };
    let authority = authority.strip_suffix(default_port).unwrap_or(authority);
    Ok(format!("{scheme}://{authority}"))
}

/// Whether `origin` (normalized) is the origin the request was sent to: its `Host`.
fn is_same_origin(origin: &str, headers: &HeaderMap) -> bool {
    let Some(host) = headers.get(header::HOST).and_then(|value| value.to_str().ok()) else {
        return false;
    };
    ["http", "https"].into_iter().any(|scheme| {
        normalize_origin(&format!("{scheme}://{host}")).is_ok_and(|own| own == origin)
    })
}

/// A request with an `Origin` header (a browser's) must come from the coordinator's own
/// origin or a listed one; one without (curl, scripts) passes. Refusals are 403
/// `bad_origin`, counted under `source`.
pub fn check_origin(
    state: &AppState,
    headers: &HeaderMap,
    source: &'static str,
) -> Result<(), ApiError> {
    let Some(value) = headers.get(header::ORIGIN) else { return Ok(()) };
    let origin = value.to_str().ok().and_then(|value| normalize_origin(value).ok());
    let allowed = origin.as_deref().is_some_and(|origin| {
        is_same_origin(origin, headers) || state.allowed_origins.iter().any(|o| o == origin)
    });
    if allowed {
        return Ok(());
    }
    state.fleet.metrics.reject(source, "bad_origin");
    let shown = String::from_utf8_lossy(value.as_bytes()).chars().take(100).collect::<String>();
    Err(ApiError::new(
        StatusCode::FORBIDDEN,
        "bad_origin",
        format!(
            "requests from the page at `{shown}` are refused: only this coordinator's own \
             pages and the origins it was started with (--allow-origin) may write or watch"
        ),
    ))
}

/// A write's body must be `Content-Type: application/json`; a write with no body may omit
/// the header. Refusals are 415 `unsupported_media_type`.
fn check_content_type(state: &AppState, headers: &HeaderMap) -> Result<(), ApiError> {
    let detail = match headers.get(header::CONTENT_TYPE) {
        Some(value) => {
            let media_type = value
                .to_str()
                .ok()
                .and_then(|value| value.split(';').next())
                .map(|media_type| media_type.trim().to_ascii_lowercase());
            if media_type.as_deref() == Some("application/json") {
                return Ok(());
            }
            let shown =
                String::from_utf8_lossy(value.as_bytes()).chars().take(100).collect::<String>();
            format!("Content-Type `{shown}` is not accepted: send application/json")
        }
        None => {
            let has_body = headers.contains_key(header::TRANSFER_ENCODING)
                || headers.get(header::CONTENT_LENGTH).is_some_and(|length| {
                    length.to_str().ok().and_then(|n| n.parse::<u64>().ok()) != Some(0)
                });
            if !has_body {
                return Ok(());
            }
            "a request body needs Content-Type: application/json".to_owned()
        }
    };
    state.fleet.metrics.reject("http", "unsupported_media_type");
    Err(ApiError::new(StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type", detail))
}

/// Hands each write request and its response to `api_observer` (the recorder's `api` channel):
/// the outermost layer of the write routes, so refused requests (401, 4xx) are kept too.
/// Without an observer it only passes the request on. A full observer channel drops the
/// exchange (counted by the observer); the API never waits for it.
async fn observe_writes(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let Some(observer) = state.api_observer.clone() else { return next.run(request).await };
    let stamp_ms = crate::event_loop::now_ms();
    let method = request.method().to_string();
    let path = request.uri().path().to_owned();
    let (parts, body) = request.into_parts();
    let response = match axum::body::to_bytes(body, MAX_BODY_BYTES).await {
        Ok(bytes) => {
            let request_body = proto::ApiExchange::body_value(&bytes);
            let response =
                next.run(Request::from_parts(parts, axum::body::Body::from(bytes))).await;
            Ok((request_body, response))
        }
        Err(error) => {
            state.fleet.metrics.reject("http", "body_too_large");
            let detail = format!("{error} (limit {MAX_BODY_BYTES} bytes)");
            Err(ApiError::new(StatusCode::PAYLOAD_TOO_LARGE, "body_too_large", detail))
        }
    };
    let (request_body, response) = match response {
        Ok(done) => done,
        Err(error) => (serde_json::Value::Null, error.into_response()),
    };
    // The write routes' own small JSON bodies: collecting them cannot fail or grow unbounded.
    let (parts, body) = response.into_parts();
    let bytes = axum::body::to_bytes(body, usize::MAX).await.unwrap_or_default();
    let exchange = proto::ApiExchange {
        stamp_ms,
        method,
        path,
        status: parts.status.as_u16(),
        request: request_body,
        response: proto::ApiExchange::body_value(&bytes),
    };
    observer.offer(exchange);
    Response::from_parts(parts, axum::body::Body::from(bytes))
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
        (status = 403, body = ApiErrorBody), (status = 404, body = ApiErrorBody), (status = 409, body = ApiErrorBody),
        (status = 413, body = ApiErrorBody), (status = 415, body = ApiErrorBody), (status = 422, body = ApiErrorBody)),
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
    responses((status = 200, body = GoalStatus), (status = 401, body = ApiErrorBody), (status = 403, body = ApiErrorBody),
        (status = 404, body = ApiErrorBody), (status = 415, body = ApiErrorBody)),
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
        (status = 403, body = ApiErrorBody), (status = 404, body = ApiErrorBody), (status = 409, body = ApiErrorBody),
        (status = 415, body = ApiErrorBody), (status = 422, body = ApiErrorBody)),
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
    responses((status = 200, body = EstopView), (status = 401, body = ApiErrorBody), (status = 403, body = ApiErrorBody),
        (status = 415, body = ApiErrorBody)), security((), ("bearer" = [])))]
async fn post_estop(
    State(state): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    set_estop(&state, true, body).await
}

/// Release the fleet-wide e-stop (robots stay at zero until they get fresh goals).
#[utoipa::path(delete, path = "/api/estop", request_body(content = Option<EstopRequest>), responses((status = 200, body = EstopView), (status = 401, body = ApiErrorBody),
        (status = 403, body = ApiErrorBody), (status = 415, body = ApiErrorBody)),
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

#[cfg(test)]
mod tests {
    use super::{is_same_origin, normalize_origin};
    use axum::http::{HeaderMap, HeaderValue, header};

    #[test]
    fn origins_are_normalized_and_checked() {
        assert_eq!(normalize_origin("HTTP://Ops.Example:80/").as_deref(), Ok("http://ops.example"));
        assert_eq!(
            normalize_origin("https://ops.example:443").as_deref(),
            Ok("https://ops.example")
        );
        assert_eq!(
            normalize_origin("https://ops.example:8443").as_deref(),
            Ok("https://ops.example:8443")
        );
        for bad in
            ["ops.example", "ftp://ops.example", "http://", "http://a/b", "null", "http://u@h"]
        {
            assert!(normalize_origin(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_same_origin_is_the_host_the_request_came_to() {
        let mut headers = HeaderMap::new();
        headers.insert(header::HOST, HeaderValue::from_static("127.0.0.1:8080"));
        assert!(is_same_origin("http://127.0.0.1:8080", &headers));
        assert!(is_same_origin("https://127.0.0.1:8080", &headers));
        assert!(!is_same_origin("http://evil.example", &headers));
        assert!(!is_same_origin("http://127.0.0.1:8080.evil.example", &headers));
        assert!(!is_same_origin("http://127.0.0.1:8081", &headers));
        assert!(!is_same_origin("http://127.0.0.1:8080", &HeaderMap::new()), "no Host");
    }
}
