//! The MCAP reader on arbitrary bytes: opening (summary or linear recovery), every accessor,
//! the inspection report, full and filtered iteration, seeking, and the recovery of truncated
//! copies of the same input.
//!
//! Checked beyond "no panic": recovery offsets lie inside the file; filtered reads yield only
//! messages inside the window and on the wanted topics; a reader that found its messages by
//! a linear scan yields exactly the messages it counted, in log-time order.

#![no_main]

use egovox_recording::{InspectReport, ReadFilter, RecordingReader, TopicFilter};
use libfuzzer_sys::fuzz_target;

/// Messages read per pass at most (inputs are small; this only bounds a pathological merge).
const MAX_MESSAGES: usize = 100_000;

fn exercise(data: &[u8]) {
    let Ok(reader) = RecordingReader::from_bytes(data.to_vec(), "fuzz.mcap") else {
        return;
    };
    assert_eq!(reader.file_len(), data.len() as u64);
    if let Some(r) = reader.recovery() {
        assert_eq!(r.file_len, data.len() as u64);
        assert!(r.valid_up_to_offset <= r.file_len, "{r:?}");
        assert!(!reader.is_indexed());
    }
    let _ = (reader.profile(), reader.library(), reader.recording_id());
    let _ = (reader.metadata_records(), reader.recording_metadata());
    let _ = reader.chunks();
    let _ = reader.unchunked_message_count();
    let report = InspectReport::from_reader(&reader);
    let _ = report.to_table();
    let _ = report.to_json();

    // Everything, in order.
    let mut count = 0u64;
    let mut last = None;
    let mut failed = false;
    for m in reader.messages().take(MAX_MESSAGES) {
        match m {
            Ok(m) => {
                if !reader.is_indexed() {
                    // Scanned sources have true time bounds, so the merge must be ordered.
                    assert!(
                        last.is_none_or(|t| t <= m.log_time_ns),
                        "log time {} after {last:?}",
                        m.log_time_ns
                    );
                }
                last = Some(m.log_time_ns);
                count += 1;
            }
            Err(_) => failed = true,
        }
    }
    if !reader.is_indexed() && !failed && (count as usize) < MAX_MESSAGES {
        assert_eq!(count, reader.message_count(), "scan counted other messages");
    }

    // A time window and a topic glob, then a seek into the window.
    if let Some((a, b)) = reader.time_range() {
        assert!(a <= b, "time range {a}..{b}");
        let mid = a + (b - a) / 2;
        let end = mid.max(a.saturating_add(1));
        let glob = TopicFilter::globs(["sensor/*", "gt/**"]).expect("valid globs");
        let filter = ReadFilter::new().time_window(a, end).topics(glob.clone());
        let mut it = reader.read(filter);
        for m in it.by_ref().take(MAX_MESSAGES).flatten() {
            assert!(
                m.log_time_ns >= a && m.log_time_ns < end,
                "{} outside {a}..{end}",
                m.log_time_ns
            );
            assert!(
                glob.matches(&m.topic),
                "topic {} passed the filter",
                m.topic
            );
        }
        it.seek(mid);
        for m in it.take(MAX_MESSAGES).flatten() {
            assert!(
                m.log_time_ns >= mid && m.log_time_ns < end,
                "{} outside {mid}..{end}",
                m.log_time_ns
            );
        }
    }
}

/// A cut point that depends on the bytes, so that every input also tries one truncation.
fn cut_point(data: &[u8]) -> usize {
    let h = data.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    });
    (h % data.len() as u64) as usize
}

fuzz_target!(|data: &[u8]| {
    exercise(data);
    if data.len() > 1 {
        // A copy without its last byte: no end magic, so always the recovery scan.
        exercise(&data[..data.len() - 1]);
        exercise(&data[..cut_point(data)]);
    }
});
