//! ASE `ase_scene_language.txt` (the SceneScript commands that give the GT boxes), with an
//! optional `object_instances_to_classes.json` after a NUL byte.
//!
//! Checked beyond "no panic": every box that comes back passes the box validation the nodes
//! apply (`OrientedBox::to_obb`), since the importer writes them as `gt/obbs`.

#![no_main]

use std::collections::BTreeMap;

use egovox_fuzz::{scratch_subdir, split_parts, write_file};
use egovox_aria::Diagnostics;
use egovox_import::fuzzing;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = scratch_subdir("ase");
    let parts = split_parts(data, 2);
    let mut diag = Diagnostics::new(false);
    let classes = match parts.get(1) {
        Some(json) => {
            let p = write_file(&dir, "object_instances_to_classes.json", json);
            fuzzing::ase_instance_classes(&p, &mut diag).unwrap_or_default()
        }
        None => BTreeMap::new(),
    };
    let path = write_file(&dir, "ase_scene_language.txt", parts[0]);
    if let Ok(boxes) = fuzzing::ase_scene_language(&path, &classes, &mut diag) {
        for b in &boxes {
            assert!(b.to_obb().is_ok(), "invalid scene language box {b:?}");
        }
    }
});
