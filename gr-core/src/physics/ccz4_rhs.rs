//! The CCZ4 evolution equations (the ∂_t of the 25 CCZ4 variables) with the moving-puncture
//! gauge, written in the DSL: GRTeclyn's `CCZ4RHS<MovingPunctureGauge,
//! FourthOrderDerivatives>::compute` (`Source/CCZ4/CCZ4RHS.impl.hpp`, `MovingPunctureGauge.hpp`;
//! arXiv:1106.2254), with advection by one-sided stencils chosen by the sign of the shift and
//! Kreiss–Oliger dissipation on every variable. `docs/evolution.md` sets each equation beside the
//! DSL line that states it.
//!
//! Both formulations GRTeclyn has are kernels of their own, chosen at run time through
//! [`rhs_kernel`]: [`Formulation::Ccz4`] and [`Formulation::Bssn`] (Z = 0, Θ frozen: its
//! right-hand side is its dissipation alone, the κ terms vanish).

use ndarray::Array5;

use crate::boxes::Boxes;
use crate::error::Result;
use crate::handle::Kernel;

/// The formulation of the evolution equations (GRTeclyn's `formulation` parameter).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Formulation {
    /// CCZ4 (`formulation = 0`): Θ and Z^i = χ(Γ̂^i − Γ̃^i)/2 evolved, damped by κ1, κ2, κ3.
    #[default]
    Ccz4,
    /// BSSN (`formulation = 1`): the same system with Z = 0 and ∂_tΘ = 0 (plus dissipation);
    /// the Hamiltonian constraint replaces the Ricci scalar in ∂_tK.
    Bssn,
}

