//! `mast-trainer` on the bus: collects rollouts from the observations, maps
//! and actions the other services publish, runs a PPO update on a learner
//! thread while collection goes on, then publishes the new ONNX model for
//! the policy to hot-swap, writes a checkpoint and logs the update.
//!
//! The learner thread (`learner.rs`) owns the network; the bus loop never
//! waits for an update. The loop's state is `TrainerService`, one method
//! per event: collect (`on_observation`, `on_map`, `on_action`) → hand the
//! rollout over (`hand_over_rollout`) → publish and log (`on_update`),
//! with `on_policy_status` and `on_heartbeat` beside them. Samples that arrive during an update were produced by the older
//! model and carry its version and log-probability, which the PPO ratio
//! uses. The current model is published at start and again whenever the
//! policy's status shows an older version (a late or restarted policy).

use crate::checkpoint::{self, CheckpointState};
use crate::collector::{Collector, EpisodeDone, RewardSpec};
use crate::learner::{LearnerThread, Saving, Updated};
use crate::network::PolicyNet;
use crate::ppo::{Learner, PpoConfig};
use mast_bus::events::{self, Flow, Inputs, Service};
use mast_bus::{BusConfig, BusError, Node};
use mast_model::features::Interface;
use mast_model::{ModelConfig, ModelSettings, Preset, SeededInit, Variant};
use mast_msgs::{
    decode, ActionMsg, Keys, MapMsg, Observation, Status, SyncSchedule, WeightsMsg,
    PROTOCOL_VERSION,
};
use mast_msgs::{ServiceState, Settings};
use mast_telemetry::{entities, Telemetry, TelemetryConfig};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tch::Device;

/// Sync mode: how long a policy may hold every env while no rollout is
/// complete before the trainer sends its model out for one more rollout.
const SYNC_STARVED: Duration = Duration::from_secs(5);

/// The `[trainer]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainerConfig {
    /// Which network (and reward) to train. Default `mast`.
    pub variant: Variant,
    /// Network sizes. Default `cpu`.
    pub preset: Preset,
    /// Envs the sims run. In the synchronous mode exactly ids `0..envs`,
    /// `T` steps of each per rollout; otherwise the size the budget's
    /// updates and the learning-rate schedule are counted in, while a
    /// rollout takes `T` steps of every env that publishes (replicas may
    /// come and go). Default 4.
    pub envs: u32,
    /// An env silent this long (ms) is retired: its sim died or was cut
    /// off, so its unfinished steps are dropped (counted,
    /// `skipped/retired-steps-dropped`) and the next rollout goes on
    /// without it. Default 5000: a live sim publishes at least every
    /// `sim.action_timeout_ms` (2000).
    pub env_silence_ms: u64,
    /// Stop after learning from this many env steps. Default 100 000.
    pub total_steps: u64,
    /// Seed of the initial weights; the policy's `init_seed` with the same
    /// value starts from the same model. Default 0.
    pub init_seed: u64,
    /// Seed of minibatch shuffling. Default 0.
    pub seed: u64,
    /// libtorch threads. Default 1 (`mast train` gives an asynchronous run
    /// one per two cores).
    pub threads: i32,
    /// Weight of the exploration reward (variants other than `rgbd`).
    /// Default 0.1: at 1.0 the share of the map newly revealed paid more
    /// per step than the slack cost, and MaAST learned to look around
    /// instead of reaching the goal (docs/trainer.md, "Tuning").
    pub exploration_coef: f32,
    /// Run directory: `checkpoints/`, `metrics.jsonl`. Default `runs/train`.
    pub out_dir: PathBuf,
    /// Write a checkpoint every this many updates. Default 1.
    pub checkpoint_every: u64,
    /// Checkpoints kept. Default 3.
    pub keep_checkpoints: usize,
    /// Also keep the exported model of every this many updates as
    /// `models/update-NNNNNN.onnx` in `out_dir`, never pruned: what a
    /// learning curve scores (`scripts/ablation` does). A model is about
    /// 1.5 MB at the cpu preset; a checkpoint, with Adam's moments, about
    /// 4 times that. Default 0: none.
    pub keep_models_every: u64,
    /// Continue from this checkpoint (or run directory). Default none.
    pub resume: Option<PathBuf>,
    /// Without `resume`: continue from the newest checkpoint in `out_dir`
    /// if there is one, so that a restarted trainer (a crash, a container
    /// restart) goes on where it stopped; a run already done there exits
    /// at once. `false` starts over and removes that run's checkpoints
    /// (what `mast train` does unless given `--resume`). Default true.
    pub auto_resume: bool,
    /// Exit when the budget is spent (otherwise keep serving the last
    /// model). Default true.
    pub exit_when_done: bool,
    /// Synchronous weights (docs/trainer.md, "Synchronous mode"): each
    /// published model serves exactly one rollout, `ppo.rollout_length`
    /// actions per env, and a policy with `policy.swap = "sync"` waits for
    /// the next one there. Rollouts then hold one model's actions each, and
    /// two runs with the same seeds train the same weights, bit for bit.
    /// The sim and the policy wait during every update. Default false
    /// (asynchronous: models apply on arrival, like APPO).
    pub sync: bool,
}

