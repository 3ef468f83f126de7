//! Pointwise activations ([`Relu`], [`Gelu`]), each one tape node holding no state: the
//! backward reads the node's input.

use gr_core::tape::{CustomBackward, Tape, Var};
use gr_core::GrError;
use ndarray::{ArrayD, ArrayViewD};
use rayon::prelude::*;

use crate::error::{NnError, Result};
use crate::module::Module;

/// Elements per parallel work item.
const CHUNK: usize = 1 << 14;

/// A pointwise function and its derivative.
pub trait Activation: Clone + Send + Sync + 'static {
    /// The op name on the tape.
    const NAME: &'static str;
    /// The function.
    fn value(x: f64) -> f64;
    /// Its derivative.
    fn derivative(x: f64) -> f64;
}

/// `max(x, 0)`, derivative 0 at `x ≤ 0` (as PyTorch).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Relu;

impl Activation for Relu {
    const NAME: &'static str = "relu";

    fn value(x: f64) -> f64 {
        if x > 0.0 {
            x
        } else {
            0.0
        }
    }

    fn derivative(x: f64) -> f64 {
        if x > 0.0 {
            1.0
        } else {
            0.0
        }
    }
}

/// The exact GELU `x·Φ(x) = x/2·(1 + erf(x/√2))` (PyTorch's `approximate='none'`).
///
/// `Φ` is evaluated as `erfc(-x/√2)/2` for `x < 0`, which avoids the cancellation of
/// `1 + erf` there (PyTorch's formula loses a few bits near `x ≈ -2`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Gelu;

/// `1/√(2π)`.
const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// The standard normal distribution function `Φ(x)`.
fn normal_cdf(x: f64) -> f64 {
    let z = x * std::f64::consts::FRAC_1_SQRT_2;
    if x < 0.0 {
        0.5 * libm::erfc(-z)
    } else {
        0.5 * (1.0 + libm::erf(z))
    }
}

impl Activation for Gelu {
    const NAME: &'static str = "gelu";

    fn value(x: f64) -> f64 {
        x * normal_cdf(x)
    }

    fn derivative(x: f64) -> f64 {
        // Φ(x) + x·φ(x), φ(x) = exp(-x²/2)/√(2π).
        normal_cdf(x) + x * ((-0.5 * x * x).exp() * FRAC_1_SQRT_2PI)
    }
}

/// `f` applied to every element of `a`, in parallel.
fn map_par(a: &ArrayViewD<'_, f64>, f: impl Fn(f64) -> f64 + Sync) -> ArrayD<f64> {
    let a = a.as_standard_layout();
    let src = a
        .as_slice()
        .unwrap_or_else(|| unreachable!("standard layout"));
    let mut out = vec![0.0; src.len()];
    out.par_chunks_mut(CHUNK)
        .zip(src.par_chunks(CHUNK))
        .for_each(|(o, s)| o.iter_mut().zip(s).for_each(|(o, &s)| *o = f(s)));
    ArrayD::from_shape_vec(a.raw_dim(), out).unwrap_or_else(|e| unreachable!("same shape: {e}"))
}

/// Records `A::value` of every element of `x` as one node.
///
/// # Errors
/// Tape errors (a variable of another tape).
pub fn activate<A: Activation>(tape: &mut Tape, x: Var) -> Result<Var> {
    let value = map_par(&tape.value(x)?, A::value);
    Ok(tape.custom(A::NAME, value, None, &[x], || {
        Pointwise::<A>(std::marker::PhantomData)
    })?)
}

/// The backward of an activation node: `grad · A'(x)`.
struct Pointwise<A>(std::marker::PhantomData<A>);

impl<A: Activation> CustomBackward for Pointwise<A> {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[ArrayViewD<'_, f64>],
        _needs: &[bool],
    ) -> gr_core::Result<Vec<Option<ArrayD<f64>>>> {
        let Some(x) = inputs.first() else {
            return Err(GrError::Tape {
                op: format!("{} backward", A::NAME),
                why: "no operand".into(),
            });
        };
        let mut grad = grad.as_standard_layout().into_owned();
        let x = x.as_standard_layout();
        let (g, xs) = (
            grad.as_slice_mut()
                .unwrap_or_else(|| unreachable!("standard layout")),
            x.as_slice()
                .unwrap_or_else(|| unreachable!("standard layout")),
        );
        g.par_chunks_mut(CHUNK)
            .zip(xs.par_chunks(CHUNK))
            .for_each(|(g, x)| {
                g.iter_mut()
                    .zip(x)
                    .for_each(|(g, &x)| *g *= A::derivative(x))
            });
        Ok(vec![Some(grad)])
    }
}

impl<A: Activation> Module for A {
    fn forward(&self, tape: &mut Tape, x: Var, params: &[Var]) -> Result<Var> {
        if !params.is_empty() {
            return Err(NnError::invalid(
                A::NAME,
                format!("an activation has no parameters, got {}", params.len()),
            ));
        }
        activate::<A>(tape, x)
    }
}
