//! `mast-policy bench`: inference latency per batch and env-steps/s for 1, 8
//! and 32 envs, next to the FLOPs per step.

use crate::runtime::{Batch, PolicySession, RuntimeError};
use mast_model::{export, ModelConfig, SeededInit};
use std::time::Instant;

/// One measured configuration.
#[derive(Debug, Clone)]
pub struct BenchRow {
    pub name: String,
    pub batch: usize,
    pub ms_per_batch: f64,
    pub env_steps_per_s: f64,
    pub mflop_per_step: f64,
    pub gflop_per_s: f64,
}

/// Times `runs` batches of each size (median) for `cfg`.
pub fn bench(
    name: &str,
    cfg: &ModelConfig,
    batches: &[usize],
    runs: usize,
    threads: usize,
) -> Result<Vec<BenchRow>, RuntimeError> {
    let model =
        export(cfg, &mut SeededInit::new(0)).map_err(|e| RuntimeError::Model(e.to_string()))?;
    let mut session = PolicySession::new(&model.bytes, threads)?;
    let px = (cfg.image_size * cfg.image_size) as usize;
    let h = cfg.hidden as usize;
    let mut rows = Vec::new();
    for &n in batches {
        let b = Batch {
            batch: n,
            rgbd: (0..n * 4 * px).map(|i| (i % 255) as f32 / 255.0).collect(),
            map: cfg.map_channels().map(|c| {
                (0..n * (c * cfg.map_side * cfg.map_side) as usize)
                    .map(|i| (i % 5 == 0) as u8 as f32)
                    .collect()
            }),
            goal: vec![0.5; n * 3],
            prev_action: vec![1; n],
            h0: vec![0.1; n * h],
            not_done: vec![1.0; n],
        };
        session.run(&b)?; // warm-up
        let mut times: Vec<f64> = (0..runs)
            .map(|_| {
                let t = Instant::now();
                session.run(&b).map(|_| t.elapsed().as_secs_f64())
            })
            .collect::<Result<_, _>>()?;
        times.sort_by(f64::total_cmp);
        let ms = times[times.len() / 2] * 1e3;
        let flops = cfg.flops() as f64;
        rows.push(BenchRow {
            name: name.to_string(),
            batch: n,
            ms_per_batch: ms,
            env_steps_per_s: n as f64 / (ms / 1e3),
            mflop_per_step: flops / 1e6,
            gflop_per_s: flops * n as f64 / (ms / 1e3) / 1e9,
        });
    }
    Ok(rows)
}
