//! Interpolation of boxes onto a finer grid: PyInterpX-compatible least-squares stencils and
//! a 4th-order Lagrange option, with the exact transpose as a tape node.
//!
//! An [`Interp`] maps boxes of `N³` points, axes (box, variable, x, y, z) as [`Boxes`], to
//! boxes of `n³` points with `n = F·(N − 5) = (N − 6)·F + F` (22 for N = 16, F = 2), the same
//! variables, and the refinement factor F = 2 or 4. It is linear; [`Interp::transpose`] is its
//! exact transpose and [`Interp::record`] puts it on a [`Tape`].
//!
//! # Index map (per axis; the same along x, y and z)
//!
//! Output index `m = F·o + r` (base position `o = 0..=N−6`, sub-position `r = 0..F`) lies at
//! input index coordinate `2 + o + p_r`, i.e. at `2 + m/F` with `align_corners` and at
//! `2 + (m + ½)/F` without:
//!
//! | F | `align_corners = true`: `p_r = r/F` | `align_corners = false`: `p_r = (r + ½)/F` |
//! | --- | --- | --- |
//! | 2 | 0, 1/2 | 1/4, 3/4 |
//! | 4 | 0, 1/4, 1/2, 3/4 | 1/8, 3/8, 5/8, 7/8 |
//!
//! This is PyInterpX 0.2.3's map (`interp(num_points=6, max_degree=3, factor=F,
//! align_corners=A)`): its sub-positions are `numpy.linspace(0, 1, F, endpoint=False)`, shifted
//! by half their spacing without `align_corners`, its output has `(N − 2·3)·F + F` points, and
//! the result of sub-position `r` goes to `r::F` (every F-th point from `r`). For F = 2 it is
//! the map of `../shared/data/README.md` §5. The output points cover the input index interval
//! `[2, N − 3]`: without `align_corners` symmetrically (`2 + 1/(2F)` to `N − 3 − 1/(2F)`), with
//! it from `2` to `N − 3 − 1/F`.
//!
//! **Physical placement.** With input point `i` at `origin + dx·i`, output point `m` is at
//! [`Interp::output_origin`]` + (dx/F)·m`: spacing [`Interp::output_dx`]` = dx/F` and origin
//! `origin + dx·(2 + s/(2F))`, `s = 0` with `align_corners`, `s = 1` without.
//!
//! # Methods
//!
//! * [`Method::LeastSquares`] (PyInterpX): the output of base position `o` reads the `6³`
//!   input points `o..=o+5` on each axis (offsets −2..3 from the base point `o + 2`). The
//!   weights are the tensor product `W_r[a][b][c] = w(p_x)[a]·w(p_y)[b]·w(p_z)[c]` of the 1-D
//!   least-squares fit of a cubic to 6 points, evaluated at the sub-position (PyInterpX fits
//!   the 64 monomials `x^i y^j z^k`, i, j, k ≤ 3, to the 216 points, whose solution is this
//!   product), e.g. `w(1/4) = [−1777/16128, 737/2304, 1709/4032, 1279/4032, 1861/16128,
//!   −1067/16128]`, `w(3/4)` = reversed. It reproduces polynomials of degree ≤ 3 in each
//!   variable, not degree 4. With `align_corners`, PyInterpX replaces the kernel of the
//!   all-zero sub-position `r = (0, 0, 0)` by a copy of the base input value (delta kernel),
//!   and so does this module; sub-positions with `p = 0` on some axes only keep the weights
//!   `w(0) = [−1/9, 26/63, 29/63, 16/63, 1/63, −2/63]` on those axes, which smooth rather than
//!   reproduce the coarse values (PyInterpX's behaviour, kept for compatibility).
//! * [`Method::Lagrange4`]: the tensor product of 1-D cubic Lagrange interpolation through the
//!   4 input points `o+1..=o+4` (offsets −1..2 from the base point), 4th-order accurate and
//!   exact for polynomials of degree ≤ 3 in each variable, on the same output grid. It
//!   interpolates: at `p = 0` its weights are `[0, 1, 0, 0]`, so with `align_corners` every
//!   output point on a coarse line, plane or point is the 1-D/2-D interpolation of the coarse
//!   values there (no delta special case is needed). These are the weights of GRChombo's
//!   `Lagrange<4>` (`Source/AMRInterpolator/Lagrange.impl.hpp`, the interpolator of its
//!   `AMRInterpolator` for extraction and puncture tracking): Fornberg weights on the 4 points
//!   grown alternately around the nearest grid point, which away from box edges are `−1..2`
//!   around the cell containing the point, as here.
//!
//!   It is **not** Chombo's `FourthOrderFineInterp`, which GRChombo's `GRAMRLevel` uses to
//!   fill new fine cells on regrid (and `FourthOrderFillPatch`, for fine ghost cells): that
//!   operator treats the data as *cell averages*: in `FourthOrderInterpStencil` (away from
//!   domain boundaries) it fits a polynomial of *total* degree ≤ 3 to the averages of 33
//!   coarse cells (the 3³ neighbourhood plus the cells at ±2 along each axis) by a
//!   constrained least-squares solve (`FORT_GETCOARSEFINEINTERPMATRIX`; the centre cell's
//!   average is matched exactly) and returns the polynomial's averages over the fine cells. It
//!   is conservative and not separable, and read as point values its output differs from point
//!   interpolation by O(dx²) (a cell average differs from the centre value by dx²/24·∇²u). GRChombo's grid is cell-centred (its
//!   `Coordinates` put point `i` at `(i + ½)·dx`), so its fine points of refinement 2 lie at
//!   the coarse points ±dx/4: the `align_corners = false` geometry; `align_corners = true` is
//!   the vertex-centred one, with the coarse points among the fine ones.
//!
//! # Weights ([`Weights`], least squares only)
//!
//! * [`Weights::Exact`]: the 1-D weights are computed exactly in rational arithmetic. The
//!   3-D kernel of sub-position `r` ([`Interp::kernel`]) is the exact product rounded once to
//!   f64; the map is applied separably (three 1-D passes with the 1-D weights rounded once),
//!   which equals the kernel's application up to rounding (5e-16 and 7e-16 of max |value|
//!   against the `_exactweights` goldens, which apply the kernels). The kernel sums are 1 to
//!   2.2e-16 and polynomials of degree ≤ 3 in each variable are reproduced to rounding.
//! * [`Weights::PyInterpX`]: what PyInterpX applies. It computes the 3-D weights in f64
//!   (normal equations and `numpy.linalg.inv`, within 1.1e-12 of the exact ones), zeroes
//!   those below 1e-10 in magnitude (none here), and then `torch.tensor(list)` rounds them to
//!   **f32** (torch's default dtype) before they are copied into its f64 convolution kernels.
//!   Here each kernel entry is the exact product rounded to f64 and then to f32 (and the 1e-10
//!   rule applied before): the same f32 value for every entry of the factor-2 kernels of
//!   `interp_stencils.json` (PyInterpX's f64 value is within 1.1e-12 of ours, far from an f32
//!   rounding boundary there; for F = 4, which has no golden, an entry whose exact value lay
//!   within ~1e-12 of such a boundary could round the other way). These weights differ from
//!   the exact ones by up to ~4e-9, their kernel sums from 1 by up to 1.3e-8, so the output
//!   differs from the exact-weight output by ~1e-8 relative and does not reproduce even
//!   constants exactly. The 3-D kernel `f32(w_x·w_y·w_z)` is not separable (it differs from
//!   `f32(w_x)·f32(w_y)·f32(w_z)` by up to 4.5e-9, a million times the ~1e-15 agreement the
//!   goldens allow), so these kernels are applied directly: 216 taps per output point.
//!
//! # Tape
//!
//! [`Interp::record`] adds one node ([`Tape::custom`]) whose backward is
//! [`Interp::transpose`], the exact transpose of the same floating-point weights (scatter
//! form). It keeps no array data besides the weights.

