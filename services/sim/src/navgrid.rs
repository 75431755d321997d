//! The navigation grid and geodesic distances.
//!
//! Like Habitat's navmesh (5 cm cells, agent radius 0.1 m), the grid says
//! where the agent's *centre* may be: a cell is navigable when there is floor
//! under it and no solid within the agent's radius between the step height
//! and the agent's height. Geodesic distances are shortest paths on the grid
//! with 16 neighbours (orthogonal, diagonal and knight moves, each allowed only
//! when the cells its segment crosses are navigable), which over-estimates a
//! straight-line distance by at most 2.8 % (8-neighbour grids: 8.2 %).
//!
//! A [`GeodesicField`] is computed on demand: Dijkstra's search from its
//! source runs only as far as the distances asked for so far, and resumes
//! when a farther one is asked. An episode of the tiny task (goal 1.5 m
//! away) then settles a few thousand cells instead of the whole house: the
//! sim spent about nine tenths of its CPU on whole-house fields before.
//! Pausing never changes a result: the search pops cells in the same order
//! whether or not it stops in between, so every distance is bit for bit
//! the one a complete search gives.

use crate::world::World;
use mast_scene::{ObjectShape, Scene};
use parry3d::math::{Isometry, Vector};
use parry3d::query::intersection_test;
use parry3d::shape::{Cuboid, TriMesh};
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::sync::{Arc, Mutex};

/// Grid settings (the `[sim.nav]` config section).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavParams {
    /// Cell side, metres. Default 0.05 (Habitat's navmesh cell).
    pub cell_size: f32,
    /// Agent cylinder radius, metres. Default 0.1.
    pub agent_radius: f32,
    /// Agent cylinder height, metres. Default 1.5.
    pub agent_height: f32,
    /// Solids lower than this above the floor do not block (rugs, sills),
    /// metres. Default 0.1.
    pub step_height: f32,
}

impl Default for NavParams {
    fn default() -> Self {
        NavParams {
            cell_size: 0.05,
            agent_radius: 0.1,
            agent_height: 1.5,
            step_height: 0.1,
        }
    }
}

/// Which cells of the floor the agent's centre may occupy. Row `i` runs
/// along z, column `j` along x; cell `(i, j)` covers
/// `x ∈ origin.x + [j, j+1)·cell`, `z ∈ origin.z + [i, i+1)·cell`.
#[derive(Debug, Clone, PartialEq)]
pub struct NavGrid {
    pub origin: [f32; 2],
    pub cell: f32,
    pub width: usize,
    pub depth: usize,
    /// Shared with the geodesic fields, which search it.
    navigable: Arc<[bool]>,
    /// Connected component ("island") of each navigable cell, `u32::MAX` elsewhere.
    island: Arc<[u32]>,
    island_sizes: Vec<usize>,
    /// The navigable cells, row-major.
    navigable_cells: Vec<(usize, usize)>,
}

/// A move: `(di, dj, cost in cells, cells the segment also crosses)`.
type Move = (i32, i32, f32, [(i32, i32); 2]);

/// The 16 moves.
const MOVES: [Move; 16] = {
    const S2: f32 = std::f32::consts::SQRT_2;
    const S5: f32 = 2.236_068;
    [
        (0, 1, 1.0, [(0, 1), (0, 1)]),
        (0, -1, 1.0, [(0, -1), (0, -1)]),
        (1, 0, 1.0, [(1, 0), (1, 0)]),
        (-1, 0, 1.0, [(-1, 0), (-1, 0)]),
        (1, 1, S2, [(1, 0), (0, 1)]),
        (1, -1, S2, [(1, 0), (0, -1)]),
        (-1, 1, S2, [(-1, 0), (0, 1)]),
        (-1, -1, S2, [(-1, 0), (0, -1)]),
        (1, 2, S5, [(0, 1), (1, 1)]),
        (1, -2, S5, [(0, -1), (1, -1)]),
        (-1, 2, S5, [(0, 1), (-1, 1)]),
        (-1, -2, S5, [(0, -1), (-1, -1)]),
        (2, 1, S5, [(1, 0), (1, 1)]),
        (2, -1, S5, [(1, 0), (1, -1)]),
        (-2, 1, S5, [(-1, 0), (-1, 1)]),
        (-2, -1, S5, [(-1, 0), (-1, -1)]),
    ]
};

