//! Damaged files: truncation, corruption, garbage and files that are not MCAP at all.

mod common;

use std::path::Path;

use common::*;
use egovox_recording::testgen::{self, TestRecordingSpec};
use egovox_recording::{Compression, RecordingError, RecordingReader, WriterOptions};

/// `summary_start` from the footer of a complete file.
fn summary_start(bytes: &[u8]) -> usize {
    let footer = &bytes[bytes.len() - 8 - 20..bytes.len() - 8];
    u64::from_le_bytes(footer[..8].try_into().unwrap()) as usize
}

fn write_prefix(dir: &Path, name: &str, bytes: &[u8], cut: usize) -> std::path::PathBuf {
    let p = dir.join(format!("{name}-{cut}.mcap"));
    std::fs::write(&p, &bytes[..cut]).unwrap();
    p
}

#[test]
fn truncation_recovers_exactly_the_complete_chunks() {
    let dir = tempfile::tempdir().unwrap();
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let full = dir.path().join(format!("full-{compression:?}.mcap"));
        let spec = TestRecordingSpec {
            seconds: 3.0,
            writer: WriterOptions::default()
                .with_chunk_size(256 << 10)
                .with_compression(compression),
            ..Default::default()
        };
        testgen::write_test_recording(&full, &spec).unwrap();
        let bytes = std::fs::read(&full).unwrap();
        let reader = RecordingReader::open(&full).unwrap();
        let chunks = reader.chunks();
        assert!(
            chunks.len() >= 8,
            "{compression:?}: {} chunks",
            chunks.len()
        );
        let all: Vec<_> = reader.messages().map(|m| m.unwrap()).collect();
        let summary_at = summary_start(&bytes);

        let cuts = [
            ("early", (chunks[1].offset + chunks[1].length / 2) as usize),
            ("mid", bytes.len() / 2),
            ("before-summary", summary_at - 1),
            ("no-end-magic", bytes.len() - 1),
        ];
        for (what, cut) in cuts {
            let expected: u64 = chunks
                .iter()
                .filter(|c| (c.offset + c.length) as usize <= cut)
                .map(|c| c.message_count)
                .sum();
            let path = write_prefix(dir.path(), what, &bytes, cut);
            let (reader, events) = capture_events(|| RecordingReader::open(&path).unwrap());
            let rec = reader
                .recovery()
                .unwrap_or_else(|| panic!("{compression:?} {what}: no recovery"));
            assert_eq!(
                rec.messages_recovered, expected,
                "{compression:?} {what} cut {cut}"
            );
            assert_eq!(rec.file_len, cut as u64);
            assert!(
                rec.valid_up_to_offset <= cut as u64,
                "{compression:?} {what}"
            );
            assert!(!reader.is_indexed());
            assert_eq!(reader.message_count(), expected);
            assert_eq!(reader.recording_id(), Some("testgen"));
            // The warning names the offset where the data stops.
            let warn = events
                .iter()
                .find(|e| {
                    e.level == tracing::Level::WARN && e.fields.contains_key("valid_up_to_offset")
                })
                .unwrap_or_else(|| panic!("{what}: no warning in {events:?}"));
            let logged: u64 = warn.fields["valid_up_to_offset"].parse().unwrap();
            assert_eq!(logged, rec.valid_up_to_offset);
            assert!(logged <= cut as u64);
            // Complete chunks are a prefix of the log-time order here (written in order).
            let got: Vec<_> = reader.messages().map(|m| m.unwrap()).collect();
            assert_eq!(got.len() as u64, expected);
            assert_eq!(got[..], all[..expected as usize], "{compression:?} {what}");
        }
        // Cut just before the summary: every message survives.
        let path = write_prefix(dir.path(), "all", &bytes, summary_at - 1);
        assert_eq!(
            RecordingReader::open(&path).unwrap().message_count(),
            all.len() as u64
        );
    }
}

