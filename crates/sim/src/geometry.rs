//! Scene geometry for ray casting: oriented boxes (every wall piece, floor, ceiling and furniture
//! part is one) and a bounding-volume hierarchy over them.
//!
//! A ray is intersected with a box by the slab test in the box's own frame; the BVH holds the
//! boxes' world-axis-aligned bounds. Everything here is f32 (the hot path); poses stay f64 in
//! [`BoxPrim`].

use egovox_geom::{Obb, Se3};
use nalgebra::{Point3, Vector3};

use crate::texture::Material;

/// What a box is part of.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurfaceKind {
    /// A wall piece (also door jambs and lintels).
    Wall,
    /// A room's floor slab.
    Floor,
    /// A room's ceiling slab.
    Ceiling,
    /// A part of an object instance.
    Object,
}

/// One oriented box of the scene with its material and labels.
#[derive(Debug, Clone)]
pub struct BoxPrim {
    /// Pose of the box frame (centred) in the world.
    pub t_world_box: Se3,
    /// Half side lengths along the box axes (m).
    pub half: Vector3<f64>,
    /// Surface material.
    pub material: Material,
    /// Instance id written to the instance masks (0 = structure).
    pub instance: u16,
    /// Structure or object part.
    pub kind: SurfaceKind,
}

/// Corner `i` has +x when bit 0 is set, +y for bit 1, +z for bit 2.
fn corner_sign(i: usize) -> Vector3<f64> {
    Vector3::new(
        if i & 1 == 0 { -1.0 } else { 1.0 },
        if i & 2 == 0 { -1.0 } else { 1.0 },
        if i & 4 == 0 { -1.0 } else { 1.0 },
    )
}

/// Outward-wound triangles of a box over the corner numbering of [`BoxPrim::corners`].
pub const BOX_TRIANGLES: [[u32; 3]; 12] = [
    [0, 4, 6],
    [0, 6, 2],
    [1, 3, 7],
    [1, 7, 5],
    [0, 1, 5],
    [0, 5, 4],
    [2, 6, 7],
    [2, 7, 3],
    [0, 2, 3],
    [0, 3, 1],
    [4, 5, 7],
    [4, 7, 6],
];

impl BoxPrim {
    /// The eight world corners (see [`BOX_TRIANGLES`] for the numbering).
    pub fn corners(&self) -> [Point3<f64>; 8] {
        std::array::from_fn(|i| {
            self.t_world_box * Point3::from(corner_sign(i).component_mul(&self.half))
        })
    }

    /// The box as an [`Obb`].
    pub fn obb(&self) -> Obb {
        Obb {
            t_world_object: self.t_world_box,
            size: self.half * 2.0,
        }
    }

    /// Area of the six faces (m^2).
    pub fn surface_area(&self) -> f64 {
        let s = self.half * 2.0;
        2.0 * (s.x * s.y + s.y * s.z + s.x * s.z)
    }

    /// The f32 form used by the ray caster.
    pub fn fast(&self) -> FastBox {
        let r = self.t_world_box.rotation.to_rotation_matrix();
        let m = r.matrix();
        let c = self.t_world_box.translation.vector;
        FastBox {
            c: [c.x as f32, c.y as f32, c.z as f32],
            // Rows = box axes in world: local = rows * (p - c).
            rows: std::array::from_fn(|k| [m[(0, k)] as f32, m[(1, k)] as f32, m[(2, k)] as f32]),
            h: [self.half.x as f32, self.half.y as f32, self.half.z as f32],
        }
    }
}

/// A box in f32: centre, axes (rows) and half sizes.
#[derive(Debug, Clone, Copy)]
pub struct FastBox {
    /// Centre in world.
    pub c: [f32; 3],
    /// Box axes in world coordinates, one per row.
    pub rows: [[f32; 3]; 3],
    /// Half side lengths.
    pub h: [f32; 3],
}

