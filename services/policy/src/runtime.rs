//! ONNX Runtime for the policy: finding the shared library (from the PyPI
//! `onnxruntime` wheel), one process-wide environment, sessions built from
//! model bytes whose inputs and outputs are checked against the network's
//! contract (docs/model.md), and running one batch.

use ort::session::Session;
use ort::value::{Tensor, ValueType};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Why the runtime or a model is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RuntimeError {
    #[error("ONNX Runtime library not found: set ORT_DYLIB_PATH, or run ./scripts/python-env to install the onnxruntime wheel into .venv (searched: {0})")]
    LibraryNotFound(String),
    #[error("ONNX Runtime ({path}): {reason}")]
    Library { path: String, reason: String },
    #[error("the model does not load: {0}")]
    Model(String),
    #[error("the model's interface does not match the policy: {0}")]
    Interface(String),
    #[error("inference failed: {0}")]
    Run(String),
    #[error("batch: {0}")]
    Batch(String),
}

/// The library in use: `ORT_DYLIB_PATH`, else the wheel inside a `.venv`
/// next to the executable, the working directory, or one of their parents.
pub fn find_library() -> Result<PathBuf, RuntimeError> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return Ok(PathBuf::from(p));
    }
    let mut roots: Vec<PathBuf> = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        roots.extend(exe.ancestors().skip(1).map(Path::to_path_buf));
    }
    if let Ok(cwd) = std::env::current_dir() {
        roots.extend(cwd.ancestors().map(Path::to_path_buf));
    }
    roots.push(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.."));
    for root in &roots {
        let lib = root.join(".venv/lib");
        let Ok(pythons) = std::fs::read_dir(&lib) else {
            continue;
        };
        let mut found: Vec<PathBuf> = pythons
            .flatten()
            .map(|py| py.path().join("site-packages/onnxruntime/capi"))
            .filter_map(|capi| std::fs::read_dir(capi).ok())
            .flat_map(|d| d.flatten().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("libonnxruntime.so.1"))
            })
            .collect();
        found.sort();
        if let Some(p) = found.pop() {
            return Ok(p);
        }
    }
    Err(RuntimeError::LibraryNotFound(
        roots
            .iter()
            .map(|r| r.join(".venv").display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
    ))
}

static ENV: OnceLock<Result<ort::environment::Environment, RuntimeError>> = OnceLock::new();

/// The process-wide ONNX Runtime environment (ONNX Runtime allows one).
pub fn environment() -> Result<&'static ort::environment::Environment, RuntimeError> {
    ENV.get_or_init(|| {
        let path = find_library()?;
        let lib = |reason: String| RuntimeError::Library {
            path: path.display().to_string(),
            reason,
        };
        ort::init_from(&path)
            .map_err(|e| lib(e.to_string()))?
            .with_name("mast-policy")
            .build()
            .map_err(|e| lib(e.to_string()))
    })
    .as_ref()
    .map_err(Clone::clone)
}

/// What a loaded model takes and gives (read from the model itself).
pub use mast_model::features::Interface;

/// One batch of network inputs (the network's own type; see docs/model.md).
pub type Batch = mast_model::Inputs;

/// What one batch gave: `logits` `[B,4]`, `value` `[B,1]`, `h1` `[1,B,N_h]`,
/// `attention` for the Transformer variants.
pub type BatchOutput = mast_model::Outputs;

/// A checked model ready to run.
pub struct PolicySession {
    session: Session,
    pub interface: Interface,
}

fn dims(v: &ValueType) -> Option<Vec<i64>> {
    match v {
        ValueType::Tensor { shape, .. } => Some(shape.iter().copied().collect()),
        _ => None,
    }
}

impl PolicySession {
    /// Builds a session from ONNX bytes and checks its inputs and outputs.
    pub fn new(bytes: &[u8], threads: usize) -> Result<PolicySession, RuntimeError> {
        let env = environment()?;
        let model = |e: ort::Error| RuntimeError::Model(e.to_string());
        let session = Session::builder(env)
            .map_err(model)?
            .with_intra_threads(threads.max(1))
            .map_err(|e| RuntimeError::Model(e.to_string()))?
            .commit_from_memory(bytes)
            .map_err(model)?;
        let interface = Self::check(&session)?;
        Ok(PolicySession { session, interface })
    }

