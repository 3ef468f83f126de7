//! The CCZ4 Hamiltonian and momentum constraints, written in the DSL (GRChombo
//! `NewConstraints.impl.hpp`, `../shared/reference/EQUATIONS.md` §1.1):
//!
//! ```text
//! H   = R + 2/3 K² − Ã_ij Ã^ij − 2Λ − 16πG ρ
//! M_i = γ̃^jk (∂_k Ã_ij − Γ̃^l_ki Ã_lj − Γ̃^l_kj Ã_il) − 3/(2χ) γ̃^jk Ã_ij ∂_k χ − 2/3 ∂_i K − 8πG S_i
//! ```
//!
//! The covariant derivative has GRChombo's two minus signs (TorchGRTL flips the second one,
//! which stops M_i from converging). χ is not floored. Each kernel exists for both Ricci
//! variants: [`Ricci::Metric`] (Γ̃^i computed from the metric, what GRChombo's constraint
//! diagnostics use since its PR 174) and [`Ricci::Evolved`] (the evolved Γ̂^i, as TorchGRTL).

use ndarray::Array5;

use crate::boxes::Boxes;
use crate::device::Device;
use crate::error::Result;
use crate::handle::Kernel;

/// Which Γ^i the Ricci tensor of the Hamiltonian constraint uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Ricci {
    /// Γ̃^i and ∂_jΓ̃^i computed from the conformal metric (GRChombo `compute_ricci`).
    #[default]
    Metric,
    /// The evolved variable Γ̂^i and its finite-difference derivative (`compute_ricci_Z`, Z=0).
    Evolved,
}

