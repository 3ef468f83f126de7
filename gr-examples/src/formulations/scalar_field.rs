//! A minimally coupled scalar field as matter for the CCZ4 constraints, written with the DSL
//! outside `gr-core` (no change to `gr-core` or `gr-macros` was needed). The potential is a
//! DSL user function `fn V(phi) = 1/2 m^2 phi^2;`, and [`ScalarFieldPotential`] gets V′ from
//! it by `diff(V(phi), phi)`.
//!
//! GRChombo `Source/Matter/ScalarField.impl.hpp` (`emtensor_excl_potential`,
//! `compute_emtensor`) with the potential of `Examples/ScalarField/Potential.hpp`
//! (`../shared/reference/EQUATIONS.md` §1.2):
//!
//! ```text
//! V_t = −Π² + χ γ̃^ij ∂_iφ ∂_jφ
//! ρ   = Π² + ½ V_t + V(φ)          = ½Π² + ½ χ γ̃^ij ∂_iφ ∂_jφ + V(φ)
//! S_i = −Π ∂_iφ
//! V(φ) = ½ m² φ²                   (m = 0 is GRChombo's `DefaultPotential`, V = 0)
//! ```
//!
//! with `Π = n^μ ∂_μφ` stored in the grid variable `Pi` and φ in `phi`. The matter enters the
//! constraints as `H −= 16πG ρ`, `M_i −= 8πG S_i`.
//!
//! # How the pieces fit
//!
//! ρ and S_i are written once (`scalar_field_kernel!`) and go into the generated
//! [`gr_core::PointKernel`]s: [`ScalarField`] and [`ScalarFieldEvolved`] compose them with the
//! GR part of [`gr_core::ccz4_constraints!`] into one fused constraint kernel per Ricci
//! variant ([`constraints`], [`kernel`]); [`ScalarFieldMatter`] outputs them, for codes that
//! keep the matter as grid variables: [`matter_sources`] stores them as `rho`, `S1..S3`
//! (zero on the ghost layers, which no kernel of the same stencil width reads), the form in
//! which [`gr_core::ccz4::constraints_with_matter`] reads matter. [`ScalarFieldRhs`] and
//! [`ScalarFieldBssnRhs`] put them (with S_ij and S) into the CCZ4 right-hand side of
//! [`gr_core::ccz4_rhs!`], with the field's own evolution equations.

use gr_core::ccz4::Ricci;
use gr_core::{cpu, Boxes, GrError, Kernel, PointKernel, Result};
use ndarray::{s, Array5};

/// `$mac! { head }` (a kernel macro and its header) followed by the scalar field's potential
/// `V` and its ρ (`rho`) and S_i (`S_i`) as `let`s, then `outputs`: the one place the
/// scalar field's matter terms are written.
macro_rules! scalar_field_kernel {
    ($($mac:ident)::+! { $($head:tt)* } $($outputs:tt)*) => {
        $($mac)::+! {
            $($head)*
            fn V(phi) = 1/2 m^2 phi^2;
            let V_t = -Pi^2 + chi h^ij d_i phi d_j phi;
            let rho = Pi^2 + 1/2 V_t + V(phi);
            let S_i = -Pi d_i phi;
            $($outputs)*
        }
    };
}

scalar_field_kernel! {
    scalar_tensor_kernel! {
        /// The energy density ρ and momentum density `S_i` of a minimally coupled scalar field
        /// (φ = `phi`, Π = `Pi`) with the potential `V = ½ m² φ²`: outputs `rho`, `S1..S3`.
        /// Parameters: `m` (the field's mass; 0 for a massless field). The CCZ4 fields other
        /// than χ and `h_ij` are declared (so that the kernel reads a full CCZ4 + scalar-field
        /// state) but do not enter ρ or `S_i`.
        ScalarFieldMatter,
        params { m = 0 },
    }
    rho = rho;
    S_i = S_i;
}

