//! The geometry of a convolution: the padding, the sizes of the padded boxes and of the
//! output, the flat offsets of the kernel taps, the split of the work into blocks of
//! x-planes, and the shift-GEMM problems the forward and the input gradient reduce to.

use std::cell::OnceCell;
use std::ops::Range;

use ndarray::{Array5, ArrayViewMut4, Axis};
use rayon::prelude::*;

use super::backend::Kernels;
use crate::error::{NnError, Result};

/// Zeros after the last padded row: the SIMD shift tiles read up to their width minus one
/// points past the last point they keep.
#[cfg(target_arch = "x86_64")]
const READ_PAST: usize = {
    use super::simd::Tiles;
    let (a, b) = (
        <super::avx512::Avx512 as Tiles>::NQ,
        <super::avx2::Avx2 as Tiles>::NQ,
    );
    if a > b {
        a
    } else {
        b
    }
};
/// Zeros after the last padded row: none without SIMD tiles.
#[cfg(not(target_arch = "x86_64"))]
const READ_PAST: usize = 0;

/// How a [`Conv3d`](super::Conv3d) pads its input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Padding {
    /// `(k-1)/2` zeros on each side of each axis: the output has the input's size (odd `k`).
    Same,
    /// No padding: each axis shrinks by `k-1`.
    Valid,
}

impl Padding {
    /// Zeros added on each side of each axis for a kernel of edge `k`.
    pub(super) fn amount(self, k: usize) -> usize {
        match self {
            Padding::Same => (k - 1) / 2,
            Padding::Valid => 0,
        }
    }
}

/// The sizes of one convolution.
#[derive(Clone, Copy, Debug)]
pub(super) struct Geom {
    /// Boxes.
    pub(super) batch: usize,
    /// Input channels.
    pub(super) cin: usize,
    /// Output channels.
    pub(super) cout: usize,
    /// Kernel edge.
    pub(super) k: usize,
    /// Zeros on each side of each axis of the input.
    pub(super) pad: usize,
    /// Input extent per axis.
    pub(super) n: [usize; 3],
    /// Padded input extent per axis.
    pub(super) np: [usize; 3],
    /// Output extent per axis.
    pub(super) no: [usize; 3],
}

/// The taps of a kernel seen as matrices `A_s[m, c] = w[m·rs + c·cs + tap(s)]`, where
/// `tap(s) = s`, or `k³-1-s` (the kernel flipped along every axis) with `flip`.
pub(super) struct Taps<'a> {
    /// The kernel, in weight layout.
    pub(super) w: &'a [f64],
    /// Stride of `m`.
    pub(super) rs: usize,
    /// Stride of `c`.
    pub(super) cs: usize,
    /// Whether the taps run backwards.
    pub(super) flip: bool,
}

/// A shift-GEMM over whole boxes: `dst[bi, r, x, y, z] = bias[r] + Σ_s Σ_c A_s[r, c] ·
/// src[bi·per_box + c·src_row + q + off_s]` with `q = base + x·sx + y·sy + z`, for rows
/// `r < m` and channels `c < kdim`.
pub(super) struct Shift<'a> {
    /// The matrices `A_s`.
    pub(super) taps: Taps<'a>,
    /// Output rows.
    pub(super) m: usize,
    /// Contracted channels.
    pub(super) kdim: usize,
    /// The padded source, box after box, followed by [`READ_PAST`] zeros.
    pub(super) src: &'a [f64],
    /// Stride of a channel of `src`.
    pub(super) src_row: usize,
    /// Stride of a box of `src`.
    pub(super) per_box: usize,
    /// Flat offset `off_s` of each tap.
    pub(super) offsets: &'a [usize],
    /// Flat index of output point `(0, 0, 0)` in a box of `src`.
    pub(super) base: usize,
    /// Flat strides `(sx, sy)` of `src`.
    pub(super) strides: (usize, usize),
    /// The bias, if any.
    pub(super) bias: Option<&'a [f64]>,
}

/// A block of work over an array (batch, rows, x, y, z): its box, its x-planes and the view
/// of those planes of that box.
pub(super) type Block<'a> = (usize, Range<usize>, ArrayViewMut4<'a, f64>);

