//! Replicas started with identical settings share the work
//! (docs/protocol.md, "Replicas"): two sims, two mappers and two policies,
//! all started at the same moment with the same flags, hold disjoint env
//! ids, and every observation is mapped by one mapper and answered by one
//! policy. A policy replica killed mid-run has its envs taken over; a sim
//! killed mid-run leaves the other's envs running, and a sim started in
//! its place takes the free ids. The trainer learns from every env that
//! appears, more than `trainer.envs`, and retires the envs of a dead sim.
//!
//! The test watches the bus from the router's own session: every service
//! is a client of it, so it sees every message the services exchange.

mod common;

use common::{free_port, router, Service};
use mast_msgs::{decode, ActionMsg, Header, Keys, MapMsg, Observation, Route};
use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// What the test saw, per observation header.
#[derive(Default)]
struct Seen {
    /// Observation samples per header (re-sends and re-routes included).
    obs: HashMap<Header, usize>,
    maps: HashMap<Header, usize>,
    actions: HashMap<Header, usize>,
    /// Replicas named in routes, per service.
    mappers: BTreeSet<String>,
    policies: BTreeSet<String>,
    /// The policy each publication of a header was routed to.
    routes: HashMap<Header, Vec<Option<String>>>,
    /// Distinct headers per env.
    per_env: BTreeMap<u32, HashSet<Header>>,
}

impl Seen {
    fn distinct(&self, env: u32) -> usize {
        self.per_env.get(&env).map_or(0, HashSet::len)
    }

    /// Forgets what was seen: a sim started in a dead one's place numbers
    /// its episodes from 0 again, so its headers repeat the dead one's.
    fn reset(&mut self) {
        self.obs.clear();
        self.maps.clear();
        self.actions.clear();
        self.routes.clear();
        self.per_env.clear();
    }

