//! A plain-Rust forward pass of the policy network, independent of ONNX: the
//! same function the graph of [`crate::network`] computes, written op by op
//! (convolution, ReLU, linear maps, LayerNorm, softmax attention, exact GELU,
//! mean pooling, ONNX's GRU with `linear_before_reset = 1`) so the exported
//! model can be checked against it (`tests/parity.rs`) and read as a
//! specification. Values are `f32` like the graph's tensors; sums are
//! accumulated in `f64`. It is written to be obviously right, not fast.

use crate::config::{CnnSpec, MapEncoder, ModelConfig, GOAL_FEATURES, NUM_ACTIONS, PREV_ACTIONS};
use crate::network::{ModelError, NamedWeights, LN_EPS};

/// The network's inputs, flattened row-major, with the shapes of the ONNX
/// model's inputs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Inputs {
    /// B.
    pub batch: usize,
    /// `[B,4,H,W]`: RGB/255 and depth/max_depth.
    pub rgbd: Vec<f32>,
    /// `[B,C,S,S]` multi-hot; `Some` exactly for the map variants.
    pub map: Option<Vec<f32>>,
    /// `[B,3]`: distance, cos, sin.
    pub goal: Vec<f32>,
    /// `[B]`, in `0..5` (4 = none).
    pub prev_action: Vec<i64>,
    /// `[1,B,N_h]`.
    pub h0: Vec<f32>,
    /// `[B,1]`: 0 resets the GRU state.
    pub not_done: Vec<f32>,
}

/// The network's outputs, flattened row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    /// `[B,4]`.
    pub logits: Vec<f32>,
    /// `[B,1]`.
    pub value: Vec<f32>,
    /// `[1,B,N_h]`.
    pub h1: Vec<f32>,
    /// `[B,heads,T,T]`, the last layer's attention (Transformer variants).
    pub attention: Option<Vec<f32>>,
}

/// The encoders' outputs (their last linear layer's, before the ReLU),
/// `[B,N_h]` each, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Branches {
    /// f_CNN's output.
    pub visual: Vec<f32>,
    /// What enters the fusion layer (map variants).
    pub fusion: Option<Fusion>,
}

/// The map branch and the fusion layer's input, `[B,N_h]` each.
#[derive(Debug, Clone, PartialEq)]
pub struct Fusion {
    /// f_MAP's output.
    pub map: Vec<f32>,
    /// ReLU(`fuse.ln_visual`) of [`Branches::visual`]: the input's first half.
    pub visual_normed: Vec<f32>,
    /// ReLU(`fuse.ln_map`) of [`Fusion::map`]: the input's second half.
    pub map_normed: Vec<f32>,
}

/// Runs the network of `cfg` with `weights` (named as [`crate::param_specs`]
/// lists them) on `inputs`.
pub fn forward(
    cfg: &ModelConfig,
    weights: &NamedWeights,
    inputs: &Inputs,
) -> Result<Outputs, ModelError> {
    forward_with_branches(cfg, weights, inputs).map(|(out, _)| out)
}

