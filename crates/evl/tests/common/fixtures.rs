//! Reference fixtures: discovery, loading and tolerance comparisons for parity tests.
//!
//! Inputs: a vectors folder (`$EGOVOX_VECTORS_DIR/evl`, default `<workspace>/testdata/vectors/evl`)
//! holding `<set>_inputs.safetensors` / `<set>_outputs.safetensors` pairs, each with a JSON index
//! beside it. Outputs: tensors by fixture name, and comparison reports that work for both storage
//! kinds (full tensors, and large tensors stored as 4096 sampled `<name>.idx` / `<name>.val`).
//! Never: regenerate or modify a fixture.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use serde::Deserialize;

use egovox_evl::weights::{fnv1a64, rule_u_s};

/// Errors of fixture loading and comparison.
#[derive(Debug, thiserror::Error)]
pub enum FixtureError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("invalid fixture index JSON: {source}: {path}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("fixture tensor `{name}` not found in {path}")]
    NotFound { name: String, path: PathBuf },
    #[error("fixture tensor `{name}`: {what}")]
    Invalid { name: String, what: String },
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Statistics of the full tensor, as recorded in the JSON index (`None` where it was NaN).
#[derive(Debug, Clone, Deserialize)]
pub struct TensorStats {
    pub sum: Option<f64>,
    pub mean: Option<f64>,
    pub absmax: Option<f64>,
    pub l2: Option<f64>,
    pub min: Option<f64>,
    pub max: Option<f64>,
    pub numel: usize,
}

/// The index files write non-finite statistics as bare `NaN` / `Infinity` (Python's json),
/// which is not JSON: map them to `null`.
fn python_json_to_json(text: &str) -> String {
    text.replace("-Infinity", "null")
        .replace("Infinity", "null")
        .replace("NaN", "null")
}

/// One entry of a fixture's JSON index.
#[derive(Debug, Clone, Deserialize)]
pub struct TensorMeta {
    pub shape: Vec<usize>,
    #[serde(default)]
    pub layout: String,
    #[serde(default)]
    pub note: String,
    /// `full` or `sampled`.
    pub stored: String,
    pub stats: Option<TensorStats>,
}

#[derive(Deserialize)]
struct IndexFile {
    tensors: HashMap<String, TensorMeta>,
    #[serde(default)]
    diagnostics: Option<serde_json::Value>,
}

/// The folder with the EVL fixtures: `$EGOVOX_VECTORS_DIR/evl`, else `testdata/vectors/evl` in the
/// repository.
pub fn vectors_dir() -> PathBuf {
    match std::env::var_os("EGOVOX_VECTORS_DIR") {
        Some(dir) => PathBuf::from(dir).join("evl"),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../testdata/vectors/evl"),
    }
}

/// One safetensors fixture file with its JSON index.
pub struct Fixture {
    pub path: PathBuf,
    tensors: HashMap<String, Tensor>,
    index: HashMap<String, TensorMeta>,
    /// The `diagnostics` object of the index, if any.
    pub diagnostics: Option<serde_json::Value>,
}

/// A reference tensor as stored: complete, or sampled at flat indices.
pub enum Stored {
    Full(Tensor),
    Sampled { idx: Vec<usize>, val: Vec<f32> },
}

/// Result of comparing a computed tensor with a reference.
#[derive(Debug, Clone)]
pub struct Comparison {
    pub name: String,
    /// Number of compared elements (all, or the samples).
    pub count: usize,
    pub max_abs_diff: f64,
    /// Flat index of the largest difference.
    pub worst_index: usize,
    /// Abs-max of the full reference tensor (from the index stats when present).
    pub ref_absmax: f64,
    /// Elements that differ at all (for exact comparisons of masks and counts).
    pub mismatches: usize,
    /// 99.9th percentile of |d| over the compared elements.
    pub p999_abs_diff: f64,
}

impl Comparison {
    /// `max_abs_diff / ref_absmax` (the README's relative tolerance measure).
    pub fn rel(&self) -> f64 {
        self.max_abs_diff / self.ref_absmax.max(f64::MIN_POSITIVE)
    }
}

impl std::fmt::Display for Comparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: n={} max|d|={:.3e} (at {}) p99.9|d|={:.3e} absmax={:.3} rel={:.3e} mismatches={}",
            self.name,
            self.count,
            self.max_abs_diff,
            self.worst_index,
            self.p999_abs_diff,
            self.ref_absmax,
            self.rel(),
            self.mismatches
        )
    }
}

