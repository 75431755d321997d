//! The simulator without the bus: N environments, each running PointNav
//! episodes, producing protocol [`Observation`]s. Houses and episodes come
//! from a [`HouseSource`]: generated houses of one split, one scene file, a
//! folder of scene files per split, or a Habitat episode dataset. The
//! service ([`crate::service`]) moves these over Zenoh; tests and tools
//! drive it directly.
//!
//! Env ids: a simulator holds `num_envs` consecutive ids from `first_env`
//! (0 unless a block was claimed on the bus; docs/protocol.md, "Replicas").
//!
//! Episode schedule: env `first_env + e`'s `k`-th episode is dataset episode
//! `g = episode_offset + first_env·2^17 + k·num_envs + e`, played in house
//! `first_house + g mod houses` as that house's episode number
//! `g div houses` (from a dataset: the file's episode `g mod N`). An
//! episode is a pure function of (split, house, index),
//! and sims holding different blocks play different episodes (a block
//! would reach the next one's after 2^17 episodes per env).

use crate::camera::{self, CameraSpec};
use crate::dataset::{DatasetError, EpisodeDataset};
use crate::navgrid::{NavGrid, NavParams};
use crate::task::{sample_episode, Episode, EpisodeSpec, NoEpisode, StepOutcome, TaskParams};
use crate::world::World;
use mast_bus::replica::MAX_ENV_ID;
use mast_msgs::seed::splitmix64;
use mast_msgs::{
    Action, EpisodeInfo, EpisodeRef, Header, NavGridInfo, ObjectInfo, Observation, SceneInfo,
    Tensor, PROTOCOL_VERSION,
};
use mast_scene::house::{self, HouseParams};
use mast_scene::split::Split;
use mast_scene::Scene;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// The `[sim]` config section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Environments run side by side. Default 4.
    pub num_envs: u32,
    /// Dataset split the houses come from. Default `train`.
    pub split: Split,
    /// Houses of the split the envs cycle through. Default 100.
    pub houses: u32,
    /// First house index used. Default 0.
    pub first_house: u32,
    /// Shifts the dataset episodes the envs play (see the schedule). Default 0.
    pub episode_offset: u64,
    /// First env id of this sim's block. Default none: `mast-sim` claims
    /// the lowest free block of `num_envs` ids on the bus, so replicas
    /// started alike hold disjoint ids (docs/protocol.md, "Replicas"); the
    /// simulator alone starts at 0.
    pub first_env: Option<u32>,
    /// How long a claimed block is held before the sim looks for a rival
    /// claim made at the same moment, ms (docs/sim.md). Default 300.
    pub claim_settle_ms: u64,
    /// Play every episode in this glTF/OBJ scene instead of generated houses.
    pub scene_file: Option<PathBuf>,
    /// A folder of scene files: house `k` of a split is the `k`-th scene
    /// file (`.glb`, `.gltf`, `.obj`, by name) of `scenes_dir/{split}/`.
    /// With `episodes_file`, where its `scene_id`s are resolved instead.
    pub scenes_dir: Option<PathBuf>,
    /// Play exactly the episodes of this Habitat PointNav v1 dataset
    /// (`{split}.json.gz`, docs/scenes-files.md, "Episode datasets"),
    /// instead of sampling them.
    pub episodes_file: Option<PathBuf>,
    /// Worker threads for rendering; 0 = one per core. Default 0.
    pub threads: usize,
    /// After this long without an env's action, log a warning and publish
    /// its observation again (never invent an action), ms. Default 2000.
    pub action_timeout_ms: u64,
    /// Status heartbeat period, ms. Default 1000.
    pub status_period_ms: u64,
    pub camera: CameraSpec,
    pub nav: NavParams,
    pub task: TaskParams,
    pub house: HouseParams,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            num_envs: 4,
            split: Split::Train,
            houses: 100,
            first_house: 0,
            episode_offset: 0,
            first_env: None,
            claim_settle_ms: 300,
            scene_file: None,
            scenes_dir: None,
            episodes_file: None,
            threads: 0,
            action_timeout_ms: 2000,
            status_period_ms: 1000,
            camera: CameraSpec::default(),
            nav: NavParams::default(),
            task: TaskParams::default(),
            house: HouseParams::default(),
        }
    }
}

