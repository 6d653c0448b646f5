//! `egovox router` as the hub of a deployment: clients (replayer, recorder, the test) connected
//! only to it exchange data through it, `egovox health` sees their liveliness through it, and
//! when the router is killed (-9) and started again every client reconnects by itself.

mod common;

use std::time::Duration;

use common::*;
use egovox_proto::{topics, v1};

async fn healthy(dir: &std::path::Path, name: &str, ns: &str, port: u16, nodes: &[&str]) -> Proc {
    let ep = endpoint(port);
    let mut args = vec![
        "health",
        "--namespace",
        ns,
        "--mode",
        "client",
        "--connect",
        &ep,
        "--timeout",
        "10",
    ];
    args.extend_from_slice(nodes);
    run_to_end(name, dir, &args).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_reach_each_other_through_the_router_and_survive_its_restart() {
    let dir = tempfile::tempdir().unwrap();
    let ns = unique_namespace("router");
    let port = free_port();
    let mut router = start_router(dir.path(), "router1", &ns, port).await;

    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let recording = root.join("recordings/demo.mcap");
    let ep = endpoint(port);
    let out = dir.path().join("run.mcap");
    let rec_args = [
        "record",
        "--out",
        out.to_str().unwrap(),
        "--pace",
        "realtime",
        "--namespace",
        &ns,
        "--mode",
        "client",
        "--connect",
        &ep,
        "--topics",
        "sensor/rgb/frame",
    ];
    let mut recorder = Proc::spawn("recorder", dir.path(), &rec_args);
    let rep_args = [
        "replay",
        recording.to_str().unwrap(),
        "--loop",
        "--pace",
        "realtime",
        "--namespace",
        &ns,
        "--mode",
        "client",
        "--connect",
        &ep,
        "--topics",
        "sensor/rgb/frame",
    ];
    let mut replayer = Proc::spawn("replayer", dir.path(), &rep_args);
    let mut h = healthy(
        dir.path(),
        "health1",
        &ns,
        port,
        &["router", "recorder", "replayer"],
    )
    .await;
    h.expect_success(STEP_TIMEOUT).await;

    // The test, another client, receives the replayer's frames through the router.
    let bus = router_client(&ns, port).await;
    let frames = bus
        .session()
        .declare_subscriber(bus.key(&topics::camera_frame_topic("rgb")))
        .await
        .unwrap();
    let first = within(
        STEP_TIMEOUT,
        "a frame through the router",
        frames.recv_async(),
    )
    .await
    .unwrap();
    egovox_bus::decode::<v1::CameraFrame>("sensor/rgb/frame", &first.payload().to_bytes())
        .expect("a CameraFrame");

    // kill -9 the router; start it again on the same port.
    // SAFETY: kill(2) on our own child, not yet reaped.
    let rc = unsafe { libc::kill(router.pid() as libc::pid_t, libc::SIGKILL) };
    assert_eq!(rc, 0, "kill -9 router");
    router.wait(STEP_TIMEOUT).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    while frames.try_recv().ok().flatten().is_some() {}
    let mut router = start_router(dir.path(), "router2", &ns, port).await;

    // Every client comes back by itself: liveliness through the new router, data flowing.
    let mut h = healthy(
        dir.path(),
        "health2",
        &ns,
        port,
        &["router", "recorder", "replayer"],
    )
    .await;
    h.expect_success(STEP_TIMEOUT).await;
    let after = within(
        STEP_TIMEOUT,
        "a frame after the router restart",
        frames.recv_async(),
    )
    .await
    .unwrap();
    let meta = after
        .attachment()
        .and_then(|a| egovox_bus::Meta::decode(&a.to_bytes()))
        .expect("log time attachment");
    // the recorder keeps recording after the restart too: its file reaches past that frame
    tokio::time::sleep(Duration::from_secs(2)).await;
    recorder.terminate();
    recorder.expect_success(STEP_TIMEOUT).await;
    let file = open_complete(&out);
    let (_, last) = file.time_range().expect("recorded messages");
    assert!(
        last >= meta.log_time_ns,
        "the recorder stopped recording at the router restart (last {last}, frame after restart {})",
        meta.log_time_ns
    );
    assert!(
        replayer.try_status().is_none(),
        "the replayer died:\n{}",
        replayer.describe()
    );
    replayer.terminate();
    replayer.wait(STEP_TIMEOUT).await;
    router.terminate();
    router.wait(STEP_TIMEOUT).await;
    let _ = bus.session().close().await;
}
