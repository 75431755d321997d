//! Surviving faults: the policy, the mapper and the sim are each killed
//! (SIGKILL) during a run and started again. While one is down the others
//! keep running and say they wait (the sim that it has no action and
//! publishes the observation again, the mapper and the policy that no
//! observations come), the sim advances no env, and once the service is
//! back the run goes on. Over the whole run, no observation past an
//! episode's first step appears without the action for the step before it,
//! and a recorder that ran throughout holds every observation and action
//! the test saw.
//!
//! The test observes the bus from the router's own session, and every
//! service is a client of that router (the default topology,
//! docs/configuration.md): what the sim receives has passed through the
//! router, so the test sees it too, even the last action of a policy killed
//! mid-send. (With the services in a peer mesh the policy's last action
//! could reach the sim over their direct link and never the router: the
//! sim stepped on an action the test never saw, and this test failed about
//! one run in three under load.)
//!
//! `a_killed_trainer_resumes_from_its_last_checkpoint`: the trainer is
//! SIGKILLed mid-run and started again with the same settings: it goes on
//! from its newest checkpoint; then the sim is restarted (new episode
//! numbering) and the trainer still completes rollouts and updates.

mod common;

use common::{free_port, router, Service};
use mast_msgs::{decode, ActionMsg, Header, Keys, Observation};
use std::collections::HashSet;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const NS: &str = "e2e/faults";
/// How long a trainer-status wait may take: a first update on 2 cores.
const TRAINER_WAIT: Duration = Duration::from_secs(120);

/// What the test saw on the bus, in arrival order.
#[derive(Default)]
struct Seen {
    obs: Vec<Header>,
    actions: Vec<Header>,
}

/// Distinct observation headers seen so far.
fn distinct(seen: &Mutex<Seen>) -> usize {
    let s = seen.lock().unwrap();
    s.obs.iter().collect::<HashSet<_>>().len()
}

/// Waits (up to 90 s: a liveness guard) until `n` more distinct
/// observations than `from` have been seen.
async fn advances(seen: &Mutex<Seen>, from: usize, n: usize, what: &str) {
    let progress = || distinct(seen).saturating_sub(from);
    common::wait_for_progress(what, Duration::from_secs(90), n, progress).await;
}

