//! Prints the scene benchmark table; with a directory argument also writes the inputs and
//! timings for `crates/scene/scripts/scene_bench_ref.py` there.
//!
//! `cargo run --release -p egovox-scene --example scene_bench -- [OUT_DIR]`

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let results = match egovox_scene::bench::run_benchmarks() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("benchmark failed: {e}");
            return ExitCode::FAILURE;
        }
    };
    print!("{}", egovox_scene::bench::format_table(&results));
    if let Some(dir) = std::env::args_os().nth(1).map(PathBuf::from) {
        if let Err(e) = egovox_scene::bench::write_reference_inputs(&dir, &results) {
            eprintln!("cannot write reference inputs: {e}");
            return ExitCode::FAILURE;
        }
        println!("reference inputs written to {}", dir.display());
    }
    ExitCode::SUCCESS
}
