//! Grid data: boxes of named variables, the finite-difference stencils, interpolation
//! between resolutions, and the checks of a state before a kernel reads it.

pub mod boxes;
pub mod interp;
pub mod stencil;
pub mod validate;
