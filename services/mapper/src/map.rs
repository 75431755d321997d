//! Map building: depth + semantics → allocentric semantic and occupancy maps
//! per episode → the egocentric `2r × 2r` crop the policy reads (paper
//! §III-A, "Egocentric Semantic Map Construction", following exp4nav).
//!
//! Every pixel with a depth reading is back-projected with the camera
//! intrinsics, moved to the world with the (exact) agent pose, and dropped
//! into a fixed allocentric grid centred on the episode's first pose. Its
//! height above the floor decides what it writes: floor (`FREE` + class bit),
//! obstacle (`OBSTACLE` + class bit), high structure (class bit only) or
//! nothing (ceiling). Each cell of the semantic map is a bag of classes, a
//! `u64` bitset with bit `k` for mpcat40 class `k`. The egocentric crop is
//! sampled from the allocentric maps by nearest cell, rotated so the heading
//! points up. `docs/mapper.md` explains the thresholds, the crop layout and
//! the predicted-semantics mode.
//!
//! Results are a pure function of the observations: no hash-map iteration,
//! no clocks, no threads; the predicted-semantics noise is seeded from the
//! observation's header.

use mast_msgs::mpcat40::NUM_CLASSES;
use mast_msgs::occupancy::{FREE, OBSTACLE, UNEXPLORED};
use mast_msgs::{CameraInfo, Coverage, DType, MapMsg, Observation, Pose, Tensor};
use serde::{Deserialize, Serialize};

use crate::predicted::{predict_with, PredictedSemantics, Similar, NO_LABEL};

// ---------------------------------------------------------------------------
// Configuration
// ---------------------------------------------------------------------------

/// The `[mapper]` config section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapperConfig {
    /// `r`: the egocentric map is `2r × 2r` cells. Default 4: 64 cells, the
    /// cpu model preset's map (attention is quadratic in the cells:
    /// docs/mapper.md has what a 16 × 16 map costs). The paper preset
    /// reads `r = 16` (with `cell_size = 0.25`).
    pub radius: u32,
    /// Side of a map cell, metres. Default 0.5: `2r · cell` = 4 m of view
    /// (±2 m), the extent of exp4nav's small egocentric map (±40 cells of
    /// 5 cm); a 1 m doorway is two cells.
    pub cell_size: f32,
    /// Points lower than this above the floor are traversable floor
    /// (`FREE`), metres. Default 0.1: the sim's step height (solids lower
    /// than this do not block the agent). exp4nav uses 0.2 with 8-bit depth.
    pub floor_height: f32,
    /// Points from `floor_height` up to this height are obstacles, metres.
    /// Default 1.5: the agent's height (the nav grid's `agent_height`).
    pub obstacle_height: f32,
    /// Points up to this height enter the semantic map (floor and obstacle
    /// points included); higher ones are ignored, metres. Default 1.5, the
    /// agent's height: what is above it neither blocks the agent nor shows
    /// the way. Up to 2.2 m (the old default) a doorway's cells also held
    /// the door head (DOOR at 2.10–2.15 m, WALL above), so they read like
    /// walls; docs/mapper.md, "Doorways", has the measurements.
    pub semantic_height: f32,
    /// Side of the allocentric map of an episode, metres, centred on the
    /// episode's first pose (snapped to the cell lattice). Points outside it
    /// are skipped. Default 64: a generated house is at most 14 m across, a
    /// Matterport3D floor rarely over 30 m; 256² cells cost 640 KiB per env.
    pub extent: f32,
    /// Replace the perfect semantic sensor by a simulated segmentation
    /// network (the paper's "Real vs Predicted Semantics"). Default disabled.
    pub predicted: PredictedSemantics,
}

impl Default for MapperConfig {
    fn default() -> Self {
        MapperConfig {
            radius: 4,
            cell_size: 0.5,
            floor_height: 0.1,
            obstacle_height: 1.5,
            semantic_height: 1.5,
            extent: 64.0,
            predicted: PredictedSemantics::default(),
        }
    }
}

/// Largest allocentric map side, cells (2048² cells ≈ 42 MB per env).
pub const MAX_SIDE_CELLS: usize = 2048;

impl MapperConfig {
    /// Checks the values; the message names the bad key.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=128).contains(&self.radius) {
            return Err(format!(
                "mapper.radius must be in 1..=128, got {}",
                self.radius
            ));
        }
        if !(self.cell_size.is_finite() && self.cell_size >= 0.01 && self.cell_size <= 10.0) {
            return Err(format!(
                "mapper.cell_size must be in [0.01, 10] metres, got {}",
                self.cell_size
            ));
        }
        if !(self.floor_height.is_finite() && self.floor_height > 0.0) {
            return Err(format!(
                "mapper.floor_height must be > 0, got {}",
                self.floor_height
            ));
        }
        if !(self.obstacle_height.is_finite() && self.obstacle_height > self.floor_height) {
            return Err(format!(
                "mapper.obstacle_height must be finite and > mapper.floor_height ({}), got {}",
                self.floor_height, self.obstacle_height
            ));
        }
        if !(self.semantic_height.is_finite() && self.semantic_height >= self.obstacle_height) {
            return Err(format!(
                "mapper.semantic_height must be finite and >= mapper.obstacle_height ({}), got {}",
                self.obstacle_height, self.semantic_height
            ));
        }
        if !(self.extent.is_finite() && self.extent > 0.0) {
            return Err(format!("mapper.extent must be > 0, got {}", self.extent));
        }
        let side = (self.extent / self.cell_size).ceil();
        if side > MAX_SIDE_CELLS as f32 {
            return Err(format!(
                "mapper.extent / mapper.cell_size must be at most {MAX_SIDE_CELLS} cells, got {side}"
            ));
        }
        self.predicted.validate()
    }

    /// Cells along each side of the allocentric map.
    pub fn side_cells(&self) -> usize {
        ((self.extent / self.cell_size).ceil() as usize).max(1)
    }

    /// Side of the egocentric map, `2r`.
    pub fn map_side(&self) -> usize {
        2 * self.radius as usize
    }
}

// ---------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------

/// Why an observation was dropped (the mapper's state is left as it was).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    /// Depth holds NaN or infinite values.
    #[error("depth has {count} non-finite values")]
    NanDepth { count: usize },
    /// Depth holds negative values.
    #[error("depth has {count} negative values")]
    NegativeDepth { count: usize },
    /// A semantic pixel holds a class id outside the mpcat40 table.
    #[error("semantic class {class} is not an mpcat40 id (0..{NUM_CLASSES})")]
    UnknownClass { class: u8 },
    /// Camera intrinsics that cannot back-project.
    #[error("bad camera: {0}")]
    BadCamera(String),
    /// Depth or semantic image of the wrong shape or element type.
    #[error("bad image: {0}")]
    BadImage(String),
    /// Non-finite pose.
    #[error("bad pose: {0}")]
    BadPose(String),
}

