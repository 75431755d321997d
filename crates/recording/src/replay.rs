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
//! Queries (the sim's scene queryable) are not recorded, so an agent that
//! asks for the scene (the oracle) cannot run on a replay.

use crate::{matches_any, parse_patterns, Recording, RecordingError};
use mast_msgs::{decode, ActionMsg, Header, Keys, Observation};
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
}

impl ReplayOptions {
    pub fn new(keys: Keys, pace: Pace) -> Self {
        ReplayOptions {
            keys,
            topics: Vec::new(),
            pace,
            resend_after: Duration::from_secs(1),
            wait_for_subscribers: Duration::from_secs(10),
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
    /// Whether it stopped before the end of the recording (shutdown).
    pub interrupted: bool,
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

    // Each env's observations in recorded order, each header once.
    let mut envs: BTreeMap<u32, Vec<Step>> = BTreeMap::new();
    let mut seen: std::collections::HashSet<Header> = Default::default();
    // Recorded episode reports by (env, episode), and recorded actions by header.
    let mut ends: HashMap<(u32, u64), (String, String, Vec<u8>)> = HashMap::new();
    let mut recorded_actions: HashMap<Header, u8> = HashMap::new();
    let mut skipped = 0usize;
    for m in &rec.messages {
        if matches_any(&actions_all, &m.topic) {
            if let Ok(a) = decode::<ActionMsg>(&m.data) {
                recorded_actions.entry(a.header).or_insert(a.action);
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
        "replaying {steps} observations of {} envs in lockstep",
        envs.len()
    );

    let actions = mast_bus::subscribe(session, &keys.action_all(), 4096).await?;
    wait_for_subscriber(session, &envs, opts.wait_for_subscribers).await;

    let mut summary = ReplaySummary::default();
    // Index of the pending observation of each env, and when it went out.
    let mut next: BTreeMap<u32, (usize, Instant)> = BTreeMap::new();
    for (&env, list) in &envs {
        let i = publish_from(session, list, 0, &ends, &mut summary).await?;
        next.insert(env, (i, Instant::now()));
    }
    let mut resend = tokio::time::interval(Duration::from_millis(100));
    let mut progress = Instant::now();
    tokio::pin!(shutdown);
    while next.iter().any(|(env, (i, _))| *i < envs[env].len()) {
        tokio::select! {
            _ = &mut shutdown => { summary.interrupted = true; break; }
            s = actions.recv_async() => {
                let Ok(sample) = s else { break };
                let Ok(a) = decode::<ActionMsg>(&sample.payload().to_bytes()) else { continue };
                let env = a.header.env_id;
                let (Some(list), Some((i, since))) = (envs.get(&env), next.get_mut(&env)) else { continue };
                if *i >= list.len() || list[*i].header != a.header {
                    continue; // a late duplicate or an answer to something else
                }
                summary.answered += 1;
                match recorded_actions.get(&a.header) {
                    Some(&r) if r == a.action => summary.same_action += 1,
                    Some(_) => summary.other_action += 1,
                    None => {}
                }
                *i = publish_from(session, list, *i + 1, &ends, &mut summary).await?;
                *since = Instant::now();
            }
            _ = resend.tick() => {
                for (env, (i, since)) in next.iter_mut() {
                    let list = &envs[env];
                    if *i < list.len() && since.elapsed() >= opts.resend_after {
                        let s = &list[*i];
                        put(session, &s.topic, &s.encoding, &s.data).await?;
                        summary.published += 1;
                        summary.resent += 1;
                        *since = Instant::now();
                    }
                }
                if progress.elapsed() >= Duration::from_secs(5) {
                    progress = Instant::now();
                    tracing::info!("replay: {} of {steps} observations answered", summary.answered);
                }
            }
        }
    }
    Ok(summary)
}

/// Publishes `list[i]` and, while the published observation is final, its
/// episode report and the following one; returns the index now pending.
async fn publish_from(
    session: &zenoh::Session,
    list: &[Step],
    mut i: usize,
    ends: &HashMap<(u32, u64), (String, String, Vec<u8>)>,
    summary: &mut ReplaySummary,
) -> Result<usize, RecordingError> {
    while i < list.len() {
        let s = &list[i];
        put(session, &s.topic, &s.encoding, &s.data).await?;
        summary.published += 1;
        if !s.done {
            break;
        }
        if let Some((topic, encoding, data)) = ends.get(&(s.header.env_id, s.header.episode_id)) {
            put(session, topic, encoding, data).await?;
            summary.published += 1;
        }
        i += 1;
    }
    Ok(i)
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
