//! Semi-dense points the way SLAM makes them: features at high image gradient in the SLAM
//! images, tracked over frames and both cameras, triangulated with an honest uncertainty.
//!
//! A feature is keyed by where it sits on the scene's surfaces (box, face and a 3 cm cell in
//! face coordinates). A feature re-detected near a landmark of its own or a neighbouring cell
//! extends that landmark's track; otherwise it starts a new landmark. Each observation is the
//! landmark's projection plus [`SIGMA_PX`] noise. The inverse distance from the host camera
//! follows from a line fit of bearing against the cameras' offsets w_i across the host ray, so
//! inv_dist_std = sigma_px / f / B with B = sqrt(sum |w_i - mean w|^2) (capped at the
//! distance): it shrinks as the track grows in length and in observations. dist_std =
//! inv_dist_std * d^2. The stored position is the true surface point plus noise drawn with
//! exactly these stds (along the host ray: dist_std; across: sigma_px / f * d / sqrt(n)), so
//! the stds are honest by construction.

use std::collections::HashMap;

use egovox_geom::CameraCalibration;
use nalgebra::{Point3, Vector3};

use crate::cameras::Stream;
use crate::noise::{hash_words, mix64, normal_from_hash};
use crate::render::RenderedView;
use crate::texture::face_coords;

/// Feature detector cell (px): at most one feature per cell.
pub const DETECT_CELL_PX: usize = 2;
/// Minimum gradient magnitude (display units per pixel, central differences).
pub const GRADIENT_THRESHOLD: f32 = 0.045;
/// Surface cell (m) that identifies one landmark.
pub const SURFACE_CELL_M: f32 = 0.03;
/// Noise of a tracked feature position (px at 320x240): 1 px at the SLAM cameras' native
/// 640x480, about what a sub-pixel patch tracker achieves there once calibration and rolling
/// shutter errors are included.
pub const SIGMA_PX: f64 = 0.5;
/// A feature re-detected within this distance (m) of a landmark in a neighbouring surface
/// cell is a new observation of that landmark (a track), not a new point.
pub const MATCH_RADIUS_M: f64 = 0.075;
/// Smallest effective baseline (m, spread of the observing cameras across the host ray) at
/// which a point is triangulated.
pub const MIN_BASELINE_M: f64 = 0.02;

/// A feature found in one SLAM image.
#[derive(Debug, Clone, Copy)]
pub struct Candidate {
    /// Camera stream.
    pub stream: Stream,
    /// Pixel column.
    pub u: u32,
    /// Pixel row.
    pub v: u32,
    /// Surface key (box, face, cell s, cell t).
    pub key: (u32, u8, i32, i32),
    /// World position of the surface point under the pixel.
    pub world: [f64; 3],
}

/// Features of one view: the strongest gradient per cell above the threshold.
pub fn detect(view: &RenderedView, clean_grey: &[f32], stream: Stream) -> Vec<Candidate> {
    let (w, h) = (view.width, view.height);
    let mut out = Vec::new();
    let valid = |k: usize| view.hits[k].is_some();
    for cy in (0..h).step_by(DETECT_CELL_PX) {
        for cx in (0..w).step_by(DETECT_CELL_PX) {
            let mut best = (GRADIENT_THRESHOLD * GRADIENT_THRESHOLD, usize::MAX);
            for y in cy.max(1)..(cy + DETECT_CELL_PX).min(h - 1) {
                for x in cx.max(1)..(cx + DETECT_CELL_PX).min(w - 1) {
                    let k = y * w + x;
                    if !(valid(k) && valid(k - 1) && valid(k + 1) && valid(k - w) && valid(k + w)) {
                        continue;
                    }
                    let gx = 0.5 * (clean_grey[k + 1] - clean_grey[k - 1]);
                    let gy = 0.5 * (clean_grey[k + w] - clean_grey[k - w]);
                    let g2 = gx * gx + gy * gy;
                    if g2 > best.0 {
                        best = (g2, k);
                    }
                }
            }
            if best.1 == usize::MAX {
                continue;
            }
            let k = best.1;
            let (Some(hit), Some(d)) = (view.hits[k], view.world_rays[k]) else {
                continue;
            };
            // Occlusion edges slide over the background as the camera moves: SLAM cannot
            // triangulate them, so features whose neighbourhood jumps in depth are dropped.
            // Creases (wall corners, parts meeting) keep their points.
            let occluding = [k - 1, k + 1, k - w, k + w].iter().any(|&nb| {
                view.hits[nb].is_some_and(|o| {
                    o.prim != hit.prim && (o.t - hit.t).abs() > 0.04 + 0.02 * hit.t
                })
            });
            if occluding {
                continue;
            }
            let (s, t) = face_coords(hit.face, hit.local);
            let key = (
                hit.prim,
                hit.face,
                (s / SURFACE_CELL_M).floor() as i32,
                (t / SURFACE_CELL_M).floor() as i32,
            );
            let o = view.origin;
            let tt = f64::from(hit.t);
            out.push(Candidate {
                stream,
                u: (k % w) as u32,
                v: (k / w) as u32,
                key,
                world: [
                    o[0] + f64::from(d[0]) * tt,
                    o[1] + f64::from(d[1]) * tt,
                    o[2] + f64::from(d[2]) * tt,
                ],
            });
        }
    }
    out
}

