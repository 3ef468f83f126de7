//! Centred finite-difference stencils.
//!
//! Every derivative kind is defined once, as a list of taps `(offset, weight)`, and the same
//! list serves the forward operator (derivative of grid values) and its transpose (the adjoint,
//! in gather form). The weights are those of GRChombo's `FourthOrderDerivatives` and
//! `SixthOrderDerivatives`:
//!
//! | kind | 4th order | 6th order |
//! |---|---|---|
//! | `d_i f` | `(f₋₂ − 8f₋₁ + 8f₊₁ − f₊₂)/(12Δx)` | `(−f₋₃ + 9f₋₂ − 45f₋₁ + 45f₊₁ − 9f₊₂ + f₊₃)/(60Δx)` |
//! | `d_i d_i f` | `(−f₋₂ + 16f₋₁ − 30f₀ + 16f₊₁ − f₊₂)/(12Δx²)` | `(2f₋₃ − 27f₋₂ + 270f₋₁ − 490f₀ + 270f₊₁ − 27f₊₂ + 2f₊₃)/(180Δx²)` |
//! | `d_i d_j f`, `i ≠ j` | outer product of the `d_i` stencil with itself (16 taps) | likewise (36 taps) |
//!
//! and, for advection and dissipation (GRTeclyn's `FourthOrderDerivatives::advection_term` and
//! `dissipation_term`, 3 ghost points whatever the order):
//!
//! | kind | stencil |
//! |---|---|
//! | upwind `d_i f` (β > 0) | `(−3f₋₁ − 10f₀ + 18f₊₁ − 6f₊₂ + f₊₃)/(12Δx)` |
//! | downwind `d_i f` (β ≤ 0) | `(−f₋₃ + 6f₋₂ − 18f₋₁ + 10f₀ + 3f₊₁)/(12Δx)` |
//! | dissipation along `i` | `(f₋₃ − 6f₋₂ + 15f₋₁ − 20f₀ + 15f₊₁ − 6f₊₂ + f₊₃)/(64Δx)` |
//!
//! A stencil is `scale · Σ_taps w · f[p + offset]` with dimensionless weights `w` (each one the
//! correctly rounded value of its rational number) and `scale` = `1/Δx` or `1/Δx²`.
//!
//! Index conventions: arrays are 3-D with axes (x, y, z); a *full* array has `n` points per
//! axis, its *interior* the `n − 2g` points at full index `g ..n − g` (interior index `i` is
//! full index `i + g`), where `g` is the ghost width of the stencil order.

use ndarray::{ArrayView3, ArrayViewMut3};

use crate::error::{GrError, Result};
use crate::kernel::{D1Kind, D1Slot, D2Slot};

/// Order of accuracy of the centred finite-difference stencils a kernel uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StencilOrder {
    /// 4th order (GRChombo `FourthOrderDerivatives`), 2 ghost points.
    Fourth,
    /// 6th order (GRChombo `SixthOrderDerivatives`), 3 ghost points.
    Sixth,
}

impl StencilOrder {
    /// Number of ghost points each side of the interior that the stencils need.
    #[must_use]
    pub const fn ghost(self) -> usize {
        match self {
            StencilOrder::Fourth => 2,
            StencilOrder::Sixth => 3,
        }
    }
}

/// One-dimensional first-derivative stencils: integer numerators by offset, and the common
/// denominator.
const D1_4: (&[(i32, i32)], i32) = (&[(-2, 1), (-1, -8), (1, 8), (2, -1)], 12);
const D1_6: (&[(i32, i32)], i32) = (
    &[(-3, -1), (-2, 9), (-1, -45), (1, 45), (2, -9), (3, 1)],
    60,
);
/// One-dimensional pure second-derivative stencils.
const D2_4: (&[(i32, i32)], i32) = (&[(-2, -1), (-1, 16), (0, -30), (1, 16), (2, -1)], 12);
const D2_6: (&[(i32, i32)], i32) = (
    &[
        (-3, 2),
        (-2, -27),
        (-1, 270),
        (0, -490),
        (1, 270),
        (2, -27),
        (3, 2),
    ],
    180,
);

