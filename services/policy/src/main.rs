//! `mast-policy`: the policy service, its start models and its benchmark.

use clap::{Parser, Subcommand};
use mast_bus::{main_support, CommonArgs};
use mast_model::{export, ModelConfig, Preset, SeededInit, Variant};
use mast_policy::service::{self, PolicyServiceConfig};
use std::path::PathBuf;
use std::process::ExitCode;

const NAME: &str = "mast-policy";

#[derive(Parser)]
#[command(
    name = "mast-policy",
    version,
    about = "MaAST inference with ONNX Runtime over Zenoh"
)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    /// Take the most likely action instead of sampling (sets `policy.deterministic`).
    #[arg(long, global = true)]
    deterministic: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Run the service (the default).
    Serve,
    /// Print the configuration in force as TOML.
    PrintConfig,
    /// Write a seeded, randomly initialised model.
    InitModel {
        #[arg(long)]
        variant: Variant,
        #[arg(long = "config", default_value = "cpu")]
        preset: Preset,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Print what the start model reads (`policy.model`, or the seeded
    /// network of `policy.variant`, `policy.preset` and `[model]`), as
    /// TOML: `image_size`, and `map_side` and `map_channels` for a map
    /// variant. `mast up` sets the camera and the map from it.
    Interface,
    /// Inference latency per batch and env-steps/s at 64² for the cpu and paper configs.
    Bench {
        #[arg(long, value_delimiter = ',', default_value = "1,8,32")]
        batches: Vec<usize>,
        #[arg(long, default_value_t = 20)]
        runs: usize,
        #[arg(long, default_value_t = 1)]
        threads: usize,
        #[arg(long, default_value = "mast")]
        variant: Variant,
    },
}

fn main() -> ExitCode {
    mast_bus::init_logging();
    let cli = Cli::parse();
    let mut cfg: PolicyServiceConfig =
        match main_support::load_config(NAME, &cli.common, |_: &PolicyServiceConfig| {
            Ok::<_, String>(())
        }) {
            Ok(c) => c,
            Err(code) => return code,
        };
    cfg.policy.deterministic |= cli.deterministic;
    let result: Result<(), String> = match cli.command.unwrap_or(Command::Serve) {
        Command::Serve => mast_bus::serve(|shutdown| service::run(cfg, shutdown)),
        Command::PrintConfig => mast_bus::config::to_toml(&cfg).map(|t| print!("{t}")),
        Command::Interface => service::start_model(&cfg.policy, &cfg.model)
            .and_then(|bytes| {
                mast_policy::runtime::PolicySession::new(&bytes, 1).map_err(|e| e.to_string())
            })
            .map(|session| {
                let i = &session.interface;
                println!("image_size = {}", i.image_size);
                if let Some((channels, side)) = i.map {
                    println!("map_side = {side}\nmap_channels = {channels}");
                }
            }),
        Command::InitModel {
            variant,
            preset,
            seed,
            out,
        } => export(
            &ModelConfig::preset(variant, preset).with_settings(&cfg.model),
            &mut SeededInit::new(seed),
        )
        .map_err(|e| e.to_string())
        .and_then(|m| {
            std::fs::write(&out, &m.bytes).map_err(|e| format!("{}: {e}", out.display()))?;
            eprintln!(
                "wrote {} ({variant}, {preset:?}, seed {seed}, {} parameters, sha256 {})",
                out.display(),
                m.parameter_count(),
                service::sha256_hex(&m.bytes)
            );
            Ok(())
        }),
        Command::Bench {
            batches,
            runs,
            threads,
            variant,
        } => {
            println!("| config | envs per batch | ms per batch | env-steps/s | MFLOP per step | GFLOP/s |");
            println!("| --- | --- | --- | --- | --- | --- |");
            let mut res = Ok(());
            for preset in [Preset::Cpu, Preset::Paper] {
                let mut mc = ModelConfig::preset(variant, preset);
                mc.image_size = 64;
                let name = format!("{variant} {preset:?}").to_lowercase();
                match mast_policy::bench::bench(&name, &mc, &batches, runs, threads) {
                    Ok(rows) => {
                        for r in rows {
                            println!(
                                "| {} | {} | {:.2} | {:.0} | {:.1} | {:.1} |",
                                r.name,
                                r.batch,
                                r.ms_per_batch,
                                r.env_steps_per_s,
                                r.mflop_per_step,
                                r.gflop_per_s
                            );
                        }
                    }
                    Err(e) => res = Err(e.to_string()),
                }
            }
            res
        }
    };
    main_support::exit(NAME, result)
}
