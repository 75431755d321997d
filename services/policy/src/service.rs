//! `mast-policy` on the bus: joins each env's observation with its map (by
//! env, episode and step), runs every ready env in one batch, publishes the
//! actions, and hot-swaps the model when new weights arrive.
//!
//! New weights are checked (checksum, then a session is built off the hot
//! path and its interface checked) and swapped in between batches; a model
//! that fails any check is rejected with its reason and the old one keeps
//! serving. Observations already answered (the sim re-sends while it waits)
//! are not answered again.
//!
//! In the synchronous mode (`policy.swap = "sync"`, with `trainer.sync`)
//! a model serves the number of actions per env its weights message names
//! (one rollout; [`SyncGate`]), each env in a batch of its own, and an env
//! that has had them waits for the next version: training then does not
//! depend on timing.

use crate::agent::{AgentKind, Loaded, Policy};
use crate::runtime::PolicySession;
use mast_bus::events::{self, Flow, Inputs, Service};
use mast_bus::feed::LiveChange;
use mast_bus::replica::routed_to;
use mast_bus::{BusConfig, BusError, EnvFeed, FeedTopic, Node, Rejects, Routed};
use mast_model::{export, ModelConfig, ModelSettings, Preset, SeededInit, Variant};
use mast_msgs::{decode, ActionMsg, MapMsg, Observation, SyncSchedule, WeightsMsg};
use mast_msgs::{ServiceState, Serving, Settings, SyncServing};
use mast_telemetry::{entities, Telemetry, TelemetryConfig};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The `[policy]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// `learned` (default), `random`, `forward-only` or `goal-follower`.
    pub agent: AgentKind,
    /// ONNX model to start from; default none: seeded random weights of
    /// `variant` / `preset`.
    pub model: Option<PathBuf>,
    /// Variant of the seeded start model. Default `mast`.
    pub variant: Variant,
    /// Size preset of the seeded start model. Default `cpu`.
    pub preset: Preset,
    /// Seed of the start model's weights. Default 0.
    pub init_seed: u64,
    /// Seed of action sampling. Default 0.
    pub seed: u64,
    /// Take the most likely action instead of sampling. Default false.
    pub deterministic: bool,
    /// ONNX Runtime threads. Default 1.
    pub threads: usize,
    /// How new weights apply: `async` (on arrival, like APPO; default) or
    /// `sync` (each model for the actions per env its message names, then
    /// wait for the next; needs `trainer.sync`; docs/policy.md).
    pub swap: SwapMode,
    /// In the `async` mode, the actions per env each new model allows, two
    /// such allowances at most in hand: an env that has spent them waits
    /// for the next model ([`LagBound`]). Default 0: no bound. `mast
    /// train` sets it to the rollout length, so the sim and the policy run
    /// at most one rollout ahead of the learner instead of collecting
    /// steps the trainer can only drop.
    pub max_actions_per_version: u32,
    /// How long an env held by that bound waits before it is served anyway
    /// (the trainer may be gone, or its update slow), ms. Default 1500:
    /// under the sim's `action_timeout_ms` (2000), so that a held env does
    /// not make the sim publish its observation again.
    pub max_wait_ms: u64,
}

/// `policy.swap`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SwapMode {
    /// A new model applies when it is loaded.
    #[default]
    Async,
    /// A model serves its schedule's actions per env; then the env waits
    /// for the next version.
    Sync,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            agent: AgentKind::Learned,
            model: None,
            variant: Variant::Mast,
            preset: Preset::Cpu,
            init_seed: 0,
            seed: 0,
            deterministic: false,
            threads: 1,
            swap: SwapMode::Async,
            max_actions_per_version: 0,
            max_wait_ms: 1500,
        }
    }
}

/// Everything `mast-policy` reads from its configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PolicyServiceConfig {
    pub run_id: String,
    pub bus: BusConfig,
    pub policy: PolicyConfig,
    /// The network's choices beyond variant and preset (shared with the
    /// trainer, which reads the same section).
    pub model: ModelSettings,
    /// Status heartbeat period, ms. Default 1000.
    pub status_period_ms: u64,
    /// Rerun logging (off by default).
    pub telemetry: TelemetryConfig,
}

