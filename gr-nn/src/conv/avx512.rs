//! The AVX-512 backend: the register-blocked tiles of [`simd`](super::simd) on `__m512d`
//! (8 lanes, 32 registers): shift tiles of 8 output rows × 24 points (24 accumulators),
//! weight-gradient tiles of 12 columns × 16 output channels (24 accumulators).
//!
//! They run only with an [`Avx512`], which only a CPU with AVX-512F (checked at run time)
//! gives; the kernels are compiled on every x86_64 build.

use std::arch::x86_64::{
    __m512d, _mm512_fmadd_pd, _mm512_loadu_pd, _mm512_set1_pd, _mm512_setzero_pd, _mm512_storeu_pd,
};

use super::simd::{tiles, Simd};

/// Proof that the CPU running this has AVX-512F: made only by [`Avx512::detect`].
#[derive(Clone, Copy, Debug)]
pub(super) struct Avx512(());

impl Avx512 {
    /// The proof, where the CPU has AVX-512F.
    pub(super) fn detect() -> Option<Self> {
        gr_core::SimdPath::Avx512
            .is_available()
            .then_some(Avx512(()))
    }
}

// SAFETY (every `unsafe` block below): an `Avx512` exists only where the CPU has AVX-512F,
// and the memory operands are the callers' to vouch for.
impl Simd for Avx512 {
    type V = __m512d;
    const LANES: usize = 8;

    #[inline(always)]
    fn zero(self) -> __m512d {
        // SAFETY: see the impl.
        unsafe { _mm512_setzero_pd() }
    }

    #[inline(always)]
    fn splat(self, x: f64) -> __m512d {
        // SAFETY: see the impl.
        unsafe { _mm512_set1_pd(x) }
    }

    #[inline(always)]
    fn fmadd(self, a: __m512d, b: __m512d, c: __m512d) -> __m512d {
        // SAFETY: see the impl.
        unsafe { _mm512_fmadd_pd(a, b, c) }
    }

    #[inline(always)]
    unsafe fn load(self, p: *const f64) -> __m512d {
        // SAFETY: see the impl.
        unsafe { _mm512_loadu_pd(p) }
    }

    #[inline(always)]
    unsafe fn store(self, p: *mut f64, v: __m512d) {
        // SAFETY: see the impl.
        unsafe { _mm512_storeu_pd(p, v) }
    }
}

tiles!(Avx512, "avx512f", MR = 8, NQ = 24, WC = 12, WO = 16);
