//! The scalar field's CCZ4 right-hand side (GRTeclyn's `MatterCCZ4RHS<ScalarField>`), written
//! outside gr-core with `gr_core::ccz4_rhs!`: without the field it is the vacuum right-hand
//! side bit for bit; on flat data with polynomial fields (where every stencil is exact) its
//! matter terms and the field's equations equal the formulas evaluated here by hand; and its
//! adjoint passes central finite differences.

use gr_core::ccz4_rhs::{BssnRhs, Ccz4Rhs, Formulation};
use gr_core::rng::SplitMix64 as Rng;
use gr_core::{cpu, Boxes, PointKernel};
use gr_examples::scalar_field::{ScalarFieldBssnRhs, ScalarFieldRhs};
use ndarray::s;
use std::f64::consts::PI;

#[path = "common/fd.rs"]
mod fd;
#[path = "common/field.rs"]
mod field;
use field::random_state;

const DX: f64 = 1.0 / 16.0;

/// `ccz4` (25 variables) with the field variables φ = `phi(x)`, Π = `pi(x)` added, `x` the
/// position in box `b` shifted by `b` along every axis.
fn with_field(ccz4: &Boxes, phi: impl Fn([f64; 3]) -> f64, pi: impl Fn([f64; 3]) -> f64) -> Boxes {
    field::with_field(ccz4, DX, |b, v, x| {
        let x = x.map(|c| c + b as f64);
        if v == 0 {
            phi(x)
        } else {
            pi(x)
        }
    })
}

/// The vacuum parameters of `K` followed by G and m.
fn params<K: PointKernel>(g: f64, m: f64) -> Vec<f64> {
    let mut p = K::INFO.param_defaults.to_vec();
    let n = p.len();
    p[n - 2] = g;
    p[n - 1] = m;
    p
}

#[test]
fn without_the_field_it_is_the_vacuum_rhs() {
    let state = with_field(&random_state(), |_| 0.0, |_| 0.0);
    for (f, matter, vacuum) in [
        (
            Formulation::Ccz4,
            cpu::forward::<ScalarFieldRhs>(&state, DX, &params::<ScalarFieldRhs>(1.0, 0.7)),
            cpu::forward::<Ccz4Rhs>(&state, DX, Ccz4Rhs::INFO.param_defaults),
        ),
        (
            Formulation::Bssn,
            cpu::forward::<ScalarFieldBssnRhs>(&state, DX, &params::<ScalarFieldBssnRhs>(1.0, 0.7)),
            cpu::forward::<BssnRhs>(&state, DX, BssnRhs::INFO.param_defaults),
        ),
    ] {
        let (matter, vacuum) = (matter.unwrap(), vacuum.unwrap());
        assert_eq!(matter.shape()[1], 27);
        assert_eq!(
            matter.slice(s![.., ..25, .., .., ..]),
            vacuum,
            "{f:?}: the CCZ4 part"
        );
        assert!(matter
            .slice(s![.., 25.., .., .., ..])
            .iter()
            .all(|&v| v == 0.0));
    }
}

