//! What each service logs, and where (the entity tree is in the crate docs).
//! Every function here runs on the logging thread; a Rerun error is
//! reported once per entity kind and otherwise ignored: telemetry never
//! stops a service.

use mast_msgs::mpcat40::{self, CLASSES};
use mast_msgs::{
    occupancy, ActionMsg, CameraInfo, EpisodeEnd, Header, MapMsg, Observation, SceneInfo,
};
use rerun::datatypes::{ChannelDatatype, ImageFormat};
use rerun::RecordingStream;
use std::collections::{BTreeMap, HashSet};

/// Per-env state kept across jobs: the path walked this episode, the house
/// last drawn, whether the occupancy legend was sent.
#[derive(Default)]
pub struct State {
    paths: BTreeMap<u32, (u64, Vec<[f32; 3]>)>,
    houses: BTreeMap<u32, String>,
    /// Occupancy entities whose legend was sent.
    legends: HashSet<String>,
    warned: HashSet<&'static str>,
}

impl State {
    fn check(&mut self, what: &'static str, r: Result<(), rerun::RecordingStreamError>) {
        if let Err(e) = r {
            if self.warned.insert(what) {
                tracing::warn!("telemetry: cannot log {what}: {e} (further errors not shown)");
            }
        }
    }
}

/// The value of the `sim_step` timeline: monotone per env, and computed the
/// same way by every service.
pub fn sim_step(h: &Header) -> i64 {
    h.episode_id as i64 * 1000 + h.step as i64
}

/// Sets the timelines for a message about `h`.
pub fn set_time(rec: &RecordingStream, h: &Header) {
    rec.set_time_sequence("sim_step", sim_step(h));
    rec.set_time_sequence("step", h.step as i64);
    rec.set_time_sequence("episode", h.episode_id as i64);
}

/// The mpcat40 classes (names and display colours) for every segmentation
/// image and class id below the root, and the occupancy legend.
pub fn log_classes(rec: &RecordingStream) {
    let classes: Vec<(u16, &str, rerun::Rgba32)> = CLASSES
        .iter()
        .map(|c| {
            let [r, g, b] = c.color;
            (c.id as u16, c.name, rerun::Rgba32::from_rgb(r, g, b))
        })
        .collect();
    let _ = rec.log_static("/", &rerun::AnnotationContext::new(classes));
    let _ = rec.log_static("/", &rerun::ViewCoordinates::RIGHT_HAND_Y_UP());
}

fn env(e: u32) -> String {
    format!("env/{e}")
}

