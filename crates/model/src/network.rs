//! The policy network as an ONNX graph (paper §III-B/C; docs/model.md).
//!
//! ```text
//! rgbd ─ f_CNN ─────────────┐
//! map ─ f_MAP (CNN | ATT) ──┴ concat → FC ─┐
//! prev_action ─ embedding ─────────────────┼ concat → GRU → actor (4 logits)
//! goal ─ linear ───────────────────────────┘              → critic (value)
//! ```
//!
//! Inputs: `rgbd` `[B,4,H,W]` (RGB/255 and depth/max_depth), `map`
//! `[B,C,S,S]` multi-hot (C = classes or the 3 occupancy states; map variants
//! only), `goal` `[B,3]` (distance m, cos, sin of the bearing),
//! `prev_action` `[B]` i64 (4 = none, at episode start), `h0` `[1,B,N_h]`,
//! `not_done` `[B,1]` (0 resets the GRU state). Outputs: `logits` `[B,4]`,
//! `value` `[B,1]`, `h1` `[1,B,N_h]`, and for the Transformer variants
//! `attention` `[B,heads,T,T]` (last layer).
//!
//! Both branches enter the fusion through a LayerNorm of their own
//! (`fuse.ln_visual`, `fuse.ln_map`), applied to each encoder's last linear
//! output before its ReLU, so the image and the map start at the same scale
//! whatever their encoders, and neither branch's units can all go silent
//! (docs/model.md, "Balanced branches").
//!
//! Weights come from a [`ParamSource`] by name, so the same writer exports
//! seeded random weights ([`SeededInit`]) or trained ones ([`NamedWeights`]).
//! Linear weights are `[in, out]` (x·W + b); convolutions `[out, in, k, k]`;
//! the GRU is ONNX's (gates z, r, h; `linear_before_reset = 1`).

use crate::config::{CnnSpec, MapEncoder, ModelConfig, GOAL_FEATURES, NUM_ACTIONS, PREV_ACTIONS};
use crate::onnx::{data_type::FLOAT, data_type::INT64, Attr, Dim, GraphBuilder};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use std::collections::BTreeMap;

/// How a parameter is initialised when no trained value exists.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Init {
    /// Uniform in `[-bound, bound]`.
    Uniform(f32),
    /// Normal with mean 0 and this standard deviation (BERT's 0.02 for the
    /// map Transformer).
    Normal(f32),
    /// Every element equal.
    Constant(f32),
}

/// Standard deviation of the map Transformer's weights and embeddings at
/// initialisation, with zero biases: BERT's, so attention and the
/// feed-forward start near the identity of the residual path and the
/// embedding LayerNorm sets the tokens' scale.
pub const TRANSFORMER_INIT_STD: f32 = 0.02;

/// A parameter the network needs.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    pub name: String,
    pub shape: Vec<usize>,
    pub init: Init,
}

/// Why a model cannot be exported.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("invalid model config: {0}")]
    Config(String),
    #[error("weight `{name}`: {reason}")]
    Weight { name: String, reason: String },
}

/// Where parameter values come from.
pub trait ParamSource {
    fn values(&mut self, spec: &ParamSpec) -> Result<Vec<f32>, ModelError>;
}

/// Seeded random initialisation (PyTorch's default bounds; normal values by
/// Box–Muller, so they are the same on every platform).
pub struct SeededInit(Pcg64Mcg);

impl SeededInit {
    pub fn new(seed: u64) -> Self {
        SeededInit(Pcg64Mcg::seed_from_u64(seed))
    }
}

impl ParamSource for SeededInit {
    fn values(&mut self, spec: &ParamSpec) -> Result<Vec<f32>, ModelError> {
        let n: usize = spec.shape.iter().product();
        Ok(match spec.init {
            Init::Constant(c) => vec![c; n],
            Init::Uniform(b) => (0..n).map(|_| self.0.random_range(-b..=b)).collect(),
            Init::Normal(std) => (0..n)
                .map(|_| {
                    // u1 in (0, 1] keeps the logarithm finite.
                    let u1: f64 = 1.0 - self.0.random_range(0.0..1.0);
                    let u2: f64 = self.0.random_range(0.0..1.0);
                    let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                    (z * std as f64) as f32
                })
                .collect(),
        })
    }
}

