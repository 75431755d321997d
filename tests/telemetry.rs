//! Rerun telemetry for real: `mast train --rrd DIR` runs every service as a
//! local process with the save sink, and the `.rrd` files they leave are read
//! back with the `rerun-sdk` Python API (`scripts/rrd-entities`): one
//! recording under application id `mast`, holding every entity of
//! docs/telemetry.md with the archetype it is documented with.

mod common;

use serde_json::Value;
use std::path::Path;
use std::process::Command;

/// Every entity a MaAST training run must leave, with the archetype of the
/// components it must carry (docs/telemetry.md, "What is logged").
const ENTITIES: &[(&str, &str)] = &[
    ("/env/0/world/house", "Boxes3D"),
    ("/env/0/world/agent", "Points3D"),
    ("/env/0/world/agent/heading", "Arrows3D"),
    ("/env/0/world/path", "LineStrips3D"),
    ("/env/0/world/goal", "Points3D"),
    ("/env/0/plan/house", "Boxes2D"),
    ("/env/0/plan/agent", "Points2D"),
    ("/env/0/plan/agent/heading", "Arrows2D"),
    ("/env/0/plan/path", "LineStrips2D"),
    ("/env/0/plan/goal", "Points2D"),
    ("/env/0/camera/rgb", "Image"),
    ("/env/0/camera/depth", "DepthImage"),
    ("/env/0/camera/semantic", "SegmentationImage"),
    ("/env/0/episode/success", "Scalars"),
    ("/env/0/episode/spl", "Scalars"),
    ("/env/0/map/semantic", "SegmentationImage"),
    ("/env/0/map/occupancy", "SegmentationImage"),
    ("/env/0/map/attention", "Image"),
    ("/env/0/camera/attention", "Image"),
    ("/env/0/policy/action", "TextLog"),
    ("/env/0/policy/probabilities", "BarChart"),
    ("/env/0/policy/value", "Scalars"),
    ("/trainer/loss/policy", "Scalars"),
    ("/trainer/loss/value", "Scalars"),
    ("/trainer/entropy", "Scalars"),
    ("/trainer/learning_rate", "Scalars"),
    ("/trainer/steps_per_s", "Scalars"),
    ("/", "AnnotationContext"),
];

fn rrd_entities(files: &[std::path::PathBuf]) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/rrd-entities");
    let out = Command::new(script)
        .args(files)
        .output()
        .expect("scripts/rrd-entities runs");
    assert!(
        out.status.success(),
        "rrd-entities failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("rrd-entities prints JSON")
}

#[test]
fn a_training_run_saves_one_recording_with_every_entity() {
    for s in ["mast-sim", "mast-mapper", "mast-policy", "mast-trainer"] {
        common::binary(s);
    }
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    let rrd = tmp.path().join("rrd");
    let router = format!("tcp/127.0.0.1:{}", common::free_port());
    // MaAST (map Transformer: attention is logged), 2 envs × 16 steps per
    // update, 3 updates; the tiny task's episodes end within the run.
    let o = Command::new(env!("CARGO_BIN_EXE_mast"))
        .args(["train", "--variant", "mast", "--envs", "2", "--steps", "96"])
        .args(["--config", "configs/tiny.toml"])
        .args(["--set", "ppo.rollout_length=16"])
        .args(["--namespace", "e2e/telemetry", "--router", &router])
        .arg("--out")
        .arg(&run)
        .arg("--rrd")
        .arg(&rrd)
        .output()
        .expect("mast runs");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "mast train failed: {stderr}");

    let mut files: Vec<_> = std::fs::read_dir(&rrd)
        .expect("the rrd directory exists")
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let names: Vec<String> = files
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        ["mapper.rrd", "policy.rrd", "sim.rrd", "trainer.rrd"],
        "one file per service"
    );

    let info = rrd_entities(&files);
    let recs = info["recordings"].as_object().expect("recordings");
    assert_eq!(
        recs.len(),
        1,
        "all services log into ONE recording: {:?}",
        recs.keys().collect::<Vec<_>>()
    );
    let (id, rec) = recs.iter().next().unwrap();
    // The launcher's id: `<run id>-<start time, unix seconds>`.
    let started = id
        .strip_prefix("train-0-")
        .and_then(|t| t.parse::<u64>().ok());
    assert!(started.is_some(), "the launcher's recording id: {id}");
    assert_eq!(rec["application_id"], "mast");
    assert_eq!(rec["files"].as_array().unwrap().len(), 4);
    let entities = rec["entities"].as_object().expect("entities");
    let mut missing = Vec::new();
    for (path, archetype) in ENTITIES {
        let ok = entities
            .get(*path)
            .and_then(Value::as_array)
            .is_some_and(|c| {
                c.iter()
                    .filter_map(Value::as_str)
                    .any(|c| c.starts_with(&format!("{archetype}:")))
            });
        if !ok {
            missing.push(format!("{path} ({archetype}): {:?}", entities.get(*path)));
        }
    }
    assert!(
        missing.is_empty(),
        "missing or wrong entities:\n{}\nall: {:?}",
        missing.join("\n"),
        entities.keys().collect::<Vec<_>>()
    );
    // Only env 0 is logged by default (telemetry.envs = 1).
    assert!(
        !entities.keys().any(|e| e.starts_with("/env/1/")),
        "env 1 is not logged"
    );
    let timelines: Vec<&str> = rec["timelines"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    for t in ["sim_step", "step", "episode", "update", "log_time"] {
        assert!(timelines.contains(&t), "timeline {t} in {timelines:?}");
    }
    // Images every step (telemetry.image_every = 1): as many rgb as depth
    // and semantic frames, and at least env 0's share of the 96 steps
    // trained on (the sim steps on while the trainer updates).
    let rows = rec["rows"].as_object().unwrap();
    let rgb = rows["/env/0/camera/rgb"].as_u64().unwrap();
    assert!(rgb >= 40, "rgb rows: {rgb}");
    assert_eq!(rows["/env/0/camera/depth"].as_u64(), Some(rgb));
    assert_eq!(rows["/env/0/camera/semantic"].as_u64(), Some(rgb));
    assert_eq!(
        rows["/trainer/entropy"].as_u64(),
        Some(3),
        "one point per update"
    );
}
