//! Scene files: export a [`Scene`] as binary glTF 2.0 (`.glb`) and load scenes
//! from `.glb`, `.gltf` and `.obj` files whose node, mesh, object or material
//! names carry mpcat40 class labels.
//!
//! Loaded objects are always [`ObjectShape::Mesh`]es in world metres, Y up.
//! The naming rule that turns a file's names into classes is
//! [`class_from_name`]; names that match no class give
//! [`UNLABELED`](mast_msgs::mpcat40::UNLABELED) objects and are listed in the
//! [`LoadReport`] of [`load_scene_with_report`]. The file format decisions
//! (node names, materials, what is skipped, what is an error) are written up
//! in `docs/scenes-files.md`.

use std::collections::HashMap;
use std::io::BufRead;
use std::path::{Path, PathBuf};

use mast_msgs::mpcat40::{self, ClassId, NUM_CLASSES, UNLABELED};
use serde_json::{json, Map, Value};

use crate::{ObjectShape, Scene, SceneObject};

/// Errors from reading or writing scene files; each names the path and what
/// is wrong.
#[derive(Debug, thiserror::Error)]
pub enum SceneFileError {
    /// The file could not be read or written.
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The glTF/GLB structure is invalid or uses something this loader does
    /// not support (an unreadable buffer, a node cycle, a remote URI…).
    #[error("{}: invalid glTF: {msg}", .path.display())]
    Gltf { path: PathBuf, msg: String },
    /// The OBJ (or one of its material libraries) could not be parsed.
    #[error("{}: invalid OBJ: {msg}", .path.display())]
    Obj { path: PathBuf, msg: String },
    /// The extension is not `.glb`, `.gltf` or `.obj` (case-insensitive).
    #[error("{}: unsupported scene file extension (expected .glb, .gltf or .obj)", .path.display())]
    UnsupportedExtension { path: PathBuf },
    /// The file parsed but holds no triangle.
    #[error("{}: the file holds no triangle", .path.display())]
    EmptyScene { path: PathBuf },
    /// Geometry that cannot be used: a NaN or infinite coordinate, an index
    /// past the vertex array, a class id outside the mpcat40 table (export).
    /// `msg` names the node / object.
    #[error("{}: bad geometry: {msg}", .path.display())]
    BadGeometry { path: PathBuf, msg: String },
}

/// What [`load_scene_with_report`] found besides the scene itself.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoadReport {
    /// Triangles of each loaded object, in the order of `Scene::objects`.
    pub object_triangles: Vec<usize>,
    /// Triangles per class id (indexed by class id, `NUM_CLASSES` long).
    pub class_triangles: Vec<usize>,
    /// Triangles in the whole scene.
    pub triangles: usize,
    /// Objects none of whose names mapped to a class; they were loaded as
    /// `UNLABELED`.
    pub unmapped: Vec<UnmappedObject>,
    /// glTF primitives in a points/lines mode and OBJ `p`/`l` statements,
    /// skipped.
    pub skipped_non_triangle: usize,
    /// glTF primitives and OBJ objects without any triangle, skipped.
    pub skipped_empty: usize,
    /// Things that did not stop the load (a missing `.mtl` library…).
    pub warnings: Vec<String>,
}

/// An object whose names matched no class.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnmappedObject {
    /// Index into `Scene::objects`.
    pub object: usize,
    /// The names that were tried, in the order of the rule (empty when the
    /// object had no name at all).
    pub names: Vec<String>,
}

impl LoadReport {
    fn new() -> Self {
        LoadReport {
            class_triangles: vec![0; NUM_CLASSES],
            ..Default::default()
        }
    }

    /// Every distinct unmapped name, in first-seen order.
    pub fn unmapped_names(&self) -> Vec<&str> {
        let mut out: Vec<&str> = Vec::new();
        for u in &self.unmapped {
            for n in &u.names {
                if !out.contains(&n.as_str()) {
                    out.push(n);
                }
            }
        }
        out
    }

    fn add_object(&mut self, object: usize, class: ClassId, triangles: usize, names: &[String]) {
        self.object_triangles.push(triangles);
        if let Some(c) = self.class_triangles.get_mut(class as usize) {
            *c += triangles;
        }
        self.triangles += triangles;
        if class == UNLABELED && names.iter().all(|n| class_from_name(n).is_none()) {
            self.unmapped.push(UnmappedObject {
                object,
                names: names.to_vec(),
            });
        }
    }
}

