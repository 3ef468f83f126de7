//! Jobs: one kernel on one batch of boxes, its shaders' metadata and the tiling that keeps
//! every binding within the adapter's limit, and the forward and adjoint passes over the
//! tiles.

use std::ops::Range;

use crate::boxes::Boxes;
use crate::error::{GrError, Result};
use crate::exec::precision::Precision;
use crate::kernel::{check_boxes, check_call, PointKernel};
use crate::stencil::Stencil;

use super::context::GpuContext;
use super::dispatch::{Pipelines, Scalar};
use super::gpu_error;

/// Which pass a job sizes its tiles for (the adjoint also holds the slot cotangents).
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum Pass {
    Forward,
    Adjoint,
}

/// One kernel on one batch of boxes: the shaders' metadata and the tiling.
pub(super) struct Job {
    /// Points per box edge, ghost width, interior points per edge.
    pub(super) n: usize,
    pub(super) g: usize,
    pub(super) ni: usize,
    /// Boxes, variables per box, kernel inputs and outputs, derivative slots.
    pub(super) nb: usize,
    nv: usize,
    n_in: usize,
    pub(super) n_out: usize,
    n_slots: usize,
    /// Variable of each kernel input.
    input_var: Vec<usize>,
    /// `imeta` after its 5-word head: the input index of each input (the buffers hold the
    /// inputs only), the first tap of every slot and an end marker, the taps' offsets.
    imeta_tail: Vec<u32>,
    /// `fmeta`: the parameters, the slots' scales, the taps' weights.
    fmeta: Vec<f64>,
    /// Interior points per tile edge (`ni` when boxes are not cut).
    t: usize,
    /// Tiles per box edge.
    k: usize,
    /// Tiles per dispatch.
    per_dispatch: usize,
}

/// One tile: its box and its tile index along each axis.
type Tile = (usize, [usize; 3]);

impl Job {
    pub(super) fn new<K: PointKernel>(
        ctx: &GpuContext,
        boxes: &Boxes,
        dx: f64,
        params: &[f64],
        precision: Precision,
        pass: Pass,
    ) -> Result<Self> {
        let info = &K::INFO;
        check_call::<K>(dx, params)?;
        let input_var = check_boxes(info, boxes)?;
        let s = boxes.data.shape();
        let (nb, nv, n) = (s[0], s[1], s[2]);
        let g = info.ghost();
        let n_in = info.inputs.len();
        let meta_err = |why: String| GrError::InvalidParameter {
            name: format!("metadata of kernel {}", info.name),
            why,
        };
        let mut stencils = Vec::with_capacity(info.d1.len() + info.d2.len());
        for d in info.d1 {
            stencils.push((d.input, Stencil::of_d1(info.order, d, dx)));
        }
        for d in info.d2 {
            stencils.push((d.input, Stencil::of_d2(info.order, d, dx)));
        }
        let mut imeta_tail: Vec<u32> = (0..n_in as u32).collect();
        let mut fmeta: Vec<f64> = params.to_vec();
        let (mut begins, mut offsets, mut weights) = (vec![0_u32], Vec::new(), Vec::new());
        for (input, st) in stencils {
            let st = st.map_err(|e| meta_err(format!("bad derivative slot: {e}")))?;
            if input >= n_in {
                return Err(meta_err(format!(
                    "derivative slot reads input {input}, but the kernel has {n_in} inputs"
                )));
            }
            fmeta.push(st.scale());
            for &(o, w) in st.taps() {
                // Two's complement, as the shader's bitcast<i32> reads it.
                offsets.extend(o.map(|c| c as u32));
                weights.push(w);
            }
            begins.push((weights.len()) as u32);
        }
        let n_slots = begins.len() - 1;
        imeta_tail.extend(begins);
        imeta_tail.extend(offsets);
        fmeta.extend(weights);

        let ni = n - 2 * g;
        let sz = precision.bytes() as u64;
        let n_out = info.outputs.len();
        // The largest binding of one tile of `t³` interior points.
        let tile_bytes = |t: usize| -> u64 {
            let tn = (t + 2 * g) as u64;
            let t = t as u64;
            let mut m = (n_in as u64 * tn.pow(3)).max(n_out as u64 * t.pow(3));
            if pass == Pass::Adjoint {
                m = m.max(n_slots as u64 * t.pow(3));
            }
            m * sz
        };
        let limit = ctx.max_binding;
        let fits = |t: usize| tile_bytes(t) <= limit;
        let t_max = (1..=ni).rev().find(|&t| fits(t)).ok_or_else(|| {
            gpu_error(
                format!(
                    "one tile of 1 interior point of kernel {} needs {} bytes in one binding, \
                     more than the {limit} bytes the adapter allows",
                    info.name,
                    tile_bytes(1)
                ),
                "use f32 or the CPU (--device cpu)",
            )
        })?;
        // As many tiles as needed, each as small as the same count allows.
        let k = ni.div_ceil(t_max);
        let t = ni.div_ceil(k);
        let per_dispatch = usize::try_from(limit / tile_bytes(t).max(1))
            .unwrap_or(usize::MAX)
            .max(1);
        Ok(Job {
            n,
            g,
            ni,
            nb,
            nv,
            n_in,
            n_out,
            n_slots,
            input_var,
            imeta_tail,
            fmeta,
            t,
            k,
            per_dispatch,
        })
    }

