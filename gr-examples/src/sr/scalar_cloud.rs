//! Black holes inside a scalar-field cloud: exact initial data of GR with a scalar field
//! (and of the formulations that reduce to it on these data), in closed form.
//!
//! Time-symmetric and conformally flat: `γ_ij = ψ⁴ δ_ij`, `K_ij = 0`, the scalar field
//! momentarily constant, `φ = 0`, with momentum `Π(x)`. The conformal factor is that of
//! Brill–Lindquist punctures plus the potential of a Plummer sphere of parameter `B`
//! (`cloud_mass`), width `σ` and centre `c`:
//!
//! ```text
//! ψ = 1 + Σ_i m_i / (2 |x − c_i|) + B / √(|x − c|² + σ²)
//! ```
//!
//! With `K_ij = 0` and `∂_iφ = 0` the momentum constraint holds identically (`S_i = −Π ∂_iφ
//! = 0`), and the Hamiltonian constraint `R = 16πG ρ` with `R = −8 ψ⁻⁵ ∇²ψ` fixes the energy
//! density: the punctures are harmonic and `∇²(1/√(r² + σ²)) = −3σ² (r² + σ²)^{−5/2}`, so
//!
//! ```text
//! ρ = 3 B σ² / (2π G ψ⁵ (|x − c|² + σ²)^{5/2})  > 0.
//! ```
//!
//! `Π` follows from ρ(Π). For the minimally coupled field (`scalar_field`), cubic Horndeski
//! with `G₂ = g2 X²` (`formulations::horndeski`) and 4∂ST with `g₂` (`formulations::
//! gauss_bonnet`) at `φ = 0`, `∂_iφ = 0`, `K_ij = 0`, the energy density is
//! `ρ = ½Π² + ¾ g2 Π⁴` ([`momentum_for_density`]; `V(0) = 0` for `V = ½m²φ²`). The momentum
//! densities vanish there too, except for two couplings, which the data therefore do not
//! satisfy: Horndeski's `G₃ = g3 X` (`S_i ∋ −g3 Π² ∂_iΠ`) and the Gauss–Bonnet coupling
//! `f′ = λ_GB` (`J_i ∋ −4 f′ ∂_iΠ R`). The total ADM mass is `Σ m_i + 2B`.

use gr_core::initial_data::{BrillLindquist, Spacetime};
use gr_core::{Ccz4Point, Gauge, GrError, InitialData, Result};

/// Brill–Lindquist punctures inside a Plummer-profile scalar-field cloud (module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct ScalarCloud {
    punctures: BrillLindquist,
    cloud_mass: f64,
    width: f64,
    centre: [f64; 3],
}

impl ScalarCloud {
    /// The punctures of `punctures` (only their masses and positions are used) in a cloud of
    /// parameter `cloud_mass` (`B ≥ 0`), width `σ > 0`, centred at `centre`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] for a negative or non-finite `cloud_mass`, a width that
    /// is not finite and > 0, or a centre that is not finite.
    pub fn new(
        punctures: BrillLindquist,
        cloud_mass: f64,
        width: f64,
        centre: [f64; 3],
    ) -> Result<Self> {
        if !(cloud_mass.is_finite()
            && cloud_mass >= 0.0
            && width.is_finite()
            && width > 0.0
            && centre.iter().all(|c| c.is_finite()))
        {
            return Err(GrError::InvalidParameter {
                name: "scalar cloud".into(),
                why: format!(
                    "cloud_mass = {cloud_mass} must be finite and >= 0, cloud_width = {width} \
                     finite and > 0, cloud_centre = {centre:?} finite"
                ),
            });
        }
        Ok(ScalarCloud {
            punctures,
            cloud_mass,
            width,
            centre,
        })
    }

    /// `|x − c|² + σ²`.
    fn cloud_r2(&self, x: [f64; 3]) -> f64 {
        let d = [
            x[0] - self.centre[0],
            x[1] - self.centre[1],
            x[2] - self.centre[2],
        ];
        d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + self.width * self.width
    }

    /// The conformal factor `ψ` at `x`, the puncture distances floored at `r_min`.
    #[must_use]
    pub fn psi(&self, x: [f64; 3], r_min: f64) -> f64 {
        self.punctures.psi(x, r_min) + self.cloud_mass / self.cloud_r2(x).sqrt()
    }

    /// `G ρ` at `x`: the energy density the Hamiltonian constraint requires, times Newton's
    /// constant.
    #[must_use]
    pub fn g_rho(&self, x: [f64; 3]) -> f64 {
        let s2 = self.width * self.width;
        3.0 * self.cloud_mass * s2
            / (2.0 * std::f64::consts::PI * self.psi(x, 0.0).powi(5) * self.cloud_r2(x).powf(2.5))
    }

    /// `χ = ψ⁻⁴`, `h_ij = δ_ij`, the pre-collapsed lapse `α = ψ⁻²`, everything else 0.
    fn point(&self, x: [f64; 3], r_min: f64) -> Result<Ccz4Point> {
        Ccz4Point::conformally_flat(self.psi(x, r_min), Gauge::PreCollapsed, x, "scalar cloud")
    }
}

impl InitialData for ScalarCloud {
    fn ccz4_at(&self, x: [f64; 3]) -> Result<Ccz4Point> {
        self.point(x, 0.0)
    }

    fn singularity_distance(&self, x: [f64; 3]) -> f64 {
        Spacetime::singularity_distance(&self.punctures, x)
    }

    fn ccz4_regularised(&self, x: [f64; 3], r_min: f64) -> Result<Ccz4Point> {
        self.point(x, r_min)
    }
}

/// The momentum `Π ≥ 0` with energy density `ρ = ½Π² + ¾ g2 Π⁴` (module docs), i.e. the
/// positive root `Π² = 2ρ / (½ + √(¼ + 3 g2 ρ))` (the form without cancellation).
///
/// # Errors
/// [`GrError::InvalidParameter`] if `ρ < 0` or, for `g2 < 0`, `ρ` exceeds the largest energy
/// density `−1/(12 g2)` the coupling allows.
pub fn momentum_for_density(rho: f64, g2: f64) -> Result<f64> {
    let disc = 0.25 + 3.0 * g2 * rho;
    if !(rho >= 0.0 && disc >= 0.0) {
        return Err(GrError::InvalidParameter {
            name: "scalar cloud".into(),
            why: format!(
                "no momentum Pi gives the energy density {rho} with g2 = {g2} \
                 (rho = Pi^2/2 + 3 g2 Pi^4/4): lower cloud_mass or |g2|"
            ),
        });
    }
    Ok((2.0 * rho / (0.5 + disc.sqrt())).sqrt())
}