// ---------------------------------------------------------------------------
// Class names
// ---------------------------------------------------------------------------

/// Common names for things that are not mpcat40 spellings, after
/// normalisation (see [`class_from_name`]).
const SYNONYMS: &[(&str, &str)] = &[
    ("tv", "tv_monitor"),
    ("television", "tv_monitor"),
    ("monitor", "tv_monitor"),
    ("computer_monitor", "tv_monitor"),
    ("screen", "tv_monitor"),
    ("couch", "sofa"),
    ("settee", "sofa"),
    ("loveseat", "sofa"),
    ("armchair", "chair"),
    ("office_chair", "chair"),
    ("lamp", "lighting"),
    ("light", "lighting"),
    ("chandelier", "lighting"),
    ("fridge", "appliances"),
    ("refrigerator", "appliances"),
    ("oven", "appliances"),
    ("stove", "appliances"),
    ("cooker", "appliances"),
    ("microwave", "appliances"),
    ("dishwasher", "appliances"),
    ("washing_machine", "appliances"),
    ("washer", "appliances"),
    ("dryer", "appliances"),
    ("appliance", "appliances"),
    ("desk", "table"),
    ("coffee_table", "table"),
    ("dining_table", "table"),
    ("side_table", "table"),
    ("drawers", "chest_of_drawers"),
    ("dresser", "chest_of_drawers"),
    ("nightstand", "chest_of_drawers"),
    ("night_stand", "chest_of_drawers"),
    ("rug", "floor"),
    ("carpet", "floor"),
    ("ground", "floor"),
    ("bookshelf", "shelving"),
    ("bookcase", "shelving"),
    ("shelf", "shelving"),
    ("shelves", "shelving"),
    ("painting", "picture"),
    ("poster", "picture"),
    ("picture_frame", "picture"),
    ("pillow", "cushion"),
    ("bath", "bathtub"),
    ("tub", "bathtub"),
    ("potted_plant", "plant"),
    ("houseplant", "plant"),
    ("flower", "plant"),
    ("drape", "curtain"),
    ("drapes", "curtain"),
    ("stair", "stairs"),
    ("staircase", "stairs"),
    ("steps", "stairs"),
    ("wc", "toilet"),
    ("basin", "sink"),
    ("washbasin", "sink"),
    ("countertop", "counter"),
    ("worktop", "counter"),
    ("cupboard", "cabinet"),
    ("wardrobe", "cabinet"),
    ("pillar", "column"),
    ("handrail", "railing"),
    ("banister", "railing"),
    ("blind", "blinds"),
    ("whiteboard", "board_panel"),
    ("blackboard", "board_panel"),
    ("bench", "seating"),
    ("treadmill", "gym_equipment"),
    ("clothing", "clothes"),
    ("door_frame", "door"),
    ("doorframe", "door"),
];

/// The class a node / mesh / object / material name maps to.
///
/// The rule, in order:
/// 1. lower-case and trim; cut at the first `.`, `#` or `:` (Blender's
///    `Chair.001`, `wall#2`, `table:top`);
/// 2. spaces and `-` become `_`, runs of `_` collapse, `_` at either end go;
/// 3. a bare number `5`, or `class_5` / `mpcat40_5`, is class id 5 (ids
///    outside the table give `None`);
/// 4. trailing digits and `_` are cut (`chair_3`, `chair3` → `chair`);
/// 5. exact mpcat40 name (`void` and `unlabeled` included), then the synonym
///    table (`tv` → `tv_monitor`, `couch` → `sofa`, `lamp` → `lighting`,
///    `fridge`/`oven` → `appliances`, `desk` → `table`, `drawers` →
///    `chest_of_drawers`, `rug`/`carpet` → `floor`, …), then the same two
///    with one trailing `s` removed (`chairs`, `walls`).
///
/// Anything else (including the empty name) is `None`; loaders then try the
/// next name and finally use `UNLABELED`.
pub fn class_from_name(name: &str) -> Option<ClassId> {
    let lower = name.trim().to_lowercase();
    let cut = lower.split(['.', '#', ':']).next().unwrap_or("");
    let mut norm = String::with_capacity(cut.len());
    for ch in cut.chars() {
        let ch = if ch == ' ' || ch == '-' || ch == '\t' {
            '_'
        } else {
            ch
        };
        if ch == '_' && (norm.is_empty() || norm.ends_with('_')) {
            continue;
        }
        norm.push(ch);
    }
    let norm = norm.trim_end_matches('_');
    if norm.is_empty() {
        return None;
    }

    let numeric = norm
        .strip_prefix("mpcat40_")
        .or_else(|| norm.strip_prefix("class_"))
        .unwrap_or(norm);
    if !numeric.is_empty() && numeric.bytes().all(|b| b.is_ascii_digit()) {
        return numeric
            .parse::<usize>()
            .ok()
            .filter(|&id| id < NUM_CLASSES)
            .map(|id| id as ClassId);
    }

    let base = norm.trim_end_matches(|c: char| c.is_ascii_digit() || c == '_');
    if base.is_empty() {
        return None;
    }
    let lookup = |s: &str| {
        mpcat40::class_by_name(s).or_else(|| {
            SYNONYMS
                .iter()
                .find(|(k, _)| *k == s)
                .and_then(|(_, v)| mpcat40::class_by_name(v))
        })
    };
    lookup(base).or_else(|| base.strip_suffix('s').and_then(lookup))
}

