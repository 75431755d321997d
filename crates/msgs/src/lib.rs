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
pub mod seed;
pub mod tensor;

pub use keys::{KeyError, Keys, LiveReplica};
pub use messages::*;
pub use tensor::{DType, Tensor, TensorError};

use serde::{de::DeserializeOwned, Serialize};

/// How MCAP files (and any other tool) name the encoding of our payloads:
/// the MCAP registry's well-known message encoding for CBOR.
pub const MESSAGE_ENCODING: &str = "cbor";

/// How the schemas of [`json_schema_of`] are written: JSON Schema
/// (2020-12) of the CBOR data model. CBOR and JSON share it except for byte
/// strings, which the schemas mark with `contentMediaType:
/// application/octet-stream`.
pub const SCHEMA_ENCODING: &str = "jsonschema";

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

/// A message's wire schema as a JSON Schema document, derived from the type
/// itself (so it cannot drift from what is encoded), titled with its schema id.
pub fn json_schema_of<M: Message + schemars::JsonSchema>() -> String {
    let mut schema = schemars::SchemaGenerator::default().into_root_schema_for::<M>();
    schema.insert("title".into(), <M as Message>::schema_id().into());
    serde_json::to_string_pretty(&schema).expect("a JSON Schema serialises")
}

/// Every message type's schema id and JSON Schema, for tools that meet a
/// schema id on the bus (the MCAP recorder writes these as schema records).
pub fn wire_schemas() -> Vec<(String, String)> {
    fn one<M: Message + schemars::JsonSchema>() -> (String, String) {
        (<M as Message>::schema_id(), json_schema_of::<M>())
    }
    vec![
        one::<Observation>(),
        one::<EpisodeEnd>(),
        one::<MapMsg>(),
        one::<ActionMsg>(),
        one::<WeightsMsg>(),
        one::<Status>(),
        one::<SceneInfo>(),
    ]
}

/// The JSON Schema of a byte-string field (`serde_bytes`): CBOR major type 2.
pub(crate) fn byte_string_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
    schemars::json_schema!({
        "type": "string",
        "contentMediaType": "application/octet-stream",
        "description": "a CBOR byte string (major type 2), never an array of numbers"
    })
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

/// Decodes only the fields `T` names from a CBOR map (the others are
/// skipped), without checks: for tools that need, say, a message's header
/// whatever its type.
pub fn decode_fields<T: DeserializeOwned>(bytes: &[u8]) -> Option<T> {
    ciborium::from_reader(bytes).ok()
}

/// Deserialises any CBOR value, for tools that print messages generically.
pub fn decode_value(bytes: &[u8]) -> Result<ciborium::Value, String> {
    ciborium::from_reader(bytes).map_err(|e| e.to_string())
}

/// Re-exported so callers need not depend on serde's traits by name.
pub use serde;

#[doc(hidden)]
pub fn _assert_message<M: Message + DeserializeOwned>() {}

#[cfg(test)]
mod schema_tests {
    use super::*;

    #[test]
    fn every_schema_names_its_fields_and_byte_strings() {
        let all = wire_schemas();
        assert_eq!(all.len(), 7);
        for (id, json) in &all {
            let v: serde_json::Value = serde_json::from_str(json).unwrap();
            assert_eq!(v["title"], id.as_str(), "{id}");
            assert_eq!(v["type"], "object", "{id}");
        }
        let obs: serde_json::Value =
            serde_json::from_str(&json_schema_of::<Observation>()).unwrap();
        let props = obs["properties"].as_object().unwrap();
        for field in ["header", "rgb", "depth", "semantic", "pose", "goal", "done"] {
            assert!(
                props.contains_key(field),
                "Observation schema lacks {field}"
            );
        }
        // Tensor.data is a byte string, not a list of numbers.
        let data = &obs["$defs"]["Tensor"]["properties"]["data"];
        assert_eq!(
            data["contentMediaType"], "application/octet-stream",
            "{data}"
        );
        assert_eq!(data["type"], "string");
    }
}