impl MapError {
    /// A short stable name for counters (`dropped/obs/<kind>`).
    pub fn kind(&self) -> &'static str {
        match self {
            MapError::NanDepth { .. } => "nan-depth",
            MapError::NegativeDepth { .. } => "negative-depth",
            MapError::UnknownClass { .. } => "unknown-class",
            MapError::BadCamera(_) => "bad-camera",
            MapError::BadImage(_) => "bad-image",
            MapError::BadPose(_) => "bad-pose",
        }
    }
}

// ---------------------------------------------------------------------------
// The mapper
// ---------------------------------------------------------------------------

/// Which stream and episode the maps belong to.
#[derive(Debug, Clone, PartialEq)]
struct EpisodeState {
    run_id: String,
    env_id: u32,
    episode_id: u64,
    /// The last applied step.
    last_step: u32,
    /// World `[x, z]` of the corner of allocentric cell (0, 0).
    origin: [f32; 2],
}

/// A read-only view of the allocentric maps of the current episode. Cell
/// `(a, b)` (index `a · side + b`) covers `x ∈ origin.x + [b, b+1)·cell`,
/// `z ∈ origin.z + [a, a+1)·cell`: rows run along +z, columns along +x, as
/// in the sim's navigation grid.
#[derive(Debug, Clone, Copy)]
pub struct Allocentric<'a> {
    pub origin: [f32; 2],
    pub cell_size: f32,
    pub side: usize,
    /// Class bitsets.
    pub semantic: &'a [u64],
    /// [`mast_msgs::occupancy`] values.
    pub occupancy: &'a [u8],
    /// Cells any point fell in this episode.
    pub revealed: &'a [bool],
}

impl Allocentric<'_> {
    /// Index of the cell holding world point `(x, z)`, if inside the map.
    pub fn cell_of(&self, x: f32, z: f32) -> Option<usize> {
        let b = ((x - self.origin[0]) / self.cell_size).floor();
        let a = ((z - self.origin[1]) / self.cell_size).floor();
        let n = self.side as f32;
        (a >= 0.0 && b >= 0.0 && a < n && b < n).then(|| a as usize * self.side + b as usize)
    }

    /// World `(x, z)` of the centre of cell `index`.
    pub fn centre(&self, index: usize) -> (f32, f32) {
        let (a, b) = (index / self.side, index % self.side);
        (
            self.origin[0] + (b as f32 + 0.5) * self.cell_size,
            self.origin[1] + (a as f32 + 0.5) * self.cell_size,
        )
    }
}

/// One env's mapper state: the allocentric maps of its current episode.
#[derive(Debug, Clone)]
pub struct EnvMapper {
    cfg: MapperConfig,
    side: usize,
    similar: Similar,
    episode: Option<EpisodeState>,
    semantic: Vec<u64>,
    occupancy: Vec<u8>,
    revealed: Vec<bool>,
    revealed_count: u32,
    last_coverage: Coverage,
    // Scratch buffers, reused between frames.
    depth: Vec<f32>,
    labels: Vec<u8>,
    col_x: Vec<f32>,
    col_z: Vec<f32>,
    row_h: Vec<f32>,
}

