//! The CPU executor: runs any [`PointKernel`] over [`Boxes`], forward and adjoint.
//!
//! **Forward** ([`forward`]) is fused: for each row along `z` the executor loads the field
//! values and evaluates every first and second derivative the kernel reads straight from the
//! grid, [`LANES`] consecutive points at a time in SIMD lanes ([`Lanes`]), into small per-task
//! buffers, then calls the pointwise kernel and stores its outputs. No derivative array of a
//! whole box is ever built. Work is spread over (box, x-plane) pairs with rayon.
//!
//! **Adjoint** ([`adjoint`]) runs per box in two steps:
//! 1. pointwise: recompute `u`, `∂u`, `∂∂u` at every interior point (same chunks), call
//!    [`PointKernel::adjoint`] with the output cotangents, add `ū` to the gradient and keep the
//!    derivative cotangents in one per-box temporary (axes (x, slot, y, z) over the interior,
//!    each row along `z` padded with `2g` zeros on both sides);
//! 2. transposed stencils in gather form: every point `p` of the box (ghosts included)
//!    accumulates, in registers, `Σ scale · w · slot_bar[p − g − offset]` over the taps of
//!    every slot reading its variable whose source lies in the interior, and adds the sum to
//!    the gradient. No point is written by two tasks, so the scheme needs no atomics (it maps
//!    one-to-one onto a GPU thread per point) and the result does not depend on the number of
//!    threads.
//!
//! Boxes are processed in parallel, and within a box the x-planes; the only memory besides the
//! inputs and the gradient is one slot temporary per box in flight.
//!
//! Chunking along `z`: with `nz` interior points per row, chunks of [`LANES`] start at
//! `0, 8, 16, …`; if `nz` is not a multiple of 8 the last chunk starts at `nz − 8` and overlaps
//! the previous one, so every lane holds a valid point. The lanes already done are computed
//! again, to the same values (all arithmetic is lane-wise); stores of them are harmless, and
//! in the adjoint, where `ū` is *added* to the gradient, they are left out of the sum by a
//! blend. (Masking `out_bar` to zero instead would turn a `0 · ∞` partial into NaN.) If
//! `nz < 8` the executor runs one point at a time in `f64`.

use ndarray::{Array5, ArrayView5};
use rayon::prelude::*;

use crate::boxes::Boxes;
use crate::error::{GrError, Result};
use crate::kernel::{PointKernel, StencilOrder};
use crate::real::{Lanes, Real, LANES};
use crate::stencil::{check_dx, Folded, Stencil};

/// A scalar type that the executor loads from and stores to rows along `z`: `f64` (one point)
/// or [`Lanes`] (`LANES` consecutive points).
trait Chunk: Real {
    /// Points per value.
    const W: usize;
    /// Loads `src[0..W]` (`src.len() == W`).
    fn load(src: &[f64]) -> Self;
    /// Stores `self` into `dst[0..W]` (`dst.len() == W`).
    fn store(self, dst: &mut [f64]);
    /// `dst[k] += self[k]` for `k` in `skip..W` (`dst.len() == W`).
    fn add_from(self, dst: &mut [f64], skip: usize);
}

impl Chunk for f64 {
    const W: usize = 1;
    #[inline(always)]
    fn load(src: &[f64]) -> Self {
        src[0]
    }
    #[inline(always)]
    fn store(self, dst: &mut [f64]) {
        dst[0] = self;
    }
    #[inline(always)]
    fn add_from(self, dst: &mut [f64], skip: usize) {
        if skip == 0 {
            dst[0] += self;
        }
    }
}

impl Chunk for Lanes {
    const W: usize = LANES;
    #[inline(always)]
    fn load(src: &[f64]) -> Self {
        Lanes::load(src)
    }
    #[inline(always)]
    fn store(self, dst: &mut [f64]) {
        Lanes::store(self, dst);
    }
    #[inline(always)]
    fn add_from(self, dst: &mut [f64], skip: usize) {
        let old = Lanes::load(dst);
        if skip == 0 {
            (old + self).store(dst);
        } else {
            let mut sum = [0.0; LANES];
            (old + self).store(&mut sum);
            dst[skip..LANES].copy_from_slice(&sum[skip..]);
        }
    }
}

