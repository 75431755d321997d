//! The `mast-sim` tools as a user runs them: export-scene, render, episodes,
//! and the errors for bad arguments and configuration.

use std::path::Path;
use std::process::{Command, Output};

fn sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mast-sim"))
        .args(args)
        .output()
        .expect("mast-sim runs")
}

fn read_png(path: &Path) -> (png::OutputInfo, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info, buf)
}

#[test]
fn export_scene_writes_a_glb_with_one_node_per_object() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("house.glb");
    let o = sim(&[
        "export-scene",
        "--split",
        "val",
        "--house",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let loaded = mast_scene::io::load_scene(&out).unwrap();
    let generated = mast_sim::simulator::House::generated(
        mast_scene::split::Split::Val,
        2,
        &Default::default(),
        &Default::default(),
    );
    assert_eq!(loaded.objects.len(), generated.scene.objects.len());
    for (a, b) in loaded.objects.iter().zip(&generated.scene.objects) {
        assert_eq!(a.class, b.class);
        let (lo_a, hi_a) = a.shape.bounds();
        let (lo_b, hi_b) = b.shape.bounds();
        for k in 0..3 {
            assert!((lo_a[k] - lo_b[k]).abs() < 1e-5 && (hi_a[k] - hi_b[k]).abs() < 1e-5);
        }
    }
}

#[test]
fn render_writes_the_documented_files() {
    let dir = tempfile::tempdir().unwrap();
    let o = sim(&[
        "render",
        "--split",
        "val",
        "--house",
        "2",
        "--pose",
        "5,0,5,0",
        "--size",
        "64",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (rgb, _) = read_png(&dir.path().join("rgb.png"));
    assert_eq!(
        (rgb.width, rgb.height, rgb.color_type, rgb.bit_depth),
        (64, 64, png::ColorType::Rgb, png::BitDepth::Eight)
    );
    let (depth, mm) = read_png(&dir.path().join("depth.png"));
    assert_eq!(
        (depth.color_type, depth.bit_depth),
        (png::ColorType::Grayscale, png::BitDepth::Sixteen)
    );
    let (sem, classes) = read_png(&dir.path().join("semantic.png"));
    assert_eq!(
        (sem.color_type, sem.bit_depth),
        (png::ColorType::Grayscale, png::BitDepth::Eight)
    );
    assert!(classes.iter().all(|&c| c <= 41));
    let cam: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("camera.json")).unwrap()).unwrap();
    assert_eq!(cam["width"], 64);
    assert_eq!(cam["fx"], 32.0);
    // The same view rendered in-process gives the same depth, in millimetres.
    let house = mast_sim::simulator::House::generated(
        mast_scene::split::Split::Val,
        2,
        &Default::default(),
        &Default::default(),
    );
    let spec = mast_sim::camera::CameraSpec::square(64);
    let frame = mast_sim::camera::render(
        &house.world,
        &spec,
        &mast_msgs::Pose {
            position: [5.0, 0.0, 5.0],
            yaw: 0.0,
        },
    );
    for (i, d) in frame.depth.iter().enumerate() {
        let png_mm = u16::from_be_bytes([mm[2 * i], mm[2 * i + 1]]);
        assert_eq!(png_mm, (d * 1000.0).round() as u16, "pixel {i}");
    }
    assert_eq!(classes, frame.semantic);
    // camera_to_world: translation is the camera centre at 1.25 m.
    assert_eq!(cam["camera_to_world"][1][3], 1.25);
}

#[test]
fn episodes_are_listed_reproducibly_and_follow_the_rules() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.jsonl");
    let b = dir.path().join("b.jsonl");
    for out in [&a, &b] {
        let o = sim(&[
            "episodes",
            "--split",
            "val",
            "--count",
            "6",
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let text = std::fs::read_to_string(&a).unwrap();
    assert_eq!(text, std::fs::read_to_string(&b).unwrap());
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 6);
    for e in &lines {
        let g = e["geodesic_distance"].as_f64().unwrap();
        let eu = e["euclidean_distance"].as_f64().unwrap();
        assert!((1.0..=30.0).contains(&g) && g >= 1.1 * eu - 1e-4, "{e}");
        assert_eq!(e["split"], "val");
    }
}

#[test]
fn bad_arguments_and_config_give_clear_errors() {
    let o = sim(&["render", "--pose", "1,2,3", "--out", "/tmp/never"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("X,Y,Z,YAW"));

    let o = sim(&[
        "--set",
        "sim.num_env=3",
        "episodes",
        "--out",
        "/tmp/never.jsonl",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("num_env"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    let o = sim(&[
        "--set",
        "sim.num_envs=0",
        "episodes",
        "--out",
        "/tmp/never.jsonl",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("sim.num_envs"));

    let o = sim(&[
        "--set",
        "sim.scene_file=\"/nonexistent/house.glb\"",
        "episodes",
        "--out",
        "/tmp/never.jsonl",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/house.glb"));

    let o = sim(&[
        "--config",
        "/nonexistent/mast.toml",
        "episodes",
        "--out",
        "/tmp/never.jsonl",
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/mast.toml"));
}

#[test]
fn a_loaded_glb_is_a_playable_scene() {
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("h.glb");
    assert!(sim(&[
        "export-scene",
        "--split",
        "test",
        "--house",
        "1",
        "--out",
        glb.to_str().unwrap()
    ])
    .status
    .success());
    let out = dir.path().join("e.jsonl");
    let set = format!("sim.scene_file=\"{}\"", glb.display());
    let o = sim(&[
        "--set",
        &set,
        "episodes",
        "--count",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&out).unwrap();
    assert_eq!(text.lines().count(), 3);
    assert!(text.contains("\"split\":\"file\""));
}

#[test]
fn print_config_shows_the_layers_and_round_trips_through_a_file() {
    let o = sim(&[
        "--set",
        "sim.num_envs=7",
        "--set",
        "sim.task.sliding=false",
        "print-config",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("num_envs = 7") && text.contains("sliding = false"),
        "{text}"
    );
    assert!(
        text.contains("cell_size = 0.05"),
        "floats print in their short form: {text}"
    );
    // Feeding the printed file back gives the same configuration.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("mast.toml");
    std::fs::write(&file, &text).unwrap();
    let again = sim(&["--config", file.to_str().unwrap(), "print-config"]);
    assert_eq!(String::from_utf8(again.stdout).unwrap(), text);
    // An environment variable beats the file; a flag beats both.
    let env = Command::new(env!("CARGO_BIN_EXE_mast-sim"))
        .env("MAST_SIM__NUM_ENVS", "9")
        .args(["--config", file.to_str().unwrap(), "print-config"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&env.stdout).contains("num_envs = 9"));
    let flag = Command::new(env!("CARGO_BIN_EXE_mast-sim"))
        .env("MAST_SIM__NUM_ENVS", "9")
        .args([
            "--config",
            file.to_str().unwrap(),
            "--set",
            "sim.num_envs=3",
            "print-config",
        ])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&flag.stdout).contains("num_envs = 3"));
}
