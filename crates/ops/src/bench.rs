//! conv3d benchmark: prints a table of forward and backward times and GFLOP/s.
//!
//! Shapes (batch 1, 3x3x3, padding 1, stride 1): 32->32 and 64->64 channels at 32^3 and 64^3,
//! the same as `crates/ops/scripts/conv3d_torch_bench.py` for PyTorch. Run in release, e.g.
//! `cargo bench -p egovox-ops --bench conv3d`. Backward = dX, dW and dBias; the `dX` and `dW`
//! columns time the two gradients alone (on plain slices, without the tensor wrapping), `fwd+bwd`
//! one forward and one backward run back to back (what a training step pays per convolution). The
//! PyTorch script prints the same columns: its backward runs repeatedly on one retained graph.

use std::time::Instant;

use candle_core::{Device, Result, Tensor};

use super::conv3d::{ConvGeom, backward_input_item, backward_weight_item};
use super::{Conv3dConfig, conv3d, conv3d_backward};

/// `(c_in, c_out, side)` rows of the table.
pub const BENCH_SHAPES: [(usize, usize, usize); 4] =
    [(32, 32, 32), (32, 32, 64), (64, 64, 32), (64, 64, 64)];

/// One row of the benchmark.
#[derive(Clone, Debug)]
pub struct BenchRow {
    pub c_in: usize,
    pub c_out: usize,
    pub side: usize,
    pub forward_ms: f64,
    pub backward_ms: f64,
    /// One forward and one backward back to back.
    pub step_ms: f64,
    /// The input gradient alone.
    pub dx_ms: f64,
    /// The weight gradient alone.
    pub dw_ms: f64,
}

impl BenchRow {
    fn flops(&self) -> f64 {
        2.0 * (self.c_in * self.c_out * 27) as f64 * (self.side as f64).powi(3)
    }
    /// Forward GFLOP/s (2 * C_out * C_in * 27 per output voxel).
    pub fn forward_gflops(&self) -> f64 {
        self.flops() / self.forward_ms / 1e6
    }
    /// Backward GFLOP/s (twice the forward FLOPs: dX and dW).
    pub fn backward_gflops(&self) -> f64 {
        2.0 * self.flops() / self.backward_ms / 1e6
    }
}

fn best_ms(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?; // warm-up: page faults of the first allocation, rayon start-up
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t0 = Instant::now();
        f()?;
        best = best.min(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok(best)
}

/// Runs the benchmark (best of `reps` after one warm-up) and returns the rows.
pub fn run_conv3d_bench(reps: usize) -> Result<Vec<BenchRow>> {
    let dev = Device::Cpu;
    let cfg = Conv3dConfig::new(1, 1);
    let mut rows = Vec::new();
    for (c_in, c_out, side) in BENCH_SHAPES {
        let x = Tensor::randn(0f32, 1.0, (1, c_in, side, side, side), &dev)?;
        let w = (Tensor::randn(0f32, 1.0, (c_out, c_in, 3, 3, 3), &dev)?
            / (27.0 * c_in as f64).sqrt())?;
        let b = Tensor::randn(0f32, 1.0, c_out, &dev)?;
        let dy = Tensor::randn(0f32, 1.0, (1, c_out, side, side, side), &dev)?;
        let forward_ms = best_ms(reps, || conv3d(&x, &w, Some(&b), cfg).map(|_| ()))?;
        let backward_ms = best_ms(reps, || conv3d_backward(&x, &w, &dy, cfg).map(|_| ()))?;
        let step_ms = best_ms(reps, || {
            conv3d(&x, &w, Some(&b), cfg)?;
            conv3d_backward(&x, &w, &dy, cfg).map(|_| ())
        })?;
        let g = ConvGeom::new(c_in, [side; 3], c_out, [3; 3], cfg)?;
        let (xs, ws, dys) = (
            x.flatten_all()?.to_vec1::<f32>()?,
            w.flatten_all()?.to_vec1::<f32>()?,
            dy.flatten_all()?.to_vec1::<f32>()?,
        );
        let mut dx = vec![0f32; xs.len()];
        let dx_ms = best_ms(reps, || {
            backward_input_item(&g, &dys, &ws, &mut dx);
            Ok(())
        })?;
        let mut dw = vec![0f32; ws.len()];
        let dw_ms = best_ms(reps, || {
            backward_weight_item(&g, &xs, &dys, &mut dw);
            Ok(())
        })?;
        rows.push(BenchRow {
            c_in,
            c_out,
            side,
            forward_ms,
            backward_ms,
            step_ms,
            dx_ms,
            dw_ms,
        });
    }
    Ok(rows)
}

/// Formats rows as the table printed by [`print_conv3d_bench`].
pub fn format_table(rows: &[BenchRow]) -> String {
    let mut s = format!(
        "{:<22} {:>9} {:>12} {:>9} {:>12} {:>12} {:>8} {:>8}\n",
        "shape", "fwd ms", "fwd GFLOP/s", "bwd ms", "bwd GFLOP/s", "fwd+bwd ms", "dX ms", "dW ms"
    );
    for r in rows {
        let name = format!("{}->{} @ {}^3", r.c_in, r.c_out, r.side);
        s += &format!(
            "{:<22} {:>9.1} {:>12.1} {:>9.1} {:>12.1} {:>12.1} {:>8.1} {:>8.1}\n",
            name,
            r.forward_ms,
            r.forward_gflops(),
            r.backward_ms,
            r.backward_gflops(),
            r.step_ms,
            r.dx_ms,
            r.dw_ms
        );
    }
    s
}

/// Runs the benchmark and prints the table to stdout.
pub fn print_conv3d_bench(reps: usize) -> Result<()> {
    let rows = run_conv3d_bench(reps)?;
    println!(
        "egovox conv3d, {} rayon threads",
        rayon::current_num_threads()
    );
    print!("{}", format_table(&rows));
    Ok(())
}
