//! Data and timers shared by the benchmarks (each bench uses a subset, hence the `dead_code`
//! allowance).
#![allow(dead_code)]

use std::time::{Duration, Instant};

use gr::core::initial_data::{
    sample_boxes, BoxLayout, Excision, Gauge, KerrSchild, MetricInitialData,
};
use gr::core::{cpu, Boxes, PointKernel};
use ndarray::Array5;

/// The parameter of the CCZ4 constraint kernels (the cosmological constant).
pub const LAMBDA: [f64; 1] = [0.0];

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

/// The forward pass of `K` alone (the kernel, without the validation of a `Call`), with
/// its default parameters.
pub fn forward_only<K: PointKernel>(boxes: &Boxes) -> Array5<f64> {
    cpu::forward::<K>(boxes, DX, K::INFO.param_defaults).unwrap()
}

/// The loss `Σ out² / n` (default parameters), and its gradient with respect to every value of `boxes` written to
/// `grad` (a buffer kept from call to call, as a training loop keeps it), in one pass (the
/// outputs computed by the adjoint itself, as `gr_core::loss` does).
pub fn loss_and_gradient<K: PointKernel>(boxes: &Boxes, grad: &mut Array5<f64>) -> f64 {
    let ni = boxes.n() - 2 * K::INFO.ghost();
    let n = (boxes.n_boxes() * K::INFO.outputs.len() * ni.pow(3)) as f64;
    let coeffs = vec![1.0 / n; K::INFO.outputs.len()];
    let p = K::INFO.param_defaults;
    let squares =
        cpu::squares_and_gradient_into::<K>(boxes, DX, p, &coeffs, grad.view_mut()).unwrap();
    squares.sum() / n
}

/// A gradient buffer for `boxes`.
pub fn gradient_buffer(boxes: &Boxes) -> Array5<f64> {
    Array5::zeros(boxes.data.raw_dim())
}

/// CPU time of the whole process (all threads) so far: on a machine shared with other jobs it
/// counts only the time this process ran. Linux only (zero elsewhere).
#[cfg(target_os = "linux")]
pub fn process_cpu_time() -> Duration {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    const CLOCK_PROCESS_CPUTIME_ID: i32 = 2;
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid `struct timespec` (64-bit Linux layout) to write to.
    let rc = unsafe { clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime failed");
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

#[cfg(not(target_os = "linux"))]
pub fn process_cpu_time() -> Duration {
    Duration::ZERO
}

/// Best wall time and best process CPU time of `f` over `reps` runs.
pub fn best_of(reps: usize, f: &mut impl FnMut()) -> (Duration, Duration) {
    let (mut wall, mut cpu) = (Duration::MAX, Duration::MAX);
    for _ in 0..reps {
        let (t, c) = (Instant::now(), process_cpu_time());
        f();
        cpu = cpu.min(process_cpu_time() - c);
        wall = wall.min(t.elapsed());
    }
    (wall, cpu)
}
