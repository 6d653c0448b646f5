//! Damaged recordings through the command line: `egovox inspect` reports what a truncated file
//! still holds, `egovox replay` publishes exactly that, and files that are no recording at all
//! are refused with the path in the message.

mod common;

use common::*;
use egovox_recording::testgen::{TestRecordingSpec, write_test_recording};
use egovox_recording::{RecordingReader, WriterOptions};
use serde_json::Value;

/// `egovox inspect --json FILE`, parsed.
async fn inspect_json(dir: &std::path::Path, name: &str, file: &std::path::Path) -> Value {
    let mut p = run_to_end(
        name,
        dir,
        &["inspect".as_ref(), "--json".as_ref(), file.as_os_str()],
    )
    .await;
    p.expect_success(STEP_TIMEOUT).await;
    serde_json::from_str(&p.stdout())
        .unwrap_or_else(|e| panic!("inspect output is not JSON: {e}\n{}", p.describe()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn truncated_recording_is_partially_recovered() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input.mcap");
    let spec = TestRecordingSpec {
        seconds: 3.0,
        recording_id: "e2e-truncated".into(),
        writer: WriterOptions::default().with_chunk_size(256 << 10),
        ..Default::default()
    };
    write_test_recording(&input, &spec).unwrap();
    let bytes = std::fs::read(&input).unwrap();
    let all = read_all(&input);

    // The expectation comes from the intact file's chunk index: a cut keeps the chunks that
    // end at or before it, and nothing of the chunk it goes through.
    let intact = RecordingReader::open(&input).unwrap();
    let chunks = intact.chunks();
    assert!(
        chunks.len() >= 6,
        "the test needs several chunks, got {}",
        chunks.len()
    );
    assert_eq!(intact.unchunked_message_count(), 0);
    let kept = |cut: u64| -> u64 {
        chunks
            .iter()
            .filter(|c| c.offset + c.length <= cut)
            .map(|c| c.message_count)
            .sum()
    };
    let len = bytes.len() as u64;
    let summary = summary_start(&bytes);
    assert!(
        summary > chunks.last().unwrap().offset,
        "summary after the last chunk"
    );
    let cuts = [len * 3 / 10, len * 6 / 10, summary - 1];
    let expected: Vec<u64> = cuts.iter().map(|&c| kept(c)).collect();
    assert!(
        expected[0] > 0,
        "the 30 % cut should keep some chunks: {expected:?}"
    );
    assert!(
        expected[0] < expected[1] && expected[1] < expected[2],
        "each cut should keep more: {expected:?}"
    );
    assert_eq!(
        expected[2],
        all.len() as u64,
        "cutting into the summary keeps every chunk"
    );

    let report = inspect_json(dir.path(), "inspect-intact", &input).await;
    assert_eq!(report["indexed"], Value::Bool(true));
    assert!(
        report["recovered"].is_null(),
        "intact file needs no recovery: {report}"
    );
    assert_eq!(report["messages"].as_u64(), Some(all.len() as u64));

    for (i, (&cut, &want)) in cuts.iter().zip(&expected).enumerate() {
        let cut_file = dir.path().join(format!("cut{i}.mcap"));
        std::fs::write(&cut_file, &bytes[..cut as usize]).unwrap();

        let report = inspect_json(dir.path(), &format!("inspect-cut{i}"), &cut_file).await;
        let recovered = &report["recovered"];
        assert!(
            recovered.is_object(),
            "cut at {cut}: inspect should report recovery: {report}"
        );
        assert_eq!(report["indexed"], Value::Bool(false), "cut at {cut}");
        assert_eq!(
            report["messages"].as_u64(),
            Some(want),
            "cut at {cut}: messages"
        );
        assert_eq!(
            recovered["messages_recovered"].as_u64(),
            Some(want),
            "cut at {cut}: recovered"
        );
        assert_eq!(
            recovered["file_len"].as_u64(),
            Some(cut),
            "cut at {cut}: file_len"
        );
        let valid = recovered["valid_up_to_offset"].as_u64().unwrap();
        assert!(
            valid <= cut,
            "cut at {cut}: valid_up_to_offset {valid} beyond the end"
        );
        assert!(
            recovered["reason"].as_str().is_some_and(|r| !r.is_empty()),
            "cut at {cut}: a reason: {recovered}"
        );

        // Replaying the damaged file publishes exactly what was recovered.
        let out = dir.path().join(format!("recorded{i}.mcap"));
        let ns = unique_namespace(&format!("cut{i}"));
        let logs = dir.path().join(format!("run{i}"));
        std::fs::create_dir(&logs).unwrap();
        let (mut recorder, port) =
            start_recorder(&logs, &ns, &out, &["--stop-on-eos", "--pace", "lockstep"]).await;
        let mut replayer = start_replayer(
            &logs,
            &ns,
            port,
            &cut_file,
            &[
                "--pace",
                "lockstep",
                "--rate",
                "0",
                "--wait-for",
                "recorder",
            ],
        );
        replayer.expect_success(STEP_TIMEOUT).await;
        recorder.expect_success(STEP_TIMEOUT).await;
        let reader = open_complete(&out);
        assert_eq!(
            reader.message_count(),
            want,
            "cut at {cut}: recorded messages"
        );
        // The complete chunks are the first ones in log-time order (testgen writes in order).
        assert_same_messages(
            &all[..want as usize],
            &read_all(&out),
            &format!("replay of the cut at {cut}"),
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inspect_refuses_files_that_are_not_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "this is a text file, not an MCAP recording\n").unwrap();
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let missing = dir.path().join("missing.mcap");

    for (name, file, reason) in [
        ("text", &text, "not an MCAP file"),
        ("empty", &empty, "recording is empty"),
        ("missing", &missing, "cannot open recording"),
    ] {
        for json in [false, true] {
            let mut args = vec!["inspect".as_ref(), file.as_os_str()];
            if json {
                args.push("--json".as_ref());
            }
            let mut p = run_to_end(&format!("inspect-{name}-{json}"), dir.path(), &args).await;
            p.expect_failure(STEP_TIMEOUT).await;
            let err = p.stderr();
            let path = file.display().to_string();
            assert!(
                err.contains(&path),
                "{name}: stderr should name {path}\n{}",
                p.describe()
            );
            assert!(
                err.contains(reason),
                "{name}: stderr should say `{reason}`\n{}",
                p.describe()
            );
            assert!(
                p.stdout().is_empty(),
                "{name}: nothing on stdout\n{}",
                p.describe()
            );
        }
    }
}
