//! The one shape of a bad parameter, shared by every layer: which key, the
//! value given, and what is allowed. Each parameter struct's `validate`
//! names its keys relative to its own table (`particles`, `fire.local_damping`);
//! whoever holds the struct adds the table it sits in ([`ParamError::under`]),
//! and the pipeline file adds its path.

use std::fmt;

/// A parameter outside what is allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamError {
    /// Dotted key, relative to the table of the struct that checked it.
    pub key: String,
    /// The value as given.
    pub value: String,
    /// What is allowed, in words ("must lie in (0, 1]").
    pub allowed: String,
}

impl ParamError {
    pub fn new(key: &str, value: impl fmt::Display, allowed: impl Into<String>) -> Self {
        Self {
            key: key.to_string(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }

    /// The same error, its key under `table` (`particles` under `prepare`
    /// is `prepare.particles`).
    pub fn under(mut self, table: &str) -> Self {
        self.key = format!("{table}.{}", self.key);
        self
    }
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "key `{}` = {}: {}", self.key, self.value, self.allowed)
    }
}

impl std::error::Error for ParamError {}

/// `Ok` when `ok`, else the error for `key` = `value`.
pub fn require(
    ok: bool,
    key: &str,
    value: impl fmt::Display,
    allowed: impl Into<String>,
) -> Result<(), ParamError> {
    if ok {
        Ok(())
    } else {
        Err(ParamError::new(key, value, allowed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_key_takes_the_tables_it_sits_in() {
        let e = ParamError::new("local_damping", 1.5, "must lie in (0, 1)")
            .under("fire")
            .under("prepare");
        assert_eq!(e.key, "prepare.fire.local_damping");
        assert_eq!(
            e.to_string(),
            "key `prepare.fire.local_damping` = 1.5: must lie in (0, 1)"
        );
        assert!(require(true, "x", 1, "any").is_ok());
        assert_eq!(require(false, "x", 1, "any").unwrap_err().value, "1");
    }
}
