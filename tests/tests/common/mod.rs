//! Helpers shared by the end-to-end tests: the `egovox` binary (built on first use), free
//! loopback ports, child processes that die with the test, bounded waits, and a zenoh peer that
//! joins the processes under test.
//!
//! Every wait here has a deadline; when it passes the helper panics (or returns an error for the
//! caller to report with the children's logs), so a test fails with a reason instead of hanging.
//! Children are killed on drop, and by the kernel if the test process itself dies.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant, SystemTime};

use egovox_bus::{Bus, BusConfig, NodeStats, Publisher, Qos, RawPublisher, SessionMode};
use egovox_proto::Named;
use egovox_recording::{RecordedMessage, RecordingReader};

/// Default bound for one step (a process to finish, a message to arrive).
pub const STEP_TIMEOUT: Duration = Duration::from_secs(30);
/// Seconds the replayer waits for its sinks before giving up (passed as `--timeout`).
pub const REPLAYER_TIMEOUT_S: &str = "20";

// ---------------------------------------------------------------------------------------------
// The egovox binary
// ---------------------------------------------------------------------------------------------

/// Crates whose sources go into the `egovox` binary, relative to the workspace root.
const BINARY_SOURCES: &[&str] = &[
    "services/egovox",
    "services/replayer",
    "services/recorder",
    "services/lifter",
    "services/detector",
    "services/occupancy",
    "services/tracker",
    "services/fuser",
    "services/evaluator",
    "services/viewer",
    "crates/viz",
    "crates/evl",
    "crates/scene",
    "crates/metrics",
    "crates/bus",
    "crates/recording",
    "crates/geom",
    "proto",
];

/// Where cargo put this test executable, and so where the binary goes.
struct Layout {
    target_dir: PathBuf,
    profile_dir: PathBuf,
    /// Cargo profile name (`dev` for `target/debug`).
    profile: String,
    /// `--target` triple when the tests were cross-built (`target/<triple>/<profile>`).
    triple: Option<String>,
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests package lives inside the workspace")
        .to_path_buf()
}

fn layout() -> Layout {
    let exe = std::env::current_exe().expect("cannot locate the test executable");
    // <target>/<profile>/deps/<test executable>
    let deps = exe
        .parent()
        .expect("test executable has a parent directory");
    let profile_dir = deps
        .parent()
        .expect("deps/ lives in a profile directory")
        .to_path_buf();
    let dir_name = profile_dir
        .file_name()
        .and_then(OsStr::to_str)
        .unwrap_or("debug");
    let profile = match dir_name {
        "debug" => "dev".to_string(),
        other => other.to_string(),
    };
    let above = profile_dir
        .parent()
        .expect("profile directory lives in a target directory");
    // A target directory carries CACHEDIR.TAG; the per-triple directory below it does not.
    let cross = !above.join("CACHEDIR.TAG").exists()
        && above
            .parent()
            .is_some_and(|p| p.join("CACHEDIR.TAG").exists());
    let (target_dir, triple) = if cross {
        let triple = above
            .file_name()
            .and_then(OsStr::to_str)
            .map(str::to_string);
        (above.parent().expect("checked above").to_path_buf(), triple)
    } else {
        (above.to_path_buf(), None)
    };
    Layout {
        target_dir,
        profile_dir,
        profile,
        triple,
    }
}

fn modified(path: &Path) -> Option<SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

fn newest_in(path: &Path, newest: &mut Option<SystemTime>) {
    let Ok(meta) = std::fs::metadata(path) else {
        return;
    };
    if meta.is_dir() {
        let Ok(entries) = std::fs::read_dir(path) else {
            return;
        };
        for e in entries.flatten() {
            newest_in(&e.path(), newest);
        }
    } else if let Ok(m) = meta.modified()
        && newest.is_none_or(|n| m > n)
    {
        *newest = Some(m);
    }
}

/// Modification time of the newest source file that goes into the binary.
fn newest_source(root: &Path) -> Option<SystemTime> {
    let mut newest = None;
    for pkg in BINARY_SOURCES {
        let dir = root.join(pkg);
        for part in ["Cargo.toml", "build.rs", "src", "egovox"] {
            newest_in(&dir.join(part), &mut newest);
        }
    }
    newest
}

