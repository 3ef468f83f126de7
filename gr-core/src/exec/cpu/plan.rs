//! The plan of a kernel on a set of boxes: the checked shapes, the derivative slots and their
//! stencils (folded for the forward evaluation, factored along x for the adjoint's gather),
//! and the per-task buffers of the pointwise calls.

use crate::boxes::Boxes;
use crate::error::{GrError, Result};
use crate::kernel::{check_boxes, check_call, D1Kind, PointKernel, StencilOrder};
use crate::lanes::OnLanes;
use crate::simd::Simd;
use crate::stencil::{Folded, Stencil};

use super::chunk::{load_unchecked, Chunk};

/// Shifts `ox + g` of the widest stencils (sixth order, `g = 3`).
pub(super) const MAX_SHIFTS: usize = 7;

/// The shape of a derivative slot, with the strides in a box's data of its axes.
#[derive(Clone, Copy)]
enum SlotKind {
    /// First derivative along the axis of stride `s`.
    D1(usize),
    /// Pure second derivative along the axis of stride `s`.
    Pure(usize),
    /// Mixed second derivative: the first derivative along both axes.
    Mixed(usize, usize),
    /// Any other 1-D stencil along the axis of stride `stride` (one-sided, dissipation): its
    /// first `len` taps `(k, w)`, the weight `w` of offset `k − 3`; `fused` sums them by FMA,
    /// else each product is rounded before it is added.
    Line {
        stride: usize,
        taps: [(usize, f64); MAX_SHIFTS],
        len: usize,
        fused: bool,
    },
}

/// The x-profile of a [`GatherTap`]: which weights along x multiply it.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum AlongX {
    /// None: a tap at x-offset 0 (its weight is complete).
    Centre,
    /// The first-derivative weights `w₁(ox)`, ox ≠ 0 (slots `d_x` and `d_x d_b`).
    D1,
    /// The pure second-derivative weights `w₂(ox)`, ox ≠ 0 (slots `d_x d_x`).
    D2,
    /// None: a tap at x-offset `ox = sx − g ≠ 0` of a stencil that does not factor along x
    /// (the one-sided and dissipation stencils along x), with its weight complete.
    Shift(usize),
}

/// A factor of a slot's stencil in the adjoint's gather: the taps of slot `slot` at in-plane
/// offset `(oy, oz)` (stored shifted, `yz = (oy + g, oz + g)`) are `weight` (scale included)
/// for [`AlongX::Centre`], or `w(ox) · weight` at every `ox ≠ 0` for the profile `w`. Every
/// stencil of [`Stencil`] factors so: `d_x`, `d_x d_x` and `d_x d_b` are 1-D along x times
/// one (`d_x d_b`: a `d_b`) along y or z, and every other tap is at `ox = 0`.
#[derive(Clone, Copy, Debug)]
pub(super) struct GatherTap {
    pub(super) slot: usize,
    pub(super) along_x: AlongX,
    pub(super) yz: [usize; 2],
    pub(super) weight: f64,
}

/// One derivative the kernel reads (d1 slots first, then d2 slots).
pub(super) struct Slot {
    /// `1/dx` or `1/dx²`.
    scale: f64,
    /// Its shape, for the folded forward evaluation.
    kind: SlotKind,
    /// Offset in a box's data of the slot's input at interior point (0, 0, 0).
    base: usize,
}

/// Everything the executor precomputes for one kernel on one set of boxes.
pub(super) struct Plan {
    /// Stencil order.
    pub(super) order: StencilOrder,
    /// Points per box edge.
    pub(super) n: usize,
    /// Ghost width.
    pub(super) g: usize,
    /// Interior points per edge, `n - 2g`.
    pub(super) ni: usize,
    /// Variables per box.
    pub(super) nv: usize,
    /// Kernel outputs.
    pub(super) n_out: usize,
    /// `n_out` zeros: the output weights of an adjoint with given cotangents.
    pub(super) zero_weights: Vec<f64>,
    /// First-derivative slots (the first `n_d1` of `slots`).
    pub(super) n_d1: usize,
    /// Offset in a box's data of input `i` at interior point (0, 0, 0).
    pub(super) u_base: Vec<usize>,
    /// Offset in a box's data of input `i`'s variable: `var · N³`.
    pub(super) u_var: Vec<usize>,
    /// The largest of `u_var`.
    pub(super) u_var_max: usize,
    /// All derivative slots, d1 then d2.
    pub(super) slots: Vec<Slot>,
    /// Per variable, the transposed stencils of every slot reading it, factored along x
    /// ([`GatherTap`]), slots in order. The adjoint's gather tables are built from these.
    pub(super) var_taps: Vec<Vec<GatherTap>>,
    /// The profiles of [`AlongX::D1`] and [`AlongX::D2`]: the dimensionless weights of the
    /// 1-D stencils along x, by shift `ox + g` (zero beyond `2g`).
    pub(super) x_profiles: [[f64; MAX_SHIFTS]; 2],
    /// The largest offset (from interior point (0, 0, 0)) of any value the stencils or `u`
    /// read.
    pub(super) max_offset: usize,
    /// The SIMD path the call runs on.
    pub(super) simd: Simd,
}

fn kernel_meta_error<K: PointKernel>(why: String) -> GrError {
    GrError::InvalidParameter {
        name: format!("metadata of kernel {}", K::INFO.name),
        why,
    }
}

