//! What a mapper or policy replica subscribes to: only the envs a sim may
//! route to it (docs/protocol.md, "Replicas"), so that a sim's images stay
//! off the links to hosts whose replicas will not serve them.
//!
//! A sim gives its envs to the mappers and policies on its own host when
//! it has any, else to any live one. An [`EnvFeed`] follows the same rule
//! from the receiving side, with the same liveliness tokens: replica `me`
//! on host `H` subscribes, per env, to the envs of
//! - every sim on `H`;
//! - every sim on a host where no replica of `me`'s service lives;
//! - every env whose latest observation was routed to `me` (until one is
//!   routed elsewhere), so that an env a replica serves is never cut off
//!   mid-episode when the sim's own host gets a replica again.
//!
//! While no sim holds a token (replay, the Python client, tools that
//! publish observations without routing), it subscribes to every env, as
//! a single replica always did. A replica that takes over a remote env
//! the moment its old replica dies may miss the first re-send (its
//! subscription is declared as the sim re-routes); the sim publishes it
//! again after `sim.action_timeout_ms`.

use crate::node::Node;
use crate::replica::{live_replicas, EnvBlock, ReplicaId, Routed};
use crate::session::BusError;
use mast_msgs::{Keys, LiveReplica};
use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::AtomicU64;
use std::sync::Arc;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};

/// One per-env topic a feed subscribes to (observations, maps).
#[derive(Clone, Copy)]
pub struct FeedTopic {
    /// The key of one env's topic, e.g. [`Keys::obs`].
    pub per_env: fn(&Keys, u32) -> String,
    /// The key of every env's, e.g. [`Keys::obs_all`].
    pub all: fn(&Keys) -> String,
    /// Samples that may wait in the topic's queue; beyond, new ones are
    /// dropped with a warning (as [`crate::subscribe`] does).
    pub capacity: usize,
}

impl FeedTopic {
    /// Observations, `{ns}/sim/{env}/obs`.
    pub fn observations(capacity: usize) -> FeedTopic {
        FeedTopic {
            per_env: Keys::obs,
            all: Keys::obs_all,
            capacity,
        }
    }

    /// Maps, `{ns}/mapper/{env}/map`.
    pub fn maps(capacity: usize) -> FeedTopic {
        FeedTopic {
            per_env: Keys::map,
            all: Keys::map_all,
            capacity,
        }
    }
}

/// A change in the live replicas: `(alive, liveliness key)`.
pub type LiveChange = (bool, String);

/// One topic's queue and what feeds it.
struct Queue {
    topic: FeedTopic,
    tx: flume::Sender<Sample>,
    rx: flume::Receiver<Sample>,
    dropped: Arc<AtomicU64>,
    /// Per-env subscribers, or the one on every env.
    per_env: BTreeMap<u32, Subscriber<()>>,
    all: Option<Subscriber<()>>,
}

/// The per-env subscriptions of a mapper or policy replica (see the
/// module doc). Read each topic's samples from [`EnvFeed::receiver`];
/// hand every [`EnvFeed::changes`] item to [`EnvFeed::on_change`], say
/// where each observation was routed with [`EnvFeed::served`], and call
/// [`EnvFeed::apply`] when the loop has a moment.
pub struct EnvFeed {
    session: zenoh::Session,
    keys: Keys,
    service: &'static str,
    host: String,
    me: ReplicaId,
    queues: Vec<Queue>,
    changes_rx: flume::Receiver<LiveChange>,
    _watch: Vec<Subscriber<()>>,
    /// Live sims: replica -> (host, block).
    sims: BTreeMap<String, (String, EnvBlock)>,
    /// Live replicas of this service: replica -> host.
    peers: BTreeMap<String, String>,
    /// Envs whose latest observation was routed here.
    serving: BTreeSet<u32>,
    /// The subscriptions lag the state.
    dirty: bool,
}

