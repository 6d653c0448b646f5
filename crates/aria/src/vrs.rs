//! VRS input through the official `projectaria-tools` Python package.
//!
//! egovox does not parse VRS itself: it runs `tools/vrs_export.py`, which opens the file with
//! `projectaria_tools.core.data_provider` and streams the device's factory calibration and every
//! image of the selected camera streams, in capture-time order, over a pipe (one JSON line per
//! record, raw pixels after each frame record). Frames are handed out one at a time, so memory
//! stays at one image however long the recording is.
//!
//! Which interpreter and which script run is the caller's [`PythonConfig`]: this module reads no
//! environment. Without a configured folder the script is looked up in a `tools/` folder above
//! the running executable or the current directory, then in the source tree this crate was built
//! from; without a configured interpreter it is `python3`. [`PythonConfig::from_env`] is what the
//! command line starts from (`$EGOVOX_PYTHON`, `$EGOVOX_TOOLS_DIR`).

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::thread::JoinHandle;

use egovox_geom::CameraCalibration;
use serde_json::Value;

use crate::calib::factory_camera;
use crate::error::{FormatError, Location};

/// File name of the exporter script.
pub const EXPORTER: &str = "vrs_export.py";
/// Environment variable naming the folder that holds [`EXPORTER`] (read by
/// [`PythonConfig::from_env`] only).
pub const TOOLS_DIR_ENV: &str = "EGOVOX_TOOLS_DIR";
/// Environment variable naming the Python interpreter (read by [`PythonConfig::from_env`] only).
pub const PYTHON_ENV: &str = "EGOVOX_PYTHON";
/// Exit code of the exporter when projectaria-tools (or numpy) cannot be imported.
const EXIT_MISSING_MODULE: i32 = 3;
/// Largest frame the exporter may announce (Aria RGB at full resolution, 2880 x 2880 x 3, is
/// 25 MB); the bytes are allocated before they are read.
const MAX_FRAME_BYTES: u64 = 1 << 30;
/// Bytes of the exporter's stderr kept for error messages.
const STDERR_TAIL: usize = 4096;

/// Which Python and which exporter script to run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PythonConfig {
    /// Interpreter; None: `python3`.
    pub python: Option<PathBuf>,
    /// Folder with `vrs_export.py`; None: looked up (see the module docs).
    pub tools_dir: Option<PathBuf>,
}

impl PythonConfig {
    /// The configuration the environment gives: [`PYTHON_ENV`] and [`TOOLS_DIR_ENV`] where set
    /// (and not empty), the defaults otherwise.
    pub fn from_env() -> Self {
        let var = |name: &str| {
            std::env::var_os(name)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        };
        Self {
            python: var(PYTHON_ENV),
            tools_dir: var(TOOLS_DIR_ENV),
        }
    }

    /// The same configuration with `python` and `tools_dir` replaced where given (command-line
    /// flags over the environment).
    pub fn overridden(mut self, python: Option<PathBuf>, tools_dir: Option<PathBuf>) -> Self {
        if python.is_some() {
            self.python = python;
        }
        if tools_dir.is_some() {
            self.tools_dir = tools_dir;
        }
        self
    }

    /// The interpreter to run.
    pub fn interpreter(&self) -> PathBuf {
        self.python
            .clone()
            .unwrap_or_else(|| PathBuf::from("python3"))
    }

    /// The exporter script, or an error listing where it was looked for.
    pub fn exporter(&self) -> Result<PathBuf, FormatError> {
        let mut tried = Vec::new();
        let mut candidates: Vec<PathBuf> = Vec::new();
        if let Some(d) = &self.tools_dir {
            candidates.push(d.clone());
        } else {
            let mut roots = Vec::new();
            if let Ok(exe) = std::env::current_exe() {
                roots.push(exe);
            }
            if let Ok(cwd) = std::env::current_dir() {
                roots.push(cwd.join("."));
            }
            for r in roots {
                for a in r.ancestors().skip(1) {
                    candidates.push(a.join("tools"));
                }
            }
            candidates.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools"));
        }
        for d in candidates {
            let p = d.join(EXPORTER);
            if p.is_file() {
                return Ok(p);
            }
            tried.push(d.display().to_string());
        }
        Err(FormatError::MissingFile {
            path: PathBuf::from(EXPORTER),
            what: format!(
                "the VRS exporter script; name the folder holding it (--tools-dir or {TOOLS_DIR_ENV}) (looked in: {})",
                tried.join(", ")
            ),
        })
    }
}

