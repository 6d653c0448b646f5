//! Furniture and wall objects built from box parts, with class-typical sizes and per-instance
//! materials.
//!
//! Object frame: x = width (left-right), y = depth (the front faces +y; wall objects have +y
//! pointing away from the wall into the room), z = up. Builders place parts with z = 0 on the
//! floor (or at the bottom of a wall object) and y = 0 at the wall for wall objects; the
//! model is then re-centred on the bounds of its parts, which become the object's box.

use nalgebra::Vector3;
use rand::Rng;

use crate::taxonomy::ObjectClass;
use crate::texture::{Material, Rgb};

/// One box part of an object, in the object frame (centred on the object's box).
#[derive(Debug, Clone)]
pub struct Part {
    /// Part centre in the object frame (m).
    pub center: Vector3<f64>,
    /// Half sizes along the part's axes.
    pub half: Vector3<f64>,
    /// Rotation of the part about the object z axis (rad).
    pub yaw: f64,
    /// Material.
    pub material: Material,
}

/// An object model: its box size and parts, centred on the box.
#[derive(Debug, Clone)]
pub struct ObjectModel {
    /// Class.
    pub class: ObjectClass,
    /// Full box size (x, y, z) in m.
    pub size: Vector3<f64>,
    /// Parts, centred on the box centre.
    pub parts: Vec<Part>,
}

struct Builder {
    parts: Vec<Part>,
}

impl Builder {
    fn new() -> Self {
        Self { parts: Vec::new() }
    }

    /// Adds an axis-aligned part spanning [x0, x1] x [y0, y1] x [z0, z1].
    #[expect(
        clippy::too_many_arguments,
        reason = "a box is six bounds and a material"
    )]
    fn span(&mut self, x0: f64, x1: f64, y0: f64, y1: f64, z0: f64, z1: f64, m: &Material) {
        self.parts.push(Part {
            center: Vector3::new(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1)),
            half: Vector3::new(
                0.5 * (x1 - x0).abs(),
                0.5 * (y1 - y0).abs(),
                0.5 * (z1 - z0).abs(),
            ),
            yaw: 0.0,
            material: m.clone(),
        });
    }

    fn finish(self, class: ObjectClass) -> ObjectModel {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for p in &self.parts {
            let (c, s) = (p.yaw.cos(), p.yaw.sin());
            let ex = (c * p.half.x).abs() + (s * p.half.y).abs();
            let ey = (s * p.half.x).abs() + (c * p.half.y).abs();
            let e = Vector3::new(ex, ey, p.half.z);
            lo = lo.inf(&(p.center - e));
            hi = hi.sup(&(p.center + e));
        }
        let mid = 0.5 * (lo + hi);
        let parts = self
            .parts
            .into_iter()
            .map(|mut p| {
                p.center -= mid;
                p
            })
            .collect();
        ObjectModel {
            class,
            size: hi - lo,
            parts,
        }
    }
}

fn seed<R: Rng + ?Sized>(rng: &mut R) -> u32 {
    rng.random()
}

fn jitter<R: Rng + ?Sized>(rng: &mut R, c: Rgb, amount: f32) -> Rgb {
    let s = 1.0 + rng.random_range(-amount..=amount);
    [
        (c[0] * s * (1.0 + rng.random_range(-0.05..=0.05))).clamp(0.02, 0.98),
        (c[1] * s * (1.0 + rng.random_range(-0.05..=0.05))).clamp(0.02, 0.98),
        (c[2] * s * (1.0 + rng.random_range(-0.05..=0.05))).clamp(0.02, 0.98),
    ]
}

/// A random furniture wood (oak, walnut, cherry, pine, ash).
pub fn random_wood<R: Rng + ?Sized>(rng: &mut R) -> Material {
    const WOODS: [Rgb; 5] = [
        [0.62, 0.45, 0.28],
        [0.33, 0.21, 0.12],
        [0.52, 0.27, 0.15],
        [0.75, 0.6, 0.4],
        [0.68, 0.62, 0.52],
    ];
    let base = WOODS[rng.random_range(0..WOODS.len())];
    Material::Wood {
        color: jitter(rng, base, 0.12),
        period: rng.random_range(0.025..0.07),
        seed: seed(rng),
    }
}

