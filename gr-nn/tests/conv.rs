//! Conv3d against a direct loop implementation, central finite differences of all three
//! gradients, and the errors for bad shapes.

mod common;

use common::{fd_check, random, rel_err};
use gr_core::tape::Tape;
use gr_nn::{Conv3d, ConvBackend, NnError, Padding};
use ndarray::{ArrayD, IxDyn};

/// The convolution by its definition: six nested loops with explicit zero padding.
fn direct(conv: &Conv3d, x: &ArrayD<f64>, w: &ArrayD<f64>, b: Option<&ArrayD<f64>>) -> ArrayD<f64> {
    let k = conv.kernel();
    let p = match conv.padding() {
        Padding::Same => (k - 1) / 2,
        Padding::Valid => 0,
    } as isize;
    let s = x.shape();
    let out = conv.output_shape(s).unwrap();
    let mut y = ArrayD::zeros(IxDyn(&out));
    for bi in 0..out[0] {
        for o in 0..out[1] {
            for i in 0..out[2] {
                for j in 0..out[3] {
                    for l in 0..out[4] {
                        let mut acc = b.map_or(0.0, |b| b[[o]]);
                        for c in 0..s[1] {
                            for a in 0..k {
                                for bb in 0..k {
                                    for d in 0..k {
                                        let (xi, xj, xl) = (
                                            (i + a) as isize - p,
                                            (j + bb) as isize - p,
                                            (l + d) as isize - p,
                                        );
                                        let inside =
                                            |v: isize, n: usize| v >= 0 && (v as usize) < n;
                                        if inside(xi, s[2]) && inside(xj, s[3]) && inside(xl, s[4])
                                        {
                                            acc += w[[o, c, a, bb, d]]
                                                * x[[bi, c, xi as usize, xj as usize, xl as usize]];
                                        }
                                    }
                                }
                            }
                        }
                        y[[bi, o, i, j, l]] = acc;
                    }
                }
            }
        }
    }
    y
}

/// The value of the convolution node.
fn ours(conv: &Conv3d, x: &ArrayD<f64>, w: &ArrayD<f64>, b: Option<&ArrayD<f64>>) -> ArrayD<f64> {
    let mut tape = Tape::new();
    let xv = tape.constant(x.clone()).unwrap();
    let wv = tape.constant(w.clone()).unwrap();
    let bv = b.map(|b| tape.constant(b.clone()).unwrap());
    let y = conv.apply(&mut tape, xv, wv, bv).unwrap();
    tape.value(y).unwrap().to_owned()
}

#[test]
fn forward_matches_the_definition() {
    let cases = [
        (3, 4, 3, Padding::Same, true, [2, 3, 6, 5, 7]),
        (3, 4, 3, Padding::Valid, true, [2, 3, 6, 5, 7]),
        (2, 5, 1, Padding::Same, false, [1, 2, 4, 3, 2]),
        (2, 3, 5, Padding::Same, true, [1, 2, 6, 6, 6]),
        (2, 3, 5, Padding::Valid, false, [2, 2, 5, 6, 7]),
        (1, 1, 2, Padding::Valid, true, [1, 1, 3, 4, 2]),
        // Many planes per work block (small x-y planes) and a block that ends inside the box.
        (3, 2, 3, Padding::Same, true, [2, 3, 40, 3, 3]),
        // Rows longer than one AVX-512 tile along z, channel counts off the tile sizes.
        (5, 19, 3, Padding::Same, true, [1, 5, 3, 4, 53]),
        (17, 9, 3, Padding::Valid, true, [1, 17, 4, 3, 30]),
    ];
    for (seed, (cin, cout, k, pad, bias, shape)) in cases.into_iter().enumerate() {
        let conv = Conv3d::new(cin, cout, k, pad, bias).unwrap();
        let x = random(&shape, 10 + seed as u64);
        let w = random(&conv.weight_shape(), 20 + seed as u64);
        let b = bias.then(|| random(&[cout], 30 + seed as u64));
        let want = direct(&conv, &x, &w, b.as_ref());
        let got = ours(&conv, &x, &w, b.as_ref());
        let e = rel_err(&got, &want);
        assert!(
            e < 1e-14,
            "case {seed} ({cin}->{cout}, k={k}, {pad:?}, {shape:?}): error {e:e}"
        );
    }
}

