//! Brill–Lindquist data: any number of black holes at rest, conformally flat, time symmetric.

use super::{Ccz4Point, DualScalar, Gauge, InitialData, Spacetime};
use crate::error::{GrError, Result};

/// One puncture of [`BrillLindquist`] data: its bare mass and its position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Puncture {
    /// Bare mass `m_i` (> 0).
    pub mass: f64,
    /// Position `c_i`.
    pub position: [f64; 3],
}

/// Brill–Lindquist initial data: `γ_ij = ψ⁴ δ_ij`, `K_ij = 0`, with
/// `ψ = 1 + Σ_i m_i / (2 |x − c_i|)`.
///
/// As [`InitialData`] (closed form): `χ = ψ^-4`, `h_ij = δ_ij`, `K = A_ij = Γ^i = Θ = B^i = 0`
/// exactly, lapse and shift by [`BrillLindquist::gauge`] (default [`Gauge::PreCollapsed`]:
/// `α = ψ^-2`, `β = 0`; [`Gauge::Metric`] is the same, see below).
///
/// As [`Spacetime`] (for the general path and exact constraint checks) it is the static
/// metric `−ψ^-4 dt² + ψ⁴ δ_ij dx^i dx^j`: a carrier of the initial slice (lapse `ψ^-2`, shift
/// 0, `∂_t γ = 0`, hence `K_ij = 0`), not a solution of the Einstein equations off the slice.
///
/// [`Spacetime::singularity_distance`] is the Euclidean distance to the nearest puncture;
/// the regularised data replace each `|x − c_i|` by `max(|x − c_i|, r_min)`.
#[derive(Clone, Debug, PartialEq)]
pub struct BrillLindquist {
    punctures: Vec<Puncture>,
    /// The lapse and shift stored by [`InitialData::ccz4_at`].
    pub gauge: Gauge,
}

impl BrillLindquist {
    /// Data with the given punctures (at least one), in the pre-collapsed gauge.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if there is no puncture, a mass is not finite and
    /// positive, a position is not finite, or two punctures coincide.
    pub fn new(punctures: Vec<Puncture>) -> Result<Self> {
        let bad = |why: String| GrError::InvalidParameter {
            name: "Brill-Lindquist punctures".into(),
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
            if !p.position.iter().all(|c| c.is_finite()) {
                return Err(bad(format!(
                    "position of puncture {i} = {:?} is not finite",
                    p.position
                )));
            }
            for (j, q) in punctures.iter().enumerate().take(i) {
                if p.position == q.position {
                    return Err(bad(format!(
                        "punctures {j} and {i} are both at {:?}",
                        p.position
                    )));
                }
            }
        }
        Ok(BrillLindquist {
            punctures,
            gauge: Gauge::PreCollapsed,
        })
    }

    /// A binary: masses `m1`, `m2` at `c1`, `c2`.
    ///
    /// # Errors
    /// As [`BrillLindquist::new`].
    pub fn binary(m1: f64, c1: [f64; 3], m2: f64, c2: [f64; 3]) -> Result<Self> {
        Self::new(vec![
            Puncture {
                mass: m1,
                position: c1,
            },
            Puncture {
                mass: m2,
                position: c2,
            },
        ])
    }

    /// The same data with another lapse and shift choice.
    #[must_use]
    pub fn with_gauge(mut self, gauge: Gauge) -> Self {
        self.gauge = gauge;
        self
    }

    /// The punctures.
    #[must_use]
    pub fn punctures(&self) -> &[Puncture] {
        &self.punctures
    }

    /// The conformal factor `ψ` at `x`, with each distance floored at `r_min` (0: none).
    #[must_use]
    pub fn psi<D: DualScalar>(&self, x: [D; 3], r_min: f64) -> D {
        let mut psi = D::from(1.0);
        for p in &self.punctures {
            let d = [
                x[0] - p.position[0],
                x[1] - p.position[1],
                x[2] - p.position[2],
            ];
            let mut r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if r.re() < r_min {
                r = D::from(r_min);
            }
            psi += (r * 2.0).recip() * p.mass;
        }
        psi
    }

    fn point(&self, x: [f64; 3], r_min: f64) -> Result<Ccz4Point> {
        Ccz4Point::conformally_flat(self.psi(x, r_min), self.gauge, x, "Brill-Lindquist data")
    }
}

impl InitialData for BrillLindquist {
    fn ccz4_at(&self, x: [f64; 3]) -> Result<Ccz4Point> {
        self.point(x, 0.0)
    }

    fn singularity_distance(&self, x: [f64; 3]) -> f64 {
        Spacetime::singularity_distance(self, x)
    }

    fn ccz4_regularised(&self, x: [f64; 3], r_min: f64) -> Result<Ccz4Point> {
        self.point(x, r_min)
    }
}

impl BrillLindquist {
    fn carrier_metric<D: DualScalar>(&self, x: [D; 4], r_min: f64) -> [[D; 4]; 4] {
        let psi = self.psi([x[1], x[2], x[3]], r_min);
        let p4 = psi.powi(4);
        let z = D::from(0.0);
        [
            [-p4.recip(), z, z, z],
            [z, p4, z, z],
            [z, z, p4, z],
            [z, z, z, p4],
        ]
    }
}

impl Spacetime for BrillLindquist {
    fn metric<D: DualScalar>(&self, x: [D; 4]) -> [[D; 4]; 4] {
        self.carrier_metric(x, 0.0)
    }

    fn singularity_distance(&self, x: [f64; 3]) -> f64 {
        self.punctures
            .iter()
            .map(|p| {
                let d = [
                    x[0] - p.position[0],
                    x[1] - p.position[1],
                    x[2] - p.position[2],
                ];
                (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
            })
            .fold(f64::INFINITY, f64::min)
    }

    fn metric_regularised<D: DualScalar>(&self, x: [D; 4], r_min: f64) -> [[D; 4]; 4] {
        self.carrier_metric(x, r_min)
    }
}
