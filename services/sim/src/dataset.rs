//! Habitat's PointNav v1 episode datasets: read `{split}.json.gz` (and the
//! per-scene `content/*.json.gz` layout), resolve each `scene_id` against a
//! scenes directory, check the episodes against the scene they play in, and
//! write our own episodes in the same format.
//!
//! The format (habitat-lab's `PointNavDatasetV1`): a JSON object whose
//! `episodes` list holds `{episode_id, scene_id, start_position [x, y, z],
//! start_rotation [x, y, z, w], goals: [{position, radius}], info:
//! {geodesic_distance}}`. Habitat's world is Y up with the agent looking
//! along −Z at the identity rotation, as here, so a rotation about +Y by θ
//! is this sim's yaw θ (docs/scenes-files.md, "Episode datasets").
//!
//! A file is gzip when it starts with gzip's magic bytes, plain JSON
//! otherwise. Decompressed files are read up to [`MAX_FILE_BYTES`], so a
//! corrupt or hostile file cannot exhaust memory.

use crate::navgrid::NavGrid;
use crate::task::{wrap_angle, Episode, EpisodeSpec};
use mast_msgs::EpisodeRef;
use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::{Component, Path, PathBuf};

/// The most bytes one dataset file may hold once decompressed (1 GiB;
/// Habitat's largest PointNav split, HM3D train, is about 0.3 GiB).
pub const MAX_FILE_BYTES: u64 = 1 << 30;

/// How far a start or goal may lie from the navigable area and still be
/// played, moved to the nearest navigable cell centre, metres. Habitat's
/// navmesh and this sim's grid keep the same agent radius from walls but
/// are built differently, so points on one's edge can fall just off the
/// other's.
pub const SNAP_DISTANCE: f32 = 0.15;

/// How far from the floor (`y = 0`) a position may be, metres. The grid
/// covers one floor.
pub const FLOOR_TOLERANCE: f32 = 0.5;

/// A rotation must be a unit quaternion to within this.
const UNIT_TOLERANCE: f32 = 1e-2;

/// A rotation may tilt the agent off the vertical axis by at most this much
/// (|x|, |z| of the unit quaternion).
const TILT_TOLERANCE: f32 = 1e-3;

/// What is wrong with a dataset: the message names the file and, where it
/// concerns one, the episode and the field.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: larger than {} bytes once decompressed", .path.display(), MAX_FILE_BYTES)]
    TooLarge { path: PathBuf },
    #[error("{}: not a PointNav v1 dataset: {why}", .path.display())]
    Format { path: PathBuf, why: String },
    #[error("{}: episode {episode}: {field}: {why}", .path.display())]
    Episode {
        path: PathBuf,
        episode: String,
        field: &'static str,
        why: String,
    },
}

/// One Habitat episode as stored (the fields this task reads; others, such
/// as `shortest_paths`, are ignored on reading and not written).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HabitatEpisode {
    /// A string in habitat-lab; some datasets store a number.
    pub episode_id: serde_json::Value,
    pub scene_id: String,
    pub start_position: Vec<f32>,
    /// Quaternion coefficients `[x, y, z, w]`.
    pub start_rotation: Vec<f32>,
    pub goals: Vec<HabitatGoal>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<HabitatInfo>,
}

/// A goal: PointNav v1 episodes have one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HabitatGoal {
    pub position: Vec<f32>,
    /// Unused by PointNav's success measure (`sim.task.success_distance`
    /// decides); kept for the round trip.
    #[serde(default)]
    pub radius: Option<f32>,
}

/// The episode's recorded measures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HabitatInfo {
    #[serde(default)]
    pub geodesic_distance: Option<f32>,
}

/// A dataset file's top level.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct HabitatFile {
    pub episodes: Vec<HabitatEpisode>,
}

/// One episode, checked and converted to this sim's terms.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetEpisode {
    /// The episode's `episode_id` as text.
    pub id: String,
    /// Index into [`EpisodeDataset::scenes`].
    pub scene: usize,
    pub start: [f32; 3],
    /// Heading, radians, this sim's convention (0 looks along −Z, positive
    /// turns left).
    pub start_yaw: f32,
    pub goal: [f32; 3],
    /// The geodesic distance the file records, if it does.
    pub recorded_geodesic: Option<f32>,
}

