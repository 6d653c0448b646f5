//! Image handling of the importers: box (area-average) resampling, JPEG encoding, sniffing the
//! size of stored JPEG/PNG bytes, and decoding 16-bit depth PNGs.

use std::io::Cursor;

use egovox_proto::v1;
use image::ImageEncoder;

/// Resizes an 8-bit image (`channels` interleaved) to `nw` x `nh` with an area filter: each output
/// pixel is the average of the input area it covers, partial pixels weighted by their overlap.
/// The filter is separable (rows, then columns) and exact for any ratio; it does not sharpen
/// or ring, which is what downsampling camera images wants.
pub fn area_resize(src: &[u8], w: u32, h: u32, channels: u32, nw: u32, nh: u32) -> Vec<u8> {
    let (w, h, c, nw, nh) = (
        w as usize,
        h as usize,
        channels as usize,
        nw as usize,
        nh as usize,
    );
    assert_eq!(src.len(), w * h * c, "image buffer size");
    if (w, h) == (nw, nh) {
        return src.to_vec();
    }
    let wx = area_weights(w, nw);
    let wy = area_weights(h, nh);
    // Horizontal pass into f32 rows.
    let mut tmp = vec![0f32; h * nw * c];
    for y in 0..h {
        let row = &src[y * w * c..(y + 1) * w * c];
        let out = &mut tmp[y * nw * c..(y + 1) * nw * c];
        for (ox, taps) in wx.iter().enumerate() {
            for &(ix, wt) in taps {
                for k in 0..c {
                    out[ox * c + k] += wt * f32::from(row[ix * c + k]);
                }
            }
        }
    }
    // Vertical pass.
    let mut acc = vec![0f32; nw * c];
    let mut dst = Vec::with_capacity(nw * nh * c);
    for taps in &wy {
        acc.iter_mut().for_each(|v| *v = 0.0);
        for &(iy, wt) in taps {
            let row = &tmp[iy * nw * c..(iy + 1) * nw * c];
            for (a, v) in acc.iter_mut().zip(row) {
                *a += wt * v;
            }
        }
        dst.extend(acc.iter().map(|v| v.round().clamp(0.0, 255.0) as u8));
    }
    dst
}

/// For each output index, the (input index, weight) pairs of an area filter; weights sum to 1.
fn area_weights(n: usize, m: usize) -> Vec<Vec<(usize, f32)>> {
    let scale = n as f64 / m as f64;
    (0..m)
        .map(|o| {
            let (a, b) = (o as f64 * scale, (o + 1) as f64 * scale);
            let mut taps = Vec::new();
            let mut i = a.floor() as usize;
            while (i as f64) < b && i < n {
                let lo = a.max(i as f64);
                let hi = b.min((i + 1) as f64);
                if hi > lo {
                    taps.push((i, ((hi - lo) / scale) as f32));
                }
                i += 1;
            }
            taps
        })
        .collect()
}

/// Encodes 8-bit grey (`channels` 1) or RGB (3) pixels as a baseline JPEG.
pub fn encode_jpeg(
    pixels: &[u8],
    w: u32,
    h: u32,
    channels: u32,
    quality: u8,
) -> Result<Vec<u8>, String> {
    let color = match channels {
        1 => image::ExtendedColorType::L8,
        3 => image::ExtendedColorType::Rgb8,
        n => return Err(format!("cannot encode {n}-channel images as JPEG")),
    };
    let mut out = Vec::with_capacity(pixels.len() / 8);
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
        .write_image(pixels, w, h, color)
        .map_err(|e| e.to_string())?;
    Ok(out)
}

/// Encoding and size of stored image bytes (JPEG or PNG), read from the header only.
pub fn sniff(bytes: &[u8]) -> Result<(v1::ImageEncoding, u32, u32), String> {
    let encoding = if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        v1::ImageEncoding::Jpeg
    } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        v1::ImageEncoding::Png
    } else {
        return Err("neither JPEG nor PNG".into());
    };
    let (w, h) = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| e.to_string())?
        .into_dimensions()
        .map_err(|e| e.to_string())?;
    Ok((encoding, w, h))
}

/// Decodes JPEG/PNG bytes to 8-bit pixels, keeping grey images grey: (pixels, w, h, channels).
pub fn decode_u8(bytes: &[u8]) -> Result<(Vec<u8>, u32, u32, u32), String> {
    let img = image::load_from_memory(bytes).map_err(|e| e.to_string())?;
    let (w, h) = (img.width(), img.height());
    Ok(if img.color().has_color() {
        (img.into_rgb8().into_raw(), w, h, 3)
    } else {
        (img.into_luma8().into_raw(), w, h, 1)
    })
}

/// Decodes a 16-bit grey PNG (depth in millimetres) to little-endian u16 bytes: (bytes, w, h).
pub fn decode_depth_png(bytes: &[u8]) -> Result<(Vec<u16>, u32, u32), String> {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .map_err(|e| e.to_string())?;
    let (w, h) = (img.width(), img.height());
    match img {
        image::DynamicImage::ImageLuma16(b) => Ok((b.into_raw(), w, h)),
        other => Err(format!(
            "depth must be a 16-bit grey PNG, found {:?}",
            other.color()
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_resize_averages_blocks() {
        // 4x2 grey -> 2x1: each output is the mean of a 2x2 block.
        let src = [0u8, 10, 100, 200, 20, 30, 50, 250];
        assert_eq!(area_resize(&src, 4, 2, 1, 2, 1), vec![15, 150]);
        // 3 -> 2 columns: weights 2/3, 1/3 and 1/3, 2/3.
        let src = [0u8, 90, 180];
        assert_eq!(area_resize(&src, 3, 1, 1, 2, 1), vec![30, 150]);
        // RGB keeps channels apart.
        let src = [255u8, 0, 0, 0, 0, 255];
        assert_eq!(area_resize(&src, 2, 1, 3, 1, 1), vec![128, 0, 128]);
    }

    #[test]
    fn jpeg_roundtrip_size() {
        let px: Vec<u8> = (0..64 * 48).map(|i| (i % 251) as u8).collect();
        let jpg = encode_jpeg(&px, 64, 48, 1, 90).unwrap();
        assert_eq!(sniff(&jpg).unwrap(), (v1::ImageEncoding::Jpeg, 64, 48));
        let (back, w, h, c) = decode_u8(&jpg).unwrap();
        assert_eq!((back.len(), w, h, c), (64 * 48, 64, 48, 1));
    }
}