/// The one-sided first derivatives and the dissipation operator.
const UPWIND: (&[(i32, i32)], i32) = (&[(-1, -3), (0, -10), (1, 18), (2, -6), (3, 1)], 12);
const DOWNWIND: (&[(i32, i32)], i32) = (&[(-3, -1), (-2, 6), (-1, -18), (0, 10), (1, 3)], 12);
const DISSIPATION: (&[(i32, i32)], i32) = (
    &[
        (-3, 1),
        (-2, -6),
        (-1, 15),
        (0, -20),
        (1, 15),
        (2, -6),
        (3, 1),
    ],
    64,
);

/// The same 1-D stencils in the folded form the CPU executor evaluates: `d1` weights `w_k`
/// of `f[+k] − f[−k]` for k = 1..=P, and for the pure second derivative the weights of
/// `(f[+k] − f[0]) + (f[−k] − f[0])` (P = ghost width; the centre's weight is minus their
/// sum, so it is not needed). The mixed derivative is the first
/// one applied along both axes. Each weight is the correctly rounded value of its fraction,
/// as in the tap lists.
pub(crate) struct Folded<const P: usize> {
    pub d1: [f64; P],
    pub d2: [f64; P],
}

impl<const P: usize> Folded<P> {
    /// The folded weights of `order`, whose ghost width must be `P`.
    pub(crate) fn new(order: StencilOrder) -> Self {
        let ((d1, den1), (d2, den2)) = match order {
            StencilOrder::Fourth => (D1_4, D2_4),
            StencilOrder::Sixth => (D1_6, D2_6),
        };
        assert_eq!(order.ghost(), P, "folded stencil of the wrong width");
        let at = |w: &[(i32, i32)], k: i32, den: i32| {
            w.iter()
                .find(|t| t.0 == k)
                .map_or(0.0, |t| f64::from(t.1) / f64::from(den))
        };
        Folded {
            d1: std::array::from_fn(|k| at(d1, k as i32 + 1, den1)),
            d2: std::array::from_fn(|k| at(d2, k as i32 + 1, den2)),
        }
    }
}

/// A finite-difference stencil: `scale · Σ w · f[p + offset]` over its taps.
#[derive(Clone, Debug, PartialEq)]
pub struct Stencil {
    order: StencilOrder,
    taps: Vec<([i32; 3], f64)>,
    scale: f64,
    ghost: usize,
}

fn check_axis(name: &str, axis: usize) -> Result<()> {
    if axis < 3 {
        Ok(())
    } else {
        Err(GrError::InvalidParameter {
            name: name.into(),
            why: format!("spatial axis must be 0 (x), 1 (y) or 2 (z), got {axis}"),
        })
    }
}

/// Checks that a grid spacing is finite and positive.
pub(crate) fn check_dx(dx: f64) -> Result<()> {
    if dx.is_finite() && dx > 0.0 {
        Ok(())
    } else {
        Err(GrError::InvalidParameter {
            name: "dx".into(),
            why: format!("the grid spacing must be finite and > 0, got {dx}"),
        })
    }
}

fn unit(axis: usize, k: i32) -> [i32; 3] {
    let mut o = [0; 3];
    o[axis] = k;
    o
}

impl Stencil {
    fn new(order: StencilOrder, taps: Vec<([i32; 3], f64)>, scale: f64) -> Self {
        let ghost = taps
            .iter()
            .flat_map(|(o, _)| o.iter().map(|k| k.unsigned_abs() as usize))
            .max()
            .unwrap_or(0);
        Stencil {
            order,
            taps,
            scale,
            ghost,
        }
    }

