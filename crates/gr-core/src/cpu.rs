//! The CPU executor: runs any [`PointKernel`] over [`Boxes`], forward and adjoint.
//!
//! **Forward** ([`forward`]) is fused: for each row along `z` the executor loads the field
//! values and evaluates every first and second derivative the kernel reads straight from the
//! grid, [`LANES`] consecutive points at a time in SIMD lanes ([`Lanes`]), into small per-task
//! buffers, then calls the pointwise kernel and stores its outputs. No derivative array of a
//! whole box is ever built. Work is spread with rayon over tasks of (box, block of rows along
//! y) that walk x, so the planes the stencils read stay in cache.
//!
//! **Adjoint** ([`adjoint`]) runs in tasks of (box, block of rows along y) that walk the
//! interior x-planes, and within a plane the rows, so that everything they touch is a few rows
//! or planes and stays in cache. For each interior row, the *pointwise* step recomputes `u`,
//! `∂u`, `∂∂u` (same chunks as the forward pass), calls [`PointKernel::adjoint`] with the
//! output cotangents, adds `ū` to the gradient and keeps the derivative cotangents (*slot
//! cotangents*) in a ring of the last `2g + 4` rows of the plane (each row along `z` padded
//! with `2g` zeros on both sides). Then the *gather* step does the transposed stencils for
//! four gridpoint rows (ghosts included): for each row `y` it collects, in registers,
//! `Σ scale · w · slot_bar` over the taps of every slot reading each variable whose source
//! lies in the ring (rows `y − 2g ..= y` of the current plane `qx`), one sum for each x-offset
//! of the taps, and adds the sum of offset `sx` to gridpoint row `(qx + sx, y)` (the sum of
//! offset `2g`, the first that row receives, is stored: the gradient is never zeroed as a
//! whole). So the gradient planes `qx ..= qx + 2g` are the accumulators of the transposed
//! x-stencils, and the memory besides the inputs and the gradient is one ring
//! (`slots · (2g + 4) · (N + 2g)` values) per task in flight instead of the slot cotangents of
//! whole boxes. A block of rows recomputes the
//! pointwise adjoint of the `2g` interior rows before it that its gather reads; blocks are
//! only made when there are fewer boxes than threads. Each gradient value is written by one
//! task, in a fixed order, so the scheme needs no atomics (on a GPU it is one thread per
//! gridpoint collecting from its neighbours) and the result depends neither on the blocks nor
//! on the number of threads.
//!
//! Chunking along `z`: with `nz` interior points per row, chunks of `L =` [`LANES`] (8 with
//! AVX-512, 4 with AVX2) start at `0, L, 2L, …`; if `nz` is not a multiple of `L` the last
//! chunk starts at `nz − L` and overlaps the previous one, so every lane holds a valid point.
//! The lanes already done are computed again, to the same values (all arithmetic is
//! lane-wise); stores of them are harmless, and in the adjoint, where `ū` is *added* to the
//! gradient, they are left out of the sum by a blend. (Masking `out_bar` to zero instead would
//! turn a `0 · ∞` partial into NaN.) If `nz < L` the executor runs one point at a time in
//! `f64`.

use ndarray::{Array2, Array5, ArrayView5, ArrayViewMut5};
use rayon::prelude::*;

use crate::boxes::Boxes;
use crate::error::{GrError, Result};
use crate::kernel::{check_call, PointKernel, StencilOrder};
use crate::real::{Lanes, Real, LANES};
use crate::stencil::{Folded, Stencil};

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
    /// `Σ self[k]²` over `k` in `skip..W`.
    fn sum_squares_from(self, skip: usize) -> f64;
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
    #[inline(always)]
    fn sum_squares_from(self, skip: usize) -> f64 {
        if skip == 0 {
            self * self
        } else {
            0.0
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
            // Element by element: a `copy_from_slice` of a run-time length is a call to
            // `memcpy`.
            let sum = (old + self).to_array();
            for (d, &v) in dst[..LANES].iter_mut().zip(&sum).skip(skip) {
                *d = v;
            }
        }
    }
    #[inline(always)]
    fn sum_squares_from(self, skip: usize) -> f64 {
        self.to_array()[skip..].iter().map(|v| v * v).sum()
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

/// The x-profile of a [`GatherTap`]: which weights along x multiply it.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum AlongX {
    /// None: a tap at x-offset 0 (its weight is complete).
    Centre,
    /// The first-derivative weights `w₁(ox)`, ox ≠ 0 (slots `d_x` and `d_x d_b`).
    D1,
    /// The pure second-derivative weights `w₂(ox)`, ox ≠ 0 (slots `d_x d_x`).
    D2,
}

