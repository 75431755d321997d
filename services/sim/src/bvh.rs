//! The tree a [`World`](crate::world::World) casts rays through, and the
//! walks over it: the nearest hit along a ray ([`nearest`]) and the
//! triangles a view can see ([`visible_triangles`]).
//!
//! Leaves are primitives, not parry shapes: an axis-aligned box (the
//! generator's objects) is one leaf tested with a slab test, a mesh object
//! contributes one leaf per triangle (Möller–Trumbore). Parry's [`Qbvh`]
//! builds the tree; [`build`] flattens it into plain arrays ([`Node4`]).
//! The ray walk goes front to back through the 4-wide tree with a
//! fixed-size stack and a 4-lane SIMD slab test on the node boxes (inverse
//! direction computed once per ray), so a ray never allocates and never
//! goes through a `dyn Shape` call; the nearest hit wins. This is what gets
//! the simulator past the ~3 M rays/s of a plain `TriMesh::cast_local_ray`
//! loop (see `mast-sim bench`).
//!
//! The exact tests ([`intersect`], and [`Facet`], its triangle test split
//! for rays that share an origin) live here together because they must
//! agree to the bit: the rasteriser's depth and normal are the ray
//! caster's. The small 3-vector helpers ([`sub`], [`add`], [`dot`],
//! [`cross`]) serve the rest of the world too.

use parry3d::bounding_volume::Aabb;
use parry3d::math::Point;
use parry3d::partitioning::Qbvh;
use parry3d::simba::simd::SimdValue;

/// A leaf of the tree: a box, or a mesh triangle with its edges and unit
/// normal, each with the index of its object in the scene.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Primitive {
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

/// One node of the tree, flattened from parry's [`Qbvh`] into plain arrays
/// for the ray walk: four child boxes as structure-of-arrays, and for each
/// lane the child node (inner nodes) or primitive (leaves), `u32::MAX` when
/// empty. Empty lanes get a box at +∞ that no ray enters.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(16))]
pub(crate) struct Node4 {
    lo: [[f32; 4]; 3],
    hi: [[f32; 4]; 3],
    child: [u32; 4],
    leaf: bool,
}

pub(crate) const EMPTY: u32 = u32::MAX;

/// Deepest traversal stack: 3 pending siblings per level of a 4-ary tree
/// holding up to millions of leaves, with room to spare.
const STACK: usize = 96;

/// The tree over `prims`, node 0 its root; a leaf lane holds an index into
/// `prims`.
pub(crate) fn build(prims: &[Primitive]) -> Vec<Node4> {
    let mut qbvh = Qbvh::new();
    let leaves = prims
        .iter()
        .enumerate()
        .map(|(i, p)| (i as u32, aabb_of(p)));
    qbvh.clear_and_rebuild(leaves, 0.0);
    flatten(&qbvh)
}

/// The nearest primitive of `prims` that the ray from `origin` along `dir`
/// hits before parameter `max_t`, and that parameter: the walk of `nodes`
/// (the tree [`build`] made of `prims`), testing primitive `hint` first.
/// `dir` has no zero component and `inv` is its componentwise inverse.
#[inline]
#[allow(clippy::needless_range_loop)] // lanes index the node and the hit mask together
pub(crate) fn nearest(
    nodes: &[Node4],
    prims: &[Primitive],
    origin: [f32; 3],
    dir: [f32; 3],
    inv: [f32; 3],
    max_t: f32,
    hint: Option<u32>,
) -> Option<(u32, f32)> {
    if nodes.is_empty() {
        return None;
    }
    let mut best_t = max_t;
    let mut best: Option<u32> = None;
    if let Some(p) = hint.filter(|&p| (p as usize) < prims.len()) {
        if let Some((t, _, _)) = intersect(&prims[p as usize], origin, dir, inv, best_t) {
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
                match &prims[p as usize] {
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
    best.map(|p| (p, best_t))
}

/// A view frustum for [`visible_triangles`]: planes `(n, d)`, a point `p`
/// inside all of them when `n · p + d >= 0` for each.
pub(crate) type Frustum = [([f32; 3], f32); 5];

/// Calls `f(primitive, corners)` for every triangle of every primitive of
/// `prims` whose box in `nodes` (the tree [`build`] made of them) meets
/// `frustum`: a mesh triangle as it is (both its sides can be seen), a box
/// as the two triangles of each face that faces `eye` (the others are
/// hidden behind them).
pub(crate) fn visible_triangles(
    nodes: &[Node4],
    prims: &[Primitive],
    frustum: &Frustum,
    eye: [f32; 3],
    mut f: impl FnMut(u32, [[f32; 3]; 3]),
) {
    if nodes.is_empty() {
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
        let node = &nodes[id as usize];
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
            match prims[child as usize] {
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
                                let (u, v) =
                                    [(false, false), (true, false), (true, true), (false, true)][q];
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

impl Facet {
    /// The constants of `prim` for rays from `origin`; `None` for a box.
    #[inline]
    pub(crate) fn of(prim: &Primitive, origin: [f32; 3]) -> Option<Facet> {
        match *prim {
            Primitive::Triangle {
                a,
                e1,
                e2,
                normal,
                object,
            } => Some(Facet {
                e1,
                e2,
                e2_q: dot(e2, cross(sub(origin, a), e1)),
                normal,
                object,
            }),
            Primitive::Box { .. } => None,
        }
    }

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

pub(crate) fn object_of(p: &Primitive) -> u32 {
    match *p {
        Primitive::Box { object, .. } | Primitive::Triangle { object, .. } => object,
    }
}

pub(crate) fn normal_of(p: &Primitive) -> [f32; 3] {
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
pub(crate) fn intersect(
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
pub(crate) fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub(crate) fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
#[inline]
pub(crate) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub(crate) fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::World;
    use mast_scene::{Scene, SceneObject};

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
                .prims()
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