/// Trained weights by name (what the trainer exports); shapes must match.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NamedWeights(pub BTreeMap<String, (Vec<usize>, Vec<f32>)>);

impl ParamSource for NamedWeights {
    fn values(&mut self, spec: &ParamSpec) -> Result<Vec<f32>, ModelError> {
        let err = |reason: String| ModelError::Weight {
            name: spec.name.clone(),
            reason,
        };
        let (shape, values) = self
            .0
            .get(&spec.name)
            .ok_or_else(|| err("missing".into()))?;
        if *shape != spec.shape {
            return Err(err(format!(
                "shape {shape:?}, the network needs {:?}",
                spec.shape
            )));
        }
        if values.len() != shape.iter().product::<usize>() || values.iter().any(|v| !v.is_finite())
        {
            return Err(err("wrong length or non-finite values".into()));
        }
        Ok(values.clone())
    }
}

impl NamedWeights {
    /// The seeded start weights of the network of `cfg`, by name: what
    /// [`export`] with [`SeededInit::new`]`(seed)` writes.
    pub fn seeded(cfg: &ModelConfig, seed: u64) -> Result<NamedWeights, ModelError> {
        let mut init = SeededInit::new(seed);
        let mut named = NamedWeights::default();
        for spec in param_specs(cfg)? {
            let values = init.values(&spec)?;
            named.0.insert(spec.name, (spec.shape, values));
        }
        Ok(named)
    }
}

/// Records every parameter's spec (and hands out its initial values).
struct Recorder<'a> {
    source: &'a mut dyn ParamSource,
    specs: Vec<ParamSpec>,
}

struct Net<'a> {
    g: GraphBuilder,
    params: Recorder<'a>,
}

impl Net<'_> {
    fn param(&mut self, name: &str, shape: &[usize], init: Init) -> Result<String, ModelError> {
        let spec = ParamSpec {
            name: name.to_string(),
            shape: shape.to_vec(),
            init,
        };
        let values = self.params.source.values(&spec)?;
        let dims: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
        self.params.specs.push(spec);
        Ok(self.g.init_f32(name, &dims, &values))
    }

    fn linear(
        &mut self,
        x: &str,
        name: &str,
        input: usize,
        output: usize,
    ) -> Result<String, ModelError> {
        let b = 1.0 / (input as f32).sqrt();
        self.linear_bounded(x, name, input, output, b)
    }

    fn linear_bounded(
        &mut self,
        x: &str,
        name: &str,
        input: usize,
        output: usize,
        bound: f32,
    ) -> Result<String, ModelError> {
        let init = Init::Uniform(bound);
        self.linear_init(x, name, (input, output), init, init)
    }

    /// `x·W + b` with `W` `[input, output]` and `b` `[output]` drawn by the
    /// given inits.
    fn linear_init(
        &mut self,
        x: &str,
        name: &str,
        (input, output): (usize, usize),
        weight: Init,
        bias: Init,
    ) -> Result<String, ModelError> {
        let w = self.param(&format!("{name}.weight"), &[input, output], weight)?;
        let b = self.param(&format!("{name}.bias"), &[output], bias)?;
        let y = self
            .g
            .op("MatMul", &[x, &w], &format!("{name}.matmul"), &[]);
        Ok(self.g.op("Add", &[&y, &b], &format!("{name}.out"), &[]))
    }

    /// A linear map with the map Transformer's init: normal weights of
    /// [`TRANSFORMER_INIT_STD`], zero biases.
    fn linear_normal(
        &mut self,
        x: &str,
        name: &str,
        input: usize,
        output: usize,
    ) -> Result<String, ModelError> {
        let (w, b) = (Init::Normal(TRANSFORMER_INIT_STD), Init::Constant(0.0));
        self.linear_init(x, name, (input, output), w, b)
    }

    fn relu(&mut self, x: &str) -> String {
        self.g.op("Relu", &[x], &format!("{x}.relu"), &[])
    }

    /// A 3-layer CNN (+ ReLUs), flattened and projected to `hidden` (no
    /// ReLU after the projection: the caller adds it, after the fusion's
    /// LayerNorm for a map variant).
    fn cnn(
        &mut self,
        x: &str,
        name: &str,
        spec: &CnnSpec,
        in_ch: usize,
        side: u32,
        hidden: usize,
    ) -> Result<String, ModelError> {
        let mut x = x.to_string();
        let mut c = in_ch;
        for (l, &(out, k, s)) in spec.layers.iter().enumerate() {
            let fan_in = c * (k * k) as usize;
            let bound = 1.0 / (fan_in as f32).sqrt();
            let w = self.param(
                &format!("{name}.conv{l}.weight"),
                &[out as usize, c, k as usize, k as usize],
                Init::Uniform(bound),
            )?;
            let b = self.param(
                &format!("{name}.conv{l}.bias"),
                &[out as usize],
                Init::Uniform(bound),
            )?;
            let y = self.g.op(
                "Conv",
                &[&x, &w, &b],
                &format!("{name}.conv{l}.out"),
                &[
                    ("kernel_shape", Attr::Ints(vec![k as i64, k as i64])),
                    ("strides", Attr::Ints(vec![s as i64, s as i64])),
                ],
            );
            x = self.relu(&y);
            c = out as usize;
        }
        let n = spec.out_side(side).expect("validated") as usize;
        let flat = self.g.op(
            "Flatten",
            &[&x],
            &format!("{name}.flat"),
            &[("axis", Attr::Int(1))],
        );
        let y = self.linear(&flat, &format!("{name}.fc"), c * n * n, hidden)?;
        Ok(y)
    }

    fn layer_norm(&mut self, x: &str, name: &str, d: usize) -> Result<String, ModelError> {
        let s = self.param(&format!("{name}.scale"), &[d], Init::Constant(1.0))?;
        let b = self.param(&format!("{name}.bias"), &[d], Init::Constant(0.0))?;
        Ok(self.g.op(
            "LayerNormalization",
            &[x, &s, &b],
            &format!("{name}.out"),
            &[("axis", Attr::Int(-1)), ("epsilon", Attr::Float(LN_EPS))],
        ))
    }

    fn shape(&mut self, name: &str, dims: &[i64]) -> String {
        self.g.init_i64(name, &[dims.len() as i64], dims)
    }
}

