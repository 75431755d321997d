//! Labelled indoor scenes: what the simulator ray-casts, the mapper is tested
//! against and the exporters write.
//!
//! A [`Scene`] is a list of [`SceneObject`]s, each one solid thing (a wall
//! segment, a bed, a door frame) with one mpcat40 class. Coordinates are world
//! metres, **Y up**, the floor at `y = 0`; generated houses span
//! `x ∈ [0, width]`, `z ∈ [0, depth]`.
//!
//! Scenes come from the seeded house generator ([`house`]) or from glTF/OBJ
//! files ([`io`]), and [`split`] maps a dataset split and house index to a
//! generator seed so that splits never share a house.

pub mod house;
pub mod io;
pub mod split;
mod surface;

pub use surface::{BaseColour, Filter, LinearTexture, Sampler, Texture, TextureMap, Wrap};

use mast_msgs::mpcat40::ClassId;
use serde::{Deserialize, Serialize};

/// The shape of one object, in world coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ObjectShape {
    /// An axis-aligned box (the generator builds everything from these).
    Box { min: [f32; 3], max: [f32; 3] },
    /// A triangle mesh (what files load into). Triangles index `vertices`.
    Mesh {
        vertices: Vec<[f32; 3]>,
        triangles: Vec<[u32; 3]>,
    },
}

/// One labelled solid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneObject {
    /// mpcat40 class id of every surface of the object.
    pub class: ClassId,
    /// Geometry in world metres.
    pub shape: ObjectShape,
    /// The colour a scene file gives the object (meshes only); `None`: the
    /// renderer's material for its class.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub colour: Option<BaseColour>,
}

/// What a room is used for; decides the furniture it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RoomKind {
    LivingRoom,
    Kitchen,
    DiningRoom,
    Bedroom,
    Bathroom,
    Office,
    Corridor,
}

impl RoomKind {
    /// Lower-case name, as written in files and logs.
    pub fn name(self) -> &'static str {
        match self {
            RoomKind::LivingRoom => "living_room",
            RoomKind::Kitchen => "kitchen",
            RoomKind::DiningRoom => "dining_room",
            RoomKind::Bedroom => "bedroom",
            RoomKind::Bathroom => "bathroom",
            RoomKind::Office => "office",
            RoomKind::Corridor => "corridor",
        }
    }
}

/// A room of a generated floor plan: an axis-aligned rectangle on the floor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Room {
    pub kind: RoomKind,
    /// `[x, z]` of the corner with the smallest coordinates (inner wall faces).
    pub min: [f32; 2],
    /// `[x, z]` of the opposite corner.
    pub max: [f32; 2],
}

/// A labelled scene.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Scene {
    /// A human-readable name (`val/house-3`, or the file stem).
    pub name: String,
    /// Every solid of the scene.
    pub objects: Vec<SceneObject>,
    /// Rooms, when the scene came from the generator (empty for loaded files).
    pub rooms: Vec<Room>,
    /// The images objects' [`BaseColour`]s look up (loaded files only).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub textures: Vec<Texture>,
}

impl SceneObject {
    /// An axis-aligned box of class `class`.
    pub fn boxed(class: ClassId, min: [f32; 3], max: [f32; 3]) -> SceneObject {
        SceneObject {
            class,
            shape: ObjectShape::Box { min, max },
            colour: None,
        }
    }

    /// The same object as a triangle mesh (what a file round trip gives).
    pub fn to_mesh(&self) -> SceneObject {
        let (vertices, triangles) = self.shape.to_triangles();
        SceneObject {
            class: self.class,
            shape: ObjectShape::Mesh {
                vertices,
                triangles,
            },
            // A box's 8 corners are not a mesh's vertices; a mesh keeps its own.
            colour: match self.shape {
                ObjectShape::Mesh { .. } => self.colour.clone(),
                ObjectShape::Box { .. } => None,
            },
        }
    }
}