/// A factor of a slot's stencil in the adjoint's gather: the taps of slot `slot` at in-plane
/// offset `(oy, oz)` (stored shifted, `yz = (oy + g, oz + g)`) are `weight` (scale included)
/// for [`AlongX::Centre`], or `w(ox) · weight` at every `ox ≠ 0` for the profile `w`. Every
/// stencil of [`Stencil`] factors so: `d_x`, `d_x d_x` and `d_x d_b` are 1-D along x times
/// one (`d_x d_b`: a `d_b`) along y or z, and every other tap is at `ox = 0`.
#[derive(Clone, Copy, Debug)]
struct GatherTap {
    slot: usize,
    along_x: AlongX,
    yz: [usize; 2],
    weight: f64,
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
    /// `n_out` zeros: the output weights of an adjoint with given cotangents.
    zero_weights: Vec<f64>,
    /// First-derivative slots (the first `n_d1` of `slots`).
    n_d1: usize,
    /// Offset in a box's data of input `i` at interior point (0, 0, 0).
    u_base: Vec<usize>,
    /// Offset in a box's data of input `i`'s variable: `var · N³`.
    u_var: Vec<usize>,
    /// All derivative slots, d1 then d2.
    slots: Vec<Slot>,
    /// Per variable, the transposed stencils of every slot reading it, factored along x
    /// ([`GatherTap`]), slots in order. The adjoint's gather tables are built from these.
    var_taps: Vec<Vec<GatherTap>>,
    /// The profiles of [`AlongX::D1`] and [`AlongX::D2`]: the dimensionless weights of the
    /// 1-D stencils along x, by shift `ox + g` (zero beyond `2g`).
    x_profiles: [[f64; MAX_SHIFTS]; 2],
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
        check_call::<K>(dx, params)?;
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
        let u_var: Vec<usize> = input_var.iter().map(|&v| v * n3).collect();
        let u_base: Vec<usize> = u_var.iter().map(|&v| v + centre).collect();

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
        // Each stencil with, if it reaches off the plane x = 0, its profile along x and the
        // axis of its other first derivative (mixed derivatives `d_x d_b`).
        let mut stencils = Vec::with_capacity(info.d1.len() + info.d2.len());
        for d in info.d1 {
            let st = Stencil::d1(info.order, d.axis, dx).map_err(meta)?;
            let x = (d.axis == 0).then_some((AlongX::D1, None));
            stencils.push((check_input(d.input)?, st, SlotKind::D1(stride(d.axis)), x));
        }
        for d in info.d2 {
            let st = Stencil::d2(info.order, d.a, d.b, dx).map_err(meta)?;
            let (kind, x) = if d.a == d.b {
                let x = (d.a == 0).then_some((AlongX::D2, None));
                (SlotKind::Pure(stride(d.a)), x)
            } else {
                let other = d.a.max(d.b);
                let x = (d.a.min(d.b) == 0).then_some((AlongX::D1, Some(other)));
                (SlotKind::Mixed(stride(d.a), stride(d.b)), x)
            };
            stencils.push((check_input(d.input)?, st, kind, x));
        }

