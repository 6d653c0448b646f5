//! The web page's payloads: `/api/state` (JSON), `/api/mesh`, `/api/mesh/blocks` and
//! `/api/points` (binary).
//!
//! Binary layouts, little-endian: mesh = u32 vertex count, u32 triangle count, f32 xyz per vertex,
//! f32 normal per vertex, u32 x3 per triangle; mesh blocks (`?since=V`: the blocks changed after
//! mesh version V) = u32 flags (bit 0: drop every block held first), u32 mesh version, u32 block
//! count, then per block i32 x, y, z, u32 vertex count, u32 triangle count and the block's mesh as
//! above (no vertices: the block was removed); points = u32 count, f32 xyz per point.

use serde_json::{Value, json};

use crate::view::SceneView;

/// Counters of the serving side, shown in the status panel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServerCounters {
    /// Foxglove WebSocket clients connected now.
    pub clients: usize,
    /// Messages dropped for slow clients and in the viewer's own input queues.
    pub dropped: u64,
}

/// The `/api/state` document at `wall_ns`.
pub fn state_json(view: &SceneView, counters: ServerCounters, wall_ns: i64) -> Value {
    let (last, p50, p99) = view.snippet_latency_ms();
    let frustum = view.rgb_camera().and_then(|c| c.frustum);
    json!({
        "version": view.versions(),
        "status": {
            "frames": view.frames(),
            "fps": (view.rgb_fps(wall_ns) * 10.0).round() / 10.0,
            "snippets": view.snippets(),
            "snippet_latency_ms": {"last": last, "p50": p50, "p99": p99},
            "tracks": view.boxes().len(),
            "gt_boxes": view.gt_boxes().len(),
            "mesh_triangles": view.mesh_triangles(),
            "mesh_blocks": view.surface().num_blocks(),
            "points": view.points().len(),
            "stream_time_s": view.stream_time_s(),
            "ended": view.ended(),
            "clients": counters.clients,
            "dropped": counters.dropped,
            "metrics": view.metrics(),
            "nodes": view.nodes().values().collect::<Vec<_>>(),
        },
        "boxes": view.boxes(),
        "gt": view.gt_boxes(),
        "trajectory": view.trajectory(),
        "frustum": frustum,
    })
}

/// The `/api/mesh` body (an empty mesh when none arrived yet).
pub fn mesh_bytes(view: &SceneView) -> Vec<u8> {
    let Some(m) = view.mesh() else {
        return vec![0; 8];
    };
    let nv = m.vertices.len() / 3;
    let mut out = Vec::with_capacity(8 + 4 * (m.vertices.len() * 2 + m.indices.len()));
    out.extend_from_slice(&(nv as u32).to_le_bytes());
    out.extend_from_slice(&(m.triangles() as u32).to_le_bytes());
    for v in m.vertices.iter().chain(&m.normals) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for i in &m.indices {
        out.extend_from_slice(&i.to_le_bytes());
    }
    out
}

/// The `/api/mesh/blocks?since=V` body. A surface without blocks (whole `scene/mesh` messages)
/// goes as one block (0, 0, 0) replacing everything.
pub fn mesh_blocks_bytes(view: &SceneView, since: u64) -> Vec<u8> {
    let version = view.versions().mesh as u32;
    let surface = view.surface();
    let mut out = Vec::new();
    let block = |out: &mut Vec<u8>, index: [i32; 3], v: &[f32], n: &[f32], i: &[u32]| {
        for c in index {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out.extend_from_slice(&((v.len() / 3) as u32).to_le_bytes());
        out.extend_from_slice(&((i.len() / 3) as u32).to_le_bytes());
        for x in v.iter().chain(n) {
            out.extend_from_slice(&x.to_le_bytes());
        }
        for x in i {
            out.extend_from_slice(&x.to_le_bytes());
        }
    };
    if !surface.from_blocks() {
        let whole = view.mesh();
        out.extend_from_slice(&1u32.to_le_bytes());
        out.extend_from_slice(&version.to_le_bytes());
        out.extend_from_slice(&u32::from(whole.is_some()).to_le_bytes());
        if let Some(m) = whole {
            block(&mut out, [0; 3], &m.vertices, &m.normals, &m.indices);
        }
        return out;
    }
    let (blocks, reset) = surface.changed_since(since);
    out.extend_from_slice(&u32::from(reset).to_le_bytes());
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&(blocks.len() as u32).to_le_bytes());
    for b in blocks {
        block(&mut out, b.index, b.vertices, b.normals, b.indices);
    }
    out
}

