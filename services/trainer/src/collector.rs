//! From bus messages to rollouts: each env's observations, maps and actions
//! are joined by (episode, step) into transitions, transitions into
//! sequences of `T` steps, and one sequence per env into a [`Rollout`].
//!
//! Transition `(e, t)` of an env needs the observation at `t` (what the
//! policy saw), the action at `t` (with the behaviour info: log-probability,
//! and the recurrent state it started from), and the observation at `t+1`
//! (the reward terms and the episode end of that action). Map variants also
//! need the maps at `t` and `t+1`; the exploration reward reads the newly
//! revealed share of map `t+1`. Messages may arrive in any order; a
//! transition is taken once all its parts are here, in step order.
//!
//! Which envs: in the synchronous mode exactly `0..envs`, one sequence of
//! each per rollout. Otherwise ([`Collector::learn_from_any_envs`]) every
//! env id that publishes is collected, a rollout takes one sequence of
//! each env collected, however many there are now, and an env that has
//! been silent for a while (its sim died) is retired, its unfinished
//! sequence dropped and counted ([`Collector::retire_silent`]).
//!
//! A sequence starts at an episode's first step, or mid-episode where the
//! previous action is known (after the trainer starts late), so the GRU's
//! input is always right. Actions without behaviour info (baseline agents)
//! cannot be learned from: the env waits for its next episode.

use crate::network::NetInputs;
use crate::ppo::Rollout;
use mast_model::features::{self, Interface};
use mast_model::NO_ACTION;
use mast_msgs::{ActionMsg, EpisodeMetrics, MapMsg, Observation, RewardTerms};
use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};
use tch::{Device, Tensor};

/// How a variant's reward is made from the published terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RewardSpec {
    /// Add the exploration reward (every variant but `rgbd`, as in the paper).
    pub exploration: bool,
    /// Its weight: reward += coef × share of the map's cells newly revealed.
    pub exploration_coef: f32,
}

impl RewardSpec {
    /// The reward of one transition: the PointNav terms, plus the share of
    /// the egocentric map newly revealed (paper §IV, "an auxiliary reward
    /// equal to the percentage of map tiles that have been revealed").
    pub fn reward(&self, terms: &RewardTerms, newly_revealed_share: f32) -> f32 {
        // The sim's own sum (`RewardTerms::total`), so a new term counts here too.
        let base = terms.total();
        if self.exploration {
            base + self.exploration_coef * newly_revealed_share
        } else {
            base
        }
    }
}

type Key = (u64, u32);

/// Observations this many steps past a transition that still lacks a part
/// mean the part was lost (the sim moved on): the env's unfinished sequence
/// is dropped and collection restarts.
const GAP_STEPS: usize = 3;

/// Messages an env keeps per kind while no transition can start.
const WAITING_KEEP: usize = 64;

/// Finished sequences an env keeps for the next update. While the learner
/// is busy the envs go on; a newer sequence replaces the one waiting, so
/// each update learns from the freshest data (a policy at most an update
/// or two behind) and memory stays bounded however much faster the sim is
/// than the learner. What is replaced is counted (`backlog-steps-dropped`).
const MAX_READY: usize = 1;

struct ObsPart {
    rgbd: Vec<f32>,
    goal: [f32; 3],
    reward: RewardTerms,
    done: bool,
}

struct MapPart {
    input: Option<Vec<f32>>,
    newly_share: f32,
}

struct ActPart {
    action: i64,
    log_prob: f32,
    h0: Vec<f32>,
    weights_version: u64,
}

/// One transition, encoded.
struct Step {
    rgbd: Vec<f32>,
    map: Option<Vec<f32>>,
    goal: [f32; 3],
    prev_action: i64,
    not_done: f32,
    action: i64,
    log_prob: f32,
    reward: f32,
    done: bool,
    weights_version: u64,
}

/// A row with no action: the observation after a sequence's last step.
struct Row {
    rgbd: Vec<f32>,
    map: Option<Vec<f32>>,
    goal: [f32; 3],
    prev_action: i64,
    not_done: f32,
}

struct Sequence {
    steps: Vec<Step>,
    h0: Vec<f32>,
    bootstrap: Row,
}

/// Where an env's next transition starts.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Cursor {
    /// Not started: the first step-0 observation (or one whose previous
    /// action is known) starts it.
    Waiting,
    /// The next transition is this key, with this previous action.
    At(Key, i64),
    /// An episode just ended: the next episode after this one's first step.
    NextEpisode(u64),
}

#[derive(Default)]
struct EnvQueue {
    obs: BTreeMap<Key, ObsPart>,
    maps: BTreeMap<Key, MapPart>,
    acts: BTreeMap<Key, ActPart>,
    /// Actions seen, for previous-action lookups on a late start.
    last_actions: BTreeMap<Key, i64>,
    cursor: Option<Cursor>,
    /// The newest observation's key: a step-0 observation before it means
    /// the sim restarted and numbers its episodes from 0 again.
    latest: Option<Key>,
    steps: Vec<Step>,
    h0: Option<Vec<f32>>,
    ready: VecDeque<Sequence>,
    /// When the env's last observation arrived.
    last_seen: Option<Instant>,
}

/// The largest env id collected from (sims claim ids below it).
const MAX_ENV_ID: u32 = 16_384;

