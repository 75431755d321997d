//! `mast train`: the project's main job. Brings up the router, the sim, the
//! mapper (for variants that read or reward maps), the policy and the
//! trainer as local processes, all configured for one variant and size
//! preset, runs until the trainer has spent its budget, then stops
//! everything and says where the model, the checkpoints and the metrics are.
//!
//! The settings that must agree between services (envs, variant, preset,
//! image size, map size, initial weights) are set here from the flags, so a
//! run cannot start with a policy that serves another network than the one
//! trained. Everything else comes from `--config` / `--set` as for `mast up`.
//! The PPO hyperparameters are the trainer's own (its `[ppo]` defaults
//! follow `trainer.preset`); the policy's lag bound is the rollout length
//! the trainer reports for the run's settings (`mast-trainer print-config`).

use crate::console;
use crate::launcher::{self, TelemetryTarget, UpOptions};
use crate::run::RunDescription;
use indicatif::{ProgressBar, ProgressStyle};
use mast_model::{ModelConfig, Preset, Variant};
use mast_msgs::{decode, Keys, Status};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// `mast train` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Which agent of the paper's Table II to train.
    #[arg(long, default_value = "mast")]
    pub variant: Variant,
    /// Env steps to learn from.
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    /// Network sizes: `cpu` (trains on 2 cores) or `paper`.
    #[arg(long = "preset", default_value = "cpu")]
    pub preset: Preset,
    /// Environments each sim runs in parallel.
    #[arg(long, default_value_t = 4)]
    pub envs: u32,
    /// Worker groups to run: K sims of `--envs` envs each, K mappers and K
    /// policies, all started alike. The sims claim disjoint env ids and
    /// each observation is mapped and answered once (docs/protocol.md,
    /// "Replicas"); the trainer learns from all K × `--envs` envs.
    #[arg(long, default_value_t = 1)]
    pub workers: u32,
    /// Run directory (checkpoints, metrics.jsonl, the final model).
    #[arg(long, default_value = "runs/train")]
    pub out: PathBuf,
    /// Continue from a checkpoint or run directory. Without it the run
    /// starts over, and an earlier run's checkpoints in --out are removed.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Seed of the initial weights, of action sampling and of minibatches.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Endpoint the router listens on [default: tcp/127.0.0.1:7447, or
    /// quic/127.0.0.1:7447 with --certs].
    #[arg(long)]
    pub router: Option<String>,
    /// Train on a secured bus: mutual TLS over QUIC and access control by
    /// certificate, with the identities of this `mast certs` directory
    /// (docs/security.md).
    #[arg(long, value_name = "DIR")]
    pub certs: Option<PathBuf>,
    /// Configuration file passed to every service (e.g. configs/tiny.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run id stamped on every message.
    #[arg(long, default_value = "train-0")]
    pub run_id: String,
    /// Key-expression namespace.
    #[arg(long, default_value = "mast")]
    pub namespace: String,
    /// Setting passed to every service as `--set KEY=VALUE` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Show every service's log lines (the sim's per-episode lines included).
    #[arg(long)]
    pub verbose: bool,
    /// Watch the run live: start the Rerun viewer (rerun-sdk) and stream every service to it.
    #[arg(long, conflicts_with = "rrd")]
    pub viewer: bool,
    /// Save the run's Rerun telemetry, one `.rrd` per service, into this directory.
    #[arg(long, value_name = "DIR")]
    pub rrd: Option<PathBuf>,
    /// Record the run's bus into this MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Synchronous weights: each model serves exactly one rollout and the
    /// sim and policy wait during updates, so two runs with the same seeds
    /// train the same weights bit for bit (slower: nothing overlaps the
    /// update). Default: asynchronous, like APPO.
    #[arg(long)]
    pub sync: bool,
    /// Start a service again when it dies (a killed trainer resumes from
    /// its newest checkpoint), as a supervisor would; a service that dies
    /// more than 5 times in a minute ends the run. Default: a service that
    /// exits ends the run.
    #[arg(long)]
    pub respawn: bool,
    /// Start nothing: print the run's predicted CPU-ms per env step,
    /// env-steps/s and wall time from the cost model (docs/performance.md).
    #[arg(long)]
    pub dry_run: bool,
}

/// `--respawn` gives up on a service that dies this often ...
const RESPAWN_BURST: usize = 5;
/// ... within this long (a crash loop, not a fault being ridden out).
const RESPAWN_WINDOW: Duration = Duration::from_secs(60);

/// The extra `--set` a respawned trainer gets: resume from the run's newest
/// checkpoint, if it has written one (else it starts over, as at first).
pub fn respawned_trainer_args(out: &Path) -> Vec<String> {
    if out.join("checkpoints").join("latest").exists() {
        vec![
            "--set".into(),
            format!("trainer.resume={:?}", out.display().to_string()),
        ]
    } else {
        Vec::new()
    }
}

/// The launcher's telemetry target for `--viewer` / `--rrd DIR`.
pub fn telemetry_target(viewer: bool, rrd: Option<&PathBuf>) -> Option<TelemetryTarget> {
    match (viewer, rrd) {
        (true, _) => Some(TelemetryTarget::Viewer),
        (false, Some(dir)) => Some(TelemetryTarget::Save(dir.clone())),
        (false, None) => None,
    }
}

