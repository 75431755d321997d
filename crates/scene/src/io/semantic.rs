//! HM3D-style semantic annotations: a vertex-coloured semantic mesh
//! (`ID.semantic.glb`) and its table (`ID.semantic.txt`: object id, hex
//! colour, "category name", region id), found beside the scene file
//! `ID.glb` or `ID.basis.glb`, label the scene's triangles.
//!
//! The two meshes are one scan, coloured two ways, but not triangle for
//! triangle the same, so each triangle of the scene takes the class of the
//! semantic triangle nearest its centroid, found through a uniform grid; the
//! scene's objects are then split by class. Category names map to mpcat40
//! by [`category_class`]: the naming rule of scene files, then the name's
//! last word (`kitchen cabinet` → `cabinet`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use mast_msgs::mpcat40::{ClassId, UNLABELED};

use super::class_names::class_from_name;
use super::SceneFileError;
use crate::{BaseColour, ObjectShape, SceneObject, TextureMap};

/// Grid cell of the nearest-triangle search, metres (scan triangles are a
/// few centimetres across).
const CELL: f32 = 0.25;

/// A scene triangle whose nearest semantic triangle is farther than this is
/// left `UNLABELED`, metres: the meshes disagree there.
const MAX_DISTANCE: f32 = 0.5;

/// The semantic mesh and table beside a scene file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sidecar {
    pub mesh: PathBuf,
    pub table: PathBuf,
}

/// What labelling from a sidecar did (in [`LoadReport::semantic`](super::LoadReport::semantic)).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SemanticReport {
    /// The table that was read.
    pub table: PathBuf,
    /// Its annotated objects.
    pub annotations: usize,
    /// Scene triangles with no semantic triangle within 0.5 m, left
    /// `UNLABELED`.
    pub far_triangles: usize,
    /// Semantic triangles whose colour is not in the table.
    pub unknown_colour_triangles: usize,
    /// Category names that map to no mpcat40 class (their objects are
    /// `UNLABELED`), each once, in table order.
    pub unmapped_categories: Vec<String>,
}

/// The semantic mesh and table for scene file `path`, when both are there:
/// `ID.semantic.glb` and `ID.semantic.txt` for `ID.glb`, `ID.gltf` or
/// `ID.basis.glb`. A semantic mesh itself has none.
pub fn sidecar(path: &Path) -> Option<Sidecar> {
    let name = path.file_name()?.to_str()?;
    let lower = name.to_ascii_lowercase();
    let stem_len = if lower.ends_with(".glb") || lower.ends_with(".gltf") {
        name.rfind('.')?
    } else {
        return None;
    };
    let stem = &name[..stem_len];
    if stem.to_ascii_lowercase().ends_with(".semantic") {
        return None;
    }
    let stem = stem
        .strip_suffix(".basis")
        .or_else(|| stem.strip_suffix(".BASIS"))
        .unwrap_or(stem);
    let dir = path.parent().unwrap_or(Path::new("."));
    let mesh = dir.join(format!("{stem}.semantic.glb"));
    let table = dir.join(format!("{stem}.semantic.txt"));
    (mesh.is_file() && table.is_file()).then_some(Sidecar { mesh, table })
}

/// The mpcat40 class of an annotation's category name: the scene files'
/// naming rule ([`class_from_name`]) on the whole name, else on its last
/// word (the head of an English compound: `kitchen cabinet`, `ceiling
/// lamp`, `shower wall`). `unknown` and names that map to nothing give
/// `None`.
pub fn category_class(name: &str) -> Option<ClassId> {
    class_from_name(name).or_else(|| {
        name.split(|c: char| c.is_whitespace() || c == '_' || c == '-')
            .rfind(|w| !w.is_empty())
            .and_then(class_from_name)
    })
}

/// One object of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Annotation {
    pub id: u32,
    pub colour: [u8; 3],
    pub category: String,
}

