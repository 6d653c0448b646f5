//! Sensor model: auto-exposure with drift, vignetting, shot and read noise, gamma, 8-bit output.
//!
//! Exposure of a frame depends only on that frame (its mean radiance and a smooth drift in
//! time), so frames can be processed in any order. Noise comes from a per-pixel hash of
//! (scene seed, frame, stream, pixel): the same bits on any thread.

use crate::cameras::{RayTable, Stream};
use crate::noise::{hash_words, mix64, normal_from_hash};
use crate::render::RenderedView;

/// Read noise standard deviation of one native sensor pixel (linear units, full scale 1).
pub const READ_NOISE: f32 = 0.006;
/// Shot noise of one native sensor pixel: variance per unit of linear signal.
pub const SHOT_NOISE: f32 = 0.0009;
/// Display gamma (2: the encoding is a square root, cheap on the per-pixel path).
pub const GAMMA: f32 = 2.0;

/// Vignetting falloff at normalised radius `r` (1 = valid radius).
#[inline]
pub fn vignette(stream: Stream, r: f32) -> f32 {
    let r2 = r * r;
    let (a, b) = match stream {
        Stream::Rgb => (0.32, 0.14),
        _ => (0.25, 0.1),
    };
    (1.0 - a * r2 - b * r2 * r2).max(0.25)
}

#[inline]
fn luminance(c: [f32; 3]) -> f32 {
    0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]
}

/// Exposure gain of a view: aims the mean at mid grey, with a smooth drift `drift` (log units).
pub fn exposure_gain(view: &RenderedView, table: &RayTable, drift: f64) -> f32 {
    let mut sum = 0.0f64;
    let mut n = 0usize;
    for (k, c) in view.radiance.iter().enumerate() {
        if table.rays[k].is_some() {
            sum += f64::from(luminance(*c));
            n += 1;
        }
    }
    let mean = (sum / n.max(1) as f64).max(1e-3);
    ((0.2 / mean).powf(0.85) * drift.exp()).clamp(0.2, 8.0) as f32
}

/// 8-bit images of one view: the noisy sensor image (RGB8 or L8) and a noise-free grey image
/// in display units [0, 1] used to find image gradients.
#[derive(Debug, Clone)]
pub struct SensorImage {
    /// Interleaved bytes: 3 per pixel for RGB, 1 for SLAM.
    pub bytes: Vec<u8>,
    /// Noise-free grey display value per pixel (0 outside the valid area).
    pub clean_grey: Vec<f32>,
}

/// Applies exposure, vignetting, noise and gamma. The simulated pixel stands for a binned block of
/// native pixels ([`Stream::native_binning`]), so its noise is the native noise over the binning.
pub fn expose(
    view: &RenderedView,
    table: &RayTable,
    stream: Stream,
    gain: f32,
    seed: u64,
    frame: usize,
) -> SensorImage {
    let n = view.radiance.len();
    let channels = if stream == Stream::Rgb { 3 } else { 1 };
    let mut bytes = vec![0u8; n * channels];
    let mut clean_grey = vec![0f32; n];
    let base = hash_words(&[seed, frame as u64, stream.index() as u64, 0x5e75]);
    let inv_binning = 1.0 / crate::cameras::native_binning(stream);
    for k in 0..n {
        if table.rays[k].is_none() {
            continue;
        }
        let v = vignette(stream, table.radius[k]) * gain;
        let lin = view.radiance[k];
        let lin = if channels == 3 {
            [lin[0] * v, lin[1] * v, lin[2] * v]
        } else {
            let l = luminance(lin) * v;
            [l, l, l]
        };
        clean_grey[k] = luminance(lin).clamp(0.0, 1.0).sqrt();
        let h = mix64(base ^ (k as u64).wrapping_mul(0x9e37_79b9));
        for c in 0..channels {
            let x = lin[c].clamp(0.0, 1.0);
            let sigma = (READ_NOISE * READ_NOISE + SHOT_NOISE * x).sqrt() * inv_binning;
            let z = normal_from_hash(mix64(h.wrapping_add(c as u64)));
            let y = (x + sigma * z).clamp(0.0, 1.0).sqrt();
            bytes[k * channels + c] = (y * 255.0 + 0.5) as u8;
        }
    }
    SensorImage { bytes, clean_grey }
}