    /// No observation answered twice, none mapped more often than it was
    /// published (a second mapper would double the maps).
    fn check_once(&self) {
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
async fn watch(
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
async fn all_advance(seen: &Mutex<Seen>, envs: &[u32], n: usize, what: &str) {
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
    common::wait_for_progress(what, Duration::from_secs(90), n, progress).await;
}

fn args(port: u16, ns: &str, settings: &[&str]) -> Vec<String> {
    let mut s: Vec<String> = vec![
        "sim.num_envs=2".into(),
        "sim.camera.width=64".into(),
        "sim.camera.height=64".into(),
        "sim.action_timeout_ms=1000".into(),
        "mapper.radius=4".into(),
    ];
    s.extend(settings.iter().map(|x| x.to_string()));
    common::tiny_task_args(&format!("tcp/127.0.0.1:{port}"), ns, &s)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_started_alike_split_the_envs_and_take_over_from_the_dead() {
    const NS: &str = "e2e/replicas";
    let port = free_port();
    let session = router(port).await;
    let keys = Keys::new(NS).unwrap();
    let (seen, _subs) = watch(&session, &keys).await;
    let a = args(port, NS, &[]);
    let dir = tempfile::tempdir().unwrap();
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    // Identical flags, started together: the two sims race for ids 0..2.
    let mut sims = vec![
        Service::spawn_logged("mast-sim", &a, &log("sim-a")),
        Service::spawn_logged("mast-sim", &a, &log("sim-b")),
    ];
    let _mappers = [
        Service::spawn_logged("mast-mapper", &a, &log("mapper-a")),
        Service::spawn_logged("mast-mapper", &a, &log("mapper-b")),
    ];
    let mut policies = vec![
        Service::spawn_logged("mast-policy", &a, &log("policy-a")),
        Service::spawn_logged("mast-policy", &a, &log("policy-b")),
    ];
    // 70 steps: past an episode's end (60 steps at most), where envs
    // move to a replica that joined after the sim's first step.
    all_advance(&seen, &[0, 1, 2, 3], 70, "four envs from two sims").await;
    {
        let s = seen.lock().unwrap();
        assert_eq!(
            s.per_env.keys().copied().collect::<Vec<_>>(),
            vec![0, 1, 2, 3],
            "two sims of 2 envs hold ids 0..4, disjoint"
        );
        s.check_once();
        assert_eq!(s.mappers.len(), 2, "both mappers get envs: {:?}", s.mappers);
        assert_eq!(
            s.policies.len(),
            2,
            "both policies get envs: {:?}",
            s.policies
        );
    }

    // A policy dies: its envs go to the other, and every env goes on.
    policies[1].kill();
    all_advance(&seen, &[0, 1, 2, 3], 20, "every env after a policy died").await;
    seen.lock().unwrap().check_once();

    // A sim dies: the other's envs go on; a new sim takes the free ids.
    sims[0].kill();
    let survivor: Vec<u32> = {
        // Whichever ids the survivor holds advance without the dead one.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let before: BTreeMap<u32, usize> = (0..4)
            .map(|e| (e, seen.lock().unwrap().distinct(e)))
            .collect();
        tokio::time::sleep(Duration::from_secs(4)).await;
        let s = seen.lock().unwrap();
        (0..4).filter(|&e| s.distinct(e) > before[&e] + 2).collect()
    };
    assert_eq!(survivor.len(), 2, "one sim's two envs go on: {survivor:?}");
    // The new sim's headers will repeat the dead one's (episodes from 0
    // again, docs/protocol.md): check what was seen, then count afresh.
    {
        let mut s = seen.lock().unwrap();
        s.check_once();
        s.reset();
    }
    sims.push(Service::spawn_logged("mast-sim", &a, &log("sim-c")));
    all_advance(
        &seen,
        &[0, 1, 2, 3],
        20,
        "the new sim took the dead one's ids",
    )
    .await;
    assert_eq!(
        seen.lock().unwrap().per_env.len(),
        4,
        "no new ids: the free block was reused"
    );
    seen.lock().unwrap().check_once();
    for (i, s) in sims.iter_mut().enumerate().skip(1) {
        assert!(s.running(), "sim {i} runs on");
    }
}

/// The trainer's status counters, once they pass `ok`.
async fn trainer_until(
    sub: &common::Sub,
    what: &str,
    ok: impl Fn(&BTreeMap<String, u64>) -> bool,
) -> BTreeMap<String, u64> {
    common::trainer_counters(sub, what, Duration::from_secs(180), ok).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_trainer_learns_from_every_env_that_appears_and_retires_a_dead_sims() {
    const NS: &str = "e2e/replicas-trainer";
    let port = free_port();
    let session = router(port).await;
    let keys = Keys::new(NS).unwrap();
    let status = common::subscribe(&session, &keys.status("trainer"), 64).await;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let out_dir = format!("trainer.out_dir={:?}", out.display().to_string());
    // The trainer expects 2 envs; two sims bring 4.
    let a = args(
        port,
        NS,
        &[
            "trainer.variant=\"rgbd\"",
            "policy.variant=\"rgbd\"",
            "trainer.envs=2",
            "trainer.threads=1",
            "trainer.env_silence_ms=3000",
            "trainer.total_steps=1000000",
            &out_dir,
        ],
    );
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let mut sims = vec![
        Service::spawn_logged("mast-sim", &a, &log("sim-a")),
        Service::spawn_logged("mast-sim", &a, &log("sim-b")),
    ];
    let _policy = Service::spawn_logged("mast-policy", &a, &log("policy"));
    let _trainer = Service::spawn_logged("mast-trainer", &a, &log("trainer"));
    // T = 32 (configs/tiny.toml): an update of 4 envs learns 128 steps.
    // The first may hold fewer (one sim's envs can finish a sequence
    // before the other sim's first observation); by update 5 all are in.
    let c0 = trainer_until(&status, "five updates", |c| {
        c.get("updates").is_some_and(|&u| u >= 5)
    })
    .await;
    let c1 = trainer_until(&status, "two more", |c| c["updates"] >= c0["updates"] + 2).await;
    assert_eq!(
        c1["env_steps"] - c0["env_steps"],
        128 * (c1["updates"] - c0["updates"]),
        "updates hold all 4 envs: {c0:?} then {c1:?}"
    );

    sims[0].kill();
    let c = trainer_until(&status, "the dead sim's envs retired", |c| {
        c.get("skipped/retired-envs").is_some_and(|&n| n >= 2)
    })
    .await;
    let u = c["updates"];
    // From one update after the retirement on, rollouts hold 2 envs.
    let c0 = trainer_until(&status, "an update after", |c| c["updates"] > u).await;
    let c1 = trainer_until(&status, "two more", |c| c["updates"] >= c0["updates"] + 2).await;
    assert_eq!(
        c1["env_steps"] - c0["env_steps"],
        64 * (c1["updates"] - c0["updates"]),
        "updates after the retirement hold the 2 live envs: {c0:?} then {c1:?}"
    );
    assert_eq!(c1["skipped/retired-envs"], 2, "{c1:?}");
    assert!(sims[1].running());
}
