//! What colour a scene file gives the surface at a hit: the base colour
//! of a glTF material (its factor, the corners' `COLOR_0` and a texture
//! through the corners' UVs), worked out per triangle when the world is
//! built ([`TriangleColour`]), so that a pixel pays a few dot products
//! and a texture sample for it. Generated houses have no such colours:
//! their surfaces take the class materials [`crate::frame`] shades, and a
//! world without file colours holds none of this.
//!
//! Textures are held in linear light while they fit a budget, and
//! sampled from the file's sRGB bytes past it, to the same values
//! ([`Texels`]).

use crate::bvh::{dot, sub};
use mast_scene::{BaseColour, Filter, LinearTexture, Sampler, Texture, Wrap};

/// Texels a world converts to linear light ([`LinearTexture`], 16 bytes a
/// texel) for faster sampling; textures past it are sampled from the file's
/// sRGB bytes (3 a texel, shared with the scene), to the same values. 4 Mi
/// texels (64 MiB): four 1024² textures, or one 2048².
pub(crate) const LINEAR_TEXEL_BUDGET: usize = 1 << 22;

/// A scene texture as the renderer holds it.
#[derive(Debug, Clone)]
pub(crate) enum Texels {
    Linear(LinearTexture),
    /// Shares the scene's bytes (`Arc`).
    Srgb(Texture),
}

impl Texels {
    /// `textures`, in their order, the smallest converted first while
    /// `budget` texels last (so that most textures are).
    pub(crate) fn of(textures: &[Texture], budget: usize) -> Vec<Texels> {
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

/// Whether any object carries a file colour.
pub(crate) fn colours_used(objects: &[mast_scene::SceneObject]) -> bool {
    objects.iter().any(|o| o.colour.is_some())
}

/// A triangle's base colour: its corners' attributes, ready to interpolate
/// with the hit's barycentric coordinates.
#[derive(Debug, Clone)]
pub(crate) struct TriangleColour {
    factor: [f32; 3],
    /// Linear RGB at the corners; `None` without `COLOR_0` (white).
    corners: Option<[[f32; 3]; 3]>,
    texture: Option<TriangleTexture>,
    /// The triangle's constants for [`Barycentric::weights`].
    bary: Barycentric,
}

impl TriangleColour {
    pub(crate) fn of(c: &BaseColour, t: [u32; 3], e1: [f32; 3], e2: [f32; 3]) -> TriangleColour {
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

    /// The colour at points `p` of the triangle `a, a + e1, a + e2` this
    /// colours, its texture (if any) one of `textures`: factor × corner
    /// colour × texel, per lane.
    #[inline]
    #[allow(clippy::needless_range_loop)] // lanes index several arrays together
    pub(crate) fn at<const N: usize>(
        &self,
        textures: &[Texels],
        a: [f32; 3],
        e1: [f32; 3],
        e2: [f32; 3],
        p: [[f32; 3]; N],
    ) -> [[f32; 3]; N] {
        // (Loops over the lanes rather than `array::map`, whose closures
        // are not always inlined.)
        let mut vertex = [[1.0f32; 3]; N];
        if let Some(v) = self.corners {
            for l in 0..N {
                let [w0, w1, w2] = self.bary.weights(a, e1, e2, p[l]);
                for i in 0..3 {
                    vertex[l][i] = w0 * v[0][i] + w1 * v[1][i] + w2 * v[2][i];
                }
            }
        }
        let mut texel = [[1.0f32; 3]; N];
        if let Some(t) = &self.texture {
            let mut uv = [[0.0f32; 2]; N];
            for l in 0..N {
                uv[l] = t.uv.at(sub(p[l], a));
            }
            texel = match &textures[t.texture as usize] {
                Texels::Linear(l) => l.sample_lanes(uv, t.filter, t.wrap),
                Texels::Srgb(s) => s.sample_lanes(uv, t.filter, t.wrap),
            };
        }
        let mut out = [[0.0f32; 3]; N];
        for l in 0..N {
            for i in 0..3 {
                out[l][i] = self.factor[i] * vertex[l][i] * texel[l][i];
            }
        }
        out
    }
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
