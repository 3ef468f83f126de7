//! Tests only: the AVX-512 backend's tile shapes (8 × 24 shift tiles, 12 × 16 weight-gradient
//! tiles) on an emulated vector of 8 lanes (plain arrays), so that the generic drivers of
//! [`simd`](super::simd) run with 8 lanes and those shapes on a CPU without AVX-512, against
//! the portable backend.

use std::cell::Cell;

use super::simd::{tiles, Simd};

/// An 8-lane vector of arrays: runs on every x86_64 CPU.
#[derive(Clone, Copy, Debug)]
pub(super) struct Emulated8;

impl Simd for Emulated8 {
    type V = [f64; 8];
    const LANES: usize = 8;

    #[inline(always)]
    fn zero(self) -> [f64; 8] {
        [0.0; 8]
    }

    #[inline(always)]
    fn splat(self, x: f64) -> [f64; 8] {
        [x; 8]
    }

    #[inline(always)]
    fn fmadd(self, a: [f64; 8], b: [f64; 8], c: [f64; 8]) -> [f64; 8] {
        std::array::from_fn(|k| a[k].mul_add(b[k], c[k]))
    }

    #[inline(always)]
    unsafe fn load(self, p: *const f64) -> [f64; 8] {
        // SAFETY: the caller vouches for `p .. p + 8`.
        unsafe { p.cast::<[f64; 8]>().read_unaligned() }
    }

    #[inline(always)]
    unsafe fn store(self, p: *mut f64, v: [f64; 8]) {
        // SAFETY: the caller vouches for `p .. p + 8`.
        unsafe { p.cast::<[f64; 8]>().write_unaligned(v) }
    }
}

tiles!(Emulated8, "sse2", MR = 8, NQ = 24, WC = 12, WO = 16);

thread_local! {
    /// Whether `Auto` convolutions of this thread run on [`Emulated8`].
    static EMULATE: Cell<bool> = const { Cell::new(false) };
}

/// Whether [`emulating`] is on for this thread.
pub(super) fn on() -> bool {
    EMULATE.get()
}

/// Runs `f` with the `Auto` convolutions of this thread on [`Emulated8`].
fn emulating<R>(f: impl FnOnce() -> R) -> R {
    EMULATE.set(true);
    let r = f();
    EMULATE.set(false);
    r
}

#[cfg(test)]
mod tests {
    use gr_core::rng::SplitMix64;
    use gr_core::tape::Tape;
    use ndarray::{ArrayD, IxDyn};

    use super::emulating;
    use crate::{Conv3d, ConvBackend, Padding};

    fn random(shape: &[usize], seed: u64) -> ArrayD<f64> {
        let mut r = SplitMix64(seed);
        ArrayD::from_shape_simple_fn(IxDyn(shape), || r.uniform(-1.0, 1.0))
    }

    /// Value and the gradients with respect to input, weight and bias.
    fn run(conv: &Conv3d, x: &ArrayD<f64>, seed: u64) -> Vec<ArrayD<f64>> {
        let mut tape = Tape::new();
        let w = random(&conv.weight_shape(), seed);
        let b = random(&[conv.weight_shape()[0]], seed + 1);
        let (xv, wv, bv) = (
            tape.input(x.clone(), true).unwrap(),
            tape.input(w, true).unwrap(),
            tape.input(b, true).unwrap(),
        );
        let y = conv.apply(&mut tape, xv, wv, Some(bv)).unwrap();
        let value = tape.value(y).unwrap().to_owned();
        let r = random(value.shape(), seed + 2);
        let g = tape.backward_with(y, r).unwrap();
        vec![
            value,
            g.get(xv).unwrap().clone(),
            g.get(wv).unwrap().clone(),
            g.get(bv).unwrap().clone(),
        ]
    }

    /// The 8-lane drivers and AVX-512's tile shapes give the portable backend's values: odd
    /// sizes, channel counts that fill no tile, kernels 1 and 3, both paddings.
    #[test]
    fn avx512_tile_shapes_on_8_emulated_lanes_match_the_portable_backend() {
        for (seed, (cin, cout, k, pad, shape)) in [
            (5, 19, 3, Padding::Same, [2, 5, 4, 5, 29]),
            (17, 9, 3, Padding::Valid, [1, 17, 5, 4, 31]),
            (25, 64, 3, Padding::Same, [1, 25, 3, 6, 22]),
            (1, 1, 3, Padding::Same, [1, 1, 3, 1, 5]),
            (13, 11, 3, Padding::Same, [1, 13, 5, 7, 13]),
            (6, 13, 1, Padding::Valid, [1, 6, 4, 3, 27]),
        ]
        .into_iter()
        .enumerate()
        {
            let conv = Conv3d::new(cin, cout, k, pad, true).unwrap();
            let x = random(&shape, 10 * seed as u64);
            let emulated = emulating(|| run(&conv, &x, 7));
            let portable = run(
                &conv.clone().with_backend(ConvBackend::Portable).unwrap(),
                &x,
                7,
            );
            for (what, (a, b)) in ["value", "x", "weight", "bias"]
                .iter()
                .zip(emulated.iter().zip(&portable))
            {
                let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                let err = a
                    .iter()
                    .zip(b)
                    .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
                assert!(
                    err <= 1e-13 * scale,
                    "case {seed}, {what}: {err:e} of {scale:e}"
                );
            }
        }
    }
}
