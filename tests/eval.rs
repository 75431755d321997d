//! `mast eval` end to end: the launcher's machinery brings up the sim, the
//! mapper and the policy (a seeded random-weights model, the goal follower)
//! or the oracle once per agent and seed, and the table and JSON it reports
//! are checked for values, for every row being scored on the same episodes,
//! for agreeing with each other, and for being identical on a second run;
//! plus the errors it gives before starting anything.

mod common;

use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

/// Runs `mast eval ARGS`.
fn mast_eval(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mast"))
        .arg("eval")
        .args(args)
        .output()
        .expect("mast runs")
}

/// Typed access to the parsed report that panics, naming the value, on a
/// missing key or a value of the wrong type (indexing a `Value` would
/// quietly give `null`).
trait JsonExt {
    fn at(&self, key: &str) -> &Value;
    fn num(&self) -> f64;
    fn int(&self) -> u64;
    fn str(&self) -> &str;
    fn arr(&self) -> &[Value];
}

impl JsonExt for Value {
    fn at(&self, key: &str) -> &Value {
        self.as_object()
            .unwrap_or_else(|| panic!("{self} is not an object (looking for {key:?})"))
            .get(key)
            .unwrap_or_else(|| panic!("no key {key:?} in {self}"))
    }

    fn num(&self) -> f64 {
        self.as_f64()
            .unwrap_or_else(|| panic!("{self} is not a number"))
    }

    fn int(&self) -> u64 {
        self.as_u64()
            .unwrap_or_else(|| panic!("{self} is not an unsigned integer"))
    }

    fn str(&self) -> &str {
        self.as_str()
            .unwrap_or_else(|| panic!("{self} is not a string"))
    }

    fn arr(&self) -> &[Value] {
        self.as_array()
            .unwrap_or_else(|| panic!("{self} is not an array"))
    }
}

/// The table's data rows: agent label → cells.
fn table_rows(stdout: &str) -> BTreeMap<String, Vec<String>> {
    let lines: Vec<&str> = stdout.lines().collect();
    let header = lines
        .iter()
        .position(|l| l.starts_with("agent "))
        .unwrap_or_else(|| panic!("no table in {stdout}"));
    lines[header + 2..]
        .iter()
        .map(|l| {
            let cells: Vec<String> = l.split(" | ").map(|c| c.trim().to_string()).collect();
            (cells[0].clone(), cells)
        })
        .collect()
}

/// `mean ± std` as the table prints it.
fn cell(stat: &Value) -> String {
    match stat.at("std") {
        Value::Null => format!("{:.2}", stat.at("mean").num()),
        s => format!("{:.2} ± {:.2}", stat.at("mean").num(), s.num()),
    }
}

