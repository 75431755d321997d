//! One view and how it is shaded: the camera's settings and pinhole
//! geometry ([`CameraSpec`], [`camera_frame`]), the [`Frame`] of RGB,
//! depth and semantic images, and the shading of the surface each pixel
//! sees, a row at a time ([`shade_frame`], [`Row`]). A renderer (the ray
//! caster in [`crate::camera`], the rasteriser in [`crate::raster`]) only
//! finds that surface; everything it hands to a [`Row`] is shaded here.
//!
//! Camera axes are OpenCV's (x right, y down, z forward). Ray directions are
//! built with a z component of 1, so the ray parameter of a hit *is* the
//! z-depth along the optical axis (what Habitat's depth sensor reports).
//! RGB is shaded from per-class albedo with a per-object tint, a procedural
//! surface texture and two lights, so it is informative without being a copy
//! of the labels (porcelain, wood and fabric classes share colours).

use crate::bvh::Facet;
use crate::world::World;
use mast_msgs::mpcat40 as c;
use mast_msgs::{CameraInfo, Pose};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Camera settings (the `[sim.camera]` config section).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    /// Image width, pixels. Default 128.
    pub width: u32,
    /// Image height, pixels. Default 128.
    pub height: u32,
    /// Horizontal field of view, degrees. Default 90 (Habitat PointNav).
    pub hfov_deg: f32,
    /// Optical centre above the agent's base, metres. Default 1.25.
    pub mount_height: f32,
    /// Depth is clipped to this, metres. Default 10.
    pub max_depth: f32,
    /// How visibility is found: `"rays"` (one ray per pixel through the
    /// tree), `"raster"` (the triangles drawn into a depth buffer, then
    /// the exact hit per pixel; the same images but at edges, see
    /// docs/sim.md "Cameras") or `"auto"`, the default: raster for worlds
    /// with triangles (scene files, where it is the faster: docs/sim.md,
    /// "Cameras", has the figures), rays for
    /// generated houses (boxes, where recordings replay against it).
    pub renderer: Renderer,
}

/// See [`CameraSpec::renderer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Renderer {
    #[default]
    Auto,
    Rays,
    Raster,
}

impl Default for CameraSpec {
    fn default() -> Self {
        CameraSpec {
            width: 128,
            height: 128,
            hfov_deg: 90.0,
            mount_height: 1.25,
            max_depth: 10.0,
            renderer: Renderer::Auto,
        }
    }
}

impl CameraSpec {
    /// A square camera of `size` pixels with the other defaults.
    pub fn square(size: u32) -> Self {
        CameraSpec {
            width: size,
            height: size,
            ..Default::default()
        }
    }

    /// Pinhole intrinsics: square pixels, principal point at the centre.
    pub fn info(&self) -> CameraInfo {
        let fx = self.width as f32 / 2.0 / (self.hfov_deg.to_radians() / 2.0).tan();
        CameraInfo {
            width: self.width,
            height: self.height,
            fx,
            fy: fx,
            cx: self.width as f32 / 2.0,
            cy: self.height as f32 / 2.0,
            mount_height: self.mount_height,
            max_depth: self.max_depth,
        }
    }

    /// Checks the settings; the message names the bad key.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=4096).contains(&self.width) || !(1..=4096).contains(&self.height) {
            return Err(format!(
                "sim.camera.width/height must be in 1..=4096, got {}x{}",
                self.width, self.height
            ));
        }
        if !(self.hfov_deg > 1.0 && self.hfov_deg < 179.0) {
            return Err(format!(
                "sim.camera.hfov_deg must be in (1, 179), got {}",
                self.hfov_deg
            ));
        }
        if !(self.max_depth > 0.0 && self.max_depth.is_finite()) {
            return Err(format!(
                "sim.camera.max_depth must be > 0, got {}",
                self.max_depth
            ));
        }
        if !(self.mount_height >= 0.0 && self.mount_height.is_finite()) {
            return Err(format!(
                "sim.camera.mount_height must be >= 0, got {}",
                self.mount_height
            ));
        }
        Ok(())
    }
}

/// The camera's axes and centre in the world for an agent pose: `(centre,
/// right, down, forward)`.
pub fn camera_frame(pose: &Pose, mount_height: f32) -> ([f32; 3], [f32; 3], [f32; 3], [f32; 3]) {
    let (s, co) = pose.yaw.sin_cos();
    let centre = [
        pose.position[0],
        pose.position[1] + mount_height,
        pose.position[2],
    ];
    let forward = [-s, 0.0, -co];
    let right = [co, 0.0, -s];
    let down = [0.0, -1.0, 0.0];
    (centre, right, down, forward)
}

