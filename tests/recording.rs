//! MCAP recording and the recorded-session regression tests.
//!
//! `tests/data/golden.mcap` is a short session of sim + mapper + policy
//! (`tests/data/golden.toml`, fixed seeds, the policy's seeded start
//! weights), recorded by `./scripts/record-golden`. The tests:
//! - replay its observations in lockstep through the current mapper and
//!   policy and compare what they publish with what was recorded: maps
//!   bit-exact, actions exact, log-probabilities, values and recurrent states
//!   within [`TOL`];
//! - record a fresh run of the same session and check it equals the golden
//!   one (determinism end to end);
//! - read recordings with the reference Python `mcap` library;
//! - kill a recorder with SIGKILL and read what it left.

mod common;

use common::{binary, free_port, Service};
use mast_msgs::ServiceState;
use mast_msgs::{decode, ActionMsg, Header, MapMsg, Observation, Status};
use mast_recording::Recording;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Log-probabilities, values and recurrent states may differ by this much
/// between runs: inference batches are composed by arrival, and a batch of
/// one and a batch of several agree to about 1e-6 (services/policy tests).
const TOL: f32 = 1e-4;

/// Episodes the golden session runs (as `scripts/record-golden` does).
const GOLDEN_EPISODES: &str = "80";

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// The control-loop messages of a recording, each header once (the sim
/// re-sends an observation it got no answer for; the mapper re-sends maps).
struct Session {
    /// Per env, observations in step order: (header, CBOR bytes).
    obs: BTreeMap<u32, Vec<(Header, Vec<u8>)>>,
    maps: HashMap<Header, Vec<u8>>,
    actions: HashMap<Header, ActionMsg>,
}

impl Session {
    fn load(path: &Path) -> Session {
        let rec = Recording::open(path).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            rec.truncated.is_none(),
            "{} is truncated: {:?}",
            path.display(),
            rec.truncated
        );
        let mut s = Session {
            obs: BTreeMap::new(),
            maps: HashMap::new(),
            actions: HashMap::new(),
        };
        let mut seen = std::collections::HashSet::new();
        for m in &rec.messages {
            if m.topic.ends_with("/obs") {
                let o: Observation = decode(&m.data).expect("a recorded observation decodes");
                if seen.insert(o.header.clone()) {
                    s.obs
                        .entry(o.header.env_id)
                        .or_default()
                        .push((o.header, m.data.clone()));
                }
            } else if m.topic.ends_with("/map") {
                let map: MapMsg = decode(&m.data).expect("a recorded map decodes");
                s.maps.entry(map.header).or_insert_with(|| m.data.clone());
            } else if m.topic.ends_with("/action") {
                let a: ActionMsg = decode(&m.data).expect("a recorded action decodes");
                s.actions.entry(a.header.clone()).or_insert(a);
            }
        }
        s
    }

    fn steps(&self) -> usize {
        self.obs.values().map(|v| v.len()).sum()
    }
}

/// Checks that `live` answered the observations with headers `headers` as
/// `golden` did: the same map bytes, the same actions, floats within [`TOL`].
/// Returns (maps, actions) compared.
fn same_answers(golden: &Session, live: &Session, headers: &[&Header]) -> (usize, usize) {
    let (mut maps, mut actions) = (0, 0);
    for h in headers {
        let at = format!("env {} episode {} step {}", h.env_id, h.episode_id, h.step);
        if let Some(g) = golden.maps.get(*h) {
            let l = live
                .maps
                .get(*h)
                .unwrap_or_else(|| panic!("no map for {at}"));
            assert!(g == l, "the map for {at} differs from the recording");
            maps += 1;
        }
        if let Some(g) = golden.actions.get(*h) {
            let l = live
                .actions
                .get(*h)
                .unwrap_or_else(|| panic!("no action for {at}"));
            assert_eq!(l.action, g.action, "action for {at}");
            let (gb, lb) = (g.behaviour.as_ref(), l.behaviour.as_ref());
            assert_eq!(gb.is_some(), lb.is_some(), "behaviour info for {at}");
            if let (Some(gb), Some(lb)) = (gb, lb) {
                assert_eq!(lb.weights_version, gb.weights_version, "{at}");
                assert!(
                    (lb.log_prob - gb.log_prob).abs() <= TOL,
                    "log-prob for {at}: {} vs recorded {}",
                    lb.log_prob,
                    gb.log_prob
                );
                assert!(
                    (lb.value - gb.value).abs() <= TOL,
                    "value for {at}: {} vs recorded {}",
                    lb.value,
                    gb.value
                );
                let (gs, ls) = (
                    gb.recurrent_state.to_f32().unwrap(),
                    lb.recurrent_state.to_f32().unwrap(),
                );
                assert_eq!(gs.len(), ls.len(), "recurrent state size for {at}");
                let worst = gs
                    .iter()
                    .zip(&ls)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max);
                assert!(worst <= TOL, "recurrent state for {at} differs by {worst}");
            }
            actions += 1;
        }
    }
    (maps, actions)
}

