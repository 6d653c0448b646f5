//! Seeded, deterministic snippet augmentation.
//!
//! Photometric (per stream): brightness, contrast, gamma and Gaussian noise, drawn once per
//! snippet and either constant over its frames or varying linearly from a first to a last draw.
//! Geometric: one rigid motion of the whole world (a rotation about gravity, z, plus a
//! translation) applied together to `T_world_snippet`, the points and the GT boxes, so images,
//! cameras and depth stay valid. Because the EVL voxel frame is built from the last camera and
//! gravity, a world motion leaves every voxel-frame quantity unchanged (it only changes world
//! coordinates); the drawn `voxel_yaw` turns the grid about its own z axis
//! ([`super::VoxelGrid::rotated_about_z`]) and is what varies the boxes' voxel-frame yaws.
//! Inputs: a [`Snippet`], a seed and a sample id. Output: the snippet changed in place and the
//! draws ([`AugmentRecord`]).

use candle_core::Tensor;
use nalgebra::{Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{DataError, Stream};
use egovox_evl::snippet::Snippet;
use egovox_geom::PoseTw;

/// Ranges of the photometric draws.
#[derive(Debug, Clone, PartialEq)]
pub struct PhotometricAugment {
    /// Additive brightness in `[-b, b]`.
    pub brightness: f32,
    /// Contrast factor (about 0.5) in `[1 - c, 1 + c]`.
    pub contrast: f32,
    /// Gamma `exp(u)` with `u` in `[-g, g]`.
    pub log_gamma: f32,
    /// Noise standard deviation in `[0, s]`.
    pub noise_std: f32,
    /// Draw a second parameter set for the last frame and interpolate linearly over time.
    pub vary_over_time: bool,
}

impl Default for PhotometricAugment {
    fn default() -> Self {
        Self {
            brightness: 0.1,
            contrast: 0.2,
            log_gamma: 0.2,
            noise_std: 0.02,
            vary_over_time: true,
        }
    }
}

/// One photometric parameter set: `x' = clamp((x^gamma - 0.5) * contrast + 0.5 + brightness
/// + noise, 0, 1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhotometricParams {
    pub brightness: f32,
    pub contrast: f32,
    pub gamma: f32,
    pub noise_std: f32,
}

impl PhotometricParams {
    fn lerp(&self, b: &Self, s: f32) -> Self {
        let l = |x: f32, y: f32| x + (y - x) * s;
        Self {
            brightness: l(self.brightness, b.brightness),
            contrast: l(self.contrast, b.contrast),
            gamma: l(self.gamma, b.gamma),
            noise_std: l(self.noise_std, b.noise_std),
        }
    }
}

/// Ranges of the geometric draws.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometricAugment {
    /// World rotation about z in `[-a, a]` (rad).
    pub max_world_yaw: f64,
    /// World translation per axis in `[-t, t]` (m).
    pub max_translation_m: [f64; 3],
    /// Grid rotation about its own z axis in `[-a, a]` (rad), returned for the grid builder.
    pub max_voxel_yaw: f64,
}

impl Default for GeometricAugment {
    fn default() -> Self {
        Self {
            max_world_yaw: std::f64::consts::PI,
            max_translation_m: [2.0, 2.0, 0.0],
            max_voxel_yaw: 0.0,
        }
    }
}

/// What to augment, and the seed every draw derives from.
#[derive(Debug, Clone, PartialEq)]
pub struct Augmentation {
    pub seed: u64,
    pub photometric: Option<PhotometricAugment>,
    pub geometric: Option<GeometricAugment>,
}

/// The draws of one augmented snippet.
#[derive(Debug, Clone, PartialEq)]
pub struct AugmentRecord {
    /// `T_aug`: new world = `T_aug` * old world.
    pub t_aug: PoseTw,
    pub world_yaw: f64,
    /// Apply with [`super::VoxelGrid::rotated_about_z`].
    pub voxel_yaw: f64,
    /// Per stream: parameters of the first and the last frame.
    pub photometric: Vec<(Stream, PhotometricParams, PhotometricParams)>,
}