impl Default for TrainerConfig {
    fn default() -> Self {
        TrainerConfig {
            variant: Variant::Mast,
            preset: Preset::Cpu,
            envs: 4,
            env_silence_ms: 5000,
            total_steps: 100_000,
            init_seed: 0,
            seed: 0,
            threads: 1,
            exploration_coef: 0.1,
            out_dir: PathBuf::from("runs/train"),
            checkpoint_every: 1,
            keep_checkpoints: 3,
            keep_models_every: 0,
            resume: None,
            auto_resume: true,
            exit_when_done: true,
            sync: false,
        }
    }
}

/// Everything `mast-trainer` reads from its configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainerServiceConfig {
    pub run_id: String,
    pub bus: BusConfig,
    pub trainer: TrainerConfig,
    /// The network's choices beyond variant and preset (shared with the
    /// policy, which reads the same section).
    pub model: ModelSettings,
    pub ppo: PpoConfig,
    /// Status heartbeat period, ms. Default 1000.
    pub status_period_ms: u64,
    /// Rerun logging of the training curves (off by default).
    pub telemetry: TelemetryConfig,
}

impl Default for TrainerServiceConfig {
    fn default() -> Self {
        TrainerServiceConfig {
            run_id: "run-0".into(),
            bus: BusConfig::default(),
            trainer: TrainerConfig::default(),
            model: ModelSettings::default(),
            ppo: PpoConfig::default(),
            status_period_ms: 1000,
            telemetry: TelemetryConfig::default(),
        }
    }
}

/// The reward a variant trains with.
pub fn reward_spec(variant: Variant, coef: f32) -> RewardSpec {
    RewardSpec {
        exploration: variant != Variant::Rgbd,
        exploration_coef: coef,
    }
}

/// Lower-case hex SHA-256 (the weights checksum, defined with the message).
pub use mast_msgs::sha256_hex;

/// The checkpoint a run continues from: `trainer.resume`, else with
/// `trainer.auto_resume` the newest one in `trainer.out_dir` (flagged
/// `true`), else none.
pub fn resume_point(t: &TrainerConfig) -> Result<Option<(PathBuf, bool)>, String> {
    if let Some(path) = &t.resume {
        let dir = checkpoint::resolve(path).map_err(|e| e.to_string())?;
        return Ok(Some((dir, false)));
    }
    let latest = t.out_dir.join("checkpoints").join("latest");
    if !t.auto_resume || !latest.exists() {
        return Ok(None);
    }
    checkpoint::resolve(&t.out_dir)
        .map(|dir| Some((dir, true)))
        .map_err(|e| {
            format!(
                "{e}; trainer.out_dir {} has a `checkpoints/latest` but no checkpoint to resume from: repair or remove it, or set trainer.auto_resume = false to start over",
                t.out_dir.display()
            )
        })
}

/// Builds the learner of `cfg`: from [`resume_point`]'s checkpoint if
/// there is one, else from the seeded initial weights. A checkpoint found
/// by `auto_resume` that already spent the budget loads too (the run then
/// has nothing left to train); one named by `resume` is an error.
pub fn build_learner(
    cfg: &TrainerServiceConfig,
) -> Result<(Learner, Option<CheckpointState>), String> {
    let t = &cfg.trainer;
    cfg.ppo.validate(t.envs)?;
    if t.envs == 0 {
        return Err("trainer.envs must be positive".into());
    }
    tch::set_num_threads(t.threads.max(1));
    let model = ModelConfig::preset(t.variant, t.preset).with_settings(&cfg.model);
    let net = PolicyNet::new(&model, &mut SeededInit::new(t.init_seed), Device::Cpu)
        .map_err(|e| e.to_string())?;
    let per_update = cfg.ppo.rollout_length as u64 * t.envs as u64;
    let total_updates = t.total_steps.div_ceil(per_update).max(1);
    let mut learner = Learner::new(net, cfg.ppo.clone(), total_updates, t.seed);
    let Some((dir, auto)) = resume_point(t)? else {
        return Ok((learner, None));
    };
    let state = checkpoint::load_into(&dir, &mut learner).map_err(|e| {
        if auto {
            format!(
                "{e}; it is the newest checkpoint in trainer.out_dir {}, which this run would continue: use another out_dir, or set trainer.auto_resume = false to start over",
                t.out_dir.display()
            )
        } else {
            e.to_string()
        }
    })?;
    // The budget is this run's: a larger `total_steps` continues
    // training (the learning rate decays over the new budget).
    learner.total_updates = total_updates;
    if learner.updates >= total_updates && !auto {
        return Err(format!(
            "{} is at update {} ({} env steps), the whole budget of trainer.total_steps = {}; raise it to train on",
            dir.display(),
            state.updates,
            state.env_steps,
            t.total_steps
        ));
    }
    tracing::info!(
        "resumed from {}{} (update {}, {} env steps)",
        dir.display(),
        if auto {
            " (the newest checkpoint in trainer.out_dir; trainer.auto_resume = false starts over)"
        } else {
            ""
        },
        state.updates,
        state.env_steps
    );
    Ok((learner, Some(state)))
}

