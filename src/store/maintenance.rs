//! `verify` and `gc`: finding and removing what crashes and old runs leave.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use super::error::io_err;
use super::manifest::is_log_name;
use super::{
    Entry, MANIFESTS, MAX_MANIFEST_BYTES, Manifest, OBJECTS, ObjectId, Store, StoreError, TMP,
    parse_manifest, read_bounded, remove_if_present,
};

/// Orphans and temp files younger than this are left alone by [`Store::gc`]:
/// they may belong to a writer that is still running (between its object and
/// manifest renames, or still writing). An hour is far above the time one
/// write takes.
pub const DEFAULT_MIN_AGE: Duration = Duration::from_secs(3600);

/// An entry whose manifest exists but which cannot be trusted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CorruptEntry {
    pub id: ObjectId,
    pub reason: String,
}

/// An object without a manifest: a writer died between its two renames (or is
/// between them right now, hence the age).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Orphan {
    pub id: ObjectId,
    pub path: PathBuf,
    pub bytes: u64,
    pub age: Duration,
}

/// A file in `tmp/`: a write in progress, or one abandoned by a dead process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TempFile {
    pub path: PathBuf,
    pub bytes: u64,
    pub age: Duration,
}

/// A valid entry whose manifest names a log that is not in `logs/`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MissingLog {
    pub id: ObjectId,
    pub log: String,
}

/// What [`Store::verify`] found.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct VerifyReport {
    /// Manifests examined.
    pub entries: usize,
    /// Entries whose object is present, of the recorded size and blake3, and
    /// correctly framed.
    pub valid: usize,
    pub corrupt: Vec<CorruptEntry>,
    pub orphans: Vec<Orphan>,
    pub temp_files: Vec<TempFile>,
    pub missing_logs: Vec<MissingLog>,
    /// Files in `objects/` or `manifests/` whose names are not `<id>.bin` /
    /// `<id>.json` in the right shard; reported, never deleted.
    pub strays: Vec<PathBuf>,
}

impl VerifyReport {
    /// Nothing to repair or clean up.
    pub fn is_clean(&self) -> bool {
        self.corrupt.is_empty()
            && self.orphans.is_empty()
            && self.temp_files.is_empty()
            && self.missing_logs.is_empty()
            && self.strays.is_empty()
    }
}

/// What [`Store::gc`] removed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GcReport {
    /// Entries (manifest and object) kept because they are in `keep`.
    pub entries_kept: usize,
    /// Entries removed because they are not in `keep`.
    pub entries_removed: usize,
    pub logs_removed: usize,
    pub orphans_removed: usize,
    pub temp_removed: usize,
    /// Total size of the removed files.
    pub bytes_freed: u64,
}

impl Store {
    /// Check every manifest/object pair (size, blake3, framing; not decoding,
    /// which needs the type), and list orphan objects, temp files, missing
    /// logs and stray files. Read-only.
    pub fn verify(&self) -> Result<VerifyReport, StoreError> {
        let mut report = VerifyReport::default();
        let (manifests, strays) = self.list(MANIFESTS, "json")?;
        report.strays.extend(strays);
        for &id in manifests.keys() {
            report.entries += 1;
            match self.entry(id)? {
                Entry::Missing => report.entries -= 1, // removed meanwhile
                Entry::Corrupt(reason) => report.corrupt.push(CorruptEntry { id, reason }),
                Entry::Valid(manifest, _) => {
                    report.valid += 1;
                    if let Some(log) = manifest.log
                        && !self.log_path(&log).is_file()
                    {
                        report.missing_logs.push(MissingLog { id, log });
                    }
                }
            }
        }
        let (objects, strays) = self.list(OBJECTS, "bin")?;
        report.strays.extend(strays);
        let now = SystemTime::now();
        for (id, path) in objects {
            if !manifests.contains_key(&id)
                && let Some((bytes, age)) = size_and_age(&path, now)?
            {
                report.orphans.push(Orphan {
                    id,
                    path,
                    bytes,
                    age,
                });
            }
        }
        report.temp_files = self.temp_files(now)?;
        Ok(report)
    }

    /// [`Store::gc_older_than`] with [`DEFAULT_MIN_AGE`].
    pub fn gc(&self, keep: &BTreeSet<ObjectId>) -> Result<GcReport, StoreError> {
        self.gc_older_than(keep, DEFAULT_MIN_AGE)
    }

