//! `gr evolve PARAMS`: GRTeclyn's BinaryBH evolution on one level from its parameter file.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;
use gr_core::parallel::Comm;
use gr_core::parmparse::ParmParse;

use super::{CliError, Result};
use crate::evolve::{self, EvolveConfig, Start};

/// What `gr evolve` writes, shown by `--help`.
pub const OUTPUT_HELP: &str = "\
PARAMS: a GRTeclyn parameter file (AMReX ParmParse syntax, `key = values  # comment`, e.g.
Examples/BinaryBH/params_test.txt), or the same keys as TOML (a .toml file; `amr.plot_int`
may be written `[amr] plot_int = ...`). Read with GRTeclyn's defaults: the grid (N_full or N,
L_full or L, max_grid_size), boundaries (isPeriodic, lo_boundary, hi_boundary: 0 static,
1 Sommerfeld, 2 reflective; center, nonzero_asymptotic_vars/values), the CCZ4 or BSSN
equations (formulation, kappa1-3, covariantZ4, the gauge coefficients, eta, sigma), min_chi,
min_lapse, dt_multiplier, stop_time, max_steps, output_path, amr.plot_int / plot_interval,
amr.check_int / checkpoint_interval, and the BinaryBH initial data (massA/B, centerA/B or
offsetA/B, momentumA/B). What gr does not implement is an error (max_level > 0, 6th-order
derivatives, boundary codes 3 and 4, restart_file); ignored diagnostics and unknown keys are
warnings on stderr.

Output, in output_path (or --output): plotfiles PLTNNNNN (amr.plot_file, default plt) at
step 0, every plot interval and at the end, with the 25 CCZ4 variables and Ham, Mom1-3;
checkpoints CHKNNNNN (amr.check_file, default chk: plotfiles of the 25 variables, which
--resume and --from read) at every checkpoint interval and at the end, each written
atomically; constraint_norms.csv (step, time, then L2 = sqrt(mean(x^2)) and max |x| over the
grid of Ham, Mom1, Mom2, Mom3) and constraint_norms.png (the norms over time). A NaN stops the
run with the step, time, box, cell and variable, keeping the checkpoints. Threads:
RAYON_NUM_THREADS (default: all cores).";

/// The arguments of `gr evolve`.
#[derive(Clone, Debug, Args)]
pub struct EvolveArgs {
    /// The parameter file (GRTeclyn's ParmParse syntax, or TOML if it ends in .toml).
    #[arg(value_name = "PARAMS")]
    pub params: PathBuf,
    /// Start from level 0 of this plotfile or Chombo HDF5 file (.h5, .hdf5; its time and step)
    /// instead of the initial data, or from the evolution's own boxes in a GRTL box file
    /// (.dat: the grid's boxes in order, box_cells + 6 points per edge, the 25 CCZ4
    /// variables; t = 0).
    #[arg(long, value_name = "FILE", conflicts_with = "resume")]
    pub from: Option<PathBuf>,
    /// Continue from the newest checkpoint in the output folder (bit-identical to a run that
    /// was never interrupted).
    #[arg(long)]
    pub resume: bool,
    /// The output folder [default: the file's output_path, relative to the current folder].
    #[arg(long, short, value_name = "DIR")]
    pub output: Option<PathBuf>,
    /// Override the file's max_steps.
    #[arg(long, value_name = "N")]
    pub max_steps: Option<i64>,
    /// Compute the constraint norms every N steps (0: only with the plotfiles).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub norms_every: u64,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Runs `gr evolve`, writing the summary to `out` and warnings to stderr.
///
/// # Errors
/// [`CliError::Evolve`] for a bad parameter file, state or step, or output that cannot be
/// written.
pub fn run(args: &EvolveArgs, comm: &Comm, out: &mut dyn Write) -> Result<()> {
    let pp = ParmParse::load(&args.params).map_err(evolve::EvolveError::Core)?;
    let start = if args.resume {
        Start::Resume
    } else if let Some(p) = &args.from {
        Start::From(p.clone())
    } else {
        Start::InitialData
    };
    let mut config = EvolveConfig::from_params(&pp, start == Start::InitialData)
        .map_err(evolve::EvolveError::Core)?;
    if let Some(n) = args.max_steps {
        config.max_steps = n;
    }
    // Every rank reads the same file: rank 0 says what it ignores.
    for w in config.warnings.iter().filter(|_| comm.is_root()) {
        eprintln!("warning: {}: {w}", args.params.display());
    }
    let dir = args
        .output
        .clone()
        .unwrap_or_else(|| config.output_path.clone());
    let dir = if dir.as_os_str().is_empty() {
        PathBuf::from(".")
    } else {
        dir
    };
    let g = &config.grid;
    writeln!(
        out,
        "grid: {} x {} x {} cells, dx = {}, {} boxes of {}^3; dt = {}; {:?}",
        g.cells[0],
        g.cells[1],
        g.cells[2],
        g.dx,
        g.n_boxes(),
        g.box_cells,
        config.dt_multiplier * g.dx,
        config.formulation
    )
    .map_err(CliError::Report)?;
    let summary = evolve::run(
        &config,
        &start,
        &dir,
        args.norms_every,
        !args.quiet,
        comm,
        out,
    )?;
    let rate = summary.steps as f64 / summary.step_seconds.max(1e-300);
    writeln!(
        out,
        "{} steps to t = {} in {:.3} s: {:.3} steps/s, {:.3e} cell-steps/s",
        summary.steps,
        summary.time,
        summary.step_seconds,
        rate,
        rate * summary.cells as f64
    )
    .map_err(CliError::Report)?;
    if let Some(n) = summary.last {
        writeln!(
            out,
            "constraints at t = {}: L2(H) = {:.4e}, max |H| = {:.4e}, L2(M1..3) = {:.4e} {:.4e} {:.4e}",
            n.time, n.values[0][0], n.values[0][1], n.values[1][0], n.values[2][0], n.values[3][0]
        )
        .map_err(CliError::Report)?;
    }
    for p in &summary.written {
        writeln!(out, "wrote {}", p.display()).map_err(CliError::Report)?;
    }
    Ok(())
}
