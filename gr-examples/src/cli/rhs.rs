//! `gr rhs`: the CCZ4 (or BSSN) right-hand side of a GRTL box file.

use std::fmt;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use gr_core::ccz4_rhs::{rhs_kernel, Formulation};
use gr_core::{npy, Call, CCZ4_VARS};
use ndarray::{Array5, Axis};

use super::constraints::read_state;
use super::files::{
    box_file_dx, level_options, parse_rename, read_levels, write_hierarchy, Format,
};
use super::{CliError, Result};

/// The description of the equations and of the output, shown by `--help`.
pub const OUTPUT_HELP: &str = "\
Equations: GRTeclyn's CCZ4RHS<MovingPunctureGauge, FourthOrderDerivatives> (CCZ4, or BSSN with
--formulation bssn): the time derivatives of the 25 CCZ4 variables with the moving-puncture
gauge (1+log slicing, Gamma-driver shift), 4th-order centred derivatives, 4th-order one-sided
advection derivatives chosen by the sign of the shift, and Kreiss-Oliger dissipation on every
variable. Parameters (--param NAME=VALUE, repeatable), named and defaulted as in GRTeclyn's
parameter files: kappa1=0.1 kappa2=0 kappa3=1 covariantZ4=1 (1: kappa1 -> kappa1/lapse)
lapse_advec_coeff=1 lapse_power=1 lapse_coeff=2 shift_Gamma_coeff=0.75 shift_advec_coeff=0
eta=1 sigma=0.1 cosmological_constant=0. The equations are written out in docs/evolution.md.

Output (-o OUT.npy): a NumPy .npy file of float64 (little-endian, C order) of shape
(boxes, N-6, N-6, N-6, 25) with axes (box, x, y, z, variable), variables in GRTL order (chi,
h11, h12, h13, h22, h23, h33, K, A11, ..., A33, Theta, Gamma1..3, lapse, shift1..3, B1..3): the
right-hand side at the interior points of every box (interior index i is box index i+3: the
one-sided and dissipation stencils need 3 ghost points on each face). This is the layout of
GRTeclyn's reference files rhs/random_state_rhs_{ccz4,bssn}.npy.

A plotfile folder or an HDF5 file as INPUT: every level (or --level L) is cut into boxes of
--box-size^3 points and the right-hand side is written with -o on the same levels and patches
(a plotfile folder, or an HDF5 file when OUT ends in .h5/.hdf5), variables rhs_chi, rhs_h11,
..., rhs_B3, NaN at the cells whose stencils reach beyond the level's data (or, with
--fill-from-coarse, filled from the coarser level); grid spacing from the file.

Summary (stdout): per variable the max |rhs| and the rms over all boxes, then the line
  kernel: <points> points in <seconds> s = <rate> points/s
timing the right-hand-side kernel alone (not the file I/O or the checks).";

/// The formulation of `--formulation` (the command-line form of [`Formulation`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum FormulationArg {
    /// CCZ4 (GRTeclyn's formulation = 0).
    #[default]
    Ccz4,
    /// BSSN (formulation = 1: Z = 0, Theta frozen, the kappas have no effect).
    Bssn,
}

impl From<FormulationArg> for Formulation {
    fn from(f: FormulationArg) -> Self {
        match f {
            FormulationArg::Ccz4 => Formulation::Ccz4,
            FormulationArg::Bssn => Formulation::Bssn,
        }
    }
}

/// The arguments of `gr rhs`.
#[derive(Clone, Debug, Args)]
pub struct RhsArgs {
    /// The state: a GRTL box file (.dat: raw float64, 25 CCZ4 variables per point), an AMReX
    /// plotfile folder (GRTeclyn) or a Chombo HDF5 file (.h5, .hdf5).
    #[arg(value_name = "INPUT")]
    pub input: PathBuf,
    /// The input's format [default: from the path, as `gr constraints`].
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// Grid spacing of a GRTL box file (the same along x, y and z); plotfiles and HDF5 files
    /// give their own per level.
    #[arg(long, value_name = "DX", value_parser = super::positive_f64)]
    pub dx: Option<f64>,
    /// A level of a plotfile or HDF5 file (repeatable) [default: every level].
    #[arg(long = "level", value_name = "L")]
    pub levels: Vec<usize>,
    /// A variable of the file under another name, NAME=OURNAME (repeatable).
    #[arg(long = "var", value_name = "NAME=OURNAME", value_parser = parse_rename)]
    pub renames: Vec<(String, String)>,
    /// Fill the points a box needs beyond a level's patches from the next coarser level.
    #[arg(long)]
    pub fill_from_coarse: bool,
    /// Points per box edge N, ghost points included.
    #[arg(long, value_name = "N", default_value_t = 16, value_parser = rhs_box_size)]
    pub box_size: usize,
    /// The formulation of the evolution equations.
    #[arg(long, value_enum, default_value_t = FormulationArg::Ccz4)]
    pub formulation: FormulationArg,
    /// A parameter, NAME=VALUE (repeatable), e.g. `--param sigma=0.3`.
    #[arg(long = "param", value_name = "NAME=VALUE", value_parser = super::constraints::parse_param)]
    pub params: Vec<(String, f64)>,
    /// Write the right-hand side: for a GRTL box file to this .npy file, shape (boxes, N-6,
    /// N-6, N-6, 25); for a plotfile or HDF5 input on its levels' patches, as a plotfile
    /// folder or an HDF5 file (.h5, .hdf5).
    #[arg(short = 'o', long = "out", value_name = "OUT")]
    pub out: Option<PathBuf>,
}

