//! The SIMD paths of the CPU executor: every path this CPU has gives the same values as the
//! portable one (each lane computes exactly the `f64` operations): the outputs bit for bit,
//! the gradients equal (a zero's sign aside), the sums of squares (added across lanes in
//! another order) to rounding; a path the CPU lacks, or an unknown name, is a typed error.

use gr_core::ccz4::{Ccz4Evolved, Ccz4Metric};
use gr_core::cpu;
use gr_core::initial_data::MetricInitialData;
use gr_core::initial_data::{sample_boxes, BoxLayout, Excision, Gauge, KerrSchild};
use gr_core::rng::SplitMix64;
use gr_core::simd::with_path;
use gr_core::{Boxes, GrError, PointKernel, Simd, SimdPath};
use ndarray::Array5;

const DX: f64 = 0.05;

/// `n_boxes` boxes of `n`³ points outside a boosted, spinning Kerr black hole, with a small
/// pseudo-random perturbation on every value (so that no two lanes see the same numbers).
fn boxes(n: usize, n_boxes: usize) -> Boxes {
    let st = KerrSchild::builder(1.0)
        .spin(0.6)
        .velocity([0.3, -0.1, 0.2])
        .build()
        .unwrap();
    let data = MetricInitialData::new(st, Gauge::Metric);
    let layout = BoxLayout::tiled([2.0, -0.4, 0.3], DX, n, 2, [n_boxes, 1, 1]).unwrap();
    let mut b = sample_boxes(&data, &layout, &Excision::none())
        .unwrap()
        .boxes;
    let mut rng = SplitMix64(7);
    b.data
        .mapv_inplace(|v| v * (1.0 + rng.uniform(-1e-3, 1e-3)));
    b
}

/// Forward, adjoint (pseudo-random cotangents) and squares with their gradient of `K` on
/// `path`.
fn run<K: PointKernel>(
    path: SimdPath,
    b: &Boxes,
) -> (Array5<f64>, Array5<f64>, Vec<f64>, Array5<f64>) {
    with_path(path, || {
        assert_eq!(Simd::current().unwrap().path(), path);
        let out = cpu::forward::<K>(b, DX, &[0.0]).unwrap();
        let mut rng = SplitMix64(3);
        let bar = out.mapv(|_| rng.uniform(-1.0, 1.0));
        let grad = cpu::adjoint::<K>(b, DX, &[0.0], bar.view()).unwrap();
        let coeffs = vec![0.5; K::INFO.outputs.len()];
        let (sq, sq_grad) = cpu::squares_and_gradient::<K>(b, DX, &[0.0], &coeffs).unwrap();
        (out, grad, sq.iter().copied().collect(), sq_grad)
    })
    .unwrap()
}

/// Every available path against the portable one, for `n`³ boxes (`n − 4` interior points
/// per row: chosen to leave a partial last chunk, or fewer points than lanes).
fn paths_agree<K: PointKernel>(n: usize) {
    let b = boxes(n, 2);
    let reference = run::<K>(SimdPath::Portable, &b);
    for path in SimdPath::available() {
        let (out, grad, sq, sq_grad) = run::<K>(path, &b);
        let what = format!("{} on {path}, {n}³", K::INFO.name);
        let bits = |a: &Array5<f64>| a.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert!(bits(&out) == bits(&reference.0), "{what}: forward differs");
        // The gradient's values are the same; where no tap reaches a value (corners of the
        // ghost planes) the paths may leave a zero of the other sign.
        let same = |a: &Array5<f64>, b: &Array5<f64>| a.iter().zip(b).all(|(x, y)| x == y);
        assert!(same(&grad, &reference.1), "{what}: adjoint differs");
        assert!(
            same(&sq_grad, &reference.3),
            "{what}: squares' gradient differs"
        );
        for (a, r) in sq.iter().zip(&reference.2) {
            assert!(
                (a - r).abs() <= 1e-14 * r.abs(),
                "{what}: squares {a} vs {r}"
            );
        }
        println!("{what}: the portable path's values");
    }
}

#[test]
fn every_path_gives_the_portable_values_metric_ricci() {
    // 13 interior points: 3 chunks of 4 and an overlapping one; one of 8 and an overlapping one.
    paths_agree::<Ccz4Metric>(17);
    // 6 interior points: lanes of 4 (with overlap), one point at a time for 8 lanes.
    paths_agree::<Ccz4Metric>(10);
}

#[test]
fn every_path_gives_the_portable_values_evolved_ricci() {
    paths_agree::<Ccz4Evolved>(17);
}

/// On every path, the results do not depend on the number of threads: bit for bit, the sums
/// of squares included (each row's sum is added by one task, the rows in a fixed order).
#[test]
fn every_path_is_independent_of_the_thread_count() {
    let b = boxes(14, 3);
    for path in SimdPath::available() {
        let on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| run::<Ccz4Evolved>(path, &b))
        };
        let (one, two, three) = (on(1), on(2), on(3));
        let bits = |r: &(Array5<f64>, Array5<f64>, Vec<f64>, Array5<f64>)| {
            let mut v: Vec<u64> =
                r.0.iter()
                    .chain(&r.1)
                    .chain(&r.3)
                    .map(|x| x.to_bits())
                    .collect();
            v.extend(r.2.iter().map(|x| x.to_bits()));
            v
        };
        assert!(bits(&one) == bits(&two), "{path}: 1 and 2 threads differ");
        assert!(bits(&one) == bits(&three), "{path}: 1 and 3 threads differ");
    }
}

#[test]
fn unknown_or_missing_paths_are_typed_errors() {
    let e = "sse9".parse::<SimdPath>().unwrap_err();
    assert!(matches!(e, GrError::Simd { .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("sse9") && msg.contains("avx512, avx2, portable"),
        "{msg}"
    );
    for p in SimdPath::ALL {
        assert_eq!(p.name().parse::<SimdPath>().unwrap(), p);
        assert_eq!(p.name().to_uppercase().parse::<SimdPath>().unwrap(), p);
        match p.select() {
            Ok(s) => assert!(p.is_available() && s.path() == p),
            Err(e) => {
                assert!(!p.is_available());
                let msg = e.to_string();
                assert!(
                    msg.contains("this CPU lacks") && msg.contains(p.name()),
                    "{msg}"
                );
                assert!(with_path(p, || ()).is_err());
            }
        }
    }
    assert!(SimdPath::available().contains(&SimdPath::Portable));
    assert_eq!(SimdPath::available()[0], SimdPath::best());
}

/// `with_path` restores the previous choice, nested or not.
#[test]
fn forcing_a_path_is_scoped_to_the_call() {
    let outside = Simd::current().unwrap().path();
    with_path(SimdPath::Portable, || {
        assert_eq!(Simd::current().unwrap().path(), SimdPath::Portable);
        with_path(SimdPath::best(), || {
            assert_eq!(Simd::current().unwrap().path(), SimdPath::best());
        })
        .unwrap();
        assert_eq!(Simd::current().unwrap().path(), SimdPath::Portable);
    })
    .unwrap();
    assert_eq!(Simd::current().unwrap().path(), outside);
}
