//! A world-aligned voxel grid stored as 8^3 blocks allocated on demand.
//!
//! Voxel (i, j, k) covers `origin + [i, i+1) * voxel_m` (same for j, k) in the world frame;
//! its centre is `origin + (i + 0.5) * voxel_m`. Blocks are keyed by `floor(i / 8)` per axis and
//! store their voxels x fastest: `lx + 8 * (ly + 8 * lz)`. Lookups go through a hash map;
//! anything returned to callers is in sorted block order so outputs are deterministic.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hash, Hasher};

use nalgebra::{Point3, Vector3};

use crate::error::SceneError;

/// Voxels along each side of a block.
pub const BLOCK_SIDE: usize = 8;
/// Voxels in one block.
pub const BLOCK_VOXELS: usize = BLOCK_SIDE * BLOCK_SIDE * BLOCK_SIDE;
const BLOCK_SIDE_I: i32 = BLOCK_SIDE as i32;
/// Largest block index (either sign) whose voxels and neighbours have i32 indices.
pub const MAX_BLOCK_INDEX: i32 = i32::MAX / BLOCK_SIDE_I - 1;

/// Integer coordinates of a block: voxel index divided by [`BLOCK_SIDE`], rounded down.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct BlockKey {
    /// Block index along z (first so that sorting runs z slowest, like the voxel order).
    pub z: i32,
    /// Block index along y.
    pub y: i32,
    /// Block index along x.
    pub x: i32,
}

impl BlockKey {
    /// Key from x, y, z block indices.
    pub const fn new(x: i32, y: i32, z: i32) -> Self {
        Self { z, y, x }
    }

    /// Global index of this block's first voxel.
    pub fn first_voxel(&self) -> [i32; 3] {
        [
            self.x * BLOCK_SIDE_I,
            self.y * BLOCK_SIDE_I,
            self.z * BLOCK_SIDE_I,
        ]
    }

    /// The key offset by (dx, dy, dz) blocks.
    pub fn offset(&self, dx: i32, dy: i32, dz: i32) -> Self {
        Self::new(self.x + dx, self.y + dy, self.z + dz)
    }
}

impl Hash for BlockKey {
    fn hash<H: Hasher>(&self, state: &mut H) {
        // One word per key: the hasher below mixes it; Eq still compares all three fields.
        let packed = (self.x as u32 as u64)
            ^ ((self.y as u32 as u64) << 21)
            ^ ((self.z as u32 as u64) << 42);
        state.write_u64(packed);
    }
}

/// A small multiplicative hasher for integer keys (the std SipHash costs more than the lookups).
#[derive(Default, Clone, Copy)]
pub struct IntHasher(u64);

impl Hasher for IntHasher {
    fn finish(&self) -> u64 {
        // splitmix64 finaliser: spreads the packed bits over the whole word.
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }

    fn write_u64(&mut self, v: u64) {
        self.0 = self.0.rotate_left(5) ^ v;
    }
}

/// Hash-map builder with [`IntHasher`].
pub type IntBuildHasher = BuildHasherDefault<IntHasher>;

/// The voxels of one block, x fastest: `lx + 8 * (ly + 8 * lz)`.
pub type Block<V> = [V; BLOCK_VOXELS];

/// Index of local voxel (lx, ly, lz) inside a block.
#[inline]
pub fn local_index(lx: usize, ly: usize, lz: usize) -> usize {
    lx + BLOCK_SIDE * (ly + BLOCK_SIDE * lz)
}

/// Splits a global voxel index into its block key and the index inside the block.
#[inline]
pub fn split_voxel(v: [i32; 3]) -> (BlockKey, usize) {
    let key = BlockKey::new(
        v[0].div_euclid(BLOCK_SIDE_I),
        v[1].div_euclid(BLOCK_SIDE_I),
        v[2].div_euclid(BLOCK_SIDE_I),
    );
    let l = |a: i32| a.rem_euclid(BLOCK_SIDE_I) as usize;
    (key, local_index(l(v[0]), l(v[1]), l(v[2])))
}

/// Block-sparse voxel grid, generic over the voxel payload `V`.
#[derive(Clone)]
pub struct BlockGrid<V> {
    voxel_m: f64,
    origin: Vector3<f64>,
    empty: V,
    blocks: HashMap<BlockKey, Box<Block<V>>, IntBuildHasher>,
}

impl<V: Copy> BlockGrid<V> {
    /// An empty grid; new blocks are filled with `empty`. `origin` is the world position of the
    /// lower corner of voxel (0, 0, 0).
    pub fn new(voxel_m: f64, origin: Vector3<f64>, empty: V) -> Result<Self, SceneError> {
        if !(voxel_m.is_finite() && voxel_m > 0.0) {
            return Err(SceneError::BadVoxelSize(voxel_m));
        }
        if origin.iter().any(|v| !v.is_finite()) {
            return Err(SceneError::Config {
                what: "grid origin",
                reason: format!("must be finite, got {:?}", [origin.x, origin.y, origin.z]),
            });
        }
        Ok(Self {
            voxel_m,
            origin,
            empty,
            blocks: HashMap::default(),
        })
    }

