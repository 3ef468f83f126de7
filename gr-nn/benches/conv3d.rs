//! Conv3d 64→64 (k = 3, same, bias) forward and forward+backward (gradients of input, weight
//! and bias of `mean(y²)`) on 4 boxes × 64 channels × 22³, f64, and the 6-layer
//! super-resolution CNN (25→64→64→64→64→64→25, GELU between; input 4 × 25 × 22³, a
//! constant) forward+backward to the flat parameter gradient (~131 GFlop). Each runs on
//! [`ConvBackend::Auto`] (the AVX-512 kernels where the CPU has AVX-512F, else the AVX2 ones
//! where it has AVX2 and FMA, or the one `GR_SIMD` names); the CNN is also timed on
//! [`ConvBackend::Portable`], the matrixmultiply kernels, for a before/after in one run.
//! Wall time on all of rayon's threads (`RAYON_NUM_THREADS` to change). The first line
//! printed names the path `Auto` takes, the CPU, the threads and `GLIBC_TUNABLES` (whose
//! `glibc.malloc.hugetlb=1` puts the large arrays on huge pages).
//! `conv3d_torch.py` beside this file times the same in PyTorch (f64, 2 threads).
//!
//! Run: `cargo bench -p gr-nn --bench conv3d` (append `-- cnn` for the CNN only).

use criterion::{criterion_group, criterion_main, Criterion};
use gr_core::rng::SplitMix64;
use gr_core::tape::Tape;
use gr_nn::{Conv3d, ConvBackend, Gelu, Module, Padding, Sequential};
use ndarray::{ArrayD, IxDyn};

fn random(shape: &[usize], seed: u64) -> ArrayD<f64> {
    let mut r = SplitMix64(seed);
    ArrayD::from_shape_simple_fn(IxDyn(shape), || r.uniform(-1.0, 1.0))
}

/// The super-resolution CNN: six convolutions with GELU between, on `backend`.
fn cnn(backend: ConvBackend) -> Sequential {
    let conv = |i, o| {
        Conv3d::new(i, o, 3, Padding::Same, true)
            .and_then(|c| c.with_backend(backend))
            .expect("valid conv")
    };
    let mut net = Sequential::new().push(conv(25, 64)).push(Gelu);
    for _ in 0..4 {
        net = net.push(conv(64, 64)).push(Gelu);
    }
    net.push(conv(64, 25))
}

fn bench(c: &mut Criterion) {
    let env = |name: &str| std::env::var(name).unwrap_or_else(|_| "unset".into());
    let auto = ConvBackend::Auto
        .resolve()
        .expect("the backend GR_SIMD names runs here");
    println!(
        "{}; convolutions: {}; GLIBC_TUNABLES: {}",
        gr_core::simd::machine_line().expect("GR_SIMD names a path this CPU has"),
        auto.name(),
        env("GLIBC_TUNABLES"),
    );
    let mut g = c.benchmark_group("conv3d");
    g.sample_size(10);
    let conv = Conv3d::new(64, 64, 3, Padding::Same, true).expect("valid conv");
    let params = Sequential::new().push(conv.clone()).init_params(1);
    let x = random(&[4, 64, 22, 22, 22], 2);
    g.bench_function("64->64 k3 same 4x22^3 forward", |b| {
        b.iter(|| {
            let mut tape = Tape::new();
            let xv = tape.constant(x.clone()).expect("input");
            let w = tape
                .constant(params.get("0.weight").expect("w").clone())
                .expect("w");
            let bias = tape
                .constant(params.get("0.bias").expect("b").clone())
                .expect("b");
            conv.apply(&mut tape, xv, w, Some(bias)).expect("forward")
        });
    });
    g.bench_function("64->64 k3 same 4x22^3 forward+backward", |b| {
        b.iter(|| {
            let mut tape = Tape::new();
            let vars = params.record(&mut tape).expect("params");
            let xv = tape.input(x.clone(), true).expect("input");
            let y = conv.forward(&mut tape, xv, &vars).expect("forward");
            let y2 = tape.square(y).expect("square");
            let loss = tape.mean(y2).expect("mean");
            tape.backward(loss).expect("backward")
        });
    });
    let x = random(&[4, 25, 22, 22, 22], 4);
    for backend in [ConvBackend::Auto, ConvBackend::Portable] {
        let name = format!(
            "cnn 6 layers gelu 4x22^3 forward+backward ({} path)",
            backend.resolve().expect("resolved above").name()
        );
        let net = cnn(backend);
        let params = net.init_params(3);
        g.bench_function(&name, |b| {
            b.iter(|| {
                let mut tape = Tape::new();
                let vars = params.record(&mut tape).expect("params");
                let xv = tape.constant(x.clone()).expect("input");
                let y = net.forward(&mut tape, xv, &vars).expect("forward");
                let y2 = tape.square(y).expect("square");
                let loss = tape.mean(y2).expect("mean");
                let grads = tape.backward(loss).expect("backward");
                params.flat_gradient(&vars, &grads).expect("gradient")
            });
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
