//! The GPU executor reproduces the CPU executor, on the golden states of `../shared/data`.
//!
//! Run on Mesa's CPU Vulkan driver (lavapipe, installed by `.ci/run`) with
//! `WGPU_BACKEND=vulkan`, or on any adapter with `SHADER_F64`. Nothing is skipped: without an
//! adapter, or without `f64` on it, every test fails with the error that says what to install.
//!
//! Tolerances. The forward error is measured per output against the size of the terms that
//! cancel in it (GRChombo's normalisation terms |R| + |Ã_ij Ã^ij| + |2/3 K²| + 2|Λ| for H and
//! likewise for M_i, the kernel `Ccz4AbsTerms`), because the constraints of a nearly exact
//! state are tiny differences of large terms: on the graph slice (exact vacuum data) max |H|
//! is ~40 times smaller than the terms, so the same rounding is 40 times larger relative to
//! max |H|. The adjoint error is measured against the largest |gradient| (random output
//! cotangents: no cancellation). Measured on lavapipe (llvmpipe, Mesa 22.3.6):
//! - `f64`: forward ≤ 1.9e-14 of the terms (≤ 9.4e-15 of max |out| on the random state, 6.4e-13
//!   of max |out| on the graph slice), adjoint ≤ 1e-15 of max |grad|; the tolerance is 1e-13,
//!   a few ulps (the GPU sums the taps in another order than the CPU's folded stencils, and a
//!   GPU may contract other products into FMAs);
//! - `f32`: forward ≤ 2.2e-5 of the terms (≤ 7.3e-4 of max |out| on the graph slice), adjoint
//!   ≤ 2.8e-7 of max |grad|: the unit roundoff 6e-8, amplified in the forward pass by the
//!   cancellation of the ~10³ products of the Ricci tensor and by the second-derivative
//!   stencils (1/dx² = 256 times differences of values of order 1). The tolerances are 1e-4
//!   and 1e-5.
//!
//! The `f64` shaders compute `exp`, `ln`, `pow` and `tanh` with the generator's polyfills (naga 30
//! has no correct `f64` transcendentals): [`transcendental_polyfills_within_2_ulp_of_libm`]
//! compares them with the CPU's libm over every binade and the special values, in ulps.

use std::path::{Path, PathBuf};

use gr_core::ccz4::{Ccz4AbsTerms, Ccz4Evolved, Ccz4Metric, Ricci};
use gr_core::gpu::GpuContext;
use gr_core::loss::{Loss, Reduction};
use gr_core::rng::SplitMix64;
use gr_core::tape::Tape;
use gr_core::{cpu, grtl, npy, Boxes, Device, GrError, PointKernel, Precision};
use ndarray::{s, Array5};

gr_core::constraint! {
    /// The transcendental functions of the DSL, each of its own inputs.
    pub struct Transcendentals;
    order 4;
    fields { xexp, xln, xtanh, base, expo }
    E = exp(xexp);
    L = ln(xln);
    T = tanh(xtanh);
    P = pow(base, expo);
}

const DX: f64 = 1.0 / 16.0;
const F64_TOL: f64 = 1e-13;
const F32_TOL_FORWARD: f64 = 1e-4;
const F32_TOL_ADJOINT: f64 = 1e-5;

fn data_file(rel: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data")
        .join(rel);
    assert!(p.is_file(), "test data {} not found", p.display());
    p
}

/// The process-wide context; a missing adapter is a failure, with the error's advice.
fn ctx() -> &'static GpuContext {
    let c = GpuContext::global().unwrap_or_else(|e| panic!("{e}"));
    println!("adapter: {}", c.adapter());
    c
}

/// Both boxes of the random state (N = 16, dx = 1/16).
fn random_state() -> Boxes {
    grtl::read(&data_file("random_state/random_state.dat"), 16).unwrap()
}