impl Default for PolicyServiceConfig {
    fn default() -> Self {
        PolicyServiceConfig {
            run_id: "run-0".into(),
            bus: BusConfig::default(),
            policy: PolicyConfig::default(),
            model: ModelSettings::default(),
            status_period_ms: 1000,
            telemetry: TelemetryConfig::default(),
        }
    }
}

/// Lower-case hex SHA-256 (the weights checksum, defined with the message).
pub use mast_msgs::sha256_hex;

/// The start model: the configured file, or seeded weights of the variant
/// (with the `[model]` section's choices).
pub fn start_model(cfg: &PolicyConfig, model: &ModelSettings) -> Result<Vec<u8>, String> {
    match &cfg.model {
        Some(path) => {
            std::fs::read(path).map_err(|e| format!("policy.model {}: {e}", path.display()))
        }
        None => export(
            &ModelConfig::preset(cfg.variant, cfg.preset).with_settings(model),
            &mut SeededInit::new(cfg.init_seed),
        )
        .map(|m| m.bytes)
        .map_err(|e| e.to_string()),
    }
}

/// Checks a weights message and builds its session (blocking work).
fn load_weights(msg: &WeightsMsg, threads: usize) -> Result<Loaded, String> {
    let sum = sha256_hex(&msg.model);
    if sum != msg.sha256.to_ascii_lowercase() {
        return Err(format!(
            "checksum mismatch: the bytes hash to {sum}, the message says {}",
            msg.sha256
        ));
    }
    let session = PolicySession::new(&msg.model, threads).map_err(|e| e.to_string())?;
    Ok(Loaded {
        session,
        version: msg.weights_version,
    })
}

type Key = (u32, u64, u32);

/// The synchronous mode's bookkeeping: which model serves, under which
/// schedule, and how many actions each env has had from it.
#[derive(Debug, Default)]
pub struct SyncGate {
    /// The schedule and version serving; `None` before the first model
    /// with a schedule (the policy waits for the trainer's first model).
    serving: Option<(SyncSchedule, u64)>,
    /// A model without a schedule (from an asynchronous trainer) serves
    /// without limit.
    unlimited: bool,
    /// Actions each env ever served has had from the serving model.
    served: BTreeMap<u32, u32>,
    /// Models with a schedule accepted so far.
    pub accepted: u64,
}

impl SyncGate {
    /// Whether a loaded model with this version and schedule should be
    /// swapped in. A new schedule starts every env's count again; the same
    /// model published again (same version and publication id) does not,
    /// and an older version of the same publication is stale.
    pub fn offer(&mut self, version: u64, schedule: Option<SyncSchedule>) -> bool {
        let Some(new) = schedule else {
            self.unlimited = true;
            self.serving = None;
            return true;
        };
        if let Some((s, v)) = self.serving {
            if s.publication == new.publication && version <= v {
                return false;
            }
        }
        self.serving = Some((new, version));
        self.unlimited = false;
        // Every env known so far starts again (kept, so that `awaiting`
        // still sees the envs the new model has not served yet).
        self.served.values_mut().for_each(|n| *n = 0);
        self.accepted += 1;
        true
    }

    /// Whether `env` may have an action now.
    pub fn may_serve(&self, env: u32) -> bool {
        self.unlimited
            || self
                .serving
                .is_some_and(|(s, _)| self.served.get(&env).copied().unwrap_or(0) < s.steps)
    }

    /// Counts an action of `env`.
    pub fn served(&mut self, env: u32) {
        *self.served.entry(env).or_default() += 1;
    }

    /// Whether the policy waits for a model: none yet, or every env it has
    /// ever served has had this model's schedule of actions.
    pub fn awaiting(&self) -> bool {
        if self.unlimited {
            return false;
        }
        match self.serving {
            None => true,
            Some((s, _)) => !self.served.is_empty() && self.served.values().all(|&n| n >= s.steps),
        }
    }
}

