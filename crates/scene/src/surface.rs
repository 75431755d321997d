//! Colour that comes with a scene file: glTF's base colour, which is
//! `baseColorFactor × baseColorTexture(uv) × COLOR_0`, per object, in place
//! of the class material the renderer picks for generated houses.
//!
//! Colours are linear RGB in `[0, 1]` except texels, which are stored as the
//! file's 8-bit sRGB (3 bytes a texel, so that scan textures stay small) and
//! turned to linear light when sampled, before filtering, as a GPU does
//! (a renderer may keep a [`LinearTexture`] copy, converted once).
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

/// `x.floor()` as an integer, and `x − x.floor()`, without the call to
/// libm's `floorf` that `f32::floor` becomes on the baseline x86-64 target
/// (no SSE4.1). The same values as `(x.floor() as i64, x - x.floor())` for
/// every finite `x`.
#[inline(always)]
fn floor_split(x: f32) -> (i64, f32) {
    if x.abs() < 8_388_608.0 {
        // Below 2^23 the truncation is exact in i32 and back.
        let i = x as i32;
        let i = i - ((i as f32) > x) as i32;
        (i as i64, x - i as f32)
    } else {
        (x.floor() as i64, 0.0) // already an integer (or not finite)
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

    /// Texels `i` and `i + 1` folded into `0..n`.
    #[inline]
    fn fold_pair(self, i: i64, n: u32) -> [usize; 2] {
        let a = self.fold(i, n);
        let b = match self {
            Wrap::Repeat if a + 1 == n as usize => 0,
            Wrap::Repeat => a + 1,
            _ => self.fold(i.wrapping_add(1), n),
        };
        [a, b]
    }

    /// [`Wrap::fold`] of every lane; for a power-of-two `Repeat` (most
    /// textures) a mask in every lane at once, without branches.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn fold_lanes<const N: usize>(self, i: [i64; N], n: u32) -> [usize; N] {
        match self {
            Wrap::Repeat if n.is_power_of_two() => {
                let mut out = [0; N];
                for l in 0..N {
                    out[l] = (i[l] & (n as i64 - 1)) as usize;
                }
                out
            }
            _ => {
                let mut out = [0; N];
                for l in 0..N {
                    out[l] = self.fold(i[l], n);
                }
                out
            }
        }
    }

    /// [`Wrap::fold_pair`] of every lane, likewise.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)]
    fn fold_pair_lanes<const N: usize>(self, i: [i64; N], n: u32) -> [[usize; 2]; N] {
        match self {
            Wrap::Repeat if n.is_power_of_two() => {
                let m = n as i64 - 1;
                let mut out = [[0; 2]; N];
                for l in 0..N {
                    out[l] = [(i[l] & m) as usize, (i[l].wrapping_add(1) & m) as usize];
                }
                out
            }
            _ => {
                let mut out = [[0; 2]; N];
                for l in 0..N {
                    out[l] = self.fold_pair(i[l], n);
                }
                out
            }
        }
    }
}

/// Sampling a texture: [`Texture`] from the file's sRGB bytes, or
/// [`LinearTexture`] from texels converted once; the two give the same
/// bits for the same texture.
pub trait Sampler {
    /// Linear RGB at `N` points at once (a renderer's run of pixels): each
    /// lane's arithmetic is that of one point alone, so that any `N` gives
    /// the bits of [`Sampler::sample`].
    fn sample_lanes<const N: usize>(
        &self,
        uv: [[f32; 2]; N],
        filter: Filter,
        wrap: [Wrap; 2],
    ) -> [[f32; 3]; N];

    /// Linear RGB at `uv`. Texel centres sit at `(x + ½) / width`, so
    /// bilinear filtering returns a texel's own colour at its centre. A UV
    /// that is not finite, or a texture with fewer bytes than its size
    /// needs, samples black.
    #[inline]
    fn sample(&self, uv: [f32; 2], filter: Filter, wrap: [Wrap; 2]) -> [f32; 3] {
        self.sample_lanes([uv], filter, wrap)[0]
    }
}

