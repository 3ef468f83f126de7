//! The general path: 4-metric → ADM quantities at `t = 0` → CCZ4 variables, with exact
//! derivatives by dual numbers.

use num_dual::{Dual, Dual64, DualNum};

use super::{Ccz4Point, DualScalar, Gauge, Spacetime};
use crate::error::{GrError, Result};

/// The ADM quantities of the `t = 0` slice at one point, in the number type `T` (so that they
/// can carry further derivatives with respect to the point).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdmSlice<T> {
    /// Lapse `α = (β_k β^k − g_00)^(1/2)`.
    pub lapse: T,
    /// Shift with its index up, `β^i = γ^ij g_0j`.
    pub shift: [T; 3],
    /// Spatial metric `γ_ij = g_ij`.
    pub gamma: [[T; 3]; 3],
    /// Its inverse `γ^ij`.
    pub gamma_inv: [[T; 3]; 3],
    /// `∂_t γ_ij` at `t = 0`.
    pub dt_gamma: [[T; 3]; 3],
    /// `d_gamma[i][j][k] = ∂_k γ_ij` (derivative index last, as in GRChombo).
    pub d_gamma: [[[T; 3]; 3]; 3],
    /// Extrinsic curvature `K_ij = (D_i β_j + D_j β_i − ∂_t γ_ij) / (2α)` (GRChombo sign).
    pub k: [[T; 3]; 3],
}

