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
use gr_core::tape::{CustomBackward, Tape, Var};
use gr_core::{Boxes, Interp};
use gr_nn::{Conv3d, Gelu, Module, Padding, Params, Relu, Sequential};
use ndarray::{s, Array4, Array5, ArrayD, ArrayView5, ArrayViewD, Axis, IxDyn, Zip};
use serde::{Deserialize, Serialize};

use super::features::{normalised, Inputs};
use super::physics::Physics;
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

/// Which directions the correction `δx` may take (`model.correction`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Correction {
    /// Every variable (the paper).
    #[default]
    All,
    /// Only the variables the loss reads, and of `h_ij` and `A_ij` only the parts that keep
    /// CCZ4's algebraic constraints `det h = 1` and `tr A = h^ij A_ij = 0` to first order: the
    /// correction is projected per point by `δX_ij → δX_ij − ⅓ h_ij (h^kl δX_kl)` (`X = h, A`,
    /// `h` of `x`). Evolved data satisfy both (GRTeclyn's binary: mean |det h − 1| 1.3e-6,
    /// |tr A| 1.8e-6), `H` and `M_i` do not measure them, and without the projection the
    /// network can lower `L_GR` by leaving them (e.g. trading `K` against `tr A`) and so move
    /// away from the truth; the
    /// variables the loss does not read (for CCZ4 `Θ` and the gauge: lapse, shift, `B^i`) would
    /// only be changed at random.
    Tangent,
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
    /// Which directions the correction may take ([`Correction`]; the paper: `all`).
    pub correction: Correction,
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
            correction: Correction::All,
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
/// ([`Inputs::Raw`]) or the features and units of `x` ([`Inputs::Normalised`]), and the
/// projection of [`Correction::Tangent`] at `x`, computed once and reused by every
/// [`SrModel::correct`] of the same boxes. The units are shared with the tape's mask nodes
/// rather than copied into each.
#[derive(Clone, Debug)]
pub struct NetworkInput {
    features: Option<(Array5<f64>, Arc<ArrayD<f64>>)>,
    tangent: Option<Arc<Tangent>>,
}

impl NetworkInput {
    /// The input of the boxes `idx` (along the box axis) of those it was computed for (the
    /// features of a box do not depend on the others).
    #[must_use]
    pub fn select(&self, idx: &[usize]) -> Self {
        NetworkInput {
            features: self
                .features
                .as_ref()
                .map(|(f, u)| (f.select(Axis(0), idx), Arc::new(u.select(Axis(0), idx)))),
            tangent: self.tangent.as_ref().map(|t| Arc::new(t.select(idx))),
        }
    }
}

/// Where [`Correction::Tangent`] finds its variables: which are corrected, and `h_ij`,
/// `A_ij` (components 11, 12, 13, 22, 23, 33) on the variable axis.
#[derive(Clone, Debug)]
struct TangentVars {
    keep: Arc<ArrayD<f64>>,
    h: [usize; 6],
    a: [usize; 6],
}

/// The projection of [`Correction::Tangent`] at boxes `x`: per point `h_ij` and
/// `w = (h^11, 2h^12, 2h^13, h^22, 2h^23, h^33)` (so that `w·δ = h^kl δ_kl` and `w·h = 3`),
/// axes (box, component, x, y, z).
#[derive(Clone, Debug)]
struct Tangent {
    vars: TangentVars,
    h: Array5<f64>,
    w: Array5<f64>,
}