impl Sampler for Texture {
    #[inline]
    fn sample_lanes<const N: usize>(
        &self,
        uv: [[f32; 2]; N],
        filter: Filter,
        wrap: [Wrap; 2],
    ) -> [[f32; 3]; N] {
        if !self.is_whole() {
            return [[0.0; 3]; N];
        }
        let t = srgb_to_linear_table();
        let srgb = &self.srgb[..];
        filtered(self.width, self.height, uv, filter, wrap, |k| {
            let px = &srgb[k * 3..k * 3 + 3];
            [t[px[0] as usize], t[px[1] as usize], t[px[2] as usize], 0.0]
        })
    }
}

impl Texture {
    /// The texels in linear light, for a renderer that samples this texture
    /// often enough to spend 16 bytes a texel on it (against the file's 3).
    pub fn linear(&self) -> LinearTexture {
        let t = srgb_to_linear_table();
        if !self.is_whole() {
            return LinearTexture {
                width: 0,
                height: 0,
                texels: Box::new([]),
            };
        }
        LinearTexture {
            width: self.width,
            height: self.height,
            texels: self
                .srgb
                .chunks_exact(3)
                .take(self.texel_count())
                .map(|px| [t[px[0] as usize], t[px[1] as usize], t[px[2] as usize], 0.0])
                .collect(),
        }
    }

    /// Number of texels.
    pub fn texel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Whether `srgb` holds every texel (a decoder's always does; a
    /// scene deserialised from elsewhere might not).
    fn is_whole(&self) -> bool {
        self.texel_count()
            .checked_mul(3)
            .is_some_and(|n| self.srgb.len() >= n)
    }
}

/// A [`Texture`] with its texels already in linear light, four floats
/// each (the fourth is 0): one texel is one 16-byte load and the filter
/// blends all channels in one vector, instead of three sRGB table lookups
/// per texel. It samples what the [`Texture`] gives, to the bit: the same
/// table values through the same arithmetic.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearTexture {
    width: u32,
    height: u32,
    texels: Box<[[f32; 4]]>,
}

impl Sampler for LinearTexture {
    #[inline]
    fn sample_lanes<const N: usize>(
        &self,
        uv: [[f32; 2]; N],
        filter: Filter,
        wrap: [Wrap; 2],
    ) -> [[f32; 3]; N] {
        let texels = &self.texels[..];
        filtered(self.width, self.height, uv, filter, wrap, |k| texels[k])
    }
}

