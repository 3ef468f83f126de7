//! 3-D convolution ([`Conv3d`]) as one tape node, computed by shift-GEMMs.
//!
//! Layouts are PyTorch's: the input is (batch, channel, x, y, z) (NCDHW with D = x, z
//! fastest), the weight (out, in, kx, ky, kz), the bias (out).
//!
//! # The shift-GEMM
//!
//! Each box is zero-padded to `(C, X+2p, Y+2p, Z+2p)` and seen as a matrix of `C` rows of
//! its flat padded points. With the strides of the padded box, output point `(x, y, z)` sits
//! at flat index `q = x·Sx + y·Sy + z` and kernel tap `(a, b, d)` at offset
//! `off = a·Sx + b·Sy + d`, so `out[o, q] = b[o] + Σ_taps Σ_c W[o, c, tap] · in[c, q + off]`:
//! one GEMM per tap over strided views of the weight and of the padded input (no im2col
//! copy). The flat range also covers points whose `y` or `z` lies past the output (they are
//! computed and dropped when the result is cropped). Work is split over (box, block of
//! x-planes) with rayon; each block keeps its output rows in cache across the `k³` GEMMs.
//!
//! The backward is the same computation twice over: the input gradient is a shift-GEMM of
//! the output gradient, zero-padded by `k-1` on the low side of each axis, with the
//! transposed and flipped taps; the weight gradient is `Σ_q gout[o, q] · in[c, q + off]`, one
//! GEMM per tap and block, summed over blocks.
//!
//! # The AVX-512 path
//!
//! Where the CPU has AVX-512F (checked at run time) the same sums run in the register-blocked
//! kernels of `conv_avx512` instead of `matrixmultiply`: a tile of 8 output channels × 24
//! flat points accumulates all `k³·C` products in registers (the taps are pointer offsets
//! into the padded input, so there is no im2col copy and no round trip of the output per
//! tap), and each output row is tiled separately so the cropped flat points between rows are
//! skipped. The weight gradient contracts a channels-last copy of the output gradient with
//! the padded input in tiles of 12 columns `(c, tap)` × 16 output channels; the workers own
//! disjoint columns, so there are no per-worker copies to reduce. The matrixmultiply path
//! stays for other CPUs (and for tests, by `force_portable`).

use std::ops::Range;

use gr_core::rng::SplitMix64;
use gr_core::tape::{CustomBackward, Tape, Var};
use gr_core::GrError;
use ndarray::{
    s, Array1, Array5, ArrayD, ArrayView1, ArrayViewD, ArrayViewMut4, Axis, CowArray, IxDyn,
};
use rayon::prelude::*;

use crate::conv_avx512::{self as simd, MR, NQ, WC, WO};

/// Makes every [`Conv3d`] take the portable (matrixmultiply) path even on an AVX-512 CPU
/// (`true`), or the fastest one the CPU has (`false`, the default); for tests.
#[doc(hidden)]
pub use crate::conv_avx512::force_portable;
use crate::error::{NnError, Result};
use crate::module::{Module, ParamSpec};

/// Groups of blocks the portable weight gradient is split into (each a partial sum, summed in
/// a fixed order): enough to keep 16 threads busy.
const WEIGHT_GRAD_GROUPS: usize = 16;

/// How a [`Conv3d`] pads its input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Padding {
    /// `(k-1)/2` zeros on each side of each axis: the output has the input's size (odd `k`).
    Same,
    /// No padding: each axis shrinks by `k-1`.
    Valid,
}

/// A 3-D convolution with stride 1, as PyTorch's `nn.Conv3d(in, out, k, padding=...,
/// bias=...)`: parameters `weight` (out, in, k, k, k) and, optionally, `bias` (out).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Conv3d {
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    padding: Padding,
    bias: bool,
}