/// The asynchronous mode's bound on how far the envs run ahead of the
/// learner, as a credit of actions per env. An env starts with two
/// allowances of `limit` actions, and each new model grants one more, up
/// to two in hand; it is held when its credit is spent, until a new model
/// comes or it has waited `max_wait` (then it gets one allowance from the
/// same model: the trainer may be gone, or its update slow).
///
/// With `limit` = the rollout length, the trainer's updates consume one
/// rollout per model, so an env may be at most one rollout ahead of the
/// one being learned: it collects the next rollout while the learner
/// trains on the last, and then waits. A learner slower than collection
/// drops no steps (the CPU the sim and the policy would have spent on
/// them goes to it), and a learner faster than collection never waits for
/// an env that is held. A bound that gave each model `limit` actions
/// afresh, instead, falls into lockstep after any wait at a rollout's end:
/// the env collects while the learner waits, then waits while it learns.
#[derive(Debug)]
pub struct LagBound {
    limit: u32,
    max_wait: Duration,
    /// Actions each env may still have; an env not in it has the full
    /// credit, `2 * limit`.
    credit: BTreeMap<u32, u32>,
    held_since: BTreeMap<u32, Instant>,
    /// Times an env was held (spent its credit and had to wait).
    pub held: u64,
    /// Times an env waited `max_wait` and was served anyway.
    pub released: u64,
}

impl LagBound {
    pub fn new(limit: u32, max_wait: Duration) -> LagBound {
        LagBound {
            limit,
            max_wait,
            credit: BTreeMap::new(),
            held_since: BTreeMap::new(),
            held: 0,
            released: 0,
        }
    }

    /// Whether the bound holds envs at all (`limit` > 0).
    pub fn is_bounded(&self) -> bool {
        self.limit > 0
    }

    fn full(&self) -> u32 {
        self.limit.saturating_mul(2)
    }

    /// A new model serves: every env gets `limit` more actions, up to the
    /// full credit.
    pub fn new_model(&mut self) {
        let (limit, full) = (self.limit, self.full());
        self.credit.retain(|_, c| {
            *c = (*c + limit).min(full);
            *c < full
        });
        self.held_since.clear();
    }

    /// Whether `env` may have an action at `now`.
    pub fn may_serve(&mut self, env: u32, now: Instant) -> bool {
        if self.limit == 0 || self.credit.get(&env).is_none_or(|&c| c > 0) {
            return true;
        }
        let since = *self.held_since.entry(env).or_insert_with(|| {
            self.held += 1;
            now
        });
        if now.duration_since(since) < self.max_wait {
            return false;
        }
        self.credit.insert(env, self.limit);
        self.held_since.remove(&env);
        self.released += 1;
        true
    }

    /// Counts an action of `env`.
    pub fn served(&mut self, env: u32) {
        if self.limit == 0 {
            return;
        }
        let full = self.full();
        let c = self.credit.entry(env).or_insert(full);
        *c = c.saturating_sub(1);
    }

    /// When the first held env is due for release, if any is held.
    pub fn next_release(&self) -> Option<Instant> {
        self.held_since.values().min().map(|t| *t + self.max_wait)
    }
}

/// What a policy states for the agreement (docs/protocol.md,
/// "Agreement"): a learned agent its start model's image and map sizes and
/// the variant (when the start model is seeded weights of `policy.variant`
/// rather than a file, whose variant the file alone knows); the other agents read only the goal, and state nothing
/// beyond the run id.
fn agreed_settings(policy: &Policy, variant: Option<Variant>) -> BTreeMap<String, String> {
    let mut values = BTreeMap::new();
    if let Some(iface) = policy.interface() {
        let s = iface.image_size;
        values.insert(Settings::CAMERA.to_string(), Settings::size(s, s));
        if let Some((_, side)) = iface.map {
            values.insert(Settings::MAP.to_string(), Settings::size(side, side));
        }
        if let Some(v) = variant {
            values.insert(Settings::VARIANT.to_string(), v.to_string());
        }
    }
    values
}