#[inline]
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl FastBox {
    /// World-axis-aligned bounds (min, max).
    pub fn aabb(&self) -> ([f32; 3], [f32; 3]) {
        let mut lo = [0f32; 3];
        let mut hi = [0f32; 3];
        for a in 0..3 {
            let ext: f32 = (0..3).map(|k| (self.rows[k][a] * self.h[k]).abs()).sum();
            lo[a] = self.c[a] - ext;
            hi[a] = self.c[a] + ext;
        }
        (lo, hi)
    }

    /// Nearest entry of the ray `o + t d` with `t_min < t < t_max`: (t, face, local hit point).
    ///
    /// Face index = 2 * axis + (1 if the +axis face). A ray starting inside the box does not hit it.
    #[inline]
    pub fn intersect(
        &self,
        o: [f32; 3],
        d: [f32; 3],
        t_min: f32,
        t_max: f32,
    ) -> Option<(f32, u8, [f32; 3])> {
        let rel = [o[0] - self.c[0], o[1] - self.c[1], o[2] - self.c[2]];
        let lo = [
            dot(self.rows[0], rel),
            dot(self.rows[1], rel),
            dot(self.rows[2], rel),
        ];
        let ld = [
            dot(self.rows[0], d),
            dot(self.rows[1], d),
            dot(self.rows[2], d),
        ];
        let mut t_near = f32::NEG_INFINITY;
        let mut t_far = f32::INFINITY;
        let mut face = 0u8;
        for k in 0..3 {
            if ld[k].abs() < 1e-12 {
                if lo[k].abs() > self.h[k] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / ld[k];
            let ta = (-self.h[k] - lo[k]) * inv;
            let tb = (self.h[k] - lo[k]) * inv;
            let (tn, tf) = if ta < tb { (ta, tb) } else { (tb, ta) };
            if tn > t_near {
                t_near = tn;
                // Entering through the -axis face when moving along +axis.
                face = 2 * k as u8 + u8::from(ld[k] < 0.0);
            }
            if tf < t_far {
                t_far = tf;
            }
        }
        if t_near > t_far || t_near <= t_min || t_near >= t_max {
            return None;
        }
        let mut p = [
            lo[0] + ld[0] * t_near,
            lo[1] + ld[1] * t_near,
            lo[2] + ld[2] * t_near,
        ];
        let axis = usize::from(face / 2);
        p[axis] = if face % 2 == 1 {
            self.h[axis]
        } else {
            -self.h[axis]
        };
        Some((t_near, face, p))
    }
}

/// A ray hit: distance along the (unit) ray, box index, face and hit point in the box frame.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    /// Ray parameter (m for a unit direction).
    pub t: f32,
    /// Index into the scene's boxes.
    pub prim: u32,
    /// Face index (2 * axis + positive).
    pub face: u8,
    /// Hit point in the box frame.
    pub local: [f32; 3],
}

#[derive(Debug, Clone, Copy)]
struct Node {
    lo: [f32; 3],
    hi: [f32; 3],
    /// Leaf: first index into `order`; inner: index of the left child (right = left + 1).
    first: u32,
    /// Leaf: number of boxes (> 0); inner: 0.
    count: u32,
}

/// Bounding-volume hierarchy over boxes (median split on the widest centroid axis).
#[derive(Debug, Clone)]
pub struct Bvh {
    boxes: Vec<FastBox>,
    nodes: Vec<Node>,
    order: Vec<u32>,
}

const LEAF_SIZE: usize = 2;

impl Bvh {
    /// Builds the hierarchy; box `i` keeps index `i` in [`Hit::prim`].
    pub fn new(boxes: Vec<FastBox>) -> Self {
        let bounds: Vec<([f32; 3], [f32; 3])> = boxes.iter().map(FastBox::aabb).collect();
        let mut order: Vec<u32> = (0..boxes.len() as u32).collect();
        let mut nodes = vec![Node {
            lo: [0.0; 3],
            hi: [0.0; 3],
            first: 0,
            count: 0,
        }];
        if !boxes.is_empty() {
            build(&bounds, &mut order, 0, boxes.len(), 0, &mut nodes);
        }
        Self {
            boxes,
            nodes,
            order,
        }
    }

