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

/// Number of grid points a [`Lanes`] value holds: one AVX-512 register of `f64`.
pub const LANES: usize = 8;

/// `LANES` values of `f64` processed together; with `-C target-cpu=native` (set in the
/// workspace's `.cargo/config.toml`) LLVM maps every operation onto one vector instruction.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct Lanes(pub [f64; LANES]);

impl Lanes {
    /// Loads `LANES` consecutive values starting at `src[0]`.
    ///
    /// # Panics
    /// If `src` is shorter than [`LANES`].
    #[inline(always)]
    #[must_use]
    pub fn load(src: &[f64]) -> Self {
        let mut v = [0.0; LANES];
        v.copy_from_slice(&src[..LANES]);
        Lanes(v)
    }

    /// Stores the lanes into `dst[0..LANES]`.
    ///
    /// # Panics
    /// If `dst` is shorter than [`LANES`].
    #[inline(always)]
    pub fn store(self, dst: &mut [f64]) {
        dst[..LANES].copy_from_slice(&self.0);
    }

    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> Self {
        let mut r = [0.0; LANES];
        for (r, a) in r.iter_mut().zip(self.0) {
            *r = f(a);
        }
        Lanes(r)
    }

    #[inline(always)]
    fn zip(self, o: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        let mut r = [0.0; LANES];
        for ((r, a), b) in r.iter_mut().zip(self.0).zip(o.0) {
            *r = f(a, b);
        }
        Lanes(r)
    }
}

macro_rules! lanes_binop {
    ($tr:ident, $f:ident, $tra:ident, $fa:ident, $op:tt) => {
        impl $tr for Lanes {
            type Output = Lanes;
            #[inline(always)]
            fn $f(self, o: Lanes) -> Lanes {
                self.zip(o, |a, b| a $op b)
            }
        }
        impl $tra for Lanes {
            #[inline(always)]
            fn $fa(&mut self, o: Lanes) {
                *self = *self $op o;
            }
        }
    };
}
lanes_binop!(Add, add, AddAssign, add_assign, +);
lanes_binop!(Sub, sub, SubAssign, sub_assign, -);
lanes_binop!(Mul, mul, MulAssign, mul_assign, *);

impl Div for Lanes {
    type Output = Lanes;
    #[inline(always)]
    fn div(self, o: Lanes) -> Lanes {
        self.zip(o, |a, b| a / b)
    }
}

impl Neg for Lanes {
    type Output = Lanes;
    #[inline(always)]
    fn neg(self) -> Lanes {
        self.map(|a| -a)
    }
}

impl Real for Lanes {
    #[inline(always)]
    fn from_f64(c: f64) -> Self {
        Lanes([c; LANES])
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        let mut r = [0.0; LANES];
        for i in 0..LANES {
            r[i] = f64::mul_add(self.0[i], a.0[i], b.0[i]);
        }
        Lanes(r)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        self.map(f64::sqrt)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        self.map(f64::abs)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        self.zip(other, Real::max)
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
    fn signum0(self) -> Self {
        self.map(Real::signum0)
    }
    #[inline(always)]
    fn ge01(self, other: Self) -> Self {
        self.zip(other, Real::ge01)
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
    fn signum0(self) -> Self {
        Self::from(Real::signum0(self.re))
    }
    #[inline(always)]
    fn ge01(self, other: Self) -> Self {
        Self::from(Real::ge01(self.re, other.re))
    }
}
