//! Built-ins of the DSL: `tanh` (value, `diff` and adjoint), the physical metric `gamma_ij` =
//! h_ij / χ and its inverse `gamma^ij` = χ h^ij, and parameter defaults.

use gr_core::rng::SplitMix64;
use gr_core::PointKernel;

#[path = "common/dot.rs"]
mod dot;

gr_core::constraint! {
    /// `tanh` and the physical metric of a conformal decomposition.
    pub struct Builtins;
    order 4;
    fields { chi (conformal_factor), h_ij (symmetric, metric), a }
    params { p = -2/3, q }
    T = tanh(p a) + q;
    Dt = diff(tanh(a^2), a);
    Trace = gamma_ij gamma^ij;
    Down_ij = gamma_ij;
    Up^ij = gamma^ij;
    // h moves indices: γ^kl lowered with h is χ h_ij, not γ_ij.
    Mixed_ij = h_ik h_jl gamma^kl;
}

/// Inputs at a random point: χ in [0.5, 2), h_ij a random symmetric positive-definite
/// matrix (the identity plus a small perturbation), a in [-2, 2).
fn random_point(rng: &mut SplitMix64) -> dot::PointInputs {
    let info = Builtins::INFO;
    let mut u = vec![rng.uniform(0.5, 2.0)];
    for (i, j) in [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)] {
        u.push(f64::from(u8::from(i == j)) + rng.uniform(-0.2, 0.2));
    }
    u.push(rng.uniform(-2.0, 2.0));
    let d1 = (0..info.d1.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    let d2 = (0..info.d2.len()).map(|_| rng.uniform(-1.0, 1.0)).collect();
    (u, d1, d2)
}

/// The symmetric 3 × 3 matrix of the 6 stored components 11, 12, 13, 22, 23, 33.
fn matrix(c: &[f64]) -> [[f64; 3]; 3] {
    [[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]]
}

fn inverse(m: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let c = |a: usize, b: usize| {
        let (a1, a2, b1, b2) = ((a + 1) % 3, (a + 2) % 3, (b + 1) % 3, (b + 2) % 3);
        m[b1][a1] * m[b2][a2] - m[b1][a2] * m[b2][a1]
    };
    let det: f64 = (0..3).map(|k| m[0][k] * c(k, 0)).sum();
    std::array::from_fn(|i| std::array::from_fn(|j| c(i, j) / det))
}

#[test]
fn parameter_defaults_are_the_declared_values() {
    assert_eq!(Builtins::INFO.params, ["p", "q"]);
    assert_eq!(Builtins::INFO.param_defaults, [-2.0 / 3.0, 0.0]);
}

#[test]
fn tanh_and_the_physical_metric_match_their_closed_forms() {
    let info = Builtins::INFO;
    let mut rng = SplitMix64(0x7A4);
    let (p, q) = (-2.0 / 3.0, 0.25);
    for _ in 0..100 {
        let (u, d1, d2) = random_point(&mut rng);
        let mut out = vec![0.0; info.outputs.len()];
        Builtins::forward(&u, &d1, &d2, &[p, q], &mut out);
        let (chi, h, a) = (u[0], matrix(&u[1..7]), u[7]);
        let hinv = inverse(h);
        let t2 = (a * a).tanh();
        let mut want = vec![(p * a).tanh() + q, 2.0 * a * (1.0 - t2 * t2), 3.0];
        want.extend((0..9).map(|k| h[k / 3][k % 3] / chi));
        want.extend((0..9).map(|k| chi * hinv[k / 3][k % 3]));
        want.extend((0..9).map(|k| chi * h[k / 3][k % 3]));
        assert_eq!(out.len(), want.len());
        for (k, (o, w)) in out.iter().zip(&want).enumerate() {
            assert!(
                (o - w).abs() <= 1e-12 * w.abs().max(1.0),
                "{}: {o} vs {w}",
                info.outputs[k]
            );
        }
    }
}

#[test]
fn adjoint_of_tanh_and_the_physical_metric_agrees_with_dual_numbers() {
    let mut rng = SplitMix64(0x7A5);
    let points: Vec<dot::PointInputs> = (0..50).map(|_| random_point(&mut rng)).collect();
    let worst = dot::dot_test::<Builtins>(&points, &[-0.4, 0.3], &mut rng, 1e-12);
    println!("built-ins kernel: dot-product test, max relative error {worst:e}");
}