        let ni = n - 2 * g;
        let mut slots = Vec::with_capacity(stencils.len());
        let mut max_tap = 0;
        let mut var_taps = vec![Vec::new(); nv];
        for (s, (var, st, kind, x)) in stencils.into_iter().enumerate() {
            for &(o, w) in st.taps() {
                // |o| <= g on every axis, so the shifted offsets are in 0..=2g.
                let sh = o.map(|k| (k + g as i32) as usize);
                max_tap = max_tap.max(var * n3 + sh[0] * n * n + sh[1] * n + sh[2]);
                if o[0] == 0 {
                    var_taps[var].push(GatherTap {
                        slot: s,
                        along_x: AlongX::Centre,
                        yz: [sh[1], sh[2]],
                        weight: w * st.scale(),
                    });
                }
            }
            match x {
                None => {}
                Some((along_x, None)) => var_taps[var].push(GatherTap {
                    slot: s,
                    along_x,
                    yz: [g, g],
                    weight: st.scale(),
                }),
                Some((along_x, Some(b))) => {
                    let other = Stencil::d1(info.order, b, dx).map_err(meta)?;
                    for &(o, w) in other.taps() {
                        let sh = o.map(|k| (k + g as i32) as usize);
                        var_taps[var].push(GatherTap {
                            slot: s,
                            along_x,
                            yz: [sh[1], sh[2]],
                            weight: w * st.scale(),
                        });
                    }
                }
            }
            slots.push(Slot {
                scale: st.scale(),
                kind,
                base: var * n3 + centre,
            });
        }
        let max_offset = u_base.iter().copied().fold(max_tap, usize::max);
        let profile = |st: Stencil| {
            let mut w = [0.0; MAX_SHIFTS];
            for &(o, c) in st.taps() {
                w[(o[0] + g as i32) as usize] = c;
            }
            w
        };
        let x_profiles = [
            profile(Stencil::d1(info.order, 0, dx).map_err(meta)?),
            profile(Stencil::d2(info.order, 0, 0, dx).map_err(meta)?),
        ];
        Ok(Plan {
            order: info.order,
            n,
            g,
            ni,
            nv,
            n_out: info.outputs.len(),
            zero_weights: vec![0.0; info.outputs.len()],
            n_d1: info.d1.len(),
            u_base,
            u_var,
            slots,
            max_offset,
            var_taps,
            x_profiles,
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

/// Stores `v` to the `S::W` values starting at `dst[i]`, without a bounds check.
///
/// # Safety
/// `i + S::W <= dst.len()`.
#[inline(always)]
unsafe fn store_unchecked<S: Chunk>(v: S, dst: &mut [f64], i: usize) {
    debug_assert!(i + S::W <= dst.len());
    // SAFETY: guaranteed by the caller.
    v.store(unsafe { dst.get_unchecked_mut(i..i + S::W) });
}

/// Per-task buffers of the pointwise calls.
struct Buffers<S> {
    u: Vec<S>,
    der: Vec<S>,
    out: Vec<S>,
    out_bar: Vec<S>,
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
            out_bar: vec![z; plan.n_out],
            u_bar: vec![z; plan.u_base.len()],
            der_bar: vec![z; plan.slots.len()],
        }
    }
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

/// The output buffer of [`forward_run`] (and the gradient of [`adjoint_run`]), written by
/// several tasks at disjoint rows.
#[derive(Clone, Copy)]
struct SharedOut(*mut f64, usize);

// SAFETY: tasks write disjoint rows only (see `forward_run` and `adjoint_run`).
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// The `w` values starting at `at`.
    ///
    /// # Safety
    /// `at + w <= len`, and no other task accesses these values at the same time.
    #[inline(always)]
    #[allow(clippy::mut_from_ref)]
    unsafe fn row(&self, at: usize, w: usize) -> &mut [f64] {
        assert!(at + w <= self.1, "output row out of range");
        // SAFETY: in bounds (checked) and exclusive (guaranteed by the caller).
        unsafe { std::slice::from_raw_parts_mut(self.0.add(at), w) }
    }

    /// Writes zeros to the `w` values starting at `at`, which may be uninitialised.
    ///
    /// # Safety
    /// `at + w <= len`, and no other task accesses these values at the same time.
    #[inline(always)]
    unsafe fn zero(&self, at: usize, w: usize) {
        assert!(at + w <= self.1, "output row out of range");
        // SAFETY: in bounds (checked) and exclusive (guaranteed by the caller); all-zero bytes
        // are the f64 0.0.
        unsafe { self.0.add(at).write_bytes(0, w) }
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
/// Memory besides the result: per task in flight (a block of rows of one box, see the module
/// documentation), the derivative cotangents of `2g + 4` rows along `z`, about
/// `(2g + 4)·(N + 2g)` values per derivative slot of the kernel (387 KB for the CCZ4 metric
/// kernel at N = 64).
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
    adjoint_in_blocks::<K>(boxes, dx, params, out_bar, None)
}

/// The sums of squares of the outputs and the gradient of a weighted sum of them, in one
/// pass: the pointwise adjoint computes the outputs and seeds their cotangents from them.
///
/// Returns `squares`, axes (box, output), with `squares[[b, k]] = Σ out_k²` over the interior
/// points of box `b`, and the gradient of `½ Σ_k weights[k] Σ_{b, points} out_k²` with
/// respect to every value of `boxes` (shape and axes as [`adjoint`]'s result). For a loss
/// `Σ_k c_k Σ out_k²` pass `weights[k] = 2 c_k`. The time is that of [`adjoint`] alone: no
/// separate [`forward`] pass and no array of outputs. [`squares_and_gradient_into`] writes the
/// gradient into an array of the caller's instead (one buffer for many calls).
///
/// # Errors
/// As [`forward`], and [`GrError::InvalidParameter`] if `weights` does not have one finite
/// entry per output of `K`.
pub fn squares_and_gradient<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    weights: &[f64],
) -> Result<(Array2<f64>, Array5<f64>)> {
    squares_and_gradient_in_blocks::<K>(boxes, dx, params, weights, None)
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
    weights: &[f64],
    mut grad: ArrayViewMut5<f64>,
) -> Result<Array2<f64>> {
    let plan = Plan::new::<K>(boxes, dx, params)?;
    let shape = gradient_shape(&plan, boxes);
    let what = "gradient (box, var, x, y, z)";
    if grad.shape() != shape {
        return Err(GrError::Shape {
            what: what.into(),
            expected: format!("{shape:?}"),
            got: format!("{:?}", grad.shape()),
        });
    }
    let g = grad.as_slice_mut().ok_or_else(|| GrError::Shape {
        what: what.into(),
        expected: "a contiguous array in standard layout".into(),
        got: "a non-contiguous array".into(),
    })?;
    squares_run::<K>(
        &plan,
        boxes,
        params,
        weights,
        None,
        SharedOut(g.as_mut_ptr(), g.len()),
    )
}

/// [`squares_and_gradient`] with `blocks` blocks of rows per box (`None`:
/// [`adjoint_blocks`]). The results do not depend on `blocks`.
fn squares_and_gradient_in_blocks<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    weights: &[f64],
    blocks: Option<usize>,
) -> Result<(Array2<f64>, Array5<f64>)> {
    let plan = Plan::new::<K>(boxes, dx, params)?;
    // SAFETY: `squares_run` writes every value of the gradient (see `run_adjoint`).
    unsafe {
        fresh_gradient(&plan, boxes, |grad| {
            squares_run::<K>(&plan, boxes, params, weights, blocks, grad)
        })
    }
}

