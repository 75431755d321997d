//! Opening a Zenoh session from a [`BusConfig`], and publishing protocol
//! messages with their encoding (`application/cbor;<schema id>`).

use crate::config::{BusConfig, Mode, DEFAULT_PEER_LISTEN};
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
    let listen = match (bus.mode, bus.listen.is_empty()) {
        (Mode::Peer, true) => vec![DEFAULT_PEER_LISTEN.to_string()],
        _ => bus.listen.clone(),
    };
    set(&mut cfg, "listen/endpoints", &listen)?;
    set(&mut cfg, "connect/endpoints", &bus.connect)?;
    let timeout_unset = cfg
        .get_json("connect/timeout_ms")
        .map_or(true, |v| v == "null");
    if bus.mode == Mode::Client && timeout_unset {
        // A Zenoh client gives up at once when its router is not there
        // yet; wait for it with back-off instead (for ever by default), as
        // a peer does, so the services may start in any order.
        set(&mut cfg, "connect/timeout_ms", &bus.connect_timeout_ms)?;
    }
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

/// Opens a Zenoh session. As a client or a peer with connect endpoints
/// this waits until one answers (Zenoh retries with back-off), so say so
/// first.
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
/// `recv_async`); beyond `capacity` waiting samples new ones are dropped,
/// with a warning naming the key (the first drop, then every 1000th).
pub type QueuedSubscriber = zenoh::pubsub::Subscriber<flume::Receiver<zenoh::sample::Sample>>;

/// Subscribes to `key` with a queue of `capacity` samples.
///
/// The queue never blocks Zenoh: a full queue drops the new sample. (Zenoh's
/// own `flume` handler blocks the thread that delivers the sample until
/// there is room, which stalls the whole link it came on; in a router's
/// process, a subscriber nobody drains would stall every client of the
/// router, and with them the system.)
pub async fn subscribe(
    session: &zenoh::Session,
    key: &str,
    capacity: usize,
) -> Result<QueuedSubscriber, BusError> {
    let (tx, rx) = flume::bounded(capacity);
    let dropped = std::sync::atomic::AtomicU64::new(0);
    let what = key.to_string();
    let callback = zenoh::handlers::Callback::from(move |sample: zenoh::sample::Sample| {
        if let Err(flume::TrySendError::Full(_)) = tx.try_send(sample) {
            let n = dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if n == 1 || n % 1000 == 0 {
                tracing::warn!(
                    "subscriber {what}: queue of {capacity} full, {n} sample(s) dropped so far"
                );
            }
        }
    });
    session
        .declare_subscriber(key.to_string())
        .with((callback, rx))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn get(cfg: &zenoh::Config, key: &str) -> serde_json::Value {
        serde_json::from_str(&cfg.get_json(key).unwrap()).unwrap()
    }

    #[test]
    fn a_service_is_a_client_of_the_router_that_waits_for_it() {
        let cfg = zenoh_config(&BusConfig::default()).unwrap();
        assert_eq!(get(&cfg, "mode"), serde_json::json!("client"));
        assert_eq!(get(&cfg, "listen/endpoints"), serde_json::json!([]));
        assert_eq!(
            get(&cfg, "connect/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7447"])
        );
        assert_eq!(get(&cfg, "connect/timeout_ms"), serde_json::json!(-1));
    }

    #[test]
    fn a_peer_listens_on_a_free_loopback_port_unless_told() {
        let mut bus = BusConfig {
            mode: Mode::Peer,
            ..BusConfig::default()
        };
        let cfg = zenoh_config(&bus).unwrap();
        assert_eq!(
            get(&cfg, "listen/endpoints"),
            serde_json::json!([DEFAULT_PEER_LISTEN])
        );
        // Zenoh's own default for peers (retry forever) is left alone.
        assert_eq!(get(&cfg, "connect/timeout_ms"), serde_json::Value::Null);
        bus.listen = vec!["tcp/127.0.0.1:7450".into()];
        let cfg = zenoh_config(&bus).unwrap();
        assert_eq!(
            get(&cfg, "listen/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7450"])
        );
    }

    #[test]
    fn a_zenoh_file_keeps_its_own_connect_timeout() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        std::fs::write(&file, "{ connect: { timeout_ms: 2500 } }").unwrap();
        let bus = BusConfig {
            zenoh_config: Some(file),
            ..BusConfig::default()
        };
        let cfg = zenoh_config(&bus).unwrap();
        assert_eq!(get(&cfg, "connect/timeout_ms"), serde_json::json!(2500));
    }
}