mod apply;
mod weights;

use std::sync::Arc;

use ndarray::{Array3, Array5, ArrayD, ArrayView5, ArrayViewD, Ix5};
use rayon::prelude::*;

use crate::boxes::Boxes;
use crate::error::{GrError, Result};
use crate::tape::{CustomBackward, Tape, Var};
use apply::{Kernels3d, Stencil1d, K, SPAN};
use weights::Rational;

/// The refinement factors supported.
pub const FACTORS: [usize; 2] = [2, 4];

/// The smallest box edge the stencil fits in: 6 points.
pub const MIN_POINTS: usize = SPAN + 1;

/// PyInterpX's threshold: kernel weights of smaller magnitude are set to 0.
const ZERO_BELOW: f64 = 1e-10;

/// Which weights the least-squares method applies (see the [module documentation](self)).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Weights {
    /// The exact least-squares weights, each rounded once to f64; applied separably.
    #[default]
    Exact,
    /// PyInterpX 0.2.3's weights: the 3-D kernel entries rounded to f32; applied as 3-D
    /// kernels.
    PyInterpX,
}

/// The interpolation scheme (see the [module documentation](self)).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    /// PyInterpX's tensor-product least-squares cubic fit on 6 points per axis.
    LeastSquares {
        /// Exact or PyInterpX's f32-rounded weights.
        weights: Weights,
    },
    /// Tensor-product cubic Lagrange interpolation on 4 points per axis (4th order).
    Lagrange4,
}

