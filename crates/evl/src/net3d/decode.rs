//! Post-processing of the dense heads into oriented boxes (released EVL `post_process`).
//!
//! 1. Heat-map NMS on the centerness (`simple_nms3d`): a voxel survives if it equals the max of
//!    its `(2r+1)^3` window; then two passes let maxima that only lost to suppressed voxels back
//!    in. `r = max(1, int(0.12 / voxel_m)) + 1`.
//! 2. `voxel2obb`: every voxel is a box with sizes/offset/yaw from `bbox_pr`, centre = voxel
//!    centre - offset, class = argmax of `clas_pr`, probability = NMS'd centerness; boxes with
//!    probability < threshold become all -1 rows; the top-k by probability are kept.
//!    Rows use the 34-value ObbTW layout ([`ObbRow`]).
//! 3. [`transform_rows`] moves the boxes from the voxel frame to another frame (snippet, world).

use candle_core::{DType, Device, Tensor};

use super::Net3dError;
use egovox_ops::{Pool3dConfig, max_pool3d};

/// Values per ObbTW row: `bb3_object[6]` (xmin, xmax, ymin, ymax, zmin, zmax), three 2D boxes
/// `bb2_rgb/slaml/slamr[4]` (-1 = none), `T_world_object[12]` (R row-major, then t),
/// `sem_id`, `inst_id`, `prob`, `moveable`.
pub const OBB_ROW_LEN: usize = 34;
/// One ObbTW row.
pub type ObbRow = [f32; OBB_ROW_LEN];
/// Offset of `T_world_object` in a row.
pub const ROW_POSE: usize = 18;
/// Offsets of `sem_id`, `inst_id`, `prob` in a row.
pub const ROW_SEM_ID: usize = 30;
pub const ROW_INST_ID: usize = 31;
pub const ROW_PROB: usize = 32;
/// The padding value of empty rows (every entry).
pub const PAD_VAL: f32 = -1.0;

/// Post-processing parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DecodeConfig {
    /// `[x_min, x_max, y_min, y_max, z_min, z_max]` of the voxel grid (m, voxel frame).
    pub voxel_extent: [f64; 6],
    pub nms_radius: usize,
    pub top_k: usize,
    pub det_thresh: f32,
}

impl DecodeConfig {
    /// Released defaults: radius `max(1, int(0.12 / voxel_m)) + 1`, top-128, threshold 0.2.
    pub fn evl(voxel_extent: [f64; 6], voxel_m: f64) -> Self {
        DecodeConfig {
            voxel_extent,
            nms_radius: ((0.12 / voxel_m) as usize).max(1) + 1,
            top_k: 128,
            det_thresh: 0.2,
        }
    }
}

/// `simple_nms3d(scores, r)` of the reference on `B,1,D,H,W` (or `B,D,H,W`) scores: non-maxima
/// become 0, maxima keep their value.
pub fn simple_nms3d(scores: &Tensor, radius: usize) -> Result<Tensor, Net3dError> {
    let k = 2 * radius + 1;
    let cfg = Pool3dConfig::new(k, 1, radius);
    let rank5 = scores.rank() == 5;
    let s = if rank5 {
        scores.clone()
    } else {
        scores.unsqueeze(1)?
    };
    let s = s.detach().to_dtype(DType::F32)?;
    let pool = |t: &Tensor| max_pool3d(t, cfg);
    let zeros = s.zeros_like()?;
    let mut max_mask = s.eq(&pool(&s)?)?;
    for _ in 0..2 {
        let supp_mask = pool(&max_mask.to_dtype(DType::F32)?)?.gt(0f64)?;
        let supp_scores = supp_mask.where_cond(&zeros, &s)?;
        let new_max = supp_scores.eq(&pool(&supp_scores)?)?;
        // max_mask | (new_max & !supp_mask), on u8 masks
        let not_supp = supp_mask.eq(0u8)?;
        let add = (new_max * not_supp)?;
        max_mask = (max_mask + add)?.gt(0u8)?;
    }
    let out = max_mask.where_cond(&s, &zeros)?;
    Ok(if rank5 { out } else { out.squeeze(1)? })
}

/// The decoded boxes of one batch item, in descending probability (ties: lower voxel first).
#[derive(Clone, Debug, PartialEq)]
pub struct ObbDetections {
    /// `top_k` rows; rows past the valid ones are all [`PAD_VAL`].
    pub rows: Vec<ObbRow>,
    /// Flat voxel index `d*H*W + h*W + w` of each valid row.
    pub voxel_index: Vec<usize>,
    /// Class probabilities (`num_classes`) of each valid row.
    pub class_probs: Vec<Vec<f32>>,
}

impl ObbDetections {
    /// Number of valid (non-padding) rows.
    pub fn num_valid(&self) -> usize {
        self.voxel_index.len()
    }

