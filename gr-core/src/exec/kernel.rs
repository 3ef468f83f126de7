//! The interface between the `constraint!` macro and the executors.
//!
//! The macro turns a set of tensor equations into a type implementing [`PointKernel`]: a
//! pointwise function from the field values `u`, their first derivatives `d1` and second
//! derivatives `d2` at one grid point to the outputs, plus its reverse-mode adjoint and the
//! metadata ([`KernelInfo`]) that tells an executor which derivatives to compute with which
//! stencil. The executors own the stencils; the pointwise code never sees the grid.

use crate::boxes::{var_indices, Boxes};
use crate::error::{GrError, Result};
use crate::real::Real;
use crate::stencil::check_dx;
// The stencil order of `KernelInfo::order`, defined with the stencils.
pub use crate::stencil::StencilOrder;

/// The one-dimensional stencil of a [`D1Slot`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum D1Kind {
    /// The centred first derivative of the kernel's [`StencilOrder`].
    #[default]
    Centred,
    /// The 4th-order first derivative biased to `+axis` (offsets −1..=3), which advection
    /// by a shift component `β > 0` uses (GRTeclyn's "upwind" stencil).
    Upwind,
    /// The 4th-order first derivative biased to `−axis` (offsets −3..=1), which advection
    /// by `β ≤ 0` uses (GRTeclyn's "downwind" stencil).
    Downwind,
    /// The Kreiss–Oliger dissipation operator along `axis`, `(f₋₃ − 6f₋₂ + 15f₋₁ − 20f₀ +
    /// 15f₊₁ − 6f₊₂ + f₊₃)/(64Δx)` (GRTeclyn's `dissipation_term`).
    Dissipation,
}

impl D1Kind {
    /// Ghost points each side that the stencil reads (the centred one: its order's).
    #[must_use]
    pub const fn ghost(self, order: StencilOrder) -> usize {
        match self {
            D1Kind::Centred => order.ghost(),
            D1Kind::Upwind | D1Kind::Downwind | D1Kind::Dissipation => 3,
        }
    }
}

/// A one-dimensional stencil the kernel reads, scaled by `1/dx`: the first derivative
/// `d_axis u[input]` (centred, or one-sided for advection) or the dissipation operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct D1Slot {
    /// Index into [`KernelInfo::inputs`].
    pub input: usize,
    /// Spatial axis, 0 = x, 1 = y, 2 = z.
    pub axis: usize,
    /// Which stencil.
    pub kind: D1Kind,
}

/// A second derivative the kernel reads: `d_a d_b u[input]` with `a <= b`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct D2Slot {
    /// Index into [`KernelInfo::inputs`].
    pub input: usize,
    /// First axis (the smaller one).
    pub a: usize,
    /// Second axis (`>= a`).
    pub b: usize,
}

/// Everything an executor (or a user) needs to know about a generated kernel.
#[derive(Clone, Copy, Debug)]
pub struct KernelInfo {
    /// The name of the generated type.
    pub name: &'static str,
    /// Input components, in the order of `u`: scalars by name, vectors `name1..name3`,
    /// symmetric pairs `name11, name12, name13, name22, name23, name33` (GRChombo order).
    pub inputs: &'static [&'static str],
    /// Output components, in the order of `out`, named like the inputs.
    pub outputs: &'static [&'static str],
    /// Run-time scalar parameters, in the order of `params`.
    pub params: &'static [&'static str],
    /// The default value of each parameter (the DSL's `params { name = value }`; 0 where
    /// none is given), in the order of [`KernelInfo::params`].
    pub param_defaults: &'static [f64],
    /// First derivatives the kernel reads, in the order of `d1`.
    pub d1: &'static [D1Slot],
    /// Second derivatives the kernel reads, in the order of `d2`.
    pub d2: &'static [D2Slot],
    /// Stencil order of the derivatives.
    pub order: StencilOrder,
    /// Where the Γ^i of each Ricci tensor in the kernel comes from (`"evolved Gamma"`,
    /// `"metric"`), for the record.
    pub gamma_sources: &'static [&'static str],
    /// Number of operations of the forward pointwise function after CSE.
    pub forward_ops: usize,
    /// Number of operations of the adjoint pointwise function after CSE.
    pub adjoint_ops: usize,
    /// The kernel's WGSL compute shaders in `f64`, or why they cannot exist.
    pub wgsl_f64: Result<WgslShaders, &'static str>,
    /// The kernel's WGSL compute shaders in `f32`, or why they do not exist (e.g. a
    /// hand-written kernel).
    pub wgsl_f32: Result<WgslShaders, &'static str>,
}

