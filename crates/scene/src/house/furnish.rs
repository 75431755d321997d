//! Furnishing by room kind: what each kind of room holds (kitchen
//! counters, sofa and TV, dining set, beds, bathroom fittings, desks,
//! shelving, pictures, plants, lamps), the boxes each item is built from,
//! and the order in which items are tried, so that the defining ones get
//! placed first.

use super::geom::{snap, Aabb};
use super::placement::{lb, LBox, RoomCtx, Side, Try, SIDES};
use super::rng::{chance, uni, Rng};
use super::EPS;
use crate::RoomKind;
use mast_msgs::mpcat40::{
    ClassId, APPLIANCES, BATHTUB, BED, CABINET, CHAIR, CHEST_OF_DRAWERS, COUNTER, CUSHION,
    FIREPLACE, LIGHTING, MIRROR, OBJECTS, PICTURE, PLANT, SHELVING, SHOWER, SINK, SOFA, TABLE,
    TOILET, TOWEL, TV_MONITOR,
};
use rand::RngExt;

pub(super) fn furnish(rc: &mut RoomCtx, rng: &mut Rng) {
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
