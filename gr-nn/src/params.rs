//! [`Params`]: named parameter arrays in a fixed order, recorded on a tape each step and
//! flattened to one vector for the optimisers.

use std::collections::BTreeMap;
use std::path::Path;

use gr_core::tape::{Gradients, Tape, Var};
use ndarray::{ArrayD, ArrayViewD, IxDyn};

use crate::error::{NnError, Result};
use crate::module::ParamSpec;
use crate::safetensors;

/// Named `f64` arrays in a fixed order (PyTorch `state_dict` order for a
/// [`Sequential`](crate::Sequential)). The flat vector of [`Params::to_flat`] concatenates
/// them in this order, each in standard (C) layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    entries: Vec<(String, ArrayD<f64>)>,
}

impl Params {
    /// Parameters from `(name, value)` pairs, in this order.
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] if a name is empty or repeated.
    pub fn new(entries: Vec<(String, ArrayD<f64>)>) -> Result<Self> {
        for (i, (name, _)) in entries.iter().enumerate() {
            if name.is_empty() || entries[..i].iter().any(|(n, _)| n == name) {
                return Err(NnError::invalid(
                    "parameter name",
                    format!("'{name}' is empty or appears more than once"),
                ));
            }
        }
        Ok(Self::from_ordered(entries))
    }

    /// As [`Params::new`] for names known to be unique and non-empty.
    pub(crate) fn from_ordered(entries: Vec<(String, ArrayD<f64>)>) -> Self {
        let entries = entries
            .into_iter()
            .map(|(n, a)| (n, a.as_standard_layout().into_owned()))
            .collect();
        Params { entries }
    }

    /// The `(name, value)` pairs in order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &ArrayD<f64>)> {
        self.entries.iter().map(|(n, a)| (n.as_str(), a))
    }

    /// The names in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|(n, _)| n.as_str())
    }

    /// The value named `name`.
    #[must_use]
    pub fn get(&self, name: &str) -> Option<&ArrayD<f64>> {
        self.entries.iter().find(|(n, _)| n == name).map(|(_, a)| a)
    }

    /// Number of arrays.
    #[must_use]
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether there are no arrays.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Number of scalar parameters (the length of [`Params::to_flat`]).
    #[must_use]
    pub fn num_elements(&self) -> usize {
        self.entries.iter().map(|(_, a)| a.len()).sum()
    }

    /// Checks that the names and shapes are exactly `specs` (e.g. a module's
    /// [`Module::params`](crate::Module::params)), in order.
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] naming the first difference.
    pub fn check(&self, specs: &[ParamSpec]) -> Result<()> {
        let got: Vec<ParamSpec> = self
            .entries
            .iter()
            .map(|(n, a)| ParamSpec::new(n.clone(), a.shape()))
            .collect();
        if let Some(i) = (0..specs.len().max(got.len())).find(|&i| specs.get(i) != got.get(i)) {
            let show = |s: Option<&ParamSpec>| {
                s.map_or_else(
                    || "nothing".to_string(),
                    |s| format!("'{}' {:?}", s.name, s.shape),
                )
            };
            return Err(NnError::invalid(
                "parameters",
                format!(
                    "entry {i}: expected {}, got {}",
                    show(specs.get(i)),
                    show(got.get(i))
                ),
            ));
        }
        Ok(())
    }

    /// Records every array on `tape` as an input that requires a gradient; the variables in
    /// order, for [`Module::forward`](crate::Module::forward).
    ///
    /// # Errors
    /// Tape errors.
    pub fn record(&self, tape: &mut Tape) -> Result<Vec<Var>> {
        self.entries
            .iter()
            .map(|(_, a)| Ok(tape.input(a.clone(), true)?))
            .collect()
    }

    /// The gradient with respect to the variables of [`Params::record`], flattened in the
    /// order of [`Params::to_flat`] (zeros for a parameter the loss does not depend on).
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] if `vars` are not one per array of the right shape.
    pub fn flat_gradient(&self, vars: &[Var], grads: &Gradients) -> Result<Vec<f64>> {
        self.check_vars(vars)?;
        let mut flat = Vec::with_capacity(self.num_elements());
        for ((_, a), v) in self.entries.iter().zip(vars) {
            match grads.get(*v) {
                Some(g) => flat.extend(g.as_standard_layout().iter()),
                None => flat.extend(std::iter::repeat_n(0.0, a.len())),
            }
        }
        Ok(flat)
    }

    fn check_vars(&self, vars: &[Var]) -> Result<()> {
        let ok = vars.len() == self.entries.len()
            && self
                .entries
                .iter()
                .zip(vars)
                .all(|((_, a), v)| a.shape() == v.shape());
        if ok {
            Ok(())
        } else {
            Err(NnError::invalid(
                "parameter variables",
                format!(
                    "expected {} variables of shapes {:?}, got {:?}",
                    self.entries.len(),
                    self.entries
                        .iter()
                        .map(|(_, a)| a.shape())
                        .collect::<Vec<_>>(),
                    vars
                ),
            ))
        }
    }

    /// All values concatenated in order.
    #[must_use]
    pub fn to_flat(&self) -> Vec<f64> {
        self.entries
            .iter()
            .flat_map(|(_, a)| a.iter().copied())
            .collect()
    }

    /// Sets all values from a vector laid out as [`Params::to_flat`].
    ///
    /// # Errors
    /// [`NnError::Shape`] if `flat` has another length.
    pub fn set_flat(&mut self, flat: &[f64]) -> Result<()> {
        let n = self.num_elements();
        if flat.len() != n {
            return Err(NnError::shape("flat parameter vector", &[n], &[flat.len()]));
        }
        let mut at = 0;
        for (_, a) in &mut self.entries {
            let len = a.len();
            *a = ArrayD::from_shape_vec(IxDyn(a.shape()), flat[at..at + len].to_vec())
                .unwrap_or_else(|e| unreachable!("same length: {e}"));
            at += len;
        }
        Ok(())
    }

    /// Writes the parameters to a safetensors file (atomically), readable by
    /// `safetensors.torch.load_file` and so by `nn.Module.load_state_dict`.
    ///
    /// # Errors
    /// [`NnError::Io`] naming the file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let views: Vec<(&str, ArrayViewD<'_, f64>)> = self
            .entries
            .iter()
            .map(|(n, a)| (n.as_str(), a.view()))
            .collect();
        safetensors::save(path, &views, &BTreeMap::new())
    }

    /// Reads parameters written by [`Params::save`] (or by PyTorch's `save_file` of a
    /// float64 `state_dict`), in file order; check them against a module with
    /// [`Params::check`].
    ///
    /// # Errors
    /// As [`safetensors::load`].
    pub fn load(path: &Path) -> Result<Params> {
        Ok(Params::from_ordered(safetensors::load(path)?.tensors))
    }
}
