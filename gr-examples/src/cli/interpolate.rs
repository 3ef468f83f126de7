//! `gr interpolate`: a GRTL box file interpolated onto a grid 2 or 4 times finer
//! ([`gr_core::interp`]).

use std::fmt;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use gr_core::interp::{Interp, Method, Weights};
use gr_core::{grtl, npy, tiles, validate, Centering, GrError, Hierarchy};

use super::files::{read_hierarchy, select_levels, write_hierarchy, Format};
use super::{CliError, Result};

/// The description of the output, shown by `--help`.
pub const OUTPUT_HELP: &str = "\
Output (-o OUT.npy): a NumPy .npy file of float64 (little-endian, C order) of shape
(boxes, n, n, n, 25) with axes (box, x, y, z, variable), variables in GRTL order, where
n = F*(N-5) (22 for N = 16, F = 2). Output index m = F*o + r (o = 0..N-6, r = 0..F-1) lies at
input index coordinate 2 + m/F with --align-corners and 2 + (m + 1/2)/F without: with input
point i at origin + dx*i, the output grid has spacing dx/F and starts at
origin + dx*(2 + 1/(2F)) (origin + 2*dx with --align-corners). This is PyInterpX 0.2.3's
output grid (interp(num_points=6, max_degree=3, factor=F, align_corners=...)).

Methods: least-squares (PyInterpX): tensor product of the 1-D least-squares cubic fit on the 6
points o..o+5 per axis; --weights exact (default) uses the exact weights, --weights pyinterpx
the float32-rounded kernels PyInterpX applies (they differ by ~1e-8 relative). With
--align-corners the points of sub-position (0,0,0) copy the input, as in PyInterpX.
lagrange4: tensor product of 1-D cubic Lagrange interpolation on the 4 points o+1..o+4 per
axis (4th order; the weights of GRChombo's Lagrange<4> point interpolator).

Summary (stdout): one line with the shapes, the method and the interpolation time (without
the file I/O).";

/// The interpolation scheme (the command-line form of [`Method`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// PyInterpX's least-squares cubic fit on 6 points per axis.
    #[default]
    LeastSquares,
    /// Cubic Lagrange interpolation on 4 points per axis.
    Lagrange4,
}

/// The least-squares weights (the command-line form of [`Weights`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum WeightsArg {
    /// The exact least-squares weights.
    #[default]
    Exact,
    /// PyInterpX's float32-rounded kernels.
    #[value(name = "pyinterpx")]
    PyInterpX,
}

impl From<WeightsArg> for Weights {
    fn from(w: WeightsArg) -> Self {
        match w {
            WeightsArg::Exact => Weights::Exact,
            WeightsArg::PyInterpX => Weights::PyInterpX,
        }
    }
}

/// The arguments of `gr interpolate`.
#[derive(Clone, Debug, Args)]
pub struct InterpolateArgs {
    /// The state to read: a GRTL box file (.dat: raw float64, 25 CCZ4 variables per point), an
    /// AMReX plotfile folder or a Chombo HDF5 file (.h5, .hdf5).
    #[arg(value_name = "INPUT")]
    pub input: PathBuf,
    /// The input's format [default: from the path].
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// A level of a plotfile or HDF5 file to interpolate (repeatable) [default: every level].
    #[arg(long = "level", value_name = "L")]
    pub levels: Vec<usize>,
    /// Refinement factor F: 2 or 4.
    #[arg(long, value_name = "F")]
    pub factor: usize,
    /// Put output points on the input points (PyInterpX's align_corners=True). For levels it
    /// follows from the data: cell-centred data (plotfiles, HDF5) are interpolated without.
    #[arg(long)]
    pub align_corners: bool,
    /// Weights of the least-squares method [default: exact].
    #[arg(long, value_enum)]
    pub weights: Option<WeightsArg>,
    /// Interpolation method.
    #[arg(long, value_enum, default_value_t = MethodArg::LeastSquares)]
    pub method: MethodArg,
    /// Points per box edge N of the input (at least 6): of a GRTL file, or of the boxes the
    /// levels are cut into.
    #[arg(long, value_name = "N", default_value_t = 16)]
    pub box_size: usize,
    /// The file to write: for a GRTL file a .npy file of shape (boxes, n, n, n, 25); for levels
    /// the interpolated levels (spacing dx/F, NaN where the stencil left the level's data) as a
    /// plotfile folder, or an HDF5 file when OUT ends in .h5 or .hdf5.
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
}

impl InterpolateArgs {
    /// The [`Method`] the arguments select.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `--weights` is given with `--method lagrange4`.
    pub fn method(&self) -> std::result::Result<Method, GrError> {
        match (self.method, self.weights) {
            (MethodArg::LeastSquares, w) => Ok(Method::LeastSquares {
                weights: w.unwrap_or_default().into(),
            }),
            (MethodArg::Lagrange4, None) => Ok(Method::Lagrange4),
            (MethodArg::Lagrange4, Some(_)) => Err(GrError::InvalidParameter {
                name: "--weights".into(),
                why: "it applies to --method least-squares only (lagrange4 has its own exact weights)"
                    .into(),
            }),
        }
    }
}

