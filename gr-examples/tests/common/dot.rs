//! The pointwise dot-product test of a generated adjoint against forward-mode dual numbers,
//! shared by the tests of DSL kernels.

use gr_core::rng::SplitMix64;
use gr_core::PointKernel;
use num_dual::Dual64;

/// The inputs `(u, d1, d2)` of a kernel at one point.
pub type PointInputs = (Vec<f64>, Vec<f64>, Vec<f64>);

/// `<J v, w> = <v, Jᵀ w>` at each of `points`, with random directions `v` and output
/// cotangents `w`: `J v` by [`Dual64`] through `K::forward`, `Jᵀ w` by `K::adjoint`. Each
/// relative difference must be below `tol`; returns the worst.
pub fn dot_test<K: PointKernel>(
    points: &[PointInputs],
    params: &[f64],
    rng: &mut SplitMix64,
    tol: f64,
) -> f64 {
    let info = K::INFO;
    let (nu, n1, n2, no) = (
        info.inputs.len(),
        info.d1.len(),
        info.d2.len(),
        info.outputs.len(),
    );
    let mut worst = 0.0_f64;
    for (u, d1, d2) in points {
        let mut dir = |n: usize| -> Vec<f64> { (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect() };
        let (vu, v1, v2, w) = (dir(nu), dir(n1), dir(n2), dir(no));
        let dual = |x: &[f64], v: &[f64]| -> Vec<Dual64> {
            x.iter().zip(v).map(|(&a, &b)| Dual64::new(a, b)).collect()
        };
        let mut jv = vec![Dual64::from(0.0); no];
        K::forward(
            &dual(u, &vu),
            &dual(d1, &v1),
            &dual(d2, &v2),
            params,
            &mut jv,
        );
        let lhs: f64 = jv.iter().zip(&w).map(|(o, w)| o.eps * w).sum();
        let (mut out, mut ub, mut b1, mut b2) =
            (vec![0.0; no], vec![0.0; nu], vec![0.0; n1], vec![0.0; n2]);
        K::adjoint(
            u,
            d1,
            d2,
            params,
            &w,
            &vec![0.0; no],
            &mut out,
            &mut ub,
            &mut b1,
            &mut b2,
        );
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(p, q)| p * q).sum::<f64>();
        let rhs = dot(&vu, &ub) + dot(&v1, &b1) + dot(&v2, &b2);
        let err = (lhs - rhs).abs() / lhs.abs().max(rhs.abs());
        worst = worst.max(err);
        assert!(
            err < tol,
            "{}: <Jv, w> = {lhs}, <v, J^T w> = {rhs}",
            info.name
        );
    }
    worst
}