/// The sim's view of one step: camera images (when `images`), the agent,
/// its path this episode, and the episode's end.
pub fn log_observation(logger: &mut super::Logger, obs: &Observation, images: bool) {
    let (rec, state) = (&logger.rec, &mut logger.state);
    let h = &obs.header;
    set_time(rec, h);
    let base = env(h.env_id);
    if images {
        let (w, hh) = (obs.camera.width, obs.camera.height);
        if let Ok(rgb) = obs.rgb.as_u8() {
            let r = rec.log(
                format!("{base}/camera/rgb"),
                &rerun::Image::from_rgb24(rgb.to_vec(), [w, hh]),
            );
            state.check("camera/rgb", r);
        }
        let r = rec.log(
            format!("{base}/camera/depth"),
            &rerun::DepthImage::from_data_type_and_bytes(
                obs.depth.data.clone(),
                [w, hh],
                ChannelDatatype::F32,
            )
            .with_meter(1.0),
        );
        state.check("camera/depth", r);
        if let Ok(sem) = obs.semantic.as_u8() {
            let r = rec.log(
                format!("{base}/camera/semantic"),
                &rerun::SegmentationImage::new(
                    sem.to_vec(),
                    ImageFormat::segmentation([w, hh], ChannelDatatype::U8),
                ),
            );
            state.check("camera/semantic", r);
        }
    }
    let p = obs.pose.position;
    let (s, c) = obs.pose.yaw.sin_cos();
    let r = rec.log(
        format!("{base}/world/agent"),
        &rerun::Points3D::new([[p[0], p[1] + 0.1, p[2]]])
            .with_radii([0.1])
            .with_colors([AGENT_COLOR]),
    );
    state.check("world/agent", r);
    // Yaw 0 faces −Z, positive turns left (docs/protocol.md).
    let r = rec.log(
        format!("{base}/world/agent/heading"),
        &rerun::Arrows3D::from_vectors([[-s * 0.4, 0.0, -c * 0.4]])
            .with_origins([[p[0], p[1] + 0.1, p[2]]])
            .with_colors([AGENT_COLOR]),
    );
    state.check("world/agent/heading", r);
    let path = state.paths.entry(h.env_id).or_default();
    if path.0 != h.episode_id || h.step == 0 {
        *path = (h.episode_id, Vec::new());
    }
    path.1.push([p[0], p[1] + 0.05, p[2]]);
    let strip = path.1.clone();
    let plan_strip: Vec<[f32; 2]> = strip.iter().map(|&q| plan_point(q)).collect();
    let r = rec.log(
        format!("{base}/world/path"),
        &rerun::LineStrips3D::new([strip]).with_colors([AGENT_COLOR]),
    );
    state.check("world/path", r);
    // The same on the floor plan, above the house's outlines.
    let at = plan_point(p);
    let r = rec
        .log(
            format!("{base}/plan/path"),
            &rerun::LineStrips2D::new([plan_strip])
                .with_colors([AGENT_COLOR])
                .with_radii([0.04])
                .with_draw_order(PLAN_PATH_ORDER),
        )
        .and_then(|_| {
            rec.log(
                format!("{base}/plan/agent"),
                &rerun::Points2D::new([at])
                    .with_radii([0.15])
                    .with_colors([AGENT_COLOR])
                    .with_draw_order(PLAN_AGENT_ORDER),
            )
        })
        .and_then(|_| {
            let ahead = plan_point([-s * 0.5, 0.0, -c * 0.5]);
            rec.log(
                format!("{base}/plan/agent/heading"),
                &rerun::Arrows2D::from_vectors([ahead])
                    .with_origins([at])
                    .with_colors([AGENT_COLOR])
                    .with_draw_order(PLAN_AGENT_ORDER),
            )
        });
    state.check("plan/agent", r);
}

/// A finished episode's metrics, on the sim side.
pub fn log_episode_end(logger: &mut super::Logger, end: &EpisodeEnd) {
    let rec = &logger.rec;
    set_time(rec, &end.header);
    let base = env(end.header.env_id);
    let m = &end.metrics;
    let r = rec
        .log(
            format!("{base}/episode/success"),
            &rerun::Scalars::single(m.success as u8 as f64),
        )
        .and_then(|_| {
            rec.log(
                format!("{base}/episode/spl"),
                &rerun::Scalars::single(m.spl as f64),
            )
        });
    logger.state.check("episode", r);
}

/// The agent and its path, in both house views.
const AGENT_COLOR: rerun::Color = rerun::Color(rerun::Rgba32::from_rgb(30, 120, 255));
/// The goal, in both house views.
const GOAL_COLOR: rerun::Color = rerun::Color(rerun::Rgba32::from_rgb(255, 200, 0));
/// Floor-plan layers, bottom to top: the house's outlines, the path, the
/// goal and the agent.
const PLAN_HOUSE_ORDER: f32 = 10.0;
const PLAN_PATH_ORDER: f32 = 20.0;
const PLAN_GOAL_ORDER: f32 = 30.0;
const PLAN_AGENT_ORDER: f32 = 40.0;

/// Where a world point lands on the floor plan (`env/{e}/plan`): the house
/// seen from above, world x to the right and world z down the image, so
/// that up (+y) points at the viewer and the plan is not mirrored.
pub fn plan_point(p: [f32; 3]) -> [f32; 2] {
    [p[0], p[2]]
}

/// The objects the 3D view draws: all but the ceiling, so that the view,
/// which opens above the house, shows the agent, its path and the goal
/// inside it instead of the ceiling's top.
pub fn house_objects(objects: &[mast_msgs::ObjectInfo]) -> Vec<&mast_msgs::ObjectInfo> {
    objects
        .iter()
        .filter(|o| o.class != mpcat40::CEILING)
        .collect()
}

