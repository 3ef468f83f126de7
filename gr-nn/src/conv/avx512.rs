//! The AVX-512 kernels: register-blocked tiles that accumulate the whole `k³·C` contraction
//! in registers (the taps are offsets into the padded source, so there is no im2col copy
//! and no round trip of the output through memory per tap).
//!
//! - [`shift_tile`]: an `8 × 24` tile `acc[r, j] = Σ_s Σ_c A[s, c, r] · src[c·src_row +
//!   off_s + j]` (8 output rows, 24 consecutive flat points), `A` packed by [`pack_taps`].
//!   The forward and the input gradient, each output row `(x, y)` tiled separately so that
//!   the cropped flat points between rows are skipped.
//! - [`wgrad_tile`]: a `12 × 16` tile `acc[j, o] += Σ_rows Σ_z src[col_j + row + z] ·
//!   g[(row_g + z)·gs + o]` (12 columns `(c, tap)` of the weight gradient, 16 output
//!   channels of a channels-last copy of the output gradient). The workers own disjoint
//!   columns, so there are no per-worker copies to reduce.
//!
//! They run only with an [`Avx512`], which only a CPU with AVX-512F (checked at run time)
//! gives; the kernels are compiled on every x86_64 build.

use std::arch::x86_64::{
    __m512d, _mm512_fmadd_pd, _mm512_loadu_pd, _mm512_set1_pd, _mm512_setzero_pd, _mm512_storeu_pd,
    _mm_prefetch, _MM_HINT_T0,
};

use ndarray::{s, ArrayViewMut4};
use rayon::prelude::*;

use super::geom::{Block, Geom, Shift, Taps};

/// Output rows of a [`shift_tile`].
const MR: usize = 8;
/// Flat points of a [`shift_tile`] (three vectors of 8); the tiles read up to `NQ - 1`
/// points past the last one they keep.
pub(super) const NQ: usize = 24;
/// How many channels ahead [`shift_tile`] prefetches its rows of `src`.
const PF: usize = 4;
/// Weight-gradient columns of a [`wgrad_tile`].
const WC: usize = 12;
/// Output channels of a [`wgrad_tile`] (two vectors of 8).
const WO: usize = 16;
/// Groups of weight-gradient tiles, one per worker.
const WEIGHT_GRAD_GROUPS: usize = 12;

/// Proof that the CPU running this has AVX-512F: made only by [`Avx512::detect`].
#[derive(Clone, Copy, Debug)]
pub(super) struct Avx512(());

impl Avx512 {
    /// The proof, where the CPU has AVX-512F.
    pub(super) fn detect() -> Option<Self> {
        std::arch::is_x86_feature_detected!("avx512f").then_some(Avx512(()))
    }
}

/// The shift-GEMM `p` into `blocks` by [`shift_tile`]s, the blocks in parallel.
pub(super) fn shift(cpu: Avx512, p: &Shift<'_>, blocks: Vec<Block<'_>>) {
    let a = pack_taps(&p.taps, p.m, p.kdim, p.offsets.len());
    blocks.into_par_iter().for_each(|(bi, planes, dst)| {
        shift_block(cpu, &a, p, &p.src[bi * p.per_box..], planes.start, dst);
    });
}

/// The taps `A_s[m, c]` packed for [`shift_tile`]: panel `t` of `MR` rows holds `A[s, c, r]
/// = A_s[t·MR + r, c]` (zero for rows past `m`) at `((t·k3 + s)·kdim + c)·MR + r`.
fn pack_taps(taps: &Taps<'_>, m: usize, kdim: usize, k3: usize) -> Vec<f64> {
    let panels = m.div_ceil(MR);
    let mut a = vec![0.0; panels * k3 * kdim * MR];
    for (i, v) in a.iter_mut().enumerate() {
        let r = i % MR;
        let c = i / MR % kdim;
        let s = i / (MR * kdim) % k3;
        let o = i / (MR * kdim * k3) * MR + r;
        if o < m {
            let tap = if taps.flip { k3 - 1 - s } else { s };
            *v = taps.w[o * taps.rs + c * taps.cs + tap];
        }
    }
    a
}

