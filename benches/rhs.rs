//! Throughput of the CCZ4 right-hand side (`Ccz4Rhs`: GRTeclyn's `CCZ4RHS` with the
//! moving-puncture gauge, advection and dissipation, default parameters) on one 64³ box (70³
//! with its 3 ghost points per face) and on 12 boxes of 16³, with 1 and 2 threads, forward and
//! loss-style adjoint (the loss `Σ rhs² / n` and its gradient in one reverse pass), on a
//! boosted, spinning Kerr–Schild black hole.
//!
//! `cargo bench --bench rhs` (`GR_SIMD` forces a SIMD path). The first lines name the CPU and
//! the SIMD path, and the operation counts per point: the generated pointwise code after CSE
//! and the stencils.
//! `GR_RHS_TABLE_ONLY=1` skips criterion and prints a side-by-side table (best of several
//! interleaved runs) of points/s and the ratio (loss + gradient) / forward.

use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput};
use gr::core::ccz4_rhs::Ccz4Rhs;
use gr::core::{D1Kind, PointKernel, Stencil};

mod common;
use common::{best_of, forward_only, gradient_buffer, kerr_boxes, loss_and_gradient, DX};

/// (label, points per edge, boxes).
const CASES: [(&str, usize, usize); 2] = [("1x64^3", 70, 1), ("12x16^3", 16, 12)];

/// Floating-point operations per point of the stencils the kernel reads (an FMA counts 2): per
/// slot, a multiply and an add per tap and the scaling; the folded centred first derivative
/// one subtraction and one FMA per pair of taps.
fn stencil_flops<K: PointKernel>() -> usize {
    let info = &K::INFO;
    let d1: usize = info
        .d1
        .iter()
        .map(|d| {
            let taps = Stencil::of_d1(info.order, d, DX).unwrap().taps().len();
            match d.kind {
                D1Kind::Centred => 3 * taps / 2 + 1,
                _ => 2 * taps + 1,
            }
        })
        .sum();
    let d2: usize = info
        .d2
        .iter()
        .map(|d| 2 * Stencil::of_d2(info.order, d, DX).unwrap().taps().len() + 1)
        .sum();
    d1 + d2
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

fn header() {
    println!("{}", gr::core::simd::machine_line().unwrap());
    let info = &Ccz4Rhs::INFO;
    println!(
        "Ccz4Rhs: {} inputs, {} outputs, {} first-derivative and one-sided slots, {} second-derivative slots; \
         flops per point: {} pointwise (forward after CSE), ~{} stencils; adjoint pointwise {}",
        info.inputs.len(),
        info.outputs.len(),
        info.d1.len(),
        info.d2.len(),
        info.forward_ops,
        stencil_flops::<Ccz4Rhs>(),
        info.adjoint_ops
    );
}

fn criterion_benches(c: &mut Criterion) {
    for (label, n, nb) in CASES {
        let boxes = kerr_boxes(n, nb);
        let mut grad = gradient_buffer(&boxes);
        let mut g = c.benchmark_group(format!("ccz4_rhs/{label}"));
        g.throughput(Throughput::Elements((nb * (n - 6).pow(3)) as u64));
        for threads in [1, 2] {
            let p = pool(threads);
            g.bench_with_input(
                BenchmarkId::new("forward", format!("{threads} thread(s)")),
                &boxes,
                |b, x| b.iter(|| p.install(|| forward_only::<Ccz4Rhs>(x))),
            );
            g.bench_with_input(
                BenchmarkId::new("loss+grad", format!("{threads} thread(s)")),
                &boxes,
                |b, x| b.iter(|| p.install(|| loss_and_gradient::<Ccz4Rhs>(x, &mut grad))),
            );
        }
        g.finish();
    }
}

/// Points per second and the ratio (loss + gradient) / forward, best of interleaved runs.
fn table() {
    println!(
        "{:>8} {:>8} {:>16} {:>16} {:>10}",
        "case", "threads", "forward pts/s", "loss+grad pts/s", "ratio"
    );
    for (label, n, nb) in CASES {
        let boxes = kerr_boxes(n, nb);
        let mut grad = gradient_buffer(&boxes);
        let points = (nb * (n - 6).pow(3)) as f64;
        for threads in [1, 2] {
            let p = pool(threads);
            let (mut tf, mut tg) = (Duration::MAX, Duration::MAX);
            for _ in 0..5 {
                tf = tf.min(
                    best_of(3, &mut || {
                        drop(p.install(|| forward_only::<Ccz4Rhs>(&boxes)))
                    })
                    .0,
                );
                tg = tg.min(
                    best_of(3, &mut || {
                        p.install(|| loss_and_gradient::<Ccz4Rhs>(&boxes, &mut grad));
                    })
                    .0,
                );
            }
            let (f, gr) = (tf.as_secs_f64(), tg.as_secs_f64());
            println!(
                "{label:>8} {threads:>8} {:>16.3e} {:>16.3e} {:>10.2}",
                points / f,
                points / gr,
                gr / f
            );
        }
    }
}

fn main() {
    header();
    if std::env::var_os("GR_RHS_TABLE_ONLY").is_none() {
        let mut c = Criterion::default().sample_size(10).configure_from_args();
        criterion_benches(&mut c);
        c.final_summary();
    }
    table();
}
