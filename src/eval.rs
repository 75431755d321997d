//! `mast eval`: scores agents on held-out episodes and reports Success, SPL
//! and soft-SPL as mean ± standard deviation over seeds, as a table and as
//! JSON.
//!
//! Each (agent row, seed) is one bring-up of the system with the launcher's
//! machinery ([`launcher::start`]): its own loopback router on a free port,
//! its own namespace and run id, the sim plus the policy (learned model or
//! baseline, with the mapper for the learned model) or the oracle. The sim
//! plays env `e`'s `k`-th episode as dataset episode
//! `g = episode_offset + k·envs + e`, so collecting, from each env, the
//! finished episodes with `k < ceil((N − e)/envs)` scores exactly the dataset
//! episodes `episode_offset .. episode_offset + N`, whichever agent acts and
//! however fast it is: every row is scored on the same episodes. Seed `s`
//! (0-based) sets `policy.seed = s` and, unless `--fixed-episodes`, shifts
//! `sim.episode_offset` by `s·N`, so seeds differ in the policy's draws and
//! in the episodes. See docs/evaluation.md.

use crate::launcher::{self, System, UpOptions};
use crate::run::RunDescription;
use mast_bus::CommonArgs;
use mast_msgs::{decode, EpisodeEnd, Keys, Status};
use serde::ser::{SerializeStruct, Serializer};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The rows `mast eval` can score, in their default order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Agent {
    /// The ONNX model of `--model`, run by `mast-policy` (`policy.agent = learned`).
    Model,
    /// `mast-policy`'s uniform random baseline.
    Random,
    /// `mast-policy`'s always-MOVE_FORWARD baseline.
    ForwardOnly,
    /// `mast-policy`'s goal follower (GPS + compass, STOP within 0.2 m).
    GoalFollower,
    /// `mast oracle`: the geodesic shortest path, in the policy's place.
    Oracle,
}

impl Agent {
    /// Every row, in the default order.
    pub const ALL: [Agent; 5] = [
        Agent::Model,
        Agent::Random,
        Agent::ForwardOnly,
        Agent::GoalFollower,
        Agent::Oracle,
    ];

    /// The name used by `--agents`, in the table and in the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Agent::Model => "model",
            Agent::Random => "random",
            Agent::ForwardOnly => "forward-only",
            Agent::GoalFollower => "goal-follower",
            Agent::Oracle => "oracle",
        }
    }

    /// Parses an `--agents` entry.
    pub fn parse(name: &str) -> anyhow::Result<Agent> {
        Agent::ALL
            .into_iter()
            .find(|a| a.name() == name)
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "--agents {name}: unknown agent (known: {})",
                    Agent::ALL.map(Agent::name).join(", ")
                )
            })
    }

    /// The `policy.agent` setting of this row; `None` for the oracle, which
    /// replaces the policy service.
    fn policy_agent(self) -> Option<&'static str> {
        match self {
            Agent::Model => Some("learned"),
            Agent::Random => Some("random"),
            Agent::ForwardOnly => Some("forward-only"),
            Agent::GoalFollower => Some("goal-follower"),
            Agent::Oracle => None,
        }
    }
}

/// In the JSON an agent is its [`Agent::name`].
impl Serialize for Agent {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

/// Settings `mast eval` sets itself for every bring-up; `--set` may not
/// override them (the flag to use instead is named).
const MANAGED: [(&str, &str); 8] = [
    ("run_id", "each bring-up gets its own run id"),
    ("bus.namespace", "use --namespace"),
    ("sim.split", "use --split"),
    ("sim.num_envs", "use --envs"),
    ("policy.agent", "use --agents"),
    ("policy.model", "use --model"),
    ("policy.seed", "use --seeds"),
    ("policy.deterministic", "use --deterministic"),
];

/// Whether `mast eval` sets `key` itself: then what to use instead.
pub fn managed_key(key: &str) -> Option<&'static str> {
    MANAGED.iter().find(|(k, _)| *k == key).map(|(_, i)| *i)
}