/// An env's house (objects coloured by class, without the ceiling) and
/// goal, at an episode's start.
pub fn log_scene(logger: &mut super::Logger, scene: &SceneInfo, header: &Header) {
    let rec = &logger.rec;
    set_time(rec, header);
    let base = env(scene.env_id);
    // The house is drawn again only when the env moves to another one.
    if logger.state.houses.get(&scene.env_id) != Some(&scene.scene_name) {
        logger
            .state
            .houses
            .insert(scene.env_id, scene.scene_name.clone());
        let shown = house_objects(&scene.objects);
        let mins: Vec<[f32; 3]> = shown.iter().map(|o| o.min).collect();
        let sizes: Vec<[f32; 3]> = shown
            .iter()
            .map(|o| {
                [
                    o.max[0] - o.min[0],
                    o.max[1] - o.min[1],
                    o.max[2] - o.min[2],
                ]
            })
            .collect();
        let ids: Vec<u16> = shown.iter().map(|o| o.class as u16).collect();
        let r = rec.log(
            format!("{base}/world/house"),
            &rerun::Boxes3D::from_mins_and_sizes(mins, sizes)
                .with_class_ids(ids)
                .with_fill_mode(rerun::components::FillMode::Solid),
        );
        logger.state.check("world/house", r);
        // The floor plan: each object's footprint as an outline; the
        // floors' outlines are the rooms.
        let (mins, sizes): (Vec<[f32; 2]>, Vec<[f32; 2]>) = shown
            .iter()
            .map(|o| {
                let (a, b) = (plan_point(o.min), plan_point(o.max));
                (a, [b[0] - a[0], b[1] - a[1]])
            })
            .unzip();
        let ids: Vec<u16> = shown.iter().map(|o| o.class as u16).collect();
        let r = rec.log(
            format!("{base}/plan/house"),
            &rerun::Boxes2D::from_mins_and_sizes(mins, sizes)
                .with_class_ids(ids)
                .with_radii([0.02])
                .with_draw_order(PLAN_HOUSE_ORDER),
        );
        logger.state.check("plan/house", r);
    }
    let g = scene.episode.goal;
    let r = rec
        .log(
            format!("{base}/world/goal"),
            &rerun::Points3D::new([[g[0], g[1] + 0.1, g[2]]])
                .with_radii([0.15])
                .with_colors([GOAL_COLOR]),
        )
        .and_then(|_| {
            rec.log(
                format!("{base}/plan/goal"),
                &rerun::Points2D::new([plan_point(g)])
                    .with_radii([0.2])
                    .with_colors([GOAL_COLOR])
                    .with_draw_order(PLAN_GOAL_ORDER),
            )
        });
    logger.state.check("world/goal", r);
}

/// The class a map cell is drawn with: the highest-numbered object class
/// present, else wall, else floor, else 0 (nothing seen). Objects first,
/// because the floor is under almost everything.
pub fn display_class(bits: u64) -> u8 {
    let structure = (1u64 << mpcat40::VOID)
        | (1u64 << mpcat40::WALL)
        | (1u64 << mpcat40::FLOOR)
        | (1u64 << mpcat40::CEILING)
        | (1u64 << mpcat40::UNLABELED);
    let objects = bits & !structure;
    if objects != 0 {
        (63 - objects.leading_zeros()) as u8
    } else if bits & (1 << mpcat40::WALL) != 0 {
        mpcat40::WALL
    } else if bits & (1 << mpcat40::FLOOR) != 0 {
        mpcat40::FLOOR
    } else if bits != 0 {
        (63 - bits.leading_zeros()) as u8
    } else {
        mpcat40::VOID
    }
}

/// The mapper's egocentric maps: semantic (one class per cell,
/// [`display_class`]) and occupancy (with its own legend).
pub fn log_map(logger: &mut super::Logger, map: &MapMsg) {
    log_map_under(logger, &env(map.header.env_id), map);
}

