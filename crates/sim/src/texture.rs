//! Procedural materials: per-class patterns with per-instance parameters (colours, scales, seeds).
//!
//! A material maps a hit (face, point in the box frame) to an albedo in linear RGB [0, 1], or
//! to a radiance for the emissive ones (sky behind window panes, lamp shades). Patterns are
//! built to give image features where real ones do (wood grain, fabric patterns, tile grout,
//! plank seams, book spines, pictures, leaves) and almost none on painted walls and ceilings.

use std::f32::consts::TAU;

use crate::noise::{cell_value, fbm, value_noise};

/// Linear RGB colour.
pub type Rgb = [f32; 3];

/// A surface material with its per-instance parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum Material {
    /// Wall paint; `color` on the -y face of the wall box, `other` on the +y face (two rooms).
    Paint {
        /// Colour of the -y side and of the jambs.
        color: Rgb,
        /// Colour of the +y side.
        other: Rgb,
        /// Noise seed.
        seed: u32,
    },
    /// Ceiling paint (very low variation).
    Ceiling {
        /// Base colour.
        color: Rgb,
        /// Noise seed.
        seed: u32,
    },
    /// Square floor tiles with grout lines.
    Tiles {
        /// Tile colour.
        color: Rgb,
        /// Grout colour.
        grout: Rgb,
        /// Tile side (m).
        size: f32,
        /// Noise seed.
        seed: u32,
    },
    /// Staggered wooden floor planks along the box x axis.
    Planks {
        /// Wood colour.
        color: Rgb,
        /// Plank width (m).
        width: f32,
        /// Plank length (m).
        length: f32,
        /// Noise seed.
        seed: u32,
    },
    /// Furniture wood with grain along the face's first axis.
    Wood {
        /// Wood colour.
        color: Rgb,
        /// Grain period (m).
        period: f32,
        /// Noise seed.
        seed: u32,
    },
    /// Upholstery: woven, striped or plaid.
    Fabric {
        /// Main colour.
        color: Rgb,
        /// Second colour of stripes and plaid.
        color2: Rgb,
        /// Pattern period (m).
        period: f32,
        /// 0 = weave, 1 = stripes, 2 = plaid.
        pattern: u8,
        /// Noise seed.
        seed: u32,
    },
    /// Brushed metal or plastic.
    Metal {
        /// Base colour.
        color: Rgb,
        /// Noise seed.
        seed: u32,
    },
    /// Leaves.
    Plant {
        /// Noise seed.
        seed: u32,
    },
    /// Potting soil.
    Soil {
        /// Noise seed.
        seed: u32,
    },
    /// The view through a window pane (emissive sky with clouds).
    Sky {
        /// Noise seed.
        seed: u32,
    },
    /// A mirror (not reflective: a silver surface with soft streaks).
    MirrorGlass {
        /// Noise seed.
        seed: u32,
    },
    /// A picture: colour blocks, rings or a landscape.
    Art {
        /// Four palette colours.
        palette: [Rgb; 4],
        /// 0 = blocks, 1 = rings, 2 = landscape.
        style: u8,
        /// Noise seed.
        seed: u32,
    },
    /// A row of book spines along the box x axis.
    Books {
        /// Noise seed.
        seed: u32,
    },
    /// A glowing lamp shade (emissive).
    Lampshade {
        /// Colour.
        color: Rgb,
    },
}

fn scale(c: Rgb, s: f32) -> Rgb {
    [c[0] * s, c[1] * s, c[2] * s]
}

