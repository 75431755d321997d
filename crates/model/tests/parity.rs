//! The exported ONNX model and the plain-Rust reference
//! (`mast_model::reference`) compute the same function: for every variant
//! (cpu preset) and for `mast` and `rgbd-occ` at the paper preset, seeded
//! random weights and random inputs at batch 3 (multi-hot maps, every
//! previous action, `not_done` mixing 0 and 1) go through both, ONNX Runtime
//! by `run_onnx.py` with the interpreter `scripts/python-env` prepares
//! (`MAST_PYTHON`, else the workspace's `.venv`), and every output (logits,
//! value, h1, attention) must agree within 1e-4.

mod common;
use common::{run_onnx_runtime, seeded_weights};

use mast_model::network::SeededInit;
use mast_model::reference::{forward, Inputs, Outputs};
use mast_model::{export, ModelConfig, Preset, Variant};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

const TOLERANCE: f32 = 1e-4;
const BATCH: usize = 3;
/// Factor on the actor's seeded weights (see `parity`).
const ACTOR_GAIN: f32 = 100.0;

fn random_inputs(cfg: &ModelConfig, seed: u64) -> Inputs {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let (img, h) = (cfg.image_size as usize, cfg.hidden as usize);
    let rgbd = (0..BATCH * 4 * img * img)
        .map(|_| rng.random_range(0.0f32..1.0))
        .collect();
    let map = cfg.map_channels().map(|c| {
        let s = cfg.map_side as usize;
        (0..BATCH * c as usize * s * s)
            .map(|_| {
                if rng.random_range(0.0f32..1.0) < 0.2 {
                    1.0
                } else {
                    0.0
                }
            })
            .collect()
    });
    let goal = (0..BATCH)
        .flat_map(|_| {
            let d = rng.random_range(0.0f32..10.0);
            let a = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            [d, a.cos(), a.sin()]
        })
        .collect();
    let prev_action = (0..BATCH).map(|_| rng.random_range(0i64..5)).collect();
    let h0 = (0..BATCH * h)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    Inputs {
        batch: BATCH,
        rgbd,
        map,
        goal,
        prev_action,
        h0,
        not_done: vec![1.0, 0.0, 1.0],
    }
}

/// Runs both on one config; returns the largest difference per output.
fn parity(cfg: &ModelConfig, seed: u64) -> Vec<(String, f32)> {
    let weights = seeded_weights(cfg, seed);
    let model = export(cfg, &mut weights.clone()).unwrap();
    assert_eq!(
        model.bytes,
        export(cfg, &mut SeededInit::new(seed)).unwrap().bytes,
        "the named weights are the seeded ones"
    );
    // The actor's small init (near-uniform first policy) would hide
    // differences in the logits: scale it up so they are O(1).
    let mut weights = weights;
    for name in ["actor.weight", "actor.bias"] {
        let (_, v) = weights.0.get_mut(name).unwrap();
        v.iter_mut().for_each(|x| *x *= ACTOR_GAIN);
    }
    let model = export(cfg, &mut weights.clone()).unwrap();
    let inputs = random_inputs(cfg, seed + 1);
    let reference: Outputs = forward(cfg, &weights, &inputs).unwrap();
    let ort = run_onnx_runtime(cfg, &model.bytes, &inputs);

    let (b, h) = (BATCH, cfg.hidden as usize);
    let t = (cfg.map_side * cfg.map_side) as usize;
    let mut expected: Vec<(&str, Vec<usize>, &[f32])> = vec![
        ("logits", vec![b, 4], &reference.logits),
        ("value", vec![b, 1], &reference.value),
        ("h1", vec![1, b, h], &reference.h1),
    ];
    assert_eq!(reference.attention.is_some(), cfg.variant.has_attention());
    if let Some(att) = &reference.attention {
        expected.push(("attention", vec![b, cfg.heads as usize, t, t], att));
    }
    let names: Vec<&str> = ort.iter().map(|(n, _, _)| n.as_str()).collect();
    let want: Vec<&str> = expected.iter().map(|(n, _, _)| *n).collect();
    assert_eq!(names, want, "{}: the model's outputs", cfg.variant);

    let mut report = Vec::new();
    for ((name, shape, ours), (_, ort_shape, theirs)) in expected.iter().zip(&ort) {
        assert_eq!(shape, ort_shape, "{}: shape of {name}", cfg.variant);
        assert_eq!(ours.len(), theirs.len(), "{}: {name}", cfg.variant);
        assert!(
            ours.iter().chain(theirs).all(|v| v.is_finite()),
            "{}: {name} has non-finite values",
            cfg.variant
        );
        let worst = ours
            .iter()
            .zip(theirs)
            .map(|(a, c)| (a - c).abs())
            .fold(0f32, f32::max);
        report.push((name.to_string(), worst));
    }
    // The inputs reach the outputs: rows differ, and the reset row's state
    // does not carry h0 (h1 bounded by the GRU's convex mix).
    assert_ne!(reference.logits[0..4], reference.logits[4..8]);
    assert!(
        reference.logits.iter().any(|v| v.abs() > 0.05),
        "logits are O(1) with the actor gain"
    );
    assert!(reference.h1.iter().all(|v| v.abs() < 1.0));
    report
}

fn check(variant: Variant, preset: Preset, cfg: ModelConfig) {
    let report = parity(&cfg, 7);
    let summary = report
        .iter()
        .map(|(n, d)| format!("{n} {d:.2e}"))
        .collect::<Vec<_>>()
        .join(", ");
    println!("{variant} {preset:?}: max |reference − ONNX Runtime|: {summary}");
    assert!(
        report.iter().all(|(_, d)| *d <= TOLERANCE),
        "{variant} {preset:?}: the reference and ONNX Runtime differ by more than {TOLERANCE}: {summary}"
    );
}

fn preset(variant: Variant, preset: Preset) {
    check(variant, preset, ModelConfig::preset(variant, preset));
}

#[test]
fn rgbd_cpu_matches_onnx_runtime() {
    preset(Variant::Rgbd, Preset::Cpu);
}

#[test]
fn rgbd_exp_cpu_matches_onnx_runtime() {
    preset(Variant::RgbdExp, Preset::Cpu);
}

#[test]
fn rgbd_sem_cpu_matches_onnx_runtime() {
    preset(Variant::RgbdSem, Preset::Cpu);
}

#[test]
fn rgbd_occ_cpu_matches_onnx_runtime() {
    preset(Variant::RgbdOcc, Preset::Cpu);
}

#[test]
fn rgbd_occ_att_cpu_matches_onnx_runtime() {
    preset(Variant::RgbdOccAtt, Preset::Cpu);
}

#[test]
fn mast_cpu_matches_onnx_runtime() {
    preset(Variant::Mast, Preset::Cpu);
}

#[test]
fn mast_paper_matches_onnx_runtime() {
    preset(Variant::Mast, Preset::Paper);
}

#[test]
fn rgbd_occ_paper_matches_onnx_runtime() {
    preset(Variant::RgbdOcc, Preset::Paper);
}

#[test]
fn mast_cpu_with_rings_matches_onnx_runtime() {
    let mut cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
    cfg.map_position = mast_model::MapPosition::Rings;
    check(Variant::Mast, Preset::Cpu, cfg);
}