/// The `--set` arguments that make every service agree on the run.
pub fn agreed_settings(a: &TrainArgs) -> Vec<String> {
    let model = ModelConfig::preset(a.variant, a.preset);
    let mut s = vec![
        format!("sim.num_envs={}", a.envs),
        format!("sim.camera.width={}", model.image_size),
        format!("sim.camera.height={}", model.image_size),
        format!("policy.variant=\"{}\"", a.variant),
        format!("policy.preset=\"{}\"", preset_name(a.preset)),
        format!("policy.init_seed={}", a.seed),
        format!("policy.seed={}", a.seed),
        format!("trainer.variant=\"{}\"", a.variant),
        format!("trainer.preset=\"{}\"", preset_name(a.preset)),
        format!("trainer.envs={}", a.envs * a.workers.max(1)),
        format!("trainer.total_steps={}", a.steps),
        format!("trainer.init_seed={}", a.seed),
        format!("trainer.seed={}", a.seed),
        format!("trainer.out_dir=\"{}\"", a.out.display()),
    ];
    if model.map_channels().is_some() {
        // The mapper's crop is the network's map: r = side / 2. The cpu
        // preset's 8 cells are the mapper's default 0.5 m ones; the paper's
        // 32 cells are 0.25 m (±4 m).
        s.push(format!("mapper.radius={}", model.map_side / 2));
        if a.preset == Preset::Paper {
            s.push("mapper.cell_size=0.25".into());
        }
    }
    // No `ppo.*` here: the trainer's `[ppo]` defaults follow
    // `trainer.preset` (the paper's PPO for `paper`, docs/trainer.md), so a
    // user's `--set ppo.…` stays in force.
    if a.sync {
        s.extend(["trainer.sync=true", "policy.swap=\"sync\""].map(String::from));
    }
    match &a.resume {
        Some(r) => s.push(format!("trainer.resume=\"{}\"", r.display())),
        // A new `mast train` is a new run: it does not continue the one
        // in the same --out by itself (a restarted trainer service does).
        None => s.push("trainer.auto_resume=false".into()),
    }
    s
}

/// Settings `mast train` chooses for a run that the user's file and
/// `--set`s may change (they are the run description's lowest layer,
/// [`RunDescription::default_to`]): in an asynchronous run the envs run at
/// most one rollout of `rollout_length` steps ahead of the learner (the
/// policy's `LagBound`, docs/policy.md; [`trainer_rollout_length`] gives
/// the trainer's) and the learner has [`learner_threads`] libtorch
/// threads. (`--sync` keeps one thread: its runs reproduce bit for bit.)
/// None is a `ppo.*` key, so they do not change the rollout length.
pub fn default_settings(a: &TrainArgs, rollout_length: u32) -> Vec<String> {
    if a.sync {
        return Vec::new();
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    vec![
        format!("policy.max_actions_per_version={rollout_length}"),
        format!("trainer.threads={}", learner_threads(cores)),
    ]
}

/// The run's description, the one file every service of the run reads
/// (crate::run): the `defaults` ([`default_settings`]), the user's file,
/// environment and `--set`s over them, and the agreed settings last
/// ([`agreed_settings`]: they win).
pub fn run_description(a: &TrainArgs, defaults: &[String]) -> anyhow::Result<RunDescription> {
    let mut run = RunDescription::resolve(a.config.as_deref(), &a.set, &a.run_id, &a.namespace)?;
    run.default_to(defaults)?;
    run.agree(&agreed_settings(a))?;
    Ok(run)
}

/// libtorch threads for the learner of an asynchronous run on `cores`
/// cores: half of them, at least one. The sim, the mapper and the policy
/// use about as much CPU per env step as the learner with its two PPO
/// passes, and libtorch's threads spin between operations, so a learner
/// thread per core takes cores the env side needs: on 2 cores one thread
/// trained both MaAST and rgbd faster than two (docs/trainer.md, "End to
/// end", has the runs).
pub fn learner_threads(cores: usize) -> usize {
    (cores / 2).max(1)
}

/// `ppo.rollout_length` as the run's trainer will read it, from the
/// trainer itself: `trainer --config RUN print-config` with the run's
/// description (less [`default_settings`], which set no `ppo.*` key), so
/// its preset's defaults, the config file, the environment and every
/// `--set` count as they will in the run.
///
/// A trainer that does not answer is an error, not a fallback value: the
/// trainer is the one place its defaults live (a copy here would drift
/// from them), and a trainer that cannot print its configuration (one it
/// refuses, a binary that does not run) cannot start the run either.
/// Failing here, before any service starts, shows the trainer's own
/// message once instead of a run that brings up the router, the sim and
/// the policy only to end when the trainer exits.
pub fn trainer_rollout_length(trainer: &Path, run: &RunDescription) -> anyhow::Result<u32> {
    let out = run.ask(trainer, "print-config")?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        if out.status.code() == Some(mast_bus::main_support::BAD_CONFIG.into()) {
            anyhow::bail!(
                "the trainer refuses this run's configuration: {}",
                err.trim()
            );
        }
        anyhow::bail!(
            "{} print-config failed ({}): {}",
            trainer.display(),
            out.status,
            err.trim()
        );
    }
    printed_rollout_length(&String::from_utf8_lossy(&out.stdout)).map_err(|e| {
        anyhow::anyhow!(
            "{} print-config: {e} (is it from the same build as this mast?)",
            trainer.display()
        )
    })
}

/// `ppo.rollout_length` of the trainer's `print-config` TOML.
pub fn printed_rollout_length(text: &str) -> Result<u32, String> {
    #[derive(serde::Deserialize)]
    struct Printed {
        ppo: Ppo,
    }
    #[derive(serde::Deserialize)]
    struct Ppo {
        rollout_length: u32,
    }
    mast_bus::config::from_toml::<Printed>(text)
        .map(|p| p.ppo.rollout_length)
        .map_err(|e| format!("no ppo.rollout_length in what it printed: {e}"))
}

fn preset_name(p: Preset) -> &'static str {
    match p {
        Preset::Cpu => "cpu",
        Preset::Paper => "paper",
    }
}

