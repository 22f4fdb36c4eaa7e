//! Turning wire bytes into checked values and back: [`decode()`], [`encode`] and [`Validate`].
//!
//! Decoding is "parse, don't validate": [`decode()`] returns a value only if serde_json accepts
//! the bytes *and* the value passes its [`Validate`] check, so a service never acts on a NaN
//! speed or a zero time-to-live. Unknown JSON fields are ignored (forward compatibility);
//! missing required fields are errors. This module also holds the small range checks the
//! wire types share.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::ProtoError;

/// Longest free-text `reason` on the wire, in characters.
pub const MAX_REASON_CHARS: usize = 256;

/// The semantic checks of a wire type, beyond what its JSON shape already guarantees.
///
/// Implemented by every wire type; [`decode()`] calls it. Senders may call it before
/// publishing to fail early.
pub trait Validate {
    /// `Ok` if every field is within its documented range; otherwise the first problem found.
    fn validate(&self) -> Result<(), ProtoError>;
}

/// Decodes JSON `bytes` into a `T` and validates it.
///
/// Errors with [`ProtoError::Json`] for anything serde_json rejects (malformed JSON, `NaN`
/// tokens, wrong types, missing fields, overflowing numbers such as `1e400`, invalid robot
/// ids), then with the [`Validate`] error of `T`. Never panics, whatever the bytes.
pub fn decode<T: DeserializeOwned + Validate>(bytes: &[u8]) -> Result<T, ProtoError> {
    let value: T = serde_json::from_slice(bytes).map_err(|error| ProtoError::json(&error))?;
    value.validate()?;
    Ok(value)
}

/// Encodes `value` as compact JSON.
///
/// Does not validate: call [`Validate::validate`] first to catch bad values at the sender.
/// Note that serde_json writes a non-finite `f64` as `null`, which [`decode()`] rejects.
/// Errors with [`ProtoError::Encode`] only if `T`'s `Serialize` impl fails, which the
/// types of this crate never do.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, ProtoError> {
    serde_json::to_vec(value).map_err(|error| ProtoError::Encode { message: error.to_string() })
}

/// `value` must be finite.
pub(crate) fn check_finite(field: &'static str, value: f64) -> Result<(), ProtoError> {
    if value.is_finite() { Ok(()) } else { Err(ProtoError::NonFinite { field }) }
}

/// `value` must be finite and strictly positive.
pub(crate) fn check_positive(field: &'static str, value: f64) -> Result<(), ProtoError> {
    check_finite(field, value)?;
    if value > 0.0 { Ok(()) } else { Err(ProtoError::NotPositive { field, value }) }
}

/// `value` must be finite and within `[min, max]`.
pub(crate) fn check_range(
    field: &'static str,
    value: f64,
    min: f64,
    max: f64,
) -> Result<(), ProtoError> {
    check_finite(field, value)?;
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(ProtoError::OutOfRange { field, value, min, max })
    }
}

/// `value` must be finite, strictly positive and at most `max`.
pub(crate) fn check_positive_at_most(
    field: &'static str,
    value: f64,
    max: f64,
) -> Result<(), ProtoError> {
    check_positive(field, value)?;
    check_range(field, value, 0.0, max)
}

/// An optional free-text reason must be at most [`MAX_REASON_CHARS`] characters.
pub(crate) fn check_reason(field: &'static str, reason: Option<&str>) -> Result<(), ProtoError> {
    let len = reason.map_or(0, |text| text.chars().count());
    if len <= MAX_REASON_CHARS {
        Ok(())
    } else {
        Err(ProtoError::TooLong { field, len, max: MAX_REASON_CHARS })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_checks() {
        assert_eq!(check_finite("a", 1.0), Ok(()));
        assert_eq!(check_finite("a", f64::NAN), Err(ProtoError::NonFinite { field: "a" }));
        assert_eq!(
            check_positive("b", 0.0),
            Err(ProtoError::NotPositive { field: "b", value: 0.0 })
        );
        assert_eq!(check_positive("b", f64::INFINITY), Err(ProtoError::NonFinite { field: "b" }));
        assert_eq!(check_range("c", 1.0, 1.0, 2.0), Ok(()));
        assert_eq!(check_range("c", 2.0, 1.0, 2.0), Ok(()));
        assert_eq!(
            check_range("c", 2.5, 1.0, 2.0).map_err(|error| error.kind()),
            Err("out_of_range")
        );
        assert_eq!(check_positive_at_most("d", 1.0, 1.0), Ok(()));
        assert_eq!(
            check_positive_at_most("d", 1.5, 1.0).map_err(|error| error.kind()),
            Err("out_of_range")
        );
        assert_eq!(
            check_positive_at_most("d", -1.0, 1.0).map_err(|error| error.kind()),
            Err("not_positive")
        );
    }

    #[test]
    fn reason_length() {
        assert_eq!(check_reason("reason", None), Ok(()));
        assert_eq!(check_reason("reason", Some(&"é".repeat(256))), Ok(()));
        assert_eq!(
            check_reason("reason", Some(&"é".repeat(257))),
            Err(ProtoError::TooLong { field: "reason", len: 257, max: 256 })
        );
    }
}
