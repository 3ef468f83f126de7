//! The `gr` command-line tool: argument parsing (clap) and the subcommands as library
//! functions, so that they can be tested without a process.
//!
//! * `gr constraints INPUT ...` ([`constraints`]): the CCZ4 Hamiltonian and momentum
//!   constraints of a GRTL box file (with `--dx`), an AMReX plotfile or a Chombo HDF5 file
//!   (every level, or `--level L`), with a summary table and optionally the values as a
//!   `.npy` file (box files) or a plotfile or HDF5 file (levels);
//! * `gr loss INPUT.dat --dx DX ...` ([`loss`]): the constraint loss mean(H²) + mean(M_i²) per
//!   box and of all boxes together, and optionally its gradient with respect to the input as a
//!   `.npy` file;
//! * `gr generate schwarzschild -o OUT.dat ...` ([`generate`]): a GRTL file of a Schwarzschild
//!   black hole in Kerr–Schild coordinates;
//! * `gr demo` ([`demo`]): both of the above in one go;
//! * `gr convert IN OUT` ([`convert`]): between GRTL box files, AMReX plotfiles and Chombo
//!   HDF5 files;
//! * `gr rhs INPUT.dat --dx DX ...` ([`rhs`]): the CCZ4 or BSSN right-hand side (the time
//!   derivatives of the 25 variables, GRTeclyn's equations) at every interior point, as a
//!   `.npy` file;
//! * `gr evolve PARAMS` ([`evolve`]): GRTeclyn's BinaryBH evolution on one level from its
//!   parameter file, with plotfiles, checkpoints and the constraint norms;
//! * `gr interpolate INPUT.dat --factor F -o OUT.npy ...` ([`interpolate`]): the boxes of a
//!   GRTL file on a grid 2 or 4 times finer (PyInterpX's least-squares stencils or 4-point
//!   Lagrange), as a `.npy` file.
//!
//! [`main`] is the whole program: it parses the arguments (usage errors exit with code 2, as
//! clap does; `--help` and `--version` exit with 0), runs the subcommand, and prints any
//! error with its chain of causes to stderr as `error: ...`, exiting with code 1.

pub mod constraints;
pub mod convert;
pub mod demo;
pub mod evolve;
pub mod files;
pub mod generate;
pub mod interpolate;
pub mod loss;
pub mod rhs;
pub mod sr;

use std::error::Error as StdError;
use std::io::{self, Write};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use gr_core::parallel::Comm;
use gr_core::GrError;

/// The exit code of a failed command (usage errors exit with clap's code 2).
pub const EXIT_FAILURE: u8 = 1;

/// Exit code of a usage error (clap's).
pub const EXIT_USAGE: u8 = 2;