/// Before a fresh start in `out_dir`: removes an earlier run's checkpoints,
/// model snapshots and metrics (so that `latest`, pruning and a learning
/// curve only ever see this run's); returns how many checkpoints went.
pub fn clear_earlier_run(out_dir: &std::path::Path) -> std::io::Result<usize> {
    let root = out_dir.join("checkpoints");
    let mut removed = 0;
    if let Ok(entries) = std::fs::read_dir(&root) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("update-") {
                std::fs::remove_dir_all(e.path())?;
                removed += 1;
            } else if name == "latest" {
                std::fs::remove_file(e.path())?;
            }
        }
    }
    let models = out_dir.join("models");
    if let Ok(entries) = std::fs::read_dir(&models) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("update-") && name.ends_with(".onnx") {
                std::fs::remove_file(e.path())?;
            }
        }
    }
    let metrics = out_dir.join("metrics.jsonl");
    if metrics.exists() {
        std::fs::remove_file(metrics)?;
    }
    Ok(removed)
}

/// Running episode statistics (since the last update line).
#[derive(Default)]
struct EpisodeStats {
    total: u64,
    window: Vec<EpisodeDone>,
}

impl EpisodeStats {
    fn push(&mut self, e: EpisodeDone) {
        self.total += 1;
        self.window.push(e);
        let n = self.window.len();
        if n > 100 {
            self.window.drain(..n - 100);
        }
    }
    fn means(&self) -> (f64, f64, f64) {
        let n = self.window.len().max(1) as f64;
        let s = |f: &dyn Fn(&EpisodeDone) -> f64| self.window.iter().map(f).sum::<f64>() / n;
        (
            s(&|e| e.metrics.success as u8 as f64),
            s(&|e| e.metrics.spl as f64),
            s(&|e| e.reward as f64),
        )
    }
}

/// Makes the run directory (`trainer.out_dir`) and opens its
/// `metrics.jsonl` for appending. A fresh run first removes an earlier
/// run's checkpoints and metrics there, and says so.
fn open_run_dir(t: &TrainerConfig, fresh: bool) -> Result<std::fs::File, BusError> {
    let dir_err = |e: std::io::Error| {
        BusError::Service(format!("trainer.out_dir {}: {e}", t.out_dir.display()))
    };
    std::fs::create_dir_all(&t.out_dir).map_err(dir_err)?;
    if fresh {
        let removed = clear_earlier_run(&t.out_dir).map_err(dir_err)?;
        if removed > 0 {
            tracing::warn!(
                "starting over in {}: removed {removed} checkpoints and the metrics of an earlier run there",
                t.out_dir.display()
            );
        }
    }
    let metrics_path = t.out_dir.join("metrics.jsonl");
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&metrics_path)
        .map_err(|e| BusError::Service(format!("{}: {e}", metrics_path.display())))
}