/// The chunks `(start, skip)` of a row of `n >= w` points: `start` of each chunk of `w`
/// points and how many of its leading lanes an earlier chunk already covered.
fn chunks(n: usize, w: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n.div_ceil(w)).map(move |c| {
        let z0 = c * w;
        let start = z0.min(n - w);
        (start, z0 - start)
    })
}

/// The shape of a derivative slot, with the strides in a box's data of its axes.
#[derive(Clone, Copy)]
enum SlotKind {
    /// First derivative along the axis of stride `s`.
    D1(usize),
    /// Pure second derivative along the axis of stride `s`.
    Pure(usize),
    /// Mixed second derivative: the first derivative along both axes.
    Mixed(usize, usize),
}

/// One derivative the kernel reads (d1 slots first, then d2 slots).
struct Slot {
    /// `1/dx` or `1/dx²`.
    scale: f64,
    /// Its shape, for the folded forward evaluation.
    kind: SlotKind,
    /// Offset in a box's data of the slot's input at interior point (0, 0, 0).
    base: usize,
}

/// Everything the executor precomputes for one kernel on one set of boxes.
struct Plan {
    /// Stencil order.
    order: StencilOrder,
    /// Points per box edge.
    n: usize,
    /// Ghost width.
    g: usize,
    /// Interior points per edge, `n - 2g`.
    ni: usize,
    /// Variables per box.
    nv: usize,
    /// Kernel outputs.
    n_out: usize,
    /// First-derivative slots (the first `n_d1` of `slots`).
    n_d1: usize,
    /// Variable of each kernel input.
    input_var: Vec<usize>,
    /// Offset in a box's data of input `i` at interior point (0, 0, 0).
    u_base: Vec<usize>,
    /// All derivative slots, d1 then d2.
    slots: Vec<Slot>,
    /// Length of a row along `z` of the adjoint's slot temporary: the interior padded with
    /// `2g` zeros on each side, `N + 2g`.
    row: usize,
    /// Values in one x-plane (slot, y, z) of the slot temporary, `slots · ni · row` (at least
    /// 1); the temporary has the `ni` interior planes.
    tplane: usize,
    /// The gather taps of every variable, gridpoint row `y` and source plane shift `sx`:
    /// range `(var · N + y) · (2g + 1) + sx` of [`Plan::gather_taps`] holds `(offset,
    /// weight · scale)` for every tap with `ox + g = sx` of a slot reading `var` whose source
    /// row `y − g − oy` lies in the interior. Gridpoint `(x, y, z)` gathers
    /// `Σ c · T[(x − sx)·tplane + z + offset]` from the slot temporary `T`, for the `sx` with
    /// `x − sx` in the interior.
    gather_rows: Vec<std::ops::Range<usize>>,
    /// See [`Plan::gather_rows`].
    gather_taps: Vec<(usize, f64)>,
    /// The largest offset (from interior point (0, 0, 0)) of any value the stencils or `u`
    /// read.
    max_offset: usize,
}

fn kernel_meta_error<K: PointKernel>(why: String) -> GrError {
    GrError::InvalidParameter {
        name: format!("metadata of kernel {}", K::INFO.name),
        why,
    }
}

