//! `ApiError`: every HTTP error is JSON `{"error": "...", "detail": ...}` with a 4xx status.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use proto::ApiErrorBody;

use crate::event_loop::LoopGone;
use crate::fleet::FleetError;

/// An API error: status, a short machine-readable kind, and a human-readable detail.
#[derive(Debug, Clone)]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// Short kind, e.g. `unknown_robot`.
    pub kind: &'static str,
    /// What went wrong, for people.
    pub detail: String,
}

impl ApiError {
    /// An error from its parts.
    pub fn new(status: StatusCode, kind: &'static str, detail: impl Into<String>) -> Self {
        Self { status, kind, detail: detail.into() }
    }

    /// The JSON body.
    pub fn body(&self) -> ApiErrorBody {
        ApiErrorBody {
            error: self.kind.to_owned(),
            detail: serde_json::Value::String(self.detail.clone()),
        }
    }

    /// A body that did not decode: broken JSON is 400, well-formed JSON with wrong types,
    /// missing fields or out-of-range values is 422.
    pub fn from_decode(bytes: &[u8], error: proto::ProtoError) -> Self {
        let syntax_ok = serde_json::from_slice::<serde::de::IgnoredAny>(bytes).is_ok();
        if syntax_ok {
            Self::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid_body", error.to_string())
        } else {
            Self::new(StatusCode::BAD_REQUEST, "malformed_json", error.to_string())
        }
    }
}

impl From<FleetError> for ApiError {
    fn from(error: FleetError) -> Self {
        let (status, kind) = match &error {
            FleetError::UnknownRobot(_) => (StatusCode::NOT_FOUND, "unknown_robot"),
            FleetError::NoGoal(_) => (StatusCode::NOT_FOUND, "no_goal"),
            FleetError::Unavailable { .. } => (StatusCode::CONFLICT, "robot_unavailable"),
            FleetError::Estopped => (StatusCode::CONFLICT, "estopped"),
            FleetError::Replay(_) => (StatusCode::CONFLICT, "robot_is_replay"),
            FleetError::HardwareFault { .. } => (StatusCode::CONFLICT, "hardware_fault"),
            FleetError::RobotEstopped { .. } => (StatusCode::CONFLICT, "robot_estopped"),
            FleetError::DuplicateId(_) => (StatusCode::CONFLICT, "duplicate_robot_id"),
            FleetError::InvalidGoal(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_goal"),
            FleetError::TargetConflict { .. } => (StatusCode::CONFLICT, "target_conflict"),
            // Both depend on what the robot publishes (its limits, its footprint), not on the
            // request alone: a conflict with the robot's state, as the schema cannot say them.
            FleetError::BeyondLimits(_) => (StatusCode::CONFLICT, "beyond_robot_limits"),
            FleetError::TargetBlocked(blocked) => (StatusCode::CONFLICT, blocked_kind(blocked)),
            FleetError::NoRoute(_) => (StatusCode::CONFLICT, "no_route"),
            FleetError::TargetOccupied { .. } => (StatusCode::CONFLICT, "target_occupied"),
            FleetError::PoseOverlaps { .. } => (StatusCode::CONFLICT, "pose_overlaps_robot"),
            FleetError::NotParked(_) => (StatusCode::NOT_FOUND, "not_parked"),
            FleetError::NotOffline(_) => (StatusCode::CONFLICT, "robot_not_offline"),
            FleetError::NotStored(_) => (StatusCode::SERVICE_UNAVAILABLE, "store_unavailable"),
            FleetError::NotLeader(_) => (StatusCode::SERVICE_UNAVAILABLE, "not_leader"),
        };
        Self::new(status, kind, error.to_string())
    }
}

/// The error kind of a target whose footprint the site refuses: `target_in_wall`,
/// `target_in_obstacle` (an obstacle or the map's occupied cells) or `target_in_keepout`.
fn blocked_kind(blocked: &site::Blocked) -> &'static str {
    match blocked.by {
        site::BlockedBy::Wall => "target_in_wall",
        site::BlockedBy::Obstacle(_) | site::BlockedBy::Grid => "target_in_obstacle",
        site::BlockedBy::Keepout(_) => "target_in_keepout",
    }
}

impl From<LoopGone> for ApiError {
    fn from(_: LoopGone) -> Self {
        Self::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "shutting_down",
            "the coordinator is shutting down",
        )
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, axum::Json(self.body())).into_response()
    }
}
