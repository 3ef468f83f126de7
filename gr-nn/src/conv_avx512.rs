//! AVX-512 register-blocked kernels for [`crate::conv`]: the whole `k³·C` contraction of a
//! tile is accumulated in registers (no im2col copy, no round trip of the output through
//! memory per tap).
//!
//! - [`shift_tile`]: an `8 × 24` tile `acc[r, j] = Σ_s Σ_c A[s, c, r] · src[c·src_row + q +
//!   off_s + j]` (8 output channels, 24 consecutive flat points), `A` packed by
//!   [`pack_taps`]. The forward and the input gradient.
//! - [`wgrad_tile`]: a `12 × 16` tile `acc[j, o] += Σ_rows Σ_z src[col_j + row + z] ·
//!   g[(row_g + z)·gs + o]` (12 columns `(c, tap)` of the weight gradient, 16 output
//!   channels of a channels-last output gradient).
//!
//! Both are used only where [`available`] says the CPU has AVX-512F; the callers keep a
//! portable path.

use std::sync::atomic::{AtomicBool, Ordering};

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    __m512d, _mm512_fmadd_pd, _mm512_loadu_pd, _mm512_set1_pd, _mm512_setzero_pd, _mm512_storeu_pd,
    _mm_prefetch, _MM_HINT_T0,
};

/// Output channels of a [`shift_tile`].
pub(crate) const MR: usize = 8;
/// Flat points of a [`shift_tile`] (three vectors of 8).
pub(crate) const NQ: usize = 24;
/// How many channels ahead [`shift_tile`] prefetches its rows of `src`.
const PF: usize = 4;
/// Weight-gradient columns of a [`wgrad_tile`].
pub(crate) const WC: usize = 12;
/// Output channels of a [`wgrad_tile`] (two vectors of 8).
pub(crate) const WO: usize = 16;

static PORTABLE: AtomicBool = AtomicBool::new(false);

/// Forces the portable (matrixmultiply) path even on an AVX-512 CPU, for tests that compare
/// the two.
pub fn force_portable(on: bool) {
    PORTABLE.store(on, Ordering::Relaxed);
}

/// Whether the AVX-512 kernels run here.
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        !PORTABLE.load(Ordering::Relaxed) && std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The taps `A_s[m, c] = w[m·rs + c·cs + tap(s)]` packed for [`shift_tile`]: panel `t` of
/// `MR` rows holds `A[s, c, r] = A_s[t·MR + r, c]` (zero for rows past `m`) at
/// `((t·k3 + s)·kdim + c)·MR + r`.
pub(crate) fn pack_taps(
    w: &[f64],
    (rs, cs, flip): (usize, usize, bool),
    m: usize,
    kdim: usize,
    k3: usize,
) -> Vec<f64> {
    let panels = m.div_ceil(MR);
    let mut a = vec![0.0; panels * k3 * kdim * MR];
    for (i, v) in a.iter_mut().enumerate() {
        let r = i % MR;
        let c = i / MR % kdim;
        let s = i / (MR * kdim) % k3;
        let o = i / (MR * kdim * k3) * MR + r;
        if o < m {
            let tap = if flip { k3 - 1 - s } else { s };
            *v = w[o * rs + c * cs + tap];
        }
    }
    a
}