/// What `gr interpolate` did, with [`fmt::Display`] as the one-line summary.
#[derive(Clone, Debug)]
pub struct InterpolateReport {
    /// The input file.
    pub input: PathBuf,
    /// The output file.
    pub output: PathBuf,
    /// Number of boxes.
    pub boxes: usize,
    /// Input points per box edge N.
    pub n: usize,
    /// Output points per box edge, `F·(N − 5)`.
    pub n_out: usize,
    /// The method.
    pub method: Method,
    /// The refinement factor.
    pub factor: usize,
    /// PyInterpX's align_corners.
    pub align_corners: bool,
    /// Wall time of the interpolation alone.
    pub time: Duration,
}

impl fmt::Display for InterpolateReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let method = match self.method {
            Method::LeastSquares {
                weights: Weights::Exact,
            } => "least-squares, exact weights",
            Method::LeastSquares {
                weights: Weights::PyInterpX,
            } => "least-squares, PyInterpX weights",
            Method::Lagrange4 => "lagrange4",
        };
        let (nb, n, m, fac) = (self.boxes, self.n, self.n_out, self.factor);
        writeln!(
            f,
            "{}: {nb} box(es) of {n}^3 -> {m}^3 points (factor {fac}, align_corners {}, {method}) in {:.6} s; wrote {}: shape ({nb}, {m}, {m}, {m}, 25), axes (box, x, y, z, variable)",
            self.input.display(),
            self.align_corners,
            self.time.as_secs_f64(),
            self.output.display(),
        )
    }
}

/// Runs `gr interpolate`: reads the input, checks that every value is finite, interpolates
/// every box and variable, writes the `.npy` file (atomically) and the summary line to `out`.
///
/// # Errors
/// [`CliError::Read`] if the file cannot be read; [`CliError::Interpolate`] (naming the
/// file) for a factor other than 2 or 4, boxes smaller than 6³, `--weights` with
/// `lagrange4`, or a non-finite value; [`CliError::Write`] or [`CliError::Report`].
pub fn run(args: &InterpolateArgs, out: &mut dyn Write) -> Result<()> {
    match Format::resolve(args.format, &args.input) {
        Format::Dat => run_boxes(args, out).map(drop),
        format => run_levels(args, format, out),
    }
}

/// `gr interpolate` on the levels of a plotfile or HDF5 file: each selected level onto a grid
/// F times finer ([`tiles::refine_level`]), written as a plotfile or HDF5 file with one line
/// per level to `out`.
///
/// # Errors
/// As [`run`].
pub fn run_levels(args: &InterpolateArgs, format: Format, out: &mut dyn Write) -> Result<()> {
    let interp_err = |source| CliError::Interpolate {
        path: args.input.clone(),
        source,
    };
    let h = read_hierarchy(&args.input, format, &[])?;
    let levels = select_levels(&args.input, &h, &args.levels)?;
    let method = args.method().map_err(interp_err)?;
    let align = h.centering == Centering::Vertex;
    let interp = Interp::new(method, args.factor, align).map_err(interp_err)?;
    let mut fine = Vec::with_capacity(levels.len());
    for &l in &levels {
        let start = Instant::now();
        let r = tiles::refine_level(&h, l, &interp, args.box_size).map_err(interp_err)?;
        writeln!(
            out,
            "level {l}: dx {} -> {} ({} boxes of {}^3 points): {} of {} fine points without a value, {:.3} s",
            h.levels[l].dx,
            r.level.dx,
            r.boxes,
            args.box_size,
            r.nan_points,
            r.level.n_points(),
            start.elapsed().as_secs_f64()
        )
        .map_err(CliError::Report)?;
        fine.push(r.level);
    }
    let result = Hierarchy {
        vars: h.vars.clone(),
        ref_ratios: h.ratios_between(&levels).map_err(interp_err)?,
        levels: fine,
        ..h.clone_geometry()
    };
    let to = Format::of_levels_output(&args.output);
    write_hierarchy(&args.output, to, &result)?;
    writeln!(out, "wrote {}", args.output.display()).map_err(CliError::Report)?;
    Ok(())
}

/// `gr interpolate` on a GRTL box file (see [`run`]).
///
/// # Errors
/// As [`run`].
pub fn run_boxes(args: &InterpolateArgs, out: &mut dyn Write) -> Result<InterpolateReport> {
    let interp_err = |source| CliError::Interpolate {
        path: args.input.clone(),
        source,
    };
    let method = args.method().map_err(interp_err)?;
    let interp = Interp::new(method, args.factor, args.align_corners).map_err(interp_err)?;
    let n_out = interp.output_len(args.box_size).map_err(interp_err)?;
    let boxes = grtl::read(&args.input, args.box_size).map_err(|source| CliError::Read {
        path: args.input.clone(),
        source,
    })?;
    validate::check_finite(&boxes, &args.input.display().to_string()).map_err(interp_err)?;
    let start = Instant::now();
    let fine = interp.apply(&boxes).map_err(interp_err)?;
    let time = start.elapsed();
    npy::write_boxes(&args.output, &fine.data).map_err(|source| CliError::Write {
        path: args.output.clone(),
        source,
    })?;
    let report = InterpolateReport {
        input: args.input.clone(),
        output: args.output.clone(),
        boxes: boxes.n_boxes(),
        n: args.box_size,
        n_out,
        method,
        factor: args.factor,
        align_corners: args.align_corners,
        time,
    };
    write!(out, "{report}").map_err(CliError::Report)?;
    Ok(report)
}
