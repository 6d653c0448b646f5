//! The walkable free-space grid: room interiors and door passages minus furniture, all shrunk by
//! the walker's body radius; A* paths and line-of-sight checks on it.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use egovox_geom::Obb;

/// An axis-aligned passage (door opening) that connects two room interiors.
#[derive(Debug, Clone, Copy)]
pub struct Passage {
    /// Rectangle min corner (x, y).
    pub lo: [f64; 2],
    /// Rectangle max corner (x, y).
    pub hi: [f64; 2],
}

/// A 2D occupancy grid of the floor; `free` cells are where the walker's centre may be.
#[derive(Debug, Clone)]
pub struct FreeGrid {
    /// World x of the min corner of cell (0, 0).
    pub x0: f64,
    /// World y of the min corner of cell (0, 0).
    pub y0: f64,
    /// Cell side (m).
    pub res: f64,
    /// Cells along x.
    pub nx: usize,
    /// Cells along y.
    pub ny: usize,
    /// Free flags, row-major (index = j * nx + i).
    pub free: Vec<bool>,
    /// Room index of each cell (-1 = none, e.g. in a door passage).
    pub room: Vec<i16>,
}

impl FreeGrid {
    /// Grid over `interiors` (per room: min/max of the walkable rectangle, already shrunk) and passages.
    pub fn new(interiors: &[([f64; 2], [f64; 2])], passages: &[Passage], res: f64) -> Self {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for (a, b) in interiors
            .iter()
            .copied()
            .chain(passages.iter().map(|p| (p.lo, p.hi)))
        {
            for k in 0..2 {
                lo[k] = lo[k].min(a[k]);
                hi[k] = hi[k].max(b[k]);
            }
        }
        if !lo[0].is_finite() {
            lo = [0.0; 2];
            hi = [0.0; 2];
        }
        let x0 = lo[0] - res;
        let y0 = lo[1] - res;
        let nx = ((hi[0] - x0) / res).ceil() as usize + 2;
        let ny = ((hi[1] - y0) / res).ceil() as usize + 2;
        let mut free = vec![false; nx * ny];
        let mut room = vec![-1i16; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (x0 + (i as f64 + 0.5) * res, y0 + (j as f64 + 0.5) * res);
                let inside =
                    |a: [f64; 2], b: [f64; 2]| x >= a[0] && x <= b[0] && y >= a[1] && y <= b[1];
                if let Some(r) = interiors.iter().position(|&(a, b)| inside(a, b)) {
                    free[j * nx + i] = true;
                    room[j * nx + i] = r as i16;
                } else if passages.iter().any(|p| inside(p.lo, p.hi)) {
                    free[j * nx + i] = true;
                }
            }
        }
        Self {
            x0,
            y0,
            res,
            nx,
            ny,
            free,
            room,
        }
    }

    /// Centre of cell (i, j).
    pub fn center(&self, i: usize, j: usize) -> [f64; 2] {
        [
            self.x0 + (i as f64 + 0.5) * self.res,
            self.y0 + (j as f64 + 0.5) * self.res,
        ]
    }

    /// Cell containing a point, if inside the grid.
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let i = ((x - self.x0) / self.res).floor();
        let j = ((y - self.y0) / self.res).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny)
            .then_some((i as usize, j as usize))
    }

    /// Whether the point lies in a free cell.
    pub fn is_free_at(&self, x: f64, y: f64) -> bool {
        self.cell_of(x, y)
            .is_some_and(|(i, j)| self.free[j * self.nx + i])
    }

    /// Marks as blocked every cell whose centre is within `radius` of the box's floor footprint.
    pub fn block_footprint(&mut self, obb: &Obb, radius: f64) {
        let c = obb.t_world_object.translation.vector;
        let r = obb.t_world_object.rotation.to_rotation_matrix();
        let (ax, ay) = (r[(0, 0)], r[(1, 0)]);
        let (bx, by) = (r[(0, 1)], r[(1, 1)]);
        let hx = obb.size.x / 2.0;
        let hy = obb.size.y / 2.0;
        let ext = hx.hypot(hy) + radius;
        let (Some((i0, j0)), Some((i1, j1))) = (
            self.cell_of((c.x - ext).max(self.x0), (c.y - ext).max(self.y0)),
            self.cell_of(
                (c.x + ext).min(self.x0 + self.res * (self.nx as f64 - 0.5)),
                (c.y + ext).min(self.y0 + self.res * (self.ny as f64 - 0.5)),
            ),
        ) else {
            return;
        };
        for j in j0..=j1 {
            for i in i0..=i1 {
                let p = self.center(i, j);
                let (dx, dy) = (p[0] - c.x, p[1] - c.y);
                let u = (dx * ax + dy * ay).abs() - hx;
                let v = (dx * bx + dy * by).abs() - hy;
                let d = u.max(0.0).hypot(v.max(0.0));
                if d <= radius {
                    self.free[j * self.nx + i] = false;
                }
            }
        }
    }

    /// Connected components of free cells (8-neighbourhood): label per cell (-1 = blocked) and sizes.
    pub fn components(&self) -> (Vec<i32>, Vec<usize>) {
        let mut label = vec![-1i32; self.free.len()];
        let mut sizes = Vec::new();
        let mut queue = Vec::new();
        for start in 0..self.free.len() {
            if !self.free[start] || label[start] >= 0 {
                continue;
            }
            let id = sizes.len() as i32;
            label[start] = id;
            queue.clear();
            queue.push(start);
            let mut n = 0;
            while let Some(k) = queue.pop() {
                n += 1;
                for nb in self.neighbours(k) {
                    if self.free[nb.0] && label[nb.0] < 0 {
                        label[nb.0] = id;
                        queue.push(nb.0);
                    }
                }
            }
            sizes.push(n);
        }
        (label, sizes)
    }

    /// 8-neighbours of cell index `k` with step costs (diagonals only when both sides are free).
    fn neighbours(&self, k: usize) -> impl Iterator<Item = (usize, u32)> + '_ {
        let (i, j) = ((k % self.nx) as i64, (k / self.nx) as i64);
        const STEPS: [(i64, i64, u32); 8] = [
            (1, 0, 10),
            (-1, 0, 10),
            (0, 1, 10),
            (0, -1, 10),
            (1, 1, 14),
            (1, -1, 14),
            (-1, 1, 14),
            (-1, -1, 14),
        ];
        STEPS.iter().filter_map(move |&(di, dj, cost)| {
            let (a, b) = (i + di, j + dj);
            if a < 0 || b < 0 || a >= self.nx as i64 || b >= self.ny as i64 {
                return None;
            }
            if di != 0 && dj != 0 {
                let side1 = (j * self.nx as i64 + a) as usize;
                let side2 = (b * self.nx as i64 + i) as usize;
                if !self.free[side1] || !self.free[side2] {
                    return None;
                }
            }
            Some(((b * self.nx as i64 + a) as usize, cost))
        })
    }

    /// A* shortest path between two free cells (indices), inclusive; None if unreachable.
    pub fn astar(&self, from: usize, to: usize) -> Option<Vec<usize>> {
        if !self.free[from] || !self.free[to] {
            return None;
        }
        let h = |k: usize| -> u32 {
            let (i, j) = ((k % self.nx) as i64, (k / self.nx) as i64);
            let (ti, tj) = ((to % self.nx) as i64, (to / self.nx) as i64);
            let (dx, dy) = ((i - ti).unsigned_abs(), (j - tj).unsigned_abs());
            let (lo, hi) = (dx.min(dy), dx.max(dy));
            (14 * lo + 10 * (hi - lo)) as u32
        };
        let mut g = vec![u32::MAX; self.free.len()];
        let mut parent = vec![usize::MAX; self.free.len()];
        let mut heap = BinaryHeap::new();
        g[from] = 0;
        // Ties broken by cell index: deterministic.
        heap.push(Reverse((h(from), from)));
        while let Some(Reverse((_, k))) = heap.pop() {
            if k == to {
                let mut path = vec![to];
                let mut c = to;
                while c != from {
                    c = parent[c];
                    path.push(c);
                }
                path.reverse();
                return Some(path);
            }
            let gk = g[k];
            for (nb, cost) in self.neighbours(k) {
                if !self.free[nb] {
                    continue;
                }
                let ng = gk + cost;
                if ng < g[nb] {
                    g[nb] = ng;
                    parent[nb] = k;
                    heap.push(Reverse((ng + h(nb), nb)));
                }
            }
        }
        None
    }

    /// Whether the straight segment between two points stays in free cells (sampled every res/4).
    pub fn line_free(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let n = (len / (self.res * 0.25)).ceil().max(1.0) as usize;
        (0..=n).all(|s| {
            let t = s as f64 / n as f64;
            self.is_free_at(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn astar_goes_around_a_block() {
        let mut g = FreeGrid::new(&[([0.0, 0.0], [4.0, 4.0])], &[], 0.1);
        let block = Obb::from_center_size_yaw(
            nalgebra::Vector3::new(2.0, 2.0, 0.5),
            nalgebra::Vector3::new(0.4, 3.0, 1.0),
            0.0,
        );
        g.block_footprint(&block, 0.2);
        assert!(!g.is_free_at(2.0, 2.0));
        assert!(!g.is_free_at(2.35, 2.0));
        assert!(g.is_free_at(2.5, 2.0));
        let (a, b) = (g.cell_of(1.0, 2.0).unwrap(), g.cell_of(3.0, 2.0).unwrap());
        let path = g.astar(a.1 * g.nx + a.0, b.1 * g.nx + b.0).unwrap();
        assert!(path.iter().all(|&k| g.free[k]));
        assert!(path.len() > 20);
        assert!(!g.line_free([1.0, 2.0], [3.0, 2.0]));
        assert!(g.line_free([1.0, 0.1], [3.0, 0.1]));
    }
}
