//! Marching cubes on a [`BlockGrid`], with one shared vertex per crossed grid edge.
//!
//! The 256-case table is derived at first use from the cube's faces: on each face the crossed
//! edges are joined by segments that keep the inside corners on their left (seen from outside
//! the cube); on an ambiguous face (two diagonal inside corners) each inside corner is cut off
//! on its own. The rule depends only on the face's four corners, so the two cubes sharing a face
//! produce the same segments and the mesh is closed across cubes and blocks. Segments chain into
//! loops, each loop is fanned into triangles.
//! Cubes span voxel centres; a cube is meshed only if all 8 corner voxels exist and have
//! weight >= the minimum. Vertices are interpolated linearly between voxel centres.
//! Each block's cubes are extracted on their own ([`BlockMesh`]) and welded along the block faces,
//! which lets [`IncrementalMesher`] re-extract only the blocks a fusion step changed.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::hash::{Hash, Hasher};
use std::sync::OnceLock;

use rayon::prelude::*;

use crate::grid::{BLOCK_SIDE, BlockGrid, BlockKey, IntBuildHasher, local_index};
use crate::mesh::Mesh;

/// Which side of the iso-level is the inside (the side the normals point away from).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inside {
    /// Values above the iso-level are inside (occupancy: > 0.5 is occupied).
    Above,
    /// Values below the iso-level are inside (TSDF: negative is behind the surface).
    Below,
}

/// Iso-surface extraction settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct McParams {
    /// Iso-level.
    pub iso: f32,
    /// Voxels with a smaller weight are treated as unobserved (no cube touching them is meshed).
    pub min_weight: f32,
    /// Which side is inside.
    pub inside: Inside,
}

impl McParams {
    /// Occupancy fusion (released EVL): iso 0.5, weight >= 5, occupancy above 0.5 is inside.
    pub const OCCUPANCY: McParams = McParams {
        iso: 0.5,
        min_weight: 5.0,
        inside: Inside::Above,
    };
    /// TSDF fusion: iso 0, at least 2 observations, negative distance is inside.
    pub const TSDF: McParams = McParams {
        iso: 0.0,
        min_weight: 2.0,
        inside: Inside::Below,
    };
}

/// A voxel payload that marching cubes can read.
pub trait McVoxel: Copy {
    /// The scalar field value.
    fn value(&self) -> f32;
    /// The observation weight.
    fn weight(&self) -> f32;
}

impl McVoxel for f32 {
    fn value(&self) -> f32 {
        *self
    }
    fn weight(&self) -> f32 {
        f32::INFINITY
    }
}

/// Corner c of the unit cube sits at (c & 1, (c >> 1) & 1, (c >> 2) & 1).
fn corner_pos(c: usize) -> [usize; 3] {
    [c & 1, (c >> 1) & 1, (c >> 2) & 1]
}

/// The 12 cube edges as (lower corner, axis): axis-major, then the 4 positions of the lower corner.
fn edges() -> [(usize, usize); 12] {
    let mut out = [(0, 0); 12];
    let mut n = 0;
    for axis in 0..3 {
        for c in 0..8 {
            if c & (1 << axis) == 0 {
                out[n] = (c, axis);
                n += 1;
            }
        }
    }
    out
}

fn edge_id(c0: usize, c1: usize) -> usize {
    let (lo, hi) = (c0.min(c1), c0.max(c1));
    let axis = (hi ^ lo).trailing_zeros() as usize;
    edges()
        .iter()
        .position(|&(c, a)| c == lo && a == axis)
        .unwrap_or(usize::MAX)
}

fn edge_mid(e: usize) -> [f64; 3] {
    let (c, axis) = edges()[e];
    let p = corner_pos(c);
    let mut m = [p[0] as f64, p[1] as f64, p[2] as f64];
    m[axis] += 0.5;
    m
}

