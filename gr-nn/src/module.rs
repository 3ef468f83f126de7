//! The [`Module`] trait: a layer that records its forward pass on a tape, given its
//! parameters as tape variables.

use gr_core::rng::SplitMix64;
use gr_core::tape::{Tape, Var};
use ndarray::ArrayD;

use crate::error::Result;

/// The name and shape of one parameter of a module.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamSpec {
    /// The name, PyTorch style (`weight`, `bias`, `0.weight` inside a [`Sequential`](crate::Sequential)).
    pub name: String,
    /// The shape.
    pub shape: Vec<usize>,
}

impl ParamSpec {
    /// A parameter `name` of shape `shape`.
    #[must_use]
    pub fn new(name: impl Into<String>, shape: &[usize]) -> Self {
        ParamSpec {
            name: name.into(),
            shape: shape.to_vec(),
        }
    }
}

/// A layer: its parameters (names, shapes, initial values) and its forward pass on a tape.
///
/// The module holds no parameter values: they live in a [`Params`](crate::Params), are
/// recorded on the tape each step ([`Params::record`](crate::Params::record)), and are handed
/// to [`Module::forward`] in the order of [`Module::params`].
pub trait Module: Send + Sync {
    /// The parameters, in a fixed order (none by default).
    fn params(&self) -> Vec<ParamSpec> {
        Vec::new()
    }

    /// Initial values of the parameters, in the order of [`Module::params`], drawn from `rng`.
    fn init(&self, rng: &mut SplitMix64) -> Vec<ArrayD<f64>> {
        let _ = rng;
        Vec::new()
    }

    /// Records the forward pass of `x` on `tape`; `params` are the parameters' variables in
    /// the order of [`Module::params`].
    ///
    /// # Errors
    /// Shape errors for an input or parameters that do not fit the module; tape errors.
    fn forward(&self, tape: &mut Tape, x: Var, params: &[Var]) -> Result<Var>;
}
