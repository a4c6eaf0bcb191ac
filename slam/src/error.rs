//! Errors of the SLAM library.

use std::path::PathBuf;

/// What can go wrong in viwo-slam.
#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    /// The map database failed.
    #[error("map database {path}: {source}")]
    Db {
        /// The database file (`:memory:` for the in-memory one).
        path: PathBuf,
        /// Cause.
        #[source]
        source: rusqlite::Error,
    },
    /// The map database holds something this version cannot read.
    #[error("map database {path}: {message}")]
    DbFormat {
        /// The database file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The vocabulary file is unusable.
    #[error("vocabulary: {0}")]
    Vocabulary(String),
    /// A configuration value is invalid.
    #[error("slam config: {0}")]
    Config(viwo_core::config::ConfigProblem),
    /// Camera parameters or a frame do not fit.
    #[error("camera: {0}")]
    Camera(String),
    /// Writing an export failed.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The fusion filter refused its configuration (offline runs).
    #[error("fusion filter: {0}")]
    Fusion(String),
    /// A map product (the occupancy grid) could not be built.
    #[error("map: {0}")]
    Map(String),
    /// A dataset could not be read.
    #[error("dataset {path}: {message}")]
    Dataset {
        /// The file or directory.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

impl SlamError {
    /// Whether retrying the same operation may succeed (a busy or locked database, an
    /// interrupted write); configuration and format errors are permanent.
    pub fn is_retryable(&self) -> bool {
        match self {
            SlamError::Db { source, .. } => matches!(
                source.sqlite_error_code(),
                Some(rusqlite::ErrorCode::DatabaseBusy | rusqlite::ErrorCode::DatabaseLocked)
            ),
            SlamError::Io { source, .. } => matches!(
                source.kind(),
                std::io::ErrorKind::Interrupted | std::io::ErrorKind::WouldBlock
            ),
            _ => false,
        }
    }
}