/// Triangles (as cube edge ids) for every corner case; bit c of the case is set when corner c is inside.
/// Also returns how many loops fell back to a plain fan (0 for this rule set).
fn build_table() -> (Vec<Vec<[u8; 3]>>, usize) {
    let mut table = Vec::with_capacity(256);
    let mut fallbacks = 0;
    for case in 0..256usize {
        let inside = |c: usize| case & (1 << c) != 0;
        // next[e] = the edge the loop goes to after crossing edge e.
        let mut next = [usize::MAX; 12];
        for axis in 0..3 {
            for side in 0..2 {
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let corner = |cu: usize, cv: usize| (side << axis) | (cu << u) | (cv << v);
                let ring = [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)];
                let normal = {
                    let mut n = [0.0; 3];
                    n[axis] = if side == 1 { 1.0 } else { -1.0 };
                    n
                };
                let ring_edge = |k: usize| edge_id(ring[k], ring[(k + 1) % 4]);
                let crossed: Vec<usize> = (0..4)
                    .filter(|&k| inside(ring[k]) != inside(ring[(k + 1) % 4]))
                    .collect();
                let mut segments: Vec<(usize, usize, usize)> = Vec::new();
                match crossed.len() {
                    2 => {
                        let inner = ring.iter().copied().find(|&c| inside(c)).unwrap_or(0);
                        segments.push((ring_edge(crossed[0]), ring_edge(crossed[1]), inner));
                    }
                    4 => {
                        for (k, &c) in ring.iter().enumerate() {
                            if inside(c) {
                                segments.push((ring_edge((k + 3) % 4), ring_edge(k), c));
                            }
                        }
                    }
                    _ => {}
                }
                for (a, b, inner) in segments {
                    let (ma, mb) = (edge_mid(a), edge_mid(b));
                    let p = corner_pos(inner).map(|x| x as f64);
                    let d = [mb[0] - ma[0], mb[1] - ma[1], mb[2] - ma[2]];
                    let q = [p[0] - ma[0], p[1] - ma[1], p[2] - ma[2]];
                    let c = [
                        d[1] * q[2] - d[2] * q[1],
                        d[2] * q[0] - d[0] * q[2],
                        d[0] * q[1] - d[1] * q[0],
                    ];
                    let s = c[0] * normal[0] + c[1] * normal[1] + c[2] * normal[2];
                    let (from, to) = if s > 0.0 { (a, b) } else { (b, a) };
                    next[from] = to;
                }
            }
        }
        let mut seen = [false; 12];
        let mut tris = Vec::new();
        for start in 0..12 {
            if next[start] == usize::MAX || seen[start] {
                continue;
            }
            let mut ring = Vec::new();
            let mut e = start;
            while !seen[e] && e != usize::MAX {
                seen[e] = true;
                ring.push(e);
                e = next[e];
            }
            // Inside-on-the-left loops run clockwise seen from outside the surface; triangles
            // are emitted reversed so that their normals point from inside to outside.
            let loop_tris = triangulate(&ring).unwrap_or_else(|| {
                fallbacks += 1;
                (1..ring.len().saturating_sub(1))
                    .map(|k| [ring[0], ring[k], ring[k + 1]])
                    .collect()
            });
            for [a, b, c] in loop_tris {
                tris.push([a as u8, c as u8, b as u8]);
            }
        }
        table.push(tris);
    }
    (table, fallbacks)
}

/// Whether two cube edges lie on a common cube face.
fn share_face(a: usize, b: usize) -> bool {
    let faces = |e: usize| {
        let (c, axis) = edges()[e];
        let p = corner_pos(c);
        (0..3).filter(move |&k| k != axis).map(move |k| (k, p[k]))
    };
    faces(a).any(|fa| faces(b).any(|fb| fa == fb))
}

/// Ear-clips a loop of crossed edges so that no inner diagonal lies in a cube face: such a
/// diagonal could also be chosen by the neighbouring cube, and the edge would then be used by
/// four triangles. Triangles keep the loop's winding. None if no such triangulation exists.
fn triangulate(ring: &[usize]) -> Option<Vec<[usize; 3]>> {
    let n = ring.len();
    if n < 3 {
        return Some(Vec::new());
    }
    if n == 3 {
        return Some(vec![[ring[0], ring[1], ring[2]]]);
    }
    for i in 0..n {
        let (prev, next) = (ring[(i + n - 1) % n], ring[(i + 1) % n]);
        if share_face(prev, next) {
            continue;
        }
        let rest: Vec<usize> = (0..n).filter(|&k| k != i).map(|k| ring[k]).collect();
        if let Some(mut tris) = triangulate(&rest) {
            tris.push([prev, ring[i], next]);
            return Some(tris);
        }
    }
    None
}

