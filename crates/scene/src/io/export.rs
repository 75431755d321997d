//! Export: a [`Scene`] as binary glTF 2.0 (`.glb`), one node, mesh and
//! flat-shaded triangle primitive per object and one material per class,
//! after a check that the geometry and class ids can be written.

use std::collections::HashMap;
use std::path::Path;

use mast_msgs::mpcat40::{self, ClassId};
use serde_json::{json, Map, Value};

use super::SceneFileError;
use crate::{ObjectShape, Scene};

const GLB_MAGIC: &[u8; 4] = b"glTF";
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;

/// The name written for class `id` (`class_<id>` outside the table).
fn export_class_name(id: ClassId) -> String {
    mpcat40::class_name(id)
        .map(str::to_owned)
        .unwrap_or_else(|| format!("class_{id}"))
}

/// sRGB byte → linear factor (glTF colour factors are linear).
fn srgb_to_linear(c: u8) -> f64 {
    let c = c as f64 / 255.0;
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Checks what [`export_glb_bytes`] relies on: finite coordinates, indices in
/// range, class ids in the table.
fn check_scene(scene: &Scene) -> Result<(), String> {
    for (i, o) in scene.objects.iter().enumerate() {
        let label = format!("object {i} ({})", export_class_name(o.class));
        if !mpcat40::is_valid_class(o.class) {
            return Err(format!(
                "{label}: class id {} is not an mpcat40 id",
                o.class
            ));
        }
        match &o.shape {
            ObjectShape::Box { min, max } => {
                if min.iter().chain(max).any(|c| !c.is_finite()) {
                    return Err(format!("{label}: box has a non-finite coordinate"));
                }
            }
            ObjectShape::Mesh {
                vertices,
                triangles,
            } => {
                if let Some(v) = vertices
                    .iter()
                    .position(|v| v.iter().any(|c| !c.is_finite()))
                {
                    return Err(format!("{label}: vertex {v} has a non-finite coordinate"));
                }
                for (t, tri) in triangles.iter().enumerate() {
                    if let Some(&bad) = tri.iter().find(|&&k| k as usize >= vertices.len()) {
                        return Err(format!(
                            "{label}: triangle {t} uses index {bad} but there are {} vertices",
                            vertices.len()
                        ));
                    }
                }
            }
        }
    }
    Ok(())
}

/// Writes `scene` as binary glTF 2.0 (see [`export_glb_bytes`] for the
/// layout). The scene is checked first: a non-finite coordinate, an index out
/// of range or a class id outside the mpcat40 table gives
/// [`SceneFileError::BadGeometry`] and writes nothing.
pub fn export_glb(scene: &Scene, path: &Path) -> Result<(), SceneFileError> {
    check_scene(scene).map_err(|msg| SceneFileError::BadGeometry {
        path: path.to_owned(),
        msg,
    })?;
    std::fs::write(path, export_glb_bytes(scene)).map_err(|source| SceneFileError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Writes `scene` as binary glTF 2.0 (`.glb`) in memory: metres, Y up.
///
/// * One root node per object, in object order, named by its mpcat40 class
///   name; the second and later objects of a class get Blender-style
///   suffixes (`chair`, `chair.001`, `chair.002`, …), which
///   [`class_from_name`](super::class_from_name) cuts off again. Nodes carry no transform.
/// * One mesh per node, named like the node, with one triangle primitive:
///   `POSITION` (with the `min`/`max` the spec requires), `NORMAL` (flat:
///   every triangle gets its own three vertices) and `u32` indices.
///   Boxes become their 12 triangles ([`ObjectShape::to_triangles`]).
/// * One material per class used, named by the class name, with the mpcat40
///   display colour (converted from sRGB to linear) as `baseColorFactor`,
///   metallic 0, roughness 1.
/// * An object without triangles becomes a node without a mesh (loaders skip
///   it); a scene without objects gives a valid file without nodes.
///
/// # Panics
/// If a mesh triangle indexes past its vertices; [`export_glb`] checks that
/// (and non-finite coordinates, which would give an invalid file) first.
pub fn export_glb_bytes(scene: &Scene) -> Vec<u8> {
    let mut bin: Vec<u8> = Vec::new();
    let mut nodes = Vec::new();
    let mut meshes = Vec::new();
    let mut materials = Vec::new();
    let mut accessors = Vec::new();
    let mut views = Vec::new();
    let mut material_of_class: HashMap<ClassId, usize> = HashMap::new();
    let mut seen_of_class: HashMap<ClassId, usize> = HashMap::new();

    let mut push_view = |bin: &mut Vec<u8>, bytes: &[u8], target: u32| -> usize {
        let offset = bin.len();
        bin.extend_from_slice(bytes);
        views.push(json!({
            "buffer": 0,
            "byteOffset": offset,
            "byteLength": bytes.len(),
            "target": target,
        }));
        views.len() - 1
    };

    for object in &scene.objects {
        let class_name = export_class_name(object.class);
        let seen = seen_of_class.entry(object.class).or_insert(0);
        let name = if *seen == 0 {
            class_name.clone()
        } else {
            format!("{class_name}.{:03}", *seen)
        };
        *seen += 1;

        let (verts, tris) = object.shape.to_triangles();
        if tris.is_empty() {
            nodes.push(json!({ "name": name }));
            continue;
        }

        let mut pos = Vec::with_capacity(tris.len() * 36);
        let mut nrm = Vec::with_capacity(tris.len() * 36);
        let mut idx = Vec::with_capacity(tris.len() * 12);
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for (t, tri) in tris.iter().enumerate() {
            let p = tri.map(|k| verts[k as usize]);
            let n = flat_normal(p[0], p[1], p[2]);
            for (c, v) in p.iter().enumerate() {
                for k in 0..3 {
                    lo[k] = lo[k].min(v[k]);
                    hi[k] = hi[k].max(v[k]);
                    pos.extend_from_slice(&v[k].to_le_bytes());
                    nrm.extend_from_slice(&n[k].to_le_bytes());
                }
                idx.extend_from_slice(&((t * 3 + c) as u32).to_le_bytes());
            }
        }
        let count = tris.len() * 3;
        let pv = push_view(&mut bin, &pos, ARRAY_BUFFER);
        let nv = push_view(&mut bin, &nrm, ARRAY_BUFFER);
        let iv = push_view(&mut bin, &idx, ELEMENT_ARRAY_BUFFER);
        let a = accessors.len();
        accessors.push(json!({
            "bufferView": pv, "componentType": FLOAT, "count": count, "type": "VEC3",
            "min": lo, "max": hi,
        }));
        accessors.push(json!({
            "bufferView": nv, "componentType": FLOAT, "count": count, "type": "VEC3",
        }));
        accessors.push(json!({
            "bufferView": iv, "componentType": UNSIGNED_INT, "count": count, "type": "SCALAR",
        }));

        let material = *material_of_class.entry(object.class).or_insert_with(|| {
            let color = mpcat40::CLASSES
                .get(object.class as usize)
                .map_or([127, 127, 127], |c| c.color);
            materials.push(json!({
                "name": class_name,
                "pbrMetallicRoughness": {
                    "baseColorFactor": [
                        srgb_to_linear(color[0]),
                        srgb_to_linear(color[1]),
                        srgb_to_linear(color[2]),
                        1.0
                    ],
                    "metallicFactor": 0.0,
                    "roughnessFactor": 1.0,
                },
            }));
            materials.len() - 1
        });

        meshes.push(json!({
            "name": name,
            "primitives": [{
                "attributes": { "POSITION": a, "NORMAL": a + 1 },
                "indices": a + 2,
                "material": material,
                "mode": 4,
            }],
        }));
        nodes.push(json!({ "name": name, "mesh": meshes.len() - 1 }));
    }

    // glTF forbids empty arrays, so every top-level array is only written
    // when it has an element.
    let mut root = Map::new();
    root.insert(
        "asset".into(),
        json!({ "version": "2.0", "generator": "mast-scene" }),
    );
    // A scene needs at least one node, so an empty scene has no `scenes`.
    if !nodes.is_empty() {
        root.insert("scene".into(), json!(0));
        root.insert(
            "scenes".into(),
            json!([{ "name": scene.name, "nodes": (0..nodes.len()).collect::<Vec<_>>() }]),
        );
    }
    for (key, list) in [
        ("nodes", nodes),
        ("meshes", meshes),
        ("materials", materials),
        ("accessors", accessors),
        ("bufferViews", views),
    ] {
        if !list.is_empty() {
            root.insert(key.into(), Value::Array(list));
        }
    }
    if !bin.is_empty() {
        root.insert("buffers".into(), json!([{ "byteLength": bin.len() }]));
    }
    let json_bytes = serde_json::to_vec(&Value::Object(root)).expect("JSON values serialise");
    write_glb(&json_bytes, (!bin.is_empty()).then_some(&bin[..]))
}

/// Unit normal of a counter-clockwise triangle; `+Y` for a degenerate one
/// (glTF requires unit normals).
pub(super) fn flat_normal(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> [f32; 3] {
    let e1 = [0, 1, 2].map(|k| b[k] as f64 - a[k] as f64);
    let e2 = [0, 1, 2].map(|k| c[k] as f64 - a[k] as f64);
    let n = [
        e1[1] * e2[2] - e1[2] * e2[1],
        e1[2] * e2[0] - e1[0] * e2[2],
        e1[0] * e2[1] - e1[1] * e2[0],
    ];
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if len > 0.0 && len.is_finite() {
        n.map(|x| (x / len) as f32)
    } else {
        [0.0, 1.0, 0.0]
    }
}

/// Frames a JSON chunk (padded with spaces) and an optional BIN chunk (padded
/// with zeros) as a GLB container.
pub(super) fn write_glb(json_bytes: &[u8], bin: Option<&[u8]>) -> Vec<u8> {
    let pad = |n: usize| (4 - n % 4) % 4;
    let json_len = json_bytes.len() + pad(json_bytes.len());
    let bin_len = bin.map(|b| b.len() + pad(b.len()));
    let total = 12 + 8 + json_len + bin_len.map_or(0, |l| 8 + l);
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(GLB_MAGIC);
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_len as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(json_bytes);
    out.resize(out.len() + pad(json_bytes.len()), b' ');
    if let (Some(bin), Some(len)) = (bin, bin_len) {
        out.extend_from_slice(&(len as u32).to_le_bytes());
        out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
        out.extend_from_slice(bin);
        out.resize(out.len() + pad(bin.len()), 0);
    }
    debug_assert_eq!(out.len(), total);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::test_support::{assert_close, sample_scene};

    #[test]
    fn glb_bytes_are_structurally_valid() {
        let bytes = export_glb_bytes(&sample_scene());
        let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
        assert_eq!(&bytes[0..4], b"glTF");
        assert_eq!(u32_at(4), 2);
        assert_eq!(u32_at(8) as usize, bytes.len());
        assert_eq!(bytes.len() % 4, 0);
        let json_len = u32_at(12) as usize;
        assert_eq!(json_len % 4, 0);
        assert_eq!(u32_at(16), 0x4E4F_534A);
        let json_bytes = &bytes[20..20 + json_len];
        let bin_at = 20 + json_len;
        let bin_len = u32_at(bin_at) as usize;
        assert_eq!(bin_len % 4, 0);
        assert_eq!(u32_at(bin_at + 4), 0x004E_4942);
        assert_eq!(bin_at + 8 + bin_len, bytes.len());

        let gltf = gltf::Gltf::from_slice(&bytes).expect("gltf crate parses the export");
        assert_eq!(gltf.document.nodes().count(), 5);
        assert_eq!(gltf.document.materials().count(), 4);
        for mesh in gltf.document.meshes() {
            for prim in mesh.primitives() {
                assert_eq!(prim.mode(), gltf::mesh::Mode::Triangles);
                let pos = prim.get(&gltf::Semantic::Positions).unwrap();
                assert!(pos.min().is_some() && pos.max().is_some());
                assert!(prim.get(&gltf::Semantic::Normals).is_some());
                let idx = prim.indices().unwrap();
                assert_eq!(idx.data_type(), gltf::accessor::DataType::U32);
            }
        }

        let root: Value = serde_json::from_slice(json_bytes).unwrap();
        let node_names: Vec<&str> = root["nodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n["name"].as_str().unwrap())
            .collect();
        assert_eq!(
            node_names,
            vec!["wall", "chair", "chair.001", "table", "sofa"]
        );
        let material_names: Vec<&str> = root["materials"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n["name"].as_str().unwrap())
            .collect();
        assert_eq!(material_names, vec!["wall", "chair", "table", "sofa"]);
        // Chair's display colour is sRGB (152, 223, 138): linear green ≈ 0.737.
        let g = root["materials"][1]["pbrMetallicRoughness"]["baseColorFactor"][1]
            .as_f64()
            .unwrap();
        assert!((g - srgb_to_linear(223)).abs() < 1e-9 && (g - 0.7379).abs() < 1e-3);
        // Flat normals of the wall's first triangle (the -z face).
        let reader_normals: Vec<[f32; 3]> = {
            let mesh = gltf.document.meshes().next().unwrap();
            let prim = mesh.primitives().next().unwrap();
            let blob = gltf.blob.as_deref().unwrap();
            let r = prim.reader(|_| Some(blob));
            r.read_normals().unwrap().take(3).collect()
        };
        for n in reader_normals {
            assert_close(n, [0.0, 0.0, -1.0], 1e-6);
        }
    }
}
