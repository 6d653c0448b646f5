//! Bad input on data topics is counted and survived: the recorder process rejects samples it
//! cannot store and keeps recording, and a node decoding typed frames counts decode errors and
//! keeps serving.

mod common;

use std::time::Duration;

use common::*;
use egovox_bus::harness::Harness;
use egovox_bus::{Input, Pace};
use egovox_proto::{Message, topics, v1};
use egovox_recording::testgen::{image_pattern, read_image_tag};
use zenoh::bytes::Encoding;

/// A small, valid RGB camera frame whose image carries the tag (stream 0, frame `k`).
fn frame(k: u32) -> v1::CameraFrame {
    v1::CameraFrame {
        header: Some(v1::Header {
            stamp_ns: i64::from(k),
            seq: u64::from(k),
            recording_id: "e2e".into(),
        }),
        stream: "rgb".into(),
        image: Some(v1::Image {
            encoding: v1::ImageEncoding::Rgb8 as i32,
            width: 16,
            height: 8,
            data: image_pattern(0, k, 16, 8, 3),
        }),
        ..Default::default()
    }
}

fn log_time(k: u32) -> u64 {
    1_000_000_000 + u64::from(k) * 100_000_000
}

/// Payloads that are not a CameraFrame: every one fails to decode (checked by the tests).
fn garbage() -> Vec<Vec<u8>> {
    let mut truncated = frame(99).encode_to_vec();
    truncated.truncate(truncated.len() / 2);
    vec![
        b"this is not a protobuf message".to_vec(),
        vec![0xff; 24],
        truncated,
        vec![0x0a, 0xff, 0xff, 0xff, 0xff, 0x0f],
    ]
}