/// A PointNav v1 dataset, every episode converted, every scene resolved.
#[derive(Debug, Clone)]
pub struct EpisodeDataset {
    /// The file it came from.
    pub path: PathBuf,
    /// The split name: the file name up to its first `.` (`val` for
    /// `val.json.gz`).
    pub split: String,
    /// The scene files, in order of first appearance.
    pub scenes: Vec<PathBuf>,
    /// The episodes, in file order (per-scene files in name order).
    pub episodes: Vec<DatasetEpisode>,
}

/// Reads a file, gunzipping it when it starts with gzip's magic bytes.
fn read_maybe_gzip(path: &Path) -> Result<Vec<u8>, DatasetError> {
    let io = |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let mut head = [0u8; 2];
    let mut reader = std::io::BufReader::new(file);
    let n = {
        use std::io::BufRead;
        let buf = reader.fill_buf().map_err(io)?;
        let n = buf.len().min(2);
        head[..n].copy_from_slice(&buf[..n]);
        n
    };
    let mut out = Vec::new();
    let limit = MAX_FILE_BYTES + 1;
    if n == 2 && head == [0x1f, 0x8b] {
        flate2::bufread::MultiGzDecoder::new(reader)
            .take(limit)
            .read_to_end(&mut out)
            .map_err(io)?;
    } else {
        reader.take(limit).read_to_end(&mut out).map_err(io)?;
    }
    if out.len() as u64 > MAX_FILE_BYTES {
        return Err(DatasetError::TooLarge {
            path: path.to_path_buf(),
        });
    }
    Ok(out)
}

fn parse_file(path: &Path) -> Result<HabitatFile, DatasetError> {
    let bytes = read_maybe_gzip(path)?;
    serde_json::from_slice(&bytes).map_err(|e| DatasetError::Format {
        path: path.to_path_buf(),
        why: e.to_string(),
    })
}

/// The files holding a dataset's episodes: the file itself, or, when its
/// `episodes` list is empty and a `content/` folder sits beside it,
/// habitat-lab's per-scene layout: every `content/*.json.gz` (or `.json`), in
/// name order.
fn episode_files(
    path: &Path,
    top: HabitatFile,
) -> Result<Vec<(PathBuf, HabitatFile)>, DatasetError> {
    let content = path.parent().unwrap_or(Path::new(".")).join("content");
    if !top.episodes.is_empty() || !content.is_dir() {
        return Ok(vec![(path.to_path_buf(), top)]);
    }
    let mut names: Vec<PathBuf> = std::fs::read_dir(&content)
        .map_err(|source| DatasetError::Io {
            path: content.clone(),
            source,
        })?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let n = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            n.ends_with(".json.gz") || n.ends_with(".json")
        })
        .collect();
    names.sort();
    names
        .into_iter()
        .map(|p| parse_file(&p).map(|f| (p, f)))
        .collect()
}

/// Where `scene_id` is: `scenes_dir/scene_id`, else `scenes_dir/` joined
/// with the id less its leading folders, one at a time (so
/// `data/scene_datasets/gibson/Adrian.glb` is found as
/// `scenes_dir/gibson/Adrian.glb` or `scenes_dir/Adrian.glb`). An absolute
/// id is taken as it is. `..` is refused: a dataset names scenes inside the
/// scenes directory.
pub fn resolve_scene(scene_id: &str, scenes_dir: &Path) -> Result<PathBuf, String> {
    let id = Path::new(scene_id);
    if id.components().any(|c| c == Component::ParentDir) {
        return Err(format!(
            "{scene_id:?} climbs out of the scenes directory (`..`)"
        ));
    }
    if id.is_absolute() {
        return if id.is_file() {
            Ok(id.to_path_buf())
        } else {
            Err(format!("{scene_id:?} does not exist"))
        };
    }
    let parts: Vec<&std::ffi::OsStr> = id
        .components()
        .filter_map(|c| match c {
            Component::Normal(s) => Some(s),
            _ => None,
        })
        .collect();
    let mut tried = Vec::new();
    for k in 0..parts.len() {
        let candidate: PathBuf = std::iter::once(scenes_dir.as_os_str())
            .chain(parts[k..].iter().copied())
            .collect();
        if candidate.is_file() {
            return Ok(candidate);
        }
        tried.push(candidate.display().to_string());
    }
    Err(format!(
        "{scene_id:?} not found under {} (tried {})",
        scenes_dir.display(),
        tried.join(", ")
    ))
}

