//! Cost of the gradient: forward alone against loss plus gradient (the loss `Σ out² / n` and
//! its gradient in one pass, `cpu::squares_and_gradient_into`: the adjoint computes the outputs
//! and seeds `out_bar = 2·out/n` itself, and writes the gradient into one buffer kept from call
//! to call) of the CCZ4 constraint kernels, on 12 boxes of 16³ and on one 64³ box of a
//! boosted, spinning Kerr–Schild black hole.
//!
//! - `cargo bench --bench adjoint`: criterion timings of both, then a side-by-side table
//!   (best of several interleaved runs, so that a load change on a shared machine hits both
//!   alike) with the ratio (loss + gradient) / forward. `RAYON_NUM_THREADS=1` for one core.
//! - `GR_ADJOINT_ONCE=12x16 target/release/deps/adjoint-<hash>`: computes the loss gradient of
//!   the 12-box case (metric Ricci) once and exits (`1x64` for the 64³ box), printing the
//!   sizes of the input and the gradient, a hash of the gradient's bits and the peak resident
//!   memory (`VmHWM`) after the initial data and after the gradient; run it under
//!   `/usr/bin/time -v` for the peak of the whole process. `GR_ADJOINT_REPEAT=k` computes it
//!   `k` times more (for `perf record`), `GR_ADJOINT_DUMP=file` writes the gradient to `file`
//!   (raw little-endian `f64`).
//! - `GR_ADJOINT_TABLE_ONLY=1`: skips criterion, prints the table only (`GR_ADJOINT_CASE=1x64`
//!   or `12x16`: of that case only).
//! - `GR_ADJOINT_POINTWISE=1`: times the generated pointwise functions alone, `forward` and
//!   `adjoint` (seeded as in the loss) of each kernel on one chunk of SIMD lanes whose
//!   inputs stay in the L1 cache, and prints the nanoseconds per call and their ratio. No
//!   stencils, no memory traffic: the cost of the straight-line code the macro emits, the
//!   number to watch when changing how `gr-macros` builds or emits the adjoint. The adjoint's
//!   time repeats to about 1% even on a busy machine; the forward's takes one of two values
//!   (on the AVX2 machine here ~255 or ~345 ns for the metric kernel) depending on where the
//!   stack and the allocator put the buffers, fixed within one process (`setarch -R` repeats
//!   one layout), so compare several runs.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{BenchmarkId, Criterion, Throughput};
use gr::core::ccz4::{Ccz4Evolved, Ccz4Metric};
use gr::core::rng::SplitMix64;
use gr::core::{Boxes, Chunk, OnLanes, PointKernel, Simd};
use ndarray::Array5;

mod common;
use common::{best_of, forward_only, gradient_buffer, kerr_boxes, loss_and_gradient, LAMBDA};
/// (label, points per edge, boxes).
const CASES: [(&str, usize, usize); 2] = [("12x16^3", 16, 12), ("1x64^3", 64, 1)];

fn criterion_benches(c: &mut Criterion) {
    for (label, n, nb) in CASES {
        let boxes = kerr_boxes(n, nb);
        let mut g = c.benchmark_group(format!("ccz4_gradient/{label}"));
        g.throughput(Throughput::Elements((nb * (n - 4).pow(3)) as u64));
        g.bench_with_input(BenchmarkId::new("Metric", "forward"), &boxes, |b, x| {
            b.iter(|| forward_only::<Ccz4Metric>(x))
        });
        let mut grad = gradient_buffer(&boxes);
        g.bench_with_input(BenchmarkId::new("Metric", "loss+grad"), &boxes, |b, x| {
            b.iter(|| loss_and_gradient::<Ccz4Metric>(x, &mut grad))
        });
        g.bench_with_input(BenchmarkId::new("Evolved", "forward"), &boxes, |b, x| {
            b.iter(|| forward_only::<Ccz4Evolved>(x))
        });
        g.bench_with_input(BenchmarkId::new("Evolved", "loss+grad"), &boxes, |b, x| {
            b.iter(|| loss_and_gradient::<Ccz4Evolved>(x, &mut grad))
        });
        g.finish();
    }
}

