//! The super-resolution (SR) example: "Super-Resolution without High-Resolution Labels for
//! Black Hole Simulations", end to end, on data it makes itself or on simulation output.
//!
//! Coarse boxes of a black-hole spacetime ([`data`], or of a level of a GRTeclyn plotfile or
//! Chombo HDF5 file: its restriction or the coarser level, [`levels`]) are interpolated to a
//! finer grid, a 3-D CNN predicts a correction ([`model`]), and the network is trained
//! ([`train`]) to minimise the Hamiltonian and momentum constraint violation `L_GR` of the
//! corrected data ([`physics`]: vacuum CCZ4, or a formulation with a scalar field on
//! [`scalar_cloud`] data), with no high-resolution labels (an optional L1 warm start uses a
//! few). [`eval`] prints the paper's table of normalised `L_GR` per mass change or file, with
//! and without test-time constraint projection; [`plot`] draws the training curves and slices
//! of `H`. [`config`] is the TOML file that drives a run (`gr sr train --config FILE.toml`).

pub mod config;
pub mod data;
pub mod eval;
pub mod features;
pub mod levels;
pub mod model;
pub mod physics;
pub mod plot;
pub mod scalar_cloud;
pub mod train;

use std::path::PathBuf;

/// Errors of the SR example.
#[derive(Debug, thiserror::Error)]
pub enum SrError {
    /// From the grid, loss or interpolation code.
    #[error(transparent)]
    Core(#[from] gr_core::GrError),
    /// From the network layers or optimisers.
    #[error(transparent)]
    Nn(#[from] gr_nn::NnError),
    /// From a plot.
    #[error(transparent)]
    Plot(#[from] plot::PlotError),
    /// A bad configuration value (the message names the key).
    #[error("configuration: {0}")]
    Config(String),
    /// A file that cannot be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Simulation output (a plotfile or an HDF5 file) that cannot be read.
    #[error("cannot read {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The reader's error (it names the level, box and variable where known).
        #[source]
        source: gr_core::GrError,
    },
    /// A level of a file that cannot give the data asked for.
    #[error("{}, level {level}: {why}", path.display())]
    Level {
        /// The file.
        path: PathBuf,
        /// The level.
        level: usize,
        /// What is wrong.
        why: String,
    },
    /// A level of a file that holds no box of the size asked for (or only excised ones).
    #[error("{}, level {level}: {why}", path.display())]
    NoBoxes {
        /// The file.
        path: PathBuf,
        /// The level.
        level: usize,
        /// The box size and counts.
        why: String,
    },
    /// A checkpoint that cannot be used.
    #[error("checkpoint {}: {why}", path.display())]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
}

/// The result type of the SR example.
pub type Result<T> = std::result::Result<T, SrError>;
