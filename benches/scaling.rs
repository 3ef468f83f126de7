//! How the CCZ4 kernels scale, the constraints (metric Ricci) and the right-hand side: grid
//! points per second of the forward pass and of the loss with its gradient, for one box of
//! 16³, 32³, 64³ and 128³ and for 1 to
//! 1000 boxes of 16³, on 1 and on 2 threads, side by side in one run, with the bytes per
//! interior point that each holds (input and result). Flat rows mean the blocking works: the
//! work per point does not grow with the box or with the number of boxes.
//!
//! `cargo bench --bench scaling` (`GR_SIMD` forces a SIMD path; `GR_SCALING_REPEAT=k` takes
//! the best of `k` runs, default 3). The first line names the CPU and the SIMD path.

use std::hint::black_box;
use std::time::Duration;

use gr::core::ccz4::Ccz4Metric;
use gr::core::ccz4_rhs::Ccz4Rhs;
use gr::core::{Boxes, PointKernel};

mod common;
use common::{best_of, forward_only, gradient_buffer, kerr_boxes, loss_and_gradient};

/// Interior points per second, in millions.
fn rate(points: usize, t: Duration) -> f64 {
    points as f64 / t.as_secs_f64() / 1e6
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` does not, and gets no run.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let reps = std::env::var("GR_SCALING_REPEAT")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    println!("{}", gr::core::simd::machine_line().unwrap());
    let pools: Vec<_> = [1, 2]
        .into_iter()
        .map(|t| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
        })
        .collect();
    println!("M interior points/s (best of {reps}); bytes per interior point: input + result");
    println!(
        "{:<11} {:<14} {:>9} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9}",
        "kernel",
        "case",
        "points",
        "fwd 1 thr",
        "fwd 2 thr",
        "grad 1 thr",
        "grad 2 thr",
        "B/pt fwd",
        "B/pt grad"
    );
    let cases = [
        (16, 1),
        (32, 1),
        (64, 1),
        (128, 1),
        (16, 10),
        (16, 100),
        (16, 1000),
    ];
    for (n, nb) in cases {
        let boxes = kerr_boxes(n, nb);
        row::<Ccz4Metric>(&boxes, &pools, reps);
        row::<Ccz4Rhs>(&boxes, &pools, reps);
    }
}

/// One row of the table: `K` on `boxes`, forward and loss + gradient on each pool.
fn row<K: PointKernel>(boxes: &Boxes, pools: &[rayon::ThreadPool], reps: usize) {
    let (n, nb) = (boxes.n(), boxes.n_boxes());
    let points = nb * (n - 2 * K::INFO.ghost()).pow(3);
    let mut grad = gradient_buffer(boxes);
    let mut fwd = Vec::new();
    let mut grd = Vec::new();
    for pool in pools {
        pool.install(|| {
            let (tf, _) = best_of(reps, &mut || {
                black_box(forward_only::<K>(black_box(boxes)));
            });
            let (tg, _) = best_of(reps, &mut || {
                black_box(loss_and_gradient::<K>(black_box(boxes), &mut grad));
            });
            fwd.push(rate(points, tf));
            grd.push(rate(points, tg));
        });
    }
    let input = boxes.data.len() * 8;
    let output = points * K::INFO.outputs.len() * 8;
    println!(
        "{:<11} {:<14} {points:>9} {:>10.2} {:>10.2} {:>10.2} {:>10.2} {:>9.0} {:>9.0}",
        K::INFO.name,
        format!("{nb} x {n}^3"),
        fwd[0],
        fwd[1],
        grd[0],
        grd[1],
        (input + output) as f64 / points as f64,
        (2 * input) as f64 / points as f64,
    );
}
