//! The constraint loss and the reverse-mode tape: the golden loss and gradient of the shared
//! random state (`../shared/data/README.md` §4), central finite differences, num-dual forward
//! mode, the tape against the direct adjoint, every tape operation's backward, the no-grad
//! fast path, and the errors.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use gr_core::ccz4::{self, Ccz4Evolved, Ccz4Metric, Ricci};
use gr_core::loss::{Loss, LossReport, Reduction};
use gr_core::tape::{Tape, Var, MAX_NDIM};
use gr_core::{grtl, npy, Boxes, GrError, PointKernel, Stencil, CCZ4_VARS};
use ndarray::{s, Array, Array5, ArrayD, IxDyn};
use num_dual::Dual64;

const DX: f64 = 1.0 / 16.0;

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
    /// Uniform in 0..n.
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    fn array(&mut self, shape: &[usize]) -> ArrayD<f64> {
        ArrayD::from_shape_simple_fn(IxDyn(shape), || self.uniform(-1.0, 1.0))
    }
}

/// The shared data folder, `<workspace>/../shared/data`.
fn data_file(rel: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(rel);
    assert!(p.is_file(), "test data {} not found", p.display());
    p
}

/// Both boxes of the random state (N = 16, dx = 1/16).
fn random_state() -> Boxes {
    grtl::read(&data_file("random_state/random_state.dat"), 16).unwrap()
}

/// Box `b` of `boxes` alone.
fn one_box(boxes: &Boxes, b: usize) -> Boxes {
    Boxes::new(
        boxes.data.slice(s![b..b + 1, .., .., .., ..]).to_owned(),
        boxes.vars.clone(),
    )
    .unwrap()
}

/// L of box 0 from the golden JSON, checked against its hex form.
fn golden_loss() -> f64 {
    let text = fs::read_to_string(data_file("random_state/random_state_loss_box0.json")).unwrap();
    let j: serde_json::Value = serde_json::from_str(&text).unwrap();
    let l = j["L"].as_f64().unwrap();
    assert_eq!(j["L_hex"].as_str().unwrap(), "0x1.73913618770a5p+9");
    assert_eq!(
        l.to_bits(),
        0x4087_3913_6187_70a5,
        "L does not match its hex form"
    );
    l
}

/// The golden gradient of box 0, as (var, x, y, z) (the file has axes (x, y, z, var)).
fn golden_grad() -> Array<f64, ndarray::Ix4> {
    let g = npy::read_f64(&data_file("random_state/random_state_loss_grad_box0.npy")).unwrap();
    assert_eq!(g.shape(), &[16, 16, 16, 25]);
    g.into_dimensionality::<ndarray::Ix4>()
        .unwrap()
        .permuted_axes([3, 0, 1, 2])
        .as_standard_layout()
        .into_owned()
}

/// `max |a − b| / max |b|`.
fn rel_max<'a>(a: impl IntoIterator<Item = &'a f64>, b: impl IntoIterator<Item = &'a f64>) -> f64 {
    let (mut d, mut m) = (0.0_f64, 0.0_f64);
    for (x, y) in a.into_iter().zip(b) {
        d = d.max((x - y).abs());
        m = m.max(y.abs());
    }
    d / m
}

fn evolved() -> Loss {
    Loss::ccz4(Ricci::Evolved)
}

// ---------------------------------------------------------------------------------------------
// Goldens

#[test]
fn loss_of_box0_matches_the_golden() {
    let golden = golden_loss();
    let boxes = random_state();
    // Box 0 alone, the one-line API.
    let (l, grad) = ccz4::constraint_loss(&one_box(&boxes, 0), DX, Ricci::Evolved).unwrap();
    assert_eq!(grad.shape(), &[1, 25, 16, 16, 16]);
    // The per-box loss of the two-box state, and the tape.
    let (per_box, _) = evolved().per_box(&boxes, DX).unwrap();
    let mut tape = Tape::new();
    let x = tape.input_boxes(one_box(&boxes, 0), true).unwrap();
    let lt = evolved().on_tape(&mut tape, x, DX).unwrap();
    let lt = tape.scalar(lt).unwrap();
    for (what, v) in [
        ("constraint_loss", l),
        ("per_box_loss", per_box[0]),
        ("tape", lt),
    ] {
        let rel = ((v - golden) / golden).abs();
        println!("L(box 0) {what}: {v:?}, golden {golden:?}, rel diff {rel:e}");
        assert!(
            rel <= 1e-13,
            "{what}: L = {v} vs golden {golden}: rel {rel:e}"
        );
    }
}