/// [`log_map`] under `{base}/map/…` instead of `env/{e}/map/…` (a replay
/// check logs a recorded and a replayed map side by side).
pub fn log_map_under(logger: &mut super::Logger, base: &str, map: &MapMsg) {
    let rec = &logger.rec;
    set_time(rec, &map.header);
    let side = map.semantic.shape.first().copied().unwrap_or(0);
    if let Ok(bits) = map.semantic.to_u64() {
        let cells: Vec<u8> = bits.iter().map(|&b| display_class(b)).collect();
        let r = rec.log(
            format!("{base}/map/semantic"),
            &rerun::SegmentationImage::new(
                cells,
                ImageFormat::segmentation([side, side], ChannelDatatype::U8),
            ),
        );
        logger.state.check("map/semantic", r);
    }
    if let Ok(occ) = map.occupancy.as_u8() {
        let legend = rerun::AnnotationContext::new([
            (
                occupancy::UNEXPLORED as u16,
                "unexplored",
                rerun::Rgba32::from_rgb(40, 40, 40),
            ),
            (
                occupancy::FREE as u16,
                "free",
                rerun::Rgba32::from_rgb(230, 230, 230),
            ),
            (
                occupancy::OBSTACLE as u16,
                "obstacle",
                rerun::Rgba32::from_rgb(200, 40, 40),
            ),
        ]);
        let path = format!("{base}/map/occupancy");
        let mut r = Ok(());
        if logger.state.legends.insert(path.clone()) {
            r = rec.log_static(path.clone(), &legend);
        }
        let r = r.and_then(|_| {
            rec.log(
                path,
                &rerun::SegmentationImage::new(
                    occ.to_vec(),
                    ImageFormat::segmentation([side, side], ChannelDatatype::U8),
                ),
            )
        });
        logger.state.check("map/occupancy", r);
    }
}

/// What the policy decided: the action, its distribution and the value.
pub fn log_action(logger: &mut super::Logger, action: &ActionMsg, probabilities: Option<[f32; 4]>) {
    log_action_under(logger, &env(action.header.env_id), action, probabilities);
}

/// [`log_action`] under `{base}/policy/…` instead of `env/{e}/policy/…`.
pub fn log_action_under(
    logger: &mut super::Logger,
    base: &str,
    action: &ActionMsg,
    probabilities: Option<[f32; 4]>,
) {
    let rec = &logger.rec;
    set_time(rec, &action.header);
    let name = mast_msgs::Action::from_index(action.action)
        .map(|a| a.name())
        .unwrap_or("?");
    let mut r = rec.log(
        format!("{base}/policy/action"),
        &rerun::TextLog::new(format!(
            "episode {} step {}: {name}",
            action.header.episode_id, action.header.step
        )),
    );
    if let Some(p) = probabilities {
        r = r.and_then(|_| {
            rec.log(
                format!("{base}/policy/probabilities"),
                &rerun::BarChart::new(p.to_vec()),
            )
        });
    }
    if let Some(b) = &action.behaviour {
        r = r.and_then(|_| {
            rec.log(
                format!("{base}/policy/value"),
                &rerun::Scalars::single(b.value as f64),
            )
        });
    }
    logger.state.check("policy", r);
}

/// A line of text at `path`, on the timelines of `h`.
pub fn log_text(logger: &mut super::Logger, path: &str, h: &Header, text: &str) {
    set_time(&logger.rec, h);
    let r = logger.rec.log(path, &rerun::TextLog::new(text));
    logger.state.check("text", r);
}

/// Attention a map Transformer paid to each cell: the mean over heads and
/// query tokens of the attention weights `[heads, T, T]`, scaled so the
/// most attended cell is 1.
pub fn attention_per_cell(weights: &[f32], heads: usize, tokens: usize) -> Vec<f32> {
    let mut per = vec![0.0f32; tokens];
    if tokens == 0 || heads == 0 || weights.len() != heads * tokens * tokens {
        return per;
    }
    for row in weights.chunks_exact(tokens) {
        for (p, w) in per.iter_mut().zip(row) {
            *p += w;
        }
    }
    let max = per.iter().cloned().fold(0.0f32, f32::max);
    if max > 0.0 && max.is_finite() {
        for p in &mut per {
            *p /= max;
        }
    }
    per
}

