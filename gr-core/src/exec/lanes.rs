//! SIMD lanes: consecutive grid points held in one vector register, and the types the CPU
//! executor loads rows along `z` into ([`Chunk`]: one point in `f64`, or the lanes of one of
//! the instruction sets of [`SimdPath`](crate::SimdPath)).
//!
//! A lane type exists for each vector instruction set the executor is compiled for: `__m512d`
//! (AVX-512F, 8 lanes) and `__m256d` (AVX2 + FMA, 4 lanes) on x86_64; the portable path runs
//! one point at a time in `f64`. Every operation of them is one instruction, and every one of
//! them is an IEEE-754 operation rounded once (`mul_add` is fused on every path: the
//! hardware's FMA, or `f64::mul_add`), so each lane computes exactly what `f64` computes: the
//! paths give the same values (bit-identical outputs; a zero may differ in sign), except for
//! sums across lanes ([`Chunk::lane_sum`]).
//!
//! The types of the x86_64 instruction sets are private: code gets them only as the type
//! parameter of [`OnLanes::run`], called by [`Simd::run`](crate::Simd::run) once the CPU is
//! known to have the instructions. Their hot code runs inside [`Chunk::enter`], a function
//! compiled with the instruction set's target features, into which everything it calls
//! (the generated kernels included, which are `#[inline(always)]`) is inlined.
//!
//! Explicit vector operations keep the compile time of the generated kernels low, where
//! arrays would leave LLVM to vectorise thousands of loops; one register per value, not two
//! `__m256d` for eight lanes: the adjoint kernels keep hundreds of values live, and with half
//! as many registers for them they spill twice as much.

use std::fmt;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

use crate::real::Real;

/// The most lanes any lane type has (AVX-512's 8).
pub const MAX_LANES: usize = 8;

/// Code that [`Chunk::enter`] runs with the target features of the lane type `S`.
pub trait OnChunk<S> {
    /// What the code returns.
    type Output;
    /// Runs the code. Mark it `#[inline(always)]`: what it does is compiled inside
    /// [`Chunk::enter`] only if it is inlined there.
    fn run(self) -> Self::Output;
}

/// Code generic over the lane type, which [`Simd::run`](crate::Simd::run) runs on the lanes
/// of its instruction set (and `run::<f64>()` one point at a time).
pub trait OnLanes {
    /// What the code returns.
    type Output;
    /// Runs the code on lanes `S`. Mark it `#[inline(always)]` (see [`OnChunk::run`]).
    fn run<S: Chunk>(self) -> Self::Output;
}

/// A scalar type that the executor loads from and stores to rows along `z`: `f64` (one point)
/// or the lanes of an instruction set (`W` consecutive points).
pub trait Chunk: Real + fmt::Debug + 'static {
    /// Points per value.
    const W: usize;
    /// Loads `src[0..W]`.
    ///
    /// # Panics
    /// If `src` is shorter than `W`.
    fn load(src: &[f64]) -> Self;
    /// Stores `self` into `dst[0..W]`.
    ///
    /// # Panics
    /// If `dst` is shorter than `W`.
    fn store(self, dst: &mut [f64]);
    /// `dst[k] += self[k]` for `k` in `skip..W`.
    fn add_from(self, dst: &mut [f64], skip: usize);
    /// `self[k]²` for `k` in `skip..W`, and 0 for the other lanes.
    fn squares_from(self, skip: usize) -> Self;
    /// `Σ self[k]` over the lanes, in lane order.
    fn lane_sum(self) -> f64;
    /// Runs `f` in a function of its own (never inlined) compiled with the target features of
    /// this lane type. Call it around a loop to run the loop on these instructions, and
    /// around each call of a generated kernel inside a loop: inlined into the loop, LLVM
    /// hoists the kernel's hundreds of constants out of it and spills them (half the speed).
    fn enter<F: OnChunk<Self>>(f: F) -> F::Output;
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
    #[inline(always)]
    fn enter<F: OnChunk<Self>>(f: F) -> F::Output {
        #[inline(never)]
        fn apart<F: OnChunk<f64>>(f: F) -> F::Output {
            f.run()
        }
        apart(f)
    }
}