/// `gr`: numerical-relativity constraint diagnostics of the gr toolkit.
///
/// Computes the CCZ4 Hamiltonian constraint H and momentum constraints M_i (GRChombo's
/// formulas, 4th-order centred finite differences, 2 ghost points per face) of states stored
/// as GRTL box files, and generates analytic black-hole states to try it on. Start with
/// `gr demo`.
#[derive(Debug, Parser)]
#[command(name = "gr", version, propagate_version = true)]
#[command(after_long_help = constraints::OUTPUT_HELP)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands of `gr`.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Compute the CCZ4 constraints H, M1, M2, M3 of a GRTL box file.
    ///
    /// Reads INPUT (raw little-endian float64, cubic boxes of --box-size^3 points with the 25
    /// CCZ4 variables per point, GRChombo order), checks that every value is finite, chi > 0
    /// and the conformal metric is positive definite, evaluates H and M_i on the interior
    /// points of every box, and prints per box the rms and the max |.| of each. Threads:
    /// RAYON_NUM_THREADS (default: all cores).
    #[command(after_long_help = constraints::OUTPUT_HELP)]
    Constraints(constraints::ConstraintsArgs),
    /// Compute the constraint loss L = mean(H^2) + mean(M_i^2) of a GRTL box file.
    ///
    /// Reads and checks INPUT as `gr constraints` does, and prints the loss of every box and
    /// the total: the loss of all boxes together (the means over all interior points of all
    /// boxes). With --grad-out, also writes dL/d(input) of the total, computed by the
    /// generated adjoint of the constraint kernel, as a .npy file of shape
    /// (boxes, N, N, N, 25), axes (box, x, y, z, variable).
    #[command(after_long_help = loss::OUTPUT_HELP)]
    Loss(loss::LossArgs),
    /// Compute the CCZ4 (or BSSN) right-hand side of a GRTL box file.
    ///
    /// Reads and checks INPUT as `gr constraints` does, and evaluates GRTeclyn's evolution
    /// equations with the moving-puncture gauge, advection and Kreiss-Oliger dissipation at
    /// the interior points of every box (3 ghost points per face); prints per variable the
    /// max |rhs| and the rms, and writes the values with -o.
    #[command(after_long_help = rhs::OUTPUT_HELP)]
    Rhs(rhs::RhsArgs),
    /// Generate analytic initial data as a GRTL box file.
    #[command(subcommand)]
    Generate(generate::GenerateCommand),
    /// Generate a Schwarzschild black hole and compute its constraints (the quick tour).
    ///
    /// Writes DIR/schwarzschild.dat (as `gr generate schwarzschild` with its defaults), then
    /// runs `gr constraints` on it with the metric Ricci tensor, writing
    /// DIR/schwarzschild_constraints.npy and printing the summary. The Kerr–Schild data solve
    /// the constraints exactly, so what is printed is the finite-difference truncation error.
    #[command(after_long_help = constraints::OUTPUT_HELP)]
    Demo(demo::DemoArgs),
    /// Evolve GRTeclyn's BinaryBH example on one level from its parameter file.
    ///
    /// Reads PARAMS (a GRTeclyn parameter file, or TOML), makes the Bowen-York binary initial
    /// data (or starts from --from PLOTFILE, or --resume), and takes RK4 steps of GRTeclyn's
    /// CCZ4 (or BSSN) equations with its boundary conditions until stop_time or max_steps,
    /// writing plotfiles, checkpoints and the constraint norms where GRTeclyn would.
    #[command(after_long_help = evolve::OUTPUT_HELP)]
    Evolve(evolve::EvolveArgs),
    /// Interpolate the boxes of a GRTL box file onto a grid 2 or 4 times finer.
    ///
    /// Reads INPUT (any real data: no CCZ4 validity checks, only finiteness), interpolates
    /// every box and variable with PyInterpX's 6-point least-squares stencils (exact or
    /// PyInterpX's float32 weights) or 4-point Lagrange, and writes a .npy file of shape
    /// (boxes, n, n, n, 25), n = F*(N-5), axes (box, x, y, z, variable).
    #[command(after_long_help = interpolate::OUTPUT_HELP)]
    Interpolate(interpolate::InterpolateArgs),
    /// Convert between GRTL box files (.dat), AMReX plotfiles and Chombo HDF5 files.
    Convert(convert::ConvertArgs),
    /// Super-resolution: train a CNN to correct interpolated data with the constraint loss
    /// (no high-resolution labels), evaluate it, apply it.
    #[command(subcommand)]
    Sr(sr::SrCommand),
}