    /// The 1-D stencil `w` (integer numerators by offset, common denominator) along `axis`,
    /// scaled by `1/dx`.
    fn line(order: StencilOrder, (w, den): (&[(i32, i32)], i32), axis: usize, dx: f64) -> Self {
        let taps = w
            .iter()
            .map(|&(k, n)| (unit(axis, k), f64::from(n) / f64::from(den)))
            .collect();
        Stencil::new(order, taps, 1.0 / dx)
    }

    /// The stencil of a kernel's first-derivative slot ([`D1Kind`]) for grid spacing `dx`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if the axis is `> 2` or `dx` is not finite and positive.
    pub fn of_d1(order: StencilOrder, slot: &D1Slot, dx: f64) -> Result<Self> {
        check_axis("axis", slot.axis)?;
        check_dx(dx)?;
        let w = match slot.kind {
            D1Kind::Centred => return Stencil::d1(order, slot.axis, dx),
            D1Kind::Upwind => UPWIND,
            D1Kind::Downwind => DOWNWIND,
            D1Kind::Dissipation => DISSIPATION,
        };
        Ok(Stencil::line(order, w, slot.axis, dx))
    }

    /// The stencil of a kernel's second-derivative slot for grid spacing `dx`.
    ///
    /// # Errors
    /// As [`Stencil::d2`].
    pub fn of_d2(order: StencilOrder, slot: &D2Slot, dx: f64) -> Result<Self> {
        Stencil::d2(order, slot.a, slot.b, dx)
    }

    /// The first derivative `d_axis` (`axis` 0 = x, 1 = y, 2 = z) for grid spacing `dx`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `axis > 2` or `dx` is not finite and positive.
    pub fn d1(order: StencilOrder, axis: usize, dx: f64) -> Result<Self> {
        check_axis("axis", axis)?;
        check_dx(dx)?;
        let w = match order {
            StencilOrder::Fourth => D1_4,
            StencilOrder::Sixth => D1_6,
        };
        Ok(Stencil::line(order, w, axis, dx))
    }

    /// The second derivative `d_a d_b` for grid spacing `dx`: the pure second-derivative
    /// stencil if `a == b`, else the outer product of the first-derivative stencils along `a`
    /// and `b` (the order of `a` and `b` does not matter).
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if an axis is `> 2` or `dx` is not finite and positive.
    pub fn d2(order: StencilOrder, a: usize, b: usize, dx: f64) -> Result<Self> {
        check_axis("axis a", a)?;
        check_axis("axis b", b)?;
        check_dx(dx)?;
        let taps = if a == b {
            let (w, den) = match order {
                StencilOrder::Fourth => D2_4,
                StencilOrder::Sixth => D2_6,
            };
            w.iter()
                .map(|&(k, n)| (unit(a, k), f64::from(n) / f64::from(den)))
                .collect()
        } else {
            let (w, den) = match order {
                StencilOrder::Fourth => D1_4,
                StencilOrder::Sixth => D1_6,
            };
            let den2 = f64::from(den * den);
            let mut taps = Vec::with_capacity(w.len() * w.len());
            for &(kb, nb) in w {
                for &(ka, na) in w {
                    let mut o = [0; 3];
                    o[a] = ka;
                    o[b] = kb;
                    taps.push((o, f64::from(na * nb) / den2));
                }
            }
            taps
        };
        Ok(Stencil::new(order, taps, 1.0 / (dx * dx)))
    }

    /// The stencil order.
    #[must_use]
    pub fn order(&self) -> StencilOrder {
        self.order
    }

    /// Ghost width: points each side of the interior that the stencil reads (the largest
    /// offset of a tap along any axis).
    #[must_use]
    pub fn ghost(&self) -> usize {
        self.ghost
    }

    /// The taps `(offset (x, y, z), dimensionless weight)`; zero weights are left out.
    #[must_use]
    pub fn taps(&self) -> &[([i32; 3], f64)] {
        &self.taps
    }

    /// The factor `1/Δx` (first derivatives) or `1/Δx²` (second derivatives) that multiplies
    /// the weighted sum.
    #[must_use]
    pub fn scale(&self) -> f64 {
        self.scale
    }

