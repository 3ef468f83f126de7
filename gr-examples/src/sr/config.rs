//! The configuration of a super-resolution run, read from a TOML file (`gr sr train --config
//! FILE.toml`). Every section and key is optional; what is left out takes the value of
//! [`RunConfig::default`] (a short run that the README's first command performs). See the
//! README's `gr sr` section and `configs/sr-paper.toml` for the file format.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::data::{Region, Scenario};
use super::model::{Mask, ModelConfig};
use super::physics::Physics;
use super::{Result, SrError};
use crate::formulations::Formulation;
use gr_core::ccz4::Ricci;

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
    /// The spacetime family.
    pub scenario: Scenario,
    /// Total mass of the training data.
    pub mass: f64,
    /// The boxes.
    pub region: Region,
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
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            scenario: Scenario::default(),
            mass: PAPER_MASSES[0],
            region: Region::default(),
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

/// The evaluation: normalised `L_GR` of the model per mass, with and without test-time
/// projection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// The masses to evaluate (the first is taken as in-distribution when it equals the
    /// training mass).
    pub masses: Vec<f64>,
    /// L-BFGS iterations of the test-time constraint projection (0: none).
    pub projection_iterations: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            masses: PAPER_MASSES.to_vec(),
            projection_iterations: 20,
        }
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
        if t.labelled_boxes > nb {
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
