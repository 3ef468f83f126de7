//! The configuration of a super-resolution run, read from a TOML file (`gr sr train --config
//! FILE.toml`). Every section and key is optional; what is left out takes the value of
//! [`RunConfig::default`] (a short run that the README's first command performs). See the
//! README's `gr sr` section and `configs/sr-paper.toml` for the file format.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::data::{generate, Region, Sample, Scenario};
use super::levels::{self, Axis3, BoxCounts, CoarseFrom, Source};
use super::model::{Mask, ModelConfig};
use super::physics::Physics;
use super::{Result, SrError};
use crate::formulations::Formulation;
use gr_core::ccz4::Ricci;
use gr_core::Interp;

/// The masses of the paper: training `M = 0.4884`, and the out-of-distribution tests
/// `ΔM = 4, 10, 20, 41, 61 %`.
pub const PAPER_MASSES: [f64; 6] = [0.4884, 0.5084, 0.5384, 0.5884, 0.6884, 0.7884];

/// A whole run: data, model, training and evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Seed of the parameters and the masks (the run is deterministic given the seed).
    pub seed: u64,
    /// Where checkpoints, metrics, plots and the final model go.
    pub out_dir: PathBuf,
    /// The data.
    pub data: DataConfig,
    /// The model.
    pub model: ModelConfig,
    /// The training.
    pub train: TrainConfig,
    /// The evaluation after training.
    pub eval: EvalConfig,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            seed: 1,
            out_dir: PathBuf::from("sr-run"),
            data: DataConfig::default(),
            model: ModelConfig::default(),
            train: TrainConfig::default(),
            eval: EvalConfig::default(),
        }
    }
}

/// Which data to train on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// Where the data come from: the analytic `scenario` (the default) or simulation output
    /// (`plotfile`, `hdf5`: the level `level` of `files`, [`super::levels`]).
    pub source: Source,
    /// The spacetime family (`source = "analytic"`).
    pub scenario: Scenario,
    /// Total mass of the training data (with files: the mass the table's ΔM is taken from).
    pub mass: f64,
    /// The boxes: with files only `box_size` is used (the coarse boxes' cells per edge).
    pub region: Region,
    /// The simulation output to train on (`source = "plotfile"` or `"hdf5"`).
    pub files: Vec<PathBuf>,
    /// The level to super-resolve: its data are the truth.
    pub level: usize,
    /// Where the coarse boxes come from: the level restricted by averaging (`restrict`) or
    /// the file's next coarser level (`level`).
    pub coarse: CoarseFrom,
    /// Leave out the boxes where `χ` is below this anywhere (the punctures).
    pub excise_chi: Option<f64>,
    /// Axes whose low domain face is a reflective boundary of the simulation: the data are
    /// mirrored across it (GRTeclyn's z-symmetric runs: `["z"]`).
    pub reflect: Vec<Axis3>,
    /// Coarse cells between the first points of neighbouring boxes (default
    /// `box_size − 5`: neighbouring truth boxes abut).
    pub stride: Option<usize>,
    /// The Ricci tensor of the constraint loss (`metric` for every formulation but `ccz4`).
    #[serde(with = "ricci_name")]
    pub ricci: Ricci,
    /// The constraints of the loss: `ccz4` (vacuum, the paper) or a formulation with a
    /// scalar field, whose boxes carry `phi` and `Pi` after the 25 CCZ4 variables.
    pub formulation: Formulation,
    /// The formulation's parameters (over its defaults), e.g. `{ g2 = 0.5 }`.
    pub params: BTreeMap<String, f64>,
}

impl DataConfig {
    /// The constraints of the loss.
    ///
    /// # Errors
    /// [`SrError::Config`] for a bad formulation, Ricci or parameter combination.
    pub fn physics(&self) -> Result<Physics> {
        Physics::new(self.formulation, self.ricci, &self.params)
    }

