//! Many hosts, emulated on this machine (docs/scaling.md): `scripts/hosts`
//! makes a trainer host and 3 worker hosts as Linux network namespaces on
//! one bridge, each with its own Zenoh router (meshed), and every worker
//! runs a sim, a mapper and a policy. All traffic between them stays on
//! the veth links. The test then
//! - sees the trainer learn from all 3 hosts (updates over 6 envs);
//! - kills one worker host's processes: training goes on with the other two;
//! - takes another worker's link down and up again: its envs are retired
//!   while it is cut off and learned from again once it is back;
//! - reads the trainer host's recording: no observation was answered twice.
//!
//! It needs root and `ip netns` (a Linux CI machine has both); elsewhere it
//! says so and passes without running.

mod common;

use mast_msgs::{decode, ActionMsg, Header};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/hosts")
}

/// `scripts/hosts ARGS` with the test's binaries; panics on failure.
fn hosts(args: &[&str]) {
    let bin = common::binary("mast");
    let o = Command::new(script())
        .args(args)
        .env("MAST_BIN_DIR", bin.parent().unwrap())
        .env(
            "HOSTS_SET",
            "sim.num_envs=2 sim.camera.width=64 sim.camera.height=64 trainer.envs=6 \
             trainer.total_steps=10000000 trainer.threads=1 trainer.env_silence_ms=3000",
        )
        .env("HOSTS_RECORD", "1")
        .output()
        .expect("scripts/hosts runs");
    assert!(
        o.status.success(),
        "scripts/hosts {args:?}: {}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Root, `ip`, and no other run of the script holding the namespaces.
fn can_make_namespaces() -> Result<(), String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Err("not root".into());
    }
    let probe = "mast-probe-hosts-test";
    let ok = Command::new("ip")
        .args(["netns", "add", probe])
        .status()
        .map_err(|e| format!("no ip command: {e}"))?
        .success();
    let _ = Command::new("ip").args(["netns", "del", probe]).status();
    if !ok {
        return Err("ip netns add failed".into());
    }
    if Path::new("/tmp/mast-hosts.state").exists() {
        return Err("scripts/hosts is up already (/tmp/mast-hosts.state)".into());
    }
    Ok(())
}

/// Takes the hosts down however the test ends.
struct Down;
impl Drop for Down {
    fn drop(&mut self) {
        let _ = Command::new(script()).arg("down").output();
    }
}

/// The trainer's metrics lines so far.
fn metrics(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("run/metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// Waits (a liveness guard, never a timing assertion) for `n` updates after
/// update `after` that pass `ok`, and returns the first of them.
fn updates_where(
    dir: &Path,
    after: u64,
    n: usize,
    what: &str,
    ok: impl Fn(&serde_json::Value) -> bool,
) -> u64 {
    let deadline = Instant::now() + Duration::from_secs(240);
    loop {
        let good: Vec<u64> = metrics(dir)
            .iter()
            .filter(|m| m["update"].as_u64().unwrap_or(0) > after && ok(m))
            .map(|m| m["update"].as_u64().unwrap())
            .collect();
        if good.len() >= n {
            return good[0];
        }
        let last = metrics(dir).last().cloned();
        assert!(
            Instant::now() < deadline,
            "{what}: not within 240 s; last update {last:?}"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
}

fn envs_are(k: u64) -> impl Fn(&serde_json::Value) -> bool {
    move |m| m["rollout_envs"].as_u64() == Some(k)
}

#[test]
fn training_spans_hosts_and_survives_a_dead_host_and_a_cut_link() {
    if let Err(why) = can_make_namespaces() {
        eprintln!("skipped: cannot make network namespaces here ({why})");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();
    let _down = Down;
    hosts(&["up", "3", d]);
    // 3 hosts × 2 envs.
    let u = updates_where(dir.path(), 0, 2, "updates over 3 hosts", envs_are(6));
    // A worker host dies: the other two go on.
    hosts(&["kill", "w3"]);
    let u = updates_where(dir.path(), u, 2, "updates without w3", envs_are(4));
    // A link goes down: that host's envs are retired ...
    hosts(&["link", "w2", "down"]);
    let u = updates_where(dir.path(), u, 2, "updates while w2 is cut off", envs_are(2));
    // ... and learned from again once it is back.
    hosts(&["link", "w2", "up"]);
    updates_where(dir.path(), u, 2, "updates after w2 rejoined", envs_are(4));
    hosts(&["down"]);
    // Everything the trainer host saw: no observation answered twice.
    let rec = mast_recording::Recording::open(&dir.path().join("recording.mcap")).unwrap();
    // Per header: each recorded copy's log time and bytes.
    let mut answers: HashMap<Header, Vec<(u64, &[u8])>> = HashMap::new();
    for m in rec.messages.iter().filter(|m| m.topic.ends_with("/action")) {
        if let Ok(a) = decode::<ActionMsg>(&m.data) {
            answers
                .entry(a.header)
                .or_default()
                .push((m.log_time, &m.data));
        }
    }
    assert!(answers.len() > 100, "{} actions recorded", answers.len());
    // Say whether a second copy is the same sample twice (the same bytes
    // moments apart: delivered twice) or another answer.
    let twice: Vec<String> = answers
        .iter()
        .filter(|(_, copies)| copies.len() > 1)
        .map(|(h, copies)| {
            let same = copies.iter().all(|c| c.1 == copies[0].1);
            let ms = (copies[copies.len() - 1].0 - copies[0].0) as f64 / 1e6;
            format!(
                "env {} episode {} step {}: {} copies over {ms:.1} ms, {}",
                h.env_id,
                h.episode_id,
                h.step,
                copies.len(),
                if same {
                    "the same bytes"
                } else {
                    "different answers"
                }
            )
        })
        .collect();
    assert!(twice.is_empty(), "answered more than once: {twice:?}");
}