/// Runs `cmd` to completion within `limit`, panicking with `what` otherwise.
fn run_within(mut cmd: Command, limit: Duration, what: &str) -> std::process::Output {
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(limit) {
        Ok(out) => out.expect("child output"),
        Err(_) => {
            // SAFETY: kill(2) on our own child.
            unsafe {
                libc::kill(pid as libc::pid_t, libc::SIGKILL);
            }
            panic!("{what} did not finish within {limit:?}");
        }
    }
}

#[test]
fn the_recorded_session_replays_through_the_current_mapper_and_policy() {
    let golden = Session::load(&data("golden.mcap"));
    assert!(golden.steps() >= 200, "the golden session is too short");
    let dir = tempfile::tempdir().unwrap();
    let live_path = dir.path().join("live.mcap");
    let router = format!("tcp/127.0.0.1:{}", free_port());
    let config = data("golden.toml").display().to_string();
    let args: Vec<String> = [
        "up",
        "--without",
        "sim",
        "--config",
        &config,
        "--run-id",
        "golden",
        "--router",
        &router,
        "--record",
        &live_path.display().to_string(),
    ]
    .map(String::from)
    .to_vec();
    let mut up = Service::spawn("mast", &args);

    let mut replay = Command::new(binary("mast"));
    replay.args([
        "replay",
        "--lockstep",
        &data("golden.mcap").display().to_string(),
        "--connect",
        &router,
    ]);
    let out = run_within(replay, Duration::from_secs(300), "mast replay --lockstep");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "mast replay failed:\n{log}");
    assert!(
        log.contains(&format!(
            "{} observations answered",
            golden.steps() - done(&golden)
        )),
        "every observation that expects an action was answered:\n{log}"
    );
    up.terminate(Duration::from_secs(30))
        .expect("mast up stops on SIGTERM");

    let live = Session::load(&live_path);
    let headers: Vec<&Header> = golden.obs.values().flatten().map(|(h, _)| h).collect();
    let (maps, actions) = same_answers(&golden, &live, &headers);
    assert_eq!(maps, golden.maps.len(), "every recorded map was compared");
    assert_eq!(
        actions,
        golden.actions.len(),
        "every recorded action was compared"
    );
    assert!(
        maps >= 200 && actions >= 150,
        "{maps} maps, {actions} actions"
    );
}

/// Final observations, which expect no action.
fn done(s: &Session) -> usize {
    s.obs
        .values()
        .flatten()
        .filter(|(_, bytes)| decode::<Observation>(bytes).unwrap().done)
        .count()
}