/// One observation of a point.
#[derive(Debug, Clone, Copy)]
pub struct Observation {
    /// Frame index.
    pub frame: u32,
    /// Camera.
    pub stream: Stream,
    /// Pixel column (float, sub-pixel).
    pub u: f32,
    /// Pixel row.
    pub v: f32,
}

#[derive(Debug, Clone)]
struct Landmark {
    uid: u64,
    prim: u32,
    truth: Vector3<f64>,
    host: Vector3<f64>,
    dir: Vector3<f64>,
    dist: f64,
    /// Sum of the camera offsets from the host across the host ray (m).
    sum_w: Vector3<f64>,
    /// Sum of their squared lengths (m^2).
    sum_w2: f64,
    obs: Vec<Observation>,
}

impl Landmark {
    /// Spread of the camera centres across the host ray: sqrt(sum |w_i - mean w|^2) (m).
    fn effective_baseline(&self) -> f64 {
        let n = self.obs.len() as f64;
        if n < 2.0 {
            return 0.0;
        }
        (self.sum_w2 - self.sum_w.norm_squared() / n)
            .max(0.0)
            .sqrt()
    }

    /// Whether the landmark already has an observation of this frame and camera.
    fn seen_in(&self, frame: u32, stream: Stream) -> bool {
        self.obs
            .iter()
            .rev()
            .take_while(|o| o.frame == frame)
            .any(|o| o.stream == stream)
    }
}

/// A triangulated semi-dense point.
#[derive(Debug, Clone)]
pub struct SemiDensePoint {
    /// Point uid (1-based, in order of first observation).
    pub uid: u64,
    /// Estimated world position (m).
    pub position: [f64; 3],
    /// The true surface point it was made from.
    pub truth: [f64; 3],
    /// Std of the inverse distance from the host camera (1/m).
    pub inv_dist_std: f64,
    /// Std of the distance from the host camera (m).
    pub dist_std: f64,
    /// Scene box the point lies on.
    pub prim: u32,
    /// Observations (frame order).
    pub observations: Vec<Observation>,
}

/// Accumulates features over the sequence into persistent points.
#[derive(Debug)]
pub struct PointTracker {
    seed: u64,
    by_key: HashMap<(u32, u8, i32, i32), usize>,
    landmarks: Vec<Landmark>,
    focal_px: f64,
}

impl PointTracker {
    /// An empty tracker; `focal_px` is the SLAM cameras' focal length.
    pub fn new(seed: u64, focal_px: f64) -> Self {
        Self {
            seed,
            by_key: HashMap::new(),
            landmarks: Vec::new(),
            focal_px,
        }
    }

    /// The landmark a feature of `frame` / `stream` re-observes: the one of its own surface
    /// cell, else the nearest one of the 8 neighbouring cells within [`MATCH_RADIUS_M`], in
    /// both cases only when that landmark is not yet observed by this image.
    fn match_feature(&self, c: &Candidate, frame: u32) -> Option<usize> {
        let (prim, face, s, t) = c.key;
        let world = Vector3::new(c.world[0], c.world[1], c.world[2]);
        let mut best: Option<(f64, usize)> = None;
        for ds in -2..=2 {
            for dt in -2..=2 {
                let Some(&li) = self.by_key.get(&(prim, face, s + ds, t + dt)) else {
                    continue;
                };
                let lm = &self.landmarks[li];
                if lm.seen_in(frame, c.stream) {
                    continue;
                }
                let d = if (ds, dt) == (0, 0) {
                    -1.0
                } else {
                    (lm.truth - world).norm()
                };
                if d <= MATCH_RADIUS_M && best.is_none_or(|b| d < b.0) {
                    best = Some((d, li));
                }
            }
        }
        best.map(|b| b.1)
    }

