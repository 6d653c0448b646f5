//! Surface reconstruction metrics of EFM3D (REFERENCE.md section 6): sample points on both
//! meshes (area-weighted), measure each sample's exact distance to the other mesh, and report
//! accuracy (mean predicted -> GT distance), completeness (mean GT -> predicted), and the
//! fractions of samples closer than 5 cm and 1 cm (precision, recall) with the 5 cm F-score.

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::bvh::TriangleBvh;
use crate::error::MetricsError;

/// Samples per mesh by default (EFM3D: 10,000).
pub const DEFAULT_SURFACE_SAMPLES: usize = 10_000;

/// A validated triangle mesh in f64: finite vertices, in-range indices, positive total area.
#[derive(Debug, Clone, PartialEq)]
pub struct TriMesh {
    name: String,
    vertices: Vec<Point3<f64>>,
    triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Validates and builds a mesh; `name` (a file, or "predicted mesh") appears in its errors.
    pub fn new(
        name: impl Into<String>,
        vertices: Vec<Point3<f64>>,
        triangles: Vec<[u32; 3]>,
    ) -> Result<Self, MetricsError> {
        let name = name.into();
        let bad = |detail: String| MetricsError::InvalidMesh {
            what: name.clone(),
            detail,
        };
        if triangles.is_empty() {
            return Err(bad(format!(
                "the mesh is empty ({} vertices, no triangles)",
                vertices.len()
            )));
        }
        if let Some((i, v)) = vertices
            .iter()
            .enumerate()
            .find(|(_, v)| !v.iter().all(|c| c.is_finite()))
        {
            return Err(bad(format!(
                "vertex {i} has a non-finite coordinate ({}, {}, {})",
                v.x, v.y, v.z
            )));
        }
        let n = vertices.len();
        if let Some((t, tri)) = triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&i| i as usize >= n))
        {
            return Err(bad(format!(
                "triangle {t} has vertex indices {tri:?} out of range ({n} vertices)"
            )));
        }
        let mesh = Self {
            name,
            vertices,
            triangles,
        };
        if mesh.area() <= 0.0 {
            return Err(MetricsError::InvalidMesh {
                detail: format!("all {} triangles have zero area", mesh.triangles.len()),
                what: mesh.name,
            });
        }
        Ok(mesh)
    }

    /// A mesh from flat `x y z` coordinates and flat triangle indices (the `Mesh` message layout).
    pub fn from_flat(
        name: impl Into<String>,
        vertices_xyz: &[f32],
        indices: &[u32],
    ) -> Result<Self, MetricsError> {
        let name = name.into();
        if !vertices_xyz.len().is_multiple_of(3) || !indices.len().is_multiple_of(3) {
            return Err(MetricsError::InvalidMesh {
                what: name,
                detail: format!(
                    "{} coordinates and {} indices are not multiples of 3",
                    vertices_xyz.len(),
                    indices.len()
                ),
            });
        }
        let vertices = vertices_xyz
            .chunks_exact(3)
            .map(|c| Point3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2])))
            .collect();
        let triangles = indices
            .chunks_exact(3)
            .map(|t| [t[0], t[1], t[2]])
            .collect();
        Self::new(name, vertices, triangles)
    }

    /// The name given at construction.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The vertices.
    pub fn vertices(&self) -> &[Point3<f64>] {
        &self.vertices
    }

    /// The triangles (vertex indices).
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// The corners of triangle `i`.
    pub fn triangle(&self, i: usize) -> [Point3<f64>; 3] {
        self.triangles[i].map(|v| self.vertices[v as usize])
    }

    /// Total surface area (m^2).
    pub fn area(&self) -> f64 {
        (0..self.triangles.len())
            .map(|i| triangle_area(self.triangle(i)))
            .sum()
    }
}

fn triangle_area([a, b, c]: [Point3<f64>; 3]) -> f64 {
    0.5 * (b - a).cross(&(c - a)).norm()
}

/// `n` points on the surface, uniform over area: a triangle is picked with probability
/// proportional to its area, then a point uniform in it (reflected barycentric square). The
/// same mesh, `n` and `seed` always give the same points.
pub fn sample_surface(mesh: &TriMesh, n: usize, seed: u64) -> Vec<Point3<f64>> {
    let mut cumulative = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0f64;
    for i in 0..mesh.triangles.len() {
        total += triangle_area(mesh.triangle(i));
        cumulative.push(total);
    }
    let last = mesh.triangles.len() - 1;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let u = rng.random::<f64>() * total;
            // First triangle whose cumulative area exceeds u: zero-area triangles are never hit.
            let t = cumulative.partition_point(|&c| c <= u).min(last);
            let [a, b, c] = mesh.triangle(t);
            let (mut r1, mut r2) = (rng.random::<f64>(), rng.random::<f64>());
            if r1 + r2 > 1.0 {
                r1 = 1.0 - r1;
                r2 = 1.0 - r2;
            }
            a + (b - a) * r1 + (c - a) * r2
        })
        .collect()
}

