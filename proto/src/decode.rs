//! Turning wire bytes into checked values and back: [`decode()`], [`encode`] and [`Validate`].
//!
//! Decoding is "parse, don't validate": [`decode()`] returns a value only if serde_json accepts
//! the bytes *and* the value passes its [`Validate`] check, so a service never acts on a NaN
//! speed or a zero time-to-live. Every message is a JSON object: any other document is
//! refused ([`ProtoError::NotAnObject`]), so serde's positional form of a struct (`[1, 2, 3]`
//! for a goal) never reaches a robot. Commands refuse unknown fields
//! ([`ProtoError::UnknownField`]); reports and configurations ignore them (see the crate
//! documentation). Missing required fields are errors. This module also holds the small
//! range checks the wire types share.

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
/// Errors with [`ProtoError::NotAnObject`] for well-formed JSON that is not an object, with
/// [`ProtoError::UnknownField`] for a field a command does not know, with
/// [`ProtoError::Json`] for anything else serde_json rejects (malformed JSON, `NaN` tokens,
/// wrong types, missing fields, overflowing numbers such as `1e400`, invalid robot ids), then
/// with the [`Validate`] error of `T`. Never panics, whatever the bytes.
pub fn decode<T: DeserializeOwned + Validate>(bytes: &[u8]) -> Result<T, ProtoError> {
    let first = bytes.iter().copied().find(|byte| !byte.is_ascii_whitespace());
    if first != Some(b'{') {
        // Not an object: broken JSON (serde's error says where) or another kind of value.
        return Err(match serde_json::from_slice::<serde::de::IgnoredAny>(bytes) {
            Ok(_) => ProtoError::NotAnObject { found: json_kind(first) },
            Err(error) => ProtoError::json(&error),
        });
    }
    let value: T = serde_json::from_slice(bytes).map_err(|error| ProtoError::json(&error))?;
    value.validate()?;
    Ok(value)
}

/// Deserializes a `u32` from any JSON number with no fractional part (`300` or `300.0`: JSON
/// Schema counts both as the integer 300), refusing fractions, negatives and overflows.
pub(crate) fn whole_u32<'de, D: serde::Deserializer<'de>>(
    deserializer: D,
) -> Result<u32, D::Error> {
    struct Whole;

    impl serde::de::Visitor<'_> for Whole {
        type Value = u32;

        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("a whole number from 0 to 4294967295")
        }

        fn visit_u64<E: serde::de::Error>(self, value: u64) -> Result<u32, E> {
            u32::try_from(value)
                .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(value), &self))
        }

        fn visit_i64<E: serde::de::Error>(self, value: i64) -> Result<u32, E> {
            u32::try_from(value)
                .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(value), &self))
        }

        fn visit_f64<E: serde::de::Error>(self, value: f64) -> Result<u32, E> {
            let whole = value.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(&value);
            if whole {
                // Exact: a whole number within u32's range.
                Ok(value as u32)
            } else {
                Err(E::invalid_value(serde::de::Unexpected::Float(value), &self))
            }
        }
    }

    deserializer.deserialize_any(Whole)
}

/// Deserializes a whole number of type `T` (`u64`, `i32`, …) from any JSON number with no
/// fractional part, as [`whole_u32`] does: `3`, `3.0` and `3e0` are all the integer 3 to JSON
/// Schema. Fractions and values outside `T` are refused.
pub(crate) fn whole_number<'de, D, T>(deserializer: D) -> Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: TryFrom<i128>,
{
    struct Whole<T>(std::marker::PhantomData<T>);

    impl<T: TryFrom<i128>> serde::de::Visitor<'_> for Whole<T> {
        type Value = T;

        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            write!(f, "a whole number within {}", std::any::type_name::<T>())
        }

        fn visit_u64<E: serde::de::Error>(self, value: u64) -> Result<T, E> {
            T::try_from(i128::from(value))
                .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(value), &self))
        }

        fn visit_i64<E: serde::de::Error>(self, value: i64) -> Result<T, E> {
            T::try_from(i128::from(value))
                .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(value), &self))
        }

        fn visit_f64<E: serde::de::Error>(self, value: f64) -> Result<T, E> {
            // 2^64 bounds every T used here; a whole f64 below it converts exactly.
            let limit = 18_446_744_073_709_551_616.0;
            let invalid = || E::invalid_value(serde::de::Unexpected::Float(value), &self);
            if value.fract() != 0.0 || !(-limit..limit).contains(&value) {
                return Err(invalid());
            }
            T::try_from(value as i128).map_err(|_| invalid())
        }
    }

    deserializer.deserialize_any(Whole(std::marker::PhantomData))
}