/// Gradients of `L = Σ r·conv(x, w, b)` against central differences of every entry of x, w
/// and b (L is linear in each, so the differences are exact up to rounding).
fn check_gradients(padding: Padding) {
    let conv = Conv3d::new(3, 4, 3, padding, true).unwrap();
    let x = random(&[2, 3, 6, 6, 6], 1);
    let w = random(&conv.weight_shape(), 2);
    let b = random(&[4], 3);
    let r = random(&conv.output_shape(x.shape()).unwrap(), 4);
    let loss =
        |x: &ArrayD<f64>, w: &ArrayD<f64>, b: &ArrayD<f64>| (ours(&conv, x, w, Some(b)) * &r).sum();
    let mut tape = Tape::new();
    let (xv, wv, bv) = (
        tape.input(x.clone(), true).unwrap(),
        tape.input(w.clone(), true).unwrap(),
        tape.input(b.clone(), true).unwrap(),
    );
    let y = conv.apply(&mut tape, xv, wv, Some(bv)).unwrap();
    let grads = tape.backward_with(y, r.clone()).unwrap();
    let h = 1e-3;
    let ex = fd_check(|x| loss(x, &w, &b), &x, grads.get(xv).unwrap(), h);
    let ew = fd_check(|w| loss(&x, w, &b), &w, grads.get(wv).unwrap(), h);
    let eb = fd_check(|b| loss(&x, &w, b), &b, grads.get(bv).unwrap(), h);
    assert!(
        ex < 1e-10 && ew < 1e-10 && eb < 1e-10,
        "{padding:?}: x {ex:e}, w {ew:e}, b {eb:e}"
    );
}

#[test]
fn gradients_same_match_finite_differences() {
    check_gradients(Padding::Same);
}

#[test]
fn gradients_valid_match_finite_differences() {
    check_gradients(Padding::Valid);
}