/// The first name of `names` that maps to a class, else `UNLABELED`.
fn class_of_names(names: &[String]) -> ClassId {
    names
        .iter()
        .find_map(|n| class_from_name(n))
        .unwrap_or(UNLABELED)
}

// ---------------------------------------------------------------------------
// Export
// ---------------------------------------------------------------------------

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
///   [`class_from_name`] cuts off again. Nodes carry no transform.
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
fn flat_normal(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> [f32; 3] {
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
fn write_glb(json_bytes: &[u8], bin: Option<&[u8]>) -> Vec<u8> {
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

// ---------------------------------------------------------------------------
// Loading
// ---------------------------------------------------------------------------

/// Loads a scene from `.glb`, `.gltf` or `.obj` (by extension,
/// case-insensitive); see [`load_scene_with_report`].
pub fn load_scene(path: &Path) -> Result<Scene, SceneFileError> {
    load_scene_with_report(path).map(|(scene, _)| scene)
}

/// Loads a scene and reports what was unmapped or skipped.
///
/// Every object becomes an [`ObjectShape::Mesh`] in world coordinates, holding
/// only the vertices its triangles use. `Scene::name` is the file stem and
/// `Scene::rooms` is empty.
///
/// * **glTF / GLB**: the default scene (else the first scene, else every
///   node that is no other node's child) is walked through the whole node
///   hierarchy, composing TRS and matrix transforms. Each triangle primitive
///   (`TRIANGLES`, `TRIANGLE_STRIP`, `TRIANGLE_FAN`) of each node's mesh is
///   one object; its class comes from the node name, else the mesh name,
///   else the primitive's material name ([`class_from_name`]). Under a
///   mirroring transform (negative determinant) the winding is flipped so
///   triangles still face the same way. Buffers come from the GLB `BIN`
///   chunk, from files relative to the `.gltf`, or from `data:` base64 URIs.
/// * **OBJ**: faces are triangulated; each object/group (per material, as
///   tobj splits them) is one object, its class from the `o`/`g` name, else
///   the `usemtl` name (which counts even when no `.mtl` file defines it).
///   Coordinates are taken as metres, Y up.
///
/// Points and lines are skipped and counted; names that map to no class give
/// `UNLABELED` objects, listed in [`LoadReport::unmapped`]. NaN/infinite
/// coordinates and out-of-range indices are [`SceneFileError::BadGeometry`];
/// a file without any triangle is [`SceneFileError::EmptyScene`].
pub fn load_scene_with_report(path: &Path) -> Result<(Scene, LoadReport), SceneFileError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let kind = match ext.as_deref() {
        Some("glb") | Some("gltf") => FileKind::Gltf,
        Some("obj") => FileKind::Obj,
        _ => {
            return Err(SceneFileError::UnsupportedExtension {
                path: path.to_owned(),
            })
        }
    };
    let bytes = std::fs::read(path).map_err(|source| SceneFileError::Io {
        path: path.to_owned(),
        source,
    })?;
    let mut report = LoadReport::new();
    let objects = match kind {
        // The gltf crate (1.4.1) panics on some documents it should refuse,
        // e.g. a primitive attribute naming an accessor that does not exist
        // (gltf-json's mesh validation indexes without a check): found by
        // mutation fuzzing. A bad file must be an error, not a crash.
        FileKind::Gltf => std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            load_gltf(path, &bytes, &mut report)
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
        })?,
        FileKind::Obj => load_obj(path, &bytes, &mut report)?,
    };
    if objects.is_empty() {
        return Err(SceneFileError::EmptyScene {
            path: path.to_owned(),
        });
    }
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    Ok((
        Scene {
            name,
            objects,
            rooms: Vec::new(),
        },
        report,
    ))
}

