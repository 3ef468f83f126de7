//! Interpolation (`gr_core::interp`): the PyInterpX goldens of the shared random state
//! (`../shared/data/README.md` §5) with both weight kinds, every kernel against
//! `interp_stencils.json`, exactness on polynomials (and failure one degree higher),
//! convergence, dot-product tests of the transpose, the tape node in a composed loss, and the
//! errors.

use std::fs;
use std::path::{Path, PathBuf};

use gr_core::ccz4::Ricci;
use gr_core::interp::{Interp, Method, Weights};
use gr_core::loss::Loss;
use gr_core::rng::SplitMix64;
use gr_core::tape::Tape;
use gr_core::{grtl, npy, Boxes, GrError};
use ndarray::{s, Array5, ArrayD, Axis};
use serde_json::Value;

const LS_EXACT: Method = Method::LeastSquares {
    weights: Weights::Exact,
};
const LS_PYINTERPX: Method = Method::LeastSquares {
    weights: Weights::PyInterpX,
};
const METHODS: [Method; 3] = [LS_EXACT, LS_PYINTERPX, Method::Lagrange4];

fn data_file(rel: &str) -> PathBuf {
    let p = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data")).join(rel);
    assert!(p.is_file(), "test data {} not found", p.display());
    p
}

/// Box 0 of the random state (N = 16, 25 variables).
fn random_box0() -> Boxes {
    let b = grtl::read(&data_file("random_state/random_state.dat"), 16).unwrap();
    Boxes::new(b.data.slice(s![0..1, .., .., .., ..]).to_owned(), b.vars).unwrap()
}

/// max |a − b| / max |b|.
fn rel_diff(a: &ArrayD<f64>, b: &ArrayD<f64>) -> f64 {
    assert_eq!(a.shape(), b.shape());
    let d = a
        .iter()
        .zip(b)
        .fold(0.0_f64, |m, (x, y)| m.max((x - y).abs()));
    let s = b.iter().fold(0.0_f64, |m, y| m.max(y.abs()));
    d / s
}

fn interp(method: Method, factor: usize, align: bool) -> Interp {
    Interp::new(method, factor, align).unwrap()
}

fn random_array(rng: &mut SplitMix64, shape: (usize, usize, usize, usize, usize)) -> Array5<f64> {
    Array5::from_shape_simple_fn(shape, || rng.uniform(-1.0, 1.0))
}

fn dot(a: &Array5<f64>, b: &Array5<f64>) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

// ---------------------------------------------------------------------------------------------
// Goldens

/// The golden of box 0 for factor 2, axes (var, x, y, z) like our (box 0, var, x, y, z).
fn golden(align: bool, exact: bool) -> ArrayD<f64> {
    let suffix = if exact { "_exactweights" } else { "" };
    let name = format!(
        "random_state/random_state_interp_f2_align{}{suffix}.npy",
        if align { "True" } else { "False" }
    );
    let g = npy::read_f64(&data_file(&name)).unwrap();
    assert_eq!(g.shape(), &[25, 22, 22, 22]);
    g
}

fn ours(method: Method, align: bool) -> ArrayD<f64> {
    let out = interp(method, 2, align).apply(&random_box0()).unwrap();
    assert_eq!(out.data.shape(), &[1, 25, 22, 22, 22]);
    assert_eq!(out.vars, random_box0().vars);
    out.data.index_axis(Axis(0), 0).to_owned().into_dyn()
}

#[test]
fn exact_weights_match_the_exactweights_goldens() {
    for align in [false, true] {
        let d = rel_diff(&ours(LS_EXACT, align), &golden(align, true));
        println!("align {align}: exact weights vs _exactweights golden: {d:.2e}");
        assert!(d < 1e-12, "align {align}: {d:e}");
    }
}