fn table() -> &'static [Vec<[u8; 3]>] {
    static TABLE: OnceLock<Vec<Vec<[u8; 3]>>> = OnceLock::new();
    TABLE.get_or_init(|| build_table().0)
}

/// A grid edge: the global voxel index of its lower end and its axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct EdgeKey([i32; 3], u8);

impl Hash for EdgeKey {
    fn hash<H: Hasher>(&self, state: &mut H) {
        let [x, y, z] = self.0;
        let packed = (x as u32 as u64)
            ^ ((y as u32 as u64) << 21)
            ^ ((z as u32 as u64) << 42)
            ^ (u64::from(self.1) << 62);
        state.write_u64(packed);
    }
}

const N9: usize = BLOCK_SIDE + 1;
/// Edge slots of one block's cubes: lower end (0..=8 per axis) times three axes.
const EDGE_SLOTS: usize = 3 * N9 * N9 * N9;

/// The surface inside one block: the triangles of the cubes whose lower corner voxel lies in the
/// block, with vertices of their own. It depends on the block's voxels and those of its +x, +y,
/// +z neighbours (one layer), so it changes only when one of those eight blocks changes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BlockMesh {
    /// Vertex positions (world, m).
    pub vertices: Vec<[f32; 3]>,
    /// Vertex indices of each triangle, into `vertices`.
    pub triangles: Vec<[u32; 3]>,
    /// The grid edge each vertex lies on, for welding blocks into one mesh.
    edges: Vec<EdgeKey>,
}

impl BlockMesh {
    /// Whether the block holds no surface.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// Heap bytes held.
    pub fn memory_bytes(&self) -> usize {
        self.vertices.capacity() * 12 + self.triangles.capacity() * 12 + self.edges.capacity() * 16
    }

    /// The block's surface with fewer triangles for display (vertices and triangles): half-edge
    /// collapses whose quadric error stays under `max_error_m` (see `simplify`). The vertices on
    /// the faces of block `key` (shared with the neighbouring blocks) and on open borders stay,
    /// so simplified blocks meet without cracks. `max_error_m` <= 0 returns the surface as is.
    pub fn simplified(&self, key: BlockKey, max_error_m: f64) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        if max_error_m <= 0.0 || self.triangles.is_empty() {
            return (self.vertices.clone(), self.triangles.clone());
        }
        let mut locked: Vec<bool> = self.edges.iter().map(|e| on_block_face(key, e)).collect();
        // Open borders (an edge of one triangle only, where the neighbouring cube is unusable).
        let mut uses: HashMap<(u32, u32), u32, IntBuildHasher> = HashMap::default();
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *uses.entry((a.min(b), a.max(b))).or_default() += 1;
            }
        }
        for ((a, b), n) in uses {
            if n != 2 {
                locked[a as usize] = true;
                locked[b as usize] = true;
            }
        }
        crate::simplify::simplify(&self.vertices, &self.triangles, &locked, max_error_m)
    }
}

/// Reusable buffers of one block extraction.
struct Scratch {
    /// Values of the block plus one layer from its +x/+y/+z neighbours; NaN where unusable.
    vals: Vec<f32>,
    /// Local vertex of each edge slot of the block, or `u32::MAX`.
    slot: Vec<u32>,
}

impl Scratch {
    fn new() -> Self {
        Self {
            vals: vec![f32::NAN; N9 * N9 * N9],
            slot: vec![u32::MAX; EDGE_SLOTS],
        }
    }
}

