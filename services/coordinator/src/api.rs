//! The REST API (axum) and its generated OpenAPI 3.1 document.
//!
//! Bodies are read as bytes (size-limited) and decoded with `proto::decode`, so every bad
//! input — broken JSON, an array or a scalar for an object, an unknown field, strings for
//! numbers, missing fields, `1e400`, NaN — becomes a JSON [`ApiError`] with a 4xx status and
//! is counted in the metrics; nothing reaches the fleet.
//!
//! Limits:
//! - **Body size:** at most [`MAX_BODY_BYTES`] on every route: a larger `Content-Length` is
//!   refused with 413 before any handler runs, and the routes that read a body stop reading
//!   at the limit whatever the framing (chunked bodies too). A refused body of up to
//!   [`DRAINED_BODY_BYTES`] is read and discarded before the 413 goes out (unless the client
//!   asked `Expect: 100-continue` and so has not sent it), so a client that writes its whole
//!   body before it reads the answer gets the 413 rather than a connection reset; a larger
//!   one is cut off.
//! - **Rate:** write routes (goals, velocities, e-stops, missions, pose resets) allow each client address a burst
//!   and a sustained rate ([`crate::rate_limit`]); past it they answer 429 with
//!   `Retry-After` (seconds). Reads are not limited.
//! - **CORS:** off. No `Access-Control-Allow-*` header is ever sent, so a browser page from
//!   another origin cannot read the API's answers; the dashboard is served from the same
//!   origin and needs none.
//! - **Secrets:** the API token is never logged, and neither `Debug` of [`AppState`] nor of
//!   the coordinator's configuration shows it.
//!
//! Write routes are guarded against cross-site requests from the pages an operator's browser
//! opens, with or without a token: a request that carries an `Origin` must come from the
//! coordinator's own origin or one the operator listed ([`AppState::allowed_origins`]), or
//! it is refused with 403 (`bad_origin`); and a body must be `Content-Type: application/json`,
//! or it is refused with 415 (`unsupported_media_type`), so no form or `text/plain` request,
//! which a browser sends without a CORS preflight, is ever decoded. Requests with no
//! `Origin` (curl, scripts) are not browser requests and pass that check.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{ConnectInfo, DefaultBodyLimit, Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, Uri, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use proto::{
    ApiErrorBody, DriveGoal, EstopRequest, EstopView, FieldInfo, FleetSnapshot, GoalStatus,
    RobotId, RobotState, RobotView, TeleopReply, TeleopRequest,
};
use serde::Deserialize;
use serde::de::DeserializeOwned;
use serde_json::Value;
use subtle::ConstantTimeEq;
use utoipa::OpenApi;

use crate::error::ApiError;
use crate::event_loop::{ApiRequest, FleetHandle};
use crate::rate_limit::ClientLimiter;

/// Largest accepted request body, bytes.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// Largest refused body that is still read (and thrown away) before its 413 is sent, bytes.
/// Closing a connection with unread bytes resets it, and a client still writing then sees
/// the reset instead of the answer.
pub const DRAINED_BODY_BYTES: u64 = 1024 * 1024;

/// Longest the server spends reading a refused body before it answers anyway.
const DRAIN_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

/// Shared state of the HTTP handlers. Its `Debug` never shows the token.
#[derive(Clone)]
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
    /// The site robots drive on: its bounds are the goal's bounds in the OpenAPI document,
    /// its geometry is `GET /api/site`.
    pub site: Arc<site::Site>,
    /// `GET /api/site`'s body, encoded once ([`site::Site::view`]).
    pub site_json: axum::body::Bytes,
    /// The write routes' per-client rate limit, if any.
    pub limiter: Option<Arc<ClientLimiter>>,
}

impl std::fmt::Debug for AppState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AppState")
            .field("api_token", &self.api_token.as_ref().map(|_| "<redacted>"))
            .field("site", &self.site.name())
            .field("limiter", &self.limiter)
            .finish_non_exhaustive()
    }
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
        .route("/api/robots/{id}/estop", post(post_robot_estop).delete(delete_robot_estop))
        .route("/api/estop", post(post_estop).delete(delete_estop))
        .route_layer(middleware::from_fn_with_state(state.clone(), guard_write))
        // A client over its rate is refused before its token is even checked.
        .route_layer(middleware::from_fn_with_state(state.clone(), limit_rate))
        // Outermost: the recorder sees refused requests too.
        .route_layer(middleware::from_fn_with_state(state.clone(), observe_writes));
    let read = Router::new()
        .merge(mission_read)
        .route("/api/robots", get(get_robots))
        .route("/api/robots/{id}", get(get_robot))
        .route("/api/robots/{id}/goal", get(get_goal))
        .route("/api/fleet", get(get_fleet))
        .route("/api/site", get(get_site))
        .route("/api/coordinator", get(get_coordinator))
        .route("/api/ws", get(crate::ws::ws_handler))
        .route("/api/openapi.json", get(openapi_json))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics));
    read.merge(write)
        .fallback(fallback)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(middleware::from_fn_with_state(state.clone(), limit_body))
        .with_state(state)
}

