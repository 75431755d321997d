//! `mast-policy`: the policy service, its start models and its benchmark.

use clap::{Args, Subcommand};
use mast_bus::main_support::{self, ServiceBinary, Shutdown};
use mast_model::{export, ModelConfig, Preset, SeededInit, Variant};
use mast_policy::service::{self, PolicyServiceConfig};
use std::path::PathBuf;
use std::process::ExitCode;

struct Policy;

#[derive(Args)]
struct Flags {
    /// Take the most likely action instead of sampling (sets `policy.deterministic`).
    #[arg(long, global = true)]
    deterministic: bool,
}

#[derive(Subcommand)]
enum Tool {
    /// Write a seeded, randomly initialised model.
    InitModel {
        #[arg(long)]
        variant: Variant,
        #[arg(long, default_value = "cpu")]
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
    /// Inference latency per batch and env-steps/s at 64² for the cpu and paper presets.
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

impl ServiceBinary for Policy {
    const NAME: &'static str = "mast-policy";
    const ABOUT: &'static str = "MaAST inference with ONNX Runtime over Zenoh";
    type Config = PolicyServiceConfig;
    type Flags = Flags;
    type Tools = Tool;
    type Error = mast_bus::BusError;

    fn apply_flags(cfg: &mut PolicyServiceConfig, flags: Flags) {
        cfg.policy.deterministic |= flags.deterministic;
    }

    async fn serve(cfg: PolicyServiceConfig, shutdown: Shutdown) -> Result<(), Self::Error> {
        service::run(cfg, shutdown).await
    }

    fn tool(cfg: PolicyServiceConfig, tool: Tool) -> Result<(), String> {
        match tool {
            Tool::Interface => interface(&cfg),
            Tool::InitModel {
                variant,
                preset,
                seed,
                out,
            } => init_model(&cfg, variant, preset, seed, &out),
            Tool::Bench {
                batches,
                runs,
                threads,
                variant,
            } => bench(&batches, runs, threads, variant),
        }
    }
}

fn interface(cfg: &PolicyServiceConfig) -> Result<(), String> {
    let bytes = service::start_model(&cfg.policy, &cfg.model)?;
    let session = mast_policy::runtime::PolicySession::new(&bytes, 1).map_err(|e| e.to_string())?;
    let i = &session.interface;
    println!("image_size = {}", i.image_size);
    if let Some((channels, side)) = i.map {
        println!("map_side = {side}\nmap_channels = {channels}");
    }
    Ok(())
}

fn init_model(
    cfg: &PolicyServiceConfig,
    variant: Variant,
    preset: Preset,
    seed: u64,
    out: &std::path::Path,
) -> Result<(), String> {
    let m = export(
        &ModelConfig::preset(variant, preset).with_settings(&cfg.model),
        &mut SeededInit::new(seed),
    )
    .map_err(|e| e.to_string())?;
    std::fs::write(out, &m.bytes).map_err(|e| format!("{}: {e}", out.display()))?;
    eprintln!(
        "wrote {} ({variant}, {preset:?}, seed {seed}, {} parameters, sha256 {})",
        out.display(),
        m.parameter_count(),
        service::sha256_hex(&m.bytes)
    );
    Ok(())
}

fn bench(batches: &[usize], runs: usize, threads: usize, variant: Variant) -> Result<(), String> {
    println!("| config | envs per batch | ms per batch | env-steps/s | MFLOP per step | GFLOP/s |");
    println!("| --- | --- | --- | --- | --- | --- |");
    for preset in [Preset::Cpu, Preset::Paper] {
        let mut mc = ModelConfig::preset(variant, preset);
        mc.image_size = 64;
        let name = format!("{variant} {preset:?}").to_lowercase();
        let rows = mast_policy::bench::bench(&name, &mc, batches, runs, threads)
            .map_err(|e| e.to_string())?;
        for r in rows {
            println!(
                "| {} | {} | {:.2} | {:.0} | {:.1} | {:.1} |",
                r.name, r.batch, r.ms_per_batch, r.env_steps_per_s, r.mflop_per_step, r.gflop_per_s
            );
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    main_support::service_main::<Policy>()
}