/// [`forward`], with the encoders' outputs and what entered the fusion.
pub fn forward_with_branches(
    cfg: &ModelConfig,
    weights: &NamedWeights,
    inputs: &Inputs,
) -> Result<(Outputs, Branches), ModelError> {
    cfg.validate().map_err(ModelError::Config)?;
    let w = Weights(weights);
    let b = inputs.batch;
    let h = cfg.hidden as usize;
    let img = cfg.image_size as usize;
    if b == 0 {
        return Err(ModelError::Config("batch must be positive".into()));
    }
    check_len("rgbd", &inputs.rgbd, b * 4 * img * img)?;
    check_len("goal", &inputs.goal, b * GOAL_FEATURES as usize)?;
    check_len("prev_action", &inputs.prev_action, b)?;
    check_len("h0", &inputs.h0, b * h)?;
    check_len("not_done", &inputs.not_done, b)?;
    if let Some(&a) = inputs
        .prev_action
        .iter()
        .find(|&&a| !(0..PREV_ACTIONS as i64).contains(&a))
    {
        return Err(ModelError::Config(format!(
            "input `prev_action`: {a} is outside 0..{PREV_ACTIONS}"
        )));
    }
    let map = match (cfg.map_channels(), &inputs.map) {
        (Some(c), Some(m)) => {
            let s = cfg.map_side as usize;
            check_len("map", m, b * c as usize * s * s)?;
            Some((c as usize, m))
        }
        (None, None) => None,
        (Some(_), None) => {
            return Err(ModelError::Config(format!(
                "input `map` is required by variant {}",
                cfg.variant
            )))
        }
        (None, Some(_)) => {
            return Err(ModelError::Config(format!(
                "input `map` is not an input of variant {}",
                cfg.variant
            )))
        }
    };

    // f_CNN.
    let r_emb = cnn(&w, "visual", &cfg.visual_cnn, &inputs.rgbd, b, 4, img, h)?;

    // f_MAP and fusion.
    let mut attention = None;
    let mut fusion = None;
    let fused = match (cfg.variant.map(), map) {
        (Some((_, enc)), Some((ch, m))) => {
            let m_emb = match enc {
                MapEncoder::Cnn => {
                    cnn(&w, "map", &cfg.map_cnn, m, b, ch, cfg.map_side as usize, h)?
                }
                MapEncoder::Transformer => {
                    let (emb, att) = transformer(&w, cfg, m, b, ch)?;
                    attention = Some(att);
                    emb
                }
            };
            // Each branch through its own LayerNorm, then side by side.
            // LayerNorm, then ReLU, on each branch.
            let r_norm = relu(layer_norm(&w, "fuse.ln_visual", &r_emb, h)?);
            let m_norm = relu(layer_norm(&w, "fuse.ln_map", &m_emb, h)?);
            let cat = concat_rows(&[(&r_norm, h), (&m_norm, h)], b);
            let y = linear(&w, "fuse", &cat, b, 2 * h, h)?;
            fusion = Some(Fusion {
                map: m_emb,
                visual_normed: r_norm,
                map_normed: m_norm,
            });
            relu(y)
        }
        _ => relu(r_emb.clone()),
    };

    // Previous-action and goal embeddings.
    let e = cfg.small_embed as usize;
    let table = w.get("prev_action.embedding", &[PREV_ACTIONS as usize, e])?;
    let act: Vec<f32> = inputs
        .prev_action
        .iter()
        .flat_map(|&a| table[a as usize * e..(a as usize + 1) * e].iter().copied())
        .collect();
    let goal_emb = linear(&w, "goal", &inputs.goal, b, GOAL_FEATURES as usize, e)?;
    let x = concat_rows(&[(&fused, h), (&act, e), (&goal_emb, e)], b);

    // GRU, one step, state reset where not_done = 0.
    let h_in: Vec<f32> = (0..b * h)
        .map(|i| inputs.h0[i] * inputs.not_done[i / h])
        .collect();
    let h1 = gru_step(&w, &x, &h_in, b, h + 2 * e, h)?;

    // Heads.
    let logits = linear(&w, "actor", &h1, b, h, NUM_ACTIONS as usize)?;
    let value = linear(&w, "critic", &h1, b, h, 1)?;
    Ok((
        Outputs {
            logits,
            value,
            h1,
            attention,
        },
        Branches {
            visual: r_emb,
            fusion,
        },
    ))
}

fn check_len<T>(name: &str, v: &[T], want: usize) -> Result<(), ModelError> {
    if v.len() == want {
        Ok(())
    } else {
        Err(ModelError::Config(format!(
            "input `{name}` has {} values, the network needs {want}",
            v.len()
        )))
    }
}

/// Named weights with their shapes checked at each use.
struct Weights<'a>(&'a NamedWeights);

impl Weights<'_> {
    fn get(&self, name: &str, shape: &[usize]) -> Result<&[f32], ModelError> {
        let err = |reason: String| ModelError::Weight {
            name: name.to_string(),
            reason,
        };
        let (s, v) = self.0 .0.get(name).ok_or_else(|| err("missing".into()))?;
        if s != shape {
            return Err(err(format!("shape {s:?}, the network needs {shape:?}")));
        }
        if v.len() != shape.iter().product::<usize>() {
            return Err(err(format!("{} values for shape {shape:?}", v.len())));
        }
        Ok(v)
    }
}