/// Runs the policy until `shutdown` resolves.
pub async fn run(
    cfg: PolicyServiceConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), BusError> {
    let p = cfg.policy.clone();
    let mut start = None;
    let model = if p.agent == AgentKind::Learned {
        let bytes = start_model(&p, &cfg.model).map_err(BusError::Service)?;
        start = Some((0, sha256_hex(&bytes)));
        let threads = p.threads;
        let session = tokio::task::spawn_blocking(move || PolicySession::new(&bytes, threads))
            .await
            .expect("session construction panicked")
            .map_err(|e| BusError::Service(e.to_string()))?;
        Some(Loaded {
            session,
            version: 0,
        })
    } else {
        None
    };
    let mut policy = Policy::new(p.agent, model, p.seed, p.deterministic);
    let telemetry = Telemetry::start("policy", &cfg.run_id, &cfg.telemetry)
        .map_err(|e| BusError::Service(e.to_string()))?;
    policy.diagnose_envs(telemetry.envs());
    let mut node = Node::open("policy", &cfg.run_id, &cfg.bus)
        .await?
        .with_heartbeat(Duration::from_millis(cfg.status_period_ms));
    let seeded = p.model.is_none().then_some(p.variant);
    node.agree(agreed_settings(&policy, seeded)).await?;
    let keys = node.keys().clone();
    // Observations and maps of the envs sims may route here (mast_bus::feed).
    let feed = EnvFeed::open(
        &node,
        Routed::Policy,
        &[FeedTopic::observations(4096), FeedTopic::maps(4096)],
    )
    .await?;
    let weights_sub = node.subscribe(&keys.weights(), 8).await?;
    // Subscribed first, then announced: sims route envs here from now on.
    node.announce().await?;
    let (loaded_tx, loaded_rx) = flume::bounded(4);
    let sync = p.swap == SwapMode::Sync && p.agent == AgentKind::Learned;
    if sync {
        tracing::info!(
            "synchronous weights (policy.swap = sync): waiting for the trainer's first model"
        );
    }
    let tick = node.heartbeat();
    tracing::info!(
        "policy ({:?}, weights version {}) on {}",
        p.agent,
        policy.version(),
        keys.obs_all()
    );
    let mut service = PolicyService {
        input: mast_bus::IdleWatch::new(format!("observations on {}", keys.obs_all())),
        elsewhere: BTreeSet::new(),
        feed,
        policy,
        node,
        telemetry,
        observations: BTreeMap::new(),
        maps: BTreeMap::new(),
        answered: BTreeMap::new(),
        sync,
        gate: SyncGate::default(),
        lag: LagBound::new(
            if sync { 0 } else { p.max_actions_per_version },
            Duration::from_millis(p.max_wait_ms),
        ),
        serving: start,
        loading: None,
        loaded_tx,
        threads: p.threads,
    };
    let inputs = Inputs::new()
        .with(service.feed.receiver(0).clone(), Input::Observation)
        .with(service.feed.receiver(1).clone(), Input::Map)
        .with((*weights_sub).clone(), Input::Weights)
        .with(loaded_rx, Input::Loaded)
        .with(service.feed.changes().clone(), Input::Replica);
    events::run(&mut service, inputs, tick, shutdown).await?;
    service.telemetry.close();
    drop((weights_sub, service.feed));
    service.node.close().await;
    Ok(())
}

/// What the policy hears.
enum Input {
    /// A sim's observation, to answer.
    Observation(zenoh::sample::Sample),
    /// A mapper's map of an observation (map variants wait for it).
    Map(zenoh::sample::Sample),
    /// The trainer's new weights, to load off the hot path.
    Weights(zenoh::sample::Sample),
    /// A model loaded off the hot path.
    Loaded(LoadedModel),
    /// A replica appearing or going (which envs may be routed here).
    Replica(LiveChange),
    /// An env held by the lag bound is due to be served anyway.
    Release,
}

impl Service for PolicyService {
    type Input = Input;
    type Error = BusError;

    /// Files everything that arrived, then answers what is ready: a sim
    /// publishes its envs together, and one inference over all of them
    /// costs much less than one per env.
    async fn on_inputs(&mut self, inputs: Vec<Input>) -> Result<Flow, BusError> {
        let mut answer = false;
        for input in inputs {
            match input {
                Input::Replica(change) => {
                    self.feed.on_change(change).await?;
                    continue;
                }
                Input::Observation(s) => self.on_observation(&s),
                Input::Map(s) => self.on_map(&s),
                Input::Weights(s) => self.on_weights(&s),
                Input::Loaded((model, schedule)) => self.on_loaded(model, schedule),
                Input::Release => {}
            }
            answer = true;
        }
        if answer {
            self.answer_ready().await?;
            self.feed.apply().await?;
        }
        Ok(Flow::Go)
    }

    async fn on_heartbeat(&mut self) -> Result<Flow, BusError> {
        self.send_status().await?;
        Ok(Flow::Go)
    }

    fn own_event(&mut self) -> impl std::future::Future<Output = Input> {
        // Wakes the loop when a held env is due to be served anyway.
        let release = self.lag.next_release();
        async move {
            match release {
                Some(at) => {
                    tokio::time::sleep_until(at.into()).await;
                    Input::Release
                }
                None => std::future::pending().await,
            }
        }
    }
}

