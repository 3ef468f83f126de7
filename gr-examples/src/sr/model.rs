//! The super-resolution model: `x = interpolate(coarse)`, `δx = CNN(x)`,
//! `y = x + m ⊙ s·δx`, with the CNN a stack of 3-D convolutions (kernel 3, padding `same`):
//! V → hidden, `hidden_layers` × (hidden → hidden), hidden → V, an activation between
//! layers, with V the variables of the boxes (25 for CCZ4, 27 with a scalar field). With
//! [`Inputs::Normalised`] the CNN reads standardised values and fourth differences of `x`
//! and the points' phases in the coarse cells, and `δx = unit ⊙ CNN(z, d, phases)`
//! ([`super::features`]).
//!
//! `m` is a training mask ([`Mask`]): "checkers" zeroes the points `(x, y, z)` with
//! `x ≡ y ≡ z ≡ shift (mod p)` (a sublattice of one point in `p³`, shift random per step),
//! "random" zeroes each point with probability `1/p³`. It acts on the three spatial axes of
//! every box and variable alike (not on the variable axis, which is what the reference code's
//! `[:, s::r, s::r, s::r]` on (batch, channel, x, y, z) arrays does by mistake). At inference
//! `m = 1`.

use std::sync::Arc;

use gr_core::interp::{Method, Weights};
use gr_core::rng::SplitMix64;
use gr_core::tape::{Tape, Var};
use gr_core::{Boxes, Interp};
use gr_nn::{Conv3d, Gelu, Module, Padding, Params, Relu, Sequential};
use ndarray::{Array5, ArrayD, Axis, IxDyn};
use serde::{Deserialize, Serialize};

use super::features::{normalised, Inputs};
use super::{Result, SrError};

/// The activation between convolutions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActivationKind {
    /// `max(x, 0)`.
    Relu,
    /// The exact (erf) GELU.
    #[default]
    Gelu,
}

/// Which interpolation makes `x` from the coarse boxes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InterpKind {
    /// PyInterpX's least-squares cubic stencils with exact `f64` weights.
    #[default]
    Exact,
    /// The same stencils with PyInterpX's `f32`-rounded weights.
    Pyinterpx,
    /// Tensor-product 4-point Lagrange (GRChombo's point interpolator).
    Lagrange4,
}

/// The architecture and the output map of the model (everything but its parameters).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Refinement factor `F` (1, 2 or 4; 1 corrects data at its own resolution).
    pub factor: usize,
    /// PyInterpX's `align_corners`.
    pub align_corners: bool,
    /// The interpolation.
    pub interpolation: InterpKind,
    /// Channels of the hidden layers (the paper: 64).
    pub hidden: usize,
    /// Hidden → hidden layers (the paper: 4).
    pub hidden_layers: usize,
    /// The activation.
    pub activation: ActivationKind,
    /// The scale `s` of the correction (the paper: 1e-4 or 1e-5; dimensionless with
    /// [`Inputs::Normalised`]).
    pub scale: f64,
    /// What the network reads ([`Inputs`]; the paper: `raw`).
    pub inputs: Inputs,
}

impl Default for ModelConfig {
    /// The built-in model of `gr sr train`: a small network (16 channels, 2 hidden layers)
    /// that reads [`Inputs::Normalised`], with `s = 0.01` (a correction of about 1% of the
    /// RMS fourth difference of each variable when the network's output is of order one).
    fn default() -> Self {
        ModelConfig {
            factor: 2,
            align_corners: false,
            interpolation: InterpKind::Exact,
            hidden: 16,
            hidden_layers: 2,
            activation: ActivationKind::Gelu,
            scale: 1e-2,
            inputs: Inputs::Normalised,
        }
    }
}

impl ModelConfig {
    /// The paper's model: 64 channels, 4 hidden layers, GELU, the raw interpolated boxes as
    /// input, `s = 1e-4` (match `s` to the interpolation error of the data: 1e-6 for this
    /// project's default region).
    #[must_use]
    pub fn paper() -> Self {
        ModelConfig {
            hidden: 64,
            hidden_layers: 4,
            scale: 1e-4,
            inputs: Inputs::Raw,
            ..ModelConfig::default()
        }
    }
}

/// The training mask `m`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Mask {
    /// No mask (`m = 1`).
    None,
    /// Zero the sublattice `x ≡ y ≡ z ≡ shift (mod period)`, with a random shift.
    Checkers {
        /// The period `p` (default 4).
        period: usize,
    },
    /// Zero each point with probability `1 / period³`.
    Random {
        /// The period `p`.
        period: usize,
    },
}

