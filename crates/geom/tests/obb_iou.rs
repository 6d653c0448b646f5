//! Exact 3D IoU against an independent Monte Carlo estimate on random oriented boxes.

use egovox_geom::{Obb, Se3, intersection_volume, iou_3d, se3_exp};
use nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

const PAIRS: usize = 200;
const SAMPLES: usize = 200_000;

/// Uniformly distributed rotation (Shoemake's subgroup algorithm).
fn random_rotation(rng: &mut ChaCha8Rng) -> UnitQuaternion<f64> {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    UnitQuaternion::from_quaternion(Quaternion::new(
        b * (tau * u3).cos(),
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
    ))
}

fn random_box(rng: &mut ChaCha8Rng, center_spread: f64) -> Obb {
    let size = Vector3::new(
        rng.random_range(0.2..2.0),
        rng.random_range(0.2..2.0),
        rng.random_range(0.2..2.0),
    );
    let mut coord = || {
        if center_spread > 0.0 {
            rng.random_range(-center_spread..center_spread)
        } else {
            0.0
        }
    };
    let c = Vector3::new(coord(), coord(), coord());
    Obb {
        t_world_object: Se3::from_parts(Translation3::from(c), random_rotation(rng)),
        size,
    }
}

/// Fraction of uniform samples of box `a` that fall in box `b`, with plain f64 arithmetic.
fn monte_carlo_fraction(a: &Obb, b: &Obb, rng: &mut ChaCha8Rng) -> f64 {
    let t_b_a = b.t_world_object.inverse() * a.t_world_object;
    let m = t_b_a.rotation.to_rotation_matrix().into_inner();
    let m: [[f64; 3]; 3] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]));
    let t = t_b_a.translation.vector;
    let ha = a.size * 0.5;
    let hb = b.size * 0.5;
    let mut hits = 0usize;
    for _ in 0..SAMPLES {
        // 21 random bits per coordinate from one u64 keeps the sampler cheap.
        let bits = rng.next_u64();
        let unit = |shift: u32| ((bits >> shift) & 0x1f_ffff) as f64 / f64::from(1u32 << 21);
        let p = [
            (2.0 * unit(0) - 1.0) * ha.x,
            (2.0 * unit(21) - 1.0) * ha.y,
            (2.0 * unit(42) - 1.0) * ha.z,
        ];
        let inside = (0..3).all(|r| {
            let q = m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + t[r];
            q.abs() <= hb[r]
        });
        hits += usize::from(inside);
    }
    hits as f64 / SAMPLES as f64
}

#[test]
fn obb_iou_matches_monte_carlo_on_random_pairs() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x0e90_0b0b);
    let (mut max_err, mut partial) = (0.0f64, 0);
    for pair in 0..PAIRS {
        let a = random_box(&mut rng, 0.0);
        let b = random_box(&mut rng, 0.5);
        let exact = iou_3d(&a, &b);
        // Sample the smaller box: lower variance of the estimate.
        let (s, o) = if a.volume() <= b.volume() {
            (&a, &b)
        } else {
            (&b, &a)
        };
        let inter = monte_carlo_fraction(s, o, &mut rng) * s.volume();
        let estimate = inter / (a.volume() + b.volume() - inter);
        let err = (exact - estimate).abs();
        assert!(
            err < 0.01,
            "pair {pair}: exact IoU {exact}, Monte Carlo {estimate}\n a {a:?}\n b {b:?}"
        );
        max_err = max_err.max(err);
        if exact > 0.05 && exact < 0.95 {
            partial += 1;
        }
    }
    eprintln!(
        "{PAIRS} random pairs, {partial} with 0.05 < IoU < 0.95, max |exact - MC| {max_err:.4}"
    );
    assert!(
        partial >= PAIRS / 2,
        "only {partial} pairs overlap partially: the test is too easy"
    );
}

#[test]
fn obb_iou_is_symmetric_and_rigidly_invariant() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let g = se3_exp(&Vector6::new(10.0, -20.0, 3.0, 0.7, -1.9, 0.4));
    for _ in 0..500 {
        let a = random_box(&mut rng, 0.0);
        let b = random_box(&mut rng, 1.2);
        let ab = iou_3d(&a, &b);
        assert!((0.0..=1.0).contains(&ab));
        assert!((ab - iou_3d(&b, &a)).abs() < 1e-9, "{a:?} {b:?}");
        let moved = |o: &Obb| Obb {
            t_world_object: g * o.t_world_object,
            size: o.size,
        };
        assert!((ab - iou_3d(&moved(&a), &moved(&b))).abs() < 1e-9);
        // The intersection never exceeds either box.
        let i = intersection_volume(&a, &b);
        assert!(i <= a.volume().min(b.volume()) + 1e-12);
    }
}

#[test]
fn obb_contains_agrees_with_corners() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..50 {
        let b = random_box(&mut rng, 1.0);
        let c = b.center();
        for corner in b.corners() {
            // Points slightly inside / outside along the centre-corner line.
            assert!(b.contains(&Point3::from(c.coords + (corner - c) * 0.999)));
            assert!(!b.contains(&Point3::from(c.coords + (corner - c) * 1.001)));
        }
    }
}