impl Fixture {
    /// Loads `path` (safetensors) and the `.json` index beside it.
    pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<Self, FixtureError> {
        let path = path.as_ref().to_path_buf();
        let tensors = candle_core::safetensors::load(&path, device)?;
        let json_path = path.with_extension("json");
        let text = std::fs::read_to_string(&json_path).map_err(|source| FixtureError::Io {
            path: json_path.clone(),
            source,
        })?;
        let index: IndexFile =
            serde_json::from_str(&python_json_to_json(&text)).map_err(|source| {
                FixtureError::Json {
                    path: json_path.clone(),
                    source,
                }
            })?;
        Ok(Self {
            path,
            tensors,
            index: index.tensors,
            diagnostics: index.diagnostics,
        })
    }

    /// Index entry of `name`.
    pub fn meta(&self, name: &str) -> Result<&TensorMeta, FixtureError> {
        self.index.get(name).ok_or_else(|| self.not_found(name))
    }

    /// Whether the index lists `name`.
    pub fn has(&self, name: &str) -> bool {
        self.index.contains_key(name)
    }

    fn not_found(&self, name: &str) -> FixtureError {
        FixtureError::NotFound {
            name: name.to_string(),
            path: self.path.clone(),
        }
    }

    /// A raw safetensors entry (for `.idx` / `.val` or full tensors), in its stored dtype.
    pub fn raw(&self, name: &str) -> Result<&Tensor, FixtureError> {
        self.tensors.get(name).ok_or_else(|| self.not_found(name))
    }

    /// A fully stored tensor, converted to f32, with its full shape.
    pub fn full_f32(&self, name: &str) -> Result<Tensor, FixtureError> {
        Ok(self.raw(name)?.to_dtype(DType::F32)?)
    }