/// The gradient of an output, flat (batch, out, x, y, z), and its padded rows, made when
/// first asked for.
pub(super) struct OutGrad<'a> {
    geom: &'a Geom,
    /// The gradient itself.
    pub(super) flat: &'a [f64],
    padded: OnceCell<Vec<f64>>,
}

impl OutGrad<'_> {
    /// The gradient zero-padded by `k-1` on the low side of each axis, in rows of
    /// [`Geom::glen`].
    pub(super) fn padded(&self) -> &[f64] {
        let g = self.geom;
        self.padded
            .get_or_init(|| pad_rows(self.flat, g.no, g.k - 1, g.np, g.glen()))
    }
}

impl Geom {
    /// The geometry of a convolution from `cin` to `cout` channels with kernel edge `k` and
    /// `padding` of an input of shape `input` (batch, cin, x, y, z).
    ///
    /// # Errors
    /// [`NnError::Shape`] if `input` does not have 5 axes, has another channel count, or an
    /// axis that, padded, is shorter than the kernel.
    pub(super) fn new(
        input: &[usize],
        cin: usize,
        cout: usize,
        k: usize,
        padding: Padding,
    ) -> Result<Self> {
        let p = padding.amount(k);
        let ok = input.len() == 5 && input[1] == cin && input[2..].iter().all(|&n| n + 2 * p >= k);
        if !ok {
            return Err(NnError::Shape {
                what: "Conv3d input (batch, channel, x, y, z)".into(),
                expected: format!("(batch, {cin}, X, Y, Z) with X, Y, Z >= {}", k - 2 * p),
                got: format!("{input:?}"),
            });
        }
        let n = [input[2], input[3], input[4]];
        Ok(Geom {
            batch: input[0],
            cin,
            cout,
            k,
            pad: p,
            n,
            np: n.map(|v| v + 2 * p),
            no: n.map(|v| v + 2 * p + 1 - k),
        })
    }

    /// The output shape (batch, out, x, y, z).
    pub(super) fn out_shape(&self) -> [usize; 5] {
        [self.batch, self.cout, self.no[0], self.no[1], self.no[2]]
    }

    /// Taps of the kernel, `k³`.
    pub(super) fn k3(&self) -> usize {
        self.k.pow(3)
    }

    /// Flat stride of x in a padded box (the stride of y is `np[2]`).
    pub(super) fn sx(&self) -> usize {
        self.np[1] * self.np[2]
    }

    /// Points of a padded box.
    pub(super) fn plen(&self) -> usize {
        self.np[0] * self.sx()
    }

    /// The largest tap offset.
    pub(super) fn smax(&self) -> usize {
        (self.k - 1) * (self.sx() + self.np[2] + 1)
    }

    /// Stride of a channel of the padded input: [`Geom::plen`] rounded up by
    /// [`spread_rows`].
    pub(super) fn in_row(&self) -> usize {
        spread_rows(self.plen())
    }

    /// Row length of the padded output gradient (taps past the padded box read zeros),
    /// rounded up by [`spread_rows`].
    pub(super) fn glen(&self) -> usize {
        spread_rows(self.plen() + self.smax())
    }

    /// Flat offset of each tap `(a, b, d)`, in weight memory order.
    pub(super) fn offsets(&self) -> Vec<usize> {
        let k = self.k;
        (0..self.k3())
            .map(|t| (t / (k * k)) * self.sx() + (t / k % k) * self.np[2] + t % k)
            .collect()
    }

    /// x-planes per work block: about 1536 flat points per block, at least one plane.
    pub(super) fn planes_per_block(&self) -> usize {
        (1536 / self.sx()).max(1)
    }

    /// The input (batch, in, x, y, z) zero-padded, box after box, in rows of
    /// [`Geom::in_row`].
    pub(super) fn padded_input(&self, x: &[f64]) -> Vec<f64> {
        pad_rows(x, self.n, self.pad, self.np, self.in_row())
    }

    /// The output gradient `flat` (batch, out, x, y, z), padded when first asked for.
    pub(super) fn out_grad<'a>(&'a self, flat: &'a [f64]) -> OutGrad<'a> {
        OutGrad {
            geom: self,
            flat,
            padded: OnceCell::new(),
        }
    }

