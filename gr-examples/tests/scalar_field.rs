//! The scalar-field matter kernel written outside gr-core: ρ and S_i of a plane wave against
//! their closed forms (4th-order convergence), the potential term, and the constraints with
//! this matter in flat space.

use gr_core::ccz4::{self, Ricci};
use gr_core::{Boxes, GrError, CCZ4_VARS};
use gr_examples::scalar_field::{
    constraints, matter_interior, matter_sources, FIELD_VARS, MATTER_VARS,
};
use ndarray::{s, Array5, ArrayView3, ArrayViewMut3};
use std::f64::consts::PI;

/// Ghost points per face of the 4th-order stencils.
const G: usize = 2;

/// A constant conformal background (χ, h_ij with det h = 1) carrying a scalar plane wave
/// φ = ε sin(k·x), Π = ε ω cos(k·x).
#[derive(Clone, Copy)]
struct Wave {
    chi: f64,
    /// h as a full matrix (symmetric, det 1).
    h: [[f64; 3]; 3],
    /// Its inverse.
    h_inv: [[f64; 3]; 3],
    eps: f64,
    k: [f64; 3],
    omega: f64,
}

const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

impl Wave {
    fn flat(m: f64) -> Self {
        let k = [2.0 * PI, 1.2 * PI, 0.6 * PI];
        let k2: f64 = k.iter().map(|v| v * v).sum();
        Wave {
            chi: 1.0,
            h: IDENTITY,
            h_inv: IDENTITY,
            eps: 1e-3,
            k,
            omega: (k2 + m * m).sqrt(),
        }
    }

    /// A constant sheared conformal metric with det h = 1 and χ ≠ 1.
    fn sheared(m: f64) -> Self {
        let a = 0.4;
        Wave {
            chi: 0.7,
            h: [[1.0, a, 0.0], [a, 1.0 + a * a, 0.0], [0.0, 0.0, 1.0]],
            h_inv: [[1.0 + a * a, -a, 0.0], [-a, 1.0, 0.0], [0.0, 0.0, 1.0]],
            ..Wave::flat(m)
        }
    }

    fn phase(&self, x: [f64; 3]) -> f64 {
        self.k[0] * x[0] + self.k[1] * x[1] + self.k[2] * x[2]
    }
    fn phi(&self, x: [f64; 3]) -> f64 {
        self.eps * self.phase(x).sin()
    }
    fn pi(&self, x: [f64; 3]) -> f64 {
        self.eps * self.omega * self.phase(x).cos()
    }
    /// The exact gradient ∂_iφ.
    fn dphi(&self, x: [f64; 3]) -> [f64; 3] {
        let c = self.eps * self.phase(x).cos();
        self.k.map(|k| k * c)
    }
    /// ρ = ½Π² + ½ χ h^ij ∂_iφ ∂_jφ + ½ m² φ² with the exact gradient.
    fn rho(&self, x: [f64; 3], m: f64) -> f64 {
        let d = self.dphi(x);
        let mut grad2 = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                grad2 += self.h_inv[i][j] * d[i] * d[j];
            }
        }
        let (phi, pi) = (self.phi(x), self.pi(x));
        0.5 * pi * pi + 0.5 * self.chi * grad2 + 0.5 * m * m * phi * phi
    }
    /// S_i = −Π ∂_iφ with the exact gradient.
    fn s(&self, x: [f64; 3]) -> [f64; 3] {
        let pi = self.pi(x);
        self.dphi(x).map(|d| -pi * d)
    }

    /// One box of `n³` points, point (a, b, c) at `origin + dx (a, b, c)`, with the 25 CCZ4
    /// variables followed by `phi`, `Pi`.
    fn boxes(&self, n: usize, dx: f64, origin: [f64; 3]) -> Boxes {
        let mut vars: Vec<String> = CCZ4_VARS.iter().map(|s| s.to_string()).collect();
        vars.extend(FIELD_VARS.iter().map(|s| s.to_string()));
        let idx = |name: &str| vars.iter().position(|v| v == name).unwrap();
        let mut data = Array5::<f64>::zeros((1, vars.len(), n, n, n));
        let (chi, phi, pi, lapse) = (idx("chi"), idx("phi"), idx("Pi"), idx("lapse"));
        let hc = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
        let hv: Vec<usize> = ["h11", "h12", "h13", "h22", "h23", "h33"]
            .iter()
            .map(|s| idx(s))
            .collect();
        for a in 0..n {
            for b in 0..n {
                for c in 0..n {
                    let x = point(origin, dx, [a, b, c]);
                    data[[0, chi, a, b, c]] = self.chi;
                    data[[0, lapse, a, b, c]] = 1.0;
                    for (&v, &(i, j)) in hv.iter().zip(&hc) {
                        data[[0, v, a, b, c]] = self.h[i][j];
                    }
                    data[[0, phi, a, b, c]] = self.phi(x);
                    data[[0, pi, a, b, c]] = self.pi(x);
                }
            }
        }
        Boxes::new(data, vars).unwrap()
    }
}

