//! Oriented 3D boxes and their exact intersection-over-union for arbitrary rotations.
//!
//! The intersection is computed by clipping box A (as six face polygons) against the six
//! half-spaces of box B with Sutherland-Hodgman, closing every cut with a cap polygon, and
//! summing tetrahedra from an interior point (divergence theorem). Work happens in B's frame,
//! where B's half-spaces are axis-aligned and cut points can be snapped onto the plane exactly.

use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};

use crate::error::GeomError;
use crate::se3::Se3;

/// An oriented box: centred at the object origin, axes along the object frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// Pose of the box (object frame) in the world.
    pub t_world_object: Se3,
    /// Full side lengths along the object x, y, z axes (m).
    pub size: Vector3<f64>,
}

/// Corner indices of the six faces; corner `i` has +x when bit 0 is set, +y for bit 1, +z for bit 2.
const FACES: [[usize; 4]; 6] = [
    [0, 2, 6, 4],
    [1, 3, 7, 5],
    [0, 1, 5, 4],
    [2, 3, 7, 6],
    [0, 1, 3, 2],
    [4, 5, 7, 6],
];

impl Obb {
    /// Validates (finite pose and size, size >= 0) and builds a box.
    pub fn new(t_world_object: Se3, size: Vector3<f64>) -> Result<Self, GeomError> {
        let b = Self {
            t_world_object,
            size,
        };
        b.validate()?;
        Ok(b)
    }

    /// A box at `center` with side lengths `size`, rotated by `yaw` (rad) about the world z axis.
    pub fn from_center_size_yaw(center: Vector3<f64>, size: Vector3<f64>, yaw: f64) -> Self {
        Self {
            t_world_object: Se3::from_parts(
                Translation3::from(center),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            ),
            size,
        }
    }

    /// Checks that pose and size are finite and the size non-negative.
    pub fn validate(&self) -> Result<(), GeomError> {
        let t = self.t_world_object.translation.vector;
        let q = self.t_world_object.rotation.quaternion().coords;
        let checks = t
            .iter()
            .map(|&v| ("box translation", v))
            .chain(q.iter().map(|&v| ("box rotation", v)))
            .chain(self.size.iter().map(|&v| ("box size", v)));
        for (what, v) in checks {
            if !v.is_finite() {
                return Err(GeomError::NonFinite {
                    what: what.to_owned(),
                    value: v,
                });
            }
        }
        if self.size.iter().any(|&s| s < 0.0) {
            return Err(GeomError::NegativeBoxSize {
                size: [self.size.x, self.size.y, self.size.z],
            });
        }
        Ok(())
    }

    /// Box centre in the world.
    pub fn center(&self) -> Point3<f64> {
        Point3::from(self.t_world_object.translation.vector)
    }

    /// Volume (m^3).
    pub fn volume(&self) -> f64 {
        self.size.x * self.size.y * self.size.z
    }

    /// The eight corners in the world; corner `i` is at +x/2 when bit 0 of `i` is set (else -x/2),
    /// +y/2 for bit 1 and +z/2 for bit 2.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let local = local_corners(&(self.size * 0.5));
        local.map(|c| self.t_world_object.transform_point(&Point3::from(c)))
    }

    /// Whether a world point is inside the box or on its surface.
    pub fn contains(&self, p_world: &Point3<f64>) -> bool {
        let p = self.t_world_object.inverse_transform_point(p_world);
        let h = self.size * 0.5;
        (0..3).all(|a| p[a].abs() <= h[a])
    }
}

fn local_corners(h: &Vector3<f64>) -> [Vector3<f64>; 8] {
    std::array::from_fn(|i| {
        let s = |bit: usize| if i & (1 << bit) != 0 { 1.0 } else { -1.0 };
        Vector3::new(s(0) * h.x, s(1) * h.y, s(2) * h.z)
    })
}

/// A convex polyhedron as a list of planar convex face polygons (orientation not tracked).
type Polyhedron = Vec<Vec<Vector3<f64>>>;

