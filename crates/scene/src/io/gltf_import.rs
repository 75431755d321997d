//! glTF / GLB import: buffers from the GLB `BIN` chunk, from files beside
//! the `.gltf` or from base64 `data:` URIs; the node hierarchy walked from
//! the default scene with its transforms composed; one labelled mesh object
//! per triangle primitive.
//!
//! A buffer file must lie inside the scene file's folder (its URI relative,
//! and no `..` climbing out of the folder), and at most `byteLength` bytes
//! of it are read, up to [`MAX_BUFFER_BYTES`]: a scene from a dataset
//! cannot make the sim read arbitrary files or exhaust memory.

use std::io::Read;
use std::path::{Component, Path, PathBuf};

/// The most bytes one glTF buffer may declare (1 GiB; an HM3D scene's GLB,
/// textures included, is a few hundred MB at most).
const MAX_BUFFER_BYTES: usize = 1 << 30;

use super::class_names::class_of_names;
use super::{LoadReport, SceneFileError};
use crate::{BaseColour, Filter, ObjectShape, SceneObject, Texture, TextureMap, Wrap};

/// The objects of a `.glb` / `.gltf` file (see
/// [`load_scene_with_report`](super::load_scene_with_report)).
pub(super) fn load_gltf(
    path: &Path,
    bytes: &[u8],
    report: &mut LoadReport,
) -> Result<(Vec<SceneObject>, Vec<Texture>), SceneFileError> {
    // The gltf crate (1.4.1) panics on some documents it should refuse,
    // e.g. a primitive attribute naming an accessor that does not exist
    // (gltf-json's mesh validation indexes without a check): found by
    // mutation fuzzing. A bad file must be an error, not a crash.
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        read_gltf(path, bytes, report)
    }))
    .unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown".into());
        Err(SceneFileError::Gltf {
            path: path.to_owned(),
            msg: format!("the glTF reader failed on this file ({why})"),
        })
    })
}

/// A column-major 4×4 matrix (`m[column][row]`), as glTF writes them.
type Mat4 = [[f64; 4]; 4];

const IDENTITY: Mat4 = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

fn mat_mul(a: &Mat4, b: &Mat4) -> Mat4 {
    let mut out = [[0.0; 4]; 4];
    for (c, col) in out.iter_mut().enumerate() {
        for (r, cell) in col.iter_mut().enumerate() {
            *cell = (0..4).map(|k| a[k][r] * b[c][k]).sum();
        }
    }
    out
}

fn transform_point(m: &Mat4, p: [f32; 3]) -> [f32; 3] {
    let [x, y, z] = p.map(|c| c as f64);
    [0, 1, 2].map(|r| (m[0][r] * x + m[1][r] * y + m[2][r] * z + m[3][r]) as f32)
}

fn det3(m: &Mat4) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[2][1] * m[1][2])
        - m[1][0] * (m[0][1] * m[2][2] - m[2][1] * m[0][2])
        + m[2][0] * (m[0][1] * m[1][2] - m[1][1] * m[0][2])
}