impl KernelInfo {
    /// Ghost points each side of a box's interior that the kernel's stencils read: its
    /// order's, or 3 where it reads a one-sided or dissipation stencil.
    #[must_use]
    pub const fn ghost(&self) -> usize {
        let mut g = self.order.ghost();
        let mut k = 0;
        while k < self.d1.len() {
            let gk = self.d1[k].kind.ghost(self.order);
            if gk > g {
                g = gk;
            }
            k += 1;
        }
        g
    }
}

/// WGSL compute shaders of a kernel, generated from the same DAG as its Rust code. The
/// binding layout and the metadata buffers they read are documented in `gr-macros`
/// (`emit_wgsl`); each shader's entry point is `main`.
#[derive(Clone, Copy, Debug)]
pub struct WgslShaders {
    /// Outputs at every interior point.
    pub forward: &'static str,
    /// Pointwise adjoint: cotangents of the input values and of every derivative slot.
    pub adjoint: &'static str,
    /// Transposed stencils in gather form: every point collects from its neighbours.
    pub gather: &'static str,
}

/// A pointwise kernel generated by `constraint!`.
///
/// Slice lengths: `u` = `INFO.inputs.len()`, `d1` = `INFO.d1.len()`, `d2` = `INFO.d2.len()`,
/// `params` = `INFO.params.len()`, `out` = `INFO.outputs.len()`. Derivatives are physical
/// (already divided by `dx` or `dx²`).
pub trait PointKernel: Send + Sync + 'static {
    /// The kernel's metadata.
    const INFO: KernelInfo;

    /// Evaluates the outputs at one point (or one set of SIMD lanes).
    fn forward<S: Real>(u: &[S], d1: &[S], d2: &[S], params: &[f64], out: &mut [S]);

    /// Reverse mode of a linear plus quadratic function of the outputs,
    /// `Σ_k out_bar[k] · out_k + ½ Σ_k out_weight[k] · out_k²`: the cotangent of output `k` is
    /// `out_bar[k] + out_weight[k] · out_k`. Writes the outputs to `out` (as
    /// [`PointKernel::forward`]) and the cotangents of the inputs to `u_bar`, `d1_bar` and
    /// `d2_bar` (every entry: 0 for what the outputs do not depend on).
    ///
    /// With `out_weight` zero this is the vector–Jacobian product with given cotangents; with
    /// `out_bar` zero and `out_weight[k] = 2 c_k` it is the gradient of the loss
    /// `Σ_k c_k out_k²`, computed in the same pass as the outputs.
    #[allow(clippy::too_many_arguments)]
    fn adjoint<S: Real>(
        u: &[S],
        d1: &[S],
        d2: &[S],
        params: &[f64],
        out_bar: &[S],
        out_weight: &[f64],
        out: &mut [S],
        u_bar: &mut [S],
        d1_bar: &mut [S],
        d2_bar: &mut [S],
    );
}

/// Checks that `boxes` can be the input of the kernel `info`: cubic boxes with more than
/// twice its ghost points per edge, one name per variable, and every input field; returns the
/// index of each input on the variable axis.
///
/// # Errors
/// [`GrError::Shape`] naming the kernel and the expected shape, or
/// [`GrError::MissingField`].
pub(crate) fn check_boxes(info: &KernelInfo, boxes: &Boxes) -> Result<Vec<usize>> {
    let s = boxes.data.shape();
    if s[2] != s[3] || s[3] != s[4] || s[1] != boxes.vars.len() {
        return Err(GrError::Shape {
            what: "box data (box, variable, x, y, z)".into(),
            expected: format!("(boxes, {}, N, N, N)", boxes.vars.len()),
            got: format!("{s:?}"),
        });
    }
    let (n, nv) = (s[2], s[1]);
    let g = info.ghost();
    if n <= 2 * g {
        return Err(GrError::Shape {
            what: format!(
                "boxes for kernel {} ({:?}-order stencils, {g} ghost points)",
                info.name, info.order
            ),
            expected: format!("(boxes, {nv}, N, N, N) with N > {}", 2 * g),
            got: format!("{s:?}"),
        });
    }
    var_indices(&boxes.vars, info.inputs, info.name)
}

/// Checks the arguments every executor of `K` takes: `dx` finite and > 0, one parameter per
/// entry of `K::INFO.params`.
///
/// # Errors
/// [`GrError::InvalidParameter`] naming the kernel and what is wrong.
pub(crate) fn check_call<K: PointKernel>(dx: f64, params: &[f64]) -> Result<()> {
    let info = &K::INFO;
    check_dx(dx)?;
    if params.len() != info.params.len() {
        return Err(GrError::InvalidParameter {
            name: format!("params of kernel {}", info.name),
            why: format!(
                "the kernel takes {} parameter(s) [{}], got {}",
                info.params.len(),
                info.params.join(", "),
                params.len()
            ),
        });
    }
    Ok(())
}
