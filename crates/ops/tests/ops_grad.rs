//! Gradients of the public 3D / sampling operators through candle's autograd, checked against
//! central finite differences of an independent f64 loss, on a small composite graph:
//! `loss = sum(g * avg_pool(max_pool(upsample(conv3d_relu(x)))))` and the bilinear sampler.

use candle_core::{Device, Tensor, Var};
use egovox_ops::{
    Conv3dConfig, Pool3dConfig, avg_pool3d, bilinear_sample_2d, channel_affine, conv3d_relu,
    max_pool3d, upsample_trilinear3d_x2,
};

fn pseudo(shape: &[usize], seed: u64) -> Tensor {
    let n: usize = shape.iter().product();
    let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let v: Vec<f32> = (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).expect("tensor")
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    t.flatten_all().and_then(|t| t.to_vec1()).expect("vec")
}

/// Largest |analytic - numeric| / max(1, |numeric|) over every element of `x`.
fn fd_error(x: &Tensor, analytic: &Tensor, eps: f32, loss: &dyn Fn(&Tensor) -> f64) -> f64 {
    let xv = to_vec(x);
    let av = to_vec(analytic);
    let mut worst = 0f64;
    for i in 0..xv.len() {
        let mut p = xv.clone();
        p[i] = xv[i] + eps;
        let lp = loss(&Tensor::from_vec(p.clone(), x.shape(), x.device()).expect("t"));
        p[i] = xv[i] - eps;
        let lm = loss(&Tensor::from_vec(p, x.shape(), x.device()).expect("t"));
        let num = (lp - lm) / (2.0 * eps as f64);
        worst = worst.max((num - av[i] as f64).abs() / num.abs().max(1.0));
    }
    worst
}

fn weighted_sum(t: &Tensor, g: &Tensor) -> f64 {
    to_vec(t)
        .iter()
        .zip(to_vec(g))
        .map(|(a, b)| *a as f64 * b as f64)
        .sum()
}

#[test]
fn composite_3d_graph_gradients() {
    let x = Var::from_tensor(&pseudo(&[1, 2, 3, 4, 3], 1)).expect("var");
    let w = Var::from_tensor(&pseudo(&[3, 2, 3, 3, 3], 2)).expect("var");
    let b = Var::from_tensor(&pseudo(&[3], 3)).expect("var");
    let alpha = Var::from_tensor(&pseudo(&[3], 4)).expect("var");
    let beta = Var::from_tensor(&pseudo(&[3], 5)).expect("var");
    let graph = |x: &Tensor, w: &Tensor, b: &Tensor, a: &Tensor, be: &Tensor| -> Tensor {
        let y = conv3d_relu(x, w, Some(b), Conv3dConfig::new(1, 1)).expect("conv");
        let y = channel_affine(&y, a, be).expect("affine");
        let y = upsample_trilinear3d_x2(&y, true).expect("upsample");
        let y = max_pool3d(&y, Pool3dConfig::new(3, 2, 1)).expect("max pool");
        avg_pool3d(&y, Pool3dConfig::new(2, 1, 1)).expect("avg pool")
    };
    let (xt, wt, bt, at, bet) = (
        x.as_tensor(),
        w.as_tensor(),
        b.as_tensor(),
        alpha.as_tensor(),
        beta.as_tensor(),
    );
    let y = graph(xt, wt, bt, at, bet);
    let g = pseudo(y.dims(), 6);
    let grads = (&y * &g)
        .and_then(|t| t.sum_all())
        .and_then(|t| t.backward())
        .expect("backward");
    // piecewise-linear graph (ReLU, max): a small step that crosses no kink for these inputs
    let eps = 1e-3;
    let checks = [
        (
            "x",
            fd_error(xt, grads.get(xt).expect("dx"), eps, &|p| {
                weighted_sum(&graph(p, wt, bt, at, bet), &g)
            }),
        ),
        (
            "w",
            fd_error(wt, grads.get(wt).expect("dw"), eps, &|p| {
                weighted_sum(&graph(xt, p, bt, at, bet), &g)
            }),
        ),
        (
            "b",
            fd_error(bt, grads.get(bt).expect("db"), eps, &|p| {
                weighted_sum(&graph(xt, wt, p, at, bet), &g)
            }),
        ),
        (
            "alpha",
            fd_error(at, grads.get(at).expect("da"), eps, &|p| {
                weighted_sum(&graph(xt, wt, bt, p, bet), &g)
            }),
        ),
        (
            "beta",
            fd_error(bet, grads.get(bet).expect("dbeta"), eps, &|p| {
                weighted_sum(&graph(xt, wt, bt, at, p), &g)
            }),
        ),
    ];
    for (name, err) in checks {
        assert!(err < 5e-3, "d loss / d {name}: relative error {err}");
    }
}

#[test]
fn bilinear_sampler_gradients() {
    let feat = Var::from_tensor(&pseudo(&[1, 3, 5, 6], 11)).expect("var");
    // coordinates inside the map, away from pixel lines
    let c: Vec<f32> = to_vec(&pseudo(&[1, 7, 2], 12))
        .chunks(2)
        .flat_map(|p| [2.5 + 2.2 * p[0], 2.0 + 1.8 * p[1]])
        .collect();
    let coords =
        Var::from_tensor(&Tensor::from_vec(c, (1, 7, 2), &Device::Cpu).expect("t")).expect("var");
    let y = bilinear_sample_2d(&feat, &coords).expect("sample");
    let g = pseudo(y.dims(), 13);
    let grads = (&y * &g)
        .and_then(|t| t.sum_all())
        .and_then(|t| t.backward())
        .expect("backward");
    let (ft, ct) = (feat.as_tensor(), coords.as_tensor());
    let ef = fd_error(ft, grads.get(ft).expect("dfeat"), 1e-2, &|p| {
        weighted_sum(&bilinear_sample_2d(p, ct).expect("sample"), &g)
    });
    let ec = fd_error(ct, grads.get(ct).expect("dcoords"), 1e-3, &|p| {
        weighted_sum(&bilinear_sample_2d(ft, p).expect("sample"), &g)
    });
    assert!(ef < 1e-4, "feature gradient error {ef}");
    assert!(ec < 5e-3, "coordinate gradient error {ec}");
}
