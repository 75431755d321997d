//! `mast-sim bench`: rays/s and frames/s of the renderers on val houses,
//! as boxes, as triangle meshes and as textured meshes, on one core and
//! on all, with a plain parry `TriMesh` ray loop as the reference; the
//! figures docs/sim.md quotes come from here.

use super::{io_err, ToolError};
use crate::camera::{self, CameraSpec};
use crate::simulator::{House, SimConfig, SimError};
use crate::world::World;
use mast_msgs::Pose;
use mast_scene::split::Split;
use mast_scene::{BaseColour, Filter, ObjectShape, Scene, Texture, TextureMap, Wrap};
use parry3d::math::{Point, Vector};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;
use serde::Serialize;
use std::time::Instant;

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