/// Yaw (this sim's convention) of a Habitat `start_rotation` `[x, y, z, w]`:
/// it must be a unit quaternion turning about the vertical axis only.
pub fn yaw_of_quaternion(q: &[f32]) -> Result<f32, String> {
    let [x, y, z, w] = <[f32; 4]>::try_from(q).map_err(|_| {
        format!(
            "a quaternion has 4 coefficients [x, y, z, w], got {}",
            q.len()
        )
    })?;
    if ![x, y, z, w].iter().all(|v| v.is_finite()) {
        return Err(format!("not finite: {q:?}"));
    }
    let norm = (x * x + y * y + z * z + w * w).sqrt();
    if (norm - 1.0).abs() > UNIT_TOLERANCE {
        return Err(format!("not a unit quaternion (norm {norm}): {q:?}"));
    }
    let (x, y, z, w) = (x / norm, y / norm, z / norm, w / norm);
    if x.abs() > TILT_TOLERANCE || z.abs() > TILT_TOLERANCE {
        return Err(format!(
            "turns the agent off the vertical (Y) axis: {q:?}; the agent stands upright"
        ));
    }
    Ok(wrap_angle(2.0 * y.atan2(w)))
}

/// The Habitat `start_rotation` `[x, y, z, w]` of a yaw.
pub fn quaternion_of_yaw(yaw: f32) -> [f32; 4] {
    let (s, c) = (yaw / 2.0).sin_cos();
    [0.0, s, 0.0, c]
}

fn position(v: &[f32], field: &'static str) -> Result<[f32; 3], (&'static str, String)> {
    let p = <[f32; 3]>::try_from(v).map_err(|_| {
        (
            field,
            format!("a position has 3 coordinates [x, y, z], got {}", v.len()),
        )
    })?;
    if !p.iter().all(|c| c.is_finite()) {
        return Err((field, format!("not finite: {v:?}")));
    }
    if p[1].abs() > FLOOR_TOLERANCE {
        return Err((
            field,
            format!(
                "y = {} is not on the floor (y = 0 ± {FLOOR_TOLERANCE}): this sim plays one floor",
                p[1]
            ),
        ));
    }
    Ok(p)
}