impl Conv3d {
    /// A convolution from `in_channels` to `out_channels` with a cubic kernel of edge
    /// `kernel`.
    ///
    /// # Errors
    /// [`NnError::InvalidParameter`] for a zero channel count or kernel size, or an even
    /// kernel with [`Padding::Same`].
    pub fn new(
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        padding: Padding,
        bias: bool,
    ) -> Result<Self> {
        if in_channels == 0 || out_channels == 0 {
            return Err(NnError::invalid(
                "Conv3d channels",
                format!("in {in_channels}, out {out_channels}: both must be at least 1"),
            ));
        }
        if kernel == 0 || (padding == Padding::Same && kernel.is_multiple_of(2)) {
            return Err(NnError::invalid(
                "Conv3d kernel size",
                format!("{kernel}: must be at least 1, and odd for padding 'same'"),
            ));
        }
        Ok(Conv3d {
            in_channels,
            out_channels,
            kernel,
            padding,
            bias,
        })
    }

    /// Input channels.
    #[must_use]
    pub fn in_channels(&self) -> usize {
        self.in_channels
    }

    /// Output channels.
    #[must_use]
    pub fn out_channels(&self) -> usize {
        self.out_channels
    }

    /// Kernel edge `k`.
    #[must_use]
    pub fn kernel(&self) -> usize {
        self.kernel
    }

    /// The padding mode.
    #[must_use]
    pub fn padding(&self) -> Padding {
        self.padding
    }

    /// Whether the convolution has a bias.
    #[must_use]
    pub fn has_bias(&self) -> bool {
        self.bias
    }

    /// The weight's shape (out, in, k, k, k).
    #[must_use]
    pub fn weight_shape(&self) -> [usize; 5] {
        let k = self.kernel;
        [self.out_channels, self.in_channels, k, k, k]
    }

    /// `in · k³`, the fan-in of one output.
    #[must_use]
    pub fn fan_in(&self) -> usize {
        self.in_channels * self.kernel.pow(3)
    }

    /// Zeros added on each side of each axis.
    fn pad(&self) -> usize {
        match self.padding {
            Padding::Same => (self.kernel - 1) / 2,
            Padding::Valid => 0,
        }
    }

    /// The output shape for an input of shape `input` (batch, in, x, y, z).
    ///
    /// # Errors
    /// [`NnError::Shape`] if `input` does not have 5 axes, has another channel count, or (valid
    /// padding) an axis shorter than the kernel.
    pub fn output_shape(&self, input: &[usize]) -> Result<[usize; 5]> {
        Ok(self.geom(input)?.out_shape())
    }

    fn geom(&self, input: &[usize]) -> Result<Geom> {
        let (k, p) = (self.kernel, self.pad());
        let ok = input.len() == 5
            && input[1] == self.in_channels
            && input[2..].iter().all(|&n| n + 2 * p >= k);
        if !ok {
            return Err(NnError::Shape {
                what: "Conv3d input (batch, channel, x, y, z)".into(),
                expected: format!(
                    "(batch, {}, X, Y, Z) with X, Y, Z >= {}",
                    self.in_channels,
                    k - 2 * p
                ),
                got: format!("{input:?}"),
            });
        }
        let n = [input[2], input[3], input[4]];
        Ok(Geom {
            batch: input[0],
            cin: self.in_channels,
            cout: self.out_channels,
            k,
            pad: p,
            n,
            np: n.map(|v| v + 2 * p),
            no: n.map(|v| v + 2 * p + 1 - k),
        })
    }

    /// PyTorch's default initialisation: weight and bias uniform in `[-b, b)` with
    /// `b = 1/sqrt(fan_in)` (kaiming-uniform with `a = √5`), the weight drawn first in
    /// memory order, then the bias.
    #[must_use]
    pub fn init(&self, rng: &mut SplitMix64) -> (ArrayD<f64>, Option<ArrayD<f64>>) {
        let b = 1.0 / (self.fan_in() as f64).sqrt();
        let w = ArrayD::from_shape_simple_fn(IxDyn(&self.weight_shape()), || rng.uniform(-b, b));
        let bias = self.bias.then(|| {
            ArrayD::from_shape_simple_fn(IxDyn(&[self.out_channels]), || rng.uniform(-b, b))
        });
        (w, bias)
    }