/// Runs the evaluation of the end-to-end test, writing JSON to `json`.
fn run_eval(model: &Path, json: &Path) -> (String, String) {
    let out = mast_eval(&[
        "--model",
        model.to_str().unwrap(),
        "--agents",
        "model,goal-follower,oracle",
        "--episodes",
        "3",
        "--seeds",
        "2",
        "--envs",
        "2",
        "--namespace",
        "e2e/eval",
        "--json",
        json.to_str().unwrap(),
        // The cpu preset takes 64² images.
        "--set",
        "sim.camera.width=64",
        "--set",
        "sim.camera.height=64",
        "--set",
        "sim.houses=4",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(out.status.success(), "mast eval failed: {stderr}");
    (
        stdout,
        std::fs::read_to_string(json).expect("the JSON file"),
    )
}

#[test]
fn eval_scores_every_row_on_the_same_episodes_and_repeats_exactly() {
    for bin in ["mast-sim", "mast-mapper", "mast-policy"] {
        common::binary(bin);
    }
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("rgbd.onnx");
    let made = Command::new(common::binary("mast-policy"))
        .args(["init-model", "--variant", "rgbd", "--seed", "7", "--out"])
        .arg(&model)
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );

    let (stdout, text) = run_eval(&model, &dir.path().join("a.json"));
    let json: Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("invalid JSON ({e}): {text}"));
    assert_eq!(json.at("split").str(), "val");
    assert_eq!(json.at("episodes_per_seed").int(), 3);
    assert_eq!(json.at("envs").int(), 2);
    assert_eq!(
        json.at("seeds")
            .arr()
            .iter()
            .map(Value::int)
            .collect::<Vec<_>>(),
        [0, 1]
    );
    assert_eq!(json.at("std").str(), "sample");
    let rows = json.at("rows").arr();
    let agents: Vec<&str> = rows.iter().map(|r| r.at("agent").str()).collect();
    assert_eq!(agents, ["model", "goal-follower", "oracle"]);

    // Every row and seed: 3 episodes, the same ones (by dataset number,
    // house and index) for every agent; the two seeds play different ones.
    let episode_set = |run: &Value| -> Vec<(u64, u64, u64)> {
        run.at("episodes")
            .arr()
            .iter()
            .map(|e| {
                (
                    e.at("dataset_index").int(),
                    e.at("house").int(),
                    e.at("index").int(),
                )
            })
            .collect()
    };
    let reference: Vec<Vec<(u64, u64, u64)>> =
        rows[0].at("runs").arr().iter().map(episode_set).collect();
    assert_eq!(reference.len(), 2);
    assert_eq!(
        reference[0].iter().map(|e| e.0).collect::<Vec<_>>(),
        [0, 1, 2]
    );
    assert_eq!(
        reference[1].iter().map(|e| e.0).collect::<Vec<_>>(),
        [3, 4, 5]
    );
    for row in rows {
        let runs = row.at("runs").arr();
        assert_eq!(runs.len(), 2);
        for (seed, run) in runs.iter().enumerate() {
            assert_eq!(run.at("seed").int(), seed as u64);
            assert_eq!(
                episode_set(run),
                reference[seed],
                "{} seed {seed}",
                row.at("agent").str()
            );
        }
        // The per-seed values are the episode means, and the row's mean is theirs.
        for metric in ["success", "spl", "soft_spl"] {
            let per_seed: Vec<f64> = runs.iter().map(|r| r.at(metric).num()).collect();
            let stat = row.at(metric);
            assert_eq!(
                stat.at("per_seed")
                    .arr()
                    .iter()
                    .map(Value::num)
                    .collect::<Vec<_>>(),
                per_seed
            );
            let mean = per_seed.iter().sum::<f64>() / 2.0;
            assert!((stat.at("mean").num() - mean).abs() < 1e-12, "{metric}");
            let std = (per_seed[0] - per_seed[1]).abs() / 2f64.sqrt();
            assert!((stat.at("std").num() - std).abs() < 1e-12, "{metric}");
        }
    }

    // The oracle: every episode succeeds, on a near-shortest path.
    let oracle = &rows[2];
    for run in oracle.at("runs").arr() {
        assert_eq!(run.at("success").num(), 1.0, "{run}");
        assert!(run.at("spl").num() > 0.9, "{run}");
    }
    assert_eq!(oracle.at("success").at("mean").num(), 1.0);
    assert!(oracle.at("spl").at("mean").num() > 0.9);

    // The table says what the JSON says.
    let table = table_rows(&stdout);
    assert_eq!(table.len(), 3, "{stdout}");
    for row in rows {
        let label = row.at("label").str();
        let cells = table
            .get(label)
            .unwrap_or_else(|| panic!("no row {label:?} in {stdout}"));
        assert_eq!(cells[1], cell(row.at("success")), "{stdout}");
        assert_eq!(cells[2], cell(row.at("spl")), "{stdout}");
        assert_eq!(cells[3], cell(row.at("soft_spl")), "{stdout}");
        assert_eq!(cells[4], "3×2", "{stdout}");
    }
    assert!(table.contains_key("model (rgbd.onnx)"), "{stdout}");

    // Deterministic: a second run reports exactly the same.
    let (stdout2, text2) = run_eval(&model, &dir.path().join("b.json"));
    assert_eq!(text, text2, "the JSON differs between two runs");
    assert_eq!(stdout, stdout2, "the table differs between two runs");
}

#[test]
fn eval_refuses_bad_arguments_before_starting_anything() {
    let cases: [(&[&str], &str); 8] = [
        (
            &["--model", "/nonexistent/m.onnx"],
            "--model /nonexistent/m.onnx: no such file",
        ),
        (
            &["--agents", "oracle,greedy"],
            "--agents greedy: unknown agent",
        ),
        (&["--agents", "oracle,oracle"], "oracle is listed twice"),
        (&["--agents", "model"], "--agents model: needs --model"),
        (&["--episodes", "0"], "--episodes 0"),
        (&["--seeds", "0"], "--seeds 0"),
        (&["--split", "holdout"], "--split holdout: unknown split"),
        (&["--set", "sim.num_envs=4"], "use --envs"),
    ];
    for (args, expected) in cases {
        let out = mast_eval(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} was accepted");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
        assert!(out.stdout.is_empty(), "{args:?} printed a table");
    }
}

#[test]
fn eval_says_when_the_model_cannot_read_the_observations() {
    for bin in ["mast-sim", "mast-mapper", "mast-policy"] {
        common::binary(bin);
    }
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("rgbd.onnx");
    let made = Command::new(common::binary("mast-policy"))
        .args(["init-model", "--variant", "rgbd", "--out"])
        .arg(&model)
        .output()
        .unwrap();
    assert!(made.status.success());
    // The sim's default 128² camera against a model made for 64².
    let out = mast_eval(&[
        "--model",
        model.to_str().unwrap(),
        "--agents",
        "model",
        "--episodes",
        "1",
        "--seeds",
        "1",
        "--namespace",
        "e2e/eval-mismatch",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    // The policy and the sim disagree on the image size, and whichever
    // started second refuses to join, naming both (docs/protocol.md,
    // "Agreement").
    assert!(
        stderr.contains("refusing to join")
            && stderr.contains("camera = 128x128")
            && stderr.contains("camera = 64x64"),
        "{stderr}"
    );
}