impl NavGrid {
    /// Builds the grid of `scene` (whose ray-cast `world` is given).
    ///
    /// Obstacles are the objects spanning any height in `[step_height,
    /// agent_height]`. A box blocks every cell whose centre lies within the
    /// agent radius of its footprint (exact distance to the rectangle). A
    /// mesh blocks the cells whose column of that height band its surface
    /// crosses (parry intersection test), dilated by the radius plus half a
    /// cell diagonal, so that no centre is nearer than the radius. Floor: a
    /// downward ray from the step height must hit a surface no lower than
    /// `step_height` below the floor. Beyond the grid counts as solid.
    pub fn build(scene: &Scene, world: &World, p: &NavParams) -> NavGrid {
        let Some((lo, hi)) = scene.bounds() else {
            return NavGrid::from_mask([0.0, 0.0], p.cell_size, 0, 0, vec![]);
        };
        let cell = p.cell_size;
        let r = p.agent_radius;
        let origin = [lo[0], lo[2]];
        let width = ((hi[0] - lo[0]) / cell).ceil().max(1.0) as usize;
        let depth = ((hi[2] - lo[2]) / cell).ceil().max(1.0) as usize;
        // Cells whose centre is too near a solid, and cells a mesh crosses.
        let mut near = vec![false; width * depth];
        let mut crossed = vec![false; width * depth];
        let (band_lo, band_hi) = (p.step_height, p.agent_height);
        let span = |a: f32, b: f32, o: f32, n: usize| {
            let first = (((a - o) / cell).floor().max(0.0) as usize).min(n);
            let last = (((b - o) / cell).ceil().max(0.0) as usize).min(n);
            first..last
        };
        let centre = |i: usize, j: usize| {
            (
                origin[0] + (j as f32 + 0.5) * cell,
                origin[1] + (i as f32 + 0.5) * cell,
            )
        };
        for obj in &scene.objects {
            let (bmin, bmax) = obj.shape.bounds();
            if bmax[1] <= band_lo || bmin[1] >= band_hi {
                continue;
            }
            match &obj.shape {
                ObjectShape::Box { .. } => {
                    for i in span(bmin[2] - r, bmax[2] + r, origin[1], depth) {
                        for j in span(bmin[0] - r, bmax[0] + r, origin[0], width) {
                            let (x, z) = centre(i, j);
                            let dx = (bmin[0] - x).max(0.0).max(x - bmax[0]);
                            let dz = (bmin[2] - z).max(0.0).max(z - bmax[2]);
                            if dx * dx + dz * dz < r * r {
                                near[i * width + j] = true;
                            }
                        }
                    }
                }
                ObjectShape::Mesh {
                    vertices,
                    triangles,
                } => {
                    if triangles.is_empty() {
                        continue;
                    }
                    let pts = vertices.iter().map(|v| (*v).into()).collect();
                    let mesh = TriMesh::new(pts, triangles.clone());
                    let half = (band_hi - band_lo) / 2.0;
                    let column = Cuboid::new(Vector::new(cell / 2.0, half, cell / 2.0));
                    for i in span(bmin[2], bmax[2], origin[1], depth) {
                        for j in span(bmin[0], bmax[0], origin[0], width) {
                            let (x, z) = centre(i, j);
                            let at = Isometry::translation(x, band_lo + half, z);
                            if intersection_test(&at, &column, &Isometry::identity(), &mesh)
                                .unwrap_or(false)
                            {
                                crossed[i * width + j] = true;
                            }
                        }
                    }
                }
            }
        }
        // A crossed cell may hold the surface anywhere inside it: dilate by
        // the radius plus half its diagonal (cell-centre distance).
        let reach = r / cell + std::f32::consts::FRAC_1_SQRT_2;
        let k = reach.ceil() as i32;
        let disk: Vec<(i32, i32)> = (-k..=k)
            .flat_map(|di| (-k..=k).map(move |dj| (di, dj)))
            .filter(|&(di, dj)| ((di * di + dj * dj) as f32) < reach * reach)
            .collect();
        let edge = (r / cell - 0.5).max(0.0).ceil() as usize;
        let mut navigable = vec![false; width * depth];
        for i in 0..depth {
            for j in 0..width {
                // Beyond the grid counts as solid.
                if i < edge || j < edge || i + edge >= depth || j + edge >= width {
                    continue;
                }
                if near[i * width + j] {
                    continue;
                }
                let mesh_near = disk.iter().any(|(di, dj)| {
                    let (ii, jj) = (i as i32 + di, j as i32 + dj);
                    ii >= 0
                        && jj >= 0
                        && (ii as usize) < depth
                        && (jj as usize) < width
                        && crossed[ii as usize * width + jj as usize]
                });
                if mesh_near {
                    continue;
                }
                let (x, z) = centre(i, j);
                let floor = world.cast([x, band_lo, z], [0.0, -1.0, 0.0], 2.0 * band_lo);
                navigable[i * width + j] = floor.is_some();
            }
        }
        NavGrid::from_mask(origin, cell, width, depth, navigable)
    }

