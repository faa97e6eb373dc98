//! Fuzz the manifest reader (JSON, `deny_unknown_fields`), and the store's
//! lookup of an entry whose manifest is the input.
fn main() {
    afl::fuzz!(|data: &[u8]| {
        shearband::store::fuzzing::read_manifest(data);
    });
}
