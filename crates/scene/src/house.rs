//! Seeded multi-room house generator: a rectangular footprint is split into
//! typed rooms (living room, kitchen, bedrooms, bathroom, …), walled, linked
//! by doorways, given windows, and furnished by room kind, all from
//! axis-aligned boxes labelled with mpcat40 classes.
//!
//! The same seed and [`HouseParams`] always give the same [`Scene`], bit for
//! bit: all randomness comes from one `Pcg64Mcg` stream seeded with the seed,
//! consumed in a fixed order, and nothing iterates a hash map.
//!
//! # Conventions
//! World metres, **Y up**, the floor's top surface at `y = 0`, the house inside
//! `x ∈ [0, width]`, `z ∈ [0, depth]` (the outer faces of the exterior walls
//! sit 1 cm inside that rectangle so that window panes, which stand 1 cm proud
//! of both wall faces, stay inside it too). Walls are centred on the split
//! lines of the floor plan; a [`Room`]'s rectangle is the inner wall faces.
//!
//! # Navigability
//! The simulator's navigation grid (5 cm cells; a cell is blocked when a box
//! overlapping `y ∈ [0.1, 1.5]` lies within the agent radius, 0.1 m, of it)
//! must stay connected. Furniture is therefore placed against walls (dining
//! and kitchen tables are the only free-standing sets, centred with 0.8 m
//! and 0.7 m clearance), never in the 1 m keep-clear zone in front of a
//! doorway, and every candidate placement is checked on a per-room 5 cm grid
//! twice: at the agent radius (all free cells stay one component holding
//! every doorway) and at 0.3 m (paths at least 0.6 m wide keep linking every
//! doorway and at least 90% of the room's open floor). An item that fails is
//! moved, shrunk or skipped. Nothing overlaps anything else: stacked parts
//! (sink on counter, cushion on sofa, monitor on desk) only touch.

use crate::{ObjectShape, Room, RoomKind, Scene, SceneObject};
use mast_msgs::mpcat40::{
    ClassId, APPLIANCES, BATHTUB, BED, CABINET, CEILING, CHAIR, CHEST_OF_DRAWERS, COUNTER, CURTAIN,
    CUSHION, DOOR, FIREPLACE, FLOOR, LIGHTING, MIRROR, OBJECTS, PICTURE, PLANT, SHELVING, SHOWER,
    SINK, SOFA, TABLE, TOILET, TOWEL, TV_MONITOR, WALL, WINDOW,
};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

type Rng = Pcg64Mcg;

/// Cell size of the placement checker's grid (m), the simulator's.
const CELL: f32 = 0.05;
/// Agent radius (m): cells closer than this to an obstacle are blocked.
const AGENT_RADIUS: f32 = 0.1;
/// Half the width of the paths kept open between furniture (m).
const PATH_HALF_WIDTH: f32 = 0.3;
/// Share of the free cells at [`PATH_HALF_WIDTH`] that must stay linked to
/// the doorways (the rest, small alcoves, is still reachable by the agent).
const PATH_SHARE: f32 = 0.9;
/// Boxes overlapping this height band (m) are obstacles to the agent.
const NAV_Y_MIN: f32 = 0.1;
/// Top of the obstacle band (m), the agent's height.
const NAV_Y_MAX: f32 = 1.5;
/// Gap between furniture and the wall face it stands against (m).
const GAP: f32 = 0.02;
/// How far door frames and window panes stand proud of each wall face (m).
const PROUD: f32 = 0.01;
/// Width of a door jamb and height of the door head (m).
const JAMB: f32 = 0.05;
/// Spacing of candidate positions along a wall (m).
const STEP: f32 = 0.1;
/// Geometric tolerance (m).
const EPS: f32 = 1e-4;
/// Inset of the exterior walls' outer faces from the footprint rectangle (m).
const OUTER_INSET: f32 = 0.01;
/// Candidate placements of one item that may fail the navigation check
/// before the item is given up (bounds generation time).
const MAX_NAV_TRIES: usize = 40;
/// Smallest window-edge distance to a room corner (m).
const WINDOW_MARGIN: f32 = 0.45;

/// Generation parameters, all lengths in metres; `Default` gives sensible
/// houses (8–14 m a side, 4–9 rooms). Out-of-range values are clamped by
/// [`generate`] (e.g. `max_width < min_width` uses `min_width`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HouseParams {
    /// Smallest house extent along x. Default 8.0.
    pub min_width: f32,
    /// Largest house extent along x. Default 14.0.
    pub max_width: f32,
    /// Smallest house extent along z. Default 8.0.
    pub min_depth: f32,
    /// Largest house extent along z. Default 14.0.
    pub max_depth: f32,
    /// Fewest rooms (corridor included). Default 4. A house gets about one
    /// room per 12–18 m² of footprint, clamped to `[min_rooms, max_rooms]`
    /// (fewer when the footprint cannot hold that many rooms of
    /// `min_room_side`).
    pub min_rooms: usize,
    /// Most rooms (corridor included). Default 9.
    pub max_rooms: usize,
    /// Smallest inner side of a room other than a corridor. Default 2.4.
    pub min_room_side: f32,
    /// Smallest inner width of a corridor. Default 1.2.
    pub min_corridor_width: f32,
    /// Largest inner width of a corridor. Default 1.5.
    pub max_corridor_width: f32,
    /// Chance that a house of six or more rooms gets a corridor running its
    /// length, with rooms on both sides. Default 0.4.
    pub corridor_probability: f32,
    /// Floor-to-ceiling height; walls run from the floor to it. Default 2.6.
    pub wall_height: f32,
    /// Thickness of every wall. Default 0.1.
    pub wall_thickness: f32,
    /// Thickness of the floor slab (below `y = 0`) and of the ceiling slab
    /// (above `wall_height`). Default 0.1.
    pub slab_thickness: f32,
    /// Clear width of a doorway, between its jambs. Default 1.0.
    pub door_width: f32,
    /// Clear height of a doorway. Default 2.1.
    pub door_height: f32,
    /// Smallest distance from a doorway's frame to the corner of either room
    /// it joins. Default 0.3.
    pub door_margin: f32,
    /// Depth of the keep-clear zone in front of a doorway on both sides, as
    /// wide as the opening with its frame. Default 1.0.
    pub door_clearance: f32,
    /// Chance of a doorway beyond the spanning tree that connects all rooms
    /// (a second one with half this chance). Default 0.5.
    pub extra_door_probability: f32,
    /// Chance that a doorway gets an open door leaf, folded flat against the
    /// wall beside the opening. Default 0.7.
    pub door_leaf_probability: f32,
    /// Chance of a window on each exterior wall of a room other than a
    /// corridor (a room with an exterior wall long enough always gets at
    /// least one). Default 0.75.
    pub window_probability: f32,
    /// Window sill height (varies ±0.1 per window; bathrooms use 1.4).
    /// Default 0.9.
    pub window_sill: f32,
    /// Height of the top of the windows. Default 2.1.
    pub window_top: f32,
    /// Chance that a window (not in a bathroom) gets a curtain panel on each
    /// side. Default 0.5.
    pub curtain_probability: f32,
    /// Whether to furnish the rooms (furniture, decorations, lamps; door
    /// leaves and curtains come with the doorways and windows). Default true.
    pub furnish: bool,
}

impl Default for HouseParams {
    fn default() -> Self {
        HouseParams {
            min_width: 8.0,
            max_width: 14.0,
            min_depth: 8.0,
            max_depth: 14.0,
            min_rooms: 4,
            max_rooms: 9,
            min_room_side: 2.4,
            min_corridor_width: 1.2,
            max_corridor_width: 1.5,
            corridor_probability: 0.4,
            wall_height: 2.6,
            wall_thickness: 0.1,
            slab_thickness: 0.1,
            door_width: 1.0,
            door_height: 2.1,
            door_margin: 0.3,
            door_clearance: 1.0,
            extra_door_probability: 0.5,
            door_leaf_probability: 0.7,
            window_probability: 0.75,
            window_sill: 0.9,
            window_top: 2.1,
            curtain_probability: 0.5,
            furnish: true,
        }
    }
}

impl HouseParams {
    /// A copy with every value forced into a range the generator handles.
    fn sanitized(&self) -> HouseParams {
        let fin = |v: f32, d: f32| if v.is_finite() { v } else { d };
        let d = HouseParams::default();
        let mut p = self.clone();
        p.wall_thickness = fin(p.wall_thickness, d.wall_thickness).clamp(0.02, 0.5);
        p.slab_thickness = fin(p.slab_thickness, d.slab_thickness).clamp(0.01, 1.0);
        p.door_width = fin(p.door_width, d.door_width).clamp(0.6, 2.0);
        p.door_height = fin(p.door_height, d.door_height).clamp(1.6, 3.0);
        p.wall_height = fin(p.wall_height, d.wall_height).max(p.door_height + JAMB + 0.2);
        p.door_margin = fin(p.door_margin, d.door_margin).clamp(0.05, 2.0);
        p.door_clearance = fin(p.door_clearance, d.door_clearance).clamp(0.5, 2.0);
        p.min_room_side = fin(p.min_room_side, d.min_room_side).max(
            // a room side must hold a doorway with its margins and clearance
            (p.door_width + 2.0 * JAMB + 2.0 * p.door_margin).max(p.door_clearance + 0.7),
        );
        p.min_corridor_width = fin(p.min_corridor_width, d.min_corridor_width)
            .clamp(p.door_clearance + 0.2, p.min_room_side);
        p.max_corridor_width = fin(p.max_corridor_width, d.max_corridor_width)
            .clamp(p.min_corridor_width, p.min_room_side);
        let smallest = 2.0 * OUTER_INSET + p.wall_thickness * 2.0 + p.min_room_side;
        p.min_width = fin(p.min_width, d.min_width).clamp(smallest, 100.0);
        p.max_width = fin(p.max_width, d.max_width).clamp(p.min_width, 100.0);
        p.min_depth = fin(p.min_depth, d.min_depth).clamp(smallest, 100.0);
        p.max_depth = fin(p.max_depth, d.max_depth).clamp(p.min_depth, 100.0);
        p.min_rooms = p.min_rooms.clamp(1, 64);
        p.max_rooms = p.max_rooms.clamp(p.min_rooms, 64);
        let prob = |v: f32| {
            if v.is_finite() {
                v.clamp(0.0, 1.0)
            } else {
                0.0
            }
        };
        p.corridor_probability = prob(p.corridor_probability);
        p.extra_door_probability = prob(p.extra_door_probability);
        p.door_leaf_probability = prob(p.door_leaf_probability);
        p.window_probability = prob(p.window_probability);
        p.curtain_probability = prob(p.curtain_probability);
        p.window_top = fin(p.window_top, d.window_top).clamp(1.0, p.wall_height - 0.1);
        p.window_sill = fin(p.window_sill, d.window_sill).clamp(0.2, p.window_top - 0.4);
        p
    }
}

/// A doorway of a generated house.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Doorway {
    /// Indices (into [`FloorPlan::rooms`]) of the two rooms it joins.
    pub rooms: [usize; 2],
    /// `[x, z]` of the low corner of the clear opening through the wall
    /// (between the jambs, across the frame's full thickness).
    pub min: [f32; 2],
    /// `[x, z]` of the high corner of the clear opening.
    pub max: [f32; 2],
    /// Clear width between the jambs (m).
    pub width: f32,
    /// Clear height (m).
    pub height: f32,
    /// The keep-clear rectangles (`[min, max]`, each `[x, z]`) in front of
    /// the opening, `clear_zones[k]` inside `rooms[k]`; nothing that obstructs
    /// the agent stands in them.
    pub clear_zones: [[[f32; 2]; 2]; 2],
}

/// The floor plan behind a generated scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FloorPlan {
    /// Footprint extent along x (m).
    pub width: f32,
    /// Footprint extent along z (m).
    pub depth: f32,
    /// The rooms, as in [`Scene::rooms`].
    pub rooms: Vec<Room>,
    /// Every doorway; together they connect all rooms.
    pub doors: Vec<Doorway>,
    /// For each object of the scene (same order): the room it belongs to
    /// (furniture, wall decorations, lights, curtains, door leaves), or `None`
    /// for structure (slabs, walls, door frames, windows).
    pub object_rooms: Vec<Option<usize>>,
}

/// Builds a house from `seed`. Same seed and params give an identical
/// [`Scene`] (bit for bit); named `house-<seed as 16 hex digits>`.
pub fn generate(seed: u64, params: &HouseParams) -> Scene {
    generate_with_plan(seed, params).0
}

