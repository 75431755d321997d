//! Habitat's PointNav v1 task: episode sampling, the agent's motion, reward
//! terms, success and SPL.
//!
//! Episodes are a pure function of `(scene, episode seed)`: start and goal
//! are centres of navigable cells on the same island with geodesic distance
//! in `[min_geodesic, max_geodesic]` and geodesic/euclidean ratio ≥
//! `min_ratio` (Habitat's filter for trivially straight episodes).
//!
//! Motion: `MOVE_FORWARD` walks `forward_step` along the heading in sub-steps
//! of half a grid cell; the agent's centre must stay on navigable cells (the
//! grid already keeps it one radius from every solid, as Habitat's navmesh
//! does). With sliding on, a blocked sub-step keeps whichever axis-aligned
//! part of it is free, so the agent glides along walls; with sliding off the
//! move stops at the obstacle. Either way the move counts as a collision.

use crate::navgrid::{GeodesicField, NavGrid};
use mast_msgs::{Action, EpisodeMetrics, EpisodeRef, PolarGoal, Pose, RewardTerms};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};
use std::f32::consts::PI;

/// Task settings (the `[sim.task]` config section). Defaults are Habitat
/// PointNav v1's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskParams {
    /// MOVE_FORWARD distance, metres. Default 0.25.
    pub forward_step: f32,
    /// TURN_LEFT / TURN_RIGHT angle, degrees. Default 10.
    pub turn_deg: f32,
    /// STOP within this geodesic distance of the goal succeeds, metres. Default 0.2.
    pub success_distance: f32,
    /// Episodes end after this many actions. Default 500.
    pub max_steps: u32,
    /// Slide along obstacles instead of stopping at them. Default true.
    pub sliding: bool,
    /// Shortest allowed start-goal geodesic distance, metres. Default 1.
    pub min_geodesic: f32,
    /// Longest allowed start-goal geodesic distance, metres. Default 30.
    pub max_geodesic: f32,
    /// Smallest allowed geodesic/euclidean ratio. Default 1.1.
    pub min_ratio: f32,
    /// Reward per step. Default −0.01.
    pub slack_reward: f32,
    /// Reward for a successful STOP. Default 2.5.
    pub success_reward: f32,
    /// Reward for a move that collided. Default −0.0001 (0.01 × slack).
    pub collision_reward: f32,
}

impl Default for TaskParams {
    fn default() -> Self {
        TaskParams {
            forward_step: 0.25,
            turn_deg: 10.0,
            success_distance: 0.2,
            max_steps: 500,
            sliding: true,
            min_geodesic: 1.0,
            max_geodesic: 30.0,
            min_ratio: 1.1,
            slack_reward: -0.01,
            success_reward: 2.5,
            collision_reward: -0.0001,
        }
    }
}

/// Tries before a scene is declared to have no valid episode.
const SAMPLE_TRIES: usize = 200;

/// One episode's definition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSpec {
    pub reference: EpisodeRef,
    /// Start `[x, y, z]` on the floor.
    pub start: [f32; 3],
    /// Start heading, radians.
    pub start_yaw: f32,
    /// Goal `[x, y, z]` on the floor.
    pub goal: [f32; 3],
    /// Geodesic start-goal distance, metres.
    pub geodesic_distance: f32,
    /// Euclidean start-goal distance, metres.
    pub euclidean_distance: f32,
}

/// The scene has no start/goal pair that meets the rules.
#[derive(Debug, Clone, thiserror::Error)]
#[error(
    "no valid episode after {tries} tries ({navigable} navigable cells, largest island {largest})"
)]
pub struct NoEpisode {
    pub tries: usize,
    pub navigable: usize,
    pub largest: usize,
}

