//! The `mast-sim` tools: export a house as glTF, render one view to PNGs,
//! list episodes (as JSON lines or a Habitat dataset), check a Habitat
//! dataset against the sim's geodesics, and benchmark the renderer.

use crate::camera::{self, CameraSpec};
use crate::simulator::{House, HouseSource, SimConfig, SimError};
use crate::world::World;
use mast_msgs::Pose;
use mast_scene::split::Split;
use mast_scene::{BaseColour, Filter, ObjectShape, Scene, Texture, TextureMap, Wrap};
use parry3d::math::{Point, Vector};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;
use serde::Serialize;
use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// A tool that failed; the message names the file or argument.
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: PNG encoding failed: {msg}")]
    Png { path: String, msg: String },
    #[error("{0}")]
    Arg(String),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ToolError + '_ {
    move |source| ToolError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The houses and episodes of `cfg` with its split set to `split`.
fn source_of(cfg: &SimConfig, split: Split) -> Result<HouseSource, ToolError> {
    let cfg = SimConfig {
        split,
        ..cfg.clone()
    };
    Ok(HouseSource::new(&cfg)?)
}

/// Builds house `house` of `split` (or of the configured scene file, scenes
/// folder or dataset).
pub fn load_house(cfg: &SimConfig, split: Split, house: u32) -> Result<Arc<House>, ToolError> {
    Ok(source_of(cfg, split)?.house(house)?)
}

/// `export-scene`: the house as binary glTF.
pub fn export_scene(
    cfg: &SimConfig,
    split: Split,
    house: u32,
    out: &Path,
) -> Result<(), ToolError> {
    let house = load_house(cfg, split, house)?;
    mast_scene::io::export_glb(&house.scene, out).map_err(SimError::from)?;
    eprintln!(
        "wrote {} ({} objects, {})",
        out.display(),
        house.scene.objects.len(),
        house.scene.name
    );
    Ok(())
}

/// Parses `X,Y,Z,YAW` (metres, radians).
pub fn parse_pose(s: &str) -> Result<Pose, ToolError> {
    let v: Result<Vec<f32>, _> = s.split(',').map(|p| p.trim().parse::<f32>()).collect();
    match v {
        Ok(v) if v.len() == 4 && v.iter().all(|x| x.is_finite()) => Ok(Pose {
            position: [v[0], v[1], v[2]],
            yaw: v[3],
        }),
        _ => Err(ToolError::Arg(format!(
            "--pose {s:?}: expected X,Y,Z,YAW (four finite numbers, metres and radians)"
        ))),
    }
}

#[derive(Serialize)]
struct CameraJson {
    width: u32,
    height: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    camera_to_world: [[f32; 4]; 4],
    pose: [f32; 4],
    scene: String,
}

/// `render`: one view as `rgb.png`, `depth.png` (16-bit millimetres of
/// z-depth), `semantic.png` (8-bit class ids) and `camera.json`.
pub fn render_view(
    cfg: &SimConfig,
    split: Split,
    house: u32,
    pose: Pose,
    size: u32,
    out: &Path,
) -> Result<(), ToolError> {
    let house = load_house(cfg, split, house)?;
    let spec = CameraSpec {
        width: size,
        height: size,
        ..cfg.camera.clone()
    };
    spec.validate().map_err(ToolError::Arg)?;
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let frame = camera::render(&house.world, &spec, &pose);
    let mm: Vec<u8> = frame
        .depth
        .iter()
        .flat_map(|d| ((d * 1000.0).round().clamp(0.0, 65535.0) as u16).to_be_bytes())
        .collect();
    write_png(
        &out.join("rgb.png"),
        size,
        size,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &frame.rgb,
    )?;
    write_png(
        &out.join("depth.png"),
        size,
        size,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &mm,
    )?;
    write_png(
        &out.join("semantic.png"),
        size,
        size,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &frame.semantic,
    )?;
    let info = spec.info();
    let json = CameraJson {
        width: info.width,
        height: info.height,
        fx: info.fx,
        fy: info.fy,
        cx: info.cx,
        cy: info.cy,
        camera_to_world: camera::camera_to_world(&pose, spec.mount_height),
        pose: [
            pose.position[0],
            pose.position[1],
            pose.position[2],
            pose.yaw,
        ],
        scene: house.scene.name.clone(),
    };
    let path = out.join("camera.json");
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&json).expect("plain data serialises"),
    )
    .map_err(io_err(&path))?;
    eprintln!(
        "wrote {}/{{rgb,depth,semantic}}.png and camera.json",
        out.display()
    );
    Ok(())
}

