//! [`Adam`] with the semantics of `torch.optim.Adam` (no amsgrad), on a flat parameter
//! vector.

use ndarray::{arr0, ArrayD, IxDyn};

use crate::error::{NnError, Result};
use crate::optim_state::{take_scalar, take_vector, StateTensors};

/// Hyper-parameters of [`Adam`]; the defaults are PyTorch's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// Learning rate (1e-3).
    pub lr: f64,
    /// Decay rates of the first and second moment estimates ((0.9, 0.999)).
    pub betas: (f64, f64),
    /// Added to the denominator (1e-8).
    pub eps: f64,
    /// L2 penalty added to the gradient, `g + weight_decay·p` (0).
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            betas: (0.9, 0.999),
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

/// The Adam optimiser (Kingma & Ba) with bias correction, as PyTorch computes it:
/// `m ← m + (1-β₁)(g-m)`, `v ← β₂v + (1-β₂)g²`,
/// `p ← p - lr/(1-β₁ᵗ) · m / (√v/√(1-β₂ᵗ) + ε)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    config: AdamConfig,
    step: u64,
    exp_avg: Vec<f64>,
    exp_avg_sq: Vec<f64>,
}

impl Adam {
    /// An optimiser for `n` parameters with zero moments.
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] for a negative or non-finite learning rate, epsilon or
    /// weight decay, or betas outside `[0, 1)`.
    pub fn new(config: AdamConfig, n: usize) -> Result<Self> {
        let AdamConfig {
            lr,
            betas: (b1, b2),
            eps,
            weight_decay,
        } = config;
        for (name, v) in [("lr", lr), ("eps", eps), ("weight_decay", weight_decay)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(NnError::invalid(
                    format!("Adam {name}"),
                    format!("{v}: must be finite and >= 0"),
                ));
            }
        }
        if !((0.0..1.0).contains(&b1) && (0.0..1.0).contains(&b2)) {
            return Err(NnError::invalid(
                "Adam betas",
                format!("({b1}, {b2}): both must be in [0, 1)"),
            ));
        }
        Ok(Adam {
            config,
            step: 0,
            exp_avg: vec![0.0; n],
            exp_avg_sq: vec![0.0; n],
        })
    }

    /// The hyper-parameters.
    #[must_use]
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// Changes the learning rate (for a schedule), keeping the moments.
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] for a negative or non-finite rate.
    pub fn set_lr(&mut self, lr: f64) -> Result<()> {
        if !(lr.is_finite() && lr >= 0.0) {
            return Err(NnError::invalid(
                "Adam lr",
                format!("{lr}: must be finite and >= 0"),
            ));
        }
        self.config.lr = lr;
        Ok(())
    }

    /// Steps taken.
    #[must_use]
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// One update of `params` from their gradient `grad`.
    ///
    /// # Errors
    /// [`NnError::Shape`] if `params` or `grad` do not have the optimiser's length.
    pub fn step(&mut self, params: &mut [f64], grad: &[f64]) -> Result<()> {
        let n = self.exp_avg.len();
        if params.len() != n || grad.len() != n {
            return Err(NnError::shape(
                "Adam step: parameters and gradient",
                &[n],
                &[params.len(), grad.len()],
            ));
        }
        let AdamConfig {
            lr,
            betas: (b1, b2),
            eps,
            weight_decay,
        } = self.config;
        self.step += 1;
        let t = self.step as f64;
        let step_size = lr / (1.0 - b1.powf(t));
        let bc2_sqrt = (1.0 - b2.powf(t)).sqrt();
        for (((p, &g), m), v) in params
            .iter_mut()
            .zip(grad)
            .zip(&mut self.exp_avg)
            .zip(&mut self.exp_avg_sq)
        {
            let g = if weight_decay != 0.0 {
                g + weight_decay * *p
            } else {
                g
            };
            *m += (1.0 - b1) * (g - *m);
            *v = *v * b2 + (1.0 - b2) * g * g;
            *p -= step_size * (*m / (v.sqrt() / bc2_sqrt + eps));
        }
        Ok(())
    }

    /// The state as named arrays: `step` (a scalar), `exp_avg` and `exp_avg_sq` (flat).
    #[must_use]
    pub fn state(&self) -> StateTensors {
        vec![
            ("step".into(), arr0(self.step as f64).into_dyn()),
            ("exp_avg".into(), flat(&self.exp_avg)),
            ("exp_avg_sq".into(), flat(&self.exp_avg_sq)),
        ]
    }

    /// Restores a state written by [`Adam::state`].
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] for a missing entry, a length other than the
    /// optimiser's, or a step that is not a non-negative integer.
    pub fn set_state(&mut self, state: &StateTensors) -> Result<()> {
        let n = self.exp_avg.len();
        let step = take_scalar(state, "Adam", "step")?;
        if !(step >= 0.0 && step.fract() == 0.0 && step < 2f64.powi(53)) {
            return Err(NnError::invalid(
                "Adam state step",
                format!("{step}: not a count"),
            ));
        }
        let exp_avg = take_vector(state, "Adam", "exp_avg", n)?;
        let exp_avg_sq = take_vector(state, "Adam", "exp_avg_sq", n)?;
        self.step = step as u64;
        self.exp_avg = exp_avg;
        self.exp_avg_sq = exp_avg_sq;
        Ok(())
    }
}

/// A vector as a one-axis array.
pub(crate) fn flat(v: &[f64]) -> ArrayD<f64> {
    ArrayD::from_shape_vec(IxDyn(&[v.len()]), v.to_vec())
        .unwrap_or_else(|e| unreachable!("one axis: {e}"))
}