/// The generated OpenAPI document (without the per-run field bounds: see
/// [`openapi_document`]).
#[derive(OpenApi)]
#[openapi(
    info(title = "xdrive fleet coordinator", description = "REST and WebSocket API of the X-drive fleet. Units are in field names (x_m, ttl_ms); the floor frame F is fixed to the field, the robot frame R has +Y to the front and +X to the right, headings are counter-clockwise from F to R. Request bodies are JSON objects and refuse unknown fields. Write routes are rate-limited per client (429 with Retry-After); every route refuses bodies over 64 KiB (413)."),
    paths(get_robots, get_robot, delete_robot, post_goal, get_goal, delete_goal, post_velocity, post_robot_estop, delete_robot_estop, post_estop, delete_estop, get_fleet, get_site, get_coordinator, crate::ws::ws_doc, openapi_json, healthz, metrics,
        crate::mission_api::post_mission, crate::mission_api::get_mission, crate::mission_api::delete_mission,
        crate::mission_api::pause_mission, crate::mission_api::resume_mission, crate::mission_api::append_waypoints,
        crate::mission_api::put_pose, crate::mission_api::post_fleet_mission, crate::mission_api::get_missions,
        crate::mission_api::delete_fleet_mission, crate::mission_api::get_fleet_mission,
        crate::mission_api::delete_parking),
    components(schemas(proto::FleetEvent, proto::ClientMessage)),
    tags(
        (name = "robots", description = "The fleet view: every robot ever seen."),
        (name = "site", description = "The site: its bounds, obstacles, keepout and speed zones, and its map."),
        (name = "goals", description = "Point-to-point goals and teleop velocities."),
        (name = "estop", description = "Emergency stops: the whole fleet, or one robot."),
        (name = "missions", description = "Waypoint missions of one robot, and missions the fleet places."),
        (name = "live", description = "The WebSocket: a snapshot, then events."),
        (name = "service", description = "Health, metrics and this document."),
    ),
    modifiers(&BearerAuth, &SharedResponses)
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

/// Adds the statuses that come from the layers rather than the handlers: 413 (body limit)
/// everywhere, 503 (shutting down) on every route that asks the fleet loop, and 401 (token),
/// 403 (origin), 415 (content type) and 429 (rate limit, with `Retry-After`) on the write routes (those with a security
/// requirement).
struct SharedResponses;

impl utoipa::Modify for SharedResponses {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::{HeaderBuilder, ObjectBuilder, RefOr, ResponseBuilder, Type};
        let error = |description: &str| {
            ResponseBuilder::new().description(description).content(
                "application/json",
                utoipa::openapi::Content::new(Some(RefOr::Ref(
                    utoipa::openapi::Ref::from_schema_name("ApiErrorBody"),
                ))),
            )
        };
        for (path, item) in &mut openapi.paths.paths {
            let asks_the_loop = !matches!(path.as_str(), "/api/openapi.json" | "/api/ws");
            let operations = [&mut item.get, &mut item.post, &mut item.put, &mut item.delete];
            for operation in operations.into_iter().flatten() {
                let responses = &mut operation.responses.responses;
                let mut add = |status: &str, response: ResponseBuilder| {
                    responses.entry(status.to_owned()).or_insert_with(|| response.build().into());
                };
                add("413", error("Request body over 64 KiB (`body_too_large`)."));
                if asks_the_loop {
                    add("503", error("The coordinator is shutting down (`shutting_down`)."));
                }
                if operation.security.is_some() {
                    add(
                        "403",
                        error(
                            "A browser page from another origin (`bad_origin`): only this coordinator's own pages and the origins it was started with may write.",
                        ),
                    );
                    add(
                        "415",
                        error(
                            "A body that is not `Content-Type: application/json` (`unsupported_media_type`).",
                        ),
                    );
                    add(
                        "401",
                        error(
                            "A valid `Authorization: Bearer TOKEN` is required (`unauthorized`); only when the coordinator has a token.",
                        ),
                    );
                    let retry_after = HeaderBuilder::new()
                        .schema(ObjectBuilder::new().schema_type(Type::Integer).minimum(Some(1)))
                        .description(Some("Seconds until the next write request fits."))
                        .build();
                    add(
                        "429",
                        error("Too many write requests from this client (`rate_limited`).")
                            .header("Retry-After", retry_after),
                    );
                }
            }
        }
    }
}