/// Runs the trainer until its budget is spent or `shutdown` resolves.
pub async fn run(
    cfg: TrainerServiceConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), BusError> {
    // Checked before the learner is built, so a bad one fails at once.
    Keys::new(&cfg.bus.namespace).map_err(|e| BusError::Service(format!("bus.namespace: {e}")))?;
    let t = cfg.trainer.clone();
    let model_cfg = ModelConfig::preset(t.variant, t.preset).with_settings(&cfg.model);
    let iface = Interface::of(&model_cfg);
    let (learner, resumed) =
        tokio::task::block_in_place(|| build_learner(&cfg)).map_err(BusError::Service)?;
    let total_updates = learner.total_updates;
    let updates = learner.updates;
    let parameters = learner.net.parameter_count();
    let env_steps = resumed.as_ref().map_or(0, |s| s.env_steps);
    let episodes = EpisodeStats {
        total: resumed.as_ref().map_or(0, |s| s.episodes),
        window: vec![],
    };
    let steps = cfg.ppo.rollout_length as usize;
    let mut collector = Collector::new(
        iface.clone(),
        reward_spec(t.variant, t.exploration_coef),
        t.envs as usize,
        steps,
    );
    if t.sync {
        collector = collector.one_model_per_sequence();
    } else {
        collector = collector.learn_from_any_envs();
    }
    if updates >= total_updates {
        // Only an auto-resumed run gets here (build_learner refuses the rest).
        tracing::info!(
            "the run in {} is already done (update {updates} of {total_updates}, {env_steps} env steps); nothing to train",
            t.out_dir.display()
        );
        if t.exit_when_done {
            return Ok(());
        }
    }
    let metrics = open_run_dir(&t, resumed.is_none())?;

    // The learner thread: rollouts in, updated models out.
    let first_model = learner
        .net
        .export_onnx()
        .map_err(|e| BusError::Service(e.to_string()))?
        .bytes;
    let saving = Saving {
        checkpoints: t.out_dir.join("checkpoints"),
        every: t.checkpoint_every.max(1),
        keep: t.keep_checkpoints,
        models_every: t.keep_models_every,
        models: t.out_dir.join("models"),
        config: serde_json::to_value(&cfg).expect("config serialises"),
        total_steps: t.total_steps,
    };
    let learner = LearnerThread::spawn(learner, saving, env_steps)
        .map_err(|e| BusError::Service(format!("learner thread: {e}")))?;

    let telemetry = Telemetry::start("trainer", &cfg.run_id, &cfg.telemetry)
        .map_err(|e| BusError::Service(e.to_string()))?;
    let mut node = Node::open("trainer", &cfg.run_id, &cfg.bus)
        .await?
        .with_heartbeat(Duration::from_millis(cfg.status_period_ms));
    // The sims, mappers and policies must feed this model (docs/protocol.md,
    // "Agreement").
    let mut agreed = std::collections::BTreeMap::from([
        (
            Settings::CAMERA.to_string(),
            Settings::size(iface.image_size, iface.image_size),
        ),
        (Settings::VARIANT.to_string(), t.variant.to_string()),
    ]);
    if let Some((_, side)) = iface.map {
        agreed.insert(Settings::MAP.to_string(), Settings::size(side, side));
    }
    node.agree(agreed).await?;
    let keys = node.keys().clone();
    let obs_sub = node.subscribe(&keys.obs_all(), 8192).await?;
    let map_sub = node.subscribe(&keys.map_all(), 8192).await?;
    let act_sub = node.subscribe(&keys.action_all(), 8192).await?;
    let status_sub = node.subscribe(&keys.status("policy"), 64).await?;
    tracing::info!(
        "training {} ({} parameters) on {} envs × {steps} steps per update, {} updates for {} env steps; run directory {}",
        t.variant,
        parameters,
        t.envs,
        total_updates,
        t.total_steps,
        t.out_dir.display()
    );
    let tick = node.heartbeat();
    let mut trainer = TrainerService {
        publishing: Publishing {
            // Sync mode, a fresh run: the first model goes out once every
            // env's first observation is here (the sim re-sends it while it
            // waits), so the first rollout starts at every env's first step
            // whenever this trainer came up. A resumed run cannot wait for
            // that (the sim is mid episode) and publishes at once.
            first_published: !(t.sync && resumed.is_none()),
            current: (updates, first_model),
            rollout_steps: steps,
            // Tells this trainer start's models from a restarted one's
            // (sync mode): any value that differs between starts will do;
            // results never read it.
            publication: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64)
                ^ ((std::process::id() as u64) << 32),
            last_republish: Instant::now() - Duration::from_secs(60),
            starved_since: None,
        },
        t,
        node,
        telemetry,
        collector,
        episodes,
        learner,
        learning: Learning {
            busy: false,
            steps: 0,
            envs: 0,
            waits: PipelineWaits::new(Instant::now()),
        },
        progress: Progress {
            updates,
            total_updates,
            env_steps,
            metrics,
            started: Instant::now(),
            steps_at_last: (env_steps, Instant::now()),
            last_wait_note: Instant::now(),
        },
    };
    if trainer.publishing.first_published {
        trainer.publish_current().await?;
    }
    let inputs = Inputs::new()
        .with((*obs_sub).clone(), Input::Observation)
        .with((*map_sub).clone(), Input::Map)
        .with((*act_sub).clone(), Input::Action)
        .with((*status_sub).clone(), Input::PolicyStatus);
    // A rollout already complete (a resumed run's) goes to the learner
    // before the first event.
    let result = match trainer.hand_over_rollout().await {
        Ok(()) => events::run(&mut trainer, inputs, tick, shutdown)
            .await
            .map(|_| ()),
        Err(e) => Err(e),
    };
    let TrainerService {
        node,
        telemetry,
        learner,
        ..
    } = trainer;
    learner.stop();
    telemetry.close();
    drop((obs_sub, map_sub, act_sub, status_sub));
    node.close().await;
    result
}

/// What the trainer hears.
enum Input {
    /// A sim's observation (the reward and done of the step before it).
    Observation(zenoh::sample::Sample),
    /// A mapper's map of an observation.
    Map(zenoh::sample::Sample),
    /// A policy's action for an observation.
    Action(zenoh::sample::Sample),
    /// A policy's status (which weights it serves).
    PolicyStatus(zenoh::sample::Sample),
    /// The learner finished an update (or failed, or stopped).
    Update(Result<Updated, String>),
}

impl Service for TrainerService {
    type Input = Input;
    type Error = BusError;

    /// Each input in turn; after each, a complete rollout goes to the
    /// learner if it is free.
    async fn on_inputs(&mut self, inputs: Vec<Input>) -> Result<Flow, BusError> {
        for input in inputs {
            let flow = match input {
                Input::Observation(s) => self.on_observation(&s).await?,
                Input::Map(s) => {
                    self.on_map(&s);
                    Flow::Go
                }
                Input::Action(s) => {
                    self.on_action(&s);
                    Flow::Go
                }
                Input::PolicyStatus(s) => self.on_policy_status(&s).await?,
                Input::Update(done) => self.on_update(done).await?,
            };
            if flow == Flow::Stop {
                return Ok(Flow::Stop);
            }
            self.hand_over_rollout().await?;
        }
        Ok(Flow::Go)
    }

    async fn on_heartbeat(&mut self) -> Result<Flow, BusError> {
        let flow = self.send_status().await?;
        if flow == Flow::Go {
            self.hand_over_rollout().await?;
        }
        Ok(flow)
    }

    fn own_event(&mut self) -> impl std::future::Future<Output = Input> {
        let learner = &self.learner;
        async move { Input::Update(learner.finished().await) }
    }
}

