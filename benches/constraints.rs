//! Throughput of the CCZ4 constraint kernels (grid points per second), forward alone and
//! loss plus gradient, on 12 boxes of 16³ and on one 64³ box of a boosted, spinning
//! Kerr–Schild black hole.
//!
//! `cargo bench --bench constraints` (set `RAYON_NUM_THREADS=1` for one core).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use gr::core::ccz4::{self, Ricci};
use gr::core::initial_data::{
    sample_boxes, BoxLayout, Excision, Gauge, KerrSchild, MetricInitialData,
};
use gr::core::Boxes;

/// `n_boxes` boxes of `n`³ points tiled along x, outside the horizon of a Kerr black hole.
pub fn kerr_boxes(n: usize, n_boxes: usize) -> Boxes {
    let st = KerrSchild::builder(1.0)
        .spin(0.6)
        .velocity([0.3, -0.1, 0.2])
        .build()
        .unwrap();
    let data = MetricInitialData::new(st, Gauge::Metric);
    let dx = 0.05;
    let layout = BoxLayout::tiled([2.0, -0.4, 0.3], dx, n, 2, [n_boxes, 1, 1]).unwrap();
    sample_boxes(&data, &layout, &Excision::none())
        .unwrap()
        .boxes
}

fn forward(c: &mut Criterion) {
    let mut g = c.benchmark_group("ccz4_forward");
    for (label, n, nb) in [("12x16^3", 16usize, 12usize), ("1x64^3", 64, 1)] {
        let boxes = kerr_boxes(n, nb);
        let points = (nb * (n - 4).pow(3)) as u64;
        g.throughput(Throughput::Elements(points));
        for ricci in [Ricci::Metric, Ricci::Evolved] {
            g.bench_with_input(
                BenchmarkId::new(format!("{ricci:?}"), label),
                &boxes,
                |b, boxes| b.iter(|| ccz4::constraints(boxes, 0.05, ricci, 0.0).unwrap()),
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
