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
    /// `self[k]²` for `k` in `skip..W`, and 0 for the other lanes.
    fn squares_from(self, skip: usize) -> Self;
    /// `Σ self[k]` over the lanes.
    fn lane_sum(self) -> f64;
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
    fn squares_from(self, skip: usize) -> Self {
        if skip == 0 {
            self * self
        } else {
            0.0
        }
    }
    #[inline(always)]
    fn lane_sum(self) -> f64 {
        self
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
    fn squares_from(self, skip: usize) -> Self {
        let sq = self * self;
        if skip == 0 {
            sq
        } else {
            Lanes::select(std::array::from_fn(|k| k >= skip), sq, Lanes::from_f64(0.0))
        }
    }
    #[inline(always)]
    fn lane_sum(self) -> f64 {
        self.to_array().iter().sum()
    }
}

/// The chunks `(start, skip)` of a row of `n >= w` points: `start` of each chunk of `w`
/// points and how many of its leading lanes an earlier chunk already covered.
fn chunks(n: usize, w: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n.div_ceil(w)).map(move |c| chunk(n, w, c))
}

/// Chunk `c` of [`chunks`]; past the last one, the last one with every lane covered.
fn chunk(n: usize, w: usize, c: usize) -> (usize, usize) {
    let z0 = (c * w).min(n);
    let start = z0.min(n - w);
    (start, z0 - start)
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
    /// The largest of `u_var`.
    u_var_max: usize,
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
            u_var_max: u_var.iter().copied().max().unwrap_or(0),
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
    /// Per output, the squares of a row summed lane by lane.
    out_sq: Vec<S>,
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
            out_sq: vec![z; plan.n_out],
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
        unsafe { self.row_unchecked(at, w) }
    }

    /// [`SharedOut::row`] without the bounds check.
    ///
    /// # Safety
    /// As [`SharedOut::row`].
    #[inline(always)]
    #[allow(clippy::mut_from_ref)]
    unsafe fn row_unchecked(&self, at: usize, w: usize) -> &mut [f64] {
        debug_assert!(at + w <= self.1, "output row out of range");
        // SAFETY: guaranteed by the caller.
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
    squares_and_gradient_in_blocks::<K>(boxes, dx, params, weights, Split::default())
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
        Split::default(),
        SharedOut(g.as_mut_ptr(), g.len()),
    )
}

