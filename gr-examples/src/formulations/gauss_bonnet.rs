//! 4∂ST / Einstein–scalar–Gauss–Bonnet gravity (`../shared/reference/EQUATIONS.md` §1.3,
//! GRFolres `FourDerivScalarTensor::compute_M_Ni_and_Mij`, `compute_Omega_munu`,
//! `compute_rho_and_Si`, assembled as `ModifiedGravityConstraints::compute`):
//!
//! ```text
//! L = R/(16πG) + X + g₂(φ) X² − V(φ) + f(φ) 𝒢,        X = −½ ∇_μφ ∇^μφ
//! H = H_GR − 16πG (ρ_φ + ρ_GB),   M_i = M_i^GR − 8πG (S^φ_i + J_i)
//! ```
//!
//! with the intermediates M_ij (evolved-Γ̂ Ricci tensor, as GRFolres), N_i, D_iD_jφ, Ω_ij,
//! Ω_i and C_jki of the reference, χ in their divisions floored at 10⁻⁶; H_GR and M_i^GR are
//! the GR part of [`gr_core::ccz4_constraints!`] (χ not floored), as GRFolres takes them from
//! GRChombo's `constraint_equations`.
//!
//! # Couplings (user functions of the DSL)
//! ```text
//! c(χ)     = 1 / (1 + exp(−factor_GB (χ − cutoff_GB)))       horizon cutoff (BinaryBH4dST)
//! f(φ)     = lambda_GB φ + ½ beta_GB φ²
//! f′(φ, χ) = diff(f(φ), φ) · c(χ)                              = (lambda_GB + beta_GB φ) c(χ)
//! f″(φ, χ) = diff(f′(φ, χ), φ)                                 = beta_GB c(χ)
//! g₂(φ)    = g2,   V(φ) = ½ m² φ²
//! ```
//! `beta_GB = 0` is the shift-symmetric coupling of GRFolres' `BinaryBH4dST` example
//! (f′ = λ/(1 + e^{−σ(χ−χ_c)}), f″ = 0); no derivative of a coupling is written by hand.
//!
//! # Kernels
//! * [`GaussBonnet`]: `Ham`, `Mom1..3`, the modified constraints;
//! * [`GaussBonnetMatter`]: `rho`, `S1..3`, the total ρ = ρ_φ + ρ_GB and S_i = S^φ_i + J_i
//!   of the same formulas (the conformal form);
//! * [`GaussBonnetAdm`]: `rho`, `S1..3` from the physical (ADM) form of the reference, on the
//!   physical metric γ_ij and extrinsic curvature K_ij, with the Ricci tensor written out from
//!   ∂∂γ (no conformal decomposition): the oracle of the conformal form.
//!
//! Parameters of all three, in this order: `G_Newton, lambda_GB, beta_GB, cutoff_GB,
//! factor_GB, g2, m`. In the f64 shaders the cutoff's `exp` is the generator's polyfill (naga
//! 30 has no correct f64 `exp`).

use gr_core::constraint;

/// A Gauss–Bonnet kernel: `$mac! { head }` (a kernel macro and its header, up to and
/// including the parameters) followed by the couplings as user functions, then the
/// statements.
macro_rules! gauss_bonnet_kernel {
    ($($mac:ident)::+! { $($head:tt)* } $($body:tt)*) => {
        $($mac)::+! {
            $($head)*
            fn cutoff(chi) = 1 / (1 + exp(-factor_GB * (chi - cutoff_GB)));
            fn f(phi) = lambda_GB phi + 1/2 beta_GB phi^2;
            fn dfdphi(phi, chi) = diff(f(phi), phi) cutoff(chi);
            fn d2fdphi2(phi, chi) = diff(dfdphi(phi, chi), phi);
            fn g2_coupling(phi) = g2;
            fn V(phi) = 1/2 m^2 phi^2;
            $($body)*
        }
    };
}