fn read_gltf(
    path: &Path,
    bytes: &[u8],
    report: &mut LoadReport,
) -> Result<(Vec<SceneObject>, Vec<Texture>), SceneFileError> {
    let gltf_err = |msg: String| SceneFileError::Gltf {
        path: path.to_owned(),
        msg,
    };
    // Node, mesh and material names come with the typed document (the gltf
    // crate's `names` feature).
    let gltf = gltf::Gltf::from_slice(bytes).map_err(|e| {
        if mentions_basisu(bytes) {
            gltf_err(format!(
                "{KTX2_UNSUPPORTED} (the file requires KHR_texture_basisu; {e})"
            ))
        } else {
            gltf_err(e.to_string())
        }
    })?;
    let doc = &gltf.document;

    // Resolve every buffer up front. This stays hand-written (with
    // `base64_decode` and `percent_decode` below) rather than using the gltf
    // crate's `import` feature (`gltf::import_buffers`), which would weaken
    // what this loader guarantees (gltf 1.4.1, `src/import.rs`):
    // * `file:` URIs there read any absolute path; here they are refused;
    // * a `%XX` escape decoding to invalid UTF-8 there panics
    //   (`urlencoding::decode(uri).unwrap()`); here it is decoded lossily and
    //   the read fails with an error naming the file;
    // * a `data:` URI without `;base64,` is there decoded as base64 anyway;
    //   here it is an error;
    // * its read errors name neither the buffer nor the file, and `import`
    //   also brings in the `image` crate's decoders for textures never read.
    let base = path.parent().unwrap_or(Path::new("."));
    let mut buffers: Vec<Vec<u8>> = Vec::new();
    for buffer in doc.buffers() {
        let i = buffer.index();
        let data = match buffer.source() {
            gltf::buffer::Source::Bin => gltf
                .blob
                .clone()
                .ok_or_else(|| gltf_err(format!("buffer {i} refers to a missing GLB BIN chunk")))?,
            gltf::buffer::Source::Uri(uri) => {
                if let Some(rest) = uri.strip_prefix("data:") {
                    let (_, payload) = rest.split_once(";base64,").ok_or_else(|| {
                        gltf_err(format!("buffer {i}: only base64 data: URIs are supported"))
                    })?;
                    base64_decode(payload)
                        .map_err(|e| gltf_err(format!("buffer {i}: bad base64 data URI: {e}")))?
                } else if uri.contains("://") {
                    return Err(gltf_err(format!(
                        "buffer {i}: remote URI {uri:?} is not supported"
                    )));
                } else {
                    if buffer.length() > MAX_BUFFER_BYTES {
                        return Err(gltf_err(format!(
                            "buffer {i} declares byteLength {}, more than the {MAX_BUFFER_BYTES} bytes allowed",
                            buffer.length()
                        )));
                    }
                    let rel = percent_decode(uri);
                    let file = inside(base, &rel).ok_or_else(|| {
                        gltf_err(format!(
                            "buffer {i}: URI {uri:?} points outside the scene's folder {}",
                            base.display()
                        ))
                    })?;
                    let cannot = |e: std::io::Error| {
                        gltf_err(format!("buffer {i}: cannot read {}: {e}", file.display()))
                    };
                    let mut data = Vec::new();
                    std::fs::File::open(&file)
                        .map_err(cannot)?
                        .take(buffer.length() as u64)
                        .read_to_end(&mut data)
                        .map_err(cannot)?;
                    data
                }
            }
        };
        if data.len() < buffer.length() {
            return Err(gltf_err(format!(
                "buffer {i} holds {} bytes but declares byteLength {}",
                data.len(),
                buffer.length()
            )));
        }
        buffers.push(data);
    }

    // The roots to walk.
    let roots: Vec<usize> = match doc.default_scene().or_else(|| doc.scenes().next()) {
        Some(scene) => scene.nodes().map(|n| n.index()).collect(),
        None => {
            let mut is_child = vec![false; doc.nodes().len()];
            for n in doc.nodes() {
                for c in n.children() {
                    is_child[c.index()] = true;
                }
            }
            (0..is_child.len()).filter(|&i| !is_child[i]).collect()
        }
    };

    let nodes: Vec<gltf::Node> = doc.nodes().collect();
    let mut objects = Vec::new();
    let mut images = Images {
        base,
        buffers: &buffers,
        textures: Vec::new(),
        of_image: std::collections::HashMap::new(),
    };
    let mut on_path = vec![false; nodes.len()];
    // Depth-first walk with an explicit stack; `None` marks leaving a node.
    let mut stack: Vec<(Option<usize>, Mat4)> = Vec::new();
    for &r in roots.iter().rev() {
        stack.push((Some(r), IDENTITY));
    }
    let mut path_stack: Vec<usize> = Vec::new();
    while let Some((entry, parent)) = stack.pop() {
        let Some(ni) = entry else {
            if let Some(left) = path_stack.pop() {
                on_path[left] = false;
            }
            continue;
        };
        if on_path[ni] {
            return Err(gltf_err(format!(
                "the node hierarchy has a cycle through node {ni}"
            )));
        }
        on_path[ni] = true;
        path_stack.push(ni);
        let node = &nodes[ni];
        let local = node.transform().matrix().map(|c| c.map(|x| x as f64));
        let world = if local == IDENTITY {
            parent
        } else if parent == IDENTITY {
            local
        } else {
            mat_mul(&parent, &local)
        };
        stack.push((None, IDENTITY));
        for child in node.children().collect::<Vec<_>>().into_iter().rev() {
            stack.push((Some(child.index()), world));
        }
        if let Some(mesh) = node.mesh() {
            load_gltf_mesh(
                path,
                node.name(),
                ni,
                &mesh,
                &world,
                &buffers,
                &mut images,
                report,
                &mut objects,
            )?;
        }
    }
    Ok((objects, images.textures))
}