/// Whether the variant needs the mapper: it reads a map, or is rewarded
/// for exploring (every variant but `rgbd`).
pub fn needs_mapper(v: Variant) -> bool {
    v != Variant::Rgbd
}

/// Runs `mast train` until the trainer is done, Ctrl-C, or a service fails.
pub async fn main(a: &TrainArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.steps > 0, "--steps must be positive");
    anyhow::ensure!(a.envs > 0, "--envs must be positive");
    anyhow::ensure!(a.workers > 0, "--workers must be positive");
    anyhow::ensure!(
        !(a.sync && a.workers > 1),
        "--sync takes one worker group: the synchronous handshake is with one policy (docs/trainer.md); drop --workers or --sync"
    );
    if let Some(c) = &a.config {
        anyhow::ensure!(c.is_file(), "--config {}: no such file", c.display());
    }
    if a.dry_run {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let model = crate::plan::CostModel::builtin().map_err(anyhow::Error::msg)?;
        let lines = crate::plan::dry_run_lines(
            &model,
            a.variant,
            a.preset,
            a.envs * a.workers,
            a.steps,
            cores,
        )
        .map_err(|e| anyhow::anyhow!("mast train --dry-run: {e}"))?;
        for l in lines {
            println!("{l}");
        }
        return Ok(());
    }
    if let Some(r) = &a.resume {
        anyhow::ensure!(
            r.exists(),
            "--resume {}: no such checkpoint or run directory",
            r.display()
        );
    }
    let dir = launcher::service_dir()?;
    let trainer = launcher::service_binary(&dir, "trainer").ok_or_else(|| {
        anyhow::anyhow!(
            "no mast-trainer binary next to {} (build the workspace: ./scripts/mast builds it)",
            dir.display()
        )
    })?;
    if !a.verbose && std::env::var_os("RUST_LOG").is_none() {
        // The sim logs every episode; training runs thousands.
        std::env::set_var("RUST_LOG", "info,mast_sim=warn,zenoh=warn");
    }
    // Asked even with --sync (which bounds nothing): a configuration the
    // trainer refuses stops the run here, before any service starts.
    let mut run = run_description(a, &[])?;
    let rollout_length = trainer_rollout_length(&trainer, &run)?;
    // Under the user's settings, as run_description puts them (the agreed
    // ones hold none of these keys).
    run.default_to(&default_settings(a, rollout_length))?;
    let mut without = vec![];
    if !needs_mapper(a.variant) {
        without.push("mapper".to_string());
    }
    let opts = UpOptions {
        router: crate::launcher::router_endpoint(a.router.as_deref(), a.certs.is_some()),
        without,
        agent: None,
        episodes: None,
        run,
        run_file: Some(a.out.join(crate::run::FILE_NAME)),
        namespace: a.namespace.clone(),
        record: a.record.clone(),
        record_topics: Vec::new(),
        telemetry: telemetry_target(a.viewer, a.rrd.as_ref()),
        certs: a.certs.clone(),
        workers: a.workers,
    };
    eprintln!(
        "mast train: {} ({:?} preset), {} env steps on {} envs{}; run directory {}",
        a.variant,
        a.preset,
        a.steps,
        a.envs * a.workers,
        if a.workers > 1 {
            format!(" ({} worker groups of {})", a.workers, a.envs)
        } else {
            String::new()
        },
        a.out.display()
    );
    let keys = Keys::new(&a.namespace)?;
    let bar = progress_bar(a.steps);
    console::show(&bar);
    let mut system = match launcher::start(&opts).await {
        Ok(s) => s,
        Err(e) => {
            console::clear();
            return Err(e);
        }
    };
    // Every service's heartbeat: the trainer's for the progress bar, the
    // sims' for where the pipeline waited (the closing lines).
    let status = mast_bus::subscribe(system.router(), &keys.status_all(), 64).await?;
    let mut sims: std::collections::BTreeMap<String, Status> = Default::default();
    let stat_before = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    // The launcher's queue of finished episodes (what `mast up` counts) is
    // not needed here: drained, so it never fills.
    let episodes: flume::Receiver<zenoh::sample::Sample> = (*system.episodes()).clone();
    let shutdown = mast_bus::shutdown_signal();
    tokio::pin!(shutdown);
    let mut check = tokio::time::interval(Duration::from_millis(250));
    let mut last: Option<Status> = None;
    let mut shown_update = None;
    let mut outcome = Ok(());
    // By (service, pid): a respawned service's time adds to its first one's.
    let mut cpu: std::collections::BTreeMap<(String, u32), Duration> = Default::default();
    let mut deaths: Vec<(String, std::time::Instant)> = Vec::new();
    loop {
        tokio::select! {
            _ = &mut shutdown => {
                console::line(&format!("mast train: interrupted; the last checkpoint is in {}", a.out.join("checkpoints").display()));
                break;
            }
            _ = episodes.recv_async() => {}
            s = status.recv_async() => {
                if let Ok(s) = s {
                    match decode::<Status>(&s.payload().to_bytes()) {
                        Ok(st) if st.service == "trainer" => {
                            show_progress(&bar, &st, &a.out, &mut shown_update);
                            last = Some(st);
                        }
                        Ok(st) if st.service == "sim" => {
                            sims.insert(st.replica.clone(), st);
                        }
                        _ => {}
                    }
                }
            }
            _ = check.tick() => {
                // Sampled while they run: a child that has exited is gone
                // from /proc, so its last sample (≤ 250 ms old) stands.
                for (name, pid, t) in system.cpu_times() {
                    cpu.insert((name, pid), t);
                }
                let gone = system.reap();
                if gone.iter().any(|g| g.name == "trainer" && g.status.success()) {
                    break; // the budget is spent
                }
                if let Err(e) = respawn_or_fail(a, &mut system, gone, &mut deaths) {
                    outcome = Err(e);
                    break;
                }
            }
        }
    }
    let stat_after = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    system.stop().await;
    console::clear();
    outcome?;
    let model = final_model(&a.out);
    let metrics = std::fs::read_to_string(a.out.join("metrics.jsonl")).unwrap_or_default();
    match metrics
        .lines()
        .last()
        .and_then(|l| serde_json::from_str::<serde_json::Value>(l).ok())
    {
        Some(m) => {
            eprintln!(
                "mast train: update {} | {} env steps | {} episodes | success {:.2} SPL {:.2} (last 100 training episodes)",
                m["update"], m["env_steps"], m["episodes"],
                m["success"].as_f64().unwrap_or(0.0), m["spl"].as_f64().unwrap_or(0.0)
            );
            let mut by_service: std::collections::BTreeMap<String, Duration> = Default::default();
            for ((name, _), t) in &cpu {
                *by_service.entry(name.clone()).or_default() += *t;
            }
            if let Some(line) = cpu_per_step_line(&by_service, m["env_steps"].as_u64().unwrap_or(0))
            {
                eprintln!("{line}");
            }
            let sim_count = |k: &str| -> u64 {
                sims.values()
                    .map(|st| st.counters.get(k).copied().unwrap_or(0))
                    .sum()
            };
            let waits = PipelineReport {
                cores_busy: cores_busy(&stat_before, &stat_after),
                run_seconds: m["seconds"].as_f64().unwrap_or(0.0),
                learner_idle_seconds: m["learner_idle_seconds"].as_f64(),
                rollout_wait_seconds: m["rollout_wait_seconds"].as_f64(),
                sim_steps: sim_count("steps"),
                action_wait_us: sim_count("action_wait_us"),
                sim_step_us: sim_count("step_us"),
            };
            eprintln!("{}", waits.line());
        }
        None => {
            if let Some(st) = last {
                eprintln!("mast train: {}", st.detail);
            }
        }
    }
    match model {
        Some(m) => {
            let mast = std::env::current_exe().unwrap_or_else(|_| PathBuf::from("mast"));
            let curves = match crate::plot::plot_run(&a.out, None) {
                Ok(png) => png.display().to_string(),
                Err(e) => format!("none ({e})"),
            };
            println!(
                "model: {m}\nmetrics: {metrics}\ncurves: {curves}\nevaluate: {eval}",
                m = m.display(),
                metrics = a.out.join("metrics.jsonl").display(),
                eval = evaluate_command(a, &runnable_path(&mast), &m),
            )
        }
        None => println!("no checkpoint was written (the budget ended before the first update)"),
    }
    Ok(())
}