/// A random saturated-ish colour from a hue wheel.
pub fn random_color<R: Rng + ?Sized>(rng: &mut R, sat: f32, val: f32) -> Rgb {
    let h: f32 = rng.random_range(0.0..6.0);
    let x = 1.0 - ((h % 2.0) - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let mix = |c: f32| val * (1.0 - sat + sat * c);
    [mix(r), mix(g), mix(b)]
}

/// A random colour with saturation and value drawn from the given ranges.
pub fn random_color_in<R: Rng + ?Sized>(
    rng: &mut R,
    sat: impl rand::distr::uniform::SampleRange<f32>,
    val: impl rand::distr::uniform::SampleRange<f32>,
) -> Rgb {
    let s = rng.random_range(sat);
    let v = rng.random_range(val);
    random_color(rng, s, v)
}

/// A random upholstery fabric.
pub fn random_fabric<R: Rng + ?Sized>(rng: &mut R) -> Material {
    let color = random_color_in(rng, 0.2..0.7, 0.25..0.8);
    let color2 = random_color_in(rng, 0.1..0.6, 0.3..0.9);
    Material::Fabric {
        color,
        color2,
        period: rng.random_range(0.04..0.12),
        pattern: rng.random_range(0..3),
        seed: seed(rng),
    }
}

/// A random plastic or metal finish.
pub fn random_metal<R: Rng + ?Sized>(rng: &mut R) -> Material {
    let c = if rng.random_bool(0.5) {
        let v = rng.random_range(0.1..0.85);
        [v, v, v]
    } else {
        random_color_in(rng, 0.4..=0.4, 0.3..0.8)
    };
    Material::Metal {
        color: c,
        seed: seed(rng),
    }
}

/// Builds a random instance of `class`.
pub fn build_object<R: Rng + ?Sized>(class: ObjectClass, rng: &mut R) -> ObjectModel {
    let mut b = Builder::new();
    match class {
        ObjectClass::Chair => chair(&mut b, rng),
        ObjectClass::Table => table(&mut b, rng),
        ObjectClass::Sofa => sofa(&mut b, rng),
        ObjectClass::Bed => bed(&mut b, rng),
        ObjectClass::Lamp => lamp(&mut b, rng),
        ObjectClass::FlowerPot => flower_pot(&mut b, rng),
        ObjectClass::Shelf => shelf(&mut b, rng),
        ObjectClass::Cabinet => cabinet(&mut b, rng),
        ObjectClass::Dresser => dresser(&mut b, rng),
        ObjectClass::PictureFrame => framed(&mut b, rng, false),
        ObjectClass::Mirror => framed(&mut b, rng, true),
        ObjectClass::Window => window(&mut b, rng),
    }
    b.finish(class)
}

fn chair<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let w = rng.random_range(0.42..0.52);
    let d = rng.random_range(0.45..0.56);
    let h = rng.random_range(0.8..0.98);
    let seat_h = rng.random_range(0.42..0.48);
    let wood = random_wood(rng);
    let seat = if rng.random_bool(0.5) {
        random_fabric(rng)
    } else {
        wood.clone()
    };
    let leg = 0.04;
    let (x, y) = (w / 2.0, d / 2.0);
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let cx = sx * (x - 0.02 - leg / 2.0);
        let cy = sy * (y - 0.02 - leg / 2.0);
        b.span(
            cx - leg / 2.0,
            cx + leg / 2.0,
            cy - leg / 2.0,
            cy + leg / 2.0,
            0.0,
            seat_h - 0.05,
            &wood,
        );
    }
    b.span(-x, x, -y, y, seat_h - 0.05, seat_h, &seat);
    b.span(-x, x, -y, -y + 0.04, seat_h, h, &seat);
}

fn table<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let w: f64 = rng.random_range(0.8..1.6);
    let d = rng.random_range(0.6..w.min(1.0));
    let h = rng.random_range(0.7..0.78);
    let wood = random_wood(rng);
    let legs = if rng.random_bool(0.7) {
        wood.clone()
    } else {
        random_metal(rng)
    };
    let (x, y) = (w / 2.0, d / 2.0);
    let leg = rng.random_range(0.045..0.07);
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let cx = sx * (x - 0.05 - leg / 2.0);
        let cy = sy * (y - 0.05 - leg / 2.0);
        b.span(
            cx - leg / 2.0,
            cx + leg / 2.0,
            cy - leg / 2.0,
            cy + leg / 2.0,
            0.0,
            h - 0.04,
            &legs,
        );
    }
    b.span(-x, x, -y, y, h - 0.04, h, &wood);
}

