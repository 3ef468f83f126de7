//! `gr-core`: grid data, I/O, stencils, executors and the CCZ4 constraints of the `gr`
//! toolkit.

#![deny(unsafe_op_in_unsafe_fn)]

/// Compiles tensor equations in Einstein notation into a type implementing
/// [`PointKernel`]: the DSL of `gr-macros` (see its documentation for the grammar).
///
/// This wrapper passes the path of this crate to the procedural macro, so that the generated
/// code compiles wherever the macro is reachable, e.g. as `gr::constraint!` in a crate that
/// depends on `gr` alone.
#[macro_export]
macro_rules! constraint {
    ($($t:tt)*) => {
        $crate::__private::constraint! { crate = $crate; $($t)* }
    };
}

/// What the expansion of [`constraint!`] refers to; not a public API.
#[doc(hidden)]
pub mod __private {
    pub use gr_macros::constraint;
}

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