/// A finished episode, for progress and logs.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeDone {
    pub env_id: u32,
    pub metrics: EpisodeMetrics,
    /// Sum of the variant's rewards over the episode's transitions the
    /// trainer took (0 for episodes it joined late).
    pub reward: f32,
}

/// Joins messages into rollouts of `envs` × `steps`.
pub struct Collector {
    iface: Interface,
    reward: RewardSpec,
    envs: usize,
    steps: usize,
    queues: BTreeMap<u32, EnvQueue>,
    returns: BTreeMap<u32, f32>,
    /// Messages that could not be used, by reason.
    pub skipped: BTreeMap<&'static str, u64>,
    /// Transitions taken so far.
    pub transitions: u64,
    /// Sync mode: a sequence holds one model's actions only.
    one_model: bool,
    /// Collect every env that publishes, not `0..envs`.
    any_envs: bool,
}

/// A message the collector cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct Unusable(pub String);

impl Collector {
    pub fn new(iface: Interface, reward: RewardSpec, envs: usize, steps: usize) -> Collector {
        Collector {
            iface,
            reward,
            envs,
            steps,
            queues: BTreeMap::new(),
            returns: BTreeMap::new(),
            skipped: BTreeMap::new(),
            transitions: 0,
            one_model: false,
            any_envs: false,
        }
    }

    /// Collects from every env id that publishes (below 16 384), not just
    /// `0..envs`; a rollout holds one sequence of each env collected (see
    /// the module doc). What the asynchronous trainer does: sim replicas
    /// may come and go.
    pub fn learn_from_any_envs(mut self) -> Collector {
        self.any_envs = true;
        self
    }

    /// Retires every env whose last observation is older than `silence` at
    /// `now` (its sim died or was cut off): its unfinished steps and
    /// finished sequences are dropped, counted as `retired-steps-dropped`.
    /// Returns the envs retired. Only in [`Collector::learn_from_any_envs`]
    /// mode; an env that publishes again is collected afresh.
    pub fn retire_silent(&mut self, now: Instant, silence: Duration) -> Vec<u32> {
        if !self.any_envs {
            return Vec::new();
        }
        let gone: Vec<u32> = self
            .queues
            .iter()
            .filter(|(_, q)| q.last_seen.is_some_and(|t| now.duration_since(t) > silence))
            .map(|(&e, _)| e)
            .collect();
        for e in &gone {
            let q = self.queues.remove(e).expect("listed");
            let dropped = q.steps.len() + q.ready.iter().map(|s| s.steps.len()).sum::<usize>();
            *self.skipped.entry("retired-envs").or_default() += 1;
            *self.skipped.entry("retired-steps-dropped").or_default() += dropped as u64;
            self.returns.remove(e);
            tracing::info!(
                "env {e}: silent for {:.1} s, retired ({dropped} steps dropped)",
                silence.as_secs_f32()
            );
        }
        gone
    }

    /// The env ids a rollout takes a sequence of now.
    fn rollout_envs(&self) -> Vec<u32> {
        if self.any_envs {
            self.queues.keys().copied().collect()
        } else {
            (0..self.envs as u32).collect()
        }
    }

    /// For the synchronous mode (`trainer.sync`): a sequence holds the
    /// actions of one weights version. A transition of another version than
    /// its sequence's first drops the unfinished sequence (counted as
    /// `version-boundary-steps-dropped`) and starts a new one. With nothing
    /// lost this never happens: the policy serves each model for exactly
    /// one rollout.
    pub fn one_model_per_sequence(mut self) -> Collector {
        self.one_model = true;
        self
    }

    /// Whether maps are needed at all.
    pub fn needs_maps(&self) -> bool {
        self.iface.map.is_some() || self.reward.exploration
    }

    fn env(&mut self, env: u32) -> Result<&mut EnvQueue, Unusable> {
        if self.any_envs {
            if env >= MAX_ENV_ID {
                *self.skipped.entry("env-out-of-range").or_default() += 1;
                return Err(Unusable(format!("env {env} is not below {MAX_ENV_ID}")));
            }
            // A queue a map or an action opens is retired too if no
            // observation ever follows (a late message of a retired env).
            let q = self.queues.entry(env).or_default();
            q.last_seen.get_or_insert_with(Instant::now);
            return Ok(q);
        }
        if env as usize >= self.envs {
            *self.skipped.entry("env-out-of-range").or_default() += 1;
            return Err(Unusable(format!(
                "env {env} is outside the {} envs the trainer collects (trainer.envs)",
                self.envs
            )));
        }
        Ok(self.queues.entry(env).or_default())
    }