    /// A grid from an explicit mask (row-major, `depth` rows of `width`).
    pub fn from_mask(
        origin: [f32; 2],
        cell: f32,
        width: usize,
        depth: usize,
        navigable: Vec<bool>,
    ) -> NavGrid {
        assert_eq!(navigable.len(), width * depth, "mask size");
        let (island, island_sizes) = label_islands(&navigable, width, depth);
        let navigable_cells = (0..depth)
            .flat_map(|i| (0..width).map(move |j| (i, j)))
            .filter(|&(i, j)| navigable[i * width + j])
            .collect();
        NavGrid {
            origin,
            cell,
            width,
            depth,
            navigable: navigable.into(),
            island: island.into(),
            island_sizes,
            navigable_cells,
        }
    }

    #[inline]
    fn index(&self, i: i32, j: i32) -> Option<usize> {
        cell_index(self.width, self.depth, i, j)
    }

    /// The navigable cells `(row, column)`, row-major.
    pub fn navigable_cells(&self) -> &[(usize, usize)] {
        &self.navigable_cells
    }

    /// The cell `(row, column)` holding world point `(x, z)`, if inside the grid.
    pub fn cell_of(&self, x: f32, z: f32) -> Option<(usize, usize)> {
        let j = ((x - self.origin[0]) / self.cell).floor();
        let i = ((z - self.origin[1]) / self.cell).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.depth && (j as usize) < self.width)
            .then_some((i as usize, j as usize))
    }

    /// World `(x, z)` of the centre of cell `(i, j)`.
    pub fn centre(&self, i: usize, j: usize) -> (f32, f32) {
        (
            self.origin[0] + (j as f32 + 0.5) * self.cell,
            self.origin[1] + (i as f32 + 0.5) * self.cell,
        )
    }

    /// Whether cell `(i, j)` is navigable.
    pub fn is_navigable(&self, i: usize, j: usize) -> bool {
        self.navigable[i * self.width + j]
    }

    /// Whether world point `(x, z)` lies in a navigable cell.
    pub fn is_navigable_point(&self, x: f32, z: f32) -> bool {
        self.cell_of(x, z)
            .is_some_and(|(i, j)| self.is_navigable(i, j))
    }

    /// The island of cell `(i, j)`, if navigable.
    pub fn island_of(&self, i: usize, j: usize) -> Option<u32> {
        let id = self.island[i * self.width + j];
        (id != u32::MAX).then_some(id)
    }

    /// Whether a [`GeodesicField`] towards `(gx, gz)` gives point `(x, z)` a
    /// finite distance ([`GeodesicField::at_point`]: the point's cell or one
    /// of its 8 neighbours on the goal's island), answered from the islands
    /// without a search.
    pub fn reaches(&self, x: f32, z: f32, gx: f32, gz: f32) -> bool {
        let Some(goal) = self.cell_of(gx, gz).and_then(|(i, j)| self.island_of(i, j)) else {
            return false;
        };
        let Some((i, j)) = self.cell_of(x, z) else {
            return false;
        };
        (-1..=1).any(|di| {
            (-1..=1).any(|dj| {
                self.index(i as i32 + di, j as i32 + dj)
                    .is_some_and(|k| self.island[k] == goal)
            })
        })
    }

    /// Cell count of each island.
    pub fn island_sizes(&self) -> &[usize] {
        &self.island_sizes
    }

    /// Number of navigable cells.
    pub fn navigable_count(&self) -> usize {
        self.island_sizes.iter().sum()
    }

    /// The mask, row-major, 1 navigable and 0 not.
    pub fn mask_bytes(&self) -> Vec<u8> {
        self.navigable.iter().map(|&b| b as u8).collect()
    }

    /// Geodesic distances from every cell to the cell holding `(x, z)`,
    /// computed as they are asked for.
    pub fn geodesic_field(&self, x: f32, z: f32) -> GeodesicField {
        let source = self
            .cell_of(x, z)
            .filter(|&(i, j)| self.is_navigable(i, j))
            .map(|(i, j)| i * self.width + j);
        let mut search = Search {
            dist: vec![f32::INFINITY; self.width * self.depth],
            heap: BinaryHeap::new(),
        };
        if let Some(k) = source {
            search.dist[k] = 0.0;
            search.heap.push(Entry(0.0, k));
        }
        GeodesicField {
            width: self.width,
            depth: self.depth,
            cell: self.cell,
            navigable: self.navigable.clone(),
            island: self.island.clone(),
            source,
            search: Mutex::new(search),
        }
    }
}

