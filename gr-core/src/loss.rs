//! The constraint loss of physics-aware training and its gradient.
//!
//! ```text
//! L_GR = w_H · mean(H²) + w_M · mean(M_i²)
//! ```
//!
//! with the first mean over the interior points and the second over the interior points and
//! the three components of `M_i`: with the default weights `w_H = w_M = 1` this is exactly
//! `torch.mean(H*H) + torch.mean(M*M)` of TorchGRTL's loss (`../shared/data/README.md` §4), with
//! H and `M_i` the CCZ4 constraints of [`ccz4`](crate::ccz4::constraints) (GRChombo's formulas, 4th-order
//! stencils, interior `(N − 4)³` points per box).
//!
//! Over several boxes, **the loss is that of all boxes together**: the means run over every
//! interior point of every box ([`Reduction::Total`]), which for boxes of one size is the mean
//! of the per-box losses. [`Reduction::PerBox`] gives each box its own loss `L_b` instead.
//!
//! The gradient `dL/d(input)` is computed by the generated adjoint of the constraint kernel
//! ([`cpu::adjoint`](crate::cpu::adjoint), or the GPU's with [`LossOptions::device`]) with the
//! output cotangents `2 w_H H / n_H` and `2 w_M M_i / n_M`; it has
//! the shape of the boxes, (box, variable, x, y, z), and covers every point, ghosts included
//! (the stencils read the ghosts). The same loss is also available as a node graph on a
//! [`Tape`] ([`constraint_loss_on_tape`]), to compose with other differentiable operations.
//!
//! ```no_run
//! use gr_core::ccz4::{self, Ricci};
//! # fn main() -> gr_core::Result<()> {
//! let boxes = gr_core::grtl::read("state.dat".as_ref(), 16)?;
//! let (loss, grad) = ccz4::constraint_loss(&boxes, 1.0 / 16.0, Ricci::Evolved)?;
//! assert_eq!(grad.shape(), boxes.data.shape());
//! # let _ = loss;
//! # Ok(())
//! # }
//! ```

use ndarray::{s, Array5, Axis};

use crate::boxes::Boxes;
use crate::ccz4::{self, Ccz4Evolved, Ccz4Metric, Ricci};
use crate::cpu;
use crate::device::Device;
use crate::error::{GrError, Result};
use crate::kernel::PointKernel;
use crate::tape::{Tape, Var};

/// The weights `w_H` and `w_M` of the two terms of the loss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    /// `w_H`, the weight of `mean(H²)`.
    pub h: f64,
    /// `w_M`, the weight of `mean(M_i²)`.
    pub m: f64,
}

impl Default for LossWeights {
    /// `w_H = w_M = 1`.
    fn default() -> Self {
        LossWeights { h: 1.0, m: 1.0 }
    }
}

/// Everything that defines the loss besides the data and `dx`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossOptions {
    /// Which Ricci tensor H uses (default [`Ricci::Metric`]).
    pub ricci: Ricci,
    /// The weights of the two terms (default 1 and 1).
    pub weights: LossWeights,
    /// The cosmological constant Λ of the constraints (default 0).
    pub lambda: f64,
    /// Where the constraint kernel and its adjoint run (default [`Device::Cpu`]).
    pub device: Device,
}

impl LossOptions {
    /// The loss with Ricci variant `ricci`, weights 1 and Λ = 0.
    #[must_use]
    pub fn new(ricci: Ricci) -> Self {
        LossOptions {
            ricci,
            ..LossOptions::default()
        }
    }

    /// With the weights `w_H = h`, `w_M = m`.
    #[must_use]
    pub fn weights(self, h: f64, m: f64) -> Self {
        LossOptions {
            weights: LossWeights { h, m },
            ..self
        }
    }

    /// With the cosmological constant Λ.
    #[must_use]
    pub fn lambda(self, lambda: f64) -> Self {
        LossOptions { lambda, ..self }
    }

    /// Running on `device`.
    #[must_use]
    pub fn device(self, device: Device) -> Self {
        LossOptions { device, ..self }
    }

    /// Checks that the weights are finite and `>= 0` and Λ is finite.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] naming the bad value.
    pub fn validate(&self) -> Result<()> {
        for (name, w) in [("w_H", self.weights.h), ("w_M", self.weights.m)] {
            if !(w.is_finite() && w >= 0.0) {
                return Err(GrError::InvalidParameter {
                    name: format!("loss weight {name}"),
                    why: format!("{w} must be finite and >= 0"),
                });
            }
        }
        if !self.lambda.is_finite() {
            return Err(GrError::InvalidParameter {
                name: "cosmological constant Lambda".into(),
                why: format!("{} must be finite", self.lambda),
            });
        }
        Ok(())
    }
}

