//! Physics written with the DSL or for it: the CCZ4 constraints and initial data.

pub mod ccz4;
pub mod ccz4_rhs;
pub mod initial_data;