enum FileKind {
    Gltf,
    Obj,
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

/// Names of the glTF nodes, meshes and materials, read from the raw JSON:
/// the workspace builds `gltf` without its `names` feature, so its typed
/// document drops them.
struct GltfNames {
    nodes: Vec<Option<String>>,
    meshes: Vec<Option<String>>,
    materials: Vec<Option<String>>,
}

impl GltfNames {
    fn parse(json_bytes: &[u8]) -> Result<Self, String> {
        let root: Value = serde_json::from_slice(json_bytes).map_err(|e| e.to_string())?;
        let list = |key: &str| -> Vec<Option<String>> {
            root.get(key)
                .and_then(Value::as_array)
                .map(|items| {
                    items
                        .iter()
                        .map(|it| it.get("name").and_then(Value::as_str).map(str::to_owned))
                        .collect()
                })
                .unwrap_or_default()
        };
        Ok(GltfNames {
            nodes: list("nodes"),
            meshes: list("meshes"),
            materials: list("materials"),
        })
    }
}

fn get_name(list: &[Option<String>], i: usize) -> Option<&str> {
    list.get(i).and_then(|n| n.as_deref())
}

fn load_gltf(
    path: &Path,
    bytes: &[u8],
    report: &mut LoadReport,
) -> Result<Vec<SceneObject>, SceneFileError> {
    let gltf_err = |msg: String| SceneFileError::Gltf {
        path: path.to_owned(),
        msg,
    };
    let gltf = gltf::Gltf::from_slice(bytes).map_err(|e| gltf_err(e.to_string()))?;
    let names = if bytes.starts_with(GLB_MAGIC) {
        let glb = gltf::binary::Glb::from_slice(bytes).map_err(|e| gltf_err(e.to_string()))?;
        GltfNames::parse(&glb.json)
    } else {
        GltfNames::parse(bytes)
    }
    .map_err(gltf_err)?;
    let doc = &gltf.document;

    // Resolve every buffer up front.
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
                    let rel = percent_decode(uri);
                    let file = base.join(&rel);
                    std::fs::read(&file).map_err(|e| {
                        gltf_err(format!("buffer {i}: cannot read {}: {e}", file.display()))
                    })?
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
                &names,
                ni,
                &mesh,
                &world,
                &buffers,
                report,
                &mut objects,
            )?;
        }
    }
    Ok(objects)
}

#[allow(clippy::too_many_arguments)]
fn load_gltf_mesh(
    path: &Path,
    names: &GltfNames,
    node_index: usize,
    mesh: &gltf::Mesh,
    world: &Mat4,
    buffers: &[Vec<u8>],
    report: &mut LoadReport,
    objects: &mut Vec<SceneObject>,
) -> Result<(), SceneFileError> {
    let node_name = get_name(&names.nodes, node_index);
    let mesh_name = get_name(&names.meshes, mesh.index());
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
                }
                *k = *slot;
            }
        }

        let mut tried: Vec<String> = Vec::new();
        tried.extend(node_name.map(str::to_owned));
        tried.extend(mesh_name.map(str::to_owned));
        if let Some(m) = prim.material().index() {
            tried.extend(get_name(&names.materials, m).map(str::to_owned));
        }
        let class = class_of_names(&tried);
        report.add_object(objects.len(), class, tris.len(), &tried);
        objects.push(SceneObject {
            class,
            shape: ObjectShape::Mesh {
                vertices,
                triangles: tris,
            },
        });
    }
    Ok(())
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

/// A material-library name no real file can have: the OBJ loader gets it as
/// an extra `mtllib` line, and it resolves to one empty material per
/// `usemtl` name, so that material names survive without a `.mtl` file.
const USEMTL_STUB: &str = "\u{1}mast-usemtl-names";

