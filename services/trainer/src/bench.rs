//! `mast-trainer bench`: one PPO update on synthetic data, timed, for each
//! variant and preset, with the GFLOP/s it reaches against what a plain
//! matrix product reaches on the same core in the same run; and the
//! synthetic rollouts the tests use.

use crate::network::{NetInputs, PolicyNet};
use crate::ppo::{Learner, PpoConfig, Rollout};
use mast_model::{ModelConfig, Preset, SeededInit, Variant};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::time::Instant;
use tch::{Device, Tensor};

/// A rollout of random inputs, actions and rewards (seeded), with an
/// episode start every 37 steps.
pub fn synthetic_rollout(cfg: &ModelConfig, steps: usize, envs: usize, seed: u64) -> Rollout {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let rows = (steps + 1) * envs;
    let img = cfg.image_size as usize;
    let mut uniform = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let rgbd = uniform(rows * 4 * img * img, 0.0, 1.0);
    let map = cfg.map_channels().map(|c| {
        let s = cfg.map_side as usize;
        uniform(rows * c as usize * s * s, 0.0, 1.0)
            .into_iter()
            .map(|u| if u < 0.1 { 1.0 } else { 0.0 })
            .collect::<Vec<f32>>()
    });
    let goal = uniform(rows * 3, -1.0, 1.0);
    let rewards = uniform(steps * envs, -0.1, 0.3);
    let draws = uniform(steps * envs + rows * 2, 0.0, 1.0);
    let not_done: Vec<f32> = (0..rows)
        .map(|i| if (i / envs) % 37 == 0 { 0.0 } else { 1.0 })
        .collect();
    let prev: Vec<i64> = (0..rows).map(|i| (draws[i] * 5.0) as i64 % 5).collect();
    let actions: Vec<i64> = (0..steps * envs)
        .map(|i| (draws[rows + i] * 4.0) as i64 % 4)
        .collect();
    let dones: Vec<bool> = (0..steps * envs)
        .map(|i| not_done.get(i + envs) == Some(&0.0))
        .collect();
    let n = rows as i64;
    let t = |v: &[f32], s: &[i64]| Tensor::from_slice(v).reshape(s);
    Rollout {
        steps,
        envs,
        inputs: NetInputs {
            rgbd: t(&rgbd, &[n, 4, img as i64, img as i64]),
            map: map.map(|m| {
                let s = cfg.map_side as i64;
                t(&m, &[n, cfg.map_channels().unwrap() as i64, s, s])
            }),
            goal: t(&goal, &[n, 3]),
            prev_action: Tensor::from_slice(&prev),
        },
        not_done: t(&not_done, &[n]),
        h0: Tensor::zeros(
            [envs as i64, cfg.hidden as i64],
            (tch::Kind::Float, Device::Cpu),
        ),
        actions: Tensor::from_slice(&actions),
        behaviour_log_prob: Tensor::from_slice(&vec![(0.25f32).ln(); steps * envs]),
        rewards,
        dones,
    }
}

/// One measured configuration.
pub struct BenchRow {
    pub variant: Variant,
    pub preset: Preset,
    pub parameters: usize,
    pub samples: usize,
    pub seconds_per_update: f64,
    pub samples_per_second: f64,
    pub seconds_per_minibatch: f64,
    /// Floating-point operations of one update ([`update_flops`]).
    pub flops_per_update: f64,
    /// What the update reaches: `flops_per_update / seconds_per_update`, in
    /// GFLOP/s.
    pub gflops: f64,
}

/// Floating-point operations of one PPO update over `steps × envs` samples:
/// the values recomputed without gradient over the rollout and its bootstrap
/// row (one forward pass each), then every epoch a forward and a backward
/// pass over every sample. A backward pass costs about two forward passes
/// (a gradient for the activations and one for the weights), the usual
/// estimate; the forward pass is [`ModelConfig::flops`], which leaves out
/// activations, norms and softmax (a few percent).
pub fn update_flops(cfg: &ModelConfig, ppo: &PpoConfig, steps: usize, envs: usize) -> f64 {
    let forward = cfg.flops() as f64;
    let values = ((steps + 1) * envs) as f64 * forward;
    let training = ppo.epochs as f64 * (steps * envs) as f64 * 3.0 * forward;
    values + training
}