/// One block of the shift-GEMM `p` by [`shift_tile`]s: the output planes from `x0` of one
/// box, whose source starts at `src` and runs on to the end of the padded source, into
/// `dst` (m, planes, Y, Z); `a` is the taps packed by [`pack_taps`]. Each output row
/// `(x, y)` is cut into tiles of `NQ` points along z, so the cropped flat points between
/// rows cost nothing past the rounding of `nz` up to `NQ`.
fn shift_block(
    _cpu: Avx512,
    a: &[f64],
    p: &Shift<'_>,
    src: &[f64],
    x0: usize,
    mut dst: ArrayViewMut4<'_, f64>,
) {
    let (m, kdim, (sx, sy)) = (p.m, p.kdim, p.strides);
    let (nplanes, ny, nz) = (dst.shape()[1], dst.shape()[2], dst.shape()[3]);
    let panel = p.offsets.len() * kdim * MR;
    assert_eq!(a.len(), m.div_ceil(MR) * panel);
    assert!(p.bias.is_none_or(|b| b.len() >= m));
    let mut tile = [0.0; MR * NQ];
    for i in 0..nplanes {
        for y in 0..ny {
            for z0 in (0..nz).step_by(NQ) {
                let q = p.base + (x0 + i) * sx + y * sy + z0;
                let w = NQ.min(nz - z0);
                let mut drow = dst.slice_mut(s![.., i, y, z0..z0 + w]);
                let src_q = &src[q..];
                for (t, ap) in a.chunks_exact(panel).enumerate() {
                    // SAFETY: `_cpu` proves the CPU has AVX-512F; `shift_tile` checks its
                    // bounds.
                    unsafe {
                        shift_tile(ap, kdim, p.offsets, src_q, p.src_row, &mut tile);
                    }
                    for (r, vals) in tile.chunks_exact(NQ).enumerate() {
                        let o = t * MR + r;
                        if o >= m {
                            break;
                        }
                        let b = p.bias.map_or(0.0, |b| b[o]);
                        drow.row_mut(o)
                            .iter_mut()
                            .zip(vals)
                            .for_each(|(d, &v)| *d = v + b);
                    }
                }
            }
        }
    }
}

