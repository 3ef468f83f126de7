//! Stencils and the CPU executor: exactness and convergence of the stencils, dot-product tests
//! of their transposes, and the fused executor (forward and adjoint) against naive
//! point-by-point loops, forward-mode duals and finite differences.

use gr_core::cpu;
use gr_core::{
    Boxes, D1Kind, D1Slot, D2Slot, GrError, KernelInfo, PointKernel, Real, Stencil, StencilOrder,
};
use ndarray::{s, Array3, Array5, ArrayView5, Axis, ShapeBuilder};
use num_dual::Dual64;

// ---------------------------------------------------------------------------------------------
// Helpers

/// splitmix64: a tiny deterministic PRNG.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        let u = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        lo + (hi - lo) * u
    }
    fn array3(&mut self, shape: (usize, usize, usize)) -> Array3<f64> {
        Array3::from_shape_simple_fn(shape, || self.uniform(-1.0, 1.0))
    }
    fn array5(&mut self, shape: [usize; 5], lo: f64, hi: f64) -> Array5<f64> {
        Array5::from_shape_simple_fn(shape, || self.uniform(lo, hi))
    }
}

const ORDERS: [StencilOrder; 2] = [StencilOrder::Fourth, StencilOrder::Sixth];

/// All stencil kinds of one order: (name, stencil).
fn all_stencils(order: StencilOrder, dx: f64) -> Vec<(String, Stencil)> {
    let mut v = Vec::new();
    for a in 0..3 {
        v.push((format!("d{a}"), Stencil::d1(order, a, dx).unwrap()));
    }
    for a in 0..3 {
        for b in a..3 {
            v.push((format!("d{a}d{b}"), Stencil::d2(order, a, b, dx).unwrap()));
        }
    }
    v
}

/// The derivative multi-index of a stencil kind name ("d0", "d1d2", ...).
fn deriv_index(name: &str) -> [i32; 3] {
    let mut d = [0; 3];
    for c in name.chars().filter(|c| c.is_ascii_digit()) {
        d[c.to_digit(10).unwrap() as usize] += 1;
    }
    d
}

/// max |a - b| / max |b|.
fn rel_err<'a>(a: impl IntoIterator<Item = &'a f64>, b: impl IntoIterator<Item = &'a f64>) -> f64 {
    let (mut num, mut den) = (0.0f64, 0.0f64);
    for (x, y) in a.into_iter().zip(b) {
        num = num.max((x - y).abs());
        den = den.max(y.abs());
    }
    num / den
}

fn interior(order: StencilOrder, n: usize) -> usize {
    n - 2 * order.ghost()
}

// ---------------------------------------------------------------------------------------------
// (a) Stencil exactness and convergence

/// d^d (x^e) evaluated at x, per axis product.
fn monomial_deriv(e: [i32; 3], d: [i32; 3], x: [f64; 3]) -> f64 {
    let mut r = 1.0;
    for ax in 0..3 {
        if d[ax] > e[ax] {
            return 0.0;
        }
        let mut c = 1.0;
        for k in 0..d[ax] {
            c *= f64::from(e[ax] - k);
        }
        r *= c * x[ax].powi(e[ax] - d[ax]);
    }
    r
}

#[test]
fn stencils_are_exact_on_polynomials() {
    for order in ORDERS {
        let deg = match order {
            StencilOrder::Fourth => 4,
            StencilOrder::Sixth => 6,
        };
        let (n, dx) = (13usize, 0.2);
        let origin = [-1.13, -1.21, -1.09];
        let g = order.ghost();
        let ni = interior(order, n);
        let coord = |i: usize, ax: usize| origin[ax] + dx * i as f64;
        let mut worst = 0.0f64;
        for e0 in 0..=deg {
            for e1 in 0..=deg - e0 {
                for e2 in 0..=deg - e0 - e1 {
                    let e = [e0, e1, e2];
                    let f = Array3::from_shape_fn((n, n, n), |(i, j, k)| {
                        monomial_deriv(e, [0; 3], [coord(i, 0), coord(j, 1), coord(k, 2)])
                    });
                    for (name, st) in all_stencils(order, dx) {
                        let d = deriv_index(&name);
                        let mut out = Array3::zeros((ni, ni, ni));
                        st.apply(f.view(), out.view_mut()).unwrap();
                        for ((i, j, k), &v) in out.indexed_iter() {
                            let x = [coord(i + g, 0), coord(j + g, 1), coord(k + g, 2)];
                            let err = (v - monomial_deriv(e, d, x)).abs();
                            assert!(
                                err < 1e-12,
                                "{order:?} {name} of x^{e:?}: error {err:e} at ({i},{j},{k})"
                            );
                            worst = worst.max(err);
                        }
                    }
                }
            }
        }
        eprintln!("{order:?}: worst error on polynomials of degree <= {deg}: {worst:.2e}");
    }
}

/// Max-norm errors of every stencil kind on `f = sin(x) cos(2y) e^{cz}` over the interior
/// [0, 1]^3 with dx = 1/m.
fn convergence_errors(order: StencilOrder, c: f64, m: usize) -> Vec<(String, f64)> {
    let f = |x: f64, y: f64, z: f64| x.sin() * (2.0 * y).cos() * (c * z).exp();
    let exact = |d: [i32; 3], x: f64, y: f64, z: f64| {
        let fx = [x.sin(), x.cos(), -x.sin()][d[0] as usize];
        let fy = [
            (2.0 * y).cos(),
            -2.0 * (2.0 * y).sin(),
            -4.0 * (2.0 * y).cos(),
        ][d[1] as usize];
        fx * fy * c.powi(d[2]) * (c * z).exp()
    };
    let g = order.ghost();
    let dx = 1.0 / m as f64;
    let n = m + 1 + 2 * g;
    let at = |i: usize| (i as f64 - g as f64) * dx;
    let field = Array3::from_shape_fn((n, n, n), |(i, j, k)| f(at(i), at(j), at(k)));
    all_stencils(order, dx)
        .into_iter()
        .map(|(name, st)| {
            let d = deriv_index(&name);
            let mut out = Array3::zeros((m + 1, m + 1, m + 1));
            st.apply(field.view(), out.view_mut()).unwrap();
            let err = out
                .indexed_iter()
                .map(|((i, j, k), v)| (v - exact(d, at(i + g), at(j + g), at(k + g))).abs())
                .fold(0.0, f64::max);
            (name, err)
        })
        .collect()
}