/// LayerNorm epsilon (the map Transformer's and the fusion's).
pub const LN_EPS: f32 = 1e-5;

/// The exported model and what went into it.
#[derive(Debug, Clone)]
pub struct Exported {
    /// ONNX protobuf bytes.
    pub bytes: Vec<u8>,
    /// Every parameter, in graph order.
    pub params: Vec<ParamSpec>,
}

impl Exported {
    /// Number of trainable values.
    pub fn parameter_count(&self) -> usize {
        self.params
            .iter()
            .map(|p| p.shape.iter().product::<usize>())
            .sum()
    }
}

/// Writes the network of `cfg` with weights from `source`.
pub fn export(cfg: &ModelConfig, source: &mut dyn ParamSource) -> Result<Exported, ModelError> {
    cfg.validate().map_err(ModelError::Config)?;
    let mut net = Net {
        g: GraphBuilder::new(&format!("mast_{}", cfg.variant.name().replace('-', "_"))),
        params: Recorder {
            source,
            specs: vec![],
        },
    };
    let b = Dim::Named("batch");
    let (h, img) = (cfg.hidden as usize, cfg.image_size as i64);
    let rgbd = net.g.input(
        "rgbd",
        FLOAT,
        &[b.clone(), Dim::Fixed(4), Dim::Fixed(img), Dim::Fixed(img)],
    );
    let map_in = cfg.map_channels().map(|c| {
        let s = cfg.map_side as i64;
        net.g.input(
            "map",
            FLOAT,
            &[
                b.clone(),
                Dim::Fixed(c as i64),
                Dim::Fixed(s),
                Dim::Fixed(s),
            ],
        )
    });
    let goal = net.g.input(
        "goal",
        FLOAT,
        &[b.clone(), Dim::Fixed(GOAL_FEATURES as i64)],
    );
    let prev = net.g.input("prev_action", INT64, std::slice::from_ref(&b));
    let h0 = net.g.input(
        "h0",
        FLOAT,
        &[Dim::Fixed(1), b.clone(), Dim::Fixed(h as i64)],
    );
    let not_done = net.g.input("not_done", FLOAT, &[b.clone(), Dim::Fixed(1)]);

    // Each encoder's last linear output, before its ReLU.
    let r_emb = net.cnn(&rgbd, "visual", &cfg.visual_cnn, 4, cfg.image_size, h)?;
    let mut attention = None;
    let fused = match (cfg.variant.map(), map_in, cfg.map_channels()) {
        (Some((_, enc)), Some(map), Some(ch)) => {
            let m_emb = match enc {
                MapEncoder::Cnn => {
                    net.cnn(&map, "map", &cfg.map_cnn, ch as usize, cfg.map_side, h)?
                }
                MapEncoder::Transformer => {
                    let (emb, att) = transformer(&mut net, cfg, &map, ch as usize)?;
                    attention = Some(att);
                    emb
                }
            };
            // LayerNorm, then ReLU: every sample keeps about half of each
            // branch's units active, and both branches the same scale.
            let r_norm = net.layer_norm(&r_emb, "fuse.ln_visual", h)?;
            let r_norm = net.relu(&r_norm);
            let m_norm = net.layer_norm(&m_emb, "fuse.ln_map", h)?;
            let m_norm = net.relu(&m_norm);
            let cat = net.g.op(
                "Concat",
                &[&r_norm, &m_norm],
                "fuse.in",
                &[("axis", Attr::Int(1))],
            );
            let y = net.linear(&cat, "fuse", 2 * h, h)?;
            net.relu(&y)
        }
        _ => net.relu(&r_emb),
    };
    let e = cfg.small_embed as usize;
    let table = net.param(
        "prev_action.embedding",
        &[PREV_ACTIONS as usize, e],
        Init::Uniform(1.0),
    )?;
    let act = net.g.op(
        "Gather",
        &[&table, &prev],
        "prev_action.emb",
        &[("axis", Attr::Int(0))],
    );
    let goal_emb = net.linear(&goal, "goal", GOAL_FEATURES as usize, e)?;
    let x = net.g.op(
        "Concat",
        &[&fused, &act, &goal_emb],
        "gru.x2",
        &[("axis", Attr::Int(1))],
    );
    let axes0 = net.shape("axes0", &[0]);
    let x = net.g.op("Unsqueeze", &[&x, &axes0], "gru.x", &[]);
    let h_in = net.g.op("Mul", &[&h0, &not_done], "gru.h_in", &[]);
    let gin = h + 2 * e;
    let bound = 1.0 / (h as f32).sqrt();
    let w = net.param("gru.w", &[1, 3 * h, gin], Init::Uniform(bound))?;
    let r = net.param("gru.r", &[1, 3 * h, h], Init::Uniform(bound))?;
    let bias = net.param("gru.b", &[1, 6 * h], Init::Uniform(bound))?;
    net.g.node(
        "GRU",
        &[&x, &w, &r, &bias, "", &h_in],
        &["gru.y", "gru.h1"],
        &[
            ("hidden_size", Attr::Int(h as i64)),
            ("linear_before_reset", Attr::Int(1)),
        ],
    );
    let feat = net
        .g
        .op("Squeeze", &["gru.h1", &axes0], "gru.features", &[]);
    // A small actor init keeps the first policy close to uniform.
    let logits = net.linear_bounded(
        &feat,
        "actor",
        h,
        NUM_ACTIONS as usize,
        0.01 / (h as f32).sqrt(),
    )?;
    let value = net.linear(&feat, "critic", h, 1)?;
    net.g.output(
        "logits",
        &logits,
        FLOAT,
        &[b.clone(), Dim::Fixed(NUM_ACTIONS as i64)],
    );
    net.g
        .output("value", &value, FLOAT, &[b.clone(), Dim::Fixed(1)]);
    net.g.output(
        "h1",
        "gru.h1",
        FLOAT,
        &[Dim::Fixed(1), b.clone(), Dim::Fixed(h as i64)],
    );
    if let Some(att) = attention {
        let t = (cfg.map_side * cfg.map_side) as i64;
        net.g.output(
            "attention",
            &att,
            FLOAT,
            &[
                b,
                Dim::Fixed(cfg.heads as i64),
                Dim::Fixed(t),
                Dim::Fixed(t),
            ],
        );
    }
    let params = net.params.specs;
    let count: usize = params
        .iter()
        .map(|p| p.shape.iter().product::<usize>())
        .sum();
    let metadata = [
        ("mast.variant", cfg.variant.name().to_string()),
        ("mast.parameters", count.to_string()),
        ("mast.flops_per_step", cfg.flops().to_string()),
    ];
    let bytes = net
        .g
        .finish(&format!("MaAST policy, variant {}", cfg.variant), &metadata);
    Ok(Exported { bytes, params })
}

