//! The oracle agent: follows the geodesic shortest path to the goal and
//! calls STOP on arrival. An upper bound for learned agents and a debugging
//! aid; it reads only the protocol (observations and the sim's scene
//! queryable), so it stands in for the policy service without touching the
//! simulator's code.

use mast_msgs::{Action, SceneInfo, TensorError};
use std::f32::consts::PI;

/// Path-following rules of the oracle.
#[derive(Debug, Clone, PartialEq)]
pub struct OracleParams {
    /// Forward step of the task, metres (PointNav: 0.25).
    pub forward_step: f32,
    /// Turn angle of the task, degrees (PointNav: 10).
    pub turn_deg: f32,
    /// STOP once the goal is this close, metres: below the task's 0.2 m
    /// success distance, leaving room for the grid's interpolation.
    pub stop_distance: f32,
    /// The task's success distance, metres: STOP here when no move gets closer.
    pub success_distance: f32,
    /// The task slides along obstacles (`sim.task.sliding`): a blocked
    /// move still gets somewhere, which the oracle uses when no free move
    /// gets closer.
    pub sliding: bool,
}

impl Default for OracleParams {
    fn default() -> Self {
        OracleParams {
            forward_step: 0.25,
            turn_deg: 10.0,
            stop_distance: 0.12,
            success_distance: 0.2,
            sliding: true,
        }
    }
}

/// Geodesic guidance for one episode, built from the sim's [`SceneInfo`].
#[derive(Debug, Clone)]
pub struct OracleGuide {
    /// The episode this guide is for (the header's `episode_id`).
    pub episode_id: u64,
    origin: [f32; 2],
    cell: f32,
    width: usize,
    depth: usize,
    navigable: Vec<u8>,
    distance: Vec<f32>,
    params: OracleParams,
}

impl OracleGuide {
    /// Reads the grid and the distance field of `info`.
    pub fn new(info: &SceneInfo, params: OracleParams) -> Result<OracleGuide, TensorError> {
        Ok(OracleGuide {
            episode_id: info.episode.episode_id,
            origin: info.nav.origin,
            cell: info.nav.cell_size,
            width: info.nav.width as usize,
            depth: info.nav.depth as usize,
            navigable: info.nav.navigable.as_u8()?.to_vec(),
            distance: info.geodesic_to_goal.to_f32()?,
            params,
        })
    }

