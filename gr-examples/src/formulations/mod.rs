//! Formulations with matter or modified gravity, written with the public DSL only, outside
//! `gr-core`: each is a handful of user functions (the theory's couplings) and `let`
//! intermediates that define ρ and S_i, composed with the GR part of H and M_i written once in
//! [`gr_core::ccz4_constraints!`] (as GRChombo's `MatterConstraints<matter_t>`), and compiled
//! into one fused [`gr_core::PointKernel`] with its adjoint and WGSL shaders
//! (`../shared/reference/EQUATIONS.md` §1.2–§1.4).
//!
//! * [`scalar_field`]: GR with a minimally coupled scalar field (GRChombo `ScalarField`);
//! * [`gauss_bonnet`]: 4∂ST / Einstein–scalar–Gauss–Bonnet (GRFolres
//!   `FourDerivScalarTensor`), couplings f′(φ, χ), f″(φ, χ) (both by `diff` of one user
//!   function f(φ), times the horizon cutoff of the binary-black-hole example), g₂(φ), V(φ);
//! * [`horndeski`]: cubic Horndeski (GRFolres `CubicHorndeski`), couplings G₂(φ, X),
//!   G₃(φ, X) as user functions, with G₂_X, G₃_X and G₃_φ obtained by `diff`.
//!
//! [`Formulation`] is the registry of the theories the `gr` tool and the configuration files
//! accept, each a handle of its constraint kernel.
//!
//! All read the 25 CCZ4 variables (of which χ, h_ij, K, A_ij and Γ^i) followed by the scalar
//! field `phi` and its momentum `Pi` ([`scalar_field::FIELD_VARS`]), and give the modified constraints in
//! GRFolres' `ModifiedGravityConstraints` form, `H = H_GR − 16πG ρ`,
//! `M_i = M_i^GR − 8πG S_i`, with the metric Ricci tensor in `H_GR` (GRChombo's diagnostics).

