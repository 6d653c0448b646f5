//! Simulates one scene and prints the frame rate: `cargo run --release -p egovox-sim --example
//! sim_bench -- SEED SECONDS OUT_DIR [THREADS]`. Also writes OUT_DIR/top_down.png.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).map_or(Ok(0), |s| s.parse())?;
    let seconds: f64 = args.get(2).map_or(Ok(10.0), |s| s.parse())?;
    let out = PathBuf::from(args.get(3).map_or("/tmp/egovox_sim_bench", String::as_str));
    let mut cfg = egovox_sim::SimConfig::new(seed, seconds);
    if let Some(t) = args.get(4) {
        cfg.threads = t.parse()?;
    }
    let r = egovox_sim::simulate(&cfg, &out)?;
    egovox_sim::render_top_down(&out, &out.join("top_down.png"))?;
    println!(
        "seed {seed}: {} rooms, {} objects, {} frames, {} points; frame loop {:.2} s = {:.1} frames/s ({} threads), total {:.2} s",
        r.scene.rooms.len(),
        r.scene.objects.len(),
        r.poses.len(),
        r.points.len(),
        r.frame_loop_seconds,
        r.frames_per_second(),
        cfg.threads,
        r.total_seconds
    );
    Ok(())
}
