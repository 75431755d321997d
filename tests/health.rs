//! `mast health SERVICE` against a live service and a missing one: the
//! command container health checks run (compose.yaml).

mod common;

use common::{free_port, router, Service};
use std::process::{Command, Output};

fn health(connect: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mast"))
        .arg("health")
        .args(args)
        .args(["--connect", connect, "--namespace", "e2e/health"])
        .output()
        .expect("mast runs")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_says_which_services_are_alive() {
    let port = free_port();
    let connect = format!("tcp/127.0.0.1:{port}");
    // Nothing listens yet: even the router is unhealthy.
    let o = health(&connect, &["router", "--timeout-ms", "1500"]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("router: unhealthy: "),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    let _router = router(port).await;
    let args: Vec<String> = [
        "--connect",
        &connect,
        "--namespace",
        "e2e/health",
        "--run-id",
        "health-1",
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
    let _sim = Service::spawn("mast-sim", &args);

    let o = health(&connect, &["router"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The sim's heartbeat comes once a second; its start may take a moment.
    let o = health(
        &connect,
        &["sim", "--run-id", "health-1", "--timeout-ms", "20000"],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.starts_with("sim: healthy (running: "), "{stdout}");
    // `--this-host`: the sim runs on this host, and not on another.
    let o = health(&connect, &["sim", "--this-host", "--timeout-ms", "20000"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = health(
        &connect,
        &[
            "sim",
            "--this-host",
            "--set",
            "bus.host=\"elsewhere\"",
            "--timeout-ms",
            "2500",
        ],
    );
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("no status from sim on host elsewhere on e2e/health/sim/status"),
        "{stderr}"
    );
    // Another run's sim is not this run's.
    let o = health(
        &connect,
        &["sim", "--run-id", "health-2", "--timeout-ms", "2500"],
    );
    assert!(!o.status.success());
    // The oracle (the `mast oracle` agent) has a heartbeat too, and acts.
    let mut oracle_args = vec!["oracle".to_string()];
    oracle_args.extend(args.iter().cloned());
    let _oracle = Service::spawn("mast", &oracle_args);
    let o = health(
        &connect,
        &["oracle", "--run-id", "health-1", "--timeout-ms", "20000"],
    );
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.starts_with("oracle: healthy ("), "{stdout}");
    // No policy runs.
    let o = health(&connect, &["policy", "--timeout-ms", "2000"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains(
            "policy: unhealthy: no status from policy on e2e/health/policy/status within"
        ),
        "{stderr}"
    );
}
