//! One scene folder in the ASE layout, indexed for snippet sampling.
//!
//! Inputs: `calibration.json` (or, for a real ASE folder without it, the ASE RGB calibration
//! rescaled to the image size), `trajectory.csv` (MPS columns, frame i = row i),
//! `gt_scene_obbs.csv`, `obb_visibility.csv` / `visible_obbs.csv`, `semidense_points.csv.gz` and
//! `semidense_observations.csv.gz`. Output: [`SceneData`] with f64 device poses, per-stream
//! file locations, GT boxes with per-frame visibility, and per-frame observed point indices.
//! Images and depth maps are not read here; a snippet reads only its own frames.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use egovox_aria::{Diagnostics, calib, obb_csv, points, trajectory};
use egovox_geom::{CameraCalibration, Se3};

use super::{DataError, Stream};
use egovox_evl::snippet::SceneBox;

pub use egovox_proto::taxonomy::NUM_CLASSES;

/// One camera of a scene and where its files are.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneCamera {
    pub stream: Stream,
    /// Calibration at the stored image size; `t_device_camera` with device = rig.
    pub calibration: CameraCalibration,
    /// Folder of the images, named `{prefix}{frame:07}{suffix}`.
    pub image_dir: PathBuf,
    pub image_prefix: String,
    pub image_suffix: String,
    /// Folder of the ray-distance depth maps (`depth{frame:07}.png`), when there is one.
    pub depth_dir: Option<PathBuf>,
}

impl SceneCamera {
    /// Path of the image of a frame.
    pub fn image_path(&self, frame: usize) -> PathBuf {
        self.image_dir.join(format!(
            "{}{frame:07}{}",
            self.image_prefix, self.image_suffix
        ))
    }

    /// Path of the depth map of a frame, when the stream has depth.
    pub fn depth_path(&self, frame: usize) -> Option<PathBuf> {
        self.depth_dir
            .as_ref()
            .map(|d| d.join(format!("depth{frame:07}.png")))
    }
}

/// A scene folder: poses, cameras, GT boxes and semi-dense points.
#[derive(Debug, Clone)]
pub struct SceneData {
    pub dir: PathBuf,
    /// Frame times (ns), ascending; frame i = row i of `trajectory.csv`.
    pub times_ns: Vec<i64>,
    /// `T_world_device` per frame (device = rig = left SLAM camera).
    pub ts_world_device: Vec<Se3>,
    /// Cameras in [`Stream::ALL`] order (only those the folder has).
    pub cameras: Vec<SceneCamera>,
    /// GT boxes (empty when the folder has no `gt_scene_obbs.csv`).
    pub boxes: Vec<SceneBox>,
    /// Per frame: indices into `boxes` of the visible boxes, ascending.
    pub visible: Vec<Vec<usize>>,
    /// Semi-dense points that pass the EFM3D filter (`inv_dist_std <= 0.005`, `dist_std <= 0.05`).
    pub points: points::PointCloud,
    /// Per frame: indices into `points` observed at that frame by any camera, most certain
    /// first (ascending `inv_dist_std`, then uid), without repeats.
    pub frame_points: Vec<Vec<u32>>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    }
}

impl SceneData {
    /// Opens and indexes a scene folder (see the module docs for the files).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, DataError> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(DataError::Missing {
                what: "scene folder".into(),
                path: dir,
            });
        }
        let cameras = read_cameras(&dir)?;

        let traj_path = dir.join("trajectory.csv");
        // Strict: a skipped row would shift every later frame index (frame i = row i).
        let traj = trajectory::read_mps_trajectory(&traj_path, &mut Diagnostics::new(true))?;
        let times_ns: Vec<i64> = traj.samples.iter().map(|s| s.t_ns).collect();
        let ts_world_device: Vec<Se3> = traj.samples.iter().map(|s| s.t_world_device).collect();
        let frames = FrameClock::new(&times_ns);

        let boxes_path = dir.join("gt_scene_obbs.csv");
        let boxes = if boxes_path.is_file() {
            read_boxes(&boxes_path)?
        } else {
            Vec::new()
        };
        let visible = read_visibility(&dir, &boxes, &frames)?;

        let (points, frame_points) = read_points(&dir, &frames)?;
        tracing::debug!(
            dir = %dir.display(),
            frames = times_ns.len(),
            boxes = boxes.len(),
            points = points.len(),
            "scene opened"
        );
        Ok(Self {
            dir,
            times_ns,
            ts_world_device,
            cameras,
            boxes,
            visible,
            points,
            frame_points,
        })
    }

    /// Number of frames (trajectory rows).
    pub fn num_frames(&self) -> usize {
        self.times_ns.len()
    }

    /// The camera of a stream, when the folder has it.
    pub fn camera(&self, stream: Stream) -> Option<&SceneCamera> {
        self.cameras.iter().find(|c| c.stream == stream)
    }
}

