//! The fused surface as blocks: applying `scene/mesh/blocks` updates, splitting an update under a
//! message bound, and joining the blocks into one `egovox.v1.Mesh`.
//!
//! Every receiver of the topic (viewer, evaluator, export) keeps a [`MeshBlockSet`]; the fuser
//! builds its messages with [`split_update`].

use std::collections::BTreeMap;

use prost::Message;

use crate::v1;

/// Index of a block (x, y, z).
pub type BlockIndex = [i32; 3];

/// One block's surface, validated.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SurfaceBlock {
    /// x,y,z per vertex.
    pub vertices: Vec<f32>,
    /// Three vertex indices per triangle.
    pub indices: Vec<u32>,
}

impl SurfaceBlock {
    /// Triangles in the block.
    pub fn triangles(&self) -> usize {
        self.indices.len() / 3
    }
}

/// Why a triangle list (x,y,z per vertex, three indices per triangle) is unusable, or Ok.
pub fn check_triangles(vertices: &[f32], indices: &[u32]) -> Result<(), String> {
    if !vertices.len().is_multiple_of(3) {
        return Err(format!("with {} vertex coordinates", vertices.len()));
    }
    if !indices.len().is_multiple_of(3) {
        return Err(format!("with {} indices", indices.len()));
    }
    let nv = (vertices.len() / 3) as u32;
    if let Some(i) = indices.iter().find(|&&i| i >= nv) {
        return Err(format!("index {i} >= {nv} vertices"));
    }
    if vertices.iter().any(|v| !v.is_finite()) {
        return Err("with non-finite vertices".into());
    }
    Ok(())
}

/// Why a block was refused.
pub fn check_block(b: &v1::MeshBlock) -> Result<(), String> {
    check_triangles(&b.vertices, &b.indices)
        .map_err(|why| format!("mesh block ({}, {}, {}): {why}", b.x, b.y, b.z))
}

/// The surface as the receivers of `scene/mesh/blocks` hold it.
#[derive(Debug, Clone, Default)]
pub struct MeshBlockSet {
    blocks: BTreeMap<BlockIndex, SurfaceBlock>,
    triangles: usize,
    source: String,
    stamp_ns: i64,
    update: u64,
}

impl MeshBlockSet {
    /// An empty surface.
    pub fn new() -> Self {
        Self::default()
    }

    /// Applies one update message (all of it or, when a block is malformed, none of it) and
    /// returns the indices of the blocks it replaced or removed, sorted.
    pub fn apply(&mut self, u: &v1::MeshUpdate) -> Result<Vec<BlockIndex>, String> {
        for b in &u.blocks {
            check_block(b)?;
        }
        if u.parts == 0 || u.part >= u.parts {
            return Err(format!("mesh update part {} of {}", u.part, u.parts));
        }
        let mut changed = Vec::new();
        if u.full && u.part == 0 {
            let incoming: std::collections::HashSet<BlockIndex> =
                u.blocks.iter().map(|b| [b.x, b.y, b.z]).collect();
            let gone: Vec<BlockIndex> = self
                .blocks
                .keys()
                .filter(|k| !incoming.contains(*k))
                .copied()
                .collect();
            for k in gone {
                self.remove(&k);
                changed.push(k);
            }
        }
        for b in &u.blocks {
            let key = [b.x, b.y, b.z];
            self.remove(&key);
            if !b.indices.is_empty() {
                self.triangles += b.indices.len() / 3;
                self.blocks.insert(
                    key,
                    SurfaceBlock {
                        vertices: b.vertices.clone(),
                        indices: b.indices.clone(),
                    },
                );
            }
            changed.push(key);
        }
        changed.sort_unstable();
        changed.dedup();
        self.source.clone_from(&u.source);
        self.stamp_ns = u.header.as_ref().map_or(self.stamp_ns, |h| h.stamp_ns);
        self.update = u.update;
        Ok(changed)
    }