impl Plan {
    pub(super) fn new<K: PointKernel>(boxes: &Boxes, dx: f64, params: &[f64]) -> Result<Self> {
        let info = &K::INFO;
        let simd = Simd::current()?;
        check_call::<K>(dx, params)?;
        let input_var = check_boxes(info, boxes)?;
        let (n, nv) = (boxes.n(), boxes.vars.len());
        let g = info.ghost();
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
            let st = Stencil::of_d1(info.order, d, dx).map_err(meta)?;
            let (kind, x) = if d.kind == D1Kind::Centred {
                let x = (d.axis == 0).then_some((AlongX::D1, None));
                (SlotKind::D1(stride(d.axis)), x)
            } else {
                let mut taps = [(0, 0.0); MAX_SHIFTS];
                for (t, &(o, c)) in taps.iter_mut().zip(st.taps()) {
                    *t = ((o[d.axis.min(2)] + 3) as usize, c);
                }
                let line = SlotKind::Line {
                    stride: stride(d.axis),
                    taps,
                    len: st.taps().len().min(MAX_SHIFTS),
                    // The dissipation as GRTeclyn sums it (see `eval_slots`).
                    fused: d.kind != D1Kind::Dissipation,
                };
                (line, None)
            };
            stencils.push((check_input(d.input)?, st, kind, x));
        }
        for d in info.d2 {
            let st = Stencil::of_d2(info.order, d, dx).map_err(meta)?;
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
                // The taps off the plane x = 0 of a stencil that factors along x are in its
                // profile (below).
                let along_x = match (o[0], x) {
                    (0, _) => AlongX::Centre,
                    (_, None) => AlongX::Shift(sh[0]),
                    (_, Some(_)) => continue,
                };
                var_taps[var].push(GatherTap {
                    slot: s,
                    along_x,
                    yz: [sh[1], sh[2]],
                    weight: w * st.scale(),
                });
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
            simd,
        })
    }

    /// Runs `f` on the lanes of the plan's SIMD path, or one point at a time in `f64` if a row
    /// has fewer interior points than a vector has lanes.
    pub(super) fn dispatch<F: OnLanes>(&self, f: F) -> F::Output {
        if self.ni >= self.simd.path().lanes() {
            self.simd.run(f)
        } else {
            f.run::<f64>()
        }
    }

    /// Loads `u` and evaluates every derivative slot at interior point offset `pi`
    /// (`x·N² + y·N + z` in interior coordinates) of the box data `db`.
    ///
    /// # Panics
    /// If a tap would read past the end of `db` (an internal error: `db` is one box and `pi`
    /// an interior point).
    #[inline(always)]
    pub(super) fn eval_point<S: Chunk>(&self, db: &[f64], pi: usize, u: &mut [S], der: &mut [S]) {
        // One check per chunk instead of one per tap: every offset is <= `max_offset`.
        assert!(
            pi + self.max_offset + S::W <= db.len(),
            "stencil tap outside the box"
        );
        for (u, &b) in u.iter_mut().zip(&self.u_base) {
            // SAFETY: b <= max_offset, checked above.
            *u = unsafe { load_unchecked(db, b + pi) };
        }
        match self.order.ghost() {
            2 => self.eval_slots::<S, 2>(db, pi, der),
            _ => self.eval_slots::<S, 3>(db, pi, der),
        }
    }

    /// Every derivative slot at interior point offset `pi`, in the folded form of the
    /// centred stencils ([`Folded`], `P` the order's ghost width: antisymmetric pairs for
    /// first derivatives, symmetric pairs for pure second derivatives, the first derivative
    /// twice for mixed ones), the other 1-D stencils tap by tap.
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
                    // Differences from the centre (exact for nearby values) instead of the
                    // centre tap: the weights sum to 0, and a field near 1 (χ, h_ii, α)
                    // with a small variation then loses no digits to the cancellation of
                    // terms ~ 1/dx², which otherwise is a rounding error of the state's own
                    // size, the same at every step of a nearly static state (it drove the
                    // zero mode of Θ in the robust-stability test).
                    let centre = ld(c);
                    let mut acc = S::from_f64(0.0);
                    for k in 0..P {
                        let o = (k + 1) * s;
                        acc = ((ld(c + o) - centre) + (ld(c - o) - centre))
                            .mul_add(S::from_f64(w.d2[k]), acc);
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
                SlotKind::Line {
                    stride,
                    ref taps,
                    len,
                    fused,
                } => {
                    // Offsets −3..=3 (the plan's ghost width is 3 for these stencils). The
                    // dissipation is summed as GRTeclyn writes it: each product rounded, from
                    // the left (no FMA), so that a right-hand side that is dissipation alone
                    // (BSSN's Θ, a sum that cancels to 1e-5 of its terms) agrees with
                    // GRTeclyn's to the rounding of its own size.
                    let mut acc = S::from_f64(0.0);
                    for &(k, w) in &taps[..len] {
                        let x = ld(c + k * stride - 3 * stride);
                        acc = if fused {
                            x.mul_add(S::from_f64(w), acc)
                        } else {
                            acc + x * S::from_f64(w)
                        };
                    }
                    acc
                }
            };
            *d = v * S::from_f64(slot.scale);
        }
    }
}

/// Per-task buffers of the pointwise calls.
pub(super) struct Buffers<S> {
    pub(super) u: Vec<S>,
    pub(super) der: Vec<S>,
    pub(super) out: Vec<S>,
    /// Per output, the squares of a row summed lane by lane.
    pub(super) out_sq: Vec<S>,
    pub(super) out_bar: Vec<S>,
    pub(super) u_bar: Vec<S>,
    pub(super) der_bar: Vec<S>,
}

impl<S: Chunk> Buffers<S> {
    pub(super) fn new(plan: &Plan) -> Self {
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