/// Concatenates row-major matrices `[rows, width_i]` along the second axis.
fn concat_rows(parts: &[(&[f32], usize)], rows: usize) -> Vec<f32> {
    let mut out = Vec::new();
    for r in 0..rows {
        for &(p, width) in parts {
            out.extend_from_slice(&p[r * width..(r + 1) * width]);
        }
    }
    out
}

fn relu(mut x: Vec<f32>) -> Vec<f32> {
    x.iter_mut().for_each(|v| *v = v.max(0.0));
    x
}

/// `x·W + b` for `x` `[rows, input]`, `W` `[input, output]`.
fn linear(
    w: &Weights,
    name: &str,
    x: &[f32],
    rows: usize,
    input: usize,
    output: usize,
) -> Result<Vec<f32>, ModelError> {
    let weight = w.get(&format!("{name}.weight"), &[input, output])?;
    let bias = w.get(&format!("{name}.bias"), &[output])?;
    debug_assert_eq!(x.len(), rows * input);
    let mut out = vec![0f32; rows * output];
    let mut acc = vec![0f64; output];
    for r in 0..rows {
        acc.iter_mut().for_each(|a| *a = 0.0);
        for (i, &xi) in x[r * input..(r + 1) * input].iter().enumerate() {
            let xi = xi as f64;
            for (a, &wv) in acc.iter_mut().zip(&weight[i * output..(i + 1) * output]) {
                *a += xi * wv as f64;
            }
        }
        for o in 0..output {
            out[r * output + o] = (acc[o] + bias[o] as f64) as f32;
        }
    }
    Ok(out)
}

/// A convolution without padding: `x` `[B,C_in,n,n]`, weight
/// `[C_out,C_in,k,k]`, stride `s`. Returns `[B,C_out,m,m]` and `m`.
#[allow(clippy::too_many_arguments)]
fn conv2d(
    x: &[f32],
    batch: usize,
    c_in: usize,
    n: usize,
    weight: &[f32],
    bias: &[f32],
    c_out: usize,
    k: usize,
    s: usize,
) -> (Vec<f32>, usize) {
    let m = (n - k) / s + 1;
    let mut out = vec![0f32; batch * c_out * m * m];
    for b in 0..batch {
        for o in 0..c_out {
            for oy in 0..m {
                for ox in 0..m {
                    let mut acc = bias[o] as f64;
                    for c in 0..c_in {
                        let plane = &x[(b * c_in + c) * n * n..(b * c_in + c + 1) * n * n];
                        let kern = &weight[(o * c_in + c) * k * k..(o * c_in + c + 1) * k * k];
                        for ky in 0..k {
                            let row = &plane[(oy * s + ky) * n + ox * s..][..k];
                            for (&xv, &wv) in row.iter().zip(&kern[ky * k..(ky + 1) * k]) {
                                acc += xv as f64 * wv as f64;
                            }
                        }
                    }
                    out[((b * c_out + o) * m + oy) * m + ox] = acc as f32;
                }
            }
        }
    }
    (out, m)
}

/// Three convolutions (+ ReLU), flatten (channel-major, as ONNX `Flatten`),
/// linear → `hidden` (its ReLU is the caller's).
#[allow(clippy::too_many_arguments)]
fn cnn(
    w: &Weights,
    name: &str,
    spec: &CnnSpec,
    x: &[f32],
    batch: usize,
    in_ch: usize,
    side: usize,
    hidden: usize,
) -> Result<Vec<f32>, ModelError> {
    let (mut x, mut c, mut n) = (x.to_vec(), in_ch, side);
    for (l, &(out, k, s)) in spec.layers.iter().enumerate() {
        let (out, k, s) = (out as usize, k as usize, s as usize);
        let weight = w.get(&format!("{name}.conv{l}.weight"), &[out, c, k, k])?;
        let bias = w.get(&format!("{name}.conv{l}.bias"), &[out])?;
        let (y, m) = conv2d(&x, batch, c, n, weight, bias, out, k, s);
        x = relu(y);
        c = out;
        n = m;
    }
    let y = linear(w, &format!("{name}.fc"), &x, batch, c * n * n, hidden)?;
    Ok(y)
}