    /// The reference of `name` as stored (full or sampled).
    pub fn stored(&self, name: &str) -> Result<Stored, FixtureError> {
        if let Some(t) = self.tensors.get(name) {
            return Ok(Stored::Full(t.clone()));
        }
        let idx = self.raw(&format!("{name}.idx"))?;
        let val = self.raw(&format!("{name}.val"))?;
        let idx: Vec<i64> = idx.flatten_all()?.to_dtype(DType::I64)?.to_vec1()?;
        let val: Vec<f32> = val.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?;
        if idx.len() != val.len() {
            return Err(FixtureError::Invalid {
                name: name.to_string(),
                what: format!("{} indices but {} values", idx.len(), val.len()),
            });
        }
        let idx = idx
            .into_iter()
            .map(|i| {
                usize::try_from(i).map_err(|_| FixtureError::Invalid {
                    name: name.to_string(),
                    what: format!("negative sample index {i}"),
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Stored::Sampled { idx, val })
    }

    /// Compares `actual` (any shape with the reference's element count) with the reference of
    /// `name`, over all elements or over the stored samples.
    pub fn compare(&self, name: &str, actual: &Tensor) -> Result<Comparison, FixtureError> {
        let meta = self.meta(name)?;
        let numel: usize = meta.shape.iter().product();
        if actual.elem_count() != numel {
            return Err(FixtureError::Invalid {
                name: name.to_string(),
                what: format!(
                    "computed shape {:?} does not match reference shape {:?}",
                    actual.dims(),
                    meta.shape
                ),
            });
        }
        let flat = actual.flatten_all()?.to_dtype(DType::F64)?;
        let (reference, computed, idx) = match self.stored(name)? {
            Stored::Full(t) => {
                let r = t.flatten_all()?.to_dtype(DType::F64)?;
                (r, flat, None)
            }
            Stored::Sampled { idx, val } => {
                if let Some(&bad) = idx.iter().find(|&&i| i >= numel) {
                    return Err(FixtureError::Invalid {
                        name: name.to_string(),
                        what: format!("sample index {bad} out of range {numel}"),
                    });
                }
                let idx_u32: Vec<u32> = idx.iter().map(|&i| i as u32).collect();
                let it = Tensor::from_vec(idx_u32, idx.len(), actual.device())?;
                let picked = flat.index_select(&it, 0)?;
                let r = Tensor::from_vec(val, idx.len(), actual.device())?.to_dtype(DType::F64)?;
                (r, picked, Some(idx))
            }
        };
        let diff = (computed - &reference)?.abs()?;
        let d: Vec<f64> = diff.to_vec1()?;
        let mut sorted: Vec<f64> = d
            .iter()
            .map(|&x| if x.is_nan() { f64::INFINITY } else { x })
            .collect();
        sorted.sort_by(f64::total_cmp);
        let p999 = sorted
            .get(((sorted.len() as f64 * 0.999).ceil() as usize).saturating_sub(1))
            .copied()
            .unwrap_or(0.0);
        let mut worst = 0;
        let mut max = 0.0f64;
        let mut mismatches = 0;
        for (j, &x) in d.iter().enumerate() {
            // NaN differences count as the worst possible.
            let x = if x.is_nan() { f64::INFINITY } else { x };
            if x > 0.0 {
                mismatches += 1;
            }
            if x > max {
                max = x;
                worst = j;
            }
        }
        let ref_absmax = match meta.stats.as_ref().and_then(|s| s.absmax) {
            Some(a) => a,
            None => reference.abs()?.max(0)?.to_scalar::<f64>()?,
        };
        Ok(Comparison {
            name: name.to_string(),
            count: d.len(),
            max_abs_diff: max,
            worst_index: idx.map_or(worst, |i| i[worst]),
            ref_absmax,
            mismatches,
            p999_abs_diff: p999,
        })
    }
}

/// A `<name>_inputs` / `<name>_outputs` fixture pair.
pub struct FixtureSet {
    /// e.g. `lite_T2`.
    pub name: String,
    pub inputs: Fixture,
    pub outputs: Fixture,
}

/// Assertions of a parity test against one fixture; `set` names the fixture set in messages,
/// and every comparison is printed with its tolerance.
impl Fixture {
    /// Asserts `max |d| <= rel_tol * abs-max` of the reference tensor `name`; returns the ratio.
    pub fn assert_rel(&self, set: &str, name: &str, actual: &Tensor, rel_tol: f64) -> f64 {
        let c = self
            .compare(name, actual)
            .unwrap_or_else(|e| panic!("{set}: {e}"));
        println!("{set}: {c} (tol rel {rel_tol:.0e})");
        assert!(c.rel() <= rel_tol, "{set}: {c} exceeds rel tol {rel_tol:e}");
        c.rel()
    }

    /// Asserts `max |d| <= abs_tol` against the reference tensor `name`.
    pub fn assert_abs(&self, set: &str, name: &str, actual: &Tensor, abs_tol: f64) {
        let c = self
            .compare(name, actual)
            .unwrap_or_else(|e| panic!("{set}: {e}"));
        println!("{set}: {c} (tol abs {abs_tol:.0e})");
        assert!(
            c.max_abs_diff <= abs_tol,
            "{set}: {c} exceeds abs tol {abs_tol:e}"
        );
    }

    /// Asserts bit-for-bit equality with the reference tensor `name` (masks, counts, validity).
    pub fn assert_exact(&self, set: &str, name: &str, actual: &Tensor) {
        let c = self
            .compare(name, actual)
            .unwrap_or_else(|e| panic!("{set}: {e}"));
        println!("{set}: {c} (exact)");
        assert_eq!(c.mismatches, 0, "{set}: {c}");
    }

    /// The full tensor `key` as a flat f32 vector (panics with the key when it cannot be).
    pub fn f32_vec(&self, key: &str) -> Vec<f32> {
        self.full_f32(key)
            .and_then(|t| Ok(t.flatten_all()?.to_vec1()?))
            .unwrap_or_else(|e| panic!("{key}: {e}"))
    }

    /// The stored tensor `key` as a flat i64 vector (panics with the key when it cannot be).
    pub fn i64_vec(&self, key: &str) -> Vec<i64> {
        self.raw(key)
            .and_then(|t| Ok(t.flatten_all()?.to_dtype(DType::I64)?.to_vec1()?))
            .unwrap_or_else(|e| panic!("{key}: {e}"))
    }
}

/// Names of all `<name>_inputs.safetensors` files in `dir` that have a matching
/// `<name>_outputs.safetensors`, sorted.
pub fn discover_sets(dir: &Path) -> Result<Vec<String>, FixtureError> {
    let rd = std::fs::read_dir(dir).map_err(|source| FixtureError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut names = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|source| FixtureError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let file = entry.file_name();
        let Some(file) = file.to_str() else { continue };
        if let Some(name) = file.strip_suffix("_inputs.safetensors")
            && dir.join(format!("{name}_outputs.safetensors")).is_file()
        {
            names.push(name.to_string());
        }
    }
    names.sort();
    Ok(names)
}

impl FixtureSet {
    /// Loads the set `name` from `dir`.
    pub fn load(dir: &Path, name: &str, device: &Device) -> Result<Self, FixtureError> {
        Ok(Self {
            name: name.to_string(),
            inputs: Fixture::load(dir.join(format!("{name}_inputs.safetensors")), device)?,
            outputs: Fixture::load(dir.join(format!("{name}_outputs.safetensors")), device)?,
        })
    }
}

/// The rule-generated fixture data of `weights_rule.md` §5: value `s` of (key, flat index).
pub fn rule_s_tensor(key: &str, shape: &[usize], device: &Device) -> Result<Tensor, FixtureError> {
    let h = fnv1a64(key);
    let numel: usize = shape.iter().product();
    let v: Vec<f32> = (0..numel as u64).map(|i| rule_u_s(h, i).1).collect();
    Ok(Tensor::from_vec(v, shape, device)?)
}