/// The OpenAPI document of this coordinator: [`ApiDoc`] with the goal's `x_m` and `y_m`
/// bounded by `field`, and the e-stop bodies marked optional (an empty body or an object).
pub fn openapi_document(field: FieldInfo) -> Result<Value, serde_json::Error> {
    let mut doc = serde_json::to_value(ApiDoc::openapi())?;
    let goal = &mut doc["components"]["schemas"]["DriveGoal"]["properties"];
    for (axis, extent) in [("x_m", field.width_m), ("y_m", field.height_m)] {
        goal[axis]["minimum"] = Value::from(0.0);
        goal[axis]["maximum"] = Value::from(extent);
    }
    heading_and_tolerance_bounds(goal);
    mission_bounds(&mut doc["components"]["schemas"], field);
    for path in ["/api/estop", "/api/robots/{id}/estop"] {
        for method in ["post", "delete"] {
            if let Some(body) = doc["paths"][path][method].get_mut("requestBody") {
                body["required"] = Value::Bool(false);
            }
        }
    }
    camel_case_links(&mut doc);
    Ok(doc)
}

/// The bounds the mission bodies are checked against (`proto::mission`), stated on their
/// schemas as for [`DriveGoal`]: utoipa takes literals only, and none on an untagged enum's
/// variants.
fn mission_bounds(schemas: &mut Value, field: FieldInfo) {
    let waypoint = &mut schemas["Waypoint"]["properties"];
    heading_and_tolerance_bounds(waypoint);
    let reset_heading = &mut schemas["PoseReset"]["properties"]["heading_rad"];
    reset_heading["minimum"] = Value::from(-proto::goal::MAX_HEADING_RAD);
    reset_heading["maximum"] = Value::from(proto::goal::MAX_HEADING_RAD);
    let waypoint = &mut schemas["Waypoint"]["properties"];
    waypoint["dwell_s"]["minimum"] = Value::from(0.0);
    waypoint["dwell_s"]["maximum"] = Value::from(proto::MAX_DWELL_S);
    // Waypoints and pose resets lie on the field (the robot's footprint clear of the wall is
    // a 409: it depends on the robot).
    for schema in ["Waypoint", "PoseReset"] {
        let point = &mut schemas[schema]["properties"];
        for (axis, extent) in [("x_m", field.width_m), ("y_m", field.height_m)] {
            point[axis]["minimum"] = Value::from(0.0);
            point[axis]["maximum"] = Value::from(extent);
        }
    }
    for body in ["MissionRequest", "MissionAppend"] {
        let waypoints = &mut schemas[body]["properties"]["waypoints"];
        waypoints["minItems"] = Value::from(1);
        waypoints["maxItems"] = Value::from(proto::MAX_MISSION_WAYPOINTS);
    }
    // Whole numbers of their Rust types (a `format` alone does not bound them).
    let priority = &mut schemas["MissionRequest"]["properties"]["priority"];
    priority["minimum"] = Value::from(i32::MIN);
    priority["maximum"] = Value::from(i32::MAX);
    schemas["MissionAppend"]["properties"]["mission_update_id"]["maximum"] = Value::from(u64::MAX);
    if let Some(variants) = schemas["Repeat"]["oneOf"].as_array_mut() {
        for count in variants.iter_mut().filter(|variant| variant["type"] == "integer") {
            count["minimum"] = Value::from(1);
            count["maximum"] = Value::from(proto::MAX_MISSION_ROUNDS);
        }
    }
}

/// The heading and tolerance bounds of a goal's or a waypoint's `properties`
/// (`proto::goal`'s constants; utoipa takes literals only).
fn heading_and_tolerance_bounds(properties: &mut Value) {
    use proto::goal::{
        MAX_HEADING_RAD, MAX_TOLERANCE_M, MAX_TOLERANCE_RAD, MIN_TOLERANCE_M, MIN_TOLERANCE_RAD,
    };
    properties["heading_rad"]["minimum"] = Value::from(-MAX_HEADING_RAD);
    properties["heading_rad"]["maximum"] = Value::from(MAX_HEADING_RAD);
    for (name, min, max) in [
        ("tolerance_m", MIN_TOLERANCE_M, MAX_TOLERANCE_M),
        ("tolerance_rad", MIN_TOLERANCE_RAD, MAX_TOLERANCE_RAD),
    ] {
        properties[name]["minimum"] = Value::from(min);
        properties[name]["maximum"] = Value::from(max);
    }
}