/// Why the simulator cannot start or go on.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid config: {0}")]
    Config(String),
    #[error(transparent)]
    SceneFile(#[from] mast_scene::io::SceneFileError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{scene}: {source}")]
    NoEpisode {
        scene: String,
        #[source]
        source: NoEpisode,
    },
}

impl SimConfig {
    /// Checks values that serde's types cannot; messages name the key
    /// (`Simulator::new` gives them as [`SimError::Config`]).
    pub fn validate(&self) -> Result<(), String> {
        let bad = |m: String| Err(m);
        if self.num_envs == 0 || self.num_envs > 1024 {
            return bad(format!(
                "sim.num_envs must be in 1..=1024, got {}",
                self.num_envs
            ));
        }
        if self.houses == 0 {
            return bad("sim.houses must be at least 1".into());
        }
        if self.first_env.unwrap_or(0) as u64 + self.num_envs as u64 > MAX_ENV_ID as u64 {
            return bad(format!(
                "sim.first_env + sim.num_envs must be at most {MAX_ENV_ID}, got {} + {}",
                self.first_env.unwrap_or(0),
                self.num_envs
            ));
        }
        self.camera.validate()?;
        let t = &self.task;
        if !(t.forward_step > 0.0 && t.forward_step < 5.0) {
            return bad(format!(
                "sim.task.forward_step must be in (0, 5) m, got {}",
                t.forward_step
            ));
        }
        if !(t.min_geodesic >= 0.0 && t.max_geodesic > t.min_geodesic) {
            return bad("sim.task.min_geodesic must be >= 0 and < sim.task.max_geodesic".into());
        }
        if t.max_steps == 0 {
            return bad("sim.task.max_steps must be at least 1".into());
        }
        let n = &self.nav;
        if !(n.cell_size > 0.001 && n.cell_size <= 0.5) {
            return bad(format!(
                "sim.nav.cell_size must be in (0.001, 0.5] m, got {}",
                n.cell_size
            ));
        }
        if !(n.agent_radius >= 0.0 && n.agent_height > n.step_height) {
            return bad("sim.nav: need agent_radius >= 0 and agent_height > step_height".into());
        }
        if let Some(path) = &self.scene_file {
            if !path.exists() {
                return bad(format!("sim.scene_file {} does not exist", path.display()));
            }
            if self.scenes_dir.is_some() || self.episodes_file.is_some() {
                return bad(
                    "sim.scene_file plays one scene: leave out sim.scenes_dir and sim.episodes_file"
                        .into(),
                );
            }
        }
        if let Some(path) = &self.episodes_file {
            if !path.is_file() {
                return bad(format!(
                    "sim.episodes_file {} does not exist",
                    path.display()
                ));
            }
        }
        if let Some(dir) = &self.scenes_dir {
            if !dir.is_dir() {
                return bad(format!("sim.scenes_dir {} is not a folder", dir.display()));
            }
        }
        Ok(())
    }
}

/// A scene ready to play: geometry, ray-cast world and navigation grid.
pub struct House {
    pub scene: Scene,
    pub world: World,
    pub grid: NavGrid,
    /// `train`/`val`/`test`, or `file`.
    pub split: String,
    pub index: u32,
}

impl House {
    /// Builds the world and grid of `scene`.
    pub fn new(scene: Scene, split: String, index: u32, nav: &NavParams) -> House {
        let world = World::new(&scene);
        let grid = NavGrid::build(&scene, &world, nav);
        House {
            scene,
            world,
            grid,
            split,
            index,
        }
    }

    /// House `index` of `split`, generated.
    pub fn generated(split: Split, index: u32, params: &HouseParams, nav: &NavParams) -> House {
        let mut scene = house::generate(split.house_seed(index), params);
        scene.name = format!("{split}/house-{index}");
        House::new(scene, split.name().to_string(), index, nav)
    }

    /// The seed of episode `index` of this house: a function of (split,
    /// house, index) only.
    pub fn episode_seed(&self, index: u32) -> u64 {
        let split_tag = match self.split.as_str() {
            "train" => 0,
            "val" => 1,
            "test" => 2,
            _ => 3,
        };
        splitmix64(splitmix64(((self.index as u64) << 2) | split_tag) ^ index as u64)
    }