impl Default for Mask {
    fn default() -> Self {
        Mask::Checkers { period: 4 }
    }
}

impl Mask {
    /// The mask for boxes of `n³` points, shape `(1, 1, n, n, n)` (broadcast over boxes and
    /// variables), drawn with `rng`; `None` for [`Mask::None`].
    ///
    /// # Errors
    /// [`SrError::Config`] for a period of 0.
    pub fn draw(&self, n: usize, rng: &mut SplitMix64) -> Result<Option<Arc<ArrayD<f64>>>> {
        let shape = IxDyn(&[1, 1, n, n, n]);
        match *self {
            Mask::None => Ok(None),
            Mask::Checkers { period: 0 } | Mask::Random { period: 0 } => Err(SrError::Config(
                "mask period must be at least 1".to_string(),
            )),
            Mask::Checkers { period } => {
                let shift = (rng.next_u64() % period as u64) as usize;
                let on = |i: usize| i % period == shift;
                Ok(Some(Arc::new(ArrayD::from_shape_fn(shape, |ix| {
                    if on(ix[2]) && on(ix[3]) && on(ix[4]) {
                        0.0
                    } else {
                        1.0
                    }
                }))))
            }
            Mask::Random { period } => {
                let p = 1.0 / (period * period * period) as f64;
                Ok(Some(Arc::new(ArrayD::from_shape_fn(shape, |_| {
                    if rng.uniform(0.0, 1.0) < p {
                        0.0
                    } else {
                        1.0
                    }
                }))))
            }
        }
    }
}

/// What the network reads for given boxes `x` ([`SrModel::network_input`]): `x` itself
/// ([`Inputs::Raw`]) or the features and units of `x` ([`Inputs::Normalised`]), computed once
/// and reused by every [`SrModel::correct`] of the same boxes. The units are shared with the
/// tape's mask nodes rather than copied into each.
#[derive(Clone, Debug)]
pub struct NetworkInput(Option<(Array5<f64>, Arc<ArrayD<f64>>)>);

impl NetworkInput {
    /// The input of the boxes `idx` (along the box axis) of those it was computed for (the
    /// features of a box do not depend on the others).
    #[must_use]
    pub fn select(&self, idx: &[usize]) -> Self {
        NetworkInput(
            self.0
                .as_ref()
                .map(|(f, u)| (f.select(Axis(0), idx), Arc::new(u.select(Axis(0), idx)))),
        )
    }
}

/// The model: the interpolation, the network and the output scale.
pub struct SrModel {
    config: ModelConfig,
    interp: Option<Interp>,
    net: Sequential,
}

