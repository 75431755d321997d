//! `mast-sim` on the bus: publishes every env's observation, waits for that
//! env's action for the same step, steps, and publishes the next one.
//!
//! The sim owns time. It never invents an action: an env whose action is
//! late is only warned about, and its last observation is published again
//! (byte-identical, so receivers that de-duplicate on the header see it
//! once) — which also covers services that subscribe after the first
//! publication. Actions for another run, env, episode or step are dropped
//! and counted, as are malformed ones; nothing a peer sends stops the loop.

use crate::routes::Pool;
use crate::simulator::{SimConfig, SimError, Simulator};
use mast_bus::events::{self, Flow, Inputs, Service};
use mast_bus::replica::{claim_envs, live_replicas, route_attachment};
use mast_bus::{encoding_of, BusConfig, BusError, EnvBlock, Node, Rejects};
use mast_msgs::{
    decode, encode, ActionMsg, EpisodeEnd, Keys, Observation, SceneInfo, ServiceState, Settings,
};
use mast_telemetry::{entities, Telemetry, TelemetryConfig};
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// Everything `mast-sim` reads from its configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimServiceConfig {
    /// Stamped on every message; actions for another run are dropped.
    /// Default `run-0`.
    pub run_id: String,
    pub bus: BusConfig,
    pub sim: SimConfig,
    /// Rerun logging (off by default).
    pub telemetry: TelemetryConfig,
}

impl Default for SimServiceConfig {
    fn default() -> Self {
        SimServiceConfig {
            run_id: "run-0".into(),
            bus: BusConfig::default(),
            sim: SimConfig::default(),
            telemetry: TelemetryConfig::default(),
        }
    }
}

/// Why the service stopped.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("invalid config: {0}")]
    Config(String),
    /// Another sim holds some of this one's env ids (after a network
    /// partition healed, or `sim.first_env` set on both) and has the
    /// smaller replica id. [`run`] claims free ids in its place and serves
    /// on; a sim whose `sim.first_env` fixes its ids stops with it.
    #[error("{0}")]
    Displaced(String),
}

/// What the sim hears.
enum Inbound {
    /// An action for one of its envs: the payload and its key.
    Action(Vec<u8>, String),
    /// A question to an env's scene queryable.
    Query(zenoh::query::Query),
    /// A replica's liveliness token appeared (`true`) or went (`false`).
    Live(bool, String),
    /// Time to look for envs whose action is overdue (re-send their
    /// observation).
    ResendDue,
}

/// Incoming messages wait here; a flood beyond this is dropped and counted.
const INBOX: usize = 8192;

