//! The forward pass: tasks of (box, block of rows along y) that walk x, evaluating the
//! derivatives and the pointwise kernel chunk by chunk.

use rayon::prelude::*;

use crate::kernel::PointKernel;

use super::chunk::{chunks, Chunk};
use super::plan::{Buffers, Plan};
use super::shared::SharedOut;

/// Rows along y that one task of the forward pass covers. A task walks x through the whole
/// box for its block of rows, so the five x-planes its stencils read stay in cache while it
/// moves (on one 64³ box this is ~1.4× faster than one task per x-plane).
const Y_BLOCK: usize = 4;

pub(super) fn forward_run<K: PointKernel, S: Chunk>(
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
