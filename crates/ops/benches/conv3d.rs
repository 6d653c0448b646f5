//! Prints the conv3d benchmark table (see `egovox_ops::bench`).
//! Usage: `cargo bench -p egovox-ops --bench conv3d -- [reps]` (cargo adds `--bench`, ignored).

fn main() -> anyhow::Result<()> {
    let reps = std::env::args()
        .skip(1)
        .find_map(|a| a.parse::<usize>().ok())
        .unwrap_or(3);
    egovox_ops::bench::print_conv3d_bench(reps)?;
    Ok(())
}