/// What to do about children that died during training: with `--respawn`
/// start each again (unless it is crash-looping), else end the run.
fn respawn_or_fail(
    a: &TrainArgs,
    system: &mut launcher::System,
    gone: Vec<launcher::Exited>,
    deaths: &mut Vec<(String, std::time::Instant)>,
) -> anyhow::Result<()> {
    for g in gone {
        let what = match g.name.as_str() {
            "trainer" => format!("the trainer failed ({}); see its log above", g.status),
            name => format!("{name} exited ({}) during training", g.status),
        };
        if !a.respawn {
            anyhow::bail!("{what}");
        }
        let now = std::time::Instant::now();
        deaths.retain(|(_, t)| now.duration_since(*t) < RESPAWN_WINDOW);
        deaths.push((g.name.clone(), now));
        let recent = deaths.iter().filter(|(n, _)| *n == g.name).count();
        anyhow::ensure!(
            recent <= RESPAWN_BURST,
            "{what}: it died {recent} times in {RESPAWN_WINDOW:?}, so --respawn gives up on it"
        );
        let extra = if g.name == "trainer" {
            respawned_trainer_args(&a.out)
        } else {
            Vec::new()
        };
        let pid = system.respawn(&g, &extra)?;
        console::line(&format!(
            "mast train: {} exited ({}); respawned it (pid {pid}{})",
            g.name,
            g.status,
            if extra.is_empty() {
                ""
            } else {
                ", resuming from its newest checkpoint"
            }
        ));
    }
    Ok(())
}

/// Where service `name` stands in the loop's order (sim, mapper, policy,
/// trainer, recorder, launcher; others after them): the order of every
/// per-service figure `mast train` prints.
pub fn loop_position(name: &str) -> usize {
    const ORDER: [&str; 6] = ["sim", "mapper", "policy", "trainer", "recorder", "launcher"];
    ORDER.iter().position(|o| *o == name).unwrap_or(ORDER.len())
}

/// The closing line on CPU cost: each service's CPU time (user + system,
/// start-up included) divided by the env steps learned from, in ms, in
/// the launcher's order of services; `None` without steps or samples.
pub fn cpu_per_step_line(
    cpu: &std::collections::BTreeMap<String, Duration>,
    env_steps: u64,
) -> Option<String> {
    if env_steps == 0 || cpu.is_empty() {
        return None;
    }
    let per_step: Vec<(String, f64)> = cpu
        .iter()
        .map(|(n, t)| (n.clone(), t.as_secs_f64() * 1e3 / env_steps as f64))
        .collect();
    Some(format!(
        "mast train: CPU-ms per env step: {} (launcher = the router and this console; /proc, over {env_steps} env steps)",
        ms_per_service(&per_step)
    ))
}