/// Maps timestamps to frame indices: exact match, else the nearest frame within half the
/// smallest frame gap (MPS observation times are the frames' capture times).
pub(crate) struct FrameClock {
    times: Vec<i64>,
    exact: HashMap<i64, usize>,
    tolerance_ns: i64,
}

impl FrameClock {
    pub(crate) fn new(times: &[i64]) -> Self {
        let min_gap = times
            .windows(2)
            .map(|w| w[1] - w[0])
            .filter(|&g| g > 0)
            .min()
            .unwrap_or(100_000_000);
        Self {
            times: times.to_vec(),
            exact: times.iter().enumerate().map(|(i, &t)| (t, i)).collect(),
            tolerance_ns: min_gap / 2,
        }
    }

    pub(crate) fn frame_of(&self, t_ns: i64) -> Option<usize> {
        if let Some(&i) = self.exact.get(&t_ns) {
            return Some(i);
        }
        let k = self.times.partition_point(|&t| t < t_ns);
        [k.checked_sub(1), Some(k)]
            .into_iter()
            .flatten()
            .filter(|&i| i < self.times.len())
            .min_by_key(|&i| (self.times[i] - t_ns).abs())
            .filter(|&i| (self.times[i] - t_ns).abs() < self.tolerance_ns)
    }
}

fn read_cameras(dir: &Path) -> Result<Vec<SceneCamera>, DataError> {
    let cal_path = dir.join("calibration.json");
    let mut cameras = Vec::new();
    if cal_path.is_file() {
        let entries = calib::read_calibration_json(&cal_path, &mut Diagnostics::new(true))?;
        for e in entries {
            let Some(stream) = Stream::from_name(e.stream) else {
                continue;
            };
            let (folder, prefix, suffix) = default_files(stream);
            let image_dir = dir.join(e.image_folder.as_deref().unwrap_or(folder));
            let depth_dir = match (&e.depth_folder, stream) {
                (Some(d), _) => Some(dir.join(d)),
                (None, Stream::Rgb) => Some(dir.join("depth")),
                (None, _) => None,
            };
            cameras.push(SceneCamera {
                stream,
                calibration: e.calibration,
                image_dir,
                image_prefix: prefix.into(),
                image_suffix: suffix.into(),
                depth_dir: depth_dir.filter(|d| d.is_dir()),
            });
        }
    } else {
        // A real ASE folder: RGB only, with the fixed ASE calibration at the stored size.
        let (folder, prefix, suffix) = default_files(Stream::Rgb);
        let image_dir = dir.join(folder);
        let first = image_dir.join(format!("{prefix}{:07}{suffix}", 0));
        if !first.is_file() {
            return Err(DataError::Missing {
                what: "calibration.json, or the first RGB image of an ASE folder".into(),
                path: first,
            });
        }
        let (w, h) = image::image_dimensions(&first).map_err(|e| DataError::Image {
            path: first.clone(),
            detail: e.to_string(),
        })?;
        let calibration =
            calib::rescale_to(&egovox_geom::aria::ase_rgb_704(), w, h).map_err(|detail| {
                DataError::Image {
                    path: first.clone(),
                    detail,
                }
            })?;
        let depth_dir = Some(dir.join("depth")).filter(|d| d.is_dir());
        cameras.push(SceneCamera {
            stream: Stream::Rgb,
            calibration,
            image_dir,
            image_prefix: prefix.into(),
            image_suffix: suffix.into(),
            depth_dir,
        });
    }
    cameras.sort_by_key(|c| c.stream);
    if let Some(w) = cameras.windows(2).find(|w| w[0].stream == w[1].stream) {
        return Err(DataError::Parse {
            path: cal_path,
            line: 0,
            detail: format!("camera `{}` is listed twice", w[0].stream.name()),
        });
    }
    Ok(cameras)
}