/// As [`generate`], also returning the [`FloorPlan`] (doorways, and which
/// room each object belongs to).
///
/// Room semantics: every kitchen gets a counter (with sink and appliances),
/// every bathroom a toilet and the living room a sofa (down to a one-seat
/// one), placed as a last resort with only the agent-radius check, not the
/// 0.6 m path check. They are skipped only when no wall position at all keeps
/// the doorways clear, which the tests have not seen happen with the default
/// parameters (1000 seeds). A room meant as a bedroom that cannot hold even a
/// single bed is furnished as an office instead, so every bedroom has a bed;
/// if that leaves no bedroom, an office or dining room that can hold a bed
/// becomes one.
pub fn generate_with_plan(seed: u64, params: &HouseParams) -> (Scene, FloorPlan) {
    let p = params.sanitized();
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let width = snap(uni(&mut rng, p.min_width, p.max_width)).max(p.min_width);
    let depth = snap(uni(&mut rng, p.min_depth, p.max_depth)).max(p.min_depth);
    let t = p.wall_thickness;
    let ht = t / 2.0;
    let h = p.wall_height;
    let outer = Rect {
        x0: OUTER_INSET + ht,
        z0: OUTER_INSET + ht,
        x1: width - OUTER_INSET - ht,
        z1: depth - OUTER_INSET - ht,
    };

    // --- floor plan ---
    let min_leaf = p.min_room_side + t;
    // about one room per 12–18 m² of footprint
    let per_room = uni(&mut rng, 12.0, 18.0);
    let n_rooms = ((width * depth / per_room).round() as usize).clamp(p.min_rooms, p.max_rooms);
    let leaves = split_plan(&mut rng, &p, outer, n_rooms, min_leaf);
    let kinds = assign_kinds(&mut rng, &leaves, t);
    let doors = choose_doors(&mut rng, &p, &leaves, &kinds);

    let mut out = Out::default();
    let s = p.slab_thickness;
    out.push(FLOOR, Aabb::new(0.0, -s, 0.0, width, 0.0, depth), None);
    out.push(CEILING, Aabb::new(0.0, h, 0.0, width, h + s, depth), None);

    let mut rooms: Vec<RoomCtx> = leaves
        .iter()
        .zip(&kinds)
        .enumerate()
        .map(|(i, (l, &k))| RoomCtx::new(i, k, l.r.shrink(ht), h))
        .collect();

    // --- doorways: frames, keep-clear zones, anchors ---
    let mut openings = Vec::new();
    let mut plan_doors = Vec::new();
    let fh = ht + PROUD;
    let dh = p.door_height;
    for d in &doors {
        openings.push(Opening {
            along_x: d.along_x,
            c: d.c,
            u0: d.cut0,
            u1: d.cut1,
            y0: 0.0,
            y1: dh + JAMB,
        });
        let jambs = [
            line_box(d.along_x, d.c, d.cut0, d.cut0 + JAMB, 0.0, dh, fh),
            line_box(d.along_x, d.c, d.cut1 - JAMB, d.cut1, 0.0, dh, fh),
        ];
        for j in jambs {
            out.push(DOOR, j, None);
        }
        out.push(
            DOOR,
            line_box(d.along_x, d.c, d.cut0, d.cut1, dh, dh + JAMB, fh),
            None,
        );
        let mut zones = [[[0.0; 2]; 2]; 2];
        for (k, &ri) in [d.a, d.b].iter().enumerate() {
            let sign = rooms[ri].side_sign(d.along_x, d.c);
            let face = d.c + sign * ht;
            let far = face + sign * p.door_clearance;
            let zone = line_rect(
                d.along_x,
                d.cut0,
                d.cut1,
                face.min(far),
                face.max(far),
                0.0,
                dh + 0.1,
            );
            zones[k] = [[zone.min[0], zone.min[2]], [zone.max[0], zone.max[2]]];
            let mid_u = 0.5 * (d.cut0 + d.cut1);
            let mid_n = face + sign * 0.5 * p.door_clearance;
            let anchor = if d.along_x {
                [mid_u, mid_n]
            } else {
                [mid_n, mid_u]
            };
            let rc = &mut rooms[ri];
            rc.keep.push(zone);
            rc.anchors.push(anchor);
            for j in &jambs {
                rc.add_structure(*j);
            }
        }
        let op = line_rect(
            d.along_x,
            d.cut0 + JAMB,
            d.cut1 - JAMB,
            d.c - fh,
            d.c + fh,
            0.0,
            dh,
        );
        plan_doors.push(Doorway {
            rooms: [d.a, d.b],
            min: [op.min[0], op.min[2]],
            max: [op.max[0], op.max[2]],
            width: d.cut1 - d.cut0 - 2.0 * JAMB,
            height: dh,
            clear_zones: zones,
        });
    }
    // open door leaves, folded flat against the wall beside the opening
    for d in &doors {
        if !chance(&mut rng, p.door_leaf_probability) {
            continue;
        }
        let mut options = [(d.a, true), (d.a, false), (d.b, true), (d.b, false)];
        shuffle(&mut rng, &mut options);
        for (ri, high_end) in options {
            let rc = &mut rooms[ri];
            let sign = rc.side_sign(d.along_x, d.c);
            let face = d.c + sign * ht;
            let (u0, u1) = if high_end {
                (d.cut1 + 0.01, d.cut1 + 0.01 + p.door_width)
            } else {
                (d.cut0 - 0.01 - p.door_width, d.cut0 - 0.01)
            };
            let n0 = face + sign * GAP;
            let n1 = face + sign * (GAP + 0.04);
            let leaf = line_rect(d.along_x, u0, u1, n0.min(n1), n0.max(n1), 0.01, dh - 0.01);
            if rc.place_at(&[(DOOR, leaf)], false) == Try::Ok {
                break;
            }
        }
    }

    // --- windows (and curtains) on exterior walls ---
    for (i, l) in leaves.iter().enumerate() {
        if kinds[i] == RoomKind::Corridor {
            continue;
        }
        add_windows(
            &mut rng,
            &p,
            &mut rooms[i],
            &l.r,
            &outer,
            &mut openings,
            &mut out,
        );
    }

    // --- walls, cut around the openings ---
    build_walls(&leaves, &openings, t, h, &mut out);

    // --- furniture ---
    if p.furnish {
        let bare: Vec<RoomCtx> = rooms.clone();
        for rc in rooms.iter_mut() {
            let before = rc.clone();
            furnish(rc, &mut rng);
            if rc.kind == RoomKind::Bedroom && !rc.has(BED) {
                // too cramped for a bed: an office instead
                *rc = before;
                rc.kind = RoomKind::Office;
                furnish(rc, &mut rng);
            }
        }
        if !rooms.iter().any(|r| r.kind == RoomKind::Bedroom) {
            // make a bedroom of the first office or dining room with space
            for (i, b) in bare.iter().enumerate() {
                if matches!(rooms[i].kind, RoomKind::Office | RoomKind::DiningRoom) {
                    let mut rc = b.clone();
                    rc.kind = RoomKind::Bedroom;
                    furnish(&mut rc, &mut rng);
                    if rc.has(BED) {
                        rooms[i] = rc;
                        break;
                    }
                }
            }
        }
    }
    for rc in &rooms {
        for (c, b) in &rc.items {
            out.push(*c, *b, Some(rc.idx));
        }
    }

    let room_list: Vec<Room> = rooms
        .iter()
        .map(|rc| Room {
            kind: rc.kind,
            min: [rc.r.x0, rc.r.z0],
            max: [rc.r.x1, rc.r.z1],
        })
        .collect();
    let scene = Scene {
        name: format!("house-{seed:016x}"),
        objects: out.objects,
        rooms: room_list.clone(),
    };
    let plan = FloorPlan {
        width,
        depth,
        rooms: room_list,
        doors: plan_doors,
        object_rooms: out.rooms,
    };
    (scene, plan)
}

// ---------------------------------------------------------------------------
// small helpers

fn uni(rng: &mut Rng, a: f32, b: f32) -> f32 {
    if b > a {
        rng.random_range(a..b)
    } else {
        a
    }
}

fn chance(rng: &mut Rng, p: f32) -> bool {
    rng.random::<f32>() < p
}

fn shuffle<T>(rng: &mut Rng, v: &mut [T]) {
    for i in (1..v.len()).rev() {
        let j = rng.random_range(0..=i);
        v.swap(i, j);
    }
}

/// Rounds to 5 cm.
fn snap(v: f32) -> f32 {
    (v / 0.05).round() * 0.05
}

/// A rectangle on the floor, `[x0, x1] × [z0, z1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Rect {
    x0: f32,
    z0: f32,
    x1: f32,
    z1: f32,
}

impl Rect {
    fn w(&self) -> f32 {
        self.x1 - self.x0
    }
    fn h(&self) -> f32 {
        self.z1 - self.z0
    }
    fn area(&self) -> f32 {
        self.w() * self.h()
    }
    fn shrink(&self, d: f32) -> Rect {
        Rect {
            x0: self.x0 + d,
            z0: self.z0 + d,
            x1: self.x1 - d,
            z1: self.z1 - d,
        }
    }
}

/// An axis-aligned box in world metres.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Aabb {
    min: [f32; 3],
    max: [f32; 3],
}

impl Aabb {
    /// The box spanning two corners, in any order.
    fn new(x0: f32, y0: f32, z0: f32, x1: f32, y1: f32, z1: f32) -> Aabb {
        Aabb {
            min: [x0.min(x1), y0.min(y1), z0.min(z1)],
            max: [x0.max(x1), y0.max(y1), z0.max(z1)],
        }
    }
    /// Whether the interiors intersect (touching faces do not count).
    fn overlaps(&self, o: &Aabb) -> bool {
        (0..3).all(|k| self.min[k] < o.max[k] - EPS && o.min[k] < self.max[k] - EPS)
    }
    /// Whether the box obstructs the agent (overlaps its height band).
    fn in_band(&self) -> bool {
        self.min[1] < NAV_Y_MAX && self.max[1] > NAV_Y_MIN
    }
}

/// A box along a wall line: `u` along the line, `n` across it.
fn line_rect(along_x: bool, u0: f32, u1: f32, n0: f32, n1: f32, y0: f32, y1: f32) -> Aabb {
    if along_x {
        Aabb::new(u0, y0, n0, u1, y1, n1)
    } else {
        Aabb::new(n0, y0, u0, n1, y1, u1)
    }
}

/// A box centred on the wall line at `c`, `half` thick on each side.
fn line_box(along_x: bool, c: f32, u0: f32, u1: f32, y0: f32, y1: f32, half: f32) -> Aabb {
    line_rect(along_x, u0, u1, c - half, c + half, y0, y1)
}

/// The scene's objects as they are emitted.
#[derive(Default)]
struct Out {
    objects: Vec<SceneObject>,
    rooms: Vec<Option<usize>>,
}

impl Out {
    /// Adds a box; degenerate or non-finite boxes are dropped.
    fn push(&mut self, class: ClassId, b: Aabb, room: Option<usize>) {
        let ok = (0..3)
            .all(|k| b.min[k].is_finite() && b.max[k].is_finite() && b.max[k] - b.min[k] > 1e-3);
        if ok {
            self.objects.push(SceneObject {
                class,
                shape: ObjectShape::Box {
                    min: b.min,
                    max: b.max,
                },
            });
            self.rooms.push(room);
        }
    }
}

// ---------------------------------------------------------------------------
// floor plan

/// A leaf of the split: a room's rectangle on the wall centre lines.
#[derive(Debug, Clone, Copy)]
struct Leaf {
    r: Rect,
    corridor: bool,
}

/// Splits `outer` (wall centre lines) into about `n` leaves, each side at
/// least `min_leaf`, optionally with a corridor strip first.
fn split_plan(rng: &mut Rng, p: &HouseParams, outer: Rect, n: usize, min_leaf: f32) -> Vec<Leaf> {
    let t = p.wall_thickness;
    let mut leaves = vec![Leaf {
        r: outer,
        corridor: false,
    }];
    if n >= 6 && chance(rng, p.corridor_probability) {
        let cw = uni(rng, p.min_corridor_width, p.max_corridor_width) + t;
        let strip = min_leaf.max(3.0 + t);
        let along_x = outer.w() >= outer.h();
        let (lo, span) = if along_x {
            (outer.z0, outer.h())
        } else {
            (outer.x0, outer.w())
        };
        if span >= 2.0 * strip + cw {
            let s0 = lo + uni(rng, strip, span - strip - cw);
            let s1 = s0 + cw;
            let parts = if along_x {
                [
                    Rect { z1: s0, ..outer },
                    Rect {
                        z0: s0,
                        z1: s1,
                        ..outer
                    },
                    Rect { z0: s1, ..outer },
                ]
            } else {
                [
                    Rect { x1: s0, ..outer },
                    Rect {
                        x0: s0,
                        x1: s1,
                        ..outer
                    },
                    Rect { x0: s1, ..outer },
                ]
            };
            leaves = parts
                .iter()
                .enumerate()
                .map(|(i, &r)| Leaf {
                    r,
                    corridor: i == 1,
                })
                .collect();
        }
    }
    // the last split cuts a narrow slice (the bathroom-to-be) off the
    // smallest splittable room other than the largest
    let bsp_until = if n >= 4 { n - 1 } else { n };
    while leaves.len() < bsp_until {
        let mut best: Option<usize> = None;
        for (i, l) in leaves.iter().enumerate() {
            if l.corridor || (l.r.w() < 2.0 * min_leaf && l.r.h() < 2.0 * min_leaf) {
                continue;
            }
            if best.is_none_or(|b| l.r.area() > leaves[b].r.area()) {
                best = Some(i);
            }
        }
        let Some(i) = best else { break };
        let r = leaves[i].r;
        let can_x = r.w() >= 2.0 * min_leaf;
        let can_z = r.h() >= 2.0 * min_leaf;
        let split_x = if can_x && can_z {
            if r.w() > 1.25 * r.h() {
                true
            } else if r.h() > 1.25 * r.w() {
                false
            } else {
                chance(rng, 0.5)
            }
        } else {
            can_x
        };
        let len = if split_x { r.w() } else { r.h() };
        let pos = (len * uni(rng, 0.3, 0.7)).clamp(min_leaf, len - min_leaf);
        split_leaf(&mut leaves, i, split_x, pos, min_leaf);
    }
    if leaves.len() < n {
        let splittable: Vec<usize> = (0..leaves.len())
            .filter(|&i| {
                let r = leaves[i].r;
                !leaves[i].corridor && r.w().max(r.h()) >= 2.0 * min_leaf
            })
            .collect();
        let largest = (0..leaves.len())
            .filter(|&i| !leaves[i].corridor)
            .max_by(|&a, &b| leaves[a].r.area().total_cmp(&leaves[b].r.area()));
        let pick = splittable
            .iter()
            .copied()
            .filter(|&i| splittable.len() == 1 || Some(i) != largest)
            .min_by(|&a, &b| leaves[a].r.area().total_cmp(&leaves[b].r.area()));
        if let Some(i) = pick {
            let r = leaves[i].r;
            let split_x = r.w() >= r.h();
            let len = if split_x { r.w() } else { r.h() };
            let slice = (min_leaf + uni(rng, 0.0, 0.4)).min(len - min_leaf);
            let pos = if chance(rng, 0.5) { slice } else { len - slice };
            split_leaf(&mut leaves, i, split_x, pos, min_leaf);
        }
    }
    leaves
}

