//! Which network to build: the paper's variants (Table II) and the two
//! presets, `paper` (the paper's sizes) and `cpu` (small enough to train on
//! 2 cores), with the FLOPs each costs per step.

use crate::position::MapPosition;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The agents of the paper's ablation (Table II).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Variant {
    /// RGB-D only.
    Rgbd,
    /// RGB-D, trained with the exploration reward (same network as `rgbd`).
    RgbdExp,
    /// RGB-D + semantic map through the 3-layer CNN.
    RgbdSem,
    /// RGB-D + occupancy map through the 3-layer CNN (exp4nav).
    RgbdOcc,
    /// RGB-D + occupancy map through the map Transformer.
    RgbdOccAtt,
    /// MaAST: RGB-D + semantic map through the map Transformer.
    Mast,
}

/// What a variant's map input holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapKind {
    /// A bag of mpcat40 classes per cell.
    Semantic,
    /// Unexplored / free / obstacle per cell (one-hot).
    Occupancy,
}

/// How a variant reads its map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapEncoder {
    Cnn,
    Transformer,
}

impl Variant {
    pub const ALL: [Variant; 6] = [
        Variant::Rgbd,
        Variant::RgbdExp,
        Variant::RgbdSem,
        Variant::RgbdOcc,
        Variant::RgbdOccAtt,
        Variant::Mast,
    ];

    /// The command-line name (`rgbd-occ-att`, `mast`, …).
    pub fn name(self) -> &'static str {
        match self {
            Variant::Rgbd => "rgbd",
            Variant::RgbdExp => "rgbd-exp",
            Variant::RgbdSem => "rgbd-sem",
            Variant::RgbdOcc => "rgbd-occ",
            Variant::RgbdOccAtt => "rgbd-occ-att",
            Variant::Mast => "mast",
        }
    }

    /// The map the variant reads, if any.
    pub fn map(self) -> Option<(MapKind, MapEncoder)> {
        match self {
            Variant::Rgbd | Variant::RgbdExp => None,
            Variant::RgbdSem => Some((MapKind::Semantic, MapEncoder::Cnn)),
            Variant::RgbdOcc => Some((MapKind::Occupancy, MapEncoder::Cnn)),
            Variant::RgbdOccAtt => Some((MapKind::Occupancy, MapEncoder::Transformer)),
            Variant::Mast => Some((MapKind::Semantic, MapEncoder::Transformer)),
        }
    }

    /// Whether the network outputs attention weights.
    pub fn has_attention(self) -> bool {
        matches!(self.map(), Some((_, MapEncoder::Transformer)))
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown variant or preset name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown {what} `{name}` (expected one of: {expected})")]
pub struct UnknownName {
    pub what: &'static str,
    pub name: String,
    pub expected: String,
}

impl FromStr for Variant {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Variant::ALL
            .into_iter()
            .find(|v| v.name() == s)
            .ok_or_else(|| UnknownName {
                what: "variant",
                name: s.to_string(),
                expected: Variant::ALL.map(|v| v.name()).join(", "),
            })
    }
}

/// The sizes of the two presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// The paper's numbers: N_h 512, map Transformer 2 layers × 4 heads × 128.
    Paper,
    /// Small enough to train on 2 CPU cores.
    Cpu,
}

impl FromStr for Preset {
    type Err = UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(Preset::Paper),
            "cpu" => Ok(Preset::Cpu),
            other => Err(UnknownName {
                what: "config",
                name: other.to_string(),
                expected: "cpu, paper".into(),
            }),
        }
    }
}

/// A 3-layer CNN (Habitat's SimpleCNN shape): `(out channels, kernel,
/// stride)` per layer, each followed by ReLU, then flatten → linear →
/// ReLU to `hidden`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CnnSpec {
    pub layers: [(u32, u32, u32); 3],
}

impl CnnSpec {
    /// Habitat's SimpleCNN: 8×8/4 → 32, 4×4/2 → 64, 3×3/1 → 32.
    pub const SIMPLE: CnnSpec = CnnSpec {
        layers: [(32, 8, 4), (64, 4, 2), (32, 3, 1)],
    };
    /// The same three layers with kernels fit for a 16–32 cell map:
    /// 4×4/2 → 32, 3×3/1 → 64, 3×3/1 → 32.
    pub const MAP: CnnSpec = CnnSpec {
        layers: [(32, 4, 2), (64, 3, 1), (32, 3, 1)],
    };
    /// Three 3×3/1 layers for an 8-cell map (8 → 6 → 4 → 2).
    pub const SMALL_MAP: CnnSpec = CnnSpec {
        layers: [(32, 3, 1), (64, 3, 1), (32, 3, 1)],
    };

    /// Output side for a square input of side `n` (no padding).
    pub fn out_side(&self, n: u32) -> Option<u32> {
        self.layers
            .iter()
            .try_fold(n, |n, &(_, k, s)| (n >= k).then(|| (n - k) / s + 1))
    }
}