/// The graph slice of Minkowski space, one box of 7³ points, dx = 1/16.
fn graph_slice() -> Boxes {
    grtl::read(&data_file("graph_slice/graph_slice_7.dat"), 7).unwrap()
}

/// `max |a − b| / max |b|`.
fn rel_max(a: &Array5<f64>, b: &Array5<f64>) -> f64 {
    assert_eq!(a.shape(), b.shape());
    let (mut d, mut m) = (0.0_f64, 0.0_f64);
    for (x, y) in a.iter().zip(b) {
        d = d.max((x - y).abs());
        m = m.max(y.abs());
    }
    d / m
}

fn random_like(shape: &[usize], seed: u64) -> Array5<f64> {
    let mut rng = SplitMix64(seed);
    let sh: [usize; 5] = shape.try_into().unwrap();
    Array5::from_shape_simple_fn(sh, || rng.uniform(-1.0, 1.0))
}

/// The error of the GPU forward against the CPU's, per output component relative to the
/// size of the terms that cancel in it (GRChombo's normalisation terms, [`Ccz4AbsTerms`]:
/// |R| + |Ã_ij Ã^ij| + |2/3 K²| + 2|Λ| for H, likewise for M_i), the largest over the
/// components; and relative to the largest |output| alone.
fn forward_error<K: PointKernel>(
    c: &GpuContext,
    b: &Boxes,
    p: &[f64],
    prec: Precision,
) -> (f64, f64) {
    let cpu = cpu::forward::<K>(b, DX, p).unwrap();
    let gpu = c.forward::<K>(b, DX, p, prec).unwrap();
    let terms = cpu::forward::<Ccz4AbsTerms>(b, DX, &p[..1]).unwrap();
    let mut worst = 0.0_f64;
    for k in 0..cpu.shape()[1] {
        let d = (&gpu.slice(s![.., k, .., .., ..]) - &cpu.slice(s![.., k, .., .., ..]))
            .iter()
            .fold(0.0_f64, |m, v| m.max(v.abs()));
        let t = terms
            .slice(s![.., k, .., .., ..])
            .iter()
            .fold(0.0_f64, |m, v| m.max(v.abs()));
        worst = worst.max(d / t);
    }
    (worst, rel_max(&gpu, &cpu))
}

/// The relative error of the GPU adjoint against the CPU's, for a random `out_bar`.
fn adjoint_error<K: PointKernel>(c: &GpuContext, b: &Boxes, p: &[f64], prec: Precision) -> f64 {
    let n_out = K::INFO.outputs.len();
    let ni = b.n() - 4;
    let ob = random_like(&[b.n_boxes(), n_out, ni, ni, ni], 7);
    let cpu = cpu::adjoint::<K>(b, DX, p, ob.view()).unwrap();
    let gpu = c.adjoint::<K>(b, DX, p, ob.view(), prec).unwrap();
    rel_max(&gpu, &cpu)
}

/// Every (state, kernel, Λ) case of the comparisons, with its error: for the forward pass,
/// relative to the cancelling terms ([`forward_error`]), for the adjoint relative to the
/// largest |gradient|.
fn cases(c: &GpuContext, prec: Precision, adjoint: bool) -> Vec<(String, f64)> {
    let mut v = Vec::new();
    for (name, b) in [
        ("random_state", random_state()),
        ("graph_slice_7", graph_slice()),
    ] {
        for lambda in [0.0, 0.3] {
            let p = [lambda];
            for ricci in [Ricci::Metric, Ricci::Evolved] {
                let what = format!("{prec} {name} {ricci:?} Lambda={lambda}");
                let e = match (adjoint, ricci) {
                    (true, Ricci::Metric) => adjoint_error::<Ccz4Metric>(c, &b, &p, prec),
                    (true, Ricci::Evolved) => adjoint_error::<Ccz4Evolved>(c, &b, &p, prec),
                    (false, r) => {
                        let (terms, out) = match r {
                            Ricci::Metric => forward_error::<Ccz4Metric>(c, &b, &p, prec),
                            Ricci::Evolved => forward_error::<Ccz4Evolved>(c, &b, &p, prec),
                        };
                        println!(
                            "forward {what}: max |gpu - cpu| / max |terms| = {terms:e}, \
                             / max |cpu| = {out:e}"
                        );
                        terms
                    }
                };
                if adjoint {
                    println!("adjoint {what}: max |gpu - cpu| / max |cpu| = {e:e}");
                }
                v.push((what, e));
            }
        }
    }
    v
}