fn point(origin: [f64; 3], dx: f64, idx: [usize; 3]) -> [f64; 3] {
    std::array::from_fn(|d| origin[d] + dx * idx[d] as f64)
}

const ORIGIN: [f64; 3] = [0.13, -0.37, 0.21];

/// Max |numerical − exact| of ρ and S1..S3 at dx = 0.05 / 2^level over the points of the
/// N = 16, dx = 0.05 box's interior (coarse indices `2..=13`), which are grid points of every
/// refined box with the same origin: level 0 is the N = 16 box itself, level 1 has N = 29.
fn errors(wave: &Wave, m: f64, level: u32) -> [f64; 4] {
    let r = 1usize << level;
    let dx = 0.05 / r as f64;
    // Coarse box index i (2..=13) is fine index r·i; the fine interior must reach 13r.
    let n = 13 * r + G + 1;
    let boxes = wave.boxes(n, dx, ORIGIN);
    let mat = matter_interior(&boxes, dx, m).unwrap();
    assert_eq!(mat.shape(), &[1, 4, n - 2 * G, n - 2 * G, n - 2 * G]);
    let mut err = [0.0_f64; 4];
    for a in 2..=13 {
        for b in 2..=13 {
            for c in 2..=13 {
                let fine = [a * r, b * r, c * r];
                let x = point(ORIGIN, dx, fine);
                let exact = [wave.rho(x, m), wave.s(x)[0], wave.s(x)[1], wave.s(x)[2]];
                for (o, e) in exact.iter().enumerate() {
                    let v = mat[[0, o, fine[0] - G, fine[1] - G, fine[2] - G]];
                    err[o] = err[o].max((v - e).abs());
                }
            }
        }
    }
    err
}

#[test]
fn plane_wave_rho_and_s_converge_at_fourth_order() {
    for (name, wave, m) in [
        ("flat, m = 0", Wave::flat(0.0), 0.0),
        ("flat, m = 3", Wave::flat(3.0), 3.0),
        ("sheared h, chi = 0.7, m = 3", Wave::sheared(3.0), 3.0),
    ] {
        let (e0, e1) = (errors(&wave, m, 0), errors(&wave, m, 1));
        for o in 0..4 {
            let order = (e0[o] / e1[o]).log2();
            println!(
                "{name}: {}: error {:.3e} (dx = 0.05) -> {:.3e} (dx = 0.025), ratio {:.2}, order {order:.3}",
                MATTER_VARS[o],
                e0[o],
                e1[o],
                e0[o] / e1[o]
            );
            assert!(
                (3.7..=4.3).contains(&order),
                "{name}: {} converges at order {order}",
                MATTER_VARS[o]
            );
            // Truncation level: the values are O(ε² k²) ~ 5e-5, the error a small fraction.
            assert!(e0[o] < 1e-7, "{name}: {} error {}", MATTER_VARS[o], e0[o]);
        }
    }
}

#[test]
fn potential_term_is_exactly_half_m2_phi2() {
    let m = 3.0;
    let wave = Wave::flat(m);
    let (n, dx) = (16, 0.05);
    let boxes = wave.boxes(n, dx, ORIGIN);
    let with_m = matter_interior(&boxes, dx, m).unwrap();
    let without = matter_interior(&boxes, dx, 0.0).unwrap();
    let phi = boxes.var_index("phi").unwrap();
    let scale = with_m
        .slice(s![0, 0, .., .., ..])
        .iter()
        .fold(0.0_f64, |a, v| a.max(v.abs()));
    let ni = n - 2 * G;
    let mut worst = 0.0_f64;
    for a in 0..ni {
        for b in 0..ni {
            for c in 0..ni {
                let p = boxes.data[[0, phi, a + G, b + G, c + G]];
                let d = with_m[[0, 0, a, b, c]] - without[[0, 0, a, b, c]];
                worst = worst.max((d - 0.5 * m * m * p * p).abs());
                // S_i does not depend on the potential at all.
                for o in 1..4 {
                    assert_eq!(with_m[[0, o, a, b, c]], without[[0, o, a, b, c]]);
                }
            }
        }
    }
    // Exact up to the rounding of the sum (a few ulp of ρ).
    assert!(
        worst <= 4.0 * f64::EPSILON * scale,
        "rho(m) - rho(0) differs from m^2 phi^2 / 2 by {worst:e} (rho ~ {scale:e})"
    );
}