#[test]
fn gradient_of_box0_matches_the_golden() {
    let golden = golden_grad();
    let boxes = random_state();
    let (_, g1) = ccz4::constraint_loss(&one_box(&boxes, 0), DX, Ricci::Evolved).unwrap();
    let (_, gpb) = evolved().per_box(&boxes, DX).unwrap();
    // The loss of both boxes together: its gradient for box 0 is dL_0/d(box 0) / 2.
    let (_, gt) = ccz4::constraint_loss(&boxes, DX, Ricci::Evolved).unwrap();
    let gt0 = gt.slice(s![0, .., .., .., ..]).mapv(|v| 2.0 * v);
    let max = golden.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    assert!(
        (max - 97.06007366806952).abs() < 1e-10,
        "max |golden| = {max}"
    );
    for (what, g) in [
        ("box 0 alone", g1.slice(s![0, .., .., .., ..]).to_owned()),
        ("per box", gpb.slice(s![0, .., .., .., ..]).to_owned()),
        ("2 x total", gt0),
    ] {
        let rel = rel_max(&g, &golden);
        println!("dL/d(box 0) {what}: max |g - golden| / max |golden| = {rel:e}");
        assert!(rel <= 1e-12, "{what}: rel {rel:e}");
    }
    // Theta, lapse, shift and B do not enter the constraints: their gradient is exactly 0.
    for name in [
        "Theta", "lapse", "shift1", "shift2", "shift3", "B1", "B2", "B3",
    ] {
        let v = boxes.var_index(name).unwrap();
        assert!(
            g1.slice(s![0, v, .., .., ..]).iter().all(|&x| x == 0.0),
            "{name}"
        );
    }
    // The corners with three ghost coordinates are read by no stencil.
    assert!(g1
        .slice(s![0, .., 0..2, 0..2, 0..2])
        .iter()
        .all(|&x| x == 0.0));
}

// ---------------------------------------------------------------------------------------------
// Finite differences and forward mode

#[test]
fn gradient_matches_central_finite_differences() {
    let mut boxes = random_state();
    for ricci in [Ricci::Evolved, Ricci::Metric] {
        let opts = Loss::ccz4(ricci);
        let (_, grad) = ccz4::constraint_loss(&boxes, DX, ricci).unwrap();
        let max = grad.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        let mut rng = Rng(0x5EED_0001 + ricci as u64);
        let mut worst = 0.0_f64;
        for _ in 0..20 {
            // Any box, any of the 18 variables the constraints read, any point (ghosts too).
            let idx = [
                rng.below(2),
                rng.below(18),
                rng.below(16),
                rng.below(16),
                rng.below(16),
            ];
            let x0 = boxes.data[idx];
            let h = 1e-5 * x0.abs().max(0.1);
            let mut at = |x: f64| {
                boxes.data[idx] = x;
                opts.report(&boxes, DX).unwrap().total.loss
            };
            let fd = (at(x0 + h) - at(x0 - h)) / (2.0 * h);
            boxes.data[idx] = x0;
            let err = (fd - grad[idx]).abs() / max;
            worst = worst.max(err);
            assert!(
                err < 1e-6,
                "{ricci:?} {idx:?} ({}): adjoint {} vs FD {fd}: {err:e} of max |grad|",
                CCZ4_VARS[idx[1]],
                grad[idx]
            );
        }
        println!(
            "{ricci:?}: central FD at 20 random entries: max |fd - grad| / max |grad| = {worst:e}"
        );
    }
}

/// `u` at the interior points and the kernel's derivative slots there, box `b`, by the
/// stencil taps, on duals `data + ε v`.
fn dual_loss<K: PointKernel>(boxes: &Boxes, v: &Array5<f64>, dx: f64) -> Dual64 {
    let info = &K::INFO;
    let (nb, n, g) = (boxes.n_boxes(), boxes.n(), info.ghost());
    let ni = n - 2 * g;
    let var = |i: usize| boxes.var_index(info.inputs[i]).unwrap();
    let at = |b: usize, x: usize, p: [i32; 3]| {
        let q = [b, x, p[0] as usize, p[1] as usize, p[2] as usize];
        Dual64::new(boxes.data[q], v[q])
    };
    let stencils: Vec<(usize, Stencil)> = info
        .d1
        .iter()
        .map(|d| (var(d.input), Stencil::of_d1(info.order, d, dx).unwrap()))
        .chain(
            info.d2
                .iter()
                .map(|d| (var(d.input), Stencil::of_d2(info.order, d, dx).unwrap())),
        )
        .collect();
    let (mut sh, mut sm) = (Dual64::from(0.0), Dual64::from(0.0));
    let mut out = vec![Dual64::from(0.0); info.outputs.len()];
    for b in 0..nb {
        for i in g..g + ni {
            for j in g..g + ni {
                for k in g..g + ni {
                    let p = [i as i32, j as i32, k as i32];
                    let u: Vec<Dual64> = (0..info.inputs.len()).map(|x| at(b, var(x), p)).collect();
                    let d: Vec<Dual64> = stencils
                        .iter()
                        .map(|(x, st)| {
                            let mut acc = Dual64::from(0.0);
                            for (o, w) in st.taps() {
                                acc += at(b, *x, [p[0] + o[0], p[1] + o[1], p[2] + o[2]]) * *w;
                            }
                            acc * st.scale()
                        })
                        .collect();
                    let (d1, d2) = d.split_at(info.d1.len());
                    K::forward(&u, d1, d2, &[0.0], &mut out);
                    sh += out[0] * out[0];
                    sm += out[1] * out[1] + out[2] * out[2] + out[3] * out[3];
                }
            }
        }
    }
    let pts = (nb * ni * ni * ni) as f64;
    sh / pts + sm / (3.0 * pts)
}