/// The trainer's state between events: the rollout being collected, the
/// learner thread, the model the policy should serve, and the run's
/// counts. Its methods are the loop's events; the PPO path reads
/// collect (`on_observation`, `on_map`, `on_action`) → learn
/// (`hand_over_rollout`; GAE and the update run on the learner thread,
/// `learner.rs` and `ppo.rs`) → publish and log (`on_update`).
struct TrainerService {
    t: TrainerConfig,
    node: Node,
    telemetry: Telemetry,
    collector: Collector,
    episodes: EpisodeStats,
    learner: LearnerThread,
    /// The rollout the learner thread has, and where either side waited.
    learning: Learning,
    /// The model the policy should serve, and when it went out.
    publishing: Publishing,
    /// The run's counts and its metrics file.
    progress: Progress,
}

/// The learner thread's side of the pipeline.
struct Learning {
    /// The learner thread has a rollout.
    busy: bool,
    /// Env steps of the rollout the learner has, and its envs.
    steps: u64,
    envs: usize,
    waits: PipelineWaits,
}

/// The model the policy should serve and how it is paced out: the
/// republication when the policy lags, and in sync mode the schedule.
struct Publishing {
    /// (weights version, ONNX).
    current: (u64, Vec<u8>),
    /// Steps of each env in one rollout (`ppo.rollout_length`), which a
    /// sync schedule gives the policy.
    rollout_steps: usize,
    /// The sync schedule's publication id (see [`SyncSchedule`]).
    publication: u64,
    first_published: bool,
    last_republish: Instant,
    /// Sync mode: since when the policy holds every env with no rollout
    /// complete.
    starved_since: Option<Instant>,
}

/// The run's counts, for the budget, the status and `metrics.jsonl`.
struct Progress {
    updates: u64,
    total_updates: u64,
    env_steps: u64,
    /// `metrics.jsonl`, one line per update.
    metrics: std::fs::File,
    started: Instant,
    /// (env steps, when) at the last update, for the rate.
    steps_at_last: (u64, Instant),
    /// When "waiting for data" was last logged.
    last_wait_note: Instant,
}

/// Where the learner and the rollouts wait for each other: the learner
/// thread idle (no complete rollout to learn from) and a complete rollout
/// held back (the learner still busy with the one before). Cumulative;
/// in metrics.jsonl (`learner_idle_seconds`, `rollout_wait_seconds`) and
/// the heartbeat's counters (`learner_idle_ms`, `rollout_wait_ms`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineWaits {
    /// Since when the learner has had nothing to do; `None` while it has a
    /// rollout.
    idle_since: Option<Instant>,
    /// Since when a complete rollout has waited for the busy learner.
    ready_since: Option<Instant>,
    idle: Duration,
    held: Duration,
}

impl PipelineWaits {
    /// A learner idle from `now` on.
    pub fn new(now: Instant) -> PipelineWaits {
        PipelineWaits {
            idle_since: Some(now),
            ready_since: None,
            idle: Duration::ZERO,
            held: Duration::ZERO,
        }
    }

    /// A complete rollout is there while the learner is busy (called on
    /// every event; the first call starts the wait).
    pub fn rollout_ready_while_busy(&mut self, now: Instant) {
        self.ready_since.get_or_insert(now);
    }

    /// The learner takes a rollout: its idle spell and the rollout's wait end.
    pub fn handed_over(&mut self, now: Instant) {
        if let Some(t) = self.idle_since.take() {
            self.idle += now.saturating_duration_since(t);
        }
        if let Some(t) = self.ready_since.take() {
            self.held += now.saturating_duration_since(t);
        }
    }

    /// The learner finished an update: idle from `now` on.
    pub fn update_done(&mut self, now: Instant) {
        self.idle_since.get_or_insert(now);
    }

    /// (learner idle, rollouts held) up to `now`, spells still open included.
    pub fn totals(&self, now: Instant) -> (Duration, Duration) {
        let open = |since: Option<Instant>| {
            since.map_or(Duration::ZERO, |t| now.saturating_duration_since(t))
        };
        (
            self.idle + open(self.idle_since),
            self.held + open(self.ready_since),
        )
    }
}

impl TrainerService {
    /// Publishes the current model; in sync mode with its schedule.
    async fn publish_current(&self) -> Result<(), BusError> {
        let (version, model) = (&self.publishing.current.0, &self.publishing.current.1);
        let msg = WeightsMsg {
            version: PROTOCOL_VERSION,
            run_id: self.node.run_id().to_string(),
            weights_version: *version,
            variant: self.t.variant.name().to_string(),
            model: model.clone(),
            sha256: sha256_hex(model),
            sync: self.t.sync.then_some(SyncSchedule {
                steps: self.publishing.rollout_steps as u32,
                publication: self.publishing.publication,
            }),
        };
        self.node.put(&self.node.keys().weights(), &msg).await
    }

    /// Hands a complete rollout to the learner thread, when it is idle
    /// and budget is left (before each event).
    async fn hand_over_rollout(&mut self) -> Result<(), BusError> {
        if self.learning.busy {
            if self.collector.rollout_ready() {
                self.learning.waits.rollout_ready_while_busy(Instant::now());
            }
            return Ok(());
        }
        if self.budget_spent() {
            return Ok(());
        }
        let Some(r) = self.collector.take_rollout(Device::Cpu) else {
            return Ok(());
        };
        self.learning.waits.handed_over(Instant::now());
        self.learning.busy = true;
        self.learning.steps = (r.steps * r.envs) as u64;
        self.learning.envs = r.envs;
        if !self.learner.submit(r, self.episodes.total).await {
            return Err(BusError::Service("the learner thread stopped".into()));
        }
        Ok(())
    }