/// Parses a box size for the right-hand side: at least 7 points per edge (3 ghost points on
/// each face and one interior point).
fn rhs_box_size(s: &str) -> std::result::Result<usize, String> {
    super::box_size_with_ghosts(s, 3, "the right-hand side's stencils")
}

/// What `gr rhs` computed, with [`fmt::Display`] as the summary.
#[derive(Clone, Debug)]
pub struct RhsReport {
    /// The input file.
    pub input: PathBuf,
    /// Boxes and points per box edge.
    pub boxes: usize,
    /// Points per box edge.
    pub n: usize,
    /// Grid spacing.
    pub dx: f64,
    /// The formulation.
    pub formulation: FormulationArg,
    /// Every parameter with the value used.
    pub params: Vec<(&'static str, f64)>,
    /// Per variable (GRTL order), max |rhs| and rms over every interior point of every box.
    pub stats: Vec<(f64, f64)>,
    /// The output file written, if any.
    pub out: Option<PathBuf>,
    /// Wall time of the kernel alone.
    pub time: Duration,
    /// The device line of the CPU executor (SIMD path and threads).
    pub device: String,
}

impl fmt::Display for RhsReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ni = self.n - 6;
        writeln!(
            f,
            "{}: {} box(es) of {}^3 points, dx = {}",
            self.input.display(),
            self.boxes,
            self.n,
            self.dx
        )?;
        let params: Vec<String> = self
            .params
            .iter()
            .map(|(n, v)| format!("{n}={v}"))
            .collect();
        writeln!(
            f,
            "right-hand side: {:?}, moving-puncture gauge, {}",
            self.formulation,
            params.join(" ")
        )?;
        writeln!(
            f,
            "per variable over the {ni}^3 interior points of every box:"
        )?;
        writeln!(f, "{:>8} {:>24} {:>24}", "variable", "max |rhs|", "rms")?;
        for (name, (max, rms)) in CCZ4_VARS.iter().zip(&self.stats) {
            writeln!(f, "{name:>8} {max:>24e} {rms:>24e}")?;
        }
        if let Some(p) = &self.out {
            writeln!(
                f,
                "wrote {}: shape ({}, {ni}, {ni}, {ni}, 25), axes (box, x, y, z, variable), variables in GRTL order",
                p.display(),
                self.boxes
            )?;
        }
        writeln!(f, "device: {}", self.device)?;
        let points = self.boxes * ni * ni * ni;
        let s = self.time.as_secs_f64();
        writeln!(
            f,
            "kernel: {points} points in {s:.6} s = {:.3e} points/s",
            points as f64 / s.max(1e-12)
        )
    }
}

/// Runs `gr rhs`: reads and validates the input (as `gr constraints` does), computes the
/// right-hand side on the interior of every box (of a box file, or of the boxes the levels of
/// a plotfile or HDF5 file are cut into), writes it with `-o`, and the summary to `out`.
///
/// # Errors
/// [`CliError::Read`], [`CliError::InvalidState`], [`CliError::Rhs`] (an unknown parameter,
/// boxes too small), [`CliError::Write`] or [`CliError::Report`].
pub fn run(args: &RhsArgs, out: &mut dyn Write) -> Result<()> {
    match Format::resolve(args.format, &args.input) {
        Format::Dat => run_boxes(args, out).map(drop),
        Format::Plotfile | Format::Hdf5 => run_levels(args, out),
    }
}