/// `sim 1.96, mapper 0.29, … | total 9.01`: per-service milliseconds in
/// the loop's order ([`loop_position`]) and their sum, as the closing line
/// and `mast train --dry-run` print them.
pub fn ms_per_service(ms: &[(String, f64)]) -> String {
    let mut sorted: Vec<&(String, f64)> = ms.iter().collect();
    sorted.sort_by_key(|(n, _)| loop_position(n));
    let parts: Vec<String> = sorted.iter().map(|(n, m)| format!("{n} {m:.2}")).collect();
    let total: f64 = ms.iter().map(|(_, m)| m).sum();
    format!("{} | total {total:.2}", parts.join(", "))
}

/// Each core's busy share between two readings of `/proc/stat`: of its
/// jiffies, those not idle or waiting for I/O. Every process counts (the
/// machine's, not only this run's); a core missing from either reading,
/// or without jiffies between them, is left out.
pub fn cores_busy(before: &str, after: &str) -> Vec<f64> {
    fn per_core(stat: &str) -> std::collections::BTreeMap<u32, (u64, u64)> {
        stat.lines()
            .filter_map(|l| {
                let mut f = l.split_whitespace();
                let core: u32 = f.next()?.strip_prefix("cpu")?.parse().ok()?;
                // user nice system idle iowait irq softirq steal (guest
                // time is inside user already).
                let v: Vec<u64> = f.take(8).map(|x| x.parse().unwrap_or(0)).collect();
                (v.len() == 8).then(|| {
                    let total: u64 = v.iter().sum();
                    (core, (total - v[3] - v[4], total))
                })
            })
            .collect()
    }
    let (b, a) = (per_core(before), per_core(after));
    a.iter()
        .filter_map(|(core, &(busy1, total1))| {
            let &(busy0, total0) = b.get(core)?;
            let total = total1.checked_sub(total0).filter(|&t| t > 0)?;
            Some(busy1.saturating_sub(busy0) as f64 / total as f64)
        })
        .collect()
}

/// What the closing line on the pipeline reports: how busy the cores were
/// and where the pipeline waited (the trainer's PipelineWaits in
/// metrics.jsonl, the sims' heartbeat counters).
#[derive(Debug, Clone, PartialEq)]
pub struct PipelineReport {
    pub cores_busy: Vec<f64>,
    /// The trainer's seconds at its last update.
    pub run_seconds: f64,
    /// `None` from a trainer that does not report it.
    pub learner_idle_seconds: Option<f64>,
    pub rollout_wait_seconds: Option<f64>,
    /// Env steps the sims took, and in all how long the envs waited for
    /// their actions and the sims took to step them (µs).
    pub sim_steps: u64,
    pub action_wait_us: u64,
    pub sim_step_us: u64,
}

impl PipelineReport {
    /// `mast train: cores busy 81 % 74 % | learner idle 23 % of the run, …`.
    pub fn line(&self) -> String {
        let mut parts = Vec::new();
        if !self.cores_busy.is_empty() {
            let cores: Vec<String> = self
                .cores_busy
                .iter()
                .map(|b| format!("{:.0} %", b * 100.0))
                .collect();
            parts.push(format!(
                "cores busy {} (/proc/stat: every process on the machine)",
                cores.join(" ")
            ));
        }
        if let (Some(idle), Some(held)) = (self.learner_idle_seconds, self.rollout_wait_seconds) {
            if self.run_seconds > 0.0 {
                parts.push(format!(
                    "learner idle {:.0} % of the run (waiting for a rollout), a complete rollout waiting for the learner {:.0} %",
                    100.0 * idle / self.run_seconds,
                    100.0 * held / self.run_seconds
                ));
            }
        }
        if self.sim_steps > 0 {
            let per = |us: u64| us as f64 / 1e3 / self.sim_steps as f64;
            parts.push(format!(
                "an env waited {:.2} ms a step for its action (mapper, policy, bus) and {:.2} ms for the sim to step it",
                per(self.action_wait_us),
                per(self.sim_step_us)
            ));
        }
        if parts.is_empty() {
            return "mast train: pipeline: nothing measured".into();
        }
        format!("mast train: {}", parts.join(" | "))
    }
}

/// The `mast eval` command line that scores `model` on the task it was
/// trained on, ready to paste into a shell: the training's config file
/// and `--set`s (but those `mast eval` manages itself, see
/// [`crate::eval::managed_key`]), then what the preset fixes for the
/// services that score it (camera size, map crop and cell size).
pub fn evaluate_command(a: &TrainArgs, mast: &Path, model: &Path) -> String {
    let mut words = vec![
        mast.display().to_string(),
        "eval".into(),
        "--model".into(),
        model.display().to_string(),
    ];
    if let Some(c) = &a.config {
        words.extend(["--config".into(), c.display().to_string()]);
    }
    let task = agreed_settings(a)
        .into_iter()
        .filter(|s| s.starts_with("sim.camera.") || s.starts_with("mapper."));
    for s in a.set.iter().cloned().chain(task) {
        let key = s.split_once('=').map_or(s.as_str(), |(k, _)| k.trim());
        if crate::eval::managed_key(key).is_none() {
            words.extend(["--set".into(), s]);
        }
    }
    if a.namespace != mast_msgs::keys::DEFAULT_NAMESPACE {
        words.extend(["--namespace".into(), a.namespace.clone()]);
    }
    words
        .iter()
        .map(|w| shell_quote(w))
        .collect::<Vec<_>>()
        .join(" ")
}

/// `path` as a user at this working directory types it: relative and
/// starting with `./` when it lies below the working directory, else as
/// it is.
pub fn runnable_path(path: &Path) -> PathBuf {
    match std::env::current_dir()
        .ok()
        .and_then(|cwd| path.strip_prefix(cwd).ok().map(Path::to_path_buf))
    {
        Some(rel) if !rel.as_os_str().is_empty() => Path::new(".").join(rel),
        _ => path.to_path_buf(),
    }
}

