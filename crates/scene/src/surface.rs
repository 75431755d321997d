//! Colour that comes with a scene file: glTF's base colour, which is
//! `baseColorFactor × baseColorTexture(uv) × COLOR_0`, per object, in place
//! of the class material the renderer picks for generated houses.
//!
//! Colours are linear RGB in `[0, 1]` except texels, which are stored as the
//! file's 8-bit sRGB (3 bytes a texel, so that scan textures stay small) and
//! turned to linear light when sampled, before filtering, as a GPU does.
//! UV `(0, 0)` is the top-left corner of the image, glTF's convention.
//! There are no mipmaps: at the sim's 64²–128² images a far textured wall
//! aliases, which costs nothing and matches what a point-sampling camera
//! would see (docs/scenes-files.md, "Colour").

use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Where a mesh object's colour comes from. Each per-vertex list has one
/// entry per vertex of the object's [`ObjectShape::Mesh`](crate::ObjectShape::Mesh).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaseColour {
    /// Linear RGB multiplier (glTF `baseColorFactor`, alpha dropped).
    pub factor: [f32; 3],
    /// Linear RGB per vertex (glTF `COLOR_0`), interpolated across each
    /// triangle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vertex_colours: Option<Vec<[f32; 3]>>,
    /// A texture of the scene ([`Scene::textures`](crate::Scene::textures))
    /// looked up through per-vertex UVs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texture: Option<TextureMap>,
}

/// A texture applied through UVs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TextureMap {
    /// Index into [`Scene::textures`](crate::Scene::textures).
    pub texture: u32,
    /// UV per vertex.
    pub uvs: Vec<[f32; 2]>,
    pub filter: Filter,
    /// How U and V outside `[0, 1]` wrap.
    pub wrap: [Wrap; 2],
}

/// Texel filtering. glTF samplers name one for magnification; `Nearest`
/// when that is `NEAREST`, `Bilinear` otherwise (also when there is no
/// sampler: glTF leaves the choice to the renderer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Filter {
    Nearest,
    Bilinear,
}

/// Texture coordinate wrapping (glTF `wrapS` / `wrapT`; default `Repeat`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Wrap {
    Repeat,
    Clamp,
    Mirror,
}

/// An RGB image, rows from the top, 8-bit sRGB.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Texture {
    /// Where it came from (the glTF image's name or URI), for messages.
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// `width × height × 3` bytes, shared: the sim's world and the scene
    /// it was built from hold one copy of the texels between them.
    #[serde(with = "shared_bytes")]
    pub srgb: Arc<[u8]>,
}

/// `Arc<[u8]>` (de)serialised as a `Vec<u8>` is, without serde's `rc`
/// feature.
mod shared_bytes {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use std::sync::Arc;

    pub fn serialize<S: Serializer>(v: &Arc<[u8]>, s: S) -> Result<S::Ok, S::Error> {
        <[u8]>::serialize(v, s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Arc<[u8]>, D::Error> {
        Vec::<u8>::deserialize(d).map(Arc::from)
    }
}

/// 8-bit sRGB to linear light (the sRGB transfer function).
fn srgb_to_linear_table() -> &'static [f32; 256] {
    static TABLE: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = [0.0; 256];
        for (i, v) in t.iter_mut().enumerate() {
            let c = i as f32 / 255.0;
            *v = if c <= 0.04045 {
                c / 12.92
            } else {
                ((c + 0.055) / 1.055).powf(2.4)
            };
        }
        t
    })
}

/// `x.floor()` without the call to libm's `floorf` that `f32::floor`
/// becomes on the baseline x86-64 target (no SSE4.1): the same value for
/// every `x`, but for the sign of a zero.
#[inline(always)]
fn floor(x: f32) -> f32 {
    if x.abs() < 8_388_608.0 {
        // Below 2^23 the truncation is exact in i32 and back.
        let i = x as i32 as f32;
        if i > x {
            i - 1.0
        } else {
            i
        }
    } else {
        x.floor() // already an integer, or NaN
    }
}

impl Wrap {
    /// Texel index `i` (any integer) folded into `0..n`.
    #[inline]
    fn fold(self, i: i64, n: u32) -> usize {
        let n = n as i64;
        if (0..n).contains(&i) {
            return i as usize; // in range: every mode leaves it, and no division
        }
        (match self {
            // Power-of-two sizes (most textures) need no division.
            Wrap::Repeat if n & (n - 1) == 0 => i & (n - 1),
            Wrap::Repeat => i.rem_euclid(n),
            Wrap::Clamp => i.clamp(0, n - 1),
            Wrap::Mirror => {
                let k = i.rem_euclid(2 * n);
                if k < n {
                    k
                } else {
                    2 * n - 1 - k
                }
            }
        }) as usize
    }
}

