//! The portable kernels: the shift-GEMM and the weight gradient as one `matrixmultiply`
//! GEMM per tap and block of x-planes, over strided views of the weight and of the padded
//! source (no im2col copy).

use ndarray::{s, ArrayView1, ArrayViewMut4};
use rayon::prelude::*;

use super::geom::{Block, Geom, Shift};

/// Groups of blocks the weight gradient is split into (each a partial sum, summed in a fixed
/// order): enough to keep 16 threads busy.
const WEIGHT_GRAD_GROUPS: usize = 16;

/// The shift-GEMM `p` into `blocks`, one GEMM per tap and block, the blocks in parallel.
pub(super) fn shift(p: &Shift<'_>, blocks: Vec<Block<'_>>) {
    blocks.into_par_iter().for_each(|(bi, planes, dst)| {
        let src = &p.src[bi * p.per_box..(bi + 1) * p.per_box];
        shift_block(p, src, planes.start, dst);
    });
}

/// One block of the shift-GEMM `p`: the output planes from `x0` of one box, whose source is
/// `src`, into `dst` (m, planes, Y, Z). The flat range of the GEMMs also covers the points
/// whose `y` or `z` lies past the output; they are dropped when the result is copied out.
fn shift_block(p: &Shift<'_>, src: &[f64], x0: usize, mut dst: ArrayViewMut4<'_, f64>) {
    let (m, kdim, src_row, (sx, sy)) = (p.m, p.kdim, p.src_row, p.strides);
    let taps = &p.taps;
    let (nplanes, ny, nz) = (dst.shape()[1], dst.shape()[2], dst.shape()[3]);
    let q0 = p.base + x0 * sx;
    let len = (nplanes - 1) * sx + (ny - 1) * sy + nz;
    let mut buf = vec![0.0; m * len];
    if let Some(b) = p.bias {
        buf.chunks_mut(len).zip(b).for_each(|(row, &b)| row.fill(b));
    }
    let k3 = p.offsets.len();
    let max_off = p.offsets.iter().copied().max().unwrap_or(0);
    assert!(kdim >= 1 && (kdim - 1) * src_row + q0 + len + max_off <= src.len());
    assert!((m - 1) * taps.rs + (kdim - 1) * taps.cs + k3 <= taps.w.len());
    for (s, &off) in p.offsets.iter().enumerate() {
        let tap = if taps.flip { k3 - 1 - s } else { s };
        // SAFETY: A reads `w[m'·rs + c·cs + tap]` for `m' < m`, `c < kdim`, B reads
        // `src[c·src_row + q0 + off + j]` for `j < len`, both in bounds by the assertions; C is
        // `buf`, `m × len` with row stride `len`.
        unsafe {
            matrixmultiply::dgemm(
                m,
                kdim,
                len,
                1.0,
                taps.w.as_ptr().add(tap),
                taps.rs as isize,
                taps.cs as isize,
                src.as_ptr().add(q0 + off),
                src_row as isize,
                1,
                1.0,
                buf.as_mut_ptr(),
                len as isize,
                1,
            );
        }
    }
    for (mi, row) in buf.chunks(len).enumerate() {
        for i in 0..nplanes {
            for y in 0..ny {
                let at = i * sx + y * sy;
                dst.slice_mut(s![mi, i, y, ..])
                    .assign(&ArrayView1::from(&row[at..at + nz]));
            }
        }
    }
}

/// The gradient of `Σ gout · out` with respect to the weight, in weight layout, from the
/// padded output gradient `gpad` ([`OutGrad::padded`](super::geom::OutGrad::padded)) and the
/// input `x`: `Σ_q gout[o, q] · in[c, q + off]`, one GEMM per tap and block, summed over the
/// blocks (the same bits for any number of threads).
pub(super) fn weight_grad(g: &Geom, gpad: &[f64], x: &[f64]) -> Vec<f64> {
    let (plen, in_row, glen, sx, smax) = (g.plen(), g.in_row(), g.glen(), g.sx(), g.smax());
    let inpad = g.padded_input(x);
    let offsets = g.offsets();
    let (k3, cin, cout) = (g.k3(), g.cin, g.cout);
    let qlen = (g.no[0] - 1) * sx + (g.no[1] - 1) * g.np[2] + g.no[2];
    let ppb = g.planes_per_block();
    let blocks: Vec<(usize, usize)> = (0..g.batch)
        .flat_map(|bi| (0..g.no[0]).step_by(ppb).map(move |x0| (bi, x0)))
        .collect();
    let wlen = cout * cin * k3;
    // A fixed split of the blocks into groups, each summed in order and the groups then
    // summed in order: the result does not depend on the threads or the scheduling (a
    // rayon `fold`/`reduce` would sum in an order that does).
    let per_group = blocks.len().div_ceil(WEIGHT_GRAD_GROUPS).max(1);
    let partial: Vec<Vec<f64>> = blocks
        .par_chunks(per_group)
        .map(|group| {
            let mut acc = vec![0.0; wlen];
            for &(bi, x0) in group {
                let q0 = x0 * sx;
                let q1 = ((x0 + ppb) * sx).min(qlen);
                let gb = &gpad[bi * cout * glen..(bi + 1) * cout * glen];
                let inp = &inpad[bi * cin * in_row..(bi + 1) * cin * in_row];
                assert!(smax + q1 <= glen && q1 + offsets[k3 - 1] <= plen);
                for (s, &off) in offsets.iter().enumerate() {
                    // SAFETY: rows `o < cout` of `gb` read `gb[o·glen + smax + q0 ..
                    // o·glen + smax + q1]`, rows `c < cin` of `inp` read `inp[c·in_row + q0
                    // + off .. c·in_row + q1 + off]` (in bounds by the assertion, `plen ≤
                    // in_row`), and the
                    // result `acc[o·cin·k3 + c·k3 + s]` lies in `acc` (length cout·cin·k3).
                    unsafe {
                        matrixmultiply::dgemm(
                            cout,
                            q1 - q0,
                            cin,
                            1.0,
                            gb.as_ptr().add(smax + q0),
                            glen as isize,
                            1,
                            inp.as_ptr().add(q0 + off),
                            1,
                            in_row as isize,
                            1.0,
                            acc.as_mut_ptr().add(s),
                            (cin * k3) as isize,
                            k3 as isize,
                        );
                    }
                }
            }
            acc
        })
        .collect();
    let mut total = vec![0.0; wlen];
    for p in &partial {
        total.iter_mut().zip(p).for_each(|(a, b)| *a += b);
    }
    total
}