/// Kills `victim`, checks that nothing advances while it is down and the
/// others keep running, and returns the distinct count after the pause.
async fn down_for_a_while(
    seen: &Mutex<Seen>,
    victim: &mut Service,
    others: &mut [&mut Service],
    name: &str,
) -> usize {
    victim.kill();
    // What was in flight when it died lands first.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let before = distinct(seen);
    tokio::time::sleep(Duration::from_secs(3)).await;
    let after = distinct(seen);
    for (i, p) in others.iter_mut().enumerate() {
        assert!(
            p.running(),
            "with the {name} down, service {i} keeps running"
        );
    }
    assert_eq!(
        after, before,
        "with the {name} down the sim advanced: {before} -> {after} distinct observations"
    );
    after
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killed_services_are_waited_for_and_the_run_goes_on() {
    let port = free_port();
    let session = router(port).await;
    let keys = Keys::new(NS).unwrap();
    let obs_sub = common::subscribe(&session, &keys.obs_all(), 8192).await;
    let act_sub = common::subscribe(&session, &keys.action_all(), 8192).await;
    let seen = Arc::new(Mutex::new(Seen::default()));
    {
        let seen = seen.clone();
        tokio::spawn(async move {
            while let Ok(s) = obs_sub.recv_async().await {
                if let Ok(o) = decode::<Observation>(&s.payload().to_bytes()) {
                    seen.lock().unwrap().obs.push(o.header);
                }
            }
        });
    }
    {
        let seen = seen.clone();
        tokio::spawn(async move {
            while let Ok(s) = act_sub.recv_async().await {
                if let Ok(a) = decode::<ActionMsg>(&s.payload().to_bytes()) {
                    seen.lock().unwrap().actions.push(a.header);
                }
            }
        });
    }

    let logs = tempfile::tempdir().unwrap();
    let connect = format!("tcp/127.0.0.1:{port}");
    let base: Vec<String> = ["--connect", &connect, "--namespace", NS]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let mut sim_args = base.clone();
    for s in [
        "sim.num_envs=2",
        "sim.camera.width=64",
        "sim.camera.height=64",
        "sim.task.max_steps=25",
        "sim.action_timeout_ms=500",
    ] {
        sim_args.extend(["--set".to_string(), s.to_string()]);
    }
    let mut policy_args = base.clone();
    policy_args.extend(["--set".into(), "policy.init_seed=1".into()]);
    let log = |name: &str| logs.path().join(name);

    // The recorder first; it reports once it is subscribed.
    let recording = logs.path().join("session.mcap");
    let recorder_status = common::subscribe(&session, &keys.status("recorder"), 16).await;
    let mut record_args = vec!["record".to_string(), "--out".into()];
    record_args.push(recording.display().to_string());
    record_args.extend(base.iter().cloned());
    let mut recorder = Service::spawn_logged("mast", &record_args, &log("recorder"));
    tokio::time::timeout(Duration::from_secs(30), recorder_status.recv_async())
        .await
        .expect("the recorder reports within 30 s")
        .unwrap();

    let mut mapper = Service::spawn_logged("mast-mapper", &base, &log("mapper-1"));
    let mut policy = Service::spawn_logged("mast-policy", &policy_args, &log("policy-1"));
    let mut sim = Service::spawn_logged("mast-sim", &sim_args, &log("sim-1"));
    advances(&seen, 0, 20, "at start").await;

    // The policy.
    let n = down_for_a_while(&seen, &mut policy, &mut [&mut sim, &mut mapper], "policy").await;
    let sim_log = std::fs::read_to_string(log("sim-1")).unwrap();
    assert!(
        sim_log.contains("no action for episode"),
        "the sim says it waits: {sim_log}"
    );
    let mut policy = Service::spawn_logged("mast-policy", &policy_args, &log("policy-2"));
    advances(&seen, n, 20, "after the policy's restart").await;

    // The mapper (the MaAST policy needs its maps).
    let n = down_for_a_while(&seen, &mut mapper, &mut [&mut sim, &mut policy], "mapper").await;
    let mut mapper = Service::spawn_logged("mast-mapper", &base, &log("mapper-2"));
    advances(&seen, n, 20, "after the mapper's restart").await;

    // The sim: the mapper and the policy wait for observations.
    let n = down_for_a_while(&seen, &mut sim, &mut [&mut mapper, &mut policy], "sim").await;
    let _sim = Service::spawn_logged("mast-sim", &sim_args, &log("sim-2"));
    // A restarted sim starts its episodes again: count fresh observations
    // by arrival, not by header.
    let (arrived, acted) = {
        let s = seen.lock().unwrap();
        (s.obs.len(), s.actions.len())
    };
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        let steps_after = {
            let s = seen.lock().unwrap();
            s.obs[arrived..].iter().filter(|h| h.step > 0).count()
        };
        if steps_after >= 20 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "after the sim's restart the run did not go on ({steps_after} steps; {n} before)"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(mapper.running() && policy.running());
    // While the sim was down they said they were waiting, and then that
    // it was back.
    for name in ["mapper-2", "policy-2"] {
        let text = std::fs::read_to_string(log(name)).unwrap();
        let waiting = text.find("; waiting (is it down or restarting?)");
        let back = text.find(" again; going on");
        assert!(
            waiting.is_some() && back > waiting,
            "{name} logs waiting for observations, then going on:\n{text}"
        );
    }

    assert!(recorder.running(), "the recorder ran through every restart");

    // Never a step without its action, for each sim's run on its own (the
    // restarted sim numbers its episodes from 0 again).
    {
        let s = seen.lock().unwrap();
        for (what, obs, actions) in [
            ("the first sim", &s.obs[..arrived], &s.actions[..acted]),
            ("the restarted sim", &s.obs[arrived..], &s.actions[acted..]),
        ] {
            let answered: HashSet<(u32, u64, u32)> = actions
                .iter()
                .map(|h| (h.env_id, h.episode_id, h.step))
                .collect();
            let unanswered: Vec<&Header> = obs
                .iter()
                .filter(|h| h.step > 0 && !answered.contains(&(h.env_id, h.episode_id, h.step - 1)))
                .collect();
            assert!(
                unanswered.is_empty(),
                "{what}: observations without the action for the step before: {unanswered:?}"
            );
        }
    }

    // The recorder lost nothing it received: stop the services, let the
    // last messages land, stop it (SIGTERM finishes the file), and find
    // every observation and action the test saw in it, as often.
    drop((mapper, policy, _sim));
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let (obs_n, act_n) = {
        let s = seen.lock().unwrap();
        (s.obs.len(), s.actions.len())
    };
    assert_eq!(
        recorder
            .terminate(Duration::from_secs(20))
            .and_then(|s| s.code()),
        Some(0),
        "the recorder exits cleanly"
    );
    let rec = mast_recording::Recording::open(&recording).unwrap();
    assert!(rec.truncated.is_none(), "{:?}", rec.truncated);
    let mut got_obs: Vec<Header> = Vec::new();
    let mut got_actions: Vec<Header> = Vec::new();
    for m in &rec.messages {
        if m.topic.ends_with("/obs") {
            got_obs.push(decode::<Observation>(&m.data).unwrap().header);
        } else if m.topic.ends_with("/action") {
            got_actions.push(decode::<ActionMsg>(&m.data).unwrap().header);
        }
    }
    let s = seen.lock().unwrap();
    for (what, mut want, mut got) in [
        ("observations", s.obs[..obs_n].to_vec(), got_obs),
        ("actions", s.actions[..act_n].to_vec(), got_actions),
    ] {
        let key = |h: &Header| (h.env_id, h.episode_id, h.step);
        want.sort_by_key(key);
        got.sort_by_key(key);
        assert_eq!(
            got.len(),
            want.len(),
            "the recording holds every one of the {what} the test saw"
        );
        assert!(got == want, "the recorded {what} are the ones seen");
    }
    println!(
        "recorded {} messages across the restarts ({obs_n} observations, {act_n} actions seen)",
        rec.messages.len()
    );
}

/// The newest checkpoint's update in `out` (0 when none yet).
fn latest_update(out: &Path) -> u64 {
    std::fs::read_to_string(out.join("checkpoints/latest"))
        .ok()
        .and_then(|n| n.trim().strip_prefix("update-")?.parse().ok())
        .unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_trainer_resumes_from_its_last_checkpoint() {
    killed_trainer_resumes("e2e/faults-trainer", false).await;
}

/// The same in the synchronous mode, where the policy holds every env once
/// it has served a model's rollout: the restarted trainer (its collector
/// starts mid-episode) and the trainer after the sim's restart lack steps,
/// and the run must go on through the trainer's republication under a new
/// publication id rather than stall.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_trainer_resumes_in_sync_mode_too() {
    killed_trainer_resumes("e2e/faults-trainer-sync", true).await;
}

async fn killed_trainer_resumes(ns: &str, sync: bool) {
    let port = free_port();
    let session = router(port).await;
    let keys = Keys::new(ns).unwrap();
    let status = common::subscribe(&session, &keys.status("trainer"), 256).await;
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let log = |name: &str| dir.path().join(name);
    let connect = format!("tcp/127.0.0.1:{port}");
    // rgbd (no mapper) on the tiny task, 2 envs × 16 steps per update, as
    // `mast train` would configure the services.
    let mut settings: Vec<String> = [
        "sim.num_envs=2",
        "sim.camera.width=64",
        "sim.camera.height=64",
        "sim.action_timeout_ms=500",
        "policy.variant=\"rgbd\"",
        "trainer.variant=\"rgbd\"",
        "trainer.envs=2",
        "trainer.total_steps=1000000",
        "ppo.rollout_length=16",
    ]
    .map(String::from)
    .to_vec();
    settings.push(format!("trainer.out_dir={:?}", out.display().to_string()));
    if sync {
        settings.extend(["trainer.sync=true", "policy.swap=\"sync\""].map(String::from));
    }
    let args = common::tiny_task_args(&connect, ns, &settings);

    let _policy = Service::spawn_logged("mast-policy", &args, &log("policy"));
    let mut sim = Service::spawn_logged("mast-sim", &args, &log("sim-1"));
    let mut trainer = Service::spawn_logged("mast-trainer", &args, &log("trainer-1"));
    common::trainer_counters(&status, "two updates", TRAINER_WAIT, |c| c["updates"] >= 2).await;
    trainer.kill();
    while status.try_recv().is_ok() {}
    let at = latest_update(&out);
    assert!(at >= 2, "checkpoints up to update {at}");

    // Started again with the same settings: on from update `at`.
    let mut trainer = Service::spawn_logged("mast-trainer", &args, &log("trainer-2"));
    let first =
        common::trainer_counters(&status, "the restarted trainer", TRAINER_WAIT, |_| true).await;
    assert_eq!(
        first["updates"], at,
        "the restarted trainer starts at its last checkpoint's update"
    );
    let text = std::fs::read_to_string(log("trainer-2")).unwrap();
    assert!(
        text.contains(&format!("update-{at:06}")) && text.contains("resumed from"),
        "it says where it resumed from: {text}"
    );
    let c = common::trainer_counters(&status, "updates after the restart", TRAINER_WAIT, |c| {
        c["updates"] >= at + 2
    })
    .await;
    assert_eq!(c["env_steps"], c["updates"] * 32, "{c:?}");

    // A restarted sim numbers its episodes from 0 again; the trainer
    // notices and goes on collecting.
    let before = c["updates"];
    sim.kill();
    let _sim = Service::spawn_logged("mast-sim", &args, &log("sim-2"));
    let c = common::trainer_counters(
        &status,
        "updates after the sim's restart",
        TRAINER_WAIT,
        |c| c["updates"] >= before + 2,
    )
    .await;
    assert!(
        c.get("skipped/sim-restart").copied().unwrap_or(0) >= 1,
        "the trainer saw the new sim's episode numbering: {c:?}"
    );
    assert!(trainer.running());
    let metrics = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    let updates: Vec<u64> = metrics
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["update"]
                .as_u64()
                .unwrap()
        })
        .collect();
    // One line per update; after the restart they go on from `at` + 1
    // (the killed trainer may have logged a line past its checkpoint).
    assert_eq!(updates[0], 1, "{updates:?}");
    let from = updates
        .iter()
        .rposition(|&u| u == at + 1)
        .unwrap_or_else(|| panic!("no update {} after the restart: {updates:?}", at + 1));
    let last = *updates.last().unwrap();
    assert_eq!(updates[from..], (at + 1..=last).collect::<Vec<_>>()[..]);
    assert!(last >= before + 2, "{updates:?}");
}