/// The map Transformer: bag of class embeddings + positional embedding of
/// `P` ([`crate::position::MapPosition`]), LayerNorm of the sum (BERT's
/// embedding LayerNorm), BERT-style post-LN layers with a per-cell
/// (1×1-convolution) feed-forward, mean-pooled over both spatial axes, projected
/// to N_h (before its ReLU, which follows the fusion's LayerNorm). Returns the embedding
/// `[B, N_h]` and the last layer's attention `[B, heads, T, T]`.
fn transformer(
    net: &mut Net,
    cfg: &ModelConfig,
    map: &str,
    ch: usize,
) -> Result<(String, String), ModelError> {
    let (s, d, heads) = (cfg.map_side as i64, cfg.embed as usize, cfg.heads as i64);
    let t = s * s;
    let dh = d as i64 / heads;
    let (pos, npos) = cfg.map_position.index(cfg.map_side);
    let cells = net.g.op(
        "Transpose",
        &[map],
        "map.cells4",
        &[("perm", Attr::Ints(vec![0, 2, 3, 1]))],
    );
    let shape_btc = net.shape("map.shape_btc", &[0, t, ch as i64]);
    let cells = net.g.op("Reshape", &[&cells, &shape_btc], "map.cells", &[]);
    let class_emb = net.param(
        "map.class_embedding",
        &[ch, d],
        Init::Normal(TRANSFORMER_INIT_STD),
    )?;
    let bag = net.g.op("MatMul", &[&cells, &class_emb], "map.bag", &[]);
    let pos_table = net.param(
        "map.position_embedding",
        &[npos as usize, d],
        Init::Normal(TRANSFORMER_INIT_STD),
    )?;
    let pos_idx: Vec<i64> = pos.iter().map(|&p| p as i64).collect();
    let pos_idx = net.g.init_i64("map.position_index", &[t], &pos_idx);
    let pos_emb = net.g.op(
        "Gather",
        &[&pos_table, &pos_idx],
        "map.pos",
        &[("axis", Attr::Int(0))],
    );
    let sum = net.g.op("Add", &[&bag, &pos_emb], "map.x0", &[]);
    let mut x = net.layer_norm(&sum, "map.embed_ln", d)?;
    let split = net.shape("map.shape_bthd", &[0, t, heads, dh]);
    let merge = net.shape("map.shape_btd", &[0, t, d as i64]);
    let scale = net
        .g
        .init_f32("map.attn_scale", &[], &[1.0 / (dh as f32).sqrt()]);
    let half = net.g.init_f32("map.half", &[], &[0.5]);
    let one = net.g.init_f32("map.one", &[], &[1.0]);
    let inv_sqrt2 = net
        .g
        .init_f32("map.inv_sqrt2", &[], &[std::f32::consts::FRAC_1_SQRT_2]);
    let mut probs = String::new();
    for l in 0..cfg.layers {
        let p = format!("map.layer{l}");
        let q = net.linear_normal(&x, &format!("{p}.q"), d, d)?;
        let k = net.linear_normal(&x, &format!("{p}.k"), d, d)?;
        let v = net.linear_normal(&x, &format!("{p}.v"), d, d)?;
        let heads_of = |net: &mut Net, y: &str, perm: Vec<i64>, name: String| {
            let r = net
                .g
                .op("Reshape", &[y, &split], &format!("{name}.split"), &[]);
            net.g
                .op("Transpose", &[&r], &name, &[("perm", Attr::Ints(perm))])
        };
        let q = heads_of(net, &q, vec![0, 2, 1, 3], format!("{p}.qh"));
        let k = heads_of(net, &k, vec![0, 2, 3, 1], format!("{p}.kt"));
        let v = heads_of(net, &v, vec![0, 2, 1, 3], format!("{p}.vh"));
        let scores = net.g.op("MatMul", &[&q, &k], &format!("{p}.scores"), &[]);
        let scores = net
            .g
            .op("Mul", &[&scores, &scale], &format!("{p}.scaled"), &[]);
        probs = net.g.op(
            "Softmax",
            &[&scores],
            &format!("{p}.probs"),
            &[("axis", Attr::Int(-1))],
        );
        let ctx = net.g.op("MatMul", &[&probs, &v], &format!("{p}.ctx"), &[]);
        let ctx = net.g.op(
            "Transpose",
            &[&ctx],
            &format!("{p}.ctx_t"),
            &[("perm", Attr::Ints(vec![0, 2, 1, 3]))],
        );
        let ctx = net
            .g
            .op("Reshape", &[&ctx, &merge], &format!("{p}.ctx_m"), &[]);
        let o = net.linear_normal(&ctx, &format!("{p}.o"), d, d)?;
        let res = net.g.op("Add", &[&x, &o], &format!("{p}.res1"), &[]);
        let h1 = net.layer_norm(&res, &format!("{p}.ln1"), d)?;
        // Feed-forward as 1×1 convolutions: the same linear map on every cell.
        let f = cfg.feed_forward as usize;
        let a = net.linear_normal(&h1, &format!("{p}.ff1"), d, f)?;
        // GELU(a) = 0.5·a·(1 + erf(a/√2)).
        let z = net
            .g
            .op("Mul", &[&a, &inv_sqrt2], &format!("{p}.gelu.z"), &[]);
        let z = net.g.op("Erf", &[&z], &format!("{p}.gelu.erf"), &[]);
        let z = net.g.op("Add", &[&z, &one], &format!("{p}.gelu.1p"), &[]);
        let z = net.g.op("Mul", &[&a, &z], &format!("{p}.gelu.az"), &[]);
        let z = net.g.op("Mul", &[&z, &half], &format!("{p}.gelu"), &[]);
        let f2 = net.linear_normal(&z, &format!("{p}.ff2"), f, d)?;
        let res = net.g.op("Add", &[&h1, &f2], &format!("{p}.res2"), &[]);
        x = net.layer_norm(&res, &format!("{p}.ln2"), d)?;
    }
    let pooled = net.g.op(
        "ReduceMean",
        &[&x],
        "map.pooled",
        &[("axes", Attr::Ints(vec![1])), ("keepdims", Attr::Int(0))],
    );
    let y = net.linear(&pooled, "map.proj", d, cfg.hidden as usize)?;
    Ok((y, probs))
}

