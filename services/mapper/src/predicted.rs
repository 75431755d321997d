//! The predicted-semantics mode (`[mapper.predicted]`): instead of the
//! sim's exact labels, the mapper writes labels as a semantic segmentation
//! network would give them: some dropped, some confused with a similar
//! class, optionally only coarse classes. The noise is seeded from each
//! observation's header, so maps stay a pure function of the observations.
//! `docs/mapper.md` gives the confusion groups and the coarse classes.

use mast_msgs::mpcat40::{self as c, ClassId, NUM_CLASSES};
use mast_msgs::seed::splitmix64;
use mast_msgs::Header;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

/// The `[mapper.predicted]` section: simulates a semantic segmentation
/// network in place of the sim's perfect semantic sensor. Applied to the
/// semantic image before mapping, in this order: keep only confident pixels
/// (a 3×3 neighbourhood of one class), of those keep a random
/// `keep_fraction`, replace a kept label by a similar class with probability
/// `confusion` ([`CONFUSION_GROUPS`]), then optionally map onto the coarse
/// set ([`coarse_class`]). Dropped labels add no class bit but their points
/// still count for occupancy and coverage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictedSemantics {
    /// Use predicted instead of ground-truth semantics. Default false.
    pub enabled: bool,
    /// Seed of the noise; the generator of each observation is seeded from
    /// (seed, env_id, episode_id, step), so replays reproduce. Default 0.
    pub seed: u64,
    /// Share of the confident pixels whose label is kept, in [0, 1].
    /// Default 0.7.
    pub keep_fraction: f32,
    /// Probability that a kept label is replaced by a similar class (when
    /// its class has one), in [0, 1]. Default 0.1.
    pub confusion: f32,
    /// Map the labels onto the coarse class set of [`coarse_class`].
    /// Default false.
    pub coarse: bool,
}

impl Default for PredictedSemantics {
    fn default() -> Self {
        PredictedSemantics {
            enabled: false,
            seed: 0,
            keep_fraction: 0.7,
            confusion: 0.1,
            coarse: false,
        }
    }
}

impl PredictedSemantics {
    /// Checks the values; the message names the bad key.
    pub fn validate(&self) -> Result<(), String> {
        if !(0.0..=1.0).contains(&self.keep_fraction) {
            return Err(format!(
                "mapper.predicted.keep_fraction must be in [0, 1], got {}",
                self.keep_fraction
            ));
        }
        if !(0.0..=1.0).contains(&self.confusion) {
            return Err(format!(
                "mapper.predicted.confusion must be in [0, 1], got {}",
                self.confusion
            ));
        }
        Ok(())
    }
}

/// Label of a pixel whose prediction was dropped.
pub const NO_LABEL: u8 = u8::MAX;

/// Groups of classes a segmentation network confuses with each other. A
/// class's similar classes are the other members of every group it is in
/// ([`similar_classes`]); the relation is symmetric.
pub const CONFUSION_GROUPS: &[&[ClassId]] = &[
    &[c::CHAIR, c::STOOL, c::SEATING],
    &[c::TABLE, c::COUNTER],
    &[c::CABINET, c::CHEST_OF_DRAWERS, c::SHELVING],
    &[c::SOFA, c::SEATING, c::CUSHION],
    &[c::SINK, c::TOILET, c::BATHTUB],
    &[c::SHOWER, c::BATHTUB],
    &[c::PICTURE, c::TV_MONITOR, c::BOARD_PANEL],
    &[c::DOOR, c::WALL],
    &[c::CURTAIN, c::BLINDS],
    &[c::BED, c::SOFA],
    &[c::WINDOW, c::MIRROR],
    &[c::TOWEL, c::CLOTHES],
    &[c::COLUMN, c::BEAM],
];

