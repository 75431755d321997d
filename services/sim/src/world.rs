//! The ray-cast world: a scene's solids ready for the cameras' rays.
//! [`World::new`] builds one from a [`Scene`], once per house; then
//! [`World::cast`] finds the nearest surface along a ray ([`Hit`]),
//! [`World::class_of`] names its class and [`World::base_colour`] gives
//! the colour a scene file sets for it.
//!
//! This file holds the world and the building of it: a box object is cut
//! into leaf boxes at most a metre long, a mesh into its non-degenerate
//! triangles, each with its colour where the file gives one. What those
//! become lives beside it: the leaves, the tree and the ray walk in
//! `bvh.rs`; the file colours, the textures and their sampling in
//! `surface.rs`. The rasteriser's queries (the triangles a view can see,
//! the exact hit on a primitive it found) are the world's too, next to
//! the ray caster's, so that both renderers get the same depth and
//! normal from the same primitives.

use crate::bvh::{
    self, cross, dot, intersect, normal_of, object_of, sub, Facet, Frustum, Node4, Primitive, EMPTY,
};
use crate::surface::{colours_used, Texels, TriangleColour, LINEAR_TEXEL_BUDGET};
use mast_msgs::mpcat40::ClassId;
use mast_scene::{ObjectShape, Scene};

/// The nearest surface a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit: distance in units of the ray direction's length.
    pub t: f32,
    /// Unit surface normal, turned to face the ray's origin.
    pub normal: [f32; 3],
    /// Index of the hit object in the scene.
    pub object: u32,
    /// Index of the hit leaf primitive, a good `hint` for the next ray.
    pub primitive: u32,
}

/// A scene ready for ray casting.
pub struct World {
    nodes: Vec<Node4>,
    prims: Vec<Primitive>,
    classes: Vec<ClassId>,
    /// Per primitive, its entry in `colours` (`EMPTY`: the class
    /// material). Empty when no object has a file colour, as in generated
    /// houses, so they pay nothing for it.
    colour_of: Vec<u32>,
    colours: Vec<TriangleColour>,
    textures: Vec<Texels>,
    /// Whether some primitive is a triangle.
    triangles: bool,
}

/// Longest side of a box leaf, metres (see [`World::new`]).
const CHUNK: f32 = 1.0;

#[inline]
fn lerp(a: f32, b: f32, f: f32) -> f32 {
    if f == 0.0 {
        a
    } else {
        a + (b - a) * f
    }
}