    /// The boxes, in the order given to [`Bvh::new`].
    pub fn boxes(&self) -> &[FastBox] {
        &self.boxes
    }

    /// Number of boxes.
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    /// Whether there are no boxes.
    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
    }

    /// Nearest hit of the ray `o + t d` (d unit) with `t_min < t < t_max`; ties go to the lower box index.
    pub fn intersect(&self, o: [f32; 3], d: [f32; 3], t_min: f32, t_max: f32) -> Option<Hit> {
        if self.boxes.is_empty() {
            return None;
        }
        let inv = [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]];
        let mut best: Option<Hit> = None;
        let mut best_t = t_max;
        // (node, entry distance): a node is skipped when a nearer hit was found after it was pushed.
        let mut stack = [(0u32, 0f32); 64];
        let mut sp = 0usize;
        let t0 = slab(&self.nodes[0], o, inv, best_t)?;
        stack[0] = (0, t0);
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let (ni, t_entry) = stack[sp];
            if t_entry > best_t {
                continue;
            }
            let node = &self.nodes[ni as usize];
            if node.count > 0 {
                let first = node.first as usize;
                for &bi in &self.order[first..first + node.count as usize] {
                    // Allow an equal t so that the lower index wins ties deterministically.
                    let limit = best_t + f32::EPSILON * best_t.max(1.0);
                    if let Some((t, face, local)) =
                        self.boxes[bi as usize].intersect(o, d, t_min, limit)
                    {
                        let better = match best {
                            None => true,
                            Some(b) => t < b.t || (t == b.t && bi < b.prim),
                        };
                        if better {
                            best_t = t;
                            best = Some(Hit {
                                t,
                                prim: bi,
                                face,
                                local,
                            });
                        }
                    }
                }
                continue;
            }
            let l = node.first;
            let tl = slab(&self.nodes[l as usize], o, inv, best_t);
            let tr = slab(&self.nodes[l as usize + 1], o, inv, best_t);
            match (tl, tr) {
                (Some(a), Some(b)) => {
                    // Push the farther child first so the nearer one is visited next.
                    if a <= b {
                        stack[sp] = (l + 1, b);
                        stack[sp + 1] = (l, a);
                    } else {
                        stack[sp] = (l, a);
                        stack[sp + 1] = (l + 1, b);
                    }
                    sp += 2;
                }
                (Some(a), None) => {
                    stack[sp] = (l, a);
                    sp += 1;
                }
                (None, Some(b)) => {
                    stack[sp] = (l + 1, b);
                    sp += 1;
                }
                (None, None) => {}
            }
        }
        best
    }
}

/// Entry distance of a ray into a node's bounds, if it enters before `t_max`.
#[inline]
fn slab(n: &Node, o: [f32; 3], inv: [f32; 3], t_max: f32) -> Option<f32> {
    let mut t0 = 0.0f32;
    let mut t1 = t_max * (1.0 + 4.0 * f32::EPSILON) + 1e-6;
    for a in 0..3 {
        let ta = (n.lo[a] - o[a]) * inv[a];
        let tb = (n.hi[a] - o[a]) * inv[a];
        let (lo, hi) = if ta < tb { (ta, tb) } else { (tb, ta) };
        // NaN (0 * inf) compares false and leaves the interval unchanged.
        if lo > t0 {
            t0 = lo;
        }
        if hi < t1 {
            t1 = hi;
        }
    }
    (t0 <= t1).then_some(t0)
}

