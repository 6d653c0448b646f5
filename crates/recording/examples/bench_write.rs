//! Write and read throughput of the recorder: `cargo run --release -p egovox-recording --example bench_write [DIR]`.
//!
//! Prints one row per (payload, compression): MB/s of payload written through `write` +
//! `finish`, the compression ratio, and MB/s read back in log-time order.

use std::time::Instant;

use egovox_recording::{Compression, RecordingReader, RecordingWriter, WriterOptions};

fn noise(seed: u64, len: usize) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect()
}

/// A camera-like image: smooth gradient plus a little sensor noise (compressible, not trivially).
fn camera_like(frame: u64, len: usize) -> Vec<u8> {
    let n = noise(frame, len);
    (0..len)
        .map(|i| ((i % 640) as u64 / 3 + frame) as u8 ^ (n[i] & 0x07))
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = match std::env::args().nth(1) {
        Some(d) => std::path::PathBuf::from(d),
        None => std::env::temp_dir(),
    };
    let frame_len = 640 * 480;
    let frames = 1000u64;
    println!(
        "{:<12} {:<6} {:>10} {:>8} {:>10}",
        "payload", "codec/threads", "write MB/s", "ratio", "read MB/s"
    );
    for (label, make) in [
        ("random", noise as fn(u64, usize) -> Vec<u8>),
        ("camera-like", camera_like),
    ] {
        let payloads: Vec<Vec<u8>> = (0..64).map(|i| make(i, frame_len)).collect();
        for (compression, threads) in [
            (Compression::Zstd, 0),
            (Compression::Zstd, 2),
            (Compression::Lz4, 0),
            (Compression::None, 0),
        ] {
            let path = dir.join(format!("bench-{label}-{compression:?}.mcap"));
            let t = Instant::now();
            let options = WriterOptions::default()
                .with_compression(compression)
                .with_compression_threads(threads);
            let mut w = RecordingWriter::create(&path, options)?;
            for i in 0..frames {
                let topic = if i % 2 == 0 {
                    "sensor/slam-left/frame"
                } else {
                    "sensor/slam-right/frame"
                };
                w.write(
                    topic,
                    "egovox.v1.CameraFrame",
                    i * 1_000_000,
                    i * 1_000_000,
                    &payloads[(i % 64) as usize],
                )?;
            }
            let s = w.finish()?;
            let secs = t.elapsed().as_secs_f64();
            let mb = s.payload_bytes as f64 / 1e6;
            let t = Instant::now();
            let r = RecordingReader::open(&path)?;
            let mut bytes = 0usize;
            for m in r.messages() {
                bytes += m?.data.len();
            }
            let rsecs = t.elapsed().as_secs_f64();
            println!(
                "{label:<12} {:<6} {:>10.0} {:>8.2} {:>10.0}",
                format!("{compression:?}/{threads}"),
                mb / secs,
                s.payload_bytes as f64 / s.file_bytes as f64,
                bytes as f64 / 1e6 / rsecs
            );
            std::fs::remove_file(&path)?;
        }
    }
    Ok(())
}
