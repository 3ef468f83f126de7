//! The CCZ4 and BSSN right-hand sides on the GPU executor (WGSL, f64 and f32) against the
//! CPU executor, forward and adjoint, on GRTeclyn's random state (`WGPU_BACKEND=vulkan` on
//! Mesa's lavapipe in CI; nothing is skipped: a missing adapter fails with what to install).
//!
//! Errors relative to the largest |rhs| on the CPU, and per variable to that variable's max
//! |rhs| (the adjoint's to the largest |gradient|, with random output cotangents).
//!
//! The whole CCZ4 kernels are large shaders (the f32 forward 90 kB of WGSL, the adjoint
//! 180 kB), which lavapipe compiles in minutes without its shader cache (measured here: 128 s
//! and 321 s in f32), too long for every CI run: those tests are `#[ignore]`d and run with
//! `cargo test --release -p gr-core --features gpu --test gpu_rhs -- --ignored`. CI runs
//! [`AdvectPow`], a small kernel with every stencil kind and operation the right-hand side
//! adds (one-sided advection both ways, dissipation, `pow`, `dt` outputs, 3 ghost points).

use gr_core::ccz4_rhs::{BssnRhs, Ccz4Rhs};
use gr_core::gpu::GpuContext;
use gr_core::rng::SplitMix64;
use gr_core::{cpu, grtl, Boxes, PointKernel, Precision};
use ndarray::{Array5, Axis};

const DX: f64 = 1.0 / 16.0;

fn ctx() -> &'static GpuContext {
    let c = GpuContext::global().unwrap_or_else(|e| panic!("{e}"));
    println!("adapter: {}", c.adapter());
    c
}

fn random_state() -> Boxes {
    let p = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/data/random_state/random_state.dat"
    );
    grtl::read(std::path::Path::new(p), 16).unwrap()
}

gr_core::constraint! {
    /// Every kind of stencil and operation of the CCZ4 right-hand side, in a small kernel.
    pub struct AdvectPow;
    order 4;
    fields { a, v^i }
    params { p = 1.5, sigma = 0.4 }
    dissipation(sigma);
    dt a = advec(v) a - pow(a, p) d_k v^k;
    dt v^i = advec(v) v^i + a v^k d_k v^i + a d_k d_j v^i v^j v^k;
}

/// Two boxes of `a` > 0 and a vector `v` that changes sign all over them.
fn toy_state() -> Boxes {
    let mut rng = SplitMix64(5);
    let n = 14;
    let data = Array5::from_shape_fn((2, 4, n, n, n), |(_, v, i, j, k)| {
        let x = [i, j, k].map(|c| c as f64 * DX);
        let smooth = (3.0 * x[0] - 2.0 * x[1] + x[2] + v as f64).sin();
        let noise = rng.uniform(-0.1, 0.1);
        if v == 0 {
            1.5 + 0.5 * smooth + noise
        } else {
            smooth + noise
        }
    });
    let vars = ["a", "v1", "v2", "v3"].map(String::from).to_vec();
    Boxes::new(data, vars).unwrap()
}

/// The largest over the variables of max |gpu − cpu| / max |cpu| of that variable.
fn per_variable_error(gpu: &Array5<f64>, cpu: &Array5<f64>) -> f64 {
    assert_eq!(gpu.shape(), cpu.shape());
    gpu.axis_iter(Axis(1))
        .zip(cpu.axis_iter(Axis(1)))
        .map(|(g, c)| {
            let d = g
                .iter()
                .zip(c.iter())
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            d / c.iter().fold(0.0f64, |m, v| m.max(v.abs()))
        })
        .fold(0.0, f64::max)
}

/// (forward error relative to the largest |rhs|, per variable, adjoint error) of `K` on `b`
/// with its default parameters.
fn errors<K: PointKernel>(b: &Boxes, prec: Precision) -> (f64, f64, f64) {
    let c = ctx();
    let p = K::INFO.param_defaults;
    let f_cpu = cpu::forward::<K>(b, DX, p).unwrap();
    let f_gpu = c.forward::<K>(b, DX, p, prec).unwrap();
    let mut rng = SplitMix64(11);
    let ob = f_cpu.mapv(|_| rng.uniform(-1.0, 1.0));
    let a_cpu = cpu::adjoint::<K>(b, DX, p, ob.view()).unwrap();
    let a_gpu = c.adjoint::<K>(b, DX, p, ob.view(), prec).unwrap();
    let max = |a: &Array5<f64>| a.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let ea = max(&(&a_gpu - &a_cpu)) / max(&a_cpu);
    let ef = max(&(&f_gpu - &f_cpu)) / max(&f_cpu);
    let ev = per_variable_error(&f_gpu, &f_cpu);
    println!(
        "{} {prec}: forward {ef:.2e} of max |rhs| ({ev:.2e} of a variable's own max), adjoint {ea:.2e} of max |grad|",
        K::INFO.name
    );
    (ef, ev, ea)
}

#[test]
fn advection_dissipation_and_pow_on_the_gpu_match_the_cpu() {
    let b = toy_state();
    let (ef, ev, ea) = errors::<AdvectPow>(&b, Precision::F64);
    assert!(
        ef <= 1e-13 && ev <= 1e-13 && ea <= 1e-13,
        "f64: forward {ef:e} ({ev:e}), adjoint {ea:e}"
    );
    let (ef, _, ea) = errors::<AdvectPow>(&b, Precision::F32);
    assert!(
        ef <= 1e-5 && ea <= 1e-5,
        "f32: forward {ef:e}, adjoint {ea:e}"
    );
}

/// The whole CCZ4 and BSSN kernels in `prec`: forward and adjoint within `tol` of the CPU's.
fn whole_kernels(prec: Precision, tol: f64) {
    let b = random_state();
    for (ef, ev, ea) in [errors::<Ccz4Rhs>(&b, prec), errors::<BssnRhs>(&b, prec)] {
        assert!(
            ef <= tol && ea <= tol,
            "{prec}: forward {ef:e} ({ev:e}), adjoint {ea:e}"
        );
    }
}

#[test]
#[ignore = "lavapipe compiles the whole-kernel shaders in minutes: run with --ignored"]
fn rhs_f64_on_the_gpu_matches_the_cpu() {
    whole_kernels(Precision::F64, 1e-13);
}

#[test]
#[ignore = "lavapipe compiles the whole-kernel shaders in minutes: run with --ignored"]
fn rhs_f32_on_the_gpu_is_within_its_rounding() {
    whole_kernels(Precision::F32, 1e-5);
}