fn sofa<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let w: f64 = rng.random_range(1.5..2.3);
    let d = rng.random_range(0.8..0.95);
    let h = rng.random_range(0.75..0.9);
    let arm = rng.random_range(0.12..0.2);
    let arm_h = rng.random_range(0.55..0.65);
    let fabric = random_fabric(rng);
    let cushion = if rng.random_bool(0.5) {
        random_fabric(rng)
    } else {
        fabric.clone()
    };
    let (x, y) = (w / 2.0, d / 2.0);
    let back = 0.2;
    b.span(-x + arm, x - arm, -y + back, y, 0.0, 0.25, &fabric);
    b.span(-x + arm, x - arm, -y, -y + back, 0.0, h, &fabric);
    b.span(-x, -x + arm, -y, y, 0.0, arm_h, &fabric);
    b.span(x - arm, x, -y, y, 0.0, arm_h, &fabric);
    let n = if w > 1.9 { 3 } else { 2 };
    let inner = w - 2.0 * arm;
    let cw = inner / n as f64;
    for i in 0..n {
        let x0 = -x + arm + i as f64 * cw + 0.005;
        b.span(
            x0,
            x0 + cw - 0.01,
            -y + back,
            y - 0.02,
            0.25,
            0.42,
            &cushion,
        );
    }
}

fn bed<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let w: f64 = rng.random_range(0.95..1.8);
    let d = rng.random_range(1.95..2.15);
    let hb = rng.random_range(0.9..1.2);
    let wood = random_wood(rng);
    let sheet = Material::Fabric {
        color: jitter(rng, [0.85, 0.85, 0.82], 0.08),
        color2: [0.75, 0.75, 0.8],
        period: 0.05,
        pattern: 0,
        seed: seed(rng),
    };
    let blanket = random_fabric(rng);
    let (x, y) = (w / 2.0, d / 2.0);
    b.span(-x, x, -y + 0.06, y, 0.0, 0.3, &wood);
    b.span(-x, x, -y, -y + 0.06, 0.0, hb, &wood);
    b.span(-x + 0.02, x - 0.02, -y + 0.08, y - 0.03, 0.3, 0.52, &sheet);
    b.span(
        -x + 0.01,
        x - 0.01,
        -y + 0.75,
        y - 0.01,
        0.52,
        0.56,
        &blanket,
    );
    let n = if w > 1.3 { 2 } else { 1 };
    let pw = (w - 0.2) / n as f64;
    for i in 0..n {
        let x0 = -x + 0.1 + i as f64 * pw;
        b.span(
            x0 + 0.03,
            x0 + pw - 0.03,
            -y + 0.12,
            -y + 0.5,
            0.52,
            0.64,
            &sheet,
        );
    }
}

fn lamp<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let h = rng.random_range(1.4..1.75);
    let sw: f64 = rng.random_range(0.32..0.45);
    let metal = random_metal(rng);
    let shade = Material::Lampshade {
        color: jitter(rng, [0.95, 0.85, 0.65], 0.08),
    };
    b.span(-0.14, 0.14, -0.14, 0.14, 0.0, 0.03, &metal);
    b.span(-0.015, 0.015, -0.015, 0.015, 0.03, h - 0.3, &metal);
    b.span(
        -sw / 2.0,
        sw / 2.0,
        -sw / 2.0,
        sw / 2.0,
        h - 0.32,
        h,
        &shade,
    );
}