fn load_obj(
    path: &Path,
    bytes: &[u8],
    report: &mut LoadReport,
) -> Result<Vec<SceneObject>, SceneFileError> {
    let obj_err = |msg: String| SceneFileError::Obj {
        path: path.to_owned(),
        msg,
    };

    // Pre-scan: `usemtl` names (spelled as tobj reads them) and the point /
    // line statements tobj drops silently.
    let mut usemtl: Vec<String> = Vec::new();
    for line in bytes.lines().map_while(Result::ok) {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("usemtl") => {
                let name = line.split_once(' ').unwrap_or_default().1.trim();
                if !name.is_empty() && !usemtl.iter().any(|n| n == name) {
                    usemtl.push(name.to_owned());
                }
            }
            Some("l") | Some("p") => report.skipped_non_triangle += 1,
            _ => {}
        }
    }
    let stub_mtl: String = usemtl.iter().map(|n| format!("newmtl {n}\n")).collect();
    let mut input = format!("mtllib {USEMTL_STUB}\n").into_bytes();
    input.extend_from_slice(bytes);

    let base = path.parent().unwrap_or(Path::new(".")).to_owned();
    let mtl_warnings = std::cell::RefCell::new(Vec::new());
    // `..Default::default()` covers the fields tobj's optional `merging` /
    // `reordering` features add.
    #[allow(clippy::needless_update)]
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let loaded = tobj::load_obj_buf(&mut std::io::Cursor::new(input), &options, |mtl| {
        if mtl == Path::new(USEMTL_STUB) {
            return tobj::load_mtl_buf(&mut stub_mtl.as_bytes());
        }
        let full = base.join(mtl);
        let result = tobj::load_mtl(&full);
        if let Err(e) = &result {
            mtl_warnings
                .borrow_mut()
                .push(format!("material library {}: {e}", full.display()));
        }
        result
    });
    report.warnings.extend(mtl_warnings.into_inner());
    let (models, materials) = match loaded {
        Ok(v) => v,
        Err(tobj::LoadError::FaceVertexOutOfBounds) => {
            return Err(SceneFileError::BadGeometry {
                path: path.to_owned(),
                msg: "a face uses a vertex index out of range".into(),
            })
        }
        Err(e) => return Err(obj_err(e.to_string())),
    };
    let materials = materials.unwrap_or_default();

    let mut objects = Vec::new();
    for model in models {
        let mesh = &model.mesh;
        let label = format!("object {:?}", model.name);
        if mesh.positions.len() % 3 != 0 || mesh.indices.len() % 3 != 0 {
            return Err(obj_err(format!(
                "{label}: malformed mesh from the OBJ parser"
            )));
        }
        if mesh.indices.is_empty() {
            report.skipped_empty += 1;
            continue;
        }
        let n = mesh.positions.len() / 3;
        // The casts matter when tobj is built with `use_f64`.
        #[allow(clippy::unnecessary_cast)]
        let vertices: Vec<[f32; 3]> = mesh
            .positions
            .chunks_exact(3)
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect();
        if let Some(v) = vertices
            .iter()
            .position(|v| v.iter().any(|c| !c.is_finite()))
        {
            return Err(SceneFileError::BadGeometry {
                path: path.to_owned(),
                msg: format!("{label}: vertex {v} has a non-finite coordinate"),
            });
        }
        if let Some(&k) = mesh.indices.iter().find(|&&k| k as usize >= n) {
            return Err(SceneFileError::BadGeometry {
                path: path.to_owned(),
                msg: format!("{label}: index {k} out of range ({n} vertices)"),
            });
        }
        let triangles: Vec<[u32; 3]> = mesh
            .indices
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]])
            .collect();

        let mut tried = Vec::new();
        // tobj's placeholder for faces before any `o`/`g`, or a bare `g`.
        if !model.name.is_empty() && model.name != "unnamed_object" {
            tried.push(model.name.clone());
        }
        if let Some(m) = mesh.material_id.and_then(|i| materials.get(i)) {
            tried.push(m.name.clone());
        }
        let class = class_of_names(&tried);
        report.add_object(objects.len(), class, triangles.len(), &tried);
        objects.push(SceneObject {
            class,
            shape: ObjectShape::Mesh {
                vertices,
                triangles,
            },
        });
    }
    Ok(objects)
}

#[cfg(test)]
mod tests {
    use super::*;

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
    use mast_msgs::mpcat40::{CHAIR, CHEST_OF_DRAWERS, SOFA, TABLE, TV_MONITOR, WALL};

