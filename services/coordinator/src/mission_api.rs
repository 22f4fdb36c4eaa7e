//! REST routes of missions, fleet dispatch and the pose reset (merged into [`crate::api`]).
//!
//! | route | body | reply |
//! |---|---|---|
//! | `POST /api/robots/{id}/mission` | [`MissionRequest`] | 202 [`MissionStatus`] |
//! | `GET /api/robots/{id}/mission` | – | the current or last [`MissionStatus`] |
//! | `DELETE /api/robots/{id}/mission` | – | the canceled [`MissionStatus`] |
//! | `POST /api/robots/{id}/mission/pause`, `…/resume` | – | [`MissionStatus`] |
//! | `POST /api/robots/{id}/mission/waypoints` | [`MissionAppend`] | [`MissionStatus`] |
//! | `PUT /api/robots/{id}/pose` | [`PoseReset`] | 202 [`SetPose`] (as sent to the robot) |
//! | `POST /api/missions` | [`MissionRequest`] | 202 [`MissionStatus`] (queued or accepted) |
//! | `GET /api/missions` | – | `[MissionStatus]` by id |
//! | `GET /api/missions/{mission_id}` | – | that [`MissionStatus`] |
//! | `DELETE /api/missions/{mission_id}` | – | the canceled [`MissionStatus`] |
//! | `DELETE /api/robots/{id}/parking` | – | the [`RobotView`], held where it stands |

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::routing::{get, post, put};
use proto::{
    ApiErrorBody, MissionAppend, MissionRequest, MissionStatus, PoseReset, RobotView, SetPose,
};
use serde::Deserialize;

use crate::api::{AppState, decode_body, robot_id};
use crate::error::ApiError;
use crate::event_loop::OnStoreFailure;
use crate::fleet::{Fleet, MissionError};

/// The routes that change something (behind the token) and the read-only ones.
pub fn routes() -> (Router<AppState>, Router<AppState>) {
    let write = Router::new()
        .route("/api/robots/{id}/mission", post(post_mission).delete(delete_mission))
        .route("/api/robots/{id}/mission/pause", post(pause_mission))
        .route("/api/robots/{id}/mission/resume", post(resume_mission))
        .route("/api/robots/{id}/mission/waypoints", post(append_waypoints))
        .route("/api/robots/{id}/pose", put(put_pose))
        .route("/api/missions", post(post_fleet_mission))
        .route("/api/missions/{mission_id}", axum::routing::delete(delete_fleet_mission))
        .route("/api/robots/{id}/parking", axum::routing::delete(delete_parking));
    let read = Router::new()
        .route("/api/robots/{id}/mission", get(get_mission))
        .route("/api/missions", get(get_missions))
        .route("/api/missions/{mission_id}", get(get_fleet_mission));
    (read, write)
}

impl From<MissionError> for ApiError {
    fn from(error: MissionError) -> Self {
        let (status, kind) = match &error {
            MissionError::Fleet(fleet) => return ApiError::from(fleet.clone()),
            MissionError::NoMission(_) => (StatusCode::NOT_FOUND, "no_mission"),
            MissionError::UnknownMission(_) => (StatusCode::NOT_FOUND, "unknown_mission"),
            MissionError::StaleUpdate { .. } => (StatusCode::CONFLICT, "stale_update"),
            MissionError::WrongState { .. } => (StatusCode::CONFLICT, "mission_state"),
            MissionError::QueueFull => (StatusCode::CONFLICT, "queue_full"),
            // An append is judged against the waypoints the mission already has: a conflict
            // with the mission, which the schema cannot state.
            MissionError::TooManyWaypoints(_) => (StatusCode::CONFLICT, "too_many_waypoints"),
            MissionError::Moving { .. } => (StatusCode::CONFLICT, "robot_moving"),
            MissionError::Busy(_) => (StatusCode::CONFLICT, "robot_busy"),
        };
        Self::new(status, kind, error.to_string())
    }
}

