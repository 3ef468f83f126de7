//! Execution of generated kernels: the interface the macro implements ([`kernel`]), the
//! run-time handle ([`handle`]) and its runs on levels of mesh refinement ([`levels`]), the
//! scalar types ([`real`]), SIMD lanes ([`lanes`]) and the run-time choice of instructions
//! ([`simd`]), the CPU and GPU executors and the switch between them ([`device`]).

pub mod cpu;
pub mod device;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod handle;
pub mod kernel;
pub mod lanes;
pub mod levels;
mod precision;
pub mod real;
pub mod simd;
