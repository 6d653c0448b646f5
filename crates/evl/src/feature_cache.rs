//! Encoder outputs of recent frames, so that overlapping snippets encode each frame once.
//!
//! A 10-frame snippet every 0.5 s shares 5 frames with the one before, every 0.1 s 9 of 10: the
//! lifter node keeps the per-frame features here and the model encodes only the frames it has
//! not seen. An entry is keyed by the stream, the frame time and a 64-bit hash of the frame's
//! pixels, so a different image at a time already seen (a looped replay, another recording) is
//! encoded again. The cpu model's encoder works on each frame alone (convolutions and group
//! norms within a frame), so a cached frame's features are those the frame gets in any batch.

use std::collections::{HashMap, VecDeque};

use candle_core::Tensor;
use egovox_geom::Stream;

/// Identity of an encoded frame.
type FrameKey = (Stream, i64, u64);

/// The features of recent frames, at most `capacity` per stream (oldest dropped first).
#[derive(Debug)]
pub struct FrameFeatureCache {
    entries: HashMap<FrameKey, Tensor>,
    order: VecDeque<FrameKey>,
    capacity: usize,
    /// Frames found here.
    pub hits: u64,
    /// Frames encoded.
    pub misses: u64,
}

impl FrameFeatureCache {
    /// A cache of `capacity` frames per stream (two snippets' worth covers any stride).
    pub fn new(capacity: usize) -> Self {
        Self {
            entries: HashMap::new(),
            order: VecDeque::new(),
            capacity: capacity.max(1),
            hits: 0,
            misses: 0,
        }
    }

    /// The features of each of `images`' frames (`(T, C, H, W)`, times `times_ns`) as
    /// `(T, F, h, w)`: cached ones reused, the others encoded together by `encode` (a batch of
    /// the missing frames in order) and kept.
    pub fn features<E>(
        &mut self,
        stream: Stream,
        images: &Tensor,
        times_ns: &[i64],
        encode: impl FnOnce(&Tensor) -> Result<Tensor, E>,
    ) -> Result<Tensor, E>
    where
        E: From<candle_core::Error>,
    {
        let t = images.dim(0)?;
        let mut keys = Vec::with_capacity(t);
        let mut missing = Vec::new();
        for i in 0..t {
            let pixels: Vec<f32> = images.get(i)?.flatten_all()?.to_vec1()?;
            let time = times_ns.get(i).copied().unwrap_or(i64::MIN);
            let key = (stream, time, pixel_hash(&pixels));
            if !self.entries.contains_key(&key) && !missing.contains(&i) {
                missing.push(i);
            }
            keys.push(key);
        }
        self.hits += (t - missing.len()) as u64;
        self.misses += missing.len() as u64;
        if !missing.is_empty() {
            let idx: Vec<u32> = missing.iter().map(|&i| i as u32).collect();
            let idx = Tensor::from_vec(idx, missing.len(), images.device())?;
            let encoded = encode(&images.index_select(&idx, 0)?)?;
            for (j, &i) in missing.iter().enumerate() {
                if self.entries.insert(keys[i], encoded.get(j)?).is_none() {
                    self.order.push_back(keys[i]);
                }
            }
        }
        let parts: Vec<&Tensor> = keys.iter().map(|k| &self.entries[k]).collect();
        let out = Tensor::stack(&parts, 0)?;
        self.evict(stream);
        Ok(out)
    }

    /// Drops the oldest frames of `stream` beyond the capacity.
    fn evict(&mut self, stream: Stream) {
        let mut n = self.order.iter().filter(|k| k.0 == stream).count();
        let mut i = 0;
        while n > self.capacity && i < self.order.len() {
            if self.order[i].0 == stream {
                if let Some(k) = self.order.remove(i) {
                    self.entries.remove(&k);
                }
                n -= 1;
            } else {
                i += 1;
            }
        }
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether no frame is held.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

/// FNV-1a over the pixels' bit patterns.
fn pixel_hash(pixels: &[f32]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in pixels {
        h = (h ^ u64::from(p.to_bits())).wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// A stand-in encoder that records how many frames it was given.
    fn frames(values: &[f32]) -> Tensor {
        let v: Vec<f32> = values.iter().flat_map(|&x| [x, x + 0.5]).collect();
        Tensor::from_vec(v, (values.len(), 1, 1, 2), &Device::Cpu).unwrap()
    }

    #[test]
    fn each_frame_is_encoded_once_and_changed_frames_again() {
        let mut cache = FrameFeatureCache::new(4);
        let mut encoded = Vec::new();
        let mut run = |cache: &mut FrameFeatureCache, vals: &[f32], times: &[i64]| {
            let imgs = frames(vals);
            let out = cache
                .features(Stream::Rgb, &imgs, times, |x| {
                    encoded.push(x.dim(0)?);
                    x.affine(2.0, 0.0)
                })
                .unwrap();
            let want = imgs.affine(2.0, 0.0).unwrap();
            assert_eq!(out.dims(), want.dims());
            assert_eq!(
                out.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                want.flatten_all().unwrap().to_vec1::<f32>().unwrap()
            );
        };
        run(&mut cache, &[1.0, 2.0, 3.0], &[10, 20, 30]);
        run(&mut cache, &[2.0, 3.0, 4.0], &[20, 30, 40]);
        // Same time, other pixels: encoded again.
        run(&mut cache, &[3.0, 9.0], &[30, 40]);
        assert_eq!(encoded, [3, 1, 1]);
        assert_eq!((cache.hits, cache.misses), (3, 5));
        assert_eq!(cache.len(), 4, "capacity per stream");
    }
}