fn flower_pot<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let pw: f64 = rng.random_range(0.22..0.4);
    let ph = rng.random_range(0.22..0.4);
    let plant_h = rng.random_range(0.35..0.85);
    let pot = Material::Metal {
        color: if rng.random_bool(0.5) {
            jitter(rng, [0.62, 0.3, 0.18], 0.1)
        } else {
            random_color_in(rng, 0.3..=0.3, 0.3..0.9)
        },
        seed: seed(rng),
    };
    let (x, y) = (pw / 2.0, pw / 2.0);
    b.span(-x, x, -y, y, 0.0, ph, &pot);
    b.span(
        -x + 0.02,
        x - 0.02,
        -y + 0.02,
        y - 0.02,
        ph,
        ph + 0.01,
        &Material::Soil { seed: seed(rng) },
    );
    let leaves = rng.random_range(2..=4);
    for _ in 0..leaves {
        let lw: f64 = rng.random_range(0.25..0.55) * (pw / 0.3).max(0.8);
        let lt = rng.random_range(0.08..0.2);
        let lh = plant_h * rng.random_range(0.6..1.0);
        let yaw = rng.random_range(0.0..std::f64::consts::PI);
        b.parts.push(Part {
            center: Vector3::new(
                rng.random_range(-0.03..0.03),
                rng.random_range(-0.03..0.03),
                ph + 0.01 + lh / 2.0,
            ),
            half: Vector3::new(lw / 2.0, lt / 2.0, lh / 2.0),
            yaw,
            material: Material::Plant { seed: seed(rng) },
        });
    }
}

fn shelf<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let w: f64 = rng.random_range(0.6..1.2);
    let d = rng.random_range(0.28..0.4);
    let h = rng.random_range(1.1..2.0);
    let wood = random_wood(rng);
    let t = 0.02;
    let (x, y) = (w / 2.0, d / 2.0);
    b.span(-x, -x + t, -y, y, 0.0, h, &wood);
    b.span(x - t, x, -y, y, 0.0, h, &wood);
    b.span(-x + t, x - t, -y, -y + 0.01, 0.0, h, &wood);
    b.span(-x + t, x - t, -y + 0.01, y, 0.0, t, &wood);
    b.span(-x + t, x - t, -y + 0.01, y, h - t, h, &wood);
    let levels = ((h / 0.38).round() as usize).clamp(3, 5);
    let gap = (h - t) / levels as f64;
    for i in 0..levels {
        // Board i spans [i * gap, i * gap + t]; board 0 is the bottom added above.
        let z0 = i as f64 * gap;
        if i > 0 {
            b.span(-x + t, x - t, -y + 0.01, y, z0, z0 + t, &wood);
        }
        // Books standing on this board.
        let base = z0 + t;
        let free_h = gap - t - 0.03;
        if free_h < 0.12 {
            continue;
        }
        let mut cursor = -x + t + rng.random_range(0.0..0.1);
        while cursor < x - t - 0.12 {
            let run = rng.random_range(0.1..0.35f64).min(x - t - cursor);
            if rng.random_bool(0.7) {
                let bh = rng.random_range(0.12..free_h.min(0.3));
                b.span(
                    cursor,
                    cursor + run,
                    -y + 0.02,
                    -y + 0.02 + d * rng.random_range(0.6..0.85),
                    base,
                    base + bh,
                    &Material::Books { seed: seed(rng) },
                );
            }
            cursor += run + rng.random_range(0.02..0.15);
        }
    }
}

fn cabinet<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let w: f64 = rng.random_range(0.5..1.0);
    let d = rng.random_range(0.4..0.6);
    let h = rng.random_range(0.8..1.9);
    let body = random_wood(rng);
    let door = if rng.random_bool(0.5) {
        body.clone()
    } else {
        random_wood(rng)
    };
    let handle = random_metal(rng);
    let (x, y) = (w / 2.0, d / 2.0);
    b.span(-x + 0.02, x - 0.02, -y, y - 0.05, 0.0, 0.08, &body);
    b.span(-x, x, -y, y - 0.04, 0.08, h, &body);
    let n = if w > 0.65 { 2 } else { 1 };
    let dw = w / n as f64;
    for i in 0..n {
        let x0 = -x + i as f64 * dw;
        b.span(
            x0 + 0.004,
            x0 + dw - 0.004,
            y - 0.04,
            y - 0.02,
            0.1,
            h - 0.02,
            &door,
        );
        let hx = if n == 2 {
            if i == 0 { x0 + dw - 0.06 } else { x0 + 0.06 }
        } else {
            x0 + dw - 0.06
        };
        let hz = 0.1 + (h - 0.12) * 0.55;
        b.span(
            hx - 0.01,
            hx + 0.01,
            y - 0.02,
            y,
            hz - 0.07,
            hz + 0.07,
            &handle,
        );
    }
}