/// Extracts the surface of the cubes owned by block `key` into `out` (cleared first).
fn extract_block<V: McVoxel>(
    grid: &BlockGrid<V>,
    key: BlockKey,
    params: &McParams,
    scratch: &mut Scratch,
    out: &mut BlockMesh,
) {
    out.vertices.clear();
    out.triangles.clear();
    out.edges.clear();
    let sign = match params.inside {
        Inside::Above => 1.0f32,
        Inside::Below => -1.0f32,
    };
    let mut nb: [Option<&crate::grid::Block<V>>; 8] = [None; 8];
    for (c, slot) in nb.iter_mut().enumerate() {
        let [dx, dy, dz] = corner_pos(c);
        *slot = grid.block(&key.offset(dx as i32, dy as i32, dz as i32));
    }
    if nb[0].is_none() {
        return;
    }
    let vals = &mut scratch.vals;
    let mut any = false;
    for lz in 0..N9 {
        for ly in 0..N9 {
            for lx in 0..N9 {
                let which = usize::from(lx == BLOCK_SIDE)
                    | usize::from(ly == BLOCK_SIDE) << 1
                    | usize::from(lz == BLOCK_SIDE) << 2;
                let v = nb[which].map_or(f32::NAN, |b| {
                    let vox = b[local_index(lx % BLOCK_SIDE, ly % BLOCK_SIDE, lz % BLOCK_SIDE)];
                    // Written so that a NaN weight or value is unusable too.
                    if vox.weight() >= params.min_weight && vox.value().is_finite() {
                        // Flip so that "inside" is always "above" below.
                        sign * (vox.value() - params.iso)
                    } else {
                        f32::NAN
                    }
                });
                any |= !v.is_nan();
                vals[lx + N9 * (ly + N9 * lz)] = v;
            }
        }
    }
    if !any {
        return;
    }
    let table = table();
    let edge_list = edges();
    let (h, origin) = (grid.voxel_m(), grid.origin());
    let base = key.first_voxel();
    let slots = &mut scratch.slot;
    slots.fill(u32::MAX);
    let at = |x: usize, y: usize, z: usize| vals[x + N9 * (y + N9 * z)];
    for lz in 0..BLOCK_SIDE {
        for ly in 0..BLOCK_SIDE {
            for lx in 0..BLOCK_SIDE {
                let mut case = 0usize;
                let mut usable = true;
                let mut corner = [0.0f32; 8];
                for (c, value) in corner.iter_mut().enumerate() {
                    let [dx, dy, dz] = corner_pos(c);
                    let v = at(lx + dx, ly + dy, lz + dz);
                    if v.is_nan() {
                        usable = false;
                        break;
                    }
                    *value = v;
                    if v > 0.0 {
                        case |= 1 << c;
                    }
                }
                if !usable || case == 0 || case == 255 {
                    continue;
                }
                for tri in &table[case] {
                    let mut idx = [0u32; 3];
                    for (slot, &e) in idx.iter_mut().zip(tri) {
                        let (c0, axis) = edge_list[e as usize];
                        let p0 = corner_pos(c0);
                        let l = [lx + p0[0], ly + p0[1], lz + p0[2]];
                        let s = axis * N9 * N9 * N9 + l[0] + N9 * (l[1] + N9 * l[2]);
                        if slots[s] == u32::MAX {
                            let g = [
                                base[0] + l[0] as i32,
                                base[1] + l[1] as i32,
                                base[2] + l[2] as i32,
                            ];
                            // Always interpolated from the lower end, so every cube (and every
                            // block) sharing the edge computes the same bits.
                            let (v0, v1) = (corner[c0], corner[c0 | (1 << axis)]);
                            let t = f64::from(v0) / (f64::from(v0) - f64::from(v1));
                            let mut p = [
                                f64::from(g[0]) + 0.5,
                                f64::from(g[1]) + 0.5,
                                f64::from(g[2]) + 0.5,
                            ];
                            p[axis] += t;
                            slots[s] = out.vertices.len() as u32;
                            out.vertices.push([
                                (origin.x + p[0] * h) as f32,
                                (origin.y + p[1] * h) as f32,
                                (origin.z + p[2] * h) as f32,
                            ]);
                            out.edges.push(EdgeKey(g, axis as u8));
                        }
                        *slot = slots[s];
                    }
                    out.triangles.push(idx);
                }
            }
        }
    }
}