/// Errors of the `gr` subcommands; each says what was being done, the cause is its source.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// The input file could not be read as a GRTL box file.
    #[error("cannot read the GRTL box file {path}")]
    Read {
        /// The input file.
        path: PathBuf,
        /// Why.
        #[source]
        source: GrError,
    },
    /// The input data are not a CCZ4 state (non-finite values, χ ≤ 0, h_ij not positive
    /// definite).
    #[error("{path} is not a valid CCZ4 state")]
    InvalidState {
        /// The input file.
        path: PathBuf,
        /// What is wrong.
        #[source]
        source: GrError,
    },
    /// The constraint kernel failed (bad parameters or shapes).
    #[error("cannot compute the constraints of {path}")]
    Compute {
        /// The input file.
        path: PathBuf,
        /// Why.
        #[source]
        source: GrError,
    },
    /// The right-hand-side kernel failed (bad parameters or shapes).
    #[error("cannot compute the right-hand side of {path}")]
    Rhs {
        /// The input file.
        path: PathBuf,
        /// Why.
        #[source]
        source: GrError,
    },
    /// Initial data could not be generated.
    #[error("cannot generate the {what}")]
    Generate {
        /// What was being generated.
        what: String,
        /// Why.
        #[source]
        source: GrError,
    },
    /// The input could not be interpolated (bad factor or box size, non-finite data).
    #[error("cannot interpolate {path}")]
    Interpolate {
        /// The input file.
        path: PathBuf,
        /// Why.
        #[source]
        source: GrError,
    },
    /// An output file could not be written.
    #[error("cannot write {path}")]
    Write {
        /// The output file.
        path: PathBuf,
        /// Why.
        #[source]
        source: GrError,
    },
    /// An output folder could not be created.
    #[error("cannot create the folder {path}")]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// Why.
        #[source]
        source: io::Error,
    },
    /// The report could not be written to standard output.
    #[error("cannot write the report to standard output")]
    Report(#[source] io::Error),
    /// A missing or inconsistent argument that clap cannot check by itself (exit code 2, as
    /// clap's own usage errors).
    #[error("{0}")]
    Usage(String),
    /// The super-resolution example failed.
    #[error("super-resolution: {0}")]
    Sr(#[from] crate::sr::SrError),
    /// `gr evolve` failed (boxed: the error is large).
    #[error("gr evolve: {0}")]
    Evolve(#[source] Box<crate::evolve::EvolveError>),
}

impl From<crate::evolve::EvolveError> for CliError {
    fn from(e: crate::evolve::EvolveError) -> Self {
        CliError::Evolve(Box::new(e))
    }
}

/// Result of the `gr` subcommands.
pub type Result<T, E = CliError> = std::result::Result<T, E>;

impl Command {
    /// The name of the subcommand, as typed.
    fn name(&self) -> &'static str {
        match self {
            Command::Constraints(_) => "constraints",
            Command::Loss(_) => "loss",
            Command::Rhs(_) => "rhs",
            Command::Evolve(_) => "evolve",
            Command::Generate(_) => "generate",
            Command::Demo(_) => "demo",
            Command::Interpolate(_) => "interpolate",
            Command::Convert(_) => "convert",
            Command::Sr(_) => "sr",
        }
    }

    /// Whether the subcommand splits its work over the ranks of an MPI job.
    fn runs_on_ranks(&self) -> bool {
        matches!(
            self,
            Command::Sr(_) | Command::Evolve(_) | Command::Constraints(_) | Command::Loss(_)
        )
    }
}

/// Runs a parsed command line on the ranks of `comm`, writing the report to `out` (rank 0's
/// is the one to show).
///
/// # Errors
/// The [`CliError`] of the subcommand; [`CliError::Usage`] for a subcommand that does not
/// run on several ranks when `comm` has several.
pub fn run(cli: &Cli, comm: &Comm, out: &mut dyn Write) -> Result<()> {
    if comm.is_parallel() && !cli.command.runs_on_ranks() {
        return Err(CliError::Usage(format!(
            "`gr {}` runs on one rank here, not on the {} of this MPI job (on several ranks: gr sr \
             train|eval|apply, gr evolve, gr constraints, gr loss): run it without mpirun",
            cli.command.name(),
            comm.size()
        )));
    }
    match &cli.command {
        Command::Constraints(args) => constraints::run(args, comm, out),
        Command::Loss(args) => loss::run(args, comm, out),
        Command::Rhs(args) => rhs::run(args, out),
        Command::Evolve(args) => evolve::run(args, comm, out),
        Command::Generate(cmd) => generate::run(cmd, out).map(drop),
        Command::Demo(args) => demo::run(args, out),
        Command::Interpolate(args) => interpolate::run(args, out),
        Command::Convert(args) => convert::run(args, out),
        Command::Sr(cmd) => sr::run(cmd, comm, out),
    }
}

/// The message of an error followed by its chain of causes, one per line
/// (`error: ...`, then `  caused by: ...`). A cause whose text is already part of the
/// previous line is left out (e.g. the OS error behind "FILE: No such file or directory").
#[must_use]
pub fn error_report(e: &dyn StdError) -> String {
    let mut text = format!("error: {e}");
    let mut last = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let msg = s.to_string();
        if !last.contains(&msg) {
            text.push_str("\n  caused by: ");
            text.push_str(&msg);
        }
        last = msg;
        source = s.source();
    }
    text
}

