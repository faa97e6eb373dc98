//! Errors of the store: each names the path (or id) and what went wrong.

use std::io;
use std::path::PathBuf;

use thiserror::Error;

use super::codec::CodecError;
use super::id::ObjectId;

/// What can go wrong opening, reading or writing the store. A *corrupt entry*
/// is not an error: `Store::get` reports it as `Lookup::Corrupt` so the caller
/// can discard and recompute. Errors are for what the caller cannot fix by
/// recomputing (permissions, a full disk, a bad root path, a bad manifest).
#[derive(Debug, Error)]
pub enum StoreError {
    #[error("store path {} exists but is not a directory", path.display())]
    NotADirectory { path: PathBuf },
    #[error("cannot {op} {}: {source}", path.display())]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("cannot encode the object of {id} (kind {kind:?}): {source}")]
    Encode {
        id: ObjectId,
        kind: String,
        #[source]
        source: CodecError,
    },
    #[error("cannot hash the task key of kind {kind:?}: {source}")]
    TaskKey {
        kind: String,
        #[source]
        source: CodecError,
    },
    #[error("cannot convert the parameters of kind {kind:?} to JSON: {source}")]
    Params {
        kind: String,
        #[source]
        source: serde_json::Error,
    },
    #[error("manifest {} is unreadable: {reason}", path.display())]
    BadManifest { path: PathBuf, reason: String },
    #[error("refusing to store manifest of {id}: {reason}")]
    InvalidManifest { id: ObjectId, reason: String },
}

/// `map_err` helper: an I/O error while doing `op` on `path`.
pub(crate) fn io_err(
    op: &'static str,
    path: impl Into<PathBuf>,
) -> impl FnOnce(io::Error) -> StoreError {
    let path = path.into();
    move |source| StoreError::Io { op, path, source }
}