/// LayerNorm over the last axis (`width`) with scale and bias, eps
/// [`LN_EPS`], biased variance (as ONNX `LayerNormalization`).
fn layer_norm(w: &Weights, name: &str, x: &[f32], width: usize) -> Result<Vec<f32>, ModelError> {
    let scale = w.get(&format!("{name}.scale"), &[width])?;
    let bias = w.get(&format!("{name}.bias"), &[width])?;
    let mut out = Vec::with_capacity(x.len());
    for row in x.chunks(width) {
        let mean = row.iter().map(|&v| v as f64).sum::<f64>() / width as f64;
        let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / width as f64;
        let inv = 1.0 / (var + LN_EPS as f64).sqrt();
        for (i, &v) in row.iter().enumerate() {
            out.push(((v as f64 - mean) * inv * scale[i] as f64 + bias[i] as f64) as f32);
        }
    }
    Ok(out)
}

/// Softmax of one row, in place (max subtracted first).
fn softmax(row: &mut [f32]) {
    let max = row.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v)) as f64;
    let exps: Vec<f64> = row.iter().map(|&v| (v as f64 - max).exp()).collect();
    let sum: f64 = exps.iter().sum();
    for (r, e) in row.iter_mut().zip(exps) {
        *r = (e / sum) as f32;
    }
}

/// The error function, to double precision: the Maclaurin series in its
/// form with positive terms, `erf x = 2/√π · e^{−x²} · Σ 2ⁿ x^{2n+1} /
/// (1·3·…·(2n+1))`, which has no cancellation, for `|x| < 6`; beyond, erf is
/// ±1 to double precision (erfc 6 ≈ 2·10⁻¹⁷).
pub fn erf(x: f64) -> f64 {
    if x.is_nan() {
        return x;
    }
    let a = x.abs();
    if a >= 6.0 {
        return x.signum();
    }
    let a2 = a * a;
    let (mut term, mut sum) = (a, a);
    let mut n = 0.0;
    loop {
        n += 1.0;
        term *= 2.0 * a2 / (2.0 * n + 1.0);
        sum += term;
        if term <= sum * 1e-17 {
            break;
        }
    }
    let v = (2.0 / std::f64::consts::PI.sqrt() * (-a2).exp() * sum).min(1.0);
    v.copysign(x)
}

/// Exact GELU, `0.5·a·(1 + erf(a/√2))`.
pub fn gelu(a: f32) -> f32 {
    let a = a as f64;
    (0.5 * a * (1.0 + erf(a * std::f64::consts::FRAC_1_SQRT_2))) as f32
}

