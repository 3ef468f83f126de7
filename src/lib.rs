//! `gr`: the umbrella crate of the toolkit. It re-exports the crates of the workspace so that
//! the top-level `tests/` and `benches/` (and users) can reach everything through one name.
//!
//! - [`macros`]: the Einstein-notation DSL (`constraint!`), which generates kernels.
//! - [`core`]: boxes of grid data, GRTL I/O, stencils, executors, the CCZ4 constraints.
//! - [`examples`]: programs composed from the pieces (the `gr` command-line tool).

pub use gr_core as core;
pub use gr_examples as examples;
pub use gr_macros as macros;