impl EnvMapper {
    /// A mapper with no episode yet. `cfg` should have passed
    /// [`MapperConfig::validate`]; out-of-range sizes are clamped.
    pub fn new(cfg: MapperConfig) -> Self {
        let side = cfg.side_cells().min(MAX_SIDE_CELLS);
        let n = side * side;
        EnvMapper {
            cfg,
            side,
            similar: Similar::new(),
            episode: None,
            semantic: vec![0; n],
            occupancy: vec![UNEXPLORED; n],
            revealed: vec![false; n],
            revealed_count: 0,
            last_coverage: Coverage::default(),
            depth: Vec::new(),
            labels: Vec::new(),
            col_x: Vec::new(),
            col_z: Vec::new(),
            row_h: Vec::new(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &MapperConfig {
        &self.cfg
    }

    /// `(episode_id, last applied step)` of the current episode.
    pub fn current(&self) -> Option<(u64, u32)> {
        self.episode.as_ref().map(|e| (e.episode_id, e.last_step))
    }

    /// Coverage after the last applied observation.
    pub fn coverage(&self) -> Coverage {
        self.last_coverage
    }

    /// The allocentric maps of the current episode (`None` before the first
    /// observation).
    pub fn allocentric(&self) -> Option<Allocentric<'_>> {
        self.episode.as_ref().map(|e| Allocentric {
            origin: e.origin,
            cell_size: self.cfg.cell_size,
            side: self.side,
            semantic: &self.semantic,
            occupancy: &self.occupancy,
            revealed: &self.revealed,
        })
    }

    /// Integrates `obs` and returns the maps to publish, tagged with
    /// `obs.header` and `obs.episode`.
    ///
    /// `Ok(None)` when the observation is stale: a step > 0 of an older
    /// `episode_id` than the current one, or a step ≤ the last applied step
    /// of the current episode (a repeat); it is ignored, never applied
    /// twice. A newer `episode_id`, a step 0 after any later step (a
    /// restarted sim numbers its episodes from 0 again, so its step 0 may
    /// even carry the episode id the dead sim was in), or another
    /// `run_id`/`env_id` than the current episode's, starts a new episode:
    /// the maps are cleared and coverage starts again. Errors leave the
    /// state untouched.
    pub fn update(&mut self, obs: &Observation) -> Result<Option<MapMsg>, MapError> {
        let h = &obs.header;
        let new_episode = match &self.episode {
            None => true,
            Some(e) if e.run_id != h.run_id || e.env_id != h.env_id => true,
            // Step 0 of an older episode: a restarted sim numbering its
            // episodes from 0 again; it starts a new episode below.
            Some(e) if h.episode_id < e.episode_id && h.step > 0 => return Ok(None),
            Some(e) if h.step == 0 && e.last_step > 0 => true,
            Some(e) if h.episode_id == e.episode_id && h.step <= e.last_step => return Ok(None),
            Some(e) => h.episode_id != e.episode_id,
        };
        self.check(obs)?;

        if new_episode {
            self.reset(obs);
        } else if let Some(e) = self.episode.as_mut() {
            e.last_step = h.step;
        }
        let newly = self.integrate(obs);
        self.revealed_count += newly;
        let cell = self.cfg.cell_size;
        self.last_coverage = Coverage {
            revealed: self.revealed_count,
            newly_revealed: newly,
            revealed_area: self.revealed_count as f32 * cell * cell,
        };
        let (semantic, occupancy) = self.egocentric(&obs.pose);
        let n = self.cfg.map_side() as u32;
        Ok(Some(MapMsg {
            header: obs.header.clone(),
            episode: obs.episode.clone(),
            cell_size: cell,
            semantic: Tensor::from_u64(vec![n, n], &semantic),
            occupancy: Tensor::from_u8(vec![n, n], occupancy),
            coverage: self.last_coverage,
        }))
    }

    /// The egocentric crop at `pose` of the current maps: (semantic bitsets,
    /// occupancy), each `2r × 2r` row-major in [`MapMsg`]'s layout: row 0
    /// is farthest ahead, columns grow to the right, the agent sits at the
    /// centre heading up. Nearest-cell sampling at each egocentric cell
    /// centre; cells outside the allocentric map (or before any episode)
    /// are empty and `UNEXPLORED`.
    pub fn egocentric(&self, pose: &Pose) -> (Vec<u64>, Vec<u8>) {
        let n = self.cfg.map_side();
        let mut sem = vec![0u64; n * n];
        let mut occ = vec![UNEXPLORED; n * n];
        let Some(e) = &self.episode else {
            return (sem, occ);
        };
        let inv = 1.0 / self.cfg.cell_size;
        let (s, co) = pose.yaw.sin_cos();
        // Forward and right in allocentric cells (x, z).
        let (fx, fz) = (-s, -co);
        let (rx, rz) = (co, -s);
        let gx0 = (pose.position[0] - e.origin[0]) * inv;
        let gz0 = (pose.position[2] - e.origin[1]) * inv;
        let r = self.cfg.radius as f32;
        let side = self.side as f32;
        for i in 0..n {
            let f = r - i as f32 - 0.5;
            let (bx, bz) = (gx0 + fx * f, gz0 + fz * f);
            for j in 0..n {
                let sd = j as f32 - r + 0.5;
                let gx = (bx + rx * sd).floor();
                let gz = (bz + rz * sd).floor();
                if gx >= 0.0 && gz >= 0.0 && gx < side && gz < side {
                    let k = gz as usize * self.side + gx as usize;
                    sem[i * n + j] = self.semantic[k];
                    occ[i * n + j] = self.occupancy[k];
                }
            }
        }
        (sem, occ)
    }

    /// Validates `obs` and decodes its depth into the scratch buffer. Touches
    /// no map state.
    fn check(&mut self, obs: &Observation) -> Result<(), MapError> {
        let cam = &obs.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        if w == 0 || h == 0 || w > 4096 || h > 4096 {
            return Err(MapError::BadCamera(format!(
                "image size {}x{} outside 1..=4096",
                cam.width, cam.height
            )));
        }
        let finite = [
            cam.fx,
            cam.fy,
            cam.cx,
            cam.cy,
            cam.mount_height,
            cam.max_depth,
        ];
        if finite.iter().any(|v| !v.is_finite()) {
            return Err(MapError::BadCamera("non-finite intrinsics".into()));
        }
        if cam.fx <= 0.0 || cam.fy <= 0.0 {
            return Err(MapError::BadCamera(format!(
                "focal lengths must be > 0, got fx {} fy {}",
                cam.fx, cam.fy
            )));
        }
        if cam.max_depth <= 0.0 {
            return Err(MapError::BadCamera(format!(
                "max_depth must be > 0, got {}",
                cam.max_depth
            )));
        }
        let p = &obs.pose;
        if p.position.iter().chain([&p.yaw]).any(|v| !v.is_finite()) {
            return Err(MapError::BadPose("non-finite position or yaw".into()));
        }
        let shape = [cam.height, cam.width, 1];
        for (name, t, dtype) in [
            ("depth", &obs.depth, DType::F32),
            ("semantic", &obs.semantic, DType::U8),
        ] {
            if t.shape != shape || t.dtype != dtype || t.check().is_err() {
                return Err(MapError::BadImage(format!(
                    "{name} is {:?} {:?} with {} bytes, expected {shape:?} {dtype:?}",
                    t.shape,
                    t.dtype,
                    t.data.len()
                )));
            }
        }
        self.depth.clear();
        self.depth.extend(
            obs.depth
                .data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        );
        let nan = self.depth.iter().filter(|d| !d.is_finite()).count();
        if nan > 0 {
            return Err(MapError::NanDepth { count: nan });
        }
        let negative = self.depth.iter().filter(|&&d| d < 0.0).count();
        if negative > 0 {
            return Err(MapError::NegativeDepth { count: negative });
        }
        if let Some(&class) = obs
            .semantic
            .data
            .iter()
            .find(|&&k| k as usize >= NUM_CLASSES)
        {
            return Err(MapError::UnknownClass { class });
        }
        Ok(())
    }

    /// Clears the maps and starts the episode of `obs`.
    fn reset(&mut self, obs: &Observation) {
        let cell = self.cfg.cell_size;
        let half = self.side as f32 * cell / 2.0;
        let snap = |v: f32| ((v - half) / cell).floor() * cell;
        self.episode = Some(EpisodeState {
            run_id: obs.header.run_id.clone(),
            env_id: obs.header.env_id,
            episode_id: obs.header.episode_id,
            last_step: obs.header.step,
            origin: [snap(obs.pose.position[0]), snap(obs.pose.position[2])],
        });
        self.semantic.fill(0);
        self.occupancy.fill(UNEXPLORED);
        self.revealed.fill(false);
        self.revealed_count = 0;
    }

    /// Writes the points of a validated `obs` into the allocentric maps;
    /// returns the number of cells revealed for the first time.
    fn integrate(&mut self, obs: &Observation) -> u32 {
        let Some(origin) = self.episode.as_ref().map(|e| e.origin) else {
            return 0;
        };
        let cam: &CameraInfo = &obs.camera;
        let (w, h) = (cam.width as usize, cam.height as usize);
        let sem_in = &obs.semantic.data;
        let labels: &[u8] = if self.cfg.predicted.enabled {
            predict_with(
                &self.cfg.predicted,
                &self.similar,
                &obs.header,
                sem_in,
                w,
                h,
                &mut self.labels,
            );
            &self.labels
        } else {
            sem_in
        };

        let inv = 1.0 / self.cfg.cell_size;
        let (s, co) = obs.pose.yaw.sin_cos();
        let (fx, fz) = (-s, -co);
        let (rx, rz) = (co, -s);
        // Per column: world (x, z) displacement per metre of depth, in cells.
        self.col_x.clear();
        self.col_z.clear();
        for u in 0..w {
            let xr = (u as f32 + 0.5 - cam.cx) / cam.fx;
            self.col_x.push((rx * xr + fx) * inv);
            self.col_z.push((rz * xr + fz) * inv);
        }
        // Per row: height above the floor per metre of depth (camera y is
        // down, so a point at depth d is at mount_height - y·d).
        self.row_h.clear();
        for v in 0..h {
            self.row_h.push((v as f32 + 0.5 - cam.cy) / cam.fy);
        }
        let gx0 = (obs.pose.position[0] - origin[0]) * inv;
        let gz0 = (obs.pose.position[2] - origin[1]) * inv;
        let side = self.side;
        let side_f = side as f32;
        let (floor_h, obst_h, sem_h) = (
            self.cfg.floor_height,
            self.cfg.obstacle_height,
            self.cfg.semantic_height,
        );
        let mount = cam.mount_height;
        let max_depth = cam.max_depth;
        let mut newly = 0u32;
        for v in 0..h {
            let ry = self.row_h[v];
            let row = v * w;
            let depth = &self.depth[row..row + w];
            let lab = &labels[row..row + w];
            for u in 0..w {
                let d = depth[u];
                // max_depth: nothing within range; 0: no reading.
                if !(d > 0.0 && d < max_depth) {
                    continue;
                }
                let height = mount - ry * d;
                if height > sem_h {
                    continue;
                }
                let gx = gx0 + self.col_x[u] * d;
                let gz = gz0 + self.col_z[u] * d;
                if !(gx >= 0.0 && gz >= 0.0 && gx < side_f && gz < side_f) {
                    continue;
                }
                let k = gz as usize * side + gx as usize;
                if !self.revealed[k] {
                    self.revealed[k] = true;
                    newly += 1;
                }
                let label = lab[u];
                if label != NO_LABEL {
                    self.semantic[k] |= 1u64 << label;
                }
                if height < floor_h {
                    if self.occupancy[k] != OBSTACLE {
                        self.occupancy[k] = FREE;
                    }
                } else if height <= obst_h {
                    self.occupancy[k] = OBSTACLE;
                }
            }
        }
        newly
    }
}

// ---------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;
    use crate::predicted::{coarse_class, predict_labels, similar_classes};
    use crate::synthetic::{synthetic_camera, synthetic_observation, SYNTHETIC_BOXES};
    use mast_msgs::mpcat40::{self as c, ClassId};
    use mast_msgs::{EpisodeRef, Header, PolarGoal, RewardTerms};

    /// The geometry these tests were written for: 16 × 16 cells of 0.25 m
    /// (one cell per forward step), finer than the default.
    fn fine() -> MapperConfig {
        MapperConfig {
            radius: 8,
            cell_size: 0.25,
            ..MapperConfig::default()
        }
    }
    use mast_scene::{Scene, SceneObject};
    use mast_sim::camera::{render, CameraSpec};
    use mast_sim::navgrid::{NavGrid, NavParams};
    use mast_sim::simulator::House;

    fn observation(house: &House, spec: &CameraSpec, pose: Pose, header: Header) -> Observation {
        let f = render(&house.world, spec, &pose);
        let (h, w) = (spec.height, spec.width);
        Observation {
            header,
            episode: EpisodeRef {
                split: house.split.clone(),
                house: house.index,
                index: 0,
            },
            rgb: Tensor::from_u8(vec![h, w, 3], f.rgb),
            depth: Tensor::from_f32(vec![h, w, 1], &f.depth),
            semantic: Tensor::from_u8(vec![h, w, 1], f.semantic),
            camera: spec.info(),
            pose,
            goal: PolarGoal {
                distance: 0.0,
                angle: 0.0,
            },
            reward: RewardTerms::default(),
            collided: false,
            done: false,
            metrics: None,
        }
    }

    fn bit(k: ClassId) -> u64 {
        1u64 << k
    }

    /// A 6 m × 6 m room (interior x, z ∈ [0, 6]) with 0.2 m walls, floor,
    /// ceiling at 2.6 m and `extra` objects.
    fn box_room(extra: Vec<SceneObject>) -> House {
        let mut objects = vec![
            SceneObject::boxed(c::FLOOR, [-0.2, -0.1, -0.2], [6.2, 0.0, 6.2]),
            SceneObject::boxed(c::CEILING, [-0.2, 2.6, -0.2], [6.2, 2.7, 6.2]),
            SceneObject::boxed(c::WALL, [-0.2, 0.0, -0.2], [0.0, 2.6, 6.2]),
            SceneObject::boxed(c::WALL, [6.0, 0.0, -0.2], [6.2, 2.6, 6.2]),
            SceneObject::boxed(c::WALL, [0.0, 0.0, -0.2], [6.0, 2.6, 0.0]),
            SceneObject::boxed(c::WALL, [0.0, 0.0, 6.0], [6.0, 2.6, 6.2]),
        ];
        objects.extend(extra);
        let scene = Scene {
            name: "box-room".into(),
            objects,
            rooms: vec![],
            textures: Vec::new(),
        };
        House::new(scene, "test".into(), 0, &NavParams::default())
    }

    /// 36 observations turning in place at `pos`, 10° apart.
    fn full_turn(house: &House, pos: [f32; 3], episode: u64) -> Vec<Observation> {
        let spec = CameraSpec::default();
        (0..36)
            .map(|k| {
                let yaw = (k as f32 * 10.0).to_radians();
                let pose = Pose { position: pos, yaw };
                observation(house, &spec, pose, Header::new("test", 0, episode, k))
            })
            .collect()
    }

    #[test]
    fn box_room_table_and_walls_land_where_they_are() {
        // Table 2 m ahead of the agent (yaw 0 faces -Z): footprint
        // x ∈ [2.5, 3.5], z ∈ [1.2, 1.8], 0.75 m high.
        let (tmin, tmax) = ([2.5, 0.0, 1.2], [3.5, 0.75, 1.8]);
        let house = box_room(vec![SceneObject::boxed(c::TABLE, tmin, tmax)]);
        let mut m = EnvMapper::new(fine());
        for o in full_turn(&house, [3.0, 0.0, 3.5], 0) {
            m.update(&o).unwrap().unwrap();
        }
        let a = m.allocentric().unwrap();
        let cell = a.cell_size;
        // Chebyshev distance in cells from a cell centre to the footprint.
        let dist_to = |x: f32, z: f32, lo: [f32; 3], hi: [f32; 3]| {
            let dx = (lo[0] - x).max(0.0).max(x - hi[0]);
            let dz = (lo[2] - z).max(0.0).max(z - hi[2]);
            dx.max(dz) / cell
        };
        let mut covered = 0;
        let mut table_cells = 0;
        for k in 0..a.side * a.side {
            let (x, z) = a.centre(k);
            let in_footprint = (x - cell / 2.0) < tmax[0]
                && (x + cell / 2.0) > tmin[0]
                && (z - cell / 2.0) < tmax[2]
                && (z + cell / 2.0) > tmin[2];
            if in_footprint && a.revealed[k] {
                covered += 1;
                assert!(
                    a.semantic[k] & bit(c::TABLE) != 0,
                    "observed footprint cell at ({x}, {z}) lacks TABLE"
                );
                assert_eq!(a.occupancy[k], OBSTACLE, "table cell ({x}, {z})");
            }
            if a.semantic[k] & bit(c::TABLE) != 0 {
                table_cells += 1;
                // Beyond the footprint by at most one cell (centre within
                // 1.5 cells of the footprint's edge).
                assert!(
                    dist_to(x, z, tmin, tmax) <= 1.5,
                    "TABLE at ({x}, {z}), far from the table"
                );
            }
            if a.semantic[k] & bit(c::WALL) != 0 {
                // Centre within one cell (plus half a cell) of a wall face.
                let d = x
                    .abs()
                    .min((6.0 - x).abs())
                    .min(z.abs())
                    .min((6.0 - z).abs());
                assert!(d <= 1.5 * cell, "WALL at ({x}, {z}), {d} m from the walls");
            }
            if a.revealed[k] {
                // Nothing behind the walls: centres within the room plus
                // one cell.
                assert!(
                    (-cell..=6.0 + cell).contains(&x) && (-cell..=6.0 + cell).contains(&z),
                    "revealed cell at ({x}, {z}) behind a wall"
                );
            } else {
                assert_eq!(a.occupancy[k], UNEXPLORED);
                assert_eq!(a.semantic[k], 0);
            }
        }
        // The footprint is 4 × 4 cells (z edges 1.2/1.8 cut two rows): most
        // of it is seen from above.
        assert!(covered >= 12, "only {covered} footprint cells observed");
        assert!(table_cells <= 6 * 6, "{table_cells} TABLE cells");
        // The walls: 4 sides × 24 cells, nearly all seen with the WALL bit.
        let walls = a
            .semantic
            .iter()
            .filter(|&&s| s & bit(c::WALL) != 0)
            .count();
        assert!(walls >= 80, "only {walls} wall cells");
        // The floor between the agent and the walls is free.
        let k = a.cell_of(1.1, 3.1).unwrap();
        assert_eq!(a.occupancy[k], FREE);
        assert!(a.semantic[k] & bit(c::FLOOR) != 0);
        // Ceiling points (2.6 m) are above the semantic height: no bits.
        assert!(a.semantic.iter().all(|&s| s & bit(c::CEILING) == 0));
    }

    /// Agreement of a map with the navigation grid of one house.
    #[derive(Debug, Default)]
    struct Agreement {
        /// Observed cells with a ground-truth label.
        compared: usize,
        agree: usize,
        /// Observed cells left out: free core, blocked 5 cm ring.
        boundary: usize,
        /// Observed cells left out: under half of the core blocked.
        mixed: usize,
        /// Of the mixed ones, those the map calls OBSTACLE.
        mixed_obstacle: usize,
        /// Agreement without leaving out the boundary cells (for the docs).
        plain_compared: usize,
        plain_agree: usize,
    }

    /// Maps house `k` of the val split from 10 episode starts, 12 views
    /// 30° apart at each, and compares the occupancy of the observed cells
    /// with a point-sized agent's navigation grid.
    fn house_agreement(k: u32) -> Agreement {
        use mast_scene::{house, split::Split};
        let scene = house::generate(Split::Val.house_seed(k), &Default::default());
        let house = House::new(scene, "val".into(), k, &NavParams::default());
        // Ground truth: where a point-sized agent's centre may be (radius
        // 1 mm: the grid's box test is `distance < radius`, so radius 0
        // would block nothing).
        let gt = NavGrid::build(
            &house.scene,
            &house.world,
            &NavParams {
                agent_radius: 0.001,
                ..Default::default()
            },
        );
        let spec = CameraSpec::default();
        let mut m = EnvMapper::new(fine());
        let mut step = 0;
        for i in 0..10 {
            let ep = house.episode(i, &Default::default()).unwrap();
            for t in 0..12 {
                let pose = Pose {
                    position: ep.start,
                    yaw: ep.start_yaw + (t as f32 * 30.0).to_radians(),
                };
                let o = observation(&house, &spec, pose, Header::new("test", 0, 0, step));
                m.update(&o).unwrap().unwrap();
                step += 1;
            }
        }
        let a = m.allocentric().unwrap();
        // 5 cm cells per map cell side; the map lattice (multiples of the
        // cell size) and the grid (origin at the house corner, 0) nest.
        let per = (a.cell_size / gt.cell).round() as i64;
        assert!((per as f32 * gt.cell - a.cell_size).abs() < 1e-5);
        // Outside the grid counts as blocked, as in the grid itself.
        let blocked = |i: i64, j: i64| {
            i < 0
                || j < 0
                || i >= gt.depth as i64
                || j >= gt.width as i64
                || !gt.is_navigable(i as usize, j as usize)
        };
        let mut r = Agreement::default();
        let diag = std::env::var("MAPPER_DIAG").is_ok();
        for cell in 0..a.side * a.side {
            let occ = a.occupancy[cell];
            if occ == UNEXPLORED {
                continue;
            }
            let (x, z) = a.centre(cell);
            let j0 = ((x - a.cell_size / 2.0 - gt.origin[0]) / gt.cell).round() as i64;
            let i0 = ((z - a.cell_size / 2.0 - gt.origin[1]) / gt.cell).round() as i64;
            let mut core = 0;
            let mut ring = 0;
            for i in i0 - 1..i0 + per + 1 {
                for j in j0 - 1..j0 + per + 1 {
                    if blocked(i, j) {
                        let inside = (i0..i0 + per).contains(&i) && (j0..j0 + per).contains(&j);
                        if inside {
                            core += 1;
                        } else {
                            ring += 1;
                        }
                    }
                }
            }
            let sub = (per * per) as usize;
            let truth = if 2 * core >= sub {
                OBSTACLE
            } else if core == 0 {
                FREE
            } else {
                r.mixed += 1;
                r.mixed_obstacle += (occ == OBSTACLE) as usize;
                continue;
            };
            r.plain_compared += 1;
            r.plain_agree += (occ == truth) as usize;
            if truth == FREE && ring > 0 {
                r.boundary += 1;
                continue;
            }
            r.compared += 1;
            if occ == truth {
                r.agree += 1;
            } else if diag {
                let names: Vec<&str> = (0..NUM_CLASSES)
                    .filter(|&b| a.semantic[cell] & (1u64 << b) != 0)
                    .map(|b| c::CLASSES[b].name)
                    .collect();
                eprintln!(
                    "  ({x:.2}, {z:.2}): map {occ}, truth {truth} ({core} blocked) {names:?}"
                );
            }
        }
        r
    }

    #[test]
    fn occupancy_agrees_with_the_navigation_grid() {
        for k in 0..3 {
            let r = house_agreement(k);
            let share = r.agree as f64 / r.compared as f64;
            eprintln!(
                "house val/{k}: {:.2}% of {} cells agree; left out {} boundary and {} mixed \
                 cells ({:.1}% of the mixed OBSTACLE); without leaving out the boundary: \
                 {:.2}% of {}",
                share * 100.0,
                r.compared,
                r.boundary,
                r.mixed,
                100.0 * r.mixed_obstacle as f64 / r.mixed.max(1) as f64,
                100.0 * r.plain_agree as f64 / r.plain_compared as f64,
                r.plain_compared,
            );
            assert!(
                r.compared > 500,
                "house {k}: only {} cells compared",
                r.compared
            );
            assert!(share >= 0.95, "house {k}: {:.2}% agreement", share * 100.0);
            // Cells a wall or object crosses are mostly seen as obstacles.
            assert!(r.mixed_obstacle * 10 >= r.mixed * 8, "house {k}: {r:?}");
        }
    }

    #[test]
    fn ahead_is_up_and_left_is_left_in_the_crop() {
        for yaw in [0.0f32, 2.0] {
            let (s, co) = yaw.sin_cos();
            let (fwd, right) = ([-s, -co], [co, -s]);
            let (px, pz) = (10.0, 10.0);
            // A point `f` ahead and `r` to the right of the agent.
            let at = |f: f32, r: f32| {
                [
                    px + fwd[0] * f + right[0] * r,
                    pz + fwd[1] * f + right[1] * r,
                ]
            };
            let block = |class, centre: [f32; 2], half: f32, top: f32| {
                SceneObject::boxed(
                    class,
                    [centre[0] - half, 0.0, centre[1] - half],
                    [centre[0] + half, top, centre[1] + half],
                )
            };
            let scene = Scene {
                name: "convention".into(),
                objects: vec![
                    SceneObject::boxed(c::FLOOR, [0.0, -0.1, 0.0], [20.0, 0.0, 20.0]),
                    block(c::CABINET, at(1.6, 0.0), 0.3, 1.0),
                    block(c::SOFA, at(1.6, -1.2), 0.2, 1.0),
                ],
                rooms: vec![],
                textures: Vec::new(),
            };
            let house = House::new(scene, "test".into(), 0, &NavParams::default());
            let pose = Pose {
                position: [px, 0.0, pz],
                yaw,
            };
            let o = observation(
                &house,
                &CameraSpec::default(),
                pose,
                Header::new("t", 0, 0, 0),
            );
            let mut m = EnvMapper::new(fine());
            let msg = m.update(&o).unwrap().unwrap();
            let r = m.config().radius as usize;
            let n = 2 * r;
            assert_eq!(msg.semantic.shape, vec![n as u32, n as u32]);
            let sem = msg.semantic.to_u64().unwrap();
            let cells = |k: ClassId| {
                (0..n * n)
                    .filter(|&x| sem[x] & bit(k) != 0)
                    .map(|x| (x / n, x % n))
                    .collect::<Vec<_>>()
            };
            let cab = cells(c::CABINET);
            assert!(!cab.is_empty(), "yaw {yaw}: cabinet not in the crop");
            assert!(cab.iter().all(|&(i, _)| i < r), "yaw {yaw}: {cab:?}");
            assert!(cab.iter().any(|&(_, j)| j == r - 1), "yaw {yaw}: {cab:?}");
            assert!(cab.iter().any(|&(_, j)| j == r), "yaw {yaw}: {cab:?}");
            let sofa = cells(c::SOFA);
            assert!(!sofa.is_empty(), "yaw {yaw}: sofa not in the crop");
            assert!(
                sofa.iter().all(|&(i, j)| j < r - 2 && i < r),
                "yaw {yaw}: {sofa:?}"
            );
            // The cell just behind the agent is not seen (no camera there).
            let occ = msg.occupancy.as_u8().unwrap();
            assert_eq!(occ[(r + 1) * n + r], UNEXPLORED);
        }
    }

    fn synthetic_sequence(episode: u64, steps: u32) -> Vec<Observation> {
        let cam = synthetic_camera(64);
        (0..steps)
            .map(|k| {
                let pose = Pose {
                    position: [3.0 + 0.25 * (k % 8) as f32, 0.0, 4.0 - 0.1 * k as f32],
                    yaw: 0.4 * k as f32 - 1.0,
                };
                synthetic_observation(&cam, &pose, Header::new("test", 0, episode, k))
            })
            .collect()
    }

    #[test]
    fn repeats_and_old_episodes_are_ignored_and_new_episodes_reset() {
        let seq = synthetic_sequence(3, 6);
        let mut m = EnvMapper::new(fine());
        for o in &seq[..4] {
            m.update(o).unwrap().unwrap();
        }
        let snapshot = |m: &EnvMapper| {
            let a = m.allocentric().unwrap();
            (
                a.semantic.to_vec(),
                a.occupancy.to_vec(),
                m.coverage(),
                m.current(),
            )
        };
        let before = snapshot(&m);
        // A repeat of the last step and of an earlier step.
        assert_eq!(m.update(&seq[3]).unwrap(), None);
        assert_eq!(m.update(&seq[1]).unwrap(), None);
        // An older episode, even with a later step.
        let mut old = seq[5].clone();
        old.header.episode_id = 2;
        assert_eq!(m.update(&old).unwrap(), None);
        assert_eq!(snapshot(&m), before);
        assert_eq!(m.current(), Some((3, 3)));
        // The next step applies.
        let msg = m.update(&seq[4]).unwrap().unwrap();
        assert_eq!(msg.header, seq[4].header);
        assert!(msg.coverage.revealed >= before.2.revealed);
        // A newer episode resets: coverage is this observation's reveal.
        let mut next = seq[0].clone();
        next.header.episode_id = 4;
        let msg = m.update(&next).unwrap().unwrap();
        assert_eq!(msg.coverage.revealed, msg.coverage.newly_revealed);
        let mut fresh = EnvMapper::new(fine());
        let alone = fresh.update(&next).unwrap().unwrap();
        assert_eq!(msg, alone, "a reset map equals a fresh mapper's");
        assert_eq!(m.current(), Some((4, 0)));
        // Step 0 of the new episode is now a repeat.
        assert_eq!(m.update(&next).unwrap(), None);
        // A restarted sim: step 0 of episode 0 again starts a new episode.
        let mut restarted = seq[0].clone();
        restarted.header.episode_id = 0;
        let msg = m.update(&restarted).unwrap().unwrap();
        let alone = EnvMapper::new(fine()).update(&restarted).unwrap().unwrap();
        assert_eq!(msg, alone, "a restart resets the map");
        assert_eq!(m.current(), Some((0, 0)));
        // Restarted again while still in its first episode: the new sim's
        // step 0 carries the episode id the mapper is in, after later steps.
        for step in seq.iter().skip(1).take(3) {
            let mut later = step.clone();
            later.header.episode_id = 0;
            m.update(&later).unwrap().unwrap();
        }
        assert_eq!(m.current(), Some((0, 3)));
        let msg = m.update(&restarted).unwrap().unwrap();
        assert_eq!(
            msg, alone,
            "a step 0 after step 3 of the same episode resets"
        );
        assert_eq!(m.current(), Some((0, 0)));
        assert_eq!(
            m.update(&restarted).unwrap(),
            None,
            "and a re-sent step 0 is a repeat"
        );
    }

    #[test]
    fn coverage_grows_and_sums_its_increments() {
        let house = box_room(vec![SceneObject::boxed(
            c::SOFA,
            [1.0, 0.0, 1.0],
            [2.5, 0.8, 1.8],
        )]);
        let spec = CameraSpec::square(64);
        let mut m = EnvMapper::new(fine());
        let (mut last, mut sum) = (0u32, 0u32);
        for k in 0..40u32 {
            let pose = Pose {
                position: [1.0 + 0.1 * k as f32, 0.0, 5.0 - 0.08 * k as f32],
                yaw: 0.35 * k as f32,
            };
            let o = observation(&house, &spec, pose, Header::new("t", 0, 0, k));
            let cov = m.update(&o).unwrap().unwrap().coverage;
            assert!(cov.revealed >= last, "coverage fell at step {k}");
            sum += cov.newly_revealed;
            assert_eq!(cov.revealed, sum);
            assert_eq!(cov.revealed - last, cov.newly_revealed);
            assert!((cov.revealed_area - cov.revealed as f32 * 0.0625).abs() < 1e-3);
            last = cov.revealed;
        }
        // The room is 24 × 24 cells; most of it is seen.
        assert!(last > 400, "revealed {last}");
        assert!(last <= 26 * 26, "revealed {last}");
        let a = m.allocentric().unwrap();
        assert_eq!(a.revealed.iter().filter(|&&r| r).count() as u32, last);
    }

    #[test]
    fn bad_observations_are_rejected_and_change_nothing() {
        let seq = synthetic_sequence(0, 3);
        let mut m = EnvMapper::new(fine());
        m.update(&seq[0]).unwrap().unwrap();
        let before = (m.egocentric(&seq[1].pose), m.coverage(), m.current());

        let mut nan = seq[1].clone();
        let mut d = nan.depth.to_f32().unwrap();
        d[100] = f32::NAN;
        d[200] = f32::INFINITY;
        nan.depth = Tensor::from_f32(nan.depth.shape.clone(), &d);
        let err = m.update(&nan).unwrap_err();
        assert_eq!(err, MapError::NanDepth { count: 2 });
        assert_eq!(err.kind(), "nan-depth");

        let mut class = seq[1].clone();
        class.semantic.data[7] = 200;
        let err = m.update(&class).unwrap_err();
        assert_eq!(err, MapError::UnknownClass { class: 200 });
        assert_eq!(err.kind(), "unknown-class");

        let mut cam = seq[1].clone();
        cam.camera.fx = 0.0;
        assert_eq!(m.update(&cam).unwrap_err().kind(), "bad-camera");
        let mut neg = seq[1].clone();
        let mut d = neg.depth.to_f32().unwrap();
        d[0] = -1.0;
        neg.depth = Tensor::from_f32(neg.depth.shape.clone(), &d);
        assert_eq!(m.update(&neg).unwrap_err().kind(), "negative-depth");
        let mut shape = seq[1].clone();
        shape.semantic = Tensor::from_u8(vec![2, 2, 1], vec![0; 4]);
        assert_eq!(m.update(&shape).unwrap_err().kind(), "bad-image");
        // A bad observation of a new episode does not reset either.
        let mut new_ep = nan.clone();
        new_ep.header.episode_id = 9;
        assert!(m.update(&new_ep).is_err());

        assert_eq!(
            (m.egocentric(&seq[1].pose), m.coverage(), m.current()),
            before
        );
        // The good version of the step still applies afterwards.
        assert!(m.update(&seq[1]).unwrap().is_some());
    }

    #[test]
    fn same_observations_give_identical_maps() {
        let seq = synthetic_sequence(0, 12);
        for cfg in [
            fine(),
            MapperConfig {
                predicted: PredictedSemantics {
                    enabled: true,
                    seed: 5,
                    ..Default::default()
                },
                ..Default::default()
            },
        ] {
            let mut a = EnvMapper::new(cfg.clone());
            let mut b = EnvMapper::new(cfg.clone());
            for o in &seq {
                let ma = a.update(o).unwrap().unwrap();
                let mb = b.update(o).unwrap().unwrap();
                let bytes = mast_msgs::encode(&ma);
                assert_eq!(bytes, mast_msgs::encode(&mb));
                // The message is valid on the wire.
                assert_eq!(mast_msgs::decode::<MapMsg>(&bytes).unwrap(), ma);
            }
        }
    }

    /// Total number of class bits set in the allocentric map.
    fn bits(m: &EnvMapper) -> u32 {
        let a = m.allocentric().unwrap();
        a.semantic.iter().map(|s| s.count_ones()).sum()
    }

    #[test]
    fn predicted_semantics_drop_and_confuse_labels_deterministically() {
        let seq = synthetic_sequence(0, 10);
        let predicted = |p: PredictedSemantics| MapperConfig {
            predicted: p,
            ..fine()
        };
        let run = |cfg: MapperConfig| {
            let mut m = EnvMapper::new(cfg);
            let msgs: Vec<_> = seq.iter().map(|o| m.update(o).unwrap().unwrap()).collect();
            (m, msgs)
        };
        let (truth, truth_msgs) = run(fine());
        // Disabled: ground truth, whatever the other settings.
        let (_, off) = run(predicted(PredictedSemantics {
            enabled: false,
            seed: 9,
            keep_fraction: 0.1,
            confusion: 1.0,
            coarse: true,
        }));
        assert_eq!(off, truth_msgs);
        let on = PredictedSemantics {
            enabled: true,
            seed: 1,
            keep_fraction: 0.3,
            confusion: 0.2,
            coarse: false,
        };
        let (p1, m1) = run(predicted(on.clone()));
        let (_, m1b) = run(predicted(on.clone()));
        assert_eq!(m1, m1b, "same seed, same maps");
        let (_, m2) = run(predicted(PredictedSemantics {
            seed: 2,
            ..on.clone()
        }));
        assert_ne!(m1, m2, "another seed, other maps");
        assert!(
            bits(&p1) < bits(&truth),
            "{} vs {}",
            bits(&p1),
            bits(&truth)
        );
        // Occupancy and coverage do not depend on the labels.
        for (a, b) in m1.iter().zip(&truth_msgs) {
            assert_eq!(a.occupancy, b.occupancy);
            assert_eq!(a.coverage, b.coverage);
        }

        // Label level: confusion only into similar classes, drops only.
        let o = &seq[0];
        let (w, h) = (o.camera.width as usize, o.camera.height as usize);
        let sem = o.semantic.as_u8().unwrap();
        let mut out = Vec::new();
        let all = PredictedSemantics {
            enabled: true,
            seed: 3,
            keep_fraction: 1.0,
            confusion: 1.0,
            coarse: false,
        };
        predict_labels(&all, &o.header, sem, w, h, &mut out);
        let (mut kept, mut confused) = (0, 0);
        for (p, (&t, &l)) in sem.iter().zip(&out).enumerate() {
            if l == NO_LABEL {
                // Only unconfident pixels are dropped with keep_fraction 1.
                let (v, u) = (p / w, p % w);
                let uniform = (v.saturating_sub(1)..=(v + 1).min(h - 1)).all(|vv| {
                    (u.saturating_sub(1)..=(u + 1).min(w - 1)).all(|uu| sem[vv * w + uu] == t)
                });
                assert!(!uniform, "a confident pixel was dropped");
                continue;
            }
            kept += 1;
            if similar_classes(t).is_empty() {
                assert_eq!(l, t);
            } else {
                confused += 1;
                assert!(similar_classes(t).contains(&l), "{t} became {l}");
            }
        }
        assert!(kept > w * h / 2 && confused > 100, "{kept} {confused}");
        // With the default fraction, about 70% of the confident labels stay.
        let mut out2 = Vec::new();
        let dflt = PredictedSemantics::default();
        predict_labels(&dflt, &o.header, sem, w, h, &mut out2);
        let kept2 = out2.iter().filter(|&&l| l != NO_LABEL).count();
        let share = kept2 as f64 / kept as f64;
        assert!((0.65..0.75).contains(&share), "kept {share}");
        // Coarse: only coarse classes come out.
        let coarse = PredictedSemantics {
            coarse: true,
            ..all.clone()
        };
        predict_labels(&coarse, &o.header, sem, w, h, &mut out);
        assert!(out.iter().all(|&l| l == NO_LABEL || coarse_class(l) == l));
        assert!(out.contains(&c::FURNITURE));
    }

    #[test]
    fn config_validation_names_the_key() {
        assert_eq!(MapperConfig::default().validate(), Ok(()));
        assert_eq!(fine().validate(), Ok(()));
        let bad = MapperConfig {
            radius: 0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("mapper.radius"));
        let bad = MapperConfig {
            obstacle_height: 0.05,
            ..Default::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .contains("mapper.obstacle_height"));
        let bad = MapperConfig {
            extent: 1000.0,
            ..fine()
        };
        assert!(bad.validate().unwrap_err().contains("mapper.extent"));
        let bad = MapperConfig {
            predicted: PredictedSemantics {
                keep_fraction: 1.5,
                ..Default::default()
            },
            ..Default::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .contains("mapper.predicted.keep_fraction"));
        // serde: defaults fill in, unknown keys are refused.
        let cfg: MapperConfig =
            serde_json::from_str(r#"{"radius": 6, "predicted": {"enabled": true}}"#).unwrap();
        assert_eq!(cfg.radius, 6);
        assert_eq!(cfg.cell_size, 0.5);
        assert!(cfg.predicted.enabled);
        assert_eq!(cfg.predicted.keep_fraction, 0.7);
        assert!(serde_json::from_str::<MapperConfig>(r#"{"radius_": 4}"#).is_err());
    }

    #[test]
    fn the_synthetic_room_maps_its_boxes() {
        let cam = synthetic_camera(64);
        let mut m = EnvMapper::new(fine());
        for k in 0..36 {
            let pose = Pose {
                position: [4.0, 0.0, 3.2],
                yaw: (k as f32 * 10.0).to_radians(),
            };
            let o = synthetic_observation(&cam, &pose, Header::new("s", 0, 0, k));
            m.update(&o).unwrap().unwrap();
        }
        let a = m.allocentric().unwrap();
        for (class, lo, hi) in SYNTHETIC_BOXES {
            let k = a
                .cell_of((lo[0] + hi[0]) / 2.0, (lo[2] + hi[2]) / 2.0)
                .unwrap();
            if a.revealed[k] {
                assert!(a.semantic[k] & bit(class) != 0, "class {class}");
                assert_eq!(a.occupancy[k], OBSTACLE);
            }
        }
        let k = a.cell_of(4.6, 2.0).unwrap();
        assert_eq!(a.occupancy[k], FREE);
    }
}