    fn remove(&mut self, key: &BlockIndex) {
        if let Some(old) = self.blocks.remove(key) {
            self.triangles -= old.triangles();
        }
    }

    /// Empties the set.
    pub fn clear(&mut self) {
        self.blocks.clear();
        self.triangles = 0;
    }

    /// The blocks, in index order.
    pub fn blocks(&self) -> impl Iterator<Item = (&BlockIndex, &SurfaceBlock)> {
        self.blocks.iter()
    }

    /// One block, None when it holds no surface.
    pub fn block(&self, key: &BlockIndex) -> Option<&SurfaceBlock> {
        self.blocks.get(key)
    }

    /// Blocks holding surface.
    pub fn len(&self) -> usize {
        self.blocks.len()
    }

    /// Whether no block holds surface.
    pub fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }

    /// Triangles over all blocks.
    pub fn num_triangles(&self) -> usize {
        self.triangles
    }

    /// `source` of the last update.
    pub fn source(&self) -> &str {
        &self.source
    }

    /// Header stamp of the last update.
    pub fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }

    /// Number of the last update applied.
    pub fn update(&self) -> u64 {
        self.update
    }

    /// Every block's vertices and triangles in one list (blocks in index order; the vertices on
    /// block faces stay repeated).
    pub fn joined(&self) -> (Vec<f32>, Vec<u32>) {
        let nv: usize = self.blocks.values().map(|b| b.vertices.len()).sum();
        let mut vertices = Vec::with_capacity(nv);
        let mut indices = Vec::with_capacity(self.triangles * 3);
        for b in self.blocks.values() {
            let base = (vertices.len() / 3) as u32;
            vertices.extend_from_slice(&b.vertices);
            indices.extend(b.indices.iter().map(|i| i + base));
        }
        (vertices, indices)
    }

    /// The whole surface as one `egovox.v1.Mesh`.
    pub fn to_mesh(&self, header: Option<v1::Header>) -> v1::Mesh {
        let (vertices, indices) = self.joined();
        v1::Mesh {
            header,
            vertices,
            indices,
            normals: Vec::new(),
            colors_rgb: Vec::new(),
            grid: None,
            source: self.source.clone(),
        }
    }
}

/// What every part of one update shares.
#[derive(Debug, Clone, Default)]
pub struct UpdateInfo {
    pub header: Option<v1::Header>,
    pub source: String,
    pub block_m: f64,
    pub update: u64,
    pub full: bool,
    pub total_blocks: u64,
    pub total_triangles: u64,
}