/// The sums of squares of [`squares_and_gradient`], with its gradient written to `grad` (every
/// value; `grad` has the shape of `boxes.data`).
fn squares_run<K: PointKernel>(
    plan: &Plan,
    boxes: &Boxes,
    params: &[f64],
    weights: &[f64],
    blocks: Option<usize>,
    grad: SharedOut,
) -> Result<Array2<f64>> {
    if weights.len() != plan.n_out || weights.iter().any(|w| !w.is_finite()) {
        return Err(GrError::InvalidParameter {
            name: format!("output weights of kernel {}", K::INFO.name),
            why: format!(
                "expected {} finite weights (outputs {}), got {weights:?}",
                plan.n_out,
                K::INFO.outputs.join(", ")
            ),
        });
    }
    let (nb, ni) = (boxes.n_boxes(), plan.ni);
    // Per (box, interior row y, output): each row's sum is written by the one task that owns
    // it, and the rows are added up in a fixed order below.
    let mut rows = vec![0.0; nb * ni * plan.n_out];
    let seed = Seed::Quadratic {
        weights,
        squares: SharedOut(rows.as_mut_ptr(), rows.len()),
    };
    run_adjoint::<K>(plan, boxes, params, seed, blocks, grad)?;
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

/// [`adjoint`] with `blocks` blocks of rows per box (`None`: [`adjoint_blocks`]). The result
/// does not depend on `blocks`.
fn adjoint_in_blocks<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    out_bar: ArrayView5<f64>,
    blocks: Option<usize>,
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
            run_adjoint::<K>(&plan, boxes, params, Seed::Given(ob), blocks, grad)
        })?
    };
    Ok(grad)
}

/// The shape of the gradient with respect to `boxes`: that of `boxes.data`.
fn gradient_shape(plan: &Plan, boxes: &Boxes) -> [usize; 5] {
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
    blocks: Option<usize>,
    grad: SharedOut,
) -> Result<()> {
    let (nb, n, ni) = (boxes.n_boxes(), plan.n, plan.ni);
    let data = boxes.data.as_standard_layout();
    let data = contiguous(data.as_slice(), "box data")?;
    let len: usize = gradient_shape(plan, boxes).iter().product();
    assert_eq!(grad.1, len, "gradient of the wrong size");
    if len > 0 {
        let blocks = blocks.unwrap_or_else(|| adjoint_blocks(nb, n, rayon::current_num_threads()));
        let gather = Gather::new(plan);
        // The tasks of `adjoint_run` cover every (box, row y) once, and each writes its rows
        // of every variable and x-plane (the first `2g` planes by zeroing them, the others in
        // the gather; the variables no slot reads by zeroing them whole).
        if ni >= LANES {
            adjoint_run::<K, Lanes>(plan, &gather, blocks, data, seed, params, grad);
        } else {
            adjoint_run::<K, f64>(plan, &gather, blocks, data, seed, params, grad);
        }
    }
    Ok(())
}

/// Gridpoint rows that one pass of the adjoint's gather serves: the ring holds `2g +
/// GATHER_ROWS` rows of slot cotangents, and each of them is read from the L2 cache once per
/// pass (rather than `2g + 1` times, once per gridpoint row).
const GATHER_ROWS: usize = 4;

/// Shifts `ox + g` of the widest stencils (sixth order, `g = 3`).
const MAX_SHIFTS: usize = 7;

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

/// Values starting at a multiple of 64 bytes (a cache line, and the alignment of one
/// [`Lanes`] on AVX-512), initially zero.
struct AlignedZeros(Vec<CacheLine>);

/// One cache line of values.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct CacheLine([f64; 8]);

impl AlignedZeros {
    /// `len` zeros (rounded up to a whole cache line).
    fn new(len: usize) -> Self {
        AlignedZeros(vec![CacheLine([0.0; 8]); len.div_ceil(8)])
    }

    /// The values.
    fn values_mut(&mut self) -> &mut [f64] {
        // SAFETY: `CacheLine` is `repr(C)` with eight `f64` and no padding (size 64 = 8 · 8),
        // so the lines are `8 · len` contiguous, initialised `f64`, borrowed mutably here.
        unsafe { std::slice::from_raw_parts_mut(self.0.as_mut_ptr().cast(), self.0.len() * 8) }
    }
}

