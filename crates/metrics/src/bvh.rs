//! Exact point-to-triangle-mesh distance through a bounding volume hierarchy: median split on
//! the longest centroid axis, small leaves, nearest-child-first descent pruned by AABB distance.
//! The closest point on each triangle is computed exactly (Ericson, Real-Time Collision
//! Detection, 5.1.5), so the result is the true Euclidean distance to the surface, unlike the
//! plane-or-nearest-vertex approximation of the released efm3d code.

use nalgebra::{Point3, Vector3};

use crate::surface::TriMesh;

/// Triangles per leaf: small enough that leaves are cheap, large enough to keep the tree short.
const LEAF_SIZE: usize = 4;

#[derive(Debug, Clone, Copy)]
struct Node {
    min: Point3<f64>,
    max: Point3<f64>,
    /// Leaf: first triangle in `tris`; inner: index of the left child.
    first: u32,
    /// Leaf: number of triangles (> 0); inner: 0, the right child follows at `right`.
    count: u32,
    /// Inner: index of the right child.
    right: u32,
}

/// The closest point of a mesh to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    /// The point on the surface.
    pub point: Point3<f64>,
    /// Its distance to the query (m).
    pub distance: f64,
    /// Index of its triangle in the mesh.
    pub triangle: usize,
}

/// A BVH over the triangles of a [`TriMesh`] for exact closest-point queries.
#[derive(Debug, Clone)]
pub struct TriangleBvh {
    nodes: Vec<Node>,
    /// Triangle corners in leaf order.
    tris: Vec<[Point3<f64>; 3]>,
    /// Mesh triangle index of each entry of `tris`.
    ids: Vec<u32>,
}

impl TriangleBvh {
    /// Builds the hierarchy (deterministic: the same mesh gives the same tree).
    pub fn build(mesh: &TriMesh) -> Self {
        let n = mesh.triangles().len();
        let mut ids: Vec<u32> = (0..n as u32).collect();
        let centroids: Vec<Point3<f64>> = (0..n)
            .map(|i| {
                let [a, b, c] = mesh.triangle(i);
                Point3::from((a.coords + b.coords + c.coords) / 3.0)
            })
            .collect();
        let mut nodes = Vec::with_capacity(2 * n / LEAF_SIZE + 1);
        if n > 0 {
            build_node(mesh, &centroids, &mut ids, 0, &mut nodes);
        }
        let tris = ids.iter().map(|&i| mesh.triangle(i as usize)).collect();
        Self { nodes, tris, ids }
    }

    /// The closest point of the mesh to `p`; `None` for a mesh without triangles.
    pub fn closest_point(&self, p: &Point3<f64>) -> Option<ClosestPoint> {
        if self.nodes.is_empty() {
            return None;
        }
        let mut best_d2 = f64::INFINITY;
        let mut best: Option<(Point3<f64>, usize)> = None;
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(ni) = stack.pop() {
            let node = &self.nodes[ni as usize];
            if aabb_dist2(node, p) >= best_d2 {
                continue;
            }
            if node.count > 0 {
                let start = node.first as usize;
                for k in start..start + node.count as usize {
                    let [a, b, c] = &self.tris[k];
                    let q = closest_point_on_triangle(p, a, b, c);
                    let d2 = (p - q).norm_squared();
                    if d2 < best_d2 {
                        best_d2 = d2;
                        best = Some((q, k));
                    }
                }
            } else {
                let (l, r) = (node.first, node.right);
                let dl = aabb_dist2(&self.nodes[l as usize], p);
                let dr = aabb_dist2(&self.nodes[r as usize], p);
                // Push the farther child first so the nearer one is searched first and the
                // bound tightens early.
                let (near, far, d_far) = if dl <= dr { (l, r, dr) } else { (r, l, dl) };
                if d_far < best_d2 {
                    stack.push(far);
                }
                stack.push(near);
            }
        }
        best.map(|(point, k)| ClosestPoint {
            point,
            distance: best_d2.sqrt(),
            triangle: self.ids[k] as usize,
        })
    }

    /// Distance from `p` to the mesh surface (m); infinite for a mesh without triangles.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.closest_point(p).map_or(f64::INFINITY, |c| c.distance)
    }
}