#[test]
fn adapter_runs_f64() {
    let c = ctx();
    c.check_precision(Precision::F64)
        .unwrap_or_else(|e| panic!("{e}"));
    let line = Device::gpu(Precision::F64).open().unwrap();
    assert!(line.contains("f64: yes"), "{line}");
}

#[test]
fn forward_f64_matches_cpu() {
    for (what, e) in cases(ctx(), Precision::F64, false) {
        assert!(e <= F64_TOL, "{what}: {e:e}");
    }
}

#[test]
fn adjoint_f64_matches_cpu() {
    for (what, e) in cases(ctx(), Precision::F64, true) {
        assert!(e <= F64_TOL, "{what}: {e:e}");
    }
}

#[test]
fn forward_f32_within_its_tolerance() {
    for (what, e) in cases(ctx(), Precision::F32, false) {
        assert!(e <= F32_TOL_FORWARD, "{what}: {e:e}");
    }
}

#[test]
fn adjoint_f32_within_its_tolerance() {
    for (what, e) in cases(ctx(), Precision::F32, true) {
        assert!(e <= F32_TOL_ADJOINT, "{what}: {e:e}");
    }
}

/// The golden gradient of the loss of box 0 (`random_state_loss_grad_box0.npy`, shared data
/// README §4), as `loss_tape.rs` checks it on the CPU, from the GPU in `f64`.
#[test]
fn golden_loss_gradient_on_gpu_f64() {
    ctx();
    let boxes = random_state();
    let box0 = Boxes::new(
        boxes.data.slice(s![0..1, .., .., .., ..]).to_owned(),
        boxes.vars.clone(),
    )
    .unwrap();
    let golden = npy::read_f64(&data_file("random_state/random_state_loss_grad_box0.npy")).unwrap();
    let golden = golden
        .into_dimensionality::<ndarray::Ix4>()
        .unwrap()
        .permuted_axes([3, 0, 1, 2])
        .insert_axis(ndarray::Axis(0))
        .as_standard_layout()
        .into_owned();
    let opts = Loss::ccz4(Ricci::Evolved).device(Device::gpu(Precision::F64));
    let (rep, grad) = opts.with_gradient(&box0, DX, Reduction::Total).unwrap();
    let rel = rel_max(&grad, &golden);
    println!("dL/d(box 0) on the GPU: max |g - golden| / max |golden| = {rel:e}");
    assert!(rel <= 1e-12, "{rel:e}");
    let golden_l = f64::from_bits(0x4087_3913_6187_70a5);
    let rl = ((rep.total.loss - golden_l) / golden_l).abs();
    println!("L(box 0) on the GPU: {} (rel diff {rl:e})", rep.total.loss);
    assert!(rl <= 1e-13, "{rl:e}");
}

