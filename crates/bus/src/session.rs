//! Opening a Zenoh session from a [`BusConfig`], and publishing protocol
//! messages with their encoding (`application/cbor;<schema id>`).

use crate::config::{BusConfig, Mode, TlsFiles, DEFAULT_PEER_LISTEN};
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
    /// A service could not start or go on for a reason of its own (a
    /// setting, a file, its model, a thread), said in full.
    #[error("{0}")]
    Service(String),
    /// A replica's settings disagree with a running replica's
    /// ([`crate::agreement`]): it refuses to join.
    #[error("{service} replica {replica} on host {host} has {setting} = {theirs}, this one {setting} = {ours}: refusing to join a system whose settings disagree (docs/protocol.md, \"Agreement\")")]
    Disagrees {
        setting: String,
        ours: String,
        theirs: String,
        service: String,
        replica: String,
        host: String,
    },
}

/// The Zenoh config a [`BusConfig`] describes.
pub fn zenoh_config(bus: &BusConfig) -> Result<zenoh::Config, BusError> {
    let mut cfg = match &bus.zenoh_config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| BusError::Config(format!("{}: {e}", path.display())))?,
        None => zenoh::Config::default(),
    };
    set(&mut cfg, "mode", &bus.mode.as_str())?;
    let tls = bus.tls.files().map_err(BusError::Config)?;
    let listen = match (bus.mode, bus.listen.is_empty()) {
        (Mode::Peer, true) if tls.is_some() => {
            vec![DEFAULT_PEER_LISTEN.replacen("tcp/", "quic/", 1)]
        }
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
    if bus.reconnect_max_ms == 0 {
        return Err(BusError::Config(
            "bus.reconnect_max_ms = 0: expected at least 1 (ms)".into(),
        ));
    }
    // Zenoh starts at 1 s and doubles up to the maximum; a maximum below
    // the start would be refused.
    set(
        &mut cfg,
        "connect/retry",
        &serde_json::json!({
            "period_init_ms": bus.reconnect_max_ms.min(1000),
            "period_max_ms": bus.reconnect_max_ms,
            "period_increase_factor": 2.0,
        }),
    )?;
    if bus.mode == Mode::Router {
        bound_blocked_links(&mut cfg)?;
    }
    set(
        &mut cfg,
        "scouting/multicast/enabled",
        &bus.multicast_scouting,
    )?;
    if let Some(tls) = tls {
        apply_tls(&mut cfg, tls, bus.connect.iter().chain(&listen))?;
    }
    Ok(cfg)
}

/// How long a router waits for room on one link for a message sent with
/// blocking congestion control (every protocol message is) before it
/// closes that link: 1 s, where Zenoh's default is 5 s.
///
/// A router forwards a sample to its subscribers' links one after the
/// other, on the task that received it. When one link is dead but not yet
/// known to be (a cut cable: its lease of 10 s has not run out), its queue
/// fills and the push waits, so the sample reaches nobody after it, and
/// nothing more from the same sender is routed meanwhile: in a 10 s
/// partition of one worker host the other hosts got no model for 8.5 s
/// (docs/scaling.md, "Network faults"). The bound is the longest such
/// stall; the closed link is linked again when the host comes back
/// (`bus.reconnect_max_ms`).
pub const ROUTER_BLOCK_CLOSE: std::time::Duration = std::time::Duration::from_secs(1);

/// Zenoh's key for [`ROUTER_BLOCK_CLOSE`], and its default there (µs).
const BLOCK_CLOSE_KEY: &str = "transport/link/tx/queue/congestion_control/block/wait_before_close";
const ZENOH_BLOCK_CLOSE_US: u64 = 5_000_000;

/// Sets [`ROUTER_BLOCK_CLOSE`] in a router's config, unless a
/// `zenoh_config` file chose a value of its own (one other than Zenoh's
/// default).
fn bound_blocked_links(cfg: &mut zenoh::Config) -> Result<(), BusError> {
    let current = cfg
        .get_json(BLOCK_CLOSE_KEY)
        .ok()
        .and_then(|v| v.parse::<u64>().ok());
    if current.is_none_or(|us| us == ZENOH_BLOCK_CLOSE_US) {
        set(
            cfg,
            BLOCK_CLOSE_KEY,
            &(ROUTER_BLOCK_CLOSE.as_micros() as u64),
        )?;
    }
    Ok(())
}