/// The filter both texel stores share, at `N` points: `texel(k)` is the
/// linear RGB (and a fourth, ignored channel) of texel `k = y · width + x`.
/// Each lane's arithmetic is that of one point alone, so `N = 1` and
/// `N = 4` agree to the bit. A UV that is not finite samples black.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // lanes index several arrays together
fn filtered<const N: usize>(
    width: u32,
    height: u32,
    uv: [[f32; 2]; N],
    filter: Filter,
    wrap: [Wrap; 2],
    texel: impl Fn(usize) -> [f32; 4],
) -> [[f32; 3]; N] {
    let mut out = [[0.0f32; 3]; N];
    if width == 0 || height == 0 {
        return out;
    }
    // Plain loops over the lanes, not `array::map`: those closures are not
    // always inlined, and a call per lane costs more than its arithmetic.
    let mut finite = [false; N];
    let (mut fx, mut fy) = ([0.0f32; N], [0.0f32; N]);
    for l in 0..N {
        // Texel space; a lane that is not finite reads texel 0 and is dropped.
        finite[l] = uv[l][0].is_finite() && uv[l][1].is_finite();
        if finite[l] {
            (fx[l], fy[l]) = (uv[l][0] * width as f32, uv[l][1] * height as f32);
        }
    }
    let w = width as usize;
    match filter {
        Filter::Nearest => {
            let (mut x, mut y) = ([0i64; N], [0i64; N]);
            for l in 0..N {
                (x[l], y[l]) = (floor_split(fx[l]).0, floor_split(fy[l]).0);
            }
            let (xs, ys) = (wrap[0].fold_lanes(x, width), wrap[1].fold_lanes(y, height));
            for l in 0..N {
                let c = texel(ys[l] * w + xs[l]);
                if finite[l] {
                    out[l] = [c[0], c[1], c[2]];
                }
            }
        }
        Filter::Bilinear => {
            let (mut x, mut y) = ([0i64; N], [0i64; N]);
            let (mut ax, mut ay) = ([0.0f32; N], [0.0f32; N]);
            for l in 0..N {
                (x[l], ax[l]) = floor_split(fx[l] - 0.5);
                (y[l], ay[l]) = floor_split(fy[l] - 0.5);
            }
            let xs = wrap[0].fold_pair_lanes(x, width);
            let ys = wrap[1].fold_pair_lanes(y, height);
            for l in 0..N {
                let (xs, ys, ax, ay) = (xs[l], ys[l], ax[l], ay[l]);
                let (a, b) = (texel(ys[0] * w + xs[0]), texel(ys[0] * w + xs[1]));
                let (c, d) = (texel(ys[1] * w + xs[0]), texel(ys[1] * w + xs[1]));
                let mut mix = [0.0f32; 4];
                for k in 0..4 {
                    let top = a[k] + (b[k] - a[k]) * ax;
                    let bottom = c[k] + (d[k] - c[k]) * ax;
                    mix[k] = top + (bottom - top) * ay;
                }
                if finite[l] {
                    out[l] = [mix[0], mix[1], mix[2]];
                }
            }
        }
    }
    out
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

    #[test]
    fn floor_split_is_f32_floor() {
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
        for x in xs.into_iter().filter(|x: &f32| x.is_finite()) {
            let (i, frac) = floor_split(x);
            assert_eq!(i, x.floor() as i64, "{x:e}");
            assert_eq!(frac, x - x.floor(), "{x:e}"); // (a zero's sign may differ)
        }
    }

    /// 2 × 2: black, white / red, 50 % grey (sRGB 188 ≈ linear 0.5).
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
    fn linear_texels_sample_to_the_bit_what_the_srgb_bytes_give() {
        let mut r = 0x2545_f491u32;
        let mut next = move || {
            r ^= r << 13;
            r ^= r >> 17;
            r ^= r << 5;
            r
        };
        for (w, h) in [(1, 1), (2, 2), (3, 5), (16, 8), (7, 64)] {
            let srgb: Vec<u8> = (0..w * h * 3).map(|_| next() as u8).collect();
            let t = Texture {
                name: "noise".into(),
                width: w,
                height: h,
                srgb: srgb.into(),
            };
            let lin = t.linear();
            for _ in 0..2000 {
                let uv = [next(), next()].map(|x| (x as f32 / u32::MAX as f32) * 6.0 - 3.0);
                for filter in [Filter::Nearest, Filter::Bilinear] {
                    for wrap in [Wrap::Repeat, Wrap::Clamp, Wrap::Mirror] {
                        let wrap = [wrap, Wrap::Repeat];
                        let (a, b) = (t.sample(uv, filter, wrap), lin.sample(uv, filter, wrap));
                        assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits), "{w}x{h} {uv:?}");
                        // Four at once, the others beside it anywhere.
                        let mut uvs = [[0.5, 0.5], [-1.3, 2.2], [f32::NAN, 0.1], [9.0, -7.7]];
                        uvs[(next() % 4) as usize] = uv;
                        let (four, lin_four) = (
                            t.sample_lanes(uvs, filter, wrap),
                            lin.sample_lanes(uvs, filter, wrap),
                        );
                        for l in 0..4 {
                            let one = t.sample(uvs[l], filter, wrap).map(f32::to_bits);
                            assert_eq!(four[l].map(f32::to_bits), one, "{w}x{h} {uvs:?}");
                            assert_eq!(lin_four[l].map(f32::to_bits), one, "{w}x{h} {uvs:?}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn a_texture_short_of_bytes_samples_black() {
        let mut t = checker();
        t.srgb = vec![255; 11].into(); // 2 × 2 needs 12
        assert_eq!(
            t.sample([0.1, 0.1], Filter::Nearest, [Wrap::Repeat; 2]),
            [0.0; 3]
        );
        let lin = t.linear();
        assert_eq!(
            lin.sample([0.1, 0.1], Filter::Bilinear, [Wrap::Clamp; 2]),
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