fn read_boxes(path: &Path) -> Result<Vec<SceneBox>, DataError> {
    let rows = obb_csv::read_obb_csv(path)?;
    let mut seen = HashMap::new();
    let mut out = Vec::with_capacity(rows.len());
    for (k, row) in rows.into_iter().enumerate() {
        // Rows carry no line number; one header line and no blank lines in efm3d's files.
        let line = k as u64 + 2;
        let b = row.obb;
        let sem_id = u32::try_from(b.class_id)
            .ok()
            .filter(|&s| (s as usize) < NUM_CLASSES)
            .ok_or_else(|| DataError::Parse {
                path: path.to_path_buf(),
                line,
                detail: format!(
                    "sem_id {} of instance {} is not in 0..{NUM_CLASSES}",
                    b.class_id, b.instance_id
                ),
            })?;
        if let Some(prev) = seen.insert(b.instance_id, line) {
            return Err(DataError::Parse {
                path: path.to_path_buf(),
                line,
                detail: format!("instance {} repeats line {prev}", b.instance_id),
            });
        }
        let obb = b.to_obb().map_err(|e| DataError::Parse {
            path: path.to_path_buf(),
            line,
            detail: e.to_string(),
        })?;
        out.push(SceneBox {
            obb,
            instance: b.instance_id,
            sem_id,
            name: b.class_name,
        });
    }
    Ok(out)
}

/// A small CSV reader for files the Aria readers do not cover: header by name, rows as fields.
struct CsvTable {
    path: PathBuf,
    header: Vec<String>,
    rows: Vec<(u64, Vec<String>)>,
}

impl CsvTable {
    fn read(path: &Path) -> Result<Self, DataError> {
        let text = std::fs::read_to_string(path).map_err(io_err(path))?;
        let mut lines = text.lines().enumerate();
        let header = lines
            .next()
            .map(|(_, l)| l.split(',').map(|s| s.trim().to_string()).collect())
            .unwrap_or_default();
        let rows = lines
            .filter(|(_, l)| !l.trim().is_empty())
            .map(|(i, l)| {
                (
                    i as u64 + 1,
                    l.split(',').map(|s| s.trim().to_string()).collect(),
                )
            })
            .collect();
        Ok(Self {
            path: path.to_path_buf(),
            header,
            rows,
        })
    }