/// The arguments of `mast eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// ONNX model to score (the `model` row); without it only the baselines
    /// and the oracle are scored.
    #[arg(long, value_name = "FILE.onnx")]
    pub model: Option<PathBuf>,
    /// Dataset split the episodes come from: train, val or test.
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Episodes scored per agent and seed.
    #[arg(long, default_value_t = 20)]
    pub episodes: u64,
    /// Seeds per agent: seed s sets `policy.seed = s` and, unless
    /// --fixed-episodes, plays the next N episodes of the split.
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// Environments the sim runs side by side (at most --episodes are used).
    #[arg(long, default_value_t = 2)]
    pub envs: u32,
    /// Rows to score, comma-separated: model, random, forward-only,
    /// goal-follower, oracle [default: model (with --model), random,
    /// forward-only, goal-follower, oracle].
    #[arg(long, value_delimiter = ',')]
    pub agents: Vec<String>,
    /// The learned model takes its most likely action instead of sampling.
    #[arg(long)]
    pub deterministic: bool,
    /// Every seed plays the same episodes (only the policy's seed varies).
    #[arg(long)]
    pub fixed_episodes: bool,
    /// Also write the results as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Configuration file passed to every service.
    #[arg(long, env = "MAST_CONFIG")]
    pub config: Option<PathBuf>,
    /// Setting passed to every service as `--set KEY=VALUE` (repeatable),
    /// e.g. `sim.task.max_steps=200`; `sim.episode_offset` is the first
    /// episode of seed 0.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Key-expression namespace; each bring-up runs under
    /// `NAMESPACE/eval/AGENT/sSEED`.
    #[arg(long, default_value = "mast")]
    pub namespace: String,
    /// Give up when the sim has taken no step for this many seconds.
    #[arg(long, default_value_t = 120, value_name = "SECONDS")]
    pub stall_timeout: u64,
    /// Stream the services' info logs (default: warnings and errors only).
    #[arg(long)]
    pub verbose: bool,
}

/// The `[sim]` keys `mast eval` reads from the configuration the services
/// will see (file, environment, `--set`); everything else is ignored here.
#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
struct SimView {
    episode_offset: u64,
}

/// The part of a service configuration `mast eval` reads.
#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
struct ConfigView {
    sim: SimView,
}

/// A checked evaluation: what runs, on which episodes.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Rows, in the order given (or the default order).
    pub rows: Vec<Agent>,
    /// The model file as given on the command line.
    pub model: Option<PathBuf>,
    /// The model file as an absolute path (what the policy is given).
    model_abs: Option<PathBuf>,
    pub split: String,
    pub episodes: u64,
    pub seeds: u64,
    /// Envs actually run: `--envs`, at most `--episodes`.
    pub envs: u32,
    /// `sim.episode_offset` of the configuration: seed 0's first episode.
    pub base_offset: u64,
    pub deterministic: bool,
    pub fixed_episodes: bool,
    pub namespace: String,
    pub stall_timeout: Duration,
    config: Option<PathBuf>,
    set: Vec<String>,
}

/// Checks the arguments (agents, counts, files, settings, service binaries)
/// before anything starts.
pub fn plan(args: &EvalArgs) -> anyhow::Result<Plan> {
    anyhow::ensure!(
        args.episodes > 0,
        "--episodes 0: score at least one episode"
    );
    anyhow::ensure!(args.seeds > 0, "--seeds 0: run at least one seed");
    anyhow::ensure!(args.envs > 0, "--envs 0: run at least one env");
    anyhow::ensure!(
        args.stall_timeout > 0,
        "--stall-timeout 0: wait at least a second for the sim's next step"
    );
    anyhow::ensure!(
        ["train", "val", "test"].contains(&args.split.as_str()),
        "--split {}: unknown split (expected train, val or test)",
        args.split
    );
    Keys::new(&args.namespace).map_err(|e| anyhow::anyhow!("--namespace: {e}"))?;

    let rows: Vec<Agent> = if args.agents.is_empty() {
        Agent::ALL
            .into_iter()
            .filter(|&a| a != Agent::Model || args.model.is_some())
            .collect()
    } else {
        let mut rows = Vec::new();
        for name in &args.agents {
            let a = Agent::parse(name.trim())?;
            anyhow::ensure!(!rows.contains(&a), "--agents: {} is listed twice", a.name());
            rows.push(a);
        }
        rows
    };
    let model_abs = match &args.model {
        Some(m) => {
            anyhow::ensure!(m.is_file(), "--model {}: no such file", m.display());
            Some(
                std::fs::canonicalize(m)
                    .map_err(|e| anyhow::anyhow!("--model {}: {e}", m.display()))?,
            )
        }
        None => {
            anyhow::ensure!(
                !rows.contains(&Agent::Model),
                "--agents model: needs --model FILE.onnx"
            );
            None
        }
    };
    if let Some(c) = &args.config {
        anyhow::ensure!(c.is_file(), "--config {}: no such file", c.display());
    }
    if let Some(j) = &args.json {
        let dir = j
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        anyhow::ensure!(
            dir.is_dir(),
            "--json {}: directory {} does not exist",
            j.display(),
            dir.display()
        );
    }
    for kv in &args.set {
        let key = kv
            .split_once('=')
            .map(|(k, _)| k.trim())
            .filter(|k| !k.is_empty())
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "--set {kv:?}: expected KEY=VALUE, e.g. --set sim.task.max_steps=200"
                )
            })?;
        if let Some(instead) = managed_key(key) {
            anyhow::bail!("--set {key}: mast eval sets it itself ({instead})");
        }
    }
    let view: ConfigView = mast_bus::config::load(&CommonArgs {
        config: args.config.clone(),
        set: args.set.clone(),
        ..CommonArgs::default()
    })?;

    let dir = launcher::service_dir()?;
    let mut needed = vec!["sim"];
    if rows.iter().any(|&a| a != Agent::Oracle) {
        needed.push("policy");
    }
    if rows.contains(&Agent::Model) {
        needed.push("mapper");
    }
    for name in needed {
        anyhow::ensure!(
            launcher::service_binary(&dir, name).is_some(),
            "mast eval needs mast-{name} next to mast in {}: build the workspace \
             (cargo build --release --workspace)",
            dir.display()
        );
    }
    Ok(Plan {
        rows,
        model: args.model.clone(),
        model_abs,
        split: args.split.clone(),
        episodes: args.episodes,
        seeds: args.seeds,
        envs: args
            .envs
            .min(u32::try_from(args.episodes).unwrap_or(u32::MAX)),
        base_offset: view.sim.episode_offset,
        deterministic: args.deterministic,
        fixed_episodes: args.fixed_episodes,
        namespace: args.namespace.clone(),
        stall_timeout: Duration::from_secs(args.stall_timeout),
        config: args.config.clone(),
        set: args.set.clone(),
    })
}

