//! The AVX2 backend: the register-blocked tiles of [`simd`](super::simd) on `__m256d` (4
//! lanes) with FMA, shaped for 16 registers: shift tiles of 4 output rows × 12 points (12
//! accumulators, 3 loads of the source and 1 broadcast of a tap), weight-gradient tiles of 6
//! columns × 8 output channels (12 accumulators, 2 loads of the output gradient and 1
//! broadcast of the input).
//!
//! They run only with an [`Avx2`], which only a CPU with AVX2 and FMA (checked at run time)
//! gives; the kernels are compiled on every x86_64 build, whatever its target CPU.

use std::arch::x86_64::{
    __m256d, _mm256_fmadd_pd, _mm256_loadu_pd, _mm256_set1_pd, _mm256_setzero_pd, _mm256_storeu_pd,
};

use super::simd::{tiles, Simd};

/// Proof that the CPU running this has AVX2 and FMA: made only by [`Avx2::detect`].
#[derive(Clone, Copy, Debug)]
pub(super) struct Avx2(());

impl Avx2 {
    /// The proof, where the CPU has AVX2 and FMA.
    pub(super) fn detect() -> Option<Self> {
        gr_core::SimdPath::Avx2.is_available().then_some(Avx2(()))
    }
}

// SAFETY (every `unsafe` block below): an `Avx2` exists only where the CPU has AVX2 and FMA,
// and the memory operands are the callers' to vouch for.
impl Simd for Avx2 {
    type V = __m256d;
    const LANES: usize = 4;

    #[inline(always)]
    fn zero(self) -> __m256d {
        // SAFETY: see the impl.
        unsafe { _mm256_setzero_pd() }
    }

    #[inline(always)]
    fn splat(self, x: f64) -> __m256d {
        // SAFETY: see the impl.
        unsafe { _mm256_set1_pd(x) }
    }

    #[inline(always)]
    fn fmadd(self, a: __m256d, b: __m256d, c: __m256d) -> __m256d {
        // SAFETY: see the impl.
        unsafe { _mm256_fmadd_pd(a, b, c) }
    }

    #[inline(always)]
    unsafe fn load(self, p: *const f64) -> __m256d {
        // SAFETY: see the impl.
        unsafe { _mm256_loadu_pd(p) }
    }

    #[inline(always)]
    unsafe fn store(self, p: *mut f64, v: __m256d) {
        // SAFETY: see the impl.
        unsafe { _mm256_storeu_pd(p, v) }
    }
}

tiles!(Avx2, "avx2,fma", MR = 4, NQ = 12, WC = 6, WO = 8);