/// Exact volume of the intersection of two boxes (m^3); 0 for an invalid box (see [`try_iou_3d`]).
pub fn intersection_volume(a: &Obb, b: &Obb) -> f64 {
    if a.validate().is_err() || b.validate().is_err() {
        return 0.0;
    }
    let (va, vb) = (a.volume(), b.volume());
    if va <= 0.0 || vb <= 0.0 {
        return 0.0;
    }
    // Bounding spheres: quick rejection.
    let (ha, hb) = (a.size * 0.5, b.size * 0.5);
    let d = (a.t_world_object.translation.vector - b.t_world_object.translation.vector).norm();
    if d > ha.norm() + hb.norm() {
        return 0.0;
    }
    // Tolerance for "on the plane": well above rounding of the relative pose, far below any size
    // that matters for IoU.
    let eps = 1e-10 * (a.size.max().max(b.size.max()) + d);
    let t_b_a = b.t_world_object.inverse() * a.t_world_object;
    let a_in_b = local_corners(&ha).map(|c| t_b_a.transform_point(&Point3::from(c)).coords);
    if inside_box(&a_in_b, &hb, eps) {
        return va;
    }
    let t_a_b = t_b_a.inverse();
    let b_in_a = local_corners(&hb).map(|c| t_a_b.transform_point(&Point3::from(c)).coords);
    if inside_box(&b_in_a, &ha, eps) {
        return vb;
    }
    let mut poly: Polyhedron = FACES
        .iter()
        .map(|f| f.iter().map(|&i| a_in_b[i]).collect())
        .collect();
    for axis in 0..3 {
        for sign in [1.0, -1.0] {
            match clip_by_plane(poly, axis, sign, hb[axis], eps) {
                Some(p) => poly = p,
                None => return 0.0,
            }
        }
    }
    polyhedron_volume(&poly).clamp(0.0, va.min(vb))
}

fn inside_box(points: &[Vector3<f64>], h: &Vector3<f64>, eps: f64) -> bool {
    points
        .iter()
        .all(|p| (0..3).all(|a| p[a].abs() <= h[a] + eps))
}

/// Clips a convex polyhedron by the half-space sign * p[axis] <= h and closes the cut with a cap.
/// Returns None when (at most a sliver of thickness eps of) the polyhedron remains.
fn clip_by_plane(poly: Polyhedron, axis: usize, sign: f64, h: f64, eps: f64) -> Option<Polyhedron> {
    let dist = |p: &Vector3<f64>| sign * p[axis] - h;
    let any_outside = poly.iter().flatten().any(|p| dist(p) > eps);
    let any_inside = poly.iter().flatten().any(|p| dist(p) < -eps);
    if !any_outside {
        return Some(poly);
    }
    if !any_inside {
        return None;
    }
    let mut out: Polyhedron = Vec::with_capacity(poly.len() + 1);
    let mut cap: Vec<Vector3<f64>> = Vec::new();
    for face in &poly {
        let n = face.len();
        let mut clipped = Vec::with_capacity(n + 2);
        for i in 0..n {
            let (p, q) = (face[i], face[(i + 1) % n]);
            let (dp, dq) = (dist(&p), dist(&q));
            if dp <= eps {
                clipped.push(p);
                if dp >= -eps {
                    cap.push(p);
                }
            }
            if (dp < -eps && dq > eps) || (dp > eps && dq < -eps) {
                // Interpolate from the inside end so both faces sharing the edge get the same bits.
                let (inside, outside, di, d_o) = if dp < 0.0 {
                    (p, q, dp, dq)
                } else {
                    (q, p, dq, dp)
                };
                let mut x = inside + (outside - inside) * (di / (di - d_o));
                x[axis] = sign * h;
                clipped.push(x);
                cap.push(x);
            }
        }
        if clipped.len() >= 3 {
            out.push(clipped);
        }
    }
    if let Some(c) = cap_polygon(cap, axis, eps) {
        out.push(c);
    }
    Some(out)
}

/// Orders the (convex) set of points on an axis-aligned plane into a polygon; None if degenerate.
fn cap_polygon(mut pts: Vec<Vector3<f64>>, axis: usize, eps: f64) -> Option<Vec<Vector3<f64>>> {
    let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
    let mut unique: Vec<Vector3<f64>> = Vec::with_capacity(pts.len() / 2 + 1);
    for p in pts.drain(..) {
        if !unique
            .iter()
            .any(|q| (p[u] - q[u]).abs() <= eps && (p[v] - q[v]).abs() <= eps)
        {
            unique.push(p);
        }
    }
    if unique.len() < 3 {
        return None;
    }
    let n = unique.len() as f64;
    let cu = unique.iter().map(|p| p[u]).sum::<f64>() / n;
    let cv = unique.iter().map(|p| p[v]).sum::<f64>() / n;
    let mut keyed: Vec<(f64, Vector3<f64>)> = unique
        .into_iter()
        .map(|p| ((p[v] - cv).atan2(p[u] - cu), p))
        .collect();
    keyed.sort_by(|a, b| a.0.total_cmp(&b.0));
    Some(keyed.into_iter().map(|(_, p)| p).collect())
}