/// The `/api/points` body.
pub fn points_bytes(view: &SceneView) -> Vec<u8> {
    let pts = view.points();
    let mut out = Vec::with_capacity(4 + pts.len() * 12);
    out.extend_from_slice(&(pts.len() as u32).to_le_bytes());
    for p in pts {
        for c in p {
            out.extend_from_slice(&c.to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::view::ViewInput;
    use egovox_proto::v1;

    #[test]
    fn state_and_binaries_describe_the_view() {
        let mut v = SceneView::new();
        v.apply(
            ViewInput::Mesh(v1::Mesh {
                vertices: vec![0., 0., 0., 1., 0., 0., 0., 1., 0.],
                indices: vec![0, 1, 2],
                ..Default::default()
            }),
            0,
        );
        v.apply(
            ViewInput::Points(v1::PointObservations {
                uid: vec![5],
                xyz_world: vec![1.0, 2.0, 3.0],
                ..Default::default()
            }),
            0,
        );
        let s = state_json(
            &v,
            ServerCounters {
                clients: 2,
                dropped: 3,
            },
            0,
        );
        assert_eq!(s["status"]["mesh_triangles"], 1);
        assert_eq!(s["status"]["points"], 1);
        assert_eq!(s["status"]["clients"], 2);
        assert_eq!(s["version"]["mesh"], 1);
        assert!(s["frustum"].is_null());
        assert_eq!(s["boxes"].as_array().unwrap().len(), 0);
        let m = mesh_bytes(&v);
        assert_eq!(m.len(), 8 + 9 * 4 * 2 + 3 * 4);
        assert_eq!(u32::from_le_bytes(m[4..8].try_into().unwrap()), 1);
        let p = points_bytes(&v);
        assert_eq!(f32::from_le_bytes(p[12..16].try_into().unwrap()), 3.0);
    }

    /// Index, vertex count and triangle count of a block in the payload.
    type BlockRow = ([i32; 3], u32, u32);

    fn blocks_of(bytes: &[u8]) -> (u32, u32, Vec<BlockRow>) {
        let u = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
        let (flags, version, n) = (u(0), u(4), u(8));
        let mut off = 12;
        let mut out = Vec::new();
        for _ in 0..n {
            let k = [u(off) as i32, u(off + 4) as i32, u(off + 8) as i32];
            let (vc, tc) = (u(off + 12), u(off + 16));
            off += 20 + vc as usize * 24 + tc as usize * 12;
            out.push((k, vc, tc));
        }
        assert_eq!(off, bytes.len());
        (flags, version, out)
    }

    #[test]
    fn mesh_blocks_since_a_version() {
        let mut v = SceneView::new();
        let block = |x: i32, tris: u32| v1::MeshBlock {
            x,
            y: 1,
            z: -2,
            vertices: vec![0.5; tris as usize * 9],
            indices: (0..tris * 3).collect(),
        };
        let update = |n: u64, blocks: Vec<v1::MeshBlock>, full: bool| {
            ViewInput::MeshBlocks(v1::MeshUpdate {
                blocks,
                update: n,
                parts: 1,
                full,
                ..Default::default()
            })
        };
        v.apply(update(1, vec![block(0, 2), block(1, 1)], true), 0);
        v.apply(update(2, vec![block(1, 3)], false), 0);
        v.apply(update(3, vec![block(0, 0)], false), 0);
        // From scratch: drop everything, then the one block left.
        let (flags, version, blocks) = blocks_of(&mesh_blocks_bytes(&v, 0));
        assert_eq!((flags, version), (1, 3));
        assert_eq!(blocks, vec![([1, 1, -2], 9, 3)]);
        // From version 2: only the removal of block 0.
        let (flags, _, blocks) = blocks_of(&mesh_blocks_bytes(&v, 2));
        assert_eq!(flags, 0);
        assert_eq!(blocks, vec![([0, 1, -2], 0, 0)]);
        assert!(blocks_of(&mesh_blocks_bytes(&v, 3)).2.is_empty());
        // The whole mesh joins the blocks with their normals.
        let m = v.mesh().unwrap();
        assert_eq!((m.triangles(), m.normals.len()), (3, 27));
        assert_eq!(
            state_json(&v, ServerCounters::default(), 0)["status"]["mesh_blocks"],
            1
        );
    }
}
