//! The built-in web page in headless Chromium during a replay of the demo recording: the whole
//! pipeline runs in one `egovox run --view` process; the replay is paused once the tracker has
//! boxes, and the counts the page's status panel shows (read from the DOM Chromium rendered)
//! must equal the viewer's `/api/state` and the tracker's scene. A screenshot is saved.
//!
//! Chromium comes from Debian (`.ci/run` installs it). Where it is missing the test says so and
//! passes, unless `EGOVOX_REQUIRE_CHROMIUM=1` (set by `.ci/run`), where that is a failure.

mod common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::*;
use egovox_proto::{topics, v1};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

fn chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("EGOVOX_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .iter()
        .map(PathBuf::from)
        .find(|p| p.is_file())
}

async fn get_state(port: u16) -> Option<serde_json::Value> {
    let mut s = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .ok()?;
    s.write_all(b"GET /api/state HTTP/1.1\r\nHost: localhost\r\n\r\n")
        .await
        .ok()?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.ok()?;
    let end = buf.windows(4).position(|w| w == b"\r\n\r\n")?;
    serde_json::from_slice(&buf[end + 4..]).ok()
}

/// The numbers the page shows, from a state document.
fn shown(state: &serde_json::Value) -> [(&'static str, u64); 6] {
    let s = &state["status"];
    let n = |k: &str| s[k].as_u64().unwrap_or(u64::MAX);
    [
        ("stat-frames", n("frames")),
        ("stat-snippets", n("snippets")),
        ("stat-tracks", n("tracks")),
        ("stat-gt", n("gt_boxes")),
        ("stat-mesh", n("mesh_triangles")),
        ("stat-points", n("points")),
    ]
}

/// Text of the element with `id` in a serialized DOM (the elements hold just their value).
fn element_text<'a>(dom: &'a str, id: &str) -> Option<&'a str> {
    let at = dom.find(&format!("id=\"{id}\""))?;
    let rest = &dom[at..];
    let open = rest.find('>')? + 1;
    let close = rest[open..].find('<')?;
    Some(rest[open..open + close].trim())
}