#[test]
fn stencils_converge_at_their_order() {
    for (order, expected, ms) in [
        (StencilOrder::Fourth, 4.0, [16usize, 32]),
        (StencilOrder::Sixth, 6.0, [8, 16]),
    ] {
        for c in [1.0, 1.5] {
            let e0 = convergence_errors(order, c, ms[0]);
            let e1 = convergence_errors(order, c, ms[1]);
            for ((name, e0), (_, e1)) in e0.iter().zip(&e1) {
                let p = (e0 / e1).log2();
                eprintln!("{order:?} c={c} {name}: errors {e0:.3e} -> {e1:.3e}, order {p:.3}");
                // For c = 1 the leading h^6 error of the 6th-order mixed d_x d_z,
                // ∝ (∂x⁷∂z + ∂x∂z⁷) f, vanishes identically (∂x⁷ sin = −∂x sin, ∂z⁷ e^z = ∂z e^z),
                // so that stencil converges faster there; c = 1.5 checks it at its order (the
                // 6th-order d_y d_z cancels likewise for c = 2).
                let superconvergent = c == 1.0 && order == StencilOrder::Sixth && name == "d0d2";
                if superconvergent {
                    assert!(p > expected - 0.2, "{order:?} {name}: measured order {p}");
                } else {
                    assert!(
                        (p - expected).abs() < 0.2,
                        "{order:?} c={c} {name}: measured order {p} (errors {e0:e}, {e1:e})"
                    );
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// (b) Dot-product tests of the reference operators

#[test]
fn stencil_transposes_pass_dot_tests() {
    let mut rng = Rng(42);
    for order in ORDERS {
        let g = order.ghost();
        let shape = (12, 13, 14);
        let ishape = (shape.0 - 2 * g, shape.1 - 2 * g, shape.2 - 2 * g);
        for (name, st) in all_stencils(order, 0.37) {
            let v = rng.array3(shape);
            let w = rng.array3(ishape);
            let mut av = Array3::zeros(ishape);
            st.apply(v.view(), av.view_mut()).unwrap();
            // apply_transposed accumulates: start from a known offset and subtract it.
            let offset = rng.array3(shape);
            let mut atw = offset.clone();
            st.apply_transposed(w.view(), atw.view_mut()).unwrap();
            let atw = atw - &offset;
            let lhs = (&av * &w).sum();
            let rhs = (&v * &atw).sum();
            let rel = (lhs - rhs).abs() / rhs.abs();
            assert!(
                rel < 1e-12,
                "{order:?} {name}: <Av,w> = {lhs}, <v,A^T w> = {rhs}"
            );
        }
    }
}

/// The advection and dissipation stencils along `axis` (GRTeclyn's), by name.
fn line_stencils(axis: usize, dx: f64) -> Vec<(&'static str, Stencil)> {
    [
        ("upwind", D1Kind::Upwind),
        ("downwind", D1Kind::Downwind),
        ("dissipation", D1Kind::Dissipation),
    ]
    .into_iter()
    .map(|(name, kind)| {
        let slot = D1Slot {
            input: 0,
            axis,
            kind,
        };
        (
            name,
            Stencil::of_d1(StencilOrder::Fourth, &slot, dx).unwrap(),
        )
    })
    .collect()
}

#[test]
fn advection_and_dissipation_stencils_on_polynomials() {
    // One-sided first derivatives: exact to degree 4. Dissipation (f₋₃ − 6f₋₂ + 15f₋₁ − 20f₀
    // + 15f₊₁ − 6f₊₂ + f₊₃)/(64Δx) = Δx⁵/64 · f⁽⁶⁾: zero to degree 5, 720Δx⁵/64 on x⁶.
    let (n, dx) = (13usize, 0.2);
    let origin = -1.13;
    let ni = n - 6;
    let coord = |i: usize| origin + dx * i as f64;
    for axis in 0..3 {
        for e in 0..=6 {
            let f = Array3::from_shape_fn((n, n, n), |p| {
                let i = [p.0, p.1, p.2][axis];
                coord(i).powi(e)
            });
            for (name, st) in line_stencils(axis, dx) {
                assert_eq!(st.ghost(), 3, "{name}");
                let mut out = Array3::zeros((ni, ni, ni));
                st.apply(f.view(), out.view_mut()).unwrap();
                for (p, &v) in out.indexed_iter() {
                    let x = coord([p.0, p.1, p.2][axis] + 3);
                    let exact = match name {
                        "dissipation" if e == 6 => 720.0 * dx.powi(5) / 64.0,
                        "dissipation" => 0.0,
                        _ if e == 0 => 0.0,
                        _ => f64::from(e) * x.powi(e - 1),
                    };
                    if name == "dissipation" || e <= 4 {
                        let err = (v - exact).abs();
                        assert!(err < 1e-12, "{name} along {axis} of x^{e}: error {err:e}");
                    }
                }
            }
        }
    }
}

#[test]
fn one_sided_stencils_converge_at_fourth_order() {
    // f = sin(x) cos(2y) e^{1.5 z} on [0, 1]^3.
    let f = |x: f64, y: f64, z: f64| x.sin() * (2.0 * y).cos() * (1.5 * z).exp();
    let df = |axis: usize, x: f64, y: f64, z: f64| match axis {
        0 => x.cos() * (2.0 * y).cos() * (1.5 * z).exp(),
        1 => -2.0 * x.sin() * (2.0 * y).sin() * (1.5 * z).exp(),
        _ => 1.5 * f(x, y, z),
    };
    let errors = |m: usize, axis: usize| {
        let dx = 1.0 / m as f64;
        let n = m + 7;
        let at = |i: usize| (i as f64 - 3.0) * dx;
        let field = Array3::from_shape_fn((n, n, n), |(i, j, k)| f(at(i), at(j), at(k)));
        line_stencils(axis, dx)
            .into_iter()
            .map(|(name, st)| {
                let mut out = Array3::zeros((m + 1, m + 1, m + 1));
                st.apply(field.view(), out.view_mut()).unwrap();
                let exact = |(i, j, k): (usize, usize, usize)| {
                    let (x, y, z) = (at(i + 3), at(j + 3), at(k + 3));
                    if name == "dissipation" {
                        0.0
                    } else {
                        df(axis, x, y, z)
                    }
                };
                let e = out
                    .indexed_iter()
                    .map(|(p, v)| (v - exact(p)).abs())
                    .fold(0.0, f64::max);
                (name, e)
            })
            .collect::<Vec<_>>()
    };
    for axis in 0..3 {
        for ((name, e0), (_, e1)) in errors(16, axis).into_iter().zip(errors(32, axis)) {
            let p = (e0 / e1).log2();
            let expected = if name == "dissipation" { 5.0 } else { 4.0 };
            eprintln!("{name} along {axis}: {e0:.3e} -> {e1:.3e}, order {p:.3}");
            assert!(
                (p - expected).abs() < 0.2,
                "{name} along {axis}: measured order {p} (errors {e0:e}, {e1:e})"
            );
        }
    }
}

#[test]
fn advection_and_dissipation_transposes_pass_dot_tests() {
    let mut rng = Rng(43);
    let shape = (12, 13, 14);
    let ishape = (shape.0 - 6, shape.1 - 6, shape.2 - 6);
    for axis in 0..3 {
        for (name, st) in line_stencils(axis, 0.37) {
            let v = rng.array3(shape);
            let w = rng.array3(ishape);
            let mut av = Array3::zeros(ishape);
            st.apply(v.view(), av.view_mut()).unwrap();
            let mut atw = Array3::zeros(shape);
            st.apply_transposed(w.view(), atw.view_mut()).unwrap();
            let (lhs, rhs) = ((&av * &w).sum(), (&v * &atw).sum());
            let rel = (lhs - rhs).abs() / rhs.abs();
            assert!(
                rel < 1e-12,
                "{name} along {axis}: <Av,w> = {lhs}, <v,A^T w> = {rhs}"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// (c) A hand-written kernel

macro_rules! test_kernel {
    ($name:ident, $order:expr) => {
        /// o1 = p a d_x b + d_y d_z a,  o2 = b² d_z d_z a + sqrt(a) d_y a.
        struct $name;

        impl PointKernel for $name {
            const INFO: KernelInfo = KernelInfo {
                name: stringify!($name),
                inputs: &["a", "b"],
                outputs: &["o1", "o2"],
                params: &["p"],
                param_defaults: &[0.0],
                d1: &[
                    D1Slot {
                        input: 1,
                        axis: 0,
                        kind: D1Kind::Centred,
                    },
                    D1Slot {
                        input: 0,
                        axis: 1,
                        kind: D1Kind::Centred,
                    },
                ],
                d2: &[
                    D2Slot {
                        input: 0,
                        a: 1,
                        b: 2,
                    },
                    D2Slot {
                        input: 0,
                        a: 2,
                        b: 2,
                    },
                ],
                order: $order,
                gamma_sources: &[],
                forward_ops: 7,
                adjoint_ops: 14,
                wgsl_f64: Err("a hand-written test kernel has no WGSL"),
                wgsl_f32: Err("a hand-written test kernel has no WGSL"),
            };

            fn forward<S: Real>(u: &[S], d1: &[S], d2: &[S], params: &[f64], out: &mut [S]) {
                let (a, b) = (u[0], u[1]);
                let p = S::from_f64(params[0]);
                out[0] = p * a * d1[0] + d2[0];
                out[1] = b * b * d2[1] + a.sqrt() * d1[1];
            }

            fn adjoint<S: Real>(
                u: &[S],
                d1: &[S],
                d2: &[S],
                params: &[f64],
                out_bar: &[S],
                out_weight: &[f64],
                out: &mut [S],
                u_bar: &mut [S],
                d1_bar: &mut [S],
                d2_bar: &mut [S],
            ) {
                Self::forward(u, d1, d2, params, out);
                let (a, b) = (u[0], u[1]);
                let p = S::from_f64(params[0]);
                let o1 = out_bar[0] + S::from_f64(out_weight[0]) * out[0];
                let o2 = out_bar[1] + S::from_f64(out_weight[1]) * out[1];
                let sa = a.sqrt();
                u_bar[0] = o1 * p * d1[0] + o2 * d1[1] * S::from_f64(0.5) / sa;
                u_bar[1] = o2 * S::from_f64(2.0) * b * d2[1];
                d1_bar[0] = o1 * p * a;
                d1_bar[1] = o2 * sa;
                d2_bar[0] = o1;
                d2_bar[1] = o2 * b * b;
            }
        }
    };
}

test_kernel!(Toy4, StencilOrder::Fourth);
test_kernel!(Toy6, StencilOrder::Sixth);

macro_rules! full_kernel {
    ($name:ident, $order:expr) => {
        /// Reads every kind of derivative, with every x-offset of the transposed stencils:
        /// o1 = p a d_x a + b d_y a + d_z a d_x b + d_xx a + a d_xy a + b d_xz a,
        /// o2 = d_yy a d_yz a + b² d_zz a + a d_xz b + p.
        struct $name;

        impl PointKernel for $name {
            const INFO: KernelInfo = KernelInfo {
                name: stringify!($name),
                inputs: &["a", "b"],
                outputs: &["o1", "o2"],
                params: &["p"],
                param_defaults: &[0.0],
                d1: &[
                    D1Slot {
                        input: 0,
                        axis: 0,
                        kind: D1Kind::Centred,
                    },
                    D1Slot {
                        input: 0,
                        axis: 1,
                        kind: D1Kind::Centred,
                    },
                    D1Slot {
                        input: 0,
                        axis: 2,
                        kind: D1Kind::Centred,
                    },
                    D1Slot {
                        input: 1,
                        axis: 0,
                        kind: D1Kind::Centred,
                    },
                ],
                d2: &[
                    D2Slot {
                        input: 0,
                        a: 0,
                        b: 0,
                    },
                    D2Slot {
                        input: 0,
                        a: 0,
                        b: 1,
                    },
                    D2Slot {
                        input: 0,
                        a: 0,
                        b: 2,
                    },
                    D2Slot {
                        input: 0,
                        a: 1,
                        b: 1,
                    },
                    D2Slot {
                        input: 0,
                        a: 1,
                        b: 2,
                    },
                    D2Slot {
                        input: 0,
                        a: 2,
                        b: 2,
                    },
                    D2Slot {
                        input: 1,
                        a: 0,
                        b: 2,
                    },
                ],
                order: $order,
                gamma_sources: &[],
                forward_ops: 22,
                adjoint_ops: 40,
                wgsl_f64: Err("a hand-written test kernel has no WGSL"),
                wgsl_f32: Err("a hand-written test kernel has no WGSL"),
            };

            fn forward<S: Real>(u: &[S], d1: &[S], d2: &[S], params: &[f64], out: &mut [S]) {
                let (a, b) = (u[0], u[1]);
                let p = S::from_f64(params[0]);
                out[0] = p * a * d1[0] + b * d1[1] + d1[2] * d1[3] + d2[0] + a * d2[1] + b * d2[2];
                out[1] = d2[3] * d2[4] + b * b * d2[5] + a * d2[6] + p;
            }

            fn adjoint<S: Real>(
                u: &[S],
                d1: &[S],
                d2: &[S],
                params: &[f64],
                out_bar: &[S],
                out_weight: &[f64],
                out: &mut [S],
                u_bar: &mut [S],
                d1_bar: &mut [S],
                d2_bar: &mut [S],
            ) {
                Self::forward(u, d1, d2, params, out);
                let (a, b) = (u[0], u[1]);
                let p = S::from_f64(params[0]);
                let o1 = out_bar[0] + S::from_f64(out_weight[0]) * out[0];
                let o2 = out_bar[1] + S::from_f64(out_weight[1]) * out[1];
                u_bar[0] = o1 * (p * d1[0] + d2[1]) + o2 * d2[6];
                u_bar[1] = o1 * (d1[1] + d2[2]) + o2 * S::from_f64(2.0) * b * d2[5];
                d1_bar[0] = o1 * p * a;
                d1_bar[1] = o1 * b;
                d1_bar[2] = o1 * d1[3];
                d1_bar[3] = o1 * d1[2];
                d2_bar[0] = o1;
                d2_bar[1] = o1 * a;
                d2_bar[2] = o1 * b;
                d2_bar[3] = o2 * d2[4];
                d2_bar[4] = o2 * d2[3];
                d2_bar[5] = o2 * b * b;
                d2_bar[6] = o2 * a;
            }
        }
    };
}

full_kernel!(Full4, StencilOrder::Fourth);
full_kernel!(Full6, StencilOrder::Sixth);

const P: [f64; 1] = [1.7];

/// Boxes with the kernel's inputs and an unused variable in between: vars (b, c, a), a > 0.
fn toy_boxes(rng: &mut Rng, nb: usize, n: usize) -> Boxes {
    let mut data = rng.array5([nb, 3, n, n, n], -1.0, 1.0);
    data.slice_mut(s![.., 2, .., .., ..])
        .mapv_inplace(|v| 1.5 + 0.5 * v);
    Boxes::new(data, vec!["b".into(), "c".into(), "a".into()]).unwrap()
}

/// The stencils of a kernel's d1 and d2 slots, with the variable index each one reads.
fn slot_stencils<K: PointKernel>(boxes: &Boxes, dx: f64) -> Vec<(usize, Stencil)> {
    let info = &K::INFO;
    let var = |input: usize| boxes.var_index(info.inputs[input]).unwrap();
    let mut v = Vec::new();
    for d in info.d1 {
        v.push((var(d.input), Stencil::of_d1(info.order, d, dx).unwrap()));
    }
    for d in info.d2 {
        v.push((var(d.input), Stencil::of_d2(info.order, d, dx).unwrap()));
    }
    v
}

/// The part of a box of `n` points that a stencil of ghost width `sg` reads for the interior
/// of `ni` points (the kernel's ghost width may be larger than the stencil's).
fn stencil_range(n: usize, ni: usize, sg: usize) -> std::ops::Range<usize> {
    let off = (n - ni) / 2 - sg;
    off..n - off
}

/// Derivative arrays (interior) of every slot of box `b` of `data`.
fn slot_arrays(
    slots: &[(usize, Stencil)],
    data: &Array5<f64>,
    b: usize,
    ni: usize,
) -> Vec<Array3<f64>> {
    let n = data.shape()[2];
    slots
        .iter()
        .map(|(var, st)| {
            let r = stencil_range(n, ni, st.ghost());
            let mut d = Array3::zeros((ni, ni, ni));
            st.apply(
                data.slice(s![b, *var, r.clone(), r.clone(), r]),
                d.view_mut(),
            )
            .unwrap();
            d
        })
        .collect()
}

/// Naive forward: derivative arrays with `Stencil::apply`, then the kernel point by point.
fn naive_forward<K: PointKernel>(boxes: &Boxes, dx: f64, params: &[f64]) -> Array5<f64> {
    let info = &K::INFO;
    let (nb, n, g) = (boxes.n_boxes(), boxes.n(), info.ghost());
    let ni = n - 2 * g;
    let n1 = info.d1.len();
    let slots = slot_stencils::<K>(boxes, dx);
    let vars: Vec<usize> = info
        .inputs
        .iter()
        .map(|x| boxes.var_index(x).unwrap())
        .collect();
    let mut out = Array5::zeros((nb, info.outputs.len(), ni, ni, ni));
    for b in 0..nb {
        let ders = slot_arrays(&slots, &boxes.data, b, ni);
        for ((i, j, k), _) in ders[0].indexed_iter() {
            let u: Vec<f64> = vars
                .iter()
                .map(|&v| boxes.data[[b, v, i + g, j + g, k + g]])
                .collect();
            let d: Vec<f64> = ders.iter().map(|a| a[[i, j, k]]).collect();
            let mut o = vec![0.0; info.outputs.len()];
            K::forward(&u, &d[..n1], &d[n1..], params, &mut o);
            for (oi, v) in o.into_iter().enumerate() {
                out[[b, oi, i, j, k]] = v;
            }
        }
    }
    out
}

/// Naive adjoint: the pointwise adjoint point by point, then `Stencil::apply_transposed`.
fn naive_adjoint<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    out_bar: ArrayView5<f64>,
) -> Array5<f64> {
    let info = &K::INFO;
    let (nb, n, g) = (boxes.n_boxes(), boxes.n(), info.ghost());
    let ni = n - 2 * g;
    let n1 = info.d1.len();
    let slots = slot_stencils::<K>(boxes, dx);
    let vars: Vec<usize> = info
        .inputs
        .iter()
        .map(|x| boxes.var_index(x).unwrap())
        .collect();
    let mut grad = Array5::zeros(boxes.data.raw_dim());
    for b in 0..nb {
        let ders = slot_arrays(&slots, &boxes.data, b, ni);
        let mut bars: Vec<Array3<f64>> =
            slots.iter().map(|_| Array3::zeros((ni, ni, ni))).collect();
        for ((i, j, k), _) in ders[0].indexed_iter() {
            let u: Vec<f64> = vars
                .iter()
                .map(|&v| boxes.data[[b, v, i + g, j + g, k + g]])
                .collect();
            let d: Vec<f64> = ders.iter().map(|a| a[[i, j, k]]).collect();
            let ob: Vec<f64> = (0..info.outputs.len())
                .map(|o| out_bar[[b, o, i, j, k]])
                .collect();
            let mut ub = vec![0.0; u.len()];
            let mut db = vec![0.0; d.len()];
            let (d1b, d2b) = db.split_at_mut(n1);
            let (no, mut out) = (info.outputs.len(), vec![0.0; info.outputs.len()]);
            K::adjoint(
                &u,
                &d[..n1],
                &d[n1..],
                params,
                &ob,
                &vec![0.0; no],
                &mut out,
                &mut ub,
                d1b,
                d2b,
            );
            for (&v, x) in vars.iter().zip(ub) {
                grad[[b, v, i + g, j + g, k + g]] += x;
            }
            for (bar, x) in bars.iter_mut().zip(db) {
                bar[[i, j, k]] = x;
            }
        }
        for ((var, st), bar) in slots.iter().zip(&bars) {
            let r = stencil_range(n, ni, st.ghost());
            st.apply_transposed(
                bar.view(),
                grad.slice_mut(s![b, *var, r.clone(), r.clone(), r]),
            )
            .unwrap();
        }
    }
    grad
}

/// J v by forward-mode duals on the naive path: u + ε v through `K::forward::<Dual64>`.
fn dual_jvp<K: PointKernel>(
    boxes: &Boxes,
    v: &Array5<f64>,
    dx: f64,
    params: &[f64],
) -> Array5<f64> {
    let info = &K::INFO;
    let (nb, n, g) = (boxes.n_boxes(), boxes.n(), info.ghost());
    let ni = n - 2 * g;
    let n1 = info.d1.len();
    let slots = slot_stencils::<K>(boxes, dx);
    let vars: Vec<usize> = info
        .inputs
        .iter()
        .map(|x| boxes.var_index(x).unwrap())
        .collect();
    let mut jv = Array5::zeros((nb, info.outputs.len(), ni, ni, ni));
    for b in 0..nb {
        let ders = slot_arrays(&slots, &boxes.data, b, ni);
        let dv = slot_arrays(&slots, v, b, ni);
        for ((i, j, k), _) in ders[0].indexed_iter() {
            let u: Vec<Dual64> = vars
                .iter()
                .map(|&x| {
                    let p = [b, x, i + g, j + g, k + g];
                    Dual64::new(boxes.data[p], v[p])
                })
                .collect();
            let d: Vec<Dual64> = ders
                .iter()
                .zip(&dv)
                .map(|(a, e)| Dual64::new(a[[i, j, k]], e[[i, j, k]]))
                .collect();
            let mut o = vec![Dual64::from(0.0); info.outputs.len()];
            K::forward(&u, &d[..n1], &d[n1..], params, &mut o);
            for (oi, x) in o.into_iter().enumerate() {
                jv[[b, oi, i, j, k]] = x.eps;
            }
        }
    }
    jv
}

fn check_forward_and_adjoint<K: PointKernel>(n: usize, seed: u64) {
    let mut rng = Rng(seed);
    let boxes = toy_boxes(&mut rng, 3, n);
    check_kernel::<K>(&boxes, 0.13, &P, &mut rng);
    let ni = interior(K::INFO.order, n);
    let w = rng.array5([3, 2, ni, ni, ni], -1.0, 1.0);
    let grad = cpu::adjoint::<K>(&boxes, 0.13, &P, w.view()).unwrap();
    assert!(
        grad.slice(s![.., 1, .., .., ..]).iter().all(|&x| x == 0.0),
        "unused variable must get a zero gradient"
    );
}

/// The executor's forward and adjoint of `K` on `boxes` against the naive loops, a dot test
/// against forward-mode duals, and the duals against central finite differences of the
/// executor.
fn check_kernel<K: PointKernel>(boxes: &Boxes, dx: f64, params: &[f64], rng: &mut Rng) {
    let (nb, n, no) = (boxes.n_boxes(), boxes.n(), K::INFO.outputs.len());
    let ni = n - 2 * K::INFO.ghost();
    let fast = cpu::forward::<K>(boxes, dx, params).unwrap();
    let naive = naive_forward::<K>(boxes, dx, params);
    assert_eq!(fast.shape(), &[nb, no, ni, ni, ni]);
    let ef = rel_err(&fast, &naive);
    assert!(
        ef < 1e-14,
        "{} N={n}: forward vs naive {ef:e}",
        K::INFO.name
    );

    let w = rng.array5([nb, no, ni, ni, ni], -1.0, 1.0);
    let grad = cpu::adjoint::<K>(boxes, dx, params, w.view()).unwrap();
    let grad_naive = naive_adjoint::<K>(boxes, dx, params, w.view());
    assert_eq!(grad.shape(), boxes.data.shape());
    let ea = rel_err(&grad, &grad_naive);
    assert!(
        ea < 1e-14,
        "{} N={n}: adjoint vs naive {ea:e}",
        K::INFO.name
    );

    // Dot test of the whole executor against forward-mode duals: <J v, w> = <v, J^T w>.
    let v = rng.array5([nb, boxes.vars.len(), n, n, n], -1.0, 1.0);
    let jv = dual_jvp::<K>(boxes, &v, dx, params);
    let lhs = (&jv * &w).sum();
    let rhs = (&v * &grad).sum();
    let rel = (lhs - rhs).abs() / rhs.abs();
    assert!(
        rel < 1e-12,
        "{} N={n}: <Jv,w> = {lhs}, <v,J^T w> = {rhs}, rel {rel:e}",
        K::INFO.name
    );

    // The dual path agrees with central finite differences of the executor.
    let h = 1e-6;
    let shifted = |sgn: f64| {
        let b = Boxes::new(&boxes.data + &(&v * (sgn * h)), boxes.vars.clone()).unwrap();
        cpu::forward::<K>(&b, dx, params).unwrap()
    };
    let fd = (shifted(1.0) - shifted(-1.0)) / (2.0 * h);
    let efd = rel_err(&fd, &jv);
    assert!(
        efd < 1e-6,
        "{} N={n}: finite differences vs duals {efd:e}",
        K::INFO.name
    );
    eprintln!(
        "{} N={n}: forward {ef:.1e}, adjoint {ea:.1e}, dot {rel:.1e}, fd {efd:.1e}",
        K::INFO.name
    );
}

#[test]
fn executor_matches_naive_loops_and_duals() {
    check_forward_and_adjoint::<Toy4>(12, 1);
    check_forward_and_adjoint::<Toy6>(14, 2);
}

gr_core::constraint! {
    /// Advection of a scalar and of a vector by `v`, with dissipation (every kind of 1-D
    /// stencil, along every axis, in one kernel).
    pub struct AdvectToy;
    order 4;
    fields { a, v^i, w^i }
    params { p = 1.7, sigma = 0.4 }
    dissipation(sigma) except v;
    dt a = advec(v) a + p a d_k v^k;
    dt v^i = advec(v) w^i - a v^i;
    dt w^i = advec(w) a w^i + a d_k v^i v^k;
}

#[test]
fn advection_and_dissipation_kernels_match_naive_loops_and_duals() {
    assert_eq!(AdvectToy::INFO.ghost(), 3);
    assert_eq!(
        AdvectToy::INFO.outputs,
        ["a", "v1", "v2", "v3", "w1", "w2", "w3"]
    );
    let mut rng = Rng(60);
    // Interior 10 (chunks), 15 (overlapping last chunk), 3 (one point at a time); the
    // advecting vectors change sign all over the boxes.
    for n in [16, 21, 9] {
        let data = rng.array5([2, 7, n, n, n], -1.0, 1.0);
        let vars = ["a", "v1", "v2", "v3", "w1", "w2", "w3"].map(String::from);
        let boxes = Boxes::new(data, vars.to_vec()).unwrap();
        check_kernel::<AdvectToy>(&boxes, 0.21, &[1.7, 0.4], &mut rng);
    }
}

#[test]
fn ccz4_and_bssn_rhs_kernels_match_naive_loops_and_duals() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/random_state/random_state.dat"
    );
    let boxes = gr_core::grtl::read(std::path::Path::new(path), 16).unwrap();
    let mut rng = Rng(61);
    let params = |info: &KernelInfo| info.param_defaults.to_vec();
    use gr_core::ccz4_rhs::{BssnRhs, Ccz4Rhs};
    check_kernel::<Ccz4Rhs>(&boxes, 0.0625, &params(&Ccz4Rhs::INFO), &mut rng);
    check_kernel::<BssnRhs>(&boxes, 0.0625, &params(&BssnRhs::INFO), &mut rng);
}

// ---------------------------------------------------------------------------------------------
// (d) Chunking: full chunks, the overlapping last chunk, the scalar fallback

#[test]
fn chunk_overlap_and_scalar_fallback() {
    // Fourth order: interior 12 (chunks at 0 and 4), 19 (0, 8, 11), 3 (scalar), 8 (one chunk),
    // 6 (scalar pointwise, SIMD gather over the 10 points of a box row).
    for (n, seed) in [(16, 10), (23, 11), (7, 12), (12, 13), (10, 14)] {
        check_forward_and_adjoint::<Toy4>(n, seed);
    }
    // Sixth order: interior 10 (0, 2), 1 (scalar), 17 (0, 8, 9).
    for (n, seed) in [(16, 20), (7, 21), (23, 22)] {
        check_forward_and_adjoint::<Toy6>(n, seed);
    }
}

#[test]
fn every_derivative_kind_matches_naive_loops_and_duals() {
    // Fourth order: interior 8 (one chunk), 15 (0, 7), 3 (scalar); sixth: 8, 17, 1.
    for (n, seed) in [(12, 40), (19, 41), (7, 42)] {
        check_forward_and_adjoint::<Full4>(n, seed);
    }
    for (n, seed) in [(14, 43), (23, 44), (7, 45)] {
        check_forward_and_adjoint::<Full6>(n, seed);
    }
}

/// One box under pools of 1, 2 and 3 threads: the adjoint splits it into 1, 2 and 3 blocks of
/// rows, which recompute their neighbours' rows; the gradients must agree bit for bit, and
/// with the naive loops.
fn check_blocks<K: PointKernel>(n: usize, seed: u64) {
    let mut rng = Rng(seed);
    let dx = 0.11;
    let boxes = toy_boxes(&mut rng, 1, n);
    let ni = interior(K::INFO.order, n);
    let w = rng.array5([1, 2, ni, ni, ni], -1.0, 1.0);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| cpu::adjoint::<K>(&boxes, dx, &P, w.view()).unwrap())
    };
    let g1 = run(1);
    for threads in [2, 3] {
        assert_eq!(
            run(threads),
            g1,
            "{} N={n}: adjoint differs between 1 and {threads} threads",
            K::INFO.name
        );
    }
    let e = rel_err(&g1, &naive_adjoint::<K>(&boxes, dx, &P, w.view()));
    assert!(e < 1e-14, "{} N={n}: adjoint vs naive {e:e}", K::INFO.name);
}

#[test]
fn blocks_of_rows_do_not_change_the_adjoint() {
    check_blocks::<Full4>(48, 50);
    check_blocks::<Full6>(50, 51);
    check_blocks::<Toy4>(49, 52);
}

#[test]
fn non_standard_layouts_give_the_same_results() {
    let mut rng = Rng(7);
    let (n, dx) = (13, 0.2);
    let boxes = toy_boxes(&mut rng, 2, n);
    let ni = interior(StencilOrder::Fourth, n);
    let w = rng.array5([2, 2, ni, ni, ni], -1.0, 1.0);
    let f = cpu::forward::<Toy4>(&boxes, dx, &P).unwrap();
    let g = cpu::adjoint::<Toy4>(&boxes, dx, &P, w.view()).unwrap();

    // Column-major copies, put into the public fields directly.
    let mut data_f = Array5::zeros(boxes.data.raw_dim().f());
    data_f.assign(&boxes.data);
    let mut w_f = Array5::zeros(w.raw_dim().f());
    w_f.assign(&w);
    let boxes_f = Boxes {
        data: data_f,
        vars: boxes.vars.clone(),
    };
    assert_eq!(cpu::forward::<Toy4>(&boxes_f, dx, &P).unwrap(), f);
    assert_eq!(
        cpu::adjoint::<Toy4>(&boxes_f, dx, &P, w_f.view()).unwrap(),
        g
    );
}

/// The forward pass of some of the boxes writes those boxes' values of the whole pass, bit
/// for bit, leaves the other boxes of the output as they were, and refuses repeated or
/// missing boxes and an output of the wrong shape.
#[test]
fn forward_of_some_boxes_equals_the_whole_pass() {
    let mut rng = Rng(8);
    let (n, dx) = (12, 0.2);
    let boxes = toy_boxes(&mut rng, 5, n);
    let whole = cpu::forward::<Toy4>(&boxes, dx, &P).unwrap();
    let mut out = Array5::from_elem(whole.raw_dim(), f64::NAN);
    cpu::forward_into::<Toy4>(&boxes, &[3, 0], dx, &P, out.view_mut()).unwrap();
    for b in 0..5 {
        let (got, want) = (out.index_axis(Axis(0), b), whole.index_axis(Axis(0), b));
        if b == 0 || b == 3 {
            assert_eq!(got, want, "box {b}");
        } else {
            assert!(got.iter().all(|v| v.is_nan()), "box {b} was written");
        }
    }
    cpu::forward_into::<Toy4>(&boxes, &[1, 2, 4], dx, &P, out.view_mut()).unwrap();
    assert_eq!(out, whole);

    for (which, says) in [
        (&[1, 1][..], "box 1 is listed twice"),
        (&[5], "box 5 is out of range"),
    ] {
        let e = cpu::forward_into::<Toy4>(&boxes, which, dx, &P, out.view_mut()).unwrap_err();
        assert!(e.to_string().contains(says), "{e}");
    }
    let mut small = Array5::zeros((4, 2, 8, 8, 8));
    let e = cpu::forward_into::<Toy4>(&boxes, &[0], dx, &P, small.view_mut()).unwrap_err();
    assert!(e.to_string().contains("[5, 2, 8, 8, 8]"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// (e) Errors

#[test]
fn errors_are_clear() {
    let mut rng = Rng(3);
    let boxes = toy_boxes(&mut rng, 1, 10);
    let ni = interior(StencilOrder::Fourth, 10);

    // Missing field.
    let no_b = Boxes::new(
        boxes.data.slice(s![.., 1..3, .., .., ..]).to_owned(),
        vec!["c".into(), "a".into()],
    )
    .unwrap();
    match cpu::forward::<Toy4>(&no_b, 0.1, &P) {
        Err(e @ GrError::MissingField { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("'b'") && msg.contains("c, a") && msg.contains("Toy4"),
                "{msg}"
            );
        }
        other => panic!("expected MissingField, got {other:?}"),
    }
    let w = Array5::zeros((1, 2, ni, ni, ni));
    assert!(matches!(
        cpu::adjoint::<Toy4>(&no_b, 0.1, &P, w.view()),
        Err(GrError::MissingField { .. })
    ));

    // Wrong number of parameters.
    for params in [&[][..], &[1.0, 2.0][..]] {
        match cpu::forward::<Toy4>(&boxes, 0.1, params) {
            Err(e @ GrError::InvalidParameter { .. }) => {
                let msg = e.to_string();
                assert!(msg.contains("1 parameter(s) [p]"), "{msg}");
                assert!(msg.contains(&format!("got {}", params.len())), "{msg}");
            }
            other => panic!("expected InvalidParameter, got {other:?}"),
        }
    }
    assert!(matches!(
        cpu::adjoint::<Toy4>(&boxes, 0.1, &[], w.view()),
        Err(GrError::InvalidParameter { .. })
    ));

    // Bad dx.
    for dx in [0.0, -0.1, f64::NAN, f64::INFINITY] {
        match cpu::forward::<Toy4>(&boxes, dx, &P) {
            Err(e @ GrError::InvalidParameter { .. }) => assert!(e.to_string().contains("dx")),
            other => panic!("expected InvalidParameter for dx = {dx}, got {other:?}"),
        }
    }

    // out_bar of the wrong shape.
    for shape in [
        (1, 2, ni, ni, ni + 1),
        (2, 2, ni, ni, ni),
        (1, 1, ni, ni, ni),
    ] {
        let bad = Array5::zeros(shape);
        match cpu::adjoint::<Toy4>(&boxes, 0.1, &P, bad.view()) {
            Err(e @ GrError::Shape { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains("out_bar") && msg.contains("[1, 2, 6, 6, 6]"),
                    "{msg}"
                );
            }
            other => panic!("expected Shape, got {other:?}"),
        }
    }

    // Boxes without an interior.
    let tiny = toy_boxes(&mut rng, 1, 4);
    assert!(matches!(
        cpu::forward::<Toy4>(&tiny, 0.1, &P),
        Err(GrError::Shape { .. })
    ));
    let small = toy_boxes(&mut rng, 1, 6);
    assert!(cpu::forward::<Toy4>(&small, 0.1, &P).is_ok());
    assert!(matches!(
        cpu::forward::<Toy6>(&small, 0.1, &P),
        Err(GrError::Shape { .. })
    ));

    // Inconsistent public fields: names that do not match the variable axis.
    let broken = Boxes {
        data: boxes.data.clone(),
        vars: vec!["a".into(), "b".into()],
    };
    assert!(matches!(
        cpu::forward::<Toy4>(&broken, 0.1, &P),
        Err(GrError::Shape { .. })
    ));

    // Stencil constructors and reference operators.
    assert!(matches!(
        Stencil::d1(StencilOrder::Fourth, 3, 0.1),
        Err(GrError::InvalidParameter { .. })
    ));
    assert!(matches!(
        Stencil::d2(StencilOrder::Sixth, 0, 5, 0.1),
        Err(GrError::InvalidParameter { .. })
    ));
    assert!(matches!(
        Stencil::d1(StencilOrder::Fourth, 0, 0.0),
        Err(GrError::InvalidParameter { .. })
    ));
    let st = Stencil::d2(StencilOrder::Fourth, 0, 1, 0.1).unwrap();
    let f = Array3::<f64>::zeros((8, 8, 8));
    let mut wrong = Array3::<f64>::zeros((4, 4, 5));
    assert!(matches!(
        st.apply(f.view(), wrong.view_mut()),
        Err(GrError::Shape { .. })
    ));
    let mut full = Array3::<f64>::zeros((8, 8, 8));
    assert!(matches!(
        st.apply_transposed(wrong.view(), full.view_mut()),
        Err(GrError::Shape { .. })
    ));
    let mut out = Array3::<f64>::zeros((0, 0, 0));
    assert!(matches!(
        st.apply(Array3::<f64>::zeros((4, 4, 4)).view(), out.view_mut()),
        Err(GrError::Shape { .. })
    ));
}

#[test]
fn stencil_taps_are_grchombos() {
    let st = Stencil::d1(StencilOrder::Fourth, 1, 0.5).unwrap();
    assert_eq!(st.scale(), 2.0);
    assert_eq!(
        st.taps(),
        &[
            ([0, -2, 0], 1.0 / 12.0),
            ([0, -1, 0], -2.0 / 3.0),
            ([0, 1, 0], 2.0 / 3.0),
            ([0, 2, 0], -1.0 / 12.0)
        ]
    );
    let st = Stencil::d2(StencilOrder::Fourth, 2, 2, 0.5).unwrap();
    assert_eq!(st.scale(), 4.0);
    let w: Vec<f64> = st.taps().iter().map(|t| t.1).collect();
    assert_eq!(w, [-1.0 / 12.0, 4.0 / 3.0, -2.5, 4.0 / 3.0, -1.0 / 12.0]);
    // Mixed: 16 off-centre taps, weights ±(1, 8, 64)/144, symmetric in (a, b).
    let m = Stencil::d2(StencilOrder::Fourth, 0, 2, 1.0).unwrap();
    assert_eq!(m.taps().len(), 16);
    let w = |o: [i32; 3]| m.taps().iter().find(|t| t.0 == o).unwrap().1;
    assert_eq!(w([-2, 0, -2]), 1.0 / 144.0);
    assert_eq!(w([-2, 0, -1]), -8.0 / 144.0);
    assert_eq!(w([2, 0, -1]), 8.0 / 144.0);
    assert_eq!(w([1, 0, -1]), -64.0 / 144.0);
    assert_eq!(w([1, 0, 1]), 64.0 / 144.0);
    let m20 = Stencil::d2(StencilOrder::Fourth, 2, 0, 1.0).unwrap();
    let mut a: Vec<_> = m.taps().to_vec();
    let mut b: Vec<_> = m20.taps().to_vec();
    a.sort_by_key(|t| t.0);
    b.sort_by_key(|t| t.0);
    assert_eq!(a, b);
    assert_eq!(
        Stencil::d2(StencilOrder::Sixth, 0, 1, 1.0)
            .unwrap()
            .taps()
            .len(),
        36
    );
    assert_eq!(
        Stencil::d1(StencilOrder::Sixth, 0, 1.0)
            .unwrap()
            .taps()
            .len(),
        6
    );
    assert_eq!(
        Stencil::d2(StencilOrder::Sixth, 1, 1, 1.0)
            .unwrap()
            .taps()
            .len(),
        7
    );
}

#[test]
fn results_do_not_depend_on_the_number_of_threads() {
    let mut rng = Rng(99);
    let (n, dx) = (19, 0.1);
    let boxes = toy_boxes(&mut rng, 5, n);
    let ni = interior(StencilOrder::Fourth, n);
    let w = rng.array5([5, 2, ni, ni, ni], -1.0, 1.0);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            (
                cpu::forward::<Toy4>(&boxes, dx, &P).unwrap(),
                cpu::adjoint::<Toy4>(&boxes, dx, &P, w.view()).unwrap(),
            )
        })
    };
    let (f1, g1) = run(1);
    let (f3, g3) = run(3);
    assert_eq!(f1, f3, "forward differs between 1 and 3 threads");
    assert_eq!(g1, g3, "adjoint differs between 1 and 3 threads");
}
