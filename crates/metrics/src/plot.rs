//! Report plots as PNG: line charts (precision-recall curves), horizontal bar charts (per-class
//! AP) and histograms (surface errors), with titles, axis labels, tick values and legends drawn
//! in a built-in 5x7 bitmap font (upper case; lower case is drawn as upper case). No system
//! fonts or plotting libraries are needed, so reports render the same on every machine.

use std::path::Path;

use image::{Rgb, RgbImage};

/// A colour of the palette (one per series, cycled).
pub fn palette(i: usize) -> Rgb<u8> {
    const P: [[u8; 3]; 8] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [23, 190, 207],
    ];
    Rgb(P[i % P.len()])
}

const BLACK: Rgb<u8> = Rgb([0, 0, 0]);
const GREY: Rgb<u8> = Rgb([225, 225, 225]);
/// Pixels per font dot.
const SCALE: i64 = 2;
const GLYPH_W: i64 = 6 * SCALE;
const GLYPH_H: i64 = 8 * SCALE;

/// Rows (5 bits each, MSB left) of the glyph of `c`.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x11, 0x1F, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 0x1F],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '/' => [0, 0x01, 0x02, 0x04, 0x08, 0x10, 0],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        '@' => [0x0E, 0x11, 0x01, 0x0D, 0x15, 0x15, 0x0E],
        '^' => [0x04, 0x0A, 0x11, 0, 0, 0, 0],
        ' ' => [0; 7],
        // unknown characters: a hollow box, so they are visible rather than silently lost
        _ => [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F],
    }
}

/// Width in pixels of `text`.
pub fn text_width(text: &str) -> i64 {
    text.chars().count() as i64 * GLYPH_W
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// Draws `text` with its top-left corner at `(x, y)`.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, c: Rgb<u8>) {
    for (k, ch) in text.chars().enumerate() {
        let rows = glyph(ch);
        let gx = x + k as i64 * GLYPH_W;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) != 0 {
                    for dy in 0..SCALE {
                        for dx in 0..SCALE {
                            put(img, gx + col * SCALE + dx, y + r as i64 * SCALE + dy, c);
                        }
                    }
                }
            }
        }
    }
}

fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: Rgb<u8>, width: i64) {
    let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=n {
        let s = i as f64 / n as f64;
        let (x, y) = (x0 + (x1 - x0) * s, y0 + (y1 - y0) * s);
        for d in 0..width {
            put(img, x.round() as i64 + d, y.round() as i64, c);
            put(img, x.round() as i64, y.round() as i64 + d, c);
        }
    }
}

fn fill_rect(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb<u8>) {
    for y in y0.min(y1)..y0.max(y1) {
        for x in x0.min(x1)..x0.max(x1) {
            put(img, x, y, c);
        }
    }
}

/// Tick label of `v` with as many decimals as the tick step needs.
fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10()).ceil().clamp(0.0, 6.0) as usize
    };
    format!("{v:.decimals$}")
}

/// A data range with a little room, never empty.
fn padded(lo: f64, hi: f64) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    (lo, hi)
}

/// One series of a line chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// `(x, y)` in data units, drawn in order.
    pub points: Vec<(f64, f64)>,
}

/// Settings of a chart.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Centred above the plot.
    pub title: String,
    /// Below the x axis.
    pub x_label: String,
    /// Above the y axis.
    pub y_label: String,
    /// Range of the x axis; None = the data's.
    pub x_range: Option<(f64, f64)>,
    /// Range of the y axis; None = the data's.
    pub y_range: Option<(f64, f64)>,
    /// Image width (px).
    pub width: u32,
    /// Image height (px); bar charts grow it to fit their bars.
    pub height: u32,
}

impl Chart {
    /// A 900x600 chart with data ranges.
    pub fn new(title: &str, x_label: &str, y_label: &str) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_range: None,
            y_range: None,
            width: 900,
            height: 600,
        }
    }
}

/// The plot area and the data-to-pixel mapping of a chart.
struct Frame {
    left: f64,
    right: f64,
    top: f64,
    bottom: f64,
    x: (f64, f64),
    y: (f64, f64),
}

impl Frame {
    fn px(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.left + (self.right - self.left) * (x - self.x.0) / (self.x.1 - self.x.0),
            self.bottom - (self.bottom - self.top) * (y - self.y.0) / (self.y.1 - self.y.0),
        )
    }
}

