//! The shipped mutual-TLS and access-control configs (`deploy/config/router-mtls.json5`,
//! `client-mtls.json5`, certificates from `deploy/make-certs.sh`) on `egovox router`: a client
//! with a certificate of the deployment's CA exchanges data; a client without a certificate, or
//! with one from another CA, cannot connect, so it can neither subscribe nor publish; and a node
//! whose certificate names it the detector cannot write the scene topics, while the tracker can.
//!
//! Needs `openssl` (Debian's, `.ci/run` installs it); where it is missing the test says SKIPPED.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::*;
use egovox_bus::{Bus, BusConfig};

fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

fn make_certs(dir: &Path, names: &[&str]) {
    let out = Command::new("bash")
        .arg(deploy().join("make-certs.sh"))
        .arg(dir)
        .args(names)
        .output()
        .expect("run make-certs.sh");
    assert!(
        out.status.success(),
        "make-certs.sh failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A shipped config with the certificate folder and endpoints of this test.
fn config(name: &str, tls_dir: &Path, port: u16, node_cert: &str, out: &Path) -> PathBuf {
    let text = std::fs::read_to_string(deploy().join("config").join(name)).unwrap();
    let text = text
        .replace(
            "/etc/egovox/tls/node",
            &format!("{}/{node_cert}", tls_dir.display()),
        )
        .replace("/etc/egovox/tls/", &format!("{}/", tls_dir.display()))
        .replace("tls/0.0.0.0:7447", &format!("tls/127.0.0.1:{port}"))
        .replace("tls/router:7447", &format!("tls/localhost:{port}"))
        .replace("timeout_ms: 30000", "timeout_ms: 3000");
    std::fs::write(out, text).unwrap();
    out.to_path_buf()
}

async fn open(cfg: PathBuf) -> Result<Bus, String> {
    let bus = BusConfig {
        namespace: "egovox".into(),
        config_file: Some(cfg),
        ..Default::default()
    };
    within(
        Duration::from_secs(20),
        "a TLS client session",
        Bus::open(&bus),
    )
    .await
    .map_err(|e| e.to_string())
}

/// Publishes `n` samples on `key` from `from` and counts how many `to` receives.
async fn delivered(from: &Bus, to: &Bus, suffix: &str) -> usize {
    let sub = to
        .session()
        .declare_subscriber(to.key(suffix))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    for i in 0..5u8 {
        from.session().put(from.key(suffix), vec![i]).await.unwrap();
    }
    let mut got = 0;
    while let Ok(Ok(_)) = tokio::time::timeout(Duration::from_millis(1500), sub.recv_async()).await
    {
        got += 1;
    }
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_keeps_strangers_out_and_acl_keeps_the_scene_to_its_writers() {
    if Command::new("openssl").arg("version").output().is_err() {
        eprintln!("SKIPPED: no openssl to make the test certificates (apt-get install openssl)");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let tls = dir.path().join("tls");
    make_certs(&tls, &["router", "viewer", "detector", "tracker"]);
    let rogue = dir.path().join("rogue");
    make_certs(&rogue, &["viewer"]);
    let port = free_port();
    let router_cfg = config(
        "router-mtls.json5",
        &tls,
        port,
        "",
        &dir.path().join("router.json5"),
    );
    let mut router = Proc::spawn(
        "router",
        dir.path(),
        &["router", "--zenoh-config", router_cfg.to_str().unwrap()],
    );
    router.wait_listening(port, STEP_TIMEOUT).await.unwrap();
    let client = |who: &str, certs: &Path| {
        config(
            "client-mtls.json5",
            certs,
            port,
            who,
            &dir.path().join(format!(
                "{who}-{}.json5",
                certs.file_name().unwrap().to_string_lossy()
            )),
        )
    };

    // Holders of the deployment's certificates talk through the router.
    let viewer = open(client("viewer", &tls)).await.expect("viewer connects");
    let detector = open(client("detector", &tls))
        .await
        .expect("detector connects");
    let tracker = open(client("tracker", &tls))
        .await
        .expect("tracker connects");
    assert_eq!(
        delivered(&detector, &viewer, "pred/obbs").await,
        5,
        "pred/obbs flows"
    );

    // The access control: the detector cannot write the scene, the tracker can.
    assert_eq!(
        delivered(&detector, &viewer, "scene/obbs").await,
        0,
        "detector wrote the scene"
    );
    assert_eq!(
        delivered(&tracker, &viewer, "scene/obbs").await,
        5,
        "tracker's scene lost"
    );

    // Without a client certificate: the handshake fails, no session, nothing in or out.
    let nocert = dir.path().join("nocert.json5");
    let text = std::fs::read_to_string(client("viewer", &tls)).unwrap();
    let text: String = text
        .lines()
        .filter(|l| !l.contains("connect_certificate") && !l.contains("connect_private_key"))
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&nocert, text).unwrap();
    assert!(
        open(nocert).await.is_err(),
        "a client without a certificate connected"
    );
    // A certificate from another CA (same common name): refused too.
    let mut stranger_cfg = std::fs::read_to_string(client("viewer", &rogue)).unwrap();
    // it trusts our CA for the router's certificate, but presents its own
    stranger_cfg = stranger_cfg.replace(
        &format!("{}/ca.pem", rogue.display()),
        &format!("{}/ca.pem", tls.display()),
    );
    let stranger = dir.path().join("stranger.json5");
    std::fs::write(&stranger, stranger_cfg).unwrap();
    assert!(
        open(stranger).await.is_err(),
        "a client with a foreign certificate connected"
    );
    // And plain TCP to the TLS port gets nowhere.
    let plain = BusConfig {
        namespace: "egovox".into(),
        mode: egovox_bus::SessionMode::Client,
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..Default::default()
    };
    let plain = tokio::time::timeout(Duration::from_secs(40), Bus::open(&plain)).await;
    assert!(
        !matches!(plain, Ok(Ok(_))),
        "a plain TCP client connected to the TLS router"
    );

    for b in [viewer, detector, tracker] {
        let _ = b.session().close().await;
    }
    router.terminate();
    router.wait(STEP_TIMEOUT).await;
}
