//! Deterministic hashing and noise: integer hashes, lattice value noise, fBm, smooth 1D signals.
//!
//! Everything is a pure function of its inputs (no global state), so any pixel, texel or sample
//! can be evaluated on any thread in any order and give the same bits.

use rand::Rng;

/// SplitMix64 finaliser: a strong 64-bit mix.
#[inline]
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// Hash of several words (order matters).
#[inline]
pub fn hash_words(words: &[u64]) -> u64 {
    let mut h = 0x243f_6a88_85a3_08d3u64;
    for &w in words {
        h = mix64(h ^ w);
    }
    h
}

/// A 32-bit lattice hash of 2D integer coordinates and a seed.
#[inline]
fn lattice(ix: i32, iy: i32, seed: u32) -> u32 {
    let mut h = (ix as u32).wrapping_mul(0x8da6_b343) ^ (iy as u32).wrapping_mul(0xd816_3841);
    h ^= seed.wrapping_mul(0xcb1a_b31f);
    h = (h ^ (h >> 15)).wrapping_mul(0x2c1b_3c6d);
    h = (h ^ (h >> 12)).wrapping_mul(0x297a_2d39);
    h ^ (h >> 15)
}

/// Uniform value in [0, 1) from a 2D integer cell and a seed.
#[inline]
pub fn cell_value(ix: i32, iy: i32, seed: u32) -> f32 {
    (lattice(ix, iy, seed) >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Smooth lattice value noise in [0, 1) (smoothstep-interpolated cell values).
#[inline]
pub fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let fx = x.floor();
    let fy = y.floor();
    let (ix, iy) = (fx as i32, fy as i32);
    let (tx, ty) = (x - fx, y - fy);
    let sx = tx * tx * (3.0 - 2.0 * tx);
    let sy = ty * ty * (3.0 - 2.0 * ty);
    let a = cell_value(ix, iy, seed);
    let b = cell_value(ix + 1, iy, seed);
    let c = cell_value(ix, iy + 1, seed);
    let d = cell_value(ix + 1, iy + 1, seed);
    let ab = a + (b - a) * sx;
    let cd = c + (d - c) * sx;
    ab + (cd - ab) * sy
}

/// Fractal sum of `octaves` value noises (each twice the frequency, half the amplitude), in [0, 1).
#[inline]
pub fn fbm(x: f32, y: f32, seed: u32, octaves: u32) -> f32 {
    let mut sum = 0.0;
    let mut amp = 0.5;
    let mut norm = 0.0;
    let (mut fx, mut fy) = (x, y);
    for o in 0..octaves {
        sum += amp * value_noise(fx, fy, seed.wrapping_add(o.wrapping_mul(7919)));
        norm += amp;
        amp *= 0.5;
        fx *= 2.03;
        fy *= 2.03;
    }
    sum / norm
}

/// An approximately standard-normal value from a 64-bit hash (Irwin-Hall sum of four 16-bit
/// uniforms, rescaled to unit variance): cheap per-pixel sensor noise.
#[inline]
pub fn normal_from_hash(h: u64) -> f32 {
    let s = (h & 0xffff) + ((h >> 16) & 0xffff) + ((h >> 32) & 0xffff) + (h >> 48);
    // Mean 2 * 65535, variance 4 * 65536^2 / 12.
    (s as f32 - 131_070.0) * (1.0 / 37_837.23)
}

/// A standard-normal sample (Box-Muller) from any RNG.
pub fn normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A smooth zero-mean signal of time: a sum of sinusoids with random frequencies and phases.
#[derive(Debug, Clone)]
pub struct SmoothSignal {
    terms: Vec<(f64, f64, f64)>,
}

impl SmoothSignal {
    /// `n` sinusoids with frequencies in `[f_lo, f_hi]` Hz; the peak amplitude is at most `amplitude`.
    pub fn new<R: Rng + ?Sized>(
        rng: &mut R,
        n: usize,
        f_lo: f64,
        f_hi: f64,
        amplitude: f64,
    ) -> Self {
        let weights: Vec<f64> = (0..n).map(|_| rng.random_range(0.5..1.0)).collect();
        let total: f64 = weights.iter().sum::<f64>().max(1e-12);
        let terms = weights
            .iter()
            .map(|w| {
                let f = rng.random_range(f_lo..=f_hi);
                let phase = rng.random_range(0.0..std::f64::consts::TAU);
                (amplitude * w / total, std::f64::consts::TAU * f, phase)
            })
            .collect();
        Self { terms }
    }

    /// Value at time `t` (s).
    pub fn at(&self, t: f64) -> f64 {
        self.terms
            .iter()
            .map(|&(a, w, p)| a * (w * t + p).sin())
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn noise_is_bounded_and_continuous() {
        for i in 0..1000 {
            let x = i as f32 * 0.137 - 50.0;
            let y = i as f32 * 0.071 + 3.0;
            let v = value_noise(x, y, 7);
            assert!((0.0..1.0).contains(&v));
            let w = value_noise(x + 1e-4, y, 7);
            assert!((v - w).abs() < 1e-2);
            assert!((0.0..1.0).contains(&fbm(x, y, 3, 4)));
        }
    }

    #[test]
    fn hash_normal_has_unit_variance() {
        let n = 200_000u64;
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        for i in 0..n {
            let v = f64::from(normal_from_hash(mix64(i)));
            s += v;
            s2 += v * v;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.02, "{var}");
    }

    #[test]
    fn smooth_signal_respects_its_amplitude() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let s = SmoothSignal::new(&mut rng, 3, 0.1, 0.5, 0.2);
        for i in 0..1000 {
            assert!(s.at(f64::from(i) * 0.05).abs() <= 0.2 + 1e-12);
        }
    }
}
