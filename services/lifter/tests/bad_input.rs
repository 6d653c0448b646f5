//! Decodable but wrong input to the lifter, between the good frames of the demo recording: a NaN
//! and a non-unit quaternion, a zero-size and a truncated image, a calibration with the wrong
//! parameter count, ten million points in one message, frames and points going back in time.
//! Each is rejected and counted (`stats/lifter` rejected) and the lifter keeps lifting: every
//! snippet the good frames make is still published.

mod common;

use std::path::Path;
use std::time::Duration;

use egovox_bus::harness::Harness;
use egovox_bus::{NodeContext, Pace};
use egovox_proto::{topics, v1};
use egovox_recording::{ReadFilter, RecordingReader, TopicFilter};

const T: Duration = Duration::from_secs(60);

/// The first `n` RGB frames and point messages of the demo recording, in log order.
fn demo_inputs(n: usize) -> Vec<(String, u64, Vec<u8>)> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../recordings/sim-demo.mcap");
    let reader = RecordingReader::open(&path).unwrap();
    let filter = ReadFilter {
        topics: TopicFilter::globs(["sensor/rgb/frame", "sensor/points"]).unwrap(),
        ..Default::default()
    };
    let mut out = Vec::new();
    let mut frames = 0;
    for m in reader.read(filter) {
        let m = m.unwrap();
        if &*m.topic == "sensor/rgb/frame" {
            frames += 1;
            if frames > n {
                break;
            }
        }
        out.push((m.topic.to_string(), m.log_time_ns, m.data));
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_messages_are_rejected_and_counted_and_lifting_goes_on() {
    use prost::Message;
    let tmp = tempfile::tempdir().unwrap();
    let (config, weights) = common::tiny_model(tmp.path());
    let h = Harness::new().await.unwrap();
    let mut lifted = h.capture::<v1::Volume>(topics::LIFTED).await.unwrap();
    let mut cfg = egovox_lifter::LifterNodeConfig::new(config, weights);
    cfg.stop_on_eos = true;
    let ctx = NodeContext::new(
        h.bus(),
        "lifter",
        Pace::Lockstep,
        h.shutdown_token().clone(),
    )
    .await
    .unwrap();
    let stats = ctx.stats().clone();
    let lifter = tokio::spawn(egovox_lifter::run(ctx, cfg));
    h.bus()
        .wait_for_nodes(&["lifter".to_string()], T)
        .await
        .unwrap();
    let frames = h
        .publisher::<v1::CameraFrame>(&topics::camera_frame_topic("rgb"))
        .await
        .unwrap();
    let points = h
        .publisher::<v1::PointObservations>(topics::POINTS)
        .await
        .unwrap();

    let inputs = demo_inputs(30);
    let good_frame = |i: usize| -> (v1::CameraFrame, u64) {
        let (_, t, data) = inputs
            .iter()
            .filter(|(topic, _, _)| topic == "sensor/rgb/frame")
            .nth(i)
            .unwrap();
        (v1::CameraFrame::decode(data.as_slice()).unwrap(), *t)
    };
    let mut bad = 0;
    let mut good_frames = 0;
    for (topic, t, data) in &inputs {
        if topic == "sensor/rgb/frame" {
            frames
                .put(&v1::CameraFrame::decode(data.as_slice()).unwrap(), *t)
                .await
                .unwrap();
            good_frames += 1;
        } else {
            points
                .put(&v1::PointObservations::decode(data.as_slice()).unwrap(), *t)
                .await
                .unwrap();
        }
        if good_frames != 12 || topic != "sensor/rgb/frame" {
            continue;
        }
        // After the 12th frame: every kind of wrong message, each stamped after the last good one
        // unless going back in time is the point.
        let (base, t0) = good_frame(11);
        let stamp = base.header.as_ref().unwrap().stamp_ns;
        let later = |k: i64| {
            let mut f = base.clone();
            f.header.as_mut().unwrap().stamp_ns = stamp + k;
            f
        };
        let mut f = later(1);
        f.t_world_device.as_mut().unwrap().qw = f64::NAN;
        frames.put(&f, t0 + 1).await.unwrap();
        let mut f = later(2);
        f.t_world_device.as_mut().unwrap().qw = 2.0;
        frames.put(&f, t0 + 2).await.unwrap();
        let mut f = later(3);
        let img = f.image.as_mut().unwrap();
        (img.width, img.height, img.data) = (0, 0, Vec::new());
        frames.put(&f, t0 + 3).await.unwrap();
        let mut f = later(4);
        let img = f.image.as_mut().unwrap();
        img.data.truncate(img.data.len() / 2);
        frames.put(&f, t0 + 4).await.unwrap();
        let mut f = later(5);
        f.calibration.as_mut().unwrap().params.pop();
        frames.put(&f, t0 + 5).await.unwrap();
        let f = {
            let mut f = base.clone();
            f.header.as_mut().unwrap().stamp_ns = stamp - 500_000_000;
            f
        };
        frames.put(&f, t0 + 6).await.unwrap();
        let huge = v1::PointObservations {
            header: Some(v1::Header {
                stamp_ns: stamp + 7,
                ..Default::default()
            }),
            xyz_world: vec![1.0; 30_000_000],
            ..Default::default()
        };
        points.put(&huge, t0 + 7).await.unwrap();
        let back = v1::PointObservations {
            header: Some(v1::Header {
                stamp_ns: stamp - 500_000_000,
                ..Default::default()
            }),
            xyz_world: vec![1.0, 2.0, 3.0],
            ..Default::default()
        };
        points.put(&back, t0 + 8).await.unwrap();
        bad = 8;
    }
    h.tick(i64::MAX / 2, true).await.unwrap();
    let s = tokio::time::timeout(T, lifter)
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert_eq!(s.rejected, bad, "{s:?}");
    assert_eq!(stats.totals()[4], bad, "rejected in the node's stats");
    assert_eq!(s.frames, 30, "every good frame was used: {s:?}");
    // 30 frames at 10 Hz: snippets end at frames 10, 15, 20, 25, 30 (stride 0.5 s)
    assert_eq!(s.volumes, 5, "{s:?}");
    let mut n = 0;
    while let Some((_, _, v)) = lifted.next(Duration::from_secs(2)).await {
        v.unwrap();
        n += 1;
    }
    assert_eq!(n, 5);
}
