//! `mast up` for real: the launcher's router, `mast-sim` and the oracle as
//! local processes, stopped by the episode budget, with the summary it prints.

mod common;

use std::process::Command;

#[test]
fn mast_up_runs_sim_and_oracle_to_the_episode_budget() {
    // mast-sim must sit next to mast (the launcher finds services there).
    common::binary("mast-sim");
    let port = common::free_port();
    let out = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args([
            "up",
            "--agent",
            "oracle",
            "--episodes",
            "4",
            "--namespace",
            "e2e/up",
        ])
        .args(["--router", &format!("tcp/127.0.0.1:{port}")])
        .args([
            "--set",
            "sim.num_envs=2",
            "--set",
            "sim.camera.width=32",
            "--set",
            "sim.camera.height=32",
        ])
        .output()
        .expect("mast runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "mast up failed: {stderr}");
    // Logs of each child come prefixed with its name.
    assert!(stderr.contains("[sim] "), "{stderr}");
    assert!(stderr.contains("[oracle] "), "{stderr}");
    assert!(stderr.contains("[mapper] "), "{stderr}");
    // The oracle takes the policy's place: only one agent acts.
    assert!(
        stderr.contains("policy: replaced by the oracle agent"),
        "{stderr}"
    );
    assert!(!stderr.contains("[policy] "), "{stderr}");
    let summary = stdout
        .lines()
        .find(|l| l.starts_with("episodes:"))
        .unwrap_or_else(|| panic!("no summary in {stdout}"));
    let fields: Vec<&str> = summary.split_whitespace().collect();
    assert_eq!(fields[1], "4", "{summary}");
    let success: f64 = fields[3].parse().unwrap();
    let spl: f64 = fields[5].parse().unwrap();
    assert_eq!(success, 1.0, "{summary}");
    assert!(spl > 0.9, "{summary}");
    // A clean shutdown: no service (nor Zenoh in it) logs an error.
    assert_eq!(common::error_lines(&stderr), Vec::<&str>::new(), "{stderr}");
}

#[test]
fn mast_up_runs_the_learned_policy_when_no_agent_is_named() {
    common::binary("mast-policy");
    let port = common::free_port();
    let out = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args(["up", "--episodes", "3", "--namespace", "e2e/up-policy"])
        .args(["--router", &format!("tcp/127.0.0.1:{port}")])
        .args([
            "--set",
            "sim.num_envs=2",
            "--set",
            "sim.camera.width=64",
            "--set",
            "sim.camera.height=64",
            "--set",
            "sim.task.max_steps=20",
        ])
        .output()
        .expect("mast runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("[policy] "), "{stderr}");
    assert!(stdout.contains("episodes: 3"), "{stdout}");
    assert_eq!(common::error_lines(&stderr), Vec::<&str>::new(), "{stderr}");
}

#[test]
fn mast_up_refuses_unknown_services_and_agents() {
    let out = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args([
            "up",
            "--without",
            "simulator",
            "--router",
            &format!("tcp/127.0.0.1:{}", common::free_port()),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown service"));
}

/// `mast up --without sim --agent oracle --episodes 2` with `extra` on a
/// router of its own, its output piped; and that router's endpoint.
fn up_without_sim(extra: &[&str]) -> (std::process::Child, String) {
    let router = format!("tcp/127.0.0.1:{}", common::free_port());
    let up = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args(["up", "--without", "sim", "--agent", "oracle"])
        .args(["--episodes", "2", "--router", &router])
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    (up, router)
}

#[test]
fn mast_up_without_sim_lets_another_sim_take_its_place() {
    let (up, router) = up_without_sim(&["--namespace", "e2e/swap"]);
    // The stand-in: a sim started by hand, connecting to the launcher's router.
    let args: Vec<String> = [
        "--connect",
        &router,
        "--namespace",
        "e2e/swap",
        "--set",
        "sim.num_envs=1",
        "--set",
        "sim.camera.width=32",
        "--set",
        "sim.camera.height=32",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let _sim = common::Service::spawn("mast-sim", &args);
    let out = up.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("sim: left out"), "{stderr}");
    assert!(
        !stderr.contains("[sim] "),
        "the launcher must not start its own sim: {stderr}"
    );
    assert!(stdout.contains("episodes: 2  success: 1.000"), "{stdout}");
}

/// docs/configuration.md, "One description of a run": a service started by
/// hand with `--run-from-bus` takes the run's settings from its launcher
/// (the user's `--set`s and the agreed ones alike) and serves the run.
#[test]
fn a_service_started_by_hand_takes_the_runs_description_from_the_bus() {
    let sim = common::binary("mast-sim");
    let (up, router) = up_without_sim(&[
        "--namespace",
        "e2e/described",
        "--run-id",
        "described",
        "--set",
        "sim.num_envs=1",
        "--set",
        "sim.task.max_steps=40",
        "--set",
        "sim.camera.width=32",
        "--set",
        "sim.camera.height=32",
    ]);
    let from_bus: Vec<String> = ["--connect", &router, "--namespace", "e2e/described"]
        .iter()
        .map(|s| s.to_string())
        .chain(["--run-from-bus".to_string()])
        .collect();
    // What the stand-in will read: the run's settings, not its defaults.
    let printed = Command::new(&sim)
        .args(&from_bus)
        .arg("print-config")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&printed.stdout);
    assert!(
        printed.status.success(),
        "{}",
        String::from_utf8_lossy(&printed.stderr)
    );
    for want in [
        "run_id = \"described\"",
        "num_envs = 1",
        "max_steps = 40",
        "width = 32",
    ] {
        assert!(text.lines().any(|l| l == want), "{want} not in:\n{text}");
    }
    // The file and the bus are two sources of one layer: not both.
    let both = Command::new(&sim)
        .args(&from_bus)
        .args(["--config", "configs/tiny.toml", "print-config"])
        .output()
        .unwrap();
    assert_eq!(both.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&both.stderr).contains("--config"));

    let _sim = common::Service::spawn("mast-sim", &from_bus);
    let out = up.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("episodes: 2 "), "{stdout}");
}

/// The seeded MaAST policy reads 64² images, the sim renders 128² by
/// default: `mast up` sets the camera from the policy's model, as `mast
/// train` does, so a plain bring-up on a config file runs.
#[test]
fn mast_up_fits_the_camera_to_the_policys_model() {
    common::binary("mast-policy");
    let port = common::free_port();
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/tiny.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args(["up", "--config", config, "--episodes", "3"])
        .args(["--namespace", "e2e/up-camera"])
        .args(["--router", &format!("tcp/127.0.0.1:{port}")])
        .args(["--set", "sim.num_envs=2", "--set", "sim.task.max_steps=20"])
        .output()
        .expect("mast runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("episodes: 3"), "{stdout}");
    assert_eq!(common::error_lines(&stderr), Vec::<&str>::new(), "{stderr}");
}

/// A service of the control loop that fails (here the sim, refusing its
/// configuration) ends `mast up` with its name and a non-zero exit, instead
/// of leaving the others waiting for it.
#[test]
fn mast_up_stops_when_a_service_it_needs_fails() {
    common::binary("mast-sim");
    let port = common::free_port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args(["up", "--agent", "oracle", "--episodes", "3"])
        .args(["--namespace", "e2e/up-fails"])
        .args(["--router", &format!("tcp/127.0.0.1:{port}")])
        .args(["--set", "sim.num_envs=0"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("mast runs");
    // Before the fix it waited forever: a bound far above the second or
    // two it takes, so the test fails instead of hanging.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if std::time::Instant::now() > deadline {
            child.kill().ok();
            panic!("mast up did not stop after its sim failed");
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(!status.success(), "{stderr}");
    assert!(stderr.contains("sim exited"), "{stderr}");
    assert!(stderr.contains("mast up stops"), "{stderr}");
    // The sim's own reason is among the lines above.
    assert!(stderr.contains("num_envs must be in 1..=1024"), "{stderr}");
}

/// A model the policy cannot read stops `mast up` before anything starts.
#[test]
fn mast_up_refuses_a_policy_model_it_cannot_read() {
    common::binary("mast-policy");
    let out = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args(["up", "--episodes", "1"])
        .args([
            "--router",
            &format!("tcp/127.0.0.1:{}", common::free_port()),
        ])
        .args(["--set", "policy.model=\"/nonexistent/model.onnx\""])
        .output()
        .expect("mast runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("the policy cannot serve this run")
            && stderr.contains("/nonexistent/model.onnx"),
        "{stderr}"
    );
    assert!(!stderr.contains("[sim] "), "nothing started: {stderr}");
}