    /// Side length of a voxel (m).
    pub fn voxel_m(&self) -> f64 {
        self.voxel_m
    }

    /// World position of the lower corner of voxel (0, 0, 0).
    pub fn origin(&self) -> Vector3<f64> {
        self.origin
    }

    /// The value of voxels that were never written.
    pub fn empty_value(&self) -> V {
        self.empty
    }

    /// Number of allocated blocks.
    pub fn num_blocks(&self) -> usize {
        self.blocks.len()
    }

    /// Whether no block is allocated.
    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Drops every block.
    pub fn clear(&mut self) {
        self.blocks.clear();
    }

    /// The block at `key`, if allocated.
    pub fn block(&self, key: &BlockKey) -> Option<&Block<V>> {
        self.blocks.get(key).map(|b| &**b)
    }

    /// The block at `key` for writing, if allocated.
    pub fn block_mut(&mut self, key: &BlockKey) -> Option<&mut Block<V>> {
        self.blocks.get_mut(key).map(|b| &mut **b)
    }

    /// The block at `key`, allocated (filled with the empty value) when missing.
    pub fn block_or_insert(&mut self, key: BlockKey) -> &mut Block<V> {
        let empty = self.empty;
        self.blocks
            .entry(key)
            .or_insert_with(|| Box::new([empty; BLOCK_VOXELS]))
    }

    /// Removes and returns the block at `key`.
    pub fn take_block(&mut self, key: &BlockKey) -> Option<Box<Block<V>>> {
        self.blocks.remove(key)
    }

    /// Puts a block (back) at `key`.
    pub fn put_block(&mut self, key: BlockKey, block: Box<Block<V>>) {
        self.blocks.insert(key, block);
    }

    /// Keys of all allocated blocks, sorted (z, then y, then x).
    pub fn sorted_keys(&self) -> Vec<BlockKey> {
        let mut keys: Vec<BlockKey> = self.blocks.keys().copied().collect();
        keys.sort_unstable();
        keys
    }

    /// The voxel at a global index, if its block is allocated.
    pub fn voxel(&self, v: [i32; 3]) -> Option<&V> {
        let (key, i) = split_voxel(v);
        self.blocks.get(&key).map(|b| &b[i])
    }

    /// The voxel at a global index for writing, allocating its block when missing.
    pub fn voxel_or_insert(&mut self, v: [i32; 3]) -> &mut V {
        let (key, i) = split_voxel(v);
        &mut self.block_or_insert(key)[i]
    }

    /// World centre of voxel v.
    pub fn voxel_center(&self, v: [i32; 3]) -> Point3<f64> {
        Point3::from(
            self.origin
                + Vector3::new(
                    f64::from(v[0]) + 0.5,
                    f64::from(v[1]) + 0.5,
                    f64::from(v[2]) + 0.5,
                ) * self.voxel_m,
        )
    }

    /// Global index of the voxel containing a world point; None for a non-finite point or one
    /// beyond the i32 index range.
    pub fn voxel_of(&self, p: &Point3<f64>) -> Option<[i32; 3]> {
        let mut out = [0i32; 3];
        for a in 0..3 {
            let f = ((p[a] - self.origin[a]) / self.voxel_m).floor();
            if !(f >= f64::from(i32::MIN) && f <= f64::from(i32::MAX)) {
                return None;
            }
            out[a] = f as i32;
        }
        Some(out)
    }

    /// Bytes one allocated block costs: the voxels plus the map entry (key, box pointer, control byte).
    pub fn bytes_per_block() -> usize {
        std::mem::size_of::<Block<V>>()
            + std::mem::size_of::<BlockKey>()
            + std::mem::size_of::<usize>()
            + 1
    }

    /// Bytes held by the grid: allocated blocks plus the map's spare capacity.
    pub fn memory_bytes(&self) -> usize {
        let entry = std::mem::size_of::<BlockKey>() + std::mem::size_of::<usize>() + 1;
        self.blocks.len() * std::mem::size_of::<Block<V>>() + self.blocks.capacity() * entry
    }

    /// Area (m^2) of the floor footprint of the allocated blocks: distinct (x, y) block columns.
    pub fn footprint_m2(&self) -> f64 {
        let mut cols: Vec<(i32, i32)> = self.blocks.keys().map(|k| (k.x, k.y)).collect();
        cols.sort_unstable();
        cols.dedup();
        let side = self.voxel_m * BLOCK_SIDE as f64;
        cols.len() as f64 * side * side
    }

