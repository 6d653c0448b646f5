//! The web page's payloads: `/api/state` (JSON), `/api/mesh` and `/api/points` (binary).
//!
//! Binary layouts, little-endian: mesh = u32 vertex count, u32 triangle count, f32 xyz per vertex,
//! f32 normal per vertex, u32 x3 per triangle; points = u32 count, f32 xyz per point.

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
            "mesh_triangles": view.mesh().map_or(0, |m| m.triangles()),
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
}