/// Forward and loss + gradient timed alternately (best of `rounds` rounds each): (forward,
/// loss + gradient) as (wall, CPU) times.
fn side_by_side<K: PointKernel>(
    boxes: &Boxes,
    rounds: usize,
) -> ((Duration, Duration), (Duration, Duration)) {
    let min2 = |a: (Duration, Duration), b: (Duration, Duration)| (a.0.min(b.0), a.1.min(b.1));
    let mut tf = (Duration::MAX, Duration::MAX);
    let mut tg = tf;
    let mut grad = gradient_buffer(boxes);
    // Warm-up (page faults of the result buffers, caches).
    black_box(loss_and_gradient::<K>(boxes, &mut grad));
    for _ in 0..rounds {
        tf = min2(
            tf,
            best_of(3, &mut || {
                black_box(forward_only::<K>(black_box(boxes)));
            }),
        );
        tg = min2(
            tg,
            best_of(3, &mut || {
                black_box(loss_and_gradient::<K>(black_box(boxes), &mut grad));
            }),
        );
    }
    (tf, tg)
}

fn table() {
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| {
        std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .to_string()
    });
    for info in [Ccz4Metric::INFO, Ccz4Evolved::INFO] {
        println!(
            "{}: {} inputs, {} d1 + {} d2 slots, {} forward / {} adjoint ops per point",
            info.name,
            info.inputs.len(),
            info.d1.len(),
            info.d2.len(),
            info.forward_ops,
            info.adjoint_ops
        );
    }
    println!(
        "\nside by side, best of interleaved runs, {threads} thread(s); wall time, and the \
         process's CPU time (all threads) in brackets:"
    );
    println!(
        "{:<10} {:<8} {:>20} {:>22} {:>14}",
        "case", "kernel", "forward ms", "loss+grad ms", "ratio"
    );
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let only = std::env::var("GR_ADJOINT_CASE").ok();
    for (label, n, nb) in CASES {
        if only.as_deref().is_some_and(|c| !label.starts_with(c)) {
            continue;
        }
        let boxes = kerr_boxes(n, nb);
        let rounds = if n >= 64 { 5 } else { 10 };
        for (name, (tf, tg)) in [
            ("Metric", side_by_side::<Ccz4Metric>(&boxes, rounds)),
            ("Evolved", side_by_side::<Ccz4Evolved>(&boxes, rounds)),
        ] {
            println!(
                "{label:<10} {name:<8} {:>10.2} [{:>7.2}] {:>12.2} [{:>7.2}] {:>5.2} [{:>5.2}]",
                ms(tf.0),
                ms(tf.1),
                ms(tg.0),
                ms(tg.1),
                ms(tg.0) / ms(tf.0),
                ms(tg.1) / ms(tf.1)
            );
        }
    }
}

/// One gradient of the `case` boxes (`12x16` or `1x64`), for `/usr/bin/time -v`.
fn once(case: &str) {
    let (n, nb) = match case {
        "12x16" => (16, 12),
        "1x64" => (64, 1),
        other => panic!("GR_ADJOINT_ONCE must be 12x16 or 1x64, got {other}"),
    };
    let boxes = kerr_boxes(n, nb);
    let hwm_data = peak_rss_kb();
    let mut grad = gradient_buffer(&boxes);
    let loss = loss_and_gradient::<Ccz4Metric>(&boxes, &mut grad);
    let hwm_grad = peak_rss_kb();
    // `GR_ADJOINT_DUMP=file`: the gradient's values as raw little-endian f64, to compare
    // builds.
    if let Ok(path) = std::env::var("GR_ADJOINT_DUMP") {
        let bytes: Vec<u8> = grad.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(&path, bytes).unwrap();
    }
    // For profiling: `GR_ADJOINT_REPEAT=k` computes it k times more.
    let repeat = std::env::var("GR_ADJOINT_REPEAT").map_or(0, |k| k.parse().unwrap());
    for _ in 0..repeat {
        black_box(loss_and_gradient::<Ccz4Metric>(
            black_box(&boxes),
            &mut grad,
        ));
    }
    let mb = |a: &Array5<f64>| (a.len() * 8) as f64 / 1e6;
    // FNV-1a of the bits of the gradient: equal hashes, bit-identical gradients.
    let hash = grad.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, v| {
        (h ^ v.to_bits()).wrapping_mul(0x0100_0000_01b3)
    });
    println!(
        "{case}: loss {loss:.6e}, |grad|_1 {:.6e}, hash {hash:016x}; input {:.2} MB, \
         gradient {:.2} MB, 4 x (input + gradient) = {:.2} MB",
        grad.iter().map(|v| v.abs()).sum::<f64>(),
        mb(&boxes.data),
        mb(&grad),
        4.0 * (mb(&boxes.data) + mb(&grad))
    );
    println!(
        "peak resident memory (VmHWM): {:.2} MB after the initial data, {:.2} MB after the \
         gradient",
        hwm_data as f64 / 1e3,
        hwm_grad as f64 / 1e3
    );
}

