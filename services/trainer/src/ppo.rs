//! Recurrent PPO (Schulman et al. 2017), read top to bottom like CleanRL's
//! `ppo_atari_lstm.py`: the hyperparameters ([`PpoConfig`]), advantages by
//! GAE ([`gae`]), the clipped losses ([`ppo_loss`]), Adam with PyTorch's
//! update rule ([`Adam`]), gradient clipping that also measures each part
//! of the network's gradient ([`clip_grad_norm`], [`ParamGroup`]), and one
//! update over a rollout ([`Learner`]).
//!
//! A rollout holds `T` steps of `B` envs. Minibatches are sets of whole env
//! sequences, each re-run from the recurrent state it started with, so the
//! GRU sees the same history it saw when acting.
//!
//! Decisions (docs/trainer.md):
//! - The probability ratio is taken against the log-probability the policy
//!   *sampled with* (`behaviour.log_prob` on every action), so samples
//!   produced by an older model after a hot swap are weighted correctly.
//! - Values for GAE and for value clipping are recomputed by the current
//!   network before the update (no gradient), over the rollout and one
//!   bootstrap observation: one consistent critic for every sample, whichever
//!   model acted.
//! - The 500-step timeout is terminal, as in habitat-baselines' PPO that the
//!   paper trained with: no bootstrap past an episode end.
//! - Minibatch order comes from a generator seeded by (seed, update, epoch),
//!   so a resumed run shuffles exactly as the uninterrupted one.

use crate::network::{NetInputs, PolicyNet};
use mast_msgs::seed::splitmix64;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// The `[ppo]` section: every hyperparameter, once, with its default.
/// The defaults are those of the trainer's preset ([`PpoConfig::for_preset`]):
/// `Default` for `cpu`, [`PpoConfig::paper`] for `paper`; the file and
/// `--set` override each key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Steps each env contributes to one rollout, `T`. Default 64 (cpu);
    /// the paper preset's is 256.
    pub rollout_length: u32,
    /// Passes over each rollout. Default 2 (cpu), as habitat-baselines'
    /// DD-PPO: the update is most of a cpu run's CPU time, and 2 passes
    /// learn the README's runs as well as 4 (docs/trainer.md, "Tuning");
    /// the paper preset keeps 4.
    pub epochs: u32,
    /// Minibatches per pass; each holds `B / minibatches` whole env
    /// sequences. Default 2.
    pub minibatches: u32,
    /// Discount γ. Default 0.99.
    pub gamma: f32,
    /// GAE λ. Default 0.95.
    pub gae_lambda: f32,
    /// Surrogate clip ε: the ratio is clipped to `[1−ε, 1+ε]`. Default 0.2.
    pub clip: f32,
    /// Clip the value loss around the pre-update values by ε too. Default true.
    pub clip_value_loss: bool,
    /// Weight of the value loss. Default 0.5.
    pub value_coef: f32,
    /// Weight of the entropy bonus. Default 0.01.
    pub entropy_coef: f32,
    /// Gradients are rescaled to this global L2 norm when above it. Default 0.5.
    pub max_grad_norm: f32,
    /// Adam step size at the start. Default 2.5e-4 (cpu); the paper
    /// preset's is 1e-4.
    pub learning_rate: f64,
    /// Decay the step size linearly to 0 over the run's budget. Default
    /// false (cpu): on the README's 20 000-step MaAST run a constant step
    /// size doubled val success (docs/trainer.md, "Tuning"); the paper
    /// preset decays, as Habitat does over its millions of steps.
    pub lr_decay: bool,
    /// Adam ε. Default 1e-5.
    pub adam_eps: f64,
    /// Normalise advantages per minibatch (mean 0, std 1). Default true.
    pub normalize_advantages: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            rollout_length: 64,
            epochs: 2,
            minibatches: 2,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            clip_value_loss: true,
            value_coef: 0.5,
            entropy_coef: 0.01,
            max_grad_norm: 0.5,
            learning_rate: 2.5e-4,
            lr_decay: false,
            adam_eps: 1e-5,
            normalize_advantages: true,
        }
    }
}

impl PpoConfig {
    /// The paper's numbers: rollout 256, lr 1e-4 decayed linearly, and
    /// Habitat's defaults for the rest (4 epochs: habitat-baselines' PPO).
    /// The `[ppo]` defaults of `trainer.preset = "paper"`.
    pub fn paper() -> PpoConfig {
        PpoConfig {
            rollout_length: 256,
            epochs: 4,
            learning_rate: 1e-4,
            lr_decay: true,
            ..PpoConfig::default()
        }
    }

    /// The `[ppo]` defaults of a `trainer.preset`: [`PpoConfig::default`]
    /// for `cpu`, [`PpoConfig::paper`] for `paper`.
    pub fn for_preset(preset: mast_model::Preset) -> PpoConfig {
        match preset {
            mast_model::Preset::Cpu => PpoConfig::default(),
            mast_model::Preset::Paper => PpoConfig::paper(),
        }
    }