    /// The training data: the scenario sampled at `mass` on `region` ([`generate`]), or the
    /// boxes cut from `files` ([`levels::training_sample`]) with how many each file gave
    /// (none for analytic data). `interp` is the model's.
    ///
    /// # Errors
    /// As [`generate`] and [`levels::training_sample`]; [`SrError::Config`] for files and no
    /// interpolation (factor 1).
    pub fn training_sample(
        &self,
        interp: Option<&Interp>,
        physics: &Physics,
    ) -> Result<(Sample, Vec<(PathBuf, BoxCounts)>)> {
        if !self.source.is_file() {
            let s = generate(&self.scenario, self.mass, &self.region, interp, physics)?;
            return Ok((s, Vec::new()));
        }
        levels::training_sample(self, levels::need_interp(interp)?, physics)
    }
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            source: Source::Analytic,
            scenario: Scenario::default(),
            mass: PAPER_MASSES[0],
            region: Region::default(),
            files: Vec::new(),
            level: 0,
            coarse: CoarseFrom::Restrict,
            excise_chi: None,
            reflect: Vec::new(),
            stride: None,
            ricci: Ricci::Evolved,
            formulation: Formulation::CCZ4,
            params: BTreeMap::new(),
        }
    }
}

/// The training schedule: an optional L1 warm start on labels, then the constraint loss.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Adam steps on `L1 = mean |y − truth|` first (the paper's warm start; 0: none).
    pub l1_steps: usize,
    /// Boxes with labels for the warm start (the first ones of the region).
    pub labelled_boxes: usize,
    /// Adam steps on the constraint loss `L_GR`, with no labels.
    pub gr_steps: usize,
    /// L-BFGS steps on `L_GR` after Adam (the paper switches to L-BFGS).
    pub lbfgs_steps: usize,
    /// L-BFGS iterations per step.
    pub lbfgs_iterations: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// Boxes per step (0: all).
    pub batch: usize,
    /// The training mask.
    pub mask: Mask,
    /// Steps between checkpoints (0: only at the end).
    pub checkpoint_every: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            l1_steps: 10,
            labelled_boxes: 1,
            gr_steps: 150,
            lbfgs_steps: 20,
            lbfgs_iterations: 20,
            lr: 3e-3,
            batch: 0,
            mask: Mask::default(),
            checkpoint_every: 20,
        }
    }
}

/// The evaluation: normalised `L_GR` of the model per mass (analytic data) or per file
/// (simulation output), with and without test-time projection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// The masses to evaluate (`data.source = "analytic"`; the first is taken as
    /// in-distribution when it equals the training mass).
    pub masses: Vec<f64>,
    /// The files to evaluate (`data.source = "plotfile"` or `"hdf5"`: the same level, coarse
    /// data and excision as the training data; default: the training files).
    pub files: Vec<EvalFile>,
    /// L-BFGS iterations of the test-time constraint projection (0: none).
    pub projection_iterations: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            masses: PAPER_MASSES.to_vec(),
            files: Vec::new(),
            projection_iterations: 20,
        }
    }
}

/// One file of the evaluation (`[[eval.files]]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalFile {
    /// The plotfile folder or HDF5 file.
    pub path: PathBuf,
    /// The row's name in the table (default: the path).
    #[serde(default)]
    pub label: String,
    /// The mass of the run (default: `massA` of the `params.txt` beside the file).
    #[serde(default)]
    pub mass: Option<f64>,
}

impl EvalFile {
    /// The file as an entry: its path, no label, the mass of its `params.txt`.
    #[must_use]
    pub fn of_path(path: &Path) -> Self {
        EvalFile {
            path: path.to_path_buf(),
            label: String::new(),
            mass: None,
        }
    }

    /// The label, or the path where none is given.
    #[must_use]
    pub fn name(&self) -> String {
        if self.label.is_empty() {
            self.path.display().to_string()
        } else {
            self.label.clone()
        }
    }

    /// The mass: given, else `massA` (GRTeclyn's `BinaryBH` parameter) of the `params.txt`
    /// in the folder that holds the file.
    ///
    /// # Errors
    /// [`SrError::Config`] naming the file if neither gives one.
    pub fn mass(&self) -> Result<f64> {
        if let Some(m) = self.mass {
            return Ok(m);
        }
        let params = self
            .path
            .parent()
            .map(|d| d.join("params.txt"))
            .unwrap_or_default();
        std::fs::read_to_string(&params)
            .ok()
            .and_then(|text| {
                text.lines().find_map(|l| {
                    let (k, v) = l.split_once('=')?;
                    (k.trim() == "massA").then(|| v.trim().parse::<f64>().ok())?
                })
            })
            .ok_or_else(|| {
                SrError::Config(format!(
                    "eval.files: give the mass of {} (mass = ...): {} has no massA",
                    self.path.display(),
                    params.display()
                ))
            })
    }
}

