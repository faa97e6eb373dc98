//! The MCAP log each pipeline stage writes, readable in Foxglove with no plugin.
//!
//! Every message is JSON with a `jsonschema` schema, so viewers decode it from
//! the file alone: time series on the caller's topics
//! ([`STAGE_SAMPLE`](schemas::STAGE_SAMPLE)), events as `foxglove.Log` on
//! [`LOG_TOPIC`], packing snapshots as `foxglove.SceneUpdate` on
//! [`SCENE_TOPIC`], and MCAP Metadata records for hashes and parameters.
//!
//! The file is reproducible: the same calls give the same bytes. Times are the
//! caller's simulation-derived nanoseconds (never the wall clock), the library
//! string depends only on the crate version, compression runs in the calling
//! thread (a thread count taken from the machine would change the bytes), and
//! all ids and orders follow the order of the calls.
//!
//! A log is written to a temporary path and renamed onto its final path by
//! [`StageLog::finish`], so a final path only ever holds a complete,
//! indexed file. A log dropped without `finish` (a failed stage) never creates
//! the final path; its temporary file is left behind, closed by the mcap
//! writer's own drop, for post-mortem reading.

mod messages;
pub mod schemas;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, McapError, WriteOptions, Writer};
use thiserror::Error;

pub use messages::{FieldSample, Level, SphereMarker, StageSample, color_by};
use messages::{WireLog, WireSceneUpdate, WireTime, first_non_finite_sphere};
pub use schemas::MessageSchema;

/// Topic of [`StageLog::event`] messages.
pub const LOG_TOPIC: &str = "/log";
/// Topic of [`StageLog::scene`] messages.
pub const SCENE_TOPIC: &str = "/packing";
/// Topic of the field frames' packings, coloured by incremental shear
/// strain ([`StageLog::scene_on`]; the colour scale is in the channel's
/// metadata).
pub const FIELD_SCENE_TOPIC: &str = "/fields/packing";
/// Topic of [`StageLog::field_sample`] messages.
pub const FIELD_TOPIC: &str = "/fields";
/// Entity id of the packing in every scene update: each update replaces the last.
pub const SCENE_ENTITY_ID: &str = "packing";
/// Library string of the MCAP header: constant per crate version, so that it
/// does not make two builds of the same version write different bytes.
pub const LIBRARY: &str = concat!("shearband ", env!("CARGO_PKG_VERSION"));
/// Chunk compression: zstd, from the mcap crate's default features.
pub const COMPRESSION: Compression = Compression::Zstd;

/// What can go wrong writing a stage log; each names the file.
#[derive(Debug, Error)]
pub enum LogError {
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("renaming MCAP log {from} to {to}: {source}")]
    Rename {
        from: PathBuf,
        to: PathBuf,
        source: std::io::Error,
    },
    #[error("writing MCAP log {path}: {source}")]
    Mcap { path: PathBuf, source: McapError },
    #[error("encoding a {schema} message on {topic} for MCAP log {path}: {source}")]
    Json {
        path: PathBuf,
        topic: String,
        schema: &'static str,
        source: serde_json::Error,
    },
    #[error(
        "MCAP log {path}: non-finite {field} in a message on {topic} (JSON has no NaN or infinity)"
    )]
    NonFinite {
        path: PathBuf,
        topic: String,
        field: String,
    },
    #[error(
        "MCAP log {path}: topic {topic} already carries {existing} messages, cannot also carry {requested}"
    )]
    TopicConflict {
        path: PathBuf,
        topic: String,
        existing: &'static str,
        requested: &'static str,
    },
    #[error("MCAP log {path}: the temporary path must differ from the final path")]
    SamePath { path: PathBuf },
}

/// A channel created on first use of its topic.
struct ChannelState {
    id: u16,
    schema: &'static str,
    /// Next message sequence number on this channel.
    sequence: u32,
}

/// Writer of one stage's MCAP log (see the module docs).
pub struct StageLog {
    writer: Writer<BufWriter<File>>,
    final_path: PathBuf,
    temp_path: PathBuf,
    schema_ids: BTreeMap<&'static str, u16>,
    channels: BTreeMap<String, ChannelState>,
}

