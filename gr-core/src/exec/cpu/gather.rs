//! The adjoint's gather: the slab of slot cotangents (or its ring of rows) and its tables
//! ([`Gather`]), and the transposed stencils in gather form that a task's passes run over it
//! ([`Task::gather_pass`], [`Group`]).

use crate::lanes::MAX_LANES;

use super::adjoint::Task;
use super::chunk::{chunk, load_unchecked, Chunk};
use super::plan::{AlongX, GatherTap, Plan, MAX_SHIFTS};

/// Values starting at a multiple of 64 bytes (a cache line, and the alignment of one AVX-512
/// vector), initially zero.
pub(super) struct AlignedZeros(Vec<CacheLine>);

/// One cache line of values.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct CacheLine([f64; 8]);

impl AlignedZeros {
    /// `len` zeros (rounded up to a whole cache line).
    pub(super) fn new(len: usize) -> Self {
        AlignedZeros(vec![CacheLine([0.0; 8]); len.div_ceil(8)])
    }

    /// The values.
    pub(super) fn values_mut(&mut self) -> &mut [f64] {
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
pub(super) struct Gather {
    /// Gridpoint rows per pass, `G`.
    pub(super) pass_rows: usize,
    /// Rows of the ring.
    pub(super) ring_rows: usize,
    /// Positions `0..2g` are stored again after the ring (the task takes several passes).
    mirror: bool,
    /// Values per slot: `2g` zeros and the rows (the ring's and the mirrored ones), rounded up
    /// to a multiple of [`MAX_LANES`].
    pub(super) seg: usize,
    /// The gather taps of every variable and gridpoint row `y`: entry `var · N + y` holds
    /// ranges of [`Gather::taps`], `(offset, weight)` each, of the taps of the slots reading
    /// `var` whose source row `y − sy` is interior: the [`AlongX::Centre`], [`AlongX::D1`] and
    /// [`AlongX::D2`] ones, then the [`AlongX::Shift`] ones of each shift `sx` (empty for
    /// `sx = g`, and for all but the one-sided and dissipation stencils along x). Each list
    /// of a variable is ordered by `sy`, so the ranges of rows `ya < yb` span those of the
    /// rows between them. Interior plane `qx` sums `Σ c · slab[f + offset]` over each range
    /// into `C`, `P`, `Q` and `X_sx`, and adds `C` to gridpoint `(qx + g, y, z)` and
    /// `w₁(ox) · P + w₂(ox) · Q + X_sx` to gridpoint `(qx + sx, y, z)` for `sx = ox + g ≠ g`.
    rows: Vec<[std::ops::Range<usize>; KINDS]>,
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

/// The tap lists of [`Gather::rows`]: [`AlongX::Centre`], [`AlongX::D1`], [`AlongX::D2`],
/// and [`AlongX::Shift`] of each shift.
const KINDS: usize = 3 + MAX_SHIFTS;

/// Chunks of [`Chunk::W`] points that the gather sums at once, one accumulator each.
const GATHER_CHUNKS: usize = 8;

impl Gather {
    /// The tables for tasks of `task_rows` gridpoint rows, `pass_rows` rows per pass (`None`:
    /// all of them if the slab takes at most [`ONE_PASS_BYTES`], else [`PASS_ROWS`]).
    pub(super) fn new(plan: &Plan, task_rows: usize, pass_rows: Option<usize>) -> Self {
        let (n, g, ni) = (plan.n, plan.g, plan.ni);
        let seg_of = |rows: usize| (2 * g + rows * n).next_multiple_of(MAX_LANES);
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
        let kinds: [AlongX; KINDS] = std::array::from_fn(|k| match k {
            0 => AlongX::Centre,
            1 => AlongX::D1,
            2 => AlongX::D2,
            k => AlongX::Shift(k - 3),
        });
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
    pub(super) fn slab_len(&self, plan: &Plan) -> usize {
        plan.slots.len() * self.seg
    }

    /// Offsets in a slot's part of the slab of ring position `pos`, and of its mirror if it
    /// has one.
    pub(super) fn at(&self, plan: &Plan, pos: usize) -> (usize, Option<usize>) {
        let at = |pos: usize| 2 * plan.g + pos * plan.n;
        let mirrored = self.mirror && pos < 2 * plan.g;
        (at(pos), mirrored.then(|| at(pos + self.ring_rows)))
    }
}

impl Task<'_> {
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
    /// If `slab` does not have the size [`AdjointRun`](super::adjoint::AdjointRun) gives it,
    /// or the pass has fewer than `S::W` points (internal errors).
    // Inlined into the caller's `Chunk::enter`, so that its lanes run on the path's
    // instructions (a function of its own would call every intrinsic).
    #[inline(always)]
    pub(super) fn gather_pass<S: Chunk>(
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
        // Loops, not `array::map` (see `Group::run`).
        let mut profiles = [[S::from_f64(0.0); MAX_SHIFTS]; 2];
        for (p, w) in profiles.iter_mut().zip(&plan.x_profiles) {
            for (p, &w) in p.iter_mut().zip(w) {
                *p = S::from_f64(w);
            }
        }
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
                let (ra, rb) = (&gt.rows[var * n + ya], &gt.rows[var * n + yb]);
                let taps = |k: usize| &gt.taps[ra[k].start..rb[k].end];
                let group = Group {
                    taps: [taps(0), taps(1), taps(2)],
                    shifted: std::array::from_fn(|sx| taps(3 + sx)),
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
    /// The `X_sx` taps of the rows the group spans, by shift `sx`.
    shifted: [&'a [(usize, f64)]; MAX_SHIFTS],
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
    /// `qx + 2g` (its first values; lanes an earlier chunk stored get the same values),
    /// then adds `X_sx` to plane `qx + sx`.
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
        debug_assert!(
            (0..GATHER_CHUNKS).all(|i| 2 * g * self.plane + start(i) + S::W <= dst.len()),
            "gather chunk outside the gradient rows"
        );
        // SAFETY (every load from the slab and from or to `dst`): guaranteed by the caller
        // (the slab's bounds are checked again in `gather_group` and `load_unchecked`, and
        // those of `dst` just above, in debug builds).
        let sum = |taps: &[(usize, f64)]| unsafe { gather_group::<S, WHOLE>(slab, taps, at) };
        let add = |dst: &mut [f64], sx: usize, i: usize, v: S| {
            let f = sx * self.plane + start(i);
            // SAFETY: f + W <= dst.len() (guaranteed by the caller, sx <= 2g).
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
                add(dst, g, i, v);
            }
        }
        let p = sum(pt);
        macro_rules! spread {
            ($q:expr) => {{
                let q = $q;
                for sx in (0..2 * g).filter(|&sx| sx != g) {
                    let w = w1[sx];
                    for (i, &p) in p.iter().enumerate() {
                        add(dst, sx, i, p.mul_add(w, q(sx, i)));
                    }
                }
                let (sx, w) = (2 * g, w1[2 * g]);
                for (i, &p) in p.iter().enumerate() {
                    let f = sx * self.plane + start(i);
                    // SAFETY: f + W <= dst.len() (guaranteed by the caller).
                    p.mul_add(w, q(sx, i))
                        .store(unsafe { dst.get_unchecked_mut(f..f + S::W) });
                }
            }};
        }
        match *qt {
            [] => spread!(|_, _| S::from_f64(0.0)),
            [(o, c)] => {
                // A loop, not `array::map`: its closure would be a function of its own,
                // without the path's instructions.
                let mut wq = *w2;
                for w in &mut wq {
                    *w *= S::from_f64(c);
                }
                // SAFETY: at[i] + o + W <= slab.len() (guaranteed by the caller).
                spread!(
                    |sx: usize, i: usize| unsafe { load_unchecked::<S>(slab, at[i] + o) } * wq[sx]
                )
            }
            _ => {
                let q = sum(qt);
                spread!(|sx: usize, i: usize| q[i] * w2[sx])
            }
        }
        // After the spread, which stored plane `qx + 2g`.
        for (sx, taps) in self.shifted.iter().enumerate() {
            if !taps.is_empty() {
                for (i, v) in sum(taps).into_iter().enumerate() {
                    add(dst, sx, i, v);
                }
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
    debug_assert!(
        taps.iter()
            .all(|&(o, _)| at.iter().all(|&a| a + o + S::W <= slab.len())),
        "gather tap outside the slab"
    );
    debug_assert!(
        !WHOLE || (0..GATHER_CHUNKS).all(|i| at[i] == at[0] + i * S::W),
        "whole chunks not consecutive"
    );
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
