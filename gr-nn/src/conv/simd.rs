//! The register-blocked kernels of the SIMD backends, written once for any vector width:
//! tiles that accumulate the whole `k³·C` contraction in registers (the taps are offsets
//! into the padded source, so there is no im2col copy and no round trip of the output
//! through memory per tap), and the drivers that pack the taps, cut the work into tiles and
//! run them in parallel.
//!
//! - [`shift_tile`]: an `MR × NQ` tile `acc[r, j] = Σ_s Σ_c A[s, c, r] · src[c·src_row +
//!   off_s + j]` (`MR` output rows, `NQ` consecutive flat points, `NQ / LANES` vectors per
//!   row), `A` packed by [`pack_taps`]. The forward and the input gradient, each output row
//!   `(x, y)` tiled separately so that the cropped flat points between rows are skipped.
//! - [`wgrad_tile`]: a `WC × WO` tile `acc[j, o] += Σ_rows Σ_z src[col_j + row + z] ·
//!   g[(row_g + z)·gs + o]` (`WC` columns `(c, tap)` of the weight gradient, `WO` output
//!   channels of a channels-last copy of the output gradient). The workers own disjoint
//!   columns, so there are no per-worker copies to reduce.
//!
//! An instruction set is a [`Simd`] (its vector type and the few operations the tiles use)
//! and a [`Tiles`] (its tile shapes and the tiles compiled for it, made by [`tiles!`]). Both
//! are implemented by the ISA's proof type, which only a CPU with that ISA gives, so the
//! vector operations are safe to call and the tiles run with the ISA enabled: the generic
//! tile bodies are `#[inline(always)]`, compiled into each ISA's `#[target_feature]`
//! function, so the kernels do not depend on the target CPU of the build.

use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};

use ndarray::{s, ArrayViewMut4};
use rayon::prelude::*;

use super::geom::{Block, Geom, Shift, Taps};

/// How many channels ahead [`shift_tile`] prefetches its rows of `src`.
const PF: usize = 4;
/// Groups of weight-gradient tiles, one per worker.
const WEIGHT_GRAD_GROUPS: usize = 12;

