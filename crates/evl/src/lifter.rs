//! Voxel lifting: 2D feature maps of a snippet into a gravity-aligned 3D feature volume.
//!
//! Inputs: per-frame feature maps `(T, C, Hf, Wf)`, per-frame CameraTW rows (Fisheye624), the
//! snippet pose and per-frame rig poses, and per-frame semi-dense points (NaN rows = padding).
//! Output: `voxel/feat` `(C + 2, D, H, W)` = masked mean over time of the bilinearly sampled
//! features, the binary point mask and the binary free-space mask; plus counts, validity, the
//! voxel pose and centres. Follows the released EVL code: the voxel grid is anchored at the last
//! frame's camera (gravity aligned), the camera is rescaled to the feature map, features are
//! sampled at pixel (u - 0.5, v - 0.5) with border clamping (grid_sample, align_corners=False),
//! invalid samples are 0. Geometry is evaluated in f64 (STYLE: precision matters there).

use candle_core::{DType, Tensor};
use egovox_geom::{CameraTw, PoseTw};
use nalgebra::Vector3;
use rayon::prelude::*;

use crate::config::{FreeSpaceMode, LifterConfig};
use crate::weights::{fnv1a64, rule_u_s};

/// Errors of the lifter.
#[derive(Debug, thiserror::Error)]
pub enum LifterError {
    #[error("lifter input: {0}")]
    Input(String),
    #[error("lifter geometry: {0}")]
    Geom(#[from] egovox_geom::GeomError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// The released EVL voxel pose: gravity aligned (z up, y = horizontal camera forward, x right)
/// at the camera centre of `t_world_cam`.
pub fn voxel_pose(t_world_cam: &PoseTw) -> Result<PoseTw, LifterError> {
    let se3 = t_world_cam.to_se3()?;
    let v = egovox_geom::gravity_aligned_t_world_voxel_default(&se3);
    Ok(PoseTw::from_se3(&v))
}

/// Voxel-centre coordinates along one axis: `linspace(min + d/2, max - d/2, n)`.
pub fn voxel_centres(min: f64, max: f64, n: usize) -> Vec<f64> {
    let d = (max - min) / n as f64;
    (0..n).map(|i| min + d * (i as f64 + 0.5)).collect()
}

/// The forward input of the lifter (one snippet, batch dimension removed).
pub struct LifterInput<'a> {
    /// `(T, C, Hf, Wf)` feature maps in the raw image orientation.
    pub feat2d: &'a Tensor,
    /// One camera per frame, at the image resolution.
    pub cams: &'a [CameraTw],
    /// `T_world_snippet`.
    pub t_world_snippet: PoseTw,
    /// `T_snippet_rig` per frame.
    pub ts_snippet_rig: &'a [PoseTw],
    /// World points per frame; rows with any NaN are padding.
    pub points_world: &'a [Vec<[f32; 3]>],
}

/// Everything the lifter computes.
pub struct LifterOutput {
    /// `(C + 2, D, H, W)`: masked mean, point mask, free-space mask (`voxel/feat`).
    pub voxel_feat: Tensor,
    /// `(D, H, W)` f32: number of frames in which each voxel centre projects validly.
    pub counts: Tensor,
    /// `(T, D, H, W)` u8 projection validity per frame.
    pub valid_per_frame: Tensor,
    /// `(C, D, H, W)` sampled (invalid = 0) features of the last frame.
    pub feats_last: Tensor,
    /// `(D, H, W)` f32 binary masks.
    pub point_mask: Tensor,
    pub free_mask: Tensor,
    /// `T_world_voxel`.
    pub t_world_voxel: PoseTw,
    /// `T_world_rig` per frame.
    pub ts_world_rig: Vec<PoseTw>,
    /// Voxel centres in the world frame `(D*H*W, 3)`, (d, h, w) row-major.
    pub pts_world: Tensor,
}

/// The four bilinear taps of one voxel in one frame (grid_sample convention): flat pixel
/// indices and weights; all zero for a voxel the frame does not see and for taps past the far
/// border (weight 0 there), as the reference samples them.
#[derive(Clone, Copy)]
struct VoxelTaps {
    idx: [u32; 4],
    w: [f32; 4],
    valid: bool,
}

/// Voxels per parallel task of the lifting.
const LIFT_CHUNK: usize = 512;

/// The EVL lifter (geometry only; its DPT head is a separate module).
pub struct Lifter {
    cfg: LifterConfig,
}

impl Lifter {
    pub fn new(cfg: &LifterConfig) -> Self {
        Self { cfg: cfg.clone() }
    }