/// Over which points the means of the loss run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Reduction {
    /// One loss for all boxes together: the means over every interior point of every box.
    #[default]
    Total,
    /// One loss per box, `L_b`, the means over the interior points of box `b`; the gradient of
    /// box `b` is `dL_b/d(box b)` (each box's loss depends on that box only).
    PerBox,
}

/// The two terms of the loss and their weighted sum, over some set of points.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossTerms {
    /// `mean(H²)` over the interior points.
    pub mean_h2: f64,
    /// `mean(M_i²)` over the interior points and the three components.
    pub mean_m2: f64,
    /// `w_H · mean_h2 + w_M · mean_m2`.
    pub loss: f64,
}

/// The loss of every box and of all boxes together.
#[derive(Clone, Debug, PartialEq)]
pub struct LossReport {
    /// The loss of each box on its own, in box order.
    pub per_box: Vec<LossTerms>,
    /// The loss of all boxes together (the means over every interior point of every box).
    pub total: LossTerms,
    /// Interior points per box, `(N − 4)³`.
    pub interior_points: usize,
}

/// Checks the options and that there are boxes.
fn check(boxes: &Boxes, opts: &LossOptions) -> Result<()> {
    opts.validate()?;
    if boxes.n_boxes() == 0 {
        return Err(GrError::InvalidParameter {
            name: "boxes of the loss".into(),
            why: "there are no boxes: the means of the loss are over no points".into(),
        });
    }
    Ok(())
}

/// Sums of `H²` and of `M_i²` per box of constraints (box, [Ham, Mom1..3], x, y, z).
fn box_sums(c: &Array5<f64>) -> Vec<(f64, f64)> {
    c.axis_iter(Axis(0))
        .map(|b| {
            let sq = |k: std::ops::Range<usize>| b.slice(s![k, .., .., ..]).mapv(|v| v * v).sum();
            (sq(0..1), sq(1..4))
        })
        .collect()
}

fn terms(sh: f64, sm: f64, points: usize, w: LossWeights) -> LossTerms {
    let mean_h2 = sh / points as f64;
    let mean_m2 = sm / (3 * points) as f64;
    LossTerms {
        mean_h2,
        mean_m2,
        loss: w.h * mean_h2 + w.m * mean_m2,
    }
}

/// The report from the sums of `H²` and of `M_i²` of every box, with `points` interior
/// points per box.
fn report(sums: &[(f64, f64)], points: usize, w: LossWeights) -> LossReport {
    let per_box = sums.iter().map(|&(h, m)| terms(h, m, points, w)).collect();
    let (sh, sm) = sums
        .iter()
        .fold((0.0, 0.0), |(a, b), &(h, m)| (a + h, b + m));
    LossReport {
        per_box,
        total: terms(sh, sm, points * sums.len(), w),
        interior_points: points,
    }
}

/// The loss of every box and of all boxes together, without the gradient.
///
/// # Errors
/// [`GrError::InvalidParameter`] for bad options (see [`LossOptions::validate`]), no boxes,
/// or a bad `dx`; the errors of [`ccz4::constraints`] (a missing CCZ4 variable, boxes smaller
/// than 5³).
pub fn loss_report(boxes: &Boxes, dx: f64, opts: &LossOptions) -> Result<LossReport> {
    let p = [opts.lambda];
    match opts.ricci {
        Ricci::Metric => kernel_loss_report::<Ccz4Metric>(boxes, dx, &p, opts),
        Ricci::Evolved => kernel_loss_report::<Ccz4Evolved>(boxes, dx, &p, opts),
    }
}

/// Checks that the outputs of `K` are the four constraints the loss is made of.
fn check_kernel<K: PointKernel>() -> Result<()> {
    if K::INFO.outputs == ccz4::CONSTRAINT_NAMES {
        Ok(())
    } else {
        Err(GrError::InvalidParameter {
            name: format!("constraint kernel {}", K::INFO.name),
            why: format!(
                "the loss needs the outputs {:?}, the kernel has {:?}",
                ccz4::CONSTRAINT_NAMES,
                K::INFO.outputs
            ),
        })
    }
}

/// [`loss_report`] of any constraint kernel `K` whose outputs are `Ham, Mom1, Mom2, Mom3`
/// (e.g. a modified-gravity formulation written with the DSL), with the kernel's run-time
/// parameters `params`: `opts.ricci` and `opts.lambda` are not used (the kernel and its
/// parameters say which Ricci tensor and which Λ).
///
/// # Errors
/// As [`loss_report`], and [`GrError::InvalidParameter`] if `K` has other outputs.
pub fn kernel_loss_report<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    opts: &LossOptions,
) -> Result<LossReport> {
    check(boxes, opts)?;
    check_kernel::<K>()?;
    let c = opts.device.forward::<K>(boxes, dx, params)?;
    let points = c.shape()[2..].iter().product();
    Ok(report(&box_sums(&c), points, opts.weights))
}