/// The kind of a well-formed JSON document that is not an object, from its first byte.
fn json_kind(first: Option<u8>) -> &'static str {
    match first {
        Some(b'[') => "array",
        Some(b'"') => "string",
        Some(b't' | b'f') => "boolean",
        Some(b'n') => "null",
        _ => "number",
    }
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

    #[derive(Debug, PartialEq, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Command {
        #[allow(dead_code)]
        a_m: f64,
    }

    impl Validate for Command {
        fn validate(&self) -> Result<(), ProtoError> {
            Ok(())
        }
    }

    #[test]
    fn only_objects_decode() {
        assert!(decode::<Command>(br#" {"a_m": 1}"#).is_ok());
        for (bytes, found) in [
            (&b"[1]"[..], "array"),
            (b" \"x\"", "string"),
            (b"1.5", "number"),
            (b"-2", "number"),
            (b"true", "boolean"),
            (b"null", "null"),
        ] {
            assert_eq!(decode::<Command>(bytes), Err(ProtoError::NotAnObject { found }));
        }
        // Broken JSON keeps serde's message, whatever its first byte.
        for broken in [&b"[1,"[..], b"nul", b"", b"\xff{"] {
            assert_eq!(decode::<Command>(broken).map_err(|error| error.kind()), Err("json"));
        }
    }

    #[derive(Debug, PartialEq, serde::Deserialize)]
    struct Ttl {
        #[serde(deserialize_with = "whole_u32")]
        ttl_ms: u32,
    }

    impl Validate for Ttl {
        fn validate(&self) -> Result<(), ProtoError> {
            Ok(())
        }
    }

    #[test]
    fn whole_numbers_may_be_written_as_floats() {
        for (json, ttl_ms) in [
            (r#"{"ttl_ms":300}"#, 300),
            (r#"{"ttl_ms":300.0}"#, 300),
            (r#"{"ttl_ms":5302e0}"#, 5302),
        ] {
            assert_eq!(decode::<Ttl>(json.as_bytes()), Ok(Ttl { ttl_ms }), "{json}");
        }
        for json in [
            r#"{"ttl_ms":1.5}"#,
            r#"{"ttl_ms":-1}"#,
            r#"{"ttl_ms":-1.0}"#,
            r#"{"ttl_ms":4294967296}"#,
            r#"{"ttl_ms":1e10}"#,
            r#"{"ttl_ms":"300"}"#,
        ] {
            assert_eq!(
                decode::<Ttl>(json.as_bytes()).map_err(|error| error.kind()),
                Err("json"),
                "{json}"
            );
        }
    }

    #[derive(Debug, PartialEq, serde::Deserialize)]
    struct Counts {
        #[serde(deserialize_with = "whole_number")]
        id: u64,
        #[serde(deserialize_with = "whole_number")]
        priority: i32,
    }

    impl Validate for Counts {
        fn validate(&self) -> Result<(), ProtoError> {
            Ok(())
        }
    }

    #[test]
    fn whole_numbers_of_other_types_may_be_written_as_floats() {
        for (json, id, priority) in [
            (r#"{"id":3,"priority":-2}"#, 3, -2),
            (r#"{"id":3.0,"priority":-2.0}"#, 3, -2),
            (r#"{"id":18446744073709551615,"priority":2147483647}"#, u64::MAX, i32::MAX),
            (r#"{"id":4e3,"priority":-2147483648}"#, 4000, i32::MIN),
        ] {
            assert_eq!(decode::<Counts>(json.as_bytes()), Ok(Counts { id, priority }), "{json}");
        }
        for json in [
            r#"{"id":1.5,"priority":0}"#,
            r#"{"id":-1,"priority":0}"#,
            r#"{"id":18446744073709551616,"priority":0}"#,
            r#"{"id":1e30,"priority":0}"#,
            r#"{"id":1,"priority":2147483648}"#,
            r#"{"id":1,"priority":"1"}"#,
        ] {
            assert_eq!(
                decode::<Counts>(json.as_bytes()).map_err(|error| error.kind()),
                Err("json"),
                "{json}"
            );
        }
    }

    #[test]
    fn unknown_fields_are_named() {
        match decode::<Command>(br#"{"a_m": 1, "a": 2}"#) {
            Err(error @ ProtoError::UnknownField { .. }) => {
                assert_eq!((error.kind(), error.field()), ("unknown_field", Some("a")));
                assert!(error.to_string().contains("expected `a_m`"), "{error}");
            }
            other => panic!("{other:?}"),
        }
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
