//! Payloads of `egovox.v1.Volume`: channels-first `(c, z, y, x)` voxel values, x fastest,
//! little-endian f32 (or f16/u8), optionally zstd-compressed. [`encode_volume_f32`] and
//! [`decode_volume_f32`] are the only places that know the byte layout.

use std::io::Read;

use crate::v1;

/// Most values a volume may hold (1 GiB as f32). The released EVL lifter writes 66 channels of
/// 96^3 voxels, 58 million values.
pub const MAX_VOLUME_VALUES: usize = 1 << 28;

/// Why a volume payload could not be read.
#[derive(Debug, thiserror::Error)]
pub enum VolumeError {
    /// No grid, or a grid with a zero dimension.
    #[error("volume without a usable grid ({0})")]
    Grid(String),
    /// The dtype is not one egovox writes.
    #[error("volume dtype {0} is not supported (f32, f16, u8)")]
    DType(i32),
    /// The compression is unknown or the zstd frame is damaged.
    #[error("volume payload: {0}")]
    Compression(String),
    /// The decoded payload does not hold channels x nz x ny x nx values.
    #[error(
        "volume payload has {found} bytes, {channels} x {nz} x {ny} x {nx} values need {expected}"
    )]
    BadLength {
        /// Channels.
        channels: u32,
        /// Grid size along z.
        nz: u32,
        /// Grid size along y.
        ny: u32,
        /// Grid size along x.
        nx: u32,
        /// Bytes needed.
        expected: usize,
        /// Bytes found.
        found: usize,
    },
    /// More values than one volume may hold (the product of the sizes, possibly overflowing).
    #[error("volume of {channels} x {nz} x {ny} x {nx} values is over the limit of {limit} values")]
    TooLarge {
        /// Channels.
        channels: u32,
        /// Grid size along z.
        nz: u32,
        /// Grid size along y.
        ny: u32,
        /// Grid size along x.
        nx: u32,
        /// [`MAX_VOLUME_VALUES`].
        limit: usize,
    },
    /// NaN or infinite values.
    #[error("volume holds {0} non-finite values")]
    NonFinite(usize),
}

/// A volume message of `values` (`channels * nz * ny * nx` f32, channels-first, x fastest).
/// zstd level 1 keeps the hot path cheap; occupancy volumes shrink several times with it.
pub fn encode_volume_f32(
    header: v1::Header,
    grid: v1::GridSpec,
    channels: u32,
    values: &[f32],
    kind: &str,
    compress: bool,
) -> Result<v1::Volume, VolumeError> {
    let expected = channels as usize * grid.nx as usize * grid.ny as usize * grid.nz as usize;
    if values.len() != expected {
        return Err(VolumeError::BadLength {
            channels,
            nz: grid.nz,
            ny: grid.ny,
            nx: grid.nx,
            expected: expected * 4,
            found: values.len() * 4,
        });
    }
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let (data, compression) = if compress {
        let z = zstd::bulk::compress(&raw, 1)
            .map_err(|e| VolumeError::Compression(format!("zstd: {e}")))?;
        (z, v1::Compression::Zstd)
    } else {
        (raw, v1::Compression::None)
    };
    Ok(v1::Volume {
        header: Some(header),
        grid: Some(grid),
        channels,
        dtype: v1::DType::DtypeF32 as i32,
        compression: compression as i32,
        data,
        kind: kind.to_string(),
        window_start_ns: 0,
        window_end_ns: 0,
    })
}

/// The values of a volume as f32, checked for size and finiteness.
pub fn decode_volume_f32(vol: &v1::Volume) -> Result<Vec<f32>, VolumeError> {
    let g = vol
        .grid
        .as_ref()
        .ok_or_else(|| VolumeError::Grid("missing".into()))?;
    if g.nx == 0 || g.ny == 0 || g.nz == 0 || vol.channels == 0 {
        return Err(VolumeError::Grid(format!(
            "{} channels of {}x{}x{}",
            vol.channels, g.nx, g.ny, g.nz
        )));
    }
    let n = [vol.channels, g.nz, g.ny, g.nx]
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d as usize))
        .filter(|&n| n <= MAX_VOLUME_VALUES)
        .ok_or(VolumeError::TooLarge {
            channels: vol.channels,
            nz: g.nz,
            ny: g.ny,
            nx: g.nx,
            limit: MAX_VOLUME_VALUES,
        })?;
    let elem = match v1::DType::try_from(vol.dtype) {
        Ok(v1::DType::DtypeF32) => 4,
        Ok(v1::DType::DtypeF16) => 2,
        Ok(v1::DType::DtypeU8) => 1,
        _ => return Err(VolumeError::DType(vol.dtype)),
    };
    let raw = match v1::Compression::try_from(vol.compression) {
        Ok(v1::Compression::None) => std::borrow::Cow::Borrowed(vol.data.as_slice()),
        Ok(v1::Compression::Zstd) => std::borrow::Cow::Owned(decompress(&vol.data, n * elem)?),
        Err(_) => {
            return Err(VolumeError::Compression(format!(
                "unknown compression {}",
                vol.compression
            )));
        }
    };
    if raw.len() != n * elem {
        return Err(VolumeError::BadLength {
            channels: vol.channels,
            nz: g.nz,
            ny: g.ny,
            nx: g.nx,
            expected: n * elem,
            found: raw.len(),
        });
    }
    let values: Vec<f32> = match elem {
        4 => raw
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        2 => raw
            .chunks_exact(2)
            .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
            .collect(),
        _ => raw.iter().map(|&b| f32::from(b) / 255.0).collect(),
    };
    let bad = values.iter().filter(|v| !v.is_finite()).count();
    if bad > 0 {
        return Err(VolumeError::NonFinite(bad));
    }
    Ok(values)
}

