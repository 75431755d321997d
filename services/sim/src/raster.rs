//! Primary visibility by rasterisation (`sim.camera.renderer = "raster"`):
//! the same RGB, depth and semantic images as the ray caster, with the
//! question "which surface does this pixel see" answered for all pixels at
//! once by drawing the triangles into a depth buffer instead of walking the
//! tree once per pixel.
//!
//! Every pinhole ray starts at the same point, so visibility is a z-buffer:
//! the triangles whose tree boxes meet the view frustum are clipped to the
//! near plane, projected, and scanned over the pixel centres with
//! perspective-correct depth (1/z interpolated in screen space). Each pixel
//! keeps the nearest primitive; then its ray is tested against that one
//! primitive exactly ([`World::hit_on`]), so depth, normal and colour are
//! the ray caster's bit for bit wherever both pick the same surface. They
//! differ only where a pixel centre lies on the shared edge of two
//! surfaces at the same depth (tests below measure how often).

use crate::bvh::Frustum;
use crate::frame::{camera_frame, floor_i32, shade_frame, CameraSpec, Frame, Row};
use crate::world::World;
use mast_msgs::Pose;

/// Nearest depth drawn, metres: what lies closer is clipped away. The
/// agent's radius keeps walls farther than this from the camera.
const NEAR: f32 = 1e-3;

const NONE: u32 = u32::MAX;

/// A vertex in camera coordinates: `x` right, `y` down, `z` forward.
type Cam = [f32; 3];

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Renders the view from `pose` as [`camera::render`](crate::camera::render)
/// does, with rasterised visibility. Pixels are shaded by runs: the
/// pixels of a row that see one triangle go to [`Row::put_span`] together.
pub fn render(world: &World, spec: &CameraSpec, pose: &Pose) -> Frame {
    let w = spec.width as usize;
    let prim = visibility(world, spec, pose);
    shade_frame(world, spec, pose, |row: &mut Row<'_>| {
        let seen = &prim[row.v * w..(row.v + 1) * w];
        let mut rays = world.eye_rays(row.origin());
        let mut u = 0;
        while u < w {
            let k = seen[u];
            let end = u + seen[u..].iter().take_while(|&&j| j == k).count();
            match (k != NONE).then(|| rays.facet(k)) {
                Some(Some(facet)) => row.put_span(u..end, k, &facet),
                Some(None) => {
                    // A box: its exact test per pixel.
                    for p in u..end {
                        let dir = row.dir(p);
                        row.put(p, dir, rays.hit(k, dir));
                    }
                }
                None => {
                    for p in u..end {
                        row.put(p, row.dir(p), None);
                    }
                }
            }
            u = end;
        }
    })
}

/// The nearest primitive each pixel sees (`u32::MAX`: none), row-major:
/// the rasterised visibility [`render`] shades.
pub fn visibility(world: &World, spec: &CameraSpec, pose: &Pose) -> Vec<u32> {
    let info = spec.info();
    let (w, h) = (spec.width as usize, spec.height as usize);
    let (o, right, down, fwd) = camera_frame(pose, spec.mount_height);
    let to_cam = |p: [f32; 3]| -> Cam {
        let d = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
        [dot(d, right), dot(d, down), dot(d, fwd)]
    };
    // The frustum: the four planes through the eye and the image edges,
    // and the near plane. Corner rays, world space, z component 1.
    let ray = |x: f32, y: f32| [0, 1, 2].map(|k| right[k] * x + down[k] * y + fwd[k]);
    let (x0, x1) = (-info.cx / info.fx, (w as f32 - info.cx) / info.fx);
    let (y0, y1) = (-info.cy / info.fy, (h as f32 - info.cy) / info.fy);
    let corners = [ray(x0, y0), ray(x1, y0), ray(x1, y1), ray(x0, y1)];
    let mut frustum: Frustum = [([0.0; 3], 0.0); 5];
    for k in 0..4 {
        let mut n = cross(corners[k], corners[(k + 1) % 4]);
        if dot(n, fwd) < 0.0 {
            n = n.map(|v| -v);
        }
        frustum[k] = (n, -dot(n, o));
    }
    frustum[4] = (fwd, -dot(fwd, o) - NEAR);

    let planes = clip_planes(&info);
    // 1/z of what each pixel sees so far (0: nothing), and its primitive.
    let mut izbuf = vec![0.0f32; w * h];
    let mut prim = vec![NONE; w * h];
    world.visible_triangles(&frustum, o, |k, tri| {
        let (poly, len) = clip(tri.map(to_cam), &planes);
        for i in 1..len.saturating_sub(1) {
            draw(
                &[poly[0], poly[i], poly[i + 1]],
                k,
                &info,
                w,
                h,
                &mut izbuf,
                &mut prim,
            );
        }
    });

    prim
}

