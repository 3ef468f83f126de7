//! Throughput of the GPU executor next to the CPU's: the forward pass and loss + gradient
//! (forward, the loss `Σ out² / n` and the adjoint with `out_bar = 2·out/n`) of a CCZ4
//! constraint kernel, on 64 boxes of 16³ and on one 128³ box of a boosted, spinning
//! Kerr–Schild black hole, for the CPU (f64) and the GPU in f64 and f32.
//!
//! `cargo bench --bench gpu` prints the adapter and a table of the best wall time of
//! `GR_GPU_BENCH_REPEAT` runs (default 3) after one warm-up run (which compiles the
//! pipelines), and the interior points per second. The GPU times are end to end from host
//! arrays: the upload of the kernel's inputs, the dispatches, the readback (and the tiling of
//! a box too large for one binding), as a user of `Device::Gpu` sees them.
//!
//! - `GR_GPU_BENCH_CASE=64x16` or `1x128`: that case only;
//! - `GR_GPU_BENCH_KERNEL=evolved`: the evolved-Γ kernel instead of the metric one;
//! - `WGPU_BACKEND`, `WGPU_ADAPTER_NAME`: which adapter (see `gr_core::gpu`).
//!
//! On Mesa's lavapipe the GPU rows run on the CPU and only show that the path works: they are
//! not GPU timings.

use std::hint::black_box;
use std::time::{Duration, Instant};

use gr::core::ccz4::{Ccz4Evolved, Ccz4Metric};
use gr::core::gpu::GpuContext;
use gr::core::{Boxes, Device, PointKernel, Precision};

mod common;
use common::{kerr_boxes, DX};

const LAMBDA: [f64; 1] = [0.0];
/// (label, points per edge, boxes).
const CASES: [(&str, usize, usize); 2] = [("64x16^3", 16, 64), ("1x128^3", 128, 1)];

/// The forward pass on `device`.
fn forward<K: PointKernel>(device: Device, boxes: &Boxes) {
    black_box(device.forward::<K>(boxes, DX, &LAMBDA).unwrap());
}

/// The loss `Σ out² / n` and its gradient on `device`.
fn loss_and_gradient<K: PointKernel>(device: Device, boxes: &Boxes) {
    let out = device.forward::<K>(boxes, DX, &LAMBDA).unwrap();
    let n = out.len() as f64;
    black_box(out.iter().map(|v| v * v).sum::<f64>() / n);
    let out_bar = out.mapv(|v| 2.0 * v / n);
    black_box(
        device
            .adjoint::<K>(boxes, DX, &LAMBDA, out_bar.view())
            .unwrap(),
    );
}

/// Best wall time of `reps` runs of `f`, after one warm-up run.
fn best(reps: usize, f: impl Fn()) -> Duration {
    f();
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .min()
        .unwrap_or(Duration::ZERO)
}

fn table<K: PointKernel>(devices: &[(&str, Device)], reps: usize) {
    let only = std::env::var("GR_GPU_BENCH_CASE").ok();
    println!(
        "{:<9} {:<10} {:>12} {:>12} {:>14} {:>12}",
        "case", "device", "forward ms", "Mpts/s", "loss+grad ms", "Mpts/s"
    );
    for (label, n, nb) in CASES {
        if only
            .as_deref()
            .is_some_and(|c| !label.starts_with(&format!("{c}^")))
        {
            continue;
        }
        let boxes = kerr_boxes(n, nb);
        let points = (nb * (n - 4).pow(3)) as f64;
        for &(name, device) in devices {
            let tf = best(reps, || forward::<K>(device, &boxes));
            let tg = best(reps, || loss_and_gradient::<K>(device, &boxes));
            let rate = |t: Duration| points / t.as_secs_f64() / 1e6;
            println!(
                "{label:<9} {name:<10} {:>12.2} {:>12.3} {:>14.2} {:>12.3}",
                tf.as_secs_f64() * 1e3,
                rate(tf),
                tg.as_secs_f64() * 1e3,
                rate(tg)
            );
        }
    }
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` does not, and gets no run.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let reps = std::env::var("GR_GPU_BENCH_REPEAT")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3);
    let ctx = GpuContext::global().unwrap_or_else(|e| panic!("{e}"));
    println!("adapter: {}", ctx.adapter());
    if ctx.adapter().device_type == "Cpu" {
        println!("(a CPU adapter: the gpu rows only show that the path works, not GPU speed)");
    }
    println!("{}", Device::Cpu.open().unwrap());
    let mut devices = vec![("cpu", Device::Cpu)];
    if ctx.adapter().f64 {
        devices.push(("gpu f64", Device::gpu(Precision::F64)));
    } else {
        println!("(the adapter has no f64: gpu f64 left out)");
    }
    devices.push(("gpu f32", Device::gpu(Precision::F32)));
    let evolved = std::env::var("GR_GPU_BENCH_KERNEL").is_ok_and(|k| k == "evolved");
    if evolved {
        println!("kernel: {}", Ccz4Evolved::INFO.name);
        table::<Ccz4Evolved>(&devices, reps);
    } else {
        println!("kernel: {}", Ccz4Metric::INFO.name);
        table::<Ccz4Metric>(&devices, reps);
    }
}
