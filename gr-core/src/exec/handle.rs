//! A generated kernel as a value: [`Kernel`], a `Copy` handle to a static table of the
//! monomorphised entry points of one [`PointKernel`] type (forward, adjoint, the one-pass
//! loss gradient, the tape node; on the CPU and the GPU) and its [`KernelInfo`].
//!
//! Choosing a kernel at run time (a Ricci variant, a formulation, a command-line flag, a
//! configuration key) is then choosing a value, not instantiating a generic function:
//!
//! ```
//! use gr_core::ccz4::Ccz4Metric;
//! use gr_core::{Boxes, Kernel};
//! # fn main() -> gr_core::Result<()> {
//! let kernel = Kernel::of::<Ccz4Metric>();
//! let boxes = Boxes::zeros_ccz4(1, 8);
//! # let mut boxes = boxes;
//! # for v in ["chi", "h11", "h22", "h33", "lapse"] {
//! #     let i = boxes.var_index(v).unwrap();
//! #     boxes.data.index_axis_mut(ndarray::Axis(1), i).fill(1.0);
//! # }
//! let c = kernel.call().param("Lambda", 0.0)?.forward(&boxes, 0.1)?;
//! assert_eq!(c.shape(), &[1, 4, 4, 4, 4]);
//! # Ok(()) }
//! ```
//!
//! A [`Call`] is a kernel with its named parameters ([`Params`], the DSL's defaults unless
//! set), the [`Device`] it runs on, and whether its inputs are validated first (by default:
//! every input finite, χ > 0 and the metric positive definite where the kernel reads them;
//! [`Call::unchecked`] skips that, for states that are unphysical on purpose).

use std::fmt;

use ndarray::{Array2, Array5, ArrayView5, ArrayViewMut5};

use crate::boxes::Boxes;
use crate::cpu;
use crate::device::Device;
use crate::error::{GrError, Result};
use crate::kernel::{check_boxes, KernelInfo, PointKernel};
use crate::tape::{Tape, Var};
use crate::validate;

type ForwardFn = fn(Device, &Boxes, f64, &[f64]) -> Result<Array5<f64>>;
type ForwardIntoFn = fn(&Boxes, &[usize], f64, &[f64], ArrayViewMut5<'_, f64>) -> Result<()>;
type AdjointFn = fn(Device, &Boxes, f64, &[f64], ArrayView5<'_, f64>) -> Result<Array5<f64>>;
type SquaresFn = fn(&Boxes, f64, &[f64], &[f64]) -> Result<(Array2<f64>, Array5<f64>)>;
type TapeFn = fn(&mut Tape, Device, Var, f64, &[f64]) -> Result<Var>;

/// The entry points of one kernel type, monomorphised once.
struct Table {
    info: KernelInfo,
    forward: ForwardFn,
    forward_into: ForwardIntoFn,
    adjoint: AdjointFn,
    squares_and_gradient: SquaresFn,
    on_tape: TapeFn,
}

/// The table of `K`, a promoted constant (one per kernel type, in the binary's data).
struct TableOf<K>(std::marker::PhantomData<K>);

impl<K: PointKernel> TableOf<K> {
    const TABLE: Table = Table {
        info: K::INFO,
        forward: |device, boxes, dx, p| device.forward::<K>(boxes, dx, p),
        forward_into: cpu::forward_into::<K>,
        adjoint: |device, boxes, dx, p, out_bar| device.adjoint::<K>(boxes, dx, p, out_bar),
        squares_and_gradient: cpu::squares_and_gradient::<K>,
        on_tape: |tape, device, boxes, dx, p| tape.constraint_on::<K>(device, boxes, dx, p),
    };
}

/// A generated kernel, chosen at run time: a `Copy` handle to the entry points of one
/// [`PointKernel`] type and its metadata (module docs).
#[derive(Clone, Copy)]
pub struct Kernel {
    table: &'static Table,
}

impl Kernel {
    /// The handle of kernel type `K`.
    #[must_use]
    pub const fn of<K: PointKernel>() -> Self {
        Kernel {
            table: &TableOf::<K>::TABLE,
        }
    }

    /// The kernel's metadata.
    #[must_use]
    pub fn info(self) -> &'static KernelInfo {
        &self.table.info
    }

    /// The name of the generated type.
    #[must_use]
    pub fn name(self) -> &'static str {
        self.table.info.name
    }

    /// The kernel's parameters with their defaults.
    #[must_use]
    pub fn params(self) -> Params {
        Params::defaults(self.info())
    }

    /// A call of the kernel: default parameters, on the CPU, inputs validated.
    pub fn call(self) -> Call {
        Call {
            kernel: self,
            params: self.params(),
            device: Device::Cpu,
            checked: true,
        }
    }

    /// The outputs on the interior of every box with the default parameters, on the CPU,
    /// inputs validated: `self.call().forward(boxes, dx)`.
    ///
    /// # Errors
    /// As [`Call::forward`].
    pub fn forward(self, boxes: &Boxes, dx: f64) -> Result<Array5<f64>> {
        self.call().forward(boxes, dx)
    }
}