    /// The forward value of input `x`, weight `w` and bias `b`, by `kernels`.
    pub(super) fn forward(
        &self,
        kernels: Kernels,
        x: &[f64],
        w: &[f64],
        b: Option<&[f64]>,
    ) -> Array5<f64> {
        let in_row = self.in_row();
        let inpad = self.padded_input(x);
        let offsets = self.offsets();
        let shift = Shift {
            taps: Taps {
                w,
                rs: self.cin * self.k3(),
                cs: self.k3(),
                flip: false,
            },
            m: self.cout,
            kdim: self.cin,
            src: &inpad,
            src_row: in_row,
            per_box: self.cin * in_row,
            offsets: &offsets,
            base: 0,
            strides: (self.sx(), self.np[2]),
            bias: b,
        };
        let mut out = Array5::zeros(self.out_shape());
        kernels.shift(&shift, plane_blocks(&mut out, self.planes_per_block()));
        out
    }

    /// The gradient of `Σ gout · out` with respect to the input, by `kernels`.
    pub(super) fn input_grad(
        &self,
        kernels: Kernels,
        gout: &OutGrad<'_>,
        w: &[f64],
    ) -> Array5<f64> {
        let (glen, sx, sy) = (self.glen(), self.sx(), self.np[2]);
        let offsets = self.offsets();
        let shift = Shift {
            taps: Taps {
                w,
                rs: self.k3(),
                cs: self.cin * self.k3(),
                flip: true,
            },
            m: self.cin,
            kdim: self.cout,
            src: gout.padded(),
            src_row: glen,
            per_box: self.cout * glen,
            offsets: &offsets,
            base: self.pad * (sx + sy + 1),
            strides: (sx, sy),
            bias: None,
        };
        let mut gx = Array5::zeros([self.batch, self.cin, self.n[0], self.n[1], self.n[2]]);
        kernels.shift(&shift, plane_blocks(&mut gx, self.planes_per_block()));
        gx
    }
}

/// A row length of at least `len` values that is an odd number of 64-byte cache lines, so
/// that the same point of consecutive rows (channels) falls into different sets of the L1
/// cache. A padded box of 24³ points, 27 × 4 KiB, would otherwise put every channel's copy
/// of a point into one set, and the shift tiles, which read many channels at one point,
/// would evict their own data.
fn spread_rows(len: usize) -> usize {
    let lines = len.div_ceil(8);
    (lines | 1) * 8
}

/// The blocks of work over an array (batch, rows, x, y, z), `planes` x-planes each (fewer
/// at the end of a box).
fn plane_blocks(a: &mut Array5<f64>, planes: usize) -> Vec<Block<'_>> {
    let mut blocks = Vec::new();
    for (bi, mut rest) in a.outer_iter_mut().enumerate() {
        let mut x0 = 0;
        while rest.shape()[1] > 0 {
            let nx = planes.min(rest.shape()[1]);
            let (head, tail) = rest.split_at(Axis(1), nx);
            blocks.push((bi, x0..x0 + nx, head));
            rest = tail;
            x0 += nx;
        }
    }
    blocks
}

/// Rows of `n`-shaped boxes (`src`, contiguous, one box per row) zero-padded: each row is
/// placed at `(lo, lo, lo)` of a box of extent `np` and stride pattern `(np[1]·np[2],
/// np[2], 1)`, in rows of `row_len ≥ np[0]·np[1]·np[2]` entries, followed by [`READ_PAST`]
/// zeros.
fn pad_rows(src: &[f64], n: [usize; 3], lo: usize, np: [usize; 3], row_len: usize) -> Vec<f64> {
    let nlen = n[0] * n[1] * n[2];
    let rows = src.len() / nlen;
    let mut dst = vec![0.0; rows * row_len + READ_PAST];
    let (sx, sy) = (np[1] * np[2], np[2]);
    dst.par_chunks_exact_mut(row_len)
        .zip(src.par_chunks(nlen))
        .for_each(|(d, s)| {
            for (i, plane) in s.chunks(n[1] * n[2]).enumerate() {
                for (j, row) in plane.chunks(n[2]).enumerate() {
                    let at = (i + lo) * sx + (j + lo) * sy + lo;
                    d[at..at + n[2]].copy_from_slice(row);
                }
            }
        });
    dst
}