    /// Points per tile edge, ghosts included.
    fn tn(&self) -> usize {
        self.t + 2 * self.g
    }

    /// Interior index of the first point of tile `j` along an axis.
    fn start(&self, j: usize) -> usize {
        (j * self.t).min(self.ni - self.t)
    }

    /// The interior points (tile coordinates) that tile `j` owns along an axis.
    fn owned(&self, j: usize) -> Range<usize> {
        j * self.t - self.start(j)..self.t
    }

    /// Every tile of every box, in groups of at most `per_dispatch`.
    fn groups(&self) -> Vec<Vec<Tile>> {
        let k = self.k;
        let tiles: Vec<Tile> = (0..self.nb)
            .flat_map(|b| (0..k * k * k).map(move |j| (b, [j / (k * k), (j / k) % k, j % k])))
            .collect();
        tiles
            .chunks(self.per_dispatch)
            .map(<[Tile]>::to_vec)
            .collect()
    }

    /// `imeta` of a dispatch over `tiles` tiles.
    fn imeta(&self, tiles: usize) -> Vec<u32> {
        let head = [self.tn(), tiles, self.n_in, self.g, self.t].map(|v| v as u32);
        head.iter().chain(&self.imeta_tail).copied().collect()
    }

    /// The metadata buffers of a dispatch over `tiles` tiles.
    fn meta_buffers<P: Scalar>(
        &self,
        ctx: &GpuContext,
        tiles: usize,
    ) -> (wgpu::Buffer, wgpu::Buffer) {
        let imeta = ctx.buffer("imeta", bytemuck::cast_slice(&self.imeta(tiles)));
        let f: Vec<P> = self.fmeta.iter().map(|&v| P::from_f64(v)).collect();
        let fmeta = ctx.buffer("fmeta", bytemuck::cast_slice(&f));
        (imeta, fmeta)
    }

    /// The kernel inputs of `tiles` in precision `P`, axes (tile, input, x, y, z).
    fn tile_inputs<P: Scalar>(&self, data: &[f64], tiles: &[Tile]) -> Vec<P> {
        let (n, tn) = (self.n, self.tn());
        let mut v = Vec::with_capacity(tiles.len() * self.n_in * tn.pow(3));
        for &(b, j) in tiles {
            let s = j.map(|j| self.start(j));
            for &var in &self.input_var {
                for x in 0..tn {
                    for y in 0..tn {
                        let row = (((b * self.nv + var) * n + s[0] + x) * n + s[1] + y) * n + s[2];
                        v.extend(data[row..row + tn].iter().map(|&d| P::from_f64(d)));
                    }
                }
            }
        }
        v
    }

    /// Calls `f(tile index in the group, tile, tile x, tile y, owned z range in the tile, box
    /// x, box y, box z of the first owned z)` for every owned interior row of every tile.
    fn owned_rows(
        &self,
        tiles: &[Tile],
        mut f: impl FnMut(usize, usize, [usize; 2], Range<usize>, [usize; 3]),
    ) {
        for (ti, &(b, j)) in tiles.iter().enumerate() {
            let s = j.map(|j| self.start(j));
            let [ox, oy, oz] = j.map(|j| self.owned(j));
            for x in ox {
                for y in oy.clone() {
                    f(
                        ti,
                        b,
                        [x, y],
                        oz.clone(),
                        [s[0] + x, s[1] + y, s[2] + oz.start],
                    );
                }
            }
        }
    }

