//! The wgpu executor (cargo feature `gpu`): runs a kernel's generated WGSL shaders
//! ([`KernelInfo::wgsl_f64`](crate::KernelInfo::wgsl_f64) / `wgsl_f32`) on a GPU, forward and
//! adjoint, with the results of the CPU executor ([`cpu`](crate::cpu)): `f64` to a few ulps,
//! `f32` to its precision. Users normally go through [`Device`](crate::Device).
//!
//! **Set-up.** [`GpuContext::new`] enumerates the adapters of the backends in
//! `WGPU_BACKEND` (default: every backend built in; this build has Vulkan), keeps those whose
//! name contains `WGPU_ADAPTER_NAME` if that is set, and takes the best one: a discrete GPU
//! before an integrated, virtual or CPU one, with `SHADER_F64` before without. It requests
//! `SHADER_F64` when the adapter has it, the default limits otherwise, except the storage
//! binding and buffer sizes, which are raised to the adapter's. [`GpuContext::global`] is the
//! one context of the process that [`Device::Gpu`](crate::Device::Gpu) uses; compute
//! pipelines are compiled once per kernel and precision and cached in the context.
//!
//! **Buffers.** The shaders' binding layout is documented in `gr-macros` (`emit_wgsl`): six
//! storage buffers at most, within wgpu's default limit of 8. A whole batch of boxes goes into
//! one buffer, holding only the kernel's inputs (in
//! [`KernelInfo::inputs`](crate::KernelInfo::inputs) order) in the shader's precision. When a buffer would exceed the adapter's binding size, the batch is
//! split: first into groups of boxes, dispatched one after the other, and if a single box is
//! too large, each box is cut into cubic *tiles* of `t³` interior points with their ghost
//! layers (tile `j` along an axis starts at interior point `min(j·t, N − 2g − t)`, so the
//! last tile may overlap the one before). The forward pass keeps each interior point from the
//! tile that owns it; the adjoint gives each tile the output cotangents of the points it owns
//! (zero elsewhere) and adds the gradients of the tiles into the boxes' gradient.
//!
//! **Errors** are [`GrError::Gpu`]: every device operation runs inside wgpu error scopes, so a
//! validation error or an out-of-memory condition becomes an error, never a panic.

mod context;
mod dispatch;
mod job;

pub use context::{AdapterReport, GpuContext};

use crate::error::GrError;

/// The fix of an error that only a bug of the executor can cause.
const REPORT_BUG: &str = "this is a bug of the gr GPU executor: please report it with the \
     adapter line; the CPU (--device cpu) computes the same";

/// A [`GrError::Gpu`] of `problem` and its `fix`.
fn gpu_error(problem: impl Into<String>, fix: impl Into<String>) -> GrError {
    GrError::Gpu {
        problem: problem.into(),
        fix: fix.into(),
    }
}
