//! Replayer and recorder as two processes over loopback TCP: what is recorded is what was
//! replayed (lockstep: exactly; realtime: every message, in order), and a recorder stopped by
//! SIGTERM in the middle of a replay leaves a complete, indexed file.

mod common;

use std::collections::{BTreeMap, BTreeSet};

use common::*;
use egovox_proto::v1;
use egovox_recording::testgen::{
    AriaCamera, PixelFormat, StreamSpec, TestRecordingSpec, read_image_tag, write_test_recording,
};

/// The default Aria streams at half resolution: realtime pacing drops under congestion by
/// design, so the realtime tests keep the bandwidth far from what a loaded machine can carry.
fn small_streams() -> Vec<StreamSpec> {
    vec![
        StreamSpec {
            name: "rgb".into(),
            width: 120,
            height: 120,
            format: PixelFormat::Rgb8,
            camera: AriaCamera::Rgb,
        },
        StreamSpec {
            name: "slam-left".into(),
            width: 160,
            height: 120,
            format: PixelFormat::Mono8,
            camera: AriaCamera::SlamLeft,
        },
        StreamSpec {
            name: "slam-right".into(),
            width: 160,
            height: 120,
            format: PixelFormat::Mono8,
            camera: AriaCamera::SlamRight,
        },
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_replay_reproduces_input_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input.mcap");
    let spec = TestRecordingSpec {
        seconds: 3.0,
        with_points: true,
        with_gt_boxes: true,
        recording_id: "e2e-lockstep".into(),
        ..Default::default()
    };
    write_test_recording(&input, &spec).unwrap();
    let want = read_all(&input);
    assert_eq!(
        counts(&want),
        spec.expected_counts(),
        "the input holds what the spec says"
    );

    let out = dir.path().join("recorded.mcap");
    let ns = unique_namespace("lockstep");
    let (mut recorder, port) = start_recorder(
        dir.path(),
        &ns,
        &out,
        &["--stop-on-eos", "--pace", "lockstep"],
    )
    .await;
    let mut replayer = start_replayer(
        dir.path(),
        &ns,
        port,
        &input,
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
        want.len() as u64,
        "summary message count"
    );
    let got = read_all(&out);
    assert_same_messages(&want, &got, "lockstep recording of a replay");
    assert!(
        recorder
            .stderr()
            .contains(&format!("recorded {} messages", want.len())),
        "recorder summary line\n{}",
        recorder.describe()
    );
    assert!(
        replayer
            .stderr()
            .contains(&format!("replayed {} messages", want.len())),
        "replayer summary line\n{}",
        replayer.describe()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn realtime_rate4_keeps_order_and_counts() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input.mcap");
    let spec = TestRecordingSpec {
        seconds: 4.0,
        streams: small_streams(),
        recording_id: "e2e-realtime".into(),
        ..Default::default()
    };
    write_test_recording(&input, &spec).unwrap();
    let want = read_all(&input);

    let out = dir.path().join("recorded.mcap");
    let ns = unique_namespace("realtime");
    let (mut recorder, port) = start_recorder(
        dir.path(),
        &ns,
        &out,
        &["--stop-on-eos", "--pace", "realtime"],
    )
    .await;
    let mut replayer = start_replayer(
        dir.path(),
        &ns,
        port,
        &input,
        &[
            "--pace",
            "realtime",
            "--rate",
            "4",
            "--wait-for",
            "recorder",
        ],
    );
    replayer.expect_success(STEP_TIMEOUT).await;
    recorder.expect_success(STEP_TIMEOUT).await;

    let reader = open_complete(&out);
    let got = read_all(&out);
    let recorded: BTreeSet<(&str, u64)> = got.iter().map(|m| (&*m.topic, m.log_time_ns)).collect();
    let missing: Vec<(&str, u64)> = want
        .iter()
        .map(|m| (&*m.topic, m.log_time_ns))
        .filter(|k| !recorded.contains(k))
        .collect();
    assert!(
        missing.is_empty(),
        "{} of {} messages not recorded: {missing:?}\n{}\n{}",
        missing.len(),
        want.len(),
        recorder.describe(),
        replayer.describe()
    );
    assert_eq!(
        counts(&got),
        spec.expected_counts(),
        "recorded messages per topic"
    );
    assert_eq!(reader.message_count(), got.len() as u64);

    // File order of a topic is its per-channel sequence (assigned as the recorder wrote).
    let mut by_topic: BTreeMap<String, Vec<_>> = BTreeMap::new();
    for m in &got {
        by_topic.entry(m.topic.to_string()).or_default().push(m);
    }
    for (topic, msgs) in &mut by_topic {
        msgs.sort_by_key(|m| m.sequence);
        let seqs: Vec<u32> = msgs.iter().map(|m| m.sequence).collect();
        let contiguous: Vec<u32> = (0..msgs.len() as u32).collect();
        assert_eq!(seqs, contiguous, "{topic}: sequence numbers");
        for w in msgs.windows(2) {
            assert!(
                w[0].log_time_ns < w[1].log_time_ns,
                "{topic}: log time {} written before {} (sequence {} then {})",
                w[0].log_time_ns,
                w[1].log_time_ns,
                w[0].sequence,
                w[1].sequence
            );
        }
    }
    // Image content survived, each camera's frames in frame order.
    for (index, stream) in spec.streams.iter().enumerate() {
        let topic = egovox_proto::topics::camera_frame_topic(&stream.name);
        let frames: Vec<u32> = by_topic[&topic]
            .iter()
            .map(|m| {
                let frame: v1::CameraFrame = m.decode().unwrap_or_else(|e| panic!("{topic}: {e}"));
                let image = frame
                    .image
                    .unwrap_or_else(|| panic!("{topic}: frame without image"));
                let tag = read_image_tag(&image.data)
                    .unwrap_or_else(|| panic!("{topic}: image without tag"));
                assert_eq!(
                    tag.stream_index as usize, index,
                    "{topic}: stream index in the image tag"
                );
                tag.frame
            })
            .collect();
        let expected: Vec<u32> = (0..spec.frame_count() as u32).collect();
        assert_eq!(frames, expected, "{topic}: image tags in file order");
    }
}

/// Data messages (sensor and ground truth) a NodeStatus says were received.
fn data_received(status: &v1::NodeStatus) -> u64 {
    status
        .topics
        .iter()
        .filter(|t| t.key.starts_with("sensor/") || t.key.starts_with("gt/"))
        .map(|t| t.received)
        .sum()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recorder_sigterm_finishes_file() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input.mcap");
    // Long enough that the replay is still running when the recorder is stopped; the test does
    // not wait for it to end.
    let spec = TestRecordingSpec {
        seconds: 10.0,
        streams: small_streams(),
        recording_id: "e2e-sigterm".into(),
        ..Default::default()
    };
    write_test_recording(&input, &spec).unwrap();
    let want = read_all(&input);

    let out = dir.path().join("recorded.mcap");
    let ns = unique_namespace("sigterm");
    let (mut recorder, port) = start_recorder(dir.path(), &ns, &out, &["--pace", "realtime"]).await;
    let peer = Peer::connect(&ns, port).await;
    let mut stats = peer.subscribe::<v1::NodeStatus>("stats/recorder").await;
    peer.wait_for_nodes(&["recorder"], STEP_TIMEOUT).await;

    let mut replayer = start_replayer(
        dir.path(),
        &ns,
        port,
        &input,
        &[
            "--pace",
            "realtime",
            "--rate",
            "1",
            "--wait-for",
            "recorder",
        ],
    );
    let seen = stats
        .wait_for(STEP_TIMEOUT, "the recorder to receive data", |s| {
            data_received(s) >= 10
        })
        .await
        .unwrap_or_else(|e| panic!("{e}\n{}\n{}", recorder.describe(), replayer.describe()));
    let received_before = data_received(&seen);
    recorder.terminate();
    recorder.expect_success(STEP_TIMEOUT).await;
    // The replayer stops cleanly on SIGTERM too, mid-replay.
    replayer.terminate();
    replayer.expect_success(STEP_TIMEOUT).await;
    peer.close().await;

    let reader = open_complete(&out);
    let n = reader.message_count();
    let line = format!("recorded {n} messages");
    assert!(
        recorder.stderr().contains(&line),
        "recorder summary should say `{line}`\n{}",
        recorder.describe()
    );
    assert!(n > 0, "nothing recorded");
    assert!(
        n >= received_before,
        "the file holds {n} messages but the recorder had received {received_before} before SIGTERM"
    );
    assert!(
        (n as usize) < want.len(),
        "SIGTERM should land mid-replay ({n} of {} recorded)",
        want.len()
    );
    // Realtime at rate 1 on loopback loses nothing: the file is the replay up to the stop.
    let got = read_all(&out);
    assert_same_messages(&want[..got.len()], &got, "recording stopped by SIGTERM");
}
