//! Content-addressed checkpoints: every result of the pipeline is stored under
//! the id of the task that produced it, so a rerun finds it instead of
//! recomputing, and a killed run loses at most the task in flight.
//!
//! Layout under the root (default `.shearband`, see [`Store::resolve_root`]):
//!
//! ```text
//! objects/<first 2 hex>/<id>.bin     the value, via `codec` (header + bincode)
//! manifests/<first 2 hex>/<id>.json  pretty JSON `Manifest`: the commit point
//! logs/<name>.mcap                   run logs, referenced by manifests
//! tmp/                               files being written, renamed into place
//! ```
//!
//! Every file is written to `tmp/`, fsynced and renamed into place, and the
//! directory fsynced, so a reader sees a whole file or none. The object is
//! renamed first and the manifest last: an entry exists only once its manifest
//! does, and a crash between the two leaves an *orphan object* that
//! [`Store::verify`] reports and [`Store::gc`] removes. Nothing read from the
//! store is trusted: [`Store::get`] checks sizes (before reading a file whole),
//! blake3 and framing, decodes under a limit, then checks what the value
//! means ([`Validate`]: every index in range, every length consistent, values
//! finite where the physics needs them), and reports a damaged entry as
//! [`Lookup::Corrupt`], never as a value. A crafted object whose manifest
//! hash matches is refused the same way: the engine's unchecked kernels never
//! see it.

pub mod codec;
mod error;
pub mod fuzzing;
mod id;
mod maintenance;
mod manifest;

