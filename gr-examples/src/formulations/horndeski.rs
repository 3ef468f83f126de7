//! Cubic Horndeski gravity (`../shared/reference/EQUATIONS.md` §1.4, GRFolres
//! `CubicHorndeski::compute_useful_quantities`, `compute_rho_and_Si`):
//!
//! ```text
//! L = R/(16πG) + X + G₂(φ, X) + G₃(φ, X) □φ − V(φ),   X = ½(Π² − χ γ̃^ij ∂_iφ ∂_jφ)
//! ρ   = G₃_X (τ Π² − χ τ∂φ∂φ) + 2 X₊ G₃_φ + G₂_X Π² − G₂ + X₊ + V
//! S_i = G₃_X (−τ Π ∂_iφ − Π² τ_i + χ ∂_iφ τ_·∂φ + Π (τ·∂φ)_i) − Π ∂_iφ (1 + G₂_X + 2 G₃_φ)
//! H = H_GR − 16πG ρ,   M_i = M_i^GR − 8πG S_i
//! ```
//!
//! The couplings are user functions of the DSL, those of GRFolres' `BinaryBHCubicHorndeski`
//! example: `G2(phi, X) = g2 X²`, `G3(phi, X) = g3 X`, `V(phi) = ½ m² φ²`. Their partial
//! derivatives G₂_X, G₃_X, G₃_φ are `diff(G2(phi, X), X)`, ...: the DSL differentiates the
//! expressions, none is written by hand, so changing a coupling is a one-line edit.
//!
//! At `g2 = g3 = 0` the kernel is GR with a minimally coupled scalar field
//! ([`super::scalar_field`]). Parameters, in this order: `G_Newton, g2, g3, m`. The kernel
//! uses no transcendental function, so its f64 WGSL shaders exist.

gr_core::ccz4_constraints! {
    /// The cubic Horndeski Hamiltonian and momentum constraints `Ham`, `Mom1..3`: the GR part
    /// of [`gr_core::ccz4_constraints!`] (metric Ricci) with H −= 16πG ρ, M_i −= 8πG S_i, for
    /// G₂ = g2 X², G₃ = g3 X, V = ½m²φ². Parameters: `G_Newton, g2, g3, m`.
    pub struct Horndeski;
    ricci metric;
    fields { phi, Pi }
    params { G_Newton = 1, g2 = 0, g3 = 0, m = 0 }
    terms { ham { - 16 pi G_Newton rho } mom { - 8 pi G_Newton S_i } }
    fn G2(phi, X) = g2 X^2;
    fn G3(phi, X) = g3 X;
    fn V(phi) = 1/2 m^2 phi^2;
    let grad2 = chi h^ij d_i phi d_j phi;
    let X = 1/2 (Pi^2 - grad2);
    let Xp = 1/2 (Pi^2 + grad2);
    let G2_X = diff(G2(phi, X), X);
    let G3_X = diff(G3(phi, X), X);
    let G3_phi = diff(G3(phi, X), phi);
    // τ_ij with D̃_iD̃_jφ + D̃_jD̃_iφ = 2 D̃_iD̃_jφ.
    let DDphi_ij = d_i d_j phi - chris^k_ij d_k phi;
    let tau_ij = Pi A_ij + 1/3 K Pi h_ij
                 + 1/2 (-h_ij h^kl d_k phi d_l chi + d_i phi d_j chi + d_j phi d_i chi + 2 chi DDphi_ij);
    let trtau = h^ij tau_ij;
    let tauv_i = 1/3 K d_i phi + d_i Pi + h^jk A_ij d_k phi;
    let taudphi_i = h^jk d_k phi tau_ij;
    let taudd = h^ij d_i phi taudphi_j;
    let tauvdphi = h^ij d_i phi tauv_j;
    let rho = G3_X * (trtau Pi^2 - chi taudd) + 2 Xp G3_phi + G2_X Pi^2 - G2(phi, X) + Xp + V(phi);
    let S_i = G3_X * (-trtau Pi d_i phi - Pi^2 tauv_i + chi d_i phi tauvdphi + Pi taudphi_i)
              - Pi d_i phi * (1 + G2_X + 2 G3_phi);
}