/// A model loaded off the hot path, with the sync schedule it came with.
type LoadedModel = (Result<Loaded, String>, Option<SyncSchedule>);

/// The policy's state between events: the model serving, what waits for
/// an answer, and the two bounds on serving (the sync gate, the lag bound).
struct PolicyService {
    policy: Policy,
    node: Node,
    telemetry: Telemetry,
    /// Observations waiting for an answer (and, for map variants, a map).
    observations: BTreeMap<Key, Observation>,
    maps: BTreeMap<Key, MapMsg>,
    /// Each env's last answered (episode, step).
    answered: BTreeMap<u32, (u64, u32)>,
    /// Envs whose sim routes them to another policy replica now
    /// (docs/protocol.md, "Replicas"): their maps are not kept.
    elsewhere: BTreeSet<u32>,
    /// The envs subscribed to.
    feed: EnvFeed,
    input: mast_bus::IdleWatch,
    /// `policy.swap = sync` with a learned model.
    sync: bool,
    gate: SyncGate,
    lag: LagBound,
    /// (version, checksum) of the model serving and of the one loading.
    serving: Option<(u64, String)>,
    loading: Option<(u64, String)>,
    /// Where the loading tasks send their model.
    loaded_tx: flume::Sender<LoadedModel>,
    /// ONNX Runtime threads of each loaded model.
    threads: usize,
}

impl PolicyService {
    /// Files an observation to be answered.
    fn on_observation(&mut self, s: &zenoh::sample::Sample) {
        self.input.seen();
        let Some(env) = self.node.keys().env_of(s.key_expr().as_str()) else {
            self.node.reject("obs/bad-key", &s.key_expr());
            return;
        };
        let routed = routed_to(s.attachment(), Routed::Policy, self.node.replica());
        if let (Ok(here), Some(_)) = (&routed, s.attachment()) {
            self.feed.served(env, *here);
        }
        match routed {
            Ok(true) => {
                self.elsewhere.remove(&env);
            }
            Ok(false) => {
                // Another replica answers this env (or none yet): forget
                // what waits for it here.
                if self.elsewhere.insert(env) {
                    self.observations.retain(|k, _| k.0 != env);
                    self.maps.retain(|k, _| k.0 != env);
                }
                self.node.count("routed-elsewhere", 1);
                return;
            }
            Err(e) => {
                self.node
                    .reject("obs/route-malformed", &format!("{}: {e}", s.key_expr()));
                return;
            }
        }
        take_observation(
            s,
            &mut self.observations,
            &mut self.maps,
            &self.answered,
            self.node.rejects(),
        );
    }

    /// Files a map.
    fn on_map(&mut self, s: &zenoh::sample::Sample) {
        let env = self.node.keys().env_of(s.key_expr().as_str());
        if env.is_some_and(|e| self.elsewhere.contains(&e)) {
            return;
        }
        take_map(s, &mut self.maps, self.node.rejects());
    }

    /// Starts loading a published model off the hot path, unless it is
    /// the one serving or loading already.
    fn on_weights(&mut self, s: &zenoh::sample::Sample) {
        let w = match decode::<WeightsMsg>(&s.payload().to_bytes()) {
            Ok(w) => w,
            Err(e) => {
                self.node.reject(&format!("weights/{}", e.kind()), &e);
                return;
            }
        };
        let id = (w.weights_version, w.sha256.to_ascii_lowercase());
        // The model serving, or being loaded, published again (the trainer
        // republishes while a policy's status still shows the older
        // version): nothing to do. In sync mode the gate decides (a new
        // schedule serves it again).
        if !self.sync
            && [&self.serving, &self.loading]
                .into_iter()
                .flatten()
                .any(|m| *m == id)
        {
            tracing::debug!(
                "weights version {} again: already serving or loading it",
                id.0
            );
            return;
        }
        self.loading = Some(id);
        tracing::info!(
            "weights version {} arrived ({} bytes); loading off the hot path",
            w.weights_version,
            w.model.len()
        );
        let tx = self.loaded_tx.clone();
        let threads = self.threads;
        tokio::task::spawn_blocking(move || {
            let _ = tx.send((load_weights(&w, threads), w.sync));
        });
    }

