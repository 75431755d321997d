//! The wire contract of the system: every message type, its version, its
//! encoding, and every Zenoh key expression.
//!
//! Messages are serde types encoded as **CBOR** (RFC 8949) maps with named
//! fields, so any language reads them with a standard CBOR library (Python:
//! `cbor2`). Images and other arrays travel as [`Tensor`]s: shape, dtype and a
//! raw little-endian byte string, never as lists of numbers. The Zenoh sample's
//! encoding is `application/cbor` with the schema id of the message
//! ([`Message::schema_id`]), e.g. `mast.Observation/v1`.
//!
//! `docs/protocol.md` documents each topic; keep it in step with this crate.

pub mod keys;
pub mod messages;
pub mod mpcat40;
pub mod tensor;

pub use keys::{KeyError, Keys};
pub use messages::*;
pub use tensor::{DType, Tensor, TensorError};

use serde::{de::DeserializeOwned, Serialize};

/// Version of the wire schema. Bumped on any incompatible change; a receiver
/// rejects messages of another version (they are counted, not applied).
pub const PROTOCOL_VERSION: u16 = 1;

/// A message type of the protocol.
pub trait Message: Serialize + DeserializeOwned {
    /// Schema name, e.g. `mast.Observation`.
    const NAME: &'static str;

    /// The protocol version the message claims.
    fn version(&self) -> u16;

    /// Checks the values (shapes, ranges, finiteness) after decoding.
    fn validate(&self) -> Result<(), InvalidMessage> {
        Ok(())
    }

    /// `NAME/vVERSION`: the Zenoh encoding schema and the MCAP schema name.
    fn schema_id() -> String {
        format!("{}/v{}", Self::NAME, PROTOCOL_VERSION)
    }
}

/// Why a received payload was not accepted. The variants are the "kinds"
/// services count and log once each.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// Not CBOR, or CBOR of another shape than the expected message.
    #[error("malformed {schema} payload: {reason}")]
    Malformed {
        schema: &'static str,
        reason: String,
    },
    /// Well-formed, but of another protocol version.
    #[error("{schema} has protocol version {found}, this build speaks {expected}")]
    Version {
        schema: &'static str,
        found: u16,
        expected: u16,
    },
    /// Well-formed and of our version, but with values out of range.
    #[error("invalid {schema}: {0}", schema = .1)]
    Invalid(InvalidMessage, &'static str),
}

impl DecodeError {
    /// A short stable name of the error kind, for counters.
    pub fn kind(&self) -> &'static str {
        match self {
            DecodeError::Malformed { .. } => "malformed",
            DecodeError::Version { .. } => "version",
            DecodeError::Invalid(..) => "invalid",
        }
    }
}

/// A value check that failed, with the offending field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: {reason}")]
pub struct InvalidMessage {
    pub field: &'static str,
    pub reason: String,
}

impl InvalidMessage {
    pub fn new(field: &'static str, reason: impl Into<String>) -> Self {
        InvalidMessage {
            field,
            reason: reason.into(),
        }
    }
}

/// Encodes a message as CBOR.
pub fn encode<M: Message>(msg: &M) -> Vec<u8> {
    let mut out = Vec::with_capacity(256);
    // Writing to a Vec cannot fail and our types have no non-string map keys.
    ciborium::into_writer(msg, &mut out).expect("CBOR encoding into a Vec cannot fail");
    out
}

/// Decodes and checks a message: CBOR shape, protocol version, then values.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let msg: M = ciborium::from_reader(bytes).map_err(|e| DecodeError::Malformed {
        schema: M::NAME,
        reason: e.to_string(),
    })?;
    if msg.version() != PROTOCOL_VERSION {
        return Err(DecodeError::Version {
            schema: M::NAME,
            found: msg.version(),
            expected: PROTOCOL_VERSION,
        });
    }
    msg.validate()
        .map_err(|e| DecodeError::Invalid(e, M::NAME))?;
    Ok(msg)
}

/// Deserialises any CBOR value, for tools that print messages generically.
pub fn decode_value(bytes: &[u8]) -> Result<ciborium::Value, String> {
    ciborium::from_reader(bytes).map_err(|e| e.to_string())
}

/// Re-exported so callers need not depend on serde's traits by name.
pub use serde;

#[doc(hidden)]
pub fn _assert_message<M: Message + DeserializeOwned>() {}