#[test]
fn directional_derivative_by_dual_numbers_equals_gradient_dot_direction() {
    let boxes = random_state();
    let mut rng = Rng(0xD0A1);
    let v = Array5::from_shape_simple_fn(boxes.data.raw_dim(), || rng.uniform(-1.0, 1.0));
    for ricci in [Ricci::Evolved, Ricci::Metric] {
        let (l, grad) = ccz4::constraint_loss(&boxes, DX, ricci).unwrap();
        let dual = match ricci {
            Ricci::Evolved => dual_loss::<Ccz4Evolved>(&boxes, &v, DX),
            Ricci::Metric => dual_loss::<Ccz4Metric>(&boxes, &v, DX),
        };
        let dot: f64 = grad.iter().zip(&v).map(|(g, d)| g * d).sum();
        let rel = ((dual.eps - dot) / dot).abs();
        let rel_l = ((dual.re - l) / l).abs();
        println!(
            "{ricci:?}: dual dL.v = {:e}, <grad, v> = {dot:e}, rel {rel:e}; L dual vs executor rel {rel_l:e}",
            dual.eps
        );
        assert!(rel < 1e-12, "{ricci:?}: {} vs {dot}: {rel:e}", dual.eps);
        assert!(rel_l < 1e-13, "{ricci:?}: L {} vs {l}", dual.re);
    }
}

// ---------------------------------------------------------------------------------------------
// The loss: reductions, options, the tape, the normalised form

/// `a` and `b` agree to 1e-14 relative in every term.
fn assert_reports_close(a: &LossReport, b: &LossReport) {
    assert_eq!(a.interior_points, b.interior_points);
    assert_eq!(a.per_box.len(), b.per_box.len());
    for (x, y) in a
        .per_box
        .iter()
        .chain([&a.total])
        .zip(b.per_box.iter().chain([&b.total]))
    {
        for (p, q) in [
            (x.mean_h2, y.mean_h2),
            (x.mean_m2, y.mean_m2),
            (x.loss, y.loss),
        ] {
            assert!(((p - q) / q).abs() < 1e-14, "{a:?}\nvs\n{b:?}");
        }
    }
}

#[test]
fn total_and_per_box_losses_are_consistent() {
    let boxes = random_state();
    let opts = evolved();
    let rep = opts.report(&boxes, DX).unwrap();
    assert_eq!(rep.interior_points, 12 * 12 * 12);
    assert_eq!(rep.per_box.len(), 2);
    let mean = (rep.per_box[0].loss + rep.per_box[1].loss) / 2.0;
    assert!(((rep.total.loss - mean) / mean).abs() < 1e-15);
    let (lt, gt) = opts.with_gradient(&boxes, DX, Reduction::Total).unwrap();
    let (lp, gp) = opts.with_gradient(&boxes, DX, Reduction::PerBox).unwrap();
    // The gradient pass computes H and M in the adjoint's code (other multiply-add fusions)
    // and sums them row by row: the same numbers to rounding.
    assert_reports_close(&lt, &rep);
    assert_reports_close(&lp, &rep);
    // Each box's loss depends on that box only, and the total is their mean.
    let rel = rel_max(&gt.mapv(|v| 2.0 * v), &gp);
    assert!(rel < 1e-15, "{rel:e}");
    // Box 1 alone gives box 1's per-box loss and gradient.
    let (l1, g1) = ccz4::constraint_loss(&one_box(&boxes, 1), DX, Ricci::Evolved).unwrap();
    assert!(((l1 - rep.per_box[1].loss) / l1).abs() < 1e-15);
    assert!(
        rel_max(
            g1.slice(s![0, .., .., .., ..]),
            gp.slice(s![1, .., .., .., ..])
        ) < 1e-15
    );
}

