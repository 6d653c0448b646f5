//! Tracking of oriented 3D boxes across snippets (released EFM3D `ObbTracker`, 3D terms only).
//!
//! Per update: detections with prob <= 0.25 are dropped; the rest are assigned to tracks by the
//! Hungarian algorithm on `8 * (-p_det[class of track]) + 1 * L1(centres)`; an assignment is
//! accepted when the 3D IoU > 0.2. Accepted pairs update the track by a running average on SE(3)
//! (`T <- T exp(log(T^-1 T_det) / (w + 1))`, after snapping the detection to the nearest of the
//! 24 axis-permuting rotations when the relative rotation exceeds 45 degrees), and sizes,
//! probabilities and class distributions with weights w:1, `w <- min(w + 1, 30)`. Other
//! detections with prob > 0.3 start tracks. Tracks with w > 5 are confirmed; unconfirmed tracks
//! not matched for 1 s (and for at least two updates in a row) are deleted. The scene output is
//! the confirmed tracks after 3D NMS (IoU > 0.1 same class, > 0.15 any class). Ids are never
//! reused.
//! [`TrackerConfig::any_rate`] (what egovox's graph runs unless the model brings its own
//! settings) confirms in time instead: a track matched over at least 0.5 s with at least two
//! matches, which is what w > 5 means at the reference's 10 snippets a second, at any rate.
//! Differences from the reference: time comes from the caller's stamps (the reference counts
//! calls at 10 Hz), and an unconfirmed track survives one missed update at any snippet rate (at
//! 10 Hz, 1 s is ten updates, so the rule only matters at slower rates); the snapped detection's
//! size is permuted by the transpose of the snapping rotation (the one that keeps the box's
//! extent along each world direction); NMS keeps the older track by default so that ids stay
//! stable ([`NmsKeep::MoreProbable`] is the reference).

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use egovox_geom::{Obb, Se3, iou_3d, se3_exp, se3_from_wxyz_t, se3_log, se3_to_wxyz_t};

use crate::error::SceneError;

/// One detection given to the tracker (world frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// The box.
    pub obb: Obb,
    /// Detection probability (EVL: centerness).
    pub prob: f32,
    /// Class id (used as a one-hot distribution when `class_probs` is None).
    pub class_id: u32,
    /// Full class distribution, `num_classes` long, if the detector gives one.
    pub class_probs: Option<Vec<f32>>,
}

/// Tracker settings; [`TrackerConfig::released`] (the default), [`TrackerConfig::paper`] and
/// [`TrackerConfig::any_rate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// Detections with prob <= this are ignored (0.25).
    pub min_assoc_prob: f32,
    /// Unassociated detections with prob > this start a track (0.3).
    pub min_birth_prob: f32,
    /// Weight of the class term -p_det[class of track] in the matching cost (8).
    pub cost_class: f64,
    /// Weight of the L1 distance of the centres (m) in the matching cost (1).
    pub cost_center_l1: f64,
    /// An assignment is accepted when the 3D IoU is above this (0.2).
    pub min_assoc_iou: f64,
    /// Cap on the running-average weight (30).
    pub max_weight: f64,
    /// A track is confirmed when its weight is above this (5; paper: n_min = 2, i.e. 1), unless
    /// `confirm_after_s` is set.
    pub confirm_weight: f64,
    /// Confirmation in time: when set, a track is confirmed once its matches span at least this
    /// many seconds (birth to last match) and number at least `confirm_min_observations`,
    /// whatever the snippet rate, and `confirm_weight` is not used. None: the released count
    /// rule (weight > 5 is six matches: 0.5 s at 10 snippets a second, 2.5 s at 2).
    pub confirm_after_s: Option<f64>,
    /// Matches (birth included) a track confirmed in time needs (2).
    pub confirm_min_observations: u64,
    /// Unconfirmed tracks not matched for this long are deleted (1 s).
    pub unconfirmed_timeout_s: f64,
    /// Confirmed tracks not matched for this long are left out of the scene output, not deleted
    /// (released: 5 s with every track deemed observable).
    pub hide_after_s: f64,
    /// 3D NMS between confirmed tracks of the same class: IoU above this suppresses (0.1).
    pub nms_iou_same_class: Option<f64>,
    /// 3D NMS between confirmed tracks of any class (0.15; the paper has none).
    pub nms_iou_any_class: Option<f64>,
    /// Which of two overlapping confirmed tracks the 3D NMS keeps.
    pub nms_keep: NmsKeep,
    /// Relative rotations above this angle (rad) snap to the nearest 90-degree symmetry (pi/4).
    pub symmetry_snap_rad: f64,
    /// Length of class distributions (29 ASE classes).
    pub num_classes: usize,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self::released()
    }
}

impl TrackerConfig {
    /// The released EFM3D defaults (REFERENCE.md section 5).
    pub fn released() -> Self {
        Self {
            min_assoc_prob: 0.25,
            min_birth_prob: 0.3,
            cost_class: 8.0,
            cost_center_l1: 1.0,
            min_assoc_iou: 0.2,
            max_weight: 30.0,
            confirm_weight: 5.0,
            confirm_after_s: None,
            confirm_min_observations: 2,
            unconfirmed_timeout_s: 1.0,
            hide_after_s: 5.0,
            nms_iou_same_class: Some(0.1),
            nms_iou_any_class: Some(0.15),
            nms_keep: NmsKeep::Older,
            symmetry_snap_rad: std::f64::consts::FRAC_PI_4,
            num_classes: 29,
        }
    }

    /// The paper's variant: confirmation after 2 observations, class-aware 3D NMS at 0.1 only.
    /// (Its 2D IoU cost term w4 = 2 and 2D NMS need a camera and are not modelled here.)
    pub fn paper() -> Self {
        Self {
            confirm_weight: 1.0,
            nms_iou_any_class: None,
            ..Self::released()
        }
    }

    /// The released settings with confirmation in time instead of by count, for any snippet
    /// rate: confirmed after 0.5 s of matches (what weight > 5 means at the reference's 10
    /// snippets a second) and at least 2 matches.
    pub fn any_rate() -> Self {
        Self {
            confirm_after_s: Some(0.5),
            confirm_min_observations: 2,
            ..Self::released()
        }
    }

