//! User functions (`fn f(x) = ...;`) and `diff(expr, x)` of the DSL: every output of a small
//! kernel against its closed form written by hand, and the generated adjoint of those outputs
//! (which differentiates the derivatives again) against forward-mode dual numbers.

use gr_core::rng::SplitMix64;
use gr_core::PointKernel;

#[path = "common/dot.rs"]
mod dot;

gr_core::constraint! {
    /// Functions and derivatives of two positive scalar fields `a`, `b` with a parameter `p`.
    pub struct Functions;
    order 4;
    fields { a, b }
    params { p }
    fn sq(t) = t^2;
    fn f(s, t) = exp(s t) + ln(s) sqrt(t) + p s^3;
    fn dfds(s, t) = diff(f(s, t), s);
    fn inner(x) = x p;
    // The argument `p` shadows the parameter in this body only, not in `inner`'s.
    fn outer(p) = inner(2) + p;
    let X = a b;
    F = sq(a) + f(a, b);
    Fs = dfds(a, b);
    Ft = diff(f(a, b), b);
    Fss = diff(dfds(a, b), a);
    Fsss = diff(diff(diff(f(a, b), a), a), a);
    Fp = diff(f(a, b), p);
    // Only the written X varies: a is held fixed although X is computed from it.
    GX = diff(X^2 + a X, X);
    Kinks = diff(abs(a - b) + max(a, b) + min(a, b), a);
    Shadow = outer(a);
    Dinner = diff(inner(a), p);
    Dinner2 = diff(outer(a), a);
    // A tensor expression; the derivative d_i b is held fixed.
    T_i = diff(a^2 d_i b + d_i a, a);
    Zero = diff(a^2 + sq(b), p);
}

fn closed_form(u: &[f64], d1b: [f64; 3], p: f64) -> Vec<f64> {
    let (a, b) = (u[0], u[1]);
    let e = (a * b).exp();
    let x = a * b;
    let mut v = vec![
        a * a + e + a.ln() * b.sqrt() + p * a.powi(3),
        b * e + b.sqrt() / a + 3.0 * p * a * a,
        a * e + a.ln() / (2.0 * b.sqrt()),
        b * b * e - b.sqrt() / (a * a) + 6.0 * p * a,
        b.powi(3) * e + 2.0 * b.sqrt() / a.powi(3) + 6.0 * p,
        a.powi(3),
        2.0 * x + a,
        (a - b).signum() + 1.0,
        2.0 * p + a,
        a,
        1.0,
    ];
    v.extend(d1b.map(|d| 2.0 * a * d));
    v.push(0.0);
    v
}

/// Kernel inputs at a random point: a, b in [0.5, 2), derivatives in [-1, 1).
fn random_point(rng: &mut SplitMix64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let info = Functions::INFO;
    let u = vec![rng.uniform(0.5, 2.0), rng.uniform(0.5, 2.0)];
    let d1 = (0..info.d1.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let d2 = (0..info.d2.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    (u, d1, d2)
}

/// d_i b from the kernel's first-derivative slots.
fn d1_of_b(d1: &[f64]) -> [f64; 3] {
    let mut g = [f64::NAN; 3];
    for (s, slot) in Functions::INFO.d1.iter().enumerate() {
        if Functions::INFO.inputs[slot.input] == "b" {
            g[slot.axis] = d1[s];
        }
    }
    g
}

#[test]
fn functions_and_derivatives_match_their_closed_forms() {
    let info = Functions::INFO;
    assert_eq!(
        info.outputs,
        [
            "F", "Fs", "Ft", "Fss", "Fsss", "Fp", "GX", "Kinks", "Shadow", "Dinner", "Dinner2",
            "T1", "T2", "T3", "Zero"
        ]
    );
    let mut rng = SplitMix64(0xD1FF);
    let p = 0.7;
    let mut worst = 0.0_f64;
    for _ in 0..200 {
        let (u, d1, d2) = random_point(&mut rng);
        let mut out = vec![0.0; info.outputs.len()];
        Functions::forward(&u, &d1, &d2, &[p], &mut out);
        let want = closed_form(&u, d1_of_b(&d1), p);
        for (k, (o, w)) in out.iter().zip(&want).enumerate() {
            let err = (o - w).abs() / w.abs().max(1.0);
            worst = worst.max(err);
            assert!(
                err < 1e-13,
                "{} at a = {}, b = {}: {o} vs {w}",
                info.outputs[k],
                u[0],
                u[1]
            );
        }
    }
    println!("fn/diff outputs vs closed forms: max relative error {worst:e}");
}

#[test]
fn adjoint_of_the_derivatives_agrees_with_dual_numbers() {
    let mut rng = SplitMix64(0xAD1);
    let points: Vec<dot::PointInputs> = (0..50).map(|_| random_point(&mut rng)).collect();
    let worst = dot::dot_test::<Functions>(&points, &[0.7], &mut rng, 1e-13);
    println!("fn/diff kernel: dot-product test, max relative error {worst:e}");
}