#[test]
fn flat_space_constraints_are_the_matter_terms() {
    let (m, g_newton) = (3.0, 1.0);
    let wave = Wave::flat(m);
    let (n, dx) = (16, 0.05);
    let boxes = wave.boxes(n, dx, ORIGIN);
    let mat = matter_interior(&boxes, dx, m).unwrap();
    for ricci in [Ricci::Metric, Ricci::Evolved] {
        let c = constraints(&boxes, dx, ricci, m, g_newton).unwrap();
        assert_eq!(c.shape(), mat.shape());
        let (mut worst_h, mut worst_m, mut max_h) = (0.0_f64, 0.0_f64, 0.0_f64);
        let ham: ArrayView3<f64> = c.slice(s![0, 0, .., .., ..]);
        for (idx, &h) in ham.indexed_iter() {
            let rho = mat[[0, 0, idx.0, idx.1, idx.2]];
            worst_h = worst_h.max((h + 16.0 * PI * g_newton * rho).abs());
            max_h = max_h.max(h.abs());
            for i in 1..4 {
                let (mi, si) = (
                    c[[0, i, idx.0, idx.1, idx.2]],
                    mat[[0, i, idx.0, idx.1, idx.2]],
                );
                worst_m = worst_m.max((mi + 8.0 * PI * g_newton * si).abs());
            }
        }
        assert!(
            worst_h < 1e-12,
            "{ricci:?}: |H + 16 pi G rho| = {worst_h:e}"
        );
        assert!(
            worst_m < 1e-12,
            "{ricci:?}: |M_i + 8 pi G S_i| = {worst_m:e}"
        );
        // The check is not vacuous: H is dominated by the matter term.
        assert!(max_h > 1e-3, "{ricci:?}: max |H| = {max_h:e}");
    }
}

#[test]
fn matter_sources_fills_the_interior_and_zeros_the_ghosts() {
    let m = 1.5;
    let wave = Wave::sheared(m);
    let (n, dx) = (16, 0.05);
    let boxes = wave.boxes(n, dx, ORIGIN);
    let with = matter_sources(&boxes, dx, m).unwrap();
    let nv = boxes.vars.len();
    assert_eq!(with.vars.len(), nv + 4);
    assert_eq!(&with.vars[nv..], &MATTER_VARS.map(String::from));
    // The input variables are unchanged.
    assert_eq!(with.data.slice(s![.., ..nv, .., .., ..]), boxes.data);
    let interior = matter_interior(&boxes, dx, m).unwrap();
    for (k, name) in MATTER_VARS.iter().enumerate() {
        let v = with.var_index(name).unwrap();
        let f = with.field(0, v);
        assert_eq!(
            f.slice(s![G..n - G, G..n - G, G..n - G]),
            interior.slice(s![0, k, .., .., ..])
        );
        let total: f64 = f.iter().map(|x| x.abs()).sum();
        let inner: f64 = f
            .slice(s![G..n - G, G..n - G, G..n - G])
            .iter()
            .map(|x| x.abs())
            .sum();
        assert_eq!(total, inner, "{name}: ghost values must be zero");
    }
    // Applying it again replaces the values instead of adding variables.
    let again = matter_sources(&with, dx, m).unwrap();
    assert_eq!(again, with);
}

#[test]
fn ghost_values_of_the_matter_are_never_read() {
    let (m, g_newton) = (2.0, 0.7);
    let wave = Wave::sheared(m);
    let (n, dx) = (16, 0.05);
    let with = matter_sources(&wave.boxes(n, dx, ORIGIN), dx, m).unwrap();
    let mut poisoned = with.clone();
    for name in MATTER_VARS {
        let v = poisoned.var_index(name).unwrap();
        let mut f: ArrayViewMut3<f64> = poisoned.data.slice_mut(s![0, v, .., .., ..]);
        for ((a, b, c), x) in f.indexed_iter_mut() {
            let ghost = [a, b, c].iter().any(|&i| i < G || i >= n - G);
            if ghost {
                *x = 1e6 * (1.0 + (a + 3 * b + 7 * c) as f64);
            }
        }
    }
    assert_ne!(poisoned, with);
    for ricci in [Ricci::Metric, Ricci::Evolved] {
        let a = ccz4::constraints_with_matter(&with, dx, ricci, 0.0, g_newton).unwrap();
        let b = ccz4::constraints_with_matter(&poisoned, dx, ricci, 0.0, g_newton).unwrap();
        assert_eq!(
            a, b,
            "{ricci:?}: ghost values of rho / S_i changed the constraints"
        );
    }
}

#[test]
fn errors_name_the_problem() {
    let wave = Wave::flat(0.0);
    let boxes = wave.boxes(16, 0.05, ORIGIN);
    // No scalar field in plain CCZ4 boxes.
    let plain = Boxes::zeros_ccz4(1, 16);
    match matter_sources(&plain, 0.05, 0.0) {
        Err(GrError::MissingField { field, .. }) => assert_eq!(field, "phi"),
        other => panic!("expected MissingField, got {other:?}"),
    }
    assert!(matches!(
        matter_interior(&boxes, 0.05, f64::NAN),
        Err(GrError::InvalidParameter { .. })
    ));
    assert!(matches!(
        constraints(&boxes, 0.05, Ricci::Metric, 0.0, f64::INFINITY),
        Err(GrError::InvalidParameter { .. })
    ));
    assert!(matches!(
        matter_interior(&boxes, -0.05, 0.0),
        Err(GrError::InvalidParameter { .. })
    ));
}