    /// Checks ranges; the message names the field.
    pub fn validate(&self, envs: u32) -> Result<(), String> {
        if self.rollout_length == 0 || self.epochs == 0 {
            return Err("ppo.rollout_length and ppo.epochs must be positive".into());
        }
        if self.minibatches == 0 || envs % self.minibatches != 0 {
            return Err(format!(
                "ppo.minibatches ({}) must divide the number of envs ({envs})",
                self.minibatches
            ));
        }
        let unit = |v: f32| (0.0..=1.0).contains(&v);
        if !unit(self.gamma) || !unit(self.gae_lambda) {
            return Err("ppo.gamma and ppo.gae_lambda must lie in [0, 1]".into());
        }
        if self.clip.is_nan()
            || self.clip <= 0.0
            || self.max_grad_norm.is_nan()
            || self.max_grad_norm <= 0.0
        {
            return Err("ppo.clip and ppo.max_grad_norm must be positive".into());
        }
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return Err("ppo.learning_rate must be positive".into());
        }
        Ok(())
    }
}

/// Generalised advantage estimation over one env's sequence: `dones[t]`
/// says transition `t` ended its episode (nothing is bootstrapped across
/// it); `next_value` is `V` of the observation after the last transition.
/// Returns (advantages, returns = advantages + values).
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    next_value: f32,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    assert!(values.len() == n && dones.len() == n);
    let mut adv = vec![0f32; n];
    let mut last = 0f32;
    for t in (0..n).rev() {
        let next_v = if t + 1 < n { values[t + 1] } else { next_value };
        let keep = if dones[t] { 0.0 } else { 1.0 };
        let delta = rewards[t] + gamma * next_v * keep - values[t];
        last = delta + gamma * lambda * keep * last;
        adv[t] = last;
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// What one minibatch's loss is computed against.
pub struct Targets<'a> {
    /// `[N]` i64: the actions taken.
    pub actions: &'a Tensor,
    /// `[N]`: log-probability under the policy that acted.
    pub behaviour_log_prob: &'a Tensor,
    /// `[N]`: the values before the update.
    pub old_value: &'a Tensor,
    /// `[N]`.
    pub advantages: &'a Tensor,
    /// `[N]`.
    pub returns: &'a Tensor,
}

/// The loss and its parts.
pub struct Losses {
    /// What is minimised: `policy − entropy_coef·entropy + value_coef·value`.
    pub total: Tensor,
    pub policy: f64,
    pub value: f64,
    pub entropy: f64,
    /// `mean((r − 1) − log r)`, an estimate of KL(old ‖ new).
    pub approx_kl: f64,
    /// Share of samples whose ratio was clipped.
    pub clip_fraction: f64,
}

/// PPO's clipped surrogate, (clipped) value loss and entropy bonus from the
/// network's `logits` `[N,4]` and `value` `[N]`.
pub fn ppo_loss(logits: &Tensor, value: &Tensor, t: &Targets, cfg: &PpoConfig) -> Losses {
    let log_probs = logits.log_softmax(-1, Kind::Float);
    let new_log_prob = log_probs
        .gather(1, &t.actions.unsqueeze(1), false)
        .squeeze_dim(1);
    let entropy = -(log_probs.exp() * &log_probs).sum_dim_intlist(-1, false, Kind::Float);
    let log_ratio = &new_log_prob - t.behaviour_log_prob;
    let ratio = log_ratio.exp();
    let adv = if cfg.normalize_advantages && t.advantages.numel() > 1 {
        (t.advantages - t.advantages.mean(Kind::Float)) / (t.advantages.std(true) + 1e-8)
    } else {
        t.advantages.shallow_clone()
    };
    let eps = cfg.clip as f64;
    let pg1 = -&adv * &ratio;
    let pg2 = -&adv * ratio.clamp(1.0 - eps, 1.0 + eps);
    let policy = pg1.max_other(&pg2).mean(Kind::Float);
    let unclipped: Tensor = (value - t.returns).square();
    let value_loss: Tensor = if cfg.clip_value_loss {
        let clipped: Tensor = t.old_value + (value - t.old_value).clamp(-eps, eps);
        let clipped = (clipped - t.returns).square();
        0.5 * unclipped.max_other(&clipped).mean(Kind::Float)
    } else {
        0.5 * unclipped.mean(Kind::Float)
    };
    let entropy = entropy.mean(Kind::Float);
    let total = &policy - cfg.entropy_coef as f64 * &entropy + cfg.value_coef as f64 * &value_loss;
    let (approx_kl, clip_fraction) = tch::no_grad(|| {
        let kl = ((&ratio - 1.0) - &log_ratio)
            .mean(Kind::Float)
            .double_value(&[]);
        let frac = (&ratio - 1.0)
            .abs()
            .gt(eps)
            .to_kind(Kind::Float)
            .mean(Kind::Float)
            .double_value(&[]);
        (kl, frac)
    });
    Losses {
        policy: policy.double_value(&[]),
        value: value_loss.double_value(&[]),
        entropy: entropy.double_value(&[]),
        total,
        approx_kl,
        clip_fraction,
    }
}