impl Tangent {
    /// The projection at the boxes `x` (axes box, variable, x, y, z).
    fn new(vars: &TangentVars, x: ArrayView5<'_, f64>) -> Self {
        let (nb, n) = (x.shape()[0], x.shape()[2]);
        let mut h = Array5::<f64>::zeros((nb, 6, n, n, n));
        for (c, &v) in vars.h.iter().enumerate() {
            h.slice_mut(s![.., c, .., .., ..])
                .assign(&x.slice(s![.., v, .., .., ..]));
        }
        let mut w = Array5::<f64>::zeros((nb, 6, n, n, n));
        Zip::from(w.lanes_mut(Axis(1)))
            .and(h.lanes(Axis(1)))
            .for_each(|mut w, h| {
                let [a, b, c, d, e, f] = [h[0], h[1], h[2], h[3], h[4], h[5]];
                let det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c);
                let inv = [
                    (d * f - e * e) / det,
                    2.0 * (c * e - b * f) / det,
                    2.0 * (b * e - c * d) / det,
                    (a * f - c * c) / det,
                    2.0 * (b * c - a * e) / det,
                    (a * d - b * b) / det,
                ];
                for (o, v) in w.iter_mut().zip(inv) {
                    *o = v;
                }
            });
        Tangent {
            vars: vars.clone(),
            h,
            w,
        }
    }

    /// The boxes `idx`.
    fn select(&self, idx: &[usize]) -> Self {
        Tangent {
            vars: self.vars.clone(),
            h: self.h.select(Axis(0), idx),
            w: self.w.select(Axis(0), idx),
        }
    }

    /// `P d` (`transpose = false`) or `Pᵀ d`, `P = trace removal ∘ keep` (the trace removal
    /// `δ → δ − ⅓ h (w·δ)`, its transpose `δ → δ − ⅓ w (h·δ)`).
    fn apply(&self, d: ArrayViewD<'_, f64>, transpose: bool) -> Result<ArrayD<f64>> {
        let keep = self.vars.keep.broadcast(d.shape()).ok_or_else(|| {
            SrError::Config(format!(
                "tangent correction: boxes of shape {:?}",
                d.shape()
            ))
        })?;
        let mut out = if transpose { d.to_owned() } else { &d * &keep };
        let mut out5 = out
            .view_mut()
            .into_dimensionality::<ndarray::Ix5>()
            .map_err(|e| SrError::Config(format!("tangent correction: {e}")))?;
        let (dot, along) = if transpose {
            (&self.h, &self.w)
        } else {
            (&self.w, &self.h)
        };
        for comps in [self.vars.h, self.vars.a] {
            let mut sum = Array4::<f64>::zeros(dot.index_axis(Axis(1), 0).raw_dim());
            for (c, &v) in comps.iter().enumerate() {
                Zip::from(&mut sum)
                    .and(dot.index_axis(Axis(1), c))
                    .and(out5.index_axis(Axis(1), v))
                    .for_each(|s, &a, &b| *s += a * b);
            }
            for (c, &v) in comps.iter().enumerate() {
                Zip::from(out5.index_axis_mut(Axis(1), v))
                    .and(along.index_axis(Axis(1), c))
                    .and(&sum)
                    .for_each(|o, &a, &s| *o -= a * s / 3.0);
            }
        }
        if transpose {
            out *= &keep;
        }
        Ok(out)
    }
}

/// The backward of [`Correction::Tangent`]'s projection: `Pᵀ`.
struct TangentBackward(Arc<Tangent>);

impl CustomBackward for TangentBackward {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        _: &[ArrayViewD<'_, f64>],
        _: &[bool],
    ) -> gr_core::Result<Vec<Option<ArrayD<f64>>>> {
        let g =
            self.0
                .apply(grad.view(), true)
                .map_err(|e| gr_core::GrError::InvalidParameter {
                    name: "tangent correction".into(),
                    why: e.to_string(),
                })?;
        Ok(vec![Some(g)])
    }
}

/// The model: the interpolation, the network and the output scale.
pub struct SrModel {
    config: ModelConfig,
    interp: Option<Interp>,
    net: Sequential,
    tangent: Option<TangentVars>,
}

