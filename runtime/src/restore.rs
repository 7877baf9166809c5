//! What a restarted service is handed: the launcher's last snapshots of its
//! nodes, as a file the replacement reads before it rejoins the schedule.
//! The runtime keeps the state as bytes; only the node knows its layout.

use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NodeRestore {
    pub node: String,
    /// The first release the node has not run.
    pub resume_tick: u64,
    /// The node's `State`, as its snapshot carried it.
    pub state: Vec<u8>,
}

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RestoreFile {
    pub service: String,
    pub incarnation: u32,
    pub nodes: Vec<NodeRestore>,
}

#[derive(Debug, thiserror::Error)]
pub enum RestoreError {
    #[error("restore file {path}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("restore file {path}: not a restore file")]
    Format {
        path: String,
        source: serde_json::Error,
    },
}

impl RestoreFile {
    /// Written to a temporary name and renamed, so a reader never sees half.
    pub fn write(&self, path: &Path) -> Result<(), RestoreError> {
        let io = |source| RestoreError::Io {
            path: path.display().to_string(),
            source,
        };
        let text = serde_json::to_string(self).map_err(|source| RestoreError::Format {
            path: path.display().to_string(),
            source,
        })?;
        crate::files::write_atomic_unsynced(path, text.as_bytes()).map_err(io)
    }

    pub fn read(path: &Path) -> Result<Self, RestoreError> {
        let text = std::fs::read_to_string(path).map_err(|source| RestoreError::Io {
            path: path.display().to_string(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|source| RestoreError::Format {
            path: path.display().to_string(),
            source,
        })
    }
}