impl PartialEq for Kernel {
    /// Two handles are equal if they are of the same kernel type (same table).
    fn eq(&self, other: &Self) -> bool {
        std::ptr::eq(self.table, other.table) || self.info().name == other.info().name
    }
}

impl fmt::Debug for Kernel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("Kernel").field(&self.name()).finish()
    }
}

/// The run-time parameters of a kernel, by name: each starts at the DSL's default.
#[derive(Clone, Debug, PartialEq)]
pub struct Params {
    kernel: &'static str,
    names: &'static [&'static str],
    values: Vec<f64>,
}

impl Params {
    /// The parameters of the kernel `info` describes, at their defaults.
    #[must_use]
    pub fn defaults(info: &KernelInfo) -> Self {
        Params {
            kernel: info.name,
            names: info.params,
            values: info.param_defaults.to_vec(),
        }
    }

    /// Sets parameter `name` to `value`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if the kernel has no such parameter (the message lists
    /// those it has) or `value` is not finite.
    pub fn set(&mut self, name: &str, value: f64) -> Result<()> {
        let Some(k) = self.names.iter().position(|n| *n == name) else {
            return Err(GrError::InvalidParameter {
                name: name.into(),
                why: format!(
                    "not a parameter of kernel {} (its parameters: {})",
                    self.kernel,
                    if self.names.is_empty() {
                        "none".to_string()
                    } else {
                        self.names.join(", ")
                    }
                ),
            });
        };
        if !value.is_finite() {
            return Err(GrError::InvalidParameter {
                name: name.into(),
                why: format!("{value} must be finite"),
            });
        }
        self.values[k] = value;
        Ok(())
    }

    /// Sets every parameter, in the kernel's order ([`KernelInfo::params`]).
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] unless `values` has one finite value per parameter.
    pub fn set_all(&mut self, values: &[f64]) -> Result<()> {
        if values.len() != self.names.len() || !values.iter().all(|v| v.is_finite()) {
            return Err(GrError::InvalidParameter {
                name: format!("params of kernel {}", self.kernel),
                why: format!(
                    "the kernel takes {} finite value(s) [{}], got {values:?}",
                    self.names.len(),
                    self.names.join(", ")
                ),
            });
        }
        self.values.copy_from_slice(values);
        Ok(())
    }

    /// The value of parameter `name`, if the kernel has it.
    #[must_use]
    pub fn get(&self, name: &str) -> Option<f64> {
        self.names
            .iter()
            .position(|n| *n == name)
            .map(|k| self.values[k])
    }

    /// The names, in the kernel's order.
    #[must_use]
    pub fn names(&self) -> &'static [&'static str] {
        self.names
    }

    /// The values, in the kernel's order (what the generated code reads).
    #[must_use]
    pub fn values(&self) -> &[f64] {
        &self.values
    }
}