/// Bindings far smaller than the data: the batch is split into dispatches and every box into
/// overlapping tiles, with the same results.
#[test]
fn split_batches_and_tiles_give_the_same_results() {
    ctx();
    let boxes = random_state();
    let p = [0.0];
    // 12 interior points per edge, 17 inputs: 40 KiB holds a tile of 5³ interior points
    // (17 · 9³ · 8 = 99 kB does not fit, so t = 4 in f64 for the forward pass, 3 tiles per
    // edge at 0, 4, 8), and 64 KiB for the adjoint with 91 slots: t = 4 too; the limits are
    // chosen so that the tiles overlap in the f32 case (t = 5: starts 0, 5, 7).
    for (bytes, prec) in [(40 << 10, Precision::F64), (24 << 10, Precision::F32)] {
        let small = GpuContext::new().unwrap().with_max_binding(bytes);
        let (tf, ta) = match prec {
            Precision::F64 => (F64_TOL, F64_TOL),
            Precision::F32 => (F32_TOL_FORWARD, F32_TOL_ADJOINT),
        };
        let (f, _) = forward_error::<Ccz4Evolved>(&small, &boxes, &p, prec);
        let a = adjoint_error::<Ccz4Evolved>(&small, &boxes, &p, prec);
        let (whole_f, _) = forward_error::<Ccz4Evolved>(ctx(), &boxes, &p, prec);
        println!(
            "{prec} tiled ({bytes} B bindings): forward {f:e} (whole boxes {whole_f:e}), \
             adjoint {a:e}"
        );
        assert!(f <= tf && a <= ta, "{prec}: forward {f:e}, adjoint {a:e}");
    }
}

/// The constraint node of the tape runs on the GPU: the loss on the tape and its backward.
#[test]
fn tape_constraint_node_on_gpu() {
    ctx();
    let boxes = random_state();
    let gpu = Loss::ccz4(Ricci::Metric).device(Device::gpu(Precision::F64));
    let run = |opts: &Loss| {
        let mut tape = Tape::new();
        let x = tape.input_boxes(boxes.clone(), true).unwrap();
        let l = opts.on_tape(&mut tape, x, DX).unwrap();
        let g = tape.backward(l).unwrap();
        let g = g.get(x).unwrap().clone().into_dimensionality().unwrap();
        (tape.scalar(l).unwrap(), g)
    };
    let (lg, gg) = run(&gpu);
    let (lc, gc) = run(&Loss::ccz4(Ricci::Metric));
    let (rl, rg) = (((lg - lc) / lc).abs(), rel_max(&gg, &gc));
    println!("tape on the GPU: L rel {rl:e}, gradient rel {rg:e}");
    assert!(rl <= F64_TOL && rg <= F64_TOL, "{rl:e} {rg:e}");
}

/// Bad input gives the CPU's errors, not a device failure.
#[test]
fn bad_input_gives_the_cpu_errors() {
    let c = ctx();
    let boxes = random_state();
    let e = c
        .forward::<Ccz4Metric>(&boxes, DX, &[], Precision::F64)
        .unwrap_err();
    assert!(matches!(e, GrError::InvalidParameter { .. }), "{e}");
    let e = c
        .forward::<Ccz4Metric>(&boxes, -1.0, &[0.0], Precision::F64)
        .unwrap_err();
    assert!(matches!(e, GrError::InvalidParameter { .. }), "{e}");
    let mut vars = boxes.vars.clone();
    vars[0] = "not_chi".into();
    let renamed = Boxes::new(boxes.data.clone(), vars).unwrap();
    let e = c
        .forward::<Ccz4Metric>(&renamed, DX, &[0.0], Precision::F64)
        .unwrap_err();
    assert!(matches!(e, GrError::MissingField { .. }), "{e}");
    let ob = Array5::zeros((2, 4, 3, 3, 3));
    let e = c
        .adjoint::<Ccz4Metric>(&boxes, DX, &[0.0], ob.view(), Precision::F64)
        .unwrap_err();
    assert!(matches!(e, GrError::Shape { .. }), "{e}");
    // No boxes: empty results, as on the CPU.
    let none = Boxes::new(
        boxes.data.slice(s![0..0, .., .., .., ..]).to_owned(),
        boxes.vars.clone(),
    )
    .unwrap();
    let out = c
        .forward::<Ccz4Metric>(&none, DX, &[0.0], Precision::F64)
        .unwrap();
    assert_eq!(out.shape(), &[0, 4, 12, 12, 12]);
}

