//! The manifest: the JSON description written next to every object. Its
//! presence is the commit point of an entry; its schema is
//! `data-schema/manifest.schema.json`.

use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use super::codec::FORMAT_VERSION;
use super::error::StoreError;
use super::id::ObjectId;

/// How the computation that produced an object ended. A result that did not
/// converge is still worth keeping (and not recomputing), but the caller must
/// see that it is not a converged one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    Ok,
    NotConverged,
}

/// Everything needed to tell what an object is, how it was made and whether
/// its bytes are intact. Unknown fields are rejected (the schema says
/// `additionalProperties: false`), so a manifest this build cannot fully
/// understand is never taken as a cache hit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// What was computed, e.g. `"prepare"`, `"shear"`, `"probe"`.
    pub kind: String,
    /// The task key ([`ObjectId::for_task`]); also the file name.
    pub id: ObjectId,
    /// Ids of the objects this one was computed from, in order.
    pub inputs: Vec<ObjectId>,
    /// The parameters, for people and scripts (the key hashes the typed
    /// parameters, not this JSON).
    pub params: serde_json::Value,
    /// Bumped whenever a change alters results; part of the key.
    pub physics_version: u32,
    /// `CARGO_PKG_VERSION` of the build that wrote the entry (not in the key).
    pub crate_version: String,
    /// Object encoding version ([`FORMAT_VERSION`]); filled by `Store::put`.
    pub format_version: u32,
    /// blake3 of the whole object file, hex; filled by `Store::put`.
    pub object_blake3: String,
    /// Size of the object file in bytes; filled by `Store::put`.
    pub object_bytes: u64,
    /// Wall-clock time of the computation, seconds.
    pub wall_time_s: f64,
    /// Worker threads used (results must not depend on it).
    pub threads: u32,
    /// File name of the MCAP log in the store's `logs/` directory, if any.
    pub log: Option<String>,
    /// When the manifest was made, seconds since the Unix epoch.
    pub created_unix_s: u64,
    /// Host name, for provenance only.
    pub host: Option<String>,
    /// Git commit (and dirty flag), for provenance only.
    pub git: Option<String>,
    pub status: Status,
    /// Free-form remarks (warnings, choices made).
    pub notes: Vec<String>,
}

impl Manifest {
    /// A manifest for a task, its id computed with [`ObjectId::for_task`] from
    /// the same typed `params` that are recorded as JSON, so the two cannot
    /// disagree. Provenance defaults: `threads = 1`, `wall_time_s = 0`, status
    /// `ok`, host from the environment, no git, no log; the caller overrides
    /// the public fields. The object fields are filled by `Store::put`.
    pub fn new<P: Serialize + ?Sized>(
        kind: &str,
        params: &P,
        inputs: &[ObjectId],
        physics_version: u32,
    ) -> Result<Manifest, StoreError> {
        let id =
            ObjectId::try_for_task(kind, params, inputs, physics_version).map_err(|source| {
                StoreError::TaskKey {
                    kind: kind.to_owned(),
                    source,
                }
            })?;
        let params = serde_json::to_value(params).map_err(|source| StoreError::Params {
            kind: kind.to_owned(),
            source,
        })?;
        Ok(Manifest::for_key(kind, id, inputs, params, physics_version))
    }

    /// The manifest of a task whose key was computed before (by
    /// [`Manifest::new`]): its id and its parameters as JSON, taken as given.
    pub fn for_key(
        kind: &str,
        id: ObjectId,
        inputs: &[ObjectId],
        params: serde_json::Value,
        physics_version: u32,
    ) -> Manifest {
        Manifest {
            kind: kind.to_owned(),
            id,
            inputs: inputs.to_vec(),
            params,
            physics_version,
            crate_version: env!("CARGO_PKG_VERSION").to_owned(),
            format_version: FORMAT_VERSION,
            object_blake3: String::new(),
            object_bytes: 0,
            wall_time_s: 0.0,
            threads: 1,
            log: None,
            created_unix_s: SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            host: detect_host(),
            git: None,
            status: Status::Ok,
            notes: Vec::new(),
        }
    }

    /// Checks of what the caller fills in, made before anything is written,
    /// so that a stored manifest always satisfies the schema.
    pub(crate) fn check(&self) -> Result<(), String> {
        if self.kind.is_empty() {
            return Err("kind is empty".into());
        }
        if !(self.wall_time_s.is_finite() && self.wall_time_s >= 0.0) {
            return Err(format!(
                "wall_time_s = {} is not a finite non-negative number",
                self.wall_time_s
            ));
        }
        if self.threads == 0 {
            return Err("threads = 0".into());
        }
        if let Some(log) = &self.log
            && !is_log_name(log)
        {
            return Err(format!(
                "log {log:?} is not a plain file name ending in .mcap (it must lie directly in the store's logs directory)"
            ));
        }
        Ok(())
    }
}

/// A log name is one path component ending in `.mcap`: no separators, so
/// `gc` can never be led outside `logs/` by a manifest.
pub(crate) fn is_log_name(name: &str) -> bool {
    name.len() > ".mcap".len() && name.ends_with(".mcap") && !name.contains(['/', '\\', '\0'])
}

fn detect_host() -> Option<String> {
    let from_env = std::env::var("HOSTNAME").ok();
    let from_file = || std::fs::read_to_string("/etc/hostname").ok();
    from_env
        .or_else(from_file)
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
}