/// Flat conformal data (χ = 1, h = δ, Ã = Θ = Γ̂ = B = 0), K = 0.3, a linear lapse, a constant
/// shift, φ quadratic and Π linear: every stencil is exact, so the differences of the matter
/// right-hand side from the vacuum one are the matter terms, computed here from the formulas.
#[test]
fn matter_terms_and_field_equations_on_polynomial_data() {
    let (g, m) = (0.9, 0.7);
    let k0 = 0.3;
    let lapse = |x: [f64; 3]| 1.0 + 0.1 * x[0] - 0.05 * x[1] + 0.02 * x[2];
    let grad_lapse = [0.1, -0.05, 0.02];
    let beta = [0.2, -0.3, 0.1];
    let phi = |x: [f64; 3]| 0.3 + 0.2 * x[0] - 0.1 * x[1] * x[1] + 0.15 * x[0] * x[2];
    let grad_phi = |x: [f64; 3]| [0.2 + 0.15 * x[2], -0.2 * x[1], 0.15 * x[0]];
    let lap_phi = -0.2;
    let pi = |x: [f64; 3]| 0.4 - 0.3 * x[1] + 0.2 * x[2];
    let grad_pi = [0.0, -0.3, 0.2];

    let n = 16;
    let mut base = Boxes::zeros_ccz4(1, n);
    for (name, value) in [
        ("chi", 1.0),
        ("h11", 1.0),
        ("h22", 1.0),
        ("h33", 1.0),
        ("K", k0),
    ] {
        let v = base.var_index(name).unwrap();
        base.data.slice_mut(s![.., v, .., .., ..]).fill(value);
    }
    let at = |i: usize, j: usize, k: usize| [i, j, k].map(|c| c as f64 * DX);
    let va = base.var_index("lapse").unwrap();
    for ((_, _, i, j, k), v) in base
        .data
        .slice_mut(s![.., va..va + 1, .., .., ..])
        .indexed_iter_mut()
    {
        *v = lapse(at(i, j, k));
    }
    for (c, b) in beta.iter().enumerate() {
        let v = base.var_index(&format!("shift{}", c + 1)).unwrap();
        base.data.slice_mut(s![.., v, .., .., ..]).fill(*b);
    }
    let state = with_field(&base, phi, pi);

    for (f, bssn) in [(Formulation::Ccz4, false), (Formulation::Bssn, true)] {
        let (matter, vacuum) = if bssn {
            (
                cpu::forward::<ScalarFieldBssnRhs>(&state, DX, &params::<ScalarFieldBssnRhs>(g, m)),
                cpu::forward::<BssnRhs>(&state, DX, BssnRhs::INFO.param_defaults),
            )
        } else {
            (
                cpu::forward::<ScalarFieldRhs>(&state, DX, &params::<ScalarFieldRhs>(g, m)),
                cpu::forward::<Ccz4Rhs>(&state, DX, Ccz4Rhs::INFO.param_defaults),
            )
        };
        let (matter, vacuum) = (matter.unwrap(), vacuum.unwrap());
        let scale = matter.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let mut worst = 0.0f64;
        for ((_, var, i, j, k), &got) in matter.indexed_iter() {
            let x = at(i + 3, j + 3, k + 3);
            let (a, p, dp) = (lapse(x), pi(x), grad_phi(x));
            let grad2: f64 = dp.iter().map(|d| d * d).sum();
            let vt = -p * p + grad2;
            let v_pot = 0.5 * m * m * phi(x) * phi(x);
            let rho = p * p + 0.5 * vt + v_pot;
            let s_ij = |a_: usize, b_: usize| {
                let d = if a_ == b_ { 1.0 } else { 0.0 };
                -0.5 * d * vt + dp[a_] * dp[b_] - d * v_pot
            };
            let trace_s = s_ij(0, 0) + s_ij(1, 1) + s_ij(2, 2);
            let sym = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
            let expected = match var {
                7 if bssn => 4.0 * PI * g * a * (trace_s + rho),
                7 => 4.0 * PI * g * a * (trace_s - 3.0 * rho),
                8..=13 => {
                    let (p_, q_) = sym[var - 8];
                    let d = if p_ == q_ { 1.0 } else { 0.0 };
                    -8.0 * PI * g * a * (s_ij(p_, q_) - d * trace_s / 3.0)
                }
                14 if bssn => 0.0,
                14 => -8.0 * PI * g * a * rho,
                15..=17 => -16.0 * PI * g * a * (-p * dp[var - 15]),
                22..=24 => -16.0 * PI * g * a * (-p * dp[var - 22]),
                25 => a * p + (0..3).map(|c| beta[c] * dp[c]).sum::<f64>(),
                26 => {
                    a * k0 * p
                        + (0..3).map(|c| beta[c] * grad_pi[c]).sum::<f64>()
                        + a * lap_phi
                        + (0..3).map(|c| grad_lapse[c] * dp[c]).sum::<f64>()
                        - a * m * m * phi(x)
                }
                _ => 0.0,
            };
            let vac = if var < 25 {
                vacuum[[0, var, i, j, k]]
            } else {
                0.0
            };
            let err = (got - vac - expected).abs();
            worst = worst.max(err);
            assert!(
                err <= 1e-12 * scale,
                "{f:?} variable {var} at ({i},{j},{k}): matter − vacuum = {}, expected {expected} (off by {err:e})",
                got - vac
            );
        }
        println!("{f:?}: max |matter − vacuum − formula| = {worst:.2e} (max |rhs| {scale:.2e})");
    }
}

#[test]
fn adjoint_of_a_loss_of_the_rhs_passes_central_finite_differences() {
    let mut boxes = with_field(
        &random_state(),
        |x| 0.3 * (2.1 * x[0] - 1.3 * x[1] + 0.7 * x[2]).sin(),
        |x| 0.5 * (1.7 * x[1] + 0.4 * x[2]).cos() - 0.2 * x[0],
    );
    let p = params::<ScalarFieldRhs>(1.0, 0.8);
    let loss = |b: &Boxes| -> f64 {
        cpu::forward::<ScalarFieldRhs>(b, DX, &p)
            .unwrap()
            .iter()
            .map(|v| v * v)
            .sum()
    };
    let out = cpu::forward::<ScalarFieldRhs>(&boxes, DX, &p).unwrap();
    let grad =
        cpu::adjoint::<ScalarFieldRhs>(&boxes, DX, &p, out.mapv(|v| 2.0 * v).view()).unwrap();
    let fields = [25, 26];
    let all: Vec<usize> = (0..27).collect();
    let mut rng = Rng(0x0051_D0F7);
    let worst = fd::check_central_fd(&mut boxes, loss, &grad, &fields, &all, &mut rng);
    println!(
        "scalar-field rhs: central FD at 20 entries: max |fd - grad| / max |grad| = {worst:e}"
    );
}