/// The loss and its gradient with respect to every value of `boxes`, axes (box, variable,
/// x, y, z) like `boxes.data`: `dL/d(input)` for [`Reduction::Total`], and for
/// [`Reduction::PerBox`] box `b` of the gradient is `dL_b/d(box b)`.
///
/// # Errors
/// As [`loss_report`].
pub fn loss_with_gradient(
    boxes: &Boxes,
    dx: f64,
    opts: &LossOptions,
    reduction: Reduction,
) -> Result<(LossReport, Array5<f64>)> {
    let p = [opts.lambda];
    match opts.ricci {
        Ricci::Metric => kernel_loss_with_gradient::<Ccz4Metric>(boxes, dx, &p, opts, reduction),
        Ricci::Evolved => kernel_loss_with_gradient::<Ccz4Evolved>(boxes, dx, &p, opts, reduction),
    }
}

/// [`loss_with_gradient`] of any constraint kernel `K` whose outputs are `Ham, Mom1, Mom2,
/// Mom3`, with the kernel's parameters `params` (as [`kernel_loss_report`]).
///
/// # Errors
/// As [`kernel_loss_report`].
pub fn kernel_loss_with_gradient<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    opts: &LossOptions,
    reduction: Reduction,
) -> Result<(LossReport, Array5<f64>)> {
    check(boxes, opts)?;
    check_kernel::<K>()?;
    // Boxes without an interior are rejected by the kernel (hence the `max(1)`, which only
    // keeps the weights finite until then).
    let ni = boxes.n().saturating_sub(2 * K::INFO.order.ghost());
    let points = ni * ni * ni;
    let n = match reduction {
        Reduction::Total => points * boxes.n_boxes(),
        Reduction::PerBox => points,
    }
    .max(1);
    // d/dH (w_H Σ H² / n_H) = 2 w_H H / n_H, and likewise for M_i with n_M = 3 n_H.
    let ch = 2.0 * opts.weights.h / n as f64;
    let cm = 2.0 * opts.weights.m / (3 * n) as f64;
    let weights = [ch, cm, cm, cm];
    if opts.device != Device::Cpu {
        // Two passes: the constraints, then the adjoint with `out_bar = weights · out`.
        let mut out_bar = opts.device.forward::<K>(boxes, dx, params)?;
        let rep = report(&box_sums(&out_bar), points, opts.weights);
        for (mut c, w) in out_bar.axis_iter_mut(Axis(1)).zip(weights) {
            c.mapv_inplace(|v| w * v);
        }
        let grad = opts
            .device
            .adjoint::<K>(boxes, dx, params, out_bar.view())?;
        return Ok((rep, grad));
    }
    // One pass on the CPU: the adjoint computes H and M itself and seeds them with the
    // weights.
    let (squares, grad) = cpu::squares_and_gradient::<K>(boxes, dx, params, &weights)?;
    let sums: Vec<(f64, f64)> = squares
        .rows()
        .into_iter()
        .map(|r| (r[0], r[1] + r[2] + r[3]))
        .collect();
    Ok((report(&sums, points, opts.weights), grad))
}

/// The loss of all boxes together with weights 1 and Λ = 0, and its gradient `dL/d(input)`,
/// axes (box, variable, x, y, z) over the full boxes: the one-line API,
///
/// ```no_run
/// # use gr_core::ccz4::{self, Ricci};
/// # fn f(boxes: &gr_core::Boxes, dx: f64) -> gr_core::Result<()> {
/// let (loss, grad) = ccz4::constraint_loss(boxes, dx, Ricci::Evolved)?;
/// # Ok(()) }
/// ```
///
/// # Errors
/// As [`loss_report`].
pub fn constraint_loss(boxes: &Boxes, dx: f64, ricci: Ricci) -> Result<(f64, Array5<f64>)> {
    constraint_loss_with(boxes, dx, &LossOptions::new(ricci))
}

/// [`constraint_loss`] with any [`LossOptions`] (weights, Λ).
///
/// # Errors
/// As [`loss_report`].
pub fn constraint_loss_with(
    boxes: &Boxes,
    dx: f64,
    opts: &LossOptions,
) -> Result<(f64, Array5<f64>)> {
    let (rep, grad) = loss_with_gradient(boxes, dx, opts, Reduction::Total)?;
    Ok((rep.total.loss, grad))
}