#[test]
fn weights_and_lambda_enter_as_documented() {
    let boxes = one_box(&random_state(), 0);
    let base = evolved().report(&boxes, DX).unwrap().total;
    let (wh, wm) = (0.25, 3.0);
    let opts = evolved().weights(wh, wm);
    let t = opts.report(&boxes, DX).unwrap().total;
    assert_eq!((t.mean_h2, t.mean_m2), (base.mean_h2, base.mean_m2));
    assert_eq!(t.loss, wh * base.mean_h2 + wm * base.mean_m2);
    // The gradient is linear in the weights.
    let (_, gh) = evolved()
        .weights(1.0, 0.0)
        .value_and_gradient(&boxes, DX)
        .unwrap();
    let (_, gm) = evolved()
        .weights(0.0, 1.0)
        .value_and_gradient(&boxes, DX)
        .unwrap();
    let (_, g) = opts.value_and_gradient(&boxes, DX).unwrap();
    assert!(rel_max(&g, &(&gh * wh + &gm * wm)) < 1e-14);
    // Λ shifts H by −2Λ and leaves M alone.
    let lam = 0.7;
    let c0 = ccz4::constraints(&boxes, DX, Ricci::Evolved, 0.0).unwrap();
    let tl = evolved()
        .param("Lambda", lam)
        .unwrap()
        .report(&boxes, DX)
        .unwrap()
        .total;
    let h = c0.slice(s![.., 0, .., .., ..]);
    let expect = h.mapv(|v| (v - 2.0 * lam).powi(2)).mean().unwrap();
    assert!(((tl.mean_h2 - expect) / expect).abs() < 1e-13);
    assert_eq!(tl.mean_m2, base.mean_m2);
}

#[test]
fn tape_and_direct_adjoint_agree() {
    let boxes = random_state();
    for ricci in [Ricci::Evolved, Ricci::Metric] {
        let opts = Loss::ccz4(ricci)
            .weights(0.3, 2.0)
            .param("Lambda", 0.1)
            .unwrap();
        let (l, g) = opts.value_and_gradient(&boxes, DX).unwrap();
        let mut tape = Tape::new();
        let x = tape.input_boxes(boxes.clone(), true).unwrap();
        let lv = opts.on_tape(&mut tape, x, DX).unwrap();
        assert_eq!(lv.shape(), &[] as &[usize]);
        let grads = tape.backward(lv).unwrap();
        let gt = grads.get(x).unwrap();
        let rl = ((tape.scalar(lv).unwrap() - l) / l).abs();
        let rg = rel_max(gt, &g.clone().into_dyn());
        println!("{ricci:?}: tape vs direct: loss rel {rl:e}, gradient rel {rg:e}");
        assert!(rl < 1e-14 && rg < 1e-14, "{rl:e} {rg:e}");
        // Nodes: input, constraint, 2 slices, 2 squares, 2 means, 2 scales, add.
        assert_eq!(tape.stats().backward_nodes, 10);
    }
}

#[test]
fn super_resolution_step_composes_on_the_tape() {
    // y = x + m·s·δx, L = constraint_loss(y): the gradient with respect to δx is
    // m·s·dL/dy, and with respect to x it is dL/dy.
    let boxes = one_box(&random_state(), 0);
    let mut rng = Rng(77);
    let delta = rng.array(boxes.data.shape()).mapv(|v| 1e-3 * v);
    let mut mask = ArrayD::zeros(IxDyn(&[1, 25, 1, 1, 1]));
    mask.slice_mut(s![0, 0..14, 0, 0, 0]).fill(1.0);
    let s_scale = 0.5;
    let mut tape = Tape::new();
    let x = tape.input_boxes(boxes.clone(), false).unwrap();
    let dx_var = tape.input(delta.clone(), true).unwrap();
    let md = tape.mask_mul(dx_var, mask.clone()).unwrap();
    let smd = tape.scale(md, s_scale).unwrap();
    let y = tape.add(x, smd).unwrap();
    assert_eq!(tape.names(y).unwrap().unwrap()[0], "chi");
    let l = evolved().on_tape(&mut tape, y, DX).unwrap();
    let grads = tape.backward(l).unwrap();
    assert!(grads.get(x).is_none(), "x is a constant");
    let gd = grads.get(dx_var).unwrap();
    // Direct: the loss of y and its gradient.
    let ydata = &boxes.data.view().into_dyn() + &(&delta * &mask * s_scale);
    let yb = Boxes::new(ydata.into_dimensionality().unwrap(), boxes.vars.clone()).unwrap();
    let (ly, gy) = ccz4::constraint_loss(&yb, DX, Ricci::Evolved).unwrap();
    assert!(((tape.scalar(l).unwrap() - ly) / ly).abs() < 1e-14);
    let expect = &gy.into_dyn() * &mask.broadcast(gd.shape()).unwrap() * s_scale;
    assert!(rel_max(gd, &expect) < 1e-14);
    // Variables 14.. are masked out: no gradient flows to them.
    assert!(gd.slice(s![.., 14.., .., .., ..]).iter().all(|&v| v == 0.0));
}

