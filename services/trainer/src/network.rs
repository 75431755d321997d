//! The policy network in libtorch, with autograd: the function
//! `mast_model::network` writes as an ONNX graph and
//! `mast_model::reference` computes op by op, parameter for parameter (same
//! names, same shapes, same layouts), so trained weights export to the ONNX
//! model the policy serves without any conversion.
//!
//! The encoders (f_CNN, f_MAP, the goal and previous-action embeddings) run
//! on a whole rollout at once; the GRU is unrolled step by step with the
//! episode masks, which is what recurrent PPO needs: one call evaluates an
//! env's sequence from the recurrent state it started with.

use mast_model::config::{CnnSpec, MapEncoder, GOAL_FEATURES};
use mast_model::network::LN_EPS;
use mast_model::{
    export, param_specs, Exported, ModelConfig, ModelError, NamedWeights, ParamSource,
};
use std::collections::BTreeMap;
use tch::{Device, Kind, Tensor};

/// A batch of network inputs as tensors, `N` samples (for a rollout, `N = T·B`
/// in time-major order: sample `t·B + b` is env `b` at step `t`).
pub struct NetInputs {
    /// `[N,4,H,W]` f32.
    pub rgbd: Tensor,
    /// `[N,C,S,S]` f32, for the map variants.
    pub map: Option<Tensor>,
    /// `[N,3]` f32.
    pub goal: Tensor,
    /// `[N]` i64 in `0..5`.
    pub prev_action: Tensor,
}

/// What the network computes for a sequence.
pub struct NetOutputs {
    /// `[N,4]`.
    pub logits: Tensor,
    /// `[N]`.
    pub value: Tensor,
    /// `[B,N_h]`: the state after the last step.
    pub h_last: Tensor,
    /// `[N,heads,T,T]`: the last layer's map attention (Transformer variants,
    /// from [`PolicyNet::forward_sequence_with_attention`] only).
    pub attention: Option<Tensor>,
}

/// The network's parameters (leaf tensors that require gradients) and its
/// shape.
pub struct PolicyNet {
    cfg: ModelConfig,
    /// Parameters by name.
    params: BTreeMap<String, Tensor>,
    /// Names in graph order (the order of `param_specs`).
    order: Vec<String>,
    /// `[S·S]` i64: each map cell's positional index P.
    position: Tensor,
    device: Device,
}