/// Declares a CCZ4 right-hand-side kernel: the 25 `dt` equations of the CCZ4 (`formulation
/// ccz4;`) or BSSN (`formulation bssn;`) system with the moving-puncture gauge, written once
/// here, plus what a theory adds (GRTeclyn's `MatterCCZ4RHS`): extra `fields` and `params`,
/// terms added to the right-hand sides of K, Θ, Ã_ij and Γ̂^i (the Γ̂^i term enters B^i too, as
/// in GRTeclyn), `evolve`, the `dt` equations of the matter fields, and last the statements
/// (user functions, `let`s) that the terms use. The terms may use `ccz4`, 1 in CCZ4 and 0 in
/// BSSN (a constant: what it multiplies folds away). Every `dt` output gets the dissipation
/// `sigma`. The inputs are, in order, the 25 CCZ4 variables in GRTL order, then `fields`; the
/// outputs their right-hand sides, CCZ4 first, then those of `evolve`.
///
/// ```
/// gr_core::ccz4_rhs! {
///     /// CCZ4 with a density `rho` that does not evolve.
///     pub struct Dusty;
///     formulation ccz4;
///     fields { rho } params { G_Newton = 1 }
///     terms { K { + 4 pi G_Newton lapse * (S - 3 rho) } Theta { - 8 pi G_Newton lapse rho ccz4 }
///             A { } Gamma { } }
///     evolve {}
///     let S = 0 rho;
/// }
/// # use gr_core::PointKernel;
/// # assert_eq!(Dusty::INFO.outputs.len(), 25);
/// ```
#[macro_export]
macro_rules! ccz4_rhs {
    ($(# $attr:tt)* pub struct $name:ident; formulation ccz4; $($rest:tt)*) => {
        $crate::ccz4_rhs!(@z 1; $(# $attr)* pub struct $name; $($rest)*);
    };
    ($(# $attr:tt)* pub struct $name:ident; formulation bssn; $($rest:tt)*) => {
        $crate::ccz4_rhs!(@z 0; $(# $attr)* pub struct $name; $($rest)*);
    };
    // `$z` = 1 (CCZ4) or 0 (BSSN): the terms it multiplies fold away at compile time.
    (@z $z:literal; $(# $attr:tt)* pub struct $name:ident;
     fields { $($fields:tt)* } params { $($params:tt)* }
     terms { K { $($k:tt)* } Theta { $($theta:tt)* } A { $($a:tt)* } Gamma { $($gamma:tt)* } }
     evolve { $($evolve:tt)* }
     $($statements:tt)*) => {
        $crate::constraint! {
            $(# $attr)*
            pub struct $name;
            order 4;
            fields {
                chi (conformal_factor), h_ij (symmetric, metric), K, A_ij (symmetric), Theta,
                Gamma^i, lapse, shift^i, B^i, $($fields)*
            }
            params {
                kappa1 = 0.1, kappa2 = 0, kappa3 = 1, covariantZ4 = 1,
                lapse_advec_coeff = 1, lapse_power = 1, lapse_coeff = 2,
                shift_Gamma_coeff = 0.75, shift_advec_coeff = 0, eta = 1,
                sigma = 0.1, cosmological_constant = 0, $($params)*
            }
            dissipation(sigma);
            let ccz4 = $z;
            $($statements)*
            // Z^i / χ = (Γ̂^i − Γ̃^i) / 2 (0 in BSSN).
            let Zc^i = $z/2 (Gamma^i - chris_contracted^i);
            // κ1 (covariant Z4), or κ1 α.
            let kl = kappa1 * (covariantZ4 + (1 - covariantZ4) lapse);
            let divshift = d_k shift^k;
            // GRTeclyn's compute_ricci_Z: the Ricci tensor of Γ̂^i plus the Z terms.
            let Ric_ij = ricci(Gamma)_ij
                + (Zc^k h_ik d_j chi + Zc^k h_jk d_i chi - h_ij Zc^k d_k chi) / chi;
            let Rs = chi h^ij Ric_ij;
            let dlapse_dchi = h^kl d_k lapse d_l chi;
            // χ times the physical D_i D_j α.
            let covd2lapse_ij = chi * (d_i d_j lapse - chris^m_ij d_m lapse)
                + 1/2 (d_i lapse d_j chi + d_i chi d_j lapse - h_ij dlapse_dchi);
            let tr_covd2lapse = -3/2 dlapse_dchi - chi chris_contracted^i d_i lapse
                + h^ij * (chi d_i d_j lapse + d_i lapse d_j chi);
            let trA2 = A_ij A^ij;
            let Adot_ij = -covd2lapse_ij + chi lapse Ric_ij;
            let Gammadot^i = 2/3 (divshift * (chris_contracted^i + 2 kappa3 Zc^i)
                    - 2 lapse K Zc^i) - 2 kl Zc^i
                + 2 h^ij * (lapse d_j Theta - Theta d_j lapse) - 2 A^ij d_j lapse
                - lapse * (4/3 h^ij d_j K + 3 A^ij d_j chi / chi)
                - (chris_contracted^j + 2 kappa3 Zc^j) d_j shift^i
                + 2 lapse chris^i_jk A^jk + h^jk d_j d_k shift^i + 1/3 h^ij d_j d_k shift^k
                $($gamma)*;
            dt chi = advec(shift) chi + 2/3 chi * (lapse K - divshift);
            dt h_ij = advec(shift) h_ij - 2 lapse A_ij - 2/3 h_ij divshift
                + h_ki d_j shift^k + h_kj d_i shift^k;
            dt K = advec(shift) K - tr_covd2lapse
                + $z * (lapse * (Rs + K * (K - 2 Theta)) - 3 kl * (1 + kappa2) Theta
                      - 3 lapse cosmological_constant)
                + (1 - $z) (lapse * (trA2 + 1/3 K^2) - lapse cosmological_constant)
                $($k)*;
            dt A_ij = advec(shift) A_ij + Adot_ij - 1/3 h_ij h^kl Adot_kl
                + A_ij * (lapse * (K - 2 Theta) - 2/3 divshift)
                + A_ki d_j shift^k + A_kj d_i shift^k - 2 lapse A_ik h^kl A_lj
                $($a)*;
            dt Theta = $z * (advec(shift) Theta
                + 1/2 lapse * (Rs - trA2 + 2/3 K^2 - 2 Theta K)
                - 1/2 Theta kl * (4 + 2 kappa2) - chi Zc^i d_i lapse
                - lapse cosmological_constant)
                $($theta)*;
            dt Gamma^i = advec(shift) Gamma^i + Gammadot^i;
            dt lapse = lapse_advec_coeff advec(shift) lapse
                - lapse_coeff pow(lapse, lapse_power) (K - 2 Theta);
            dt shift^i = shift_advec_coeff advec(shift) shift^i + shift_Gamma_coeff B^i;
            dt B^i = shift_advec_coeff * (advec(shift) B^i - advec(shift) Gamma^i)
                + advec(shift) Gamma^i + Gammadot^i - eta B^i;
            $($evolve)*
        }
    };
}

crate::ccz4_rhs! {
    /// The vacuum CCZ4 right-hand side with the moving-puncture gauge (GRTeclyn's `CCZ4RHS`,
    /// `formulation = 0`). Parameters as GRTeclyn's parameter files name them, with their
    /// defaults.
    pub struct Ccz4Rhs;
    formulation ccz4;
    fields {} params {}
    terms { K {} Theta {} A {} Gamma {} }
    evolve {}
}

crate::ccz4_rhs! {
    /// The vacuum BSSN right-hand side with the moving-puncture gauge (GRTeclyn's `CCZ4RHS`,
    /// `formulation = 1`; the κ parameters have no effect).
    pub struct BssnRhs;
    formulation bssn;
    fields {} params {}
    terms { K {} Theta {} A {} Gamma {} }
    evolve {}
}

/// The handle of the vacuum right-hand-side kernel of a formulation ([`Ccz4Rhs`] or
/// [`BssnRhs`]).
#[must_use]
pub const fn rhs_kernel(formulation: Formulation) -> Kernel {
    match formulation {
        Formulation::Ccz4 => Kernel::of::<Ccz4Rhs>(),
        Formulation::Bssn => Kernel::of::<BssnRhs>(),
    }
}

/// The vacuum right-hand side on the interior of every box (the box minus 3 ghost points
/// each side): axes (box, variable, x, y, z), variables in GRTL order, with the parameters
/// `params` (name, value) over the kernel's defaults.
///
/// # Errors
/// If a parameter is unknown, the boxes lack a CCZ4 variable, are smaller than 7³, or `dx`
/// is not positive.
pub fn rhs(
    boxes: &Boxes,
    dx: f64,
    formulation: Formulation,
    params: &[(&str, f64)],
) -> Result<Array5<f64>> {
    let mut call = rhs_kernel(formulation).call();
    for &(name, value) in params {
        call = call.param(name, value)?;
    }
    call.forward(boxes, dx)
}