#[test]
fn normalised_loss_is_the_ratio_with_its_gradient() {
    let boxes = random_state();
    let opts = evolved();
    let (l, g) = opts.value_and_gradient(&boxes, DX).unwrap();
    let same = opts.normalised(&boxes, &boxes, DX).unwrap();
    // The corrected loss comes from the gradient pass, the baseline from the forward pass:
    // the same DAG with other multiply-add fusions, equal to rounding.
    assert_eq!(same.corrected, l);
    assert!((same.baseline - l).abs() <= 4.0 * f64::EPSILON * l);
    assert!((same.ratio - 1.0).abs() <= 4.0 * f64::EPSILON);
    assert!(rel_max(&same.grad, &g.mapv(|v| v / l)) < 1e-15);
    // A smoother "corrected" state: the ratio of the two losses.
    let mut smooth = boxes.clone();
    smooth
        .data
        .slice_mut(s![.., 8..14, .., .., ..])
        .mapv_inplace(|v| 0.5 * v);
    let lc = opts.report(&smooth, DX).unwrap().total.loss;
    let r = opts.normalised(&smooth, &boxes, DX).unwrap();
    assert!(((r.ratio - lc / l) / r.ratio).abs() < 1e-15);
    // Flat space: L is exactly 0 (the stencils sum differences from the centre value, which
    // vanish for a constant).
    let mut flat = Boxes::zeros_ccz4(1, 8);
    for name in ["chi", "h11", "h22", "h33", "lapse"] {
        let v = flat.var_index(name).unwrap();
        flat.data.slice_mut(s![.., v, .., .., ..]).fill(1.0);
    }
    let lf = opts.report(&flat, DX).unwrap().total.loss;
    assert_eq!(lf, 0.0);
    // A zero baseline loss (both weights 0) has no ratio.
    let e = opts
        .clone()
        .weights(0.0, 0.0)
        .normalised(&boxes, &flat, DX)
        .unwrap_err();
    assert!(matches!(e, GrError::InvalidParameter { .. }), "{e}");
    assert!(e.to_string().contains("L(baseline) = 0"), "{e}");
}

// ---------------------------------------------------------------------------------------------
// Tape operations