/// The map Transformer on `map` `[B,C,S,S]`: returns the embedding
/// `[B,N_h]` and the last layer's attention `[B,heads,T,T]`.
fn transformer(
    w: &Weights,
    cfg: &ModelConfig,
    map: &[f32],
    batch: usize,
    ch: usize,
) -> Result<(Vec<f32>, Vec<f32>), ModelError> {
    let s = cfg.map_side as usize;
    let t = s * s;
    let (d, heads, f) = (
        cfg.embed as usize,
        cfg.heads as usize,
        cfg.feed_forward as usize,
    );
    let dh = d / heads;
    let (pos, npos) = cfg.map_position.index(cfg.map_side);
    let class_emb = w.get("map.class_embedding", &[ch, d])?;
    let pos_table = w.get("map.position_embedding", &[npos as usize, d])?;

    // Tokens: cells in row-major order; each is the LayerNorm of Σ_classes
    // present × class embedding + the positional embedding of its index P.
    let mut x = vec![0f32; batch * t * d];
    for b in 0..batch {
        for cell in 0..t {
            let mut acc = vec![0f64; d];
            for c in 0..ch {
                let m = map[(b * ch + c) * t + cell] as f64;
                for (a, &e) in acc.iter_mut().zip(&class_emb[c * d..(c + 1) * d]) {
                    *a += m * e as f64;
                }
            }
            let p = pos[cell] as usize;
            // The graph rounds the bag to f32 before adding the position.
            for j in 0..d {
                x[(b * t + cell) * d + j] = (acc[j] as f32) + pos_table[p * d + j];
            }
        }
    }

    let mut x = layer_norm(w, "map.embed_ln", &x, d)?;

    let scale = 1.0 / (dh as f32).sqrt();
    let mut probs = vec![0f32; batch * heads * t * t];
    let rows = batch * t;
    for l in 0..cfg.layers {
        let p = format!("map.layer{l}");
        let q = linear(w, &format!("{p}.q"), &x, rows, d, d)?;
        let k = linear(w, &format!("{p}.k"), &x, rows, d, d)?;
        let v = linear(w, &format!("{p}.v"), &x, rows, d, d)?;
        // Head hd of token i is columns hd·dh..(hd+1)·dh of row i (the
        // graph's reshape to [B,T,heads,dh] and transposes).
        let mut ctx = vec![0f32; rows * d];
        for b in 0..batch {
            for hd in 0..heads {
                let head = |m: &[f32], i: usize| -> Vec<f32> {
                    m[(b * t + i) * d + hd * dh..][..dh].to_vec()
                };
                let ks: Vec<Vec<f32>> = (0..t).map(|j| head(&k, j)).collect();
                let vs: Vec<Vec<f32>> = (0..t).map(|j| head(&v, j)).collect();
                for i in 0..t {
                    let qi = head(&q, i);
                    let row = &mut probs[((b * heads + hd) * t + i) * t..][..t];
                    for (j, kj) in ks.iter().enumerate() {
                        let dot: f64 = qi.iter().zip(kj).map(|(&a, &c)| a as f64 * c as f64).sum();
                        row[j] = (dot as f32) * scale;
                    }
                    softmax(row);
                    let mut acc = vec![0f64; dh];
                    for (&pj, vj) in row.iter().zip(&vs) {
                        for (a, &vv) in acc.iter_mut().zip(vj) {
                            *a += pj as f64 * vv as f64;
                        }
                    }
                    for (c, a) in acc.into_iter().enumerate() {
                        ctx[(b * t + i) * d + hd * dh + c] = a as f32;
                    }
                }
            }
        }
        let o = linear(w, &format!("{p}.o"), &ctx, rows, d, d)?;
        let res: Vec<f32> = x.iter().zip(&o).map(|(a, c)| a + c).collect();
        let h1 = layer_norm(w, &format!("{p}.ln1"), &res, d)?;
        // Feed-forward on every cell (the 1×1 convolutions) with GELU.
        let a = linear(w, &format!("{p}.ff1"), &h1, rows, d, f)?;
        let g: Vec<f32> = a.into_iter().map(gelu).collect();
        let f2 = linear(w, &format!("{p}.ff2"), &g, rows, f, d)?;
        let res: Vec<f32> = h1.iter().zip(&f2).map(|(a, c)| a + c).collect();
        x = layer_norm(w, &format!("{p}.ln2"), &res, d)?;
    }

    // Mean over the tokens (both spatial axes), projection, ReLU.
    let mut pooled = vec![0f32; batch * d];
    for b in 0..batch {
        for j in 0..d {
            let sum: f64 = (0..t).map(|i| x[(b * t + i) * d + j] as f64).sum();
            pooled[b * d + j] = (sum / t as f64) as f32;
        }
    }
    let y = linear(w, "map.proj", &pooled, batch, d, cfg.hidden as usize)?;
    Ok((y, probs))
}

fn sigmoid(v: f64) -> f64 {
    1.0 / (1.0 + (-v).exp())
}