/// The primitive operations of one instruction set's vector of `f64`.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) trait Vector: Copy + Send + Sync + fmt::Debug + 'static {
    /// Lanes of the vector.
    const WIDTH: usize;
    /// Loads `s[0..WIDTH]` (`s.len() >= WIDTH`, checked).
    fn load(s: &[f64]) -> Self;
    /// Stores into `d[0..WIDTH]` (`d.len() >= WIDTH`, checked).
    fn store(self, d: &mut [f64]);
    /// `c` in every lane.
    fn splat(c: f64) -> Self;
    fn add(self, b: Self) -> Self;
    fn sub(self, b: Self) -> Self;
    fn mul(self, b: Self) -> Self;
    fn div(self, b: Self) -> Self;
    /// `self · b + c`, rounded once.
    fn fma(self, b: Self, c: Self) -> Self;
    /// The sign bit flipped (as `f64`'s `-x`, also for zeros).
    fn neg(self) -> Self;
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    /// `self` where `self >= b`, else `b` (as [`Real::max`] for `f64`, NaN included).
    fn max(self, b: Self) -> Self;
    /// 1 where `self >= b`, else 0.
    fn ge01(self, b: Self) -> Self;
    /// 1, −1 or 0 by the sign (0 for zeros and NaN).
    fn signum0(self) -> Self;
    /// [`Chunk::enter`] of the lanes.
    fn enter<F: OnChunk<Lanes<Self>>>(f: F) -> F::Output;
}

/// [`Vector::WIDTH`] values of `f64`, processed together.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
#[derive(Clone, Copy, Debug)]
#[repr(transparent)]
pub(crate) struct Lanes<V>(V);

impl<V: Vector> Lanes<V> {
    /// The lanes as an array (the first `WIDTH` values; the rest are zero).
    #[inline(always)]
    fn to_array(self) -> [f64; MAX_LANES] {
        let mut a = [0.0; MAX_LANES];
        self.0.store(&mut a);
        a
    }

    /// `f` applied to every lane.
    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> Self {
        let mut a = self.to_array();
        for v in &mut a[..V::WIDTH] {
            *v = f(*v);
        }
        Lanes(V::load(&a))
    }
}

macro_rules! lanes_binop {
    ($tr:ident, $f:ident, $tra:ident, $fa:ident) => {
        impl<V: Vector> $tr for Lanes<V> {
            type Output = Lanes<V>;
            #[inline(always)]
            fn $f(self, o: Lanes<V>) -> Lanes<V> {
                Lanes(self.0.$f(o.0))
            }
        }
        impl<V: Vector> $tra for Lanes<V> {
            #[inline(always)]
            fn $fa(&mut self, o: Lanes<V>) {
                self.0 = self.0.$f(o.0);
            }
        }
    };
}
lanes_binop!(Add, add, AddAssign, add_assign);
lanes_binop!(Sub, sub, SubAssign, sub_assign);
lanes_binop!(Mul, mul, MulAssign, mul_assign);

impl<V: Vector> Div for Lanes<V> {
    type Output = Lanes<V>;
    #[inline(always)]
    fn div(self, o: Lanes<V>) -> Lanes<V> {
        Lanes(self.0.div(o.0))
    }
}

impl<V: Vector> Neg for Lanes<V> {
    type Output = Lanes<V>;
    #[inline(always)]
    fn neg(self) -> Lanes<V> {
        Lanes(self.0.neg())
    }
}

impl<V: Vector> Real for Lanes<V> {
    #[inline(always)]
    fn from_f64(c: f64) -> Self {
        Lanes(V::splat(c))
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        Lanes(self.0.fma(a.0, b.0))
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Lanes(self.0.sqrt())
    }
    #[inline(always)]
    fn abs(self) -> Self {
        Lanes(self.0.abs())
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        Lanes(self.0.max(other.0))
    }
    #[inline(always)]
    fn exp(self) -> Self {
        self.map(f64::exp)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        self.map(f64::ln)
    }
    #[inline(always)]
    fn powf(self, e: Self) -> Self {
        let (mut a, e) = (self.to_array(), e.to_array());
        for (v, e) in a[..V::WIDTH].iter_mut().zip(e) {
            *v = v.powf(e);
        }
        Lanes(V::load(&a))
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        self.map(f64::tanh)
    }
    #[inline(always)]
    fn signum0(self) -> Self {
        Lanes(self.0.signum0())
    }
    #[inline(always)]
    fn ge01(self, other: Self) -> Self {
        Lanes(self.0.ge01(other.0))
    }
}

