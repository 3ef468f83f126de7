//! Files: GRTL box files, AMReX plotfiles, NumPy `.npy` arrays, AMReX ParmParse parameter
//! files (and their TOML form) and (feature `hdf5`) Chombo HDF5 files.

#[cfg(feature = "hdf5")]
pub mod chombo;
pub mod grtl;
pub mod npy;
pub mod parmparse;
pub mod plotfile;