/// One `MR × NQ` tile of a shift-GEMM, written to `out` (row `r`, point `j` at `r·NQ + j`).
///
/// # Safety
/// The CPU has AVX-512F; `a` holds `offsets.len()·kdim·MR` values; for every `c < kdim`,
/// `s`, `src[c·src_row + offsets[s] .. + NQ]` is in bounds of the allocation `src` points
/// into.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn shift_tile(
    a: *const f64,
    kdim: usize,
    offsets: &[usize],
    src: *const f64,
    src_row: usize,
    out: &mut [f64; MR * NQ],
) {
    let mut acc: [[__m512d; 3]; MR] = [[_mm512_setzero_pd(); 3]; MR];
    let mut ap = a;
    for &off in offsets {
        let mut bp = src.add(off);
        for _ in 0..kdim {
            // The rows of `src` are far apart: fetch the one `PF` channels on, which the
            // hardware prefetcher cannot guess. A prefetch never faults, so reading past
            // the end of `src` here is harmless.
            let pf = bp.wrapping_add(PF * src_row).cast::<i8>();
            _mm_prefetch::<_MM_HINT_T0>(pf);
            _mm_prefetch::<_MM_HINT_T0>(pf.wrapping_add(64));
            _mm_prefetch::<_MM_HINT_T0>(pf.wrapping_add(128));
            _mm_prefetch::<_MM_HINT_T0>(pf.wrapping_add(191));
            let b = [
                _mm512_loadu_pd(bp),
                _mm512_loadu_pd(bp.add(8)),
                _mm512_loadu_pd(bp.add(16)),
            ];
            for (r, row) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_pd(*ap.add(r));
                for (v, bv) in row.iter_mut().zip(&b) {
                    *v = _mm512_fmadd_pd(av, *bv, *v);
                }
            }
            ap = ap.add(MR);
            bp = bp.add(src_row);
        }
    }
    for (r, row) in acc.iter().enumerate() {
        for (v, x) in row.iter().enumerate() {
            _mm512_storeu_pd(out.as_mut_ptr().add(r * NQ + v * 8), *x);
        }
    }
}

/// Never called: [`available`] is false off x86_64.
///
/// # Safety
/// None needed; it panics.
#[cfg(not(target_arch = "x86_64"))]
pub(crate) unsafe fn shift_tile(
    _: *const f64,
    _: usize,
    _: &[usize],
    _: *const f64,
    _: usize,
    _: &mut [f64; MR * NQ],
) {
    unreachable!("the AVX-512 kernels are only called on x86_64")
}

/// Never called: [`available`] is false off x86_64.
///
/// # Safety
/// None needed; it panics.
#[cfg(not(target_arch = "x86_64"))]
pub(crate) unsafe fn wgrad_tile(
    _: *const f64,
    _: &[usize; WC],
    _: *const f64,
    _: usize,
    _: &[(usize, usize)],
    _: usize,
    _: &mut [f64; WC * WO],
) {
    unreachable!("the AVX-512 kernels are only called on x86_64")
}

/// Adds to `acc` (column `j`, channel `o` at `j·WO + o`) the products `src[cols[j] + row +
/// z] · g[(grow + z)·gs + o]` over the `(row, grow)` pairs of `rows` and `z < nz`.
///
/// # Safety
/// The CPU has AVX-512F; every `src[cols[j] + row + z]` and `g[(grow + z)·gs + o]` for
/// `o < WO` read is in bounds of the allocations `src` and `g` point into.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn wgrad_tile(
    src: *const f64,
    cols: &[usize; WC],
    g: *const f64,
    gs: usize,
    rows: &[(usize, usize)],
    nz: usize,
    acc: &mut [f64; WC * WO],
) {
    let mut v: [[__m512d; 2]; WC] = [[_mm512_setzero_pd(); 2]; WC];
    for (j, x) in v.iter_mut().enumerate() {
        x[0] = _mm512_loadu_pd(acc.as_ptr().add(j * WO));
        x[1] = _mm512_loadu_pd(acc.as_ptr().add(j * WO + 8));
    }
    let p: [*const f64; WC] = cols.map(|c| src.add(c));
    for &(row, grow) in rows {
        let mut gp = g.add(grow * gs);
        for z in 0..nz {
            let g0 = _mm512_loadu_pd(gp);
            let g1 = _mm512_loadu_pd(gp.add(8));
            for (x, pj) in v.iter_mut().zip(&p) {
                let s = _mm512_set1_pd(*pj.add(row + z));
                x[0] = _mm512_fmadd_pd(s, g0, x[0]);
                x[1] = _mm512_fmadd_pd(s, g1, x[1]);
            }
            gp = gp.add(gs);
        }
    }
    for (j, x) in v.iter().enumerate() {
        _mm512_storeu_pd(acc.as_mut_ptr().add(j * WO), x[0]);
        _mm512_storeu_pd(acc.as_mut_ptr().add(j * WO + 8), x[1]);
    }
}
