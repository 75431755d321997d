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

use common::watch::{all_advance, watch, Seen};
use common::{free_port, router, Service};
use mast_msgs::Keys;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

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

/// What the watching tests start from: a router on a free port, a watch
/// of every env's messages in namespace `ns`, the services' flags and a
/// folder for their logs.
struct Watched {
    port: u16,
    _session: zenoh::Session,
    seen: Arc<Mutex<Seen>>,
    _subs: Vec<zenoh::pubsub::Subscriber<()>>,
    args: Vec<String>,
    dir: tempfile::TempDir,
}

impl Watched {
    async fn new(ns: &str) -> Watched {
        let port = free_port();
        let session = router(port).await;
        let (seen, subs) = watch(&session, &Keys::new(ns).unwrap()).await;
        Watched {
            port,
            _session: session,
            seen,
            _subs: subs,
            args: args(port, ns, &[]),
            dir: tempfile::tempdir().unwrap(),
        }
    }

    /// Where service `name` writes its log.
    fn log(&self, name: &str) -> PathBuf {
        self.dir.path().join(format!("{name}.log"))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_started_alike_split_the_envs_and_take_over_from_the_dead() {
    let w = Watched::new("e2e/replicas").await;
    let (seen, a, log) = (w.seen.clone(), w.args.clone(), |n: &str| w.log(n));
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

/// A sim that finds another holding its env ids with the smaller replica
/// id (what a healed partition leaves behind) claims free ids in the same
/// process and serves them; one whose `sim.first_env` fixes its ids stops
/// instead, naming the setting. Replica ids are random, so which of the
/// two yields is drawn anew each round, until the claiming sim has.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_displaced_sim_claims_free_ids_in_place_and_a_fixed_one_stops() {
    let w = Watched::new("e2e/displaced").await;
    let (seen, a) = (w.seen.clone(), w.args.clone());
    let mut fixed_args = a.clone();
    fixed_args.extend(["--set".to_string(), "sim.first_env=0".to_string()]);
    let _mapper = Service::spawn_logged("mast-mapper", &a, &w.log("mapper"));
    let _policy = Service::spawn_logged("mast-policy", &a, &w.log("policy"));
    let (mut stopped, mut reclaimed) = (0, false);
    for round in 0..16 {
        // A claiming sim takes the lowest free ids, 0..2 ...
        let claim_log = w.log(&format!("claiming-{round}"));
        let mut claiming = Service::spawn_logged("mast-sim", &a, &claim_log);
        all_advance(&seen, &[0, 1], 3, "the claiming sim's envs").await;
        // ... then a sim fixed on 0..2 joins: one of the two yields.
        let fixed_log = w.log(&format!("fixed-{round}"));
        let mut fixed = Service::spawn_logged("mast-sim", &fixed_args, &fixed_log);
        let read = |p: &PathBuf| std::fs::read_to_string(p).unwrap_or_default();
        let mut waited = 0;
        while fixed.running() && !read(&claim_log).contains("claiming free env ids") {
            assert!(
                waited < 600,
                "neither sim yielded in 60 s:\n{}\n{}",
                read(&claim_log),
                read(&fixed_log)
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
            waited += 1;
        }
        if !fixed.running() {
            // The claiming sim has the smaller id: the fixed one stops,
            // saying why, and the claiming one serves on.
            let log = read(&fixed_log);
            assert!(
                log.contains("overlap") && log.contains("since sim.first_env fixes"),
                "{log}"
            );
            assert!(claiming.running(), "{}", read(&claim_log));
            all_advance(
                &seen,
                &[0, 1],
                3,
                "the claiming sim after the fixed one stopped",
            )
            .await;
            stopped += 1;
            claiming.kill();
            continue;
        }
        // The fixed sim has the smaller id: the claiming one moved to the
        // next free ids, in place, and both sims' envs step.
        all_advance(
            &seen,
            &[0, 1, 2, 3],
            5,
            "both sims' envs after the re-claim",
        )
        .await;
        let log = read(&claim_log);
        assert!(log.contains("serving envs 2..4"), "{log}");
        assert!(claiming.running(), "{log}");
        assert!(fixed.running(), "{}", read(&fixed_log));
        reclaimed = true;
        break;
    }
    println!("rounds where the fixed sim stopped first: {stopped}");
    assert!(
        reclaimed,
        "in 16 rounds the claiming sim never had the larger id"
    );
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

/// Waits (up to 60 s, a liveness guard) for `service` to exit, and
/// returns its log.
async fn exits(service: &mut Service, log: &std::path::Path, what: &str) -> String {
    for _ in 0..600 {
        if !service.running() {
            return std::fs::read_to_string(log).unwrap_or_default();
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!(
        "{what} still runs after 60 s:\n{}",
        std::fs::read_to_string(log).unwrap_or_default()
    );
}

/// docs/protocol.md, "Agreement": a sim of another camera size, a mapper
/// of another map size and a policy of another run id are refused at
/// start, each with the setting named on both sides, and the running
/// system goes on with the env ids it had.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replicas_whose_settings_disagree_are_refused_and_disturb_nothing() {
    const NS: &str = "e2e/agreement";
    let w = Watched::new(NS).await;
    let (seen, a, log) = (w.seen.clone(), w.args.clone(), |n: &str| w.log(n));
    let mut sim = Service::spawn_logged("mast-sim", &a, &log("sim"));
    let _mapper = Service::spawn_logged("mast-mapper", &a, &log("mapper"));
    let mut policy = Service::spawn_logged("mast-policy", &a, &log("policy"));
    all_advance(&seen, &[0, 1], 10, "the agreeing system runs").await;

    let cases = [
        (
            "mast-sim",
            "sim.camera.width=32",
            "camera",
            "32x64",
            "64x64",
        ),
        ("mast-mapper", "mapper.radius=8", "map", "16x16", "8x8"),
        (
            "mast-policy",
            "run_id=\"another-run\"",
            "run_id",
            "another-run",
            "run-0",
        ),
    ];
    for (bin, setting, name, ours, theirs) in cases {
        let n = bin.trim_start_matches("mast-");
        let mut odd = Service::spawn_logged(
            bin,
            &args(w.port, NS, &[setting]),
            &log(&format!("odd-{n}")),
        );
        let text = exits(
            &mut odd,
            &log(&format!("odd-{n}")),
            &format!("the {n} with {setting}"),
        )
        .await;
        assert!(
            !odd.child.wait().unwrap().success(),
            "the {n} with {setting} exits with an error:\n{text}"
        );
        let refusal = format!("this one {name} = {ours}: refusing to join");
        assert!(
            text.contains(&refusal) && text.contains(&format!("has {name} = {theirs}")),
            "the refused {n} names the setting and both values:\n{text}"
        );
    }
    // The running side said whom it refused, and why.
    let said = |n: &str| std::fs::read_to_string(log(n)).unwrap();
    let sim_log = said("sim");
    assert!(
        sim_log.contains("refused a sim replica")
            && sim_log.contains("its camera is 32x64, this sim's is 64x64"),
        "the running sim names the refused sim and the setting:\n{sim_log}"
    );
    let policy_log = said("policy");
    assert!(
        policy_log.contains("refused a mapper replica")
            && policy_log.contains("its map is 16x16, this policy's is 8x8"),
        "the running policy names the refused mapper and the setting:\n{policy_log}"
    );
    assert!(
        sim_log.contains("refused a policy replica")
            && sim_log.contains("its run_id is another-run"),
        "the running sim names the refused policy:\n{sim_log}"
    );
    // Nothing was taken: the same two envs go on, served once.
    all_advance(&seen, &[0, 1], 10, "the system after the refusals").await;
    let s = seen.lock().unwrap();
    assert_eq!(s.per_env.keys().copied().collect::<Vec<_>>(), vec![0, 1]);
    s.check_once();
    assert_eq!(s.policies.len(), 1, "one policy served: {:?}", s.policies);
    drop(s);
    assert!(sim.running() && policy.running());
}
