//! The adjoint: how the work is divided ([`Split`], tasks of a box's block of rows), where
//! the output cotangents come from ([`Seed`]), the gradient's allocation, and each task's
//! pointwise step, which puts the slot cotangents in the slab that the gather reads.

use ndarray::{Array2, Array5, ArrayView5};
use rayon::prelude::*;

use crate::boxes::Boxes;
use crate::error::{GrError, Result};
use crate::kernel::PointKernel;
use crate::lanes::{OnChunk, OnLanes};

use super::call::AdjointCall;
use super::chunk::{chunks, store_unchecked, Chunk};
use super::gather::{AlignedZeros, Gather};
use super::plan::{Buffers, Plan};
use super::shared::SharedOut;
use super::{contiguous, into_array5};

/// [`squares_and_gradient`] with the work divided as `split` says. The results do not depend
/// on it.
pub(super) fn squares_and_gradient_in_blocks<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    coeffs: &[f64],
    split: Split,
) -> Result<(Array2<f64>, Array5<f64>)> {
    let plan = Plan::new::<K>(boxes, dx, params)?;
    // SAFETY: `squares_run` writes every value of the gradient (see `run_adjoint`).
    unsafe {
        fresh_gradient(&plan, boxes, |grad| {
            squares_run::<K>(&plan, boxes, params, coeffs, split, grad)
        })
    }
}

/// The sums of squares of [`squares_and_gradient`], with its gradient written to `grad` (every
/// value; `grad` has the shape of `boxes.data`).
pub(super) fn squares_run<K: PointKernel>(
    plan: &Plan,
    boxes: &Boxes,
    params: &[f64],
    coeffs: &[f64],
    split: Split,
    grad: SharedOut,
) -> Result<Array2<f64>> {
    if coeffs.len() != plan.n_out || coeffs.iter().any(|c| !c.is_finite()) {
        return Err(GrError::InvalidParameter {
            name: format!("loss coefficients of kernel {}", K::INFO.name),
            why: format!(
                "expected {} finite coefficients (outputs {}), got {coeffs:?}",
                plan.n_out,
                K::INFO.outputs.join(", ")
            ),
        });
    }
    let (nb, ni) = (boxes.n_boxes(), plan.ni);
    // Per (box, interior row y, output): each row's sum is written by the one task that owns
    // it, and the rows are added up in a fixed order below.
    let mut rows = vec![0.0; nb * ni * plan.n_out];
    // The seed of output k is the derivative of `c_k out_k²`, `2 c_k out_k`.
    let weights: Vec<f64> = coeffs.iter().map(|c| 2.0 * c).collect();
    let seed = Seed::Quadratic {
        weights: &weights,
        squares: SharedOut(rows.as_mut_ptr(), rows.len()),
    };
    run_adjoint::<K>(plan, boxes, params, seed, split, grad)?;
    Ok(Array2::from_shape_fn((nb, plan.n_out), |(b, k)| {
        (0..ni).map(|y| rows[(b * ni + y) * plan.n_out + k]).sum()
    }))
}

/// Where the pointwise adjoint's output cotangents come from.
#[derive(Clone, Copy)]
enum Seed<'a> {
    /// Given at every interior point, axes (box, output, x, y, z).
    Given(&'a [f64]),
    /// `weights[k] · out_k`; the sums of `out_k²` over each interior row are written to
    /// `squares`, axes (box, interior row y, output).
    Quadratic {
        weights: &'a [f64],
        squares: SharedOut,
    },
}

/// How the adjoint divides its work (`None`: the default). The results do not depend on it.
#[derive(Clone, Copy, Default)]
pub(super) struct Split {
    /// Blocks of gridpoint rows along y per box ([`adjoint_blocks`]).
    blocks: Option<usize>,
    /// Gridpoint rows per pass of the gather ([`Gather::new`]).
    pass_rows: Option<usize>,
}