impl Plan {
    fn new<K: PointKernel>(boxes: &Boxes, dx: f64, params: &[f64]) -> Result<Self> {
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
        let s = boxes.data.shape();
        if s[2] != s[3] || s[3] != s[4] || s[1] != boxes.vars.len() {
            return Err(GrError::Shape {
                what: "box data (box, variable, x, y, z)".into(),
                expected: format!("(boxes, {}, N, N, N)", boxes.vars.len()),
                got: format!("{s:?}"),
            });
        }
        let (n, nv) = (s[2], s[1]);
        let g = info.order.ghost();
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
        let input_var = info
            .inputs
            .iter()
            .map(|name| {
                boxes.var_index(name).ok_or_else(|| GrError::MissingField {
                    kernel: info.name.into(),
                    field: (*name).into(),
                    available: boxes.vars.join(", "),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let n3 = n * n * n;
        let centre = g * (n * n + n + 1);
        let u_base: Vec<usize> = input_var.iter().map(|&v| v * n3 + centre).collect();

        let check_input = |input: usize| {
            if input < info.inputs.len() {
                Ok(input_var[input])
            } else {
                Err(kernel_meta_error::<K>(format!(
                    "derivative slot reads input {input}, but the kernel has {} inputs",
                    info.inputs.len()
                )))
            }
        };
        let meta = |e: GrError| kernel_meta_error::<K>(format!("bad derivative slot: {e}"));
        let stride = |axis: usize| [n * n, n, 1][axis.min(2)];
        let mut stencils = Vec::with_capacity(info.d1.len() + info.d2.len());
        for d in info.d1 {
            let st = Stencil::d1(info.order, d.axis, dx).map_err(meta)?;
            stencils.push((check_input(d.input)?, st, SlotKind::D1(stride(d.axis))));
        }
        for d in info.d2 {
            let st = Stencil::d2(info.order, d.a, d.b, dx).map_err(meta)?;
            let kind = if d.a == d.b {
                SlotKind::Pure(stride(d.a))
            } else {
                SlotKind::Mixed(stride(d.a), stride(d.b))
            };
            stencils.push((check_input(d.input)?, st, kind));
        }

        let (ni, row) = (n - 2 * g, n + 2 * g);
        let mut slots = Vec::with_capacity(stencils.len());
        let mut max_tap = 0;
        let tplane = (stencils.len() * ni * row).max(1);
        // Per variable: its slots' taps, (slot, shifted offset, weight · scale).
        let mut var_taps = vec![Vec::new(); nv];
        for (s, (var, st, kind)) in stencils.into_iter().enumerate() {
            for &(o, w) in st.taps() {
                // |o| <= g on every axis, so the shifted offsets are in 0..=2g.
                let sh = o.map(|k| (k + g as i32) as usize);
                max_tap = max_tap.max(var * n3 + sh[0] * n * n + sh[1] * n + sh[2]);
                var_taps[var].push((s, sh, w * st.scale()));
            }
            slots.push(Slot {
                scale: st.scale(),
                kind,
                base: var * n3 + centre,
            });
        }
        // Gridpoint (x, y, z) reads slot s at interior (x − sx, y − sy, z − sz): plane x − sx
        // and row y − sy (both must be interior), padded z + 2g − sz.
        let nsx = 2 * g + 1;
        let mut gather_rows = Vec::with_capacity(nv * n * nsx);
        let mut gather_taps = Vec::new();
        for vt in &var_taps {
            for y in 0..n {
                for sx in 0..nsx {
                    let first = gather_taps.len();
                    for &(s, sh, c) in vt {
                        if sh[0] != sx {
                            continue;
                        }
                        if let Some(qy) = y.checked_sub(sh[1]).filter(|&q| q < ni) {
                            gather_taps.push(((s * ni + qy) * row + 2 * g - sh[2], c));
                        }
                    }
                    gather_rows.push(first..gather_taps.len());
                }
            }
        }
        let max_offset = u_base.iter().copied().fold(max_tap, usize::max);
        Ok(Plan {
            order: info.order,
            n,
            g,
            ni,
            nv,
            n_out: info.outputs.len(),
            n_d1: info.d1.len(),
            input_var,
            u_base,
            slots,
            max_offset,
            row,
            tplane,
            gather_rows,
            gather_taps,
        })
    }

    /// Loads `u` and evaluates every derivative slot at interior point offset `pi`
    /// (`x·N² + y·N + z` in interior coordinates) of the box data `db`.
    ///
    /// # Panics
    /// If a tap would read past the end of `db` (an internal error: `db` is one box and `pi`
    /// an interior point).
    #[inline(always)]
    fn eval_point<S: Chunk>(&self, db: &[f64], pi: usize, u: &mut [S], der: &mut [S]) {
        // One check per chunk instead of one per tap: every offset is <= `max_offset`.
        assert!(
            pi + self.max_offset + S::W <= db.len(),
            "stencil tap outside the box"
        );
        for (u, &b) in u.iter_mut().zip(&self.u_base) {
            // SAFETY: b <= max_offset, checked above.
            *u = unsafe { load_unchecked(db, b + pi) };
        }
        match self.g {
            2 => self.eval_slots::<S, 2>(db, pi, der),
            _ => self.eval_slots::<S, 3>(db, pi, der),
        }
    }

    /// Every derivative slot at interior point offset `pi`, in the folded form of the
    /// stencils ([`Folded`]: antisymmetric pairs for first derivatives, symmetric pairs for
    /// pure second derivatives, the first derivative twice for mixed ones).
    #[inline(always)]
    fn eval_slots<S: Chunk, const P: usize>(&self, db: &[f64], pi: usize, der: &mut [S]) {
        let w = Folded::<P>::new(self.order);
        // SAFETY (every load): the caller checked `pi + max_offset + W <= len`; every point
        // read is within `g` of the interior point on each axis, i.e. at an offset in
        // `0..=max_offset` from `pi` (the base offsets include the ghost shift `g`).
        let ld = |i: usize| unsafe { load_unchecked::<S>(db, i) };
        let d1 = |c: usize, s: usize| {
            let mut acc = S::from_f64(0.0);
            for k in 0..P {
                let o = (k + 1) * s;
                acc = (ld(c + o) - ld(c - o)).mul_add(S::from_f64(w.d1[k]), acc);
            }
            acc
        };
        for (d, slot) in der.iter_mut().zip(&self.slots) {
            let c = slot.base + pi;
            let v = match slot.kind {
                SlotKind::D1(s) => d1(c, s),
                SlotKind::Pure(s) => {
                    let mut acc = ld(c) * S::from_f64(w.d2_centre);
                    for k in 0..P {
                        let o = (k + 1) * s;
                        acc = (ld(c + o) + ld(c - o)).mul_add(S::from_f64(w.d2[k]), acc);
                    }
                    acc
                }
                SlotKind::Mixed(sa, sb) => {
                    let mut acc = S::from_f64(0.0);
                    for k in 0..P {
                        let o = (k + 1) * sb;
                        acc = (d1(c + o, sa) - d1(c - o, sa)).mul_add(S::from_f64(w.d1[k]), acc);
                    }
                    acc
                }
            };
            *d = v * S::from_f64(slot.scale);
        }
    }
}

/// Loads `S::W` values starting at `db[i]`, without a bounds check.
///
/// # Safety
/// `i + S::W <= db.len()`.
#[inline(always)]
unsafe fn load_unchecked<S: Chunk>(db: &[f64], i: usize) -> S {
    debug_assert!(i + S::W <= db.len());
    // SAFETY: guaranteed by the caller.
    S::load(unsafe { db.get_unchecked(i..i + S::W) })
}

/// Adds `Σ w · db[pi + off ..]` over `taps` to two accumulators (alternating taps).
///
/// # Safety
/// `pi + off + S::W <= db.len()` for every tap.
#[inline(always)]
unsafe fn tap_sum_acc<S: Chunk>(
    db: &[f64],
    pi: usize,
    taps: &[(usize, f64)],
    a0: &mut S,
    a1: &mut S,
) {
    let mut pairs = taps.chunks_exact(2);
    for p in &mut pairs {
        // SAFETY: guaranteed by the caller.
        unsafe {
            *a0 = load_unchecked::<S>(db, pi + p[0].0).mul_add(S::from_f64(p[0].1), *a0);
            *a1 = load_unchecked::<S>(db, pi + p[1].0).mul_add(S::from_f64(p[1].1), *a1);
        }
    }
    for &(o, w) in pairs.remainder() {
        // SAFETY: guaranteed by the caller.
        *a0 = unsafe { load_unchecked::<S>(db, pi + o) }.mul_add(S::from_f64(w), *a0);
    }
}

/// Per-task buffers of the pointwise calls.
struct Buffers<S> {
    u: Vec<S>,
    der: Vec<S>,
    out: Vec<S>,
    u_bar: Vec<S>,
    der_bar: Vec<S>,
}

impl<S: Chunk> Buffers<S> {
    fn new(plan: &Plan) -> Self {
        let z = S::from_f64(0.0);
        Buffers {
            u: vec![z; plan.u_base.len()],
            der: vec![z; plan.slots.len()],
            out: vec![z; plan.n_out],
            u_bar: vec![z; plan.u_base.len()],
            der_bar: vec![z; plan.slots.len()],
        }
    }
}

/// Splits the data of one box, axes (var, x, y, z) with `m` points per edge, into its
/// x-planes: `planes[x][var]` is the `(y, z)` slab of `m²` values.
fn split_planes(data: &mut [f64], m: usize) -> Vec<Vec<&mut [f64]>> {
    let m2 = m * m;
    let mut planes: Vec<Vec<&mut [f64]>> = (0..m).map(|_| Vec::new()).collect();
    for var in data.chunks_mut(m2 * m) {
        for (plane, slab) in planes.iter_mut().zip(var.chunks_mut(m2)) {
            plane.push(slab);
        }
    }
    planes
}

/// The slice of a standard-layout array (always `Some`; an error rather than a panic if not).
fn contiguous<'a>(s: Option<&'a [f64]>, what: &str) -> Result<&'a [f64]> {
    s.ok_or_else(|| GrError::Shape {
        what: what.into(),
        expected: "a contiguous array in standard layout".into(),
        got: "a non-contiguous array".into(),
    })
}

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
    let data = boxes.data.as_standard_layout();
    let data = contiguous(data.as_slice(), "box data")?;
    let (nb, ni) = (boxes.n_boxes(), plan.ni);
    let shape = [nb, plan.n_out, ni, ni, ni];
    let mut out = vec![0.0; shape.iter().product()];
    if !out.is_empty() {
        if ni >= LANES {
            forward_run::<K, Lanes>(&plan, data, params, &mut out);
        } else {
            forward_run::<K, f64>(&plan, data, params, &mut out);
        }
    }
    into_array5(shape, out, "forward output (box, output, x, y, z)")
}

/// Rows along y that one task of the forward pass covers. A task walks x through the whole
/// box for its block of rows, so the five x-planes its stencils read stay in cache while it
/// moves (on one 64³ box this is ~1.4× faster than one task per x-plane).
const Y_BLOCK: usize = 4;

fn forward_run<K: PointKernel, S: Chunk>(
    plan: &Plan,
    data: &[f64],
    params: &[f64],
    out: &mut [f64],
) {
    let (n, ni) = (plan.n, plan.ni);
    let box_len = plan.nv * n * n * n;
    let box_out = plan.n_out * ni * ni * ni;
    // Tasks: (box, block of y rows). Each task writes the rows (o, x, y, ·) of its block only.
    let blocks = ni.div_ceil(Y_BLOCK);
    let tasks: Vec<(usize, usize)> = (0..out.len() / box_out)
        .flat_map(|b| (0..blocks).map(move |k| (b, k)))
        .collect();
    let out_ptr = SharedOut(out.as_mut_ptr(), out.len());
    tasks.into_par_iter().for_each_init(
        || Buffers::<S>::new(plan),
        |buf, (b, k)| {
            let db = &data[b * box_len..(b + 1) * box_len];
            let Buffers { u, der, out, .. } = buf;
            for xi in 0..ni {
                for yi in k * Y_BLOCK..((k + 1) * Y_BLOCK).min(ni) {
                    for (zs, _) in chunks(ni, S::W) {
                        plan.eval_point(db, xi * n * n + yi * n + zs, u, der);
                        let (d1, d2) = der.split_at(plan.n_d1);
                        K::forward(u, d1, d2, params, out);
                        for (o, v) in out.iter().enumerate() {
                            let at = b * box_out + ((o * ni + xi) * ni + yi) * ni + zs;
                            // SAFETY: rows (o, xi, yi) with yi in this task's block belong to
                            // this task alone, and `at + W <= len` (zs + W <= ni).
                            v.store(unsafe { out_ptr.row(at, S::W) });
                        }
                    }
                }
            }
        },
    );
}

/// The output buffer of [`forward_run`], written by several tasks at disjoint rows.
#[derive(Clone, Copy)]
struct SharedOut(*mut f64, usize);

// SAFETY: tasks write disjoint rows only (see `forward_run`).
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// The `w` values starting at `at`.
    ///
    /// # Safety
    /// `at + w <= len`, and no other task accesses these values at the same time.
    #[allow(clippy::mut_from_ref)]
    unsafe fn row(&self, at: usize, w: usize) -> &mut [f64] {
        assert!(at + w <= self.1, "output row out of range");
        // SAFETY: in bounds (checked) and exclusive (guaranteed by the caller).
        unsafe { std::slice::from_raw_parts_mut(self.0.add(at), w) }
    }
}

