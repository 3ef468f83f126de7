//! `gr sr`: the super-resolution example ([`crate::sr`]): train, evaluate, apply.

use std::io::Write;
use std::path::PathBuf;

use clap::{Args, Subcommand};
use gr_core::parallel::{gather_boxes, local_boxes, Comm};
use gr_core::{grtl, Boxes, GrError};
use gr_nn::Params;

use super::files::{write_hierarchy, Format};
use super::{CliError, Result};
use crate::sr::config::{EvalFile, RunConfig};
use crate::sr::eval::{self, EvalSetup, FileEvalSetup};
use crate::sr::levels::{self, Source};
use crate::sr::model::SrModel;
use crate::sr::physics::Physics;
use crate::sr::train::{load_run, Trainer};
use crate::sr::SrError;

/// The subcommands of `gr sr`.
#[derive(Clone, Debug, Subcommand)]
pub enum SrCommand {
    /// Train a model, then print the table of normalised L_GR per mass change or file.
    ///
    /// Generates the training data (no download) or cuts them from the level of the
    /// config's plotfiles or HDF5 files (data.source, data.files, data.level; it prints how
    /// many boxes each file gave and how many were excised), trains with the schedule of the
    /// config file (L1 warm start, Adam and L-BFGS on L_GR), writing checkpoint.safetensors,
    /// metrics.csv, model.safetensors, config.toml and training.png to the run directory,
    /// then evaluates at the config's masses or files (eval.csv, h_slice_*.png). Without
    /// --config the built-in default run is used: a short but real training.
    Train(TrainArgs),
    /// Evaluate a trained model: normalised L_GR per mass change (analytic data) or per file
    /// (simulation output), with test-time projection.
    Eval(EvalArgs),
    /// Correct a GRTL box file, or a level of a plotfile or HDF5 file, with a trained model and
    /// write the result.
    ///
    /// A GRTL box file (.dat, needs --dx) is read as the model's coarse boxes and written as
    /// the corrected boxes. A plotfile or HDF5 file is cut as the model's training data were
    /// (data.level, data.coarse, data.reflect, data.region.box_size, data.stride,
    /// data.excise_chi of its config.toml), and OUT is the file's coarser levels followed by
    /// the corrected level on the file's own patches: the model's values where one of its
    /// boxes covers a cell, NaN at the cells no box covers (excised boxes included).
    Apply(ApplyArgs),
}

/// The arguments of `gr sr train`.
#[derive(Clone, Debug, Args)]
pub struct TrainArgs {
    /// The run's TOML file (see the README); keys left out take the defaults.
    #[arg(long, value_name = "FILE.toml")]
    pub config: Option<PathBuf>,
    /// The run directory (overrides `out_dir` of the file).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Continue from the checkpoint in the run directory (same configuration).
    #[arg(long)]
    pub resume: bool,
}

/// The arguments of `gr sr eval`.
#[derive(Clone, Debug, Args)]
pub struct EvalArgs {
    /// The run directory of a trained model (config.toml and model.safetensors).
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// L-BFGS iterations of the test-time projection (default: the config's).
    #[arg(long, value_name = "K")]
    pub projection_iterations: Option<usize>,
}

/// The arguments of `gr sr apply`.
#[derive(Clone, Debug, Args)]
pub struct ApplyArgs {
    /// The run directory of a trained model (config.toml and model.safetensors).
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// The GRTL box file to correct (the model's variables per point: the 25 CCZ4 variables,
    /// then `phi` and `Pi` for a model trained on a scalar-field formulation), or a plotfile
    /// folder or HDF5 file whose level data.level to correct.
    #[arg(value_name = "INPUT")]
    pub input: PathBuf,
    /// The input's format [default: from the path: a folder is a plotfile, .h5 or .hdf5 an
    /// HDF5 file, anything else a GRTL box file].
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// Grid spacing of a GRTL box file (levels carry their own).
    #[arg(long, value_name = "DX", value_parser = super::positive_f64)]
    pub dx: Option<f64>,
    /// Points per box edge of a GRTL box file, ghosts included (a level is cut into boxes of
    /// the model's data.region.box_size).
    #[arg(long, value_name = "N", default_value_t = 16, value_parser = super::box_size)]
    pub box_size: usize,
    /// What to write: the corrected GRTL box file (boxes of the interpolated size) or, for a
    /// level, a plotfile folder (or an HDF5 file: .h5, .hdf5).
    #[arg(short, long, value_name = "OUT")]
    pub output: PathBuf,
    /// L-BFGS iterations of test-time constraint projection after the model (0: none; not
    /// under mpirun with several ranks).
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub project: usize,
}

