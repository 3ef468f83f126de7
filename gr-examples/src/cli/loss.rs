//! `gr loss`: the constraint loss of a GRTL box file and its gradient.

use std::fmt;
use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;
use gr_core::loss::{Loss, LossReport};
use gr_core::parallel::{gather_boxes, local_boxes, Comm};
use gr_core::{npy, tiles, Boxes, GrError};
use ndarray::Axis;

use super::constraints::{write_heading, RicciArg, StateArgs};
use super::files::Format;
use super::{CliError, Result};
use crate::formulations::Formulation;

/// The description of the loss and of the outputs, shown by `--help`.
pub const OUTPUT_HELP: &str = "\
Loss: L = mean(H^2) + mean(M_i^2), exactly torch.mean(H*H) + torch.mean(M*M): the first mean
over the interior points, the second over the interior points and the three components of M_i
(the (N-4)^3 interior points of a box: 2 ghost points on each face). H and M_i are those of
`gr constraints` (GRChombo's formulas, 4th-order centred stencils, no cosmological constant).

Summary (stdout): per box b, its own loss L_b with mean(H^2) and mean(M^2), then the total
  total: L = <value>
which is the loss of all boxes together: the means run over every interior point of every box
(for boxes of one size, the mean of the per-box L_b). Numbers are printed to full precision.
A line `device: ...` says where the kernels ran (for --device gpu the adapter).

Gradient (--grad-out G.npy): dL/d(input) of the total L, a NumPy .npy file of float64
(little-endian, C order) of shape (boxes, N, N, N, 25) with axes (box, x, y, z, variable),
variables in GRTL order (chi, h11, h12, h13, h22, h23, h33, K, A11, ..., A33, Theta,
Gamma1..3, lapse, shift1..3, B1..3). It covers every point, ghost points included (the
stencils read them); it is 0 for Theta, lapse, shift and B, which H and M_i do not read.
Box b of it is dL_b/d(box b) divided by the number of boxes.

With --formulation (see `gr constraints --help`), H and M_i are the theory's and the input and
the gradient have 27 variables: the 25 above, then phi and Pi.";

/// The arguments of `gr loss`.
#[derive(Clone, Debug, Args)]
pub struct LossArgs {
    /// The state to read.
    #[command(flatten)]
    pub state: StateArgs,
    /// Write dL/d(input) of the total loss to this .npy file, shape (boxes, N, N, N, 25).
    #[arg(long, value_name = "G.npy")]
    pub grad_out: Option<PathBuf>,
}

/// What `gr loss` computed, with [`fmt::Display`] as the summary.
#[derive(Clone, Debug)]
pub struct LossCliReport {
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
    /// The loss of every box and of all boxes together.
    pub loss: LossReport,
    /// The gradient file written, if any.
    pub grad_out: Option<PathBuf>,
    /// Wall time of the loss (and of its gradient, if one was written), without the file I/O.
    pub time: Duration,
    /// Worker threads (rayon's global pool: `RAYON_NUM_THREADS` or all cores).
    pub threads: usize,
    /// Where the kernels ran, as [`gr_core::Device::open`] describes it (for the GPU: the
    /// adapter).
    pub device: String,
}

impl fmt::Display for LossCliReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let nb = self.loss.per_box.len();
        let ni = self.n.saturating_sub(4);
        let what = format!(
            "{}: {nb} box(es) of {}^3 points, dx = {}",
            self.input.display(),
            self.n,
            self.dx
        );
        write_heading(f, &what, self.ricci, self.formulation)?;
        writeln!(
            f,
            "L = mean(H^2) + mean(M_i^2), per box over its {ni}^3 interior points (M: and its 3 components)"
        )?;
        writeln!(
            f,
            "{:>5} {:>24} {:>24} {:>24}",
            "box", "L", "mean(H^2)", "mean(M^2)"
        )?;
        for (b, t) in self.loss.per_box.iter().enumerate() {
            writeln!(
                f,
                "{b:>5} {:>24e} {:>24e} {:>24e}",
                t.loss, t.mean_h2, t.mean_m2
            )?;
        }
        let t = &self.loss.total;
        writeln!(
            f,
            "total: L = {:e} (mean(H^2) = {:e}, mean(M^2) = {:e})",
            t.loss, t.mean_h2, t.mean_m2
        )?;
        writeln!(
            f,
            "the total is the loss of all boxes together: the means over all {} interior points of the {nb} box(es)",
            nb * self.loss.interior_points
        )?;
        if let Some(p) = &self.grad_out {
            writeln!(
                f,
                "wrote {}: dL(total)/d(input), shape ({nb}, {n}, {n}, {n}, {nv}), axes (box, x, y, z, variable), variables in GRTL order",
                p.display(),
                n = self.n,
                nv = self.formulation.vars().len()
            )?;
        }
        writeln!(f, "device: {}", self.device)?;
        writeln!(f, "threads: {}", self.threads)?;
        let what = if self.grad_out.is_some() {
            "loss and gradient"
        } else {
            "loss"
        };
        writeln!(f, "time: {what} in {:.6} s", self.time.as_secs_f64())
    }
}