fn build_binary(root: &Path, layout: &Layout) {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let log = tempfile::NamedTempFile::new().expect("temporary file for the cargo log");
    let mut cmd = Command::new(&cargo);
    cmd.arg("build")
        .args(["-p", "egovox", "--profile", &layout.profile])
        .arg("--manifest-path")
        .arg(root.join("Cargo.toml"))
        .arg("--target-dir")
        .arg(&layout.target_dir);
    if let Some(t) = &layout.triple {
        cmd.args(["--target", t]);
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log.reopen().expect("reopen the cargo log"));
    let mut child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run {cargo:?} to build the egovox binary: {e}"));
    // Generous: another build may hold the target directory lock, and a cold build is slow.
    let deadline = Instant::now() + Duration::from_secs(900);
    let status = loop {
        match child.try_wait() {
            Ok(Some(s)) => break s,
            Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(100)),
            Ok(None) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("`cargo build -p egovox` did not finish within 900 s");
            }
            Err(e) => panic!("waiting for `cargo build -p egovox`: {e}"),
        }
    };
    if !status.success() {
        let out = std::fs::read_to_string(log.path()).unwrap_or_default();
        panic!(
            "cannot build the egovox binary the end-to-end tests run (`cargo build -p egovox --profile {}` {status}):\n{}",
            layout.profile,
            tail(&out, 6000)
        );
    }
}

fn locate_or_build() -> PathBuf {
    if let Some(p) = std::env::var_os("EGOVOX_BIN") {
        let p = PathBuf::from(p);
        assert!(p.is_file(), "EGOVOX_BIN={} is not a file", p.display());
        return p;
    }
    let root = workspace_root();
    let layout = layout();
    let bin = layout
        .profile_dir
        .join(format!("egovox{}", std::env::consts::EXE_SUFFIX));
    let fresh = match (modified(&bin), newest_source(&root)) {
        (Some(b), Some(s)) => b >= s,
        (Some(_), None) => true,
        (None, _) => false,
    };
    if !fresh {
        build_binary(&root, &layout);
    }
    assert!(
        bin.is_file(),
        "`cargo build -p egovox` succeeded but {} does not exist",
        bin.display()
    );
    bin
}

/// Path of the `egovox` binary next to this test executable (`EGOVOX_BIN` overrides); it is
/// built once per process when missing or older than its sources.
pub fn egovox_bin() -> &'static Path {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(locate_or_build)
}

// ---------------------------------------------------------------------------------------------
// Ports, namespaces, small utilities
// ---------------------------------------------------------------------------------------------

/// A loopback TCP port nobody listened on a moment ago.
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind 127.0.0.1:0");
    l.local_addr().expect("local address").port()
}