impl World {
    /// Builds the world of `scene`. Degenerate triangles are skipped.
    pub fn new(scene: &Scene) -> World {
        let mut prims = Vec::new();
        let mut classes = Vec::with_capacity(scene.objects.len());
        let (mut colour_of, mut colours) = (Vec::new(), Vec::new());
        for (i, obj) in scene.objects.iter().enumerate() {
            let object = i as u32;
            classes.push(obj.class);
            match &obj.shape {
                ObjectShape::Box { min, max } => {
                    // Long slabs (floors, ceilings, outer walls) are cut into
                    // pieces of at most CHUNK metres: they tile the same
                    // volume, so hits are unchanged, but the tree's boxes get
                    // tight and a ray skips what lies behind its first hit.
                    let pieces =
                        [0, 1, 2].map(|k| ((max[k] - min[k]) / CHUNK).ceil().max(1.0) as usize);
                    for a in 0..pieces[0] {
                        for b in 0..pieces[1] {
                            for c in 0..pieces[2] {
                                let at = [a, b, c];
                                let lo = [0, 1, 2]
                                    .map(|k| lerp(min[k], max[k], at[k] as f32 / pieces[k] as f32));
                                let hi = [0, 1, 2].map(|k| {
                                    if at[k] + 1 == pieces[k] {
                                        max[k]
                                    } else {
                                        lerp(min[k], max[k], (at[k] + 1) as f32 / pieces[k] as f32)
                                    }
                                });
                                prims.push(Primitive::Box {
                                    min: lo,
                                    max: hi,
                                    object,
                                });
                            }
                        }
                    }
                }
                ObjectShape::Mesh {
                    vertices,
                    triangles,
                } => {
                    // A loader checks the lists' lengths; a scene built
                    // otherwise with lists that do not fit keeps the class
                    // material rather than indexing past them.
                    let colour = obj
                        .colour
                        .as_ref()
                        .filter(|c| c.fits(vertices.len(), scene.textures.len()));
                    for t in triangles {
                        let [a, b, c] = t.map(|k| vertices[k as usize]);
                        let e1 = sub(b, a);
                        let e2 = sub(c, a);
                        let n = cross(e1, e2);
                        let len = dot(n, n).sqrt();
                        if len > 1e-12 {
                            if let Some(colour) = colour {
                                colour_of.resize(prims.len(), EMPTY);
                                colour_of.push(colours.len() as u32);
                                colours.push(TriangleColour::of(colour, *t, e1, e2));
                            }
                            prims.push(Primitive::Triangle {
                                a,
                                e1,
                                e2,
                                normal: [n[0] / len, n[1] / len, n[2] / len],
                                object,
                            });
                        }
                    }
                }
            }
        }
        if !colour_of.is_empty() {
            colour_of.resize(prims.len(), EMPTY);
        }
        World {
            nodes: bvh::build(&prims),
            triangles: prims
                .iter()
                .any(|p| matches!(p, Primitive::Triangle { .. })),
            prims,
            classes,
            colour_of,
            colours,
            textures: if colours_used(&scene.objects) {
                Texels::of(&scene.textures, LINEAR_TEXEL_BUDGET)
            } else {
                Vec::new()
            },
        }
    }

    /// The linear-RGB base colour a scene file gives the surface `hit` hit,
    /// at world point `p` on it; `None` where the class material applies.
    #[inline(always)]
    pub fn base_colour(&self, hit: &Hit, p: [f32; 3]) -> Option<[f32; 3]> {
        if self.colour_of.is_empty() {
            return None; // no file colours: the common case, decided inline
        }
        self.file_colour(hit, p)
    }

    fn file_colour(&self, hit: &Hit, p: [f32; 3]) -> Option<[f32; 3]> {
        self.file_colours(hit.primitive, [p]).map(|[c]| c)
    }

    /// [`World::base_colour`] of points `p` on triangle `primitive`,
    /// looked up once for all of them (a rasteriser's run of pixels).
    #[inline]
    pub(crate) fn file_colours<const N: usize>(
        &self,
        primitive: u32,
        p: [[f32; 3]; N],
    ) -> Option<[[f32; 3]; N]> {
        let k = *self.colour_of.get(primitive as usize)?;
        let c = self.colours.get(k as usize)?;
        let Primitive::Triangle { a, e1, e2, .. } = self.prims[primitive as usize] else {
            return None;
        };
        Some(c.at(&self.textures, a, e1, e2, p))
    }

    /// Whether some primitive is a triangle (a scene file's mesh) rather
    /// than a box (generated houses).
    pub(crate) fn has_triangles(&self) -> bool {
        self.triangles
    }

    /// Whether some surface takes its colour from the scene file.
    pub(crate) fn has_file_colours(&self) -> bool {
        !self.colour_of.is_empty()
    }

    /// Number of leaf primitives (boxes and triangles).
    pub fn primitive_count(&self) -> usize {
        self.prims.len()
    }

    /// Class of object `object`.
    pub fn class_of(&self, object: u32) -> ClassId {
        self.classes[object as usize]
    }

    /// Casts a ray from `origin` along `dir` (any length) up to parameter
    /// `max_t`; returns the nearest hit. A ray starting inside a box hits it
    /// at `t = 0`.
    #[inline]
    pub fn cast(&self, origin: [f32; 3], dir: [f32; 3], max_t: f32) -> Option<Hit> {
        self.cast_hinted(origin, dir, max_t, None)
    }

