//! `gr`: the toolkit in one crate. It re-exports the crates of the workspace, so that a user
//! (and the top-level `tests/` and `benches/`) depends on `gr` alone:
//!
//! - [`constraint!`]: the Einstein-notation DSL, which generates kernels: `gr_core`'s wrapper
//!   of the procedural macro of [`macros`], whose generated code names `gr_core` through
//!   `$crate`, so that a crate depending on `gr` alone can invoke it.
//! - [`core`]: boxes of grid data, file I/O, stencils, executors, the tape, the CCZ4
//!   constraints.
//! - [`nn`]: neural-network layers and optimisers on the same tape.
//! - [`examples`]: programs composed from the pieces (the `gr` command-line tool's commands,
//!   the super-resolution example) and the formulations written outside the core.
//! - [`ndarray`]: the array crate of the public API, at the version it uses.

pub use gr_core as core;
pub use gr_core::constraint;
pub use gr_examples as examples;
pub use gr_macros as macros;
pub use gr_nn as nn;
pub use ndarray;
