//! Object ids: the blake3 hash of a task key.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};
use thiserror::Error;

use super::codec::{self, CodecError};

/// The id of a stored result: 32 bytes of blake3, written as 64 lowercase hex
/// digits (in file names, manifests and logs alike, so they can be grepped).
///
/// An id names a *task* — what was computed from what — not the bytes of its
/// result; the manifest records the hash of the bytes separately. Two runs of
/// the same task therefore find each other's results.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ObjectId([u8; 32]);

/// A string that is not 64 lowercase hex digits.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
#[error("invalid object id {input:?}: {reason}")]
pub struct ParseIdError {
    pub input: String,
    pub reason: &'static str,
}

impl ObjectId {
    pub const fn from_bytes(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    pub const fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// The key of a task: blake3 of the canonical bytes of
    /// `(kind, physics_version, inputs, params)`.
    ///
    /// What is deliberately *not* in the key: the git commit, the binary and
    /// the host. A refactor that does not change results must not invalidate
    /// the store; a change that does must bump `physics_version`. `inputs` are
    /// in order (their order is part of the task). See
    /// [`codec::canonical_bytes`] for why the bytes are canonical.
    ///
    /// # Panics
    /// If `params` cannot be encoded by bincode (for example a sequence
    /// serialized without a length): a programming error in the parameter
    /// type, found on its first use. [`ObjectId::try_for_task`] returns it.
    pub fn for_task<P: Serialize + ?Sized>(
        kind: &str,
        params: &P,
        inputs: &[ObjectId],
        physics_version: u32,
    ) -> ObjectId {
        match Self::try_for_task(kind, params, inputs, physics_version) {
            Ok(id) => id,
            Err(e) => panic!("task key of kind {kind:?} cannot be encoded: {e}"),
        }
    }

    /// [`ObjectId::for_task`], returning the encoding error instead of panicking.
    pub fn try_for_task<P: Serialize + ?Sized>(
        kind: &str,
        params: &P,
        inputs: &[ObjectId],
        physics_version: u32,
    ) -> Result<ObjectId, CodecError> {
        let bytes = codec::canonical_bytes(&(kind, physics_version, inputs, params))?;
        Ok(ObjectId(*blake3::hash(&bytes).as_bytes()))
    }

    /// 64 lowercase hex digits.
    pub fn to_hex(&self) -> String {
        self.to_string()
    }

    /// The first two hex digits: the shard directory, so that no directory
    /// holds more than 1/256 of the store.
    pub fn shard(&self) -> String {
        format!("{:02x}", self.0[0])
    }
}

impl fmt::Display for ObjectId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for b in &self.0 {
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

impl fmt::Debug for ObjectId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ObjectId({self})")
    }
}

impl FromStr for ObjectId {
    type Err = ParseIdError;

    /// Only lowercase hex is accepted, so that an id has one spelling and one
    /// file name.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = |reason| ParseIdError {
            input: s.to_owned(),
            reason,
        };
        let digits = s.as_bytes();
        if digits.len() != 64 {
            return Err(err("expected 64 hex digits"));
        }
        let nibble = |c: u8| match c {
            b'0'..=b'9' => Ok(c - b'0'),
            b'a'..=b'f' => Ok(c - b'a' + 10),
            _ => Err(err("expected lowercase hex digits 0-9, a-f")),
        };
        let mut out = [0u8; 32];
        for (i, pair) in digits.chunks_exact(2).enumerate() {
            out[i] = (nibble(pair[0])? << 4) | nibble(pair[1])?;
        }
        Ok(ObjectId(out))
    }
}

/// Always the hex string, in JSON and bincode alike, so a task key hashes the
/// same text a person reads in a manifest.
impl Serialize for ObjectId {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_string())
    }
}

impl<'de> Deserialize<'de> for ObjectId {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trip() {
        let id = ObjectId::for_task("k", &1u32, &[], 1);
        let hex = id.to_string();
        assert_eq!(hex.len(), 64);
        assert_eq!(hex.parse::<ObjectId>().unwrap(), id);
        assert_eq!(id.shard(), &hex[..2]);
        let json = serde_json::to_string(&id).unwrap();
        assert_eq!(json, format!("\"{hex}\""));
        assert_eq!(serde_json::from_str::<ObjectId>(&json).unwrap(), id);
    }

    #[test]
    fn rejects_bad_hex() {
        let upper = "A".repeat(64);
        assert!(upper.parse::<ObjectId>().is_err());
        assert!("ab".parse::<ObjectId>().is_err());
        assert!("g".repeat(64).parse::<ObjectId>().is_err());
        assert!("é".repeat(32).parse::<ObjectId>().is_err());
    }
}
