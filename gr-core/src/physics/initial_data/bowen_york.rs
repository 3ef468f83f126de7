//! Boosted punctures with the approximate solution of the Hamiltonian constraint that
//! GRTeclyn's and GRChombo's `BinaryBH` example uses (`BoostedBH`, `BinaryBH` in
//! `Source/InitialConditions/BlackHoles/`).
//!
//! Each puncture of bare mass `m` at `c` with linear momentum `P` has the Bowen–York extrinsic
//! curvature (`n = (x − c)/r`, `r = |x − c|`)
//!
//! `Â_ij = 3/(2r²) (P_i n_j + P_j n_i − (δ_ij − n_i n_j) n·P)`,
//!
//! and the conformal factor is `ψ = 1 + Σ (ψ₀ + (P²/m²) ψ₂)` with `ψ₀ = m/(2r)` and the
//! second-order correction in the momentum of Gleiser, Nicasio, Price and Pullin
//! (gr-qc/9710096, eqs. as GRTeclyn writes them):
//!
//! * `ψ₂ = ψ₂⁰(r) + ψ₂²(r) P₂(cos θ)`, `P₂(c) = 3c²/2 − 1/2`;
//! * `ψ₂⁰ = (1 + ψ₀)⁻⁵ ψ₀/8 (ψ₀⁴ + 5ψ₀³ + 10ψ₀² + 10ψ₀ + 5)`;
//! * `ψ₂² = (1/20)(1 + ψ₀)⁻⁵ ψ₀² (84ψ₀⁵ + 378ψ₀⁴ + 658ψ₀³ + 539ψ₀² + 192ψ₀ + 15)
//!   + (21/5) ψ₀³ ln(ψ₀/(1 + ψ₀))`.
//!
//! The CCZ4 variables are `χ = ψ⁻⁴`, `h_ij = δ_ij`, `A_ij = χ^{3/2} Σ Â_ij` and the lapse of
//! [`BinaryLapse`]; everything else is 0.
//!
//! **Where this follows GRTeclyn rather than the paper:** the angle θ of the correction is
//! measured from the **z axis** (`cos θ = (z − c_z)/r`), not from the direction of `P` as in
//! the derivation (which holds for a momentum along the axis of the expansion). For the
//! momenta along `y` of GRTeclyn's examples the correction is therefore the one of a momentum
//! along `z`; the data agree with GRTeclyn's to rounding and the constraint violation is what
//! GRTeclyn starts from. `r` is bounded below by `10⁻⁶` as in GRTeclyn.

use super::{Ccz4Point, InitialData};
use crate::error::{GrError, Result};

/// The smallest distance to a puncture the formulas use (GRTeclyn's `minimum_r`).
pub const MIN_PUNCTURE_DISTANCE: f64 = 1e-6;

/// One boosted puncture (GRTeclyn's `BoostedBH`): bare mass, position and linear momentum.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoostedPuncture {
    /// Bare mass `m` (> 0).
    pub mass: f64,
    /// Position `c`.
    pub center: [f64; 3],
    /// Linear momentum `P`.
    pub momentum: [f64; 3],
}

impl BoostedPuncture {
    fn distance(&self, x: [f64; 3]) -> f64 {
        let d = std::array::from_fn::<f64, 3, _>(|i| x[i] - self.center[i]);
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
            .sqrt()
            .max(MIN_PUNCTURE_DISTANCE)
    }

    /// This puncture's term `ψ₀ + (P²/m²) ψ₂` of `ψ − 1` at `x`.
    #[must_use]
    pub fn psi_minus_one(&self, x: [f64; 3]) -> f64 {
        let r = self.distance(x);
        let cos_theta = (x[2] - self.center[2]) / r;
        let p2: f64 = self.momentum.iter().map(|p| p * p).sum();
        let psi0 = self.mass / (2.0 * r);
        let s2 = psi0 * psi0;
        let inv5 = (1.0 + psi0).powi(-5);
        let psi2_0 =
            inv5 * (psi0 / 8.0) * (s2 * s2 + 5.0 * psi0 * s2 + 10.0 * s2 + 10.0 * psi0 + 5.0);
        let psi2_2 = 0.05
            * inv5
            * s2
            * (84.0 * psi0 * s2 * s2
                + 378.0 * s2 * s2
                + 658.0 * psi0 * s2
                + 539.0 * s2
                + 192.0 * psi0
                + 15.0)
            + 4.2 * psi0 * s2 * (psi0 / (1.0 + psi0)).ln();
        let psi2 = psi2_0 + psi2_2 * (1.5 * cos_theta * cos_theta - 0.5);
        psi0 + p2 * psi2 / (self.mass * self.mass)
    }