    fn interior_shape(&self, what: &str, full: &[usize]) -> Result<[usize; 3]> {
        let g = self.ghost();
        if full.iter().any(|&n| n <= 2 * g) {
            return Err(GrError::Shape {
                what: what.into(),
                expected: format!("more than 2 x {g} ghost points along every axis"),
                got: format!("{full:?}"),
            });
        }
        Ok([full[0] - 2 * g, full[1] - 2 * g, full[2] - 2 * g])
    }

    /// Forward operator: `out[i] = scale · Σ w · f[i + g + offset]` on the interior.
    ///
    /// `f` is a full array, `out` its interior (shape of `f` minus `2g` on each axis); `out` is
    /// overwritten. This is the reference implementation (one point at a time), not the fused
    /// executor. The weights of a derivative sum to 0, so the sum is taken as
    /// `Σ w · (f[i + g + offset] − f[i + g])`, as the executor takes its second derivatives:
    /// the differences of nearby values are exact, and a field near a large constant (χ ≈ 1)
    /// loses no digits to the cancellation of terms of order `1/dx²`.
    ///
    /// # Errors
    /// [`GrError::Shape`] if `f` has no interior or `out` does not have the interior's shape.
    pub fn apply(&self, f: ArrayView3<f64>, mut out: ArrayViewMut3<f64>) -> Result<()> {
        let ni = self.interior_shape("stencil input (full array)", f.shape())?;
        if out.shape() != ni {
            return Err(GrError::Shape {
                what: "stencil output (interior)".into(),
                expected: format!("{ni:?}"),
                got: format!("{:?}", out.shape()),
            });
        }
        let g = self.ghost() as isize;
        for ((i, j, k), o) in out.indexed_iter_mut() {
            let centre = f[[i + g as usize, j + g as usize, k + g as usize]];
            let mut acc = 0.0;
            for &(off, w) in &self.taps {
                let p = [
                    (i as isize + g + off[0] as isize) as usize,
                    (j as isize + g + off[1] as isize) as usize,
                    (k as isize + g + off[2] as isize) as usize,
                ];
                acc += w * (f[p] - centre);
            }
            *o = self.scale * acc;
        }
        Ok(())
    }

    /// Transposed operator in gather form: `out[p] += scale · Σ w · bar[p − g − offset]`,
    /// summing only the taps whose source `p − g − offset` lies in the interior.
    ///
    /// `bar` is an interior array (the cotangent of [`Stencil::apply`]'s output), `out` the
    /// full array it is **added** to. Each output point collects from its neighbours, so the
    /// scheme needs no scatter (and no atomics on a GPU). Reference implementation.
    ///
    /// # Errors
    /// [`GrError::Shape`] if `out` has no interior or `bar` does not have its shape.
    pub fn apply_transposed(
        &self,
        bar: ArrayView3<f64>,
        mut out: ArrayViewMut3<f64>,
    ) -> Result<()> {
        let ni = self.interior_shape("transposed stencil output (full array)", out.shape())?;
        if bar.shape() != ni {
            return Err(GrError::Shape {
                what: "transposed stencil input (interior)".into(),
                expected: format!("{ni:?}"),
                got: format!("{:?}", bar.shape()),
            });
        }
        let g = self.ghost() as isize;
        let inside = |q: isize, n: usize| q >= 0 && (q as usize) < n;
        for ((x, y, z), o) in out.indexed_iter_mut() {
            let mut acc = 0.0;
            for &(off, w) in &self.taps {
                let q = [
                    x as isize - g - off[0] as isize,
                    y as isize - g - off[1] as isize,
                    z as isize - g - off[2] as isize,
                ];
                if inside(q[0], ni[0]) && inside(q[1], ni[1]) && inside(q[2], ni[2]) {
                    acc += w * bar[[q[0] as usize, q[1] as usize, q[2] as usize]];
                }
            }
            *o += self.scale * acc;
        }
        Ok(())
    }
}