/// A kernel with its parameters, device and validation: what every entry point that
/// evaluates a kernel takes (module docs).
#[derive(Clone, Debug, PartialEq)]
#[must_use]
pub struct Call {
    kernel: Kernel,
    params: Params,
    device: Device,
    checked: bool,
}

impl Call {
    /// With parameter `name` set to `value`.
    ///
    /// # Errors
    /// As [`Params::set`].
    pub fn param(mut self, name: &str, value: f64) -> Result<Self> {
        self.params.set(name, value)?;
        Ok(self)
    }

    /// With every parameter set from `values`, in the kernel's order.
    ///
    /// # Errors
    /// As [`Params::set_all`].
    pub fn values(mut self, values: &[f64]) -> Result<Self> {
        self.params.set_all(values)?;
        Ok(self)
    }

    /// With every parameter of `params` (of this kernel).
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `params` are another kernel's.
    pub fn params(mut self, params: Params) -> Result<Self> {
        if params.names != self.params.names || params.kernel != self.params.kernel {
            return Err(GrError::InvalidParameter {
                name: format!("parameters of kernel {}", params.kernel),
                why: format!("the call is of kernel {}", self.kernel.name()),
            });
        }
        self.params = params;
        Ok(self)
    }

    /// Running on `device`.
    pub fn device(self, device: Device) -> Self {
        Call { device, ..self }
    }

    /// Without validating the inputs: for states that are unphysical on purpose (χ ≤ 0 or
    /// a metric that is not positive definite somewhere), which the kernel then computes on
    /// as it would on any numbers.
    pub fn unchecked(self) -> Self {
        Call {
            checked: false,
            ..self
        }
    }

    /// The kernel.
    #[must_use]
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// The parameters.
    #[must_use]
    pub fn parameters(&self) -> &Params {
        &self.params
    }

    /// The device.
    #[must_use]
    pub fn on(&self) -> Device {
        self.device
    }

    /// Whether the inputs are validated before the kernel runs.
    #[must_use]
    pub fn is_checked(&self) -> bool {
        self.checked
    }

    /// Validates `boxes` as the inputs of the kernel (unless [`Call::unchecked`]): every
    /// value the kernel reads finite, χ > 0 and `h_ij` positive definite if the kernel reads
    /// them.
    ///
    /// # Errors
    /// [`GrError::NonFinite`] or [`GrError::BadState`] at the first bad point.
    pub fn validate(&self, boxes: &Boxes) -> Result<()> {
        if !self.checked {
            return Ok(());
        }
        let info = self.kernel.info();
        // The shape first: a box too small or a missing field is the error to report.
        check_boxes(info, boxes)?;
        let origin = format!("input of kernel {}", info.name);
        validate::check_kernel_inputs(boxes, info.inputs, &origin)
    }

    /// The outputs on the interior of every box, axes (box, output, x, y, z).
    ///
    /// # Errors
    /// Those of [`Call::validate`]; [`GrError::MissingField`] for an input the boxes lack;
    /// [`GrError::InvalidParameter`] for a bad `dx` or boxes too small; on the GPU those of
    /// [`Device::forward`].
    pub fn forward(&self, boxes: &Boxes, dx: f64) -> Result<Array5<f64>> {
        self.validate(boxes)?;
        (self.kernel.table.forward)(self.device, boxes, dx, self.params.values())
    }