    /// Records the convolution of `x` (batch, in, x, y, z) with `weight` and `bias` (given
    /// exactly when the convolution has one) as one node of `tape`.
    ///
    /// # Errors
    /// [`NnError::Shape`] for an input, weight or bias of the wrong shape, a bias given to a
    /// convolution without one or missing from one with one; tape errors.
    pub fn apply(&self, tape: &mut Tape, x: Var, weight: Var, bias: Option<Var>) -> Result<Var> {
        let g = self.geom(x.shape())?;
        if weight.shape() != self.weight_shape() {
            return Err(NnError::shape(
                "Conv3d weight (out, in, kx, ky, kz)",
                &self.weight_shape(),
                weight.shape(),
            ));
        }
        match bias {
            Some(b) if !self.bias => {
                return Err(NnError::shape(
                    "Conv3d bias (the convolution has none)",
                    &[],
                    b.shape(),
                ))
            }
            Some(b) if b.shape() != [self.out_channels] => {
                return Err(NnError::shape(
                    "Conv3d bias",
                    &[self.out_channels],
                    b.shape(),
                ))
            }
            None if self.bias => {
                return Err(NnError::invalid(
                    "Conv3d bias",
                    "the convolution has a bias but none was given",
                ))
            }
            _ => {}
        }
        let xv = tape.value(x)?;
        let xs = xv.as_standard_layout();
        let wv = tape.value(weight)?;
        let ws = wv.as_standard_layout();
        let bv = bias.map(|b| tape.value(b)).transpose()?;
        let bs = bv.as_ref().map(|b| b.as_standard_layout());
        let out = g.forward(
            slice_of(&xs),
            slice_of(&ws),
            bs.as_ref().map(|b| slice_of(b)),
        );
        let mut operands = vec![x, weight];
        operands.extend(bias);
        Ok(
            tape.custom("conv3d", out.into_dyn(), None, &operands, || ConvBackward {
                geom: g,
            })?,
        )
    }
}

impl Module for Conv3d {
    fn params(&self) -> Vec<ParamSpec> {
        let mut p = vec![ParamSpec::new("weight", &self.weight_shape())];
        if self.bias {
            p.push(ParamSpec::new("bias", &[self.out_channels]));
        }
        p
    }

    fn init(&self, rng: &mut SplitMix64) -> Vec<ArrayD<f64>> {
        let (w, b) = Conv3d::init(self, rng);
        std::iter::once(w).chain(b).collect()
    }

    fn forward(&self, tape: &mut Tape, x: Var, params: &[Var]) -> Result<Var> {
        match params {
            [w] => self.apply(tape, x, *w, None),
            [w, b] => self.apply(tape, x, *w, Some(*b)),
            _ => Err(NnError::invalid(
                "Conv3d parameters",
                format!("expected weight and bias, got {} variables", params.len()),
            )),
        }
    }
}

/// The contiguous data of a standard-layout array.
fn slice_of<'a>(a: &'a CowArray<'_, f64, IxDyn>) -> &'a [f64] {
    // `as_standard_layout` always gives a standard-layout array.
    a.as_slice()
        .unwrap_or_else(|| unreachable!("standard layout"))
}

/// The sizes of one convolution.
#[derive(Clone, Copy, Debug)]
struct Geom {
    batch: usize,
    cin: usize,
    cout: usize,
    k: usize,
    pad: usize,
    /// Input extent per axis.
    n: [usize; 3],
    /// Padded input extent per axis.
    np: [usize; 3],
    /// Output extent per axis.
    no: [usize; 3],
}

/// The taps of a kernel seen as matrices `A_s[m, c] = w[m·rs + c·cs + tap(s)]`, where
/// `tap(s) = s`, or `k³-1-s` (the kernel flipped along every axis) with `flip`.
struct Taps<'a> {
    w: &'a [f64],
    rs: usize,
    cs: usize,
    flip: bool,
}