/// The scalar field's fused constraint kernel `$name` with the Ricci tensor `$gamma`.
macro_rules! scalar_field_constraints {
    ($(#[$doc:meta])* $name:ident, $gamma:ident) => {
        scalar_field_kernel! {
            gr_core::ccz4_constraints! {
                $(#[$doc])*
                pub struct $name;
                ricci $gamma;
                fields { phi, Pi }
                params { G_Newton = 1, m = 0 }
                terms { ham { - 16 pi G_Newton rho } mom { - 8 pi G_Newton S_i } }
            }
        }
    };
}

scalar_field_constraints!(
    /// H and M_i with the scalar field as matter, metric Ricci: the GR part of
    /// [`gr_core::ccz4_constraints!`] with H −= 16πG ρ, M_i −= 8πG S_i, in one pass.
    /// Parameters: `G_Newton`, `m`.
    ScalarField,
    metric
);
scalar_field_constraints!(
    /// [`ScalarField`] with the evolved-Γ̂ Ricci tensor in H. Parameters: `G_Newton`, `m`.
    ScalarFieldEvolved,
    Gamma
);

gr_core::constraint! {
    /// The potential of [`ScalarFieldMatter`] and its derivative: outputs `V` = ½ m² φ² and
    /// `dVdphi` = V′(φ), the latter by the DSL's `diff` of the user function `V` (the term
    /// −αV′ of the Klein–Gordon equation ∂_tΠ). Parameter: `m`.
    pub struct ScalarFieldPotential;
    order 4;
    fields { phi }
    params { m = 0 }
    fn V(phi) = 1/2 m^2 phi^2;
    V = V(phi);
    dVdphi = diff(V(phi), phi);
}

/// The scalar field's right-hand-side kernel `$name` in formulation `$formulation`
/// (GRTeclyn's `MatterCCZ4RHS<ScalarField<Potential>>`): the CCZ4 equations of
/// [`gr_core::ccz4_rhs!`] with the matter terms of `add_emtensor_rhs` (ρ, S_i, S_ij, S of the
/// field: K ∋ 4πGα(S − 3ρ) in CCZ4, 4πGα(S + ρ) in BSSN; Θ ∋ −8πGαρ in CCZ4; Ã_ij ∋
/// −8πGχα S_ij^TF; Γ̂^i and B^i ∋ −16πGα h^ij S_j) and the field's own equations
/// (`matter_rhs_excl_potential` and the potential):
///
/// ```text
/// ∂_tφ = αΠ + β^k∂_kφ
/// ∂_tΠ = αKΠ + β^k∂_kΠ + h^ij(−½∂_jχ α∂_iφ + χα∂_i∂_jφ + χ∂_iα∂_jφ) − χα h^ij Γ̃^k_ij ∂_kφ − αV′(φ)
/// ```
macro_rules! scalar_field_rhs {
    ($(#[$doc:meta])* $name:ident, $formulation:ident) => {
        scalar_field_kernel! {
            gr_core::ccz4_rhs! {
                $(#[$doc])*
                pub struct $name;
                formulation $formulation;
                fields { phi, Pi }
                params { G_Newton = 1, m = 0 }
                terms {
                    K { + 4 pi G_Newton lapse * (trace_S + rho - 4 ccz4 rho) }
                    Theta { - 8 pi G_Newton lapse rho ccz4 }
                    A { - 8 pi G_Newton chi lapse * (Stress_ij - 1/3 h_ij h^kl Stress_kl) }
                    Gamma { - 16 pi G_Newton lapse h^ij S_j }
                }
                evolve {
                    dt phi = lapse Pi + advec(shift) phi;
                    dt Pi = lapse K Pi + advec(shift) Pi
                        + h^ij * (-1/2 d_j chi lapse d_i phi + chi lapse d_i d_j phi
                                  + chi d_i lapse d_j phi)
                        - chi lapse h^ij chris^k_ij d_k phi
                        - lapse diff(V(phi), phi);
                }
            }
            // S_ij (`Stress_ij`: `S_i` is the momentum density) and its trace S.
            let Stress_ij = -1/2 h_ij V_t / chi + d_i phi d_j phi - h_ij V(phi) / chi;
            let trace_S = chi h^ij Stress_ij;
        }
    };
}

scalar_field_rhs!(
    /// The CCZ4 right-hand side with the scalar field as matter (27 outputs: the 25 CCZ4
    /// variables, then `phi`, `Pi`). Parameters: those of [`gr_core::ccz4_rhs::Ccz4Rhs`], then
    /// `G_Newton`, `m`.
    ScalarFieldRhs,
    ccz4
);
scalar_field_rhs!(
    /// [`ScalarFieldRhs`] in the BSSN formulation.
    ScalarFieldBssnRhs,
    bssn
);

/// The handle of the scalar field's right-hand-side kernel of a formulation
/// ([`ScalarFieldRhs`] or [`ScalarFieldBssnRhs`]).
#[must_use]
pub const fn rhs_kernel(formulation: gr_core::ccz4_rhs::Formulation) -> Kernel {
    match formulation {
        gr_core::ccz4_rhs::Formulation::Ccz4 => Kernel::of::<ScalarFieldRhs>(),
        gr_core::ccz4_rhs::Formulation::Bssn => Kernel::of::<ScalarFieldBssnRhs>(),
    }
}

/// The grid variables of the scalar field, in the order a GRTL file written by GRChombo's
/// scalar-field example stores them after the 25 CCZ4 variables (`phi`, then `Pi`).
pub const FIELD_VARS: [&str; 2] = ["phi", "Pi"];

/// The matter variables [`matter_sources`] adds (the names the CCZ4 matter kernels read).
pub const MATTER_VARS: [&str; 4] = ["rho", "S1", "S2", "S3"];

/// Checks that a parameter is a finite number.
fn check_finite_param(name: &str, value: f64) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(GrError::InvalidParameter {
            name: name.into(),
            why: format!("{value} must be finite"),
        })
    }
}

/// ρ and `S_i` on the interior of every box: axes (box, [rho, S1, S2, S3], x, y, z), with
/// `N − 4` points per axis (interior index `i` is box index `i + 2`).
///
/// `boxes` must hold `chi`, `h11..h33`, `K`, `A11..A33`, `Gamma1..3`, `phi` and `Pi`; `m` is
/// the mass of the potential `V = ½ m² φ²` (0 allowed).
///
/// # Errors
/// [`GrError::MissingField`] if a variable is missing; [`GrError::InvalidParameter`] if `dx`
/// is not finite and positive or `m` is not finite; [`GrError::Shape`] if the boxes are not
/// cubic or have no interior (`N ≤ 4`).
pub fn matter_interior(boxes: &Boxes, dx: f64, m: f64) -> Result<Array5<f64>> {
    check_finite_param("scalar-field mass m", m)?;
    cpu::forward::<ScalarFieldMatter>(boxes, dx, &[m])
}

/// The boxes with the matter variables `rho`, `S1`, `S2`, `S3` ([`MATTER_VARS`]) of the
/// scalar field added (after the existing variables; if the boxes already hold variables of
/// these names, their values are replaced in place).
///
/// The new variables have the full box size `N³`: ρ and `S_i` of [`matter_interior`] on the
/// interior, and **zeros on the ghost layers** (2 points on each face). Only the interior
/// values are meaningful, and they are the only ones [`gr_core::ccz4::constraints_with_matter`] reads:
/// it uses the matter fields as values at interior points and never differentiates them.
///
/// # Errors
/// As [`matter_interior`].
pub fn matter_sources(boxes: &Boxes, dx: f64, m: f64) -> Result<Boxes> {
    let interior = matter_interior(boxes, dx, m)?;
    let g = ScalarFieldMatter::INFO.ghost();
    let (nb, n) = (boxes.n_boxes(), boxes.n());
    let mut matter = Array5::<f64>::zeros((nb, MATTER_VARS.len(), n, n, n));
    matter
        .slice_mut(s![.., .., g..n - g, g..n - g, g..n - g])
        .assign(&interior);

    let mut with_matter = boxes.clone();
    with_matter.set_vars(&MATTER_VARS, matter.view())?;
    Ok(with_matter)
}

/// The CCZ4 Hamiltonian and momentum constraints with the scalar field as matter:
/// `H = H_vacuum − 16πG ρ`, `M_i = M_i,vacuum − 8πG S_i`, on the interior of every box, axes
/// (box, [Ham, Mom1, Mom2, Mom3], x, y, z).
///
/// `ricci` selects the Ricci tensor of H (see [`Ricci`]), `m` the mass of the potential,
/// `g_newton` Newton's constant G; the cosmological constant is 0. `boxes` must hold the
/// variables listed in [`matter_interior`].
///
/// # Errors
/// As [`matter_interior`], and [`GrError::InvalidParameter`] if `g_newton` is not finite.
pub fn constraints(
    boxes: &Boxes,
    dx: f64,
    ricci: Ricci,
    m: f64,
    g_newton: f64,
) -> Result<Array5<f64>> {
    check_finite_param("Newton's constant G", g_newton)?;
    check_finite_param("scalar-field mass m", m)?;
    kernel(ricci)
        .call()
        .param("G_Newton", g_newton)?
        .param("m", m)?
        .forward(boxes, dx)
}

/// The handle of the scalar field's constraint kernel of a Ricci variant ([`ScalarField`] or
/// [`ScalarFieldEvolved`]).
#[must_use]
pub const fn kernel(ricci: Ricci) -> Kernel {
    match ricci {
        Ricci::Metric => Kernel::of::<ScalarField>(),
        Ricci::Evolved => Kernel::of::<ScalarFieldEvolved>(),
    }
}
