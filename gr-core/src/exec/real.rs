//! The scalar types a generated kernel can run on.
//!
//! Every pointwise function that the `constraint!` macro emits is generic over [`Real`]. The
//! same generated code therefore runs on plain `f64`, on [`Lanes`] (several grid points at once
//! in SIMD registers) and on `num_dual::Dual64` (forward-mode derivatives, used to check the
//! generated adjoints).

use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// Arithmetic that generated kernels use. All operations act element-wise on SIMD lanes.
pub trait Real:
    Copy
    + Send
    + Sync
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
{
    /// The constant `c` (in every lane).
    fn from_f64(c: f64) -> Self;
    /// `self * a + b`, fused where the hardware has it.
    fn mul_add(self, a: Self, b: Self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// The larger of `self` and `other` (`self` when they are equal).
    fn max(self, other: Self) -> Self;
    /// The exponential function.
    fn exp(self) -> Self;
    /// The natural logarithm.
    fn ln(self) -> Self;
    /// The hyperbolic tangent.
    fn tanh(self) -> Self;
    /// Sign: 1 for positive, −1 for negative, 0 for zero (the subgradient used for `abs`).
    fn signum0(self) -> Self;
    /// 1 where `self >= other`, else 0 (the subgradient used for `max`).
    fn ge01(self, other: Self) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn from_f64(c: f64) -> Self {
        c
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        if self >= other {
            self
        } else {
            other
        }
    }
    #[inline(always)]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
    #[inline(always)]
    fn signum0(self) -> Self {
        if self > 0.0 {
            1.0
        } else if self < 0.0 {
            -1.0
        } else {
            0.0
        }
    }
    #[inline(always)]
    fn ge01(self, other: Self) -> Self {
        if self >= other {
            1.0
        } else {
            0.0
        }
    }
}

/// Number of grid points a [`Lanes`] value holds: the `f64` of one vector register (8 with
/// AVX-512, 4 with AVX2 and FMA, 8 in the portable fallback).
pub const LANES: usize = simd::WIDTH;

/// `LANES` values of `f64` processed together.
///
/// On x86_64 (the workspace builds with `-C target-cpu=native`) it is one register, `__m512d`
/// with AVX-512 or `__m256d` with AVX2 and FMA, and every operation is one vector
/// instruction; elsewhere it is a plain array. Generated kernels are long straight-line code:
/// explicit vector operations keep their compile time low, where arrays would leave LLVM to
/// vectorise thousands of loops. One register per value, not two `__m256d` for eight lanes:
/// the adjoint kernels keep hundreds of values live, and with half as many registers for
/// them they spill twice as much.
#[derive(Clone, Copy, Debug)]
#[repr(transparent)]
pub struct Lanes(simd::V);

impl Lanes {
    /// Loads `LANES` consecutive values starting at `src[0]`.
    ///
    /// # Panics
    /// If `src` is shorter than [`LANES`].
    #[inline(always)]
    #[must_use]
    pub fn load(src: &[f64]) -> Self {
        Lanes(simd::load(&src[..LANES]))
    }

    /// Stores the lanes into `dst[0..LANES]`.
    ///
    /// # Panics
    /// If `dst` is shorter than [`LANES`].
    #[inline(always)]
    pub fn store(self, dst: &mut [f64]) {
        simd::store(self.0, &mut dst[..LANES]);
    }

    /// The lanes as an array.
    #[inline(always)]
    #[must_use]
    pub fn to_array(self) -> [f64; LANES] {
        let mut a = [0.0; LANES];
        self.store(&mut a);
        a
    }

    /// Lanes from an array.
    #[inline(always)]
    #[must_use]
    pub fn from_array(a: [f64; LANES]) -> Self {
        Lanes::load(&a)
    }

    /// Lane `k`'s value where `mask[k]`, else `other`'s (a blend).
    #[inline(always)]
    #[must_use]
    pub fn select(mask: [bool; LANES], a: Self, other: Self) -> Self {
        let (a, b) = (a.to_array(), other.to_array());
        let mut r = [0.0; LANES];
        for k in 0..LANES {
            r[k] = if mask[k] { a[k] } else { b[k] };
        }
        Lanes::from_array(r)
    }
}

impl PartialEq for Lanes {
    fn eq(&self, other: &Self) -> bool {
        self.to_array() == other.to_array()
    }
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
mod simd {
    //! AVX-512: every operation is one instruction.
    use std::arch::x86_64::*;
    pub const WIDTH: usize = 8;
    pub type V = __m512d;
    // SAFETY (every function here): the module is compiled only when the target enables
    // AVX-512F, so the intrinsics are available; loads and stores are unaligned and bounded
    // by the asserted lengths.
    #[inline(always)]
    pub fn load(s: &[f64]) -> V {
        assert!(s.len() >= WIDTH);
        unsafe { _mm512_loadu_pd(s.as_ptr()) }
    }
    #[inline(always)]
    pub fn store(v: V, d: &mut [f64]) {
        assert!(d.len() >= WIDTH);
        unsafe { _mm512_storeu_pd(d.as_mut_ptr(), v) }
    }
    #[inline(always)]
    pub fn splat(c: f64) -> V {
        unsafe { _mm512_set1_pd(c) }
    }
    #[inline(always)]
    pub fn add(a: V, b: V) -> V {
        unsafe { _mm512_add_pd(a, b) }
    }
    #[inline(always)]
    pub fn sub(a: V, b: V) -> V {
        unsafe { _mm512_sub_pd(a, b) }
    }
    #[inline(always)]
    pub fn mul(a: V, b: V) -> V {
        unsafe { _mm512_mul_pd(a, b) }
    }
    #[inline(always)]
    pub fn div(a: V, b: V) -> V {
        unsafe { _mm512_div_pd(a, b) }
    }
    #[inline(always)]
    pub fn fma(a: V, b: V, c: V) -> V {
        unsafe { _mm512_fmadd_pd(a, b, c) }
    }
    #[inline(always)]
    pub fn neg(a: V) -> V {
        unsafe { _mm512_sub_pd(_mm512_setzero_pd(), a) }
    }
    #[inline(always)]
    pub fn sqrt(a: V) -> V {
        unsafe { _mm512_sqrt_pd(a) }
    }
    #[inline(always)]
    pub fn abs(a: V) -> V {
        unsafe { _mm512_abs_pd(a) }
    }
    /// `a` where `a >= b`, else `b`.
    #[inline(always)]
    pub fn max(a: V, b: V) -> V {
        unsafe { _mm512_mask_blend_pd(_mm512_cmp_pd_mask::<_CMP_GE_OQ>(a, b), b, a) }
    }
    #[inline(always)]
    pub fn ge01(a: V, b: V) -> V {
        unsafe { _mm512_maskz_mov_pd(_mm512_cmp_pd_mask::<_CMP_GE_OQ>(a, b), _mm512_set1_pd(1.0)) }
    }
    #[inline(always)]
    pub fn signum0(a: V) -> V {
        unsafe {
            let z = _mm512_setzero_pd();
            let pos =
                _mm512_maskz_mov_pd(_mm512_cmp_pd_mask::<_CMP_GT_OQ>(a, z), _mm512_set1_pd(1.0));
            let neg =
                _mm512_maskz_mov_pd(_mm512_cmp_pd_mask::<_CMP_LT_OQ>(a, z), _mm512_set1_pd(1.0));
            _mm512_sub_pd(pos, neg)
        }
    }
}

#[cfg(all(
    target_arch = "x86_64",
    not(target_feature = "avx512f"),
    target_feature = "avx2",
    target_feature = "fma"
))]
mod simd {
    //! AVX2 + FMA: one `__m256d` register, every operation one instruction.
    use std::arch::x86_64::*;
    pub const WIDTH: usize = 4;
    pub type V = __m256d;
    // SAFETY (every function here): the module is compiled only when the target enables
    // AVX2 and FMA; loads and stores are unaligned and bounded by the asserted lengths.
    #[inline(always)]
    pub fn load(s: &[f64]) -> V {
        assert!(s.len() >= WIDTH);
        unsafe { _mm256_loadu_pd(s.as_ptr()) }
    }
    #[inline(always)]
    pub fn store(v: V, d: &mut [f64]) {
        assert!(d.len() >= WIDTH);
        unsafe { _mm256_storeu_pd(d.as_mut_ptr(), v) }
    }
    #[inline(always)]
    pub fn splat(c: f64) -> V {
        unsafe { _mm256_set1_pd(c) }
    }
    #[inline(always)]
    pub fn add(a: V, b: V) -> V {
        unsafe { _mm256_add_pd(a, b) }
    }
    #[inline(always)]
    pub fn sub(a: V, b: V) -> V {
        unsafe { _mm256_sub_pd(a, b) }
    }
    #[inline(always)]
    pub fn mul(a: V, b: V) -> V {
        unsafe { _mm256_mul_pd(a, b) }
    }
    #[inline(always)]
    pub fn div(a: V, b: V) -> V {
        unsafe { _mm256_div_pd(a, b) }
    }
    #[inline(always)]
    pub fn fma(a: V, b: V, c: V) -> V {
        unsafe { _mm256_fmadd_pd(a, b, c) }
    }
    #[inline(always)]
    pub fn neg(a: V) -> V {
        unsafe { _mm256_sub_pd(_mm256_setzero_pd(), a) }
    }
    #[inline(always)]
    pub fn sqrt(a: V) -> V {
        unsafe { _mm256_sqrt_pd(a) }
    }
    #[inline(always)]
    pub fn abs(a: V) -> V {
        unsafe { _mm256_andnot_pd(_mm256_set1_pd(-0.0), a) }
    }
    /// `a` where `a >= b`, else `b`.
    #[inline(always)]
    pub fn max(a: V, b: V) -> V {
        unsafe { _mm256_blendv_pd(b, a, _mm256_cmp_pd::<_CMP_GE_OQ>(a, b)) }
    }
    #[inline(always)]
    pub fn ge01(a: V, b: V) -> V {
        unsafe { _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(a, b), _mm256_set1_pd(1.0)) }
    }
    #[inline(always)]
    pub fn signum0(a: V) -> V {
        unsafe {
            let z = _mm256_setzero_pd();
            let one = _mm256_set1_pd(1.0);
            let pos = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(a, z), one);
            let neg = _mm256_and_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(a, z), one);
            _mm256_sub_pd(pos, neg)
        }
    }
}