    fn cell(&self, x: f32, z: f32) -> Option<usize> {
        let j = ((x - self.origin[0]) / self.cell).floor();
        let i = ((z - self.origin[1]) / self.cell).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.depth && (j as usize) < self.width)
            .then(|| i as usize * self.width + j as usize)
    }

    /// Geodesic distance to the goal from `(x, z)`: bilinear between the
    /// four surrounding cell centres when all are reachable (smooth, so that
    /// nearby headings rank correctly), else the containing cell's value plus
    /// the offset to its centre; `+inf` off the navigable grid.
    pub fn distance_at(&self, x: f32, z: f32) -> f32 {
        let Some(k) = self.cell(x, z).filter(|&k| self.navigable[k] == 1) else {
            return f32::INFINITY;
        };
        let fx = (x - self.origin[0]) / self.cell - 0.5;
        let fz = (z - self.origin[1]) / self.cell - 0.5;
        let (j0, i0) = (fx.floor(), fz.floor());
        let (tx, tz) = (fx - j0, fz - i0);
        let at = |i: f32, j: f32| -> Option<f32> {
            (i >= 0.0 && j >= 0.0 && (i as usize) < self.depth && (j as usize) < self.width)
                .then(|| i as usize * self.width + j as usize)
                .filter(|&c| self.navigable[c] == 1 && self.distance[c].is_finite())
                .map(|c| self.distance[c])
        };
        if let (Some(a), Some(b), Some(c), Some(d)) = (
            at(i0, j0),
            at(i0, j0 + 1.0),
            at(i0 + 1.0, j0),
            at(i0 + 1.0, j0 + 1.0),
        ) {
            return (a * (1.0 - tx) + b * tx) * (1.0 - tz) + (c * (1.0 - tx) + d * tx) * tz;
        }
        let cx = self.origin[0] + ((k % self.width) as f32 + 0.5) * self.cell;
        let cz = self.origin[1] + ((k / self.width) as f32 + 0.5) * self.cell;
        self.distance[k] + ((x - cx).powi(2) + (z - cz).powi(2)).sqrt()
    }

    fn segment_is_free(&self, x: f32, z: f32, dx: f32, dz: f32) -> bool {
        let n = ((dx * dx + dz * dz).sqrt() / (self.cell / 2.0)).ceil() as usize;
        (1..=n).all(|k| {
            let f = k as f32 / n as f32;
            self.cell(x + dx * f, z + dz * f)
                .is_some_and(|c| self.navigable[c] == 1)
        })
    }

    /// The forward step from `(x, z)` along heading `yaw + k·turn`: where
    /// it lands if its whole segment is free, else `None`; with `slide`,
    /// where the task's motion takes it (sub-steps of half a cell, a blocked
    /// one keeping its larger free axis-aligned part, as `sim.task.sliding`
    /// does), `None` only if it does not move at all.
    fn step(&self, x: f32, z: f32, yaw: f32, k: usize, slide: bool) -> Option<(f32, f32)> {
        let p = &self.params;
        let heading = yaw + (k as f32 * p.turn_deg).to_radians();
        let (dx, dz) = (
            -heading.sin() * p.forward_step,
            -heading.cos() * p.forward_step,
        );
        if !slide {
            return self
                .segment_is_free(x, z, dx, dz)
                .then_some((x + dx, z + dz));
        }
        let free = |x: f32, z: f32| self.cell(x, z).is_some_and(|c| self.navigable[c] == 1);
        let n = (p.forward_step / (self.cell / 2.0)).ceil().max(1.0) as usize;
        let (sx, sz) = (dx / n as f32, dz / n as f32);
        let (mut px, mut pz) = (x, z);
        for _ in 0..n {
            let (first, second) = if sx.abs() >= sz.abs() {
                ((sx, 0.0), (0.0, sz))
            } else {
                ((0.0, sz), (sx, 0.0))
            };
            match [(sx, sz), first, second]
                .into_iter()
                .find(|&(ax, az)| (ax != 0.0 || az != 0.0) && free(px + ax, pz + az))
            {
                Some((ax, az)) => {
                    px += ax;
                    pz += az;
                }
                None => break,
            }
        }
        (px != x || pz != z).then_some((px, pz))
    }

    /// The next action from base position `(x, z)` and heading `yaw`.
    ///
    /// Among the headings reachable by whole turns, pick the one whose
    /// forward step lands closest to the goal (ties: the smaller turn); move
    /// if it is the current heading, else turn towards it. Where no single
    /// step gets closer but the goal is not yet within the success distance
    /// (a goal beside a wall, the step overshooting it at every heading),
    /// look two steps ahead: the heading whose best second step lands
    /// closest, so the agent steps aside once instead of turning in place
    /// until the episode ends.
    pub fn act(&self, x: f32, z: f32, yaw: f32) -> Action {
        let p = &self.params;
        let here = self.distance_at(x, z);
        if here < p.stop_distance {
            return Action::Stop;
        }
        let turns = (360.0 / p.turn_deg).round() as usize;
        let turn_cost = |k: usize| k.min(turns - k);
        // (distance, heading) of the best step, ties to the smaller turn.
        let pick = |value: &dyn Fn(usize) -> f32| {
            let mut best = (f32::INFINITY, usize::MAX);
            for k in 0..turns {
                let d = value(k);
                if d < best.0 - 1e-5
                    || ((d - best.0).abs() <= 1e-5
                        && best.1 != usize::MAX
                        && turn_cost(k) < turn_cost(best.1))
                {
                    best = (d, k);
                }
            }
            best
        };
        let one = |k: usize, slide: bool| {
            self.step(x, z, yaw, k, slide)
                .map_or(f32::INFINITY, |(x1, z1)| self.distance_at(x1, z1))
        };
        let two = |k: usize, slide: bool| {
            self.step(x, z, yaw, k, slide)
                .map_or(f32::INFINITY, |(x1, z1)| {
                    (0..turns)
                        .filter_map(|k2| self.step(x1, z1, yaw, k2, slide))
                        .map(|(x2, z2)| self.distance_at(x2, z2))
                        .fold(f32::INFINITY, f32::min)
                })
        };
        let stuck = |b: (f32, usize)| b.1 == usize::MAX || b.0 >= here;
        let mut best = pick(&|k| one(k, false));
        // Free moves first; then, where none gets closer short of the
        // success distance, two moves ahead, then moves that slide.
        if stuck(best) && here >= p.success_distance {
            best = pick(&|k| two(k, false));
            if stuck(best) && p.sliding {
                best = pick(&|k| one(k, true));
            }
            if stuck(best) && p.sliding {
                best = pick(&|k| two(k, true));
            }
        }
        if stuck(best) {
            // No step gets closer: we are as close as a step allows.
            return if here < p.success_distance {
                Action::Stop
            } else {
                Action::TurnLeft
            };
        }
        match best.1 {
            0 => Action::MoveForward,
            k if k <= turns / 2 => Action::TurnLeft,
            _ => Action::TurnRight,
        }
    }
}

