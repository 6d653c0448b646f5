//! Statistics of measurements over time: nearest-rank percentiles of latency samples, and the
//! growth of a memory series in a soak (medians of thirds and a Theil-Sen slope), both robust to
//! the single outliers a shared machine produces.

/// The `q`-quantile (0..=1) of `sorted` by nearest rank: the smallest value with at least a
/// fraction `q` of the values at or below it. `None` when empty. `sorted` must be ascending.
pub fn nearest_rank(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// p50, p99 and max of `values` by nearest rank (sorts them); zeros when empty.
pub fn p50_p99_max(values: &mut [f64]) -> [f64; 3] {
    values.sort_by(f64::total_cmp);
    match (
        nearest_rank(values, 0.5),
        nearest_rank(values, 0.99),
        values.last(),
    ) {
        (Some(p50), Some(p99), Some(&max)) => [p50, p99, max],
        _ => [0.0; 3],
    }
}

/// How a memory series (one value per sample window, after the warm-up) grew: the median of its
/// last third against the median of its first third, and the Theil-Sen slope (the median of the
/// slopes between every pair of samples) over all of it. Both are medians, so single bursts
/// (a mesh extraction, a snippet that overlapped another) move neither; a leak moves both.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Growth {
    /// Median of the first third, MB.
    pub baseline_mb: f64,
    /// Median of the last third, MB.
    pub end_mb: f64,
    /// `(end - baseline) / baseline`.
    pub growth: f64,
    /// Theil-Sen slope, MB per minute.
    pub slope_mb_per_min: f64,
    /// The slope over an hour relative to the baseline (0.02 = 2 % an hour).
    pub per_hour: f64,
}

impl Growth {
    /// Growth of `mb` sampled at `t_s` (seconds); `None` with fewer than 6 samples (thirds of
    /// fewer than two) or lengths that differ.
    pub fn of(t_s: &[f64], mb: &[f64]) -> Option<Growth> {
        let n = mb.len();
        if n != t_s.len() || n / 3 < 2 {
            return None;
        }
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            let m = v.len() / 2;
            if v.len().is_multiple_of(2) {
                0.5 * (v[m - 1] + v[m])
            } else {
                v[m]
            }
        };
        let third = n / 3;
        let baseline_mb = median(mb[..third].to_vec());
        let end_mb = median(mb[n - third..].to_vec());
        let mut slopes = Vec::with_capacity(n * (n - 1) / 2);
        for i in 0..n {
            for j in i + 1..n {
                let dt = t_s[j] - t_s[i];
                if dt > 0.0 {
                    slopes.push((mb[j] - mb[i]) / dt);
                }
            }
        }
        if slopes.is_empty() {
            return None;
        }
        let slope_mb_per_min = 60.0 * median(slopes);
        let base = baseline_mb.max(1e-9);
        Some(Growth {
            baseline_mb,
            end_mb,
            growth: (end_mb - baseline_mb) / base,
            slope_mb_per_min,
            per_hour: 60.0 * slope_mb_per_min / base,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        assert_eq!(nearest_rank(&[], 0.5), None);
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(nearest_rank(&v, 0.5), Some(50.0));
        assert_eq!(nearest_rank(&v, 0.99), Some(99.0));
        assert_eq!(nearest_rank(&v, 0.0), Some(1.0));
        assert_eq!(nearest_rank(&v, 1.0), Some(100.0));
        assert_eq!(nearest_rank(&[7.0], 0.99), Some(7.0));
        let mut w = vec![3.0, 1.0, 2.0];
        assert_eq!(p50_p99_max(&mut w), [2.0, 3.0, 3.0]);
        assert_eq!(p50_p99_max(&mut []), [0.0; 3]);
    }

    /// Samples every 10 s for `n` windows starting at `t0`.
    fn times(n: usize, t0: f64) -> Vec<f64> {
        (0..n).map(|i| t0 + 10.0 * i as f64).collect()
    }

    /// A seeded pseudo-random sequence in [-1, 1] (the workspace's RNG).
    fn jitter(n: usize) -> Vec<f64> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        (0..n).map(|_| rng.random_range(-1.0..=1.0)).collect()
    }

    #[test]
    fn a_flat_series_does_not_grow() {
        let t = times(18, 180.0);
        let g = Growth::of(&t, &[130.0; 18]).unwrap();
        assert_eq!((g.baseline_mb, g.end_mb, g.growth), (130.0, 130.0, 0.0));
        assert_eq!(g.slope_mb_per_min, 0.0);
        assert_eq!(g.per_hour, 0.0);
    }

    #[test]
    fn a_leak_shows_in_both_the_thirds_and_the_slope() {
        // 1 MB a minute on 130 MB: the rate the issue of the 30-minute soak named.
        let t = times(18, 180.0);
        let mb: Vec<f64> = t.iter().map(|t| 130.0 + (t - 180.0) / 60.0).collect();
        let g = Growth::of(&t, &mb).unwrap();
        assert!((g.slope_mb_per_min - 1.0).abs() < 1e-9, "{g:?}");
        assert!((g.per_hour - 60.0 / g.baseline_mb).abs() < 1e-9, "{g:?}");
        // Thirds of 6 samples: medians 2.5 and 14.5 samples (120 s apart, 2 MB).
        assert!((g.end_mb - g.baseline_mb - 2.0).abs() < 1e-9, "{g:?}");
        assert!(g.growth > 0.0);
    }

    #[test]
    fn noise_and_bursts_move_neither_median() {
        // Window peaks of a flat working set: +-7 % jitter (what RSS peaks do here) and two
        // mesh-extraction bursts of +40 %, one in each third.
        let t = times(18, 180.0);
        let mut mb: Vec<f64> = jitter(18)
            .iter()
            .map(|j| 340.0 * (1.0 + 0.07 * j))
            .collect();
        mb[1] *= 1.4;
        mb[16] *= 1.4;
        let g = Growth::of(&t, &mb).unwrap();
        assert!(g.growth.abs() < 0.07, "{g:?}");
        // A leak of 1 MB a minute under the same noise is still found by the slope.
        let leaking: Vec<f64> = mb
            .iter()
            .zip(&t)
            .map(|(m, t)| m + (t - 180.0) / 60.0)
            .collect();
        let l = Growth::of(&t, &leaking).unwrap();
        assert!(
            l.slope_mb_per_min - g.slope_mb_per_min > 0.5,
            "{g:?} vs {l:?}"
        );
    }

    #[test]
    fn too_few_samples_measure_nothing() {
        assert!(Growth::of(&times(5, 0.0), &[1.0; 5]).is_none());
        assert!(Growth::of(&times(6, 0.0), &[1.0; 5]).is_none());
        assert!(Growth::of(&[0.0; 6], &[1.0; 6]).is_none());
        assert!(Growth::of(&times(6, 0.0), &[1.0; 6]).is_some());
    }
}