fn episode_text(id: &serde_json::Value) -> String {
    match id {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

impl EpisodeDataset {
    /// Reads and converts a dataset, resolving scenes against `scenes_dir`
    /// (the current directory when `None`, as Habitat's relative ids are).
    /// Fails on the first episode with a malformed field or a missing scene.
    pub fn load(path: &Path, scenes_dir: Option<&Path>) -> Result<EpisodeDataset, DatasetError> {
        let top = parse_file(path)?;
        let files = episode_files(path, top)?;
        let split = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.split('.').next())
            .filter(|s| !s.is_empty())
            .unwrap_or("dataset")
            .to_string();
        let dir = scenes_dir.unwrap_or(Path::new("."));
        let mut scenes: Vec<PathBuf> = Vec::new();
        let mut scene_index: std::collections::HashMap<String, usize> = Default::default();
        let mut episodes = Vec::new();
        for (file, content) in files {
            for e in content.episodes {
                let id = episode_text(&e.episode_id);
                let bad = |(field, why): (&'static str, String)| DatasetError::Episode {
                    path: file.clone(),
                    episode: id.clone(),
                    field,
                    why,
                };
                let scene = match scene_index.get(&e.scene_id) {
                    Some(&k) => k,
                    None => {
                        let found =
                            resolve_scene(&e.scene_id, dir).map_err(|w| bad(("scene_id", w)))?;
                        scenes.push(found);
                        scene_index.insert(e.scene_id.clone(), scenes.len() - 1);
                        scenes.len() - 1
                    }
                };
                let start = position(&e.start_position, "start_position").map_err(bad)?;
                let start_yaw =
                    yaw_of_quaternion(&e.start_rotation).map_err(|w| bad(("start_rotation", w)))?;
                let goal = match e.goals.as_slice() {
                    [g] => position(&g.position, "goals[0].position").map_err(bad)?,
                    gs => {
                        return Err(bad((
                            "goals",
                            format!("a PointNav episode has one goal, this one {}", gs.len()),
                        )))
                    }
                };
                let recorded_geodesic = e.info.and_then(|i| i.geodesic_distance);
                if let Some(g) = recorded_geodesic {
                    if !(g.is_finite() && g >= 0.0) {
                        return Err(bad((
                            "info.geodesic_distance",
                            format!("not a distance: {g}"),
                        )));
                    }
                }
                episodes.push(DatasetEpisode {
                    id,
                    scene,
                    start,
                    start_yaw,
                    goal,
                    recorded_geodesic,
                });
            }
        }
        if episodes.is_empty() {
            return Err(DatasetError::Format {
                path: path.to_path_buf(),
                why: "no episodes (and no content/ folder of per-scene files beside it)".into(),
            });
        }
        Ok(EpisodeDataset {
            path: path.to_path_buf(),
            split,
            scenes,
            episodes,
        })
    }

    /// Episode `index` (taken modulo the episode count) as this sim plays it
    /// on `grid`, the grid of its scene: start and goal moved onto the
    /// navigable area if they lie within [`SNAP_DISTANCE`] of it, the goal
    /// reachable from the start, the geodesic distance this grid gives.
    pub fn spec(&self, index: usize, grid: &NavGrid) -> Result<EpisodeSpec, DatasetError> {
        self.episode(index, grid).map(|e| e.spec)
    }

    /// Episode `index` ready to play: [`EpisodeDataset::spec`] and the
    /// episode's geodesic field, searched once for both.
    pub fn episode(&self, index: usize, grid: &NavGrid) -> Result<Episode, DatasetError> {
        let (index, start, goal) = self.placed(index, grid)?;
        let e = &self.episodes[index];
        let spec = EpisodeSpec {
            reference: EpisodeRef {
                split: self.split.clone(),
                house: e.scene as u32,
                index: index as u32,
            },
            start,
            start_yaw: e.start_yaw,
            goal,
            // Filled in from the episode's own field below.
            geodesic_distance: f32::NAN,
            euclidean_distance: ((goal[0] - start[0]).powi(2) + (goal[2] - start[2]).powi(2))
                .sqrt(),
        };
        let mut episode = Episode::new(grid, spec);
        let geodesic_distance = episode.distance_to_goal();
        if !geodesic_distance.is_finite() {
            // `placed` checked the islands; the search agrees with them
            // (navgrid's tests), so this is only a second line of defence.
            return Err(self.unreachable(index));
        }
        episode.spec.geodesic_distance = geodesic_distance;
        Ok(episode)
    }

    /// Checks episode `index` against `grid` as [`EpisodeDataset::spec`]
    /// does, without a geodesic search: reachability comes from the grid's
    /// islands. A scene's every episode is checked when it is built.
    pub fn check(&self, index: usize, grid: &NavGrid) -> Result<(), DatasetError> {
        self.placed(index, grid).map(|_| ())
    }

    /// The episode's index (modulo the count), and its start and goal moved
    /// onto `grid`, the goal reachable from the start.
    fn placed(
        &self,
        index: usize,
        grid: &NavGrid,
    ) -> Result<(usize, [f32; 3], [f32; 3]), DatasetError> {
        let index = index % self.episodes.len();
        let e = &self.episodes[index];
        let bad = |field: &'static str, why: String| DatasetError::Episode {
            path: self.path.clone(),
            episode: e.id.clone(),
            field,
            why,
        };
        let start = snap(grid, e.start).map_err(|w| bad("start_position", w))?;
        let goal = snap(grid, e.goal).map_err(|w| bad("goals[0].position", w))?;
        if !grid.reaches(start[0], start[2], goal[0], goal[2]) {
            return Err(self.unreachable(index));
        }
        Ok((index, start, goal))
    }

    fn unreachable(&self, index: usize) -> DatasetError {
        let e = &self.episodes[index];
        DatasetError::Episode {
            path: self.path.clone(),
            episode: e.id.clone(),
            field: "goals[0].position",
            why: format!(
                "unreachable from the start {:?} on the navigable area",
                e.start
            ),
        }
    }

    /// The indices of the episodes that play in scene `scene`.
    pub fn episodes_of(&self, scene: usize) -> impl Iterator<Item = usize> + '_ {
        self.episodes
            .iter()
            .enumerate()
            .filter(move |(_, e)| e.scene == scene)
            .map(|(i, _)| i)
    }
}