impl Geom {
    fn out_shape(&self) -> [usize; 5] {
        [self.batch, self.cout, self.no[0], self.no[1], self.no[2]]
    }

    fn k3(&self) -> usize {
        self.k.pow(3)
    }

    /// Flat stride of x in a padded box (the stride of y is `np[2]`).
    fn sx(&self) -> usize {
        self.np[1] * self.np[2]
    }

    /// Points of a padded box.
    fn plen(&self) -> usize {
        self.np[0] * self.sx()
    }

    /// The largest tap offset.
    fn smax(&self) -> usize {
        (self.k - 1) * (self.sx() + self.np[2] + 1)
    }

    /// Row length of the padded output gradient (taps past the padded box read zeros).
    fn glen(&self) -> usize {
        self.plen() + self.smax()
    }

    /// Flat offset of each tap `(a, b, d)`, in weight memory order.
    fn offsets(&self) -> Vec<usize> {
        let k = self.k;
        (0..self.k3())
            .map(|t| (t / (k * k)) * self.sx() + (t / k % k) * self.np[2] + t % k)
            .collect()
    }

    /// x-planes per work block: about 1536 flat points per block, at least one plane.
    fn planes_per_block(&self) -> usize {
        (1536 / self.sx()).max(1)
    }

    /// The forward value.
    fn forward(&self, x: &[f64], w: &[f64], b: Option<&[f64]>) -> Array5<f64> {
        let (plen, sx) = (self.plen(), self.sx());
        let inpad = pad_rows(x, self.n, self.pad, self.np, plen);
        let offsets = self.offsets();
        let taps = Taps {
            w,
            rs: self.cin * self.k3(),
            cs: self.k3(),
            flip: false,
        };
        let mut out = Array5::zeros(self.out_shape());
        let per_box = self.cin * plen;
        let blocks = plane_blocks(&mut out, self.planes_per_block());
        if simd::available() {
            let a = simd::pack_taps(w, (taps.rs, taps.cs, false), self.cout, self.cin, self.k3());
            blocks.into_par_iter().for_each(|(bi, planes, dst)| {
                shift_tiles(
                    &a,
                    self.cout,
                    self.cin,
                    &inpad[bi * per_box..],
                    plen,
                    &offsets,
                    0,
                    (sx, self.np[2]),
                    planes,
                    b,
                    dst,
                );
            });
            return out;
        }
        blocks.into_par_iter().for_each(|(bi, planes, dst)| {
            let src = &inpad[bi * per_box..(bi + 1) * per_box];
            shift_gemm(
                &taps,
                self.cout,
                self.cin,
                src,
                plen,
                &offsets,
                0,
                (sx, self.np[2]),
                planes,
                b,
                dst,
            );
        });
        out
    }

    /// The gradient of `Σ gout · out` with respect to the input.
    fn input_grad(&self, gbuf: &[f64], w: &[f64]) -> Array5<f64> {
        let (glen, sx, zp, p) = (self.glen(), self.sx(), self.np[2], self.pad);
        let offsets = self.offsets();
        let taps = Taps {
            w,
            rs: self.k3(),
            cs: self.cin * self.k3(),
            flip: true,
        };
        let mut gx = Array5::zeros([self.batch, self.cin, self.n[0], self.n[1], self.n[2]]);
        let per_box = self.cout * glen;
        let base = p * (sx + zp + 1);
        let blocks = plane_blocks(&mut gx, self.planes_per_block());
        if simd::available() {
            let a = simd::pack_taps(w, (taps.rs, taps.cs, true), self.cin, self.cout, self.k3());
            blocks.into_par_iter().for_each(|(bi, planes, dst)| {
                shift_tiles(
                    &a,
                    self.cin,
                    self.cout,
                    &gbuf[bi * per_box..],
                    glen,
                    &offsets,
                    base,
                    (sx, zp),
                    planes,
                    None,
                    dst,
                );
            });
            return gx;
        }
        blocks.into_par_iter().for_each(|(bi, planes, dst)| {
            let src = &gbuf[bi * per_box..(bi + 1) * per_box];
            shift_gemm(
                &taps,
                self.cin,
                self.cout,
                src,
                glen,
                &offsets,
                base,
                (sx, zp),
                planes,
                None,
                dst,
            );
        });
        gx
    }