/// Projects per-cell weights of a `side × side` egocentric map (row 0 ahead,
/// columns to the right, the agent between rows and columns `side/2 − 1`
/// and `side/2`) onto the camera image: each pixel below the horizon shows
/// the weight of the map cell its ray meets the floor in. Returns one weight
/// per pixel, row-major.
pub fn project_to_camera(
    per_cell: &[f32],
    side: u32,
    cell_size: f32,
    cam: &CameraInfo,
) -> Vec<f32> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut out = vec![0.0f32; w * h];
    let r = (side / 2) as i64;
    if per_cell.len() != (side * side) as usize || cell_size <= 0.0 {
        return out;
    }
    for v in 0..h {
        let dy = v as f32 + 0.5 - cam.cy;
        if dy <= 0.0 {
            continue; // at or above the horizon: the ray never meets the floor
        }
        // Forward distance of the floor point seen by this row.
        let z = cam.fy * cam.mount_height / dy;
        let k = (z / cell_size).floor() as i64;
        let row = r - 1 - k;
        if row < 0 || row >= side as i64 {
            continue;
        }
        for u in 0..w {
            let x = (u as f32 + 0.5 - cam.cx) * z / cam.fx;
            let col = r + (x / cell_size).floor() as i64;
            if col < 0 || col >= side as i64 {
                continue;
            }
            out[v * w + u] = per_cell[(row * side as i64 + col) as usize];
        }
    }
    out
}

/// A weight image as a red RGBA heat overlay (alpha = weight).
fn heat(weights: &[f32]) -> Vec<u8> {
    let mut px = Vec::with_capacity(weights.len() * 4);
    for &w in weights {
        let a = (w.clamp(0.0, 1.0) * 200.0) as u8;
        px.extend_from_slice(&[255, 60, 0, a]);
    }
    px
}

/// The map Transformer's attention over the map and, projected onto the
/// floor, over the camera image (the paper's Figure 1).
pub fn log_attention(
    logger: &mut super::Logger,
    header: &Header,
    per_cell: &[f32],
    side: u32,
    cell_size: f32,
    camera: Option<&CameraInfo>,
) {
    let rec = &logger.rec;
    set_time(rec, header);
    let base = env(header.env_id);
    let mut r = rec.log(
        format!("{base}/map/attention"),
        &rerun::Image::from_rgba32(heat(per_cell), [side, side]),
    );
    if let Some(cam) = camera {
        let img = project_to_camera(per_cell, side, cell_size, cam);
        r = r.and_then(|_| {
            rec.log(
                format!("{base}/camera/attention"),
                &rerun::Image::from_rgba32(heat(&img), [cam.width, cam.height]),
            )
        });
    }
    logger.state.check("attention", r);
}

