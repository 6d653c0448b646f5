//! The loss curve as a PNG: the total loss per step and its moving average, with a title,
//! labelled axes and a legend (drawn by `egovox_metrics::plot`).

use std::path::Path;

use egovox_metrics::plot::{Chart, Series, line_chart};

use super::LossTerms;

/// Writes the curve of `history` (one entry per step) to `path`.
pub fn save_loss_curve(history: &[LossTerms], path: &Path) -> Result<(), image::ImageError> {
    let vals: Vec<(f64, f64)> = history
        .iter()
        .enumerate()
        .map(|(i, t)| (i as f64, f64::from(t.total)))
        .filter(|(_, v)| v.is_finite())
        .collect();
    // exponential moving average over about 1/20 of the run
    let alpha = 2.0 / (1.0 + (vals.len() as f64 / 20.0).max(1.0));
    let mut ema = vals.first().map_or(0.0, |v| v.1);
    let smooth: Vec<(f64, f64)> = vals
        .iter()
        .map(|&(i, v)| {
            ema += alpha * (v - ema);
            (i, ema)
        })
        .collect();
    let mut chart = Chart::new("training loss", "step", "loss (weighted total)");
    if vals.len() < 2 {
        chart.x_range = Some((0.0, 1.0));
    }
    let img = line_chart(
        &chart,
        &[
            Series {
                name: "per step".into(),
                points: vals,
            },
            Series {
                name: "moving average".into(),
                points: smooth,
            },
        ],
    );
    img.save(path)
}