/// How many of its first episodes env `env` of `envs` contributes so that
/// the envs together play dataset episodes `0 .. episodes` (relative to the
/// offset): those with `k·envs + env < episodes`, i.e. `ceil((episodes −
/// env)/envs)`, or 0 for an env at or beyond `episodes`.
pub fn quota(episodes: u64, envs: u32, env: u32) -> u64 {
    let (env, envs) = (u64::from(env), u64::from(envs.max(1)));
    if env >= episodes {
        0
    } else {
        (episodes - env).div_ceil(envs)
    }
}

/// Mean and (sample) standard deviation of per-seed values. Fields are
/// serialized in declaration order (`values` as `per_seed`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stat {
    pub mean: f64,
    /// Sample standard deviation (divisor n − 1); `None` (JSON `null`) for
    /// one value, where it is undefined.
    pub std: Option<f64>,
    /// The per-seed values, in seed order.
    #[serde(rename = "per_seed")]
    pub values: Vec<f64>,
}

impl Stat {
    /// The statistics of `values`; `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Stat> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let std = (n > 1).then(|| {
            let ss: f64 = values.iter().map(|v| (v - mean).powi(2)).sum();
            (ss / (n - 1) as f64).sqrt()
        });
        Some(Stat {
            mean,
            std,
            values: values.to_vec(),
        })
    }

    /// The table cell: `0.85 ± 0.03`, or `0.85` with one seed.
    pub fn cell(&self) -> String {
        match self.std {
            Some(s) => format!("{:.2} ± {:.2}", self.mean, s),
            None => format!("{:.2}", self.mean),
        }
    }
}

/// One scored episode, as the sim reported it (the f32 metrics go to JSON
/// in their shortest f32 form).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeScore {
    /// Dataset episode number `g` of the sim's schedule (offset included).
    pub dataset_index: u64,
    pub env: u32,
    /// The env's episode counter `k` (the header's `episode_id`).
    pub env_episode: u64,
    pub split: String,
    pub house: u32,
    /// Episode index within the house.
    pub index: u32,
    pub success: bool,
    pub spl: f32,
    pub soft_spl: f32,
    pub distance_to_goal: f32,
    pub geodesic_distance: f32,
    pub path_length: f32,
    pub steps: u32,
    pub collisions: u32,
}

/// One bring-up: an agent on one seed's episodes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedRun {
    pub seed: u64,
    /// `sim.episode_offset` of this bring-up.
    pub episode_offset: u64,
    pub run_id: String,
    pub namespace: String,
    pub success: f64,
    pub spl: f64,
    pub soft_spl: f64,
    /// In dataset order.
    pub episodes: Vec<EpisodeScore>,
}

impl SeedRun {
    fn new(
        seed: u64,
        episode_offset: u64,
        run_id: String,
        namespace: String,
        episodes: Vec<EpisodeScore>,
    ) -> SeedRun {
        let n = episodes.len().max(1) as f64;
        let avg = |f: &dyn Fn(&EpisodeScore) -> f64| episodes.iter().map(f).sum::<f64>() / n;
        SeedRun {
            seed,
            episode_offset,
            run_id,
            namespace,
            success: avg(&|e| f64::from(u8::from(e.success))),
            spl: avg(&|e| f64::from(e.spl)),
            soft_spl: avg(&|e| f64::from(e.soft_spl)),
            episodes,
        }
    }
}