#[allow(clippy::too_many_arguments)]
fn load_gltf_mesh(
    path: &Path,
    node_name: Option<&str>,
    node_index: usize,
    mesh: &gltf::Mesh,
    world: &Mat4,
    buffers: &[Vec<u8>],
    images: &mut Images,
    report: &mut LoadReport,
    objects: &mut Vec<SceneObject>,
) -> Result<(), SceneFileError> {
    let mesh_name = mesh.name();
    let flip = det3(world) < 0.0;
    let is_identity = *world == IDENTITY;
    for prim in mesh.primitives() {
        let label = format!(
            "node {:?} (#{node_index}), mesh {:?} (#{}), primitive {}",
            node_name.unwrap_or(""),
            mesh_name.unwrap_or(""),
            mesh.index(),
            prim.index()
        );
        let bad = |msg: String| SceneFileError::BadGeometry {
            path: path.to_owned(),
            msg: format!("{label}: {msg}"),
        };
        use gltf::mesh::Mode;
        let mode = prim.mode();
        if !matches!(
            mode,
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        ) {
            report.skipped_non_triangle += 1;
            continue;
        }
        let reader = prim.reader(|b| buffers.get(b.index()).map(Vec::as_slice));
        let positions: Vec<[f32; 3]> = reader
            .read_positions()
            .ok_or_else(|| bad("POSITION is missing or its data is out of the buffer".into()))?
            .collect();
        let indices: Vec<u32> = match prim.indices() {
            Some(_) => reader
                .read_indices()
                .ok_or_else(|| bad("the index data is out of the buffer".into()))?
                .into_u32()
                .collect(),
            None => (0..positions.len() as u32).collect(),
        };
        if let Some(&k) = indices.iter().find(|&&k| k as usize >= positions.len()) {
            return Err(bad(format!(
                "index {k} out of range ({} vertices)",
                positions.len()
            )));
        }
        let mut tris: Vec<[u32; 3]> = match mode {
            Mode::Triangles => {
                if indices.len() % 3 != 0 {
                    return Err(bad(format!(
                        "{} indices is not a multiple of 3",
                        indices.len()
                    )));
                }
                indices
                    .chunks_exact(3)
                    .map(|t| [t[0], t[1], t[2]])
                    .collect()
            }
            Mode::TriangleStrip => (0..indices.len().saturating_sub(2))
                .map(|i| {
                    let (a, b, c) = (indices[i], indices[i + 1], indices[i + 2]);
                    if i % 2 == 0 {
                        [a, b, c]
                    } else {
                        [b, a, c]
                    }
                })
                .collect(),
            _ => (1..indices.len().saturating_sub(1))
                .map(|i| [indices[0], indices[i], indices[i + 1]])
                .collect(),
        };
        if flip {
            for t in &mut tris {
                t.swap(1, 2);
            }
        }
        if tris.is_empty() {
            report.skipped_empty += 1;
            continue;
        }

        // Keep only the used vertices, in order of first use, transformed.
        let mut remap = vec![u32::MAX; positions.len()];
        let mut vertices = Vec::new();
        // The file's index of each kept vertex, for its other attributes.
        let mut order: Vec<u32> = Vec::new();
        for t in &mut tris {
            for k in t.iter_mut() {
                let slot = &mut remap[*k as usize];
                if *slot == u32::MAX {
                    let p = positions[*k as usize];
                    if p.iter().any(|c| !c.is_finite()) {
                        return Err(bad(format!("vertex {k} has a non-finite coordinate {p:?}")));
                    }
                    let q = if is_identity {
                        p
                    } else {
                        transform_point(world, p)
                    };
                    if q.iter().any(|c| !c.is_finite()) {
                        return Err(bad(format!(
                            "vertex {k} is not finite after the node transform"
                        )));
                    }
                    *slot = vertices.len() as u32;
                    vertices.push(q);
                    order.push(*k);
                }
                *k = *slot;
            }
        }

        let mut tried: Vec<String> = Vec::new();
        tried.extend(node_name.map(str::to_owned));
        tried.extend(mesh_name.map(str::to_owned));
        // The default material (no `material` index) has no name.
        tried.extend(prim.material().name().map(str::to_owned));
        let class = class_of_names(&tried);
        let colour =
            base_colour(&prim, &reader, positions.len(), &order, images).map_err(|e| match e {
                ColourError::Geometry(msg) => bad(msg),
                ColourError::File(msg) => SceneFileError::Gltf {
                    path: path.to_owned(),
                    msg: format!("{label}: {msg}"),
                },
            })?;
        report.add_object(objects.len(), class, tris.len(), &tried);
        objects.push(SceneObject {
            class,
            shape: ObjectShape::Mesh {
                vertices,
                triangles: tris,
            },
            colour,
        });
    }
    Ok(())
}

/// What the KTX2 error says, wherever it is found.
const KTX2_UNSUPPORTED: &str = "KTX2/Basis Universal textures are not supported; \
    convert them to PNG or JPEG (e.g. `gltf-transform png IN OUT`) or use the scene's \
    JPEG-textured variant";

/// The first bytes of a KTX2 file.
const KTX2_MAGIC: [u8; 12] = [
    0xAB, b'K', b'T', b'X', b' ', b'2', b'0', 0xBB, b'\r', b'\n', 0x1A, b'\n',
];

/// Whether the file's JSON names the Basis texture extension (only looked
/// at once the gltf crate has refused the file).
fn mentions_basisu(bytes: &[u8]) -> bool {
    let needle = b"KHR_texture_basisu";
    let has = |json: &[u8]| json.windows(needle.len()).any(|w| w == needle);
    match gltf::Glb::from_slice(bytes) {
        Ok(glb) => has(&glb.json),
        Err(_) => has(bytes),
    }
}

/// The textures decoded so far: each glTF image once, however many
/// primitives use it.
struct Images<'a> {
    /// The scene file's folder (image URIs are confined to it, as buffers).
    base: &'a Path,
    buffers: &'a [Vec<u8>],
    textures: Vec<Texture>,
    of_image: std::collections::HashMap<usize, u32>,
}

