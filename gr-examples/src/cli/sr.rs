//! `gr sr`: the super-resolution example ([`crate::sr`]): train, evaluate, apply.

use std::io::Write;
use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};
use gr_core::{grtl, GrError};
use gr_nn::Params;

use super::{CliError, Result};
use crate::sr::config::RunConfig;
use crate::sr::eval::{self, EvalSetup};
use crate::sr::model::SrModel;
use crate::sr::train::Trainer;
use crate::sr::SrError;

/// The subcommands of `gr sr`.
#[derive(Clone, Debug, Subcommand)]
pub enum SrCommand {
    /// Train a model, then print the table of normalised L_GR per mass change.
    ///
    /// Generates the training data (no download), trains with the schedule of the config
    /// file (L1 warm start, Adam and L-BFGS on L_GR), writing checkpoint.safetensors,
    /// metrics.csv, model.safetensors, config.toml and training.png to the run directory,
    /// then evaluates at the config's masses (eval.csv, h_slice_*.png). Without --config
    /// the built-in default run is used: a short but real training.
    Train(TrainArgs),
    /// Evaluate a trained model: normalised L_GR per mass change, with test-time projection.
    Eval(EvalArgs),
    /// Correct a GRTL box file with a trained model and write the result.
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
    /// The GRTL box file to correct: the model's variables per point (the 25 CCZ4 variables,
    /// then `phi` and `Pi` for a model trained on a scalar-field formulation).
    #[arg(value_name = "INPUT.dat")]
    pub input: PathBuf,
    /// Grid spacing of the input.
    #[arg(long, value_name = "DX", value_parser = super::positive_f64)]
    pub dx: f64,
    /// Points per box edge of the input, ghosts included.
    #[arg(long, value_name = "N", default_value_t = 16, value_parser = super::box_size)]
    pub box_size: usize,
    /// The corrected GRTL box file to write (boxes of the interpolated size).
    #[arg(short, long, value_name = "OUT.dat")]
    pub output: PathBuf,
    /// L-BFGS iterations of test-time constraint projection after the model (0: none).
    #[arg(long, value_name = "K", default_value_t = 0)]
    pub project: usize,
}

/// Runs `gr sr ...`.
///
/// # Errors
/// [`CliError::Sr`] with the cause.
pub fn run(cmd: &SrCommand, out: &mut dyn Write) -> Result<()> {
    match cmd {
        SrCommand::Train(a) => train(a, out),
        SrCommand::Eval(a) => evaluate(a, out),
        SrCommand::Apply(a) => apply(a, out),
    }
}

fn report(out: &mut dyn Write, text: &str) -> Result<()> {
    out.write_all(text.as_bytes()).map_err(CliError::Report)
}

fn train(a: &TrainArgs, out: &mut dyn Write) -> Result<()> {
    let mut config = match &a.config {
        Some(p) => RunConfig::load(p)?,
        None => RunConfig::default(),
    };
    if let Some(dir) = &a.out {
        config.out_dir.clone_from(dir);
    }
    let mut t = Trainer::new(config.clone(), a.resume)?;
    report(
        out,
        &format!(
            "training: {} boxes of {}^3 at dx = {}, factor {}, {} parameters, {} steps -> {}\n",
            t.sample().coarse.n_boxes(),
            t.sample().coarse.n(),
            config.data.region.dx,
            config.model.factor,
            t.params().num_elements(),
            t.total_steps(),
            config.out_dir.display()
        ),
    )?;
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
    let rows = run_eval(
        t.model(),
        t.params(),
        &config,
        config.eval.projection_iterations,
    )?;
    report(out, &eval::table(&rows))
}

fn run_eval(
    model: &SrModel,
    params: &Params,
    config: &RunConfig,
    projection_iterations: usize,
) -> Result<Vec<eval::EvalRow>> {
    let physics = config.data.physics()?;
    let setup = EvalSetup {
        scenario: &config.data.scenario,
        region: &config.data.region,
        train_mass: config.data.mass,
        physics: &physics,
        projection_iterations,
    };
    Ok(eval::evaluate(
        model,
        params,
        &setup,
        &config.eval.masses,
        &config.out_dir,
    )?)
}

/// The configuration and parameters of a trained model in `dir`.
fn load_model(dir: &Path) -> Result<(RunConfig, SrModel, Params)> {
    let mut config = RunConfig::load(&dir.join("config.toml"))?;
    config.out_dir = dir.to_path_buf();
    let model = SrModel::new(config.model.clone(), config.data.physics()?.vars().len())?;
    let params = Params::load(&dir.join("model.safetensors")).map_err(crate::sr::SrError::from)?;
    model.check_params(&params)?;
    Ok((config, model, params))
}

fn evaluate(a: &EvalArgs, out: &mut dyn Write) -> Result<()> {
    let (config, model, params) = load_model(&a.model)?;
    let k = a
        .projection_iterations
        .unwrap_or(config.eval.projection_iterations);
    let rows = run_eval(&model, &params, &config, k)?;
    report(out, &eval::table(&rows))
}

fn apply(a: &ApplyArgs, out: &mut dyn Write) -> Result<()> {
    let (config, model, params) = load_model(&a.model)?;
    let read_err = |source: GrError| CliError::Read {
        path: a.input.clone(),
        source,
    };
    let physics = config.data.physics()?;
    let coarse = grtl::read_with_vars(&a.input, a.box_size, &physics.vars()).map_err(read_err)?;
    let (mut y, x) = model.apply(&params, &coarse)?;
    let dx = model.output_dx(a.dx);
    let loss = |b: &gr_core::Boxes| match physics.report(b, dx) {
        Ok(r) => Ok(r.total.loss),
        Err(SrError::Core(source)) => Err(CliError::Compute {
            path: a.input.clone(),
            source,
        }),
        Err(e) => Err(e.into()),
    };
    let base = loss(&x)?;
    let l_model = loss(&y)?;
    let mut text = format!(
        "L_GR: interpolation {base:.4e}, model {l_model:.4e} (x {:.3e})\n",
        l_model / base
    );
    if a.project > 0 {
        let (start, from_model) = eval::projection_start(&y, &x, l_model, base);
        if !from_model {
            text.push_str("the projection starts from the interpolation (lower L_GR)\n");
        }
        y = eval::project(start, dx, &physics, base, a.project)?;
        let l = loss(&y)?;
        text.push_str(&format!(
            "after {} projection iterations: {l:.4e} (x {:.3e})\n",
            a.project,
            l / base
        ));
    }
    grtl::write(&a.output, &y).map_err(|source| CliError::Write {
        path: a.output.clone(),
        source,
    })?;
    text.push_str(&format!(
        "wrote {} boxes of {}^3 at dx = {dx} to {}\n",
        y.n_boxes(),
        y.n(),
        a.output.display()
    ));
    report(out, &text)
}