/// Axes with 5 ticks each, grid lines, tick values, title and labels.
fn axes(
    img: &mut RgbImage,
    chart: &Chart,
    left: f64,
    x: (f64, f64),
    y: (f64, f64),
    y_ticks: bool,
) -> Frame {
    let (w, h) = (chart.width as f64, chart.height as f64);
    let f = Frame {
        left,
        right: w - 30.0,
        top: 60.0,
        bottom: h - 60.0,
        x,
        y,
    };
    let tw = text_width(&chart.title) as f64;
    draw_text(img, ((w - tw) / 2.0) as i64, 14, &chart.title, BLACK);
    draw_text(img, 10, 38, &chart.y_label, BLACK);
    let xw = text_width(&chart.x_label) as f64;
    draw_text(
        img,
        ((f.left + f.right - xw) / 2.0) as i64,
        (h - 24.0) as i64,
        &chart.x_label,
        BLACK,
    );
    for k in 0..=5 {
        let s = k as f64 / 5.0;
        let xv = x.0 + (x.1 - x.0) * s;
        let yv = y.0 + (y.1 - y.0) * s;
        let (px, _) = f.px(xv, y.0);
        let (_, py) = f.px(x.0, yv);
        line(img, (px, f.top), (px, f.bottom), GREY, 1);
        line(img, (px, f.bottom), (px, f.bottom + 6.0), BLACK, 1);
        let xl = tick_label(xv, (x.1 - x.0) / 5.0);
        draw_text(
            img,
            (px - text_width(&xl) as f64 / 2.0) as i64,
            (f.bottom + 10.0) as i64,
            &xl,
            BLACK,
        );
        if !y_ticks {
            continue;
        }
        line(img, (f.left, py), (f.right, py), GREY, 1);
        line(img, (f.left - 6.0, py), (f.left, py), BLACK, 1);
        let yl = tick_label(yv, (y.1 - y.0) / 5.0);
        draw_text(
            img,
            (f.left - 10.0 - text_width(&yl) as f64) as i64,
            (py - GLYPH_H as f64 / 2.0) as i64,
            &yl,
            BLACK,
        );
    }
    line(img, (f.left, f.bottom), (f.right, f.bottom), BLACK, 1);
    line(img, (f.left, f.bottom), (f.left, f.top), BLACK, 1);
    f
}

/// A line chart of `series` with a legend (top right).
pub fn line_chart(chart: &Chart, series: &[Series]) -> RgbImage {
    let mut img = RgbImage::from_pixel(chart.width, chart.height, Rgb([255, 255, 255]));
    let all = series.iter().flat_map(|s| s.points.iter());
    let (mut xl, mut xh, mut yl, mut yh) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in all.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        xl = xl.min(x);
        xh = xh.max(x);
        yl = yl.min(y);
        yh = yh.max(y);
    }
    let x = chart.x_range.unwrap_or_else(|| padded(xl, xh));
    let y = chart.y_range.unwrap_or_else(|| padded(yl, yh));
    let f = axes(&mut img, chart, 90.0, x, y, true);
    for (i, s) in series.iter().enumerate() {
        let c = palette(i);
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .map(|&(x, y)| f.px(x, y))
            .collect();
        for w in pts.windows(2) {
            line(&mut img, w[0], w[1], c, 2);
        }
        // legend entry
        let ly = f.top as i64 + 8 + i as i64 * (GLYPH_H + 6);
        let lx = f.right as i64 - 20 - text_width(&s.name) - 24;
        fill_rect(&mut img, lx, ly + 2, lx + 16, ly + GLYPH_H - 4, c);
        draw_text(&mut img, lx + 24, ly, &s.name, BLACK);
    }
    img
}

/// A horizontal bar chart: one labelled bar per `(label, value)`, values on the x axis.
pub fn bar_chart(chart: &Chart, bars: &[(String, f64)]) -> RgbImage {
    let n = bars.len().max(1);
    let row = (GLYPH_H + 8) as u32;
    let mut chart = chart.clone();
    chart.height = chart.height.max(130 + row * n as u32);
    let mut img = RgbImage::from_pixel(chart.width, chart.height, Rgb([255, 255, 255]));
    let label_w = bars.iter().map(|(l, _)| text_width(l)).max().unwrap_or(0) as f64;
    let hi = bars
        .iter()
        .map(|b| b.1)
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let x = chart.x_range.unwrap_or_else(|| padded(0.0, hi));
    let f = axes(&mut img, &chart, label_w + 30.0, x, (0.0, n as f64), false);
    for (i, (label, v)) in bars.iter().enumerate() {
        let (_, y0) = f.px(x.0, (n - i) as f64);
        let (_, y1) = f.px(x.0, (n - i - 1) as f64);
        let (xv, _) = f.px(v.clamp(x.0, x.1), 0.0);
        fill_rect(
            &mut img,
            f.left as i64 + 1,
            y0 as i64 + 3,
            xv as i64,
            y1 as i64 - 3,
            palette(0),
        );
        draw_text(
            &mut img,
            (f.left - 10.0 - text_width(label) as f64) as i64,
            ((y0 + y1) / 2.0) as i64 - GLYPH_H / 2,
            label,
            BLACK,
        );
        if v.is_finite() {
            let txt = format!("{v:.3}");
            draw_text(
                &mut img,
                xv as i64 + 6,
                ((y0 + y1) / 2.0) as i64 - GLYPH_H / 2,
                &txt,
                BLACK,
            );
        }
    }
    img
}