#[test]
fn every_cut_of_a_small_file_is_safe_and_monotonic() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("small.mcap");
    let sent = workload(60);
    let small: Vec<Sent> = sent
        .into_iter()
        .map(|mut s| {
            s.data.truncate(300);
            s
        })
        .collect();
    write_all(&full, options(2048, Compression::Zstd), &small);
    let bytes = std::fs::read(&full).unwrap();
    let chunks = RecordingReader::open(&full).unwrap().chunks();
    assert!(chunks.len() > 5);
    // Every 29th byte, plus each byte next to a chunk's end, where the count changes.
    let mut cuts: Vec<usize> = (0..bytes.len()).step_by(29).collect();
    for c in &chunks {
        let end = (c.offset + c.length) as usize;
        cuts.extend([end - 1, end, end + 1]);
    }
    cuts.push(bytes.len() - 1);
    cuts.sort_unstable();
    cuts.dedup();
    let mut last = 0;
    for cut in cuts {
        // A fresh name per cut: rewriting one file makes ext4 flush it on every truncation.
        let p = dir.path().join(format!("cut-{cut}.mcap"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        match RecordingReader::open(&p) {
            Ok(r) => {
                assert!(cut >= 8, "cut {cut} opened");
                let expected: u64 = chunks
                    .iter()
                    .filter(|c| (c.offset + c.length) as usize <= cut)
                    .map(|c| c.message_count)
                    .sum();
                assert_eq!(r.message_count(), expected, "cut {cut}");
                assert!(
                    r.message_count() >= last,
                    "cut {cut}: recovered fewer than a shorter cut"
                );
                last = r.message_count();
                assert_eq!(r.messages().filter(|m| m.is_ok()).count() as u64, expected);
            }
            Err(RecordingError::Empty { .. }) => assert_eq!(cut, 0),
            Err(RecordingError::NotMcap { .. }) => assert!(cut < 8, "cut {cut}"),
            Err(e) => panic!("cut {cut}: {e}"),
        }
    }
}

#[test]
fn bytes_in_memory_read_like_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("small.mcap");
    write_all(&full, options(2048, Compression::Lz4), &workload(20));
    let bytes = std::fs::read(&full).unwrap();
    let from_file: Vec<_> = RecordingReader::open(&full)
        .unwrap()
        .messages()
        .map(|m| m.unwrap())
        .collect();
    let mem = RecordingReader::from_bytes(bytes.clone(), "in-memory.mcap").unwrap();
    assert!(mem.is_indexed());
    assert_eq!(mem.path(), Path::new("in-memory.mcap"));
    assert_eq!(
        mem.messages().map(|m| m.unwrap()).collect::<Vec<_>>(),
        from_file
    );
    // A cut copy recovers the same way a cut file does.
    let cut = RecordingReader::from_bytes(bytes[..bytes.len() / 2].to_vec(), "cut.mcap").unwrap();
    let rec = cut.recovery().unwrap();
    assert_eq!(rec.file_len, (bytes.len() / 2) as u64);
    assert!(rec.messages_recovered > 0 && rec.messages_recovered < from_file.len() as u64);
    assert!(matches!(
        RecordingReader::from_bytes(Vec::new(), "empty.mcap"),
        Err(RecordingError::Empty { path }) if path == Path::new("empty.mcap")
    ));
    assert!(matches!(
        RecordingReader::from_bytes(b"PNG".to_vec(), "x.png"),
        Err(RecordingError::NotMcap { .. })
    ));
}

#[test]
fn not_mcap_and_empty_files_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("image.png");
    std::fs::write(&png, b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0\0\x10").unwrap();
    let e = RecordingReader::open(&png).err().unwrap();
    assert!(
        matches!(&e, RecordingError::NotMcap { path } if path == &png),
        "{e}"
    );
    assert!(e.to_string().contains("not an MCAP file"));
    assert!(e.to_string().ends_with(png.to_str().unwrap()), "{e}");

    let txt = dir.path().join("notes.txt");
    std::fs::write(&txt, "this is a text file, not a recording\n").unwrap();
    assert!(matches!(
        RecordingReader::open(&txt),
        Err(RecordingError::NotMcap { .. })
    ));

    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let e = RecordingReader::open(&empty).err().unwrap();
    assert!(matches!(e, RecordingError::Empty { .. }), "{e}");
    assert!(
        e.to_string().contains("empty (0 bytes)") && e.to_string().ends_with("empty.mcap"),
        "{e}"
    );

    let missing = dir.path().join("missing.mcap");
    let e = RecordingReader::open(&missing).err().unwrap();
    assert!(matches!(e, RecordingError::Open { .. }), "{e}");
    assert!(e.to_string().ends_with("missing.mcap"));
    assert!(matches!(
        egovox_recording::inspect(&txt),
        Err(RecordingError::NotMcap { .. })
    ));
}