/// One shell word for `s`: as it is when it holds nothing a POSIX shell
/// treats specially, else in single quotes.
pub fn shell_quote(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-./=:,+@%^".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// The bar `mast train` shows at the bottom of a terminal (hidden when
/// stderr is not one): env steps collected out of the budget, and the last
/// update's figures (see [`progress_message`]).
fn progress_bar(steps: u64) -> ProgressBar {
    let bar = ProgressBar::new(steps);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:24.cyan/blue}] {human_pos}/{human_len} steps, eta {eta} | {msg}",
        )
        .expect("the template is valid")
        .progress_chars("=> "),
    );
    bar.set_message("starting the services");
    bar.enable_steady_tick(Duration::from_millis(500));
    bar
}

/// Moves the bar to the trainer's status; when an update has finished
/// since the last call, its message becomes that update's line of
/// `metrics.jsonl`.
fn show_progress(bar: &ProgressBar, st: &Status, out: &Path, shown_update: &mut Option<u64>) {
    let count = |k: &str| st.counters.get(k).copied().unwrap_or(0);
    if count("total_steps") > 0 {
        bar.set_length(count("total_steps"));
    }
    bar.set_position(
        (count("env_steps") + count("rollout_steps")).min(bar.length().unwrap_or(u64::MAX)),
    );
    let update = count("updates");
    if *shown_update == Some(update) {
        return;
    }
    if update == 0 {
        // The trainer's detail says what it does ("collecting: …").
        bar.set_message(st.detail.clone());
        return;
    }
    let metrics = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap_or_default();
    let last = metrics
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok());
    if let Some(m) = last.filter(|m| m["update"].as_u64() == Some(update)) {
        bar.set_message(progress_message(&m, count("total_updates")));
        *shown_update = Some(update);
    }
}

/// The bar's message for one line of `metrics.jsonl`: update, throughput,
/// episodes, the last 100 training episodes' success, SPL and reward, and
/// the losses.
pub fn progress_message(m: &serde_json::Value, total_updates: u64) -> String {
    let f = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
    format!(
        "update {}/{total_updates} | {:.0} steps/s | episodes {} | success {:.2} SPL {:.2} reward {:.2} | loss π {:.3} v {:.3} H {:.3}",
        m["update"].as_u64().unwrap_or(0),
        f("steps_per_second"),
        m["episodes"].as_u64().unwrap_or(0),
        f("success"),
        f("spl"),
        f("episode_reward"),
        f("policy_loss"),
        f("value_loss"),
        f("entropy"),
    )
}

