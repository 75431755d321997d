//! Habitat episode datasets end to end, without the bus: our episodes
//! written in Habitat's format with their houses exported as GLB play again,
//! start for start, through `sim.episodes_file` and `sim.scenes_dir`; a
//! folder of scenes is a split; a dataset whose episode cannot be played
//! stops the sim with the file, the episode and the field.

use mast_msgs::mpcat40 as c;
use mast_scene::split::Split;
use mast_scene::{Scene, SceneObject};
use mast_sim::dataset::{EpisodeDataset, SNAP_DISTANCE};
use mast_sim::simulator::{HouseSource, SimConfig, Simulator};
use mast_sim::tools::{self, EpisodeFormat};
use std::path::Path;

/// Two val houses, short episodes: cheap to build and to play.
fn config() -> SimConfig {
    let mut cfg = SimConfig {
        num_envs: 2,
        split: Split::Val,
        houses: 2,
        ..SimConfig::default()
    };
    cfg.camera.width = 16;
    cfg.camera.height = 16;
    cfg.task.min_geodesic = 1.0;
    cfg.task.max_geodesic = 4.0;
    cfg
}

#[test]
fn our_episodes_written_as_habitat_play_again_start_for_start() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config();
    let file = dir.path().join("val.json.gz");
    tools::list_episodes(
        &cfg,
        Split::Val,
        6,
        EpisodeFormat::Habitat,
        Some(dir.path()),
        &file,
    )
    .unwrap();
    assert!(
        dir.path().join("val/house-0.glb").is_file()
            && dir.path().join("val/house-1.glb").is_file()
    );
    let gz = std::fs::read(&file).unwrap();
    assert_eq!(&gz[..2], &[0x1f, 0x8b], "a .gz name gets a gzip file");

    // The file holds exactly the generated episodes.
    let generated = HouseSource::new(&cfg).unwrap();
    let d = EpisodeDataset::load(&file, Some(dir.path())).unwrap();
    assert_eq!(d.split, "val");
    assert_eq!(d.episodes.len(), 6);
    assert_eq!(d.scenes.len(), 2);
    for (g, e) in d.episodes.iter().enumerate() {
        let (_, spec) = generated.episode(g as u64).unwrap();
        assert_eq!(e.id, g.to_string());
        assert_eq!(e.scene as u32, spec.reference.house);
        assert_eq!((e.start, e.goal), (spec.start, spec.goal));
        assert!(
            (e.start_yaw - spec.start_yaw).abs() < 1e-5,
            "{} vs {}",
            e.start_yaw,
            spec.start_yaw
        );
        assert_eq!(e.recorded_geodesic, Some(spec.geodesic_distance));
    }

    // Played from the files, the envs start where the generated episodes do
    // (or on the nearest navigable cell: the exported houses are meshes,
    // whose grid is built a little more conservatively than boxes').
    let played = SimConfig {
        episodes_file: Some(file.clone()),
        scenes_dir: Some(dir.path().to_path_buf()),
        ..cfg.clone()
    };
    let sim = Simulator::new(played.clone(), "dataset-test").unwrap();
    for (k, obs) in sim.observe_all().iter().enumerate() {
        let e = &d.episodes[k];
        let p = obs.pose.position;
        let off = ((p[0] - e.start[0]).powi(2) + (p[2] - e.start[2]).powi(2)).sqrt();
        assert!(
            off <= SNAP_DISTANCE,
            "env {k} starts {off} m from its episode's start"
        );
        assert!((obs.pose.yaw - e.start_yaw).abs() < 1e-5);
        assert_eq!(obs.episode.split, "val");
        assert_eq!(obs.episode.index, k as u32);
    }

    // The recorded geodesics against the ones on the imported meshes' grid.
    let check = tools::check_episodes(&played).unwrap();
    assert_eq!((check.episodes, check.recorded), (6, 6));
    assert!(
        check.max_abs_diff < 0.5 && check.mean_rel_diff < 0.1,
        "box grid vs mesh grid geodesics disagree: mean {} m, max {} m",
        check.mean_abs_diff,
        check.max_abs_diff
    );
    eprintln!(
        "round trip: mean |diff| {:.3} m, max {:.3} m, {} of 6 snapped",
        check.mean_abs_diff, check.max_abs_diff, check.snapped
    );

    // The folder alone is a split: house k is its k-th scene file.
    let folder = SimConfig {
        scenes_dir: Some(dir.path().to_path_buf()),
        houses: 100,
        ..cfg
    };
    let source = HouseSource::new(&folder).unwrap();
    assert_eq!(source.house_count(), 2, "capped by the files there");
    let h = source.house(1).unwrap();
    assert_eq!(h.scene.name, "house-1");
    assert_eq!(h.split, "val");
    let err = HouseSource::new(&SimConfig {
        split: Split::Test,
        ..folder
    })
    .err()
    .unwrap();
    assert!(err.to_string().contains("test"), "{err}");
}

/// A floor split in two by a full-height wall at x = 3: two islands.
fn two_islands(path: &Path) {
    let scene = Scene {
        name: "islands".into(),
        objects: vec![
            SceneObject::boxed(c::FLOOR, [0.0, -0.1, 0.0], [6.0, 0.0, 4.0]),
            SceneObject::boxed(c::WALL, [2.9, 0.0, 0.0], [3.1, 2.6, 4.0]),
        ],
        rooms: vec![],
        textures: Vec::new(),
    };
    mast_scene::io::export_glb(&scene, path).unwrap();
}

fn dataset(dir: &Path, start: [f32; 3], goal: [f32; 3]) -> std::path::PathBuf {
    let path = dir.join("bad.json");
    let json = format!(
        r#"{{"episodes": [{{"episode_id": "ep-9", "scene_id": "islands.glb",
            "start_position": {start:?}, "start_rotation": [0, 0, 0, 1],
            "goals": [{{"position": {goal:?}, "radius": null}}], "info": {{"geodesic_distance": 1.0}}}}]}}"#
    );
    std::fs::write(&path, json).unwrap();
    path
}

#[test]
fn an_episode_the_scene_cannot_play_stops_the_sim_by_name() {
    let dir = tempfile::tempdir().unwrap();
    two_islands(&dir.path().join("islands.glb"));
    let cfg = |file| SimConfig {
        episodes_file: Some(file),
        scenes_dir: Some(dir.path().to_path_buf()),
        ..config()
    };
    let playable = dataset(dir.path(), [1.0, 0.0, 2.0], [2.0, 0.0, 1.0]);
    let check = tools::check_episodes(&cfg(playable)).unwrap();
    assert!(
        check.rows[0].ours > 1.4 && check.rows[0].ours < 1.5,
        "{:?}",
        check.rows[0]
    );
    assert!((check.mean_abs_diff - (check.rows[0].ours as f64 - 1.0)).abs() < 1e-6);

    for (start, goal, field, why) in [
        (
            [1.0, 0.0, 2.0],
            [5.0, 0.0, 2.0],
            "goals[0].position",
            "unreachable",
        ),
        (
            [3.0, 0.0, 2.0],
            [1.0, 0.0, 1.0],
            "start_position",
            "off the navigable area",
        ),
        (
            [1.0, 0.0, 2.0],
            [9.0, 0.0, 2.0],
            "goals[0].position",
            "off the navigable area",
        ),
    ] {
        let file = dataset(dir.path(), start, goal);
        let err = Simulator::new(cfg(file.clone()), "dataset-test")
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains(&file.display().to_string())
                && err.contains(&format!("episode ep-9: {field}:"))
                && err.contains(why),
            "{err}"
        );
    }
}