    /// Samples episode `index` of this house.
    pub fn episode(&self, index: u32, task: &TaskParams) -> Result<EpisodeSpec, SimError> {
        let reference = EpisodeRef {
            split: self.split.clone(),
            house: self.index,
            index,
        };
        sample_episode(&self.grid, self.episode_seed(index), reference, task).map_err(|source| {
            SimError::NoEpisode {
                scene: self.scene.name.clone(),
                source,
            }
        })
    }
}

/// Where houses and episodes come from, and the houses built so far
/// (built once, on first use, shared by all envs).
pub struct HouseSource {
    kind: SourceKind,
    split: Split,
    first_house: u32,
    houses: u32,
    nav: NavParams,
    house_params: HouseParams,
    task: TaskParams,
    built: Mutex<HashMap<u32, Arc<House>>>,
}

enum SourceKind {
    /// Houses generated from the split's seeds.
    Generated,
    /// One scene file; every episode plays in it.
    File(Arc<House>, PathBuf),
    /// The scene files of `scenes_dir/{split}/`, in name order.
    Dir(Vec<PathBuf>),
    /// A Habitat dataset: its episodes, in its scenes.
    Dataset(Arc<EpisodeDataset>),
}

/// The extensions a scenes folder's files are read with.
const SCENE_EXTENSIONS: [&str; 3] = ["glb", "gltf", "obj"];

