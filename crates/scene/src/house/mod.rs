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
//!
//! # Layout
//! [`generate_with_plan`] runs the stages in order: `plan` splits the
//! footprint into rooms, gives them kinds and picks the doorways; `walls`
//! builds the walls around the doorway and window openings and adds the
//! windows; `furnish` decides what each kind of room holds and places it
//! through `placement` (a room being furnished) and `nav_grid` (the
//! navigability check). `geom` and `rng` are the boxes and random draws they
//! share.

mod furnish;
mod geom;
mod nav_grid;
mod placement;
mod plan;
mod rng;
mod walls;

use crate::{Room, RoomKind, Scene};
use furnish::furnish;
use geom::{line_box, line_rect, snap, Aabb, Out, Rect};
use mast_msgs::mpcat40::{BED, CEILING, DOOR, FLOOR};
use placement::{RoomCtx, Try};
use plan::{assign_kinds, choose_doors, split_plan};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use rng::{chance, shuffle, uni};
use serde::{Deserialize, Serialize};
use walls::{add_windows, build_walls, Opening};

/// Cell size of the placement checker's grid (m), the simulator's.
const CELL: f32 = 0.05;
/// Agent radius (m): cells closer than this to an obstacle are blocked.
const AGENT_RADIUS: f32 = 0.1;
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
/// Geometric tolerance (m).
const EPS: f32 = 1e-4;
/// Inset of the exterior walls' outer faces from the footprint rectangle (m).
const OUTER_INSET: f32 = 0.01;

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
        textures: Vec::new(),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ObjectShape, SceneObject};
    use mast_msgs::mpcat40 as c;
    use mast_msgs::mpcat40::ClassId;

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
            colour: None,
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
                colour: None,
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
