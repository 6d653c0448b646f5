//! The deployment topology of `deploy/compose.yaml` without a container engine: one Linux network
//! namespace per process, each joined to the router's namespace by a veth pair on a bridge, the
//! nodes in zenoh client mode connected only to `egovox router`. A lockstep replay runs
//! replayer -> lifter -> detector -> tracker with the recorder following the tracker, and
//! everything replayed and tracked must arrive in the recording.
//!
//! Needs root (or CAP_NET_ADMIN) for `ip netns`; where that is not permitted the test says
//! SKIPPED and passes.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::*;

/// Runs `ip ARGS`; Err with its stderr when it fails.
fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Namespaces and links, removed on drop.
struct Topology {
    namespaces: Vec<String>,
}

impl Drop for Topology {
    fn drop(&mut self) {
        for ns in self.namespaces.iter().rev() {
            let _ = ip(&["netns", "del", ns]);
        }
    }
}

/// A process inside a namespace, killed on drop.
struct NsProc {
    name: String,
    child: Child,
    log: PathBuf,
}

impl NsProc {
    fn spawn(ns: &str, name: &str, dir: &Path, args: &[&str]) -> NsProc {
        let log = dir.join(format!("{name}.log"));
        let file = std::fs::File::create(&log).unwrap();
        let child = Command::new("ip")
            .args(["netns", "exec", ns])
            .arg(egovox_bin())
            .args(args)
            .stdin(Stdio::null())
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .env("NO_COLOR", "1")
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name} in {ns}: {e}"));
        NsProc {
            name: name.to_string(),
            child,
            log,
        }
    }

    fn logs(&self) -> String {
        let s = std::fs::read_to_string(&self.log).unwrap_or_default();
        format!("--- {} ---\n{}", self.name, tail(&s, 3000))
    }

    /// Waits for the process to exit successfully.
    async fn finish(&mut self, timeout: Duration, others: &[&NsProc]) {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(st) = self.child.try_wait().unwrap() {
                let all: Vec<String> = others.iter().map(|p| p.logs()).collect();
                assert!(
                    st.success(),
                    "{} failed ({st}):\n{}\n{}",
                    self.name,
                    self.logs(),
                    all.join("\n")
                );
                return;
            }
            if Instant::now() > deadline {
                let all: Vec<String> = others.iter().map(|p| p.logs()).collect();
                panic!(
                    "{} did not finish in {timeout:?}:\n{}\n{}",
                    self.name,
                    self.logs(),
                    all.join("\n")
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
}

impl Drop for NsProc {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Router namespace with a bridge at 10.78.{net}.1/24, and one namespace per node on it.
fn build(tag: &str, net: u8, nodes: &[&str]) -> Result<(Topology, Vec<String>, String), String> {
    let mut topo = Topology {
        namespaces: Vec::new(),
    };
    let router_ns = format!("egv{tag}-router");
    ip(&["netns", "add", &router_ns])?;
    topo.namespaces.push(router_ns.clone());
    let in_router = |args: &[&str]| {
        let mut a = vec!["-n", router_ns.as_str()];
        a.extend_from_slice(args);
        ip(&a)
    };
    in_router(&["link", "set", "lo", "up"])?;
    in_router(&["link", "add", "br0", "type", "bridge"])?;
    in_router(&["addr", "add", &format!("10.78.{net}.1/24"), "dev", "br0"])?;
    in_router(&["link", "set", "br0", "up"])?;
    let mut names = Vec::new();
    for (i, node) in nodes.iter().enumerate() {
        let ns = format!("egv{tag}-{node}");
        ip(&["netns", "add", &ns])?;
        topo.namespaces.push(ns.clone());
        // veth names are at most 15 bytes
        let (a, b) = (format!("v{tag}n{i}"), format!("v{tag}r{i}"));
        ip(&[
            "-n", &ns, "link", "add", &a, "type", "veth", "peer", "name", &b, "netns", &router_ns,
        ])?;
        ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        ip(&[
            "-n",
            &ns,
            "addr",
            "add",
            &format!("10.78.{net}.{}/24", 10 + i),
            "dev",
            &a,
        ])?;
        ip(&["-n", &ns, "link", "set", &a, "up"])?;
        in_router(&["link", "set", &b, "master", "br0"])?;
        in_router(&["link", "set", &b, "up"])?;
        names.push(ns);
    }
    Ok((topo, names, router_ns))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pipeline_across_network_namespaces_through_the_router() {
    // Short tag: namespace and veth names carry it (veth names are limited to 15 bytes).
    let tag = format!("{}", std::process::id() % 10_000);
    let net = (std::process::id() % 200 + 20) as u8;
    let nodes = ["replayer", "lifter", "detector", "tracker", "recorder"];
    let (_topo, ns, router_ns) = match build(&tag, net, &nodes) {
        Ok(t) => t,
        Err(e) if e.contains("Operation not permitted") || e.contains("Permission denied") => {
            eprintln!("SKIPPED: network namespaces are not permitted here ({e})");
            return;
        }
        Err(e) => panic!("cannot build the namespace topology: {e}"),
    };
    let dir = tempfile::tempdir().unwrap();
    let bus_ns = unique_namespace("netns");
    let router_ep = format!("tcp/10.78.{net}.1:7447");
    let mut router = NsProc::spawn(
        &router_ns,
        "router",
        dir.path(),
        &["router", "--listen", &router_ep, "--namespace", &bus_ns],
    );
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let recording = root.join("recordings/sim-demo.mcap");
    let out = dir.path().join("run.mcap");
    let csv = dir.path().join("scene.csv");
    let client = [
        "--mode",
        "client",
        "--connect",
        router_ep.as_str(),
        "--namespace",
        bus_ns.as_str(),
    ];
    let with = |args: &[&str]| -> Vec<String> {
        args.iter()
            .chain(client.iter())
            .map(|s| s.to_string())
            .collect()
    };
    let spawn = |i: usize, args: Vec<String>| {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        NsProc::spawn(&ns[i], nodes[i], dir.path(), &a)
    };
    let mut lifter = spawn(
        1,
        with(&["node", "lifter", "--pace", "lockstep", "--stop-on-eos"]),
    );
    let mut detector = spawn(
        2,
        with(&[
            "node",
            "detector",
            "--pace",
            "lockstep",
            "--stop-on-eos",
            "--follow",
            "lifter",
        ]),
    );
    let mut tracker = spawn(
        3,
        with(&[
            "node",
            "tracker",
            "--pace",
            "lockstep",
            "--stop-on-eos",
            "--follow",
            "detector",
            "--out-csv",
            csv.to_str().unwrap(),
        ]),
    );
    let mut recorder = spawn(
        4,
        with(&[
            "record",
            "--out",
            out.to_str().unwrap(),
            "--pace",
            "lockstep",
            "--stop-on-eos",
            "--follow",
            "tracker",
            "--topics",
            "sensor/rgb/frame",
            "pred/obbs",
            "scene/obbs",
        ]),
    );
    // The replayer waits for every node (models load first), then paces on the chain's end.
    let mut replayer = spawn(
        0,
        with(&[
            "replay",
            recording.to_str().unwrap(),
            "--end",
            "6",
            "--topics",
            "sensor/**",
            "--pace",
            "lockstep",
            "--rate",
            "0",
            "--wait-for",
            "lifter",
            "detector",
            "tracker",
            "recorder",
            "--timeout",
            "120",
        ]),
    );
    replayer
        .finish(
            Duration::from_secs(300),
            &[&router, &lifter, &detector, &tracker, &recorder],
        )
        .await;
    for p in [&mut lifter, &mut detector, &mut tracker, &mut recorder] {
        p.finish(Duration::from_secs(60), &[]).await;
    }
    let file = open_complete(&out);
    let c = counts(&read_all(&out));
    let _ = file;
    assert_eq!(
        c.get("sensor/rgb/frame"),
        Some(&60),
        "6 s of RGB frames at 10 Hz: {c:?}"
    );
    let snippets = c.get("pred/obbs").copied().unwrap_or(0);
    assert!(
        snippets >= 10,
        "snippets every 0.5 s once the window is full: {c:?}"
    );
    // one scene per detector update, plus the sequence scene at the end of the stream
    assert_eq!(c.get("scene/obbs").copied(), Some(snippets + 1), "{c:?}");
    assert!(csv.is_file(), "tracker CSV written");
    // nodes listen nowhere: the only listener is the router's, on the bridge
    assert!(
        router.child.try_wait().unwrap().is_none(),
        "router alive:\n{}",
        router.logs()
    );
}