    fn voxel_m(&self) -> [f64; 3] {
        let e = self.cfg.voxel_extent;
        let [d, h, w] = self.cfg.voxel_size_dhw;
        [
            (e[1] - e[0]) / w as f64,
            (e[3] - e[2]) / h as f64,
            (e[5] - e[4]) / d as f64,
        ]
    }

    /// Voxel centres in the voxel frame, `(d, h, w)` row-major.
    fn centres_voxel(&self) -> Vec<Vector3<f64>> {
        let e = self.cfg.voxel_extent;
        let [nd, nh, nw] = self.cfg.voxel_size_dhw;
        let xs = voxel_centres(e[0], e[1], nw);
        let ys = voxel_centres(e[2], e[3], nh);
        let zs = voxel_centres(e[4], e[5], nd);
        let mut out = Vec::with_capacity(nd * nh * nw);
        for z in &zs {
            for y in &ys {
                for x in &xs {
                    out.push(Vector3::new(*x, *y, *z));
                }
            }
        }
        out
    }

    /// Projects every voxel centre into a frame and prepares the 4 bilinear taps.
    /// The taps of the voxel centre `pw` (world frame) in the camera `cam` (scaled to the
    /// feature map of `hf x wf`).
    fn voxel_taps(
        cam: &CameraTw,
        t_cam_world: &PoseTw,
        pw: &Vector3<f64>,
        hf: usize,
        wf: usize,
    ) -> VoxelTaps {
        let mut s = VoxelTaps {
            idx: [0; 4],
            w: [0.0; 4],
            valid: false,
        };
        let pc = t_cam_world.transform(pw);
        let uv = cam.project(&pc);
        if !cam.is_valid(uv, pc.z) {
            return s;
        }
        s.valid = true;
        let (wf_f, hf_f) = (wf as f32, hf as f32);
        // grid_sample(align_corners=False, border): normalise by size/2, unnormalise with
        // ((x + 1) * W - 1) / 2 = u - 0.5, clamp to [0, W-1]; same f32 steps as the reference.
        let gx = uv[0] as f32 / (cam.width as f32 / 2.0) - 1.0;
        let gy = uv[1] as f32 / (cam.height as f32 / 2.0) - 1.0;
        let ix = (((gx + 1.0) * wf_f - 1.0) / 2.0).clamp(0.0, wf_f - 1.0);
        let iy = (((gy + 1.0) * hf_f - 1.0) / 2.0).clamp(0.0, hf_f - 1.0);
        let (x0, y0) = (egovox_ops::floor_nonneg(ix), egovox_ops::floor_nonneg(iy));
        let (x1, y1) = (x0 + 1.0, y0 + 1.0);
        let taps = [
            (x0, y0, (x1 - ix) * (y1 - iy)),
            (x1, y0, (ix - x0) * (y1 - iy)),
            (x0, y1, (x1 - ix) * (iy - y0)),
            (x1, y1, (ix - x0) * (iy - y0)),
        ];
        for (k, (x, y, w)) in taps.into_iter().enumerate() {
            // Out-of-bounds taps (only at the far border, with weight 0) contribute nothing.
            if x < wf_f && y < hf_f {
                s.idx[k] = y as u32 * wf as u32 + x as u32;
                s.w[k] = w;
            }
        }
        s
    }

    /// Flat voxel index `d*H*W + h*W + w` of a voxel-frame point, reference binning
    /// `floor((p - min) / voxel_m)`; `None` outside the grid or for NaN.
    fn voxel_index(&self, p: &Vector3<f64>) -> Option<usize> {
        let e = self.cfg.voxel_extent;
        let [nd, nh, nw] = self.cfg.voxel_size_dhw;
        let vm = self.voxel_m();
        let ix = (p.x - e[0]) / vm[0];
        let iy = (p.y - e[2]) / vm[1];
        let iz = (p.z - e[4]) / vm[2];
        // floor(v) is in [0, n) exactly when v is, and then it is v's truncation (no library
        // call); NaN fails every comparison, so it is rejected here too.
        let inside = |v: f64, n: usize| v >= 0.0 && v < n as f64;
        if inside(ix, nw) && inside(iy, nh) && inside(iz, nd) {
            Some((iz as usize * nh + iy as usize) * nw + ix as usize)
        } else {
            None
        }
    }