/// The value and the three gradients of each SIMD backend (AVX2, AVX-512; where the CPU
/// lacks one a note says it is skipped) against the portable backend, on shapes off the tile
/// sizes (odd extents, channel counts that are no multiple of the tiles' rows, columns or
/// output channels, rows shorter and longer than a tile along z, kernels 1 and 3, both
/// paddings); and each backend gives the same bits on 1, 2 and 3 threads (a training run is
/// deterministic given its seed).
#[test]
fn simd_and_portable_backends_agree_and_do_not_depend_on_the_threads() {
    let run =
        |conv: &Conv3d, x: &ArrayD<f64>, w: &ArrayD<f64>, b: &ArrayD<f64>, r: &ArrayD<f64>| {
            let mut tape = Tape::new();
            let (xv, wv, bv) = (
                tape.input(x.clone(), true).unwrap(),
                tape.input(w.clone(), true).unwrap(),
                tape.input(b.clone(), true).unwrap(),
            );
            let y = conv.apply(&mut tape, xv, wv, Some(bv)).unwrap();
            let value = tape.value(y).unwrap().to_owned();
            let g = tape.backward_with(y, r.clone()).unwrap();
            [
                value,
                g.get(xv).unwrap().clone(),
                g.get(wv).unwrap().clone(),
                g.get(bv).unwrap().clone(),
            ]
        };
    for (seed, (cin, cout, k, pad, shape)) in [
        (5, 19, 3, Padding::Same, [2, 5, 4, 5, 29]),
        (17, 9, 3, Padding::Valid, [1, 17, 5, 4, 31]),
        (25, 64, 3, Padding::Same, [1, 25, 3, 6, 22]),
        (64, 25, 3, Padding::Same, [1, 64, 2, 3, 22]),
        // Many blocks of x-planes (the portable weight gradient sums over them).
        (4, 8, 3, Padding::Same, [2, 4, 22, 22, 22]),
        // Tiny odd boxes: rows shorter than a tile, a single channel in and out.
        (1, 1, 3, Padding::Same, [1, 1, 3, 1, 5]),
        (3, 7, 3, Padding::Valid, [2, 3, 3, 5, 3]),
        (13, 11, 3, Padding::Same, [1, 13, 5, 7, 13]),
        // Kernel 1: one tap, same and valid alike.
        (7, 5, 1, Padding::Same, [2, 7, 3, 5, 9]),
        (6, 13, 1, Padding::Valid, [1, 6, 4, 3, 27]),
    ]
    .into_iter()
    .enumerate()
    {
        let conv = Conv3d::new(cin, cout, k, pad, true).unwrap();
        let s = 40 + 10 * seed as u64;
        let x = random(&shape, s);
        let w = random(&conv.weight_shape(), s + 1);
        let b = random(&[cout], s + 2);
        let r = random(&conv.output_shape(&shape).unwrap(), s + 3);
        let bits = |a: &[ArrayD<f64>; 4]| -> Vec<Vec<u64>> {
            a.iter()
                .map(|v| v.iter().map(|x| x.to_bits()).collect())
                .collect()
        };
        let on_threads = |conv: &Conv3d| {
            let runs: Vec<[ArrayD<f64>; 4]> = [1, 2, 3]
                .into_iter()
                .map(|t| {
                    rayon::ThreadPoolBuilder::new()
                        .num_threads(t)
                        .build()
                        .unwrap()
                        .install(|| run(conv, &x, &w, &b, &r))
                })
                .collect();
            for (t, other) in runs.iter().enumerate().skip(1) {
                assert!(
                    bits(other) == bits(&runs[0]),
                    "case {seed}, {:?}: {} threads differ from 1",
                    conv.backend(),
                    t + 1
                );
            }
            runs.into_iter().next().unwrap()
        };
        let portable = on_threads(&conv.clone().with_backend(ConvBackend::Portable).unwrap());
        for backend in [ConvBackend::Avx2, ConvBackend::Avx512] {
            let fast = match conv.clone().with_backend(backend) {
                Ok(conv) => on_threads(&conv),
                Err(e) => {
                    println!("case {seed}: {backend:?} backend skipped ({e})");
                    continue;
                }
            };
            for (what, (a, b)) in ["value", "x", "weight", "bias"]
                .iter()
                .zip(fast.iter().zip(&portable))
            {
                let e = rel_err(a, b);
                assert!(
                    e < 1e-13,
                    "case {seed} ({cin}->{cout}, k={k}, {pad:?}, {shape:?}), {backend:?}, \
                     {what}: error {e:e}"
                );
            }
        }
    }
}