/// The gradient of `Σ gout · out` with respect to the weight, in weight layout, from the
/// output gradient `gout` (batch, out, x, y, z) and the input `x` by [`wgrad_tile`]s:
/// `gout` is copied channels-last, and the columns `(c, tap)` of the weight gradient are
/// split over the workers (each owns its columns, so there is nothing to reduce), each
/// running over every box and x-plane (the same bits for any number of threads).
pub(super) fn weight_grad(_cpu: Avx512, g: &Geom, gout: &[f64], x: &[f64]) -> Vec<f64> {
    let (plen, sx, sy) = (g.plen(), g.sx(), g.np[2]);
    let (k3, cin, cout, no) = (g.k3(), g.cin, g.cout, g.no);
    let inpad = g.padded_input(x);
    let offsets = g.offsets();
    let nq = no[0] * no[1] * no[2];
    let op = cout.div_ceil(WO) * WO;
    let mut gc = vec![0.0; g.batch * nq * op];
    gc.par_chunks_exact_mut(nq * op)
        .zip(gout.par_chunks_exact(cout * nq))
        .for_each(|(dst, src)| {
            for (o, row) in src.chunks_exact(nq).enumerate() {
                for (d, &v) in dst[o..].iter_mut().step_by(op).zip(row) {
                    *d = v;
                }
            }
        });
    let ncols = cin * k3;
    let ntiles = ncols.div_ceil(WC);
    let per_group = ntiles.div_ceil(WEIGHT_GRAD_GROUPS);
    let tile_len = (op / WO) * WC * WO;
    let rows_of = |xp: usize| -> Vec<(usize, usize)> {
        (0..no[1])
            .map(|y| (xp * sx + y * sy, (xp * no[1] + y) * no[2]))
            .collect()
    };
    let groups: Vec<(usize, Vec<f64>)> = (0..ntiles)
        .step_by(per_group)
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|t0| {
            let t1 = (t0 + per_group).min(ntiles);
            let mut acc = vec![0.0; (t1 - t0) * tile_len];
            for bi in 0..g.batch {
                for xp in 0..no[0] {
                    let rows = rows_of(xp);
                    for (t, acc_t) in (t0..t1).zip(acc.chunks_exact_mut(tile_len)) {
                        let cols: [usize; WC] = std::array::from_fn(|j| {
                            let col = (t * WC + j).min(ncols - 1);
                            (bi * cin + col / k3) * plen + offsets[col % k3]
                        });
                        for (ot, acc_o) in acc_t.chunks_exact_mut(WC * WO).enumerate() {
                            let acc_o: &mut [f64; WC * WO] = acc_o
                                .try_into()
                                .unwrap_or_else(|_| unreachable!("tile length"));
                            // SAFETY: `_cpu` proves the CPU has AVX-512F; `wgrad_tile` checks
                            // its bounds.
                            unsafe {
                                wgrad_tile(
                                    &inpad,
                                    &cols,
                                    &gc[bi * nq * op + ot * WO..],
                                    op,
                                    &rows,
                                    no[2],
                                    acc_o,
                                );
                            }
                        }
                    }
                }
            }
            (t0, acc)
        })
        .collect();
    let mut gw = vec![0.0; cout * ncols];
    for (t0, acc) in groups {
        for (ti, acc_t) in acc.chunks_exact(tile_len).enumerate() {
            for (ot, acc_o) in acc_t.chunks_exact(WC * WO).enumerate() {
                for j in 0..WC {
                    let col = (t0 + ti) * WC + j;
                    if col >= ncols {
                        break;
                    }
                    for oi in 0..WO {
                        let o = ot * WO + oi;
                        if o < cout {
                            gw[o * ncols + col] = acc_o[j * WO + oi];
                        }
                    }
                }
            }
        }
    }
    gw
}

/// One `MR × NQ` tile of a shift-GEMM, written to `out` (row `r`, point `j` at `r·NQ + j`):
/// `out[r, j] = Σ_s Σ_c a[(s·kdim + c)·MR + r] · src[c·src_row + offsets[s] + j]`.
///
/// # Panics
/// If `a` does not hold `offsets.len()·kdim·MR` values or a point read lies past `src`.
///
/// # Safety
/// The CPU has AVX-512F (an [`Avx512`] proves it).
#[target_feature(enable = "avx512f")]
unsafe fn shift_tile(
    a: &[f64],
    kdim: usize,
    offsets: &[usize],
    src: &[f64],
    src_row: usize,
    out: &mut [f64; MR * NQ],
) {
    let max_off = offsets.iter().copied().max().unwrap_or(0);
    assert!(kdim >= 1 && a.len() == offsets.len() * kdim * MR);
    assert!((kdim - 1) * src_row + max_off + NQ <= src.len());
    let mut acc: [[__m512d; 3]; MR] = [[_mm512_setzero_pd(); 3]; MR];
    let mut ap = a.as_ptr();
    for &off in offsets {
        let mut bp = src.as_ptr().wrapping_add(off);
        for _ in 0..kdim {
            // The rows of `src` are far apart: fetch the one `PF` channels on, which the
            // hardware prefetcher cannot guess (a prefetch never faults, whatever the
            // address).
            let pf = bp.wrapping_add(PF * src_row).cast::<i8>();
            _mm_prefetch::<_MM_HINT_T0>(pf);
            _mm_prefetch::<_MM_HINT_T0>(pf.wrapping_add(64));
            _mm_prefetch::<_MM_HINT_T0>(pf.wrapping_add(128));
            _mm_prefetch::<_MM_HINT_T0>(pf.wrapping_add(191));
            // SAFETY: `bp` is `src[c·src_row + off]` for a channel `c < kdim`, and `c·src_row
            // + off + NQ ≤ src.len()` by the assertion.
            let b = unsafe {
                [
                    _mm512_loadu_pd(bp),
                    _mm512_loadu_pd(bp.add(8)),
                    _mm512_loadu_pd(bp.add(16)),
                ]
            };
            for (r, row) in acc.iter_mut().enumerate() {
                // SAFETY: `ap` is `a[(s·kdim + c)·MR]` for a tap `s` and channel `c < kdim`,
                // and `a` holds `offsets.len()·kdim·MR` values by the assertion.
                let av = _mm512_set1_pd(unsafe { *ap.add(r) });
                for (v, bv) in row.iter_mut().zip(&b) {
                    *v = _mm512_fmadd_pd(av, *bv, *v);
                }
            }
            ap = ap.wrapping_add(MR);
            bp = bp.wrapping_add(src_row);
        }
    }
    for (r, row) in acc.iter().enumerate() {
        for (v, x) in row.iter().enumerate() {
            // SAFETY: `r·NQ + v·8 + 8 ≤ MR·NQ`, the length of `out`.
            unsafe { _mm512_storeu_pd(out.as_mut_ptr().add(r * NQ + v * 8), *x) };
        }
    }
}