    /// Takes an observation; returns the finished episode if it ends one.
    pub fn observation(&mut self, obs: &Observation) -> Result<Option<EpisodeDone>, Unusable> {
        let mut rgbd = Vec::new();
        features::push_rgbd(obs, &self.iface, &mut rgbd).map_err(|e| Unusable(e.to_string()))?;
        let h = &obs.header;
        let key = (h.episode_id, h.step);
        let q = self.env(h.env_id)?;
        let restarted = match q.latest {
            Some(before) if h.step == 0 && key < before => {
                // A restarted sim (docs/protocol.md: step 0 of any other
                // episode starts a new one). Its episode ids may repeat old
                // ones, so the old numbering's messages go, and with them
                // the unfinished sequence; only the new episode's first
                // steps stay (its map or action may have come first).
                let dropped = q.steps.len() as u64;
                q.steps.clear();
                q.h0 = None;
                q.cursor = Some(Cursor::Waiting);
                q.latest = None;
                q.obs.clear();
                q.last_actions.clear();
                let fresh = |k: &Key| k.0 == key.0 && k.1 <= GAP_STEPS as u32;
                q.maps.retain(|k, _| fresh(k));
                q.acts.retain(|k, _| fresh(k));
                Some((before, dropped))
            }
            _ => None,
        };
        if let Some((before, dropped)) = restarted {
            *self.skipped.entry("sim-restart").or_default() += 1;
            *self.skipped.entry("sim-restart-steps-dropped").or_default() += dropped;
            self.returns.remove(&h.env_id);
            tracing::info!(
                "env {}: episode {} step 0 after episode {} step {}: the sim restarted; {dropped} unfinished steps dropped",
                h.env_id, h.episode_id, before.0, before.1
            );
        }
        let q = self.queues.get_mut(&h.env_id).expect("env queue");
        q.latest = q.latest.max(Some(key));
        q.last_seen = Some(Instant::now());
        q.obs.insert(
            (h.episode_id, h.step),
            ObsPart {
                rgbd,
                goal: features::goal(obs),
                reward: obs.reward,
                done: obs.done,
            },
        );
        self.advance(h.env_id);
        Ok(obs.metrics.filter(|_| obs.done).map(|metrics| EpisodeDone {
            env_id: h.env_id,
            metrics,
            reward: self.returns.remove(&h.env_id).unwrap_or(0.0),
        }))
    }

    /// Takes a map.
    pub fn map(&mut self, map: &MapMsg) -> Result<(), Unusable> {
        if !self.needs_maps() {
            return Ok(());
        }
        let input = if self.iface.map.is_some() {
            let mut v = Vec::new();
            features::push_map(map, &self.iface, &mut v).map_err(|e| Unusable(e.to_string()))?;
            Some(v)
        } else {
            None
        };
        let side = map.semantic.shape.first().copied().unwrap_or(0) as f32;
        let newly_share = if side > 0.0 {
            map.coverage.newly_revealed as f32 / (side * side)
        } else {
            0.0
        };
        let h = &map.header;
        let q = self.env(h.env_id)?;
        q.maps
            .insert((h.episode_id, h.step), MapPart { input, newly_share });
        self.advance(h.env_id);
        Ok(())
    }

    /// Takes an action.
    pub fn action(&mut self, a: &ActionMsg) -> Result<(), Unusable> {
        let h = &a.header;
        let Some(b) = &a.behaviour else {
            *self.skipped.entry("no-behaviour").or_default() += 1;
            return Err(Unusable(format!(
                "env {} step {}: the action has no behaviour info (a baseline agent?); nothing to learn from",
                h.env_id, h.step
            )));
        };
        let h0 = b
            .recurrent_state
            .to_f32()
            .map_err(|e| Unusable(e.to_string()))?;
        if h0.len() != self.iface.hidden || !b.log_prob.is_finite() {
            return Err(Unusable(format!(
                "env {} step {}: recurrent state of {} values (the network's is {}) or a non-finite log-probability",
                h.env_id,
                h.step,
                h0.len(),
                self.iface.hidden
            )));
        }
        let key = (h.episode_id, h.step);
        let q = self.env(h.env_id)?;
        if let Some(&first) = q.last_actions.get(&key) {
            // A second answer to one observation: the bus delivered one
            // twice, or the env was routed to another policy replica
            // while the first one's answer was on its way (a healed
            // partition, tests/hosts.rs). The sim steps with whichever
            // reaches it first, which this cannot see: the first here is
            // kept (a cut-off host's late answer reaches both last), and
            // an answer that differs from it is counted apart.
            let kind = if first == a.action as i64 {
                "action-twice"
            } else {
                "action-conflict"
            };
            *self.skipped.entry(kind).or_default() += 1;
            return Ok(());
        }
        q.last_actions.insert(key, a.action as i64);
        q.acts.insert(
            key,
            ActPart {
                action: a.action as i64,
                log_prob: b.log_prob,
                h0,
                weights_version: b.weights_version,
            },
        );
        self.advance(h.env_id);
        Ok(())
    }

