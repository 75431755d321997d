//! Watching replicas share the work: every observation (with the route
//! its sim attached), map and action of a namespace, counted per header,
//! so that a test can check that each observation was answered once and
//! mapped no more often than it was published (docs/protocol.md,
//! "Replicas"). Used by the replica tests on one host and under compose.

use mast_msgs::{decode, ActionMsg, Header, Keys, MapMsg, Observation, Route};
use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What the test saw, per observation header.
#[derive(Default)]
pub struct Seen {
    /// Observation samples per header (re-sends and re-routes included).
    pub obs: HashMap<Header, usize>,
    pub maps: HashMap<Header, usize>,
    pub actions: HashMap<Header, usize>,
    /// Replicas named in routes, per service.
    pub mappers: BTreeSet<String>,
    pub policies: BTreeSet<String>,
    /// The policy each publication of a header was routed to.
    pub routes: HashMap<Header, Vec<Option<String>>>,
    /// Distinct headers per env.
    pub per_env: BTreeMap<u32, HashSet<Header>>,
}

impl Seen {
    pub fn distinct(&self, env: u32) -> usize {
        self.per_env.get(&env).map_or(0, HashSet::len)
    }

    /// Forgets what was seen: a sim started in a dead one's place numbers
    /// its episodes from 0 again, so its headers repeat the dead one's.
    pub fn reset(&mut self) {
        self.obs.clear();
        self.maps.clear();
        self.actions.clear();
        self.routes.clear();
        self.per_env.clear();
    }

    /// No observation answered twice, none mapped more often than it was
    /// published (a second mapper would double the maps).
    pub fn check_once(&self) {
        for (h, n) in &self.actions {
            assert_eq!(
                *n,
                1,
                "{h:?} answered {n} times; its publications were routed to {:?}",
                self.routes.get(h)
            );
        }
        for (h, n) in &self.maps {
            // A map whose observation the test has not counted (it was
            // counted before a reset, or its callback has not run yet).
            let Some(&published) = self.obs.get(h) else {
                continue;
            };
            assert!(
                *n <= published,
                "{h:?} mapped {n} times but published {published} times"
            );
        }
    }
}

/// Watches observations (with their routes), maps and actions under `ns`.
pub async fn watch(
    session: &zenoh::Session,
    keys: &Keys,
) -> (Arc<Mutex<Seen>>, Vec<zenoh::pubsub::Subscriber<()>>) {
    let seen = Arc::new(Mutex::new(Seen::default()));
    let mut subs = Vec::new();
    let s = seen.clone();
    subs.push(
        session
            .declare_subscriber(keys.obs_all())
            .callback(move |sample| {
                let Ok(o) = decode::<Observation>(&sample.payload().to_bytes()) else {
                    return;
                };
                let mut s = s.lock().unwrap();
                let route = sample
                    .attachment()
                    .and_then(|att| decode::<Route>(&att.to_bytes()).ok());
                s.routes
                    .entry(o.header.clone())
                    .or_default()
                    .push(route.as_ref().and_then(|r| r.policy.clone()));
                if let Some(r) = route {
                    s.mappers.extend(r.mapper);
                    s.policies.extend(r.policy);
                }
                s.per_env
                    .entry(o.header.env_id)
                    .or_default()
                    .insert(o.header.clone());
                *s.obs.entry(o.header).or_default() += 1;
            })
            .await
            .unwrap(),
    );
    let s = seen.clone();
    subs.push(
        session
            .declare_subscriber(keys.map_all())
            .callback(move |sample| {
                if let Ok(m) = decode::<MapMsg>(&sample.payload().to_bytes()) {
                    *s.lock().unwrap().maps.entry(m.header).or_default() += 1;
                }
            })
            .await
            .unwrap(),
    );
    let s = seen.clone();
    subs.push(
        session
            .declare_subscriber(keys.action_all())
            .callback(move |sample| {
                if let Ok(a) = decode::<ActionMsg>(&sample.payload().to_bytes()) {
                    *s.lock().unwrap().actions.entry(a.header).or_default() += 1;
                }
            })
            .await
            .unwrap(),
    );
    (seen, subs)
}

/// Waits (a liveness guard, never a timing assertion) until every env of
/// `envs` has `n` more distinct observations than now.
pub async fn all_advance(seen: &Mutex<Seen>, envs: &[u32], n: usize, what: &str) {
    let from: Vec<usize> = envs
        .iter()
        .map(|&e| seen.lock().unwrap().distinct(e))
        .collect();
    let progress = || {
        let s = seen.lock().unwrap();
        envs.iter()
            .zip(&from)
            .map(|(&e, &f)| s.distinct(e).saturating_sub(f))
            .min()
            .unwrap_or(0)
    };
    super::wait_for_progress(what, Duration::from_secs(90), n, progress).await;
}