/// Runs `job` on the fleet and counts a refusal like every other bad request.
///
/// `on_failure`: what its change does if it cannot be stored; reads are
/// [`OnStoreFailure::Read`] (no copy for an undo, nothing stored, served by a standby too).
async fn on_fleet<T: Send + 'static>(
    state: &AppState,
    on_failure: OnStoreFailure,
    job: impl FnOnce(&mut Fleet, u64) -> Result<(T, Vec<crate::fleet::Effect>), MissionError>
    + Send
    + 'static,
) -> Result<T, ApiError> {
    let result = state
        .fleet
        .run(on_failure, move |fleet, now_ms| match job(fleet, now_ms) {
            Ok((value, effects)) => (Ok(value), effects),
            Err(error) => (Err(error), Vec::new()),
        })
        .await?;
    result.map_err(MissionError::from).and_then(|result| result).map_err(|error| {
        let error = ApiError::from(error);
        if error.status.is_client_error() {
            state.fleet.metrics.reject("http", error.kind);
        }
        error
    })
}

/// Give the robot a mission: waypoints (pass-through unless `stop`; the last always stops)
/// and `repeat` (a count or `"forever"`). Preempts its goal, teleop or mission.
///
/// Waypoints must lie on the field (see the schema's bounds; at most 100) with the robot's
/// footprint on the site: inside its wall, clear of its obstacles and keepout zones (409 `target_in_wall`, `target_in_obstacle`, `target_in_keepout`); refused with 409 while the robot may
/// not take commands (as for goals: an e-stop, offline, no pose yet, two processes under its
/// id, a recording played back).
#[utoipa::path(post, path = "/api/robots/{id}/mission", tag = "missions",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    request_body = MissionRequest,
    responses(
        (status = 202, body = MissionStatus, links(
            ("GetMission" = (operation_id = "get_mission", parameters(("id" = "$response.body#/robot_id")))),
            ("PauseMission" = (operation_id = "pause_mission", parameters(("id" = "$response.body#/robot_id")))),
            ("ResumeMission" = (operation_id = "resume_mission", parameters(("id" = "$response.body#/robot_id")))),
            ("AppendWaypoints" = (operation_id = "append_waypoints", parameters(("id" = "$response.body#/robot_id")))),
            ("DeleteMission" = (operation_id = "delete_mission", parameters(("id" = "$response.body#/robot_id")))),
        )),
        (status = 400, description = "Malformed JSON (`malformed_json`), an unreadable body (`unreadable_body`) or an invalid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`).", body = ApiErrorBody),
        (status = 409, description = "The robot cannot take a mission now: `estopped`, `robot_estopped`, `robot_unavailable`, `duplicate_robot_id`, `robot_is_replay`, `hardware_fault`, `target_in_wall`, `target_in_obstacle`, `target_in_keepout` (the robot's footprint would cross the wall or overlap an obstacle or keepout zone at a waypoint, named in the detail), `target_occupied` (a waypoint on a robot that will not move out of the way).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not a valid mission (`invalid_body`, `invalid_goal`): not an object, an unknown field, a missing field, a value out of bounds, a waypoint off the field.", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
pub(crate) async fn post_mission(
    State(state): State<AppState>,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<MissionStatus>), ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let request: MissionRequest = decode_body(&state, body)?;
    let status = on_fleet(&state, OnStoreFailure::Undo, move |fleet, now_ms| {
        fleet.start_mission(&robot_id, request, now_ms)
    })
    .await?;
    Ok((StatusCode::ACCEPTED, Json(status)))
}

/// The robot's current or last mission (an ended mission stays readable).
#[utoipa::path(get, path = "/api/robots/{id}/mission", tag = "missions",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    responses((status = 200, body = MissionStatus),
        (status = 400, description = "Not a valid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`), or it never had a mission (`no_mission`).", body = ApiErrorBody)))]