    /// [`cast`](Self::cast), testing primitive `hint` first (e.g. what the
    /// neighbouring pixel hit). The result is the same; a good hint bounds
    /// the search early so the walk skips everything behind it.
    #[inline]
    pub fn cast_hinted(
        &self,
        origin: [f32; 3],
        dir: [f32; 3],
        max_t: f32,
        hint: Option<u32>,
    ) -> Option<Hit> {
        // No exact zeros: a tiny component keeps every slab product finite.
        let dir = dir.map(|d| if d == 0.0 { 1e-20 } else { d });
        let inv = dir.map(|d| 1.0 / d);
        let (primitive, best_t) =
            bvh::nearest(&self.nodes, &self.prims, origin, dir, inv, max_t, hint)?;
        // The normal of the winner only: one exact test more per ray.
        let prim = &self.prims[primitive as usize];
        let (n, object) = match intersect(prim, origin, dir, inv, f32::INFINITY) {
            Some((_, n, object)) => (n, object),
            None => (normal_of(prim), object_of(prim)),
        };
        // Face the normal towards the ray origin.
        let n = if dot(n, dir) > 0.0 { n.map(|c| -c) } else { n };
        Some(Hit {
            t: best_t,
            normal: n,
            object,
            primitive,
        })
    }
}

impl World {
    /// Calls `f(primitive, corners)` for every triangle of every primitive
    /// whose tree box meets `frustum`: a mesh triangle as it is (both its
    /// sides can be seen), a box as the two triangles of each face that
    /// faces `eye` (the others are hidden behind them).
    pub(crate) fn visible_triangles(
        &self,
        frustum: &Frustum,
        eye: [f32; 3],
        f: impl FnMut(u32, [[f32; 3]; 3]),
    ) {
        bvh::visible_triangles(&self.nodes, &self.prims, frustum, eye, f)
    }

    /// Exact hits on known primitives for rays that all start at `origin`
    /// (a pinhole camera's): see [`EyeRays`].
    pub(crate) fn eye_rays(&self, origin: [f32; 3]) -> EyeRays<'_> {
        EyeRays {
            world: self,
            origin,
            last: EMPTY,
            facet: None,
        }
    }

    /// The hit of the ray `origin + t·dir` on primitive `primitive` alone,
    /// computed as [`World::cast`] computes the winner's (so a rasteriser
    /// that found the primitive gets the ray caster's depth and normal);
    /// `None` when the exact test misses it (a pixel centre on an edge).
    pub(crate) fn hit_on(&self, primitive: u32, origin: [f32; 3], dir: [f32; 3]) -> Option<Hit> {
        let prim = self.prims.get(primitive as usize)?;
        let dir = dir.map(|d| if d == 0.0 { 1e-20 } else { d });
        let inv = dir.map(|d| 1.0 / d);
        let (t, n, object) = intersect(prim, origin, dir, inv, f32::INFINITY)?;
        let n = if dot(n, dir) > 0.0 { n.map(|c| -c) } else { n };
        Some(Hit {
            t,
            normal: n,
            object,
            primitive,
        })
    }
}

/// [`World::hit_on`] for rays that share one origin, as a rasteriser
/// shades them: the parts of the exact triangle test that depend on the
/// origin alone are worked out once per primitive (pixels in a row mostly
/// see the one they saw before), and the hit's depth and normal are still
/// the ray caster's bit for bit. The rasteriser has already decided that
/// the pixel sees the primitive, so a triangle's edge tests are skipped: a
/// pixel centre on a shared edge gets a surface, not a hole.
pub(crate) struct EyeRays<'w> {
    world: &'w World,
    origin: [f32; 3],
    /// The primitive `facet` was worked out for.
    last: u32,
    /// `None`: a box (its slab test is cheap as it is).
    facet: Option<Facet>,
}

