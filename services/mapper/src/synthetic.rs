//! Observations rendered in closed form in an analytic room (no sim, no
//! ray casting), for the mapper's benchmark (`mast-mapper bench`) and for
//! tests that need a camera view without a house.

use crate::map::{EnvMapper, MapperConfig};
use mast_msgs::mpcat40::{self as c, ClassId};
use mast_msgs::{
    CameraInfo, EpisodeRef, Header, Observation, PolarGoal, Pose, RewardTerms, Tensor,
};
use serde::Serialize;

/// The analytic room of [`synthetic_observation`]: interior
/// `x ∈ [0, 8]`, `z ∈ [0, 6]`, floor at 0, ceiling at 2.6 m.
pub const SYNTHETIC_ROOM: [f32; 3] = [8.0, 2.6, 6.0];

/// Boxes standing in the synthetic room: `(class, min, max)`.
pub const SYNTHETIC_BOXES: [(ClassId, [f32; 3], [f32; 3]); 4] = [
    (c::TABLE, [2.0, 0.0, 1.5], [3.2, 0.75, 2.3]),
    (c::SOFA, [5.0, 0.0, 4.6], [7.0, 0.8, 5.5]),
    (c::CABINET, [0.0, 0.0, 0.0], [0.6, 2.0, 1.2]),
    (c::CHAIR, [3.6, 0.0, 3.0], [4.1, 0.9, 3.5]),
];

/// A square pinhole camera of `size` pixels, 90° HFOV, 1.25 m high,
/// 10 m range (the sim's default camera).
pub fn synthetic_camera(size: u32) -> CameraInfo {
    let f = size as f32 / 2.0; // tan(45°) = 1
    CameraInfo {
        width: size,
        height: size,
        fx: f,
        fy: f,
        cx: size as f32 / 2.0,
        cy: size as f32 / 2.0,
        mount_height: 1.25,
        max_depth: 10.0,
    }
}

/// An observation rendered in closed form in the synthetic room (no
/// simulator): for each pixel the ray is intersected with the room's six
/// planes (wall, floor and ceiling classes) and the slabs of
/// [`SYNTHETIC_BOXES`]; the nearest hit gives z-depth (clipped to
/// `max_depth`) and class. RGB is black. For benchmarks and tests that do
/// not need the sim.
pub fn synthetic_observation(camera: &CameraInfo, pose: &Pose, header: Header) -> Observation {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let (s, co) = pose.yaw.sin_cos();
    let fwd = [-s, 0.0, -co];
    let right = [co, 0.0, -s];
    let o = [
        pose.position[0],
        pose.position[1] + camera.mount_height,
        pose.position[2],
    ];
    let [rw, rh, rd] = SYNTHETIC_ROOM;
    let mut depth = vec![camera.max_depth; w * h];
    let mut sem = vec![c::VOID; w * h];
    for v in 0..h {
        let y = (v as f32 + 0.5 - camera.cy) / camera.fy;
        for u in 0..w {
            let x = (u as f32 + 0.5 - camera.cx) / camera.fx;
            // z component 1 in the camera frame: the ray parameter is z-depth.
            let dir = [right[0] * x + fwd[0], -y, right[2] * x + fwd[2]];
            let mut best = f32::INFINITY;
            let mut class = c::VOID;
            let mut plane = |t: f32, k: ClassId| {
                if t > 0.0 && t < best {
                    best = t;
                    class = k;
                }
            };
            if dir[0] > 0.0 {
                plane((rw - o[0]) / dir[0], c::WALL);
            } else if dir[0] < 0.0 {
                plane(-o[0] / dir[0], c::WALL);
            }
            if dir[2] > 0.0 {
                plane((rd - o[2]) / dir[2], c::WALL);
            } else if dir[2] < 0.0 {
                plane(-o[2] / dir[2], c::WALL);
            }
            if dir[1] > 0.0 {
                plane((rh - o[1]) / dir[1], c::CEILING);
            } else if dir[1] < 0.0 {
                plane(-o[1] / dir[1], c::FLOOR);
            }
            for (k, lo, hi) in SYNTHETIC_BOXES {
                let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
                let mut hit = true;
                for a in 0..3 {
                    if dir[a] == 0.0 {
                        if o[a] < lo[a] || o[a] > hi[a] {
                            hit = false;
                            break;
                        }
                        continue;
                    }
                    let (mut ta, mut tb) = ((lo[a] - o[a]) / dir[a], (hi[a] - o[a]) / dir[a]);
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                    }
                    t0 = t0.max(ta);
                    t1 = t1.min(tb);
                    if t0 > t1 {
                        hit = false;
                        break;
                    }
                }
                if hit && t0 > 0.0 && t0 < best {
                    best = t0;
                    class = k;
                }
            }
            if best.is_finite() {
                depth[v * w + u] = best.min(camera.max_depth);
                sem[v * w + u] = class;
            }
        }
    }
    let (hh, ww) = (camera.height, camera.width);
    Observation {
        header,
        episode: EpisodeRef {
            split: "file".into(),
            house: 0,
            index: 0,
        },
        rgb: Tensor::from_u8(vec![hh, ww, 3], vec![0; w * h * 3]),
        depth: Tensor::from_f32(vec![hh, ww, 1], &depth),
        semantic: Tensor::from_u8(vec![hh, ww, 1], sem),
        camera: *camera,
        pose: *pose,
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

/// One row of [`bench`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BenchRow {
    /// Image side, pixels (`size × size`).
    pub size: u32,
    /// Frames timed.
    pub frames: usize,
    /// Mean wall time of `EnvMapper::update` (integration + egocentric crop
    /// + the MapMsg tensors), milliseconds.
    pub ms_per_frame: f64,
    /// `1000 / ms_per_frame`.
    pub frames_per_s: f64,
}