/// `Auto` runs on the fastest backend the CPU has (AVX-512, then AVX2, then portable; unless
/// `GR_SIMD` is set, which `tests/simd_env.rs` checks); asking for a SIMD backend on a CPU
/// without it is a typed error naming what the CPU lacks, and the layer keeps the backend it
/// was given.
#[test]
fn backends_are_chosen_explicitly_and_checked_against_the_cpu() {
    #[cfg(target_arch = "x86_64")]
    let (avx512, avx2) = (
        std::arch::is_x86_feature_detected!("avx512f"),
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
    );
    #[cfg(not(target_arch = "x86_64"))]
    let (avx512, avx2) = (false, false);
    let best = if avx512 {
        ConvBackend::Avx512
    } else if avx2 {
        ConvBackend::Avx2
    } else {
        ConvBackend::Portable
    };
    if std::env::var_os(gr_nn::conv::SIMD_ENV).is_some_and(|v| !v.is_empty()) {
        println!("GR_SIMD is set: the choice of Auto not checked here");
    } else {
        assert_eq!(ConvBackend::Auto.resolve().unwrap(), best);
    }
    assert_eq!(
        ConvBackend::Portable.resolve().unwrap(),
        ConvBackend::Portable
    );
    let conv = Conv3d::new(2, 3, 3, Padding::Same, true).unwrap();
    assert_eq!(conv.backend(), ConvBackend::Auto);
    let portable = conv.clone().with_backend(ConvBackend::Portable).unwrap();
    assert_eq!(portable.backend(), ConvBackend::Portable);
    for (backend, has, needs) in [
        (ConvBackend::Avx2, avx2, "AVX2 and FMA"),
        (ConvBackend::Avx512, avx512, "AVX-512F"),
    ] {
        assert_eq!(backend.resolve().ok(), has.then_some(backend));
        match conv.clone().with_backend(backend) {
            Ok(c) => {
                assert!(has, "{backend:?} accepted on a CPU without {needs}");
                assert_eq!(c.backend(), backend);
            }
            Err(e) => {
                assert!(!has, "{backend:?} refused on a CPU with {needs}: {e}");
                assert!(
                    matches!(e, NnError::BackendUnavailable { backend: b, .. } if b == backend),
                    "{e}"
                );
                assert!(e.to_string().contains(needs), "{e}");
            }
        }
    }
}

#[test]
fn only_the_gradients_asked_for_are_returned() {
    let conv = Conv3d::new(2, 2, 3, Padding::Same, true).unwrap();
    let mut tape = Tape::new();
    let x = tape.constant(random(&[1, 2, 4, 4, 4], 5)).unwrap();
    let w = tape.input(random(&conv.weight_shape(), 6), true).unwrap();
    let b = tape.constant(random(&[2], 7)).unwrap();
    let y = conv.apply(&mut tape, x, w, Some(b)).unwrap();
    let s = tape.sum(y).unwrap();
    let g = tape.backward(s).unwrap();
    assert_eq!(g.len(), 1);
    assert!(g.get(w).is_some() && g.get(x).is_none());
}

#[test]
fn bad_shapes_are_errors_that_say_what_was_expected() {
    let conv = Conv3d::new(3, 4, 3, Padding::Same, true).unwrap();
    let mut tape = Tape::new();
    let x = tape.constant(random(&[1, 2, 4, 4, 4], 1)).unwrap();
    let w = tape.constant(random(&conv.weight_shape(), 2)).unwrap();
    let b = tape.constant(random(&[4], 3)).unwrap();
    let e = conv.apply(&mut tape, x, w, Some(b)).unwrap_err();
    assert!(matches!(e, NnError::Shape { .. }), "{e}");
    assert!(
        e.to_string().contains("(batch, 3, X, Y, Z)") && e.to_string().contains("[1, 2, 4, 4, 4]"),
        "{e}"
    );

    let x = tape.constant(random(&[1, 3, 4, 4, 4], 1)).unwrap();
    let w_bad = tape.constant(random(&[4, 3, 3, 3, 1], 2)).unwrap();
    let e = conv.apply(&mut tape, x, w_bad, Some(b)).unwrap_err();
    assert!(e.to_string().contains("[4, 3, 3, 3, 3]"), "{e}");
    assert!(conv.apply(&mut tape, x, w, None).is_err());
    let b_bad = tape.constant(random(&[3], 3)).unwrap();
    assert!(conv.apply(&mut tape, x, w, Some(b_bad)).is_err());

    let valid = Conv3d::new(3, 4, 5, Padding::Valid, false).unwrap();
    let w5 = tape.constant(random(&valid.weight_shape(), 2)).unwrap();
    assert!(matches!(
        valid.apply(&mut tape, x, w5, None),
        Err(NnError::Shape { .. })
    ));
    assert!(Conv3d::new(3, 4, 4, Padding::Same, true).is_err());
    assert!(Conv3d::new(0, 4, 3, Padding::Same, true).is_err());
}
