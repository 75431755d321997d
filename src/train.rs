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

use crate::console;
use crate::launcher::{self, TelemetryTarget, UpOptions};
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
    /// Environments the sim runs in parallel.
    #[arg(long, default_value_t = 4)]
    pub envs: u32,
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
    /// Endpoint the router listens on.
    #[arg(long, default_value = mast_bus::config::DEFAULT_ROUTER_ENDPOINT)]
    pub router: String,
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
        format!("trainer.envs={}", a.envs),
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
    if a.preset == Preset::Paper {
        s.extend(["ppo.rollout_length=256", "ppo.learning_rate=0.0001"].map(String::from));
    }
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
    if let Some(c) = &a.config {
        anyhow::ensure!(c.is_file(), "--config {}: no such file", c.display());
    }
    if let Some(r) = &a.resume {
        anyhow::ensure!(
            r.exists(),
            "--resume {}: no such checkpoint or run directory",
            r.display()
        );
    }
    let dir = launcher::service_dir()?;
    anyhow::ensure!(
        launcher::service_binary(&dir, "trainer").is_some(),
        "no mast-trainer binary next to {} (build the workspace: ./scripts/mast builds it)",
        dir.display()
    );
    if !a.verbose && std::env::var_os("RUST_LOG").is_none() {
        // The sim logs every episode; training runs thousands.
        std::env::set_var("RUST_LOG", "info,mast_sim=warn,zenoh=warn");
    }
    let mut child_args = vec![
        "--run-id".to_string(),
        a.run_id.clone(),
        "--namespace".into(),
        a.namespace.clone(),
    ];
    if let Some(c) = &a.config {
        child_args.push("--config".into());
        child_args.push(c.display().to_string());
    }
    // The user's settings first, the agreed ones last (they win).
    for s in a.set.iter().cloned().chain(agreed_settings(a)) {
        child_args.push("--set".into());
        child_args.push(s);
    }
    let mut without = vec![];
    if !needs_mapper(a.variant) {
        without.push("mapper".to_string());
    }
    let opts = UpOptions {
        router: a.router.clone(),
        without,
        agent: None,
        episodes: None,
        child_args,
        namespace: a.namespace.clone(),
        record: a.record.clone(),
        record_topics: Vec::new(),
        telemetry: telemetry_target(a.viewer, a.rrd.as_ref()),
    };
    eprintln!(
        "mast train: {} ({:?} preset), {} env steps on {} envs; run directory {}",
        a.variant,
        a.preset,
        a.steps,
        a.envs,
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
    let status = mast_bus::subscribe(system.router(), &keys.status("trainer"), 64).await?;
    let shutdown = mast_bus::shutdown_signal();
    tokio::pin!(shutdown);
    let mut check = tokio::time::interval(Duration::from_millis(250));
    let mut last: Option<Status> = None;
    let mut shown_update = None;
    let mut outcome = Ok(());
    loop {
        tokio::select! {
            _ = &mut shutdown => {
                console::line(&format!("mast train: interrupted; the last checkpoint is in {}", a.out.join("checkpoints").display()));
                break;
            }
            s = status.recv_async() => {
                if let Ok(s) = s {
                    if let Ok(st) = decode::<Status>(&s.payload().to_bytes()) {
                        show_progress(&bar, &st, &a.out, &mut shown_update);
                        last = Some(st);
                    }
                }
            }
            _ = check.tick() => {
                let gone = system.reap();
                if let Some((_, st)) = gone.iter().find(|(n, _)| n == "trainer") {
                    if !st.success() {
                        outcome = Err(anyhow::anyhow!("the trainer failed ({st}); see its log above"));
                    }
                    break;
                }
                if let Some((name, st)) = gone.first() {
                    outcome = Err(anyhow::anyhow!("{name} exited ({st}) during training"));
                    break;
                }
            }
        }
    }
    system.stop_quietly().await;
    console::clear();
    outcome?;
    let model = final_model(&a.out);
    let metrics = std::fs::read_to_string(a.out.join("metrics.jsonl")).unwrap_or_default();
    match metrics.lines().last().and_then(|l| serde_json::from_str::<serde_json::Value>(l).ok()) {
        Some(m) => eprintln!(
            "mast train: update {} | {} env steps | {} episodes | success {:.2} SPL {:.2} (last 100 training episodes)",
            m["update"], m["env_steps"], m["episodes"],
            m["success"].as_f64().unwrap_or(0.0), m["spl"].as_f64().unwrap_or(0.0)
        ),
        None => {
            if let Some(st) = last {
                eprintln!("mast train: {}", st.detail);
            }
        }
    }
    match model {
        Some(m) => {
            let side = ModelConfig::preset(a.variant, a.preset).image_size;
            println!(
                "model: {m}\nmetrics: {metrics}\nevaluate: mast eval --model {m} --set sim.camera.width={side} --set sim.camera.height={side}",
                m = m.display(),
                metrics = a.out.join("metrics.jsonl").display(),
            )
        }
        None => println!("no checkpoint was written (the budget ended before the first update)"),
    }
    Ok(())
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
        bar.set_message(format!("{}: {}", st.state, st.detail));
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
        // The paper preset: 128² images, a 32-cell map of 0.25 m cells, the
        // paper's rollout and learning rate.
        let s = agreed_settings(&args(&["--variant", "rgbd-occ-att", "--preset", "paper"]));
        for want in [
            "sim.camera.height=128",
            "mapper.radius=16",
            "mapper.cell_size=0.25",
            "ppo.rollout_length=256",
            "ppo.learning_rate=0.0001",
        ] {
            assert!(has(&s, want), "{want} missing from {s:?}");
        }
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

    fn status(counters: &[(&str, u64)]) -> Status {
        Status {
            version: mast_msgs::PROTOCOL_VERSION,
            service: "trainer".into(),
            run_id: "r".into(),
            state: "collecting".into(),
            detail: "update 0/4, rollout 10/256 steps".into(),
            counters: counters.iter().map(|(k, v)| (k.to_string(), *v)).collect(),
        }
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
