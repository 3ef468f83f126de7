//! The [`Conv3d`] layer: its configuration, parameters and initialisation, and the tape node
//! that records its forward value and computes its backward.

use gr_core::rng::SplitMix64;
use gr_core::tape::{CustomBackward, Tape, Var};
use gr_core::GrError;
use ndarray::{Array1, ArrayD, ArrayViewD, Axis, CowArray, IxDyn};

use super::backend::{ConvBackend, Kernels};
use super::geom::{Geom, Padding};
use crate::error::{NnError, Result};
use crate::module::{Module, ParamSpec};

/// A 3-D convolution with stride 1, as PyTorch's `nn.Conv3d(in, out, k, padding=...,
/// bias=...)`: parameters `weight` (out, in, k, k, k) and, optionally, `bias` (out).
/// Computed by the kernels of its [`ConvBackend`] ([`ConvBackend::Auto`] unless
/// [`Conv3d::with_backend`] says otherwise).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Conv3d {
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    padding: Padding,
    bias: bool,
    backend: ConvBackend,
}

impl Conv3d {
    /// A convolution from `in_channels` to `out_channels` with a cubic kernel of edge
    /// `kernel`.
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] for a zero channel count or kernel size, or an even
    /// kernel with [`Padding::Same`].
    pub fn new(
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        padding: Padding,
        bias: bool,
    ) -> Result<Self> {
        if in_channels == 0 || out_channels == 0 {
            return Err(NnError::invalid(
                "Conv3d channels",
                format!("in {in_channels}, out {out_channels}: both must be at least 1"),
            ));
        }
        if kernel == 0 || (padding == Padding::Same && kernel.is_multiple_of(2)) {
            return Err(NnError::invalid(
                "Conv3d kernel size",
                format!("{kernel}: must be at least 1, and odd for padding 'same'"),
            ));
        }
        Ok(Conv3d {
            in_channels,
            out_channels,
            kernel,
            padding,
            bias,
            backend: ConvBackend::Auto,
        })
    }

    /// The same convolution computed by `backend`.
    ///
    /// # Errors
    /// [`NnError::BackendUnavailable`] for a backend this CPU does not support.
    pub fn with_backend(self, backend: ConvBackend) -> Result<Self> {
        backend.resolve()?;
        Ok(Conv3d { backend, ..self })
    }

    /// The backend asked for (see [`ConvBackend::resolve`] for the one it runs on).
    #[must_use]
    pub fn backend(&self) -> ConvBackend {
        self.backend
    }

    /// Input channels.
    #[must_use]
    pub fn in_channels(&self) -> usize {
        self.in_channels
    }

    /// Output channels.
    #[must_use]
    pub fn out_channels(&self) -> usize {
        self.out_channels
    }

    /// Kernel edge `k`.
    #[must_use]
    pub fn kernel(&self) -> usize {
        self.kernel
    }

    /// The padding mode.
    #[must_use]
    pub fn padding(&self) -> Padding {
        self.padding
    }

    /// Whether the convolution has a bias.
    #[must_use]
    pub fn has_bias(&self) -> bool {
        self.bias
    }

    /// The weight's shape (out, in, k, k, k).
    #[must_use]
    pub fn weight_shape(&self) -> [usize; 5] {
        let k = self.kernel;
        [self.out_channels, self.in_channels, k, k, k]
    }

    /// `in · k³`, the fan-in of one output.
    #[must_use]
    pub fn fan_in(&self) -> usize {
        self.in_channels * self.kernel.pow(3)
    }

    /// The output shape for an input of shape `input` (batch, in, x, y, z).
    ///
    /// # Errors
    /// [`NnError::Shape`] if `input` does not have 5 axes, has another channel count, or (valid
    /// padding) an axis shorter than the kernel.
    pub fn output_shape(&self, input: &[usize]) -> Result<[usize; 5]> {
        Ok(self.geom(input)?.out_shape())
    }

    /// The geometry of the convolution of an input of shape `input`.
    fn geom(&self, input: &[usize]) -> Result<Geom> {
        Geom::new(
            input,
            self.in_channels,
            self.out_channels,
            self.kernel,
            self.padding,
        )
    }

    /// PyTorch's default initialisation: weight and bias uniform in `[-b, b)` with
    /// `b = 1/sqrt(fan_in)` (kaiming-uniform with `a = √5`), the weight drawn first in
    /// memory order, then the bias.
    #[must_use]
    pub fn init(&self, rng: &mut SplitMix64) -> (ArrayD<f64>, Option<ArrayD<f64>>) {
        let b = 1.0 / (self.fan_in() as f64).sqrt();
        let w = ArrayD::from_shape_simple_fn(IxDyn(&self.weight_shape()), || rng.uniform(-b, b));
        let bias = self.bias.then(|| {
            ArrayD::from_shape_simple_fn(IxDyn(&[self.out_channels]), || rng.uniform(-b, b))
        });
        (w, bias)
    }

    /// Records the convolution of `x` (batch, in, x, y, z) with `weight` and `bias` (given
    /// exactly when the convolution has one) as one node of `tape`.
    ///
    /// # Errors
    /// [`NnError::Shape`] for an input, weight or bias of the wrong shape, a bias given to a
    /// convolution without one or missing from one with one; [`NnError::BackendUnavailable`]
    /// for a backend this CPU does not support; tape errors.
    pub fn apply(&self, tape: &mut Tape, x: Var, weight: Var, bias: Option<Var>) -> Result<Var> {
        let g = self.geom(x.shape())?;
        let kernels = self.backend.kernels()?;
        if weight.shape() != self.weight_shape() {
            return Err(NnError::shape(
                "Conv3d weight (out, in, kx, ky, kz)",
                &self.weight_shape(),
                weight.shape(),
            ));
        }
        match bias {
            Some(b) if !self.bias => {
                return Err(NnError::shape(
                    "Conv3d bias (the convolution has none)",
                    &[],
                    b.shape(),
                ))
            }
            Some(b) if b.shape() != [self.out_channels] => {
                return Err(NnError::shape(
                    "Conv3d bias",
                    &[self.out_channels],
                    b.shape(),
                ))
            }
            None if self.bias => {
                return Err(NnError::invalid(
                    "Conv3d bias",
                    "the convolution has a bias but none was given",
                ))
            }
            _ => {}
        }
        let xv = tape.value(x)?;
        let xs = xv.as_standard_layout();
        let wv = tape.value(weight)?;
        let ws = wv.as_standard_layout();
        let bv = bias.map(|b| tape.value(b)).transpose()?;
        let bs = bv.as_ref().map(|b| b.as_standard_layout());
        let out = g.forward(
            kernels,
            slice_of(&xs),
            slice_of(&ws),
            bs.as_ref().map(|b| slice_of(b)),
        );
        let mut operands = vec![x, weight];
        operands.extend(bias);
        Ok(
            tape.custom("conv3d", out.into_dyn(), None, &operands, || ConvBackward {
                geom: g,
                kernels,
            })?,
        )
    }
}