/// Runs the service until `shutdown` resolves.
pub async fn run(
    cfg: SimServiceConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), ServiceError> {
    // Checked before the claim and the (slow) house build, so a bad one
    // fails at once.
    Keys::new(&cfg.bus.namespace)
        .map_err(|e| ServiceError::Config(format!("bus.namespace: {e}")))?;
    cfg.sim.validate().map_err(ServiceError::Config)?;
    let run_id = cfg.run_id.clone();
    let mut node = Node::open("sim", &run_id, &cfg.bus)
        .await?
        .with_heartbeat(Duration::from_millis(cfg.sim.status_period_ms));
    let keys = node.keys().clone();
    // What the mappers, policies and trainer must agree with (checked
    // before the claim: a refused sim takes no ids).
    node.agree(
        [(
            Settings::CAMERA.to_string(),
            Settings::size(cfg.sim.camera.width, cfg.sim.camera.height),
        )]
        .into(),
    )
    .await?;
    let mut telemetry = Telemetry::start("sim", &run_id, &cfg.telemetry)
        .map_err(|e| ServiceError::Config(e.to_string()))?;
    let mut stats = EpisodeStats::default();
    tokio::pin!(shutdown);
    // One pass per block of env ids: a sim displaced from its ids (another
    // sim with the smaller replica id holds them, after a healed
    // partition) claims free ones and serves them, in the same process.
    let result = loop {
        let mut sim_cfg = cfg.sim.clone();
        let block = claim(&mut node, &mut sim_cfg).await?;
        tracing::info!(
            "building {} envs (ids {}..{}; {} split, {} houses, {}x{} camera) ...",
            cfg.sim.num_envs,
            block.first,
            block.end(),
            cfg.sim.split,
            cfg.sim.houses,
            cfg.sim.camera.width,
            cfg.sim.camera.height
        );
        let rid = run_id.clone();
        let sim = tokio::task::spawn_blocking(move || Simulator::new(sim_cfg, &rid))
            .await
            .expect("simulator construction panicked")?;
        let (tx, rx) = flume::bounded::<Inbound>(INBOX);
        let inputs = Declared::declare(&node, sim.env_ids(), tx).await?;
        let mut publishers = Vec::new();
        let mut episode_pubs = Vec::new();
        for env in sim.env_ids() {
            publishers.push(node.publisher::<Observation>(keys.obs(env)).await?);
            episode_pubs.push(node.publisher::<EpisodeEnd>(keys.episode_end(env)).await?);
        }
        let n = sim.num_envs() as usize;
        let timeout = Duration::from_millis(cfg.sim.action_timeout_ms.max(1));
        let mut service = SimService {
            mappers: Pool::new(sim.env_ids(), node.replica()),
            policies: Pool::new(sim.env_ids(), node.replica()),
            block,
            sim,
            node,
            telemetry,
            publishers,
            episode_pubs,
            last: vec![Vec::new(); n],
            since: vec![Instant::now(); n],
            stats,
            timeout,
            resend: tokio::time::interval(timeout.min(Duration::from_millis(250))),
            fixed_ids: cfg.sim.first_env.is_some(),
        };
        let result = service.serve(rx, &mut shutdown).await;
        // Nothing more reaches this block's envs.
        drop(inputs);
        let SimService {
            node: n,
            telemetry: t,
            stats: st,
            publishers,
            episode_pubs,
            ..
        } = service;
        drop((publishers, episode_pubs));
        (node, telemetry, stats) = (n, t, st);
        match result {
            Err(ServiceError::Displaced(msg)) if cfg.sim.first_env.is_none() => {
                tracing::warn!("{msg}; claiming free env ids");
            }
            r => break r,
        }
    };
    tracing::info!(
        "stopping: {} episodes, success {:.2}, SPL {:.2}",
        stats.episodes,
        stats.success(),
        stats.spl()
    );
    let status = node.status(ServiceState::Stopping, "shutting down".into());
    let _ = node.send_status(&status).await;
    telemetry.close();
    node.close().await;
    result
}

impl SimService {
    /// Serves this block's envs until `shutdown`, the inbox closing, or an
    /// error ([`ServiceError::Displaced`] among them).
    async fn serve(
        &mut self,
        rx: flume::Receiver<Inbound>,
        shutdown: impl std::future::Future<Output = ()>,
    ) -> Result<(), ServiceError> {
        self.start().await?;
        tracing::info!(
            "serving envs {}..{} on {} (replica {} on host {})",
            self.block.first,
            self.block.end(),
            self.node.keys().obs_all(),
            self.node.replica(),
            self.node.host()
        );
        let tick = self.node.heartbeat();
        events::run(self, Inputs::new().with(rx, |m| m), tick, shutdown).await?;
        Ok(())
    }
}

impl Service for SimService {
    type Input = Inbound;
    type Error = ServiceError;

    /// Everything that has arrived, so that ready envs step together.
    async fn on_inputs(&mut self, mut batch: Vec<Inbound>) -> Result<Flow, ServiceError> {
        let before = batch.len();
        batch.retain(|m| !matches!(m, Inbound::ResendDue));
        if batch.len() < before {
            self.on_resend_tick().await?;
        }
        if !batch.is_empty() {
            self.on_inbound(batch).await?;
        }
        Ok(Flow::Go)
    }

    async fn on_heartbeat(&mut self) -> Result<Flow, ServiceError> {
        self.send_status().await?;
        Ok(Flow::Go)
    }

    fn own_event(&mut self) -> impl std::future::Future<Output = Inbound> {
        let resend = &mut self.resend;
        async move {
            resend.tick().await;
            Inbound::ResendDue
        }
    }
}

