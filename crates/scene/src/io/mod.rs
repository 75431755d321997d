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
#[cfg(test)]
mod test_support;

pub use class_names::class_from_name;
pub use export::{export_glb, export_glb_bytes};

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
    let objects = match kind {
        FileKind::Gltf => gltf_import::load_gltf(path, &bytes, &mut report)?,
        FileKind::Obj => obj::load_obj(path, &bytes, &mut report)?,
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
}
