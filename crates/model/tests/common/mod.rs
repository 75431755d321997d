//! Shared by the model's integration tests: the Python interpreter that
//! `scripts/python-env` prepares (`MAST_PYTHON`, else the workspace's
//! `.venv`), with the ONNX checker and ONNX Runtime.

use std::path::PathBuf;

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