/// utoipa 5.5 serializes a Link Object's fields in snake case (`operation_id`); OpenAPI
/// spells them `operationId`, `operationRef`, `requestBody`, and tools (Schemathesis'
/// stateful phase) ignore a link without them.
fn camel_case_links(doc: &mut Value) {
    let Some(paths) = doc["paths"].as_object_mut() else { return };
    let operations =
        paths.values_mut().filter_map(Value::as_object_mut).flat_map(|item| item.values_mut());
    for operation in operations {
        let Some(responses) = operation["responses"].as_object_mut() else { continue };
        for response in responses.values_mut() {
            let Some(links) = response.get_mut("links").and_then(Value::as_object_mut) else {
                continue;
            };
            for link in links.values_mut().filter_map(Value::as_object_mut) {
                for (snake, camel) in [
                    ("operation_id", "operationId"),
                    ("operation_ref", "operationRef"),
                    ("request_body", "requestBody"),
                ] {
                    if let Some(value) = link.remove(snake) {
                        link.insert(camel.to_owned(), value);
                    }
                }
            }
        }
    }
}

/// Parses a robot id from the path: a malformed one is a 400, not an unknown robot.
pub(crate) fn robot_id(raw: &str, state: &AppState) -> Result<RobotId, ApiError> {
    RobotId::new(raw).map_err(|error| {
        state.fleet.metrics.reject("http", "invalid_robot_id");
        ApiError::new(StatusCode::BAD_REQUEST, "invalid_robot_id", error.to_string())
    })
}

/// Decodes a body, turning every failure into a counted 4xx (the metric's `kind` is the
/// reply's `error`, as on the WebSocket).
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
        let error = ApiError::from_decode(&bytes, error);
        state.fleet.metrics.reject("http", error.kind);
        error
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

/// The client's address, from the connection (unspecified when the router is served
/// without connection info).
fn client_ip(request: &Request) -> IpAddr {
    request
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map_or(IpAddr::V4(Ipv4Addr::UNSPECIFIED), |ConnectInfo(addr)| addr.ip())
}

/// Whole seconds to wait, at least 1 (`Retry-After`).
fn retry_after_s(wait: std::time::Duration) -> u64 {
    wait.as_secs_f64().ceil().max(1.0) as u64
}

/// The 429 `rate_limited` error of a write past `limiter`'s budget, `wait` before the next is
/// allowed (the REST write routes and the WebSocket's `velocity` messages).
pub(crate) fn rate_limited(limiter: &ClientLimiter, wait: std::time::Duration) -> ApiError {
    let limit = limiter.limit();
    ApiError::new(
        StatusCode::TOO_MANY_REQUESTS,
        "rate_limited",
        format!(
            "more than {} write requests per second (burst {}) from this client; retry in {} s",
            limit.per_s,
            limit.burst,
            retry_after_s(wait)
        ),
    )
}

async fn limit_rate(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let Some(limiter) = state.limiter.as_deref() else { return next.run(request).await };
    match limiter.check(client_ip(&request)) {
        Ok(()) => next.run(request).await,
        Err(wait) => {
            state.fleet.metrics.reject("http", "rate_limited");
            let retry_after_s = retry_after_s(wait);
            let mut response = rate_limited(limiter, wait).into_response();
            response.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(retry_after_s));
            response
        }
    }
}

/// Every route: a declared body over [`MAX_BODY_BYTES`] is refused before any handler runs.
async fn limit_body(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let declared = request
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|value| value.to_str().ok())
        .and_then(|value| value.trim().parse::<u64>().ok());
    if let Some(len) = declared.filter(|len| *len > MAX_BODY_BYTES as u64) {
        state.fleet.metrics.reject("http", "body_too_large");
        let waits_for_continue = request
            .headers()
            .get(header::EXPECT)
            .is_some_and(|value| value.as_bytes().eq_ignore_ascii_case(b"100-continue"));
        if len <= DRAINED_BODY_BYTES && !waits_for_continue {
            discard_body(request.into_body(), DRAINED_BODY_BYTES).await;
        }
        return ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "body_too_large",
            format!("the request body is over the limit of {MAX_BODY_BYTES} bytes"),
        )
        .into_response();
    }
    next.run(request).await
}