/// One row of the table: an agent over every seed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RowResult {
    pub agent: Agent,
    /// What the table shows: the agent's name, with the model's file name.
    pub label: String,
    pub success: Stat,
    pub spl: Stat,
    pub soft_spl: Stat,
    pub runs: Vec<SeedRun>,
}

impl RowResult {
    /// Aggregates the runs of one agent (at least one run).
    pub fn new(agent: Agent, label: String, runs: Vec<SeedRun>) -> RowResult {
        let stat = |f: fn(&SeedRun) -> f64| {
            Stat::of(&runs.iter().map(f).collect::<Vec<_>>()).expect("a row has at least one run")
        };
        RowResult {
            agent,
            label,
            success: stat(|r| r.success),
            spl: stat(|r| r.spl),
            soft_spl: stat(|r| r.soft_spl),
            runs,
        }
    }
}

/// Everything an evaluation measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub split: String,
    pub episodes_per_seed: u64,
    pub envs: u32,
    pub seeds: Vec<u64>,
    pub deterministic: bool,
    pub fixed_episodes: bool,
    /// The model file as given.
    pub model: Option<String>,
    pub rows: Vec<RowResult>,
}

impl Report {
    /// The table: one row per agent, `mean ± std` over seeds.
    pub fn table(&self) -> String {
        let head = ["agent", "success", "SPL", "soft-SPL", "episodes"];
        let lines: Vec<[String; 5]> = self
            .rows
            .iter()
            .map(|r| {
                [
                    r.label.clone(),
                    r.success.cell(),
                    r.spl.cell(),
                    r.soft_spl.cell(),
                    format!("{}×{}", self.episodes_per_seed, self.seeds.len()),
                ]
            })
            .collect();
        let width = |i: usize| {
            lines
                .iter()
                .map(|l| l[i].chars().count())
                .chain([head[i].chars().count()])
                .max()
                .unwrap_or(0)
        };
        let widths: Vec<usize> = (0..head.len()).map(width).collect();
        let row = |cells: &[String]| {
            cells
                .iter()
                .zip(&widths)
                .map(|(c, &w)| format!("{c:<w$}"))
                .collect::<Vec<_>>()
                .join(" | ")
                .trim_end()
                .to_string()
        };
        let mut out = format!(
            "{} split, {} episodes × {} seeds per agent, {} envs; mean ± sample std over seeds\n",
            self.split,
            self.episodes_per_seed,
            self.seeds.len(),
            self.envs
        );
        out += &row(&head.map(String::from));
        out.push('\n');
        out += &widths
            .iter()
            .map(|&w| "-".repeat(w))
            .collect::<Vec<_>>()
            .join("-+-");
        out.push('\n');
        for l in &lines {
            out += &row(l);
            out.push('\n');
        }
        out
    }

    /// The results as pretty-printed JSON (see docs/evaluation.md for the
    /// layout), ending in a newline. Equal reports give byte-identical JSON:
    /// members in a fixed order, floats in their shortest round-trip form
    /// (non-finite ones as `null`), no times, no absolute paths.
    pub fn to_json(&self) -> String {
        let mut out = serde_json::to_string_pretty(self).expect("a report serializes to JSON");
        out.push('\n');
        out
    }
}

/// The JSON document: the report's fields, with `"std": "sample"` saying
/// which standard deviation the rows hold.
impl Serialize for Report {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut doc = s.serialize_struct("Report", 9)?;
        doc.serialize_field("split", &self.split)?;
        doc.serialize_field("episodes_per_seed", &self.episodes_per_seed)?;
        doc.serialize_field("envs", &self.envs)?;
        doc.serialize_field("seeds", &self.seeds)?;
        doc.serialize_field("deterministic", &self.deterministic)?;
        doc.serialize_field("fixed_episodes", &self.fixed_episodes)?;
        doc.serialize_field("std", "sample")?;
        doc.serialize_field("model", &self.model)?;
        doc.serialize_field("rows", &self.rows)?;
        doc.end()
    }
}