/// Parses an HM3D semantic table: an optional header line (`HM3D Semantic
/// Annotations`), then `id,RRGGBB,"category",region` per line. Errors name
/// the file and the line.
pub fn parse_table(path: &Path, text: &str) -> Result<Vec<Annotation>, SceneFileError> {
    let mut out = Vec::new();
    let mut seen: HashMap<[u8; 3], usize> = HashMap::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if n == 0 && !line.starts_with(|c: char| c.is_ascii_digit()) {
            continue; // the header
        }
        let bad = |msg: String| SceneFileError::Semantic {
            path: path.to_owned(),
            line: n + 1,
            msg,
        };
        let mut parts = line.splitn(3, ',');
        let id = parts.next().unwrap_or("");
        let hex = parts.next().unwrap_or("").trim();
        let rest = parts.next().ok_or_else(|| {
            bad(format!(
                "expected id,RRGGBB,\"category\",region, got {line:?}"
            ))
        })?;
        let id: u32 = id
            .trim()
            .parse()
            .map_err(|_| bad(format!("object id {id:?} is not a number")))?;
        let hex = hex.trim_start_matches('#');
        if hex.len() != 6 || !hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(bad(format!("colour {hex:?} is not six hex digits")));
        }
        let byte = |k: usize| u8::from_str_radix(&hex[k..k + 2], 16).unwrap_or(0);
        let colour = [byte(0), byte(2), byte(4)];
        // The category is quoted and may hold commas; the region follows
        // the last comma.
        let (category, region) = rest
            .rsplit_once(',')
            .ok_or_else(|| bad("no region id after the category".into()))?;
        region
            .trim()
            .parse::<i64>()
            .map_err(|_| bad(format!("region {:?} is not a number", region.trim())))?;
        let category = category.trim();
        let category = category
            .strip_prefix('"')
            .and_then(|c| c.strip_suffix('"'))
            .unwrap_or(category)
            .to_string();
        if let Some(first) = seen.insert(colour, n + 1) {
            return Err(bad(format!(
                "colour {hex} is already object {} on line {first}",
                out.iter()
                    .find(|a: &&Annotation| a.colour == colour)
                    .map_or(0, |a| a.id)
            )));
        }
        out.push(Annotation {
            id,
            colour,
            category,
        });
    }
    if out.is_empty() {
        return Err(SceneFileError::Semantic {
            path: path.to_owned(),
            line: 0,
            msg: "no annotation in the table".into(),
        });
    }
    Ok(out)
}

/// A semantic triangle, for the search.
struct Labelled {
    a: [f32; 3],
    b: [f32; 3],
    c: [f32; 3],
    class: ClassId,
}

/// `objects` (the scene) split by the class each triangle takes from the
/// nearest triangle of `semantic` (the semantic mesh's objects, with
/// `COLOR_0`), through `table`.
pub fn label(
    objects: Vec<SceneObject>,
    semantic: &[SceneObject],
    table: &[Annotation],
    report: &mut SemanticReport,
) -> Vec<SceneObject> {
    report.annotations = table.len();
    let mut class_of_colour: HashMap<[u8; 3], ClassId> = HashMap::new();
    for a in table {
        let class = category_class(&a.category);
        if class.is_none() && !report.unmapped_categories.contains(&a.category) {
            report.unmapped_categories.push(a.category.clone());
        }
        class_of_colour.insert(a.colour, class.unwrap_or(UNLABELED));
    }
    // The semantic triangles, each in every grid cell its box overlaps.
    let mut tris: Vec<Labelled> = Vec::new();
    for o in semantic {
        let (
            ObjectShape::Mesh {
                vertices,
                triangles,
            },
            Some(colours),
        ) = (
            &o.shape,
            o.colour.as_ref().and_then(|c| c.vertex_colours.as_ref()),
        )
        else {
            continue;
        };
        for t in triangles {
            let rgb = colours[t[0] as usize].map(|c| (c * 255.0).round().clamp(0.0, 255.0) as u8);
            let class = class_of_colour.get(&rgb).copied().unwrap_or_else(|| {
                report.unknown_colour_triangles += 1;
                UNLABELED
            });
            let [a, b, c] = t.map(|k| vertices[k as usize]);
            tris.push(Labelled { a, b, c, class });
        }
    }
    let grid = Grid::new(&tris);
    let mut out = Vec::new();
    for o in objects {
        let ObjectShape::Mesh {
            vertices,
            triangles,
        } = &o.shape
        else {
            out.push(o);
            continue;
        };
        let classes: Vec<ClassId> = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|k| vertices[k as usize]);
                let p = [0, 1, 2].map(|i| (a[i] + b[i] + c[i]) / 3.0);
                grid.nearest(&tris, p).unwrap_or_else(|| {
                    report.far_triangles += 1;
                    UNLABELED
                })
            })
            .collect();
        let mut order: Vec<ClassId> = Vec::new();
        for &c in &classes {
            if !order.contains(&c) {
                order.push(c);
            }
        }
        for class in order {
            let picked: Vec<usize> = (0..triangles.len())
                .filter(|&i| classes[i] == class)
                .collect();
            out.push(sub_object(&o, vertices, triangles, &picked, class));
        }
    }
    out
}