/// A positive double with its exponent uniform in `lo..=hi` (subnormals below -1022) and a
/// random significand.
fn binade(rng: &mut SplitMix64, lo: i32, hi: i32) -> f64 {
    let e = lo + rng.below((hi - lo + 1) as usize) as i32;
    let bits = rng.next_u64();
    if e < -1022 {
        let lead = 1_u64 << (e + 1074);
        f64::from_bits(lead | (bits & (lead - 1)))
    } else {
        f64::from_bits(((e + 1023) as u64) << 52 | (bits & ((1 << 52) - 1)))
    }
}

/// ±1 at random.
fn sign(rng: &mut SplitMix64) -> f64 {
    if rng.next_u64() & 1 == 0 {
        1.0
    } else {
        -1.0
    }
}

/// `x` and its neighbours `x ± 1 ulp`.
fn around(x: f64) -> [f64; 3] {
    [x, x.next_up(), x.next_down()]
}

/// The distance of `got` from `want` in ulps (the number of doubles between them): 0 for two
/// NaNs, infinite for a NaN against a number or zeros of opposite signs.
fn ulps(got: f64, want: f64) -> f64 {
    if got.is_nan() || want.is_nan() {
        return if got.is_nan() && want.is_nan() {
            0.0
        } else {
            f64::INFINITY
        };
    }
    if got == 0.0 && want == 0.0 && got.is_sign_negative() != want.is_sign_negative() {
        return f64::INFINITY;
    }
    // The doubles in order as integers: -0 and +0 both map to 0.
    let ord = |x: f64| {
        let b = x.to_bits() as i64;
        if b < 0 {
            i64::MIN - b
        } else {
            b
        }
    };
    (i128::from(ord(got)) - i128::from(ord(want))).unsigned_abs() as f64
}

/// The special values every function is checked at.
const SPECIAL: [f64; 7] = [
    0.0,
    -0.0,
    f64::INFINITY,
    f64::NEG_INFINITY,
    f64::NAN,
    f64::MAX,
    -f64::MAX,
];

/// Inputs of `E = exp(xexp)`: the special values, multiples of ln 2 (results near powers of
/// two, subnormal ones too) and integers, then half uniform on the finite range, half of
/// random binade and sign.
fn exp_inputs(n: usize, rng: &mut SplitMix64) -> Vec<f64> {
    let mut v = SPECIAL.to_vec();
    for x in [
        709.782712893384,   // largest finite result
        -745.1332191019411, // smallest subnormal result
        -708.3964185322641, // smallest normal result
        3.725290298461914e-9,
        0.3465735912322998, // 0.5 ln 2
        1.0397205352783203, // 1.5 ln 2
        f64::MIN_POSITIVE,
        5e-324,
    ] {
        v.extend(around(x));
        v.extend(around(-x));
    }
    v.extend((-1075..=1024).map(|k| f64::from(k) * std::f64::consts::LN_2));
    v.extend((-745..=709).map(f64::from));
    while v.len() < n {
        v.push(if rng.next_u64() & 1 == 0 {
            rng.uniform(-746.0, 710.0)
        } else {
            sign(rng) * binade(rng, -1074, 9)
        });
    }
    v
}

/// Inputs of `L = ln(xln)`: the special values (negative ones too), every power of two with its
/// neighbours, then positive doubles of random binade, near 1, and in [1/2, 2).
fn ln_inputs(n: usize, rng: &mut SplitMix64) -> Vec<f64> {
    let mut v = vec![
        0.0,
        -0.0,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        -1.0,
        -5e-324,
    ];
    v.extend([
        f64::MAX,
        -f64::MAX,
        f64::MIN_POSITIVE,
        std::f64::consts::E,
        3.0,
    ]);
    v.extend(around(1.0));
    v.extend(around(std::f64::consts::SQRT_2));
    v.extend((-1074..=1023).flat_map(|k| around(2f64.powi(k))));
    while v.len() < n {
        v.push(match rng.below(4) {
            0 | 1 => binade(rng, -1074, 1023),
            2 => 1.0 + sign(rng) * binade(rng, -53, -2),
            _ => rng.uniform(0.5, 2.0),
        });
    }
    v
}