/// `camera_to_world` as a row-major 4×4 matrix (columns: the camera's x, y,
/// z axes and centre in world coordinates).
pub fn camera_to_world(pose: &Pose, mount_height: f32) -> [[f32; 4]; 4] {
    let (o, x, y, z) = camera_frame(pose, mount_height);
    [
        [x[0], y[0], z[0], o[0]],
        [x[1], y[1], z[1], o[1]],
        [x[2], y[2], z[2], o[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// One view: `[H, W, 3]` sRGB, `[H, W]` z-depth (m), `[H, W]` class ids.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    pub depth: Vec<f32>,
    pub semantic: Vec<u8>,
}

/// Rays are cast this far (in z-depth) so RGB and semantics see past the
/// depth clip, as a real camera does.
pub(crate) const FAR: f32 = 1000.0;

/// The frame whose rows `paint` fills, rows in parallel: for each pixel it
/// finds the surface its ray sees and hands it to [`Row::put`] (or a run
/// of pixels on one triangle to [`Row::put_span`]). Both renderers are
/// this with another way to find the surface.
pub(crate) fn shade_frame<P>(world: &World, spec: &CameraSpec, pose: &Pose, paint: P) -> Frame
where
    P: Fn(&mut Row<'_>) + Sync,
{
    let info = spec.info();
    let (w, h) = (spec.width as usize, spec.height as usize);
    let mut frame = Frame {
        width: spec.width,
        height: spec.height,
        rgb: vec![0; w * h * 3],
        depth: vec![0.0; w * h],
        semantic: vec![0; w * h],
    };
    let (o, right, down, fwd) = camera_frame(pose, spec.mount_height);
    // The columns' x in camera axes, once for all rows.
    let xs: Vec<f32> = (0..w)
        .map(|u| (u as f32 + 0.5 - info.cx) / info.fx)
        .collect();
    frame
        .rgb
        .par_chunks_mut(w * 3)
        .zip(frame.depth.par_chunks_mut(w))
        .zip(frame.semantic.par_chunks_mut(w))
        .enumerate()
        .for_each(|(v, ((rgb, depth), semantic))| {
            paint(&mut Row {
                world,
                max_depth: spec.max_depth,
                srgb: &SRGB,
                axes: [o, right, down, fwd],
                xs: &xs,
                v,
                y: (v as f32 + 0.5 - info.cy) / info.fy,
                rgb,
                depth,
                semantic,
                surface: Surface::NONE,
            })
        });
    frame
}

/// One image row being shaded: where its rays start and point, and its
/// pixels. A renderer finds what each pixel sees and puts it here.
pub(crate) struct Row<'a> {
    world: &'a World,
    max_depth: f32,
    srgb: &'static [u8; SRGB_STEPS],
    /// The camera's centre, right, down and forward axes.
    axes: [[f32; 3]; 4],
    xs: &'a [f32],
    /// The row's index and its y in camera axes.
    pub v: usize,
    y: f32,
    rgb: &'a mut [u8],
    depth: &'a mut [f32],
    semantic: &'a mut [u8],
    /// The object the last pixel saw.
    surface: Surface,
}

impl Row<'_> {
    pub(crate) fn width(&self) -> usize {
        self.xs.len()
    }

    /// Where every ray of the image starts.
    pub(crate) fn origin(&self) -> [f32; 3] {
        self.axes[0]
    }

    /// Pixel `u`'s ray direction, world axes, z component 1 in camera axes.
    #[inline]
    pub(crate) fn dir(&self, u: usize) -> [f32; 3] {
        let [_, right, down, fwd] = self.axes;
        let (x, y) = (self.xs[u], self.y);
        [
            right[0] * x + down[0] * y + fwd[0],
            right[1] * x + down[1] * y + fwd[1],
            right[2] * x + down[2] * y + fwd[2],
        ]
    }

    /// Writes pixel `u`, whose ray along `dir` found `hit`: depth, class
    /// and colour.
    #[inline]
    pub(crate) fn put(&mut self, u: usize, dir: [f32; 3], hit: Option<crate::world::Hit>) {
        let Some(hit) = hit else {
            self.depth[u] = self.max_depth;
            self.semantic[u] = c::VOID;
            self.rgb[u * 3..u * 3 + 3].fill(0);
            return;
        };
        self.meet(hit.object);
        let o = self.origin();
        let p = [
            o[0] + dir[0] * hit.t,
            o[1] + dir[1] * hit.t,
            o[2] + dir[2] * hit.t,
        ];
        let base = self.world.base_colour(&hit, p);
        let col = shade(&self.surface, base, p, hit.normal, dir, hit.t, self.srgb);
        self.depth[u] = hit.t.min(self.max_depth);
        self.semantic[u] = self.surface.class;
        self.rgb[u * 3..u * 3 + 3].copy_from_slice(&col);
    }

    /// Keeps `object`'s [`Surface`] for the pixels that see it.
    #[inline]
    fn meet(&mut self, object: u32) {
        if self.surface.object != object {
            self.surface = Surface::of(self.world.class_of(object), object);
        }
    }

    /// Writes pixels `us` of the row, which all see triangle `primitive`
    /// (`facet`, for this row's origin): what [`Row::put`] writes of each,
    /// to the bit, four pixels at a time. The per-triangle and per-object
    /// work is done once for the run, and the rest is the same arithmetic
    /// in four lanes, which the compiler turns into vector instructions.
    pub(crate) fn put_span(&mut self, us: std::ops::Range<usize>, primitive: u32, facet: &Facet) {
        const L: usize = 4;
        self.meet(facet.object);
        let s = self.surface;
        let grain = Grain::of(s.class);
        let files = self.world.has_file_colours();
        let o = self.origin();
        let mut u = us.start;
        while u < us.end {
            let m = (us.end - u).min(L);
            // Lanes past the run repeat its last pixel and are not written.
            let lane = |l: usize| u + l.min(m - 1);
            let dir: [[f32; 3]; L] = std::array::from_fn(|l| self.dir(lane(l)));
            // The hits, as `EyeRays::hit` finds them.
            let mut t = [0.0f32; L];
            let mut nn = [[0.0f32; 3]; L];
            let mut ok = true;
            for l in 0..L {
                let hit;
                (t[l], nn[l], hit) = facet.solve(dir[l]);
                ok &= hit;
            }
            if !ok {
                // A grazing or degenerate ray among them: one at a time.
                let mut rays = self.world.eye_rays(o);
                for k in u..u + m {
                    let d = self.dir(k);
                    self.put(k, d, rays.hit(primitive, d));
                }
                u += m;
                continue;
            }
            let p: [[f32; 3]; L] = std::array::from_fn(|l| {
                [
                    o[0] + dir[l][0] * t[l],
                    o[1] + dir[l][1] * t[l],
                    o[2] + dir[l][2] * t[l],
                ]
            });
            // Albedo (× tint) and texture, per lane: the class material,
            // or the scene file's colour.
            // (The procedural grain only where no file colour replaces it.)
            let (base, tex) = match files.then(|| self.world.file_colours(primitive, p)) {
                Some(Some(c)) => (c, [1.0f32; L]),
                _ => ([s.base_tint; L], std::array::from_fn(|l| grain.at(p[l]))),
            };
            let mut light = [1.0f32; L];
            if !s.emissive {
                for l in 0..L {
                    light[l] = lighting(nn[l], dir[l], t[l]);
                }
            }
            for l in 0..m {
                let k = u + l;
                let col = to_srgb(base[l], tex[l], light[l], self.srgb);
                self.depth[k] = t[l].min(self.max_depth);
                self.semantic[k] = s.class;
                self.rgb[k * 3..k * 3 + 3].copy_from_slice(&col);
            }
            u += m;
        }
    }
}

/// What shading needs of an object, apart from the point on it: worked
/// out once for each run of pixels that see the same object.
#[derive(Debug, Clone, Copy)]
struct Surface {
    /// `u32::MAX`: none yet.
    object: u32,
    class: u8,
    /// The class material's albedo × the object's tint, per channel.
    base_tint: [f32; 3],
    /// Lamps and windows: lit by themselves.
    emissive: bool,
}

impl Surface {
    const NONE: Surface = Surface {
        object: u32::MAX,
        class: c::VOID,
        base_tint: [0.0; 3],
        emissive: false,
    };

    fn of(class: u8, object: u32) -> Surface {
        let base = albedo(class);
        let tint = tint(class, object);
        Surface {
            object,
            class,
            base_tint: [0, 1, 2].map(|k| base[k] * tint[k]),
            emissive: matches!(class, c::LIGHTING | c::WINDOW),
        }
    }
}

/// Linear-light albedo of a class: what the surface is made of, not its
/// label colour. Several classes share a material on purpose.
fn albedo(class: u8) -> [f32; 3] {
    const WOOD: [f32; 3] = [0.42, 0.27, 0.15];
    const LIGHT_WOOD: [f32; 3] = [0.62, 0.46, 0.30];
    const PORCELAIN: [f32; 3] = [0.86, 0.86, 0.84];
    const PAINT: [f32; 3] = [0.78, 0.76, 0.70];
    const FABRIC: [f32; 3] = [0.45, 0.42, 0.50];
    const METAL: [f32; 3] = [0.70, 0.71, 0.73];
    match class {
        c::WALL => PAINT,
        c::FLOOR => LIGHT_WOOD,
        c::CEILING => [0.88, 0.88, 0.86],
        c::CHAIR | c::TABLE | c::CHEST_OF_DRAWERS | c::SHELVING | c::STOOL => WOOD,
        c::DOOR => [0.55, 0.40, 0.26],
        c::CABINET | c::COUNTER => [0.60, 0.58, 0.54],
        c::PICTURE => [0.55, 0.35, 0.30],
        c::CUSHION | c::SOFA | c::CURTAIN | c::TOWEL | c::CLOTHES | c::SEATING => FABRIC,
        c::BED => [0.80, 0.78, 0.74],
        c::WINDOW => [0.75, 0.85, 0.95],
        c::PLANT => [0.20, 0.42, 0.16],
        c::SINK | c::TOILET | c::BATHTUB | c::SHOWER => PORCELAIN,
        c::MIRROR => [0.72, 0.76, 0.80],
        c::TV_MONITOR => [0.05, 0.05, 0.06],
        c::APPLIANCES => METAL,
        c::LIGHTING => [1.0, 0.96, 0.86],
        c::STAIRS | c::RAILING | c::BEAM | c::COLUMN => LIGHT_WOOD,
        _ => [0.5, 0.5, 0.5],
    }
}

/// 32-bit integer hash (for tints and textures).
#[inline(always)]
fn hash(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^ (x >> 16)
}

#[inline(always)]
fn cell_noise(p: [f32; 3], freq: f32, seed: u32) -> f32 {
    let q = p.map(|v| floor_i32(v * freq) as u32);
    let h = hash(q[0] ^ hash(q[1] ^ hash(q[2] ^ seed)));
    unit_of(h & 0xffff)
}

/// `h as f32 / 65535.0` for `h` in `0..=0xffff`, to the bit (a test checks
/// all of them), by a multiply in f64 instead of a division.
#[inline]
fn unit_of(h: u32) -> f32 {
    (h as f64 * (1.0 / 65535.0)) as f32
}

/// `x.floor() as i32`, the same for every `x` (NaN and out of range
/// included), without the call to libm's `floorf` that `f32::floor`
/// becomes on the baseline x86-64 target (no SSE4.1 `roundss`). Not
/// built on `mast_scene`'s f32 `floor`: going back and forth through f32
/// costs instructions on every pixel of the rasteriser's shading
/// (docs/sim.md, "Cameras", has callgrind's counts).
#[inline]
pub(crate) fn floor_i32(x: f32) -> i32 {
    let i = x as i32; // toward zero, saturating; NaN is 0
    if (i as f32) > x {
        i.saturating_sub(1)
    } else {
        i
    }
}

/// Shades one hit: albedo × tint × texture × lighting, then sRGB (through
/// `srgb`, the [`SRGB`] table). With a base colour from the scene file
/// (`file`), that is the albedo, untinted and without the procedural
/// texture.
#[inline(always)]
fn shade(
    surface: &Surface,
    file: Option<[f32; 3]>,
    p: [f32; 3],
    n: [f32; 3],
    dir: [f32; 3],
    t: f32,
    srgb: &[u8; SRGB_STEPS],
) -> [u8; 3] {
    let (base_tint, texture) = match file {
        Some(colour) => (colour, 1.0),
        None => (surface.base_tint, Grain::of(surface.class).at(p)),
    };
    let light = if surface.emissive {
        1.0
    } else {
        lighting(n, dir, t)
    };
    to_srgb(base_tint, texture, light, srgb)
}

/// The light on a surface of normal `n` (facing the camera) seen along
/// `dir` at ray parameter `t`: ambient, a key light from above and a head
/// light, dimmed with distance.
#[inline(always)]
fn lighting(n: [f32; 3], dir: [f32; 3], t: f32) -> f32 {
    const KEY: [f32; 3] = [0.371, 0.743, 0.557];
    let len = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
    let head = -(n[0] * dir[0] + n[1] * dir[1] + n[2] * dir[2]) / len;
    let key = (n[0] * KEY[0] + n[1] * KEY[1] + n[2] * KEY[2]).max(0.0);
    (0.30 + 0.45 * key + 0.35 * head.max(0.0)) / (1.0 + 0.04 * t)
}

/// `base × texture × light` per channel, clamped, through the sRGB table.
#[inline(always)]
fn to_srgb(base: [f32; 3], texture: f32, light: f32, srgb: &[u8; SRGB_STEPS]) -> [u8; 3] {
    let mut out = [0u8; 3];
    for k in 0..3 {
        let lin = (base[k] * texture * light).clamp(0.0, 1.0);
        // In 0..SRGB_STEPS (NaN gives 0); `as i32` converts in one step.
        let i = (lin * (SRGB_STEPS - 1) as f32 + 0.5) as i32 as usize;
        out[k] = srgb[i.min(SRGB_STEPS - 1)];
    }
    out
}

/// An object's tint: each channel scaled by 0.85–1.15 from a hash of the
/// object and its class, so that two chairs are not the same brown.
#[inline]
fn tint(class: u8, object: u32) -> [f32; 3] {
    let th = hash(object.wrapping_mul(2654435761).wrapping_add(class as u32));
    [0, 8, 16].map(|s| 0.85 + 0.3 * ((th >> s) & 0xff) as f32 / 255.0)
}

/// A class material's procedural surface texture: a brightness factor
/// around 1, `base + amp × noise`, the noise constant over cells of
/// `1/freq` metres of the point scaled by `scale` in x and y.
#[derive(Debug, Clone, Copy)]
struct Grain {
    scale: [f32; 2],
    freq: f32,
    seed: u32,
    base: f32,
    amp: f32,
}

impl Grain {
    fn of(class: u8) -> Grain {
        let g = |scale, freq, seed, base, amp| Grain {
            scale,
            freq,
            seed,
            base,
            amp,
        };
        match class {
            // Planks along x, each with its own shade.
            c::FLOOR => g([0.25, 0.0], 6.7, 11, 0.8, 0.35),
            c::TABLE | c::CHAIR | c::DOOR | c::CHEST_OF_DRAWERS | c::SHELVING => {
                g([1.0, 8.0], 3.0, 5, 0.85, 0.25)
            }
            c::SOFA | c::CUSHION | c::CURTAIN | c::TOWEL | c::BED => {
                g([1.0, 1.0], 40.0, 7, 0.85, 0.3)
            }
            c::WALL | c::CEILING => g([1.0, 1.0], 2.0, 3, 0.93, 0.1),
            _ => g([1.0, 1.0], 10.0, 13, 0.92, 0.16),
        }
    }

    /// The factor at `p`.
    #[inline(always)]
    fn at(&self, p: [f32; 3]) -> f32 {
        let q = [p[0] * self.scale[0], p[1] * self.scale[1], p[2]];
        self.base + self.amp * cell_noise(q, self.freq, self.seed)
    }
}

/// Entries of the linear-to-sRGB table: fine enough that neighbouring
/// entries differ by at most one 8-bit level.
const SRGB_STEPS: usize = 4096;

/// Linear light in `[0, 1]` (in `SRGB_STEPS` steps) to 8-bit gamma 2.2.
static SRGB: std::sync::LazyLock<[u8; SRGB_STEPS]> = std::sync::LazyLock::new(|| {
    let mut t = [0u8; SRGB_STEPS];
    for (i, v) in t.iter_mut().enumerate() {
        let lin = i as f32 / (SRGB_STEPS - 1) as f32;
        *v = (lin.powf(1.0 / 2.2) * 255.0 + 0.5) as u8;
    }
    t
});

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_of_is_the_division_for_every_16_bit_value() {
        for h in 0..=0xffffu32 {
            assert_eq!(unit_of(h).to_bits(), (h as f32 / 65535.0).to_bits(), "{h}");
        }
    }

    #[test]
    fn floor_i32_is_floor_then_cast() {
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.5,
            -2.5,
            1e-30,
            -1e-30,
            8388607.5,
            -8388607.5,
            2147483520.0,
            2147483648.0,
            -2147483648.0,
            -2147483904.0,
            3e9,
            -3e9,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
        ];
        let mut r = 0x1234_5678u32;
        for _ in 0..100_000 {
            r = hash(r);
            xs.push(f32::from_bits(r));
        }
        for x in xs {
            assert_eq!(floor_i32(x), x.floor() as i32, "{x:e}");
        }
    }
}