    /// The valid rows as structured boxes.
    pub fn boxes(&self) -> Vec<DecodedBox> {
        self.rows[..self.num_valid()]
            .iter()
            .zip(&self.voxel_index)
            .map(|(r, &v)| DecodedBox::from_row(r, v))
            .collect()
    }
}

/// A decoded box in the frame of its row.
#[derive(Clone, Debug, PartialEq)]
pub struct DecodedBox {
    pub centre: [f32; 3],
    /// Extents along the box x, y, z axes (m).
    pub size: [f32; 3],
    /// `atan2(R10, R00)` of the box rotation (rad).
    pub yaw: f32,
    pub sem_id: usize,
    pub prob: f32,
    pub voxel_index: usize,
}

impl DecodedBox {
    fn from_row(r: &ObbRow, voxel_index: usize) -> Self {
        let p = ROW_POSE;
        DecodedBox {
            centre: [r[p + 9], r[p + 10], r[p + 11]],
            size: [r[1] - r[0], r[3] - r[2], r[5] - r[4]],
            yaw: r[p + 3].atan2(r[p]),
            sem_id: r[ROW_SEM_ID] as usize,
            prob: r[ROW_PROB],
            voxel_index,
        }
    }
}

fn cpu_vec(t: &Tensor) -> Result<Vec<f32>, Net3dError> {
    Ok(t.to_device(&Device::Cpu)?
        .to_dtype(DType::F32)?
        .flatten_all()?
        .to_vec1()?)
}

/// Voxel centre coordinate along one axis, in f32 exactly as the reference computes it:
/// `ind2norm` then `unnormalize_coord3d`.
fn voxel_centre(i: usize, n: usize, lo: f64, hi: f64) -> f32 {
    let norm = 2.0f32 * (i as f32 + 0.5) / n as f32 - 1.0;
    (norm + 1.0) * ((hi - lo) / 2.0) as f32 + lo as f32
}

/// `voxel2obb` + threshold + top-k for `cent_nms` `B,1,D,H,W`, `bbox_pr` `B,7,D,H,W` and
/// `clas_pr` `B,K,D,H,W`; one [`ObbDetections`] per batch item, boxes in the voxel frame.
pub fn voxel_to_obbs(
    cent_nms: &Tensor,
    bbox_pr: &Tensor,
    clas_pr: &Tensor,
    cfg: &DecodeConfig,
) -> Result<Vec<ObbDetections>, Net3dError> {
    let (b, _, d, h, w) = cent_nms.dims5()?;
    let (bb, c7, bd, bh, bw) = bbox_pr.dims5()?;
    let (cb, nc, cd, ch, cw) = clas_pr.dims5()?;
    if (bb, c7, bd, bh, bw) != (b, 7, d, h, w) || (cb, cd, ch, cw) != (b, d, h, w) || nc == 0 {
        return Err(Net3dError::Shape {
            what: format!("bbox_pr must be {b},7,{d},{h},{w} and clas_pr {b},K,{d},{h},{w}"),
            got: bbox_pr
                .dims()
                .iter()
                .chain(clas_pr.dims())
                .copied()
                .collect(),
        });
    }
    let n = d * h * w;
    let e = cfg.voxel_extent;
    let mut out = Vec::with_capacity(b);
    for bi in 0..b {
        let probs = cpu_vec(&cent_nms.get(bi)?)?;
        let mut cand: Vec<(f32, usize)> = probs
            .iter()
            .enumerate()
            .filter(|(_, p)| **p >= cfg.det_thresh)
            .map(|(i, p)| (*p, i))
            .collect();
        cand.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        cand.truncate(cfg.top_k);
        let voxel_index: Vec<usize> = cand.iter().map(|c| c.1).collect();
        let mut rows = vec![[PAD_VAL; OBB_ROW_LEN]; cfg.top_k];
        let mut class_probs = Vec::with_capacity(cand.len());
        if !cand.is_empty() {
            let idx = Tensor::from_vec(
                voxel_index.iter().map(|&i| i as u32).collect::<Vec<_>>(),
                cand.len(),
                bbox_pr.device(),
            )?;
            let bbox = cpu_vec(&bbox_pr.get(bi)?.reshape((7, n))?.index_select(&idx, 1)?)?;
            let clas = cpu_vec(&clas_pr.get(bi)?.reshape((nc, n))?.index_select(&idx, 1)?)?;
            let k = cand.len();
            for (j, &(prob, v)) in cand.iter().enumerate() {
                let p = |c: usize| bbox[c * k + j];
                let cls: Vec<f32> = (0..nc).map(|c| clas[c * k + j]).collect();
                // argmax, first maximum on ties (torch.argmax)
                let sem = cls
                    .iter()
                    .enumerate()
                    .fold((0, f32::NEG_INFINITY), |best, (c, &x)| {
                        if x > best.1 { (c, x) } else { best }
                    })
                    .0;
                let (vd, vh, vw) = (v / (h * w), (v / w) % h, v % w);
                let centre = [
                    voxel_centre(vw, w, e[0], e[1]) - p(3),
                    voxel_centre(vh, h, e[2], e[3]) - p(4),
                    voxel_centre(vd, d, e[4], e[5]) - p(5),
                ];
                let (xh, yh, zh) = (p(0) / 2.0, p(1) / 2.0, p(2) / 2.0);
                let (sy, cy) = p(6).sin_cos();
                let row = &mut rows[j];
                row[..6].copy_from_slice(&[-xh, xh, -yh, yh, -zh, zh]);
                // rotation about the voxel z axis, R row-major, then t
                row[ROW_POSE..ROW_POSE + 12].copy_from_slice(&[
                    cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0, centre[0], centre[1], centre[2],
                ]);
                row[ROW_SEM_ID] = sem as f32;
                row[ROW_INST_ID] = v as f32;
                row[ROW_PROB] = prob;
                row[33] = 0.0;
                class_probs.push(cls);
            }
        }
        out.push(ObbDetections {
            rows,
            voxel_index,
            class_probs,
        });
    }
    Ok(out)
}