/// Adam with PyTorch's update rule (`torch.optim.Adam`, no weight decay):
/// `p ← p − lr/(1−β₁ᵗ) · m / (√v/√(1−β₂ᵗ) + ε)`. Written out so its state
/// (step, first and second moments) goes into checkpoints as plain tensors.
///
/// The moments of all parameters live in one flat buffer each, and a step
/// is a handful of whole-buffer operations on the flat gradient
/// ([`flat_grad`]) and one subtraction per parameter: PyTorch's
/// `foreach`/`fused` Adam in spirit. Per parameter the same arithmetic,
/// but a MaAST network has about 60 parameter tensors, and ten small
/// operations for each of them cost more than the arithmetic itself.
pub struct Adam {
    pub step: u64,
    /// First moments: one view of `m_flat` per parameter, shaped like it
    /// (what checkpoints save and load into).
    pub m: Vec<Tensor>,
    /// Second moments, as `m`.
    pub v: Vec<Tensor>,
    m_flat: Tensor,
    v_flat: Tensor,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Adam {
    pub fn new(params: &[&Tensor], eps: f64) -> Adam {
        let total: i64 = params.iter().map(|p| p.numel() as i64).sum();
        let opts = params
            .first()
            .map_or((Kind::Float, tch::Device::Cpu), |p| (p.kind(), p.device()));
        let m_flat = Tensor::zeros([total], opts);
        let v_flat = Tensor::zeros([total], opts);
        Adam {
            step: 0,
            m: views_per_param(&m_flat, params),
            v: views_per_param(&v_flat, params),
            m_flat,
            v_flat,
            beta1: 0.9,
            beta2: 0.999,
            eps,
        }
    }

    /// One step with `grad`, the gradient of `params` flattened in their
    /// order ([`flat_grad`]).
    pub fn update(&mut self, params: &[&Tensor], grad: &Tensor, lr: f64) {
        assert_eq!(
            grad.numel(),
            self.m_flat.numel(),
            "one gradient value per parameter value"
        );
        self.step += 1;
        let bias1 = 1.0 - self.beta1.powi(self.step as i32);
        let bias2 = 1.0 - self.beta2.powi(self.step as i32);
        tch::no_grad(|| {
            // m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g², in place: `m` and
            // `v` are views of these buffers.
            let _ = self.m_flat.lerp_(grad, 1.0 - self.beta1);
            let _ = self.v_flat.g_mul_scalar_(self.beta2);
            let _ = self.v_flat.addcmul_(&(grad * (1.0 - self.beta2)), grad);
            let denom = (self.v_flat.sqrt() / bias2.sqrt()) + self.eps;
            let step = &self.m_flat / denom * (lr / bias1);
            for (p, d) in params.iter().zip(views_per_param(&step, params)) {
                let _ = p.shallow_clone().g_sub_(&d);
            }
        });
    }
}

/// `flat`, which holds one value per parameter value in `params`' order,
/// as one view per parameter, shaped like it (no copy).
fn views_per_param(flat: &Tensor, params: &[&Tensor]) -> Vec<Tensor> {
    let mut offset = 0;
    params
        .iter()
        .map(|p| {
            let n = p.numel() as i64;
            let view = flat.narrow(0, offset, n).view(p.size().as_slice());
            offset += n;
            view
        })
        .collect()
}

/// The gradients of `loss` with respect to `params`, flattened into one
/// vector in their order (zeros for a parameter the loss does not reach).
/// Computed by autograd directly, not accumulated into each parameter's
/// `.grad`: nothing to zero before the next minibatch.
pub fn flat_grad(loss: &Tensor, params: &[&Tensor]) -> Tensor {
    let grads = Tensor::run_backward(&[loss], params, false, false);
    let flat: Vec<Tensor> = grads
        .iter()
        .zip(params)
        .map(|(g, p)| {
            if g.defined() {
                g.reshape([-1])
            } else {
                p.zeros_like().reshape([-1])
            }
        })
        .collect();
    Tensor::cat(&flat, 0)
}

/// The parts of the network whose gradient norms are logged apart
/// (metrics.jsonl's `grad_norm_<group>`, [`PerGroup`]), told by
/// parameter-name prefix ([`ParamGroup::of`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamGroup {
    /// `visual.`: the RGB-D CNN.
    Visual,
    /// `map.`: the map encoder (CNN or Transformer).
    Map,
    /// `fuse.`: the layers joining the visual and map embeddings.
    Fusion,
    /// `gru.`, `prev_action.`, `goal.`: the GRU and its other two inputs.
    Recurrent,
    /// `actor.`, `critic.`.
    Heads,
    /// A parameter no prefix above names: one added without a group is
    /// logged here rather than left out of every group.
    Other,
}