/// Reverse mode of [`forward`]: the gradient of `Σ out_bar · forward(boxes)` with respect to
/// every value of `boxes`.
///
/// `out_bar` has the axes and shape of [`forward`]'s result, (box, output, x, y, z) over the
/// interior. The result has the shape of `boxes.data`, (box, var, x, y, z) over the full box
/// (ghost points included), for every variable of `boxes`: zero for the variables the kernel
/// does not read.
///
/// Memory besides the result: per box in flight, one temporary of the derivative cotangents,
/// `(N − 2g)² · (N + 2g)` values per derivative slot of the kernel.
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
    let data = boxes.data.as_standard_layout();
    let data = contiguous(data.as_slice(), "box data")?;
    let ob = out_bar.as_standard_layout();
    let ob = contiguous(ob.as_slice(), "out_bar")?;
    let shape = [nb, plan.nv, n, n, n];
    let mut grad = vec![0.0; shape.iter().product()];
    if !grad.is_empty() {
        if ni >= LANES {
            adjoint_run::<K, Lanes>(&plan, data, ob, params, &mut grad);
        } else {
            adjoint_run::<K, f64>(&plan, data, ob, params, &mut grad);
        }
    }
    into_array5(shape, grad, "adjoint output (box, var, x, y, z)")
}

