//! OBJ import through tobj: faces triangulated, one labelled mesh object
//! per object/group and material, named by the `o`/`g` name or else the
//! `usemtl` name (which counts even when no `.mtl` file defines it).

use std::io::BufRead;
use std::path::Path;

use super::class_names::class_of_names;
use super::{LoadReport, SceneFileError};
use crate::{ObjectShape, SceneObject};

/// A material-library name no real file can have: the OBJ loader gets it as
/// an extra `mtllib` line, and it resolves to one empty material per
/// `usemtl` name, so that material names survive without a `.mtl` file.
const USEMTL_STUB: &str = "\u{1}mast-usemtl-names";

pub(super) fn load_obj(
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
            colour: None,
        });
    }
    Ok(objects)
}

#[cfg(test)]
mod tests {
    use crate::io::load_scene_with_report;
    use crate::io::test_support::expand;
    use crate::SceneObject;
    use mast_msgs::mpcat40::{CHAIR, SOFA, TABLE, TV_MONITOR, UNLABELED};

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
}
