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
//!
//! The code is split by format: `export` writes GLB, `gltf_import` and
//! `obj` read files, `class_names` holds the naming rule; this module holds
//! the error and report types and the entry points that pick a reader by
//! extension.
//!
//! [`ObjectShape::Mesh`]: crate::ObjectShape::Mesh

mod class_names;
mod export;
mod gltf_import;
mod obj;
mod semantic;
#[cfg(test)]
mod test_support;

pub use class_names::class_from_name;
pub use export::{export_glb, export_glb_bytes};
pub use semantic::{category_class, SemanticReport};

use std::path::{Path, PathBuf};

use mast_msgs::mpcat40::{ClassId, NUM_CLASSES, UNLABELED};

use crate::Scene;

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
    /// An HM3D-style semantic table (`ID.semantic.txt`) that cannot be
    /// read: `line` is 1-based.
    #[error("{}:{line}: {msg}", .path.display())]
    Semantic {
        path: PathBuf,
        line: usize,
        msg: String,
    },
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
    /// Where the labels came from an HM3D-style semantic mesh and table
    /// beside the file: what that did.
    pub semantic: Option<SemanticReport>,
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

/// Loads a scene from `.glb`, `.gltf` or `.obj` (by extension,
/// case-insensitive); see [`load_scene_with_report`].
pub fn load_scene(path: &Path) -> Result<Scene, SceneFileError> {
    load_scene_with_report(path).map(|(scene, _)| scene)
}

/// Loads a scene and reports what was unmapped or skipped.
///
/// Every object becomes an [`ObjectShape::Mesh`] in world coordinates,
/// holding only the vertices its triangles use. `Scene::name` is the file
/// stem and `Scene::rooms` is empty.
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
///
/// [`ObjectShape::Mesh`]: crate::ObjectShape::Mesh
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
    let (mut objects, textures) = match kind {
        FileKind::Gltf => gltf_import::load_gltf(path, &bytes, &mut report)?,
        FileKind::Obj => (obj::load_obj(path, &bytes, &mut report)?, Vec::new()),
    };
    if let Some(sidecar) = semantic::sidecar(path) {
        let read = |p: &Path| {
            std::fs::read(p).map_err(|source| SceneFileError::Io {
                path: p.to_owned(),
                source,
            })
        };
        let table_bytes = read(&sidecar.table)?;
        let table = semantic::parse_table(&sidecar.table, &String::from_utf8_lossy(&table_bytes))?;
        let (labels, _) =
            gltf_import::load_gltf(&sidecar.mesh, &read(&sidecar.mesh)?, &mut LoadReport::new())?;
        let mut done = SemanticReport {
            table: sidecar.table.clone(),
            ..Default::default()
        };
        objects = semantic::label(objects, &labels, &table, &mut done);
        // The objects were split by class: count them again.
        let warnings = std::mem::take(&mut report.warnings);
        report = LoadReport::new();
        report.warnings = warnings;
        for o in &objects {
            let n = match &o.shape {
                crate::ObjectShape::Mesh { triangles, .. } => triangles.len(),
                crate::ObjectShape::Box { .. } => 12,
            };
            report.object_triangles.push(n);
            if let Some(c) = report.class_triangles.get_mut(o.class as usize) {
                *c += n;
            }
            report.triangles += n;
        }
        report.semantic = Some(done);
    }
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
            textures,
        },
        report,
    ))
}

enum FileKind {
    Gltf,
    Obj,
}