impl Default for Method {
    fn default() -> Self {
        Method::LeastSquares {
            weights: Weights::Exact,
        }
    }
}

/// How an [`Interp`] evaluates its map.
#[derive(Debug)]
enum Executor {
    /// Three 1-D passes, and the delta kernel of PyInterpX's `align_corners` if `delta`.
    Separable { stencil: Stencil1d, delta: bool },
    /// Full 3-D kernels.
    Direct(Kernels3d),
}

/// The weights and the executor of an [`Interp`] (shared by its clones and tape nodes).
#[derive(Debug)]
struct Plan {
    /// Exact 1-D weights per sub-position.
    w1d: Vec<Vec<Rational>>,
    /// Offset of the first 1-D tap from the base position `o`.
    first: usize,
    /// Whether sub-position (0, 0, 0) copies its base input value.
    delta: bool,
    exec: Executor,
}

/// An interpolation onto a grid F times finer (see the [module documentation](self)).
#[derive(Clone, Debug)]
pub struct Interp {
    method: Method,
    factor: usize,
    align_corners: bool,
    plan: Arc<Plan>,
}

impl Interp {
    /// The interpolation by `method` with refinement `factor` (2 or 4) and PyInterpX's
    /// `align_corners` placement.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `factor` is not 2 or 4.
    pub fn new(method: Method, factor: usize, align_corners: bool) -> Result<Self> {
        if !FACTORS.contains(&factor) {
            return Err(GrError::InvalidParameter {
                name: "interpolation factor".into(),
                why: format!("{factor}; the supported factors are 2 and 4"),
            });
        }
        let (fit, first): (fn(Rational) -> Vec<Rational>, usize) = match method {
            Method::LeastSquares { .. } => (weights::least_squares, 0),
            Method::Lagrange4 => (weights::lagrange, 1),
        };
        // Sub-position r at p_r = (2r + s) / (2F).
        let s = i128::from(!align_corners);
        let two_f = 2 * factor as i128;
        let w1d: Vec<Vec<Rational>> = (0..factor as i128)
            .map(|r| fit(Rational::new(2 * r + s, two_f)))
            .collect();
        let delta = align_corners && matches!(method, Method::LeastSquares { .. });
        let exec = match method {
            Method::LeastSquares {
                weights: Weights::PyInterpX,
            } => Executor::Direct(Kernels3d {
                factor,
                k: sub_positions(factor)
                    .map(|r| kernel_entries(&w1d, first, delta, r, Weights::PyInterpX))
                    .collect(),
            }),
            _ => Executor::Separable {
                stencil: Stencil1d {
                    factor,
                    first,
                    taps: w1d[0].len(),
                    w: w1d.iter().flatten().map(|w| w.to_f64()).collect(),
                },
                delta,
            },
        };
        let plan = Plan {
            w1d,
            first,
            delta,
            exec,
        };
        Ok(Interp {
            method,
            factor,
            align_corners,
            plan: Arc::new(plan),
        })
    }