/// `tcp/127.0.0.1:{port}`.
pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A namespace no other test (or test process) uses.
pub fn unique_namespace(tag: &str) -> String {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let nanos = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!(
        "e2e-{tag}-{}-{}-{nanos}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

/// The last `max` bytes of `s` (on a char boundary).
pub fn tail(s: &str, max: usize) -> &str {
    if s.len() <= max {
        return s;
    }
    let mut start = s.len() - max;
    while !s.is_char_boundary(start) {
        start += 1;
    }
    &s[start..]
}

/// Runs `fut` with a deadline; panics naming `what` when it passes.
pub async fn within<T>(timeout: Duration, what: &str, fut: impl Future<Output = T>) -> T {
    match tokio::time::timeout(timeout, fut).await {
        Ok(v) => v,
        Err(_) => panic!("timed out after {timeout:?} waiting for {what}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Child processes
// ---------------------------------------------------------------------------------------------

/// A running `egovox` process. Killed (SIGKILL) and reaped on drop unless it already exited;
/// stdout and stderr go to files so a failing test can show them.
pub struct Proc {
    name: String,
    args: Vec<String>,
    child: Child,
    stdout: PathBuf,
    stderr: PathBuf,
    status: Option<ExitStatus>,
}

impl Proc {
    /// Starts `egovox ARGS...`, logging into `log_dir/{name}.{stdout,stderr}`.
    pub fn spawn<S: AsRef<OsStr>>(name: &str, log_dir: &Path, args: &[S]) -> Proc {
        let bin = egovox_bin();
        let stdout = log_dir.join(format!("{name}.stdout"));
        let stderr = log_dir.join(format!("{name}.stderr"));
        let file = |p: &Path| {
            std::fs::File::create(p).unwrap_or_else(|e| panic!("create {}: {e}", p.display()))
        };
        let mut cmd = Command::new(bin);
        cmd.args(args)
            .stdin(Stdio::null())
            .stdout(file(&stdout))
            .stderr(file(&stderr))
            .env("NO_COLOR", "1");
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::CommandExt;
            // SAFETY: prctl is async-signal-safe; the closure allocates nothing. If the test
            // process dies without running destructors (killed by a harness timeout), the child
            // gets SIGKILL too instead of lingering.
            unsafe {
                cmd.pre_exec(|| {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                    Ok(())
                });
            }
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {} ({name}): {e}", bin.display()));
        Proc {
            name: name.to_string(),
            args: args
                .iter()
                .map(|a| a.as_ref().to_string_lossy().into_owned())
                .collect(),
            child,
            stdout,
            stderr,
            status: None,
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Everything the process wrote to stdout so far.
    pub fn stdout(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    /// Everything the process wrote to stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Command line, status and log tails, for failure messages.
    pub fn describe(&self) -> String {
        format!(
            "--- {} (egovox {}) status {:?}\n--- stdout:\n{}\n--- stderr:\n{}",
            self.name,
            self.args.join(" "),
            self.status,
            tail(&self.stdout(), 4000),
            tail(&self.stderr(), 8000)
        )
    }

    /// Exit status if the process has exited.
    pub fn try_status(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self
                .child
                .try_wait()
                .unwrap_or_else(|e| panic!("try_wait {}: {e}", self.name));
        }
        self.status
    }

    /// Waits for the process to exit; kills it and panics with its logs after `timeout`.
    pub async fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.try_status() {
                return s;
            }
            if Instant::now() >= deadline {
                self.kill();
                panic!(
                    "{} did not exit within {timeout:?}\n{}",
                    self.name,
                    self.describe()
                );
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Waits for the process and asserts it exited with status 0.
    pub async fn expect_success(&mut self, timeout: Duration) {
        let status = self.wait(timeout).await;
        assert!(
            status.success(),
            "{} failed\n{}",
            self.name,
            self.describe()
        );
    }

    /// Waits for the process and asserts it failed (exit status != 0, not a signal).
    pub async fn expect_failure(&mut self, timeout: Duration) -> i32 {
        let status = self.wait(timeout).await;
        match status.code() {
            Some(c) if c != 0 => c,
            _ => panic!(
                "{} should have failed with an exit code\n{}",
                self.name,
                self.describe()
            ),
        }
    }

    /// Sends SIGTERM (a graceful stop request).
    pub fn terminate(&mut self) {
        assert!(
            self.try_status().is_none(),
            "{} already exited\n{}",
            self.name,
            self.describe()
        );
        let pid = libc::pid_t::try_from(self.pid()).expect("pid fits pid_t");
        // SAFETY: plain kill(2) on our own child, which has not been reaped (checked above).
        let rc = unsafe { libc::kill(pid, libc::SIGTERM) };
        assert_eq!(
            rc,
            0,
            "kill -TERM {pid}: {}",
            std::io::Error::last_os_error()
        );
    }

    fn kill(&mut self) {
        if self.try_status().is_none() {
            let _ = self.child.kill();
            self.status = self.child.wait().ok();
        }
    }

    /// Waits until the process accepts TCP connections on `port`; `Err` with its logs if it
    /// exits first, panics after `timeout`.
    pub async fn wait_listening(&mut self, port: u16, timeout: Duration) -> Result<(), String> {
        let deadline = Instant::now() + timeout;
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
        loop {
            if self.try_status().is_some() {
                return Err(self.describe());
            }
            if std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok() {
                return Ok(());
            }
            if Instant::now() >= deadline {
                self.kill();
                panic!(
                    "{} did not listen on {port} within {timeout:?}\n{}",
                    self.name,
                    self.describe()
                );
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Starts an `egovox` process that listens on a fresh loopback port (`listen_args(endpoint)`
/// gives its arguments) and waits until the port accepts connections. Retries with another
/// port when the process exits first (the port was taken in between).
pub async fn spawn_listening(
    name: &str,
    log_dir: &Path,
    listen_args: impl Fn(&str) -> Vec<String>,
) -> (Proc, u16) {
    let mut last = String::new();
    for attempt in 0..3 {
        let port = free_port();
        let mut p = Proc::spawn(
            &format!(
                "{name}{}",
                if attempt == 0 {
                    String::new()
                } else {
                    format!("-{attempt}")
                }
            ),
            log_dir,
            &listen_args(&endpoint(port)),
        );
        match p.wait_listening(port, STEP_TIMEOUT).await {
            Ok(()) => return (p, port),
            Err(logs) => last = logs,
        }
    }
    panic!("{name} exited before listening, three times; last attempt:\n{last}");
}

/// `egovox record --listen ... --namespace NS --out OUT EXTRA...`, listening.
pub async fn start_recorder(log_dir: &Path, ns: &str, out: &Path, extra: &[&str]) -> (Proc, u16) {
    spawn_listening("recorder", log_dir, |ep| {
        let mut a: Vec<String> = ["record", "--listen", ep, "--namespace", ns, "--out"]
            .map(String::from)
            .to_vec();
        a.push(out.display().to_string());
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    })
    .await
}

/// `egovox replay REC --connect tcp/127.0.0.1:PORT --namespace NS --timeout 20 EXTRA...`.
pub fn start_replayer(
    log_dir: &Path,
    ns: &str,
    port: u16,
    recording: &Path,
    extra: &[&str],
) -> Proc {
    let mut a: Vec<String> = vec!["replay".into(), recording.display().to_string()];
    a.extend([
        "--connect".to_string(),
        endpoint(port),
        "--namespace".into(),
        ns.into(),
    ]);
    a.extend(["--timeout".to_string(), REPLAYER_TIMEOUT_S.into()]);
    a.extend(extra.iter().map(|s| s.to_string()));
    Proc::spawn("replayer", log_dir, &a)
}

/// Runs `egovox ARGS...` to completion (bounded) and returns it for inspection.
pub async fn run_to_end<S: AsRef<OsStr>>(name: &str, log_dir: &Path, args: &[S]) -> Proc {
    let mut p = Proc::spawn(name, log_dir, args);
    p.wait(STEP_TIMEOUT).await;
    p
}

// ---------------------------------------------------------------------------------------------
// Recordings
// ---------------------------------------------------------------------------------------------

/// Every message of a recording in log-time order.
pub fn read_all(path: &Path) -> Vec<RecordedMessage> {
    let reader =
        RecordingReader::open(path).unwrap_or_else(|e| panic!("open {}: {e}", path.display()));
    reader
        .messages()
        .collect::<Result<Vec<_>, _>>()
        .unwrap_or_else(|e| panic!("read {}: {e}", path.display()))
}

/// Opens `path` and asserts it is a complete, indexed recording.
pub fn open_complete(path: &Path) -> RecordingReader {
    let reader =
        RecordingReader::open(path).unwrap_or_else(|e| panic!("open {}: {e}", path.display()));
    assert!(
        reader.recovery().is_none(),
        "{} needed recovery: {:?}",
        path.display(),
        reader.recovery()
    );
    assert!(reader.is_indexed(), "{} is not indexed", path.display());
    reader
}

/// Messages per topic.
pub fn counts(messages: &[RecordedMessage]) -> BTreeMap<String, u64> {
    let mut m = BTreeMap::new();
    for msg in messages {
        *m.entry(msg.topic.to_string()).or_default() += 1;
    }
    m
}

/// Asserts `got` equals `want` message for message: topic, type, log and publish time, bytes.
pub fn assert_same_messages(want: &[RecordedMessage], got: &[RecordedMessage], what: &str) {
    for (i, (w, g)) in want.iter().zip(got).enumerate() {
        let same = w.topic == g.topic
            && w.message_type == g.message_type
            && w.log_time_ns == g.log_time_ns
            && w.publish_time_ns == g.publish_time_ns
            && w.data == g.data;
        assert!(
            same,
            "{what}: message {i} differs: want {} {} @{} (publish {}, {} bytes), got {} {} @{} (publish {}, {} bytes{})",
            w.topic,
            w.message_type,
            w.log_time_ns,
            w.publish_time_ns,
            w.data.len(),
            g.topic,
            g.message_type,
            g.log_time_ns,
            g.publish_time_ns,
            g.data.len(),
            if w.data == g.data {
                ", same bytes"
            } else {
                ", different bytes"
            }
        );
    }
    assert_eq!(want.len(), got.len(), "{what}: message count");
}

/// The footer's summary-start offset, read straight from the file's last 36 bytes
/// (footer record: opcode 0x02, length 20, summary_start, summary_offset_start, crc; magic).
pub fn summary_start(file: &[u8]) -> u64 {
    const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";
    let n = file.len();
    assert!(
        n > 8 + 29 && &file[n - 8..] == MAGIC,
        "file does not end with the MCAP magic"
    );
    let footer = &file[n - 8 - 29..n - 8];
    assert_eq!(footer[0], 0x02, "footer opcode");
    assert_eq!(
        u64::from_le_bytes(footer[1..9].try_into().unwrap()),
        20,
        "footer length"
    );
    u64::from_le_bytes(footer[9..17].try_into().unwrap())
}

// ---------------------------------------------------------------------------------------------
// A zenoh peer inside the test
// ---------------------------------------------------------------------------------------------

/// One received sample: topic suffix, log time attachment, decoded value (or the error).
#[derive(Debug)]
pub struct Got<M> {
    pub topic: String,
    pub log_time_ns: Option<u64>,
    pub value: Result<M, String>,
}

/// A subscription feeding a channel; dropping it undeclares the subscriber.
pub struct Sub<M> {
    rx: tokio::sync::mpsc::UnboundedReceiver<Got<M>>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl<M: std::fmt::Debug> Sub<M> {
    /// Next sample, or `None` after `timeout` without one.
    pub async fn next(&mut self, timeout: Duration) -> Option<Got<M>> {
        tokio::time::timeout(timeout, self.rx.recv())
            .await
            .ok()
            .flatten()
    }

    /// The first decoded value passing `ok`, skipping others; `Err` naming `what` and the last
    /// value seen after `timeout`.
    pub async fn wait_for(
        &mut self,
        timeout: Duration,
        what: &str,
        mut ok: impl FnMut(&M) -> bool,
    ) -> Result<M, String> {
        let deadline = tokio::time::Instant::now() + timeout;
        let mut last: Option<M> = None;
        loop {
            match tokio::time::timeout_at(deadline, self.rx.recv()).await {
                Ok(Some(Got { value: Ok(v), .. })) => {
                    if ok(&v) {
                        return Ok(v);
                    }
                    last = Some(v);
                }
                Ok(Some(Got {
                    topic,
                    value: Err(e),
                    ..
                })) => {
                    return Err(format!(
                        "undecodable sample on {topic} waiting for {what}: {e}"
                    ));
                }
                Ok(None) => return Err(format!("subscription closed while waiting for {what}")),
                Err(_) => {
                    return Err(format!(
                        "timed out after {timeout:?} waiting for {what}; last seen: {last:#?}"
                    ));
                }
            }
        }
    }

    /// Whatever arrived so far.
    pub fn drain(&mut self) -> Vec<Got<M>> {
        let mut out = Vec::new();
        while let Ok(g) = self.rx.try_recv() {
            out.push(g);
        }
        out
    }
}

/// A zenoh peer of the test, connected to a process under test.
pub struct Peer {
    pub bus: Bus,
    stats: Arc<NodeStats>,
}

impl Peer {
    /// Opens a peer session under `ns` connected to `tcp/127.0.0.1:{port}`.
    pub async fn connect(ns: &str, port: u16) -> Peer {
        let cfg = BusConfig {
            namespace: ns.to_string(),
            connect: vec![endpoint(port)],
            ..Default::default()
        };
        let bus = within(
            STEP_TIMEOUT,
            "the test's zenoh session to open",
            Bus::open(&cfg),
        )
        .await
        .unwrap_or_else(|e| panic!("cannot open a zenoh session to port {port}: {e}"));
        Peer {
            bus,
            stats: Arc::new(NodeStats::new("e2e-test")),
        }
    }

    /// Waits for the liveliness tokens of `nodes`.
    pub async fn wait_for_nodes(&self, nodes: &[&str], timeout: Duration) {
        let names: Vec<String> = nodes.iter().map(|s| s.to_string()).collect();
        self.bus
            .wait_for_nodes(&names, timeout)
            .await
            .unwrap_or_else(|e| panic!("nodes {nodes:?} did not come up: {e}"));
    }

    /// Subscribes to `{ns}/{pattern}` decoding every sample as `M`.
    pub async fn subscribe<M: Named>(&self, pattern: &str) -> Sub<M> {
        self.subscribe_with(pattern, |b| M::decode(b).map_err(|e| e.to_string()))
            .await
    }

    /// Subscribes to `{ns}/{pattern}` keeping the payload bytes as they came.
    pub async fn subscribe_raw(&self, pattern: &str) -> Sub<Vec<u8>> {
        self.subscribe_with(pattern, |b| Ok(b.to_vec())).await
    }

    async fn subscribe_with<M: Send + 'static>(
        &self,
        pattern: &str,
        decode: impl Fn(&[u8]) -> Result<M, String> + Send + Sync + 'static,
    ) -> Sub<M> {
        let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
        let key = self.bus.key(pattern);
        let bus = self.bus.clone();
        let sub = self
            .bus
            .session()
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let topic = bus.suffix(sample.key_expr().as_str()).to_string();
                let value = decode(&sample.payload().to_bytes());
                let log_time_ns = sample
                    .attachment()
                    .and_then(|a| egovox_bus::Meta::decode(&a.to_bytes()))
                    .map(|m| m.log_time_ns);
                let _ = tx.send(Got {
                    topic,
                    log_time_ns,
                    value,
                });
            })
            .await
            .unwrap_or_else(|e| panic!("cannot subscribe to {key}: {e}"));
        Sub { rx, _sub: sub }
    }

    /// Lossless typed publisher on `{ns}/{suffix}`.
    pub async fn publisher<M: Named>(&self, suffix: &str) -> Publisher<M> {
        self.bus
            .publisher(suffix, Qos::lockstep(), self.stats.clone())
            .await
            .unwrap_or_else(|e| panic!("cannot declare a publisher on {suffix}: {e}"))
    }

    /// Lossless publisher of raw bytes with an explicit encoding.
    pub async fn raw_publisher(
        &self,
        suffix: &str,
        encoding: zenoh::bytes::Encoding,
    ) -> RawPublisher {
        self.bus
            .raw_publisher(suffix, encoding, Qos::lockstep(), self.stats.clone())
            .await
            .unwrap_or_else(|e| panic!("cannot declare a raw publisher on {suffix}: {e}"))
    }

    /// Sends one request to `{ns}/{suffix}` and expects exactly one reply.
    pub async fn query_one<Req: Named, Rep: Named>(&self, suffix: &str, req: &Req) -> Rep {
        let mut replies: Vec<Rep> = within(
            STEP_TIMEOUT,
            "a query reply",
            self.bus.query(suffix, req, Duration::from_secs(10)),
        )
        .await
        .unwrap_or_else(|e| panic!("query {suffix}: {e}"));
        assert_eq!(
            replies.len(),
            1,
            "expected one reply on {suffix}, got {}",
            replies.len()
        );
        replies.remove(0)
    }

    pub async fn close(self) {
        let _ = self.bus.session().close().await;
    }
}

// ---------------------------------------------------------------------------------------------
// A router and its clients
// ---------------------------------------------------------------------------------------------

/// Starts `egovox router` on loopback `port` under namespace `ns` and waits until it listens.
pub async fn start_router(log_dir: &Path, name: &str, ns: &str, port: u16) -> Proc {
    let mut router = Proc::spawn(
        name,
        log_dir,
        &["router", "--listen", &endpoint(port), "--namespace", ns],
    );
    router
        .wait_listening(port, STEP_TIMEOUT)
        .await
        .unwrap_or_else(|logs| panic!("router did not start:\n{logs}"));
    router
}

/// A zenoh client session of the test, connected only to the router on `port`.
pub async fn router_client(ns: &str, port: u16) -> Bus {
    let cfg = BusConfig {
        namespace: ns.to_string(),
        mode: SessionMode::Client,
        connect: vec![endpoint(port)],
        ..Default::default()
    };
    within(
        STEP_TIMEOUT,
        "a client session to the router",
        Bus::open(&cfg),
    )
    .await
    .unwrap_or_else(|e| panic!("cannot open a client session to port {port}: {e}"))
}
