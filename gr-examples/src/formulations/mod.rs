//! Modified-gravity formulations written with the public DSL only, outside `gr-core`: each
//! is a handful of user functions (the theory's couplings), `let` intermediates and two
//! outputs, compiled by `gr_macros::constraint!` into a [`gr_core::PointKernel`] with its
//! adjoint and WGSL shaders (`../shared/reference/EQUATIONS.md` §1.3, §1.4).
//!
//! * [`gauss_bonnet`]: 4∂ST / Einstein–scalar–Gauss–Bonnet (GRFolres
//!   `FourDerivScalarTensor`), couplings f′(φ, χ), f″(φ, χ) (both by `diff` of one user
//!   function f(φ), times the horizon cutoff of the binary-black-hole example), g₂(φ), V(φ);
//! * [`horndeski`]: cubic Horndeski (GRFolres `CubicHorndeski`), couplings G₂(φ, X),
//!   G₃(φ, X) as user functions, with G₂_X, G₃_X and G₃_φ obtained by `diff`.
//!
//! Both read the 25 CCZ4 variables (of which χ, h_ij, K, A_ij and Γ^i) followed by the scalar
//! field `phi` and its momentum `Pi` ([`crate::scalar_field::FIELD_VARS`]), and give the modified constraints in
//! GRFolres' `ModifiedGravityConstraints` form, `H = H_GR − 16πG ρ`,
//! `M_i = M_i^GR − 8πG S_i`, with the metric Ricci tensor in `H_GR` (GRChombo's diagnostics).

/// A kernel of the CCZ4 variables χ, h_ij (the metric), K, A_ij, Γ^i and the scalar field
/// φ, Π, with 4th-order stencils: `$name, params { ... }, statements...` (doc comments
/// first). Used by every formulation of the scalar field here.
macro_rules! scalar_tensor_kernel {
    ($(#[$doc:meta])* $name:ident, params { $($p:tt)* }, $($body:tt)*) => {
        gr_macros::constraint! {
            $(#[$doc])*
            pub struct $name;
            order 4;
            fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric),
                     Gamma^i, phi, Pi }
            params { $($p)* }
            $($body)*
        }
    };
}
pub(crate) use scalar_tensor_kernel;

pub mod gauss_bonnet;
pub mod horndeski;

use gr_core::{ccz4::Ccz4Metric, GrError, PointKernel, Result, CCZ4_VARS};

use crate::scalar_field::FIELD_VARS;
use horndeski::Horndeski;

/// The formulations the `gr` tool can compute the constraints of (`--formulation`).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    clap::ValueEnum,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Formulation {
    /// Vacuum CCZ4 (`gr_core::ccz4`): the 25 CCZ4 variables.
    #[default]
    Ccz4,
    /// GR with a minimally coupled scalar field, V = ½m²φ² (the Horndeski kernel with
    /// G₂ = G₃ = 0). Parameters G_Newton (default 1), m (0).
    ScalarField,
    /// 4∂ST / Einstein–scalar–Gauss–Bonnet ([`gauss_bonnet::GaussBonnet`]). Parameters
    /// G_Newton (1), lambda_GB (0.00035), beta_GB (0), cutoff_GB (0.1), factor_GB (100),
    /// g2 (2.5), m (0): GRFolres' BinaryBH4dST example.
    GaussBonnet,
    /// Cubic Horndeski, G₂ = g2 X², G₃ = g3 X ([`horndeski::Horndeski`]). Parameters
    /// G_Newton (1), g2 (0), g3 (0), m (0).
    Horndeski,
}

/// A computation generic over the constraint kernel, run by [`Formulation::run`] with the
/// kernel of a formulation and its parameter vector.
pub trait WithKernel {
    /// What the computation returns.
    type Output;
    /// Runs the computation with kernel `K` and its parameters (in `K::INFO.params` order).
    fn run<K: PointKernel>(self, params: &[f64]) -> Self::Output;
}

impl Formulation {
    /// The variables a box file of this formulation holds: the 25 CCZ4 variables, then for
    /// the scalar-field theories `phi` and `Pi`.
    #[must_use]
    pub fn vars(self) -> Vec<&'static str> {
        let mut v = CCZ4_VARS.to_vec();
        if self != Formulation::Ccz4 {
            v.extend(FIELD_VARS);
        }
        v
    }

    /// The parameters that can be set, with their defaults (none for CCZ4, whose Λ is 0).
    #[must_use]
    pub fn defaults(self) -> &'static [(&'static str, f64)] {
        match self {
            Formulation::Ccz4 => &[],
            Formulation::ScalarField => &[("G_Newton", 1.0), ("m", 0.0)],
            Formulation::GaussBonnet => &[
                ("G_Newton", 1.0),
                ("lambda_GB", 0.00035),
                ("beta_GB", 0.0),
                ("cutoff_GB", 0.1),
                ("factor_GB", 100.0),
                ("g2", 2.5),
                ("m", 0.0),
            ],
            Formulation::Horndeski => &[("G_Newton", 1.0), ("g2", 0.0), ("g3", 0.0), ("m", 0.0)],
        }
    }

    /// Runs `f` with the formulation's constraint kernel (metric Ricci tensor in H) and its
    /// parameter vector: the defaults, with `values` (name, value) replacing them.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if a name is not a parameter of the formulation or a
    /// value is not finite.
    pub fn run<F: WithKernel>(self, values: &[(String, f64)], f: F) -> Result<F::Output> {
        let defaults = self.defaults();
        for (name, v) in values {
            if !defaults.iter().any(|(d, _)| d == name) {
                let known: Vec<&str> = defaults.iter().map(|(d, _)| *d).collect();
                return Err(GrError::InvalidParameter {
                    name: name.clone(),
                    why: format!(
                        "not a parameter of the formulation {self:?} (its parameters: {})",
                        known.join(", ")
                    ),
                });
            }
            if !v.is_finite() {
                return Err(GrError::InvalidParameter {
                    name: name.clone(),
                    why: format!("{v} must be finite"),
                });
            }
        }
        // Every kernel parameter: given, else its default, else 0 (the couplings the
        // scalar field switches off).
        let vector = |params: &[&str]| -> Vec<f64> {
            params
                .iter()
                .map(|p| {
                    let given = values.iter().rev().find(|(n, _)| n == p).map(|x| x.1);
                    let default = defaults.iter().find(|(n, _)| n == p).map(|x| x.1);
                    given.or(default).unwrap_or(0.0)
                })
                .collect()
        };
        Ok(match self {
            Formulation::Ccz4 => f.run::<Ccz4Metric>(&vector(Ccz4Metric::INFO.params)),
            Formulation::ScalarField | Formulation::Horndeski => {
                f.run::<Horndeski>(&vector(Horndeski::INFO.params))
            }
            Formulation::GaussBonnet => {
                let info = gauss_bonnet::GaussBonnet::INFO;
                f.run::<gauss_bonnet::GaussBonnet>(&vector(info.params))
            }
        })
    }
}