/// The adjoint's gather tables.
///
/// A task keeps the slot cotangents of the interior x-plane `qx` it is on in a ring of
/// [`Gather::ring_rows`] rows along y (interior row `qy` in ring row `qy mod ring_rows`; axes
/// (slot, ring row, z padded with zeros: [`Gather::pad`] before the interior, at least `2g`
/// after it)): the taps of gridpoint row `y` read the interior rows `y − 2g ..= y` only. The ring is aligned to
/// and its rows are a multiple of [`LANES`] values, so that most stores of slot cotangents
/// are aligned (an unaligned store of [`Lanes`] writes two cache lines).
struct Gather {
    /// Rows of the ring: `2g +` [`GATHER_ROWS`].
    ring_rows: usize,
    /// Zeros before the interior in a ring row: [`LANES`] (at least `2g`).
    pad: usize,
    /// Length of a ring row: `pad + (N − 2g) + 2g` rounded up to a multiple of [`LANES`].
    row: usize,
    /// The gather taps of every variable and gridpoint row `y`: entry `var · N + y` holds
    /// three ranges of [`Gather::taps`], `(offset, weight)` each, of the taps of the slots
    /// reading `var` whose source row `y − g − oy` lies in the interior: the
    /// [`AlongX::Centre`], [`AlongX::D1`] and [`AlongX::D2`] ones. Interior plane `qx` sums
    /// `Σ c · R[z + offset]` over each range, from its ring `R`, into `C`, `P` and `Q`, and
    /// adds `C` to gridpoint `(qx + g, y, z)` and `w₁(ox) · P + w₂(ox) · Q` to gridpoint
    /// `(qx + g + ox, y, z)` for `ox ≠ 0`.
    rows: Vec<[std::ops::Range<usize>; 3]>,
    /// See [`Gather::rows`].
    taps: Vec<(usize, f64)>,
}

impl Gather {
    fn new(plan: &Plan) -> Self {
        let (n, g, ni) = (plan.n, plan.g, plan.ni);
        let pad = LANES.max(2 * g);
        let row = (pad + n).next_multiple_of(LANES);
        let ring_rows = 2 * g + GATHER_ROWS;
        // Gridpoint (x, y, z) reads slot s at interior (x − sx, y − sy, z − sz): ring row
        // (y − sy) mod ring_rows (y − sy must be interior) of plane x − sx, at padded
        // z + 2g − sz.
        let mut rows = Vec::with_capacity(plan.nv * n);
        let mut taps = Vec::new();
        // Ring row of each interior row, and each variable's taps by their x-profile.
        let ring_row: Vec<usize> = (0..ni).map(|qy| qy % ring_rows).collect();
        let kinds = [AlongX::Centre, AlongX::D1, AlongX::D2];
        for vt in &plan.var_taps {
            let by_kind = kinds.map(|k| vt.iter().filter(|t| t.along_x == k).collect::<Vec<_>>());
            for y in 0..n {
                rows.push(by_kind.each_ref().map(|list| {
                    let first = taps.len();
                    for t in list {
                        if let Some(qy) = y.checked_sub(t.yz[0]).filter(|&q| q < ni) {
                            let r = t.slot * ring_rows + ring_row[qy];
                            taps.push((r * row + pad - t.yz[1], t.weight));
                        }
                    }
                    first..taps.len()
                }));
            }
        }
        Gather {
            ring_rows,
            pad,
            row,
            rows,
            taps,
        }
    }

    /// Values in the ring of one task.
    fn ring_len(&self, plan: &Plan) -> usize {
        plan.slots.len() * self.ring_rows * self.row
    }
}

/// Runs the adjoint in tasks of (box, block of gridpoint rows `y0..y1`).
///
/// A task owns rows `y0..y1` of every variable and x-plane of the gradient of its box. It
/// walks the interior x-planes `qx` in order and, within a plane, the gridpoint rows `y`:
/// first the pointwise adjoint of the interior rows `qy <= y` it has not done yet (from
/// `max(y0 − 2g, 0)` on, so a block recomputes `2g` rows of the block before), which adds `ū`
/// to gridpoint row `(qx + g, qy + g)` if that row is the task's and puts the slot cotangents
/// in the ring; then gridpoint row `y` collects from the ring, for each shift `sx`, the taps
/// with `ox + g = sx`, and adds them to gridpoint row `(qx + sx, y)`. Every gradient value
/// thus gathers, from its neighbours and in a fixed order (by `qx`; `ū` before the taps), the
/// contributions of every tap whose source is interior, and is written by one task only: the
/// result depends neither on the blocks nor on the number of threads.
fn adjoint_run<K: PointKernel, S: Chunk>(
    plan: &Plan,
    gather: &Gather,
    blocks: usize,
    data: &[f64],
    seed: Seed<'_>,
    params: &[f64],
    grad: SharedOut,
) {
    let (n, g, ni) = (plan.n, plan.g, plan.ni);
    let box_len = plan.nv * n * n * n;
    let obox_len = plan.n_out * ni * ni * ni;
    let yb = n.div_ceil(blocks.clamp(1, n));
    let tasks: Vec<(usize, usize)> = (0..grad.1 / box_len)
        .flat_map(|b| (0..n.div_ceil(yb)).map(move |j| (b, j)))
        .collect();
    let ring_len = gather.ring_len(plan);
    tasks.into_par_iter().for_each_init(
        || {
            // The padding of the ring rows is never written, so it stays zero.
            (Buffers::<S>::new(plan), AlignedZeros::new(ring_len))
        },
        |(buf, ring), (b, j)| {
            let ring = ring.values_mut();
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
            let q0 = task.y0.saturating_sub(2 * g);
            let q1 = task.y1.min(ni);
            // Gridpoint plane x first receives from interior plane max(x − 2g, 0): planes
            // 0..2g are zeroed before, and the gather of interior plane qx writes the first
            // values of plane qx + 2g. The variables no slot reads are zeroed whole.
            task.zero_unread();
            for x in 0..2 * g {
                task.zero_plane(x);
            }
            for qx in 0..ni {
                let mut next = q0;
                for y in (task.y0..task.y1).step_by(GATHER_ROWS) {
                    let ys = y..(y + GATHER_ROWS).min(task.y1);
                    while next < q1 && next < ys.end {
                        task.pointwise_row::<K, S>(qx, next, ring, params, buf);
                        next += 1;
                    }
                    if n % LANES == 0 {
                        task.gather_rows::<Lanes, true>(ring, qx, ys);
                    } else if n > LANES {
                        task.gather_rows::<Lanes, false>(ring, qx, ys);
                    } else {
                        task.gather_rows::<f64, true>(ring, qx, ys);
                    }
                }
            }
        },
    );
}