/// Everything that shapes the network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    pub variant: Variant,
    /// RGB-D input side, pixels (square).
    pub image_size: u32,
    /// Map side `2r`, cells.
    pub map_side: u32,
    /// Classes in a semantic map cell's bag (mpcat40: 42).
    pub num_classes: u32,
    /// N_h: CNN/map embedding and GRU width.
    pub hidden: u32,
    /// Map Transformer width.
    pub embed: u32,
    /// Map Transformer heads.
    pub heads: u32,
    /// Map Transformer layers.
    pub layers: u32,
    /// Map Transformer feed-forward width (1×1 convolutions).
    pub feed_forward: u32,
    /// Width of the previous-action and goal embeddings.
    pub small_embed: u32,
    pub visual_cnn: CnnSpec,
    pub map_cnn: CnnSpec,
    /// How the map Transformer numbers cells for its position embedding
    /// (`model.map_position`; `rings` is the paper's, `cells` sees
    /// direction).
    pub map_position: MapPosition,
}

/// The `[model]` config section: choices about the network beyond the
/// variant and the preset. The policy and the trainer both read it, so the
/// network the policy serves before the first update is the one the
/// trainer trains.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelSettings {
    /// The map Transformer's position embedding: `"cells"` (default, one
    /// per cell: sees direction) or `"rings"` (the paper's Gaussian rings:
    /// one per distance, blind to direction). docs/model.md, "Map
    /// position", has the measurements behind the default.
    pub map_position: MapPosition,
}

/// Number of actions (STOP, FORWARD, LEFT, RIGHT).
pub const NUM_ACTIONS: u32 = 4;
/// Previous-action vocabulary: the 4 actions and "none" (episode start).
pub const PREV_ACTIONS: u32 = 5;
/// The `prev_action` input meaning "none": the first step of an episode.
pub const NO_ACTION: i64 = NUM_ACTIONS as i64;
/// Goal features: distance, cos(angle), sin(angle).
pub const GOAL_FEATURES: u32 = 3;

impl ModelConfig {
    /// A preset for `variant`.
    pub fn preset(variant: Variant, preset: Preset) -> ModelConfig {
        match preset {
            // N_h = 512, 2 layers, 4 heads, 128-d as in the paper; 128² images
            // (the sim's default) and a 32-cell map (r = 16).
            Preset::Paper => ModelConfig {
                variant,
                image_size: 128,
                map_side: 32,
                num_classes: 42,
                hidden: 512,
                embed: 128,
                heads: 4,
                layers: 2,
                feed_forward: 512,
                small_embed: 32,
                visual_cnn: CnnSpec::SIMPLE,
                map_cnn: CnnSpec::MAP,
                map_position: MapPosition::default(),
            },
            // 64² images, the mapper's default 8-cell map (64 tokens of
            // 0.5 m: ±2 m around the agent), N_h 128 and a 64-wide
            // Transformer. A 16-cell map (256 tokens) is too slow to train
            // on 2 cores: attention is quadratic in the tokens
            // (docs/mapper.md, `radius`, has the measurement).
            Preset::Cpu => ModelConfig {
                variant,
                image_size: 64,
                map_side: 8,
                num_classes: 42,
                hidden: 128,
                embed: 64,
                heads: 4,
                layers: 2,
                feed_forward: 128,
                small_embed: 32,
                visual_cnn: CnnSpec::SIMPLE,
                map_cnn: CnnSpec::SMALL_MAP,
                map_position: MapPosition::default(),
            },
        }
    }

    /// This config with the `[model]` section's choices applied.
    pub fn with_settings(mut self, settings: &ModelSettings) -> ModelConfig {
        self.map_position = settings.map_position;
        self
    }

    /// Channels of the map input: classes, or the 3 occupancy states.
    pub fn map_channels(&self) -> Option<u32> {
        self.variant.map().map(|(kind, _)| match kind {
            MapKind::Semantic => self.num_classes,
            MapKind::Occupancy => 3,
        })
    }

