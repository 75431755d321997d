//! The agent's camera: what renders a view. [`render`] picks the renderer
//! a [`CameraSpec`] names: the ray caster here (one ray per pixel through
//! the world's tree) or the rasteriser in [`crate::raster`]. Both hand
//! each pixel's surface to [`crate::frame`], which shades the RGB, depth
//! and semantic images; the camera's settings and geometry live there too
//! and are re-exported here, the sim's public face for them.

pub use crate::frame::{camera_frame, camera_to_world, CameraSpec, Frame, Renderer};
use crate::frame::{shade_frame, FAR};
use crate::world::World;
use mast_msgs::Pose;

/// Renders the view from `pose` with the renderer `spec` names, rows in
/// parallel on rayon's current pool.
pub fn render(world: &World, spec: &CameraSpec, pose: &Pose) -> Frame {
    match spec.renderer {
        Renderer::Auto if world.has_triangles() => crate::raster::render(world, spec, pose),
        Renderer::Auto | Renderer::Rays => render_rays(world, spec, pose),
        Renderer::Raster => crate::raster::render(world, spec, pose),
    }
}

/// [`render`] with one ray per pixel through the tree.
pub fn render_rays(world: &World, spec: &CameraSpec, pose: &Pose) -> Frame {
    shade_frame(world, spec, pose, |row| {
        // The previous hit of the row is tried first (kept over misses).
        let mut hint = None;
        for u in 0..row.width() {
            let dir = row.dir(u);
            let hit = world.cast_hinted(row.origin(), dir, FAR, hint);
            if let Some(hit) = &hit {
                hint = Some(hit.primitive);
            }
            row.put(u, dir, hit);
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::*;
    use mast_msgs::mpcat40 as c;

    use mast_scene::{
        BaseColour, Filter, ObjectShape, Scene, SceneObject, Texture, TextureMap, Wrap,
    };

    /// A closed 4 m × 3 m × 6 m box room: floor y=0, ceiling y=3, walls at
    /// x=±2 and z=±3 (each a 0.1 m slab outside the room).
    fn box_room() -> Scene {
        Scene {
            name: "box".into(),
            rooms: vec![],
            objects: vec![
                SceneObject::boxed(c::FLOOR, [-2.1, -0.1, -3.1], [2.1, 0.0, 3.1]),
                SceneObject::boxed(c::CEILING, [-2.1, 3.0, -3.1], [2.1, 3.1, 3.1]),
                SceneObject::boxed(c::WALL, [-2.1, 0.0, -3.1], [-2.0, 3.0, 3.1]),
                SceneObject::boxed(c::WALL, [2.0, 0.0, -3.1], [2.1, 3.0, 3.1]),
                SceneObject::boxed(c::WINDOW, [-2.0, 0.0, -3.1], [2.0, 3.0, -3.0]),
                SceneObject::boxed(c::DOOR, [-2.0, 0.0, 3.0], [2.0, 3.0, 3.1]),
            ],
            textures: Vec::new(),
        }
    }

    /// A 2 m × 2 m wall quad 1 m ahead of a camera at the origin looking
    /// along −Z, so it fills a 90° view exactly: corners bottom-left,
    /// bottom-right, top-right, top-left.
    fn wall_quad(colour: BaseColour, textures: Vec<Texture>) -> Scene {
        let h = CameraSpec::default().mount_height;
        Scene {
            name: "quad".into(),
            rooms: vec![],
            objects: vec![SceneObject {
                class: c::WALL,
                shape: ObjectShape::Mesh {
                    vertices: vec![
                        [-1.0, h - 1.0, -1.0],
                        [1.0, h - 1.0, -1.0],
                        [1.0, h + 1.0, -1.0],
                        [-1.0, h + 1.0, -1.0],
                    ],
                    triangles: vec![[0, 1, 2], [0, 2, 3]],
                },
                colour: Some(colour),
            }],
            textures,
        }
    }

    /// Linear red and blue of pixel `(u, v)`, with the light divided out
    /// (the quad is flat and faces the camera, so the light only varies
    /// with the angle: the ratio of red to blue is the albedo's).
    fn red_blue(f: &Frame, u: usize, v: usize) -> (f32, f32) {
        let k = 3 * (v * f.width as usize + u);
        let lin = |b: u8| (b as f32 / 255.0).powf(2.2);
        (lin(f.rgb[k]), lin(f.rgb[k + 2]))
    }

    #[test]
    fn texture_colours_the_wall_through_its_uvs_with_the_filter_it_names() {
        // Left texel red, right texel blue; UVs put u = 0 on the left edge.
        let texture = Texture {
            name: "red-blue".into(),
            width: 2,
            height: 1,
            srgb: vec![255, 0, 0, 0, 0, 255].into(),
        };
        let map = |filter| BaseColour {
            factor: [1.0, 1.0, 1.0],
            vertex_colours: None,
            texture: Some(TextureMap {
                texture: 0,
                uvs: vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]],
                filter,
                wrap: [Wrap::Clamp; 2],
            }),
        };
        let spec = CameraSpec::square(32);
        let pose = Pose {
            position: [0.0; 3],
            yaw: 0.0,
        };
        let nearest = render(
            &World::new(&wall_quad(map(Filter::Nearest), vec![texture.clone()])),
            &spec,
            &pose,
        );
        let bilinear = render(
            &World::new(&wall_quad(map(Filter::Bilinear), vec![texture])),
            &spec,
            &pose,
        );
        assert!(
            nearest.semantic.iter().all(|&s| s == c::WALL),
            "the quad fills the view"
        );
        for v in [4, 16, 28] {
            for u in 0..32 {
                let (r, b) = red_blue(&nearest, u, v);
                // Nearest: pure red on the left half, pure blue on the right.
                if u < 16 {
                    assert!(r > 0.05 && b == 0.0, "nearest ({u},{v}): {r} {b}");
                } else {
                    assert!(b > 0.05 && r == 0.0, "nearest ({u},{v}): {r} {b}");
                }
            }
            // Bilinear: the edge texels hold their colour up to the texel
            // centres (u = ¼ and ¾ of the width) and blend in between, the
            // share of blue growing left to right.
            let share = |u| {
                let (r, b) = red_blue(&bilinear, u, v);
                b / (r + b)
            };
            assert!(
                share(2) < 0.01 && share(29) > 0.99,
                "{} {}",
                share(2),
                share(29)
            );
            let mid: Vec<f32> = (9..23).map(share).collect();
            assert!(mid.windows(2).all(|w| w[1] > w[0]), "{mid:?}");
            assert!((share(15) - 0.5).abs() < 0.1 && (share(16) - 0.5).abs() < 0.1);
        }
        // The factor multiplies the texture.
        let mut dim = map(Filter::Nearest);
        dim.factor = [0.25, 1.0, 1.0];
        let texture = Texture {
            name: "red".into(),
            width: 1,
            height: 1,
            srgb: vec![255, 0, 0].into(),
        };
        let full = render(
            &World::new(&wall_quad(map(Filter::Nearest), vec![texture.clone()])),
            &spec,
            &pose,
        );
        let quarter = render(&World::new(&wall_quad(dim, vec![texture])), &spec, &pose);
        let (r_full, _) = red_blue(&full, 16, 16);
        let (r_quarter, _) = red_blue(&quarter, 16, 16);
        assert!(
            (r_quarter / r_full - 0.25).abs() < 0.03,
            "{r_quarter} / {r_full}"
        );
    }

    #[test]
    fn vertex_colours_interpolate_across_each_triangle() {
        // Red on the left corners, blue on the right ones.
        let colour = BaseColour {
            factor: [1.0; 3],
            vertex_colours: Some(vec![
                [1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0],
                [0.0, 0.0, 1.0],
                [1.0, 0.0, 0.0],
            ]),
            texture: None,
        };
        let world = World::new(&wall_quad(colour, vec![]));
        let f = render(
            &world,
            &CameraSpec::square(32),
            &Pose {
                position: [0.0; 3],
                yaw: 0.0,
            },
        );
        for v in [3, 16, 29] {
            // Blue's share is the pixel's x across the quad, on both
            // triangles (the diagonal runs corner to corner).
            for u in 0..32 {
                let (r, b) = red_blue(&f, u, v);
                let x = (u as f32 + 0.5) / 32.0;
                assert!(
                    ((b / (r + b)) - x).abs() < 0.03,
                    "({u},{v}): {} vs {x}",
                    b / (r + b)
                );
            }
        }
        // A colour whose lists do not fit the mesh keeps the class material.
        let bad = BaseColour {
            factor: [1.0; 3],
            vertex_colours: Some(vec![[1.0, 0.0, 0.0]]),
            texture: None,
        };
        let plain = render(
            &World::new(&wall_quad(bad, vec![])),
            &CameraSpec::square(8),
            &Pose {
                position: [0.0; 3],
                yaw: 0.0,
            },
        );
        let (r, b) = red_blue(&plain, 4, 4);
        assert!(b > 0.0 && r > 0.0, "the wall's paint, not red: {r} {b}");
    }

    /// Depth of every pixel of a box room, in closed form: the z-depth is
    /// the smallest positive distance, along the pixel's ray with z = 1, to
    /// the six planes.
    #[test]
    fn depth_of_every_pixel_in_a_box_room_matches_closed_form() {
        let world = World::new(&box_room());
        for (size, yaw, pos) in [
            (64u32, 0.0f32, [0.0f32, 0.0, 0.0]),
            (128, 0.7, [0.5, 0.0, -1.0]),
            (32, -2.5, [-1.2, 0.0, 2.0]),
        ] {
            let mut spec = CameraSpec::square(size);
            spec.max_depth = 100.0;
            let pose = Pose { position: pos, yaw };
            let f = render(&world, &spec, &pose);
            let info = spec.info();
            let (o, r, d, fw) = camera_frame(&pose, spec.mount_height);
            let planes = [
                (0usize, -2.0f32, c::WALL),
                (0, 2.0, c::WALL),
                (1, 0.0, c::FLOOR),
                (1, 3.0, c::CEILING),
                (2, -3.0, c::WINDOW),
                (2, 3.0, c::DOOR),
            ];
            for v in 0..size as usize {
                for u in 0..size as usize {
                    let x = (u as f32 + 0.5 - info.cx) / info.fx;
                    let y = (v as f32 + 0.5 - info.cy) / info.fy;
                    let dir = [0, 1, 2].map(|k| r[k] * x + d[k] * y + fw[k]);
                    let (t, class) = planes
                        .iter()
                        .filter_map(|&(axis, at, cls)| {
                            let t = (at - o[axis]) / dir[axis];
                            (t > 0.0).then_some((t, cls))
                        })
                        .min_by(|a, b| a.0.total_cmp(&b.0))
                        .unwrap();
                    let i = v * size as usize + u;
                    assert!(
                        (f.depth[i] - t).abs() < 1e-4 * t.max(1.0),
                        "pixel ({u},{v}) depth {} expected {t}",
                        f.depth[i]
                    );
                    // Away from the room's edges the class is the plane's.
                    let second = planes
                        .iter()
                        .filter_map(|&(axis, at, _)| {
                            let tt = (at - o[axis]) / dir[axis];
                            (tt > t + 1e-3).then_some(tt)
                        })
                        .fold(f32::INFINITY, f32::min);
                    if second - t > 0.05 {
                        assert_eq!(f.semantic[i], class, "pixel ({u},{v})");
                    }
                }
            }
        }
    }

    #[test]
    fn depth_is_clipped_and_rgb_is_not_the_label_colour() {
        let world = World::new(&box_room());
        let spec = CameraSpec {
            max_depth: 2.5,
            ..CameraSpec::square(64)
        };
        let f = render(
            &world,
            &spec,
            &Pose {
                position: [0.0, 0.0, 2.5],
                yaw: 0.0,
            },
        );
        assert!(f.depth.iter().all(|&d| d > 0.0 && d <= 2.5));
        assert!(f.depth.contains(&2.5));
        // The window far ahead is still labelled though beyond the clip.
        assert_eq!(f.semantic[32 * 64 + 32], c::WINDOW);
        // RGB varies within one class (texture, lighting) ...
        let floor_px: Vec<[u8; 3]> = (0..64 * 64)
            .filter(|&i| f.semantic[i] == c::FLOOR)
            .map(|i| [f.rgb[3 * i], f.rgb[3 * i + 1], f.rgb[3 * i + 2]])
            .collect();
        assert!(floor_px.len() > 100);
        let distinct: std::collections::BTreeSet<_> = floor_px.iter().collect();
        assert!(
            distinct.len() > 20,
            "floor has only {} colours",
            distinct.len()
        );
        // ... and is not the mpcat40 display colour.
        let label = c::CLASSES[c::FLOOR as usize].color;
        assert!(floor_px.iter().all(|p| *p != label));
    }

    #[test]
    fn camera_to_world_is_opencv_axes_at_mount_height() {
        let m = camera_to_world(
            &Pose {
                position: [1.0, 0.0, 2.0],
                yaw: std::f32::consts::FRAC_PI_2,
            },
            1.25,
        );
        // Turned left by 90°: forward (camera z) is world -X, right is -Z.
        let col = |j: usize| [m[0][j], m[1][j], m[2][j]];
        let near = |a: [f32; 3], b: [f32; 3]| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-6);
        assert!(near(col(2), [-1.0, 0.0, 0.0]));
        assert!(near(col(0), [0.0, 0.0, -1.0]));
        assert!(near(col(1), [0.0, -1.0, 0.0]));
        assert!(near(col(3), [1.0, 1.25, 2.0]));
        assert_eq!(CameraSpec::square(128).info().fx, 64.0);
    }
}
