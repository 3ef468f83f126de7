//! Stencil weights in exact rational arithmetic: the 1-D least-squares cubic fit on 6 points
//! and the 4-point Lagrange cubic, evaluated at a sub-cell position, and their tensor
//! products. Every weight used in floating point is one of these rationals rounded once.

use std::ops::{Add, Div, Mul, Sub};

/// An exact rational number `num / den` in lowest terms with `den > 0`.
///
/// The values that occur here (the weights of factors 2 and 4 and their triple products) have
/// numerators and denominators below 2⁵³, far from the range of `i128`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Rational {
    num: i128,
    den: i128,
}

fn gcd(mut a: i128, mut b: i128) -> i128 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a.abs()
}

impl Rational {
    /// `num / den` in lowest terms; `den` must not be 0.
    pub(crate) fn new(num: i128, den: i128) -> Self {
        let g = gcd(num, den).max(1);
        let s = if den < 0 { -1 } else { 1 };
        Rational {
            num: s * num / g,
            den: s * den / g,
        }
    }

    /// The integer `n`.
    pub(crate) fn int(n: i128) -> Self {
        Rational { num: n, den: 1 }
    }

    /// `self^k`.
    fn pow(self, k: u32) -> Self {
        Rational::new(self.num.pow(k), self.den.pow(k))
    }

    /// The nearest `f64`. `num as f64 / den as f64` is the correctly rounded quotient when
    /// both are exactly representable (magnitude ≤ 2⁵³), which a unit test checks for every
    /// weight and kernel entry of the supported factors.
    pub(crate) fn to_f64(self) -> f64 {
        self.num as f64 / self.den as f64
    }

    /// Whether the numerator and denominator are exact in `f64` (so [`Rational::to_f64`]
    /// rounds once).
    #[cfg(test)]
    fn fits_f64(self) -> bool {
        const LIMIT: u128 = 1 << 53;
        self.num.unsigned_abs() <= LIMIT && self.den.unsigned_abs() <= LIMIT
    }
}

impl Add for Rational {
    type Output = Rational;
    fn add(self, o: Rational) -> Rational {
        Rational::new(self.num * o.den + o.num * self.den, self.den * o.den)
    }
}

impl Sub for Rational {
    type Output = Rational;
    fn sub(self, o: Rational) -> Rational {
        Rational::new(self.num * o.den - o.num * self.den, self.den * o.den)
    }
}

impl Mul for Rational {
    type Output = Rational;
    fn mul(self, o: Rational) -> Rational {
        Rational::new(self.num * o.num, self.den * o.den)
    }
}

impl Div for Rational {
    type Output = Rational;
    /// `o` must not be 0.
    fn div(self, o: Rational) -> Rational {
        Rational::new(self.num * o.den, self.den * o.num)
    }
}

/// Offsets of the least-squares stencil's points from the base point, `-2..=3`.
pub(crate) const LS_OFFSETS: [i128; 6] = [-2, -1, 0, 1, 2, 3];

/// Offsets of the Lagrange stencil's points from the base point, `-1..=2`.
pub(crate) const LAGRANGE_OFFSETS: [i128; 4] = [-1, 0, 1, 2];

/// Highest polynomial degree of both fits.
const DEGREE: usize = 3;

