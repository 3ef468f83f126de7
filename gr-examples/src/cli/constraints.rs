//! `gr constraints`: the CCZ4 constraints of a GRTL box file.

use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use gr_core::ccz4::{self, Ricci};
use gr_core::parallel::{gather_boxes, local_boxes, Comm};
use gr_core::{
    grtl, npy, validate, Boxes, Call, Device, GrError, Hierarchy, LevelOptions, LevelOutputs,
    Precision,
};
use ndarray::{Array5, Axis};

use super::files::{
    box_file_dx, level_options, parse_rename, read_levels, write_hierarchy, Format,
};
use super::{CliError, Result};
use crate::formulations::{formulation_parser, Formulation};

/// The description of the outputs, shown by `--help`.
pub const OUTPUT_HELP: &str = "\
Output (-o OUT.npy): a NumPy .npy file of float64 (little-endian, C order) of shape
(boxes, N-4, N-4, N-4, 4) with axes (box, x, y, z, [H, M1, M2, M3]): the constraints at the
interior points of every box (interior index i is box index i+2 on each axis; the 2 ghost
points on each face have no value). This is the layout of the shared reference files
*_constraints_{metric,evolved}.npy.

Summary (stdout): per box, the rms = sqrt(mean of squares over the (N-4)^3 interior points)
and the max |.| of H, M1, M2, M3, the device (for --device gpu the adapter: name, backend,
device type, f64), then a line
  kernel: <points> points in <seconds> s = <rate> points/s
timing the constraint kernel alone (not the file I/O or the checks).

Formulas: GRChombo NewConstraints (H = R + 2/3 K^2 - A_ij A^ij, M_i = D^j A_ij - 3/(2 chi)
A_ij d^j chi - 2/3 d_i K, no cosmological constant, no matter), 4th-order centred stencils.

Formulations (--formulation): ccz4 (the above, the default), scalar-field, gauss-bonnet and
horndeski: H = H_GR - 16 pi G rho, M_i = M_i^GR - 8 pi G S_i with the theory's rho and S_i
(metric Ricci tensor in H). Their box files hold 27 variables per point: the 25 CCZ4
variables in GRTL order, then phi and Pi. Their parameters are set with --param NAME=VALUE
(repeatable): scalar-field G_Newton=1 m=0; gauss-bonnet G_Newton=1 lambda_GB=0.00035
beta_GB=0 cutoff_GB=0.1 factor_GB=100 g2=2.5 m=0; horndeski G_Newton=1 g2=0 g3=0 m=0 (the
defaults shown).";

/// Which Ricci tensor H uses (the command-line form of [`Ricci`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum RicciArg {
    /// Γ̃^i computed from the conformal metric (GRChombo's constraint diagnostics).
    #[default]
    Metric,
    /// The evolved Γ^i variable and its finite-difference derivative (TorchGRTL).
    Evolved,
}

impl From<RicciArg> for Ricci {
    fn from(r: RicciArg) -> Self {
        match r {
            RicciArg::Metric => Ricci::Metric,
            RicciArg::Evolved => Ricci::Evolved,
        }
    }
}

impl RicciArg {
    /// A one-line description for the summary.
    #[must_use]
    pub fn describe(self) -> &'static str {
        match self {
            RicciArg::Metric => "metric (Gamma^i computed from the conformal metric)",
            RicciArg::Evolved => "evolved (the evolved Gamma^i variable)",
        }
    }
}

/// Where the kernels run (the command-line form of [`Device`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum DeviceArg {
    /// The CPU executor (f64, all cores).
    #[default]
    Cpu,
    /// The GPU executor: wgpu on Vulkan (without a GPU, Mesa's lavapipe runs it on the CPU:
    /// `apt-get install mesa-vulkan-drivers libvulkan1`).
    Gpu,
}

/// Precision of the GPU shaders (the command-line form of [`Precision`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum PrecisionArg {
    /// 64-bit floats (the adapter needs SHADER_F64): the CPU's results to a few ulps.
    #[default]
    F64,
    /// 32-bit floats: faster on most GPUs, about 5 significant digits of the constraints.
    F32,
}