/// What feeds the sim's inbox: per env an action subscriber and a scene
/// queryable (so that actions and queries for another sim's envs never
/// reach this one), and the liveliness subscribers that follow the
/// replicas (with history: those that live now, then every change).
struct Declared {
    _actions: Vec<zenoh::pubsub::Subscriber<()>>,
    _scenes: Vec<zenoh::query::Queryable<()>>,
    _live: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Declared {
    async fn declare(
        node: &Node,
        envs: std::ops::Range<u32>,
        tx: flume::Sender<Inbound>,
    ) -> Result<Declared, BusError> {
        let zerr = |e: zenoh::Error| BusError::Zenoh(e.to_string());
        let keys = node.keys();
        // Each callback forwards into the inbox; a full inbox drops and
        // counts (`dropped/{kind}/overflow`), never blocks Zenoh.
        let forward = |kind: &'static str| {
            let (tx, rj) = (tx.clone(), node.rejects().clone());
            move |m: Inbound| {
                if tx.try_send(m).is_err() {
                    rj.reject(&format!("{kind}/overflow"), &"inbox full");
                }
            }
        };
        let (mut actions, mut scenes, mut live) = (Vec::new(), Vec::new(), Vec::new());
        for env in envs {
            let send = forward("action");
            let sub = node.session().declare_subscriber(keys.action(env));
            actions.push(
                sub.callback(move |s| {
                    let bytes = s.payload().to_bytes().into_owned();
                    send(Inbound::Action(bytes, s.key_expr().to_string()))
                })
                .await
                .map_err(zerr)?,
            );
            let send = forward("query");
            let q = node.session().declare_queryable(keys.scene(env));
            scenes.push(
                q.callback(move |q| send(Inbound::Query(q)))
                    .await
                    .map_err(zerr)?,
            );
        }
        for service in ["mapper", "policy", "sim"] {
            let send = forward("live");
            let sub = node
                .session()
                .liveliness()
                .declare_subscriber(keys.live_all(service));
            live.push(
                sub.history(true)
                    .callback(move |s| {
                        let alive = s.kind() == zenoh::sample::SampleKind::Put;
                        send(Inbound::Live(alive, s.key_expr().to_string()))
                    })
                    .await
                    .map_err(zerr)?,
            );
        }
        Ok(Declared {
            _actions: actions,
            _scenes: scenes,
            _live: live,
        })
    }
}

/// Takes this sim's env ids: `sim.first_env` if set (announced, not
/// checked), else the lowest free block on the bus ([`claim_envs`]).
async fn claim(node: &mut Node, sim: &mut SimConfig) -> Result<EnvBlock, ServiceError> {
    let count = sim.num_envs;
    let (block, token) = match sim.first_env {
        Some(first) => {
            let key = node
                .keys()
                .live_sim(node.host(), &node.replica().0, first, count);
            let token = node
                .session()
                .liveliness()
                .declare_token(key)
                .await
                .map_err(|e| BusError::Zenoh(e.to_string()))?;
            (EnvBlock { first, count }, token)
        }
        None => {
            claim_envs(
                node.session(),
                node.keys(),
                node.host(),
                node.replica(),
                count,
                Duration::from_millis(sim.claim_settle_ms),
            )
            .await?
        }
    };
    node.hold_token(token);
    sim.first_env = Some(block.first);
    Ok(block)
}

/// The sim's state between events: the simulator, its publishers, and
/// what each env last published and when.
struct SimService {
    sim: Simulator,
    /// This sim's env ids.
    block: EnvBlock,
    /// Which mapper and policy replica serves each env (`routes.rs`).
    mappers: Pool,
    policies: Pool,
    node: Node,
    telemetry: Telemetry,
    publishers: Vec<zenoh::pubsub::Publisher<'static>>,
    episode_pubs: Vec<zenoh::pubsub::Publisher<'static>>,
    /// Last published observation of each env (by index in the block),
    /// kept for re-sending.
    last: Vec<Vec<u8>>,
    /// When each env's observation was last published.
    since: Vec<Instant>,
    stats: EpisodeStats,
    /// `sim.first_env` fixes this sim's ids: displaced, it stops instead
    /// of claiming others.
    fixed_ids: bool,
    /// How long an env waits for its action before its observation is
    /// published again (`sim.action_timeout_ms`).
    timeout: Duration,
    /// When to look for envs whose action is overdue.
    resend: tokio::time::Interval,
}

impl SimService {
    /// Publishes every env's first observation, routed to the replicas
    /// that live now (so that replicas started together split the envs
    /// from the first step; the liveliness subscriber reports the same
    /// ones again, which changes nothing).
    async fn start(&mut self) -> Result<(), ServiceError> {
        let host = self.node.host().to_string();
        for service in ["mapper", "policy"] {
            for r in live_replicas(self.node.session(), self.node.keys(), service).await? {
                let pool = if service == "mapper" {
                    &mut self.mappers
                } else {
                    &mut self.policies
                };
                pool.join(mast_bus::ReplicaId(r.replica), r.host, &host);
            }
        }
        let first = tokio::task::block_in_place(|| self.sim.observe_all());
        for obs in first {
            self.publish(obs).await?;
        }
        Ok(())
    }