/// The kernel call of `--formulation` and `--param`.
fn call(args: &RhsArgs) -> Result<Call> {
    let mut call: Call = rhs_kernel(args.formulation.into()).call();
    for (name, value) in &args.params {
        call = call.param(name, *value).map_err(|source| CliError::Rhs {
            path: args.input.clone(),
            source,
        })?;
    }
    Ok(call)
}

/// `gr rhs` on a GRTL box file (see [`run`]).
///
/// # Errors
/// As [`run`], and [`CliError::Usage`] without `--dx`.
pub fn run_boxes(args: &RhsArgs, out: &mut dyn Write) -> Result<RhsReport> {
    let err = |source| CliError::Rhs {
        path: args.input.clone(),
        source,
    };
    let call = call(args)?;
    let dx = box_file_dx(&args.input, args.dx)?;
    let device = gr_core::Device::Cpu.open().map_err(err)?;
    let boxes = read_state(&args.input, args.box_size)?;
    let start = Instant::now();
    let rhs = call.forward(&boxes, dx).map_err(err)?;
    let time = start.elapsed();
    if let Some(path) = &args.out {
        npy::write_interior_outputs(path, &rhs).map_err(|source| CliError::Write {
            path: path.clone(),
            source,
        })?;
    }
    let params = call
        .parameters()
        .names()
        .iter()
        .copied()
        .zip(call.parameters().values().iter().copied())
        .collect();
    let report = RhsReport {
        input: args.input.clone(),
        boxes: boxes.n_boxes(),
        n: args.box_size,
        dx,
        formulation: args.formulation,
        params,
        stats: stats(&rhs),
        out: args.out.clone(),
        time,
        device,
    };
    write!(out, "{report}").map_err(CliError::Report)?;
    Ok(report)
}

/// `gr rhs` on the levels of a plotfile or HDF5 file (see [`run`]): per level, the boxes, the
/// cells without a value and the largest |rhs| of each variable over the others.
///
/// # Errors
/// As [`run`], and [`CliError::Read`] for `--dx` with such a file ([`read_levels`]).
pub fn run_levels(args: &RhsArgs, out: &mut dyn Write) -> Result<()> {
    let err = |source| CliError::Rhs {
        path: args.input.clone(),
        source,
    };
    let call = call(args)?;
    let format = Format::resolve(args.format, &args.input);
    let (h, levels) = read_levels(&args.input, format, args.dx, &args.renames, &args.levels)?;
    let ghost = call.kernel().info().ghost();
    let opts = level_options(args.box_size, ghost, args.fill_from_coarse);
    let origin = args.input.display().to_string();
    let mut result = call
        .forward_levels(&h, &levels, opts, &origin)
        .map_err(err)?;
    result.outputs.vars = result
        .outputs
        .vars
        .iter()
        .map(|v| format!("rhs_{v}"))
        .collect();
    if let Some(path) = &args.out {
        write_hierarchy(path, Format::of_levels_output(path), &result.outputs)?;
    }
    let w = |out: &mut dyn Write, line: String| writeln!(out, "{line}").map_err(CliError::Report);
    w(
        out,
        format!(
            "{}: right-hand side ({:?}) per level, boxes of {}^3 points (3 ghosts per face)",
            args.input.display(),
            args.formulation,
            args.box_size
        ),
    )?;
    for (run, level) in result.runs.iter().zip(&result.outputs.levels) {
        let maxima: Vec<String> = (0..result.outputs.vars.len())
            .map(|v| {
                let m = level
                    .patches
                    .iter()
                    .flat_map(|p| p.data.index_axis(Axis(0), v).into_iter())
                    .filter(|x| !x.is_nan())
                    .fold(0.0f64, |m, x| m.max(x.abs()));
                format!("{}={m:.3e}", CCZ4_VARS[v])
            })
            .collect();
        w(
            out,
            format!(
                "level {}: {} boxes, {} cells, {} without a value (NaN), {} filled from the coarser level; max |rhs|: {}",
                run.level,
                run.boxes,
                run.cells,
                run.nan_cells,
                run.coarse_points,
                maxima.join(" ")
            ),
        )?;
    }
    if let Some(path) = &args.out {
        w(
            out,
            format!("wrote {}: variables rhs_chi ... rhs_B3", path.display()),
        )?;
    }
    Ok(())
}

/// Per variable (axis 1), max |x| and the rms over the other axes.
fn stats(rhs: &Array5<f64>) -> Vec<(f64, f64)> {
    rhs.axis_iter(Axis(1))
        .map(|v| {
            let max = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let rms = (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
            (max, rms)
        })
        .collect()
}
