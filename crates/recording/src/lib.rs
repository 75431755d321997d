//! Recordings of the bus as MCAP files, and their replay onto the bus.
//!
//! - [`McapSink`] writes bus samples into an MCAP file: one channel per key
//!   expression, one schema record per message type (the JSON Schema that
//!   `mast-msgs` derives from the type), zstd-compressed chunks that are
//!   closed at least every `flush_every`, so a recorder killed with SIGKILL
//!   leaves a file readable up to its last complete chunk.
//! - [`Recording`] reads a file back, tolerating such a truncated tail.
//! - [`record()`] subscribes to key expressions and feeds a sink until shut
//!   down; [`replay()`] publishes a recording back, paced by its timestamps
//!   or in lockstep with the services that answer the sim's observations.
//! - [`check`] holds what a lockstep replay's services answered against
//!   what the recording holds (`mast replay --lockstep --check`).
//!
//! The MCAP layout (what `mcap info` or the Python `mcap` library sees):
//!
//! | MCAP field | value |
//! | --- | --- |
//! | channel topic | the Zenoh key expression, e.g. `mast/sim/0/obs` |
//! | channel message encoding | `cbor` (the MCAP registry's name), or the sample's own encoding for payloads that are not ours |
//! | channel metadata `zenoh.encoding` | the sample's full Zenoh encoding, restored on replay |
//! | schema name / encoding / data | the schema id (`mast.Observation/v1`) / `jsonschema` / its JSON Schema; no schema (id 0) for unknown schema ids |
//! | message log time | when the recorder received it, ns since the Unix epoch |
//! | message publish time | the sample's Zenoh timestamp (set by routers) if it has one, else the log time |
//! | message sequence | the sim step of the message's header (0 for messages without one) |

pub mod check;
pub mod file;
pub mod record;
pub mod replay;

pub use check::{compare, Answers, CheckReport, DEFAULT_TOLERANCE};
pub use file::{Incoming, McapSink, RecordedMessage, Recording, SinkOptions};
pub use record::{record, RecordSummary, RecorderConfig};
pub use replay::{replay, Pace, ReplayOptions, ReplaySummary};

/// Why a recording could not be written, read or replayed.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap { path: String },
    #[error("{path}: {reason}")]
    Mcap { path: String, reason: String },
    #[error("bad topic pattern {pattern:?}: {reason}")]
    Pattern { pattern: String, reason: String },
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Bus(#[from] mast_bus::BusError),
}

/// Checks key-expression patterns (`mast/**`, `mast/sim/*/obs`) and returns
/// them parsed.
pub fn parse_patterns(
    patterns: &[String],
) -> Result<Vec<zenoh::key_expr::OwnedKeyExpr>, RecordingError> {
    patterns
        .iter()
        .map(|p| {
            zenoh::key_expr::OwnedKeyExpr::autocanonize(p.clone()).map_err(|e| {
                RecordingError::Pattern {
                    pattern: p.clone(),
                    reason: e.to_string(),
                }
            })
        })
        .collect()
}

/// Whether `topic` is matched by any of `patterns` (all topics when there
/// are none).
pub fn matches_any(patterns: &[zenoh::key_expr::OwnedKeyExpr], topic: &str) -> bool {
    if patterns.is_empty() {
        return true;
    }
    match zenoh::key_expr::keyexpr::new(topic) {
        Ok(k) => patterns.iter().any(|p| p.includes(k)),
        Err(_) => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns_select_topics() {
        let p = parse_patterns(&["mast/sim/*/obs".into(), "mast/policy/**".into()]).unwrap();
        assert!(matches_any(&p, "mast/sim/3/obs"));
        assert!(matches_any(&p, "mast/policy/0/action"));
        assert!(!matches_any(&p, "mast/mapper/0/map"));
        assert!(!matches_any(&p, "other/sim/0/obs"));
        assert!(matches_any(&[], "anything/at/all"));
        assert!(parse_patterns(&["a/#/b".into()]).is_err());
    }
}
