//! The per-room navigation check: a grid of 5 cm cells (the simulator's)
//! with the cells near walls and obstacles blocked, and a flood fill that
//! tells whether the doorways stay linked through free cells.

use super::geom::{Aabb, Rect};
use super::CELL;

/// A grid of 5 cm cells over a room; a cell is blocked when its centre is
/// closer than `r` to a wall face or to the footprint of an obstacle.
#[derive(Debug, Clone)]
pub(super) struct Grid {
    rect: Rect,
    nx: usize,
    nz: usize,
    r: f32,
    blocked: Vec<bool>,
}

impl Grid {
    pub(super) fn new(rect: &Rect, r: f32) -> Grid {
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
    pub(super) fn stamp(&mut self, b: &Aabb) {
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
    pub(super) fn connected(&self, anchors: &[[f32; 2]], share: f32) -> bool {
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
