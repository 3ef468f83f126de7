//! Custom operations: a value computed outside the tape, recorded with its own backward
//! ([`CustomBackward`], [`Tape::custom`]).

use ndarray::{ArrayD, ArrayViewD};

use crate::error::Result;

use super::{Backward, Tape, Value, Var};

/// The backward of an operation defined outside this module (a layer of `gr-nn`, an
/// interpolation): recorded with [`Tape::custom`].
pub trait CustomBackward: Send + Sync {
    /// The cotangents of the operands from `grad`, the cotangent of the node's value.
    /// `inputs` are the operands' values, `needs[i]` whether operand `i` requires a gradient;
    /// return one entry per operand (`None` where it needs none), each of its operand's shape.
    ///
    /// # Errors
    /// Whatever the operation reports; it stops [`Tape::backward`].
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[ArrayViewD<'_, f64>],
        needs: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>>;

    /// Bytes of array data this backward state holds (for [`Tape::stats`]).
    fn saved_bytes(&self) -> usize {
        0
    }
}

/// Adapter from a [`CustomBackward`] to the tape's own backward.
struct Custom<B>(B);

impl<B: CustomBackward> Backward for Custom<B> {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[&Value],
        needs: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        let views: Vec<ArrayViewD<'_, f64>> = inputs.iter().map(|v| v.view()).collect();
        self.0.backward(grad, &views, needs)
    }

    fn saved_bytes(&self) -> usize {
        self.0.saved_bytes()
    }
}

impl Tape {
    /// Records an operation computed outside the tape: its `value` (with variable `names`,
    /// kept if the value is boxes-shaped with one name per variable), its `operands`, and
    /// its backward (built, and kept, only if an operand requires a gradient).
    ///
    /// ```
    /// use gr_core::tape::{CustomBackward, Tape};
    /// use gr_core::Result;
    /// use ndarray::{arr1, ArrayD, ArrayViewD};
    ///
    /// /// The elements of a vector in reverse order.
    /// fn reversed(a: &ArrayViewD<f64>) -> ArrayD<f64> {
    ///     let mut v: Vec<f64> = a.iter().copied().collect();
    ///     v.reverse();
    ///     ArrayD::from_shape_vec(a.raw_dim(), v).unwrap()
    /// }
    ///
    /// /// Reverses a vector; the backward reverses the cotangent.
    /// struct Reverse;
    /// impl CustomBackward for Reverse {
    ///     fn backward(&self, g: ArrayD<f64>, _: &[ArrayViewD<f64>], _: &[bool])
    ///         -> Result<Vec<Option<ArrayD<f64>>>> {
    ///         Ok(vec![Some(reversed(&g.view()))])
    ///     }
    /// }
    ///
    /// let mut tape = Tape::new();
    /// let x = tape.input(arr1(&[1.0, 2.0, 3.0]), true)?;
    /// let r = reversed(&tape.value(x)?);
    /// let y = tape.custom("reverse", r, None, &[x], || Reverse)?;
    /// let w = tape.constant(arr1(&[1.0, 0.0, 0.0]))?;
    /// let loss = tape.mul(y, w)?;
    /// let loss = tape.sum(loss)?;
    /// let grads = tape.backward(loss)?;
    /// assert_eq!(grads.get(x).unwrap().as_slice().unwrap(), &[0.0, 0.0, 1.0]);
    /// # Ok::<(), gr_core::GrError>(())
    /// ```
    ///
    /// # Errors
    /// [`GrError::Tape`](crate::GrError::Tape) for an operand of another tape or a value with more than
    /// [`MAX_NDIM`](super::MAX_NDIM) axes.
    pub fn custom<B: CustomBackward + 'static>(
        &mut self,
        op: &'static str,
        value: ArrayD<f64>,
        names: Option<Vec<String>>,
        operands: &[Var],
        backward: impl FnOnce() -> B,
    ) -> Result<Var> {
        for &v in operands {
            self.node(v, op)?;
        }
        Self::check_ndim(op, value.shape())?;
        let value = Value::new(value, names);
        Ok(self.push(op, value, operands, || Custom(backward())))
    }
}