/// The fp32 rate of this core through libtorch's own matrix product, in
/// GFLOP/s: an `n × n` by `n × n` product (2n³ operations) repeated for at
/// least `min_seconds`, best of three. It is the yardstick for the PPO
/// update's GFLOP/s: the same library, threads and machine, measured in the
/// same run, so a busy machine lowers both alike.
pub fn matmul_gflops(n: i64, min_seconds: f64) -> f64 {
    let opts = (tch::Kind::Float, Device::Cpu);
    let a = Tensor::rand([n, n], opts);
    let b = Tensor::rand([n, n], opts);
    let _ = a.matmul(&b); // warm-up: allocation, library init
    let per_product = 2.0 * (n as f64).powi(3);
    let mut best = 0f64;
    for _ in 0..3 {
        let start = Instant::now();
        let mut products = 0u64;
        while start.elapsed().as_secs_f64() < min_seconds || products == 0 {
            let c = a.matmul(&b);
            std::hint::black_box(&c);
            products += 1;
        }
        let rate = products as f64 * per_product / start.elapsed().as_secs_f64() / 1e9;
        best = best.max(rate);
    }
    best
}

/// Times `runs` PPO updates (after one warm-up) per configuration.
pub fn bench(
    variants: &[Variant],
    presets: &[Preset],
    ppo: &PpoConfig,
    envs: usize,
    runs: usize,
    threads: i32,
) -> Vec<BenchRow> {
    tch::set_num_threads(threads.max(1));
    let mut out = Vec::new();
    for &preset in presets {
        for &variant in variants {
            let cfg = ModelConfig::preset(variant, preset);
            let net = PolicyNet::new(&cfg, &mut SeededInit::new(0), Device::Cpu).expect("preset");
            let parameters = net.parameter_count();
            let steps = ppo.rollout_length as usize;
            let rollout = synthetic_rollout(&cfg, steps, envs, 1);
            let mut learner = Learner::new(net, ppo.clone(), 1000, 0);
            learner.update(&rollout);
            let start = Instant::now();
            for _ in 0..runs.max(1) {
                learner.update(&rollout);
            }
            let per = start.elapsed().as_secs_f64() / runs.max(1) as f64;
            let samples = steps * envs;
            let minibatches = (ppo.epochs * ppo.minibatches) as f64;
            let flops = update_flops(&cfg, ppo, steps, envs);
            out.push(BenchRow {
                variant,
                preset,
                parameters,
                samples,
                seconds_per_update: per,
                samples_per_second: samples as f64 / per,
                seconds_per_minibatch: per / minibatches,
                flops_per_update: flops,
                gflops: flops / per / 1e9,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_update_counts_one_forward_for_values_and_three_per_epoch() {
        let cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
        let forward = cfg.flops() as f64;
        let ppo = PpoConfig {
            epochs: 4,
            ..PpoConfig::default()
        };
        // 64 steps × 8 envs: 65 × 8 value rows, then 4 epochs of 512
        // samples at forward + backward (3 forward passes' worth).
        let want = forward * (65.0 * 8.0 + 4.0 * 512.0 * 3.0);
        assert_eq!(update_flops(&cfg, &ppo, 64, 8), want);
        let twice = PpoConfig { epochs: 8, ..ppo };
        let more = update_flops(&cfg, &twice, 64, 8) - update_flops(&cfg, &ppo, 64, 8);
        assert_eq!(more, forward * 4.0 * 512.0 * 3.0);
    }

    #[test]
    fn the_matmul_probe_counts_two_n_cubed_per_product() {
        // A product of 64 × 64 matrices is 524 288 operations; any real
        // core does at least a few million a second, and none a few
        // thousand GFLOP/s on one thread.
        let rate = matmul_gflops(64, 0.01);
        assert!(rate.is_finite() && rate > 0.001 && rate < 5000.0, "{rate}");
    }
}
