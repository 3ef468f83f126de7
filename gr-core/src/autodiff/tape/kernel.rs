//! The kernel node: a generated constraint kernel on the boxes of a variable
//! ([`Tape::constraint`], [`Tape::constraint_on`]), whose backward ([`KernelBackward`]) is the
//! kernel's adjoint on the same device.

use ndarray::{ArrayD, Ix5};

use crate::device::Device;
use crate::error::{GrError, Result};
use crate::kernel::PointKernel;

use super::{tape_err, Backward, Tape, Value, Var};

impl Tape {
    /// The generated kernel `K` on the interior of every box of `boxes`: one node whose
    /// forward is [`cpu::forward::<K>`](crate::cpu::forward) and whose backward is
    /// [`cpu::adjoint::<K>`](crate::cpu::adjoint) (the generated pointwise adjoint and the transposed
    /// stencils; the gradient covers every point of the boxes, ghosts included).
    ///
    /// `boxes` must carry variable names ([`Tape::input_boxes`], [`Tape::named`], or an
    /// operation on such a variable); the kernel reads its inputs by name. The result has axes
    /// (box, output, x, y, z) over the interior (`N − 2g` points per axis) and carries the
    /// names of the kernel's outputs.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape or without variable names; the errors
    /// of [`cpu::forward`](crate::cpu::forward) (a missing field, bad `dx` or parameters, boxes too small).
    pub fn constraint<K: PointKernel>(
        &mut self,
        boxes: Var,
        dx: f64,
        params: &[f64],
    ) -> Result<Var> {
        self.constraint_on::<K>(Device::Cpu, boxes, dx, params)
    }

    /// [`Tape::constraint`] on `device`: the node's forward is
    /// [`Device::forward::<K>`](Device::forward) and its backward
    /// [`Device::adjoint::<K>`](Device::adjoint), both on `device`.
    ///
    /// # Errors
    /// As [`Tape::constraint`], and for the GPU those of [`Device::forward`].
    pub fn constraint_on<K: PointKernel>(
        &mut self,
        device: Device,
        boxes: Var,
        dx: f64,
        params: &[f64],
    ) -> Result<Var> {
        let op = format!("constraint::<{}>", K::INFO.name);
        let node = self.node(boxes, &op)?;
        let Value::Boxes(b) = &node.value else {
            return Err(tape_err(
                &op,
                format!(
                    "kernel {} needs boxes with variable names, but {boxes:?} has none (record \
                     it with input_boxes, or give it names with named)",
                    K::INFO.name
                ),
            ));
        };
        let out = device.forward::<K>(b, dx, params)?;
        let names = K::INFO.outputs.iter().map(|s| s.to_string()).collect();
        let value = Value::new(out.into_dyn(), Some(names));
        let params = params.to_vec();
        Ok(
            self.push("constraint", value, &[boxes], move || KernelBackward::<K> {
                device,
                dx,
                params,
                _kernel: std::marker::PhantomData,
            }),
        )
    }
}

/// `constraint::<K>`: the generated adjoint.
struct KernelBackward<K> {
    device: Device,
    dx: f64,
    params: Vec<f64>,
    _kernel: std::marker::PhantomData<fn() -> K>,
}

impl<K: PointKernel> Backward for KernelBackward<K> {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[&Value],
        _: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        let Value::Boxes(b) = inputs[0] else {
            return Err(tape_err(
                "constraint backward",
                "the input lost its variable names",
            ));
        };
        let out_bar = grad
            .view()
            .into_dimensionality::<Ix5>()
            .map_err(|e| GrError::Shape {
                what: format!("tape backward of kernel {}: the cotangent", K::INFO.name),
                expected: "(box, output, x, y, z)".into(),
                got: e.to_string(),
            })?;
        let (dev, dx) = (self.device, self.dx);
        let g = dev.adjoint::<K>(b, dx, &self.params, out_bar)?;
        Ok(vec![Some(g.into_dyn())])
    }
}
