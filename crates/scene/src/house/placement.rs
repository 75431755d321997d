//! Placing things in a room: [`RoomCtx`] holds a room while it is
//! furnished (its solids, keep-clear zones, doorway anchors and navigation
//! grids) and places items against a wall ([`Side`], in the wall's local
//! frame, [`LBox`]) or anywhere, only where they fit, collide with nothing
//! and keep the floor connected.

use super::geom::{Aabb, Rect};
use super::nav_grid::Grid;
use super::rng::{shuffle, Rng};
use super::{AGENT_RADIUS, EPS, GAP};
use crate::RoomKind;
use mast_msgs::mpcat40::{ClassId, LIGHTING};

/// Half the width of the paths kept open between furniture (m).
const PATH_HALF_WIDTH: f32 = 0.3;
/// Share of the free cells at [`PATH_HALF_WIDTH`] that must stay linked to
/// the doorways (the rest, small alcoves, is still reachable by the agent).
const PATH_SHARE: f32 = 0.9;
/// Spacing of candidate positions along a wall (m).
const STEP: f32 = 0.1;
/// Candidate placements of one item that may fail the navigation check
/// before the item is given up (bounds generation time).
const MAX_NAV_TRIES: usize = 40;

/// Which wall of a room an item stands against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Side {
    /// The wall at the room's smallest z, the item facing +z.
    S,
    /// The wall at the largest z, facing −z.
    N,
    /// The wall at the smallest x, facing +x.
    W,
    /// The wall at the largest x, facing −x.
    E,
}

pub(super) const SIDES: [Side; 4] = [Side::S, Side::N, Side::W, Side::E];

impl Side {
    pub(super) fn opposite(self) -> Side {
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
pub(super) struct LBox {
    pub(super) class: ClassId,
    pub(super) a0: f32,
    pub(super) a1: f32,
    pub(super) b0: f32,
    pub(super) b1: f32,
    pub(super) y0: f32,
    pub(super) y1: f32,
}

pub(super) fn lb(class: ClassId, a0: f32, a1: f32, b0: f32, b1: f32, y0: f32, y1: f32) -> LBox {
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
pub(super) enum Try {
    Ok,
    Collides,
    Blocks,
}

/// One room while it is being built.
#[derive(Debug, Clone)]
pub(super) struct RoomCtx {
    pub(super) idx: usize,
    pub(super) kind: RoomKind,
    /// Inner rectangle (wall faces).
    pub(super) r: Rect,
    /// Ceiling height.
    height: f32,
    /// Physical boxes in or at the room (items, door jambs, window panes).
    solids: Vec<Aabb>,
    /// Reserved volumes: doorway keep-clear zones, space in front of windows.
    pub(super) keep: Vec<Aabb>,
    /// Points that must stay reachable: one in each doorway's zone.
    pub(super) anchors: Vec<[f32; 2]>,
    /// The room's objects, in placement order.
    pub(super) items: Vec<(ClassId, Aabb)>,
    /// Grid at the agent radius.
    sim: Grid,
    /// Grid at half the kept path width.
    path: Grid,
}

impl RoomCtx {
    pub(super) fn new(idx: usize, kind: RoomKind, r: Rect, height: f32) -> RoomCtx {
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
    pub(super) fn side_sign(&self, along_x: bool, c: f32) -> f32 {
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
    pub(super) fn add_structure(&mut self, b: Aabb) {
        if b.in_band() {
            self.sim.stamp(&b);
            self.path.stamp(&b);
        }
        self.solids.push(b);
    }

    /// Whether the room holds an object of `class`.
    pub(super) fn has(&self, class: ClassId) -> bool {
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

    pub(super) fn centre(&self) -> [f32; 2] {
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

    pub(super) fn inside(&self, b: &Aabb) -> bool {
        b.min[0] >= self.r.x0 - EPS
            && b.max[0] <= self.r.x1 + EPS
            && b.min[2] >= self.r.z0 - EPS
            && b.max[2] <= self.r.z1 + EPS
            && b.min[1] >= -EPS
            && b.max[1] <= self.height + EPS
    }

    pub(super) fn collides(&self, b: &Aabb) -> bool {
        self.solids.iter().chain(&self.keep).any(|s| s.overlaps(b))
    }

    /// Adds the boxes (one item, possibly stacked parts) if they fit inside
    /// the room, hit nothing, and keep the floor connected. `relaxed` skips
    /// the 0.6 m path check (only the agent-radius check remains).
    pub(super) fn place_at(&mut self, items: &[(ClassId, Aabb)], relaxed: bool) -> Try {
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
    pub(super) fn place_local(&mut self, s: Side, u: f32, boxes: &[LBox], relaxed: bool) -> bool {
        let world = self.local(s, u, boxes);
        self.place_at(&world, relaxed) == Try::Ok
    }

    /// Places an item of footprint `w` (along the wall) × `d` against one of
    /// `sides`, at a random position that works; returns where.
    pub(super) fn place_on_wall(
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
    pub(super) fn place_sized(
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
    pub(super) fn ceiling_light(&mut self, at: [f32; 2]) {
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
