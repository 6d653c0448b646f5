//! Walking trajectories (speed, head height, clearance from walls and furniture, rooms visited)
//! and the seed ranges of the splits.

use egovox_geom::intersection_volume;
use egovox_sim::geometry::SurfaceKind;
use egovox_sim::{
    HELD_OUT_FIRST_SEED, MotionPhase, SimConfig, SimError, Split, generate_scene,
    generate_trajectory, simulate,
};

#[test]
fn walking_speed_head_height_and_clearance() {
    let (mut walk_pairs, mut min_v, mut max_v) = (0usize, f64::INFINITY, 0.0f64);
    let (mut min_z, mut max_z) = (f64::INFINITY, 0.0f64);
    let mut min_clearance = f64::INFINITY;
    let mut multi_room_walks = 0;
    for seed in [2u64, 5, 8, 13] {
        let scene = generate_scene(seed).unwrap();
        let traj = generate_trajectory(&scene, 60.0, seed).unwrap();
        let mut rooms_seen = Vec::new();
        for w in traj.samples.windows(2) {
            let (a, b) = (&w[0], &w[1]);
            let pa = a.t_world_device.translation.vector;
            let pb = b.t_world_device.translation.vector;
            min_z = min_z.min(pa.z);
            max_z = max_z.max(pa.z);
            if a.phase == MotionPhase::Walk && b.phase == MotionPhase::Walk {
                let v = (pb.x - pa.x).hypot(pb.y - pa.y) / 0.1;
                walk_pairs += 1;
                min_v = min_v.min(v);
                max_v = max_v.max(v);
            }
            if let Some(r) = scene.room_at(pa.x, pa.y)
                && !rooms_seen.contains(&r)
            {
                rooms_seen.push(r);
            }
            // Clearance: a 0.3 m-wide, 1.8 m-tall body box around the walker never touches a wall
            // piece or an object (boxes checked exactly).
            let body = egovox_geom::Obb::from_center_size_yaw(
                nalgebra::Vector3::new(pa.x, pa.y, 0.9),
                nalgebra::Vector3::new(0.3, 0.3, 1.8),
                0.0,
            );
            for p in scene
                .prims
                .iter()
                .filter(|p| matches!(p.kind, SurfaceKind::Wall | SurfaceKind::Object))
            {
                assert!(
                    intersection_volume(&body, &p.obb()) == 0.0,
                    "seed {seed}: walker inside {:?}",
                    p.kind
                );
            }
            // Wall pieces that reach the floor (door lintels are above the head).
            let standing = |p: &&egovox_sim::geometry::BoxPrim| {
                p.kind == SurfaceKind::Wall && p.t_world_box.translation.z - p.half.z < 0.5
            };
            for p in scene.prims.iter().filter(standing) {
                let l = p
                    .t_world_box
                    .inverse_transform_point(&nalgebra::Point3::new(pa.x, pa.y, 1.0));
                let d = ((l.x.abs() - p.half.x).max(0.0)).hypot((l.y.abs() - p.half.y).max(0.0));
                min_clearance = min_clearance.min(d);
            }
        }
        if scene.rooms.len() > 1 && rooms_seen.len() > 1 {
            multi_room_walks += 1;
        }
    }
    println!(
        "walking speed {min_v:.3}..{max_v:.3} m/s over {walk_pairs} frame pairs; head height {min_z:.3}..{max_z:.3} m; wall clearance >= {min_clearance:.3} m; {multi_room_walks} sequences crossed rooms"
    );
    assert!(walk_pairs > 500);
    assert!(min_v >= 0.5 && max_v <= 1.4);
    assert!(min_z >= 1.5 && max_z <= 1.8);
    assert!(min_clearance >= 0.15);
    assert!(multi_room_walks >= 2);
}

#[test]
fn splits_have_disjoint_seed_ranges_and_held_out_seeds_are_refused() {
    assert_eq!(Split::Train.seeds(0, 3).unwrap(), 1_000..1_003);
    assert_eq!(Split::Val.seeds(2, 2).unwrap(), 500_002..500_004);
    let (tlo, thi) = Split::Train.seed_range();
    let (vlo, vhi) = Split::Val.seed_range();
    // 0..=999 are demo / documentation seeds, in neither split.
    assert!(tlo == 1_000 && thi == 499_999 && vlo == 500_000);
    assert!(thi < vlo && vhi < HELD_OUT_FIRST_SEED);
    assert!(Split::Train.seeds(498_999, 1).is_ok());
    assert!(matches!(
        Split::Train.seeds(499_000, 1),
        Err(SimError::SplitRange { .. })
    ));
    assert!(matches!(
        Split::Train.seeds(498_999, 2),
        Err(SimError::SplitRange { .. })
    ));
    assert!(matches!(
        Split::Val.seeds(0, 500_001),
        Err(SimError::SplitRange { .. })
    ));
    let tmp = tempfile::tempdir().unwrap();
    let e = simulate(&SimConfig::new(HELD_OUT_FIRST_SEED, 1.0), tmp.path()).unwrap_err();
    assert!(matches!(e, SimError::HeldOutSeed { .. }));
    assert!(e.to_string().contains("--held-out"), "{e}");
    assert!(
        std::fs::read_dir(tmp.path()).unwrap().next().is_none(),
        "nothing written"
    );
}
