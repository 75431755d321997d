//! Surviving faults: the policy, the mapper and the sim are each killed
//! (SIGKILL) during a run and started again. While one is down the others
//! keep running and say they wait (the sim that it has no action and
//! publishes the observation again, the mapper and the policy that no
//! observations come), the sim advances no env, and once the service is
//! back the run goes on. Over
//! the whole run, no observation past an episode's first step appears
//! without the action for the step before it.

mod common;

use common::{binary, free_port, router};
use mast_msgs::{decode, ActionMsg, Header, Keys, Observation};
use std::collections::HashSet;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const NS: &str = "e2e/faults";

/// What the test saw on the bus, in arrival order.
#[derive(Default)]
struct Seen {
    obs: Vec<Header>,
    actions: Vec<Header>,
}

/// A service process with its stderr in `log`, killed when dropped.
struct Proc {
    child: Child,
}

impl Proc {
    fn start(bin: &str, args: &[String], log: &Path) -> Proc {
        let child = Command::new(binary(bin))
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {bin}: {e}"));
        Proc { child }
    }

    fn running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Distinct observation headers seen so far.
fn distinct(seen: &Mutex<Seen>) -> usize {
    let s = seen.lock().unwrap();
    s.obs.iter().collect::<HashSet<_>>().len()
}

/// Waits (up to 90 s: a liveness guard) until `n` more distinct
/// observations than `from` have been seen.
async fn advances(seen: &Mutex<Seen>, from: usize, n: usize, what: &str) {
    let deadline = Instant::now() + Duration::from_secs(90);
    while distinct(seen) < from + n {
        assert!(
            Instant::now() < deadline,
            "{what}: the run did not go on ({} new observations)",
            distinct(seen) - from
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Kills `victim`, checks that nothing advances while it is down and the
/// others keep running, and returns the distinct count after the pause.
async fn down_for_a_while(
    seen: &Mutex<Seen>,
    victim: &mut Proc,
    others: &mut [&mut Proc],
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
    let obs_sub = mast_bus::subscribe(&session, &keys.obs_all(), 8192)
        .await
        .unwrap();
    let act_sub = mast_bus::subscribe(&session, &keys.action_all(), 8192)
        .await
        .unwrap();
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

    let mut mapper = Proc::start("mast-mapper", &base, &log("mapper-1"));
    let mut policy = Proc::start("mast-policy", &policy_args, &log("policy-1"));
    let mut sim = Proc::start("mast-sim", &sim_args, &log("sim-1"));
    advances(&seen, 0, 20, "at start").await;

    // The policy.
    let n = down_for_a_while(&seen, &mut policy, &mut [&mut sim, &mut mapper], "policy").await;
    let sim_log = std::fs::read_to_string(log("sim-1")).unwrap();
    assert!(
        sim_log.contains("no action for episode"),
        "the sim says it waits: {sim_log}"
    );
    let mut policy = Proc::start("mast-policy", &policy_args, &log("policy-2"));
    advances(&seen, n, 20, "after the policy's restart").await;

    // The mapper (the MaAST policy needs its maps).
    let n = down_for_a_while(&seen, &mut mapper, &mut [&mut sim, &mut policy], "mapper").await;
    let mut mapper = Proc::start("mast-mapper", &base, &log("mapper-2"));
    advances(&seen, n, 20, "after the mapper's restart").await;

    // The sim: the mapper and the policy wait for observations.
    let n = down_for_a_while(&seen, &mut sim, &mut [&mut mapper, &mut policy], "sim").await;
    let _sim = Proc::start("mast-sim", &sim_args, &log("sim-2"));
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

    // Never a step without its action, for each sim's run on its own (the
    // restarted sim numbers its episodes from 0 again).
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