/// `x.ceil() as i32` (see [`floor_i32`]).
#[inline]
fn ceil_i32(x: f32) -> i32 {
    floor_i32(-x).saturating_neg()
}

/// Pixels of margin around the image kept by clipping, so that edges of
/// triangles cut by the image border are not drawn from clipped vertices
/// exactly on it.
const GUARD: f32 = 2.0;

/// The clip planes in camera coordinates, `(a, b, c, d)` with a point
/// inside when `a·x + b·y + c·z + d >= 0`: the near plane and the image's
/// four edges widened by [`GUARD`] pixels. Clipping to all of them keeps
/// projected coordinates within a few pixels of the image, where the edge
/// functions are exact enough; a triangle that reaches far behind the
/// camera (a floor) would otherwise project to coordinates of 10⁵ pixels.
fn clip_planes(info: &mast_msgs::CameraInfo) -> [[f32; 4]; 5] {
    let (w, h) = (info.width as f32, info.height as f32);
    [
        [0.0, 0.0, 1.0, -NEAR],
        [info.fx, 0.0, info.cx + GUARD, 0.0],
        [-info.fx, 0.0, w + GUARD - info.cx, 0.0],
        [0.0, info.fy, info.cy + GUARD, 0.0],
        [0.0, -info.fy, h + GUARD - info.cy, 0.0],
    ]
}

/// Triangle `t` (camera coordinates) clipped to `planes` (Sutherland–
/// Hodgman), as a convex polygon of up to 8 corners; fewer than 3 when
/// nothing is left.
fn clip(t: [Cam; 3], planes: &[[f32; 4]; 5]) -> ([Cam; 8], usize) {
    let mut poly = [[0.0; 3]; 8];
    poly[..3].copy_from_slice(&t);
    let mut len = 3;
    let side = |p: &[f32; 4], v: Cam| p[0] * v[0] + p[1] * v[1] + p[2] * v[2] + p[3];
    for plane in planes {
        if len < 3 {
            break;
        }
        if poly[..len].iter().all(|&v| side(plane, v) >= 0.0) {
            continue;
        }
        let mut out = [[0.0; 3]; 8];
        let mut n = 0;
        for i in 0..len {
            let (a, b) = (poly[i], poly[(i + 1) % len]);
            let (da, db) = (side(plane, a), side(plane, b));
            if da >= 0.0 && n < 8 {
                out[n] = a;
                n += 1;
            }
            if (da >= 0.0) != (db >= 0.0) && n < 8 {
                let s = da / (da - db);
                out[n] = [0, 1, 2].map(|k| a[k] + s * (b[k] - a[k]));
                n += 1;
            }
        }
        poly = out;
        len = n;
    }
    (poly, len)
}