fn adjoint_run<K: PointKernel, S: Chunk>(
    plan: &Plan,
    data: &[f64],
    ob: &[f64],
    params: &[f64],
    grad: &mut [f64],
) {
    let (n, g, ni) = (plan.n, plan.g, plan.ni);
    let box_len = plan.nv * n * n * n;
    let obox_len = plan.n_out * ni * ni * ni;
    // The slot temporary: interior planes (slot, y, z), each row padded with 2g zeros on both
    // sides; the padding is never written.
    let tplane = plan.tplane;
    grad.par_chunks_mut(box_len).enumerate().for_each_init(
        || vec![0.0; ni * tplane],
        |temps, (b, gb)| {
            let db = &data[b * box_len..(b + 1) * box_len];
            let obb = &ob[b * obox_len..(b + 1) * obox_len];
            let mut planes = split_planes(gb, n);
            // (1) Pointwise adjoint: writes every interior point of `temps`.
            planes[g..g + ni]
                .par_iter_mut()
                .zip(temps.par_chunks_mut(tplane))
                .enumerate()
                .for_each_init(
                    || Buffers::<S>::new(plan),
                    |buf, (xi, (gpl, tpl))| {
                        adjoint_plane::<K, S>(plan, db, obb, xi, gpl, tpl, params, buf);
                    },
                );
            // (2) Transposed stencils, gathered by every point of the box.
            if !plan.slots.is_empty() {
                let temps = &*temps;
                planes.par_iter_mut().enumerate().for_each(|(x, gpl)| {
                    if n >= LANES {
                        gather_plane::<Lanes>(plan, temps, x, gpl);
                    } else {
                        gather_plane::<f64>(plan, temps, x, gpl);
                    }
                });
            }
        },
    );
}