impl PolicyNet {
    /// A network of `cfg` with parameters from `source` (seeded
    /// initialisation, or trained weights by name).
    pub fn new(
        cfg: &ModelConfig,
        source: &mut dyn ParamSource,
        device: Device,
    ) -> Result<PolicyNet, ModelError> {
        cfg.validate().map_err(ModelError::Config)?;
        let mut params = BTreeMap::new();
        let mut order = Vec::new();
        for spec in param_specs(cfg)? {
            let values = source.values(&spec)?;
            let dims: Vec<i64> = spec.shape.iter().map(|&d| d as i64).collect();
            let t = Tensor::from_slice(&values)
                .reshape(&dims)
                .to_device(device)
                .set_requires_grad(true);
            order.push(spec.name.clone());
            params.insert(spec.name, t);
        }
        let (pos, _) = cfg.map_position.index(cfg.map_side);
        let pos: Vec<i64> = pos.iter().map(|&p| p as i64).collect();
        Ok(PolicyNet {
            cfg: cfg.clone(),
            params,
            order,
            position: Tensor::from_slice(&pos).to_device(device),
            device,
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    pub fn device(&self) -> Device {
        self.device
    }

    /// The parameters in graph order, with their names.
    pub fn named_parameters(&self) -> Vec<(&str, &Tensor)> {
        self.order
            .iter()
            .map(|n| (n.as_str(), &self.params[n]))
            .collect()
    }

    /// Number of trainable values.
    pub fn parameter_count(&self) -> usize {
        self.params.values().map(|t| t.numel()).sum()
    }

    /// The current values by name (for export and checkpoints).
    pub fn named_weights(&self) -> NamedWeights {
        let mut out = NamedWeights::default();
        for (name, t) in &self.params {
            let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
            let flat = t.detach().to_device(Device::Cpu).reshape([-1]);
            let values = Vec::<f32>::try_from(&flat).expect("f32 parameter");
            out.0.insert(name.clone(), (shape, values));
        }
        out
    }

    /// Overwrites every parameter with `weights` (names and shapes must match).
    pub fn load_weights(&mut self, weights: &NamedWeights) -> Result<(), ModelError> {
        let mut source = weights.clone();
        let specs = param_specs(&self.cfg)?;
        tch::no_grad(|| -> Result<(), ModelError> {
            for spec in &specs {
                let values = source.values(spec)?;
                let dims: Vec<i64> = spec.shape.iter().map(|&d| d as i64).collect();
                let src = Tensor::from_slice(&values).reshape(&dims);
                self.params
                    .get_mut(&spec.name)
                    .expect("same specs")
                    .copy_(&src);
            }
            Ok(())
        })
    }

    /// The ONNX model with the current weights.
    pub fn export_onnx(&self) -> Result<Exported, ModelError> {
        export(&self.cfg, &mut self.named_weights())
    }

    fn p(&self, name: &str) -> &Tensor {
        self.params
            .get(name)
            .unwrap_or_else(|| panic!("parameter `{name}` (param_specs lists it)"))
    }

    fn linear(&self, x: &Tensor, name: &str) -> Tensor {
        let w = self.p(&format!("{name}.weight"));
        let b = self.p(&format!("{name}.bias"));
        affine(x, w, b)
    }

    fn cnn(&self, x: &Tensor, name: &str, spec: &CnnSpec) -> Tensor {
        let mut x = x.shallow_clone();
        for (l, &(_, _, s)) in spec.layers.iter().enumerate() {
            let s = s as i64;
            x = x
                .conv2d(
                    self.p(&format!("{name}.conv{l}.weight")),
                    Some(self.p(&format!("{name}.conv{l}.bias"))),
                    [s, s],
                    [0, 0],
                    [1, 1],
                    1,
                )
                .relu();
        }
        // The projection's ReLU is the caller's (after the fusion's
        // LayerNorm for a map variant).
        self.linear(&x.flatten(1, -1), &format!("{name}.fc"))
    }

    fn layer_norm(&self, x: &Tensor, name: &str) -> Tensor {
        let d = x.size()[x.dim() - 1];
        x.layer_norm(
            [d],
            Some(self.p(&format!("{name}.scale"))),
            Some(self.p(&format!("{name}.bias"))),
            LN_EPS as f64,
            false,
        )
    }

    /// The map Transformer: `[N,C,S,S]` → (`[N,N_h]`, the last layer's
    /// attention if `want_attention`). Without it the attention runs as one
    /// fused kernel (`scaled_dot_product_attention`), which never builds the
    /// `[N,heads,T,T]` probabilities: the same function, in less time
    /// (docs/trainer.md, "End to end", has the measurement).
    fn transformer(&self, map: &Tensor, want_attention: bool) -> (Tensor, Option<Tensor>) {
        let cfg = &self.cfg;
        let n = map.size()[0];
        let c = map.size()[1];
        let t = (cfg.map_side * cfg.map_side) as i64;
        let (d, heads) = (cfg.embed as i64, cfg.heads as i64);
        let dh = d / heads;
        // Tokens: cells row-major; the LayerNorm of the bag of classes times
        // the class embedding plus the positional embedding of the cell's
        // index P.
        let cells = map.reshape([n, c, t]).transpose(1, 2);
        let pos = self
            .p("map.position_embedding")
            .index_select(0, &self.position);
        let mut x = self.layer_norm(
            &(cells.matmul(self.p("map.class_embedding")) + pos),
            "map.embed_ln",
        );
        let scale = 1.0 / (dh as f64).sqrt();
        let mut probs = None;
        for l in 0..cfg.layers {
            let p = format!("map.layer{l}");
            // Q, K and V in one product: `[N·T,D] × [D,3D]`, then split
            // into `[N,heads,T,dh]` views.
            let qkv_w = Tensor::cat(
                &["q", "k", "v"].map(|m| self.p(&format!("{p}.{m}.weight"))),
                1,
            );
            let qkv_b = Tensor::cat(
                &["q", "k", "v"].map(|m| self.p(&format!("{p}.{m}.bias"))),
                0,
            );
            let qkv = affine(&x, &qkv_w, &qkv_b)
                .reshape([n, t, 3, heads, dh])
                .permute([2, 0, 3, 1, 4]);
            let (q, k, v) = (qkv.get(0), qkv.get(1), qkv.get(2));
            let last = l + 1 == cfg.layers;
            let ctx = if want_attention && last {
                let att = (q.matmul(&k.transpose(-2, -1)) * scale).softmax(-1, Kind::Float);
                let ctx = att.matmul(&v);
                probs = Some(att);
                ctx
            } else {
                Tensor::scaled_dot_product_attention(
                    &q,
                    &k,
                    &v,
                    None::<Tensor>,
                    0.0,
                    false,
                    scale,
                    false,
                )
            };
            let ctx = ctx.permute([0, 2, 1, 3]).reshape([n, t, d]);
            let o = self.linear(&ctx, &format!("{p}.o"));
            let h1 = self.layer_norm(&(&x + o), &format!("{p}.ln1"));
            let ff = self.linear(
                &self.linear(&h1, &format!("{p}.ff1")).gelu("none"),
                &format!("{p}.ff2"),
            );
            x = self.layer_norm(&(h1 + ff), &format!("{p}.ln2"));
        }
        let pooled = x.mean_dim([1i64].as_slice(), false, Kind::Float);
        (self.linear(&pooled, "map.proj"), probs)
    }

    /// One GRU step (ONNX's gates z, r, h; `linear_before_reset = 1`) from
    /// the input's gate pre-activations `gx = x Wᵀ + b_x` (computed for
    /// every step at once by the caller: one large product instead of one
    /// per step). `r_t` is the recurrent weight transposed, `b_h` its bias.
    /// Written in the fewest kernels libtorch has for it (the bias fused
    /// into the product, one sigmoid for both gates, `addcmul`, `lerp`):
    /// the recurrence runs step by step, so on a CPU its cost is the number
    /// of operations, forward and backward, more than their arithmetic.
    fn gru_step(&self, gx: &Tensor, h: &Tensor, r_t: &Tensor, b_h: &Tensor) -> Tensor {
        let hid = h.size()[1];
        let gh = b_h.addmm(h, r_t);
        let gates = (gx.narrow(1, 0, 2 * hid) + gh.narrow(1, 0, 2 * hid)).sigmoid();
        let (z, rg) = (gates.narrow(1, 0, hid), gates.narrow(1, hid, hid));
        let cand = gx
            .narrow(1, 2 * hid, hid)
            .addcmul(&rg, &gh.narrow(1, 2 * hid, hid))
            .tanh();
        // (1 − z)·cand + z·h
        cand.lerp_tensor(h, &z)
    }

    /// Runs `steps` time steps of `batch` envs: `inputs` hold `N = steps ·
    /// batch` samples time-major, `h0` `[batch,N_h]` is the state before the
    /// first step and `not_done` `[N]` is 0 where a step starts an episode
    /// (the state is reset there, as the ONNX model does).
    pub fn forward_sequence(
        &self,
        inputs: &NetInputs,
        h0: &Tensor,
        not_done: &Tensor,
        steps: i64,
        batch: i64,
    ) -> NetOutputs {
        self.forward(inputs, h0, not_done, steps, batch, false)
    }

    /// [`PolicyNet::forward_sequence`], with the last map-attention layer's
    /// probabilities in [`NetOutputs::attention`] (Transformer variants).
    pub fn forward_sequence_with_attention(
        &self,
        inputs: &NetInputs,
        h0: &Tensor,
        not_done: &Tensor,
        steps: i64,
        batch: i64,
    ) -> NetOutputs {
        self.forward(inputs, h0, not_done, steps, batch, true)
    }

    fn forward(
        &self,
        inputs: &NetInputs,
        h0: &Tensor,
        not_done: &Tensor,
        steps: i64,
        batch: i64,
        want_attention: bool,
    ) -> NetOutputs {
        let n = steps * batch;
        assert_eq!(inputs.rgbd.size()[0], n, "rgbd holds steps × batch samples");
        let r_emb = self.cnn(&inputs.rgbd, "visual", &self.cfg.visual_cnn);
        let mut attention = None;
        let fused = match (self.cfg.variant.map(), &inputs.map) {
            (Some((_, enc)), Some(map)) => {
                let m_emb = match enc {
                    MapEncoder::Cnn => self.cnn(map, "map", &self.cfg.map_cnn),
                    MapEncoder::Transformer => {
                        let (emb, att) = self.transformer(map, want_attention);
                        attention = att;
                        emb
                    }
                };
                let r = self.layer_norm(&r_emb, "fuse.ln_visual").relu();
                let m = self.layer_norm(&m_emb, "fuse.ln_map").relu();
                self.linear(&Tensor::cat(&[r, m], 1), "fuse").relu()
            }
            (None, None) => r_emb.relu(),
            _ => panic!("the map input must be present exactly for the map variants"),
        };
        let act = self
            .p("prev_action.embedding")
            .index_select(0, &inputs.prev_action);
        let goal = self.linear(&inputs.goal, "goal");
        let x = Tensor::cat(&[fused, act, goal], 1);
        let hid = self.cfg.hidden as i64;
        let b = self.p("gru.b").squeeze_dim(0);
        let gx = (x.matmul(&self.p("gru.w").squeeze_dim(0).tr()) + b.narrow(0, 0, 3 * hid))
            .reshape([steps, batch, 3 * hid]);
        let r_t = self.p("gru.r").squeeze_dim(0).tr();
        let b_h = b.narrow(0, 3 * hid, 3 * hid);
        let masks = not_done.reshape([steps, batch, 1]);
        let mut h = h0.shallow_clone();
        let mut states = Vec::with_capacity(steps as usize);
        for t in 0..steps {
            h = self.gru_step(&gx.get(t), &(&h * masks.get(t)), &r_t, &b_h);
            states.push(h.shallow_clone());
        }
        let hs = Tensor::stack(&states, 0).reshape([n, -1]);
        NetOutputs {
            logits: self.linear(&hs, "actor"),
            value: self.linear(&hs, "critic").reshape([n]),
            h_last: h,
            attention,
        }
    }
}

/// `x·w + b` over the last axis of `x` (`[…,in]` by `w` `[in,out]`), as
/// one `addmm`: the bias added inside the matrix product rather than by a
/// second pass over the output.
fn affine(x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
    let size = x.size();
    let (inner, lead) = size.split_last().expect("at least one axis");
    if lead.len() == 1 {
        return b.addmm(x, w);
    }
    let mut out: Vec<i64> = lead.to_vec();
    out.push(w.size()[1]);
    b.addmm(&x.reshape([-1, *inner]), w).reshape(out.as_slice())
}

/// Tensors from flat row-major values.
pub fn tensor_f32(values: &[f32], shape: &[i64], device: Device) -> Tensor {
    Tensor::from_slice(values).reshape(shape).to_device(device)
}

/// Checks the input sizes against the network once, where it is cheap to
/// name what is wrong.
pub fn check_inputs(cfg: &ModelConfig, inputs: &NetInputs, n: i64) -> Result<(), String> {
    let img = cfg.image_size as i64;
    let want = |name: &str, got: Vec<i64>, want: Vec<i64>| {
        if got == want {
            Ok(())
        } else {
            Err(format!(
                "`{name}` has shape {got:?}, the network needs {want:?}"
            ))
        }
    };
    want("rgbd", inputs.rgbd.size(), vec![n, 4, img, img])?;
    want("goal", inputs.goal.size(), vec![n, GOAL_FEATURES as i64])?;
    want("prev_action", inputs.prev_action.size(), vec![n])?;
    match (cfg.map_channels(), &inputs.map) {
        (Some(c), Some(m)) => {
            let s = cfg.map_side as i64;
            want("map", m.size(), vec![n, c as i64, s, s])
        }
        (None, None) => Ok(()),
        (Some(_), None) => Err(format!("variant {} needs `map`", cfg.variant)),
        (None, Some(_)) => Err(format!("variant {} takes no `map`", cfg.variant)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_model::reference::forward;
    use mast_model::{Inputs, Preset, SeededInit, Variant};
    use rand::{RngExt, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn random_inputs(cfg: &ModelConfig, n: usize, seed: u64) -> Inputs {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let img = cfg.image_size as usize;
        let mut uniform = |k: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..k).map(|_| rng.random_range(lo..hi)).collect()
        };
        let rgbd = uniform(n * 4 * img * img, 0.0, 1.0);
        let map = cfg.map_channels().map(|c| {
            let s = cfg.map_side as usize;
            uniform(n * c as usize * s * s, 0.0, 1.0)
                .into_iter()
                .map(|u| if u < 0.2 { 1.0 } else { 0.0 })
                .collect()
        });
        let goal = uniform(n * 3, -1.0, 1.0);
        let h0 = uniform(n * cfg.hidden as usize, -1.0, 1.0);
        Inputs {
            batch: n,
            rgbd,
            map,
            goal,
            prev_action: (0..n as i64).map(|i| (i * 3) % 5).collect(),
            h0,
            not_done: (0..n).map(|i| if i % 3 == 1 { 0.0 } else { 1.0 }).collect(),
        }
    }

    fn to_net_inputs(cfg: &ModelConfig, x: &Inputs) -> NetInputs {
        let n = x.batch as i64;
        let img = cfg.image_size as i64;
        NetInputs {
            rgbd: tensor_f32(&x.rgbd, &[n, 4, img, img], Device::Cpu),
            map: x.map.as_ref().map(|m| {
                let s = cfg.map_side as i64;
                let c = cfg.map_channels().unwrap() as i64;
                tensor_f32(m, &[n, c, s, s], Device::Cpu)
            }),
            goal: tensor_f32(&x.goal, &[n, 3], Device::Cpu),
            prev_action: Tensor::from_slice(&x.prev_action),
        }
    }

    fn max_diff(a: &Tensor, b: &[f32]) -> f32 {
        let a = Vec::<f32>::try_from(&a.detach().reshape([-1])).unwrap();
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// One step of every variant against the plain-Rust reference (which
    /// the ONNX model matches to 2.4e-7; the policy's `ort` test checks the
    /// served model against it too).
    #[test]
    fn one_step_matches_the_reference_forward_pass_for_every_variant() {
        for v in Variant::ALL {
            let mut cfg = ModelConfig::preset(v, Preset::Cpu);
            if v.has_attention() {
                // A smaller map keeps the reference quick; same graph.
                cfg.map_side = 8;
            }
            let mut init = SeededInit::new(3);
            let net = PolicyNet::new(&cfg, &mut init, Device::Cpu).unwrap();
            let mut named = NamedWeights::default();
            let mut init = SeededInit::new(3);
            for spec in param_specs(&cfg).unwrap() {
                named.0.insert(
                    spec.name.clone(),
                    (spec.shape.clone(), init.values(&spec).unwrap()),
                );
            }
            assert_eq!(net.named_weights(), named, "{v}: same initial weights");
            let x = random_inputs(&cfg, 3, 7);
            let want = forward(&cfg, &named, &x).unwrap();
            let inputs = to_net_inputs(&cfg, &x);
            check_inputs(&cfg, &inputs, 3).unwrap();
            let h = cfg.hidden as i64;
            let h0 = tensor_f32(&x.h0, &[3, h], Device::Cpu);
            let nd = Tensor::from_slice(&x.not_done);
            // Three envs, one step each.
            let got = tch::no_grad(|| net.forward_sequence_with_attention(&inputs, &h0, &nd, 1, 3));
            let tol = 1e-4;
            assert!(max_diff(&got.logits, &want.logits) < tol, "{v} logits");
            assert!(max_diff(&got.value, &want.value) < tol, "{v} value");
            assert!(max_diff(&got.h_last, &want.h1) < tol, "{v} h1");
            match (got.attention, want.attention) {
                (Some(a), Some(b)) => assert!(max_diff(&a, &b) < tol, "{v} attention"),
                (None, None) => {}
                _ => panic!("{v}: attention present in one pass only"),
            }
        }
    }

    /// Unrolling a sequence equals stepping it one step at a time.
    #[test]
    fn a_sequence_equals_its_steps_and_masks_reset_the_state() {
        let cfg = ModelConfig::preset(Variant::Rgbd, Preset::Cpu);
        let net = PolicyNet::new(&cfg, &mut SeededInit::new(1), Device::Cpu).unwrap();
        let (steps, batch) = (4i64, 2i64);
        let x = random_inputs(&cfg, (steps * batch) as usize, 2);
        let inputs = to_net_inputs(&cfg, &x);
        let h = cfg.hidden as i64;
        let h0 = tensor_f32(&x.h0[..(batch * h) as usize], &[batch, h], Device::Cpu);
        let nd = Tensor::from_slice(&x.not_done);
        let all = tch::no_grad(|| net.forward_sequence(&inputs, &h0, &nd, steps, batch));
        let mut state = h0.shallow_clone();
        for t in 0..steps {
            let slice = |v: &Tensor| v.narrow(0, t * batch, batch);
            let one = NetInputs {
                rgbd: slice(&inputs.rgbd),
                map: None,
                goal: slice(&inputs.goal),
                prev_action: slice(&inputs.prev_action),
            };
            let out = tch::no_grad(|| net.forward_sequence(&one, &state, &slice(&nd), 1, batch));
            let want = Vec::<f32>::try_from(&out.logits.reshape([-1])).unwrap();
            assert!(max_diff(&slice(&all.logits), &want) < 1e-6, "step {t}");
            state = out.h_last;
        }
        // A masked step forgets h0: two different h0 give the same output
        // for every env whose first step has not_done = 0 (env 1: i % 3 == 1).
        let other = (&h0 * -0.5) + 0.3;
        let b = tch::no_grad(|| net.forward_sequence(&inputs, &other, &nd, steps, batch));
        let row = |o: &NetOutputs, i: i64| Vec::<f32>::try_from(&o.logits.get(i)).unwrap();
        assert_eq!(
            row(&all, 1),
            row(&b, 1),
            "env 1 starts an episode at step 0"
        );
        assert_ne!(row(&all, 0), row(&b, 0), "env 0 carries its state");
    }

    /// Every parameter takes part: a loss on all outputs gives each one a
    /// non-zero gradient.
    #[test]
    fn every_parameter_receives_a_gradient() {
        for v in [Variant::Mast, Variant::RgbdOcc, Variant::Rgbd] {
            let mut cfg = ModelConfig::preset(v, Preset::Cpu);
            if v.has_attention() {
                cfg.map_side = 8;
            }
            let net = PolicyNet::new(&cfg, &mut SeededInit::new(5), Device::Cpu).unwrap();
            let x = random_inputs(&cfg, 4, 9);
            let inputs = to_net_inputs(&cfg, &x);
            let h0 = tensor_f32(
                &x.h0[..2 * cfg.hidden as usize],
                &[2, cfg.hidden as i64],
                Device::Cpu,
            );
            // Keep every step unmasked so the recurrent weights see h0.
            let nd = Tensor::ones([4], (Kind::Float, Device::Cpu));
            let out = net.forward_sequence(&inputs, &h0, &nd, 2, 2);
            let loss = out.logits.log_softmax(-1, Kind::Float).sum(Kind::Float)
                + out.value.sum(Kind::Float);
            loss.backward();
            for (name, p) in net.named_parameters() {
                let g = p.grad();
                assert!(g.defined(), "{v}: `{name}` has no gradient");
                let norm = g.abs().sum(Kind::Float).double_value(&[]);
                assert!(
                    norm > 0.0 && norm.is_finite(),
                    "{v}: `{name}` gradient {norm}"
                );
            }
        }
    }
}