impl<V: Vector> Chunk for Lanes<V> {
    const W: usize = V::WIDTH;
    #[inline(always)]
    fn load(src: &[f64]) -> Self {
        Lanes(V::load(src))
    }
    #[inline(always)]
    fn store(self, dst: &mut [f64]) {
        self.0.store(dst);
    }
    #[inline(always)]
    fn add_from(self, dst: &mut [f64], skip: usize) {
        let sum = Self::load(dst) + self;
        if skip == 0 {
            sum.store(dst);
        } else {
            // Element by element: a `copy_from_slice` of a run-time length is a call to
            // `memcpy`.
            let sum = sum.to_array();
            for (d, &v) in dst[..V::WIDTH].iter_mut().zip(&sum).skip(skip) {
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
            let mut a = sq.to_array();
            a[..skip].fill(0.0);
            Self::load(&a)
        }
    }
    #[inline(always)]
    fn lane_sum(self) -> f64 {
        self.to_array()[..V::WIDTH].iter().sum()
    }
    #[inline(always)]
    fn enter<F: OnChunk<Self>>(f: F) -> F::Output {
        V::enter(f)
    }
}

/// Tests only: 8 lanes of plain arrays, AVX-512's width on any CPU, so that the executor's
/// chunking with 8 lanes runs where AVX-512 does not.
#[cfg(test)]
impl Vector for [f64; 8] {
    const WIDTH: usize = 8;
    fn load(s: &[f64]) -> Self {
        std::array::from_fn(|k| s[k])
    }
    fn store(self, d: &mut [f64]) {
        d[..8].copy_from_slice(&self);
    }
    fn splat(c: f64) -> Self {
        [c; 8]
    }
    fn add(self, b: Self) -> Self {
        std::array::from_fn(|k| self[k] + b[k])
    }
    fn sub(self, b: Self) -> Self {
        std::array::from_fn(|k| self[k] - b[k])
    }
    fn mul(self, b: Self) -> Self {
        std::array::from_fn(|k| self[k] * b[k])
    }
    fn div(self, b: Self) -> Self {
        std::array::from_fn(|k| self[k] / b[k])
    }
    fn fma(self, b: Self, c: Self) -> Self {
        std::array::from_fn(|k| self[k].mul_add(b[k], c[k]))
    }
    fn neg(self) -> Self {
        self.map(|x| -x)
    }
    fn sqrt(self) -> Self {
        self.map(f64::sqrt)
    }
    fn abs(self) -> Self {
        self.map(f64::abs)
    }
    fn max(self, b: Self) -> Self {
        std::array::from_fn(|k| Real::max(self[k], b[k]))
    }
    fn ge01(self, b: Self) -> Self {
        std::array::from_fn(|k| Real::ge01(self[k], b[k]))
    }
    fn signum0(self) -> Self {
        self.map(Real::signum0)
    }
    fn enter<F: OnChunk<Lanes<Self>>>(f: F) -> F::Output {
        f.run()
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) use x86::{Avx2Lanes, Avx512Lanes};

#[cfg(target_arch = "x86_64")]
mod x86 {
    //! The x86_64 vectors. SAFETY (every intrinsic here): values of these types are made only
    //! in code that [`Simd::run`](crate::Simd::run) runs after it detected the instructions
    //! (the types are private to the crate, and the executor makes them only there); loads
    //! and stores are unaligned and bounded by the asserted lengths.
    use std::arch::x86_64::*;

    use super::{Lanes, OnChunk, Vector};

    /// AVX2 + FMA lanes: one `__m256d`.
    pub(crate) type Avx2Lanes = Lanes<Avx2>;
    /// AVX-512F lanes: one `__m512d`.
    pub(crate) type Avx512Lanes = Lanes<Avx512>;

    /// One `__m256d`.
    #[derive(Clone, Copy, Debug)]
    #[repr(transparent)]
    pub(crate) struct Avx2(__m256d);

    /// One `__m512d`.
    #[derive(Clone, Copy, Debug)]
    #[repr(transparent)]
    pub(crate) struct Avx512(__m512d);

