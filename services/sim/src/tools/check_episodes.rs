//! `mast-sim check-episodes`: a Habitat PointNav v1 dataset played onto
//! this sim's navigation grids, to find the episodes it cannot play and
//! how far its geodesic distances are from the ones the file records.

use super::ToolError;
use crate::simulator::{HouseSource, SimConfig, SimError};
use serde::Serialize;

/// One episode of `check-episodes`.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeCheck {
    pub episode_id: String,
    pub scene: String,
    /// The geodesic distance the file records.
    pub recorded: Option<f32>,
    /// The geodesic distance on this sim's grid.
    pub ours: f32,
    /// Whether the start or the goal was moved onto the navigable area.
    pub snapped: bool,
}

/// What `check-episodes` found.
#[derive(Debug, Clone, Serialize)]
pub struct DatasetCheck {
    pub episodes: usize,
    /// Episodes whose file records a geodesic distance.
    pub recorded: usize,
    pub snapped: usize,
    /// Mean and largest |ours − recorded|, metres, and the mean of
    /// |ours − recorded| / recorded.
    pub mean_abs_diff: f64,
    pub max_abs_diff: f64,
    pub mean_rel_diff: f64,
    pub rows: Vec<EpisodeCheck>,
}

/// `check-episodes`: plays every episode of the configured dataset onto its
/// scene's grid (failing, by file, episode and field, on the first that
/// cannot be played) and compares its recorded geodesic distances with this
/// sim's.
pub fn check_episodes(cfg: &SimConfig) -> Result<DatasetCheck, ToolError> {
    if cfg.episodes_file.is_none() {
        return Err(ToolError::Arg(
            "check-episodes needs a dataset: --file or sim.episodes_file".into(),
        ));
    }
    let source = HouseSource::new(cfg)?;
    let d = source.dataset().expect("episodes_file gives a dataset");
    let mut rows = Vec::with_capacity(d.episodes.len());
    for (scene, path) in d.scenes.iter().enumerate() {
        let house = source.house(scene as u32)?;
        for i in d.episodes_of(scene) {
            let spec = d.spec(i, &house.grid).map_err(SimError::from)?;
            let e = &d.episodes[i];
            let moved = |a: [f32; 3], b: [f32; 3]| a[0] != b[0] || a[2] != b[2];
            rows.push(EpisodeCheck {
                episode_id: e.id.clone(),
                scene: path.display().to_string(),
                recorded: e.recorded_geodesic,
                ours: spec.geodesic_distance,
                snapped: moved(spec.start, e.start) || moved(spec.goal, e.goal),
            });
        }
    }
    let diffs: Vec<(f64, f64)> = rows
        .iter()
        .filter_map(|r| {
            r.recorded
                .map(|g| (g as f64, (r.ours as f64 - g as f64).abs()))
        })
        .collect();
    let n = diffs.len().max(1) as f64;
    Ok(DatasetCheck {
        episodes: rows.len(),
        recorded: diffs.len(),
        snapped: rows.iter().filter(|r| r.snapped).count(),
        mean_abs_diff: diffs.iter().map(|d| d.1).sum::<f64>() / n,
        max_abs_diff: diffs.iter().map(|d| d.1).fold(0.0, f64::max),
        mean_rel_diff: diffs.iter().map(|d| d.1 / d.0.max(1e-6)).sum::<f64>() / n,
        rows,
    })
}