    /// The method.
    #[must_use]
    pub fn method(&self) -> Method {
        self.method
    }

    /// The refinement factor F.
    #[must_use]
    pub fn factor(&self) -> usize {
        self.factor
    }

    /// Whether the output points include the base input points (PyInterpX's
    /// `align_corners`).
    #[must_use]
    pub fn align_corners(&self) -> bool {
        self.align_corners
    }

    /// The sub-cell positions `p_r`, r = 0..F, in input index units (see the index map).
    #[must_use]
    pub fn subcell_positions(&self) -> Vec<f64> {
        let s = if self.align_corners { 0.0 } else { 0.5 };
        (0..self.factor)
            .map(|r| (r as f64 + s) / self.factor as f64)
            .collect()
    }

    /// Output points per axis for input boxes of `n` points per axis: `F·(n − 5)`.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `n < 6`: the 6-point stencil does not fit.
    pub fn output_len(&self, n: usize) -> Result<usize> {
        if n < MIN_POINTS {
            return Err(GrError::InvalidParameter {
                name: "interpolation input box size".into(),
                why: format!(
                    "{n} points per edge; the 6-point stencil needs boxes of at least \
                     {MIN_POINTS}^3 points, shape (boxes, variables, N, N, N) with N >= {MIN_POINTS}"
                ),
            });
        }
        Ok(self.factor * (n - SPAN))
    }

    /// The input index coordinate of output index `m` (per axis): `2 + m/F` with
    /// `align_corners`, `2 + (m + ½)/F` without.
    #[must_use]
    pub fn index_coordinate(&self, m: usize) -> f64 {
        let s = if self.align_corners { 0.0 } else { 0.5 };
        2.0 + (m as f64 + s) / self.factor as f64
    }

    /// The output grid spacing for input spacing `dx`: `dx/F`.
    #[must_use]
    pub fn output_dx(&self, dx: f64) -> f64 {
        dx / self.factor as f64
    }

    /// The position of output point (0, 0, 0) for an input box whose point (0, 0, 0) is at
    /// `origin` and whose spacing is `dx`: `origin + dx·index_coordinate(0)` on each axis.
    #[must_use]
    pub fn output_origin(&self, origin: [f64; 3], dx: f64) -> [f64; 3] {
        origin.map(|o| o + dx * self.index_coordinate(0))
    }

    /// The 6×6×6 kernel of sub-position `r = (r_x, r_y, r_z)` (each `< F`): entry `[a][b][c]`
    /// multiplies input `(o_x + a, o_y + b, o_z + c)`, i.e. offsets `(a−2, b−2, c−2)` from the
    /// base point. For [`Weights::PyInterpX`] it is the kernel applied; otherwise the exact
    /// kernel of the map, the product of the exact 1-D weights rounded once (the map itself is
    /// applied separably, with the 1-D weights rounded once). [`Method::Lagrange4`]'s kernel
    /// is zero outside offsets −1..2. With `align_corners`, the least-squares kernel of
    /// r = (0, 0, 0) is the delta kernel.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if a component of `r` is not below F.
    pub fn kernel(&self, r: [usize; 3]) -> Result<Array3<f64>> {
        if r.iter().any(|&x| x >= self.factor) {
            return Err(GrError::InvalidParameter {
                name: "kernel sub-position".into(),
                why: format!(
                    "{r:?}; each component must be below the factor {}",
                    self.factor
                ),
            });
        }
        let weights = match self.method {
            Method::LeastSquares { weights } => weights,
            Method::Lagrange4 => Weights::Exact,
        };
        let p = &self.plan;
        let k = kernel_entries(&p.w1d, p.first, p.delta, r, weights);
        Array3::from_shape_vec((K, K, K), k.to_vec()).map_err(|e| GrError::Shape {
            what: "interpolation kernel".into(),
            expected: format!("({K}, {K}, {K})"),
            got: e.to_string(),
        })
    }

