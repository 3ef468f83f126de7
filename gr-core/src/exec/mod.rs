//! Execution of generated kernels: the interface the macro implements ([`kernel`]), the
//! run-time handle ([`handle`]), SIMD lanes ([`real`]), the CPU and GPU executors and the
//! switch between them ([`device`]).

pub mod cpu;
pub mod device;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod handle;
pub mod kernel;
mod precision;
pub mod real;