/// Checks the backward of `f` (a function of the inputs on a tape) by central finite
/// differences of `<seed, f(x)>` at every input element, for a random cotangent `seed`:
/// `|fd − backward| <= tol · max(1, max |backward|)`.
fn check_op(tol: f64, name: &str, inputs: &[ArrayD<f64>], f: impl Fn(&mut Tape, &[Var]) -> Var) {
    let eval = |xs: &[ArrayD<f64>], grad: bool| {
        let mut tape = Tape::new();
        let vars: Vec<Var> = xs
            .iter()
            .map(|x| tape.input(x.clone(), grad).unwrap())
            .collect();
        let out = f(&mut tape, &vars);
        (tape, vars, out)
    };
    let (tape, vars, out) = eval(inputs, true);
    let seed = Rng(0xC0DE ^ name.len() as u64).array(out.shape());
    let grads = tape.backward_with(out, seed.clone()).unwrap();
    let h = 1e-6;
    let mut worst = 0.0_f64;
    for (k, (x, v)) in inputs.iter().zip(&vars).enumerate() {
        let g = grads
            .get(*v)
            .unwrap_or_else(|| panic!("{name}: no gradient for input {k}"));
        assert_eq!(g.shape(), x.shape(), "{name}");
        let scale = g.iter().fold(1.0_f64, |m, v| m.max(v.abs()));
        for i in 0..x.len() {
            let at = |d: f64| {
                let mut xs = inputs.to_vec();
                xs[k].as_slice_mut().unwrap()[i] += d;
                let (t, _, o) = eval(&xs, false);
                (&t.value(o).unwrap() * &seed).sum()
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            let a = g.as_slice().unwrap()[i];
            worst = worst.max((fd - a).abs() / scale);
            assert!(
                (fd - a).abs() <= tol * scale,
                "{name}: input {k} element {i}: backward {a} vs FD {fd}"
            );
        }
    }
    println!("{name}: max |fd - backward| / max(1, max |backward|) = {worst:e}");
}

#[test]
fn every_operation_passes_finite_differences() {
    let mut rng = Rng(5);
    let a = rng.array(&[2, 3, 4]);
    let b = rng.array(&[2, 3, 4]);
    // Away from 0, where |.| is not differentiable.
    let a_abs = a.mapv(|v| if v.abs() < 0.1 { v + 0.3 } else { v });
    let mask = Arc::new(rng.array(&[1, 3, 1]));
    check_op(1e-8, "add", &[a.clone(), b.clone()], |t, v| {
        t.add(v[0], v[1]).unwrap()
    });
    check_op(1e-8, "sub", &[a.clone(), b.clone()], |t, v| {
        t.sub(v[0], v[1]).unwrap()
    });
    check_op(1e-8, "mul", &[a.clone(), b.clone()], |t, v| {
        t.mul(v[0], v[1]).unwrap()
    });
    check_op(
        1e-8,
        "mul of a value with itself",
        std::slice::from_ref(&a),
        |t, v| t.mul(v[0], v[0]).unwrap(),
    );
    check_op(1e-8, "scale", std::slice::from_ref(&a), |t, v| {
        t.scale(v[0], -1.7).unwrap()
    });
    check_op(1e-8, "mask_mul", std::slice::from_ref(&a), |t, v| {
        t.mask_mul(v[0], mask.clone()).unwrap()
    });
    check_op(1e-8, "square", std::slice::from_ref(&a), |t, v| {
        t.square(v[0]).unwrap()
    });
    check_op(1e-8, "abs", &[a_abs], |t, v| t.abs(v[0]).unwrap());
    check_op(1e-8, "sum", std::slice::from_ref(&a), |t, v| {
        t.sum(v[0]).unwrap()
    });
    check_op(1e-8, "mean", std::slice::from_ref(&a), |t, v| {
        t.mean(v[0]).unwrap()
    });
    let c = rng.array(&[2, 3, 5, 6, 7]);
    check_op(1e-8, "interior", std::slice::from_ref(&c), |t, v| {
        t.interior(v[0], 2).unwrap()
    });
    check_op(1e-8, "slice_axis", std::slice::from_ref(&c), |t, v| {
        t.slice_axis(v[0], 1, 1..3).unwrap()
    });
    check_op(1e-8, "stack", &[a.clone(), b.clone(), a.clone()], |t, v| {
        t.stack(v).unwrap()
    });
    let cube = rng.array(&[1, 2, 3, 3, 3]);
    check_op(1e-8, "named", &[cube], |t, v| {
        t.named(v[0], &["p", "q"]).unwrap()
    });
    // A composition that reuses values: gradients accumulate over every path.
    check_op(1e-8, "composition", &[a.clone(), b.clone()], |t, v| {
        let ab = t.mul(v[0], v[1]).unwrap();
        let s = t.add(ab, v[0]).unwrap();
        let q = t.square(s).unwrap();
        let st = t.stack(&[q, v[1]]).unwrap();
        let m = t.mean(st).unwrap();
        let m2 = t.scale(m, 3.0).unwrap();
        t.mul(m2, m).unwrap()
    });
}

#[test]
fn constraint_node_passes_finite_differences() {
    // A 7³ corner of the random state (3³ interior points: the executor's scalar path) and
    // 12³ boxes of both (the SIMD path), every entry of the small one.
    let full = random_state();
    let small = Boxes::new(
        full.data.slice(s![.., .., 3..10, 4..11, 5..12]).to_owned(),
        full.vars.clone(),
    )
    .unwrap();
    let names: Vec<&str> = CCZ4_VARS.to_vec();
    check_op(
        1e-6,
        "constraint::<Ccz4Evolved>",
        &[small.data.clone().into_dyn()],
        |t, v| {
            let b = t.named(v[0], &names).unwrap();
            t.constraint::<Ccz4Evolved>(b, DX, &[0.2]).unwrap()
        },
    );
    // The direct adjoint through the tape equals cpu::adjoint with the same cotangent.
    let mut tape = Tape::new();
    let x = tape.input_boxes(full.clone(), true).unwrap();
    let c = tape.constraint::<Ccz4Metric>(x, DX, &[0.0]).unwrap();
    assert_eq!(c.shape(), &[2, 4, 12, 12, 12]);
    assert_eq!(
        tape.names(c).unwrap().unwrap(),
        &["Ham", "Mom1", "Mom2", "Mom3"]
    );
    let w = Rng(9).array(c.shape());
    let g = tape.backward_with(c, w.clone()).unwrap();
    let direct = gr_core::cpu::adjoint::<Ccz4Metric>(
        &full,
        DX,
        &[0.0],
        w.view().into_dimensionality().unwrap(),
    )
    .unwrap();
    assert_eq!(g.get(x).unwrap(), &direct.into_dyn());
}

#[test]
fn names_propagate_through_boxes_shaped_operations() {
    let boxes = one_box(&random_state(), 0);
    let mut tape = Tape::new();
    let x = tape.input_boxes(boxes.clone(), true).unwrap();
    let i = tape.interior(x, 1).unwrap();
    assert_eq!(i.shape(), &[1, 25, 14, 14, 14]);
    assert_eq!(tape.names(i).unwrap().unwrap().len(), 25);
    let sl = tape.slice_axis(x, 1, 7..14).unwrap();
    assert_eq!(tape.names(sl).unwrap().unwrap()[0], "K");
    // The kernel reads by name: the sliced and squared boxes lack chi.
    let sq = tape.square(sl).unwrap();
    let e = tape.constraint::<Ccz4Evolved>(sq, DX, &[0.0]).unwrap_err();
    assert!(
        matches!(e, GrError::MissingField { ref field, .. } if field == "chi"),
        "{e}"
    );
    // Slicing a spatial axis breaks the cube: no names.
    let ns = tape.slice_axis(x, 2, 0..4).unwrap();
    assert_eq!(tape.names(ns).unwrap(), None);
    // The interior of the boxes still runs the kernel (on 10³ interior points).
    let c = tape.constraint::<Ccz4Evolved>(i, DX, &[0.0]).unwrap();
    assert_eq!(c.shape(), &[1, 4, 10, 10, 10]);
}

#[test]
fn no_grad_fast_path_stores_nothing() {
    let boxes = one_box(&random_state(), 0);
    let mut tape = Tape::new();
    let x = tape.input_boxes(boxes.clone(), false).unwrap();
    let mask = ArrayD::from_elem(IxDyn(&[1, 25, 1, 1, 1]), 0.5);
    let m = tape.mask_mul(x, mask.clone()).unwrap();
    let y = tape.add(x, m).unwrap();
    let l = evolved().on_tape(&mut tape, y, DX).unwrap();
    let st = tape.stats();
    println!("{st:?}");
    assert_eq!(st.requires_grad, 0);
    assert_eq!(st.backward_nodes, 0);
    assert_eq!(st.saved_bytes, 0, "the mask is not kept");
    assert!(!tape.has_backward(l).unwrap() && !tape.requires_grad(l).unwrap());
    let e = tape.backward(l).unwrap_err();
    assert!(
        e.to_string().contains("does not depend on any input"),
        "{e}"
    );
    // The value is the plain forward: the same loss as the direct path on 1.5 x.
    let mut b15 = boxes.clone();
    b15.data.mapv_inplace(|v| 1.5 * v);
    let direct = evolved().report(&b15, DX).unwrap().total.loss;
    assert_eq!(tape.scalar(l).unwrap(), direct);

    // Mixed: only the branch that depends on a gradient input keeps a backward.
    let mut tape = Tape::new();
    let c = tape.constant(ArrayD::from_elem(IxDyn(&[3]), 2.0)).unwrap();
    let p = tape.input(ndarray::arr1(&[1.0, 2.0, 3.0]), true).unwrap();
    let c2 = tape.square(c).unwrap();
    let cm = tape
        .mask_mul(c2, Arc::new(ArrayD::from_elem(IxDyn(&[3]), 3.0)))
        .unwrap();
    let pm = tape
        .mask_mul(p, Arc::new(ArrayD::from_elem(IxDyn(&[3]), 3.0)))
        .unwrap();
    let s = tape.mul(cm, pm).unwrap();
    let l = tape.sum(s).unwrap();
    let st = tape.stats();
    assert_eq!((st.nodes, st.requires_grad, st.backward_nodes), (7, 4, 3));
    assert_eq!(
        st.saved_bytes,
        3 * 8,
        "only the mask of the gradient branch is kept"
    );
    assert!(!tape.has_backward(c2).unwrap() && !tape.has_backward(cm).unwrap());
    let g = tape.backward(l).unwrap();
    assert_eq!(g.len(), 1);
    assert!(g.get(c).is_none() && g.get(c2).is_none() && g.get(s).is_none());
    // l = Σ 12 · 3 p: dl/dp = 36.
    assert_eq!(g.get(p).unwrap().as_slice().unwrap(), &[36.0, 36.0, 36.0]);
}

#[test]
fn tape_errors_are_clear() {
    let mut t = Tape::new();
    let a = t.input(ArrayD::zeros(IxDyn(&[2, 3])), true).unwrap();
    let b = t.input(ArrayD::zeros(IxDyn(&[3, 2])), true).unwrap();
    let msg = |e: GrError| e.to_string();

    let e = t.add(a, b).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    assert!(msg(e).contains("no broadcasting"));

    let mut other = Tape::new();
    let o = other.input(ArrayD::zeros(IxDyn(&[2, 3])), true).unwrap();
    let e = t.add(a, o).unwrap_err();
    assert!(msg(e).contains("belongs to another tape"));
    assert!(t.value(o).is_err());
    let g = t.backward_with(a, ArrayD::ones(IxDyn(&[2, 3]))).unwrap();
    assert!(
        g.get(o).is_none(),
        "a Var of another tape has no gradient here"
    );

    let e = t.backward(a).unwrap_err();
    assert!(msg(e).contains("the loss must have one element"));
    let e = t.backward_with(a, ArrayD::ones(IxDyn(&[3]))).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    let e = t.scalar(a).unwrap_err();
    assert!(msg(e).contains("has 6 elements, not 1"));

    let e = t.constraint::<Ccz4Evolved>(a, DX, &[0.0]).unwrap_err();
    assert!(msg(e).contains("needs boxes with variable names"));
    let e = t.mask_mul(a, ArrayD::zeros(IxDyn(&[4]))).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    let e = t.stack(&[]).unwrap_err();
    assert!(msg(e).contains("nothing to stack"));
    let e = t.stack(&[a, b]).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    let e = t.slice_axis(a, 1, 2..4).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    let e = t.slice_axis(a, 2, 0..1).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    let e = t.interior(a, 1).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    let e = t.named(a, &["x"]).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    let empty = t.input(ArrayD::zeros(IxDyn(&[0])), true).unwrap();
    let e = t.mean(empty).unwrap_err();
    assert!(msg(e).contains("no elements"));
    let e = t
        .input(ArrayD::zeros(IxDyn(&[1; MAX_NDIM + 1])), true)
        .unwrap_err();
    assert!(msg(e).contains("at most"));

    // Different names cannot be added.
    let p = t
        .input_boxes(
            Boxes::new(Array5::zeros((1, 1, 5, 5, 5)), vec!["p".into()]).unwrap(),
            true,
        )
        .unwrap();
    let q = t
        .input_boxes(
            Boxes::new(Array5::zeros((1, 1, 5, 5, 5)), vec!["q".into()]).unwrap(),
            true,
        )
        .unwrap();
    let e = t.add(p, q).unwrap_err();
    assert!(msg(e).contains("different variable names: [p] and [q]"));
    // A kernel's own errors come through (here: a missing field).
    let e = t.constraint::<Ccz4Evolved>(p, DX, &[0.0]).unwrap_err();
    assert!(matches!(e, GrError::MissingField { .. }), "{e}");
}

#[test]
fn loss_errors_are_clear() {
    let boxes = one_box(&random_state(), 0);
    let opts = evolved();
    let e = opts.report(&boxes, 0.0).unwrap_err();
    assert!(e.to_string().contains("dx"), "{e}");
    let e = opts.report(&boxes, f64::NAN).unwrap_err();
    assert!(e.to_string().contains("dx"), "{e}");
    for bad in [
        evolved().weights(-1.0, 1.0),
        evolved().weights(1.0, f64::NAN),
    ] {
        let e = bad.value_and_gradient(&boxes, DX).unwrap_err();
        assert!(e.to_string().contains("loss weight"), "{e}");
    }
    let e = evolved().param("Lambda", f64::INFINITY).unwrap_err();
    assert!(e.to_string().contains("Lambda"), "{e}");
    let none = Boxes::zeros_ccz4(0, 16);
    let e = ccz4::constraint_loss(&none, DX, Ricci::Metric).unwrap_err();
    assert!(e.to_string().contains("no boxes"), "{e}");
    let tiny = Boxes::zeros_ccz4(1, 4);
    let e = ccz4::constraint_loss(&tiny, DX, Ricci::Metric).unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    let no_k = Boxes::new(
        boxes.data.slice(s![.., 0..7, .., .., ..]).to_owned(),
        CCZ4_VARS[..7].iter().map(|s| s.to_string()).collect(),
    )
    .unwrap();
    let e = ccz4::constraint_loss(&no_k, DX, Ricci::Metric).unwrap_err();
    assert!(
        matches!(e, GrError::MissingField { ref field, .. } if field == "K"),
        "{e}"
    );
    let mut tape = Tape::new();
    let x = tape.input_boxes(none, true).unwrap();
    let e = opts.on_tape(&mut tape, x, DX).unwrap_err();
    assert!(e.to_string().contains("no boxes"), "{e}");
}