impl ObjectShape {
    /// The smallest axis-aligned box holding the shape, as `(min, max)`.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        match self {
            ObjectShape::Box { min, max } => (*min, *max),
            ObjectShape::Mesh { vertices, .. } => {
                let mut lo = [f32::INFINITY; 3];
                let mut hi = [f32::NEG_INFINITY; 3];
                for v in vertices {
                    for k in 0..3 {
                        lo[k] = lo[k].min(v[k]);
                        hi[k] = hi[k].max(v[k]);
                    }
                }
                (lo, hi)
            }
        }
    }

    /// The shape as triangles (a box gives 12, wound counter-clockwise seen
    /// from outside), in world coordinates.
    pub fn to_triangles(&self) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        match self {
            ObjectShape::Mesh {
                vertices,
                triangles,
            } => (vertices.clone(), triangles.clone()),
            ObjectShape::Box { min, max } => {
                let (a, b) = (*min, *max);
                let v = vec![
                    [a[0], a[1], a[2]],
                    [b[0], a[1], a[2]],
                    [b[0], b[1], a[2]],
                    [a[0], b[1], a[2]],
                    [a[0], a[1], b[2]],
                    [b[0], a[1], b[2]],
                    [b[0], b[1], b[2]],
                    [a[0], b[1], b[2]],
                ];
                let t = vec![
                    [0, 3, 2],
                    [0, 2, 1], // -z
                    [4, 5, 6],
                    [4, 6, 7], // +z
                    [0, 4, 7],
                    [0, 7, 3], // -x
                    [1, 2, 6],
                    [1, 6, 5], // +x
                    [0, 1, 5],
                    [0, 5, 4], // -y
                    [3, 7, 6],
                    [3, 6, 2], // +y
                ];
                (v, t)
            }
        }
    }
}

impl Scene {
    /// Bounds of the whole scene, `(min, max)`; `None` when it has no object.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let mut it = self.objects.iter().map(|o| o.shape.bounds());
        let first = it.next()?;
        Some(it.fold(first, |(lo, hi), (a, b)| {
            (
                [lo[0].min(a[0]), lo[1].min(a[1]), lo[2].min(a[2])],
                [hi[0].max(b[0]), hi[1].max(b[1]), hi[2].max(b[2])],
            )
        }))
    }

    /// A 64-bit fingerprint of the geometry and labels (FNV-1a over the
    /// objects' classes and coordinates), used to check that splits share no
    /// house and that generation is deterministic.
    pub fn fingerprint(&self) -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for b in bytes {
                h ^= *b as u64;
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        };
        for o in &self.objects {
            eat(&[o.class]);
            let (v, t) = o.shape.to_triangles();
            for p in v {
                for c in p {
                    eat(&c.to_bits().to_le_bytes());
                }
            }
            for tri in t {
                for i in tri {
                    eat(&i.to_le_bytes());
                }
            }
        }
        h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_triangles_face_outwards() {
        let shape = ObjectShape::Box {
            min: [0.0, 0.0, 0.0],
            max: [1.0, 2.0, 3.0],
        };
        let (v, t) = shape.to_triangles();
        assert_eq!(t.len(), 12);
        let centre = [0.5f32, 1.0, 1.5];
        for tri in t {
            let [a, b, c] = tri.map(|i| v[i as usize]);
            let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            let out = [a[0] - centre[0], a[1] - centre[1], a[2] - centre[2]];
            let dot = n[0] * out[0] + n[1] * out[1] + n[2] * out[2];
            assert!(dot > 0.0, "triangle {tri:?} faces inwards");
        }
    }

    #[test]
    fn splits_share_no_house() {
        use crate::split::Split;
        let params = house::HouseParams::default();
        let mut seen = std::collections::HashMap::new();
        for split in Split::ALL {
            for k in 0..25 {
                let f = house::generate(split.house_seed(k), &params).fingerprint();
                if let Some(prev) = seen.insert(f, (split, k)) {
                    panic!("{split} house {k} is the same house as {prev:?}");
                }
            }
        }
        assert_eq!(seen.len(), 75);
    }

    #[test]
    fn bounds_cover_all_objects() {
        let scene = Scene {
            name: "t".into(),
            rooms: vec![],
            objects: vec![
                SceneObject {
                    class: 1,
                    shape: ObjectShape::Box {
                        min: [0.0, 0.0, 0.0],
                        max: [1.0, 1.0, 1.0],
                    },
                    colour: None,
                },
                SceneObject {
                    class: 2,
                    shape: ObjectShape::Mesh {
                        vertices: vec![[-1.0, 0.5, 2.0], [0.0, 3.0, 0.0], [0.5, 0.5, 0.5]],
                        triangles: vec![[0, 1, 2]],
                    },
                    colour: None,
                },
            ],
            textures: Vec::new(),
        };
        assert_eq!(scene.bounds(), Some(([-1.0, 0.0, 0.0], [1.0, 3.0, 2.0])));
        assert_eq!(Scene::default().bounds(), None);
    }
}