impl HouseSource {
    /// The source `cfg` names: its dataset, scenes folder, scene file or
    /// generated houses. Reads the dataset (and checks every episode's
    /// fields and scene file) or lists the folder now; scenes load later.
    pub fn new(cfg: &SimConfig) -> Result<HouseSource, SimError> {
        let kind = if let Some(path) = &cfg.scene_file {
            let scene = mast_scene::io::load_scene(path)?;
            let house = House::new(scene, "file".into(), 0, &cfg.nav);
            SourceKind::File(Arc::new(house), path.clone())
        } else if let Some(path) = &cfg.episodes_file {
            SourceKind::Dataset(Arc::new(EpisodeDataset::load(
                path,
                cfg.scenes_dir.as_deref(),
            )?))
        } else if let Some(dir) = &cfg.scenes_dir {
            let folder = dir.join(cfg.split.name());
            let listing = std::fs::read_dir(&folder).map_err(|e| {
                SimError::Config(format!(
                    "sim.scenes_dir: {}: {e} (house k of split {} is the k-th scene file there)",
                    folder.display(),
                    cfg.split
                ))
            })?;
            let mut files: Vec<PathBuf> = listing
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                        SCENE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str())
                    })
                })
                .collect();
            files.sort();
            if files.len() <= cfg.first_house as usize {
                return Err(SimError::Config(format!(
                    "sim.scenes_dir: {} holds {} scene files (.glb, .gltf, .obj); sim.first_house is {}",
                    folder.display(),
                    files.len(),
                    cfg.first_house
                )));
            }
            SourceKind::Dir(files)
        } else {
            SourceKind::Generated
        };
        Ok(HouseSource {
            kind,
            split: cfg.split,
            first_house: cfg.first_house,
            houses: cfg.houses,
            nav: cfg.nav.clone(),
            house_params: cfg.house.clone(),
            task: cfg.task.clone(),
            built: Mutex::default(),
        })
    }

    /// How many houses the schedule cycles through (a dataset: its scenes).
    pub fn house_count(&self) -> u32 {
        match &self.kind {
            SourceKind::Generated => self.houses,
            SourceKind::File(..) => 1,
            SourceKind::Dir(files) => self.houses.min(files.len() as u32 - self.first_house),
            SourceKind::Dataset(d) => d.scenes.len() as u32,
        }
    }

    /// The dataset, when episodes come from one.
    pub fn dataset(&self) -> Option<&EpisodeDataset> {
        match &self.kind {
            SourceKind::Dataset(d) => Some(d),
            _ => None,
        }
    }

    /// The (house, index) of dataset episode `g`: house `first_house + g mod
    /// houses`, its episode `g div houses`; from a dataset file, its episode
    /// `g mod len` in that episode's scene.
    pub fn schedule(&self, g: u64) -> (u32, u32) {
        match &self.kind {
            SourceKind::Dataset(d) => {
                let i = (g % d.episodes.len() as u64) as usize;
                (d.episodes[i].scene as u32, i as u32)
            }
            SourceKind::File(..) => (0, g as u32),
            _ => {
                let houses = self.house_count() as u64;
                (self.first_house + (g % houses) as u32, (g / houses) as u32)
            }
        }
    }

    /// House `index` (a dataset's or a folder's: its scene `index`), built
    /// on first use.
    pub fn house(&self, index: u32) -> Result<Arc<House>, SimError> {
        if let SourceKind::File(h, _) = &self.kind {
            return Ok(h.clone());
        }
        if let Some(h) = self.built.lock().unwrap().get(&index) {
            return Ok(h.clone());
        }
        // Build outside the lock; a racing builder makes the same house.
        let built = Arc::new(match &self.kind {
            SourceKind::Generated => {
                House::generated(self.split, index, &self.house_params, &self.nav)
            }
            SourceKind::Dir(files) => {
                let scene = mast_scene::io::load_scene(&files[index as usize])?;
                House::new(scene, self.split.name().into(), index, &self.nav)
            }
            SourceKind::Dataset(d) => {
                let scene = mast_scene::io::load_scene(&d.scenes[index as usize])?;
                let house = House::new(scene, d.split.clone(), index, &self.nav);
                // Every episode of the scene is checked once, when it is
                // built, so that a bad one stops the sim at once, by name.
                for i in d.episodes_of(index as usize) {
                    d.check(i, &house.grid)?;
                }
                house
            }
            SourceKind::File(..) => unreachable!("returned above"),
        });
        Ok(self
            .built
            .lock()
            .unwrap()
            .entry(index)
            .or_insert(built)
            .clone())
    }

    /// The `scene_id` a Habitat dataset gives house `index` (see
    /// `mast-sim episodes --format habitat`): `{split}/house-{k}.glb` for a
    /// generated house (where `--export-scenes` writes it), the file's name
    /// for a scene file, `{split}/{name}` for a folder's scene, the resolved
    /// path for a dataset's.
    pub fn scene_id(&self, index: u32) -> String {
        let name = |p: &std::path::Path| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        match &self.kind {
            SourceKind::Generated => format!("{}/house-{index}.glb", self.split),
            SourceKind::File(_, path) => name(path),
            SourceKind::Dir(files) => format!("{}/{}", self.split, name(&files[index as usize])),
            SourceKind::Dataset(d) => d.scenes[index as usize].display().to_string(),
        }
    }

    /// Dataset episode `g`: its house and its definition.
    pub fn episode(&self, g: u64) -> Result<(Arc<House>, EpisodeSpec), SimError> {
        let (house_index, index) = self.schedule(g);
        let house = self.house(house_index)?;
        let spec = match &self.kind {
            SourceKind::Dataset(d) => d.spec(index as usize, &house.grid)?,
            _ => house.episode(index, &self.task)?,
        };
        Ok((house, spec))
    }

    /// Dataset episode `g` ready to play in its house. A dataset episode's
    /// geodesic distance comes from the same field the episode plays with.
    pub fn start(&self, g: u64) -> Result<(Arc<House>, Episode), SimError> {
        let (house_index, index) = self.schedule(g);
        let house = self.house(house_index)?;
        let episode = match &self.kind {
            SourceKind::Dataset(d) => d.episode(index as usize, &house.grid)?,
            _ => Episode::new(&house.grid, house.episode(index, &self.task)?),
        };
        Ok((house, episode))
    }
}

/// One environment.
struct Env {
    id: u32,
    /// Per-env episode counter (the header's `episode_id`).
    episode_id: u64,
    house: Arc<House>,
    episode: Episode,
    /// Outcome of the last action (`None` at step 0).
    last: Option<StepOutcome>,
}

/// N environments and the houses they play in.
pub struct Simulator {
    cfg: SimConfig,
    run_id: String,
    source: HouseSource,
    envs: Vec<Env>,
    pool: rayon::ThreadPool,
}