/// Reads and drops `body` until its end, `max_bytes`, an error or [`DRAIN_TIMEOUT`].
async fn discard_body(body: axum::body::Body, max_bytes: u64) {
    use futures::StreamExt as _;
    let mut chunks = body.into_data_stream();
    let mut read_bytes = 0_u64;
    let read = async {
        while let Some(Ok(chunk)) = chunks.next().await {
            read_bytes += chunk.len() as u64;
            if read_bytes > max_bytes {
                break;
            }
        }
    };
    // Timing out only means the 413 goes out with the body unread.
    let _ = tokio::time::timeout(DRAIN_TIMEOUT, read).await;
}

/// The token of an `Authorization` header value `Bearer TOKEN`; the scheme is
/// case-insensitive (RFC 9110 §11.1) and any run of spaces may follow it.
fn bearer_token(value: &str) -> Option<&str> {
    let (scheme, token) = value.trim().split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then(|| token.trim_start())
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
        .and_then(bearer_token)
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

/// Filters of `GET /api/robots`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotsQuery {
    /// Only robots in this state.
    state: Option<RobotState>,
    /// Only these robots: comma-separated ids or patterns.
    robots: Option<String>,
}

/// Every robot ever seen, in natural id order (r0, r1, r2, …, r10); `?state=` and
/// `?robots=` narrow the list.
#[utoipa::path(get, path = "/api/robots", tag = "robots",
    params(("state" = Option<RobotState>, Query, description = "Only robots in this state"),
        ("robots" = Option<String>, Query, description = "Only these robots: comma-separated ids or patterns (`*` any run, `?` one character)", example = "r1,r2*",
            pattern = "^[A-Za-z0-9_*?-]{1,64}(,[A-Za-z0-9_*?-]{1,64})*$")),
    responses((status = 200, body = [RobotView],
        links(("GetRobot" = (operation_id = "get_robot", parameters(("id" = "$response.body#/0/robot_id")))))),
        (status = 400, description = "Unreadable query string or robot pattern (`invalid_query`).", body = proto::ApiErrorBody)))]
async fn get_robots(
    State(state): State<AppState>,
    query: Result<Query<RobotsQuery>, QueryRejection>,
) -> Result<Json<Vec<RobotView>>, ApiError> {
    let invalid = |detail: String| {
        state.fleet.metrics.reject("http", "invalid_query");
        ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", detail)
    };
    let Query(query) = query.map_err(|rejection| invalid(rejection.body_text()))?;
    let subscription = proto::StreamSubscription {
        robots: query.robots.as_deref().map(crate::stream::pattern_list),
        ..Default::default()
    };
    let filter = crate::stream::StreamFilter::from_subscription(&subscription).map_err(invalid)?;
    let snapshot = state.fleet.ask(ApiRequest::Snapshot).await?;
    let mut robots = filter.snapshot(&snapshot).map_or(snapshot.robots, |thinner| thinner.robots);
    if let Some(wanted) = query.state {
        robots.retain(|view| view.state == wanted);
    }
    Ok(Json(robots))
}

