//! Forward mode through num-dual: the generated pointwise kernels run on `Dual64`, and their
//! directional derivatives agree with central finite differences and with the generated
//! reverse-mode adjoints.

use std::path::PathBuf;

use gr::core::ccz4::{Ccz4Evolved, Ccz4Metric};
use gr::core::rng::SplitMix64;
use gr::core::{grtl, PointKernel, Stencil};
use num_dual::Dual64;

/// Inputs of kernel `K` at full-box point `p` of box 0 of the random state (stencils applied
/// by hand from the stencil taps).
fn point_inputs<K: PointKernel>(p: [usize; 3]) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/random_state/random_state.dat");
    let b = grtl::read(&path, 16).unwrap();
    let dx = 1.0 / 16.0;
    let info = K::INFO;
    let var = |i: usize| b.var_index(info.inputs[i]).unwrap();
    let apply = |st: &Stencil, v: usize| -> f64 {
        st.taps()
            .iter()
            .map(|(o, w)| {
                let q = [0, 1, 2].map(|a| (p[a] as i32 + o[a]) as usize);
                w * b.data[[0, v, q[0], q[1], q[2]]]
            })
            .sum::<f64>()
            * st.scale()
    };
    let u = (0..info.inputs.len())
        .map(|i| b.data[[0, var(i), p[0], p[1], p[2]]])
        .collect();
    let d1 = info
        .d1
        .iter()
        .map(|s| apply(&Stencil::of_d1(info.order, s, dx).unwrap(), var(s.input)))
        .collect();
    let d2 = info
        .d2
        .iter()
        .map(|s| apply(&Stencil::of_d2(info.order, s, dx).unwrap(), var(s.input)))
        .collect();
    (u, d1, d2)
}

/// Deterministic pseudo-random numbers in [-1, 1).
fn noise(seed: u64, n: usize) -> Vec<f64> {
    let mut r = SplitMix64(seed);
    (0..n).map(|_| r.uniform(-1.0, 1.0)).collect()
}

fn eval<K: PointKernel>(u: &[f64], d1: &[f64], d2: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; K::INFO.outputs.len()];
    K::forward(u, d1, d2, &[0.0], &mut out);
    out
}

/// Scales a direction so every input moves by a fraction of its own size.
fn direction(x: &[f64], seed: u64) -> Vec<f64> {
    noise(seed, x.len())
        .iter()
        .zip(x)
        .map(|(r, v)| r * (0.1 + v.abs()))
        .collect()
}

fn check_kernel<K: PointKernel>() {
    for (k, p) in [[5usize, 7, 9], [2, 2, 13], [13, 8, 2]]
        .into_iter()
        .enumerate()
    {
        let (u, d1, d2) = point_inputs::<K>(p);
        let (vu, v1, v2) = (
            direction(&u, 10 + k as u64),
            direction(&d1, 20 + k as u64),
            direction(&d2, 30 + k as u64),
        );
        let dual = |x: &[f64], v: &[f64]| -> Vec<Dual64> {
            x.iter().zip(v).map(|(&a, &b)| Dual64::new(a, b)).collect()
        };
        let mut out = vec![Dual64::from(0.0); K::INFO.outputs.len()];
        K::forward(
            &dual(&u, &vu),
            &dual(&d1, &v1),
            &dual(&d2, &v2),
            &[0.0],
            &mut out,
        );

        // Central finite differences along the same direction.
        let h = 1e-6;
        let shift = |x: &[f64], v: &[f64], s: f64| -> Vec<f64> {
            x.iter().zip(v).map(|(a, b)| a + s * b).collect()
        };
        let fp = eval::<K>(&shift(&u, &vu, h), &shift(&d1, &v1, h), &shift(&d2, &v2, h));
        let fm = eval::<K>(
            &shift(&u, &vu, -h),
            &shift(&d1, &v1, -h),
            &shift(&d2, &v2, -h),
        );
        let scale = out.iter().map(|o| o.eps.abs()).fold(0.0, f64::max);
        for (o, (a, b)) in out.iter().zip(fp.iter().zip(&fm)) {
            let fd = (a - b) / (2.0 * h);
            assert!(
                (o.eps - fd).abs() <= 1e-6 * scale,
                "{}: dual {} vs FD {fd}",
                K::INFO.name,
                o.eps
            );
        }

        // Reverse mode: <grad, v> = directional derivative of Σ w_k o_k + ½ Σ c_k o_k² for a
        // random output cotangent w and random output weights c (the cotangent of o_k is
        // w_k + c_k o_k).
        let w = noise(40 + k as u64, out.len());
        let c = noise(50 + k as u64, out.len());
        let (mut gu, mut g1, mut g2) =
            (vec![0.0; u.len()], vec![0.0; d1.len()], vec![0.0; d2.len()]);
        let mut values = vec![0.0; out.len()];
        K::adjoint(
            &u,
            &d1,
            &d2,
            &[0.0],
            &w,
            &c,
            &mut values,
            &mut gu,
            &mut g1,
            &mut g2,
        );
        // The same DAG, emitted with other multiply-add fusions: equal to rounding.
        let big = out.iter().map(|o| o.re.abs()).fold(0.0, f64::max);
        for (v, o) in values.iter().zip(&out) {
            assert!(
                (v - o.re).abs() <= 1e-13 * big,
                "{}: adjoint's output {v} vs forward {}",
                K::INFO.name,
                o.re
            );
        }
        let seed: Vec<f64> = (0..out.len()).map(|k| w[k] + c[k] * out[k].re).collect();
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let lhs = dot(&seed, &out.iter().map(|o| o.eps).collect::<Vec<_>>());
        let rhs = dot(&gu, &vu) + dot(&g1, &v1) + dot(&g2, &v2);
        assert!(
            ((lhs - rhs) / rhs).abs() < 1e-12,
            "{}: <w, J v> = {lhs} vs <J^T w, v> = {rhs}",
            K::INFO.name
        );
    }
}

#[test]
fn metric_ricci_kernel_duals_agree_with_finite_differences_and_adjoint() {
    check_kernel::<Ccz4Metric>();
}

#[test]
fn evolved_ricci_kernel_duals_agree_with_finite_differences_and_adjoint() {
    check_kernel::<Ccz4Evolved>();
}