/// The newest checkpoint's ONNX model under a run directory.
pub fn final_model(out: &std::path::Path) -> Option<PathBuf> {
    let root = out.join("checkpoints");
    let name = std::fs::read_to_string(root.join("latest")).ok()?;
    let m = root.join(name.trim()).join("model.onnx");
    m.is_file().then_some(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        train: TrainArgs,
    }

    fn args(extra: &[&str]) -> TrainArgs {
        Cli::parse_from(std::iter::once("train").chain(extra.iter().copied())).train
    }

    #[test]
    fn a_respawned_trainer_resumes_once_the_run_has_a_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        // No checkpoint yet: it starts over, as the first trainer did.
        assert_eq!(respawned_trainer_args(dir.path()), Vec::<String>::new());
        std::fs::create_dir_all(dir.path().join("checkpoints")).unwrap();
        std::fs::write(dir.path().join("checkpoints/latest"), "update-000003\n").unwrap();
        assert_eq!(
            respawned_trainer_args(dir.path()),
            vec![
                "--set".to_string(),
                format!("trainer.resume={:?}", dir.path().display().to_string())
            ]
        );
    }

    #[test]
    fn an_asynchronous_run_bounds_the_policy_lead_by_the_rollout_and_sync_runs_do_not() {
        let cores = std::thread::available_parallelism().unwrap().get();
        let s = default_settings(&args(&[]), 64);
        assert!(has(&s, "policy.max_actions_per_version=64"), "{s:?}");
        let threads = learner_threads(cores);
        assert!(has(&s, &format!("trainer.threads={threads}")), "{s:?}");
        assert_eq!([1, 2, 3, 16].map(learner_threads), [1, 1, 1, 8]);
        let s = default_settings(&args(&["--preset", "paper"]), 256);
        assert!(has(&s, "policy.max_actions_per_version=256"), "{s:?}");
        assert!(!s.iter().any(|x| x.starts_with("ppo.")), "{s:?}");
        assert!(default_settings(&args(&["--sync"]), 64).is_empty());
        // (tests/train.rs asks the trainer binary for the length.)
    }

    #[test]
    fn the_rollout_length_is_read_from_the_trainers_printed_config() {
        let printed =
            "run_id = \"r\"\n\n[trainer]\nenvs = 4\n\n[ppo]\nrollout_length = 256\nepochs = 4\n";
        assert_eq!(printed_rollout_length(printed), Ok(256));
        let err = printed_rollout_length("[ppo]\nepochs = 4\n").unwrap_err();
        assert!(err.contains("rollout_length"), "{err}");
        let err = printed_rollout_length("[ppo]\nrollout_length = -1\n").unwrap_err();
        assert!(err.contains("rollout_length"), "{err}");
        assert!(printed_rollout_length("mast-trainer 0.1.0").is_err());
    }

    #[test]
    fn the_run_description_holds_the_defaults_under_the_users_settings_under_the_agreed_ones() {
        let dir = tempfile::tempdir().unwrap();
        let user = dir.path().join("user.toml");
        std::fs::write(
            &user,
            "[trainer]\nthreads = 2\n[sim.task]\nmax_steps = 80\n",
        )
        .unwrap();
        let a = args(&[
            "--config",
            user.to_str().unwrap(),
            "--set",
            "sim.num_envs=9",
            "--set",
            "policy.max_actions_per_version=16",
            "--run-id",
            "r7",
        ]);
        let run = run_description(
            &a,
            &[
                "trainer.threads=1".into(),
                "policy.max_actions_per_version=64".into(),
            ],
        )
        .unwrap();
        let int = |k: &str| run.get(k).and_then(toml::Value::as_integer);
        // The user's file and --set beat the launcher's defaults ...
        assert_eq!(int("trainer.threads"), Some(2));
        assert_eq!(int("policy.max_actions_per_version"), Some(16));
        assert_eq!(int("sim.task.max_steps"), Some(80));
        // ... and the agreed envs beat the user's.
        assert_eq!(int("sim.num_envs"), Some(4));
        assert_eq!(int("trainer.envs"), Some(4));
        assert_eq!(run.run_id(), "r7");
        // Every agreed setting is in it as agreed.
        let mut agreed = RunDescription::resolve(None, &[], "r7", "mast").unwrap();
        agreed.agree(&agreed_settings(&a)).unwrap();
        for key in [
            "policy.variant",
            "trainer.out_dir",
            "sim.camera.width",
            "mapper.radius",
        ] {
            assert_eq!(run.get(key), agreed.get(key), "{key}");
            assert!(run.get(key).is_some(), "{key}");
        }
    }

    fn has(settings: &[String], s: &str) -> bool {
        settings.iter().any(|x| x == s)
    }

    #[test]
    fn the_services_agree_on_the_network_they_serve_and_train() {
        let s = agreed_settings(&args(&[
            "--variant",
            "mast",
            "--envs",
            "3",
            "--steps",
            "99",
        ]));
        for want in [
            "sim.num_envs=3",
            "trainer.envs=3",
            "sim.camera.width=64",
            "policy.variant=\"mast\"",
            "trainer.variant=\"mast\"",
            "policy.preset=\"cpu\"",
            "trainer.total_steps=99",
            "mapper.radius=4",
        ] {
            assert!(has(&s, want), "{want} missing from {s:?}");
        }
        // The paper preset: 128² images, a 32-cell map of 0.25 m cells, and
        // the preset for the trainer, whose `[ppo]` defaults follow it: no
        // `ppo.*` here, so a user's `--set ppo.…` stays in force.
        let s = agreed_settings(&args(&["--variant", "rgbd-occ-att", "--preset", "paper"]));
        for want in [
            "sim.camera.height=128",
            "mapper.radius=16",
            "mapper.cell_size=0.25",
            "trainer.preset=\"paper\"",
        ] {
            assert!(has(&s, want), "{want} missing from {s:?}");
        }
        assert!(!s.iter().any(|x| x.starts_with("ppo.")), "{s:?}");
        // No map, no mapper settings; rgbd alone runs without the mapper.
        let s = agreed_settings(&args(&["--variant", "rgbd"]));
        assert!(!s.iter().any(|x| x.starts_with("mapper.")), "{s:?}");
        assert!(!needs_mapper(Variant::Rgbd));
        assert!(
            needs_mapper(Variant::RgbdExp),
            "exploration reward reads coverage"
        );
        let s = agreed_settings(&args(&["--resume", "runs/a"]));
        assert!(has(&s, "trainer.resume=\"runs/a\""), "{s:?}");
        assert!(!s.iter().any(|x| x.starts_with("trainer.auto_resume")));
        // Without --resume a run starts over, whatever --out holds.
        let s = agreed_settings(&args(&[]));
        assert!(has(&s, "trainer.auto_resume=false"), "{s:?}");
        assert!(
            !s.iter().any(|x| x.contains("sync")),
            "asynchronous by default"
        );
        // --sync switches both ends of the weights topic.
        let s = agreed_settings(&args(&["--sync"]));
        assert!(
            has(&s, "trainer.sync=true") && has(&s, "policy.swap=\"sync\""),
            "{s:?}"
        );
    }

    #[test]
    fn the_evaluate_line_scores_the_model_on_the_task_it_learned() {
        let a = args(&[
            "--variant",
            "mast",
            "--config",
            "configs/tiny.toml",
            "--set",
            "sim.task.max_steps=80",
            "--set",
            "sim.num_envs=9",
            "--set",
            "sim.scene_file=\"it's.glb\"",
        ]);
        let line = evaluate_command(
            &a,
            Path::new("./target/release/mast"),
            Path::new("runs/m.onnx"),
        );
        assert_eq!(
            line,
            "./target/release/mast eval --model runs/m.onnx --config configs/tiny.toml \
             --set sim.task.max_steps=80 --set 'sim.scene_file=\"it'\\''s.glb\"' \
             --set sim.camera.width=64 --set sim.camera.height=64 --set mapper.radius=4",
            "the config, the user's settings but those eval manages (sim.num_envs), \
             the preset's sizes, quoted for a shell"
        );
        let a = args(&[
            "--variant",
            "rgbd",
            "--preset",
            "paper",
            "--namespace",
            "lab",
        ]);
        let line = evaluate_command(&a, Path::new("/opt/mast"), Path::new("m.onnx"));
        assert_eq!(
            line,
            "/opt/mast eval --model m.onnx --set sim.camera.width=128 --set sim.camera.height=128 \
             --namespace lab"
        );
        let a = args(&["--variant", "mast", "--preset", "paper"]);
        let line = evaluate_command(&a, Path::new("mast"), Path::new("m.onnx"));
        assert!(
            line.ends_with("--set mapper.radius=16 --set mapper.cell_size=0.25"),
            "{line}"
        );
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote(""), "''");
    }

    #[test]
    fn cores_busy_reads_each_cores_jiffies_between_two_readings() {
        let before = "cpu  10 0 10 80 0 0 0 0 0 0\ncpu0 5 0 5 40 0 0 0 0 0 0\ncpu1 5 0 5 40 0 0 0 0 0 0\nintr 1 2\n";
        // cpu0: 60 more jiffies, 45 of them busy (user, system, irq,
        // steal), 15 idle or iowait; cpu1: 100 more, 10 busy.
        let after = "cpu  x\ncpu0 35 0 15 50 5 3 0 2 0 0\ncpu1 10 0 10 130 0 0 0 0 0 0\ncpu2 1 1 1 1 1 1 1 1 0 0\n";
        let got = cores_busy(before, after);
        assert_eq!(got.len(), 2, "cpu2 was not in the first reading: {got:?}");
        assert!((got[0] - 45.0 / 60.0).abs() < 1e-12, "{got:?}");
        assert!((got[1] - 0.1).abs() < 1e-12, "{got:?}");
        assert!(cores_busy("", after).is_empty());
    }

    #[test]
    fn the_pipeline_line_says_where_the_run_waited() {
        let r = PipelineReport {
            cores_busy: vec![0.812, 0.74],
            run_seconds: 50.0,
            learner_idle_seconds: Some(10.0),
            rollout_wait_seconds: Some(5.0),
            sim_steps: 1000,
            action_wait_us: 3_100_000,
            sim_step_us: 690_000,
        };
        assert_eq!(
            r.line(),
            "mast train: cores busy 81 % 74 % (/proc/stat: every process on the machine) | \
             learner idle 20 % of the run (waiting for a rollout), a complete rollout waiting for the learner 10 % | \
             an env waited 3.10 ms a step for its action (mapper, policy, bus) and 0.69 ms for the sim to step it"
        );
        let none = PipelineReport {
            cores_busy: vec![],
            learner_idle_seconds: None,
            sim_steps: 0,
            ..r
        };
        assert_eq!(none.line(), "mast train: pipeline: nothing measured");
    }

    #[test]
    fn cpu_per_step_is_each_service_in_loop_order() {
        let cpu: std::collections::BTreeMap<String, Duration> = [
            ("trainer", 8.0),
            ("launcher", 0.5),
            ("sim", 4.0),
            ("policy", 3.5),
        ]
        .into_iter()
        .map(|(n, s)| (n.to_string(), Duration::from_secs_f64(s)))
        .collect();
        assert_eq!(
            cpu_per_step_line(&cpu, 1000).unwrap(),
            "mast train: CPU-ms per env step: sim 4.00, policy 3.50, trainer 8.00, launcher 0.50 \
             | total 16.00 (launcher = the router and this console; /proc, over 1000 env steps)"
        );
        assert_eq!(cpu_per_step_line(&cpu, 0), None);
        assert_eq!(cpu_per_step_line(&Default::default(), 5), None);
    }

    fn status(counters: &[(&str, u64)]) -> Status {
        let mut s = Status::new(
            "trainer",
            "r",
            mast_msgs::ServiceState::Running,
            "collecting: update 0/4, rollout 10/256 steps".into(),
        );
        s.counters = counters.iter().map(|(k, v)| (k.to_string(), *v)).collect();
        s
    }

    #[test]
    fn the_bar_follows_the_trainer_and_shows_the_last_update() {
        let dir = tempfile::tempdir().unwrap();
        let bar = ProgressBar::hidden();
        let mut shown = None;
        // Before the first update: the collected steps and the trainer's state.
        let st = status(&[
            ("total_steps", 1024),
            ("env_steps", 0),
            ("rollout_steps", 10),
            ("updates", 0),
        ]);
        show_progress(&bar, &st, dir.path(), &mut shown);
        assert_eq!((bar.position(), bar.length()), (10, Some(1024)));
        assert_eq!(
            bar.message(),
            "collecting: update 0/4, rollout 10/256 steps"
        );
        // Update 1 is in the status before its metrics line is written: the
        // message waits for the line of that update.
        let st = status(&[
            ("total_steps", 1024),
            ("env_steps", 256),
            ("rollout_steps", 30),
            ("updates", 1),
            ("total_updates", 4),
        ]);
        std::fs::write(dir.path().join("metrics.jsonl"), "{\"update\": 0}\n").unwrap();
        show_progress(&bar, &st, dir.path(), &mut shown);
        assert_eq!(bar.position(), 286);
        assert_eq!(shown, None);
        let line = r#"{"update":1,"env_steps":256,"steps_per_second":301.4,"episodes":17,"success":0.5,"spl":0.375,"episode_reward":1.875,"policy_loss":0.0321,"value_loss":0.292,"entropy":0.7771}"#;
        std::fs::write(dir.path().join("metrics.jsonl"), format!("{line}\n")).unwrap();
        show_progress(&bar, &st, dir.path(), &mut shown);
        assert_eq!(shown, Some(1));
        assert_eq!(
            bar.message(),
            "update 1/4 | 301 steps/s | episodes 17 | success 0.50 SPL 0.38 reward 1.88 | loss π 0.032 v 0.292 H 0.777"
        );
        // Never past the budget.
        let st = status(&[
            ("total_steps", 1024),
            ("env_steps", 1024),
            ("rollout_steps", 256),
            ("updates", 1),
        ]);
        show_progress(&bar, &st, dir.path(), &mut shown);
        assert_eq!(bar.position(), 1024);
    }
}
