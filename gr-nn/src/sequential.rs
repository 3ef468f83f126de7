//! [`Sequential`]: modules applied one after the other, with PyTorch `nn.Sequential`
//! parameter names (`"0.weight"`, `"0.bias"`, `"2.weight"`, ...).

use gr_core::rng::SplitMix64;
use gr_core::tape::{Tape, Var};
use ndarray::ArrayD;

use crate::error::{NnError, Result};
use crate::module::{Module, ParamSpec};
use crate::params::Params;

/// Modules applied in order; layer `i`'s parameter `p` is named `"{i}.{p}"`.
#[derive(Default)]
pub struct Sequential {
    layers: Vec<Box<dyn Module>>,
}

impl std::fmt::Debug for Sequential {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sequential")
            .field("layers", &self.layers.len())
            .field("params", &self.params())
            .finish()
    }
}

impl Sequential {
    /// No layers.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// `self` with `layer` appended.
    #[must_use]
    pub fn push(mut self, layer: impl Module + 'static) -> Self {
        self.layers.push(Box::new(layer));
        self
    }

    /// Number of layers.
    #[must_use]
    pub fn len(&self) -> usize {
        self.layers.len()
    }

    /// Whether there are no layers.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.layers.is_empty()
    }

    /// Fresh parameters: every layer's [`Module::init`] in order, from one
    /// [`SplitMix64`] stream started at `seed`.
    #[must_use]
    pub fn init_params(&self, seed: u64) -> Params {
        let mut rng = SplitMix64(seed);
        let values = Module::init(self, &mut rng);
        let entries = self
            .params()
            .into_iter()
            .map(|s| s.name)
            .zip(values)
            .collect();
        Params::from_ordered(entries)
    }
}

impl Module for Sequential {
    fn params(&self) -> Vec<ParamSpec> {
        self.layers
            .iter()
            .enumerate()
            .flat_map(|(i, l)| {
                l.params().into_iter().map(move |p| ParamSpec {
                    name: format!("{i}.{}", p.name),
                    shape: p.shape,
                })
            })
            .collect()
    }

    fn init(&self, rng: &mut SplitMix64) -> Vec<ArrayD<f64>> {
        self.layers.iter().flat_map(|l| l.init(rng)).collect()
    }

    fn forward(&self, tape: &mut Tape, x: Var, params: &[Var]) -> Result<Var> {
        let specs = self.params();
        if params.len() != specs.len() {
            return Err(NnError::invalid(
                "Sequential parameters",
                format!("expected {} variables, got {}", specs.len(), params.len()),
            ));
        }
        let mut rest = params;
        let mut y = x;
        for l in &self.layers {
            let (mine, tail) = rest.split_at(l.params().len());
            y = l.forward(tape, y, mine)?;
            rest = tail;
        }
        Ok(y)
    }
}