/// Runs `gr sr ...`.
///
/// # Errors
/// [`CliError::Sr`] with the cause.
pub fn run(cmd: &SrCommand, comm: &Comm, out: &mut dyn Write) -> Result<()> {
    match cmd {
        SrCommand::Train(a) => train(a, comm, out),
        SrCommand::Eval(a) => evaluate(a, comm, out),
        SrCommand::Apply(a) => apply(a, comm, out),
    }
}

fn report(out: &mut dyn Write, text: &str) -> Result<()> {
    out.write_all(text.as_bytes()).map_err(CliError::Report)
}

fn train(a: &TrainArgs, comm: &Comm, out: &mut dyn Write) -> Result<()> {
    let mut config = match &a.config {
        Some(p) => RunConfig::load(p)?,
        None => RunConfig::default(),
    };
    if let Some(dir) = &a.out {
        config.out_dir.clone_from(dir);
    }
    let mut t = Trainer::new(config.clone(), a.resume, comm)?;
    let mut text = format!(
        "ranks: {}; device: {}; convolutions: {}\n",
        comm.size(),
        gr_core::Device::Cpu.open().map_err(SrError::from)?,
        gr_nn::ConvBackend::Auto
            .resolve()
            .map_err(SrError::from)?
            .name()
    );
    for (path, counts) in t.file_counts() {
        text.push_str(&format!(
            "{} level {}: {counts}\n",
            path.display(),
            config.data.level
        ));
    }
    text.push_str(&format!(
        "training: {} boxes of {}^3 at dx = {}, factor {}, {} parameters, {} steps -> {}\n",
        t.sample().coarse.n_boxes(),
        t.sample().coarse.n(),
        t.sample().fine_dx * config.model.factor as f64,
        config.model.factor,
        t.params().num_elements(),
        t.total_steps(),
        config.out_dir.display()
    ));
    report(out, &text)?;
    t.run()?;
    if let Some(m) = t.metrics().last() {
        report(
            out,
            &format!(
                "last step: L_GR/baseline {:.4e}, L1/baseline {:.4e}\n",
                m.gr, m.l1
            ),
        )?;
    }
    let table = run_eval(
        t.model(),
        t.params(),
        &config,
        config.eval.projection_iterations,
        comm,
    )?;
    report(out, &table)
}

/// The evaluation table of `config`: per mass (analytic data) or per file (the config's
/// eval.files, else its training files), and the files that gave no box.
fn run_eval(
    model: &SrModel,
    params: &Params,
    config: &RunConfig,
    projection_iterations: usize,
    comm: &Comm,
) -> Result<String> {
    let physics = config.data.physics()?;
    if !config.data.source.is_file() {
        let setup = EvalSetup {
            scenario: &config.data.scenario,
            region: &config.data.region,
            train_mass: config.data.mass,
            physics: &physics,
            projection_iterations,
            comm,
        };
        let rows = eval::evaluate(model, params, &setup, &config.eval.masses, &config.out_dir)?;
        return Ok(eval::table(&rows));
    }
    let training: Vec<EvalFile> = config
        .data
        .files
        .iter()
        .map(|p| EvalFile::of_path(p))
        .collect();
    let setup = FileEvalSetup {
        data: &config.data,
        files: if config.eval.files.is_empty() {
            &training
        } else {
            &config.eval.files
        },
        physics: &physics,
        projection_iterations,
        comm,
    };
    let r = eval::evaluate_files(model, params, &setup, &config.out_dir)?;
    let mut text = eval::table(&r.rows);
    for s in &r.skipped {
        text.push_str(&format!("not evaluated: {s}\n"));
    }
    Ok(text)
}

/// The configuration and parameters of a trained model in `dir`.
fn evaluate(a: &EvalArgs, comm: &Comm, out: &mut dyn Write) -> Result<()> {
    let (config, model, params) = load_run(&a.model)?;
    let k = a
        .projection_iterations
        .unwrap_or(config.eval.projection_iterations);
    let table = run_eval(&model, &params, &config, k, comm)?;
    report(out, &table)
}

/// `gr sr apply`: on several ranks each corrects its share of the boxes, rank 0 writes.
fn apply(a: &ApplyArgs, comm: &Comm, out: &mut dyn Write) -> Result<()> {
    if comm.is_parallel() && a.project > 0 {
        return Err(CliError::Usage(format!(
            "`gr sr apply --project {}` runs on one rank (the projection is one L-BFGS over all \
             the boxes): run it without mpirun, or without --project",
            a.project
        )));
    }
    let (config, model, params) = load_run(&a.model)?;
    let physics = config.data.physics()?;
    let run = Apply {
        args: a,
        model: &model,
        params: &params,
        physics: &physics,
        comm,
    };
    match Format::resolve(a.format, &a.input) {
        Format::Dat => run.boxes(out),
        format => run.level(format, &config, out),
    }
}