impl Images<'_> {
    /// The scene texture of glTF image `image`, decoded on first use.
    fn texture(&mut self, image: &gltf::Image) -> Result<u32, String> {
        if let Some(&k) = self.of_image.get(&image.index()) {
            return Ok(k);
        }
        let i = image.index();
        let buffers = self.buffers;
        let (bytes, name, ktx2): (std::borrow::Cow<[u8]>, String, bool) = match image.source() {
            gltf::image::Source::View { view, mime_type } => {
                let buffer = &buffers[view.buffer().index()];
                let bytes = buffer
                    .get(view.offset()..view.offset() + view.length())
                    .ok_or_else(|| format!("image {i}: its bufferView is outside its buffer"))?;
                let name = image
                    .name()
                    .map_or_else(|| format!("image {i}"), str::to_owned);
                (bytes.into(), name, mime_type == "image/ktx2")
            }
            gltf::image::Source::Uri { uri, mime_type } => {
                let ktx2 = mime_type == Some("image/ktx2") || uri.ends_with(".ktx2");
                if ktx2 {
                    return Err(format!("image {i} ({uri:?}): {KTX2_UNSUPPORTED}"));
                }
                let bytes = if let Some(rest) = uri.strip_prefix("data:") {
                    let (_, payload) = rest.split_once(";base64,").ok_or_else(|| {
                        format!("image {i}: only base64 data: URIs are supported")
                    })?;
                    base64_decode(payload)
                        .map_err(|e| format!("image {i}: bad base64 data URI: {e}"))?
                } else if uri.contains("://") {
                    return Err(format!("image {i}: remote URI {uri:?} is not supported"));
                } else {
                    let file = inside(self.base, &percent_decode(uri)).ok_or_else(|| {
                        format!(
                            "image {i}: URI {uri:?} points outside the scene's folder {}",
                            self.base.display()
                        )
                    })?;
                    let cannot = |e: std::io::Error| {
                        format!("image {i}: cannot read {}: {e}", file.display())
                    };
                    let mut data = Vec::new();
                    std::fs::File::open(&file)
                        .map_err(cannot)?
                        .take(MAX_BUFFER_BYTES as u64 + 1)
                        .read_to_end(&mut data)
                        .map_err(cannot)?;
                    if data.len() > MAX_BUFFER_BYTES {
                        return Err(format!(
                            "image {i}: {} is larger than {MAX_BUFFER_BYTES} bytes",
                            file.display()
                        ));
                    }
                    data
                };
                let short = uri.get(..uri.len().min(64)).unwrap_or("data URI");
                (bytes.into(), short.to_owned(), false)
            }
        };
        if ktx2 || bytes.starts_with(&KTX2_MAGIC) {
            return Err(format!("image {i} ({name}): {KTX2_UNSUPPORTED}"));
        }
        let decoded = image::load_from_memory(&bytes)
            .map_err(|e| format!("image {i} ({name}): cannot decode it as PNG or JPEG: {e}"))?
            .into_rgb8();
        let k = self.textures.len() as u32;
        self.textures.push(Texture {
            name,
            width: decoded.width(),
            height: decoded.height(),
            srgb: decoded.into_raw().into(),
        });
        self.of_image.insert(i, k);
        Ok(k)
    }
}

/// Why a primitive's colour could not be read: its geometry data (a
/// `BadGeometry` error) or the file's images and structure (`Gltf`).
enum ColourError {
    Geometry(String),
    File(String),
}