use std::fs::{self, File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::Serialize;
use serde::de::DeserializeOwned;

pub use codec::{CodecError, FORMAT_VERSION, MAX_OBJECT_BYTES};
pub use error::StoreError;
pub use id::{ObjectId, ParseIdError};
pub use maintenance::{
    CorruptEntry, DEFAULT_MIN_AGE, GcReport, MissingLog, Orphan, TempFile, VerifyReport,
};
pub use manifest::{Manifest, Status};

use error::io_err;

/// Environment variable naming the store root when no CLI path is given.
pub const STORE_ENV: &str = "SHEARBAND_STORE";

const OBJECTS: &str = "objects";
const MANIFESTS: &str = "manifests";
const LOGS: &str = "logs";
const TMP: &str = "tmp";

/// The largest manifest read (a manifest is a few kB of JSON; its params and
/// notes are small). Checked against the file's size before it is read.
pub const MAX_MANIFEST_BYTES: u64 = 16 << 20;

/// What a value read from the store must satisfy before any code relies on
/// it: the checks the code that made it guaranteed and the code that uses it
/// assumes (indices in range, lengths consistent, values finite where the
/// physics needs them). [`Store::get`] calls it right after decoding; an
/// `Err` makes the entry [`Lookup::Corrupt`] with the reason. A value that
/// decodes but fails it was damaged or crafted: bincode has no checksum of
/// its own, and blake3 only proves the object is the one the manifest names.
pub trait Validate {
    /// `Ok` if the value may be used; else what is wrong, naming the field.
    fn validate(&self) -> Result<(), String>;
}

impl<T: Validate> Validate for Vec<T> {
    fn validate(&self) -> Result<(), String> {
        self.iter()
            .enumerate()
            .try_for_each(|(k, v)| v.validate().map_err(|e| format!("[{k}]: {e}")))
    }
}

/// Plain data: nothing beyond decoding to check.
macro_rules! plain {
    ($($t:ty),*) => {
        $(impl Validate for $t {
            fn validate(&self) -> Result<(), String> {
                Ok(())
            }
        })*
    };
}
plain!(u8, u16, u32, u64, i32, i64, f64, bool, String);

impl<A: Validate, B: Validate> Validate for (A, B) {
    fn validate(&self) -> Result<(), String> {
        self.0.validate()?;
        self.1.validate()
    }
}

impl<T: Validate> Validate for Option<T> {
    fn validate(&self) -> Result<(), String> {
        self.as_ref().map_or(Ok(()), Validate::validate)
    }
}

/// The result of [`Store::get`]. `Corrupt` is a normal outcome, not an error:
/// the caller should [`Store::discard`] the entry and recompute it.
/// (Not boxed: a lookup is returned once per `get` and consumed at once, so the
/// size of the `Found` variant costs nothing worth an allocation.)
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Lookup<T> {
    Found(T, Manifest),
    Missing,
    Corrupt { reason: String },
}

impl<T> Lookup<T> {
    /// The value and manifest, if found intact.
    pub fn found(self) -> Option<(T, Manifest)> {
        match self {
            Lookup::Found(v, m) => Some((v, m)),
            _ => None,
        }
    }

    pub fn is_found(&self) -> bool {
        matches!(self, Lookup::Found(..))
    }

    pub fn is_corrupt(&self) -> bool {
        matches!(self, Lookup::Corrupt { .. })
    }
}

/// What is on disk for an id, short of decoding the value.
#[allow(clippy::large_enum_variant)] // short-lived, like `Lookup`
pub(crate) enum Entry {
    Missing,
    Corrupt(String),
    Valid(Manifest, Vec<u8>),
}

/// A handle on a store directory. Cheap to clone; holds no open files, so
/// several processes (and threads) may use one store at once.
#[derive(Debug, Clone)]
pub struct Store {
    root: PathBuf,
}

impl Store {
    /// Open (creating as needed) the store at `root`. Fails, naming the path,
    /// if `root` or one of its subdirectories exists but is not a directory.
    pub fn open(root: &Path) -> Result<Store, StoreError> {
        ensure_dir(root)?;
        for sub in [OBJECTS, MANIFESTS, LOGS, TMP] {
            ensure_dir(&root.join(sub))?;
        }
        Ok(Store {
            root: root.to_path_buf(),
        })
    }

    /// Where the store lives: the CLI path if given, else `$SHEARBAND_STORE`
    /// (if set and non-empty), else `.shearband` in the current directory
    /// (made absolute, so a later change of directory does not move it).
    pub fn resolve_root(cli: Option<&Path>) -> PathBuf {
        if let Some(path) = cli {
            return path.to_path_buf();
        }
        if let Some(env) = std::env::var_os(STORE_ENV).filter(|v| !v.is_empty()) {
            return PathBuf::from(env);
        }
        let rel = PathBuf::from(".shearband");
        std::env::current_dir().map_or(rel.clone(), |cwd| cwd.join(rel))
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn object_path(&self, id: ObjectId) -> PathBuf {
        self.root
            .join(OBJECTS)
            .join(id.shard())
            .join(format!("{id}.bin"))
    }

    pub fn manifest_path(&self, id: ObjectId) -> PathBuf {
        self.root
            .join(MANIFESTS)
            .join(id.shard())
            .join(format!("{id}.json"))
    }

    /// The path of log `name` in `logs/`. Write it under [`Store::temp_path`]
    /// first and [`Store::publish`] it here, so that no reader (and no `gc`)
    /// sees half a log.
    pub fn log_path(&self, name: &str) -> PathBuf {
        self.root.join(LOGS).join(name)
    }

    /// A fresh path in `tmp/`, unique across threads (a counter), processes
    /// (the pid, plus the clock's nanoseconds against pid reuse) and the
    /// nodes of a cluster sharing the store (the host's name). `gc` removes
    /// temp files only once they are an hour old, so a running writer's file
    /// is safe. Separators in `prefix` are replaced by `_`.
    pub fn temp_path(&self, prefix: &str) -> PathBuf {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let prefix = prefix.replace(['/', '\\'], "_");
        self.root.join(TMP).join(format!(
            "{prefix}.{}.{}.{n}.{nanos:09}.tmp",
            host_name(),
            std::process::id()
        ))
    }

    /// Move a finished, already fsynced file from `tmp/` to `dest` (in the
    /// same store, hence the same file system) atomically, creating `dest`'s
    /// directory if needed, and fsync that directory so the rename survives a
    /// crash. The temporary file is removed if the rename fails.
    pub fn publish(&self, tmp: &Path, dest: &Path) -> Result<(), StoreError> {
        let dir = dest.parent().unwrap_or(Path::new("."));
        let result = (|| {
            if !dir.is_dir() {
                fs::create_dir_all(dir).map_err(io_err("create directory", dir))?;
                if let Some(up) = dir.parent() {
                    sync_dir(up)?;
                }
            }
            fs::rename(tmp, dest).map_err(io_err("rename temporary file into", dest))?;
            sync_dir(dir)
        })();
        if result.is_err() {
            let _ = fs::remove_file(tmp);
        }
        result
    }

    /// Write `bytes` to `dest` atomically: temp file, `sync_all`, [`Store::publish`].
    pub fn write_atomic(&self, dest: &Path, bytes: &[u8], prefix: &str) -> Result<(), StoreError> {
        let tmp = self.temp_path(prefix);
        let written = (|| -> io::Result<()> {
            let mut f = OpenOptions::new().write(true).create_new(true).open(&tmp)?;
            if let Some(fits) = injected_disk_full(bytes.len()) {
                f.write_all(&bytes[..fits])?;
                return Err(io::Error::new(
                    io::ErrorKind::StorageFull,
                    format!("No space left on device (injected by {DISK_FULL_ENV})"),
                ));
            }
            f.write_all(bytes)?;
            f.sync_all()
        })();
        if let Err(e) = written {
            let _ = fs::remove_file(&tmp);
            return Err(io_err("write temporary file", &tmp)(e));
        }
        self.publish(&tmp, dest)
    }

    /// Store `value` as the result of `manifest.id`, and return the manifest
    /// as written (object size, blake3 and format version filled in).
    ///
    /// If a valid entry already exists — another thread or process finished
    /// the same task first — it is left alone and its manifest returned: both
    /// callers succeed and the store holds one consistent entry. A corrupt
    /// existing entry is overwritten. Values of one task are assumed to encode
    /// to the same bytes (the engine is deterministic); if two concurrent
    /// writers disagree, a reader may see `Corrupt` and recompute, never a
    /// mismatched value.
    pub fn put<T: Serialize + ?Sized>(
        &self,
        mut manifest: Manifest,
        value: &T,
    ) -> Result<Manifest, StoreError> {
        let id = manifest.id;
        manifest
            .check()
            .map_err(|reason| StoreError::InvalidManifest { id, reason })?;
        if let Entry::Valid(existing, _) = self.entry(id)? {
            return Ok(existing);
        }
        let bytes = codec::encode(value).map_err(|source| StoreError::Encode {
            id,
            kind: manifest.kind.clone(),
            source,
        })?;
        manifest.object_blake3 = blake3::hash(&bytes).to_hex().to_string();
        manifest.object_bytes = bytes.len() as u64;
        manifest.format_version = FORMAT_VERSION;
        let mut json =
            serde_json::to_vec_pretty(&manifest).map_err(|e| StoreError::InvalidManifest {
                id,
                reason: e.to_string(),
            })?;
        json.push(b'\n');

        self.write_atomic(&self.object_path(id), &bytes, "object")?;
        // Someone may have committed while we wrote: keep theirs if it matches
        // the object now on disk.
        if let Entry::Valid(existing, _) = self.entry(id)? {
            return Ok(existing);
        }
        if let Err(e) = self.write_atomic(&self.manifest_path(id), &json, "manifest") {
            // A full disk between the two renames: take the object back
            // rather than leave an orphan, unless a manifest has appeared
            // meanwhile (another writer's commit, which its object serves).
            if !self.manifest_path(id).exists() {
                let _ = fs::remove_file(self.object_path(id));
            }
            return Err(e);
        }
        Ok(manifest)
    }

    /// Look up `id`. `Corrupt` covers a manifest that does not parse, is
    /// too large or names another id, a missing or too large object, a size
    /// or blake3 mismatch, a bad header, a payload that does not decode as `T`
    /// (within its limit) and a value that fails [`Validate`]. I/O errors
    /// other than "not found" are errors (the entry may be fine; the disk is
    /// not).
    pub fn get<T: DeserializeOwned + Validate>(
        &self,
        id: ObjectId,
    ) -> Result<Lookup<T>, StoreError> {
        Ok(match self.entry(id)? {
            Entry::Missing => Lookup::Missing,
            Entry::Corrupt(reason) => Lookup::Corrupt { reason },
            Entry::Valid(manifest, bytes) => match codec::decode::<T>(&bytes) {
                Ok(value) => match value.validate() {
                    Ok(()) => Lookup::Found(value, manifest),
                    Err(e) => Lookup::Corrupt {
                        reason: format!(
                            "object {} of kind {:?} decodes but is not a valid value: {e}",
                            self.object_path(id).display(),
                            manifest.kind
                        ),
                    },
                },
                Err(e) => Lookup::Corrupt {
                    reason: format!(
                        "object {} of kind {:?}: {e}",
                        self.object_path(id).display(),
                        manifest.kind
                    ),
                },
            },
        })
    }

    /// Whether an entry is committed: its manifest parses and the object has
    /// the size it records. Cheap (no hashing); `get` and `verify` check the
    /// bytes.
    pub fn contains(&self, id: ObjectId) -> bool {
        match self.manifest(id) {
            Ok(Some(m)) => fs::metadata(self.object_path(id))
                .is_ok_and(|meta| meta.is_file() && meta.len() == m.object_bytes),
            _ => false,
        }
    }

    /// The manifest of `id`, `None` if there is none; an error if it exists
    /// but cannot be read or parsed.
    pub fn manifest(&self, id: ObjectId) -> Result<Option<Manifest>, StoreError> {
        let path = self.manifest_path(id);
        match read_bounded(&path, None, MAX_MANIFEST_BYTES) {
            Ok(Ok(bytes)) => parse_manifest(&bytes)
                .map(Some)
                .map_err(|reason| StoreError::BadManifest { path, reason }),
            Ok(Err(size)) => Err(StoreError::BadManifest {
                path,
                reason: size.to_string(),
            }),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(io_err("read manifest", path)(e)),
        }
    }

    /// Remove the entry of `id` so it can be recomputed: manifest first (the
    /// entry stops existing at once), then the object. Logs are left to `gc`.
    /// Removing an absent entry is not an error.
    pub fn discard(&self, id: ObjectId) -> Result<(), StoreError> {
        let manifest = self.manifest_path(id);
        remove_if_present(&manifest)?;
        if let Some(dir) = manifest.parent().filter(|d| d.is_dir()) {
            sync_dir(dir)?;
        }
        remove_if_present(&self.object_path(id))?;
        Ok(())
    }

    /// The state of an entry, with its object bytes if valid.
    pub(crate) fn entry(&self, id: ObjectId) -> Result<Entry, StoreError> {
        let mpath = self.manifest_path(id);
        let manifest = match read_bounded(&mpath, None, MAX_MANIFEST_BYTES) {
            Ok(Ok(bytes)) => match parse_manifest(&bytes) {
                Ok(m) => m,
                Err(reason) => {
                    return Ok(Entry::Corrupt(format!(
                        "manifest {}: {reason}",
                        mpath.display()
                    )));
                }
            },
            Ok(Err(size)) => {
                return Ok(Entry::Corrupt(format!(
                    "manifest {} {size}",
                    mpath.display()
                )));
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Entry::Missing),
            Err(e) => return Err(io_err("read manifest", mpath)(e)),
        };
        if manifest.id != id {
            return Ok(Entry::Corrupt(format!(
                "manifest {} names id {}",
                mpath.display(),
                manifest.id
            )));
        }
        let opath = self.object_path(id);
        // the size is checked against the manifest and the bound before the
        // object is read whole
        let bytes = match read_bounded(&opath, Some(manifest.object_bytes), MAX_OBJECT_BYTES) {
            Ok(Ok(b)) => b,
            Ok(Err(size)) => {
                return Ok(Entry::Corrupt(format!("object {} {size}", opath.display())));
            }
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Ok(Entry::Corrupt(format!(
                    "object {} is missing but its manifest exists",
                    opath.display()
                )));
            }
            Err(e) => return Err(io_err("read object", opath)(e)),
        };
        if bytes.len() as u64 != manifest.object_bytes {
            return Ok(Entry::Corrupt(format!(
                "object {} has {} bytes, its manifest records {} (truncated or overwritten)",
                opath.display(),
                bytes.len(),
                manifest.object_bytes
            )));
        }
        let hash = blake3::hash(&bytes).to_hex();
        if hash.as_str() != manifest.object_blake3 {
            return Ok(Entry::Corrupt(format!(
                "object {} has blake3 {hash}, its manifest records {}",
                opath.display(),
                manifest.object_blake3
            )));
        }
        if let Err(e) = codec::check_frame(&bytes) {
            return Ok(Entry::Corrupt(format!("object {}: {e}", opath.display())));
        }
        Ok(Entry::Valid(manifest, bytes))
    }
}

/// Fault injection for tests (docs/reliability.md): with
/// `SHEARBAND_INJECT_DISK_FULL_AFTER=BYTES`, [`Store::write_atomic`] fails
/// with `StorageFull` once this process has written BYTES through it, the
/// failing write cut short as a full disk cuts it. Unset (always, outside
/// tests) it costs one look-up of the variable per process.
pub const DISK_FULL_ENV: &str = "SHEARBAND_INJECT_DISK_FULL_AFTER";

/// How many of the next write's `len` bytes fit before the injected full
/// disk; `None` when they all fit (or nothing is injected).
fn injected_disk_full(len: usize) -> Option<usize> {
    static LIMIT: std::sync::OnceLock<Option<u64>> = std::sync::OnceLock::new();
    static WRITTEN: AtomicU64 = AtomicU64::new(0);
    let limit = (*LIMIT.get_or_init(|| std::env::var(DISK_FULL_ENV).ok()?.parse().ok()))?;
    let before = WRITTEN.fetch_add(len as u64, Ordering::Relaxed);
    let after = before + len as u64;
    (after > limit).then(|| limit.saturating_sub(before) as usize)
}

/// Why a file was not read: its size (from its open handle, so a file
/// swapped meanwhile cannot slip past) is over the bound or not the one the
/// manifest records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct BadSize {
    len: u64,
    expected: Option<u64>,
    max: u64,
}