#[inline]
fn cell_index(width: usize, depth: usize, i: i32, j: i32) -> Option<usize> {
    (i >= 0 && j >= 0 && (i as usize) < depth && (j as usize) < width)
        .then(|| i as usize * width + j as usize)
}

/// Islands are 4-connected components: every allowed move (diagonal and
/// knight moves included) stays inside one. Returns each cell's island
/// (`u32::MAX` off the navigable area) and each island's size.
fn label_islands(navigable: &[bool], width: usize, depth: usize) -> (Vec<u32>, Vec<usize>) {
    let mut island = vec![u32::MAX; width * depth];
    let mut sizes = Vec::new();
    let mut stack = Vec::new();
    for start in 0..navigable.len() {
        if !navigable[start] || island[start] != u32::MAX {
            continue;
        }
        let id = sizes.len() as u32;
        let mut size = 0;
        island[start] = id;
        stack.push(start);
        while let Some(k) = stack.pop() {
            size += 1;
            let (i, j) = ((k / width) as i32, (k % width) as i32);
            for (di, dj) in [(0i32, 1i32), (0, -1), (1, 0), (-1, 0)] {
                if let Some(n) = cell_index(width, depth, i + di, j + dj) {
                    if navigable[n] && island[n] == u32::MAX {
                        island[n] = id;
                        stack.push(n);
                    }
                }
            }
        }
        sizes.push(size);
    }
    (island, sizes)
}

/// A cell waiting in Dijkstra's queue: its tentative distance, metres.
#[derive(Debug, PartialEq)]
struct Entry(f32, usize);
impl Eq for Entry {}
impl Ord for Entry {
    // Reversed: `BinaryHeap` is a max-heap and the nearest cell comes first;
    // ties by index, so the order is fixed.
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// A paused Dijkstra search: the distances found so far and the queue.
#[derive(Debug)]
struct Search {
    dist: Vec<f32>,
    heap: BinaryHeap<Entry>,
}

/// Geodesic distance to one point (the source) from every cell of a
/// [`NavGrid`], found on demand (see the module docs). Queries take `&self`;
/// the search state sits behind a lock, so an episode can be read from the
/// render threads.
#[derive(Debug)]
pub struct GeodesicField {
    width: usize,
    depth: usize,
    cell: f32,
    navigable: Arc<[bool]>,
    island: Arc<[u32]>,
    /// The source cell; `None` when the point is not navigable, and every
    /// distance is infinite.
    source: Option<usize>,
    search: Mutex<Search>,
}

impl GeodesicField {
    fn lock(&self) -> std::sync::MutexGuard<'_, Search> {
        // A panic while searching leaves nothing half-written that matters:
        // every distance is a valid upper bound at any point of the search.
        self.search.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Pops the nearest queued cell and relaxes its moves; false when the
    /// queue is empty.
    fn advance(&self, s: &mut Search) -> bool {
        let Some(Entry(d, k)) = s.heap.pop() else {
            return false;
        };
        if d > s.dist[k] {
            return true; // a stale entry: the cell was reached shorter since
        }
        let (i, j) = ((k / self.width) as i32, (k % self.width) as i32);
        let at = |i: i32, j: i32| cell_index(self.width, self.depth, i, j);
        for &(di, dj, cost, via) in &MOVES {
            let Some(n) = at(i + di, j + dj) else {
                continue;
            };
            if !self.navigable[n] {
                continue;
            }
            let crossable = via
                .iter()
                .all(|&(vi, vj)| at(i + vi, j + vj).is_some_and(|v| self.navigable[v]));
            if !crossable {
                continue;
            }
            let nd = d + cost * self.cell;
            if nd < s.dist[n] {
                s.dist[n] = nd;
                s.heap.push(Entry(nd, n));
            }
        }
        true
    }

