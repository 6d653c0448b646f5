//! Display simplification of a block's surface: greedy half-edge collapses bounded by the quadric
//! error of the original surface (Garland and Heckbert's quadrics, the vertex kept where it is).
//!
//! A collapse moves a vertex onto a neighbour only if the summed squared distance of the kept
//! vertex to the original planes around both stays under `max_error_m`², the neighbourhood stays
//! a manifold (the link condition), and no triangle flips or degenerates. Vertices the caller
//! locks (a block's face vertices, which the neighbouring block shares, and open borders) never
//! move, so simplified blocks still meet their neighbours without cracks. Flat regions lose the
//! marching-cubes density; curved ones keep what the bound needs.

/// Symmetric 4x4 quadric as its 10 upper-triangle entries.
#[derive(Debug, Clone, Copy, Default)]
struct Quadric([f64; 10]);

impl Quadric {
    fn plane(n: [f64; 3], d: f64) -> Self {
        let [a, b, c] = n;
        Self([
            a * a,
            a * b,
            a * c,
            a * d,
            b * b,
            b * c,
            b * d,
            c * c,
            c * d,
            d * d,
        ])
    }

    fn add(&mut self, o: &Quadric) {
        for (x, y) in self.0.iter_mut().zip(o.0) {
            *x += y;
        }
    }

    /// p^T Q p for p = (x, y, z, 1).
    fn error(&self, p: [f64; 3]) -> f64 {
        let q = &self.0;
        let [x, y, z] = p;
        q[0] * x * x
            + 2.0 * q[1] * x * y
            + 2.0 * q[2] * x * z
            + 2.0 * q[3] * x
            + q[4] * y * y
            + 2.0 * q[5] * y * z
            + 2.0 * q[6] * y
            + q[7] * z * z
            + 2.0 * q[8] * z
            + q[9]
    }
}

fn f64v(p: [f32; 3]) -> [f64; 3] {
    p.map(f64::from)
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Twice the area vector of a triangle.
fn area_vector(p: &[[f64; 3]], t: [u32; 3]) -> [f64; 3] {
    let [a, b, c] = t.map(|i| p[i as usize]);
    cross(sub(b, a), sub(c, a))
}

/// Smallest cosine between a triangle's normal before and after a collapse.
const MIN_NORMAL_COS: f64 = 0.3;

/// Simplifies `triangles` over `vertices`; `locked[v]` vertices never move. Returns the kept
/// vertices (a subset, in their original order) and the triangles over them.
pub(crate) fn simplify(
    vertices: &[[f32; 3]],
    triangles: &[[u32; 3]],
    locked: &[bool],
    max_error_m: f64,
) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let nv = vertices.len();
    let p: Vec<[f64; 3]> = vertices.iter().map(|v| f64v(*v)).collect();
    let mut tris: Vec<[u32; 3]> = triangles.to_vec();
    let mut alive = vec![true; tris.len()];
    let mut quadric = vec![Quadric::default(); nv];
    let mut around: Vec<Vec<u32>> = vec![Vec::new(); nv];
    for (ti, t) in tris.iter().enumerate() {
        let n = area_vector(&p, *t);
        let len = dot(n, n).sqrt();
        for &v in t {
            around[v as usize].push(ti as u32);
        }
        if len > 0.0 {
            let n = n.map(|x| x / len);
            let q = Quadric::plane(n, -dot(n, p[t[0] as usize]));
            for &v in t {
                quadric[v as usize].add(&q);
            }
        }
    }
    let bound = max_error_m * max_error_m;
    let mut removed = vec![false; nv];
    loop {
        // Candidate collapses u -> v over the current edges, cheapest first.
        let mut cand: Vec<(f64, u32, u32)> = Vec::new();
        for (ti, t) in tris.iter().enumerate() {
            if !alive[ti] {
                continue;
            }
            for k in 0..3 {
                let (u, v) = (t[k], t[(k + 1) % 3]);
                for (a, b) in [(u, v), (v, u)] {
                    if locked[a as usize] {
                        continue;
                    }
                    let mut q = quadric[a as usize];
                    q.add(&quadric[b as usize]);
                    let e = q.error(p[b as usize]);
                    if e <= bound {
                        cand.push((e, a, b));
                    }
                }
            }
        }
        if cand.is_empty() {
            break;
        }
        cand.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));
        let mut touched = vec![false; nv];
        let mut collapsed = 0usize;
        for (_, u, v) in cand {
            let (ui, vi) = (u as usize, v as usize);
            if touched[ui] || touched[vi] || removed[ui] || removed[vi] {
                continue;
            }
            if !can_collapse(&p, &tris, &alive, &around, u, v) {
                continue;
            }
            // Collapse: triangles with both die, the others take v for u.
            let mut moved = Vec::new();
            for &ti in &around[ui] {
                let t = &mut tris[ti as usize];
                if !alive[ti as usize] {
                    continue;
                }
                if t.contains(&v) {
                    alive[ti as usize] = false;
                } else {
                    for x in t.iter_mut() {
                        if *x == u {
                            *x = v;
                        }
                    }
                    moved.push(ti);
                }
            }
            around[vi].extend(moved);
            around[vi].retain(|&ti| alive[ti as usize]);
            around[ui].clear();
            let qu = quadric[ui];
            quadric[vi].add(&qu);
            removed[ui] = true;
            // Neighbours of both wait for the next pass (their candidates are stale).
            for &ti in &around[vi] {
                for &x in &tris[ti as usize] {
                    touched[x as usize] = true;
                }
            }
            touched[ui] = true;
            collapsed += 1;
        }
        if collapsed == 0 {
            break;
        }
    }
    // Compact: the vertices still used, in their original order.
    let mut index = vec![u32::MAX; nv];
    for (t, _) in tris.iter().zip(&alive).filter(|(_, a)| **a) {
        for &x in t {
            index[x as usize] = 0;
        }
    }
    let mut kept = Vec::new();
    for (x, slot) in index.iter_mut().enumerate() {
        if *slot == 0 {
            *slot = kept.len() as u32;
            kept.push(vertices[x]);
        }
    }
    let kept_tris = tris
        .iter()
        .zip(&alive)
        .filter(|(_, a)| **a)
        .map(|(t, _)| t.map(|x| index[x as usize]))
        .collect();
    (kept, kept_tris)
}

