//! Grid data: levels of mesh refinement (patches on index boxes), boxes of named variables, the finite-difference stencils, interpolation
//! between resolutions, and the checks of a state before a kernel reads it.

pub mod amr;
pub mod boxes;
pub mod interp;
pub mod stencil;
pub mod tiles;
pub mod validate;