    /// Reads a tracker config file (JSON): every key optional (the released value where absent),
    /// unknown keys and out-of-range values refused with the key named.
    pub fn from_json_file(path: &Path) -> Result<Self, SceneError> {
        let bad = |reason: String| SceneError::Config {
            what: "tracker config file",
            reason: format!("{}: {reason}", path.display()),
        };
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let cfg: TrackerConfig = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        cfg.validate().map_err(|e| bad(e.to_string()))?;
        Ok(cfg)
    }

    /// Whether a track with these matches is confirmed.
    fn confirms(&self, weight: f64, num_observations: u64, span_ns: i64) -> bool {
        match self.confirm_after_s {
            Some(s) => {
                num_observations >= self.confirm_min_observations && span_ns >= secs_to_ns(s)
            }
            None => weight > self.confirm_weight,
        }
    }

    /// Checks ranges; the error names the first bad setting.
    pub fn validate(&self) -> Result<(), SceneError> {
        let bad = |what: &'static str, reason: String| Err(SceneError::Config { what, reason });
        for (what, v) in [
            ("tracker min_assoc_prob", f64::from(self.min_assoc_prob)),
            ("tracker min_birth_prob", f64::from(self.min_birth_prob)),
            ("tracker min_assoc_iou", self.min_assoc_iou),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(what, format!("must be in [0, 1], got {v}"));
            }
        }
        for (what, v) in [
            ("tracker cost_class", self.cost_class),
            ("tracker cost_center_l1", self.cost_center_l1),
            ("tracker confirm_weight", self.confirm_weight),
            ("tracker unconfirmed_timeout_s", self.unconfirmed_timeout_s),
            ("tracker symmetry_snap_rad", self.symmetry_snap_rad),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(what, format!("must be finite and >= 0, got {v}"));
            }
        }
        if !(self.max_weight.is_finite() && self.max_weight >= 1.0) {
            return bad(
                "tracker max_weight",
                format!("must be >= 1, got {}", self.max_weight),
            );
        }
        if let Some(s) = self.confirm_after_s
            && !(s.is_finite() && s >= 0.0)
        {
            return bad(
                "tracker confirm_after_s",
                format!("must be finite and >= 0, got {s}"),
            );
        }
        if self.confirm_min_observations == 0 {
            return bad("tracker confirm_min_observations", "must be >= 1".into());
        }
        if self.hide_after_s.is_nan() || self.hide_after_s < 0.0 {
            return bad(
                "tracker hide_after_s",
                format!("must be >= 0, got {}", self.hide_after_s),
            );
        }
        for (what, v) in [
            ("tracker nms_iou_same_class", self.nms_iou_same_class),
            ("tracker nms_iou_any_class", self.nms_iou_any_class),
        ] {
            if let Some(v) = v
                && !(0.0..=1.0).contains(&v)
            {
                return bad(what, format!("must be in [0, 1], got {v}"));
            }
        }
        if self.num_classes == 0 {
            return bad("tracker num_classes", "must be >= 1".into());
        }
        Ok(())
    }
}

/// The NMS rule for a pair of overlapping confirmed tracks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum NmsKeep {
    /// Keep the older track (lower id); the default: a scene object keeps its id when duplicate
    /// tracks of it swap their probability order.
    Older,
    /// Keep the more probable track, ties to the older (the released code).
    MoreProbable,
}

/// A tracked box.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// Stable id, never reused.
    pub id: u64,
    /// Running-average box.
    pub obb: Obb,
    /// Argmax of `class_probs`.
    pub class_id: u32,
    /// Running-average detection probability.
    pub prob: f32,
    /// Running-average class distribution.
    pub class_probs: Vec<f32>,
    /// Running-average weight (1 at birth, +1 per match, capped).
    pub weight: f64,
    /// Matched detections, birth included.
    pub num_observations: u64,
    /// Stamp of the birth (ns).
    pub first_seen_ns: i64,
    /// Stamp of the last match (ns).
    pub last_seen_ns: i64,
}

impl Track {
    /// Whether the track has enough observations to be reported.
    pub fn is_confirmed(&self, config: &TrackerConfig) -> bool {
        config.confirms(
            self.weight,
            self.num_observations,
            self.last_seen_ns.saturating_sub(self.first_seen_ns),
        )
    }
}

/// What one update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct UpdateStats {
    /// Detections rejected as invalid (non-finite or empty box, bad probability or class).
    pub invalid: usize,
    /// Detections dropped for low probability.
    pub low_prob: usize,
    /// Detections merged into a track.
    pub associated: usize,
    /// Tracks started.
    pub born: usize,
    /// Unconfirmed tracks deleted.
    pub deleted: usize,
}

/// A validated detection with its class distribution.
struct Prepared {
    obb: Obb,
    prob: f32,
    probs: Vec<f32>,
}

/// The tracker.
#[derive(Debug, Clone, PartialEq)]
pub struct ObbTracker {
    config: TrackerConfig,
    tracks: Vec<Track>,
    next_id: u64,
    last_stamp_ns: Option<i64>,
    rot90: Vec<Matrix3<f64>>,
}

/// The 24 rotations whose matrices permute the axes with signs (proper rotations only).
fn all_rot90() -> Vec<Matrix3<f64>> {
    let axes = [
        Vector3::x(),
        Vector3::y(),
        Vector3::z(),
        -Vector3::x(),
        -Vector3::y(),
        -Vector3::z(),
    ];
    let mut out = Vec::with_capacity(24);
    for a in &axes {
        for b in &axes {
            if a.dot(b) == 0.0 {
                out.push(Matrix3::from_columns(&[*a, *b, a.cross(b)]));
            }
        }
    }
    out
}

fn secs_to_ns(s: f64) -> i64 {
    (s * 1e9).round().clamp(i64::MIN as f64, i64::MAX as f64) as i64
}

fn argmax(v: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &p) in v.iter().enumerate() {
        if p > v[best] {
            best = i;
        }
    }
    best as u32
}

