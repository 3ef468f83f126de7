//! A crate whose only dependency is `gr` (see `tests/umbrella.rs`), invoking the DSL.

gr::constraint! {
    /// |∇χ|² / χ with the conformal metric, and a parameter with a default.
    pub struct Umbrella;
    order 4;
    fields { chi (conformal_factor), h_ij (symmetric, metric), K }
    params { Lambda = 1 }
    X = h^ij d_i chi d_j chi / chi + tanh(K) - 2 Lambda;
}

/// The kernel's metadata, through the umbrella crate's paths.
pub const INFO: gr::core::KernelInfo = <Umbrella as gr::core::PointKernel>::INFO;
