//! Opening a Zenoh session from a [`BusConfig`], and publishing protocol
//! messages with their encoding (`application/cbor;<schema id>`).

use crate::config::BusConfig;
use mast_msgs::{encode, Message};
use zenoh::bytes::Encoding;

/// A session that could not be opened or a message that could not be sent.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh config: {0}")]
    Config(String),
    #[error("cannot open the zenoh session ({mode} mode, connect {connect:?}, listen {listen:?}): {reason}")]
    Open {
        mode: &'static str,
        connect: Vec<String>,
        listen: Vec<String>,
        reason: String,
    },
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// The Zenoh config a [`BusConfig`] describes.
pub fn zenoh_config(bus: &BusConfig) -> Result<zenoh::Config, BusError> {
    let mut cfg = match &bus.zenoh_config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| BusError::Config(format!("{}: {e}", path.display())))?,
        None => zenoh::Config::default(),
    };
    set(&mut cfg, "mode", &bus.mode.as_str())?;
    set(&mut cfg, "listen/endpoints", &bus.listen)?;
    set(&mut cfg, "connect/endpoints", &bus.connect)?;
    set(
        &mut cfg,
        "scouting/multicast/enabled",
        &bus.multicast_scouting,
    )?;
    Ok(cfg)
}

/// Sets one Zenoh config key to `value` (written as JSON).
fn set<T: serde::Serialize>(cfg: &mut zenoh::Config, key: &str, value: &T) -> Result<(), BusError> {
    let value = serde_json::to_string(value).expect("plain values serialise");
    cfg.insert_json5(key, &value)
        .map_err(|e| BusError::Config(format!("{key} = {value}: {e}")))
}

/// Opens a Zenoh session. In peer mode with connect endpoints this waits
/// until they answer (Zenoh retries with back-off), so say so first.
pub async fn open_session(bus: &BusConfig) -> Result<zenoh::Session, BusError> {
    let cfg = zenoh_config(bus)?;
    if !bus.connect.is_empty() {
        tracing::info!(
            "joining zenoh as {} (connect {:?}, listen {:?})",
            bus.mode.as_str(),
            bus.connect,
            bus.listen
        );
    }
    zenoh::open(cfg).await.map_err(|e| BusError::Open {
        mode: bus.mode.as_str(),
        connect: bus.connect.clone(),
        listen: bus.listen.clone(),
        reason: e.to_string(),
    })
}

/// A subscriber whose samples wait in a bounded queue (read with
/// `recv_async`); beyond `capacity` waiting samples Zenoh drops new ones.
pub type QueuedSubscriber = zenoh::pubsub::Subscriber<flume::Receiver<zenoh::sample::Sample>>;

/// Subscribes to `key` with a queue of `capacity` samples.
pub async fn subscribe(
    session: &zenoh::Session,
    key: &str,
    capacity: usize,
) -> Result<QueuedSubscriber, BusError> {
    session
        .declare_subscriber(key.to_string())
        .with(flume::bounded(capacity))
        .await
        .map_err(|e| BusError::Zenoh(format!("subscribe {key}: {e}")))
}

/// The Zenoh encoding of message type `M`: CBOR with its schema id.
pub fn encoding_of<M: Message>() -> Encoding {
    Encoding::APPLICATION_CBOR.with_schema(M::schema_id())
}

/// Encodes and publishes `msg` on `key`.
pub async fn publish<M: Message>(
    session: &zenoh::Session,
    key: &str,
    msg: &M,
) -> Result<(), BusError> {
    session
        .put(key, encode(msg))
        .encoding(encoding_of::<M>())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| BusError::Zenoh(e.to_string()))
}
