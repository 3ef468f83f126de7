//! The choice of kernels for a convolution: [`ConvBackend`], what a layer asks for, and
//! `Kernels`, a backend this CPU runs, to which the geometry hands its shift-GEMMs and
//! weight gradients.

use super::geom::{Block, Geom, OutGrad, Shift};
use super::portable;
use crate::error::{NnError, Result};

#[cfg(target_arch = "x86_64")]
use super::avx512::{self, Avx512};

/// Which kernels compute a [`Conv3d`](super::Conv3d).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ConvBackend {
    /// The fastest backend the CPU supports, detected at run time.
    #[default]
    Auto,
    /// `matrixmultiply` GEMMs: every CPU.
    Portable,
    /// Register-blocked AVX-512F tiles: x86_64 CPUs with AVX-512F.
    Avx512,
}

impl ConvBackend {
    /// The backend this choice runs on here: itself, or for [`ConvBackend::Auto`] the
    /// fastest the CPU supports (never `Auto`).
    ///
    /// # Errors
    /// [`NnError::BackendUnavailable`] for a backend the CPU does not support.
    pub fn resolve(self) -> Result<ConvBackend> {
        self.kernels().map(Kernels::backend)
    }

    /// The kernels of this choice on this CPU.
    ///
    /// # Errors
    /// [`NnError::BackendUnavailable`] for a backend the CPU does not support.
    pub(super) fn kernels(self) -> Result<Kernels> {
        match self {
            ConvBackend::Portable => Ok(Kernels::Portable),
            ConvBackend::Auto => Ok(Kernels::best()),
            ConvBackend::Avx512 => Kernels::avx512().ok_or(NnError::BackendUnavailable {
                backend: self,
                why: if cfg!(target_arch = "x86_64") {
                    "this CPU lacks AVX-512F"
                } else {
                    "it needs an x86_64 CPU with AVX-512F"
                },
            }),
        }
    }
}

/// A backend that runs on this CPU.
#[derive(Clone, Copy, Debug)]
pub(super) enum Kernels {
    /// [`portable`].
    Portable,
    /// [`avx512`], with the proof that the CPU has AVX-512F.
    #[cfg(target_arch = "x86_64")]
    Avx512(Avx512),
}

impl Kernels {
    /// The AVX-512 kernels, where the CPU has AVX-512F.
    fn avx512() -> Option<Kernels> {
        #[cfg(target_arch = "x86_64")]
        {
            Avx512::detect().map(Kernels::Avx512)
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            None
        }
    }

    /// The fastest kernels the CPU supports.
    fn best() -> Kernels {
        Kernels::avx512().unwrap_or(Kernels::Portable)
    }

    /// The backend these kernels are.
    fn backend(self) -> ConvBackend {
        match self {
            Kernels::Portable => ConvBackend::Portable,
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512(_) => ConvBackend::Avx512,
        }
    }

    /// The shift-GEMM `p` into `blocks`.
    pub(super) fn shift(self, p: &Shift<'_>, blocks: Vec<Block<'_>>) {
        match self {
            Kernels::Portable => portable::shift(p, blocks),
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512(cpu) => avx512::shift(cpu, p, blocks),
        }
    }

    /// The gradient of `Σ gout · out` with respect to the weight of the convolution `g` of
    /// input `x`, in weight layout.
    pub(super) fn weight_grad(self, g: &Geom, gout: &OutGrad<'_>, x: &[f64]) -> Vec<f64> {
        match self {
            Kernels::Portable => portable::weight_grad(g, gout.padded(), x),
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512(cpu) => avx512::weight_grad(cpu, g, gout.flat, x),
        }
    }
}
