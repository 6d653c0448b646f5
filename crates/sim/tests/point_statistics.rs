//! Semi-dense point uncertainties compared with real Aria MPS output.

use egovox_sim::{SimConfig, simulate};

/// Median inv_dist_std (1/m) of the real MPS sample
/// `testdata/aria/mps_sample/slam/semidense_points.csv.gz` (99,472 points).
const REAL_MEDIAN_INV_DIST_STD: f64 = 0.0031;
/// Median dist_std (m) of the same sample.
const REAL_MEDIAN_DIST_STD: f64 = 0.024;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn point_uncertainties_resemble_aria_slam_and_pass_the_efm3d_filter() {
    let tmp = tempfile::tempdir().unwrap();
    let mut cfg = SimConfig::new(8, 8.0);
    cfg.threads = 2;
    let out = simulate(&cfg, tmp.path()).unwrap();
    let pts = &out.points;
    assert!(pts.len() > 5_000, "{} points", pts.len());
    // The EFM3D filter the importer applies.
    let pass = pts
        .iter()
        .filter(|p| p.inv_dist_std <= 0.005 && p.dist_std <= 0.05)
        .count() as f64
        / pts.len() as f64;
    let mi = median(pts.iter().map(|p| p.inv_dist_std).collect());
    let md = median(pts.iter().map(|p| p.dist_std).collect());
    println!(
        "{} points over {} frames; EFM3D filter pass {:.1} %; median inv_dist_std {mi:.5} (real {REAL_MEDIAN_INV_DIST_STD}), dist_std {md:.4} m (real {REAL_MEDIAN_DIST_STD})",
        pts.len(),
        out.poses.len(),
        100.0 * pass
    );
    assert!(pass >= 0.40, "{pass}");
    let within3 = |x: f64, real: f64| x <= 3.0 * real && x >= real / 3.0;
    assert!(within3(mi, REAL_MEDIAN_INV_DIST_STD), "{mi}");
    assert!(within3(md, REAL_MEDIAN_DIST_STD), "{md}");
}
