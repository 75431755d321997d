//! One service's place on the bus: the handle every service opens once and
//! passes by reference, as a dora node holds its `DoraNode` or a Rerun
//! program its `RecordingStream`. A [`Node`] holds
//! - the Zenoh session and the run's key expressions ([`Keys`]);
//! - typed publishing: each message with its encoding
//!   (`application/cbor;<schema id>`) and `CongestionControl::Block`
//!   ([`Node::put`], [`Node::publisher`]);
//! - the service's counters and its reject counts ([`Rejects`]), which
//!   its status heartbeat carries;
//! - the heartbeat itself: its period ([`Node::heartbeat`]), a [`Status`]
//!   filled with the counters ([`Node::status`]) and its key
//!   ([`Node::send_status`]);
//! - its replica identity: a random [`ReplicaId`], the host it runs on,
//!   the settings it must agree on with the running system
//!   ([`Node::agree`], [`crate::agreement`]) and the liveliness token that
//!   tells other services it lives ([`Node::announce`], [`crate::replica`]);
//! - a clean close ([`Node::close`]).
//!
//! It is one place to learn, not a framework: the loop over a service's
//! subscribers and the heartbeat tick is [`crate::events::run`], which the
//! service hands its subscribers' queues to.
//! Rerun telemetry stays outside it, so that the crates that sit on the
//! bus without logging to Rerun (the recorder's, the fuzz targets) do not
//! build Rerun; a service that logs adds the telemetry's own counter to
//! its status (`Telemetry::count_into`).

use crate::agreement::{agree, settings_of, Agreement};
use crate::config::BusConfig;
use crate::rejects::Rejects;
use crate::replica::{host_name, ReplicaId};
use crate::session::{close, encoding_of, open_session, subscribe, BusError, QueuedSubscriber};
use mast_msgs::{encode, Keys, Message, ServiceState, Status};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The shortest heartbeat period a configuration may ask for.
const MIN_HEARTBEAT: Duration = Duration::from_millis(50);

/// A service's session, keys, counters and heartbeat (see the module doc).
pub struct Node {
    service: &'static str,
    run_id: String,
    keys: Keys,
    session: zenoh::Session,
    rejects: Arc<Rejects>,
    counters: BTreeMap<String, u64>,
    started: Instant,
    heartbeat: Duration,
    replica: ReplicaId,
    host: String,
    /// The liveliness token this replica holds, once announced.
    token: Option<zenoh::liveliness::LivelinessToken>,
    /// Its settings queryable, once agreed.
    agreement: Option<Agreement>,
}

impl Node {
    /// Opens `service`'s session on the bus `bus` describes, for run
    /// `run_id`, with a heartbeat once a second. A namespace that is not a
    /// valid key expression is a [`BusError::Service`] that names
    /// `bus.namespace`.
    pub async fn open(
        service: &'static str,
        run_id: &str,
        bus: &BusConfig,
    ) -> Result<Node, BusError> {
        let keys = Keys::new(&bus.namespace)
            .map_err(|e| BusError::Service(format!("bus.namespace: {e}")))?;
        let session = open_session(bus).await?;
        Ok(Node {
            service,
            run_id: run_id.to_string(),
            keys,
            session,
            rejects: Arc::new(Rejects::new()),
            counters: BTreeMap::new(),
            started: Instant::now(),
            heartbeat: Duration::from_secs(1),
            replica: ReplicaId::random(),
            host: host_name(bus.host.as_deref()),
            token: None,
            agreement: None,
        })
    }

    /// Sets the heartbeat period (a service's `status_period_ms`); periods
    /// under 50 ms are raised to 50 ms.
    pub fn with_heartbeat(mut self, period: Duration) -> Node {
        self.heartbeat = period.max(MIN_HEARTBEAT);
        self
    }