impl ObbTracker {
    /// An empty tracker.
    pub fn new(config: TrackerConfig) -> Result<Self, SceneError> {
        config.validate()?;
        Ok(Self {
            config,
            tracks: Vec::new(),
            next_id: 0,
            last_stamp_ns: None,
            rot90: all_rot90(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Every live track (confirmed or not), in id order.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// The id the next track will get.
    pub fn next_id(&self) -> u64 {
        self.next_id
    }

    fn prepare(&self, d: &Detection) -> Option<Prepared> {
        let n = self.config.num_classes;
        if d.obb.validate().is_err() || d.obb.size.iter().any(|&s| s <= 0.0) {
            return None;
        }
        if !(d.prob.is_finite() && (0.0..=1.0).contains(&d.prob)) {
            return None;
        }
        let probs = match &d.class_probs {
            Some(p) if p.len() == n && p.iter().all(|v| v.is_finite()) => p.clone(),
            Some(_) => return None,
            None if (d.class_id as usize) < n => {
                let mut p = vec![0.0; n];
                p[d.class_id as usize] = 1.0;
                p
            }
            None => return None,
        };
        Some(Prepared {
            obb: d.obb,
            prob: d.prob,
            probs,
        })
    }

    /// Feeds the detections of one snippet, stamped `stamp_ns` (non-decreasing).
    pub fn update(
        &mut self,
        stamp_ns: i64,
        detections: &[Detection],
    ) -> Result<UpdateStats, SceneError> {
        if let Some(last_ns) = self.last_stamp_ns
            && stamp_ns < last_ns
        {
            return Err(SceneError::StampWentBack { stamp_ns, last_ns });
        }
        let prev_stamp_ns = self.last_stamp_ns;
        self.last_stamp_ns = Some(stamp_ns);
        let mut stats = UpdateStats::default();
        let mut dets = Vec::with_capacity(detections.len());
        for d in detections {
            match self.prepare(d) {
                None => stats.invalid += 1,
                Some(p) if p.prob <= self.config.min_assoc_prob => stats.low_prob += 1,
                Some(p) => dets.push(p),
            }
        }
        if stats.invalid > 0 {
            tracing::warn!(
                invalid = stats.invalid,
                stamp_ns,
                "tracker skipped invalid detections"
            );
        }
        // Detections that may start a track, in the reference's order: assigned but gated out
        // (by detection index), then unassigned (by detection index).
        let mut candidates: Vec<usize> = Vec::new();
        if self.tracks.is_empty() {
            candidates.extend(0..dets.len());
        } else if !dets.is_empty() {
            let (rows, cols) = self.assign(&dets)?;
            let mut assigned = vec![false; dets.len()];
            for (&d, &t) in rows.iter().zip(&cols) {
                assigned[d] = true;
                if iou_3d(&dets[d].obb, &self.tracks[t].obb) > self.config.min_assoc_iou {
                    self.merge(t, &dets[d], stamp_ns);
                    stats.associated += 1;
                } else {
                    candidates.push(d);
                }
            }
            candidates.extend((0..dets.len()).filter(|&d| !assigned[d]));
        }
        for d in candidates {
            if dets[d].prob > self.config.min_birth_prob {
                self.birth(&dets[d], stamp_ns);
                stats.born += 1;
            }
        }
        // An unconfirmed track goes when unmatched for the timeout and, whatever the snippet
        // rate, for at least two updates in a row (matched at neither the previous update nor
        // this one). At the reference's 10 Hz the timeout alone decides; at one snippet a second
        // the timeout alone would delete a track for a single missed snippet.
        let timeout = secs_to_ns(self.config.unconfirmed_timeout_s);
        let before = self.tracks.len();
        let cfg = &self.config;
        self.tracks.retain(|t| {
            t.is_confirmed(cfg)
                || stamp_ns.saturating_sub(t.last_seen_ns) < timeout
                || prev_stamp_ns.is_some_and(|p| t.last_seen_ns >= p)
        });
        stats.deleted = before - self.tracks.len();
        tracing::debug!(
            stamp_ns,
            associated = stats.associated,
            born = stats.born,
            deleted = stats.deleted,
            tracks = self.tracks.len(),
            "tracker update"
        );
        Ok(stats)
    }

    /// Hungarian assignment of detections (rows) to tracks (columns).
    fn assign(&self, dets: &[Prepared]) -> Result<(Vec<usize>, Vec<usize>), SceneError> {
        let (nr, nc) = (dets.len(), self.tracks.len());
        let mut cost = Vec::with_capacity(nr * nc);
        for d in dets {
            let c = d.obb.center();
            for t in &self.tracks {
                let l1 = (c - t.obb.center()).abs().sum();
                let p = f64::from(d.probs[t.class_id as usize]);
                cost.push(self.config.cost_class * -p + self.config.cost_center_l1 * l1);
            }
        }
        lsap::solve(nr, nc, &cost, false).map_err(|e| SceneError::Assignment {
            rows: nr,
            cols: nc,
            reason: e.to_string(),
        })
    }

    fn birth(&mut self, d: &Prepared, stamp_ns: i64) {
        self.tracks.push(Track {
            id: self.next_id,
            obb: d.obb,
            class_id: argmax(&d.probs),
            prob: d.prob,
            class_probs: d.probs.clone(),
            weight: 1.0,
            num_observations: 1,
            first_seen_ns: stamp_ns,
            last_seen_ns: stamp_ns,
        });
        self.next_id += 1;
    }

    /// The detection pose and size, re-expressed in the 90-degree symmetric frame closest to the
    /// track's orientation when they differ by more than the snap angle.
    fn snapped(&self, track: &Obb, det: &Obb) -> (Se3, Vector3<f64>) {
        let rel = track.t_world_object.rotation.inverse() * det.t_world_object.rotation;
        if rel.angle() <= self.config.symmetry_snap_rad {
            return (det.t_world_object, det.size);
        }
        let r_rel = rel.to_rotation_matrix().into_inner();
        let best = self
            .rot90
            .iter()
            .min_by(|a, b| {
                let ang = |m: &Matrix3<f64>| Rotation3::from_matrix_unchecked(r_rel * m).angle();
                ang(a).total_cmp(&ang(b))
            })
            .copied()
            .unwrap_or_else(Matrix3::identity);
        let r90 = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(best));
        let mut pose = det.t_world_object;
        pose.rotation = det.t_world_object.rotation * r90;
        // New axis j is old axis k where best[(k, j)] = +-1, so it keeps old extent k.
        let size = best.transpose().abs() * det.size;
        (pose, size)
    }

    fn merge(&mut self, t: usize, d: &Prepared, stamp_ns: i64) {
        let track = &self.tracks[t];
        let (det_pose, det_size) = self.snapped(&track.obb, &d.obb);
        let w = track.weight;
        let wpp = w + 1.0;
        let xi: Vector6<f64> = se3_log(&(track.obb.t_world_object.inverse() * det_pose));
        let pose = track.obb.t_world_object * se3_exp(&(xi / wpp));
        let size = (track.obb.size * w + det_size) / wpp;
        let (wf, wppf) = (w as f32, wpp as f32);
        let max_weight = self.config.max_weight;
        let track = &mut self.tracks[t];
        track.obb = Obb {
            t_world_object: pose,
            size,
        };
        track.prob = (track.prob * wf + d.prob) / wppf;
        for (p, &q) in track.class_probs.iter_mut().zip(&d.probs) {
            *p = (*p * wf + q) / wppf;
        }
        track.class_id = argmax(&track.class_probs);
        track.weight = wpp.min(max_weight);
        track.num_observations += 1;
        track.last_seen_ns = stamp_ns;
    }

    /// The scene boxes: confirmed tracks matched within `hide_after_s` of the last update, after
    /// 3D NMS (every overlapping pair suppresses one member, see [`NmsKeep`]), in id order.
    pub fn scene_tracks(&self) -> Vec<Track> {
        let now = self.last_stamp_ns.unwrap_or(i64::MIN);
        let hide = secs_to_ns(self.config.hide_after_s);
        self.nms(
            self.tracks
                .iter()
                .filter(|t| {
                    t.is_confirmed(&self.config) && now.saturating_sub(t.last_seen_ns) < hide
                })
                .collect(),
        )
    }

    /// The whole sequence's scene: every confirmed track, however long ago it was last matched,
    /// after the same 3D NMS (what sequence-level evaluation scores at the end of a stream).
    pub fn sequence_tracks(&self) -> Vec<Track> {
        self.nms(
            self.tracks
                .iter()
                .filter(|t| t.is_confirmed(&self.config))
                .collect(),
        )
    }

    /// 3D NMS over `shown` (in id order).
    fn nms(&self, shown: Vec<&Track>) -> Vec<Track> {
        let mut suppressed = vec![false; shown.len()];
        for i in 0..shown.len() {
            for j in i + 1..shown.len() {
                let (a, b) = (shown[i], shown[j]);
                let any = self.config.nms_iou_any_class;
                let same = self
                    .config
                    .nms_iou_same_class
                    .filter(|_| a.class_id == b.class_id);
                let Some(thr) = [any, same].into_iter().flatten().reduce(f64::min) else {
                    continue;
                };
                if iou_3d(&a.obb, &b.obb) > thr {
                    // `shown` is in id order, so a is the older track.
                    if self.config.nms_keep == NmsKeep::MoreProbable && b.prob > a.prob {
                        suppressed[i] = true;
                    } else {
                        suppressed[j] = true;
                    }
                }
            }
        }
        shown
            .into_iter()
            .zip(suppressed)
            .filter(|(_, s)| !s)
            .map(|(t, _)| t.clone())
            .collect()
    }

    /// The full state, for saving.
    pub fn snapshot(&self) -> TrackerSnapshot {
        TrackerSnapshot {
            format: SNAPSHOT_FORMAT.to_owned(),
            version: SNAPSHOT_VERSION,
            config: self.config.clone(),
            next_id: self.next_id,
            last_stamp_ns: self.last_stamp_ns,
            tracks: self
                .tracks
                .iter()
                .map(|t| {
                    let (q, p) = se3_to_wxyz_t(&t.obb.t_world_object);
                    TrackRecord {
                        id: t.id,
                        q_wxyz_world_object: q,
                        t_world_object: p,
                        size: [t.obb.size.x, t.obb.size.y, t.obb.size.z],
                        class_id: t.class_id,
                        prob: t.prob,
                        class_probs: t.class_probs.clone(),
                        weight: t.weight,
                        num_observations: t.num_observations,
                        first_seen_ns: t.first_seen_ns,
                        last_seen_ns: t.last_seen_ns,
                    }
                })
                .collect(),
        }
    }

    /// Rebuilds a tracker from a snapshot, validating every field.
    pub fn from_snapshot(s: TrackerSnapshot) -> Result<Self, SceneError> {
        Self::restore(s, Path::new(""))
    }

    fn restore(s: TrackerSnapshot, path: &Path) -> Result<Self, SceneError> {
        let err = |reason: String| SceneError::Snapshot {
            reason,
            path: path.to_owned(),
        };
        if s.format != SNAPSHOT_FORMAT || s.version != SNAPSHOT_VERSION {
            return Err(err(format!(
                "format '{}' version {} is not '{SNAPSHOT_FORMAT}' version {SNAPSHOT_VERSION}",
                s.format, s.version
            )));
        }
        s.config.validate().map_err(|e| err(e.to_string()))?;
        let mut tracker = Self::new(s.config)?;
        let n = tracker.config.num_classes;
        let mut last_id = None;
        for r in s.tracks {
            let what = |m: String| err(format!("track {}: {m}", r.id));
            if last_id.is_some_and(|l| r.id <= l) || r.id >= s.next_id {
                return Err(what(format!(
                    "ids must increase and stay below next_id {}",
                    s.next_id
                )));
            }
            last_id = Some(r.id);
            let [w, x, y, z] = r.q_wxyz_world_object;
            let mut pose =
                se3_from_wxyz_t(w, x, y, z, r.t_world_object).map_err(|e| what(e.to_string()))?;
            let q = Quaternion::new(w, x, y, z);
            if (q.norm() - 1.0).abs() < 1e-12 {
                // Keep the stored bits: a restored tracker continues exactly like the saved one.
                pose.rotation = UnitQuaternion::new_unchecked(q);
            }
            let obb = Obb::new(pose, Vector3::from(r.size)).map_err(|e| what(e.to_string()))?;
            if r.class_probs.len() != n || r.class_probs.iter().any(|p| !p.is_finite()) {
                return Err(what(format!("class_probs must be {n} finite values")));
            }
            if r.class_id as usize >= n || !(r.prob.is_finite()) {
                return Err(what(format!(
                    "class {} / prob {} out of range",
                    r.class_id, r.prob
                )));
            }
            if !(r.weight.is_finite() && r.weight >= 1.0) {
                return Err(what(format!("weight {} must be >= 1", r.weight)));
            }
            tracker.tracks.push(Track {
                id: r.id,
                obb,
                class_id: r.class_id,
                prob: r.prob,
                class_probs: r.class_probs,
                weight: r.weight,
                num_observations: r.num_observations,
                first_seen_ns: r.first_seen_ns,
                last_seen_ns: r.last_seen_ns,
            });
        }
        tracker.next_id = s.next_id;
        tracker.last_stamp_ns = s.last_stamp_ns;
        Ok(tracker)
    }

    /// Saves the state as JSON (written to `<path>.tmp`, then renamed over `path`).
    pub fn save_json(&self, path: &Path) -> Result<(), SceneError> {
        let text =
            serde_json::to_string_pretty(&self.snapshot()).map_err(|e| SceneError::Snapshot {
                reason: format!("cannot encode: {e}"),
                path: path.to_owned(),
            })?;
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        std::fs::write(&tmp, text).map_err(|source| SceneError::Io {
            action: "write tracker snapshot",
            source,
            path: tmp.clone(),
        })?;
        std::fs::rename(&tmp, path).map_err(|source| SceneError::Io {
            action: "rename tracker snapshot into place",
            source,
            path: path.to_owned(),
        })?;
        tracing::info!(path = %path.display(), tracks = self.tracks.len(), "tracker state saved");
        Ok(())
    }

    /// Restores a tracker saved by [`Self::save_json`].
    pub fn load_json(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            action: "read tracker snapshot",
            source,
            path: path.to_owned(),
        })?;
        let snap: TrackerSnapshot =
            serde_json::from_str(&text).map_err(|e| SceneError::Snapshot {
                reason: format!("not a valid snapshot ({e})"),
                path: path.to_owned(),
            })?;
        Self::restore(snap, path)
    }
}

/// `format` field of a snapshot.
pub const SNAPSHOT_FORMAT: &str = "egovox-obb-tracker";
/// `version` field of a snapshot.
pub const SNAPSHOT_VERSION: u32 = 1;

/// Serializable tracker state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackerSnapshot {
    /// Always [`SNAPSHOT_FORMAT`].
    pub format: String,
    /// Always [`SNAPSHOT_VERSION`].
    pub version: u32,
    /// The settings in force.
    pub config: TrackerConfig,
    /// Id of the next track.
    pub next_id: u64,
    /// Stamp of the last update (ns).
    pub last_stamp_ns: Option<i64>,
    /// Live tracks in id order.
    pub tracks: Vec<TrackRecord>,
}