/// Mutual TLS on every link, over QUIC: only `quic/` endpoints, this service's
/// certificate shown on connect and on listen, peers' certificates checked
/// against the CA (a listener refuses a client without one), and links
/// closed when a certificate expires.
fn apply_tls<'a>(
    cfg: &mut zenoh::Config,
    tls: TlsFiles<'_>,
    endpoints: impl Iterator<Item = &'a String>,
) -> Result<(), BusError> {
    for (key, path) in [
        ("bus.tls.ca", tls.ca),
        ("bus.tls.certificate", tls.certificate),
        ("bus.tls.private_key", tls.private_key),
    ] {
        if !path.is_file() {
            return Err(BusError::Config(format!(
                "{key} = {}: no such file (make the bus's certificates with `mast certs --out DIR`)",
                path.display()
            )));
        }
    }
    for e in endpoints {
        if !e.starts_with("quic/") {
            return Err(BusError::Config(format!(
                "endpoint {e:?}: with [bus.tls] set, the bus speaks mutual TLS over QUIC only; \
                 use quic/HOST:PORT (e.g. quic/127.0.0.1:7447)"
            )));
        }
    }
    let path = |p: &std::path::Path| p.display().to_string();
    set(cfg, "transport/link/protocols", &["quic"])?;
    set(cfg, "transport/link/tls/root_ca_certificate", &path(tls.ca))?;
    for side in ["connect", "listen"] {
        set(
            cfg,
            &format!("transport/link/tls/{side}_certificate"),
            &path(tls.certificate),
        )?;
        set(
            cfg,
            &format!("transport/link/tls/{side}_private_key"),
            &path(tls.private_key),
        )?;
    }
    set(cfg, "transport/link/tls/enable_mtls", &true)?;
    set(cfg, "transport/link/tls/verify_name_on_connect", &true)?;
    set(cfg, "transport/link/tls/close_link_on_expiration", &true)?;
    Ok(())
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
    let callback =
        zenoh::handlers::Callback::from(enqueue(tx, Default::default(), key.to_string(), capacity));
    session
        .declare_subscriber(key.to_string())
        .with((callback, rx))
        .await
        .map_err(|e| BusError::Zenoh(format!("subscribe {key}: {e}")))
}

/// A subscriber callback that queues each sample into `tx` without ever
/// blocking Zenoh's thread: a sample that finds the queue (of `capacity`)
/// full is dropped, counted in `dropped`, and warned about on the first drop
/// and every 1000th (`what` names the subscription in the warning).
pub(crate) fn enqueue(
    tx: flume::Sender<zenoh::sample::Sample>,
    dropped: std::sync::Arc<std::sync::atomic::AtomicU64>,
    what: String,
    capacity: usize,
) -> impl Fn(zenoh::sample::Sample) + Send + Sync + 'static {
    move |sample| {
        if let Err(flume::TrySendError::Full(_)) = tx.try_send(sample) {
            let n = dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if n == 1 || n % 1000 == 0 {
                tracing::warn!(
                    "subscriber {what}: queue of {capacity} full, {n} sample(s) dropped so far"
                );
            }
        }
    }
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

/// How long [`close`] waits between a service's last undeclaration and
/// closing its session: time for the router to act on the undeclarations
/// and for samples already on the link to arrive (loopback or LAN: well
/// under a millisecond; this leaves room for a loaded machine).
pub const CLOSE_GRACE: std::time::Duration = std::time::Duration::from_millis(150);