    fn find(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    fn column(&self, name: &str) -> Result<usize, DataError> {
        self.find(name).ok_or_else(|| DataError::Parse {
            path: self.path.clone(),
            line: 1,
            detail: format!(
                "missing column `{name}` (header has: {})",
                self.header.join(",")
            ),
        })
    }

    fn parse<T: std::str::FromStr>(
        &self,
        line: u64,
        row: &[String],
        col: usize,
    ) -> Result<T, DataError> {
        let text = row.get(col).map(String::as_str).unwrap_or("");
        text.parse().map_err(|_| DataError::Parse {
            path: self.path.clone(),
            line,
            detail: format!(
                "column `{}`: `{text}` is not a valid value",
                self.header[col]
            ),
        })
    }
}

/// Per-frame visible boxes: `obb_visibility.csv` (`visible` column), else `visible_obbs.csv`,
/// else every box in every frame (a folder without visibility information).
fn read_visibility(
    dir: &Path,
    boxes: &[SceneBox],
    frames: &FrameClock,
) -> Result<Vec<Vec<usize>>, DataError> {
    let n = frames.times.len();
    let by_instance: HashMap<i64, usize> = boxes
        .iter()
        .enumerate()
        .map(|(i, b)| (b.instance, i))
        .collect();
    let mut visible = vec![BTreeSet::new(); n];
    let vis_path = dir.join("obb_visibility.csv");
    let obbs_path = dir.join("visible_obbs.csv");
    let unknown = |path: &Path, line: u64, inst: i64| DataError::Parse {
        path: path.to_path_buf(),
        line,
        detail: format!("instance {inst} is not in gt_scene_obbs.csv"),
    };
    if vis_path.is_file() {
        let t = CsvTable::read(&vis_path)?;
        let c_inst = t.column("instance")?;
        let c_vis = t.column("visible")?;
        // rows name their frame, or (older files) only its time
        let frame_col = match t.find("frame") {
            Some(c) => Ok(c),
            None => Err(t.column("time_ns")?),
        };
        for (line, row) in &t.rows {
            if t.parse::<u8>(*line, row, c_vis)? == 0 {
                continue;
            }
            let frame = match frame_col {
                Ok(c) => t.parse::<usize>(*line, row, c)?,
                Err(c) => {
                    let time: i64 = t.parse(*line, row, c)?;
                    frames.frame_of(time).ok_or_else(|| DataError::Parse {
                        path: vis_path.clone(),
                        line: *line,
                        detail: format!("time {time} ns is no frame of trajectory.csv"),
                    })?
                }
            };
            if frame >= n {
                return Err(DataError::Parse {
                    path: vis_path.clone(),
                    line: *line,
                    detail: format!("frame {frame} is past the {n} trajectory rows"),
                });
            }
            let inst: i64 = t.parse(*line, row, c_inst)?;
            let b = by_instance
                .get(&inst)
                .ok_or_else(|| unknown(&vis_path, *line, inst))?;
            visible[frame].insert(*b);
        }
    } else if obbs_path.is_file() {
        for (k, row) in obb_csv::read_obb_csv(&obbs_path)?.into_iter().enumerate() {
            let line = k as u64 + 2;
            let frame = frames
                .frame_of(row.time_ns)
                .ok_or_else(|| DataError::Parse {
                    path: obbs_path.clone(),
                    line,
                    detail: format!("time {} ns is no frame of trajectory.csv", row.time_ns),
                })?;
            let inst = row.obb.instance_id;
            let b = by_instance
                .get(&inst)
                .ok_or_else(|| unknown(&obbs_path, line, inst))?;
            visible[frame].insert(*b);
        }
    } else {
        for v in &mut visible {
            v.extend(0..boxes.len());
        }
    }
    Ok(visible
        .into_iter()
        .map(|s| s.into_iter().collect())
        .collect())
}

/// Filtered points and, per frame, the indices of the points observed then.
fn read_points(
    dir: &Path,
    frames: &FrameClock,
) -> Result<(points::PointCloud, Vec<Vec<u32>>), DataError> {
    let n = frames.times.len();
    let pts_path = ["semidense_points.csv.gz", "global_points.csv.gz"]
        .iter()
        .map(|f| dir.join(f))
        .find(|p| p.is_file());
    let obs_path = dir.join("semidense_observations.csv.gz");
    let Some(pts_path) = pts_path else {
        return Ok((points::PointCloud::default(), vec![Vec::new(); n]));
    };
    // Lenient: a skipped point or observation only thins the cloud; the count is logged once.
    let mut diag = Diagnostics::new(false);
    let cloud = points::read_semidense_points(&pts_path, &mut diag)?;
    let mut per_frame = vec![Vec::new(); n];
    if obs_path.is_file() {
        let (obs, _serials) = points::read_observations(&obs_path, &mut diag)?;
        let mut unmatched = 0u64;
        for o in &obs {
            let Some(i) = cloud.find(o.uid) else {
                continue; // filtered out by EFM3D's thresholds
            };
            match frames.frame_of(o.t_ns) {
                Some(f) => per_frame[f].push(i as u32),
                None => unmatched += 1,
            }
        }
        if unmatched > 0 {
            tracing::warn!(
                unmatched,
                path = %obs_path.display(),
                "observations at times that are no trajectory frame were ignored"
            );
        }
    }
    if diag.warning_count() > 0 {
        tracing::warn!(
            warnings = diag.warning_count(),
            path = %pts_path.display(),
            "semi-dense rows skipped"
        );
    }
    for ids in &mut per_frame {
        ids.sort_unstable_by(|&a, &b| {
            let (a, b) = (a as usize, b as usize);
            cloud.inv_dist_std[a]
                .total_cmp(&cloud.inv_dist_std[b])
                .then(cloud.uid[a].cmp(&cloud.uid[b]))
        });
        ids.dedup();
    }
    Ok((cloud, per_frame))
}

/// Default image folder and file pattern of a stream in an ASE scene folder (`prefix`, `suffix`
/// around the 7-digit frame).
fn default_files(stream: Stream) -> (&'static str, &'static str, &'static str) {
    match stream {
        Stream::Rgb => ("rgb", "vignette", ".jpg"),
        Stream::SlamLeft => ("slam_left", "frame", ".png"),
        Stream::SlamRight => ("slam_right", "frame", ".png"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_clock_matches_exact_and_nearest_times() {
        let c = FrameClock::new(&[1_000, 1_100, 1_200]);
        assert_eq!(c.frame_of(1_100), Some(1));
        assert_eq!(c.frame_of(1_140), Some(1));
        assert_eq!(c.frame_of(1_160), Some(2));
        assert_eq!(c.frame_of(1_260), None);
        assert_eq!(c.frame_of(900), None);
    }
}