/// Weights of the least-squares fit of a cubic to values at [`LS_OFFSETS`], evaluated at `p`:
/// `w_k = φ(p)ᵀ (AᵀA)⁻¹ Aᵀ e_k` with `A_kj = x_k^j`, `φ_j(p) = p^j` (j = 0..3), solved exactly.
pub(crate) fn least_squares(p: Rational) -> Vec<Rational> {
    const M: usize = DEGREE + 1;
    let x: Vec<Rational> = LS_OFFSETS.iter().map(|&k| Rational::int(k)).collect();
    // Augmented normal equations [AᵀA | φ(p)].
    let mut m = [[Rational::int(0); M + 1]; M];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, e) in row.iter_mut().take(M).enumerate() {
            *e = x
                .iter()
                .fold(Rational::int(0), |s, &xk| s + xk.pow((i + j) as u32));
        }
        row[M] = p.pow(i as u32);
    }
    // Gauss–Jordan without pivoting: AᵀA is symmetric positive definite, so every pivot is
    // positive.
    for i in 0..M {
        let pivot = m[i][i];
        for e in m[i].iter_mut() {
            *e = *e / pivot;
        }
        for r in 0..M {
            if r != i {
                let f = m[r][i];
                let pivot_row = m[i];
                for (e, &pe) in m[r].iter_mut().zip(&pivot_row) {
                    *e = *e - f * pe;
                }
            }
        }
    }
    x.iter()
        .map(|&xk| (0..M).fold(Rational::int(0), |s, j| s + xk.pow(j as u32) * m[j][M]))
        .collect()
}

/// Weights of the cubic Lagrange polynomial through [`LAGRANGE_OFFSETS`], evaluated at `p`:
/// `L_j(p) = Π_{m≠j} (p − x_m) / (x_j − x_m)`.
pub(crate) fn lagrange(p: Rational) -> Vec<Rational> {
    LAGRANGE_OFFSETS
        .iter()
        .map(|&xj| {
            LAGRANGE_OFFSETS
                .iter()
                .filter(|&&xm| xm != xj)
                .fold(Rational::int(1), |l, &xm| {
                    l * (p - Rational::int(xm)) / Rational::int(xj - xm)
                })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rat(v: &[(i128, i128)]) -> Vec<Rational> {
        v.iter().map(|&(n, d)| Rational::new(n, d)).collect()
    }

    #[test]
    fn least_squares_weights_of_the_reference() {
        // `../shared/data/README.md` §5.
        assert_eq!(
            least_squares(Rational::int(0)),
            rat(&[(-1, 9), (26, 63), (29, 63), (16, 63), (1, 63), (-2, 63)])
        );
        assert_eq!(
            least_squares(Rational::new(1, 4)),
            rat(&[
                (-1777, 16128),
                (737, 2304),
                (1709, 4032),
                (1279, 4032),
                (1861, 16128),
                (-1067, 16128)
            ])
        );
        assert_eq!(
            least_squares(Rational::new(1, 2)),
            rat(&[(-3, 32), (7, 32), (3, 8), (3, 8), (7, 32), (-3, 32)])
        );
        let mut w = least_squares(Rational::new(1, 4));
        w.reverse();
        assert_eq!(least_squares(Rational::new(3, 4)), w);
    }

    #[test]
    fn lagrange_weights() {
        assert_eq!(
            lagrange(Rational::new(1, 2)),
            rat(&[(-1, 16), (9, 16), (9, 16), (-1, 16)])
        );
        assert_eq!(
            lagrange(Rational::int(0)),
            rat(&[(0, 1), (1, 1), (0, 1), (0, 1)])
        );
    }

    /// Every weight and every triple product of the supported factors (2 and 4, both
    /// alignments) is exact in f64 before the one rounding of `to_f64`.
    #[test]
    fn supported_weights_round_once() {
        let mut ps = Vec::new();
        for f in [2_i128, 4] {
            for k in 0..2 * f {
                ps.push(Rational::new(k, 2 * f));
            }
        }
        let kinds: [fn(Rational) -> Vec<Rational>; 2] = [least_squares, lagrange];
        for kind in kinds {
            let ws: Vec<Vec<Rational>> = ps.iter().map(|&p| kind(p)).collect();
            for a in &ws {
                for b in &ws {
                    for c in &ws {
                        for &x in a {
                            assert!(x.fits_f64());
                            for &y in b {
                                for &z in c {
                                    assert!((x * y * z).fits_f64(), "{x:?} {y:?} {z:?}");
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}