/// One robot: pose, velocity, state, last seen, status, goal (and truth when simulated).
#[utoipa::path(get, path = "/api/robots/{id}", tag = "robots",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    responses(
        (status = 200, body = RobotView, links(
            ("GetGoal" = (operation_id = "get_goal", parameters(("id" = "$response.body#/robot_id")))),
            ("PostGoal" = (operation_id = "post_goal", parameters(("id" = "$response.body#/robot_id")))),
            ("DeleteGoal" = (operation_id = "delete_goal", parameters(("id" = "$response.body#/robot_id")))),
            ("PostVelocity" = (operation_id = "post_velocity", parameters(("id" = "$response.body#/robot_id")))),
            ("PostRobotEstop" = (operation_id = "post_robot_estop", parameters(("id" = "$response.body#/robot_id")))),
            ("DeleteRobotEstop" = (operation_id = "delete_robot_estop", parameters(("id" = "$response.body#/robot_id")))),
            ("PostMission" = (operation_id = "post_mission", parameters(("id" = "$response.body#/robot_id")))),
            ("GetMission" = (operation_id = "get_mission", parameters(("id" = "$response.body#/robot_id")))),
            ("PutPose" = (operation_id = "put_pose", parameters(("id" = "$response.body#/robot_id")))),
        )),
        (status = 400, description = "Not a valid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "No robot with this id was ever seen (`unknown_robot`).", body = ApiErrorBody)))]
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
#[utoipa::path(delete, path = "/api/robots/{id}", tag = "robots",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    responses((status = 204, description = "Removed."),
        (status = 400, description = "Not a valid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`).", body = ApiErrorBody),
        (status = 409, description = "The robot is online or stale (`robot_not_offline`).", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn delete_robot(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let result = state.fleet.ask(|reply| ApiRequest::RemoveRobot(robot_id, reply)).await?;
    counted(&state, result).map(|()| StatusCode::NO_CONTENT)
}

/// Drive the robot to a pose in the floor frame; preempts its current goal or teleop.
///
/// `x_m` and `y_m` must lie on the field (see the schema's bounds) with the robot's footprint
/// on the site: inside its wall, clear of its obstacles and keepout zones (409 `target_in_wall`, `target_in_obstacle`, `target_in_keepout`), reachable by a route round them (409 `no_route`), and the target must not overlap the target of
/// another robot's active goal (409 `target_conflict`) nor a robot that will not move out of
/// the way (409 `target_occupied`: offline, e-stopped, paused, held); refused with 409 while
/// the fleet e-stop or the robot's own e-stop is engaged (as the coordinator set it or as the
/// robot reports it), while the robot is offline or has no pose yet, or while two robot
/// processes publish under its id.
#[utoipa::path(post, path = "/api/robots/{id}/goal", tag = "goals",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    request_body = DriveGoal,
    responses(
        (status = 202, body = GoalStatus, links(
            ("GetGoal" = (operation_id = "get_goal", parameters(("id" = "$response.body#/robot_id")))),
            ("DeleteGoal" = (operation_id = "delete_goal", parameters(("id" = "$response.body#/robot_id")))),
        )),
        (status = 400, description = "Malformed JSON (`malformed_json`), an unreadable body (`unreadable_body`) or an invalid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`).", body = ApiErrorBody),
        (status = 409, description = "The robot cannot take goals now: `estopped`, `robot_estopped`, `robot_unavailable`, `duplicate_robot_id`, `target_conflict`, `target_in_wall`, `target_in_obstacle`, `target_in_keepout` (the robot's footprint would cross the wall or overlap the obstacle or keepout zone the detail names), `no_route` (no route round the site's obstacles reaches the target), `target_occupied` (a robot that will not move out of the way stands there), `robot_is_replay`, `hardware_fault` (its motor controller is silent, disconnected or e-stopped).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not a valid goal (`invalid_body`, `invalid_goal`): not an object, an unknown field, a missing field, a value out of bounds.", body = ApiErrorBody)),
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

/// The robot's current or last goal (a canceled or finished goal stays readable).
#[utoipa::path(get, path = "/api/robots/{id}/goal", tag = "goals",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    responses((status = 200, body = GoalStatus),
        (status = 400, description = "Not a valid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`), or it never had a goal (`no_goal`).", body = ApiErrorBody)))]
async fn get_goal(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<GoalStatus>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let result = state.fleet.ask(|reply| ApiRequest::GetGoal(robot_id, reply)).await?;
    counted(&state, result).map(Json)
}

/// Cancel the robot's goal: it is sent zero velocity, then nothing. A goal that already
/// ended is returned unchanged.
#[utoipa::path(delete, path = "/api/robots/{id}/goal", tag = "goals",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    responses((status = 200, body = GoalStatus),
        (status = 400, description = "Not a valid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`), or it never had a goal (`no_goal`).", body = ApiErrorBody)),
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
/// goal. The reply says what was sent and whether avoidance limited it. Refused with 409 beyond
/// the robot's own published limits, for an offline robot or under an e-stop.
#[utoipa::path(post, path = "/api/robots/{id}/velocity", tag = "goals",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    request_body = TeleopRequest,
    responses((status = 202, body = TeleopReply),
        (status = 400, description = "Malformed JSON (`malformed_json`), an unreadable body (`unreadable_body`) or an invalid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`).", body = ApiErrorBody),
        (status = 409, description = "The robot cannot be driven now: `estopped`, `robot_estopped`, `robot_unavailable`, `duplicate_robot_id`, `robot_is_replay`, `hardware_fault`, `beyond_robot_limits` (faster than the robot's own published limits).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not a valid velocity (`invalid_body`, `invalid_goal`).", body = ApiErrorBody)),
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

/// The optional body of an e-stop route: empty (no byte at all), or an [`EstopRequest`]
/// object. Whitespace alone is not an empty body: it is malformed JSON, like any other text
/// that is not an object.
fn estop_reason(
    state: &AppState,
    body: Result<Bytes, BytesRejection>,
) -> Result<Option<String>, ApiError> {
    match body {
        Ok(bytes) if bytes.is_empty() => Ok(None),
        body => Ok(decode_body::<EstopRequest>(state, body)?.reason),
    }
}

