//! Same seed -> identical bytes in every file, whatever the thread count; another seed differs.

use std::collections::BTreeMap;
use std::path::Path;

use egovox_sim::{SimConfig, simulate};

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn same_seed_gives_identical_bytes_and_other_seeds_differ() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |seed: u64, threads: usize, name: &str| {
        let mut cfg = SimConfig::new(seed, 0.5);
        cfg.threads = threads;
        let dir = tmp.path().join(name);
        simulate(&cfg, &dir).unwrap();
        files(&dir)
    };
    let a = run(21, 2, "a");
    let b = run(21, 1, "b");
    let c = run(22, 2, "c");
    assert!(a.len() > 40, "{} files", a.len());
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (name, bytes) in &a {
        assert!(bytes == &b[name], "{name} differs between runs of one seed");
    }
    for name in [
        "trajectory.csv",
        "gt_mesh.ply",
        "ase_scene_language.txt",
        "rgb/vignette0000000.jpg",
        "depth/depth0000004.png",
        "semidense_points.csv.gz",
    ] {
        assert!(a[name] != c[name], "{name} is the same for two seeds");
    }
}