    /// Remove every entry not in `keep` — manifest first (so the entry is gone
    /// before its object is), then the object, then its log unless a kept
    /// manifest references the same log — plus orphan objects and temp files
    /// at least `min_age` old (younger ones may belong to a running writer).
    /// Entries in `keep` are kept even if corrupt (`verify` reports them).
    /// Logs no manifest ever referenced and stray files are not touched.
    pub fn gc_older_than(
        &self,
        keep: &BTreeSet<ObjectId>,
        min_age: Duration,
    ) -> Result<GcReport, StoreError> {
        let mut report = GcReport::default();
        let (manifests, _) = self.list(MANIFESTS, "json")?;
        let read = |path: &Path| -> Option<Manifest> {
            read_bounded(path, None, MAX_MANIFEST_BYTES)
                .ok()
                .and_then(Result::ok)
                .and_then(|b| parse_manifest(&b).ok())
        };
        let mut kept_logs = BTreeSet::new();
        let mut doomed = Vec::new();
        for (&id, path) in &manifests {
            if keep.contains(&id) {
                report.entries_kept += 1;
                if let Some(log) = read(path).and_then(|m| m.log) {
                    kept_logs.insert(log);
                }
            } else {
                doomed.push((id, path.clone(), read(path).and_then(|m| m.log)));
            }
        }
        for (id, mpath, log) in doomed {
            report.bytes_freed += remove_counted(&mpath)?.unwrap_or(0);
            if let Some(dir) = mpath.parent() {
                super::sync_dir(dir)?;
            }
            report.bytes_freed += remove_counted(&self.object_path(id))?.unwrap_or(0);
            report.entries_removed += 1;
            if let Some(log) = log.filter(|l| is_log_name(l) && !kept_logs.contains(l))
                && let Some(bytes) = remove_counted(&self.log_path(&log))?
            {
                report.bytes_freed += bytes;
                report.logs_removed += 1;
            }
        }

        let now = SystemTime::now();
        let (objects, _) = self.list(OBJECTS, "bin")?;
        for (id, path) in objects {
            if self.manifest_path(id).exists() {
                continue;
            }
            if let Some((_, age)) = size_and_age(&path, now)?
                && age >= min_age
                && let Some(bytes) = remove_counted(&path)?
            {
                report.bytes_freed += bytes;
                report.orphans_removed += 1;
            }
        }
        for temp in self.temp_files(now)? {
            if temp.age >= min_age
                && let Some(bytes) = remove_counted(&temp.path)?
            {
                report.bytes_freed += bytes;
                report.temp_removed += 1;
            }
        }
        Ok(report)
    }

    /// Every `<shard>/<id>.<ext>` under `sub`, and the stray files that do not
    /// fit that pattern. Files that vanish while listing are skipped.
    fn list(
        &self,
        sub: &str,
        ext: &str,
    ) -> Result<(BTreeMap<ObjectId, PathBuf>, Vec<PathBuf>), StoreError> {
        let mut found = BTreeMap::new();
        let mut strays = Vec::new();
        let top = self.root.join(sub);
        for shard in read_dir(&top)? {
            let name = shard
                .file_name()
                .and_then(|n| n.to_str())
                .map(str::to_owned);
            let is_shard = shard.is_dir()
                && name
                    .as_deref()
                    .is_some_and(|n| n.len() == 2 && n.bytes().all(|c| c.is_ascii_hexdigit()));
            if !is_shard {
                strays.push(shard);
                continue;
            }
            let shard_name = name.unwrap_or_default();
            for file in read_dir(&shard)? {
                let id = file
                    .file_name()
                    .and_then(|n| n.to_str())
                    .and_then(|n| n.strip_suffix(ext)?.strip_suffix('.'))
                    .and_then(|stem| stem.parse::<ObjectId>().ok())
                    .filter(|id| id.shard() == shard_name && file.is_file());
                match id {
                    Some(id) => {
                        found.insert(id, file);
                    }
                    None => strays.push(file),
                }
            }
        }
        Ok((found, strays))
    }

    fn temp_files(&self, now: SystemTime) -> Result<Vec<TempFile>, StoreError> {
        let mut out = Vec::new();
        for path in read_dir(&self.root.join(TMP))? {
            if let Some((bytes, age)) = size_and_age(&path, now)? {
                out.push(TempFile { path, bytes, age });
            }
        }
        Ok(out)
    }
}

/// The sorted entries of a directory; none if it has vanished.
fn read_dir(dir: &Path) -> Result<Vec<PathBuf>, StoreError> {
    let entries = match fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io_err("list directory", dir)(e)),
    };
    let mut out = Vec::new();
    for entry in entries {
        out.push(entry.map_err(io_err("list directory", dir))?.path());
    }
    out.sort();
    Ok(out)
}

/// Size and age (since last modification) of a file; `None` if it vanished.
fn size_and_age(path: &Path, now: SystemTime) -> Result<Option<(u64, Duration)>, StoreError> {
    match fs::metadata(path) {
        Ok(meta) => {
            let modified = meta.modified().map_err(io_err("read the mtime of", path))?;
            let age = now.duration_since(modified).unwrap_or(Duration::ZERO);
            Ok(Some((meta.len(), age)))
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(io_err("inspect", path)(e)),
    }
}

/// Remove a file, returning its size, or `None` if it was already gone.
fn remove_counted(path: &Path) -> Result<Option<u64>, StoreError> {
    let bytes = fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok(remove_if_present(path)?.then_some(bytes))
}