/// The file a VRS frame came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VrsSource {
    /// The recording (`video.vrs`): camera images.
    Video,
    /// A depth recording (ADT `depth_images.vrs`): u16 millimetres.
    Depth,
}

/// One image stream the exporter selected.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VrsStream {
    /// Video or depth file.
    pub source: VrsSource,
    /// VRS stream id, e.g. `214-1`.
    pub stream_id: String,
    /// Aria camera label, e.g. `camera-rgb`.
    pub label: String,
    /// Frames it will deliver.
    pub frames: u64,
}

/// The device record: factory calibrations and selected streams.
#[derive(Debug, Clone, PartialEq)]
pub struct VrsDevice {
    /// projectaria-tools version that read the file.
    pub tool_version: String,
    /// Factory calibrations of the cameras with a supported model, by label.
    pub calibrations: Vec<CameraCalibration>,
    /// Labels of cameras whose model egovox does not support (eye tracking).
    pub unsupported_cameras: Vec<String>,
    /// Selected image streams.
    pub streams: Vec<VrsStream>,
}

impl VrsDevice {
    /// The factory calibration of a label.
    pub fn calibration(&self, label: &str) -> Option<&CameraCalibration> {
        self.calibrations.iter().find(|c| c.label == label)
    }
}

/// Element type of a frame's pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelType {
    /// 8-bit.
    U8,
    /// 16-bit little-endian.
    U16,
}

/// One image from the exporter.
#[derive(Debug, Clone, PartialEq)]
pub struct VrsFrame {
    /// Video or depth.
    pub source: VrsSource,
    /// VRS stream id.
    pub stream_id: String,
    /// Aria camera label.
    pub label: String,
    /// Index of the frame in its stream.
    pub index: u64,
    /// Capture time on the device clock, nanoseconds.
    pub t_ns: i64,
    /// Exposure, nanoseconds (0 when unknown).
    pub exposure_ns: i64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Interleaved channels (1 grey or depth, 3 RGB).
    pub channels: u32,
    /// Element type.
    pub pixel: PixelType,
    /// Row-major pixels.
    pub data: Vec<u8>,
}

/// A running exporter, read frame by frame.
pub struct VrsExport {
    vrs: PathBuf,
    python: String,
    child: Child,
    stdout: BufReader<ChildStdout>,
    stderr: Option<JoinHandle<String>>,
    line: Vec<u8>,
    finished: bool,
    frames: u64,
    /// The device record.
    pub device: VrsDevice,
}

impl std::fmt::Debug for VrsExport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VrsExport")
            .field("vrs", &self.vrs)
            .field("frames", &self.frames)
            .finish()
    }
}

impl VrsExport {
    /// Starts the exporter on `vrs` (and `depth`, when given) for the camera `labels`.
    pub fn spawn(
        vrs: &Path,
        depth: Option<&Path>,
        labels: &[&str],
        config: &PythonConfig,
        info_only: bool,
    ) -> Result<Self, FormatError> {
        if !vrs.is_file() {
            return Err(FormatError::MissingFile {
                path: vrs.to_path_buf(),
                what: "the VRS recording".into(),
            });
        }
        let script = config.exporter()?;
        let python = config.interpreter();
        let mut cmd = Command::new(&python);
        cmd.arg(&script)
            .arg(vrs)
            .arg("--labels")
            .arg(labels.join(","));
        if let Some(d) = depth {
            cmd.arg("--depth").arg(d);
        }
        if info_only {
            cmd.arg("--info");
        }
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().map_err(|e| FormatError::PythonMissing {
            python: python.display().to_string(),
            detail: format!("cannot run `{}` ({e})", python.display()),
        })?;
        let stdout = BufReader::with_capacity(1 << 20, child.stdout.take().expect("piped stdout"));
        let mut err = child.stderr.take().expect("piped stderr");
        let stderr = std::thread::spawn(move || {
            let mut tail: Vec<u8> = Vec::new();
            let mut buf = [0u8; 8192];
            while let Ok(n) = err.read(&mut buf) {
                if n == 0 {
                    break;
                }
                tail.extend_from_slice(&buf[..n]);
                if tail.len() > 4 * STDERR_TAIL {
                    tail.drain(..tail.len() - STDERR_TAIL);
                }
            }
            clean_log(&String::from_utf8_lossy(&tail))
        });
        let mut me = VrsExport {
            vrs: vrs.to_path_buf(),
            python: python.display().to_string(),
            child,
            stdout,
            stderr: Some(stderr),
            line: Vec::new(),
            finished: false,
            frames: 0,
            device: VrsDevice {
                tool_version: String::new(),
                calibrations: Vec::new(),
                unsupported_cameras: Vec::new(),
                streams: Vec::new(),
            },
        };
        let first = match me.read_record()? {
            Some(v) if v["type"] == "device" => v,
            Some(v) => return Err(me.fail(format!("expected the device record, got {v}"))),
            None => return Err(me.fail_eof()),
        };
        me.device = me.parse_device(&first)?;
        Ok(me)
    }

