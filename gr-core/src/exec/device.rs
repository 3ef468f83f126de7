//! Where a kernel runs: one switch, [`Device`], for every entry point that evaluates a
//! generated kernel (the constraints of [`ccz4`](crate::ccz4), the [`loss`](crate::loss) and
//! [`Tape::constraint_on`](crate::tape::Tape::constraint_on)).
//!
//! - [`Device::Cpu`] (the default): the CPU executor [`cpu`], in `f64`.
//! - [`Device::Gpu`]: the wgpu executor (`gr_core::gpu`, cargo feature `gpu`), running the
//!   kernel's generated WGSL shaders in the [`Precision`] of its [`GpuOptions`] (`f64` by
//!   default). The GPU is opened once per process (`GpuContext::global`) on the first use.
//!
//! There is never a silent fallback: without an adapter, without `f64` on it when `f64` was
//! asked for, or in a build without the `gpu` feature, the GPU device gives a
//! [`Gpu` error](crate::GrError::Gpu) that says what is missing and how to get it.
//!
//! ```no_run
//! use gr_core::ccz4::Ccz4Metric;
//! use gr_core::{Device, Precision};
//! # fn f(boxes: &gr_core::Boxes) -> gr_core::Result<()> {
//! let gpu = Device::gpu(Precision::F64);
//! println!("{}", gpu.open()?); // the adapter: name, backend, device type, f64
//! let c = gpu.forward::<Ccz4Metric>(boxes, 1.0 / 16.0, &[0.0])?;
//! # let _ = c; Ok(()) }
//! ```

use std::fmt;

use ndarray::{Array5, ArrayView5};

use crate::boxes::Boxes;
use crate::cpu;
#[cfg(not(feature = "gpu"))]
use crate::error::GrError;
use crate::error::Result;
pub use crate::exec::precision::{GpuOptions, Precision};
#[cfg(feature = "gpu")]
use crate::gpu::GpuContext;
use crate::kernel::PointKernel;

/// Where a kernel runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Device {
    /// The CPU executor ([`cpu`]), `f64`.
    #[default]
    Cpu,
    /// The wgpu executor (cargo feature `gpu`).
    Gpu(GpuOptions),
}

impl Device {
    /// The GPU in `precision`.
    #[must_use]
    pub const fn gpu(precision: Precision) -> Self {
        Device::Gpu(GpuOptions { precision })
    }

    /// Opens the device (for the GPU: the process-wide context, created on the first call)
    /// and checks that it can run in the requested precision; returns a one-line
    /// description (for the CPU: the SIMD path and the threads; for the GPU: the adapter's
    /// name, backend, device type and `f64` support).
    ///
    /// # Errors
    /// [`Simd` error](crate::GrError::Simd) for the CPU if `GR_SIMD` names a path this CPU lacks;
    /// [`Gpu` error](crate::GrError::Gpu): no adapter, no `f64` when `f64` was asked for,
    /// or a build without the `gpu` feature.
    pub fn open(self) -> Result<String> {
        match self {
            Device::Cpu => Ok(format!(
                "cpu (f64, {}, {} threads)",
                crate::simd::Simd::current()?.path(),
                rayon::current_num_threads()
            )),
            Device::Gpu(o) => {
                let ctx = GpuContext::global()?;
                ctx.check_precision(o.precision)?;
                Ok(format!("gpu ({}): {}", o.precision, ctx.adapter()))
            }
        }
    }

    /// Evaluates the kernel `K` on the interior of every box: [`cpu::forward`] on this
    /// device, with the same arguments, result and errors.
    ///
    /// # Errors
    /// As [`cpu::forward`], and for the GPU a [`Gpu` error](crate::GrError::Gpu) (see
    /// [`Device::open`]; a kernel without shaders of the precision; a device failure).
    pub fn forward<K: PointKernel>(
        self,
        boxes: &Boxes,
        dx: f64,
        params: &[f64],
    ) -> Result<Array5<f64>> {
        match self {
            Device::Cpu => cpu::forward::<K>(boxes, dx, params),
            Device::Gpu(o) => GpuContext::global()?.forward::<K>(boxes, dx, params, o.precision),
        }
    }

    /// Reverse mode of [`Device::forward`]: [`cpu::adjoint`] on this device, with the same
    /// arguments, result and errors.
    ///
    /// # Errors
    /// As [`cpu::adjoint`], and for the GPU as [`Device::forward`].
    pub fn adjoint<K: PointKernel>(
        self,
        boxes: &Boxes,
        dx: f64,
        params: &[f64],
        out_bar: ArrayView5<f64>,
    ) -> Result<Array5<f64>> {
        match self {
            Device::Cpu => cpu::adjoint::<K>(boxes, dx, params, out_bar),
            Device::Gpu(o) => {
                GpuContext::global()?.adjoint::<K>(boxes, dx, params, out_bar, o.precision)
            }
        }
    }
}

impl fmt::Display for Device {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Device::Cpu => f.write_str("cpu"),
            Device::Gpu(o) => write!(f, "gpu ({})", o.precision),
        }
    }
}

/// The GPU executor of a build without the `gpu` feature: it cannot be created, so every
/// GPU call fails with the error of [`GpuContext::global`].
#[cfg(not(feature = "gpu"))]
enum GpuContext {}

// The methods mirror the signatures of `gpu::GpuContext`, type parameters included.
#[cfg(not(feature = "gpu"))]
#[allow(clippy::extra_unused_type_parameters)]
impl GpuContext {
    fn global() -> Result<&'static Self> {
        Err(GrError::Gpu {
            problem: "this build of gr-core has no GPU executor (cargo feature `gpu` is off)"
                .into(),
            fix: "rebuild with the feature on (`cargo build --features gpu`, or gr-examples' \
                  default features), or use the CPU (--device cpu)"
                .into(),
        })
    }

    fn check_precision(&self, _: crate::Precision) -> Result<()> {
        match *self {}
    }

    fn adapter(&self) -> &str {
        match *self {}
    }

    fn forward<K: PointKernel>(
        &self,
        _: &Boxes,
        _: f64,
        _: &[f64],
        _: Precision,
    ) -> Result<Array5<f64>> {
        match *self {}
    }

    fn adjoint<K: PointKernel>(
        &self,
        _: &Boxes,
        _: f64,
        _: &[f64],
        _: ArrayView5<f64>,
        _: Precision,
    ) -> Result<Array5<f64>> {
        match *self {}
    }
}