    /// Files an observation; in sync mode the first model goes out once
    /// every env is at an episode start.
    async fn on_observation(&mut self, s: &zenoh::sample::Sample) -> Result<Flow, BusError> {
        match decode::<Observation>(&s.payload().to_bytes()) {
            Ok(o) => match self.collector.observation(&o) {
                Ok(Some(e)) => self.episodes.push(e),
                Ok(None) => {}
                Err(e) => self.node.reject("obs/unusable", &e),
            },
            Err(e) => self.node.reject(&format!("obs/{}", e.kind()), &e),
        }
        if !self.publishing.first_published && self.collector.every_env_at_a_start() {
            tracing::info!("synchronous weights (trainer.sync): every env is at an episode start; publishing the first model");
            self.publish_current().await?;
            self.publishing.first_published = true;
        }
        Ok(Flow::Go)
    }

    /// Files a map.
    fn on_map(&mut self, s: &zenoh::sample::Sample) {
        match decode::<MapMsg>(&s.payload().to_bytes()) {
            Ok(m) => {
                if let Err(e) = self.collector.map(&m) {
                    self.node.reject("map/unusable", &e);
                }
            }
            Err(e) => self.node.reject(&format!("map/{}", e.kind()), &e),
        }
    }

    /// Files an action (with its log-probability and value).
    fn on_action(&mut self, s: &zenoh::sample::Sample) {
        match decode::<ActionMsg>(&s.payload().to_bytes()) {
            Ok(a) => {
                if let Err(e) = self.collector.action(&a) {
                    self.node.reject("action/unusable", &e);
                }
            }
            Err(e) => self.node.reject(&format!("action/{}", e.kind()), &e),
        }
    }

    /// Publishes the model again when the policy's status shows it serves
    /// an older one, or (sync mode) when the policy is starved.
    async fn on_policy_status(&mut self, s: &zenoh::sample::Sample) -> Result<Flow, BusError> {
        let Some(policy) = decode::<Status>(&s.payload().to_bytes())
            .ok()
            .and_then(|st| st.serving)
        else {
            return Ok(Flow::Go);
        };
        let serving = policy.weights_version;
        let (awaiting, schedules) = policy
            .sync
            .map_or((false, 0), |s| (s.awaiting, s.schedules_accepted));
        // Sync mode: a policy that holds every env while this trainer has
        // no rollout to learn from is starved. If it never got a model of
        // this start (it came up after the first publication), the same one
        // again will do (a republication is never served twice). If it has
        // served its rollout and the trainer still lacks steps (a lost
        // message, or this is a restarted trainer) for 5 s, the model goes
        // out again under a new publication id, to serve one more rollout.
        // (Between a policy's last action of a rollout and the update the
        // trainer starts, it is starved for milliseconds only.)
        let starved = self.t.sync
            && self.publishing.first_published
            && !self.learning.busy
            && awaiting
            && !self.collector.rollout_ready();
        if !starved {
            self.publishing.starved_since = None;
        } else if schedules > 0 {
            let since = *self
                .publishing
                .starved_since
                .get_or_insert_with(Instant::now);
            if since.elapsed() > SYNC_STARVED {
                self.publishing.publication = self.publishing.publication.wrapping_add(1);
                tracing::warn!("the policy holds every env and no rollout is complete for {SYNC_STARVED:?} (a lost message, or a restarted trainer): publishing version {} for one more rollout", self.publishing.current.0);
                self.publish_current().await?;
                self.publishing.starved_since = None;
                self.publishing.last_republish = Instant::now();
            }
        }
        let never_got = starved && schedules == 0;
        if self.publishing.first_published
            && (serving < self.publishing.current.0 || never_got)
            && self.publishing.last_republish.elapsed() > Duration::from_secs(2)
        {
            tracing::info!(
                "the policy serves version {serving}; publishing version {} again",
                self.publishing.current.0
            );
            self.publish_current().await?;
            self.publishing.last_republish = Instant::now();
        }
        Ok(Flow::Go)
    }