pub(crate) async fn get_mission(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<MissionStatus>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    on_fleet(&state, OnStoreFailure::Read, move |fleet, _| {
        Ok((fleet.robot_mission(&robot_id)?, Vec::new()))
    })
    .await
    .map(Json)
}

/// Cancel the robot's mission (it gets one zero velocity). An ended one is returned as is.
#[utoipa::path(delete, path = "/api/robots/{id}/mission", tag = "missions",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    responses((status = 200, body = MissionStatus),
        (status = 400, description = "Not a valid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`), or it never had a mission (`no_mission`).", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
pub(crate) async fn delete_mission(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<MissionStatus>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    on_fleet(&state, OnStoreFailure::Keep, move |fleet, now_ms| {
        fleet.cancel_robot_mission(&robot_id, now_ms)
    })
    .await
    .map(Json)
}

/// Pause the robot's mission (reason `requested`): it stops and holds still. Pausing a
/// paused mission changes nothing; 409 for an ended mission.
#[utoipa::path(post, path = "/api/robots/{id}/mission/pause", tag = "missions",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    responses((status = 200, body = MissionStatus),
        (status = 400, description = "Not a valid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`), or it never had a mission (`no_mission`).", body = ApiErrorBody),
        (status = 409, description = "The mission has ended (`mission_state`).", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
pub(crate) async fn pause_mission(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<MissionStatus>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    on_fleet(&state, OnStoreFailure::Keep, move |fleet, now_ms| {
        fleet.pause_robot_mission(&robot_id, now_ms)
    })
    .await
    .map(Json)
}

/// Resume a paused mission from where the robot is, toward its current waypoint. 409 when
/// it is not paused, or while the robot may not take commands (an e-stop, offline, …).
#[utoipa::path(post, path = "/api/robots/{id}/mission/resume", tag = "missions",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    responses((status = 200, body = MissionStatus),
        (status = 400, description = "Not a valid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`), or it never had a mission (`no_mission`).", body = ApiErrorBody),
        (status = 409, description = "The mission is not paused (`mission_state`), or the robot cannot take commands now: `estopped`, `robot_estopped`, `robot_unavailable`, `duplicate_robot_id`, `robot_is_replay`, `hardware_fault` (its motor controller is silent, disconnected or e-stopped).", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
pub(crate) async fn resume_mission(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<MissionStatus>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    on_fleet(&state, OnStoreFailure::Undo, move |fleet, now_ms| {
        fleet.resume_robot_mission(&robot_id, now_ms)
    })
    .await
    .map(Json)
}

/// Append waypoints to the robot's mission (an order update): `mission_update_id` must be
/// above the mission's (409 when stale); reached waypoints never change; the mission's total
/// stays within 100 (409, as it depends on the mission).
#[utoipa::path(post, path = "/api/robots/{id}/mission/waypoints", tag = "missions",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    request_body = MissionAppend,
    responses((status = 200, body = MissionStatus),
        (status = 400, description = "Malformed JSON (`malformed_json`), an unreadable body (`unreadable_body`) or an invalid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`), or it never had a mission (`no_mission`).", body = ApiErrorBody),
        (status = 409, description = "The mission has ended (`mission_state`), the update id is not above the mission's (`stale_update`), the mission would hold over 100 waypoints (`too_many_waypoints`), the robot's footprint would cross the wall or overlap an obstacle or keepout zone at a waypoint (`target_in_wall`, `target_in_obstacle`, `target_in_keepout`), or a waypoint is on a robot that will not move out of the way (`target_occupied`).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not a valid append (`invalid_body`, `invalid_goal`): not an object, an unknown field, a missing field, a value out of bounds, a waypoint off the field.", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
pub(crate) async fn append_waypoints(
    State(state): State<AppState>,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<MissionStatus>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let append: MissionAppend = decode_body(&state, body)?;
    on_fleet(&state, OnStoreFailure::Undo, move |fleet, now_ms| {
        fleet.append_robot_mission(&robot_id, append, now_ms)
    })
    .await
    .map(Json)
}

/// Set the robot's odometry pose (re-localization; a simulator's truth does not move). It
/// goes to the robot on `fleet/v1/robots/{id}/set_pose` and is applied between two loops.
/// 409 while the robot moves (over 0.02 m/s or 0.05 rad/s), drives a goal, teleop or a
/// running mission, or may not take commands (as for goals), and for a pose whose footprint
/// would cross the wall or reach another robot's (both margins); 422 off the field.
#[utoipa::path(put, path = "/api/robots/{id}/pose", tag = "robots",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    request_body = PoseReset,
    responses((status = 202, body = SetPose),
        (status = 400, description = "Malformed JSON (`malformed_json`), an unreadable body (`unreadable_body`) or an invalid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`).", body = ApiErrorBody),
        (status = 409, description = "The robot's pose cannot be reset now: it moves (`robot_moving`), drives a goal, teleop or a running mission (`robot_busy`), the pose would put its footprint across the wall or onto an obstacle or keepout zone (`target_in_wall`, `target_in_obstacle`, `target_in_keepout`) or onto another robot's (`pose_overlaps_robot`), or it cannot take commands: `estopped`, `robot_estopped`, `robot_unavailable`, `duplicate_robot_id`, `robot_is_replay`, `hardware_fault` (its motor controller is silent, disconnected or e-stopped).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not a valid pose (`invalid_body`, `invalid_goal`): not an object, an unknown field, a missing field, a position off the field.", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
pub(crate) async fn put_pose(
    State(state): State<AppState>,
    Path(id): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<SetPose>), ApiError> {
    let robot_id = robot_id(&id, &state)?;
    let pose: PoseReset = decode_body(&state, body)?;
    let sent =
        on_fleet(&state, OnStoreFailure::Undo, move |fleet, _| fleet.reset_pose(&robot_id, pose))
            .await?;
    Ok((StatusCode::ACCEPTED, Json(sent)))
}

/// A mission for the fleet to place: the idle robot with the shortest estimated time to the
/// first waypoint takes it now, or it waits `queued` (highest `priority` first, FIFO among
/// equals; at most 64 queued, 409 beyond).
#[utoipa::path(post, path = "/api/missions", tag = "missions",
    request_body = MissionRequest,
    responses(
        (status = 202, body = MissionStatus, links(
            ("DeleteFleetMission" = (operation_id = "delete_fleet_mission", parameters(("mission_id" = "$response.body#/mission_id")))),
        )),
        (status = 400, description = "Malformed JSON (`malformed_json`) or an unreadable body (`unreadable_body`).", body = ApiErrorBody),
        (status = 409, description = "The queue holds 64 missions (`queue_full`), the default footprint would cross the wall or overlap an obstacle or keepout zone at a waypoint (`target_in_wall`, `target_in_obstacle`, `target_in_keepout`), or a waypoint is on a robot that cannot take the mission and will not move (`target_occupied`).", body = ApiErrorBody),
        (status = 422, description = "Well-formed JSON that is not a valid mission (`invalid_body`, `invalid_goal`): not an object, an unknown field, a missing field, a value out of bounds, a waypoint off the field.", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
pub(crate) async fn post_fleet_mission(
    State(state): State<AppState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<MissionStatus>), ApiError> {
    let request: MissionRequest = decode_body(&state, body)?;
    let status = on_fleet(&state, OnStoreFailure::Undo, move |fleet, now_ms| {
        fleet.submit_mission(request, now_ms)
    })
    .await?;
    Ok((StatusCode::ACCEPTED, Json(status)))
}

/// `GET /api/missions` takes no query parameters: an unknown one is a 400, as on
/// `/api/robots`, rather than a filter silently ignored.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoQuery {}

/// Every mission kept: queued, running and the last 256 ended, by id.
#[utoipa::path(get, path = "/api/missions", tag = "missions",
    responses((status = 200, body = [MissionStatus]),
        (status = 400, description = "A query parameter (this route takes none: `invalid_query`).", body = ApiErrorBody)))]
pub(crate) async fn get_missions(
    State(state): State<AppState>,
    query: Result<Query<NoQuery>, QueryRejection>,
) -> Result<Json<Vec<MissionStatus>>, ApiError> {
    if let Err(rejection) = query {
        state.fleet.metrics.reject("http", "invalid_query");
        return Err(ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", rejection.body_text()));
    }
    on_fleet(&state, OnStoreFailure::Read, |fleet, _| Ok((fleet.missions(), Vec::new())))
        .await
        .map(Json)
}

/// The mission's id from the path; an id that is not a number names no mission (404).
fn mission_id(state: &AppState, raw: &str) -> Result<u64, ApiError> {
    raw.parse::<u64>().map_err(|_| {
        state.fleet.metrics.reject("http", "unknown_mission");
        ApiError::new(StatusCode::NOT_FOUND, "unknown_mission", format!("no mission {raw:?}"))
    })
}

/// One mission kept (queued, running or among the last 256 ended).
#[utoipa::path(get, path = "/api/missions/{mission_id}", tag = "missions",
    params(("mission_id" = u64, Path, description = "A mission's id, as the coordinator gave it.", minimum = 0, example = 1)),
    responses((status = 200, body = MissionStatus),
        (status = 404, description = "No mission with this id is kept (`unknown_mission`).", body = ApiErrorBody)))]
pub(crate) async fn get_fleet_mission(
    State(state): State<AppState>,
    Path(mission_id): Path<String>,
) -> Result<Json<MissionStatus>, ApiError> {
    let mission_id = self::mission_id(&state, &mission_id)?;
    on_fleet(&state, OnStoreFailure::Read, move |fleet, _| {
        Ok((fleet.mission(mission_id)?, Vec::new()))
    })
    .await
    .map(Json)
}

/// Stop what the coordinator drives an idle robot to on its own (making way for others,
/// making room, coming back to its parking spot): it stops and is held where it stands,
/// never moved on the coordinator's initiative, until its next goal or mission. The robot's
/// view shows its spot (`parked`, with `moving`) while it is parked.
#[utoipa::path(delete, path = "/api/robots/{id}/parking", tag = "robots",
    params(("id" = String, Path, description = "Robot id: 1–64 of A–Z a–z 0–9 _ -", pattern = "^[A-Za-z0-9_-]{1,64}$", example = "r0")),
    responses((status = 200, body = RobotView),
        (status = 400, description = "Not a valid robot id (`invalid_robot_id`).", body = ApiErrorBody),
        (status = 404, description = "Unknown robot (`unknown_robot`), or it is not parked (`not_parked`): the coordinator does not move it on its own.", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
pub(crate) async fn delete_parking(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<RobotView>, ApiError> {
    let robot_id = robot_id(&id, &state)?;
    on_fleet(&state, OnStoreFailure::Keep, move |fleet, now_ms| {
        Ok(fleet.release_parking(&robot_id, now_ms)?)
    })
    .await
    .map(Json)
}

/// Cancel a queued or running mission. An ended one is returned as is.
#[utoipa::path(delete, path = "/api/missions/{mission_id}", tag = "missions",
    params(("mission_id" = u64, Path, description = "A mission's id, as the coordinator gave it.", minimum = 0, example = 1)),
    responses((status = 200, body = MissionStatus),
        (status = 404, description = "No mission with this id is kept (`unknown_mission`).", body = ApiErrorBody)),
    security((), ("bearer" = [])))]
pub(crate) async fn delete_fleet_mission(
    State(state): State<AppState>,
    Path(mission_id): Path<String>,
) -> Result<Json<MissionStatus>, ApiError> {
    let mission_id = self::mission_id(&state, &mission_id)?;
    on_fleet(&state, OnStoreFailure::Keep, move |fleet, now_ms| {
        fleet.cancel_mission(mission_id, now_ms)
    })
    .await
    .map(Json)
}