    /// Swaps in a loaded model (in sync mode, if the gate takes its
    /// schedule), or counts a rejected one.
    fn on_loaded(&mut self, model: Result<Loaded, String>, schedule: Option<SyncSchedule>) {
        let model = match model {
            Ok(m) => m,
            Err(reason) => {
                self.loading = None;
                self.node.reject(
                    "weights/rejected",
                    &format!(
                        "new model rejected, version {} keeps serving: {reason}",
                        self.policy.version()
                    ),
                );
                return;
            }
        };
        let new = model.version;
        if self.loading.as_ref().is_some_and(|l| l.0 == new) {
            self.serving = self.loading.take();
        }
        if self.sync {
            if schedule.is_none() && !self.gate.unlimited {
                tracing::warn!("weights version {new} has no sync schedule (is trainer.sync off?): serving it without limit");
            }
            if !self.gate.offer(new, schedule) {
                tracing::info!("weights version {new} again: already served under this schedule");
                return;
            }
        }
        let old = self.policy.swap(model);
        self.lag.new_model();
        self.node.count("swaps", 1);
        tracing::info!("now serving weights version {new} (was {old})");
    }

    /// The status heartbeat, with what the policy serves.
    async fn send_status(&mut self) -> Result<(), BusError> {
        let waiting = self.input.check();
        let state = if waiting {
            ServiceState::Waiting
        } else {
            ServiceState::Running
        };
        let version = self.policy.version();
        let detail = format!(
            "weights version {version}, {} actions",
            self.node.counter("actions")
        );
        let mut status = self.node.status(state, detail);
        let all = &mut status.counters;
        self.telemetry.count_into(all);
        all.insert("weights_version".into(), version);
        if self.lag.is_bounded() {
            all.insert("lag/held".into(), self.lag.held);
            all.insert("lag/released".into(), self.lag.released);
        }
        if self.sync {
            all.insert("sync_schedules".into(), self.gate.accepted);
        }
        status.serving = Some(Serving {
            weights_version: version,
            sync: self.sync.then(|| SyncServing {
                awaiting: self.gate.awaiting(),
                schedules_accepted: self.gate.accepted,
            }),
        });
        self.node.send_status(&status).await
    }

    /// Answers, in one batch, every env whose observation (and map, if the
    /// model reads one) is here and that the bounds let through.
    async fn answer_ready(&mut self) -> Result<(), BusError> {
        let needs_map = self.policy.needs_map();
        let now = Instant::now();
        let (sync, gate, lag, maps) = (self.sync, &self.gate, &mut self.lag, &self.maps);
        let ready: Vec<Key> = self
            .observations
            .keys()
            .copied()
            .filter(|k| !needs_map || maps.contains_key(k))
            .filter(|k| !sync || gate.may_serve(k.0))
            .filter(|k| lag.may_serve(k.0, now))
            .collect();
        if ready.is_empty() {
            return Ok(());
        }
        let samples: Vec<(&Observation, Option<&MapMsg>)> = ready
            .iter()
            .map(|k| (&self.observations[k], self.maps.get(k)))
            .collect();
        let policy = &mut self.policy;
        let results = tokio::task::block_in_place(|| {
            if sync {
                // One env per run: floating-point results then never depend
                // on which envs happened to share a batch.
                samples
                    .iter()
                    .flat_map(|s| policy.act(std::slice::from_ref(s)))
                    .collect()
            } else {
                policy.act(&samples)
            }
        });
        self.node.count("batches", 1);
        for k in &ready {
            if sync {
                self.gate.served(k.0);
            } else {
                self.lag.served(k.0);
            }
        }
        let mut out: Vec<ActionMsg> = Vec::new();
        for (k, r) in ready.iter().zip(results) {
            match r {
                Ok(a) => {
                    if self.telemetry.wants_env(k.0) {
                        let obs = &self.observations[k];
                        log_decision(&self.telemetry, &self.policy, &a, obs, self.maps.get(k));
                    }
                    out.push(a)
                }
                Err(e) => {
                    self.node.reject(
                        "obs/unusable",
                        &format!("env {} episode {} step {}: {e}", k.0, k.1, k.2),
                    );
                }
            }
            self.answered.insert(k.0, (k.1, k.2));
        }
        for k in &ready {
            self.observations.remove(k);
        }
        // Forget maps and observations that can no longer be answered.
        let answered = &self.answered;
        self.maps
            .retain(|&(env, ep, step), _| unanswered(answered.get(&env), ep, step));
        self.observations
            .retain(|&(env, ep, step), _| unanswered(answered.get(&env), ep, step));
        for a in out {
            self.node
                .put(&self.node.keys().action(a.header.env_id), &a)
                .await?;
            self.node.count("actions", 1);
        }
        Ok(())
    }
}