/// [`adjoint`] with the work divided as `split` says. The result does not depend on it.
pub(super) fn adjoint_in_blocks<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    out_bar: ArrayView5<f64>,
    split: Split,
) -> Result<Array5<f64>> {
    let plan = Plan::new::<K>(boxes, dx, params)?;
    let (nb, n, ni) = (boxes.n_boxes(), plan.n, plan.ni);
    let expected = [nb, plan.n_out, ni, ni, ni];
    if out_bar.shape() != expected {
        let g = plan.g;
        return Err(GrError::Shape {
            what: format!(
                "out_bar of kernel {} (box, output [{}], x, y, z over the interior: N - 2·{g} \
                 points per axis, N = {n})",
                K::INFO.name,
                K::INFO.outputs.join(", ")
            ),
            expected: format!("{expected:?}"),
            got: format!("{:?}", out_bar.shape()),
        });
    }
    let ob = out_bar.as_standard_layout();
    let ob = contiguous(ob.as_slice(), "out_bar")?;
    // SAFETY: `run_adjoint` writes every value of the gradient.
    let ((), grad) = unsafe {
        fresh_gradient(&plan, boxes, |grad| {
            run_adjoint::<K>(&plan, boxes, params, Seed::Given(ob), split, grad)
        })?
    };
    Ok(grad)
}

/// The shape of the gradient with respect to `boxes`: that of `boxes.data`.
pub(super) fn gradient_shape(plan: &Plan, boxes: &Boxes) -> [usize; 5] {
    let n = plan.n;
    [boxes.n_boxes(), plan.nv, n, n, n]
}

/// A new gradient array for `boxes` that `fill` writes (given its values, uninitialised), and
/// what `fill` returns.
///
/// # Safety
/// Where it returns `Ok`, `fill` has written every value of the gradient.
unsafe fn fresh_gradient<T>(
    plan: &Plan,
    boxes: &Boxes,
    fill: impl FnOnce(SharedOut) -> Result<T>,
) -> Result<(T, Array5<f64>)> {
    let shape = gradient_shape(plan, boxes);
    let len = shape.iter().product();
    // Not zeroed: `fill` writes each value, first with a store (a zeroed allocation is a
    // `memset` of the whole gradient).
    let mut grad: Vec<f64> = Vec::with_capacity(len);
    let t = fill(SharedOut(grad.as_mut_ptr(), len))?;
    // SAFETY: all `len` values are initialised (guaranteed by the caller).
    unsafe { grad.set_len(len) };
    Ok((
        t,
        into_array5(shape, grad, "adjoint output (box, var, x, y, z)")?,
    ))
}

/// Writes the gradient of [`adjoint`] and [`squares_and_gradient`] for the output cotangents
/// of `seed` to `grad` (the values of an array of [`gradient_shape`], which may be
/// uninitialised): every value of it, where it returns `Ok`.
fn run_adjoint<K: PointKernel>(
    plan: &Plan,
    boxes: &Boxes,
    params: &[f64],
    seed: Seed<'_>,
    split: Split,
    grad: SharedOut,
) -> Result<()> {
    let data = boxes.data.as_standard_layout();
    let data = contiguous(data.as_slice(), "box data")?;
    let len: usize = gradient_shape(plan, boxes).iter().product();
    assert_eq!(grad.1, len, "gradient of the wrong size");
    if len > 0 {
        // The tasks of `AdjointRun` cover every (box, row y) once, and each writes its rows
        // of every variable and x-plane (the first `2g` planes by zeroing them, the others in
        // the gather; the variables no slot reads by zeroing them whole).
        plan.dispatch(AdjointRun::<K> {
            plan,
            split,
            data,
            seed,
            params,
            grad,
            kernel: std::marker::PhantomData,
        });
    }
    Ok(())
}

/// Gridpoint rows per block of the adjoint should not be fewer than this (each block
/// recomputes the pointwise adjoint of `2g` interior rows of the block before).
const MIN_ADJOINT_ROWS: usize = 16;

/// Blocks of gridpoint rows along y per box of the adjoint: one if there are at least as many
/// boxes as threads, else enough to give every thread a task, but no block shorter than
/// [`MIN_ADJOINT_ROWS`] rows. The blocks only decide which task computes what, not the values.
fn adjoint_blocks(n_boxes: usize, n: usize, threads: usize) -> usize {
    let want = threads.div_ceil(n_boxes.max(1));
    want.clamp(1, (n / MIN_ADJOINT_ROWS).max(1))
}