    impl Vector for Avx2 {
        const WIDTH: usize = 4;
        #[inline(always)]
        fn load(s: &[f64]) -> Self {
            assert!(s.len() >= 4);
            Avx2(unsafe { _mm256_loadu_pd(s.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, d: &mut [f64]) {
            assert!(d.len() >= 4);
            unsafe { _mm256_storeu_pd(d.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        fn splat(c: f64) -> Self {
            Avx2(unsafe { _mm256_set1_pd(c) })
        }
        #[inline(always)]
        fn add(self, b: Self) -> Self {
            Avx2(unsafe { _mm256_add_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn sub(self, b: Self) -> Self {
            Avx2(unsafe { _mm256_sub_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn mul(self, b: Self) -> Self {
            Avx2(unsafe { _mm256_mul_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn div(self, b: Self) -> Self {
            Avx2(unsafe { _mm256_div_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn fma(self, b: Self, c: Self) -> Self {
            Avx2(unsafe { _mm256_fmadd_pd(self.0, b.0, c.0) })
        }
        #[inline(always)]
        fn neg(self) -> Self {
            Avx2(unsafe { _mm256_xor_pd(self.0, _mm256_set1_pd(-0.0)) })
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            Avx2(unsafe { _mm256_sqrt_pd(self.0) })
        }
        #[inline(always)]
        fn abs(self) -> Self {
            Avx2(unsafe { _mm256_andnot_pd(_mm256_set1_pd(-0.0), self.0) })
        }
        #[inline(always)]
        fn max(self, b: Self) -> Self {
            Avx2(unsafe { _mm256_blendv_pd(b.0, self.0, _mm256_cmp_pd::<_CMP_GE_OQ>(self.0, b.0)) })
        }
        #[inline(always)]
        fn ge01(self, b: Self) -> Self {
            Avx2(unsafe {
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(self.0, b.0),
                    _mm256_set1_pd(1.0),
                )
            })
        }
        #[inline(always)]
        fn signum0(self) -> Self {
            Avx2(unsafe {
                let (z, one) = (_mm256_setzero_pd(), _mm256_set1_pd(1.0));
                let pos = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(self.0, z), one);
                let neg = _mm256_and_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(self.0, z), one);
                _mm256_sub_pd(pos, neg)
            })
        }
        #[inline(always)]
        fn enter<F: OnChunk<Lanes<Self>>>(f: F) -> F::Output {
            #[inline(never)]
            #[target_feature(enable = "avx2,fma")]
            unsafe fn with_avx2<F: OnChunk<Avx2Lanes>>(f: F) -> F::Output {
                f.run()
            }
            unsafe { with_avx2(f) }
        }
    }

    impl Vector for Avx512 {
        const WIDTH: usize = 8;
        #[inline(always)]
        fn load(s: &[f64]) -> Self {
            assert!(s.len() >= 8);
            Avx512(unsafe { _mm512_loadu_pd(s.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, d: &mut [f64]) {
            assert!(d.len() >= 8);
            unsafe { _mm512_storeu_pd(d.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        fn splat(c: f64) -> Self {
            Avx512(unsafe { _mm512_set1_pd(c) })
        }
        #[inline(always)]
        fn add(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_add_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn sub(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_sub_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn mul(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_mul_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn div(self, b: Self) -> Self {
            Avx512(unsafe { _mm512_div_pd(self.0, b.0) })
        }
        #[inline(always)]
        fn fma(self, b: Self, c: Self) -> Self {
            Avx512(unsafe { _mm512_fmadd_pd(self.0, b.0, c.0) })
        }
        #[inline(always)]
        fn neg(self) -> Self {
            Avx512(unsafe {
                _mm512_castsi512_pd(_mm512_xor_si512(
                    _mm512_castpd_si512(self.0),
                    _mm512_set1_epi64(i64::MIN),
                ))
            })
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            Avx512(unsafe { _mm512_sqrt_pd(self.0) })
        }
        #[inline(always)]
        fn abs(self) -> Self {
            Avx512(unsafe { _mm512_abs_pd(self.0) })
        }
        #[inline(always)]
        fn max(self, b: Self) -> Self {
            Avx512(unsafe {
                _mm512_mask_blend_pd(_mm512_cmp_pd_mask::<_CMP_GE_OQ>(self.0, b.0), b.0, self.0)
            })
        }
        #[inline(always)]
        fn ge01(self, b: Self) -> Self {
            Avx512(unsafe {
                _mm512_maskz_mov_pd(
                    _mm512_cmp_pd_mask::<_CMP_GE_OQ>(self.0, b.0),
                    _mm512_set1_pd(1.0),
                )
            })
        }
        #[inline(always)]
        fn signum0(self) -> Self {
            Avx512(unsafe {
                let (z, one) = (_mm512_setzero_pd(), _mm512_set1_pd(1.0));
                let pos = _mm512_maskz_mov_pd(_mm512_cmp_pd_mask::<_CMP_GT_OQ>(self.0, z), one);
                let neg = _mm512_maskz_mov_pd(_mm512_cmp_pd_mask::<_CMP_LT_OQ>(self.0, z), one);
                _mm512_sub_pd(pos, neg)
            })
        }
        #[inline(always)]
        fn enter<F: OnChunk<Lanes<Self>>>(f: F) -> F::Output {
            #[inline(never)]
            #[target_feature(enable = "avx512f,avx2,fma")]
            unsafe fn with_avx512<F: OnChunk<Avx512Lanes>>(f: F) -> F::Output {
                f.run()
            }
            unsafe { with_avx512(f) }
        }
    }
}