/// Inputs of `T = tanh(xtanh)`: the special values and the thresholds, then half uniform in
/// (-22, 22), half of random binade and sign.
fn tanh_inputs(n: usize, rng: &mut SplitMix64) -> Vec<f64> {
    let mut v = SPECIAL.to_vec();
    for x in [22.0, 7.450580596923828e-9, 1.0, 0.5493061443340549, 5e-324] {
        v.extend(around(x));
        v.extend(around(-x));
    }
    while v.len() < n {
        v.push(if rng.next_u64() & 1 == 0 {
            rng.uniform(-22.0, 22.0)
        } else {
            sign(rng) * binade(rng, -1074, 1023)
        });
    }
    v
}

/// Inputs of `P = pow(base, expo)`: every pair of special bases and exponents (zeros, infinities,
/// NaN, ±1, odd and even integers, halves, huge), then results over the whole range, negative
/// bases with integer exponents, bases within 2^-20 of 1 with huge exponents, and small
/// exponents.
fn pow_inputs(n: usize, rng: &mut SplitMix64) -> (Vec<f64>, Vec<f64>) {
    let bases = [
        0.0,
        -0.0,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        1.0,
        -1.0,
        2.0,
        -2.0,
        0.5,
        -0.5,
        3.0,
        -3.0,
        1.0 + f64::EPSILON,
        1.0 - f64::EPSILON / 2.0,
        -1.0 - f64::EPSILON,
        5e-324,
        -5e-324,
        f64::MIN_POSITIVE,
        f64::MAX,
        -f64::MAX,
        10.0,
        0.1,
        1e-300,
        -1e300,
    ];
    let odd = 4503599627370497.0; // 2^52 + 1
    let exponents = [
        0.0,
        -0.0,
        1.0,
        -1.0,
        2.0,
        -2.0,
        3.0,
        -3.0,
        0.5,
        -0.5,
        1.5,
        -1.5,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NAN,
        1075.0,
        -1075.0,
        1024.0,
        -1024.0,
        1e300,
        -1e300,
        9007199254740992.0,
        9007199254740994.0,
        odd,
        -odd,
        2147483649.0,
        3.7e19,
        0.1,
        -1074.5,
    ];
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for &x in &bases {
        for &y in &exponents {
            a.push(x);
            b.push(y);
        }
    }
    while a.len() < n {
        let (x, y) = match rng.below(5) {
            0 | 1 => {
                let x = if rng.next_u64() & 1 == 0 {
                    binade(rng, -1074, 1023)
                } else {
                    1.0 + sign(rng) * binade(rng, -40, -2)
                };
                (x, rng.uniform(-746.0, 710.0) / x.ln())
            }
            2 => (
                -binade(rng, -20, 20),
                (rng.below(601) as f64 - 300.0).copysign(sign(rng)),
            ),
            3 => (
                1.0 + sign(rng) * (rng.below(1 << 20) as f64) * f64::EPSILON,
                sign(rng) * rng.uniform(2147483648.0, 9.2e18),
            ),
            _ => (binade(rng, -1074, 1023), rng.uniform(-5.0, 5.0)),
        };
        a.push(x);
        b.push(y);
    }
    (a, b)
}

