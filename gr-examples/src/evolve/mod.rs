//! `gr evolve`: GRTeclyn's BinaryBH example run by `gr` on one level, from its own parameter
//! files ([`config`]), with its outputs ([`mod@run`]); and [`improve`], the example of
//! differentiating through an evolution (initial data whose constraint violation after a
//! short evolution is lower); [`refine`], a coarse state interpolated onto a grid twice as
//! fine, for comparing evolutions of super-resolved data with a fine run.

pub mod config;
pub mod improve;
pub mod refine;
pub mod run;

use std::path::PathBuf;

use gr_core::GrError;

pub use config::EvolveConfig;
pub use run::{run, Norms, Start, Summary, NORMS_CSV, NORMS_PNG};

/// Errors of `gr evolve`.
#[derive(Debug, thiserror::Error)]
pub enum EvolveError {
    /// From the grid, kernels or files.
    #[error(transparent)]
    Core(#[from] GrError),
    /// A step failed (a NaN, named by the cause); `checkpoint` is the newest one kept.
    #[error("the evolution failed{}", checkpoint.as_ref().map(|p| format!(" (the last checkpoint, {}, is kept)", p.display())).unwrap_or_default())]
    Step {
        /// Why (the step, time, box, cell and variable of a NaN).
        #[source]
        source: GrError,
        /// The newest checkpoint written before.
        checkpoint: Option<PathBuf>,
    },
    /// The state to start from cannot be read.
    #[error("cannot start from {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: GrError,
    },
    /// An output cannot be written.
    #[error("cannot write {}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: GrError,
    },
    /// A folder that cannot be created.
    #[error("{}: {source}", path.display())]
    Io {
        /// The folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// No state to start from (the message says what is missing).
    #[error("{0}")]
    Start(String),
    /// The plot of the norms.
    #[error(transparent)]
    Plot(#[from] crate::sr::plot::PlotError),
    /// The report could not be written.
    #[error("cannot write the report")]
    Report(#[source] std::io::Error),
}