    /// Interpolates every variable of every box: (box, var, N, N, N) → (box, var, n, n, n),
    /// `n = F·(N − 5)`, the same variable names.
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `N < 6`.
    pub fn apply(&self, boxes: &Boxes) -> Result<Boxes> {
        let out = self.apply_array(boxes.data.view())?;
        Boxes::new(out, boxes.vars.clone())
    }

    /// [`Interp::apply`] on an array with axes (box, var, x, y, z); the boxes must be cubic.
    /// Parallel over boxes × variables (rayon).
    ///
    /// # Errors
    /// [`GrError::Shape`] if the boxes are not cubic, [`GrError::InvalidParameter`] if
    /// `N < 6`.
    pub fn apply_array(&self, x: ArrayView5<'_, f64>) -> Result<Array5<f64>> {
        let s = x.shape();
        if s[2] != s[3] || s[3] != s[4] {
            return Err(GrError::Shape {
                what: "interpolation input (box, variable, x, y, z)".into(),
                expected: "(boxes, variables, N, N, N)".into(),
                got: format!("{s:?}"),
            });
        }
        let (nb, nv, n) = (s[0], s[1], s[2]);
        let m = self.output_len(n)?;
        let plan = &self.plan;
        map_fields(x, (nb, nv, m), n, |src, dst| match &plan.exec {
            Executor::Separable { stencil, delta } => stencil.forward(n, *delta, src, dst),
            Executor::Direct(k) => k.forward(n, src, dst),
        })
    }

    /// The transpose of the map for input boxes of `n` points per axis: the cotangent of the
    /// input, (box, var, n, n, n), from the cotangent `grad` of the output,
    /// (box, var, m, m, m) with `m = F·(n − 5)`. Exact for the floating-point weights applied
    /// (`<J v, w> = <v, Jᵀ w>` to rounding).
    ///
    /// # Errors
    /// [`GrError::InvalidParameter`] if `n < 6`, [`GrError::Shape`] if `grad` does not have
    /// the output shape.
    pub fn transpose(&self, grad: ArrayView5<'_, f64>, n: usize) -> Result<Array5<f64>> {
        let m = self.output_len(n)?;
        let s = grad.shape();
        if s[2..] != [m, m, m] {
            return Err(GrError::Shape {
                what: format!("interpolation cotangent for input boxes of {n}^3 points"),
                expected: format!("(boxes, variables, {m}, {m}, {m})"),
                got: format!("{s:?}"),
            });
        }
        let plan = &self.plan;
        map_fields(grad, (s[0], s[1], n), m, |gdst, gsrc| match &plan.exec {
            Executor::Separable { stencil, delta } => stencil.transpose(n, *delta, gdst, gsrc),
            Executor::Direct(k) => k.transpose(n, gdst, gsrc),
        })
    }

    /// Records the interpolation of `x` (axes (box, var, x, y, z), cubic boxes) on `tape`:
    /// one node whose value is [`Interp::apply_array`] of `x`, with `x`'s variable names if it
    /// has any, and whose backward is [`Interp::transpose`].
    ///
    /// # Errors
    /// [`GrError::Tape`] if `x` belongs to another tape; [`GrError::Shape`] if it does not
    /// have 5 axes or its boxes are not cubic; [`GrError::InvalidParameter`] if `N < 6`.
    pub fn record(&self, tape: &mut Tape, x: Var) -> Result<Var> {
        let value = tape
            .value(x)?
            .into_dimensionality::<Ix5>()
            .map_err(|e| GrError::Shape {
                what: "tape interpolate: the input".into(),
                expected: "(box, variable, x, y, z)".into(),
                got: format!("{:?} ({e})", x.shape()),
            })?;
        let out = self.apply_array(value)?;
        let names = tape.names(x)?.map(<[String]>::to_vec);
        let interp = self.clone();
        tape.custom("interpolate", out.into_dyn(), names, &[x], move || {
            InterpBackward(interp)
        })
    }
}