    /// Takes every transition of `env` whose parts are all here.
    fn advance(&mut self, env: u32) {
        let needs_map_input = self.iface.map.is_some();
        let needs_next_map = self.needs_maps();
        let (steps_per_seq, reward, one_model) = (self.steps, self.reward, self.one_model);
        let q = self.queues.get_mut(&env).expect("env queue");
        loop {
            // Where does the next transition start?
            let cursor = q.cursor.unwrap_or(Cursor::Waiting);
            let (key, prev) = match cursor {
                Cursor::At(k, p) => (k, p),
                Cursor::Waiting => {
                    let start = q.obs.iter().find_map(|(&(ep, st), o)| {
                        if o.done {
                            return None;
                        }
                        if st == 0 {
                            Some(((ep, st), NO_ACTION))
                        } else {
                            q.last_actions.get(&(ep, st - 1)).map(|&a| ((ep, st), a))
                        }
                    });
                    match start {
                        Some(s) => s,
                        None => {
                            // Nothing to start from yet (e.g. a baseline
                            // agent acts): keep only recent messages.
                            while q.obs.len() > WAITING_KEEP {
                                q.obs.pop_first();
                            }
                            while q.acts.len() > WAITING_KEEP {
                                q.acts.pop_first();
                            }
                            while q.maps.len() > WAITING_KEEP {
                                q.maps.pop_first();
                            }
                            while q.last_actions.len() > WAITING_KEEP {
                                q.last_actions.pop_first();
                            }
                            return;
                        }
                    }
                }
                Cursor::NextEpisode(ep) => match q.obs.keys().find(|&&(e, st)| e > ep && st == 0) {
                    Some(&k) => (k, NO_ACTION),
                    None => return,
                },
            };
            q.cursor = Some(Cursor::At(key, prev));
            let next = (key.0, key.1 + 1);
            let ready = q.obs.contains_key(&key)
                && q.acts.contains_key(&key)
                && q.obs.contains_key(&next)
                && (!needs_map_input || q.maps.contains_key(&key))
                && (!needs_next_map || q.maps.contains_key(&next));
            if !ready {
                // The sim only moves past step t+1 once action t+1 was sent,
                // so later observations mean a part of this transition was
                // lost on the way: drop the unfinished sequence, start again.
                let later = q.obs.range((next.0, next.1.saturating_add(1))..).count();
                if later < GAP_STEPS {
                    return;
                }
                *self.skipped.entry("gap").or_default() += 1;
                *self.skipped.entry("gap-steps-dropped").or_default() += q.steps.len() as u64;
                q.steps.clear();
                q.h0 = None;
                q.cursor = Some(Cursor::Waiting);
                q.obs.retain(|&k, _| k > key);
                q.maps.retain(|&k, _| k > key);
                q.acts.retain(|&k, _| k > key);
                continue;
            }
            let o = q.obs.remove(&key).expect("checked");
            let a = q.acts.remove(&key).expect("checked");
            let m = q.maps.remove(&key);
            let next_obs = &q.obs[&next];
            let next_map = q.maps.get(&next);
            let r = reward.reward(&next_obs.reward, next_map.map_or(0.0, |m| m.newly_share));
            *self.returns.entry(env).or_default() += r;
            if one_model
                && q.steps
                    .first()
                    .is_some_and(|s| s.weights_version != a.weights_version)
            {
                *self
                    .skipped
                    .entry("version-boundary-steps-dropped")
                    .or_default() += q.steps.len() as u64;
                q.steps.clear();
            }
            if q.steps.is_empty() {
                q.h0 = Some(a.h0.clone());
            }
            q.steps.push(Step {
                rgbd: o.rgbd,
                map: m.and_then(|m| m.input),
                goal: o.goal,
                prev_action: prev,
                not_done: if key.1 == 0 { 0.0 } else { 1.0 },
                action: a.action,
                log_prob: a.log_prob,
                reward: r,
                done: next_obs.done,
                weights_version: a.weights_version,
            });
            self.transitions += 1;
            q.cursor = Some(if next_obs.done {
                Cursor::NextEpisode(key.0)
            } else {
                Cursor::At(next, a.action)
            });
            if q.steps.len() == steps_per_seq {
                let bootstrap = Row {
                    rgbd: next_obs.rgbd.clone(),
                    map: next_map.and_then(|m| m.input.clone()),
                    goal: next_obs.goal,
                    prev_action: a.action,
                    not_done: 1.0,
                };
                q.ready.push_back(Sequence {
                    steps: std::mem::take(&mut q.steps),
                    h0: q.h0.take().expect("set at the first step"),
                    bootstrap,
                });
                while q.ready.len() > MAX_READY {
                    let stale = q.ready.pop_front().expect("non-empty");
                    *self.skipped.entry("backlog-steps-dropped").or_default() +=
                        stale.steps.len() as u64;
                }
            }
            // Forget what can no longer be used.
            q.obs.retain(|&k, _| k > key);
            q.maps.retain(|&k, _| k > key);
            q.acts.retain(|&k, _| k > key);
            q.last_actions.retain(|&k, _| k >= key);
        }
    }

    /// Whether every env has an episode's first observation here (or is
    /// collecting already): a policy that acts from now on has every
    /// transition taken from its first action. Sync mode publishes the
    /// first model only then.
    pub fn every_env_at_a_start(&self) -> bool {
        (0..self.envs as u32).all(|e| {
            self.queues.get(&e).is_some_and(|q| {
                matches!(q.cursor, Some(Cursor::At(..)))
                    || q.obs.iter().any(|(&(_, st), o)| st == 0 && !o.done)
            })
        })
    }

    /// Whether every env has a sequence ready.
    pub fn rollout_ready(&self) -> bool {
        let envs = self.rollout_envs();
        !envs.is_empty()
            && envs
                .iter()
                .all(|e| self.queues.get(e).is_some_and(|q| !q.ready.is_empty()))
    }

    /// Steps collected for the next rollout, and the steps it needs (for
    /// "waiting" messages).
    pub fn progress(&self) -> (usize, usize) {
        let envs = self.rollout_envs();
        let have: usize = envs
            .iter()
            .map(|e| {
                self.queues.get(e).map_or(0, |q| {
                    if q.ready.is_empty() {
                        q.steps.len()
                    } else {
                        self.steps
                    }
                })
            })
            .sum();
        (have, envs.len().max(1) * self.steps)
    }