/// Files an observation sample to be answered, unless it is a final one
/// (nothing to answer) or already answered.
fn take_observation(
    s: &zenoh::sample::Sample,
    observations: &mut BTreeMap<Key, Observation>,
    maps: &mut BTreeMap<Key, MapMsg>,
    answered: &BTreeMap<u32, (u64, u32)>,
    rejects: &Rejects,
) {
    match decode::<Observation>(&s.payload().to_bytes()) {
        Ok(o) if o.done => {}
        Ok(o) => {
            let h = &o.header;
            let key = (h.env_id, h.episode_id, h.step);
            if unanswered(answered.get(&h.env_id), h.episode_id, h.step) {
                if h.step == 0 {
                    // A sim only moves forward, so a waiting observation of a
                    // later episode than this first step is a restarted
                    // sim's predecessor's: answering it would make the new
                    // sim's next step look answered.
                    let (env, episode) = (h.env_id, h.episode_id);
                    observations.retain(|k, _| k.0 != env || k.1 <= episode);
                    maps.retain(|k, _| k.0 != env || k.1 <= episode);
                }
                observations.insert(key, o);
            }
        }
        Err(e) => {
            rejects.reject(&format!("obs/{}", e.kind()), &e);
        }
    }
}

/// Files a map sample under its (env, episode, step).
fn take_map(s: &zenoh::sample::Sample, maps: &mut BTreeMap<Key, MapMsg>, rejects: &Rejects) {
    match decode::<MapMsg>(&s.payload().to_bytes()) {
        Ok(m) => {
            let h = &m.header;
            maps.insert((h.env_id, h.episode_id, h.step), m);
        }
        Err(e) => {
            rejects.reject(&format!("map/{}", e.kind()), &e);
        }
    }
}

/// Whether an env's observation at `(episode, step)` still needs an answer,
/// given the last one answered: it comes later in the episode order, or it
/// is a step 0 after any other answered step. The second case is a
/// restarted sim, which numbers its episodes from 0 again
/// (docs/protocol.md), so its first step 0 may even carry the episode id
/// the dead sim was in the middle of.
fn unanswered(last: Option<&(u64, u32)>, episode: u64, step: u32) -> bool {
    last.is_none_or(|&(ep, st)| {
        (episode, step) > (ep, st) || (step == 0 && (episode != ep || st > 0))
    })
}