/// Closes a service's session cleanly. Call it after dropping (so
/// undeclaring) the service's subscribers and queryables.
///
/// Zenoh's `Session::close` forgets the key expressions the router mapped
/// for this session before it closes the link, so a sample that arrives in
/// between is logged as `ERROR Received Data for unknown key_expr`: at every
/// shutdown, with peers still publishing, users saw that line. With no
/// subscription left, the router stops routing to this session; after
/// [`CLOSE_GRACE`] nothing is in flight, and the close is quiet.
pub async fn close(session: zenoh::Session) {
    tokio::time::sleep(CLOSE_GRACE).await;
    let _ = session.close().await;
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
        // A lost link is tried again at least every second.
        assert_eq!(
            get(&cfg, "connect/retry")["period_max_ms"],
            serde_json::json!(1000)
        );
        let slow = BusConfig {
            reconnect_max_ms: 250,
            ..BusConfig::default()
        };
        let cfg = zenoh_config(&slow).unwrap();
        let retry = get(&cfg, "connect/retry");
        assert_eq!(retry["period_init_ms"], serde_json::json!(250));
        assert_eq!(retry["period_max_ms"], serde_json::json!(250));
        let none = BusConfig {
            reconnect_max_ms: 0,
            ..BusConfig::default()
        };
        assert!(zenoh_config(&none)
            .unwrap_err()
            .to_string()
            .contains("bus.reconnect_max_ms = 0"));
    }

    #[test]
    fn a_router_closes_a_link_blocked_for_a_second_unless_its_file_says_otherwise() {
        let router = BusConfig {
            mode: Mode::Router,
            listen: vec!["tcp/127.0.0.1:7447".into()],
            ..BusConfig::default()
        };
        let cfg = zenoh_config(&router).unwrap();
        assert_eq!(get(&cfg, BLOCK_CLOSE_KEY), serde_json::json!(1_000_000));
        // A service's own link, to its router, keeps Zenoh's default: a
        // blocked push there is back-pressure, not a dead host.
        let cfg = zenoh_config(&BusConfig::default()).unwrap();
        assert_eq!(
            get(&cfg, BLOCK_CLOSE_KEY),
            serde_json::json!(ZENOH_BLOCK_CLOSE_US)
        );
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        std::fs::write(
            &file,
            "{ transport: { link: { tx: { queue: { congestion_control: { block: { wait_before_close: 3000000 } } } } } } }",
        )
        .unwrap();
        let cfg = zenoh_config(&BusConfig {
            zenoh_config: Some(file),
            ..router
        })
        .unwrap();
        assert_eq!(get(&cfg, BLOCK_CLOSE_KEY), serde_json::json!(3_000_000));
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

    #[test]
    fn tls_settings_become_mutual_tls_on_tls_endpoints_only() {
        let dir = tempfile::tempdir().unwrap();
        for f in ["ca.pem", "sim.pem", "sim-key.pem"] {
            std::fs::write(dir.path().join(f), "-").unwrap();
        }
        let mut bus = BusConfig {
            connect: vec!["quic/router:7447".into()],
            tls: crate::TlsConfig::from_dir(dir.path(), "sim"),
            ..BusConfig::default()
        };
        let cfg = zenoh_config(&bus).unwrap();
        let tls = get(&cfg, "transport/link/tls");
        let path = |f: &str| serde_json::json!(dir.path().join(f).display().to_string());
        assert_eq!(tls["root_ca_certificate"], path("ca.pem"));
        assert_eq!(tls["connect_certificate"], path("sim.pem"));
        assert_eq!(tls["connect_private_key"], path("sim-key.pem"));
        assert_eq!(tls["enable_mtls"], serde_json::json!(true));
        assert_eq!(
            get(&cfg, "transport/link/protocols"),
            serde_json::json!(["quic"])
        );

        // A peer's default listen endpoint is TLS too.
        bus.mode = Mode::Peer;
        let cfg = zenoh_config(&bus).unwrap();
        assert_eq!(
            get(&cfg, "listen/endpoints"),
            serde_json::json!(["quic/127.0.0.1:0"])
        );

        // Plain endpoints, missing files and half the settings are refused.
        bus.connect = vec!["tcp/router:7447".into()];
        let err = zenoh_config(&bus).unwrap_err().to_string();
        assert!(
            err.contains("tcp/router:7447") && err.contains("quic/"),
            "{err}"
        );
        bus.connect = vec!["quic/router:7447".into()];
        std::fs::remove_file(dir.path().join("sim-key.pem")).unwrap();
        let err = zenoh_config(&bus).unwrap_err().to_string();
        assert!(
            err.contains("bus.tls.private_key") && err.contains("sim-key.pem"),
            "{err}"
        );
        bus.tls.ca = None;
        let err = zenoh_config(&bus).unwrap_err().to_string();
        assert!(
            err.contains("bus.tls.ca") && err.contains("not set"),
            "{err}"
        );
    }
}
