//! How the two branches of a map variant enter the fusion layer, and how
//! peaked the map attention is: the numbers behind "the map branch drowns
//! the image" and "attention starts flat" (docs/model.md, "Balanced
//! branches"), for seeded start weights or a checkpoint's
//! (`mast-trainer inspect`).
//!
//! The probe batch is synthetic and seeded: uniform random RGB-D, a
//! multi-hot map with a fifth of the bits set, random goals. It measures
//! scales, which depend on the weights far more than on the inputs.
//!
//! The image's **share of the fusion input** is `Σ‖f_v‖² / Σ(‖f_v‖² +
//! ‖f_m‖²)` over the batch, with `f_v`, `f_m` the two halves of the fusion
//! layer's input. For weights drawn i.i.d. with variance σ², the variance
//! of a fusion pre-activation is `σ²(‖f_v‖² + ‖f_m‖²)`, so this is the
//! share of it that comes from the image.

use crate::network::{ModelError, NamedWeights};
use crate::reference::{forward_with_branches, Inputs};
use crate::ModelConfig;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Probe samples per inspection.
pub const PROBE_BATCH: usize = 16;

/// What [`inspect`] measures. Norms are means over the probe batch of each
/// sample's L2 norm.
#[derive(Debug, Clone, PartialEq)]
pub struct Inspection {
    /// ‖f_CNN(rgbd)‖, before the fusion's LayerNorm.
    pub visual_norm: f64,
    /// ‖f_MAP(map)‖, before the fusion's LayerNorm (map variants).
    pub map_norm: Option<f64>,
    /// The image's share of the fusion layer's input (see the module docs);
    /// `None` for the variants without a map.
    pub image_share: Option<f64>,
    /// Last map-attention layer: per query cell and head, the smallest
    /// weight over the largest, averaged (1 is flat attention); and the
    /// smallest of those ratios (how peaked the most peaked row is).
    pub attention_min_over_max: Option<(f64, f64)>,
}

/// The seeded probe inputs of [`inspect`].
pub fn probe_inputs(cfg: &ModelConfig, batch: usize, seed: u64) -> Inputs {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let img = cfg.image_size as usize;
    let mut uniform = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let rgbd = uniform(batch * 4 * img * img, 0.0, 1.0);
    let map = cfg.map_channels().map(|c| {
        let s = cfg.map_side as usize;
        uniform(batch * c as usize * s * s, 0.0, 1.0)
            .into_iter()
            .map(|u| (u < 0.2) as u8 as f32)
            .collect()
    });
    let goal = (0..batch)
        .flat_map(|i| {
            let a = i as f32 * 2.4;
            [1.0 + (i % 7) as f32, a.cos(), a.sin()]
        })
        .collect();
    Inputs {
        batch,
        rgbd,
        map,
        goal,
        prev_action: (0..batch as i64).map(|i| i % 5).collect(),
        h0: vec![0.0; batch * cfg.hidden as usize],
        not_done: vec![0.0; batch],
    }
}

/// Measures `weights` (of the network of `cfg`) on the seeded probe batch.
pub fn inspect(
    cfg: &ModelConfig,
    weights: &NamedWeights,
    seed: u64,
) -> Result<Inspection, ModelError> {
    let x = probe_inputs(cfg, PROBE_BATCH, seed);
    let h = cfg.hidden as usize;
    let (out, branches) = forward_with_branches(cfg, weights, &x)?;
    let norms = |v: &[f32]| -> Vec<f64> {
        v.chunks(h)
            .map(|r| r.iter().map(|&a| a as f64 * a as f64).sum::<f64>())
            .collect()
    };
    let mean_norm = |sq: &[f64]| sq.iter().map(|s| s.sqrt()).sum::<f64>() / sq.len() as f64;
    let visual_norm = mean_norm(&norms(&branches.visual));
    let (map_norm, image_share) = match &branches.fusion {
        Some(f) => {
            let v: f64 = norms(&f.visual_normed).iter().sum();
            let m: f64 = norms(&f.map_normed).iter().sum();
            (Some(mean_norm(&norms(&f.map))), Some(v / (v + m)))
        }
        None => (None, None),
    };
    let attention_min_over_max = out.attention.as_ref().map(|att| {
        let t = (cfg.map_side * cfg.map_side) as usize;
        let ratios: Vec<f64> = att
            .chunks(t)
            .map(|row| {
                let (lo, hi) = row
                    .iter()
                    .fold((f32::INFINITY, 0f32), |(lo, hi), &p| (lo.min(p), hi.max(p)));
                (lo / hi) as f64
            })
            .collect();
        let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
        let least = ratios.iter().copied().fold(f64::INFINITY, f64::min);
        (mean, least)
    });
    Ok(Inspection {
        visual_norm,
        map_norm,
        image_share,
        attention_min_over_max,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{MapPosition, Preset, Variant};

    fn seeded(cfg: &ModelConfig, seed: u64) -> NamedWeights {
        NamedWeights::seeded(cfg, seed).unwrap()
    }

    /// The image is not drowned at the start: for every map variant (both
    /// position embeddings of the Transformer ones) and three seeds, the
    /// image's share of the fusion input is at least 30 %.
    #[test]
    fn the_image_keeps_a_third_of_the_fusion_input_at_init() {
        for v in Variant::ALL {
            for position in MapPosition::ALL {
                let mut cfg = ModelConfig::preset(v, Preset::Cpu);
                cfg.map_position = position;
                for seed in 0..3 {
                    let i = inspect(&cfg, &seeded(&cfg, seed), 1).unwrap();
                    assert!(i.visual_norm > 0.0 && i.visual_norm.is_finite());
                    match (cfg.map_channels(), i.image_share) {
                        (Some(_), Some(share)) => assert!(
                            share >= 0.30,
                            "{v} {position} seed {seed}: image share {share:.3}"
                        ),
                        (None, None) => {}
                        other => panic!("{v}: {other:?}"),
                    }
                    assert_eq!(i.attention_min_over_max.is_some(), v.has_attention());
                }
            }
        }
    }

    /// The share reads what the fusion sees: scaling the map branch's
    /// LayerNorm up by 10 takes the image's share to 1/101.
    #[test]
    fn the_share_follows_the_branch_scales() {
        let cfg = ModelConfig::preset(Variant::RgbdOcc, Preset::Cpu);
        let mut w = seeded(&cfg, 0);
        let before = inspect(&cfg, &w, 1).unwrap().image_share.unwrap();
        assert!((before - 0.5).abs() < 0.01, "{before}");
        w.0.get_mut("fuse.ln_map.scale")
            .unwrap()
            .1
            .iter_mut()
            .for_each(|s| *s = 10.0);
        let after = inspect(&cfg, &w, 1).unwrap().image_share.unwrap();
        assert!((after - 1.0 / 101.0).abs() < 1e-3, "{after}");
    }
}