impl EyeRays<'_> {
    /// The constants of `primitive` for this origin; `None` for a box or
    /// an index out of range.
    #[inline]
    pub(crate) fn facet(&mut self, primitive: u32) -> Option<Facet> {
        if primitive != self.last {
            let prim = self.world.prims.get(primitive as usize)?;
            self.last = primitive;
            self.facet = Facet::of(prim, self.origin);
        }
        self.facet
    }

    /// The hit of the ray `origin + t·dir` on `primitive`; `None` when the
    /// ray runs along its plane or meets it behind the origin.
    #[inline]
    pub(crate) fn hit(&mut self, primitive: u32, dir: [f32; 3]) -> Option<Hit> {
        let Some(f) = self.facet(primitive) else {
            return self.world.hit_on(primitive, self.origin, dir);
        };
        let (t, normal, ok) = f.solve(dir);
        ok.then_some(Hit {
            t,
            normal,
            object: f.object,
            primitive,
        })
    }
}

#[cfg(test)]
impl World {
    /// The leaf primitives, for tests that check the walk against them all.
    pub(crate) fn prims(&self) -> &[Primitive] {
        &self.prims
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_scene::SceneObject;

    #[test]
    fn nearest_of_several_boxes_wins_and_normals_face_the_ray() {
        let scene = Scene {
            name: "t".into(),
            rooms: vec![],
            objects: vec![
                SceneObject::boxed(1, [-1.0, -1.0, -5.0], [1.0, 1.0, -4.0]),
                SceneObject::boxed(5, [-1.0, -1.0, -3.0], [1.0, 1.0, -2.0]),
                SceneObject::boxed(3, [5.0, -1.0, -3.0], [6.0, 1.0, -2.0]),
            ],
            textures: Vec::new(),
        };
        let w = World::new(&scene);
        let h = w.cast([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], 100.0).unwrap();
        assert_eq!((h.object, w.class_of(h.object)), (1, 5));
        assert!((h.t - 2.0).abs() < 1e-6);
        assert_eq!(h.normal, [0.0, 0.0, 1.0]);
        // A direction of length 2 halves the parameter.
        let h = w.cast([0.0, 0.0, 0.0], [0.0, 0.0, -2.0], 100.0).unwrap();
        assert!((h.t - 1.0).abs() < 1e-6);
        assert!(w.cast([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 100.0).is_none());
        assert!(w.cast([0.0, 0.0, 0.0], [0.0, 0.0, -1.0], 1.5).is_none());
    }

    #[test]
    fn boxes_and_their_meshes_give_the_same_hits() {
        let objs = vec![
            SceneObject::boxed(1, [-3.0, 0.0, -3.0], [3.0, 0.1, 3.0]),
            SceneObject::boxed(5, [-0.5, 0.0, -2.0], [0.5, 0.8, -1.5]),
            SceneObject::boxed(3, [1.0, 0.0, 0.5], [1.4, 1.2, 0.9]),
        ];
        let boxes = World::new(&Scene {
            objects: objs.clone(),
            ..Default::default()
        });
        let meshes = World::new(&Scene {
            objects: objs.iter().map(SceneObject::to_mesh).collect(),
            ..Default::default()
        });
        assert_eq!(meshes.primitive_count(), 36);
        let (mut hits, mut same_normal) = (0, 0);
        for i in 0..40 {
            for j in 0..40 {
                let dir = [
                    (i as f32 - 19.5) / 10.0,
                    -1.0 + j as f32 / 50.0,
                    -0.7 + (j as f32 * 0.37).sin(),
                ];
                let o = [0.1, 1.3, 0.2];
                let a = boxes.cast(o, dir, 50.0);
                let b = meshes.cast(o, dir, 50.0);
                match (a, b) {
                    (Some(a), Some(b)) => {
                        hits += 1;
                        assert!((a.t - b.t).abs() < 1e-4, "{a:?} vs {b:?}");
                        assert_eq!(a.object, b.object);
                        // On an edge either face's normal is right.
                        if (0..3).all(|k| (a.normal[k] - b.normal[k]).abs() < 1e-4) {
                            same_normal += 1;
                        }
                    }
                    (None, None) => {}
                    other => panic!("box and mesh disagree: {other:?} for {dir:?}"),
                }
            }
        }
        assert!(hits > 800, "only {hits} hits");
        assert!(
            same_normal * 100 >= hits * 99,
            "{same_normal} of {hits} normals agree"
        );
    }
}