/// The classes `class` may be confused with (sorted, without itself).
pub fn similar_classes(class: ClassId) -> Vec<ClassId> {
    let mut out: Vec<ClassId> = CONFUSION_GROUPS
        .iter()
        .filter(|g| g.contains(&class))
        .flat_map(|g| g.iter().copied())
        .filter(|&k| k != class)
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// The coarse class of `class` (predicted mode with `coarse = true`):
///
/// | coarse | classes |
/// | --- | --- |
/// | wall | wall, column, beam, railing |
/// | window | window, curtain, blinds |
/// | furniture | chair, table, cabinet, cushion, sofa, bed, chest_of_drawers, stool, counter, shelving, seating, furniture |
/// | appliances | sink, toilet, shower, bathtub, fireplace, tv_monitor, appliances |
/// | objects | picture, plant, towel, mirror, lighting, board_panel, gym_equipment, clothes, objects, misc |
/// | (itself) | void, floor, door, stairs, ceiling, unlabeled |
pub fn coarse_class(class: ClassId) -> ClassId {
    match class {
        c::WALL | c::COLUMN | c::BEAM | c::RAILING => c::WALL,
        c::WINDOW | c::CURTAIN | c::BLINDS => c::WINDOW,
        c::CHAIR
        | c::TABLE
        | c::CABINET
        | c::CUSHION
        | c::SOFA
        | c::BED
        | c::CHEST_OF_DRAWERS
        | c::STOOL
        | c::COUNTER
        | c::SHELVING
        | c::SEATING
        | c::FURNITURE => c::FURNITURE,
        c::SINK
        | c::TOILET
        | c::SHOWER
        | c::BATHTUB
        | c::FIREPLACE
        | c::TV_MONITOR
        | c::APPLIANCES => c::APPLIANCES,
        c::PICTURE
        | c::PLANT
        | c::TOWEL
        | c::MIRROR
        | c::LIGHTING
        | c::BOARD_PANEL
        | c::GYM_EQUIPMENT
        | c::CLOTHES
        | c::OBJECTS
        | c::MISC => c::OBJECTS,
        other => other,
    }
}

/// The seed of the predicted-semantics generator of one observation.
pub fn observation_seed(seed: u64, header: &Header) -> u64 {
    let mut s = splitmix64(seed);
    s = splitmix64(s ^ header.env_id as u64);
    s = splitmix64(s ^ header.episode_id);
    splitmix64(s ^ header.step as u64)
}

/// Per-class table of similar classes, built once.
#[derive(Debug, Clone)]
pub(crate) struct Similar {
    classes: [[ClassId; 8]; NUM_CLASSES],
    len: [u8; NUM_CLASSES],
}

impl Similar {
    pub(crate) fn new() -> Similar {
        let mut t = Similar {
            classes: [[0; 8]; NUM_CLASSES],
            len: [0; NUM_CLASSES],
        };
        for k in 0..NUM_CLASSES {
            let s = similar_classes(k as ClassId);
            let n = s.len().min(8);
            t.classes[k][..n].copy_from_slice(&s[..n]);
            t.len[k] = n as u8;
        }
        t
    }
}

/// Applies the predicted-semantics noise of `cfg` to a `width × height`
/// semantic image (class ids `< NUM_CLASSES`), writing one label per pixel
/// into `out` ([`NO_LABEL`] where dropped). Ignores `cfg.enabled`.
/// Deterministic: a function of `cfg`, `header` (env, episode, step) and the
/// image only.
pub fn predict_labels(
    cfg: &PredictedSemantics,
    header: &Header,
    semantic: &[u8],
    width: usize,
    height: usize,
    out: &mut Vec<u8>,
) {
    predict_with(cfg, &Similar::new(), header, semantic, width, height, out)
}

/// [`predict_labels`] with the table of similar classes built already.
pub(crate) fn predict_with(
    cfg: &PredictedSemantics,
    similar: &Similar,
    header: &Header,
    semantic: &[u8],
    width: usize,
    height: usize,
    out: &mut Vec<u8>,
) {
    assert_eq!(semantic.len(), width * height, "semantic image size");
    out.clear();
    out.resize(semantic.len(), NO_LABEL);
    let mut rng = Pcg64Mcg::seed_from_u64(observation_seed(cfg.seed, header));
    // Thresholds on 24-bit uniforms, so every pixel draws exactly one u64
    // and the stream position never depends on the image content.
    let keep_t = (cfg.keep_fraction as f64 * (1u64 << 24) as f64) as u64;
    let conf_t = (cfg.confusion as f64 * (1u64 << 24) as f64) as u64;
    for v in 0..height {
        let v0 = v.saturating_sub(1);
        let v1 = (v + 1).min(height - 1);
        for u in 0..width {
            let r: u64 = rng.random();
            let class = semantic[v * width + u];
            let u0 = u.saturating_sub(1);
            let u1 = (u + 1).min(width - 1);
            let mut confident = true;
            'n: for vv in v0..=v1 {
                for uu in u0..=u1 {
                    if semantic[vv * width + uu] != class {
                        confident = false;
                        break 'n;
                    }
                }
            }
            if !confident || (r & 0xff_ffff) >= keep_t {
                continue;
            }
            let mut label = class;
            let n = similar.len[class as usize] as u64;
            if n > 0 && ((r >> 24) & 0xff_ffff) < conf_t {
                label = similar.classes[class as usize][((r >> 48) % n) as usize];
            }
            if cfg.coarse {
                label = coarse_class(label);
            }
            out[v * width + u] = label;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn confusion_table_is_symmetric_and_coarse_is_idempotent() {
        for k in 0..NUM_CLASSES as ClassId {
            for s in similar_classes(k) {
                assert_ne!(s, k);
                assert!(similar_classes(s).contains(&k), "{k} ~ {s} not symmetric");
            }
            assert!(similar_classes(k).len() <= 8);
            assert_eq!(coarse_class(coarse_class(k)), coarse_class(k));
        }
        assert_eq!(similar_classes(c::CHAIR), vec![c::STOOL, c::SEATING]);
        assert_eq!(coarse_class(c::BED), c::FURNITURE);
    }
}