/// Splits leaf `i` at `pos` from its low edge, across x (a line x = const)
/// when `split_x`; the new leaf goes last.
///
/// A split line closer than 0.3 m to a parallel line of another leaf is
/// moved onto it (the walls then line up), or away from it, where the room
/// sizes allow, so that no two walls run side by side.
fn split_leaf(leaves: &mut Vec<Leaf>, i: usize, split_x: bool, pos: f32, min_leaf: f32) {
    let r = leaves[i].r;
    let (lo, hi) = if split_x { (r.x0, r.x1) } else { (r.z0, r.z1) };
    let ok = |s: f32| s - lo >= min_leaf - EPS && hi - s >= min_leaf - EPS;
    let mut s = lo + pos;
    let near = leaves
        .iter()
        .flat_map(|l| {
            if split_x {
                [l.r.x0, l.r.x1]
            } else {
                [l.r.z0, l.r.z1]
            }
        })
        .filter(|c| (c - s).abs() < 0.3)
        .min_by(|a, b| (a - s).abs().total_cmp(&(b - s).abs()));
    if let Some(c) = near {
        if ok(c) {
            s = c;
        } else if let Some(v) = [c + 0.3, c - 0.3]
            .into_iter()
            .filter(|&v| ok(v))
            .min_by(|a, b| (a - s).abs().total_cmp(&(b - s).abs()))
        {
            s = v;
        }
    }
    let (a, b) = if split_x {
        (Rect { x1: s, ..r }, Rect { x0: s, ..r })
    } else {
        (Rect { z1: s, ..r }, Rect { z0: s, ..r })
    };
    leaves[i].r = a;
    leaves.push(Leaf {
        r: b,
        corridor: false,
    });
}

/// The wall segment two leaves share: on the line `c` (z = c when
/// `along_x`, else x = c), spanning `[s0, s1]` along it.
#[derive(Debug, Clone, Copy)]
struct Shared {
    along_x: bool,
    c: f32,
    s0: f32,
    s1: f32,
}

fn shared(a: &Rect, b: &Rect) -> Option<Shared> {
    // Split coordinates are copied, never recomputed, so equality is exact.
    if a.x1 == b.x0 || a.x0 == b.x1 {
        let c = if a.x1 == b.x0 { a.x1 } else { a.x0 };
        let (s0, s1) = (a.z0.max(b.z0), a.z1.min(b.z1));
        if s1 - s0 > EPS {
            return Some(Shared {
                along_x: false,
                c,
                s0,
                s1,
            });
        }
    }
    if a.z1 == b.z0 || a.z0 == b.z1 {
        let c = if a.z1 == b.z0 { a.z1 } else { a.z0 };
        let (s0, s1) = (a.x0.max(b.x0), a.x1.min(b.x1));
        if s1 - s0 > EPS {
            return Some(Shared {
                along_x: true,
                c,
                s0,
                s1,
            });
        }
    }
    None
}

/// Room kinds: the largest room is the living room, the smallest the
/// bathroom, the largest neighbour of the living room the kitchen, the
/// largest of the rest a bedroom; the others become dining room (next to the
/// kitchen), a second bathroom (big houses), office or bedroom.
fn assign_kinds(rng: &mut Rng, leaves: &[Leaf], t: f32) -> Vec<RoomKind> {
    let inner = |i: usize| leaves[i].r.shrink(t / 2.0).area();
    let mut kinds = vec![RoomKind::Bedroom; leaves.len()];
    let mut order: Vec<usize> = Vec::new();
    for (i, l) in leaves.iter().enumerate() {
        if l.corridor {
            kinds[i] = RoomKind::Corridor;
        } else {
            order.push(i);
        }
    }
    order.sort_by(|&a, &b| inner(b).total_cmp(&inner(a)));
    let Some((&living, rest)) = order.split_first() else {
        return kinds;
    };
    kinds[living] = RoomKind::LivingRoom;
    let mut rest = rest.to_vec();
    let total = order.len();
    if let Some(bath) = rest.pop() {
        kinds[bath] = RoomKind::Bathroom;
    }
    let adjacent = |a: usize, b: usize| shared(&leaves[a].r, &leaves[b].r).is_some();
    let mut kitchen = None;
    if !rest.is_empty() {
        let k = rest.iter().position(|&r| adjacent(r, living)).unwrap_or(0);
        let k = rest.remove(k);
        kinds[k] = RoomKind::Kitchen;
        kitchen = Some(k);
    }
    if !rest.is_empty() {
        let b = rest.remove(0);
        kinds[b] = RoomKind::Bedroom;
    }
    let (mut dining, mut baths, mut offices) = (false, 1, 0);
    for &r in &rest {
        let area = inner(r);
        let near_kitchen = kitchen.is_some_and(|k| adjacent(k, r));
        kinds[r] = if !dining && near_kitchen && area >= 9.0 && chance(rng, 0.6) {
            dining = true;
            RoomKind::DiningRoom
        } else if baths < 2 && total >= 7 && area < 9.0 && chance(rng, 0.5) {
            baths += 1;
            RoomKind::Bathroom
        } else if area < 7.5 || (offices == 0 && chance(rng, 0.35)) {
            offices += 1;
            RoomKind::Office
        } else {
            RoomKind::Bedroom
        };
    }
    kinds
}

/// A doorway between leaves `a` and `b`: the cut through the wall on line
/// `c`, `[cut0, cut1]` along it (clear width plus both jambs).
#[derive(Debug, Clone, Copy)]
struct DoorRec {
    a: usize,
    b: usize,
    along_x: bool,
    c: f32,
    cut0: f32,
    cut1: f32,
}

/// A spanning tree over the rooms (randomised Kruskal: corridor and living
/// room edges first, bathroom edges last so bathrooms get one door), plus
/// maybe one or two extra doorways, each placed on the shared wall with
/// `door_margin` to the corners.
fn choose_doors(
    rng: &mut Rng,
    p: &HouseParams,
    leaves: &[Leaf],
    kinds: &[RoomKind],
) -> Vec<DoorRec> {
    let ht = p.wall_thickness / 2.0;
    let cw = p.door_width + 2.0 * JAMB;
    let need = cw + 2.0 * (p.door_margin + ht);
    let mut edges: Vec<(f32, usize, usize, Shared)> = Vec::new();
    for i in 0..leaves.len() {
        for j in i + 1..leaves.len() {
            let Some(sh) = shared(&leaves[i].r, &leaves[j].r) else {
                continue;
            };
            if sh.s1 - sh.s0 < need {
                continue;
            }
            let has = |k: RoomKind| kinds[i] == k || kinds[j] == k;
            let both = |k: RoomKind| kinds[i] == k && kinds[j] == k;
            let mut w = uni(rng, 0.0, 1.0);
            if has(RoomKind::Bathroom) {
                w += 3.0;
            }
            // private rooms are better leaves of the tree
            for k in [i, j] {
                w += match kinds[k] {
                    RoomKind::Bedroom => 1.0,
                    RoomKind::Office => 0.6,
                    _ => 0.0,
                };
            }
            if both(RoomKind::Bathroom) {
                w += 1.0;
            }
            if has(RoomKind::Bathroom) && has(RoomKind::Kitchen) {
                w += 0.5;
            }
            if has(RoomKind::Corridor) {
                w -= 0.6;
            }
            if has(RoomKind::LivingRoom) {
                w -= 0.3;
            }
            if has(RoomKind::Kitchen) && has(RoomKind::DiningRoom) {
                w -= 0.3;
            }
            edges.push((w, i, j, sh));
        }
    }
    edges.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut parent: Vec<usize> = (0..leaves.len()).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let mut chosen = Vec::new();
    let mut spare = Vec::new();
    for (k, e) in edges.iter().enumerate() {
        let (ra, rb) = (find(&mut parent, e.1), find(&mut parent, e.2));
        if ra != rb {
            parent[ra] = rb;
            chosen.push(k);
        } else {
            // extra doorways only between shared rooms
            let public = |k: RoomKind| {
                matches!(
                    k,
                    RoomKind::LivingRoom
                        | RoomKind::Kitchen
                        | RoomKind::DiningRoom
                        | RoomKind::Corridor
                )
            };
            if public(kinds[e.1]) && public(kinds[e.2]) {
                spare.push(k);
            }
        }
    }
    for pr in [p.extra_door_probability, p.extra_door_probability * 0.5] {
        if !spare.is_empty() && chance(rng, pr) {
            let k = spare.remove(rng.random_range(0..spare.len()));
            chosen.push(k);
        }
    }
    chosen.sort_unstable();
    let mut doors = Vec::new();
    for k in chosen {
        let (_, a, b, sh) = edges[k];
        let lo = sh.s0 + ht + p.door_margin + cw / 2.0;
        let hi = sh.s1 - ht - p.door_margin - cw / 2.0;
        let span = hi - lo;
        // real doors are often near a corner
        let mid = if span > 0.2 && chance(rng, 0.6) {
            let off = uni(rng, 0.0, span.min(0.4));
            if chance(rng, 0.5) {
                lo + off
            } else {
                hi - off
            }
        } else {
            uni(rng, lo, hi)
        };
        doors.push(DoorRec {
            a,
            b,
            along_x: sh.along_x,
            c: sh.c,
            cut0: mid - cw / 2.0,
            cut1: mid + cw / 2.0,
        });
    }
    doors
}

// ---------------------------------------------------------------------------
// walls and windows

/// A hole in a wall on line `c`: `[u0, u1]` along it, `[y0, y1]` high.
#[derive(Debug, Clone, Copy)]
struct Opening {
    along_x: bool,
    c: f32,
    u0: f32,
    u1: f32,
    y0: f32,
    y1: f32,
}

/// Walls along every leaf edge, without overlaps: walls along x are merged
/// over each line and run through the junctions (half a thickness past the
/// last edge), walls along z stop at every junction on their line.
fn build_walls(leaves: &[Leaf], openings: &[Opening], t: f32, h: f32, out: &mut Out) {
    type Lines = Vec<(f32, Vec<(f32, f32)>)>;
    fn add(lines: &mut Lines, c: f32, iv: (f32, f32)) {
        match lines.iter_mut().find(|l| l.0 == c) {
            Some(l) => l.1.push(iv),
            None => lines.push((c, vec![iv])),
        }
    }
    fn merge(ivs: &[(f32, f32)]) -> Vec<(f32, f32)> {
        let mut v = ivs.to_vec();
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut m: Vec<(f32, f32)> = Vec::new();
        for (a, b) in v {
            match m.last_mut() {
                Some(last) if a <= last.1 + EPS => last.1 = last.1.max(b),
                _ => m.push((a, b)),
            }
        }
        m
    }
    let ht = t / 2.0;
    let mut xl: Lines = Vec::new();
    let mut zl: Lines = Vec::new();
    for l in leaves {
        add(&mut xl, l.r.z0, (l.r.x0, l.r.x1));
        add(&mut xl, l.r.z1, (l.r.x0, l.r.x1));
        add(&mut zl, l.r.x0, (l.r.z0, l.r.z1));
        add(&mut zl, l.r.x1, (l.r.z0, l.r.z1));
    }
    xl.sort_by(|a, b| a.0.total_cmp(&b.0));
    zl.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (c, ivs) in &xl {
        for (a, b) in merge(ivs) {
            wall_piece(true, *c, a - ht, b + ht, openings, ht, h, out);
        }
    }
    for (c, ivs) in &zl {
        let merged = merge(ivs);
        let mut pts: Vec<f32> = ivs.iter().flat_map(|&(a, b)| [a, b]).collect();
        pts.sort_by(|a, b| a.total_cmp(b));
        pts.dedup_by(|a, b| (*a - *b).abs() < EPS);
        for w in pts.windows(2) {
            let (p, q) = (w[0], w[1]);
            let mid = 0.5 * (p + q);
            if q - p > t && merged.iter().any(|&(a, b)| a <= mid && mid <= b) {
                wall_piece(false, *c, p + ht, q - ht, openings, ht, h, out);
            }
        }
    }
}

/// One straight wall piece `[p0, p1]` on line `c`, full height, minus the
/// openings inside it (the wall stays closed below and above each).
#[allow(clippy::too_many_arguments)]
fn wall_piece(
    along_x: bool,
    c: f32,
    p0: f32,
    p1: f32,
    openings: &[Opening],
    ht: f32,
    h: f32,
    out: &mut Out,
) {
    let mut ops: Vec<&Opening> = openings
        .iter()
        .filter(|o| o.along_x == along_x && o.c == c && o.u0 >= p0 - EPS && o.u1 <= p1 + EPS)
        .collect();
    ops.sort_by(|a, b| a.u0.total_cmp(&b.u0));
    let mut cur = p0;
    for o in ops {
        if o.u0 > cur + EPS {
            out.push(WALL, line_box(along_x, c, cur, o.u0, 0.0, h, ht), None);
        }
        if o.y0 > EPS {
            out.push(WALL, line_box(along_x, c, o.u0, o.u1, 0.0, o.y0, ht), None);
        }
        if o.y1 < h - EPS {
            out.push(WALL, line_box(along_x, c, o.u0, o.u1, o.y1, h, ht), None);
        }
        cur = o.u1;
    }
    if p1 > cur + EPS {
        out.push(WALL, line_box(along_x, c, cur, p1, 0.0, h, ht), None);
    }
}

