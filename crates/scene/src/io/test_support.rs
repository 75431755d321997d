//! Test helpers shared by the scene-file tests: a small sample scene and
//! ways to look at loaded meshes.

use crate::{ObjectShape, Scene, SceneObject};
use mast_msgs::mpcat40::{CHAIR, SOFA, TABLE, WALL};

pub(super) fn sample_scene() -> Scene {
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
                colour: None,
            },
        ],
        textures: Vec::new(),
    }
}

/// Every triangle as three positions.
pub(super) fn expand(shape: &ObjectShape) -> Vec<[[f32; 3]; 3]> {
    let (v, t) = shape.to_triangles();
    t.iter().map(|tri| tri.map(|k| v[k as usize])).collect()
}

pub(super) fn assert_close(a: [f32; 3], b: [f32; 3], eps: f32) {
    for k in 0..3 {
        assert!((a[k] - b[k]).abs() <= eps, "{a:?} != {b:?}");
    }
}

pub(super) fn mesh_of(o: &SceneObject) -> (&Vec<[f32; 3]>, &Vec<[u32; 3]>) {
    match &o.shape {
        ObjectShape::Mesh {
            vertices,
            triangles,
        } => (vertices, triangles),
        other => panic!("expected a mesh, got {other:?}"),
    }
}