/// Splits `blocks` into messages of at most `max_bytes` encoded bytes each (a single block
/// larger than that goes alone). At least one message, also when `blocks` is empty.
pub fn split_update(
    blocks: Vec<v1::MeshBlock>,
    info: &UpdateInfo,
    max_bytes: usize,
) -> Vec<v1::MeshUpdate> {
    let mut groups: Vec<Vec<v1::MeshBlock>> = vec![Vec::new()];
    // Header and counters stay well under this.
    let mut size = 128usize;
    for b in blocks {
        let n = b.encoded_len() + 8;
        let current = groups.last_mut().expect("one group");
        if !current.is_empty() && size + n > max_bytes {
            groups.push(Vec::new());
            size = 128;
        }
        size += n;
        groups.last_mut().expect("one group").push(b);
    }
    let parts = groups.len() as u32;
    groups
        .into_iter()
        .enumerate()
        .map(|(part, blocks)| v1::MeshUpdate {
            header: info.header.clone(),
            blocks,
            source: info.source.clone(),
            block_m: info.block_m,
            update: info.update,
            part: part as u32,
            parts,
            full: info.full,
            total_blocks: info.total_blocks,
            total_triangles: info.total_triangles,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn block(x: i32, tris: usize) -> v1::MeshBlock {
        v1::MeshBlock {
            x,
            y: -1,
            z: 2,
            vertices: (0..tris * 9).map(|i| i as f32 * 0.01).collect(),
            indices: (0..tris as u32 * 3).collect(),
        }
    }

    fn update(blocks: Vec<v1::MeshBlock>, full: bool) -> v1::MeshUpdate {
        split_update(
            blocks,
            &UpdateInfo {
                full,
                update: 1,
                source: "occupancy".into(),
                ..Default::default()
            },
            usize::MAX,
        )
        .remove(0)
    }

    #[test]
    fn blocks_replace_remove_and_join() {
        let mut s = MeshBlockSet::new();
        let changed = s
            .apply(&update(vec![block(0, 2), block(1, 3)], false))
            .unwrap();
        assert_eq!(changed, vec![[0, -1, 2], [1, -1, 2]]);
        assert_eq!((s.len(), s.num_triangles()), (2, 5));
        // Replace one, remove the other with an empty block.
        s.apply(&update(
            vec![
                block(0, 1),
                v1::MeshBlock {
                    x: 1,
                    y: -1,
                    z: 2,
                    ..Default::default()
                },
            ],
            false,
        ))
        .unwrap();
        assert_eq!((s.len(), s.num_triangles()), (1, 1));
        // A full update drops what it does not hold.
        s.apply(&update(vec![block(5, 2)], true)).unwrap();
        assert_eq!(
            s.blocks().map(|(k, _)| *k).collect::<Vec<_>>(),
            vec![[5, -1, 2]]
        );
        s.apply(&update(vec![block(6, 1)], false)).unwrap();
        let (v, i) = s.joined();
        assert_eq!((v.len(), i.len()), (27, 9));
        assert_eq!(i[6..], [6, 7, 8], "the second block's indices are offset");
        let m = s.to_mesh(None);
        assert_eq!(m.source, "occupancy");
        assert_eq!(m.indices.len(), 9);
    }

    #[test]
    fn a_malformed_block_rejects_the_whole_message() {
        let mut s = MeshBlockSet::new();
        s.apply(&update(vec![block(0, 2)], false)).unwrap();
        let mut bad = block(1, 1);
        bad.indices[2] = 9;
        let e = s.apply(&update(vec![block(3, 1), bad], false)).unwrap_err();
        assert_eq!(e, "mesh block (1, -1, 2): index 9 >= 3 vertices");
        let mut nan = block(1, 1);
        nan.vertices[4] = f32::NAN;
        assert!(s.apply(&update(vec![nan], false)).is_err());
        let mut odd = block(1, 1);
        odd.vertices.pop();
        assert!(s.apply(&update(vec![odd], false)).is_err());
        let mut part = update(vec![block(3, 1)], false);
        part.part = 1;
        assert!(s.apply(&part).is_err());
        assert_eq!((s.len(), s.num_triangles()), (1, 2), "nothing applied");
    }

    #[test]
    fn split_keeps_every_part_under_the_bound() {
        let blocks: Vec<v1::MeshBlock> = (0..40).map(|x| block(x, 20)).collect();
        let one = blocks[0].encoded_len();
        let parts = split_update(blocks.clone(), &UpdateInfo::default(), 5 * one);
        assert!(parts.len() >= 8, "{} parts", parts.len());
        for (k, p) in parts.iter().enumerate() {
            assert!(p.encoded_len() <= 5 * one, "part {k}: {}", p.encoded_len());
            assert_eq!((p.part as usize, p.parts as usize), (k, parts.len()));
        }
        let mut s = MeshBlockSet::new();
        for p in &parts {
            s.apply(p).unwrap();
        }
        assert_eq!(s.len(), 40);
        // An empty change is one message; a block over the bound goes alone.
        assert_eq!(
            split_update(Vec::new(), &UpdateInfo::default(), 10).len(),
            1
        );
        assert_eq!(
            split_update(blocks[..2].to_vec(), &UpdateInfo::default(), 10).len(),
            2
        );
    }
}
