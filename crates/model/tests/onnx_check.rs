//! Every variant's exported model, checked by the reference tools: the ONNX
//! checker accepts it and ONNX Runtime runs it (shapes, finite outputs,
//! attention rows, GRU reset, batch rows = single runs). The Python side is
//! `check_onnx.py`, run with the interpreter that `scripts/python-env`
//! prepares (`MAST_PYTHON`, else the workspace's `.venv`).

mod common;
use common::python;

use mast_model::{export, ModelConfig, Preset, SeededInit, Variant};

use std::process::Command;

#[test]
fn every_variant_passes_the_onnx_checker_and_runs_in_onnx_runtime() {
    let dir = tempfile::tempdir().unwrap();
    let mut paths = Vec::new();
    let mut expected = Vec::new();
    for (v, preset) in Variant::ALL.map(|v| (v, Preset::Cpu)).into_iter().chain([
        (Variant::Mast, Preset::Paper),
        (Variant::RgbdOcc, Preset::Paper),
    ]) {
        let cfg = ModelConfig::preset(v, preset);
        let model = export(&cfg, &mut SeededInit::new(7)).unwrap();
        let path = dir.path().join(format!("{}-{preset:?}.onnx", v.name()));
        std::fs::write(&path, &model.bytes).unwrap();
        paths.push(path);
        expected.push((v, model.parameter_count()));
    }
    let out = Command::new(python())
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/check_onnx.py"))
        .args(&paths)
        .output()
        .expect("python runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "check failed:\n{}\n{stdout}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), expected.len());
    for (line, (v, params)) in lines.iter().zip(expected) {
        assert_eq!(line["variant"], v.name());
        assert_eq!(line["parameters"], params);
        assert_eq!(line["opset"], 17);
        let outputs: Vec<&str> = line["outputs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| o.as_str().unwrap())
            .collect();
        let mut want = vec!["logits", "value", "h1"];
        if v.has_attention() {
            want.push("attention");
        }
        assert_eq!(outputs, want, "{v}");
    }
}
