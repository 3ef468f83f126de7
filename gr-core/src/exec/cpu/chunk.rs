//! The scalar types the executor loads from and stores to rows along `z` ([`Chunk`]: one
//! point in `f64`, or [`LANES`] points in [`Lanes`]), how a row is cut into chunks, and the
//! unchecked loads and stores of the hot loops.

use crate::real::{Lanes, Real, LANES};

/// A scalar type that the executor loads from and stores to rows along `z`: `f64` (one point)
/// or [`Lanes`] (`LANES` consecutive points).
pub(super) trait Chunk: Real {
    /// Points per value.
    const W: usize;
    /// Loads `src[0..W]` (`src.len() == W`).
    fn load(src: &[f64]) -> Self;
    /// Stores `self` into `dst[0..W]` (`dst.len() == W`).
    fn store(self, dst: &mut [f64]);
    /// `dst[k] += self[k]` for `k` in `skip..W` (`dst.len() == W`).
    fn add_from(self, dst: &mut [f64], skip: usize);
    /// `self[k]²` for `k` in `skip..W`, and 0 for the other lanes.
    fn squares_from(self, skip: usize) -> Self;
    /// `Σ self[k]` over the lanes.
    fn lane_sum(self) -> f64;
}

impl Chunk for f64 {
    const W: usize = 1;
    #[inline(always)]
    fn load(src: &[f64]) -> Self {
        src[0]
    }
    #[inline(always)]
    fn store(self, dst: &mut [f64]) {
        dst[0] = self;
    }
    #[inline(always)]
    fn add_from(self, dst: &mut [f64], skip: usize) {
        if skip == 0 {
            dst[0] += self;
        }
    }
    #[inline(always)]
    fn squares_from(self, skip: usize) -> Self {
        if skip == 0 {
            self * self
        } else {
            0.0
        }
    }
    #[inline(always)]
    fn lane_sum(self) -> f64 {
        self
    }
}

impl Chunk for Lanes {
    const W: usize = LANES;
    #[inline(always)]
    fn load(src: &[f64]) -> Self {
        Lanes::load(src)
    }
    #[inline(always)]
    fn store(self, dst: &mut [f64]) {
        Lanes::store(self, dst);
    }
    #[inline(always)]
    fn add_from(self, dst: &mut [f64], skip: usize) {
        let old = Lanes::load(dst);
        if skip == 0 {
            (old + self).store(dst);
        } else {
            // Element by element: a `copy_from_slice` of a run-time length is a call to
            // `memcpy`.
            let sum = (old + self).to_array();
            for (d, &v) in dst[..LANES].iter_mut().zip(&sum).skip(skip) {
                *d = v;
            }
        }
    }
    #[inline(always)]
    fn squares_from(self, skip: usize) -> Self {
        let sq = self * self;
        if skip == 0 {
            sq
        } else {
            Lanes::select(std::array::from_fn(|k| k >= skip), sq, Lanes::from_f64(0.0))
        }
    }
    #[inline(always)]
    fn lane_sum(self) -> f64 {
        self.to_array().iter().sum()
    }
}

/// The chunks `(start, skip)` of a row of `n >= w` points: `start` of each chunk of `w`
/// points and how many of its leading lanes an earlier chunk already covered.
pub(super) fn chunks(n: usize, w: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n.div_ceil(w)).map(move |c| chunk(n, w, c))
}

/// Chunk `c` of [`chunks`]; past the last one, the last one with every lane covered.
pub(super) fn chunk(n: usize, w: usize, c: usize) -> (usize, usize) {
    let z0 = (c * w).min(n);
    let start = z0.min(n - w);
    (start, z0 - start)
}

/// Loads `S::W` values starting at `db[i]`, without a bounds check.
///
/// # Safety
/// `i + S::W <= db.len()`.
#[inline(always)]
pub(super) unsafe fn load_unchecked<S: Chunk>(db: &[f64], i: usize) -> S {
    debug_assert!(i + S::W <= db.len());
    // SAFETY: guaranteed by the caller.
    S::load(unsafe { db.get_unchecked(i..i + S::W) })
}

/// Stores `v` to the `S::W` values starting at `dst[i]`, without a bounds check.
///
/// # Safety
/// `i + S::W <= dst.len()`.
#[inline(always)]
pub(super) unsafe fn store_unchecked<S: Chunk>(v: S, dst: &mut [f64], i: usize) {
    debug_assert!(i + S::W <= dst.len());
    // SAFETY: guaranteed by the caller.
    v.store(unsafe { dst.get_unchecked_mut(i..i + S::W) });
}