    /// The next rollout (one sequence from each env), if every env has one.
    pub fn take_rollout(&mut self, device: Device) -> Option<Rollout> {
        if !self.rollout_ready() {
            return None;
        }
        let seqs: Vec<Sequence> = self
            .rollout_envs()
            .into_iter()
            .map(|e| {
                self.queues
                    .get_mut(&e)
                    .and_then(|q| q.ready.pop_front())
                    .expect("checked ready")
            })
            .collect();
        Some(build_rollout(&self.iface, &seqs, self.steps, device))
    }
}

fn build_rollout(iface: &Interface, seqs: &[Sequence], steps: usize, device: Device) -> Rollout {
    let b = seqs.len();
    let img = iface.image_size as i64;
    let rows = (steps + 1) * b;
    let mut rgbd = Vec::with_capacity(rows * 4 * (img * img) as usize);
    let mut map = iface.map.map(|_| Vec::new());
    let mut goal = Vec::with_capacity(rows * 3);
    let mut prev = Vec::with_capacity(rows);
    let mut not_done = Vec::with_capacity(rows);
    let mut push = |r: (&[f32], Option<&Vec<f32>>, &[f32; 3], i64, f32)| {
        rgbd.extend_from_slice(r.0);
        if let (Some(all), Some(m)) = (map.as_mut(), r.1) {
            all.extend_from_slice(m);
        }
        goal.extend_from_slice(r.2);
        prev.push(r.3);
        not_done.push(r.4);
    };
    let (mut actions, mut log_probs, mut rewards, mut dones) = (vec![], vec![], vec![], vec![]);
    for t in 0..=steps {
        for s in seqs {
            if t < steps {
                let st = &s.steps[t];
                push((
                    &st.rgbd,
                    st.map.as_ref(),
                    &st.goal,
                    st.prev_action,
                    st.not_done,
                ));
                actions.push(st.action);
                log_probs.push(st.log_prob);
                rewards.push(st.reward);
                dones.push(st.done);
            } else {
                let r = &s.bootstrap;
                push((&r.rgbd, r.map.as_ref(), &r.goal, r.prev_action, r.not_done));
            }
        }
    }
    let n = rows as i64;
    let h0: Vec<f32> = seqs.iter().flat_map(|s| s.h0.iter().copied()).collect();
    let t = |v: &[f32], shape: &[i64]| Tensor::from_slice(v).reshape(shape).to_device(device);
    Rollout {
        steps,
        envs: b,
        inputs: NetInputs {
            rgbd: t(&rgbd, &[n, 4, img, img]),
            map: map.map(|m| {
                let (c, s) = iface.map.expect("map variant");
                t(&m, &[n, c as i64, s as i64, s as i64])
            }),
            goal: t(&goal, &[n, 3]),
            prev_action: Tensor::from_slice(&prev).to_device(device),
        },
        not_done: t(&not_done, &[n]),
        h0: t(&h0, &[b as i64, iface.hidden as i64]),
        actions: Tensor::from_slice(&actions).to_device(device),
        behaviour_log_prob: t(&log_probs, &[(steps * b) as i64]),
        rewards,
        dones,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_model::{ModelConfig, Preset, Variant};
    use mast_msgs::{
        BehaviourInfo, CameraInfo, Coverage, EpisodeRef, Header, PolarGoal, Pose, Tensor as Wire,
    };

    const S: u32 = 64;

    fn obs(env: u32, ep: u64, step: u32, progress: f32, done: bool) -> Observation {
        let n = (S * S) as usize;
        Observation {
            header: Header::new("r", env, ep, step),
            episode: EpisodeRef {
                split: "train".into(),
                house: 0,
                index: ep as u32,
            },
            rgb: Wire::from_u8(vec![S, S, 3], vec![step as u8; 3 * n]),
            depth: Wire::from_f32(vec![S, S, 1], &vec![1.0; n]),
            semantic: Wire::from_u8(vec![S, S, 1], vec![0; n]),
            camera: CameraInfo {
                width: S,
                height: S,
                fx: 32.0,
                fy: 32.0,
                cx: 32.0,
                cy: 32.0,
                mount_height: 0.88,
                max_depth: 10.0,
            },
            pose: Pose {
                position: [0.0; 3],
                yaw: 0.0,
            },
            goal: PolarGoal {
                distance: 2.0 - step as f32 * 0.1,
                angle: 0.0,
            },
            reward: RewardTerms {
                progress,
                slack: if step == 0 { 0.0 } else { -0.01 },
                success: if done { 2.5 } else { 0.0 },
                collision: 0.0,
            },
            collided: false,
            done,
            metrics: done.then_some(EpisodeMetrics {
                success: true,
                spl: 0.5,
                soft_spl: 0.5,
                distance_to_goal: 0.1,
                geodesic_distance: 2.0,
                path_length: 4.0,
                steps: step,
                collisions: 0,
            }),
        }
    }

    fn act(env: u32, ep: u64, step: u32, action: u8, hidden: usize) -> ActionMsg {
        ActionMsg {
            header: Header::new("r", env, ep, step),
            action,
            behaviour: Some(BehaviourInfo {
                weights_version: 0,
                log_prob: -1.0 - step as f32,
                value: 0.0,
                recurrent_state: Wire::from_f32(vec![1, hidden as u32], &vec![step as f32; hidden]),
            }),
        }
    }

    fn map(env: u32, ep: u64, step: u32, newly: u32) -> MapMsg {
        let side = 8u32;
        let cells = (side * side) as usize;
        MapMsg {
            header: Header::new("r", env, ep, step),
            episode: EpisodeRef {
                split: "train".into(),
                house: 0,
                index: 0,
            },
            cell_size: 0.25,
            semantic: Wire::from_u64(vec![side, side], &vec![1u64 << 3; cells]),
            occupancy: Wire::from_u8(vec![side, side], vec![1; cells]),
            coverage: Coverage {
                revealed: newly,
                newly_revealed: newly,
                revealed_area: 0.0,
            },
        }
    }

    fn collector(variant: Variant, steps: usize) -> (Collector, usize) {
        let cfg = ModelConfig::preset(variant, Preset::Cpu);
        let iface = Interface::of(&cfg);
        let hidden = iface.hidden;
        (
            Collector::new(
                iface,
                RewardSpec {
                    exploration: variant != Variant::Rgbd,
                    exploration_coef: 1.0,
                },
                1,
                steps,
            ),
            hidden,
        )
    }

    /// The training reward is the sim's own sum of its terms
    /// (`RewardTerms::total`), plus the exploration term.
    #[test]
    fn the_reward_is_the_sims_total_plus_exploration() {
        let terms = RewardTerms {
            progress: 0.125,
            slack: -0.01,
            success: 2.5,
            collision: -1e-4,
        };
        let plain = RewardSpec {
            exploration: false,
            exploration_coef: 0.5,
        };
        assert_eq!(plain.reward(&terms, 0.25), terms.total());
        let explore = RewardSpec {
            exploration: true,
            ..plain
        };
        assert_eq!(explore.reward(&terms, 0.25), terms.total() + 0.5 * 0.25);
    }

    #[test]
    fn transitions_join_in_any_order_with_rewards_masks_and_previous_actions() {
        let (mut c, hidden) = collector(Variant::Rgbd, 4);
        // Episode 0: steps 0..=2 then done at 3; episode 1 starts.
        // After the first observation, messages arrive out of order:
        // actions before observations, observations backwards.
        c.observation(&obs(0, 0, 0, 0.0, false)).unwrap();
        for (step, a) in [(0u32, 1u8), (1, 2), (2, 1)] {
            c.action(&act(0, 0, step, a, hidden)).unwrap();
        }
        for step in [2, 1] {
            c.observation(&obs(0, 0, step, 0.25 * step as f32, false))
                .unwrap();
        }
        assert!(!c.rollout_ready());
        let end = c.observation(&obs(0, 0, 3, 0.5, true)).unwrap();
        assert_eq!(c.transitions, 3);
        let end = end.expect("episode end");
        assert!(end.metrics.success);
        // Rewards: progress of obs 1, 2, 3 plus slack, plus the success bonus.
        let want = (0.25 - 0.01) + (0.5 - 0.01) + (0.5 - 0.01 + 2.5);
        assert!((end.reward - want).abs() < 1e-5, "{}", end.reward);
        c.observation(&obs(0, 1, 0, 0.0, false)).unwrap();
        c.action(&act(0, 1, 0, 0, hidden)).unwrap();
        assert!(!c.rollout_ready(), "step 1 of episode 1 is not here yet");
        c.observation(&obs(0, 1, 1, 0.1, false)).unwrap();
        assert!(c.rollout_ready());
        let r = c.take_rollout(Device::Cpu).unwrap();
        assert_eq!((r.steps, r.envs), (4, 1));
        assert_eq!(r.dones, vec![false, false, true, false]);
        let nd = Vec::<f32>::try_from(&r.not_done).unwrap();
        // Rows: ep0 s0 (start), s1, s2, ep1 s0 (start), bootstrap ep1 s1.
        assert_eq!(nd, vec![0.0, 1.0, 1.0, 0.0, 1.0]);
        let prev = Vec::<i64>::try_from(&r.inputs.prev_action).unwrap();
        assert_eq!(prev, vec![NO_ACTION, 1, 2, NO_ACTION, 0]);
        let actions = Vec::<i64>::try_from(&r.actions).unwrap();
        assert_eq!(actions, vec![1, 2, 1, 0]);
        let lp = Vec::<f32>::try_from(&r.behaviour_log_prob).unwrap();
        assert_eq!(lp, vec![-1.0, -2.0, -3.0, -1.0]);
        // h0 is the recurrent state the first action started from (step 0: 0).
        let h0 = Vec::<f32>::try_from(&r.h0.reshape([-1])).unwrap();
        assert!(h0.iter().all(|&v| v == 0.0));
        // RGB of row k is step/255 (the fake image's value), depth 1/10.
        let px = |row: i64, ch: i64| r.inputs.rgbd.get(row).get(ch).double_value(&[0, 0]);
        assert!((px(1, 0) - 1.0 / 255.0).abs() < 1e-6);
        assert!((px(1, 3) - 0.1).abs() < 1e-6);
        assert!((r.rewards[3] - (0.1 - 0.01)).abs() < 1e-6);
    }

    #[test]
    fn a_second_answer_to_one_observation_is_counted_and_the_first_kept() {
        let (mut c, hidden) = collector(Variant::Rgbd, 2);
        c.observation(&obs(0, 0, 0, 0.0, false)).unwrap();
        c.action(&act(0, 0, 0, 1, hidden)).unwrap();
        // Another replica's answer to the same observation, and the first
        // one delivered again.
        c.action(&act(0, 0, 0, 2, hidden)).unwrap();
        c.action(&act(0, 0, 0, 1, hidden)).unwrap();
        c.observation(&obs(0, 0, 1, 0.1, false)).unwrap();
        c.action(&act(0, 0, 1, 0, hidden)).unwrap();
        c.observation(&obs(0, 0, 2, 0.2, false)).unwrap();
        assert_eq!(c.skipped.get("action-conflict"), Some(&1));
        assert_eq!(c.skipped.get("action-twice"), Some(&1));
        let r = c.take_rollout(Device::Cpu).unwrap();
        let actions = Vec::<i64>::try_from(&r.actions).unwrap();
        assert_eq!(actions, vec![1, 0], "the first answer of step 0");
        let prev = Vec::<i64>::try_from(&r.inputs.prev_action).unwrap();
        // Rows: step 0 (start), step 1, and the bootstrap row of step 2.
        assert_eq!(prev, vec![NO_ACTION, 1, 0]);
    }

    #[test]
    fn map_variants_wait_for_maps_and_add_the_exploration_reward() {
        let (mut c, hidden) = collector(Variant::Mast, 1);
        c.observation(&obs(0, 0, 0, 0.0, false)).unwrap();
        c.action(&act(0, 0, 0, 1, hidden)).unwrap();
        c.observation(&obs(0, 0, 1, 0.25, false)).unwrap();
        assert!(!c.rollout_ready(), "needs map 0 (input) and map 1 (reward)");
        c.map(&map(0, 0, 0, 100)).unwrap();
        assert!(!c.rollout_ready());
        c.map(&map(0, 0, 1, 16)).unwrap();
        let r = c.take_rollout(Device::Cpu).expect("ready");
        // 16 of 64 cells newly revealed: +0.25.
        assert!(
            (r.rewards[0] - (0.25 - 0.01 + 0.25)).abs() < 1e-6,
            "{}",
            r.rewards[0]
        );
        let m = r.inputs.map.as_ref().unwrap();
        assert_eq!(m.size(), vec![2, 42, 8, 8]);
        // Class 3 is set in every cell, nothing else.
        let sum = m.sum(tch::Kind::Float).double_value(&[]);
        assert_eq!(sum, 2.0 * 64.0);
        assert_eq!(m.get(0).get(3).double_value(&[5, 5]), 1.0);
    }

    #[test]
    fn bad_messages_are_refused_with_a_reason() {
        let (mut c, hidden) = collector(Variant::Rgbd, 2);
        let mut a = act(0, 0, 0, 1, hidden);
        a.behaviour = None;
        assert!(c.action(&a).unwrap_err().0.contains("behaviour"));
        let mut a = act(0, 0, 0, 1, hidden);
        a.behaviour.as_mut().unwrap().recurrent_state = Wire::from_f32(vec![1, 3], &[0.0; 3]);
        assert!(c.action(&a).unwrap_err().0.contains("recurrent state"));
        assert!(c
            .observation(&obs(7, 0, 0, 0.0, false))
            .unwrap_err()
            .0
            .contains("trainer.envs"));
        let mut o = obs(0, 0, 0, 0.0, false);
        o.camera.width = 32;
        assert!(c.observation(&o).is_err());
        assert_eq!(c.transitions, 0);
    }

    #[test]
    fn a_lost_message_drops_the_unfinished_sequence_and_collection_goes_on() {
        let (mut c, hidden) = collector(Variant::Rgbd, 3);
        c.observation(&obs(0, 0, 0, 0.0, false)).unwrap();
        c.action(&act(0, 0, 0, 1, hidden)).unwrap();
        c.observation(&obs(0, 0, 1, 0.0, false)).unwrap();
        assert_eq!(c.transitions, 1);
        // Action 1 is lost; the sim goes on to steps 2..=4.
        for step in 2..5 {
            c.action(&act(0, 0, step, 1, hidden)).unwrap();
            c.observation(&obs(0, 0, step + 1, 0.0, false)).unwrap();
        }
        c.observation(&obs(0, 0, 2, 0.0, false)).unwrap();
        assert_eq!(c.skipped["gap"], 1);
        assert_eq!(c.skipped["gap-steps-dropped"], 1);
        // Collection restarted at step 2 (action 1 unknown) or later: from
        // step 3, whose previous action (2) is known, three transitions.
        c.action(&act(0, 0, 5, 1, hidden)).unwrap();
        c.observation(&obs(0, 0, 6, 0.0, false)).unwrap();
        let r = c.take_rollout(Device::Cpu).expect("steps 3, 4, 5");
        assert_eq!(
            Vec::<i64>::try_from(&r.inputs.prev_action).unwrap(),
            vec![1, 1, 1, 1]
        );
        let h0 = Vec::<f32>::try_from(&r.h0.reshape([-1])).unwrap();
        assert!(
            h0.iter().all(|&v| v == 3.0),
            "the state action 3 started from"
        );
    }

    #[test]
    fn a_late_start_begins_where_the_previous_action_is_known() {
        let (mut c, hidden) = collector(Variant::Rgbd, 1);
        // The trainer joins at step 5: no step-0, but action 5 is known.
        c.action(&act(0, 3, 5, 2, hidden)).unwrap();
        c.observation(&obs(0, 3, 6, 0.0, false)).unwrap();
        c.action(&act(0, 3, 6, 3, hidden)).unwrap();
        c.observation(&obs(0, 3, 7, 0.0, false)).unwrap();
        let r = c
            .take_rollout(Device::Cpu)
            .expect("one transition from step 6");
        assert_eq!(
            Vec::<i64>::try_from(&r.inputs.prev_action).unwrap(),
            vec![2, 3]
        );
        assert_eq!(Vec::<f32>::try_from(&r.not_done).unwrap(), vec![1.0, 1.0]);
        let h0 = Vec::<f32>::try_from(&r.h0.reshape([-1])).unwrap();
        assert!(
            h0.iter().all(|&v| v == 6.0),
            "the state action 6 started from"
        );
    }

    #[test]
    fn a_restarted_sim_that_numbers_episodes_from_zero_again_is_followed() {
        let (mut c, hidden) = collector(Variant::Rgbd, 3);
        // The first sim: episode 4, steps 0..=2 (two transitions).
        c.observation(&obs(0, 4, 0, 0.0, false)).unwrap();
        for step in 0..2 {
            c.action(&act(0, 4, step, 1, hidden)).unwrap();
            c.observation(&obs(0, 4, step + 1, 0.0, false)).unwrap();
        }
        c.action(&act(0, 4, 2, 1, hidden)).unwrap();
        assert_eq!(c.transitions, 2);
        // It dies before step 3; the new one starts at episode 0 (its map
        // of step 0 would come first for map variants; the action can too).
        c.action(&act(0, 0, 0, 2, hidden)).unwrap();
        c.observation(&obs(0, 0, 0, 0.0, false)).unwrap();
        assert_eq!(c.skipped["sim-restart"], 1);
        assert_eq!(c.skipped["sim-restart-steps-dropped"], 2);
        // The new sim re-sends step 0 while it waits: no second restart.
        c.observation(&obs(0, 0, 0, 0.0, false)).unwrap();
        assert_eq!(c.skipped["sim-restart"], 1);
        for step in 1..4 {
            c.observation(&obs(0, 0, step, 0.1, false)).unwrap();
            c.action(&act(0, 0, step, 3, hidden)).unwrap();
        }
        let r = c
            .take_rollout(Device::Cpu)
            .expect("steps 0..=2 of the new episode 0");
        assert_eq!(
            Vec::<i64>::try_from(&r.inputs.prev_action).unwrap(),
            vec![NO_ACTION, 2, 3, 3]
        );
        assert_eq!(
            Vec::<f32>::try_from(&r.not_done).unwrap(),
            vec![0.0, 1.0, 1.0, 1.0]
        );
        assert_eq!(Vec::<i64>::try_from(&r.actions).unwrap(), vec![2, 3, 3]);
    }

    #[test]
    fn a_busy_learner_gets_the_newest_sequence_and_memory_stays_bounded() {
        let (mut c, hidden) = collector(Variant::Rgbd, 1);
        // Three one-step sequences finish before the learner takes one.
        c.observation(&obs(0, 0, 0, 0.0, false)).unwrap();
        for step in 0..3u32 {
            c.action(&act(0, 0, step, 1 + step as u8 % 3, hidden))
                .unwrap();
            c.observation(&obs(0, 0, step + 1, 0.0, false)).unwrap();
        }
        assert_eq!(c.transitions, 3);
        assert_eq!(c.skipped["backlog-steps-dropped"], 2);
        let r = c.take_rollout(Device::Cpu).expect("the newest sequence");
        // Step 2's action (3), not step 0's.
        assert_eq!(Vec::<i64>::try_from(&r.actions).unwrap(), vec![3]);
        assert!(c.take_rollout(Device::Cpu).is_none(), "nothing older kept");
    }

    #[test]
    fn in_sync_mode_a_sequence_holds_one_models_actions() {
        let (c, hidden) = collector(Variant::Rgbd, 3);
        let mut c = c.one_model_per_sequence();
        let versioned = |step: u32, version: u64| {
            let mut a = act(0, 0, step, 1, hidden);
            a.behaviour.as_mut().unwrap().weights_version = version;
            a
        };
        // Two actions of version 0 (a rollout cut short: a lost message),
        // then version 1's: the unfinished version-0 sequence goes.
        c.observation(&obs(0, 0, 0, 0.0, false)).unwrap();
        for (step, version) in [(0, 0), (1, 0), (2, 1), (3, 1)] {
            c.action(&versioned(step, version)).unwrap();
            c.observation(&obs(0, 0, step + 1, 0.0, false)).unwrap();
        }
        assert_eq!(c.skipped["version-boundary-steps-dropped"], 2);
        assert!(!c.rollout_ready(), "version 1 has 2 of 3 steps");
        c.action(&versioned(4, 1)).unwrap();
        c.observation(&obs(0, 0, 5, 0.0, false)).unwrap();
        let r = c
            .take_rollout(Device::Cpu)
            .expect("version 1's three steps");
        assert_eq!(
            Vec::<f32>::try_from(&r.behaviour_log_prob.reshape([-1])).unwrap(),
            vec![-3.0, -4.0, -5.0]
        );
        // Without the mode the same messages make one mixed sequence.
        let (mut mixed, _) = collector(Variant::Rgbd, 3);
        mixed.observation(&obs(0, 0, 0, 0.0, false)).unwrap();
        for (step, version) in [(0, 0), (1, 0), (2, 1)] {
            mixed.action(&versioned(step, version)).unwrap();
            mixed.observation(&obs(0, 0, step + 1, 0.0, false)).unwrap();
        }
        assert!(mixed.rollout_ready());
    }
}