    /// The forward pass over the box data `data` into `out`, axes (box, output, x, y, z)
    /// over the interior.
    pub(super) fn forward<P: Scalar>(
        &self,
        ctx: &GpuContext,
        pipes: &Pipelines,
        data: &[f64],
        out: &mut [f64],
    ) -> Result<()> {
        let (t, ni, no) = (self.t, self.ni, self.n_out);
        for tiles in self.groups() {
            let nt = tiles.len();
            let len = nt * no * t.pow(3);
            let res = ctx.checked("running the forward shader", || {
                let input = self.tile_inputs::<P>(data, &tiles);
                let input = ctx.buffer("data", bytemuck::cast_slice(&input));
                let (imeta, fmeta) = self.meta_buffers::<P>(ctx, nt);
                let outb = ctx.empty_buffer::<P>("out", len);
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                let bufs = [&input, &imeta, &fmeta, &outb];
                ctx.dispatch(&mut enc, &pipes.forward, 0, &bufs, nt * t.pow(3))?;
                ctx.finish_and_read::<P>(enc, &outb, len)
            })?;
            self.owned_rows(&tiles, |ti, b, [x, y], oz, [bx, by, bz]| {
                for o in 0..no {
                    let src = (((ti * no + o) * t + x) * t + y) * t;
                    let dst = (((b * no + o) * ni + bx) * ni + by) * ni + bz;
                    let src = &res[src + oz.start..src + oz.end];
                    for (d, s) in out[dst..dst + src.len()].iter_mut().zip(src) {
                        *d = s.to_f64();
                    }
                }
            });
        }
        Ok(())
    }

    /// The adjoint (pointwise adjoint, then the gather of the transposed stencils) with
    /// output cotangents `out_bar`, adding into `grad`, axes (box, variable, x, y, z).
    pub(super) fn adjoint<P: Scalar>(
        &self,
        ctx: &GpuContext,
        pipes: &Pipelines,
        data: &[f64],
        out_bar: &[f64],
        grad: &mut [f64],
    ) -> Result<()> {
        let (t, tn, ni, no, n) = (self.t, self.tn(), self.ni, self.n_out, self.n);
        for tiles in self.groups() {
            let nt = tiles.len();
            // The cotangents of the points each tile owns; zero at the others.
            let mut ob = vec![P::from_f64(0.0); nt * no * t.pow(3)];
            self.owned_rows(&tiles, |ti, b, [x, y], oz, [bx, by, bz]| {
                for o in 0..no {
                    let dst = (((ti * no + o) * t + x) * t + y) * t;
                    let src = (((b * no + o) * ni + bx) * ni + by) * ni + bz;
                    let src = &out_bar[src..src + oz.len()];
                    for (d, s) in ob[dst + oz.start..dst + oz.end].iter_mut().zip(src) {
                        *d = P::from_f64(*s);
                    }
                }
            });
            let len = nt * self.n_in * tn.pow(3);
            let res = ctx.checked("running the adjoint shaders", || {
                let input = self.tile_inputs::<P>(data, &tiles);
                let input = ctx.buffer("data", bytemuck::cast_slice(&input));
                let (imeta, fmeta) = self.meta_buffers::<P>(ctx, nt);
                let obb = ctx.buffer("out_bar", bytemuck::cast_slice(&ob));
                let gradb = ctx.empty_buffer::<P>("grad", len);
                let slots = ctx.empty_buffer::<P>("slot_bar", self.n_slots * nt * t.pow(3));
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                enc.clear_buffer(&gradb, 0, None);
                let bufs = [&input, &imeta, &fmeta, &obb, &gradb, &slots];
                ctx.dispatch(&mut enc, &pipes.adjoint, 1, &bufs, nt * t.pow(3))?;
                let bufs = [&input, &imeta, &fmeta, &slots, &gradb];
                ctx.dispatch(&mut enc, &pipes.gather, 2, &bufs, nt * tn.pow(3))?;
                ctx.finish_and_read::<P>(enc, &gradb, len)
            })?;
            for (ti, &(b, j)) in tiles.iter().enumerate() {
                let s = j.map(|j| self.start(j));
                for (k, &var) in self.input_var.iter().enumerate() {
                    for x in 0..tn {
                        for y in 0..tn {
                            let src = (((ti * self.n_in + k) * tn + x) * tn + y) * tn;
                            let dst =
                                (((b * self.nv + var) * n + s[0] + x) * n + s[1] + y) * n + s[2];
                            for (d, v) in grad[dst..dst + tn].iter_mut().zip(&res[src..src + tn]) {
                                *d += v.to_f64();
                            }
                        }
                    }
                }
            }
        }
        Ok(())
    }
}