/// The loss of each box, `L_b`, and the gradient whose box `b` is `dL_b/d(box b)`.
///
/// # Errors
/// As [`loss_report`].
pub fn per_box_loss(boxes: &Boxes, dx: f64, opts: &LossOptions) -> Result<(Vec<f64>, Array5<f64>)> {
    let (rep, grad) = loss_with_gradient(boxes, dx, opts, Reduction::PerBox)?;
    Ok((rep.per_box.iter().map(|t| t.loss).collect(), grad))
}

/// The loss of all boxes together as a node graph on `tape`: one constraint node
/// ([`Tape::constraint`]), then `w_H · mean(square(H)) + w_M · mean(square(M))`. `boxes` must
/// carry the CCZ4 variable names ([`Tape::input_boxes`]). The result is a scalar; its
/// backward gives the same gradient as [`constraint_loss_with`].
///
/// # Errors
/// As [`loss_report`], and the errors of [`Tape::constraint`].
pub fn constraint_loss_on_tape(
    tape: &mut Tape,
    boxes: Var,
    dx: f64,
    opts: &LossOptions,
) -> Result<Var> {
    let p = [opts.lambda];
    match opts.ricci {
        Ricci::Metric => kernel_loss_on_tape::<Ccz4Metric>(tape, boxes, dx, &p, opts),
        Ricci::Evolved => kernel_loss_on_tape::<Ccz4Evolved>(tape, boxes, dx, &p, opts),
    }
}

/// [`constraint_loss_on_tape`] of any constraint kernel `K` whose outputs are `Ham, Mom1,
/// Mom2, Mom3`, with the kernel's parameters `params` (as [`kernel_loss_report`]): the loss a
/// training loop of a modified-gravity formulation differentiates.
///
/// # Errors
/// As [`constraint_loss_on_tape`], and [`GrError::InvalidParameter`] if `K` has other
/// outputs.
pub fn kernel_loss_on_tape<K: PointKernel>(
    tape: &mut Tape,
    boxes: Var,
    dx: f64,
    params: &[f64],
    opts: &LossOptions,
) -> Result<Var> {
    opts.validate()?;
    check_kernel::<K>()?;
    let c = tape.constraint_on::<K>(opts.device, boxes, dx, params)?;
    if c.shape()[0] == 0 {
        return Err(GrError::InvalidParameter {
            name: "boxes of the loss".into(),
            why: "there are no boxes: the means of the loss are over no points".into(),
        });
    }
    let h = tape.slice_axis(c, 1, 0..1)?;
    let m = tape.slice_axis(c, 1, 1..4)?;
    let h2 = tape.square(h)?;
    let m2 = tape.square(m)?;
    let lh = tape.mean(h2)?;
    let lm = tape.mean(m2)?;
    let lh = tape.scale(lh, opts.weights.h)?;
    let lm = tape.scale(lm, opts.weights.m)?;
    tape.add(lh, lm)
}

/// The normalised loss `L(corrected) / L(baseline)` and its gradient with respect to
/// `corrected` (the baseline is a constant), e.g. a network's corrected state against the
/// interpolated state it started from: below 1 means the correction reduced the constraint
/// violation.
#[derive(Clone, Debug, PartialEq)]
pub struct NormalisedLoss {
    /// `corrected / baseline`.
    pub ratio: f64,
    /// `L(corrected)`.
    pub corrected: f64,
    /// `L(baseline)`.
    pub baseline: f64,
    /// `d ratio / d(corrected)`, axes (box, variable, x, y, z) of the corrected boxes.
    pub grad: Array5<f64>,
}

/// `L(corrected) / L(baseline)` (both the loss of all their boxes together, with the same
/// `dx` and options) and its gradient with respect to `corrected`.
///
/// # Errors
/// As [`loss_report`] for either state, and [`GrError::InvalidParameter`] if `L(baseline)`
/// is not finite and `> 0` (the ratio would be undefined).
pub fn normalised_loss(
    corrected: &Boxes,
    baseline: &Boxes,
    dx: f64,
    opts: &LossOptions,
) -> Result<NormalisedLoss> {
    let base = loss_report(baseline, dx, opts)?.total.loss;
    if !(base.is_finite() && base > 0.0) {
        return Err(GrError::InvalidParameter {
            name: "baseline loss".into(),
            why: format!(
                "L(baseline) = {base}: the normalised loss needs a finite baseline loss > 0"
            ),
        });
    }
    let (l, mut grad) = constraint_loss_with(corrected, dx, opts)?;
    grad.mapv_inplace(|g| g / base);
    Ok(NormalisedLoss {
        ratio: l / base,
        corrected: l,
        baseline: base,
        grad,
    })
}
