//! The ray-cast world: a scene's solids in a parry3d [`Qbvh`], cast against
//! with one ray per pixel.
//!
//! Leaves are primitives, not parry shapes: an axis-aligned box (the
//! generator's objects) is one leaf tested with a slab test, a mesh object
//! contributes one leaf per triangle (Möller–Trumbore). The traversal is a
//! front-to-back walk of the 4-wide tree with a fixed-size stack and a 4-lane
//! SIMD slab test on the node boxes (inverse direction computed once per ray), so a ray never allocates and never goes through a `dyn
//! Shape` call; the nearest hit wins. This is what gets the simulator past
//! the ~3 M rays/s of a plain `TriMesh::cast_local_ray` loop (see
//! `mast-sim bench`).

use mast_msgs::mpcat40::ClassId;
use mast_scene::{BaseColour, Filter, LinearTexture, ObjectShape, Sampler, Scene, Texture, Wrap};
use parry3d::bounding_volume::Aabb;
use parry3d::math::Point;
use parry3d::partitioning::Qbvh;
use parry3d::simba::simd::SimdValue;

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

#[derive(Debug, Clone, Copy)]
enum Primitive {
    Box {
        min: [f32; 3],
        max: [f32; 3],
        object: u32,
    },
    Triangle {
        a: [f32; 3],
        e1: [f32; 3],
        e2: [f32; 3],
        normal: [f32; 3],
        object: u32,
    },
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

/// Texels a world converts to linear light ([`LinearTexture`], 16 bytes a
/// texel) for faster sampling; textures past it are sampled from the file's
/// sRGB bytes (3 a texel, shared with the scene), to the same values. 4 Mi
/// texels (64 MiB): four 1024² textures, or one 2048².
const LINEAR_TEXEL_BUDGET: usize = 1 << 22;

/// A scene texture as the renderer holds it.
#[derive(Debug, Clone)]
enum Texels {
    Linear(LinearTexture),
    /// Shares the scene's bytes (`Arc`).
    Srgb(Texture),
}

impl Texels {
    /// `textures`, in their order, the smallest converted first while
    /// `budget` texels last (so that most textures are).
    fn of(textures: &[Texture], budget: usize) -> Vec<Texels> {
        let mut by_size: Vec<usize> = (0..textures.len()).collect();
        by_size.sort_by_key(|&i| textures[i].texel_count());
        let mut linear = vec![false; textures.len()];
        let mut left = budget;
        for i in by_size {
            let n = textures[i].texel_count();
            if n > left {
                break;
            }
            left -= n;
            linear[i] = true;
        }
        textures
            .iter()
            .zip(linear)
            .map(|(t, lin)| {
                if lin {
                    Texels::Linear(t.linear())
                } else {
                    Texels::Srgb(t.clone())
                }
            })
            .collect()
    }
}

/// A triangle's base colour: its corners' attributes, ready to interpolate
/// with the hit's barycentric coordinates.
#[derive(Debug, Clone)]
struct TriangleColour {
    factor: [f32; 3],
    /// Linear RGB at the corners; `None` without `COLOR_0` (white).
    corners: Option<[[f32; 3]; 3]>,
    texture: Option<TriangleTexture>,
    /// The triangle's constants for [`Barycentric::weights`].
    bary: Barycentric,
}

/// One node of the tree, flattened from parry's [`Qbvh`] into plain arrays
/// for the ray walk: four child boxes as structure-of-arrays, and for each
/// lane the child node (inner nodes) or primitive (leaves), `u32::MAX` when
/// empty. Empty lanes get a box at +∞ that no ray enters.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(16))]
struct Node4 {
    lo: [[f32; 4]; 3],
    hi: [[f32; 4]; 3],
    child: [u32; 4],
    leaf: bool,
}

const EMPTY: u32 = u32::MAX;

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

/// Deepest traversal stack: 3 pending siblings per level of a 4-ary tree
/// holding up to millions of leaves, with room to spare.
const STACK: usize = 96;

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
        let mut qbvh = Qbvh::new();
        let leaves = prims
            .iter()
            .enumerate()
            .map(|(i, p)| (i as u32, aabb_of(p)));
        qbvh.clear_and_rebuild(leaves, 0.0);
        if !colour_of.is_empty() {
            colour_of.resize(prims.len(), EMPTY);
        }
        World {
            nodes: flatten(&qbvh),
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
    #[allow(clippy::needless_range_loop)] // lanes index several arrays together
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
        // (Loops over the lanes rather than `array::map`, whose closures
        // are not always inlined.)
        let mut vertex = [[1.0f32; 3]; N];
        if let Some(v) = c.corners {
            for l in 0..N {
                let [w0, w1, w2] = c.bary.weights(a, e1, e2, p[l]);
                for i in 0..3 {
                    vertex[l][i] = w0 * v[0][i] + w1 * v[1][i] + w2 * v[2][i];
                }
            }
        }
        let mut texel = [[1.0f32; 3]; N];
        if let Some(t) = &c.texture {
            let mut uv = [[0.0f32; 2]; N];
            for l in 0..N {
                uv[l] = t.uv.at(sub(p[l], a));
            }
            texel = match &self.textures[t.texture as usize] {
                Texels::Linear(l) => l.sample_lanes(uv, t.filter, t.wrap),
                Texels::Srgb(s) => s.sample_lanes(uv, t.filter, t.wrap),
            };
        }
        let mut out = [[0.0f32; 3]; N];
        for l in 0..N {
            for i in 0..3 {
                out[l][i] = c.factor[i] * vertex[l][i] * texel[l][i];
            }
        }
        Some(out)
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
    #[allow(clippy::needless_range_loop)] // lanes index the node and the hit mask together
    pub fn cast_hinted(
        &self,
        origin: [f32; 3],
        dir: [f32; 3],
        max_t: f32,
        hint: Option<u32>,
    ) -> Option<Hit> {
        let nodes = &self.nodes;
        if nodes.is_empty() {
            return None;
        }
        // No exact zeros: a tiny component keeps every slab product finite.
        let dir = dir.map(|d| if d == 0.0 { 1e-20 } else { d });
        let inv = dir.map(|d| 1.0 / d);
        let mut best_t = max_t;
        let mut best: Option<u32> = None;
        if let Some(p) = hint.filter(|&p| (p as usize) < self.prims.len()) {
            if let Some((t, _, _)) = intersect(&self.prims[p as usize], origin, dir, inv, best_t) {
                best_t = t;
                best = Some(p);
            }
        }
        let ray = Ray4::new(origin, inv);
        let mut stack = [(0u32, 0.0f32); STACK];
        let mut top = 1usize; // the root, node 0
        while top > 0 {
            top -= 1;
            let (node_id, entry_t) = stack[top];
            if entry_t >= best_t {
                continue;
            }
            let node = &nodes[node_id as usize];
            let (mask, tmins) = ray.slab4(node, best_t);
            if mask == 0 {
                continue;
            }
            if node.leaf {
                for lane in 0..4 {
                    let p = node.child[lane];
                    if mask & (1 << lane) == 0 || tmins[lane] >= best_t || p == EMPTY {
                        continue;
                    }
                    match &self.prims[p as usize] {
                        // A box leaf's tree box is the box itself: the slab
                        // test above already gave its exact entry.
                        Primitive::Box { .. } => {
                            best_t = tmins[lane];
                            best = Some(p);
                        }
                        tri => {
                            if let Some((t, _, _)) = intersect(tri, origin, dir, inv, best_t) {
                                best_t = t;
                                best = Some(p);
                            }
                        }
                    }
                }
            } else {
                // Push far children first so the nearest is popped next:
                // insert each into the sorted run at the top of the stack.
                let base = top;
                for lane in 0..4 {
                    if mask & (1 << lane) != 0
                        && tmins[lane] < best_t
                        && node.child[lane] != EMPTY
                        && top < STACK
                    {
                        let entry = (node.child[lane], tmins[lane]);
                        let mut k = top;
                        while k > base && stack[k - 1].1 < entry.1 {
                            stack[k] = stack[k - 1];
                            k -= 1;
                        }
                        stack[k] = entry;
                        top += 1;
                    }
                }
            }
        }
        let primitive = best?;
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

/// A view frustum for [`World::visible_triangles`]: planes `(n, d)`, a
/// point `p` inside all of them when `n · p + d >= 0` for each.
pub(crate) type Frustum = [([f32; 3], f32); 5];

impl World {
    /// Calls `f(primitive, corners)` for every triangle of every primitive
    /// whose tree box meets `frustum`: a mesh triangle as it is (both its
    /// sides can be seen), a box as the two triangles of each face that
    /// faces `eye` (the others are hidden behind them).
    pub(crate) fn visible_triangles(
        &self,
        frustum: &Frustum,
        eye: [f32; 3],
        mut f: impl FnMut(u32, [[f32; 3]; 3]),
    ) {
        if self.nodes.is_empty() {
            return;
        }
        let outside = |lo: [f32; 3], hi: [f32; 3]| {
            frustum.iter().any(|&(n, d)| {
                let p = [0, 1, 2].map(|k| if n[k] >= 0.0 { hi[k] } else { lo[k] });
                dot(n, p) + d < 0.0
            })
        };
        let mut stack = vec![0u32];
        while let Some(id) = stack.pop() {
            let node = &self.nodes[id as usize];
            for lane in 0..4 {
                let child = node.child[lane];
                if child == EMPTY {
                    continue;
                }
                let lo = [0, 1, 2].map(|k| node.lo[k][lane]);
                let hi = [0, 1, 2].map(|k| node.hi[k][lane]);
                if outside(lo, hi) {
                    continue;
                }
                if !node.leaf {
                    stack.push(child);
                    continue;
                }
                match self.prims[child as usize] {
                    Primitive::Triangle { a, e1, e2, .. } => f(child, [a, add(a, e1), add(a, e2)]),
                    Primitive::Box { min, max, .. } => {
                        let corner = |x: bool, y: bool, z: bool| {
                            [
                                if x { max[0] } else { min[0] },
                                if y { max[1] } else { min[1] },
                                if z { max[2] } else { min[2] },
                            ]
                        };
                        // Each face: (axis, at max?), its corners in order.
                        for axis in 0..3 {
                            for high in [false, true] {
                                let facing = if high {
                                    eye[axis] > max[axis]
                                } else {
                                    eye[axis] < min[axis]
                                };
                                if !facing {
                                    continue;
                                }
                                let quad: [[f32; 3]; 4] = std::array::from_fn(|q| {
                                    let (u, v) = [
                                        (false, false),
                                        (true, false),
                                        (true, true),
                                        (false, true),
                                    ][q];
                                    match axis {
                                        0 => corner(high, u, v),
                                        1 => corner(u, high, v),
                                        _ => corner(u, v, high),
                                    }
                                });
                                f(child, [quad[0], quad[1], quad[2]]);
                                f(child, [quad[0], quad[2], quad[3]]);
                            }
                        }
                    }
                }
            }
        }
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

/// A triangle's constants for one origin: with `q = (origin − a) × e1`,
/// the Möller–Trumbore depth is `(e2 · q) / det(dir)`, where
/// `det(dir) = e1 · (dir × e2)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Facet {
    pub e1: [f32; 3],
    pub e2: [f32; 3],
    pub e2_q: f32,
    /// Unit normal, not yet turned to face the origin.
    pub normal: [f32; 3],
    pub object: u32,
}

impl EyeRays<'_> {
    /// The constants of `primitive` for this origin; `None` for a box or
    /// an index out of range.
    #[inline]
    pub(crate) fn facet(&mut self, primitive: u32) -> Option<Facet> {
        if primitive != self.last {
            let prim = self.world.prims.get(primitive as usize)?;
            self.last = primitive;
            self.facet = match *prim {
                Primitive::Triangle {
                    a,
                    e1,
                    e2,
                    normal,
                    object,
                } => Some(Facet {
                    e1,
                    e2,
                    e2_q: dot(e2, cross(sub(self.origin, a), e1)),
                    normal,
                    object,
                }),
                Primitive::Box { .. } => None,
            };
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

impl Facet {
    /// The ray `origin + t·dir`'s `t` on the triangle's plane, its normal
    /// turned to face the origin, and whether that is a hit (false when
    /// the ray runs along the plane or meets it behind the origin). As
    /// `intersect` computes it, with the same operations in the same
    /// order, so the same bits; without branches, so that a rasteriser can
    /// solve several rays in lanes.
    #[inline(always)]
    pub(crate) fn solve(&self, dir: [f32; 3]) -> (f32, [f32; 3], bool) {
        let d = dir.map(|d| if d == 0.0 { 1e-20 } else { d });
        let det = dot(self.e1, cross(d, self.e2));
        let t = self.e2_q * (1.0 / det);
        let ok = det.abs() >= 1e-12 && t >= 0.0 && t.is_finite();
        let n = self.normal;
        let normal = if dot(n, d) > 0.0 { n.map(|c| -c) } else { n };
        (t, normal, ok)
    }
}

/// Whether any object carries a file colour.
fn colours_used(objects: &[mast_scene::SceneObject]) -> bool {
    objects.iter().any(|o| o.colour.is_some())
}

/// A triangle's texture, and its UVs as a function of the point.
#[derive(Debug, Clone)]
struct TriangleTexture {
    /// Index into `World::textures`.
    texture: u32,
    filter: Filter,
    wrap: [Wrap; 2],
    uv: UvMap,
}

/// The UV at a point `a + d` of a triangle `a, a + e1, a + e2`, from its
/// corners' UVs: `uv = at + [du · d, dv · d]`. Barycentric weights are
/// linear in the point on the triangle's plane, so their interpolation of
/// the corners' UVs is one affine map, worked out once; a pixel pays two
/// dot products for its UV. (Unlike [`Barycentric::weights`], the weights
/// are not clamped: a UV a rounding error outside the triangle's is still
/// a UV of the texture.)
#[derive(Debug, Clone, Copy)]
struct UvMap {
    at: [f32; 2],
    du: [f32; 3],
    dv: [f32; 3],
}

impl UvMap {
    fn new(uv: [[f32; 2]; 3], e1: [f32; 3], e2: [f32; 3]) -> UvMap {
        let f = |v: [f32; 3]| v.map(f64::from);
        let (e1, e2) = (f(e1), f(e2));
        let d = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let (d00, d01, d11) = (d(e1, e1), d(e1, e2), d(e2, e2));
        let det = d00 * d11 - d01 * d01;
        // w1 = g1 · d and w2 = g2 · d; a degenerate triangle takes corner
        // 0's UV, as its weights (1, 0, 0) do.
        let inv = if det.abs() < 1e-30 { 0.0 } else { 1.0 / det };
        let g1: [f64; 3] = std::array::from_fn(|i| (d11 * e1[i] - d01 * e2[i]) * inv);
        let g2: [f64; 3] = std::array::from_fn(|i| (d00 * e2[i] - d01 * e1[i]) * inv);
        let grad = |c: usize| -> [f32; 3] {
            let (s1, s2) = ((uv[1][c] - uv[0][c]) as f64, (uv[2][c] - uv[0][c]) as f64);
            std::array::from_fn(|i| (s1 * g1[i] + s2 * g2[i]) as f32)
        };
        UvMap {
            at: uv[0],
            du: grad(0),
            dv: grad(1),
        }
    }

    /// The UV at `a + d`.
    #[inline(always)]
    fn at(&self, d: [f32; 3]) -> [f32; 2] {
        [self.at[0] + dot(self.du, d), self.at[1] + dot(self.dv, d)]
    }
}

impl TriangleColour {
    fn of(c: &BaseColour, t: [u32; 3], e1: [f32; 3], e2: [f32; 3]) -> TriangleColour {
        let corners = c.vertex_colours.as_ref().map(|v| t.map(|k| v[k as usize]));
        TriangleColour {
            factor: c.factor,
            corners,
            texture: c.texture.as_ref().map(|m| TriangleTexture {
                texture: m.texture,
                filter: m.filter,
                wrap: m.wrap,
                uv: UvMap::new(t.map(|k| m.uvs[k as usize]), e1, e2),
            }),
            bary: Barycentric::new(e1, e2),
        }
    }
}

/// What barycentric weights on triangle `a, a + e1, a + e2` need of its
/// edges alone, worked out once: the Gram matrix and its inverse
/// determinant.
#[derive(Debug, Clone, Copy)]
struct Barycentric {
    d00: f32,
    d01: f32,
    d11: f32,
    /// `1 / (d00·d11 − d01²)`, 0 for a degenerate triangle.
    inv_det: f32,
}

impl Barycentric {
    fn new(e1: [f32; 3], e2: [f32; 3]) -> Barycentric {
        let (d00, d01, d11) = (dot(e1, e1), dot(e1, e2), dot(e2, e2));
        let det = d00 * d11 - d01 * d01;
        Barycentric {
            d00,
            d01,
            d11,
            inv_det: if det.abs() < 1e-30 { 0.0 } else { 1.0 / det },
        }
    }

    /// Barycentric weights of `p` (taken as on the plane), each clamped to
    /// `[0, 1]` against rounding at the edges.
    #[inline]
    fn weights(&self, a: [f32; 3], e1: [f32; 3], e2: [f32; 3], p: [f32; 3]) -> [f32; 3] {
        if self.inv_det == 0.0 {
            return [1.0, 0.0, 0.0];
        }
        let d = sub(p, a);
        let (d20, d21) = (dot(d, e1), dot(d, e2));
        let w1 = ((self.d11 * d20 - self.d01 * d21) * self.inv_det).clamp(0.0, 1.0);
        let w2 = ((self.d00 * d21 - self.d01 * d20) * self.inv_det).clamp(0.0, 1.0 - w1);
        [1.0 - w1 - w2, w1, w2]
    }
}

fn object_of(p: &Primitive) -> u32 {
    match *p {
        Primitive::Box { object, .. } | Primitive::Triangle { object, .. } => object,
    }
}

fn normal_of(p: &Primitive) -> [f32; 3] {
    match *p {
        Primitive::Box { .. } => [0.0, 1.0, 0.0],
        Primitive::Triangle { normal, .. } => normal,
    }
}

/// Copies the tree parry built into [`Node4`]s (same node indices).
fn flatten(qbvh: &Qbvh<u32>) -> Vec<Node4> {
    let proxies = qbvh.raw_proxies();
    qbvh.raw_nodes()
        .iter()
        .map(|n| {
            let leaf = n.is_leaf();
            let mut out = Node4 {
                lo: [[f32::INFINITY; 4]; 3],
                hi: [[f32::INFINITY; 4]; 3],
                child: [EMPTY; 4],
                leaf,
            };
            for lane in 0..4 {
                let c = n.children[lane];
                let target = if leaf {
                    proxies.get(c as usize).map(|p| p.data)
                } else {
                    (c != u32::MAX && (c as usize) < qbvh.raw_nodes().len()).then_some(c)
                };
                let Some(target) = target else { continue };
                out.child[lane] = target;
                for k in 0..3 {
                    out.lo[k][lane] = n.simd_aabb.mins[k].extract(lane);
                    out.hi[k][lane] = n.simd_aabb.maxs[k].extract(lane);
                }
            }
            out
        })
        .collect()
}

/// A ray prepared for 4-wide slab tests: origin and inverse direction,
/// each coordinate splat over 4 lanes.
struct Ray4 {
    o: [[f32; 4]; 3],
    inv: [[f32; 4]; 3],
}

impl Ray4 {
    fn new(o: [f32; 3], inv: [f32; 3]) -> Ray4 {
        Ray4 {
            o: o.map(|v| [v; 4]),
            inv: inv.map(|v| [v; 4]),
        }
    }

    /// The ray against a node's 4 boxes: a bitmask of the boxes entered
    /// before `max_t`, and the entry parameters (0 when the origin is inside).
    #[inline(always)]
    fn slab4(&self, n: &Node4, max_t: f32) -> (u32, [f32; 4]) {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: SSE is part of the x86_64 baseline; `Node4` and the
            // arrays are 16-byte aligned or read unaligned.
            unsafe {
                use std::arch::x86_64::*;
                let mut near = _mm_setzero_ps();
                let mut far = _mm_set1_ps(max_t);
                for k in 0..3 {
                    let o = _mm_loadu_ps(self.o[k].as_ptr());
                    let inv = _mm_loadu_ps(self.inv[k].as_ptr());
                    let t1 = _mm_mul_ps(_mm_sub_ps(_mm_loadu_ps(n.lo[k].as_ptr()), o), inv);
                    let t2 = _mm_mul_ps(_mm_sub_ps(_mm_loadu_ps(n.hi[k].as_ptr()), o), inv);
                    near = _mm_max_ps(near, _mm_min_ps(t1, t2));
                    far = _mm_min_ps(far, _mm_max_ps(t1, t2));
                }
                let mask = _mm_movemask_ps(_mm_cmple_ps(near, far)) as u32;
                let mut t = [0.0f32; 4];
                _mm_storeu_ps(t.as_mut_ptr(), near);
                (mask, t)
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let mut mask = 0;
            let mut t = [0.0f32; 4];
            for lane in 0..4 {
                let (mut near, mut far) = (0.0f32, max_t);
                for k in 0..3 {
                    let t1 = (n.lo[k][lane] - self.o[k][lane]) * self.inv[k][lane];
                    let t2 = (n.hi[k][lane] - self.o[k][lane]) * self.inv[k][lane];
                    near = near.max(t1.min(t2));
                    far = far.min(t1.max(t2));
                }
                if near <= far {
                    mask |= 1 << lane;
                }
                t[lane] = near;
            }
            (mask, t)
        }
    }
}

fn aabb_of(p: &Primitive) -> Aabb {
    match *p {
        Primitive::Box { min, max, .. } => Aabb::new(Point::from(min), Point::from(max)),
        Primitive::Triangle { a, e1, e2, .. } => {
            let b = add(a, e1);
            let c = add(a, e2);
            let lo = [0, 1, 2].map(|k| a[k].min(b[k]).min(c[k]));
            let hi = [0, 1, 2].map(|k| a[k].max(b[k]).max(c[k]));
            Aabb::new(Point::from(lo), Point::from(hi))
        }
    }
}

/// Exact ray/primitive test, `(t, normal, object)` of a hit with `t < max_t`.
#[inline]
fn intersect(
    p: &Primitive,
    o: [f32; 3],
    d: [f32; 3],
    inv: [f32; 3],
    max_t: f32,
) -> Option<(f32, [f32; 3], u32)> {
    match *p {
        Primitive::Box { min, max, object } => {
            let mut t0 = 0.0f32;
            let mut t1 = max_t;
            let mut axis = usize::MAX;
            let mut sign = 0.0;
            for k in 0..3 {
                let (mut lo, mut hi) = ((min[k] - o[k]) * inv[k], (max[k] - o[k]) * inv[k]);
                let mut s = -1.0;
                if lo > hi {
                    std::mem::swap(&mut lo, &mut hi);
                    s = 1.0;
                }
                // NaN (origin on a slab with a zero direction) keeps the bounds.
                if lo > t0 {
                    t0 = lo;
                    axis = k;
                    sign = s;
                }
                if hi < t1 {
                    t1 = hi;
                }
                if t0 > t1 {
                    return None;
                }
            }
            let mut n = [0.0; 3];
            if axis == usize::MAX {
                // Origin inside the box.
                return Some((0.0, [0.0, 1.0, 0.0], object));
            }
            n[axis] = sign;
            (t0 < max_t).then_some((t0, n, object))
        }
        Primitive::Triangle {
            a,
            e1,
            e2,
            normal,
            object,
        } => {
            let pvec = cross(d, e2);
            let det = dot(e1, pvec);
            if det.abs() < 1e-12 {
                return None;
            }
            let inv_det = 1.0 / det;
            let tvec = sub(o, a);
            let u = dot(tvec, pvec) * inv_det;
            if !(0.0..=1.0).contains(&u) {
                return None;
            }
            let qvec = cross(tvec, e1);
            let v = dot(d, qvec) * inv_det;
            if v < 0.0 || u + v > 1.0 {
                return None;
            }
            let t = dot(e2, qvec) * inv_det;
            (t >= 0.0 && t < max_t).then_some((t, normal, object))
        }
    }
}

#[inline]
fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_scene::SceneObject;

    #[test]
    fn the_uv_map_is_the_barycentric_interpolation_of_the_corners() {
        let mut r = 0x1234_5678u32;
        let mut next = move || {
            r ^= r << 13;
            r ^= r >> 17;
            r ^= r << 5;
            r as f32 / u32::MAX as f32
        };
        for _ in 0..200 {
            let a = [next() * 4.0, next() * 4.0, next() * 4.0];
            let e1 = [next() - 0.5, next() - 0.5, next() - 0.5];
            let e2 = [next() - 0.5, next() - 0.5, next() - 0.5];
            let uv = [
                [next(), next()],
                [next() * 3.0, next()],
                [next(), next() - 2.0],
            ];
            let (map, bary) = (UvMap::new(uv, e1, e2), Barycentric::new(e1, e2));
            let (s, t) = (next(), next());
            let (s, t) = if s + t > 1.0 {
                (1.0 - s, 1.0 - t)
            } else {
                (s, t)
            };
            let p: [f32; 3] = std::array::from_fn(|i| a[i] + s * e1[i] + t * e2[i]);
            let [w0, w1, w2] = bary.weights(a, e1, e2, p);
            let want: [f32; 2] =
                std::array::from_fn(|c| w0 * uv[0][c] + w1 * uv[1][c] + w2 * uv[2][c]);
            let got = map.at(sub(p, a));
            for c in 0..2 {
                assert!((got[c] - want[c]).abs() < 1e-3, "{got:?} against {want:?}");
            }
        }
        // A degenerate triangle has corner 0's UV everywhere.
        let flat = UvMap::new(
            [[0.25, 0.75], [1.0, 1.0], [0.0, 0.0]],
            [1.0, 0.0, 0.0],
            [2.0, 0.0, 0.0],
        );
        assert_eq!(flat.at([0.5, 0.3, 0.1]), [0.25, 0.75]);
    }

    #[test]
    fn the_linear_texel_budget_goes_to_the_smallest_textures_first() {
        let tex = |w: u32, h: u32| Texture {
            name: format!("{w}x{h}"),
            width: w,
            height: h,
            srgb: vec![128; (w * h * 3) as usize].into(),
        };
        let textures = [tex(8, 8), tex(2, 2), tex(4, 4), tex(1, 1)];
        // 1 + 4 + 16 = 21 fit in 30; the 64 does not.
        let kinds: Vec<bool> = Texels::of(&textures, 30)
            .iter()
            .map(|t| matches!(t, Texels::Linear(_)))
            .collect();
        assert_eq!(kinds, [false, true, true, true]);
        // Either way a texture samples the same.
        for (t, held) in textures.iter().zip(Texels::of(&textures, usize::MAX)) {
            let Texels::Linear(l) = held else {
                panic!("all fit")
            };
            let uv = [0.3, 0.8];
            assert_eq!(
                l.sample(uv, Filter::Bilinear, [Wrap::Repeat; 2]),
                t.sample(uv, Filter::Bilinear, [Wrap::Repeat; 2])
            );
        }
    }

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

    #[test]
    fn agrees_with_brute_force_over_many_boxes() {
        // 200 pseudo-random boxes: the BVH walk must find the same nearest
        // hit as testing every primitive.
        let mut s = 1u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32) / (1u64 << 24) as f32
        };
        let objects: Vec<_> = (0..200)
            .map(|i| {
                let c = [rnd() * 20.0 - 10.0, rnd() * 4.0, rnd() * 20.0 - 10.0];
                let h = [rnd() * 0.8 + 0.05, rnd() * 0.8 + 0.05, rnd() * 0.8 + 0.05];
                SceneObject::boxed(
                    (i % 40) as u8,
                    [c[0] - h[0], c[1] - h[1], c[2] - h[2]],
                    [c[0] + h[0], c[1] + h[1], c[2] + h[2]],
                )
            })
            .collect();
        let w = World::new(&Scene {
            objects,
            ..Default::default()
        });
        for _ in 0..2000 {
            let o = [rnd() * 24.0 - 12.0, rnd() * 4.0, rnd() * 24.0 - 12.0];
            let d = [rnd() - 0.5, rnd() - 0.5, rnd() - 0.5];
            let inv = d.map(|x| 1.0 / x);
            let mut all: Vec<(f32, u32)> = w
                .prims
                .iter()
                .filter_map(|p| intersect(p, o, d, inv, 100.0))
                .map(|(t, _, obj)| (t, obj))
                .collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0));
            let fast = w.cast(o, d, 100.0);
            match (all.first(), fast) {
                (None, None) => {}
                (Some(&(t, obj)), Some(f)) => {
                    assert!((t - f.t).abs() < 1e-4, "ray {o:?} {d:?}: t {t} vs {}", f.t);
                    // Overlapping boxes can tie (e.g. an origin inside two).
                    let unique = all.get(1).is_none_or(|s| s.0 > t + 1e-4);
                    if unique {
                        assert_eq!(obj, f.object, "ray {o:?} {d:?}");
                    }
                }
                other => panic!("ray {o:?} {d:?}: {other:?}"),
            }
            // Any hint, good or bad, gives the same answer.
            let hinted = w.cast_hinted(o, d, 100.0, Some((rnd() * 200.0) as u32));
            assert_eq!(
                fast.map(|f| (f.object, f.t)),
                hinted.map(|f| (f.object, f.t))
            );
        }
    }
}