async fn set_estop(
    state: &AppState,
    engaged: bool,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    let reason = estop_reason(state, body)?;
    tracing::warn!(engaged, reason = reason.as_deref().unwrap_or(""), "fleet e-stop via API");
    let engaged = state.fleet.ask(|reply| ApiRequest::Estop(engaged, reply)).await??;
    Ok(Json(EstopView { engaged }))
}

/// Engage the fleet-wide e-stop: every robot latches at zero power; active goals abort.
#[utoipa::path(post, path = "/api/estop", tag = "estop",
    request_body(content = EstopRequest, description = "Optional: an empty body, or a JSON object."),
    responses((status = 200, body = EstopView),
        (status = 400, description = "Malformed JSON (`malformed_json`) or an unreadable body (`unreadable_body`).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not an e-stop request (`invalid_body`): not an object, an unknown field, a reason over 256 characters.", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn post_estop(
    State(state): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    set_estop(&state, true, body).await
}

/// Release the fleet-wide e-stop (robots stay at zero until they get fresh goals).
#[utoipa::path(delete, path = "/api/estop", tag = "estop",
    request_body(content = EstopRequest, description = "Optional: an empty body, or a JSON object."),
    responses((status = 200, body = EstopView),
        (status = 400, description = "Malformed JSON (`malformed_json`) or an unreadable body (`unreadable_body`).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not an e-stop request (`invalid_body`).", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn delete_estop(
    State(state): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    set_estop(&state, false, body).await
}

async fn set_robot_estop(
    state: &AppState,
    id: &str,
    engaged: bool,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    let robot_id = robot_id(id, state)?;
    let reason = estop_reason(state, body)?;
    tracing::warn!(robot = %robot_id, engaged, reason = reason.as_deref().unwrap_or(""), "robot e-stop via API");
    let result = state.fleet.ask(|reply| ApiRequest::RobotEstop(robot_id, engaged, reply)).await?;
    counted(state, result).map(|engaged| Json(EstopView { engaged }))
}

/// Engage one robot's own e-stop (published on `fleet/v1/robots/{id}/estop`): it latches at
/// zero power and its active goal aborts. The coordinator holds it (re-announced every 0.5 s)
/// until `DELETE`; goals and velocities to the robot get 409 meanwhile.
#[utoipa::path(post, path = "/api/robots/{id}/estop", tag = "estop",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    request_body(content = EstopRequest, description = "Optional: an empty body, or a JSON object."),
    responses((status = 200, body = EstopView),
        (status = 400, description = "Malformed JSON (`malformed_json`), an unreadable body (`unreadable_body`) or an invalid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "No robot with this id was ever seen (`unknown_robot`).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not an e-stop request (`invalid_body`).", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn post_robot_estop(
    State(state): State<AppState>,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    set_robot_estop(&state, &id, true, body).await
}

/// Release one robot's own e-stop, whoever engaged it (this API or a command over Zenoh).
/// Goals are accepted again once the robot's status reports it released.
#[utoipa::path(delete, path = "/api/robots/{id}/estop", tag = "estop",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    request_body(content = EstopRequest, description = "Optional: an empty body, or a JSON object."),
    responses((status = 200, body = EstopView),
        (status = 400, description = "Malformed JSON (`malformed_json`), an unreadable body (`unreadable_body`) or an invalid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "No robot with this id was ever seen (`unknown_robot`).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not an e-stop request (`invalid_body`).", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
async fn delete_robot_estop(
    State(state): State<AppState>,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<EstopView>, ApiError> {
    set_robot_estop(&state, &id, false, body).await
}

/// The whole fleet: robots, field, e-stop.
#[utoipa::path(get, path = "/api/fleet", tag = "robots", responses((status = 200, body = FleetSnapshot)))]
async fn get_fleet(State(state): State<AppState>) -> Result<Json<FleetSnapshot>, ApiError> {
    Ok(Json(state.fleet.ask(ApiRequest::Snapshot).await?))
}

/// The site's geometry, for any client: its bounds, obstacles, keepout and speed zones
/// (named polygons, floor frame, m) and its occupancy grid (run-length encoded, as
/// `nav_msgs/OccupancyGrid`'s values). The same for every request of a run.
#[utoipa::path(get, path = "/api/site", tag = "site", responses((status = 200, body = proto::SiteView)))]
async fn get_site(State(state): State<AppState>) -> Response {
    ([(axum::http::header::CONTENT_TYPE, "application/json")], state.site_json.clone())
        .into_response()
}

/// This coordinator: its name, whether it leads (failover: two coordinators on one shared
/// store are a leader and its standby; a standby serves reads and refuses writes with 503
/// `not_leader`), its epoch, and where the fleet state is kept.
#[utoipa::path(get, path = "/api/coordinator", tag = "service",
    responses((status = 200, body = crate::leadership::CoordinatorInfo)))]
async fn get_coordinator(
    State(state): State<AppState>,
) -> Result<Json<crate::leadership::CoordinatorInfo>, ApiError> {
    Ok(Json(state.fleet.ask(ApiRequest::Coordinator).await?))
}

/// This document.
#[utoipa::path(get, path = "/api/openapi.json", tag = "service",
    responses((status = 200, description = "OpenAPI 3.1 document", content_type = "application/json", body = Object),
        (status = 500, description = "The document could not be generated (`openapi`).", body = ApiErrorBody)))]
async fn openapi_json(State(state): State<AppState>) -> Response {
    match openapi_document(state.site.field_info()) {
        Ok(document) => Json(document).into_response(),
        Err(error) => {
            ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "openapi", error.to_string())
                .into_response()
        }
    }
}

/// Liveness: 200 while the fleet loop runs.
#[utoipa::path(get, path = "/healthz", tag = "service",
    responses((status = 200, description = "ok", content_type = "text/plain", body = String)))]
async fn healthz(State(state): State<AppState>) -> Result<&'static str, ApiError> {
    state.fleet.ask(ApiRequest::Counters).await?;
    Ok("ok")
}

