//! `gr-core`: grid data, I/O, stencils, executors and the CCZ4 constraints of the `gr`
//! toolkit.

#![deny(unsafe_op_in_unsafe_fn)]

// The `constraint!` macro refers to this crate as `::gr_core`, also from inside it.
extern crate self as gr_core;

pub mod kernel;
pub mod real;

pub use kernel::{D1Slot, D2Slot, KernelInfo, PointKernel, StencilOrder, WgslShaders};
pub mod handle;
pub use handle::{Call, Kernel, Params};
/// The array crate of the public API ([`Boxes::data`] is an [`ndarray::Array5`]), at the
/// version `gr-core` uses.
pub use ndarray;
pub use real::{Lanes, Real, LANES};
pub mod error;
pub use error::{GrError, Result};
pub mod boxes;
pub use boxes::{Boxes, CCZ4_VARS};
pub mod grtl;
pub mod npy;
pub mod validate;
pub use validate::{check_constraint_inputs, check_finite};
pub mod stencil;
pub use stencil::Stencil;
pub mod cpu;
pub mod device;
mod precision;
pub use device::{Device, GpuOptions, Precision};
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod initial_data;
pub use initial_data::{Ccz4Point, Gauge, InitialData, MetricInitialData, Spacetime};

pub mod ccz4;
pub mod loss;
pub mod tape;
pub use tape::{CustomBackward, Gradients, Tape, Var};
pub mod interp;
pub mod rng;
pub use interp::Interp;
