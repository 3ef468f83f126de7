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
