//! Files: GRTL box files, NumPy `.npy` arrays and (feature `hdf5`) Chombo HDF5 files.

#[cfg(feature = "hdf5")]
pub mod chombo;
pub mod grtl;
pub mod npy;