impl ParamGroup {
    /// Every group.
    pub const ALL: [ParamGroup; 6] = [
        ParamGroup::Visual,
        ParamGroup::Map,
        ParamGroup::Fusion,
        ParamGroup::Recurrent,
        ParamGroup::Heads,
        ParamGroup::Other,
    ];

    /// Name prefixes and their groups; [`ParamGroup::Other`] has none.
    const PREFIXES: [(&'static str, ParamGroup); 8] = [
        ("visual.", ParamGroup::Visual),
        ("map.", ParamGroup::Map),
        ("fuse.", ParamGroup::Fusion),
        ("gru.", ParamGroup::Recurrent),
        ("prev_action.", ParamGroup::Recurrent),
        ("goal.", ParamGroup::Recurrent),
        ("actor.", ParamGroup::Heads),
        ("critic.", ParamGroup::Heads),
    ];

    /// The group of the parameter called `name`.
    pub fn of(name: &str) -> ParamGroup {
        Self::PREFIXES
            .iter()
            .find(|(prefix, _)| name.starts_with(prefix))
            .map_or(ParamGroup::Other, |&(_, group)| group)
    }
}

/// One figure per [`ParamGroup`], named as metrics.jsonl's
/// `grad_norm_<group>`; `None` for a group the network has no parameter in.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PerGroup {
    pub visual: Option<f64>,
    pub map: Option<f64>,
    pub fusion: Option<f64>,
    pub recurrent: Option<f64>,
    pub heads: Option<f64>,
    pub other: Option<f64>,
}

impl PerGroup {
    /// The figure of `group`.
    pub fn get(&self, group: ParamGroup) -> Option<f64> {
        match group {
            ParamGroup::Visual => self.visual,
            ParamGroup::Map => self.map,
            ParamGroup::Fusion => self.fusion,
            ParamGroup::Recurrent => self.recurrent,
            ParamGroup::Heads => self.heads,
            ParamGroup::Other => self.other,
        }
    }

    /// The figure of `group`, to set.
    pub fn get_mut(&mut self, group: ParamGroup) -> &mut Option<f64> {
        match group {
            ParamGroup::Visual => &mut self.visual,
            ParamGroup::Map => &mut self.map,
            ParamGroup::Fusion => &mut self.fusion,
            ParamGroup::Recurrent => &mut self.recurrent,
            ParamGroup::Heads => &mut self.heads,
            ParamGroup::Other => &mut self.other,
        }
    }
}

/// Gradient norms before clipping.
#[derive(Debug, Clone, PartialEq)]
pub struct GradNorms {
    /// Of all gradients together.
    pub total: f64,
    /// Of each group's gradients.
    pub groups: PerGroup,
}

/// Rescales `grad`, the flat gradient of `params` ([`flat_grad`]), so its
/// L2 norm is at most `max_norm` (like `torch.nn.utils.clip_grad_norm_`);
/// returns the norms before, overall and per group (`groups[i]` is the
/// group of `params[i]`). One reduction for all parameters (a segment sum
/// in f64) and one read of its result.
pub fn clip_grad_norm(
    grad: &mut Tensor,
    params: &[&Tensor],
    groups: &[ParamGroup],
    max_norm: f64,
) -> GradNorms {
    assert_eq!(params.len(), groups.len(), "one group per parameter");
    tch::no_grad(|| {
        let lengths: Vec<i64> = params.iter().map(|p| p.numel() as i64).collect();
        let lengths = Tensor::from_slice(&lengths).to_device(grad.device());
        let per_param = Tensor::segment_reduce(
            &grad.to_kind(Kind::Double).square(),
            "sum",
            Some(&lengths),
            None,
            None,
            0,
            false,
            0.0,
        );
        let per_param = Vec::<f64>::try_from(&per_param).expect("f64 sums");
        let mut group_sq = PerGroup::default();
        for (s, group) in per_param.iter().zip(groups) {
            *group_sq.get_mut(*group).get_or_insert(0.0) += s;
        }
        let norm = per_param.iter().sum::<f64>().sqrt();
        let coef = max_norm / (norm + 1e-6);
        if coef < 1.0 {
            let _ = grad.g_mul_scalar_(coef);
        }
        for g in ParamGroup::ALL {
            let s = group_sq.get_mut(g);
            *s = s.map(f64::sqrt);
        }
        GradNorms {
            total: norm,
            groups: group_sq,
        }
    })
}

