//! A paused replayer process driven through its `control/replay` queryable: status, step,
//! refusal of a bad command, seek, resume, and the `egovox control` command line.

mod common;

use std::path::Path;

use common::*;
use egovox_proto::{topics, v1};
use egovox_recording::RecordedMessage;
use egovox_recording::testgen::{
    AriaCamera, PixelFormat, StreamSpec, TestRecordingSpec, write_test_recording,
};

fn command(op: v1::ReplayOp) -> v1::ReplayCommand {
    v1::ReplayCommand {
        op: op as i32,
        ..Default::default()
    }
}

/// Receives `n` data samples and checks they are `want`, in order, byte for byte.
async fn expect_published(data: &mut Sub<Vec<u8>>, want: &[RecordedMessage], what: &str) {
    for (i, w) in want.iter().enumerate() {
        let got = data
            .next(STEP_TIMEOUT)
            .await
            .unwrap_or_else(|| panic!("{what}: sample {i} of {} never arrived", want.len()));
        let bytes = got.value.expect("raw samples always decode");
        assert_eq!(
            (got.topic.as_str(), got.log_time_ns),
            (&*w.topic, Some(w.log_time_ns)),
            "{what}: sample {i}"
        );
        assert!(
            bytes == w.data,
            "{what}: sample {i} ({} @{}) has other bytes",
            w.topic,
            w.log_time_ns
        );
    }
}