    fn check(session: &Session) -> Result<Interface, RuntimeError> {
        let bad = |m: String| Err(RuntimeError::Interface(m));
        let input = |name: &str| {
            session
                .inputs()
                .iter()
                .find(|o| o.name() == name)
                .and_then(|o| dims(o.dtype()))
        };
        let output = |name: &str| session.outputs().iter().any(|o| o.name() == name);
        for name in ["rgbd", "goal", "prev_action", "h0", "not_done"] {
            if input(name).is_none() {
                return bad(format!("missing input `{name}`"));
            }
        }
        for name in ["logits", "value", "h1"] {
            if !output(name) {
                return bad(format!("missing output `{name}`"));
            }
        }
        let rgbd = input("rgbd").expect("checked");
        if rgbd.len() != 4 || rgbd[1] != 4 || rgbd[2] <= 0 || rgbd[2] != rgbd[3] {
            return bad(format!(
                "input `rgbd` has shape {rgbd:?}, expected [batch, 4, H, H]"
            ));
        }
        let h0 = input("h0").expect("checked");
        if h0.len() != 3 || h0[2] <= 0 {
            return bad(format!(
                "input `h0` has shape {h0:?}, expected [1, batch, N_h]"
            ));
        }
        let map = match input("map") {
            Some(m) if m.len() == 4 && m[1] > 0 && m[2] > 0 && m[2] == m[3] => {
                Some((m[1] as usize, m[2] as usize))
            }
            Some(m) => {
                return bad(format!(
                    "input `map` has shape {m:?}, expected [batch, C, S, S]"
                ))
            }
            None => None,
        };
        Ok(Interface {
            image_size: rgbd[2] as usize,
            map,
            hidden: h0[2] as usize,
            attention: output("attention"),
        })
    }

    /// Runs one batch.
    pub fn run(&mut self, b: &Batch) -> Result<BatchOutput, RuntimeError> {
        let i = &self.interface;
        let n = b.batch;
        let px = i.image_size * i.image_size;
        let check = |name: &str, got: usize, want: usize| {
            if got == want {
                Ok(())
            } else {
                Err(RuntimeError::Batch(format!(
                    "`{name}` holds {got} values, expected {want}"
                )))
            }
        };
        check("rgbd", b.rgbd.len(), n * 4 * px)?;
        check("goal", b.goal.len(), n * 3)?;
        check("prev_action", b.prev_action.len(), n)?;
        check("h0", b.h0.len(), n * i.hidden)?;
        check("not_done", b.not_done.len(), n)?;
        let run = |e: ort::Error| RuntimeError::Run(e.to_string());
        let side = i.image_size;
        let mut inputs = ort::inputs![
            "rgbd" => Tensor::from_array(([n, 4, side, side], b.rgbd.clone())).map_err(run)?,
            "goal" => Tensor::from_array(([n, 3], b.goal.clone())).map_err(run)?,
            "prev_action" => Tensor::from_array(([n], b.prev_action.clone())).map_err(run)?,
            "h0" => Tensor::from_array(([1, n, i.hidden], b.h0.clone())).map_err(run)?,
            "not_done" => Tensor::from_array(([n, 1], b.not_done.clone())).map_err(run)?,
        ];
        if let Some((c, s)) = i.map {
            let map = b
                .map
                .as_ref()
                .ok_or_else(|| RuntimeError::Batch("the model needs `map`".into()))?;
            check("map", map.len(), n * c * s * s)?;
            inputs.push((
                "map".into(),
                Tensor::from_array(([n, c, s, s], map.clone()))
                    .map_err(run)?
                    .into(),
            ));
        }
        let attention = i.attention;
        let outputs = self.session.run(inputs).map_err(run)?;
        let get = |name: &str| -> Result<Vec<f32>, RuntimeError> {
            let v = outputs
                .get(name)
                .ok_or_else(|| RuntimeError::Run(format!("no output `{name}`")))?;
            let (_, data) = v.try_extract_tensor::<f32>().map_err(run)?;
            Ok(data.to_vec())
        };
        Ok(BatchOutput {
            logits: get("logits")?,
            value: get("value")?,
            h1: get("h1")?,
            attention: if attention {
                Some(get("attention")?)
            } else {
                None
            },
        })
    }
}
