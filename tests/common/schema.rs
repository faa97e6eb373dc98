//! Checking a file a user reads against its JSON Schema in data-schema/.

use std::path::Path;

/// Fail the test unless the JSON file at `path` matches `schema` (the
/// schema's text), listing every violation.
pub fn assert_matches(path: &Path, schema: &str) {
    let schema: serde_json::Value = serde_json::from_str(schema).unwrap();
    let validator = jsonschema::validator_for(&schema).expect("schema compiles");
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let value: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
    let errors: Vec<String> = validator
        .iter_errors(&value)
        .map(|e| e.to_string())
        .collect();
    assert!(
        errors.is_empty(),
        "{} does not match its schema: {errors:?}",
        path.display()
    );
}