    /// [`Geom::weight_grad`] by the AVX-512 tiles of [`simd::wgrad_tile`], from the output
    /// gradient `gout` (batch, out, x, y, z) itself: it is copied channels-last, and the
    /// columns `(c, tap)` of the weight gradient are split over the workers (each owns its
    /// columns, so there is nothing to reduce), each running over every box and x-plane.
    fn weight_grad_simd(&self, gout: &[f64], x: &[f64]) -> Vec<f64> {
        let (plen, sx, sy) = (self.plen(), self.sx(), self.np[2]);
        let (k3, cin, cout, no) = (self.k3(), self.cin, self.cout, self.no);
        let inpad = pad_rows(x, self.n, self.pad, self.np, plen);
        let offsets = self.offsets();
        let nq = no[0] * no[1] * no[2];
        let op = cout.div_ceil(WO) * WO;
        let mut gc = vec![0.0; self.batch * nq * op];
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
        let per_group = ntiles.div_ceil(12);
        let tile_len = (op / WO) * WC * WO;
        let rows_of = |xp: usize| -> Vec<(usize, usize)> {
            (0..no[1])
                .map(|y| (xp * sx + y * sy, (xp * no[1] + y) * no[2]))
                .collect()
        };
        assert!(inpad.len() >= self.batch * cin * plen);
        assert!(
            (no[0] - 1) * sx + (no[1] - 1) * sy + no[2] + offsets[k3 - 1] <= plen,
            "every tap of every output point lies in the padded box"
        );
        let groups: Vec<(usize, Vec<f64>)> = (0..ntiles)
            .step_by(per_group)
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|t0| {
                let t1 = (t0 + per_group).min(ntiles);
                let mut acc = vec![0.0; (t1 - t0) * tile_len];
                for bi in 0..self.batch {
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
                                // SAFETY: `available()` checked AVX-512F before this path was
                                // taken; the tile reads `inpad[cols[j] + row + z]` with `row
                                // + z ≤ (no0-1)·sx + (no1-1)·sy + no2 - 1`, inside box `bi`
                                // and channel `c` by the assertions, and `gc[(bi·nq + grow +
                                // z)·op + ot·WO + o]` for `o < WO`, `grow + z < nq`, `ot·WO +
                                // WO ≤ op`: in `gc` (length batch·nq·op).
                                unsafe {
                                    simd::wgrad_tile(
                                        inpad.as_ptr(),
                                        &cols,
                                        gc.as_ptr().add(bi * nq * op + ot * WO),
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

    /// The gradient of `Σ gout · out` with respect to the weight, in weight layout (the same
    /// bits for any number of threads).
    fn weight_grad(&self, gbuf: &[f64], x: &[f64]) -> Vec<f64> {
        let (plen, glen, sx, smax) = (self.plen(), self.glen(), self.sx(), self.smax());
        let inpad = pad_rows(x, self.n, self.pad, self.np, plen);
        let offsets = self.offsets();
        let (k3, cin, cout) = (self.k3(), self.cin, self.cout);
        let qlen = (self.no[0] - 1) * sx + (self.no[1] - 1) * self.np[2] + self.no[2];
        let ppb = self.planes_per_block();
        let blocks: Vec<(usize, usize)> = (0..self.batch)
            .flat_map(|bi| (0..self.no[0]).step_by(ppb).map(move |x0| (bi, x0)))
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
                    let g = &gbuf[bi * cout * glen..(bi + 1) * cout * glen];
                    let inp = &inpad[bi * cin * plen..(bi + 1) * cin * plen];
                    assert!(smax + q1 <= glen && q1 + offsets[k3 - 1] <= plen);
                    for (s, &off) in offsets.iter().enumerate() {
                        // SAFETY: rows `o < cout` of `g` read `g[o·glen + smax + q0 ..
                        // o·glen + smax + q1]`, rows `c < cin` of `inp` read `inp[c·plen + q0 +
                        // off .. c·plen + q1 + off]` (in bounds by the assertion), and the
                        // result `acc[o·cin·k3 + c·k3 + s]` lies in `acc` (length cout·cin·k3).
                        unsafe {
                            matrixmultiply::dgemm(
                                cout,
                                q1 - q0,
                                cin,
                                1.0,
                                g.as_ptr().add(smax + q0),
                                glen as isize,
                                1,
                                inp.as_ptr().add(q0 + off),
                                1,
                                plen as isize,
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
}

/// [`shift_gemm`] by the AVX-512 tiles of [`simd::shift_tile`]: `a` is the taps packed by
/// [`simd::pack_taps`]; `src` starts at the box and runs on to its allocation's end (the
/// tiles read up to `NQ - 1` points past the last one kept). Each output row `(i, y)` is
/// cut into tiles of `NQ` points along z, so the cropped flat points between rows cost
/// nothing past the rounding of `nz` up to `NQ`.
#[allow(clippy::too_many_arguments)]
fn shift_tiles(
    a: &[f64],
    m: usize,
    kdim: usize,
    src: &[f64],
    src_row: usize,
    offsets: &[usize],
    base: usize,
    (sx, sy): (usize, usize),
    planes: Range<usize>,
    bias: Option<&[f64]>,
    mut dst: ArrayViewMut4<'_, f64>,
) {
    let (nplanes, ny, nz) = (dst.shape()[1], dst.shape()[2], dst.shape()[3]);
    let k3 = offsets.len();
    let max_off = offsets.iter().copied().max().unwrap_or(0);
    let panel = k3 * kdim * MR;
    let last_z0 = (nz - 1) / NQ * NQ;
    let last_q = base + (planes.start + nplanes - 1) * sx + (ny - 1) * sy + last_z0;
    assert!(kdim >= 1 && (kdim - 1) * src_row + last_q + max_off + NQ <= src.len());
    assert_eq!(a.len(), m.div_ceil(MR) * panel);
    assert!(bias.is_none_or(|b| b.len() >= m));
    let mut tile = [0.0; MR * NQ];
    for i in 0..nplanes {
        for y in 0..ny {
            for z0 in (0..nz).step_by(NQ) {
                let q = base + (planes.start + i) * sx + y * sy + z0;
                let w = NQ.min(nz - z0);
                let mut drow = dst.slice_mut(s![.., i, y, z0..z0 + w]);
                for (t, ap) in a.chunks_exact(panel).enumerate() {
                    // SAFETY: `available()` checked AVX-512F before this path was taken;
                    // `ap` holds `k3·kdim·MR` values; the tile reads `src[c·src_row + q +
                    // off + j]` for `c < kdim`, `j < NQ`, at most `(kdim-1)·src_row +
                    // last_q + max_off + NQ - 1`, in bounds by the assertion.
                    unsafe {
                        simd::shift_tile(
                            ap.as_ptr(),
                            kdim,
                            offsets,
                            src.as_ptr().add(q),
                            src_row,
                            &mut tile,
                        );
                    }
                    for (r, vals) in tile.chunks_exact(NQ).enumerate() {
                        let o = t * MR + r;
                        if o >= m {
                            break;
                        }
                        let b = bias.map_or(0.0, |b| b[o]);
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

/// The blocks of work over an array (batch, rows, x, y, z): (box, x-planes, the view of those
/// planes of that box).
fn plane_blocks(
    a: &mut Array5<f64>,
    planes: usize,
) -> Vec<(usize, Range<usize>, ArrayViewMut4<'_, f64>)> {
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
/// np[2], 1)`, in rows of `row_len ≥ np[0]·np[1]·np[2]` entries, followed by `NQ` zeros.
fn pad_rows(src: &[f64], n: [usize; 3], lo: usize, np: [usize; 3], row_len: usize) -> Vec<f64> {
    let nlen = n[0] * n[1] * n[2];
    let rows = src.len() / nlen;
    // `NQ` zeros past the last row: the AVX-512 tiles read up to `NQ - 1` points past the
    // last point they keep.
    let mut dst = vec![0.0; rows * row_len + NQ];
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

/// One block of a shift-GEMM: `dst[m, i, y, z] = bias[m] + Σ_s Σ_c A_s[m, c] · src[c·src_row
/// + q + off_s]` with `q = base + (planes.start + i)·sx + y·sy + z`, for the `planes` of
/// `dst` (m, planes, Y, Z).
#[allow(clippy::too_many_arguments)]
fn shift_gemm(
    taps: &Taps<'_>,
    m: usize,
    kdim: usize,
    src: &[f64],
    src_row: usize,
    offsets: &[usize],
    base: usize,
    (sx, sy): (usize, usize),
    planes: Range<usize>,
    bias: Option<&[f64]>,
    mut dst: ArrayViewMut4<'_, f64>,
) {
    let (nplanes, ny, nz) = (dst.shape()[1], dst.shape()[2], dst.shape()[3]);
    let q0 = base + planes.start * sx;
    let len = (nplanes - 1) * sx + (ny - 1) * sy + nz;
    let mut buf = vec![0.0; m * len];
    if let Some(b) = bias {
        buf.chunks_mut(len).zip(b).for_each(|(row, &b)| row.fill(b));
    }
    let k3 = offsets.len();
    let max_off = offsets.iter().copied().max().unwrap_or(0);
    assert!(kdim >= 1 && (kdim - 1) * src_row + q0 + len + max_off <= src.len());
    assert!((m - 1) * taps.rs + (kdim - 1) * taps.cs + k3 <= taps.w.len());
    for (s, &off) in offsets.iter().enumerate() {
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

/// The backward of a [`Conv3d`] node: operands (x, weight[, bias]).
struct ConvBackward {
    geom: Geom,
}

impl CustomBackward for ConvBackward {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[ArrayViewD<'_, f64>],
        needs: &[bool],
    ) -> gr_core::Result<Vec<Option<ArrayD<f64>>>> {
        let g = &self.geom;
        let (Some(x), Some(w)) = (inputs.first(), inputs.get(1)) else {
            return Err(GrError::Tape {
                op: "conv3d backward".into(),
                why: format!(
                    "expected the operands (x, weight[, bias]), got {}",
                    inputs.len()
                ),
            });
        };
        let need = |i: usize| needs.get(i).copied().unwrap_or(false);
        let grad = grad.as_standard_layout().into_owned();
        let gout = grad
            .as_slice()
            .unwrap_or_else(|| unreachable!("standard layout"));
        let simd = simd::available();
        let gbuf =
            (need(0) || (need(1) && !simd)).then(|| pad_rows(gout, g.no, g.k - 1, g.np, g.glen()));
        let mut result = vec![None; inputs.len()];
        if let (true, Some(gbuf)) = (need(0), &gbuf) {
            let ws = w.as_standard_layout();
            let ws = ws
                .as_slice()
                .unwrap_or_else(|| unreachable!("standard layout"));
            result[0] = Some(g.input_grad(gbuf, ws).into_dyn());
        }
        if need(1) {
            let xs = x.as_standard_layout();
            let xs = xs
                .as_slice()
                .unwrap_or_else(|| unreachable!("standard layout"));
            let gw = match &gbuf {
                Some(gbuf) if !simd => g.weight_grad(gbuf, xs),
                _ => g.weight_grad_simd(gout, xs),
            };
            result[1] = Some(
                ArrayD::from_shape_vec(IxDyn(w.shape()), gw)
                    .unwrap_or_else(|e| unreachable!("weight gradient shape: {e}")),
            );
        }
        if inputs.len() == 3 && need(2) {
            let gb: Array1<f64> = grad.axis_iter(Axis(1)).map(|c| c.sum()).collect();
            result[2] = Some(gb.into_dyn());
        }
        Ok(result)
    }
}
