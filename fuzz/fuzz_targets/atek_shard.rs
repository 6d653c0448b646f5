//! ATEK WebDataset shards (tar members grouped into samples) and the torch.save tensors inside
//! them: any bytes give samples or errors, never a panic, a hang or an unbounded allocation; a
//! parsed sample's per-frame lists agree with its timestamps.

#![no_main]

use egovox_aria::atek::AtekSample;
use egovox_aria::{torch, wds};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    // The bytes as one torch file...
    if let Ok(v) = torch::load(data)
        && let Ok(t) = v.into_tensor()
    {
        assert_eq!(t.bytes().len(), t.numel() * t.dtype.size());
    }
    // ...and as a shard.
    let read = wds::read_shard_from(data);
    for s in &read.samples {
        if let Ok(a) = AtekSample::parse(s) {
            for c in &a.cameras {
                assert_eq!(c.jpeg.len(), c.timestamps_ns.len());
                assert_eq!(c.exposure_s.len(), c.timestamps_ns.len());
            }
            if let Some(p) = &a.semidense {
                assert_eq!(p.frames.len(), p.timestamps_ns.len());
            }
        }
    }
});