/// Runs `gr loss`: opens the device, reads and validates the input, computes the loss per box and in total
/// (and, with `--grad-out`, the gradient of the total by the generated adjoint, written as
/// `.npy`), and writes the summary to `out`.
///
/// # Errors
/// [`CliError::Read`], [`CliError::InvalidState`], [`CliError::Compute`],
/// [`CliError::Write`] (the `.npy` file) or [`CliError::Report`] (writing to `out`).
///
/// On several ranks (`comm`) the boxes of a GRTL box file, or those each level is cut into,
/// are split over them and the report and gradient are the same as on one rank
/// ([`Loss::report_distributed`], [`Loss::with_gradient_distributed`]).
pub fn run(args: &LossArgs, comm: &Comm, out: &mut dyn Write) -> Result<()> {
    match args.state.format() {
        Format::Dat => run_boxes(args, comm, out).map(drop),
        Format::Plotfile | Format::Hdf5 => run_levels(args, comm, out),
    }
}

/// `gr loss` on a GRTL box file (see [`run`]), its boxes split over the ranks of `comm`.
///
/// # Errors
/// As [`run`].
pub fn run_boxes(args: &LossArgs, comm: &Comm, out: &mut dyn Write) -> Result<LossCliReport> {
    let (device, device_line) = args.state.open_device()?;
    let dx = args.state.dx()?;
    let boxes = args.state.read()?;
    let compute_err = |source| CliError::Compute {
        path: args.state.input.clone(),
        source,
    };
    let loss = Loss::new(args.state.call(device, false)?).map_err(compute_err)?;
    let start = Instant::now();
    let local = local_boxes(comm, &boxes);
    let (report, grad) = if args.grad_out.is_some() {
        loss.with_gradient_distributed(&local, dx, comm)
            .map(|(r, g)| (r, Some(g)))
    } else {
        loss.report_distributed(&local, dx, comm).map(|r| (r, None))
    }
    .map_err(compute_err)?;
    let time = start.elapsed();
    if let (Some(path), Some(grad)) = (&args.grad_out, grad) {
        let grad = gather_boxes(comm, grad, "the gradient gathered from the ranks")
            .map_err(compute_err)?;
        if comm.is_root() {
            npy::write_gradient(path, &grad).map_err(|source| CliError::Write {
                path: path.clone(),
                source,
            })?;
        }
    }
    let report = LossCliReport {
        input: args.state.input.clone(),
        n: args.state.box_size,
        dx,
        ricci: args.state.ricci,
        formulation: args.state.formulation,
        loss: report,
        grad_out: args.grad_out.clone(),
        time,
        threads: rayon::current_num_threads(),
        device: device_line,
    };
    write!(out, "{report}").map_err(CliError::Report)?;
    Ok(report)
}

/// `gr loss` on the levels of a plotfile or HDF5 file: per level, the loss of the boxes the
/// level is cut into whose every interior point has its stencil inside the level's data
/// (with `--fill-from-coarse`, also the data filled from the coarser level); the other boxes
/// are left out, and the summary says how many.
///
/// # Errors
/// As [`run`], and [`CliError::Compute`] for `--grad-out` (the gradient is written for GRTL
/// box files only) or a level with no such box.
pub fn run_levels(args: &LossArgs, comm: &Comm, out: &mut dyn Write) -> Result<()> {
    let (device, device_line) = args.state.open_device()?;
    let compute_err = |source| CliError::Compute {
        path: args.state.input.clone(),
        source,
    };
    if args.grad_out.is_some() {
        return Err(compute_err(GrError::InvalidParameter {
            name: "--grad-out".into(),
            why: "the gradient is written for GRTL box files (.dat) only".into(),
        }));
    }
    let (h, levels) = args.state.read_levels()?;
    let call = args.state.call(device, true)?;
    let opts = args.state.level_options(&call);
    let g = call.kernel().info().ghost();
    let inputs = call.kernel().info().inputs;
    let loss = Loss::new(call).map_err(compute_err)?;
    writeln!(
        out,
        "{}: L = mean(H^2) + mean(M_i^2) per level, over the boxes of {}^3 points whose stencils stay inside the level's data",
        args.state.input.display(),
        args.state.box_size
    )
    .map_err(CliError::Report)?;
    writeln!(
        out,
        "{:>5} {:>9} {:>12} {:>24} {:>24} {:>24}",
        "level", "dx", "boxes used", "L", "mean(H^2)", "mean(M^2)"
    )
    .map_err(CliError::Report)?;
    for l in levels {
        let lb = tiles::cut(&h, l, opts.box_interior, g, opts.fill, Some(inputs))
            .map_err(compute_err)?;
        let valid = lb.valid_interior(g);
        let keep: Vec<usize> = (0..lb.tiles.len())
            .filter(|&b| valid.index_axis(Axis(0), b).iter().all(|&v| v))
            .collect();
        if keep.is_empty() {
            return Err(compute_err(GrError::InvalidParameter {
                name: format!("level {l}"),
                why: format!(
                    "none of its {} boxes of {}^3 points has its stencils inside the level's data (try a smaller --box-size or --fill-from-coarse)",
                    lb.tiles.len(),
                    args.state.box_size
                ),
            }));
        }
        let boxes = Boxes::new(lb.boxes.data.select(Axis(0), &keep), lb.boxes.vars.clone())
            .map_err(compute_err)?;
        let r = loss
            .report_distributed(&local_boxes(comm, &boxes), lb.dx, comm)
            .map_err(compute_err)?;
        let t = r.total;
        writeln!(
            out,
            "{l:>5} {:>9} {:>12} {:>24e} {:>24e} {:>24e}",
            lb.dx,
            format!("{} of {}", keep.len(), lb.tiles.len()),
            t.loss,
            t.mean_h2,
            t.mean_m2
        )
        .map_err(CliError::Report)?;
    }
    writeln!(out, "device: {device_line}").map_err(CliError::Report)?;
    Ok(())
}