impl RunConfig {
    /// Reads a TOML file; keys left out take their default values.
    ///
    /// # Errors
    /// [`SrError::Io`] if the file cannot be read, [`SrError::Config`] (naming the file, the
    /// key and what was expected) if it does not parse.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| SrError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        let config: RunConfig = toml::from_str(&text)
            .map_err(|e| SrError::Config(format!("{}: {e}", path.display())))?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML (recorded in checkpoints).
    ///
    /// # Errors
    /// [`SrError::Config`] if it cannot be written (not expected).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| SrError::Config(format!("writing the config: {e}")))
    }

    /// Checks the values that the types do not.
    ///
    /// # Errors
    /// [`SrError::Config`] naming the key.
    pub fn validate(&self) -> Result<()> {
        let bad = |why: String| Err(SrError::Config(why));
        let t = &self.train;
        if !(t.lr.is_finite() && t.lr > 0.0) {
            return bad(format!("train.lr = {} must be finite and > 0", t.lr));
        }
        if t.l1_steps > 0 && t.labelled_boxes == 0 {
            return bad("train.l1_steps > 0 needs train.labelled_boxes >= 1".into());
        }
        let nb: usize = self.data.region.boxes.iter().product();
        if !self.data.source.is_file() && t.labelled_boxes > nb {
            return bad(format!(
                "train.labelled_boxes = {} but the region has {nb} boxes",
                t.labelled_boxes
            ));
        }
        if t.lbfgs_steps > 0 && t.lbfgs_iterations == 0 {
            return bad("train.lbfgs_iterations must be >= 1".into());
        }
        let physics = self.data.physics()?;
        self.data.scenario.check_physics(&physics)?;
        self.validate_files()?;
        if let Some(m) = self
            .eval
            .masses
            .iter()
            .find(|m| !(m.is_finite() && **m > 0.0))
        {
            return bad(format!("eval.masses: {m} must be finite and > 0"));
        }
        Ok(())
    }
}

impl RunConfig {
    /// The checks of a file source ([`RunConfig::validate`]).
    fn validate_files(&self) -> Result<()> {
        let bad = |why: String| Err(SrError::Config(why));
        let d = &self.data;
        if !d.source.is_file() {
            if !self.eval.files.is_empty() {
                return bad(
                    "eval.files needs data.source = \"plotfile\" or \"hdf5\" (the level, \
                     coarse data and excision are those of [data])"
                        .into(),
                );
            }
            return Ok(());
        }
        let Some(first) = d.files.first() else {
            return bad(format!(
                "data.source = {:?} needs data.files = [...]",
                d.source
            ));
        };
        let eval = self.eval.files.iter().map(|f| &f.path);
        if let Some(p) = d.files.iter().chain(eval).find(|p| !p.exists()) {
            return bad(format!(
                "data.files / eval.files: {} does not exist",
                p.display()
            ));
        }
        let at = format!("{} level {}", first.display(), d.level);
        if self.model.factor < 2 {
            return bad(format!(
                "model.factor = {}: data from files ({at}) need a factor of 2 or more",
                self.model.factor
            ));
        }
        if self.model.align_corners {
            return bad(format!(
                "model.align_corners = true, but the data of {at} are cell-centred: the \
                 interpolation's points must be the fine level's cells, set \
                 model.align_corners = false"
            ));
        }
        if d.coarse == CoarseFrom::Level && d.level == 0 {
            return bad(format!(
                "data.coarse = \"level\" needs a coarser level below data.level ({at})"
            ));
        }
        if let Some(c) = d.excise_chi {
            if !(c.is_finite() && c > 0.0) {
                return bad(format!("data.excise_chi = {c} must be finite and > 0"));
            }
        }
        if d.stride == Some(0) {
            return bad("data.stride must be >= 1".into());
        }
        Ok(())
    }
}

/// `ricci = "evolved" | "metric"` in the file.
mod ricci_name {
    use gr_core::ccz4::Ricci;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(r: &Ricci, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(match r {
            Ricci::Evolved => "evolved",
            Ricci::Metric => "metric",
        })
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Ricci, D::Error> {
        match String::deserialize(d)?.as_str() {
            "evolved" => Ok(Ricci::Evolved),
            "metric" => Ok(Ricci::Metric),
            other => Err(serde::de::Error::custom(format!(
                "ricci = {other:?}: expected \"evolved\" or \"metric\""
            ))),
        }
    }
}