impl std::fmt::Display for BadSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.expected {
            Some(e) if e != self.len => write!(
                f,
                "has {} bytes, its manifest records {e} (truncated or overwritten)",
                self.len
            ),
            _ => write!(
                f,
                "has {} bytes, more than the {} this build reads",
                self.len, self.max
            ),
        }
    }
}

/// Read `path` whole if its size is at most `max` and, if given, `expected`;
/// never reads more than that size plus one byte (a file growing meanwhile is
/// caught as a size mismatch, not read on).
pub(crate) fn read_bounded(
    path: &Path,
    expected: Option<u64>,
    max: u64,
) -> io::Result<Result<Vec<u8>, BadSize>> {
    let file = File::open(path)?;
    let len = file.metadata()?.len();
    let bad = BadSize { len, expected, max };
    if len > max || expected.is_some_and(|e| e != len) {
        return Ok(Err(bad));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(len + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 != len {
        return Ok(Err(BadSize {
            len: bytes.len() as u64,
            ..bad
        }));
    }
    Ok(Ok(bytes))
}

pub(crate) fn parse_manifest(bytes: &[u8]) -> Result<Manifest, String> {
    serde_json::from_slice(bytes).map_err(|e| format!("not a valid manifest: {e}"))
}

/// Create `path` as a directory unless it is one; a file there is an error.
fn ensure_dir(path: &Path) -> Result<(), StoreError> {
    match fs::metadata(path) {
        Ok(meta) if meta.is_dir() => Ok(()),
        Ok(_) => Err(StoreError::NotADirectory {
            path: path.to_path_buf(),
        }),
        Err(e) if e.kind() == io::ErrorKind::NotFound => match fs::create_dir_all(path) {
            Ok(()) => Ok(()),
            // A file created concurrently, or a file as an ancestor.
            Err(_) if path.exists() && !path.is_dir() => Err(StoreError::NotADirectory {
                path: path.to_path_buf(),
            }),
            Err(e) => Err(io_err("create directory", path)(e)),
        },
        Err(e) => Err(io_err("inspect", path)(e)),
    }
}

pub(crate) fn remove_if_present(path: &Path) -> Result<bool, StoreError> {
    match fs::remove_file(path) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(io_err("remove", path)(e)),
    }
}

/// This host's name, for temporary files that processes on many nodes
/// write into one shared store (Linux's; "host" where it cannot be read),
/// kept to the characters a file name can carry anywhere.
fn host_name() -> &'static str {
    static NAME: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    NAME.get_or_init(|| {
        let raw = fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
        let clean: String = raw
            .trim()
            .chars()
            .filter(|c| c.is_ascii_alphanumeric() || *c == '-')
            .take(64)
            .collect();
        if clean.is_empty() {
            "host".into()
        } else {
            clean
        }
    })
}

/// fsync a directory so that renames and removals in it are durable. File
/// systems that cannot sync a directory (it is then not needed) are ignored.
fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    #[cfg(unix)]
    {
        let result = File::open(dir).and_then(|d| d.sync_all());
        match result {
            Ok(()) => Ok(()),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::InvalidInput | io::ErrorKind::Unsupported
                ) =>
            {
                Ok(())
            }
            Err(e) => Err(io_err("fsync directory", dir)(e)),
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (dir, File::open);
        Ok(())
    }
}