impl StageLog {
    /// Starts a log at `temp_path` (created or truncated) that
    /// [`finish`](Self::finish) will move to `final_path`.
    pub fn create(final_path: &Path, temp_path: &Path) -> Result<StageLog, LogError> {
        if final_path == temp_path {
            return Err(LogError::SamePath {
                path: final_path.to_path_buf(),
            });
        }
        let file = File::create(temp_path).map_err(|source| LogError::Io {
            op: "creating MCAP log",
            path: temp_path.to_path_buf(),
            source,
        })?;
        let options = WriteOptions::new()
            .compression(Some(COMPRESSION))
            // 0 = compress in this thread: no worker pool per log, and bytes
            // that cannot depend on the machine's CPU count.
            .compression_threads(0)
            .library(LIBRARY)
            // Chunk indexes, message indexes and statistics (the defaults, made
            // explicit): they let viewers seek without scanning the file.
            .use_chunks(true)
            .emit_chunk_indexes(true)
            .emit_message_indexes(true)
            .emit_statistics(true)
            .emit_summary_offsets(true);
        let writer = options
            .create(BufWriter::new(file))
            .map_err(|source| LogError::Mcap {
                path: temp_path.to_path_buf(),
                source,
            })?;
        Ok(StageLog {
            writer,
            final_path: final_path.to_path_buf(),
            temp_path: temp_path.to_path_buf(),
            schema_ids: BTreeMap::new(),
            channels: BTreeMap::new(),
        })
    }

    /// Where the finished log will be.
    pub fn final_path(&self) -> &Path {
        &self.final_path
    }

    /// Where the log is being written.
    pub fn temp_path(&self) -> &Path {
        &self.temp_path
    }

    /// Appends a time-series sample on `topic` (e.g. "/series") at `time_ns`.
    ///
    /// Refuses non-finite values: JSON cannot carry them.
    pub fn series(
        &mut self,
        topic: &str,
        time_ns: u64,
        sample: &StageSample,
    ) -> Result<(), LogError> {
        if let Some(field) = sample.first_non_finite() {
            return Err(self.non_finite(topic, field.to_string()));
        }
        self.write_json(topic, schemas::STAGE_SAMPLE, time_ns, sample)
    }

    /// Appends an event on [`LOG_TOPIC`] as a `foxglove.Log` message, shown in
    /// Foxglove's Log panel; `name` is the emitter (e.g. the stage).
    ///
    /// `file` and `line` are left empty: source locations would change the
    /// bytes whenever the code moves.
    pub fn event(
        &mut self,
        time_ns: u64,
        level: Level,
        name: &str,
        message: &str,
    ) -> Result<(), LogError> {
        let log = WireLog {
            timestamp: WireTime::from_ns(time_ns),
            level: level as u8,
            message,
            name,
            file: "",
            line: 0,
        };
        self.write_json(LOG_TOPIC, schemas::FOXGLOVE_LOG, time_ns, &log)
    }

    /// Appends a packing snapshot on [`SCENE_TOPIC`] as a `foxglove.SceneUpdate`
    /// with one entity ([`SCENE_ENTITY_ID`]) of spheres in `frame_id`; each
    /// snapshot replaces the previous one in the 3D panel.
    pub fn scene(
        &mut self,
        time_ns: u64,
        frame_id: &str,
        spheres: &[SphereMarker],
    ) -> Result<(), LogError> {
        self.scene_on(SCENE_TOPIC, time_ns, frame_id, spheres, &BTreeMap::new())
    }

    /// A packing snapshot as [`Self::scene`] does, on `topic`, whose
    /// channel carries `channel_metadata` (a colour scale, say) when this
    /// call creates it.
    pub fn scene_on(
        &mut self,
        topic: &str,
        time_ns: u64,
        frame_id: &str,
        spheres: &[SphereMarker],
        channel_metadata: &BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        if let Some(i) = first_non_finite_sphere(spheres) {
            return Err(self.non_finite(topic, format!("sphere {i}")));
        }
        let update = WireSceneUpdate::spheres(time_ns, frame_id, SCENE_ENTITY_ID, spheres);
        self.write_json_with(
            topic,
            schemas::FOXGLOVE_SCENE_UPDATE,
            time_ns,
            &update,
            channel_metadata,
        )
    }

    /// Appends a field frame's summary on [`FIELD_TOPIC`].
    pub fn field_sample(&mut self, time_ns: u64, sample: &FieldSample) -> Result<(), LogError> {
        if let Some(field) = sample.first_non_finite() {
            return Err(self.non_finite(FIELD_TOPIC, field.to_string()));
        }
        self.write_json(FIELD_TOPIC, schemas::FIELD_SAMPLE, time_ns, sample)
    }

