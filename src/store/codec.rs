//! The object codec: the only place in the crate that calls bincode.
//!
//! bincode is pinned at `=2.0.1` and treated as frozen: its wire format is part
//! of every stored object, so upgrading it would silently change bytes (and
//! possibly meaning). Keeping every call here means a future format change is
//! one new `FORMAT_VERSION` and one decoder branch, not a hunt through the crate.
//!
//! An object file is a fixed 20-byte header followed by the bincode payload:
//!
//! | bytes  | content                                              |
//! |--------|------------------------------------------------------|
//! | 0..8   | [`MAGIC`]                                            |
//! | 8..12  | format version, `u32` little-endian ([`FORMAT_VERSION`]) |
//! | 12..20 | payload length in bytes, `u64` little-endian         |
//! | 20..   | `bincode::serde` payload, `config::standard()`       |
//!
//! The explicit length lets a truncated or over-long file be told apart from a
//! payload that merely fails to decode, so error messages say what happened.
//!
//! Nothing decoded is trusted: bincode decodes under a limit sized from the
//! payload (see [`claim_limit`]), so a short payload that declares a huge
//! string or byte buffer is an error, not an allocation that aborts the
//! process, and an object larger than [`MAX_OBJECT_BYTES`] is refused before
//! it is read. What the bytes *mean* is checked by the store's `Validate`.

use serde::Serialize;
use serde::de::DeserializeOwned;
use thiserror::Error;

/// File signature. The last byte is the generation of the *header layout*
/// (magic, u32 version, u64 length); payload format changes bump
/// [`FORMAT_VERSION`] instead.
pub const MAGIC: [u8; 8] = *b"SHRBAND\x01";

/// Version of the payload encoding (bincode 2.0.1 serde, standard config).
/// Bump it whenever the bytes of an unchanged value would change.
pub const FORMAT_VERSION: u32 = 1;

/// Length of the header in bytes: magic + version + payload length.
pub const HEADER_LEN: usize = 8 + 4 + 8;

/// The largest object file the store writes or reads (512 MiB: a checkpoint
/// takes about 1 kB per particle, so this is some 500 000 particles; the
/// paper's runs have 4000). Checked against the file's size before it is read.
pub const MAX_OBJECT_BYTES: u64 = 512 << 20;

/// Bytes bincode may claim per payload byte for a valid value. bincode's
/// limit counts the *in-memory* size of what it decodes: a varint `u64`,
/// `usize` or sequence length takes one byte on the wire and claims 8, a
/// `u32` or enum tag one and 4, an `f64` eight and 8, a string's bytes one
/// each. So a value without 128-bit integers (this crate has none) claims at
/// most 8 bytes per payload byte, and a limit of 8 times the payload never
/// refuses a valid object.
pub const CLAIM_PER_BYTE: usize = 8;

/// The smallest limit used (a tiny payload still decodes its length prefixes).
const MIN_LIMIT_LOG2: u32 = 12;
/// The largest: 8 x [`MAX_OBJECT_BYTES`] = 4 GiB.
const MAX_LIMIT_LOG2: u32 = 32;
const _: () = assert!((MAX_OBJECT_BYTES as usize) * CLAIM_PER_BYTE <= 1 << MAX_LIMIT_LOG2);

/// What can go wrong encoding or decoding an object; each names what was found.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum CodecError {
    #[error("cannot encode value with bincode: {0}")]
    Encode(String),
    #[error("not a shearband object: {len} bytes is shorter than the {HEADER_LEN}-byte header")]
    ShortHeader { len: usize },
    #[error("not a shearband object: magic bytes {found:02x?}, expected {MAGIC:02x?}")]
    BadMagic { found: [u8; 8] },
    #[error(
        "object format version {found} is not supported: this build of shearband reads format version {supported} only"
    )]
    UnsupportedVersion { found: u32, supported: u32 },
    #[error(
        "truncated object: header declares a {declared}-byte payload but only {available} bytes follow"
    )]
    Truncated { declared: u64, available: u64 },
    #[error("{extra} trailing bytes after the declared {declared}-byte payload")]
    TrailingBytes { declared: u64, extra: u64 },
    #[error("payload does not decode as the requested type: {0}")]
    Decode(String),
    #[error("payload decoded using only {used} of its {len} bytes")]
    UnusedPayload { used: usize, len: usize },
    #[error("object of {len} bytes is larger than the {max}-byte limit of this build")]
    TooLarge { len: u64, max: u64 },
}

/// The bincode configuration of format version 1. Fixed: varint integers,
/// little-endian, no limit (the payload slice bounds every read).
fn config() -> bincode::config::Configuration {
    bincode::config::standard()
}

/// Encode `value` as header + bincode payload.
///
/// Fallible because bincode's serde bridge rejects some shapes (for example a
/// sequence serialized without a known length) and `Serialize` impls may fail.
pub fn encode<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, CodecError> {
    let payload = canonical_bytes(value)?;
    let len = (HEADER_LEN + payload.len()) as u64;
    if len > MAX_OBJECT_BYTES {
        return Err(CodecError::TooLarge {
            len,
            max: MAX_OBJECT_BYTES,
        });
    }
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&payload);
    Ok(out)
}

/// Decode bytes written by [`encode`]: checks the frame ([`check_frame`]),
/// then requires the payload to decode as `T` using every byte, under a
/// limit of [`claim_limit`] bytes (what bincode may allocate).
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    let payload = check_frame(bytes)?;
    let (value, used) = decode_limited::<T>(payload).map_err(|e| match e {
        bincode::error::DecodeError::LimitExceeded => CodecError::Decode(format!(
            "the payload declares more than the {} bytes {} payload bytes can hold (a length field is damaged)",
            claim_limit(payload.len()),
            payload.len()
        )),
        e => CodecError::Decode(e.to_string()),
    })?;
    if used != payload.len() {
        return Err(CodecError::UnusedPayload {
            used,
            len: payload.len(),
        });
    }
    Ok(value)
}