    /// Adds the features of one frame (call in frame order). `cams` are the calibrations and
    /// world poses of the SLAM cameras of that frame, indexed by [`Stream::index`].
    pub fn add_frame(
        &mut self,
        frame: u32,
        candidates: &[Candidate],
        cams: &[(CameraCalibration, egovox_geom::Se3); 3],
    ) {
        for c in candidates {
            let (cal, t_world_cam) = &cams[c.stream.index()];
            let centre = t_world_cam.translation.vector;
            let li = match self.match_feature(c, frame) {
                Some(li) => li,
                // The cell's own landmark is already observed by this image: nothing new.
                None if self.by_key.contains_key(&c.key) => continue,
                None => {
                    let truth = Vector3::new(c.world[0], c.world[1], c.world[2]);
                    let ray = truth - centre;
                    let dist = ray.norm();
                    if dist < 1e-6 {
                        continue;
                    }
                    self.landmarks.push(Landmark {
                        uid: self.landmarks.len() as u64 + 1,
                        prim: c.key.0,
                        truth,
                        host: centre,
                        dir: ray / dist,
                        dist,
                        sum_w: Vector3::zeros(),
                        sum_w2: 0.0,
                        obs: Vec::new(),
                    });
                    let li = self.landmarks.len() - 1;
                    self.by_key.insert(c.key, li);
                    li
                }
            };
            let lm = &mut self.landmarks[li];
            let p_cam = t_world_cam.inverse_transform_point(&Point3::from(lm.truth));
            let Some(px) = cal.project(&p_cam.coords) else {
                continue;
            };
            let h = hash_words(&[self.seed, lm.uid, u64::from(frame), c.stream.index() as u64]);
            let u = px.x + SIGMA_PX * f64::from(normal_from_hash(h));
            let v = px.y + SIGMA_PX * f64::from(normal_from_hash(mix64(h)));
            // Camera offset from the host across the host ray: the parallax lever of this view.
            let off = centre - lm.host;
            let w = off - lm.dir * off.dot(&lm.dir);
            lm.sum_w += w;
            lm.sum_w2 += w.norm_squared();
            lm.obs.push(Observation {
                frame,
                stream: c.stream,
                u: u as f32,
                v: v as f32,
            });
        }
    }

    /// Number of surface features seen so far (triangulated or not).
    pub fn num_landmarks(&self) -> usize {
        self.landmarks.len()
    }

    /// The triangulated points, by uid.
    pub fn finish(&self) -> Vec<SemiDensePoint> {
        let sigma = SIGMA_PX / self.focal_px;
        let mut out = Vec::new();
        for lm in &self.landmarks {
            let n = lm.obs.len();
            let baseline = lm.effective_baseline();
            if n < 2 || baseline < MIN_BASELINE_M {
                continue;
            }
            // Bearings theta_i = theta_0 + w_i / d: a line fit with unknown intercept, whose
            // slope (the inverse distance) has variance sigma^2 / sum |w_i - mean w|^2.
            let inv_dist_std = sigma / baseline.min(lm.dist);
            let dist_std = inv_dist_std * lm.dist * lm.dist;
            let lateral = sigma * lm.dist / (n as f64).sqrt();
            let h = hash_words(&[self.seed, lm.uid, 0x9017]);
            let z = [
                f64::from(normal_from_hash(mix64(h))),
                f64::from(normal_from_hash(mix64(h ^ 1))),
                f64::from(normal_from_hash(mix64(h ^ 2))),
            ];
            let e1 = lm
                .dir
                .cross(&Vector3::z())
                .try_normalize(1e-9)
                .unwrap_or_else(Vector3::x);
            let e2 = lm.dir.cross(&e1);
            let p = lm.truth + lm.dir * (dist_std * z[0]) + (e1 * z[1] + e2 * z[2]) * lateral;
            out.push(SemiDensePoint {
                uid: lm.uid,
                position: [p.x, p.y, p.z],
                truth: [lm.truth.x, lm.truth.y, lm.truth.z],
                inv_dist_std,
                dist_std,
                prim: lm.prim,
                observations: lm.obs.clone(),
            });
        }
        out
    }
}