    /// [`Call::forward`] of the boxes `which` only, into those boxes of `out` (shaped as
    /// [`Call::forward`]'s result for every box; the others are left as they are), on the
    /// CPU: [`cpu::forward_into`]. The boxes are validated as a whole (unless
    /// [`Call::unchecked`]).
    ///
    /// # Errors
    /// As [`Call::forward`] and [`cpu::forward_into`]; [`GrError::InvalidParameter`] if the
    /// call is on the GPU.
    pub fn forward_into(
        &self,
        boxes: &Boxes,
        which: &[usize],
        dx: f64,
        out: ArrayViewMut5<f64>,
    ) -> Result<()> {
        if self.device != Device::Cpu {
            return Err(GrError::InvalidParameter {
                name: "device".into(),
                why: format!(
                    "the outputs of some of the boxes are computed on the CPU only, not on the \
                     {}: use Call::forward",
                    self.device
                ),
            });
        }
        self.validate(boxes)?;
        (self.kernel.table.forward_into)(boxes, which, dx, self.params.values(), out)
    }

    /// Reverse mode of [`Call::forward`]: the gradient of `Σ out_bar · forward(boxes)` with
    /// respect to every value of `boxes`, axes (box, var, x, y, z).
    ///
    /// # Errors
    /// As [`Call::forward`], and [`GrError::Shape`] if `out_bar` is not shaped as the output.
    pub fn adjoint(&self, boxes: &Boxes, dx: f64, out_bar: ArrayView5<f64>) -> Result<Array5<f64>> {
        self.validate(boxes)?;
        (self.kernel.table.adjoint)(self.device, boxes, dx, self.params.values(), out_bar)
    }

    /// The sums of squares of the outputs per box, axes (box, output), and the gradient of
    /// `Σ_k coeffs[k] Σ_{boxes, points} out_k²` with respect to every value of `boxes`, in
    /// one pass on the CPU (on the GPU: the forward, then the adjoint).
    ///
    /// # Errors
    /// As [`Call::forward`], and [`GrError::InvalidParameter`] unless `coeffs` has one finite
    /// entry per output.
    pub fn squares_and_gradient(
        &self,
        boxes: &Boxes,
        dx: f64,
        coeffs: &[f64],
    ) -> Result<(Array2<f64>, Array5<f64>)> {
        self.validate(boxes)?;
        let p = self.params.values();
        if self.device == Device::Cpu {
            return (self.kernel.table.squares_and_gradient)(boxes, dx, p, coeffs);
        }
        let outputs = self.kernel.info().outputs.len();
        if coeffs.len() != outputs || !coeffs.iter().all(|c| c.is_finite()) {
            return Err(GrError::InvalidParameter {
                name: format!("loss coefficients of kernel {}", self.kernel.name()),
                why: format!("need {outputs} finite values, one per output, got {coeffs:?}"),
            });
        }
        let mut out_bar = (self.kernel.table.forward)(self.device, boxes, dx, p)?;
        let squares = Array2::from_shape_fn((out_bar.shape()[0], outputs), |(b, k)| {
            out_bar
                .index_axis(ndarray::Axis(0), b)
                .index_axis(ndarray::Axis(0), k)
                .iter()
                .map(|v| v * v)
                .sum()
        });
        // The cotangent of output k is the derivative of `c_k out_k²`, `2 c_k out_k`.
        for (mut o, c) in out_bar.axis_iter_mut(ndarray::Axis(1)).zip(coeffs) {
            o.mapv_inplace(|v| 2.0 * c * v);
        }
        let grad = (self.kernel.table.adjoint)(self.device, boxes, dx, p, out_bar.view())?;
        Ok((squares, grad))
    }

    /// The kernel as one node of `tape` over the boxes `boxes` (see [`Tape::constraint_on`]):
    /// the outputs on the interior, whose backward is the kernel's adjoint. The values on a
    /// tape are intermediate results (a network's output during training), so this entry
    /// point does not validate them.
    ///
    /// # Errors
    /// Those of [`Tape::constraint_on`].
    pub fn on_tape(&self, tape: &mut Tape, boxes: Var, dx: f64) -> Result<Var> {
        (self.kernel.table.on_tape)(tape, self.device, boxes, dx, self.params.values())
    }
}
