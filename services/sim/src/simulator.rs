//! The simulator without the bus: N environments, each running PointNav
//! episodes in houses of one split (or one scene file), producing protocol
//! [`Observation`]s. The service ([`crate::service`]) moves these over Zenoh;
//! tests and tools drive it directly.
//!
//! Episode schedule: env `e`'s `k`-th episode is dataset episode
//! `g = episode_offset + k·num_envs + e`, played in house
//! `first_house + g mod houses` as that house's episode number
//! `g div houses`. An episode is a pure function of (split, house, index).

use crate::camera::{self, CameraSpec};
use crate::navgrid::{NavGrid, NavParams};
use crate::task::{sample_episode, Episode, EpisodeSpec, NoEpisode, StepOutcome, TaskParams};
use crate::world::World;
use mast_msgs::{
    Action, EpisodeInfo, EpisodeRef, Header, NavGridInfo, ObjectInfo, Observation, RewardTerms,
    SceneInfo, Tensor, PROTOCOL_VERSION,
};
use mast_scene::house::{self, HouseParams};
use mast_scene::split::{splitmix64, Split};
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
    /// Play every episode in this glTF/OBJ scene instead of generated houses.
    pub scene_file: Option<PathBuf>,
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
            scene_file: None,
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
    #[error("{scene}: {source}")]
    NoEpisode {
        scene: String,
        #[source]
        source: NoEpisode,
    },
}

impl SimConfig {
    /// Checks values that serde's types cannot; messages name the key.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |m: String| Err(SimError::Config(m));
        if self.num_envs == 0 || self.num_envs > 1024 {
            return bad(format!(
                "sim.num_envs must be in 1..=1024, got {}",
                self.num_envs
            ));
        }
        if self.houses == 0 {
            return bad("sim.houses must be at least 1".into());
        }
        self.camera.validate().map_err(SimError::Config)?;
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

/// Houses built so far, shared by all envs (houses are built once).
#[derive(Default)]
struct HouseCache {
    houses: Mutex<HashMap<u32, Arc<House>>>,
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
    cache: HouseCache,
    file_house: Option<Arc<House>>,
    envs: Vec<Env>,
    pool: rayon::ThreadPool,
}

impl Simulator {
    /// Builds the envs and their first episodes.
    pub fn new(cfg: SimConfig, run_id: &str) -> Result<Simulator, SimError> {
        cfg.validate()?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(cfg.threads)
            .thread_name(|i| format!("sim-render-{i}"))
            .build()
            .map_err(|e| SimError::Config(format!("sim.threads: {e}")))?;
        let file_house = match &cfg.scene_file {
            Some(path) => {
                let scene = mast_scene::io::load_scene(path)?;
                Some(Arc::new(House::new(scene, "file".into(), 0, &cfg.nav)))
            }
            None => None,
        };
        let mut sim = Simulator {
            cfg,
            run_id: run_id.to_string(),
            cache: HouseCache::default(),
            file_house,
            envs: Vec::new(),
            pool,
        };
        let envs: Result<Vec<Env>, SimError> = sim.pool.install(|| {
            (0..sim.cfg.num_envs)
                .into_par_iter()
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

    /// The run id stamped on observations.
    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    fn house(&self, index: u32) -> Arc<House> {
        if let Some(h) = &self.file_house {
            return h.clone();
        }
        if let Some(h) = self.cache.houses.lock().unwrap().get(&index) {
            return h.clone();
        }
        // Build outside the lock; a racing builder makes the same house.
        let built = Arc::new(House::generated(
            self.cfg.split,
            index,
            &self.cfg.house,
            &self.cfg.nav,
        ));
        self.cache
            .houses
            .lock()
            .unwrap()
            .entry(index)
            .or_insert(built)
            .clone()
    }

    /// The dataset (house, index) of env `env`'s episode `k`.
    pub fn schedule(&self, env: u32, k: u64) -> (u32, u32) {
        let g = self.cfg.episode_offset + k * self.cfg.num_envs as u64 + env as u64;
        let houses = if self.file_house.is_some() {
            1
        } else {
            self.cfg.houses as u64
        };
        let house = self.cfg.first_house + (g % houses) as u32;
        (house, (g / houses) as u32)
    }

    fn start_episode(&self, id: u32, episode_id: u64) -> Result<Env, SimError> {
        let (house_index, index) = self.schedule(id, episode_id);
        let house = self.house(house_index);
        let spec = house.episode(index, &self.cfg.task)?;
        let episode = Episode::new(&house.grid, spec);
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
        self.pool.install(|| self.observe(&self.envs[env as usize]))
    }

    /// The step env `env` is waiting an action for: `(episode_id, step)`.
    pub fn pending(&self, env: u32) -> (u64, u32) {
        let e = &self.envs[env as usize];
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
            reward: last.map(|o| o.reward).unwrap_or(RewardTerms::default()),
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
            wanted[env as usize] = Some(a);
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
        let e = &self.envs[env as usize];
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
            geodesic_to_goal: Tensor::from_f32(vec![d, w], e.episode.field().distances()),
        }
    }
}
