//! JSON encoding of [`Envelope`]s, with a size limit, schema check and field validation.
//!
//! Decoding never panics: every failure is a [`DecodeError`] naming the field.

use crate::envelope::{Envelope, SCHEMA_VERSION};
use crate::validate::Validate;

/// The largest encoded message accepted, bytes (a thumbnail plus headroom).
pub const MAX_MESSAGE_BYTES: usize = 192 * 1024;

/// Why a payload could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("message is {size} bytes, over the {limit}-byte limit")]
    TooLarge { size: usize, limit: usize },
    #[error("unsupported schema version {found} (this build speaks {expected})")]
    UnsupportedSchema { found: u64, expected: u32 },
    #[error("malformed message at `{field}`: {reason}")]
    Malformed { field: String, reason: String },
    #[error("invalid value at `{field}`: {reason}")]
    Invalid { field: String, reason: String },
}

impl DecodeError {
    /// The field path the error refers to, when there is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            DecodeError::Malformed { field, .. } | DecodeError::Invalid { field, .. } => {
                Some(field)
            }
            _ => None,
        }
    }
}

/// Encodes an envelope as compact JSON.
pub fn encode(envelope: &Envelope) -> Vec<u8> {
    // Serialising these plain data types cannot fail: no maps with non-string keys.
    serde_json::to_vec(envelope).unwrap_or_default()
}

/// Decodes and validates one message.
pub fn decode(bytes: &[u8]) -> Result<Envelope, DecodeError> {
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::TooLarge {
            size: bytes.len(),
            limit: MAX_MESSAGE_BYTES,
        });
    }
    check_schema(bytes)?;
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    let envelope: Envelope = serde_path_to_error::deserialize(de).map_err(|e| {
        let field = e.path().to_string();
        DecodeError::Malformed {
            field,
            reason: e.into_inner().to_string(),
        }
    })?;
    envelope.validate().map_err(|e| DecodeError::Invalid {
        field: e.field,
        reason: e.reason,
    })?;
    Ok(envelope)
}

/// Reads only `schema` first, so a future version gets a clear error, not a field mismatch.
fn check_schema(bytes: &[u8]) -> Result<(), DecodeError> {
    #[derive(serde::Deserialize)]
    struct Header {
        schema: Option<serde_json::Value>,
    }
    let header: Header = serde_json::from_slice(bytes).map_err(|e| DecodeError::Malformed {
        field: ".".into(),
        reason: e.to_string(),
    })?;
    match header.schema {
        None => Err(DecodeError::Malformed {
            field: "schema".into(),
            reason: "missing field `schema`".into(),
        }),
        Some(v) => match v.as_u64() {
            Some(n) if n == u64::from(SCHEMA_VERSION) => Ok(()),
            Some(n) => Err(DecodeError::UnsupportedSchema {
                found: n,
                expected: SCHEMA_VERSION,
            }),
            None => Err(DecodeError::Malformed {
                field: "schema".into(),
                reason: format!("expected an integer, found {v}"),
            }),
        },
    }
}