/// A 64-bit mix of the seed and the sample id (splitmix64 finaliser), so neighbouring ids get
/// unrelated streams.
fn mix(seed: u64, id: u64) -> u64 {
    let mut z = seed ^ id.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn sym(rng: &mut ChaCha8Rng, a: f64) -> f64 {
    if a > 0.0 {
        rng.random_range(-a..=a)
    } else {
        0.0
    }
}

fn draw_params(rng: &mut ChaCha8Rng, p: &PhotometricAugment) -> PhotometricParams {
    PhotometricParams {
        brightness: sym(rng, f64::from(p.brightness)) as f32,
        contrast: 1.0 + sym(rng, f64::from(p.contrast)) as f32,
        gamma: sym(rng, f64::from(p.log_gamma)).exp() as f32,
        noise_std: if p.noise_std > 0.0 {
            rng.random_range(0.0..=p.noise_std)
        } else {
            0.0
        },
    }
}

/// Standard normal pairs by Box-Muller.
fn normal_pair(rng: &mut ChaCha8Rng) -> (f32, f32) {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    let r = (-2.0 * u1.ln()).sqrt();
    let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
    ((r * c) as f32, (r * s) as f32)
}

impl Augmentation {
    /// Augments a snippet in place; the same `(seed, sample_id)` gives the same result.
    pub fn apply(&self, snippet: &mut Snippet, sample_id: u64) -> Result<AugmentRecord, DataError> {
        let mut rng = ChaCha8Rng::seed_from_u64(mix(self.seed, sample_id));
        let mut rec = AugmentRecord {
            t_aug: PoseTw::identity(),
            world_yaw: 0.0,
            voxel_yaw: 0.0,
            photometric: Vec::new(),
        };
        if let Some(g) = &self.geometric {
            rec.world_yaw = sym(&mut rng, g.max_world_yaw);
            let t = Vector3::from_fn(|k, _| sym(&mut rng, g.max_translation_m[k]));
            rec.voxel_yaw = sym(&mut rng, g.max_voxel_yaw);
            rec.t_aug = PoseTw {
                r: Rotation3::from_axis_angle(&Vector3::z_axis(), rec.world_yaw).into_inner(),
                t,
            };
            transform_world(snippet, &rec.t_aug);
        }
        if let Some(p) = &self.photometric {
            for s in &mut snippet.streams {
                let first = draw_params(&mut rng, p);
                let last = if p.vary_over_time {
                    draw_params(&mut rng, p)
                } else {
                    first
                };
                s.images = photometric(&s.images, &first, &last, &mut rng)?;
                rec.photometric.push((s.stream, first, last));
            }
        }
        Ok(rec)
    }
}

/// Moves the world by `t_aug` (a rotation about z and a translation): world poses, points and
/// boxes; everything relative to the rig is unchanged.
pub fn transform_world(snippet: &mut Snippet, t_aug: &PoseTw) {
    snippet.t_world_snippet = t_aug.compose(&snippet.t_world_snippet);
    for pts in &mut snippet.points_world {
        for p in pts.iter_mut() {
            let q = t_aug.transform(&Vector3::new(
                f64::from(p[0]),
                f64::from(p[1]),
                f64::from(p[2]),
            ));
            *p = [q.x as f32, q.y as f32, q.z as f32];
        }
    }
    let iso = egovox_geom::Se3::from_parts(
        Translation3::from(t_aug.t),
        UnitQuaternion::from_matrix(&t_aug.r),
    );
    for b in &mut snippet.boxes {
        b.obb.t_world_object = iso * b.obb.t_world_object;
    }
}

/// Applies the photometric model to `(T, C, H, W)` images, frame k with the parameters
/// interpolated at `k / (T - 1)`.
fn photometric(
    images: &Tensor,
    first: &PhotometricParams,
    last: &PhotometricParams,
    rng: &mut ChaCha8Rng,
) -> Result<Tensor, DataError> {
    let (t, c, h, w) = images.dims4()?;
    let mut v: Vec<f32> = images.flatten_all()?.to_vec1()?;
    let per_frame = c * h * w;
    for (k, frame) in v.chunks_mut(per_frame).enumerate() {
        let s = if t > 1 {
            k as f32 / (t - 1) as f32
        } else {
            0.0
        };
        let p = first.lerp(last, s);
        for pair in frame.chunks_mut(2) {
            let (n0, n1) = if p.noise_std > 0.0 {
                normal_pair(rng)
            } else {
                (0.0, 0.0)
            };
            for (x, n) in pair.iter_mut().zip([n0, n1]) {
                let y = (x.max(0.0).powf(p.gamma) - 0.5) * p.contrast
                    + 0.5
                    + p.brightness
                    + n * p.noise_std;
                *x = y.clamp(0.0, 1.0);
            }
        }
    }
    Ok(Tensor::from_vec(v, (t, c, h, w), images.device())?)
}
