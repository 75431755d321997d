//! The exported ONNX model and the plain-Rust reference
//! (`mast_model::reference`) compute the same function: for every variant
//! (cpu preset) and for `mast` and `rgbd-occ` at the paper preset, seeded
//! random weights and random inputs at batch 3 (multi-hot maps, every
//! previous action, `not_done` mixing 0 and 1) go through both, ONNX Runtime
//! by `run_onnx.py` with the interpreter `scripts/python-env` prepares
//! (`MAST_PYTHON`, else the workspace's `.venv`), and every output (logits,
//! value, h1, attention) must agree within 1e-4.

mod common;
use common::python;

use mast_model::network::{NamedWeights, ParamSource, SeededInit};
use mast_model::reference::{forward, Inputs, Outputs};
use mast_model::{export, param_specs, ModelConfig, Preset, Variant};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::path::Path;
use std::process::Command;

const TOLERANCE: f32 = 1e-4;
const BATCH: usize = 3;
/// Factor on the actor's seeded weights (see `parity`).
const ACTOR_GAIN: f32 = 100.0;

/// Seeded weights, drawn in the order of `param_specs` (as `export` would).
fn seeded_weights(cfg: &ModelConfig, seed: u64) -> NamedWeights {
    let mut init = SeededInit::new(seed);
    let mut named = NamedWeights::default();
    for spec in param_specs(cfg).unwrap() {
        let values = init.values(&spec).unwrap();
        named
            .0
            .insert(spec.name.clone(), (spec.shape.clone(), values));
    }
    named
}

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

fn write_f32(path: &Path, v: &[f32]) {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path)
        .unwrap()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

/// ONNX Runtime's outputs by name: (shape, values).
fn run_onnx_runtime(
    cfg: &ModelConfig,
    model: &[u8],
    inputs: &Inputs,
) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let dir = tempfile::tempdir().unwrap();
    let model_path = dir.path().join("model.onnx");
    std::fs::write(&model_path, model).unwrap();
    let (b, img, h) = (inputs.batch, cfg.image_size as usize, cfg.hidden as usize);
    let mut manifest = Vec::new();
    let mut f32_input = |name: &str, shape: Vec<usize>, v: &[f32]| {
        let file = format!("{name}.bin");
        write_f32(&dir.path().join(&file), v);
        manifest
            .push(serde_json::json!({"name": name, "shape": shape, "dtype": "f32", "file": file}));
    };
    f32_input("rgbd", vec![b, 4, img, img], &inputs.rgbd);
    if let (Some(map), Some(c)) = (&inputs.map, cfg.map_channels()) {
        let s = cfg.map_side as usize;
        f32_input("map", vec![b, c as usize, s, s], map);
    }
    f32_input("goal", vec![b, 3], &inputs.goal);
    f32_input("h0", vec![1, b, h], &inputs.h0);
    f32_input("not_done", vec![b, 1], &inputs.not_done);
    let bytes: Vec<u8> = inputs
        .prev_action
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    std::fs::write(dir.path().join("prev_action.bin"), bytes).unwrap();
    manifest.push(serde_json::json!({"name": "prev_action", "shape": [b], "dtype": "i64", "file": "prev_action.bin"}));
    std::fs::write(
        dir.path().join("inputs.json"),
        serde_json::to_vec(&manifest).unwrap(),
    )
    .unwrap();

    let out = Command::new(python())
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/run_onnx.py"))
        .arg(&model_path)
        .arg(dir.path())
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "run_onnx.py failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stderr),
        String::from_utf8_lossy(&out.stdout)
    );
    let listed: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(dir.path().join("outputs.json")).unwrap()).unwrap();
    listed
        .iter()
        .map(|o| {
            let shape: Vec<usize> = o["shape"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d.as_u64().unwrap() as usize)
                .collect();
            let values = read_f32(&dir.path().join(o["file"].as_str().unwrap()));
            assert_eq!(values.len(), shape.iter().product::<usize>());
            (o["name"].as_str().unwrap().to_string(), shape, values)
        })
        .collect()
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