fn topic_stats(s: &v1::NodeStatus, key: &str) -> v1::TopicStats {
    s.topics
        .iter()
        .find(|t| t.key == key)
        .cloned()
        .unwrap_or_else(|| v1::TopicStats {
            key: key.to_string(),
            ..Default::default()
        })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_sensor_topic_is_counted_and_survived() {
    const RGB: &str = "sensor/rgb/frame";
    const UNKNOWN: &str = "sensor/unknown/thing";
    const ALIEN: &str = "sensor/acme/frame";
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("recorded.mcap");
    let ns = unique_namespace("garbage");
    let (mut recorder, port) = start_recorder(dir.path(), &ns, &out, &["--pace", "lockstep"]).await;
    let peer = Peer::connect(&ns, port).await;
    let mut stats = peer.subscribe::<v1::NodeStatus>("stats/recorder").await;
    let mut progress = peer.subscribe::<v1::Progress>("progress/recorder").await;
    peer.wait_for_nodes(&["recorder"], STEP_TIMEOUT).await;

    let frames = peer.publisher::<v1::CameraFrame>(RGB).await;
    let clock = peer
        .publisher::<v1::ReplayClock>(topics::REPLAY_CLOCK)
        .await;
    // No message type anywhere: plain bytes on a topic the table does not know.
    let untyped = peer.raw_publisher(UNKNOWN, Encoding::ZENOH_BYTES).await;
    // A type outside egovox.v1 on a new topic and on the camera topic, and the camera topic
    // announcing another egovox type than the one it was recorded with.
    let alien = peer
        .raw_publisher(
            ALIEN,
            Encoding::APPLICATION_PROTOBUF.with_schema("acme.v1.Blob"),
        )
        .await;
    let foreign = peer
        .raw_publisher(
            RGB,
            Encoding::APPLICATION_PROTOBUF.with_schema("acme.v1.Blob"),
        )
        .await;
    let wrong = peer
        .raw_publisher(
            RGB,
            Encoding::APPLICATION_PROTOBUF.with_schema("egovox.v1.Boxes"),
        )
        .await;

    let junk = garbage();
    for k in 0..5 {
        frames.put(&frame(k), log_time(k)).await.unwrap();
    }
    let mut rejected = 0u64;
    let mut rejected_rgb = 0u64;
    for (i, g) in junk.iter().enumerate() {
        let t = log_time(4) + 1 + i as u64;
        untyped.put(g.clone(), t).await.unwrap();
        alien.put(g.clone(), t).await.unwrap();
        foreign.put(g.clone(), t).await.unwrap();
        wrong.put(g.clone(), t).await.unwrap();
        rejected += 4;
        rejected_rgb += 2;
    }
    for k in 5..10 {
        frames.put(&frame(k), log_time(k)).await.unwrap();
    }
    // A clock tick after everything: its progress mark means every sample before it was handled.
    let last = log_time(9) as i64;
    let tick = v1::ReplayClock {
        header: None,
        log_time_ns: last,
        messages: 10,
        end_of_stream: false,
    };
    clock.put(&tick, last as u64).await.unwrap();
    progress
        .wait_for(
            STEP_TIMEOUT,
            "the recorder's progress past the last frame",
            |p| p.log_time_ns >= last,
        )
        .await
        .unwrap_or_else(|e| panic!("{e}\n{}", recorder.describe()));
    // Snapshots are taken once a second at any point of the input: wait for one that has seen
    // every sample, then check it counted exactly.
    let status = stats
        .wait_for(
            Duration::from_secs(15),
            "stats counting every sample and every rejection",
            |s| s.rejected >= rejected && topic_stats(s, RGB).received >= 10 + rejected_rgb,
        )
        .await
        .unwrap_or_else(|e| panic!("{e}\n{}", recorder.describe()));
    assert!(
        recorder.try_status().is_none(),
        "the recorder must keep running\n{}",
        recorder.describe()
    );
    assert_eq!(status.rejected, rejected, "rejected samples: {status:#?}");
    assert_eq!(
        status.decode_errors, 0,
        "the recorder stores bytes, it decodes nothing"
    );
    let unknown = topic_stats(&status, UNKNOWN);
    assert_eq!(
        (unknown.received, unknown.rejected),
        (junk.len() as u64, junk.len() as u64),
        "{UNKNOWN}"
    );
    let alien = topic_stats(&status, ALIEN);
    assert_eq!(
        (alien.received, alien.rejected),
        (junk.len() as u64, junk.len() as u64),
        "{ALIEN}"
    );
    let rgb = topic_stats(&status, RGB);
    assert_eq!(
        (rgb.received, rgb.rejected),
        (10 + rejected_rgb, rejected_rgb),
        "{RGB}"
    );

    recorder.terminate();
    recorder.expect_success(STEP_TIMEOUT).await;
    peer.close().await;

    let reader = open_complete(&out);
    let got = read_all(&out);
    assert_eq!(reader.message_count(), 10, "the valid frames, nothing else");
    let tags: Vec<u32> = got
        .iter()
        .map(|m| {
            assert_eq!(&*m.topic, RGB);
            assert_eq!(&*m.message_type, "egovox.v1.CameraFrame");
            let f: v1::CameraFrame = m.decode().expect("recorded frames decode");
            read_image_tag(&f.image.expect("image").data)
                .expect("tag")
                .frame
        })
        .collect();
    assert_eq!(
        tags,
        (0..10).collect::<Vec<u32>>(),
        "frames before and after the garbage, in order"
    );
    let times: Vec<u64> = got.iter().map(|m| m.log_time_ns).collect();
    assert_eq!(times, (0..10).map(log_time).collect::<Vec<_>>());
}

/// A node that decodes camera frames and answers each with a box list carrying its sequence.
async fn echo_node(ctx: egovox_bus::NodeContext) -> Result<(), String> {
    let mut inbox = ctx
        .inbox::<v1::CameraFrame>()
        .await
        .map_err(|e| e.to_string())?;
    inbox
        .subscribe::<v1::CameraFrame>("sensor/rgb/frame", |f| f)
        .await
        .map_err(|e| e.to_string())?;
    let out = ctx
        .publisher::<v1::Boxes>(topics::PRED_OBBS)
        .await
        .map_err(|e| e.to_string())?;
    ctx.announce().await.map_err(|e| e.to_string())?;
    while let Some(input) = inbox.next().await {
        let Input::Message(m) = input else { continue };
        let reply = v1::Boxes {
            header: m.value.header.clone(),
            frame_id: m.value.stream.clone(),
            ..Default::default()
        };
        out.put(&reply, m.log_time_ns.unwrap_or(0))
            .await
            .map_err(|e| e.to_string())?;
    }
    inbox.close().await;
    ctx.close().await;
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn typed_node_counts_decode_errors_and_keeps_serving() {
    let junk = garbage();
    for g in &junk {
        assert!(
            v1::CameraFrame::decode(g.as_slice()).is_err(),
            "test garbage must not decode: {g:?}"
        );
    }
    let h = Harness::new().await.unwrap();
    let mut replies = h.capture::<v1::Boxes>(topics::PRED_OBBS).await.unwrap();
    let mut stats = h
        .capture::<v1::NodeStatus>(&topics::stats_topic("echo"))
        .await
        .unwrap();
    let node = h.spawn("echo", Pace::Lockstep, echo_node).await.unwrap();
    let frames = h
        .publisher::<v1::CameraFrame>("sensor/rgb/frame")
        .await
        .unwrap();

    for k in 0..4 {
        frames.put(&frame(k), log_time(k)).await.unwrap();
    }
    for (i, g) in junk.iter().enumerate() {
        h.put_raw("sensor/rgb/frame", g.clone(), log_time(3) + 1 + i as u64)
            .await
            .unwrap();
    }
    for k in 4..8 {
        frames.put(&frame(k), log_time(k)).await.unwrap();
    }
    h.tick(log_time(7) as i64, false).await.unwrap();
    h.wait_progress("echo", log_time(7) as i64, STEP_TIMEOUT)
        .await
        .unwrap();

    let got = replies.take(8, STEP_TIMEOUT).await.unwrap();
    let seqs: Vec<u64> = got
        .iter()
        .map(|(_, b)| b.header.as_ref().map_or(u64::MAX, |h| h.seq))
        .collect();
    assert_eq!(
        seqs,
        (0..8).collect::<Vec<u64>>(),
        "every valid frame answered, in order"
    );
    assert!(replies.drain().is_empty(), "garbage produced no output");

    let want = junk.len() as u64;
    let deadline = tokio::time::Instant::now() + Duration::from_secs(15);
    let status = loop {
        match tokio::time::timeout_at(deadline, stats.next(Duration::from_secs(15))).await {
            Ok(Some((_, _, Ok(s))))
                if s.decode_errors >= want
                    && topic_stats(&s, "sensor/rgb/frame").received >= 8 + want =>
            {
                break s;
            }
            Ok(Some(_)) => continue,
            _ => panic!("no NodeStatus of `echo` counted all 8 frames and {want} decode errors"),
        }
    };
    assert_eq!(status.decode_errors, want, "{status:#?}");
    let rgb = topic_stats(&status, "sensor/rgb/frame");
    assert_eq!(
        (rgb.received, rgb.decode_errors, rgb.dropped),
        (8 + want, want, 0),
        "{rgb:?}"
    );
    assert!(!node.is_finished(), "the node keeps running after garbage");

    h.shutdown();
    let result = within(STEP_TIMEOUT, "the echo node to stop", node)
        .await
        .expect("node task");
    assert_eq!(result, Ok(()));
}