    /// The VRS file being read.
    pub fn path(&self) -> &Path {
        &self.vrs
    }

    /// The next frame in capture-time order; None after the last one.
    pub fn next_frame(&mut self) -> Result<Option<VrsFrame>, FormatError> {
        if self.finished {
            return Ok(None);
        }
        let v = match self.read_record()? {
            Some(v) => v,
            None => return Err(self.fail_eof()),
        };
        match v["type"].as_str() {
            Some("frame") => {}
            Some("end") => {
                let n = v["frames"].as_u64().unwrap_or(0);
                if n != self.frames {
                    return Err(self.fail(format!(
                        "the end record counts {n} frames, {} were received",
                        self.frames
                    )));
                }
                self.finished = true;
                self.wait()?;
                return Ok(None);
            }
            _ => return Err(self.fail(format!("unexpected record {v}"))),
        }
        let text = |k: &str| v[k].as_str().unwrap_or("").to_string();
        let num = |k: &str| v[k].as_u64();
        let (Some(w), Some(h), Some(c), Some(n)) =
            (num("width"), num("height"), num("channels"), num("nbytes"))
        else {
            return Err(self.fail(format!("frame record without size fields: {v}")));
        };
        let pixel = match v["dtype"].as_str() {
            Some("u8") => PixelType::U8,
            Some("u16") => PixelType::U16,
            other => return Err(self.fail(format!("unsupported pixel type {other:?}"))),
        };
        let elem = if pixel == PixelType::U8 { 1 } else { 2 };
        // The sizes are any u64 the record holds: checked, so a bad record is an error.
        let size = [h, c, elem].iter().try_fold(w, |a, &b| a.checked_mul(b));
        if size != Some(n) {
            return Err(self.fail(format!("frame of {w}x{h}x{c} announces {n} bytes")));
        }
        if n > MAX_FRAME_BYTES || u32::try_from(w.max(h).max(c)).is_err() {
            return Err(self.fail(format!(
                "frame of {w}x{h}x{c} ({n} bytes) is over the limit of {MAX_FRAME_BYTES} bytes"
            )));
        }
        let mut data = vec![0u8; n as usize];
        if let Err(e) = self.stdout.read_exact(&mut data) {
            return Err(self.fail(format!("frame data cut short ({e})")));
        }
        self.frames += 1;
        Ok(Some(VrsFrame {
            source: if v["source"] == "depth" {
                VrsSource::Depth
            } else {
                VrsSource::Video
            },
            stream_id: text("stream_id"),
            label: text("label"),
            index: num("index").unwrap_or(0),
            t_ns: v["capture_timestamp_ns"].as_i64().unwrap_or(-1),
            exposure_ns: v["exposure_ns"].as_i64().unwrap_or(0),
            width: w as u32,
            height: h as u32,
            channels: c as u32,
            pixel,
            data,
        }))
    }

    /// Reads to the end (for `--info` runs) and waits for the exporter to exit.
    pub fn finish(mut self) -> Result<(), FormatError> {
        while self.next_frame()?.is_some() {}
        Ok(())
    }

    fn read_record(&mut self) -> Result<Option<Value>, FormatError> {
        self.line.clear();
        let n = self
            .stdout
            .read_until(b'\n', &mut self.line)
            .map_err(|e| FormatError::Vrs {
                vrs: self.vrs.clone(),
                detail: format!("reading the exporter's output: {e}"),
            })?;
        if n == 0 {
            return Ok(None);
        }
        serde_json::from_slice(&self.line).map(Some).map_err(|e| {
            let shown = String::from_utf8_lossy(&self.line[..self.line.len().min(200)]).to_string();
            self.fail(format!("malformed record ({e}): {shown}"))
        })
    }