/// Samples the episode `reference` of a scene from `seed`.
pub fn sample_episode(
    grid: &NavGrid,
    seed: u64,
    reference: EpisodeRef,
    p: &TaskParams,
) -> Result<EpisodeSpec, NoEpisode> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let cells = grid.navigable_cells();
    let fail = NoEpisode {
        tries: SAMPLE_TRIES,
        navigable: cells.len(),
        largest: grid.island_sizes().iter().copied().max().unwrap_or(0),
    };
    if cells.is_empty() {
        return Err(fail);
    }
    for _ in 0..SAMPLE_TRIES {
        let (si, sj) = cells[rng.random_range(0..cells.len())];
        let (sx, sz) = grid.centre(si, sj);
        // Only the cells up to the farthest goal allowed are searched, and
        // they come row-major, as the navigable cells do.
        let field = grid.geodesic_field(sx, sz);
        let candidates: Vec<(usize, usize, f32, f32)> = field
            .cells_within(p.max_geodesic)
            .into_iter()
            .filter_map(|(i, j, g)| {
                let (x, z) = grid.centre(i, j);
                let e = ((x - sx).powi(2) + (z - sz).powi(2)).sqrt();
                (g >= p.min_geodesic && g >= p.min_ratio * e).then_some((i, j, g, e))
            })
            .collect();
        if candidates.is_empty() {
            continue;
        }
        let (gi, gj, geo, euc) = candidates[rng.random_range(0..candidates.len())];
        let (gx, gz) = grid.centre(gi, gj);
        let start_yaw = rng.random_range(-PI..PI);
        return Ok(EpisodeSpec {
            reference,
            start: [sx, 0.0, sz],
            start_yaw,
            goal: [gx, 0.0, gz],
            geodesic_distance: geo,
            euclidean_distance: euc,
        });
    }
    Err(fail)
}

/// What one action did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    pub reward: RewardTerms,
    pub collided: bool,
    pub done: bool,
    /// Present iff `done`.
    pub metrics: Option<EpisodeMetrics>,
}

/// A running episode: the agent's state and the measures so far.
#[derive(Debug)]
pub struct Episode {
    pub spec: EpisodeSpec,
    field: GeodesicField,
    pub position: [f32; 3],
    pub yaw: f32,
    pub steps: u32,
    pub path_length: f32,
    pub collisions: u32,
    pub done: bool,
    distance: f32,
}

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let mut a = a % (2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI;
    } else if a > PI {
        a -= 2.0 * PI;
    }
    a
}

impl Episode {
    /// Starts `spec` on `grid`.
    pub fn new(grid: &NavGrid, spec: EpisodeSpec) -> Episode {
        let field = grid.geodesic_field(spec.goal[0], spec.goal[2]);
        let distance = field.at_point(grid, spec.start[0], spec.start[2]);
        Episode {
            position: spec.start,
            yaw: spec.start_yaw,
            spec,
            field,
            steps: 0,
            path_length: 0.0,
            collisions: 0,
            done: false,
            distance,
        }
    }

    /// The geodesic field towards this episode's goal.
    pub fn field(&self) -> &GeodesicField {
        &self.field
    }

    /// Current geodesic distance to the goal, metres.
    pub fn distance_to_goal(&self) -> f32 {
        self.distance
    }

    /// The agent's pose.
    pub fn pose(&self) -> Pose {
        Pose {
            position: self.position,
            yaw: self.yaw,
        }
    }

    /// The goal in the agent's frame: distance and bearing (positive left).
    pub fn polar_goal(&self) -> PolarGoal {
        let dx = self.spec.goal[0] - self.position[0];
        let dz = self.spec.goal[2] - self.position[2];
        let (s, c) = self.yaw.sin_cos();
        // Agent frame: forward f = (−sin, −cos), left l = (−cos, +sin).
        let forward = -s * dx - c * dz;
        let left = -c * dx + s * dz;
        PolarGoal {
            distance: (dx * dx + dz * dz).sqrt(),
            angle: if forward == 0.0 && left == 0.0 {
                0.0
            } else {
                left.atan2(forward)
            },
        }
    }