/// The `gr` program: parses `std::env::args`, runs the subcommand with the report on stdout,
/// and returns the exit code (0 on success, 1 after printing the error chain to stderr; clap
/// exits with 2 on usage errors before anything runs).
///
/// Under `mpirun` (the `mpi` feature) it runs as the job's ranks: rank 0 prints the report;
/// a rank that fails (an error or a panic) prints its message, prefixed by its rank, and ends
/// the job on every rank (MPI_Abort) with the same exit codes.
#[must_use]
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let comm = match Comm::from_environment() {
        Ok(c) => c,
        Err(e) => {
            let _ = writeln!(io::stderr().lock(), "{}", error_report(&e));
            return ExitCode::from(EXIT_FAILURE);
        }
    };
    let who = if comm.is_parallel() {
        format!("rank {} of {}: ", comm.rank(), comm.size())
    } else {
        String::new()
    };
    if comm.is_parallel() {
        let hook = std::panic::take_hook();
        let c = comm.clone();
        std::panic::set_hook(Box::new(move |info| {
            hook(info);
            c.abort(101);
        }));
    }
    let result = if comm.is_root() {
        run(&cli, &comm, &mut io::stdout().lock())
    } else {
        run(&cli, &comm, &mut io::sink())
    };
    if comm.is_parallel() {
        // The hook holds a clone of the communicator: dropping it lets MPI finalise.
        drop(std::panic::take_hook());
    }
    let (code, text) = match result {
        Ok(()) => return ExitCode::SUCCESS,
        Err(CliError::Usage(msg)) => (
            EXIT_USAGE,
            format!("error: {msg}\n\nFor more information, try '--help'."),
        ),
        Err(e) => (EXIT_FAILURE, error_report(&e)),
    };
    // One write, so that under mpirun the message stays in one piece beside the other ranks'
    // output. Nothing sensible is left to do if stderr itself cannot be written.
    let _ = io::stderr()
        .lock()
        .write_all(format!("{who}{text}\n").as_bytes());
    if comm.is_parallel() {
        comm.abort(i32::from(code));
    }
    ExitCode::from(code)
}

/// Parses a finite number `> 0` (a clap value parser).
pub(crate) fn positive_f64(s: &str) -> std::result::Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{v} must be finite and > 0"))
    }
}

/// Parses a box size: points per edge, ghosts included, at least 5 (the constraints need 2
/// ghost points on each face and at least one interior point).
pub(crate) fn box_size(s: &str) -> std::result::Result<usize, String> {
    box_size_with_ghosts(s, 2, "the constraints")
}

/// Parses a box size with at least one interior point for a kernel (`what`) that needs
/// `ghosts` ghost points on each face.
pub(crate) fn box_size_with_ghosts(
    s: &str,
    ghosts: usize,
    what: &str,
) -> std::result::Result<usize, String> {
    let n: usize = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a positive integer"))?;
    let min = 2 * ghosts + 1;
    if n >= min {
        Ok(n)
    } else {
        Err(format!(
            "{n} points per edge leave no interior point: {what} need {ghosts} ghost points on each face, so at least {min}"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_report_skips_repeated_causes() {
        let e = CliError::Read {
            path: "x.dat".into(),
            source: GrError::Io {
                path: "x.dat".into(),
                source: io::Error::new(io::ErrorKind::NotFound, "not found"),
            },
        };
        assert_eq!(
            error_report(&e),
            "error: cannot read the GRTL box file x.dat\n  caused by: x.dat: not found"
        );
    }

    #[test]
    fn value_parsers() {
        assert_eq!(positive_f64("0.0625"), Ok(0.0625));
        assert!(positive_f64("0").is_err());
        assert!(positive_f64("-1").is_err());
        assert!(positive_f64("nan").is_err());
        assert!(positive_f64("inf").is_err());
        assert!(positive_f64("x").is_err());
        assert_eq!(box_size("16"), Ok(16));
        assert!(box_size("4").is_err());
        assert!(box_size("-3").is_err());
    }

    #[test]
    fn cli_definition_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
    }
}