/// One track in a snapshot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackRecord {
    /// Track id.
    pub id: u64,
    /// Box rotation, quaternion (w, x, y, z).
    pub q_wxyz_world_object: [f64; 4],
    /// Box centre in the world (m).
    pub t_world_object: [f64; 3],
    /// Box side lengths (m).
    pub size: [f64; 3],
    /// Class id.
    pub class_id: u32,
    /// Running-average probability.
    pub prob: f32,
    /// Running-average class distribution.
    pub class_probs: Vec<f32>,
    /// Running-average weight.
    pub weight: f64,
    /// Matched detections.
    pub num_observations: u64,
    /// Birth stamp (ns).
    pub first_seen_ns: i64,
    /// Last match stamp (ns).
    pub last_seen_ns: i64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const HZ_NS: i64 = 100_000_000;

    fn gt_boxes() -> Vec<(Obb, u32)> {
        let b = |c: [f64; 3], s: [f64; 3], yaw: f64, class: u32| {
            (
                Obb::from_center_size_yaw(Vector3::from(c), Vector3::from(s), yaw),
                class,
            )
        };
        vec![
            b([1.0, 1.0, 0.4], [1.2, 0.8, 0.75], 0.1, 0),
            b([3.0, 1.0, 0.45], [0.5, 0.5, 0.9], 0.7, 3),
            b([3.8, 1.0, 0.45], [0.5, 0.5, 0.9], 0.7, 3),
            b([0.5, 3.5, 0.5], [2.0, 0.9, 1.0], -0.2, 1),
            b([4.5, 3.5, 1.0], [0.6, 1.5, 2.0], 0.0, 19),
            b([2.5, 2.5, 0.3], [0.3, 0.3, 0.6], 1.2, 13),
            b([5.5, 0.5, 1.5], [1.0, 0.1, 0.8], 0.0, 21),
            b([2.0, 4.2, 0.9], [0.35, 0.35, 0.5], 0.3, 16),
        ]
    }

    fn noisy(rng: &mut ChaCha8Rng, obb: &Obb, class: u32, prob: f32) -> Detection {
        let g = |rng: &mut ChaCha8Rng, s: f64| {
            // Sum of uniforms: cheap, bounded, roughly Gaussian.
            (0..4).map(|_| rng.random_range(-s..s)).sum::<f64>() * 0.5
        };
        let c = obb.center().coords + Vector3::new(g(rng, 0.03), g(rng, 0.03), g(rng, 0.02));
        let size = obb.size.map(|v| v * (1.0 + g(rng, 0.03)));
        let dyaw = g(rng, 0.04);
        let mut pose = obb.t_world_object;
        pose.translation.vector = c;
        pose.rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), dyaw) * pose.rotation;
        let mut size = size;
        if rng.random_bool(0.2) {
            // Same box in a frame turned by 90 degrees about z: x and y extents swap.
            pose.rotation *=
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
            size = Vector3::new(size.y, size.x, size.z);
        }
        Detection {
            obb: Obb {
                t_world_object: pose,
                size,
            },
            prob,
            class_id: class,
            class_probs: None,
        }
    }

    #[test]
    fn sequence_scene_keeps_tracks_hidden_from_the_live_scene() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let gt = gt_boxes();
        let mut t = ObbTracker::new(TrackerConfig::released()).unwrap();
        // box 0 is seen for 2 s, then only box 1 for 6 s more
        for f in 0..80i64 {
            let mut dets = vec![noisy(&mut rng, &gt[1].0, gt[1].1, 0.9)];
            if f < 20 {
                dets.push(noisy(&mut rng, &gt[0].0, gt[0].1, 0.9));
            }
            t.update(f * HZ_NS, &dets).unwrap();
        }
        let live: Vec<u32> = t.scene_tracks().iter().map(|k| k.class_id).collect();
        let all: Vec<u32> = t.sequence_tracks().iter().map(|k| k.class_id).collect();
        assert_eq!(live, vec![gt[1].1], "box 0 unseen for 6 s > hide_after_s");
        assert_eq!(all.len(), 2, "{all:?}");
        assert!(all.contains(&gt[0].1) && all.contains(&gt[1].1));
    }

    /// Noisy, duplicated, flickering detections of the GT boxes plus one-off false positives and
    /// low-probability clutter, 10 Hz for `frames` frames.
    fn sequence(frames: usize, seed: u64) -> Vec<(i64, Vec<Detection>)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gt = gt_boxes();
        (0..frames)
            .map(|f| {
                let mut dets = Vec::new();
                for (obb, class) in &gt {
                    if rng.random_bool(0.25) {
                        continue;
                    }
                    let prob = rng.random_range(0.5f32..0.95);
                    dets.push(noisy(&mut rng, obb, *class, prob));
                    if rng.random_bool(0.2) {
                        dets.push(noisy(&mut rng, obb, *class, prob * 0.8));
                    }
                }
                if f % 7 == 3 {
                    let c =
                        Vector3::new(rng.random_range(0.0..6.0), rng.random_range(0.0..5.0), 1.0);
                    dets.push(Detection {
                        obb: Obb::from_center_size_yaw(c, Vector3::repeat(0.4), 0.0),
                        prob: 0.6,
                        class_id: 8,
                        class_probs: None,
                    });
                }
                // Below the association threshold: never tracked.
                dets.push(Detection {
                    obb: Obb::from_center_size_yaw(
                        Vector3::new(3.0, 3.0, 2.0),
                        Vector3::repeat(0.5),
                        0.0,
                    ),
                    prob: 0.2,
                    class_id: 5,
                    class_probs: None,
                });
                dets.shuffle_with(&mut rng);
                (f as i64 * HZ_NS, dets)
            })
            .collect()
    }

    trait ShuffleWith {
        fn shuffle_with(&mut self, rng: &mut ChaCha8Rng);
    }
    impl<T> ShuffleWith for Vec<T> {
        fn shuffle_with(&mut self, rng: &mut ChaCha8Rng) {
            for i in (1..self.len()).rev() {
                let j = rng.random_range(0..=i);
                self.swap(i, j);
            }
        }
    }

    /// For each GT box the scene track with the best IoU, and that IoU.
    fn match_gt(scene: &[Track]) -> Vec<(u64, f64, u32)> {
        gt_boxes()
            .iter()
            .map(|(g, _)| {
                scene
                    .iter()
                    .map(|t| (t.id, iou_3d(g, &t.obb), t.class_id))
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap_or((u64::MAX, 0.0, 0))
            })
            .collect()
    }

    #[test]
    fn recovers_every_box_once_with_stable_ids() {
        for seed in [11, 12, 13] {
            let mut t = ObbTracker::new(TrackerConfig::released()).unwrap();
            let seq = sequence(80, seed);
            let mut ids_from_30: Option<Vec<u64>> = None;
            for (i, (stamp, dets)) in seq.iter().enumerate() {
                let st = t.update(*stamp, dets).unwrap();
                assert_eq!(st.low_prob, 1);
                if i >= 30 {
                    // Every frame from 3 s on: each object is shown once, under the same id.
                    let scene = t.scene_tracks();
                    let ids: Vec<u64> = match_gt(&scene).iter().map(|m| m.0).collect();
                    assert_eq!(
                        scene.len(),
                        gt_boxes().len(),
                        "seed {seed} frame {i}: duplicates or misses"
                    );
                    match &ids_from_30 {
                        None => ids_from_30 = Some(ids),
                        Some(first) => {
                            assert_eq!(&ids, first, "seed {seed} frame {i}: an id changed")
                        }
                    }
                }
            }
            let m = match_gt(&t.scene_tracks());
            for (k, ((_, iou, class), (_, gt_class))) in m.iter().zip(gt_boxes()).enumerate() {
                assert!(*iou > 0.6, "seed {seed} box {k}: IoU {iou}");
                assert_eq!(*class, gt_class, "seed {seed} box {k}");
            }
            let mut ious: Vec<f64> = m.iter().map(|x| x.1).collect();
            ious.sort_by(f64::total_cmp);
            assert!(ious[4] > 0.85, "seed {seed}: median IoU {}", ious[4]);
            // One-off false positives (every 0.7 s) live for 1 s at most and are never shown.
            let fps: Vec<&Track> = t.tracks().iter().filter(|tr| tr.class_id == 8).collect();
            assert!(
                fps.len() <= 2,
                "seed {seed}: {} false-positive tracks alive",
                fps.len()
            );
            assert!(fps.iter().all(|tr| !tr.is_confirmed(t.config())));
        }
    }

    /// One confident 0.5 m box at (1, 1, 1).
    fn lone_box() -> Detection {
        Detection {
            obb: Obb::from_center_size_yaw(Vector3::new(1.0, 1.0, 1.0), Vector3::repeat(0.5), 0.0),
            prob: 0.9,
            class_id: 2,
            class_probs: None,
        }
    }

    /// In time, a track is confirmed after the same span at any snippet rate: at 10 Hz the
    /// released count rule and `any_rate` agree (sixth match, 0.5 s); at 2 snippets a second
    /// `any_rate` confirms at the second match (0.5 s) where the count rule waits for 2.5 s.
    #[test]
    fn confirmation_in_time_is_rate_independent() {
        let d = lone_box();
        let confirmed_at = |cfg: TrackerConfig, step_ns: i64| -> Option<i64> {
            let mut t = ObbTracker::new(cfg).unwrap();
            (0..20).find_map(|k| {
                t.update(k * step_ns, std::slice::from_ref(&d)).unwrap();
                (!t.scene_tracks().is_empty()).then_some(k * step_ns)
            })
        };
        let half_s = 500_000_000;
        assert_eq!(confirmed_at(TrackerConfig::released(), HZ_NS), Some(half_s));
        assert_eq!(confirmed_at(TrackerConfig::any_rate(), HZ_NS), Some(half_s));
        assert_eq!(
            confirmed_at(TrackerConfig::released(), half_s),
            Some(5 * half_s)
        );
        assert_eq!(
            confirmed_at(TrackerConfig::any_rate(), half_s),
            Some(half_s)
        );
        // At one snippet a second the 0.5 s span needs the second match too.
        assert_eq!(
            confirmed_at(TrackerConfig::any_rate(), 2 * half_s),
            Some(2 * half_s)
        );
        // A minimum count still applies when the span is 0.
        let cfg = TrackerConfig {
            confirm_after_s: Some(0.0),
            confirm_min_observations: 3,
            ..TrackerConfig::released()
        };
        assert_eq!(confirmed_at(cfg, HZ_NS), Some(2 * HZ_NS));
    }

    /// Settings files: absent keys are the released values; unknown keys and bad values are
    /// refused with the key and the file named.
    #[test]
    fn config_files_are_checked_key_by_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.tracker.json");
        std::fs::write(&p, r#"{"confirm_after_s": 0.3, "min_birth_prob": 0.4}"#).unwrap();
        let c = TrackerConfig::from_json_file(&p).unwrap();
        assert_eq!(c.confirm_after_s, Some(0.3));
        assert_eq!(c.min_birth_prob, 0.4);
        assert_eq!(c.cost_class, TrackerConfig::released().cost_class);
        for (text, key) in [
            (r#"{"confirm_after": 0.3}"#, "confirm_after"),
            (r#"{"confirm_after_s": -1}"#, "confirm_after_s"),
            (r#"{"min_birth_prob": 1.5}"#, "min_birth_prob"),
            (r#"{"unconfirmed_timeout_s": -2}"#, "unconfirmed_timeout_s"),
            (
                r#"{"confirm_min_observations": 0}"#,
                "confirm_min_observations",
            ),
        ] {
            std::fs::write(&p, text).unwrap();
            let e = TrackerConfig::from_json_file(&p).unwrap_err().to_string();
            assert!(
                e.contains(key) && e.contains("t.tracker.json"),
                "{text}: {e}"
            );
        }
        // A snapshot of the settings before confirmation in time existed still restores.
        let mut snap = ObbTracker::new(TrackerConfig::released())
            .unwrap()
            .snapshot();
        let mut v = serde_json::to_value(&snap).unwrap();
        let cfg = v["config"].as_object_mut().unwrap();
        cfg.remove("confirm_after_s");
        cfg.remove("confirm_min_observations");
        snap = serde_json::from_value(v).unwrap();
        assert_eq!(snap.config, TrackerConfig::released());
        ObbTracker::from_snapshot(snap).unwrap();
    }

    #[test]
    fn unconfirmed_tracks_expire_after_one_second() {
        let mut t = ObbTracker::new(TrackerConfig::released()).unwrap();
        let d = lone_box();
        t.update(0, std::slice::from_ref(&d)).unwrap();
        for k in 1..10 {
            t.update(k * HZ_NS, &[]).unwrap();
            assert_eq!(t.tracks().len(), 1, "alive at {k}");
        }
        let st = t.update(10 * HZ_NS, &[]).unwrap();
        assert_eq!((st.deleted, t.tracks().len()), (1, 0));
        // Confirmed tracks stay, and are hidden (not deleted) after 5 s unseen.
        for k in 0..6 {
            t.update((20 + k) * HZ_NS, std::slice::from_ref(&d))
                .unwrap();
        }
        assert_eq!(t.scene_tracks().len(), 1);
        assert_eq!(t.scene_tracks()[0].id, 1);
        t.update(25 * HZ_NS + 5_000_000_000, &[]).unwrap();
        assert_eq!((t.tracks().len(), t.scene_tracks().len()), (1, 0));
        let e = t.update(0, &[]).unwrap_err().to_string();
        assert!(e.contains("older"), "{e}");
    }

    /// At one snippet a second a single missed snippet does not end an unconfirmed track; two do.
    #[test]
    fn unconfirmed_tracks_survive_one_missed_update_at_slow_rates() {
        const S: i64 = 1_000_000_000;
        let mut t = ObbTracker::new(TrackerConfig::released()).unwrap();
        let d = lone_box();
        let one = std::slice::from_ref(&d);
        t.update(0, one).unwrap();
        t.update(S, one).unwrap();
        let st = t.update(2 * S, &[]).unwrap();
        assert_eq!(
            (st.deleted, t.tracks().len()),
            (0, 1),
            "one miss, 1 s unmatched"
        );
        for k in 3..7 {
            t.update(k * S, one).unwrap();
        }
        assert_eq!(t.tracks()[0].num_observations, 6);
        assert_eq!(
            t.scene_tracks().len(),
            1,
            "confirmed after six observations"
        );
        // A second track, missed twice in a row: deleted at the second miss.
        let mut t = ObbTracker::new(TrackerConfig::released()).unwrap();
        t.update(0, one).unwrap();
        assert_eq!(t.update(S, &[]).unwrap().deleted, 0);
        assert_eq!(t.update(2 * S, &[]).unwrap().deleted, 1);
    }

    #[test]
    fn running_average_and_weights() {
        let mut t = ObbTracker::new(TrackerConfig::released()).unwrap();
        let mk = |x: f64, sx: f64, prob: f32| Detection {
            obb: Obb::from_center_size_yaw(
                Vector3::new(x, 0.0, 0.0),
                Vector3::new(sx, 1.0, 1.0),
                0.0,
            ),
            prob,
            class_id: 0,
            class_probs: None,
        };
        t.update(0, &[mk(0.0, 1.0, 0.9)]).unwrap();
        t.update(1, &[mk(0.3, 1.3, 0.5)]).unwrap();
        let tr = &t.tracks()[0];
        // w = 1: equal weights; the SE(3) average of pure translations is the midpoint.
        assert!((tr.obb.center().x - 0.15).abs() < 1e-12);
        assert!((tr.obb.size.x - 1.15).abs() < 1e-12);
        assert!((tr.prob - 0.7).abs() < 1e-6);
        assert_eq!(tr.weight, 2.0);
        for k in 2..50 {
            t.update(k, &[mk(0.15, 1.15, 0.7)]).unwrap();
        }
        assert_eq!(t.tracks()[0].weight, 30.0);
        assert_eq!(t.tracks().len(), 1);
        // A detection that overlaps too little starts a new track instead.
        t.update(60, &[mk(1.2, 1.0, 0.9)]).unwrap();
        assert_eq!(t.tracks().len(), 2);
        assert_eq!(t.tracks()[1].id, 1);
    }

    #[test]
    fn symmetric_detections_snap_with_permuted_size() {
        // A 3-cycle of the axes (120 degrees about (1,1,1)): size (1, 2, 0.5) in the object frame
        // becomes (0.5, 1, 2) in the rotated frame, which describes the same box.
        let base = Obb::new(
            Se3::from_parts(
                Vector3::new(1.0, 2.0, 0.5).into(),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
            ),
            Vector3::new(1.0, 2.0, 0.5),
        )
        .unwrap();
        let cycle = Matrix3::from_columns(&[Vector3::z(), Vector3::x(), Vector3::y()]);
        let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(cycle));
        let mut alt = base;
        alt.t_world_object.rotation = base.t_world_object.rotation * q;
        alt.size = cycle.transpose().abs() * base.size;
        assert!(
            (iou_3d(&alt, &base) - 1.0).abs() < 1e-9,
            "same box, two descriptions"
        );
        let mut t = ObbTracker::new(TrackerConfig::released()).unwrap();
        let det = |o: Obb| Detection {
            obb: o,
            prob: 0.9,
            class_id: 4,
            class_probs: None,
        };
        t.update(0, &[det(base)]).unwrap();
        for k in 1..10 {
            t.update(k, &[det(alt)]).unwrap();
        }
        let tr = &t.tracks()[0];
        assert!((tr.obb.size - base.size).norm() < 1e-9, "{:?}", tr.obb.size);
        assert!(
            tr.obb
                .t_world_object
                .rotation
                .angle_to(&base.t_world_object.rotation)
                < 1e-9
        );
        assert_eq!(t.tracks().len(), 1);
    }

    #[test]
    fn nms_suppresses_one_of_overlapping_tracks() {
        let cfg = TrackerConfig {
            min_assoc_iou: 0.9,
            ..TrackerConfig::released()
        };
        let mut t = ObbTracker::new(cfg).unwrap();
        let a = Obb::from_center_size_yaw(Vector3::zeros(), Vector3::repeat(1.0), 0.0);
        let b = Obb::from_center_size_yaw(Vector3::new(0.5, 0.0, 0.0), Vector3::repeat(1.0), 0.0);
        let c = Obb::from_center_size_yaw(Vector3::new(5.0, 0.0, 0.0), Vector3::repeat(1.0), 0.0);
        for k in 0..8 {
            let dets = [(a, 0.6, 0), (b, 0.8, 0), (c, 0.7, 1)].map(|(o, p, cl)| Detection {
                obb: o,
                prob: p,
                class_id: cl,
                class_probs: None,
            });
            t.update(k, &dets).unwrap();
        }
        assert_eq!(t.tracks().len(), 3);
        let ids: Vec<u64> = t.scene_tracks().iter().map(|t| t.id).collect();
        assert_eq!(
            ids,
            vec![0, 2],
            "IoU 1/3 > 0.15: the younger box is suppressed"
        );
        let mut reference = t.clone();
        reference.config.nms_keep = NmsKeep::MoreProbable;
        let ids: Vec<u64> = reference.scene_tracks().iter().map(|t| t.id).collect();
        assert_eq!(
            ids,
            vec![1, 2],
            "released rule: the less probable box is suppressed"
        );
    }

    #[test]
    fn snapshot_round_trip_continues_identically() {
        let seq = sequence(60, 5);
        let mut a = ObbTracker::new(TrackerConfig::released()).unwrap();
        for (s, d) in &seq[..30] {
            a.update(*s, d).unwrap();
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tracker.json");
        a.save_json(&path).unwrap();
        let mut b = ObbTracker::load_json(&path).unwrap();
        assert_eq!(a, b);
        assert!(!a.scene_tracks().is_empty());
        for (s, d) in &seq[30..] {
            a.update(*s, d).unwrap();
            b.update(*s, d).unwrap();
        }
        assert_eq!(a.scene_tracks(), b.scene_tracks());
        assert_eq!(a.next_id(), b.next_id());
    }

    #[test]
    fn corrupt_snapshots_are_rejected_with_the_path() {
        let mut a = ObbTracker::new(TrackerConfig::paper()).unwrap();
        for (s, d) in &sequence(5, 2) {
            a.update(*s, d).unwrap();
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.json");
        a.save_json(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, &text[..text.len() / 2]).unwrap();
        let e = ObbTracker::load_json(&path).unwrap_err().to_string();
        assert!(
            e.contains("not a valid snapshot") && e.ends_with("t.json"),
            "{e}"
        );
        let mut snap = a.snapshot();
        snap.tracks[0].q_wxyz_world_object = [2.0, 0.0, 0.0, 0.0];
        let e = ObbTracker::from_snapshot(snap).unwrap_err().to_string();
        assert!(e.contains("track 0") && e.contains("quaternion"), "{e}");
        let mut snap = a.snapshot();
        snap.next_id = 0;
        assert!(
            ObbTracker::from_snapshot(snap)
                .unwrap_err()
                .to_string()
                .contains("next_id")
        );
        let e = ObbTracker::load_json(&dir.path().join("missing.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("read tracker snapshot"), "{e}");
    }

    #[test]
    fn invalid_detections_are_skipped() {
        let mut t = ObbTracker::new(TrackerConfig::released()).unwrap();
        let good = Obb::from_center_size_yaw(Vector3::zeros(), Vector3::repeat(1.0), 0.0);
        let mut nan = good;
        nan.size.x = f64::NAN;
        let dets = [
            Detection {
                obb: nan,
                prob: 0.9,
                class_id: 0,
                class_probs: None,
            },
            Detection {
                obb: good,
                prob: f32::NAN,
                class_id: 0,
                class_probs: None,
            },
            Detection {
                obb: good,
                prob: 0.9,
                class_id: 99,
                class_probs: None,
            },
            Detection {
                obb: good,
                prob: 0.9,
                class_id: 0,
                class_probs: Some(vec![1.0; 3]),
            },
            Detection {
                obb: good,
                prob: 0.9,
                class_id: 0,
                class_probs: None,
            },
        ];
        let st = t.update(0, &dets).unwrap();
        assert_eq!((st.invalid, st.born), (4, 1));
        assert!(
            TrackerConfig {
                min_assoc_prob: 2.0,
                ..TrackerConfig::released()
            }
            .validate()
            .is_err()
        );
    }
}
