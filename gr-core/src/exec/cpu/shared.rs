//! [`SharedOut`]: an output buffer that several tasks write at disjoint rows.

/// The output buffer of [`Forward`](super::forward::Forward) (and the gradient of [`AdjointRun`](super::adjoint::AdjointRun)), written by
/// several tasks at disjoint rows.
#[derive(Clone, Copy)]
pub(super) struct SharedOut(pub(super) *mut f64, pub(super) usize);

// SAFETY: tasks write disjoint rows only (see `Forward` and `AdjointRun`).
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// The `w` values starting at `at`.
    ///
    /// # Safety
    /// `at + w <= len`, and no other task accesses these values at the same time.
    #[inline(always)]
    #[allow(clippy::mut_from_ref)]
    pub(super) unsafe fn row(&self, at: usize, w: usize) -> &mut [f64] {
        assert!(at + w <= self.1, "output row out of range");
        // SAFETY: in bounds (checked) and exclusive (guaranteed by the caller).
        unsafe { self.row_unchecked(at, w) }
    }

    /// [`SharedOut::row`] without the bounds check.
    ///
    /// # Safety
    /// As [`SharedOut::row`].
    #[inline(always)]
    #[allow(clippy::mut_from_ref)]
    pub(super) unsafe fn row_unchecked(&self, at: usize, w: usize) -> &mut [f64] {
        debug_assert!(at + w <= self.1, "output row out of range");
        // SAFETY: guaranteed by the caller.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(at), w) }
    }

    /// Writes zeros to the `w` values starting at `at`, which may be uninitialised.
    ///
    /// # Safety
    /// `at + w <= len`, and no other task accesses these values at the same time.
    #[inline(always)]
    pub(super) unsafe fn zero(&self, at: usize, w: usize) {
        assert!(at + w <= self.1, "output row out of range");
        // SAFETY: in bounds (checked) and exclusive (guaranteed by the caller); all-zero bytes
        // are the f64 0.0.
        unsafe { self.0.add(at).write_bytes(0, w) }
    }
}