/// Counts of `values` in `bins` equal bins over `range` (values outside go to the end bins).
pub fn histogram_counts(values: &[f64], bins: usize, range: (f64, f64)) -> Vec<usize> {
    let bins = bins.max(1);
    let mut counts = vec![0usize; bins];
    let w = (range.1 - range.0) / bins as f64;
    for &v in values.iter().filter(|v| v.is_finite()) {
        let k = if w > 0.0 {
            ((v - range.0) / w).floor().clamp(0.0, (bins - 1) as f64) as usize
        } else {
            0
        };
        counts[k] += 1;
    }
    counts
}

/// A histogram of `values` over `range` (vertical bars, counts on the y axis).
pub fn histogram(chart: &Chart, values: &[f64], bins: usize, range: (f64, f64)) -> RgbImage {
    let counts = histogram_counts(values, bins, range);
    let mut img = RgbImage::from_pixel(chart.width, chart.height, Rgb([255, 255, 255]));
    let top = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let f = axes(&mut img, chart, 90.0, range, (0.0, top), true);
    let w = (range.1 - range.0) / counts.len() as f64;
    for (k, &c) in counts.iter().enumerate() {
        let (x0, y0) = f.px(range.0 + k as f64 * w, c as f64);
        let (x1, y1) = f.px(range.0 + (k + 1) as f64 * w, 0.0);
        fill_rect(
            &mut img,
            x0 as i64 + 1,
            y0 as i64,
            x1 as i64 - 1,
            y1 as i64,
            palette(0),
        );
    }
    img
}

/// Writes a plot to `path` (PNG).
pub fn save(img: &RgbImage, path: &Path) -> Result<(), image::ImageError> {
    img.save(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_drawn_where_asked() {
        let mut img = RgbImage::from_pixel(100, 30, Rgb([255, 255, 255]));
        draw_text(&mut img, 2, 2, "A1", BLACK);
        let dark = img.pixels().filter(|p| p.0 == [0, 0, 0]).count();
        // 'A' has 18 dots and '1' 10, each SCALE x SCALE pixels
        assert_eq!(dark as i64, (18 + 10) * SCALE * SCALE);
        assert_eq!(text_width("A1"), 2 * GLYPH_W);
        // nothing right of the two glyphs
        assert!(
            img.enumerate_pixels()
                .all(|(x, _, p)| (x as i64) < 2 + 2 * GLYPH_W || p.0 == [255; 3])
        );
    }

    #[test]
    fn histogram_counts_bin_edges_and_outliers() {
        let c = histogram_counts(&[0.0, 0.05, 0.1, 0.19, 0.5, -1.0, f64::NAN], 2, (0.0, 0.2));
        assert_eq!(c, vec![3, 3]);
    }

    #[test]
    fn charts_render_at_their_size() {
        let mut chart = Chart::new("PR @ IoU 0.25", "recall", "precision");
        chart.x_range = Some((0.0, 1.0));
        chart.y_range = Some((0.0, 1.0));
        let s = Series {
            name: "chair".into(),
            points: vec![(0.0, 1.0), (0.5, 0.8), (1.0, 0.2)],
        };
        let img = line_chart(&chart, &[s]);
        assert_eq!((img.width(), img.height()), (900, 600));
        let blue = img.pixels().filter(|p| **p == palette(0)).count();
        assert!(blue > 500, "the curve and its legend are drawn ({blue})");
        let bars = bar_chart(&chart, &[("chair".into(), 0.5), ("table".into(), 0.25)]);
        assert!(bars.pixels().filter(|p| **p == palette(0)).count() > 1000);
        let h = histogram(&chart, &[0.01, 0.02, 0.02], 4, (0.0, 0.04));
        assert!(h.pixels().filter(|p| **p == palette(0)).count() > 1000);
    }
}