/// One step of ONNX's GRU (gates z, r, h; `linear_before_reset = 1`):
/// `x` `[B,input]`, `h` `[B,H]` → `H_t` `[B,H]`.
fn gru_step(
    w: &Weights,
    x: &[f32],
    h: &[f32],
    batch: usize,
    input: usize,
    hidden: usize,
) -> Result<Vec<f32>, ModelError> {
    let wt = w.get("gru.w", &[1, 3 * hidden, input])?;
    let rt = w.get("gru.r", &[1, 3 * hidden, hidden])?;
    let bias = w.get("gru.b", &[1, 6 * hidden])?;
    let dot = |m: &[f32], row: usize, v: &[f32]| -> f64 {
        let width = v.len();
        m[row * width..(row + 1) * width]
            .iter()
            .zip(v)
            .map(|(&a, &c)| a as f64 * c as f64)
            .sum()
    };
    let mut out = vec![0f32; batch * hidden];
    for b in 0..batch {
        let xb = &x[b * input..(b + 1) * input];
        let hb = &h[b * hidden..(b + 1) * hidden];
        for j in 0..hidden {
            // Rows of W and R, and entries of B, per gate: z, r, h.
            let (zr, rr, hr) = (j, hidden + j, 2 * hidden + j);
            let wb = |row: usize| bias[row] as f64;
            let rb = |row: usize| bias[3 * hidden + row] as f64;
            let z = sigmoid(dot(wt, zr, xb) + wb(zr) + dot(rt, zr, hb) + rb(zr));
            let r = sigmoid(dot(wt, rr, xb) + wb(rr) + dot(rt, rr, hb) + rb(rr));
            let cand = (dot(wt, hr, xb) + wb(hr) + r * (dot(rt, hr, hb) + rb(hr))).tanh();
            out[b * hidden + j] = ((1.0 - z) * cand + z * hb[j] as f64) as f32;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Preset, Variant};
    use rand::{RngExt, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn weights(cfg: &ModelConfig, seed: u64) -> NamedWeights {
        NamedWeights::seeded(cfg, seed).unwrap()
    }

    fn inputs(cfg: &ModelConfig, batch: usize, seed: u64) -> Inputs {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let img = cfg.image_size as usize;
        let h = cfg.hidden as usize;
        let mut uniform = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..n).map(|_| rng.random_range(lo..hi)).collect()
        };
        let rgbd = uniform(batch * 4 * img * img, 0.0, 1.0);
        let map = cfg.map_channels().map(|c| {
            let s = cfg.map_side as usize;
            uniform(batch * c as usize * s * s, 0.0, 1.0)
                .into_iter()
                .map(|u| if u < 0.2 { 1.0 } else { 0.0 })
                .collect()
        });
        let goal = uniform(batch * 3, -1.0, 1.0);
        let h0 = uniform(batch * h, -1.0, 1.0);
        Inputs {
            batch,
            rgbd,
            map,
            goal,
            prev_action: (0..batch as i64).map(|i| i % 5).collect(),
            h0,
            not_done: vec![1.0; batch],
        }
    }

    #[test]
    fn erf_matches_known_values_to_double_precision() {
        // math.erf (CPython, correctly rounded libm) at these points.
        let known = [
            (0.5, 0.5204998778130465),
            (1.0, 0.8427007929497149),
            (2.0, 0.9953222650189527),
            (3.0, 0.9999779095030014),
            (-1.5, -0.9661051464753108),
            (4.5, 0.9999999998033839),
            (0.1, 0.1124629160182849),
            (1e-3, 0.0011283787909692365),
        ];
        for (x, want) in known {
            assert!((erf(x) - want).abs() < 1e-15, "erf({x}) = {}", erf(x));
        }
        assert_eq!(erf(0.0), 0.0);
        assert_eq!(erf(7.0), 1.0);
        assert_eq!(erf(-30.0), -1.0);
        // GELU: 0 at 0, the identity far right, 0 far left.
        assert_eq!(gelu(0.0), 0.0);
        assert_eq!(gelu(20.0), 20.0);
        assert_eq!(gelu(-20.0), 0.0);
        // Exact GELU (from math.erf); the tanh approximation is off by up
        // to 4e-4 at these points, far more than the tolerance here.
        for (a, want) in [
            (1.0, 0.841_344_746_068_543),
            (-3.0, -0.004_049_694_094_890_31),
            (-1.0, -0.158_655_253_931_457_07),
            (0.5, 0.345_731_230_637_006_56),
            (2.5, 2.484_475_836_685_559_7),
        ] {
            let got = gelu(a as f32) as f64;
            assert!(
                (got - want).abs() < 2e-7 * want.abs().max(1.0),
                "gelu({a}) = {got}"
            );
        }
    }

    #[test]
    fn gru_reset_ignores_h0_and_attention_rows_sum_to_one() {
        let mut cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
        // A smaller map keeps the test quick; the graph is the same.
        cfg.map_side = 8;
        let w = weights(&cfg, 11);
        let mut a = inputs(&cfg, 3, 1);
        a.not_done = vec![0.0, 1.0, 0.0];
        let mut b = a.clone();
        b.h0.iter_mut().for_each(|v| *v = -*v * 0.5 + 0.25);
        let (oa, ob) = (
            forward(&cfg, &w, &a).unwrap(),
            forward(&cfg, &w, &b).unwrap(),
        );
        let h = cfg.hidden as usize;
        for row in [0, 2] {
            assert_eq!(
                oa.h1[row * h..(row + 1) * h],
                ob.h1[row * h..(row + 1) * h],
                "not_done = 0 resets row {row}"
            );
            assert_eq!(
                oa.logits[row * 4..(row + 1) * 4],
                ob.logits[row * 4..(row + 1) * 4]
            );
        }
        let diff = (h..2 * h)
            .map(|i| (oa.h1[i] - ob.h1[i]).abs())
            .fold(0f32, f32::max);
        assert!(diff > 1e-3, "with not_done = 1 h0 matters ({diff})");
        // The new state is a convex mix of tanh and the old state: |h1| < 1.
        assert!(oa.h1.iter().all(|v| v.abs() < 1.0));
        let att = oa.attention.expect("Transformer variant");
        let t = (cfg.map_side * cfg.map_side) as usize;
        assert_eq!(att.len(), 3 * cfg.heads as usize * t * t);
        for row in att.chunks(t) {
            let sum: f64 = row.iter().map(|&p| p as f64).sum();
            assert!((sum - 1.0).abs() < 1e-5, "row sums to {sum}");
            assert!(row.iter().all(|&p| p >= 0.0));
        }
    }

    #[test]
    fn batch_rows_are_independent() {
        let cfg = ModelConfig::preset(Variant::RgbdSem, Preset::Cpu);
        let w = weights(&cfg, 5);
        let all = inputs(&cfg, 2, 9);
        let out = forward(&cfg, &w, &all).unwrap();
        let img = 4 * (cfg.image_size * cfg.image_size) as usize;
        let m = 42 * (cfg.map_side * cfg.map_side) as usize;
        let h = cfg.hidden as usize;
        let one = Inputs {
            batch: 1,
            rgbd: all.rgbd[img..].to_vec(),
            map: all.map.as_ref().map(|m0| m0[m..].to_vec()),
            goal: all.goal[3..].to_vec(),
            prev_action: all.prev_action[1..].to_vec(),
            h0: all.h0[h..].to_vec(),
            not_done: all.not_done[1..].to_vec(),
        };
        let single = forward(&cfg, &w, &one).unwrap();
        assert_eq!(single.logits, out.logits[4..]);
        assert_eq!(single.value, out.value[1..]);
        assert_eq!(single.h1, out.h1[h..]);
        assert!(single.attention.is_none());
    }

    #[test]
    fn wrong_inputs_are_errors_naming_the_input() {
        let cfg = ModelConfig::preset(Variant::RgbdOcc, Preset::Cpu);
        let w = weights(&cfg, 1);
        let good = inputs(&cfg, 2, 2);
        forward(&cfg, &w, &good).unwrap();
        let message = |i: &Inputs| match forward(&cfg, &w, i) {
            Err(ModelError::Config(m)) => m,
            other => panic!("expected a config error, got {other:?}"),
        };
        let mut bad = good.clone();
        bad.goal.pop();
        assert!(message(&bad).contains("`goal`"), "{}", message(&bad));
        let mut bad = good.clone();
        bad.rgbd.push(0.0);
        assert!(message(&bad).contains("`rgbd`"));
        let mut bad = good.clone();
        bad.h0.truncate(5);
        assert!(message(&bad).contains("`h0`"));
        let mut bad = good.clone();
        bad.not_done = vec![1.0];
        assert!(message(&bad).contains("`not_done`"));
        let mut bad = good.clone();
        bad.prev_action = vec![0, 5];
        assert!(message(&bad).contains("`prev_action`"));
        let mut bad = good.clone();
        bad.map.as_mut().unwrap().pop();
        assert!(message(&bad).contains("`map`"));
        let mut bad = good.clone();
        bad.map = None;
        assert!(message(&bad).contains("`map`"));
        let rgbd_cfg = ModelConfig::preset(Variant::Rgbd, Preset::Cpu);
        assert!(matches!(
            forward(&rgbd_cfg, &weights(&rgbd_cfg, 1), &good),
            Err(ModelError::Config(m)) if m.contains("`map`")
        ));
        // A missing weight names the weight.
        let mut missing = w.clone();
        missing.0.remove("gru.r");
        assert!(matches!(
            forward(&cfg, &missing, &good),
            Err(ModelError::Weight { name, .. }) if name == "gru.r"
        ));
    }
}
