//! Choosing actions: the learned policy (an ONNX model run in batches) or
//! one of the baselines, with each env's recurrent state and previous
//! action kept and reset at episode start.
//!
//! Sampling draws from a generator seeded by (seed, env, episode, step), so
//! an action does not depend on which other envs shared its batch or when
//! messages arrived. Batched and single-sample inference agree within 1e-5
//! (tested), so only a sample whose draw lies that close to a category
//! boundary could differ between batch compositions.

use crate::runtime::{Batch, PolicySession, RuntimeError};
use mast_model::features::{self, FeatureError};
use mast_model::NO_ACTION;
use mast_msgs::seed::splitmix64;
use mast_msgs::{Action, ActionMsg, BehaviourInfo, Header, MapMsg, Observation, Tensor};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Which agent acts (the `[policy] agent` setting).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AgentKind {
    /// The ONNX model (the default).
    Learned,
    /// Uniform over the four actions.
    Random,
    /// Always MOVE_FORWARD.
    ForwardOnly,
    /// Habitat's goal follower: turn towards the goal, move, STOP within 0.2 m.
    GoalFollower,
}

struct EnvState {
    episode_id: u64,
    h: Vec<f32>,
    prev_action: i64,
}

/// A sample the batch could not take.
#[derive(Debug, thiserror::Error)]
pub enum ActError {
    #[error(transparent)]
    Feature(#[from] FeatureError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// The model in use and its version.
pub struct Loaded {
    pub session: PolicySession,
    pub version: u64,
}

/// What the model computed for an env's latest answer, beyond the action:
/// for telemetry.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostics {
    /// The action distribution (softmax of the logits), in action order.
    pub probabilities: [f32; 4],
    /// Transformer variants: the attention each map cell received (mean
    /// over heads and queries, the most attended cell = 1), row-major.
    pub attention: Option<Vec<f32>>,
}

/// Chooses actions for every env.
pub struct Policy {
    kind: AgentKind,
    model: Option<Loaded>,
    envs: BTreeMap<u32, EnvState>,
    seed: u64,
    deterministic: bool,
    /// Envs `0..diagnose` keep [`Diagnostics`] (telemetry); 0: none.
    diagnose: u32,
    diagnostics: BTreeMap<u32, Diagnostics>,
}

/// The action distribution of `logits` and, when the model gave attention
/// `[rows, heads, T, T]`, row `r`'s attention per map cell.
fn diagnostics(
    logits: &[f32],
    attention: Option<&[f32]>,
    r: usize,
    rows: usize,
    map: Option<(usize, usize)>,
) -> Diagnostics {
    let max = logits.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let exp: Vec<f32> = logits.iter().map(|l| (l - max).exp()).collect();
    let sum: f32 = exp.iter().sum();
    let attention = attention.and_then(|att| {
        let (_, side) = map?;
        let tokens = side * side;
        let per_sample = att.len() / rows.max(1);
        let heads = per_sample / (tokens * tokens).max(1);
        let mine = att.get(r * per_sample..(r + 1) * per_sample)?;
        Some(mast_telemetry::entities::attention_per_cell(
            mine, heads, tokens,
        ))
    });
    Diagnostics {
        probabilities: [exp[0] / sum, exp[1] / sum, exp[2] / sum, exp[3] / sum],
        attention,
    }
}

impl Policy {
    pub fn new(kind: AgentKind, model: Option<Loaded>, seed: u64, deterministic: bool) -> Policy {
        Policy {
            kind,
            model,
            envs: BTreeMap::new(),
            seed,
            deterministic,
            diagnose: 0,
            diagnostics: BTreeMap::new(),
        }
    }

    /// Keeps [`Diagnostics`] for envs `0..envs` from now on (0, the
    /// default: for none, so an unobserved policy computes nothing extra).
    pub fn diagnose_envs(&mut self, envs: u32) {
        self.diagnose = envs;
    }

    /// What the model computed for env `env`'s latest answer (learned
    /// agents only).
    pub fn diagnostics(&self, env: u32) -> Option<&Diagnostics> {
        self.diagnostics.get(&env)
    }

    /// The weights version in use (0 for baselines).
    pub fn version(&self) -> u64 {
        self.model.as_ref().map_or(0, |m| m.version)
    }

    /// The serving model's interface (learned agents only).
    pub fn interface(&self) -> Option<&mast_model::features::Interface> {
        (self.kind == AgentKind::Learned)
            .then(|| self.model.as_ref().map(|m| &m.session.interface))
            .flatten()
    }

    /// Whether the agent needs maps.
    pub fn needs_map(&self) -> bool {
        self.kind == AgentKind::Learned
            && self
                .model
                .as_ref()
                .is_some_and(|m| m.session.interface.map.is_some())
    }

    /// Swaps in a new model (between batches); returns the old version.
    pub fn swap(&mut self, model: Loaded) -> u64 {
        let old = self.version();
        self.model = Some(model);
        old
    }

