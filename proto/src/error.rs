//! The one error type of the crate, [`ProtoError`].
//!
//! Every way a key, a wire message or a configuration file can be rejected is a variant here.
//! Messages name the offending field so that a rejected message can be logged once and
//! understood; [`ProtoError::kind`] gives a short, stable tag for counting rejects in metrics.

/// Longest copy of a rejected input (robot id, key) kept inside an error, in characters.
///
/// Inputs come from the network, so a 10 MB "robot id" must not turn into a 10 MB log line.
const MAX_ECHO_CHARS: usize = 80;

/// Why a key, a wire message or a configuration was rejected.
///
/// Field names (`field`) are the JSON/TOML field names, so they carry their units
/// (e.g. `"ttl_ms"`, `"vx_m_per_s"`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtoError {
    /// The bytes are not valid JSON for the expected type: malformed JSON, a wrong type,
    /// a missing required field, an unknown enum value, a number that overflows its type
    /// (`1e400`, a negative `ttl_ms`), or an invalid robot id inside the document.
    #[error("invalid JSON: {message}")]
    Json {
        /// serde_json's description, with line and column.
        message: String,
    },
    /// The bytes are valid JSON but not an object: every message of this crate is a JSON
    /// object, so an array (serde's positional form of a struct), a string, a number, a
    /// boolean or `null` is refused before serde sees it.
    #[error("expected a JSON object, got {found}")]
    NotAnObject {
        /// What the document is instead: `"array"`, `"string"`, `"number"`, `"boolean"` or
        /// `"null"`.
        found: &'static str,
    },
    /// A command has a field its type does not know (most likely a typo, such as
    /// `tolerance` for `tolerance_m`, which would otherwise be dropped without a word).
    /// Commands refuse unknown fields; reports and configurations ignore them.
    #[error("{message}")]
    UnknownField {
        /// The unknown field (cut to 80 characters).
        field: String,
        /// serde_json's description: the field and the ones expected, with the position.
        message: String,
    },
    /// A value could not be serialized (not expected for this crate's types).
    #[error("cannot encode message: {message}")]
    Encode {
        /// serde_json's description.
        message: String,
    },
    /// A number field is NaN or infinite.
    #[error("`{field}` must be a finite number")]
    NonFinite {
        /// Name of the field, with its unit.
        field: &'static str,
    },
    /// A number field lies outside its closed range `[min, max]`.
    #[error("`{field}` = {value} is outside the allowed range [{min}, {max}]")]
    OutOfRange {
        /// Name of the field, with its unit.
        field: &'static str,
        /// The rejected value, in the field's unit.
        value: f64,
        /// Smallest allowed value, in the field's unit.
        min: f64,
        /// Largest allowed value, in the field's unit.
        max: f64,
    },
    /// A number field that must be strictly positive is zero or negative.
    #[error("`{field}` = {value} must be greater than 0")]
    NotPositive {
        /// Name of the field, with its unit.
        field: &'static str,
        /// The rejected value, in the field's unit.
        value: f64,
    },
    /// A robot id is empty, longer than 64 characters, or has a character outside `[A-Za-z0-9_-]`.
    #[error("invalid robot id {id:?}: {reason}")]
    InvalidRobotId {
        /// The rejected id (cut to 80 characters).
        id: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A name other than a robot id (e.g. `sender`) breaks the robot-id rules.
    #[error("invalid `{field}` {value:?}: {reason}")]
    InvalidName {
        /// Name of the field.
        field: &'static str,
        /// The rejected value (cut to 80 characters).
        value: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A free-text field is longer than allowed.
    #[error("`{field}` is {len} characters long; at most {max} are allowed")]
    TooLong {
        /// Name of the field.
        field: &'static str,
        /// Its length, in characters.
        len: usize,
        /// Largest allowed length, in characters.
        max: usize,
    },
    /// A key expression is not one of the keys described in [`crate::keys`].
    #[error("invalid fleet key {key:?}: {reason}")]
    InvalidKey {
        /// The rejected key (cut to 80 characters).
        key: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A robot configuration is not valid TOML, or a value has the wrong type.
    #[error("invalid robot config TOML: {message}")]
    Toml {
        /// The toml crate's description, with the location when known.
        message: String,
    },
    /// A robot configuration TOML file has a key that [`crate::RobotConfig`] does not know
    /// (most likely a typo, which would otherwise silently leave the default in place).
    #[error(
        "unknown robot config key `{key}`; known keys: {}",
        crate::RobotConfig::FIELD_NAMES.join(", ")
    )]
    UnknownConfigKey {
        /// The unknown key.
        key: String,
    },
}