    fn sample_scene() -> Scene {
        Scene {
            name: "sample".into(),
            rooms: vec![],
            objects: vec![
                SceneObject::boxed(WALL, [0.0, 0.0, 0.0], [4.0, 2.5, 0.1]),
                SceneObject::boxed(CHAIR, [1.0, 0.0, 1.0], [1.5, 0.9, 1.5]),
                SceneObject::boxed(CHAIR, [2.0, 0.0, 1.0], [2.5, 0.9, 1.5]),
                SceneObject::boxed(TABLE, [1.2, 0.0, 2.0], [2.8, 0.75, 3.1]),
                SceneObject {
                    class: SOFA,
                    shape: ObjectShape::Mesh {
                        vertices: vec![
                            [0.5, 0.0, 3.0],
                            [1.5, 0.0, 3.25],
                            [1.0, 0.8, 3.5],
                            [0.25, 0.4, 3.75],
                        ],
                        triangles: vec![[0, 1, 2], [0, 2, 3]],
                    },
                },
            ],
        }
    }

    /// Every triangle as three positions.
    fn expand(shape: &ObjectShape) -> Vec<[[f32; 3]; 3]> {
        let (v, t) = shape.to_triangles();
        t.iter().map(|tri| tri.map(|k| v[k as usize])).collect()
    }