#[cfg(test)]
mod tests {
    use super::export::write_glb;
    use super::test_support::{assert_close, expand, sample_scene};
    use super::*;
    use crate::{ObjectShape, SceneObject};
    use mast_msgs::mpcat40::{CHAIR, SOFA, TABLE, WALL};
    use serde_json::json;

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
    fn empty_scene_exports_and_loading_it_is_an_error() {
        let bytes = export_glb_bytes(&Scene::default());
        gltf::Gltf::from_slice(&bytes).expect("valid even without nodes");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty.glb");
        std::fs::write(&path, bytes).unwrap();
        let err = load_scene(&path).unwrap_err();
        assert!(matches!(err, SceneFileError::EmptyScene { .. }), "{err}");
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

    /// A GLB of one node per `(triangles, RGB)`, each with `COLOR_0` (RGBA
    /// bytes, normalised) of its colour on every vertex: an HM3D-style
    /// semantic mesh.
    fn vertex_coloured_glb(objects: &[(Vec<[f32; 3]>, [u8; 3])]) -> Vec<u8> {
        let mut bin = Vec::new();
        let (mut nodes, mut meshes, mut accessors, mut views) = (vec![], vec![], vec![], vec![]);
        for (k, (corners, rgb)) in objects.iter().enumerate() {
            let at = bin.len();
            for p in corners {
                for c in p {
                    bin.extend_from_slice(&c.to_le_bytes());
                }
            }
            let colours = bin.len();
            for _ in corners {
                bin.extend_from_slice(&[rgb[0], rgb[1], rgb[2], 255]);
            }
            views.push(json!({"buffer": 0, "byteOffset": at, "byteLength": colours - at}));
            views
                .push(json!({"buffer": 0, "byteOffset": colours, "byteLength": 4 * corners.len()}));
            let lo = [0, 1, 2].map(|i| corners.iter().map(|p| p[i]).fold(f32::INFINITY, f32::min));
            let hi = [0, 1, 2].map(|i| {
                corners
                    .iter()
                    .map(|p| p[i])
                    .fold(f32::NEG_INFINITY, f32::max)
            });
            accessors.push(
                json!({"bufferView": 2 * k, "componentType": 5126, "count": corners.len(),
                                  "type": "VEC3", "min": lo, "max": hi}),
            );
            accessors.push(
                json!({"bufferView": 2 * k + 1, "componentType": 5121, "normalized": true,
                                  "count": corners.len(), "type": "VEC4"}),
            );
            meshes.push(
                json!({"primitives": [{"attributes": {"POSITION": 2 * k, "COLOR_0": 2 * k + 1}}]}),
            );
            nodes.push(json!({"mesh": k}));
        }
        let root = json!({
            "asset": {"version": "2.0"},
            "scenes": [{"nodes": (0..objects.len()).collect::<Vec<_>>()}],
            "nodes": nodes, "meshes": meshes, "accessors": accessors, "bufferViews": views,
            "buffers": [{"byteLength": bin.len()}]
        });
        write_glb(&serde_json::to_vec(&root).unwrap(), Some(&bin))
    }

    #[test]
    fn an_hm3d_semantic_mesh_and_table_beside_the_scene_label_it() {
        use mast_msgs::mpcat40::{CABINET, UNLABELED};
        // The scene: two unlabelled boxes 3 m apart, as a textured scan
        // would come (no names that map).
        let boxes = [
            SceneObject::boxed(UNLABELED, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]),
            SceneObject::boxed(UNLABELED, [3.0, 0.0, 0.0], [4.0, 1.0, 1.0]),
        ];
        let scene = Scene {
            name: "scan".into(),
            objects: boxes.to_vec(),
            ..Default::default()
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ROOM.basis.glb");
        export_glb(&scene, &path).unwrap();
        // Without the sidecar: unlabelled.
        let (plain, report) = load_scene_with_report(&path).unwrap();
        assert!(plain.objects.iter().all(|o| o.class == UNLABELED));
        assert_eq!(report.semantic, None);
        // The semantic mesh: the same boxes' triangles, coloured by object.
        let corners = |o: &SceneObject| {
            let (v, t) = o.shape.to_triangles();
            t.iter()
                .flat_map(|t| t.map(|k| v[k as usize]))
                .collect::<Vec<_>>()
        };
        std::fs::write(
            dir.path().join("ROOM.semantic.glb"),
            vertex_coloured_glb(&[
                (corners(&boxes[0]), [0x11, 0x22, 0x33]),
                (corners(&boxes[1]), [0x44, 0x55, 0x66]),
            ]),
        )
        .unwrap();
        std::fs::write(
            dir.path().join("ROOM.semantic.txt"),
            "HM3D Semantic Annotations\n1,112233,\"kitchen cabinet\",0\n2,445566,\"mystery thing\",0\n",
        )
        .unwrap();
        let (labelled, report) = load_scene_with_report(&path).unwrap();
        let classes: Vec<_> = labelled.objects.iter().map(|o| o.class).collect();
        assert_eq!(classes, [CABINET, UNLABELED]);
        let sem = report.semantic.as_ref().unwrap();
        assert_eq!(
            (
                sem.annotations,
                sem.far_triangles,
                sem.unknown_colour_triangles
            ),
            (2, 0, 0)
        );
        assert_eq!(sem.unmapped_categories, ["mystery thing"]);
        assert_eq!(report.triangles, 24);
        assert_eq!(report.class_triangles[CABINET as usize], 12);
        // A broken table stops the load and says where.
        std::fs::write(dir.path().join("ROOM.semantic.txt"), "1,11223,\"wall\",0\n").unwrap();
        let msg = load_scene(&path).unwrap_err().to_string();
        assert!(
            msg.contains("ROOM.semantic.txt:1:") && msg.contains("six hex digits"),
            "{msg}"
        );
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
                colour: None,
            }],
            textures: Vec::new(),
        };
        let err = export_glb(&scene, &dir.path().join("bad.glb")).unwrap_err();
        assert!(matches!(err, SceneFileError::BadGeometry { .. }), "{err}");
        assert!(err.to_string().contains("bad.glb"), "{err}");
    }
}