/// Builds the subtree over `ids[..]` (a window of the full id list starting at `offset`) and
/// returns its node index.
fn build_node(
    mesh: &TriMesh,
    centroids: &[Point3<f64>],
    ids: &mut [u32],
    offset: usize,
    nodes: &mut Vec<Node>,
) -> u32 {
    let mut min = Point3::from(Vector3::repeat(f64::INFINITY));
    let mut max = Point3::from(Vector3::repeat(f64::NEG_INFINITY));
    let mut cmin = min;
    let mut cmax = max;
    for &i in ids.iter() {
        for v in mesh.triangle(i as usize) {
            min = min.inf(&v);
            max = max.sup(&v);
        }
        let c = centroids[i as usize];
        cmin = cmin.inf(&c);
        cmax = cmax.sup(&c);
    }
    let index = nodes.len() as u32;
    nodes.push(Node {
        min,
        max,
        first: offset as u32,
        count: ids.len() as u32,
        right: 0,
    });
    let extent = cmax - cmin;
    let axis = extent.imax();
    // All centroids at one point: no split separates them, keep one (larger) leaf.
    if ids.len() <= LEAF_SIZE || extent[axis] <= 0.0 {
        return index;
    }
    let mid = ids.len() / 2;
    ids.select_nth_unstable_by(mid, |&a, &b| {
        centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
    });
    let (left_ids, right_ids) = ids.split_at_mut(mid);
    let left = build_node(mesh, centroids, left_ids, offset, nodes);
    let right = build_node(mesh, centroids, right_ids, offset + mid, nodes);
    let node = &mut nodes[index as usize];
    node.first = left;
    node.count = 0;
    node.right = right;
    index
}

fn aabb_dist2(node: &Node, p: &Point3<f64>) -> f64 {
    let mut d2 = 0.0;
    for a in 0..3 {
        let v = p[a];
        let d = if v < node.min[a] {
            node.min[a] - v
        } else if v > node.max[a] {
            v - node.max[a]
        } else {
            0.0
        };
        d2 += d * d;
    }
    d2
}

/// The point of triangle `abc` closest to `p` (Ericson's Voronoi-region walk). Degenerate
/// (zero-area) triangles fall back to the closest point on their three edges.
pub fn closest_point_on_triangle(
    p: &Point3<f64>,
    a: &Point3<f64>,
    b: &Point3<f64>,
    c: &Point3<f64>,
) -> Point3<f64> {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return *a;
    }
    let bp = p - b;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return *b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return a + ab * v;
    }
    let cp = p - c;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return *c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return a + ac * w;
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return b + (c - b) * w;
    }
    let sum = va + vb + vc;
    if sum <= 0.0 || !sum.is_finite() {
        return [(a, b), (b, c), (c, a)]
            .into_iter()
            .map(|(s, e)| closest_point_on_segment(p, s, e))
            .min_by(|x, y| (p - x).norm_squared().total_cmp(&(p - y).norm_squared()))
            .unwrap_or(*a);
    }
    let v = vb / sum;
    let w = vc / sum;
    a + ab * v + ac * w
}

fn closest_point_on_segment(p: &Point3<f64>, s: &Point3<f64>, e: &Point3<f64>) -> Point3<f64> {
    let d = e - s;
    let len2 = d.norm_squared();
    if len2 <= 0.0 {
        return *s;
    }
    let t = ((p - s).dot(&d) / len2).clamp(0.0, 1.0);
    s + d * t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(x: f64, y: f64, z: f64) -> Point3<f64> {
        Point3::new(x, y, z)
    }

    #[test]
    fn closest_point_regions() {
        let (a, b, c) = (pt(0.0, 0.0, 0.0), pt(1.0, 0.0, 0.0), pt(0.0, 1.0, 0.0));
        let near = |p, want: Point3<f64>| {
            let got = closest_point_on_triangle(&p, &a, &b, &c);
            assert!((got - want).norm() < 1e-15, "{got} vs {want}");
        };
        near(pt(0.2, 0.2, 3.0), pt(0.2, 0.2, 0.0)); // face
        near(pt(-1.0, -1.0, 0.0), a); // vertex a
        near(pt(2.0, -0.5, 0.0), b); // vertex b
        near(pt(-0.5, 2.0, 1.0), c); // vertex c
        near(pt(0.5, -1.0, 1.0), pt(0.5, 0.0, 0.0)); // edge ab
        near(pt(-1.0, 0.5, 0.0), pt(0.0, 0.5, 0.0)); // edge ac
        near(pt(1.0, 1.0, 0.0), pt(0.5, 0.5, 0.0)); // edge bc
        // Degenerate: three collinear points.
        let d = closest_point_on_triangle(&pt(0.5, 1.0, 0.0), &a, &b, &pt(2.0, 0.0, 0.0));
        assert!((d - pt(0.5, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn bvh_matches_brute_force() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut v = Vec::new();
        let mut t = Vec::new();
        for i in 0..300u32 {
            let o = pt(rng.random(), rng.random(), rng.random());
            for _ in 0..3 {
                v.push(o + Vector3::new(rng.random(), rng.random(), rng.random()) * 0.2);
            }
            t.push([3 * i, 3 * i + 1, 3 * i + 2]);
        }
        let mesh = TriMesh::new("soup", v, t).unwrap();
        let bvh = TriangleBvh::build(&mesh);
        for _ in 0..200 {
            let p = pt(rng.random(), rng.random(), rng.random()) * 1.5 - Vector3::repeat(0.25);
            let brute = (0..mesh.triangles().len())
                .map(|i| {
                    let [a, b, c] = mesh.triangle(i);
                    (p - closest_point_on_triangle(&p, &a, &b, &c)).norm()
                })
                .fold(f64::INFINITY, f64::min);
            assert_eq!(bvh.distance(&p), brute);
        }
    }
}