#[cfg(not(all(
    target_arch = "x86_64",
    any(
        target_feature = "avx512f",
        all(target_feature = "avx2", target_feature = "fma")
    )
)))]
mod simd {
    //! Portable fallback: plain arrays.
    use crate::real::Real;
    pub const WIDTH: usize = 8;
    pub type V = [f64; WIDTH];
    #[inline(always)]
    fn zip(a: V, b: V, f: impl Fn(f64, f64) -> f64) -> V {
        let mut r = [0.0; WIDTH];
        for k in 0..WIDTH {
            r[k] = f(a[k], b[k]);
        }
        r
    }
    #[inline(always)]
    fn map(a: V, f: impl Fn(f64) -> f64) -> V {
        let mut r = [0.0; WIDTH];
        for k in 0..WIDTH {
            r[k] = f(a[k]);
        }
        r
    }
    #[inline(always)]
    pub fn load(s: &[f64]) -> V {
        let mut r = [0.0; WIDTH];
        r.copy_from_slice(&s[..WIDTH]);
        r
    }
    #[inline(always)]
    pub fn store(v: V, d: &mut [f64]) {
        d[..WIDTH].copy_from_slice(&v);
    }
    #[inline(always)]
    pub fn splat(c: f64) -> V {
        [c; WIDTH]
    }
    #[inline(always)]
    pub fn add(a: V, b: V) -> V {
        zip(a, b, |x, y| x + y)
    }
    #[inline(always)]
    pub fn sub(a: V, b: V) -> V {
        zip(a, b, |x, y| x - y)
    }
    #[inline(always)]
    pub fn mul(a: V, b: V) -> V {
        zip(a, b, |x, y| x * y)
    }
    #[inline(always)]
    pub fn div(a: V, b: V) -> V {
        zip(a, b, |x, y| x / y)
    }
    #[inline(always)]
    pub fn fma(a: V, b: V, c: V) -> V {
        let mut r = [0.0; WIDTH];
        for k in 0..WIDTH {
            r[k] = a[k].mul_add(b[k], c[k]);
        }
        r
    }
    #[inline(always)]
    pub fn neg(a: V) -> V {
        map(a, |x| -x)
    }
    #[inline(always)]
    pub fn sqrt(a: V) -> V {
        map(a, f64::sqrt)
    }
    #[inline(always)]
    pub fn abs(a: V) -> V {
        map(a, f64::abs)
    }
    #[inline(always)]
    pub fn max(a: V, b: V) -> V {
        zip(a, b, Real::max)
    }
    #[inline(always)]
    pub fn ge01(a: V, b: V) -> V {
        zip(a, b, Real::ge01)
    }
    #[inline(always)]
    pub fn signum0(a: V) -> V {
        map(a, Real::signum0)
    }
}

