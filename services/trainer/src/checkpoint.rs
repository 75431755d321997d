//! Checkpoints: everything a run needs to continue exactly where it stopped.
//!
//! A checkpoint is a directory `update-NNNNNN/` holding `weights.safetensors`
//! (the parameters, and Adam's first and second moments, as `param/NAME`,
//! `adam.m/NAME`, `adam.v/NAME`), `state.json` (update and step counters,
//! Adam's step, the seed, the whole configuration) and `model.onnx` (the
//! exported model, for `mast eval` or a policy). It is written to a
//! temporary directory and renamed into place, so a crash never leaves a
//! half-written checkpoint; `latest` names the newest. Minibatch shuffling
//! is seeded by (seed, update, epoch), so no generator state is needed.

use crate::ppo::Learner;
use mast_model::{ModelConfig, NamedWeights};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::Tensor;

/// What `state.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointState {
    pub updates: u64,
    pub total_updates: u64,
    pub adam_step: u64,
    pub seed: u64,
    /// Env steps learned from.
    pub env_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// The version of the model last published.
    pub weights_version: u64,
    /// The network trained.
    pub model: ModelConfig,
    /// The trainer's configuration, as TOML-compatible JSON.
    pub config: serde_json::Value,
}

/// Why a checkpoint cannot be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("checkpoint {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("checkpoint {path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes a checkpoint of `learner` under `root`; returns its directory.
pub fn save(
    root: &Path,
    learner: &Learner,
    state: &CheckpointState,
    onnx: &[u8],
) -> Result<PathBuf, CheckpointError> {
    std::fs::create_dir_all(root).map_err(io(root))?;
    let name = format!("update-{:06}", learner.updates);
    let dir = root.join(&name);
    let tmp = root.join(format!(".{name}.tmp"));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(io(&tmp))?;
    let mut named: Vec<(String, Tensor)> = Vec::new();
    for ((name, p), (m, v)) in learner
        .net
        .named_parameters()
        .into_iter()
        .zip(learner.adam.m.iter().zip(&learner.adam.v))
    {
        named.push((format!("param/{name}"), p.detach().shallow_clone()));
        named.push((format!("adam.m/{name}"), m.shallow_clone()));
        named.push((format!("adam.v/{name}"), v.shallow_clone()));
    }
    let weights = tmp.join("weights.safetensors");
    Tensor::write_safetensors(&named, &weights).map_err(|e| CheckpointError::Invalid {
        path: weights.clone(),
        reason: e.to_string(),
    })?;
    let json = serde_json::to_vec_pretty(state).expect("state serialises");
    std::fs::write(tmp.join("state.json"), json).map_err(io(&tmp))?;
    std::fs::write(tmp.join("model.onnx"), onnx).map_err(io(&tmp))?;
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::rename(&tmp, &dir).map_err(io(&dir))?;
    let latest = root.join("latest");
    let latest_tmp = root.join(".latest.tmp");
    std::fs::write(&latest_tmp, &name).map_err(io(&latest_tmp))?;
    std::fs::rename(&latest_tmp, &latest).map_err(io(&latest))?;
    Ok(dir)
}

/// The checkpoint directory `path` names: a checkpoint itself, or a
/// directory whose `latest` (directly or under `checkpoints/`) names one.
pub fn resolve(path: &Path) -> Result<PathBuf, CheckpointError> {
    if path.join("state.json").is_file() {
        return Ok(path.to_path_buf());
    }
    for root in [path.to_path_buf(), path.join("checkpoints")] {
        let latest = root.join("latest");
        if latest.is_file() {
            let name = std::fs::read_to_string(&latest).map_err(io(&latest))?;
            let dir = root.join(name.trim());
            if dir.join("state.json").is_file() {
                return Ok(dir);
            }
        }
    }
    Err(CheckpointError::Invalid {
        path: path.to_path_buf(),
        reason: "no checkpoint here (expected state.json, or a `latest` file naming one)".into(),
    })
}

/// Reads a checkpoint's state.
pub fn read_state(dir: &Path) -> Result<CheckpointState, CheckpointError> {
    let path = dir.join("state.json");
    let bytes = std::fs::read(&path).map_err(io(&path))?;
    serde_json::from_slice(&bytes).map_err(|e| CheckpointError::Invalid {
        path,
        reason: e.to_string(),
    })
}

/// A checkpoint's network and trained weights (for inspection and export).
pub fn read_weights(dir: &Path) -> Result<(ModelConfig, NamedWeights), CheckpointError> {
    let state = read_state(dir)?;
    let (weights, _) = read_tensors(dir, &state.model)?;
    Ok((state.model, weights))
}