/// Prometheus metrics: poses ingested, goals by outcome, rejected inputs, WebSocket clients,
/// lagged frames, duplicate robot ids.
#[utoipa::path(get, path = "/metrics", tag = "service",
    responses((status = 200, description = "Prometheus text format", content_type = "text/plain", body = String)))]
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
    use super::*;
    use axum::http::{HeaderMap, HeaderValue, header};

    #[test]
    fn the_bearer_scheme_is_case_insensitive() {
        for value in [
            "Bearer s3cret",
            "bearer s3cret",
            "BEARER s3cret",
            "bEaReR   s3cret",
            " Bearer s3cret ",
        ] {
            assert_eq!(bearer_token(value), Some("s3cret"), "{value:?}");
        }
        for value in ["Basic s3cret", "Bearers3cret", "Bearer", "", "Token s3cret"] {
            assert_ne!(bearer_token(value), Some("s3cret"), "{value:?}");
        }
    }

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

    #[test]
    fn the_document_states_the_field_and_optional_estop_bodies() -> Result<(), serde_json::Error> {
        let doc = openapi_document(FieldInfo { width_m: 5.0, height_m: 2.5 })?;
        let goal = &doc["components"]["schemas"]["DriveGoal"]["properties"];
        assert_eq!(
            (goal["x_m"]["minimum"].as_f64(), goal["x_m"]["maximum"].as_f64()),
            (Some(0.0), Some(5.0))
        );
        assert_eq!(goal["y_m"]["maximum"].as_f64(), Some(2.5));
        assert_eq!(goal["tolerance_m"]["minimum"].as_f64(), Some(0.005), "{goal}");
        assert_eq!(goal["tolerance_rad"]["maximum"].as_f64(), Some(std::f64::consts::PI));
        assert_eq!(goal["tolerance_rad"]["minimum"].as_f64(), Some(0.005), "{goal}");
        assert_eq!(goal["heading_rad"]["maximum"].as_f64(), Some(10_000.0), "{goal}");
        let schemas = &doc["components"]["schemas"];
        for schema in ["Waypoint", "PoseReset"] {
            let heading = &schemas[schema]["properties"]["heading_rad"];
            assert_eq!(heading["minimum"].as_f64(), Some(-10_000.0), "{schema}: {heading}");
        }
        for path in ["/api/estop", "/api/robots/{id}/estop"] {
            for method in ["post", "delete"] {
                let operation = &doc["paths"][path][method];
                assert_eq!(operation["requestBody"]["required"], false, "{method} {path}");
                for status in ["200", "401", "413", "422", "429", "503"] {
                    assert!(operation["responses"][status].is_object(), "{method} {path} {status}");
                }
            }
        }
        let read = &doc["paths"]["/api/robots"]["get"]["responses"];
        assert!(read["413"].is_object() && read["429"].is_null() && read["401"].is_null());
        let link =
            &doc["paths"]["/api/robots/{id}"]["get"]["responses"]["200"]["links"]["PostGoal"];
        assert_eq!(link["operationId"], "post_goal", "{link}");
        assert!(link.get("operation_id").is_none(), "{link}");
        let tags: Vec<&str> = doc["tags"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|t| t["name"].as_str())
            .collect();
        assert!(tags.iter().all(|tag| !tag.contains("::")), "{tags:?}");
        Ok(())
    }
}