/// How close a point cloud lies to a surface: the mean distance of the points (m) and the
/// fraction closer than `cfg.threshold_m` (efm3d's 5 cm), the accuracy and precision of
/// [`SurfaceMetrics`] with the points as the prediction. `None` without points.
pub fn points_to_surface(
    points: &[Point3<f64>],
    bvh: &TriangleBvh,
    cfg: &SurfaceEvalConfig,
) -> Option<(f64, f64)> {
    let d = distances_to_surface(points, bvh);
    if d.is_empty() {
        return None;
    }
    let acc = d.iter().sum::<f64>() / d.len() as f64;
    let prec = d.iter().filter(|&&x| x < cfg.threshold_m).count() as f64 / d.len() as f64;
    Some((acc, prec))
}

/// Distances (m) of `points` to the surface indexed by `bvh`, in point order.
pub fn distances_to_surface(points: &[Point3<f64>], bvh: &TriangleBvh) -> Vec<f64> {
    points.par_iter().map(|p| bvh.distance(p)).collect()
}

/// How the distance of a sample to a mesh is measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SurfaceDistance {
    /// The exact point-to-triangle distance (closest point of the surface, through a BVH).
    #[default]
    Exact,
    /// efm3d's `eval_mesh_to_mesh` convention: the plane distance to the nearest triangle the
    /// point projects into (all three barycentric coordinates in [0, 1]), over every triangle;
    /// the distance to the nearest vertex when it projects into none. Never below the exact
    /// distance; use it to set a table beside one made by efm3d's own code.
    Efm3d,
}

impl SurfaceDistance {
    /// `exact` or `efm3d`.
    pub fn name(self) -> &'static str {
        match self {
            SurfaceDistance::Exact => "exact",
            SurfaceDistance::Efm3d => "efm3d",
        }
    }
}

impl std::str::FromStr for SurfaceDistance {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "exact" => Ok(SurfaceDistance::Exact),
            "efm3d" => Ok(SurfaceDistance::Efm3d),
            other => Err(format!("unknown distance `{other}` (exact, efm3d)")),
        }
    }
}

/// Per point, efm3d's approximate distance to `mesh` ([`SurfaceDistance::Efm3d`]).
pub fn efm3d_distances(points: &[Point3<f64>], mesh: &TriMesh) -> Vec<f64> {
    // Per triangle: v0, the edges u = v1 - v0 and v = v2 - v0, n = u x v and 1 / |n|^2.
    struct Tri {
        v0: Vector3<f64>,
        u: Vector3<f64>,
        v: Vector3<f64>,
        n: Vector3<f64>,
        inv_nn: f64,
    }
    let tris: Vec<Tri> = (0..mesh.triangles().len())
        .map(|i| {
            let [a, b, c] = mesh.triangle(i);
            let (u, v) = (b - a, c - a);
            let n = u.cross(&v);
            Tri {
                v0: a.coords,
                u,
                v,
                n,
                inv_nn: 1.0 / n.norm_squared(),
            }
        })
        .collect();
    let mut used = vec![false; mesh.vertices().len()];
    for t in mesh.triangles() {
        for &i in t {
            used[i as usize] = true;
        }
    }
    let verts: Vec<Vector3<f64>> = mesh
        .vertices()
        .iter()
        .zip(&used)
        .filter(|(_, u)| **u)
        .map(|(p, _)| p.coords)
        .collect();
    points
        .par_iter()
        .map(|p| {
            let p = p.coords;
            let mut plane = f64::INFINITY;
            for t in &tris {
                let w = p - t.v0;
                let gamma = t.u.cross(&w).dot(&t.n) * t.inv_nn;
                let beta = w.cross(&t.v).dot(&t.n) * t.inv_nn;
                let alpha = 1.0 - beta - gamma;
                // A degenerate triangle gives NaN here and never counts, as in efm3d.
                if (0.0..=1.0).contains(&alpha)
                    && (0.0..=1.0).contains(&beta)
                    && (0.0..=1.0).contains(&gamma)
                {
                    let d = (t.n.dot(&w) * t.inv_nn.sqrt()).abs();
                    plane = plane.min(d);
                }
            }
            if plane.is_finite() {
                plane
            } else {
                verts
                    .iter()
                    .map(|v| (p - v).norm())
                    .fold(f64::INFINITY, f64::min)
            }
        })
        .collect()
}