#[test]
fn a_fresh_run_of_the_golden_session_reproduces_it() {
    let golden = Session::load(&data("golden.mcap"));
    let dir = tempfile::tempdir().unwrap();
    let fresh_path = dir.path().join("fresh.mcap");
    let router = format!("tcp/127.0.0.1:{}", free_port());
    let mut up = Command::new(binary("mast"));
    up.args([
        "up",
        "--config",
        &data("golden.toml").display().to_string(),
        "--run-id",
        "golden",
        "--episodes",
        GOLDEN_EPISODES,
        "--router",
        &router,
        "--record",
        &fresh_path.display().to_string(),
    ]);
    let out = run_within(up, Duration::from_secs(300), "mast up --record");
    assert!(
        out.status.success(),
        "mast up failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fresh = Session::load(&fresh_path);
    // Both runs stop after the same number of episodes in all, but how many
    // each env got through depends on timing: compare each env's common
    // prefix, which must be most of the recording.
    let mut compared = Vec::new();
    for (env, g) in &golden.obs {
        let f = fresh.obs.get(env).map(|v| v.as_slice()).unwrap_or(&[]);
        let n = g.len().min(f.len());
        assert!(
            n * 10 >= g.len() * 8,
            "env {env}: the fresh run has {} observations, the golden {}",
            f.len(),
            g.len()
        );
        for ((gh, gb), (fh, fb)) in g[..n].iter().zip(&f[..n]) {
            assert_eq!(fh, gh, "env {env}: the observations come in another order");
            assert!(
                gb == fb,
                "env {env} episode {} step {}: the observation differs from the recording",
                gh.episode_id,
                gh.step
            );
            compared.push(gh);
        }
    }
    // The run was stopped with messages in flight: compare each env's
    // answers up to the last step the fresh run answered.
    let mut answered: Vec<&Header> = Vec::new();
    for env in golden.obs.keys() {
        let mine: Vec<&Header> = compared
            .iter()
            .copied()
            .filter(|h| h.env_id == *env)
            .collect();
        if let Some(k) = mine.iter().rposition(|h| fresh.actions.contains_key(*h)) {
            answered.extend(&mine[..=k]);
        }
    }
    let (maps, actions) = same_answers(&golden, &fresh, &answered);
    assert!(
        compared.len() >= 200 && maps >= 200 && actions >= 150,
        "{} observations, {maps} maps, {actions} actions compared",
        compared.len()
    );
}

#[test]
fn the_reference_mcap_library_reads_schemas_channels_and_counts() {
    let path = data("golden.mcap");
    let rec = Recording::open(&path).unwrap();
    let script = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    counts = {}
    schemas = {}
    for schema, channel, message in reader.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        schemas[channel.topic] = [schema.name, schema.encoding, channel.message_encoding,
                                  json.loads(schema.data)["title"]]
    stats = summary.statistics
    print(json.dumps({"counts": counts, "schemas": schemas,
                      "message_count": stats.message_count,
                      "channel_count": stats.channel_count,
                      "chunk_count": stats.chunk_count,
                      "compression": sorted({c.compression for c in summary.chunk_indexes})}))
"#;
    let out = Command::new(common::python())
        .arg("-c")
        .arg(script)
        .arg(&path)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "the mcap library failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON from python");
    assert_eq!(v["message_count"], rec.messages.len());
    let topics = rec.topics();
    assert_eq!(v["channel_count"], topics.len());
    assert!(v["chunk_count"].as_u64().unwrap() >= 1);
    assert_eq!(v["compression"], serde_json::json!(["zstd"]));
    for (topic, n) in &topics {
        assert_eq!(v["counts"][topic], *n, "{topic}");
        let want = if topic.ends_with("/obs") {
            "mast.Observation/v1"
        } else if topic.ends_with("/map") {
            "mast.Map/v1"
        } else if topic.ends_with("/action") {
            "mast.Action/v1"
        } else {
            "mast.EpisodeEnd/v1"
        };
        assert_eq!(
            v["schemas"][topic],
            serde_json::json!([want, "jsonschema", "cbor", want]),
            "{topic}"
        );
    }
}