impl ProtoError {
    /// Short, stable, machine-readable tag of the variant, for counting rejects by kind.
    ///
    /// One of `"json"`, `"not_an_object"`, `"unknown_field"`, `"encode"`, `"non_finite"`, `"out_of_range"`, `"not_positive"`,
    /// `"invalid_robot_id"`, `"invalid_name"`, `"too_long"`, `"invalid_key"`, `"toml"`,
    /// `"unknown_config_key"`.
    pub fn kind(&self) -> &'static str {
        match self {
            ProtoError::Json { .. } => "json",
            ProtoError::NotAnObject { .. } => "not_an_object",
            ProtoError::UnknownField { .. } => "unknown_field",
            ProtoError::Encode { .. } => "encode",
            ProtoError::NonFinite { .. } => "non_finite",
            ProtoError::OutOfRange { .. } => "out_of_range",
            ProtoError::NotPositive { .. } => "not_positive",
            ProtoError::InvalidRobotId { .. } => "invalid_robot_id",
            ProtoError::InvalidName { .. } => "invalid_name",
            ProtoError::TooLong { .. } => "too_long",
            ProtoError::InvalidKey { .. } => "invalid_key",
            ProtoError::Toml { .. } => "toml",
            ProtoError::UnknownConfigKey { .. } => "unknown_config_key",
        }
    }

    /// The name of the offending field, when the error is about one field.
    ///
    /// `"robot_id"` for [`ProtoError::InvalidRobotId`], the key for
    /// [`ProtoError::UnknownConfigKey`], the field for [`ProtoError::UnknownField`], `None`
    /// for whole-document errors (JSON, not an object, TOML, keys).
    pub fn field(&self) -> Option<&str> {
        match self {
            ProtoError::NonFinite { field }
            | ProtoError::OutOfRange { field, .. }
            | ProtoError::NotPositive { field, .. }
            | ProtoError::InvalidName { field, .. }
            | ProtoError::TooLong { field, .. } => Some(field),
            ProtoError::InvalidRobotId { .. } => Some("robot_id"),
            ProtoError::UnknownConfigKey { key } => Some(key),
            ProtoError::UnknownField { field, .. } => Some(field),
            ProtoError::Json { .. }
            | ProtoError::NotAnObject { .. }
            | ProtoError::Encode { .. }
            | ProtoError::InvalidKey { .. }
            | ProtoError::Toml { .. } => None,
        }
    }

    /// Maps a serde_json decoding error; a `deny_unknown_fields` refusal becomes
    /// [`ProtoError::UnknownField`] naming the field.
    pub(crate) fn json(error: &serde_json::Error) -> Self {
        let message = error.to_string();
        // serde's message for `deny_unknown_fields` is "unknown field `NAME`, expected …";
        // serde_json exposes no structured form of it.
        let unknown = message
            .strip_prefix("unknown field `")
            .and_then(|rest| rest.split_once('`'))
            .map(|(field, _)| echo(field));
        match unknown {
            Some(field) => ProtoError::UnknownField { field, message },
            None => ProtoError::Json { message },
        }
    }
}

/// A copy of untrusted `text` short enough to put in an error message.
pub(crate) fn echo(text: &str) -> String {
    if text.chars().count() <= MAX_ECHO_CHARS {
        text.to_owned()
    } else {
        let mut cut: String = text.chars().take(MAX_ECHO_CHARS).collect();
        cut.push('…');
        cut
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_field() {
        let error = ProtoError::OutOfRange { field: "ttl_ms", value: 0.0, min: 1.0, max: 10_000.0 };
        assert_eq!(error.to_string(), "`ttl_ms` = 0 is outside the allowed range [1, 10000]");
        assert_eq!(error.kind(), "out_of_range");
        assert_eq!(error.field(), Some("ttl_ms"));
    }

    #[test]
    fn unknown_config_key_lists_known_keys() {
        let error = ProtoError::UnknownConfigKey { key: "wheel_diamter_m".into() };
        let message = error.to_string();
        assert!(message.contains("`wheel_diamter_m`"), "{message}");
        assert!(message.contains("wheel_diameter_m, "), "{message}");
    }

    #[test]
    fn echo_cuts_long_input() {
        let long = "x".repeat(10_000);
        let cut = echo(&long);
        assert_eq!(cut.chars().count(), MAX_ECHO_CHARS + 1);
        assert!(cut.ends_with('…'));
        assert_eq!(echo("r1"), "r1");
    }
}