    /// An update finished: publish the new model, log the update (metrics
    /// file, Rerun, the log line), and stop when the budget is spent.
    async fn on_update(&mut self, done: Result<Updated, String>) -> Result<Flow, BusError> {
        self.learning.busy = false;
        self.learning.waits.update_done(Instant::now());
        let u = done.map_err(BusError::Service)?;
        let (learner_idle, rollout_wait) = self.learning.waits.totals(Instant::now());
        self.progress.updates = u.stats.update;
        self.progress.env_steps += self.learning.steps;
        self.publishing.current = (self.progress.updates, u.model);
        self.publish_current().await?;
        let (updates, env_steps) = (self.progress.updates, self.progress.env_steps);
        let (success, spl, reward) = self.episodes.means();
        let rate = (env_steps - self.progress.steps_at_last.0) as f64
            / self
                .progress
                .steps_at_last
                .1
                .elapsed()
                .as_secs_f64()
                .max(1e-9);
        self.progress.steps_at_last = (env_steps, Instant::now());
        let st = &u.stats;
        let line = serde_json::json!({
            "update": updates,
            "env_steps": env_steps,
            // The envs this update learned from (replicas come and go).
            "rollout_envs": self.learning.envs,
            "seconds": self.progress.started.elapsed().as_secs_f64(),
            "steps_per_second": rate,
            "update_seconds": u.seconds,
            // Cumulative over this start of the trainer (PipelineWaits).
            "learner_idle_seconds": learner_idle.as_secs_f64(),
            "rollout_wait_seconds": rollout_wait.as_secs_f64(),
            "episodes": self.episodes.total,
            "success": success,
            "spl": spl,
            "episode_reward": reward,
            "policy_loss": st.policy_loss,
            "value_loss": st.value_loss,
            "entropy": st.entropy,
            "approx_kl": st.approx_kl,
            "clip_fraction": st.clip_fraction,
            "grad_norm": st.grad_norm,
            // Per branch (ppo::ParamGroup), before clipping; null for a
            // branch the variant lacks (rgbd: map, fusion), and for `other`
            // while every parameter has a branch.
            "grad_norm_visual": st.grad_norm_groups.visual,
            "grad_norm_map": st.grad_norm_groups.map,
            "grad_norm_fusion": st.grad_norm_groups.fusion,
            "grad_norm_recurrent": st.grad_norm_groups.recurrent,
            "grad_norm_heads": st.grad_norm_groups.heads,
            "grad_norm_other": st.grad_norm_groups.other,
            "explained_variance": st.explained_variance,
            "learning_rate": st.learning_rate,
            "weights_version": updates,
        });
        let _ = writeln!(self.progress.metrics, "{line}");
        let _ = self.progress.metrics.flush();
        let scalars = [
            ("loss/policy", st.policy_loss as f64),
            ("loss/value", st.value_loss as f64),
            ("entropy", st.entropy as f64),
            ("approx_kl", st.approx_kl as f64),
            ("learning_rate", st.learning_rate as f64),
            ("steps_per_s", rate),
            ("episode/success", success),
            ("episode/spl", spl),
            ("reward", reward),
        ];
        self.telemetry
            .log(move |l| entities::log_trainer(l, updates, env_steps, &scalars));
        tracing::info!(
            "update {updates}/{} | {env_steps} steps | {rate:.0} steps/s | episodes {} | success {success:.2} SPL {spl:.2} reward {reward:.2} | loss π {:.3} v {:.3} H {:.3} kl {:.4} | {:.1}s{}",
            self.progress.total_updates, self.episodes.total, st.policy_loss, st.value_loss, st.entropy, st.approx_kl, u.seconds,
            u.checkpoint.as_ref().map(|c| format!(" | {}", c.display())).unwrap_or_default()
        );
        if self.budget_spent() && self.t.exit_when_done {
            tracing::info!("budget of {} env steps spent: done", self.t.total_steps);
            return Ok(Flow::Stop);
        }
        Ok(Flow::Go)
    }

    /// Whether the run has learned from `trainer.total_steps` env steps
    /// (or done its updates: with envs coming and going a rollout may hold
    /// more or fewer steps than `trainer.envs` of them).
    fn budget_spent(&self) -> bool {
        self.progress.env_steps >= self.t.total_steps
    }