/// The 6³ kernel entries of sub-position `r` (see [`Interp::kernel`]) from the exact 1-D
/// weights `w1d` (per sub-position, their first tap at offset `first` from the base position);
/// with `delta`, sub-position (0, 0, 0) has the delta kernel.
fn kernel_entries(
    w1d: &[Vec<Rational>],
    first: usize,
    delta: bool,
    r: [usize; 3],
    weights: Weights,
) -> [f64; K * K * K] {
    let mut k = [0.0; K * K * K];
    if delta && r == [0, 0, 0] {
        k[(2 * K + 2) * K + 2] = 1.0;
        return k;
    }
    let [wx, wy, wz] = r.map(|ri| &w1d[ri]);
    for (a, &x) in wx.iter().enumerate() {
        for (b, &y) in wy.iter().enumerate() {
            for (c, &z) in wz.iter().enumerate() {
                let mut w = (x * y * z).to_f64();
                if w.abs() < ZERO_BELOW {
                    w = 0.0;
                }
                if weights == Weights::PyInterpX {
                    // Rounding to f32 is the point (what PyInterpX applies).
                    w = f64::from(w as f32);
                }
                k[((a + first) * K + b + first) * K + c + first] = w;
            }
        }
    }
    k
}

/// The sub-positions `(r_x, r_y, r_z)` in the order of [`Kernels3d`], `(r_x·F + r_y)·F + r_z`.
fn sub_positions(factor: usize) -> impl Iterator<Item = [usize; 3]> {
    (0..factor * factor * factor)
        .map(move |i| [i / (factor * factor), i / factor % factor, i % factor])
}

/// Applies `f(src, dst)` to every (box, variable) field of `x`, whose fields have `n_in³`
/// values, into an array of shape `(boxes, vars, n_out, n_out, n_out)`; parallel over fields.
fn map_fields(
    x: ArrayView5<'_, f64>,
    (nb, nv, n_out): (usize, usize, usize),
    n_in: usize,
    f: impl Fn(&[f64], &mut [f64]) + Sync,
) -> Result<Array5<f64>> {
    let x = x.as_standard_layout();
    let layout_err = |got: String| GrError::Shape {
        what: "interpolation field data".into(),
        expected: format!("({nb}, {nv}, {n_out}, {n_out}, {n_out}), contiguous"),
        got,
    };
    let src = x
        .as_slice()
        .ok_or_else(|| layout_err("a non-contiguous array".into()))?;
    let (len_in, len_out) = (n_in.pow(3), n_out.pow(3));
    let mut out = vec![0.0; nb * nv * len_out];
    out.par_chunks_mut(len_out.max(1))
        .zip(src.par_chunks(len_in.max(1)))
        .for_each(|(dst, src)| f(src, dst));
    Array5::from_shape_vec((nb, nv, n_out, n_out, n_out), out)
        .map_err(|e| layout_err(e.to_string()))
}

/// The backward of [`Interp::record`]: the transpose.
struct InterpBackward(Interp);

impl CustomBackward for InterpBackward {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[ArrayViewD<'_, f64>],
        needs: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        if !needs.first().copied().unwrap_or(false) {
            return Ok(vec![None]);
        }
        let n = inputs
            .first()
            .and_then(|x| x.shape().get(2).copied())
            .unwrap_or(0);
        let g = grad
            .view()
            .into_dimensionality::<Ix5>()
            .map_err(|e| GrError::Shape {
                what: "tape interpolate backward: the cotangent".into(),
                expected: "(box, variable, x, y, z)".into(),
                got: e.to_string(),
            })?;
        Ok(vec![Some(self.0.transpose(g, n)?.into_dyn())])
    }
}