/// The triangles `picked` of mesh object `o` as an object of class
/// `class`, holding only their vertices (and those vertices' colours).
fn sub_object(
    o: &SceneObject,
    vertices: &[[f32; 3]],
    triangles: &[[u32; 3]],
    picked: &[usize],
    class: ClassId,
) -> SceneObject {
    let mut remap = vec![u32::MAX; vertices.len()];
    let mut kept: Vec<u32> = Vec::new();
    let tris: Vec<[u32; 3]> = picked
        .iter()
        .map(|&i| {
            triangles[i].map(|k| {
                let slot = &mut remap[k as usize];
                if *slot == u32::MAX {
                    *slot = kept.len() as u32;
                    kept.push(k);
                }
                *slot
            })
        })
        .collect();
    let take = |v: &[[f32; 3]]| kept.iter().map(|&k| v[k as usize]).collect::<Vec<_>>();
    let colour = o.colour.as_ref().map(|c| BaseColour {
        factor: c.factor,
        vertex_colours: c.vertex_colours.as_deref().map(take),
        texture: c.texture.as_ref().map(|t| TextureMap {
            uvs: kept.iter().map(|&k| t.uvs[k as usize]).collect(),
            ..t.clone()
        }),
    });
    SceneObject {
        class,
        shape: ObjectShape::Mesh {
            vertices: take(vertices),
            triangles: tris,
        },
        colour,
    }
}

/// Semantic triangles bucketed by the grid cells their boxes overlap.
struct Grid {
    cells: HashMap<[i32; 3], Vec<u32>>,
}

fn cell_of(p: [f32; 3]) -> [i32; 3] {
    p.map(|v| (v / CELL).floor() as i32)
}

impl Grid {
    fn new(tris: &[Labelled]) -> Grid {
        let mut cells: HashMap<[i32; 3], Vec<u32>> = HashMap::new();
        for (i, t) in tris.iter().enumerate() {
            let lo = cell_of([0, 1, 2].map(|k| t.a[k].min(t.b[k]).min(t.c[k])));
            let hi = cell_of([0, 1, 2].map(|k| t.a[k].max(t.b[k]).max(t.c[k])));
            for x in lo[0]..=hi[0] {
                for y in lo[1]..=hi[1] {
                    for z in lo[2]..=hi[2] {
                        cells.entry([x, y, z]).or_default().push(i as u32);
                    }
                }
            }
        }
        Grid { cells }
    }