    /// Iterates allocated blocks in sorted key order.
    pub fn iter_sorted(&self) -> impl Iterator<Item = (BlockKey, &Block<V>)> {
        self.sorted_keys()
            .into_iter()
            .filter_map(move |k| self.blocks.get(&k).map(|b| (k, &**b)))
    }

    /// Mutable access to every block, in map order (for updates whose result does not depend on order).
    pub fn blocks_mut(&mut self) -> impl Iterator<Item = (&BlockKey, &mut Block<V>)> {
        self.blocks.iter_mut().map(|(k, b)| (k, &mut **b))
    }

    /// Fills the grid from a dense array laid out x fastest (`x + nx * (y + ny * z)`), voxel
    /// (0, 0, 0) of the array at global index `offset`. Blocks are allocated for every array voxel.
    pub fn from_dense(
        voxel_m: f64,
        origin: Vector3<f64>,
        empty: V,
        dims: [usize; 3],
        offset: [i32; 3],
        values: &[V],
    ) -> Result<Self, SceneError> {
        let expected = dims[0] * dims[1] * dims[2];
        if values.len() != expected {
            return Err(SceneError::VolumeSize {
                dims,
                expected,
                got: values.len(),
            });
        }
        let mut grid = Self::new(voxel_m, origin, empty)?;
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let v = [
                        offset[0] + x as i32,
                        offset[1] + y as i32,
                        offset[2] + z as i32,
                    ];
                    *grid.voxel_or_insert(v) = values[x + dims[0] * (y + dims[1] * z)];
                }
            }
        }
        Ok(grid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_handles_negative_indices() {
        assert_eq!(split_voxel([0, 0, 0]), (BlockKey::new(0, 0, 0), 0));
        assert_eq!(split_voxel([-1, 0, 0]), (BlockKey::new(-1, 0, 0), 7));
        assert_eq!(
            split_voxel([-9, 8, 17]),
            (BlockKey::new(-2, 1, 2), local_index(7, 0, 1))
        );
    }

    #[test]
    fn voxel_of_inverts_voxel_center() {
        let g = BlockGrid::new(0.04, Vector3::new(-1.0, 2.0, 0.5), 0u8).unwrap();
        for v in [[0, 0, 0], [-1, -1, -1], [123, -456, 7], [-8, 8, -9]] {
            assert_eq!(g.voxel_of(&g.voxel_center(v)), Some(v));
        }
        assert_eq!(g.voxel_of(&Point3::new(f64::NAN, 0.0, 0.0)), None);
        assert_eq!(g.voxel_of(&Point3::new(1e300, 0.0, 0.0)), None);
    }

    #[test]
    fn allocation_on_demand_and_sorted_iteration() {
        let mut g = BlockGrid::new(0.1, Vector3::zeros(), 0.0f32).unwrap();
        assert!(g.voxel([3, 3, 3]).is_none());
        *g.voxel_or_insert([3, 3, 3]) = 1.0;
        *g.voxel_or_insert([-3, 3, 3]) = 2.0;
        *g.voxel_or_insert([3, 3, 30]) = 3.0;
        *g.voxel_or_insert([4, 4, 4]) = 4.0;
        assert_eq!(g.num_blocks(), 3);
        assert_eq!(g.voxel([3, 3, 3]), Some(&1.0));
        assert_eq!(g.voxel([2, 3, 3]), Some(&0.0));
        let keys = g.sorted_keys();
        assert_eq!(
            keys,
            vec![
                BlockKey::new(-1, 0, 0),
                BlockKey::new(0, 0, 0),
                BlockKey::new(0, 0, 3)
            ]
        );
        assert!(g.memory_bytes() >= 3 * BLOCK_VOXELS * 4);
        assert_eq!(BlockGrid::<f32>::bytes_per_block(), 2048 + 12 + 8 + 1);
        assert!((g.footprint_m2() - 2.0 * 0.64).abs() < 1e-12);
        assert!(BlockGrid::new(0.0, Vector3::zeros(), 0u8).is_err());
        assert!(BlockGrid::new(0.1, Vector3::new(f64::NAN, 0.0, 0.0), 0u8).is_err());
    }

    #[test]
    fn from_dense_places_values() {
        let dims = [3, 2, 10];
        let vals: Vec<u32> = (0..60).collect();
        let g = BlockGrid::from_dense(0.1, Vector3::zeros(), u32::MAX, dims, [-1, 6, 0], &vals)
            .unwrap();
        assert_eq!(g.voxel([-1, 6, 0]), Some(&0));
        assert_eq!(g.voxel([1, 7, 9]), Some(&59));
        assert_eq!(g.voxel([0, 6, 1]), Some(&7));
        assert!(
            BlockGrid::from_dense(0.1, Vector3::zeros(), 0u32, dims, [0; 3], &vals[1..]).is_err()
        );
    }
}