fn write_png(
    path: &Path,
    w: u32,
    h: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), ToolError> {
    let file = std::fs::File::create(path).map_err(io_err(path))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(color);
    enc.set_depth(depth);
    let png_err = |e: png::EncodingError| ToolError::Png {
        path: path.display().to_string(),
        msg: e.to_string(),
    };
    let mut writer = enc.write_header().map_err(png_err)?;
    writer.write_image_data(data).map_err(png_err)?;
    writer.finish().map_err(png_err)
}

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

/// One row of the benchmark table.
#[derive(Debug, Clone, Serialize)]
pub struct BenchRow {
    pub what: String,
    pub size: u32,
    pub threads: usize,
    pub frames_per_s: f64,
    pub rays_per_s: f64,
    pub rays_per_s_per_core: f64,
}

/// `bench`: rays/s and frames/s on `houses` val houses, at each size, on 1
/// thread and on all cores; plus a plain parry `TriMesh` ray loop over the
/// same houses as the reference. With `only`, just the rows whose name
/// contains it.
pub fn bench(
    cfg: &SimConfig,
    houses: u32,
    sizes: &[u32],
    seconds: f64,
    only: Option<&str>,
) -> Result<Vec<BenchRow>, ToolError> {
    let wanted = |what: &str| only.is_none_or(|o| what.contains(o));
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    eprintln!("building {houses} val houses ...");
    let built: Vec<House> = (0..houses)
        .map(|h| House::generated(Split::Val, h, &cfg.house, &cfg.nav))
        .collect();
    let mut poses = Vec::new();
    for (hi, h) in built.iter().enumerate() {
        for k in 0..4 {
            let e = h.episode(k, &cfg.task)?;
            for turn in 0..4 {
                poses.push((
                    hi,
                    Pose {
                        position: e.start,
                        yaw: e.start_yaw + turn as f32 * std::f32::consts::FRAC_PI_2,
                    },
                ));
            }
        }
    }
    let tris: usize = built.iter().map(|h| h.world.primitive_count()).sum();
    eprintln!(
        "{} poses; {} primitives per house on average",
        poses.len(),
        tris / built.len().max(1)
    );
    // The same houses as triangle meshes, the way a scene file brings them
    // (exported as GLB and loaded back), without and with a texture on
    // every surface.
    let tmp = std::env::temp_dir().join(format!("mast-sim-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    let mut meshes = Vec::new();
    let mut textured = Vec::new();
    for (i, h) in built.iter().enumerate() {
        let path = tmp.join(format!("house-{i}.glb"));
        mast_scene::io::export_glb(&h.scene, &path).map_err(SimError::from)?;
        let scene = mast_scene::io::load_scene(&path).map_err(SimError::from)?;
        textured.push(World::new(&with_bench_texture(&scene)));
        meshes.push(World::new(&scene));
    }
    let _ = std::fs::remove_dir_all(&tmp);
    eprintln!(
        "as triangles: {} per house on average",
        meshes.iter().map(World::primitive_count).sum::<usize>() / meshes.len().max(1)
    );
    let mut rows = Vec::new();
    for &size in sizes {
        let spec = CameraSpec {
            width: size,
            height: size,
            ..cfg.camera.clone()
        };
        let boxes: Vec<&World> = built.iter().map(|h| &h.world).collect();
        let meshes: Vec<&World> = meshes.iter().collect();
        let textured: Vec<&World> = textured.iter().collect();
        use camera::Renderer::{Raster, Rays};
        for (what, worlds, renderer, all_cores) in [
            ("render (rgb+depth+semantic)", &boxes, Rays, true),
            ("render, raster", &boxes, Raster, true),
            ("render, triangles (houses as GLB)", &meshes, Rays, false),
            ("render, triangles, raster", &meshes, Raster, false),
            ("render, triangles + 256² texture", &textured, Rays, false),
            (
                "render, triangles + 256² texture, raster",
                &textured,
                Raster,
                false,
            ),
        ] {
            if !wanted(what) {
                continue;
            }
            let spec = CameraSpec {
                renderer,
                ..spec.clone()
            };
            for threads in [1, cores] {
                if threads > 1 && (!all_cores || cores == 1) {
                    continue;
                }
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| ToolError::Arg(e.to_string()))?;
                // Frames across envs in parallel, as the service steps them.
                let (frames, secs) = pool.install(|| {
                    use rayon::prelude::*;
                    let start = Instant::now();
                    let mut frames = 0usize;
                    while start.elapsed().as_secs_f64() < seconds {
                        poses.par_iter().for_each(|(h, p)| {
                            std::hint::black_box(camera::render(worlds[*h], &spec, p));
                        });
                        frames += poses.len();
                    }
                    (frames, start.elapsed().as_secs_f64())
                });
                let rays = frames as f64 * (size * size) as f64;
                rows.push(BenchRow {
                    what: what.into(),
                    size,
                    threads,
                    frames_per_s: frames as f64 / secs,
                    rays_per_s: rays / secs,
                    rays_per_s_per_core: rays / secs / threads as f64,
                });
            }
        }
        // Rasterised visibility alone (the nearest primitive per pixel; no
        // exact hit, no shading), one core, boxes and triangles.
        for (what, worlds) in [
            ("raster visibility only (primitive per pixel)", &boxes),
            ("raster visibility only, triangles", &meshes),
        ] {
            if !wanted(what) {
                continue;
            }
            let start = Instant::now();
            let mut frames = 0usize;
            while start.elapsed().as_secs_f64() < seconds {
                for (h, p) in &poses {
                    std::hint::black_box(crate::raster::visibility(worlds[*h], &spec, p));
                }
                frames += poses.len();
            }
            let secs = start.elapsed().as_secs_f64();
            let rays = frames as f64 * (size * size) as f64;
            rows.push(BenchRow {
                what: what.into(),
                size,
                threads: 1,
                frames_per_s: frames as f64 / secs,
                rays_per_s: rays / secs,
                rays_per_s_per_core: rays / secs,
            });
        }
        // The ray walk alone (hit, class, normal; no shading), one core.
        let mut hint = None;
        let walk = "ray walk only (hit, class, normal)";
        if wanted(walk) {
            rows.push(single_core(
                &poses,
                &spec,
                seconds,
                walk,
                |h, o, dir, first| {
                    if first {
                        hint = None;
                    }
                    let hit = built[h].world.cast_hinted(o, dir, 1000.0, hint);
                    hint = hit.map(|h| h.primitive);
                    std::hint::black_box(hit);
                },
            ));
        }
        // Reference: parry's TriMesh ray cast, one core, same rays.
        let reference = "reference: parry TriMesh cast_local_ray";
        if wanted(reference) {
            let meshes: Vec<TriMesh> = built.iter().map(trimesh_of).collect();
            rows.push(single_core(
                &poses,
                &spec,
                seconds,
                reference,
                |h, o, dir, _| {
                    let ray = Ray::new(Point::from(o), Vector::from(dir));
                    std::hint::black_box(
                        meshes[h].cast_local_ray_and_get_normal(&ray, 1000.0, false),
                    );
                },
            ));
        }
    }
    Ok(rows)
}

/// `scene` with a 256² texture on every object, its UVs a planar
/// projection (1 m of wall or floor spans half the texture, repeated), for
/// the bench's textured rows: every hit samples it bilinearly.
pub(crate) fn with_bench_texture(scene: &Scene) -> Scene {
    const SIZE: u32 = 256;
    let mut srgb = Vec::with_capacity((SIZE * SIZE * 3) as usize);
    for y in 0..SIZE {
        for x in 0..SIZE {
            let v = ((x / 16 + y / 16) % 2 * 96 + (x * 7 + y * 3) % 64) as u8;
            srgb.extend_from_slice(&[v + 80, v / 2 + 60, 200 - v / 2]);
        }
    }
    let mut out = scene.clone();
    out.textures = vec![Texture {
        name: "bench".into(),
        width: SIZE,
        height: SIZE,
        srgb: srgb.into(),
    }];
    for o in &mut out.objects {
        if let ObjectShape::Mesh { vertices, .. } = &o.shape {
            o.colour = Some(BaseColour {
                factor: [1.0; 3],
                vertex_colours: None,
                texture: Some(TextureMap {
                    texture: 0,
                    uvs: vertices
                        .iter()
                        .map(|v| [(v[0] + v[2]) * 0.5, v[1] * 0.5])
                        .collect(),
                    filter: Filter::Bilinear,
                    wrap: [Wrap::Repeat; 2],
                }),
            });
        }
    }
    out
}

/// Casts every pixel ray of every pose with `cast(house, origin, dir,
/// first_of_row)` on this thread for `seconds`.
fn single_core(
    poses: &[(usize, Pose)],
    spec: &CameraSpec,
    seconds: f64,
    what: &str,
    mut cast: impl FnMut(usize, [f32; 3], [f32; 3], bool),
) -> BenchRow {
    let info = spec.info();
    let start = Instant::now();
    let mut rays = 0usize;
    while start.elapsed().as_secs_f64() < seconds {
        for (h, pose) in poses {
            let (o, r, d, f) = camera::camera_frame(pose, spec.mount_height);
            for v in 0..spec.height {
                let y = (v as f32 + 0.5 - info.cy) / info.fy;
                for u in 0..spec.width {
                    let x = (u as f32 + 0.5 - info.cx) / info.fx;
                    cast(*h, o, [0, 1, 2].map(|k| r[k] * x + d[k] * y + f[k]), u == 0);
                }
            }
            rays += (spec.width * spec.height) as usize;
        }
    }
    let secs = start.elapsed().as_secs_f64();
    BenchRow {
        what: what.into(),
        size: spec.width,
        threads: 1,
        frames_per_s: rays as f64 / (spec.width * spec.height) as f64 / secs,
        rays_per_s: rays as f64 / secs,
        rays_per_s_per_core: rays as f64 / secs,
    }
}

fn trimesh_of(h: &House) -> TriMesh {
    let mut verts = Vec::new();
    let mut idx = Vec::new();
    for o in &h.scene.objects {
        let (v, t) = o.shape.to_triangles();
        let base = verts.len() as u32;
        verts.extend(v.into_iter().map(Point::from));
        idx.extend(t.into_iter().map(|t| t.map(|k| k + base)));
    }
    TriMesh::new(verts, idx)
}

/// Prints benchmark rows as a table.
pub fn print_bench(rows: &[BenchRow]) {
    println!("| what | size | threads | frames/s | Mrays/s | Mrays/s per core |");
    println!("| --- | --- | --- | --- | --- | --- |");
    for r in rows {
        println!(
            "| {} | {}² | {} | {:.1} | {:.2} | {:.2} |",
            r.what,
            r.size,
            r.threads,
            r.frames_per_s,
            r.rays_per_s / 1e6,
            r.rays_per_s_per_core / 1e6
        );
    }
}