/// The input arguments shared by `gr constraints` and `gr loss`: the state file and its
/// layout, the Ricci variant, the formulation and the device.
#[derive(Clone, Debug, Args)]
pub struct StateArgs {
    /// The state to read: a GRTL box file (.dat: raw float64, 25 CCZ4 variables per point), an
    /// AMReX plotfile folder (GRTeclyn) or a Chombo HDF5 file (.h5, .hdf5: GRChombo).
    #[arg(value_name = "INPUT")]
    pub input: PathBuf,
    /// The input's format [default: from the path: a folder is a plotfile, .h5 or .hdf5 an
    /// HDF5 file, anything else a GRTL box file].
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// Grid spacing of a GRTL box file (the same along x, y and z); plotfiles and HDF5 files
    /// give their own per level.
    #[arg(long, value_name = "DX", value_parser = super::positive_f64)]
    pub dx: Option<f64>,
    /// Points per box edge N, ghost points included: the boxes of a GRTL file (it stores boxes
    /// of N^3 points), or the boxes the levels of a plotfile or HDF5 file are cut into.
    #[arg(long, value_name = "N", default_value_t = 16, value_parser = super::box_size)]
    pub box_size: usize,
    /// A level of a plotfile or HDF5 file (repeatable) [default: every level].
    #[arg(long = "level", value_name = "L")]
    pub levels: Vec<usize>,
    /// A variable of the file under another name, NAME=OURNAME (repeatable), for files whose
    /// names are not GRTeclyn's (chi, h11, ..., lapse, shift1, ...), e.g. `--var alpha=lapse`.
    #[arg(long = "var", value_name = "NAME=OURNAME", value_parser = parse_rename)]
    pub renames: Vec<(String, String)>,
    /// Fill the points a box needs beyond a level's patches from the next coarser level
    /// (4th-order Lagrange) instead of leaving the cells that read them without a value.
    #[arg(long)]
    pub fill_from_coarse: bool,
    /// Which Γ^i the Ricci tensor of H uses.
    #[arg(long, value_enum, default_value_t = RicciArg::Metric)]
    pub ricci: RicciArg,
    /// Where the kernels run. With gpu, the adapter is printed (name, backend, device type,
    /// f64); no adapter, or no f64 on it when f64 is asked for, is an error (never a silent
    /// fallback to the CPU). WGPU_BACKEND and WGPU_ADAPTER_NAME choose the adapter.
    #[arg(long, value_enum, default_value_t = DeviceArg::Cpu)]
    pub device: DeviceArg,
    /// Precision of the GPU shaders (--device gpu only; the CPU computes in f64) [default: f64].
    #[arg(long, value_enum, value_name = "PRECISION")]
    pub precision: Option<PrecisionArg>,
    /// The theory whose constraints are computed; all but ccz4 read box files with `phi` and
    /// `Pi` after the 25 CCZ4 variables, and use the metric Ricci tensor.
    #[arg(long, default_value = "ccz4", value_parser = formulation_parser())]
    pub formulation: Formulation,
    /// A parameter of the formulation, NAME=VALUE (repeatable), e.g. `--param lambda_GB=0.1`.
    #[arg(long = "param", value_name = "NAME=VALUE", value_parser = parse_param)]
    pub params: Vec<(String, f64)>,
    /// Compute on the state as it is, without checking that it is physical (every value
    /// finite, χ > 0, h_ij positive definite): for states that are not, on purpose or in
    /// their ghost layers (GRChombo computes its constraints on such states too).
    #[arg(long)]
    pub unchecked: bool,
}