/// Runs the adjoint in tasks of (box, block of gridpoint rows `y0..y1`).
///
/// A task owns rows `y0..y1` of every variable and x-plane of the gradient of its box. It
/// walks the interior x-planes `qx` in order and, within a plane, passes of
/// [`Gather::pass_rows`] gridpoint rows: first the pointwise adjoint of the interior rows
/// `qy` the pass reads that it has not done yet (from `max(y0 − 2g, 0)` on, so a block
/// recomputes `2g` rows of the block before), which adds `ū` to gridpoint row
/// `(qx + g, qy + g)` if that row is the task's and puts the slot cotangents in the slab
/// ([`Gather`]); then the pass's gridpoint rows collect from the slab, for each shift `sx`,
/// the taps with `ox + g = sx`, and add them to gridpoint rows `(qx + sx, y)`. Every gradient
/// value thus gathers, from its neighbours and in a fixed order (by `qx`; `ū` before the
/// taps; the taps of a sum in the order of [`Gather::rows`]), the contributions of every tap
/// whose source is interior, and is written by one task only: the result depends neither on
/// the blocks, nor on the passes, nor on the number of threads.
struct AdjointRun<'a, K> {
    plan: &'a Plan,
    split: Split,
    data: &'a [f64],
    seed: Seed<'a>,
    params: &'a [f64],
    grad: SharedOut,
    kernel: std::marker::PhantomData<fn() -> K>,
}

impl<K: PointKernel> OnLanes for AdjointRun<'_, K> {
    type Output = ();

    fn run<S: Chunk>(self) {
        let (plan, split, data, seed) = (self.plan, self.split, self.data, self.seed);
        let (params, grad) = (self.params, self.grad);
        let (n, ni) = (plan.n, plan.ni);
        let box_len = plan.nv * n * n * n;
        let obox_len = plan.n_out * ni * ni * ni;
        let blocks = split
            .blocks
            .unwrap_or_else(|| adjoint_blocks(grad.1 / box_len, n, rayon::current_num_threads()));
        let yb = n.div_ceil(blocks.clamp(1, n));
        let gather = &Gather::new(plan, yb, split.pass_rows);
        let tasks: Vec<(usize, usize)> = (0..grad.1 / box_len)
            .flat_map(|b| (0..n.div_ceil(yb)).map(move |j| (b, j)))
            .collect();
        let slab_len = gather.slab_len(plan);
        tasks.into_par_iter().for_each_init(
            || {
                // The zeros the slab's layout relies on (before each slot's rows, and after
                // each row's interior values) are never written.
                (Buffers::<S>::new(plan), AlignedZeros::new(slab_len))
            },
            |(buf, slab), (b, j)| {
                let task = Task {
                    plan,
                    gather,
                    db: &data[b * box_len..(b + 1) * box_len],
                    seed: match seed {
                        Seed::Given(ob) => BoxSeed::Given(&ob[b * obox_len..(b + 1) * obox_len]),
                        Seed::Quadratic { weights, squares } => BoxSeed::Quadratic {
                            weights,
                            squares,
                            at: b * ni * plan.n_out,
                        },
                    },
                    grad,
                    gb: b * box_len,
                    y0: j * yb,
                    y1: ((j + 1) * yb).min(n),
                };
                S::enter(Planes::<K, S> {
                    task: &task,
                    slab: &mut slab.values_mut()[..slab_len],
                    buf,
                    params,
                    kernel: std::marker::PhantomData,
                });
            },
        );
    }
}

/// The work of one [`Task`], plane by plane.
struct Planes<'a, K, S> {
    task: &'a Task<'a>,
    slab: &'a mut [f64],
    buf: &'a mut Buffers<S>,
    params: &'a [f64],
    kernel: std::marker::PhantomData<fn() -> K>,
}

impl<K: PointKernel, S: Chunk> OnChunk<S> for Planes<'_, K, S> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let Planes {
            task,
            slab,
            buf,
            params,
            ..
        } = self;
        let (n, g, ni, gather) = (task.plan.n, task.plan.g, task.plan.ni, task.gather);
        // Gridpoint plane x first receives from interior plane max(x − 2g, 0): planes 0..2g
        // are zeroed before, and the gather of interior plane qx writes the first values of
        // plane qx + 2g. The variables no slot reads are zeroed whole.
        task.zero_unread();
        for x in 0..2 * g {
            task.zero_plane(x);
        }
        let (rows, m) = (gather.pass_rows, gather.ring_rows);
        let passes = (task.y1 - task.y0).div_ceil(rows);
        // Slab row v holds interior row qy = v + y0 − 2g (zeros if it is not interior).
        let first = task.y0 as isize - 2 * g as isize;
        for qx in 0..ni {
            // With one pass, the rows that are not interior are at the same positions in
            // every plane.
            let zero_again = qx == 0 || passes > 1;
            let mut next = first;
            for k in 0..passes {
                let ys = task.y0 + k * rows;
                let ye = (ys + rows).min(task.y1);
                while next < ye as isize {
                    let pos = (next - first) as usize % m;
                    match usize::try_from(next) {
                        Ok(qy) if qy < ni => {
                            task.pointwise_row::<K, S>(qx, qy, slab, pos, params, buf);
                        }
                        _ if zero_again => task.zero_slab_row(slab, pos),
                        _ => {}
                    }
                    next += 1;
                }
                let window = k * rows % m;
                if (ye - ys) * n >= S::W {
                    task.gather_pass::<S>(slab, qx, ys..ye, window);
                } else {
                    task.gather_pass::<f64>(slab, qx, ys..ye, window);
                }
            }
        }
    }
}