fn chromium_args(profile: &Path) -> Vec<String> {
    [
        "--headless",
        "--no-sandbox",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--disable-quic",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--window-size=1400,850",
        "--virtual-time-budget=6000",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([format!("--user-data-dir={}", profile.display())])
    .collect()
}

async fn run_chromium(bin: &Path, args: Vec<String>, what: &str) -> std::process::Output {
    let mut cmd = tokio::process::Command::new(bin);
    cmd.args(args).kill_on_drop(true);
    within(Duration::from_secs(90), what, cmd.output())
        .await
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", bin.display()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn web_page_shows_the_live_scene_in_headless_chromium() {
    let Some(chrome) = chromium() else {
        if std::env::var_os("EGOVOX_REQUIRE_CHROMIUM").is_some() {
            panic!(
                "EGOVOX_REQUIRE_CHROMIUM is set but no chromium was found (apt-get install chromium)"
            );
        }
        eprintln!("SKIPPED: no /usr/bin/chromium (apt-get install chromium; .ci/run installs it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let recording = root.join("recordings/sim-demo.mcap");
    let ns = unique_namespace("viewer-page");
    let (zport, http, ws) = (free_port(), free_port(), free_port());
    let (http_addr, ws_addr) = (format!("127.0.0.1:{http}"), format!("127.0.0.1:{ws}"));
    let out = dir.path().join("out");
    let args: Vec<String> = [
        "run",
        "--recording",
        recording.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-record",
        "--pace",
        "lockstep",
        "--rate",
        "0",
        "--view",
        "--http",
        &http_addr,
        "--ws",
        &ws_addr,
        "--namespace",
        &ns,
        "--listen",
        &endpoint(zport),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut run = Proc::spawn("run", dir.path(), &args);

    // Wait for the tracker's first boxes (the model loads, then snippets flow).
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        if let Some(s) = get_state(http).await
            && s["status"]["tracks"].as_u64().unwrap_or(0) >= 1
            && s["status"]["snippets"].as_u64().unwrap_or(0) >= 6
        {
            break;
        }
        if let Some(st) = run.try_status() {
            panic!("egovox run exited early ({st}):\n{}", run.describe());
        }
        assert!(
            Instant::now() < deadline,
            "no tracked boxes in time:\n{}",
            run.describe()
        );
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    // Pause the replay, then wait until every node has drained (the state stops changing).
    let mut pause = run_to_end(
        "pause",
        dir.path(),
        &[
            "control",
            "--namespace",
            &ns,
            "--connect",
            &endpoint(zport),
            "pause",
        ],
    )
    .await;
    pause.expect_success(STEP_TIMEOUT).await;
    let mut last = get_state(http).await.expect("state");
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        tokio::time::sleep(Duration::from_secs(2)).await;
        let now = get_state(http).await.expect("state");
        if shown(&now) == shown(&last) && now["version"] == last["version"] {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the scene never settled after the pause"
        );
        last = now;
    }
    let state = last;

    // The page as Chromium renders it.
    let profile = tempfile::tempdir().unwrap();
    let url = format!("http://{http_addr}/");
    let mut a = chromium_args(profile.path());
    a.extend(["--dump-dom".to_string(), url.clone()]);
    let dump = run_chromium(&chrome, a, "chromium --dump-dom").await;
    let dom = String::from_utf8_lossy(&dump.stdout).into_owned();
    assert!(
        dom.contains("data-ready=\"1\""),
        "the page never applied a state:\n{}\n{}",
        tail(&dom, 3000),
        tail(&String::from_utf8_lossy(&dump.stderr), 2000)
    );
    let updates: u64 = element_text(&dom, "stat-updates").unwrap().parse().unwrap();
    assert!(updates >= 2, "page applied {updates} state polls");
    for (id, want) in shown(&state) {
        let got = element_text(&dom, id).unwrap_or_else(|| panic!("no #{id} in the DOM"));
        assert_eq!(
            got,
            want.to_string(),
            "#{id} shows {got}, /api/state says {want}"
        );
    }
    assert_eq!(
        element_text(&dom, "stat-gt"),
        Some("34"),
        "the demo scene's 34 GT boxes"
    );
    assert_eq!(element_text(&dom, "stat-state"), Some("live"));
    // The tracker itself agrees with what the page shows.
    let peer = Peer::connect(&ns, zport).await;
    let scene: v1::Boxes = peer.query_one(topics::SCENE_OBBS, &v1::SceneQuery {}).await;
    assert_eq!(
        element_text(&dom, "stat-tracks"),
        Some(scene.boxes.len().to_string().as_str()),
        "tracked boxes on the page vs the tracker's scene"
    );
    let class_rows = dom.matches("<li").count();
    assert!(class_rows >= 1, "per-class list is empty");
    peer.close().await;

    // A screenshot, kept where cargo keeps test outputs.
    let shot = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("viewer-page.png");
    let mut a = chromium_args(profile.path());
    a.extend([format!("--screenshot={}", shot.display()), url]);
    let out = run_chromium(&chrome, a, "chromium --screenshot").await;
    let png = std::fs::read(&shot).unwrap_or_else(|e| {
        panic!(
            "no screenshot at {}: {e}\n{}",
            shot.display(),
            tail(&String::from_utf8_lossy(&out.stderr), 2000)
        )
    });
    assert_eq!(&png[1..4], b"PNG");
    assert!(png.len() > 20_000, "screenshot of {} bytes", png.len());
    eprintln!("screenshot: {}", shot.display());

    run.terminate();
    let status = run.wait(STEP_TIMEOUT).await;
    assert!(
        status.code().is_some() || status.signal_is_term(),
        "egovox run did not stop cleanly: {status}"
    );
}

trait SignalIsTerm {
    fn signal_is_term(&self) -> bool;
}

impl SignalIsTerm for std::process::ExitStatus {
    fn signal_is_term(&self) -> bool {
        use std::os::unix::process::ExitStatusExt;
        self.signal() == Some(libc::SIGTERM)
    }
}