/// Wraps an angle to (−π, π].
pub fn wrap(a: f32) -> f32 {
    let mut a = a % (2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI;
    } else if a > PI {
        a -= 2.0 * PI;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_msgs::{EpisodeInfo, EpisodeRef, NavGridInfo, Pose, Tensor, PROTOCOL_VERSION};

    /// An open 4 m × 4 m room, goal at its centre, field = euclidean distance.
    fn room() -> SceneInfo {
        let (w, d, cell) = (80u32, 80u32, 0.05f32);
        let goal = [2.025f32, 2.025];
        let mut nav = vec![0u8; (w * d) as usize];
        let mut dist = vec![f32::INFINITY; (w * d) as usize];
        for i in 2..d - 2 {
            for j in 2..w - 2 {
                let k = (i * w + j) as usize;
                nav[k] = 1;
                let (x, z) = ((j as f32 + 0.5) * cell, (i as f32 + 0.5) * cell);
                dist[k] = ((x - goal[0]).powi(2) + (z - goal[1]).powi(2)).sqrt();
            }
        }
        SceneInfo {
            version: PROTOCOL_VERSION,
            env_id: 0,
            scene_name: "room".into(),
            episode: EpisodeInfo {
                episode: EpisodeRef {
                    split: "test".into(),
                    house: 0,
                    index: 0,
                },
                episode_id: 3,
                start: Pose {
                    position: [0.5, 0.0, 0.5],
                    yaw: 0.0,
                },
                goal: [goal[0], 0.0, goal[1]],
                geodesic_distance: 2.1,
                euclidean_distance: 2.1,
            },
            nav: NavGridInfo {
                origin: [0.0, 0.0],
                cell_size: cell,
                width: w,
                depth: d,
                navigable: Tensor::from_u8(vec![d, w], nav),
            },
            objects: vec![],
            geodesic_to_goal: Tensor::from_f32(vec![d, w], &dist),
        }
    }

    #[test]
    fn turns_towards_the_goal_then_walks_and_stops() {
        let g = OracleGuide::new(&room(), OracleParams::default()).unwrap();
        assert_eq!(g.episode_id, 3);
        // Goal straight ahead (−z): forward.
        assert_eq!(g.act(2.025, 3.0, 0.0), Action::MoveForward);
        // Goal to the left (−x when facing −z): turn left.
        assert_eq!(g.act(3.0, 2.025, 0.0), Action::TurnLeft);
        // Goal to the right: turn right.
        assert_eq!(g.act(1.0, 2.025, 0.0), Action::TurnRight);
        // At the goal: stop.
        assert_eq!(g.act(2.03, 2.03, 1.0), Action::Stop);
        // Simulate the walk: it arrives.
        let (mut x, mut z, mut yaw) = (0.6f32, 3.4f32, 0.3f32);
        for _ in 0..200 {
            match g.act(x, z, yaw) {
                Action::Stop => break,
                Action::MoveForward => {
                    x -= yaw.sin() * 0.25;
                    z -= yaw.cos() * 0.25;
                }
                Action::TurnLeft => yaw = wrap(yaw + 10f32.to_radians()),
                Action::TurnRight => yaw = wrap(yaw - 10f32.to_radians()),
            }
        }
        assert!(
            g.distance_at(x, z) < 0.2,
            "ended {} from the goal",
            g.distance_at(x, z)
        );
    }
    /// Walks the oracle from `(x, z, yaw)` with `turn_deg` turns; where it
    /// stops, or `None` if it never does within `limit` actions.
    fn walk(
        g: &OracleGuide,
        turn_deg: f32,
        (mut x, mut z, mut yaw): (f32, f32, f32),
        limit: usize,
    ) -> Option<f32> {
        for _ in 0..limit {
            match g.act(x, z, yaw) {
                Action::Stop => return Some(g.distance_at(x, z)),
                Action::MoveForward => {
                    x -= yaw.sin() * 0.25;
                    z -= yaw.cos() * 0.25;
                }
                Action::TurnLeft => yaw = wrap(yaw + turn_deg.to_radians()),
                Action::TurnRight => yaw = wrap(yaw - turn_deg.to_radians()),
            }
        }
        None
    }

    #[test]
    fn with_coarse_turns_it_still_arrives_from_every_start() {
        // 30° turns (configs/tiny.toml, configs/rooms.toml): from some
        // poses every single step overshoots the goal, and only stepping
        // aside first gets within the success distance.
        let params = OracleParams {
            turn_deg: 30.0,
            ..OracleParams::default()
        };
        let g = OracleGuide::new(&room(), params).unwrap();
        let mut starts = 0;
        for i in 0..17 {
            for j in 0..17 {
                for k in 0..6 {
                    let (x, z) = (0.25 + 0.22 * i as f32, 0.25 + 0.22 * j as f32);
                    let yaw = wrap(0.37 + k as f32);
                    let end = walk(&g, 30.0, (x, z, yaw), 200);
                    assert!(
                        end.is_some_and(|d| d < 0.2),
                        "from ({x}, {z}, {yaw}) it ended at {end:?}"
                    );
                    starts += 1;
                }
            }
        }
        assert_eq!(starts, 17 * 17 * 6);
    }
}