/// A kernel of the conformal (CCZ4) form: `$mac! { head }` (the kernel macro and its header,
/// as [`gauss_bonnet_kernel`]), then ρ (`rho`) and S_i (`S_i`) defined, then `outputs`.
macro_rules! conformal_gauss_bonnet {
    ($($mac:ident)::+! { $($head:tt)* } $($outputs:tt)*) => {
        gauss_bonnet_kernel! {
            $($mac)::+! { $($head)* }
            let chir = max(chi, 1e-6);
            let f1 = dfdphi(phi, chi);
            let f2 = d2fdphi2(phi, chi);
            // compute_M_Ni_and_Mij (Ricci of the evolved Γ̂^i).
            let M_ij = ricci(Gamma)_ij + K / (3 chir) (A_ij + 2/3 K h_ij) - h^kl A_ik A_jl / chir;
            let trM = chi h^ij M_ij;
            let N_i = h^jk (d_k A_ij - chris^l_ki A_lj - chris^l_kj A_il - 3 / (2 chir) A_ij d_k chi)
                      - 2/3 d_i K;
            // compute_Omega_munu.
            let DDphi_ij = d_i d_j phi - chris^m_ij d_m phi
                           + 1 / (2 chir) (d_i phi d_j chi + d_i chi d_j phi - h_ij h^kl d_k phi d_l chi);
            let Omega_ij = 4 f1 * (DDphi_ij + Pi / chir * (A_ij + 1/3 h_ij K)) + 4 f2 d_i phi d_j phi;
            let trOmega = chi h^ij Omega_ij;
            let Omegav_i = -4 f2 Pi d_i phi - 4 f1 * (d_i Pi + 1/3 K d_i phi + h^jk A_ij d_k phi);
            // compute_rho_and_Si.
            let C_jki = d_i A_jk - chris^l_ij A_lk - chris^l_ik A_jl
                        + (A_ik d_j chi + A_ij d_k chi) / (2 chir)
                        - h^lm d_m chi / (2 chir) (h_ij A_kl + h_ik A_jl);
            let V_t = -Pi^2 + chi h^ij d_i phi d_j phi;
            let rho_phi = Pi^2 + 1/2 V_t + V(phi) - g2_coupling(phi) V_t * (1/4 V_t + Pi^2);
            let Sphi_i = -Pi d_i phi + g2_coupling(phi) V_t Pi d_i phi;
            // Omega^ij = χ² h^ik h^jl Ω_kl: the DSL raises with the conformal metric h.
            let rho_GB = trOmega trM - 2 chi^2 M_ij Omega^ij;
            let J_i = Omegav_i trM + 2 trOmega * (N_i + 1/3 d_i K)
                      - 2 chi h^jk (M_ij Omegav_k + Omega_ij * (N_k + 1/3 d_k K))
                      + 2 chi Omega^jk (C_jki - C_ikj);
            let rho = rho_phi + rho_GB;
            let S_i = Sphi_i + J_i;
            $($outputs)*
        }
    };
}

conformal_gauss_bonnet! {
    gr_core::ccz4_constraints! {
        /// The 4∂ST / EsGB Hamiltonian and momentum constraints `Ham`, `Mom1..3`: the GR part
        /// of [`gr_core::ccz4_constraints!`] (metric Ricci, χ not floored, as GRFolres takes
        /// it from GRChombo's `constraint_equations`) with H −= 16πG ρ, M_i −= 8πG S_i.
        /// Parameters `G_Newton, lambda_GB, beta_GB, cutoff_GB, factor_GB, g2, m` (module
        /// docs).
        pub struct GaussBonnet;
        ricci metric;
        fields { phi, Pi }
        params {
            G_Newton = 1, lambda_GB = 0.00035, beta_GB = 0, cutoff_GB = 0.1, factor_GB = 100,
            g2 = 2.5, m = 0
        }
        terms { ham { - 16 pi G_Newton rho } mom { - 8 pi G_Newton S_i } }
    }
}

