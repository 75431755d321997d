//! `mast-policy` as a user runs it: init-model, print-config, bad config.

use mast_policy::runtime::PolicySession;
use std::process::Command;

fn policy(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_mast-policy"))
        .args(args)
        .output()
        .expect("mast-policy runs")
}

#[test]
fn init_model_writes_a_seeded_loadable_model() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.onnx");
    let b = dir.path().join("b.onnx");
    let c = dir.path().join("c.onnx");
    for (path, seed) in [(&a, "3"), (&b, "3"), (&c, "4")] {
        let o = policy(&[
            "init-model",
            "--variant",
            "rgbd-occ-att",
            "--preset",
            "cpu",
            "--seed",
            seed,
            "--out",
            path.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (a, b, c) = (
        std::fs::read(a).unwrap(),
        std::fs::read(b).unwrap(),
        std::fs::read(c).unwrap(),
    );
    assert_eq!(a, b, "same seed, same bytes");
    assert_ne!(a, c);
    let s = PolicySession::new(&a, 1).unwrap();
    assert_eq!(s.interface.map, Some((3, 8)), "occupancy map, 8 cells");
    assert!(s.interface.attention);
    let o = policy(&["init-model", "--variant", "maast", "--out", "/tmp/x.onnx"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("rgbd-occ-att"));
}

#[test]
fn config_is_printed_and_checked() {
    let o = policy(&["--set", "policy.agent=\"goal-follower\"", "print-config"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("agent = \"goal-follower\""));
    let o = policy(&["--set", "policy.agent=\"oracle\"", "print-config"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("agent"));
}
