//! The pointwise functions of a kernel on one chunk, each called through
//! [`Chunk::enter`](crate::Chunk::enter): in a function of its own, compiled with the SIMD
//! path's instructions, rather than inlined into the executor's loops (where LLVM would hoist
//! the kernel's constants out of the loop and spill them).

use std::marker::PhantomData;

use crate::kernel::PointKernel;
use crate::lanes::OnChunk;

use super::chunk::Chunk;

/// [`PointKernel::forward`] at one chunk.
pub(super) struct ForwardCall<'a, K, S> {
    pub(super) u: &'a [S],
    pub(super) d1: &'a [S],
    pub(super) d2: &'a [S],
    pub(super) params: &'a [f64],
    pub(super) out: &'a mut [S],
    pub(super) kernel: PhantomData<fn() -> K>,
}

impl<K: PointKernel, S: Chunk> OnChunk<S> for ForwardCall<'_, K, S> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        K::forward(self.u, self.d1, self.d2, self.params, self.out);
    }
}

/// [`PointKernel::adjoint`] at one chunk.
pub(super) struct AdjointCall<'a, K, S> {
    pub(super) u: &'a [S],
    pub(super) d1: &'a [S],
    pub(super) d2: &'a [S],
    pub(super) params: &'a [f64],
    pub(super) out_bar: &'a [S],
    pub(super) out_weight: &'a [f64],
    pub(super) out: &'a mut [S],
    pub(super) u_bar: &'a mut [S],
    pub(super) d1_bar: &'a mut [S],
    pub(super) d2_bar: &'a mut [S],
    pub(super) kernel: PhantomData<fn() -> K>,
}

impl<K: PointKernel, S: Chunk> OnChunk<S> for AdjointCall<'_, K, S> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        K::adjoint(
            self.u,
            self.d1,
            self.d2,
            self.params,
            self.out_bar,
            self.out_weight,
            self.out,
            self.u_bar,
            self.d1_bar,
            self.d2_bar,
        );
    }
}