/// `s` as a TOML basic string, for `--set key="value"`.
fn toml_string(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{:04X}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// A loopback TCP port that was free a moment ago (for a bring-up's router).
fn free_port() -> anyhow::Result<u16> {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .map_err(|e| anyhow::anyhow!("cannot find a free loopback port: {e}"))
}

/// When the services are to log only warnings and errors (`mast eval`
/// without `--verbose`): sets `RUST_LOG=warn` unless the user set
/// `RUST_LOG`. Call before logging starts and before any thread is spawned;
/// the services inherit it.
pub fn quiet_logs() {
    if std::env::var_os("RUST_LOG").is_none() {
        std::env::set_var("RUST_LOG", "warn");
    }
}

/// One (agent, seed) bring-up to run.
struct Job {
    agent: Agent,
    seed: u64,
    offset: u64,
    run_id: String,
    namespace: String,
    /// `[i/n]` of the whole evaluation, for progress lines.
    position: String,
}

impl Plan {
    fn label(&self, agent: Agent) -> String {
        match (agent, &self.model) {
            (Agent::Model, Some(m)) => format!(
                "model ({})",
                m.file_name()
                    .map_or_else(|| m.display().to_string(), |f| f.to_string_lossy().into())
            ),
            _ => agent.name().to_string(),
        }
    }

    /// The `sim.episode_offset` of seed `seed`.
    pub fn offset(&self, seed: u64) -> u64 {
        if self.fixed_episodes {
            self.base_offset
        } else {
            self.base_offset + seed * self.episodes
        }
    }

    /// The run description of one bring-up: the user's `--config`/`--set`,
    /// then the settings `mast eval` manages, which win.
    fn run_description(&self, job: &Job) -> anyhow::Result<RunDescription> {
        let mut run = RunDescription::resolve(
            self.config.as_deref(),
            &self.set,
            &job.run_id,
            &job.namespace,
        )?;
        let mut set = vec![
            format!("sim.split={}", toml_string(&self.split)),
            format!("sim.num_envs={}", self.envs),
            format!("sim.episode_offset={}", job.offset),
        ];
        if let Some(agent) = job.agent.policy_agent() {
            set.push(format!("policy.agent={}", toml_string(agent)));
            set.push(format!("policy.seed={}", job.seed));
            if job.agent == Agent::Model {
                let model = self.model_abs.as_ref().expect("planned with a model");
                set.push(format!(
                    "policy.model={}",
                    toml_string(&model.display().to_string())
                ));
                set.push(format!("policy.deterministic={}", self.deterministic));
            }
        }
        run.agree(&set)?;
        Ok(run)
    }
}

/// Runs every row on every seed and returns the report; progress goes to
/// stderr.
pub async fn evaluate(plan: &Plan) -> anyhow::Result<Report> {
    let total = plan.rows.len() as u64 * plan.seeds;
    let started = Instant::now();
    eprintln!(
        "eval: {} agents ({}) × {} seeds, {} {} episodes each, {} envs",
        plan.rows.len(),
        plan.rows
            .iter()
            .map(|a| a.name())
            .collect::<Vec<_>>()
            .join(", "),
        plan.seeds,
        plan.episodes,
        plan.split,
        plan.envs
    );
    let mut rows = Vec::new();
    let mut done = 0u64;
    for &agent in &plan.rows {
        let mut runs = Vec::new();
        for seed in 0..plan.seeds {
            done += 1;
            let job = Job {
                agent,
                seed,
                offset: plan.offset(seed),
                run_id: format!("eval-{}-s{seed}", agent.name()),
                namespace: format!("{}/eval/{}/s{seed}", plan.namespace, agent.name()),
                position: format!("[{done}/{total}]"),
            };
            runs.push(run_job(plan, &job).await?);
        }
        rows.push(RowResult::new(agent, plan.label(agent), runs));
    }
    eprintln!("eval: finished in {:.1} s", started.elapsed().as_secs_f64());
    Ok(Report {
        split: plan.split.clone(),
        episodes_per_seed: plan.episodes,
        envs: plan.envs,
        seeds: (0..plan.seeds).collect(),
        deterministic: plan.deterministic,
        fixed_episodes: plan.fixed_episodes,
        model: plan.model.as_ref().map(|m| m.display().to_string()),
        rows,
    })
}

/// One bring-up: starts the system, collects the job's episodes, stops it.
async fn run_job(plan: &Plan, job: &Job) -> anyhow::Result<SeedRun> {
    let mut without = vec!["trainer".to_string()];
    if job.agent != Agent::Model {
        // Only the learned model reads maps.
        without.push("mapper".into());
    }
    let opts = UpOptions {
        router: format!("tcp/127.0.0.1:{}", free_port()?),
        without,
        agent: (job.agent == Agent::Oracle).then(|| "oracle".to_string()),
        episodes: None,
        run: plan.run_description(job)?,
        run_file: None,
        namespace: job.namespace.clone(),
        record: None,
        record_topics: Vec::new(),
        telemetry: None,
        certs: None,
        workers: 1,
    };
    eprintln!(
        "eval: {} {} seed {}: starting (episodes {}..{} of {}, run {})",
        job.position,
        job.agent.name(),
        job.seed,
        job.offset,
        job.offset + plan.episodes,
        plan.split,
        job.run_id
    );
    let started = Instant::now();
    let mut system = launcher::start(&opts).await?;
    let result = collect(plan, job, &mut system).await;
    if result.is_ok() {
        system.stop_quietly().await;
    } else {
        // What the services say as they stop may explain the failure.
        system.stop().await;
    }
    let episodes = result?;
    let run = SeedRun::new(
        job.seed,
        job.offset,
        job.run_id.clone(),
        job.namespace.clone(),
        episodes,
    );
    eprintln!(
        "eval: {} {} seed {}: done in {:.1} s: success {:.3}, SPL {:.3}, soft-SPL {:.3}",
        job.position,
        job.agent.name(),
        job.seed,
        started.elapsed().as_secs_f64(),
        run.success,
        run.spl,
        run.soft_spl
    );
    Ok(run)
}

/// How often a bring-up without a new episode says how far the sim got.
const HEARTBEAT: Duration = Duration::from_secs(30);

/// Waits for the job's episodes (see [`quota`]) and returns them in dataset
/// order; fails on a stall, a service that exits, a policy that rejects
/// observations, or Ctrl-C.
async fn collect(plan: &Plan, job: &Job, system: &mut System) -> anyhow::Result<Vec<EpisodeScore>> {
    let keys = Keys::new(&job.namespace)?;
    let sim_status = mast_bus::subscribe(system.router(), &keys.status("sim"), 64).await?;
    let policy_status = mast_bus::subscribe(system.router(), &keys.status("policy"), 64).await?;
    let quotas: Vec<u64> = (0..plan.envs)
        .map(|e| quota(plan.episodes, plan.envs, e))
        .collect();
    let mut scored: BTreeMap<(u64, u32), EpisodeScore> = BTreeMap::new();
    let mut steps = 0u64;
    let mut last_progress = Instant::now();
    let mut last_report = Instant::now();
    let mut tick = tokio::time::interval(Duration::from_millis(500));
    let shutdown = mast_bus::shutdown_signal();
    tokio::pin!(shutdown);
    let what = format!("{} {} seed {}", job.position, job.agent.name(), job.seed);
    while (scored.len() as u64) < plan.episodes {
        tokio::select! {
            _ = &mut shutdown => anyhow::bail!("interrupted during {what}"),
            s = system.episodes().recv_async() => {
                let sample = s.map_err(|_| anyhow::anyhow!("{what}: the episode subscription closed"))?;
                let Ok(end) = decode::<EpisodeEnd>(&sample.payload().to_bytes()) else { continue };
                let h = &end.header;
                if h.run_id != job.run_id
                    || quotas.get(h.env_id as usize).is_none_or(|&q| h.episode_id >= q)
                {
                    continue;
                }
                let m = end.metrics;
                scored.entry((h.episode_id, h.env_id)).or_insert_with(|| EpisodeScore {
                    dataset_index: job.offset + h.episode_id * u64::from(plan.envs) + u64::from(h.env_id),
                    env: h.env_id,
                    env_episode: h.episode_id,
                    split: end.episode.split.clone(),
                    house: end.episode.house,
                    index: end.episode.index,
                    success: m.success,
                    spl: m.spl,
                    soft_spl: m.soft_spl,
                    distance_to_goal: m.distance_to_goal,
                    geodesic_distance: m.geodesic_distance,
                    path_length: m.path_length,
                    steps: m.steps,
                    collisions: m.collisions,
                });
                last_progress = Instant::now();
                last_report = Instant::now();
                eprintln!(
                    "eval: {what}: {}/{} episodes (env {} #{}: {}/house {} #{}, success {}, SPL {:.3}, {} steps)",
                    scored.len(), plan.episodes, h.env_id, h.episode_id, end.episode.split,
                    end.episode.house, end.episode.index, m.success, m.spl, m.steps
                );
            }
            s = sim_status.recv_async() => {
                let Ok(sample) = s else { continue };
                let Ok(st) = decode::<Status>(&sample.payload().to_bytes()) else { continue };
                let now = st.counters.get("steps").copied().unwrap_or(0);
                if now != steps {
                    steps = now;
                    last_progress = Instant::now();
                }
            }
            s = policy_status.recv_async() => {
                let Ok(sample) = s else { continue };
                let Ok(st) = decode::<Status>(&sample.payload().to_bytes()) else { continue };
                if let Some(n) = st.counters.get("dropped/obs/unusable").filter(|&&n| n > 0) {
                    anyhow::bail!(
                        "{what}: the policy cannot use the observations ({n} dropped as \
                         obs/unusable; its log above says why). A model takes images of the \
                         size it was made for: e.g. --set sim.camera.width=64 --set \
                         sim.camera.height=64 for the cpu preset"
                    );
                }
            }
            _ = tick.tick() => {
                if let Some(gone) = system.reap().into_iter().next() {
                    let (name, status) = (gone.name, gone.status);
                    anyhow::bail!(
                        "{what}: {name} exited ({status}) after {}/{} episodes; its log is above \
                         (--verbose shows more)",
                        scored.len(), plan.episodes
                    );
                }
                if last_progress.elapsed() >= plan.stall_timeout {
                    anyhow::bail!(
                        "{what}: the sim took no step for {} s ({}/{} episodes, {steps} steps); \
                         the services' logs are above (--verbose shows more, \
                         --stall-timeout waits longer)",
                        plan.stall_timeout.as_secs(), scored.len(), plan.episodes
                    );
                }
                if last_report.elapsed() >= HEARTBEAT {
                    last_report = Instant::now();
                    eprintln!("eval: {what}: {}/{} episodes, {steps} steps so far", scored.len(), plan.episodes);
                }
            }
        }
    }
    Ok(scored.into_values().collect())
}

/// `mast eval`: checks the arguments, runs the evaluation, prints the table
/// to stdout and writes the JSON file if asked.
pub async fn main(args: &EvalArgs) -> anyhow::Result<()> {
    let plan = plan(args)?;
    let report = evaluate(&plan).await?;
    print!("{}", report.table());
    if let Some(path) = &args.json {
        std::fs::write(path, report.to_json())
            .map_err(|e| anyhow::anyhow!("--json {}: {e}", path.display()))?;
        eprintln!("eval: wrote {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn stat_is_the_mean_and_the_sample_standard_deviation() {
        let s = Stat::of(&[0.5, 0.7, 0.9]).unwrap();
        assert!(close(s.mean, 0.7), "{s:?}");
        // Deviations −0.2, 0, 0.2: (0.04 + 0.04) / (3 − 1) = 0.04.
        assert!(close(s.std.unwrap(), 0.2), "{s:?}");
        assert_eq!(s.values, vec![0.5, 0.7, 0.9]);
        assert_eq!(s.cell(), "0.70 ± 0.20");

        let one = Stat::of(&[0.25]).unwrap();
        assert_eq!((one.mean, one.std), (0.25, None));
        assert_eq!(one.cell(), "0.25");

        let same = Stat::of(&[1.0, 1.0]).unwrap();
        assert_eq!((same.mean, same.std), (1.0, Some(0.0)));
        assert_eq!(same.cell(), "1.00 ± 0.00");

        assert_eq!(Stat::of(&[]), None);
        let two = Stat::of(&[0.0, 1.0]).unwrap();
        assert!(close(two.std.unwrap(), std::f64::consts::FRAC_1_SQRT_2));
    }

    #[test]
    fn quotas_cover_the_first_n_dataset_episodes_once() {
        for envs in 1..6u32 {
            for n in 1..13u64 {
                let mut covered = Vec::new();
                for e in 0..envs {
                    for k in 0..quota(n, envs, e) {
                        covered.push(k * u64::from(envs) + u64::from(e));
                    }
                }
                covered.sort_unstable();
                assert_eq!(
                    covered,
                    (0..n).collect::<Vec<_>>(),
                    "{n} episodes, {envs} envs"
                );
            }
        }
        assert_eq!(quota(5, 2, 0), 3);
        assert_eq!(quota(5, 2, 1), 2);
        assert_eq!(quota(2, 4, 3), 0);
    }

    #[test]
    fn agents_parse_by_name_and_unknown_names_are_refused() {
        for a in Agent::ALL {
            assert_eq!(Agent::parse(a.name()).unwrap(), a);
        }
        let err = Agent::parse("greedy").unwrap_err().to_string();
        assert!(
            err.contains("unknown agent") && err.contains("goal-follower"),
            "{err}"
        );
    }

    fn run(seed: u64, spl: [f32; 2]) -> SeedRun {
        let ep = |i: u64, spl: f32| EpisodeScore {
            dataset_index: i,
            env: i as u32,
            env_episode: 0,
            split: "val".into(),
            house: i as u32,
            index: 0,
            success: spl > 0.0,
            spl,
            soft_spl: spl,
            distance_to_goal: 0.1,
            geodesic_distance: 4.5,
            path_length: 5.0,
            steps: 30,
            collisions: 0,
        };
        SeedRun::new(
            seed,
            seed * 2,
            format!("eval-oracle-s{seed}"),
            format!("mast/eval/oracle/s{seed}"),
            vec![ep(seed * 2, spl[0]), ep(seed * 2 + 1, spl[1])],
        )
    }

    fn report() -> Report {
        Report {
            split: "val".into(),
            episodes_per_seed: 2,
            envs: 2,
            seeds: vec![0, 1],
            deterministic: false,
            fixed_episodes: false,
            model: Some("dir/\"odd\".onnx".into()),
            rows: vec![RowResult::new(
                Agent::Oracle,
                "oracle".into(),
                vec![run(0, [1.0, 0.5]), run(1, [0.0, 0.75])],
            )],
        }
    }

    #[test]
    fn rows_average_episodes_then_seeds() {
        let r = &report().rows[0];
        assert_eq!(r.success.values, vec![1.0, 0.5]);
        assert_eq!(r.spl.values, vec![0.75, 0.375]);
        assert!(close(r.spl.mean, 0.5625));
        assert!(close(r.spl.std.unwrap(), 0.375 / 2f64.sqrt()));
    }

    #[test]
    fn the_table_shows_mean_and_std_per_agent() {
        let t = report().table();
        let lines: Vec<&str> = t.lines().collect();
        assert!(
            lines[0].starts_with("val split, 2 episodes × 2 seeds"),
            "{t}"
        );
        assert!(lines[1].starts_with("agent"), "{t}");
        assert!(lines[1].contains("| soft-SPL"), "{t}");
        let cells: Vec<&str> = lines[3].split(" | ").map(str::trim).collect();
        assert_eq!(cells[0], "oracle");
        assert_eq!(cells[1], "0.75 ± 0.35");
        assert_eq!(cells[2], "0.56 ± 0.27");
        assert_eq!(cells[4], "2×2");
    }

    #[test]
    fn json_is_ordered_escaped_and_keeps_numbers_exact() {
        let mut r = report();
        r.model = Some("dir/\"odd\"\u{1}\n\\.onnx".into());
        let j = r.to_json();
        assert!(j.ends_with("}\n"), "{j}");
        // The top-level members, in the documented order.
        let keys: Vec<&str> = j
            .lines()
            .filter_map(|l| l.strip_prefix("  \""))
            .filter_map(|l| l.split_once('"').map(|(k, _)| k))
            .collect();
        assert_eq!(
            keys,
            [
                "split",
                "episodes_per_seed",
                "envs",
                "seeds",
                "deterministic",
                "fixed_episodes",
                "std",
                "model",
                "rows"
            ],
            "{j}"
        );
        assert!(
            j.contains(r#""model": "dir/\"odd\"\u0001\n\\.onnx""#),
            "{j}"
        );
        assert!(j.contains(r#""std": "sample""#), "{j}");
        assert!(j.contains(r#""agent": "oracle""#), "{j}");
        // f64 means and f32 metrics in their shortest round-trip forms.
        assert!(j.contains(r#""spl": 0.375,"#), "{j}");
        assert!(j.contains(r#""distance_to_goal": 0.1,"#), "{j}");
        assert!(j.contains(r#""geodesic_distance": 4.5,"#), "{j}");

        let v: serde_json::Value = serde_json::from_str(&j).unwrap();
        assert_eq!(v["model"].as_str(), r.model.as_deref());
        let row = &v["rows"][0];
        assert_eq!(row["success"]["per_seed"], serde_json::json!([1.0, 0.5]));
        assert_eq!(row["runs"][1]["episodes"][1]["spl"].as_f64(), Some(0.75));
        assert_eq!(row["runs"][1]["episodes"][1]["dataset_index"], 3);

        // Fields in declaration order; no std for one value; non-finite
        // values as null.
        let same = serde_json::to_string(&Stat::of(&[1.0, 1.0]).unwrap()).unwrap();
        assert_eq!(same, r#"{"mean":1.0,"std":0.0,"per_seed":[1.0,1.0]}"#);
        let one = serde_json::to_string(&Stat::of(&[0.25]).unwrap()).unwrap();
        assert_eq!(one, r#"{"mean":0.25,"std":null,"per_seed":[0.25]}"#);
        let nan = serde_json::to_string(&Stat::of(&[f64::NAN]).unwrap()).unwrap();
        assert_eq!(nan, r#"{"mean":null,"std":null,"per_seed":[null]}"#);

        assert_eq!(r.to_json(), j, "the same report, the same bytes");
    }

    #[test]
    fn toml_strings_are_quoted_and_escaped() {
        assert_eq!(toml_string("val"), "\"val\"");
        assert_eq!(toml_string(r#"C:\m"x"#), r#""C:\\m\"x""#);
    }
}