/// Whether a vertex on `edge` can be shared with another block's cubes: the edge lies on a face
/// of the block (the four cubes around it are not all in `key`).
fn on_block_face(key: BlockKey, edge: &EdgeKey) -> bool {
    let base = key.first_voxel();
    let axis = usize::from(edge.1);
    (0..3).any(|k| {
        let l = edge.0[k] - base[k];
        if k == axis {
            l >= BLOCK_SIDE as i32
        } else {
            l == 0 || l >= BLOCK_SIDE as i32
        }
    })
}

/// Joins block meshes (in the order given) into one mesh, one vertex per crossed grid edge.
struct Welder {
    mesh: Mesh,
    shared: HashMap<EdgeKey, u32, IntBuildHasher>,
    local: Vec<u32>,
}

impl Welder {
    fn new() -> Self {
        Self {
            mesh: Mesh::default(),
            shared: HashMap::default(),
            local: Vec::new(),
        }
    }

    fn add(&mut self, key: BlockKey, block: &BlockMesh) {
        self.local.clear();
        for (v, e) in block.vertices.iter().zip(&block.edges) {
            let next = self.mesh.vertices.len() as u32;
            let index = if on_block_face(key, e) {
                *self.shared.entry(*e).or_insert(next)
            } else {
                next
            };
            if index == next {
                self.mesh.vertices.push(*v);
            }
            self.local.push(index);
        }
        let local = &self.local;
        self.mesh
            .triangles
            .extend(block.triangles.iter().map(|t| t.map(|i| local[i as usize])));
    }
}

/// Extracts the iso-surface of a block grid. Output order is deterministic (sorted blocks).
pub fn marching_cubes<V: McVoxel>(grid: &BlockGrid<V>, params: &McParams) -> Mesh {
    let mut scratch = Scratch::new();
    let mut block = BlockMesh::default();
    let mut welder = Welder::new();
    for key in grid.sorted_keys() {
        extract_block(grid, key, params, &mut scratch, &mut block);
        welder.add(key, &block);
    }
    welder.mesh
}

/// The surface of a growing grid kept per block, so that an update re-extracts only the blocks
/// whose voxels changed (and the -x/-y/-z neighbours whose cubes read them).
///
/// Tell it which blocks changed with [`IncrementalMesher::mark_changed`], then call
/// [`IncrementalMesher::update`]: it returns the blocks whose surface differs from before.
/// [`IncrementalMesher::mesh`] joins the blocks into the same mesh as [`marching_cubes`] on the
/// grid, vertex for vertex.
#[derive(Debug, Clone)]
pub struct IncrementalMesher {
    params: McParams,
    blocks: BTreeMap<BlockKey, BlockMesh>,
    pending: HashSet<BlockKey, IntBuildHasher>,
}

impl IncrementalMesher {
    /// An empty surface extracted with `params`.
    pub fn new(params: McParams) -> Self {
        Self {
            params,
            blocks: BTreeMap::new(),
            pending: HashSet::default(),
        }
    }

    /// The extraction settings.
    pub fn params(&self) -> &McParams {
        &self.params
    }

    /// Records that voxels of these blocks changed (or that the blocks were created).
    pub fn mark_changed(&mut self, keys: impl IntoIterator<Item = BlockKey>) {
        for key in keys {
            // The cubes reading a voxel of `key` belong to `key` and its -x/-y/-z neighbours.
            for c in 0..8 {
                let [dx, dy, dz] = corner_pos(c);
                self.pending
                    .insert(key.offset(-(dx as i32), -(dy as i32), -(dz as i32)));
            }
        }
    }