/// Settings of [`evaluate_surface`].
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceEvalConfig {
    /// Points sampled on each mesh (default 10,000).
    pub samples: usize,
    /// Seed of the sampling; both meshes use it, as efm3d does.
    pub seed: u64,
    /// Distance threshold of precision, recall and F-score (default 0.05 m).
    pub threshold_m: f64,
    /// Finer threshold of `prec_1cm` / `recal_1cm` (default 0.01 m).
    pub fine_threshold_m: f64,
    /// How sample-to-mesh distances are measured (default exact).
    pub distance: SurfaceDistance,
}

impl Default for SurfaceEvalConfig {
    fn default() -> Self {
        Self {
            samples: DEFAULT_SURFACE_SAMPLES,
            seed: 0,
            threshold_m: 0.05,
            fine_threshold_m: 0.01,
            distance: SurfaceDistance::Exact,
        }
    }
}

/// The EFM3D surface metrics (distances in metres, fractions in [0, 1]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SurfaceMetrics {
    /// Accuracy: mean distance of predicted samples to the GT mesh.
    pub acc: f64,
    /// Completeness: mean distance of GT samples to the predicted mesh.
    pub comp: f64,
    /// Fraction of predicted samples closer than the threshold (5 cm) to GT.
    pub prec: f64,
    /// Fraction of GT samples closer than the threshold (5 cm) to the prediction.
    pub recal: f64,
    /// 2 prec recal / (prec + recal); 0 when both are 0.
    pub fscore: f64,
    /// Precision at the fine threshold (1 cm).
    pub prec_1cm: f64,
    /// Recall at the fine threshold (1 cm).
    pub recal_1cm: f64,
    /// The distance the numbers were measured with.
    pub distance: SurfaceDistance,
}

/// Metrics with the samples and per-sample distances they came from.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceEvaluation {
    /// The metrics.
    pub metrics: SurfaceMetrics,
    /// Samples on the predicted mesh.
    pub pred_samples: Vec<Point3<f64>>,
    /// Samples on the GT mesh.
    pub gt_samples: Vec<Point3<f64>>,
    /// Distance of each predicted sample to the GT mesh (m).
    pub pred_to_gt_m: Vec<f64>,
    /// Distance of each GT sample to the predicted mesh (m).
    pub gt_to_pred_m: Vec<f64>,
}

/// Samples both meshes and computes the surface metrics.
pub fn evaluate_surface(
    pred: &TriMesh,
    gt: &TriMesh,
    config: &SurfaceEvalConfig,
) -> Result<SurfaceEvaluation, MetricsError> {
    if config.samples == 0 {
        return Err(MetricsError::Config("samples must be at least 1".into()));
    }
    for t in [config.threshold_m, config.fine_threshold_m] {
        if !(t.is_finite() && t > 0.0) {
            return Err(MetricsError::Config(format!(
                "distance threshold {t} m must be positive"
            )));
        }
    }
    let pred_samples = sample_surface(pred, config.samples, config.seed);
    let gt_samples = sample_surface(gt, config.samples, config.seed);
    let (pred_to_gt_m, gt_to_pred_m) = match config.distance {
        SurfaceDistance::Exact => {
            let (gt_bvh, pred_bvh) =
                rayon::join(|| TriangleBvh::build(gt), || TriangleBvh::build(pred));
            (
                distances_to_surface(&pred_samples, &gt_bvh),
                distances_to_surface(&gt_samples, &pred_bvh),
            )
        }
        SurfaceDistance::Efm3d => (
            efm3d_distances(&pred_samples, gt),
            efm3d_distances(&gt_samples, pred),
        ),
    };
    let metrics = surface_metrics(&pred_to_gt_m, &gt_to_pred_m, config);
    Ok(SurfaceEvaluation {
        metrics,
        pred_samples,
        gt_samples,
        pred_to_gt_m,
        gt_to_pred_m,
    })
}