    /// The final distance of cell `k`. A cell's distance is final once the
    /// queue holds nothing nearer than it: every later relaxation starts at
    /// least that far and adds a positive move.
    fn settled(&self, s: &mut Search, k: usize) -> f32 {
        if self
            .source
            .is_none_or(|src| self.island[k] != self.island[src])
        {
            return f32::INFINITY; // another island, or off the navigable area
        }
        loop {
            let t = s.dist[k];
            match s.heap.peek() {
                Some(e) if !(t.is_finite() && e.0 >= t) => {
                    self.advance(s);
                }
                _ => return t,
            }
        }
    }

    /// Distance from the centre of cell `(i, j)`; `+inf` if unreachable.
    pub fn at_cell(&self, i: usize, j: usize) -> f32 {
        let mut s = self.lock();
        self.settled(&mut s, i * self.width + j)
    }

    /// Every cell within `bound` metres of the source, row-major, with its
    /// distance: the search runs until nothing nearer than `bound` is queued,
    /// and no farther.
    pub fn cells_within(&self, bound: f32) -> Vec<(usize, usize, f32)> {
        let mut s = self.lock();
        while s.heap.peek().is_some_and(|e| e.0 <= bound) {
            self.advance(&mut s);
        }
        // A cell within `bound` is never more than `bound` away in a straight
        // line: look in the square around the source only.
        let Some(source) = self.source else {
            return Vec::new();
        };
        let (si, sj) = (source / self.width, source % self.width);
        let r = (bound.max(0.0) / self.cell).ceil() as usize + 1;
        let mut out = Vec::new();
        for i in si.saturating_sub(r)..(si + r + 1).min(self.depth) {
            for j in sj.saturating_sub(r)..(sj + r + 1).min(self.width) {
                let d = s.dist[i * self.width + j];
                if d <= bound {
                    out.push((i, j, d));
                }
            }
        }
        out
    }

    /// Distance from world point `(x, z)`: the best over the point's cell
    /// and its 8 neighbours of (cell distance + straight offset to the cell
    /// centre). `+inf` off the grid or where the goal is unreachable.
    pub fn at_point(&self, grid: &NavGrid, x: f32, z: f32) -> f32 {
        let Some((i, j)) = grid.cell_of(x, z) else {
            return f32::INFINITY;
        };
        let mut s = self.lock();
        let mut best = f32::INFINITY;
        for di in -1..=1 {
            for dj in -1..=1 {
                if let Some(k) = grid.index(i as i32 + di, j as i32 + dj) {
                    let d = self.settled(&mut s, k);
                    if d.is_finite() {
                        let (cx, cz) = grid.centre(k / grid.width, k % grid.width);
                        best = best.min(d + ((x - cx).powi(2) + (z - cz).powi(2)).sqrt());
                    }
                }
            }
        }
        best
    }