/// Windows on the exterior walls of one room (leaf rectangle `leaf`), with
/// curtains inside; each window is a pane 1 cm proud of both wall faces.
fn add_windows(
    rng: &mut Rng,
    p: &HouseParams,
    rc: &mut RoomCtx,
    leaf: &Rect,
    outer: &Rect,
    openings: &mut Vec<Opening>,
    out: &mut Out,
) {
    let ht = p.wall_thickness / 2.0;
    let bath = rc.kind == RoomKind::Bathroom;
    // (along_x, line, inner interval along the line, inward sign)
    let mut walls: Vec<(bool, f32, f32, f32, f32)> = Vec::new();
    let r = rc.r;
    if leaf.z0 == outer.z0 {
        walls.push((true, leaf.z0, r.x0, r.x1, 1.0));
    }
    if leaf.z1 == outer.z1 {
        walls.push((true, leaf.z1, r.x0, r.x1, -1.0));
    }
    if leaf.x0 == outer.x0 {
        walls.push((false, leaf.x0, r.z0, r.z1, 1.0));
    }
    if leaf.x1 == outer.x1 {
        walls.push((false, leaf.x1, r.z0, r.z1, -1.0));
    }
    let (wmin, wmax): (f32, f32) = if bath { (0.5, 0.8) } else { (0.8, 1.8) };
    walls.retain(|w| w.3 - w.2 - 2.0 * WINDOW_MARGIN >= wmin);
    if walls.is_empty() {
        return;
    }
    shuffle(rng, &mut walls);
    let mut count = 0;
    for (k, &(along_x, c, lo, hi, sign)) in walls.iter().enumerate() {
        let last = k + 1 == walls.len();
        if !(chance(rng, p.window_probability) || (last && count == 0)) {
            continue;
        }
        let halves: Vec<(f32, f32)> = if !bath && hi - lo >= 5.0 && chance(rng, 0.5) {
            let m = 0.5 * (lo + hi);
            vec![(lo, m), (m, hi)]
        } else {
            vec![(lo, hi)]
        };
        for (lo, hi) in halves {
            let avail = hi - lo - 2.0 * WINDOW_MARGIN;
            if avail < wmin {
                continue;
            }
            let ww = uni(rng, wmin, wmax.min(avail));
            let u0 = lo + WINDOW_MARGIN + uni(rng, 0.0, avail - ww);
            let u1 = u0 + ww;
            let top = p.window_top;
            let sill = if bath {
                top - 0.7
            } else {
                (p.window_sill + uni(rng, -0.1, 0.1)).min(top - 0.4)
            };
            let pane = line_box(along_x, c, u0, u1, sill, top, ht + PROUD);
            let face = c + sign * ht;
            let deep = face + sign * 0.12;
            let keep = line_rect(
                along_x,
                u0 - 0.05,
                u1 + 0.05,
                face.min(deep),
                face.max(deep),
                sill,
                top,
            );
            if rc.collides(&keep) || rc.collides(&pane) {
                continue;
            }
            out.push(WINDOW, pane, None);
            rc.add_structure(pane);
            openings.push(Opening {
                along_x,
                c,
                u0,
                u1,
                y0: sill,
                y1: top,
            });
            count += 1;
            if !bath && chance(rng, p.curtain_probability) {
                let n0 = face + sign * GAP;
                let n1 = face + sign * (GAP + 0.05);
                let ctop = (top + 0.15).min(p.wall_height - 0.05);
                for (a, b) in [(u0 - 0.25, u0 + 0.05), (u1 - 0.05, u1 + 0.25)] {
                    let panel = line_rect(along_x, a, b, n0.min(n1), n0.max(n1), 0.05, ctop);
                    rc.place_at(&[(CURTAIN, panel)], false);
                }
            }
            rc.keep.push(keep);
        }
    }
}

// ---------------------------------------------------------------------------
// placement: per-room grids and collision checks

/// A grid of 5 cm cells over a room; a cell is blocked when its centre is
/// closer than `r` to a wall face or to the footprint of an obstacle.
#[derive(Debug, Clone)]
struct Grid {
    rect: Rect,
    nx: usize,
    nz: usize,
    r: f32,
    blocked: Vec<bool>,
}

impl Grid {
    fn new(rect: &Rect, r: f32) -> Grid {
        let nx = ((rect.w() / CELL).floor() as usize).max(1);
        let nz = ((rect.h() / CELL).floor() as usize).max(1);
        let mut blocked = vec![false; nx * nz];
        for j in 0..nz {
            for i in 0..nx {
                let cx = rect.x0 + (i as f32 + 0.5) * CELL;
                let cz = rect.z0 + (j as f32 + 0.5) * CELL;
                if cx - rect.x0 < r || rect.x1 - cx < r || cz - rect.z0 < r || rect.z1 - cz < r {
                    blocked[j * nx + i] = true;
                }
            }
        }
        Grid {
            rect: *rect,
            nx,
            nz,
            r,
            blocked,
        }
    }

    /// Blocks the cells within `r` of the box's footprint.
    fn stamp(&mut self, b: &Aabb) {
        let (x0, z0, x1, z1) = (b.min[0], b.min[2], b.max[0], b.max[2]);
        let range = |lo: f32, hi: f32, o: f32, n: usize| {
            let a = ((lo - self.r - o) / CELL - 0.5).floor().max(0.0);
            let b = ((hi + self.r - o) / CELL - 0.5).ceil().min(n as f32 - 1.0);
            (a as usize, b)
        };
        let (i0, i1) = range(x0, x1, self.rect.x0, self.nx);
        let (j0, j1) = range(z0, z1, self.rect.z0, self.nz);
        if i1 < 0.0 || j1 < 0.0 {
            return;
        }
        let (i1, j1) = (i1 as usize, j1 as usize);
        let r2 = self.r * self.r;
        for j in j0..=j1 {
            let cz = self.rect.z0 + (j as f32 + 0.5) * CELL;
            let dz = (z0 - cz).max(cz - z1).max(0.0);
            for i in i0..=i1 {
                let cx = self.rect.x0 + (i as f32 + 0.5) * CELL;
                let dx = (x0 - cx).max(cx - x1).max(0.0);
                if dx * dx + dz * dz < r2 {
                    self.blocked[j * self.nx + i] = true;
                }
            }
        }
    }

    fn cell(&self, p: [f32; 2]) -> Option<usize> {
        let i = ((p[0] - self.rect.x0) / CELL).floor();
        let j = ((p[1] - self.rect.z0) / CELL).floor();
        if i < 0.0 || j < 0.0 || i >= self.nx as f32 || j >= self.nz as f32 {
            return None;
        }
        Some(j as usize * self.nx + i as usize)
    }

    /// Whether every anchor lies in one 4-connected component of free cells
    /// holding at least `share` of all free cells.
    fn connected(&self, anchors: &[[f32; 2]], share: f32) -> bool {
        let mut cells = Vec::with_capacity(anchors.len());
        for a in anchors {
            match self.cell(*a) {
                Some(c) if !self.blocked[c] => cells.push(c),
                _ => return false,
            }
        }
        let free = self.blocked.iter().filter(|b| !**b).count();
        let start = match cells.first() {
            Some(&c) => c,
            None => match self.blocked.iter().position(|b| !*b) {
                Some(c) => c,
                None => return true,
            },
        };
        let mut seen = vec![false; self.blocked.len()];
        let mut stack = vec![start];
        seen[start] = true;
        let mut count = 0;
        while let Some(c) = stack.pop() {
            count += 1;
            let (i, j) = (c % self.nx, c / self.nx);
            let mut visit = |n: usize| {
                if !self.blocked[n] && !seen[n] {
                    seen[n] = true;
                    stack.push(n);
                }
            };
            if i > 0 {
                visit(c - 1);
            }
            if i + 1 < self.nx {
                visit(c + 1);
            }
            if j > 0 {
                visit(c - self.nx);
            }
            if j + 1 < self.nz {
                visit(c + self.nx);
            }
        }
        count as f32 >= share * free as f32 - 0.5 && cells.iter().all(|&c| seen[c])
    }
}

/// Which wall of a room an item stands against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    /// The wall at the room's smallest z, the item facing +z.
    S,
    /// The wall at the largest z, facing −z.
    N,
    /// The wall at the smallest x, facing +x.
    W,
    /// The wall at the largest x, facing −x.
    E,
}

const SIDES: [Side; 4] = [Side::S, Side::N, Side::W, Side::E];

impl Side {
    fn opposite(self) -> Side {
        match self {
            Side::S => Side::N,
            Side::N => Side::S,
            Side::W => Side::E,
            Side::E => Side::W,
        }
    }
}

/// A box in a wall's local frame: `a` along the wall (from the room's
/// low corner plus the item's offset), `b` away from the wall face (0 at
/// `GAP` from it), `y` up.
#[derive(Debug, Clone, Copy)]
struct LBox {
    class: ClassId,
    a0: f32,
    a1: f32,
    b0: f32,
    b1: f32,
    y0: f32,
    y1: f32,
}

