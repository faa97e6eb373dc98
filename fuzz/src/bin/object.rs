//! Fuzz the object decoder: the first byte picks the kind (prepare, shear,
//! reference, probe, assemble, evaluate), the rest is an object file. A value
//! that decodes is validated; a system that validates is evaluated (the
//! unchecked AVX-512 kernel and gather), so an index that gets past the
//! checks shows as a crash. Decoding may fail; it must never crash.
use shearband::store::fuzzing::decode_and_use;

fn main() {
    afl::fuzz!(|data: &[u8]| {
        decode_and_use(data);
    });
}