    fn assert_close(a: [f32; 3], b: [f32; 3], eps: f32) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() <= eps, "{a:?} != {b:?}");
        }
    }

    fn mesh_of(o: &SceneObject) -> (&Vec<[f32; 3]>, &Vec<[u32; 3]>) {
        match &o.shape {
            ObjectShape::Mesh {
                vertices,
                triangles,
            } => (vertices, triangles),
            other => panic!("expected a mesh, got {other:?}"),
        }
    }

    #[test]
    fn glb_round_trip_keeps_classes_triangles_and_bounds() {
        let scene = sample_scene();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("house.glb");
        export_glb(&scene, &path).unwrap();
        let (loaded, report) = load_scene_with_report(&path).unwrap();

        assert_eq!(loaded.name, "house");
        assert!(loaded.rooms.is_empty());
        assert_eq!(loaded.objects.len(), scene.objects.len());
        let classes: Vec<_> = loaded.objects.iter().map(|o| o.class).collect();
        assert_eq!(classes, vec![WALL, CHAIR, CHAIR, TABLE, SOFA]);
        for (a, b) in scene.objects.iter().zip(&loaded.objects) {
            assert!(matches!(b.shape, ObjectShape::Mesh { .. }));
            let (ta, tb) = (expand(&a.shape), expand(&b.shape));
            assert_eq!(ta.len(), tb.len());
            for (x, y) in ta.iter().zip(&tb) {
                for k in 0..3 {
                    assert_close(x[k], y[k], 1e-6);
                }
            }
        }
        assert_eq!(loaded.bounds(), scene.bounds());
        assert_eq!(report.object_triangles, vec![12, 12, 12, 12, 2]);
        assert_eq!(report.triangles, 50);
        assert_eq!(report.class_triangles[CHAIR as usize], 24);
        assert!(report.unmapped.is_empty());
        assert_eq!(report.skipped_non_triangle, 0);
    }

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

    #[test]
    fn empty_scene_exports_and_loading_it_is_an_error() {
        let bytes = export_glb_bytes(&Scene::default());
        gltf::Gltf::from_slice(&bytes).expect("valid even without nodes");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty.glb");
        std::fs::write(&path, bytes).unwrap();
        let err = load_scene(&path).unwrap_err();
        assert!(matches!(err, SceneFileError::EmptyScene { .. }), "{err}");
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
    fn obj_objects_and_usemtl_give_classes_and_coordinates() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("room.obj");
        std::fs::write(
            &path,
            "# test\n\
             v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n\
             v 5 0 5\nv 6 0 5\nv 6 0 6\n\
             v 9 1 9\nv 9 2 9\nv 9 2 8\n\
             o chair_1\nf 1 2 3 4\n\
             o table\nf 5 6 7\nl 5 6\n\
             o Cube.003\nf 1 2 3\n\
             g\nusemtl sofa\nf 8 9 10\n",
        )
        .unwrap();
        let (scene, report) = load_scene_with_report(&path).unwrap();
        let classes: Vec<_> = scene.objects.iter().map(|o| o.class).collect();
        assert_eq!(classes, vec![CHAIR, TABLE, UNLABELED, SOFA]);

        let tri_points = |o: &SceneObject| expand(&o.shape);
        let chair = tri_points(&scene.objects[0]);
        assert_eq!(chair.len(), 2, "the quad is triangulated");
        let mut corners: Vec<[f32; 3]> = chair.iter().flatten().copied().collect();
        corners.sort_by(|a, b| a.partial_cmp(b).unwrap());
        corners.dedup();
        assert_eq!(
            corners,
            vec![
                [0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0]
            ]
        );
        assert_eq!(
            tri_points(&scene.objects[1]),
            vec![[[5.0, 0.0, 5.0], [6.0, 0.0, 5.0], [6.0, 0.0, 6.0]]]
        );
        assert_eq!(
            tri_points(&scene.objects[3]),
            vec![[[9.0, 1.0, 9.0], [9.0, 2.0, 9.0], [9.0, 2.0, 8.0]]]
        );
        assert_eq!(report.object_triangles, vec![2, 1, 1, 1]);
        assert_eq!(report.skipped_non_triangle, 1);
        assert_eq!(report.unmapped.len(), 1);
        assert_eq!(report.unmapped[0].object, 2);
        assert_eq!(report.unmapped_names(), vec!["Cube.003"]);
        assert_eq!(scene.name, "room");
    }

    #[test]
    fn obj_material_library_is_used_and_object_name_wins() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("m.mtl"), "newmtl Couch.002\nKd 1 0 0\n").unwrap();
        let path = dir.path().join("lib.OBJ");
        std::fs::write(
            &path,
            "mtllib m.mtl\nmtllib gone.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\n\
             o thing\nusemtl Couch.002\nf 1 2 3\n\
             o tv\nusemtl Couch.002\nf 1 2 3\n",
        )
        .unwrap();
        let (scene, report) = load_scene_with_report(&path).unwrap();
        let classes: Vec<_> = scene.objects.iter().map(|o| o.class).collect();
        assert_eq!(classes, vec![SOFA, TV_MONITOR]);
        assert_eq!(report.warnings.len(), 1, "{:?}", report.warnings);
        assert!(report.warnings[0].contains("gone.mtl"));
    }

    #[test]
    fn class_names_follow_the_rule() {
        assert_eq!(class_from_name("chair"), Some(CHAIR));
        assert_eq!(class_from_name("Chair.001"), Some(CHAIR));
        assert_eq!(class_from_name("chair_3"), Some(CHAIR));
        assert_eq!(class_from_name("tv_monitor"), Some(TV_MONITOR));
        assert_eq!(class_from_name("TV Monitor"), Some(TV_MONITOR));
        assert_eq!(class_from_name("chest-of-drawers"), Some(CHEST_OF_DRAWERS));
        assert_eq!(class_from_name("couch"), Some(SOFA));
        assert_eq!(class_from_name("mpcat40_5"), Some(TABLE));
        assert_eq!(class_from_name("class_5"), Some(TABLE));
        assert_eq!(class_from_name("5"), Some(TABLE));
        assert_eq!(class_from_name("banana"), None);
        assert_eq!(class_from_name(""), None);
        assert_eq!(class_from_name(".001"), None);
        assert_eq!(class_from_name("class_42"), None);
        assert_eq!(class_from_name("Chairs"), Some(CHAIR));
        assert_eq!(class_from_name("wall#2"), Some(WALL));
        assert_eq!(class_from_name("  Wall-3 "), Some(WALL));
        assert_eq!(class_from_name("unlabeled"), Some(UNLABELED));
        // Every export name maps back to its class.
        for c in mpcat40::CLASSES {
            assert_eq!(class_from_name(c.name), Some(c.id), "{}", c.name);
            assert_eq!(class_from_name(&format!("{}.007", c.name)), Some(c.id));
        }
        // Every synonym points at a real class.
        for (k, v) in SYNONYMS {
            assert!(mpcat40::class_by_name(v).is_some(), "{k} -> {v}");
            assert_eq!(class_from_name(k), mpcat40::class_by_name(v), "{k}");
        }
    }

    #[test]
    fn missing_file_is_an_io_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nope.glb");
        let err = load_scene(&path).unwrap_err();
        assert!(matches!(err, SceneFileError::Io { .. }), "{err}");
        assert!(err.to_string().contains("nope.glb"), "{err}");
    }

    #[test]
    fn unsupported_extension_is_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scan.ply");
        std::fs::write(&path, "ply\n").unwrap();
        let err = load_scene(&path).unwrap_err();
        assert!(
            matches!(err, SceneFileError::UnsupportedExtension { .. }),
            "{err}"
        );
        assert!(err.to_string().contains("scan.ply"), "{err}");
        let err = load_scene(Path::new("no_extension")).unwrap_err();
        assert!(matches!(err, SceneFileError::UnsupportedExtension { .. }));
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
    fn nan_vertex_is_bad_geometry() {
        let mut scene = sample_scene();
        if let ObjectShape::Mesh { vertices, .. } = &mut scene.objects[4].shape {
            vertices[1][2] = f32::NAN;
        }
        let dir = tempfile::tempdir().unwrap();

        // export_glb refuses it...
        let path = dir.path().join("refused.glb");
        let err = export_glb(&scene, &path).unwrap_err();
        assert!(matches!(err, SceneFileError::BadGeometry { .. }), "{err}");
        assert!(!path.exists());

        // ...and a file holding it does not load.
        let path = dir.path().join("nan.glb");
        std::fs::write(&path, export_glb_bytes(&scene)).unwrap();
        let err = load_scene(&path).unwrap_err();
        assert!(matches!(err, SceneFileError::BadGeometry { .. }), "{err}");
        let msg = err.to_string();
        assert!(msg.contains("nan.glb") && msg.contains("sofa"), "{msg}");

        let path = dir.path().join("nan.obj");
        std::fs::write(&path, "o chair\nv 0 0 0\nv NaN 0 0\nv 0 1 0\nf 1 2 3\n").unwrap();
        let err = load_scene(&path).unwrap_err();
        assert!(matches!(err, SceneFileError::BadGeometry { .. }), "{err}");
        assert!(err.to_string().contains("nan.obj"), "{err}");
    }

    #[test]
    fn index_out_of_range_is_bad_geometry() {
        // A hand-made GLB: 3 vertices, indices 0 1 7.
        let mut bin = Vec::new();
        for c in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
            bin.extend_from_slice(&c.to_le_bytes());
        }
        for i in [0u32, 1, 7] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        let json_text = json!({
            "asset": {"version": "2.0"},
            "scenes": [{"nodes": [0]}],
            "nodes": [{"name": "door", "mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                 "min": [0, 0, 0], "max": [1, 1, 0]},
                {"bufferView": 1, "componentType": 5125, "count": 3, "type": "SCALAR"}
            ],
            "bufferViews": [
                {"buffer": 0, "byteOffset": 0, "byteLength": 36},
                {"buffer": 0, "byteOffset": 36, "byteLength": 12}
            ],
            "buffers": [{"byteLength": 48}]
        });
        let bytes = write_glb(&serde_json::to_vec(&json_text).unwrap(), Some(&bin));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("oob.glb");
        std::fs::write(&path, bytes).unwrap();
        let err = load_scene(&path).unwrap_err();
        assert!(matches!(err, SceneFileError::BadGeometry { .. }), "{err}");
        let msg = err.to_string();
        assert!(
            msg.contains("oob.glb") && msg.contains("door") && msg.contains('7'),
            "{msg}"
        );

        let path = dir.path().join("oob.obj");
        std::fs::write(&path, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
        let err = load_scene(&path).unwrap_err();
        assert!(matches!(err, SceneFileError::BadGeometry { .. }), "{err}");
        assert!(err.to_string().contains("oob.obj"), "{err}");

        // export_glb checks indices too.
        let scene = Scene {
            name: "x".into(),
            rooms: vec![],
            objects: vec![SceneObject {
                class: CHAIR,
                shape: ObjectShape::Mesh {
                    vertices: vec![[0.0; 3]],
                    triangles: vec![[0, 0, 3]],
                },
            }],
        };
        let err = export_glb(&scene, &dir.path().join("bad.glb")).unwrap_err();
        assert!(matches!(err, SceneFileError::BadGeometry { .. }), "{err}");
        assert!(err.to_string().contains("bad.glb"), "{err}");
    }

    #[test]
    fn mirrored_node_keeps_triangles_facing_outwards() {
        let scene = Scene {
            name: "m".into(),
            rooms: vec![],
            objects: vec![SceneObject::boxed(CHAIR, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])],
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