fn lb(class: ClassId, a0: f32, a1: f32, b0: f32, b1: f32, y0: f32, y1: f32) -> LBox {
    LBox {
        class,
        a0,
        a1,
        b0,
        b1,
        y0,
        y1,
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Try {
    Ok,
    Collides,
    Blocks,
}

/// One room while it is being built.
#[derive(Debug, Clone)]
struct RoomCtx {
    idx: usize,
    kind: RoomKind,
    /// Inner rectangle (wall faces).
    r: Rect,
    /// Ceiling height.
    height: f32,
    /// Physical boxes in or at the room (items, door jambs, window panes).
    solids: Vec<Aabb>,
    /// Reserved volumes: doorway keep-clear zones, space in front of windows.
    keep: Vec<Aabb>,
    /// Points that must stay reachable: one in each doorway's zone.
    anchors: Vec<[f32; 2]>,
    /// The room's objects, in placement order.
    items: Vec<(ClassId, Aabb)>,
    /// Grid at the agent radius.
    sim: Grid,
    /// Grid at half the kept path width.
    path: Grid,
}

impl RoomCtx {
    fn new(idx: usize, kind: RoomKind, r: Rect, height: f32) -> RoomCtx {
        RoomCtx {
            idx,
            kind,
            r,
            height,
            solids: Vec::new(),
            keep: Vec::new(),
            anchors: Vec::new(),
            items: Vec::new(),
            sim: Grid::new(&r, AGENT_RADIUS),
            path: Grid::new(&r, PATH_HALF_WIDTH),
        }
    }

    /// +1 when the room lies on the high side of wall line `c`, else −1.
    fn side_sign(&self, along_x: bool, c: f32) -> f32 {
        let centre = if along_x {
            0.5 * (self.r.z0 + self.r.z1)
        } else {
            0.5 * (self.r.x0 + self.r.x1)
        };
        if centre > c {
            1.0
        } else {
            -1.0
        }
    }

    /// A structural box that reaches into the room (jamb, window pane).
    fn add_structure(&mut self, b: Aabb) {
        if b.in_band() {
            self.sim.stamp(&b);
            self.path.stamp(&b);
        }
        self.solids.push(b);
    }

    /// Whether the room holds an object of `class`.
    fn has(&self, class: ClassId) -> bool {
        self.items.iter().any(|(c, _)| *c == class)
    }

    /// Length of a wall.
    fn len(&self, s: Side) -> f32 {
        match s {
            Side::S | Side::N => self.r.w(),
            Side::W | Side::E => self.r.h(),
        }
    }

    /// Distance from a wall to the opposite one.
    fn across(&self, s: Side) -> f32 {
        match s {
            Side::S | Side::N => self.r.h(),
            Side::W | Side::E => self.r.w(),
        }
    }

    fn centre(&self) -> [f32; 2] {
        [0.5 * (self.r.x0 + self.r.x1), 0.5 * (self.r.z0 + self.r.z1)]
    }

    fn to_world(&self, s: Side, u: f32, b: &LBox) -> Aabb {
        let r = &self.r;
        match s {
            Side::S => Aabb::new(
                r.x0 + u + b.a0,
                b.y0,
                r.z0 + GAP + b.b0,
                r.x0 + u + b.a1,
                b.y1,
                r.z0 + GAP + b.b1,
            ),
            Side::N => Aabb::new(
                r.x0 + u + b.a0,
                b.y0,
                r.z1 - GAP - b.b1,
                r.x0 + u + b.a1,
                b.y1,
                r.z1 - GAP - b.b0,
            ),
            Side::W => Aabb::new(
                r.x0 + GAP + b.b0,
                b.y0,
                r.z0 + u + b.a0,
                r.x0 + GAP + b.b1,
                b.y1,
                r.z0 + u + b.a1,
            ),
            Side::E => Aabb::new(
                r.x1 - GAP - b.b1,
                b.y0,
                r.z0 + u + b.a0,
                r.x1 - GAP - b.b0,
                b.y1,
                r.z0 + u + b.a1,
            ),
        }
    }

    fn inside(&self, b: &Aabb) -> bool {
        b.min[0] >= self.r.x0 - EPS
            && b.max[0] <= self.r.x1 + EPS
            && b.min[2] >= self.r.z0 - EPS
            && b.max[2] <= self.r.z1 + EPS
            && b.min[1] >= -EPS
            && b.max[1] <= self.height + EPS
    }

    fn collides(&self, b: &Aabb) -> bool {
        self.solids.iter().chain(&self.keep).any(|s| s.overlaps(b))
    }

    /// Adds the boxes (one item, possibly stacked parts) if they fit inside
    /// the room, hit nothing, and keep the floor connected. `relaxed` skips
    /// the 0.6 m path check (only the agent-radius check remains).
    fn place_at(&mut self, items: &[(ClassId, Aabb)], relaxed: bool) -> Try {
        if items
            .iter()
            .any(|(_, b)| !self.inside(b) || self.collides(b))
        {
            return Try::Collides;
        }
        let band: Vec<Aabb> = items
            .iter()
            .map(|(_, b)| *b)
            .filter(|b| b.in_band())
            .collect();
        if !band.is_empty() {
            let mut path = self.path.clone();
            for b in &band {
                path.stamp(b);
            }
            if !relaxed && !path.connected(&self.anchors, PATH_SHARE) {
                return Try::Blocks;
            }
            let mut sim = self.sim.clone();
            for b in &band {
                sim.stamp(b);
            }
            if !sim.connected(&self.anchors, 1.0) {
                return Try::Blocks;
            }
            self.path = path;
            self.sim = sim;
        }
        for (c, b) in items {
            self.solids.push(*b);
            self.items.push((*c, *b));
        }
        Try::Ok
    }

    fn local(&self, s: Side, u: f32, boxes: &[LBox]) -> Vec<(ClassId, Aabb)> {
        boxes
            .iter()
            .map(|b| (b.class, self.to_world(s, u, b)))
            .collect()
    }

    /// Places local boxes against wall `s` at offset `u`.
    fn place_local(&mut self, s: Side, u: f32, boxes: &[LBox], relaxed: bool) -> bool {
        let world = self.local(s, u, boxes);
        self.place_at(&world, relaxed) == Try::Ok
    }

    /// Places an item of footprint `w` (along the wall) × `d` against one of
    /// `sides`, at a random position that works; returns where.
    fn place_on_wall(
        &mut self,
        rng: &mut Rng,
        sides: &[Side],
        w: f32,
        d: f32,
        boxes: &[LBox],
        relaxed: bool,
    ) -> Option<(Side, f32)> {
        self.place_on_wall_opt(rng, sides, w, d, boxes, relaxed, false)
    }

    /// As [`RoomCtx::place_on_wall`]; `snug` tries the corners and the wall
    /// centres before other positions.
    #[allow(clippy::too_many_arguments)]
    fn place_on_wall_opt(
        &mut self,
        rng: &mut Rng,
        sides: &[Side],
        w: f32,
        d: f32,
        boxes: &[LBox],
        relaxed: bool,
        snug: bool,
    ) -> Option<(Side, f32)> {
        let mut cands: Vec<(Side, f32)> = Vec::new();
        for &s in sides {
            let len = self.len(s);
            if w + 2.0 * GAP > len + EPS || d + GAP > self.across(s) + EPS {
                continue;
            }
            let hi = len - w - GAP;
            let mut u = GAP;
            while u < hi - EPS {
                cands.push((s, u));
                u += STEP;
            }
            cands.push((s, hi));
        }
        shuffle(rng, &mut cands);
        if snug {
            // corners and wall centres first: they leave the floor open
            let key = |&(s, u): &(Side, f32)| {
                let hi = self.len(s) - w - GAP;
                let centre = (self.len(s) - w) / 2.0;
                let snug = (u - GAP).abs() < EPS
                    || (u - hi).abs() < EPS
                    || (u - centre).abs() < STEP / 2.0;
                !snug
            };
            cands.sort_by_key(key);
        }
        let mut blocked = 0;
        for (s, u) in cands {
            let world = self.local(s, u, boxes);
            match self.place_at(&world, relaxed) {
                Try::Ok => return Some((s, u)),
                Try::Collides => {}
                Try::Blocks => {
                    blocked += 1;
                    if blocked >= MAX_NAV_TRIES {
                        break;
                    }
                }
            }
        }
        None
    }

    /// Tries the sizes in order (corners and wall centres first), first with
    /// the path check, then (when `must`) without it; returns the placement
    /// and the size used.
    fn place_sized(
        &mut self,
        rng: &mut Rng,
        sizes: &[(f32, f32)],
        must: bool,
        build: impl Fn(f32, f32) -> Vec<LBox>,
    ) -> Option<(Side, f32, f32, f32)> {
        let passes: &[bool] = if must { &[false, true] } else { &[false] };
        for &relaxed in passes {
            for &(w, d) in sizes {
                let boxes = build(w, d);
                if let Some((s, u)) =
                    self.place_on_wall_opt(rng, &SIDES, w, d, &boxes, relaxed, true)
                {
                    return Some((s, u, w, d));
                }
            }
        }
        None
    }

    /// A ceiling lamp centred at `[x, z]`.
    fn ceiling_light(&mut self, at: [f32; 2]) {
        let h = self.height;
        let b = Aabb::new(
            at[0] - 0.15,
            h - 0.08,
            at[1] - 0.15,
            at[0] + 0.15,
            h,
            at[1] + 0.15,
        );
        self.place_at(&[(LIGHTING, b)], false);
    }
}

// ---------------------------------------------------------------------------
// furniture

fn furnish(rc: &mut RoomCtx, rng: &mut Rng) {
    match rc.kind {
        RoomKind::Kitchen => kitchen(rc, rng),
        RoomKind::LivingRoom => living(rc, rng),
        RoomKind::DiningRoom => dining(rc, rng),
        RoomKind::Bedroom => bedroom(rc, rng),
        RoomKind::Bathroom => bathroom(rc, rng),
        RoomKind::Office => office(rc, rng),
        RoomKind::Corridor => corridor(rc, rng),
    }
}

/// `n` pictures on random walls, centred 1.45–1.65 m high.
fn pictures(rc: &mut RoomCtx, rng: &mut Rng, n: usize) {
    for _ in 0..n {
        let pw = uni(rng, 0.4, 1.0);
        let ph = uni(rng, 0.3, 0.7);
        let yc = uni(rng, 1.45, 1.65);
        let b = [lb(
            PICTURE,
            0.0,
            pw,
            0.0,
            0.03,
            yc - ph / 2.0,
            yc + ph / 2.0,
        )];
        rc.place_on_wall(rng, &SIDES, pw, 0.03, &b, false);
    }
}

fn plant_boxes(height: f32) -> Vec<LBox> {
    vec![
        lb(PLANT, 0.08, 0.37, 0.08, 0.37, 0.0, 0.3),
        lb(PLANT, 0.0, 0.45, 0.0, 0.45, 0.3, height),
    ]
}

fn plant(rc: &mut RoomCtx, rng: &mut Rng) {
    let hgt = uni(rng, 0.7, 1.3);
    rc.place_on_wall(rng, &SIDES, 0.45, 0.45, &plant_boxes(hgt), false);
}

/// A plain box item against a wall (wardrobe, shelving, sideboard, …).
fn block(class: ClassId, w: f32, d: f32, h: f32) -> Vec<LBox> {
    vec![lb(class, 0.0, w, 0.0, d, 0.0, h)]
}

/// An open shelving unit `w × d × h` (two sides, three to five boards) with
/// rows of books (class `objects`) on some boards.
fn shelving_boxes(rng: &mut Rng, w: f32, d: f32, h: f32) -> Vec<LBox> {
    let t = 0.03;
    let mut v = vec![
        lb(SHELVING, 0.0, t, 0.0, d, 0.0, h),
        lb(SHELVING, w - t, w, 0.0, d, 0.0, h),
    ];
    let levels = ((h / 0.4) as usize).clamp(3, 5);
    let pitch = (h - 0.02) / (levels - 1) as f32;
    for k in 0..levels {
        let y = k as f32 * pitch;
        v.push(lb(SHELVING, t, w - t, 0.0, d, y, y + 0.02));
        if k + 1 < levels && chance(rng, 0.6) {
            let inner = w - 2.0 * t;
            let bw = uni(rng, 0.2, inner - 0.05);
            let a0 = t + uni(rng, 0.0, inner - bw);
            let bh = (pitch - 0.05).min(uni(rng, 0.18, 0.3));
            v.push(lb(
                OBJECTS,
                a0,
                a0 + bw,
                0.03,
                d - 0.05,
                y + 0.02,
                y + 0.02 + bh,
            ));
        }
    }
    v
}

/// Table top plus four legs over `[a0, a1] × [b0, b1]`, top at `h`.
fn table_boxes(a0: f32, a1: f32, b0: f32, b1: f32, h: f32) -> Vec<LBox> {
    let (l, i) = (0.06, 0.03);
    let mut v = vec![lb(TABLE, a0, a1, b0, b1, h - 0.04, h)];
    for (la, lbb) in [
        (a0 + i, b0 + i),
        (a1 - i - l, b0 + i),
        (a0 + i, b1 - i - l),
        (a1 - i - l, b1 - i - l),
    ] {
        v.push(lb(TABLE, la, la + l, lbb, lbb + l, 0.0, h - 0.04));
    }
    v
}

/// A chair facing the wall, seat over `[c − 0.22, c + 0.22] × [b0, b0 + 0.44]`.
fn chair_local(c: f32, b0: f32) -> Vec<LBox> {
    vec![
        lb(CHAIR, c - 0.22, c + 0.22, b0, b0 + 0.44, 0.0, 0.46),
        lb(CHAIR, c - 0.22, c + 0.22, b0 + 0.39, b0 + 0.44, 0.46, 0.95),
    ]
}

/// Desk (top + legs) with a chair tucked in and optionally a monitor; the
/// footprint is `w × (d + 0.34)`.
fn desk_boxes(w: f32, d: f32, monitor: bool) -> Vec<LBox> {
    let mut v = table_boxes(0.0, w, 0.0, d, 0.75);
    if monitor {
        v.push(lb(
            TV_MONITOR,
            w / 2.0 - 0.28,
            w / 2.0 + 0.28,
            0.08,
            0.14,
            0.75,
            1.12,
        ));
    }
    v.extend(chair_local(w / 2.0, d - 0.1));
    v
}

fn kitchen(rc: &mut RoomCtx, rng: &mut Rng) {
    let longest = rc.r.w().max(rc.r.h());
    let mut sizes = Vec::new();
    let mut l = snap((longest - 0.2).min(3.6));
    while l >= 1.2 - EPS {
        sizes.push((l, 0.6));
        l -= 0.3;
    }
    sizes.push((0.9, 0.6));
    if let Some((s, u, len, _)) = rc.place_sized(rng, &sizes, true, |w, _| counter_run(w).0) {
        for (a0, a1, stove) in counter_run(len).1 {
            let b = if stove {
                lb(APPLIANCES, a0, a1, 0.0, 0.5, 1.6, 1.9) // range hood
            } else {
                lb(CABINET, a0, a1, 0.0, 0.35, 1.45, 2.1)
            };
            rc.place_local(s, u, &[b], false);
        }
        let fridge = block(APPLIANCES, 0.7, 0.7, 1.8);
        let _ = rc.place_local(s, u + len + 0.03, &fridge, false)
            || rc.place_local(s, u - 0.73, &fridge, false)
            || rc
                .place_on_wall(rng, &SIDES, 0.7, 0.7, &fridge, false)
                .is_some()
            || rc
                .place_sized(rng, &[(0.6, 0.6)], true, |w, d| {
                    block(APPLIANCES, w, d, 0.85)
                })
                .is_some();
        if chance(rng, 0.6) {
            // a second counter (L or galley), with a dishwasher under one end
            let others: Vec<Side> = SIDES.iter().copied().filter(|&x| x != s).collect();
            let l2 = snap(uni(rng, 1.2, 2.4));
            let b2 = vec![
                lb(COUNTER, 0.0, l2 - 0.6, 0.0, 0.6, 0.0, 0.9),
                lb(APPLIANCES, l2 - 0.6, l2, 0.0, 0.6, 0.0, 0.9),
            ];
            if let Some((s2, u2)) = rc.place_on_wall(rng, &others, l2, 0.6, &b2, false) {
                rc.place_local(s2, u2, &[lb(CABINET, 0.0, l2, 0.0, 0.35, 1.45, 2.1)], false);
            }
        }
    } else {
        rc.place_sized(rng, &[(0.7, 0.7), (0.6, 0.6)], true, |w, d| {
            block(APPLIANCES, w, d, 0.85)
        });
    }
    if rc.r.area() >= 12.0 && chance(rng, 0.6) {
        table_set(rc, rng, &[(1.2, 0.8), (0.9, 0.8)], 0.7);
    }
    if chance(rng, 0.5) {
        plant(rc, rng);
    }
    let n = picture_count(rc, rng) / 2;
    pictures(rc, rng, n);
    lights(rc);
}

/// About one picture per 6 m of wall.
fn picture_count(rc: &RoomCtx, rng: &mut Rng) -> usize {
    let perimeter = 2.0 * (rc.r.w() + rc.r.h());
    (perimeter / 6.0) as usize + rng.random_range(0..=1)
}

/// A kitchen counter run of length `len`: counters with a stove between
/// them (when long enough) and a sink on the counter top. Also returns the
/// segments `(a0, a1, is_stove)` for the wall cabinets above.
fn counter_run(len: f32) -> (Vec<LBox>, Vec<(f32, f32, bool)>) {
    let segs = if len >= 1.8 - EPS {
        let s0 = snap((len - 0.6) * 0.5);
        vec![
            (0.0, s0, false),
            (s0, s0 + 0.6, true),
            (s0 + 0.6, len, false),
        ]
    } else if len >= 1.2 - EPS {
        vec![(0.0, len - 0.6, false), (len - 0.6, len, true)]
    } else {
        vec![(0.0, len, false)]
    };
    let mut v = Vec::new();
    let mut sink_seg = None;
    for &(a0, a1, stove) in &segs {
        if stove {
            v.push(lb(APPLIANCES, a0, a1, 0.0, 0.6, 0.0, 0.92));
        } else if a1 - a0 > 0.05 {
            v.push(lb(COUNTER, a0, a1, 0.0, 0.6, 0.0, 0.9));
            if sink_seg.is_none_or(|(b0, b1)| a1 - a0 > b1 - b0) {
                sink_seg = Some((a0, a1));
            }
        }
    }
    if let Some((a0, a1)) = sink_seg {
        if a1 - a0 >= 0.5 {
            let m = 0.5 * (a0 + a1);
            let sw = (a1 - a0 - 0.1).min(0.6) / 2.0;
            v.push(lb(SINK, m - sw, m + sw, 0.08, 0.5, 0.9, 0.98));
        }
    }
    (v, segs)
}

fn sofa_boxes(w: f32, d: f32) -> Vec<LBox> {
    let mut v = vec![
        lb(SOFA, 0.0, w, 0.0, d, 0.0, 0.45),
        lb(SOFA, 0.0, w, 0.0, 0.22, 0.45, 0.85),
        lb(SOFA, 0.0, 0.18, 0.22, d, 0.45, 0.65),
        lb(SOFA, w - 0.18, w, 0.22, d, 0.45, 0.65),
    ];
    let inner = w - 0.4;
    let n = ((inner / 0.5).floor() as usize).clamp(1, 3);
    let pitch = inner / n as f32;
    for k in 0..n {
        let a = 0.2 + k as f32 * pitch + (pitch - 0.42) / 2.0;
        v.push(lb(CUSHION, a, a + 0.42, 0.22, 0.37, 0.45, 0.8));
    }
    v
}

fn living(rc: &mut RoomCtx, rng: &mut Rng) {
    // down to a one-seat sofa, so that even a living room with many doors
    // gets one
    let sizes = [(2.2, 0.9), (1.9, 0.9), (1.6, 0.85), (1.3, 0.8), (0.9, 0.8)];
    if let Some((s, u, w, d)) = rc.place_sized(rng, &sizes, true, sofa_boxes) {
        // coffee table in front of the sofa
        let tw = (w * 0.5).max(0.6);
        let (a0, b0) = (w / 2.0 - tw / 2.0, d + 0.4);
        let table = [
            lb(TABLE, a0, a0 + tw, b0, b0 + 0.55, 0.4, 0.45),
            lb(
                TABLE,
                a0 + 0.1,
                a0 + tw - 0.1,
                b0 + 0.1,
                b0 + 0.45,
                0.0,
                0.4,
            ),
        ];
        rc.place_local(s, u, &table, false);
        // TV on a low cabinet, facing the sofa if possible
        let cw = snap(uni(rng, 1.2, 1.8));
        let tvw = (cw - 0.1).min(1.3);
        let tv = [
            lb(CABINET, 0.0, cw, 0.0, 0.45, 0.0, 0.5),
            lb(
                TV_MONITOR,
                cw / 2.0 - tvw / 2.0,
                cw / 2.0 + tvw / 2.0,
                0.15,
                0.23,
                0.5,
                1.25,
            ),
        ];
        let uc = u + w / 2.0 - cw / 2.0;
        if !rc.place_local(s.opposite(), uc, &tv, false) {
            rc.place_on_wall(rng, &SIDES, cw, 0.45, &tv, false);
        }
        // a floor lamp or a side table beside the sofa
        let beside = if chance(rng, 0.5) {
            vec![
                lb(LIGHTING, 0.0, 0.3, 0.0, 0.3, 0.0, 0.03),
                lb(LIGHTING, 0.12, 0.18, 0.12, 0.18, 0.03, 1.4),
                lb(LIGHTING, 0.0, 0.3, 0.0, 0.3, 1.4, 1.65),
            ]
        } else {
            vec![
                lb(TABLE, 0.0, 0.3, 0.0, 0.3, 0.5, 0.55),
                lb(TABLE, 0.1, 0.2, 0.1, 0.2, 0.0, 0.5),
            ]
        };
        let _ = rc.place_local(s, u + w + 0.05, &beside, false)
            || rc.place_local(s, u - 0.35, &beside, false);
    }
    let area = rc.r.area();
    if area >= 18.0 && chance(rng, 0.6) {
        rc.place_sized(rng, &[(1.6, 0.85), (1.3, 0.8)], false, sofa_boxes);
    }
    for _ in 0..1 + usize::from(area >= 25.0) {
        if chance(rng, 0.6) {
            let arm = [
                lb(CHAIR, 0.0, 0.8, 0.0, 0.8, 0.0, 0.45),
                lb(CHAIR, 0.0, 0.8, 0.0, 0.2, 0.45, 0.85),
            ];
            rc.place_on_wall(rng, &SIDES, 0.8, 0.8, &arm, false);
        }
    }
    if chance(rng, 0.2) {
        let fire = [
            lb(FIREPLACE, 0.0, 1.4, 0.0, 0.45, 0.0, 1.1),
            lb(FIREPLACE, -0.1, 1.5, 0.0, 0.5, 1.1, 1.15),
        ];
        rc.place_on_wall(rng, &SIDES, 1.5, 0.5, &fire, false);
    }
    for _ in 0..1 + usize::from(area >= 25.0) {
        if chance(rng, 0.7) {
            let w = snap(uni(rng, 0.8, 1.2));
            let h = uni(rng, 1.6, 2.0);
            let shelf = shelving_boxes(rng, w, 0.35, h);
            rc.place_on_wall(rng, &SIDES, w, 0.35, &shelf, false);
        }
    }
    let plants = rng.random_range(1..=1 + (area / 15.0) as usize);
    for _ in 0..plants {
        plant(rc, rng);
    }
    let n = picture_count(rc, rng).max(1);
    pictures(rc, rng, n);
    lights(rc);
}

/// One ceiling lamp, or two along the long axis of a big room.
fn lights(rc: &mut RoomCtx) {
    let c = rc.centre();
    if rc.r.area() > 25.0 {
        let (dx, dz) = if rc.r.w() >= rc.r.h() {
            (rc.r.w() / 4.0, 0.0)
        } else {
            (0.0, rc.r.h() / 4.0)
        };
        rc.ceiling_light([c[0] - dx, c[1] - dz]);
        rc.ceiling_light([c[0] + dx, c[1] + dz]);
    } else {
        rc.ceiling_light(c);
    }
}

/// A chair outside a table edge: the edge is at `edge` on axis `x_normal`
/// (x when true, else z), `s` points away from the table, `c` is the chair's
/// centre along the edge.
fn chair_world(x_normal: bool, edge: f32, s: f32, c: f32) -> Vec<(ClassId, Aabb)> {
    let n0 = edge + s * 0.02;
    let n1 = edge + s * 0.46;
    let nb = edge + s * 0.41;
    let mk = |a: f32, b: f32, y0: f32, y1: f32| {
        if x_normal {
            Aabb::new(a, y0, c - 0.22, b, y1, c + 0.22)
        } else {
            Aabb::new(c - 0.22, y0, a, c + 0.22, y1, b)
        }
    };
    vec![
        (CHAIR, mk(n0, n1, 0.0, 0.45)),
        (CHAIR, mk(nb, n1, 0.45, 0.92)),
    ]
}

/// A dining table with chairs, free-standing near the room centre with
/// 0.8 m clear around the table; returns the table centre.
fn table_set(
    rc: &mut RoomCtx,
    rng: &mut Rng,
    sizes: &[(f32, f32)],
    clear: f32,
) -> Option<[f32; 2]> {
    let long_x = rc.r.w() >= rc.r.h();
    let (rl, rs) = if long_x {
        (rc.r.w(), rc.r.h())
    } else {
        (rc.r.h(), rc.r.w())
    };
    let c = rc.centre();
    for &(tl, tw) in sizes {
        if tl + 2.0 * clear > rl || tw + 2.0 * clear > rs {
            continue;
        }
        let sl = ((rl - tl) / 2.0 - clear).min(0.5);
        let ss = ((rs - tw) / 2.0 - clear).min(0.3);
        for attempt in 0..6 {
            let (ol, os) = if attempt == 0 {
                (0.0, 0.0)
            } else {
                (uni(rng, -sl, sl), uni(rng, -ss, ss))
            };
            let (hx, hz) = if long_x {
                (tl / 2.0, tw / 2.0)
            } else {
                (tw / 2.0, tl / 2.0)
            };
            let (cx, cz) = if long_x {
                (c[0] + ol, c[1] + os)
            } else {
                (c[0] + os, c[1] + ol)
            };
            let (x0, x1, z0, z1) = (cx - hx, cx + hx, cz - hz, cz + hz);
            let zone = Aabb::new(x0 - clear, 0.0, z0 - clear, x1 + clear, 0.75, z1 + clear);
            if !rc.inside(&zone) || rc.collides(&zone) {
                continue;
            }
            let mut items: Vec<(ClassId, Aabb)> = table_boxes(x0, x1, z0, z1, 0.75)
                .iter()
                .map(|b| (b.class, Aabb::new(b.a0, b.y0, b.b0, b.a1, b.y1, b.b1)))
                .collect();
            // chairs along the long sides, and at the ends of long tables
            let k = ((tl / 0.6).floor() as usize).clamp(1, 3);
            for i in 0..k {
                let t = (i as f32 + 0.5) / k as f32;
                if long_x {
                    let cc = x0 + t * (x1 - x0);
                    items.extend(chair_world(false, z0, -1.0, cc));
                    items.extend(chair_world(false, z1, 1.0, cc));
                } else {
                    let cc = z0 + t * (z1 - z0);
                    items.extend(chair_world(true, x0, -1.0, cc));
                    items.extend(chair_world(true, x1, 1.0, cc));
                }
            }
            if tl >= 1.4 {
                if long_x {
                    items.extend(chair_world(true, x0, -1.0, cz));
                    items.extend(chair_world(true, x1, 1.0, cz));
                } else {
                    items.extend(chair_world(false, z0, -1.0, cx));
                    items.extend(chair_world(false, z1, 1.0, cx));
                }
            }
            if rc.place_at(&items, false) == Try::Ok {
                return Some([cx, cz]);
            }
        }
    }
    None
}

fn dining(rc: &mut RoomCtx, rng: &mut Rng) {
    let sizes = [
        (2.0, 1.0),
        (1.8, 0.95),
        (1.6, 0.9),
        (1.4, 0.85),
        (1.2, 0.8),
        (1.0, 0.8),
    ];
    let at = table_set(rc, rng, &sizes, 0.8);
    if chance(rng, 0.8) {
        let w = snap(uni(rng, 1.2, 1.6));
        rc.place_on_wall(rng, &SIDES, w, 0.45, &block(CABINET, w, 0.45, 0.85), false);
    }
    if chance(rng, 0.5) {
        rc.place_on_wall(rng, &SIDES, 1.0, 0.4, &block(CABINET, 1.0, 0.4, 1.9), false);
    }
    for _ in 0..rng.random_range(1..=2) {
        plant(rc, rng);
    }
    let n = picture_count(rc, rng).max(1);
    pictures(rc, rng, n);
    rc.ceiling_light(at.unwrap_or(rc.centre()));
}

/// A bed with headboard and pillows; `sideways` puts its long side against
/// the wall (footprint `l × w` instead of `w × l`).
fn bed_boxes(w: f32, l: f32, sideways: bool) -> Vec<LBox> {
    let mut v = vec![
        lb(BED, 0.0, w, 0.0, 0.06, 0.0, 1.0),
        lb(BED, 0.0, w, 0.06, l, 0.0, 0.3),
        lb(BED, 0.02, w - 0.02, 0.08, l - 0.02, 0.3, 0.52),
    ];
    if w >= 1.3 {
        v.push(lb(CUSHION, 0.1, w / 2.0 - 0.05, 0.12, 0.47, 0.52, 0.65));
        v.push(lb(CUSHION, w / 2.0 + 0.05, w - 0.1, 0.12, 0.47, 0.52, 0.65));
    } else {
        v.push(lb(CUSHION, 0.15, w - 0.15, 0.12, 0.47, 0.52, 0.65));
    }
    if sideways {
        for b in &mut v {
            *b = lb(b.class, b.b0, b.b1, b.a0, b.a1, b.y0, b.y1);
        }
    }
    v
}

fn bedroom(rc: &mut RoomCtx, rng: &mut Rng) {
    let small = rc.r.w().min(rc.r.h()) < 3.2;
    let sizes: &[(f32, f32)] = if small {
        &[(1.4, 2.0), (1.2, 2.0), (0.9, 1.9)]
    } else {
        &[(1.6, 2.0), (1.4, 2.0), (0.9, 1.9)]
    };
    let mut bed = rc
        .place_sized(rng, sizes, false, |w, l| bed_boxes(w, l, false))
        .map(|(s, u, w, _)| (s, u, w));
    if bed.is_none() {
        // a single bed with its long side against the wall (no nightstands),
        // then, as a last resort, without the path check
        let sideways = |l: f32, w: f32| bed_boxes(w, l, true);
        let _ = rc
            .place_sized(rng, &[(1.9, 0.9)], false, sideways)
            .is_some()
            || rc
                .place_sized(rng, &[(0.9, 1.9)], true, |w, l| bed_boxes(w, l, false))
                .map(|(s, u, w, _)| bed = Some((s, u, w)))
                .is_some()
            || rc.place_sized(rng, &[(1.9, 0.9)], true, sideways).is_some();
    }
    if let Some((s, u, w)) = bed {
        // nightstands with lamps, and a picture above the bed
        for a in [u - 0.47, u + w + 0.02] {
            let mut ns = vec![lb(CHEST_OF_DRAWERS, 0.0, 0.45, 0.0, 0.4, 0.0, 0.55)];
            if chance(rng, 0.6) {
                ns.push(lb(LIGHTING, 0.12, 0.33, 0.1, 0.31, 0.55, 0.9));
            }
            rc.place_local(s, a, &ns, false);
        }
        let pw = (w * 0.7).min(1.0);
        let pic = [lb(
            PICTURE,
            w / 2.0 - pw / 2.0,
            w / 2.0 + pw / 2.0,
            0.0,
            0.03,
            1.2,
            1.65,
        )];
        if chance(rng, 0.6) {
            rc.place_local(s, u, &pic, false);
        }
    }
    let area = rc.r.area();
    if chance(rng, 0.85) {
        let mut ws: Vec<(f32, f32)> = vec![(2.0, 0.6), (1.6, 0.6), (1.2, 0.6), (1.0, 0.6)];
        if chance(rng, 0.5) {
            ws.remove(0);
        }
        rc.place_sized(rng, &ws, false, |w, d| block(CABINET, w, d, 2.0));
    }
    for _ in 0..1 + usize::from(area >= 16.0) {
        if chance(rng, 0.5) {
            let w = snap(uni(rng, 0.8, 1.2));
            let chest = block(CHEST_OF_DRAWERS, w, 0.45, 0.8);
            rc.place_on_wall(rng, &SIDES, w, 0.45, &chest, false);
        }
    }
    if chance(rng, if area >= 14.0 { 0.5 } else { 0.3 }) {
        rc.place_sized(rng, &[(1.2, 0.6), (1.0, 0.55)], false, |w, d| {
            desk_boxes(w, d, false)
        });
    }
    if area >= 14.0 && chance(rng, 0.3) {
        let arm = [
            lb(CHAIR, 0.0, 0.75, 0.0, 0.75, 0.0, 0.45),
            lb(CHAIR, 0.0, 0.75, 0.0, 0.2, 0.45, 0.85),
        ];
        rc.place_on_wall(rng, &SIDES, 0.75, 0.75, &arm, false);
    }
    if chance(rng, 0.3) {
        plant(rc, rng);
    }
    let n = picture_count(rc, rng) / 2;
    pictures(rc, rng, n);
    rc.ceiling_light(rc.centre());
}

fn bathroom(rc: &mut RoomCtx, rng: &mut Rng) {
    let toilet = |_: f32, _: f32| {
        vec![
            lb(TOILET, 0.02, 0.42, 0.0, 0.2, 0.0, 0.8),
            lb(TOILET, 0.05, 0.39, 0.2, 0.7, 0.0, 0.42),
        ]
    };
    rc.place_sized(rng, &[(0.44, 0.7)], true, toilet);
    // sink on a vanity cabinet with a mirror above, else on a pedestal
    let vanity = |w: f32, _: f32| {
        vec![
            lb(CABINET, 0.0, w, 0.0, 0.48, 0.0, 0.8),
            lb(SINK, w / 2.0 - 0.25, w / 2.0 + 0.25, 0.06, 0.42, 0.8, 0.9),
            lb(MIRROR, w / 2.0 - 0.3, w / 2.0 + 0.3, 0.0, 0.02, 1.2, 1.8),
        ]
    };
    let pedestal = |mirror: bool| {
        let mut v = vec![
            lb(SINK, 0.2, 0.3, 0.05, 0.2, 0.0, 0.7),
            lb(SINK, 0.0, 0.5, 0.0, 0.45, 0.7, 0.85),
        ];
        if mirror {
            v.push(lb(MIRROR, 0.0, 0.5, 0.0, 0.02, 1.2, 1.8));
        }
        v
    };
    let _ = rc
        .place_sized(rng, &[(0.9, 0.48), (0.7, 0.48)], false, vanity)
        .is_some()
        || rc
            .place_on_wall(rng, &SIDES, 0.5, 0.45, &pedestal(true), false)
            .is_some()
        || rc
            .place_on_wall(rng, &SIDES, 0.5, 0.45, &pedestal(false), false)
            .is_some();
    let tub = rc.r.w().max(rc.r.h()) >= 2.6 && chance(rng, 0.6);
    let placed = tub
        && rc
            .place_sized(rng, &[(1.7, 0.75), (1.5, 0.7)], false, |w, d| {
                block(BATHTUB, w, d, 0.55)
            })
            .is_some();
    if !placed || (rc.r.area() >= 9.0 && chance(rng, 0.5)) {
        rc.place_sized(rng, &[(0.9, 0.9), (0.8, 0.8)], false, |w, d| {
            block(SHOWER, w, d, 2.0)
        });
    }
    for _ in 0..rng.random_range(1..=2) {
        let towel = [lb(TOWEL, 0.0, 0.5, 0.0, 0.05, 0.9, 1.5)];
        rc.place_on_wall(rng, &SIDES, 0.5, 0.05, &towel, false);
    }
    if chance(rng, 0.4) {
        rc.place_on_wall(
            rng,
            &SIDES,
            0.6,
            0.35,
            &block(CABINET, 0.6, 0.35, 1.8),
            false,
        );
    }
    if rc.r.area() >= 9.0 && chance(rng, 0.3) {
        rc.place_on_wall(rng, &SIDES, 0.35, 0.35, &plant_boxes(0.8), false);
    }
    rc.ceiling_light(rc.centre());
}

fn office(rc: &mut RoomCtx, rng: &mut Rng) {
    let sizes = [(1.6, 0.75), (1.4, 0.7), (1.2, 0.65), (1.0, 0.6)];
    rc.place_sized(rng, &sizes, false, |w, d| desk_boxes(w, d, true));
    for _ in 0..rng.random_range(1..=2) {
        let w = snap(uni(rng, 0.8, 1.2));
        let h = uni(rng, 1.6, 2.0);
        let shelf = shelving_boxes(rng, w, 0.35, h);
        rc.place_on_wall(rng, &SIDES, w, 0.35, &shelf, false);
    }
    if chance(rng, 0.5) {
        rc.place_on_wall(rng, &SIDES, 0.5, 0.6, &block(CABINET, 0.5, 0.6, 0.7), false);
    }
    if chance(rng, 0.3) {
        let arm = [
            lb(CHAIR, 0.0, 0.75, 0.0, 0.75, 0.0, 0.45),
            lb(CHAIR, 0.0, 0.75, 0.0, 0.2, 0.45, 0.85),
        ];
        rc.place_on_wall(rng, &SIDES, 0.75, 0.75, &arm, false);
    }
    if chance(rng, 0.6) {
        plant(rc, rng);
    }
    let n = picture_count(rc, rng).max(1);
    pictures(rc, rng, n);
    rc.ceiling_light(rc.centre());
}

fn corridor(rc: &mut RoomCtx, rng: &mut Rng) {
    let (long, along_x) = if rc.r.w() >= rc.r.h() {
        (rc.r.w(), true)
    } else {
        (rc.r.h(), false)
    };
    let n = (long / 2.5) as usize + rng.random_range(0..=1);
    pictures(rc, rng, n.max(1));
    for _ in 0..rng.random_range(0..=2) {
        rc.place_on_wall(rng, &SIDES, 0.35, 0.35, &plant_boxes(0.9), false);
    }
    if rc.r.w().min(rc.r.h()) >= 1.4 && chance(rng, 0.4) {
        rc.place_on_wall(
            rng,
            &SIDES,
            0.8,
            0.35,
            &block(CABINET, 0.8, 0.35, 0.85),
            false,
        );
    }
    let n = (long / 3.0).ceil().max(1.0) as usize;
    let c = rc.centre();
    for k in 0..n {
        let t = (k as f32 + 0.5) / n as f32;
        let at = if along_x {
            [rc.r.x0 + t * long, c[1]]
        } else {
            [c[0], rc.r.z0 + t * long]
        };
        rc.ceiling_light(at);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_msgs::mpcat40 as c;

    /// `assert!` that returns an error instead, so that checks can be run
    /// over many seeds and report which failed.
    macro_rules! ensure {
        ($cond:expr, $($arg:tt)+) => {
            let ok: bool = $cond;
            if !ok {
                return Err(format!($($arg)+));
            }
        };
    }

    type Check = Result<(), String>;

    fn bx(o: &SceneObject) -> ([f32; 3], [f32; 3]) {
        match &o.shape {
            ObjectShape::Box { min, max } => (*min, *max),
            ObjectShape::Mesh { .. } => panic!("generator emitted a mesh"),
        }
    }

    fn in_band(min: &[f32; 3], max: &[f32; 3]) -> bool {
        min[1] < NAV_Y_MAX && max[1] > NAV_Y_MIN
    }

    /// Strict 2D overlap of a box footprint with a rectangle.
    fn overlaps_2d(min: &[f32; 3], max: &[f32; 3], r: &[[f32; 2]; 2]) -> bool {
        min[0] < r[1][0] - 1e-4
            && r[0][0] < max[0] - 1e-4
            && min[2] < r[1][1] - 1e-4
            && r[0][1] < max[2] - 1e-4
    }

    fn check_structure(seed: u64) -> Check {
        let p = HouseParams::default();
        let (scene, plan) = generate_with_plan(seed, &p);
        let n = scene.rooms.len();
        ensure!((4..=9).contains(&n), "{n} rooms");
        ensure!(
            (8.0..=14.0 + 1e-3).contains(&plan.width),
            "width {}",
            plan.width
        );
        ensure!(
            (8.0..=14.0 + 1e-3).contains(&plan.depth),
            "depth {}",
            plan.depth
        );
        let count = |k: RoomKind| scene.rooms.iter().filter(|r| r.kind == k).count();
        ensure!(count(RoomKind::LivingRoom) == 1, "living rooms");
        ensure!(count(RoomKind::Kitchen) >= 1, "no kitchen");
        ensure!(count(RoomKind::Bedroom) >= 1, "no bedroom");
        ensure!(count(RoomKind::Bathroom) >= 1, "no bathroom");
        ensure!(count(RoomKind::Corridor) <= 1, "corridors");
        // the living room is the largest room (corridors aside)
        let area = |r: &Room| (r.max[0] - r.min[0]) * (r.max[1] - r.min[1]);
        let living = scene
            .rooms
            .iter()
            .find(|r| r.kind == RoomKind::LivingRoom)
            .unwrap();
        ensure!(
            scene
                .rooms
                .iter()
                .filter(|r| r.kind != RoomKind::Corridor)
                .all(|r| area(r) <= area(living) + 1e-3),
            "living room not the largest"
        );
        let t = p.wall_thickness;
        for o in &scene.objects {
            let (min, max) = bx(o);
            for k in 0..3 {
                ensure!(min[k].is_finite() && max[k].is_finite(), "{o:?}");
                ensure!(min[k] < max[k], "empty box {o:?}");
            }
            ensure!(min[0] >= -t && max[0] <= plan.width + t, "{o:?} outside");
            ensure!(min[2] >= -t && max[2] <= plan.depth + t, "{o:?} outside");
            ensure!(o.class > c::VOID && o.class < c::UNLABELED, "{o:?}");
        }
        for class in [c::FLOOR, c::CEILING, c::WALL, c::DOOR, c::WINDOW] {
            ensure!(
                scene.objects.iter().any(|o| o.class == class),
                "no object of class {class}"
            );
        }
        for (i, a) in scene.rooms.iter().enumerate() {
            let side = (a.max[0] - a.min[0]).min(a.max[1] - a.min[1]);
            let least = if a.kind == RoomKind::Corridor {
                p.min_corridor_width
            } else {
                p.min_room_side
            };
            ensure!(side >= least - 1e-3, "room {i} too narrow: {a:?}");
            for b in &scene.rooms[i + 1..] {
                let apart = a.max[0] <= b.min[0] + 1e-4
                    || b.max[0] <= a.min[0] + 1e-4
                    || a.max[1] <= b.min[1] + 1e-4
                    || b.max[1] <= a.min[1] + 1e-4;
                ensure!(apart, "rooms overlap: {a:?} {b:?}");
            }
        }
        ensure!(plan.rooms == scene.rooms, "plan rooms differ");
        ensure!(
            plan.object_rooms.len() == scene.objects.len(),
            "object_rooms"
        );
        Ok(())
    }

    /// No two boxes share volume: stacked parts (sink on counter, cushion on
    /// sofa) and walls meeting at corners only touch.
    fn check_no_overlap(seed: u64) -> Check {
        let scene = generate(seed, &HouseParams::default());
        let boxes: Vec<_> = scene.objects.iter().map(bx).collect();
        for i in 0..boxes.len() {
            for j in i + 1..boxes.len() {
                let (a, b) = (&boxes[i], &boxes[j]);
                let inter = (0..3).all(|k| a.0[k].max(b.0[k]) < a.1[k].min(b.1[k]) - 1e-3);
                ensure!(
                    !inter,
                    "{:?} and {:?} overlap",
                    scene.objects[i],
                    scene.objects[j]
                );
            }
        }
        Ok(())
    }

    fn check_doors_connect(seed: u64) -> Check {
        let (scene, plan) = generate_with_plan(seed, &HouseParams::default());
        let n = scene.rooms.len();
        let mut reached = vec![false; n];
        reached[0] = true;
        let mut changed = true;
        while changed {
            changed = false;
            for d in &plan.doors {
                let [a, b] = d.rooms;
                if reached[a] != reached[b] {
                    reached[a] = true;
                    reached[b] = true;
                    changed = true;
                }
            }
        }
        ensure!(reached.iter().all(|r| *r), "unreached rooms: {reached:?}");
        for d in &plan.doors {
            ensure!(d.width >= 0.9 - 1e-4, "narrow door {d:?}");
            ensure!((d.height - 2.1).abs() < 1e-4, "door height {d:?}");
            ensure!(d.rooms[0] != d.rooms[1], "door to itself");
        }
        Ok(())
    }

    fn check_clearance(seed: u64) -> Check {
        let (scene, plan) = generate_with_plan(seed, &HouseParams::default());
        clearance_of(&scene, &plan)
    }

    fn clearance_of(scene: &Scene, plan: &FloorPlan) -> Check {
        let p = HouseParams::default();
        for d in &plan.doors {
            for (k, z) in d.clear_zones.iter().enumerate() {
                let r = &scene.rooms[d.rooms[k]];
                ensure!(
                    z[1][0] - z[0][0] >= 1.0 - 1e-4 && z[1][1] - z[0][1] >= 1.0 - 1e-4,
                    "zone {z:?} smaller than 1 m"
                );
                ensure!(
                    z[0][0] >= r.min[0] - 1e-4
                        && z[1][0] <= r.max[0] + 1e-4
                        && z[0][1] >= r.min[1] - 1e-4
                        && z[1][1] <= r.max[1] + 1e-4,
                    "zone {z:?} outside room {r:?}"
                );
                for o in &scene.objects {
                    if o.class == c::WALL || o.class == c::DOOR {
                        continue;
                    }
                    let (min, max) = bx(o);
                    ensure!(
                        !(in_band(&min, &max) && overlaps_2d(&min, &max, z)),
                        "{o:?} stands in front of a doorway"
                    );
                }
            }
        }
        for (o, room) in scene.objects.iter().zip(&plan.object_rooms) {
            let Some(ri) = room else { continue };
            let r = &scene.rooms[*ri];
            let (min, max) = bx(o);
            ensure!(
                min[0] >= r.min[0] - 1e-4
                    && max[0] <= r.max[0] + 1e-4
                    && min[2] >= r.min[1] - 1e-4
                    && max[2] <= r.max[1] + 1e-4
                    && min[1] >= -1e-4
                    && max[1] <= p.wall_height + 1e-4,
                "{o:?} outside room {r:?}"
            );
        }
        Ok(())
    }

    /// The simulator's view: 5 cm cells, blocked within 0.1 m of any box in
    /// the agent's height band (slabs excluded). Returns the share of free
    /// cells in the largest component.
    fn free_space(seed: u64) -> Result<f64, String> {
        let (scene, plan) = generate_with_plan(seed, &HouseParams::default());
        free_space_of(&scene, &plan)
    }

    fn free_space_of(scene: &Scene, plan: &FloorPlan) -> Result<f64, String> {
        let nx = (plan.width / CELL).ceil() as usize;
        let nz = (plan.depth / CELL).ceil() as usize;
        let mut blocked = vec![false; nx * nz];
        let r = AGENT_RADIUS;
        for o in &scene.objects {
            if o.class == c::FLOOR || o.class == c::CEILING {
                continue;
            }
            let (min, max) = bx(o);
            if !in_band(&min, &max) {
                continue;
            }
            for j in 0..nz {
                let cz = (j as f32 + 0.5) * CELL;
                let dz = (min[2] - cz).max(cz - max[2]).max(0.0);
                if dz >= r {
                    continue;
                }
                for i in 0..nx {
                    let cx = (i as f32 + 0.5) * CELL;
                    let dx = (min[0] - cx).max(cx - max[0]).max(0.0);
                    if dx * dx + dz * dz < r * r {
                        blocked[j * nx + i] = true;
                    }
                }
            }
        }
        // label the 4-connected components of free cells
        let mut comp = vec![usize::MAX; nx * nz];
        let mut sizes = Vec::new();
        for s in 0..nx * nz {
            if blocked[s] || comp[s] != usize::MAX {
                continue;
            }
            let id = sizes.len();
            let mut stack = vec![s];
            comp[s] = id;
            let mut n = 0;
            while let Some(cell) = stack.pop() {
                n += 1;
                let (i, j) = (cell % nx, cell / nx);
                let mut nb = Vec::with_capacity(4);
                if i > 0 {
                    nb.push(cell - 1);
                }
                if i + 1 < nx {
                    nb.push(cell + 1);
                }
                if j > 0 {
                    nb.push(cell - nx);
                }
                if j + 1 < nz {
                    nb.push(cell + nx);
                }
                for q in nb {
                    if !blocked[q] && comp[q] == usize::MAX {
                        comp[q] = id;
                        stack.push(q);
                    }
                }
            }
            sizes.push(n);
        }
        let total: usize = sizes.iter().sum();
        let (big, &big_n) = sizes
            .iter()
            .enumerate()
            .max_by_key(|(_, n)| **n)
            .ok_or("no free cell")?;
        let frac = big_n as f64 / total as f64;
        ensure!(frac >= 0.9, "largest free component holds only {frac:.3}");
        for (ri, room) in scene.rooms.iter().enumerate() {
            let mut reachable = 0;
            for j in 0..nz {
                for i in 0..nx {
                    let (cx, cz) = ((i as f32 + 0.5) * CELL, (j as f32 + 0.5) * CELL);
                    let inside = cx > room.min[0]
                        && cx < room.max[0]
                        && cz > room.min[1]
                        && cz < room.max[1];
                    if inside && comp[j * nx + i] == big {
                        reachable += 1;
                    }
                }
            }
            // at least a square metre of each room can be reached
            ensure!(
                reachable >= 400,
                "room {ri} ({:?}): {reachable} reachable cells",
                room.kind
            );
        }
        Ok(frac)
    }

    /// Each kitchen holds a counter with a sink, each bedroom a bed with a
    /// pillow, each bathroom a toilet and a sink, the living room a sofa
    /// with cushions.
    fn check_semantics(seed: u64) -> Check {
        let (scene, plan) = generate_with_plan(seed, &HouseParams::default());
        for (ri, r) in scene.rooms.iter().enumerate() {
            let has = |class: ClassId| {
                scene
                    .objects
                    .iter()
                    .zip(&plan.object_rooms)
                    .any(|(o, room)| *room == Some(ri) && o.class == class)
            };
            let need = match r.kind {
                RoomKind::Kitchen => vec![c::COUNTER, c::SINK, c::APPLIANCES],
                RoomKind::Bedroom => vec![c::BED, c::CUSHION],
                RoomKind::Bathroom => vec![c::TOILET, c::SINK],
                RoomKind::LivingRoom => vec![c::SOFA, c::CUSHION],
                _ => vec![],
            };
            for class in need {
                ensure!(
                    has(class),
                    "{:?} room {ri} ({r:?}) lacks class {class}",
                    r.kind
                );
            }
            if r.kind != RoomKind::Corridor {
                ensure!(has(c::LIGHTING), "{:?} room {ri} has no light", r.kind);
            }
        }
        Ok(())
    }

    fn over(seeds: std::ops::Range<u64>, check: impl Fn(u64) -> Check) {
        for seed in seeds {
            if let Err(e) = check(seed) {
                panic!("seed {seed}: {e}");
            }
        }
    }

    #[test]
    fn same_seed_gives_same_scene() {
        let p = HouseParams::default();
        for seed in [0, 1, 42, 0xdead_beef, u64::MAX] {
            let (a, pa) = generate_with_plan(seed, &p);
            let (b, pb) = generate_with_plan(seed, &p);
            assert_eq!(a, b);
            assert_eq!(pa, pb);
            assert_eq!(a.fingerprint(), b.fingerprint());
            assert_eq!(a.name, format!("house-{seed:016x}"));
        }
    }

    #[test]
    fn different_seeds_give_different_houses() {
        let p = HouseParams::default();
        let mut fps: Vec<u64> = (0..30).map(|s| generate(s, &p).fingerprint()).collect();
        fps.sort_unstable();
        fps.dedup();
        assert_eq!(fps.len(), 30);
    }

    #[test]
    fn structure_is_valid() {
        over(0..50, check_structure);
    }

    #[test]
    fn objects_do_not_overlap() {
        over(0..20, check_no_overlap);
    }

    #[test]
    fn doorways_connect_all_rooms() {
        over(0..50, check_doors_connect);
    }

    #[test]
    fn doorways_are_clear_and_furniture_stays_in_rooms() {
        over(0..50, check_clearance);
    }

    #[test]
    fn free_space_is_connected() {
        over(0..20, |s| free_space(s).map(|_| ()));
    }

    #[test]
    fn rooms_hold_their_defining_furniture() {
        over(0..50, check_semantics);
    }

    #[test]
    fn checks_can_fail() {
        let p = HouseParams::default();
        let (scene, plan) = generate_with_plan(7, &p);
        assert!(clearance_of(&scene, &plan).is_ok());
        assert!(free_space_of(&scene, &plan).is_ok());
        let d = &plan.doors[0];
        let z = d.clear_zones[0];
        // a cabinet in front of a doorway
        let mut blocked = scene.clone();
        blocked.objects.push(SceneObject {
            class: c::CABINET,
            shape: ObjectShape::Box {
                min: [z[0][0] + 0.2, 0.0, z[0][1] + 0.2],
                max: [z[1][0] - 0.2, 0.9, z[1][1] - 0.2],
            },
        });
        assert!(clearance_of(&blocked, &plan).is_err());
        // every doorway walled up: rooms become unreachable
        let mut walled = scene.clone();
        for d in &plan.doors {
            walled.objects.push(SceneObject {
                class: c::WALL,
                shape: ObjectShape::Box {
                    min: [d.min[0], 0.0, d.min[1]],
                    max: [d.max[0], p.door_height, d.max[1]],
                },
            });
        }
        assert!(free_space_of(&walled, &plan).is_err());
    }

    #[test]
    fn object_counts_are_moderate() {
        let p = HouseParams::default();
        let mut counts = Vec::new();
        for seed in 0..30 {
            let (scene, plan) = generate_with_plan(seed, &p);
            let furniture = plan.object_rooms.iter().filter(|r| r.is_some()).count();
            counts.push((
                scene.objects.len(),
                scene.rooms.len(),
                plan.doors.len(),
                furniture,
            ));
        }
        eprintln!("(objects, rooms, doors, room objects): {counts:?}");
        for &(n, rooms, doors, furn) in &counts {
            assert!((120..=600).contains(&n), "{n} objects");
            assert!(doors + 1 >= rooms);
            assert!(furn >= 8 * rooms, "{furn} room objects for {rooms} rooms");
        }
    }

    #[test]
    fn unusual_params_still_give_valid_houses() {
        let small = HouseParams {
            min_width: 5.0,
            max_width: 5.0,
            min_depth: 5.0,
            max_depth: 6.0,
            min_rooms: 1,
            max_rooms: 3,
            window_probability: 1.0,
            ..HouseParams::default()
        };
        let big = HouseParams {
            min_width: 18.0,
            max_width: 20.0,
            min_rooms: 9,
            max_rooms: 12,
            corridor_probability: 1.0,
            ..HouseParams::default()
        };
        let bare = HouseParams {
            furnish: false,
            ..HouseParams::default()
        };
        let silly = HouseParams {
            max_width: 1.0,
            door_width: f32::NAN,
            wall_thickness: -1.0,
            max_rooms: 0,
            ..HouseParams::default()
        };
        for p in [small, big, bare.clone(), silly] {
            for seed in 0..5 {
                let (scene, plan) = generate_with_plan(seed, &p);
                assert!(!scene.rooms.is_empty());
                assert!(!plan.doors.is_empty() || scene.rooms.len() == 1);
                for o in &scene.objects {
                    let (min, max) = bx(o);
                    assert!(
                        (0..3).all(|k| min[k].is_finite() && min[k] < max[k]),
                        "{o:?}"
                    );
                    assert!(min[0] >= 0.0 && max[0] <= plan.width, "{o:?}");
                    assert!(min[2] >= 0.0 && max[2] <= plan.depth, "{o:?}");
                }
            }
        }
        let bare = generate(3, &bare);
        let full = generate(3, &HouseParams::default());
        assert!(bare.objects.len() < full.objects.len());
        // without furniture: structure, door leaves and curtains only
        let structural = [
            c::FLOOR,
            c::CEILING,
            c::WALL,
            c::DOOR,
            c::WINDOW,
            c::CURTAIN,
        ];
        assert!(bare.objects.iter().all(|o| structural.contains(&o.class)));
    }

    #[test]
    fn params_round_trip_through_json() {
        let p = HouseParams {
            max_rooms: 7,
            door_width: 0.95,
            ..HouseParams::default()
        };
        let s = serde_json::to_string(&p).unwrap();
        let back: HouseParams = serde_json::from_str(&s).unwrap();
        assert_eq!(p, back);
        // missing fields take their defaults
        let partial: HouseParams = serde_json::from_str(r#"{"max_rooms": 5}"#).unwrap();
        assert_eq!(partial.max_rooms, 5);
        assert_eq!(partial.wall_height, 2.6);
    }

    /// Many seeds (200 past the per-check tests' ranges), every check.
    #[test]
    fn stress_many_seeds() {
        let mut fails = Vec::new();
        let mut worst = 1.0f64;
        for seed in 1000..1200 {
            let checks: [(&str, Check); 6] = [
                ("structure", check_structure(seed)),
                ("overlap", check_no_overlap(seed)),
                ("doors", check_doors_connect(seed)),
                ("clearance", check_clearance(seed)),
                ("free", free_space(seed).map(|f| worst = worst.min(f))),
                ("semantics", check_semantics(seed)),
            ];
            for (name, r) in checks {
                if let Err(e) = r {
                    fails.push(format!("seed {seed} {name}: {e}"));
                }
            }
        }
        for f in &fails {
            eprintln!("{f}");
        }
        eprintln!("{} failures; worst free fraction {worst:.4}", fails.len());
        assert!(fails.is_empty());
    }
}
