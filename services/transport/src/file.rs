//! [`ZenohConfigFile`]: a standard zenoh JSON5 configuration, read once, under a session's
//! options.

use std::path::{Path, PathBuf};

use crate::TransportError;

/// A zenoh JSON5 (or JSON) configuration file, as `zenohd -c FILE` reads it.
///
/// It is read and checked by zenoh once, at [`ZenohConfigFile::load`]; the parsed tree is
/// kept so that [`crate::SessionOptions::to_config`] knows which settings the file names
/// (those win over the process's defaults, see [`crate::SessionOptions`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZenohConfigFile {
    path: PathBuf,
    tree: serde_json::Value,
}

impl ZenohConfigFile {
    /// Reads and checks `path`. Errors name the file and say what is wrong: unreadable,
    /// not JSON5, not an object, or rejected by zenoh (an unknown key, a wrong type, a bad
    /// endpoint).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, TransportError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|error| TransportError::File {
            path: path.to_owned(),
            message: error.to_string(),
        })?;
        Self::parse(path, &text)
    }

    /// Checks `text` as if it had been read from `path` (which only names it in errors).
    pub fn parse(path: impl AsRef<Path>, text: &str) -> Result<Self, TransportError> {
        let path = path.as_ref().to_owned();
        let invalid = |message: String| TransportError::File { path: path.clone(), message };
        let tree: serde_json::Value =
            json5::from_str(text).map_err(|error| invalid(format!("not JSON5: {error}")))?;
        if !tree.is_object() {
            return Err(invalid("a zenoh configuration is a JSON5 object".to_owned()));
        }
        let file = ZenohConfigFile { path, tree };
        file.zenoh_config()?;
        Ok(file)
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the file sets `key` (a zenoh config path such as `connect/endpoints`).
    pub fn names(&self, key: &str) -> bool {
        key.split('/').try_fold(&self.tree, |node, chunk| node.get(chunk)).is_some()
    }

    /// The file as zenoh's configuration (everything it leaves out is zenoh's default).
    pub fn zenoh_config(&self) -> Result<zenoh::Config, TransportError> {
        zenoh::Config::from_json5(&self.tree.to_string()).map_err(|error| TransportError::File {
            path: self.path.clone(),
            message: error.to_string(),
        })
    }
}