#[test]
fn pyinterpx_weights_match_the_pyinterpx_goldens() {
    for align in [false, true] {
        let d = rel_diff(&ours(LS_PYINTERPX, align), &golden(align, false));
        println!("align {align}: PyInterpX weights vs PyInterpX golden: {d:.2e}");
        // The README's independent implementation with these kernels: 1.9e-15 / 2.1e-15.
        assert!(d < 1e-14, "align {align}: {d:e}");
    }
}

/// The goldens tell the two weight kinds apart (the f32 rounding is ~1e-9 of the values), so
/// the two tests above can fail.
#[test]
fn the_goldens_distinguish_the_weight_kinds() {
    for align in [false, true] {
        let d = rel_diff(&ours(LS_EXACT, align), &golden(align, false));
        let e = rel_diff(&ours(LS_PYINTERPX, align), &golden(align, true));
        println!(
            "align {align}: exact vs PyInterpX golden {d:.2e}, PyInterpX vs exact golden {e:.2e}"
        );
        assert!(d > 1e-10 && e > 1e-10, "align {align}: {d:e} {e:e}");
    }
}

/// With align_corners the sub-position (0, 0, 0) copies the input bit for bit (README §5),
/// for both weight kinds; Lagrange4 does so through its weights [0, 1, 0, 0].
#[test]
fn align_corners_copies_the_base_points() {
    let b = random_box0();
    let base = b.data.slice(s![.., .., 2..13, 2..13, 2..13]);
    for method in METHODS {
        let out = interp(method, 2, true).apply(&b).unwrap();
        assert_eq!(
            out.data.slice(s![.., .., ..;2, ..;2, ..;2]),
            base,
            "{method:?}"
        );
    }
    let out = interp(Method::Lagrange4, 4, true).apply(&b).unwrap();
    assert_eq!(out.data.slice(s![.., .., ..;4, ..;4, ..;4]), base);
}

// ---------------------------------------------------------------------------------------------
// Kernels

fn stencils_json() -> Value {
    let text = fs::read_to_string(data_file("random_state/interp_stencils.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn flat(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(flat).collect(),
        Value::Number(x) => vec![x.as_f64().unwrap()],
        other => panic!("not a number: {other}"),
    }
}

#[test]
fn kernels_match_interp_stencils_json() {
    let json = stencils_json();
    for align in [false, true] {
        let config = &json["configs"][format!("f2_align{}", if align { "True" } else { "False" })];
        let positions = flat(&config["subcell_positions"]);
        for method in [LS_EXACT, LS_PYINTERPX] {
            let it = interp(method, 2, align);
            assert_eq!(it.subcell_positions(), positions);
            let subs = config["subpositions"].as_array().unwrap();
            assert_eq!(subs.len(), 8);
            for sub in subs {
                let r: Vec<usize> = flat(&sub["r"]).iter().map(|&x| x as usize).collect();
                let key = if method == LS_EXACT {
                    "kernel_exact"
                } else {
                    "kernel_pyinterpx"
                };
                let expected = flat(&sub[key]);
                let k = it.kernel([r[0], r[1], r[2]]).unwrap();
                assert_eq!(k.shape(), &[6, 6, 6]);
                for (i, (&a, &b)) in k.iter().zip(&expected).enumerate() {
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "{method:?} align {align} r {r:?} entry {i}: {a:e} vs {b:e}"
                    );
                }
                assert_eq!(sub["delta"].as_bool(), Some(align && r == [0, 0, 0]));
            }
        }
    }
}

