//! Walls and windows: walls along every leaf edge of the floor plan, cut
//! around the doorway and window openings, and the windows (with curtains)
//! on the exterior walls of each room.

use super::geom::{line_box, line_rect, Out, Rect};
use super::placement::RoomCtx;
use super::plan::Leaf;
use super::rng::{chance, shuffle, uni, Rng};
use super::{HouseParams, EPS, GAP, PROUD};
use crate::RoomKind;
use mast_msgs::mpcat40::{CURTAIN, WALL, WINDOW};

/// Smallest window-edge distance to a room corner (m).
const WINDOW_MARGIN: f32 = 0.45;

/// A hole in a wall on line `c`: `[u0, u1]` along it, `[y0, y1]` high.
#[derive(Debug, Clone, Copy)]
pub(super) struct Opening {
    pub(super) along_x: bool,
    pub(super) c: f32,
    pub(super) u0: f32,
    pub(super) u1: f32,
    pub(super) y0: f32,
    pub(super) y1: f32,
}

/// Walls along every leaf edge, without overlaps: walls along x are merged
/// over each line and run through the junctions (half a thickness past the
/// last edge), walls along z stop at every junction on their line.
pub(super) fn build_walls(leaves: &[Leaf], openings: &[Opening], t: f32, h: f32, out: &mut Out) {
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
pub(super) fn add_windows(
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