conformal_gauss_bonnet! {
    scalar_tensor_kernel! {
        /// The 4∂ST / EsGB matter terms `rho` = ρ_φ + ρ_GB and `S1..3` = S^φ_i + J_i,
        /// conformal form. Parameters as [`GaussBonnet`] (`G_Newton` unused).
        GaussBonnetMatter,
        params {
            G_Newton = 1, lambda_GB = 0.00035, beta_GB = 0, cutoff_GB = 0.1, factor_GB = 100,
            g2 = 2.5, m = 0
        },
    }
    rho = rho;
    S_i = S_i;
}

gauss_bonnet_kernel! {
    constraint! {
        /// The 4∂ST / EsGB matter terms `rho`, `S1..3` in the physical (ADM) form: fields
        /// the physical metric `gamma_ij`, extrinsic curvature `K_ij`, `phi`, `Pi`, and `chi`
        /// (only as the argument of the couplings' cutoff). Parameters as [`GaussBonnet`]
        /// (`G_Newton` unused).
        pub struct GaussBonnetAdm;
        order 4;
        fields { gamma_ij (symmetric, metric), K_ij (symmetric), phi, Pi, chi }
        params {
            G_Newton = 1, lambda_GB = 0.00035, beta_GB = 0, cutoff_GB = 0.1, factor_GB = 100,
            g2 = 2.5, m = 0
        }
    }
    let f1 = dfdphi(phi, chi);
    let f2 = d2fdphi2(phi, chi);
    // The Ricci tensor of γ: R_ij = ∂_kΓ^k_ij − ∂_jΓ^k_ik + Γ^k_kl Γ^l_ij − Γ^k_jl Γ^l_ik,
    // with ∂_kΓ_lij = dchris_klij and ∂_kγ^lm = dginv^lm_k.
    let dchris_klij = 1/2 (d_k d_i gamma_jl + d_k d_j gamma_il - d_k d_l gamma_ij);
    let dginv^lm_k = -gamma^lp gamma^mq d_k gamma_pq;
    let R_ij = dginv^kl_k chris_lij + gamma^kl dchris_klij
               - dginv^kl_j chris_lik - gamma^kl dchris_jlik
               + chris^k_kl chris^l_ij - chris^k_jl chris^l_ik;
    let trK = gamma^ij K_ij;
    let DK_ijk = d_i K_jk - chris^l_ij K_lk - chris^l_ik K_jl;
    let dtrK_i = dginv^kl_i K_kl + gamma^kl d_i K_kl;
    let M_ij = R_ij + trK K_ij - K_ik K^k_j;
    let trM = gamma^ij M_ij;
    let N_i = gamma^jk DK_kij - dtrK_i;
    let DDphi_ij = d_i d_j phi - chris^k_ij d_k phi;
    let Omega_ij = 4 f1 * (DDphi_ij + Pi K_ij) + 4 f2 d_i phi d_j phi;
    let trOmega = gamma^ij Omega_ij;
    let Omegav_i = -4 f2 Pi d_i phi - 4 f1 * (d_i Pi + K_i^j d_j phi);
    // D_iA_jk − D_jA_ik with A_jk = K_jk − γ_jk K/3 (D γ = 0).
    let DA_ijk = DK_ijk - DK_jik - 1/3 (gamma_jk dtrK_i - gamma_ik dtrK_j);
    let V_t = -Pi^2 + gamma^ij d_i phi d_j phi;
    let rho_phi = Pi^2 + 1/2 V_t + V(phi) - g2_coupling(phi) V_t * (1/4 V_t + Pi^2);
    let Sphi_i = -Pi d_i phi + g2_coupling(phi) V_t Pi d_i phi;
    let rho_GB = trOmega trM - 2 M_ij Omega^ij;
    let J_i = Omegav_i trM + 2 trOmega * (N_i + 1/3 dtrK_i) - 2 M_ij Omegav^j
              - 2 Omega_ij * (N^j + 1/3 dtrK^j) + 2 Omega^jk DA_ijk;
    rho = rho_phi + rho_GB;
    S_i = Sphi_i + J_i;
}