/// Pointwise adjoint over interior x-plane `xi` of one box: adds `ū` to the gradient plane
/// `gpl[var]` (full `(y, z)` slabs of box plane `xi + g`) and stores the slot cotangents in
/// `tpl` (axes (slot, y, z) over the interior, rows padded along `z` by `2g` each side).
#[allow(clippy::too_many_arguments)]
fn adjoint_plane<K: PointKernel, S: Chunk>(
    plan: &Plan,
    db: &[f64],
    obb: &[f64],
    xi: usize,
    gpl: &mut [&mut [f64]],
    tpl: &mut [f64],
    params: &[f64],
    buf: &mut Buffers<S>,
) {
    let (n, g, ni, row) = (plan.n, plan.g, plan.ni, plan.row);
    let ni2 = ni * ni;
    let ni3 = ni2 * ni;
    let zero = S::from_f64(0.0);
    let Buffers {
        u,
        der,
        out: o_bar,
        u_bar,
        der_bar,
    } = buf;
    for yi in 0..ni {
        for (zs, skip) in chunks(ni, S::W) {
            plan.eval_point(db, xi * n * n + yi * n + zs, u, der);
            let base = xi * ni2 + yi * ni + zs;
            for (o, v) in o_bar.iter_mut().enumerate() {
                let i = o * ni3 + base;
                *v = S::load(&obb[i..i + S::W]);
            }
            u_bar.fill(zero);
            der_bar.fill(zero);
            let (d1, d2) = der.split_at(plan.n_d1);
            let (d1_bar, d2_bar) = der_bar.split_at_mut(plan.n_d1);
            K::adjoint(u, d1, d2, params, o_bar, u_bar, d1_bar, d2_bar);
            let p = (yi + g) * n + zs + g;
            for (v, &var) in u_bar.iter().zip(&plan.input_var) {
                v.add_from(&mut gpl[var][p..p + S::W], skip);
            }
            for (s, v) in der_bar.iter().enumerate() {
                let i = (s * ni + yi) * row + 2 * g + zs;
                // Lanes an earlier chunk did are overwritten with the same values (the
                // arithmetic is lane-wise, so a point's results do not depend on its lane).
                v.store(&mut tpl[i..i + S::W]);
            }
        }
    }
}