    /// Answers the scene queries of a batch of arrivals and steps every env
    /// whose action for its pending step is among them.
    async fn on_inbound(&mut self, batch: Vec<Inbound>) -> Result<(), ServiceError> {
        let keys = self.node.keys().clone();
        let mut actions: Vec<(u32, mast_msgs::Action)> = Vec::new();
        let mut live = Vec::new();
        for m in batch {
            match m {
                Inbound::Live(alive, key) => live.push((alive, key)),
                // Taken out of the batch by `on_inputs`.
                Inbound::ResendDue => {}
                Inbound::Query(q) => answer_query(&self.sim, &keys, q, self.node.rejects()).await,
                Inbound::Action(bytes, key) => {
                    let Some(a) =
                        accept_action(&self.sim, &keys, &bytes, &key, self.node.rejects())
                    else {
                        continue;
                    };
                    if actions.iter().any(|(e, _)| *e == a.0) {
                        self.node.reject(
                            "action/duplicate",
                            &format!("second action for env {} in one batch", a.0),
                        );
                    } else {
                        actions.push(a);
                    }
                }
            }
        }
        // Replicas joining or leaving are taken after this batch's actions:
        // an action that arrived before its policy's token went is the
        // answer to the pending observation, which must not then be routed
        // to another policy too.
        if !actions.is_empty() {
            self.step(actions).await?;
        }
        for (alive, key) in live {
            self.on_live(alive, &key).await?;
        }
        Ok(())
    }

    /// Steps every env of `actions` and publishes what follows.
    async fn step(&mut self, actions: Vec<(u32, mast_msgs::Action)>) -> Result<(), ServiceError> {
        self.node.count("steps", actions.len() as u64);
        // How long each env waited for its action since its observation
        // went out (mapper, policy and the bus between), and the sim's own
        // time per step: `mast train`'s closing line on where the
        // pipeline waits reads both from the heartbeat's counters.
        let waited: u128 = actions
            .iter()
            .map(|(env, _)| self.since[self.slot(*env)].elapsed().as_micros())
            .sum();
        self.node.count("action_wait_us", waited as u64);
        let started = Instant::now();
        let out = tokio::task::block_in_place(|| self.sim.step(&actions))?;
        self.node
            .count("step_us", started.elapsed().as_micros() as u64);
        for obs in out {
            if let Some(m) = &obs.metrics {
                self.episode_ended(EpisodeEnd {
                    header: obs.header.clone(),
                    episode: obs.episode.clone(),
                    metrics: *m,
                })
                .await?;
            }
            self.publish(obs).await?;
        }
        Ok(())
    }

    /// A replica's token appeared or went: mapper and policy replicas join
    /// or leave the pools (the envs whose replica changed are published
    /// again with their new route); a sim whose ids overlap this one's is
    /// a conflict that the larger replica id loses.
    async fn on_live(&mut self, alive: bool, key: &str) -> Result<(), ServiceError> {
        let Some(r) = self.node.keys().replica_of(key) else {
            self.node.reject("live/malformed", &key);
            return Ok(());
        };
        let id = mast_bus::ReplicaId(r.replica.clone());
        let host = self.node.host().to_string();
        let moved = match r.service.as_str() {
            "mapper" | "policy" => {
                let pool = if r.service == "mapper" {
                    &mut self.mappers
                } else {
                    &mut self.policies
                };
                let moved = if alive {
                    tracing::info!("{} replica {id} on {} joined", r.service, r.host);
                    pool.join(id, r.host.clone(), &host)
                } else {
                    tracing::info!("{} replica {id} on {} left", r.service, r.host);
                    pool.leave(&id, &host)
                };
                // An env that now has no replica of this service is not
                // published again: nobody would serve it, and the sim's
                // usual re-send says that it waits.
                moved
                    .into_iter()
                    .filter(|&e| pool.of(e).is_some())
                    .collect()
            }
            "sim" => {
                let Some((first, count)) = r.block else {
                    return Ok(());
                };
                let theirs = EnvBlock { first, count };
                if alive && id != *self.node.replica() && theirs.overlaps(&self.block) {
                    let msg = format!(
                        "env ids {}..{} of this sim (replica {}) overlap ids {}..{} of sim replica {id} on {}",
                        self.block.first,
                        self.block.end(),
                        self.node.replica(),
                        theirs.first,
                        theirs.end(),
                        r.host
                    );
                    if id < *self.node.replica() {
                        return Err(ServiceError::Displaced(if self.fixed_ids {
                            format!(
                                "{msg}; that one has the smaller id and keeps them: stopping, since sim.first_env fixes this one's"
                            )
                        } else {
                            format!("{msg}; that one has the smaller id and keeps them")
                        }));
                    }
                    tracing::warn!(
                        "{msg}; this one has the smaller id and keeps them (the other claims free ids, or stops if its sim.first_env fixes them)"
                    );
                }
                Vec::new()
            }
            _ => Vec::new(),
        };
        for env in moved {
            self.reroute(env).await?;
        }
        Ok(())
    }