/// Scans triangle `t` (camera coordinates, clipped by [`clip`]) over the
/// pixel centres it covers, keeping primitive `k` where it is nearer than
/// what is there (`izbuf` holds 1/z: larger is nearer).
///
/// The barycentric weights and 1/z are affine in screen space, so each row
/// is solved for the span of pixel centres where all three weights are
/// non-negative, and only that span is visited: one multiply-add and a
/// compare per pixel, no tests outside the triangle and no division.
fn draw(
    t: &[Cam; 3],
    k: u32,
    info: &mast_msgs::CameraInfo,
    w: usize,
    h: usize,
    izbuf: &mut [f32],
    prim: &mut [u32],
) {
    // Screen position and 1/z of each corner.
    let s = t.map(|p| {
        let iz = 1.0 / p[2];
        [
            info.fx * p[0] * iz + info.cx,
            info.fy * p[1] * iz + info.cy,
            iz,
        ]
    });
    // Twice the signed area; its sign is the winding, and both windings
    // draw (mesh triangles are two-sided).
    let area =
        (s[1][0] - s[0][0]) * (s[2][1] - s[0][1]) - (s[1][1] - s[0][1]) * (s[2][0] - s[0][0]);
    if !area.is_finite() || area.abs() < 1e-12 {
        return; // seen edge-on
    }
    let inv_area = 1.0 / area;
    // Weight i as `a·x + b·y + c`: the edge function of the edge opposite
    // corner i, over the area.
    let weight = |i: usize| {
        let (p, q) = (s[(i + 1) % 3], s[(i + 2) % 3]);
        let a = (p[1] - q[1]) * inv_area;
        let b = (q[0] - p[0]) * inv_area;
        let c = (p[0] * q[1] - q[0] * p[1]) * inv_area;
        [a, b, c]
    };
    let wts = [weight(0), weight(1), weight(2)];
    // 1/z = Σ weight_i · iz_i, affine too.
    let iz = [0, 1, 2].map(|j| (0..3).map(|i| wts[i][j] * s[i][2]).sum::<f32>());
    let inv_a = wts.map(|[a, _, _]| 1.0 / a); // ±∞ where a is 0: not used

    let lo_y = s.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
    let hi_y = s.iter().map(|p| p[1]).fold(f32::NEG_INFINITY, f32::max);
    // Pixel v's centre is at v + 0.5.
    let v0 = ceil_i32(lo_y - 0.5).max(0);
    let v1 = floor_i32(hi_y - 0.5).min(h as i32 - 1);
    if v1 < v0 {
        return;
    }
    for v in v0 as usize..=v1 as usize {
        let y = v as f32 + 0.5;
        // The span of x where every weight is >= 0.
        let (mut xl, mut xr) = (0.0f32, w as f32);
        for ([a, b, c], inv_a) in wts.iter().zip(inv_a) {
            let rest = b * y + c;
            if *a > 0.0 {
                xl = xl.max(-rest * inv_a);
            } else if *a < 0.0 {
                xr = xr.min(-rest * inv_a);
            } else if rest < 0.0 {
                xr = -1.0;
            }
        }
        let u0 = ceil_i32(xl - 0.5).max(0);
        let u1 = floor_i32(xr - 0.5).min(w as i32 - 1);
        if u0 > u1 {
            continue;
        }
        let (u0, u1) = (u0 as usize, u1 as usize);
        let row = iz[1] * y + iz[2];
        let at = v * w;
        let span = izbuf[at + u0..=at + u1]
            .iter_mut()
            .zip(&mut prim[at + u0..=at + u1]);
        for (u, (z, p)) in (u0..).zip(span) {
            let here = iz[0] * (u as f32 + 0.5) + row;
            if here > *z {
                *z = here;
                *p = k;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera;
    use crate::simulator::House;
    use crate::task::TaskParams;
    use mast_msgs::mpcat40 as c;
    use mast_scene::house::HouseParams;
    use mast_scene::split::Split;
    use mast_scene::Scene;

    /// Poses in val houses: each episode's start, turned four ways.
    fn poses(house: &House) -> Vec<Pose> {
        let task = TaskParams::default();
        (0..3)
            .flat_map(|k| {
                let e = house.episode(k, &task).unwrap();
                (0..4).map(move |turn| Pose {
                    position: e.start,
                    yaw: e.start_yaw + turn as f32 * 1.3,
                })
            })
            .collect()
    }

    /// Compares the rasteriser with the ray caster on every pixel: how many
    /// agree in class and in depth (to 0.1 %), of how many.
    fn compare(world: &World, poses: &[Pose], spec: &CameraSpec) -> (usize, usize) {
        let spec = CameraSpec {
            max_depth: 100.0,
            ..spec.clone()
        };
        let (mut same, mut all) = (0, 0);
        for pose in poses {
            let a = camera::render_rays(world, &spec, pose);
            let b = render(world, &spec, pose);
            assert_eq!(b.depth.len(), (spec.width * spec.height) as usize);
            for i in 0..a.depth.len() {
                all += 1;
                let near = (a.depth[i] - b.depth[i]).abs() <= 1e-3 * a.depth[i].max(1.0);
                if a.semantic[i] == b.semantic[i] && near {
                    same += 1;
                }
            }
        }
        (same, all)
    }

    #[test]
    fn the_default_renderer_rasterises_triangle_worlds_and_casts_rays_in_boxed_ones() {
        // A wall 2 m ahead and a picture 0.5 mm in front of the lens: the
        // ray caster sees the picture, the rasteriser clips it (nearer than
        // NEAR) and sees the wall. So the centre pixel's class says which
        // renderer ran.
        let h = CameraSpec::default().mount_height;
        let wall = mast_scene::SceneObject::boxed(c::WALL, [-5.0, 0.0, -2.1], [5.0, 3.0, -2.0]);
        let picture = mast_scene::SceneObject::boxed(
            c::PICTURE,
            [-0.1, h - 0.1, -0.0006],
            [0.1, h + 0.1, -0.0005],
        );
        let boxes = Scene {
            objects: vec![wall, picture],
            ..Default::default()
        };
        let meshes = Scene {
            objects: boxes.objects.iter().map(|o| o.to_mesh()).collect(),
            ..Default::default()
        };
        let spec = CameraSpec::square(16);
        assert_eq!(spec.renderer, camera::Renderer::Auto);
        let pose = Pose {
            position: [0.0; 3],
            yaw: 0.0,
        };
        let centre = |f: &Frame| f.semantic[8 * 16 + 8];
        for (what, scene, rasterised) in [("triangles", &meshes, true), ("boxes", &boxes, false)] {
            let world = World::new(scene);
            assert_eq!(
                centre(&camera::render_rays(&world, &spec, &pose)),
                c::PICTURE
            );
            assert_eq!(centre(&render(&world, &spec, &pose)), c::WALL);
            let expected = if rasterised { c::WALL } else { c::PICTURE };
            assert_eq!(
                centre(&camera::render(&world, &spec, &pose)),
                expected,
                "{what}"
            );
        }
    }

    #[test]
    fn a_wide_camera_with_another_field_of_view_matches_too() {
        // Rows and columns differ in number and in angle: a mix-up of width
        // and height or of fx and fy shows here, not in square images.
        let house = House::generated(Split::Val, 2, &HouseParams::default(), &Default::default());
        let spec = CameraSpec {
            width: 80,
            height: 45,
            hfov_deg: 70.0,
            ..Default::default()
        };
        let (same, all) = compare(&house.world, &poses(&house), &spec);
        assert!(
            same as f64 >= 0.998 * all as f64,
            "{same} of {all} pixels agree"
        );
    }

    #[test]
    fn rasterised_frames_match_the_ray_caster_in_boxed_and_triangle_houses() {
        for index in 0..2 {
            let house = House::generated(
                Split::Val,
                index,
                &HouseParams::default(),
                &Default::default(),
            );
            let poses = poses(&house);
            // Boxes, as generated.
            let (same, all) = compare(&house.world, &poses, &CameraSpec::square(64));
            assert!(
                same as f64 >= 0.998 * all as f64,
                "boxes: {same} of {all} pixels agree"
            );
            // Triangles, as a scene file brings them.
            let meshes = Scene {
                objects: house.scene.objects.iter().map(|o| o.to_mesh()).collect(),
                ..Default::default()
            };
            let world = World::new(&meshes);
            let (same, all) = compare(&world, &poses, &CameraSpec::square(64));
            assert!(
                same as f64 >= 0.998 * all as f64,
                "triangles: {same} of {all} pixels agree"
            );
        }
    }

    /// [`render`] with every pixel shaded alone through [`Row::put`]: what
    /// the runs of [`Row::put_span`] must reproduce.
    fn render_pixel_by_pixel(world: &World, spec: &CameraSpec, pose: &Pose) -> Frame {
        let w = spec.width as usize;
        let prim = visibility(world, spec, pose);
        shade_frame(world, spec, pose, |row: &mut Row<'_>| {
            let mut rays = world.eye_rays(row.origin());
            for u in 0..w {
                let k = prim[row.v * w + u];
                let dir = row.dir(u);
                row.put(u, dir, (k != NONE).then(|| rays.hit(k, dir)).flatten());
            }
        })
    }

    #[test]
    fn runs_shade_to_the_bit_what_pixels_shaded_alone_give() {
        let house = House::generated(Split::Val, 1, &HouseParams::default(), &Default::default());
        let meshes = Scene {
            objects: house.scene.objects.iter().map(|o| o.to_mesh()).collect(),
            ..Default::default()
        };
        let textured = crate::tools::with_bench_texture(&meshes);
        let worlds = [
            ("boxes", &house.world),
            ("triangles", &World::new(&meshes)),
            ("textured", &World::new(&textured)),
        ];
        for (what, world) in worlds {
            for size in [37, 64] {
                let spec = CameraSpec::square(size);
                for pose in poses(&house) {
                    let a = render(world, &spec, &pose);
                    let b = render_pixel_by_pixel(world, &spec, &pose);
                    assert_eq!(a.semantic, b.semantic, "{what} {size}");
                    assert_eq!(a.rgb, b.rgb, "{what} {size}");
                    let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&a.depth), bits(&b.depth), "{what} {size}");
                }
            }
        }
    }

    #[test]
    fn pixels_on_the_same_surface_are_bit_for_bit_the_ray_casters() {
        let house = House::generated(Split::Val, 3, &HouseParams::default(), &Default::default());
        let spec = CameraSpec::square(48);
        let (mut exact, mut all) = (0, 0);
        for pose in poses(&house) {
            let a = camera::render_rays(&house.world, &spec, &pose);
            let b = render(&house.world, &spec, &pose);
            for i in 0..48 * 48 {
                if a.semantic[i] != b.semantic[i] {
                    continue;
                }
                all += 1;
                if a.depth[i].to_bits() == b.depth[i].to_bits()
                    && a.rgb[3 * i..3 * i + 3] == b.rgb[3 * i..3 * i + 3]
                {
                    exact += 1;
                }
            }
        }
        // Same class but another primitive of it (a box cut in chunks, two
        // triangles of a face) can give another bit of depth: rare.
        assert!(exact as f64 >= 0.99 * all as f64, "{exact} of {all}");
    }

    #[test]
    fn clipping_keeps_the_part_in_front_and_on_screen() {
        let info = CameraSpec::square(16).info();
        let planes = clip_planes(&info);
        // One corner behind the camera: the near plane leaves a
        // quadrilateral (the image edges may cut more corners).
        let (poly, len) = clip(
            [[0.0, 0.0, -1.0], [0.5, 0.0, 1.0], [0.0, 0.5, 1.0]],
            &planes,
        );
        assert!(len >= 4, "{len}");
        for p in &poly[..len] {
            assert!(p[2] >= NEAR - 1e-7, "{p:?}");
        }
        // A floor reaching far to the sides and behind: what is left
        // projects within the guard band.
        let (poly, len) = clip(
            [[-100.0, 1.0, -50.0], [100.0, 1.0, -50.0], [0.0, 1.0, 100.0]],
            &planes,
        );
        assert!(len >= 3);
        for p in &poly[..len] {
            let (x, y) = (
                info.fx * p[0] / p[2] + info.cx,
                info.fy * p[1] / p[2] + info.cy,
            );
            assert!((-GUARD - 1e-3..=16.0 + GUARD + 1e-3).contains(&x), "{x}");
            assert!((-GUARD - 1e-3..=16.0 + GUARD + 1e-3).contains(&y), "{y}");
        }
        // Wholly behind: nothing.
        assert!(clip([[0.0, 0.0, -1.0]; 3], &planes).1 < 3);
    }

    #[test]
    fn an_empty_world_and_a_world_behind_the_camera_draw_nothing() {
        let spec = CameraSpec::square(16);
        let pose = Pose {
            position: [0.0; 3],
            yaw: 0.0,
        };
        let f = render(&World::new(&Scene::default()), &spec, &pose);
        assert!(f.semantic.iter().all(|&s| s == c::VOID));
        // A wall behind the camera (which looks along −Z).
        let behind = Scene {
            objects: vec![mast_scene::SceneObject::boxed(
                c::WALL,
                [-5.0, 0.0, 2.0],
                [5.0, 3.0, 2.2],
            )],
            ..Default::default()
        };
        let f = render(&World::new(&behind), &spec, &pose);
        assert!(f.semantic.iter().all(|&s| s == c::VOID));
        assert!(f.depth.iter().all(|&d| d == spec.max_depth));
    }
}