    /// The Bowen–York `Â_ij` of this puncture at `x`.
    #[must_use]
    pub fn a_hat(&self, x: [f64; 3]) -> [[f64; 3]; 3] {
        let r = self.distance(x);
        let n: [f64; 3] = std::array::from_fn(|i| (x[i] - self.center[i]) / r);
        let p = self.momentum;
        let n_dot_p = n[0] * p[0] + n[1] * p[1] + n[2] * p[2];
        std::array::from_fn(|i| {
            std::array::from_fn(|j| {
                let delta = if i == j { 1.0 } else { 0.0 };
                1.5 * (p[i] * n[j] + p[j] * n[i] - (delta - n[i] * n[j]) * n_dot_p) / (r * r)
            })
        })
    }
}

/// The initial lapse of [`BowenYorkBinary`] (GRTeclyn's `Lapse` choices).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BinaryLapse {
    /// `α = 1`.
    One,
    /// `α = √χ` (GRTeclyn's default).
    #[default]
    PreCollapsed,
    /// `α = χ`.
    Chi,
}

/// Two (or more) boosted punctures superposed as GRTeclyn's `BinaryBH` does.
#[derive(Clone, Debug, PartialEq)]
pub struct BowenYorkBinary {
    punctures: Vec<BoostedPuncture>,
    /// The lapse stored.
    pub lapse: BinaryLapse,
}

impl BowenYorkBinary {
    /// The punctures (at least one) with the pre-collapsed lapse.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if there is no puncture, or a mass is not finite and
    /// positive, or a position or momentum is not finite.
    pub fn new(punctures: Vec<BoostedPuncture>) -> Result<Self> {
        let bad = |why: String| GrError::InvalidParameter {
            name: "Bowen-York punctures".into(),
            why,
        };
        if punctures.is_empty() {
            return Err(bad("at least one puncture is needed".into()));
        }
        for (i, p) in punctures.iter().enumerate() {
            if !(p.mass.is_finite() && p.mass > 0.0) {
                return Err(bad(format!(
                    "mass of puncture {i} = {} must be finite and > 0",
                    p.mass
                )));
            }
            if !p.center.iter().chain(&p.momentum).all(|c| c.is_finite()) {
                return Err(bad(format!(
                    "puncture {i}: position {:?} and momentum {:?} must be finite",
                    p.center, p.momentum
                )));
            }
        }
        Ok(BowenYorkBinary {
            punctures,
            lapse: BinaryLapse::default(),
        })
    }

    /// With the initial lapse `lapse`.
    #[must_use]
    pub fn with_lapse(mut self, lapse: BinaryLapse) -> Self {
        self.lapse = lapse;
        self
    }

    /// The punctures.
    #[must_use]
    pub fn punctures(&self) -> &[BoostedPuncture] {
        &self.punctures
    }
}

impl InitialData for BowenYorkBinary {
    fn ccz4_at(&self, x: [f64; 3]) -> Result<Ccz4Point> {
        let psi = 1.0
            + self
                .punctures
                .iter()
                .map(|p| p.psi_minus_one(x))
                .sum::<f64>();
        let chi = psi.powi(-4);
        if !(chi.is_finite() && chi > 0.0) {
            return Err(GrError::InvalidParameter {
                name: "Bowen-York data".into(),
                why: format!(
                    "at (x, y, z) = ({}, {}, {}): chi = psi^-4 = {chi}",
                    x[0], x[1], x[2]
                ),
            });
        }
        let mut a = [[0.0; 3]; 3];
        for p in &self.punctures {
            let ah = p.a_hat(x);
            for i in 0..3 {
                for j in 0..3 {
                    a[i][j] += ah[i][j];
                }
            }
        }
        let scale = chi.powf(1.5);
        let a = a.map(|row| row.map(|v| scale * v));
        let lapse = match self.lapse {
            BinaryLapse::One => 1.0,
            BinaryLapse::PreCollapsed => chi.sqrt(),
            BinaryLapse::Chi => chi,
        };
        Ok(Ccz4Point {
            chi,
            h: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            a,
            lapse,
            ..Ccz4Point::default()
        })
    }

    fn singularity_distance(&self, x: [f64; 3]) -> f64 {
        self.punctures
            .iter()
            .map(|p| p.distance(x))
            .fold(f64::INFINITY, f64::min)
    }
}
