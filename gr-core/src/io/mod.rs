//! Files: GRTL box files and NumPy `.npy` arrays.

pub mod grtl;
pub mod npy;
