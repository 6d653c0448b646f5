//! A live pipeline of separate processes around `egovox router` (replayer looping the demo
//! recording in real time, lifter, detector, tracker) loses its detector to `kill -9`; the
//! detector is started again. Detections resume, no other process dies, and the tracker counts
//! the snippets that never reached it (gaps in the lifter's snippet numbers), in its stats.

mod common;

use std::time::{Duration, Instant};

use common::*;
use egovox_proto::{topics, v1};

fn detail(status: &v1::NodeStatus, key: &str) -> u64 {
    status
        .detail
        .split(',')
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == key)
        .and_then(|(_, v)| v.parse().ok())
        .unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killed_detector_restarts_and_missed_snippets_are_counted() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("detkill");
    let port = free_port();
    let ep = endpoint(port);
    let mut router = start_router(dir.path(), "router", &ns, port).await;
    let client = [
        "--mode",
        "client",
        "--connect",
        ep.as_str(),
        "--namespace",
        ns.as_str(),
    ];
    let args = |a: &[&str]| -> Vec<String> {
        a.iter()
            .chain(client.iter())
            .map(|s| s.to_string())
            .collect()
    };
    let detector_args = args(&[
        "node", "detector", "--pace", "realtime", "--follow", "lifter",
    ]);
    let mut lifter = Proc::spawn(
        "lifter",
        dir.path(),
        &args(&["node", "lifter", "--pace", "realtime"]),
    );
    let mut detector = Proc::spawn("detector1", dir.path(), &detector_args);
    let mut tracker = Proc::spawn(
        "tracker",
        dir.path(),
        &args(&[
            "node", "tracker", "--pace", "realtime", "--follow", "detector",
        ]),
    );
    let recording =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../recordings/sim-demo.mcap");
    let mut replayer = Proc::spawn(
        "replayer",
        dir.path(),
        &args(&[
            "replay",
            recording.to_str().unwrap(),
            "--loop",
            "--pace",
            "realtime",
            "--topics",
            "sensor/**",
            "--wait-for",
            "lifter",
            "detector",
            "tracker",
            "--timeout",
            "120",
        ]),
    );

    let bus = router_client(&ns, port).await;
    let preds = bus
        .session()
        .declare_subscriber(bus.key(topics::PRED_OBBS))
        .await
        .unwrap();
    let stats = bus
        .session()
        .declare_subscriber(bus.key(&topics::stats_topic("tracker")))
        .await
        .unwrap();
    let seq_of = |s: &zenoh::sample::Sample| {
        egovox_bus::decode::<v1::Boxes>(topics::PRED_OBBS, &s.payload().to_bytes())
            .expect("pred/obbs decodes")
            .header
            .map_or(0, |h| h.seq)
    };
    let mut seqs = Vec::new();
    while seqs.len() < 3 {
        let s = within(
            Duration::from_secs(180),
            "detections before the kill",
            preds.recv_async(),
        )
        .await
        .unwrap();
        seqs.push(seq_of(&s));
    }

    // kill -9 the detector, leave it down for a while, start it again
    // SAFETY: kill(2) on our own child, not yet reaped.
    let rc = unsafe { libc::kill(detector.pid() as libc::pid_t, libc::SIGKILL) };
    assert_eq!(rc, 0);
    detector.wait(STEP_TIMEOUT).await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    while let Ok(Some(s)) = preds.try_recv() {
        seqs.push(seq_of(&s));
    }
    let before = *seqs.last().unwrap();
    let mut detector = Proc::spawn("detector2", dir.path(), &detector_args);
    let ep2 = ep.clone();
    let mut h = run_to_end(
        "health",
        dir.path(),
        &[
            "health",
            "detector",
            "--mode",
            "client",
            "--connect",
            &ep2,
            "--namespace",
            &ns,
            "--timeout",
            "60",
        ],
    )
    .await;
    h.expect_success(Duration::from_secs(90)).await;
    let ready = Instant::now();
    let s = within(
        STEP_TIMEOUT,
        "detections after the restart",
        preds.recv_async(),
    )
    .await
    .unwrap();
    let resumed = ready.elapsed();
    let after = seq_of(&s);
    assert!(
        after > before + 1,
        "the snippets while the detector was down are skipped: {before} -> {after}"
    );
    eprintln!(
        "detections resumed {:.2} s after the new detector was alive; snippets {before} -> {after}",
        resumed.as_secs_f64()
    );

    // The tracker counted the gap (its stats, once a second).
    let gap = after - before - 1;
    let deadline = Instant::now() + STEP_TIMEOUT;
    let mut missed = 0;
    while missed < gap && Instant::now() < deadline {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_secs(3), stats.recv_async()).await
            && let Ok(st) =
                egovox_bus::decode::<v1::NodeStatus>("stats/tracker", &s.payload().to_bytes())
        {
            missed = detail(&st, "missed_snippets");
        }
    }
    assert!(
        missed >= gap,
        "tracker counted {missed} missed snippets, the gap was {gap}"
    );

    for p in [
        &mut router,
        &mut lifter,
        &mut tracker,
        &mut replayer,
        &mut detector,
    ] {
        assert!(
            p.try_status().is_none(),
            "{} died:\n{}",
            p.name(),
            p.describe()
        );
    }
    for p in [
        &mut replayer,
        &mut detector,
        &mut tracker,
        &mut lifter,
        &mut router,
    ] {
        p.terminate();
        p.wait(STEP_TIMEOUT).await;
    }
    let _ = bus.session().close().await;
}
