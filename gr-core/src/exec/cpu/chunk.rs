//! How a row is cut into chunks of [`Chunk::W`] points (one `f64`, or the lanes of a SIMD
//! path), and the unchecked loads and stores of the hot loops.

pub(super) use crate::lanes::Chunk;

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
