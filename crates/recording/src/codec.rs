//! Chunk compression: zstd and lz4 (frame format) as the MCAP spec names them, or none.

use std::io::{self, Read, Write};

use serde::{Deserialize, Serialize};

/// How the writer compresses chunks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// Zstandard, the MCAP default: good ratio, fast decode.
    #[default]
    Zstd,
    /// LZ4 frames: faster, larger.
    Lz4,
    /// Stored uncompressed.
    None,
}

impl Compression {
    /// The chunk `compression` string of the MCAP spec: `zstd`, `lz4` or empty.
    pub fn mcap_name(self) -> &'static str {
        match self {
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
            Compression::None => "",
        }
    }

    /// The codec for an MCAP chunk `compression` string, if supported.
    pub fn from_mcap_name(name: &str) -> Option<Self> {
        match name {
            "zstd" => Some(Compression::Zstd),
            "lz4" => Some(Compression::Lz4),
            "" => Some(Compression::None),
            _ => None,
        }
    }
}

/// Reusable compression state of a writer.
pub(crate) struct ChunkCompressor {
    kind: Compression,
    zstd: Option<zstd::bulk::Compressor<'static>>,
}

impl ChunkCompressor {
    /// `zstd_level` applies to zstd only; lz4 always runs in its fast mode. Single-threaded,
    /// so the output depends only on the input and the level.
    pub(crate) fn new(kind: Compression, zstd_level: i32) -> io::Result<Self> {
        let zstd = match kind {
            Compression::Zstd => Some(zstd::bulk::Compressor::new(zstd_level)?),
            _ => None,
        };
        Ok(Self { kind, zstd })
    }

    /// Compresses `src` into `dst` (cleared first). Not called for [`Compression::None`].
    pub(crate) fn compress(&mut self, src: &[u8], dst: &mut Vec<u8>) -> io::Result<()> {
        dst.clear();
        match (self.kind, self.zstd.as_mut()) {
            (Compression::Zstd, Some(z)) => {
                dst.reserve(zstd::zstd_safe::compress_bound(src.len()));
                z.compress_to_buffer(src, dst)?;
                Ok(())
            }
            (Compression::Lz4, _) => {
                // Level 0 is lz4's fast mode; levels >= 3 switch to LZ4HC, ~30x slower.
                let mut enc = lz4::EncoderBuilder::new()
                    .level(0)
                    // No block checksums: the chunk CRC covers the data, and some MCAP readers
                    // reject lz4 block checksums.
                    .block_checksum(lz4::liblz4::BlockChecksum::NoBlockChecksum)
                    .content_size(src.len() as u64)
                    .build(std::mem::take(dst))?;
                enc.write_all(src)?;
                let (out, res) = enc.finish();
                *dst = out;
                res
            }
            _ => {
                dst.extend_from_slice(src);
                Ok(())
            }
        }
    }
}

/// Reusable decompression state of a reader.
#[derive(Default)]
pub(crate) struct ChunkDecompressor {
    zstd: Option<zstd::bulk::Decompressor<'static>>,
}

/// Largest uncompressed chunk the reader accepts (a guard against absurd sizes in damaged files).
pub(crate) const MAX_UNCOMPRESSED_CHUNK: u64 = 1 << 34;

impl ChunkDecompressor {
    /// Decompresses `src` (an MCAP chunk's records) into `dst`, which must end up holding exactly
    /// `uncompressed_size` bytes. Errors are plain strings; the caller adds offset and path.
    pub(crate) fn decompress(
        &mut self,
        compression: &str,
        src: &[u8],
        uncompressed_size: u64,
        dst: &mut Vec<u8>,
    ) -> Result<(), String> {
        dst.clear();
        if uncompressed_size > MAX_UNCOMPRESSED_CHUNK {
            return Err(format!(
                "chunk claims {uncompressed_size} uncompressed bytes"
            ));
        }
        let size = uncompressed_size as usize;
        let Some(kind) = Compression::from_mcap_name(compression) else {
            return Err(format!("unsupported chunk compression `{compression}`"));
        };
        if kind != Compression::None {
            dst.try_reserve_exact(size)
                .map_err(|_| format!("cannot allocate {size} bytes for a chunk"))?;
        }
        match kind {
            Compression::None => {
                if src.len() != size {
                    return Err(format!(
                        "uncompressed chunk holds {} bytes but claims {size}",
                        src.len()
                    ));
                }
                dst.extend_from_slice(src);
            }
            Compression::Zstd => {
                if self.zstd.is_none() {
                    self.zstd = Some(
                        zstd::bulk::Decompressor::new()
                            .map_err(|e| format!("cannot start zstd: {e}"))?,
                    );
                }
                let Some(z) = self.zstd.as_mut() else {
                    return Err("zstd decoder unavailable".into());
                };
                z.decompress_to_buffer(src, dst)
                    .map_err(|e| format!("zstd chunk does not decompress: {e}"))?;
            }
            Compression::Lz4 => {
                let dec = lz4::Decoder::new(src)
                    .map_err(|e| format!("lz4 chunk does not decompress: {e}"))?;
                // One byte more than expected reveals an oversized stream.
                dec.take(uncompressed_size + 1)
                    .read_to_end(dst)
                    .map_err(|e| format!("lz4 chunk does not decompress: {e}"))?;
            }
        }
        if dst.len() != size {
            return Err(format!(
                "chunk decompresses to {} bytes but claims {size}",
                dst.len()
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_codec_roundtrips() {
        let src: Vec<u8> = (0..100_000u32)
            .map(|i| (i % 251) as u8 ^ (i / 1000) as u8)
            .collect();
        for kind in [Compression::Zstd, Compression::Lz4, Compression::None] {
            let mut c = ChunkCompressor::new(kind, 3).unwrap();
            let mut packed = Vec::new();
            c.compress(&src, &mut packed).unwrap();
            if kind != Compression::None {
                assert!(packed.len() < src.len(), "{kind:?} did not compress");
            }
            let mut d = ChunkDecompressor::default();
            let mut out = Vec::new();
            d.decompress(kind.mcap_name(), &packed, src.len() as u64, &mut out)
                .unwrap();
            assert_eq!(out, src, "{kind:?}");
            // A wrong size claim is caught.
            let err = d
                .decompress(kind.mcap_name(), &packed, src.len() as u64 - 1, &mut out)
                .unwrap_err();
            assert!(err.contains("bytes"), "{kind:?}: {err}");
        }
    }

    #[test]
    fn garbage_is_an_error() {
        let mut d = ChunkDecompressor::default();
        let mut out = Vec::new();
        assert!(
            d.decompress("zstd", b"not zstd at all", 100, &mut out)
                .is_err()
        );
        assert!(
            d.decompress("lz4", b"not lz4 at all", 100, &mut out)
                .is_err()
        );
        assert!(
            d.decompress("brotli", b"x", 1, &mut out)
                .unwrap_err()
                .contains("brotli")
        );
        assert!(d.decompress("zstd", b"x", u64::MAX, &mut out).is_err());
    }
}