/// `T` steps of `B` envs, time-major (index `t·B + b`), plus one bootstrap
/// observation per env (index `T·B + b` of the inputs).
pub struct Rollout {
    pub steps: usize,
    pub envs: usize,
    /// `[(T+1)·B, …]`: the observations of every step and the bootstrap row.
    pub inputs: NetInputs,
    /// `[(T+1)·B]`: 0 where a row starts an episode.
    pub not_done: Tensor,
    /// `[B,N_h]`: each env's state before its first step.
    pub h0: Tensor,
    /// `[T·B]` i64.
    pub actions: Tensor,
    /// `[T·B]`: log-probability of the action under the model that acted.
    pub behaviour_log_prob: Tensor,
    /// `[T·B]` per-step rewards (the variant's reward).
    pub rewards: Vec<f32>,
    /// `[T·B]`: the transition ended its episode.
    pub dones: Vec<bool>,
}

/// Averages of one update.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateStats {
    pub update: u64,
    pub learning_rate: f64,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_fraction: f64,
    /// Global gradient norm before clipping, averaged over minibatches.
    pub grad_norm: f64,
    /// Each parameter group's gradient norm before clipping, averaged over
    /// minibatches; `None` for a group the network has no parameter in
    /// (rgbd has no map or fusion layers).
    pub grad_norm_groups: PerGroup,
    /// Fraction of return variance the pre-update values explain.
    pub explained_variance: f64,
}

/// The network, its optimiser and the update counter.
pub struct Learner {
    pub net: PolicyNet,
    pub adam: Adam,
    pub cfg: PpoConfig,
    /// Updates done.
    pub updates: u64,
    /// Updates the run's budget allows (for the learning-rate decay).
    pub total_updates: u64,
    /// Seed of minibatch shuffling.
    pub seed: u64,
}

impl Learner {
    pub fn new(net: PolicyNet, cfg: PpoConfig, total_updates: u64, seed: u64) -> Learner {
        let params: Vec<Tensor> = net
            .named_parameters()
            .into_iter()
            .map(|(_, p)| p.shallow_clone())
            .collect();
        let refs: Vec<&Tensor> = params.iter().collect();
        let adam = Adam::new(&refs, cfg.adam_eps);
        Learner {
            net,
            adam,
            cfg,
            updates: 0,
            total_updates: total_updates.max(1),
            seed,
        }
    }

    /// The step size of the next update.
    pub fn learning_rate(&self) -> f64 {
        if self.cfg.lr_decay {
            let left = 1.0 - self.updates as f64 / self.total_updates as f64;
            self.cfg.learning_rate * left.max(0.0)
        } else {
            self.cfg.learning_rate
        }
    }

    /// Values of every row of the rollout under the current network.
    fn values(&self, r: &Rollout) -> Vec<f32> {
        let out = tch::no_grad(|| {
            self.net.forward_sequence(
                &r.inputs,
                &r.h0,
                &r.not_done,
                r.steps as i64 + 1,
                r.envs as i64,
            )
        });
        Vec::<f32>::try_from(&out.value).expect("f32 values")
    }

