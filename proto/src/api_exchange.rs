//! [`ApiExchange`]: one request to the coordinator's write API and the response it got.
//!
//! Not a zenoh payload: the coordinator hands these to an observer in its own process (the
//! recorder of `fleet coordinator --record FILE`, which keeps them on its `api` channel), so
//! that a recording shows who asked for which goal, teleop or e-stop, and what the fleet
//! answered. Bodies are kept as JSON: `null` for an empty body, the text itself (a JSON
//! string) for a body that is not JSON.

use serde::{Deserialize, Serialize};

use crate::decode::Validate;
use crate::error::ProtoError;

/// Longest `method` or `path` of an [`ApiExchange`], in characters.
pub const MAX_API_PATH_CHARS: usize = 2048;

/// One write request and its response.
///
/// Valid (see [`Validate`]) when `method` and `path` are at most [`MAX_API_PATH_CHARS`]
/// characters and `status` is an HTTP status code (100–599).
///
/// Example ([`ApiExchange::EXAMPLE_JSON`]), a goal accepted:
#[doc = concat!("```json\n", wire_example!("api_exchange.json"), "```")]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ApiExchange {
    /// The coordinator's wall clock when the request arrived, in ms since the Unix epoch.
    pub stamp_ms: u64,
    /// HTTP method, e.g. `POST`.
    pub method: String,
    /// Request path, e.g. `/api/robots/r1/goal`.
    pub path: String,
    /// HTTP status of the response.
    pub status: u16,
    /// The request body: its JSON, `null` when empty, or its text when it is not JSON.
    pub request: serde_json::Value,
    /// The response body, in the same form.
    pub response: serde_json::Value,
}

impl ApiExchange {
    /// The documented JSON example, also checked by the unit tests.
    pub const EXAMPLE_JSON: &'static str = wire_example!("api_exchange.json");

    /// A body as it is kept: its JSON, `null` when empty, or its (lossy UTF-8) text.
    pub fn body_value(bytes: &[u8]) -> serde_json::Value {
        if bytes.is_empty() {
            return serde_json::Value::Null;
        }
        serde_json::from_slice(bytes).unwrap_or_else(|_| {
            serde_json::Value::String(String::from_utf8_lossy(bytes).into_owned())
        })
    }
}

impl Validate for ApiExchange {
    fn validate(&self) -> Result<(), ProtoError> {
        for (field, text) in [("method", &self.method), ("path", &self.path)] {
            let len = text.chars().count();
            if len > MAX_API_PATH_CHARS {
                return Err(ProtoError::TooLong { field, len, max: MAX_API_PATH_CHARS });
            }
        }
        if !(100..=599).contains(&self.status) {
            return Err(ProtoError::OutOfRange {
                field: "status",
                value: f64::from(self.status),
                min: 100.0,
                max: 599.0,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn example_parses_and_round_trips() -> Result<(), ProtoError> {
        let exchange: ApiExchange = decode(ApiExchange::EXAMPLE_JSON.as_bytes())?;
        assert_eq!(exchange.status, 202);
        assert_eq!(exchange.request["x_m"], 2.0);
        assert_eq!(exchange.response["state"], "active");
        let again: ApiExchange = decode(&encode(&exchange)?)?;
        assert_eq!(again, exchange);
        Ok(())
    }

    #[test]
    fn bodies_are_json_null_or_text() {
        assert_eq!(ApiExchange::body_value(b""), serde_json::Value::Null);
        assert_eq!(ApiExchange::body_value(br#"{"a":1}"#)["a"], 1);
        assert_eq!(ApiExchange::body_value(b"{nope"), serde_json::Value::String("{nope".into()));
    }

    #[test]
    fn rejects_bad_statuses_and_long_paths() -> Result<(), ProtoError> {
        let exchange: ApiExchange = decode(ApiExchange::EXAMPLE_JSON.as_bytes())?;
        let bad_status = ApiExchange { status: 42, ..exchange.clone() };
        assert_eq!(bad_status.validate().map_err(|e| e.kind()), Err("out_of_range"));
        let long = ApiExchange { path: "/".repeat(MAX_API_PATH_CHARS + 1), ..exchange };
        assert_eq!(long.validate().map_err(|e| e.kind()), Err("too_long"));
        Ok(())
    }
}
