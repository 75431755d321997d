//! Shared by the model's integration tests: the Python interpreter that
//! `scripts/python-env` prepares (`MAST_PYTHON`, else the workspace's
//! `.venv`), with the ONNX checker and ONNX Runtime; a model run through
//! ONNX Runtime (`run_onnx.py`); seeded weights by name.
#![allow(dead_code)] // each test binary uses its own part

use mast_model::network::NamedWeights;
use mast_model::reference::Inputs;
use mast_model::ModelConfig;
use std::path::{Path, PathBuf};
use std::process::Command;

pub fn python() -> PathBuf {
    let p = std::env::var_os("MAST_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python")
        });
    assert!(
        p.exists(),
        "{} is missing: run ./scripts/python-env (scripts/test does) to install the ONNX checker and runtime",
        p.display()
    );
    p
}

/// Seeded weights, drawn in the order of `param_specs` (as `export` would).
pub fn seeded_weights(cfg: &ModelConfig, seed: u64) -> NamedWeights {
    NamedWeights::seeded(cfg, seed).unwrap()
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
pub fn run_onnx_runtime(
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
