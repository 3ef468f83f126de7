//! The CPU executor: runs any [`PointKernel`] over [`Boxes`], forward and adjoint.
//!
//! **Forward** ([`forward`]) is fused: for each row along `z` the executor loads the field
//! values and evaluates every first and second derivative the kernel reads straight from the
//! grid, several consecutive points at a time in SIMD lanes ([`lanes`](crate::lanes)), into small per-task
//! buffers, then calls the pointwise kernel and stores its outputs. No derivative array of a
//! whole box is ever built. Work is spread with rayon over tasks of (box, block of rows along
//! y) that walk x, so the planes the stencils read stay in cache.
//!
//! **Adjoint** ([`adjoint`]) runs in tasks of (box, block of rows along y) that walk the
//! interior x-planes, and within a plane passes of gridpoint rows, so that everything they
//! touch is a few rows or planes and stays in cache. For each interior row, the *pointwise*
//! step recomputes `u`, `∂u`, `∂∂u` (same chunks as the forward pass), calls
//! [`PointKernel::adjoint`] with the output cotangents, adds `ū` to the gradient and keeps the
//! derivative cotangents (*slot cotangents*) in a *slab*: per slot, the rows of the plane along
//! z, each of its interior values followed by `2g` zeros, one after the other. Then the
//! *gather* step does the transposed stencils for the pass's gridpoint rows (ghosts included),
//! taken as one vector: in that layout every tap is a plain shift of it, and reads outside the
//! interior read zeros. For each chunk of points it collects, in registers,
//! `Σ scale · w · slot_bar` over the taps of every slot reading each variable, one sum for
//! each x-profile of the taps, and adds the part of offset `sx` to gridpoint plane `qx + sx`
//! (the part of offset `2g`, the first that plane receives, is stored: the gradient is never
//! zeroed as a whole). So the gradient planes `qx ..= qx + 2g` are the accumulators of the
//! transposed x-stencils, and the memory besides the inputs and the gradient is one slab (at
//! most 4 MiB, else a ring of `32` rows plus `2g` mirrored ones, see `Gather`) per task in flight
//! instead of the slot cotangents of whole boxes. A block of rows recomputes the pointwise
//! adjoint of the `2g` interior rows before it that its gather reads; blocks are only made
//! when there are fewer boxes than threads. Each gradient value is written by one task, in a
//! fixed order, so the scheme needs no atomics (on a GPU it is one thread per gridpoint
//! collecting from its neighbours) and the result depends neither on the blocks nor on the
//! number of threads.
//!
//! Chunking along `z`: with `nz` interior points per row, chunks of `L` lanes (8 with
//! AVX-512, 4 with AVX2, 1 on the portable path) start at `0, L, 2L, …`; if `nz` is not a multiple of `L` the last
//! chunk starts at `nz − L` and overlaps the previous one, so every lane holds a valid point.
//! The lanes already done are computed again, to the same values (all arithmetic is
//! lane-wise); stores of them are harmless, and in the adjoint, where `ū` is *added* to the
//! gradient, they are left out of the sum by a blend. (Masking `out_bar` to zero instead would
//! turn a `0 · ∞` partial into NaN.) If `nz < L` the executor runs one point at a time in
//! `f64`.
//!
//! **SIMD path.** Each call runs on the path of [`Simd::current`](crate::Simd::current) (the
//! fastest the CPU has, or the one `GR_SIMD` names), fixed when the call starts: the tasks'
//! loops run inside a function compiled with the path's instructions
//! ([`Chunk::enter`](crate::Chunk::enter)), into which the generated kernel is inlined. The
//! values are the same on every path (see [`simd`](crate::simd)).
//!
//! The parts: `plan` (the checked shapes, the derivative slots and their stencils), `chunk`
//! (rows in chunks of `L` points), `shared` (output rows written by several tasks),
//! `forward` (the forward tasks), `adjoint` (the adjoint's tasks and their pointwise step) and
//! `gather` (the slab and the transposed stencils in gather form).

mod adjoint;
mod call;
mod chunk;
mod forward;
mod gather;
mod plan;
mod shared;

use ndarray::{Array2, Array5, ArrayView5, ArrayViewMut5};

use crate::boxes::Boxes;
use crate::error::{GrError, Result};
use crate::kernel::PointKernel;

use adjoint::{
    adjoint_in_blocks, gradient_shape, squares_and_gradient_in_blocks, squares_run, Split,
};
use forward::Forward;
use plan::Plan;
use shared::SharedOut;