/// Nanoseconds per call of `K::forward` and of `K::adjoint` on one chunk of lanes `S` (run by
/// [`Simd::run`] on the path of `GR_SIMD` or the CPU's best), best
/// of 15 alternated rounds of 20 000 calls each. The inputs are a perturbed flat metric
/// (`h_ij = δ_ij + O(0.1)`, `χ ≈ 0.5`, everything else `O(0.1)`), so that every value is an
/// ordinary double (no NaN, no subnormals); the adjoint gets `out_bar = 1` and output weights
/// 0.1, as in the loss, which seeds it from the outputs.
struct Pointwise<K>(std::marker::PhantomData<K>);

impl<K: PointKernel> OnLanes for Pointwise<K> {
    type Output = (f64, f64);

    #[inline(always)]
    fn run<S: Chunk>(self) -> (f64, f64) {
        let info = &K::INFO;
        let mut rng = SplitMix64(1);
        let mut small = || S::from_f64(rng.uniform(-0.05, 0.05));
        let u: Vec<S> = info
            .inputs
            .iter()
            .map(|name| {
                let base = match *name {
                    "chi" => 0.5,
                    "h11" | "h22" | "h33" => 1.0,
                    _ => 0.0,
                };
                S::from_f64(base) + small()
            })
            .collect();
        let d1: Vec<S> = info.d1.iter().map(|_| small()).collect();
        let d2: Vec<S> = info.d2.iter().map(|_| small()).collect();
        let zero = S::from_f64(0.0);
        let out_bar = vec![S::from_f64(1.0); info.outputs.len()];
        let out_weight = vec![0.1; info.outputs.len()];
        let mut out = vec![zero; info.outputs.len()];
        let (mut u_bar, mut d1_bar, mut d2_bar) = (
            vec![zero; u.len()],
            vec![zero; d1.len()],
            vec![zero; d2.len()],
        );
        const CALLS: usize = 20_000;
        let per_call = |t: Instant| t.elapsed().as_secs_f64() * 1e9 / CALLS as f64;
        let (mut tf, mut ta) = (f64::MAX, f64::MAX);
        for _ in 0..15 {
            let t = Instant::now();
            for _ in 0..CALLS {
                K::forward(black_box(&u), &d1, &d2, &LAMBDA, black_box(&mut out));
            }
            tf = tf.min(per_call(t));
            let t = Instant::now();
            for _ in 0..CALLS {
                K::adjoint(
                    black_box(&u),
                    &d1,
                    &d2,
                    &LAMBDA,
                    &out_bar,
                    &out_weight,
                    &mut out,
                    &mut u_bar,
                    &mut d1_bar,
                    black_box(&mut d2_bar),
                );
            }
            ta = ta.min(per_call(t));
        }
        (tf, ta)
    }
}

/// [`Pointwise`] on the current SIMD path.
fn pointwise<K: PointKernel>() -> (f64, f64) {
    Simd::current()
        .expect("GR_SIMD names a path this CPU has")
        .run(Pointwise::<K>(std::marker::PhantomData))
}

/// The process's peak resident set size so far (`VmHWM` of `/proc/self/status`), in kB (0
/// where there is no such file).
fn peak_rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        })
        .unwrap_or(0)
}

fn main() {
    println!("{}", gr::core::simd::machine_line().unwrap());
    if std::env::var_os("GR_ADJOINT_POINTWISE").is_some() {
        let path = Simd::current()
            .expect("GR_SIMD names a path this CPU has")
            .path();
        println!(
            "pointwise functions alone, one chunk of {} points ({path}), ns per call:",
            path.lanes()
        );
        for (info, (tf, ta)) in [
            (Ccz4Metric::INFO, pointwise::<Ccz4Metric>()),
            (Ccz4Evolved::INFO, pointwise::<Ccz4Evolved>()),
        ] {
            println!(
                "{:<12} forward {tf:>6.0}  adjoint {ta:>6.0}  ratio {:.2}  (flops per point {} / {}, ratio {:.2})",
                info.name,
                ta / tf,
                info.forward_ops,
                info.adjoint_ops,
                info.adjoint_ops as f64 / info.forward_ops as f64
            );
        }
        return;
    }
    if let Ok(case) = std::env::var("GR_ADJOINT_ONCE") {
        once(&case);
        return;
    }
    if std::env::var_os("GR_ADJOINT_TABLE_ONLY").is_none() {
        let mut c = Criterion::default().sample_size(10).configure_from_args();
        criterion_benches(&mut c);
        c.final_summary();
    }
    table();
}
