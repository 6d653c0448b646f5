//! The recorder's disk fills up mid-recording (a 3 MiB tmpfs, a 22 MiB replay): the recorder
//! stops with an error naming the file and the cause, and the file it leaves is a readable
//! recording of everything written before the disk filled.
//!
//! Needs permission to mount a tmpfs (root); where that is refused the test says SKIPPED.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::*;

/// A mounted tmpfs, unmounted on drop.
struct Tmpfs(PathBuf);

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

fn mount_tmpfs(dir: &Path, size: &str) -> Result<Tmpfs, String> {
    std::fs::create_dir_all(dir).unwrap();
    let out = Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
        .arg(dir)
        .output()
        .map_err(|e| format!("cannot run mount: {e}"))?;
    if out.status.success() {
        Ok(Tmpfs(dir.to_path_buf()))
    } else {
        Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_disk_stops_the_recorder_with_a_clear_error_and_a_readable_file() {
    let dir = tempfile::tempdir().unwrap();
    let small = dir.path().join("small");
    let _mount = match mount_tmpfs(&small, "3m") {
        Ok(m) => m,
        Err(e) => {
            eprintln!("SKIPPED: cannot mount a tmpfs here ({e})");
            return;
        }
    };
    let ns = unique_namespace("diskfull");
    let port = free_port();
    let out = small.join("run.mcap");
    let ep = endpoint(port);
    let mut recorder = Proc::spawn(
        "recorder",
        dir.path(),
        &[
            "record",
            "--out",
            out.to_str().unwrap(),
            "--pace",
            "lockstep",
            "--stop-on-eos",
            "--namespace",
            &ns,
            "--listen",
            &ep,
            "--topics",
            "sensor/**",
        ],
    );
    recorder.wait_listening(port, STEP_TIMEOUT).await.unwrap();
    let recording = Path::new(env!("CARGO_MANIFEST_DIR")).join("../recordings/sim-demo.mcap");
    let mut replayer = Proc::spawn(
        "replayer",
        dir.path(),
        &[
            "replay",
            recording.to_str().unwrap(),
            "--pace",
            "lockstep",
            "--rate",
            "0",
            "--wait-for",
            "recorder",
            "--timeout",
            "10",
            "--namespace",
            &ns,
            "--connect",
            &ep,
            "--topics",
            "sensor/**",
        ],
    );
    let code = recorder.expect_failure(Duration::from_secs(120)).await;
    assert_ne!(code, 0);
    let err = recorder.stderr();
    assert!(
        err.contains("No space left on device") && err.contains(out.to_str().unwrap()),
        "the error names the cause and the file:\n{}",
        tail(&err, 3000)
    );
    // The replayer is not blocked forever by a dead sink: it gives up after its timeout.
    let _ = replayer.wait(Duration::from_secs(60)).await;

    // What was written before the disk filled is a readable recording.
    let reader = egovox_recording::RecordingReader::open(&out).expect("the file opens");
    let messages = read_all(&out);
    assert!(
        messages.len() > 50,
        "only {} messages survived in {} bytes",
        messages.len(),
        reader.file_len()
    );
    for m in &messages {
        let ok = if m.topic.ends_with("/frame") {
            m.decode::<egovox_proto::v1::CameraFrame>().is_ok()
        } else {
            m.decode::<egovox_proto::v1::PointObservations>().is_ok()
        };
        assert!(ok, "a damaged {} message at {} ns", m.topic, m.log_time_ns);
    }
    eprintln!(
        "disk full after {} messages, {} bytes, indexed: {}, recovery: {:?}",
        messages.len(),
        reader.file_len(),
        reader.is_indexed(),
        reader.recovery()
    );
}
