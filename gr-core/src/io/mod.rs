//! Files: GRTL box files, AMReX plotfiles and NumPy `.npy` arrays.

pub mod grtl;
pub mod npy;
pub mod plotfile;
