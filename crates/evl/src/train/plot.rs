//! The loss curve as a PNG: the total loss per step (grey), its moving average (red), axes
//! with 5 ticks each (x: steps from 0 to the last, y: from the smallest to the largest loss).
//! No text is drawn; the tick values follow from the step count and the history's range.

use std::path::Path;

use image::{Rgb, RgbImage};

use super::LossTerms;

const W: u32 = 800;
const H: u32 = 480;
const MARGIN: u32 = 40;

fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: Rgb<u8>) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let s = i as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * s, y0 + (y1 - y0) * s);
        if x >= 0.0 && y >= 0.0 && (x as u32) < W && (y as u32) < H {
            img.put_pixel(x as u32, y as u32, c);
        }
    }
}

/// Writes the curve of `history` (one entry per step) to `path`.
pub fn save_loss_curve(history: &[LossTerms], path: &Path) -> Result<(), image::ImageError> {
    let mut img = RgbImage::from_pixel(W, H, Rgb([255, 255, 255]));
    let (x_lo, x_hi) = (MARGIN as f64, (W - MARGIN / 2) as f64);
    let (y_lo, y_hi) = ((H - MARGIN) as f64, (MARGIN / 2) as f64);
    let black = Rgb([0, 0, 0]);
    line(&mut img, (x_lo, y_lo), (x_hi, y_lo), black);
    line(&mut img, (x_lo, y_lo), (x_lo, y_hi), black);
    for k in 0..=5 {
        let s = k as f64 / 5.0;
        let x = x_lo + (x_hi - x_lo) * s;
        let y = y_lo + (y_hi - y_lo) * s;
        line(&mut img, (x, y_lo), (x, y_lo + 6.0), black);
        line(&mut img, (x_lo - 6.0, y), (x_lo, y), black);
    }
    let vals: Vec<f64> = history
        .iter()
        .map(|t| f64::from(t.total))
        .filter(|v| v.is_finite())
        .collect();
    let max = vals.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let min = vals.iter().cloned().fold(f64::INFINITY, f64::min);
    if vals.len() >= 2 {
        let range = (max - min).max(1e-12);
        let px = |i: usize, v: f64| {
            (
                x_lo + (x_hi - x_lo) * i as f64 / (vals.len() - 1) as f64,
                y_lo + (y_hi - y_lo) * (v - min) / range,
            )
        };
        let mut ema = vals[0];
        let alpha = 2.0 / (1.0 + (vals.len() as f64 / 20.0).max(1.0));
        let mut prev_ema = px(0, ema);
        for i in 1..vals.len() {
            line(
                &mut img,
                px(i - 1, vals[i - 1]),
                px(i, vals[i]),
                Rgb([170, 170, 170]),
            );
            ema += alpha * (vals[i] - ema);
            let p = px(i, ema);
            line(&mut img, prev_ema, p, Rgb([220, 30, 30]));
            prev_ema = p;
        }
    }
    img.save(path)
}