impl SrModel {
    /// The model of `config` for boxes of `vars` variables (its input and output channels).
    ///
    /// # Errors
    /// [`SrError::Config`] for a factor other than 1, 2, 4, no hidden channels or variables,
    /// or a scale that is not finite and > 0.
    pub fn new(config: ModelConfig, vars: usize) -> Result<Self> {
        if vars == 0 || config.hidden == 0 || !(config.scale.is_finite() && config.scale > 0.0) {
            return Err(SrError::Config(format!(
                "model: hidden = {} and the {vars} variables must be >= 1, scale = {} finite \
                 and > 0",
                config.hidden, config.scale
            )));
        }
        let interp = match config.factor {
            1 => None,
            2 | 4 => {
                let method = match config.interpolation {
                    InterpKind::Exact => Method::LeastSquares {
                        weights: Weights::Exact,
                    },
                    InterpKind::Pyinterpx => Method::LeastSquares {
                        weights: Weights::PyInterpX,
                    },
                    InterpKind::Lagrange4 => Method::Lagrange4,
                };
                Some(Interp::new(method, config.factor, config.align_corners)?)
            }
            f => {
                return Err(SrError::Config(format!(
                    "model: factor {f} is not supported (1, 2 or 4)"
                )))
            }
        };
        let conv = |i, o| Conv3d::new(i, o, 3, Padding::Same, true);
        let mut net = Sequential::new().push(conv(
            config.inputs.channels(vars, config.factor),
            config.hidden,
        )?);
        for k in 0..=config.hidden_layers {
            net = match config.activation {
                ActivationKind::Relu => net.push(Relu),
                ActivationKind::Gelu => net.push(Gelu),
            };
            let out = if k == config.hidden_layers {
                vars
            } else {
                config.hidden
            };
            net = net.push(conv(config.hidden, out)?);
        }
        Ok(SrModel {
            config,
            interp,
            net,
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The interpolation (`None` at factor 1).
    #[must_use]
    pub fn interp(&self) -> Option<&Interp> {
        self.interp.as_ref()
    }

    /// The network.
    #[must_use]
    pub fn net(&self) -> &Sequential {
        &self.net
    }

    /// Fresh parameters (PyTorch's default initialisation) from `seed`.
    #[must_use]
    pub fn init_params(&self, seed: u64) -> Params {
        self.net.init_params(seed)
    }

    /// Checks that `params` are the network's (names and shapes).
    ///
    /// # Errors
    /// [`SrError::Nn`] naming the first mismatch.
    pub fn check_params(&self, params: &Params) -> Result<()> {
        Ok(params.check(&self.net.params())?)
    }

    /// The grid spacing of the model's output for coarse spacing `dx`.
    #[must_use]
    pub fn output_dx(&self, dx: f64) -> f64 {
        self.interp.as_ref().map_or(dx, |i| i.output_dx(dx))
    }

    /// `x`: the coarse boxes interpolated to the output grid (the boxes themselves at factor
    /// 1).
    ///
    /// # Errors
    /// The errors of [`Interp::apply`] (boxes smaller than 6³).
    pub fn interpolate(&self, coarse: &Boxes) -> Result<Boxes> {
        match &self.interp {
            Some(i) => Ok(i.apply(coarse)?),
            None => Ok(coarse.clone()),
        }
    }

    /// What the network reads for the boxes `x` ([`NetworkInput`]).
    #[must_use]
    pub fn network_input(&self, x: &Boxes) -> NetworkInput {
        NetworkInput(match self.config.inputs {
            Inputs::Raw => None,
            Inputs::Normalised => {
                let (features, units) = normalised(x.data.view(), self.config.factor);
                Some((features, Arc::new(units.into_dyn())))
            }
        })
    }

    /// `y = x + m ⊙ s·CNN(x)` (with [`Inputs::Normalised`]: `x + m ⊙ s·unit ⊙ CNN(features)`)
    /// on `tape`, from `x` (boxes with the variable names, as recorded by
    /// [`Tape::input_boxes`]), `input` (this model's [`SrModel::network_input`] of the same
    /// boxes) and the network's parameters `vars` (as recorded by [`Params::record`]). The
    /// result carries the names of `x`.
    ///
    /// # Errors
    /// The errors of the layers (wrong channel count) and of the tape, and
    /// [`SrError::Config`] if `x` requires a gradient with [`Inputs::Normalised`].
    pub fn correct(
        &self,
        tape: &mut Tape,
        x: Var,
        input: &NetworkInput,
        vars: &[Var],
        mask: Option<Arc<ArrayD<f64>>>,
    ) -> Result<Var> {
        let mut d = match &input.0 {
            None => self.net.forward(tape, x, vars)?,
            Some((features, units)) => {
                // The features and units are functions of `x` taken as constants: a gradient
                // with respect to `x` through them would be wrong, so none is offered.
                if tape.requires_grad(x)? {
                    return Err(SrError::Config(
                        "model: with inputs = \"normalised\" the boxes x must not require a \
                         gradient (the features are computed from x as constants)"
                            .to_string(),
                    ));
                }
                let f = tape.constant(features.clone())?;
                let d = self.net.forward(tape, f, vars)?;
                tape.mask_mul(d, Arc::clone(units))?
            }
        };
        d = tape.scale(d, self.config.scale)?;
        if let Some(m) = mask {
            d = tape.mask_mul(d, m)?;
        }
        Ok(tape.add(x, d)?)
    }

    /// The corrected boxes `y` for the coarse boxes (no mask), and `x`.
    ///
    /// # Errors
    /// As [`SrModel::interpolate`] and [`SrModel::correct`].
    pub fn apply(&self, params: &Params, coarse: &Boxes) -> Result<(Boxes, Boxes)> {
        let x = self.interpolate(coarse)?;
        let mut tape = Tape::new();
        let xv = tape.input_boxes(x.clone(), false)?;
        let vars = params
            .iter()
            .map(|(_, a)| tape.constant(a.clone()))
            .collect::<gr_core::Result<Vec<Var>>>()?;
        let input = self.network_input(&x);
        let y = self.correct(&mut tape, xv, &input, &vars, None)?;
        let data = tape
            .value(y)?
            .to_owned()
            .into_dimensionality()
            .map_err(|e| SrError::Config(format!("model output: {e}")))?;
        Ok((Boxes::new(data, x.vars.clone())?, x))
    }
}
