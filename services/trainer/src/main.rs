//! `mast-trainer`: the trainer service, its configuration and its benchmark.
//! The configuration's `[ppo]` defaults follow `trainer.preset`
//! (docs/trainer.md): `mast-trainer --set trainer.preset='"paper"'
//! print-config` shows the paper's PPO.

use clap::{Args, Subcommand};
use mast_bus::main_support::{self, ServiceBinary, Shutdown};
use mast_bus::CommonArgs;
use mast_model::{Preset, Variant};
use mast_trainer::ppo::PpoConfig;
use mast_trainer::service::{self, TrainerServiceConfig};
use std::path::PathBuf;
use std::process::ExitCode;

struct Trainer;

#[derive(Args)]
struct Flags {
    /// Continue from a checkpoint or a run directory (sets `trainer.resume`).
    #[arg(long, global = true)]
    resume: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Tool {
    /// Time one PPO update on synthetic data per variant and preset.
    Bench {
        #[arg(long, value_delimiter = ',', default_value = "rgbd,rgbd-occ,mast")]
        variants: Vec<Variant>,
        #[arg(long, value_delimiter = ',', default_value = "cpu")]
        presets: Vec<Preset>,
        /// Envs per rollout (the rollout length comes from `ppo.rollout_length`).
        #[arg(long, default_value_t = 4)]
        envs: usize,
        #[arg(long, default_value_t = 3)]
        runs: usize,
        #[arg(long, default_value_t = 1)]
        threads: i32,
    },
    /// Print how the image and the map enter the fusion (each branch's
    /// norm, the image's share of the fusion input) and how peaked the map
    /// attention is, at init (`trainer.variant`, `trainer.preset`,
    /// `[model]`, `trainer.init_seed`) or for a checkpoint.
    Inspect {
        /// A checkpoint, or a run directory (its latest checkpoint).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
    },
}

impl ServiceBinary for Trainer {
    const NAME: &'static str = "mast-trainer";
    const ABOUT: &'static str = "Recurrent PPO for MaAST over Zenoh";
    type Config = TrainerServiceConfig;
    type Flags = Flags;
    type Tools = Tool;
    type Error = mast_bus::BusError;

    fn load(common: &CommonArgs) -> Result<TrainerServiceConfig, ExitCode> {
        load_config(common)
    }

    fn apply_flags(cfg: &mut TrainerServiceConfig, flags: Flags) {
        if let Some(r) = flags.resume {
            cfg.trainer.resume = Some(r);
        }
    }

    async fn serve(cfg: TrainerServiceConfig, shutdown: Shutdown) -> Result<(), Self::Error> {
        service::run(cfg, shutdown).await
    }

