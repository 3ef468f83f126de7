//! The choice of kernels for a convolution: [`ConvBackend`], what a layer asks for (and, for
//! [`ConvBackend::Auto`], what the environment variable [`SIMD_ENV`] forces), and `Kernels`,
//! a backend this CPU runs, to which the geometry hands its shift-GEMMs and weight
//! gradients.

use super::geom::{Block, Geom, OutGrad, Shift};
use super::portable;
use crate::error::{NnError, Result};

#[cfg(target_arch = "x86_64")]
use super::{avx2::Avx2, avx512::Avx512, simd};

/// The environment variable that forces the backend [`ConvBackend::Auto`] runs on: `avx512`,
/// `avx2` or `portable` ([`ConvBackend::name`]), as it forces the SIMD path of gr-core's
/// kernels ([`gr_core::SimdPath`], which parses it); unset or empty, `Auto` takes the
/// fastest the CPU supports.
pub use gr_core::simd::SIMD_ENV;

/// Which kernels compute a [`Conv3d`](super::Conv3d).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ConvBackend {
    /// The backend [`SIMD_ENV`] names, or else the fastest the CPU supports (AVX-512, then
    /// AVX2, then portable), detected at run time.
    #[default]
    Auto,
    /// `matrixmultiply` GEMMs: every CPU.
    Portable,
    /// Register-blocked AVX2 + FMA tiles: x86_64 CPUs with AVX2 and FMA.
    Avx2,
    /// Register-blocked AVX-512F tiles: x86_64 CPUs with AVX-512F.
    Avx512,
}

impl From<gr_core::SimdPath> for ConvBackend {
    /// The convolution kernels of a SIMD path.
    fn from(p: gr_core::SimdPath) -> Self {
        match p {
            gr_core::SimdPath::Avx512 => ConvBackend::Avx512,
            gr_core::SimdPath::Avx2 => ConvBackend::Avx2,
            gr_core::SimdPath::Portable => ConvBackend::Portable,
        }
    }
}

impl ConvBackend {
    /// The backend this choice runs on here: itself, or for [`ConvBackend::Auto`] the one
    /// [`SIMD_ENV`] forces or else the fastest the CPU supports (never `Auto`).
    ///
    /// # Errors
    /// [`NnError::BackendUnavailable`] for a backend the CPU does not support (asked for, or
    /// forced by [`SIMD_ENV`]); [`NnError::InvalidParameter`] for `Auto` with an unknown
    /// value of [`SIMD_ENV`].
    pub fn resolve(self) -> Result<ConvBackend> {
        self.kernels().map(Kernels::backend)
    }

    /// The name of the backend, as [`SIMD_ENV`] spells it: `auto`, `portable`, `avx2` or
    /// `avx512`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            ConvBackend::Auto => "auto",
            ConvBackend::Portable => "portable",
            ConvBackend::Avx2 => "avx2",
            ConvBackend::Avx512 => "avx512",
        }
    }

    /// The backend [`SIMD_ENV`] forces on [`ConvBackend::Auto`]: `None` where it is unset or
    /// empty (whether this CPU runs it is for [`ConvBackend::resolve`] to say).
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] for a value that is not `avx512`, `avx2` or `portable`.
    pub fn from_env() -> Result<Option<ConvBackend>> {
        let Some(value) = std::env::var_os(SIMD_ENV) else {
            return Ok(None);
        };
        let value = value.to_string_lossy();
        if value.trim().is_empty() {
            return Ok(None);
        }
        value
            .parse::<gr_core::SimdPath>()
            .map(|p| Some(p.into()))
            .map_err(|e| {
                NnError::invalid(
                    SIMD_ENV,
                    format!("{e} (or unset for the fastest this CPU supports)"),
                )
            })
    }

    /// The kernels of this choice on this CPU.
    ///
    /// # Errors
    /// As [`ConvBackend::resolve`].
    pub(super) fn kernels(self) -> Result<Kernels> {
        match self {
            #[cfg(all(test, target_arch = "x86_64"))]
            ConvBackend::Auto if super::emulated::on() => {
                Ok(Kernels::Emulated(super::emulated::Emulated8))
            }
            ConvBackend::Auto => match ConvBackend::from_env()? {
                Some(forced) => forced.kernels_here(true),
                None => Ok(Kernels::best()),
            },
            _ => self.kernels_here(false),
        }
    }

    /// The kernels of this backend (not `Auto`) on this CPU; `forced` where [`SIMD_ENV`]
    /// asked for it.
    fn kernels_here(self, forced: bool) -> Result<Kernels> {
        let (found, needs) = match self {
            ConvBackend::Auto | ConvBackend::Portable => return Ok(Kernels::Portable),
            ConvBackend::Avx2 => (Kernels::avx2(), gr_core::SimdPath::Avx2.instructions()),
            ConvBackend::Avx512 => (Kernels::avx512(), gr_core::SimdPath::Avx512.instructions()),
        };
        found.ok_or_else(|| NnError::BackendUnavailable {
            backend: self,
            why: format!(
                "{}{}",
                if forced {
                    format!("{SIMD_ENV}={} asks for it, but ", self.name())
                } else {
                    String::new()
                },
                if cfg!(target_arch = "x86_64") {
                    format!("this CPU lacks {needs}")
                } else {
                    format!("it needs an x86_64 CPU with {needs}")
                }
            ),
        })
    }
}