    /// Publishes env `env`'s pending observation again, with its route as
    /// it is now (its replica changed).
    async fn reroute(&mut self, env: u32) -> Result<(), ServiceError> {
        if self.last[self.slot(env)].is_empty() {
            return Ok(());
        }
        self.send_again(env, "rerouted").await
    }

    /// Publishes env `env`'s last observation again, byte-identical, with
    /// its route as it is now, and counts it under `why`.
    async fn send_again(&mut self, env: u32, why: &str) -> Result<(), ServiceError> {
        let slot = self.slot(env);
        self.publishers[slot]
            .put(self.last[slot].clone())
            .attachment(self.route(env))
            .await
            .map_err(|e| BusError::Zenoh(e.to_string()))?;
        self.since[slot] = Instant::now();
        self.node.count(why, 1);
        self.node.count("observations", 1);
        Ok(())
    }

    /// The index of env id `env` in this sim's block (and its vectors).
    fn slot(&self, env: u32) -> usize {
        (env - self.block.first) as usize
    }

    /// Env `env`'s route, encoded for the observation's attachment.
    fn route(&self, env: u32) -> Vec<u8> {
        route_attachment(self.mappers.of(env), self.policies.of(env))
    }

    /// Counts, logs and publishes an episode's end.
    async fn episode_ended(&mut self, end: EpisodeEnd) -> Result<(), ServiceError> {
        let m = &end.metrics;
        self.stats.add(m);
        self.node.count("episodes", 1);
        tracing::info!(
            "env {} episode {} ({}/house-{} #{}): success {} SPL {:.3} in {} steps",
            end.header.env_id,
            end.header.episode_id,
            end.episode.split,
            end.episode.house,
            end.episode.index,
            m.success,
            m.spl,
            m.steps
        );
        self.episode_pubs[self.slot(end.header.env_id)]
            .put(encode(&end))
            .await
            .map_err(|e| BusError::Zenoh(e.to_string()))?;
        if self.telemetry.wants_env(end.header.env_id) {
            self.telemetry
                .log(move |l| entities::log_episode_end(l, &end));
        }
        Ok(())
    }

    /// Publishes again the observation of every env that has waited
    /// [`SimService::timeout`] for its action.
    async fn on_resend_tick(&mut self) -> Result<(), ServiceError> {
        for env in self.sim.env_ids() {
            let slot = self.slot(env);
            let waited = self.since[slot].elapsed();
            if waited >= self.timeout && !self.last[slot].is_empty() {
                let (episode, step) = self.sim.pending(env);
                tracing::warn!(
                    "env {env}: no action for episode {episode} step {step} after {:.1} s; \
                     publishing the observation again",
                    waited.as_secs_f32()
                );
                self.send_again(env, "resent").await?;
            }
        }
        Ok(())
    }

    /// The status heartbeat.
    async fn send_status(&mut self) -> Result<(), ServiceError> {
        let steps = self.node.counter("steps");
        let stats = &self.stats;
        let detail = format!(
            "{steps} steps ({:.1}/s), {} episodes, success {:.2}, SPL {:.2}",
            self.node.per_second(steps),
            stats.episodes,
            stats.success(),
            stats.spl()
        );
        let mut status = self.node.status(ServiceState::Running, detail);
        self.telemetry.count_into(&mut status.counters);
        Ok(self.node.send_status(&status).await?)
    }