    /// Binary occupancy of the semi-dense points of all frames (NaN rows dropped, de-duplicated
    /// as `torch.unique(dim=0)`; the mask is 1 where a voxel holds at least one point).
    pub fn point_mask(&self, points_world: &[Vec<[f32; 3]>], t_voxel_world: &PoseTw) -> Vec<f32> {
        let n: usize = self.cfg.voxel_size_dhw.iter().product();
        let mut all: Vec<[u32; 3]> = points_world
            .iter()
            .flatten()
            .filter(|p| p.iter().all(|c| !c.is_nan()))
            .map(|p| p.map(f32::to_bits))
            .collect();
        all.sort_unstable();
        all.dedup();
        let mut mask = vec![0f32; n];
        for p in &all {
            let pw = Vector3::new(
                f64::from(f32::from_bits(p[0])),
                f64::from(f32::from_bits(p[1])),
                f64::from(f32::from_bits(p[2])),
            );
            if let Some(i) = self.voxel_index(&t_voxel_world.transform(&pw)) {
                mask[i] = 1.0;
            }
        }
        mask
    }

    /// Entry and exit distances of a voxel-frame ray in the grid shrunk by half a voxel
    /// (reference `ray_obb_intersection` with 1 mm face slabs), clipped to `[d_near, d_far]`.
    fn ray_grid_interval(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> (f64, f64) {
        let e = self.cfg.voxel_extent;
        let vm = self.voxel_m();
        let lo = [e[0] + vm[0] / 2.0, e[2] + vm[1] / 2.0, e[4] + vm[2] / 2.0];
        let hi = [e[1] - vm[0] / 2.0, e[3] - vm[1] / 2.0, e[5] - vm[2] / 2.0];
        let (t_min, t_max) = (self.cfg.free_space_d_near, self.cfg.free_space_d_far);
        const SLAB: f64 = 1e-3;
        let mut ts = (t_max, t_min);
        for axis in 0..3 {
            for (plane, _) in [(hi[axis], 1.0), (lo[axis], -1.0)] {
                let denom = d[axis];
                if denom.abs() <= 1e-6 {
                    continue;
                }
                let t = (plane - o[axis]) / denom;
                if !(t > t_min && t < t_max) {
                    continue;
                }
                let p = o + d * t;
                let on_face = (0..3).all(|k| {
                    let (a, b) = if k == axis {
                        (plane - SLAB, plane + SLAB)
                    } else {
                        (lo[k], hi[k])
                    };
                    p[k] > a && p[k] < b
                });
                if on_face {
                    ts.0 = ts.0.min(t);
                    ts.1 = ts.1.max(t);
                }
            }
        }
        ts
    }

    /// Binary free-space mask: for every frame and each of its points, `free_space_samples`
    /// samples on the ray from the camera centre up to one voxel diagonal before the point,
    /// within the grid (reference `sample_depths_in_grid` + `pointcloud_to_voxel_counts`).
    pub fn free_mask(
        &self,
        points_world: &[Vec<[f32; 3]>],
        ts_world_cam: &[PoseTw],
        t_voxel_world: &PoseTw,
    ) -> Vec<f32> {
        let n: usize = self.cfg.voxel_size_dhw.iter().product();
        let mut mask = vec![0f32; n];
        let vm = self.voxel_m();
        let diag = (vm[0] * vm[0] + vm[1] * vm[1] + vm[2] * vm[2]).sqrt();
        let s = self.cfg.free_space_samples.max(1);
        let seed_hash = fnv1a64("lifter.free_space") ^ self.cfg.free_space_seed;
        let mut draw: u64 = 0;
        for (pts, t_wc) in points_world.iter().zip(ts_world_cam) {
            let o = t_voxel_world.transform(&t_wc.t);
            for p in pts.iter().filter(|p| p.iter().all(|c| !c.is_nan())) {
                let pw = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                let diff = pw - t_wc.t;
                let dist = diff.norm();
                if dist <= 0.0 {
                    continue;
                }
                let dir = t_voxel_world.r * (diff / dist);
                let (t0, t1) = self.ray_grid_interval(&o, &dir);
                if t0 > t1 {
                    continue; // no intersection
                }
                let d_min = if t0 == t1 {
                    self.cfg.free_space_d_near
                } else {
                    t0
                };
                let d_max = t1.min(dist - diag);
                let dd = d_max - d_min;
                // Shorter than 1 mm (or NaN): the reference turns these depths into NaN.
                if dd.is_nan() || dd < 1e-3 {
                    continue;
                }
                for k in 0..s {
                    let frac = if s > 1 {
                        k as f64 / (s - 1) as f64
                    } else {
                        0.0
                    };
                    let mut depth = d_min + dd * frac;
                    if self.cfg.free_space_mode == FreeSpaceMode::Random && k + 1 < s {
                        let (u, _) = rule_u_s(seed_hash, draw);
                        draw += 1;
                        depth += f64::from(u) * dd / s as f64;
                    }
                    if let Some(i) = self.voxel_index(&(o + dir * depth)) {
                        mask[i] = 1.0;
                    }
                }
            }
        }
        mask
    }

    /// Runs the lifter on one snippet.
    pub fn forward(&self, input: &LifterInput) -> Result<LifterOutput, LifterError> {
        let (t, c, hf, wf) = input.feat2d.dims4()?;
        if input.cams.len() != t || input.ts_snippet_rig.len() != t || input.points_world.len() != t
        {
            return Err(LifterError::Input(format!(
                "{t} feature maps but {} cameras, {} poses, {} point sets",
                input.cams.len(),
                input.ts_snippet_rig.len(),
                input.points_world.len()
            )));
        }
        if t == 0 {
            return Err(LifterError::Input("empty snippet".to_string()));
        }
        let dev = input.feat2d.device().clone();
        let [nd, nh, nw] = self.cfg.voxel_size_dhw;
        let nvox = nd * nh * nw;

        let ts_world_rig: Vec<PoseTw> = input
            .ts_snippet_rig
            .iter()
            .map(|p| input.t_world_snippet.compose(p))
            .collect();
        let ts_world_cam: Vec<PoseTw> = ts_world_rig
            .iter()
            .zip(input.cams)
            .map(|(wr, cam)| wr.compose(&cam.t_camera_rig.inverse()))
            .collect();
        let t_world_voxel = voxel_pose(&ts_world_cam[t - 1])?;
        let t_voxel_world = t_world_voxel.inverse();

        let centres_world: Vec<Vector3<f64>> = self
            .centres_voxel()
            .iter()
            .map(|p| t_world_voxel.transform(p))
            .collect();

        // Each frame's sample of a voxel is `((f0 w0 + f1 w1) + f2 w2) + f3 w3` over its four
        // taps and the sum over frames runs in frame order: the reference's tensor arithmetic,
        // element by element, computed per voxel (channel-last, voxels in parallel) so that no
        // `C x N` tap tensor is ever materialised.
        let mut sum = vec![0f32; nvox * c];
        let mut last = vec![0f32; nvox * c];
        let mut count = vec![0f32; nvox];
        let mut valid_all = vec![0u8; t * nvox];
        for (f, (cam, t_wc)) in input.cams.iter().zip(&ts_world_cam).enumerate() {
            // The camera is rescaled to the feature map (reference `CameraTW.scale_to`).
            let cam = cam.scale(wf as f64 / cam.width, hf as f64 / cam.height);
            let t_cw = t_wc.inverse();
            let fmap: Vec<f32> = input
                .feat2d
                .get(f)?
                .permute((1, 2, 0))?
                .flatten_all()?
                .to_vec1()?;
            let (first, is_last) = (f == 0, f == t - 1);
            let valid_f = &mut valid_all[f * nvox..(f + 1) * nvox];
            sum.par_chunks_mut(LIFT_CHUNK * c)
                .zip(last.par_chunks_mut(LIFT_CHUNK * c))
                .zip(valid_f.par_chunks_mut(LIFT_CHUNK))
                .zip(count.par_chunks_mut(LIFT_CHUNK))
                .enumerate()
                .for_each(|(k, (((acc, lastv), valid), cnt))| {
                    let mut sampled = vec![0f32; c];
                    for j in 0..valid.len() {
                        let i = k * LIFT_CHUNK + j;
                        let s = Self::voxel_taps(&cam, &t_cw, &centres_world[i], hf, wf);
                        valid[j] = u8::from(s.valid);
                        cnt[j] += f32::from(u8::from(s.valid));
                        let row = |q: usize| {
                            let p = s.idx[q] as usize * c;
                            &fmap[p..p + c]
                        };
                        let (r0, r1, r2, r3) = (row(0), row(1), row(2), row(3));
                        for (ch, x) in sampled.iter_mut().enumerate() {
                            *x = ((r0[ch] * s.w[0] + r1[ch] * s.w[1]) + r2[ch] * s.w[2])
                                + r3[ch] * s.w[3];
                        }
                        let a = &mut acc[j * c..(j + 1) * c];
                        if first {
                            a.copy_from_slice(&sampled);
                        } else {
                            for (a, x) in a.iter_mut().zip(&sampled) {
                                *a += *x;
                            }
                        }
                        if is_last {
                            lastv[j * c..(j + 1) * c].copy_from_slice(&sampled);
                        }
                    }
                });
        }
        // Channel-first, as the reference's volumes.
        let channels_first = |v: Vec<f32>| -> Result<Tensor, LifterError> {
            Ok(Tensor::from_vec(v, (nvox, c), &dev)?.t()?.contiguous()?)
        };
        let sum = channels_first(sum)?;
        let feats_last = channels_first(last)?.reshape((c, nd, nh, nw))?;
        let counts = Tensor::from_vec(count.clone(), (nd, nh, nw), &dev)?;
        // Masked mean: count 0 -> divide by 1 (the sum is 0 there anyway).
        let denom: Vec<f32> = count.iter().map(|&n| n.max(1.0)).collect();
        let denom = Tensor::from_vec(denom, (1, nvox), &dev)?;
        let mean = sum.broadcast_div(&denom)?.reshape((c, nd, nh, nw))?;

        let point_mask = self.point_mask(input.points_world, &t_voxel_world);
        let free_mask = self.free_mask(input.points_world, &ts_world_cam, &t_voxel_world);
        let point_mask = Tensor::from_vec(point_mask, (1, nd, nh, nw), &dev)?;
        let free_mask = Tensor::from_vec(free_mask, (1, nd, nh, nw), &dev)?;
        let voxel_feat = Tensor::cat(&[&mean, &point_mask, &free_mask], 0)?;

        let pts: Vec<f32> = centres_world
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        Ok(LifterOutput {
            voxel_feat,
            counts,
            valid_per_frame: Tensor::from_vec(valid_all, (t, nd, nh, nw), &dev)?,
            feats_last,
            point_mask: point_mask.squeeze(0)?,
            free_mask: free_mask.squeeze(0)?,
            t_world_voxel,
            ts_world_rig,
            pts_world: Tensor::from_vec(pts, (nvox, 3), &dev)?,
        })
    }
}

/// Poses, cameras and points of a snippet from the reference batch tensors
/// (`rgb/calib (T, 34)`, `snippet/t_world_snippet (12)`, `rgb/t_snippet_rig (T, 12)`,
/// `points/p3s_world (T, N, 3)`), batch dimension removed.
pub struct SnippetGeometry {
    pub cams: Vec<CameraTw>,
    pub t_world_snippet: PoseTw,
    pub ts_snippet_rig: Vec<PoseTw>,
    pub points_world: Vec<Vec<[f32; 3]>>,
}

impl SnippetGeometry {
    /// Reads the geometry from the reference batch tensors (any float dtype).
    pub fn from_tensors(
        calib: &Tensor,
        t_world_snippet: &Tensor,
        t_snippet_rig: &Tensor,
        points_world: &Tensor,
    ) -> Result<Self, LifterError> {
        let rows = |t: &Tensor| -> Result<Vec<Vec<f32>>, LifterError> {
            let (n, _) = t.dims2()?;
            let v: Vec<Vec<f32>> = t.to_dtype(DType::F32)?.to_vec2()?;
            debug_assert_eq!(v.len(), n);
            Ok(v)
        };
        let cams = rows(calib)?
            .iter()
            .map(|r| CameraTw::from_row34(r))
            .collect::<Result<Vec<_>, _>>()?;
        let tws: Vec<f32> = t_world_snippet
            .flatten_all()?
            .to_dtype(DType::F32)?
            .to_vec1()?;
        let ts_snippet_rig = rows(t_snippet_rig)?
            .iter()
            .map(|r| PoseTw::from_row12(r))
            .collect::<Result<Vec<_>, _>>()?;
        let (t, n, three) = points_world.dims3()?;
        if three != 3 {
            return Err(LifterError::Input(format!(
                "points must be (T, N, 3), got {:?}",
                points_world.dims()
            )));
        }
        let flat: Vec<f32> = points_world
            .to_dtype(DType::F32)?
            .flatten_all()?
            .to_vec1()?;
        let points_world = (0..t)
            .map(|f| {
                flat[f * n * 3..(f + 1) * n * 3]
                    .chunks_exact(3)
                    .map(|p| [p[0], p[1], p[2]])
                    .collect()
            })
            .collect();
        Ok(Self {
            cams,
            t_world_snippet: PoseTw::from_row12(&tws)?,
            ts_snippet_rig,
            points_world,
        })
    }

    /// The lifter input for feature maps `feat2d (T, C, Hf, Wf)`.
    pub fn lifter_input<'a>(&'a self, feat2d: &'a Tensor) -> LifterInput<'a> {
        LifterInput {
            feat2d,
            cams: &self.cams,
            t_world_snippet: self.t_world_snippet,
            ts_snippet_rig: &self.ts_snippet_rig,
            points_world: &self.points_world,
        }
    }
}
