//! Geometry shared by every stage of the generator: floor rectangles
//! ([`Rect`]), world boxes ([`Aabb`]) and boxes along a wall line, the 5 cm
//! snap of house sizes, and [`Out`], the list of boxes the scene is made of,
//! in emission order.

use super::{EPS, NAV_Y_MAX, NAV_Y_MIN};
use crate::{ObjectShape, SceneObject};
use mast_msgs::mpcat40::ClassId;

/// Rounds to 5 cm.
pub(super) fn snap(v: f32) -> f32 {
    (v / 0.05).round() * 0.05
}

/// A rectangle on the floor, `[x0, x1] × [z0, z1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Rect {
    pub(super) x0: f32,
    pub(super) z0: f32,
    pub(super) x1: f32,
    pub(super) z1: f32,
}

impl Rect {
    pub(super) fn w(&self) -> f32 {
        self.x1 - self.x0
    }
    pub(super) fn h(&self) -> f32 {
        self.z1 - self.z0
    }
    pub(super) fn area(&self) -> f32 {
        self.w() * self.h()
    }
    pub(super) fn shrink(&self, d: f32) -> Rect {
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
pub(super) struct Aabb {
    pub(super) min: [f32; 3],
    pub(super) max: [f32; 3],
}

impl Aabb {
    /// The box spanning two corners, in any order.
    pub(super) fn new(x0: f32, y0: f32, z0: f32, x1: f32, y1: f32, z1: f32) -> Aabb {
        Aabb {
            min: [x0.min(x1), y0.min(y1), z0.min(z1)],
            max: [x0.max(x1), y0.max(y1), z0.max(z1)],
        }
    }
    /// Whether the interiors intersect (touching faces do not count).
    pub(super) fn overlaps(&self, o: &Aabb) -> bool {
        (0..3).all(|k| self.min[k] < o.max[k] - EPS && o.min[k] < self.max[k] - EPS)
    }
    /// Whether the box obstructs the agent (overlaps its height band).
    pub(super) fn in_band(&self) -> bool {
        self.min[1] < NAV_Y_MAX && self.max[1] > NAV_Y_MIN
    }
}

/// A box along a wall line: `u` along the line, `n` across it.
pub(super) fn line_rect(
    along_x: bool,
    u0: f32,
    u1: f32,
    n0: f32,
    n1: f32,
    y0: f32,
    y1: f32,
) -> Aabb {
    if along_x {
        Aabb::new(u0, y0, n0, u1, y1, n1)
    } else {
        Aabb::new(n0, y0, u0, n1, y1, u1)
    }
}

/// A box centred on the wall line at `c`, `half` thick on each side.
pub(super) fn line_box(
    along_x: bool,
    c: f32,
    u0: f32,
    u1: f32,
    y0: f32,
    y1: f32,
    half: f32,
) -> Aabb {
    line_rect(along_x, u0, u1, c - half, c + half, y0, y1)
}

/// The scene's objects as they are emitted.
#[derive(Default)]
pub(super) struct Out {
    pub(super) objects: Vec<SceneObject>,
    pub(super) rooms: Vec<Option<usize>>,
}

impl Out {
    /// Adds a box; degenerate or non-finite boxes are dropped.
    pub(super) fn push(&mut self, class: ClassId, b: Aabb, room: Option<usize>) {
        let ok = (0..3)
            .all(|k| b.min[k].is_finite() && b.max[k].is_finite() && b.max[k] - b.min[k] > 1e-3);
        if ok {
            self.objects.push(SceneObject {
                class,
                shape: ObjectShape::Box {
                    min: b.min,
                    max: b.max,
                },
                colour: None,
            });
            self.rooms.push(room);
        }
    }
}