    /// One PPO update on `r`.
    pub fn update(&mut self, r: &Rollout) -> UpdateStats {
        let (t_len, b) = (r.steps, r.envs);
        let cfg = self.cfg.clone();
        let values = self.values(r);
        // GAE per env column.
        let mut adv = vec![0f32; t_len * b];
        let mut ret = vec![0f32; t_len * b];
        for e in 0..b {
            let col = |v: &[f32]| -> Vec<f32> { (0..t_len).map(|t| v[t * b + e]).collect() };
            let dones: Vec<bool> = (0..t_len).map(|t| r.dones[t * b + e]).collect();
            let (a, g) = gae(
                &col(&r.rewards),
                &col(&values),
                &dones,
                values[t_len * b + e],
                cfg.gamma,
                cfg.gae_lambda,
            );
            for t in 0..t_len {
                adv[t * b + e] = a[t];
                ret[t * b + e] = g[t];
            }
        }
        let device = self.net.device();
        let old_value = Tensor::from_slice(&values[..t_len * b]).to_device(device);
        let advantages = Tensor::from_slice(&adv).to_device(device);
        let returns = Tensor::from_slice(&ret).to_device(device);
        let explained_variance = {
            let var_ret = returns.var(true).double_value(&[]);
            let resid = (&returns - &old_value).var(true).double_value(&[]);
            if var_ret > 0.0 {
                1.0 - resid / var_ret
            } else {
                0.0
            }
        };
        let lr = self.learning_rate();
        let (params, groups): (Vec<Tensor>, Vec<ParamGroup>) = self
            .net
            .named_parameters()
            .into_iter()
            .map(|(name, p)| (p.shallow_clone(), ParamGroup::of(name)))
            .unzip();
        let refs: Vec<&Tensor> = params.iter().collect();
        // Sequences per minibatch. `b` is a multiple of `minibatches` for a
        // fixed env set (ppo.validate); a rollout of however many envs are
        // live now gets minibatches of this size and one smaller remainder.
        let per_mb = b.div_ceil(cfg.minibatches as usize).max(1);
        let mut stats = UpdateStats {
            update: self.updates + 1,
            learning_rate: lr,
            explained_variance,
            ..UpdateStats::default()
        };
        let mut n = 0f64;
        for epoch in 0..cfg.epochs {
            let mut order: Vec<usize> = (0..b).collect();
            let mut rng = Pcg64Mcg::seed_from_u64(splitmix64(
                self.seed ^ splitmix64(self.updates ^ splitmix64(epoch as u64)),
            ));
            order.shuffle(&mut rng);
            for mb in order.chunks(per_mb) {
                // Rows of these envs at every step (and the bootstrap row is
                // left out: it has no action).
                let envs: Vec<i64> = mb.iter().map(|&e| e as i64).collect();
                let rows: Vec<i64> = (0..t_len as i64)
                    .flat_map(|t| envs.iter().map(move |&e| t * b as i64 + e))
                    .collect();
                let idx = Tensor::from_slice(&rows).to_device(device);
                let pick = |x: &Tensor| x.index_select(0, &idx);
                let inputs = NetInputs {
                    rgbd: pick(&r.inputs.rgbd),
                    map: r.inputs.map.as_ref().map(pick),
                    goal: pick(&r.inputs.goal),
                    prev_action: pick(&r.inputs.prev_action),
                };
                let env_idx = Tensor::from_slice(&envs).to_device(device);
                let h0 = r.h0.index_select(0, &env_idx);
                let out = self.net.forward_sequence(
                    &inputs,
                    &h0,
                    &pick(&r.not_done),
                    t_len as i64,
                    envs.len() as i64,
                );
                let targets = Targets {
                    actions: &pick(&r.actions),
                    behaviour_log_prob: &pick(&r.behaviour_log_prob),
                    old_value: &pick(&old_value),
                    advantages: &pick(&advantages),
                    returns: &pick(&returns),
                };
                let losses = ppo_loss(&out.logits, &out.value, &targets, &cfg);
                let mut grad = flat_grad(&losses.total, &refs);
                let norms = clip_grad_norm(&mut grad, &refs, &groups, cfg.max_grad_norm as f64);
                stats.grad_norm += norms.total;
                for g in ParamGroup::ALL {
                    if let Some(norm) = norms.groups.get(g) {
                        *stats.grad_norm_groups.get_mut(g).get_or_insert(0.0) += norm;
                    }
                }
                self.adam.update(&refs, &grad, lr);
                stats.policy_loss += losses.policy;
                stats.value_loss += losses.value;
                stats.entropy += losses.entropy;
                stats.approx_kl += losses.approx_kl;
                stats.clip_fraction += losses.clip_fraction;
                n += 1.0;
            }
        }
        for v in [
            &mut stats.policy_loss,
            &mut stats.value_loss,
            &mut stats.entropy,
            &mut stats.approx_kl,
            &mut stats.clip_fraction,
            &mut stats.grad_norm,
        ] {
            *v /= n;
        }
        for g in ParamGroup::ALL {
            if let Some(v) = stats.grad_norm_groups.get_mut(g) {
                *v /= n;
            }
        }
        self.updates += 1;
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_matches_hand_computed_values_with_an_episode_end_mid_rollout() {
        // γ = 0.5, λ = 0.5 keep the arithmetic exact in binary.
        let r = [1.0, 0.0, 2.0, 1.0];
        let v = [0.5, 1.0, 0.0, 2.0];
        let d = [false, true, false, false];
        let (adv, ret) = gae(&r, &v, &d, 4.0, 0.5, 0.5);
        // t=3: δ = 1 + 0.5·4 − 2 = 1;            A = 1
        // t=2: δ = 2 + 0.5·2 − 0 = 3;            A = 3 + 0.25·1 = 3.25
        // t=1: done: δ = 0 − 1 = −1;             A = −1 (nothing from t=2)
        // t=0: δ = 1 + 0.5·1 − 0.5 = 1;          A = 1 + 0.25·(−1) = 0.75
        assert_eq!(adv, vec![0.75, -1.0, 3.25, 1.0]);
        assert_eq!(ret, vec![1.25, 0.0, 3.25, 3.0]);
        // λ = 1, γ = 1, no ends: advantages are returns-to-go minus values.
        let (adv, _) = gae(&[1.0, 1.0], &[0.0, 0.0], &[false, false], 1.0, 1.0, 1.0);
        assert_eq!(adv, vec![3.0, 2.0]);
    }

    #[test]
    fn ppo_loss_matches_hand_computed_values() {
        // Two samples, logits with known log-softmax: uniform over 4 → ln ¼.
        let logits = Tensor::from_slice(&[0f32; 8]).reshape([2, 4]);
        let value = Tensor::from_slice(&[1.0f32, 0.0]);
        let q = (0.25f64).ln() as f32;
        // Behaviour log-probs make the ratios 2 and 0.5.
        let blp = Tensor::from_slice(&[q - 2f32.ln(), q + 2f32.ln()]);
        let actions = Tensor::from_slice(&[0i64, 3]);
        let old_value = Tensor::from_slice(&[0.5f32, 0.5]);
        let advantages = Tensor::from_slice(&[1.0f32, -1.0]);
        let returns = Tensor::from_slice(&[2.0f32, 0.0]);
        let cfg = PpoConfig {
            normalize_advantages: false,
            ..PpoConfig::default()
        };
        let t = Targets {
            actions: &actions,
            behaviour_log_prob: &blp,
            old_value: &old_value,
            advantages: &advantages,
            returns: &returns,
        };
        let l = ppo_loss(&logits, &value, &t, &cfg);
        // Sample 0: A=1, r=2: max(−2, −1.2) = −1.2. Sample 1: A=−1, r=0.5:
        // max(0.5, 0.8) = 0.8. Mean −0.2.
        assert!((l.policy - -0.2).abs() < 1e-6, "{}", l.policy);
        // Values: sample 0: v=1, old .5, ret 2: unclipped 1, clipped .7 → 1.69;
        // max 1.69. Sample 1: v=0, old .5, ret 0: unclipped 0, clipped .3 → .09.
        // 0.5 · mean(1.69, 0.09) = 0.445.
        assert!((l.value - 0.445).abs() < 1e-6, "{}", l.value);
        assert!((l.entropy - 4f64.ln()).abs() < 1e-6);
        let total = -0.2 - 0.01 * 4f64.ln() + 0.5 * 0.445;
        assert!((l.total.double_value(&[]) - total).abs() < 1e-6);
        // Both ratios lie outside [0.8, 1.2].
        assert_eq!(l.clip_fraction, 1.0);
        // KL estimate: mean((r−1) − ln r) over r = 2, 0.5.
        let kl = ((1.0 - 2f64.ln()) + (-0.5 + 2f64.ln())) / 2.0;
        assert!((l.approx_kl - kl).abs() < 1e-6);
    }

    #[test]
    fn adam_matches_pytorchs_first_steps() {
        // One scalar, gradient 2 then −1: PyTorch's Adam (lr 0.1) gives
        // p1 = 1 − 0.1 = 0.9 (first step moves by lr·sign), and
        // m2 = 0.9·0.2 − 0.1 = 0.08, v2 = 0.999·0.004 + 0.001 = 0.004996,
        // p2 = 0.9 − 0.1/0.19 · 0.08 / (√0.004996/√0.001999 + 1e-8).
        let p = Tensor::from_slice(&[1.0f64]).set_requires_grad(true);
        let mut adam = Adam::new(&[&p], 1e-8);
        for g in [2.0, -1.0] {
            let loss = (&p * g).sum(Kind::Double);
            let grad = flat_grad(&loss, &[&p]);
            adam.update(&[&p], &grad, 0.1);
            if g == 2.0 {
                assert!((p.double_value(&[0]) - 0.9).abs() < 1e-9);
            }
        }
        let want = 0.9 - 0.1 / 0.19 * 0.08 / ((0.004996f64).sqrt() / (0.001999f64).sqrt() + 1e-8);
        assert!(
            (p.double_value(&[0]) - want).abs() < 1e-9,
            "{}",
            p.double_value(&[0])
        );
    }

    #[test]
    fn gradient_clipping_rescales_to_the_limit() {
        let a = Tensor::from_slice(&[0.0f64, 0.0]).set_requires_grad(true);
        let loss = (&a * Tensor::from_slice(&[3.0f64, 4.0])).sum(Kind::Double);
        let mut grad = flat_grad(&loss, &[&a]);
        let norms = clip_grad_norm(&mut grad, &[&a], &[ParamGroup::Heads], 1.0);
        assert!((norms.total - 5.0).abs() < 1e-12);
        assert_eq!(
            norms.groups,
            PerGroup {
                heads: Some(5.0),
                ..PerGroup::default()
            }
        );
        let g = Vec::<f64>::try_from(&grad).unwrap();
        assert!(
            (g[0] - 0.6).abs() < 1e-6 && (g[1] - 0.8).abs() < 1e-6,
            "{g:?}"
        );
    }

    #[test]
    fn flat_adam_steps_every_parameter_as_its_own_adam_would() {
        // Three parameters of different shapes, one the loss never reaches
        // (its gradient is zero), three steps: each must move exactly as
        // the per-parameter rule moves it, and the moment views must hold
        // the per-parameter moments.
        let a = Tensor::from_slice(&[1.0f64, -2.0, 0.5, 3.0])
            .reshape([2, 2])
            .set_requires_grad(true);
        let b = Tensor::from_slice(&[0.25f64, 4.0, -1.0]).set_requires_grad(true);
        let unused = Tensor::from_slice(&[7.0f64]).set_requires_grad(true);
        let params = [&a, &b, &unused];
        let mut adam = Adam::new(&params, 1e-8);
        let values = |t: &Tensor| Vec::<f64>::try_from(&t.detach().reshape([-1])).unwrap();
        let mut want: Vec<Vec<f64>> = params.iter().map(|p| values(p)).collect();
        let mut m: Vec<Vec<f64>> = want.iter().map(|w| vec![0.0; w.len()]).collect();
        let mut v = m.clone();
        for step in 1..=3 {
            let loss = (a.square().sum(Kind::Double) * 0.5 + (&b * step as f64).sum(Kind::Double))
                .sum(Kind::Double);
            let grad = flat_grad(&loss, &params);
            let g = values(&grad);
            adam.update(&params, &grad, 0.05);
            let (b1, b2) = (1.0 - 0.9f64.powi(step), 1.0 - 0.999f64.powi(step));
            let mut off = 0;
            for i in 0..3 {
                for j in 0..want[i].len() {
                    let gj = g[off + j];
                    m[i][j] = 0.9 * m[i][j] + 0.1 * gj;
                    v[i][j] = 0.999 * v[i][j] + 0.001 * gj * gj;
                    want[i][j] -= 0.05 / b1 * m[i][j] / (v[i][j].sqrt() / b2.sqrt() + 1e-8);
                }
                off += want[i].len();
            }
        }
        for i in 0..3 {
            for (got, w) in [
                (values(params[i]), &want[i]),
                (values(&adam.m[i]), &m[i]),
                (values(&adam.v[i]), &v[i]),
            ] {
                for (x, y) in got.iter().zip(w.iter()) {
                    assert!(
                        (x - y).abs() < 1e-12,
                        "parameter {i}: {got:?} against {w:?}"
                    );
                }
            }
        }
        assert_eq!(
            adam.m[0].size(),
            vec![2, 2],
            "views keep their parameter's shape"
        );
        assert_eq!(
            values(&unused),
            vec![7.0],
            "a zero gradient leaves a fresh moment at zero"
        );
    }

    #[test]
    fn every_parameter_of_every_variant_has_exactly_one_group() {
        use mast_model::{param_specs, ModelConfig, Preset, Variant};
        for v in Variant::ALL {
            let names: Vec<String> = param_specs(&ModelConfig::preset(v, Preset::Cpu))
                .unwrap()
                .into_iter()
                .map(|p| p.name)
                .collect();
            for name in &names {
                let matching: Vec<ParamGroup> = ParamGroup::PREFIXES
                    .iter()
                    .filter(|(prefix, _)| name.starts_with(prefix))
                    .map(|&(_, g)| g)
                    .collect();
                assert_eq!(matching.len(), 1, "{v:?}: `{name}` matches {matching:?}");
                assert_eq!(ParamGroup::of(name), matching[0]);
            }
            let has = |g: ParamGroup| names.iter().any(|n| ParamGroup::of(n) == g);
            let map = v.map().is_some();
            assert_eq!(
                ParamGroup::ALL.map(has),
                [true, map, map, true, true, false],
                "{v:?}: groups present"
            );
        }
        assert_eq!(ParamGroup::of("fuse.ln_visual.scale"), ParamGroup::Fusion);
        assert_eq!(ParamGroup::of("mapx.weight"), ParamGroup::Other);
        assert_eq!(
            ParamGroup::of("visual"),
            ParamGroup::Other,
            "a prefix ends in a dot"
        );
    }

    #[test]
    fn group_gradient_norms_combine_to_the_total_on_a_real_update() {
        use crate::bench::synthetic_rollout;
        use crate::network::PolicyNet;
        use mast_model::{ModelConfig, Preset, SeededInit, Variant};
        tch::set_num_threads(1);
        for (v, present) in [
            (Variant::Mast, [true, true, true, true, true, false]),
            (Variant::Rgbd, [true, false, false, true, true, false]),
        ] {
            let cfg = ModelConfig::preset(v, Preset::Cpu);
            let net = PolicyNet::new(&cfg, &mut SeededInit::new(0), tch::Device::Cpu).unwrap();
            // One minibatch: the averages are that minibatch's norms.
            let ppo = PpoConfig {
                rollout_length: 8,
                epochs: 1,
                minibatches: 1,
                ..PpoConfig::default()
            };
            let mut learner = Learner::new(net, ppo, 10, 7);
            let stats = learner.update(&synthetic_rollout(&cfg, 8, 4, 3));
            let g = stats.grad_norm_groups;
            let norms: Vec<f64> = ParamGroup::ALL.iter().filter_map(|&p| g.get(p)).collect();
            assert_eq!(
                ParamGroup::ALL.map(|p| g.get(p).is_some()),
                present,
                "{v:?}: {g:?}"
            );
            assert!(
                norms.iter().all(|&n| n > 0.0 && n.is_finite()),
                "{v:?}: every branch present gets a gradient: {g:?}"
            );
            let combined = norms.iter().map(|n| n * n).sum::<f64>().sqrt();
            let rel = (combined - stats.grad_norm).abs() / stats.grad_norm;
            assert!(
                rel < 1e-6,
                "{v:?}: groups {combined} vs total {} ({rel:e})",
                stats.grad_norm
            );
        }
    }
}
