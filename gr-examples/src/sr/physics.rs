//! The constraints a run is scored on: the vacuum CCZ4 constraints (the paper) or those of a
//! formulation of [`crate::formulations`] with its parameters. [`Physics`] gives the loss
//! `L_GR = mean H² + mean M_i²` of either, its gradient, its tape node and the constraint
//! values, through the same generic functions of `gr_core::loss` (the formulation's
//! generated kernel and adjoint in place of the CCZ4 ones).

use std::collections::BTreeMap;

use gr_core::ccz4::{Ccz4Evolved, Ccz4Metric, Ricci};
use gr_core::loss::{self, LossOptions, LossReport, Reduction};
use gr_core::tape::{Tape, Var};
use gr_core::{Boxes, PointKernel};
use ndarray::Array5;

use super::{Result, SrError};
use crate::formulations::{Formulation, WithKernel};

/// The constraint loss of a run (module docs).
#[derive(Clone, Debug)]
pub struct Physics {
    formulation: Formulation,
    ricci: Ricci,
    params: Vec<(String, f64)>,
    opts: LossOptions,
}

impl Physics {
    /// The constraints of `formulation` with the parameters `params` (over its defaults),
    /// the Ricci tensor `ricci` in `H` (the formulations use the metric one).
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
        let name = formulation_name(formulation);
        if formulation == Formulation::Ccz4 && !params.is_empty() {
            return Err(SrError::Config(format!(
                "data.params: the formulation \"ccz4\" has no parameters (got {:?})",
                params.keys().collect::<Vec<_>>()
            )));
        }
        if formulation != Formulation::Ccz4 && ricci == Ricci::Evolved {
            return Err(SrError::Config(format!(
                "data.ricci = \"evolved\" is for formulation = \"ccz4\" only: the {name} \
                 constraints use the metric Ricci tensor; set ricci = \"metric\""
            )));
        }
        let params: Vec<(String, f64)> = params.iter().map(|(k, v)| (k.clone(), *v)).collect();
        // Validates the names and values.
        formulation
            .run(&params, Nothing)
            .map_err(|e| SrError::Config(format!("data.params: {e}")))?;
        Ok(Physics {
            formulation,
            ricci,
            params,
            opts: LossOptions::new(ricci),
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

    /// The value of parameter `name`: given, else the formulation's default, else 0 (a
    /// coupling the formulation switches off, e.g. `g2` of the plain scalar field).
    #[must_use]
    pub fn value(&self, name: &str) -> f64 {
        let given = self.params.iter().rev().find(|(n, _)| n == name);
        let default = self.formulation.defaults().iter().find(|(n, _)| *n == name);
        given.map(|p| p.1).or(default.map(|d| d.1)).unwrap_or(0.0)
    }

    /// Runs `f` with the kernel and its parameter vector.
    fn with<F: WithKernel<Output = gr_core::Result<T>>, T>(&self, f: F) -> Result<T> {
        let out = match self.formulation {
            Formulation::Ccz4 => {
                let p = [self.opts.lambda];
                match self.ricci {
                    Ricci::Metric => f.run::<Ccz4Metric>(&p),
                    Ricci::Evolved => f.run::<Ccz4Evolved>(&p),
                }
            }
            other => other.run(&self.params, f)?,
        };
        Ok(out?)
    }

    /// `L_GR` of `boxes` at spacing `dx`, per box and in total.
    ///
    /// # Errors
    /// The errors of [`loss::kernel_loss_report`] (variables missing, boxes too small).
    pub fn report(&self, boxes: &Boxes, dx: f64) -> Result<LossReport> {
        self.with(Report {
            boxes,
            dx,
            opts: &self.opts,
        })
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
        self.with(Gradient {
            boxes,
            dx,
            reduction,
            opts: &self.opts,
        })
    }

    /// `L_GR` of the boxes `y` on `tape` (a scalar node whose backward is the kernel's
    /// adjoint).
    ///
    /// # Errors
    /// As [`Physics::report`], and the tape's.
    pub fn on_tape(&self, tape: &mut Tape, y: Var, dx: f64) -> Result<Var> {
        self.with(OnTape {
            tape,
            y,
            dx,
            opts: &self.opts,
        })
    }

    /// The constraints `H, M1..M3` on the interior points, axes (box, output, x, y, z).
    ///
    /// # Errors
    /// As [`Physics::report`].
    pub fn constraints(&self, boxes: &Boxes, dx: f64) -> Result<Array5<f64>> {
        self.with(Constraints {
            boxes,
            dx,
            opts: &self.opts,
        })
    }
}

/// The formulation's name in a configuration file.
#[must_use]
pub fn formulation_name(f: Formulation) -> String {
    clap::ValueEnum::to_possible_value(&f)
        .map_or_else(|| format!("{f:?}"), |v| v.get_name().to_string())
}

/// Checks parameters only.
struct Nothing;

impl WithKernel for Nothing {
    type Output = ();
    fn run<K: PointKernel>(self, _: &[f64]) {}
}

struct Report<'a> {
    boxes: &'a Boxes,
    dx: f64,
    opts: &'a LossOptions,
}

impl WithKernel for Report<'_> {
    type Output = gr_core::Result<LossReport>;
    fn run<K: PointKernel>(self, p: &[f64]) -> Self::Output {
        loss::kernel_loss_report::<K>(self.boxes, self.dx, p, self.opts)
    }
}

struct Gradient<'a> {
    boxes: &'a Boxes,
    dx: f64,
    reduction: Reduction,
    opts: &'a LossOptions,
}

impl WithKernel for Gradient<'_> {
    type Output = gr_core::Result<(LossReport, Array5<f64>)>;
    fn run<K: PointKernel>(self, p: &[f64]) -> Self::Output {
        loss::kernel_loss_with_gradient::<K>(self.boxes, self.dx, p, self.opts, self.reduction)
    }
}

struct OnTape<'a> {
    tape: &'a mut Tape,
    y: Var,
    dx: f64,
    opts: &'a LossOptions,
}

impl WithKernel for OnTape<'_> {
    type Output = gr_core::Result<Var>;
    fn run<K: PointKernel>(self, p: &[f64]) -> Self::Output {
        loss::kernel_loss_on_tape::<K>(self.tape, self.y, self.dx, p, self.opts)
    }
}

struct Constraints<'a> {
    boxes: &'a Boxes,
    dx: f64,
    opts: &'a LossOptions,
}

impl WithKernel for Constraints<'_> {
    type Output = gr_core::Result<Array5<f64>>;
    fn run<K: PointKernel>(self, p: &[f64]) -> Self::Output {
        self.opts.device.forward::<K>(self.boxes, self.dx, p)
    }
}
