//! The forward pass: tasks of (box, block of rows along y) that walk x, evaluating the
//! derivatives and the pointwise kernel chunk by chunk.

use std::marker::PhantomData;

use rayon::prelude::*;

use crate::kernel::PointKernel;
use crate::lanes::{OnChunk, OnLanes};

use super::call::ForwardCall;
use super::chunk::{chunks, Chunk};
use super::plan::{Buffers, Plan};
use super::shared::SharedOut;

/// Rows along y that one task of the forward pass covers. A task walks x through the whole
/// box for its block of rows, so the five x-planes its stencils read stay in cache while it
/// moves (on one 64³ box this is ~1.4× faster than one task per x-plane).
const Y_BLOCK: usize = 4;

/// The forward pass of `K` over the boxes `boxes` of `data` (distinct indices) into those
/// boxes of `out` (axes box, output, x, y, z over the interior, every box of `data`), on the
/// lanes it is run on.
pub(super) struct Forward<'a, K> {
    pub(super) plan: &'a Plan,
    pub(super) data: &'a [f64],
    pub(super) boxes: &'a [usize],
    pub(super) params: &'a [f64],
    pub(super) out: SharedOut,
    pub(super) kernel: PhantomData<fn() -> K>,
}

impl<K: PointKernel> OnLanes for Forward<'_, K> {
    type Output = ();

    fn run<S: Chunk>(self) {
        let (plan, ni) = (self.plan, self.plan.ni);
        // Tasks: (box, block of y rows). Each task writes the rows (o, x, y, ·) of its block
        // of its box only.
        let blocks = ni.div_ceil(Y_BLOCK);
        let tasks: Vec<(usize, usize)> = self
            .boxes
            .iter()
            .flat_map(|&b| (0..blocks).map(move |k| (b, k)))
            .collect();
        let this = &self;
        tasks.into_par_iter().for_each_init(
            || Buffers::<S>::new(plan),
            |buf, (b, k)| S::enter(Block { f: this, buf, b, k }),
        );
    }
}

/// One task of [`Forward`]: the rows of y-block `k` of box `b`.
struct Block<'a, 'f, K, S> {
    f: &'a Forward<'f, K>,
    buf: &'a mut Buffers<S>,
    b: usize,
    k: usize,
}

impl<K: PointKernel, S: Chunk> OnChunk<S> for Block<'_, '_, K, S> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let Forward {
            plan,
            data,
            params,
            out: out_ptr,
            ..
        } = *self.f;
        let (n, ni, b, k) = (plan.n, plan.ni, self.b, self.k);
        let box_len = plan.nv * n * n * n;
        let box_out = plan.n_out * ni * ni * ni;
        let db = &data[b * box_len..(b + 1) * box_len];
        let Buffers { u, der, out, .. } = self.buf;
        for xi in 0..ni {
            for yi in k * Y_BLOCK..((k + 1) * Y_BLOCK).min(ni) {
                for (zs, _) in chunks(ni, S::W) {
                    plan.eval_point(db, xi * n * n + yi * n + zs, u, der);
                    let (d1, d2) = der.split_at(plan.n_d1);
                    S::enter(ForwardCall::<K, S> {
                        u,
                        d1,
                        d2,
                        params,
                        out,
                        kernel: PhantomData,
                    });
                    for (o, v) in out.iter().enumerate() {
                        let at = b * box_out + ((o * ni + xi) * ni + yi) * ni + zs;
                        // SAFETY: rows (o, xi, yi) of box b with yi in this task's block
                        // belong to this task alone (the boxes are distinct), and `at + W
                        // <= len` (zs + W <= ni).
                        v.store(unsafe { out_ptr.row(at, S::W) });
                    }
                }
            }
        }
    }
}