    /// Writes an MCAP Metadata record `name` (object hashes, parameters): it
    /// is listed in the summary, so tools read it without scanning messages.
    pub fn metadata(&mut self, name: &str, map: &BTreeMap<String, String>) -> Result<(), LogError> {
        let record = Metadata {
            name: name.to_string(),
            metadata: map.clone(),
        };
        self.writer
            .write_metadata(&record)
            .map_err(|source| LogError::Mcap {
                path: self.temp_path.clone(),
                source,
            })
    }

    /// Writes the summary and index, flushes and syncs the file, and renames
    /// it onto the final path (replacing any file there) in one atomic step.
    pub fn finish(self) -> Result<(), LogError> {
        let StageLog {
            mut writer,
            final_path,
            temp_path,
            ..
        } = self;
        let mcap_err = |source| LogError::Mcap {
            path: temp_path.clone(),
            source,
        };
        writer.finish().map_err(mcap_err)?;
        let file = writer.into_inner().into_inner().map_err(|e| LogError::Io {
            op: "flushing MCAP log",
            path: temp_path.clone(),
            source: e.into_error(),
        })?;
        // Data on disk before the rename makes it visible under the final name.
        file.sync_all().map_err(|source| LogError::Io {
            op: "syncing MCAP log",
            path: temp_path.clone(),
            source,
        })?;
        drop(file);
        std::fs::rename(&temp_path, &final_path).map_err(|source| LogError::Rename {
            from: temp_path.clone(),
            to: final_path.clone(),
            source,
        })?;
        sync_parent_dir(&final_path)
    }

    fn non_finite(&self, topic: &str, field: String) -> LogError {
        LogError::NonFinite {
            path: self.temp_path.clone(),
            topic: topic.to_string(),
            field,
        }
    }

    /// Serializes `value` and writes it on `topic`, creating the schema and
    /// channel on first use.
    fn write_json<T: serde::Serialize>(
        &mut self,
        topic: &str,
        schema: MessageSchema,
        time_ns: u64,
        value: &T,
    ) -> Result<(), LogError> {
        self.write_json_with(topic, schema, time_ns, value, &BTreeMap::new())
    }

    /// [`Self::write_json`] with the metadata of the channel, should this
    /// call create it.
    fn write_json_with<T: serde::Serialize>(
        &mut self,
        topic: &str,
        schema: MessageSchema,
        time_ns: u64,
        value: &T,
        channel_metadata: &BTreeMap<String, String>,
    ) -> Result<(), LogError> {
        let data = serde_json::to_vec(value).map_err(|source| LogError::Json {
            path: self.temp_path.clone(),
            topic: topic.to_string(),
            schema: schema.name,
            source,
        })?;
        let (channel_id, sequence) = self.channel(topic, schema, channel_metadata)?;
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(|source| LogError::Mcap {
                path: self.temp_path.clone(),
                source,
            })
    }

    /// The channel of `topic` and the next sequence number on it.
    fn channel(
        &mut self,
        topic: &str,
        schema: MessageSchema,
        metadata: &BTreeMap<String, String>,
    ) -> Result<(u16, u32), LogError> {
        if let Some(ch) = self.channels.get_mut(topic) {
            if ch.schema != schema.name {
                return Err(LogError::TopicConflict {
                    path: self.temp_path.clone(),
                    topic: topic.to_string(),
                    existing: ch.schema,
                    requested: schema.name,
                });
            }
            let sequence = ch.sequence;
            ch.sequence = ch.sequence.wrapping_add(1);
            return Ok((ch.id, sequence));
        }
        let mcap_err = |path: &Path| {
            let path = path.to_path_buf();
            move |source| LogError::Mcap { path, source }
        };
        let schema_id = match self.schema_ids.get(schema.name) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema(
                        schema.name,
                        schemas::SCHEMA_ENCODING,
                        schema.data.as_bytes(),
                    )
                    .map_err(mcap_err(&self.temp_path))?;
                self.schema_ids.insert(schema.name, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema_id, topic, schemas::MESSAGE_ENCODING, metadata)
            .map_err(mcap_err(&self.temp_path))?;
        self.channels.insert(
            topic.to_string(),
            ChannelState {
                id,
                schema: schema.name,
                sequence: 1,
            },
        );
        Ok((id, 0))
    }
}

/// Makes the rename durable: on Unix a rename lives in the directory, which
/// needs its own sync. Elsewhere directories cannot be opened for this.
#[cfg(unix)]
fn sync_parent_dir(path: &Path) -> Result<(), LogError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|source| LogError::Io {
            op: "syncing directory of MCAP log",
            path: dir.to_path_buf(),
            source,
        })
}

#[cfg(not(unix))]
fn sync_parent_dir(_path: &Path) -> Result<(), LogError> {
    Ok(())
}
