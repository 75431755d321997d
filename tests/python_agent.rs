//! A service in another language: `examples/python/random_agent.py`
//! (eclipse-zenoh + cbor2, written from docs/protocol.md alone) takes the
//! policy's place in `mast up --without policy`, and the sim's episodes,
//! scored by the launcher, succeed under its goal-following agent.

mod common;

use std::path::PathBuf;
use std::process::{Command, Stdio};

#[test]
fn a_python_agent_takes_the_policys_place() {
    common::binary("mast-sim");
    common::binary("mast-mapper");
    let router = format!("tcp/127.0.0.1:{}", common::free_port());
    let ns = "e2e/python";
    // Output into files: a child polled with try_wait must never block on a
    // full pipe.
    let logs = tempfile::tempdir().unwrap();
    let (out_path, err_path) = (logs.path().join("stdout"), logs.path().join("stderr"));
    let mut up = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args(["up", "--without", "policy", "--episodes", "8"])
        .args(["--config", "configs/tiny.toml", "--namespace", ns])
        .args(["--router", &router, "--set", "sim.num_envs=2"])
        .stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .expect("mast runs");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/python/random_agent.py");
    // The agent retries its connection until the launcher's router is up.
    let mut agent = common::Service {
        child: Command::new(common::python())
            .arg(&script)
            .args(["--connect", &router, "--namespace", ns])
            .args(["--turn-deg", "30"]) // configs/tiny.toml's turns
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(logs.path().join("agent")).unwrap())
            .spawn()
            .expect("the Python agent starts"),
    };
    // A liveness guard, not a performance bound: without answers the sim
    // would wait for actions forever.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(180);
    while up.try_wait().unwrap().is_none() {
        if std::time::Instant::now() > deadline {
            let _ = up.kill();
            let _ = agent.child.kill();
            let err = std::fs::read_to_string(logs.path().join("agent")).unwrap_or_default();
            panic!("no 8 episodes within 180 s; the Python agent said:\n{err}");
        }
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
    let status = up.wait().expect("mast up ends");
    let stdout = std::fs::read_to_string(&out_path).unwrap();
    let stderr = std::fs::read_to_string(&err_path).unwrap();
    assert!(status.success(), "mast up failed: {stderr}");
    assert!(
        stderr.contains("policy: left out (--without policy)") && !stderr.contains("[policy] "),
        "the policy service does not run: {stderr}"
    );
    let summary = stdout
        .lines()
        .find(|l| l.starts_with("episodes:"))
        .unwrap_or_else(|| panic!("no summary in {stdout}\n{stderr}"));
    let fields: Vec<&str> = summary.split_whitespace().collect();
    assert_eq!(fields[1], "8", "{summary}");
    let success: f64 = fields[3].parse().unwrap();
    let spl: f64 = fields[5].parse().unwrap();
    // The goal follower reaches the tiny task's short, straight goals.
    assert!(success >= 0.75, "{summary}");
    assert!(spl > 0.5, "{summary}");
    // It was still running: it exits only with --episodes.
    assert!(
        agent.child.try_wait().unwrap().is_none(),
        "the Python agent exited early"
    );
}
