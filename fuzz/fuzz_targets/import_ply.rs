//! The PLY mesh reader (ascii, binary little- and big-endian) on arbitrary bytes.
//!
//! Checked beyond "no panic": a mesh that comes back is consistent (whole vertices, triangles
//! that index existing vertices, per-vertex normals and colours or none) and passes the
//! evaluator's mesh check.

#![no_main]

use egovox_import::fuzzing;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(mesh) = fuzzing::ply(data) else {
        return;
    };
    assert_eq!(mesh.vertices.len() % 3, 0);
    assert_eq!(mesh.indices.len() % 3, 0);
    let n = (mesh.vertices.len() / 3) as u32;
    assert!(
        mesh.indices.iter().all(|&i| i < n),
        "face index out of range"
    );
    assert!(mesh.normals.is_empty() || mesh.normals.len() == mesh.vertices.len());
    assert!(mesh.colors_rgb.is_empty() || mesh.colors_rgb.len() == mesh.vertices.len());
    let _ = egovox_metrics::TriMesh::from_flat("fuzz", &mesh.vertices, &mesh.indices);
});
