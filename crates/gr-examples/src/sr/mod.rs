//! The super-resolution (SR) training example.

pub mod plot;
