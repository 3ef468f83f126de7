//! Helpers shared by the integration tests.
#![allow(dead_code)]

use gr_core::rng::SplitMix64;
use ndarray::{ArrayD, IxDyn};

/// An array of `shape` with entries uniform in [-1, 1) from `seed`.
pub fn random(shape: &[usize], seed: u64) -> ArrayD<f64> {
    let mut r = SplitMix64(seed);
    ArrayD::from_shape_simple_fn(IxDyn(shape), || r.uniform(-1.0, 1.0))
}

/// The largest |a - b| over `max |b|` (0 if both vanish).
pub fn rel_err(a: &ArrayD<f64>, b: &ArrayD<f64>) -> f64 {
    assert_eq!(a.shape(), b.shape(), "shapes differ");
    let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let err = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    if scale == 0.0 {
        err
    } else {
        err / scale
    }
}

/// Central finite differences of `f` at `x` along every coordinate (step `h`), compared
/// with `grad`: returns the largest error relative to `max |grad|`.
pub fn fd_check(
    mut f: impl FnMut(&ArrayD<f64>) -> f64,
    x: &ArrayD<f64>,
    grad: &ArrayD<f64>,
    h: f64,
) -> f64 {
    let mut fd = ArrayD::zeros(x.raw_dim());
    let mut xp = x.clone();
    for i in 0..x.len() {
        let orig = xp.as_slice().unwrap()[i];
        xp.as_slice_mut().unwrap()[i] = orig + h;
        let fp = f(&xp);
        xp.as_slice_mut().unwrap()[i] = orig - h;
        let fm = f(&xp);
        xp.as_slice_mut().unwrap()[i] = orig;
        fd.as_slice_mut().unwrap()[i] = (fp - fm) / (2.0 * h);
    }
    rel_err(grad, &fd)
}