/// The metrics of given per-sample distances (both non-empty).
pub fn surface_metrics(
    pred_to_gt_m: &[f64],
    gt_to_pred_m: &[f64],
    config: &SurfaceEvalConfig,
) -> SurfaceMetrics {
    let mean = |d: &[f64]| d.iter().sum::<f64>() / d.len().max(1) as f64;
    // Strictly below the threshold, as efm3d's `acc < 0.05`.
    let below =
        |d: &[f64], t: f64| d.iter().filter(|&&x| x < t).count() as f64 / d.len().max(1) as f64;
    let prec = below(pred_to_gt_m, config.threshold_m);
    let recal = below(gt_to_pred_m, config.threshold_m);
    SurfaceMetrics {
        acc: mean(pred_to_gt_m),
        comp: mean(gt_to_pred_m),
        prec,
        recal,
        fscore: if prec + recal > 0.0 {
            2.0 * prec * recal / (prec + recal)
        } else {
            0.0
        },
        prec_1cm: below(pred_to_gt_m, config.fine_threshold_m),
        recal_1cm: below(gt_to_pred_m, config.fine_threshold_m),
        distance: config.distance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn efm3d_distance_is_the_plane_of_a_projecting_triangle_else_a_vertex() {
        // The unit square z = 0 as two triangles.
        let sq = square(0.0);
        let pts = [
            Point3::new(0.25, 0.25, 0.3), // above the square: plane distance
            Point3::new(1.5, 0.5, 0.0),   // beside an edge, projects into nothing: nearest vertex
            Point3::new(0.5, 0.5, -2.0),  // below: unsigned
        ];
        let d = efm3d_distances(&pts, &sq);
        assert!((d[0] - 0.3).abs() < 1e-12);
        assert!((d[1] - (0.25f64 + 0.25).sqrt()).abs() < 1e-12, "{}", d[1]);
        assert!((d[2] - 2.0).abs() < 1e-12);
        // The exact distance of the second point is to the edge: 0.5.
        let bvh = TriangleBvh::build(&sq);
        let exact = distances_to_surface(&pts, &bvh);
        assert!((exact[1] - 0.5).abs() < 1e-12);
        for (e, a) in exact.iter().zip(&d) {
            assert!(
                a + 1e-12 >= *e,
                "efm3d's distance is never below the exact one"
            );
        }
        // Whole evaluations say which distance they used.
        let cfg = SurfaceEvalConfig {
            samples: 200,
            distance: SurfaceDistance::Efm3d,
            ..Default::default()
        };
        let e = evaluate_surface(&square(0.02), &sq, &cfg).unwrap();
        assert_eq!(e.metrics.distance, SurfaceDistance::Efm3d);
        assert!((e.metrics.acc - 0.02).abs() < 1e-9, "{}", e.metrics.acc);
    }

    fn square(z: f64) -> TriMesh {
        TriMesh::new(
            "square",
            vec![
                Point3::new(0.0, 0.0, z),
                Point3::new(1.0, 0.0, z),
                Point3::new(1.0, 1.0, z),
                Point3::new(0.0, 1.0, z),
            ],
            vec![[0, 1, 2], [0, 2, 3]],
        )
        .unwrap()
    }

    #[test]
    fn errors_name_the_mesh_and_the_problem() {
        let e = TriMesh::new("a.ply", vec![Point3::origin()], vec![]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the mesh is empty (1 vertices, no triangles): a.ply"
        );
        let e = TriMesh::new(
            "b.ply",
            vec![
                Point3::origin(),
                Point3::new(f64::NAN, 0.0, 0.0),
                Point3::new(0.0, 1.0, 0.0),
            ],
            vec![[0, 1, 2]],
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "vertex 1 has a non-finite coordinate (NaN, 0, 0): b.ply"
        );
        let e = TriMesh::new("c", vec![Point3::origin(); 3], vec![[0, 1, 3]]).unwrap_err();
        assert!(e.to_string().contains("out of range"), "{e}");
        let e = TriMesh::new("d", vec![Point3::origin(); 3], vec![[0, 1, 2]]).unwrap_err();
        assert!(e.to_string().contains("zero area"), "{e}");
    }

    #[test]
    fn samples_are_deterministic_on_the_surface_and_area_weighted() {
        let m = square(0.0);
        let a = sample_surface(&m, 4000, 3);
        assert_eq!(a, sample_surface(&m, 4000, 3));
        assert_ne!(a, sample_surface(&m, 4000, 4));
        assert!(
            a.iter()
                .all(|p| p.z == 0.0 && (0.0..=1.0).contains(&p.x) && (0.0..=1.0).contains(&p.y))
        );
        // Triangle 0 (below the diagonal) holds half the area.
        let below = a.iter().filter(|p| p.y < p.x).count() as f64 / a.len() as f64;
        assert!((below - 0.5).abs() < 0.03, "{below}");
    }

    #[test]
    fn offset_planes_give_known_metrics() {
        let cfg = SurfaceEvalConfig {
            samples: 2000,
            ..Default::default()
        };
        let e = evaluate_surface(&square(0.03), &square(0.0), &cfg).unwrap();
        let m = e.metrics;
        assert!((m.acc - 0.03).abs() < 1e-12 && (m.comp - 0.03).abs() < 1e-12);
        assert_eq!((m.prec, m.recal, m.fscore), (1.0, 1.0, 1.0));
        assert_eq!((m.prec_1cm, m.recal_1cm), (0.0, 0.0));
        let same = evaluate_surface(&square(0.0), &square(0.0), &cfg)
            .unwrap()
            .metrics;
        // Samples lie on the other mesh: only rounding of the closest-point projection remains.
        assert!(same.acc < 1e-15 && same.comp < 1e-15, "{same:?}");
        assert_eq!(same.prec_1cm, 1.0);
    }
}
