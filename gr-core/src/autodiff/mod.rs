//! Reverse-mode differentiation: the tape of array operations and the constraint loss.

pub mod loss;
pub mod tape;