impl Module for Conv3d {
    fn params(&self) -> Vec<ParamSpec> {
        let mut p = vec![ParamSpec::new("weight", &self.weight_shape())];
        if self.bias {
            p.push(ParamSpec::new("bias", &[self.out_channels]));
        }
        p
    }

    fn init(&self, rng: &mut SplitMix64) -> Vec<ArrayD<f64>> {
        let (w, b) = Conv3d::init(self, rng);
        std::iter::once(w).chain(b).collect()
    }

    fn forward(&self, tape: &mut Tape, x: Var, params: &[Var]) -> Result<Var> {
        match params {
            [w] => self.apply(tape, x, *w, None),
            [w, b] => self.apply(tape, x, *w, Some(*b)),
            _ => Err(NnError::invalid(
                "Conv3d parameters",
                format!("expected weight and bias, got {} variables", params.len()),
            )),
        }
    }
}

/// The contiguous data of a standard-layout array.
fn slice_of<'a>(a: &'a CowArray<'_, f64, IxDyn>) -> &'a [f64] {
    // `as_standard_layout` always gives a standard-layout array.
    a.as_slice()
        .unwrap_or_else(|| unreachable!("standard layout"))
}

/// The backward of a [`Conv3d`] node: operands (x, weight[, bias]).
struct ConvBackward {
    geom: Geom,
    kernels: Kernels,
}

impl CustomBackward for ConvBackward {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[ArrayViewD<'_, f64>],
        needs: &[bool],
    ) -> gr_core::Result<Vec<Option<ArrayD<f64>>>> {
        let g = &self.geom;
        let (Some(x), Some(w)) = (inputs.first(), inputs.get(1)) else {
            return Err(GrError::Tape {
                op: "conv3d backward".into(),
                why: format!(
                    "expected the operands (x, weight[, bias]), got {}",
                    inputs.len()
                ),
            });
        };
        let need = |i: usize| needs.get(i).copied().unwrap_or(false);
        let grad = grad.as_standard_layout();
        let gout = g.out_grad(slice_of(&grad));
        let mut result = vec![None; inputs.len()];
        if need(0) {
            let ws = w.as_standard_layout();
            result[0] = Some(g.input_grad(self.kernels, &gout, slice_of(&ws)).into_dyn());
        }
        if need(1) {
            let xs = x.as_standard_layout();
            let gw = self.kernels.weight_grad(g, &gout, slice_of(&xs));
            result[1] = Some(
                ArrayD::from_shape_vec(IxDyn(w.shape()), gw)
                    .unwrap_or_else(|e| unreachable!("weight gradient shape: {e}")),
            );
        }
        if inputs.len() == 3 && need(2) {
            let gb: Array1<f64> = grad.axis_iter(Axis(1)).map(|c| c.sum()).collect();
            result[2] = Some(gb.into_dyn());
        }
        Ok(result)
    }
}
