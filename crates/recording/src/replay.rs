//! Publishing a recording back onto the bus.
//!
//! - [`Pace::Rate`]: every selected message, in recorded order, spaced by its
//!   recorded log times divided by the rate (`inf`: as fast as possible).
//! - [`Pace::Lockstep`]: the recording stands in for the sim. Each env's
//!   recorded observations (re-sends removed) are published one at a time;
//!   the next goes out when an action for the pending one arrives on
//!   `{ns}/policy/{env}/action`, whatever the action is. A final observation
//!   (`done`) is followed at once by the env's recorded episode report and
//!   its next observation, as the sim does. The recording plays to its end,
//!   and actions are compared with the recorded ones where the recording
//!   has them.
//!
//! A training session's recording holds the trainer's models
//! (`{ns}/trainer/weights`). Lockstep then hands the policy each recorded
//! model when its turn comes: an observation whose recorded answer came
//! from model `v` waits until every env still playing waits too, then model
//! `v` is published and they go on. Each model so answers the steps it
//! answered in the recording. That is exact for a synchronous session
//! (`mast train --sync`: the policy holds every env until the next model
//! has loaded); an asynchronous policy may answer the first steps after a
//! publication with the model before, which a check reports as a
//! different weights version. Each env's replay ends at its last recorded
//! answer: the observations after it were held by the policy for a model
//! that never came (the run ended), and would be held again.
//!
//! With [`ReplayOptions::collect`], a lockstep replay also keeps the maps
//! and actions the services published for the replayed observations
//! ([`ReplaySummary::answers`]), for [`crate::check::compare`] to hold
//! against the recording; with [`ReplayOptions::stall_after`] it stops when
//! no answer has come for that long and lists what was still waiting.
//!
//! Queries (the sim's scene queryable) are not recorded, so an agent that
//! asks for the scene (the oracle) cannot run on a replay.

use crate::check::Answers;
use crate::{matches_any, parse_patterns, Recording, RecordingError};
use mast_msgs::{decode, ActionMsg, Header, Keys, MapMsg, Observation};
use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};
use zenoh::bytes::Encoding;

/// How a replay is paced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// Recorded timing divided by this factor (> 0; `f64::INFINITY` for no waiting).
    Rate(f64),
    /// One observation per env at a time, as the services answer.
    Lockstep,
}

/// What to replay and how.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    pub keys: Keys,
    /// Key expressions to publish; default none: every recorded topic
    /// ([`Pace::Rate`]) or the sim's topics `{ns}/sim/**` ([`Pace::Lockstep`]).
    pub topics: Vec<String>,
    pub pace: Pace,
    /// Lockstep: publish a pending observation again after this long
    /// without an answer (a service that subscribed late). Default 1 s.
    pub resend_after: Duration,
    /// Lockstep: how long to wait for a subscriber to the observations
    /// before starting anyway. Default 10 s.
    pub wait_for_subscribers: Duration,
    /// Lockstep: keep the maps and actions published in answer (for a
    /// check against the recording). Default off.
    pub collect: bool,
    /// Lockstep: stop when no answer has come for this long (a service
    /// that died or stalled); default never.
    pub stall_after: Option<Duration>,
}