/// Polls the replayer's status until `ok` holds (the state is updated just after publishing).
async fn eventually(
    peer: &Peer,
    what: &str,
    ok: impl Fn(&v1::ReplayState) -> bool,
) -> v1::ReplayState {
    let deadline = std::time::Instant::now() + STEP_TIMEOUT;
    loop {
        let s: v1::ReplayState = peer
            .query_one(topics::CONTROL_REPLAY, &command(v1::ReplayOp::Status))
            .await;
        if ok(&s) {
            return s;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "replayer state never showed {what}: {s:?}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

/// `egovox control --namespace NS --connect EP ARGS...`, run to the end.
async fn control_cli(dir: &Path, name: &str, ns: &str, port: u16, args: &[&str]) -> Proc {
    let ep = endpoint(port);
    let mut all = vec!["control", "--namespace", ns, "--connect", &ep];
    all.extend_from_slice(args);
    run_to_end(name, dir, &all).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_control_pause_resume_seek() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input.mcap");
    let tiny = |name: &str, format, camera| StreamSpec {
        name: name.into(),
        width: 64,
        height: 48,
        format,
        camera,
    };
    let spec = TestRecordingSpec {
        seconds: 3.0,
        streams: vec![
            tiny("rgb", PixelFormat::Rgb8, AriaCamera::Rgb),
            tiny("slam-left", PixelFormat::Mono8, AriaCamera::SlamLeft),
            tiny("slam-right", PixelFormat::Mono8, AriaCamera::SlamRight),
        ],
        recording_id: "e2e-control".into(),
        ..Default::default()
    };
    write_test_recording(&input, &spec).unwrap();
    let all = read_all(&input);
    let first_ns = all[0].log_time_ns;
    let last_ns = all.last().unwrap().log_time_ns;

    let ns = unique_namespace("control");
    let (mut replayer, port) = spawn_listening("replayer", dir.path(), |ep| {
        let mut a = vec!["replay".to_string(), input.display().to_string()];
        a.extend(
            [
                "--listen",
                ep,
                "--namespace",
                &ns,
                "--paused",
                "--pace",
                "realtime",
                "--rate",
                "4",
                "--timeout",
                "20",
            ]
            .map(String::from),
        );
        a
    })
    .await;
    let peer = Peer::connect(&ns, port).await;
    let mut data = peer.subscribe_raw("sensor/**").await;
    let mut gt = peer.subscribe_raw("gt/**").await;
    let mut clock = peer
        .subscribe::<v1::ReplayClock>(topics::REPLAY_CLOCK)
        .await;
    peer.wait_for_nodes(&["replayer"], STEP_TIMEOUT).await;
    let ctl = topics::CONTROL_REPLAY;

    // Paused before the first message. (The round trip also puts our subscriptions in place.)
    let s: v1::ReplayState = peer.query_one(ctl, &command(v1::ReplayOp::Status)).await;
    assert!(s.paused && !s.finished && s.error.is_empty(), "{s:?}");
    assert_eq!(s.published, 0, "{s:?}");
    assert_eq!(
        (s.start_ns, s.end_ns),
        (first_ns as i64, last_ns as i64),
        "{s:?}"
    );
    assert_eq!(s.rate, 4.0);

    let mut cli = control_cli(dir.path(), "control-status", &ns, port, &["status"]).await;
    cli.expect_success(STEP_TIMEOUT).await;
    let line = cli.stdout();
    assert!(
        line.contains("paused=true")
            && line.contains("published=0")
            && line.contains("finished=false"),
        "control status output\n{}",
        cli.describe()
    );

    // Under another namespace nobody answers: the command line says so and fails.
    let other = format!("{ns}-other");
    let mut cli = control_cli(dir.path(), "control-nobody", &other, port, &["status"]).await;
    cli.expect_failure(STEP_TIMEOUT).await;
    let want = format!("no replayer answered on {other}/control/replay");
    assert!(
        cli.stderr().contains(&want),
        "control error should say `{want}`\n{}",
        cli.describe()
    );

    // STEP 3 publishes exactly the first three messages.
    let step3 = v1::ReplayCommand {
        op: v1::ReplayOp::Step as i32,
        steps: 3,
        ..Default::default()
    };
    let s: v1::ReplayState = peer.query_one(ctl, &step3).await;
    assert!(s.error.is_empty(), "{s:?}");
    // gt/obbs comes first (same log time as the first rgb frame, earlier in the file).
    assert_eq!(&*all[0].topic, topics::GT_OBBS);
    expect_published(&mut gt, &all[..1], "step 3").await;
    expect_published(&mut data, &all[1..3], "step 3").await;
    let s = eventually(&peer, "3 published", |s| s.published >= 3).await;
    assert_eq!(
        (s.paused, s.published, s.position_ns),
        (true, 3, all[2].log_time_ns as i64),
        "{s:?}"
    );
    assert!(
        data.drain().is_empty() && gt.drain().is_empty(),
        "nothing beyond the steps while paused"
    );

    // A bad command is refused and changes nothing.
    let bad = v1::ReplayCommand {
        op: v1::ReplayOp::Rate as i32,
        rate: -1.0,
        ..Default::default()
    };
    let s: v1::ReplayState = peer.query_one(ctl, &bad).await;
    assert!(
        s.error.contains("rate must be a finite number >= 0"),
        "{s:?}"
    );
    assert_eq!((s.rate, s.paused, s.published), (4.0, true, 3), "{s:?}");

    // Seek to 2 s, then one step publishes the first message at or after it.
    let seek = v1::ReplayCommand {
        op: v1::ReplayOp::Seek as i32,
        seek_s: 2.0,
        ..Default::default()
    };
    let s: v1::ReplayState = peer.query_one(ctl, &seek).await;
    assert!(s.error.is_empty(), "{s:?}");
    let target = first_ns + 2_000_000_000;
    let from = all
        .iter()
        .position(|m| m.log_time_ns >= target)
        .expect("messages after 2 s");
    assert!(from > 3 && from + 1 < all.len());
    let step1 = v1::ReplayCommand {
        op: v1::ReplayOp::Step as i32,
        steps: 1,
        ..Default::default()
    };
    let s: v1::ReplayState = peer.query_one(ctl, &step1).await;
    assert!(s.error.is_empty(), "{s:?}");
    expect_published(&mut data, &all[from..from + 1], "step after seek").await;
    let s = eventually(&peer, "4 published", |s| s.published >= 4).await;
    assert_eq!((s.paused, s.published), (true, 4), "{s:?}");
    assert_eq!(s.position_ns, all[from].log_time_ns as i64, "{s:?}");

    // Resume: the rest of the recording from there, then the end of the stream.
    let s: v1::ReplayState = peer.query_one(ctl, &command(v1::ReplayOp::Resume)).await;
    assert!(!s.paused && s.error.is_empty(), "{s:?}");
    let eos = clock
        .wait_for(STEP_TIMEOUT, "the end-of-stream tick", |c| c.end_of_stream)
        .await
        .unwrap_or_else(|e| panic!("{e}\n{}", replayer.describe()));
    let published = 4 + (all.len() - from - 1) as u64;
    assert_eq!(eos.messages, published, "{eos:?}");
    expect_published(&mut data, &all[from + 1..], "after resume").await;
    assert!(
        data.drain().is_empty() && gt.drain().is_empty(),
        "nothing after the end of the stream"
    );
    replayer.expect_success(STEP_TIMEOUT).await;
    assert!(
        replayer
            .stderr()
            .contains(&format!("replayed {published} messages")),
        "replayer summary\n{}",
        replayer.describe()
    );
    peer.close().await;
}
