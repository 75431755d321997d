//! `mast-trainer`: the trainer service, its configuration and its benchmark.

use clap::{Parser, Subcommand};
use mast_bus::{main_support, CommonArgs};
use mast_model::{Preset, Variant};
use mast_trainer::service::{self, TrainerServiceConfig};
use std::path::PathBuf;
use std::process::ExitCode;

const NAME: &str = "mast-trainer";

#[derive(Parser)]
#[command(
    name = "mast-trainer",
    version,
    about = "Recurrent PPO for MaAST over Zenoh"
)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    /// Continue from a checkpoint or a run directory (sets `trainer.resume`).
    #[arg(long, global = true)]
    resume: Option<PathBuf>,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Run the service (the default).
    Serve,
    /// Print the configuration in force as TOML.
    PrintConfig,
    /// Time one PPO update on synthetic data per variant and preset.
    Bench {
        #[arg(long, value_delimiter = ',', default_value = "rgbd,rgbd-occ,mast")]
        variants: Vec<Variant>,
        #[arg(long = "config", value_delimiter = ',', default_value = "cpu")]
        presets: Vec<Preset>,
        /// Envs per rollout (the rollout length comes from `ppo.rollout_length`).
        #[arg(long, default_value_t = 4)]
        envs: usize,
        #[arg(long, default_value_t = 3)]
        runs: usize,
        #[arg(long, default_value_t = 1)]
        threads: i32,
    },
}

fn main() -> ExitCode {
    mast_bus::init_logging();
    let cli = Cli::parse();
    let mut cfg: TrainerServiceConfig =
        match main_support::load_config(NAME, &cli.common, |c: &TrainerServiceConfig| {
            c.ppo.validate(c.trainer.envs)
        }) {
            Ok(c) => c,
            Err(code) => return code,
        };
    if let Some(r) = cli.resume {
        cfg.trainer.resume = Some(r);
    }
    let result = match cli.command.unwrap_or(Command::Serve) {
        Command::Serve => mast_bus::serve(|shutdown| service::run(cfg, shutdown)),
        Command::PrintConfig => mast_bus::config::to_toml(&cfg).map(|t| print!("{t}")),
        Command::Bench {
            variants,
            presets,
            envs,
            runs,
            threads,
        } => {
            println!(
                "PPO update: {} envs × {} steps, {} epochs × {} minibatches, {threads} thread(s)",
                envs, cfg.ppo.rollout_length, cfg.ppo.epochs, cfg.ppo.minibatches
            );
            let rows =
                mast_trainer::bench::bench(&variants, &presets, &cfg.ppo, envs, runs, threads);
            // Measured after the updates, on the same threads: the peak
            // the update's GFLOP/s is read against.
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
            Ok(())
        }
    };
    main_support::exit(NAME, result)
}