/// Every tensor of `dir`'s `weights.safetensors` by name, checked against
/// the network of `cfg` (three per parameter: the value and Adam's two
/// moments), and the parameters' values by name.
fn read_tensors(
    dir: &Path,
    cfg: &ModelConfig,
) -> Result<(NamedWeights, std::collections::BTreeMap<String, Tensor>), CheckpointError> {
    let path = dir.join("weights.safetensors");
    let invalid = |reason: String| CheckpointError::Invalid {
        path: path.clone(),
        reason,
    };
    let specs = mast_model::param_specs(cfg).map_err(|e| invalid(e.to_string()))?;
    let tensors = Tensor::read_safetensors(&path).map_err(|e| invalid(e.to_string()))?;
    let by_name: std::collections::BTreeMap<String, Tensor> = tensors.into_iter().collect();
    let expected = 3 * specs.len();
    if by_name.len() != expected {
        return Err(invalid(format!(
            "{} tensors, the network needs {expected}",
            by_name.len()
        )));
    }
    let mut weights = NamedWeights::default();
    for spec in specs {
        let key = format!("param/{}", spec.name);
        let t = by_name
            .get(&key)
            .ok_or_else(|| invalid(format!("`{key}` is missing")))?;
        let values =
            Vec::<f32>::try_from(&t.reshape([-1])).map_err(|e| invalid(format!("`{key}`: {e}")))?;
        weights.0.insert(spec.name, (spec.shape, values));
    }
    Ok((weights, by_name))
}

/// Restores `learner`'s parameters, Adam state and counters from `dir`.
pub fn load_into(dir: &Path, learner: &mut Learner) -> Result<CheckpointState, CheckpointError> {
    let state = read_state(dir)?;
    if &state.model != learner.net.config() {
        return Err(CheckpointError::Invalid {
            path: dir.to_path_buf(),
            reason: format!(
                "it holds a {} network ({}-wide, map position {}), the trainer is configured for {} ({}-wide, map position {})",
                state.model.variant,
                state.model.hidden,
                state.model.map_position,
                learner.net.config().variant,
                learner.net.config().hidden,
                learner.net.config().map_position
            ),
        });
    }
    let (weights, by_name) = read_tensors(dir, learner.net.config())?;
    let path = dir.join("weights.safetensors");
    let invalid = |reason: String| CheckpointError::Invalid {
        path: path.clone(),
        reason,
    };
    let get = |key: String| -> Result<Vec<f32>, CheckpointError> {
        let t = by_name
            .get(&key)
            .ok_or_else(|| invalid(format!("`{key}` is missing")))?;
        Vec::<f32>::try_from(&t.reshape([-1])).map_err(|e| invalid(format!("`{key}`: {e}")))
    };
    let names: Vec<(String, Vec<usize>)> = learner
        .net
        .named_parameters()
        .into_iter()
        .map(|(n, p)| {
            (
                n.to_string(),
                p.size().iter().map(|&d| d as usize).collect(),
            )
        })
        .collect();
    learner
        .net
        .load_weights(&weights)
        .map_err(|e| invalid(e.to_string()))?;
    tch::no_grad(|| -> Result<(), CheckpointError> {
        for (i, (name, shape)) in names.iter().enumerate() {
            let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
            for (slot, prefix) in [
                (&mut learner.adam.m[i], "adam.m"),
                (&mut learner.adam.v[i], "adam.v"),
            ] {
                let values = get(format!("{prefix}/{name}"))?;
                if values.len() != shape.iter().product::<usize>() {
                    return Err(invalid(format!("`{prefix}/{name}` has the wrong size")));
                }
                let src = Tensor::from_slice(&values).reshape(&dims);
                slot.copy_(&src);
            }
        }
        Ok(())
    })?;
    learner.updates = state.updates;
    learner.total_updates = state.total_updates.max(1);
    learner.adam.step = state.adam_step;
    learner.seed = state.seed;
    Ok(state)
}