/// Declares a CCZ4 constraint kernel: the GR part of `Ham` and `Mom_i`, written once here,
/// plus the terms a theory adds (GRChombo's `MatterConstraints<matter_t>`, GRFolres'
/// `ModifiedGravityConstraints`). The kernel reads `chi`, `h_ij`, `K`, `A_ij`, `Gamma^i`
/// (4th-order stencils), then the extra `fields`; `ricci metric` or `ricci Gamma` picks the
/// Ricci tensor of H ([`Ricci`]); the statements (user functions, `let`s) define what the
/// added terms `ham { ... }` and `mom { ... }` use:
///
/// ```text
/// Ham   = R + 2/3 K² − Ã_kl Ã^kl  <ham terms>
/// Mom_i = γ̃^jk (∂_k Ã_ij − Γ̃^l_ki Ã_lj − Γ̃^l_kj Ã_il) − 3/2 γ̃^jk Ã_ij ∂_k χ / χ − 2/3 ∂_i K  <mom terms>
/// ```
///
/// ```
/// gr_core::ccz4_constraints! {
///     /// H and M_i with a dust-like density `rho` and no momentum.
///     pub struct Dust;
///     ricci metric;
///     fields { rho }
///     params { G_Newton = 1 }
///     terms { ham { - 16 pi G_Newton rho } mom { } }
/// }
/// # use gr_core::PointKernel;
/// # assert_eq!(Dust::INFO.inputs.len(), 18); // chi, 6 h, K, 6 A, 3 Gamma, rho
/// ```
#[macro_export]
macro_rules! ccz4_constraints {
    ($(# $attr:tt)* pub struct $name:ident; ricci $gamma:ident;
     fields { $($fields:tt)* } params { $($params:tt)* }
     terms { ham { $($ham:tt)* } mom { $($mom:tt)* } }
     $($body:tt)*) => {
        $crate::constraint! {
            $(# $attr)*
            pub struct $name;
            order 4;
            fields {
                chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i,
                $($fields)*
            }
            params { $($params)* }
            $($body)*
            Ham = ricci_scalar($gamma) + 2/3 K^2 - A_kl A^kl $($ham)*;
            Mom_i = h^jk (d_k A_ij - chris^l_ki A_lj - chris^l_kj A_il)
                    - 3/2 h^jk A_ij d_k chi / chi - 2/3 d_i K $($mom)*;
        }
    };
}

crate::ccz4_constraints! {
    /// Vacuum H and M_i with the metric Ricci tensor. Parameters: Λ.
    pub struct Ccz4Metric; ricci metric; fields {} params { Lambda }
    terms { ham { - 2 Lambda } mom {} }
}
crate::ccz4_constraints! {
    /// Vacuum H and M_i with the evolved-Γ̂ Ricci tensor. Parameters: Λ.
    pub struct Ccz4Evolved; ricci Gamma; fields {} params { Lambda }
    terms { ham { - 2 Lambda } mom {} }
}
crate::ccz4_constraints! {
    /// H and M_i with matter sources ρ and S_i (fields `rho`, `S1..S3`), metric Ricci.
    /// Parameters: Λ, G (Newton's constant).
    pub struct Ccz4MetricMatter; ricci metric; fields { rho, S_i } params { Lambda, G_Newton }
    terms { ham { - 2 Lambda - 16 pi G_Newton rho } mom { - 8 pi G_Newton S_i } }
}
crate::ccz4_constraints! {
    /// H and M_i with matter sources ρ and S_i (fields `rho`, `S1..S3`), evolved-Γ̂ Ricci.
    /// Parameters: Λ, G (Newton's constant).
    pub struct Ccz4EvolvedMatter; ricci Gamma; fields { rho, S_i } params { Lambda, G_Newton }
    terms { ham { - 2 Lambda - 16 pi G_Newton rho } mom { - 8 pi G_Newton S_i } }
}

crate::constraint! {
    /// GRChombo's constraint normalisation terms: `Ham_abs_terms` = |R| + |Ã_ij Ã^ij| +
    /// |2/3 K²| + 2|Λ| and `Mom_abs_terms_i` = |γ̃^jk D̃_k Ã_ij| + |3/(2χ) γ̃^jk Ã_ij ∂_k χ| +
    /// |2/3 ∂_i K|, metric Ricci. Parameters: Λ.
    pub struct Ccz4AbsTerms;
    order 4;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Gamma^i }
    params { Lambda }
    Ham_abs_terms = abs(ricci_scalar(metric)) + abs(A_kl A^kl) + abs(2/3 K^2) + 2 abs(Lambda);
    Mom_abs_terms_i = abs(h^jk (d_k A_ij - chris^l_ki A_lj - chris^l_kj A_il))
                      + abs(3/2 h^jk A_ij d_k chi / chi) + abs(2/3 d_i K);
}

/// The handle of the vacuum constraint kernel of a Ricci variant ([`Ccz4Metric`] or
/// [`Ccz4Evolved`]).
#[must_use]
pub const fn kernel(ricci: Ricci) -> Kernel {
    match ricci {
        Ricci::Metric => Kernel::of::<Ccz4Metric>(),
        Ricci::Evolved => Kernel::of::<Ccz4Evolved>(),
    }
}

/// The handle of the constraint kernel with matter sources ρ and `S_i` of a Ricci variant
/// ([`Ccz4MetricMatter`] or [`Ccz4EvolvedMatter`]).
#[must_use]
pub const fn matter_kernel(ricci: Ricci) -> Kernel {
    match ricci {
        Ricci::Metric => Kernel::of::<Ccz4MetricMatter>(),
        Ricci::Evolved => Kernel::of::<Ccz4EvolvedMatter>(),
    }
}

/// H and M_i on the interior of every box: axes (box, [Ham, Mom1, Mom2, Mom3], x, y, z).
///
/// `lambda` is the cosmological constant (0 for the usual vacuum). The inputs are validated
/// first (finite, χ > 0, `h_ij` positive definite: [`Call::validate`](crate::Call::validate)).
///
/// # Errors
/// If the inputs are invalid, the boxes lack a CCZ4 variable, are smaller than 5³, or `dx`
/// is not positive.
pub fn constraints(boxes: &Boxes, dx: f64, ricci: Ricci, lambda: f64) -> Result<Array5<f64>> {
    constraints_on(Device::Cpu, boxes, dx, ricci, lambda)
}

/// [`constraints`] on `device`.
///
/// # Errors
/// As [`constraints`], and for the GPU those of [`Device::forward`].
pub fn constraints_on(
    device: Device,
    boxes: &Boxes,
    dx: f64,
    ricci: Ricci,
    lambda: f64,
) -> Result<Array5<f64>> {
    kernel(ricci)
        .call()
        .param("Lambda", lambda)?
        .device(device)
        .forward(boxes, dx)
}

/// H and M_i with matter: the boxes must also hold `rho` and `S1..S3`.
///
/// # Errors
/// As [`constraints`], and if a matter field is missing.
pub fn constraints_with_matter(
    boxes: &Boxes,
    dx: f64,
    ricci: Ricci,
    lambda: f64,
    g_newton: f64,
) -> Result<Array5<f64>> {
    matter_kernel(ricci)
        .call()
        .param("Lambda", lambda)?
        .param("G_Newton", g_newton)?
        .forward(boxes, dx)
}

/// Names of the four outputs of the constraint kernels.
pub const CONSTRAINT_NAMES: [&str; 4] = ["Ham", "Mom1", "Mom2", "Mom3"];

pub use crate::loss::{constraint_loss, Loss, LossWeights};
