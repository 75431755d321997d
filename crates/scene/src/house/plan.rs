//! The floor plan: the footprint is split into leaves (rooms on the wall
//! centre lines, maybe with a corridor strip first), the leaves get room
//! kinds, and a spanning tree of doorways (plus maybe one or two extra)
//! links them.

use super::geom::Rect;
use super::rng::{chance, uni, Rng};
use super::{HouseParams, EPS, JAMB};
use crate::RoomKind;
use rand::RngExt;

/// A leaf of the split: a room's rectangle on the wall centre lines.
#[derive(Debug, Clone, Copy)]
pub(super) struct Leaf {
    pub(super) r: Rect,
    corridor: bool,
}

/// Splits `outer` (wall centre lines) into about `n` leaves, each side at
/// least `min_leaf`, optionally with a corridor strip first.
pub(super) fn split_plan(
    rng: &mut Rng,
    p: &HouseParams,
    outer: Rect,
    n: usize,
    min_leaf: f32,
) -> Vec<Leaf> {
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
pub(super) fn assign_kinds(rng: &mut Rng, leaves: &[Leaf], t: f32) -> Vec<RoomKind> {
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
pub(super) struct DoorRec {
    pub(super) a: usize,
    pub(super) b: usize,
    pub(super) along_x: bool,
    pub(super) c: f32,
    pub(super) cut0: f32,
    pub(super) cut1: f32,
}

/// A spanning tree over the rooms (randomised Kruskal: corridor and living
/// room edges first, bathroom edges last so bathrooms get one door), plus
/// maybe one or two extra doorways, each placed on the shared wall with
/// `door_margin` to the corners.
pub(super) fn choose_doors(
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