fn dresser<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let w: f64 = rng.random_range(0.8..1.4);
    let d = rng.random_range(0.45..0.55);
    let h = rng.random_range(0.75..1.1);
    let body = random_wood(rng);
    let front = if rng.random_bool(0.5) {
        body.clone()
    } else {
        random_wood(rng)
    };
    let handle = random_metal(rng);
    let (x, y) = (w / 2.0, d / 2.0);
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let cx = sx * (x - 0.05);
        let cy = sy * (y - 0.06);
        b.span(
            cx - 0.025,
            cx + 0.025,
            cy - 0.025,
            cy + 0.025,
            0.0,
            0.08,
            &body,
        );
    }
    b.span(-x, x, -y, y - 0.03, 0.08, h, &body);
    let rows = rng.random_range(3..=4);
    let rh = (h - 0.12) / rows as f64;
    for r in 0..rows {
        let z0 = 0.1 + r as f64 * rh;
        b.span(
            -x + 0.02,
            x - 0.02,
            y - 0.03,
            y - 0.01,
            z0,
            z0 + rh - 0.012,
            &front,
        );
        let zc = z0 + rh / 2.0;
        for hx in [-w / 4.0, w / 4.0] {
            b.span(
                hx - 0.05,
                hx + 0.05,
                y - 0.01,
                y,
                zc - 0.01,
                zc + 0.01,
                &handle,
            );
        }
    }
}

fn framed<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R, mirror: bool) {
    let (w, h): (f64, f64) = if mirror {
        (rng.random_range(0.4..0.8), rng.random_range(0.6..1.2))
    } else {
        (rng.random_range(0.35..1.0), rng.random_range(0.3..0.8))
    };
    let frame = if rng.random_bool(0.6) {
        random_wood(rng)
    } else {
        random_metal(rng)
    };
    let inner = if mirror {
        Material::MirrorGlass { seed: seed(rng) }
    } else {
        Material::Art {
            palette: std::array::from_fn(|_| random_color_in(rng, 0.3..0.9, 0.3..0.95)),
            style: rng.random_range(0..3),
            seed: seed(rng),
        }
    };
    let border = rng.random_range(0.03..0.06);
    b.span(-w / 2.0, w / 2.0, 0.0, 0.025, 0.0, h, &frame);
    b.span(
        -w / 2.0 + border,
        w / 2.0 - border,
        0.025,
        0.031,
        border,
        h - border,
        &inner,
    );
}

fn window<R: Rng + ?Sized>(b: &mut Builder, rng: &mut R) {
    let w: f64 = rng.random_range(0.8..1.6);
    let h = rng.random_range(1.0..1.4);
    let frame = Material::Metal {
        color: jitter(rng, [0.9, 0.9, 0.88], 0.05),
        seed: seed(rng),
    };
    let sky = Material::Sky { seed: seed(rng) };
    let f = 0.06;
    b.span(-w / 2.0, w / 2.0, 0.0, 0.05, 0.0, h, &frame);
    let pw = (w - 3.0 * f) / 2.0;
    for i in 0..2 {
        let x0 = -w / 2.0 + f + i as f64 * (pw + f);
        b.span(x0, x0 + pw, 0.05, 0.056, f, h - f, &sky);
    }
    b.span(
        -w / 2.0 - 0.05,
        w / 2.0 + 0.05,
        0.0,
        0.12,
        -0.03,
        0.0,
        &frame,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn models_are_centred_and_class_sized() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for class in ObjectClass::ALL {
            for _ in 0..20 {
                let m = build_object(class, &mut rng);
                assert!(m.parts.len() >= 2, "{class:?} has {} parts", m.parts.len());
                for p in &m.parts {
                    for k in 0..3 {
                        assert!(p.center[k].abs() <= m.size[k] / 2.0 + 1e-9);
                    }
                }
                if class == ObjectClass::Chair {
                    assert!((0.4..0.55).contains(&m.size.x) && (0.75..1.0).contains(&m.size.z));
                }
            }
        }
    }
}