fn lerp(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// 2D face coordinates (s, t) of a box-frame point on face `face` (s, t = the other two axes in order).
#[inline]
pub fn face_coords(face: u8, p: [f32; 3]) -> (f32, f32) {
    match face / 2 {
        0 => (p[1], p[2]),
        1 => (p[0], p[2]),
        _ => (p[0], p[1]),
    }
}

impl Material {
    /// Whether the material emits light (its value is radiance, not albedo).
    pub fn is_emissive(&self) -> bool {
        matches!(self, Material::Sky { .. } | Material::Lampshade { .. })
    }

    /// Albedo (or radiance when emissive) at box-frame point `p` on face `face`.
    pub fn eval(&self, face: u8, p: [f32; 3]) -> Rgb {
        let (s, t) = face_coords(face, p);
        match *self {
            Material::Paint { color, other, seed } => {
                let base = if face == 3 { other } else { color };
                let v = 0.94
                    + 0.06 * fbm(s * 1.3, t * 1.3, seed, 2)
                    + 0.015 * value_noise(s * 9.0, t * 9.0, seed ^ 0x55);
                scale(base, v)
            }
            Material::Ceiling { color, seed } => {
                scale(color, 0.97 + 0.03 * fbm(s * 0.8, t * 0.8, seed, 2))
            }
            Material::Tiles {
                color,
                grout,
                size,
                seed,
            } => {
                let (u, v) = (s / size, t / size);
                let (iu, iv) = (u.floor(), v.floor());
                let (fu, fv) = (u - iu, v - iv);
                let g = 0.012 / size;
                if fu < g || fv < g {
                    return scale(grout, 0.9 + 0.2 * value_noise(s * 60.0, t * 60.0, seed));
                }
                let tint = 0.82 + 0.3 * cell_value(iu as i32, iv as i32, seed);
                let vein = fbm(s * 6.0, t * 6.0, seed ^ 0x77, 3);
                let marble = 0.85 + 0.3 * (1.0 - (vein * 2.0 - 1.0).abs().powf(0.3));
                scale(color, tint * marble)
            }
            Material::Planks {
                color,
                width,
                length,
                seed,
            } => {
                let row = (t / width).floor();
                let offset = cell_value(row as i32, 17, seed) * length;
                let col = ((s + offset) / length).floor();
                let fu = (s + offset) / length - col;
                let fv = t / width - row;
                if fv < 0.03 || fu < 0.004 / length {
                    return scale(color, 0.35);
                }
                let tint = 0.75 + 0.4 * cell_value(row as i32, col as i32, seed ^ 0x3);
                let id = seed.wrapping_add((row as i32 * 131 + col as i32) as u32);
                let grain =
                    0.5 + 0.5 * (TAU * (fv * 7.0 + 2.5 * fbm(s * 0.9, t * 5.0, id, 3))).sin();
                scale(color, tint * (0.72 + 0.32 * grain))
            }
            Material::Wood {
                color,
                period,
                seed,
            } => {
                let warp = 2.0 * fbm(s * 0.6, t * 2.5, seed, 3);
                let ring = 0.5 + 0.5 * (TAU * (t / period + warp)).sin();
                let knot = value_noise(s * 12.0, t * 12.0, seed ^ 0x99);
                scale(color, 0.62 + 0.3 * ring + 0.16 * knot)
            }
            Material::Fabric {
                color,
                color2,
                period,
                pattern,
                seed,
            } => {
                let mottle = 0.9 + 0.12 * fbm(s * 10.0, t * 10.0, seed, 2);
                let c = match pattern {
                    0 => {
                        let w = ((s / period).floor() + (t / period).floor()) as i32;
                        let weave = if w & 1 == 0 { 1.0 } else { 0.8 };
                        scale(color, weave)
                    }
                    1 => {
                        let band = (s / period).floor() as i32;
                        if band & 1 == 0 { color } else { color2 }
                    }
                    _ => {
                        let a = ((s / period).fract() < 0.3) as u8 as f32;
                        let b = ((t / period).fract() < 0.3) as u8 as f32;
                        lerp(color, color2, 0.5 * (a + b))
                    }
                };
                scale(c, mottle)
            }
            Material::Metal { color, seed } => {
                scale(color, 0.9 + 0.1 * value_noise(s * 3.0, t * 80.0, seed))
            }
            Material::Plant { seed } => {
                let n = fbm(s * 14.0, t * 14.0, seed, 3);
                let vein = value_noise(s * 40.0, t * 40.0, seed ^ 0x11);
                if n > 0.52 {
                    scale([0.18, 0.45, 0.12], 0.8 + 0.4 * vein)
                } else {
                    scale([0.05, 0.16, 0.05], 0.7 + 0.6 * vein)
                }
            }
            Material::Soil { seed } => scale(
                [0.22, 0.14, 0.08],
                0.7 + 0.5 * value_noise(s * 50.0, t * 50.0, seed),
            ),
            Material::Sky { seed } => {
                let clouds = fbm(s * 1.8, t * 3.0, seed, 4);
                let c = ((clouds - 0.45) * 3.0).clamp(0.0, 1.0);
                let horizon = (0.5 - t).clamp(0.0, 1.0);
                let blue = lerp([0.45, 0.62, 0.95], [0.8, 0.85, 0.9], horizon);
                scale(lerp(blue, [1.0, 1.0, 1.0], c), 1.3)
            }
            Material::MirrorGlass { seed } => {
                let streak = 0.5 + 0.5 * ((s + 0.6 * t) * 9.0).sin();
                let v = 0.55 + 0.25 * streak + 0.1 * fbm(s * 3.0, t * 3.0, seed, 2);
                [v * 0.95, v, v * 1.02]
            }
            Material::Art {
                palette,
                style,
                seed,
            } => match style {
                0 => {
                    let cs = 0.12;
                    let (iu, iv) = ((s / cs).floor(), (t / cs).floor());
                    let (fu, fv) = (s / cs - iu, t / cs - iv);
                    if fu < 0.08 || fv < 0.08 {
                        [0.03, 0.03, 0.03]
                    } else {
                        let k = (cell_value(iu as i32, iv as i32, seed) * 4.0) as usize;
                        palette[k.min(3)]
                    }
                }
                1 => {
                    let r = (s * s + t * t).sqrt();
                    let k = ((r / 0.05).floor() as i32).rem_euclid(4) as usize;
                    lerp(
                        palette[k],
                        palette[(k + 1) % 4],
                        0.2 * fbm(s * 5.0, t * 5.0, seed, 2),
                    )
                }
                _ => {
                    let hills = fbm(s * 2.5, 0.0, seed, 4) * 0.3 - 0.1;
                    if t > hills + 0.08 {
                        lerp(palette[0], palette[1], fbm(s * 4.0, t * 4.0, seed ^ 1, 3))
                    } else if t > hills {
                        palette[2]
                    } else {
                        lerp(palette[3], palette[2], fbm(s * 12.0, t * 12.0, seed ^ 2, 3))
                    }
                }
            },
            Material::Books { seed } => {
                let idx = (s / 0.035).floor() as i32;
                let fu = s / 0.035 - idx as f32;
                if fu < 0.08 {
                    return [0.05, 0.04, 0.03];
                }
                let h = cell_value(idx, 3, seed);
                let base = [
                    0.15 + 0.7 * cell_value(idx, 5, seed),
                    0.1 + 0.6 * cell_value(idx, 7, seed),
                    0.1 + 0.6 * h,
                ];
                let band = (t * 30.0 + h * 10.0).fract();
                if band < 0.12 { scale(base, 1.6) } else { base }
            }
            Material::Lampshade { color } => color,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mean_gradient(m: &Material, step: f32) -> f32 {
        let mut sum = 0.0;
        let mut n = 0.0;
        for i in 0..60 {
            for j in 0..60 {
                let p = [i as f32 * step, j as f32 * step, 0.0];
                let a = m.eval(4, p);
                for q in [[p[0] + step, p[1], 0.0], [p[0], p[1] + step, 0.0]] {
                    let b = m.eval(4, q);
                    sum += (a[0] - b[0]).abs() + (a[1] - b[1]).abs() + (a[2] - b[2]).abs();
                    n += 1.0;
                }
            }
        }
        sum / n
    }

    #[test]
    fn walls_are_much_flatter_than_textured_materials() {
        let step = 0.02;
        let wall = Material::Paint {
            color: [0.8, 0.78, 0.7],
            other: [0.8, 0.78, 0.7],
            seed: 1,
        };
        let wood = Material::Wood {
            color: [0.6, 0.4, 0.2],
            period: 0.02,
            seed: 1,
        };
        let books = Material::Books { seed: 3 };
        let gw = mean_gradient(&wall, step);
        assert!(mean_gradient(&wood, step) > 5.0 * gw);
        assert!(mean_gradient(&books, step) > 5.0 * gw);
    }
}