impl EnvFeed {
    /// Opens the feed of `node`'s replica of `routed`'s service on
    /// `topics`: the live sims and replicas are read first, so the
    /// subscriptions stand before the replica announces itself.
    pub async fn open(
        node: &Node,
        routed: Routed,
        topics: &[FeedTopic],
    ) -> Result<EnvFeed, BusError> {
        let zerr = |e: zenoh::Error| BusError::Zenoh(e.to_string());
        let service = match routed {
            Routed::Mapper => "mapper",
            Routed::Policy => "policy",
        };
        let session = node.session().clone();
        let keys = node.keys().clone();
        // Watch first, then read what lives: nothing falls between.
        let (changes_tx, changes_rx) = flume::unbounded();
        let mut watch = Vec::new();
        for s in ["sim", service] {
            let tx = changes_tx.clone();
            watch.push(
                // With history: Zenoh then knows every token it is told
                // is gone (without, each such token logs an error).
                session
                    .liveliness()
                    .declare_subscriber(keys.live_all(s))
                    .history(true)
                    .callback(move |sample: Sample| {
                        let alive = sample.kind() == SampleKind::Put;
                        let _ = tx.send((alive, sample.key_expr().to_string()));
                    })
                    .await
                    .map_err(zerr)?,
            );
        }
        let mut feed = EnvFeed {
            session,
            keys,
            service,
            host: node.host().to_string(),
            me: node.replica().clone(),
            queues: topics
                .iter()
                .map(|&topic| {
                    let (tx, rx) = flume::bounded(topic.capacity);
                    Queue {
                        topic,
                        tx,
                        rx,
                        dropped: Arc::new(AtomicU64::new(0)),
                        per_env: BTreeMap::new(),
                        all: None,
                    }
                })
                .collect(),
            changes_rx,
            _watch: watch,
            sims: BTreeMap::new(),
            peers: BTreeMap::new(),
            serving: BTreeSet::new(),
            dirty: true,
        };
        // The watchers' history brings the same tokens, but through the
        // callback, some time later; the query answers now, so the
        // subscriptions stand before `open` returns. Noting a token twice
        // changes nothing.
        for s in ["sim", service] {
            for r in live_replicas(&feed.session, &feed.keys, s).await? {
                feed.note(true, r);
            }
        }
        feed.apply().await?;
        Ok(feed)
    }

    /// Topic `i`'s samples (in the order of `topics` at [`EnvFeed::open`]).
    pub fn receiver(&self, i: usize) -> &flume::Receiver<Sample> {
        &self.queues[i].rx
    }

    /// Changes in the live sims and replicas, for [`EnvFeed::on_change`].
    pub fn changes(&self) -> &flume::Receiver<LiveChange> {
        &self.changes_rx
    }

    /// Follows a change in the live replicas.
    pub async fn on_change(&mut self, change: LiveChange) -> Result<(), BusError> {
        if let Some(r) = self.keys.replica_of(&change.1) {
            self.note(change.0, r);
        }
        self.apply().await
    }

    /// Says whether env `env`'s latest observation was routed here. An env
    /// routed elsewhere that this replica would not otherwise watch is
    /// unsubscribed at the next [`EnvFeed::apply`].
    pub fn served(&mut self, env: u32, here: bool) {
        let changed = if here {
            self.serving.insert(env)
        } else {
            self.serving.remove(&env)
        };
        self.dirty |= changed;
    }

    /// The envs subscribed to one by one (empty while every env is).
    pub fn envs(&self) -> Vec<u32> {
        self.queues
            .first()
            .map(|q| q.per_env.keys().copied().collect())
            .unwrap_or_default()
    }

    /// Whether the feed subscribes to every env (no sim announces).
    pub fn all_envs(&self) -> bool {
        self.queues.first().is_some_and(|q| q.all.is_some())
    }

    /// Follows replica `r` appearing (`alive`) or going.
    fn note(&mut self, alive: bool, r: LiveReplica) {
        if r.service == "sim" {
            let Some((first, count)) = r.block else {
                return;
            };
            if alive {
                self.sims
                    .insert(r.replica, (r.host, EnvBlock { first, count }));
            } else if self
                .sims
                .get(&r.replica)
                .is_some_and(|(_, b)| b.first == first)
            {
                self.sims.remove(&r.replica);
            }
        } else if r.service == self.service {
            if alive {
                self.peers.insert(r.replica, r.host);
            } else {
                self.peers.remove(&r.replica);
            }
        }
        self.dirty = true;
    }

    /// The envs this replica should hear, or `None` for every env.
    fn wanted(&self) -> Option<BTreeSet<u32>> {
        if self.sims.is_empty() {
            return None;
        }
        let hosts_served: BTreeSet<&str> = self
            .peers
            .iter()
            .filter(|(r, _)| **r != self.me.0)
            .map(|(_, h)| h.as_str())
            .collect();
        let mut envs: BTreeSet<u32> = self
            .sims
            .values()
            .filter(|(h, _)| *h == self.host || !hosts_served.contains(h.as_str()))
            .flat_map(|(_, b)| b.first..b.end())
            .collect();
        envs.extend(self.serving.iter().copied());
        Some(envs)
    }