    fn tool(cfg: TrainerServiceConfig, tool: Tool) -> Result<(), String> {
        match tool {
            Tool::Bench {
                variants,
                presets,
                envs,
                runs,
                threads,
            } => {
                bench(&cfg, &variants, &presets, envs, runs, threads);
                Ok(())
            }
            Tool::Inspect { checkpoint } => inspect(&cfg, checkpoint.as_deref()),
        }
    }
}

/// The configuration in force, checked: the `[ppo]` defaults are those of
/// `trainer.preset` ([`PpoConfig::for_preset`]: the paper's PPO for
/// `paper`), and every key the file, the environment or `--set` gives wins
/// over them. A bad configuration is reported on stderr and gives the
/// exit code.
fn load_config(common: &CommonArgs) -> Result<TrainerServiceConfig, ExitCode> {
    main_support::load_config_with_defaults(
        Trainer::NAME,
        common,
        |first: &TrainerServiceConfig| {
            let ppo = PpoConfig::for_preset(first.trainer.preset);
            // Loaded over `PpoConfig::default()`, the cpu preset's: again
            // over another preset's.
            (ppo != PpoConfig::default()).then(|| TrainerServiceConfig {
                ppo,
                ..TrainerServiceConfig::default()
            })
        },
        |c: &TrainerServiceConfig| c.ppo.validate(c.trainer.envs),
    )
}

fn main() -> ExitCode {
    main_support::service_main::<Trainer>()
}

/// `mast-trainer bench`: one PPO update per variant and preset, against
/// the core's peak measured in the same run.
fn bench(
    cfg: &TrainerServiceConfig,
    variants: &[Variant],
    presets: &[Preset],
    envs: usize,
    runs: usize,
    threads: i32,
) {
    println!(
        "PPO update: {} envs × {} steps, {} epochs × {} minibatches, {threads} thread(s)",
        envs, cfg.ppo.rollout_length, cfg.ppo.epochs, cfg.ppo.minibatches
    );
    let rows = mast_trainer::bench::bench(variants, presets, &cfg.ppo, envs, runs, threads);
    // Measured after the updates, on the same threads: the peak the
    // update's GFLOP/s is read against.
    let peak = mast_trainer::bench::matmul_gflops(512, 0.5);
    println!(
        "| variant | preset | parameters | s/update | samples/s | ms/minibatch | GFLOP/update | GFLOP/s | of peak |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for r in rows {
        println!(
            "| {} | {:?} | {} | {:.3} | {:.0} | {:.1} | {:.1} | {:.2} | {:.0} % |",
            r.variant,
            r.preset,
            r.parameters,
            r.seconds_per_update,
            r.samples_per_second,
            r.seconds_per_minibatch * 1e3,
            r.flops_per_update / 1e9,
            r.gflops,
            100.0 * r.gflops / peak
        );
    }
    println!(
        "peak: {peak:.2} GFLOP/s fp32 ({threads} thread(s)), a 512 × 512 matrix product through libtorch, best of 3"
    );
}

/// `mast-trainer inspect`: one line per measure of
/// [`mast_model::inspect::inspect`].
fn inspect(cfg: &TrainerServiceConfig, checkpoint: Option<&std::path::Path>) -> Result<(), String> {
    let (model, weights, what) = match checkpoint {
        Some(path) => {
            let dir = mast_trainer::checkpoint::resolve(path).map_err(|e| e.to_string())?;
            let (model, weights) =
                mast_trainer::checkpoint::read_weights(&dir).map_err(|e| e.to_string())?;
            (model, weights, dir.display().to_string())
        }
        None => {
            let t = &cfg.trainer;
            let model =
                mast_model::ModelConfig::preset(t.variant, t.preset).with_settings(&cfg.model);
            let weights =
                mast_model::NamedWeights::seeded(&model, t.init_seed).map_err(|e| e.to_string())?;
            (
                model,
                weights,
                format!("{:?} preset at init, seed {}", t.preset, t.init_seed),
            )
        }
    };
    let i = mast_model::inspect::inspect(&model, &weights, 1).map_err(|e| e.to_string())?;
    println!(
        "{} (map position {}), {what}; {} probe samples",
        model.variant,
        model.map_position,
        mast_model::inspect::PROBE_BATCH
    );
    println!("visual embedding norm: {:.3}", i.visual_norm);
    match (i.map_norm, i.image_share) {
        (Some(m), Some(share)) => {
            println!("map embedding norm: {m:.3}");
            println!("image share of the fusion input: {:.1} %", 100.0 * share);
        }
        _ => println!("no map branch"),
    }
    if let Some((mean, least)) = i.attention_min_over_max {
        println!(
            "map attention min/max per cell: {mean:.3} mean, {least:.3} for the most peaked (1 = flat)"
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn args(config: Option<&Path>, set: &[&str]) -> CommonArgs {
        CommonArgs {
            config: config.map(Path::to_path_buf),
            set: set.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        }
    }

    fn load(config: Option<&Path>, set: &[&str]) -> TrainerServiceConfig {
        load_config(&args(config, set)).expect("a valid configuration")
    }

    const PAPER: &str = "trainer.preset=\"paper\"";

    #[test]
    fn the_paper_preset_trains_the_papers_ppo_but_for_the_keys_set() {
        assert_eq!(load(None, &[]).ppo, PpoConfig::default());
        let c = load(None, &[PAPER]);
        assert_eq!(c.trainer.preset, Preset::Paper);
        assert_eq!(c.ppo, PpoConfig::paper());
        let p = &c.ppo;
        assert_eq!(
            (p.epochs, p.lr_decay, p.learning_rate, p.rollout_length),
            (4, true, 1e-4, 256)
        );
        // Only `[ppo]` follows the preset.
        assert_eq!(
            TrainerServiceConfig {
                ppo: PpoConfig::default(),
                trainer: Default::default(),
                ..c
            },
            TrainerServiceConfig::default()
        );
        // A `--set` wins over the preset's default.
        let c = load(None, &[PAPER, "ppo.epochs=3"]);
        assert_eq!(
            c.ppo,
            PpoConfig {
                epochs: 3,
                ..PpoConfig::paper()
            }
        );
        // So do the file's keys, whichever layer chose the preset.
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("trainer.toml");
        std::fs::write(
            &file,
            "[trainer]\npreset = \"paper\"\n[ppo]\nrollout_length = 32\nlr_decay = false\n",
        )
        .unwrap();
        let c = load(Some(&file), &[]);
        assert_eq!(
            c.ppo,
            PpoConfig {
                rollout_length: 32,
                lr_decay: false,
                ..PpoConfig::paper()
            }
        );
        let c = load(Some(&file), &["ppo.rollout_length=128"]);
        assert_eq!((c.ppo.rollout_length, c.ppo.epochs), (128, 4));
        // The file's keys over the cpu preset's defaults.
        let c = load(Some(&file), &["trainer.preset=\"cpu\""]);
        assert_eq!(
            c.ppo,
            PpoConfig {
                rollout_length: 32,
                lr_decay: false,
                ..PpoConfig::default()
            }
        );
    }

    #[test]
    fn a_bad_setting_over_the_paper_preset_stops_start_up() {
        let bad = |set: &[&str]| load_config(&args(None, set)).unwrap_err();
        let usage = ExitCode::from(main_support::BAD_CONFIG);
        // Refused by the check, by the loader (unknown key) and for the preset.
        assert_eq!(bad(&[PAPER, "ppo.epochs=0"]), usage);
        assert_eq!(bad(&[PAPER, "ppo.epoch=3"]), usage);
        assert_eq!(bad(&["trainer.preset=\"large\""]), usage);
        // The paper's 2 minibatches must divide the envs.
        assert_eq!(bad(&[PAPER, "trainer.envs=3"]), usage);
        assert_eq!(load(None, &[PAPER, "trainer.envs=6"]).ppo.minibatches, 2);
    }
}