impl Wrap {
    /// Texels `i` and `i + 1` folded into `0..n`.
    #[inline]
    fn fold_pair(self, i: i64, n: u32) -> [usize; 2] {
        let a = self.fold(i, n);
        let b = match self {
            Wrap::Repeat if a + 1 == n as usize => 0,
            Wrap::Repeat => a + 1,
            _ => self.fold(i + 1, n),
        };
        [a, b]
    }
}

impl Texture {
    /// Linear RGB of texel `(x, y)` (already folded into range), through
    /// the sRGB table `t`.
    #[inline]
    fn texel(&self, t: &[f32; 256], x: usize, y: usize) -> [f32; 3] {
        let k = (y * self.width as usize + x) * 3;
        let px = &self.srgb[k..k + 3];
        [t[px[0] as usize], t[px[1] as usize], t[px[2] as usize]]
    }

    /// Linear RGB at `uv`. Texel centres sit at `(x + ½) / width`, so
    /// bilinear filtering returns a texel's own colour at its centre.
    #[inline]
    pub fn sample(&self, uv: [f32; 2], filter: Filter, wrap: [Wrap; 2]) -> [f32; 3] {
        if self.width == 0 || self.height == 0 || !(uv[0].is_finite() && uv[1].is_finite()) {
            return [0.0; 3];
        }
        let t = srgb_to_linear_table();
        let fx = uv[0] * self.width as f32;
        let fy = uv[1] * self.height as f32;
        match filter {
            Filter::Nearest => self.texel(
                t,
                wrap[0].fold(floor(fx) as i64, self.width),
                wrap[1].fold(floor(fy) as i64, self.height),
            ),
            Filter::Bilinear => {
                let (x, y) = (fx - 0.5, fy - 0.5);
                let (x0, y0) = (floor(x), floor(y));
                let (ax, ay) = (x - x0, y - y0);
                let (x0, y0) = (x0 as i64, y0 as i64);
                let xs = wrap[0].fold_pair(x0, self.width);
                let ys = wrap[1].fold_pair(y0, self.height);
                let (a, b) = (self.texel(t, xs[0], ys[0]), self.texel(t, xs[1], ys[0]));
                let (c, d) = (self.texel(t, xs[0], ys[1]), self.texel(t, xs[1], ys[1]));
                std::array::from_fn(|k| {
                    let top = a[k] + (b[k] - a[k]) * ax;
                    let bottom = c[k] + (d[k] - c[k]) * ax;
                    top + (bottom - top) * ay
                })
            }
        }
    }
}

impl BaseColour {
    /// A plain colour: `factor` alone.
    pub fn uniform(factor: [f32; 3]) -> BaseColour {
        BaseColour {
            factor,
            vertex_colours: None,
            texture: None,
        }
    }

    /// Whether every per-vertex list has `vertices` entries and the texture
    /// index is one of `textures`; what a loader checks before a renderer
    /// indexes them.
    pub fn fits(&self, vertices: usize, textures: usize) -> bool {
        self.vertex_colours
            .as_ref()
            .is_none_or(|c| c.len() == vertices)
            && self
                .texture
                .as_ref()
                .is_none_or(|t| t.uvs.len() == vertices && (t.texture as usize) < textures)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 2 × 2: black, white / red, 50 % grey (sRGB 188 ≈ linear 0.5).
    #[test]
    fn floor_is_f32_floor() {
        let mut xs = vec![
            0.5, -0.5, 1.0, -1.0, 2.75, -2.75, 8388607.5, -8388607.5, 8388608.0, 1e20, -1e20,
        ];
        let mut r = 0x9e37_79b9u32;
        for _ in 0..100_000 {
            r ^= r << 13;
            r ^= r >> 17;
            r ^= r << 5;
            xs.push(f32::from_bits(r));
        }
        for x in xs.into_iter().filter(|x: &f32| x.is_finite() && *x != 0.0) {
            assert_eq!(floor(x), x.floor(), "{x:e}");
        }
    }

    fn checker() -> Texture {
        Texture {
            name: "checker".into(),
            width: 2,
            height: 2,
            srgb: vec![0, 0, 0, 255, 255, 255, 255, 0, 0, 188, 188, 188].into(),
        }
    }

    fn close(a: [f32; 3], b: [f32; 3]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 2e-3)
    }