impl ReplayOptions {
    pub fn new(keys: Keys, pace: Pace) -> Self {
        ReplayOptions {
            keys,
            topics: Vec::new(),
            pace,
            resend_after: Duration::from_secs(1),
            wait_for_subscribers: Duration::from_secs(10),
            collect: false,
            stall_after: None,
        }
    }
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplaySummary {
    /// Messages published (re-sends included).
    pub published: u64,
    /// Lockstep: observations answered by an action.
    pub answered: u64,
    /// Lockstep: answers equal to / different from the recorded action of
    /// the same header (answers to steps the recording has no action for
    /// count in neither).
    pub same_action: u64,
    pub other_action: u64,
    /// Lockstep: observations published again for want of an answer.
    pub resent: u64,
    /// Lockstep: recorded models (the trainer's weights) published.
    pub models: u64,
    /// Whether it stopped before the end of the recording (shutdown).
    pub interrupted: bool,
    /// Lockstep with [`ReplayOptions::collect`]: the first map and action
    /// published for each replayed observation, and each env's
    /// observations the replay meant to play.
    pub answers: Answers,
    /// Lockstep: the observations still waiting for an answer when the
    /// replay stopped early (shutdown or [`ReplayOptions::stall_after`]).
    pub unanswered: Vec<Header>,
}

/// Replays `rec` until it ends or `shutdown` resolves.
pub async fn replay(
    session: &zenoh::Session,
    rec: &Recording,
    opts: &ReplayOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<ReplaySummary, RecordingError> {
    if let Some(why) = &rec.truncated {
        tracing::warn!(
            "{} ends early ({why}); replaying its {} complete messages",
            rec.path.display(),
            rec.messages.len()
        );
    }
    match opts.pace {
        Pace::Rate(r) if r.is_nan() || r <= 0.0 => Err(RecordingError::Invalid(format!(
            "rate {r}: expected a positive number (inf: as fast as possible)"
        ))),
        Pace::Rate(r) => by_rate(session, rec, opts, r, shutdown).await,
        Pace::Lockstep => lockstep(session, rec, opts, shutdown).await,
    }
}

async fn put(
    session: &zenoh::Session,
    topic: &str,
    encoding: &str,
    data: &[u8],
) -> Result<(), RecordingError> {
    session
        .put(topic, data.to_vec())
        .encoding(Encoding::from(encoding.to_string()))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| mast_bus::BusError::Zenoh(format!("put {topic}: {e}")).into())
}

async fn by_rate(
    session: &zenoh::Session,
    rec: &Recording,
    opts: &ReplayOptions,
    rate: f64,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<ReplaySummary, RecordingError> {
    let patterns = parse_patterns(&opts.topics)?;
    let selected: Vec<_> = rec
        .messages
        .iter()
        .filter(|m| matches_any(&patterns, &m.topic))
        .collect();
    tracing::info!(
        "replaying {} of {} messages at {rate}× recorded speed",
        selected.len(),
        rec.messages.len()
    );
    let mut summary = ReplaySummary::default();
    let Some(first) = selected.first() else {
        return Ok(summary);
    };
    let t0 = first.log_time;
    let start = tokio::time::Instant::now();
    tokio::pin!(shutdown);
    for m in selected {
        if rate.is_finite() {
            let offset = m.log_time.saturating_sub(t0) as f64 / rate;
            let at = start + Duration::from_nanos(offset as u64);
            tokio::select! {
                _ = &mut shutdown => { summary.interrupted = true; break; }
                _ = tokio::time::sleep_until(at) => {}
            }
        }
        put(session, &m.topic, &m.encoding, &m.data).await?;
        summary.published += 1;
    }
    Ok(summary)
}

/// One recorded observation to play.
struct Step {
    header: Header,
    done: bool,
    topic: String,
    encoding: String,
    data: Vec<u8>,
}

async fn lockstep(
    session: &zenoh::Session,
    rec: &Recording,
    opts: &ReplayOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<ReplaySummary, RecordingError> {
    let keys = &opts.keys;
    let topics = if opts.topics.is_empty() {
        vec![format!("{}/sim/**", keys.namespace())]
    } else {
        opts.topics.clone()
    };
    let patterns = parse_patterns(&topics)?;
    let obs_all = parse_patterns(&[keys.obs_all()])?;
    let ends_all = parse_patterns(&[keys.episode_end_all()])?;
    let actions_all = parse_patterns(&[keys.action_all()])?;
    let weights_topic = keys.weights();

    // Each env's observations in recorded order, each header once.
    let mut envs: BTreeMap<u32, Vec<Step>> = BTreeMap::new();
    let mut seen: std::collections::HashSet<Header> = Default::default();
    // Recorded episode reports by (env, episode); recorded actions by
    // header, with the weights version that chose each.
    let mut ends: HashMap<(u32, u64), (String, String, Vec<u8>)> = HashMap::new();
    let mut recorded_actions: HashMap<Header, (u8, Option<u64>)> = HashMap::new();
    // The trainer's models, by version, each version's first.
    let mut models: BTreeMap<u64, Model> = BTreeMap::new();
    let mut skipped = 0usize;
    for m in &rec.messages {
        if matches_any(&actions_all, &m.topic) {
            if let Ok(a) = decode::<ActionMsg>(&m.data) {
                let version = a.behaviour.as_ref().map(|b| b.weights_version);
                recorded_actions
                    .entry(a.header)
                    .or_insert((a.action, version));
            }
            continue;
        }
        if m.topic == weights_topic {
            if let Some(version) = weights_version(&m.data) {
                models.entry(version).or_insert_with(|| Model {
                    topic: m.topic.clone(),
                    encoding: m.encoding.clone(),
                    data: m.data.clone(),
                });
            }
            continue;
        }
        if !matches_any(&patterns, &m.topic) {
            continue;
        }
        if matches_any(&obs_all, &m.topic) {
            let obs: Observation = decode(&m.data).map_err(|e| {
                RecordingError::Invalid(format!(
                    "{}: a recorded observation on {} does not decode: {e}",
                    rec.path.display(),
                    m.topic
                ))
            })?;
            if seen.insert(obs.header.clone()) {
                envs.entry(obs.header.env_id).or_default().push(Step {
                    header: obs.header,
                    done: obs.done,
                    topic: m.topic.clone(),
                    encoding: m.encoding.clone(),
                    data: m.data.clone(),
                });
            }
        } else if matches_any(&ends_all, &m.topic) {
            if let Ok(end) = decode::<mast_msgs::EpisodeEnd>(&m.data) {
                ends.entry((end.header.env_id, end.header.episode_id))
                    .or_insert((m.topic.clone(), m.encoding.clone(), m.data.clone()));
            }
        } else {
            skipped += 1;
        }
    }
    if envs.is_empty() {
        return Err(RecordingError::Invalid(format!(
            "{}: no observations on {} to play in lockstep",
            rec.path.display(),
            keys.obs_all()
        )));
    }
    if skipped > 0 {
        tracing::warn!("lockstep plays the sim's observations and episode reports; {skipped} other selected messages are not played");
    }
    let steps: usize = envs.values().map(|v| v.len()).sum();
    tracing::info!(
        "replaying {steps} observations of {} envs in lockstep{}",
        envs.len(),
        if models.is_empty() {
            String::new()
        } else {
            format!(", with the {} recorded models", models.len())
        }
    );
    // With models in the recording, each observation waits for the model
    // its recorded answer came from.
    let needs: HashMap<Header, u64> = if models.is_empty() {
        HashMap::new()
    } else {
        recorded_actions
            .iter()
            .filter_map(|(h, (_, v))| v.map(|v| (h.clone(), v)))
            .collect()
    };

    // ... and an env ends at its last recorded answer: a synchronous
    // policy holds the observations after it for a model that never came.
    let last_answered: BTreeMap<u32, usize> = if models.is_empty() {
        BTreeMap::new()
    } else {
        envs.iter()
            .map(|(&env, list)| {
                let last = list
                    .iter()
                    .rposition(|s| needs.contains_key(&s.header))
                    .map_or(0, |i| i + 1);
                (env, last)
            })
            .collect()
    };

    let actions = mast_bus::subscribe(session, &keys.action_all(), 4096).await?;
    let maps = match opts.collect {
        true => Some(mast_bus::subscribe(session, &keys.map_all(), 4096).await?),
        false => None,
    };
    wait_for_subscriber(session, &envs, opts.wait_for_subscribers).await;

    let mut summary = ReplaySummary::default();
    if opts.collect {
        summary.answers.order = envs
            .iter()
            .map(|(&env, list)| {
                let end = last_answered.get(&env).copied().unwrap_or(list.len());
                (env, list[..end].iter().map(|s| s.header.clone()).collect())
            })
            .collect();
    }
    let mut play = Play {
        session,
        envs: &envs,
        ends: &ends,
        needs: &needs,
        models: &models,
        last_answered: &last_answered,
        served: None,
        pending: BTreeMap::new(),
    };
    for &env in envs.keys() {
        play.advance(env, 0, &mut summary).await?;
    }
    play.release(&mut summary).await?;
    let mut resend = tokio::time::interval(Duration::from_millis(100));
    let mut progress = Instant::now();
    let mut last_answer = Instant::now();
    let next_map = || async {
        match &maps {
            Some(m) => m.recv_async().await.ok(),
            None => std::future::pending().await,
        }
    };
    tokio::pin!(shutdown);
    while !play.finished() {
        tokio::select! {
            _ = &mut shutdown => { summary.interrupted = true; break; }
            Some(sample) = next_map() => keep_map(&mut summary.answers, &sample),
            s = actions.recv_async() => {
                let Ok(sample) = s else { break };
                let Ok(a) = decode::<ActionMsg>(&sample.payload().to_bytes()) else { continue };
                if opts.collect {
                    summary.answers.actions.entry(a.header.clone()).or_insert_with(|| a.clone());
                }
                let env = a.header.env_id;
                let Some(p) = play.pending.get(&env) else { continue };
                if !p.out || envs[&env][p.index].header != a.header {
                    continue; // a late duplicate or an answer to something else
                }
                let i = p.index;
                summary.answered += 1;
                last_answer = Instant::now();
                match recorded_actions.get(&a.header) {
                    Some(&(r, _)) if r == a.action => summary.same_action += 1,
                    Some(_) => summary.other_action += 1,
                    None => {}
                }
                play.advance(env, i + 1, &mut summary).await?;
                play.release(&mut summary).await?;
            }
            _ = resend.tick() => {
                for (env, p) in play.pending.iter_mut() {
                    if p.out && p.since.elapsed() >= opts.resend_after {
                        let s = &envs[env][p.index];
                        put(session, &s.topic, &s.encoding, &s.data).await?;
                        summary.published += 1;
                        summary.resent += 1;
                        p.since = Instant::now();
                    }
                }
                if progress.elapsed() >= Duration::from_secs(5) {
                    progress = Instant::now();
                    tracing::info!("replay: {} of {steps} observations answered", summary.answered);
                }
                if opts.stall_after.is_some_and(|d| last_answer.elapsed() >= d) {
                    tracing::warn!(
                        "replay: no answer for {:?}; stopping with {} of {steps} observations answered",
                        last_answer.elapsed(),
                        summary.answered
                    );
                    break;
                }
            }
        }
    }
    summary.unanswered = play
        .pending
        .iter()
        .map(|(env, p)| envs[env][p.index].header.clone())
        .collect();
    if let Some(maps) = &maps {
        // The last answers' maps were published before their actions, but
        // may reach this session after them: take what comes within a
        // moment of quiet.
        while let Ok(Ok(sample)) =
            tokio::time::timeout(Duration::from_millis(300), maps.recv_async()).await
        {
            keep_map(&mut summary.answers, &sample);
        }
    }
    Ok(summary)
}

/// A recorded model (the trainer's weights message, as recorded).
struct Model {
    topic: String,
    encoding: String,
    data: Vec<u8>,
}

/// The version of a recorded weights message, without copying its model.
fn weights_version(bytes: &[u8]) -> Option<u64> {
    #[derive(serde::Deserialize)]
    struct Version {
        weights_version: u64,
    }
    mast_msgs::decode_fields::<Version>(bytes).map(|v| v.weights_version)
}

/// Keeps the first map published for each header.
fn keep_map(answers: &mut Answers, sample: &zenoh::sample::Sample) {
    let bytes = sample.payload().to_bytes();
    if let Ok(map) = decode::<MapMsg>(&bytes) {
        answers
            .maps
            .entry(map.header)
            .or_insert_with(|| bytes.to_vec());
    }
}

/// An env's observation waiting for its answer (`out`), or for the model
/// its recorded answer came from (not yet published).
struct Pending {
    index: usize,
    out: bool,
    since: Instant,
}

/// The lockstep's state: what each env waits on, and which recorded model
/// was published last.
struct Play<'a> {
    session: &'a zenoh::Session,
    envs: &'a BTreeMap<u32, Vec<Step>>,
    ends: &'a HashMap<(u32, u64), (String, String, Vec<u8>)>,
    /// The weights version each observation's recorded answer came from
    /// (empty when the recording holds no models).
    needs: &'a HashMap<Header, u64>,
    models: &'a BTreeMap<u64, Model>,
    /// With models: each env's observations up to (not including) this
    /// index are played.
    last_answered: &'a BTreeMap<u32, usize>,
    served: Option<u64>,
    /// Envs that have not reached their recording's end.
    pending: BTreeMap<u32, Pending>,
}

impl Play<'_> {
    fn finished(&self) -> bool {
        self.pending.is_empty()
    }

    /// Whether the observation may go out: its recorded answer's model has
    /// been published.
    fn ready(&self, h: &Header) -> bool {
        self.needs
            .get(h)
            .is_none_or(|&v| self.served.is_some_and(|s| s >= v))
    }

    /// Publishes `env`'s observations from `i`: one that expects an answer
    /// (and then waits for it), or a final one followed at once by its
    /// episode report and the next; stops before one whose model has not
    /// been published.
    async fn advance(
        &mut self,
        env: u32,
        mut i: usize,
        summary: &mut ReplaySummary,
    ) -> Result<(), RecordingError> {
        let list = &self.envs[&env];
        let end = self.last_answered.get(&env).copied().unwrap_or(list.len());
        while i < end {
            let s = &list[i];
            if !self.ready(&s.header) {
                self.pending.insert(
                    env,
                    Pending {
                        index: i,
                        out: false,
                        since: Instant::now(),
                    },
                );
                return Ok(());
            }
            put(self.session, &s.topic, &s.encoding, &s.data).await?;
            summary.published += 1;
            if !s.done {
                self.pending.insert(
                    env,
                    Pending {
                        index: i,
                        out: true,
                        since: Instant::now(),
                    },
                );
                return Ok(());
            }
            if let Some((topic, encoding, data)) =
                self.ends.get(&(s.header.env_id, s.header.episode_id))
            {
                put(self.session, topic, encoding, data).await?;
                summary.published += 1;
            }
            i += 1;
        }
        self.pending.remove(&env);
        Ok(())
    }

    /// When every env still playing waits for a model, publishes the one
    /// the earliest of them needs and lets those go on: each model serves
    /// exactly the steps it answered in the recording.
    async fn release(&mut self, summary: &mut ReplaySummary) -> Result<(), RecordingError> {
        loop {
            if self.pending.is_empty() || self.pending.values().any(|p| p.out) {
                return Ok(());
            }
            let want = self
                .pending
                .iter()
                .filter_map(|(env, p)| self.needs.get(&self.envs[env][p.index].header))
                .min()
                .copied()
                .expect("an env waits for a model");
            match self.models.get(&want) {
                Some(m) => {
                    tracing::info!("replay: publishing the recorded model version {want}");
                    put(self.session, &m.topic, &m.encoding, &m.data).await?;
                    summary.published += 1;
                    summary.models += 1;
                }
                None => tracing::warn!(
                    "replay: the recording has no model version {want}; its steps go to whatever the policy serves"
                ),
            }
            self.served = Some(want);
            let held: Vec<(u32, usize)> = self
                .pending
                .iter()
                .filter(|(_, p)| !p.out)
                .map(|(&env, p)| (env, p.index))
                .collect();
            for (env, i) in held {
                self.advance(env, i, summary).await?;
            }
        }
    }
}

/// Waits until someone subscribes to the first env's observations (or the
/// timeout passes), so the first observations are not published to nobody.
async fn wait_for_subscriber(
    session: &zenoh::Session,
    envs: &BTreeMap<u32, Vec<Step>>,
    timeout: Duration,
) {
    let Some(topic) = envs
        .values()
        .next()
        .and_then(|l| l.first())
        .map(|s| s.topic.clone())
    else {
        return;
    };
    let Ok(publisher) = session.declare_publisher(topic.clone()).await else {
        return;
    };
    let deadline = Instant::now() + timeout;
    let mut said = false;
    while Instant::now() < deadline {
        if publisher
            .matching_status()
            .await
            .map(|s| s.matching())
            .unwrap_or(true)
        {
            return;
        }
        if !said {
            tracing::info!("waiting for a subscriber to {topic}");
            said = true;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tracing::warn!("no subscriber to {topic} after {timeout:?}; starting anyway");
}
