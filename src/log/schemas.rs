//! The JSON Schemas embedded in every log, taken verbatim from `data-schema/`.
//!
//! Embedding the files (rather than building schemas in code) means the file
//! in the repository is byte for byte the schema a viewer sees, and a test can
//! validate messages against the same file.

/// A message schema: its MCAP name and its JSON Schema text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageSchema {
    /// MCAP schema name; Foxglove picks panels by it (`foxglove.SceneUpdate`
    /// opens in the 3D panel).
    pub name: &'static str,
    /// File name under `data-schema/`.
    pub file: &'static str,
    /// JSON Schema text, written as the MCAP schema data.
    pub data: &'static str,
}

/// MCAP schema encoding of all shearband schemas.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// MCAP message encoding of all shearband channels.
pub const MESSAGE_ENCODING: &str = "json";

/// Time-series samples (any topic given to `StageLog::series`).
pub const STAGE_SAMPLE: MessageSchema = MessageSchema {
    name: "shearband.StageSample",
    file: "shearband.StageSample.json",
    data: include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data-schema/shearband.StageSample.json"
    )),
};

/// Events, shown in Foxglove's Log panel.
pub const FOXGLOVE_LOG: MessageSchema = MessageSchema {
    name: "foxglove.Log",
    file: "foxglove.Log.json",
    data: include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data-schema/foxglove.Log.json"
    )),
};

/// Packing snapshots, shown in Foxglove's 3D panel.
pub const FOXGLOVE_SCENE_UPDATE: MessageSchema = MessageSchema {
    name: "foxglove.SceneUpdate",
    file: "foxglove.SceneUpdate.json",
    data: include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data-schema/foxglove.SceneUpdate.json"
    )),
};

/// Field-frame summaries (`/fields`).
pub const FIELD_SAMPLE: MessageSchema = MessageSchema {
    name: "shearband.FieldSample",
    file: "shearband.FieldSample.json",
    data: include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/data-schema/shearband.FieldSample.json"
    )),
};

/// Every schema a stage log may contain.
pub const ALL: [MessageSchema; 4] = [
    STAGE_SAMPLE,
    FOXGLOVE_LOG,
    FOXGLOVE_SCENE_UPDATE,
    FIELD_SAMPLE,
];
