//! The `egovox` binary's own command-line behaviour. (Being an integration test of this package,
//! it also makes `cargo test --workspace` build the binary that the cross-process tests in
//! `tests/` run.)

use std::process::Command;

fn egovox() -> Command {
    Command::new(env!("CARGO_BIN_EXE_egovox"))
}

#[test]
fn inspect_of_a_missing_file_fails_naming_it() {
    let out = egovox()
        .args(["inspect", "no/such/recording.mcap"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no/such/recording.mcap"), "{err}");
}

#[test]
fn make_recording_then_inspect_json_counts_every_topic() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("r.mcap");
    let made = egovox()
        .args(["make-recording", "--seconds", "1", "--out"])
        .arg(&rec)
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let out = egovox()
        .arg("inspect")
        .arg(&rec)
        .arg("--json")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let counts: Vec<(String, u64)> = report["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap().to_string(),
                c["message_count"].as_u64().unwrap(),
            )
        })
        .collect();
    let expect = [
        ("gt/obbs", 1),
        ("sensor/points", 10),
        ("sensor/rgb/frame", 10),
        ("sensor/slam-left/frame", 10),
        ("sensor/slam-right/frame", 10),
    ];
    let expect: Vec<(String, u64)> = expect.iter().map(|(t, n)| (t.to_string(), *n)).collect();
    assert_eq!(counts, expect);
    assert_eq!(report["messages"].as_u64(), Some(41));
    assert_eq!(report["recovered"], serde_json::Value::Null);
}

#[test]
fn run_without_a_recording_is_refused() {
    let out = egovox().args(["run", "--out", "unused"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--recording"));
}
