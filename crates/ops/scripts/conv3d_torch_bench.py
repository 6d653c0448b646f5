#!/usr/bin/env python3
"""PyTorch CPU conv3d timings on the shapes of `egovox_ops::bench` (3x3x3, padding 1, stride 1,
batch 1, float32), so the two tables can be compared row by row.

Usage: python3 crates/ops/scripts/conv3d_torch_bench.py [--threads N] [--reps R]
Forward = conv3d(x, w, b) under no_grad; backward = grad of sum(y * g) w.r.t. x, w and b (one
autograd call on a graph built once and retained), like the Rust bench; `fwd+bwd` = a forward under
autograd and its backward, as one training step pays them. GFLOP/s counts 2 * C_out * C_in * 27 *
D*H*W per forward pass and twice that per backward pass.
"""
import argparse
import time

import torch
import torch.nn.functional as F

SHAPES = [(32, 32, 32), (32, 32, 64), (64, 64, 32), (64, 64, 64)]  # (c_in, c_out, side)


def best_of(fn, reps):
    fn()  # warm-up (oneDNN primitive creation)
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, mkldnn {torch.backends.mkldnn.is_available()}")
    print(f"{'shape':<22} {'fwd ms':>9} {'fwd GFLOP/s':>12} {'bwd ms':>9} {'bwd GFLOP/s':>12} {'fwd+bwd ms':>12}")
    g = torch.Generator().manual_seed(0)
    for c_in, c_out, n in SHAPES:
        x = torch.randn(1, c_in, n, n, n, generator=g)
        w = torch.randn(c_out, c_in, 3, 3, 3, generator=g) * (1.0 / (27 * c_in) ** 0.5)
        b = torch.randn(c_out, generator=g)
        flops = 2.0 * c_out * c_in * 27 * n**3
        with torch.no_grad():
            t_fwd = best_of(lambda: F.conv3d(x, w, b, stride=1, padding=1), args.reps)
        xg = x.clone().requires_grad_(True)
        wg = w.clone().requires_grad_(True)
        bg = b.clone().requires_grad_(True)
        gy = torch.randn(1, c_out, n, n, n, generator=g)

        def step():
            y = F.conv3d(xg, wg, bg, stride=1, padding=1)
            torch.autograd.grad(y, (xg, wg, bg), gy)

        t_step = best_of(step, args.reps)
        # The backward alone: one graph, its backward run repeatedly.
        y = F.conv3d(xg, wg, bg, stride=1, padding=1)
        t_bwd = best_of(lambda: torch.autograd.grad(y, (xg, wg, bg), gy, retain_graph=True), args.reps)
        del y
        name = f"{c_in}->{c_out} @ {n}^3"
        print(
            f"{name:<22} {t_fwd * 1e3:>9.1f} {flops / t_fwd / 1e9:>12.1f} "
            f"{t_bwd * 1e3:>9.1f} {2 * flops / t_bwd / 1e9:>12.1f} {t_step * 1e3:>12.1f}"
        )


if __name__ == "__main__":
    main()