    /// Brings the subscriptions in line with the state.
    pub async fn apply(&mut self) -> Result<(), BusError> {
        if !self.dirty {
            return Ok(());
        }
        let wanted = self.wanted();
        for q in &mut self.queues {
            match &wanted {
                None => {
                    q.per_env.clear();
                    if q.all.is_none() {
                        let key = (q.topic.all)(&self.keys);
                        q.all = Some(declare(&self.session, key, q).await?);
                    }
                }
                Some(envs) => {
                    q.per_env.retain(|e, _| envs.contains(e));
                    for &e in envs {
                        if !q.per_env.contains_key(&e) {
                            let key = (q.topic.per_env)(&self.keys, e);
                            let sub = declare(&self.session, key, q).await?;
                            q.per_env.insert(e, sub);
                        }
                    }
                    // The per-env ones stand before the one on every env goes.
                    q.all = None;
                }
            }
        }
        self.dirty = false;
        Ok(())
    }
}

/// A subscriber on `key` that queues into `q` without ever blocking Zenoh.
async fn declare(
    session: &zenoh::Session,
    key: String,
    q: &Queue,
) -> Result<Subscriber<()>, BusError> {
    let callback = crate::session::enqueue(
        q.tx.clone(),
        q.dropped.clone(),
        key.clone(),
        q.topic.capacity,
    );
    session
        .declare_subscriber(key.clone())
        .callback(callback)
        .await
        .map_err(|e| BusError::Zenoh(format!("subscribe {key}: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::BusConfig;

    async fn node(service: &'static str, ep: &str, ns: &str, host: &str) -> Node {
        Node::open(
            service,
            "r",
            &BusConfig {
                connect: vec![ep.to_string()],
                namespace: ns.into(),
                host: Some(host.into()),
                ..BusConfig::default()
            },
        )
        .await
        .unwrap()
    }

    /// Handles changes until `ok` holds (a liveness guard of 30 s, not a
    /// timing assertion).
    async fn until(feed: &mut EnvFeed, what: &str, ok: impl Fn(&EnvFeed) -> bool) {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        while !ok(feed) {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match tokio::time::timeout(left, feed.changes().recv_async()).await {
                Ok(Ok(c)) => feed.on_change(c).await.unwrap(),
                _ => panic!("{what}: envs {:?}, all {}", feed.envs(), feed.all_envs()),
            }
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_replica_hears_its_hosts_sims_and_those_of_hosts_without_one() {
        const NS: &str = "t/feed";
        let (_router, ep) = crate::test_bus::router().await;
        let keys = Keys::new(NS).unwrap();
        let me = node("policy", &ep, NS, "h1").await;
        let mut feed = EnvFeed::open(&me, Routed::Policy, &[FeedTopic::observations(64)])
            .await
            .unwrap();
        // No sim announces: every env.
        assert!(feed.all_envs() && feed.envs().is_empty());
        // A sim on h1 (envs 0..2) and one on h2 (2..4), where no policy
        // lives: both are heard.
        let other = node("sim", &ep, NS, "h2").await;
        let liveliness = other.session().liveliness();
        let sim_token = |host: &str, first: u32| {
            liveliness.declare_token(keys.live_sim(host, &ReplicaId::random().0, first, 2))
        };
        let _local = sim_token("h1", 0).await.unwrap();
        let _remote = sim_token("h2", 2).await.unwrap();
        until(&mut feed, "both sims' envs", |f| {
            f.envs() == vec![0, 1, 2, 3]
        })
        .await;
        assert!(!feed.all_envs());
        // A policy appears on h2: h2's envs are its own now.
        let h2_policy = other
            .session()
            .liveliness()
            .declare_token(keys.live("policy", "h2", "beef"))
            .await
            .unwrap();
        until(&mut feed, "the local sim's envs", |f| {
            f.envs() == vec![0, 1]
        })
        .await;
        // ... but an env routed here stays until it is routed elsewhere.
        h2_policy.undeclare().await.unwrap();
        until(&mut feed, "h2's envs again", |f| {
            f.envs() == vec![0, 1, 2, 3]
        })
        .await;
        feed.served(3, true);
        let _h2_policy = other
            .session()
            .liveliness()
            .declare_token(keys.live("policy", "h2", "beef"))
            .await
            .unwrap();
        until(&mut feed, "h2's envs but the one served here", |f| {
            f.envs() == vec![0, 1, 3]
        })
        .await;
        feed.served(3, false);
        feed.apply().await.unwrap();
        assert_eq!(feed.envs(), vec![0, 1]);
        // What is subscribed arrives; what is not, does not.
        let put = other.session();
        put.put(keys.obs(2), vec![2u8]).await.unwrap();
        put.put(keys.obs(1), vec![1u8]).await.unwrap();
        let got = tokio::time::timeout(
            std::time::Duration::from_secs(30),
            feed.receiver(0).recv_async(),
        )
        .await
        .expect("env 1's sample arrives")
        .unwrap();
        assert_eq!(got.key_expr().as_str(), keys.obs(1));
        assert!(feed.receiver(0).try_recv().is_err(), "env 2's did not");
        drop(feed);
        me.close().await;
        other.close().await;
    }
}