/// Adds to `acc` (column `j`, channel `o` at `j·WO + o`) the products `src[cols[j] + row +
/// z] · g[(grow + z)·gs + o]` over the `(row, grow)` pairs of `rows`, `z < nz` and `o < WO`.
///
/// # Panics
/// If a point read lies past `src` or `g`.
///
/// # Safety
/// The CPU has AVX-512F (an [`Avx512`] proves it).
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f")]
unsafe fn wgrad_tile(
    src: &[f64],
    cols: &[usize; WC],
    g: &[f64],
    gs: usize,
    rows: &[(usize, usize)],
    nz: usize,
    acc: &mut [f64; WC * WO],
) {
    let (max_row, max_grow) = rows
        .iter()
        .fold((0, 0), |(r, gr), &(row, grow)| (r.max(row), gr.max(grow)));
    assert!(cols.iter().all(|&c| c + max_row + nz <= src.len()));
    assert!(nz == 0 || (max_grow + nz - 1) * gs + WO <= g.len());
    let mut v: [[__m512d; 2]; WC] = [[_mm512_setzero_pd(); 2]; WC];
    for (j, x) in v.iter_mut().enumerate() {
        // SAFETY: `j·WO + 16 ≤ WC·WO`, the length of `acc`.
        unsafe {
            x[0] = _mm512_loadu_pd(acc.as_ptr().add(j * WO));
            x[1] = _mm512_loadu_pd(acc.as_ptr().add(j * WO + 8));
        }
    }
    let p: [*const f64; WC] = cols.map(|c| src.as_ptr().wrapping_add(c));
    for &(row, grow) in rows {
        let mut gp = g.as_ptr().wrapping_add(grow * gs);
        for z in 0..nz {
            // SAFETY: `gp` is `g[(grow + z)·gs]`, and `(grow + z)·gs + 16 ≤ g.len()` by the
            // assertion.
            let (g0, g1) = unsafe { (_mm512_loadu_pd(gp), _mm512_loadu_pd(gp.add(8))) };
            for (x, pj) in v.iter_mut().zip(&p) {
                // SAFETY: `pj` is `src[cols[j]]`, and `cols[j] + row + z < src.len()` by the
                // assertion.
                let s = _mm512_set1_pd(unsafe { *pj.add(row + z) });
                x[0] = _mm512_fmadd_pd(s, g0, x[0]);
                x[1] = _mm512_fmadd_pd(s, g1, x[1]);
            }
            gp = gp.wrapping_add(gs);
        }
    }
    for (j, x) in v.iter().enumerate() {
        // SAFETY: `j·WO + 16 ≤ WC·WO`, the length of `acc`.
        unsafe {
            _mm512_storeu_pd(acc.as_mut_ptr().add(j * WO), x[0]);
            _mm512_storeu_pd(acc.as_mut_ptr().add(j * WO + 8), x[1]);
        }
    }
}