    /// The service's name, as its status says it (`"sim"`, `"policy"`, …).
    pub fn service(&self) -> &'static str {
        self.service
    }

    /// The run this service serves (stamped on its status).
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// This replica's random id (docs/protocol.md, "Replicas").
    pub fn replica(&self) -> &ReplicaId {
        &self.replica
    }

    /// The host this replica says it runs on (`bus.host`).
    pub fn host(&self) -> &str {
        &self.host
    }

    /// Checks that the settings this replica depends on (`values`, by the
    /// names of [`mast_msgs::Settings`], plus `run_id`) agree with every
    /// running replica's, and from then on answers newcomers with them
    /// ([`crate::agreement`]). Call it before claiming env ids or
    /// announcing: a replica that disagrees gets [`BusError::Disagrees`]
    /// and has taken nothing from the others.
    pub async fn agree(&mut self, mut values: BTreeMap<String, String>) -> Result<(), BusError> {
        values.insert(mast_msgs::Settings::RUN_ID.into(), self.run_id.clone());
        let own = settings_of(self.service, &self.host, &self.replica.0, values);
        self.agreement = Some(agree(&self.session, &self.keys, own).await?);
        Ok(())
    }

    /// Declares this replica's liveliness token,
    /// `{ns}/live/{service}/{host}/{replica}`: sims then route envs to it.
    /// It lives until [`Node::close`] (or the process dies).
    pub async fn announce(&mut self) -> Result<(), BusError> {
        let key = self.keys.live(self.service, &self.host, &self.replica.0);
        let token = self
            .session
            .liveliness()
            .declare_token(key)
            .await
            .map_err(|e| BusError::Zenoh(e.to_string()))?;
        self.hold_token(token);
        Ok(())
    }

    /// Keeps `token` (a sim's claim, [`crate::replica::claim_envs`]) until
    /// [`Node::close`].
    pub fn hold_token(&mut self, token: zenoh::liveliness::LivelinessToken) {
        self.token = Some(token);
    }

    /// The key expressions of this bus's namespace.
    pub fn keys(&self) -> &Keys {
        &self.keys
    }

    /// The Zenoh session, for what the node does not wrap (queryables,
    /// subscribers with a callback, queries).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The reject counters, shared with callbacks that run on Zenoh's
    /// threads. Their counts go into the status as `dropped/{kind}`.
    pub fn rejects(&self) -> &Arc<Rejects> {
        &self.rejects
    }

    /// Counts one rejected message of `kind` (see [`Rejects::reject`]).
    pub fn reject(&self, kind: &str, detail: &dyn std::fmt::Display) {
        self.rejects.reject(kind, detail);
    }

    /// Adds `n` to the counter `name` (created at 0).
    pub fn count(&mut self, name: &str, n: u64) {
        match self.counters.get_mut(name) {
            Some(c) => *c += n,
            None => {
                self.counters.insert(name.to_string(), n);
            }
        }
    }

    /// The counter `name` (0 when never counted).
    pub fn counter(&self, name: &str) -> u64 {
        self.counters.get(name).copied().unwrap_or(0)
    }

    /// Every counter counted with [`Node::count`].
    pub fn counters(&self) -> &BTreeMap<String, u64> {
        &self.counters
    }

    /// `n` per second of the node's life so far (a rate for the status
    /// detail).
    pub fn per_second(&self, n: u64) -> f64 {
        n as f64 / self.started.elapsed().as_secs_f64().max(1e-9)
    }

    /// A new timer of the heartbeat's period; its first tick is at once.
    pub fn heartbeat(&self) -> tokio::time::Interval {
        tokio::time::interval(self.heartbeat)
    }

    /// Subscribes to `key` with a queue of `capacity` samples that never
    /// blocks Zenoh ([`crate::subscribe`]).
    pub async fn subscribe(
        &self,
        key: &str,
        capacity: usize,
    ) -> Result<QueuedSubscriber, BusError> {
        subscribe(&self.session, key, capacity).await
    }

    /// A publisher of `M` on `key`, with `M`'s encoding and blocking
    /// congestion control (a sample is never dropped on a full link).
    pub async fn publisher<M: Message>(
        &self,
        key: String,
    ) -> Result<zenoh::pubsub::Publisher<'static>, BusError> {
        self.session
            .declare_publisher(key)
            .encoding(encoding_of::<M>())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .map_err(|e| BusError::Zenoh(e.to_string()))
    }

    /// Publishes `msg` on `key` (encoded here).
    pub async fn put<M: Message>(&self, key: &str, msg: &M) -> Result<(), BusError> {
        self.put_encoded::<M>(key, encode(msg)).await
    }

    /// Publishes on `key` a message of type `M` that is already encoded
    /// (a service re-sending the bytes it published before).
    pub async fn put_encoded<M: Message>(&self, key: &str, bytes: Vec<u8>) -> Result<(), BusError> {
        self.session
            .put(key, bytes)
            .encoding(encoding_of::<M>())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .map_err(|e| BusError::Zenoh(e.to_string()))
    }

    /// A status of this service in `state`, saying `detail`, whose
    /// counters are the node's counters and, as `dropped/{kind}`, its
    /// reject counts. The caller adds what only it knows (more counters,
    /// `serving`) and sends it with [`Node::send_status`].
    pub fn status(&self, state: ServiceState, detail: String) -> Status {
        let mut status = Status::new(self.service, &self.run_id, state, detail);
        status.host = self.host.clone();
        status.replica = self.replica.0.clone();
        status.counters = self.counters.clone();
        for (kind, n) in self.rejects.snapshot() {
            status.counters.insert(format!("dropped/{kind}"), n);
        }
        status
    }

    /// Publishes `status` on this service's status key.
    pub async fn send_status(&self, status: &Status) -> Result<(), BusError> {
        self.put(&self.keys.status(self.service), status).await
    }

    /// Closes the session cleanly ([`crate::close`]). Drop the node's
    /// subscribers and queryables first.
    pub async fn close(self) {
        // Gone from every view at once, rather than when the session ends.
        if let Some(token) = self.token {
            let _ = token.undeclare().await;
        }
        drop(self.agreement);
        close(self.session).await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Mode;

    /// A peer that listens on nothing and connects to nothing: a bus of
    /// its own, enough for what a node does without a peer.
    fn lonely_bus(namespace: &str) -> BusConfig {
        BusConfig {
            mode: Mode::Peer,
            connect: vec![],
            listen: vec![],
            multicast_scouting: false,
            namespace: namespace.into(),
            ..BusConfig::default()
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_status_carries_the_counters_and_the_rejects_as_dropped() {
        let mut node = Node::open("mapper", "run-7", &lonely_bus("t/node"))
            .await
            .unwrap();
        node.count("maps", 2);
        node.count("maps", 3);
        node.count("repeats", 1);
        node.reject("obs/malformed", &"x");
        node.rejects().reject("obs/malformed", &"y");
        assert_eq!(node.counter("maps"), 5);
        assert_eq!(node.counter("never"), 0);
        let s = node.status(ServiceState::Running, "5 maps".into());
        assert_eq!(s.service, "mapper");
        assert_eq!(s.run_id, "run-7");
        assert_eq!(
            (s.host.as_str(), s.replica.as_str()),
            (node.host(), node.replica().0.as_str())
        );
        assert_eq!(s.state, ServiceState::Running);
        assert_eq!(s.detail, "5 maps");
        assert_eq!(
            s.counters,
            BTreeMap::from([
                ("dropped/obs/malformed".to_string(), 2),
                ("maps".to_string(), 5),
                ("repeats".to_string(), 1),
            ])
        );
        assert_eq!(node.keys().status(node.service()), "t/node/mapper/status");
        node.close().await;
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_bad_namespace_is_named_in_the_error() {
        let err = Node::open("sim", "r", &lonely_bus("a/*/b"))
            .await
            .err()
            .expect("a wildcard namespace is refused");
        assert!(
            matches!(&err, BusError::Service(m) if m.starts_with("bus.namespace:")),
            "{err}"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn what_a_node_puts_arrives_typed_and_decodes() {
        let node = Node::open("policy", "r", &lonely_bus("t/node-put"))
            .await
            .unwrap()
            .with_heartbeat(Duration::from_millis(1));
        let key = node.keys().status("policy");
        let sub = node.subscribe(&key, 4).await.unwrap();
        let status = node.status(ServiceState::Waiting, "no model yet".into());
        node.send_status(&status).await.unwrap();
        let got = tokio::time::timeout(Duration::from_secs(10), sub.recv_async())
            .await
            .expect("the status arrives on the node's own session")
            .unwrap();
        assert_eq!(
            got.encoding().to_string(),
            encoding_of::<Status>().to_string()
        );
        let back: Status = mast_msgs::decode(&got.payload().to_bytes()).unwrap();
        assert_eq!(back, status);
        // The period is raised to the floor.
        let mut beat = node.heartbeat();
        assert_eq!(beat.period(), MIN_HEARTBEAT);
        beat.tick().await;
        drop(sub);
        node.close().await;
    }
}