    /// Applies `action`. Calling it on a finished episode is a bug.
    pub fn step(&mut self, grid: &NavGrid, action: Action, p: &TaskParams) -> StepOutcome {
        assert!(!self.done, "step on a finished episode");
        let mut reward = RewardTerms {
            slack: p.slack_reward,
            ..Default::default()
        };
        let mut collided = false;
        let mut success = false;
        match action {
            Action::Stop => {
                self.done = true;
                success = self.distance < p.success_distance;
                if success {
                    reward.success = p.success_reward;
                }
            }
            Action::TurnLeft => self.yaw = wrap_angle(self.yaw + p.turn_deg.to_radians()),
            Action::TurnRight => self.yaw = wrap_angle(self.yaw - p.turn_deg.to_radians()),
            Action::MoveForward => {
                let (walked, blocked) = self.walk(grid, p);
                self.path_length += walked;
                collided = blocked;
            }
        }
        self.steps += 1;
        if collided {
            self.collisions += 1;
            reward.collision = p.collision_reward;
        }
        let before = self.distance;
        self.distance = self
            .field
            .at_point(grid, self.position[0], self.position[2]);
        reward.progress = before - self.distance;
        if self.steps >= p.max_steps {
            self.done = true;
        }
        let metrics = self.done.then(|| self.metrics(success));
        StepOutcome {
            reward,
            collided,
            done: self.done,
            metrics,
        }
    }

    /// Walks forward; returns `(distance actually walked, collided)`.
    fn walk(&mut self, grid: &NavGrid, p: &TaskParams) -> (f32, bool) {
        let (s, c) = self.yaw.sin_cos();
        let n = (p.forward_step / (grid.cell / 2.0)).ceil().max(1.0) as usize;
        let sub = p.forward_step / n as f32;
        let (dx, dz) = (-s * sub, -c * sub);
        let (mut x, mut z) = (self.position[0], self.position[2]);
        let mut walked = 0.0;
        let mut collided = false;
        for _ in 0..n {
            let step = if grid.is_navigable_point(x + dx, z + dz) {
                Some((dx, dz))
            } else {
                collided = true;
                if !p.sliding {
                    break;
                }
                // Keep the larger free axis-aligned component.
                let (first, second) = if dx.abs() >= dz.abs() {
                    ((dx, 0.0), (0.0, dz))
                } else {
                    ((0.0, dz), (dx, 0.0))
                };
                [first, second].into_iter().find(|&(ax, az)| {
                    (ax != 0.0 || az != 0.0) && grid.is_navigable_point(x + ax, z + az)
                })
            };
            match step {
                Some((ax, az)) => {
                    x += ax;
                    z += az;
                    walked += (ax * ax + az * az).sqrt();
                }
                None => break,
            }
        }
        self.position = [x, self.position[1], z];
        (walked, collided)
    }