/// The error for an array `what` that is not contiguous in standard layout.
fn not_contiguous(what: &str) -> GrError {
    GrError::Shape {
        what: what.into(),
        expected: "a contiguous array in standard layout".into(),
        got: "a non-contiguous array".into(),
    }
}

/// The slice of a standard-layout array (always `Some`; an error rather than a panic if not).
fn contiguous<'a>(s: Option<&'a [f64]>, what: &str) -> Result<&'a [f64]> {
    s.ok_or_else(|| not_contiguous(what))
}

/// The values of `out`, an output array `what` of the caller's, after checking that it has
/// `shape` and is in standard layout.
fn output_slice<'a>(
    out: &'a mut ArrayViewMut5<f64>,
    shape: [usize; 5],
    what: &str,
) -> Result<&'a mut [f64]> {
    if out.shape() != shape {
        return Err(GrError::Shape {
            what: what.into(),
            expected: format!("{shape:?}"),
            got: format!("{:?}", out.shape()),
        });
    }
    out.as_slice_mut().ok_or_else(|| not_contiguous(what))
}

/// `v` as an array of `shape` (an error rather than a panic if the lengths differ).
fn into_array5(shape: [usize; 5], v: Vec<f64>, what: &str) -> Result<Array5<f64>> {
    Array5::from_shape_vec(shape, v).map_err(|e| GrError::Shape {
        what: what.into(),
        expected: format!("{shape:?}"),
        got: e.to_string(),
    })
}

/// Evaluates the kernel `K` on the interior of every box.
///
/// `dx` is the grid spacing, `params` the kernel's run-time parameters (in the order of
/// `K::INFO.params`). The kernel's inputs are looked up by name in `boxes.vars`. The result has
/// axes (box, output, x, y, z) over the interior: `(N − 2g)³` points per box, interior index
/// `i` = box index `i + g`, with `g` the ghost width of `K::INFO.order`.
///
/// # Errors
/// - [`GrError::MissingField`] if the boxes lack an input of the kernel;
/// - [`GrError::InvalidParameter`] if `params` has the wrong length, `dx` is not finite and
///   positive, or the kernel's metadata is inconsistent;
/// - [`GrError::Shape`] if the boxes are not cubic or have no interior (`N <= 2g`).
pub fn forward<K: PointKernel>(boxes: &Boxes, dx: f64, params: &[f64]) -> Result<Array5<f64>> {
    let plan = Plan::new::<K>(boxes, dx, params)?;
    let shape = forward_shape(&plan, boxes);
    let mut out = vec![0.0; shape.iter().product()];
    let all: Vec<usize> = (0..boxes.n_boxes()).collect();
    forward_run::<K>(&plan, boxes, &all, params, &mut out)?;
    into_array5(shape, out, "forward output (box, output, x, y, z)")
}

/// [`forward`] of the boxes `which` only (distinct indices into `boxes`, in any order),
/// written into those boxes of `out`, which has the shape of [`forward`]'s result for every
/// box; the other boxes of `out` are left as they are. The values are those of [`forward`],
/// bit for bit: each box is computed on its own.
///
/// An evolution on several ranks evaluates the boxes whose ghost cells are all filled while
/// the ghost cells of the others are still in flight.
///
/// # Errors
/// As [`forward`]; [`GrError::Shape`] if `out` is not shaped as [`forward`]'s result or not
/// in standard layout; [`GrError::InvalidParameter`] if an index of `which` is out of range
/// or repeated.
pub fn forward_into<K: PointKernel>(
    boxes: &Boxes,
    which: &[usize],
    dx: f64,
    params: &[f64],
    mut out: ArrayViewMut5<f64>,
) -> Result<()> {
    let plan = Plan::new::<K>(boxes, dx, params)?;
    let shape = forward_shape(&plan, boxes);
    let out = output_slice(&mut out, shape, "forward output (box, output, x, y, z)")?;
    let mut seen = vec![false; boxes.n_boxes()];
    for &b in which {
        if b >= seen.len() || std::mem::replace(&mut seen[b], true) {
            return Err(GrError::InvalidParameter {
                name: "boxes to evaluate".into(),
                why: format!(
                    "box {b} is {} (the boxes are 0..{})",
                    if b >= seen.len() {
                        "out of range"
                    } else {
                        "listed twice"
                    },
                    seen.len()
                ),
            });
        }
    }
    forward_run::<K>(&plan, boxes, which, params, out)
}