    /// Logs and publishes an observation and keeps it for re-sending.
    async fn publish(&mut self, obs: Observation) -> Result<(), ServiceError> {
        log_observation(&self.telemetry, &self.sim, &obs);
        let env = obs.header.env_id;
        if obs.header.step == 0 {
            // An episode starts: the env may move to a less loaded replica.
            let host = self.node.host().to_string();
            self.mappers.rebalance(env, &host);
            self.policies.rebalance(env, &host);
        }
        let slot = self.slot(env);
        let bytes = encode(&obs);
        self.publishers[slot]
            .put(bytes.clone())
            .attachment(self.route(env))
            .await
            .map_err(|e| BusError::Zenoh(e.to_string()))?;
        // A final observation expects no action: keep waiting on the next one.
        self.last[slot] = bytes;
        self.since[slot] = Instant::now();
        self.node.count("observations", 1);
        Ok(())
    }
}

/// Logs an observation (and, at an episode's start, the house and goal)
/// when its env is logged.
fn log_observation(telemetry: &Telemetry, sim: &Simulator, obs: &Observation) {
    let env = obs.header.env_id;
    if !telemetry.wants_env(env) {
        return;
    }
    if obs.header.step == 0 {
        let scene = sim.scene_info(env);
        let header = obs.header.clone();
        telemetry.log(move |l| entities::log_scene(l, &scene, &header));
    }
    let images = telemetry.wants_images(&obs.header);
    let obs = obs.clone();
    telemetry.log(move |l| entities::log_observation(l, &obs, images));
}

/// Checks an action against what its env waits for; `Some((env, action))` if
/// it applies now.
fn accept_action(
    sim: &Simulator,
    keys: &Keys,
    bytes: &[u8],
    key: &str,
    rejects: &Rejects,
) -> Option<(u32, mast_msgs::Action)> {
    let msg: ActionMsg = match decode(bytes) {
        Ok(m) => m,
        Err(e) => {
            rejects.reject(&format!("action/{}", e.kind()), &format!("{key}: {e}"));
            return None;
        }
    };
    let h = &msg.header;
    if keys.env_of(key) != Some(h.env_id) {
        rejects.reject(
            "action/key-mismatch",
            &format!("{key} carries env {}", h.env_id),
        );
        return None;
    }
    if h.run_id != sim.run_id() {
        rejects.reject(
            "action/foreign-run",
            &format!("run {:?}, serving {:?}", h.run_id, sim.run_id()),
        );
        return None;
    }
    if !sim.holds(h.env_id) {
        rejects.reject(
            "action/unknown-env",
            &format!("env {}, this sim holds {:?}", h.env_id, sim.env_ids()),
        );
        return None;
    }
    let (episode, step) = sim.pending(h.env_id);
    if (h.episode_id, h.step) != (episode, step) {
        rejects.reject(
            "action/stale",
            &format!(
                "env {}: action for episode {} step {}, waiting for episode {episode} step {step}",
                h.env_id, h.episode_id, h.step
            ),
        );
        return None;
    }
    Some((h.env_id, msg.action()?))
}

async fn answer_query(sim: &Simulator, keys: &Keys, query: zenoh::query::Query, rejects: &Rejects) {
    let key = query.key_expr().to_string();
    let Some(env) = keys.env_of(&key).filter(|&e| sim.holds(e)) else {
        rejects.reject("query/unknown-env", &key);
        let _ = query.reply_err(format!("no env at {key}")).await;
        return;
    };
    let info = tokio::task::block_in_place(|| sim.scene_info(env));
    if let Err(e) = query
        .reply(key, encode(&info))
        .encoding(encoding_of::<SceneInfo>())
        .await
    {
        tracing::warn!("scene query reply failed: {e}");
    }
}

#[derive(Default)]
struct EpisodeStats {
    episodes: u64,
    successes: u64,
    spl_sum: f64,
}

impl EpisodeStats {
    fn add(&mut self, m: &mast_msgs::EpisodeMetrics) {
        self.episodes += 1;
        self.successes += m.success as u64;
        self.spl_sum += m.spl as f64;
    }
    fn success(&self) -> f64 {
        self.successes as f64 / self.episodes.max(1) as f64
    }
    fn spl(&self) -> f64 {
        self.spl_sum / self.episodes.max(1) as f64
    }
}