    /// All distances, row-major like the grid (this completes the search).
    pub fn distances(&self) -> Vec<f32> {
        let mut s = self.lock();
        while self.advance(&mut s) {}
        s.dist.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mast_msgs::mpcat40 as c;
    use mast_scene::SceneObject;
    use proptest::prelude::*;

    fn grid_from(rows: &[&str]) -> NavGrid {
        let depth = rows.len();
        let width = rows[0].len();
        let mask = rows
            .iter()
            .flat_map(|r| r.chars().map(|ch| ch == '.'))
            .collect();
        NavGrid::from_mask([0.0, 0.0], 1.0, width, depth, mask)
    }

    /// Bellman-Ford over the same 16-neighbour graph: the reference.
    fn brute_force(g: &NavGrid, source: usize) -> Vec<f32> {
        let n = g.width * g.depth;
        let mut d = vec![f32::INFINITY; n];
        d[source] = 0.0;
        for _ in 0..n {
            let mut changed = false;
            for k in 0..n {
                if !g.navigable[k] || !d[k].is_finite() {
                    continue;
                }
                let (i, j) = ((k / g.width) as i32, (k % g.width) as i32);
                for &(di, dj, cost, via) in &MOVES {
                    let ok = g.index(i + di, j + dj).is_some_and(|t| g.navigable[t])
                        && via
                            .iter()
                            .all(|&(a, b)| g.index(i + a, j + b).is_some_and(|t| g.navigable[t]));
                    if ok {
                        let t = g.index(i + di, j + dj).unwrap();
                        if d[k] + cost < d[t] - 1e-6 {
                            d[t] = d[k] + cost;
                            changed = true;
                        }
                    }
                }
            }
            if !changed {
                break;
            }
        }
        d
    }

    #[test]
    fn geodesic_matches_hand_computed_paths() {
        let g = grid_from(&[".....", ".###.", ".#...", ".#.#.", "...#."]);
        let f = g.geodesic_field(0.5, 0.5);
        assert_eq!(f.at_cell(0, 0), 0.0);
        assert!((f.at_cell(0, 4) - 4.0).abs() < 1e-6);
        // Around the wall: down the left column, then right; no corner cutting.
        assert!((f.at_cell(4, 2) - 6.0).abs() < 1e-5, "{}", f.at_cell(4, 2));
        assert!((f.at_cell(2, 2) - 8.0).abs() < 1e-5, "{}", f.at_cell(2, 2));
        // Knight moves shorten open diagonals.
        let open = grid_from(&["....", "....", "...."]);
        let f = open.geodesic_field(0.5, 0.5);
        assert!((f.at_cell(2, 1) - 5f32.sqrt()).abs() < 1e-5);
        // Unreachable islands stay infinite.
        let split = grid_from(&["..#..", "..#.."]);
        assert!(split.geodesic_field(0.5, 0.5).at_cell(0, 4).is_infinite());
        assert_eq!(split.island_sizes(), &[4, 4]);
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, rng_seed: proptest::test_runner::RngSeed::Fixed(0x6d61_7374), ..ProptestConfig::default() })]
        #[test]
        fn dijkstra_equals_brute_force(mask in proptest::collection::vec(proptest::bool::weighted(0.75), 64), src in 0usize..64) {
            let mut mask = mask;
            mask[src] = true;
            let g = NavGrid::from_mask([0.0, 0.0], 1.0, 8, 8, mask);
            let (x, z) = g.centre(src / 8, src % 8);
            let fast = g.geodesic_field(x, z);
            let slow = brute_force(&g, src);
            for (k, &b) in slow.iter().enumerate() {
                let a = fast.distances()[k];
                prop_assert!((a.is_infinite() && b.is_infinite()) || (a - b).abs() < 1e-4, "cell {k}: {a} vs {b}");
                // Finite distance <=> same island.
                let same = g.island[k] != u32::MAX && g.island[k] == g.island[src];
                prop_assert_eq!(a.is_finite(), same);
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, rng_seed: proptest::test_runner::RngSeed::Fixed(0x7265_6163), ..ProptestConfig::default() })]
        /// `reaches` (islands, no search) says exactly when `at_point` is
        /// finite, for points anywhere on and off the navigable area.
        #[test]
        fn reaches_agrees_with_the_search(
            mask in proptest::collection::vec(proptest::bool::weighted(0.6), 100),
            goal in (-0.5f32..5.5, -0.5f32..5.5),
            points in proptest::collection::vec((-0.5f32..5.5, -0.5f32..5.5), 1..16),
        ) {
            let g = NavGrid::from_mask([0.0, 0.0], 0.5, 10, 10, mask);
            let field = g.geodesic_field(goal.0, goal.1);
            for (x, z) in points {
                prop_assert_eq!(
                    g.reaches(x, z, goal.0, goal.1),
                    field.at_point(&g, x, z).is_finite(),
                    "point ({}, {}) towards ({}, {})", x, z, goal.0, goal.1
                );
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, rng_seed: proptest::test_runner::RngSeed::Fixed(0x6c61_7a79), ..ProptestConfig::default() })]
        /// However the questions come (cells in any order, bounded lists,
        /// points), each answer is bit for bit the complete search's.
        #[test]
        fn a_paused_search_answers_exactly_as_a_complete_one(
            mask in proptest::collection::vec(proptest::bool::weighted(0.8), 144),
            src in 0usize..144,
            asks in proptest::collection::vec((0usize..144, 0u8..3, 0.0f32..6.0), 1..12),
        ) {
            let mut mask = mask;
            mask[src] = true;
            let g = NavGrid::from_mask([0.0, 0.0], 0.5, 12, 12, mask);
            let (x, z) = g.centre(src / 12, src % 12);
            let complete = g.geodesic_field(x, z).distances();
            let lazy = g.geodesic_field(x, z);
            for (k, kind, r) in asks {
                let (i, j) = (k / 12, k % 12);
                match kind {
                    0 => prop_assert_eq!(lazy.at_cell(i, j).to_bits(), complete[k].to_bits()),
                    1 => {
                        let want: Vec<(usize, usize, f32)> = (0..144)
                            .filter(|&c| complete[c] <= r)
                            .map(|c| (c / 12, c % 12, complete[c]))
                            .collect();
                        prop_assert_eq!(lazy.cells_within(r), want);
                    }
                    _ => {
                        let (px, pz) = (j as f32 * 0.5 + 0.1, i as f32 * 0.5 + 0.37);
                        let fresh = g.geodesic_field(x, z);
                        fresh.distances();
                        prop_assert_eq!(lazy.at_point(&g, px, pz).to_bits(), fresh.at_point(&g, px, pz).to_bits());
                    }
                }
            }
            prop_assert_eq!(lazy.distances(), complete);
        }
    }

    #[test]
    fn a_short_question_searches_a_small_part_of_a_large_grid() {
        // 10 m × 10 m of open floor in 5 cm cells: 40 000 cells.
        let g = NavGrid::from_mask([0.0, 0.0], 0.05, 200, 200, vec![true; 40_000]);
        let f = g.geodesic_field(5.0, 5.0);
        let near = f.cells_within(1.5);
        // The disc of radius 1.5 m holds about π·30² ≈ 2 800 cells.
        assert!((2_500..3_100).contains(&near.len()), "{}", near.len());
        let searched = f.lock().dist.iter().filter(|d| d.is_finite()).count();
        assert!(
            searched < 4_000,
            "{searched} cells reached for a 1.5 m question"
        );
        // From the source cell's centre (5.025, 5.025): at least 6.89 m straight.
        assert!(f.at_point(&g, 9.9, 9.9) > 6.89);
        assert!(f.distances().iter().all(|d| d.is_finite()));
    }

    #[test]
    fn a_wall_blocks_cells_within_the_agent_radius_and_floor_is_required() {
        let obj = SceneObject::boxed;
        // 2 m × 2 m floor; a wall across x at z ∈ [0.95, 1.05] leaving a gap x > 1.5.
        let scene = Scene {
            objects: vec![
                obj(c::FLOOR, [0.0, -0.1, 0.0], [2.0, 0.0, 2.0]),
                obj(c::WALL, [0.0, 0.0, 0.95], [1.5, 2.5, 1.05]),
                // A picture above the agent's height blocks nothing.
                obj(c::PICTURE, [0.2, 1.6, 0.3], [0.8, 2.0, 0.35]),
            ],
            ..Default::default()
        };
        let world = World::new(&scene);
        let g = NavGrid::build(&scene, &world, &NavParams::default());
        assert_eq!((g.width, g.depth), (40, 40));
        // Centres within 0.1 m of the wall are blocked, farther ones free.
        assert!(!g.is_navigable_point(0.5, 1.0));
        assert!(!g.is_navigable_point(0.5, 0.88));
        assert!(g.is_navigable_point(0.5, 0.80));
        assert!(g.is_navigable_point(0.5, 0.32));
        // Beyond the grid counts as solid: the border is blocked too.
        assert!(!g.is_navigable_point(0.03, 0.5));
        assert!(g.is_navigable_point(0.13, 0.5));
        // One island: around the wall's end.
        assert_eq!(g.island_sizes().len(), 1);
        let f = g.geodesic_field(0.5, 0.5);
        let d = f.at_point(&g, 0.5, 1.5);
        // Must go round the wall end at x≈1.6: ≥ 2·sqrt(1.1² + 0.5²).
        assert!(
            d > 2.0 * (1.1f32.powi(2) + 0.5f32.powi(2)).sqrt() - 0.05,
            "{d}"
        );
        assert!(d < 2.7, "{d}");
        // The same scene as meshes gives the same grid.
        let meshes = Scene {
            objects: scene.objects.iter().map(SceneObject::to_mesh).collect(),
            ..Default::default()
        };
        let gm = NavGrid::build(&meshes, &World::new(&meshes), &NavParams::default());
        let differ = (0..g.navigable.len())
            .filter(|&k| g.navigable[k] != gm.navigable[k])
            .count();
        assert!(
            differ <= 2 * 40,
            "{differ} cells differ between box and mesh grids"
        );
    }
}