/// `p` on the navigable area: itself if its cell is navigable, else the
/// centre of the nearest navigable cell within [`SNAP_DISTANCE`], with `y`
/// set to the floor.
fn snap(grid: &NavGrid, p: [f32; 3]) -> Result<[f32; 3], String> {
    if grid.is_navigable_point(p[0], p[2]) {
        return Ok([p[0], 0.0, p[2]]);
    }
    let reach = (SNAP_DISTANCE / grid.cell).ceil() as i64 + 1;
    let (ci, cj) = (
        ((p[2] - grid.origin[1]) / grid.cell).floor() as i64,
        ((p[0] - grid.origin[0]) / grid.cell).floor() as i64,
    );
    let mut best: Option<(f32, f32, f32)> = None;
    for i in (ci - reach)..=(ci + reach) {
        for j in (cj - reach)..=(cj + reach) {
            if i < 0 || j < 0 || i as usize >= grid.depth || j as usize >= grid.width {
                continue;
            }
            let (i, j) = (i as usize, j as usize);
            if !grid.is_navigable(i, j) {
                continue;
            }
            let (x, z) = grid.centre(i, j);
            let d = ((x - p[0]).powi(2) + (z - p[2]).powi(2)).sqrt();
            if d <= SNAP_DISTANCE && best.is_none_or(|b| d < b.0) {
                best = Some((d, x, z));
            }
        }
    }
    match best {
        Some((_, x, z)) => Ok([x, 0.0, z]),
        None => Err(format!(
            "{p:?} is off the navigable area (no navigable cell within {SNAP_DISTANCE} m)"
        )),
    }
}

/// Our episodes in Habitat's format, `scene_id` as given per episode.
pub fn to_habitat(episodes: &[(EpisodeSpec, String)]) -> HabitatFile {
    HabitatFile {
        episodes: episodes
            .iter()
            .enumerate()
            .map(|(i, (e, scene_id))| HabitatEpisode {
                episode_id: serde_json::Value::String(i.to_string()),
                scene_id: scene_id.clone(),
                start_position: e.start.to_vec(),
                start_rotation: quaternion_of_yaw(e.start_yaw).to_vec(),
                goals: vec![HabitatGoal {
                    position: e.goal.to_vec(),
                    radius: None,
                }],
                info: Some(HabitatInfo {
                    geodesic_distance: Some(e.geodesic_distance),
                }),
            })
            .collect(),
    }
}

