//! Whether a map variant can tell directions apart: with the image, the
//! goal, the previous action and the recurrent state fixed, the network's
//! outputs (logits and value) must change when only the map is mirrored
//! left↔right, mirrored ahead↔behind or transposed. Checked on the plain-Rust
//! reference and on the exported model run through ONNX Runtime.
//!
//! The documented exception is the paper's `rings` position embedding
//! (`MapPosition::Rings`): its index is symmetric under all three, the
//! feed-forward is per cell and the tokens are mean-pooled, so the map
//! Transformer is a function of the set of (content, ring) pairs and the
//! outputs must *not* change (up to float rounding of a reordered sum).

mod common;
use common::{run_onnx_runtime, seeded_weights};

use mast_model::reference::{forward, Inputs};
use mast_model::{export, MapPosition, ModelConfig, Preset, Variant};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// The map transforms, applied to one `[C,S,S]` map (row = ahead↔behind,
/// column = left↔right).
const TRANSFORMS: [(&str, fn(usize, usize, usize) -> (usize, usize)); 3] = [
    ("mirrored left↔right", |i, j, s| (i, s - 1 - j)),
    ("mirrored ahead↔behind", |i, j, s| (s - 1 - i, j)),
    ("transposed", |i, j, _| (j, i)),
];

/// A direction-aware network moves its outputs by at least this much for
/// some output under every transform (the seeded start weights move them
/// by 9e-4 (MaAST, ahead↔behind: BERT's small init keeps the position
/// embeddings' share small) up to 0.1; ten times [`BLIND`]'s bound at the
/// least).
const SEES: f32 = 1e-4;
/// A direction-blind one by at most this (f32 rounding of reordered sums).
const BLIND: f32 = 1e-5;

/// Batch of 4: one random map and its three transforms, everything else
/// the same in every row.
fn inputs(cfg: &ModelConfig, seed: u64) -> Inputs {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let (img, h) = (cfg.image_size as usize, cfg.hidden as usize);
    let c = cfg.map_channels().expect("a map variant") as usize;
    let s = cfg.map_side as usize;
    let rgbd: Vec<f32> = (0..4 * img * img)
        .map(|_| rng.random_range(0.0f32..1.0))
        .collect();
    let map: Vec<f32> = (0..c * s * s)
        .map(|_| (rng.random_range(0.0f32..1.0) < 0.2) as u8 as f32)
        .collect();
    let h0: Vec<f32> = (0..h).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let mut maps = map.clone();
    for (_, f) in TRANSFORMS {
        let mut m = vec![0f32; c * s * s];
        for ch in 0..c {
            for i in 0..s {
                for j in 0..s {
                    let (a, b) = f(i, j, s);
                    m[(ch * s + a) * s + b] = map[(ch * s + i) * s + j];
                }
            }
        }
        assert_ne!(m, map, "a random map is not symmetric");
        maps.extend(m);
    }
    Inputs {
        batch: 4,
        rgbd: rgbd.repeat(4),
        map: Some(maps),
        goal: [3.0, 0.6, 0.8].repeat(4),
        prev_action: vec![1; 4],
        h0: h0.repeat(4),
        not_done: vec![1.0; 4],
    }
}

/// Per transform, the largest change of any logit (×100: the actor's
/// small init keeps logits near 0) or of the value, from row 0.
fn changes(logits: &[f32], value: &[f32]) -> Vec<(&'static str, f32)> {
    TRANSFORMS
        .iter()
        .enumerate()
        .map(|(k, (name, _))| {
            let r = k + 1;
            let dl = (0..4)
                .map(|a| 100.0 * (logits[r * 4 + a] - logits[a]).abs())
                .fold(0f32, f32::max);
            (*name, dl.max((value[r] - value[0]).abs()))
        })
        .collect()
}

fn check(variant: Variant, position: MapPosition) {
    let mut cfg = ModelConfig::preset(variant, Preset::Cpu);
    cfg.map_position = position;
    let weights = seeded_weights(&cfg, 11);
    let x = inputs(&cfg, 12);
    let reference = forward(&cfg, &weights, &x).unwrap();
    let model = export(&cfg, &mut weights.clone()).unwrap();
    let ort = run_onnx_runtime(&cfg, &model.bytes, &x);
    let out =
        |name: &str| -> &[f32] { &ort.iter().find(|(n, _, _)| n == name).expect("an output").2 };
    let blind = variant.has_attention() && position == MapPosition::Rings;
    for (by, logits, value) in [
        ("reference", &reference.logits[..], &reference.value[..]),
        ("ONNX Runtime", out("logits"), out("value")),
    ] {
        for (transform, d) in changes(logits, value) {
            if blind {
                assert!(
                    d <= BLIND,
                    "{variant} with {position} ({by}): the map {transform} moved the outputs by {d:e}; rings are blind to direction"
                );
            } else {
                assert!(
                    d >= SEES,
                    "{variant} with {position} ({by}): the map {transform} moved the outputs by only {d:e}"
                );
            }
        }
    }
}

#[test]
fn mast_with_cells_sees_direction() {
    check(Variant::Mast, MapPosition::Cells);
}

#[test]
fn rgbd_occ_att_with_cells_sees_direction() {
    check(Variant::RgbdOccAtt, MapPosition::Cells);
}

#[test]
fn map_cnns_see_direction() {
    check(Variant::RgbdOcc, MapPosition::Cells);
    check(Variant::RgbdSem, MapPosition::Cells);
}

#[test]
fn mast_with_rings_is_blind_to_direction() {
    check(Variant::Mast, MapPosition::Rings);
}

#[test]
fn rgbd_occ_att_with_rings_is_blind_to_direction() {
    check(Variant::RgbdOccAtt, MapPosition::Rings);
}