    /// Checks that the sizes fit together; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self
            .visual_cnn
            .out_side(self.image_size)
            .is_none_or(|s| s == 0)
        {
            return Err(format!(
                "image_size {} is too small for the visual CNN",
                self.image_size
            ));
        }
        if self.hidden == 0 || self.small_embed == 0 {
            return Err("hidden and small_embed must be positive".into());
        }
        if let Some((_, enc)) = self.variant.map() {
            if self.map_side == 0 || self.map_side % 2 != 0 {
                return Err(format!(
                    "map_side must be a positive even number, got {}",
                    self.map_side
                ));
            }
            match enc {
                MapEncoder::Cnn => {
                    if self.map_cnn.out_side(self.map_side).is_none_or(|s| s == 0) {
                        return Err(format!(
                            "map_side {} is too small for the map CNN",
                            self.map_side
                        ));
                    }
                }
                MapEncoder::Transformer => {
                    if self.heads == 0 || self.embed % self.heads != 0 {
                        return Err(format!(
                            "embed {} must be a multiple of heads {}",
                            self.embed, self.heads
                        ));
                    }
                    if self.layers == 0 || self.feed_forward == 0 {
                        return Err("layers and feed_forward must be positive".into());
                    }
                }
            }
        }
        Ok(())
    }

    /// Floating-point operations of one forward pass for one sample
    /// (multiply-adds count 2; activations, norms and softmax are left out,
    /// they are a few percent).
    pub fn flops(&self) -> u64 {
        let cnn = |spec: &CnnSpec, side: u32, in_ch: u32| -> u64 {
            let mut n = side as u64;
            let mut c = in_ch as u64;
            let mut total = 0;
            for &(out, k, s) in &spec.layers {
                n = (n - k as u64) / s as u64 + 1;
                total += 2 * n * n * out as u64 * c * (k * k) as u64;
                c = out as u64;
            }
            total + 2 * n * n * c * self.hidden as u64
        };
        let h = self.hidden as u64;
        let mut total = cnn(&self.visual_cnn, self.image_size, 4);
        if let (Some((_, enc)), Some(ch)) = (self.variant.map(), self.map_channels()) {
            total += match enc {
                MapEncoder::Cnn => cnn(&self.map_cnn, self.map_side, ch),
                MapEncoder::Transformer => {
                    let t = (self.map_side * self.map_side) as u64;
                    let (d, f) = (self.embed as u64, self.feed_forward as u64);
                    let per_layer = 2 * t * d * 3 * d   // Q, K, V
                        + 2 * t * t * d * 2               // scores and context
                        + 2 * t * d * d                   // output projection
                        + 2 * t * d * f * 2; // feed-forward
                    2 * t * ch as u64 * d + self.layers as u64 * per_layer + 2 * d * h
                }
            };
            total += 2 * 2 * h * h; // fusion FC
        }
        let e = self.small_embed as u64;
        let gru_in = h + 2 * e;
        total += 2 * GOAL_FEATURES as u64 * e; // goal embedding
        total += 2 * 3 * h * (gru_in + h); // GRU gates
        total + 2 * h * (NUM_ACTIONS as u64 + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_list_the_choices() {
        for v in Variant::ALL {
            assert_eq!(v.name().parse::<Variant>().unwrap(), v);
        }
        let err = "maast".parse::<Variant>().unwrap_err().to_string();
        assert!(
            err.contains("rgbd-occ-att") && err.contains("mast"),
            "{err}"
        );
        assert!("gpu".parse::<Preset>().is_err());
    }

    #[test]
    fn presets_are_valid_and_cnn_sides_match_habitat() {
        assert_eq!(CnnSpec::SIMPLE.out_side(64), Some(4));
        assert_eq!(CnnSpec::SIMPLE.out_side(128), Some(12));
        assert_eq!(CnnSpec::SIMPLE.out_side(256), Some(28));
        assert_eq!(CnnSpec::MAP.out_side(16), Some(3));
        assert_eq!(CnnSpec::SMALL_MAP.out_side(8), Some(2));
        assert_eq!(CnnSpec::MAP.out_side(8), None);
        assert_eq!(CnnSpec::SIMPLE.out_side(16), None);
        for v in Variant::ALL {
            for p in [Preset::Cpu, Preset::Paper] {
                ModelConfig::preset(v, p).validate().unwrap();
            }
        }
        let mut bad = ModelConfig::preset(Variant::Mast, Preset::Cpu);
        bad.heads = 3;
        assert!(bad.validate().unwrap_err().contains("heads"));
    }

    #[test]
    fn flops_grow_with_the_map_transformer() {
        let cpu = |v| ModelConfig::preset(v, Preset::Cpu).flops();
        assert_eq!(cpu(Variant::Rgbd), cpu(Variant::RgbdExp));
        assert!(cpu(Variant::Mast) > cpu(Variant::RgbdSem));
        // The yardstick: 256 tokens of width 128 (feed-forward 128), two
        // layers, about 0.2 GFLOP per sample forward.
        let mut c = ModelConfig::preset(Variant::Mast, Preset::Cpu);
        c.map_side = 16;
        c.embed = 128;
        c.feed_forward = 128;
        let t = 256u64;
        let layers = 2
            * (2 * t * 128 * 384 + 2 * t * t * 128 * 2 + 2 * t * 128 * 128 + 2 * t * 128 * 128 * 2);
        assert!(
            (layers as f64 / 1e9 - 0.17).abs() < 0.01,
            "{}",
            layers as f64 / 1e9
        );
        // flops() adds the layers plus the small embedding/fusion terms.
        let mut rgbd = c.clone();
        rgbd.variant = Variant::Rgbd;
        let extra = c.flops() - rgbd.flops();
        assert!(
            extra > layers && (extra as f64) < layers as f64 * 1.1,
            "{extra} vs {layers}"
        );
    }
}