/// The decode limit of a payload of `len` bytes: [`CLAIM_PER_BYTE`] times
/// `len`, rounded up to a power of two (the limit is a type parameter of
/// bincode's configuration, so one decoder is built per power of two), at
/// least 4 KiB. What a damaged length field can make bincode allocate is
/// bounded by it: at most 16 times the payload.
pub fn claim_limit(len: usize) -> usize {
    len.saturating_mul(CLAIM_PER_BYTE)
        .max(1 << MIN_LIMIT_LOG2)
        .checked_next_power_of_two()
        .unwrap_or(usize::MAX)
}

/// bincode's `decode_from_slice` with the limit [`claim_limit`] of `payload`
/// (an error beyond the largest, which [`check_frame`]'s size bound excludes).
fn decode_limited<T: DeserializeOwned>(
    payload: &[u8],
) -> Result<(T, usize), bincode::error::DecodeError> {
    let limit = claim_limit(payload.len());
    macro_rules! limited {
        ($($k:literal)*) => {
            $(
                if limit == 1usize << $k {
                    return bincode::serde::decode_from_slice::<T, _>(
                        payload,
                        config().with_limit::<{ 1usize << $k }>(),
                    );
                }
            )*
        };
    }
    const _: () = assert!(MIN_LIMIT_LOG2 == 12 && MAX_LIMIT_LOG2 == 32);
    limited!(12 13 14 15 16 17 18 19 20 21 22 23 24 25 26 27 28 29 30 31 32);
    Err(bincode::error::DecodeError::LimitExceeded)
}

/// Check magic, version and length without decoding, and return the payload.
/// Used by `Store::verify`, which does not know the stored types.
pub fn check_frame(bytes: &[u8]) -> Result<&[u8], CodecError> {
    if bytes.len() < HEADER_LEN {
        return Err(CodecError::ShortHeader { len: bytes.len() });
    }
    if bytes.len() as u64 > MAX_OBJECT_BYTES {
        return Err(CodecError::TooLarge {
            len: bytes.len() as u64,
            max: MAX_OBJECT_BYTES,
        });
    }
    let (magic, rest) = bytes.split_at(8);
    let (version, rest) = rest.split_at(4);
    let (length, payload) = rest.split_at(8);
    let magic: [u8; 8] = magic.try_into().expect("8-byte split");
    if magic != MAGIC {
        return Err(CodecError::BadMagic { found: magic });
    }
    let version = u32::from_le_bytes(version.try_into().expect("4-byte split"));
    if version != FORMAT_VERSION {
        return Err(CodecError::UnsupportedVersion {
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    let declared = u64::from_le_bytes(length.try_into().expect("8-byte split"));
    let available = payload.len() as u64;
    if available < declared {
        return Err(CodecError::Truncated {
            declared,
            available,
        });
    }
    if available > declared {
        return Err(CodecError::TrailingBytes {
            declared,
            extra: available - declared,
        });
    }
    Ok(payload)
}

/// The bare bincode bytes of `value` (no header), used to hash task keys.
///
/// These bytes are canonical — the same value always gives the same bytes —
/// because bincode writes fields in serde's declaration order, which is fixed
/// at compile time, and writes floats as their exact bit patterns. The one
/// source of nondeterminism would be a map with unspecified iteration order,
/// which is why keyed parameters in this project use `BTreeMap`, never
/// `HashMap`. Renaming, reordering or retyping a parameter field changes the
/// key, which is intended: it is a different task.
pub fn canonical_bytes<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, CodecError> {
    bincode::serde::encode_to_vec(value, config()).map_err(|e| CodecError::Encode(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    #[test]
    fn header_layout() {
        let bytes = encode(&7u8).unwrap();
        assert_eq!(&bytes[..8], &MAGIC);
        assert_eq!(&bytes[8..12], &1u32.to_le_bytes());
        assert_eq!(&bytes[12..20], &1u64.to_le_bytes());
        assert_eq!(&bytes[20..], &[7]);
    }

    #[test]
    fn round_trip_and_unused_payload() {
        let v: BTreeMap<String, Vec<f64>> = [("a".into(), vec![1.0, f64::NAN])].into();
        let back: BTreeMap<String, Vec<f64>> = decode(&encode(&v).unwrap()).unwrap();
        assert_eq!(back["a"][1].to_bits(), f64::NAN.to_bits());
        // Two u8s decoded as one: the frame is fine but a byte is left over.
        let bytes = encode(&(1u8, 2u8)).unwrap();
        assert_eq!(
            decode::<u8>(&bytes),
            Err(CodecError::UnusedPayload { used: 1, len: 2 })
        );
    }

    #[test]
    fn short_and_truncated() {
        let bytes = encode(&vec![1u64, 2, 3]).unwrap();
        assert_eq!(
            check_frame(&bytes[..5]),
            Err(CodecError::ShortHeader { len: 5 })
        );
        assert!(matches!(
            check_frame(&bytes[..bytes.len() - 1]),
            Err(CodecError::Truncated { .. })
        ));
    }

    #[test]
    fn unknown_length_sequence_is_an_error_not_a_panic() {
        struct NoLen;
        impl Serialize for NoLen {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                use serde::ser::SerializeSeq;
                s.serialize_seq(None)?.end()
            }
        }
        assert!(matches!(encode(&NoLen), Err(CodecError::Encode(_))));
    }
}
