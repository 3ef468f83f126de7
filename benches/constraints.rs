//! Throughput of the CCZ4 constraint kernels' forward pass (grid points per second) on 12
//! boxes of 16³ and on one 64³ box of a boosted, spinning Kerr–Schild black hole (the
//! gradient is timed by `benches/adjoint.rs`): the kernel alone (`cpu::forward`, what a peer
//! such as NRPy's generated C does), and `ccz4::constraints`, which first validates the
//! inputs (every value finite, χ > 0, h_ij positive definite).
//!
//! `cargo bench --bench constraints` (set `RAYON_NUM_THREADS=1` for one core, `GR_SIMD` to
//! force a SIMD path); the first line names the CPU and the SIMD path.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use gr::core::ccz4::{self, Ccz4Evolved, Ccz4Metric, Ricci};

mod common;
use common::{forward_only, kerr_boxes, DX};

fn forward(c: &mut Criterion) {
    println!("{}", gr::core::simd::machine_line().unwrap());
    let mut g = c.benchmark_group("ccz4_forward");
    for (label, n, nb) in [("12x16^3", 16usize, 12usize), ("1x64^3", 64, 1)] {
        let boxes = kerr_boxes(n, nb);
        let points = (nb * (n - 4).pow(3)) as u64;
        g.throughput(Throughput::Elements(points));
        g.bench_with_input(BenchmarkId::new("Metric", label), &boxes, |b, x| {
            b.iter(|| forward_only::<Ccz4Metric>(x))
        });
        g.bench_with_input(BenchmarkId::new("Evolved", label), &boxes, |b, x| {
            b.iter(|| forward_only::<Ccz4Evolved>(x))
        });
        for ricci in [Ricci::Metric, Ricci::Evolved] {
            g.bench_with_input(
                BenchmarkId::new(format!("{ricci:?}+validation"), label),
                &boxes,
                |b, boxes| b.iter(|| ccz4::constraints(boxes, DX, ricci, 0.0).unwrap()),
            );
        }
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = forward
}
criterion_main!(benches);
