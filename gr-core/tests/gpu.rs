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

use std::path::{Path, PathBuf};

use gr_core::ccz4::{Ccz4AbsTerms, Ccz4Evolved, Ccz4Metric, Ricci};
use gr_core::gpu::GpuContext;
use gr_core::loss::{Loss, Reduction};
use gr_core::rng::SplitMix64;
use gr_core::tape::Tape;
use gr_core::{cpu, grtl, npy, Boxes, Device, GrError, PointKernel, Precision};
use ndarray::{s, Array5};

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