/// A vector instruction set: the vector of `LANES` f64 and the operations the tiles use.
/// Implemented by the proof that the CPU has the instruction set, so that the register
/// operations are safe; those on memory are unsafe for their pointers only. Every method is
/// meant to be `#[inline(always)]`, so that it is compiled into the `#[target_feature]`
/// function that calls it.
pub(super) trait Simd: Copy + Send + Sync {
    /// A vector of [`Simd::LANES`] f64.
    type V: Copy;
    /// Lanes of [`Simd::V`].
    const LANES: usize;
    /// The vector of zeros.
    fn zero(self) -> Self::V;
    /// The vector with `x` in every lane.
    fn splat(self, x: f64) -> Self::V;
    /// `a · b + c` lane by lane, rounded once.
    fn fmadd(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// The `LANES` values from `p`.
    ///
    /// # Safety
    /// `p .. p + LANES` is readable.
    unsafe fn load(self, p: *const f64) -> Self::V;
    /// Writes `v` to `p .. p + LANES`.
    ///
    /// # Safety
    /// `p .. p + LANES` is writable.
    unsafe fn store(self, p: *mut f64, v: Self::V);
}

/// The tile shapes of an instruction set and its tiles, [`shift_tile`] and [`wgrad_tile`]
/// compiled with it enabled (see [`tiles!`]).
pub(super) trait Tiles: Simd {
    /// Output rows of a shift tile.
    const MR: usize;
    /// Flat points of a shift tile, a multiple of [`Simd::LANES`]; a tile reads up to
    /// `NQ - 1` points past the last one it keeps.
    const NQ: usize;
    /// Weight-gradient columns of a weight-gradient tile.
    const WC: usize;
    /// Output channels of a weight-gradient tile, a multiple of [`Simd::LANES`].
    const WO: usize;
    /// [`shift_tile`] with this tile shape.
    fn shift_tile(self, t: &ShiftTile<'_>, out: &mut [f64]);
    /// [`wgrad_tile`] with this tile shape.
    fn wgrad_tile(self, t: &WgradTile<'_>, acc: &mut [f64]);
}

/// Implements [`Tiles`] for the proof type `$isa` of an instruction set with the tile shapes
/// given: the two tiles as `#[target_feature(enable = $features)]` functions that compile
/// the generic bodies with the instruction set enabled. The proof is what makes calling them
/// sound.
macro_rules! tiles {
    ($isa:ty, $features:literal, MR = $mr:literal, NQ = $nq:literal, WC = $wc:literal,
     WO = $wo:literal) => {
        impl $crate::conv::simd::Tiles for $isa {
            const MR: usize = $mr;
            const NQ: usize = $nq;
            const WC: usize = $wc;
            const WO: usize = $wo;

            fn shift_tile(self, t: &$crate::conv::simd::ShiftTile<'_>, out: &mut [f64]) {
                #[target_feature(enable = $features)]
                fn tile(cpu: $isa, t: &$crate::conv::simd::ShiftTile<'_>, out: &mut [f64]) {
                    $crate::conv::simd::shift_tile::<
                        $isa,
                        $mr,
                        { $nq / <$isa as $crate::conv::simd::Simd>::LANES },
                    >(cpu, t, out);
                }
                // SAFETY: `self` proves that the CPU has the instruction set.
                unsafe { tile(self, t, out) }
            }

            fn wgrad_tile(self, t: &$crate::conv::simd::WgradTile<'_>, acc: &mut [f64]) {
                #[target_feature(enable = $features)]
                fn tile(cpu: $isa, t: &$crate::conv::simd::WgradTile<'_>, acc: &mut [f64]) {
                    $crate::conv::simd::wgrad_tile::<
                        $isa,
                        $wc,
                        { $wo / <$isa as $crate::conv::simd::Simd>::LANES },
                    >(cpu, t, acc);
                }
                // SAFETY: `self` proves that the CPU has the instruction set.
                unsafe { tile(self, t, acc) }
            }
        }
    };
}
pub(super) use tiles;

/// The operands of a [`shift_tile`]: `out[r, j] = Σ_s Σ_c a[(s·kdim + c)·MR + r] ·
/// src[c·src_row + offsets[s] + j]`.
pub(super) struct ShiftTile<'a> {
    /// The taps of one panel of `MR` rows, packed by [`pack_taps`].
    pub(super) a: &'a [f64],
    /// Contracted channels.
    pub(super) kdim: usize,
    /// Flat offset of each tap.
    pub(super) offsets: &'a [usize],
    /// The source from the tile's first point.
    pub(super) src: &'a [f64],
    /// Stride of a channel of `src`.
    pub(super) src_row: usize,
}

/// The operands of a [`wgrad_tile`]: it adds `src[cols[j] + row + z] · g[(grow + z)·gs +
/// o]` over the `(row, grow)` pairs of `rows`, `z < nz` and `o < WO`.
pub(super) struct WgradTile<'a> {
    /// The padded input.
    pub(super) src: &'a [f64],
    /// Where each of the `WC` columns starts in `src`.
    pub(super) cols: &'a [usize],
    /// The channels-last output gradient from the tile's first channel.
    pub(super) g: &'a [f64],
    /// Stride of a point of `g`.
    pub(super) gs: usize,
    /// The output rows: their start in a box of `src` and their first point in `g`.
    pub(super) rows: &'a [(usize, usize)],
    /// Points of a row.
    pub(super) nz: usize,
}

/// One `MR × NQ` tile of a shift-GEMM (`NQ = NV·LANES`), written to `out` (row `r`, point
/// `j` at `r·NQ + j`).
///
/// # Panics
/// If `t.a` does not hold `offsets.len()·kdim·MR` values, a point read lies past `t.src` or
/// `out` is shorter than `MR·NQ`.
#[inline(always)]
pub(super) fn shift_tile<S: Simd, const MR: usize, const NV: usize>(
    cpu: S,
    t: &ShiftTile<'_>,
    out: &mut [f64],
) {
    let (a, kdim, src, src_row) = (t.a, t.kdim, t.src, t.src_row);
    let nq = NV * S::LANES;
    let max_off = t.offsets.iter().copied().max().unwrap_or(0);
    assert!(kdim >= 1 && a.len() == t.offsets.len() * kdim * MR);
    assert!((kdim - 1) * src_row + max_off + nq <= src.len());
    assert!(out.len() >= MR * nq);
    let mut acc = [[cpu.zero(); NV]; MR];
    let mut ap = a.as_ptr();
    for &off in t.offsets {
        let mut bp = src.as_ptr().wrapping_add(off);
        for _ in 0..kdim {
            // The rows of `src` are far apart: fetch the one `PF` channels on, which the
            // hardware prefetcher cannot guess, each cache line of its `nq` points.
            let pf = bp.wrapping_add(PF * src_row);
            let mut l = 0;
            while l < nq {
                prefetch(pf.wrapping_add(l));
                l += 8;
            }
            prefetch(pf.wrapping_add(nq - 1));
            let mut b = [cpu.zero(); NV];
            for (v, bv) in b.iter_mut().enumerate() {
                // SAFETY: `bp` is `src[c·src_row + off]` for a channel `c < kdim`, and
                // `c·src_row + off + nq ≤ src.len()` by the assertion.
                *bv = unsafe { cpu.load(bp.add(v * S::LANES)) };
            }
            for (r, row) in acc.iter_mut().enumerate() {
                // SAFETY: `ap` is `a[(s·kdim + c)·MR]` for a tap `s` and channel `c < kdim`,
                // and `a` holds `offsets.len()·kdim·MR` values by the assertion.
                let av = cpu.splat(unsafe { *ap.add(r) });
                for (x, bv) in row.iter_mut().zip(&b) {
                    *x = cpu.fmadd(av, *bv, *x);
                }
            }
            ap = ap.wrapping_add(MR);
            bp = bp.wrapping_add(src_row);
        }
    }
    for (r, row) in acc.iter().enumerate() {
        for (v, x) in row.iter().enumerate() {
            // SAFETY: `r·nq + (v + 1)·LANES ≤ MR·nq ≤ out.len()` by the assertion.
            unsafe { cpu.store(out.as_mut_ptr().add(r * nq + v * S::LANES), *x) };
        }
    }
}

/// Adds to `acc` (column `j`, channel `o` at `j·WO + o`, `WO = NV·LANES`) the products of
/// the weight-gradient tile `t`.
///
/// # Panics
/// If `t.cols` does not hold `WC` columns, `acc` is not `WC·WO` long, or a point read lies
/// past `t.src` or `t.g`.
#[inline(always)]
pub(super) fn wgrad_tile<S: Simd, const WC: usize, const NV: usize>(
    cpu: S,
    t: &WgradTile<'_>,
    acc: &mut [f64],
) {
    let (src, g, gs, nz) = (t.src, t.g, t.gs, t.nz);
    let wo = NV * S::LANES;
    let (max_row, max_grow) = t
        .rows
        .iter()
        .fold((0, 0), |(r, gr), &(row, grow)| (r.max(row), gr.max(grow)));
    assert!(t.cols.len() == WC && acc.len() == WC * wo);
    assert!(t.cols.iter().all(|&c| c + max_row + nz <= src.len()));
    assert!(nz == 0 || (max_grow + nz - 1) * gs + wo <= g.len());
    let mut v = [[cpu.zero(); NV]; WC];
    let mut p = [src.as_ptr(); WC];
    for (j, (x, pj)) in v.iter_mut().zip(&mut p).enumerate() {
        for (k, xk) in x.iter_mut().enumerate() {
            // SAFETY: `j·wo + (k + 1)·LANES ≤ WC·wo`, the length of `acc`.
            *xk = unsafe { cpu.load(acc.as_ptr().add(j * wo + k * S::LANES)) };
        }
        *pj = pj.wrapping_add(t.cols[j]);
    }
    for &(row, grow) in t.rows {
        let mut gp = g.as_ptr().wrapping_add(grow * gs);
        for z in 0..nz {
            let mut gv = [cpu.zero(); NV];
            for (k, gk) in gv.iter_mut().enumerate() {
                // SAFETY: `gp` is `g[(grow + z)·gs]`, and `(grow + z)·gs + wo ≤ g.len()` by
                // the assertion.
                *gk = unsafe { cpu.load(gp.add(k * S::LANES)) };
            }
            for (x, pj) in v.iter_mut().zip(&p) {
                // SAFETY: `pj` is `src[cols[j]]`, and `cols[j] + row + z < src.len()` by the
                // assertion.
                let s = cpu.splat(unsafe { *pj.add(row + z) });
                for (xk, gk) in x.iter_mut().zip(&gv) {
                    *xk = cpu.fmadd(s, *gk, *xk);
                }
            }
            gp = gp.wrapping_add(gs);
        }
    }
    for (j, x) in v.iter().enumerate() {
        for (k, xk) in x.iter().enumerate() {
            // SAFETY: `j·wo + (k + 1)·LANES ≤ WC·wo`, the length of `acc`.
            unsafe { cpu.store(acc.as_mut_ptr().add(j * wo + k * S::LANES), *xk) };
        }
    }
}

/// Fetches the cache line of `p` into every level of the cache (any address: a prefetch
/// never faults).
#[inline(always)]
fn prefetch(p: *const f64) {
    // SAFETY: SSE, which has the prefetch, is part of x86_64; a prefetch never faults.
    unsafe { _mm_prefetch::<_MM_HINT_T0>(p.cast()) }
}

/// The shift-GEMM `p` into `blocks` by the shift tiles of `cpu`, the blocks in parallel.
pub(super) fn shift<K: Tiles>(cpu: K, p: &Shift<'_>, blocks: Vec<Block<'_>>) {
    let a = pack_taps(&p.taps, p.m, p.kdim, p.offsets.len(), K::MR);
    blocks.into_par_iter().for_each(|(bi, planes, dst)| {
        shift_block(cpu, &a, p, &p.src[bi * p.per_box..], planes.start, dst);
    });
}

/// The taps `A_s[m, c]` packed for shift tiles of `mr` rows: panel `t` of `mr` rows holds
/// `A[s, c, r] = A_s[t·mr + r, c]` (zero for rows past `m`) at `((t·k3 + s)·kdim + c)·mr +
/// r`.
fn pack_taps(taps: &Taps<'_>, m: usize, kdim: usize, k3: usize, mr: usize) -> Vec<f64> {
    let panels = m.div_ceil(mr);
    let mut a = vec![0.0; panels * k3 * kdim * mr];
    for (i, v) in a.iter_mut().enumerate() {
        let r = i % mr;
        let c = i / mr % kdim;
        let s = i / (mr * kdim) % k3;
        let o = i / (mr * kdim * k3) * mr + r;
        if o < m {
            let tap = if taps.flip { k3 - 1 - s } else { s };
            *v = taps.w[o * taps.rs + c * taps.cs + tap];
        }
    }
    a
}

/// One block of the shift-GEMM `p` by the shift tiles of `cpu`: the output planes from `x0`
/// of one box, whose source starts at `src` and runs on to the end of the padded source,
/// into `dst` (m, planes, Y, Z); `a` is the taps packed by [`pack_taps`]. Each output row
/// `(x, y)` is cut into tiles of `NQ` points along z, so the cropped flat points between
/// rows cost nothing past the rounding of `nz` up to `NQ`.
fn shift_block<K: Tiles>(
    cpu: K,
    a: &[f64],
    p: &Shift<'_>,
    src: &[f64],
    x0: usize,
    mut dst: ArrayViewMut4<'_, f64>,
) {
    let (mr, nq) = (K::MR, K::NQ);
    let (m, kdim, (sx, sy)) = (p.m, p.kdim, p.strides);
    let (nplanes, ny, nz) = (dst.shape()[1], dst.shape()[2], dst.shape()[3]);
    let panel = p.offsets.len() * kdim * mr;
    assert_eq!(a.len(), m.div_ceil(mr) * panel);
    assert!(p.bias.is_none_or(|b| b.len() >= m));
    let mut tile = vec![0.0; mr * nq];
    for i in 0..nplanes {
        for y in 0..ny {
            for z0 in (0..nz).step_by(nq) {
                let q = p.base + (x0 + i) * sx + y * sy + z0;
                let w = nq.min(nz - z0);
                let mut drow = dst.slice_mut(s![.., i, y, z0..z0 + w]);
                for (t, ap) in a.chunks_exact(panel).enumerate() {
                    let operands = ShiftTile {
                        a: ap,
                        kdim,
                        offsets: p.offsets,
                        src: &src[q..],
                        src_row: p.src_row,
                    };
                    cpu.shift_tile(&operands, &mut tile);
                    for (r, vals) in tile.chunks_exact(nq).enumerate() {
                        let o = t * mr + r;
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
/// output gradient `gout` (batch, out, x, y, z) and the input `x` by the weight-gradient
/// tiles of `cpu`: `gout` is copied channels-last, and the columns `(c, tap)` of the weight
/// gradient are split over the workers (each owns its columns, so there is nothing to
/// reduce), each running over every box and x-plane (the same bits for any number of
/// threads).
pub(super) fn weight_grad<K: Tiles>(cpu: K, g: &Geom, gout: &[f64], x: &[f64]) -> Vec<f64> {
    let (wc, wo) = (K::WC, K::WO);
    let (in_row, sx, sy) = (g.in_row(), g.sx(), g.np[2]);
    let (k3, cin, cout, no) = (g.k3(), g.cin, g.cout, g.no);
    let inpad = g.padded_input(x);
    let offsets = g.offsets();
    let nq = no[0] * no[1] * no[2];
    let op = cout.div_ceil(wo) * wo;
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
    let ntiles = ncols.div_ceil(wc);
    let per_group = ntiles.div_ceil(WEIGHT_GRAD_GROUPS);
    let tile_len = (op / wo) * wc * wo;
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
            let mut cols = vec![0; wc];
            for bi in 0..g.batch {
                for xp in 0..no[0] {
                    let rows = rows_of(xp);
                    for (t, acc_t) in (t0..t1).zip(acc.chunks_exact_mut(tile_len)) {
                        for (j, c) in cols.iter_mut().enumerate() {
                            let col = (t * wc + j).min(ncols - 1);
                            *c = (bi * cin + col / k3) * in_row + offsets[col % k3];
                        }
                        for (ot, acc_o) in acc_t.chunks_exact_mut(wc * wo).enumerate() {
                            let operands = WgradTile {
                                src: &inpad,
                                cols: &cols,
                                g: &gc[bi * nq * op + ot * wo..],
                                gs: op,
                                rows: &rows,
                                nz: no[2],
                            };
                            cpu.wgrad_tile(&operands, acc_o);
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
            for (ot, acc_o) in acc_t.chunks_exact(wc * wo).enumerate() {
                for j in 0..wc {
                    let col = (t0 + ti) * wc + j;
                    if col >= ncols {
                        break;
                    }
                    for oi in 0..wo {
                        let o = ot * wo + oi;
                        if o < cout {
                            gw[o * ncols + col] = acc_o[j * wo + oi];
                        }
                    }
                }
            }
        }
    }
    gw
}