/// A rigid transform in the PoseTW 12-vector layout: `R` row-major (9), then `t` (3).
pub type PoseTw = [f32; 12];

/// `T_a_b` for the row's frame `b` -> frame `a`: `T_a_object = T_a_b * T_b_object` (f32).
/// Padding rows stay padding.
pub fn transform_rows(rows: &[ObbRow], t_a_b: &PoseTw) -> Vec<ObbRow> {
    let r = |i: usize, j: usize| t_a_b[i * 3 + j];
    rows.iter()
        .map(|row| {
            if row.iter().all(|v| *v == PAD_VAL) {
                return *row;
            }
            let mut o = *row;
            let p = ROW_POSE;
            for i in 0..3 {
                for j in 0..3 {
                    o[p + i * 3 + j] = (0..3).map(|k| r(i, k) * row[p + k * 3 + j]).sum();
                }
                o[p + 9 + i] = (0..3).map(|k| r(i, k) * row[p + 9 + k]).sum::<f32>() + t_a_b[9 + i];
            }
            o
        })
        .collect()
}

/// Composes PoseTW transforms: `T_a_c = T_a_b * T_b_c`.
pub fn compose_pose(t_a_b: &PoseTw, t_b_c: &PoseTw) -> PoseTw {
    let mut o = [0f32; 12];
    for i in 0..3 {
        for j in 0..3 {
            o[i * 3 + j] = (0..3).map(|k| t_a_b[i * 3 + k] * t_b_c[k * 3 + j]).sum();
        }
        o[9 + i] = (0..3).map(|k| t_a_b[i * 3 + k] * t_b_c[9 + k]).sum::<f32>() + t_a_b[9 + i];
    }
    o
}

/// The inverse of a rigid PoseTW transform.
pub fn invert_pose(t: &PoseTw) -> PoseTw {
    let mut o = [0f32; 12];
    for i in 0..3 {
        for j in 0..3 {
            o[i * 3 + j] = t[j * 3 + i];
        }
    }
    for i in 0..3 {
        o[9 + i] = -(0..3).map(|k| o[i * 3 + k] * t[9 + k]).sum::<f32>();
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nms_keeps_isolated_maxima_and_restores_shadowed_ones() {
        // 1D along W: peaks at 0 (0.9) and 2 (0.8) and 4 (0.7), radius 1:
        // 2 is not a max (its window has 0.9? no: window of 2 is 1..3) -> it is; a chain case:
        // values [0.9, 0.85, 0.8, 0.1, 0.7]
        let v = [0.9f32, 0.85, 0.8, 0.1, 0.7];
        let t = Tensor::from_slice(&v, (1, 1, 1, 1, 5), &Device::Cpu).unwrap();
        let out: Vec<f32> = simple_nms3d(&t, 1)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // 0.9 is a max; 0.85 is suppressed; 0.8 lost only to the suppressed 0.85 and is
        // recovered by the second pass; 0.7 is a max.
        assert_eq!(out, vec![0.9, 0.0, 0.8, 0.0, 0.7]);
    }

    #[test]
    fn voxel_centres_span_the_extent() {
        assert!((voxel_centre(0, 48, -2.0, 2.0) - (-2.0 + 4.0 / 96.0) as f32).abs() < 1e-6);
        assert!((voxel_centre(47, 48, 0.0, 4.0) - (4.0 - 4.0 / 96.0) as f32).abs() < 1e-6);
    }

    #[test]
    fn pose_helpers_invert() {
        let (s, c) = 0.3f32.sin_cos();
        let t: PoseTw = [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0, 1.0, 2.0, 3.0];
        let id = compose_pose(&t, &invert_pose(&t));
        for (i, v) in id.iter().enumerate() {
            let e = if [0, 4, 8].contains(&i) { 1.0 } else { 0.0 };
            assert!((v - e).abs() < 1e-6, "{i}: {v}");
        }
    }
}