    fn metrics(&self, success: bool) -> EpisodeMetrics {
        let l = self.spec.geodesic_distance;
        let ratio = l / l.max(self.path_length).max(f32::MIN_POSITIVE);
        let soft = (1.0 - self.distance / l).max(0.0);
        EpisodeMetrics {
            success,
            spl: if success { ratio } else { 0.0 },
            soft_spl: soft * ratio,
            distance_to_goal: self.distance,
            geodesic_distance: l,
            path_length: self.path_length,
            steps: self.steps,
            collisions: self.collisions,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn open_room(w: usize, d: usize) -> NavGrid {
        // 5 cm cells, a navigable rectangle with a one-cell solid border.
        let mask = (0..d)
            .flat_map(|i| (0..w).map(move |j| i > 0 && j > 0 && i < d - 1 && j < w - 1))
            .collect();
        NavGrid::from_mask([0.0, 0.0], 0.05, w, d, mask)
    }

    fn spec_at(start: [f32; 3], yaw: f32, goal: [f32; 3], grid: &NavGrid) -> EpisodeSpec {
        let f = grid.geodesic_field(goal[0], goal[2]);
        EpisodeSpec {
            reference: EpisodeRef {
                split: "test".into(),
                house: 0,
                index: 0,
            },
            start,
            start_yaw: yaw,
            goal,
            geodesic_distance: f.at_point(grid, start[0], start[2]),
            euclidean_distance: 0.0,
        }
    }

    #[test]
    fn straight_walk_to_the_goal_has_spl_one() {
        let g = open_room(80, 80); // 4 m × 4 m
                                   // Goal 2 m straight ahead (−z) of the start.
        let spec = spec_at([2.025, 0.0, 3.025], 0.0, [2.025, 0.0, 1.025], &g);
        assert!((spec.geodesic_distance - 2.0).abs() < 1e-4);
        let mut ep = Episode::new(&g, spec);
        let p = TaskParams::default();
        assert!(ep.polar_goal().angle.abs() < 1e-6);
        assert!((ep.polar_goal().distance - 2.0).abs() < 1e-5);
        let mut total_progress = 0.0;
        for _ in 0..8 {
            let out = ep.step(&g, Action::MoveForward, &p);
            assert!(!out.collided && !out.done);
            assert!((out.reward.progress - 0.25).abs() < 1e-4);
            total_progress += out.reward.progress;
        }
        assert!((total_progress - 2.0).abs() < 1e-3);
        let out = ep.step(&g, Action::Stop, &p);
        let m = out.metrics.unwrap();
        assert!(out.done && m.success);
        assert_eq!(out.reward.success, 2.5);
        assert!((m.spl - 1.0).abs() < 1e-4, "{m:?}");
        assert!((m.soft_spl - 1.0).abs() < 2e-3, "{m:?}");
        assert_eq!(m.steps, 9);
    }

    #[test]
    fn hand_made_trajectories_score_as_habitat_does() {
        let g = open_room(80, 80);
        let p = TaskParams::default();
        // Detour: turn 90° left, walk 1 m, turn back... path 4 m for l = 2 m.
        let spec = spec_at([2.025, 0.0, 3.025], 0.0, [2.025, 0.0, 1.025], &g);
        let mut ep = Episode::new(&g, spec);
        let turn = |ep: &mut Episode, a, n| {
            for _ in 0..n {
                ep.step(&g, a, &p);
            }
        };
        turn(&mut ep, Action::TurnLeft, 9);
        turn(&mut ep, Action::MoveForward, 4);
        turn(&mut ep, Action::TurnRight, 9);
        turn(&mut ep, Action::MoveForward, 8);
        turn(&mut ep, Action::TurnRight, 9);
        turn(&mut ep, Action::MoveForward, 4);
        let m = ep.step(&g, Action::Stop, &p).metrics.unwrap();
        assert!(m.success);
        assert!((m.path_length - 4.0).abs() < 1e-3, "{m:?}");
        assert!((m.spl - 0.5).abs() < 1e-3, "{m:?}");
        // STOP too early: no success, SPL 0, soft SPL from the progress made.
        let spec = spec_at([2.025, 0.0, 3.025], 0.0, [2.025, 0.0, 1.025], &g);
        let mut ep = Episode::new(&g, spec);
        turn(&mut ep, Action::MoveForward, 4);
        let out = ep.step(&g, Action::Stop, &p);
        let m = out.metrics.unwrap();
        assert!(!m.success && m.spl == 0.0 && out.reward.success == 0.0);
        assert!((m.soft_spl - 0.5).abs() < 1e-3, "{m:?}");
        // Timeout after max_steps actions.
        let spec = spec_at([2.025, 0.0, 3.025], 0.0, [2.025, 0.0, 1.025], &g);
        let mut ep = Episode::new(&g, spec);
        let short = TaskParams {
            max_steps: 5,
            ..p.clone()
        };
        for k in 0..5 {
            let out = ep.step(&g, Action::TurnLeft, &short);
            assert_eq!(out.done, k == 4);
        }
        assert!(!ep.metrics(false).success);
    }

    #[test]
    fn turning_and_the_goal_bearing() {
        let g = open_room(80, 80);
        let p = TaskParams::default();
        // Goal 1 m to the agent's left (−x when facing −z).
        let spec = spec_at([2.025, 0.0, 2.025], 0.0, [1.025, 0.0, 2.025], &g);
        let mut ep = Episode::new(&g, spec);
        let a = ep.polar_goal().angle;
        assert!((a - PI / 2.0).abs() < 1e-5, "{a}");
        for _ in 0..9 {
            ep.step(&g, Action::TurnLeft, &p);
        }
        assert!(ep.polar_goal().angle.abs() < 1e-4);
        for _ in 0..36 {
            ep.step(&g, Action::TurnRight, &p);
        }
        assert!(ep.yaw > -PI && ep.yaw <= PI);
        // +90° then a full turn back: still +90°.
        assert!((wrap_angle(ep.yaw - PI / 2.0)).abs() < 1e-4, "{}", ep.yaw);
    }

    #[test]
    fn walls_stop_or_slide_the_agent() {
        let g = open_room(40, 40); // 2 m: navigable x, z ∈ [0.05, 1.95)
        let p = TaskParams::default();
        // Facing −z at 30° off the wall normal, next to the z = 0.05 edge.
        let spec = spec_at([1.0, 0.0, 0.2], 0.0, [1.5, 0.0, 1.5], &g);
        let mut ep = Episode::new(&g, spec.clone());
        ep.yaw = 30f32.to_radians();
        let out = ep.step(&g, Action::MoveForward, &p);
        assert!(out.collided);
        assert!(ep.position[2] >= 0.05);
        assert!(
            ep.position[0] < 1.0 - 0.1,
            "slid along the wall: {:?}",
            ep.position
        );
        let mut stuck = Episode::new(&g, spec);
        stuck.yaw = 30f32.to_radians();
        let no_slide = TaskParams {
            sliding: false,
            ..p
        };
        stuck.step(&g, Action::MoveForward, &no_slide);
        assert!(stuck.position[0] > 0.9, "{:?}", stuck.position);
        assert!(stuck.path_length < 0.25);
    }

    #[test]
    fn sampled_episodes_follow_the_rules_and_reproduce() {
        // An L-shaped room so that ratios ≥ 1.1 exist.
        let (w, d) = (120usize, 120usize);
        let mask = (0..d)
            .flat_map(|i| {
                (0..w).map(move |j| i > 0 && j > 0 && i < d - 1 && j < w - 1 && (i < 50 || j < 50))
            })
            .collect();
        let g = NavGrid::from_mask([0.0, 0.0], 0.05, w, d, mask);
        let p = TaskParams::default();
        let r = EpisodeRef {
            split: "val".into(),
            house: 0,
            index: 0,
        };
        for seed in 0..30 {
            let e = sample_episode(&g, seed, r.clone(), &p).unwrap();
            assert_eq!(e, sample_episode(&g, seed, r.clone(), &p).unwrap());
            assert!(e.geodesic_distance >= 1.0 && e.geodesic_distance <= 30.0);
            assert!(e.geodesic_distance >= 1.1 * e.euclidean_distance - 1e-4);
            assert!(g.is_navigable_point(e.start[0], e.start[2]));
            assert!(g.is_navigable_point(e.goal[0], e.goal[2]));
            let f = g.geodesic_field(e.goal[0], e.goal[2]);
            assert!((f.at_point(&g, e.start[0], e.start[2]) - e.geodesic_distance).abs() < 1e-3);
        }
        // A scene too small for any episode says so.
        let tiny = open_room(10, 10);
        let err = sample_episode(&tiny, 0, r, &p).unwrap_err();
        assert_eq!(err.navigable, 64);
    }
}