/// A backend that runs on this CPU.
#[derive(Clone, Copy, Debug)]
pub(super) enum Kernels {
    /// [`portable`].
    Portable,
    /// The [`simd`] tiles on AVX2, with the proof that the CPU has AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    Avx2(Avx2),
    /// The [`simd`] tiles on AVX-512, with the proof that the CPU has AVX-512F.
    #[cfg(target_arch = "x86_64")]
    Avx512(Avx512),
    /// Tests only: the AVX-512 tile shapes on emulated 8-lane vectors.
    #[cfg(all(test, target_arch = "x86_64"))]
    Emulated(super::emulated::Emulated8),
}

impl Kernels {
    /// The AVX2 kernels, where the CPU has AVX2 and FMA.
    fn avx2() -> Option<Kernels> {
        #[cfg(target_arch = "x86_64")]
        {
            Avx2::detect().map(Kernels::Avx2)
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            None
        }
    }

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
        Kernels::avx512()
            .or_else(Kernels::avx2)
            .unwrap_or(Kernels::Portable)
    }

    /// The backend these kernels are.
    fn backend(self) -> ConvBackend {
        match self {
            Kernels::Portable => ConvBackend::Portable,
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx2(_) => ConvBackend::Avx2,
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512(_) => ConvBackend::Avx512,
            #[cfg(all(test, target_arch = "x86_64"))]
            Kernels::Emulated(_) => ConvBackend::Avx512,
        }
    }

    /// The shift-GEMM `p` into `blocks`.
    pub(super) fn shift(self, p: &Shift<'_>, blocks: Vec<Block<'_>>) {
        match self {
            Kernels::Portable => portable::shift(p, blocks),
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx2(cpu) => simd::shift(cpu, p, blocks),
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512(cpu) => simd::shift(cpu, p, blocks),
            #[cfg(all(test, target_arch = "x86_64"))]
            Kernels::Emulated(cpu) => simd::shift(cpu, p, blocks),
        }
    }

    /// The gradient of `Σ gout · out` with respect to the weight of the convolution `g` of
    /// input `x`, in weight layout.
    pub(super) fn weight_grad(self, g: &Geom, gout: &OutGrad<'_>, x: &[f64]) -> Vec<f64> {
        match self {
            Kernels::Portable => portable::weight_grad(g, gout.padded(), x),
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx2(cpu) => simd::weight_grad(cpu, g, gout.flat, x),
            #[cfg(target_arch = "x86_64")]
            Kernels::Avx512(cpu) => simd::weight_grad(cpu, g, gout.flat, x),
            #[cfg(all(test, target_arch = "x86_64"))]
            Kernels::Emulated(cpu) => simd::weight_grad(cpu, g, gout.flat, x),
        }
    }
}