/// Trainer scalars at update `update` (also on the `env_steps` timeline).
pub fn log_trainer(
    logger: &mut super::Logger,
    update: u64,
    env_steps: u64,
    scalars: &[(&str, f64)],
) {
    let rec = &logger.rec;
    rec.set_time_sequence("update", update as i64);
    rec.set_time_sequence("env_steps", env_steps as i64);
    let mut r = Ok(());
    for (name, v) in scalars {
        if v.is_finite() {
            r = r.and_then(|_| rec.log(format!("trainer/{name}"), &rerun::Scalars::single(*v)));
        }
    }
    logger.state.check("trainer", r);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_house_view_leaves_out_the_ceiling_and_nothing_else() {
        let object = |class, y0: f32, y1: f32| mast_msgs::ObjectInfo {
            class,
            min: [0.0, y0, 0.0],
            max: [5.0, y1, 4.0],
        };
        let objects = vec![
            object(mpcat40::FLOOR, -0.1, 0.0),
            object(mpcat40::WALL, 0.0, 2.6),
            object(mpcat40::CEILING, 2.6, 2.7),
            object(mpcat40::CHAIR, 0.0, 0.9),
        ];
        let shown: Vec<u8> = house_objects(&objects).iter().map(|o| o.class).collect();
        assert_eq!(shown, vec![mpcat40::FLOOR, mpcat40::WALL, mpcat40::CHAIR]);
    }

    #[test]
    fn the_floor_plan_is_the_house_seen_from_above() {
        // Seen from above (+y at the viewer) with x to the right, +z points
        // down the image: a point ahead of the agent at yaw 0 (−z) is
        // higher up the plan, one to its right (+x) further right.
        assert_eq!(plan_point([1.0, 5.0, -2.0]), [1.0, -2.0]);
        let ahead = plan_point([0.0, 0.0, -1.0]);
        let right = plan_point([1.0, 0.0, 0.0]);
        assert!(ahead[1] < 0.0 && ahead[0] == 0.0);
        // Clockwise from "ahead" to "right" on screen (y down): a right
        // turn, as it is in the world seen from above.
        let cross = ahead[0] * right[1] - ahead[1] * right[0];
        assert!(cross > 0.0, "{cross}");
    }

    #[test]
    fn cells_show_objects_over_structure() {
        let bit = |c: u8| 1u64 << c;
        assert_eq!(display_class(0), mpcat40::VOID);
        assert_eq!(display_class(bit(mpcat40::FLOOR)), mpcat40::FLOOR);
        assert_eq!(
            display_class(bit(mpcat40::FLOOR) | bit(mpcat40::WALL)),
            mpcat40::WALL
        );
        assert_eq!(
            display_class(bit(mpcat40::FLOOR) | bit(mpcat40::CHAIR) | bit(mpcat40::SOFA)),
            mpcat40::SOFA
        );
        assert_eq!(display_class(bit(mpcat40::CEILING)), mpcat40::CEILING);
    }

    #[test]
    fn attention_is_averaged_over_heads_and_queries_and_scaled() {
        // 2 heads, 2 tokens: token 1 gets 3× the attention of token 0.
        let w = [0.25, 0.75, 0.25, 0.75, 0.25, 0.75, 0.25, 0.75];
        let per = attention_per_cell(&w, 2, 2);
        assert!(
            (per[0] - 1.0 / 3.0).abs() < 1e-6 && (per[1] - 1.0).abs() < 1e-6,
            "{per:?}"
        );
        assert_eq!(
            attention_per_cell(&w, 2, 3),
            vec![0.0; 3],
            "wrong sizes give zeros"
        );
    }

    #[test]
    fn projection_puts_near_cells_at_the_bottom_and_right_cells_right() {
        // 90° HFOV, 64 px: fx = 32. Camera 1.25 m up; 8×8 map of 0.5 m.
        let cam = CameraInfo {
            width: 64,
            height: 64,
            fx: 32.0,
            fy: 32.0,
            cx: 32.0,
            cy: 32.0,
            mount_height: 1.25,
            max_depth: 10.0,
        };
        // Only cell (row 1, col 4): 1.0–1.5 m ahead, 0–0.5 m to the right.
        // Its floor is seen by rows with 40/z in (26.7, 40], i.e. v ≥ 59,
        // and by columns u ≥ 32 (right of centre).
        let mut cells = vec![0.0; 64];
        cells[8 + 4] = 1.0;
        let img = project_to_camera(&cells, 8, 0.5, &cam);
        let lit: Vec<(usize, usize)> = (0..64 * 64)
            .filter(|i| img[*i] > 0.0)
            .map(|i| (i / 64, i % 64))
            .collect();
        assert!(!lit.is_empty());
        assert!(lit.iter().all(|&(v, u)| v >= 59 && u >= 32), "{lit:?}");
        // The cells right beside the agent (row 3) are below the view.
        let mut near = vec![0.0; 64];
        near[3 * 8 + 4] = 1.0;
        assert!(project_to_camera(&near, 8, 0.5, &cam)
            .iter()
            .all(|&w| w == 0.0));
    }
}