    /// The class of the triangle nearest `p` within [`MAX_DISTANCE`].
    fn nearest(&self, tris: &[Labelled], p: [f32; 3]) -> Option<ClassId> {
        let c = cell_of(p);
        let rings = (MAX_DISTANCE / CELL).ceil() as i32;
        let mut best: Option<(f32, ClassId)> = None;
        for r in 0..=rings {
            // Every triangle within r cells of p's cell has been seen once
            // ring r is done; one nearer than r·CELL cannot lie farther out.
            if best.is_some_and(|(d, _)| d <= (r - 1).max(0) as f32 * CELL) {
                break;
            }
            for x in -r..=r {
                for y in -r..=r {
                    for z in -r..=r {
                        if x.abs().max(y.abs()).max(z.abs()) != r {
                            continue;
                        }
                        let Some(list) = self.cells.get(&[c[0] + x, c[1] + y, c[2] + z]) else {
                            continue;
                        };
                        for &i in list {
                            let t = &tris[i as usize];
                            let d = point_triangle_distance(p, t.a, t.b, t.c);
                            if best.is_none_or(|(bd, _)| d < bd) {
                                best = Some((d, t.class));
                            }
                        }
                    }
                }
            }
        }
        best.filter(|&(d, _)| d <= MAX_DISTANCE).map(|(_, c)| c)
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Distance from `p` to triangle `abc` (the closest point by Voronoi
/// regions, Ericson's *Real-Time Collision Detection* §5.1.5).
fn point_triangle_distance(p: [f32; 3], a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> f32 {
    let at = |u: f32, e: [f32; 3], base: [f32; 3]| [0, 1, 2].map(|k| base[k] + u * e[k]);
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(p, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    let closest = if d1 <= 0.0 && d2 <= 0.0 {
        a
    } else {
        let bp = sub(p, b);
        let (d3, d4) = (dot(ab, bp), dot(ac, bp));
        let cp = sub(p, c);
        let (d5, d6) = (dot(ab, cp), dot(ac, cp));
        let vc = d1 * d4 - d3 * d2;
        let vb = d5 * d2 - d1 * d6;
        let va = d3 * d6 - d5 * d4;
        if d3 >= 0.0 && d4 <= d3 {
            b
        } else if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            at(d1 / (d1 - d3), ab, a)
        } else if d6 >= 0.0 && d5 <= d6 {
            c
        } else if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            at(d2 / (d2 - d6), ac, a)
        } else if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
            at((d4 - d3) / ((d4 - d3) + (d5 - d6)), sub(c, b), b)
        } else {
            let denom = 1.0 / (va + vb + vc);
            let (v, w) = (vb * denom, vc * denom);
            [0, 1, 2].map(|k| a[k] + ab[k] * v + ac[k] * w)
        }
    };
    let d = sub(p, closest);
    dot(d, d).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_msgs::mpcat40::{CABINET, FLOOR, LIGHTING, SOFA, WALL};

    #[test]
    fn category_names_map_whole_then_by_their_last_word() {
        assert_eq!(category_class("wall"), Some(WALL));
        assert_eq!(category_class("couch"), Some(SOFA));
        assert_eq!(category_class("kitchen cabinet"), Some(CABINET));
        assert_eq!(category_class("ceiling lamp"), Some(LIGHTING));
        assert_eq!(category_class("door frame"), category_class("door"));
        assert_eq!(category_class("unknown"), None);
        assert_eq!(category_class(""), None);
    }

    #[test]
    fn tables_parse_and_bad_lines_name_the_line() {
        let p = Path::new("x.semantic.txt");
        let t = parse_table(
            p,
            "HM3D Semantic Annotations\n1,9D8A1E,\"wall\",1\n2,#3b8a31,\"sofa, corner\",0\n\n",
        )
        .unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(
            t[1],
            Annotation {
                id: 2,
                colour: [0x3b, 0x8a, 0x31],
                category: "sofa, corner".into()
            }
        );
        for (text, line, what) in [
            (
                "1,9D8A1E,\"wall\",1\nx,000000,\"floor\",1\n",
                2,
                "not a number",
            ),
            ("1,9D8A1,\"wall\",1\n", 1, "six hex digits"),
            ("1,9D8A1E\n", 1, "expected id"),
            ("1,9D8A1E,\"wall\",one\n", 1, "region"),
            (
                "1,9D8A1E,\"wall\",1\n2,9d8a1e,\"floor\",1\n",
                2,
                "already object 1",
            ),
        ] {
            let msg = parse_table(p, text).unwrap_err().to_string();
            assert!(
                msg.contains(&format!("x.semantic.txt:{line}:")) && msg.contains(what),
                "{text:?}: {msg}"
            );
        }
        assert!(parse_table(p, "HM3D Semantic Annotations\n").is_err());
    }

    #[test]
    fn point_triangle_distance_matches_hand_computed_cases() {
        let (a, b, c) = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let d = |p| point_triangle_distance(p, a, b, c);
        assert!((d([0.2, 0.2, 0.5]) - 0.5).abs() < 1e-6, "above the face");
        assert!(
            (d([-1.0, -1.0, 0.0]) - 2f32.sqrt()).abs() < 1e-6,
            "corner a"
        );
        assert!((d([0.5, -2.0, 0.0]) - 2.0).abs() < 1e-6, "edge ab");
        assert!((d([1.0, 1.0, 0.0]) - 0.5f32.sqrt()).abs() < 1e-6, "edge bc");
        assert!((d([3.0, 0.0, 0.0]) - 2.0).abs() < 1e-6, "corner b");
    }

    /// Two 1 m × 1 m quads of the scene, one object, side by side on the
    /// floor plane; the semantic mesh covers them with four smaller
    /// triangles coloured as two objects, floor on the left and wall on the
    /// right, cut at x = 1 as the scene's are.
    #[test]
    fn scene_triangles_take_the_nearest_semantic_class_and_split() {
        let quad = |x0: f32| {
            let v = vec![
                [x0, 0.0, 0.0],
                [x0 + 1.0, 0.0, 0.0],
                [x0 + 1.0, 0.0, 1.0],
                [x0, 0.0, 1.0],
            ];
            (v, vec![[0u32, 2, 1], [0, 3, 2]])
        };
        let (mut vertices, mut triangles) = quad(0.0);
        let (v2, t2) = quad(1.0);
        triangles.extend(t2.iter().map(|t| t.map(|k| k + 4)));
        vertices.extend(v2);
        // The scene object carries vertex colours: they follow the split.
        let scene = vec![SceneObject {
            class: UNLABELED,
            colour: Some(BaseColour {
                factor: [1.0; 3],
                vertex_colours: Some((0..8).map(|k| [k as f32 / 8.0, 0.0, 0.0]).collect()),
                texture: None,
            }),
            shape: ObjectShape::Mesh {
                vertices,
                triangles,
            },
        }];
        let semantic_quad = |x0: f32, rgb: [u8; 3]| {
            let (v, t) = quad(x0);
            SceneObject {
                class: UNLABELED,
                colour: Some(BaseColour {
                    factor: [1.0; 3],
                    vertex_colours: Some(vec![rgb.map(|c| c as f32 / 255.0); 4]),
                    texture: None,
                }),
                // Slightly off the scene's surface, as a re-meshed scan is.
                shape: ObjectShape::Mesh {
                    vertices: v.into_iter().map(|p| [p[0], 0.01, p[2]]).collect(),
                    triangles: t,
                },
            }
        };
        let semantic = [
            semantic_quad(0.0, [10, 20, 30]),
            semantic_quad(1.0, [200, 100, 0]),
        ];
        let table = parse_table(
            Path::new("t.semantic.txt"),
            "1,0A141E,\"floor\",0\n2,C86400,\"wall\",0\n",
        )
        .unwrap();
        let mut report = SemanticReport::default();
        let out = label(scene, &semantic, &table, &mut report);
        assert_eq!(out.len(), 2, "split by class");
        assert_eq!((out[0].class, out[1].class), (FLOOR, WALL));
        for (o, x0) in out.iter().zip([0.0, 1.0]) {
            let ObjectShape::Mesh {
                vertices,
                triangles,
            } = &o.shape
            else {
                panic!()
            };
            assert_eq!((vertices.len(), triangles.len()), (4, 2));
            assert!(vertices.iter().all(|v| v[0] >= x0 && v[0] <= x0 + 1.0));
            // Vertex k of the original kept its colour k / 8.
            let cols = o.colour.as_ref().unwrap().vertex_colours.as_ref().unwrap();
            let first = if x0 == 0.0 { 0.0 } else { 4.0 };
            assert_eq!(cols[0][0], first / 8.0);
        }
        assert_eq!(report.far_triangles, 0);
        assert_eq!(report.annotations, 2);
        // Far from any semantic triangle: unlabelled and counted.
        let lone = SceneObject::boxed(WALL, [10.0, 0.0, 10.0], [11.0, 1.0, 11.0]).to_mesh();
        let out = label(vec![lone], &semantic, &table, &mut report);
        assert_eq!(out[0].class, UNLABELED);
        assert_eq!(report.far_triangles, 12);
    }

    #[test]
    fn sidecars_are_found_beside_the_scene_file() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        assert_eq!(sidecar(&d.join("ABC.basis.glb")), None, "nothing there yet");
        std::fs::write(d.join("ABC.semantic.glb"), b"").unwrap();
        std::fs::write(d.join("ABC.semantic.txt"), b"").unwrap();
        let want = Some(Sidecar {
            mesh: d.join("ABC.semantic.glb"),
            table: d.join("ABC.semantic.txt"),
        });
        assert_eq!(sidecar(&d.join("ABC.basis.glb")), want);
        assert_eq!(sidecar(&d.join("ABC.glb")), want);
        assert_eq!(
            sidecar(&d.join("ABC.semantic.glb")),
            None,
            "the semantic mesh itself"
        );
        assert_eq!(sidecar(&d.join("ABC.obj")), None);
    }
}