    #[test]
    fn nearest_picks_the_texel_under_the_uv_top_row_first() {
        let t = checker();
        let n = |u, v| t.sample([u, v], Filter::Nearest, [Wrap::Repeat; 2]);
        assert_eq!(n(0.1, 0.1), [0.0; 3]);
        assert_eq!(n(0.9, 0.1), [1.0; 3]);
        assert_eq!(n(0.1, 0.9), [1.0, 0.0, 0.0]);
        assert!(close(n(0.9, 0.9), [0.5029; 3]), "{:?}", n(0.9, 0.9));
    }

    #[test]
    fn bilinear_is_exact_at_texel_centres_and_blends_in_linear_light() {
        let t = checker();
        let b = |u, v| t.sample([u, v], Filter::Bilinear, [Wrap::Clamp; 2]);
        assert_eq!(b(0.25, 0.25), [0.0; 3]);
        assert_eq!(b(0.75, 0.25), [1.0; 3]);
        // Halfway between black and white is linear 0.5, not sRGB 128.
        assert!(close(b(0.5, 0.25), [0.5; 3]), "{:?}", b(0.5, 0.25));
        // The centre of all four.
        let mid = (0.0 + 1.0 + 1.0 + 0.5029) / 4.0;
        let want = [mid, (1.0 + 0.5029) / 4.0, (1.0 + 0.5029) / 4.0];
        assert!(close(b(0.5, 0.5), want), "{:?}", b(0.5, 0.5));
        // Clamp: beyond the edge is the edge texel.
        assert_eq!(b(-3.0, 0.25), [0.0; 3]);
    }

    #[test]
    fn wrap_modes_fold_coordinates_as_gltf_says() {
        // The shortcuts (in range, power-of-two sizes, pairs) against the
        // definitions.
        for n in [1u32, 3, 4, 5, 8, 256] {
            for i in -600i64..600 {
                let n64 = n as i64;
                assert_eq!(Wrap::Repeat.fold(i, n), i.rem_euclid(n64) as usize);
                assert_eq!(Wrap::Clamp.fold(i, n), i.clamp(0, n64 - 1) as usize);
                for w in [Wrap::Repeat, Wrap::Clamp, Wrap::Mirror] {
                    assert_eq!(
                        w.fold_pair(i, n),
                        [w.fold(i, n), w.fold(i + 1, n)],
                        "{w:?} {i} {n}"
                    );
                }
            }
        }
        assert_eq!(Wrap::Repeat.fold(-1, 4), 3);
        assert_eq!(Wrap::Repeat.fold(9, 4), 1);
        assert_eq!(Wrap::Clamp.fold(-5, 4), 0);
        assert_eq!(Wrap::Clamp.fold(9, 4), 3);
        // Mirror: 0 1 2 3 3 2 1 0 0 1 …
        let m: Vec<usize> = (-2..10).map(|i| Wrap::Mirror.fold(i, 4)).collect();
        assert_eq!(m, [1, 0, 0, 1, 2, 3, 3, 2, 1, 0, 0, 1]);
        let t = checker();
        // Repeat: u = 1.1 is u = 0.1.
        assert_eq!(
            t.sample([1.1, 0.1], Filter::Nearest, [Wrap::Repeat; 2]),
            t.sample([0.1, 0.1], Filter::Nearest, [Wrap::Repeat; 2])
        );
        // A NaN UV is black, not a panic.
        assert_eq!(
            t.sample([f32::NAN, 0.0], Filter::Bilinear, [Wrap::Repeat; 2]),
            [0.0; 3]
        );
    }

    #[test]
    fn fits_checks_every_per_vertex_list() {
        let mut c = BaseColour::uniform([1.0; 3]);
        assert!(c.fits(3, 0));
        c.vertex_colours = Some(vec![[1.0; 3]; 3]);
        assert!(c.fits(3, 0) && !c.fits(4, 0));
        c.texture = Some(TextureMap {
            texture: 0,
            uvs: vec![[0.0; 2]; 3],
            filter: Filter::Bilinear,
            wrap: [Wrap::Repeat; 2],
        });
        assert!(!c.fits(3, 0), "texture 0 of none");
        assert!(c.fits(3, 1));
    }
}