/// Times [`EnvMapper::update`] (which integrates the frame and crops the
/// egocentric maps) with the default config on one thread, for square
/// images of each size in `sizes`. The observations are synthetic
/// ([`synthetic_observation`]): 72 poses on a loop through the synthetic
/// room, turning as they go, rendered before timing; frames beyond 72 reuse
/// them with increasing steps. Prints nothing.
pub fn bench(sizes: &[u32], frames: usize) -> Vec<BenchRow> {
    const POSES: usize = 72;
    let mut rows = Vec::new();
    for &size in sizes {
        let camera = synthetic_camera(size.max(1));
        let mut obs: Vec<Observation> = (0..POSES)
            .map(|k| {
                let a = k as f32 / POSES as f32 * std::f32::consts::TAU;
                let pose = Pose {
                    position: [4.0 + 1.8 * a.cos(), 0.0, 3.2 + 1.3 * a.sin()],
                    yaw: (a * 3.0).sin() * 3.0,
                };
                synthetic_observation(&camera, &pose, Header::new("bench", 0, 0, 0))
            })
            .collect();
        let mut mapper = EnvMapper::new(MapperConfig::default());
        let mut total = std::time::Duration::ZERO;
        let mut sink = 0u32;
        for f in 0..frames {
            let o = &mut obs[f % POSES];
            o.header.step = f as u32;
            let t = std::time::Instant::now();
            let msg = mapper.update(o);
            total += t.elapsed();
            if let Ok(Some(m)) = msg {
                sink = sink.wrapping_add(m.coverage.revealed);
            }
        }
        std::hint::black_box(sink);
        let ms = total.as_secs_f64() * 1e3 / frames.max(1) as f64;
        rows.push(BenchRow {
            size,
            frames,
            ms_per_frame: ms,
            frames_per_s: if ms > 0.0 { 1e3 / ms } else { f64::INFINITY },
        });
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_reports_every_size() {
        let rows = bench(&[16, 32], 4);
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].size, 32);
        assert!(rows.iter().all(|r| r.frames == 4 && r.ms_per_frame > 0.0));
    }
}
