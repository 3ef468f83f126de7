//! Data shared by the benchmarks.

use gr::core::initial_data::{
    sample_boxes, BoxLayout, Excision, Gauge, KerrSchild, MetricInitialData,
};
use gr::core::Boxes;

/// Grid spacing of [`kerr_boxes`].
pub const DX: f64 = 0.05;

/// `n_boxes` boxes of `n`³ points (spacing [`DX`]) tiled along x, outside the horizon of a
/// boosted, spinning Kerr black hole in Kerr–Schild coordinates.
pub fn kerr_boxes(n: usize, n_boxes: usize) -> Boxes {
    let st = KerrSchild::builder(1.0)
        .spin(0.6)
        .velocity([0.3, -0.1, 0.2])
        .build()
        .unwrap();
    let data = MetricInitialData::new(st, Gauge::Metric);
    let layout = BoxLayout::tiled([2.0, -0.4, 0.3], DX, n, 2, [n_boxes, 1, 1]).unwrap();
    sample_boxes(&data, &layout, &Excision::none())
        .unwrap()
        .boxes
}