/// A kernel of the CCZ4 variables χ, h_ij (the metric), K, A_ij, Γ^i and the scalar field
/// φ, Π, with 4th-order stencils: `$name, params { ... }, statements...` (doc comments
/// first). Used by every formulation of the scalar field here.
macro_rules! scalar_tensor_kernel {
    ($(#[$doc:meta])* $name:ident, params { $($p:tt)* }, $($body:tt)*) => {
        gr_core::constraint! {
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

pub mod gauss_bonnet;
pub mod horndeski;
pub mod scalar_field;

use std::fmt;
use std::str::FromStr;

use gr_core::ccz4::{self, Ricci};
use gr_core::{Call, GrError, Kernel, Result, CCZ4_VARS};

use gauss_bonnet::GaussBonnet;
use horndeski::Horndeski;

/// A theory whose constraints the `gr` tool computes (`--formulation`, `data.formulation`):
/// its name, its constraint kernels and the parameters a user may set. Every formulation is
/// an entry of [`Formulation::ALL`], the one registry the command line and the configuration
/// files read; parameter defaults are the kernel's own (the DSL's `params { name = value }`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Formulation {
    name: &'static str,
    summary: &'static str,
    /// The kernel with the metric Ricci tensor in H.
    metric: Kernel,
    /// The kernel with the evolved-Γ̂ Ricci tensor, where the formulation has one.
    evolved: Option<Kernel>,
    /// Parameters of the kernel held at their defaults (not settable).
    fixed: &'static [&'static str],
}

impl Formulation {
    /// Vacuum CCZ4 (`gr_core::ccz4`): the 25 CCZ4 variables, either Ricci tensor, Λ = 0.
    pub const CCZ4: Formulation = Formulation {
        name: "ccz4",
        summary: "vacuum CCZ4",
        metric: ccz4::kernel(Ricci::Metric),
        evolved: Some(ccz4::kernel(Ricci::Evolved)),
        fixed: &["Lambda"],
    };
    /// GR with a minimally coupled scalar field, V = ½m²φ² ([`scalar_field::ScalarField`]),
    /// either Ricci tensor. Parameters `G_Newton` (default 1), `m` (0).
    pub const SCALAR_FIELD: Formulation = Formulation {
        name: "scalar-field",
        summary: "GR with a minimally coupled scalar field",
        metric: scalar_field::kernel(Ricci::Metric),
        evolved: Some(scalar_field::kernel(Ricci::Evolved)),
        fixed: &[],
    };
    /// 4∂ST / Einstein–scalar–Gauss–Bonnet ([`gauss_bonnet::GaussBonnet`]); defaults those
    /// of GRFolres' BinaryBH4dST example.
    pub const GAUSS_BONNET: Formulation = Formulation {
        name: "gauss-bonnet",
        summary: "4∂ST / Einstein-scalar-Gauss-Bonnet",
        metric: Kernel::of::<GaussBonnet>(),
        evolved: None,
        fixed: &[],
    };
    /// Cubic Horndeski, G₂ = g2 X², G₃ = g3 X ([`horndeski::Horndeski`]).
    pub const HORNDESKI: Formulation = Formulation {
        name: "horndeski",
        summary: "cubic Horndeski",
        metric: Kernel::of::<Horndeski>(),
        evolved: None,
        fixed: &[],
    };

    /// Every formulation, in the order `--help` lists them.
    pub const ALL: [Formulation; 4] = [
        Formulation::CCZ4,
        Formulation::SCALAR_FIELD,
        Formulation::GAUSS_BONNET,
        Formulation::HORNDESKI,
    ];

    /// The name on the command line and in configuration files (`scalar-field`).
    #[must_use]
    pub fn name(self) -> &'static str {
        self.name
    }

    /// A few words on the theory.
    #[must_use]
    pub fn summary(self) -> &'static str {
        self.summary
    }

    /// The names of [`Formulation::ALL`].
    #[must_use]
    pub fn names() -> Vec<&'static str> {
        Formulation::ALL.iter().map(|f| f.name).collect()
    }

    /// The formulation called `name`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] listing the known names.
    pub fn by_name(name: &str) -> Result<Self> {
        Formulation::ALL
            .into_iter()
            .find(|f| f.name == name)
            .ok_or_else(|| GrError::InvalidParameter {
                name: format!("formulation {name:?}"),
                why: format!("unknown (known: {})", Formulation::names().join(", ")),
            })
    }

    /// The variables a box file of this formulation holds: the 25 CCZ4 variables, then the
    /// other inputs of its kernel (`phi` and `Pi` for the scalar-field theories).
    #[must_use]
    pub fn vars(self) -> Vec<&'static str> {
        let mut v = CCZ4_VARS.to_vec();
        let extra = self
            .metric
            .info()
            .inputs
            .iter()
            .filter(|n| !CCZ4_VARS.contains(n));
        v.extend(extra);
        v
    }

    /// The parameters that can be set, with their defaults.
    #[must_use]
    pub fn defaults(self) -> Vec<(&'static str, f64)> {
        let p = self.metric.params();
        p.names()
            .iter()
            .zip(p.values())
            .filter(|(n, _)| !self.fixed.contains(n))
            .map(|(n, v)| (*n, *v))
            .collect()
    }

    /// The constraint kernel with the Ricci tensor `ricci` in H.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] for [`Ricci::Evolved`] with a formulation that uses the
    /// metric Ricci tensor only.
    pub fn kernel(self, ricci: Ricci) -> Result<Kernel> {
        match ricci {
            Ricci::Metric => Ok(self.metric),
            Ricci::Evolved => self.evolved.ok_or_else(|| GrError::InvalidParameter {
                name: "ricci".into(),
                why: format!(
                    "the {} formulation uses the metric Ricci tensor (ricci = metric)",
                    self.name
                ),
            }),
        }
    }

    /// The call of the formulation's kernel with the Ricci tensor `ricci` and the parameter
    /// values `values` (name, value) over the defaults (a later value of a name wins).
    ///
    /// # Errors
    /// As [`Formulation::kernel`], and [`GrError::InvalidParameter`] if a name is not a
    /// settable parameter of the formulation (the message lists those it has) or a value is
    /// not finite.
    pub fn call(self, ricci: Ricci, values: &[(String, f64)]) -> Result<Call> {
        let mut call = self.kernel(ricci)?.call();
        for (name, v) in values {
            if self.fixed.contains(&name.as_str()) || self.metric.params().get(name).is_none() {
                let known: Vec<&str> = self.defaults().iter().map(|(d, _)| *d).collect();
                return Err(GrError::InvalidParameter {
                    name: name.clone(),
                    why: format!(
                        "not a parameter of the formulation {} (its parameters: {})",
                        self.name,
                        if known.is_empty() {
                            "none".to_string()
                        } else {
                            known.join(", ")
                        }
                    ),
                });
            }
            call = call.param(name, *v)?;
        }
        Ok(call)
    }
}

impl fmt::Display for Formulation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name)
    }
}

impl Default for Formulation {
    /// [`Formulation::CCZ4`].
    fn default() -> Self {
        Formulation::CCZ4
    }
}

impl FromStr for Formulation {
    type Err = GrError;
    fn from_str(s: &str) -> Result<Self> {
        Formulation::by_name(s)
    }
}

impl serde::Serialize for Formulation {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name)
    }
}

impl<'de> serde::Deserialize<'de> for Formulation {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Formulation::by_name(&name).map_err(serde::de::Error::custom)
    }
}

/// The clap parser of `--formulation`: the names of [`Formulation::ALL`].
#[must_use]
pub fn formulation_parser() -> impl clap::builder::TypedValueParser<Value = Formulation> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(Formulation::names())
        // The possible values are the registry's names: the look-up finds each of them.
        .map(|name| Formulation::by_name(&name).unwrap_or_default())
}