macro_rules! lanes_binop {
    ($tr:ident, $f:ident, $tra:ident, $fa:ident, $op:ident) => {
        impl $tr for Lanes {
            type Output = Lanes;
            #[inline(always)]
            fn $f(self, o: Lanes) -> Lanes {
                Lanes(simd::$op(self.0, o.0))
            }
        }
        impl $tra for Lanes {
            #[inline(always)]
            fn $fa(&mut self, o: Lanes) {
                self.0 = simd::$op(self.0, o.0);
            }
        }
    };
}
lanes_binop!(Add, add, AddAssign, add_assign, add);
lanes_binop!(Sub, sub, SubAssign, sub_assign, sub);
lanes_binop!(Mul, mul, MulAssign, mul_assign, mul);

impl Div for Lanes {
    type Output = Lanes;
    #[inline(always)]
    fn div(self, o: Lanes) -> Lanes {
        Lanes(simd::div(self.0, o.0))
    }
}

impl Neg for Lanes {
    type Output = Lanes;
    #[inline(always)]
    fn neg(self) -> Lanes {
        Lanes(simd::neg(self.0))
    }
}

impl Real for Lanes {
    #[inline(always)]
    fn from_f64(c: f64) -> Self {
        Lanes(simd::splat(c))
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        Lanes(simd::fma(self.0, a.0, b.0))
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Lanes(simd::sqrt(self.0))
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Lanes(simd::abs(self.0))
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        Lanes(simd::max(self.0, other.0))
    }
    #[inline(always)]
    fn exp(self) -> Self {
        Lanes::from_array(self.to_array().map(f64::exp))
    }
    #[inline(always)]
    fn ln(self) -> Self {
        Lanes::from_array(self.to_array().map(f64::ln))
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        Lanes::from_array(self.to_array().map(f64::tanh))
    }
    #[inline(always)]
    fn signum0(self) -> Self {
        Lanes(simd::signum0(self.0))
    }
    #[inline(always)]
    fn ge01(self, other: Self) -> Self {
        Lanes(simd::ge01(self.0, other.0))
    }
}

/// Forward-mode dual numbers: running a generated kernel on `Dual64` inputs gives the
/// directional derivative of every output exactly (to rounding).
impl Real for num_dual::Dual64 {
    #[inline(always)]
    fn from_f64(c: f64) -> Self {
        num_dual::Dual64::from(c)
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        self * a + b
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        num_dual::DualNum::sqrt(&self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        self * Real::signum0(self.re)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        if self.re >= other.re {
            self
        } else {
            other
        }
    }
    #[inline(always)]
    fn exp(self) -> Self {
        num_dual::DualNum::exp(&self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        num_dual::DualNum::ln(&self)
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        num_dual::DualNum::tanh(&self)
    }
    #[inline(always)]
    fn signum0(self) -> Self {
        Self::from(Real::signum0(self.re))
    }
    #[inline(always)]
    fn ge01(self, other: Self) -> Self {
        Self::from(Real::ge01(self.re, other.re))
    }
}