/// Transposed stencils in gather form for box x-plane `x`:
/// `gpl[var][y, z] += Σ scale · w · slot_bar[x − g − ox, y − g − oy, z − g − oz]` over every
/// slot reading `var` and every tap whose source lies in the interior: the planes are chosen
/// here, the rows by [`Plan::gather_rows`], and the zero padding of the temporary takes care
/// of `z`.
///
/// # Panics
/// If `temps` does not have the size [`adjoint_run`] gives it (an internal error).
fn gather_plane<S: Chunk>(plan: &Plan, temps: &[f64], x: usize, gpl: &mut [&mut [f64]]) {
    let (n, g, ni, row, tplane) = (plan.n, plan.g, plan.ni, plan.row, plan.tplane);
    // The size that makes every load below in bounds (see the SAFETY note).
    assert!(
        temps.len() == ni * tplane && tplane == plan.slots.len() * ni * row,
        "slot temporary of the wrong size"
    );
    let nsx = 2 * g + 1;
    // The source planes x − sx in the interior.
    let sx_range = x.saturating_sub(ni - 1)..(x + 1).min(nsx);
    let rows = plan.gather_rows.chunks_exact(n * nsx);
    for (rows, dst) in rows.zip(gpl.iter_mut()) {
        for (rows, dst) in rows.chunks_exact(nsx).zip(dst.chunks_exact_mut(n)) {
            if rows.iter().all(|r| r.is_empty()) {
                continue;
            }
            for (z, skip) in chunks(n, S::W) {
                let (mut a0, mut a1) = (S::from_f64(0.0), S::from_f64(0.0));
                for sx in sx_range.clone() {
                    let taps = &plan.gather_taps[rows[sx].clone()];
                    // SAFETY: x − sx <= ni − 1, off <= (slots·ni − 1)·row + 2g and
                    // z + W <= n = row − 2g, so (x − sx)·tplane + z + off + W <= ni·tplane
                    // = temps.len().
                    unsafe {
                        tap_sum_acc(temps, (x - sx) * tplane + z, taps, &mut a0, &mut a1);
                    }
                }
                (a0 + a1).add_from(&mut dst[z..z + S::W], skip);
            }
        }
    }
}