/// Publishes `n` status messages (their `counters.i` counting up) and one
/// foreign payload, recorded by a `mast record` child, which is then stopped
/// by `signal`. Returns the file's recording.
async fn record_then(signal: libc::c_int, dir: &Path) -> (Recording, u64) {
    let port = free_port();
    let router = common::router(port).await;
    let ready = mast_bus::subscribe(&router, "mast/recorder/status", 8)
        .await
        .unwrap();
    let out = dir.join(format!("sig{signal}.mcap"));
    let mut rec = Service::spawn(
        "mast",
        &[
            "record".into(),
            "--connect".into(),
            format!("tcp/127.0.0.1:{port}"),
            "--out".into(),
            out.display().to_string(),
            "--topics".into(),
            "mast/test/**".into(),
            "--set".into(),
            "recorder.flush_ms=50".into(),
        ],
    );
    tokio::time::timeout(Duration::from_secs(30), ready.recv_async())
        .await
        .expect("the recorder reports within 30 s")
        .unwrap();
    router
        .put("mast/test/garbage", vec![0xffu8, 0x00, 0x13])
        .encoding(zenoh::bytes::Encoding::from("application/x-garbage"))
        .await
        .unwrap();
    let n = 300u64;
    for i in 0..n {
        let mut status = Status::new("test", "r", ServiceState::Running, "x".repeat(2000));
        status.counters = BTreeMap::from([("i".to_string(), i)]);
        mast_bus::publish(&router, "mast/test/status", &status)
            .await
            .unwrap();
        if i % 50 == 0 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    // Let the last chunk be closed by the flush timer, then stop it.
    tokio::time::sleep(Duration::from_millis(500)).await;
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(rec.child.id() as libc::pid_t, signal);
    }
    let start = Instant::now();
    while rec.child.try_wait().unwrap().is_none() {
        assert!(start.elapsed() < Duration::from_secs(20), "recorder exits");
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = router.close().await;
    (Recording::open(&out).expect("the file opens"), n)
}

#[tokio::test(flavor = "multi_thread")]
async fn sigterm_finishes_the_file_and_sigkill_keeps_every_complete_chunk() {
    let dir = tempfile::tempdir().unwrap();
    for signal in [libc::SIGTERM, libc::SIGKILL] {
        let (rec, n) = record_then(signal, dir.path()).await;
        let name = if signal == libc::SIGTERM {
            "SIGTERM"
        } else {
            "SIGKILL"
        };
        if signal == libc::SIGTERM {
            assert!(rec.truncated.is_none(), "{name}: {:?}", rec.truncated);
        } else {
            assert!(
                rec.truncated.is_some(),
                "{name}: a killed recorder writes no summary"
            );
        }
        // The foreign payload is kept as it came, and every status after it.
        let first = &rec.messages[0];
        assert_eq!(first.topic, "mast/test/garbage", "{name}");
        assert_eq!(first.data, vec![0xff, 0x00, 0x13]);
        assert_eq!(first.encoding, "application/x-garbage");
        let counts: Vec<u64> = rec.messages[1..]
            .iter()
            .map(|m| decode::<Status>(&m.data).unwrap().counters["i"])
            .collect();
        assert_eq!(
            counts,
            (0..n).collect::<Vec<_>>(),
            "{name}: every message received before the last flush is in the file, in order"
        );
    }
}

#[test]
fn replay_refuses_a_file_that_is_not_mcap() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, b"definitely not mcap").unwrap();
    let out = Command::new(binary("mast"))
        .args([
            "replay",
            &bad.display().to_string(),
            "--connect",
            "tcp/127.0.0.1:9",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("bad.mcap") && err.contains("not an MCAP file"),
        "{err}"
    );
    let out = Command::new(binary("mast"))
        .args([
            "replay",
            "--rate",
            "0",
            &data("golden.mcap").display().to_string(),
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("rate 0"), "{err}");
}

/// Runs `mast replay --lockstep --check --start FILE` with `extra` args;
/// returns (success, stdout, stderr).
fn check(file: &Path, extra: &[&str]) -> (bool, String, String) {
    let mut cmd = Command::new(binary("mast"));
    cmd.args(["replay", "--lockstep", "--check", "--start"])
        .arg(file)
        .args(extra);
    let out = run_within(cmd, Duration::from_secs(300), "mast replay --check");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A JUnit file's (tests, failures), read with Python's XML parser.
fn junit_counts(path: &Path) -> (u64, u64) {
    let script = r#"
import sys, xml.etree.ElementTree as ET
root = ET.parse(sys.argv[1]).getroot()
suite = root.find("testsuite")
cases = suite.findall("testcase")
failed = [c for c in cases if c.find("failure") is not None]
assert int(suite.get("tests")) == len(cases), "tests= counts the cases"
assert int(suite.get("failures")) == len(failed), "failures= counts the failures"
print(len(cases), len(failed))
"#;
    let out = Command::new(common::python())
        .arg("-c")
        .arg(script)
        .arg(path)
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "{} is not the JUnit we meant:\n{}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let mut it = text.split_whitespace().map(|n| n.parse::<u64>().unwrap());
    (it.next().unwrap(), it.next().unwrap())
}

#[test]
fn check_passes_on_the_golden_session_with_every_map_and_action_compared() {
    let golden = Session::load(&data("golden.mcap"));
    let dir = tempfile::tempdir().unwrap();
    let junit = dir.path().join("golden.xml");
    let config = data("golden.toml").display().to_string();
    // golden.mcap predates the configuration metadata: --config gives it.
    let (ok, report, log) = check(
        &data("golden.mcap"),
        &[
            "--config",
            &config,
            "--run-id",
            "golden",
            "--junit",
            &junit.display().to_string(),
        ],
    );
    assert!(ok, "the check failed:\n{report}\n{log}");
    assert!(report.contains("PASSED"), "{report}");
    let row = |topic: &str| -> Vec<usize> {
        let line = report
            .lines()
            .find(|l| l.trim_start().starts_with(topic))
            .unwrap_or_else(|| panic!("no {topic} row in\n{report}"));
        line.split_whitespace()
            .skip(1)
            .map(|n| n.parse().unwrap())
            .collect()
    };
    assert_eq!(row("map"), vec![golden.maps.len(), 0, 0, 0], "{report}");
    assert_eq!(
        row("action"),
        vec![golden.actions.len(), 0, 0, 0],
        "{report}"
    );
    // One case per env and topic, none failing.
    assert_eq!(junit_counts(&junit), (2 * golden.obs.len() as u64, 0));
}

/// docs/recording.md, "Regression-test your change": record a session,
/// check it, change the mapper's cell size and watch the check fail.
#[test]
fn a_recorded_session_checks_clean_and_a_changed_cell_size_fails_with_a_report() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("session.mcap");
    let mut up = Command::new(binary("mast"));
    up.args(["up", "--config"])
        .arg(data("golden.toml"))
        .args(["--episodes", "12", "--router"])
        .arg(format!("tcp/127.0.0.1:{}", free_port()))
        .arg("--record")
        .arg(&session);
    let out = run_within(up, Duration::from_secs(300), "mast up --record");
    assert!(
        out.status.success(),
        "mast up failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rec = Recording::open(&session).unwrap();
    assert!(
        rec.metadata
            .get("config_file")
            .is_some_and(|t| t.contains("num_envs = 2")),
        "the recording holds the run's configuration: {:?}",
        rec.metadata
    );

    // Unchanged, from the recording's own configuration.
    let (ok, report, log) = check(&session, &[]);
    assert!(ok && report.contains("PASSED"), "{report}\n{log}");

    // The mapper with cells of 0.3 m instead of 0.5 m, on env 0 only.
    let junit = dir.path().join("changed.xml");
    let rrd = dir.path().join("divergence.rrd");
    let (ok, report, log) = check(
        &session,
        &[
            "--set",
            "mapper.cell_size=0.3",
            "--topics",
            "mast/sim/0/**",
            "--junit",
            &junit.display().to_string(),
            "--rrd",
            &rrd.display().to_string(),
        ],
    );
    assert!(!ok, "a changed mapper passed the check:\n{report}");
    assert!(
        log.contains("the replay differs from"),
        "it says why it failed:\n{log}"
    );
    assert!(
        report.contains("FAILED")
            && report.contains("env 0: ")
            && report.contains("first at episode 0 step 0:")
            && report.contains("cells differ, first at row"),
        "the report names the first difference and its cells:\n{report}"
    );
    let (tests, failures) = junit_counts(&junit);
    assert!(
        tests >= 2 && failures >= 1,
        "{tests} tests, {failures} failures"
    );

    // The divergence file has both sides' maps and what differed.
    let out = Command::new(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/rrd-entities"))
        .arg(&rrd)
        .output()
        .expect("scripts/rrd-entities runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let entities = v["recordings"]
        .as_object()
        .and_then(|r| r.values().next())
        .map(|r| r["entities"].clone())
        .expect("one recording");
    for path in [
        "/recorded/env/0/map/semantic",
        "/replayed/env/0/map/semantic",
        "/divergence",
        "/env/0/camera/rgb",
    ] {
        assert!(entities.get(path).is_some(), "{path} is not in {entities}");
    }
}

/// A session recorded under `mast train --sync` holds the trainer's models;
/// the check hands the policy each at its recorded step, so a hot-swapping
/// policy's answers reproduce step for step.
#[test]
fn a_synchronous_training_session_replays_model_by_model() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("train.mcap");
    let mut train = Command::new(binary("mast"));
    train
        .args([
            "train",
            "--sync",
            "--variant",
            "mast",
            "--steps",
            "384",
            "--envs",
            "2",
        ])
        .arg("--config")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/tiny.toml"))
        .arg("--out")
        .arg(dir.path().join("run"))
        .arg("--router")
        .arg(format!("tcp/127.0.0.1:{}", free_port()))
        .arg("--record")
        .arg(&session);
    let out = run_within(
        train,
        Duration::from_secs(600),
        "mast train --sync --record",
    );
    assert!(
        out.status.success(),
        "mast train failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rec = Recording::open(&session).unwrap();
    let live = Session::load(&session);
    let versions: std::collections::BTreeSet<u64> = live
        .actions
        .values()
        .filter_map(|a| a.behaviour.as_ref().map(|b| b.weights_version))
        .collect();
    assert!(
        versions.len() >= 3,
        "the session's actions come from several models: {versions:?}"
    );
    assert!(rec
        .messages
        .iter()
        .any(|m| m.topic == "mast/trainer/weights"));

    let (ok, report, log) = check(&session, &[]);
    assert!(ok, "the training session did not replay:\n{report}\n{log}");
    assert!(log.contains("recorded models"), "{log}");
    let action_row = report
        .lines()
        .find(|l| l.trim_start().starts_with("action"))
        .unwrap();
    let compared: usize = action_row
        .split_whitespace()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(
        compared,
        live.actions.len(),
        "every recorded action was compared"
    );
}