    /// The status heartbeat, with the run's counts.
    async fn send_status(&mut self) -> Result<Flow, BusError> {
        self.collector
            .retire_silent(Instant::now(), Duration::from_millis(self.t.env_silence_ms));
        let (have, need) = self.collector.progress();
        if !self.learning.busy
            && have == 0
            && self.progress.last_wait_note.elapsed() > Duration::from_secs(10)
        {
            tracing::info!("waiting for data: no complete transition yet from {} (are the sim and a learning policy running?)", self.node.keys().obs_all());
            self.progress.last_wait_note = Instant::now();
        }
        let (state, doing) = if self.learning.busy {
            (ServiceState::Running, "updating")
        } else if have == 0 {
            (ServiceState::Waiting, "waiting for steps")
        } else {
            (ServiceState::Running, "collecting")
        };
        let (updates, total) = (self.progress.updates, self.progress.total_updates);
        let detail = format!("{doing}: update {updates}/{total}, rollout {have}/{need} steps");
        let mut status = self.node.status(state, detail);
        let counters = &mut status.counters;
        self.telemetry.count_into(counters);
        counters.insert("updates".into(), updates);
        counters.insert("total_updates".into(), total);
        counters.insert("env_steps".into(), self.progress.env_steps);
        counters.insert("total_steps".into(), self.t.total_steps);
        counters.insert("episodes".into(), self.episodes.total);
        counters.insert("weights_version".into(), self.publishing.current.0);
        counters.insert("transitions".into(), self.collector.transitions);
        let (learner_idle, rollout_wait) = self.learning.waits.totals(Instant::now());
        counters.insert("learner_idle_ms".into(), learner_idle.as_millis() as u64);
        counters.insert("rollout_wait_ms".into(), rollout_wait.as_millis() as u64);
        // Steps of the rollout being collected (all envs), not yet learned from.
        counters.insert("rollout_steps".into(), have as u64);
        // Why messages or steps went unused (gaps, restarted sims).
        for (k, v) in &self.collector.skipped {
            counters.insert(format!("skipped/{k}"), *v);
        }
        self.node.send_status(&status).await?;
        Ok(Flow::Go)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::save_model_snapshot;
    use std::path::Path;

    /// A run of `updates` updates of 2 envs × 8 steps in `out`.
    fn config(out: &Path, variant: Variant, updates: u64) -> TrainerServiceConfig {
        let mut c = TrainerServiceConfig::default();
        c.trainer.variant = variant;
        c.trainer.envs = 2;
        c.trainer.total_steps = updates * 16;
        c.trainer.out_dir = out.to_path_buf();
        c.ppo.rollout_length = 8;
        c.ppo.minibatches = 1;
        c
    }

    /// Saves `learner` as if it had reached update `at`.
    fn checkpoint_at(out: &Path, learner: &mut Learner, at: u64) {
        learner.updates = at;
        let state = CheckpointState {
            updates: at,
            total_updates: learner.total_updates,
            adam_step: learner.adam.step,
            seed: learner.seed,
            env_steps: at * 16,
            episodes: 3,
            weights_version: at,
            model: learner.net.config().clone(),
            config: serde_json::json!({}),
        };
        checkpoint::save(&out.join("checkpoints"), learner, &state, b"onnx").unwrap();
    }

    #[test]
    fn a_restarted_trainer_continues_from_the_newest_checkpoint_in_its_run_directory() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = config(dir.path(), Variant::Rgbd, 5);
        let (mut learner, state) = build_learner(&cfg).unwrap();
        assert!(
            state.is_none(),
            "nothing to resume in an empty run directory"
        );
        assert_eq!(learner.updates, 0);
        checkpoint_at(dir.path(), &mut learner, 1);
        checkpoint_at(dir.path(), &mut learner, 2);

        // Restarted with the same configuration: on from update 2.
        let (again, state) = build_learner(&cfg).unwrap();
        assert_eq!(state.map(|s| (s.updates, s.env_steps)), Some((2, 32)));
        assert_eq!(again.updates, 2);
        assert_eq!(again.total_updates, 5);
        assert_eq!(
            resume_point(&cfg.trainer).unwrap(),
            Some((dir.path().join("checkpoints/update-000002"), true))
        );

        // auto_resume = false starts over, and the earlier run is cleared.
        cfg.trainer.auto_resume = false;
        let (fresh, state) = build_learner(&cfg).unwrap();
        assert!(state.is_none());
        assert_eq!(fresh.updates, 0);
        std::fs::write(dir.path().join("metrics.jsonl"), "{}\n").unwrap();
        let snapshot = save_model_snapshot(&dir.path().join("models"), 2, b"onnx").unwrap();
        assert_eq!(snapshot, dir.path().join("models/update-000002.onnx"));
        assert_eq!(std::fs::read(&snapshot).unwrap(), b"onnx");
        assert_eq!(clear_earlier_run(dir.path()).unwrap(), 2);
        assert!(!dir.path().join("checkpoints/latest").exists());
        assert!(!dir.path().join("metrics.jsonl").exists());
        assert!(
            !snapshot.exists(),
            "an earlier run's model snapshots go too"
        );
        assert_eq!(clear_earlier_run(dir.path()).unwrap(), 0);
    }

    #[test]
    fn a_done_run_is_no_error_when_found_but_is_when_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = config(dir.path(), Variant::Rgbd, 2);
        let (mut learner, _) = build_learner(&cfg).unwrap();
        checkpoint_at(dir.path(), &mut learner, 2);
        let (done, state) = build_learner(&cfg).unwrap();
        assert_eq!(state.unwrap().updates, 2);
        assert!(done.updates >= done.total_updates, "nothing left to train");
        cfg.trainer.resume = Some(dir.path().to_path_buf());
        let err = build_learner(&cfg).err().unwrap();
        assert!(err.contains("whole budget"), "{err}");
    }

    #[test]
    fn a_run_directory_this_run_cannot_continue_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let mast = config(dir.path(), Variant::Mast, 4);
        let (mut learner, _) = build_learner(&mast).unwrap();
        checkpoint_at(dir.path(), &mut learner, 1);
        // Another variant in the same directory.
        let err = build_learner(&config(dir.path(), Variant::Rgbd, 4))
            .err()
            .unwrap();
        assert!(
            err.contains("mast network") && err.contains("auto_resume = false"),
            "{err}"
        );
        // A `latest` that names nothing.
        std::fs::write(dir.path().join("checkpoints/latest"), "update-000009").unwrap();
        let err = build_learner(&mast).err().unwrap();
        assert!(err.contains("checkpoints/latest"), "{err}");
    }

    #[test]
    fn pipeline_waits_add_up_idle_spells_and_held_rollouts() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut w = PipelineWaits::new(t0);
        // Idle 0–100 ms (the first rollout being collected), then busy.
        w.handed_over(ms(100));
        // A rollout is complete at 150 ms and on every event after it,
        // while the learner still works: one wait, from its first report.
        w.rollout_ready_while_busy(ms(150));
        w.rollout_ready_while_busy(ms(180));
        assert_eq!(
            w.totals(ms(190)),
            (Duration::from_millis(100), Duration::from_millis(40))
        );
        w.update_done(ms(200));
        w.handed_over(ms(200));
        // Busy again at once; done at 300, idle until read at 350.
        w.update_done(ms(300));
        assert_eq!(
            w.totals(ms(350)),
            (Duration::from_millis(150), Duration::from_millis(50))
        );
    }
}