/// Parses `NAME=VALUE` of `--param`.
pub(crate) fn parse_param(s: &str) -> std::result::Result<(String, f64), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}` is not NAME=VALUE"))?;
    let v: f64 = value
        .trim()
        .parse()
        .map_err(|_| format!("`{value}` (the value of {name}) is not a number"))?;
    Ok((name.trim().to_string(), v))
}

impl StateArgs {
    /// The [`Device`] of `--device` and `--precision`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] for `--precision f32` on the CPU, which computes in f64
    /// only.
    pub fn device(&self) -> std::result::Result<Device, GrError> {
        let precision = match self.precision.unwrap_or_default() {
            PrecisionArg::F64 => Precision::F64,
            PrecisionArg::F32 => Precision::F32,
        };
        match (self.device, self.precision) {
            (DeviceArg::Cpu, Some(PrecisionArg::F32)) => Err(GrError::InvalidParameter {
                name: "--precision".into(),
                why: "f32 is a precision of the GPU shaders (--device gpu); the CPU computes in \
                      f64"
                .into(),
            }),
            (DeviceArg::Cpu, _) => Ok(Device::Cpu),
            (DeviceArg::Gpu, _) => Ok(Device::gpu(precision)),
        }
    }

    /// Opens the device of `--device` and `--precision` and returns its description (for the
    /// GPU the adapter line), before any file is read.
    ///
    /// # Errors
    /// [`CliError::Compute`] with the [`GrError`] of [`StateArgs::device`] or
    /// [`Device::open`] (what is missing and how to install it).
    pub fn open_device(&self) -> Result<(Device, String)> {
        let err = |source| CliError::Compute {
            path: self.input.clone(),
            source,
        };
        let device = self.device().map_err(err)?;
        let line = device.open().map_err(err)?;
        Ok((device, line))
    }

    /// The format of the input (`--format` or from the path).
    #[must_use]
    pub fn format(&self) -> Format {
        Format::resolve(self.format, &self.input)
    }

    /// The grid spacing of a GRTL box file (`--dx`, [`box_file_dx`]).
    ///
    /// # Errors
    /// [`CliError::Usage`] if `--dx` is missing.
    pub fn dx(&self) -> Result<f64> {
        box_file_dx(&self.input, self.dx)
    }

    /// Reads a plotfile or HDF5 input with `--var`'s names, and the levels `--level` selects.
    ///
    /// # Errors
    /// [`CliError::Read`] naming the file (and level, box, variable where the reader knows
    /// them); [`CliError::Compute`] for the checks of [`StateArgs::call`]; `--dx` with such a
    /// file.
    pub fn read_levels(&self) -> Result<(Hierarchy, Vec<usize>)> {
        let _ = self.call(Device::Cpu, false)?;
        read_levels(
            &self.input,
            self.format(),
            self.dx,
            &self.renames,
            &self.levels,
        )
    }

    /// How the levels are cut into boxes for `call`: `--box-size` points per edge, ghost
    /// points included, and `--fill-from-coarse`.
    #[must_use]
    pub fn level_options(&self, call: &Call) -> LevelOptions {
        let g = call.kernel().info().ghost();
        level_options(self.box_size, g, self.fill_from_coarse)
    }

    /// Reads and validates a GRTL box file with the variables of `--formulation`
    /// ([`read_state`]).
    ///
    /// # Errors
    /// As [`read_state`], and [`CliError::Compute`] for `--ricci evolved` with a formulation
    /// other than ccz4 (their kernels use the metric Ricci tensor) or `--param` with ccz4.
    pub fn read(&self) -> Result<Boxes> {
        // The call's own checks (--ricci, --param) come before the file is read.
        let _ = self.call(Device::Cpu, false)?;
        let vars = self.formulation.vars();
        if self.unchecked {
            grtl::read_with_vars(&self.input, self.box_size, &vars).map_err(|source| {
                CliError::Read {
                    path: self.input.clone(),
                    source,
                }
            })
        } else {
            read_state_vars(&self.input, self.box_size, &vars)
        }
    }

    /// The kernel call of `--formulation`, `--ricci` and `--param` on `device`, validating
    /// its inputs if `checked` (the boxes of a GRTL file are validated as they are read).
    ///
    /// # Errors
    /// [`CliError::Compute`] for `--ricci evolved` with a formulation other than ccz4 (their
    /// kernels use the metric Ricci tensor), `--param` with ccz4, or a parameter the
    /// formulation does not have.
    pub fn call(&self, device: Device, checked: bool) -> Result<Call> {
        let f = self.formulation;
        let bad = |name: &str, why: String| CliError::Compute {
            path: self.input.clone(),
            source: GrError::InvalidParameter {
                name: name.into(),
                why,
            },
        };
        if f != Formulation::CCZ4 && self.ricci != RicciArg::Metric {
            let why = format!("the {f} formulation uses the metric Ricci tensor");
            return Err(bad("--ricci", why));
        }
        if f == Formulation::CCZ4 && !self.params.is_empty() {
            let why = "the ccz4 formulation has no parameters (pick one with --formulation)";
            return Err(bad("--param", why.into()));
        }
        let call = f
            .call(self.ricci.into(), &self.params)
            .map_err(|source| CliError::Compute {
                path: self.input.clone(),
                source,
            })?
            .device(device);
        Ok(if checked && !self.unchecked {
            call
        } else {
            call.unchecked()
        })
    }
}

/// The arguments of `gr constraints`.
#[derive(Clone, Debug, Args)]
pub struct ConstraintsArgs {
    /// The state to read.
    #[command(flatten)]
    pub state: StateArgs,
    /// Write H, M1, M2, M3: for a GRTL box file, at every interior point to this .npy file;
    /// for a plotfile or HDF5 input, on the levels' patches (components Ham, Mom1, Mom2,
    /// Mom3, NaN where the stencil has no data) as a plotfile folder, or an HDF5 file when
    /// OUT ends in .h5 or .hdf5.
    #[arg(short, long, value_name = "OUT")]
    pub output: Option<PathBuf>,
}

/// The rms and max |.| of H, M1, M2, M3 over a set of points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Norms {
    /// `sqrt(mean of squares)` of each of H, M1, M2, M3.
    pub rms: [f64; 4],
    /// `max |value|` of each (NaN if any value is NaN).
    pub max: [f64; 4],
}

impl Norms {
    /// The columns `rms(H) max|H| ... max|M3|` of a summary table, ending the line.
    fn write_header(f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for c in ["H", "M1", "M2", "M3"] {
            write!(
                f,
                " {:>11} {:>11}",
                format!("rms({c})"),
                format!("max|{c}|")
            )?;
        }
        writeln!(f)
    }

    /// The values under [`Norms::write_header`]'s columns, ending the line.
    fn write_row(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for c in 0..4 {
            write!(f, " {:>11.4e} {:>11.4e}", self.rms[c], self.max[c])?;
        }
        writeln!(f)
    }
}

/// What `gr constraints` computed, with [`fmt::Display`] as the summary table.
#[derive(Clone, Debug)]
pub struct ConstraintsReport {
    /// The input file.
    pub input: PathBuf,
    /// Points per box edge.
    pub n: usize,
    /// Grid spacing.
    pub dx: f64,
    /// The Ricci variant.
    pub ricci: RicciArg,
    /// The formulation.
    pub formulation: Formulation,
    /// Norms per box, in box order.
    pub per_box: Vec<Norms>,
    /// Norms over all boxes.
    pub all: Norms,
    /// Interior points evaluated (all boxes).
    pub points: usize,
    /// Wall time of the constraint kernel alone.
    pub kernel_time: Duration,
    /// Worker threads of the kernel (rayon's global pool: `RAYON_NUM_THREADS` or all cores).
    pub threads: usize,
    /// Where the kernel ran, as [`Device::open`] describes it (for the GPU: the adapter).
    pub device: String,
    /// The `.npy` file written, if any.
    pub output: Option<PathBuf>,
}

impl ConstraintsReport {
    /// Interior points per second of the kernel.
    #[must_use]
    pub fn rate(&self) -> f64 {
        self.points as f64 / self.kernel_time.as_secs_f64()
    }

    /// The timing line, `kernel: <points> points in <seconds> s = <rate> points/s`.
    #[must_use]
    pub fn kernel_line(&self) -> String {
        format!(
            "kernel: {} points in {:.6} s = {:.3e} points/s",
            self.points,
            self.kernel_time.as_secs_f64(),
            self.rate()
        )
    }
}

impl fmt::Display for ConstraintsReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (n, ni) = (self.n, self.n.saturating_sub(4));
        let what = format!(
            "{}: {} box(es) of {n}^3 points, dx = {}",
            self.input.display(),
            self.per_box.len(),
            self.dx
        );
        write_heading(f, &what, self.ricci, self.formulation)?;
        writeln!(
            f,
            "rms = sqrt(mean of squares over the {ni}^3 interior points of a box), max = max |.| over the same points"
        )?;
        write!(f, "{:>4}", "box")?;
        Norms::write_header(f)?;
        let row = |f: &mut fmt::Formatter<'_>, label: &str, nm: &Norms| {
            write!(f, "{label:>4}")?;
            nm.write_row(f)
        };
        for (b, nm) in self.per_box.iter().enumerate() {
            row(f, &b.to_string(), nm)?;
        }
        if self.per_box.len() > 1 {
            row(f, "all", &self.all)?;
        }
        if let Some(p) = &self.output {
            writeln!(
                f,
                "wrote {}: shape ({}, {ni}, {ni}, {ni}, 4), axes (box, x, y, z, [H, M1, M2, M3])",
                p.display(),
                self.per_box.len()
            )?;
        }
        writeln!(f, "device: {}", self.device)?;
        writeln!(f, "threads: {}", self.threads)?;
        writeln!(f, "{}", self.kernel_line())
    }
}

/// The first lines of a summary: `<what>, Ricci: <variant>`, then the formulation unless it
/// is ccz4.
pub(crate) fn write_heading(
    f: &mut fmt::Formatter<'_>,
    what: &str,
    ricci: RicciArg,
    formulation: Formulation,
) -> fmt::Result {
    writeln!(f, "{what}, Ricci: {}", ricci.describe())?;
    if formulation != Formulation::CCZ4 {
        writeln!(f, "formulation: {formulation}")?;
    }
    Ok(())
}

/// The norms of each box of constraints with axes (box, [H, M1, M2, M3], x, y, z), and over
/// all boxes together.
#[must_use]
pub fn norms(c: &Array5<f64>) -> (Vec<Norms>, Norms) {
    norms_of(&box_sums(c), c.shape()[2..].iter().product())
}

/// Per box, the sums of squares and the max |.| of H, M1, M2, M3 (`[sq; 4]` then `[max; 4]`).
fn box_sums(c: &Array5<f64>) -> Vec<[f64; 8]> {
    c.axis_iter(Axis(0))
        .map(|b| {
            let mut v = [0.0; 8];
            for (k, comp) in b.axis_iter(Axis(0)).enumerate().take(4) {
                let (sq, mx) = comp.iter().fold((0.0_f64, 0.0_f64), |(sq, mx), &x| {
                    (sq + x * x, nan_max(mx, x.abs()))
                });
                (v[k], v[4 + k]) = (sq, mx);
            }
            v
        })
        .collect()
}

/// The norms of each box and of all together from [`box_sums`], `points` points per box (the
/// total adds the boxes' sums in box order).
fn norms_of(sums: &[[f64; 8]], points: usize) -> (Vec<Norms>, Norms) {
    let mut total = [0.0_f64; 4];
    let mut all_max = [0.0_f64; 4];
    let per_box = sums
        .iter()
        .map(|v| {
            for k in 0..4 {
                total[k] += v[k];
                all_max[k] = nan_max(all_max[k], v[4 + k]);
            }
            Norms {
                rms: std::array::from_fn(|k| (v[k] / points.max(1) as f64).sqrt()),
                max: std::array::from_fn(|k| v[4 + k]),
            }
        })
        .collect();
    let count = (points * sums.len()).max(1) as f64;
    let all = Norms {
        rms: total.map(|s| (s / count).sqrt()),
        max: all_max,
    };
    (per_box, all)
}

/// `max(a, b)` that propagates NaN (`f64::max` would drop it).
fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// Reads and validates a GRTL box file of the 25 CCZ4 variables with boxes of `n³` points.
///
/// # Errors
/// [`CliError::Read`] if the file cannot be read or has the wrong size,
/// [`CliError::InvalidState`] if a value is not finite, χ ≤ 0 or the conformal metric is not
/// positive definite somewhere (the error names the first such point).
pub fn read_state(path: &Path, n: usize) -> Result<Boxes> {
    read_state_vars(path, n, &gr_core::CCZ4_VARS)
}

/// [`read_state`] of a file with the variables `vars` per point (in this order).
///
/// # Errors
/// As [`read_state`].
pub fn read_state_vars(path: &Path, n: usize, vars: &[&str]) -> Result<Boxes> {
    let boxes = grtl::read_with_vars(path, n, vars).map_err(|source| CliError::Read {
        path: path.into(),
        source,
    })?;
    let origin = path.display().to_string();
    validate::check_finite(&boxes, &origin)
        .and_then(|()| validate::check_constraint_inputs(&boxes, &origin))
        .map_err(|source| CliError::InvalidState {
            path: path.into(),
            source,
        })?;
    Ok(boxes)
}

/// Runs `gr constraints` on a GRTL box file ([`run_boxes`]) or on the levels of a plotfile
/// or HDF5 file ([`run_levels`]), writing the summary to `out`.
///
/// # Errors
/// Those of [`run_boxes`] and [`run_levels`].
/// On several ranks (`comm`) the boxes of a GRTL box file, or those each level is cut
/// into, are split over them, with the same report and output file as on one rank.
pub fn run(args: &ConstraintsArgs, comm: &Comm, out: &mut dyn Write) -> Result<()> {
    match args.state.format() {
        Format::Dat => run_boxes(args, comm, out).map(drop),
        Format::Plotfile | Format::Hdf5 => run_levels(args, comm, out).map(drop),
    }
}

/// `gr constraints` on a GRTL box file: opens the device, reads and validates the input,
/// computes H and M_i (timed alone; on several ranks, of this rank's boxes, the others' norms
/// and, for `-o`, values gathered), writes the `.npy` file if asked (rank 0), and writes the
/// summary to `out`.
///
/// # Errors
/// [`CliError::Read`], [`CliError::InvalidState`], [`CliError::Compute`],
/// [`CliError::Write`] (the `.npy` file) or [`CliError::Report`] (writing to `out`).
pub fn run_boxes(
    args: &ConstraintsArgs,
    comm: &Comm,
    out: &mut dyn Write,
) -> Result<ConstraintsReport> {
    let (device, device_line) = args.state.open_device()?;
    let dx = args.state.dx()?;
    let boxes = args.state.read()?;
    let call = args.state.call(device, false)?;
    let local = local_boxes(comm, &boxes);
    let start = Instant::now();
    let c = call.forward(&local, dx);
    let kernel_time = start.elapsed();
    let compute_err = |source| CliError::Compute {
        path: args.state.input.clone(),
        source,
    };
    let c = c.map_err(compute_err)?;
    let points = c.shape()[2..].iter().product();
    let sums = comm.all_gather_rows(&box_sums(&c));
    if let Some(path) = &args.output {
        if Format::of_path(path) != Format::Dat || path.extension().is_none_or(|e| e != "npy") {
            return Err(CliError::Write {
                path: path.clone(),
                source: GrError::InvalidParameter {
                    name: "-o".into(),
                    why: "the constraints of a GRTL box file are written as a .npy file".into(),
                },
            });
        }
        let all = gather_boxes(comm, c, "the constraints gathered from the ranks")
            .map_err(compute_err)?;
        if comm.is_root() {
            npy::write_interior_outputs(path, &all).map_err(|source| CliError::Write {
                path: path.clone(),
                source,
            })?;
        }
    }
    let (per_box, all) = norms_of(&sums, points);
    let report = ConstraintsReport {
        input: args.state.input.clone(),
        n: args.state.box_size,
        dx,
        ricci: args.state.ricci,
        formulation: args.state.formulation,
        per_box,
        all,
        points: sums.len() * points,
        kernel_time,
        threads: rayon::current_num_threads(),
        device: device_line,
        output: args.output.clone(),
    };
    write!(out, "{report}").map_err(CliError::Report)?;
    Ok(report)
}

/// What `gr constraints` computed on levels, with [`fmt::Display`] as the summary.
#[derive(Clone, Debug)]
pub struct LevelsReport {
    /// The input file.
    pub input: PathBuf,
    /// Its format.
    pub format: Format,
    /// The Ricci variant.
    pub ricci: RicciArg,
    /// The formulation.
    pub formulation: Formulation,
    /// The constraints and what was done per level.
    pub result: LevelOutputs,
    /// Norms per level over the cells with a value.
    pub norms: Vec<Norms>,
    /// Per level and component (H, M1, M2, M3), the largest |ours − the file's own| over the
    /// cells with a value, divided by the file's max |.| of the component on the level, when
    /// the file has `Ham` and `Mom1..3`.
    pub agreement: Vec<Option<[f64; 4]>>,
    /// Time to read the file.
    pub read_time: Duration,
    /// Where the kernel ran.
    pub device: String,
    /// The file written, if any.
    pub output: Option<PathBuf>,
}

impl fmt::Display for LevelsReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let h = &self.result.outputs;
        let what = format!(
            "{} ({:?}): {} level(s), t = {}",
            self.input.display(),
            self.format,
            h.levels.len(),
            h.time
        );
        write_heading(f, &what, self.ricci, self.formulation)?;
        writeln!(
            f,
            "rms and max |.| over the cells with a value; a cell has none (NaN) where its stencil reaches beyond the level's data"
        )?;
        write!(
            f,
            "{:>5} {:>9} {:>9} {:>8}",
            "level", "dx", "cells", "no value"
        )?;
        Norms::write_header(f)?;
        for ((run, nm), lev) in self.result.runs.iter().zip(&self.norms).zip(&h.levels) {
            write!(
                f,
                "{:>5} {:>9} {:>9} {:>8}",
                run.level, lev.dx, run.cells, run.nan_cells
            )?;
            nm.write_row(f)?;
        }
        for (run, agree) in self.result.runs.iter().zip(&self.agreement) {
            if let Some(a) = agree {
                writeln!(
                    f,
                    "level {}: max |ours - the file's own| / the file's max |.| on the level: Ham {:.2e}, Mom1 {:.2e}, Mom2 {:.2e}, Mom3 {:.2e}",
                    run.level, a[0], a[1], a[2], a[3]
                )?;
            }
            if run.coarse_points > 0 {
                writeln!(
                    f,
                    "level {}: {} box points filled from level {} (--fill-from-coarse)",
                    run.level,
                    run.coarse_points,
                    run.level.saturating_sub(1)
                )?;
            }
        }
        if let Some(p) = &self.output {
            writeln!(
                f,
                "wrote {}: Ham, Mom1, Mom2, Mom3 on the levels above",
                p.display()
            )?;
        }
        writeln!(f, "device: {}", self.device)?;
        let boxes: usize = self.result.runs.iter().map(|r| r.boxes).sum();
        let cut: Duration = self.result.runs.iter().map(|r| r.cut_time).sum();
        let kernel: Duration = self.result.runs.iter().map(|r| r.kernel_time).sum();
        writeln!(
            f,
            "read: {:.3} s; cut into {boxes} boxes and checked: {:.3} s; kernel: {:.3} s",
            self.read_time.as_secs_f64(),
            cut.as_secs_f64(),
            kernel.as_secs_f64()
        )
    }
}

/// The norms over the non-NaN values of each level's four components.
fn level_norms(h: &Hierarchy) -> Vec<Norms> {
    h.levels
        .iter()
        .map(|l| {
            let (mut sq, mut max, mut n) = ([0.0_f64; 4], [0.0_f64; 4], 0_usize);
            for p in &l.patches {
                for (c, comp) in p.data.axis_iter(Axis(0)).enumerate().take(4) {
                    for &v in comp.iter().filter(|v| !v.is_nan()) {
                        sq[c] += v * v;
                        max[c] = max[c].max(v.abs());
                        n += usize::from(c == 0);
                    }
                }
            }
            Norms {
                rms: sq.map(|s| (s / n.max(1) as f64).sqrt()),
                max,
            }
        })
        .collect()
}

/// Per level and component (H, M1, M2, M3), the largest |ours − the file's| over the cells
/// with a value, relative to the file's max |.| of that component on the level, where the
/// input has `Ham` and `Mom1..3`.
fn agreement(input: &Hierarchy, levels: &[usize], ours: &Hierarchy) -> Vec<Option<[f64; 4]>> {
    let Ok(theirs) = input.select(&ccz4::CONSTRAINT_NAMES, "the comparison") else {
        return vec![None; levels.len()];
    };
    levels
        .iter()
        .zip(&ours.levels)
        .map(|(&l, mine)| {
            let (mut worst, mut max) = ([0.0_f64; 4], [0.0_f64; 4]);
            for (pm, pf) in mine.patches.iter().zip(&theirs.levels[l].patches) {
                for ((c, i, j, k), &b) in pf.data.indexed_iter() {
                    max[c] = max[c].max(b.abs());
                    let a = pm.data[(c, i, j, k)];
                    if !a.is_nan() {
                        worst[c] = worst[c].max((a - b).abs());
                    }
                }
            }
            Some(std::array::from_fn(|c| worst[c] / max[c]))
        })
        .collect()
}

/// `gr constraints` on the levels of a plotfile or HDF5 file: reads the file, computes H and
/// M_i on every selected level ([`Call::forward_levels_on`]: on several ranks, each its
/// share of the boxes), compares them with the file's own where it has them, writes them as
/// a plotfile or HDF5 file if asked (rank 0), and writes the summary to `out`.
///
/// # Errors
/// [`CliError::Read`], [`CliError::Compute`] (including a state that fails validation, named
/// by level, patch and cell), [`CliError::Write`] or [`CliError::Report`].
pub fn run_levels(
    args: &ConstraintsArgs,
    comm: &Comm,
    out: &mut dyn Write,
) -> Result<LevelsReport> {
    let (device, device_line) = args.state.open_device()?;
    let start = Instant::now();
    let (h, levels) = args.state.read_levels()?;
    let read_time = start.elapsed();
    let call = args.state.call(device, true)?;
    let origin = args.state.input.display().to_string();
    let result = call
        .forward_levels_on(&h, &levels, args.state.level_options(&call), &origin, comm)
        .map_err(|source| CliError::Compute {
            path: args.state.input.clone(),
            source,
        })?;
    if let Some(path) = args.output.as_ref().filter(|_| comm.is_root()) {
        write_hierarchy(path, Format::of_levels_output(path), &result.outputs)?;
    }
    let report = LevelsReport {
        input: args.state.input.clone(),
        format: args.state.format(),
        ricci: args.state.ricci,
        formulation: args.state.formulation,
        norms: level_norms(&result.outputs),
        agreement: agreement(&h, &levels, &result.outputs),
        result,
        read_time,
        device: device_line,
        output: args.output.clone(),
    };
    write!(out, "{report}").map_err(CliError::Report)?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn norms_rms_and_max() {
        // 2 boxes, 4 outputs, 1 x 1 x 2 points.
        let mut c = Array5::<f64>::zeros((2, 4, 1, 1, 2));
        c[[0, 0, 0, 0, 0]] = 3.0;
        c[[0, 0, 0, 0, 1]] = -4.0;
        c[[1, 2, 0, 0, 1]] = 2.0;
        let (per_box, all) = norms(&c);
        assert_eq!(per_box.len(), 2);
        assert!((per_box[0].rms[0] - (12.5_f64).sqrt()).abs() < 1e-15);
        assert_eq!(per_box[0].max[0], 4.0);
        assert_eq!(per_box[1].max[2], 2.0);
        assert!((per_box[1].rms[2] - 2.0_f64.sqrt()).abs() < 1e-15);
        assert!((all.rms[0] - (25.0_f64 / 4.0).sqrt()).abs() < 1e-15);
        assert_eq!(all.max, [4.0, 0.0, 2.0, 0.0]);
        c[[1, 3, 0, 0, 0]] = f64::NAN;
        assert!(norms(&c).1.max[3].is_nan());
    }
}