    fn rng(&self, h: &Header) -> Pcg64Mcg {
        Pcg64Mcg::seed_from_u64(splitmix64(
            self.seed
                ^ splitmix64(
                    h.env_id as u64 ^ splitmix64(h.episode_id ^ splitmix64(h.step as u64)),
                ),
        ))
    }

    /// One action per sample, in input order; a sample that does not fit
    /// the model is returned as an error in its place.
    pub fn act(
        &mut self,
        samples: &[(&Observation, Option<&MapMsg>)],
    ) -> Vec<Result<ActionMsg, ActError>> {
        if self.kind != AgentKind::Learned {
            return samples.iter().map(|(o, _)| Ok(self.baseline(o))).collect();
        }
        let Some(model) = self.model.as_mut() else {
            return samples
                .iter()
                .map(|_| Err(RuntimeError::Model("no model loaded".into()).into()))
                .collect();
        };
        let iface = model.session.interface.clone();
        let hidden = iface.hidden;
        let mut results: Vec<Option<Result<ActionMsg, ActError>>> =
            (0..samples.len()).map(|_| None).collect();
        let mut batch = Batch::default();
        let mut rows = Vec::new();
        for (i, (obs, map)) in samples.iter().enumerate() {
            let h = &obs.header;
            let state = self.envs.entry(h.env_id).or_insert_with(|| EnvState {
                episode_id: h.episode_id,
                h: vec![0.0; hidden],
                prev_action: NO_ACTION,
            });
            let start = h.step == 0 || state.episode_id != h.episode_id || state.h.len() != hidden;
            if start {
                *state = EnvState {
                    episode_id: h.episode_id,
                    h: vec![0.0; hidden],
                    prev_action: NO_ACTION,
                };
            }
            let mut rgbd = Vec::new();
            let mut mapv = Vec::new();
            let fed =
                features::push_rgbd(obs, &iface, &mut rgbd).and_then(|_| match (iface.map, map) {
                    (Some(_), Some(m)) => features::push_map(m, &iface, &mut mapv),
                    (Some(_), None) => {
                        Err(FeatureError("the model needs the map of this step".into()))
                    }
                    (None, _) => Ok(()),
                });
            if let Err(e) = fed {
                results[i] = Some(Err(e.into()));
                continue;
            }
            batch.rgbd.extend(rgbd);
            if iface.map.is_some() {
                batch.map.get_or_insert_with(Vec::new).extend(mapv);
            }
            batch.goal.extend(features::goal(obs));
            batch.prev_action.push(state.prev_action);
            batch.h0.extend(&state.h);
            batch.not_done.push(if start { 0.0 } else { 1.0 });
            rows.push(i);
        }
        batch.batch = rows.len();
        if !rows.is_empty() {
            let version = model.version;
            match model.session.run(&batch) {
                Ok(out) => {
                    for (r, &i) in rows.iter().enumerate() {
                        let obs = samples[i].0;
                        let logits = &out.logits[4 * r..4 * r + 4];
                        let mut rng = Pcg64Mcg::seed_from_u64(0);
                        if !self.deterministic {
                            rng = self.rng(&obs.header);
                        }
                        let (a, log_prob) = choose(logits, self.deterministic, &mut rng);
                        if obs.header.env_id < self.diagnose {
                            let diag = diagnostics(
                                logits,
                                out.attention.as_deref(),
                                r,
                                rows.len(),
                                iface.map,
                            );
                            self.diagnostics.insert(obs.header.env_id, diag);
                        }
                        let started_from = batch.h0[r * hidden..(r + 1) * hidden].to_vec();
                        let state_from = if batch.not_done[r] == 0.0 {
                            vec![0.0; hidden]
                        } else {
                            started_from
                        };
                        let state = self
                            .envs
                            .get_mut(&obs.header.env_id)
                            .expect("inserted above");
                        state.h = out.h1[r * hidden..(r + 1) * hidden].to_vec();
                        state.prev_action = a as i64;
                        results[i] = Some(Ok(ActionMsg {
                            header: obs.header.clone(),
                            action: a,
                            behaviour: Some(BehaviourInfo {
                                weights_version: version,
                                log_prob,
                                value: out.value[r],
                                recurrent_state: Tensor::from_f32(vec![hidden as u32], &state_from),
                            }),
                        }));
                    }
                }
                Err(e) => {
                    for &i in &rows {
                        results[i] = Some(Err(ActError::Runtime(e.clone())));
                    }
                }
            }
        }
        results
            .into_iter()
            .map(|r| r.expect("every sample answered"))
            .collect()
    }