/// The `f64` shaders' `exp`, `ln`, `tanh` and `pow` (the generator's polyfills) against the
/// CPU executor's, which are libm's: within 2 ulps at every input, special values included
/// (NaN for NaN, signed zeros and infinities). Measured on lavapipe: exp, ln, pow 1 ulp, tanh
/// 2 (the polyfill is within 0.52 ulp of the exact tanh, glibc's tanh up to 2.1 ulp off it).
#[test]
fn transcendental_polyfills_within_2_ulp_of_libm() {
    let c = ctx();
    let (nb, ni) = (2, 64);
    let n = nb * ni * ni * ni;
    let mut rng = SplitMix64(0x5EED);
    let (base, expo) = pow_inputs(n, &mut rng);
    let inputs = [
        exp_inputs(n, &mut rng),
        ln_inputs(n, &mut rng),
        tanh_inputs(n, &mut rng),
        base,
        expo,
    ];
    let info = Transcendentals::INFO;
    let g = info.ghost();
    let mut data = Array5::from_elem((nb, inputs.len(), ni + 2 * g, ni + 2 * g, ni + 2 * g), 1.0);
    for (k, values) in inputs.iter().enumerate() {
        assert_eq!(values.len(), n, "{}", info.inputs[k]);
        let mut interior = data.slice_mut(s![.., k, g..g + ni, g..g + ni, g..g + ni]);
        for (d, &x) in interior.iter_mut().zip(values) {
            *d = x;
        }
    }
    let vars = info.inputs.iter().map(|v| v.to_string()).collect();
    let boxes = Boxes::new(data, vars).unwrap();
    let cpu = cpu::forward::<Transcendentals>(&boxes, DX, &[]).unwrap();
    let gpu = c
        .forward::<Transcendentals>(&boxes, DX, &[], Precision::F64)
        .unwrap();
    let mut failures = Vec::new();
    for (k, name) in ["exp", "ln", "tanh", "pow"].into_iter().enumerate() {
        let args = |i: usize| {
            let a: Vec<String> = match k {
                3 => vec![inputs[3][i], inputs[4][i]],
                _ => vec![inputs[k][i]],
            }
            .iter()
            .map(|x| format!("{x:e}"))
            .collect();
            a.join(", ")
        };
        let (want, got) = (
            cpu.slice(s![.., k, .., .., ..]),
            gpu.slice(s![.., k, .., .., ..]),
        );
        let mut counts = [0_usize; 3];
        let mut worst = (0.0, 0);
        for (i, (&w, &g)) in want.iter().zip(got.iter()).enumerate() {
            let u = ulps(g, w);
            counts[(u as usize).min(2)] += 1;
            if u > worst.0 {
                worst = (u, i);
            }
        }
        let (u, i) = worst;
        println!(
            "{name}: max {u} ulp at {name}({}) = {:e} (libm {:e}); {} exact, {} within 1 ulp",
            args(i),
            got.iter().nth(i).unwrap(),
            want.iter().nth(i).unwrap(),
            counts[0],
            counts[1]
        );
        if u > 2.0 {
            failures.push(format!("{name}({}): {u} ulp", args(i)));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

/// The adjoint shaders of the polyfills (the derivative of `pow` calls `pow` and `ln`) run and
/// match the CPU's on moderate inputs.
#[test]
fn transcendental_adjoint_f64_matches_cpu() {
    let c = ctx();
    let mut rng = SplitMix64(11);
    let n = 12;
    let ranges = [
        (-5.0, 5.0),
        (0.1, 10.0),
        (-3.0, 3.0),
        (0.1, 10.0),
        (-3.0, 3.0),
    ];
    let mut data = Array5::zeros((2, ranges.len(), n, n, n));
    for (k, &(lo, hi)) in ranges.iter().enumerate() {
        data.slice_mut(s![.., k, .., .., ..])
            .mapv_inplace(|_| rng.uniform(lo, hi));
    }
    let vars = Transcendentals::INFO
        .inputs
        .iter()
        .map(|v| v.to_string())
        .collect();
    let boxes = Boxes::new(data, vars).unwrap();
    let e = adjoint_error::<Transcendentals>(c, &boxes, &[], Precision::F64);
    println!("transcendentals adjoint f64: max |gpu - cpu| / max |cpu| = {e:e}");
    assert!(e <= F64_TOL, "{e:e}");
}