/// What `gr sr apply` works with.
struct Apply<'a> {
    args: &'a ApplyArgs,
    model: &'a SrModel,
    params: &'a Params,
    physics: &'a Physics,
    comm: &'a Comm,
}

impl Apply<'_> {
    /// `gr sr apply` on a GRTL box file.
    fn boxes(&self, out: &mut dyn Write) -> Result<()> {
        let a = self.args;
        let read_err = |source: GrError| CliError::Read {
            path: a.input.clone(),
            source,
        };
        let Some(dx) = a.dx else {
            return Err(read_err(GrError::InvalidParameter {
                name: "--dx".into(),
                why: "a GRTL box file needs its grid spacing (--dx DX)".into(),
            }));
        };
        let coarse =
            grtl::read_with_vars(&a.input, a.box_size, &self.physics.vars()).map_err(read_err)?;
        let dx = self.model.output_dx(dx);
        let (y, mut text) = self.correct(&coarse, dx)?;
        if self.comm.is_root() {
            grtl::write(&a.output, &y).map_err(|source| CliError::Write {
                path: a.output.clone(),
                source,
            })?;
        }
        text.push_str(&format!(
            "wrote {} boxes of {}^3 at dx = {dx} to {}\n",
            y.n_boxes(),
            y.n(),
            a.output.display()
        ));
        report(out, &text)
    }

    /// `gr sr apply` on a level of a plotfile or an HDF5 file.
    fn level(&self, format: Format, config: &RunConfig, out: &mut dyn Write) -> Result<()> {
        let a = self.args;
        let mut data = config.data.clone();
        data.source = if format == Format::Hdf5 {
            Source::Hdf5
        } else {
            Source::Plotfile
        };
        let interp = levels::need_interp(self.model.interp())?;
        let prepared = levels::prepare(&a.input, &data, self.physics)?;
        let cut = levels::cut(&prepared, &data, interp, data.excise_chi, data.mass)?;
        let (y, mut text) = self.correct(&cut.sample.coarse, cut.sample.fine_dx)?;
        let h = levels::corrected(&prepared, data.level, &cut.fine_boxes, &y)?;
        let fine = &h.levels[data.level];
        let total = fine.n_points();
        let set = fine
            .patches
            .iter()
            .map(|p| {
                p.data
                    .index_axis(ndarray::Axis(0), 0)
                    .iter()
                    .filter(|v| !v.is_nan())
                    .count()
            })
            .sum::<usize>();
        if self.comm.is_root() {
            write_hierarchy(&a.output, Format::of_path(&a.output), &h)?;
        }
        text.push_str(&format!(
            "{} level {}: {}\nwrote levels 0 to {} to {}: level {} corrected at {set} of its {total} cells (NaN at the others)\n",
            a.input.display(),
            data.level,
            cut.counts,
            data.level,
            a.output.display(),
            data.level
        ));
        report(out, &text)
    }

    /// The model's correction of `coarse` (output spacing `dx`), with the projection of
    /// `--project`, and the report of its constraint losses. On several ranks each corrects
    /// its [`Comm::shard`] of the boxes and every rank gets all of them (no projection).
    fn correct(&self, coarse: &Boxes, dx: f64) -> Result<(Boxes, String)> {
        let (a, comm) = (self.args, self.comm);
        let compute = |source| CliError::Compute {
            path: a.input.clone(),
            source,
        };
        let (y, x) = self.model.apply(self.params, &local_boxes(comm, coarse))?;
        let loss = |b: &Boxes| match self.physics.report_distributed(b, dx, comm) {
            Ok(r) => Ok(r.total.loss),
            Err(SrError::Core(source)) => Err(compute(source)),
            Err(e) => Err(e.into()),
        };
        let base = loss(&x)?;
        let l_model = loss(&y)?;
        let mut text = format!(
            "L_GR: interpolation {base:.4e}, model {l_model:.4e} (x {:.3e})\n",
            l_model / base
        );
        let data = gather_boxes(comm, y.data, "the corrected boxes gathered from the ranks")
            .map_err(compute)?;
        let mut y = Boxes::new(data, y.vars).map_err(compute)?;
        if a.project > 0 {
            let (start, from_model) = eval::projection_start(&y, &x, l_model, base);
            if !from_model {
                text.push_str("the projection starts from the interpolation (lower L_GR)\n");
            }
            y = eval::project(start, dx, self.physics, base, a.project)?;
            let l = loss(&y)?;
            text.push_str(&format!(
                "after {} projection iterations: {l:.4e} (x {:.3e})\n",
                a.project,
                l / base
            ));
        }
        Ok((y, text))
    }
}