    fn parse_device(&mut self, v: &Value) -> Result<VrsDevice, FormatError> {
        let at = Location::file(&self.vrs).with_column("factory calibration");
        let mut device = VrsDevice {
            tool_version: v["projectaria_tools"].as_str().unwrap_or("").to_string(),
            calibrations: Vec::new(),
            unsupported_cameras: Vec::new(),
            streams: Vec::new(),
        };
        for c in v["calibrations"]
            .as_array()
            .map(Vec::as_slice)
            .unwrap_or(&[])
        {
            match factory_camera(c, &at)? {
                Some(cal) => device.calibrations.push(cal),
                None => device
                    .unsupported_cameras
                    .push(c["label"].as_str().unwrap_or("?").to_string()),
            }
        }
        for s in v["streams"].as_array().map(Vec::as_slice).unwrap_or(&[]) {
            device.streams.push(VrsStream {
                source: if s["source"] == "depth" {
                    VrsSource::Depth
                } else {
                    VrsSource::Video
                },
                stream_id: s["stream_id"].as_str().unwrap_or("").to_string(),
                label: s["label"].as_str().unwrap_or("").to_string(),
                frames: s["frames"].as_u64().unwrap_or(0),
            });
        }
        Ok(device)
    }

    /// Waits for the process and turns a failure into an error.
    fn wait(&mut self) -> Result<(), FormatError> {
        let status = self.child.wait().map_err(|e| FormatError::Vrs {
            vrs: self.vrs.clone(),
            detail: format!("waiting for the exporter: {e}"),
        })?;
        let log = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        if status.success() {
            return Ok(());
        }
        Err(self.status_error(status.code(), &log))
    }

    fn status_error(&self, code: Option<i32>, log: &str) -> FormatError {
        if code == Some(EXIT_MISSING_MODULE) {
            return FormatError::PythonMissing {
                python: self.python.clone(),
                detail: last_line(log, "vrs_export:"),
            };
        }
        FormatError::Vrs {
            vrs: self.vrs.clone(),
            detail: format!(
                "the exporter exited with {}: {}",
                code.map_or("a signal".to_string(), |c| format!("status {c}")),
                log.trim()
            ),
        }
    }

    /// The error for output that stopped early: the exit status and stderr explain it.
    fn fail_eof(&mut self) -> FormatError {
        match self.wait() {
            Err(e) => e,
            Ok(()) => FormatError::Vrs {
                vrs: self.vrs.clone(),
                detail: "the exporter's output ended before its end record".into(),
            },
        }
    }

    fn fail(&mut self, detail: String) -> FormatError {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let log = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        FormatError::Vrs {
            vrs: self.vrs.clone(),
            detail: format!("{detail}; exporter log: {}", log.trim()),
        }
    }
}

impl Drop for VrsExport {
    fn drop(&mut self) {
        if !self.finished {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Removes ANSI colour codes and projectaria-tools' INFO/DEBUG lines from a log.
fn clean_log(s: &str) -> String {
    let mut out = String::new();
    for line in s.lines() {
        let mut clean = String::new();
        let mut chars = line.chars();
        while let Some(c) = chars.next() {
            if c == '\u{1b}' {
                for d in chars.by_ref() {
                    if d.is_ascii_alphabetic() {
                        break;
                    }
                }
            } else {
                clean.push(c);
            }
        }
        if clean.contains("][INFO]") || clean.contains("][DEBUG]") || clean.trim().is_empty() {
            continue;
        }
        out.push_str(clean.trim_end());
        out.push('\n');
    }
    if out.len() > STDERR_TAIL {
        let cut = out.len() - STDERR_TAIL;
        let cut = (cut..out.len())
            .find(|&i| out.is_char_boundary(i))
            .unwrap_or(0);
        out = out[cut..].to_string();
    }
    out
}

fn last_line(log: &str, prefix: &str) -> String {
    log.lines()
        .rev()
        .find(|l| l.contains(prefix))
        .or_else(|| log.lines().last())
        .unwrap_or("")
        .trim()
        .to_string()
}
