//! `gr`: the toolkit in one crate. It re-exports the crates of the workspace, so that a user
//! (and the top-level `tests/` and `benches/`) depends on `gr` alone:
//!
//! - [`macros`]: the Einstein-notation DSL, which generates kernels; its `constraint!` is
//!   invoked through [`constraint!`](crate::core::constraint) (re-exported here).
//! - [`core`]: boxes of grid data, file I/O, stencils, executors, the tape, the CCZ4
//!   constraints.
//! - [`nn`]: neural-network layers and optimisers on the same tape.
//! - [`examples`]: programs composed from the pieces (the `gr` command-line tool's commands,
//!   the super-resolution example) and the formulations written outside the core.
//! - [`ndarray`]: the array crate of the public API, at the version it uses.

pub use gr_core as core;
pub use gr_examples as examples;
pub use gr_macros as macros;
pub use gr_nn as nn;
pub use ndarray;