/// One task of the adjoint: block `y0..y1` of the gridpoint rows of one box (see
/// [`AdjointRun`]).
pub(super) struct Task<'a> {
    pub(super) plan: &'a Plan,
    pub(super) gather: &'a Gather,
    /// The box's data.
    db: &'a [f64],
    /// The box's output cotangents.
    seed: BoxSeed<'a>,
    /// The gradient of all boxes; this task writes the rows `y0..y1` of box `gb` only.
    pub(super) grad: SharedOut,
    /// Offset of the box in `grad`.
    pub(super) gb: usize,
    y0: usize,
    y1: usize,
}

/// [`Seed`] for one box.
#[derive(Clone, Copy)]
enum BoxSeed<'a> {
    /// The box's output cotangents, axes (output, x, y, z).
    Given(&'a [f64]),
    /// As [`Seed::Quadratic`]; the box's row sums start at `squares[at]`.
    Quadratic {
        weights: &'a [f64],
        squares: SharedOut,
        at: usize,
    },
}

impl Task<'_> {
    /// Zeroes the task's rows of box x-plane `x` of every variable that a slot reads.
    fn zero_plane(&self, x: usize) {
        let n = self.plan.n;
        for var in (0..self.plan.nv).filter(|&v| !self.plan.var_taps[v].is_empty()) {
            let at = self.gb + ((var * n + x) * n + self.y0) * n;
            // SAFETY: rows y0..y1 of this box belong to this task alone, and they lie in the
            // gradient (`zero` checks the bounds).
            unsafe { self.grad.zero(at, (self.y1 - self.y0) * n) };
        }
    }

    /// Zeroes the task's rows of every x-plane of the variables that no slot reads (the gather
    /// gives them nothing; only `ū` is added to them, later).
    fn zero_unread(&self) {
        let n = self.plan.n;
        let rows = (self.y1 - self.y0) * n;
        for var in (0..self.plan.nv).filter(|&v| self.plan.var_taps[v].is_empty()) {
            let first = self.gb + (var * n * n + self.y0) * n;
            if rows == n * n {
                // All the rows: the variable's whole box, in one piece.
                // SAFETY: as below, for every plane at once.
                unsafe { self.grad.zero(first, n * n * n) };
                continue;
            }
            for x in 0..n {
                // SAFETY: rows y0..y1 of this box belong to this task alone, and they lie in
                // the gradient (`zero` checks the bounds).
                unsafe { self.grad.zero(first + x * n * n, rows) };
            }
        }
    }

    /// Pointwise adjoint over interior row `yi` of interior x-plane `xi`: adds `ū` to the
    /// gradient (and, for [`BoxSeed::Quadratic`], the outputs' squares to the row sums) if its
    /// gridpoint row `yi + g` is the task's, and stores the slot cotangents at ring position
    /// `pos` (and its mirror, see [`Gather`]).
    // Inlined into the caller's `Chunk::enter` (see `gather_pass`).
    #[inline(always)]
    fn pointwise_row<K: PointKernel, S: Chunk>(
        &self,
        xi: usize,
        yi: usize,
        slab: &mut [f64],
        pos: usize,
        params: &[f64],
        buf: &mut Buffers<S>,
    ) {
        let plan = self.plan;
        let (n, g, ni) = (plan.n, plan.g, plan.ni);
        let gt = self.gather;
        let ni2 = ni * ni;
        let ni3 = ni2 * ni;
        let zero = S::from_f64(0.0);
        let Buffers {
            u,
            der,
            out,
            out_sq,
            out_bar,
            u_bar,
            der_bar,
        } = buf;
        let own = (self.y0..self.y1).contains(&(yi + g));
        out_sq.fill(zero);
        // The interior row's first point in gridpoint row (var 0, xi + g, yi + g) of the
        // gradient; variable `var`'s is `var · N³` further on.
        let u_row = self.gb + ((xi + g) * n + yi + g) * n + g;
        // Where the row goes in the slab, and how far on its mirror is, if it has one.
        let (row_at, mirror_at) = gt.at(plan, pos);
        let mirror = mirror_at.map(|m| m - row_at);
        assert!(
            slab.len() == gt.slab_len(plan) && pos < gt.ring_rows,
            "slot slab of the wrong size"
        );
        let out_weight = match self.seed {
            BoxSeed::Given(_) => &plan.zero_weights[..],
            BoxSeed::Quadratic { weights, .. } => {
                out_bar.fill(zero);
                weights
            }
        };
        for (zs, skip) in chunks(ni, S::W) {
            plan.eval_point(self.db, xi * n * n + yi * n + zs, u, der);
            if let BoxSeed::Given(obb) = self.seed {
                let base = xi * ni2 + yi * ni + zs;
                for (o, v) in out_bar.iter_mut().enumerate() {
                    let i = o * ni3 + base;
                    *v = S::load(&obb[i..i + S::W]);
                }
            }
            let (d1, d2) = der.split_at(plan.n_d1);
            let (d1_bar, d2_bar) = der_bar.split_at_mut(plan.n_d1);
            S::enter(AdjointCall::<K, S> {
                u,
                d1,
                d2,
                params,
                out_bar,
                out_weight,
                out,
                u_bar,
                d1_bar,
                d2_bar,
                kernel: std::marker::PhantomData,
            });
            for (sq, &v) in out_sq.iter_mut().zip(out.iter()) {
                *sq += v.squares_from(skip);
            }
            if own {
                let at = u_row + zs;
                // One check for every variable's values.
                assert!(
                    at + plan.u_var_max + S::W <= self.grad.1,
                    "gradient row out of range"
                );
                for (v, &var_at) in u_bar.iter().zip(&plan.u_var) {
                    // SAFETY: row yi + g is the task's and written before (plane xi + g <=
                    // xi + 2g), and in bounds (checked above).
                    let dst = unsafe { self.grad.row_unchecked(var_at + at, S::W) };
                    v.add_from(dst, skip);
                }
            }
            // Slot s's values go to s · seg + row_at.
            let mut at = row_at + zs;
            for &v in der_bar.iter() {
                // Lanes an earlier chunk did are overwritten with the same values (the
                // arithmetic is lane-wise, so a point's results do not depend on its lane).
                // SAFETY: s < slots, and row_at + zs + W <= 2g + pos · N + ni, and also with
                // the mirror's (ring_rows · N) more, is within slot s's seg values (pos <
                // ring_rows, and a mirrored pos < 2g), of the slab's size (checked above).
                unsafe { store_unchecked(v, slab, at) };
                if let Some(m) = mirror {
                    // SAFETY: as above.
                    unsafe { store_unchecked(v, slab, at + m) };
                }
                at += gt.seg;
            }
        }
        if let (true, BoxSeed::Quadratic { squares, at, .. }) = (own, self.seed) {
            // SAFETY: row yi of this box is the task's (`own`), and lies in `squares`
            // (`row` checks the bounds).
            let sums = unsafe { squares.row(at + yi * plan.n_out, plan.n_out) };
            for (sum, sq) in sums.iter_mut().zip(out_sq.iter()) {
                *sum += sq.lane_sum();
            }
        }
    }

    /// Zeroes the interior values of ring position `pos` (and of its mirror) of every slot:
    /// a row along y that is not interior.
    fn zero_slab_row(&self, slab: &mut [f64], pos: usize) {
        let (plan, gt) = (self.plan, self.gather);
        let (at, mirror) = gt.at(plan, pos);
        for slot in slab.chunks_exact_mut(gt.seg) {
            for a in std::iter::once(at).chain(mirror) {
                slot[a..a + plan.ni].fill(0.0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::{forward, squares_and_gradient_into};
    use crate::kernel::{D1Kind, D1Slot, D2Slot, KernelInfo, StencilOrder};
    use crate::real::Real;
    use crate::stencil::Stencil;

    /// o = a·d_x b + d_y d_z a + b·d_x d_x a + d_z a · d_x d_y b: every x-offset of the
    /// transposed stencils and a mixed derivative in each plane.
    struct Mix<const SIXTH: bool>;

    impl<const SIXTH: bool> PointKernel for Mix<SIXTH> {
        const INFO: KernelInfo = KernelInfo {
            name: "Mix",
            inputs: &["a", "b"],
            outputs: &["o"],
            params: &[],
            param_defaults: &[],
            d1: &[
                D1Slot {
                    input: 1,
                    axis: 0,
                    kind: D1Kind::Centred,
                },
                D1Slot {
                    input: 0,
                    axis: 2,
                    kind: D1Kind::Centred,
                },
            ],
            d2: &[
                D2Slot {
                    input: 0,
                    a: 1,
                    b: 2,
                },
                D2Slot {
                    input: 0,
                    a: 0,
                    b: 0,
                },
                D2Slot {
                    input: 1,
                    a: 0,
                    b: 1,
                },
            ],
            order: if SIXTH {
                StencilOrder::Sixth
            } else {
                StencilOrder::Fourth
            },
            gamma_sources: &[],
            forward_ops: 8,
            adjoint_ops: 16,
            wgsl_f64: Err("test kernel"),
            wgsl_f32: Err("test kernel"),
        };

        fn forward<S: Real>(u: &[S], d1: &[S], d2: &[S], _: &[f64], out: &mut [S]) {
            out[0] = u[0] * d1[0] + d2[0] + u[1] * d2[1] + d1[1] * d2[2];
        }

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
        ) {
            Self::forward(u, d1, d2, params, out);
            let o = out_bar[0] + S::from_f64(out_weight[0]) * out[0];
            u_bar[0] = o * d1[0];
            u_bar[1] = o * d2[1];
            d1_bar[0] = o * u[0];
            d1_bar[1] = o * d2[2];
            d2_bar[0] = o;
            d2_bar[1] = o * u[1];
            d2_bar[2] = o * d1[1];
        }
    }

    fn pseudo_random(shape: [usize; 5], seed: u64) -> Array5<f64> {
        let mut rng = crate::rng::SplitMix64(seed);
        Array5::from_shape_simple_fn(shape, || rng.uniform(-0.5, 0.5))
    }

    /// The gradient of `Σ w · o` by the reference stencils: `Mix`'s pointwise adjoint at every
    /// interior point, `ū` added there and each slot's cotangents spread by
    /// [`Stencil::apply_transposed`]. Vars as in [`check`]: b, x, a.
    fn reference_adjoint<const SIXTH: bool>(
        boxes: &Boxes,
        dx: f64,
        w: &Array5<f64>,
    ) -> Array5<f64> {
        let info = &Mix::<SIXTH>::INFO;
        let var = |input: usize| [2, 0][input];
        let mut grad = Array5::zeros(boxes.data.raw_dim());
        let ni = w.shape()[2];
        for b in 0..boxes.n_boxes() {
            let field = |input: usize| boxes.data.slice(ndarray::s![b, var(input), .., .., ..]);
            let stencils: Vec<(usize, Stencil)> = (info.d1.iter())
                .map(|d| (d.input, Stencil::of_d1(info.order, d, dx).unwrap()))
                .chain(
                    (info.d2.iter()).map(|d| (d.input, Stencil::of_d2(info.order, d, dx).unwrap())),
                )
                .collect();
            let der: Vec<ndarray::Array3<f64>> = stencils
                .iter()
                .map(|(input, st)| {
                    let mut d = ndarray::Array3::zeros([ni; 3]);
                    st.apply(field(*input), d.view_mut()).unwrap();
                    d
                })
                .collect();
            let g = info.ghost();
            let mut bars = vec![ndarray::Array3::zeros([ni; 3]); stencils.len()];
            for (x, y, z) in ndarray::indices([ni; 3]) {
                let u = [0, 1].map(|i| field(i)[[x + g, y + g, z + g]]);
                let d: Vec<f64> = der.iter().map(|d| d[[x, y, z]]).collect();
                let (d1, d2) = d.split_at(info.d1.len());
                let (mut out, mut u_bar) = ([0.0], [0.0; 2]);
                let (mut d1_bar, mut d2_bar) = (vec![0.0; d1.len()], vec![0.0; d2.len()]);
                let seed = [w[[b, 0, x, y, z]]];
                Mix::<SIXTH>::adjoint(
                    &u,
                    d1,
                    d2,
                    &[],
                    &seed,
                    &[0.0],
                    &mut out,
                    &mut u_bar,
                    &mut d1_bar,
                    &mut d2_bar,
                );
                for (i, v) in u_bar.into_iter().enumerate() {
                    grad[[b, var(i), x + g, y + g, z + g]] += v;
                }
                for (bar, v) in bars.iter_mut().zip(d1_bar.into_iter().chain(d2_bar)) {
                    bar[[x, y, z]] = v;
                }
            }
            for ((input, st), bar) in stencils.iter().zip(&bars) {
                let out = grad.slice_mut(ndarray::s![b, var(*input), .., .., ..]);
                st.apply_transposed(bar.view(), out).unwrap();
            }
        }
        grad
    }

    /// The forward and the adjoint of `Mix` on lanes `S`, at the default split.
    fn on_lanes<S: Chunk, const SIXTH: bool>(
        boxes: &Boxes,
        w: &Array5<f64>,
    ) -> (Vec<f64>, Vec<f64>) {
        let plan = Plan::new::<Mix<SIXTH>>(boxes, 0.3, &[]).unwrap();
        let data = boxes.data.as_slice().unwrap();
        let mut out = vec![0.0; w.len()];
        let all: Vec<usize> = (0..boxes.n_boxes()).collect();
        crate::exec::cpu::forward::Forward::<Mix<SIXTH>> {
            plan: &plan,
            data,
            boxes: &all,
            params: &[],
            out: SharedOut(out.as_mut_ptr(), out.len()),
            kernel: std::marker::PhantomData,
        }
        .run::<S>();
        let mut grad = vec![0.0; boxes.data.len()];
        AdjointRun::<Mix<SIXTH>> {
            plan: &plan,
            split: Split::default(),
            data,
            seed: Seed::Given(w.as_slice().unwrap()),
            params: &[],
            grad: SharedOut(grad.as_mut_ptr(), grad.len()),
            kernel: std::marker::PhantomData,
        }
        .run::<S>();
        (out, grad)
    }

    /// With 8 lanes (AVX-512's width, emulated by arrays) the executor gives the values of one
    /// point at a time: the forward bit for bit, the gradient equal (a zero's sign aside), on
    /// rows of a whole number of chunks, with an overlapping last chunk, and of one chunk.
    #[test]
    fn eight_lanes_give_the_values_of_one_point_at_a_time() {
        fn case<const SIXTH: bool>(n: usize) {
            let ni = n - 2 * Mix::<SIXTH>::INFO.ghost();
            let boxes = Boxes::new(
                pseudo_random([2, 3, n, n, n], 5 + n as u64),
                vec!["b".into(), "x".into(), "a".into()],
            )
            .unwrap();
            let w = pseudo_random([2, 1, ni, ni, ni], 6 + n as u64);
            let lanes = on_lanes::<crate::lanes::Lanes<[f64; 8]>, SIXTH>(&boxes, &w);
            let points = on_lanes::<f64, SIXTH>(&boxes, &w);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert!(
                bits(&lanes.0) == bits(&points.0),
                "N = {n}: forward differs"
            );
            assert!(lanes.1 == points.1, "N = {n}: gradient differs");
        }
        for n in [12, 15, 20] {
            case::<false>(n);
        }
        for n in [14, 19] {
            case::<true>(n);
        }
    }

    /// Every block size, down to one row (less than the 2g rows a block recomputes), gives the
    /// same gradient bit for bit, with SIMD lanes and in the scalar fallback.
    fn check<const SIXTH: bool>(n: usize) {
        let g = Mix::<SIXTH>::INFO.ghost();
        let ni = n - 2 * g;
        let boxes = Boxes::new(
            pseudo_random([2, 3, n, n, n], 1 + n as u64),
            vec!["b".into(), "x".into(), "a".into()],
        )
        .unwrap();
        let w = pseudo_random([2, 1, ni, ni, ni], 2 + n as u64);
        let split = |blocks, pass_rows| Split {
            blocks: Some(blocks),
            pass_rows,
        };
        // Every block size with one pass per x-plane, and for one and two blocks every
        // number of rows per pass.
        let splits: Vec<Split> = (2..=n)
            .map(|b| split(b, None))
            .chain((1..=2).flat_map(|b| (1..n).map(move |r| split(b, Some(r)))))
            .collect();
        let adj =
            |split| adjoint_in_blocks::<Mix<SIXTH>>(&boxes, 0.3, &[], w.view(), split).unwrap();
        let one = adj(split(1, None));
        let reference = reference_adjoint::<SIXTH>(&boxes, 0.3, &w);
        let big = reference.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (a, b) in one.iter().zip(&reference) {
            assert!(
                (a - b).abs() <= 1e-14 * big,
                "N = {n}: gradient {a} vs reference {b}"
            );
        }
        assert!(one
            .slice(ndarray::s![.., 1, .., .., ..])
            .iter()
            .all(|&v| v == 0.0));
        for &sp in &splits {
            let (b, r) = (sp.blocks, sp.pass_rows);
            assert_eq!(adj(sp), one, "N = {n}, {b:?} blocks, {r:?} rows per pass");
        }

        // The one-pass loss gradient: the sums of squares of the forward's outputs, and the
        // adjoint seeded with weight · output; independent of the blocks too.
        let coeff = 0.35;
        let weight = 2.0 * coeff;
        let out = forward::<Mix<SIXTH>>(&boxes, 0.3, &[]).unwrap();
        let seeded = out.mapv(|v| weight * v);
        let want_grad =
            adjoint_in_blocks::<Mix<SIXTH>>(&boxes, 0.3, &[], seeded.view(), split(1, None))
                .unwrap();
        let want_sq: Vec<f64> = out
            .outer_iter()
            .map(|b| b.iter().map(|v| v * v).sum())
            .collect();
        let fused = |split| {
            squares_and_gradient_in_blocks::<Mix<SIXTH>>(&boxes, 0.3, &[], &[coeff], split).unwrap()
        };
        let (sq, grad) = fused(split(1, None));
        // Into an array of NaNs: every value is written.
        let mut into = Array5::from_elem(grad.raw_dim(), f64::NAN);
        let sq_into =
            squares_and_gradient_into::<Mix<SIXTH>>(&boxes, 0.3, &[], &[coeff], into.view_mut())
                .unwrap();
        assert_eq!((&sq_into, &into), (&sq, &grad), "N = {n}: into an array");
        let big = want_grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (a, b) in grad.iter().zip(&want_grad) {
            assert!((a - b).abs() <= 1e-14 * big, "N = {n}: gradient {a} vs {b}");
        }
        for (a, b) in sq.iter().zip(&want_sq) {
            assert!(((a - b) / b).abs() < 1e-14, "N = {n}: squares {a} vs {b}");
        }
        for &sp in &splits {
            let (b, r) = (sp.blocks, sp.pass_rows);
            assert_eq!(
                fused(sp),
                (sq.clone(), grad.clone()),
                "N = {n}, {b:?} blocks, {r:?} rows per pass"
            );
        }
    }

    #[test]
    fn every_block_size_gives_the_same_gradient() {
        for n in [5, 9, 14, 21] {
            check::<false>(n);
        }
        for n in [7, 10, 20] {
            check::<true>(n);
        }
    }

    #[test]
    fn gradient_into_an_array_of_another_shape_is_an_error() {
        let boxes = Boxes::new(
            pseudo_random([1, 2, 9, 9, 9], 3),
            vec!["a".into(), "b".into()],
        )
        .unwrap();
        let mut grad = Array5::zeros([1, 2, 9, 9, 8]);
        let err =
            squares_and_gradient_into::<Mix<false>>(&boxes, 0.3, &[], &[1.0], grad.view_mut())
                .unwrap_err();
        assert!(matches!(err, GrError::Shape { .. }), "{err}");
    }

    #[test]
    fn blocks_only_where_boxes_are_fewer_than_threads() {
        assert_eq!(adjoint_blocks(12, 16, 2), 1);
        assert_eq!(adjoint_blocks(1, 16, 2), 1);
        assert_eq!(adjoint_blocks(1, 64, 2), 2);
        assert_eq!(adjoint_blocks(1, 64, 16), 4);
        assert_eq!(adjoint_blocks(3, 64, 8), 3);
        assert_eq!(adjoint_blocks(0, 64, 8), 4);
    }
}