#[test]
fn magic_followed_by_garbage_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let magic = b"\x89MCAP0\r\n";
    let p = dir.path().join("g.mcap");
    std::fs::write(&p, magic).unwrap();
    let r = RecordingReader::open(&p).unwrap();
    let rec = r.recovery().unwrap();
    assert_eq!((rec.valid_up_to_offset, rec.messages_recovered), (8, 0));

    for seed in 0..64u64 {
        let p = dir.path().join(format!("g-{seed}.mcap"));
        let mut bytes = magic.to_vec();
        bytes.extend(noise(seed, (seed as usize * 37) % 3000));
        if seed % 2 == 1 {
            // A fake footer and end magic, so the summary path sees garbage too.
            bytes.push(0x02);
            bytes.extend(20u64.to_le_bytes());
            bytes.extend((seed * 3 % bytes.len() as u64).to_le_bytes());
            bytes.extend(0u64.to_le_bytes());
            bytes.extend((seed as u32).to_le_bytes());
            bytes.extend(magic);
        }
        std::fs::write(&p, &bytes).unwrap();
        match RecordingReader::open(&p) {
            Ok(r) => {
                let rec = r.recovery().expect("garbage must be reported as damage");
                assert_eq!(rec.messages_recovered, 0, "seed {seed}");
                assert_eq!(r.messages().count(), 0);
                let _ = egovox_recording::InspectReport::from_reader(&r).to_table();
            }
            Err(e) => assert!(e.to_string().ends_with("g.mcap"), "{e}"),
        }
    }
}

#[test]
fn corrupt_chunk_in_an_indexed_file_is_an_error_at_its_offset() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("c.mcap");
    write_all(&full, options(64 << 10, Compression::Zstd), &workload(200));
    let mut bytes = std::fs::read(&full).unwrap();
    let chunks = RecordingReader::open(&full).unwrap().chunks();
    let victim = &chunks[2];
    let at = (victim.offset + victim.length - victim.compressed_size / 2) as usize;
    bytes[at] ^= 0x5A;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let r = RecordingReader::open(&bad).unwrap();
    assert!(r.is_indexed(), "the summary is intact");
    let results: Vec<_> = r.messages().collect();
    let before: u64 = chunks[..2].iter().map(|c| c.message_count).sum();
    assert_eq!(
        results.iter().take_while(|m| m.is_ok()).count() as u64,
        before
    );
    let err = results.last().unwrap().as_ref().unwrap_err();
    assert!(
        matches!(err, RecordingError::Corrupt { offset, .. } if *offset == victim.offset),
        "{err}"
    );
    assert!(err.to_string().ends_with("bad.mcap"));
}

#[test]
fn corrupt_summary_falls_back_to_a_full_linear_scan() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("s.mcap");
    let summary = write_all(&full, options(64 << 10, Compression::Lz4), &workload(120));
    let mut bytes = std::fs::read(&full).unwrap();
    let s = summary_start(&bytes);
    bytes[s + 20] ^= 0xFF;
    let bad = dir.path().join("bad-summary.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let r = RecordingReader::open(&bad).unwrap();
    let rec = r.recovery().unwrap();
    assert!(
        rec.reason.contains("summary section unusable"),
        "{}",
        rec.reason
    );
    assert_eq!(rec.messages_recovered, 120);
    assert_eq!(rec.valid_up_to_offset as usize, s - 13, "stops at DataEnd");
    assert_eq!(r.chunks().len() as u64, summary.chunks);
    let got: Vec<_> = r.messages().map(|m| m.unwrap()).collect();
    assert_eq!(got, read_all(&full));
}