/// The network's parameters for `cfg` (names, shapes, initialisation).
pub fn param_specs(cfg: &ModelConfig) -> Result<Vec<ParamSpec>, ModelError> {
    Ok(export(cfg, &mut SeededInit::new(0))?.params)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Preset, Variant};

    #[test]
    fn export_is_deterministic_and_seeds_differ() {
        let cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
        let a = export(&cfg, &mut SeededInit::new(3)).unwrap();
        let b = export(&cfg, &mut SeededInit::new(3)).unwrap();
        let c = export(&cfg, &mut SeededInit::new(4)).unwrap();
        assert_eq!(a.bytes, b.bytes);
        assert_ne!(a.bytes, c.bytes);
        assert_eq!(
            a.params, c.params,
            "the graph does not depend on the weights"
        );
    }

    #[test]
    fn the_map_transformer_starts_as_bert_does() {
        let cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
        let mut init = SeededInit::new(0);
        for spec in param_specs(&cfg).unwrap() {
            let v = init.values(&spec).unwrap();
            let n = v.len() as f64;
            let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
            let std = (v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n).sqrt();
            let name = spec.name.as_str();
            let transformer = name.starts_with("map.") && !name.starts_with("map.proj");
            if transformer
                && name.ends_with(".bias")
                && !name.contains("_ln")
                && !name.contains(".ln")
            {
                assert!(v.iter().all(|&x| x == 0.0), "{name}: zero biases");
            } else if transformer && (name.ends_with(".weight") || name.ends_with("_embedding")) {
                // 4096+ values: the sample std is within 5 % of 0.02.
                assert!(mean.abs() < 2e-3, "{name}: mean {mean}");
                assert!((std / 0.02 - 1.0).abs() < 0.05, "{name}: std {std}");
            }
        }
    }

    #[test]
    fn every_scalar_attribute_is_written_zeros_included() {
        use prost::Message;
        let cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
        let model = export(&cfg, &mut SeededInit::new(0)).unwrap();
        let proto = crate::onnx::ModelProto::decode(model.bytes.as_slice()).unwrap();
        let attrs: Vec<_> = proto
            .graph
            .unwrap()
            .node
            .into_iter()
            .flat_map(|n| n.attribute)
            .collect();
        let (mut ints, mut zeros) = (0, 0);
        for a in &attrs {
            match a.r#type {
                t if t == crate::onnx::attr_type::INT => {
                    let i =
                        a.i.unwrap_or_else(|| panic!("INT attribute `{}` without a value", a.name));
                    ints += 1;
                    zeros += (i == 0) as usize;
                }
                t if t == crate::onnx::attr_type::FLOAT => {
                    assert!(
                        a.f.is_some(),
                        "FLOAT attribute `{}` without a value",
                        a.name
                    );
                }
                _ => {}
            }
        }
        assert!(
            ints > 0 && zeros > 0,
            "{ints} INT attributes, {zeros} of them 0"
        );
    }

    #[test]
    fn named_weights_are_checked_by_name_and_shape() {
        let cfg = ModelConfig::preset(Variant::RgbdOcc, Preset::Cpu);
        let specs = param_specs(&cfg).unwrap();
        let mut named = NamedWeights::default();
        for s in &specs {
            named.0.insert(
                s.name.clone(),
                (s.shape.clone(), vec![0.5; s.shape.iter().product()]),
            );
        }
        let ok = export(&cfg, &mut named.clone()).unwrap();
        assert_eq!(ok.params.len(), specs.len());
        // The same weights through a seeded source give a different model.
        assert_ne!(
            ok.bytes,
            export(&cfg, &mut SeededInit::new(0)).unwrap().bytes
        );
        let mut missing = named.clone();
        missing.0.remove("critic.weight");
        assert!(
            matches!(export(&cfg, &mut missing), Err(ModelError::Weight { name, .. }) if name == "critic.weight")
        );
        let mut wrong = named.clone();
        wrong.0.insert("actor.bias".into(), (vec![5], vec![0.0; 5]));
        assert!(export(&cfg, &mut wrong)
            .unwrap_err()
            .to_string()
            .contains("actor.bias"));
        let mut nan = named;
        nan.0.get_mut("goal.bias").unwrap().1[0] = f32::NAN;
        assert!(export(&cfg, &mut nan).is_err());
    }

    #[test]
    fn variants_differ_in_the_map_branch_only() {
        let names = |v| -> Vec<String> {
            param_specs(&ModelConfig::preset(v, Preset::Cpu))
                .unwrap()
                .into_iter()
                .map(|p| p.name)
                .collect()
        };
        assert_eq!(names(Variant::Rgbd), names(Variant::RgbdExp));
        assert!(!names(Variant::Rgbd).iter().any(|n| n.starts_with("map.")));
        assert!(names(Variant::RgbdSem)
            .iter()
            .any(|n| n == "map.conv0.weight"));
        assert!(names(Variant::Mast)
            .iter()
            .any(|n| n == "map.position_embedding"));
        let rows = |side: u32| {
            let mut cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
            cfg.map_side = side;
            param_specs(&cfg)
                .unwrap()
                .into_iter()
                .find(|p| p.name == "map.position_embedding")
                .unwrap()
                .shape
        };
        assert_eq!(rows(16), vec![256, 64], "cells: one row per cell");
        let rings = |side: u32| {
            let mut cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
            cfg.map_side = side;
            cfg.map_position = crate::MapPosition::Rings;
            param_specs(&cfg)
                .unwrap()
                .into_iter()
                .find(|p| p.name == "map.position_embedding")
                .unwrap()
                .shape
        };
        assert_eq!(
            rings(16),
            vec![32, 64],
            "rings: one row per distinct kernel value of a 16×16 map"
        );
        assert_eq!(rings(8), vec![9, 64], "and of the cpu preset's 8×8 map");
        assert_eq!(rows(8), vec![64, 64]);
    }
}
