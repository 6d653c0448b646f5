//! A looping replay: every pass after the first moves the log times and the capture times of
//! the messages forward together, so the stream the nodes see never goes back in time; a stop
//! through the handle ends it like the end of a recording.

use std::time::Duration;

use egovox_bus::Pace;
use egovox_bus::harness::Harness;
use egovox_proto::v1;
use egovox_recording::testgen::{TestRecordingSpec, write_test_recording};
use egovox_replayer::{ReplayHandle, ReplayerConfig};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn passes_keep_capture_times_increasing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("loop.mcap");
    let spec = TestRecordingSpec {
        seconds: 1.0,
        points_per_frame: 20,
        ..Default::default()
    };
    write_test_recording(&path, &spec).unwrap();
    let frames = spec.frame_count() as usize;

    let h = Harness::new().await.unwrap();
    let mut rgb = h
        .capture::<v1::CameraFrame>("sensor/rgb/frame")
        .await
        .unwrap();
    let mut gt = h.capture::<v1::Boxes>("gt/obbs").await.unwrap();
    let handle = ReplayHandle::default();
    let cfg = ReplayerConfig {
        recording: path,
        rate: 0.0,
        looping: true,
        pace: Pace::Realtime,
        ..Default::default()
    };
    let task = {
        let handle = handle.clone();
        h.spawn("replayer", Pace::Realtime, move |ctx| async move {
            egovox_replayer::run_with_handle(ctx, cfg, handle)
                .await
                .map(|_| ())
                .map_err(|e| format!("{e:#}"))
        })
        .await
        .unwrap()
    };
    // Three passes and a bit of a fourth, then stop.
    let got = rgb
        .take(3 * frames + 2, Duration::from_secs(10))
        .await
        .unwrap();
    handle.stop();
    tokio::time::timeout(Duration::from_secs(10), task)
        .await
        .expect("the replay ends after stop")
        .unwrap()
        .unwrap();
    let status = handle.status();
    assert!(status.finished);
    assert!(status.loops >= 3, "{} loops", status.loops);

    let stamps: Vec<i64> = got
        .iter()
        .map(|(_, f)| f.header.as_ref().unwrap().stamp_ns)
        .collect();
    assert!(
        stamps.windows(2).all(|w| w[1] > w[0]),
        "capture times go back: {stamps:?}"
    );
    // Pass k is pass 0 moved by k times (span + one 100 ms frame period); the rest of each
    // message is as recorded.
    let period = stamps[frames] - stamps[0];
    assert!(period >= 1_000_000_000, "{period}");
    for i in 0..frames {
        for k in 1..3 {
            assert_eq!(stamps[i + k * frames] - stamps[i], k as i64 * period);
            let (a, b) = (&got[i].1, &got[i + k * frames].1);
            assert_eq!(a.image, b.image);
            assert_eq!(a.t_world_device, b.t_world_device);
            assert_eq!(
                a.header.as_ref().unwrap().seq,
                b.header.as_ref().unwrap().seq
            );
        }
    }
    // The GT boxes, recorded once, come once per pass, at that pass's time.
    let boxes = gt.take(3, Duration::from_secs(5)).await.unwrap();
    let gt_stamps: Vec<i64> = boxes
        .iter()
        .map(|(_, b)| b.header.as_ref().unwrap().stamp_ns)
        .collect();
    assert_eq!(gt_stamps[1] - gt_stamps[0], period);
    assert_eq!(gt_stamps[2] - gt_stamps[1], period);
}