/// Logs an answer with what the model computed for it (probabilities,
/// value, and for Transformer variants the map attention over the map and
/// the camera image).
fn log_decision(
    telemetry: &Telemetry,
    policy: &Policy,
    action: &ActionMsg,
    obs: &Observation,
    map: Option<&MapMsg>,
) {
    let diag = policy.diagnostics(action.header.env_id).cloned();
    let action = action.clone();
    let images = telemetry.wants_images(&action.header);
    let camera = obs.camera;
    let geometry = map.map(|m| (m.semantic.shape.first().copied().unwrap_or(0), m.cell_size));
    telemetry.log(move |l| {
        entities::log_action(l, &action, diag.as_ref().map(|d| d.probabilities));
        if let (Some(att), Some((side, cell))) =
            (diag.as_ref().and_then(|d| d.attention.as_ref()), geometry)
        {
            let cam = images.then_some(&camera);
            entities::log_attention(l, &action.header, att, side, cell, cam);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::{unanswered, LagBound, SyncGate};
    use mast_msgs::SyncSchedule;
    use std::time::{Duration, Instant};

    #[test]
    fn the_lag_bound_lets_an_env_run_one_allowance_ahead_and_no_further() {
        let t0 = Instant::now();
        let wait = Duration::from_millis(1500);
        let mut lag = LagBound::new(3, wait);
        let serve = |lag: &mut LagBound, n: usize, at: Instant| {
            for _ in 0..n {
                assert!(lag.may_serve(0, at));
                lag.served(0);
            }
        };
        // Two allowances before any new model: the rollout the learner
        // will train on, and the one after it.
        serve(&mut lag, 6, t0);
        assert!(!lag.may_serve(0, t0), "six actions: held");
        assert!(lag.may_serve(1, t0), "another env has its own credit");
        assert_eq!(lag.next_release(), Some(t0 + wait));
        assert!(!lag.may_serve(0, t0 + Duration::from_millis(1499)));
        assert_eq!(lag.held, 1, "held once, however often asked");
        // A new model grants one allowance, served at once.
        lag.new_model();
        assert_eq!(lag.next_release(), None);
        serve(&mut lag, 3, t0 + Duration::from_millis(1499));
        assert!(!lag.may_serve(0, t0 + Duration::from_millis(1499)));
        // Models that come while the env is behind bank at most two
        // allowances: the env never gets further ahead than that.
        for _ in 0..5 {
            lag.new_model();
        }
        let t1 = t0 + Duration::from_secs(2);
        serve(&mut lag, 6, t1);
        assert!(!lag.may_serve(0, t1), "two allowances banked, not five");
        // No new model: served after the wait, one allowance.
        assert!(lag.may_serve(0, t1 + wait));
        assert_eq!((lag.held, lag.released), (3, 1));
        lag.served(0);
        serve(&mut lag, 2, t1 + wait);
        assert!(!lag.may_serve(0, t1 + wait), "the allowance is spent");
        // Without a limit nothing is held.
        let mut free = LagBound::new(0, wait);
        for _ in 0..100 {
            free.served(0);
        }
        assert!(free.may_serve(0, t0));
    }

    #[test]
    fn in_sync_mode_each_model_serves_its_schedule_once() {
        let schedule = |publication| {
            Some(SyncSchedule {
                steps: 2,
                publication,
            })
        };
        let mut g = SyncGate::default();
        assert!(
            g.awaiting() && !g.may_serve(0),
            "nothing before the first model"
        );
        assert!(g.offer(0, schedule(7)));
        for _ in 0..2 {
            assert!(g.may_serve(0) && g.may_serve(1));
            g.served(0);
            g.served(1);
        }
        assert!(!g.may_serve(0) && !g.may_serve(1) && g.awaiting());
        // The same model published again is not served again; nor is an
        // older version of that publication.
        assert!(!g.offer(0, schedule(7)));
        assert!(!g.may_serve(0));
        // The next version: two more actions each.
        assert!(g.offer(1, schedule(7)));
        assert!(g.may_serve(0) && !g.awaiting());
        assert!(!g.offer(0, schedule(7)), "a late, older version is stale");
        g.served(0);
        g.served(0);
        assert!(
            !g.may_serve(0) && g.may_serve(1) && !g.awaiting(),
            "env 1 has one to go"
        );
        // A restarted trainer (another publication id) may send the same
        // version: it serves a fresh schedule.
        assert!(g.offer(1, schedule(8)));
        assert!(g.may_serve(0));
        assert_eq!(g.accepted, 3);
        // A model without a schedule (an asynchronous trainer) has no limit.
        assert!(g.offer(2, None));
        for _ in 0..5 {
            g.served(0);
        }
        assert!(g.may_serve(0) && !g.awaiting());
    }

    #[test]
    fn answered_observations_are_not_answered_again_but_a_restarted_sim_is() {
        assert!(unanswered(None, 0, 0));
        assert!(unanswered(Some(&(3, 7)), 3, 8), "the next step");
        assert!(unanswered(Some(&(3, 7)), 4, 0), "the next episode");
        assert!(!unanswered(Some(&(3, 7)), 3, 7), "a re-sent observation");
        assert!(!unanswered(Some(&(3, 7)), 3, 2), "an old step");
        assert!(!unanswered(Some(&(3, 7)), 2, 5), "an old episode's step");
        assert!(
            unanswered(Some(&(3, 7)), 0, 0),
            "a restarted sim's first episode"
        );
        // Killed and restarted within its first episode, then stopped and
        // started again in it: the new sim starts episode 0 again.
        assert!(
            unanswered(Some(&(0, 78)), 0, 0),
            "a restarted sim's step 0 of the episode id the dead one was in"
        );
        assert!(!unanswered(Some(&(0, 0)), 0, 0), "a re-sent step 0");
    }
}