/// One task of the adjoint: block `y0..y1` of the gridpoint rows of one box (see
/// [`adjoint_run`]).
struct Task<'a> {
    plan: &'a Plan,
    gather: &'a Gather,
    /// The box's data.
    db: &'a [f64],
    /// The box's output cotangents.
    seed: BoxSeed<'a>,
    /// The gradient of all boxes; this task writes the rows `y0..y1` of box `gb` only.
    grad: SharedOut,
    /// Offset of the box in `grad`.
    gb: usize,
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
    /// gridpoint row `yi + g` is the task's, and stores the slot cotangents in ring row
    /// `yi mod (2g + 1)`.
    fn pointwise_row<K: PointKernel, S: Chunk>(
        &self,
        xi: usize,
        yi: usize,
        ring: &mut [f64],
        params: &[f64],
        buf: &mut Buffers<S>,
    ) {
        let plan = self.plan;
        let (n, g, ni) = (plan.n, plan.g, plan.ni);
        let (nsy, row, pad) = (self.gather.ring_rows, self.gather.row, self.gather.pad);
        let ni2 = ni * ni;
        let ni3 = ni2 * ni;
        let zero = S::from_f64(0.0);
        let Buffers {
            u,
            der,
            out,
            out_bar,
            u_bar,
            der_bar,
        } = buf;
        let own = (self.y0..self.y1).contains(&(yi + g));
        // The interior row's first point in gridpoint row (var 0, xi + g, yi + g) of the
        // gradient; variable `var`'s is `var · N³` further on.
        let u_row = self.gb + ((xi + g) * n + yi + g) * n + g;
        let ry = yi % nsy;
        assert!(
            ring.len() == self.gather.ring_len(plan),
            "slot ring of the wrong size"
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
            K::adjoint(
                u, d1, d2, params, out_bar, out_weight, out, u_bar, d1_bar, d2_bar,
            );
            if let (true, BoxSeed::Quadratic { squares, at, .. }) = (own, self.seed) {
                // SAFETY: row yi of this box is the task's (`own`), and lies in `squares`
                // (`row` checks the bounds).
                let sums = unsafe { squares.row(at + yi * plan.n_out, plan.n_out) };
                for (sum, v) in sums.iter_mut().zip(out.iter()) {
                    *sum += v.sum_squares_from(skip);
                }
            }
            if own {
                let at = u_row + zs;
                for (v, &var_at) in u_bar.iter().zip(&plan.u_var) {
                    // SAFETY: row yi + g is the task's and written before (plane xi + g <=
                    // xi + 2g); `row` checks the bounds.
                    let dst = unsafe { self.grad.row(var_at + at, S::W) };
                    v.add_from(dst, skip);
                }
            }
            // Slot s's values go to ring row s · nsy + ry.
            let mut at = ry * row + pad + zs;
            for &v in der_bar.iter() {
                // Lanes an earlier chunk did are overwritten with the same values (the
                // arithmetic is lane-wise, so a point's results do not depend on its lane).
                // SAFETY: s < slots, ry < nsy and pad + zs + W <= pad + ni < row, so the
                // values are in ring row `s · nsy + ry` < slots · nsy, of the ring's size
                // (checked above).
                unsafe { store_unchecked(v, ring, at) };
                at += nsy * row;
            }
        }
    }

    /// Transposed stencils in gather form, the part of interior x-plane `qx`, for gridpoint rows
    /// `ys` (the task's): for every row `y` and shift `sx`,
    /// `grad[var][qx + sx, y, z] += Σ scale · w · slot_bar[qx, y − g − oy, z − g − oz]` over
    /// the taps with `ox + g = sx` of every slot reading `var` whose source is interior,
    /// factored along x ([`Gather::rows`]): three sums over the ring per row and chunk, `C`
    /// (the taps at `ox = 0`), `P` and `Q`, and `w₁(ox) · P + w₂(ox) · Q` for each `ox ≠ 0`.
    /// The sums of `sx = 2g` are the first values of gridpoint plane `qx + 2g`, and are stored
    /// (zeros where there are no taps) instead of added. The zero padding of the ring rows
    /// takes care of `z`. Variable by variable and, within one, by groups of chunks along
    /// `z`, so that the ring rows one variable reads stay in the L1 cache while all the rows
    /// of `ys` take their taps from them. `ALIGNED`: `N` is a multiple of `S::W`, so that no
    /// chunk overlaps the one before.
    ///
    /// # Panics
    /// If `ring` does not have the size [`adjoint_run`] gives it (an internal error).
    fn gather_rows<S: Chunk, const ALIGNED: bool>(
        &self,
        ring: &[f64],
        qx: usize,
        ys: std::ops::Range<usize>,
    ) {
        let plan = self.plan;
        let (n, g) = (plan.n, plan.g);
        let n2 = n * n;
        let gt = self.gather;
        let [w1, w2] = plan.x_profiles.map(|w| w.map(S::from_f64));
        // The size that makes every load below in bounds (see the SAFETY note).
        assert!(
            ring.len() == gt.ring_len(plan),
            "slot ring of the wrong size"
        );
        let n_chunks = n.div_ceil(S::W);
        let chunk = |c: usize| {
            let z0 = c * S::W;
            let start = z0.min(n - S::W);
            (start, z0 - start)
        };
        for var in 0..plan.nv {
            if plan.var_taps[var].is_empty() {
                // No slot reads `var`: nothing to gather (its rows are zeroed whole before).
                continue;
            }
            // The chunks of a row in groups of up to 4, one pass over the taps each.
            let mut c = 0;
            while c < n_chunks {
                macro_rules! group {
                    ($k:literal) => {{
                        let z: [(usize, usize); $k] = std::array::from_fn(|i| chunk(c + i));
                        let sum = |taps: &std::ops::Range<usize>| {
                            // SAFETY: every tap offset is <= (slots·ring_rows − 1)·row + pad
                            // and z + W <= n <= row − pad, so z + offset + W <= ring.len().
                            (!taps.is_empty()).then(|| unsafe {
                                gather_group::<S, $k>(ring, &gt.taps[taps.clone()], z.map(|t| t.0))
                            })
                        };
                        for y in ys.clone() {
                            let [centre, p, q] = &gt.rows[var * n + y];
                            let (centre, p, q) = (sum(centre), sum(p), sum(q));
                            // What plane qx + sx, sx ≠ g, gets: w₁ · P + w₂ · Q.
                            let off_centre = |sx: usize| {
                                let (a, b) = (w1[sx], w2[sx]);
                                match (p, q) {
                                    (Some(p), Some(q)) => {
                                        Some(std::array::from_fn(|i| p[i].mul_add(a, q[i] * b)))
                                    }
                                    (Some(p), None) => Some(p.map(|v| v * a)),
                                    (None, Some(q)) => Some(q.map(|v| v * b)),
                                    (None, None) => None,
                                }
                            };
                            // Row y of gridpoint planes qx ..= qx + 2g (plane qx + sx from
                            // sx · N² on).
                            let row0 = self.gb + ((var * n + qx) * n + y) * n;
                            // SAFETY: row y of every plane of the box is the task's
                            // (`y0 <= y < y1`), and `row` checks the bounds.
                            let dst = unsafe { self.grad.row(row0, 2 * g * n2 + n) };
                            for sx in 0..2 * g {
                                let sums: Option<[S; $k]> =
                                    if sx == g { centre } else { off_centre(sx) };
                                let Some(sums) = sums else { continue };
                                for (v, (z, skip)) in sums.into_iter().zip(z) {
                                    // SAFETY: z + W <= N, in row y of plane qx + sx.
                                    let at = sx * n2 + z;
                                    let d = unsafe { dst.get_unchecked_mut(at..at + S::W) };
                                    if ALIGNED {
                                        v.add_from(d, 0);
                                    } else {
                                        v.add_from(d, skip);
                                    }
                                }
                            }
                            // The first values plane qx + 2g gets: stored.
                            let sums = off_centre(2 * g).unwrap_or([S::from_f64(0.0); $k]);
                            for (v, (z, _)) in sums.into_iter().zip(z) {
                                // Lanes an earlier chunk stored get the same values.
                                // SAFETY: z + W <= N, in row y of plane qx + 2g.
                                let at = 2 * g * n2 + z;
                                v.store(unsafe { dst.get_unchecked_mut(at..at + S::W) });
                            }
                        }
                        c += $k;
                    }};
                }
                match n_chunks - c {
                    1 => group!(1),
                    2 => group!(2),
                    3 => group!(3),
                    _ => group!(4),
                }
            }
        }
    }
}

