//! The scalar types a generated kernel can run on.
//!
//! Every pointwise function that the `constraint!` macro emits is generic over [`Real`]. The
//! same generated code therefore runs on plain `f64`, on SIMD lanes (several grid points at
//! once, see [`lanes`](crate::lanes)) and on `num_dual::Dual64` (forward-mode derivatives, used
//! to check the generated adjoints).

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
    /// `self` to the power `e` (`f64::powf`).
    fn powf(self, e: Self) -> Self;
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
    fn powf(self, e: Self) -> Self {
        f64::powf(self, e)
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
    fn powf(self, e: Self) -> Self {
        num_dual::DualNum::powd(&self, e)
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