/// The shape of [`forward`]'s result.
fn forward_shape(plan: &Plan, boxes: &Boxes) -> [usize; 5] {
    let ni = plan.ni;
    [boxes.n_boxes(), plan.n_out, ni, ni, ni]
}

/// The forward pass of the checked `plan` over the distinct boxes `which` into `out` (the
/// forward output of every box).
fn forward_run<K: PointKernel>(
    plan: &Plan,
    boxes: &Boxes,
    which: &[usize],
    params: &[f64],
    out: &mut [f64],
) -> Result<()> {
    let data = boxes.data.as_standard_layout();
    let data = contiguous(data.as_slice(), "box data")?;
    if !out.is_empty() {
        plan.dispatch(Forward::<K> {
            plan,
            data,
            boxes: which,
            params,
            out: SharedOut(out.as_mut_ptr(), out.len()),
            kernel: std::marker::PhantomData,
        });
    }
    Ok(())
}

/// Reverse mode of [`forward`]: the gradient of `Σ out_bar · forward(boxes)` with respect to
/// every value of `boxes`.
///
/// `out_bar` has the axes and shape of [`forward`]'s result, (box, output, x, y, z) over the
/// interior. The result has the shape of `boxes.data`, (box, var, x, y, z) over the full box
/// (ghost points included), for every variable of `boxes`: zero for the variables the kernel
/// does not read.
///
/// Memory besides the result: per task in flight (a block of rows of one box, see the module
/// documentation), the derivative cotangents of the task's rows of one x-plane, `(rows + 2g)
/// · N` values per derivative slot of the kernel, if that is at most 4 MiB (218 KB for the CCZ4
/// metric kernel at N = 16 on any number of threads, 1.5 MB at N = 64 on 2 threads), else of a
/// ring of `32 + 2g` rows (3.1 MB at N = 128).
///
/// # Errors
/// As [`forward`], and [`GrError::Shape`] if `out_bar` does not have the shape of the forward
/// output.
pub fn adjoint<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    out_bar: ArrayView5<f64>,
) -> Result<Array5<f64>> {
    adjoint_in_blocks::<K>(boxes, dx, params, out_bar, Split::default())
}

/// The sums of squares of the outputs and the gradient of a weighted sum of them, in one
/// pass: the pointwise adjoint computes the outputs and seeds their cotangents from them.
///
/// Returns `squares`, axes (box, output), with `squares[[b, k]] = Σ out_k²` over the interior
/// points of box `b`, and the gradient of the loss `Σ_k coeffs[k] Σ_{b, points} out_k²` with
/// respect to every value of `boxes` (shape and axes as [`adjoint`]'s result). The time is that of [`adjoint`] alone: no
/// separate [`forward`] pass and no array of outputs. [`squares_and_gradient_into`] writes the
/// gradient into an array of the caller's instead (one buffer for many calls).
///
/// # Errors
/// As [`forward`], and [`GrError::InvalidParameter`] if `coeffs` does not have one finite
/// entry per output of `K`.
pub fn squares_and_gradient<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    coeffs: &[f64],
) -> Result<(Array2<f64>, Array5<f64>)> {
    squares_and_gradient_in_blocks::<K>(boxes, dx, params, coeffs, Split::default())
}

/// [`squares_and_gradient`] that writes the gradient into `grad` (every value of it, so its
/// old values do not matter) instead of a new array, and returns the sums of squares.
///
/// Calling it again and again with the same `grad` saves allocating the gradient each time
/// (as large as the boxes: 52 MB for one 64³ box of CCZ4, which the allocator gets from, and
/// gives back to, the operating system on every call, with a page fault for every 4 KB).
///
/// # Errors
/// As [`squares_and_gradient`], and [`GrError::Shape`] if `grad` does not have the shape of
/// `boxes.data` or is not in standard layout.
pub fn squares_and_gradient_into<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    coeffs: &[f64],
    mut grad: ArrayViewMut5<f64>,
) -> Result<Array2<f64>> {
    let plan = Plan::new::<K>(boxes, dx, params)?;
    let shape = gradient_shape(&plan, boxes);
    let g = output_slice(&mut grad, shape, "gradient (box, var, x, y, z)")?;
    squares_run::<K>(
        &plan,
        boxes,
        params,
        coeffs,
        Split::default(),
        SharedOut(g.as_mut_ptr(), g.len()),
    )
}