/// [`squares_and_gradient`] with the work divided as `split` says. The results do not depend
/// on it.
fn squares_and_gradient_in_blocks<K: PointKernel>(
    boxes: &Boxes,
    dx: f64,
    params: &[f64],
    weights: &[f64],
    split: Split,
) -> Result<(Array2<f64>, Array5<f64>)> {
    let plan = Plan::new::<K>(boxes, dx, params)?;
    // SAFETY: `squares_run` writes every value of the gradient (see `run_adjoint`).
    unsafe {
        fresh_gradient(&plan, boxes, |grad| {
            squares_run::<K>(&plan, boxes, params, weights, split, grad)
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
    split: Split,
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
struct Split {
    /// Blocks of gridpoint rows along y per box ([`adjoint_blocks`]).
    blocks: Option<usize>,
    /// Gridpoint rows per pass of the gather ([`Gather::new`]).
    pass_rows: Option<usize>,
}

/// [`adjoint`] with the work divided as `split` says. The result does not depend on it.
fn adjoint_in_blocks<K: PointKernel>(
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
    split: Split,
    grad: SharedOut,
) -> Result<()> {
    let data = boxes.data.as_standard_layout();
    let data = contiguous(data.as_slice(), "box data")?;
    let len: usize = gradient_shape(plan, boxes).iter().product();
    assert_eq!(grad.1, len, "gradient of the wrong size");
    if len > 0 {
        // The tasks of `adjoint_run` cover every (box, row y) once, and each writes its rows
        // of every variable and x-plane (the first `2g` planes by zeroing them, the others in
        // the gather; the variables no slot reads by zeroing them whole).
        if plan.ni >= LANES {
            adjoint_run::<K, Lanes>(plan, split, data, seed, params, grad);
        } else {
            adjoint_run::<K, f64>(plan, split, data, seed, params, grad);
        }
    }
    Ok(())
}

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

/// The adjoint's slab of slot cotangents, and its gather tables.
///
/// A task keeps the slot cotangents of the interior x-plane `qx` it is on in a *slab*: per
/// slot, `2g` zeros, then rows of `N` values, one per interior row `qy` along y: its `N − 2g`
/// interior values and `2g` zeros. With that layout gridpoint `(y, z)` reads slot `s` at
/// offset `(y − y_pass)·N + z` plus a constant of the tap, `s · seg + (2g − sy)·N + 2g − sz`
/// (`sy`, `sz`: the tap's shifted in-plane offset): the rows of a pass of gridpoint rows
/// `y_pass..` are one vector along which every tap is a plain shift, and reads that fall
/// outside the interior (along z, or of rows along y that are not interior, which are kept at
/// zero) read zeros. The rows are kept as a ring of [`Gather::ring_rows`] rows: row
/// `v = qy − (y0 − 2g)` of the task at position `v mod ring_rows`. A pass of `G` gridpoint rows
/// reads `G + 2g` consecutive rows; where a task takes several passes, `ring_rows` is a
/// multiple of `G` and the rows at positions `0..2g` are also stored after the ring (at
/// `ring_rows..ring_rows + 2g`), so that every pass reads its rows at consecutive positions.
struct Gather {
    /// Gridpoint rows per pass, `G`.
    pass_rows: usize,
    /// Rows of the ring.
    ring_rows: usize,
    /// Positions `0..2g` are stored again after the ring (the task takes several passes).
    mirror: bool,
    /// Values per slot: `2g` zeros and the rows (the ring's and the mirrored ones), rounded up
    /// to a multiple of [`LANES`].
    seg: usize,
    /// The gather taps of every variable and gridpoint row `y`: entry `var · N + y` holds
    /// three ranges of [`Gather::taps`], `(offset, weight)` each, of the taps of the slots
    /// reading `var` whose source row `y − sy` is interior: the [`AlongX::Centre`],
    /// [`AlongX::D1`] and [`AlongX::D2`] ones. Each of the three lists of a variable is
    /// ordered by `sy`, so the ranges of rows `ya < yb` span those of the rows between them.
    /// Interior plane `qx` sums `Σ c · slab[f + offset]` over each range into `C`, `P` and
    /// `Q`, and adds `C` to gridpoint `(qx + g, y, z)` and `w₁(ox) · P + w₂(ox) · Q` to
    /// gridpoint `(qx + g + ox, y, z)` for `ox ≠ 0`.
    rows: Vec<[std::ops::Range<usize>; 3]>,
    /// See [`Gather::rows`].
    taps: Vec<(usize, f64)>,
}

/// The slab of a task that serves all its gridpoint rows in one pass should not take more
/// bytes than this; else a pass serves [`PASS_ROWS`] rows. (Fewer, longer passes are faster
/// even where the slab outgrows the L2 cache: at N = 64 on 2 threads, one pass of 32 rows, a
/// slab of 1.5 MB, takes 3–5% less time than passes of 4 rows, 0.5 MB.)
const ONE_PASS_BYTES: usize = 4 << 20;

/// Gridpoint rows per pass of the gather where one pass per x-plane would need too large a
/// slab.
const PASS_ROWS: usize = 16;

/// Chunks of [`Chunk::W`] points that the gather sums at once, one accumulator each.
const GATHER_CHUNKS: usize = 8;

impl Gather {
    /// The tables for tasks of `task_rows` gridpoint rows, `pass_rows` rows per pass (`None`:
    /// all of them if the slab takes at most [`ONE_PASS_BYTES`], else [`PASS_ROWS`]).
    fn new(plan: &Plan, task_rows: usize, pass_rows: Option<usize>) -> Self {
        let (n, g, ni) = (plan.n, plan.g, plan.ni);
        let seg_of = |rows: usize| (2 * g + rows * n).next_multiple_of(LANES);
        let one_pass = seg_of(task_rows + 2 * g) * plan.slots.len() * 8 <= ONE_PASS_BYTES;
        let pass_rows = pass_rows
            .unwrap_or(if one_pass { task_rows } else { PASS_ROWS })
            .clamp(1, task_rows.max(1));
        let mirror = pass_rows < task_rows;
        let (ring_rows, stored) = if mirror {
            let m = pass_rows * (pass_rows + 2 * g).div_ceil(pass_rows);
            (m, m + 2 * g)
        } else {
            (pass_rows + 2 * g, pass_rows + 2 * g)
        };
        let seg = seg_of(stored);
        let mut rows = Vec::with_capacity(plan.nv * n);
        let mut taps = Vec::new();
        let kinds = [AlongX::Centre, AlongX::D1, AlongX::D2];
        for vt in &plan.var_taps {
            let by_kind = kinds.map(|k| {
                let mut list: Vec<&GatherTap> = vt.iter().filter(|t| t.along_x == k).collect();
                list.sort_by_key(|t| t.yz[0]);
                let first = taps.len();
                taps.extend(list.iter().map(|t| {
                    let [sy, sz] = t.yz;
                    (t.slot * seg + (2 * g - sy) * n + 2 * g - sz, t.weight)
                }));
                (first, list)
            });
            for y in 0..n {
                // The taps whose source row y − sy is interior: y − ni < sy <= y.
                rows.push(by_kind.each_ref().map(|(first, list)| {
                    let lo = list.partition_point(|t| t.yz[0] + ni <= y);
                    let hi = list.partition_point(|t| t.yz[0] <= y);
                    first + lo..first + hi
                }));
            }
        }
        Gather {
            pass_rows,
            ring_rows,
            mirror,
            seg,
            rows,
            taps,
        }
    }

    /// Values in the slab of one task.
    fn slab_len(&self, plan: &Plan) -> usize {
        plan.slots.len() * self.seg
    }

    /// Offsets in a slot's part of the slab of ring position `pos`, and of its mirror if it
    /// has one.
    fn at(&self, plan: &Plan, pos: usize) -> (usize, Option<usize>) {
        let at = |pos: usize| 2 * plan.g + pos * plan.n;
        let mirrored = self.mirror && pos < 2 * plan.g;
        (at(pos), mirrored.then(|| at(pos + self.ring_rows)))
    }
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
fn adjoint_run<K: PointKernel, S: Chunk>(
    plan: &Plan,
    split: Split,
    data: &[f64],
    seed: Seed<'_>,
    params: &[f64],
    grad: SharedOut,
) {
    let (n, g, ni) = (plan.n, plan.g, plan.ni);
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
            // The zeros the slab's layout relies on (before each slot's rows, and after each
            // row's interior values) are never written.
            (Buffers::<S>::new(plan), AlignedZeros::new(slab_len))
        },
        |(buf, slab), (b, j)| {
            let slab = &mut slab.values_mut()[..slab_len];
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
            // Gridpoint plane x first receives from interior plane max(x − 2g, 0): planes
            // 0..2g are zeroed before, and the gather of interior plane qx writes the first
            // values of plane qx + 2g. The variables no slot reads are zeroed whole.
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
                    if (ye - ys) * n >= LANES {
                        task.gather_pass::<Lanes>(slab, qx, ys..ye, window);
                    } else {
                        task.gather_pass::<f64>(slab, qx, ys..ye, window);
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
    /// gridpoint row `yi + g` is the task's, and stores the slot cotangents at ring position
    /// `pos` (and its mirror, see [`Gather`]).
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
            K::adjoint(
                u, d1, d2, params, out_bar, out_weight, out, u_bar, d1_bar, d2_bar,
            );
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

    /// Transposed stencils in gather form, the part of interior x-plane `qx`, for the gridpoint
    /// rows `ys` of one pass (the task's), whose slab rows start at ring position `window`:
    /// for every gridpoint `(y, z)` and shift `sx`,
    /// `grad[var][qx + sx, y, z] += Σ scale · w · slot_bar[qx, y − sy, z − sz]` over the taps
    /// with `ox + g = sx` of every slot reading `var`, factored along x ([`Gather::rows`]):
    /// three sums over the slab per chunk, `C` (the taps at `ox = 0`), `P` and `Q`, and
    /// `w₁(ox) · P + w₂(ox) · Q` for each `ox ≠ 0`. The rows `ys` are one vector of
    /// `|ys| · N` points, in [`GATHER_CHUNKS`] chunks at a time; a group of chunks takes the
    /// taps of the rows it spans (the taps of another of those rows read zeros). The sums of
    /// `sx = 2g` are the first values of gridpoint plane `qx + 2g`, and are stored (zeros
    /// where there are no taps) instead of added.
    ///
    /// # Panics
    /// If `slab` does not have the size [`adjoint_run`] gives it, or the pass has fewer than
    /// `S::W` points (internal errors).
    fn gather_pass<S: Chunk>(
        &self,
        slab: &[f64],
        qx: usize,
        ys: std::ops::Range<usize>,
        window: usize,
    ) {
        let plan = self.plan;
        let (n, g) = (plan.n, plan.g);
        let n2 = n * n;
        let gt = self.gather;
        let profiles = plan.x_profiles.map(|w| w.map(S::from_f64));
        // The size and length that make every load below in bounds (see the SAFETY note).
        assert!(
            slab.len() == gt.slab_len(plan) && ys.len() <= gt.pass_rows,
            "slot slab of the wrong size"
        );
        let len = ys.len() * n;
        assert!(len >= S::W, "gather pass of fewer points than lanes");
        let base = window * n;
        let n_chunks = len.div_ceil(S::W);
        // Chunk c of the pass ([`chunk`]); one past the last is computed and stored again with
        // the same values, and not added.
        let chunk = |c: usize| chunk(len, S::W, c);
        // Each group of chunks, and the gridpoint rows its chunks span (the first starts
        // before the group if it is the overlapping last chunk).
        let groups: Vec<(usize, [usize; 2])> = (0..n_chunks)
            .step_by(GATHER_CHUNKS)
            .map(|c| {
                let end = ((c + GATHER_CHUNKS) * S::W).min(len);
                (c, [chunk(c).0, end - 1].map(|f| ys.start + f / n))
            })
            .collect();
        for var in 0..plan.nv {
            if plan.var_taps[var].is_empty() {
                // No slot reads `var`: nothing to gather (its rows are zeroed whole before).
                continue;
            }
            // Rows ys of gridpoint planes qx ..= qx + 2g (plane qx + sx from sx · N² on).
            let row0 = self.gb + ((var * n + qx) * n + ys.start) * n;
            // SAFETY: rows ys of every plane of the box are the task's, and `row` checks the
            // bounds.
            let dst = unsafe { self.grad.row(row0, 2 * g * n2 + len) };
            for &(c, [ya, yb]) in &groups {
                let f0 = c * S::W;
                // The taps of the rows the group spans.
                let [ca, pa, qa] = &gt.rows[var * n + ya];
                let [cb, pb, qb] = &gt.rows[var * n + yb];
                let taps = |a: &std::ops::Range<usize>, b: &std::ops::Range<usize>| {
                    &gt.taps[a.start..b.end]
                };
                let group = Group {
                    taps: [taps(ca, cb), taps(pa, pb), taps(qa, qb)],
                    g,
                    plane: n2,
                    profiles: &profiles,
                };
                // SAFETY: a tap of slot s has offset <= s · seg + 2g·N + 2g, and base + f + W
                // <= (window + |ys|)·N with window + pass_rows + 2g no more than the stored
                // rows (see `Gather`), so every load ends within slot s's `seg = 2g + stored
                // rows · N` (rounded up) values. Every chunk is in rows ys of the planes
                // qx ..= qx + 2g of `dst`.
                unsafe {
                    if f0 + GATHER_CHUNKS * S::W <= len {
                        // Every chunk whole and after the one before (the common case).
                        group.run::<true>(
                            slab,
                            dst,
                            base,
                            std::array::from_fn(|i| (f0 + i * S::W, 0)),
                        );
                    } else {
                        group.run::<false>(slab, dst, base, std::array::from_fn(|i| chunk(c + i)));
                    }
                }
            }
        }
    }
}

/// The taps and x-profiles of one variable for one group of [`GATHER_CHUNKS`] chunks of a
/// gather pass ([`Task::gather_pass`]).
struct Group<'a, S> {
    /// The `C`, `P` and `Q` taps of the rows the group spans.
    taps: [&'a [(usize, f64)]; 3],
    /// Ghost width.
    g: usize,
    /// Values per gridpoint plane, `N²`.
    plane: usize,
    /// [`Plan::x_profiles`], in lanes.
    profiles: &'a [[S; MAX_SHIFTS]; 2],
}

impl<S: Chunk> Group<'_, S> {
    /// Gathers the chunks `(f, skip)` (gridpoint `f` of the pass, and the lanes an earlier
    /// chunk covered; `WHOLE`: each chunk starts `W` after the one before and has no such
    /// lanes) from the slab values at `base + f`, and adds them to the planes of `dst`, which
    /// starts at the pass's first gridpoint of plane `qx`: `C` to plane `qx + g`,
    /// `w₁(sx) · P + w₂(sx) · Q` to plane `qx + sx` for `sx ≠ g`, and stores them to plane
    /// `qx + 2g` (its first values; lanes an earlier chunk stored get the same values).
    /// `Q` (of `d_x d_x`: at most one tap unless the kernel reads that derivative twice) is
    /// read again for each plane.
    ///
    /// # Safety
    /// `base + f + offset + W <= slab.len()` for every tap and chunk, and
    /// `2g · plane + f + W <= dst.len()` for every chunk.
    #[inline(always)]
    unsafe fn run<const WHOLE: bool>(
        &self,
        slab: &[f64],
        dst: &mut [f64],
        base: usize,
        chunks: [(usize, usize); GATHER_CHUNKS],
    ) {
        let g = self.g;
        let [w1, w2] = self.profiles;
        let start = |i: usize| {
            if WHOLE {
                chunks[0].0 + i * S::W
            } else {
                chunks[i].0
            }
        };
        let at: [usize; GATHER_CHUNKS] = std::array::from_fn(|i| base + start(i));
        // SAFETY (every load from the slab and from or to `dst`): guaranteed by the caller.
        let sum = |taps: &[(usize, f64)]| unsafe { gather_group::<S, WHOLE>(slab, taps, at) };
        let mut add = |sx: usize, i: usize, v: S| {
            let f = sx * self.plane + start(i);
            let d = unsafe { dst.get_unchecked_mut(f..f + S::W) };
            if WHOLE {
                (S::load(d) + v).store(d);
            } else {
                v.add_from(d, chunks[i].1);
            }
        };
        let [centre, pt, qt] = self.taps;
        if !centre.is_empty() {
            for (i, v) in sum(centre).into_iter().enumerate() {
                add(g, i, v);
            }
        }
        let p = sum(pt);
        macro_rules! spread {
            ($q:expr) => {{
                let q = $q;
                for sx in (0..2 * g).filter(|&sx| sx != g) {
                    let w = w1[sx];
                    for (i, &p) in p.iter().enumerate() {
                        add(sx, i, p.mul_add(w, q(sx, i)));
                    }
                }
                let (sx, w) = (2 * g, w1[2 * g]);
                for (i, &p) in p.iter().enumerate() {
                    let f = sx * self.plane + start(i);
                    p.mul_add(w, q(sx, i))
                        .store(unsafe { dst.get_unchecked_mut(f..f + S::W) });
                }
            }};
        }
        match *qt {
            [] => spread!(|_, _| S::from_f64(0.0)),
            [(o, c)] => {
                let wq = w2.map(|w| w * S::from_f64(c));
                spread!(
                    |sx: usize, i: usize| unsafe { load_unchecked::<S>(slab, at[i] + o) } * wq[sx]
                )
            }
            _ => {
                let q = sum(qt);
                spread!(|sx: usize, i: usize| q[i] * w2[sx])
            }
        }
    }
}

/// The gather sums of [`GATHER_CHUNKS`] chunks starting at `at[c]`: `Σ c · slab[at + offset
/// ..]` over the taps `(offset, c)` in their order, one accumulator per chunk. One pass over
/// the taps serves all the chunks.
///
/// # Safety
/// `at[c] + offset + S::W <= slab.len()` for every tap and chunk, and if `WHOLE`,
/// `at[c] = at[0] + c · S::W`.
#[inline(always)]
unsafe fn gather_group<S: Chunk, const WHOLE: bool>(
    slab: &[f64],
    taps: &[(usize, f64)],
    at: [usize; GATHER_CHUNKS],
) -> [S; GATHER_CHUNKS] {
    let mut acc = [S::from_f64(0.0); GATHER_CHUNKS];
    for &(o, w) in taps {
        let w = S::from_f64(w);
        // WHOLE: chunk i is W · i after chunk 0, which the addressing can fold in.
        // SAFETY: o < slab.len() (guaranteed by the caller).
        let first = unsafe { slab.as_ptr().add(o) };
        for (i, a) in acc.iter_mut().enumerate() {
            let v = if WHOLE {
                // SAFETY: guaranteed by the caller (at[i] = at[0] + W · i).
                unsafe {
                    S::load(std::slice::from_raw_parts(
                        first.add(at[0] + i * S::W),
                        S::W,
                    ))
                }
            } else {
                // SAFETY: guaranteed by the caller.
                unsafe { load_unchecked::<S>(slab, at[i] + o) }
            };
            *a = v.mul_add(w, *a);
        }
    }
    acc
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
            param_defaults: &[],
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
                .map(|d| (d.input, Stencil::d1(info.order, d.axis, dx).unwrap()))
                .chain(
                    (info.d2.iter())
                        .map(|d| (d.input, Stencil::d2(info.order, d.a, d.b, dx).unwrap())),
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
            let g = info.order.ghost();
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
        let weight = 0.7;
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
            squares_and_gradient_in_blocks::<Mix<SIXTH>>(&boxes, 0.3, &[], &[weight], split)
                .unwrap()
        };
        let (sq, grad) = fused(split(1, None));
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