/// Volume of a convex polyhedron: tetrahedra from the vertex mean (an interior point) to a fan of
/// every face; with the apex inside, each face contributes |its signed sum|, so face orientation
/// does not matter.
fn polyhedron_volume(poly: &Polyhedron) -> f64 {
    let count = poly.iter().map(Vec::len).sum::<usize>();
    if count == 0 {
        return 0.0;
    }
    let o = poly.iter().flatten().sum::<Vector3<f64>>() / count as f64;
    let mut six_v = 0.0;
    for face in poly {
        let base = face[0] - o;
        let mut s = 0.0;
        for w in face[1..].windows(2) {
            s += base.dot(&(w[0] - o).cross(&(w[1] - o)));
        }
        six_v += s.abs();
    }
    six_v / 6.0
}

/// Exact 3D IoU of two oriented boxes, any rotation; 0 for an invalid box (non-finite or negative
/// size) and for zero-volume boxes. Identical boxes give exactly 1.
pub fn iou_3d(a: &Obb, b: &Obb) -> f64 {
    try_iou_3d(a, b).unwrap_or(0.0)
}

/// [`iou_3d`] that reports an invalid box (non-finite pose or size, negative size) as an error.
pub fn try_iou_3d(a: &Obb, b: &Obb) -> Result<f64, GeomError> {
    a.validate()?;
    b.validate()?;
    let inter = intersection_volume(a, b);
    let union = a.volume() + b.volume() - inter;
    if inter <= 0.0 || union <= 0.0 {
        return Ok(0.0);
    }
    Ok((inter / union).clamp(0.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Unit;
    use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, SQRT_2};

    fn unit_cube_at(c: [f64; 3]) -> Obb {
        Obb::from_center_size_yaw(Vector3::from(c), Vector3::repeat(1.0), 0.0)
    }

    fn posed(center: Vector3<f64>, rot: UnitQuaternion<f64>, size: Vector3<f64>) -> Obb {
        Obb::new(Se3::from_parts(Translation3::from(center), rot), size).unwrap()
    }

    /// A tilt about a non-axis direction, used to check invariance of the closed forms.
    fn tilt() -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 2.0, 3.0)), 1.0)
    }

    #[test]
    fn identical_boxes_give_one() {
        let a = posed(
            Vector3::new(3.0, -1.0, 2.0),
            tilt(),
            Vector3::new(0.3, 1.2, 2.5),
        );
        assert_eq!(iou_3d(&a, &a), 1.0);
        let b = unit_cube_at([0.0; 3]);
        assert_eq!(iou_3d(&b, &b), 1.0);
        // Same box, pose recomputed through a round trip: within 1e-9.
        let c = Obb {
            t_world_object: a.t_world_object.inverse().inverse(),
            ..a
        };
        assert!((iou_3d(&a, &c) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn disjoint_and_touching_give_zero() {
        let a = unit_cube_at([0.0; 3]);
        assert_eq!(iou_3d(&a, &unit_cube_at([5.0, 0.0, 0.0])), 0.0);
        // Passes the bounding-sphere test but is disjoint.
        assert_eq!(iou_3d(&a, &unit_cube_at([1.2, 1.2, 0.0])), 0.0);
        // Sharing a face, an edge, a corner.
        assert_eq!(iou_3d(&a, &unit_cube_at([1.0, 0.0, 0.0])), 0.0);
        assert_eq!(iou_3d(&a, &unit_cube_at([1.0, 1.0, 0.0])), 0.0);
        assert_eq!(iou_3d(&a, &unit_cube_at([1.0, -1.0, 1.0])), 0.0);
        // Touching after a common tilt (rounding in the poses).
        let t = tilt();
        let b1 = posed(Vector3::new(0.2, 0.3, 0.4), t, Vector3::repeat(1.0));
        let b2 = posed(
            Vector3::new(0.2, 0.3, 0.4) + t * Vector3::new(1.0, 0.0, 0.0),
            t,
            Vector3::repeat(1.0),
        );
        assert!(iou_3d(&b1, &b2) < 1e-9);
    }

    #[test]
    fn half_overlap_is_one_third() {
        // Intersection 0.5, union 1.5.
        let a = unit_cube_at([0.0; 3]);
        let b = unit_cube_at([0.5, 0.0, 0.0]);
        assert!((iou_3d(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
        // Coplanar side faces with a partial overlap along z.
        let c = unit_cube_at([0.0, 0.0, 0.5]);
        assert!((iou_3d(&a, &c) - 1.0 / 3.0).abs() < 1e-12);
        // The same under a common tilt.
        let t = tilt();
        let p = Vector3::new(-1.0, 2.0, 0.5);
        let ta = posed(p, t, Vector3::repeat(1.0));
        let tb = posed(p + t * Vector3::new(0.5, 0.0, 0.0), t, Vector3::repeat(1.0));
        assert!((iou_3d(&ta, &tb) - 1.0 / 3.0).abs() < 1e-9);
        // Quarter overlap in two axes: intersection 0.25, union 1.75.
        let d = unit_cube_at([0.5, 0.5, 0.0]);
        assert!((iou_3d(&a, &d) - 0.25 / 1.75).abs() < 1e-12);
    }

    #[test]
    fn yaw_45_is_regular_octagon_prism() {
        // A unit square and the same square rotated 45 deg about its centre meet in a regular
        // octagon of apothem 1/2: area 8 * (1/2)^2 * tan(pi/8) = 2 (sqrt2 - 1). Height 1, so
        // IoU = 2(sqrt2-1) / (2 - 2(sqrt2-1)) = 1/sqrt2.
        let inter = 2.0 * (SQRT_2 - 1.0);
        let expect = inter / (2.0 - inter);
        assert!((expect - 1.0 / SQRT_2).abs() < 1e-15);
        let a = unit_cube_at([0.0; 3]);
        let b = Obb::from_center_size_yaw(Vector3::zeros(), Vector3::repeat(1.0), FRAC_PI_4);
        assert!((intersection_volume(&a, &b) - inter).abs() < 1e-12);
        assert!((iou_3d(&a, &b) - expect).abs() < 1e-12);
        assert!((iou_3d(&b, &a) - expect).abs() < 1e-12);
    }

    #[test]
    fn nested_boxes_give_volume_ratio() {
        let big = posed(
            Vector3::new(1.0, 1.0, 1.0),
            tilt(),
            Vector3::new(2.0, 3.0, 4.0),
        );
        let rot = tilt() * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3);
        let small = posed(
            Vector3::new(1.1, 0.9, 1.0),
            rot,
            Vector3::new(0.5, 0.4, 0.3),
        );
        let expect = 0.5 * 0.4 * 0.3 / 24.0;
        assert!((iou_3d(&big, &small) - expect).abs() < 1e-12);
        assert!((iou_3d(&small, &big) - expect).abs() < 1e-12);
    }

    #[test]
    fn tilted_boxes() {
        // 90 deg about x swaps the y and z extents: identical to the box with permuted size.
        let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2);
        let a = posed(Vector3::new(0.5, 0.5, 0.5), rx, Vector3::new(1.0, 2.0, 3.0));
        let b = posed(
            Vector3::new(0.5, 0.5, 0.5),
            UnitQuaternion::identity(),
            Vector3::new(1.0, 3.0, 2.0),
        );
        assert!((iou_3d(&a, &b) - 1.0).abs() < 1e-9);
        // Cube vs the cube rotated 45 deg about x, both then tilted by a common rotation: the
        // octagon prism again, IoU 1/sqrt2.
        let t = tilt();
        let c = posed(Vector3::new(2.0, 0.0, -1.0), t, Vector3::repeat(1.0));
        let d = posed(
            Vector3::new(2.0, 0.0, -1.0),
            t * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_4),
            Vector3::repeat(1.0),
        );
        assert!((iou_3d(&c, &d) - 1.0 / SQRT_2).abs() < 1e-9);
        // A 0.2 x 0.2 x 4 rod tilted by alpha = 30 deg about x through a unit cube: it crosses the
        // slab |z| <= 1/2 entirely through the top and bottom faces (0.5 tan a + 0.1 / cos a =
        // 0.404 < 0.5), so the intersection is height 1 times the horizontal cross-section
        // 0.2 * 0.2 / cos a.
        let alpha = 30f64.to_radians();
        let rod = posed(
            Vector3::zeros(),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha),
            Vector3::new(0.2, 0.2, 4.0),
        );
        let inter = 0.04 / alpha.cos();
        let cube = unit_cube_at([0.0; 3]);
        assert!((intersection_volume(&cube, &rod) - inter).abs() < 1e-12);
        assert!((iou_3d(&rod, &cube) - inter / (1.0 + 0.16 - inter)).abs() < 1e-12);
    }

    #[test]
    fn degenerate_boxes() {
        let a = unit_cube_at([0.0; 3]);
        let flat = Obb::from_center_size_yaw(Vector3::zeros(), Vector3::new(1.0, 1.0, 0.0), 0.3);
        assert_eq!(iou_3d(&a, &flat), 0.0);
        assert_eq!(iou_3d(&flat, &flat), 0.0);
        let nan =
            Obb::from_center_size_yaw(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::repeat(1.0), 0.0);
        assert_eq!(iou_3d(&a, &nan), 0.0);
        let e = try_iou_3d(&a, &nan).unwrap_err();
        assert!(e.to_string().contains("box translation"), "{e}");
        let neg = Obb::from_center_size_yaw(Vector3::zeros(), Vector3::new(1.0, -1.0, 1.0), 0.0);
        assert!(matches!(
            try_iou_3d(&neg, &a),
            Err(GeomError::NegativeBoxSize { .. })
        ));
        assert!(Obb::new(Se3::identity(), Vector3::new(f64::INFINITY, 1.0, 1.0)).is_err());
    }

    #[test]
    fn corners_contains_volume() {
        let b = Obb::from_center_size_yaw(
            Vector3::new(1.0, 2.0, 3.0),
            Vector3::new(2.0, 4.0, 6.0),
            FRAC_PI_2,
        );
        assert_eq!(b.volume(), 48.0);
        let c = b.corners();
        // Corner 0 is (-1, -2, -3) locally; yaw 90 deg maps local (x, y) to world (-y, x).
        assert!((c[0].coords - Vector3::new(1.0 + 2.0, 2.0 - 1.0, 0.0)).norm() < 1e-12);
        assert!((c[7].coords - Vector3::new(1.0 - 2.0, 2.0 + 1.0, 6.0)).norm() < 1e-12);
        for p in &c {
            assert!((p - b.center()).norm() - (1.0f64 + 4.0 + 9.0).sqrt() < 1e-12);
        }
        assert!(b.contains(&Point3::new(1.0, 2.0, 3.0)));
        assert!(b.contains(&Point3::new(2.9, 2.0, 3.0)));
        assert!(!b.contains(&Point3::new(1.0, 3.5, 3.0)));
        assert!(!b.contains(&Point3::new(f64::NAN, 2.0, 3.0)));
    }

    #[test]
    fn coplanar_faces_under_a_common_tilt() {
        // Same rotation for both boxes: the intersection is the axis-aligned overlap in the
        // shared frame. Offsets on a 0.25 grid make many faces coincide or touch exactly.
        let t = tilt();
        let overlap = |c: f64, ha: f64, hb: f64| ((ha).min(c + hb) - (-ha).max(c - hb)).max(0.0);
        let steps = [
            -1.5, -1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0, 1.5,
        ];
        let (sa, sb) = (Vector3::new(1.0, 2.0, 1.5), Vector3::new(0.5, 1.0, 1.5));
        let origin = Vector3::new(0.3, -0.2, 1.0);
        let a = posed(origin, t, sa);
        for &x in &steps {
            for &y in &steps {
                for &z in &steps {
                    let off = Vector3::new(x, y, z);
                    let b = posed(origin + t * off, t, sb);
                    let inter =
                        overlap(x, 0.5, 0.25) * overlap(y, 1.0, 0.5) * overlap(z, 0.75, 0.75);
                    let expect = inter / (a.volume() + b.volume() - inter);
                    let got = iou_3d(&a, &b);
                    assert!(
                        (got - expect).abs() < 1e-9,
                        "offset {off:?}: {got} vs {expect}"
                    );
                }
            }
        }
    }
}