impl Simulator {
    /// Builds the envs and their first episodes.
    pub fn new(cfg: SimConfig, run_id: &str) -> Result<Simulator, SimError> {
        cfg.validate().map_err(SimError::Config)?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.threads)
            .thread_name(|i| format!("sim-render-{i}"))
            .build()
            .map_err(|e| SimError::Config(format!("sim.threads: {e}")))?;
        let source = HouseSource::new(&cfg)?;
        let mut sim = Simulator {
            cfg,
            run_id: run_id.to_string(),
            source,
            envs: Vec::new(),
            pool,
        };
        let ids = sim.env_ids();
        let envs: Result<Vec<Env>, SimError> = sim.pool.install(|| {
            ids.into_par_iter()
                .map(|id| sim.start_episode(id, 0))
                .collect()
        });
        sim.envs = envs?;
        Ok(sim)
    }

    /// The configuration in force.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Number of envs.
    pub fn num_envs(&self) -> u32 {
        self.envs.len() as u32
    }

    /// The first env id this simulator holds.
    pub fn first_env(&self) -> u32 {
        self.cfg.first_env.unwrap_or(0)
    }

    /// The env ids this simulator holds, `first_env..first_env + num_envs`.
    pub fn env_ids(&self) -> std::ops::Range<u32> {
        self.first_env()..self.first_env() + self.cfg.num_envs
    }

    /// Whether env id `env` is one of this simulator's.
    pub fn holds(&self, env: u32) -> bool {
        self.env_ids().contains(&env)
    }

    /// The index of env id `env` among this simulator's envs.
    fn slot(&self, env: u32) -> usize {
        assert!(
            self.holds(env),
            "env {env} is not one of {:?}",
            self.env_ids()
        );
        (env - self.first_env()) as usize
    }

    /// The run id stamped on observations.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    /// The dataset (house, index) of env `env`'s episode `k`.
    pub fn schedule(&self, env: u32, k: u64) -> (u32, u32) {
        self.source.schedule(self.dataset_episode(env, k))
    }

    /// Where the houses and episodes come from.
    pub fn source(&self) -> &HouseSource {
        &self.source
    }

    /// Dataset episode number `g` of env `env`'s episode `k`.
    fn dataset_episode(&self, env: u32, k: u64) -> u64 {
        let first = self.first_env() as u64;
        self.cfg.episode_offset
            + (first << 17)
            + k * self.cfg.num_envs as u64
            + (env as u64 - first)
    }

    fn start_episode(&self, id: u32, episode_id: u64) -> Result<Env, SimError> {
        let (house, episode) = self.source.start(self.dataset_episode(id, episode_id))?;
        Ok(Env {
            id,
            episode_id,
            house,
            episode,
            last: None,
        })
    }

    /// The current observation of every env.
    pub fn observe_all(&self) -> Vec<Observation> {
        self.pool
            .install(|| self.envs.par_iter().map(|e| self.observe(e)).collect())
    }

    /// The current observation of env `env`.
    pub fn observe_env(&self, env: u32) -> Observation {
        self.pool
            .install(|| self.observe(&self.envs[self.slot(env)]))
    }

    /// The step env `env` is waiting an action for: `(episode_id, step)`.
    pub fn pending(&self, env: u32) -> (u64, u32) {
        let e = &self.envs[self.slot(env)];
        (e.episode_id, e.episode.steps)
    }

    fn observe(&self, env: &Env) -> Observation {
        let ep = &env.episode;
        let pose = ep.pose();
        let frame = camera::render(&env.house.world, &self.cfg.camera, &pose);
        let (h, w) = (frame.height, frame.width);
        let last = env.last;
        Observation {
            header: Header::new(&self.run_id, env.id, env.episode_id, ep.steps),
            episode: ep.spec.reference.clone(),
            rgb: Tensor::from_u8(vec![h, w, 3], frame.rgb),
            depth: Tensor::from_f32(vec![h, w, 1], &frame.depth),
            semantic: Tensor::from_u8(vec![h, w, 1], frame.semantic),
            camera: self.cfg.camera.info(),
            pose,
            goal: ep.polar_goal(),
            reward: last.map(|o| o.reward).unwrap_or_default(),
            collided: last.is_some_and(|o| o.collided),
            done: ep.done,
            metrics: last.and_then(|o| o.metrics),
        }
    }

    /// Applies one action per listed env (each env at most once), in
    /// parallel, and returns the resulting observations in env order. An env
    /// whose episode ends yields its final observation followed by the next
    /// episode's first.
    pub fn step(&mut self, actions: &[(u32, Action)]) -> Result<Vec<Observation>, SimError> {
        let mut wanted: Vec<Option<Action>> = vec![None; self.envs.len()];
        for &(env, a) in actions {
            wanted[self.slot(env)] = Some(a);
        }
        let task = self.cfg.task.clone();
        let mut envs = std::mem::take(&mut self.envs);
        let result: Result<Vec<Vec<Observation>>, SimError> = self.pool.install(|| {
            envs.par_iter_mut()
                .zip(wanted.par_iter())
                .filter_map(|(env, a)| a.map(|a| (env, a)))
                .map(|(env, action)| {
                    let out = env.episode.step(&env.house.grid, action, &task);
                    env.last = Some(out);
                    let mut obs = vec![self.observe(env)];
                    if out.done {
                        *env = self.start_episode(env.id, env.episode_id + 1)?;
                        obs.push(self.observe(env));
                    }
                    Ok(obs)
                })
                .collect()
        });
        self.envs = envs;
        Ok(result?.into_iter().flatten().collect())
    }

    /// The scene and current episode of env `env`.
    pub fn scene_info(&self, env: u32) -> SceneInfo {
        let e = &self.envs[self.slot(env)];
        let grid = &e.house.grid;
        let spec = &e.episode.spec;
        let (d, w) = (grid.depth as u32, grid.width as u32);
        SceneInfo {
            version: PROTOCOL_VERSION,
            env_id: env,
            scene_name: e.house.scene.name.clone(),
            episode: EpisodeInfo {
                episode: spec.reference.clone(),
                episode_id: e.episode_id,
                start: mast_msgs::Pose {
                    position: spec.start,
                    yaw: spec.start_yaw,
                },
                goal: spec.goal,
                geodesic_distance: spec.geodesic_distance,
                euclidean_distance: spec.euclidean_distance,
            },
            nav: NavGridInfo {
                origin: grid.origin,
                cell_size: grid.cell,
                width: w,
                depth: d,
                navigable: Tensor::from_u8(vec![d, w], grid.mask_bytes()),
            },
            objects: e
                .house
                .scene
                .objects
                .iter()
                .map(|o| {
                    let (min, max) = o.shape.bounds();
                    ObjectInfo {
                        class: o.class,
                        min,
                        max,
                    }
                })
                .collect(),
            geodesic_to_goal: Tensor::from_f32(vec![d, w], &e.episode.field().distances()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_msgs::mpcat40 as c;
    use mast_scene::ObjectShape;
    use proptest::prelude::*;
    use std::sync::LazyLock;

    static HOUSE: LazyLock<House> = LazyLock::new(|| {
        House::generated(
            Split::Val,
            0,
            &HouseParams::default(),
            &NavParams::default(),
        )
    });

    /// Footprints `[x0, z0, x1, z1]` of the solids the agent must not enter.
    fn obstacles(h: &House) -> Vec<[f32; 4]> {
        let nav = NavParams::default();
        h.scene
            .objects
            .iter()
            .filter_map(|o| match o.shape {
                ObjectShape::Box { min, max }
                    if max[1] > nav.step_height && min[1] < nav.agent_height =>
                {
                    Some([min[0], min[2], max[0], max[2]])
                }
                _ => None,
            })
            .collect()
    }

    fn point_rect_distance(x: f32, z: f32, r: &[f32; 4]) -> f32 {
        let dx = (r[0] - x).max(0.0).max(x - r[2]);
        let dz = (r[1] - z).max(0.0).max(z - r[3]);
        (dx * dx + dz * dz).sqrt()
    }

    fn segment_hits_rect(a: (f32, f32), b: (f32, f32), r: &[f32; 4]) -> bool {
        // Liang–Barsky clip of the segment against the rectangle.
        let (dx, dz) = (b.0 - a.0, b.1 - a.1);
        let (mut t0, mut t1) = (0.0f32, 1.0f32);
        for (p, q) in [
            (-dx, a.0 - r[0]),
            (dx, r[2] - a.0),
            (-dz, a.1 - r[1]),
            (dz, r[3] - a.1),
        ] {
            if p == 0.0 {
                if q < 0.0 {
                    return false;
                }
            } else {
                let t = q / p;
                if p < 0.0 {
                    t0 = t0.max(t);
                } else {
                    t1 = t1.min(t);
                }
                if t0 > t1 {
                    return false;
                }
            }
        }
        true
    }

    proptest! {
        // A fixed seed keeps CI reproducible; failures found are kept in
        // proptest-regressions/ and re-run first.
        #![proptest_config(ProptestConfig { cases: 64, rng_seed: proptest::test_runner::RngSeed::Fixed(0x6d61_7374), ..ProptestConfig::default() })]
        /// Random walks in a generated house: the agent's centre stays on
        /// navigable cells, keeps (almost) its radius from every solid, and no
        /// step's straight path crosses a solid — with and without sliding.
        #[test]
        fn collisions_never_let_the_agent_through_a_wall(
            episode in 0u32..20,
            sliding in any::<bool>(),
            actions in proptest::collection::vec(prop_oneof![6 => Just(Action::MoveForward), 1 => Just(Action::TurnLeft), 1 => Just(Action::TurnRight)], 150..300),
        ) {
            let h = &*HOUSE;
            let solids = obstacles(h);
            let task = TaskParams { sliding, max_steps: 10_000, ..TaskParams::default() };
            let spec = h.episode(episode, &task).unwrap();
            let mut ep = Episode::new(&h.grid, spec);
            // A navigable cell's centre is ≥ radius from solids; the agent may
            // sit anywhere in the cell (half a diagonal off the centre).
            let margin = 0.1 - h.grid.cell * std::f32::consts::FRAC_1_SQRT_2 - 1e-4;
            let mut collisions = 0;
            for a in actions {
                let before = (ep.position[0], ep.position[2]);
                let out = ep.step(&h.grid, a, &task);
                collisions += out.collided as u32;
                let now = (ep.position[0], ep.position[2]);
                prop_assert!(h.grid.is_navigable_point(now.0, now.1), "off the grid at {now:?}");
                for r in &solids {
                    prop_assert!(point_rect_distance(now.0, now.1, r) >= margin, "{now:?} within {margin} of {r:?}");
                    prop_assert!(!segment_hits_rect(before, now, r), "step {before:?} -> {now:?} crosses {r:?}");
                }
            }
            // The walks do run into things (the property is not vacuous).
            prop_assert!(collisions > 0 || ep.path_length > 5.0);
        }
    }

    fn small(num_envs: u32, threads: usize) -> SimConfig {
        SimConfig {
            num_envs,
            split: Split::Val,
            houses: 3,
            threads,
            camera: CameraSpec {
                width: 32,
                height: 24,
                ..CameraSpec::default()
            },
            task: TaskParams {
                max_steps: 40,
                ..TaskParams::default()
            },
            ..SimConfig::default()
        }
    }

    #[test]
    fn a_block_of_env_ids_plays_its_own_episodes() {
        let lone = Simulator::new(small(2, 1), "b").unwrap();
        let mut cfg = small(2, 1);
        cfg.first_env = Some(4);
        let mut block = Simulator::new(cfg, "b").unwrap();
        assert_eq!(lone.env_ids(), 0..2);
        assert_eq!(block.env_ids(), 4..6);
        assert!(block.holds(5) && !block.holds(0) && !block.holds(6));
        let ids = |o: &[Observation]| o.iter().map(|o| o.header.env_id).collect::<Vec<_>>();
        assert_eq!(ids(&block.observe_all()), vec![4, 5]);
        let out = block.step(&[(5, Action::TurnLeft)]).unwrap();
        assert_eq!(ids(&out), vec![5]);
        assert_eq!(block.pending(5), (0, 1));
        assert_eq!(block.scene_info(4).env_id, 4);
        // The first block's schedule is a lone sim's as it always was,
        // g = k·n + e over 3 houses: env 1's episode 3 is g = 7.
        assert_eq!(lone.schedule(1, 3), (1, 2));
        // A block at 4 starts at g = 4·2^17, and shares no episode with
        // the first block within 1000 episodes per env.
        let g = 4u64 << 17;
        assert_eq!(block.schedule(4, 0), ((g % 3) as u32, (g / 3) as u32));
        let of = |sim: &Simulator| -> std::collections::HashSet<(u32, u32)> {
            sim.env_ids()
                .flat_map(|e| (0..1000).map(move |k| (e, k)))
                .map(|(e, k)| sim.schedule(e, k))
                .collect()
        };
        assert!(of(&lone).is_disjoint(&of(&block)));
        // Ids past the limit are refused by name.
        let mut cfg = small(2, 1);
        cfg.first_env = Some(MAX_ENV_ID - 1);
        let err = Simulator::new(cfg, "b").err().unwrap().to_string();
        assert!(err.contains("sim.first_env + sim.num_envs"), "{err}");
    }

    fn rollout(cfg: SimConfig, steps: usize) -> Vec<Vec<u8>> {
        let mut sim = Simulator::new(cfg, "det").unwrap();
        let mut out: Vec<Vec<u8>> = sim.observe_all().iter().map(mast_msgs::encode).collect();
        let mut s = 7u64;
        for _ in 0..steps {
            let actions: Vec<(u32, Action)> = (0..sim.num_envs())
                .map(|e| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let a = [
                        Action::MoveForward,
                        Action::MoveForward,
                        Action::TurnLeft,
                        Action::TurnRight,
                        Action::Stop,
                    ][((s >> 33) % 5) as usize];
                    (e, a)
                })
                .collect();
            out.extend(sim.step(&actions).unwrap().iter().map(mast_msgs::encode));
        }
        out
    }

    #[test]
    fn same_actions_give_bit_identical_observations_on_any_thread_count() {
        let a = rollout(small(3, 1), 60);
        let b = rollout(small(3, 2), 60);
        assert_eq!(a.len(), b.len());
        assert!(a == b, "observations differ between 1 and 2 render threads");
        // Episodes ended (STOP is in the mix) and new ones started.
        let decoded: Vec<Observation> = a.iter().map(|m| mast_msgs::decode(m).unwrap()).collect();
        assert!(decoded.iter().any(|o| o.done));
        assert!(decoded
            .iter()
            .any(|o| o.header.episode_id > 0 && o.header.step == 0));
    }

    #[test]
    fn episodes_follow_the_schedule_and_reset() {
        let mut sim = Simulator::new(small(2, 1), "sched").unwrap();
        assert_eq!(sim.schedule(0, 0), (0, 0));
        assert_eq!(sim.schedule(1, 0), (1, 0));
        assert_eq!(sim.schedule(1, 1), (0, 1)); // g = 3: house 0, its 2nd episode
        let out = sim.step(&[(1, Action::Stop)]).unwrap();
        assert_eq!(
            out.len(),
            2,
            "final observation, then the next episode's first"
        );
        assert!(out[0].done && out[0].metrics.is_some());
        assert_eq!((out[1].header.episode_id, out[1].header.step), (1, 0));
        assert_eq!(out[1].episode.house, 0);
        assert_eq!(sim.pending(1), (1, 0));
        assert_eq!(sim.pending(0), (0, 0), "env 0 did not move");
        // The scene info describes the new episode.
        let info = sim.scene_info(1);
        assert_eq!(info.episode.episode_id, 1);
        assert_eq!(
            info.nav.navigable.elements(),
            (info.nav.width * info.nav.depth) as usize
        );
        assert!(info.objects.iter().any(|o| o.class == c::DOOR));
    }

    #[test]
    fn generated_houses_are_one_navigable_island_mostly() {
        for index in 0..6 {
            let h = House::generated(
                Split::Train,
                index,
                &HouseParams::default(),
                &NavParams::default(),
            );
            let sizes = h.grid.island_sizes();
            let largest = *sizes.iter().max().unwrap();
            assert!(
                largest as f32 >= 0.9 * h.grid.navigable_count() as f32,
                "house {index}: islands {sizes:?}"
            );
            // Enough floor for 1–30 m episodes.
            assert!(h.episode(0, &TaskParams::default()).is_ok());
        }
    }

    #[test]
    fn bad_config_names_the_key() {
        let mut cfg = small(1, 1);
        cfg.camera.width = 0;
        let err = Simulator::new(cfg, "x").err().unwrap().to_string();
        assert!(err.contains("sim.camera.width"), "{err}");
        let mut cfg = small(1, 1);
        cfg.task.max_geodesic = 0.5;
        let err = Simulator::new(cfg, "x").err().unwrap().to_string();
        assert!(err.contains("max_geodesic"), "{err}");
    }
}