/// Decompresses a zstd payload that must hold `expected` bytes, allocating no more than the
/// frame turns out to hold (a few bytes can claim gigabytes).
fn decompress(data: &[u8], expected: usize) -> Result<Vec<u8>, VolumeError> {
    let zstd_err = |e: std::io::Error| VolumeError::Compression(format!("zstd: {e}"));
    // What the encoder writes: one frame that states the right size, decoded in one go.
    if matches!(zstd::zstd_safe::get_frame_content_size(data), Ok(Some(s)) if s == expected as u64)
    {
        return zstd::bulk::decompress(data, expected).map_err(zstd_err);
    }
    // Anything else (no size in the header, several frames, a wrong size): read at most one
    // byte more than needed, so the length check below reports the mismatch.
    let mut out = Vec::new();
    zstd::stream::read::Decoder::new(data)
        .map_err(zstd_err)?
        .take(expected as u64 + 1)
        .read_to_end(&mut out)
        .map_err(zstd_err)?;
    Ok(out)
}

/// IEEE 754 half to single precision.
fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let man = u32::from(h & 0x3ff);
    let bits = match (exp, man) {
        (0, 0) => sign,
        (0, m) => {
            // Subnormal: normalise the mantissa.
            let shift = m.leading_zeros() - 21;
            sign | ((113 - shift) << 23) | (((m << shift) & 0x3ff) << 13)
        }
        (31, m) => sign | 0x7f80_0000 | (m << 13),
        (e, m) => sign | ((e + 112) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by review of the proto_decode fuzz target's path: channels x nz x ny x nx
    /// overflowed usize (a panic with overflow checks, a wrapped size without), and the claimed
    /// size was the zstd output buffer's capacity, whatever the frame held.
    #[test]
    fn absurd_sizes_are_errors() {
        let grid = |n: u32| v1::GridSpec {
            nx: n,
            ny: n,
            nz: n,
            ..Default::default()
        };
        let mut vol =
            encode_volume_f32(v1::Header::default(), grid(4), 1, &[0.5; 64], "k", true).unwrap();
        assert_eq!(decode_volume_f32(&vol).unwrap(), vec![0.5; 64]);
        vol.grid = Some(grid(u32::MAX));
        vol.channels = u32::MAX;
        let e = decode_volume_f32(&vol).unwrap_err();
        assert!(
            matches!(
                e,
                VolumeError::TooLarge {
                    limit: MAX_VOLUME_VALUES,
                    ..
                }
            ),
            "{e}"
        );
        // Within the limit, the 256 bytes the frame holds are all that is read.
        vol.grid = Some(grid(512));
        vol.channels = 1;
        let e = decode_volume_f32(&vol).unwrap_err();
        assert!(
            matches!(
                e,
                VolumeError::BadLength {
                    expected: 536_870_912,
                    found: 256,
                    ..
                }
            ),
            "{e}"
        );
    }

    fn grid(n: u32) -> v1::GridSpec {
        v1::GridSpec {
            nx: n,
            ny: n,
            nz: n,
            ..Default::default()
        }
    }

    #[test]
    fn f32_round_trips_with_and_without_zstd() {
        let values: Vec<f32> = (0..2 * 27).map(|i| i as f32 * 0.25 - 3.0).collect();
        for compress in [false, true] {
            let v = encode_volume_f32(v1::Header::default(), grid(3), 2, &values, "t", compress)
                .unwrap();
            assert_eq!(decode_volume_f32(&v).unwrap(), values);
        }
    }

    #[test]
    fn half_and_bytes_decode() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24));
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        let v = v1::Volume {
            grid: Some(grid(1)),
            channels: 1,
            dtype: v1::DType::DtypeU8 as i32,
            data: vec![255],
            ..Default::default()
        };
        assert_eq!(decode_volume_f32(&v).unwrap(), vec![1.0]);
    }

    #[test]
    fn bad_volumes_are_named() {
        let mut v =
            encode_volume_f32(v1::Header::default(), grid(2), 1, &[0.5; 8], "t", false).unwrap();
        v.data.truncate(30);
        let e = decode_volume_f32(&v).unwrap_err().to_string();
        assert!(e.contains("30 bytes") && e.contains("need 32"), "{e}");
        let mut v =
            encode_volume_f32(v1::Header::default(), grid(2), 1, &[0.5; 8], "t", false).unwrap();
        v.data[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(
            decode_volume_f32(&v),
            Err(VolumeError::NonFinite(1))
        ));
        v.grid = None;
        assert!(matches!(decode_volume_f32(&v), Err(VolumeError::Grid(_))));
        let mut v =
            encode_volume_f32(v1::Header::default(), grid(2), 1, &[0.5; 8], "t", true).unwrap();
        v.data[5] ^= 0xff;
        v.data.truncate(v.data.len() - 2);
        assert!(decode_volume_f32(&v).is_err());
        assert!(
            encode_volume_f32(v1::Header::default(), grid(2), 1, &[0.5; 7], "t", false).is_err()
        );
    }
}