/// The base colour of one primitive, its per-vertex lists in the order of
/// `order` (the file's index of each kept vertex). `None` where the file
/// gives neither a texture nor `COLOR_0`: a material with a factor alone
/// keeps the class material, because label exports (this project's
/// included) put the class's display colour there.
fn base_colour<'a, 's, F>(
    prim: &gltf::Primitive<'a>,
    reader: &gltf::mesh::Reader<'a, 's, F>,
    file_vertices: usize,
    order: &[u32],
    images: &mut Images,
) -> Result<Option<BaseColour>, ColourError>
where
    F: Clone + Fn(gltf::Buffer<'a>) -> Option<&'s [u8]>,
{
    let pbr = prim.material().pbr_metallic_roughness();
    /// A per-vertex list of the file, in the kept vertices' order.
    fn picked<T: Copy>(
        all: Vec<T>,
        what: &str,
        file_vertices: usize,
        order: &[u32],
    ) -> Result<Vec<T>, ColourError> {
        if all.len() != file_vertices {
            return Err(ColourError::Geometry(format!(
                "{what} has {} entries for {file_vertices} vertices",
                all.len()
            )));
        }
        Ok(order.iter().map(|&k| all[k as usize]).collect())
    }
    let vertex_colours = match reader.read_colors(0) {
        Some(c) => {
            let c: Vec<[f32; 3]> =
                picked(c.into_rgb_f32().collect(), "COLOR_0", file_vertices, order)?;
            if c.iter().flatten().any(|v| !v.is_finite()) {
                return Err(ColourError::Geometry(
                    "COLOR_0 has a non-finite value".into(),
                ));
            }
            Some(c)
        }
        None => None,
    };
    let texture = match pbr.base_color_texture() {
        Some(info) => {
            let set = info.tex_coord();
            let uvs = reader.read_tex_coords(set).ok_or_else(|| {
                ColourError::Geometry(format!(
                    "baseColorTexture reads TEXCOORD_{set}, which the primitive lacks"
                ))
            })?;
            let uvs: Vec<[f32; 2]> = picked(
                uvs.into_f32().collect(),
                &format!("TEXCOORD_{set}"),
                file_vertices,
                order,
            )?;
            let texture = info.texture();
            let sampler = texture.sampler();
            let wrap = |m: gltf::texture::WrappingMode| match m {
                gltf::texture::WrappingMode::ClampToEdge => Wrap::Clamp,
                gltf::texture::WrappingMode::MirroredRepeat => Wrap::Mirror,
                gltf::texture::WrappingMode::Repeat => Wrap::Repeat,
            };
            let filter = match sampler.mag_filter() {
                Some(gltf::texture::MagFilter::Nearest) => Filter::Nearest,
                _ => Filter::Bilinear,
            };
            Some(TextureMap {
                texture: images
                    .texture(&texture.source())
                    .map_err(ColourError::File)?,
                uvs,
                filter,
                wrap: [wrap(sampler.wrap_s()), wrap(sampler.wrap_t())],
            })
        }
        None => None,
    };
    if vertex_colours.is_none() && texture.is_none() {
        return Ok(None);
    }
    let [r, g, b, _] = pbr.base_color_factor();
    Ok(Some(BaseColour {
        factor: [r, g, b],
        vertex_colours,
        texture,
    }))
}

/// Decodes standard base64 (with or without `=` padding).
fn base64_decode(s: &str) -> Result<Vec<u8>, String> {
    let s = s.trim_end_matches('=');
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let mut acc: u32 = 0;
    let mut bits = 0;
    for (i, ch) in s.bytes().enumerate() {
        let v = match ch {
            b'A'..=b'Z' => ch - b'A',
            b'a'..=b'z' => ch - b'a' + 26,
            b'0'..=b'9' => ch - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return Err(format!("invalid character {:?} at {i}", ch as char)),
        };
        acc = (acc << 6) | v as u32;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    if bits >= 6 {
        return Err("truncated input".into());
    }
    Ok(out)
}

/// `rel` joined to `base`, if it names a path inside `base`: relative, and
/// no `..` climbing above `base` (judged on the path's text; a symbolic link
/// inside the folder is the user's own and is followed).
fn inside(base: &Path, rel: &str) -> Option<PathBuf> {
    let mut depth = 0usize;
    let mut out = base.to_path_buf();
    for part in Path::new(rel).components() {
        match part {
            Component::Normal(p) => {
                depth += 1;
                out.push(p);
            }
            Component::CurDir => {}
            Component::ParentDir => {
                depth = depth.checked_sub(1)?;
                out.pop();
            }
            Component::RootDir | Component::Prefix(_) => return None,
        }
    }
    (depth > 0).then_some(out)
}

/// Decodes `%XX` escapes of a relative URI (invalid escapes stay as written).
fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() {
            let hex = |c: u8| (c as char).to_digit(16);
            if let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::export::{export_glb_bytes, flat_normal, write_glb};
    use crate::io::test_support::{assert_close, expand, mesh_of, sample_scene};
    use crate::io::{load_scene, load_scene_with_report};
    use crate::{Sampler, Scene};
    use mast_msgs::mpcat40::{CHAIR, TABLE};
    use serde_json::{json, Value};

    /// Files on which the gltf crate panicked (found by mutation fuzzing,
    /// seed 7): each is now a [`SceneFileError::Gltf`], not a crash.
    #[test]
    fn files_the_gltf_reader_panicked_on_are_errors() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/fuzz-scenes");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let result = load_scene(&path);
            assert!(
                matches!(result, Err(SceneFileError::Gltf { .. })),
                "{}: {:?}",
                path.display(),
                result.map(|s| s.objects.len())
            );
            n += 1;
        }
        assert_eq!(n, 24, "the whole corpus in {}", dir.display());
    }

    /// The JSON of a glTF with a parent node (translation + rotation) and a
    /// scaled child mesh node named "Chair.001", plus a root node with a
    /// matrix whose mesh has no usable name and whose material is "table".
    fn hierarchy_gltf(buffer_uri: &str, byte_length: usize) -> String {
        let s = std::f64::consts::FRAC_1_SQRT_2;
        format!(
            r#"{{
  "asset": {{"version": "2.0"}},
  "scene": 0,
  "scenes": [{{"nodes": [0, 2]}}],
  "nodes": [
    {{"name": "Parent", "translation": [1, 2, 3], "rotation": [0, {s}, 0, {s}], "children": [1]}},
    {{"name": "Chair.001", "mesh": 0, "translation": [1, 0, 0], "scale": [2, 2, 2]}},
    {{"name": "Node7", "mesh": 1,
      "matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0, 10,0,0,1]}}
  ],
  "meshes": [
    {{"name": "Cube", "primitives": [{{"attributes": {{"POSITION": 0}}, "indices": 1}}]}},
    {{"name": "mesh", "primitives": [
        {{"attributes": {{"POSITION": 0}}, "indices": 1, "material": 0}},
        {{"attributes": {{"POSITION": 0}}, "mode": 1}}
    ]}}
  ],
  "materials": [{{"name": "table"}}],
  "accessors": [
    {{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
      "min": [0, 0, 0], "max": [1, 1, 0]}},
    {{"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}}
  ],
  "bufferViews": [
    {{"buffer": 0, "byteOffset": 0, "byteLength": 36}},
    {{"buffer": 0, "byteOffset": 36, "byteLength": 6}}
  ],
  "buffers": [{{"uri": "{buffer_uri}", "byteLength": {byte_length}}}]
}}"#
        )
    }

    fn hierarchy_bin() -> Vec<u8> {
        let mut bin = Vec::new();
        for v in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
            for c in v {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
        for i in [0u16, 1, 2] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        bin.extend_from_slice(&[0, 0]);
        bin
    }

    fn check_hierarchy(scene: &Scene, report: &LoadReport) {
        assert_eq!(scene.objects.len(), 2);
        assert_eq!(scene.objects[0].class, CHAIR);
        assert_eq!(scene.objects[1].class, TABLE);
        // Child: v -> 2v + (1,0,0); parent: rotate 90° about +Y
        // ((x,y,z) -> (z,y,-x)), then + (1,2,3).
        let (v, t) = mesh_of(&scene.objects[0]);
        assert_eq!(t, &vec![[0, 1, 2]]);
        let expected = [[1.0, 2.0, 2.0], [1.0, 2.0, 0.0], [1.0, 4.0, 2.0]];
        assert_eq!(v.len(), 3);
        for (a, b) in v.iter().zip(expected) {
            assert_close(*a, b, 1e-5);
        }
        let (v, _) = mesh_of(&scene.objects[1]);
        let expected = [[10.0, 0.0, 0.0], [11.0, 0.0, 0.0], [10.0, 1.0, 0.0]];
        for (a, b) in v.iter().zip(expected) {
            assert_close(*a, b, 1e-6);
        }
        assert_eq!(report.skipped_non_triangle, 1);
        assert!(report.unmapped.is_empty());
    }

    #[test]
    fn gltf_with_external_bin_applies_node_hierarchy() {
        let dir = tempfile::tempdir().unwrap();
        let bin = hierarchy_bin();
        std::fs::write(dir.path().join("geo metry.bin"), &bin).unwrap();
        let path = dir.path().join("Tree.GLTF");
        std::fs::write(&path, hierarchy_gltf("geo%20metry.bin", 42)).unwrap();
        let (scene, report) = load_scene_with_report(&path).unwrap();
        assert_eq!(scene.name, "Tree");
        check_hierarchy(&scene, &report);
    }

    #[test]
    fn gltf_with_data_uri_loads_the_same() {
        const ALPHABET: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let bin = hierarchy_bin();
        let mut b64 = String::new();
        for chunk in bin.chunks(3) {
            let n = chunk.len();
            let v = (chunk[0] as u32) << 16
                | (*chunk.get(1).unwrap_or(&0) as u32) << 8
                | *chunk.get(2).unwrap_or(&0) as u32;
            for i in 0..4 {
                if i <= n {
                    b64.push(ALPHABET[(v >> (18 - 6 * i) & 63) as usize] as char);
                } else {
                    b64.push('=');
                }
            }
        }
        let uri = format!("data:application/octet-stream;base64,{b64}");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("inline.gltf");
        std::fs::write(&path, hierarchy_gltf(&uri, 44)).unwrap();
        let (scene, report) = load_scene_with_report(&path).unwrap();
        check_hierarchy(&scene, &report);
        assert_eq!(base64_decode("aGk=").unwrap(), b"hi");
        assert!(base64_decode("a").is_err());
        assert!(base64_decode("a*==").is_err());
    }

    #[test]
    fn gltf_missing_bin_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nobin.gltf");
        std::fs::write(&path, hierarchy_gltf("absent.bin", 42)).unwrap();
        let err = load_scene(&path).unwrap_err();
        assert!(matches!(err, SceneFileError::Gltf { .. }), "{err}");
        let msg = err.to_string();
        assert!(
            msg.contains("nobin.gltf") && msg.contains("absent.bin"),
            "{msg}"
        );
    }

    #[test]
    fn buffer_uris_stay_inside_the_scene_folder() {
        let dir = tempfile::tempdir().unwrap();
        let scenes = dir.path().join("scenes");
        std::fs::create_dir_all(scenes.join("sub")).unwrap();
        // The same bytes, reachable from the folder's parent and from inside.
        let bin = hierarchy_bin();
        std::fs::write(dir.path().join("outside.bin"), &bin).unwrap();
        std::fs::write(scenes.join("sub/inside.bin"), &bin).unwrap();
        let outside = dir.path().join("outside.bin");
        for uri in [
            "../outside.bin".to_string(),
            "sub/../../outside.bin".to_string(),
            outside.display().to_string(),
            ".".to_string(),
        ] {
            let path = scenes.join("escape.gltf");
            std::fs::write(&path, hierarchy_gltf(&uri, bin.len())).unwrap();
            let msg = load_scene(&path).unwrap_err().to_string();
            assert!(
                msg.contains("outside the scene's folder") && msg.contains("escape.gltf"),
                "{uri}: {msg}"
            );
        }
        // Inside the folder, `..` that stays in it included, loads.
        for uri in ["sub/inside.bin", "sub/../sub/./inside.bin"] {
            let path = scenes.join("ok.gltf");
            std::fs::write(&path, hierarchy_gltf(uri, bin.len())).unwrap();
            let (scene, report) = load_scene_with_report(&path).unwrap();
            check_hierarchy(&scene, &report);
        }
        // A byteLength over the cap is refused before anything is read.
        let path = scenes.join("huge.gltf");
        std::fs::write(
            &path,
            hierarchy_gltf("sub/inside.bin", MAX_BUFFER_BYTES + 1),
        )
        .unwrap();
        let msg = load_scene(&path).unwrap_err().to_string();
        assert!(msg.contains("more than the"), "{msg}");
        assert_eq!(inside(Path::new("a"), "b/../c"), Some(PathBuf::from("a/c")));
        assert_eq!(inside(Path::new("a"), "b/.."), None);
    }

    /// A GLB the tests generate: three quads (positions, indices) side by
    /// side. "Wall" samples image 0 through TEXCOORD_0 with a NEAREST,
    /// clamp/mirror sampler and a factor; "Floor" has COLOR_0 and a factor;
    /// "Chair" has a factor only. `image` is the image's bytes and MIME type;
    /// `edit` changes the JSON before it is written.
    fn coloured_glb(image: (&[u8], &str), edit: impl FnOnce(&mut Value)) -> Vec<u8> {
        let mut bin = Vec::new();
        let quad = [
            [0.0f32, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        for v in quad {
            for c in v {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
        // Index 3 first, so that the kept-vertex order differs from the file's.
        for i in [3u16, 0, 1, 3, 1, 2] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        for uv in [[0.0f32, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]] {
            for c in uv {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
        for col in [
            [1.0f32, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 1.0, 1.0],
        ] {
            for c in col {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
        let image_at = bin.len();
        bin.extend_from_slice(image.0);
        while bin.len() % 4 != 0 {
            bin.push(0);
        }
        let prim = |extra: Value, material: u32| {
            let mut attributes = json!({"POSITION": 0});
            for (k, v) in extra.as_object().unwrap() {
                attributes[k] = v.clone();
            }
            json!({"primitives": [{"attributes": attributes, "indices": 1, "material": material}]})
        };
        let mut root = json!({
            "asset": {"version": "2.0"},
            "scene": 0,
            "scenes": [{"nodes": [0, 1, 2]}],
            "nodes": [
                {"name": "Wall", "mesh": 0},
                {"name": "Floor", "mesh": 1},
                {"name": "Chair", "mesh": 2}
            ],
            "meshes": [
                prim(json!({"TEXCOORD_0": 2}), 0),
                prim(json!({"COLOR_0": 3}), 1),
                prim(json!({}), 2)
            ],
            "materials": [
                {"name": "wall", "pbrMetallicRoughness": {
                    "baseColorFactor": [0.5, 1.0, 1.0, 1.0],
                    "baseColorTexture": {"index": 0}}},
                {"name": "floor", "pbrMetallicRoughness": {"baseColorFactor": [1.0, 0.5, 1.0, 1.0]}},
                {"name": "chair", "pbrMetallicRoughness": {"baseColorFactor": [0.2, 0.3, 0.4, 1.0]}}
            ],
            "textures": [{"sampler": 0, "source": 0}],
            "samplers": [{"magFilter": 9728, "wrapS": 33071, "wrapT": 33648}],
            "images": [{"bufferView": 4, "mimeType": image.1}],
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                 "min": [0, 0, 0], "max": [1, 1, 0]},
                {"bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR"},
                {"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"},
                {"bufferView": 3, "componentType": 5126, "count": 4, "type": "VEC3"}
            ],
            "bufferViews": [
                {"buffer": 0, "byteOffset": 0, "byteLength": 48},
                {"buffer": 0, "byteOffset": 48, "byteLength": 12},
                {"buffer": 0, "byteOffset": 60, "byteLength": 32},
                {"buffer": 0, "byteOffset": 92, "byteLength": 48},
                {"buffer": 0, "byteOffset": image_at, "byteLength": image.0.len()}
            ],
            "buffers": [{"byteLength": bin.len()}]
        });
        edit(&mut root);
        write_glb(&serde_json::to_vec(&root).unwrap(), Some(&bin))
    }

    /// 2 × 2 RGB: red, green / blue, white, encoded as `format`.
    fn four_texels(format: image::ImageFormat) -> Vec<u8> {
        let img =
            image::RgbImage::from_raw(2, 2, vec![255, 0, 0, 0, 255, 0, 0, 0, 255, 255, 255, 255])
                .unwrap();
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, format).unwrap();
        out.into_inner()
    }

    fn load_bytes(name: &str, bytes: &[u8]) -> Result<Scene, SceneFileError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        load_scene(&path)
    }

    #[test]
    fn base_colour_texture_vertex_colours_and_factors_load() {
        let png = four_texels(image::ImageFormat::Png);
        let scene = load_bytes("coloured.glb", &coloured_glb((&png, "image/png"), |_| {})).unwrap();
        assert_eq!(scene.textures.len(), 1);
        let t = &scene.textures[0];
        assert_eq!((t.width, t.height), (2, 2));
        assert_eq!(*t.srgb, [255, 0, 0, 0, 255, 0, 0, 0, 255, 255, 255, 255]);
        // Kept vertices come in order of first use: file vertices 3, 0, 1, 2.
        let order = [3usize, 0, 1, 2];
        let wall = scene.objects[0]
            .colour
            .as_ref()
            .expect("the wall is textured");
        assert_eq!(wall.factor, [0.5, 1.0, 1.0]);
        assert!(wall.vertex_colours.is_none());
        let map = wall.texture.as_ref().unwrap();
        assert_eq!(map.texture, 0);
        assert_eq!(
            (map.filter, map.wrap),
            (Filter::Nearest, [Wrap::Clamp, Wrap::Mirror])
        );
        let uvs = [[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]];
        assert_eq!(map.uvs, order.map(|k| uvs[k]).to_vec());
        // Each kept vertex keeps its own UV: the texel under vertex 2's UV
        // (1, 0), top right, is green.
        let (v, _) = mesh_of(&scene.objects[0]);
        let top_right = v.iter().position(|p| *p == [1.0, 1.0, 0.0]).unwrap();
        assert_eq!(
            t.sample(map.uvs[top_right], map.filter, map.wrap),
            [0.0, 1.0, 0.0]
        );
        let floor = scene.objects[1]
            .colour
            .as_ref()
            .expect("the floor has COLOR_0");
        assert_eq!(floor.factor, [1.0, 0.5, 1.0]);
        let cols = [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 1.0, 1.0],
        ];
        assert_eq!(
            floor.vertex_colours.as_deref(),
            Some(&order.map(|k| cols[k])[..])
        );
        // A factor alone is a label colour: the class material stays.
        assert_eq!(scene.objects[2].colour, None);
        assert_eq!(scene.objects[2].class, CHAIR);

        // JPEG decodes too (lossy: near the texels, same size).
        let jpeg = four_texels(image::ImageFormat::Jpeg);
        let scene = load_bytes("jpeg.glb", &coloured_glb((&jpeg, "image/jpeg"), |_| {})).unwrap();
        assert_eq!((scene.textures[0].width, scene.textures[0].height), (2, 2));

        // Without a sampler: bilinear and repeat.
        let scene = load_bytes(
            "nosampler.glb",
            &coloured_glb((&png, "image/png"), |j| {
                j["textures"][0].as_object_mut().unwrap().remove("sampler");
            }),
        )
        .unwrap();
        let map = scene.objects[0]
            .colour
            .as_ref()
            .unwrap()
            .texture
            .as_ref()
            .unwrap();
        assert_eq!(
            (map.filter, map.wrap),
            (Filter::Bilinear, [Wrap::Repeat; 2])
        );
    }

    #[test]
    fn unusable_textures_are_errors_that_say_why() {
        let png = four_texels(image::ImageFormat::Png);
        let err = |name: &str, bytes: Vec<u8>| load_bytes(name, &bytes).unwrap_err().to_string();
        // KTX2, by MIME type, by its bytes, and as a required extension.
        let mut ktx2 = KTX2_MAGIC.to_vec();
        ktx2.extend_from_slice(&[0; 20]);
        for (name, msg) in [
            (
                "ktx2-mime.glb",
                err("ktx2-mime.glb", coloured_glb((&ktx2, "image/ktx2"), |_| {})),
            ),
            (
                "ktx2-bytes.glb",
                err("ktx2-bytes.glb", coloured_glb((&ktx2, "image/png"), |_| {})),
            ),
            (
                "basisu.glb",
                err(
                    "basisu.glb",
                    coloured_glb((&png, "image/png"), |j| {
                        j["extensionsUsed"] = json!(["KHR_texture_basisu"]);
                        j["extensionsRequired"] = json!(["KHR_texture_basisu"]);
                    }),
                ),
            ),
        ] {
            assert!(msg.contains("KTX2") && msg.contains(name), "{name}: {msg}");
        }
        // Not an image at all.
        let msg = err(
            "junk.glb",
            coloured_glb((b"not an image", "image/png"), |_| {}),
        );
        assert!(
            msg.contains("cannot decode it as PNG or JPEG") && msg.contains("Wall"),
            "{msg}"
        );
        // A texture without the UV set it names.
        let msg = err(
            "nouv.glb",
            coloured_glb((&png, "image/png"), |j| {
                j["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["texCoord"] =
                    json!(1);
            }),
        );
        assert!(msg.contains("TEXCOORD_1"), "{msg}");
        // An image file outside the scene's folder.
        let msg = err(
            "escape.glb",
            coloured_glb((&png, "image/png"), |j| {
                j["images"][0] = json!({"uri": "../secret.png"});
            }),
        );
        assert!(msg.contains("outside the scene's folder"), "{msg}");
    }

    #[test]
    fn truncated_glb_is_a_gltf_error() {
        let bytes = export_glb_bytes(&sample_scene());
        let dir = tempfile::tempdir().unwrap();
        for cut in [bytes.len() - 4, bytes.len() / 2, 10] {
            let path = dir.path().join(format!("cut{cut}.glb"));
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let err = load_scene(&path).unwrap_err();
            assert!(matches!(err, SceneFileError::Gltf { .. }), "{cut}: {err}");
            assert!(err.to_string().contains(&format!("cut{cut}.glb")), "{err}");
        }
    }

    #[test]
    fn mirrored_node_keeps_triangles_facing_outwards() {
        let scene = Scene {
            name: "m".into(),
            rooms: vec![],
            objects: vec![SceneObject::boxed(CHAIR, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])],
            textures: Vec::new(),
        };
        let bytes = export_glb_bytes(&scene);
        let glb = gltf::binary::Glb::from_slice(&bytes).unwrap();
        let mut root: Value = serde_json::from_slice(&glb.json).unwrap();
        root["nodes"][0]["scale"] = json!([-1.0, 1.0, 1.0]);
        let bin = glb.bin.unwrap().into_owned();
        let bytes = write_glb(&serde_json::to_vec(&root).unwrap(), Some(&bin));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mirror.glb");
        std::fs::write(&path, bytes).unwrap();
        let loaded = load_scene(&path).unwrap();
        assert_eq!(loaded.bounds(), Some(([-1.0, 0.0, 0.0], [0.0, 1.0, 1.0])));
        let centre = [-0.5f32, 0.5, 0.5];
        for [a, b, c] in expand(&loaded.objects[0].shape) {
            let n = flat_normal(a, b, c);
            let out = [0, 1, 2].map(|k| (a[k] + b[k] + c[k]) / 3.0 - centre[k]);
            let dot: f32 = (0..3).map(|k| n[k] * out[k]).sum();
            assert!(dot > 0.0, "triangle {a:?} {b:?} {c:?} faces inwards");
        }
    }
}
