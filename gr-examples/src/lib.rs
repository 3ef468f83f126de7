//! `gr-examples`: programs composed from the `gr` toolkit.
//!
//! * [`scalar_field`]: a second formulation written outside `gr-core` with the DSL: the
//!   energy and momentum densities of a minimally coupled scalar field and the CCZ4
//!   constraints with that matter;
//! * [`sr`]: the super-resolution training example (so far its plots, [`sr::plot`]);
//! * [`formulations`]: modified gravity written the same way, with the theories' couplings
//!   as DSL user functions and their derivatives by `diff`: 4∂ST / Einstein–scalar–Gauss–Bonnet
//!   and cubic Horndeski;
//! * [`evolve`]: `gr evolve`, GRTeclyn's BinaryBH example on one level from its parameter
//!   files;
//! * [`cli`]: the `gr` command-line tool (`gr constraints`, `gr generate`, `gr demo`); the
//!   binary `src/bin/gr.rs` only calls [`cli::main`].

#![warn(missing_docs)]

pub mod cli;
pub mod evolve;
pub mod formulations;
pub mod sr;

pub use formulations::scalar_field;
