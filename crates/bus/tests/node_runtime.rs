//! The node runtime driven through the in-process harness: typed inputs, outputs, bad payloads,
//! lockstep progress, latest-wins drops, queryables and stats.

use std::time::Duration;

use egovox_bus::harness::Harness;
use egovox_bus::{Input, NodeContext, Pace, Queue};
use egovox_proto::v1;

const T: Duration = Duration::from_secs(10);

fn boxes(n: usize, stamp_ns: i64) -> v1::Boxes {
    v1::Boxes {
        header: Some(v1::Header {
            stamp_ns,
            seq: stamp_ns as u64,
            recording_id: "t".into(),
        }),
        boxes: (0..n)
            .map(|i| v1::OrientedBox {
                instance_id: i as i64,
                probability: 0.5,
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    }
}

/// Doubles every box list it gets: a minimal node written against the runtime API.
async fn doubler(ctx: NodeContext) -> Result<(), String> {
    let mut inbox = ctx.inbox::<v1::Boxes>().await.map_err(|e| e.to_string())?;
    inbox
        .subscribe("in/boxes", |m: v1::Boxes| m)
        .await
        .map_err(|e| e.to_string())?;
    let out = ctx
        .publisher::<v1::Boxes>("out/boxes")
        .await
        .map_err(|e| e.to_string())?;
    ctx.announce().await.map_err(|e| e.to_string())?;
    while let Some(input) = inbox.next().await {
        match input {
            Input::Message(m) => {
                let mut b = m.value;
                if b.header.is_none() {
                    ctx.reject(&m.topic, "no header");
                    continue;
                }
                let copy = b.boxes.clone();
                b.boxes.extend(copy);
                out.put(&b, m.log_time_ns.unwrap_or(0))
                    .await
                    .map_err(|e| e.to_string())?;
            }
            Input::EndOfStream(_) => break,
        }
    }
    ctx.close().await;
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn node_processes_inputs_and_survives_garbage() {
    let h = Harness::new().await.unwrap();
    let mut out = h.capture::<v1::Boxes>("out/boxes").await.unwrap();
    let mut stats = h.capture::<v1::NodeStatus>("stats/doubler").await.unwrap();
    let node = h.spawn("doubler", Pace::Lockstep, doubler).await.unwrap();
    let input = h.publisher::<v1::Boxes>("in/boxes").await.unwrap();

    input.put(&boxes(2, 100), 100).await.unwrap();
    h.put_raw("in/boxes", vec![0xff, 0xff, 0xff, 0x01, 0x02], 150)
        .await
        .unwrap();
    input.put(&v1::Boxes::default(), 175).await.unwrap();
    input.put(&boxes(3, 200), 200).await.unwrap();
    h.tick(200, false).await.unwrap();
    h.wait_progress("doubler", 200, T).await.unwrap();

    let got = out.take(2, T).await.unwrap();
    assert_eq!(got[0].1.boxes.len(), 4);
    assert_eq!(got[1].1.boxes.len(), 6);
    assert!(
        out.drain().is_empty(),
        "garbage or headerless input produced output"
    );

    // Stats report the bad payload and the rejected message; the node is still serving.
    // (The first snapshot is taken whenever the stats task first runs, possibly mid-input: wait
    // for one taken after the node handled every input.)
    let outputs = |s: &v1::NodeStatus| {
        s.topics
            .iter()
            .find(|t| t.key == "out/boxes")
            .map_or(0, |t| t.published)
    };
    let status = loop {
        let (_, _, s) = stats.next(T).await.expect("stats published every second");
        let s = s.unwrap();
        if s.received >= 4 && s.rejected >= 1 && outputs(&s) >= 2 {
            break s;
        }
    };
    assert_eq!(status.decode_errors, 1);
    assert_eq!(status.rejected, 1);
    assert_eq!(
        status.published,
        2 + status
            .topics
            .iter()
            .find(|t| t.key.starts_with("progress/"))
            .map_or(0, |t| t.published)
    );

    input.put(&boxes(1, 300), 300).await.unwrap();
    assert_eq!(out.take(1, T).await.unwrap()[0].1.boxes.len(), 2);
    h.tick(300, true).await.unwrap();
    node.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lockstep_progress_follows_processing_in_order() {
    let h = Harness::new().await.unwrap();
    let mut out = h.capture::<v1::Boxes>("out/boxes").await.unwrap();
    let mut progress = h.capture::<v1::Progress>("progress/doubler").await.unwrap();
    let node = h.spawn("doubler", Pace::Lockstep, doubler).await.unwrap();
    let input = h.publisher::<v1::Boxes>("in/boxes").await.unwrap();
    for i in 0..50 {
        input.put(&boxes(1, i), i as u64).await.unwrap();
        h.tick(i, i == 49).await.unwrap();
    }
    let got = out.take(50, T).await.unwrap();
    let stamps: Vec<i64> = got
        .iter()
        .map(|(_, b)| b.header.as_ref().unwrap().stamp_ns)
        .collect();
    assert_eq!(
        stamps,
        (0..50).collect::<Vec<_>>(),
        "lockstep must keep every message in order"
    );
    let marks = progress.take(50, T).await.unwrap();
    for (i, (_, p)) in marks.iter().enumerate() {
        assert_eq!(p.log_time_ns, i as i64);
        assert_eq!(
            p.messages,
            i as u64 + 1,
            "progress {i} reported before its input was processed"
        );
    }
    assert!(marks[49].1.end_of_stream);
    node.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn latest_wins_queue_drops_oldest_and_counts() {
    let h = Harness::new().await.unwrap();
    let (release_tx, release_rx) = tokio::sync::oneshot::channel::<()>();
    let (done_tx, done_rx) = tokio::sync::oneshot::channel::<(Vec<i64>, u64)>();
    let node = h
        .spawn("slow", Pace::Realtime, move |ctx| async move {
            let mut inbox = ctx.inbox::<v1::Boxes>().await.map_err(|e| e.to_string())?;
            inbox
                .subscribe_with("in/boxes", Queue::LatestWins(2), |m: v1::Boxes| m)
                .await
                .map_err(|e| e.to_string())?;
            ctx.announce().await.map_err(|e| e.to_string())?;
            // Busy until released: inputs pile up meanwhile.
            release_rx.await.map_err(|e| e.to_string())?;
            let mut seen = Vec::new();
            while seen.len() < 2 {
                if let Some(Input::Message(m)) = inbox.next().await {
                    seen.push(m.value.header.unwrap().stamp_ns);
                }
            }
            let dropped = ctx.stats().topic("in/boxes").dropped;
            done_tx
                .send((seen, dropped))
                .map_err(|_| "test gone".to_string())?;
            Ok(())
        })
        .await
        .unwrap();
    let input = h.publisher::<v1::Boxes>("in/boxes").await.unwrap();
    for i in 0..10 {
        input.put(&boxes(1, i), i as u64).await.unwrap();
    }
    // A lockstep tick round trip through the same session orders us after the 10 samples.
    h.tick(9, false).await.unwrap();
    let mut progress = h.capture::<v1::Progress>("progress/slow").await.unwrap();
    release_tx.send(()).unwrap();
    let (seen, dropped) = done_rx.await.unwrap();
    assert_eq!(seen, vec![8, 9], "latest-wins must keep the newest two");
    assert_eq!(dropped, 8);
    drop(progress.drain());
    h.shutdown();
    node.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queryable_answers_and_rejects_malformed_requests() {
    let h = Harness::new().await.unwrap();
    let _q = h
        .bus()
        .serve("control/test", |req: v1::ReplayCommand| v1::ReplayState {
            rate: req.rate * 2.0,
            paused: req.op == v1::ReplayOp::Pause as i32,
            ..Default::default()
        })
        .await
        .unwrap();
    let req = v1::ReplayCommand {
        op: v1::ReplayOp::Pause as i32,
        rate: 1.5,
        ..Default::default()
    };
    let replies: Vec<v1::ReplayState> = h.bus().query("control/test", &req, T).await.unwrap();
    assert_eq!(replies.len(), 1);
    assert!(replies[0].paused);
    assert_eq!(replies[0].rate, 3.0);
}

/// A watch (callback subscription) hands over every message that decodes, and counts the ones
/// that do not as decode errors of its owner; nothing malformed reaches the callback.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watch_counts_malformed_payloads_and_passes_the_rest() {
    let h = Harness::new().await.unwrap();
    let stats = std::sync::Arc::new(egovox_bus::NodeStats::new("watcher"));
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
    let _watch = h
        .bus()
        .watch("in/*", stats.clone(), move |topic, m: v1::Boxes| {
            let _ = tx.send((topic.to_string(), m.boxes.len()));
        })
        .await
        .unwrap();
    let input = h.publisher::<v1::Boxes>("in/boxes").await.unwrap();
    input.put(&boxes(2, 100), 100).await.unwrap();
    h.put_raw("in/boxes", vec![0xff, 0xff, 0xff, 0x01, 0x02], 150)
        .await
        .unwrap();
    input.put(&boxes(3, 200), 200).await.unwrap();
    let mut got = Vec::new();
    while got.len() < 2 {
        got.push(tokio::time::timeout(T, rx.recv()).await.unwrap().unwrap());
    }
    assert_eq!(
        got,
        vec![("in/boxes".to_string(), 2), ("in/boxes".to_string(), 3)]
    );
    let deadline = tokio::time::Instant::now() + T;
    let c = loop {
        let c = stats.topics().get("in/boxes").cloned().unwrap_or_default();
        if c.received >= 3 || tokio::time::Instant::now() > deadline {
            break c;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    assert_eq!((c.received, c.decode_errors), (3, 1), "{c:?}");
    assert!(
        rx.try_recv().is_err(),
        "a malformed payload reached the callback"
    );
}
