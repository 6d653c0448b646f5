//! Depth image payloads of `egovox.v1.DepthFrame`: raw little-endian u16 millimetres or the same
//! values as a 16-bit grey PNG. Consumers call [`decode_depth_mm`] and never look at the
//! encoding; producers pick one with [`encode_depth_mm`].

use std::io::Cursor;

use crate::v1;
use image::ImageEncoder;

/// Why a depth payload could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DepthError {
    /// The encoding field names no known encoding.
    #[error("unknown depth encoding {0}")]
    UnknownEncoding(i32),
    /// Raw payload of the wrong length.
    #[error("raw depth payload has {found} bytes, {width}x{height} u16 needs {expected}")]
    BadLength {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Bytes needed.
        expected: usize,
        /// Bytes found.
        found: usize,
    },
    /// The PNG could not be decoded, or is not 16-bit grey of the stated size.
    #[error("depth PNG: {0}")]
    Png(String),
}

/// Millimetres of a depth frame, row-major (0 = no depth), whatever its encoding.
pub fn decode_depth_mm(frame: &v1::DepthFrame) -> Result<Vec<u16>, DepthError> {
    let (w, h) = (frame.width, frame.height);
    match v1::DepthEncoding::try_from(frame.encoding) {
        Ok(v1::DepthEncoding::U16Mm) => {
            // u32 x u32 x 2 overflows 64 bits; such sizes saturate (no payload is that long).
            let expected = (w as usize * h as usize).saturating_mul(2);
            if frame.data.len() != expected {
                return Err(DepthError::BadLength {
                    width: w,
                    height: h,
                    expected,
                    found: frame.data.len(),
                });
            }
            Ok(frame
                .data
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect())
        }
        Ok(v1::DepthEncoding::PngU16Mm) => {
            let img = image::load_from_memory_with_format(&frame.data, image::ImageFormat::Png)
                .map_err(|e| DepthError::Png(e.to_string()))?;
            if (img.width(), img.height()) != (w, h) {
                return Err(DepthError::Png(format!(
                    "image is {}x{}, the frame says {w}x{h}",
                    img.width(),
                    img.height()
                )));
            }
            match img {
                image::DynamicImage::ImageLuma16(b) => Ok(b.into_raw()),
                other => Err(DepthError::Png(format!(
                    "expected 16-bit grey, found {:?}",
                    other.color()
                ))),
            }
        }
        _ => Err(DepthError::UnknownEncoding(frame.encoding)),
    }
}

/// Encodes millimetres (`w * h` values) as `encoding`'s payload. PNG uses the best deflate level
/// with adaptive row filters: smooth depth shrinks about 2.5x against zstd on raw values.
pub fn encode_depth_mm(
    mm: &[u16],
    w: u32,
    h: u32,
    encoding: v1::DepthEncoding,
) -> Result<Vec<u8>, DepthError> {
    let expected = w as usize * h as usize;
    if mm.len() != expected {
        return Err(DepthError::BadLength {
            width: w,
            height: h,
            expected: expected * 2,
            found: mm.len() * 2,
        });
    }
    match encoding {
        v1::DepthEncoding::U16Mm => Ok(mm.iter().flat_map(|v| v.to_le_bytes()).collect()),
        v1::DepthEncoding::PngU16Mm => {
            // The encoder takes 16-bit samples in native byte order (PNG itself is big-endian).
            let ne: Vec<u8> = mm.iter().flat_map(|v| v.to_ne_bytes()).collect();
            let mut out = Vec::with_capacity(ne.len() / 3);
            image::codecs::png::PngEncoder::new_with_quality(
                Cursor::new(&mut out),
                image::codecs::png::CompressionType::Best,
                image::codecs::png::FilterType::Adaptive,
            )
            .write_image(&ne, w, h, image::ExtendedColorType::L16)
            .map_err(|e| DepthError::Png(e.to_string()))?;
            Ok(out)
        }
        v1::DepthEncoding::Unspecified => Err(DepthError::UnknownEncoding(encoding as i32)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(encoding: v1::DepthEncoding, data: Vec<u8>, w: u32, h: u32) -> v1::DepthFrame {
        v1::DepthFrame {
            encoding: encoding as i32,
            width: w,
            height: h,
            data,
            ..Default::default()
        }
    }

    #[test]
    fn both_encodings_round_trip_exactly() {
        let (w, h) = (37u32, 23u32);
        let mm: Vec<u16> = (0..w * h)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 16) as u16)
            .collect();
        for enc in [v1::DepthEncoding::U16Mm, v1::DepthEncoding::PngU16Mm] {
            let data = encode_depth_mm(&mm, w, h, enc).unwrap();
            assert_eq!(
                decode_depth_mm(&frame(enc, data, w, h)).unwrap(),
                mm,
                "{enc:?}"
            );
        }
    }

    #[test]
    fn png_is_smaller_than_raw_on_smooth_depth() {
        let (w, h) = (240u32, 240u32);
        let mm: Vec<u16> = (0..w * h)
            .map(|i| (1500.0 + 800.0 * ((i % w) as f32 / 60.0).sin() + (i / w) as f32 * 3.0) as u16)
            .collect();
        let png = encode_depth_mm(&mm, w, h, v1::DepthEncoding::PngU16Mm).unwrap();
        assert!(png.len() * 4 < mm.len() * 2, "{} bytes", png.len());
    }

    /// Found by review of the proto_decode fuzz target's path: width x height x 2 overflowed
    /// 64 bits for a u32::MAX square (a panic with overflow checks).
    #[test]
    fn huge_sizes_are_bad_lengths() {
        let f = frame(v1::DepthEncoding::U16Mm, vec![0; 8], u32::MAX, u32::MAX);
        assert!(matches!(
            decode_depth_mm(&f),
            Err(DepthError::BadLength {
                expected: usize::MAX,
                found: 8,
                ..
            })
        ));
    }

    #[test]
    fn bad_payloads_are_named() {
        let err = decode_depth_mm(&frame(v1::DepthEncoding::U16Mm, vec![0; 5], 2, 2)).unwrap_err();
        assert!(err.to_string().contains("5 bytes"), "{err}");
        let err =
            decode_depth_mm(&frame(v1::DepthEncoding::PngU16Mm, vec![1, 2, 3], 2, 2)).unwrap_err();
        assert!(err.to_string().starts_with("depth PNG"), "{err}");
        let mut f = frame(v1::DepthEncoding::U16Mm, vec![0; 8], 2, 2);
        f.encoding = 77;
        assert!(matches!(
            decode_depth_mm(&f),
            Err(DepthError::UnknownEncoding(77))
        ));
        // An 8-bit PNG is not depth.
        let mut png = Vec::new();
        image::codecs::png::PngEncoder::new(Cursor::new(&mut png))
            .write_image(&[1, 2, 3, 4], 2, 2, image::ExtendedColorType::L8)
            .unwrap();
        let err = decode_depth_mm(&frame(v1::DepthEncoding::PngU16Mm, png, 2, 2)).unwrap_err();
        assert!(err.to_string().contains("16-bit grey"), "{err}");
    }
}