/// The gather sums of `C` chunks of one gridpoint row, starting at `z[c]`: `Σ c ·
/// ring[z + offset ..]` over the taps `(offset, c)`, in two accumulators per chunk (even taps
/// in the first, odd ones in the second). One pass over the taps serves all `C` chunks.
///
/// # Safety
/// `z[c] + offset + S::W <= ring.len()` for every tap and chunk.
#[inline(always)]
unsafe fn gather_group<S: Chunk, const C: usize>(
    ring: &[f64],
    taps: &[(usize, f64)],
    z: [usize; C],
) -> [S; C] {
    let mut a0 = [S::from_f64(0.0); C];
    let mut a1 = [S::from_f64(0.0); C];
    let mut pairs = taps.chunks_exact(2);
    for p in &mut pairs {
        let ((o0, w0), (o1, w1)) = (p[0], p[1]);
        let (w0, w1) = (S::from_f64(w0), S::from_f64(w1));
        for c in 0..C {
            // SAFETY: guaranteed by the caller.
            unsafe {
                a0[c] = load_unchecked::<S>(ring, z[c] + o0).mul_add(w0, a0[c]);
                a1[c] = load_unchecked::<S>(ring, z[c] + o1).mul_add(w1, a1[c]);
            }
        }
    }
    for &(o, w) in pairs.remainder() {
        let w = S::from_f64(w);
        for c in 0..C {
            // SAFETY: guaranteed by the caller.
            a0[c] = unsafe { load_unchecked::<S>(ring, z[c] + o) }.mul_add(w, a0[c]);
        }
    }
    std::array::from_fn(|c| a0[c] + a1[c])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{D1Slot, D2Slot, KernelInfo};
    use ndarray::Array5;

    /// o = a·d_x b + d_y d_z a + b·d_x d_x a + d_z a · d_x d_y b: every x-offset of the
    /// transposed stencils and a mixed derivative in each plane.
    struct Mix<const SIXTH: bool>;

    impl<const SIXTH: bool> PointKernel for Mix<SIXTH> {
        const INFO: KernelInfo = KernelInfo {
            name: "Mix",
            inputs: &["a", "b"],
            outputs: &["o"],
            params: &[],
            d1: &[D1Slot { input: 1, axis: 0 }, D1Slot { input: 0, axis: 2 }],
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

    /// Every block size, down to one row (less than the 2g rows a block recomputes), gives the
    /// same gradient bit for bit, with SIMD lanes and in the scalar fallback.
    fn check<const SIXTH: bool>(n: usize) {
        let g = Mix::<SIXTH>::INFO.order.ghost();
        let ni = n - 2 * g;
        let boxes = Boxes::new(
            pseudo_random([2, 3, n, n, n], 1 + n as u64),
            vec!["b".into(), "x".into(), "a".into()],
        )
        .unwrap();
        let w = pseudo_random([2, 1, ni, ni, ni], 2 + n as u64);
        let adj = |blocks| {
            adjoint_in_blocks::<Mix<SIXTH>>(&boxes, 0.3, &[], w.view(), Some(blocks)).unwrap()
        };
        let one = adj(1);
        assert!(one.iter().all(|v| v.is_finite()));
        assert!(one
            .slice(ndarray::s![.., 1, .., .., ..])
            .iter()
            .all(|&v| v == 0.0));
        for blocks in 2..=n {
            assert_eq!(adj(blocks), one, "N = {n}, {blocks} blocks");
        }

        // The one-pass loss gradient: the sums of squares of the forward's outputs, and the
        // adjoint seeded with weight · output; independent of the blocks too.
        let weight = 0.7;
        let out = forward::<Mix<SIXTH>>(&boxes, 0.3, &[]).unwrap();
        let seeded = out.mapv(|v| weight * v);
        let want_grad =
            adjoint_in_blocks::<Mix<SIXTH>>(&boxes, 0.3, &[], seeded.view(), Some(1)).unwrap();
        let want_sq: Vec<f64> = out
            .outer_iter()
            .map(|b| b.iter().map(|v| v * v).sum())
            .collect();
        let fused = |blocks| {
            squares_and_gradient_in_blocks::<Mix<SIXTH>>(&boxes, 0.3, &[], &[weight], Some(blocks))
                .unwrap()
        };
        let (sq, grad) = fused(1);
        // Into an array of NaNs: every value is written.
        let mut into = Array5::from_elem(grad.raw_dim(), f64::NAN);
        let sq_into =
            squares_and_gradient_into::<Mix<SIXTH>>(&boxes, 0.3, &[], &[weight], into.view_mut())
                .unwrap();
        assert_eq!((&sq_into, &into), (&sq, &grad), "N = {n}: into an array");
        let big = want_grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (a, b) in grad.iter().zip(&want_grad) {
            assert!((a - b).abs() <= 1e-14 * big, "N = {n}: gradient {a} vs {b}");
        }
        for (a, b) in sq.iter().zip(&want_sq) {
            assert!(((a - b) / b).abs() < 1e-14, "N = {n}: squares {a} vs {b}");
        }
        for blocks in 2..=n {
            assert_eq!(
                fused(blocks),
                (sq.clone(), grad.clone()),
                "N = {n}, {blocks} blocks"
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