/// Determinant of a 3×3 matrix.
pub(crate) fn det3<T: DualScalar>(m: &[[T; 3]; 3]) -> T {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Inverse of a symmetric 3×3 matrix by cofactors (as GRChombo's `compute_inverse_sym`), given
/// its determinant; the result is exactly symmetric.
pub(crate) fn inv3_sym<T: DualScalar>(m: &[[T; 3]; 3], det: T) -> [[T; 3]; 3] {
    let r = det.recip();
    let c00 = (m[1][1] * m[2][2] - m[1][2] * m[1][2]) * r;
    let c01 = (m[0][2] * m[1][2] - m[0][1] * m[2][2]) * r;
    let c02 = (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * r;
    let c11 = (m[0][0] * m[2][2] - m[0][2] * m[0][2]) * r;
    let c12 = (m[0][1] * m[0][2] - m[0][0] * m[1][2]) * r;
    let c22 = (m[0][0] * m[1][1] - m[0][1] * m[0][1]) * r;
    [[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]
}

/// The ADM quantities of `spacetime` at the point `x` of its `t = 0` slice, from exact first
/// derivatives of the 4-metric (one dual-number evaluation per coordinate direction).
///
/// `T = f64` gives the values; `T = Dual64` (or any [`DualScalar`]) additionally carries
/// derivatives of every output with respect to `x` (e.g. second derivatives of `γ_ij` in the
/// derivative part of [`AdmSlice::d_gamma`]).
///
/// # Errors
/// [`GrError::InvalidParameter`] naming the point if a value is not finite, `γ_ij` is not
/// positive definite, or the slice is not spacelike (`α² ≤ 0`).
pub fn adm_from_metric<S: Spacetime, T: DualScalar>(
    spacetime: &S,
    x: [T; 3],
) -> Result<AdmSlice<T>> {
    adm_from_metric_fn(x, |p| spacetime.metric(p))
}

/// As [`adm_from_metric`], of [`Spacetime::metric_regularised`] with radius `r_min`.
///
/// # Errors
/// As [`adm_from_metric`].
pub fn adm_from_metric_regularised<S: Spacetime, T: DualScalar>(
    spacetime: &S,
    x: [T; 3],
    r_min: f64,
) -> Result<AdmSlice<T>> {
    adm_from_metric_fn(x, |p| spacetime.metric_regularised(p, r_min))
}

/// The error for a point where the ADM quantities do not exist.
fn point_error<T: DualScalar>(x: &[T; 3], why: String) -> GrError {
    GrError::InvalidParameter {
        name: "spacetime metric".into(),
        why: format!(
            "at (x, y, z) = ({}, {}, {}): {why}",
            x[0].re(),
            x[1].re(),
            x[2].re()
        ),
    }
}

fn adm_from_metric_fn<T: DualScalar, F>(x: [T; 3], metric: F) -> Result<AdmSlice<T>>
where
    F: Fn([Dual<T>; 4]) -> [[Dual<T>; 4]; 4],
{
    let zero = T::from(0.0);
    let one = T::from(1.0);
    // g[m][n] and dg[m][n][mu] = ∂_mu g_mn, upper triangle read and mirrored.
    let mut g = [[zero; 4]; 4];
    let mut dg = [[[zero; 4]; 4]; 4];
    for mu in 0..4 {
        let mut p = [
            Dual::new(zero, zero),
            Dual::new(x[0], zero),
            Dual::new(x[1], zero),
            Dual::new(x[2], zero),
        ];
        p[mu].eps = one;
        let gm = metric(p);
        for m in 0..4 {
            for n in m..4 {
                if mu == 0 {
                    g[m][n] = gm[m][n].re;
                    g[n][m] = gm[m][n].re;
                }
                dg[m][n][mu] = gm[m][n].eps;
                dg[n][m][mu] = gm[m][n].eps;
            }
        }
    }
    for (m, row) in g.iter().enumerate() {
        for (n, v) in row.iter().enumerate() {
            if !v.re().is_finite() {
                return Err(point_error(
                    &x,
                    format!("g_{m}{n} = {} is not finite", v.re()),
                ));
            }
            for (mu, d) in dg[m][n].iter().enumerate() {
                if !d.re().is_finite() {
                    return Err(point_error(
                        &x,
                        format!("d_{mu} g_{m}{n} = {} is not finite", d.re()),
                    ));
                }
            }
        }
    }

    let mut gamma = [[zero; 3]; 3];
    let mut dt_gamma = [[zero; 3]; 3];
    let mut d_gamma = [[[zero; 3]; 3]; 3];
    let mut beta_lo = [zero; 3];
    // d_beta_lo[j][k] = ∂_k β_j
    let mut d_beta_lo = [[zero; 3]; 3];
    for i in 0..3 {
        beta_lo[i] = g[0][i + 1];
        for j in 0..3 {
            gamma[i][j] = g[i + 1][j + 1];
            dt_gamma[i][j] = dg[i + 1][j + 1][0];
            d_beta_lo[i][j] = dg[0][i + 1][j + 1];
            for k in 0..3 {
                d_gamma[i][j][k] = dg[i + 1][j + 1][k + 1];
            }
        }
    }

    // Positive definiteness by leading principal minors.
    let m1 = gamma[0][0];
    let m2 = gamma[0][0] * gamma[1][1] - gamma[0][1] * gamma[0][1];
    let det = det3(&gamma);
    if !(m1.re() > 0.0 && m2.re() > 0.0 && det.re() > 0.0) {
        return Err(point_error(
            &x,
            format!(
                "the spatial metric is not positive definite (leading minors {}, {}, {})",
                m1.re(),
                m2.re(),
                det.re()
            ),
        ));
    }
    let gamma_inv = inv3_sym(&gamma, det);

    let mut beta_up = [zero; 3];
    for i in 0..3 {
        for j in 0..3 {
            beta_up[i] += gamma_inv[i][j] * beta_lo[j];
        }
    }
    let mut alpha2 = -g[0][0];
    for i in 0..3 {
        alpha2 += beta_lo[i] * beta_up[i];
    }
    if alpha2.re().is_nan() || alpha2.re() <= 0.0 {
        return Err(point_error(
            &x,
            format!(
                "the t = 0 slice is not spacelike (lapse^2 = beta_k beta^k - g_00 = {})",
                alpha2.re()
            ),
        ));
    }
    let lapse = alpha2.sqrt();

    // Γ_lij = (∂_i γ_jl + ∂_j γ_il − ∂_l γ_ij) / 2 ; Γ^k_ij β_k = Γ_lij β^l.
    let mut k = [[zero; 3]; 3];
    let inv_2a = (lapse * 2.0).recip();
    for i in 0..3 {
        for j in i..3 {
            let mut chris_beta = zero;
            for l in 0..3 {
                let chris_lij = (d_gamma[j][l][i] + d_gamma[i][l][j] - d_gamma[i][j][l]) * 0.5;
                chris_beta += chris_lij * beta_up[l];
            }
            // D_i β_j + D_j β_i = ∂_i β_j + ∂_j β_i − 2 Γ^k_ij β_k
            let lie = d_beta_lo[j][i] + d_beta_lo[i][j] - chris_beta * 2.0;
            k[i][j] = (lie - dt_gamma[i][j]) * inv_2a;
            k[j][i] = k[i][j];
        }
    }

    Ok(AdmSlice {
        lapse,
        shift: beta_up,
        gamma,
        gamma_inv,
        dt_gamma,
        d_gamma,
        k,
    })
}

/// The 25 CCZ4 variables (GRChombo conventions) from the ADM quantities at a point:
/// `χ = det(γ)^(-1/3)`, `h_ij = χ γ_ij`, `K = γ^ij K_ij`, `A_ij = χ (K_ij − γ_ij K/3)`,
/// `Γ^i = −∂_j h^ij` from the exact derivative of `h^ij = det(γ)^(1/3) γ^ij` (dual numbers
/// seeded with [`AdmSlice::d_gamma`]), `Θ = 0`, `B^i = 0`, and lapse and shift by `gauge`.
#[must_use]
pub fn ccz4_from_adm(adm: &AdmSlice<f64>, gauge: Gauge) -> Ccz4Point {
    let gamma = &adm.gamma;
    let det = det3(gamma);
    let chi = det.cbrt().recip();
    let mut h = [[0.0; 3]; 3];
    let mut trk = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            h[i][j] = chi * gamma[i][j];
            trk += adm.gamma_inv[i][j] * adm.k[i][j];
        }
    }
    let mut a = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            a[i][j] = chi * (adm.k[i][j] - gamma[i][j] * trk / 3.0);
        }
    }

    // Γ^i = −Σ_j ∂_j h^ij, one dual direction per j.
    let mut conf_gamma = [0.0; 3];
    for j in 0..3 {
        let mut gd = [[Dual64::from_re(0.0); 3]; 3];
        for p in 0..3 {
            for q in 0..3 {
                gd[p][q] = Dual64::new(gamma[p][q], adm.d_gamma[p][q][j]);
            }
        }
        let det_d = det3(&gd);
        let inv_d = inv3_sym(&gd, det_d);
        let scale = det_d.cbrt();
        for (i, g) in conf_gamma.iter_mut().enumerate() {
            *g -= (inv_d[i][j] * scale).eps;
        }
    }

    let (lapse, shift) = match gauge {
        Gauge::Metric => (adm.lapse, adm.shift),
        Gauge::UnitLapseZeroShift => (1.0, [0.0; 3]),
        Gauge::PreCollapsed => (chi.sqrt(), [0.0; 3]),
    };
    Ccz4Point {
        chi,
        h,
        k: trk,
        a,
        theta: 0.0,
        gamma: conf_gamma,
        lapse,
        shift,
        b: [0.0; 3],
    }
}
