//! `mast-sim episodes`: the first episodes of the schedule written out,
//! as JSON lines (with the rooms a generated house's start and goal lie
//! in) or as a Habitat PointNav v1 dataset, optionally with the houses
//! they play in, so that a run's episodes can be inspected or played
//! again from files.

use super::{io_err, source_of, ToolError};
use crate::simulator::{SimConfig, SimError};
use mast_scene::split::Split;
use serde::Serialize;
use std::io::Write;
use std::path::Path;

#[derive(Serialize)]
struct EpisodeLine {
    split: String,
    house: u32,
    index: u32,
    scene: String,
    start: [f32; 3],
    start_yaw: f32,
    goal: [f32; 3],
    geodesic_distance: f32,
    euclidean_distance: f32,
    /// The rooms of a generated house holding the start and the goal (their
    /// index in the floor plan; `None` in a doorway, a wall's thickness or a
    /// scene from a file, which has no plan).
    start_room: Option<usize>,
    goal_room: Option<usize>,
}

/// The room of `scene`'s floor plan holding floor point `p`.
fn room_of(scene: &mast_scene::Scene, p: [f32; 3]) -> Option<usize> {
    scene
        .rooms
        .iter()
        .position(|r| p[0] >= r.min[0] && p[0] <= r.max[0] && p[2] >= r.min[1] && p[2] <= r.max[1])
}

/// How `episodes` writes its file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EpisodeFormat {
    /// One JSON object per line (house, start, yaw, goal, distances).
    Jsonl,
    /// Habitat's PointNav v1 dataset (`{"episodes": [...]}`, gzipped when
    /// the file name ends in `.gz`).
    Habitat,
}

/// `episodes`: the first `count` episodes of the schedule over the houses
/// of `split` (house `g mod houses`, index `g div houses`; a dataset's
/// episodes in file order). With `export_scenes`, every house they play in
/// is also written there as `{split}/house-{k}.glb`, so that the Habitat
/// file and that folder play again through `sim.episodes_file` and
/// `sim.scenes_dir`.
pub fn list_episodes(
    cfg: &SimConfig,
    split: Split,
    count: u32,
    format: EpisodeFormat,
    export_scenes: Option<&Path>,
    out: &Path,
) -> Result<(), ToolError> {
    let source = source_of(cfg, split)?;
    let mut episodes = Vec::with_capacity(count as usize);
    for g in 0..count as u64 {
        let (house, spec) = source.episode(g)?;
        episodes.push((spec, house));
    }
    if let Some(dir) = export_scenes {
        let mut written = std::collections::BTreeSet::new();
        for (spec, house) in &episodes {
            if written.insert(spec.reference.house) {
                let path = dir.join(source.scene_id(spec.reference.house));
                if let Some(parent) = path.parent() {
                    std::fs::create_dir_all(parent).map_err(io_err(parent))?;
                }
                mast_scene::io::export_glb(&house.scene, &path).map_err(SimError::from)?;
            }
        }
        eprintln!("wrote {} scenes under {}", written.len(), dir.display());
    }
    match format {
        EpisodeFormat::Habitat => {
            let with_ids: Vec<_> = episodes
                .into_iter()
                .map(|(spec, _)| {
                    let id = source.scene_id(spec.reference.house);
                    (spec, id)
                })
                .collect();
            crate::dataset::write_habitat(&crate::dataset::to_habitat(&with_ids), out)
                .map_err(io_err(out))?;
        }
        EpisodeFormat::Jsonl => {
            let file = std::fs::File::create(out).map_err(io_err(out))?;
            let mut w = std::io::BufWriter::new(file);
            for (e, house) in &episodes {
                let line = EpisodeLine {
                    split: e.reference.split.clone(),
                    house: e.reference.house,
                    index: e.reference.index,
                    scene: house.scene.name.clone(),
                    start: e.start,
                    start_yaw: e.start_yaw,
                    goal: e.goal,
                    geodesic_distance: e.geodesic_distance,
                    euclidean_distance: e.euclidean_distance,
                    start_room: room_of(&house.scene, e.start),
                    goal_room: room_of(&house.scene, e.goal),
                };
                writeln!(
                    w,
                    "{}",
                    serde_json::to_string(&line).expect("plain data serialises")
                )
                .map_err(io_err(out))?;
            }
            w.flush().map_err(io_err(out))?;
        }
    }
    eprintln!("wrote {count} episodes to {}", out.display());
    Ok(())
}