/// Kernel sums: exact kernels sum to 1 to rounding; PyInterpX's f32 kernels do not
/// (README: up to 1.2e-9 / 1.3e-8 for factor 2); Lagrange4's are exact too.
#[test]
fn kernel_sums() {
    for factor in [2, 4] {
        for align in [false, true] {
            for method in METHODS {
                let it = interp(method, factor, align);
                let mut worst = 0.0_f64;
                for rx in 0..factor {
                    for ry in 0..factor {
                        for rz in 0..factor {
                            let s: f64 = it.kernel([rx, ry, rz]).unwrap().sum();
                            worst = worst.max((s - 1.0).abs());
                        }
                    }
                }
                if method == LS_PYINTERPX {
                    assert!(
                        worst > 1e-10 && worst < 1e-7,
                        "{method:?} F={factor}: {worst:e}"
                    );
                } else {
                    assert!(
                        worst < 1e-15,
                        "{method:?} F={factor} align {align}: {worst:e}"
                    );
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Index map and placement

#[test]
fn index_map_and_placement() {
    // README §5: output 2o + r at input index coordinate 2 + o + p_r.
    for (align, p) in [(false, [0.25, 0.75]), (true, [0.0, 0.5])] {
        let it = interp(LS_EXACT, 2, align);
        assert_eq!(it.output_len(16).unwrap(), 22);
        for o in 0..11 {
            for (r, &pr) in p.iter().enumerate() {
                assert_eq!(it.index_coordinate(2 * o + r), 2.0 + o as f64 + pr);
            }
        }
        let origin = [2.449693887068463, 2.2059848172588, 2.6057124100869604];
        let dx = 1.0 / 16.0;
        let o = it.output_origin(origin, dx);
        for a in 0..3 {
            assert_eq!(o[a], origin[a] + dx * (2.0 + p[0]));
        }
        assert_eq!(it.output_dx(dx), dx / 2.0);
    }
    // Factor 4: PyInterpX's linspace(0, 1, 4, endpoint=False) (+ 1/8 without align_corners).
    assert_eq!(
        interp(LS_EXACT, 4, true).subcell_positions(),
        [0.0, 0.25, 0.5, 0.75]
    );
    assert_eq!(
        interp(LS_EXACT, 4, false).subcell_positions(),
        [0.125, 0.375, 0.625, 0.875]
    );
    let it = interp(Method::Lagrange4, 4, false);
    assert_eq!(it.output_len(16).unwrap(), 44);
    assert_eq!(it.index_coordinate(5), 2.0 + 5.5 / 4.0);
}

// ---------------------------------------------------------------------------------------------
// Polynomials

/// One box of `n³` points and 2 variables: variable 0 is `f` at the index coordinates, variable
/// 1 is `−2 f`.
fn sampled(n: usize, f: &dyn Fn(f64, f64, f64) -> f64) -> Boxes {
    let mut d = Array5::zeros((1, 2, n, n, n));
    for ((_, v, i, j, k), x) in d.indexed_iter_mut() {
        let y = f(i as f64, j as f64, k as f64);
        *x = if v == 0 { y } else { -2.0 * y };
    }
    Boxes::new(d, vec!["u".into(), "w".into()]).unwrap()
}

/// max |interpolated − f at the output points| / max |f at the output points|.
fn poly_error(it: &Interp, n: usize, f: &dyn Fn(f64, f64, f64) -> f64) -> f64 {
    let out = it.apply(&sampled(n, f)).unwrap();
    let m = it.output_len(n).unwrap();
    let (mut err, mut scale) = (0.0_f64, 0.0_f64);
    for ((_, v, a, b, c), &y) in out.data.indexed_iter() {
        let (x1, x2, x3) = (
            it.index_coordinate(a),
            it.index_coordinate(b),
            it.index_coordinate(c),
        );
        assert!(a < m && b < m && c < m);
        let exact = f(x1, x2, x3) * if v == 0 { 1.0 } else { -2.0 };
        err = err.max((y - exact).abs());
        scale = scale.max(exact.abs());
    }
    err / scale
}

/// A random polynomial of degree ≤ `deg` in each variable (all `(deg+1)³` monomials), in the
/// shifted coordinate `(i − 6)/4`.
fn random_poly(seed: u64, deg: i32) -> impl Fn(f64, f64, f64) -> f64 {
    let mut rng = SplitMix64(seed);
    let c: Vec<f64> = (0..(deg + 1).pow(3))
        .map(|_| rng.uniform(-1.0, 1.0))
        .collect();
    move |x, y, z| {
        let (x, y, z) = ((x - 6.0) / 4.0, (y - 6.0) / 4.0, (z - 6.0) / 4.0);
        let mut s = 0.0;
        for a in 0..=deg {
            for b in 0..=deg {
                for d in 0..=deg {
                    s += c[((a * (deg + 1) + b) * (deg + 1) + d) as usize]
                        * x.powi(a)
                        * y.powi(b)
                        * z.powi(d);
                }
            }
        }
        s
    }
}

#[test]
fn exact_on_cubics_not_on_quartics() {
    let cubic = random_poly(11, 3);
    for factor in [2, 4] {
        for align in [false, true] {
            for method in [LS_EXACT, Method::Lagrange4] {
                let it = interp(method, factor, align);
                for n in [6, 11] {
                    let e = poly_error(&it, n, &cubic);
                    assert!(
                        e < 1e-13,
                        "{method:?} F={factor} align {align} N={n}: {e:e}"
                    );
                }
                // Degree 4 along one axis only (and everything below), not reproduced.
                let quartic = |x: f64, y: f64, z: f64| cubic(x, y, z) + ((x - 6.0) / 4.0).powi(4);
                let e = poly_error(&it, 11, &quartic);
                assert!(e > 1e-4, "{method:?} F={factor} align {align}: {e:e}");
            }
            // PyInterpX's f32 weights reproduce cubics only to their rounding.
            let e = poly_error(&interp(LS_PYINTERPX, factor, align), 11, &cubic);
            assert!(
                e > 1e-10 && e < 1e-6,
                "PyInterpX F={factor} align {align}: {e:e}"
            );
        }
    }
}

/// On a smooth field both methods converge at 4th order (error ratio → 16 per halving).
#[test]
fn fourth_order_convergence() {
    let n = 16;
    for method in [LS_EXACT, Method::Lagrange4] {
        for align in [false, true] {
            let it = interp(method, 2, align);
            let err = |h: f64| {
                let f = move |x: f64, y: f64, z: f64| {
                    (1.3 * x * h + 0.4).sin() * (0.7 * y * h).cos() * (0.9 * z * h - 0.2).sin()
                };
                let out = it.apply(&sampled(n, &f)).unwrap();
                let mut e = 0.0_f64;
                for ((_, v, a, b, c), &y) in out.data.indexed_iter() {
                    if v == 0 {
                        let (x1, x2, x3) = (
                            it.index_coordinate(a),
                            it.index_coordinate(b),
                            it.index_coordinate(c),
                        );
                        e = e.max((y - f(x1, x2, x3)).abs());
                    }
                }
                e
            };
            let (e1, e2) = (err(0.2), err(0.1));
            let order = (e1 / e2).log2();
            println!("{method:?} align {align}: errors {e1:.3e} {e2:.3e}, order {order:.2}");
            assert!(
                order > 3.7 && order < 4.5,
                "{method:?} align {align}: {order}"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Transpose and tape

#[test]
fn dot_product_tests() {
    let mut rng = SplitMix64(2024);
    for factor in [2, 4] {
        for align in [false, true] {
            for method in METHODS {
                let it = interp(method, factor, align);
                let n = 9;
                let m = it.output_len(n).unwrap();
                let v = random_array(&mut rng, (2, 3, n, n, n));
                let w = random_array(&mut rng, (2, 3, m, m, m));
                let jv = it.apply_array(v.view()).unwrap();
                let jtw = it.transpose(w.view(), n).unwrap();
                assert_eq!(jtw.shape(), v.shape());
                let (a, b) = (dot(&jv, &w), dot(&v, &jtw));
                let rel = (a - b).abs() / b.abs();
                assert!(rel < 1e-12, "{method:?} F={factor} align {align}: {rel:e}");
            }
        }
    }
}

/// Column by column, the transpose is the matrix of the forward map (not only its action on
/// random vectors): entry (o, i) of J equals entry (i, o) of Jᵀ on a small box, to the
/// rounding of the product of three 1-D weights taken in the other order.
#[test]
fn transpose_is_exact_entrywise() {
    for method in METHODS {
        let it = interp(method, 2, true);
        let n = 6;
        let m = it.output_len(n).unwrap();
        let mut e = Array5::zeros((1, 1, n, n, n));
        let mut jt = Array5::zeros((1, 1, m, m, m));
        let mut j_cols = Vec::new();
        for i in 0..n * n * n {
            e.fill(0.0);
            e.as_slice_mut().unwrap()[i] = 1.0;
            j_cols.push(it.apply_array(e.view()).unwrap());
        }
        for o in 0..m * m * m {
            jt.fill(0.0);
            jt.as_slice_mut().unwrap()[o] = 1.0;
            let row = it.transpose(jt.view(), n).unwrap();
            for (i, col) in j_cols.iter().enumerate() {
                let (a, b) = (row.as_slice().unwrap()[i], col.as_slice().unwrap()[o]);
                assert!(
                    (a - b).abs() <= 2.0 * f64::EPSILON * b.abs(),
                    "{method:?} entry ({o}, {i}): {a:e} vs {b:e}"
                );
            }
        }
    }
}

#[test]
fn tape_node_backward_is_the_transpose() {
    let mut rng = SplitMix64(7);
    for method in METHODS {
        let it = interp(method, 2, false);
        let x0 = random_array(&mut rng, (2, 2, 8, 8, 8));
        let mut tape = Tape::new();
        let names = vec!["a".to_string(), "b".to_string()];
        let x = tape
            .input_boxes(Boxes::new(x0.clone(), names.clone()).unwrap(), true)
            .unwrap();
        let y = it.record(&mut tape, x).unwrap();
        assert_eq!(y.shape(), &[2, 2, 6, 6, 6]);
        assert_eq!(tape.names(y).unwrap(), Some(names.as_slice()));
        let w = random_array(&mut rng, (2, 2, 6, 6, 6));
        let g = tape.backward_with(y, w.clone().into_dyn()).unwrap();
        let expected = it.transpose(w.view(), 8).unwrap().into_dyn();
        assert_eq!(g.get(x).unwrap(), &expected);
    }
}

/// The node inside a nonlinear loss: L = mean(y²) + sum(c·y), y = interp(x); the tape's
/// gradient against central differences, and the forward's linearity.
#[test]
fn tape_node_in_a_composed_loss() {
    let mut rng = SplitMix64(99);
    let it = interp(LS_PYINTERPX, 4, true);
    let x0 = random_array(&mut rng, (1, 2, 7, 7, 7));
    let c = random_array(&mut rng, (1, 2, 8, 8, 8)).into_dyn();
    let loss = |x: &Array5<f64>, grad: bool| {
        let mut tape = Tape::new();
        let xv = tape.input(x.clone().into_dyn(), grad).unwrap();
        let y = it.record(&mut tape, xv).unwrap();
        let y2 = tape.square(y).unwrap();
        let l1 = tape.mean(y2).unwrap();
        let cv = tape.constant(c.clone()).unwrap();
        let cy = tape.mul(y, cv).unwrap();
        let l2 = tape.sum(cy).unwrap();
        let l = tape.add(l1, l2).unwrap();
        let g = grad.then(|| tape.backward(l).unwrap().remove(xv).unwrap());
        (tape.scalar(l).unwrap(), g)
    };
    let (_, g) = loss(&x0, true);
    let g = g.unwrap();
    let h = 1e-5;
    for _ in 0..12 {
        let idx = [0, rng.below(2), rng.below(7), rng.below(7), rng.below(7)];
        let mut xp = x0.clone();
        xp[idx] += h;
        let mut xm = x0.clone();
        xm[idx] -= h;
        let fd = (loss(&xp, false).0 - loss(&xm, false).0) / (2.0 * h);
        let ad = g[idx.as_slice()];
        // L is quadratic: the central difference is exact up to rounding (~1e-11 here).
        assert!(
            (fd - ad).abs() < 1e-8 * ad.abs().max(1.0),
            "{idx:?}: {fd} vs {ad}"
        );
    }
    // Linearity of the forward.
    let u = random_array(&mut rng, (1, 2, 7, 7, 7));
    let (a, b) = (0.7, -1.9);
    let lhs = it.apply_array((&x0 * a + &u * b).view()).unwrap();
    let rhs = it.apply_array(x0.view()).unwrap() * a + it.apply_array(u.view()).unwrap() * b;
    let d = rel_diff(&lhs.into_dyn(), &rhs.into_dyn());
    assert!(d < 1e-14, "{d:e}");
}

/// The super-resolution composition of DESIGN.md: coarse box → interpolate → constraint loss
/// on the fine grid (spacing dx/2); the tape's gradient with respect to the coarse box
/// against central differences.
#[test]
fn tape_node_under_the_constraint_loss() {
    let coarse = random_box0();
    let it = interp(LS_EXACT, 2, false);
    let dx = 1.0 / 16.0;
    let opts = Loss::ccz4(Ricci::Evolved);
    let loss = |b: &Boxes, grad: bool| {
        let mut tape = Tape::new();
        let x = tape.input_boxes(b.clone(), grad).unwrap();
        let y = it.record(&mut tape, x).unwrap();
        let l = opts.on_tape(&mut tape, y, it.output_dx(dx)).unwrap();
        let g = grad.then(|| tape.backward(l).unwrap().remove(x).unwrap());
        (tape.scalar(l).unwrap(), g)
    };
    let (_, g) = loss(&coarse, true);
    let g = g.unwrap();
    let gmax = g.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
    let mut rng = SplitMix64(5);
    // The largest entry and a few random ones.
    let largest = g
        .indexed_iter()
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        .map(|(i, _)| [i[0], i[1], i[2], i[3], i[4]])
        .unwrap();
    let mut picks = vec![largest];
    for _ in 0..5 {
        picks.push([
            0,
            rng.below(25),
            rng.below(16),
            rng.below(16),
            rng.below(16),
        ]);
    }
    let h = 1e-6;
    for idx in picks {
        let mut bp = coarse.clone();
        bp.data[idx] += h;
        let mut bm = coarse.clone();
        bm.data[idx] -= h;
        let fd = (loss(&bp, false).0 - loss(&bm, false).0) / (2.0 * h);
        let ad = g[idx.as_slice()];
        assert!(
            (fd - ad).abs() < 1e-6 * gmax,
            "{idx:?}: fd {fd} vs tape {ad} (max {gmax})"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Errors

#[test]
fn errors() {
    for f in [0, 1, 3, 6, 8] {
        let e = Interp::new(LS_EXACT, f, false).unwrap_err();
        assert!(matches!(e, GrError::InvalidParameter { .. }), "{e}");
        assert!(e.to_string().contains("2 and 4"), "{e}");
    }
    let it = interp(LS_EXACT, 2, false);
    let small = Array5::zeros((1, 1, 5, 5, 5));
    let e = it.apply_array(small.view()).unwrap_err();
    assert!(e.to_string().contains("N >= 6"), "{e}");
    let skew = Array5::zeros((1, 1, 8, 8, 7));
    assert!(matches!(
        it.apply_array(skew.view()).unwrap_err(),
        GrError::Shape { .. }
    ));
    let g = Array5::zeros((1, 1, 6, 6, 6));
    assert!(matches!(
        it.transpose(g.view(), 9).unwrap_err(),
        GrError::Shape { .. }
    ));
    assert!(it.transpose(g.view(), 5).is_err());
    assert!(it.kernel([0, 2, 0]).is_err());
    // A tape value that is not 5-D.
    let mut tape = Tape::new();
    let x = tape
        .input(ndarray::arr1(&[1.0, 2.0]).into_dyn(), true)
        .unwrap();
    assert!(matches!(
        it.record(&mut tape, x).unwrap_err(),
        GrError::Shape { .. }
    ));
}