impl SrModel {
    /// The model of `config` for the boxes of `physics` (their variables, [`Physics::vars`],
    /// are the network's input and output channels; [`Correction::Tangent`] corrects those
    /// the loss reads, [`Physics::inputs`]).
    ///
    /// # Errors
    /// [`SrError::Config`] for a factor other than 1, 2, 4, no hidden channels, a scale that
    /// is not finite and > 0, or [`Correction::Tangent`] without `h_ij` and `A_ij`.
    pub fn new(config: ModelConfig, physics: &Physics) -> Result<Self> {
        let names = physics.vars();
        let vars = names.len();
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
        let tangent = match config.correction {
            Correction::All => None,
            Correction::Tangent => Some(tangent_vars(&names, physics.inputs())?),
        };
        Ok(SrModel {
            config,
            interp,
            net,
            tangent,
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
        NetworkInput {
            features: match self.config.inputs {
                Inputs::Raw => None,
                Inputs::Normalised => {
                    let (features, units) = normalised(x.data.view(), self.config.factor);
                    Some((features, Arc::new(units.into_dyn())))
                }
            },
            tangent: self
                .tangent
                .as_ref()
                .map(|v| Arc::new(Tangent::new(v, x.data.view()))),
        }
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
        let mut d = match &input.features {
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
        if let Some(t) = &input.tangent {
            let value = t.apply(tape.value(d)?, false)?;
            let t = Arc::clone(t);
            d = tape.custom("tangent", value, None, &[d], || TangentBackward(t))?;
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

/// The variables of [`Correction::Tangent`] among `names`: those of `loss_inputs` are
/// corrected.
fn tangent_vars(names: &[&str], loss_inputs: &[&str]) -> Result<TangentVars> {
    let find = |n: &str| {
        names.iter().position(|v| *v == n).ok_or_else(|| {
            SrError::Config(format!(
                "model.correction = \"tangent\" needs the variable {n} (the variables are {})",
                names.join(", ")
            ))
        })
    };
    let comps = ["11", "12", "13", "22", "23", "33"];
    let h = comps.map(|c| find(&format!("h{c}")));
    let a = comps.map(|c| find(&format!("A{c}")));
    let keep: Vec<f64> = names
        .iter()
        .map(|n| f64::from(u8::from(loss_inputs.contains(n))))
        .collect();
    let keep = ArrayD::from_shape_vec(IxDyn(&[1, names.len(), 1, 1, 1]), keep)
        .map_err(|e| SrError::Config(format!("tangent correction: {e}")))?;
    Ok(TangentVars {
        keep: Arc::new(keep),
        h: h.into_iter()
            .collect::<Result<Vec<_>>>()?
            .try_into()
            .map_err(|_| SrError::Config("tangent correction: six components of h".into()))?,
        a: a.into_iter()
            .collect::<Result<Vec<_>>>()?
            .try_into()
            .map_err(|_| SrError::Config("tangent correction: six components of A".into()))?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two boxes of 3³ points with the CCZ4 variable layout: a non-trivial metric `h`,
    /// everything else arbitrary.
    fn state() -> (Vec<&'static str>, Array5<f64>) {
        let names: Vec<&str> = gr_core::CCZ4_VARS.to_vec();
        let x = Array5::from_shape_fn((2, names.len(), 3, 3, 3), |(b, v, i, j, k)| {
            let t = (1 + b + 2 * v + 3 * i + 5 * j + 7 * k) as f64;
            match names[v] {
                "h11" | "h22" | "h33" => 1.0 + 0.1 * t.sin(),
                _ => 0.1 * t.cos(),
            }
        });
        (names, x)
    }

    fn det(h: [f64; 6]) -> f64 {
        let [a, b, c, d, e, f] = h;
        a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    }

    #[test]
    fn the_tangent_projection_keeps_the_algebraic_constraints_to_first_order() {
        let (names, x) = state();
        let fixed = ["lapse", "shift1", "B2"];
        let inputs: Vec<&str> = names
            .iter()
            .copied()
            .filter(|n| !fixed.contains(n))
            .collect();
        let vars = tangent_vars(&names, &inputs).unwrap();
        let t = Tangent::new(&vars, x.view());
        let d = Array5::from_shape_fn(x.raw_dim(), |(b, v, i, j, k)| {
            ((b + 3 * v + 2 * i + j + 4 * k) as f64).sin()
        })
        .into_dyn();
        let pd = t.apply(d.view(), false).unwrap();
        // A projection (P(Pd) = Pd) that leaves the variables the loss does not read alone.
        let ppd = t.apply(pd.view(), false).unwrap();
        assert!(pd.iter().zip(&ppd).all(|(a, b)| (a - b).abs() < 1e-14));
        for n in fixed {
            let v = names.iter().position(|m| *m == n).unwrap();
            assert!(pd.index_axis(Axis(1), v).iter().all(|&a| a == 0.0));
        }
        // Its transpose: <g, P d> = <Pᵀ g, d>.
        let g = d.mapv(|a| (3.0 * a).cos());
        let ptg = t.apply(g.view(), true).unwrap();
        let dot =
            |a: &ArrayD<f64>, b: &ArrayD<f64>| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        assert!((dot(&g, &pd) - dot(&ptg, &d)).abs() < 1e-12 * dot(&g, &pd).abs());
        // h^ij (Pδ)_ij = 0 for δh and δA at every point (w·h = 3), so ln det h and tr A
        // change at second order only.
        for ((b, _, i, j, k), _) in t.h.slice(s![.., 0..1, .., .., ..]).indexed_iter() {
            let w = |c: usize| t.w[[b, c, i, j, k]];
            let tr = |comps: [usize; 6]| -> f64 {
                comps
                    .iter()
                    .enumerate()
                    .map(|(c, &v)| w(c) * pd[[b, v, i, j, k]])
                    .sum()
            };
            assert!(tr(vars.h).abs() < 1e-13 && tr(vars.a).abs() < 1e-13);
            let wh: f64 = (0..6).map(|c| w(c) * t.h[[b, c, i, j, k]]).sum();
            assert!((wh - 3.0).abs() < 1e-13, "w·h = {wh}");
            let ln_det = |eps: f64| {
                det(vars
                    .h
                    .map(|v| x[[b, v, i, j, k]] + eps * pd[[b, v, i, j, k]]))
                .ln()
            };
            let (a, c) = (ln_det(1e-3) - ln_det(0.0), ln_det(5e-4) - ln_det(0.0));
            assert!((a / c - 4.0).abs() < 0.05, "second order: {a} {c}");
        }
    }
}