/// Removes all but the newest `keep` checkpoints under `root`.
pub fn prune(root: &Path, keep: usize) {
    let Ok(entries) = std::fs::read_dir(root) else {
        return;
    };
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("update-"))
        })
        .collect();
    dirs.sort();
    let n = dirs.len();
    for d in dirs.into_iter().take(n.saturating_sub(keep.max(1))) {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::synthetic_rollout;
    use crate::network::PolicyNet;
    use crate::ppo::PpoConfig;
    use mast_model::{ModelConfig, Preset, SeededInit, Variant};
    use tch::Device;

    fn learner(cfg: &ModelConfig, init_seed: u64) -> Learner {
        let net = PolicyNet::new(cfg, &mut SeededInit::new(init_seed), Device::Cpu).unwrap();
        let ppo = PpoConfig {
            rollout_length: 8,
            epochs: 2,
            minibatches: 2,
            ..PpoConfig::default()
        };
        Learner::new(net, ppo, 10, 42)
    }

    fn state(l: &Learner) -> CheckpointState {
        CheckpointState {
            updates: l.updates,
            total_updates: l.total_updates,
            adam_step: l.adam.step,
            seed: l.seed,
            env_steps: 32,
            episodes: 1,
            weights_version: l.updates,
            model: l.net.config().clone(),
            config: serde_json::json!({}),
        }
    }

    #[test]
    fn resuming_from_a_checkpoint_gives_the_same_next_update_bit_for_bit() {
        tch::set_num_threads(1);
        let cfg = ModelConfig::preset(Variant::RgbdOcc, Preset::Cpu);
        let (r1, r2) = (
            synthetic_rollout(&cfg, 8, 4, 1),
            synthetic_rollout(&cfg, 8, 4, 2),
        );
        let dir = tempfile::tempdir().unwrap();
        let mut a = learner(&cfg, 0);
        a.update(&r1);
        let onnx = a.net.export_onnx().unwrap().bytes;
        let saved = save(dir.path(), &a, &state(&a), &onnx).unwrap();
        assert_eq!(resolve(dir.path()).unwrap(), saved);
        let stats_a = a.update(&r2);

        // A fresh learner from other initial weights, restored.
        let mut b = learner(&cfg, 99);
        let st = load_into(&resolve(dir.path()).unwrap(), &mut b).unwrap();
        assert_eq!((st.updates, b.updates, b.adam.step), (1, 1, 2 * 2));
        let stats_b = b.update(&r2);
        assert_eq!(stats_a, stats_b, "same losses");
        assert_eq!(
            a.net.named_weights(),
            b.net.named_weights(),
            "same weights, bit for bit"
        );
        for (ma, mb) in a.adam.m.iter().zip(&b.adam.m) {
            assert!(ma.equal(mb));
        }
        // The saved ONNX is the model of update 1 (differs from update 2's).
        assert_eq!(std::fs::read(saved.join("model.onnx")).unwrap(), onnx);
        assert_ne!(a.net.export_onnx().unwrap().bytes, onnx);
    }

    #[test]
    fn broken_checkpoints_are_clear_errors() {
        let cfg = ModelConfig::preset(Variant::Rgbd, Preset::Cpu);
        let dir = tempfile::tempdir().unwrap();
        let err = resolve(dir.path()).unwrap_err().to_string();
        assert!(err.contains("no checkpoint"), "{err}");
        let a = learner(&cfg, 0);
        let saved = save(dir.path(), &a, &state(&a), b"onnx").unwrap();
        // Truncate the weights file.
        let w = saved.join("weights.safetensors");
        let bytes = std::fs::read(&w).unwrap();
        std::fs::write(&w, &bytes[..bytes.len() / 2]).unwrap();
        let mut b = learner(&cfg, 1);
        let err = load_into(&saved, &mut b).unwrap_err().to_string();
        assert!(err.contains("weights.safetensors"), "{err}");
        // A checkpoint of another network.
        let other = ModelConfig::preset(Variant::Mast, Preset::Cpu);
        let dir2 = tempfile::tempdir().unwrap();
        let m = learner(&other, 0);
        let saved = save(dir2.path(), &m, &state(&m), b"onnx").unwrap();
        let err = load_into(&saved, &mut b).unwrap_err().to_string();
        assert!(err.contains("mast network"), "{err}");
    }

    #[test]
    fn pruning_keeps_the_newest_and_latest_names_the_last() {
        let cfg = ModelConfig::preset(Variant::Rgbd, Preset::Cpu);
        let dir = tempfile::tempdir().unwrap();
        let mut l = learner(&cfg, 0);
        for u in 1..=3 {
            l.updates = u;
            save(dir.path(), &l, &state(&l), b"onnx").unwrap();
        }
        prune(dir.path(), 2);
        assert!(!dir.path().join("update-000001").exists());
        assert!(dir.path().join("update-000002").exists());
        assert_eq!(
            resolve(dir.path()).unwrap(),
            dir.path().join("update-000003")
        );
        assert_eq!(
            read_state(&dir.path().join("update-000002"))
                .unwrap()
                .updates,
            2
        );
    }
}