    /// Blocks waiting to be re-extracted.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Re-extracts the pending blocks from `grid` (in parallel) and returns, sorted, the keys
    /// whose surface changed; a block whose surface is now empty is dropped (its key is returned,
    /// [`IncrementalMesher::block`] gives None).
    pub fn update<V: McVoxel + Sync>(&mut self, grid: &BlockGrid<V>) -> Vec<BlockKey> {
        let mut keys: Vec<BlockKey> = self.pending.drain().collect();
        keys.sort_unstable();
        let params = self.params;
        let fresh: Vec<(BlockKey, BlockMesh)> = keys
            .par_chunks(16)
            .flat_map_iter(|chunk| {
                let mut scratch = Scratch::new();
                chunk
                    .iter()
                    .map(|&key| {
                        let mut m = BlockMesh::default();
                        extract_block(grid, key, &params, &mut scratch, &mut m);
                        (key, m)
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        let mut changed = Vec::new();
        for (key, m) in fresh {
            let old = self.blocks.get(&key);
            if m.is_empty() {
                if self.blocks.remove(&key).is_some() {
                    changed.push(key);
                }
            } else if old != Some(&m) {
                self.blocks.insert(key, m);
                changed.push(key);
            }
        }
        changed
    }

    /// The surface of one block, None when it holds none.
    pub fn block(&self, key: &BlockKey) -> Option<&BlockMesh> {
        self.blocks.get(key)
    }

    /// Every block holding surface, in key order.
    pub fn blocks(&self) -> impl Iterator<Item = (&BlockKey, &BlockMesh)> {
        self.blocks.iter()
    }

    /// Triangles over all blocks.
    pub fn num_triangles(&self) -> usize {
        self.blocks.values().map(|b| b.triangles.len()).sum()
    }

    /// Heap bytes held by the block surfaces.
    pub fn memory_bytes(&self) -> usize {
        self.blocks.values().map(BlockMesh::memory_bytes).sum()
    }

    /// The blocks joined into one mesh (equal to [`marching_cubes`] of the grid last updated
    /// from, once nothing is pending).
    pub fn mesh(&self) -> Mesh {
        let mut welder = Welder::new();
        for (key, block) in &self.blocks {
            welder.add(*key, block);
        }
        welder.mesh
    }
}

/// Number of triangles the table gives each case (for inspection and tests).
pub fn case_triangle_counts() -> [usize; 256] {
    let t = table();
    std::array::from_fn(|c| t[c].len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn table_is_complementary_and_small() {
        let counts = case_triangle_counts();
        assert_eq!(counts[0], 0);
        assert_eq!(counts[255], 0);
        assert_eq!(counts[1], 1);
        assert_eq!(counts[0b0000_0011], 2, "two corners on an edge: a quad");
        assert_eq!(
            counts[0b1000_0001], 2,
            "opposite corners: two separate triangles"
        );
        assert!(counts.iter().all(|&n| n <= 12));
        assert_eq!(build_table().1, 0, "every loop avoids in-face diagonals");
        // Every case other than 0 and 255 crosses some edge.
        assert!((1..255).all(|c| counts[c] > 0));
    }

    #[test]
    fn single_corner_normal_points_out() {
        // Corner 0 inside (value 1), the rest outside (0): the normal must point away from it.
        let mut g = BlockGrid::new(1.0, Vector3::zeros(), f32::NAN).unwrap();
        for z in 0..2 {
            for y in 0..2 {
                for x in 0..2 {
                    *g.voxel_or_insert([x, y, z]) = if x + y + z == 0 { 1.0 } else { 0.0 };
                }
            }
        }
        let p = McParams {
            iso: 0.5,
            min_weight: 0.0,
            inside: Inside::Above,
        };
        let m = marching_cubes(&g, &p);
        assert_eq!(m.triangles.len(), 1);
        let [a, b, c] = m.triangles[0].map(|i| Vector3::from(m.vertices[i as usize]));
        let n = (b - a).cross(&(c - a));
        assert!(n.x > 0.0 && n.y > 0.0 && n.z > 0.0, "{n:?}");
        // Vertices at the midpoints of the three edges from voxel centre (0.5, 0.5, 0.5).
        for v in [a, b, c] {
            assert!(((v - Vector3::repeat(0.5)).norm() - 0.5).abs() < 1e-6);
        }
    }

    /// A sphere SDF (negative inside) on a dense grid spanning several blocks.
    fn sphere_grid(n: usize, h: f64, r: f64, c: f64) -> BlockGrid<f32> {
        let vals: Vec<f32> = (0..n * n * n)
            .map(|i| {
                let (x, y, z) = (i % n, (i / n) % n, i / (n * n));
                let p = Vector3::new(x as f64 + 0.5, y as f64 + 0.5, z as f64 + 0.5) * h;
                ((p - Vector3::repeat(c)).norm() - r) as f32
            })
            .collect();
        BlockGrid::from_dense(h, Vector3::zeros(), f32::NAN, [n; 3], [0; 3], &vals).unwrap()
    }

    #[test]
    fn sphere_area_volume_and_watertight_across_blocks() {
        let (n, h) = (64, 0.02);
        let (r, c) = (0.5, 0.6371);
        let g = sphere_grid(n, h, r, c);
        assert!(g.num_blocks() == 512);
        let p = McParams {
            iso: 0.0,
            min_weight: 0.0,
            inside: Inside::Below,
        };
        let m = marching_cubes(&g, &p);
        let pi = std::f64::consts::PI;
        let (area, vol) = (4.0 * pi * r * r, 4.0 / 3.0 * pi * r * r * r);
        assert!((m.area() / area - 1.0).abs() < 0.01, "area {}", m.area());
        assert!(
            (m.volume() / vol - 1.0).abs() < 0.01,
            "volume {}",
            m.volume()
        );
        assert!(m.is_watertight());
        assert!(m.edge_use_counts().iter().all(|(_, k)| *k == 2));
        // Every vertex lies on the sphere to within interpolation error.
        let worst = m
            .vertices
            .iter()
            .map(|v| ((Vector3::from(*v).cast::<f64>() - Vector3::repeat(c)).norm() - r).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.1 * h, "worst vertex error {worst}");
        // The same field read as "inside above" with negated values gives the same surface.
        let mut neg = g.clone();
        for (_, b) in neg.blocks_mut() {
            for v in b.iter_mut() {
                *v = -*v;
            }
        }
        let m2 = marching_cubes(
            &neg,
            &McParams {
                inside: Inside::Above,
                ..p
            },
        );
        assert_eq!(m2.triangles.len(), m.triangles.len());
        assert!((m2.volume() - m.volume()).abs() < 1e-9);
    }

    #[test]
    fn random_fields_are_closed() {
        // Noisy fields hit every ambiguous configuration; a surface that does not reach the grid
        // boundary must still be closed and consistently oriented.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let n = 20;
        let vals: Vec<f32> = (0..n * n * n)
            .map(|i| {
                let (x, y, z) = (i % n, (i / n) % n, i / (n * n));
                let border = [x, y, z].iter().any(|&a| a == 0 || a == n - 1);
                if border {
                    -1.0
                } else {
                    rng.random_range(-1.0..1.0)
                }
            })
            .collect();
        let g = BlockGrid::from_dense(0.1, Vector3::zeros(), f32::NAN, [n; 3], [-5, 3, -12], &vals)
            .unwrap();
        let m = marching_cubes(
            &g,
            &McParams {
                iso: 0.0,
                min_weight: 0.0,
                inside: Inside::Above,
            },
        );
        assert!(m.triangles.len() > 1000);
        let bad = m.edge_use_counts().iter().filter(|(_, k)| *k != 2).count();
        assert_eq!(bad, 0, "edges not shared by exactly two triangles");
        assert!(m.is_watertight());
        assert!(m.volume() > 0.0);
    }

    #[test]
    fn unobserved_voxels_are_not_meshed() {
        let (n, h) = (24, 0.05);
        let g = sphere_grid(n, h, 0.3, 0.6);
        let p = McParams {
            iso: 0.0,
            min_weight: 0.0,
            inside: Inside::Below,
        };
        let full = marching_cubes(&g, &p);
        // f32's weight is infinite, so no minimum can exclude it.
        let none = marching_cubes(
            &g,
            &McParams {
                min_weight: f32::INFINITY,
                ..p
            },
        );
        assert_eq!(none.triangles.len(), full.triangles.len());
        let mut cut = g.clone();
        for (k, b) in cut.blocks_mut() {
            if k.x == 0 {
                for v in b.iter_mut() {
                    *v = f32::NAN;
                }
            }
        }
        let part = marching_cubes(&cut, &p);
        assert!(part.triangles.len() < full.triangles.len());
        assert!(!part.is_watertight());
    }

    #[test]
    fn incremental_surface_equals_the_full_extraction() {
        use rand::{Rng, SeedableRng};
        let (n, h) = (40, 0.05);
        let mut g = sphere_grid(n, h, 0.7, 1.0);
        let p = McParams {
            iso: 0.0,
            min_weight: 0.0,
            inside: Inside::Below,
        };
        let mut mesher = IncrementalMesher::new(p);
        mesher.mark_changed(g.sorted_keys());
        let first = mesher.update(&g);
        assert_eq!(mesher.mesh(), marching_cubes(&g, &p));
        assert_eq!(first.len(), mesher.blocks().count());
        assert!(mesher.mesh().is_watertight());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let keys = g.sorted_keys();
        for step in 0..6 {
            // Change a few blocks (values, a hole of unusable voxels, a new block).
            let mut touched = Vec::new();
            for _ in 0..4 {
                let key = keys[rng.random_range(0..keys.len())];
                let b = g.block_mut(&key).unwrap();
                let bump: f32 = rng.random_range(-0.08..0.08);
                for (i, v) in b.iter_mut().enumerate() {
                    *v = if step == 3 && i % 7 == 0 {
                        f32::NAN
                    } else {
                        *v + bump
                    };
                }
                touched.push(key);
            }
            let before: BTreeMap<BlockKey, BlockMesh> =
                mesher.blocks().map(|(k, b)| (*k, b.clone())).collect();
            mesher.mark_changed(touched.iter().copied());
            assert!(mesher.pending() >= touched.len());
            let changed = mesher.update(&g);
            assert_eq!(mesher.mesh(), marching_cubes(&g, &p), "step {step}");
            // Exactly the blocks whose surface differs are reported.
            let mut expect: Vec<BlockKey> = before
                .keys()
                .chain(mesher.blocks().map(|(k, _)| k))
                .filter(|k| before.get(k) != mesher.block(k))
                .copied()
                .collect();
            expect.sort_unstable();
            expect.dedup();
            assert_eq!(changed, expect, "step {step}");
            assert!(!changed.is_empty());
        }
        // Blocks cleared to unusable voxels leave the surface.
        for (_, b) in g.blocks_mut() {
            b.fill(f32::NAN);
        }
        mesher.mark_changed(keys.iter().copied());
        let gone = mesher.update(&g);
        assert!(!gone.is_empty());
        assert_eq!(mesher.blocks().count(), 0);
        assert_eq!(mesher.num_triangles(), 0);
    }

    #[test]
    fn simplified_blocks_stay_closed_and_on_the_surface() {
        // A large sphere: nearly flat inside each block.
        let (n, h) = (48, 0.04);
        let (r, c) = (0.8, 0.96);
        let g = sphere_grid(n, h, r, c);
        let p = McParams {
            iso: 0.0,
            min_weight: 0.0,
            inside: Inside::Below,
        };
        let mut mesher = IncrementalMesher::new(p);
        mesher.mark_changed(g.sorted_keys());
        mesher.update(&g);
        let full = mesher.mesh();
        let mut joined = Mesh::default();
        let mut welder_map: HashMap<[u32; 3], u32> = HashMap::new();
        for (key, b) in mesher.blocks() {
            let (v, t) = b.simplified(*key, 0.004);
            assert!(t.len() <= b.triangles.len());
            // Weld by position: the face vertices of neighbouring blocks are the same bits.
            let idx: Vec<u32> = v
                .iter()
                .map(|x| {
                    let bits = x.map(f32::to_bits);
                    *welder_map.entry(bits).or_insert_with(|| {
                        joined.vertices.push(*x);
                        joined.vertices.len() as u32 - 1
                    })
                })
                .collect();
            joined
                .triangles
                .extend(t.iter().map(|t| t.map(|i| idx[i as usize])));
        }
        assert!(
            joined.triangles.len() * 2 < full.triangles.len(),
            "{} of {} triangles",
            joined.triangles.len(),
            full.triangles.len()
        );
        assert!(
            joined.is_watertight(),
            "no cracks between simplified blocks"
        );
        assert!((joined.volume() / full.volume() - 1.0).abs() < 0.01);
        let worst = joined
            .vertices
            .iter()
            .map(|v| ((Vector3::from(*v).cast::<f64>() - Vector3::repeat(c)).norm() - r).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.1 * h, "vertices stay on the surface: {worst}");
    }
}
