//! From protocol messages to the network's inputs (docs/model.md): RGB/255
//! and depth/max_depth channel-first, the map as multi-hot channels (42
//! classes, or the 3 occupancy states), the goal as (distance, cos, sin).
//! The policy (acting) and the trainer (learning) encode observations with
//! these same functions, so both see the same numbers.

use crate::config::ModelConfig;
use mast_msgs::{MapMsg, Observation};

/// What a network takes and gives: the sizes its inputs are encoded to.
#[derive(Debug, Clone, PartialEq)]
pub struct Interface {
    /// RGB-D side (square).
    pub image_size: usize,
    /// `(channels, side)` of the map input, for map variants.
    pub map: Option<(usize, usize)>,
    /// GRU width N_h.
    pub hidden: usize,
    /// Whether the model outputs attention weights.
    pub attention: bool,
}

impl Interface {
    /// The interface of the network `cfg` describes.
    pub fn of(cfg: &ModelConfig) -> Interface {
        Interface {
            image_size: cfg.image_size as usize,
            map: cfg
                .map_channels()
                .map(|c| (c as usize, cfg.map_side as usize)),
            hidden: cfg.hidden as usize,
            attention: cfg.variant.has_attention(),
        }
    }
}

/// An observation (and map) that does not fit the loaded model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct FeatureError(pub String);

impl FeatureError {
    /// A short stable name for counters.
    pub fn kind(&self) -> &'static str {
        "mismatch"
    }
}

/// Appends one sample's `rgbd` (`[4, H, W]`) to `out`.
pub fn push_rgbd(
    obs: &Observation,
    iface: &Interface,
    out: &mut Vec<f32>,
) -> Result<(), FeatureError> {
    let (w, h) = (obs.camera.width as usize, obs.camera.height as usize);
    let s = iface.image_size;
    if w != s || h != s {
        return Err(FeatureError(format!(
            "observation is {w}x{h}, the model takes {s}x{s}"
        )));
    }
    let rgb = obs
        .rgb
        .as_u8()
        .map_err(|e| FeatureError(format!("rgb: {e}")))?;
    let depth = obs
        .depth
        .to_f32()
        .map_err(|e| FeatureError(format!("depth: {e}")))?;
    let n = w * h;
    for c in 0..3 {
        out.extend((0..n).map(|p| rgb[3 * p + c] as f32 / 255.0));
    }
    let max = obs.camera.max_depth.max(1e-6);
    out.extend(depth.iter().map(|d| (d / max).clamp(0.0, 1.0)));
    Ok(())
}

/// Appends one sample's `map` (`[C, S, S]`) to `out`: bit `k` of a cell's
/// class set becomes channel `k` (C = classes), or occupancy value `v`
/// becomes channel `v` (C = 3).
pub fn push_map(map: &MapMsg, iface: &Interface, out: &mut Vec<f32>) -> Result<(), FeatureError> {
    let Some((channels, side)) = iface.map else {
        return Ok(());
    };
    let s = map.semantic.shape.first().copied().unwrap_or(0) as usize;
    if s != side {
        return Err(FeatureError(format!(
            "map is {s}x{s}, the model takes {side}x{side}"
        )));
    }
    let cells = side * side;
    let start = out.len();
    out.resize(start + channels * cells, 0.0);
    if channels == 3 {
        let occ = map
            .occupancy
            .as_u8()
            .map_err(|e| FeatureError(format!("occupancy: {e}")))?;
        for (cell, &v) in occ.iter().enumerate() {
            if (v as usize) < 3 {
                out[start + v as usize * cells + cell] = 1.0;
            }
        }
    } else {
        let sem = map
            .semantic
            .to_u64()
            .map_err(|e| FeatureError(format!("semantic: {e}")))?;
        for (cell, &bits) in sem.iter().enumerate() {
            for k in 0..channels.min(64) {
                if bits >> k & 1 == 1 {
                    out[start + k * cells + cell] = 1.0;
                }
            }
        }
    }
    Ok(())
}

/// The goal features: distance (m), cos and sin of the bearing.
pub fn goal(obs: &Observation) -> [f32; 3] {
    [
        obs.goal.distance,
        obs.goal.angle.cos(),
        obs.goal.angle.sin(),
    ]
}