/// Writes `file` as JSON, gzipped when `path` ends in `.gz`.
pub fn write_habitat(file: &HabitatFile, path: &Path) -> std::io::Result<()> {
    let json = serde_json::to_vec(file).expect("plain data serialises");
    if path.extension().is_some_and(|e| e == "gz") {
        use std::io::Write;
        let out = std::fs::File::create(path)?;
        let mut gz = flate2::write::GzEncoder::new(out, flate2::Compression::default());
        gz.write_all(&json)?;
        gz.finish()?.sync_all()
    } else {
        std::fs::write(path, json)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::PI;

    #[test]
    fn quaternions_and_yaws_agree_with_habitats_frame() {
        // Habitat: identity looks along −Z; a quarter turn about +Y looks along −X.
        assert_eq!(yaw_of_quaternion(&[0.0, 0.0, 0.0, 1.0]).unwrap(), 0.0);
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let yaw = yaw_of_quaternion(&[0.0, s, 0.0, s]).unwrap();
        assert!((yaw - PI / 2.0).abs() < 1e-6);
        // This sim's forward at yaw is (−sin, −cos): −X at a quarter turn.
        assert!((-yaw.sin() - -1.0).abs() < 1e-6 && yaw.cos().abs() < 1e-6);
        for k in -7..=7 {
            let yaw = k as f32 * 0.43;
            let back = yaw_of_quaternion(&quaternion_of_yaw(wrap_angle(yaw))).unwrap();
            assert!(
                (wrap_angle(back - yaw)).abs() < 1e-5,
                "{yaw} came back as {back}"
            );
        }
        // q and −q are the same rotation.
        let q = quaternion_of_yaw(2.0);
        let minus: Vec<f32> = q.iter().map(|v| -v).collect();
        assert!((wrap_angle(yaw_of_quaternion(&minus).unwrap() - 2.0)).abs() < 1e-5);
    }

    #[test]
    fn malformed_quaternions_are_refused_with_the_reason() {
        let err = |q: &[f32]| yaw_of_quaternion(q).unwrap_err();
        assert!(err(&[0.0, 0.0, 1.0]).contains("4 coefficients"));
        assert!(err(&[0.0, 0.0, 0.0, 0.0]).contains("not a unit quaternion"));
        assert!(err(&[0.0, 0.0, 0.0, 2.0]).contains("not a unit quaternion"));
        assert!(err(&[f32::NAN, 0.0, 0.0, 1.0]).contains("not finite"));
        let t = (0.1f32).sin();
        assert!(err(&[t, 0.0, 0.0, (0.1f32).cos()]).contains("vertical"));
    }

    #[test]
    fn scene_ids_resolve_under_the_scenes_dir_and_never_above_it() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("gibson")).unwrap();
        std::fs::write(dir.path().join("gibson/Adrian.glb"), b"x").unwrap();
        std::fs::write(dir.path().join("Top.glb"), b"x").unwrap();
        let found = resolve_scene("data/scene_datasets/gibson/Adrian.glb", dir.path()).unwrap();
        assert_eq!(found, dir.path().join("gibson/Adrian.glb"));
        assert_eq!(
            resolve_scene("mp3d/x/Top.glb", dir.path()).unwrap(),
            dir.path().join("Top.glb")
        );
        let missing = resolve_scene("gibson/Nope.glb", dir.path()).unwrap_err();
        assert!(
            missing.contains("not found") && missing.contains("Nope.glb"),
            "{missing}"
        );
        let climb = resolve_scene("../gibson/Adrian.glb", dir.path()).unwrap_err();
        assert!(climb.contains(".."), "{climb}");
    }

    fn write(dir: &Path, name: &str, json: &str, gzip: bool) -> PathBuf {
        let path = dir.join(name);
        if gzip {
            use std::io::Write;
            let mut gz = flate2::write::GzEncoder::new(
                std::fs::File::create(&path).unwrap(),
                flate2::Compression::fast(),
            );
            gz.write_all(json.as_bytes()).unwrap();
            gz.finish().unwrap();
        } else {
            std::fs::write(&path, json).unwrap();
        }
        path
    }

    /// One episode in habitat-lab's exact layout (extra fields included).
    fn episode(id: &str, scene: &str, rotation: &str, goals: &str) -> String {
        format!(
            r#"{{"episode_id": "{id}", "scene_id": "{scene}", "start_position": [1.0, 0.02, -2.0],
               "start_rotation": {rotation}, "info": {{"geodesic_distance": 3.5, "difficulty": "easy"}},
               "goals": {goals}, "shortest_paths": null, "start_room": null}}"#
        )
    }

    #[test]
    fn a_gzipped_split_and_its_per_scene_content_files_load_in_order() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("scenes/gibson")).unwrap();
        for s in ["A", "B"] {
            std::fs::write(dir.path().join(format!("scenes/gibson/{s}.glb")), b"x").unwrap();
        }
        let split = dir.path().join("val");
        std::fs::create_dir_all(split.join("content")).unwrap();
        let top = write(&split, "val.json.gz", r#"{"episodes": []}"#, true);
        let goal = r#"[{"position": [2.0, 0.0, -3.0], "radius": null}]"#;
        let rot = "[0.0, 0.7071068, 0.0, 0.7071068]";
        let b = episode("7", "data/scene_datasets/gibson/B.glb", rot, goal);
        let a = episode("3", "data/scene_datasets/gibson/A.glb", rot, goal);
        write(
            &split.join("content"),
            "B.json.gz",
            &format!(r#"{{"episodes": [{b}]}}"#),
            true,
        );
        write(
            &split.join("content"),
            "A.json",
            &format!(r#"{{"episodes": [{a}, {a}]}}"#),
            false,
        );
        let d = EpisodeDataset::load(&top, Some(&dir.path().join("scenes"))).unwrap();
        assert_eq!(d.split, "val");
        let ids: Vec<&str> = d.episodes.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["3", "3", "7"], "content files in name order");
        assert_eq!(d.scenes.len(), 2);
        assert!(d.scenes[0].ends_with("gibson/A.glb") && d.scenes[1].ends_with("gibson/B.glb"));
        let e = &d.episodes[2];
        assert_eq!(
            (e.scene, e.start, e.goal),
            (1, [1.0, 0.02, -2.0], [2.0, 0.0, -3.0])
        );
        assert!((e.start_yaw - PI / 2.0).abs() < 1e-5);
        assert_eq!(e.recorded_geodesic, Some(3.5));
    }

    #[test]
    fn bad_episodes_name_the_file_the_episode_and_the_field() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("s.glb"), b"x").unwrap();
        let goal = r#"[{"position": [2.0, 0.0, -3.0]}]"#;
        let unit = "[0.0, 0.0, 0.0, 1.0]";
        let cases = [
            (
                episode("e1", "nope.glb", unit, goal),
                "scene_id",
                "not found",
            ),
            (
                episode("e2", "s.glb", "[0.0, 0.0, 1.0]", goal),
                "start_rotation",
                "4 coefficients",
            ),
            (
                episode("e3", "s.glb", "[0.5, 0.0, 0.0, 0.5]", goal),
                "start_rotation",
                "unit",
            ),
            (episode("e4", "s.glb", unit, "[]"), "goals", "one goal"),
            (
                episode("e5", "s.glb", unit, r#"[{"position": [2.0, 4.0, -3.0]}]"#),
                "goals[0].position",
                "not on the floor",
            ),
            (
                episode("e6", "s.glb", unit, r#"[{"position": [2.0, 0.0]}]"#),
                "goals[0].position",
                "3 coordinates",
            ),
        ];
        for (i, (ep, field, why)) in cases.iter().enumerate() {
            let path = write(
                dir.path(),
                &format!("bad{i}.json"),
                &format!(r#"{{"episodes": [{ep}]}}"#),
                false,
            );
            let msg = EpisodeDataset::load(&path, Some(dir.path()))
                .unwrap_err()
                .to_string();
            let id = format!("e{}", i + 1);
            assert!(
                msg.contains(&path.display().to_string())
                    && msg.contains(&format!("episode {id}: {field}:"))
                    && msg.contains(why),
                "{msg}"
            );
        }
        let junk = write(dir.path(), "junk.json.gz", "{\"episodes\": [", true);
        let msg = EpisodeDataset::load(&junk, None).unwrap_err().to_string();
        assert!(
            msg.contains("junk.json.gz") && msg.contains("not a PointNav v1 dataset"),
            "{msg}"
        );
        let empty = write(dir.path(), "empty.json", r#"{"episodes": []}"#, false);
        let msg = EpisodeDataset::load(&empty, None).unwrap_err().to_string();
        assert!(msg.contains("no episodes"), "{msg}");
        let msg = EpisodeDataset::load(&dir.path().join("absent.json.gz"), None)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("absent.json.gz"), "{msg}");
    }
}