fn build(
    bounds: &[([f32; 3], [f32; 3])],
    order: &mut [u32],
    start: usize,
    end: usize,
    node: usize,
    nodes: &mut Vec<Node>,
) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    let mut clo = [f32::INFINITY; 3];
    let mut chi = [f32::NEG_INFINITY; 3];
    for &i in &order[start..end] {
        let (a, b) = bounds[i as usize];
        for k in 0..3 {
            lo[k] = lo[k].min(a[k]);
            hi[k] = hi[k].max(b[k]);
            let c = 0.5 * (a[k] + b[k]);
            clo[k] = clo[k].min(c);
            chi[k] = chi[k].max(c);
        }
    }
    nodes[node].lo = lo;
    nodes[node].hi = hi;
    let n = end - start;
    if n <= LEAF_SIZE {
        nodes[node].first = start as u32;
        nodes[node].count = n as u32;
        return;
    }
    let axis = (0..3)
        .max_by(|&a, &b| (chi[a] - clo[a]).total_cmp(&(chi[b] - clo[b])))
        .unwrap_or(0);
    let centre = |i: u32| {
        let (a, b) = bounds[i as usize];
        a[axis] + b[axis]
    };
    order[start..end].sort_by(|&a, &b| centre(a).total_cmp(&centre(b)).then(a.cmp(&b)));
    let mid = start + n / 2;
    let left = nodes.len();
    let blank = Node {
        lo: [0.0; 3],
        hi: [0.0; 3],
        first: 0,
        count: 0,
    };
    nodes.push(blank);
    nodes.push(blank);
    nodes[node].first = left as u32;
    nodes[node].count = 0;
    build(bounds, order, start, mid, left, nodes);
    build(bounds, order, mid, end, left + 1, nodes);
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn boxed(c: [f64; 3], yaw: f64, half: [f64; 3]) -> FastBox {
        BoxPrim {
            t_world_box: Se3::from_parts(
                Translation3::new(c[0], c[1], c[2]),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            ),
            half: Vector3::new(half[0], half[1], half[2]),
            material: Material::Metal {
                color: [0.5; 3],
                seed: 0,
            },
            instance: 0,
            kind: SurfaceKind::Object,
        }
        .fast()
    }

    #[test]
    fn slab_test_hits_the_near_face() {
        let b = boxed([3.0, 0.0, 0.0], 0.0, [0.5, 1.0, 1.0]);
        let (t, face, p) = b.intersect([0.0; 3], [1.0, 0.0, 0.0], 0.0, 100.0).unwrap();
        assert!((t - 2.5).abs() < 1e-6);
        assert_eq!(face, 0);
        assert_eq!(p[0], -0.5);
        // Rotated 90 degrees: the box's y half-size (1.0) now lies along world x.
        let b = boxed(
            [3.0, 0.0, 0.0],
            std::f64::consts::FRAC_PI_2,
            [0.5, 1.0, 1.0],
        );
        let (t, face, _) = b.intersect([0.0; 3], [1.0, 0.0, 0.0], 0.0, 100.0).unwrap();
        assert!((t - 2.0).abs() < 1e-6);
        assert_eq!(face / 2, 1);
        assert!(
            b.intersect([0.0; 3], [-1.0, 0.0, 0.0], 0.0, 100.0)
                .is_none()
        );
    }

    #[test]
    fn bvh_agrees_with_brute_force() {
        let mut boxes = Vec::new();
        for i in 0..60 {
            let f = f64::from(i);
            boxes.push(boxed(
                [
                    (f * 1.7).sin() * 5.0,
                    (f * 0.9).cos() * 5.0,
                    (f * 0.3).sin(),
                ],
                f * 0.4,
                [0.2 + 0.01 * f, 0.3, 0.1 + 0.005 * f],
            ));
        }
        let bvh = Bvh::new(boxes.clone());
        for j in 0..2000 {
            let a = f64::from(j) * 0.0031;
            let b = f64::from(j) * 0.0007 - 0.7;
            let d = [
                (a.cos() * b.cos()) as f32,
                (a.sin() * b.cos()) as f32,
                b.sin() as f32,
            ];
            let o = [0.1, -0.2, 0.05];
            let brute = boxes
                .iter()
                .enumerate()
                .filter_map(|(i, bx)| bx.intersect(o, d, 0.0, 1e9).map(|h| (h.0, i)))
                .min_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
            let got = bvh
                .intersect(o, d, 0.0, 1e9)
                .map(|h| (h.t, h.prim as usize));
            assert_eq!(brute, got, "ray {j}");
        }
    }
}