/// Whether moving `u` onto `v` keeps a manifold without flipped or degenerate triangles.
fn can_collapse(
    p: &[[f64; 3]],
    tris: &[[u32; 3]],
    alive: &[bool],
    around: &[Vec<u32>],
    u: u32,
    v: u32,
) -> bool {
    let live = |x: u32| {
        around[x as usize]
            .iter()
            .copied()
            .filter(|&ti| alive[ti as usize])
    };
    // Third corners of the triangles on edge uv, and the neighbours of u and of v.
    let mut opposite = Vec::new();
    let mut nu = Vec::new();
    for ti in live(u) {
        let t = tris[ti as usize];
        if t.contains(&v) {
            opposite.extend(t.iter().copied().filter(|&x| x != u && x != v));
        }
        nu.extend(t.iter().copied().filter(|&x| x != u));
    }
    if opposite.is_empty() || opposite.len() > 2 {
        return false;
    }
    let mut nv_ = Vec::new();
    for ti in live(v) {
        nv_.extend(tris[ti as usize].iter().copied().filter(|&x| x != v));
    }
    nu.sort_unstable();
    nu.dedup();
    nv_.sort_unstable();
    nv_.dedup();
    let common = nu
        .iter()
        .filter(|x| **x != v && nv_.binary_search(x).is_ok())
        .count();
    if common != opposite.len() {
        return false;
    }
    for ti in live(u) {
        let t = tris[ti as usize];
        if t.contains(&v) {
            continue;
        }
        let before = area_vector(p, t);
        let after = area_vector(p, t.map(|x| if x == u { v } else { x }));
        let (lb, la) = (dot(before, before).sqrt(), dot(after, after).sqrt());
        if la <= 1e-12 || lb <= 1e-12 || dot(before, after) < MIN_NORMAL_COS * lb * la {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat n x n grid of quads in z = 0, its border locked.
    fn plane(n: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>, Vec<bool>) {
        let mut v = Vec::new();
        let mut locked = Vec::new();
        for y in 0..=n {
            for x in 0..=n {
                v.push([x as f32 * 0.04, y as f32 * 0.04, 0.0]);
                locked.push(x == 0 || y == 0 || x == n || y == n);
            }
        }
        let id = |x: usize, y: usize| (y * (n + 1) + x) as u32;
        let mut t = Vec::new();
        for y in 0..n {
            for x in 0..n {
                t.push([id(x, y), id(x + 1, y), id(x + 1, y + 1)]);
                t.push([id(x, y), id(x + 1, y + 1), id(x, y + 1)]);
            }
        }
        (v, t, locked)
    }

    fn area(v: &[[f32; 3]], t: &[[u32; 3]]) -> f64 {
        let p: Vec<[f64; 3]> = v.iter().map(|x| f64v(*x)).collect();
        t.iter()
            .map(|t| {
                let a = area_vector(&p, *t);
                0.5 * dot(a, a).sqrt()
            })
            .sum()
    }

    #[test]
    fn a_plane_keeps_only_its_border() {
        let (v, t, locked) = plane(8);
        let (sv, st) = simplify(&v, &t, &locked, 0.002);
        assert_eq!(
            sv.len(),
            32,
            "the 32 border vertices stay, the 49 inside go"
        );
        assert!(
            st.len() < t.len() / 3,
            "{} of {} triangles",
            st.len(),
            t.len()
        );
        assert!((area(&sv, &st) - area(&v, &t)).abs() < 1e-9);
        // Every triangle still faces up and every locked vertex is there.
        let p: Vec<[f64; 3]> = sv.iter().map(|x| f64v(*x)).collect();
        assert!(st.iter().all(|t| area_vector(&p, *t)[2] > 0.0));
        for (x, l) in v.iter().zip(&locked) {
            if *l {
                assert!(sv.contains(x));
            }
        }
    }

    #[test]
    fn curvature_over_the_bound_stays() {
        let (mut v, t, locked) = plane(8);
        // A bump of 3 cm in the middle.
        for p in v.iter_mut() {
            let (dx, dy) = (p[0] - 0.16, p[1] - 0.16);
            p[2] = 0.03 * (-(dx * dx + dy * dy) / 0.004).exp();
        }
        let (loose, _) = simplify(&v, &t, &locked, 0.05);
        let (tight, _) = simplify(&v, &t, &locked, 0.001);
        assert!(
            tight.len() > loose.len() + 4,
            "{} vs {}",
            tight.len(),
            loose.len()
        );
        // A zero bound changes nothing on a curved surface.
        let (same_v, same_t) = simplify(&v, &t, &locked, 0.0);
        assert_eq!((same_v.len(), same_t.len()), (v.len(), t.len()));
    }
}