    fn baseline(&self, obs: &Observation) -> ActionMsg {
        let a = match self.kind {
            AgentKind::Random => self.rng(&obs.header).random_range(0..4u8),
            AgentKind::ForwardOnly => Action::MoveForward as u8,
            _ => {
                // Habitat's goal follower, from the GPS+compass reading.
                let turn = 10f32.to_radians();
                if obs.goal.distance < 0.2 {
                    Action::Stop as u8
                } else if obs.goal.angle > turn / 2.0 {
                    Action::TurnLeft as u8
                } else if obs.goal.angle < -turn / 2.0 {
                    Action::TurnRight as u8
                } else {
                    Action::MoveForward as u8
                }
            }
        };
        ActionMsg {
            header: obs.header.clone(),
            action: a,
            behaviour: None,
        }
    }
}

/// Samples (or takes the argmax of) `logits`; returns the action and its
/// log-probability.
pub fn choose(logits: &[f32], deterministic: bool, rng: &mut Pcg64Mcg) -> (u8, f32) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let exp: Vec<f64> = logits.iter().map(|&l| ((l - max) as f64).exp()).collect();
    let sum: f64 = exp.iter().sum();
    let a = if deterministic {
        (0..logits.len())
            .max_by(|&i, &j| logits[i].total_cmp(&logits[j]).then(j.cmp(&i)))
            .unwrap_or(0)
    } else {
        let u: f64 = rng.random_range(0.0..1.0) * sum;
        let mut acc = 0.0;
        let mut pick = logits.len() - 1;
        for (i, e) in exp.iter().enumerate() {
            acc += e;
            if u < acc {
                pick = i;
                break;
            }
        }
        pick
    };
    (a as u8, ((exp[a] / sum).ln()) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_msgs::{CameraInfo, EpisodeRef, PolarGoal, Pose, RewardTerms};

    fn obs(distance: f32, angle: f32) -> Observation {
        let t = |c| Tensor::from_u8(vec![1, 1, c], vec![0; c as usize]);
        Observation {
            header: Header::new("r", 0, 0, 3),
            episode: EpisodeRef {
                split: "val".into(),
                house: 0,
                index: 0,
            },
            rgb: t(3),
            depth: Tensor::from_f32(vec![1, 1, 1], &[1.0]),
            semantic: t(1),
            camera: CameraInfo {
                width: 1,
                height: 1,
                fx: 1.0,
                fy: 1.0,
                cx: 0.5,
                cy: 0.5,
                mount_height: 1.25,
                max_depth: 10.0,
            },
            pose: Pose {
                position: [0.0; 3],
                yaw: 0.0,
            },
            goal: PolarGoal { distance, angle },
            reward: RewardTerms::default(),
            collided: false,
            done: false,
            metrics: None,
        }
    }

    #[test]
    fn baselines_act_as_documented() {
        let mut gf = Policy::new(AgentKind::GoalFollower, None, 0, false);
        let act =
            |p: &mut Policy, o: &Observation| p.act(&[(o, None)]).pop().unwrap().unwrap().action;
        assert_eq!(act(&mut gf, &obs(3.0, 0.0)), Action::MoveForward as u8);
        assert_eq!(act(&mut gf, &obs(3.0, 0.5)), Action::TurnLeft as u8);
        assert_eq!(act(&mut gf, &obs(3.0, -0.5)), Action::TurnRight as u8);
        assert_eq!(act(&mut gf, &obs(0.1, 2.0)), Action::Stop as u8);
        let mut fwd = Policy::new(AgentKind::ForwardOnly, None, 0, false);
        assert_eq!(act(&mut fwd, &obs(0.1, 2.0)), Action::MoveForward as u8);
        // Random: every action appears, and a step's draw is reproducible.
        let mut rnd = Policy::new(AgentKind::Random, None, 5, false);
        let mut seen = [0; 4];
        for step in 0..200 {
            let mut o = obs(3.0, 0.0);
            o.header.step = step;
            let a = act(&mut rnd, &o);
            assert_eq!(
                a,
                act(&mut Policy::new(AgentKind::Random, None, 5, false), &o)
            );
            seen[a as usize] += 1;
        }
        assert!(seen.iter().all(|&n| n > 20), "{seen:?}");
        assert!(rnd.act(&[(&obs(1.0, 0.0), None)])[0]
            .as_ref()
            .unwrap()
            .behaviour
            .is_none());
    }

    #[test]
    fn sampling_follows_the_softmax_and_argmax_is_deterministic() {
        let logits = [0.0f32, 1.0, 2.0, -1.0];
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let mut counts = [0usize; 4];
        for _ in 0..20_000 {
            counts[choose(&logits, false, &mut rng).0 as usize] += 1;
        }
        let z: f64 = logits.iter().map(|&l| (l as f64).exp()).sum();
        for k in 0..4 {
            let p = (logits[k] as f64).exp() / z;
            assert!(
                (counts[k] as f64 / 20_000.0 - p).abs() < 0.015,
                "action {k}: {counts:?}"
            );
        }
        let (a, lp) = choose(&logits, true, &mut rng);
        assert_eq!(a, 2);
        assert!((lp as f64 - (2.0f64.exp() / z).ln()).abs() < 1e-5);
    }
}
