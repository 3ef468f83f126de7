//! The constraints a run is scored on: the vacuum CCZ4 constraints (the paper) or those of a
//! formulation of [`crate::formulations`] with its parameters. [`Physics`] gives the loss
//! `L_GR = mean H² + mean M_i²` of either, its gradient, its tape node and the constraint
//! values, through the same generic functions of `gr_core::loss` (the formulation's
//! generated kernel and adjoint in place of the CCZ4 ones).

use std::collections::BTreeMap;

use gr_core::ccz4::Ricci;
use gr_core::loss::{Loss, LossReport, Reduction};
use gr_core::parallel::Comm;
use gr_core::tape::{Tape, Var};
use gr_core::Boxes;
use ndarray::Array5;

use super::{Result, SrError};
use crate::formulations::Formulation;

/// The constraint loss of a run (module docs).
#[derive(Clone, Debug)]
pub struct Physics {
    formulation: Formulation,
    loss: Loss,
}

impl Physics {
    /// The constraints of `formulation` with the parameters `params` (over its defaults),
    /// the Ricci tensor `ricci` in `H` (the formulations use the metric one). The states a
    /// run scores (interpolated, corrected by a network) are computed on as they are: the
    /// kernel's inputs are not validated ([`gr_core::Call::unchecked`]).
    ///
    /// # Errors
    /// [`SrError::Config`] for parameters with `ccz4`, `ricci = "evolved"` with a
    /// formulation, or a parameter the formulation does not have (the message lists those it
    /// has).
    pub fn new(
        formulation: Formulation,
        ricci: Ricci,
        params: &BTreeMap<String, f64>,
    ) -> Result<Self> {
        let name = formulation.name();
        if formulation == Formulation::CCZ4 && !params.is_empty() {
            return Err(SrError::Config(format!(
                "data.params: the formulation \"ccz4\" has no parameters (got {:?})",
                params.keys().collect::<Vec<_>>()
            )));
        }
        if formulation.kernel(ricci).is_err() {
            return Err(SrError::Config(format!(
                "data.ricci = \"evolved\" is for formulation = \"ccz4\" only: the {name} \
                 constraints use the metric Ricci tensor; set ricci = \"metric\""
            )));
        }
        let params: Vec<(String, f64)> = params.iter().map(|(k, v)| (k.clone(), *v)).collect();
        let config = |e: gr_core::GrError| SrError::Config(format!("data.params: {e}"));
        let call = formulation.call(ricci, &params).map_err(config)?;
        Ok(Physics {
            formulation,
            loss: Loss::new(call.unchecked()).map_err(config)?,
        })
    }

    /// The formulation.
    #[must_use]
    pub fn formulation(&self) -> Formulation {
        self.formulation
    }

    /// The variables of the boxes, in file order: the 25 CCZ4 variables, then `phi` and
    /// `Pi` for the scalar-field formulations.
    #[must_use]
    pub fn vars(&self) -> Vec<&'static str> {
        self.formulation.vars()
    }

    /// The variables the constraints read (a subset of [`Physics::vars`]: not the gauge).
    #[must_use]
    pub fn inputs(&self) -> &'static [&'static str] {
        self.loss.call().kernel().info().inputs
    }

    /// The value of parameter `name`: given, else the formulation's default, else 0 (a
    /// coupling the formulation switches off, e.g. `g2` of the plain scalar field, or a
    /// name the kernel does not have).
    #[must_use]
    pub fn value(&self, name: &str) -> f64 {
        self.loss.call().parameters().get(name).unwrap_or(0.0)
    }

    /// `L_GR` of `boxes` at spacing `dx`, per box and in total.
    ///
    /// # Errors
    /// The errors of [`Loss::report`] (variables missing, boxes too small).
    pub fn report(&self, boxes: &Boxes, dx: f64) -> Result<LossReport> {
        Ok(self.loss.report(boxes, dx)?)
    }

    /// [`Physics::report`] of every rank's boxes `local` together, the same on every rank:
    /// [`Loss::report_distributed`]. Collective.
    ///
    /// # Errors
    /// As [`Physics::report`].
    pub fn report_distributed(&self, local: &Boxes, dx: f64, comm: &Comm) -> Result<LossReport> {
        Ok(self.loss.report_distributed(local, dx, comm)?)
    }

    /// `L_GR` and its gradient with respect to every value of `boxes`.
    ///
    /// # Errors
    /// As [`Physics::report`].
    pub fn with_gradient(
        &self,
        boxes: &Boxes,
        dx: f64,
        reduction: Reduction,
    ) -> Result<(LossReport, Array5<f64>)> {
        Ok(self.loss.with_gradient(boxes, dx, reduction)?)
    }

    /// `L_GR` of the boxes `y` on `tape` (a scalar node whose backward is the kernel's
    /// adjoint).
    ///
    /// # Errors
    /// As [`Physics::report`], and the tape's.
    pub fn on_tape(&self, tape: &mut Tape, y: Var, dx: f64) -> Result<Var> {
        Ok(self.loss.on_tape(tape, y, dx)?)
    }

    /// The constraints `H, M1..M3` on the interior points, axes (box, output, x, y, z).
    ///
    /// # Errors
    /// As [`Physics::report`].
    pub fn constraints(&self, boxes: &Boxes, dx: f64) -> Result<Array5<f64>> {
        Ok(self.loss.call().forward(boxes, dx)?)
    }
}
